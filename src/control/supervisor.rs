//! The safety supervisor around the eq. 30 law: docking states, the stand-off stop and every
//! reason to command zero.
//!
//! # States
//! `idle → approaching → docked | aborted`; [`Supervisor::start`] enters `approaching` from
//! any state, [`Supervisor::stop`] returns to `idle` from any state. Outside `approaching` every
//! command is exactly `0.0`. Every command carries a [`Reason`].
//!
//! # While approaching, per estimate (in this order)
//! 1. **Stamps**: a non-finite stamp aborts (`NonFinite`); a stamp not after the previous
//!    frame's (backwards or duplicate) or more than `watchdog_timeout` after it (a jump) aborts
//!    (`BadStamp`). Δt of eq. 30 is the difference of the frames' stamps (the estimator's own
//!    `dt` is used only for the first frame after `start`).
//! 2. **Non-finite values** abort immediately (`NonFinite`): a non-finite measured speed, an
//!    estimate whose verdict is `NonFinite`, or a "valid" estimate with a non-finite D or Δt.
//! 3. **What the frame measured** ([`Supervisor::measurement`]). An estimate is
//!    *informative* when its divergence's standard error (from the patch fits and their
//!    scatter, `Estimate::divergence_se*`) is at most `max_divergence_error`·D_ref: flow that
//!    is pure sensor noise (lens cap, a textureless view) has a standard error 10–100× that of
//!    a textured view, and its "divergence" is noise however valid the FOE looks. The frame
//!    then gives (a) the selected estimator's D; or (b) when the FOE estimator lost its FOE,
//!    the image-centre estimate, if informative (reason `centre_fallback`: the law acts on it;
//!    a robot far away and slow, or at rest, has too little flow for the sign count but a
//!    perfectly good centre divergence); or (c) nothing: no frame pair yet, or uninformative.
//! 4. **Acquisition**: from `start` until the first usable estimate of the selected estimator
//!    while the robot moves at ≥ `min_speed`. A robot at rest produces no flow, so no FOE:
//!    expected, not a fault; the law runs on the centre estimate (≈ 0 at rest: a gentle
//!    acceleration k·D_ref within `max_accel`), or open loop before the first pair (reason
//!    `started`). No usable estimate while moving within `acquire_timeout` → abort (`FoeLost`
//!    or `InvalidEstimate`).
//! 5. **FOE lost** (after acquisition; FOE estimator selected and the frame's FOE not valid):
//!    counted; at `foe_lost_frames` consecutive frames → abort (`FoeLost`), whatever the centre
//!    fallback measured meanwhile. At rest (armed, command below `min_speed`) a lost FOE is the
//!    stall fallback (9).
//!    **Nothing measured** (c): within `dead_reckoning_distance` beyond the stand-off (observer
//!    armed) and with the view not gone dark (grey-level contrast ≥ `blind_contrast_ratio` ×
//!    its running value), the law acts on the observer's prediction D = 2·v/Ẑ (reason
//!    `dead_reckoning`; close to a surface its texture is magnified and flow drowns in noise:
//!    measured on the simulator's wall, the τ scatter grows from 3 % at 0.5 m to > 50 % at
//!    0.15 m). Otherwise the frame is invalid: the robot brakes at `max_decel` at once, and
//!    after `max_invalid_frames` such frames in a row the approach aborts (`FoeLost` if the FOE
//!    was lost, else `InvalidEstimate`); frame errors passed to
//!    [`Supervisor::on_frame_error`] count the same way and command exactly zero.
//! 6. **Receding**: D < 0 while the speed acting over the interval is ≥ `min_speed`, for
//!    `receding_frames` consecutive frames → abort (`ImplausibleTau`): the image contracts
//!    although the robot drives toward the surface.
//! 7. **Law** (eq. 30, [`Law::step`]) with the speed and rate limits.
//! 8. **Stand-off observer and stop** (below). A τ measurement outside
//!    `[Ẑ/tau_jump_ratio, Ẑ·tau_jump_ratio]` of the observer's prediction is a jump; at
//!    `implausible_frames` consecutive jumps → abort (`ImplausibleTau`).
//! 9. **Stall fallback**: once the commanded speed has reached `min_speed` ("armed"), the law
//!    holding below `min_speed` for `stall_frames` frames (or the FOE lost at rest) ends the
//!    approach as docked (`Stalled`) when the observer's stand-off estimate is unknown or within
//!    `stall_resume_margin` of the stand-off: so close to the wall that the law has braked
//!    below the speed floor, τ·v can no longer be resolved (flow per frame → 0) — this is also
//!    the paper's own termination (motors stall) and the one used with `standoff_distance = 0`.
//!    Farther out (a few noisy divergences can brake the law to zero well short of the
//!    stand-off) the approach restarts from rest as in acquisition (reason `reacquiring`).
//!
//! The image watchdog ([`Supervisor::on_tick`]) aborts (`StaleImage`) when no frame (estimate
//! or frame error) has arrived for `watchdog_timeout` since the last one (or since `start`).
//! `now` must be on the clock of the frames' stamps.
//!
//! # Stand-off stop (beyond the paper)
//! τ = Z/v and the speed v over the frame interval is known (the mean of the last two odometry
//! speeds when given, else the mean over the interval of a first-order-lag model of the base,
//! time constant `base_lag`, driven by the commands), so Z = τ·v is observable. Without
//! odometry a frame is used only when the base is near steady state (command within 20 % of
//! the modelled speed), so a wrong `base_lag` costs little; while accelerating from rest it is
//! not (nor needed: the wall is far). For a fronto-parallel
//! wall the divergence of the displacement field between frames t−1 and t, per second, is
//! exactly `2·v/Z_t`, so `τ_t·v` is the camera's distance at the *current* frame.
//! Single-frame τ is noisy (and the paper used it unfiltered for the law, as we do), so the
//! stand-off uses a small robust observer: with the odometer `s_t = Σ v·Δt` since `start`,
//! every measurement is a position of the wall `W_t = τ_t·v_t + s_t`, a constant for a static
//! wall; `Ŵ` = robust weighted mean (outliers beyond 2.5 robust σ of the weighted median are
//! dropped) of the last `standoff_window` accepted values, with inverse-variance weights
//! `1/(Ẑ_t·r_t)²`, Ẑ_t the prediction at the time and r_t = se(D)/D̂ the relative τ error
//! about the divergence D̂ the prediction implies (floored at 1 %; not about the measured D,
//! which would favour overestimated divergences); a measurement is accepted only when both
//! se(D)/D̂ and se(D)/D are within `standoff_max_rel_error`; there is no estimate until
//! [`MIN_OBSERVER_MEASUREMENTS`] have been accepted (no single frame decides where the wall
//! is: in a harsh rendered trial one early τ just under the gate, 0.95 m for 2.5 m, was the
//! only accepted one, and its prediction stopped the robot 1.8 m from the wall); and
//! `Ẑ_t = Ŵ − s_t`: no lag
//! bias, robust to outliers, and with a long window (1.5 s by default) little of the
//! first-passage bias a noisy estimate has when it is compared with a threshold every frame
//! (it would fire on the first low fluctuation, i.e. early). The distance of the robot's front
//! is `Ẑ_t − camera_front_offset`.
//!
//! Latency: the command issued now acts until the next frame, and a zero command takes about
//! `stop_latency` to stop the base. Stopping now ends near `Z_f − v·stop_latency`; waiting one
//! more frame ends `v_next·Δt` closer. The supervisor stops at the first frame where stopping
//! now lands within half a frame's travel of the stand-off:
//! `Ẑ_front − v·stop_latency ≤ standoff_distance + v_next·Δt/2`.

