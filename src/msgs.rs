//! ROS 2 message types as plain serde structs, fields in `.msg` order (CDR is positional).
//!
//! No DDS here: `bag/` decodes these from recorded CDR and `ros/` sends them over DDS.
//! Fixed-size arrays longer than 32 use `serde-big-array` (CDR fixed arrays carry no length);
//! `uint8[]` payloads use `serde_bytes` so that CDR (de)serialises them as one block
//! (`uint32` length + bytes, the same wire format as a sequence of octets).

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// builtin_interfaces/msg/Time
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Seconds as f64.
    pub fn as_secs(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }

    /// From seconds (rounded to the nanosecond; negative times are allowed, nanosec stays in
    /// 0..1e9 as ROS requires). Non-finite input gives time zero.
    pub fn from_secs(s: f64) -> Self {
        if !s.is_finite() {
            return Self::default();
        }
        let total = (s * 1e9).round() as i128;
        let sec = total.div_euclid(1_000_000_000);
        let nanosec = total.rem_euclid(1_000_000_000) as u32;
        Self {
            sec: sec.clamp(i32::MIN as i128, i32::MAX as i128) as i32,
            nanosec,
        }
    }

    /// From nanoseconds since the epoch (e.g. a bag's log time).
    pub fn from_nanos(ns: i64) -> Self {
        Self {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }
}

/// std_msgs/msg/Header
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// sensor_msgs/msg/Image
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// sensor_msgs/msg/CompressedImage
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// sensor_msgs/msg/RegionOfInterest
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// sensor_msgs/msg/CameraInfo
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    /// Intrinsics of the raw image: K (fx = K[0], fy = K[4], cx = K[2], cy = K[5]) and the
    /// distortion model D, validated. Binning is honoured (the image is `width/binning_x`
    /// wide when binning_x > 1). See [`Self::camera_model`] for rectified images.
    pub fn intrinsics(&self) -> Result<crate::camera::Intrinsics, crate::camera::IntrinsicsError> {
        self.camera_model(false)
    }

    /// The camera model of the image this CameraInfo accompanies. A camera_info describes the
    /// *raw* (distorted) image by K and D; a rectified image (`image_rect`, published by
    /// image_proc with the same camera_info) is described by the projection matrix P
    /// (fx = P[0], fy = P[5], cx = P[2], cy = P[6]) without distortion. `rectified` selects
    /// which (a zero P falls back to K).
    pub fn camera_model(
        &self,
        rectified: bool,
    ) -> Result<crate::camera::Intrinsics, crate::camera::IntrinsicsError> {
        let bx = if self.binning_x > 1 {
            self.binning_x as f64
        } else {
            1.0
        };
        let by = if self.binning_y > 1 {
            self.binning_y as f64
        } else {
            1.0
        };
        let use_p = rectified && self.p[0] > 0.0 && self.p[5] > 0.0;
        let (fx, fy, cx, cy) = if use_p {
            (self.p[0], self.p[5], self.p[2], self.p[6])
        } else {
            (self.k[0], self.k[4], self.k[2], self.k[5])
        };
        let distortion = if rectified {
            crate::camera::Distortion::None
        } else {
            crate::camera::Distortion::from_camera_info(&self.distortion_model, &self.d)?
        };
        let k = crate::camera::Intrinsics {
            width: (self.width as f64 / bx) as u32,
            height: (self.height as f64 / by) as u32,
            fx: fx / bx,
            fy: fy / by,
            cx: cx / bx,
            cy: cy / by,
            distortion,
        };
        k.validate().map(|_| k)
    }

    /// The CameraInfo of intrinsics `k` (the renderer publishes it): K, P and D (plumb_bob
    /// zeros without distortion).
    pub fn from_intrinsics(header: Header, k: &crate::camera::Intrinsics) -> Self {
        use crate::camera::Distortion;
        let (distortion_model, d) = match k.distortion {
            Distortion::None => ("plumb_bob", vec![0.0; 5]),
            Distortion::Polynomial {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            } if k4 == 0.0 && k5 == 0.0 && k6 == 0.0 => ("plumb_bob", vec![k1, k2, p1, p2, k3]),
            Distortion::Polynomial {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            } => ("rational_polynomial", vec![k1, k2, p1, p2, k3, k4, k5, k6]),
            Distortion::Equidistant { k1, k2, k3, k4 } => ("equidistant", vec![k1, k2, k3, k4]),
        };
        Self {
            header,
            height: k.height,
            width: k.width,
            distortion_model: distortion_model.into(),
            d,
            k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        }
    }
}

