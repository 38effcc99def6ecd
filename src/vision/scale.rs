//! The processing resolution: a frame larger than `lk.max_image_pixels` is reduced by a power
//! of two, by area, before any flow is computed.
//!
//! # The maths
//! With the factor `s = 2^k`, output pixel `(i, j)` is the mean of the `s × s` input block it
//! covers, `o(i, j) = s⁻² · Σ_{a,b < s} I(s·i + a, s·j + b)`, on a `⌊w/s⌋ × ⌊h/s⌋` image (a last
//! partial column or row is dropped). Pixel centres at integers, output pixel `x'` sits at input
//! position
//!
//! ```text
//!   x = s·x' + (s − 1)/2          (and the same in y),
//! ```
//!
//! so a displacement or a length scales by `s`, and the camera's intrinsics become
//! `f' = f/s`, `c' = (c − (s − 1)/2)/s` (exactly `Intrinsics::for_image`'s `(c + ½)/s − ½`, the
//! same camera seen with larger pixels). τ, the divergence (1/s) and the command are unchanged
//! by the change of units; FOE, patch positions and the flow are mapped back to input pixels
//! with the same relation ([`Scale`]).
//!
//! The box is the area integral of the larger pixel, computed as repeated 2 × 2 means (for
//! 8-bit sources every partial sum is exact, so that is the `s × s` mean to the bit),
//! in a fixed order with one multiplication by ¼: the same bits on every CPU, so no SIMD tier
//! is involved (the compiler vectorises the loop).
//!
//! # Why
//! The flow's cost grows with the pixels, τ's accuracy does not: the divergence is a first
//! derivative of the flow over patches tens of pixels wide, and LK's error (~0.02 px) is far
//! below what limits τ (rotation, relief, the floor). DIS ultrafast makes the same trade (its
//! finest scale is a quarter of the resolution). Measured in the README ("Flow and pipeline
//! speed", "Rendered sequences").

use super::GreyImage;

/// Smallest side the reduction leaves: a frame is not reduced below 32 px in either direction
/// (the pyramid's coarsest level and the grid need room).
pub const MIN_SIDE: usize = 32;

/// A power-of-two reduction and the coordinate change it implies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Scale {
    /// `s` (1: the frame as it comes).
    pub factor: usize,
}

impl Default for Scale {
    fn default() -> Self {
        Self { factor: 1 }
    }
}

impl Scale {
    /// The factor for a `w×h` frame: the smallest power of two `s` with `⌊w/s⌋·⌊h/s⌋ ≤
    /// max_pixels`, but never below [`MIN_SIDE`] px a side (`max_pixels` 0: always 1).
    pub fn for_image(w: usize, h: usize, max_pixels: usize) -> Self {
        let mut s = 1;
        if max_pixels > 0 {
            while (w / s) * (h / s) > max_pixels && (w / (2 * s)).min(h / (2 * s)) >= MIN_SIDE {
                s *= 2;
            }
        }
        Self { factor: s }
    }

    /// Size of the reduced image.
    pub fn reduced(self, w: usize, h: usize) -> (usize, usize) {
        (w / self.factor, h / self.factor)
    }

    /// Input-pixel coordinate of reduced coordinate `x'` (either axis).
    pub fn to_input(self, x: f64) -> f64 {
        let s = self.factor as f64;
        s * x + (s - 1.0) / 2.0
    }

    /// Reduced coordinate of input-pixel coordinate `x`.
    pub fn to_reduced(self, x: f64) -> f64 {
        let s = self.factor as f64;
        (x - (s - 1.0) / 2.0) / s
    }

    /// A length or displacement in reduced pixels, in input pixels.
    pub fn length_to_input(self, d: f64) -> f64 {
        d * self.factor as f64
    }

    /// `dst` = `src` reduced by this factor (the block means of the module docs, as repeated
    /// 2 × 2 means: exactly the `s × s` mean for 8-bit sources, whose sums are exact);
    /// `dst` and `tmp` keep their allocations when large enough. With factor 1 `dst` is a copy.
    pub fn reduce_into(self, src: &GreyImage, tmp: &mut GreyImage, dst: &mut GreyImage) {
        let s = self.factor.max(1);
        if s == 1 {
            dst.resize(src.width, src.height);
            dst.data.copy_from_slice(&src.data);
            return;
        }
        halve_into(src, dst);
        let mut done = 2;
        while done < s {
            std::mem::swap(tmp, dst);
            halve_into(tmp, dst);
            done *= 2;
        }
    }
}

