//! Whole-field rigid-motion estimator: τ from the instantaneous motion of a plane fitted to the
//! whole grid flow, with no need for the flow's zero (the FOE) to lie in the image.
//!
//! # The model (eqs. 7–8 in matrix form)
//! With undistorted normalised coordinates p = (X, Y, 1), a camera translating with t and
//! rotating with ω (camera frame, `super::motion_field`) in front of the plane whose inverse
//! depth is ρ(p) = n·p (n = (−a, −b, 1)/Z0 for Z = Z0 + aX + bY, eq. 3–4), the image motion in
//! normalised units is
//!
//! ```text
//! (U, V) = −(I − p e₃ᵀ) H p,   H = t nᵀ + [ω]×                      (eq. 7–8, ω_z included)
//! ```
//!
//! Adding λI to H changes nothing ((I − p e₃ᵀ) p = 0), so the flow fixes H only up to λI: the
//! eight numbers left are the classic planar-flow parameters (Longuet-Higgins & Prazdny 1980;
//! Waxman & Ullman 1985), and the flow is *linear* in them:
//!
//! ```text
//! U = a₁ + a₂X + a₃Y + a₇X² + a₈XY
//! V = a₄ + a₅X + a₆Y + a₇XY + a₈Y²
//! H ≅ [[−a₂, −a₃, −a₁], [−a₅, −a₆, −a₄], [a₇, a₈, 0]]   (the gauge H₃₃ = 0)
//! ```
//!
//! # τ without decomposing
//! The symmetric part of t nᵀ is (t nᵀ + n tᵀ)/2, with eigenvalues ((t·n) ± |t||n|)/2 and 0
//! (on t × n); the rotation [ω]× is skew and adds nothing to it. So the *middle* eigenvalue of
//! the symmetric part of the fitted H is exactly the unknown gauge λ, and
//!
//! ```text
//! 1/τ = n·t = tr(H) − 3·λ_mid(½(H + Hᵀ))   (per frame; τ = Δt/(n·t) in seconds)
//! ```
//!
//! — the time for the camera to reach the plane *along its direction of travel* t (the ray
//! s·t meets n·P = 1 at s = 1/(n·t)), whatever the rotation, the slant or the heading, and
//! whether or not the flow's zero is in the image. It is symmetric in t and n, so the planar
//! two-fold ambiguity below does not touch it. For the displacement between two frames of a
//! fronto-parallel approach it is exactly the τ of the current frame (as for the patches, see
//! `super::tau`'s "Discrete frames").
//!
//! # The motion and the plane (for diagnostics and the target choice)
//! With M = H − λ_mid I, its symmetric part is (t nᵀ + n tᵀ)/2 = V diag(μ₁, 0, μ₃)/2 Vᵀ
//! (μ₁ ≥ 0 ≥ μ₃). Writing t = αv₁ + βv₃, n = γv₁ + δv₃ (|t| = 1): α = √(μ₁/(μ₁ − μ₃)),
//! β = ±√(−μ₃/(μ₁ − μ₃)), γ = μ₁/(2α), δ = −βγ/α; then [ω]× is the skew part of M − t nᵀ. The
//! two signs of β are the two planes that explain the same flow (t and n trade places); the
//! one whose t is nearer the camera's configured heading (`motion.alpha`, `motion.beta`) is
//! reported. The translational FOE is t projected into the image (it may be far outside); the
//! slant is a = −n_x/n_z, b = −n_y/n_z.
//!
//! # Fitting robustly, and only the target surface
//! Weighted linear least squares (normal equations from 15 weighted moments of X, Y and 10 of
//! the flow, Cholesky of 8×8), residuals in pixels, iteratively reweighted with Tukey's
//! biweight on the residual length (c = `field.tukey_c` robust σ; σ from the median residual
//! of the current inliers, so a minority plane that was seeded stays itself). Seeds: the
//! previous frame's segmentation of the grid (the scene moves slowly across the image even
//! when the rotation jumps), else MSAC over minimal 4-point samples (deterministic, so a
//! replay repeats itself exactly).
//!
//! A visible floor, a box standing proud of the wall or a second wall move with the same (t, ω)
//! but another n: they do not fit the first plane. When enough vectors are left out
//! (`field.second_plane`), a second plane is fitted to them the same way. The *target* is the
//! surface the robot drives into: among the planes with support near the translational FOE
//! (at least `field.min_support` of the vectors within a quarter of the image of it, the FOE
//! clamped to the image), the one with the shortest positive τ — a floor is parallel to the
//! travel (n·t ≈ 0, τ → ∞), a box in the path is nearer than the wall behind it.
//!
//! # Standard error
//! Cov(a) = σ̂²·N⁻¹ (σ̂² the weighted residual variance per component, N the weighted normal
//! matrix), inflated by `correlation` for the overlap of neighbouring LK windows; se(1/τ)
//! follows by the gradient of tr(H) − 3λ_mid (∂λ_mid/∂S = v vᵀ, v its eigenvector). That error
//! falls as 1/√N over thousands of vectors; LK's errors do not: close to a surface the
//! magnified texture blurs, the residual σ grows from ~0.05 to ~1 px and the noise shrinks the
//! flow (measured: τ 20–40 % long at 10 cm in the simulator). So the divergence's standard
//! error is floored at 2σ/r per frame, r the RMS radius (px) of the target's vectors about
//! their centre — a divergence seen through an aperture r from vectors of noise σ — which
//! makes such frames uninformative to the supervisor (dead reckoning takes over), as the
//! patches' own errors do for the other estimators.
//!
//! # Lens distortion
//! Positions and flow vectors are undistorted before the fit ([`crate::camera::Distortion`]):
//! the grid positions once per grid and camera, the end point of each vector per frame by
//! Newton's method started from the local Jacobian (one or two steps).

use std::ops::AddAssign;

use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen};
use serde::{Deserialize, Serialize};

use super::types::Validity;
use crate::camera::Intrinsics;
use crate::vision::FlowField;

type Mat8 = SMatrix<f64, 8, 8>;
type Vec8 = SVector<f64, 8>;

/// Settings of the whole-field estimator (ROS group `field.*`).
#[derive(Clone, Debug, PartialEq)]
pub struct FieldConfig {
    /// Reweighting passes of each plane's fit (≥ 1).
    pub irls_passes: usize,
    /// Tukey cut-off in robust σ of the residual length.
    pub tukey_c: f64,
    /// Least vectors a plane must explain to be used.
    pub min_vectors: usize,
    /// Fit a second plane to what the first leaves out (floor, box, second wall).
    pub second_plane: bool,
    /// Least fraction of the valid vectors near the translational FOE a plane must explain
    /// to be the target.
    pub min_support: f64,
    /// Smoothing of the motion parameters between frames (0 = off, the raw per-frame fit).
    pub smoothing: f64,
    /// Camera heading (α, β) = (t_x/t_z, t_y/t_z) the translation is expected near (picks one
    /// of the two planar solutions for the reported motion; τ does not depend on it).
    pub heading: (f64, f64),
    /// Standard-error inflation for correlated vectors (≥ 1).
    pub correlation: f64,
    /// Fraction of the valid vectors, nearest the translational FOE, over which the local
    /// inverse depth ahead is measured.
    pub local_fraction: f64,
    /// The local inverse depth ahead replaces the plane's when they differ by more than this
    /// many standard errors (0: always the local one).
    pub local_threshold: f64,
    /// Vectors within this distance (px) of an untracked one are left out: their LK window
    /// straddles the edge of the texture (the LK window's radius; rounded up to whole grid
    /// steps of the field at hand; 0: none left out).
    pub edge_radius_px: usize,
    /// Most vectors fitted: beyond it every s-th grid vector in each direction (their LK
    /// windows overlap; `field.max_vectors`).
    pub max_vectors: usize,
}

impl Default for FieldConfig {
    fn default() -> Self {
        Self {
            irls_passes: 2,
            tukey_c: 4.685,
            min_vectors: 40,
            second_plane: true,
            min_support: 0.2,
            smoothing: 0.0,
            heading: (0.0, 0.0),
            correlation: 1.5,
            local_fraction: 0.1,
            local_threshold: 3.0,
            edge_radius_px: 7,
            max_vectors: 2000,
        }
    }
}

/// The whole-field estimate of one frame pair (all rates per second).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldEstimate {
    pub validity: Validity,
    /// Time to contact along the direction of travel (s; negative when receding).
    pub tau: f64,
    /// Equivalent fronto-parallel divergence 2/τ (1/s): what the controller compares with
    /// D_ref, and its standard error.
    pub divergence: f64,
    pub divergence_se: f64,
    /// Translational FOE, the image of the direction of travel (px; may lie far outside the
    /// image; NaN when the camera does not move forward).
    pub heading_x: f64,
    pub heading_y: f64,
    /// Camera angular velocity (rad/s, camera frame).
    pub omega: [f64; 3],
    /// Slant of the target plane Z = Z0 + aX + bY.
    pub slant_a: f64,
    pub slant_b: f64,
    /// Vectors of the target plane, of the other plane (0 when none) and the valid ones used.
    pub inliers: usize,
    pub other_inliers: usize,
    pub vectors: usize,
    /// Robust residual σ of the target plane's fit (px per frame).
    pub residual: f64,
    /// RMS length of the target plane's flow vectors (px per frame): with `residual`, the
    /// flow's signal to noise.
    #[serde(default)]
    pub flow_rms: f64,
    /// τ is the local inverse depth ahead rather than the target plane's (the surface ahead
    /// is not flat: module docs).
    #[serde(default)]
    pub local: bool,
}

impl FieldEstimate {
    pub fn invalid(why: Validity) -> Self {
        Self {
            validity: why,
            tau: f64::NAN,
            divergence: f64::NAN,
            divergence_se: f64::NAN,
            heading_x: f64::NAN,
            heading_y: f64::NAN,
            omega: [f64::NAN; 3],
            slant_a: f64::NAN,
            slant_b: f64::NAN,
            inliers: 0,
            other_inliers: 0,
            vectors: 0,
            residual: f64::NAN,
            flow_rms: f64::NAN,
            local: false,
        }
    }