use std::cell::RefCell;
use std::collections::VecDeque;

use super::command::{Command, DockState, Reason, TauSource};
use super::law::Law;
use crate::estimator::types::{Estimate, EstimatorKind, Validity};

/// What the supervisor reads of the parameter table (built by `pipeline::config::supervisor`;
/// each field is the parameter of the same name, documented in the table).
#[derive(Clone, Debug, PartialEq)]
pub struct SupervisorConfig {
    /// The control law of eq. 30 with its limits.
    pub law: Law,
    /// Why these parameters cannot drive an approach (the table does not validate, or
    /// `gain`/`max_speed` are not positive); `None` when usable.
    pub unusable: Option<String>,
    pub min_speed: f64,
    pub standoff_distance: f64,
    pub watchdog_timeout: f64,
    pub max_speed: f64,
    pub max_invalid_frames: i64,
    pub acquire_timeout: f64,
    pub standoff_window: i64,
    pub tau_jump_ratio: f64,
    pub stop_latency: f64,
    pub standoff_max_rel_error: f64,
    pub stall_resume_margin: f64,
    pub stall_frames: i64,
    pub receding_frames: i64,
    pub max_divergence_error: f64,
    pub implausible_frames: i64,
    pub foe_lost_frames: i64,
    pub divergence_ref: f64,
    pub dead_reckoning_distance: f64,
    pub camera_front_offset: f64,
    pub blind_contrast_ratio: f64,
    pub base_lag: f64,
    pub allow_reverse: bool,
}

/// Floor of a measurement's relative τ error in the observer's weights (no single frame is
/// trusted beyond 1 %).
const MIN_REL_ERROR: f64 = 0.01;
/// Accepted measurements before the stand-off observer gives a distance.
pub const MIN_OBSERVER_MEASUREMENTS: usize = 3;
/// Relative τ error assumed for an estimate that reports none (NaN standard error).
const DEFAULT_REL_ERROR: f64 = 0.05;

/// What one frame's estimate offers the law (see [`Supervisor::measurement`]).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Measurement {
    /// A divergence precise enough (`se`: its standard error, NaN when the estimate reports
    /// none) from estimator `source`: the selected one, or (`fallback`) the next one in the
    /// fallback order when the selected one lost its estimate (field → foe → centre).
    Measured {
        d: f64,
        tau: f64,
        se: f64,
        source: EstimatorKind,
        fallback: bool,
    },
    /// No frame pair yet (first frame, a gap): nothing could be measured.
    NotYet,
    /// The image carried no usable divergence: too few vectors, none in the patches, or a
    /// standard error above `max_divergence_error`·D_ref (noise-only flow: lens cap,
    /// textureless view).
    Uninformative,
}

/// Distance observer for the stand-off stop (see the module docs).
#[derive(Clone, Debug, Default)]
struct StandoffObserver {
    /// Distance travelled since start (m).
    odometer: f64,
    /// Recent wall positions W = Z + s (m) with their weights 1/Z².
    walls: VecDeque<(f64, f64)>,
    window: usize,
    /// Scratch of [`Self::z`]'s weighted medians (kept so that a frame allocates nothing).
    scratch: RefCell<(Vec<(f64, f64)>, Vec<(f64, f64)>)>,
}

