//! The fast grid solver behind [`super::LucasKanade::grid_flow`] and `region_flow`:
//! the same per-point normal equations as [`reference`], organised for speed.
//!
//! * **Whole-pixel grids at every level.** At level L the grid has the same step in that level's
//!   pixels (4× fewer points per level), so every template window starts on a pixel: the
//!   template `I`, `gx`, `gy` are read straight from the previous frame's padded level, never
//!   interpolated. Level L−1 is initialised by bilinear interpolation of `2·d` of the level-L grid
//!   (`d_{L−1}(p) = 2·d_L(p/2)`).
//! * **Shared window sums for the tensor.** Windows of a grid with step 5 and window 15 overlap
//!   9×. For grid row j the column sums `C(x) = Σ_{|y−y_j|≤r} [gx², gx·gy, gy²](x, y)` are one
//!   vectorised pass over the n rows; prefix sums of `C` along x give every
//!   `G_k = Σ_{|x−x_k|≤r} C(x)` with two reads. When the window is a whole number m of steps
//!   (window 15, step 5: m = 3) the rows are summed in blocks of `step` instead, each block once,
//!   and `C` and `G_k` are sums of m blocks (see `GridSolver::tensors_blocked`). `G_k⁻¹` and
//!   the eigenvalue test are done once per level (the previous frame's gradients are fixed:
//!   inverse-compositional form).
//! * **Vectorised window passes.** A point's window is read (the four whole-pixel
//!   correlations of the bilinear blend, see [`Batch`]) only when the integer part of its
//!   displacement changes, row by row in lanes of 8 (AVX2) or 16 (AVX-512), chosen at run time;
//!   the mean absolute residual is one more such pass at the final position, over the central
//!   block of the window ([`residual_span`]).
//! * **Points in lanes.** The sub-pixel Gauss–Newton steps between reads are a few scalar
//!   operations but one long dependency chain per point; eight points are iterated together as
//!   the eight lanes of one vector, with convergence, oscillation and loss as lane masks, so
//!   a converged point's lane rides along idle and the result is bit-identical to iterating each
//!   point alone.
//!
//! The pixels of a window outside the image have zero gradient (see [`super::pyramid`]) and are
//! masked out of the residual, so a window reaching beyond the edge is clipped to the image.

#![allow(unsafe_code)] // SIMD kernels (see `vision::simd`)

use super::{FlowStatus, LkParams};
use crate::vision::flow::FlowField;
use crate::vision::pyramid::{PaddedImage, Pyramid, PyramidLevel};

/// Widest SIMD lane count used (sizes the border so lane over-reads stay in the buffer).
pub const MAX_LANES: usize = 16;

/// Grid rows whose tensors are formed before their points iterate (see `solve_level_impl`).
const TENSOR_ROWS: usize = 4;

/// A grid of whole-pixel positions `x0 + i·step`, `y0 + j·step` at one pyramid level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grid {
    pub x0: usize,
    pub y0: usize,
    pub step: usize,
    pub cols: usize,
    pub rows: usize,
}

impl Grid {
    /// The grid of spacing `step` covering a `w×h` image, centred (first and last points within
    /// `step/2` of the edges).
    pub fn covering(w: usize, h: usize, step: usize) -> Self {
        let step = step.max(1);
        let cols = if w == 0 { 0 } else { (w - 1) / step + 1 };
        let rows = if h == 0 { 0 } else { (h - 1) / step + 1 };
        let x0 = if w == 0 {
            0
        } else {
            ((w - 1) - (cols - 1) * step) / 2
        };
        let y0 = if h == 0 {
            0
        } else {
            ((h - 1) - (rows - 1) * step) / 2
        };
        Self {
            x0,
            y0,
            step,
            cols,
            rows,
        }
    }

    /// The grid of spacing `step` from `(⌈x0⌉, ⌈y0⌉)` through `[x0, x1] × [y0, y1]` clipped to a
    /// `w×h` image; `None` when empty or not finite.
    pub fn in_rect(
        w: usize,
        h: usize,
        x0: f32,
        y0: f32,
        x1: f32,
        y1: f32,
        step: usize,
    ) -> Option<Self> {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite())
            || w == 0
            || h == 0
        {
            return None;
        }
        let step = step.max(1);
        let xs = x0.max(0.0).ceil();
        let ys = y0.max(0.0).ceil();
        let xe = x1.min((w - 1) as f32);
        let ye = y1.min((h - 1) as f32);
        if xs > xe || ys > ye {
            return None;
        }
        let cols = ((xe - xs) as usize) / step + 1;
        let rows = ((ye - ys) as usize) / step + 1;
        Some(Self {
            x0: xs as usize,
            y0: ys as usize,
            step,
            cols,
            rows,
        })
    }

    pub fn len(&self) -> usize {
        self.cols * self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    pub fn position(&self, i: usize, j: usize) -> (usize, usize) {
        (self.x0 + i * self.step, self.y0 + j * self.step)
    }
}

/// Cell and weight of coordinate `p` along one axis of grid `g` (origin `o`, `n` nodes):
/// `(i, i + 1, t)` with `p` at `i + t` nodes, clamped to the grid's extent.
#[inline]
fn axis_weight(g: &Grid, p: f32, o: usize, n: usize) -> (usize, usize, f32) {
    if n < 2 {
        return (0, 0, 0.0);
    }
    let q = ((p - o as f32) / g.step as f32).clamp(0.0, (n - 1) as f32);
    let i = (q as usize).min(n - 2);
    (i, i + 1, q - i as f32)
}

/// The two rows `j0`, `j1` of grid values (row-major over a grid) between which a finer
/// grid's row lies (`(j0, j1, fy)` from [`axis_weight`]), for bilinear interpolation along
/// that row with the row lookups done once.
struct CoarseRows<'a> {
    r0: &'a [f32],
    r1: &'a [f32],
    fy: f32,
}

impl<'a> CoarseRows<'a> {
    #[inline]
    fn new(g: &Grid, a: &'a [f32], (j0, j1, fy): (usize, usize, f32)) -> Self {
        let row = |j: usize| &a[j * g.cols..(j + 1) * g.cols];
        Self {
            r0: row(j0),
            r1: row(j1),
            fy,
        }
    }

    /// The value between the nodes given by the column weights `(i0, i1, fx)` (x first, then
    /// y).
    #[inline]
    fn at(&self, (i0, i1, fx): (usize, usize, f32)) -> f32 {
        let (v00, v10) = (self.r0[i0], self.r0[i1]);
        let (v01, v11) = (self.r1[i0], self.r1[i1]);
        let top = v00 + fx * (v10 - v00);
        let bot = v01 + fx * (v11 - v01);
        top + self.fy * (bot - top)
    }
}

/// Bilinear interpolation of grid values `a` (row-major over `g`) at `(x, y)`, clamped to the
/// grid's extent.
#[cfg(test)]
fn interp(g: &Grid, a: &[f32], x: f32, y: f32) -> f32 {
    let wx = axis_weight(g, x, g.x0, g.cols);
    let wy = axis_weight(g, y, g.y0, g.rows);
    CoarseRows::new(g, a, wy).at(wx)
}

/// Bilinear interpolation of the valid vectors of `f` at `(x, y)` (weights renormalised over
/// the valid corners); `(0, 0)` when none of the four corners is valid.
fn interp_valid(f: &FlowField, x: f32, y: f32) -> (f32, f32) {
    if f.cols == 0 || f.rows == 0 || f.step.is_nan() || f.step <= 0.0 {
        return (0.0, 0.0);
    }
    let gx = ((x - f.x0) / f.step).clamp(0.0, (f.cols - 1) as f32);
    let gy = ((y - f.y0) / f.step).clamp(0.0, (f.rows - 1) as f32);
    let i0 = gx as usize;
    let j0 = gy as usize;
    let (fx, fy) = (gx - i0 as f32, gy - j0 as f32);
    let (mut su, mut sv, mut sw) = (0.0f32, 0.0f32, 0.0f32);
    for (i, j, w) in [
        (i0, j0, (1.0 - fx) * (1.0 - fy)),
        (i0 + 1, j0, fx * (1.0 - fy)),
        (i0, j0 + 1, (1.0 - fx) * fy),
        (i0 + 1, j0 + 1, fx * fy),
    ] {
        if i < f.cols && j < f.rows {
            let k = f.index(i, j);
            if f.valid[k] && w > 0.0 {
                su += w * f.u[k];
                sv += w * f.v[k];
                sw += w;
            }
        }
    }
    if sw > 1e-6 {
        (su / sw, sv / sw)
    } else {
        (0.0, 0.0)
    }
}

/// Per-level settings of the point kernel.
#[derive(Clone, Copy)]
struct IterSettings {
    r: usize,
    max_iterations: usize,
    epsilon: f32,
}