    /// Whether the translational FOE lies inside an image of `w`×`h`.
    pub fn heading_in_image(&self, w: usize, h: usize) -> bool {
        self.heading_x >= 0.0
            && self.heading_y >= 0.0
            && self.heading_x <= (w as f64 - 1.0)
            && self.heading_y <= (h as f64 - 1.0)
    }
}

impl Default for FieldEstimate {
    fn default() -> Self {
        Self::invalid(Validity::NoPreviousFrame)
    }
}

/// Flow vectors in undistorted normalised units (structure of arrays).
#[derive(Clone, Debug, Default)]
struct Points {
    x: Vec<f64>,
    y: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    /// Grid index of each vector.
    grid: Vec<u32>,
}

impl Points {
    fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.u.clear();
        self.v.clear();
        self.grid.clear();
    }
    fn len(&self) -> usize {
        self.x.len()
    }
    fn push(&mut self, x: f64, y: f64, u: f64, v: f64, g: u32) {
        self.x.push(x);
        self.y.push(y);
        self.u.push(u);
        self.v.push(v);
        self.grid.push(g);
    }
}

/// One plane's fit.
#[derive(Clone, Copy, Debug)]
struct PlaneFit {
    a: [f64; 8],
    /// The weighted normal matrix and its inverse (for the covariance).
    normal: Mat8,
    n_inv: Mat8,
    /// Per-component residual variance (px²).
    var: f64,
    /// Robust σ of the residual length (px).
    sigma: f64,
    inliers: usize,
}

/// The motion and plane one fit implies (per frame).
#[derive(Clone, Copy, Debug)]
struct Motion {
    inv_tau: f64,
    /// Gradient of inv_tau with respect to a.
    grad: [f64; 8],
    /// Unit direction of travel (camera frame), chosen by the heading prior.
    t: [f64; 3],
    n: [f64; 3],
    omega: [f64; 3],
}

/// Exponents (i, j) of X^i Y^j of the U row's five non-zero entries (parameters 0, 1, 2, 6, 7)
/// and of the V row's (parameters 3, 4, 5, 6, 7).
const U_TERMS: [(usize, (usize, usize)); 5] = [
    (0, (0, 0)),
    (1, (1, 0)),
    (2, (0, 1)),
    (6, (2, 0)),
    (7, (1, 1)),
];
const V_TERMS: [(usize, (usize, usize)); 5] = [
    (3, (0, 0)),
    (4, (1, 0)),
    (5, (0, 1)),
    (6, (1, 1)),
    (7, (0, 2)),
];

/// Index of the moment Σw X^i Y^j (i + j ≤ 4) in [`Moments::m`].
const fn moment_index(i: usize, j: usize) -> usize {
    let d = i + j;
    d * (d + 1) / 2 + j
}

/// Weighted sums of one fit pass.
#[derive(Clone, Copy, Debug, Default)]
struct Moments {
    /// Σw X^i Y^j, i + j ≤ 4 (15), ordered by degree then j.
    m: [f64; 15],
    /// Σw U·{1, X, Y, X², XY} and Σw V·{1, X, Y, XY, Y²}.
    bu: [f64; 5],
    bv: [f64; 5],
}

impl Moments {
    /// Adds one vector (position, flow) with weight `w`.
    #[inline(always)]
    fn add(&mut self, x: f64, y: f64, u: f64, v: f64, w: f64) {
        let (wu, wv) = (w * u, w * v);
        let (x2, xy, y2) = (x * x, x * y, y * y);
        let (wx, wy, wx2, wxy, wy2) = (w * x, w * y, w * x2, w * xy, w * y2);
        let m = &mut self.m;
        m[0] += w;
        m[1] += wx;
        m[2] += wy;
        m[3] += wx2;
        m[4] += wxy;
        m[5] += wy2;
        m[6] += wx2 * x;
        m[7] += wx2 * y;
        m[8] += wxy * y;
        m[9] += wy2 * y;
        m[10] += wx2 * x2;
        m[11] += wx2 * xy;
        m[12] += wx2 * y2;
        m[13] += wxy * y2;
        m[14] += wy2 * y2;
        let (bu, bv) = (&mut self.bu, &mut self.bv);
        bu[0] += wu;
        bu[1] += wu * x;
        bu[2] += wu * y;
        bu[3] += wu * x2;
        bu[4] += wu * xy;
        bv[0] += wv;
        bv[1] += wv * x;
        bv[2] += wv * y;
        bv[3] += wv * xy;
        bv[4] += wv * y2;
    }

    fn accumulate(p: &Points, w: &[f64]) -> Self {
        let mut out = Moments::default();
        for i in 0..p.len() {
            if w[i] != 0.0 {
                out.add(p.x[i], p.y[i], p.u[i], p.v[i], w[i]);
            }
        }
        out
    }

    /// Normal equations N a = b with the U rows weighted fx², the V rows fy² (residuals in px).
    fn normal_equations(&self, fx: f64, fy: f64) -> (Mat8, Vec8) {
        let mut n = Mat8::zeros();
        let mut b = Vec8::zeros();
        let (wu, wv) = (fx * fx, fy * fy);
        for (terms, w, rhs) in [(&U_TERMS, wu, &self.bu), (&V_TERMS, wv, &self.bv)] {
            for (r, &(pi, (i1, j1))) in terms.iter().enumerate() {
                b[pi] += w * rhs[r];
                for &(pj, (i2, j2)) in terms.iter() {
                    n[(pi, pj)] += w * self.m[moment_index(i1 + i2, j1 + j2)];
                }
            }
        }
        (n, b)
    }
}

/// Model flow (U, V) of parameters `a` at (X, Y).
#[inline]
fn model(a: &[f64; 8], x: f64, y: f64) -> (f64, f64) {
    let quad = a[6] * x + a[7] * y;
    (
        a[0] + a[1] * x + a[2] * y + quad * x,
        a[3] + a[4] * x + a[5] * y + quad * y,
    )
}

/// The gauge-fixed matrix H (H₃₃ = 0) of parameters `a` (module docs).
fn h_matrix(a: &[f64; 8]) -> Matrix3<f64> {
    Matrix3::new(-a[1], -a[2], -a[0], -a[4], -a[5], -a[3], a[6], a[7], 0.0)
}

/// 1/τ per frame, its gradient, and the decomposition (module docs). `prior`: the expected
/// direction of travel; `mean_p`: a typical point of the plane (fixes the sign of n).
fn decompose(a: &[f64; 8], prior: [f64; 3], mean_p: [f64; 3]) -> Option<Motion> {
    let h = h_matrix(a);
    let s = (h + h.transpose()) * 0.5;
    let eig = SymmetricEigen::new(s);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let (i1, im, i3) = (order[0], order[1], order[2]);
    let lam = eig.eigenvalues[im];
    let inv_tau = h.trace() - 3.0 * lam;
    if !inv_tau.is_finite() {
        return None;
    }
    let v = eig.eigenvectors.column(im);
    // ∂λ/∂a (module docs): S11 = −a2, S22 = −a6, S12 = −(a3 + a5)/2, S13 = (a7 − a1)/2,
    // S23 = (a8 − a4)/2.
    let (v1, v2, v3) = (v[0], v[1], v[2]);
    let dl = [
        -v1 * v3,
        -v1 * v1,
        -v1 * v2,
        -v2 * v3,
        -v1 * v2,
        -v2 * v2,
        v1 * v3,
        v2 * v3,
    ];
    let mut grad = [0.0; 8];
    for (k, g) in grad.iter_mut().enumerate() {
        *g = -3.0 * dl[k];
    }
    grad[1] -= 1.0;
    grad[5] -= 1.0;
    // Decomposition of M = H − λI: sym(M) eigenvalues μ/2 = λ_i − λ.
    let mu1 = 2.0 * (eig.eigenvalues[i1] - lam);
    let mu3 = 2.0 * (eig.eigenvalues[i3] - lam);
    let e1 = eig.eigenvectors.column(i1);
    let e3 = eig.eigenvectors.column(i3);
    let spread = mu1 - mu3;
    let m = h - Matrix3::identity() * lam;
    let mut best: Option<([f64; 3], [f64; 3], f64)> = None;
    if spread > 1e-300 {
        let alpha = (mu1.max(0.0) / spread).sqrt();
        for sign in [1.0, -1.0] {
            let beta = sign * ((-mu3).max(0.0) / spread).sqrt();
            let (gamma, delta) = if alpha > 1e-12 {
                let g = mu1 / (2.0 * alpha);
                (g, -beta * g / alpha)
            } else {
                // μ₁ = 0: t = ±v₃ and n along v₃ (2βδ = μ₃).
                (0.0, mu3 / (2.0 * beta))
            };
            let mut t = [0.0; 3];
            let mut n = [0.0; 3];
            for r in 0..3 {
                t[r] = alpha * e1[r] + beta * e3[r];
                n[r] = gamma * e1[r] + delta * e3[r];
            }
            // (t, n) and (−t, −n) are the same product: the plane lies in front (n·p > 0).
            if n.iter().zip(&mean_p).map(|(a, b)| a * b).sum::<f64>() < 0.0 {
                t = t.map(|c| -c);
                n = n.map(|c| -c);
            }
            let score = t.iter().zip(&prior).map(|(a, b)| a * b).sum::<f64>();
            if best.is_none_or(|b| score > b.2) {
                best = Some((t, n, score));
            }
        }
    }
    let (t, n) = match best {
        Some((t, n, _)) => (t, n),
        None => ([f64::NAN; 3], [f64::NAN; 3]),
    };
    // [ω]× = skew part of M − t nᵀ.
    let mut k = m;
    for r in 0..3 {
        for c in 0..3 {
            k[(r, c)] -= t[r] * n[c];
        }
    }
    let sk = (k - k.transpose()) * 0.5;
    let omega = [sk[(2, 1)], sk[(0, 2)], sk[(1, 0)]];
    Some(Motion {
        inv_tau,
        grad,
        t,
        n,
        omega,
    })
}

