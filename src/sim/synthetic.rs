//! Synthetic frame pairs with exact ground truth: a smooth band-limited texture on a plane seen
//! through the exact homography of a known camera motion, and flow-error statistics against
//! that truth (end-point error over interior points, failures counted). The flow tests, the
//! kernel-equality checks and `flow_docking bench --synthetic` use it.
//!
//! This is deliberately not the ray-cast renderer of [`crate::sim::render`]: a pair here is a
//! closed-form image (a sum of plane waves) warped by a 3×3 homography, so the true flow at
//! every pixel is exact to f64 rounding, which the EPE figures need.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::stats::nearest_rank as quantile;
use crate::vision::{FlowField, GreyImage};

/// A 3×3 homography acting on homogeneous pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub [[f64; 3]; 3]);

impl Homography {
    pub fn identity() -> Self {
        Self([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    }

    /// Pure image translation by (tx, ty) px.
    pub fn translation(tx: f64, ty: f64) -> Self {
        Self([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])
    }

    /// The homography from image 1 to image 2 of the plane `nᵀX = d` (camera-1 optical frame:
    /// x right, y down, z forward; `n` unit normal, `d > 0` its distance) when camera 2 sits at
    /// `t` (camera-1 frame, metres) rotated by `yaw` (about the camera y axis, positive turns the
    /// view to the right) and then `pitch` (about x, positive turns the view down):
    /// `H = K Rᵀ (I − t nᵀ / d) K⁻¹`, `X₂ = Rᵀ (X₁ − t)`.
    #[allow(clippy::too_many_arguments)]
    pub fn plane_motion(
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        n: [f64; 3],
        d: f64,
        t: [f64; 3],
        yaw: f64,
        pitch: f64,
    ) -> Self {
        let k = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]];
        let kinv = [
            [1.0 / fx, 0.0, -cx / fx],
            [0.0, 1.0 / fy, -cy / fy],
            [0.0, 0.0, 1.0],
        ];
        let (sy, cyw) = yaw.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        // R = R_y(yaw) · R_x(−pitch): columns are camera-2 axes in camera-1 coordinates.
        let ry = [[cyw, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cyw]];
        let rx = [[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]];
        let r = mul(&ry, &rx);
        let rt = transpose(&r);
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = if i == j { 1.0 } else { 0.0 } - t[i] * n[j] / d;
            }
        }
        Self(mul(&k, &mul(&rt, &mul(&m, &kinv))))
    }

    /// Looming toward a fronto-parallel wall at `depth` by `tz` metres with small yaw/pitch.
    pub fn looming(fx: f64, cx: f64, cy: f64, depth: f64, tz: f64, yaw: f64, pitch: f64) -> Self {
        Self::plane_motion(
            fx,
            fx,
            cx,
            cy,
            [0.0, 0.0, 1.0],
            depth,
            [0.0, 0.0, tz],
            yaw,
            pitch,
        )
    }

    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let h = &self.0;
        let w = h[2][0] * x + h[2][1] * y + h[2][2];
        (
            (h[0][0] * x + h[0][1] * y + h[0][2]) / w,
            (h[1][0] * x + h[1][1] * y + h[1][2]) / w,
        )
    }

    /// The inverse (adjugate / determinant); `None` when singular.
    pub fn inverse(&self) -> Option<Self> {
        let m = &self.0;
        let c = |a: usize, b: usize, c: usize, d: usize| m[a][b] * m[c][d] - m[a][d] * m[c][b];
        let adj = [
            [c(1, 1, 2, 2), -c(0, 1, 2, 2), c(0, 1, 1, 2)],
            [-c(1, 0, 2, 2), c(0, 0, 2, 2), -c(0, 0, 1, 2)],
            [c(1, 0, 2, 1), -c(0, 0, 2, 1), c(0, 0, 1, 1)],
        ];
        let det = m[0][0] * adj[0][0] + m[0][1] * adj[1][0] + m[0][2] * adj[2][0];
        if !det.is_finite() || det.abs() < 1e-300 {
            return None;
        }
        let mut out = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                out[i][j] = adj[i][j] / det;
            }
        }
        Some(Self(out))
    }

    /// Ground-truth displacement `H(p) − p` of point p of image 1.
    pub fn flow(&self, x: f32, y: f32) -> (f32, f32) {
        let (a, b) = self.apply(x as f64, y as f64);
        ((a - x as f64) as f32, (b - y as f64) as f32)
    }
}

