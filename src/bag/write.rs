//! rosbag2 writer: one MCAP file plus `metadata.yaml`, readable by `ros2 bag` (Humble and later),
//! the Python `rosbags` library, Foxglove and our own reader.
//!
//! What rosbag2's MCAP storage plugin writes, and so do we: header profile `ros2`; per type a
//! Schema record (name `pkg/msg/Type`, encoding `ros2msg`, data = the `.msg` text with nested
//! definitions, see [`super::msgdefs`]); per topic a Channel (message encoding `cdr`, metadata
//! `offered_qos_profiles` = YAML string and `topic_type_hash` = RIHS01); messages with log time =
//! publish time in ns since the epoch; chunked, optionally zstd/lz4 compressed, with the full
//! summary (chunk and message indexes, statistics); a Metadata record `rosbag2` holding
//! `serialized_metadata` = the metadata.yaml text; and `metadata.yaml` (version 8) beside the
//! file. Message payloads are complete serialized messages (CDR header + body, see
//! [`super::cdr`]).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::BagError;
use super::metadata::{
    BagInfo, FileInfo, Nanoseconds, QosProfile, StartingTime, TopicMetadata, TopicWithCount, WRITE_VERSION,
    qos_profiles_yaml,
};
use super::msgdefs;

/// Chunk compression of the MCAP file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Compression {
    #[default]
    None,
    Zstd,
    Lz4,
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "" | "none" => Ok(Compression::None),
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            o => Err(format!("unknown compression {o:?} (none, zstd, lz4)")),
        }
    }
}

/// Options of [`RosbagWriter::create`].
#[derive(Clone, Copy, Debug)]
pub struct WriteOptions {
    pub compression: Compression,
    /// Target uncompressed chunk size in bytes (rosbag2's default is 768 KiB).
    pub chunk_size: u64,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self { compression: Compression::None, chunk_size: 768 * 1024 }
    }
}

struct TopicState {
    name: String,
    type_name: String,
    qos_yaml: String,
    channel_id: u16,
    count: u64,
}

/// Writes a rosbag2 directory `dir/` containing `dir_0.mcap` and `metadata.yaml`.
///
/// Messages may be written in any log-time order (the MCAP summary indexes them; our reader and
/// rosbag2 replay them sorted). [`finish`](Self::finish) must be called to get the error of the
/// final write; dropping an unfinished writer finishes it and logs any error.
pub struct RosbagWriter {
    dir: PathBuf,
    file_name: String,
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    topics: Vec<TopicState>,
    by_name: HashMap<String, usize>,
    schemas: HashMap<String, u16>,
    first_ns: Option<u64>,
    last_ns: u64,
    count: u64,
    compression: Compression,
}

impl RosbagWriter {
    /// Creates the bag directory (it must not exist, or be empty, as with `ros2 bag record -o`).
    pub fn create(dir: impl AsRef<Path>, options: WriteOptions) -> Result<RosbagWriter, BagError> {
        let dir = dir.as_ref().to_path_buf();
        if dir.exists() {
            let non_empty = std::fs::read_dir(&dir)?.next().is_some();
            if non_empty {
                return Err(BagError::Exists(dir));
            }
        }
        std::fs::create_dir_all(&dir)?;
        let stem = dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .filter(|s| !s.is_empty() && s != "." && s != "..")
            .unwrap_or_else(|| "bag".into());
        let file_name = format!("{stem}_0.mcap");
        let file = File::create(dir.join(&file_name))?;
        let compression = match options.compression {
            Compression::None => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("flow_docking ", env!("CARGO_PKG_VERSION"), " (mcap-rs)"))
            .compression(compression)
            .chunk_size(Some(options.chunk_size.max(1024)))
            .create(BufWriter::with_capacity(1 << 20, file))?;
        Ok(RosbagWriter {
            dir,
            file_name,
            mcap: Some(writer),
            topics: Vec::new(),
            by_name: HashMap::new(),
            schemas: HashMap::new(),
            first_ns: None,
            last_ns: 0,
            count: 0,
            compression: options.compression,
        })
    }

    /// The bag directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Declares a topic of ROS 2 type `type_name` (`pkg/msg/Type`) with the QoS profiles its
    /// publisher offered (empty: the ROS 2 default, reliable keep-last 10). Adding the same
    /// topic twice with the same type is a no-op; with another type it is an error.
    pub fn add_topic(&mut self, name: &str, type_name: &str, qos_profiles: &[QosProfile]) -> Result<(), BagError> {
        if let Some(&i) = self.by_name.get(name) {
            if self.topics[i].type_name == type_name {
                return Ok(());
            }
            return Err(BagError::TopicType { topic: name.into(), existing: self.topics[i].type_name.clone() });
        }
        let w = self.mcap.as_mut().ok_or(BagError::Finished)?;
        let schema_id = match self.schemas.get(type_name) {
            Some(&id) => id,
            None => {
                let def = msgdefs::ros2msg_definition(type_name).unwrap_or_else(|| {
                    log::warn!("no message definition known for {type_name}; its schema is left empty");
                    String::new()
                });
                let id = w.add_schema(type_name, "ros2msg", def.as_bytes())?;
                self.schemas.insert(type_name.to_string(), id);
                id
            }
        };
        let profiles = if qos_profiles.is_empty() { vec![QosProfile::reliable()] } else { qos_profiles.to_vec() };
        let qos_yaml = qos_profiles_yaml(&profiles);
        let mut meta = BTreeMap::new();
        meta.insert("offered_qos_profiles".to_string(), qos_yaml.clone());
        meta.insert("topic_type_hash".to_string(), msgdefs::type_hash(type_name).to_string());
        let channel_id = w.add_channel(schema_id, name, "cdr", &meta)?;
        self.by_name.insert(name.to_string(), self.topics.len());
        self.topics.push(TopicState {
            name: name.into(),
            type_name: type_name.into(),
            qos_yaml,
            channel_id,
            count: 0,
        });
        Ok(())
    }