/// The 8 planar-flow parameters of H = t nᵀ + [ω]× (module docs) as `A(t)·n + B·ω`: the
/// columns of A(t) (n_x, n_y, n_z) and of B (ω_x, ω_y, ω_z).
fn a_of_n(t: [f64; 3]) -> SMatrix<f64, 8, 3> {
    let [tx, ty, tz] = t;
    SMatrix::<f64, 8, 3>::from_row_slice(&[
        0.0, 0.0, -tx, //
        -tx, 0.0, tz, //
        0.0, -tx, 0.0, //
        0.0, 0.0, -ty, //
        -ty, 0.0, 0.0, //
        0.0, -ty, tz, //
        tz, 0.0, 0.0, //
        0.0, tz, 0.0,
    ])
}

fn b_of_omega() -> SMatrix<f64, 8, 3> {
    SMatrix::<f64, 8, 3>::from_row_slice(&[
        0.0, -1.0, 0.0, //
        0.0, 0.0, 0.0, //
        0.0, 0.0, 1.0, //
        1.0, 0.0, 0.0, //
        0.0, 0.0, -1.0, //
        0.0, 0.0, 0.0, //
        0.0, -1.0, 0.0, //
        1.0, 0.0, 0.0,
    ])
}

/// The same parameters as `C(n)·t + B·ω` (columns t_x, t_y, t_z).
fn a_of_t(n: [f64; 3]) -> SMatrix<f64, 8, 3> {
    let [nx, ny, nz] = n;
    SMatrix::<f64, 8, 3>::from_row_slice(&[
        -nz, 0.0, 0.0, //
        -nx, 0.0, nz, //
        -ny, 0.0, 0.0, //
        0.0, -nz, 0.0, //
        0.0, -nx, 0.0, //
        0.0, -ny, nz, //
        0.0, 0.0, nx, //
        0.0, 0.0, ny,
    ])
}

/// One rigid motion (t, ω) shared by every fitted plane, each with its own n: minimises
/// Σᵢ (a(t, ω, nᵢ) − âᵢ)ᵀ Nᵢ (a(t, ω, nᵢ) − âᵢ)/varᵢ — exactly the planes' weighted least squares
/// over their vectors, since each plane's objective is that quadratic form about its own fit
/// âᵢ — by alternating two linear problems (given t: ω and every nᵢ; given the nᵢ: t and ω),
/// from the target's own decomposition. A visible floor, with its strong parallax, then pins
/// the rotation and the heading the wall's narrower view leaves loose. Returns the target's
/// motion (1/τ = n·t, |t| = 1) or `None` when a step is singular.
fn joint_motion(
    planes: &[Option<Plane>; MAX_PLANES],
    target: usize,
    init: &Motion,
) -> Option<Motion> {
    let b = b_of_omega();
    let mut t = init.t;
    if !t.iter().all(|c| c.is_finite()) {
        return None;
    }
    // Fixed sizes (no allocation): the planes present, packed; unused blocks are identity.
    let mut idx = [0usize; MAX_PLANES];
    let mut np = 0;
    for (i, p) in planes.iter().enumerate() {
        if p.is_some() {
            idx[np] = i;
            np += 1;
        }
    }
    let idx = &idx[..np];
    let mut ns = [[0.0f64; 3]; MAX_PLANES];
    let mut omega = init.omega;
    const DIM: usize = 3 + 3 * MAX_PLANES;
    for _ in 0..6 {
        // Given t: unknowns ω (3) and nᵢ (3 each).
        let a = a_of_n(t);
        let mut m = SMatrix::<f64, DIM, DIM>::identity();
        m.fixed_view_mut::<3, 3>(0, 0).fill(0.0);
        for q in 0..np {
            m.fixed_view_mut::<3, 3>(3 + 3 * q, 3 + 3 * q).fill(0.0);
        }
        let mut r = SVector::<f64, DIM>::zeros();
        for (q, &i) in idx.iter().enumerate() {
            let f = planes[i].as_ref()?.fit;
            let w = f.normal / f.var.max(1e-12);
            let ahat = Vec8::from_row_slice(&f.a);
            // Blocks of [B | A] for this plane's unknowns (ω, nᵢ).
            let bw = b.transpose() * w;
            let aw = a.transpose() * w;
            let o = 3 + 3 * q;
            m.fixed_view_mut::<3, 3>(0, 0).add_assign(&(bw * b));
            m.fixed_view_mut::<3, 3>(0, o).add_assign(&(bw * a));
            m.fixed_view_mut::<3, 3>(o, 0).add_assign(&(aw * b));
            m.fixed_view_mut::<3, 3>(o, o).add_assign(&(aw * a));
            r.fixed_rows_mut::<3>(0).add_assign(&(bw * ahat));
            r.fixed_rows_mut::<3>(o).add_assign(&(aw * ahat));
        }
        let x = m.cholesky()?.solve(&r);
        for (q, _) in idx.iter().enumerate() {
            ns[q] = [x[3 + 3 * q], x[4 + 3 * q], x[5 + 3 * q]];
        }
        // Given the nᵢ: unknowns t (3) and ω (3).
        let mut m6 = SMatrix::<f64, 6, 6>::zeros();
        let mut r6 = SVector::<f64, 6>::zeros();
        for (q, &i) in idx.iter().enumerate() {
            let f = planes[i].as_ref()?.fit;
            let w = f.normal / f.var.max(1e-12);
            let ahat = Vec8::from_row_slice(&f.a);
            let mut j = SMatrix::<f64, 8, 6>::zeros();
            j.fixed_view_mut::<8, 3>(0, 0).copy_from(&a_of_t(ns[q]));
            j.fixed_view_mut::<8, 3>(0, 3).copy_from(&b);
            let jw = j.transpose() * w;
            m6 += jw * j;
            r6 += jw * ahat;
        }
        let y = m6.cholesky()?.solve(&r6);
        let tn = (y[0] * y[0] + y[1] * y[1] + y[2] * y[2]).sqrt();
        if !(tn.is_finite() && tn > 1e-12) {
            return None;
        }
        // The scale sits in n: t unit, n scaled up by |t|.
        t = [y[0] / tn, y[1] / tn, y[2] / tn];
        omega = [y[3], y[4], y[5]];
        for n in ns.iter_mut().take(np) {
            *n = n.map(|c| c * tn);
        }
    }
    let qt = idx.iter().position(|&i| i == target)?;
    let n = ns[qt];
    let inv_tau = n[0] * t[0] + n[1] * t[1] + n[2] * t[2];
    if log::log_enabled!(log::Level::Trace) {
        for (q, &i) in idx.iter().enumerate() {
            let f = planes[i].as_ref()?.fit;
            let a = a_of_n(t) * SVector::<f64, 3>::from(ns[q]) + b * SVector::<f64, 3>::from(omega);
            let d = a - Vec8::from_row_slice(&f.a);
            let chi = (d.transpose() * f.normal * d)[(0, 0)] / f.var;
            log::trace!(
                "field joint: plane #{i} ({} vectors) misfit {chi:.1}",
                f.inliers
            );
        }
    }
    (inv_tau.is_finite() && omega.iter().all(|w| w.is_finite())).then_some(Motion {
        inv_tau,
        grad: init.grad,
        t,
        n,
        omega,
    })
}

/// A small deterministic generator (SplitMix64): the fit of a frame depends on its flow only.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        ((self.next() >> 11) as f64 / (1u64 << 53) as f64 * n as f64) as usize
    }
}

/// MSAC hypotheses per seeding, and the most points they are scored on.
const HYPOTHESES: usize = 48;
const SCORE_POINTS: usize = 192;

/// Cache of the grid positions' undistorted normalised coordinates.
#[derive(Clone, Debug, Default)]
struct PositionCache {
    key: Option<(usize, usize, u32, u32, u32, [u64; 6], u64)>,
    x: Vec<f64>,
    y: Vec<f64>,
    /// ∂(X, Y)/∂(X_d, Y_d) at each grid point (row-major 2×2), for the end points' Newton start.
    jac: Vec<[f64; 4]>,
    ok: Vec<bool>,
}

impl PositionCache {
    fn update(&mut self, grid: &FlowField, k: &Intrinsics) {
        let dist_hash = {
            let kind = match k.distortion {
                crate::camera::Distortion::None => 0u64,
                crate::camera::Distortion::Polynomial { .. } => 1,
                crate::camera::Distortion::Equidistant { .. } => 2,
            };
            k.distortion
                .coefficients()
                .iter()
                .fold(0xcbf2_9ce4_8422_2325u64 ^ kind, |h, c| {
                    (h ^ c.to_bits()).wrapping_mul(0x100_0000_01b3)
                })
        };
        let key = (
            grid.cols,
            grid.rows,
            grid.x0.to_bits(),
            grid.y0.to_bits(),
            grid.step.to_bits(),
            [
                k.fx.to_bits(),
                k.fy.to_bits(),
                k.cx.to_bits(),
                k.cy.to_bits(),
                k.width as u64,
                k.height as u64,
            ],
            dist_hash,
        );
        if self.key == Some(key) {
            return;
        }
        self.key = Some(key);
        let n = grid.len();
        self.x.clear();
        self.y.clear();
        self.jac.clear();
        self.ok.clear();
        for j in 0..grid.rows {
            for i in 0..grid.cols {
                let (px, py) = grid.position(i, j);
                match k.undistort(px as f64, py as f64) {
                    Some((x, y)) => {
                        let (_, [[a, b], [c, d]]) = k.distortion.distort_with_jacobian(x, y);
                        let det = a * d - b * c;
                        self.x.push(x);
                        self.y.push(y);
                        self.jac.push([d / det, -b / det, -c / det, a / det]);
                        self.ok.push(det.is_finite() && det.abs() > 1e-9);
                    }
                    None => {
                        self.x.push(f64::NAN);
                        self.y.push(f64::NAN);
                        self.jac.push([0.0; 4]);
                        self.ok.push(false);
                    }
                }
            }
        }
        debug_assert_eq!(self.x.len(), n);
    }
}

