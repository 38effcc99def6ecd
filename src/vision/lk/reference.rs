//! Reference pyramidal Lucas–Kanade: one point at a time, as Bouguet (2000) and OpenCV's
//! `calcOpticalFlowPyrLK` do it. Slow (every point reads its own window) but plain; the fast
//! grid solver in [`super::grid`] is tested against it. See [`super`] for the
//! maths and the meaning of each [`FlowStatus`].

use super::{FlowStatus, LkParams};
use crate::vision::pyramid::{PaddedImage, Pyramid};

/// Result of tracking one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointFlow {
    /// Displacement prev → cur at full resolution, px.
    pub u: f32,
    pub v: f32,
    pub status: FlowStatus,
    /// Mean absolute intensity residual over the window's central block
    /// ([`super::residual_span`]) after the last iteration (grey levels).
    pub residual: f32,
}

/// Reusable window buffers.
#[derive(Clone, Debug, Default)]
pub struct RefScratch {
    tpl: Vec<f32>,
    tgx: Vec<f32>,
    tgy: Vec<f32>,
}

/// Reads the `n×n` window of `img` whose centre is `(cx, cy)` by bilinear interpolation (all
/// taps share one fraction). `None` when the window (plus one pixel) leaves the padded buffer.
fn window_weights(img: &PaddedImage, cx: f32, cy: f32, r: usize) -> Option<(usize, [f32; 4])> {
    if !(cx.is_finite() && cy.is_finite()) {
        return None;
    }
    let b = img.border as f32;
    let r = r as f32;
    let (xf, yf) = (cx.floor(), cy.floor());
    if xf - r < -b
        || yf - r < -b
        || xf + r + 1.0 > img.width as f32 + b - 1.0
        || yf + r + 1.0 > img.height as f32 + b - 1.0
    {
        return None;
    }
    let (fx, fy) = (cx - xf, cy - yf);
    let w = [
        (1.0 - fx) * (1.0 - fy),
        fx * (1.0 - fy),
        (1.0 - fx) * fy,
        fx * fy,
    ];
    Some((
        img.index(xf as isize - r as isize, yf as isize - r as isize),
        w,
    ))
}

#[inline]
fn tap(d: &[f32], i: usize, stride: usize, w: &[f32; 4]) -> f32 {
    w[0] * d[i] + w[1] * d[i + 1] + w[2] * d[i + stride] + w[3] * d[i + stride + 1]
}