/// geometry_msgs/msg/Vector3
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/msg/Point
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/msg/Quaternion
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// geometry_msgs/msg/Pose
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// geometry_msgs/msg/PoseWithCovariance
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        Self {
            pose: Pose::default(),
            covariance: [0.0; 36],
        }
    }
}

/// geometry_msgs/msg/Twist (REP-103: linear.x forward in m/s, angular.z counter-clockwise rad/s)
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

impl Twist {
    /// Pure forward motion at `speed` m/s.
    pub fn forward(speed: f64) -> Self {
        Self {
            linear: Vector3 {
                x: speed,
                y: 0.0,
                z: 0.0,
            },
            angular: Vector3::default(),
        }
    }
}

/// geometry_msgs/msg/TwistStamped
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// geometry_msgs/msg/TwistWithCovariance
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

impl Default for TwistWithCovariance {
    fn default() -> Self {
        Self {
            twist: Twist::default(),
            covariance: [0.0; 36],
        }
    }
}

/// nav_msgs/msg/Odometry
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

/// std_msgs/msg/Float64
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64 {
    pub data: f64,
}

/// rosgraph_msgs/msg/Clock
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    pub clock: Time,
}

/// rcl_interfaces/msg/Log (`/rosout`; levels DEBUG 10, INFO 20, WARN 30, ERROR 40, FATAL 50)
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Log {
    pub stamp: Time,
    pub level: u8,
    pub name: String,
    pub msg: String,
    pub file: String,
    pub function: String,
    pub line: u32,
}

/// diagnostic_msgs/msg/KeyValue
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// diagnostic_msgs/msg/DiagnosticStatus (level: OK=0, WARN=1, ERROR=2, STALE=3)
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

/// diagnostic_msgs/msg/DiagnosticArray
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

/// std_srvs/srv/Trigger request (empty: CDR carries one dummy byte, as rosidl generates).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerRequest {
    pub structure_needs_at_least_one_member: u8,
}

/// std_srvs/srv/Trigger response
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerResponse {
    pub success: bool,
    pub message: String,
}

/// flow_docking_msgs/msg/DockingStatus — our own message (msgs/msg/DockingStatus.msg).
/// Units: divergences in 1/s (> 0 expanding), times in s, speeds in m/s, distances in m,
/// FOE in pixels of the input image. NaN where a value is not available.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockingStatus {
    pub header: Header,
    /// Supervisor state: "idle", "approaching", "docked", "aborted".
    pub state: String,
    /// Reason code of the last state change or of the current command (see README).
    pub reason: String,
    /// Divergence the controller acts on (1/s).
    pub divergence: f64,
    pub divergence_ref: f64,
    pub tau: f64,
    pub tau_foe: f64,
    pub tau_centre: f64,
    pub divergence_foe: f64,
    pub divergence_centre: f64,
    pub foe_x: f64,
    pub foe_y: f64,
    pub foe_valid: bool,
    pub patch_divergence: Vec<f64>,
    pub valid_vectors: u32,
    pub total_vectors: u32,
    pub commanded_speed: f64,
    pub measured_speed: f64,
    pub standoff_estimate: f64,
    pub processing_ms: f64,
    /// Which estimate supplied `tau`: "field", "foe", "centre", "prediction" or "".
    pub tau_source: String,
    pub tau_field: f64,
    pub divergence_field: f64,
    /// Translational FOE (px; may lie outside the image).
    pub heading_x: f64,
    pub heading_y: f64,
    /// Gain k of the law in force (m/s).
    pub gain: f64,
}

/// builtin_interfaces/msg/Duration
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

impl Duration {
    /// From seconds (non-finite or negative input gives zero; saturates at i32::MAX s).
    pub fn from_secs(s: f64) -> Self {
        if !s.is_finite() || s <= 0.0 {
            return Self::default();
        }
        let t = Time::from_secs(s);
        Self {
            sec: t.sec,
            nanosec: t.nanosec,
        }
    }

    pub fn as_secs(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
}

/// An empty service request (`GetState`, `GetAvailableStates`, …): CDR carries one dummy byte,
/// as rosidl generates for a structure without members.
pub type EmptyRequest = TriggerRequest;

// ---- Actions: unique_identifier_msgs, action_msgs and flow_docking_msgs/action/Dock --------

/// unique_identifier_msgs/msg/UUID (16 raw bytes; a CDR fixed array has no length).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Uuid {
    pub uuid: [u8; 16],
}

impl Uuid {
    /// The all-zero id, which `CancelGoal` reads as "every goal".
    pub fn is_zero(&self) -> bool {
        self.uuid == [0; 16]
    }
}

/// action_msgs/msg/GoalInfo
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalInfo {
    pub goal_id: Uuid,
    pub stamp: Time,
}