/// Smallest relative difference between the inverse depth measured ahead and the target
/// plane's there that counts as a surface standing proud of it (see `estimate`).
const MIN_DEPTH_STEP: f64 = 0.10;

/// A later plane whose vectors an earlier one fits with a median residual below this many times
/// their own is the same surface (see `merge_alike`).
const MERGE_RATIO: f64 = 1.5;

/// A plane joins the joint rigid-motion fit when its normal is turned at least ~25° from the
/// target's (cos below this).
const JOINT_MAX_COS: f64 = 0.9;

/// Least share of the vectors left over that is fitted as a further plane.
const MIN_PLANE_SHARE: f64 = 0.03;

/// Most planes fitted per frame (the target, a floor, and a wall behind a box, say).
pub const MAX_PLANES: usize = 3;

/// One fitted plane of a frame.
#[derive(Clone, Copy, Debug)]
struct Plane {
    fit: PlaneFit,
    motion: Motion,
    /// Its vectors: `members[range.0..range.1]` (indices into `all`).
    range: (usize, usize),
}

/// The whole-field estimator (module docs); buffers are reused, so a frame allocates nothing
/// once they have grown.
#[derive(Clone, Debug, Default)]
pub struct FieldEstimator {
    cfg: FieldConfig,
    cache: PositionCache,
    all: Points,
    sub: Points,
    /// Index into `all` of each point of `sub`.
    sub_index: Vec<u32>,
    /// Vectors not yet explained by a plane (indices into `all`).
    remaining: Vec<u32>,
    /// Each plane's vectors, one after the other (indices into `all`).
    members: Vec<u32>,
    /// Plane of each vector of `all` (0: none, i + 1: plane i).
    assign: Vec<u8>,
    /// Indices of the vectors MSAC scores hypotheses on.
    scored: Vec<u32>,
    /// (squared distance to the heading, index) for the target's neighbourhood.
    near: Vec<(f64, u32)>,
    w: Vec<f64>,
    r: Vec<f64>,
    scratch: Vec<f64>,
    /// Plane of each grid point in the last frame (0: none, i + 1: plane i), seeding this one.
    labels: Vec<u8>,
    labels_key: (usize, usize),
    /// Smoothed parameters (per second) when `smoothing` > 0.
    smoothed: Option<[f64; 8]>,
    /// Pixel position (previous frame) of each vector of `all`.
    all_px: Vec<(f32, f32)>,
    /// Grid points next to an untracked one (`collect`), and its scratch.
    edge: Vec<u8>,
    edge_tmp: Vec<u8>,
    /// Lattice stride of the vectors used (`collect`).
    stride: usize,
}

/// Marks (1) every cell within `r` cells (Chebyshev) of a marked cell of the `cols`×`rows`
/// mask, separably (a row pass then a column pass of running counts).
fn dilate(mask: &mut [u8], tmp: &mut Vec<u8>, cols: usize, rows: usize, r: usize) {
    tmp.clear();
    tmp.resize(mask.len(), 0);
    for j in 0..rows {
        let row = &mask[j * cols..(j + 1) * cols];
        let mut count = 0usize;
        for i in 0..(r.min(cols)) {
            count += row[i] as usize;
        }
        for i in 0..cols {
            if i + r < cols {
                count += row[i + r] as usize;
            }
            if i > r {
                count -= row[i - r - 1] as usize;
            }
            tmp[j * cols + i] = (count > 0) as u8;
        }
    }
    for i in 0..cols {
        let mut count = 0usize;
        for j in 0..(r.min(rows)) {
            count += tmp[j * cols + i] as usize;
        }
        for j in 0..rows {
            if j + r < rows {
                count += tmp[(j + r) * cols + i] as usize;
            }
            if j > r {
                count -= tmp[(j - r - 1) * cols + i] as usize;
            }
            mask[j * cols + i] = (count > 0) as u8;
        }
    }
}

impl FieldEstimator {
    pub fn new(cfg: FieldConfig) -> Self {
        Self {
            cfg,
            ..Self::default()
        }
    }

    pub fn set_config(&mut self, cfg: FieldConfig) {
        if cfg.smoothing != self.cfg.smoothing {
            self.smoothed = None;
        }
        self.cfg = cfg;
    }

    pub fn config(&self) -> &FieldConfig {
        &self.cfg
    }

    /// The standard-error inflation for the vectors used: the LK windows' overlap shrinks with
    /// the lattice stride.
    fn correlation(&self) -> f64 {
        (self.cfg.correlation / self.stride.max(1) as f64).max(1.0)
    }

    /// Grows every per-vector buffer to `n` at once, so that no later frame allocates.
    fn reserve(&mut self, n: usize) {
        for p in [&mut self.all, &mut self.sub] {
            p.x.reserve(n);
            p.y.reserve(n);
            p.u.reserve(n);
            p.v.reserve(n);
            p.grid.reserve(n);
        }
        for b in [
            &mut self.sub_index,
            &mut self.remaining,
            &mut self.members,
            &mut self.scored,
        ] {
            b.reserve(n);
        }
        self.assign.reserve(n);
        self.edge.reserve(n);
        self.edge_tmp.reserve(n);
        self.all_px.reserve(n);
        self.near.reserve(n);
        self.w.reserve(n);
        self.r.reserve(n);
        self.scratch.reserve(n);
    }

    /// Forgets the previous frame's segmentation and smoothing.
    pub fn reset(&mut self) {
        self.labels.clear();
        self.smoothed = None;
    }

