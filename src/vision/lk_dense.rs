//! Shared-window Lucas–Kanade on a grid (the fast solver behind
//! [`super::lk::LucasKanade::grid_flow`] and `region_flow`).
//!
//! The normal equations of [`super::lk`] for grid point k with window `W_k`:
//! `G_k Δ_k = −b_k`, `G_k = Σ_{W_k} g gᵀ`, `b_k = Σ_{W_k} e·g`, `e(x) = J(x + d(x)) − I(x)`.
//! Windows of neighbouring grid points overlap (n²/s² times: 9× for n = 15, s = 5), so instead of
//! reading every window per point:
//! * `G_k` comes from column sums: for grid row j, `C(x) = Σ_{|y−y_j|≤r} [gx², gx·gy, gy²](x, y)`
//!   (one pass over the n rows, vectorised along x), then `G_k = Σ_{|x−x_k|≤r} C(x)`. The
//!   gradients are the previous frame's, fixed, so `G_k⁻¹` is formed once per level.
//! * per iteration the current level is warped **once**: `e(x) = J(x + d(x)) − I(x)` for every
//!   pixel of the grid's windows, with `d(x)` the bilinear interpolation of the grid estimates
//!   (constant beyond the outer grid points), and `b_k` is box-summed from `e·gx`, `e·gy` the same
//!   way as `G_k`. `Σ|e|` gives each vector's residual.
//!
//! Where the true flow is smooth across a window (affine to first order, as for a plane) the
//! interpolated field matches it and the solution is that of per-point LK; on discontinuities
//! the interpolation couples neighbours (a smoothing that damps, never amplifies, grid-scale
//! oscillation). Converged points stop updating; pixel rows no active point needs are not
//! warped.

use super::flow::FlowField;
use super::lk::{FlowStatus, LkParams};
use super::pyramid::{PaddedImage, Pyramid, PyramidLevel};

/// A grid of whole-pixel positions `x0 + i·step`, `y0 + j·step` at one pyramid level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DenseGrid {
    pub x0: usize,
    pub y0: usize,
    pub step: usize,
    pub cols: usize,
    pub rows: usize,
}

