//! The one path every frame takes — live node, bag replay and simulator alike.
//!
//! ```text
//! producer (ros/, bag/, sim/) ──Frame──▶ Pipeline::on_frame ──▶ Output { estimate, command }
//!                                         decode → Estimator → Supervisor
//! ```
//! The pipeline never panics on bad input: an undecodable image, missing or inconsistent
//! intrinsics or a bad stamp produce a warning and a safe command (zero velocity while moving,
//! via the supervisor's reason codes).

use crate::camera::Intrinsics;
use crate::control::{Command, DockState, Reason, Supervisor};
use crate::estimator::{Estimate, Estimator};
use crate::params::{ParamError, Params};
use crate::vision::GreyImage;
use crate::vision::decode;

pub mod config;

/// The image of a frame, raw as a sensor_msgs/Image carries it, or already grey.
#[derive(Clone, Copy, Debug)]
pub enum FrameImage<'a> {
    Raw {
        width: u32,
        height: u32,
        encoding: &'a str,
        is_bigendian: bool,
        step: u32,
        data: &'a [u8],
    },
    /// A sensor_msgs/CompressedImage's `format` and bytes (PNG or JPEG), decompressed by
    /// [`decode::decompress`]'s one rule.
    Compressed {
        format: &'a str,
        data: &'a [u8],
    },
    Grey(&'a GreyImage),
}

/// One camera frame as every producer hands it to the pipeline.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    /// Header stamp (s): the only time base for Δt.
    pub stamp: f64,
    pub image: FrameImage<'a>,
    /// From camera_info; `None`: the parameters' fallback is used (with a warning).
    pub intrinsics: Option<Intrinsics>,
    /// Measured forward speed (odometry, m/s), when available.
    pub measured_speed: Option<f64>,
}

/// What the pipeline says about one frame.
#[derive(Clone, Debug)]
pub struct Output {
    /// `None` when the frame could not be used at all (decode error, no intrinsics).
    pub estimate: Option<Estimate>,
    pub command: Command,
    /// A human-readable warning about this frame (also logged, rate-limited by the caller).
    pub warning: Option<String>,
    /// Decode + estimation + control time (ms).
    pub process_ms: f64,
}

/// Estimator + supervisor, fed frame by frame.
pub struct Pipeline {
    params: Params,
    /// `lk.kernel` of `params`, parsed once (the decoder's SIMD tier).
    kernel: crate::vision::simd::Kernel,
    estimator: Estimator,
    supervisor: Supervisor,
    grey: GreyImage,
    warned_fallback: bool,
}