fn mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn transpose(a: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = a[j][i];
        }
    }
    o
}

/// A smooth, band-limited procedural texture: a sum of plane waves of random orientation,
/// wavelengths log-uniform in `[min_wavelength, max_wavelength]` px, about grey 128.
#[derive(Clone, Debug)]
pub struct Texture {
    waves: Vec<(f64, f64, f64, f64)>, // (kx, ky, phase, amplitude)
}

impl Texture {
    pub fn new(
        seed: u64,
        components: usize,
        min_wavelength: f64,
        max_wavelength: f64,
        contrast: f64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let amp = contrast / (components.max(1) as f64 / 2.0).sqrt();
        let waves = (0..components)
            .map(|_| {
                let th: f64 = rng.random_range(0.0..std::f64::consts::PI);
                let lam = (min_wavelength.ln()
                    + rng.random::<f64>() * (max_wavelength / min_wavelength).ln())
                .exp();
                let k = 2.0 * std::f64::consts::PI / lam;
                (
                    k * th.cos(),
                    k * th.sin(),
                    rng.random_range(0.0..std::f64::consts::TAU),
                    amp,
                )
            })
            .collect();
        Self { waves }
    }

    /// The default test texture (std ≈ 40 grey levels, wavelengths 5–60 px).
    pub fn standard(seed: u64) -> Self {
        Self::new(seed, 14, 5.0, 60.0, 40.0)
    }

    /// Intensity at texture point (x, y) (image-1 pixel coordinates), clamped to 0..255.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        let s: f64 = self
            .waves
            .iter()
            .map(|&(kx, ky, ph, a)| a * (kx * x + ky * y + ph).sin())
            .sum();
        (128.0 + s).clamp(0.0, 255.0)
    }
}

/// Renders image 2 of a `w×h` camera: pixel p shows the texture at `to_tex(p)` averaged over the
/// pixel's footprint (`ss×ss` samples), plus Gaussian noise of std `noise` (seeded).
pub fn render(
    tex: &Texture,
    w: usize,
    h: usize,
    to_tex: &Homography,
    ss: usize,
    noise: f64,
    seed: u64,
) -> GreyImage {
    let ss = ss.max(1);
    let mut img = GreyImage::new(w, h);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for sy in 0..ss {
                for sx in 0..ss {
                    let px = x as f64 + (sx as f64 + 0.5) / ss as f64 - 0.5;
                    let py = y as f64 + (sy as f64 + 0.5) / ss as f64 - 0.5;
                    let (tx, ty) = to_tex.apply(px, py);
                    acc += tex.at(tx, ty);
                }
            }
            let mut v = acc / (ss * ss) as f64;
            if noise > 0.0 {
                // Box–Muller.
                let u1: f64 = rng.random::<f64>().max(1e-12);
                let u2: f64 = rng.random();
                v += noise * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            }
            img.data[y * w + x] = v.clamp(0.0, 255.0) as f32;
        }
    }
    img
}

/// A rendered frame pair with its exact image-1 → image-2 homography.
#[derive(Clone, Debug)]
pub struct SyntheticPair {
    pub a: GreyImage,
    pub b: GreyImage,
    pub truth: Homography,
}

/// Renders frame A (texture seen directly) and frame B (seen through `truth`).
pub fn render_pair(
    tex: &Texture,
    w: usize,
    h: usize,
    truth: Homography,
    noise: f64,
    seed: u64,
) -> SyntheticPair {
    let inv = truth.inverse().unwrap_or_else(Homography::identity);
    SyntheticPair {
        a: render(tex, w, h, &Homography::identity(), 3, noise, seed),
        b: render(tex, w, h, &inv, 3, noise, seed.wrapping_add(1)),
        truth,
    }
}

