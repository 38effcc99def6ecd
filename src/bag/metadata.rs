//! `metadata.yaml` of a rosbag2 directory (versions 1–9 read, version 8 written).
//!
//! Layout (key `rosbag2_bagfile_information`): `version`, `storage_identifier` (`mcap` or
//! `sqlite3`), `duration.nanoseconds`, `starting_time.nanoseconds_since_epoch`,
//! `message_count`, `topics_with_message_count[] {topic_metadata {name, type,
//! serialization_format, offered_qos_profiles, type_description_hash (v7+)}, message_count}`,
//! `compression_format`, `compression_mode`, `relative_file_paths[]`, `files[]` (v5+),
//! `custom_data` (v6+), `ros_distro` (v8+). `offered_qos_profiles` is a YAML string holding a
//! list up to v8 and a plain list from v9 on; both are accepted.
//!
//! We write version 8: the newest layout Humble, Iron and Jazzy all read (Humble ignores the
//! keys it does not know) and that the Python `rosbags` library reads and writes.

use serde::{Deserialize, Serialize};

/// Version of the layout this crate writes.
pub const WRITE_VERSION: u32 = 8;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Nanoseconds {
    #[serde(default)]
    pub nanoseconds: i64,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StartingTime {
    #[serde(default)]
    pub nanoseconds_since_epoch: i64,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TopicMetadata {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    #[serde(default = "cdr")]
    pub serialization_format: String,
    /// A YAML string (≤ v8) or a list (v9); kept as YAML.
    #[serde(default)]
    pub offered_qos_profiles: serde_yaml::Value,
    #[serde(default)]
    pub type_description_hash: String,
}

fn cdr() -> String {
    "cdr".into()
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TopicWithCount {
    pub topic_metadata: TopicMetadata,
    #[serde(default)]
    pub message_count: u64,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FileInfo {
    pub path: String,
    #[serde(default)]
    pub starting_time: StartingTime,
    #[serde(default)]
    pub duration: Nanoseconds,
    #[serde(default)]
    pub message_count: u64,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BagInfo {
    pub version: u32,
    pub storage_identifier: String,
    #[serde(default)]
    pub duration: Nanoseconds,
    #[serde(default)]
    pub starting_time: StartingTime,
    #[serde(default)]
    pub message_count: u64,
    #[serde(default)]
    pub topics_with_message_count: Vec<TopicWithCount>,
    #[serde(default)]
    pub compression_format: String,
    #[serde(default)]
    pub compression_mode: String,
    #[serde(default)]
    pub relative_file_paths: Vec<String>,
    #[serde(default)]
    pub files: Vec<FileInfo>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub custom_data: Option<serde_yaml::Value>,
    #[serde(default)]
    pub ros_distro: String,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MetadataFile {
    pub rosbag2_bagfile_information: BagInfo,
}

/// Errors reading `metadata.yaml`.
#[derive(Debug, thiserror::Error)]
pub enum MetadataError {
    #[error("metadata.yaml is not valid rosbag2 metadata: {0}")]
    Yaml(#[from] serde_yaml::Error),
}

impl BagInfo {
    /// Parses the text of a `metadata.yaml`.
    pub fn parse(text: &str) -> Result<BagInfo, MetadataError> {
        let f: MetadataFile = serde_yaml::from_str(text)?;
        let info = f.rosbag2_bagfile_information;
        if info.version > 9 {
            // Newer layouts have so far only added keys: read on, but say so.
            log::warn!("rosbag2 metadata version {} is newer than 9; reading it as version 9", info.version);
        }
        Ok(info)
    }

    /// Serialises as the text of a `metadata.yaml`.
    pub fn to_yaml(&self) -> String {
        let f = MetadataFile { rosbag2_bagfile_information: self.clone() };
        serde_yaml::to_string(&f).expect("metadata serialises")
    }
}

/// A ROS 2 QoS profile as rosbag2 records it per topic (enum values as in rmw: history
/// 1 = keep_last, 2 = keep_all; reliability 1 = reliable, 2 = best_effort; durability
/// 1 = transient_local, 2 = volatile; liveliness 1 = automatic).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QosProfile {
    pub history: u8,
    pub depth: u32,
    pub reliability: u8,
    pub durability: u8,
    pub liveliness: u8,
}

impl QosProfile {
    /// Reliable, volatile, keep-last 10 (ROS 2 default for topics).
    pub fn reliable() -> Self {
        Self { history: 1, depth: 10, reliability: 1, durability: 2, liveliness: 1 }
    }
    /// Best-effort, volatile, keep-last 5 (`rclcpp::SensorDataQoS`).
    pub fn sensor_data() -> Self {
        Self { history: 1, depth: 5, reliability: 2, durability: 2, liveliness: 1 }
    }
    /// Reliable, transient-local, keep-last 1 (latched, e.g. camera_info of some drivers).
    pub fn latched() -> Self {
        Self { history: 1, depth: 1, reliability: 1, durability: 1, liveliness: 1 }
    }
}

/// The version ≤ 8 string form of a list of profiles (a YAML list in a string), as rosbag2
/// writes it into metadata.yaml and into MCAP channel metadata `offered_qos_profiles`.
/// "Infinite" durations are rmw's 9223372036 s + 854775807 ns.
pub fn qos_profiles_yaml(profiles: &[QosProfile]) -> String {
    let mut s = String::new();
    for p in profiles {
        let inf = "\n    sec: 9223372036\n    nsec: 854775807";
        s.push_str(&format!(
            "- history: {}\n  depth: {}\n  reliability: {}\n  durability: {}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: {}\n  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false\n",
            p.history, p.depth, p.reliability, p.durability, p.liveliness
        ));
    }
    s.trim_end().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_v9_list_qos_and_v5_string_qos() {
        let v9 = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration:\n    nanoseconds: 5\n  starting_time:\n    nanoseconds_since_epoch: 7\n  message_count: 2\n  topics_with_message_count:\n    - topic_metadata:\n        name: /a\n        type: sensor_msgs/msg/Image\n        serialization_format: cdr\n        offered_qos_profiles:\n          - history: keep_last\n            depth: 1\n        type_description_hash: RIHS01_x\n      message_count: 2\n  compression_format: ''\n  compression_mode: ''\n  relative_file_paths:\n    - a_0.mcap\n  files: []\n  custom_data: ~\n  ros_distro: jazzy\n";
        let i = BagInfo::parse(v9).unwrap();
        assert_eq!(i.version, 9);
        assert_eq!(i.topics_with_message_count[0].topic_metadata.type_name, "sensor_msgs/msg/Image");
        assert!(i.topics_with_message_count[0].topic_metadata.offered_qos_profiles.is_sequence());
        let v5 = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n  relative_file_paths: [x_0.db3]\n  topics_with_message_count:\n    - topic_metadata: {name: /b, type: nav_msgs/msg/Odometry, serialization_format: cdr, offered_qos_profiles: \"- history: 3\\n  depth: 0\"}\n      message_count: 1\n";
        let i = BagInfo::parse(v5).unwrap();
        assert_eq!(i.storage_identifier, "sqlite3");
        assert!(i.topics_with_message_count[0].topic_metadata.offered_qos_profiles.is_string());
        assert!(BagInfo::parse("foo: 1").is_err());
    }

    #[test]
    fn written_yaml_reads_back() {
        let mut i = BagInfo { version: WRITE_VERSION, storage_identifier: "mcap".into(), ..Default::default() };
        i.topics_with_message_count.push(TopicWithCount {
            topic_metadata: TopicMetadata {
                name: "/cam".into(),
                type_name: "sensor_msgs/msg/Image".into(),
                serialization_format: "cdr".into(),
                offered_qos_profiles: serde_yaml::Value::String(qos_profiles_yaml(&[QosProfile::sensor_data()])),
                type_description_hash: String::new(),
            },
            message_count: 3,
        });
        let back = BagInfo::parse(&i.to_yaml()).unwrap();
        assert_eq!(back, i);
        let q: serde_yaml::Value =
            serde_yaml::from_str(back.topics_with_message_count[0].topic_metadata.offered_qos_profiles.as_str().unwrap())
                .unwrap();
        assert_eq!(q[0]["reliability"].as_u64(), Some(2));
        assert_eq!(q[0]["deadline"]["nsec"].as_u64(), Some(854775807));
    }
}
