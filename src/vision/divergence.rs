//! Divergence D = ∂u/∂x + ∂v/∂y (eq. 1) measured in patches placed about an anchor point (the FOE,
//! or the principal point for the comparison estimator).
//!
//! In each patch the flow is fitted by least squares with a local quadratic model
//! u = a0 + a1·dx + a2·dy + a3·dx² + a4·dx·dy + a5·dy² (likewise v with b), dx, dy from the patch
//! centre, and the patch's divergence is the derivative sum *at the centre*, a1 + b2 (px/px per
//! frame; divide by Δt for 1/s). The exact motion field of a plane (eq. 7–8) is quadratic in
//! (x, y), so the model is exact for it; on a grid symmetric about the centre the linear
//! coefficients are orthogonal to the quadratic ones, so they are estimated with the same variance
//! as by a plain affine fit. Outliers (occlusion edges, failed vectors the tracker did not flag)
//! are down-weighted by iteratively reweighted least squares with Huber weights on the residual
//! norm (scale from the median absolute residual). An affine model would leave the quadratic part
//! in the residuals, which makes the robust weights asymmetric and biases D (measured: ~0.1 % on
//! exact fields, 1 % on τ_centre); the quadratic model leaves none. This differentiates the flow
//! LK measured; it does not assume an affine *image motion* model for the flow itself.
//!
//! Layouts (paper §IV-B/C; sizes and distances in pixels at `reference_width`, scaled with the
//! image width, angles counter-clockwise from the image's +x axis, 90° = up):
//! * `onboard` — two 40×40 patches at 45° either side of the vertical through the FOE, 25 px
//!   away, above it only (the onboard docking experiment; avoids the floor). The default.
//! * `four_45` — four patches at 45°, 135°, 225°, 315°, 12 px from the FOE (indoor sequence).
//!   The paper does not give their size; we use 17×17, the largest that does not overlap.
//! * `single_51` — one 51×51 patch centred on the FOE (outdoor sequences).
//! * `custom` — `patch.count` patches of `patch.size`, `patch.distance` away at `patch.angles`.
//!
//! `patch.above_only` drops patches whose centre lies below the anchor (a ground robot's floor).

use nalgebra::{Matrix6, Vector6};

use crate::vision::FlowField;

/// A patch relative to its anchor: centre offset (px, image axes, y down) and side length (px).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchSpec {
    pub dx: f64,
    pub dy: f64,
    pub size: f64,
}

/// Named patch layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    Onboard,
    Four45,
    Single51,
    Custom,
}

impl Layout {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "onboard" => Some(Self::Onboard),
            "four_45" => Some(Self::Four45),
            "single_51" => Some(Self::Single51),
            "custom" => Some(Self::Custom),
            _ => None,
        }
    }
}

/// Patch configuration (from `patch.*` parameters).
#[derive(Clone, Debug, PartialEq)]
pub struct PatchConfig {
    pub layout: Layout,
    pub size: f64,
    pub distance: f64,
    pub angles_deg: Vec<f64>,
    pub above_only: bool,
    /// Image width the pixel sizes refer to (0: no scaling).
    pub reference_width: f64,
}

impl PatchConfig {
    /// The patches for an image `image_width` pixels wide.
    pub fn patches(&self, image_width: usize) -> Vec<PatchSpec> {
        let mut out = Vec::new();
        self.patches_into(image_width, &mut out);
        out
    }

    /// Factor from `reference_width` pixels to the image's (1 without a reference width).
    pub fn scale(&self, image_width: usize) -> f64 {
        if self.reference_width > 0.0 {
            image_width as f64 / self.reference_width
        } else {
            1.0
        }
    }

    /// Spacing of the dense patch flow for an image `image_width` pixels wide: `step` pixels at
    /// `reference_width`, scaled like the patches (rounded, at least 1), so that a patch is
    /// sampled by the same number of vectors at every resolution.
    pub fn sample_step(&self, step: usize, image_width: usize) -> usize {
        ((step.max(1) as f64 * self.scale(image_width)).round() as usize).max(1)
    }

