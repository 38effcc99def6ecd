//! Lens distortion models of sensor_msgs/CameraInfo, and their inversion.
//!
//! A camera_info of an `image_raw` topic describes the *distorted* image: a scene point at
//! normalised coordinates p = (X, Y) = (x_c/z_c, y_c/z_c) appears at the pixel
//! `(cx + fx·X_d, cy + fy·Y_d)` with `(X_d, Y_d) = distort(X, Y)`. The three models ROS
//! defines (`sensor_msgs/distortion_models.hpp`), in OpenCV's conventions:
//!
//! ```text
//! plumb_bob (D = k1 k2 p1 p2 k3), rational_polynomial (D = k1 k2 p1 p2 k3 k4 k5 k6):
//!   r² = X² + Y²,  g = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
//!   X_d = X g + 2 p1 X Y + p2 (r² + 2X²)
//!   Y_d = Y g + p1 (r² + 2Y²) + 2 p2 X Y
//! equidistant (D = k1 k2 k3 k4, the fisheye model):
//!   θ = atan(r),  θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸),  (X_d, Y_d) = (θ_d / r)·(X, Y)
//! ```
//!
//! The estimators need the *undistorted* coordinates of a grid point and of where its flow
//! vector ends. [`Distortion::undistort`] inverts the model by Newton's method on the 2×2
//! system `distort(p) = p_d`, started from p_d (or from a caller's guess, e.g. the start
//! point's undistortion plus the local Jacobian times the displacement, which makes one or two
//! steps enough for a flow vector).

use serde::{Deserialize, Serialize};

/// A lens distortion model with its coefficients (OpenCV order, as in CameraInfo.d).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Distortion {
    /// No distortion (a rectified image, or all coefficients zero).
    #[default]
    None,
    /// `plumb_bob` (k1 k2 p1 p2 k3) and `rational_polynomial` (k1 k2 p1 p2 k3 k4 k5 k6; for
    /// plumb_bob k4 = k5 = k6 = 0).
    Polynomial {
        k1: f64,
        k2: f64,
        p1: f64,
        p2: f64,
        k3: f64,
        k4: f64,
        k5: f64,
        k6: f64,
    },
    /// `equidistant` (fisheye: k1 k2 k3 k4).
    Equidistant { k1: f64, k2: f64, k3: f64, k4: f64 },
}

/// Why a CameraInfo's distortion cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DistortionError {
    #[error("unknown distortion model '{0}' (known: plumb_bob, rational_polynomial, equidistant)")]
    UnknownModel(String),
    #[error("distortion model '{model}' needs {needed} coefficients, D has {got}")]
    WrongCount {
        model: String,
        needed: usize,
        got: usize,
    },
    #[error("distortion coefficient {0} is not finite")]
    NotFinite(f64),
}

impl Distortion {
    /// The model of a CameraInfo (`distortion_model`, `d`). An empty model name or an empty D
    /// is no distortion, as is a D of zeros; extra coefficients beyond the model's are refused.
    pub fn from_camera_info(model: &str, d: &[f64]) -> Result<Self, DistortionError> {
        if let Some(bad) = d.iter().find(|c| !c.is_finite()) {
            return Err(DistortionError::NotFinite(*bad));
        }
        if d.iter().all(|&c| c == 0.0) {
            return Ok(Self::None);
        }
        let need = |n: usize, max: usize| {
            if d.len() < n || d.len() > max {
                Err(DistortionError::WrongCount {
                    model: model.to_string(),
                    needed: n,
                    got: d.len(),
                })
            } else {
                Ok(())
            }
        };
        let c = |i: usize| d.get(i).copied().unwrap_or(0.0);
        match model {
            // Some drivers send 4 plumb_bob coefficients (k3 = 0) or pad rational to 14.
            "plumb_bob" => need(4, 5).map(|_| Self::polynomial(d)),
            "rational_polynomial" => need(8, 14).and_then(|_| {
                if d[8..].iter().any(|&v| v != 0.0) {
                    Err(DistortionError::WrongCount {
                        model: model.to_string(),
                        needed: 8,
                        got: d.len(),
                    })
                } else {
                    Ok(Self::polynomial(d))
                }
            }),
            "equidistant" | "fisheye" => need(4, 4).map(|_| Self::Equidistant {
                k1: c(0),
                k2: c(1),
                k3: c(2),
                k4: c(3),
            }),
            "" => Ok(Self::None),
            other => Err(DistortionError::UnknownModel(other.to_string())),
        }
    }

