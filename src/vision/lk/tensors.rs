//! The structure tensors of the grid solver ([`super::grid`]): per grid point
//! `G = Σ_w [gx², gx·gy; gx·gy, gy²]` and the template term `Σ_w g·I` over the window, from
//! shared column sums (one vectorised pass over the rows of a grid row, prefix sums along x),
//! or, when the window is a whole number of grid steps, from row blocks each summed once;
//! `G⁻¹` and the eigenvalue test once per level (inverse-compositional: the previous frame's
//! gradients are fixed). The sums start from the first row's product and add in row order,
//! unfused, so every kernel gives the portable bits.

#![allow(unsafe_code)] // SIMD kernels (see `vision::simd`)

use super::FlowStatus;
use super::grid::{Level, Rows, Scratch};
use super::lanes::Vf;
use crate::vision::pyramid::PyramidLevel;

/// Column sums over `rows` image rows from `y0` of the five gradient products
/// `[gx², gx·gy, gy², gx·I, gy·I]`, for the `out[q].len()` columns from `ox` (each output is
/// overwritten). `V::L` columns at a time with the five sums in registers across the rows
/// (the per-row loop over memory accumulators loaded and stored them at every row), then the
/// last columns one by one; every sum starts from its first row's product and adds the others
/// in row order, unfused, so both parts give the same bits as a plain loop.
///
/// # Safety
/// The CPU must support `V`'s features.
#[inline(always)]
pub(super) unsafe fn column_sums<V: Vf>(
    pl: &PyramidLevel,
    ox: isize,
    y0: isize,
    rows: usize,
    out: [&mut [f32]; 5],
) {
    let [s0, s1, s2, s3, s4] = out;
    let rw = s0.len();
    if rows == 0 || rw == 0 {
        return;
    }
    assert!([s1.len(), s2.len(), s3.len(), s4.len()] == [rw; 4]);
    let st = pl.gx.stride;
    assert!(pl.gy.stride == st && pl.img.stride == st);
    // The first column and row inside the buffers (so that `index` does not wrap).
    let b = pl.gx.border as isize;
    assert!(ox >= -b && y0 >= -b && pl.gy.border == pl.gx.border && pl.img.border == pl.gx.border);
    let first = pl.gx.index(ox, y0);
    // Highest element read: row rows − 1, column rw − 1.
    let last = first + (rows - 1) * st + rw;
    assert!(last <= pl.gx.data.len() && last <= pl.gy.data.len() && last <= pl.img.data.len());
    let (gxp, gyp, imp) = (
        pl.gx.data.as_ptr(),
        pl.gy.data.as_ptr(),
        pl.img.data.as_ptr(),
    );
    let l = V::L;
    let mut c = 0;
    // SAFETY: every read lies in first .. last (asserted), every write in 0 .. rw of its output.
    unsafe {
        while c + l <= rw {
            let prod = |o: usize| {
                let (a, b, v) = (V::ld(gxp.add(o)), V::ld(gyp.add(o)), V::ld(imp.add(o)));
                [
                    V::mul(a, a),
                    V::mul(a, b),
                    V::mul(b, b),
                    V::mul(a, v),
                    V::mul(b, v),
                ]
            };
            let mut acc = prod(first + c);
            for wy in 1..rows {
                let p = prod(first + wy * st + c);
                for (x, y) in acc.iter_mut().zip(p) {
                    *x = V::add(*x, y);
                }
            }
            for (o, v) in [&mut *s0, &mut *s1, &mut *s2, &mut *s3, &mut *s4]
                .into_iter()
                .zip(acc)
            {
                V::stu(v, o.as_mut_ptr().add(c));
            }
            c += l;
        }
    }
    for c in c..rw {
        let at = |wy: usize| {
            let o = first + wy * st + c;
            let (a, b, v) = (pl.gx.data[o], pl.gy.data[o], pl.img.data[o]);
            [a * a, a * b, b * b, a * v, b * v]
        };
        let mut acc = at(0);
        for wy in 1..rows {
            for (x, y) in acc.iter_mut().zip(at(wy)) {
                *x += y;
            }
        }
        for (o, v) in [&mut *s0, &mut *s1, &mut *s2, &mut *s3, &mut *s4]
            .into_iter()
            .zip(acc)
        {
            o[c] = v;
        }
    }
}