/// Outcome of iterating one point at one level.
#[derive(Clone, Copy)]
struct Track {
    du: f32,
    dv: f32,
    converged: bool,
    lost: Option<FlowStatus>,
    last_step: f32,
    /// Σ|J − I| over the residual's block of the window inside the image at the last iteration.
    abs_sum: f32,
}

/// Checks that the `(n + 1) × (span + 1)` block read for a window whose top-left is `(x0, y0)`
/// lies inside the padded buffer; returns its first index. The statement of the window-read
/// bounds that `IterCtx`'s lane test (`cell_lo`, `cell_hi`, `cell0`) is checked against.
#[cfg(test)]
fn block_start(img: &PaddedImage, x0: isize, y0: isize, n: usize, span: usize) -> Option<usize> {
    let b = img.border as isize;
    if x0 < -b
        || y0 < -b
        || x0 + span as isize + 1 > img.width as isize + b
        || y0 + n as isize + 1 > img.height as isize + b
    {
        return None;
    }
    let i = img.index(x0, y0);
    // Highest element read: row n, column span.
    assert!(i + n * img.stride + span < img.data.len());
    Some(i)
}

pub(super) use super::lanes::*;

/// What every point of one level shares in [`Batch`]: the previous frame's level (template
/// `I`, `gx`, `gy`), the current frame's image, the iteration settings, the lane chunks of a
/// window row and of its residual block's rows (see [`residual_span`]), and the lane masks of
/// their last chunks.
struct IterCtx<'a> {
    prev: &'a PyramidLevel,
    cur: &'a PaddedImage,
    k: IterSettings,
    /// Window side `n = 2r + 1` and lane chunks per window row.
    n: usize,
    nch: usize,
    /// The residual's columns (and rows) `rx .. rx + rn` of the window, in `rnch` chunks
    /// (`rspan` lanes) per row.
    rx: usize,
    rn: usize,
    rnch: usize,
    rspan: usize,
    /// Columns of a window's block that are read: `max(span, rx + rspan)`.
    reach: usize,
    /// Lane masks of the last chunk of a window row and of the residual's columns.
    tail: [f32; MAX_LANES],
    rtail: [f32; MAX_LANES],
    /// The cells `(x, y)` whose block ([`block_start`]) lies in the current frame's buffer:
    /// `cell_lo ≤ x ≤ cell_hi[0]`, `cell_lo ≤ y ≤ cell_hi[1]` (as f32: whole numbers, exact);
    /// and the buffer index of cell `(0, 0)`'s block (may be negative).
    cell_lo: f32,
    cell_hi: [f32; 2],
    cell0: isize,
    /// The shortest of the previous level's buffers (bounds of the template windows).
    prev_len: usize,
}

impl<'a> IterCtx<'a> {
    /// # Panics
    /// If the levels' strides differ or `lanes` exceeds [`MAX_LANES`] (caller bugs).
    fn new(prev: &'a PyramidLevel, cur: &'a PaddedImage, k: IterSettings, lanes: usize) -> Self {
        let n = 2 * k.r + 1;
        let nch = n.div_ceil(lanes);
        let (rx, rn) = residual_span(k.r);
        let rnch = rn.div_ceil(lanes);
        assert!(prev.gx.stride == cur.stride && prev.gy.stride == cur.stride);
        assert!(prev.img.stride == cur.stride);
        assert!(lanes <= MAX_LANES);
        let (span, rspan) = (nch * lanes, rnch * lanes);
        let mask = |used: usize, span: usize| {
            std::array::from_fn(|q| {
                if q < lanes && span - lanes + q < used {
                    1.0
                } else {
                    0.0
                }
            })
        };
        let reach = span.max(rx + rspan);
        // `block_start`'s test for the block of cell (x, y), top-left (x − r, y − r):
        // −b ≤ x − r, x − r + reach + 1 ≤ w + b, and the same for y with n rows.
        let (r, b, st) = (k.r as isize, cur.border as isize, cur.stride as isize);
        let cell_hi = [
            cur.width as isize + b - reach as isize - 1 + r,
            cur.height as isize + b - n as isize - 1 + r,
        ];
        Self {
            prev,
            cur,
            k,
            n,
            nch,
            rx,
            rn,
            rnch,
            rspan,
            reach,
            tail: mask(n, span),
            rtail: mask(rn, rspan),
            cell_lo: (r - b) as f32,
            cell_hi: cell_hi.map(|v| v as f32),
            cell0: (b - r) * st + (b - r),
            prev_len: prev
                .gx
                .data
                .len()
                .min(prev.gy.data.len())
                .min(prev.img.data.len()),
        }
    }
}

pub use super::residual_span;

/// Gauss–Newton iterations of up to eight points (inverse-compositional, see [`super::lk`]),
/// one point per vector lane: the template at whole pixel `(xk, yk)` of `prev`, inverse
/// tensor `inv`, template term `gt = Σ g·I` over the window, start `d`.
///
/// With `b = Σ_w g(w)·J(p + d + w) − gt` and `J` read bilinearly with one weight set for the
/// whole window (`d = ⌊d⌋ + (fx, fy)`), `b` is the same weighted sum of four whole-pixel
/// correlations, `Σ_w g·J(p + d + w) = Σ_{a,b∈{0,1}} w_ab(fx, fy)·S_ab(⌊d⌋)` with
/// `S_ab = Σ_w g(w)·J(p + ⌊d⌋ + (a, b) + w)` and `w_00 = (1−fx)(1−fy)`, `w_10 = fx(1−fy)`,
/// `w_01 = (1−fx)fy`, `w_11 = fx·fy`. So a point's window is read ([`correlate`]) only when
/// its `⌊d⌋` changes; the sub-pixel steps that follow (most iterations) are a few arithmetic
/// operations — but one long dependency chain (floor, weights, `b`, the update, the
/// convergence test) with data-dependent exits. Run for one point at a time that chain left the
/// CPU waiting and mispredicting; here the eight points' steps are the eight lanes of one
/// vector, with the exits as lane masks. Every lane does exactly the arithmetic, in the same
/// order, that the point would alone, so the flow is the same to the bit. The residual
/// `Σ|J − I|` (final level) is not linear in `J`; it is one extra window pass at the last
/// iteration's position ([`residual`]).
struct Batch {
    /// Lanes in use (bits).
    used: u8,
    xk: [f32; 8],
    yk: [f32; 8],
    /// First index of each template window in the previous level's buffers.
    t0: [usize; 8],
    inv: [[f32; 8]; 3],
    gt: [[f32; 8]; 2],
    du: [f32; 8],
    dv: [f32; 8],
    /// The previous update (oscillation test).
    pdx: [f32; 8],
    pdy: [f32; 8],
    /// Squared length of the last update (∞ before the first).
    last2: [f32; 8],
    /// The integer cell of each lane's correlations (bit set in `has_cell` once read), the
    /// correlations `sc[q][lane]` (S00, S10, S01, S11 of gx, then of gy), the block's first
    /// index and the fractional position of the last iteration.
    cell: [[f32; 8]; 2],
    has_cell: u8,
    sc: [[f32; 8]; 8],
    last_c0: [usize; 8],
    last_f: [[f32; 8]; 2],
    converged: u8,
    lost: [Option<FlowStatus>; 8],
}

impl Batch {
    fn new() -> Self {
        Self {
            used: 0,
            xk: [0.0; 8],
            yk: [0.0; 8],
            t0: [0; 8],
            inv: [[0.0; 8]; 3],
            gt: [[0.0; 8]; 2],
            du: [0.0; 8],
            dv: [0.0; 8],
            pdx: [0.0; 8],
            pdy: [0.0; 8],
            last2: [f32::INFINITY; 8],
            cell: [[0.0; 8]; 2],
            has_cell: 0,
            sc: [[0.0; 8]; 8],
            last_c0: [0; 8],
            last_f: [[0.0; 8]; 2],
            converged: 0,
            lost: [None; 8],
        }
    }

    /// Puts a point at `(xk, yk)` starting from `d` into lane `q`.
    ///
    /// # Panics
    /// If the template window (rows 0..n, columns 0..span) leaves the previous level's
    /// buffers (a caller bug: the border is sized for it).
    fn add(
        &mut self,
        c: &IterCtx,
        q: usize,
        (xk, yk): (isize, isize),
        inv: [f32; 3],
        gt: (f32, f32),
        d: (f32, f32),
    ) {
        let r = c.k.r as isize;
        let t0 = c.prev.gx.index(xk - r, yk - r);
        assert!(t0 + (c.n - 1) * c.cur.stride + c.reach <= c.prev_len);
        self.used |= 1 << q;
        (self.xk[q], self.yk[q], self.t0[q]) = (xk as f32, yk as f32, t0);
        for (a, v) in self.inv.iter_mut().zip(inv) {
            a[q] = v;
        }
        (self.gt[0][q], self.gt[1][q]) = gt;
        (self.du[q], self.dv[q]) = d;
        (self.pdx[q], self.pdy[q], self.last2[q]) = (0.0, 0.0, f32::INFINITY);
        self.has_cell &= !(1 << q);
        self.converged &= !(1 << q);
        self.lost[q] = None;
    }