impl StandoffObserver {
    fn new(window: usize) -> Self {
        Self {
            odometer: 0.0,
            walls: VecDeque::with_capacity(window.max(1)),
            window: window.max(1),
            scratch: RefCell::new((
                Vec::with_capacity(window.max(1)),
                Vec::with_capacity(window.max(1)),
            )),
        }
    }

    fn advance(&mut self, distance: f64) {
        self.odometer += distance;
    }

    /// Estimated camera distance now: a robust weighted mean of the wall positions (weighted
    /// median, then the weighted mean of the values within 2.5 robust σ of it, σ = 1.4826 ×
    /// the weighted median absolute deviation), minus the odometer.
    fn z(&self) -> Option<f64> {
        if self.walls.len() < MIN_OBSERVER_MEASUREMENTS.min(self.window) {
            return None;
        }
        let mut scratch = self.scratch.borrow_mut();
        let (w, dev) = &mut *scratch;
        w.clear();
        w.extend(self.walls.iter().copied());
        let med = weighted_median(w);
        dev.clear();
        dev.extend(w.iter().map(|&(x, wt)| ((x - med).abs(), wt)));
        let sigma = 1.4826 * weighted_median(dev);
        let gate = 2.5 * sigma;
        let (mut sw, mut sx) = (0.0, 0.0);
        for &(x, wt) in w.iter() {
            if (x - med).abs() <= gate {
                sw += wt;
                sx += wt * x;
            }
        }
        let wall = if sw > 0.0 { sx / sw } else { med };
        Some(wall - self.odometer)
    }

    /// Adds a measurement with the relative standard error `rel` of its τ; its weight is the
    /// inverse variance 1/(Ẑ·rel)², with Ẑ = `z_pred` the *prediction* ([`Self::z`] before
    /// this measurement; not the measurement, which would hand a low outlier a large weight)
    /// and `rel` floored at [`MIN_REL_ERROR`]. The caller passes `rel` about the prediction too
    /// (se(D)/D̂, D̂ the divergence Ẑ implies), so that the weight does not favour an
    /// overestimated divergence.
    fn push(&mut self, z_measured: f64, rel: f64, z_pred: Option<f64>) {
        let z_ref = z_pred.unwrap_or(z_measured).max(1e-6);
        if self.walls.len() == self.window {
            self.walls.pop_front();
        }
        let sigma = z_ref * rel.max(MIN_REL_ERROR);
        let weight = 1.0 / (sigma * sigma);
        self.walls.push_back((z_measured + self.odometer, weight));
    }
}

/// Weighted median of (value, weight) pairs (sorts in place; the lower median on a tie).
fn weighted_median(w: &mut [(f64, f64)]) -> f64 {
    // Unstable (a stable sort allocates a buffer): equal values are interchangeable here, the
    // cumulative weight before and after a run of them is the same in any order.
    w.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = w.iter().map(|p| p.1).sum();
    let mut acc = 0.0;
    for &(x, wt) in w.iter() {
        acc += wt;
        if acc >= 0.5 * total {
            return x;
        }
    }
    w[w.len() - 1].0
}

/// The docking supervisor (see the module docs). Pure logic: no clock, no I/O.
#[derive(Clone, Debug)]
pub struct Supervisor {
    params: SupervisorConfig,
    law: Law,
    params_error: Option<String>,
    state: DockState,
    reason: Reason,
    /// Virtual velocity state of eq. 30 (= the speed command while approaching).
    v: f64,
    /// Speed acting over the current frame interval (the previous command).
    v_acting: f64,
    /// The limits (or `min_drive_speed`) changed the law's value for the command being built.
    limited: bool,
    last: Command,
    last_stamp: Option<f64>,
    /// Watchdog reference: the latest of start time and last frame stamp.
    last_input: f64,
    armed: bool,
    invalid_count: u32,
    foe_lost_count: u32,
    receding_count: u32,
    implausible_count: u32,
    stall_count: u32,
    last_measured: Option<f64>,
    observer: StandoffObserver,
    last_dt: f64,
    /// Model of the base's actual speed (first-order lag of the commands).
    v_base: f64,
    /// Acquisition phase (module docs) and its start time.
    acquiring: bool,
    acquire_start: f64,
    /// Reason reported on open-loop acquisition frames (`Started`, or `Reacquiring`).
    acquire_reason: Reason,
    /// Running grey-level contrast of informative frames (NaN until the first).
    contrast_ref: f64,
}

impl Supervisor {
    pub fn new(p: SupervisorConfig) -> Self {
        Self {
            law: p.law,
            state: DockState::Idle,
            reason: Reason::NotStarted,
            v: 0.0,
            v_acting: 0.0,
            last: Command::stop(0.0, DockState::Idle, Reason::NotStarted),
            last_stamp: None,
            last_input: f64::NEG_INFINITY,
            armed: false,
            invalid_count: 0,
            foe_lost_count: 0,
            receding_count: 0,
            implausible_count: 0,
            stall_count: 0,
            limited: false,
            last_measured: None,
            observer: StandoffObserver::new(p.standoff_window.max(1) as usize),
            last_dt: 0.0,
            v_base: 0.0,
            acquiring: false,
            acquire_start: 0.0,
            acquire_reason: Reason::Started,
            contrast_ref: f64::NAN,
            params_error: p.unusable.clone(),
            params: p,
        }
    }

