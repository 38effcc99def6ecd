//! The fast grid solver behind [`super::lk::LucasKanade::grid_flow`] and `region_flow`:
//! the same per-point normal equations as [`super::lk_ref`], organised for speed.
//!
//! * **Whole-pixel grids at every level.** At level L the grid has the same step in that level's
//!   pixels (4× fewer points per level), so every template window starts on a pixel: the
//!   template `I`, `gx`, `gy` are read straight from the previous frame's padded level, never
//!   interpolated. Level L−1 is initialised by bilinear interpolation of `2·d` of the level-L grid
//!   (`d_{L−1}(p) = 2·d_L(p/2)`).
//! * **Shared window sums for the tensor.** Windows of a grid with step 5 and window 15 overlap
//!   9×. For grid row j the column sums `C(x) = Σ_{|y−y_j|≤r} [gx², gx·gy, gy²](x, y)` are one
//!   vectorised pass over the n rows; prefix sums of `C` along x give every
//!   `G_k = Σ_{|x−x_k|≤r} C(x)` with two reads. `G_k⁻¹` and the eigenvalue test are done once per
//!   level (the previous frame's gradients are fixed: inverse-compositional form).
//! * **Vectorised iterations.** Each Gauss–Newton step reads the current frame's window at
//!   `p + d` with one bilinear weight set for the whole window, row by row in lanes of 8 (AVX2)
//!   or 16 (AVX-512), chosen at run time, accumulating `b = Σ e·g` and `Σ|e|` lane-wise. A point
//!   stops as soon as its update is below ε, so converged points cost nothing further.
//!
//! The pixels of a window outside the image have zero gradient (see [`super::pyramid`]) and are
//! masked out of the residual, so a window reaching beyond the edge is clipped to the image.

use super::flow::FlowField;
use super::lk::{FlowStatus, LkParams};
use super::pyramid::{PaddedImage, Pyramid, PyramidLevel};

/// Widest SIMD lane count used (sizes the border so lane over-reads stay in the buffer).
pub const MAX_LANES: usize = 16;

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