    /// Up to `max_iterations` Gauss–Newton steps of every used lane.
    ///
    /// # Safety
    /// The CPU must support `V`'s features (and so `V::B`'s), and `c` must be built for `V`.
    #[inline(always)]
    unsafe fn iterate<V: Vf>(&mut self, c: &IterCtx) {
        let eps2 = c.k.epsilon * c.k.epsilon;
        let mut act = self.used;
        // SAFETY (whole body): plain lane arithmetic on arrays of 8; CPU features: caller.
        unsafe {
            let (xk, yk) = (V::B::ld(self.xk.as_ptr()), V::B::ld(self.yk.as_ptr()));
            let inv = self.inv.map(|a| V::B::ld(a.as_ptr()));
            let gt = self.gt.map(|a| V::B::ld(a.as_ptr()));
            let (lim, big) = (V::B::splat(1e7), V::B::splat(f32::MAX));
            let (one, half) = (V::B::splat(1.0), V::B::splat(0.5));
            let eps2v = V::B::splat(eps2);
            let mut du = V::B::ld(self.du.as_ptr());
            let mut dv = V::B::ld(self.dv.as_ptr());
            let mut pdx = V::B::ld(self.pdx.as_ptr());
            let mut pdy = V::B::ld(self.pdy.as_ptr());
            let mut last2 = V::B::ld(self.last2.as_ptr());
            let mut lfx = V::B::ld(self.last_f[0].as_ptr());
            let mut lfy = V::B::ld(self.last_f[1].as_ptr());
            for it in 0..c.k.max_iterations {
                if act == 0 {
                    break;
                }
                let (qx, qy) = (V::B::add(xk, du), V::B::add(yk, dv));
                // Non-finite or absurd positions (|q| ≤ 1e7 is false for NaN too).
                let ok = V::B::le_bits(V::B::abs(qx), lim) & V::B::le_bits(V::B::abs(qy), lim);
                for q in lanes(act & !ok) {
                    self.lost[q] = Some(FlowStatus::NonFinite);
                }
                act &= ok;
                let (fx0, fy0) = (V::B::floor(qx), V::B::floor(qy));
                // Lanes whose cell changed read their window (the block and its bounds check
                // change only with the cell).
                let same = self.has_cell
                    & V::B::eq_bits(fx0, V::B::ld(self.cell[0].as_ptr()))
                    & V::B::eq_bits(fy0, V::B::ld(self.cell[1].as_ptr()));
                let read = act & !same;
                if read != 0 {
                    let (mut fxa, mut fya) = ([0.0f32; 8], [0.0f32; 8]);
                    fx0.st(&mut fxa);
                    fy0.st(&mut fya);
                    // The blocks inside the buffer (`block_start`'s test, on all lanes at once).
                    let (lo, hx, hy) = (
                        V::B::splat(c.cell_lo),
                        V::B::splat(c.cell_hi[0]),
                        V::B::splat(c.cell_hi[1]),
                    );
                    let inside = V::B::le_bits(lo, fx0)
                        & V::B::le_bits(fx0, hx)
                        & V::B::le_bits(lo, fy0)
                        & V::B::le_bits(fy0, hy);
                    for q in lanes(read & !inside) {
                        self.lost[q] = Some(FlowStatus::OutOfImage);
                    }
                    act &= !(read & !inside);
                    for q in lanes(read & inside) {
                        let (ix, iy) = (fxa[q] as isize, fya[q] as isize);
                        let c0 = (c.cell0 + iy * c.cur.stride as isize + ix) as usize;
                        // Highest element read: row n, column `reach` of the block.
                        assert!(c0 + c.n * c.cur.stride + c.reach < c.cur.data.len());
                        (self.cell[0][q], self.cell[1][q]) = (fxa[q], fya[q]);
                        self.has_cell |= 1 << q;
                        self.last_c0[q] = c0;
                        // SAFETY: `c0` is checked above (`block_start`'s test), `t0` by `add`.
                        let sc = correlate::<V>(c, self.t0[q], c0);
                        for (row, v) in self.sc.iter_mut().zip(sc) {
                            row[q] = v;
                        }
                    }
                }
                let (fx, fy) = (V::B::sub(qx, fx0), V::B::sub(qy, fy0));
                lfx = V::B::select(act, fx, lfx);
                lfy = V::B::select(act, fy, lfy);
                let (gx, gy) = (V::B::sub(one, fx), V::B::sub(one, fy));
                let w = [
                    V::B::mul(gx, gy),
                    V::B::mul(fx, gy),
                    V::B::mul(gx, fy),
                    V::B::mul(fx, fy),
                ];
                let sc = self.sc.map(|a| V::B::ld(a.as_ptr()));
                // Σ w·S in the order a single point sums it: ((w0·S0 + w1·S1) + w2·S2) + w3·S3.
                let wsum = |o: usize| {
                    let a = V::B::add(V::B::mul(w[0], sc[o]), V::B::mul(w[1], sc[o + 1]));
                    let a = V::B::add(a, V::B::mul(w[2], sc[o + 2]));
                    V::B::add(a, V::B::mul(w[3], sc[o + 3]))
                };
                let (bx, by) = (V::B::sub(wsum(0), gt[0]), V::B::sub(wsum(4), gt[1]));
                // −x as (−1)·x: exact, sign of zero included (0 − x would turn −0 into +0).
                let neg = V::B::splat(-1.0);
                let dx = V::B::mul(neg, V::B::add(V::B::mul(inv[0], bx), V::B::mul(inv[1], by)));
                let dy = V::B::mul(neg, V::B::add(V::B::mul(inv[1], bx), V::B::mul(inv[2], by)));
                let ok = V::B::le_bits(V::B::abs(dx), big) & V::B::le_bits(V::B::abs(dy), big);
                for q in lanes(act & !ok) {
                    self.lost[q] = Some(FlowStatus::NonFinite);
                }
                act &= ok;
                du = V::B::select(act, V::B::add(du, dx), du);
                dv = V::B::select(act, V::B::add(dv, dy), dv);
                let len2 = V::B::add(V::B::mul(dx, dx), V::B::mul(dy, dy));
                last2 = V::B::select(act, len2, last2);
                let conv = act & V::B::lt_bits(len2, eps2v);
                // Oscillation between two positions: take the midpoint and stop (as OpenCV
                // does).
                let (sx2, sy2) = (V::B::add(dx, pdx), V::B::add(dy, pdy));
                let osc_len = V::B::add(V::B::mul(sx2, sx2), V::B::mul(sy2, sy2));
                let osc = if it > 0 {
                    act & !conv & V::B::lt_bits(osc_len, eps2v)
                } else {
                    0
                };
                du = V::B::select(osc, V::B::sub(du, V::B::mul(half, dx)), du);
                dv = V::B::select(osc, V::B::sub(dv, V::B::mul(half, dy)), dv);
                self.converged |= conv | osc;
                act &= !(conv | osc);
                pdx = V::B::select(act, dx, pdx);
                pdy = V::B::select(act, dy, pdy);
            }
            du.st(&mut self.du);
            dv.st(&mut self.dv);
            pdx.st(&mut self.pdx);
            pdy.st(&mut self.pdy);
            last2.st(&mut self.last2);
            lfx.st(&mut self.last_f[0]);
            lfy.st(&mut self.last_f[1]);
        }
    }

    /// The outcome of lane `q`; `abs_sum` is its residual when the caller computed it.
    fn track(&self, q: usize, abs_sum: f32) -> Track {
        Track {
            du: self.du[q],
            dv: self.dv[q],
            converged: self.converged >> q & 1 == 1,
            lost: self.lost[q],
            last_step: self.last2[q].sqrt(),
            abs_sum,
        }
    }
}

/// The lanes (bit positions) set in `m`, lowest first (one step per set bit).
#[inline(always)]
fn lanes(mut m: u8) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (m != 0).then(|| {
            let q = m.trailing_zeros() as usize;
            m &= m - 1;
            q
        })
    })
}