/// Tracks the point `(x, y)` of the previous frame (full-resolution pixels) into the current one,
/// starting from the full-resolution displacement `guess`.
pub fn track_point(
    prev: &Pyramid,
    cur: &Pyramid,
    x: f32,
    y: f32,
    guess: (f32, f32),
    p: &LkParams,
    s: &mut RefScratch,
) -> PointFlow {
    let nl = prev.len().min(cur.len());
    let r = p.window / 2;
    let n = 2 * r + 1;
    let area = (n * n) as f32;
    s.tpl.resize(n * n, 0.0);
    s.tgx.resize(n * n, 0.0);
    s.tgy.resize(n * n, 0.0);
    let lost = |status| PointFlow {
        u: f32::NAN,
        v: f32::NAN,
        status,
        residual: f32::NAN,
    };
    if nl == 0 {
        return lost(FlowStatus::OutOfImage);
    }
    let top = (1u32 << (nl - 1)) as f32;
    let (mut du, mut dv) = (guess.0 / top, guess.1 / top);
    let mut converged = false;
    let mut last_step = f32::INFINITY;
    for l in (0..nl).rev() {
        let scale = 1.0 / (1u32 << l) as f32;
        let (px, py) = (x * scale, y * scale);
        let pl = &prev.levels()[l];
        let ci = &cur.levels()[l].img;
        // Template and its gradients.
        let Some((t0, tw)) = window_weights(&pl.img, px, py, r) else {
            return lost(FlowStatus::OutOfImage);
        };
        let st = pl.img.stride;
        let (mut a11, mut a12, mut a22) = (0.0f32, 0.0f32, 0.0f32);
        for wy in 0..n {
            for wx in 0..n {
                let i = t0 + wy * st + wx;
                let k = wy * n + wx;
                let gx = tap(&pl.gx.data, i, st, &tw);
                let gy = tap(&pl.gy.data, i, st, &tw);
                s.tpl[k] = tap(&pl.img.data, i, st, &tw);
                s.tgx[k] = gx;
                s.tgy[k] = gy;
                a11 += gx * gx;
                a12 += gx * gy;
                a22 += gy * gy;
            }
        }
        let det = a11 * a22 - a12 * a12;
        let min_eig =
            (a11 + a22 - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt()) / (2.0 * area);
        // Written to reject NaN as well.
        let trackable =
            min_eig >= p.min_eigenvalue && det > f32::EPSILON * (a11 + a22).powi(2).max(1e-30);
        if !trackable {
            if l == 0 {
                return PointFlow {
                    u: du,
                    v: dv,
                    status: FlowStatus::LowEigenvalue,
                    residual: f32::NAN,
                };
            }
            du *= 2.0;
            dv *= 2.0;
            continue;
        }
        let (i11, i12, i22) = (a22 / det, -a12 / det, a11 / det);
        converged = false;
        let (mut pdx, mut pdy) = (0.0f32, 0.0f32);
        for it in 0..p.max_iterations {
            let Some((c0, cw)) = window_weights(ci, px + du, py + dv, r) else {
                return lost(FlowStatus::OutOfImage);
            };
            let sc = ci.stride;
            let (mut bx, mut by) = (0.0f32, 0.0f32);
            for wy in 0..n {
                for wx in 0..n {
                    let k = wy * n + wx;
                    let e = tap(&ci.data, c0 + wy * sc + wx, sc, &cw) - s.tpl[k];
                    bx += e * s.tgx[k];
                    by += e * s.tgy[k];
                }
            }
            let dx = -(i11 * bx + i12 * by);
            let dy = -(i12 * bx + i22 * by);
            if !(dx.is_finite() && dy.is_finite()) {
                return lost(FlowStatus::NonFinite);
            }
            du += dx;
            dv += dy;
            last_step = (dx * dx + dy * dy).sqrt();
            if last_step < p.epsilon {
                converged = true;
                break;
            }
            // Oscillation between two positions: take the midpoint and stop (as OpenCV).
            if it > 0 && ((dx + pdx).powi(2) + (dy + pdy).powi(2)).sqrt() < p.epsilon {
                du -= 0.5 * dx;
                dv -= 0.5 * dy;
                converged = true;
                break;
            }
            pdx = dx;
            pdy = dy;
        }
        if l > 0 {
            du *= 2.0;
            dv *= 2.0;
        }
    }
    // Final residual at full resolution.
    let ci = &cur.levels()[0].img;
    let Some((c0, cw)) = window_weights(ci, x + du, y + dv, r) else {
        return lost(FlowStatus::OutOfImage);
    };
    // Over the residual's block of the window (see `super::residual_span`), on the pixels
    // inside the image (gradients are zero outside: see `pyramid`).
    let (xi, yi) = (x.round() as isize, y.round() as isize);
    let (mut res, mut count) = (0.0f32, 0usize);
    let (wi, hi) = (ci.width as isize, ci.height as isize);
    let (rx, rn) = super::residual_span(r);
    for wy in rx..rx + rn {
        let ty = yi + wy as isize - r as isize;
        for wx in rx..rx + rn {
            let tx = xi + wx as isize - r as isize;
            if tx >= 0 && ty >= 0 && tx < wi && ty < hi {
                res += (tap(&ci.data, c0 + wy * ci.stride + wx, ci.stride, &cw)
                    - s.tpl[wy * n + wx])
                    .abs();
                count += 1;
            }
        }
    }
    let residual = res / count.max(1) as f32;
    let (w, h) = (ci.width as f32, ci.height as f32);
    let status = if !(du.is_finite() && dv.is_finite() && residual.is_finite()) {
        FlowStatus::NonFinite
    } else if !converged && last_step >= p.non_convergence_step() {
        FlowStatus::NotConverged
    } else if x + du < 0.0 || y + dv < 0.0 || x + du > w - 1.0 || y + dv > h - 1.0 {
        FlowStatus::OutOfImage
    } else if residual > p.max_residual {
        FlowStatus::LargeResidual
    } else {
        FlowStatus::Valid
    };
    PointFlow {
        u: du,
        v: dv,
        status,
        residual,
    }
}