/// The row blocks of [`GridSolver::tensors_blocked`]: sums over `step` image rows of the five
/// gradient products, kept in a ring of `m` slots.
struct RowBlocks<'a> {
    pl: &'a PyramidLevel,
    ox: isize,
    oy: isize,
    step: usize,
    m: usize,
    rw: usize,
}

impl RowBlocks<'_> {
    /// Row block b (image rows oy + b·step + 0..step) into ring slot b mod m. A function, not
    /// a closure, so that it is inlined into the solver's target-feature functions (a closure
    /// was compiled on its own, for the baseline CPU).
    ///
    /// # Safety
    /// The CPU must support `V`'s features.
    #[inline(always)]
    unsafe fn fill<V: Vf>(&self, rb: &mut [f32], b: usize) {
        let (pl, ox, oy, step, m, rw) = (self.pl, self.ox, self.oy, self.step, self.m, self.rw);
        let slot = &mut rb[(b % m) * 5 * rw..(b % m + 1) * 5 * rw];
        let (s0, rest) = slot.split_at_mut(rw);
        let (s1, rest) = rest.split_at_mut(rw);
        let (s2, rest) = rest.split_at_mut(rw);
        let (s3, s4) = rest.split_at_mut(rw);
        // SAFETY: CPU features as promised by the caller.
        unsafe { column_sums::<V>(pl, ox, oy + (b * step) as isize, step, [s0, s1, s2, s3, s4]) };
    }
}

/// `G⁻¹` of every tensor `t = [a11, a12, a22]` (of a window of `area` pixels), in place, and the
/// status after the eigenvalue test: `NotConverged` for now where it passes, else
/// `LowEigenvalue` (and `G⁻¹ = 0`). One pass over the level after the sums, without the
/// branches of a per-point test (fewer instructions than inverting inside the sum loops).
#[inline(always)]
fn invert_tensors(t: &mut [[f32; 3]], st: &mut [FlowStatus], area: f32, min_eigenvalue: f32) {
    for (g, s) in t.iter_mut().zip(st.iter_mut()) {
        let [a11, a12, a22] = *g;
        let det = a11 * a22 - a12 * a12;
        let tr = a11 + a22;
        let min_eig = (tr - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt()) / (2.0 * area);
        let ok = (min_eig >= min_eigenvalue) & (det > f32::EPSILON * tr * tr) & (det > 0.0);
        *g = if ok {
            [a22 / det, -a12 / det, a11 / det]
        } else {
            [0.0; 3]
        };
        *s = if ok {
            FlowStatus::NotConverged
        } else {
            FlowStatus::LowEigenvalue
        };
    }
}

impl Scratch {
    /// The five column-sum rows sized for `rw` columns (only the length matters: every entry
    /// is written before it is read).
    fn resize_columns(&mut self, rw: usize) {
        for b in [
            &mut self.c0,
            &mut self.c1,
            &mut self.c2,
            &mut self.c3,
            &mut self.c4,
        ] {
            b.resize(rw, 0.0);
        }
    }

    /// Structure tensors and template terms of the grid points of grid rows `rows` (see the
    /// module doc): fills their `inv` (G⁻¹) and `gt` (Σ g·I), and marks those failing the
    /// eigenvalue test `LowEigenvalue` (others `NotConverged` for now). The row ranges of one
    /// level must be asked for in order, from row 0, without gaps (the blocked sums carry their
    /// last row blocks from one range to the next); the solver takes a few grid rows at a time,
    /// so that their points iterate while the rows' gradients are still in cache.
    ///
    /// # Safety
    /// The CPU must support `V`'s features.
    #[inline(always)]
    pub(super) unsafe fn tensors<V: Vf>(
        &mut self,
        lv: &Level,
        rows: std::ops::Range<usize>,
        out: &mut Rows,
    ) {
        let Level { g, p, .. } = *lv;
        let n = 2 * p.radius() + 1;
        let base = out.j0 * g.cols;
        let pts = rows.start * g.cols - base..rows.end * g.cols - base;
        // SAFETY: CPU features as promised by the caller.
        unsafe {
            if n.is_multiple_of(g.step) {
                self.tensors_blocked::<V>(lv, rows, out);
            } else {
                self.tensors_prefix::<V>(lv, rows, out);
            }
        }
        invert_tensors(
            &mut out.inv[pts.clone()],
            &mut out.st[pts],
            (n * n) as f32,
            p.min_eigenvalue,
        );
    }

