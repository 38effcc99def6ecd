//! ONE parameter table for the whole system.
//!
//! Every knob of the estimator, controller and node is declared once in [`params!`] below with
//! its ROS 2 name, type, default, unit, valid range (or choices), whether it may change at run
//! time, and a one-line doc. From this table come: the ROS 2 parameter declarations and the
//! validator of `set_parameters` (ros/), `config/flow_docking.yaml` ([`Params::to_yaml`]),
//! `--params-file`/`-p name:=value` handling ([`Params::apply_yaml`], [`Params::set`]) and the
//! README's parameter table ([`Params::markdown_table`]). A test fails when the committed YAML
//! or README table drifts from it.

use std::fmt;

use serde::{Deserialize, Serialize};

/// A parameter value as ROS 2 carries it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    Bool(bool),
    Int(i64),
    Double(f64),
    Str(String),
    DoubleArray(Vec<f64>),
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::Bool(b) => write!(f, "{b}"),
            ParamValue::Int(i) => write!(f, "{i}"),
            ParamValue::Double(d) => write!(f, "{}", fmt_f64(*d)),
            ParamValue::Str(s) => write!(f, "\"{s}\""),
            ParamValue::DoubleArray(a) => {
                write!(f, "[")?;
                for (i, v) in a.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{}", fmt_f64(*v))?;
                }
                write!(f, "]")
            }
        }
    }
}

fn fmt_f64(d: f64) -> String {
    if d.is_finite() && d == d.trunc() && d.abs() < 1e15 {
        format!("{d:.1}")
    } else {
        format!("{d}")
    }
}

/// The ROS 2 type of a parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKind {
    Bool,
    Int,
    Double,
    Str,
    DoubleArray,
}

impl ParamKind {
    pub fn ros_name(self) -> &'static str {
        match self {
            ParamKind::Bool => "bool",
            ParamKind::Int => "integer",
            ParamKind::Double => "double",
            ParamKind::Str => "string",
            ParamKind::DoubleArray => "double[]",
        }
    }
}

/// Static description of one parameter.
#[derive(Clone, Debug)]
pub struct ParamSpec {
    /// ROS 2 name (dots separate groups, as nested YAML maps).
    pub name: &'static str,
    pub kind: ParamKind,
    pub unit: &'static str,
    /// Inclusive bounds (numbers; for arrays, every element).
    pub min: Option<f64>,
    pub max: Option<f64>,
    /// Allowed values of a string parameter (empty: any).
    pub choices: &'static [&'static str],
    /// May be changed while the node runs (applied from the next frame).
    pub runtime: bool,
    pub doc: &'static str,
}

/// Why a parameter could not be set; the old value is kept.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown parameter '{0}'")]
    Unknown(String),
    #[error("parameter '{name}' is {expected}, got {got}")]
    Type {
        name: String,
        expected: &'static str,
        got: String,
    },
    #[error("parameter '{name}' = {value} is out of range [{min}, {max}]")]
    Range {
        name: String,
        value: String,
        min: String,
        max: String,
    },
    #[error("parameter '{name}' = \"{value}\" is not one of {choices:?}")]
    Choice {
        name: String,
        value: String,
        choices: &'static [&'static str],
    },
    #[error("parameter '{0}' must be finite")]
    NotFinite(String),
    #[error("parameter '{0}' is read-only at run time (restart the node to change it)")]
    ReadOnly(String),
    #[error("inconsistent parameters: {0}")]
    Inconsistent(String),
    #[error("parameter file: {0}")]
    File(String),
}

/// Conversion between a Rust field type and [`ParamValue`].
pub trait ParamType: Sized + Clone {
    const KIND: ParamKind;
    fn to_value(&self) -> ParamValue;
    fn from_value(v: &ParamValue) -> Option<Self>;
}

impl ParamType for f64 {
    const KIND: ParamKind = ParamKind::Double;
    fn to_value(&self) -> ParamValue {
        ParamValue::Double(*self)
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::Double(d) => Some(*d),
            // ROS users write `-p gain:=1`: accept an integer for a double.
            ParamValue::Int(i) => Some(*i as f64),
            _ => None,
        }
    }
}

impl ParamType for i64 {
    const KIND: ParamKind = ParamKind::Int;
    fn to_value(&self) -> ParamValue {
        ParamValue::Int(*self)
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::Int(i) => Some(*i),
            _ => None,
        }
    }
}

impl ParamType for bool {
    const KIND: ParamKind = ParamKind::Bool;
    fn to_value(&self) -> ParamValue {
        ParamValue::Bool(*self)
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::Bool(b) => Some(*b),
            _ => None,
        }
    }
}

impl ParamType for String {
    const KIND: ParamKind = ParamKind::Str;
    fn to_value(&self) -> ParamValue {
        ParamValue::Str(self.clone())
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::Str(s) => Some(s.clone()),
            _ => None,
        }
    }
}

impl ParamType for Vec<f64> {
    const KIND: ParamKind = ParamKind::DoubleArray;
    fn to_value(&self) -> ParamValue {
        ParamValue::DoubleArray(self.clone())
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::DoubleArray(a) => Some(a.clone()),
            _ => None,
        }
    }
}