    /// New parameters, applied from the next frame. Unusable ones abort an approach
    /// (`BadParameters`) and make `start` refuse until fixed.
    pub fn set_config(&mut self, p: SupervisorConfig) {
        self.law = p.law;
        self.params_error = p.unusable.clone();
        let window = p.standoff_window.max(1) as usize;
        if window != self.observer.window {
            self.observer.window = window;
            self.observer.walls.reserve(window);
            let scratch = self.observer.scratch.get_mut();
            scratch.0.reserve(window);
            scratch.1.reserve(window);
            while self.observer.walls.len() > window {
                self.observer.walls.pop_front();
            }
        }
        self.params = p;
        if let Some(e) = &self.params_error {
            log::warn!("supervisor: unusable parameters: {e}");
            if self.state == DockState::Approaching {
                let stamp = self.last.stamp;
                self.abort(stamp, Reason::BadParameters);
            }
        }
    }

    pub fn config(&self) -> &SupervisorConfig {
        &self.params
    }

    pub fn state(&self) -> DockState {
        self.state
    }

    pub fn last_command(&self) -> Command {
        self.last
    }

    /// Whether the current (or last) approach is still before its first usable estimate
    /// (acquisition); an abort then means the estimate never came (a timeout).
    pub fn acquiring(&self) -> bool {
        self.acquiring
    }

    /// Current stand-off estimate of the robot's front (m), when observable.
    pub fn standoff_estimate(&self) -> Option<f64> {
        self.observer
            .z()
            .map(|z| z - self.params.camera_front_offset)
    }

    /// Begins (or restarts) an approach. The virtual speed starts from the last measured
    /// speed when odometry has been seen, else from zero.
    pub fn start(&mut self, now: f64) -> Command {
        if let Some(e) = &self.params_error {
            log::warn!("supervisor: start refused: {e}");
            return self.abort(now, Reason::BadParameters);
        }
        if !now.is_finite() {
            // A start that may command motion (at the measured speed when already moving)
            // needs a time for its command and for the watchdog (fuzz finding: a moving command
            // stamped NaN).
            log::warn!("supervisor: start refused: non-finite time {now}");
            return self.abort(now, Reason::BadStamp);
        }
        let lo = if self.params.allow_reverse {
            -self.params.max_speed
        } else {
            0.0
        };
        let v0 = self
            .last_measured
            .filter(|v| v.is_finite())
            .unwrap_or(0.0)
            .clamp(lo, self.params.max_speed);
        self.state = DockState::Approaching;
        self.reason = Reason::Started;
        self.v = v0;
        self.v_acting = v0;
        self.v_base = v0;
        self.armed = v0 >= self.params.min_speed && self.params.min_speed > 0.0;
        self.invalid_count = 0;
        self.foe_lost_count = 0;
        self.receding_count = 0;
        self.implausible_count = 0;
        self.stall_count = 0;
        self.observer = StandoffObserver::new(self.params.standoff_window.max(1) as usize);
        self.last_stamp = None;
        self.last_input = now;
        self.last_dt = 0.0;
        self.acquiring = true;
        self.acquire_start = now;
        self.acquire_reason = Reason::Started;
        self.contrast_ref = f64::NAN;
        self.limited = false;
        self.last = Command {
            stamp: now,
            speed: v0,
            state: self.state,
            reason: Reason::Started,
            standoff_estimate: None,
            tau: f64::NAN,
            tau_source: TauSource::None,
            limited: false,
        };
        self.last
    }

    /// Ends any approach: zero velocity, back to idle.
    pub fn stop(&mut self, now: f64) -> Command {
        self.state = DockState::Idle;
        self.reason = Reason::StopRequested;
        self.v = 0.0;
        self.v_acting = 0.0;
        self.last = Command::stop(now, DockState::Idle, Reason::StopRequested);
        self.last
    }

    /// A fault detected outside the supervisor (e.g. the node's odometry watchdog): aborts an
    /// approach with `reason` (zero velocity); in any other state only the zero command.
    pub fn fault(&mut self, now: f64, reason: Reason) -> Command {
        if self.state == DockState::Approaching {
            self.abort(now, reason)
        } else {
            self.idle_command(now)
        }
    }

    /// Forgets the last measured speed (odometry went stale), so that a later `start` begins
    /// from rest instead of from a speed the robot may no longer have.
    pub fn forget_measured_speed(&mut self) {
        self.last_measured = None;
    }

    fn abort(&mut self, stamp: f64, reason: Reason) -> Command {
        if self.state == DockState::Approaching {
            log::warn!(
                "supervisor: approach aborted at t={stamp:.3}: {}",
                reason.as_str()
            );
        }
        self.state = DockState::Aborted;
        self.finish(stamp, reason)
    }

    fn dock(&mut self, stamp: f64, reason: Reason, standoff: Option<f64>) -> Command {
        log::info!(
            "supervisor: docked at t={stamp:.3} ({}), stand-off estimate {}",
            reason.as_str(),
            standoff.map_or("unknown".to_string(), |z| format!("{z:.3} m"))
        );
        self.state = DockState::Docked;
        let mut c = self.finish(stamp, reason);
        c.standoff_estimate = standoff;
        self.last = c;
        c
    }

