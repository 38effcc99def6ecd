//! ROS 2 message definitions (`ros2msg` schema text) and type hashes for the types we record.
//!
//! rosbag2's MCAP storage stores each topic's type as a Schema record: name
//! `pkg/msg/Type`, encoding `ros2msg`, data = the type's `.msg` text followed, for every nested
//! type in depth-first order of first use, by a line of 80 `=`, `MSG: pkg/Type` and that type's
//! text. The texts below are the fields of the ROS 2 Jazzy interfaces in `.msg` order (comments
//! dropped), which is exactly what readers (rosbags, Foxglove, rosbag2) parse.
//!
//! The RIHS01 type hashes (REP-2011, written by Jazzy as `type_description_hash`) were computed
//! with the independent `rosbags` library (`Typestore.hash_rihs01`, ROS2_JAZZY store); a test in
//! `tests/bag_write.rs` recomputes them (and the definitions) there and fails when they drift.

/// One interface: its name as used inside definitions (`pkg/Type`), its text and the nested
/// types it uses.
struct Def {
    name: &'static str,
    text: &'static str,
    deps: &'static [&'static str],
}

const DEFS: &[Def] = &[
    Def {
        name: "builtin_interfaces/Time",
        text: "int32 sec\nuint32 nanosec\n",
        deps: &[],
    },
    Def {
        name: "std_msgs/Header",
        text: "builtin_interfaces/Time stamp\nstring frame_id\n",
        deps: &["builtin_interfaces/Time"],
    },
    Def {
        name: "sensor_msgs/Image",
        text: "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
        deps: &["std_msgs/Header"],
    },
    Def {
        name: "sensor_msgs/CompressedImage",
        text: "std_msgs/Header header\nstring format\nuint8[] data\n",
        deps: &["std_msgs/Header"],
    },
    Def {
        name: "sensor_msgs/RegionOfInterest",
        text: "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
        deps: &[],
    },
    Def {
        name: "sensor_msgs/CameraInfo",
        text: "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
        deps: &["std_msgs/Header", "sensor_msgs/RegionOfInterest"],
    },
    Def {
        name: "geometry_msgs/Vector3",
        text: "float64 x\nfloat64 y\nfloat64 z\n",
        deps: &[],
    },
    Def {
        name: "geometry_msgs/Point",
        text: "float64 x\nfloat64 y\nfloat64 z\n",
        deps: &[],
    },
    Def {
        name: "geometry_msgs/Quaternion",
        text: "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
        deps: &[],
    },
    Def {
        name: "geometry_msgs/Pose",
        text: "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
        deps: &["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    },
    Def {
        name: "geometry_msgs/PoseWithCovariance",
        text: "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
        deps: &["geometry_msgs/Pose"],
    },
    Def {
        name: "geometry_msgs/Twist",
        text: "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
        deps: &["geometry_msgs/Vector3"],
    },
    Def {
        name: "geometry_msgs/TwistWithCovariance",
        text: "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
        deps: &["geometry_msgs/Twist"],
    },
    Def {
        name: "geometry_msgs/TwistStamped",
        text: "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
        deps: &["std_msgs/Header", "geometry_msgs/Twist"],
    },
    Def {
        name: "nav_msgs/Odometry",
        text: "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
        deps: &[
            "std_msgs/Header",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/TwistWithCovariance",
        ],
    },
    Def {
        name: "std_msgs/Float64",
        text: "float64 data\n",
        deps: &[],
    },
    Def {
        name: "rosgraph_msgs/Clock",
        text: "builtin_interfaces/Time clock\n",
        deps: &["builtin_interfaces/Time"],
    },
    Def {
        name: "diagnostic_msgs/KeyValue",
        text: "string key\nstring value\n",
        deps: &[],
    },
    Def {
        name: "diagnostic_msgs/DiagnosticStatus",
        text: "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\ndiagnostic_msgs/KeyValue[] values\n",
        deps: &["diagnostic_msgs/KeyValue"],
    },
    Def {
        name: "diagnostic_msgs/DiagnosticArray",
        text: "std_msgs/Header header\ndiagnostic_msgs/DiagnosticStatus[] status\n",
        deps: &["std_msgs/Header", "diagnostic_msgs/DiagnosticStatus"],
    },
    Def {
        name: "flow_docking_msgs/DockingStatus",
        text: "std_msgs/Header header
string state
string reason
float64 divergence
float64 divergence_ref
float64 tau
float64 tau_foe
float64 tau_centre
float64 divergence_foe
float64 divergence_centre
float64 foe_x
float64 foe_y
bool foe_valid
float64[] patch_divergence
uint32 valid_vectors
uint32 total_vectors
float64 commanded_speed
float64 measured_speed
float64 standoff_estimate
float64 processing_ms
string tau_source
float64 tau_field
float64 divergence_field
float64 heading_x
float64 heading_y
float64 gain
",
        deps: &["std_msgs/Header"],
    },
];

/// Well-known type names (`pkg/msg/Type`) of the messages the bag code decodes.
pub const IMAGE: &str = "sensor_msgs/msg/Image";
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";

/// `pkg/msg/Type` (or `pkg/Type`) → `pkg/Type`.
fn short_name(type_name: &str) -> String {
    let parts: Vec<&str> = type_name.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", ty] => format!("{pkg}/{ty}"),
        _ => type_name.to_string(),
    }
}

fn find(name: &str) -> Option<&'static Def> {
    DEFS.iter().find(|d| d.name == name)
}