    /// Writes one serialized message (CDR header + body) received at `log_time_ns` (ns since
    /// the epoch, ≥ 0) on a topic declared with [`add_topic`](Self::add_topic).
    pub fn write(&mut self, topic: &str, log_time_ns: i64, cdr_bytes: &[u8]) -> Result<(), BagError> {
        let &i = self.by_name.get(topic).ok_or_else(|| BagError::UnknownTopic(topic.into()))?;
        if log_time_ns < 0 {
            return Err(BagError::NegativeTime(log_time_ns));
        }
        let t = log_time_ns as u64;
        let w = self.mcap.as_mut().ok_or(BagError::Finished)?;
        let ts = &mut self.topics[i];
        let header = mcap::records::MessageHeader {
            channel_id: ts.channel_id,
            sequence: (ts.count as u32).wrapping_add(1),
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, cdr_bytes)?;
        ts.count += 1;
        self.count += 1;
        self.first_ns = Some(self.first_ns.map_or(t, |f| f.min(t)));
        self.last_ns = self.last_ns.max(t);
        Ok(())
    }

    /// Serializes `msg` (one of [`crate::msgs`]) as CDR and writes it.
    pub fn write_msg<T: Serialize>(&mut self, topic: &str, log_time_ns: i64, msg: &T) -> Result<(), BagError> {
        let bytes = super::cdr::encode(msg)?;
        self.write(topic, log_time_ns, &bytes)
    }

    /// Number of messages written so far.
    pub fn message_count(&self) -> u64 {
        self.count
    }

    /// The metadata describing what was written so far.
    pub fn info(&self) -> BagInfo {
        let start = self.first_ns.unwrap_or(0) as i64;
        let duration = if self.count > 0 { (self.last_ns - self.first_ns.unwrap_or(0)) as i64 } else { 0 };
        BagInfo {
            version: WRITE_VERSION,
            storage_identifier: "mcap".into(),
            duration: Nanoseconds { nanoseconds: duration },
            starting_time: StartingTime { nanoseconds_since_epoch: start },
            message_count: self.count,
            topics_with_message_count: self
                .topics
                .iter()
                .map(|t| TopicWithCount {
                    topic_metadata: TopicMetadata {
                        name: t.name.clone(),
                        type_name: t.type_name.clone(),
                        serialization_format: "cdr".into(),
                        offered_qos_profiles: serde_yaml::Value::String(t.qos_yaml.clone()),
                        type_description_hash: msgdefs::type_hash(&t.type_name).into(),
                    },
                    message_count: t.count,
                })
                .collect(),
            // MCAP chunk compression is internal to the storage file: rosbag2 records
            // compression_mode only for its own (file/message) compression.
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: vec![self.file_name.clone()],
            files: vec![FileInfo {
                path: self.file_name.clone(),
                starting_time: StartingTime { nanoseconds_since_epoch: start },
                duration: Nanoseconds { nanoseconds: duration },
                message_count: self.count,
            }],
            custom_data: None,
            ros_distro: "jazzy".into(),
        }
    }

    fn finish_inner(&mut self) -> Result<BagInfo, BagError> {
        let mut w = self.mcap.take().ok_or(BagError::Finished)?;
        let info = self.info();
        let yaml = info.to_yaml();
        let mut md = BTreeMap::new();
        md.insert("serialized_metadata".to_string(), yaml.clone());
        w.write_metadata(&mcap::records::Metadata { name: "rosbag2".into(), metadata: md })?;
        w.finish()?;
        let mut inner = w.into_inner();
        std::io::Write::flush(&mut inner)?;
        inner.get_ref().sync_all()?;
        std::fs::write(self.dir.join("metadata.yaml"), yaml)?;
        log::debug!(
            "wrote {} messages on {} topics to {} ({:?})",
            self.count,
            self.topics.len(),
            self.dir.display(),
            self.compression
        );
        Ok(info)
    }

    /// Finishes the MCAP file (summary, indexes, footer) and writes `metadata.yaml`.
    pub fn finish(mut self) -> Result<BagInfo, BagError> {
        self.finish_inner()
    }
}

impl Drop for RosbagWriter {
    fn drop(&mut self) {
        if self.mcap.is_some()
            && let Err(e) = self.finish_inner()
        {
            log::error!("finishing bag {} failed: {e}", self.dir.display());
        }
    }
}