    /// [`Self::patches`] into a reused buffer (the per-frame path allocates nothing).
    pub fn patches_into(&self, image_width: usize, out: &mut Vec<PatchSpec>) {
        let (size, dist, angles): (f64, f64, &[f64]) = match self.layout {
            Layout::Onboard => (40.0, 25.0, &[45.0, 135.0]),
            Layout::Four45 => (17.0, 12.0, &[45.0, 135.0, 225.0, 315.0]),
            Layout::Single51 => (51.0, 0.0, &[0.0]),
            Layout::Custom => (self.size, self.distance, &self.angles_deg),
        };
        let scale = self.scale(image_width);
        out.clear();
        out.extend(
            angles
                .iter()
                .map(|a| {
                    let t = a.to_radians();
                    PatchSpec {
                        dx: dist * scale * t.cos(),
                        dy: -dist * scale * t.sin(),
                        size: size * scale,
                    }
                })
                .filter(|p| !self.above_only || p.dy <= 1e-9),
        );
    }
}

/// Result of the local fit in one patch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalFit {
    /// Divergence a1 + b2 at the centre (per frame).
    pub divergence: f64,
    /// u = a0 + a1 dx + a2 dy + a3 dx² + a4 dx dy + a5 dy², likewise v with b.
    pub a: [f64; 6],
    pub b: [f64; 6],
    pub vectors: usize,
    /// Weighted RMS residual (px per frame).
    pub rms: f64,
    /// Standard error of `divergence` (per frame) from the least-squares covariance, treating
    /// the vectors as independent: Var(a1 + b2) = (rms²/2)·([M⁻¹]₁₁ + [M⁻¹]₂₂) with M the
    /// (weighted) normal matrix of the basis and rms² split evenly between u and v. Vectors of
    /// a dense LK field are correlated over the tracking window; the caller scales this by the
    /// square root of the number of vectors per independent window (see
    /// `estimator::Core::measure_patches`).
    pub divergence_se: f64,
}

/// Reusable buffers for [`fit_local`].
#[derive(Default, Clone, Debug)]
pub struct FitScratch {
    pts: Vec<[f64; 4]>,
    w: Vec<f64>,
    r: Vec<f64>,
    sorted: Vec<f64>,
}

/// Fits the local quadratic model to the valid vectors of `field` inside the axis-aligned box
/// `[cx − half, cx + half]²`, about the centre (cx, cy). `None` with fewer than `min_vectors`
/// vectors or a degenerate point set.
pub fn fit_local(
    field: &FlowField,
    cx: f64,
    cy: f64,
    half: f64,
    min_vectors: usize,
    s: &mut FitScratch,
) -> Option<LocalFit> {
    s.pts.clear();
    for j in 0..field.rows {
        for i in 0..field.cols {
            let k = field.index(i, j);
            if !field.valid[k] {
                continue;
            }
            let (x, y) = field.position(i, j);
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            if dx.abs() <= half + 1e-9 && dy.abs() <= half + 1e-9 {
                s.pts.push([dx, dy, field.u[k] as f64, field.v[k] as f64]);
            }
        }
    }
    if s.pts.len() < min_vectors.max(8) {
        return None;
    }
    s.w.clear();
    s.w.resize(s.pts.len(), 1.0);
    let mut fit = solve(&s.pts, &s.w)?;
    for _ in 0..3 {
        s.r.clear();
        s.r.extend(s.pts.iter().map(|p| residual(&fit, p)));
        // The median residual (the element a full sort would put at len/2), by selection.
        s.sorted.clear();
        s.sorted.extend_from_slice(&s.r);
        let mid = s.sorted.len() / 2;
        let (_, &mut med, _) = s.sorted.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
        let scale = (med / 0.6745).max(1e-3);
        let k = 1.345 * scale;
        for (w, &r) in s.w.iter_mut().zip(&s.r) {
            *w = if r <= k { 1.0 } else { k / r };
        }
        fit = solve(&s.pts, &s.w)?;
    }
    let (mut sw, mut sr) = (0.0, 0.0);
    for (p, &w) in s.pts.iter().zip(&s.w) {
        let r = residual(&fit, p);
        sw += w;
        sr += w * r * r;
    }
    fit.rms = (sr / sw.max(1e-12)).sqrt();
    // Residual variance with the 12 fitted coefficients removed from the degrees of freedom.
    let dof = (sw - 12.0 * sw / s.pts.len() as f64).max(1.0);
    let var = sr / dof;
    fit.divergence_se = (0.5 * var * fit.divergence_se).sqrt();
    fit.vectors = s.pts.len();
    fit.divergence.is_finite().then_some(fit)
}

