//! Fault injection on the simulator's frame stream: wrappers that turn the clean sequence of
//! rendered frames `(stamp, image, camera_info)` into what a failing camera, driver or
//! transport delivers — before the frames reach the same `Pipeline` the node runs.
//!
//! Each [`Fault`] starts at a stamp `at` (seconds on the frames' clock) and lasts to the end of
//! the run. [`FaultyCamera::apply`] maps one clean frame to zero, one or two delivered frames;
//! [`FaultyCamera::onset`] is the stamp of the first frame the fault actually altered (the
//! reference for "time to zero command"). Randomness (frame drops, noise) comes from a seeded
//! ChaCha8 generator, so a trial is reproducible from its seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::camera::Intrinsics;
use crate::vision::GreyImage;

/// A fault of the camera stream (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// No fault (control trial).
    None,
    /// The camera stops delivering frames.
    Stall { at: f64 },
    /// Each frame is lost with probability `p`.
    Drop { at: f64, p: f64 },
    /// Every frame is delivered twice with the same stamp.
    Duplicate { at: f64 },
    /// Consecutive pairs are delivered swapped (stamps go backwards every other frame).
    Reorder { at: f64 },
    /// Stamps jump by `by` seconds (negative: backwards) from `at` on.
    StampJump { at: f64, by: f64 },
    /// Constant frames of grey `value` (0 = blank/black, 255 = saturated).
    Constant { at: f64, value: f32 },
    /// The lower half of each frame is black.
    HalfBlack { at: f64 },
    /// Exposure jumps by `gain` (intensities multiplied, clipped at 255).
    Exposure { at: f64, gain: f32 },
    /// A lens cap: black with sensor noise (σ = 2 grey levels) and a slow dark gradient.
    LensCap { at: f64 },
    /// A textureless surface fills the view: uniform grey `value` with sensor noise σ = 1.
    Textureless { at: f64, value: f32 },
    /// camera_info reports another size (`width`×`height`) than the images have.
    InfoSize { at: f64, width: u32, height: u32 },
    /// The camera switches resolution: images (and consistent camera_info) are halved.
    HalfResolution { at: f64 },
}

impl Fault {
    /// Stamp from which the fault is active.
    pub fn start(&self) -> f64 {
        match *self {
            Fault::None => f64::INFINITY,
            Fault::Stall { at }
            | Fault::Drop { at, .. }
            | Fault::Duplicate { at }
            | Fault::Reorder { at }
            | Fault::StampJump { at, .. }
            | Fault::Constant { at, .. }
            | Fault::HalfBlack { at }
            | Fault::Exposure { at, .. }
            | Fault::LensCap { at }
            | Fault::Textureless { at, .. }
            | Fault::InfoSize { at, .. }
            | Fault::HalfResolution { at } => at,
        }
    }
}

/// One frame as delivered (owned).
#[derive(Clone, Debug)]
pub struct FaultFrame {
    pub stamp: f64,
    pub image: GreyImage,
    pub intrinsics: Option<Intrinsics>,
}

/// The fault-injecting wrapper around a clean frame stream.
pub struct FaultyCamera {
    fault: Fault,
    rng: ChaCha8Rng,
    held: Option<FaultFrame>,
    onset: Option<f64>,
    delivered: u64,
    dropped: u64,
}