    /// Fits the grid flow `grid` (displacements in px from the previous frame, Δt = `dt` s
    /// apart) seen by camera `k`.
    pub fn estimate(&mut self, grid: &FlowField, k: &Intrinsics, dt: f64) -> FieldEstimate {
        if !(dt.is_finite() && dt > 0.0) {
            return FieldEstimate::invalid(Validity::BadInterval);
        }
        self.cache.update(grid, k);
        self.collect(grid, k);
        let n = self.all.len();
        let min_vectors = self.cfg.min_vectors.max(8);
        let mut est = FieldEstimate::invalid(Validity::TooFewVectors);
        est.vectors = n;
        if self.labels_key != (grid.cols, grid.rows) || self.labels.len() != grid.len() {
            self.labels.clear();
            self.labels.resize(grid.len(), 0);
            self.labels_key = (grid.cols, grid.rows);
            self.reserve(grid.len());
        }
        if n < min_vectors {
            self.labels.iter_mut().for_each(|l| *l = 0);
            return est;
        }
        let (fx, fy) = (k.fx, k.fy);
        let prior = {
            let (a, b) = self.cfg.heading;
            let l = (a * a + b * b + 1.0).sqrt();
            [a / l, b / l, 1.0 / l]
        };
        // Planes one after the other, each from what the earlier ones left out.
        let mut planes: [Option<Plane>; MAX_PLANES] = [None; MAX_PLANES];
        let max_planes = if self.cfg.second_plane { MAX_PLANES } else { 1 };
        self.remaining.clear();
        self.remaining.extend(0..n as u32);
        self.members.clear();
        self.assign.clear();
        self.assign.resize(n, 0);
        // A further plane must be a real part of the view (MIN_PLANE_SHARE of the vectors), not
        // the scattered outliers of the first (a fit each frame that keeps nothing).
        let further = min_vectors.max((MIN_PLANE_SHARE * n as f64) as usize);
        for (pi, slot) in planes.iter_mut().enumerate().take(max_planes) {
            if self.remaining.len() < if pi == 0 { min_vectors } else { further } {
                break;
            }
            self.sub.clear();
            self.sub_index.clear();
            for &i in &self.remaining {
                let i = i as usize;
                let a = &self.all;
                self.sub.push(a.x[i], a.y[i], a.u[i], a.v[i], a.grid[i]);
                self.sub_index.push(i as u32);
            }
            self.w.clear();
            self.w.resize(self.sub.len(), 0.0);
            // Seed: this plane's vectors of the last frame, else MSAC.
            let label = pi as u8 + 1;
            let mut seeded = 0;
            for (i, w) in self.w.iter_mut().enumerate() {
                let hit = self.labels[self.sub.grid[i] as usize] == label;
                *w = if hit { 1.0 } else { 0.0 };
                seeded += hit as usize;
            }
            if seeded < min_vectors && !self.seed_by_msac(fx, fy) {
                log::trace!("field: plane #{pi}: no MSAC seed among {}", self.sub.len());
                break;
            }
            let Some(fit) = self.irls(fx, fy) else {
                log::trace!("field: plane #{pi}: the fit failed");
                break;
            };
            if fit.inliers < min_vectors {
                log::trace!("field: plane #{pi}: {} vectors only", fit.inliers);
                break;
            }
            let start = self.members.len();
            let (mut sx, mut sy) = (0.0, 0.0);
            self.remaining.clear();
            for (j, &w) in self.w.iter().enumerate() {
                let i = self.sub_index[j];
                if w > 0.0 {
                    self.members.push(i);
                    self.assign[i as usize] = label;
                    sx += self.all.x[i as usize];
                    sy += self.all.y[i as usize];
                } else {
                    self.remaining.push(i);
                }
            }
            let cnt = (self.members.len() - start) as f64;
            let Some(motion) = decompose(&fit.a, prior, [sx / cnt, sy / cnt, 1.0]) else {
                log::trace!("field: plane #{pi}: no decomposition of {:?}", fit.a);
                break;
            };
            *slot = Some(Plane {
                fit,
                motion,
                range: (start, self.members.len()),
            });
        }
        // Competition: each vector goes to the plane it fits best (the smallest residual, within
        // that plane's cut),
        // and each plane is refitted to its own. The sequential fits hand the first plane the
        // vectors of a second one that lie within its cut near their common edge (a floor just
        // below the wall-floor line), which biases it.
        if planes.iter().flatten().count() >= 2 {
            self.merge_alike(&mut planes, fx, fy);
            self.compete(&mut planes, fx, fy, prior, min_vectors);
        }
        // Segmentation for the next frame.
        for l in self.labels.iter_mut() {
            *l = 0;
        }
        for (i, &a) in self.assign.iter().enumerate() {
            self.labels[self.all.grid[i] as usize] = a;
        }
        // The first plane left (the competition may have handed all of a plane's vectors to a
        // better fit of the same surface).
        let Some(first_index) = planes.iter().position(|p| p.is_some()) else {
            est.validity = Validity::NoDivergence;
            return est;
        };
        let first = planes[first_index].expect("position found it");
        // The target: among the planes owning at least `min_support` of the vectors nearest
        // the translational FOE, the shortest positive τ (module docs).
        let shares = self.shares_near_heading(k, prior);
        let mut target = first_index;
        let mut best: Option<(bool, f64)> = None;
        for (pi, p) in planes.iter().enumerate() {
            let Some(p) = p else { continue };
            if shares[pi] < self.cfg.min_support {
                continue;
            }
            let key = (p.motion.inv_tau > 0.0, p.motion.inv_tau);
            if best.is_none_or(|b| key.0 && (!b.0 || key.1 > b.1)) {
                best = Some(key);
                target = pi;
            }
        }
        if best.is_none() {
            // No plane near the heading owns enough: the one owning most of it.
            target = (0..MAX_PLANES)
                .max_by(|&a, &b| shares[a].total_cmp(&shares[b]))
                .unwrap_or(0);
            if planes[target].is_none() {
                target = first_index;
            }
        }
        if log::log_enabled!(log::Level::Trace) {
            let desc: Vec<String> = planes
                .iter()
                .flatten()
                .enumerate()
                .map(|(i, p)| {
                    format!(
                        "#{i}: {} vectors, τ {:.3} s, σ {:.3} px, share {:.2}",
                        p.range.1 - p.range.0,
                        dt / p.motion.inv_tau,
                        p.fit.sigma,
                        shares[i]
                    )
                })
                .collect();
            log::trace!("field: {} → target #{target}", desc.join("; "));
        }
        let plane = planes[target].unwrap_or(first);
        let (fit, mut motion) = (plane.fit, plane.motion);
        // Standard error of 1/τ, then per second.
        let g = Vec8::from_row_slice(&motion.grad);
        let var_inv_tau = (g.transpose() * fit.n_inv * g)[(0, 0)] * fit.var;
        let mut se_inv_tau = var_inv_tau.max(0.0).sqrt() * self.correlation();
        let mut inv_tau = motion.inv_tau;
        // Several planes move with one (t, ω): refit them jointly (module docs).
        // Only planes turned well away from the target (a floor under a wall) pin the motion
        // down; fragments of one uneven surface (a hedge) would only bend it.
        let mut others: [Option<Plane>; MAX_PLANES] = [None; MAX_PLANES];
        let unit = |n: [f64; 3]| {
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            n.map(|c| c / l)
        };
        let nt = unit(motion.n);
        for (i, p) in planes.iter().enumerate() {
            if let Some(p) = p {
                let cos: f64 = unit(p.motion.n).iter().zip(&nt).map(|(a, b)| a * b).sum();
                if i == target || cos.abs() < JOINT_MAX_COS {
                    others[i] = Some(*p);
                }
            }
        }
        if others.iter().flatten().count() >= 2
            && let Some(j) = joint_motion(&others, target, &motion)
        {
            log::trace!(
                "field joint: 1/τ {:.4e} (plane alone {:.4e}), t {:?}",
                j.inv_tau,
                inv_tau,
                j.t
            );
            inv_tau = j.inv_tau;
            motion = j;
        }
        // Not flat ahead: the local inverse depth at the heading, when it differs from the
        // plane's beyond `local_threshold` standard errors (a box proud of the wall behind it).
        est.local = false;
        let mut local_floor = 0.0;
        if let Some((d0, se_d0, floor)) =
            self.local_inverse_depth(k, prior, &fit.a, target as u8 + 1, fit.sigma)
        {
            // The plane's own inverse depth in that direction.
            let ph = [prior[0] / prior[2], prior[1] / prior[2], 1.0];
            let g_rho: f64 = motion.n.iter().zip(&ph).map(|(a, b)| a * b).sum();
            let loc = g_rho + d0;
            let z = d0 / se_d0;
            log::trace!(
                "field local: ρ ahead {loc:.3e} (plane {g_rho:.3e} + {d0:.2e} ± {se_d0:.1e}), z {z:.2}"
            );
            // A depth step of less than MIN_DEPTH_STEP is treated as flat.
            let step = d0 / g_rho;
            if g_rho > 0.0
                && loc > 0.0
                && z.abs() > self.cfg.local_threshold
                && step.abs() > MIN_DEPTH_STEP
            {
                inv_tau = loc * prior[2];
                se_inv_tau = se_d0 * prior[2];
                local_floor = floor;
                est.local = true;
            }
        }
        let mut inv_tau_s = inv_tau / dt;
        if self.cfg.smoothing > 0.0 {
            let s = self.cfg.smoothing.clamp(0.0, 0.99);
            let per_s = fit.a.map(|c| c / dt);
            let sm = match self.smoothed {
                Some(prev) => {
                    let mut out = [0.0; 8];
                    for i in 0..8 {
                        out[i] = s * prev[i] + (1.0 - s) * per_s[i];
                    }
                    out
                }
                None => per_s,
            };
            self.smoothed = Some(sm);
            let mean = {
                let (mut sx, mut sy) = (0.0, 0.0);
                let m = &self.members[plane.range.0..plane.range.1];
                for &i in m {
                    sx += self.all.x[i as usize];
                    sy += self.all.y[i as usize];
                }
                let c = m.len().max(1) as f64;
                [sx / c, sy / c, 1.0]
            };
            if let Some(ms) = decompose(&sm.map(|c| c * dt), prior, mean) {
                inv_tau_s = ms.inv_tau / dt;
                motion = ms;
            }
        }
        est.validity = if inv_tau_s.is_finite() {
            Validity::Valid
        } else {
            Validity::NonFinite
        };
        est.tau = 1.0 / inv_tau_s;
        est.divergence = 2.0 * inv_tau_s;
        // The fit's statistical error falls as 1/√N over thousands of vectors, but LK's errors
        // are neither independent nor unbiased where the texture blurs (close to a surface, the
        // noise shrinks the flow): a divergence measured over an aperture of RMS radius r from
        // vectors of residual σ is not known better than σ/r, whatever N (module docs).
        let aperture = {
            let m = &self.members[plane.range.0..plane.range.1];
            let c = m.len().max(1) as f64;
            let (mx, my) = m.iter().fold((0.0, 0.0), |(a, b), &i| {
                (a + self.all.x[i as usize], b + self.all.y[i as usize])
            });
            let (mx, my) = (mx / c, my / c);
            let r2 = m
                .iter()
                .map(|&i| {
                    (self.all.x[i as usize] - mx).powi(2) + (self.all.y[i as usize] - my).powi(2)
                })
                .sum::<f64>()
                / c;
            r2.sqrt().max(1e-3) * 0.5 * (k.fx + k.fy)
        };
        let se_floor = (2.0 * fit.sigma / aperture).max(local_floor);
        est.divergence_se = (2.0 * se_inv_tau).hypot(se_floor) / dt;
        if motion.t[2] > 1e-9 {
            let (hx, hy) = k.project(motion.t[0] / motion.t[2], motion.t[1] / motion.t[2]);
            est.heading_x = hx;
            est.heading_y = hy;
        }
        est.omega = motion.omega.map(|w| w / dt);
        if motion.n[2].abs() > 1e-12 {
            est.slant_a = -motion.n[0] / motion.n[2];
            est.slant_b = -motion.n[1] / motion.n[2];
        }
        est.inliers = fit.inliers;
        est.other_inliers = planes
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != target)
            .filter_map(|(_, p)| p.map(|p| p.range.1 - p.range.0))
            .sum();
        est.residual = fit.sigma;
        est.flow_rms = {
            let m = &self.members[plane.range.0..plane.range.1];
            let s2: f64 = m
                .iter()
                .map(|&i| {
                    let i = i as usize;
                    (self.all.u[i] * k.fx).powi(2) + (self.all.v[i] * k.fy).powi(2)
                })
                .sum();
            (s2 / m.len().max(1) as f64).sqrt()
        };
        log::trace!(
            "field target: τ {:.3} s, σ {:.3} px, flow rms {:.3} px, {} vectors{}",
            est.tau,
            est.residual,
            est.flow_rms,
            est.inliers,
            if est.local { ", local" } else { "" }
        );
        est
    }

    /// A later plane whose vectors an earlier plane explains nearly as well (median residual
    /// under the earlier model below MERGE_RATIO times its own) is the same surface split by
    /// noise, not a second one: its vectors go back to the earlier plane (`assign`), to be
    /// refitted by [`Self::compete`].
    fn merge_alike(&mut self, planes: &mut [Option<Plane>; MAX_PLANES], fx: f64, fy: f64) {
        for j in 1..MAX_PLANES {
            let Some(pj) = planes[j] else { continue };
            let members = pj.range.0..pj.range.1;
            let median_under = |s: &mut Self, a: &[f64; 8]| {
                s.scratch.clear();
                for &i in &s.members[members.clone()] {
                    let i = i as usize;
                    let (mu, mv) = model(a, s.all.x[i], s.all.y[i]);
                    s.scratch.push(
                        (((s.all.u[i] - mu) * fx).powi(2) + ((s.all.v[i] - mv) * fy).powi(2))
                            .sqrt(),
                    );
                }
                if s.scratch.is_empty() {
                    return f64::INFINITY;
                }
                let mid = s.scratch.len() / 2;
                *s.scratch.select_nth_unstable_by(mid, f64::total_cmp).1
            };
            let own = median_under(self, &pj.fit.a);
            for i in 0..j {
                let Some(pi) = planes[i] else { continue };
                let other = median_under(self, &pi.fit.a);
                if other < MERGE_RATIO * own.max(1e-6) {
                    for &m in &self.members[pj.range.0..pj.range.1] {
                        self.assign[m as usize] = i as u8 + 1;
                    }
                    planes[j] = None;
                    break;
                }
            }
        }
    }

    /// The competitive reassignment of `estimate` (see there): `assign`, `members` and the
    /// planes' fits are replaced; a plane left with too few vectors is dropped.
    fn compete(
        &mut self,
        planes: &mut [Option<Plane>; MAX_PLANES],
        fx: f64,
        fy: f64,
        prior: [f64; 3],
        min_vectors: usize,
    ) {
        let c = self.cfg.tukey_c.max(1.0);
        for i in 0..self.all.len() {
            let (x, y) = (self.all.x[i], self.all.y[i]);
            let mut best = (f64::INFINITY, 0u8);
            for (pi, p) in planes.iter().enumerate() {
                let Some(p) = p else { continue };
                let (mu, mv) = model(&p.fit.a, x, y);
                let r = (((self.all.u[i] - mu) * fx).powi(2) + ((self.all.v[i] - mv) * fy).powi(2))
                    .sqrt();
                // The smallest residual in pixels wins (not relative to each plane's σ, which
                // would hand vectors to the sloppiest plane), within the plane's own cut.
                if r < c * p.fit.sigma && r < best.0 {
                    best = (r, pi as u8 + 1);
                }
            }
            self.assign[i] = best.1;
        }
        self.members.clear();
        for (pi, slot) in planes.iter_mut().enumerate() {
            if slot.is_none() {
                continue;
            }
            let label = pi as u8 + 1;
            self.sub.clear();
            self.sub_index.clear();
            for i in 0..self.all.len() {
                if self.assign[i] == label {
                    let a = &self.all;
                    self.sub.push(a.x[i], a.y[i], a.u[i], a.v[i], a.grid[i]);
                    self.sub_index.push(i as u32);
                }
            }
            self.w.clear();
            self.w.resize(self.sub.len(), 1.0);
            let fit = if self.sub.len() >= min_vectors {
                self.irls_passes(fx, fy, 2)
            } else {
                None
            };
            let start = self.members.len();
            let (mut sx, mut sy) = (0.0, 0.0);
            for (j, &w) in self.w.iter().enumerate() {
                let i = self.sub_index[j];
                if fit.is_some() && w > 0.0 {
                    self.members.push(i);
                    sx += self.all.x[i as usize];
                    sy += self.all.y[i as usize];
                } else {
                    self.assign[i as usize] = 0;
                }
            }
            let cnt = (self.members.len() - start) as f64;
            *slot = fit.filter(|f| f.inliers >= min_vectors).and_then(|fit| {
                let m = decompose(&fit.a, prior, [sx / cnt, sy / cnt, 1.0])?;
                Some(Plane {
                    fit,
                    motion: m,
                    range: (start, self.members.len()),
                })
            });
            if slot.is_none() {
                log::trace!(
                    "field: plane #{pi} dropped in the competition ({} vectors, fit {})",
                    self.sub.len(),
                    if fit.is_some() { "ok" } else { "failed" }
                );
                for &i in &self.members[start..] {
                    self.assign[i as usize] = 0;
                }
                self.members.truncate(start);
            }
        }
    }

    /// How far the inverse depth of the surface ahead, in the direction of travel `t` (the
    /// camera's heading, `motion.alpha/beta`: the robot drives where its camera points; rotation
    /// does not move it), departs from the target plane's (per frame, |t| = 1 units), from the
    /// target's vectors nearest its image: what the plane leaves unexplained there is
    /// δρ(p)·(X t_z − t_x, Y t_z − t_y) (eq. 7–8) for a surface at ρ_plane + δρ; δρ is fitted
    /// as d₀ + d₁(X − X_h) + d₂(Y − Y_h), plus a constant flow (which takes up, to first order,
    /// an error of the plane's own rotation or heading over the neighbourhood), robustly; d₀ and
    /// its standard error are returned, with the floor 2σ/r of a divergence's error over this
    /// smaller aperture. A flat target leaves nothing (d₀ = 0) whatever the heading. `None` when the heading is not ahead or too few vectors are near it.
    fn local_inverse_depth(
        &mut self,
        k: &Intrinsics,
        t: [f64; 3],
        plane: &[f64; 8],
        label: u8,
        sigma: f64,
    ) -> Option<(f64, f64, f64)> {
        if !(t[2] > 0.2) {
            return None;
        }
        let (xh, yh) = (t[0] / t[2], t[1] / t[2]);
        // Nearest target vectors to the heading, measured in pixels (clamped into the image).
        let (hx, hy) = k.project(xh, yh);
        let (w, h) = (k.width as f64, k.height as f64);
        let (hx, hy) = (hx.clamp(0.0, w - 1.0), hy.clamp(0.0, h - 1.0));
        if !(hx.is_finite() && hy.is_finite()) {
            return None;
        }
        self.near.clear();
        for i in 0..self.all.len() {
            if self.assign[i] != label {
                continue;
            }
            let (gx, gy) = self.all_px[i];
            let (dx, dy) = (gx as f64 - hx, gy as f64 - hy);
            self.near.push((dx * dx + dy * dy, i as u32));
        }
        let kn = ((self.all.len() as f64 * self.cfg.local_fraction) as usize).max(32);
        if self.near.len() < kn {
            return None;
        }
        if kn < self.near.len() {
            self.near
                .select_nth_unstable_by(kn - 1, |a, b| a.0.total_cmp(&b.0));
        }
        let (fx, fy) = (k.fx, k.fy);
        type M5 = SMatrix<f64, 5, 5>;
        type V5 = SVector<f64, 5>;
        let mut c = V5::zeros();
        let cut = self.cfg.tukey_c.max(1.0) * sigma.max(0.005);
        let mut cov = M5::zeros();
        let mut var = 0.0;
        for pass in 0..3 {
            let mut a = M5::zeros();
            let mut b = V5::zeros();
            let (mut sw, mut swr2) = (0.0, 0.0);
            for &(_, i) in &self.near[..kn] {
                let i = i as usize;
                let (x, y) = (self.all.x[i], self.all.y[i]);
                // What the plane leaves unexplained near the heading.
                let (mu, mv) = model(plane, x, y);
                let (fu, fv) = (self.all.u[i] - mu, self.all.v[i] - mv);
                let (gu, gv) = (x * t[2] - t[0], y * t[2] - t[1]);
                let (dx, dy) = (x - xh, y - yh);
                let ru = V5::from([gu, dx * gu, dy * gu, 1.0, 0.0]) * fx;
                let rv = V5::from([gv, dx * gv, dy * gv, 0.0, 1.0]) * fy;
                let r = ((fu * fx - ru.dot(&c)).powi(2) + (fv * fy - rv.dot(&c)).powi(2)).sqrt();
                let wgt = if pass == 0 {
                    1.0
                } else {
                    let q = r / cut;
                    if q < 1.0 { (1.0 - q * q).powi(2) } else { 0.0 }
                };
                if pass > 0 {
                    sw += wgt;
                    swr2 += wgt * r * r;
                }
                a += (ru * ru.transpose() + rv * rv.transpose()) * wgt;
                b += (ru * (fu * fx) + rv * (fv * fy)) * wgt;
            }
            let chol = a.cholesky()?;
            c = chol.solve(&b);
            cov = chol.inverse();
            if pass > 0 {
                var = swr2 / (2.0 * sw - 5.0).max(1.0);
            }
        }
        let se = (cov[(0, 0)] * var).max(0.0).sqrt() * self.correlation();
        // The floor of the divergence's error over this smaller aperture (see `estimate`).
        let (mut cx, mut cy) = (0.0, 0.0);
        for &(_, i) in &self.near[..kn] {
            cx += self.all.x[i as usize];
            cy += self.all.y[i as usize];
        }
        let (cx, cy) = (cx / kn as f64, cy / kn as f64);
        let r2 = self.near[..kn]
            .iter()
            .map(|&(_, i)| {
                (self.all.x[i as usize] - cx).powi(2) + (self.all.y[i as usize] - cy).powi(2)
            })
            .sum::<f64>()
            / kn as f64;
        let aperture = r2.sqrt().max(1e-3) * 0.5 * (fx + fy);
        let floor = 2.0 * var.max(0.0).sqrt().max(sigma) / aperture;
        (c[0].is_finite() && se.is_finite()).then_some((c[0], se, floor))
    }

    /// The share of each plane among the valid vectors nearest the image of the direction of
    /// travel `t` (clamped to the image when it lies outside): the nearest `max(16, n/20)`
    /// vectors, i.e. the surface the robot drives into as far as the segmentation tells.
    fn shares_near_heading(&mut self, k: &Intrinsics, t: [f64; 3]) -> [f64; MAX_PLANES] {
        let (w, h) = (k.width as f64, k.height as f64);
        let (hx, hy) = if t[2] > 1e-9 {
            k.project(t[0] / t[2], t[1] / t[2])
        } else {
            // Moving sideways or back: the direction's side of the image.
            (k.cx + t[0].signum() * w, k.cy + t[1].signum() * h)
        };
        let hx = if hx.is_finite() {
            hx.clamp(0.0, w - 1.0)
        } else {
            k.cx
        };
        let hy = if hy.is_finite() {
            hy.clamp(0.0, h - 1.0)
        } else {
            k.cy
        };
        self.near.clear();
        for i in 0..self.all.len() {
            let (gx, gy) = self.all_px[i];
            let (dx, dy) = (gx as f64 - hx, gy as f64 - hy);
            self.near.push((dx * dx + dy * dy, i as u32));
        }
        let kn = (self.all.len() / 20).max(16).min(self.near.len());
        let mut shares = [0.0; MAX_PLANES];
        if kn == 0 {
            return shares;
        }
        if kn < self.near.len() {
            self.near
                .select_nth_unstable_by(kn - 1, |a, b| a.0.total_cmp(&b.0));
        }
        for &(_, i) in &self.near[..kn] {
            let a = self.assign[i as usize];
            if a > 0 {
                shares[a as usize - 1] += 1.0 / kn as f64;
            }
        }
        shares
    }

    /// The valid grid vectors in undistorted normalised coordinates.
    fn collect(&mut self, grid: &FlowField, k: &Intrinsics) {
        self.all.clear();
        let undistorted = k.distortion.is_none();
        let (cols, rows) = (grid.cols, grid.rows);
        // A vector near an untracked one (no texture, a black or saturated area) has a window
        // that straddles the edge of the texture: LK measures the motion of the textured part,
        // off its centre (measured: v biased by 0.05 px, τ by +20 %, on a half-black image).
        // `edge` marks them: the untracked mask dilated by `edge_radius`, separably.
        let step = if grid.step.is_finite() && grid.step >= 1.0 {
            grid.step as usize
        } else {
            1
        };
        let r = self.cfg.edge_radius_px.div_ceil(step);
        self.edge.clear();
        self.edge.extend(grid.valid.iter().map(|&v| !v as u8));
        if r > 0 {
            dilate(&mut self.edge, &mut self.edge_tmp, cols, rows, r);
        }
        // Neighbouring vectors share most of their LK window: beyond `max_vectors` a lattice
        // of every s-th one in each direction carries the same information at 1/s² the cost.
        let valid = grid.valid.iter().filter(|&&v| v).count();
        let s = if valid > self.cfg.max_vectors.max(64) * 3 / 2 {
            ((valid as f64 / self.cfg.max_vectors.max(64) as f64)
                .sqrt()
                .ceil() as usize)
                .max(1)
        } else {
            1
        };
        self.stride = s;
        self.all_px.clear();
        for (j, i) in (0..rows)
            .step_by(s)
            .flat_map(|j| (0..cols).step_by(s).map(move |i| (j, i)))
        {
            let g = j * cols + i;
            if !grid.valid[g] || !self.cache.ok[g] || self.edge[g] != 0 {
                continue;
            }
            let (du, dv) = (grid.u[g] as f64, grid.v[g] as f64);
            if !(du.is_finite() && dv.is_finite()) {
                continue;
            }
            let (x0, y0) = (self.cache.x[g], self.cache.y[g]);
            let (u, v) = if undistorted {
                (du / k.fx, dv / k.fy)
            } else {
                let (ex, ey) = (du / k.fx, dv / k.fy);
                let jm = self.cache.jac[g];
                let guess = (x0 + jm[0] * ex + jm[1] * ey, y0 + jm[2] * ex + jm[3] * ey);
                let (px, py) = grid.position(i, j);
                let (xd, yd) = k.normalise(px as f64 + du, py as f64 + dv);
                match k.distortion.undistort_from(xd, yd, Some(guess)) {
                    Some((x1, y1)) => (x1 - x0, y1 - y0),
                    None => continue,
                }
            };
            self.all.push(x0, y0, u, v, g as u32);
            self.all_px.push(grid.position(i, j));
        }
    }

    /// MSAC over minimal 4-vector samples of `sub`; on success `self.w` holds the best
    /// hypothesis' inliers.
    fn seed_by_msac(&mut self, fx: f64, fy: f64) -> bool {
        let pts = &self.sub;
        let n = pts.len();
        if n < 8 {
            return false;
        }
        // Score on an evenly strided subset; the threshold follows the flow's size.
        let stride = n.div_ceil(SCORE_POINTS).max(1);
        self.scored.clear();
        self.scored.extend((0..n).step_by(stride).map(|i| i as u32));
        let scored = &self.scored;
        self.scratch.clear();
        self.scratch.extend(scored.iter().map(|&i| {
            let i = i as usize;
            ((pts.u[i] * fx).powi(2) + (pts.v[i] * fy).powi(2)).sqrt()
        }));
        let mid = self.scratch.len() / 2;
        let med = *self.scratch.select_nth_unstable_by(mid, f64::total_cmp).1;
        let thr = (0.05 * med).max(0.3);
        let thr2 = thr * thr;
        // Extent of the points, for the spread test of a sample.
        let (mut xlo, mut xhi, mut ylo, mut yhi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &i in scored {
            let i = i as usize;
            xlo = xlo.min(pts.x[i]);
            xhi = xhi.max(pts.x[i]);
            ylo = ylo.min(pts.y[i]);
            yhi = yhi.max(pts.y[i]);
        }
        let (ex, ey) = ((xhi - xlo) * 0.15, (yhi - ylo) * 0.15);
        let mut rng = Rng(0x5eed_f1e1_d000_0000 ^ n as u64);
        let mut best: Option<([f64; 8], f64)> = None;
        let mut tries = 0;
        let mut made = 0;
        while made < HYPOTHESES && tries < 4 * HYPOTHESES {
            tries += 1;
            let mut s = [0usize; 4];
            for q in 0..4 {
                s[q] = scored[rng.below(scored.len())] as usize;
            }
            let (sx0, sx1) = s.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &i| {
                (lo.min(pts.x[i]), hi.max(pts.x[i]))
            });
            let (sy0, sy1) = s.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &i| {
                (lo.min(pts.y[i]), hi.max(pts.y[i]))
            });
            if sx1 - sx0 < ex || sy1 - sy0 < ey {
                continue;
            }
            let mut a = Mat8::zeros();
            let mut b = Vec8::zeros();
            for (q, &i) in s.iter().enumerate() {
                let (x, y) = (pts.x[i], pts.y[i]);
                let ru = [1.0, x, y, 0.0, 0.0, 0.0, x * x, x * y];
                let rv = [0.0, 0.0, 0.0, 1.0, x, y, x * y, y * y];
                for c in 0..8 {
                    a[(2 * q, c)] = ru[c];
                    a[(2 * q + 1, c)] = rv[c];
                }
                b[2 * q] = pts.u[i];
                b[2 * q + 1] = pts.v[i];
            }
            let Some(sol) = a.lu().solve(&b) else {
                continue;
            };
            made += 1;
            let par: [f64; 8] = sol.into();
            if par.iter().any(|c| !c.is_finite()) {
                continue;
            }
            let mut cost = 0.0;
            for &i in scored {
                let i = i as usize;
                let (mu, mv) = model(&par, pts.x[i], pts.y[i]);
                let r2 = ((pts.u[i] - mu) * fx).powi(2) + ((pts.v[i] - mv) * fy).powi(2);
                cost += r2.min(thr2);
            }
            if best.is_none_or(|b| cost < b.1) {
                best = Some((par, cost));
            }
        }
        let Some((par, _)) = best else {
            return false;
        };
        let pts = &self.sub;
        let mut c = 0;
        for i in 0..n {
            let (mu, mv) = model(&par, pts.x[i], pts.y[i]);
            let r2 = ((pts.u[i] - mu) * fx).powi(2) + ((pts.v[i] - mv) * fy).powi(2);
            let inl = r2 <= thr2;
            self.w[i] = if inl { 1.0 } else { 0.0 };
            c += inl as usize;
        }
        c >= 8
    }

    /// Iteratively reweighted fit of `sub` from the seed weights in `self.w`; leaves the final
    /// Tukey weights in `self.w`.
    fn irls(&mut self, fx: f64, fy: f64) -> Option<PlaneFit> {
        self.irls_passes(fx, fy, self.cfg.irls_passes.max(1))
    }

    fn irls_passes(&mut self, fx: f64, fy: f64, passes: usize) -> Option<PlaneFit> {
        let c = self.cfg.tukey_c.max(1.0);
        let mut mom = Moments::accumulate(&self.sub, &self.w);
        let n = self.sub.len();
        for pass in 0..=passes {
            let (nm, b) = mom.normal_equations(fx, fy);
            let chol = nm.cholesky()?;
            let a: [f64; 8] = chol.solve(&b).into();
            if a.iter().any(|v| !v.is_finite()) {
                return None;
            }
            // Residual lengths (px); σ from the median over the current inliers.
            let pts = &self.sub;
            self.r.clear();
            self.scratch.clear();
            let stride = (n / 4096).max(1);
            for i in 0..n {
                let (mu, mv) = model(&a, pts.x[i], pts.y[i]);
                let r = (((pts.u[i] - mu) * fx).powi(2) + ((pts.v[i] - mv) * fy).powi(2)).sqrt();
                self.r.push(r);
                if self.w[i] > 0.0 && i % stride == 0 {
                    self.scratch.push(r);
                }
            }
            if self.scratch.len() < 8 {
                return None;
            }
            let mid = self.scratch.len() / 2;
            let med = *self.scratch.select_nth_unstable_by(mid, f64::total_cmp).1;
            // Median of a 2-D Gaussian residual's length is 1.1774 σ; floor: LK's precision.
            let sigma = (med / 1.1774).max(0.005);
            if pass == passes {
                // Final pass: the fit with the weights it was solved with.
                let (mut sw, mut swr2, mut inl) = (0.0, 0.0, 0usize);
                for i in 0..n {
                    let w = self.w[i];
                    sw += w;
                    swr2 += w * self.r[i] * self.r[i];
                    inl += (w > 0.0) as usize;
                }
                let dof = (2.0 * sw - 8.0).max(1.0);
                return Some(PlaneFit {
                    a,
                    normal: nm,
                    n_inv: chol.inverse(),
                    var: swr2 / dof,
                    sigma,
                    inliers: inl,
                });
            }
            // Tukey weights, and the next pass's sums with them, in one sweep.
            let cut = c * sigma;
            mom = Moments::default();
            for i in 0..n {
                let q = self.r[i] / cut;
                let w = if q < 1.0 {
                    let t = 1.0 - q * q;
                    t * t
                } else {
                    0.0
                };
                self.w[i] = w;
                if w != 0.0 {
                    mom.add(pts.x[i], pts.y[i], pts.u[i], pts.v[i], w);
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::motion_field::{self, CameraMotion, Plane};

    fn cam() -> Intrinsics {
        Intrinsics::pinhole(640, 480, 525.0, 522.0, 318.6, 241.2)
    }

    fn grid(k: &Intrinsics, f: impl Fn(f64, f64) -> Option<(f64, f64)>) -> FlowField {
        let mut g = FlowField::default();
        g.reset(128, 96, 0.0, 0.0, 5.0);
        g.fill_with(|x, y| match f(x as f64, y as f64) {
            Some((u, v)) => (u as f32, v as f32),
            None => (f32::NAN, f32::NAN),
        });
        let _ = k;
        g
    }

    #[test]
    fn dilation_marks_every_cell_within_the_radius() {
        let (cols, rows) = (9, 7);
        for (r, seed) in [(1usize, (4usize, 3usize)), (2, (0, 0)), (3, (8, 6))] {
            let mut m = vec![0u8; cols * rows];
            m[seed.1 * cols + seed.0] = 1;
            let mut tmp = Vec::new();
            dilate(&mut m, &mut tmp, cols, rows, r);
            for j in 0..rows {
                for i in 0..cols {
                    let near = i.abs_diff(seed.0) <= r && j.abs_diff(seed.1) <= r;
                    assert_eq!(m[j * cols + i] == 1, near, "r {r} cell ({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn exact_plane_gives_exact_tau_with_rotation_far_beyond_eq_23() {
        let k = cam();
        let dt = 1.0 / 30.0;
        // Rotation 5× what would keep the flow's zero in the image.
        let m = CameraMotion {
            t: [0.03, -0.02, 0.5],
            omega: [0.4, -0.6, 0.05],
        };
        let plane = Plane {
            z0: 1.5,
            a: 0.3,
            b: -0.2,
        };
        let g = grid(&k, |x, y| {
            let (u, v) = motion_field::flow(&k, &m, &plane, x, y);
            Some((u * dt, v * dt))
        });
        let mut f = FieldEstimator::new(FieldConfig {
            heading: (0.0, 0.0),
            ..FieldConfig::default()
        });
        let e = f.estimate(&g, &k, dt);
        assert_eq!(e.validity, Validity::Valid);
        // Time to reach the plane along t: 1/(n·t), n = (−a, −b, 1)/Z0.
        let n = [-plane.a / plane.z0, -plane.b / plane.z0, 1.0 / plane.z0];
        let truth = 1.0 / (n[0] * m.t[0] + n[1] * m.t[1] + n[2] * m.t[2]);
        // The grid stores f32 displacements: agreement to ~1e-8.
        assert!((e.tau / truth - 1.0).abs() < 1e-6, "τ {} vs {truth}", e.tau);
        for (a, b) in e.omega.iter().zip(m.omega) {
            assert!((a - b).abs() < 1e-5, "ω {:?} vs {:?}", e.omega, m.omega);
        }
        assert!((e.slant_a - plane.a).abs() < 1e-5 && (e.slant_b - plane.b).abs() < 1e-5);
        let hx = k.cx + k.fx * m.t[0] / m.t[2];
        let hy = k.cy + k.fy * m.t[1] / m.t[2];
        assert!((e.heading_x - hx).abs() < 1e-3 && (e.heading_y - hy).abs() < 1e-3);
        // Exact data: only the floor 2σ/r of the standard error is left (σ ≥ 0.005 px).
        assert!(
            e.divergence_se.is_finite() && e.divergence_se < 0.005 * e.divergence,
            "{}",
            e.divergence_se
        );
    }

    #[test]
    fn smoothing_keeps_an_unchanging_field_exact_and_narrows_the_noise() {
        let k = cam();
        let dt = 1.0 / 30.0;
        let m = CameraMotion {
            t: [0.02, 0.0, 0.4],
            omega: [0.05, -0.1, 0.0],
        };
        let plane = Plane {
            z0: 2.0,
            a: 0.1,
            b: 0.0,
        };
        let n = [-plane.a / plane.z0, -plane.b / plane.z0, 1.0 / plane.z0];
        let truth = 1.0 / (n[0] * m.t[0] + n[1] * m.t[1] + n[2] * m.t[2]);
        // Deterministic uniform noise of ±`amp` px on every component.
        let frame = |seed: u64, amp: f64| {
            let state = std::cell::Cell::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
            let next = || {
                let mut x = state.get();
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                state.set(x);
                (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
            };
            grid(&k, |x, y| {
                let (u, v) = motion_field::flow(&k, &m, &plane, x, y);
                Some((u * dt + amp * next(), v * dt + amp * next()))
            })
        };
        let run = |smoothing: f64, amp: f64| -> Vec<f64> {
            let mut f = FieldEstimator::new(FieldConfig {
                smoothing,
                ..FieldConfig::default()
            });
            (0..40)
                .map(|i| {
                    let e = f.estimate(&frame(i + 1, amp), &k, dt);
                    assert_eq!(e.validity, Validity::Valid, "frame {i}");
                    e.tau / truth - 1.0
                })
                .collect()
        };
        // The filter's fixed point is the field itself: exact data stay exact.
        for err in run(0.8, 0.0) {
            assert!(err.abs() < 1e-6, "smoothed exact field: {err}");
        }
        // With noise the smoothed τ scatters less about the truth than the raw one.
        let rms = |e: &[f64]| (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
        let raw = run(0.0, 0.3);
        let smooth = run(0.8, 0.3);
        // Skip the filter's start-up (it begins from the first raw fit).
        let (r, s) = (rms(&raw[10..]), rms(&smooth[10..]));
        println!("τ rms error, 0.3 px noise: raw {r:.4}, smoothing 0.8 {s:.4}");
        assert!(r > 0.0 && s < 0.6 * r, "raw {r} smoothed {s}");
    }

    /// Exact displacement (px per frame) of the plane ρ = n·p under (t, ω), per frame units.
    fn plane_flow(
        k: &Intrinsics,
        t: [f64; 3],
        w: [f64; 3],
        n: [f64; 3],
        x: f64,
        y: f64,
    ) -> (f64, f64) {
        let (px, py) = k.normalise(x, y);
        let rho = n[0] * px + n[1] * py + n[2];
        let u = rho * (px * t[2] - t[0]) + w[0] * px * py - w[1] * (1.0 + px * px) + w[2] * py;
        let v = rho * (py * t[2] - t[1]) + w[0] * (1.0 + py * py) - w[1] * px * py - w[2] * px;
        (u * k.fx, v * k.fy)
    }

    /// A wall with a floor below it, as the camera sees them: the nearer plane at each pixel.
    fn wall_and_floor(
        k: &Intrinsics,
        t: [f64; 3],
        w: [f64; 3],
        wall: [f64; 3],
        floor: [f64; 3],
    ) -> FlowField {
        grid(k, |x, y| {
            let (px, py) = k.normalise(x, y);
            let rw = wall[0] * px + wall[1] * py + wall[2];
            let rf = floor[0] * px + floor[1] * py + floor[2];
            let n = if rf > rw { floor } else { wall };
            Some(plane_flow(k, t, w, n, x, y))
        })
    }

    #[test]
    fn wall_above_a_visible_floor_gives_the_walls_tau() {
        let k = cam();
        let dt = 1.0 / 30.0;
        for (z0, h, pitch) in [
            (3.0, 0.3, 0.0f64),
            (2.0, 0.3, 0.04),
            (4.0, 0.25, 0.02),
            (1.2, 0.4, 0.0),
        ] {
            // Per-frame motion: forward 2 cm, rotation jitter of a few mrad.
            let t = [0.0, 0.0, 0.02];
            let w = [0.004, -0.006, 0.001];
            // Camera pitched down by `pitch`: the floor's normal (up) and the wall's (forward)
            // rotate with it; the translation stays parallel to the floor.
            let (sp, cp) = (pitch.sin(), pitch.cos());
            let wall = [0.0, -sp / z0, cp / z0];
            let floor = [0.0, cp / h, sp / h];
            let t = [t[0], -t[2] * sp, t[2] * cp];
            let g = wall_and_floor(&k, t, w, wall, floor);
            let mut f = FieldEstimator::new(FieldConfig::default());
            let e = f.estimate(&g, &k, dt);
            let truth = dt / (wall[0] * t[0] + wall[1] * t[1] + wall[2] * t[2]);
            assert_eq!(e.validity, Validity::Valid);
            let err = (e.tau / truth - 1.0).abs();
            assert!(err < 0.01, "z0 {z0} h {h}: τ {} vs {truth} ({err})", e.tau);
            assert!(e.other_inliers > 0, "the floor is found as the other plane");
        }
    }

    #[test]
    fn lens_distortion_is_undone_before_the_fit() {
        use crate::camera::Distortion;
        let mut k = cam();
        k.distortion =
            Distortion::from_camera_info("plumb_bob", &[-0.3, 0.09, 0.0005, -0.0004, -0.01])
                .unwrap();
        let dt = 1.0 / 30.0;
        let t = [0.01, 0.0, 0.4];
        let w = [0.1, -0.2, 0.0];
        let n = [0.1, -0.05, 1.0 / 1.5];
        // Exact flow of the distorted image: undistort the pixel, move it, distort again.
        let g = grid(&k, |x, y| {
            let (px, py) = k.undistort(x, y)?;
            let rho = n[0] * px + n[1] * py + n[2];
            let u = rho * (px * t[2] - t[0]) + w[0] * px * py - w[1] * (1.0 + px * px);
            let v = rho * (py * t[2] - t[1]) + w[0] * (1.0 + py * py) - w[1] * px * py;
            let (qx, qy) = k.project(px + u * dt, py + v * dt);
            Some((qx - x, qy - y))
        });
        let truth = 1.0 / (n[0] * t[0] + n[1] * t[1] + n[2] * t[2]);
        let mut f = FieldEstimator::new(FieldConfig::default());
        let e = f.estimate(&g, &k, dt);
        let with = (e.tau / truth - 1.0).abs();
        let mut k0 = k;
        k0.distortion = Distortion::None;
        let e0 = FieldEstimator::new(FieldConfig::default()).estimate(&g, &k0, dt);
        let without = (e0.tau / truth - 1.0).abs();
        // Displacements over one frame of an instantaneous field: second-order terms remain.
        assert!(with < 0.005, "with the model: {with}");
        assert!(
            without > 4.0 * with,
            "ignoring the distortion: {without} vs {with}"
        );
    }
}
