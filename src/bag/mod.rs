//! rosbag2 bags: reading (MCAP and sqlite3 storage, single and multi-file), CDR decoding into
//! the [`crate::msgs`] structs, writing (MCAP), and the `replay` / `play` subcommands.
//!
//! Bags are producers of frames like the camera and the simulator: nothing here is used by
//! `vision/`, `estimator/`, `control/` or `sim/`.
//!
//! Reading streams: [`Bag::messages`] merges the files of a bag and yields messages sorted by
//! log time (receive time, ns since the epoch) holding only the current chunk (MCAP) or row
//! (sqlite) in memory. Damage is reported, not fatal: unreadable chunks/rows are skipped and
//! counted in [`ReadStats`], a truncated MCAP file is read up to its last readable record.

pub mod cdr;
pub mod decode;
pub mod frames;
pub mod mcap_store;
pub mod metadata;
pub mod msgdefs;
pub mod sqlite_store;
pub mod write;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub use cdr::CdrError;
pub use metadata::{BagInfo, QosProfile};
pub use write::{Compression, RosbagWriter, WriteOptions};

/// Errors of bag reading and writing.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("sqlite3: {0}")]
    Sqlite(#[from] rusqlite::Error),
    #[error(transparent)]
    Metadata(#[from] metadata::MetadataError),
    #[error(transparent)]
    Cdr(#[from] CdrError),
    #[error("{0} is not a rosbag2 directory, .mcap or .db3 file")]
    NotABag(PathBuf),
    #[error("{0} is not an MCAP file (bad magic)")]
    NotMcap(PathBuf),
    #[error("bag directory {0} exists and is not empty")]
    Exists(PathBuf),
    #[error("storage {0:?} is not supported (mcap, sqlite3)")]
    Storage(String),
    #[error(
        "bag uses rosbag2 {0} compression; decompress it first (`ros2 bag convert` / `ros2 bag decompress`)"
    )]
    Compressed(String),
    #[error("none of the bag's files can be read: {0}")]
    NoFiles(String),
    #[error("corrupt data: {0}")]
    Corrupt(String),
    #[error("topic {0:?} was not added to the writer")]
    UnknownTopic(String),
    #[error("topic {topic:?} already has type {existing}")]
    TopicType { topic: String, existing: String },
    #[error("negative log time {0} ns")]
    NegativeTime(i64),
    #[error("writer already finished")]
    Finished,
}

/// What went wrong while reading, per file or summed over the bag.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReadStats {
    /// Messages delivered.
    pub messages: u64,
    /// MCAP chunks skipped (corrupt, bad CRC, unknown compression).
    pub bad_chunks: u64,
    /// Records (MCAP) or rows (sqlite) skipped.
    pub bad_records: u64,
    /// MCAP chunks whose CRC did not match (their messages were kept).
    pub crc_mismatches: u64,
    /// A file ended early (truncated or unreadable tail).
    pub truncated: bool,
    /// Messages that came out earlier than an already delivered one (beyond the reorder window).
    pub late: u64,
}

impl ReadStats {
    fn add(&mut self, o: &ReadStats) {
        self.messages += o.messages;
        self.bad_chunks += o.bad_chunks;
        self.bad_records += o.bad_records;
        self.crc_mismatches += o.crc_mismatches;
        self.truncated |= o.truncated;
        self.late += o.late;
    }

    /// True when nothing was lost or damaged.
    pub fn clean(&self) -> bool {
        self.bad_chunks == 0 && self.bad_records == 0 && self.crc_mismatches == 0 && !self.truncated
    }
}

/// Storage format of one bag file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Storage {
    Mcap,
    Sqlite3,
}

impl Storage {
    /// Detects the format of a file from its first bytes.
    pub fn detect(path: &Path) -> Option<Storage> {
        use std::io::Read;
        let mut b = [0u8; 16];
        let mut f = std::fs::File::open(path).ok()?;
        let n = f.read(&mut b).ok()?;
        if n >= 8 && b[..8] == *mcap::MAGIC {
            Some(Storage::Mcap)
        } else if n >= 16 && &b[..16] == b"SQLite format 3\0" {
            Some(Storage::Sqlite3)
        } else {
            None
        }
    }
}

/// One topic of a bag.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicInfo {
    pub name: String,
    /// ROS 2 type, `pkg/msg/Type`.
    pub type_name: String,
    /// `cdr` for ROS 2 topics.
    pub serialization_format: String,
    /// From metadata.yaml when present.
    pub message_count: Option<u64>,
}

/// One message as stored: topic, type, log time and the serialized bytes (CDR header + body).
#[derive(Clone, Debug)]
pub struct BagMessage {
    pub topic: Arc<str>,
    pub type_name: Arc<str>,
    pub serialization_format: Arc<str>,
    /// Log (receive) time in ns since the epoch.
    pub log_time: i64,
    pub data: Vec<u8>,
}

