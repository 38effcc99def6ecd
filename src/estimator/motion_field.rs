//! The exact instantaneous motion field of a camera moving relative to a plane (eqs. 3–8).
//!
//! Camera optical frame (x right, y down, z forward). The camera translates with velocity
//! `t = (t_x, t_y, t_z)` and rotates with angular velocity `ω = (ω_x, ω_y, ω_z)`, both in the
//! camera frame; the scene is static. A point P of the scene moves relative to the camera as
//! Ṗ = −t − ω × P, and its projection x = fx·X/Z, y = fy·Y/Z (pixels relative to the principal
//! point) moves with
//!
//! ```text
//! u = ρ(x,y)·(x·t_z − fx·t_x) + ω_x·x·y/fy − ω_y·(fx + x²/fx) + ω_z·fx·y/fy        (eq. 7)
//! v = ρ(x,y)·(y·t_z − fy·t_y) + ω_x·(fy + y²/fy) − ω_y·x·y/fx − ω_z·fy·x/fx        (eq. 8)
//! ```
//!
//! where ρ = 1/Z is the inverse depth. For the plane Z = Z0 + a·X + b·Y (eq. 3),
//! ρ(x,y) = (1 − a·x/fx − b·y/fy)/Z0 (eq. 4) — linear in the image coordinates.
//!
//! This is the paper's eq. 7–8 with T_r read as the *forward* speed (t_z = γ·T_r > 0 toward the
//! wall) and α = t_x/t_z, β = t_y/t_z; it gives the physical image motion, which expands on
//! approach, so D = ∂u/∂x + ∂v/∂y > 0. (The paper's own text takes T_r = Ż < 0, which flips
//! the sign of D: its eq. 2 reads τ = −2/D.)

use crate::camera::Intrinsics;

/// Rigid camera motion in the camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraMotion {
    /// Translational velocity (m/s), camera frame; t_z > 0 moves toward the scene.
    pub t: [f64; 3],
    /// Angular velocity (rad/s), camera frame.
    pub omega: [f64; 3],
}

/// A plane Z = z0 + a·X + b·Y in the camera frame (eq. 3); z0 > 0 is the depth on the axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub z0: f64,
    pub a: f64,
    pub b: f64,
}

impl Plane {
    /// Inverse depth at pixel (x, y) (absolute pixel coordinates). Non-positive where the
    /// viewing ray does not meet the plane in front of the camera.
    pub fn inverse_depth(&self, k: &Intrinsics, x: f64, y: f64) -> f64 {
        let (nx, ny) = k.normalise(x, y);
        (1.0 - self.a * nx - self.b * ny) / self.z0
    }
}

/// Image velocity (px/s) at absolute pixel (x, y) for the given motion and plane (eq. 7–8).
pub fn flow(k: &Intrinsics, m: &CameraMotion, plane: &Plane, x: f64, y: f64) -> (f64, f64) {
    let xr = x - k.cx;
    let yr = y - k.cy;
    let rho = plane.inverse_depth(k, x, y);
    let [tx, ty, tz] = m.t;
    let [wx, wy, wz] = m.omega;
    let u = rho * (xr * tz - k.fx * tx) + wx * xr * yr / k.fy - wy * (k.fx + xr * xr / k.fx)
        + wz * k.fx * yr / k.fy;
    let v = rho * (yr * tz - k.fy * ty) + wx * (k.fy + yr * yr / k.fy)
        - wy * xr * yr / k.fx
        - wz * k.fy * xr / k.fx;
    (u, v)
}

/// Exact divergence ∂u/∂x + ∂v/∂y (1/s) at absolute pixel (x, y) (ω_z does not contribute):
/// D = t_z·(2ρ − ρ0·(a(X − α) + b(Y − β))) + 3(ω_x·Y − ω_y·X), X = x'/fx, Y = y'/fy.
pub fn divergence(k: &Intrinsics, m: &CameraMotion, plane: &Plane, x: f64, y: f64) -> f64 {
    let (nx, ny) = k.normalise(x, y);
    let rho = plane.inverse_depth(k, x, y);
    let rho0 = 1.0 / plane.z0;
    let [tx, ty, tz] = m.t;
    let [wx, wy, _] = m.omega;
    // ∂/∂x of ρ·(x t_z − fx t_x) = t_z ρ + (x t_z − fx t_x)·(−a ρ0 / fx), likewise in y.
    2.0 * tz * rho - rho0 * (plane.a * (nx * tz - tx) + plane.b * (ny * tz - ty))
        + 3.0 * (wx * ny - wy * nx)
}