/// Bilinear interpolation of grid values `a` (row-major over `g`) at `(x, y)`, clamped to the
/// grid's extent.
#[inline]
fn interp(g: &Grid, a: &[f32], x: f32, y: f32) -> f32 {
    let f = |p: f32, o: usize, n: usize| -> (usize, usize, f32) {
        if n < 2 {
            return (0, 0, 0.0);
        }
        let q = ((p - o as f32) / g.step as f32).clamp(0.0, (n - 1) as f32);
        let i = (q as usize).min(n - 2);
        (i, i + 1, q - i as f32)
    };
    let (i0, i1, fx) = f(x, g.x0, g.cols);
    let (j0, j1, fy) = f(y, g.y0, g.rows);
    let v00 = a[j0 * g.cols + i0];
    let v10 = a[j0 * g.cols + i1];
    let v01 = a[j1 * g.cols + i0];
    let v11 = a[j1 * g.cols + i1];
    let top = v00 + fx * (v10 - v00);
    let bot = v01 + fx * (v11 - v01);
    top + fy * (bot - top)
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

/// `⌊x⌋` for |x| < 2³¹ without a libm call.
#[inline(always)]
fn floor_i(x: f32) -> isize {
    let t = x as i32;
    (if (t as f32) > x { t - 1 } else { t }) as isize
}

/// Per-level settings of the point kernel.
#[derive(Clone, Copy)]
struct Kernel {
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
    /// Σ|J − I| over the window pixels inside the image at the last iteration (`RES` only).
    abs_sum: f32,
}

/// `a·b + c`, fused when the kernel is compiled for FMA (`F`), else plain (a libm `fmaf` call
/// would be far slower than the rounding difference is worth).
#[inline(always)]
fn fma<const F: bool>(a: f32, b: f32, c: f32) -> f32 {
    if F { a.mul_add(b, c) } else { a * b + c }
}

/// Sum of the lanes by pairwise halving (a short dependency chain; `L` is a power of two).
#[inline(always)]
fn hsum<const L: usize>(mut a: [f32; L]) -> f32 {
    let mut w = L;
    while w > 1 {
        w /= 2;
        for q in 0..w {
            a[q] += a[q + w];
        }
    }
    a[0]
}

/// Unaligned read of `L` lanes at `p + i`.
///
/// # Safety
/// `p.add(i)..p.add(i + L)` must lie inside one allocation.
#[inline(always)]
unsafe fn ld<const L: usize>(p: *const f32, i: usize) -> [f32; L] {
    unsafe { std::ptr::read_unaligned(p.add(i) as *const [f32; L]) }
}

/// Checks that the `(n + 1) × (span + 1)` block read for a window whose top-left is `(x0, y0)`
/// lies inside the padded buffer; returns its first index.
#[inline(always)]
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

/// Gauss–Newton iterations of one point (inverse-compositional, see [`super::lk`]): template
/// at whole pixel `(xk, yk)` of `prev`, current frame `cur`, inverse tensor `inv`, template
/// term `gt = Σ g·I` over the window, start `d`. With `b = Σ g·J(x + d) − gt` each iteration
/// reads only the current frame and the template gradients. `tail` masks the lanes past the
/// window in the last lane chunk (pixels outside the image need no mask: their gradient is 0).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn iterate_point<const L: usize, const F: bool, const RES: bool>(
    prev: &PyramidLevel,
    cur: &PaddedImage,
    xk: isize,
    yk: isize,
    inv: [f32; 3],
    gt: (f32, f32),
    d: (f32, f32),
    k: Kernel,
    tail: &[f32; L],
    mask: &[f32],
    mask_stride: usize,
) -> Track {
    let r = k.r as isize;
    let n = 2 * k.r + 1;
    let nch = n.div_ceil(L);
    let span = nch * L;
    let st = cur.stride;
    let t0 = prev.gx.index(xk - r, yk - r);
    // Template gradient reads (rows 0..n, columns 0..span) stay inside their buffers.
    assert!(t0 + (n - 1) * st + span <= prev.gx.data.len().min(prev.gy.data.len()));
    assert!(prev.gx.stride == st && prev.gy.stride == st);
    assert!(!RES || (t0 + (n - 1) * st + span <= prev.img.data.len() && prev.img.stride == st));
    assert!(!RES || (n - 1) * mask_stride + span <= mask.len());
    let (gxp, gyp) = (prev.gx.data.as_ptr(), prev.gy.data.as_ptr());
    let (tp, mp) = (prev.img.data.as_ptr(), mask.as_ptr());
    let jp = cur.data.as_ptr();
    let (mut du, mut dv) = d;
    let (mut pdx, mut pdy) = (0.0f32, 0.0f32);
    let mut out = Track {
        du,
        dv,
        converged: false,
        lost: None,
        last_step: f32::INFINITY,
        abs_sum: f32::NAN,
    };
    for it in 0..k.max_iterations {
        let (qx, qy) = (xk as f32 + du, yk as f32 + dv);
        if !(qx.is_finite() && qy.is_finite()) || qx.abs() > 1e7 || qy.abs() > 1e7 {
            out.lost = Some(FlowStatus::NonFinite);
            return out;
        }
        let (ix, iy) = (floor_i(qx), floor_i(qy));
        let Some(c0) = block_start(cur, ix - r, iy - r, n, span) else {
            out.lost = Some(FlowStatus::OutOfImage);
            return out;
        };
        let (fx, fy) = (qx - ix as f32, qy - iy as f32);
        let (mut sx, mut sy) = (0.0f32, 0.0f32);
        let mut ra = [0.0f32; L];
        for ch in 0..nch {
            let o = ch * L;
            // Bilinear read as a horizontal blend per row, then a vertical blend of two rows;
            // each row's horizontal blend serves two window rows.
            // SAFETY: rows 0..=n, columns 0..=span of the block at c0 (checked by block_start).
            let hrow = |row: usize| -> [f32; L] {
                let s = c0 + row * st + o;
                let (a, c) = unsafe { (ld::<L>(jp, s), ld::<L>(jp, s + 1)) };
                let mut hr = [0.0f32; L];
                for q in 0..L {
                    hr[q] = fma::<F>(fx, c[q] - a[q], a[q]);
                }
                hr
            };
            let mut bx = [0.0f32; L];
            let mut by = [0.0f32; L];
            let mut h0 = hrow(0);
            for wy in 0..n {
                let h1 = hrow(wy + 1);
                let to = t0 + wy * st + o;
                // SAFETY: template rows 0..n, columns 0..span (asserted above).
                let (gx, gy) = unsafe { (ld::<L>(gxp, to), ld::<L>(gyp, to)) };
                if RES {
                    // SAFETY: template image and mask reads asserted above.
                    let (t, m) = unsafe { (ld::<L>(tp, to), ld::<L>(mp, wy * mask_stride + o)) };
                    for q in 0..L {
                        let jw = fma::<F>(fy, h1[q] - h0[q], h0[q]);
                        bx[q] = fma::<F>(jw, gx[q], bx[q]);
                        by[q] = fma::<F>(jw, gy[q], by[q]);
                        ra[q] = fma::<F>((jw - t[q]).abs(), m[q], ra[q]);
                    }
                } else {
                    for q in 0..L {
                        let jw = fma::<F>(fy, h1[q] - h0[q], h0[q]);
                        bx[q] = fma::<F>(jw, gx[q], bx[q]);
                        by[q] = fma::<F>(jw, gy[q], by[q]);
                    }
                }
                h0 = h1;
            }
            if ch + 1 == nch {
                for q in 0..L {
                    bx[q] *= tail[q];
                    by[q] *= tail[q];
                }
            }
            sx += hsum(bx);
            sy += hsum(by);
        }
        if RES {
            out.abs_sum = hsum(ra);
        }
        let (bx, by) = (sx - gt.0, sy - gt.1);
        let dx = -(inv[0] * bx + inv[1] * by);
        let dy = -(inv[1] * bx + inv[2] * by);
        if !(dx.is_finite() && dy.is_finite()) {
            out.lost = Some(FlowStatus::NonFinite);
            return out;
        }
        du += dx;
        dv += dy;
        let len = (dx * dx + dy * dy).sqrt();
        out.last_step = len;
        if len < k.epsilon {
            out.converged = true;
            break;
        }
        // Oscillation between two positions: take the midpoint and stop (as OpenCV does).
        if it > 0 && ((dx + pdx) * (dx + pdx) + (dy + pdy) * (dy + pdy)).sqrt() < k.epsilon {
            du -= 0.5 * dx;
            dv -= 0.5 * dy;
            out.converged = true;
            break;
        }
        pdx = dx;
        pdy = dy;
    }
    out.du = du;
    out.dv = dv;
    out
}