/// An opened bag: a rosbag2 directory or a single `.mcap` / `.db3` file.
#[derive(Clone, Debug)]
pub struct Bag {
    pub path: PathBuf,
    /// The storage files in playback order, with their format.
    pub files: Vec<(PathBuf, Storage)>,
    /// metadata.yaml, when the bag is a directory that has one.
    pub info: Option<BagInfo>,
    topics: Vec<TopicInfo>,
}

impl Bag {
    /// Opens a bag and lists its topics (reads metadata, MCAP summaries, sqlite topic tables;
    /// no messages).
    pub fn open(path: impl AsRef<Path>) -> Result<Bag, BagError> {
        let path = path.as_ref().to_path_buf();
        let mut info = None;
        let mut files: Vec<PathBuf> = Vec::new();
        if path.is_dir() {
            let meta = path.join("metadata.yaml");
            if meta.is_file() {
                let i = BagInfo::parse(&std::fs::read_to_string(&meta)?)?;
                let mode = i.compression_mode.to_ascii_lowercase();
                if !mode.is_empty() && mode != "none" {
                    return Err(BagError::Compressed(format!(
                        "{} {}",
                        i.compression_mode, i.compression_format
                    )));
                }
                if !matches!(i.storage_identifier.as_str(), "mcap" | "sqlite3" | "") {
                    return Err(BagError::Storage(i.storage_identifier.clone()));
                }
                for rel in &i.relative_file_paths {
                    // rosbag2 writes names relative to the bag directory (older versions
                    // prefixed the directory name): use the file name, as rosbag2 does.
                    let name = Path::new(rel)
                        .file_name()
                        .map(PathBuf::from)
                        .unwrap_or_else(|| rel.into());
                    let p = path.join(name);
                    if p.is_file() {
                        files.push(p);
                    } else {
                        log::warn!(
                            "{}: listed file {rel} is missing; reading the others",
                            path.display()
                        );
                    }
                }
                info = Some(i);
            } else {
                log::warn!(
                    "{}: no metadata.yaml; reading every .mcap/.db3 file in it",
                    path.display()
                );
            }
            if files.is_empty() {
                let mut found: Vec<PathBuf> = std::fs::read_dir(&path)?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|e| e == "mcap" || e == "db3"))
                    .collect();
                found.sort();
                files = found;
            }
        } else if path.is_file() {
            files.push(path.clone());
        } else {
            return Err(BagError::NotABag(path));
        }
        let mut typed = Vec::new();
        let mut problems = Vec::new();
        for f in files {
            match Storage::detect(&f) {
                Some(s) => typed.push((f, s)),
                None => problems.push(format!("{}: neither MCAP nor sqlite3", f.display())),
            }
        }
        if typed.is_empty() {
            if problems.is_empty() {
                return Err(BagError::NotABag(path));
            }
            return Err(BagError::NoFiles(problems.join("; ")));
        }
        for p in &problems {
            log::warn!("{p}");
        }
        let mut bag = Bag {
            path,
            files: typed,
            info,
            topics: Vec::new(),
        };
        bag.topics = bag.scan_topics()?;
        Ok(bag)
    }

    fn scan_topics(&self) -> Result<Vec<TopicInfo>, BagError> {
        let mut out: Vec<TopicInfo> = Vec::new();
        let mut push = |name: &str, ty: &str, fmt: &str| {
            if let Some(t) = out.iter_mut().find(|t| t.name == name) {
                if t.type_name.is_empty() {
                    t.type_name = ty.to_string();
                }
            } else {
                out.push(TopicInfo {
                    name: name.into(),
                    type_name: ty.into(),
                    serialization_format: fmt.into(),
                    message_count: None,
                });
            }
        };
        if let Some(i) = &self.info {
            for t in &i.topics_with_message_count {
                push(
                    &t.topic_metadata.name,
                    &t.topic_metadata.type_name,
                    &t.topic_metadata.serialization_format,
                );
            }
        }
        let mut readable = 0;
        for (f, s) in &self.files {
            let r: Result<(), BagError> = (|| {
                match s {
                    Storage::Mcap => {
                        let m = mcap_store::McapFile::open(f, Some(&[]))?;
                        for c in m.channels().values() {
                            push(&c.topic, &c.type_name, &c.encoding);
                        }
                    }
                    Storage::Sqlite3 => {
                        let m = sqlite_store::SqliteFile::open(f, Some(&[]))?;
                        for t in m.topics() {
                            push(&t.name, &t.type_name, &t.serialization_format);
                        }
                    }
                }
                Ok(())
            })();
            match r {
                Ok(()) => readable += 1,
                Err(e) => log::warn!("{}: cannot read: {e}", f.display()),
            }
        }
        if readable == 0 {
            return Err(BagError::NoFiles(
                self.files
                    .iter()
                    .map(|f| f.0.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
            ));
        }
        if let Some(i) = &self.info {
            for t in &mut out {
                t.message_count = i
                    .topics_with_message_count
                    .iter()
                    .find(|x| x.topic_metadata.name == t.name)
                    .map(|x| x.message_count);
            }
        }
        out.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(out)
    }

    /// Topics of the bag, sorted by name.
    pub fn topics(&self) -> &[TopicInfo] {
        &self.topics
    }

    pub fn topic(&self, name: &str) -> Option<&TopicInfo> {
        self.topics.iter().find(|t| t.name == name)
    }

    /// Topics of one ROS type.
    pub fn topics_of_type(&self, type_name: &str) -> Vec<&TopicInfo> {
        self.topics
            .iter()
            .filter(|t| t.type_name == type_name)
            .collect()
    }

    /// Streams the messages of `topics` (all when empty) in log-time order across all files.
    /// Files that cannot be opened are skipped with a warning (an error only if none opens).
    pub fn messages(&self, topics: &[String]) -> Result<Messages, BagError> {
        let wanted = if topics.is_empty() {
            None
        } else {
            Some(topics)
        };
        let mut readers = Vec::new();
        let mut errors = Vec::new();
        for (f, s) in &self.files {
            let r = match s {
                Storage::Mcap => mcap_store::McapFile::open(f, wanted).map(FileReader::Mcap),
                Storage::Sqlite3 => {
                    sqlite_store::SqliteFile::open(f, wanted).map(FileReader::Sqlite)
                }
            };
            match r {
                Ok(r) => readers.push(FileState {
                    reader: r,
                    head: None,
                    names: HashMap::new(),
                    done: false,
                }),
                Err(e) => {
                    log::warn!("{}: skipped: {e}", f.display());
                    errors.push(format!("{}: {e}", f.display()));
                }
            }
        }
        if readers.is_empty() {
            return Err(BagError::NoFiles(errors.join("; ")));
        }
        Ok(Messages {
            files: readers,
            skipped_files: errors.len(),
        })
    }
}