    fn finish(&mut self, stamp: f64, reason: Reason) -> Command {
        self.reason = reason;
        self.v = 0.0;
        self.v_acting = 0.0;
        self.last = Command::stop(stamp, self.state, reason);
        self.last
    }

    /// The zero command of a non-approaching state.
    fn idle_command(&mut self, stamp: f64) -> Command {
        self.last = Command::stop(stamp, self.state, self.reason);
        self.last
    }

    /// Stamp checks shared by estimates and frame errors; returns Δt or the abort command.
    fn check_stamp(&mut self, stamp: f64, fallback_dt: f64) -> Result<f64, Command> {
        if !stamp.is_finite() {
            let s = self.last.stamp;
            return Err(self.abort(s, Reason::NonFinite));
        }
        let dt = match self.last_stamp {
            Some(prev) => {
                let dt = stamp - prev;
                if dt <= 0.0 || dt > self.params.watchdog_timeout {
                    log::warn!(
                        "supervisor: frame stamp {stamp:.6} after {prev:.6} (Δt = {dt:.6} s)"
                    );
                    return Err(self.abort(stamp, Reason::BadStamp));
                }
                dt
            }
            None => {
                if fallback_dt.is_finite()
                    && fallback_dt > 0.0
                    && fallback_dt <= self.params.watchdog_timeout
                {
                    fallback_dt
                } else {
                    0.0
                }
            }
        };
        self.last_stamp = Some(stamp);
        self.last_input = self.last_input.max(stamp);
        Ok(dt)
    }

    /// Remembers stamps and odometry outside an approach.
    fn observe_idle(&mut self, stamp: f64, measured_speed: Option<f64>) {
        if stamp.is_finite() {
            self.last_stamp = Some(stamp);
        }
        if let Some(v) = measured_speed {
            self.last_measured = Some(v);
        }
    }

    /// A frame without a usable measurement: the odometer advances by the interval's mean speed
    /// `v_mean`, the virtual state becomes `v_new` (braking, holding or open-loop), and the
    /// stand-off rule still runs on the observer's prediction.
    fn blind_frame(
        &mut self,
        stamp: f64,
        dt: f64,
        v_mean: f64,
        v_new: f64,
        reason: Reason,
    ) -> Command {
        self.observer.advance(v_mean * dt);
        self.v = v_new;
        if dt > 0.0 {
            self.last_dt = dt;
        }
        if let Some(c) = self.check_standoff(stamp, dt) {
            return c;
        }
        self.v_acting = self.v;
        self.last = Command {
            stamp,
            speed: self.v,
            state: DockState::Approaching,
            reason,
            standoff_estimate: self.standoff_estimate(),
            tau: f64::NAN,
            tau_source: TauSource::None,
            limited: std::mem::take(&mut self.limited),
        };
        self.last
    }

    /// An undecodable frame or unusable intrinsics: commands exactly zero for this frame and
    /// counts like an invalid estimate (abort after `max_invalid_frames` in a row).
    pub fn on_frame_error(&mut self, stamp: f64, reason: Reason) -> Command {
        if self.state != DockState::Approaching {
            self.observe_idle(stamp, None);
            return self.idle_command(if stamp.is_finite() {
                stamp
            } else {
                self.last.stamp
            });
        }
        let dt = match self.check_stamp(stamp, 0.0) {
            Ok(dt) => dt,
            Err(c) => return c,
        };
        let v_mean = self.base_model(dt);
        // Bad input while moving → an exact zero command for this frame (the virtual dynamics
        // restart from rest), never an open-loop acceleration on an image we cannot read; too
        // many in a row abort.
        self.invalid_count += 1;
        if self.invalid_count > self.params.max_invalid_frames as u32
            || (self.acquiring && stamp - self.acquire_start > self.params.acquire_timeout)
        {
            return self.abort(stamp, reason);
        }
        self.blind_frame(stamp, dt, v_mean, 0.0, reason)
    }

