//! The ROS 2 node: wires [`crate::pipeline::Pipeline`] to DDS (ros2-client over RustDDS).
//!
//! Holds no algorithm: frames in (Image / CompressedImage + CameraInfo, optional Odometry),
//! commands out (Twist / TwistStamped), plus `~/tau`, `~/status`, `/diagnostics`,
//! `~/debug_image`, the `~/start` / `~/stop` services and the standard parameter services
//! (`ros2 param get/set/list/describe`), all declared from [`crate::params::Params::specs`].
//!
//! * [`args`] — `--ros-args` (parameters, params files, remapping, namespace, node name, log
//!   level) and the ROS environment (`ROS_DOMAIN_ID`, localhost-only discovery).
//! * [`types`] — DDS type names of the message structs of [`crate::msgs`] and the
//!   `ros2_client::Message` impls (msgs.rs itself stays DDS-free).
//! * [`qos`] — the QoS profiles of every endpoint.
//! * [`service`] — the service server answering Fast DDS and Cyclone DDS clients alike.
//! * [`params_service`] — the six `rcl_interfaces` parameter services.
//! * [`node`] — the node itself.
//! * [`demo`] — `flow_docking demo`: the node plus a simulated camera and base over loopback DDS.

pub mod args;
pub mod debug_image;
pub mod dock_action;
pub mod lifecycle;
pub mod lifecycle_service;
pub mod node;
pub mod params_service;
pub mod qos;
pub mod rosout;
pub mod service;
pub mod sim_robot;
pub mod types;

/// env_logger filter for the node at `level`: RustDDS and ros2-client are quietened (RustDDS
/// warns on every fragmented datagram, i.e. on every camera frame).
pub fn log_filter(level: &str) -> String {
    // ros2-client's own ROS_DISTRO check warns on every start without a ROS install; the
    // node checks ROS_DISTRO itself (`node::check_ros_distro`).
    format!(
        "{level},rustdds=warn,rustdds::network::udp_sender=error,ros2_client=warn,ros2_client::distributions=error"
    )
}