/// The focus of expansion: the pixel where the flow vanishes, found by Newton iteration from
/// the translational FOE (fx·t_x/t_z + cx, fy·t_y/t_z + cy). `None` when it does not converge
/// (no zero of the flow near the image, e.g. rotation too large for eq. 23).
pub fn focus_of_expansion(k: &Intrinsics, m: &CameraMotion, plane: &Plane) -> Option<(f64, f64)> {
    let tz = m.t[2];
    if tz.abs() < 1e-12 {
        return None;
    }
    let mut x = k.cx + k.fx * m.t[0] / tz;
    let mut y = k.cy + k.fy * m.t[1] / tz;
    for _ in 0..100 {
        let (u, v) = flow(k, m, plane, x, y);
        let h = 1e-3;
        let (ux, vx) = flow(k, m, plane, x + h, y);
        let (uy, vy) = flow(k, m, plane, x, y + h);
        let (a, b, c, d) = ((ux - u) / h, (uy - u) / h, (vx - v) / h, (vy - v) / h);
        let det = a * d - b * c;
        if det.abs() < 1e-15 || !det.is_finite() {
            return None;
        }
        let dx = (d * u - b * v) / det;
        let dy = (-c * u + a * v) / det;
        x -= dx;
        y -= dy;
        if !(x.is_finite() && y.is_finite()) || (x - k.cx).abs() > 100.0 * k.fx {
            return None;
        }
        if dx.abs() + dy.abs() < 1e-10 {
            let (u, v) = flow(k, m, plane, x, y);
            return (u.abs() + v.abs() < 1e-6).then_some((x, y));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Intrinsics {
        Intrinsics {
            width: 320,
            height: 240,
            fx: 188.0,
            fy: 190.0,
            cx: 160.3,
            cy: 118.7,
            distortion: crate::camera::Distortion::None,
        }
    }

    #[test]
    fn analytic_divergence_matches_finite_differences() {
        let k = cam();
        let m = CameraMotion {
            t: [0.05, -0.02, 0.8],
            omega: [0.03, -0.07, 0.01],
        };
        let p = Plane {
            z0: 2.0,
            a: 0.2,
            b: -0.1,
        };
        for &(x, y) in &[(10.0, 20.0), (160.0, 120.0), (300.0, 200.0)] {
            let h = 1e-4;
            let (u1, _) = flow(&k, &m, &p, x + h, y);
            let (u0, _) = flow(&k, &m, &p, x - h, y);
            let (_, v1) = flow(&k, &m, &p, x, y + h);
            let (_, v0) = flow(&k, &m, &p, x, y - h);
            let fd = (u1 - u0) / (2.0 * h) + (v1 - v0) / (2.0 * h);
            assert!((fd - divergence(&k, &m, &p, x, y)).abs() < 1e-7, "{fd}");
        }
    }

    #[test]
    fn pure_approach_expands_with_tau_two_over_d() {
        let k = cam();
        let m = CameraMotion {
            t: [0.0, 0.0, 0.5],
            omega: [0.0; 3],
        };
        let p = Plane {
            z0: 2.0,
            a: 0.0,
            b: 0.0,
        };
        let (u, v) = flow(&k, &m, &p, k.cx + 50.0, k.cy + 30.0);
        assert!(u > 0.0 && v > 0.0, "expanding");
        let d = divergence(&k, &m, &p, k.cx, k.cy);
        assert!((2.0 / d - 4.0).abs() < 1e-12, "τ = Z/t_z = 4 s = 2/D");
        let (fx, fy) = focus_of_expansion(&k, &m, &p).unwrap();
        assert!((fx - k.cx).abs() < 1e-9 && (fy - k.cy).abs() < 1e-9);
    }

    #[test]
    fn yaw_shifts_the_foe_as_eq_22_predicts() {
        // Pure yaw ω_y with forward motion: u(x', 0) = 0 ⇔ T x'/Z = ω_y (fx + x'^2/fx) (eq. 22).
        let k = cam();
        let (t, z, wy) = (0.6, 1.5, 0.05);
        let m = CameraMotion {
            t: [0.0, 0.0, t],
            omega: [0.0, wy, 0.0],
        };
        let p = Plane {
            z0: z,
            a: 0.0,
            b: 0.0,
        };
        let (x, y) = focus_of_expansion(&k, &m, &p).unwrap();
        let xr = x - k.cx;
        assert!((t * xr / z - wy * (k.fx + xr * xr / k.fx)).abs() < 1e-9);
        assert!((y - k.cy).abs() < 1e-6);
    }
}