/// The eight correlations `S_ab` of gx and gy (see [`Batch`]) between the template window
/// at `t0` of `c.prev` and the current frame's block at `c0`.
///
/// # Safety
/// The CPU must support `V`'s features; `t0` and `c0` must be checked (rows 0..=n, columns
/// 0..=span of the current frame's block; rows 0..n, columns 0..span of the template).
#[inline(always)]
unsafe fn correlate<V: Vf>(c: &IterCtx, t0: usize, c0: usize) -> [f32; 8] {
    let l = V::L;
    let (n, st) = (c.n, c.cur.stride);
    let (gxp, gyp) = (c.prev.gx.data.as_ptr(), c.prev.gy.data.as_ptr());
    let jp = c.cur.data.as_ptr();
    // SAFETY: the reads lie in the checked blocks (see above).
    unsafe {
        let tailv = V::ld(c.tail.as_ptr());
        let mut tot = [V::zero(); 8];
        for ch in 0..c.nch {
            let o = ch * l;
            let mut s = [V::zero(); 8];
            let row = |w: usize| -> (V, V) {
                let p = c0 + w * st + o;
                (V::ld(jp.add(p)), V::ld(jp.add(p + 1)))
            };
            let (mut a0, mut a1) = row(0);
            for wy in 0..n {
                let (b0, b1) = row(wy + 1);
                let to = t0 + wy * st + o;
                let (gx, gy) = (V::ld(gxp.add(to)), V::ld(gyp.add(to)));
                s[0] = V::fma(gx, a0, s[0]);
                s[1] = V::fma(gx, a1, s[1]);
                s[2] = V::fma(gx, b0, s[2]);
                s[3] = V::fma(gx, b1, s[3]);
                s[4] = V::fma(gy, a0, s[4]);
                s[5] = V::fma(gy, a1, s[5]);
                s[6] = V::fma(gy, b0, s[6]);
                s[7] = V::fma(gy, b1, s[7]);
                (a0, a1) = (b0, b1);
            }
            let last = ch + 1 == c.nch;
            for (t, v) in tot.iter_mut().zip(s) {
                *t = V::add(*t, if last { V::mul(v, tailv) } else { v });
            }
        }
        V::hsum8(tot)
    }
}

/// `Σ|J − I|` over the residual's block ([`residual_span`]) of a point's window at its last
/// iteration position (bilinear J as a horizontal blend per row, then a vertical blend of two
/// rows), masked to the image: `mask_stride` 0 means an interior window (every row of the
/// block all ones but past its columns, `rtail`), else `mask` holds one row of `rspan` weights
/// per row of the block.
///
/// # Safety
/// The CPU must support `V`'s features; the point must have read a cell (`cell` is some),
/// and `mask` must hold `rn` rows of `mask_stride` (when not 0).
#[inline(always)]
unsafe fn residual<V: Vf>(
    c: &IterCtx,
    t0: usize,
    c0: usize,
    (fx, fy): (f32, f32),
    mask: &[f32],
    mask_stride: usize,
) -> f32 {
    let l = V::L;
    let st = c.cur.stride;
    // The block's rows and columns are the same span of the window: rows rx .. rx + rn.
    let (ry, rn) = (c.rx, c.rn);
    assert!(mask_stride == 0 || (rn - 1) * mask_stride + c.rspan <= mask.len());
    let (tp, mp) = (c.prev.img.data.as_ptr(), mask.as_ptr());
    let jp = c.cur.data.as_ptr();
    // SAFETY: the reads lie in the blocks checked by `Batch::add` and `block_start` (the
    // residual's block lies inside the window's), and the mask rows by the assert above.
    unsafe {
        let tailv = V::ld(c.rtail.as_ptr());
        let (fxv, fyv) = (V::splat(fx), V::splat(fy));
        let ones = V::splat(1.0);
        let mut ra = V::zero();
        for ch in 0..c.rnch {
            // Window column of the chunk's first lane, and its mask column.
            let (o, mo) = (c.rx + ch * l, ch * l);
            let mrow = if ch + 1 == c.rnch { tailv } else { ones };
            let hrow = |w: usize| -> V {
                let q = c0 + w * st + o;
                let a = V::ld(jp.add(q));
                V::fma(fxv, V::sub(V::ld(jp.add(q + 1)), a), a)
            };
            let (mut r0, mut r1) = (V::zero(), V::zero());
            // |J − I|·mask of window row w (row w − ry of the block), accumulated into r.
            let term = |r: V, jw: V, w: usize| -> V {
                let e = V::abs(V::sub(jw, V::ld(tp.add(t0 + w * st + o))));
                let m = if mask_stride == 0 {
                    mrow
                } else {
                    V::ld(mp.add((w - ry) * mask_stride + mo))
                };
                V::fma(e, m, r)
            };
            let end = ry + rn;
            let mut h0 = hrow(ry);
            let mut wy = ry;
            while wy + 2 <= end {
                let h1 = hrow(wy + 1);
                let h2 = hrow(wy + 2);
                r0 = term(r0, V::fma(fyv, V::sub(h1, h0), h0), wy);
                r1 = term(r1, V::fma(fyv, V::sub(h2, h1), h1), wy + 1);
                h0 = h2;
                wy += 2;
            }
            if wy < end {
                let h1 = hrow(wy + 1);
                r0 = term(r0, V::fma(fyv, V::sub(h1, h0), h0), wy);
            }
            ra = V::add(ra, V::add(r0, r1));
        }
        V::hsum(ra)
    }
}

/// Points iterated together, one per lane (see [`Batch`]).
const BATCH: usize = 8;

pub use crate::vision::simd::{
    Calibration, Kernel, KernelReport, KernelTiming, calibration, kernel_report,
};

pub use super::calibrate::*;

/// Reusable buffers of the grid solver.
#[derive(Debug, Default)]
pub struct GridSolver {
    /// Which point kernel to run (default: the best the CPU supports).
    pub kernel: Kernel,
    // Per grid point of the level being solved.
    pub(super) du: Vec<f32>,
    pub(super) dv: Vec<f32>,
    pub(super) inv: Vec<[f32; 3]>,
    pub(super) gt: Vec<(f32, f32)>,
    pub(super) st: Vec<FlowStatus>,
    pub(super) res: Vec<f32>,
    // The coarser level's solution (initialises the finer one), and the interpolation weights
    // of the finer grid's columns.
    pub(super) cu: Vec<f32>,
    pub(super) cv: Vec<f32>,
    pub(super) wx: Vec<(usize, usize, f32)>,
    /// Thread bands of a level (≥ 1; `lk.threads`) and each band's scratch.
    pub threads: usize,
    pub(super) scratch: Vec<Scratch>,
    /// Tests only: the NEON kernel with unfused multiply-adds (see [`vn`]).
    #[cfg(all(test, target_arch = "aarch64"))]
    neon_unfused: bool,
}

impl GridSolver {
    /// A solver running kernel `k` (see [`Kernel::resolve`]).
    pub fn with_kernel(k: Kernel) -> Self {
        Self {
            kernel: k,
            threads: 1,
            ..Self::default()
        }
    }

    /// Grid flow over the whole image through all pyramid levels.
    pub fn grid_flow(
        &mut self,
        prev: &Pyramid,
        cur: &Pyramid,
        p: &LkParams,
        out: &mut FlowField,
        status: &mut Vec<FlowStatus>,
        residual: &mut Vec<f32>,
    ) {
        let nl = prev.len().min(cur.len());
        if nl == 0 {
            out.reset(0, 0, 0.0, 0.0, p.grid_step as f32);
            status.clear();
            residual.clear();
            return;
        }
        let mut coarse: Option<Grid> = None;
        for l in (0..nl).rev() {
            let pl = &prev.levels()[l];
            // Coarse levels only initialise the finer ones: a grid spaced at the window's
            // half-width (windows still overlap ≥ 4×) is dense enough to interpolate from.
            let step = if l == 0 {
                p.grid_step
            } else {
                p.grid_step.max(p.radius())
            };
            let g = Grid::covering(pl.img.width, pl.img.height, step);
            self.du.clear();
            self.dv.clear();
            match coarse {
                None => {
                    self.du.resize(g.len(), 0.0);
                    self.dv.resize(g.len(), 0.0);
                }
                Some(gc) => {
                    // The bilinear weights are separable: one per column and one per row.
                    self.wx.clear();
                    self.wx.extend((0..g.cols).map(|i| {
                        let x = 0.5 * g.position(i, 0).0 as f32;
                        axis_weight(&gc, x, gc.x0, gc.cols)
                    }));
                    self.du.resize(g.len(), 0.0);
                    self.dv.resize(g.len(), 0.0);
                    let rows = self.du.chunks_exact_mut(g.cols.max(1));
                    let rows = rows.zip(self.dv.chunks_exact_mut(g.cols.max(1)));
                    for (j, (du, dv)) in rows.enumerate() {
                        let y = 0.5 * g.position(0, j).1 as f32;
                        let wy = axis_weight(&gc, y, gc.y0, gc.rows);
                        let (cu, cv) = (
                            CoarseRows::new(&gc, &self.cu, wy),
                            CoarseRows::new(&gc, &self.cv, wy),
                        );
                        for ((u, v), &wx) in du.iter_mut().zip(dv.iter_mut()).zip(&self.wx) {
                            *u = 2.0 * cu.at(wx);
                            *v = 2.0 * cv.at(wx);
                        }
                    }
                }
            }
            self.solve_level(pl, &cur.levels()[l].img, &g, p, l == 0);
            if l > 0 {
                std::mem::swap(&mut self.du, &mut self.cu);
                std::mem::swap(&mut self.dv, &mut self.cv);
                coarse = Some(g);
            } else {
                self.finish(pl, &g, p, out, status, residual);
            }
        }
    }