/// The full `ros2msg` schema text of `type_name` (`pkg/msg/Type`), with nested definitions, or
/// `None` for a type this crate does not know (the writer then stores an empty schema).
pub fn ros2msg_definition(type_name: &str) -> Option<String> {
    let root = find(&short_name(type_name))?;
    let mut order: Vec<&'static str> = Vec::new();
    fn visit(d: &'static Def, order: &mut Vec<&'static str>) {
        for dep in d.deps {
            if !order.contains(dep) {
                order.push(dep);
                if let Some(dd) = find(dep) {
                    visit(dd, order);
                }
            }
        }
    }
    visit(root, &mut order);
    let mut s = root.text.to_string();
    for name in order {
        let d = find(name)?;
        s.push_str(&"=".repeat(80));
        s.push_str("\nMSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(d.text);
    }
    Some(s)
}

/// RIHS01 type hash of a standard type (Jazzy), or "" when unknown (allowed by rosbag2).
pub fn type_hash(type_name: &str) -> &'static str {
    match type_name {
        "sensor_msgs/msg/Image" => {
            "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
        }
        "sensor_msgs/msg/CompressedImage" => {
            "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"
        }
        "sensor_msgs/msg/CameraInfo" => {
            "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
        }
        "nav_msgs/msg/Odometry" => {
            "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
        }
        "geometry_msgs/msg/Twist" => {
            "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
        }
        "geometry_msgs/msg/TwistStamped" => {
            "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
        }
        "std_msgs/msg/Float64" => {
            "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"
        }
        "rosgraph_msgs/msg/Clock" => {
            "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564"
        }
        "diagnostic_msgs/msg/DiagnosticArray" => {
            "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"
        }
        _ => "",
    }
}

/// Type names of every definition this module knows, as `pkg/msg/Type`.
pub fn known_types() -> Vec<String> {
    DEFS.iter()
        .filter_map(|d| d.name.split_once('/').map(|(p, t)| format!("{p}/msg/{t}")))
        .filter(|t| !t.starts_with("builtin_interfaces/"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Our DockingStatus definition is the interface package's `.msg`, comments dropped.
    #[test]
    fn docking_status_definition_is_the_msg_file() {
        let file = include_str!("../../msgs/msg/DockingStatus.msg");
        let fields: String = file
            .lines()
            .map(|l| l.split('#').next().unwrap().trim())
            .filter(|l| !l.is_empty())
            .map(|l| l.split_whitespace().collect::<Vec<_>>().join(" ") + "\n")
            .collect();
        assert_eq!(
            find("flow_docking_msgs/DockingStatus").unwrap().text,
            fields
        );
    }

    #[test]
    fn camera_info_definition_lists_nested_types_depth_first() {
        let d = ros2msg_definition(CAMERA_INFO).unwrap();
        let msgs: Vec<&str> = d.lines().filter_map(|l| l.strip_prefix("MSG: ")).collect();
        assert_eq!(
            msgs,
            [
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "sensor_msgs/RegionOfInterest"
            ]
        );
        assert!(d.starts_with("std_msgs/Header header\nuint32 height\n"));
        assert_eq!(d.matches(&"=".repeat(80)).count(), 3);
    }

    #[test]
    fn odometry_nests_every_geometry_type_once() {
        let d = ros2msg_definition("nav_msgs/msg/Odometry").unwrap();
        for t in [
            "geometry_msgs/Pose",
            "geometry_msgs/Vector3",
            "geometry_msgs/Quaternion",
        ] {
            assert_eq!(d.matches(&format!("MSG: {t}\n")).count(), 1, "{t}");
        }
        assert!(ros2msg_definition("foo_msgs/msg/Bar").is_none());
        assert!(type_hash(IMAGE).starts_with("RIHS01_"));
        assert_eq!(type_hash("foo_msgs/msg/Bar"), "");
    }
}