#[inline]
fn basis(dx: f64, dy: f64, h: f64) -> Vector6<f64> {
    // Scaled by the patch half-size for a well-conditioned normal matrix.
    let (x, y) = (dx / h, dy / h);
    Vector6::new(1.0, x, y, x * x, x * y, y * y)
}

fn residual(f: &LocalFit, p: &[f64; 4]) -> f64 {
    let (x, y) = (p[0], p[1]);
    let q = [1.0, x, y, x * x, x * y, y * y];
    let pu: f64 = f.a.iter().zip(q).map(|(c, b)| c * b).sum();
    let pv: f64 = f.b.iter().zip(q).map(|(c, b)| c * b).sum();
    ((p[2] - pu).powi(2) + (p[3] - pv).powi(2)).sqrt()
}

fn solve(pts: &[[f64; 4]], w: &[f64]) -> Option<LocalFit> {
    let h = pts
        .iter()
        .map(|p| p[0].abs().max(p[1].abs()))
        .fold(1e-9, f64::max);
    // Normal equations Σ w·φφᵀ (upper triangle accumulated, then mirrored) and Σ w·u·φ, Σ w·v·φ.
    let mut up = [0.0f64; 21];
    let mut bu = Vector6::<f64>::zeros();
    let mut bv = Vector6::<f64>::zeros();
    for (p, &wi) in pts.iter().zip(w) {
        let phi = basis(p[0], p[1], h);
        let wp = wi * phi;
        let mut q = 0;
        for r in 0..6 {
            for c in r..6 {
                up[q] += wp[r] * phi[c];
                q += 1;
            }
        }
        bu += p[2] * wp;
        bv += p[3] * wp;
    }
    let mut m = Matrix6::<f64>::zeros();
    let mut q = 0;
    for r in 0..6 {
        for c in r..6 {
            m[(r, c)] = up[q];
            m[(c, r)] = up[q];
            q += 1;
        }
    }
    let chol = m.cholesky()?;
    let a = chol.solve(&bu);
    let b = chol.solve(&bv);
    // [M⁻¹]₁₁ + [M⁻¹]₂₂ in unscaled units (coefficients 1 and 2 carry 1/h): the variance factor
    // of a1 + b2 per unit residual variance (`fit_local` applies the variance).
    let inv = chol.inverse();
    let var_factor = (inv[(1, 1)] + inv[(2, 2)]) / (h * h);
    // Undo the scaling: coefficient of x^i y^j is divided by h^(i+j).
    let sc = [1.0, h, h, h * h, h * h, h * h];
    let a: [f64; 6] = std::array::from_fn(|i| a[i] / sc[i]);
    let b: [f64; 6] = std::array::from_fn(|i| b[i] / sc[i]);
    let fit = LocalFit {
        divergence: a[1] + b[2],
        a,
        b,
        vectors: pts.len(),
        rms: 0.0,
        divergence_se: var_factor,
    };
    (a.iter().chain(b.iter()).all(|v| v.is_finite())).then_some(fit)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(
        x0: f32,
        y0: f32,
        n: usize,
        step: f32,
        f: impl FnMut(f32, f32) -> (f32, f32),
    ) -> FlowField {
        let mut ff = FlowField::default();
        ff.reset(n, n, x0, y0, step);
        ff.fill_with(f);
        ff
    }

    #[test]
    fn quadratic_field_gives_exact_centre_derivatives_even_when_robust() {
        // u = 0.01x + 0.002y + 1e-4 x² + 3e-5 xy, v = -0.003x + 0.02y + 2e-5 y²: at (cx, cy)
        // ∂u/∂x + ∂v/∂y = 0.01 + 2e-4 cx + 3e-5 cy + 0.02 + 4e-5 cy.
        let (cx, cy) = (100.0, 80.0);
        let f = grid(80.0, 60.0, 41, 1.0, |x, y| {
            let (x, y) = (x as f64, y as f64);
            (
                (0.01 * x + 0.002 * y + 1e-4 * x * x + 3e-5 * x * y) as f32,
                (-0.003 * x + 0.02 * y + 2e-5 * y * y) as f32,
            )
        });
        let fit = fit_local(&f, cx, cy, 20.0, 10, &mut FitScratch::default()).unwrap();
        let truth = 0.01 + 2e-4 * cx + 3e-5 * cy + 0.02 + 4e-5 * cy;
        assert!(
            (fit.divergence - truth).abs() < 1e-9,
            "{} vs {truth}",
            fit.divergence
        );
        assert_eq!(fit.vectors, 41 * 41);
    }

    #[test]
    fn outliers_are_rejected() {
        let mut n = 0;
        let f = grid(0.0, 0.0, 21, 2.0, |x, y| {
            n += 1;
            if n % 10 == 0 {
                (25.0, -30.0)
            } else {
                (0.05 * (x - 20.0), 0.05 * (y - 20.0))
            }
        });
        let fit = fit_local(&f, 20.0, 20.0, 20.0, 10, &mut FitScratch::default()).unwrap();
        assert!((fit.divergence - 0.1).abs() < 0.01, "{}", fit.divergence);
        let mut g = f.clone();
        g.valid.iter_mut().for_each(|v| *v = false);
        assert!(fit_local(&g, 20.0, 20.0, 20.0, 10, &mut FitScratch::default()).is_none());
    }

    #[test]
    fn standard_error_matches_the_scatter_of_noisy_fits() {
        // Independent Gaussian noise σ = 0.05 px per component on a linear expansion field:
        // the reported standard error must match the empirical spread of the fitted D.
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let sigma = 0.05;
        let (mut ds, mut ses) = (Vec::new(), Vec::new());
        for _ in 0..400 {
            let f = grid(0.0, 0.0, 21, 2.0, |x, y| {
                (
                    (0.01 * (x as f64 - 20.0) + sigma * rand_distr_free_normal(&mut rng)) as f32,
                    (0.01 * (y as f64 - 20.0) + sigma * rand_distr_free_normal(&mut rng)) as f32,
                )
            });
            let fit = fit_local(&f, 20.0, 20.0, 20.0, 10, &mut FitScratch::default()).unwrap();
            ds.push(fit.divergence);
            ses.push(fit.divergence_se);
        }
        let mean = ds.iter().sum::<f64>() / ds.len() as f64;
        let sd =
            (ds.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (ds.len() - 1) as f64).sqrt();
        let se = ses.iter().sum::<f64>() / ses.len() as f64;
        assert!((mean - 0.02).abs() < 3.0 * sd / 20.0, "unbiased: {mean}");
        // Huber weights cost a little efficiency; within 15 %.
        assert!((se / sd - 1.0).abs() < 0.15, "se {se} vs scatter {sd}");
    }

    /// Standard normal draw (Box–Muller), to avoid a dependency for one test.
    fn rand_distr_free_normal(rng: &mut impl rand::Rng) -> f64 {
        let u1: f64 = rng.random::<f64>().max(1e-300);
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    #[test]
    fn layouts_match_the_paper() {
        let cfg = |layout| PatchConfig {
            layout,
            size: 10.0,
            distance: 5.0,
            angles_deg: vec![0.0, 270.0],
            above_only: false,
            reference_width: 320.0,
        };
        let on = cfg(Layout::Onboard).patches(320);
        assert_eq!(on.len(), 2);
        for p in &on {
            assert!(
                (p.dx.abs() - 25.0 / 2f64.sqrt()).abs() < 1e-9
                    && (p.dy + 25.0 / 2f64.sqrt()).abs() < 1e-9
            );
            assert_eq!(p.size, 40.0);
        }
        assert_eq!(cfg(Layout::Four45).patches(320).len(), 4);
        let single = cfg(Layout::Single51).patches(640);
        assert_eq!(single.len(), 1);
        assert!(
            (single[0].size - 102.0).abs() < 1e-9 && single[0].dx.abs() < 1e-9,
            "scaled with width"
        );
        let custom = PatchConfig {
            above_only: true,
            ..cfg(Layout::Custom)
        }
        .patches(320);
        assert_eq!(
            custom.len(),
            1,
            "the patch below the anchor (270°) is dropped"
        );
    }
}