    /// One frame of the stand-off observer (see the module docs): advance it by the distance
    /// driven, then feed it τ·v when the speed is known and the τ precise enough; an
    /// implausible jump of τ·v against the prediction, `implausible_frames` times in a row,
    /// aborts (`Err`, the command to send).
    #[allow(clippy::too_many_arguments)]
    fn observe_standoff(
        &mut self,
        stamp: f64,
        dt: f64,
        v_interval: f64,
        measured_speed: Option<f64>,
        measured: bool,
        d: f64,
        tau: f64,
        se: f64,
    ) -> Result<(), Command> {
        self.observer.advance(v_interval * dt);
        // Without odometry the speed is only known well near steady state (the lag model's
        // error scales with |command − model|): feed the observer only then.
        let speed_known =
            measured_speed.is_some() || (self.v_acting - v_interval).abs() <= 0.2 * v_interval;
        if measured
            && self.armed
            && speed_known
            && d > 0.0
            && tau.is_finite()
            && tau > 0.0
            && v_interval >= self.params.min_speed.max(1e-6)
        {
            let z_meas = tau * v_interval;
            let z_pred = self.observer.z().filter(|z| *z > 0.0);
            // Relative errors of τ: about the measurement, se(D)/D, and about the prediction,
            // se(D)/D̂ with D̂ = D·z_meas/Ẑ the divergence Ẑ implies. The weight uses the latter
            // only: weighting by se/D of the measurement favours overestimated divergences,
            // which look more precise (40 rendered trials stopped 5.57 cm from the wall for a
            // 5 cm stand-off with it, 5.04 cm without). The gate needs both: a τ that is
            // imprecise either way is not a wall position — an underestimated divergence
            // (blurred texture close up) must not push Ẑ out, which would drive the robot on.
            // An estimate without a standard error gets DEFAULT_REL_ERROR.
            let (rel_meas, rel) = if se.is_nan() {
                (DEFAULT_REL_ERROR, DEFAULT_REL_ERROR)
            } else {
                (se / d, se / z_pred.map_or(d, |z| d * z_meas / z))
            };
            // An imprecise τ neither enters the observer nor counts as a jump.
            let max_rel = self.params.standoff_max_rel_error;
            if rel <= max_rel && rel_meas <= max_rel {
                if let Some(z_hat) = z_pred {
                    let r = self.params.tau_jump_ratio;
                    if z_meas > z_hat * r || z_meas < z_hat / r {
                        self.implausible_count += 1;
                        if self.implausible_count >= self.params.implausible_frames as u32 {
                            log::warn!(
                                "supervisor: τ·v = {z_meas:.3} m against {z_hat:.3} m predicted"
                            );
                            return Err(self.abort(stamp, Reason::ImplausibleTau));
                        }
                    } else {
                        self.implausible_count = 0;
                    }
                }
                self.observer.push(z_meas, rel, z_pred);
                log::trace!(
                    "observer: τ·v {z_meas:.3} m (rel {rel:.3}, {rel_meas:.3}), predicted {z_pred:?}, {} in window",
                    self.observer.walls.len()
                );
            } else {
                log::trace!(
                    "observer: τ·v {z_meas:.3} m not used (rel {rel:.3}, {rel_meas:.3} > {max_rel})"
                );
            }
        } else if measured && self.armed {
            log::trace!(
                "observer: no measurement (speed known {speed_known}, d {d:.4}, τ {tau:.3}, v {v_interval:.3})"
            );
        }
        Ok(())
    }

