//! Randomized closed-loop docking trials: vehicle → rendered camera frame → `Pipeline` →
//! command → vehicle, exactly the path the node takes (`Pipeline::on_frame`).
//!
//! One trial: the robot starts `start_distance` (camera to wall) away, at rest or already
//! moving (a previous controller hands over; the supervisor then starts from the odometry speed
//! when the robot has odometry, else from zero), with a random heading offset, lateral
//! position and drift. Frames come at `fps` with stamp jitter; every frame is rendered from the
//! camera's pose, noise is added, and the pipeline's command is applied to the base after
//! `command_latency`. The trial ends when the supervisor docks or aborts (the base is then
//! simulated on for `settle_time` with a zero command, so braking is included in the stop
//! distance), when the bumper touches the wall (collision), or after `max_time`.
//!
//! The *stop distance* is the distance of the bumper (robot front) to the wall once at rest.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::vehicle::{CameraPose, Vehicle, VehicleConfig};
use crate::camera::Intrinsics;
use crate::control::{DockState, Reason};
use crate::params::Params;
use crate::pipeline::{Frame, FrameImage, Pipeline};
use crate::vision::GreyImage;

/// What renders the camera's view of the world for the simulator.
pub trait WallRenderer {
    /// Renders the view from `pose` into `out` (resized to the intrinsics' size).
    fn render(&mut self, pose: &CameraPose, k: &Intrinsics, out: &mut GreyImage);
}

/// Randomisation and run settings of a batch of trials.
#[derive(Clone, Debug, Serialize)]
pub struct TrialConfig {
    /// Camera-to-wall start distance range (m).
    pub start_distance: (f64, f64),
    /// Probability that a trial starts moving, and the start speed range then (m/s).
    pub moving_probability: f64,
    pub start_speed: (f64, f64),
    /// Heading offset range (± rad) and lateral start range (± m).
    pub heading: f64,
    pub lateral: f64,
    /// Lateral drift range (± fraction of forward speed).
    pub drift: f64,
    /// Gaussian image noise (grey levels, 1σ).
    pub image_noise: f64,
    /// Frame rate (1/s) and stamp jitter (± s, uniform).
    pub fps: f64,
    pub stamp_jitter: f64,
    /// Time from a frame's stamp to its command reaching the base (s).
    pub command_latency: f64,
    pub max_time: f64,
    pub settle_time: f64,
    pub camera: Intrinsics,
    pub vehicle: VehicleConfig,
    /// Record a per-frame profile (for figures and JSON).
    pub record_profile: bool,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            start_distance: (1.5, 3.0),
            moving_probability: 0.5,
            start_speed: (0.1, 0.4),
            heading: 3f64.to_radians(),
            lateral: 0.2,
            drift: 0.03,
            image_noise: 2.0,
            fps: 30.0,
            stamp_jitter: 0.002,
            command_latency: 0.02,
            max_time: 60.0,
            settle_time: 1.0,
            // The paper's Fig. 5 setting: f ≈ 188 px on a 320×240 image (≈ 81° horizontal FOV).
            camera: Intrinsics {
                width: 320,
                height: 240,
                fx: 188.0,
                fy: 188.0,
                cx: 159.5,
                cy: 119.5,
                distortion: crate::camera::Distortion::None,
            },
            vehicle: VehicleConfig::default(),
            record_profile: true,
        }
    }
}

/// How a trial ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Docked,
    Collided,
    Aborted,
    Timeout,
}

/// One frame of a trial.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Sample {
    pub t: f64,
    /// Bumper to wall (m) and camera to wall (m), true.
    pub front_distance: f64,
    pub camera_distance: f64,
    /// True speed (m/s) and command (m/s).
    pub speed: f64,
    pub command: f64,
    pub x: f64,
    pub y: f64,
    /// Selected estimator's divergence (1/s) and τ (s); NaN when invalid.
    pub divergence: f64,
    pub tau: f64,
    /// True τ of the camera (s): camera distance / speed.
    pub tau_true: f64,
    pub standoff_estimate: Option<f64>,
}