    /// Full-resolution flow on `grid`, initialised from `init` (valid vectors interpolated).
    #[allow(clippy::too_many_arguments)]
    pub fn region_flow(
        &mut self,
        prev: &Pyramid,
        cur: &Pyramid,
        p: &LkParams,
        grid: &Grid,
        init: &FlowField,
        out: &mut FlowField,
        status: &mut Vec<FlowStatus>,
        residual: &mut Vec<f32>,
    ) {
        if prev.is_empty() || cur.is_empty() {
            out.reset(0, 0, 0.0, 0.0, grid.step as f32);
            status.clear();
            residual.clear();
            return;
        }
        self.du.clear();
        self.dv.clear();
        for j in 0..grid.rows {
            for i in 0..grid.cols {
                let (x, y) = grid.position(i, j);
                let (u, v) = interp_valid(init, x as f32, y as f32);
                self.du.push(u);
                self.dv.push(v);
            }
        }
        let pl = &prev.levels()[0];
        self.solve_level(pl, &cur.levels()[0].img, grid, p, true);
        self.finish(pl, grid, p, out, status, residual);
    }

    /// Final checks at full resolution and output.
    fn finish(
        &self,
        pl: &PyramidLevel,
        g: &Grid,
        p: &LkParams,
        out: &mut FlowField,
        status: &mut Vec<FlowStatus>,
        residual: &mut Vec<f32>,
    ) {
        out.reset(g.cols, g.rows, g.x0 as f32, g.y0 as f32, g.step as f32);
        let np = g.len();
        if np == 0 {
            status.clear();
            residual.clear();
            return;
        }
        // The solved values as they are; only the status is re-examined below.
        out.u.copy_from_slice(&self.du[..np]);
        out.v.copy_from_slice(&self.dv[..np]);
        residual.clear();
        residual.extend_from_slice(&self.res[..np]);
        status.clear();
        status.extend_from_slice(&self.st[..np]);
        let (w, h) = ((pl.img.width - 1) as f32, (pl.img.height - 1) as f32);
        let rows = status
            .chunks_exact_mut(g.cols)
            .zip(out.valid.chunks_exact_mut(g.cols));
        for (j, (srow, vrow)) in rows.enumerate() {
            let y = g.position(0, j).1 as f32;
            let k0 = j * g.cols;
            let (us, vs) = (&out.u[k0..k0 + g.cols], &out.v[k0..k0 + g.cols]);
            let rs = &residual[k0..k0 + g.cols];
            for (i, (s, valid)) in srow.iter_mut().zip(vrow.iter_mut()).enumerate() {
                if *s == FlowStatus::Valid {
                    let x = g.position(i, 0).0 as f32;
                    let (u, v, r) = (us[i], vs[i], rs[i]);
                    *s = if !(u.is_finite() && v.is_finite() && r.is_finite()) {
                        FlowStatus::NonFinite
                    } else if x + u < 0.0 || y + v < 0.0 || x + u > w || y + v > h {
                        FlowStatus::OutOfImage
                    } else if r > p.max_residual {
                        FlowStatus::LargeResidual
                    } else {
                        FlowStatus::Valid
                    };
                }
                *valid = *s == FlowStatus::Valid;
            }
        }
    }

    /// Solves one level: `self.du/dv` hold the initial displacements (level pixels) on entry
    /// and the solution on exit; `self.st` the status, `self.res` the mean absolute residuals
    /// (computed at the final level only). With `threads` > 1 and enough grid rows, the rows
    /// are split into that many bands, one per thread (every point is solved alone, so the
    /// flow is the same to the bit however it is split).
    fn solve_level(
        &mut self,
        pl: &PyramidLevel,
        ci: &PaddedImage,
        g: &Grid,
        p: &LkParams,
        final_level: bool,
    ) {
        let np = g.len();
        if np == 0 {
            self.st.clear();
            self.res.clear();
            return;
        }
        self.du.resize(np, 0.0);
        self.dv.resize(np, 0.0);
        self.inv.clear();
        self.inv.resize(np, [0.0; 3]);
        self.gt.clear();
        self.gt.resize(np, (0.0, 0.0));
        self.st.clear();
        self.st.resize(np, FlowStatus::LowEigenvalue);
        self.res.clear();
        self.res.resize(np, f32::NAN);
        let kernel = self.kernel.resolve();
        #[cfg(all(test, target_arch = "aarch64"))]
        let kernel = (kernel, self.neon_unfused);
        let lv = Level {
            pl,
            ci,
            g,
            p,
            final_level,
        };
        // Bands of at least MIN_BAND_ROWS grid rows (a thread costs tens of µs to start).
        let bands = self.threads.clamp(1, (g.rows / MIN_BAND_ROWS).max(1));
        if self.scratch.len() < bands {
            self.scratch.resize_with(bands, Scratch::default);
        }
        if bands == 1 {
            // The usual case, without the bands' list (the frame path allocates nothing).
            let mut out = Rows {
                j0: 0,
                j1: g.rows,
                du: &mut self.du[..np],
                dv: &mut self.dv[..np],
                inv: &mut self.inv[..],
                gt: &mut self.gt[..],
                st: &mut self.st[..],
                res: &mut self.res[..],
            };
            solve_rows(kernel, &mut self.scratch[0], &mut out, &lv);
            return;
        }
        let mut outs = Vec::with_capacity(bands);
        let (mut du, mut dv) = (&mut self.du[..np], &mut self.dv[..np]);
        let (mut inv, mut gt) = (&mut self.inv[..], &mut self.gt[..]);
        let (mut st, mut res) = (&mut self.st[..], &mut self.res[..]);
        for b in 0..bands {
            let (j0, j1) = (g.rows * b / bands, g.rows * (b + 1) / bands);
            let n = (j1 - j0) * g.cols;
            outs.push(Rows {
                j0,
                j1,
                du: take_front(&mut du, n),
                dv: take_front(&mut dv, n),
                inv: take_front(&mut inv, n),
                gt: take_front(&mut gt, n),
                st: take_front(&mut st, n),
                res: take_front(&mut res, n),
            });
        }
        let scratch = &mut self.scratch[..bands];
        let lv = &lv;
        std::thread::scope(|sc| {
            let mut work = scratch.iter_mut().zip(outs.iter_mut());
            let first = work.next();
            for (scr, out) in work {
                sc.spawn(move || solve_rows(kernel, scr, out, lv));
            }
            if let Some((scr, out)) = first {
                solve_rows(kernel, scr, out, lv);
            }
        });
    }
}

/// Scratch of one solver thread: the tensor sums of [`super::tensors`] and the residual mask.
#[derive(Debug, Default)]
pub(super) struct Scratch {
    /// The next row block the blocked tensor sums will fill (see `tensors_blocked`).
    pub(super) rb_next: usize,
    // Column sums (and their prefix sums) of the gradient products for one grid row.
    pub(super) c0: Vec<f32>,
    pub(super) c1: Vec<f32>,
    pub(super) c2: Vec<f32>,
    pub(super) c3: Vec<f32>,
    pub(super) c4: Vec<f32>,
    pub(super) p0: Vec<f64>,
    pub(super) p1: Vec<f64>,
    pub(super) p2: Vec<f64>,
    pub(super) p3: Vec<f64>,
    pub(super) p4: Vec<f64>,
    // Blocked tensors: a ring of `n/step` row-block column sums (5 products × row width
    // each) and the column-block sums of one grid row.
    pub(super) rb: Vec<f32>,
    pub(super) cb: Vec<[f32; 5]>,
    // Lane mask of one edge window's residual block (`rn` rows × `rspan` padded columns).
    pub(super) mask: Vec<f32>,
}

/// The per-point arrays of grid rows `j0 .. j1` (index `k − j0·cols` for grid point `k`),
/// which one thread solves.
pub(super) struct Rows<'a> {
    pub(super) j0: usize,
    pub(super) j1: usize,
    pub(super) du: &'a mut [f32],
    pub(super) dv: &'a mut [f32],
    pub(super) inv: &'a mut [[f32; 3]],
    pub(super) gt: &'a mut [(f32, f32)],
    pub(super) st: &'a mut [FlowStatus],
    pub(super) res: &'a mut [f32],
}

/// What every band of one level shares: the previous frame's level, the current frame's
/// image, the grid, the parameters, and whether it is full resolution (residuals computed).
#[derive(Clone, Copy)]
pub(super) struct Level<'a> {
    pub(super) pl: &'a PyramidLevel,
    pub(super) ci: &'a PaddedImage,
    pub(super) g: &'a Grid,
    pub(super) p: &'a LkParams,
    pub(super) final_level: bool,
}

/// The first `n` elements of `*s`, which keeps the rest.
fn take_front<'a, T>(s: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    let (a, rest) = std::mem::take(s).split_at_mut(n);
    *s = rest;
    a
}