macro_rules! params {
    ( $( $(#[doc = $doc:literal])+
         $field:ident : $ty:ty = $default:expr ,
         name = $name:literal , unit = $unit:literal ,
         range = ( $min:expr , $max:expr ) , choices = [ $( $c:literal ),* ] , runtime = $rt:literal ;
    )* ) => {
        /// Every parameter of the node, estimator and controller (see the module docs).
        #[derive(Clone, Debug, PartialEq)]
        pub struct Params {
            $( $(#[doc = $doc])+ pub $field : $ty , )*
        }

        impl Default for Params {
            fn default() -> Self {
                Self { $( $field : $default , )* }
            }
        }

        impl Params {
            /// The static table of every parameter, in declaration order.
            pub fn specs() -> &'static [ParamSpec] {
                const SPECS: &[ParamSpec] = &[ $( ParamSpec {
                    name: $name,
                    kind: <$ty as ParamType>::KIND,
                    unit: $unit,
                    min: $min,
                    max: $max,
                    choices: &[ $( $c ),* ],
                    runtime: $rt,
                    doc: concat!( $( $doc ),+ ),
                } , )* ];
                SPECS
            }

            /// Current value of a parameter by ROS name.
            pub fn get(&self, name: &str) -> Option<ParamValue> {
                match name {
                    $( $name => Some(ParamType::to_value(&self.$field)), )*
                    _ => None,
                }
            }

            /// Stores a value without any range check (type-checked only).
            fn store(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError> {
                match name {
                    $( $name => {
                        self.$field = <$ty as ParamType>::from_value(v).ok_or_else(|| ParamError::Type {
                            name: name.to_string(),
                            expected: <$ty as ParamType>::KIND.ros_name(),
                            got: v.to_string(),
                        })?;
                        Ok(())
                    } )*
                    _ => Err(ParamError::Unknown(name.to_string())),
                }
            }
        }
    };
}

params! {
    // ───────────────────────────── control (eq. 30/31, supervisor) ─────────────────────────────
    /// Reference divergence D_ref the controller tracks (> 0: approach). The paper's 0.022 per
    /// frame at 30 fps is 0.66 1/s, i.e. a constant time-to-contact of 2/D_ref ≈ 3 s.
    divergence_ref: f64 = 0.66, name = "divergence_ref", unit = "1/s",
        range = (Some(0.01), Some(10.0)), choices = [], runtime = true;
    /// Gain k of the virtual dynamics v_t = v_{t-1} + Δt·k·(D_ref − D_t) (k = K_p/m of eq. 26;
    /// the paper's ΔK_p/m = 0.0325 per frame is k = 0.0325 m/s if its speeds are m/s). Chosen by
    /// a rendered 8-trial sweep at 30 fps: k = 0.3 stopped closer to the stand-off than 0.5.
    gain: f64 = 0.3, name = "gain", unit = "m/s",
        range = (Some(0.0), Some(100.0)), choices = [], runtime = true;
    /// Upper limit of the commanded forward speed.
    max_speed: f64 = 0.5, name = "max_speed", unit = "m/s",
        range = (Some(0.0), Some(10.0)), choices = [], runtime = true;
    /// Largest increase of the commanded speed per second.
    max_accel: f64 = 0.5, name = "max_accel", unit = "m/s^2",
        range = (Some(0.001), Some(50.0)), choices = [], runtime = true;
    /// Largest decrease of the commanded speed per second (braking).
    max_decel: f64 = 1.0, name = "max_decel", unit = "m/s^2",
        range = (Some(0.001), Some(50.0)), choices = [], runtime = true;
    /// Allow negative (reversing) commands; off: the command is clamped at zero.
    allow_reverse: bool = false, name = "allow_reverse", unit = "",
        range = (None, None), choices = [], runtime = true;
    /// Speed floor: once moving, the law braking below it ends the approach (docked, "stalled":
    /// the fallback stop when v is too small to resolve Z = τ·v, about Z ≈ 2·min_speed/D_ref).
    min_speed: f64 = 0.005, name = "min_speed", unit = "m/s",
        range = (Some(0.0), Some(1.0)), choices = [], runtime = true;
    /// Least non-zero forward command while approaching (0 = off): a base with a motor
    /// deadband (often 0.05-0.13 m/s) does not move below it, so the law's slow final
    /// approach would stall short of the stand-off. The law's state is raised to it; the
    /// stand-off rule still decides when to stop, and braking below it commands zero.
    min_drive_speed: f64 = 0.0, name = "min_drive_speed", unit = "m/s",
        range = (Some(0.0), Some(1.0)), choices = [], runtime = true;
    /// Stand-off distance Z = τ·v at which the robot stops (beyond the paper).
    standoff_distance: f64 = 0.05, name = "standoff_distance", unit = "m",
        range = (Some(0.0), Some(10.0)), choices = [], runtime = true;
    /// Watchdog: no image (or, with use_odometry, no odometry) for this long while moving → zero velocity, abort.
    watchdog_timeout: f64 = 0.5, name = "watchdog_timeout", unit = "s",
        range = (Some(0.01), Some(60.0)), choices = [], runtime = true;
    /// Consecutive frames without a valid FOE (after acquisition; the speed is held meanwhile)
    /// before the approach is aborted. Far from the wall, heading jitter can push the FOE out of
    /// the image for a while (paper Sec. IV-E), hence about 1 s at 30 frames/s.
    foe_lost_frames: i64 = 30, name = "foe_lost_frames", unit = "frames",
        range = (Some(1.0), Some(10000.0)), choices = [], runtime = true;
    /// Consecutive invalid estimates (tolerated while braking) before the approach is aborted.
    max_invalid_frames: i64 = 5, name = "max_invalid_frames", unit = "frames",
        range = (Some(1.0), Some(10000.0)), choices = [], runtime = true;
    /// Distance from the camera's optical centre forward to the robot's front (bumper); the
    /// stand-off is measured from the front, Z_front = τ·v − camera_front_offset.
    camera_front_offset: f64 = 0.0, name = "camera_front_offset", unit = "m",
        range = (Some(-1.0), Some(5.0)), choices = [], runtime = true;
    /// Stand-off observer: robust inverse-variance mean over this many recent accepted wall
    /// positions τ·v + odometer.
    standoff_window: i64 = 45, name = "standoff_window", unit = "frames",
        range = (Some(1.0), Some(1000.0)), choices = [], runtime = true;
    /// A frame counts as informative when the standard error of its divergence is at most this
    /// fraction of divergence_ref; an uninformative one (noise-only flow: lens cap, textureless
    /// view) is treated as an invalid estimate: brake, abort after max_invalid_frames.
    max_divergence_error: f64 = 0.3, name = "max_divergence_error", unit = "",
        range = (Some(0.001), Some(1000.0)), choices = [], runtime = true;
    /// Within this distance beyond standoff_distance an uninformative image (texture too
    /// magnified close to the surface) is bridged by the observer's prediction D = 2·v/Ẑ.
    dead_reckoning_distance: f64 = 0.3, name = "dead_reckoning_distance", unit = "m",
        range = (Some(0.0), Some(10.0)), choices = [], runtime = true;
    /// The camera counts as blind (no dead reckoning: brake, abort) when the image's grey-level
    /// contrast falls below this fraction of its running value over informative frames.
    blind_contrast_ratio: f64 = 0.25, name = "blind_contrast_ratio", unit = "",
        range = (Some(0.0), Some(1.0)), choices = [], runtime = true;
    /// Stand-off observer: a τ measurement whose relative standard error (se(D) from the patch
    /// fits and their scatter, over the measured D or over the D the predicted distance implies)
    /// exceeds this is not used for the distance (nor counted as a τ jump); the observer then
    /// predicts from the odometer.
    standoff_max_rel_error: f64 = 0.25, name = "standoff_max_rel_error", unit = "",
        range = (Some(0.001), Some(100.0)), choices = [], runtime = true;
    /// Time from a frame's stamp until a zero command has stopped the base (latency + braking).
    stop_latency: f64 = 0.1, name = "stop_latency", unit = "s",
        range = (Some(0.0), Some(5.0)), choices = [], runtime = true;
    /// Time constant of the base's speed response to a command (first-order lag model used for
    /// v in Z = τ·v when there is no odometry; 0: the base follows instantly).
    base_lag: f64 = 0.1, name = "base_lag", unit = "s",
        range = (Some(0.0), Some(5.0)), choices = [], runtime = true;
    /// Longest time after start without a usable estimate while moving (acquisition) before abort.
    acquire_timeout: f64 = 3.0, name = "acquire_timeout", unit = "s",
        range = (Some(0.05), Some(600.0)), choices = [], runtime = true;
    /// The stall fallback (law at rest, or FOE lost at rest) docks only when the observer's
    /// stand-off estimate is within this of standoff_distance (or unknown); farther out the
    /// approach restarts from rest (reason "reacquiring").
    stall_resume_margin: f64 = 0.02, name = "stall_resume_margin", unit = "m",
        range = (Some(0.0), Some(10.0)), choices = [], runtime = true;
    /// Consecutive frames with the law below min_speed before the stall fallback stops.
    stall_frames: i64 = 5, name = "stall_frames", unit = "frames",
        range = (Some(1.0), Some(1000.0)), choices = [], runtime = true;
    /// Consecutive frames with D < 0 while driving forward before the approach is aborted.
    receding_frames: i64 = 15, name = "receding_frames", unit = "frames",
        range = (Some(1.0), Some(10000.0)), choices = [], runtime = true;
    /// τ·v beyond this factor of the observer's prediction (either way) counts as a τ jump.
    tau_jump_ratio: f64 = 3.0, name = "tau_jump_ratio", unit = "",
        range = (Some(1.01), Some(1000.0)), choices = [], runtime = true;
    /// Consecutive τ jumps before the approach is aborted as implausible.
    implausible_frames: i64 = 10, name = "implausible_frames", unit = "frames",
        range = (Some(1.0), Some(10000.0)), choices = [], runtime = true;
    /// Start approaching as soon as the node runs (else wait for ~/start).
    autostart: bool = false, name = "autostart", unit = "",
        range = (None, None), choices = [], runtime = false;
    /// A managed (lifecycle) node: starts unconfigured and waits for `configure` and
    /// `activate` on `~/change_state` (as Nav2's lifecycle_manager sends); inactive it
    /// processes frames and publishes diagnostics but never commands motion.
    lifecycle: bool = false, name = "lifecycle", unit = "",
        range = (None, None), choices = [], runtime = false;

    // ───────────────────────────── estimator ─────────────────────────────
    /// Which estimate the controller acts on: "field" (the rigid motion of a plane fitted to the
    /// whole grid flow; needs no FOE in the image), "foe" (eq. 20/21 about the FOE) or "centre"
    /// (eq. 2). When it has nothing, the law falls back to foe, then centre. "field" is the
    /// default: better than both on every rendered sequence and in closed loop (README).
    estimator: String = "field".into(), name = "estimator", unit = "",
        range = (None, None), choices = ["field", "foe", "centre"], runtime = true;
    /// Divergence patch layout: "onboard" (two 40×40 at ±45° above the FOE, 25 px), "four_45"
    /// (four at 45°, 12 px), "single_51" (one 51×51 on the FOE) or "custom" (patch.* below).
    patch_layout: String = "onboard".into(), name = "patch.layout", unit = "",
        range = (None, None), choices = ["onboard", "four_45", "single_51", "custom"], runtime = true;
    /// Custom layout: number of patches, spread evenly over patch.angles' range.
    patch_count: i64 = 2, name = "patch.count", unit = "",
        range = (Some(1.0), Some(16.0)), choices = [], runtime = true;
    /// Custom layout: patch side length (at patch.reference_width).
    patch_size: f64 = 40.0, name = "patch.size", unit = "px",
        range = (Some(5.0), Some(2000.0)), choices = [], runtime = true;
    /// Custom layout: distance of patch centres from the FOE (at patch.reference_width).
    patch_distance: f64 = 25.0, name = "patch.distance", unit = "px",
        range = (Some(0.0), Some(2000.0)), choices = [], runtime = true;
    /// Custom layout: patch angles in degrees (0 = right, 90 = up in the image); one per patch.
    patch_angles: Vec<f64> = vec![45.0, 135.0], name = "patch.angles", unit = "deg",
        range = (Some(-360.0), Some(360.0)), choices = [], runtime = true;
    /// Drop patches whose centre lies below the anchor (a ground robot: avoid the floor). The
    /// onboard layout is above the FOE by construction.
    patch_above_only: bool = false, name = "patch.above_only", unit = "",
        range = (None, None), choices = [], runtime = true;
    /// Image width the pixel sizes of patches refer to; patches scale with width/reference
    /// (0: sizes are used as given, unscaled).
    patch_reference_width: f64 = 320.0, name = "patch.reference_width", unit = "px",
        range = (Some(0.0), Some(10000.0)), choices = [], runtime = true;

    /// Minimum valid vectors per patch for its divergence to count.
    patch_min_vectors: i64 = 12, name = "patch.min_vectors", unit = "",
        range = (Some(3.0), Some(100000.0)), choices = [], runtime = true;
    /// FOE combination of the per-row/column sign-count zeros: "lines" (robust line fits,
    /// intersected; exact under rotation) or "mean" (the paper's average over rows).
    foe_method: String = "lines".into(), name = "foe.method", unit = "",
        range = (None, None), choices = ["lines", "mean"], runtime = true;
    /// Minimum mean sign consistency of the rows/columns (0.5 random, 1 a perfect single zero).
    foe_min_consistency: f64 = 0.75, name = "foe.min_consistency", unit = "",
        range = (Some(0.5), Some(1.0)), choices = [], runtime = true;
    /// Minimum rows and columns showing a sign change.
    foe_min_lines: i64 = 3, name = "foe.min_lines", unit = "",
        range = (Some(1.0), Some(10000.0)), choices = [], runtime = true;
    /// The FOE must lie at least this far inside the image.
    foe_border_margin: f64 = 0.0, name = "foe.border_margin", unit = "px",
        range = (Some(0.0), Some(10000.0)), choices = [], runtime = true;
    /// Track the FOE over time (smoothing + jump gate); off = the paper's per-frame estimate.
    foe_tracking: bool = false, name = "foe.tracking", unit = "",
        range = (None, None), choices = [], runtime = true;
    /// Tracking: smoothing factor (0 = no smoothing, 0.9 = heavy).
    foe_smoothing: f64 = 0.5, name = "foe.smoothing", unit = "",
        range = (Some(0.0), Some(0.99)), choices = [], runtime = true;
    /// Tracking: a jump larger than this is rejected for up to foe.gate_frames frames.
    foe_gate: f64 = 40.0, name = "foe.gate", unit = "px",
        range = (Some(0.0), Some(100000.0)), choices = [], runtime = true;
    /// Tracking: consecutive gated frames after which a jump is accepted.
    foe_gate_frames: i64 = 3, name = "foe.gate_frames", unit = "frames",
        range = (Some(0.0), Some(1000.0)), choices = [], runtime = true;
    /// Minimum fraction of valid grid vectors for an estimate.
    min_valid_fraction: f64 = 0.2, name = "min_valid_fraction", unit = "",
        range = (Some(0.0), Some(1.0)), choices = [], runtime = true;
    /// Largest frame interval that still forms a usable pair (a longer gap resets the pair).
    max_frame_interval: f64 = 0.5, name = "max_frame_interval", unit = "s",
        range = (Some(0.001), Some(60.0)), choices = [], runtime = true;
    /// Minimum geometric gain G of eq. 20 at a patch (small G: FOE too far off-axis).
    min_geometric_gain: f64 = 0.3, name = "min_geometric_gain", unit = "",
        range = (Some(0.01), Some(3.0)), choices = [], runtime = true;
    /// Whole-field estimator: reweighting passes of each plane's robust fit.
    field_irls_passes: i64 = 2, name = "field.irls_passes", unit = "",
        range = (Some(1.0), Some(20.0)), choices = [], runtime = true;
    /// Whole-field estimator: Tukey cut-off of the residual length, in robust σ.
    field_tukey_c: f64 = 4.685, name = "field.tukey_c", unit = "",
        range = (Some(1.5), Some(20.0)), choices = [], runtime = true;
    /// Whole-field estimator: least grid vectors a plane must explain to be used.
    field_min_vectors: i64 = 40, name = "field.min_vectors", unit = "",
        range = (Some(8.0), Some(1000000.0)), choices = [], runtime = true;
    /// Whole-field estimator: fit a second plane to the vectors the first leaves out (a visible
    /// floor, a box proud of the wall); the target is the plane in the path of travel.
    field_second_plane: bool = true, name = "field.second_plane", unit = "",
        range = (None, None), choices = [], runtime = true;
    /// Whole-field estimator: least fraction of the vectors near the translational FOE a plane
    /// must explain to count as being in the path.
    field_min_support: f64 = 0.2, name = "field.min_support", unit = "",
        range = (Some(0.0), Some(1.0)), choices = [], runtime = true;
    /// Whole-field estimator: fraction of the valid vectors, those nearest the translational
    /// FOE, over which the inverse depth of the surface ahead is measured locally.
    field_local_fraction: f64 = 0.1, name = "field.local_fraction", unit = "",
        range = (Some(0.01), Some(1.0)), choices = [], runtime = true;
    /// Whole-field estimator: the local inverse depth ahead replaces the target plane's when
    /// they differ by more than this many standard errors (a box proud of a wall; 0: always
    /// the local one, which is noisier on a flat wall).
    field_local_threshold: f64 = 3.0, name = "field.local_threshold", unit = "",
        range = (Some(0.0), Some(1000.0)), choices = [], runtime = true;
    /// Whole-field estimator: most grid vectors fitted; beyond it every s-th vector in each
    /// direction (their LK windows overlap; at 640×480 every 3rd in each direction: 1,300 of
    /// 12,288, τ median error 0.4 → 0.5 %, at a third of the cost).
    field_max_vectors: i64 = 2000, name = "field.max_vectors", unit = "",
        range = (Some(100.0), Some(10000000.0)), choices = [], runtime = true;
    /// Whole-field estimator: exponential smoothing of the motion parameters between frames
    /// (0 = off: the raw per-frame fit; 0.5 halves the noise at ~1 frame of lag).
    field_smoothing: f64 = 0.0, name = "field.smoothing", unit = "",
        range = (Some(0.0), Some(0.99)), choices = [], runtime = true;

    // ───────────────────────────── camera and motion model (eq. 20) ─────────────────────────────
    /// Fallback focal length fx when no camera_info arrives (0: from camera.hfov).
    camera_fx: f64 = 0.0, name = "camera.fx", unit = "px",
        range = (Some(0.0), Some(1e6)), choices = [], runtime = false;
    /// Fallback focal length fy (0: equal to fx).
    camera_fy: f64 = 0.0, name = "camera.fy", unit = "px",
        range = (Some(0.0), Some(1e6)), choices = [], runtime = false;
    /// Fallback principal point x (negative: image centre).
    camera_cx: f64 = -1.0, name = "camera.cx", unit = "px",
        range = (Some(-1.0), Some(1e6)), choices = [], runtime = false;
    /// Fallback principal point y (negative: image centre).
    camera_cy: f64 = -1.0, name = "camera.cy", unit = "px",
        range = (Some(-1.0), Some(1e6)), choices = [], runtime = false;
    /// Fallback horizontal field of view, used when camera.fx is 0.
    camera_hfov: f64 = 60.0, name = "camera.hfov", unit = "deg",
        range = (Some(1.0), Some(179.0)), choices = [], runtime = false;
    /// The images are rectified (image_rect): take fx, fy, cx, cy from camera_info's P and ignore
    /// its distortion D. Off (image_raw): K and D, and the flow is undistorted before the
    /// whole-field fit and the τ geometry.
    camera_rectified: bool = false, name = "camera.rectified", unit = "",
        range = (None, None), choices = [], runtime = false;
    /// Camera translation ratio α = t_x/t_z (eq. 5/7; 0 for a forward camera).
    motion_alpha: f64 = 0.0, name = "motion.alpha", unit = "",
        range = (Some(-10.0), Some(10.0)), choices = [], runtime = true;
    /// Camera translation ratio β = t_y/t_z (eq. 5/8; 0 for a forward camera).
    motion_beta: f64 = 0.0, name = "motion.beta", unit = "",
        range = (Some(-10.0), Some(10.0)), choices = [], runtime = true;
    /// γ = t_z / robot speed (eq. 5; 1 for a forward camera).
    motion_gamma: f64 = 1.0, name = "motion.gamma", unit = "",
        range = (Some(0.01), Some(10.0)), choices = [], runtime = true;
    /// Assumed surface slant a of Z = Z0 + aX + bY (eq. 3; 0 = fronto-parallel).
    surface_slant_a: f64 = 0.0, name = "surface.slant_a", unit = "",
        range = (Some(-10.0), Some(10.0)), choices = [], runtime = true;
    /// Assumed surface tilt b of Z = Z0 + aX + bY (eq. 3; 0 = fronto-parallel).
    surface_slant_b: f64 = 0.0, name = "surface.slant_b", unit = "",
        range = (Some(-10.0), Some(10.0)), choices = [], runtime = true;

    // ───────────────────────────── Lucas–Kanade optical flow (vision::lk) ─────────────────────────────
    /// Grid spacing of the flow field over the whole image.
    lk_grid_step: i64 = 5, name = "lk.grid_step", unit = "px",
        range = (Some(1.0), Some(64.0)), choices = [], runtime = true;
    /// Most points of that grid (on the image as lk.max_image_pixels leaves it): a larger image
    /// gets the smallest step ≥ lk.grid_step that keeps within it (12,800: 640×480 keeps step
    /// 5, 12,288 points; 800×600 gets step 7; 1280×720 at full resolution step 9, 11,440
    /// points instead of 36,864, measured the same τ errors), so the work per frame stops
    /// growing with the resolution. 0: no bound.
    lk_max_grid_points: i64 = 12800, name = "lk.max_grid_points", unit = "",
        range = (Some(0.0), Some(1e8)), choices = [], runtime = true;
    /// Largest image the flow (and everything after it) is computed on, pixels: a larger frame
    /// is reduced by area by the smallest power of two that fits (vision::scale; never below
    /// 32 px a side). 524,288 (2^19): up to 800×600 as they come, 1280×720 and 1920×1080
    /// halved (640×360, 960×540); 262,144 also halves 640×480 (to 320×240: 0.5× the time, τ a
    /// few tenths of a percent worse, README "Flow and pipeline speed"). FOE, patches and flow
    /// are reported in the input image's pixels; lk.* sizes are in the reduced image's. 0:
    /// always full resolution.
    lk_max_image_pixels: i64 = 524288, name = "lk.max_image_pixels", unit = "px",
        range = (Some(0.0), Some(1e9)), choices = [], runtime = true;
    /// LK window side (odd; an even value is rounded up).
    lk_window_size: i64 = 15, name = "lk.window_size", unit = "px",
        range = (Some(3.0), Some(63.0)), choices = [], runtime = true;
    /// Pyramid levels including full resolution (max displacement ≈ window/2·2^(levels−1)).
    lk_pyramid_levels: i64 = 3, name = "lk.pyramid_levels", unit = "",
        range = (Some(1.0), Some(8.0)), choices = [], runtime = true;
    /// Iteration limit of LK per pyramid level.
    lk_max_iterations: i64 = 10, name = "lk.max_iterations", unit = "",
        range = (Some(1.0), Some(100.0)), choices = [], runtime = true;
    /// LK stops iterating when the update is shorter than this.
    lk_epsilon: f64 = 0.01, name = "lk.epsilon", unit = "px",
        range = (Some(1e-5), Some(1.0)), choices = [], runtime = true;
    /// Least λ_min of the window's gradient tensor / window area, (grey level/px)² on 0..255.
    lk_min_eigenvalue: f64 = 1e-3, name = "lk.min_eigenvalue", unit = "(1/px)^2",
        range = (Some(0.0), Some(1e4)), choices = [], runtime = true;
    /// Spacing of the dense flow in divergence patches at patch.reference_width, scaled with
    /// the image like the patches (rounded; 4 px at 640 wide): every patch gets the same ~21×21
    /// vectors at any resolution. 2 measured as accurate as 1 at 320×240 (replayed
    /// looming_wall/floor_wall: same τ errors); 4 at 320×240 aborted 1 of 100 closed-loop trials.
    lk_patch_step: i64 = 2, name = "lk.patch_step", unit = "px",
        range = (Some(1.0), Some(8.0)), choices = [], runtime = true;
    /// Largest mean absolute residual of a valid flow vector (grey levels on 0..255), over the window's central block |x − x_k|, |y − y_k| ≤ ⌊r/2⌋ (7 × 7 pixels of the default window).
    lk_max_residual: f64 = 20.0, name = "lk.max_residual", unit = "",
        range = (Some(0.1), Some(255.0)), choices = [], runtime = true;
    /// Instruction-set tier of the LK solver, the pyramid and the image decoder: "auto" (the
    /// kernel measured fastest on this CPU at start-up, about 8 ms once, logged; within 25 % the narrower (kernels may differ in the last bits in a closed loop: a stable choice keeps runs reproducible);
    /// the widest is not assumed fastest), or force "portable" (no SIMD), "avx2" or "avx512"
    /// (AVX-512 LK, AVX2 pyramid and decoder) on x86-64, "neon" on AArch64. A tier the CPU lacks falls back to the next
    /// narrower one (a tier of the other architecture to portable). The kernel in use and the timings: /diagnostics key lk_kernel.
    lk_kernel: String = "auto".into(), name = "lk.kernel", unit = "",
        range = (None, None), choices = ["auto", "portable", "avx2", "avx512", "neon"], runtime = true;
    /// Threads of the LK grid solver: each pyramid level's grid rows split into this many
    /// bands (at least 16 grid rows each), for latency on multi-core robot computers; the flow
    /// is the same to the bit at any count. The pyramid, patches and fit stay on the calling
    /// thread.
    lk_threads: i64 = 1, name = "lk.threads", unit = "",
        range = (Some(1.0), Some(64.0)), choices = [], runtime = true;

    // ───────────────────────────── node: ROS interface (src/ros/) ─────────────────────────────
    /// Publish geometry_msgs/TwistStamped on cmd_vel instead of Twist (as Nav2; Jazzy's diff_drive_controller wants stamped).
    enable_stamped_cmd_vel: bool = false, name = "enable_stamped_cmd_vel", unit = "",
        range = (None, None), choices = [], runtime = false;
    /// header.frame_id of a stamped cmd_vel.
    cmd_vel_frame_id: String = "base_link".into(), name = "cmd_vel_frame_id", unit = "",
        range = (None, None), choices = [], runtime = true;
    /// Subscribe the image's /compressed topic (sensor_msgs/CompressedImage, JPEG or PNG) instead of the raw image.
    use_compressed: bool = false, name = "use_compressed", unit = "",
        range = (None, None), choices = [], runtime = false;
    /// Subscribe odometry (nav_msgs/Odometry) for the measured forward speed.
    use_odometry: bool = false, name = "use_odometry", unit = "",
        range = (None, None), choices = [], runtime = false;
    /// Publish ~/debug_image (rgb8: the frame with a subsampled flow arrow field coloured by validity, FOE and heading (an arrow at the border when off the image), divergence patches, τ, state and reason). Drawn only while a subscriber is matched, at most debug_image_rate per second.
    publish_debug_image: bool = false, name = "publish_debug_image", unit = "",
        range = (None, None), choices = [], runtime = true;
    /// Most ~/debug_image renders per second (0: every frame); frames in between are not drawn.
    debug_image_rate: f64 = 5.0, name = "debug_image_rate", unit = "Hz",
        range = (Some(0.0), Some(100.0)), choices = [], runtime = true;
    /// Period of the /diagnostics status.
    diagnostics_period: f64 = 1.0, name = "diagnostics_period", unit = "s",
        range = (Some(0.05), Some(60.0)), choices = [], runtime = true;
    /// History depth of the image and camera_info subscriptions (keep last N).
    image_qos_depth: i64 = 5, name = "image_qos.depth", unit = "",
        range = (Some(1.0), Some(100.0)), choices = [], runtime = false;
    /// Reliability of the image subscriptions; best_effort also hears reliable drivers, reliable hears only reliable ones.
    image_qos_reliability: String = "best_effort".into(), name = "image_qos.reliability", unit = "",
        range = (None, None), choices = ["best_effort", "reliable"], runtime = false;
}

impl Params {
    /// Sets one parameter from a ROS value: type, finiteness, range and choice checks, then the
    /// cross-parameter checks; on any error the old value is kept.
    pub fn set(&mut self, name: &str, value: &ParamValue) -> Result<(), ParamError> {
        let spec = Self::spec(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        check_value(spec, value)?;
        let mut next = self.clone();
        next.store(name, value)?;
        next.validate()?;
        *self = next;
        Ok(())
    }

    /// Like [`Params::set`], but refuses parameters that are read-only at run time.
    pub fn set_at_runtime(&mut self, name: &str, value: &ParamValue) -> Result<(), ParamError> {
        let spec = Self::spec(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        if !spec.runtime {
            return Err(ParamError::ReadOnly(name.to_string()));
        }
        self.set(name, value)
    }

    /// Sets several parameters atomically: all or none.
    pub fn set_all(&mut self, values: &[(String, ParamValue)]) -> Result<(), ParamError> {
        let mut next = self.clone();
        for (n, v) in values {
            let spec = Self::spec(n).ok_or_else(|| ParamError::Unknown(n.clone()))?;
            check_value(spec, v)?;
            next.store(n, v)?;
        }
        next.validate()?;
        *self = next;
        Ok(())
    }

    pub fn spec(name: &str) -> Option<&'static ParamSpec> {
        Self::specs().iter().find(|s| s.name == name)
    }

    /// Cross-parameter consistency (each value is already within its own range).
    pub fn validate(&self) -> Result<(), ParamError> {
        for s in Self::specs() {
            let v = self.get(s.name).expect("every spec has a field");
            check_value(s, &v)?;
        }
        if self.patch_layout == "custom" && self.patch_angles.len() != self.patch_count as usize {
            return Err(ParamError::Inconsistent(format!(
                "patch.count = {} but patch.angles has {} entries",
                self.patch_count,
                self.patch_angles.len()
            )));
        }
        if self.min_drive_speed > self.max_speed {
            return Err(ParamError::Inconsistent(format!(
                "min_drive_speed {} exceeds max_speed {}",
                self.min_drive_speed, self.max_speed
            )));
        }
        if self.min_speed > self.max_speed {
            return Err(ParamError::Inconsistent(format!(
                "min_speed {} exceeds max_speed {}",
                self.min_speed, self.max_speed
            )));
        }
        Ok(())
    }

    /// Parses a value written as on the command line (`-p name:=value`), with YAML scalar
    /// rules as ROS 2 does (`1` integer, `1.0` double, `true` bool, `[1.0, 2.0]` array, else
    /// string), then converts to the parameter's declared type where that is lossless.
    pub fn parse_value(name: &str, text: &str) -> Result<ParamValue, ParamError> {
        let y: serde_yaml::Value = serde_yaml::from_str(text)
            .unwrap_or_else(|_| serde_yaml::Value::String(text.to_string()));
        let v = yaml_to_value(name, &y)?;
        Ok(coerce(name, v))
    }

    /// Applies a ROS 2 parameters file (`node: ros__parameters: {...}`; keys `/**`, the node's
    /// name or its fully qualified name, `/**/name`). Nested maps become dotted names. As in
    /// rclcpp, a key this node does not declare is ignored (a robot-wide `/**` section holds
    /// other nodes' parameters); it is returned as a warning, with a "did you mean" for a near
    /// miss of a known name, so a typo does not pass silently. Type and range errors refuse the
    /// whole file (all or nothing).
    pub fn apply_yaml(
        &mut self,
        text: &str,
        node_name: &str,
        namespace: &str,
    ) -> Result<Vec<String>, ParamError> {
        let doc: serde_yaml::Value =
            serde_yaml::from_str(text).map_err(|e| ParamError::File(e.to_string()))?;
        let map = doc
            .as_mapping()
            .ok_or_else(|| ParamError::File("top level is not a map".into()))?;
        let ns = namespace.trim_end_matches('/');
        let fq = format!("{ns}/{node_name}");
        let mut values = Vec::new();
        for (k, v) in map {
            let key = k.as_str().unwrap_or_default();
            let matches = key == "/**"
                || key == node_name
                || key == format!("/{node_name}")
                || key == fq
                || key == format!("/**/{node_name}");
            if !matches {
                continue;
            }
            let inner = v
                .get("ros__parameters")
                .ok_or_else(|| ParamError::File(format!("'{key}' has no ros__parameters")))?;
            flatten("", inner, &mut values)?;
        }
        let mut typed = Vec::with_capacity(values.len());
        let mut warnings = Vec::new();
        for (n, y) in values {
            if Self::spec(&n).is_none() && n != "use_sim_time" {
                warnings.push(Self::unknown_note(&n));
                continue;
            }
            if n == "use_sim_time" {
                continue;
            }
            let v = yaml_to_value(&n, &y)?;
            typed.push((n.clone(), coerce(&n, v)));
        }
        self.set_all(&typed)?;
        Ok(warnings)
    }

    /// "unknown parameter 'x' ignored", with "did you mean 'y'?" for a near miss.
    pub fn unknown_note(name: &str) -> String {
        match Self::suggest(name) {
            Some(s) => format!("unknown parameter '{name}' ignored (did you mean '{s}'?)"),
            None => format!("unknown parameter '{name}' ignored (not a parameter of this node)"),
        }
    }

    /// The known parameter `name` most likely meant: the same last component in another
    /// group (`grid_step` → `lk.grid_step`), or within 2 edits (`gian` → `gain`).
    pub fn suggest(name: &str) -> Option<&'static str> {
        let leaf = |n: &str| n.rsplit('.').next().unwrap_or(n).to_string();
        let specs = Self::specs();
        if let Some(s) = specs.iter().find(|s| leaf(s.name) == leaf(name)) {
            return Some(s.name);
        }
        specs
            .iter()
            .map(|s| (edit_distance(s.name, name), s.name))
            .filter(|(d, _)| *d <= 2)
            .min_by_key(|(d, _)| *d)
            .map(|(_, n)| n)
    }

    /// All parameters as a ROS 2 parameters file (the content of config/flow_docking.yaml).
    pub fn to_yaml(&self) -> String {
        let mut out = String::from(
            "# flow_docking parameters (generated from src/params.rs by `flow_docking params`).\n\
             # Units are SI; see README \"Parameters\" for each one's meaning and range.\n/**:\n  ros__parameters:\n",
        );
        let mut open: Vec<&str> = Vec::new();
        for s in Self::specs() {
            let parts: Vec<&str> = s.name.split('.').collect();
            let (groups, leaf) = parts.split_at(parts.len() - 1);
            let common = open.iter().zip(groups).take_while(|(a, b)| a == b).count();
            open.truncate(common);
            for g in &groups[common..] {
                out += &format!("{}{}:\n", "  ".repeat(2 + open.len()), g);
                open.push(g);
            }
            let v = self.get(s.name).expect("spec has a field");
            out += &format!(
                "{}{}: {}   # {}\n",
                "  ".repeat(2 + open.len()),
                leaf[0],
                v,
                one_line(s)
            );
        }
        out
    }

    /// The README's parameter table (Markdown).
    pub fn markdown_table(&self) -> String {
        let mut out = String::from(
            "| parameter | type | default | unit | range | run time | meaning |\n|---|---|---|---|---|---|---|\n",
        );
        for s in Self::specs() {
            let v = self.get(s.name).expect("spec has a field");
            let range = if !s.choices.is_empty() {
                s.choices.join(" / ")
            } else {
                match (s.min, s.max) {
                    (Some(a), Some(b)) => format!("{a} … {b}"),
                    (Some(a), None) => format!("≥ {a}"),
                    (None, Some(b)) => format!("≤ {b}"),
                    (None, None) => String::new(),
                }
            };
            out += &format!(
                "| `{}` | {} | `{}` | {} | {} | {} | {} |\n",
                s.name,
                s.kind.ros_name(),
                v,
                s.unit,
                range,
                if s.runtime { "yes" } else { "no" },
                s.doc.trim().replace('|', "\\|")
            );
        }
        out
    }
}

fn one_line(s: &ParamSpec) -> String {
    let d = s.doc.trim();
    // First sentence: up to ". " followed by a capital letter (so "eq. 26" does not end it).
    let b = d.as_bytes();
    let end = (0..b.len().saturating_sub(2))
        .find(|&i| b[i] == b'.' && b[i + 1] == b' ' && b[i + 2].is_ascii_uppercase())
        .unwrap_or(d.len());
    let first = d[..end].trim_end_matches('.');
    if s.unit.is_empty() {
        first.to_string()
    } else {
        format!("[{}] {}", s.unit, first)
    }
}

fn check_value(spec: &ParamSpec, v: &ParamValue) -> Result<(), ParamError> {
    let name = spec.name.to_string();
    let check_num = |x: f64| -> Result<(), ParamError> {
        if !x.is_finite() {
            return Err(ParamError::NotFinite(name.clone()));
        }
        let below = spec.min.is_some_and(|m| x < m);
        let above = spec.max.is_some_and(|m| x > m);
        if below || above {
            return Err(ParamError::Range {
                name: name.clone(),
                value: fmt_f64(x),
                min: spec.min.map_or("-inf".into(), fmt_f64),
                max: spec.max.map_or("inf".into(), fmt_f64),
            });
        }
        Ok(())
    };
    match (spec.kind, v) {
        (ParamKind::Double, ParamValue::Double(x)) => check_num(*x),
        (ParamKind::Double, ParamValue::Int(i)) => check_num(*i as f64),
        (ParamKind::Int, ParamValue::Int(i)) => check_num(*i as f64),
        (ParamKind::Bool, ParamValue::Bool(_)) => Ok(()),
        (ParamKind::Str, ParamValue::Str(s)) => {
            if spec.choices.is_empty() || spec.choices.contains(&s.as_str()) {
                Ok(())
            } else {
                Err(ParamError::Choice {
                    name,
                    value: s.clone(),
                    choices: spec.choices,
                })
            }
        }
        (ParamKind::DoubleArray, ParamValue::DoubleArray(a)) => {
            a.iter().try_for_each(|&x| check_num(x))
        }
        (k, v) => Err(ParamError::Type {
            name,
            expected: k.ros_name(),
            got: v.to_string(),
        }),
    }
}

/// Converts an integer given for a double (or an integer array for a double array) to the
/// declared type, as `ros2 param set` users expect.
fn coerce(name: &str, v: ParamValue) -> ParamValue {
    match (Params::spec(name).map(|s| s.kind), v) {
        (Some(ParamKind::Double), ParamValue::Int(i)) => ParamValue::Double(i as f64),
        (_, v) => v,
    }
}

fn yaml_to_value(name: &str, y: &serde_yaml::Value) -> Result<ParamValue, ParamError> {
    use serde_yaml::Value as Y;
    let bad = || ParamError::File(format!("parameter '{name}': unsupported value {y:?}"));
    Ok(match y {
        Y::Bool(b) => ParamValue::Bool(*b),
        Y::Number(n) if n.is_i64() => ParamValue::Int(n.as_i64().ok_or_else(bad)?),
        Y::Number(n) => ParamValue::Double(n.as_f64().ok_or_else(bad)?),
        Y::String(s) => ParamValue::Str(s.clone()),
        Y::Sequence(items) => {
            let mut out = Vec::with_capacity(items.len());
            for it in items {
                out.push(match it {
                    Y::Number(n) => n.as_f64().ok_or_else(bad)?,
                    _ => return Err(bad()),
                });
            }
            ParamValue::DoubleArray(out)
        }
        _ => return Err(bad()),
    })
}

fn flatten(
    prefix: &str,
    y: &serde_yaml::Value,
    out: &mut Vec<(String, serde_yaml::Value)>,
) -> Result<(), ParamError> {
    let map = y
        .as_mapping()
        .ok_or_else(|| ParamError::File(format!("'{prefix}' is not a map")))?;
    for (k, v) in map {
        let k = k
            .as_str()
            .ok_or_else(|| ParamError::File("non-string key".into()))?;
        let name = if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        };
        if v.is_mapping() {
            flatten(&name, v, out)?;
        } else {
            out.push((name, v.clone()));
        }
    }
    Ok(())
}

/// Levenshtein distance (for "did you mean").
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_yaml() {
        let p = Params::default();
        p.validate().unwrap();
        let yaml = p.to_yaml();
        let mut q = Params {
            gain: 123.0,
            ..Params::default()
        };
        q.apply_yaml(&yaml, "flow_docking", "/").unwrap();
        assert_eq!(p, q);
    }

    #[test]
    fn set_validates_and_keeps_old_value() {
        let mut p = Params::default();
        p.set("divergence_ref", &ParamValue::Double(1.2)).unwrap();
        assert_eq!(p.divergence_ref, 1.2);
        assert!(matches!(
            p.set("divergence_ref", &ParamValue::Double(-1.0)),
            Err(ParamError::Range { .. })
        ));
        assert!(matches!(
            p.set("divergence_ref", &ParamValue::Double(f64::NAN)),
            Err(ParamError::NotFinite(_))
        ));
        assert!(matches!(
            p.set("divergence_ref", &ParamValue::Str("x".into())),
            Err(ParamError::Type { .. })
        ));
        assert!(matches!(
            p.set("nope", &ParamValue::Int(1)),
            Err(ParamError::Unknown(_))
        ));
        assert!(matches!(
            p.set("estimator", &ParamValue::Str("left".into())),
            Err(ParamError::Choice { .. })
        ));
        assert!(matches!(
            p.set_at_runtime("autostart", &ParamValue::Bool(true)),
            Err(ParamError::ReadOnly(_))
        ));
        assert_eq!(p.divergence_ref, 1.2);
        // An integer for a double is accepted, as ROS users type it.
        p.set("gain", &ParamValue::Int(2)).unwrap();
        assert_eq!(p.gain, 2.0);
    }

    #[test]
    fn parse_command_line_values() {
        assert_eq!(
            Params::parse_value("gain", "1").unwrap(),
            ParamValue::Double(1.0)
        );
        assert_eq!(
            Params::parse_value("foe_lost_frames", "7").unwrap(),
            ParamValue::Int(7)
        );
        assert_eq!(
            Params::parse_value("autostart", "true").unwrap(),
            ParamValue::Bool(true)
        );
        assert_eq!(
            Params::parse_value("estimator", "centre").unwrap(),
            ParamValue::Str("centre".into())
        );
        assert_eq!(
            Params::parse_value("patch.angles", "[45, 135.0]").unwrap(),
            ParamValue::DoubleArray(vec![45.0, 135.0])
        );
    }

    #[test]
    fn params_file_node_matching_and_errors() {
        let text = "other_node:\n  ros__parameters:\n    gain: 9.0\nflow_docking:\n  ros__parameters:\n    gain: 2.5\n    patch:\n      size: 30.0\n";
        let mut p = Params::default();
        p.apply_yaml(text, "flow_docking", "/").unwrap();
        assert_eq!(p.gain, 2.5);
        assert_eq!(p.patch_size, 30.0);
        // A key this node does not know is ignored with a warning (a near miss named).
        let typo =
            "/**:\n  ros__parameters:\n    gian: 1.0\n    other_node_key: 3\n    grid_step: 4\n";
        let w = p.apply_yaml(typo, "flow_docking", "/").unwrap();
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(w[0].contains("did you mean 'gain'"), "{w:?}");
        assert!(w[1].contains("not a parameter of this node"), "{w:?}");
        assert!(w[2].contains("did you mean 'lk.grid_step'"), "{w:?}");
        assert_eq!(p.gain, 2.5, "ignored keys change nothing");
        let bad = "/**:\n  ros__parameters:\n    gain: -4.0\n    max_speed: 0.2\n";
        assert!(p.apply_yaml(bad, "flow_docking", "/").is_err());
        assert_eq!(p.max_speed, Params::default().max_speed, "all-or-nothing");
    }
}