    /// The tensors `[a11, a12, a22]` (into `inv`) and template terms of the grid points of
    /// grid rows `rows` from column sums and their prefix sums along x (any window and step).
    ///
    /// # Safety
    /// The CPU must support `V`'s features.
    #[inline(always)]
    pub(super) unsafe fn tensors_prefix<V: Vf>(
        &mut self,
        lv: &Level,
        rows: std::ops::Range<usize>,
        out: &mut Rows,
    ) {
        let Level { pl, g, p, .. } = *lv;
        let base = out.j0 * g.cols;
        let r = p.radius();
        let n = 2 * r + 1;
        let rw = (g.cols - 1) * g.step + n;
        let ox = g.x0 as isize - r as isize;
        let oy = g.y0 as isize - r as isize;
        self.resize_columns(rw);
        for pf in [
            &mut self.p0,
            &mut self.p1,
            &mut self.p2,
            &mut self.p3,
            &mut self.p4,
        ] {
            pf.resize(rw + 1, 0.0);
            pf[0] = 0.0;
        }
        for j in rows {
            let (c0, c1, c2) = (&mut self.c0[..rw], &mut self.c1[..rw], &mut self.c2[..rw]);
            let (c3, c4) = (&mut self.c3[..rw], &mut self.c4[..rw]);
            // SAFETY: CPU features as promised by the caller.
            unsafe {
                column_sums::<V>(pl, ox, oy + (j * g.step) as isize, n, [c0, c1, c2, c3, c4])
            };
            // Prefix sums in f64 (entry 0 is zero): a flat window next to strong texture must
            // come out as exactly flat, not as the rounding error of two large f32 sums. The five
            // sums run in one loop (five independent add chains instead of five serial ones).
            {
                let (p0, p1, p2) = (
                    &mut self.p0[..=rw],
                    &mut self.p1[..=rw],
                    &mut self.p2[..=rw],
                );
                let (p3, p4) = (&mut self.p3[..=rw], &mut self.p4[..=rw]);
                let (c0, c1, c2) = (&self.c0[..rw], &self.c1[..rw], &self.c2[..rw]);
                let (c3, c4) = (&self.c3[..rw], &self.c4[..rw]);
                let mut a = [0.0f64; 5];
                for c in 0..rw {
                    a[0] += c0[c] as f64;
                    a[1] += c1[c] as f64;
                    a[2] += c2[c] as f64;
                    a[3] += c3[c] as f64;
                    a[4] += c4[c] as f64;
                    p0[c + 1] = a[0];
                    p1[c + 1] = a[1];
                    p2[c + 1] = a[2];
                    p3[c + 1] = a[3];
                    p4[c + 1] = a[4];
                }
            }
            for i in 0..g.cols {
                let k = j * g.cols + i - base;
                let (s, e) = (i * g.step, i * g.step + n);
                let a11 = (self.p0[e] - self.p0[s]) as f32;
                let a12 = (self.p1[e] - self.p1[s]) as f32;
                let a22 = (self.p2[e] - self.p2[s]) as f32;
                out.gt[k] = (
                    (self.p3[e] - self.p3[s]) as f32,
                    (self.p4[e] - self.p4[s]) as f32,
                );
                out.inv[k] = [a11, a12, a22];
            }
        }
    }