/// The result of one trial.
#[derive(Clone, Debug, Serialize)]
pub struct TrialResult {
    pub index: usize,
    pub seed: u64,
    pub outcome: Outcome,
    /// The supervisor's final reason (docked: standoff_reached / stalled; aborted: the cause).
    pub reason: Reason,
    pub start_distance: f64,
    pub start_speed: f64,
    /// Bumper to wall at rest (m); for a collision 0.
    pub stop_distance: f64,
    /// Final distance of the bumper's centre to the wall along the heading (m): what the
    /// stand-off measures (equals `stop_distance` for a fronto-parallel wall and no yaw).
    pub stop_range: f64,
    /// The supervisor's own stand-off estimate when it stopped (m).
    pub stop_estimate: Option<f64>,
    /// From start to the supervisor's stop (s).
    pub time_to_dock: f64,
    pub frames: usize,
    /// Approaching frames by where the τ the law acted on came from (`TauSource::as_str`,
    /// "none" for frames without one: braking, open loop).
    pub tau_sources: std::collections::BTreeMap<&'static str, usize>,
    /// Highest true speed of the base (m/s) and its largest deceleration over one frame
    /// interval (m/s², the stop included).
    pub peak_speed: f64,
    pub peak_decel: f64,
    /// Approaching commands whose value the speed/rate limits (or `min_drive_speed`) changed.
    pub limited_commands: usize,
    pub approaching_commands: usize,
    pub profile: Vec<Sample>,
}

/// Draws the random start of trial `index` and runs it.
pub fn run_trial(
    params: &Params,
    cfg: &TrialConfig,
    index: usize,
    seed: u64,
    renderer: &mut dyn WallRenderer,
) -> anyhow::Result<TrialResult> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d0 = rng.random_range(cfg.start_distance.0..=cfg.start_distance.1);
    let moving = rng.random::<f64>() < cfg.moving_probability;
    let v0 = if moving {
        rng.random_range(cfg.start_speed.0..=cfg.start_speed.1)
    } else {
        0.0
    };
    let yaw0 = rng.random_range(-cfg.heading..=cfg.heading);
    let y0 = rng.random_range(-cfg.lateral..=cfg.lateral);
    let drift = rng.random_range(-cfg.drift..=cfg.drift);
    let mut vcfg = cfg.vehicle.clone();
    vcfg.drift = drift;
    vcfg.front_offset = params.camera_front_offset;
    let vehicle = Vehicle::new(vcfg, d0, y0, yaw0, v0, rng.random());
    run_from(params, cfg, index, seed, vehicle, renderer, &mut rng)
}

/// Per-pixel Gaussian sensor noise, cheaply: a table of 2¹⁶ standard normals drawn once per
/// trial, read per frame from a random start with a random odd stride (so consecutive frames
/// get different, uncorrelated-looking noise) — ~0.2 ms per 320×240 frame instead of ~1.5 ms
/// for Box–Muller per pixel.
struct NoiseTable {
    table: Vec<f32>,
}

impl NoiseTable {
    const N: usize = 1 << 16;

    fn new(rng: &mut ChaCha8Rng) -> Self {
        let mut table = Vec::with_capacity(Self::N);
        while table.len() < Self::N {
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random::<f64>();
            let r = (-2.0 * u1.ln()).sqrt();
            let (sn, cs) = (std::f64::consts::TAU * u2).sin_cos();
            table.push((r * cs) as f32);
            table.push((r * sn) as f32);
        }
        Self { table }
    }

    fn apply(&self, img: &mut GreyImage, sigma: f64, rng: &mut ChaCha8Rng) {
        if sigma <= 0.0 {
            return;
        }
        let s = sigma as f32;
        let mask = Self::N - 1;
        let mut idx = rng.random::<u32>() as usize & mask;
        let stride = (rng.random::<u32>() as usize & mask) | 1;
        for px in img.data.iter_mut() {
            *px = (*px + s * self.table[idx]).clamp(0.0, 255.0);
            idx = (idx + stride) & mask;
        }
    }
}

/// Highest speed and deceleration of the base over a trial.
struct Peaks {
    speed: f64,
    decel: f64,
}