/// `dst` = the 2 × 2 block means of `src` (`⌊w/2⌋ × ⌊h/2⌋`): per output pixel the two column
/// sums, then their sum, times ¼.
pub fn halve_into(src: &GreyImage, dst: &mut GreyImage) {
    let (w, h) = (src.width / 2, src.height / 2);
    dst.resize(w, h);
    if w == 0 {
        return;
    }
    for (j, out) in dst.data.chunks_exact_mut(w).enumerate() {
        let r0 = &src.row(2 * j)[..2 * w];
        let r1 = &src.row(2 * j + 1)[..2 * w];
        for ((o, a), b) in out
            .iter_mut()
            .zip(r0.chunks_exact(2))
            .zip(r1.chunks_exact(2))
        {
            *o = ((a[0] + b[0]) + (a[1] + b[1])) * 0.25;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factor_is_the_smallest_power_of_two_within_the_bound() {
        let b = 524_288; // the default
        assert_eq!(Scale::for_image(320, 240, b).factor, 1);
        assert_eq!(Scale::for_image(640, 480, b).factor, 1);
        assert_eq!(Scale::for_image(800, 600, b).factor, 1);
        assert_eq!(Scale::for_image(1280, 720, b).factor, 2);
        assert_eq!(Scale::for_image(1920, 1080, b).factor, 2);
        assert_eq!(Scale::for_image(3840, 2160, b).factor, 4);
        let b = 262_144;
        assert_eq!(Scale::for_image(512, 512, b).factor, 1);
        assert_eq!(Scale::for_image(640, 480, b).factor, 2);
        assert_eq!(Scale::for_image(1280, 720, b).factor, 2);
        assert_eq!(Scale::for_image(1920, 1080, b).factor, 4);
        assert_eq!(Scale::for_image(1920, 1080, 0).factor, 1);
        // Never below MIN_SIDE a side, whatever the bound.
        assert_eq!(Scale::for_image(640, 480, 1).factor, 8);
        assert_eq!(Scale::for_image(40, 40, 1).factor, 1);
    }

    #[test]
    fn block_means_and_the_coordinate_change() {
        // A linear ramp I = 3x + 5y + 1: the block mean of a ramp is the ramp at the block's
        // centre, which is where `to_input` puts the reduced pixel.
        let (w, h) = (37, 22);
        let data = (0..w * h)
            .map(|i| (3 * (i % w) + 5 * (i / w) + 1) as f32)
            .collect();
        let img = GreyImage::from_vec(w, h, data).unwrap();
        for s in [1usize, 2, 4, 8] {
            let sc = Scale { factor: s };
            let (mut tmp, mut out) = (GreyImage::default(), GreyImage::default());
            sc.reduce_into(&img, &mut tmp, &mut out);
            assert_eq!((out.width, out.height), (w / s, h / s));
            for j in 0..out.height {
                for i in 0..out.width {
                    let (x, y) = (sc.to_input(i as f64), sc.to_input(j as f64));
                    let want = 3.0 * x + 5.0 * y + 1.0;
                    assert!(
                        (out.get(i, j) as f64 - want).abs() < 1e-3,
                        "s {s} ({i},{j})"
                    );
                    assert!((sc.to_reduced(x) - i as f64).abs() < 1e-12);
                }
            }
        }
        // Reused buffers: a second call at another size is still exact.
        let sc = Scale { factor: 2 };
        let (mut tmp, mut out) = (GreyImage::new(3, 1), GreyImage::new(200, 200));
        sc.reduce_into(&img, &mut tmp, &mut out);
        assert_eq!(out.get(0, 0), (1.0 + 4.0 + 6.0 + 9.0) / 4.0);
        // 8-bit content: the repeated 2 × 2 means are the 4 × 4 block means to the bit.
        let noise = (0..w * h).map(|i| ((i * 7919 + 13) % 256) as f32).collect();
        let img = GreyImage::from_vec(w, h, noise).unwrap();
        let sc = Scale { factor: 4 };
        sc.reduce_into(&img, &mut tmp, &mut out);
        for j in 0..out.height {
            for i in 0..out.width {
                let mut t = 0.0f64;
                for b in 0..4 {
                    for a in 0..4 {
                        t += img.get(4 * i + a, 4 * j + b) as f64;
                    }
                }
                assert_eq!(out.get(i, j) as f64, t / 16.0);
            }
        }
    }
}