/// Reusable buffers of the grid solver.
#[derive(Debug, Default)]
pub struct GridSolver {
    // Per grid point of the level being solved.
    du: Vec<f32>,
    dv: Vec<f32>,
    inv: Vec<[f32; 3]>,
    gt: Vec<(f32, f32)>,
    st: Vec<FlowStatus>,
    res: Vec<f32>,
    // The coarser level's solution (initialises the finer one).
    cu: Vec<f32>,
    cv: Vec<f32>,
    // Column sums (and their prefix sums) of the gradient products for one grid row.
    c0: Vec<f32>,
    c1: Vec<f32>,
    c2: Vec<f32>,
    c3: Vec<f32>,
    c4: Vec<f32>,
    p0: Vec<f64>,
    p1: Vec<f64>,
    p2: Vec<f64>,
    p3: Vec<f64>,
    p4: Vec<f64>,
    // Lane mask of one window (rows × padded columns).
    mask: Vec<f32>,
}

impl GridSolver {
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
                    for j in 0..g.rows {
                        for i in 0..g.cols {
                            let (x, y) = g.position(i, j);
                            let (x, y) = (0.5 * x as f32, 0.5 * y as f32);
                            self.du.push(2.0 * interp(&gc, &self.cu, x, y));
                            self.dv.push(2.0 * interp(&gc, &self.cv, x, y));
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
        status.clear();
        residual.clear();
        let (w, h) = ((pl.img.width - 1) as f32, (pl.img.height - 1) as f32);
        for j in 0..g.rows {
            for i in 0..g.cols {
                let k = j * g.cols + i;
                let (x, y) = g.position(i, j);
                let (x, y) = (x as f32, y as f32);
                let (u, v, r) = (self.du[k], self.dv[k], self.res[k]);
                let mut s = self.st[k];
                if s == FlowStatus::Valid {
                    s = if !(u.is_finite() && v.is_finite() && r.is_finite()) {
                        FlowStatus::NonFinite
                    } else if x + u < 0.0 || y + v < 0.0 || x + u > w || y + v > h {
                        FlowStatus::OutOfImage
                    } else if r > p.max_residual {
                        FlowStatus::LargeResidual
                    } else {
                        FlowStatus::Valid
                    };
                }
                out.u[k] = u;
                out.v[k] = v;
                out.valid[k] = s == FlowStatus::Valid;
                status.push(s);
                residual.push(r);
            }
        }
    }

    /// Structure tensors and template terms of every grid point (see the module doc): fills
    /// `inv` (G⁻¹) and `gt` (Σ g·I), and marks the points failing the eigenvalue test
    /// `LowEigenvalue` (others `NotConverged` for now).
    #[inline(always)]
    fn tensors(&mut self, pl: &PyramidLevel, g: &Grid, p: &LkParams) {
        let r = p.radius();
        let n = 2 * r + 1;
        let area = (n * n) as f32;
        let rw = (g.cols - 1) * g.step + n;
        let ox = g.x0 as isize - r as isize;
        let oy = g.y0 as isize - r as isize;
        for b in [
            &mut self.c0,
            &mut self.c1,
            &mut self.c2,
            &mut self.c3,
            &mut self.c4,
        ] {
            b.clear();
            b.resize(rw, 0.0);
        }
        for j in 0..g.rows {
            let (c0, c1, c2) = (&mut self.c0[..rw], &mut self.c1[..rw], &mut self.c2[..rw]);
            let (c3, c4) = (&mut self.c3[..rw], &mut self.c4[..rw]);
            c0.fill(0.0);
            c1.fill(0.0);
            c2.fill(0.0);
            c3.fill(0.0);
            c4.fill(0.0);
            for wy in 0..n {
                let s = pl.gx.index(ox, oy + (j * g.step + wy) as isize);
                let gx = &pl.gx.data[s..s + rw];
                let gy = &pl.gy.data[s..s + rw];
                let im = &pl.img.data[s..s + rw];
                for c in 0..rw {
                    let (a, b, v) = (gx[c], gy[c], im[c]);
                    c0[c] += a * a;
                    c1[c] += a * b;
                    c2[c] += b * b;
                    c3[c] += a * v;
                    c4[c] += b * v;
                }
            }
            // Prefix sums in f64 (entry 0 is zero): a flat window next to strong texture must
            // come out as exactly flat, not as the rounding error of two large f32 sums.
            for (pf, cs) in [
                (&mut self.p0, &self.c0),
                (&mut self.p1, &self.c1),
                (&mut self.p2, &self.c2),
                (&mut self.p3, &self.c3),
                (&mut self.p4, &self.c4),
            ] {
                pf.clear();
                pf.push(0.0);
                let mut acc = 0.0f64;
                for &v in cs.iter() {
                    acc += v as f64;
                    pf.push(acc);
                }
            }
            for i in 0..g.cols {
                let k = j * g.cols + i;
                let (s, e) = (i * g.step, i * g.step + n);
                let a11 = (self.p0[e] - self.p0[s]) as f32;
                let a12 = (self.p1[e] - self.p1[s]) as f32;
                let a22 = (self.p2[e] - self.p2[s]) as f32;
                self.gt[k] = (
                    (self.p3[e] - self.p3[s]) as f32,
                    (self.p4[e] - self.p4[s]) as f32,
                );
                let det = a11 * a22 - a12 * a12;
                let min_eig = (a11 + a22 - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt())
                    / (2.0 * area);
                if min_eig >= p.min_eigenvalue
                    && det > f32::EPSILON * (a11 + a22) * (a11 + a22)
                    && det > 0.0
                {
                    self.inv[k] = [a22 / det, -a12 / det, a11 / det];
                    self.st[k] = FlowStatus::NotConverged;
                } else {
                    self.st[k] = FlowStatus::LowEigenvalue;
                }
            }
        }
    }

    #[inline(always)]
    fn solve_level_impl<const L: usize, const F: bool>(
        &mut self,
        pl: &PyramidLevel,
        ci: &PaddedImage,
        g: &Grid,
        p: &LkParams,
        final_level: bool,
    ) {
        let np = g.len();
        let r = p.radius();
        let n = 2 * r + 1;
        let span = n.div_ceil(L) * L;
        self.inv.clear();
        self.inv.resize(np, [0.0; 3]);
        self.gt.clear();
        self.gt.resize(np, (0.0, 0.0));
        self.st.clear();
        self.st.resize(np, FlowStatus::LowEigenvalue);
        self.res.clear();
        self.res.resize(np, f32::NAN);
        self.tensors(pl, g, p);
        let k = Kernel {
            r,
            max_iterations: p.max_iterations,
            epsilon: p.epsilon,
        };
        let limit = p.non_convergence_step();
        let (w, h) = (pl.img.width as isize, pl.img.height as isize);
        let ri = r as isize;
        // Lanes past the window in the last chunk.
        let mut tail = [0.0f32; L];
        for (q, t) in tail.iter_mut().enumerate() {
            *t = if span - L + q < n { 1.0 } else { 0.0 };
        }
        // Residual masks: row 0..span is the interior mask (every row alike); edge windows get
        // a per-row mask after it.
        self.mask.clear();
        self.mask.resize((n + 1) * span, 0.0);
        self.mask[..n].fill(1.0);
        for j in 0..g.rows {
            for i in 0..g.cols {
                let kk = j * g.cols + i;
                if self.st[kk] == FlowStatus::LowEigenvalue {
                    continue;
                }
                let (x, y) = g.position(i, j);
                let (x, y) = (x as isize, y as isize);
                let interior = x - ri >= 0 && y - ri >= 0 && x + ri < w && y + ri < h;
                let (mask, mask_stride) = if interior || !final_level {
                    (&self.mask[..span], 0)
                } else {
                    let em = &mut self.mask[span..];
                    for wy in 0..n {
                        let yy = y - ri + wy as isize;
                        for c in 0..span {
                            let xx = x - ri + c as isize;
                            let inside = c < n && xx >= 0 && xx < w && yy >= 0 && yy < h;
                            em[wy * span + c] = if inside { 1.0 } else { 0.0 };
                        }
                    }
                    (&self.mask[span..], span)
                };
                let (inv, gt, d) = (self.inv[kk], self.gt[kk], (self.du[kk], self.dv[kk]));
                let t = if final_level {
                    iterate_point::<L, F, true>(
                        pl,
                        ci,
                        x,
                        y,
                        inv,
                        gt,
                        d,
                        k,
                        &tail,
                        mask,
                        mask_stride,
                    )
                } else {
                    iterate_point::<L, F, false>(
                        pl,
                        ci,
                        x,
                        y,
                        inv,
                        gt,
                        d,
                        k,
                        &tail,
                        mask,
                        mask_stride,
                    )
                };
                match t.lost {
                    // A lost point keeps its initial value (a smooth guess for its neighbours
                    // at the next level).
                    Some(s) => self.st[kk] = s,
                    None => {
                        self.du[kk] = t.du;
                        self.dv[kk] = t.dv;
                        self.st[kk] = if t.converged || t.last_step < limit {
                            FlowStatus::Valid
                        } else {
                            FlowStatus::NotConverged
                        };
                    }
                }
                if final_level {
                    let count = ((x + ri).min(w - 1) - (x - ri).max(0) + 1)
                        * ((y + ri).min(h - 1) - (y - ri).max(0) + 1);
                    self.res[kk] = t.abs_sum / count.max(1) as f32;
                }
            }
        }
    }

    /// Solves one level: `self.du/dv` hold the initial displacements (level pixels) on entry
    /// and the solution on exit; `self.st` the status, `self.res` the mean absolute residuals
    /// (computed at the final level only).
    fn solve_level(
        &mut self,
        pl: &PyramidLevel,
        ci: &PaddedImage,
        g: &Grid,
        p: &LkParams,
        final_level: bool,
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F (checked above).
                unsafe { self.solve_level_avx512(pl, ci, g, p, final_level) };
                return;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: the CPU supports AVX2 and FMA (checked above).
                unsafe { self.solve_level_avx2(pl, ci, g, p, final_level) };
                return;
            }
        }
        self.solve_level_impl::<8, false>(pl, ci, g, p, final_level);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn solve_level_avx512(
        &mut self,
        pl: &PyramidLevel,
        ci: &PaddedImage,
        g: &Grid,
        p: &LkParams,
        fl: bool,
    ) {
        self.solve_level_impl::<16, true>(pl, ci, g, p, fl);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn solve_level_avx2(
        &mut self,
        pl: &PyramidLevel,
        ci: &PaddedImage,
        g: &Grid,
        p: &LkParams,
        fl: bool,
    ) {
        self.solve_level_impl::<8, true>(pl, ci, g, p, fl);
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
    fn floor_without_libm() {
        for x in [-2.5f32, -2.0, -0.1, 0.0, 0.3, 1.0, 7.99, -1e6] {
            assert_eq!(floor_i(x), x.floor() as isize, "{x}");
        }
    }
}
