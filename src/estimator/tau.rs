//! Time-to-contact from divergence: eq. 2 at the image centre, eq. 20/21 about the FOE.
//!
//! # Derivation (our sign convention: D > 0 expanding, τ > 0 on approach)
//! With the motion field of [`super::motion_field`] (eq. 7–8, ω_z = 0), write normalised
//! coordinates X = x'/fx, Y = y'/fy (x', y' from the principal point), the FOE at (X', Y'),
//! r² = X'² + Y'², e = (X' − α, Y' − β) and k = t_z·ρ(FOE) = t_z / Z_foe. The flow vanishes at the
//! FOE (eq. 12–13, divided by fx and fy):
//!
//! ```text
//! k(X' − α) + ω_x X'Y' − ω_y (1 + X'²) = 0
//! k(Y' − β) + ω_x (1 + Y'²) − ω_y X'Y' = 0
//! ```
//!
//! a 2×2 system with determinant 1 + r², so (eq. 14–15 in closed form)
//!
//! ```text
//! ω_x / k = −[ −X'Y'·e_x + (1 + X'²)·e_y ] / (1 + r²)
//! ω_y / k = −[ −(1 + Y'²)·e_x + X'Y'·e_y ] / (1 + r²)
//! ```
//!
//! The divergence at any image point p = (X_p, Y_p) is (eq. 16–18 generalised)
//!
//! ```text
//! D(p) = t_z ρ0 [2(1 − aX_p − bY_p) − a(X_p − α) − b(Y_p − β)] + 3(ω_x Y_p − ω_y X_p)
//! ```
//!
//! and with ρ0 = ρ_foe / c', c' = 1 − aX' − bY', every term is proportional to k:
//! D(p) = k·G(p), with the *geometric gain*
//!
//! ```text
//! G(p) = [2(1 − aX_p − bY_p) − a(X_p − α) − b(Y_p − β)] / c' + 3(ω̂_x Y_p − ω̂_y X_p),  ω̂ = ω/k.
//! ```
//!
//! Hence the rotation-free time-to-contact of the scene point at the FOE,
//! τ_foe = Z_foe / T_r = γ / k = γ·G(p) / D(p)  (eq. 20 with ω_z = 0; T_r = t_z/γ the robot speed).
//!
//! At p = FOE with α = β = 0: 3(ω̂_x Y' − ω̂_y X') = −3r²/(1 + r²), so
//! G = 3/(1 + r²) − 1 − (aX' + bY')/c', i.e. **τ_foe = (1/D)·(3/(1 + r²) − 1 − (aX'+bY')/c')** —
//! eq. 21 with the paper's sign of D flipped. (The paper's eq. 9 writes the depth about the FOE
//! with slants relative to the FOE point; its a, b equal our a/c', b/c', so the two agree exactly,
//! and to first order in a, b.) With a = b = 0 and r = 0 it is the familiar τ = 2/D.
//!
//! Evaluating G at each patch's own centre (rather than assuming the patch sits on the FOE) makes
//! the estimate exact for patches placed *beside* the FOE too — such as the onboard layout's two
//! patches 25 px above it — where the rotational divergence 3(ω_x Y − ω_y X) differs from its
//! value at the FOE.
//!
//! Centre estimator (eq. 2): τ_centre = 2 / D(principal point), which ignores rotation, slant and
//! the FOE offset.
//!
//! # Discrete frames
//! Flow vectors are displacements between frames at t−Δt and t, measured at positions in the
//! earlier frame. For a fronto-parallel approach at speed v a point at x' moves to x'·Z_{t−Δt}/Z_t,
//! so the displacement divergence is 2(Z_{t−Δt}/Z_t − 1) = 2vΔt/Z_t and
//! τ = 2Δt / D_frame = Z_t / v: the time-to-contact *at the current frame*, exact for constant v.
//! D in 1/s is D_frame/Δt, with Δt from the frames' stamps.

use crate::camera::Intrinsics;

/// Camera motion model and assumed surface orientation used by eq. 20 (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionModel {
    /// α = t_x/t_z, β = t_y/t_z: camera translation direction (0, 0 for a forward camera).
    pub alpha: f64,
    pub beta: f64,
    /// γ = t_z / T_r (1 for a forward camera).
    pub gamma: f64,
    /// Slant a and tilt b of the surface Z = Z0 + aX + bY (0, 0: fronto-parallel).
    pub slant_a: f64,
    pub slant_b: f64,
}

impl Default for MotionModel {
    fn default() -> Self {
        Self {
            alpha: 0.0,
            beta: 0.0,
            gamma: 1.0,
            slant_a: 0.0,
            slant_b: 0.0,
        }
    }
}