impl Peaks {
    /// After an interval of `dt` s that began at speed `before` (a collision's stop at the
    /// wall is not a deceleration of the drive).
    fn note(&mut self, vehicle: &Vehicle, before: f64, dt: f64) {
        self.speed = self.speed.max(vehicle.speed.abs());
        if dt > 0.0 && !vehicle.collided {
            self.decel = self.decel.max((before.abs() - vehicle.speed.abs()) / dt);
        }
    }
}

/// Runs one trial from a given vehicle state.
pub fn run_from(
    params: &Params,
    cfg: &TrialConfig,
    index: usize,
    seed: u64,
    mut vehicle: Vehicle,
    renderer: &mut dyn WallRenderer,
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<TrialResult> {
    let mut pipeline = Pipeline::new(params.clone())?;
    let start_distance = vehicle.camera_distance();
    let start_speed = vehicle.speed;
    let k = cfg.camera;
    let mut img = GreyImage::new(k.width as usize, k.height as usize);
    let noise = NoiseTable::new(rng);
    let dt_nominal = 1.0 / cfg.fps;
    let t_base = 1000.0; // stamps start away from 0 (a real clock)
    let mut stamp = t_base;
    let mut cmd = start_speed; // the previous controller's command before start
    let mut profile = Vec::new();
    let mut frames = 0usize;
    let mut tau_sources = std::collections::BTreeMap::new();
    let mut started = false;
    let mut t_start = stamp;
    let mut stop_estimate = None;
    let final_reason: Reason;
    let mut outcome = Outcome::Timeout;
    let mut time_to_dock = f64::NAN;
    let mut peaks = Peaks {
        speed: vehicle.speed.abs(),
        decel: 0.0,
    };
    let mut limited_commands = 0usize;
    let mut approaching_commands = 0usize;
    loop {
        // 1. The frame.
        renderer.render(&vehicle.camera_pose(), &k, &mut img);
        noise.apply(&mut img, cfg.image_noise, rng);
        let odo = vehicle.odometry();
        let frame = Frame {
            stamp,
            image: FrameImage::Grey(&img),
            intrinsics: Some(k),
            measured_speed: odo,
        };
        let _ = pipeline.on_tick(stamp);
        let out = pipeline.on_frame(&frame);
        frames += 1;
        // Hand over after the first frame (so the estimator has a previous frame).
        let command = if !started {
            started = true;
            t_start = stamp;
            let c = pipeline.start(stamp);
            if c.state == DockState::Approaching {
                c
            } else {
                out.command
            }
        } else {
            out.command
        };
        let prev_cmd = cmd;
        cmd = command.speed;
        if command.state == DockState::Approaching {
            let src = match command.tau_source.as_str() {
                "" => "none",
                s => s,
            };
            *tau_sources.entry(src).or_insert(0) += 1;
            approaching_commands += 1;
            limited_commands += command.limited as usize;
        }
        if cfg.record_profile {
            let (divergence, tau) = match &out.estimate {
                Some(e) if e.is_valid() => (e.divergence(), e.tau()),
                _ => (f64::NAN, f64::NAN),
            };
            let pose = vehicle.camera_pose();
            profile.push(Sample {
                t: stamp - t_start,
                front_distance: vehicle.front_distance(),
                camera_distance: vehicle.camera_distance(),
                speed: vehicle.speed,
                command: cmd,
                x: pose.position.x,
                y: pose.position.y,
                divergence,
                tau,
                tau_true: if vehicle.speed > 1e-9 {
                    vehicle.camera_distance() / vehicle.speed
                } else {
                    f64::INFINITY
                },
                standoff_estimate: command.standoff_estimate,
            });
        }
        match command.state {
            DockState::Docked | DockState::Aborted => {
                outcome = if command.state == DockState::Docked {
                    Outcome::Docked
                } else {
                    Outcome::Aborted
                };
                final_reason = command.reason;
                stop_estimate = command.standoff_estimate;
                time_to_dock = stamp - t_start;
                // Latency, then the zero command; let the base come to rest.
                let before = vehicle.speed;
                vehicle.step(prev_cmd, cfg.command_latency);
                let n = (cfg.settle_time / dt_nominal).ceil() as usize;
                for i in 0..n {
                    let b = if i == 0 { before } else { vehicle.speed };
                    vehicle.step(0.0, dt_nominal);
                    let dt = dt_nominal + if i == 0 { cfg.command_latency } else { 0.0 };
                    peaks.note(&vehicle, b, dt);
                }
                if vehicle.collided {
                    outcome = Outcome::Collided;
                }
                break;
            }
            _ => {}
        }
        // 2. The interval to the next frame: the old command until the new one arrives.
        let jitter = if cfg.stamp_jitter > 0.0 {
            rng.random_range(-cfg.stamp_jitter..=cfg.stamp_jitter)
        } else {
            0.0
        };
        let dt = (dt_nominal + jitter).max(1e-3);
        let lat = cfg.command_latency.clamp(0.0, dt);
        let before = vehicle.speed;
        if lat > 0.0 {
            vehicle.step(prev_cmd, lat);
        }
        vehicle.step(cmd, dt - lat);
        peaks.note(&vehicle, before, dt);
        stamp += dt;
        if vehicle.collided {
            outcome = Outcome::Collided;
            final_reason = pipeline.last_command().reason;
            time_to_dock = stamp - t_start;
            break;
        }
        if stamp - t_start > cfg.max_time {
            final_reason = pipeline.last_command().reason;
            break;
        }
    }
    let stop_distance = if vehicle.collided {
        0.0
    } else {
        vehicle.front_distance()
    };
    let stop_range = if vehicle.collided {
        0.0
    } else {
        vehicle.front_range()
    };
    Ok(TrialResult {
        index,
        seed,
        outcome,
        reason: final_reason,
        start_distance,
        start_speed,
        stop_distance,
        stop_range,
        stop_estimate,
        time_to_dock,
        frames,
        tau_sources,
        peak_speed: peaks.speed,
        peak_decel: peaks.decel,
        limited_commands,
        approaching_commands,
        profile,
    })
}

/// Mean, spread and extremes of a list.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Stats {
    pub n: usize,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl Stats {
    pub fn of(xs: &[f64]) -> Self {
        let n = xs.len();
        if n == 0 {
            return Self {
                n: 0,
                mean: f64::NAN,
                std: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
            };
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        Self {
            n,
            mean,
            std: var.sqrt(),
            // NaN-propagating: a NaN sample must show in the reported range.
            min: crate::stats::min_or_nan(xs.iter().copied()),
            max: crate::stats::max_or_nan(xs.iter().copied()),
        }
    }
}

/// The batch summary (`flow_docking simulate --json`).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub estimator: String,
    pub trials: usize,
    pub docked: usize,
    pub collisions: usize,
    pub aborted: usize,
    pub timeouts: usize,
    /// Abort reasons and counts.
    pub abort_reasons: std::collections::BTreeMap<String, usize>,
    /// Dock reasons (standoff_reached / stalled) and counts.
    pub dock_reasons: std::collections::BTreeMap<String, usize>,
    pub standoff_requested_m: f64,
    /// Over docked trials.
    pub stop_distance_m: Stats,
    /// |stop − requested| over docked trials.
    pub stop_error_m: Stats,
    pub within_1cm: usize,
    /// Stop range (bumper centre along the heading) over docked trials, and how many are
    /// within ±1 cm of the stand-off.
    pub stop_range_m: Stats,
    pub within_1cm_range: usize,
    pub time_to_dock_s: Stats,
    /// Signed stop error of the range (bumper centre along the heading − stand-off) over
    /// docked trials: what the stand-off rule controls.
    pub stop_range_error_m: Stats,
    /// Highest true speed (m/s) and deceleration (m/s²) of each trial, over all trials.
    pub peak_speed_mps: Stats,
    pub peak_decel_mps2: Stats,
    /// Approaching commands of all trials, and those the limits (or min_drive_speed) changed.
    pub approaching_commands: usize,
    pub limited_commands: usize,
    /// Approaching frames of all trials by the source of the τ the law acted on.
    pub tau_sources: std::collections::BTreeMap<String, usize>,
    pub wall_time_s: f64,
    pub per_trial: Vec<TrialBrief>,
}

/// One line of the per-trial list.
#[derive(Clone, Debug, Serialize)]
pub struct TrialBrief {
    pub index: usize,
    pub seed: u64,
    pub outcome: Outcome,
    pub reason: Reason,
    pub start_distance_m: f64,
    pub start_speed_mps: f64,
    pub stop_distance_m: f64,
    pub stop_range_m: f64,
    pub stop_estimate_m: Option<f64>,
    pub time_to_dock_s: f64,
    pub frames: usize,
    /// Velocity–distance profile: [front distance (m), true speed (m/s)] every frame.
    pub profile: Vec<[f64; 2]>,
}

impl Summary {
    pub fn of(params: &Params, results: &[TrialResult], wall_time_s: f64) -> Self {
        let mut abort_reasons = std::collections::BTreeMap::new();
        let mut dock_reasons = std::collections::BTreeMap::new();
        let mut stops = Vec::new();
        let mut errs = Vec::new();
        let mut ranges = Vec::new();
        let mut times = Vec::new();
        for r in results {
            match r.outcome {
                Outcome::Aborted => {
                    *abort_reasons
                        .entry(r.reason.as_str().to_string())
                        .or_insert(0) += 1
                }
                Outcome::Docked => {
                    *dock_reasons
                        .entry(r.reason.as_str().to_string())
                        .or_insert(0) += 1;
                    stops.push(r.stop_distance);
                    ranges.push(r.stop_range);
                    errs.push((r.stop_distance - params.standoff_distance).abs());
                    times.push(r.time_to_dock);
                }
                _ => {}
            }
        }
        let count = |o: Outcome| results.iter().filter(|r| r.outcome == o).count();
        let mut tau_sources = std::collections::BTreeMap::new();
        for r in results {
            for (k, n) in &r.tau_sources {
                *tau_sources.entry(k.to_string()).or_insert(0) += n;
            }
        }
        Self {
            tau_sources,
            estimator: params.estimator.clone(),
            trials: results.len(),
            docked: count(Outcome::Docked),
            collisions: count(Outcome::Collided),
            aborted: count(Outcome::Aborted),
            timeouts: count(Outcome::Timeout),
            abort_reasons,
            dock_reasons,
            standoff_requested_m: params.standoff_distance,
            stop_distance_m: Stats::of(&stops),
            within_1cm: errs.iter().filter(|e| **e <= 0.01).count(),
            stop_error_m: Stats::of(&errs),
            within_1cm_range: ranges
                .iter()
                .filter(|z| (**z - params.standoff_distance).abs() <= 0.01)
                .count(),
            stop_range_m: Stats::of(&ranges),
            time_to_dock_s: Stats::of(&times),
            stop_range_error_m: Stats::of(
                &ranges
                    .iter()
                    .map(|z| z - params.standoff_distance)
                    .collect::<Vec<_>>(),
            ),
            peak_speed_mps: Stats::of(&results.iter().map(|r| r.peak_speed).collect::<Vec<_>>()),
            peak_decel_mps2: Stats::of(&results.iter().map(|r| r.peak_decel).collect::<Vec<_>>()),
            approaching_commands: results.iter().map(|r| r.approaching_commands).sum(),
            limited_commands: results.iter().map(|r| r.limited_commands).sum(),
            wall_time_s,
            per_trial: results
                .iter()
                .map(|r| TrialBrief {
                    index: r.index,
                    seed: r.seed,
                    outcome: r.outcome,
                    reason: r.reason,
                    start_distance_m: r.start_distance,
                    start_speed_mps: r.start_speed,
                    stop_distance_m: r.stop_distance,
                    stop_range_m: r.stop_range,
                    stop_estimate_m: r.stop_estimate,
                    time_to_dock_s: r.time_to_dock,
                    frames: r.frames,
                    profile: r
                        .profile
                        .iter()
                        .map(|s| [round6(s.front_distance), round6(s.speed)])
                        .collect(),
                })
                .collect(),
        }
    }
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// Seed of trial `i` of a batch with seed `seed` (SplitMix64 step: independent streams).
pub fn trial_seed(seed: u64, i: usize) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(i as u64 + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