impl FaultyCamera {
    pub fn new(fault: Fault, seed: u64) -> Self {
        Self {
            fault,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xFA17),
            held: None,
            onset: None,
            delivered: 0,
            dropped: 0,
        }
    }

    pub fn fault(&self) -> Fault {
        self.fault
    }

    /// Stamp (clean clock) of the first frame the fault altered, dropped or withheld.
    pub fn onset(&self) -> Option<f64> {
        self.onset
    }

    /// Frames delivered / dropped so far.
    pub fn counts(&self) -> (u64, u64) {
        (self.delivered, self.dropped)
    }

    fn noise(&mut self, sigma: f32) -> f32 {
        // Box–Muller.
        let u1: f32 = self.rng.random::<f32>().max(1e-12);
        let u2: f32 = self.rng.random();
        sigma * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }

    /// Maps one clean frame to the frames delivered for it (possibly none).
    pub fn apply(&mut self, stamp: f64, image: &GreyImage, k: Intrinsics) -> Vec<FaultFrame> {
        let clean = FaultFrame {
            stamp,
            image: image.clone(),
            intrinsics: Some(k),
        };
        if stamp < self.fault.start() {
            self.delivered += 1;
            return vec![clean];
        }
        self.onset.get_or_insert(stamp);
        let mut f = clean;
        let out = match self.fault {
            Fault::None => vec![f],
            Fault::Stall { .. } => vec![],
            Fault::Drop { p, .. } => {
                if self.rng.random::<f64>() < p {
                    vec![]
                } else {
                    vec![f]
                }
            }
            Fault::Duplicate { .. } => vec![f.clone(), f],
            Fault::Reorder { .. } => match self.held.take() {
                None => {
                    self.held = Some(f);
                    vec![]
                }
                Some(prev) => vec![f, prev],
            },
            Fault::StampJump { by, .. } => {
                f.stamp += by;
                vec![f]
            }
            Fault::Constant { value, .. } => {
                f.image.data.iter_mut().for_each(|v| *v = value);
                vec![f]
            }
            Fault::HalfBlack { .. } => {
                let (w, h) = (f.image.width, f.image.height);
                f.image.data[w * (h / 2)..]
                    .iter_mut()
                    .for_each(|v| *v = 0.0);
                vec![f]
            }
            Fault::Exposure { gain, .. } => {
                f.image
                    .data
                    .iter_mut()
                    .for_each(|v| *v = (*v * gain).clamp(0.0, 255.0));
                vec![f]
            }
            Fault::LensCap { .. } => {
                let w = f.image.width.max(1);
                for i in 0..f.image.data.len() {
                    let g = 3.0 * (i % w) as f32 / w as f32;
                    f.image.data[i] = (g + self.noise(2.0)).clamp(0.0, 255.0);
                }
                vec![f]
            }
            Fault::Textureless { value, .. } => {
                for i in 0..f.image.data.len() {
                    f.image.data[i] = (value + self.noise(1.0)).clamp(0.0, 255.0);
                }
                vec![f]
            }
            Fault::InfoSize { width, height, .. } => {
                f.intrinsics = Some(Intrinsics::from_hfov(width, height, 1.0));
                vec![f]
            }
            Fault::HalfResolution { .. } => {
                let (w, h) = (f.image.width / 2, f.image.height / 2);
                let src = &f.image;
                let mut d = GreyImage::new(w, h);
                for y in 0..h {
                    for x in 0..w {
                        d.data[y * w + x] = 0.25
                            * (src.get(2 * x, 2 * y)
                                + src.get(2 * x + 1, 2 * y)
                                + src.get(2 * x, 2 * y + 1)
                                + src.get(2 * x + 1, 2 * y + 1));
                    }
                }
                f.image = d;
                f.intrinsics = Some(k.scaled(0.5));
                vec![f]
            }
        };
        self.delivered += out.len() as u64;
        if out.is_empty() {
            self.dropped += 1;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img() -> GreyImage {
        GreyImage::from_vec(4, 4, (0..16).map(|i| i as f32 * 10.0).collect()).unwrap()
    }

    fn k() -> Intrinsics {
        Intrinsics::from_hfov(4, 4, 1.0)
    }

    #[test]
    fn clean_before_onset_and_stamps_altered_after() {
        let mut c = FaultyCamera::new(Fault::StampJump { at: 1.0, by: 10.0 }, 1);
        assert_eq!(c.apply(0.5, &img(), k())[0].stamp, 0.5);
        assert_eq!(c.onset(), None);
        assert_eq!(c.apply(1.0, &img(), k())[0].stamp, 11.0);
        assert_eq!(c.onset(), Some(1.0));
    }

    #[test]
    fn reorder_swaps_pairs_and_duplicate_doubles() {
        let mut c = FaultyCamera::new(Fault::Reorder { at: 0.0 }, 1);
        assert!(c.apply(0.0, &img(), k()).is_empty());
        let s: Vec<f64> = c.apply(0.1, &img(), k()).iter().map(|f| f.stamp).collect();
        assert_eq!(s, vec![0.1, 0.0]);
        let mut d = FaultyCamera::new(Fault::Duplicate { at: 0.0 }, 1);
        let s: Vec<f64> = d.apply(0.2, &img(), k()).iter().map(|f| f.stamp).collect();
        assert_eq!(s, vec![0.2, 0.2]);
    }

    #[test]
    fn drop_rate_is_about_p() {
        let mut c = FaultyCamera::new(Fault::Drop { at: 0.0, p: 0.3 }, 7);
        let n = 2000;
        for i in 0..n {
            c.apply(i as f64, &img(), k());
        }
        let (_, dropped) = c.counts();
        let rate = dropped as f64 / n as f64;
        assert!((rate - 0.3).abs() < 0.04, "drop rate {rate}");
    }

    #[test]
    fn image_faults_change_pixels_as_documented() {
        let mut c = FaultyCamera::new(Fault::HalfBlack { at: 0.0 }, 1);
        let f = &c.apply(0.0, &img(), k())[0];
        assert!(f.image.data[8..].iter().all(|&v| v == 0.0) && f.image.data[1] == 10.0);
        let mut c = FaultyCamera::new(Fault::Exposure { at: 0.0, gain: 2.0 }, 1);
        let f = &c.apply(0.0, &img(), k())[0];
        assert_eq!(f.image.data[3], 60.0);
        assert_eq!(f.image.data[15], 255.0);
        let mut c = FaultyCamera::new(Fault::HalfResolution { at: 0.0 }, 1);
        let f = &c.apply(0.0, &img(), k())[0];
        assert_eq!((f.image.width, f.image.height), (2, 2));
        assert_eq!(f.image.data[0], 0.25 * (0.0 + 10.0 + 40.0 + 50.0));
        assert_eq!(f.intrinsics.unwrap().width, 2);
    }
}
