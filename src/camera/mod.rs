//! Camera intrinsics and lens distortion.
//!
//! Image coordinates throughout the crate are pixels with the origin at the top-left pixel's
//! centre, x to the right and y down (the ROS optical frame convention, REP-103 `_optical`).
//! The maths of the paper uses coordinates relative to the principal point: `x' = x - cx`,
//! `y' = y - cy`, and normalised coordinates `X = x'/fx`, `Y = y'/fy`. With lens distortion
//! ([`distortion`]) these are the *distorted* normalised coordinates; [`Intrinsics::undistort`]
//! gives the undistorted ones (the pinhole model's X, Y of eqs. 3–8).

pub mod distortion;

pub use distortion::{Distortion, DistortionError};
use serde::{Deserialize, Serialize};

/// Camera intrinsics: pinhole focal lengths and principal point in pixels, plus the lens
/// distortion of the image they describe ([`Distortion::None`] for a rectified image).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub distortion: Distortion,
}

/// Why a set of intrinsics cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntrinsicsError {
    #[error("image size {0}x{1} is empty")]
    EmptyImage(u32, u32),
    #[error("focal lengths fx={0}, fy={1} must be finite and > 0")]
    BadFocal(f64, f64),
    #[error("principal point ({0}, {1}) must be finite")]
    BadPrincipalPoint(f64, f64),
    #[error("distortion: {0}")]
    Distortion(#[from] DistortionError),
}

impl Intrinsics {
    /// Intrinsics of an ideal camera with the given horizontal field of view (radians), square
    /// pixels and the principal point at the image centre.
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f64) -> Self {
        let fx = 0.5 * width as f64 / (0.5 * hfov_rad).tan();
        Self::pinhole(
            width,
            height,
            fx,
            fx,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
        )
    }

    /// Distortion-free intrinsics.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion: Distortion::None,
        }
    }

    /// Undistorted normalised coordinates (X, Y) of a pixel position (see the module docs);
    /// `None` where the distortion model cannot be inverted.
    pub fn undistort(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let (xd, yd) = self.normalise(x, y);
        self.distortion.undistort(xd, yd)
    }

    /// Pixel position of undistorted normalised coordinates (X, Y) (the inverse of
    /// [`Self::undistort`]).
    pub fn project(&self, x: f64, y: f64) -> (f64, f64) {
        let (xd, yd) = self.distortion.distort(x, y);
        (self.cx + self.fx * xd, self.cy + self.fy * yd)
    }

    /// Checks that the intrinsics describe a usable pinhole camera.
    pub fn validate(&self) -> Result<(), IntrinsicsError> {
        if self.width == 0 || self.height == 0 {
            return Err(IntrinsicsError::EmptyImage(self.width, self.height));
        }
        if !(self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0) {
            return Err(IntrinsicsError::BadFocal(self.fx, self.fy));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(IntrinsicsError::BadPrincipalPoint(self.cx, self.cy));
        }
        Ok(())
    }

    /// Normalised image coordinates (X, Y) = ((x - cx)/fx, (y - cy)/fy) of a pixel position.
    pub fn normalise(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.cx) / self.fx, (y - self.cy) / self.fy)
    }

    /// The same intrinsics for an image scaled by `s` (e.g. a pyramid level, s = 0.5).
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            width: ((self.width as f64) * s).round().max(1.0) as u32,
            height: ((self.height as f64) * s).round().max(1.0) as u32,
            fx: self.fx * s,
            fy: self.fy * s,
            cx: (self.cx + 0.5) * s - 0.5,
            cy: (self.cy + 0.5) * s - 0.5,
            distortion: self.distortion,
        }
    }

    /// The same camera on its image reduced by area by `s` (`vision::scale`: `⌊w/s⌋ × ⌊h/s⌋`,
    /// reduced pixel `x'` at input `s·x' + (s − 1)/2`): `f/s`, `(c + ½)/s − ½`. Exact also
    /// when `s` does not divide the size (the cut columns and rows are at the far edges).
    pub fn reduced(&self, s: usize) -> Intrinsics {
        let sf = s.max(1) as f64;
        Intrinsics {
            width: self.width / s.max(1) as u32,
            height: self.height / s.max(1) as u32,
            fx: self.fx / sf,
            fy: self.fy / sf,
            cx: (self.cx + 0.5) / sf - 0.5,
            cy: (self.cy + 0.5) / sf - 0.5,
            distortion: self.distortion,
        }
    }

    /// These intrinsics for a `w`×`h` image of the same camera (the one rule the pipeline
    /// applies to every frame): themselves when the size matches; rescaled about pixel centres,
    /// x and y separately, when the image is another resolution of the same camera (aspect
    /// within 1 %); `None` when the aspect differs more (another camera, or a crop).
    pub fn for_image(&self, w: u32, h: u32) -> Option<Intrinsics> {
        if (self.width, self.height) == (w, h) {
            return Some(*self);
        }
        if self.width == 0 || self.height == 0 {
            return None;
        }
        let (sx, sy) = (w as f64 / self.width as f64, h as f64 / self.height as f64);
        if (sx / sy - 1.0).abs() > 0.01 {
            return None;
        }
        Some(Intrinsics {
            width: w,
            height: h,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            distortion: self.distortion,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hfov_and_validation() {
        let k = Intrinsics::from_hfov(640, 480, 60f64.to_radians());
        assert!((k.fx - 554.256).abs() < 1e-3);
        assert!(k.validate().is_ok());
        let bad = Intrinsics { fx: f64::NAN, ..k };
        assert!(matches!(bad.validate(), Err(IntrinsicsError::BadFocal(..))));
        let empty = Intrinsics { width: 0, ..k };
        assert!(matches!(
            empty.validate(),
            Err(IntrinsicsError::EmptyImage(..))
        ));
        let (x, y) = k.normalise(k.cx + k.fx, k.cy - k.fy * 0.5);
        assert!((x - 1.0).abs() < 1e-12 && (y + 0.5).abs() < 1e-12);
    }

    #[test]
    fn for_image_rescales_the_same_camera_only() {
        let k = Intrinsics::from_hfov(640, 480, 60f64.to_radians());
        assert_eq!(k.for_image(640, 480), Some(k));
        let half = k.for_image(320, 240).unwrap();
        assert_eq!((half.width, half.height), (320, 240));
        assert!((half.fx - k.fx / 2.0).abs() < 1e-12 && (half.cx - 159.5).abs() < 1e-9);
        // 0.5 % aspect change (e.g. 642x480): rescaled; 4:3 → 16:9: refused.
        assert!(k.for_image(643, 480).is_some());
        assert_eq!(k.for_image(640, 360), None);
    }
}