    /// One estimate (one frame pair) → the speed command for the next interval.
    pub fn on_estimate(&mut self, est: &Estimate, measured_speed: Option<f64>) -> Command {
        if self.state != DockState::Approaching {
            self.observe_idle(est.stamp, measured_speed.filter(|v| v.is_finite()));
            return self.idle_command(if est.stamp.is_finite() {
                est.stamp
            } else {
                self.last.stamp
            });
        }
        let stamp = est.stamp;
        let dt = match self.check_stamp(stamp, est.dt) {
            Ok(dt) => dt,
            Err(c) => return c,
        };
        // Non-finite values: immediate.
        if measured_speed.is_some_and(|v| !v.is_finite()) {
            return self.abort(stamp, Reason::NonFinite);
        }
        let validity = est.validity();
        if validity == Validity::NonFinite
            || (validity == Validity::Valid
                && !(est.divergence().is_finite() && est.dt.is_finite()))
        {
            return self.abort(stamp, Reason::NonFinite);
        }
        // Speed over the interval that produced this estimate.
        let v_model = self.base_model(dt);
        let v_interval = match (measured_speed, self.last_measured) {
            (Some(m), Some(prev)) => 0.5 * (m + prev),
            (Some(m), None) => m,
            (None, _) => v_model,
        };
        if let Some(m) = measured_speed {
            self.last_measured = Some(m);
        }
        // The selected estimator lost its estimate (not merely an imprecise one): the FOE left
        // the image, or the whole-field fit found no plane.
        let lost = match est.selected {
            EstimatorKind::Foe => !est.foe.valid || validity == Validity::FoeInvalid,
            EstimatorKind::Field => !matches!(
                validity,
                Validity::Valid | Validity::NoPreviousFrame | Validity::BadInterval
            ),
            EstimatorKind::Centre => false,
        };
        // Why an approach ends when nothing is measured for too long.
        let lost_reason = if lost && est.selected == EstimatorKind::Foe {
            Reason::FoeLost
        } else {
            Reason::InvalidEstimate
        };
        let measurement = self.measurement(est, lost);
        let primary = matches!(
            measurement,
            Measurement::Measured {
                fallback: false,
                ..
            }
        );
        // Acquisition: until the first usable estimate of the selected estimator while moving,
        // missing flow is expected (a robot at rest has none).
        if self.acquiring {
            if primary && v_interval >= self.params.min_speed {
                self.acquiring = false;
            } else if stamp - self.acquire_start > self.params.acquire_timeout {
                return self.abort(stamp, lost_reason);
            } else if measurement == Measurement::NotYet {
                // No frame pair yet: open loop (a gentle acceleration k·D_ref).
                let v_new = self.law_step(self.v, dt, 0.0);
                let reason = self.acquire_reason;
                return self.blind_frame(stamp, dt, v_interval, v_new, reason);
            }
        }
        // At rest without an estimate: no flow, hence no FOE — the stall fallback or a restart.
        if lost && !self.acquiring && self.armed && self.v < self.params.min_speed && !primary {
            return self.at_rest(stamp, dt, v_interval);
        }
        // Close to the stand-off an uninformative image is bridged by the observer.
        // Contrast of the view: a running reference over the frames the law uses (informative
        // ones, and dead-reckoned ones that are not blind: approaching a surface its magnified
        // texture fades gradually); a collapse below `blind_contrast_ratio` of it from one frame
        // to the next means the camera went blind (lens cap, lights out).
        let blind = est.contrast < self.params.blind_contrast_ratio * self.contrast_ref;
        let dead_reckoning =
            measurement == Measurement::Uninformative && !blind && self.in_dead_reckoning_zone();
        if (matches!(measurement, Measurement::Measured { .. }) || dead_reckoning)
            && est.contrast.is_finite()
        {
            self.contrast_ref = if self.contrast_ref.is_finite() {
                0.9 * self.contrast_ref + 0.1 * est.contrast
            } else {
                est.contrast
            };
        }
        // Lost-estimate budget (after acquisition; not while dead reckoning, which does not use
        // the image).
        if lost && !self.acquiring && !dead_reckoning {
            self.foe_lost_count += 1;
            if self.foe_lost_count >= self.params.foe_lost_frames as u32 {
                return self.abort(stamp, lost_reason);
            }
        } else if !lost {
            self.foe_lost_count = 0;
        }
        let (d, tau, se, mut reason, mut source) = match measurement {
            Measurement::Measured {
                d,
                tau,
                se,
                source,
                fallback,
            } => {
                let reason = match (fallback, source) {
                    (false, _) => Reason::Tracking,
                    (true, EstimatorKind::Foe) => Reason::FoeFallback,
                    (true, _) => Reason::CentreFallback,
                };
                (d, tau, se, reason, TauSource::from(source))
            }
            Measurement::Uninformative if dead_reckoning => {
                // D the fronto-parallel wall at the predicted distance gives: 2·v/Ẑ.
                let z = self.observer.z().unwrap_or(f64::INFINITY).max(1e-3);
                (
                    2.0 * v_interval / z,
                    f64::NAN,
                    f64::INFINITY,
                    Reason::DeadReckoning,
                    TauSource::Prediction,
                )
            }
            Measurement::NotYet | Measurement::Uninformative => {
                // Blind (lens cap, textureless view, garbage flow) or no pair: brake, then abort.
                self.invalid_count += 1;
                let why = lost_reason;
                if self.invalid_count > self.params.max_invalid_frames as u32 {
                    return self.abort(stamp, why);
                }
                self.limited = false;
                let v_new = self.law.brake(self.v, dt);
                return self.blind_frame(stamp, dt, v_interval, v_new, why);
            }
        };
        self.invalid_count = 0;
        let measured = reason != Reason::DeadReckoning;
        if self.acquiring && reason != Reason::Tracking {
            // Fallbacks while (re)starting from rest report the acquisition.
            reason = self.acquire_reason;
        }
        // Receding while driving forward.
        if measured && d < 0.0 && v_interval >= self.params.min_speed && v_interval > 0.0 {
            self.receding_count += 1;
            if self.receding_count >= self.params.receding_frames as u32 {
                return self.abort(stamp, Reason::ImplausibleTau);
            }
        } else {
            self.receding_count = 0;
        }
        // Stand-off observer.
        if let Err(c) =
            self.observe_standoff(stamp, dt, v_interval, measured_speed, measured, d, tau, se)
        {
            return c;
        }
        // The law (eq. 30).
        let v_before = self.v;
        self.v = self.law_step(self.v, dt, d);
        if self.v >= self.params.min_speed && self.v > 0.0 {
            self.armed = true;
        }
        self.last_dt = if dt > 0.0 { dt } else { self.last_dt };
        if let Some(c) = self.check_standoff(stamp, dt) {
            return c;
        }
        if self.armed
            && self.v < self.params.min_speed
            && (self.v < v_before || self.stall_count > 0)
        {
            // One noisy frame can brake the law below the floor; stall only when it stays there
            // (`stall_frames`; at < min_speed the robot moves < 1 mm meanwhile).
            self.stall_count += 1;
            if self.stall_count >= self.params.stall_frames.max(1) as u32 {
                return self.at_rest(stamp, dt, 0.0);
            }
        } else {
            self.stall_count = 0;
        }
        self.v_acting = self.v;
        // The τ the law acted on: the measurement's, or the prediction's Ẑ/v.
        let tau_acted = if source == TauSource::Prediction {
            self.observer
                .z()
                .filter(|_| v_interval > 0.0)
                .map_or(f64::NAN, |z| z / v_interval)
        } else {
            tau
        };
        if !tau_acted.is_finite() {
            source = TauSource::None;
        }
        self.last = Command {
            stamp,
            speed: self.v,
            state: DockState::Approaching,
            reason,
            standoff_estimate: self.standoff_estimate(),
            tau: if source == TauSource::None {
                f64::NAN
            } else {
                tau_acted
            },
            tau_source: source,
            limited: std::mem::take(&mut self.limited),
        };
        self.last
    }

    /// Eq. 30 through the limits ([`Law::step_limited`]), noting whether they changed it.
    fn law_step(&mut self, v_prev: f64, dt: f64, divergence: f64) -> f64 {
        let (v, limited) = self.law.step_limited(v_prev, dt, divergence);
        self.limited = limited;
        v
    }