    /// [`Self::tensors_prefix`] when the window is a whole number `m = n/step` of grid steps (the
    /// default grid: window 15, step 5, m = 3). The window rows of grid row j are then the row
    /// blocks j … j+m−1 of `step` image rows each, and its window columns the column blocks
    /// i … i+m−1 of `step` columns, so
    ///
    /// ```text
    ///   C_j(x) = Σ_{b=j}^{j+m−1} R_b(x),   R_b(x) = Σ_{y ∈ block b} [gx², gx·gy, gy², gx·I, gy·I](x, y),
    ///   G_k    = Σ_{q=i}^{i+m−1} B_q,      B_q    = Σ_{x ∈ column block q} C_j(x).
    /// ```
    ///
    /// Each image row's products are formed once (not m times, as overlapping windows do), and
    /// the horizontal sums are m−1 additions per point instead of a prefix-sum pass over every
    /// column. All sums are direct (no differences of large prefix sums), so a flat window
    /// still comes out exactly flat. (Inlined, like [`Self::tensors`], into the solver's
    /// target-feature functions, so its loops are vectorised for the kernel's CPU.)
    ///
    /// # Safety
    /// The CPU must support `V`'s features.
    #[inline(always)]
    pub(super) unsafe fn tensors_blocked<V: Vf>(
        &mut self,
        lv: &Level,
        rows: std::ops::Range<usize>,
        out: &mut Rows,
    ) {
        let Level { pl, g, p, .. } = *lv;
        let base = out.j0 * g.cols;
        let r = p.radius();
        let n = 2 * r + 1;
        let step = g.step;
        let m = n / step;
        let rw = (g.cols - 1) * step + n;
        let nb = rw / step; // = cols − 1 + m column blocks
        let ox = g.x0 as isize - r as isize;
        let oy = g.y0 as isize - r as isize;
        // Only the lengths matter: every entry is written before it is read.
        self.rb.resize(m * 5 * rw, 0.0);
        self.cb.resize(nb, [0.0; 5]);
        self.resize_columns(rw);
        let blk = RowBlocks {
            pl,
            ox,
            oy,
            step,
            m,
            rw,
        };
        // The ring holds row blocks j … j+m−2 when grid row j is next: filled here for the
        // band's first row, else by the range before.
        if rows.start == out.j0 {
            for b in rows.start..rows.start + m - 1 {
                // SAFETY: CPU features as promised by the caller.
                unsafe { blk.fill::<V>(&mut self.rb, b) };
            }
        }
        assert!(rows.start == out.j0 || self.rb_next == rows.start + m - 1);
        for j in rows {
            self.rb_next = j + m;
            // SAFETY: CPU features as promised by the caller.
            unsafe { blk.fill::<V>(&mut self.rb, j + m - 1) };
            // C_j = Σ of the m row blocks j … j+m−1, in that order.
            for (q, c) in [
                &mut self.c0,
                &mut self.c1,
                &mut self.c2,
                &mut self.c3,
                &mut self.c4,
            ]
            .into_iter()
            .enumerate()
            {
                let c = &mut c[..rw];
                let first = ((j % m) * 5 + q) * rw;
                c.copy_from_slice(&self.rb[first..first + rw]);
                for b in j + 1..j + m {
                    let o = ((b % m) * 5 + q) * rw;
                    for (x, y) in c.iter_mut().zip(&self.rb[o..o + rw]) {
                        *x += *y;
                    }
                }
            }
            let (c0, c1, c2) = (&self.c0[..rw], &self.c1[..rw], &self.c2[..rw]);
            let (c3, c4) = (&self.c3[..rw], &self.c4[..rw]);
            for (q, cb) in self.cb.iter_mut().enumerate() {
                let mut a = [0.0f32; 5];
                for c in q * step..(q + 1) * step {
                    a[0] += c0[c];
                    a[1] += c1[c];
                    a[2] += c2[c];
                    a[3] += c3[c];
                    a[4] += c4[c];
                }
                *cb = a;
            }
            for i in 0..g.cols {
                let k = j * g.cols + i - base;
                let mut a = self.cb[i];
                for cb in &self.cb[i + 1..i + m] {
                    for (x, y) in a.iter_mut().zip(cb) {
                        *x += *y;
                    }
                }
                out.gt[k] = (a[3], a[4]);
                out.inv[k] = [a[0], a[1], a[2]];
            }
        }
    }
}