/// Fewest grid rows per thread band.
const MIN_BAND_ROWS: usize = 16;

#[cfg(not(all(test, target_arch = "aarch64")))]
type KernelChoice = Kernel;
/// Tests on AArch64: the kernel and whether NEON runs unfused.
#[cfg(all(test, target_arch = "aarch64"))]
type KernelChoice = (Kernel, bool);

/// Solves the rows of `out` with the point kernel `kernel` (resolved: the CPU has it).
fn solve_rows(kernel: KernelChoice, scr: &mut Scratch, out: &mut Rows, lv: &Level) {
    #[cfg(all(test, target_arch = "aarch64"))]
    let (kernel, unfused) = kernel;
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `resolve` picks AVX-512 only when the CPU supports AVX-512F, AVX2, FMA.
        Kernel::Avx512 => unsafe { rows_avx512(scr, out, lv) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `resolve` picks AVX2 only when the CPU supports AVX2 and FMA.
        Kernel::Avx2 => unsafe { rows_avx2(scr, out, lv) },
        #[cfg(target_arch = "aarch64")]
        Kernel::Neon => {
            #[cfg(all(test, target_arch = "aarch64"))]
            if unfused {
                // SAFETY: as below.
                unsafe { rows_neon::<false>(scr, out, lv) };
                return;
            }
            // SAFETY: `resolve` picks NEON only when the CPU has it (the AArch64 baseline).
            unsafe { rows_neon::<true>(scr, out, lv) }
        }
        // SAFETY: the portable vector needs no CPU features.
        _ => unsafe { rows_impl::<P8>(scr, out, lv) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn rows_avx512(scr: &mut Scratch, out: &mut Rows, lv: &Level) {
    unsafe { rows_impl::<vx::Z>(scr, out, lv) };
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_avx2(scr: &mut Scratch, out: &mut Rows, lv: &Level) {
    unsafe { rows_impl::<vx::Y>(scr, out, lv) };
}

/// The NEON kernel (`FUSED`: its multiply-adds fused, as it runs; unfused for the
/// bit-for-bit test against the portable kernel, see [`vn`]).
///
/// # Safety
/// The CPU must have NEON.
#[cfg(target_arch = "aarch64")]
#[target_feature(enable = "neon")]
unsafe fn rows_neon<const FUSED: bool>(scr: &mut Scratch, out: &mut Rows, lv: &Level) {
    unsafe { rows_impl::<vn::N<FUSED>>(scr, out, lv) };
}

/// The points of grid rows `out.j0 .. out.j1` of one level (the arrays of `out` sized for
/// them): their tensors a few rows at a time, then their Gauss–Newton iterations in batches.
///
/// # Safety
/// The CPU must support `V`'s features.
#[inline(always)]
unsafe fn rows_impl<V: Vf>(scr: &mut Scratch, out: &mut Rows, lv: &Level) {
    let &Level {
        pl,
        ci,
        g,
        p,
        final_level,
    } = lv;
    let r = p.radius();
    let k = IterSettings {
        r,
        max_iterations: p.max_iterations,
        epsilon: p.epsilon,
    };
    let limit = p.non_convergence_step();
    let (w, h) = (pl.img.width as isize, pl.img.height as isize);
    let ri = r as isize;
    let ctx = IterCtx::new(pl, ci, k, V::L);
    // Residual masks of edge windows: one row of `rspan` weights per row of the residual's
    // block; `rh` is the block's half-width.
    let (rx, rn, rspan) = (ctx.rx, ctx.rn, ctx.rspan);
    let rh = (rn / 2) as isize;
    scr.mask.clear();
    scr.mask.resize(rn * rspan, 0.0);
    // Batches of up to BATCH points (grid order, LowEigenvalue points skipped), one per
    // lane.
    let mut idx = [0usize; BATCH];
    let mut batch = Batch::new();
    let base = out.j0 * g.cols;
    let np = out.j1 * g.cols;
    let mut next = base;
    // Grid column and row of `next` (counted, not divided out of it).
    let (mut gi, mut gj) = (0, out.j0);
    // A few grid rows at a time: their tensors, then their points, while the rows'
    // gradients are still in cache (the tensor pass over the whole level first, then the
    // points, read every gradient from memory twice).
    let chunk = TENSOR_ROWS.max(1);
    let mut end = base;
    while next < np {
        if next == end {
            let j0 = end / g.cols;
            let j1 = (j0 + chunk).min(out.j1);
            // SAFETY: the caller guarantees V's CPU features.
            unsafe { scr.tensors::<V>(lv, j0..j1, out) };
            end = j1 * g.cols;
        }
        let mut nb = 0;
        batch.used = 0;
        while nb < BATCH && next < end {
            let kk = next;
            let (x, y) = g.position(gi, gj);
            next += 1;
            gi += 1;
            if gi == g.cols {
                (gi, gj) = (0, gj + 1);
            }
            if out.st[kk - base] == FlowStatus::LowEigenvalue {
                continue;
            }
            let d = (out.du[kk - base], out.dv[kk - base]);
            idx[nb] = kk;
            batch.add(
                &ctx,
                nb,
                (x as isize, y as isize),
                out.inv[kk - base],
                out.gt[kk - base],
                d,
            );
            nb += 1;
        }
        // SAFETY: the caller guarantees V's CPU features; `ctx` is V's.
        unsafe { batch.iterate::<V>(&ctx) };
        for (q, &kk) in idx[..nb].iter().enumerate() {
            // Whole pixels, stored exactly as f32 (|x| < 2²⁴).
            let (x, y) = (batch.xk[q] as isize, batch.yk[q] as isize);
            let has_cell = batch.has_cell >> q & 1 == 1;
            let abs_sum = if final_level && batch.lost[q].is_none() && has_cell {
                let interior = x - rh >= 0 && y - rh >= 0 && x + rh < w && y + rh < h;
                let (mask, mask_stride) = if interior {
                    (&scr.mask[..], 0)
                } else {
                    // The residual's block clipped to the image: the columns inside on the
                    // rows inside, nothing on the others.
                    let (cols, em) = scr.mask.split_at_mut(rspan);
                    for (c, m) in cols.iter_mut().enumerate() {
                        let xx = x - ri + (rx + c) as isize;
                        *m = if c < rn && xx >= 0 && xx < w {
                            1.0
                        } else {
                            0.0
                        };
                    }
                    // Row `wy` of the block is window row `rx + wy`.
                    let row_inside = |wy: usize| (0..h).contains(&(y - ri + (rx + wy) as isize));
                    for wy in 1..rn {
                        let row = &mut em[(wy - 1) * rspan..wy * rspan];
                        if row_inside(wy) {
                            row.copy_from_slice(cols);
                        } else {
                            row.fill(0.0);
                        }
                    }
                    if !row_inside(0) {
                        cols.fill(0.0);
                    }
                    (&scr.mask[..], rspan)
                };
                let f = (batch.last_f[0][q], batch.last_f[1][q]);
                let (t0, c0) = (batch.t0[q], batch.last_c0[q]);
                // SAFETY: as above; the point read a cell, `mask` has rn rows.
                unsafe { residual::<V>(&ctx, t0, c0, f, mask, mask_stride) }
            } else {
                f32::NAN
            };
            let t = batch.track(q, abs_sum);
            match t.lost {
                // A lost point keeps its initial value (a smooth guess for its neighbours
                // at the next level).
                Some(s) => out.st[kk - base] = s,
                None => {
                    out.du[kk - base] = t.du;
                    out.dv[kk - base] = t.dv;
                    out.st[kk - base] = if t.converged || t.last_step < limit {
                        FlowStatus::Valid
                    } else {
                        FlowStatus::NotConverged
                    };
                }
            }
            if final_level {
                let count = ((x + rh).min(w - 1) - (x - rh).max(0) + 1)
                    * ((y + rh).min(h - 1) - (y - rh).max(0) + 1);
                out.res[kk - base] = t.abs_sum / count.max(1) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_geometry() {
        let g = Grid::covering(640, 480, 5);
        assert_eq!((g.cols, g.rows, g.x0, g.y0), (128, 96, 2, 2));
        assert_eq!(g.x0 + (g.cols - 1) * g.step, 637);
        let g = Grid::covering(1, 1, 5);
        assert_eq!((g.cols, g.rows, g.x0, g.y0), (1, 1, 0, 0));
        let r = Grid::in_rect(100, 80, 10.2, -5.0, 20.0, 200.0, 2).unwrap();
        assert_eq!((r.x0, r.y0, r.cols, r.rows), (11, 0, 5, 40));
        assert!(Grid::in_rect(100, 80, 50.0, 10.0, 40.0, 20.0, 1).is_none());
        assert!(Grid::in_rect(100, 80, f32::NAN, 10.0, 40.0, 20.0, 1).is_none());
    }

    #[test]
    fn interpolation_is_exact_on_nodes_and_linear_between() {
        let g = Grid {
            x0: 2,
            y0: 3,
            step: 4,
            cols: 3,
            rows: 2,
        };
        let a: Vec<f32> = (0..6)
            .map(|k| ((k % 3) * 10 + (k / 3) * 100) as f32)
            .collect();
        assert_eq!(interp(&g, &a, 2.0, 3.0), 0.0);
        assert_eq!(interp(&g, &a, 10.0, 7.0), 120.0);
        assert!((interp(&g, &a, 4.0, 5.0) - 55.0).abs() < 1e-4);
        assert_eq!(interp(&g, &a, -50.0, -50.0), 0.0); // clamped
    }

    #[test]
    fn cell_bounds_are_block_start() {
        use crate::vision::pyramid::Pyramid;
        use crate::vision::{GreyImage, LkParams};
        let p = LkParams::default();
        let mut pyr = Pyramid::new();
        pyr.build(&GreyImage::new(37, 29), 1, p.border(), 8);
        let (pl, cur) = (&pyr.levels()[0], &pyr.levels()[0].img);
        let k = IterSettings {
            r: p.radius(),
            max_iterations: 1,
            epsilon: 0.01,
        };
        for lanes in [8, 16] {
            let c = IterCtx::new(pl, cur, k, lanes);
            let (r, b) = (k.r as isize, cur.border as isize);
            let (mut inside, mut outside) = (0, 0);
            for iy in -b - 3..cur.height as isize + b + 3 {
                for ix in -b - 3..cur.width as isize + b + 3 {
                    let (x, y) = (ix as f32, iy as f32);
                    let test =
                        c.cell_lo <= x && x <= c.cell_hi[0] && c.cell_lo <= y && y <= c.cell_hi[1];
                    let want = block_start(cur, ix - r, iy - r, c.n, c.reach);
                    assert_eq!(test, want.is_some(), "cell ({ix}, {iy}), {lanes} lanes");
                    if let Some(i) = want {
                        assert_eq!(i as isize, c.cell0 + iy * cur.stride as isize + ix);
                        inside += 1;
                    } else {
                        outside += 1;
                    }
                }
            }
            assert!(inside > 0 && outside > 0);
        }
    }

    /// `lk` over the pair `a → b`: its grid flow and its region flow in `[x0, x1] × [y0, y1]`
    /// at step 2.
    fn grid_and_region(
        lk: &mut crate::vision::LucasKanade,
        a: &crate::vision::GreyImage,
        b: &crate::vision::GreyImage,
        (x0, y0, x1, y1): (f32, f32, f32, f32),
    ) -> (crate::vision::FlowField, crate::vision::FlowField) {
        lk.push(a);
        lk.push(b);
        let mut grid = crate::vision::FlowField::default();
        lk.grid_flow(&mut grid);
        let mut patch = crate::vision::FlowField::default();
        lk.region_flow(x0, y0, x1, y1, 2.0, &mut patch);
        (grid, patch)
    }

    #[test]
    fn every_kernel_gives_the_same_flow() {
        use crate::sim::synthetic::{Texture, render_pair, standard_motion};
        use crate::vision::{LkParams, LucasKanade};
        let (w, h) = (160, 120);
        let pair = render_pair(&Texture::standard(3), w, h, standard_motion(w, h), 1.0, 5);
        let run = |k: Kernel| {
            let mut lk = LucasKanade::new(LkParams::default());
            lk.set_kernel(k);
            let (grid, patch) =
                grid_and_region(&mut lk, &pair.a, &pair.b, (40.0, 30.0, 100.0, 80.0));
            (grid, patch, lk.kernel())
        };
        let (g0, p0, k0) = run(Kernel::Portable);
        assert_eq!(k0, Kernel::Portable);
        assert!(g0.valid_count() > g0.len() * 8 / 10);
        let mut ran = 0;
        for k in [Kernel::Avx2, Kernel::Avx512, Kernel::Neon] {
            if !k.available() {
                eprintln!("SKIPPED: {} not available on this CPU", k.name());
                continue;
            }
            let (g, p, kr) = run(k);
            // The requested kernel really ran (no silent fallback to a narrower one).
            assert_eq!(kr, k);
            ran += 1;
            for (a, b) in [(&g0, &g), (&p0, &p)] {
                assert_eq!(a.len(), b.len());
                let mut differ = 0;
                for i in 0..a.len() {
                    if a.valid[i] != b.valid[i] {
                        differ += 1;
                    } else if a.valid[i] {
                        let e = crate::stats::max_or_nan([
                            (a.u[i] - b.u[i]).abs() as f64,
                            (a.v[i] - b.v[i]).abs() as f64,
                        ]);
                        assert!(e < 2e-3, "{k:?}: vector {i} differs by {e}");
                    }
                }
                // Only rounding separates the kernels: a status may flip at a threshold.
                assert!(differ <= a.len() / 200, "{k:?}: {differ} validity flips");
            }
            eprintln!(
                "{}: compared with portable, grid and region flow agree",
                k.name()
            );
        }
        eprintln!("every_kernel_gives_the_same_flow: {ran} SIMD kernel(s) compared with portable");
    }

    /// `lk.threads`: the grid rows split into bands, one per thread, give the one-thread flow to
    /// the bit (grid and region flow, statuses, residuals), for every kernel the CPU has, with
    /// the bands starting mid-way through the blocked tensor sums (step 5) and through the
    /// prefix sums (step 4).
    #[test]
    fn every_thread_count_gives_the_same_flow() {
        use crate::sim::synthetic::{Texture, render_pair, standard_motion};
        use crate::vision::{FlowField, LkParams, LucasKanade};
        let (w, h) = (320, 240);
        let pair = render_pair(&Texture::standard(3), w, h, standard_motion(w, h), 1.0, 5);
        let run = |k: Kernel, threads: usize, step: usize| {
            let mut lk = LucasKanade::new(LkParams {
                threads,
                grid_step: step,
                ..LkParams::default()
            });
            lk.set_kernel(k);
            let (grid, patch) =
                grid_and_region(&mut lk, &pair.a, &pair.b, (20.0, 20.0, 300.0, 220.0));
            let bits = |f: &FlowField| -> Vec<(u32, u32, bool)> {
                f.u.iter()
                    .zip(&f.v)
                    .zip(&f.valid)
                    .map(|((u, v), ok)| (u.to_bits(), v.to_bits(), *ok))
                    .collect()
            };
            (
                bits(&grid),
                bits(&patch),
                lk.grid_status().to_vec(),
                lk.region_status().to_vec(),
            )
        };
        let mut ran = 0;
        for k in [Kernel::Portable, Kernel::Avx2, Kernel::Avx512, Kernel::Neon] {
            if !k.available() {
                eprintln!("SKIPPED: {} not available on this CPU", k.name());
                continue;
            }
            for step in [5, 4] {
                let one = run(k, 1, step);
                assert!(one.0.iter().filter(|b| b.2).count() > one.0.len() * 8 / 10);
                for threads in [2, 3] {
                    assert!(
                        run(k, threads, step) == one,
                        "{k:?} step {step}: {threads} threads differ"
                    );
                }
            }
            ran += 1;
        }
        eprintln!("every_thread_count_gives_the_same_flow: {ran} kernel(s), 2 and 3 threads");
    }

    /// The NEON kernel's lanes, masks, loads and lane sums give the portable kernel's bits: with
    /// its multiply-adds unfused (the only operation the running kernel rounds differently) the
    /// grid and region flow, statuses and residuals equal the portable ones to the bit, on the
    /// pair of `every_kernel_gives_the_same_flow` and on the calibration pair. The fused kernel
    /// is held to that test's tolerance there; here only how many vectors differ at all is
    /// printed.
    #[test]
    fn neon_unfused_gives_the_portable_bits() {
        if Kernel::Neon.available() {
            #[cfg(target_arch = "aarch64")]
            neon_unfused_check();
        } else {
            eprintln!("SKIPPED: neon not available on this CPU");
        }
    }

    /// The body of `neon_unfused_gives_the_portable_bits` (NEON available).
    #[cfg(target_arch = "aarch64")]
    fn neon_unfused_check() {
        use crate::sim::synthetic::{Texture, render_pair, standard_motion};
        use crate::vision::pyramid::Pyramid;
        use crate::vision::{FlowField, LkParams};
        let p = LkParams::default();
        let (w, h) = (160, 120);
        let pair = render_pair(&Texture::standard(3), w, h, standard_motion(w, h), 1.0, 5);
        let (ca, cb) = calibration_pair();
        for (name, a, b) in [("standard", &pair.a, &pair.b), ("calibration", &ca, &cb)] {
            let pyr = |img| {
                let mut y = Pyramid::new();
                y.build_for(Kernel::Portable, img, p.levels, p.border(), p.window.max(8));
                y
            };
            let (pa, pb) = (pyr(a), pyr(b));
            let run = |k: Kernel, unfused: bool| {
                let mut s = GridSolver::with_kernel(k);
                s.neon_unfused = unfused;
                let (mut f, mut st, mut res) = (FlowField::default(), Vec::new(), Vec::new());
                s.grid_flow(&pa, &pb, &p, &mut f, &mut st, &mut res);
                let region = Grid::in_rect(a.width, a.height, 20.0, 15.0, 90.0, 70.0, 2);
                let (mut rf, mut rst, mut rres) = (FlowField::default(), Vec::new(), Vec::new());
                s.region_flow(
                    &pa,
                    &pb,
                    &p,
                    &region.unwrap(),
                    &f,
                    &mut rf,
                    &mut rst,
                    &mut rres,
                );
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                (
                    [bits(&f.u), bits(&f.v), bits(&res)],
                    [bits(&rf.u), bits(&rf.v), bits(&rres)],
                    (st, rst, f.valid, rf.valid),
                )
            };
            let portable = run(Kernel::Portable, false);
            assert!(portable.2.2.iter().filter(|&&v| v).count() > portable.2.2.len() * 7 / 10);
            let unfused = run(Kernel::Neon, true);
            assert!(unfused.0 == portable.0, "{name}: grid flow bits differ");
            assert!(unfused.1 == portable.1, "{name}: region flow bits differ");
            assert!(unfused.2 == portable.2, "{name}: statuses differ");
            let fused = run(Kernel::Neon, false);
            let differ = (0..portable.0[0].len())
                .filter(|&i| (0..2).any(|c| fused.0[c][i] != portable.0[c][i]))
                .count();
            // Largest difference of a vector valid in both (px).
            let max = (0..portable.0[0].len())
                .filter(|&i| portable.2.2[i] && fused.2.2[i])
                .flat_map(|i| (0..2).map(move |c| (c, i)))
                .map(|(c, i)| {
                    (f32::from_bits(fused.0[c][i]) - f32::from_bits(portable.0[c][i])).abs()
                })
                .fold(0.0f32, f32::max);
            eprintln!(
                "neon {name}: unfused bit-identical to portable; fused: {differ} of {} grid vectors differ in some bit, by at most {max:.2e} px",
                portable.0[0].len()
            );
        }
    }

    /// The calibration pair really moves by the known shift (every kernel tracks it), so the
    /// calibration times the solver on a representative, converging workload.
    #[test]
    fn calibration_pair_moves_by_the_known_shift() {
        use crate::vision::{FlowField, LkParams, LucasKanade};
        let (a, b) = calibration_pair();
        for k in crate::vision::simd::KERNELS {
            if !k.available() {
                eprintln!("SKIPPED: {} not available on this CPU", k.name());
                continue;
            }
            let mut lk = LucasKanade::new(LkParams::default());
            lk.set_kernel(k);
            assert_eq!(lk.kernel(), k);
            lk.push(&a);
            lk.push(&b);
            let mut f = FlowField::default();
            lk.grid_flow(&mut f);
            assert!(
                f.valid_count() > f.len() * 7 / 10,
                "{k:?}: {}",
                f.valid_count()
            );
            let mut e: Vec<f32> = (0..f.len())
                .filter(|&i| f.valid[i])
                .map(|i| {
                    (f.u[i] - CALIBRATION_SHIFT.0)
                        .abs()
                        .max((f.v[i] - CALIBRATION_SHIFT.1).abs())
                })
                .collect();
            e.sort_by(f32::total_cmp);
            assert!(
                e[e.len() / 2] < 0.02,
                "{k:?}: median error {}",
                e[e.len() / 2]
            );
        }
    }

    /// The batch lanes' floor, comparisons and selection: the portable vector against scalar
    /// Rust, and the AVX2 one (where the CPU has it) against the portable one, on values that
    /// include NaN, infinities and signed zeros.
    #[test]
    fn lane8_operations_agree() {
        let vals = [
            -2.5f32,
            -2.0,
            -0.1,
            -0.0,
            0.0,
            0.3,
            7.99,
            -1e6,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e7,
            3.5,
            -3.5,
            0.5,
            2.0,
        ];
        let ops = |a: [f32; 8], b: [f32; 8], m: u8| -> ([f32; 8], u8, u8, u8, [f32; 8]) {
            // SAFETY: P8 needs no CPU feature.
            unsafe {
                let (va, vb) = (P8(a), P8(b));
                let mut f = [0.0; 8];
                P8::floor(va).st(&mut f);
                let mut sel = [0.0; 8];
                P8::select(m, va, vb).st(&mut sel);
                (
                    f,
                    P8::le_bits(va, vb),
                    P8::lt_bits(va, vb),
                    P8::eq_bits(va, vb),
                    sel,
                )
            }
        };
        for shift in 0..8 {
            let a: [f32; 8] = std::array::from_fn(|q| vals[q]);
            let b: [f32; 8] = std::array::from_fn(|q| vals[(q + shift) % vals.len()]);
            let m = 0b1010_0110u8.rotate_left(shift as u32);
            let (f, le, lt, eq, sel) = ops(a, b, m);
            for q in 0..8 {
                assert_eq!(f[q].to_bits(), a[q].floor().to_bits(), "floor {}", a[q]);
                assert_eq!(le >> q & 1 == 1, a[q] <= b[q]);
                assert_eq!(lt >> q & 1 == 1, a[q] < b[q]);
                assert_eq!(eq >> q & 1 == 1, a[q] == b[q]);
                let want = if m >> q & 1 == 1 { a[q] } else { b[q] };
                assert_eq!(sel[q].to_bits(), want.to_bits());
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn y_ops(
                    a: [f32; 8],
                    b: [f32; 8],
                    m: u8,
                ) -> ([f32; 8], u8, u8, u8, [f32; 8]) {
                    unsafe {
                        let (va, vb) = (vx::Y::ld(a.as_ptr()), vx::Y::ld(b.as_ptr()));
                        let (mut f, mut sel) = ([0.0; 8], [0.0; 8]);
                        vx::Y::floor(va).st(&mut f);
                        vx::Y::select(m, va, vb).st(&mut sel);
                        let bits = (vx::Y::le_bits(va, vb), vx::Y::lt_bits(va, vb));
                        (f, bits.0, bits.1, vx::Y::eq_bits(va, vb), sel)
                    }
                }
                // SAFETY: AVX2 detected above.
                let (yf, yle, ylt, yeq, ysel) = unsafe { y_ops(a, b, m) };
                assert_eq!(yf.map(f32::to_bits), f.map(f32::to_bits));
                assert_eq!((yle, ylt, yeq), (le, lt, eq));
                assert_eq!(ysel.map(f32::to_bits), sel.map(f32::to_bits));
            } else if shift == 0 {
                eprintln!("SKIPPED: avx2 not available on this CPU");
            }
            #[cfg(target_arch = "aarch64")]
            if Kernel::Neon.available() {
                // SAFETY: NEON detected above.
                let (nf, nle, nlt, neq, nsel) = unsafe {
                    type N = vn::N<true>;
                    let (va, vb) = (N::ld(a.as_ptr()), N::ld(b.as_ptr()));
                    let (mut f, mut sel) = ([0.0; 8], [0.0; 8]);
                    N::floor(va).st(&mut f);
                    N::select(m, va, vb).st(&mut sel);
                    let bits = (N::le_bits(va, vb), N::lt_bits(va, vb));
                    (f, bits.0, bits.1, N::eq_bits(va, vb), sel)
                };
                assert_eq!(nf.map(f32::to_bits), f.map(f32::to_bits));
                assert_eq!((nle, nlt, neq), (le, lt, eq));
                assert_eq!(nsel.map(f32::to_bits), sel.map(f32::to_bits));
                // The lane sums follow the portable tree (finite values only: a NaN's sum has
                // no fixed bits).
                let fin: [f32; 8] = std::array::from_fn(|q| {
                    let v = b[q];
                    if v.is_finite() {
                        v * 1.37 + q as f32
                    } else {
                        0.1 * q as f32
                    }
                });
                let vs: [[f32; 8]; 8] = std::array::from_fn(|r| {
                    std::array::from_fn(|q| fin[(q + r) % 8] / (r + 1) as f32)
                });
                // SAFETY: NEON detected above; P8 needs no feature.
                let (ns, ps, n1, p1) = unsafe {
                    type N = vn::N<true>;
                    (
                        N::hsum8(vs.map(|v| N::ld(v.as_ptr()))),
                        vs.map(|v| P8::hsum(P8(v))),
                        N::hsum(N::ld(fin.as_ptr())),
                        P8::hsum(P8(fin)),
                    )
                };
                assert_eq!(ns.map(f32::to_bits), ps.map(f32::to_bits));
                assert_eq!(n1.to_bits(), p1.to_bits());
            } else if shift == 0 {
                eprintln!("SKIPPED: neon not available on this CPU");
            }
            #[cfg(not(target_arch = "aarch64"))]
            if shift == 0 {
                eprintln!("SKIPPED: neon not available on this CPU");
            }
        }
    }
}