impl Pipeline {
    pub fn new(params: Params) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Self {
            estimator: Estimator::new(config::estimator(&params)),
            supervisor: Supervisor::new(config::supervisor(&params)),
            kernel: config::kernel(&params),
            params,
            grey: GreyImage::default(),
            warned_fallback: false,
        })
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Replaces the parameters (validated first; on error nothing changes). Applied from the
    /// next frame.
    pub fn set_params(&mut self, p: Params) -> Result<(), ParamError> {
        p.validate()?;
        self.estimator.set_config(config::estimator(&p));
        self.supervisor.set_config(config::supervisor(&p));
        self.kernel = config::kernel(&p);
        self.params = p;
        Ok(())
    }

    pub fn state(&self) -> DockState {
        self.supervisor.state()
    }

    /// See [`Supervisor::acquiring`].
    pub fn acquiring(&self) -> bool {
        self.supervisor.acquiring()
    }

    /// The supervisor's stand-off estimate of the robot's front (m), when observable.
    pub fn standoff_estimate(&self) -> Option<f64> {
        self.supervisor.standoff_estimate()
    }

    pub fn start(&mut self, now: f64) -> Command {
        self.supervisor.start(now)
    }

    pub fn stop(&mut self, now: f64) -> Command {
        self.supervisor.stop(now)
    }

    /// Watchdog between frames: `Some(zero)` once the camera is stale while approaching.
    pub fn on_tick(&mut self, now: f64) -> Option<Command> {
        self.supervisor.on_tick(now)
    }

    /// The producer's odometry went stale (no message for `watchdog_timeout` with
    /// `use_odometry`): the last measured speed is forgotten (a later `start` begins from rest,
    /// not from a speed the robot may no longer have) and an approach aborts with zero velocity
    /// (`StaleOdometry`). Returns the abort command, `None` when not approaching.
    pub fn odometry_lost(&mut self, now: f64) -> Option<Command> {
        self.supervisor.forget_measured_speed();
        (self.supervisor.state() == DockState::Approaching)
            .then(|| self.supervisor.fault(now, Reason::StaleOdometry))
    }

    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }

    pub fn last_command(&self) -> Command {
        self.supervisor.last_command()
    }

    /// Intrinsics from the parameters (camera.* fallback) for an image of the given size.
    pub fn fallback_intrinsics(&self, width: u32, height: u32) -> Intrinsics {
        let p = &self.params;
        let base = Intrinsics::from_hfov(width, height, p.camera_hfov.to_radians());
        let fx = if p.camera_fx > 0.0 {
            p.camera_fx
        } else {
            base.fx
        };
        let fy = if p.camera_fy > 0.0 { p.camera_fy } else { fx };
        Intrinsics {
            width,
            height,
            fx,
            fy,
            cx: if p.camera_cx >= 0.0 {
                p.camera_cx
            } else {
                base.cx
            },
            cy: if p.camera_cy >= 0.0 {
                p.camera_cy
            } else {
                base.cy
            },
            distortion: crate::camera::Distortion::None,
        }
    }

    /// Processes one frame (never panics).
    pub fn on_frame(&mut self, frame: &Frame) -> Output {
        let t0 = std::time::Instant::now();
        let mut warning = None;
        if !frame.stamp.is_finite() {
            let command = self
                .supervisor
                .on_frame_error(self.last_command().stamp, Reason::BadStamp);
            return Output {
                estimate: None,
                command,
                warning: Some(format!("non-finite stamp {}", frame.stamp)),
                process_ms: 0.0,
            };
        }
        // 1. Image → grey.
        let kernel = self.kernel;
        let decoded = match frame.image {
            FrameImage::Grey(_) => Ok(()),
            FrameImage::Raw {
                width,
                height,
                encoding,
                is_bigendian,
                step,
                data,
            } => decode::decode_into_for(
                kernel,
                width,
                height,
                encoding,
                is_bigendian,
                step,
                data,
                &mut self.grey,
            ),
            FrameImage::Compressed { format, data } => {
                decode::decode_compressed_into(kernel, format, data, &mut self.grey)
            }
        };
        if let Err(e) = decoded {
            let command = self
                .supervisor
                .on_frame_error(frame.stamp, Reason::BadImage);
            return Output {
                estimate: None,
                command,
                warning: Some(format!("image rejected: {e}")),
                process_ms: ms(t0),
            };
        }
        let grey: &GreyImage = match frame.image {
            FrameImage::Grey(g) => g,
            _ => &self.grey,
        };
        if grey.width < 8 || grey.height < 8 || grey.data.len() != grey.width * grey.height {
            let command = self
                .supervisor
                .on_frame_error(frame.stamp, Reason::BadImage);
            return Output {
                estimate: None,
                command,
                warning: Some(format!(
                    "image {}x{} too small or inconsistent",
                    grey.width, grey.height
                )),
                process_ms: ms(t0),
            };
        }
        // 2. Intrinsics: camera_info, rescaled when it describes another resolution of the same
        //    camera; else the parameters' fallback.
        let (w, h) = (grey.width as u32, grey.height as u32);
        let k = match frame.intrinsics {
            Some(k) if k.validate().is_ok() => match k.for_image(w, h) {
                Some(r) => {
                    if (k.width, k.height) != (w, h) {
                        warning = Some(format!(
                            "camera_info is {}x{}, image {w}x{h}: intrinsics rescaled",
                            k.width, k.height
                        ));
                    }
                    r
                }
                None => {
                    let command = self
                        .supervisor
                        .on_frame_error(frame.stamp, Reason::NoCameraInfo);
                    return Output {
                        estimate: None,
                        command,
                        warning: Some(format!(
                            "camera_info is {}x{} but the image is {w}x{h} (different aspect)",
                            k.width, k.height
                        )),
                        process_ms: ms(t0),
                    };
                }
            },
            other => {
                if let Some(bad) = other {
                    warning = Some(format!(
                        "camera_info unusable ({:?}); using camera.* parameters",
                        bad.validate().err()
                    ));
                } else if !self.warned_fallback {
                    warning = Some(
                        "no camera_info: using the camera.* parameters' fallback intrinsics".into(),
                    );
                }
                self.warned_fallback = true;
                self.fallback_intrinsics(w, h)
            }
        };
        // 3. Estimate and control.
        let grey_ref: &GreyImage = match frame.image {
            FrameImage::Grey(g) => g,
            FrameImage::Raw { .. } | FrameImage::Compressed { .. } => &self.grey,
        };
        let mut estimate = self.estimator.process(frame.stamp, grey_ref, &k);
        let speed = frame.measured_speed.filter(|v| v.is_finite());
        let command = self.supervisor.on_estimate(&estimate, speed);
        let process_ms = ms(t0);
        estimate.process_ms = process_ms;
        Output {
            estimate: Some(estimate),
            command,
            warning,
            process_ms,
        }
    }
}

fn ms(t0: std::time::Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(stamp: f64, g: &GreyImage, speed: Option<f64>) -> Frame<'_> {
        Frame {
            stamp,
            image: FrameImage::Grey(g),
            intrinsics: Some(Intrinsics::from_hfov(64, 48, 60f64.to_radians())),
            measured_speed: speed,
        }
    }

    #[test]
    fn stale_odometry_aborts_and_forgets_the_measured_speed() {
        let data = (0..64 * 48)
            .map(|i| ((i * 37 % 251) as f32).min(255.0))
            .collect();
        let g = GreyImage::from_vec(64, 48, data).unwrap();
        let mut p = Pipeline::new(Params::default()).unwrap();
        // Idle: odometry says the robot rolls at 0.3 m/s; a start hands over from that speed.
        p.on_frame(&frame(1.0, &g, Some(0.3)));
        assert_eq!(p.odometry_lost(1.01), None, "idle: nothing to abort");
        // The speed was forgotten: a start now begins from rest.
        let c = p.start(1.02);
        assert_eq!((c.state, c.speed), (DockState::Approaching, 0.0));
        // Fresh odometry again, then a start hands over from it.
        p.stop(1.03);
        p.on_frame(&frame(1.04, &g, Some(0.3)));
        let c = p.start(1.05);
        assert_eq!((c.state, c.speed), (DockState::Approaching, 0.3));
        // Odometry stale while approaching: abort, exactly zero, with the reason.
        let c = p.odometry_lost(1.2).expect("abort while approaching");
        assert_eq!(
            (c.state, c.speed, c.reason),
            (DockState::Aborted, 0.0, Reason::StaleOdometry)
        );
        assert_eq!(p.state(), DockState::Aborted);
        assert_eq!(Reason::StaleOdometry.as_str(), "stale_odometry");
    }
}