    /// What this frame measured (module docs, "Informative estimates"). `lost`: the selected
    /// estimator lost its estimate, so the next ones in the fallback order may stand in.
    fn measurement(&self, est: &Estimate, lost: bool) -> Measurement {
        let max_se = self.params.max_divergence_error * self.params.divergence_ref;
        // An estimate reporting no standard error (NaN) counts as informative.
        let informative = |d: f64, se: f64| d.is_finite() && !(se > max_se);
        if est.is_valid() {
            let (d, se) = (est.divergence(), est.divergence_se());
            if informative(d, se) {
                return Measurement::Measured {
                    d,
                    tau: est.tau(),
                    se,
                    source: est.selected,
                    fallback: false,
                };
            }
            return Measurement::Uninformative;
        }
        match est.validity() {
            Validity::NoPreviousFrame | Validity::BadInterval => return Measurement::NotYet,
            _ => {}
        }
        if lost {
            let order: &[EstimatorKind] = match est.selected {
                EstimatorKind::Field => &[EstimatorKind::Foe, EstimatorKind::Centre],
                EstimatorKind::Foe => &[EstimatorKind::Centre],
                EstimatorKind::Centre => &[],
            };
            for &kind in order {
                let (d, se, tau, v) = est.of(kind);
                let usable = v == Validity::Valid
                    && (kind != EstimatorKind::Foe || est.foe.valid)
                    && informative(d, se);
                if usable {
                    return Measurement::Measured {
                        d,
                        tau,
                        se,
                        source: kind,
                        fallback: true,
                    };
                }
            }
        }
        Measurement::Uninformative
    }

    /// Armed, with a stand-off estimate within `dead_reckoning_distance` beyond the stand-off.
    fn in_dead_reckoning_zone(&self) -> bool {
        self.armed
            && self.standoff_estimate().is_some_and(|z| {
                z - self.params.standoff_distance <= self.params.dead_reckoning_distance
            })
    }

    /// The law has brought the robot (nearly) to rest: the stall fallback docks unless the
    /// stand-off observer puts the front more than `stall_resume_margin` beyond the stand-off,
    /// in which case the approach restarts from rest exactly like the acquisition phase (open
    /// loop with D = 0 until a usable estimate; `acquire_timeout` applies). Near the wall a few
    /// noisy divergences can brake the law to zero long before the stand-off; without this the
    /// robot would wait there blind until the FOE budget aborted it.
    fn at_rest(&mut self, stamp: f64, dt: f64, v_interval: f64) -> Command {
        let z = self.standoff_estimate();
        if self.acquiring && z.is_none_or(|zf| zf > self.params.standoff_distance) {
            // Already restarting: keep accelerating open loop (the timeout keeps running).
            self.stall_count = 0;
            let v_new = self.law_step(self.v.max(0.0), dt, 0.0);
            let reason = self.acquire_reason;
            return self.blind_frame(stamp, dt, v_interval, v_new, reason);
        }
        match z {
            Some(zf) if zf > self.params.standoff_distance + self.params.stall_resume_margin => {
                log::info!(
                    "supervisor: at rest {zf:.3} m from the surface (stand-off {:.3} m): restarting",
                    self.params.standoff_distance
                );
                self.acquiring = true;
                self.acquire_start = stamp;
                self.armed = false;
                self.stall_count = 0;
                self.foe_lost_count = 0;
                self.invalid_count = 0;
                self.acquire_reason = Reason::Reacquiring;
                let v_new = self.law_step(self.v.max(0.0), dt, 0.0);
                self.blind_frame(stamp, dt, v_interval, v_new, Reason::Reacquiring)
            }
            _ => self.dock(stamp, Reason::Stalled, z),
        }
    }

    /// Advances the model of the base's actual speed over an interval of `dt` under the
    /// command acting in it (first-order lag `base_lag`); returns the mean speed over it.
    fn base_model(&mut self, dt: f64) -> f64 {
        let c = self.v_acting;
        let lag = self.params.base_lag;
        if dt <= 0.0 {
            return self.v_base;
        }
        if lag <= 0.0 {
            self.v_base = c;
            return c;
        }
        let e = (-dt / lag).exp();
        let mean = c + (self.v_base - c) * lag / dt * (1.0 - e);
        self.v_base = c + (self.v_base - c) * e;
        mean
    }

    /// The stand-off stop rule (module docs); `Some(docked command)` when it fires.
    fn check_standoff(&mut self, stamp: f64, dt: f64) -> Option<Command> {
        let z_front = self.standoff_estimate()?;
        let dt_next = if dt > 0.0 { dt } else { self.last_dt };
        let v_now = self.v_acting.max(0.0);
        let landing_now = z_front - v_now * self.params.stop_latency;
        if landing_now <= self.params.standoff_distance + 0.5 * self.v.max(0.0) * dt_next {
            return Some(self.dock(stamp, Reason::StandoffReached, Some(z_front)));
        }
        None
    }

    /// Image watchdog: `Some(zero)` once when no frame has arrived for `watchdog_timeout`
    /// while approaching.
    pub fn on_tick(&mut self, now: f64) -> Option<Command> {
        if self.state != DockState::Approaching {
            return None;
        }
        if !now.is_finite() {
            return None;
        }
        if now - self.last_input > self.params.watchdog_timeout {
            log::warn!("supervisor: no image for {:.3} s", now - self.last_input);
            return Some(self.abort(now, Reason::StaleImage));
        }
        None
    }
}