/// The benchmark's standard synthetic motion at size `w×h`: 60° horizontal field of view,
/// wall at 2 m, 4 cm forward with 0.3° yaw and −0.2° pitch (≈ 1–3 px of flow at 640×480).
pub fn standard_motion(w: usize, h: usize) -> Homography {
    let fx = (w as f64 / 2.0) / (30f64.to_radians().tan());
    Homography::looming(
        fx,
        (w as f64 - 1.0) / 2.0,
        (h as f64 - 1.0) / 2.0,
        2.0,
        0.04,
        0.3f64.to_radians(),
        -0.2f64.to_radians(),
    )
}

/// Flow error statistics against a ground truth.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct FlowErrors {
    /// Points evaluated (interior: at least `margin` px from every edge in image 1, true end
    /// point inside image 2 with the same margin).
    pub points: usize,
    /// Invalid vectors among them.
    pub failures: usize,
    /// Median end-point error with failures counted as infinitely wrong, px.
    pub median_epe: f64,
    /// Median end-point error of the valid vectors only, px.
    pub median_epe_valid: f64,
    /// Mean end-point error of the valid vectors, px.
    pub mean_epe_valid: f64,
    /// 95th percentile end-point error of the valid vectors, px.
    pub p95_epe_valid: f64,
}

impl FlowErrors {
    pub fn failure_fraction(&self) -> f64 {
        if self.points == 0 {
            1.0
        } else {
            self.failures as f64 / self.points as f64
        }
    }
}

/// Compares `field` with the exact flow `truth(x, y)` over the interior (see [`FlowErrors`]).
pub fn flow_errors(
    field: &FlowField,
    w: usize,
    h: usize,
    margin: f32,
    truth: impl Fn(f32, f32) -> (f32, f32),
) -> FlowErrors {
    let (wm, hm) = (w as f32 - 1.0 - margin, h as f32 - 1.0 - margin);
    let mut all = Vec::new();
    let mut good = Vec::new();
    let mut failures = 0;
    for j in 0..field.rows {
        for i in 0..field.cols {
            let (x, y) = field.position(i, j);
            let (tu, tv) = truth(x, y);
            let inside = |a: f32, b: f32| a >= margin && b >= margin && a <= wm && b <= hm;
            if !inside(x, y) || !inside(x + tu, y + tv) {
                continue;
            }
            let k = field.index(i, j);
            if field.valid[k] {
                let e = (((field.u[k] - tu) as f64).powi(2) + ((field.v[k] - tv) as f64).powi(2))
                    .sqrt();
                all.push(e);
                good.push(e);
            } else {
                failures += 1;
                all.push(f64::INFINITY);
            }
        }
    }
    all.sort_by(f64::total_cmp);
    good.sort_by(f64::total_cmp);
    FlowErrors {
        points: all.len(),
        failures,
        median_epe: quantile(&all, 0.5),
        median_epe_valid: quantile(&good, 0.5),
        mean_epe_valid: if good.is_empty() {
            f64::NAN
        } else {
            good.iter().sum::<f64>() / good.len() as f64
        },
        p95_epe_valid: quantile(&good, 0.95),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_inverse_and_looming_expands() {
        let h = standard_motion(640, 480);
        let inv = h.inverse().unwrap();
        let (x, y) = inv.apply(h.apply(100.0, 50.0).0, h.apply(100.0, 50.0).1);
        assert!((x - 100.0).abs() < 1e-9 && (y - 50.0).abs() < 1e-9);
        // Pure looming: points move away from the centre.
        let l = Homography::looming(500.0, 320.0, 240.0, 2.0, 0.1, 0.0, 0.0);
        let (u, v) = l.flow(420.0, 240.0);
        assert!(u > 0.0 && v.abs() < 1e-6);
        assert!((u - 100.0 * (1.0 / 0.95 - 1.0) as f32).abs() < 1e-3);
        // Positive yaw turns the view right: the image content moves left.
        let r = Homography::looming(500.0, 320.0, 240.0, 2.0, 0.0, 0.01, 0.0);
        assert!(r.flow(320.0, 240.0).0 < -4.0);
    }
}