/// Geometric gain G with D(p) = G·t_z/Z_foe, for divergence measured at pixel `p` with the FOE at
/// pixel `foe` (absolute pixel coordinates). Not finite/positive when the geometry is degenerate.
pub fn geometric_gain(k: &Intrinsics, m: &MotionModel, foe: (f64, f64), p: (f64, f64)) -> f64 {
    let (xf, yf) = k.normalise(foe.0, foe.1);
    let (xp, yp) = k.normalise(p.0, p.1);
    let r2 = xf * xf + yf * yf;
    let (ex, ey) = (xf - m.alpha, yf - m.beta);
    let wx = -(-xf * yf * ex + (1.0 + xf * xf) * ey) / (1.0 + r2);
    let wy = -(-(1.0 + yf * yf) * ex + xf * yf * ey) / (1.0 + r2);
    let c = 1.0 - m.slant_a * xf - m.slant_b * yf;
    let trans = (2.0 * (1.0 - m.slant_a * xp - m.slant_b * yp)
        - m.slant_a * (xp - m.alpha)
        - m.slant_b * (yp - m.beta))
        / c;
    trans + 3.0 * (wx * yp - wy * xp)
}

/// Eq. 21 for the ground robot (α = β = 0, γ = 1, ω_z = 0), D > 0 measured at the FOE:
/// τ = (1/D)·(3/(1 + r²) − 1 − a X' − b Y'), r² = X'² + Y'² (the paper's first-order slant form).
pub fn tau_eq21(k: &Intrinsics, foe: (f64, f64), d: f64, slant_a: f64, slant_b: f64) -> f64 {
    let (xf, yf) = k.normalise(foe.0, foe.1);
    let r2 = xf * xf + yf * yf;
    (3.0 / (1.0 + r2) - 1.0 - slant_a * xf - slant_b * yf) / d
}

/// FOE-based τ (eq. 20, ω_z = 0) from divergence `d` (1/s) measured at pixel `p`: τ = γ·G(p)/D.
pub fn tau_foe(k: &Intrinsics, m: &MotionModel, foe: (f64, f64), p: (f64, f64), d: f64) -> f64 {
    m.gamma * geometric_gain(k, m, foe, p) / d
}

/// Centre-based τ (eq. 2 with D > 0): τ = 2/D.
pub fn tau_centre(d: f64) -> f64 {
    2.0 / d
}

#[cfg(test)]
mod tests {
    use super::super::motion_field::{self, CameraMotion, Plane};
    use super::*;

    fn cam() -> Intrinsics {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 520.0,
            fy: 515.0,
            cx: 322.5,
            cy: 236.0,
            distortion: crate::camera::Distortion::None,
        }
    }

    /// Exact: with the true FOE and the exact divergence anywhere, eq. 20 returns Z_foe/T_r.
    #[test]
    fn eq20_is_exact_for_exact_fields() {
        let k = cam();
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..200 {
            let (alpha, beta, gamma) = (0.05 * rnd(), 0.05 * rnd(), 1.0 + 0.1 * rnd());
            let speed = 0.3 + 0.2 * rnd().abs();
            let tz = gamma * speed;
            let m = CameraMotion {
                t: [alpha * tz, beta * tz, tz],
                omega: [0.05 * rnd(), 0.05 * rnd(), 0.0],
            };
            let plane = Plane {
                z0: 1.0 + 2.0 * rnd().abs(),
                a: 0.3 * rnd(),
                b: 0.3 * rnd(),
            };
            let Some(foe) = motion_field::focus_of_expansion(&k, &m, &plane) else {
                continue;
            };
            let model = MotionModel {
                alpha,
                beta,
                gamma,
                slant_a: plane.a,
                slant_b: plane.b,
            };
            let z_foe = 1.0 / plane.inverse_depth(&k, foe.0, foe.1);
            let truth = z_foe / speed;
            for p in [
                foe,
                (foe.0 + 17.7, foe.1 - 17.7),
                (foe.0 - 30.0, foe.1 - 10.0),
            ] {
                let d = motion_field::divergence(&k, &m, &plane, p.0, p.1);
                let tau = tau_foe(&k, &model, foe, p, d);
                assert!((tau / truth - 1.0).abs() < 1e-9, "τ {tau} vs {truth}");
            }
        }
    }

    #[test]
    fn eq21_reduces_to_two_over_d_and_matches_eq20_to_first_order() {
        let k = cam();
        assert!((tau_eq21(&k, (k.cx, k.cy), 0.5, 0.0, 0.0) - 4.0).abs() < 1e-12);
        let m = MotionModel::default();
        let foe = (k.cx + 80.0, k.cy - 40.0);
        let d = 0.7;
        assert!((tau_eq21(&k, foe, d, 0.0, 0.0) - tau_foe(&k, &m, foe, foe, d)).abs() < 1e-12);
        let m2 = MotionModel { slant_a: 0.02, ..m };
        let diff = tau_eq21(&k, foe, d, 0.02, 0.0) - tau_foe(&k, &m2, foe, foe, d);
        assert!(diff.abs() < 1e-3, "second order in a: {diff}");
    }
}