    fn polynomial(d: &[f64]) -> Self {
        let c = |i: usize| d.get(i).copied().unwrap_or(0.0);
        Self::Polynomial {
            k1: c(0),
            k2: c(1),
            p1: c(2),
            p2: c(3),
            k3: c(4),
            k4: c(5),
            k5: c(6),
            k6: c(7),
        }
    }

    /// The coefficients in CameraInfo order, zero-padded to eight (none: zeros).
    pub fn coefficients(&self) -> [f64; 8] {
        match *self {
            Self::None => [0.0; 8],
            Self::Polynomial {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            } => [k1, k2, p1, p2, k3, k4, k5, k6],
            Self::Equidistant { k1, k2, k3, k4 } => [k1, k2, k3, k4, 0.0, 0.0, 0.0, 0.0],
        }
    }

    pub fn is_none(&self) -> bool {
        matches!(self, Self::None)
    }

    /// Distorted normalised coordinates of the undistorted (X, Y), and the Jacobian
    /// ∂(X_d, Y_d)/∂(X, Y) as `[[a, b], [c, d]]`.
    pub fn distort_with_jacobian(&self, x: f64, y: f64) -> ((f64, f64), [[f64; 2]; 2]) {
        match *self {
            Self::None => ((x, y), [[1.0, 0.0], [0.0, 1.0]]),
            Self::Polynomial {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            } => {
                let r2 = x * x + y * y;
                let num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
                let g = num / den;
                // dg/d(r²)
                let dnum = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
                let dden = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2);
                let dg = (dnum * den - num * dden) / (den * den);
                let xd = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                // ∂r²/∂x = 2x, ∂r²/∂y = 2y.
                let a = g + x * dg * 2.0 * x + 2.0 * p1 * y + p2 * 6.0 * x;
                let b = x * dg * 2.0 * y + 2.0 * p1 * x + p2 * 2.0 * y;
                let c = y * dg * 2.0 * x + p1 * 2.0 * x + 2.0 * p2 * y;
                let d = g + y * dg * 2.0 * y + p1 * 6.0 * y + 2.0 * p2 * x;
                ((xd, yd), [[a, b], [c, d]])
            }
            Self::Equidistant { k1, k2, k3, k4 } => {
                let r = (x * x + y * y).sqrt();
                if r < 1e-12 {
                    return ((x, y), [[1.0, 0.0], [0.0, 1.0]]);
                }
                let th = r.atan();
                let t2 = th * th;
                let poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
                let thd = th * poly;
                // dθ_d/dθ and dθ/dr.
                let dthd =
                    1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + 9.0 * k4 * t2)));
                let dth = 1.0 / (1.0 + r * r);
                let s = thd / r; // scale of (x, y)
                let ds = (dthd * dth * r - thd) / (r * r); // ds/dr
                let (ux, uy) = (x / r, y / r);
                let a = s + x * ds * ux;
                let b = x * ds * uy;
                let c = y * ds * ux;
                let d = s + y * ds * uy;
                ((x * s, y * s), [[a, b], [c, d]])
            }
        }
    }

    /// Distorted normalised coordinates of the undistorted (X, Y).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        self.distort_with_jacobian(x, y).0
    }

    /// Undistorted normalised coordinates of the distorted (X_d, Y_d), by Newton's method from
    /// `guess` (p_d itself when `None`); `None` when it does not converge (outside the model's
    /// valid range, e.g. beyond a fisheye's 90°).
    pub fn undistort_from(
        &self,
        xd: f64,
        yd: f64,
        guess: Option<(f64, f64)>,
    ) -> Option<(f64, f64)> {
        if self.is_none() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = guess.unwrap_or((xd, yd));
        for _ in 0..20 {
            let ((fx, fy), [[a, b], [c, d]]) = self.distort_with_jacobian(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            let det = a * d - b * c;
            if !det.is_finite() || det.abs() < 1e-12 {
                return None;
            }
            let dx = (d * ex - b * ey) / det;
            let dy = (-c * ex + a * ey) / det;
            x -= dx;
            y -= dy;
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
            if dx.abs() + dy.abs() < 1e-13 {
                return Some((x, y));
            }
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).abs() + (fy - yd).abs() < 1e-9).then_some((x, y))
    }

    /// [`Self::undistort_from`] started at p_d.
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        self.undistort_from(xd, yd, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn models() -> Vec<Distortion> {
        vec![
            // A wide-angle plumb_bob (≈ 100° diagonal webcam class).
            Distortion::from_camera_info("plumb_bob", &[-0.28, 0.07, 0.0008, -0.0005, 0.0])
                .unwrap(),
            Distortion::from_camera_info(
                "rational_polynomial",
                &[0.4, -0.02, 0.0003, 0.0002, 0.001, 0.75, 0.05, 0.002],
            )
            .unwrap(),
            Distortion::from_camera_info("equidistant", &[0.05, -0.01, 0.002, -0.0005]).unwrap(),
        ]
    }

    #[test]
    fn undistort_inverts_distort_and_the_jacobian_is_right() {
        for m in models() {
            for i in -8..=8 {
                for j in -6..=6 {
                    let (x, y) = (i as f64 * 0.08, j as f64 * 0.08);
                    let (xd, yd) = m.distort(x, y);
                    let (ux, uy) = m.undistort(xd, yd).expect("converges");
                    assert!(
                        (ux - x).abs() < 1e-10 && (uy - y).abs() < 1e-10,
                        "{m:?} {x} {y}"
                    );
                    let (_, jac) = m.distort_with_jacobian(x, y);
                    let h = 1e-6;
                    let (xa, ya) = m.distort(x + h, y);
                    let (xb, yb) = m.distort(x - h, y);
                    let (xc, yc) = m.distort(x, y + h);
                    let (xe, ye) = m.distort(x, y - h);
                    let num = [
                        [(xa - xb) / (2.0 * h), (xc - xe) / (2.0 * h)],
                        [(ya - yb) / (2.0 * h), (yc - ye) / (2.0 * h)],
                    ];
                    for r in 0..2 {
                        for c in 0..2 {
                            assert!((num[r][c] - jac[r][c]).abs() < 1e-6, "{m:?} J{r}{c}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn camera_info_models_are_parsed_and_bad_ones_refused() {
        assert_eq!(
            Distortion::from_camera_info("plumb_bob", &[0.0; 5]).unwrap(),
            Distortion::None
        );
        assert_eq!(
            Distortion::from_camera_info("", &[]).unwrap(),
            Distortion::None
        );
        assert!(matches!(
            Distortion::from_camera_info("plumb_bob", &[0.1, 0.0, 0.0]),
            Err(DistortionError::WrongCount { .. })
        ));
        assert!(matches!(
            Distortion::from_camera_info("kannala", &[0.1]),
            Err(DistortionError::UnknownModel(_))
        ));
        assert!(matches!(
            Distortion::from_camera_info("plumb_bob", &[f64::NAN, 0.0, 0.0, 0.0, 0.0]),
            Err(DistortionError::NotFinite(_))
        ));
        // Four plumb_bob coefficients (k3 omitted) are accepted.
        assert!(matches!(
            Distortion::from_camera_info("plumb_bob", &[-0.2, 0.05, 0.0, 0.0]).unwrap(),
            Distortion::Polynomial { k3, .. } if k3 == 0.0
        ));
    }
}