/// action_msgs/msg/GoalStatus (`status` is one of the `goal_status` constants).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatus {
    pub goal_info: GoalInfo,
    pub status: i8,
}

/// The constants of action_msgs/msg/GoalStatus.
pub mod goal_status {
    pub const UNKNOWN: i8 = 0;
    pub const ACCEPTED: i8 = 1;
    pub const EXECUTING: i8 = 2;
    pub const CANCELING: i8 = 3;
    pub const SUCCEEDED: i8 = 4;
    pub const CANCELED: i8 = 5;
    pub const ABORTED: i8 = 6;
}

/// action_msgs/msg/GoalStatusArray
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatusArray {
    pub status_list: Vec<GoalStatus>,
}

/// action_msgs/srv/CancelGoal request
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CancelGoalRequest {
    pub goal_info: GoalInfo,
}

/// action_msgs/srv/CancelGoal response (`return_code`: see [`cancel_code`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CancelGoalResponse {
    pub return_code: i8,
    pub goals_canceling: Vec<GoalInfo>,
}

/// The constants of action_msgs/srv/CancelGoal's response.
pub mod cancel_code {
    pub const ERROR_NONE: i8 = 0;
    pub const ERROR_REJECTED: i8 = 1;
    pub const ERROR_UNKNOWN_GOAL_ID: i8 = 2;
    pub const ERROR_GOAL_TERMINATED: i8 = 3;
}

/// flow_docking_msgs/action/Dock goal (msgs/action/Dock.action; 0 = the node's parameter).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockGoal {
    pub standoff_distance: f64,
    pub divergence_ref: f64,
    pub max_speed: f64,
}

/// flow_docking_msgs/action/Dock result (`error_code`: see [`dock_error`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockResult {
    pub success: bool,
    pub error_code: u16,
    pub standoff_estimate: f64,
    pub reason: String,
}

/// The error codes of flow_docking_msgs/action/Dock's result.
pub mod dock_error {
    pub const NONE: u16 = 0;
    pub const ESTIMATION_LOST: u16 = 901;
    pub const STALE_INPUT: u16 = 902;
    pub const IMPLAUSIBLE_TAU: u16 = 903;
    pub const TIMEOUT: u16 = 904;
    pub const CANCELLED: u16 = 905;
    pub const UNKNOWN: u16 = 999;
}

/// flow_docking_msgs/action/Dock feedback
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockFeedback {
    pub state: String,
    pub reason: String,
    pub tau: f64,
    pub distance: f64,
    pub speed: f64,
    pub elapsed: Duration,
}

/// Dock_SendGoal request
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockSendGoalRequest {
    pub goal_id: Uuid,
    pub goal: DockGoal,
}

/// Dock_SendGoal response
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockSendGoalResponse {
    pub accepted: bool,
    pub stamp: Time,
}

/// Dock_GetResult request
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockGetResultRequest {
    pub goal_id: Uuid,
}

/// Dock_GetResult response (`status`: a [`goal_status`] constant).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockGetResultResponse {
    pub status: i8,
    pub result: DockResult,
}

/// Dock_FeedbackMessage (the feedback topic's message)
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DockFeedbackMessage {
    pub goal_id: Uuid,
    pub feedback: DockFeedback,
}

// ---- lifecycle_msgs ----------------------------------------------------------------------

/// lifecycle_msgs/msg/State
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LifecycleState {
    pub id: u8,
    pub label: String,
}

/// lifecycle_msgs/msg/Transition
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LifecycleTransition {
    pub id: u8,
    pub label: String,
}

/// lifecycle_msgs/msg/TransitionDescription
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransitionDescription {
    pub transition: LifecycleTransition,
    pub start_state: LifecycleState,
    pub goal_state: LifecycleState,
}

/// lifecycle_msgs/msg/TransitionEvent (`timestamp` in ns)
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransitionEvent {
    pub timestamp: u64,
    pub transition: LifecycleTransition,
    pub start_state: LifecycleState,
    pub goal_state: LifecycleState,
}

/// lifecycle_msgs/srv/ChangeState request
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ChangeStateRequest {
    pub transition: LifecycleTransition,
}

/// lifecycle_msgs/srv/ChangeState response
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ChangeStateResponse {
    pub success: bool,
}

/// lifecycle_msgs/srv/GetState response
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetStateResponse {
    pub current_state: LifecycleState,
}

/// lifecycle_msgs/srv/GetAvailableStates response
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetAvailableStatesResponse {
    pub available_states: Vec<LifecycleState>,
}

/// lifecycle_msgs/srv/GetAvailableTransitions response
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetAvailableTransitionsResponse {
    pub available_transitions: Vec<TransitionDescription>,
}
