//! What the controller outputs every frame (and on watchdog ticks).

use serde::{Deserialize, Serialize};

/// Supervisor state (idle → approaching → docked | aborted; start/stop from any state).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DockState {
    Idle,
    Approaching,
    Docked,
    Aborted,
}

impl DockState {
    pub fn as_str(self) -> &'static str {
        match self {
            DockState::Idle => "idle",
            DockState::Approaching => "approaching",
            DockState::Docked => "docked",
            DockState::Aborted => "aborted",
        }
    }
}

/// Why the command is what it is. Every zero-velocity stop has one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// Nothing special: tracking D_ref.
    Tracking,
    /// Waiting for ~/start (or autostart).
    NotStarted,
    /// Started by ~/start or autostart.
    Started,
    /// Stopped by ~/stop.
    StopRequested,
    /// The stand-off distance Z = τ·v was reached.
    StandoffReached,
    /// Speed fell below the floor close to the wall (fallback when v is too small to resolve Z).
    Stalled,
    /// The law braked to rest (or the FOE vanished at rest) while the stand-off observer still
    /// puts the wall beyond the stand-off: restarting from rest as in acquisition.
    Reacquiring,
    /// The selected estimator had nothing (no FOE in the image, no whole-field fit) but the
    /// image-centre estimate is precise: the law acted on it.
    CentreFallback,
    /// The whole-field fit had nothing but the FOE estimate is precise: the law acted on it.
    FoeFallback,
    /// Within `dead_reckoning_distance` of the stand-off the image carried no usable
    /// divergence: the law acted on the observer's prediction 2·v/Ẑ.
    DeadReckoning,
    /// No image for longer than the watchdog timeout.
    StaleImage,
    /// No valid FOE for too many frames.
    FoeLost,
    /// Too many consecutive invalid estimates.
    InvalidEstimate,
    /// A non-finite value reached the controller.
    NonFinite,
    /// τ implausible: the image contracts (receding) or τ jumps beyond belief.
    ImplausibleTau,
    /// Frame stamps went backwards or jumped.
    BadStamp,
    /// Parameters changed to an unusable state.
    BadParameters,
    /// Node shutting down.
    Shutdown,
    /// The frame could not be decoded.
    BadImage,
    /// No usable camera intrinsics.
    NoCameraInfo,
    /// `use_odometry` set and no odometry for longer than the watchdog timeout.
    StaleOdometry,
}

impl Reason {
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Tracking => "tracking",
            Reason::NotStarted => "not_started",
            Reason::Started => "started",
            Reason::StopRequested => "stop_requested",
            Reason::StandoffReached => "standoff_reached",
            Reason::Stalled => "stalled",
            Reason::Reacquiring => "reacquiring",
            Reason::CentreFallback => "centre_fallback",
            Reason::FoeFallback => "foe_fallback",
            Reason::DeadReckoning => "dead_reckoning",
            Reason::StaleImage => "stale_image",
            Reason::FoeLost => "foe_lost",
            Reason::InvalidEstimate => "invalid_estimate",
            Reason::NonFinite => "non_finite",
            Reason::ImplausibleTau => "implausible_tau",
            Reason::BadStamp => "bad_stamp",
            Reason::BadParameters => "bad_parameters",
            Reason::Shutdown => "shutdown",
            Reason::BadImage => "bad_image",
            Reason::NoCameraInfo => "no_camera_info",
            Reason::StaleOdometry => "stale_odometry",
        }
    }
}

/// Which estimate supplied the τ a command acted on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TauSource {
    /// No τ: no estimate this frame (blind, braking, idle).
    #[default]
    None,
    /// The whole-field fit (`estimator::field`).
    Field,
    /// The patches about the FOE (eq. 20/21).
    Foe,
    /// The patches about the image centre (eq. 2).
    Centre,
    /// The stand-off observer's prediction Ẑ/v (dead reckoning).
    Prediction,
}

impl TauSource {
    /// The CSV / ~/status spelling ("" for none).
    pub fn as_str(self) -> &'static str {
        match self {
            TauSource::None => "",
            TauSource::Field => "field",
            TauSource::Foe => "foe",
            TauSource::Centre => "centre",
            TauSource::Prediction => "prediction",
        }
    }
}

impl From<crate::estimator::types::EstimatorKind> for TauSource {
    fn from(k: crate::estimator::types::EstimatorKind) -> Self {
        use crate::estimator::types::EstimatorKind;
        match k {
            EstimatorKind::Field => TauSource::Field,
            EstimatorKind::Foe => TauSource::Foe,
            EstimatorKind::Centre => TauSource::Centre,
        }
    }
}

/// The velocity command for one control step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Stamp (s) of the frame or tick that produced it.
    pub stamp: f64,
    /// Forward speed (m/s, REP-103 base_link x); exactly 0.0 whenever the robot must stop.
    pub speed: f64,
    pub state: DockState,
    pub reason: Reason,
    /// Estimated distance to the surface Z = τ·v (m), when observable.
    pub standoff_estimate: Option<f64>,
    /// The τ the law acted on for this command (s; NaN when none) and where it came from.
    pub tau: f64,
    pub tau_source: TauSource,
    /// The speed or rate limits (or `min_drive_speed`) changed the law's value (eq. 30).
    #[serde(default)]
    pub limited: bool,
}

impl Command {
    /// A zero-velocity command.
    pub fn stop(stamp: f64, state: DockState, reason: Reason) -> Self {
        Self {
            stamp,
            speed: 0.0,
            state,
            reason,
            standoff_estimate: None,
            tau: f64::NAN,
            tau_source: TauSource::None,
            limited: false,
        }
    }
}