enum FileReader {
    Mcap(mcap_store::McapFile),
    Sqlite(sqlite_store::SqliteFile),
}

/// (topic, type, serialization format) of a file-local topic or channel id.
type TopicNames = (Arc<str>, Arc<str>, Arc<str>);

struct FileState {
    reader: FileReader,
    head: Option<BagMessage>,
    names: HashMap<i64, TopicNames>,
    done: bool,
}

impl FileState {
    fn advance(&mut self) {
        if self.done || self.head.is_some() {
            return;
        }
        let next = match &mut self.reader {
            FileReader::Mcap(m) => m.next_message().map(|msg| {
                let key = msg.channel as i64;
                let names = self
                    .names
                    .entry(key)
                    .or_insert_with(|| {
                        let c = m.channels().get(&msg.channel);
                        (
                            Arc::from(c.map_or("", |c| c.topic.as_str())),
                            Arc::from(c.map_or("", |c| c.type_name.as_str())),
                            Arc::from(c.map_or("", |c| c.encoding.as_str())),
                        )
                    })
                    .clone();
                (names, msg.log_time as i64, msg.data)
            }),
            FileReader::Sqlite(s) => s.next_message().map(|(topic, ts, data)| {
                let names = self
                    .names
                    .entry(topic)
                    .or_insert_with(|| {
                        let t = s.topic(topic);
                        (
                            Arc::from(t.map_or("", |t| t.name.as_str())),
                            Arc::from(t.map_or("", |t| t.type_name.as_str())),
                            Arc::from(t.map_or("", |t| t.serialization_format.as_str())),
                        )
                    })
                    .clone();
                (names, ts, data)
            }),
        };
        match next {
            Some(((topic, type_name, fmt), log_time, data)) => {
                self.head = Some(BagMessage {
                    topic,
                    type_name,
                    serialization_format: fmt,
                    log_time,
                    data,
                })
            }
            None => self.done = true,
        }
    }

    fn stats(&self) -> ReadStats {
        match &self.reader {
            FileReader::Mcap(m) => ReadStats {
                late: m.late,
                ..m.stats
            },
            FileReader::Sqlite(s) => s.stats,
        }
    }
}

/// Iterator over a bag's messages in log-time order (see [`Bag::messages`]).
pub struct Messages {
    files: Vec<FileState>,
    skipped_files: usize,
}

impl Messages {
    /// Damage met so far, summed over files.
    pub fn stats(&self) -> ReadStats {
        let mut s = ReadStats::default();
        for f in &self.files {
            s.add(&f.stats());
        }
        s
    }

    /// Files that could not be opened at all.
    pub fn skipped_files(&self) -> usize {
        self.skipped_files
    }
}

impl Iterator for Messages {
    type Item = BagMessage;

    fn next(&mut self) -> Option<BagMessage> {
        let mut best: Option<usize> = None;
        for i in 0..self.files.len() {
            self.files[i].advance();
            if let Some(h) = &self.files[i].head
                && best.is_none_or(|b| {
                    h.log_time < self.files[b].head.as_ref().map_or(i64::MAX, |x| x.log_time)
                })
            {
                best = Some(i);
            }
        }
        best.and_then(|b| self.files[b].head.take())
    }
}