impl DenseGrid {
    /// The grid of spacing `step` covering a `w×h` image, centred (first and last points within
    /// `step/2` of the edges).
    pub fn covering(w: usize, h: usize, step: usize) -> Self {
        let step = step.max(1);
        let cols = if w == 0 { 0 } else { (w - 1) / step + 1 };
        let rows = if h == 0 { 0 } else { (h - 1) / step + 1 };
        let x0 = if w == 0 { 0 } else { ((w - 1) - (cols - 1) * step) / 2 };
        let y0 = if h == 0 { 0 } else { ((h - 1) - (rows - 1) * step) / 2 };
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
    pub fn in_rect(w: usize, h: usize, x0: f32, y0: f32, x1: f32, y1: f32, step: usize) -> Option<Self> {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) || w == 0 || h == 0 {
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

    /// Continuous grid coordinates of `(x, y)`, clamped to the grid: the cell (i0, j0) with
    /// i0 ≤ cols−2 (when cols ≥ 2) and the fractions.
    #[inline]
    fn cell(&self, x: f32, y: f32) -> (usize, usize, f32, f32) {
        let f = |p: f32, o: usize, n: usize| -> (usize, f32) {
            if n < 2 {
                return (0, 0.0);
            }
            let g = ((p - o as f32) / self.step as f32).clamp(0.0, (n - 1) as f32);
            let i = (g.floor() as usize).min(n - 2);
            (i, g - i as f32)
        };
        let (i, fx) = f(x, self.x0, self.cols);
        let (j, fy) = f(y, self.y0, self.rows);
        (i, j, fx, fy)
    }
}

/// Bilinear interpolation of grid values `a` (row-major over `g`) at `(x, y)`.
#[inline]
fn interp(g: &DenseGrid, a: &[f32], x: f32, y: f32) -> f32 {
    let (i, j, fx, fy) = g.cell(x, y);
    let i1 = (i + 1).min(g.cols - 1);
    let j1 = (j + 1).min(g.rows - 1);
    let v00 = a[j * g.cols + i];
    let v10 = a[j * g.cols + i1];
    let v01 = a[j1 * g.cols + i];
    let v11 = a[j1 * g.cols + i1];
    let top = v00 + fx * (v10 - v00);
    let bot = v01 + fx * (v11 - v01);
    top + fy * (bot - top)
}

/// Bilinear interpolation of the valid vectors of `f` at `(x, y)` (weights renormalised over
/// the valid corners); `(0, 0)` when none of the four corners is valid.
fn interp_valid(f: &FlowField, x: f32, y: f32) -> (f32, f32) {
    if f.cols == 0 || f.rows == 0 || !(f.step > 0.0) {
        return (0.0, 0.0);
    }
    let gx = ((x - f.x0) / f.step).clamp(0.0, (f.cols - 1) as f32);
    let gy = ((y - f.y0) / f.step).clamp(0.0, (f.rows - 1) as f32);
    let i0 = gx.floor() as usize;
    let j0 = gy.floor() as usize;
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
    if sw > 1e-6 { (su / sw, sv / sw) } else { (0.0, 0.0) }
}

/// Reusable buffers of the shared-window solver.
#[derive(Debug, Default)]
pub struct DenseSolver {
    // Per grid point of the level being solved.
    du: Vec<f32>,
    dv: Vec<f32>,
    init_u: Vec<f32>,
    init_v: Vec<f32>,
    inv: Vec<[f32; 3]>,
    active: Vec<bool>,
    st: Vec<FlowStatus>,
    res: Vec<f32>,
    last_step: Vec<f32>,
    pdx: Vec<f32>,
    pdy: Vec<f32>,
    // The coarser level's solution (initialises the finer one).
    cu: Vec<f32>,
    cv: Vec<f32>,
    // Per pixel / column of the region covered by the windows.
    err: Vec<f32>,
    abserr: Vec<f32>,
    c0: Vec<f32>,
    c1: Vec<f32>,
    c2: Vec<f32>,
    xi: Vec<usize>,
    xf: Vec<f32>,
    ru: Vec<f32>,
    rv: Vec<f32>,
    need: Vec<bool>,
    row_active: Vec<bool>,
}

impl DenseSolver {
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
        let mut coarse: Option<DenseGrid> = None;
        for l in (0..nl).rev() {
            let pl = &prev.levels()[l];
            let g = DenseGrid::covering(pl.img.width, pl.img.height, p.grid_step);
            let np = g.len();
            self.du.clear();
            self.dv.clear();
            match coarse {
                None => {
                    self.du.resize(np, 0.0);
                    self.dv.resize(np, 0.0);
                }
                Some(gc) => {
                    for j in 0..g.rows {
                        for i in 0..g.cols {
                            let x = 0.5 * (g.x0 + i * g.step) as f32;
                            let y = 0.5 * (g.y0 + j * g.step) as f32;
                            self.du.push(2.0 * interp(&gc, &self.cu, x, y));
                            self.dv.push(2.0 * interp(&gc, &self.cv, x, y));
                        }
                    }
                }
            }
            self.solve_level(pl, &cur.levels()[l].img, &g, p);
            if l > 0 {
                std::mem::swap(&mut self.du, &mut self.cu);
                std::mem::swap(&mut self.dv, &mut self.cv);
                coarse = Some(g);
            } else {
                self.finish(pl, &g, p, out, status, residual);
            }
        }
        if nl == 0 {
            out.reset(0, 0, 0.0, 0.0, p.grid_step as f32);
            status.clear();
            residual.clear();
        }
    }

    /// Full-resolution flow on `grid`, initialised from `init` (valid vectors interpolated).
    #[allow(clippy::too_many_arguments)]
    pub fn region_flow(
        &mut self,
        prev: &Pyramid,
        cur: &Pyramid,
        p: &LkParams,
        grid: &DenseGrid,
        init: &FlowField,
        out: &mut FlowField,
        status: &mut Vec<FlowStatus>,
    ) {
        if prev.is_empty() || cur.is_empty() {
            out.reset(0, 0, 0.0, 0.0, grid.step as f32);
            status.clear();
            return;
        }
        self.du.clear();
        self.dv.clear();
        for j in 0..grid.rows {
            for i in 0..grid.cols {
                let (u, v) = interp_valid(init, (grid.x0 + i * grid.step) as f32, (grid.y0 + j * grid.step) as f32);
                self.du.push(u);
                self.dv.push(v);
            }
        }
        let pl = &prev.levels()[0];
        self.solve_level(pl, &cur.levels()[0].img, grid, p);
        // Residuals are not reported for regions; reuse `cu` as the scratch sink.
        let mut res = std::mem::take(&mut self.cu);
        self.finish(pl, grid, p, out, status, &mut res);
        self.cu = res;
    }

    /// Final checks at full resolution and output.
    fn finish(
        &self,
        pl: &PyramidLevel,
        g: &DenseGrid,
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
                let (x, y) = ((g.x0 + i * g.step) as f32, (g.y0 + j * g.step) as f32);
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

    /// Solves one level: `self.du/dv` hold the initial displacements (level pixels) on entry
    /// and the solution on exit; `self.st` the status, `self.res` the residuals.
    fn solve_level(&mut self, pl: &PyramidLevel, ci: &PaddedImage, g: &DenseGrid, p: &LkParams) {
        let r = p.radius();
        let n = 2 * r + 1;
        let area = (n * n) as f32;
        let np = g.len();
        let (cols, rows, step) = (g.cols, g.rows, g.step);
        let rw = (cols - 1) * step + n;
        let rh = (rows - 1) * step + n;
        let ox = g.x0 as isize - r as isize;
        let oy = g.y0 as isize - r as isize;
        let border = pl.img.border as f32;
        let (wl, hl) = (pl.img.width as f32, pl.img.height as f32);

        self.init_u.clear();
        self.init_u.extend_from_slice(&self.du);
        self.init_v.clear();
        self.init_v.extend_from_slice(&self.dv);
        self.inv.clear();
        self.inv.resize(np, [0.0; 3]);
        self.active.clear();
        self.active.resize(np, false);
        self.st.clear();
        self.st.resize(np, FlowStatus::LowEigenvalue);
        self.res.clear();
        self.res.resize(np, f32::NAN);
        self.last_step.clear();
        self.last_step.resize(np, f32::INFINITY);
        self.pdx.clear();
        self.pdx.resize(np, 0.0);
        self.pdy.clear();
        self.pdy.resize(np, 0.0);
        for b in [&mut self.c0, &mut self.c1, &mut self.c2] {
            b.clear();
            b.resize(rw, 0.0);
        }

        // Structure tensors from column sums of the gradient products.
        for j in 0..rows {
            self.c0.fill(0.0);
            self.c1.fill(0.0);
            self.c2.fill(0.0);
            for wy in 0..n {
                let y = oy + (j * step + wy) as isize;
                let s = pl.gx.index(ox, y);
                let gx = &pl.gx.data[s..s + rw];
                let gy = &pl.gy.data[s..s + rw];
                for c in 0..rw {
                    let (a, b) = (gx[c], gy[c]);
                    self.c0[c] += a * a;
                    self.c1[c] += a * b;
                    self.c2[c] += b * b;
                }
            }
            for i in 0..cols {
                let k = j * cols + i;
                let s = i * step;
                let a11: f32 = self.c0[s..s + n].iter().sum();
                let a12: f32 = self.c1[s..s + n].iter().sum();
                let a22: f32 = self.c2[s..s + n].iter().sum();
                let det = a11 * a22 - a12 * a12;
                let min_eig = (a11 + a22 - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt()) / (2.0 * area);
                if min_eig >= p.min_eigenvalue && det > f32::EPSILON * (a11 + a22).powi(2).max(1e-30) {
                    self.inv[k] = [a22 / det, -a12 / det, a11 / det];
                    self.active[k] = true;
                    self.st[k] = FlowStatus::NotConverged;
                }
            }
        }

        // Column → grid-cell tables for interpolating the displacement field along x.
        self.xi.clear();
        self.xf.clear();
        for c in 0..rw {
            let x = ox + c as isize;
            let (i, _, fx, _) = g.cell(x as f32, g.y0 as f32);
            self.xi.push(i);
            self.xf.push(fx);
        }
        self.err.clear();
        self.err.resize(rw * rh, 0.0);
        self.abserr.clear();
        self.abserr.resize(rw * rh, 0.0);
        self.ru.resize(cols + 1, 0.0);
        self.rv.resize(cols + 1, 0.0);
        self.need.clear();
        self.need.resize(rh, false);
        self.row_active.clear();
        self.row_active.resize(rows, false);

        for it in 0..p.max_iterations {
            let mut any = false;
            for j in 0..rows {
                let a = self.active[j * cols..(j + 1) * cols].iter().any(|&a| a);
                self.row_active[j] = a;
                any |= a;
            }
            if !any {
                break;
            }
            self.need.fill(false);
            for j in 0..rows {
                if self.row_active[j] {
                    self.need[j * step..j * step + n].fill(true);
                }
            }
            // Warp the current level by the interpolated field d(x) and linearise each point's
            // constant-displacement residual about it:
            //   J(x + d_k) − I(x) ≈ e(x) + gᵀ(d_k − d(x)),  e(x) = J(x + d(x)) − I(x),
            // so b_k(d_k) = Σ g·e'(x) + G_k d_k with e' = e − gᵀd(x), and the Gauss–Newton
            // solution of G_k d_k = −b_k(d_k) is d_k = −G_k⁻¹ Σ g·e'.
            for ry in 0..rh {
                if !self.need[ry] {
                    continue;
                }
                let y = oy + ry as isize;
                let (_, j0, _, fy) = g.cell(g.x0 as f32, y as f32);
                let j1 = (j0 + 1).min(rows - 1);
                for i in 0..cols {
                    let (a, b) = (self.du[j0 * cols + i], self.du[j1 * cols + i]);
                    self.ru[i] = a + fy * (b - a);
                    let (a, b) = (self.dv[j0 * cols + i], self.dv[j1 * cols + i]);
                    self.rv[i] = a + fy * (b - a);
                }
                self.ru[cols] = self.ru[cols - 1];
                self.rv[cols] = self.rv[cols - 1];
                let s = pl.img.index(ox, y);
                let prow = &pl.img.data[s..s + rw];
                let gxr = &pl.gx.data[s..s + rw];
                let gyr = &pl.gy.data[s..s + rw];
                let erow = &mut self.err[ry * rw..(ry + 1) * rw];
                let arow = &mut self.abserr[ry * rw..(ry + 1) * rw];
                let yf = y as f32;
                // The residual counts only pixels inside the image (as the gradients, zero
                // outside, do for G and b).
                let row_in = y >= 0 && y < pl.img.height as isize;
                let (cin0, cin1) = (
                    (-ox).max(0) as usize,
                    ((pl.img.width as isize - ox).max(0) as usize).min(rw),
                );
                for c in 0..rw {
                    let i = self.xi[c];
                    let fx = self.xf[c];
                    let u = self.ru[i] + fx * (self.ru[i + 1] - self.ru[i]);
                    let v = self.rv[i] + fx * (self.rv[i + 1] - self.rv[i]);
                    let e = ci.sample((ox + c as isize) as f32 + u, yf + v) - prow[c];
                    arow[c] = e.abs();
                    erow[c] = e - (gxr[c] * u + gyr[c] * v);
                }
                if !row_in {
                    arow.fill(0.0);
                } else {
                    arow[..cin0.min(rw)].fill(0.0);
                    arow[cin1.max(cin0.min(rw))..].fill(0.0);
                }
            }
            // b_k from column sums of e·gx, e·gy, |e|; update the active points.
            for j in 0..rows {
                if !self.row_active[j] {
                    continue;
                }
                self.c0.fill(0.0);
                self.c1.fill(0.0);
                self.c2.fill(0.0);
                for wy in 0..n {
                    let ry = j * step + wy;
                    let y = oy + ry as isize;
                    let s = pl.gx.index(ox, y);
                    let gx = &pl.gx.data[s..s + rw];
                    let gy = &pl.gy.data[s..s + rw];
                    let e = &self.err[ry * rw..(ry + 1) * rw];
                    let ea = &self.abserr[ry * rw..(ry + 1) * rw];
                    for c in 0..rw {
                        self.c0[c] += e[c] * gx[c];
                        self.c1[c] += e[c] * gy[c];
                        self.c2[c] += ea[c];
                    }
                }
                for i in 0..cols {
                    let k = j * cols + i;
                    if !self.active[k] {
                        continue;
                    }
                    let s = i * step;
                    let bx: f32 = self.c0[s..s + n].iter().sum();
                    let by: f32 = self.c1[s..s + n].iter().sum();
                    let ba: f32 = self.c2[s..s + n].iter().sum();
                    let [i11, i12, i22] = self.inv[k];
                    let dx = -(i11 * bx + i12 * by) - self.du[k];
                    let dy = -(i12 * bx + i22 * by) - self.dv[k];
                    let (xk, yk) = ((g.x0 + i * step) as isize, (g.y0 + j * step) as isize);
                    let ri = r as isize;
                    let inside = ((xk + ri).min(pl.img.width as isize - 1) - (xk - ri).max(0) + 1)
                        * ((yk + ri).min(pl.img.height as isize - 1) - (yk - ri).max(0) + 1);
                    self.res[k] = ba / inside.max(1) as f32;
                    if !(dx.is_finite() && dy.is_finite()) {
                        self.active[k] = false;
                        self.st[k] = FlowStatus::NonFinite;
                        self.du[k] = self.init_u[k];
                        self.dv[k] = self.init_v[k];
                        continue;
                    }
                    self.du[k] += dx;
                    self.dv[k] += dy;
                    let len = (dx * dx + dy * dy).sqrt();
                    self.last_step[k] = len;
                    if len < p.epsilon {
                        self.active[k] = false;
                        self.st[k] = FlowStatus::Valid;
                    } else if it > 0 && ((dx + self.pdx[k]).powi(2) + (dy + self.pdy[k]).powi(2)).sqrt() < p.epsilon {
                        self.du[k] -= 0.5 * dx;
                        self.dv[k] -= 0.5 * dy;
                        self.active[k] = false;
                        self.st[k] = FlowStatus::Valid;
                    }
                    self.pdx[k] = dx;
                    self.pdy[k] = dy;
                    let (x, y) = (
                        (g.x0 + i * step) as f32 + self.du[k],
                        (g.y0 + j * step) as f32 + self.dv[k],
                    );
                    if x < -border || y < -border || x > wl - 1.0 + border || y > hl - 1.0 + border {
                        self.active[k] = false;
                        self.st[k] = FlowStatus::OutOfImage;
                        self.du[k] = self.init_u[k];
                        self.dv[k] = self.init_v[k];
                    }
                }
            }
        }
        let limit = p.non_convergence_step();
        for k in 0..np {
            if self.active[k] {
                self.st[k] = if self.last_step[k] >= limit {
                    FlowStatus::NotConverged
                } else {
                    FlowStatus::Valid
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_geometry() {
        let g = DenseGrid::covering(640, 480, 5);
        assert_eq!((g.cols, g.rows, g.x0, g.y0), (128, 96, 2, 2));
        assert_eq!(g.x0 + (g.cols - 1) * g.step, 637);
        let g = DenseGrid::covering(1, 1, 5);
        assert_eq!((g.cols, g.rows, g.x0, g.y0), (1, 1, 0, 0));
        let r = DenseGrid::in_rect(100, 80, 10.2, -5.0, 20.0, 200.0, 2).unwrap();
        assert_eq!((r.x0, r.y0, r.cols, r.rows), (11, 0, 5, 40));
        assert!(DenseGrid::in_rect(100, 80, 50.0, 10.0, 40.0, 20.0, 1).is_none());
        assert!(DenseGrid::in_rect(100, 80, f32::NAN, 10.0, 40.0, 20.0, 1).is_none());
    }

    #[test]
    fn interpolation_is_exact_on_nodes_and_linear_between() {
        let g = DenseGrid {
            x0: 2,
            y0: 3,
            step: 4,
            cols: 3,
            rows: 2,
        };
        let a: Vec<f32> = (0..6).map(|k| ((k % 3) * 10 + (k / 3) * 100) as f32).collect();
        assert_eq!(interp(&g, &a, 2.0, 3.0), 0.0);
        assert_eq!(interp(&g, &a, 10.0, 7.0), 120.0);
        assert!((interp(&g, &a, 4.0, 5.0) - 55.0).abs() < 1e-4);
        assert_eq!(interp(&g, &a, -50.0, -50.0), 0.0); // clamped
    }
}
