//! ROS 2 type names of the message structs in [`crate::msgs`] and their `ros2_client::Message`
//! impls. msgs.rs stays DDS-free; this is the only place the two meet.
//!
//! DDS type names follow the rosidl convention `pkg::msg::dds_::Type_` (Cyclone DDS checks
//! them when matching; RustDDS matches on the topic name only, so a wrong name here would only
//! show with a foreign peer — the Cyclone interop test catches it).

use ros2_client::{Message, MessageTypeName, ServiceTypeName};

use crate::msgs;

/// A message struct with its ROS 2 interface name.
pub trait RosMessage: Message + 'static {
    /// ROS package, e.g. `sensor_msgs`.
    const PACKAGE: &'static str;
    /// Type name inside the package, e.g. `Image`.
    const NAME: &'static str;

    fn type_name() -> MessageTypeName {
        MessageTypeName::new(Self::PACKAGE, Self::NAME)
    }

    /// The DDS type name on the wire, e.g. `sensor_msgs::msg::dds_::Image_`.
    fn dds_type_name() -> String {
        Self::type_name().dds_msg_type()
    }
}

macro_rules! ros_message {
    ($($ty:ty => $pkg:literal / $name:literal),* $(,)?) => {
        $(
            impl Message for $ty {}
            impl RosMessage for $ty {
                const PACKAGE: &'static str = $pkg;
                const NAME: &'static str = $name;
            }
        )*
    };
}

ros_message! {
    msgs::Image => "sensor_msgs" / "Image",
    msgs::CompressedImage => "sensor_msgs" / "CompressedImage",
    msgs::CameraInfo => "sensor_msgs" / "CameraInfo",
    msgs::Odometry => "nav_msgs" / "Odometry",
    msgs::Twist => "geometry_msgs" / "Twist",
    msgs::TwistStamped => "geometry_msgs" / "TwistStamped",
    msgs::Float64 => "std_msgs" / "Float64",
    msgs::Clock => "rosgraph_msgs" / "Clock",
    msgs::DiagnosticArray => "diagnostic_msgs" / "DiagnosticArray",
    msgs::DockingStatus => "flow_docking_msgs" / "DockingStatus",
    msgs::Log => "rcl_interfaces" / "Log",
    msgs::TransitionEvent => "lifecycle_msgs" / "TransitionEvent",
    super::params_service::ParameterEvent => "rcl_interfaces" / "ParameterEvent",
}

impl Message for msgs::TriggerRequest {}
impl Message for msgs::TriggerResponse {}

/// std_srvs/srv/Trigger
pub fn trigger_service_type() -> ServiceTypeName {
    ServiceTypeName::new("std_srvs", "Trigger")
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustdds::RepresentationIdentifier as Rep;
    use rustdds::serialization::{deserialize_from_cdr_with_rep_id, to_writer_with_rep_id};

    /// Serialises exactly as RustDDS's CDR data writer does (little endian, classic CDR).
    fn cdr<T: serde::Serialize>(v: &T) -> Vec<u8> {
        let mut out = Vec::new();
        to_writer_with_rep_id(&mut out, v, Rep::CDR_LE).unwrap();
        out
    }

    fn uncdr<T: serde::de::DeserializeOwned>(b: &[u8]) -> T {
        deserialize_from_cdr_with_rep_id::<T>(b, Rep::CDR_LE)
            .unwrap()
            .0
    }

    #[test]
    fn dds_type_names() {
        assert_eq!(
            msgs::Image::dds_type_name(),
            "sensor_msgs::msg::dds_::Image_"
        );
        assert_eq!(
            msgs::TwistStamped::dds_type_name(),
            "geometry_msgs::msg::dds_::TwistStamped_"
        );
        assert_eq!(
            msgs::Clock::dds_type_name(),
            "rosgraph_msgs::msg::dds_::Clock_"
        );
        assert_eq!(
            msgs::DockingStatus::dds_type_name(),
            "flow_docking_msgs::msg::dds_::DockingStatus_"
        );
    }

    #[test]
    fn image_data_is_a_length_prefixed_octet_block() {
        // sensor_msgs/Image CDR (little endian, as rosidl): header.stamp (i32,u32),
        // frame_id (u32 len incl. NUL, bytes, NUL), height, width, encoding, is_bigendian (u8),
        // pad to 4, step, data (u32 len + bytes).
        let img = msgs::Image {
            header: msgs::Header {
                stamp: msgs::Time { sec: 1, nanosec: 2 },
                frame_id: "c".into(),
            },
            height: 1,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 3,
            data: vec![7, 8, 9],
        };
        let b = cdr(&img);
        let mut expect: Vec<u8> = Vec::new();
        expect.extend(1i32.to_le_bytes());
        expect.extend(2u32.to_le_bytes());
        expect.extend(2u32.to_le_bytes());
        expect.extend(b"c\0");
        expect.extend([0, 0]); // pad to 4
        expect.extend(1u32.to_le_bytes());
        expect.extend(3u32.to_le_bytes());
        expect.extend(6u32.to_le_bytes());
        expect.extend(b"mono8\0");
        expect.push(0); // is_bigendian
        expect.extend([0]); // pad to 4 (offset 35 -> 36)
        expect.extend(3u32.to_le_bytes());
        expect.extend(3u32.to_le_bytes());
        expect.extend([7, 8, 9]);
        assert_eq!(b, expect);
        let back: msgs::Image = uncdr(&b);
        assert_eq!(back, img);
    }

    #[test]
    fn vga_rgb8_round_trip_is_fast() {
        let img = msgs::Image {
            header: msgs::Header::default(),
            height: 480,
            width: 640,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 1920,
            data: (0..640 * 480 * 3).map(|i| (i % 251) as u8).collect(),
        };
        let t = std::time::Instant::now();
        let b = cdr(&img);
        let back: msgs::Image = uncdr(&b);
        let el = t.elapsed();
        assert_eq!(back.data, img.data);
        assert_eq!(b.len(), 921_600 + 40 + 4);
        // A per-byte sequence visitor costs tens of ms here; the block path well under 10 ms
        // even in a loaded debug-info build.
        assert!(
            el.as_millis() < 50,
            "CDR round trip of 640x480 rgb8 took {el:?}"
        );
    }
}
