//! Reading one MCAP file of a rosbag2, in log-time order, one chunk at a time.
//!
//! With a summary (footer → chunk indexes) chunks are visited in order of their first log time
//! and their messages merged through a small heap, so messages written out of order, and
//! chunks that overlap in time, still come out sorted while only the chunks overlapping the
//! current time are in memory. A chunk that cannot be read or decompressed (corrupt bytes, CRC
//! mismatch, unknown compression) is skipped with a warning and counted; the other chunks are
//! still read.
//!
//! Without a usable summary (a bag whose recorder died: no footer, truncated chunk) the file is
//! read linearly from the start until the first unreadable byte; messages pass through a
//! reorder window (up to [`REORDER_MESSAGES`] messages or [`REORDER_BYTES`] bytes) that sorts
//! any local disorder. Messages older than what already left the window are still delivered
//! and counted in [`McapFile::late`].

use std::collections::{BTreeMap, BinaryHeap, HashMap, HashSet};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader};

use super::{BagError, ReadStats};

/// Reorder window of the linear (summary-less) mode, in messages.
pub const REORDER_MESSAGES: usize = 256;
/// Reorder window of the linear mode, in payload bytes.
pub const REORDER_BYTES: usize = 128 << 20;

/// A channel of the file: topic, ROS type (schema name), message encoding.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelInfo {
    pub topic: String,
    pub type_name: String,
    pub encoding: String,
    pub schema_encoding: String,
}

/// A message read from the file.
#[derive(Debug)]
pub struct FileMessage {
    pub channel: u16,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Heap entry ordered by (log time, arrival sequence) — min-heap via `Reverse` ordering below.
struct Entry {
    log_time: u64,
    seq: u64,
    msg: FileMessage,
}
impl PartialEq for Entry {
    fn eq(&self, o: &Self) -> bool {
        (self.log_time, self.seq) == (o.log_time, o.seq)
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Entry {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        // reversed: BinaryHeap is a max-heap and we want the earliest first
        (o.log_time, o.seq).cmp(&(self.log_time, self.seq))
    }
}

enum Mode {
    Indexed {
        chunks: Vec<mcap::records::ChunkIndex>,
        next_chunk: usize,
    },
    Linear {
        reader: Box<LinearReader>,
        done: bool,
    },
}

/// One MCAP file opened for reading.
pub struct McapFile {
    path: PathBuf,
    file: BufReader<File>,
    schemas: HashMap<u16, (String, String)>,
    channels: BTreeMap<u16, ChannelInfo>,
    wanted: Option<HashSet<String>>,
    mode: Mode,
    heap: BinaryHeap<Entry>,
    heap_bytes: usize,
    seq: u64,
    last_out: u64,
    seen_message: bool,
    /// Messages delivered earlier than one already delivered (linear mode only).
    pub late: u64,
    pub stats: ReadStats,
}

fn read_summary(file: &mut File) -> Result<Option<mcap::Summary>, BagError> {
    let len = file.seek(SeekFrom::End(0))?;
    file.seek(SeekFrom::Start(0))?;
    let mut reader = SummaryReader::new_with_options(
        mcap::sans_io::summary_reader::SummaryReaderOptions::default().with_file_size(len),
    );
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need))?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

impl McapFile {
    /// Opens `path`. `wanted`: topics to read (`None` = all).
    pub fn open(path: &Path, wanted: Option<&[String]>) -> Result<McapFile, BagError> {
        let mut f = File::open(path)?;
        let mut magic = [0u8; 8];
        let n = f.read(&mut magic)?;
        if n < 8 || &magic[..] != mcap::MAGIC {
            return Err(BagError::NotMcap(path.to_path_buf()));
        }
        let summary = match read_summary(&mut f) {
            Ok(s) => s,
            Err(e) => {
                log::warn!(
                    "{}: no readable summary ({e}); reading the file linearly",
                    path.display()
                );
                None
            }
        };
        let mut me = McapFile {
            path: path.to_path_buf(),
            file: BufReader::with_capacity(1 << 20, f),
            schemas: HashMap::new(),
            channels: BTreeMap::new(),
            wanted: wanted.map(|w| w.iter().cloned().collect()),
            // The record length limit keeps a corrupted length (also inside compressed chunks) from
            // becoming a huge allocation (fuzz finding: abort on a 1.5e18-byte reserve).
            mode: Mode::Linear {
                reader: Box::new(LinearReader::new_with_options(
                    mcap::sans_io::linear_reader::LinearReaderOptions::default()
                        .with_record_length_limit(1 << 30),
                )),
                done: false,
            },
            heap: BinaryHeap::new(),
            heap_bytes: 0,
            seq: 0,
            last_out: 0,
            seen_message: false,
            late: 0,
            stats: ReadStats::default(),
        };
        match summary {
            Some(s) if !s.chunk_indexes.is_empty() => {
                for (id, ch) in &s.channels {
                    let (type_name, schema_encoding) = ch
                        .schema
                        .as_ref()
                        .map(|s| (s.name.clone(), s.encoding.clone()))
                        .unwrap_or_default();
                    me.channels.insert(
                        *id,
                        ChannelInfo {
                            topic: ch.topic.clone(),
                            type_name,
                            encoding: ch.message_encoding.clone(),
                            schema_encoding,
                        },
                    );
                }
                let mut chunks = s.chunk_indexes.clone();
                chunks.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
                me.mode = Mode::Indexed {
                    chunks,
                    next_chunk: 0,
                };
            }
            _ => {
                if summary.is_some() {
                    log::debug!(
                        "{}: summary without chunk indexes; reading linearly",
                        path.display()
                    );
                }
                me.file.seek(SeekFrom::Start(0))?;
                // Linear mode learns channels as it goes; scan ahead for them so that
                // `channels()` is complete for typical files (channels precede messages).
                me.fill_linear(true)?;
            }
        }
        Ok(me)
    }

    /// Channels known so far (complete after `open` for every file with a summary; for a
    /// summary-less file, those that precede the first messages, which is where writers put
    /// them).
    pub fn channels(&self) -> &BTreeMap<u16, ChannelInfo> {
        &self.channels
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn wants(&self, channel: u16) -> bool {
        match (&self.wanted, self.channels.get(&channel)) {
            (None, _) => true,
            (Some(w), Some(c)) => w.contains(&c.topic),
            (Some(_), None) => false,
        }
    }

    fn on_record(&mut self, rec: Record<'_>) {
        match rec {
            Record::Schema { header, .. } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding));
            }
            Record::Channel(c) => {
                let (type_name, schema_encoding) =
                    self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                self.channels.entry(c.id).or_insert(ChannelInfo {
                    topic: c.topic,
                    type_name,
                    encoding: c.message_encoding,
                    schema_encoding,
                });
            }
            Record::Message { header, data } => {
                self.seen_message = true;
                if !self.wants(header.channel_id) {
                    return;
                }
                let data = data.into_owned();
                self.heap_bytes += data.len();
                self.seq += 1;
                self.heap.push(Entry {
                    log_time: header.log_time,
                    seq: self.seq,
                    msg: FileMessage {
                        channel: header.channel_id,
                        log_time: header.log_time,
                        data,
                    },
                });
            }
            _ => {}
        }
    }

    /// Reads and unpacks one chunk of the index into the heap.
    ///
    /// Records decoded before an error are kept (a decompression error or truncation loses
    /// only the rest of the chunk). A chunk whose CRC does not match keeps its records — each
    /// message is still checked by its CDR decoding, and dropping a whole chunk of frames for
    /// one flipped bit would lose more than it protects — and is counted in
    /// [`ReadStats::crc_mismatches`]; any other failure counts as a bad chunk.
    fn load_chunk(&mut self, idx: &mcap::records::ChunkIndex) {
        let r = (|| -> Result<(), BagError> {
            let len = usize::try_from(idx.chunk_length)
                .map_err(|_| BagError::Corrupt("chunk length".into()))?;
            if !(9..=(1usize << 34)).contains(&len) {
                return Err(BagError::Corrupt(format!("chunk length {len}")));
            }
            self.file.seek(SeekFrom::Start(idx.chunk_start_offset))?;
            let mut buf = vec![0u8; len];
            self.file.read_exact(&mut buf)?;
            if buf[0] != mcap::records::op::CHUNK {
                return Err(BagError::Corrupt(format!(
                    "no chunk record at offset {}",
                    idx.chunk_start_offset
                )));
            }
            let rec = mcap::parse_record(mcap::records::op::CHUNK, &buf[9..])?;
            let Record::Chunk { header, data } = rec else {
                return Err(BagError::Corrupt("chunk record expected".into()));
            };
            for r in mcap::read::ChunkReader::new(header, &data)? {
                match r {
                    Ok(rec) => self.on_record(rec),
                    Err(mcap::McapError::BadChunkCrc { saved, calculated }) => {
                        self.stats.crc_mismatches += 1;
                        log::warn!(
                            "{}: chunk at offset {} fails its CRC (saved {saved:#010x}, computed {calculated:#010x}); its messages are kept",
                            self.path.display(),
                            idx.chunk_start_offset
                        );
                        break;
                    }
                    Err(e) => return Err(e.into()),
                }
            }
            Ok(())
        })();
        if let Err(e) = r {
            self.stats.bad_chunks += 1;
            log::warn!(
                "{}: unreadable chunk at offset {} ({} – {} ns), the rest of it is skipped: {e}",
                self.path.display(),
                idx.chunk_start_offset,
                idx.message_start_time,
                idx.message_end_time
            );
        }
    }

    /// Linear mode: reads records until the heap exceeds the reorder window (or, with
    /// `until_message`, until the first message record), the file ends or is unreadable.
    fn fill_linear(&mut self, until_message: bool) -> Result<(), BagError> {
        loop {
            let Mode::Linear { reader, done } = &mut self.mode else {
                return Ok(());
            };
            if *done {
                return Ok(());
            }
            if (until_message && self.seen_message)
                || self.heap.len() >= REORDER_MESSAGES
                || self.heap_bytes >= REORDER_BYTES
            {
                return Ok(());
            }
            let event = match reader.next_event() {
                None => {
                    *done = true;
                    continue;
                }
                Some(e) => e,
            };
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    // A corrupted record length can ask for more than the file holds (the
                    // reader would allocate it: found by fuzzing, an abort on an exabyte
                    // allocation). More than the rest of the file = truncated/corrupt.
                    use std::io::Seek;
                    let left = match (self.file.get_ref().metadata(), self.file.stream_position()) {
                        (Ok(m), Ok(pos)) => m.len().saturating_sub(pos),
                        _ => 0,
                    };
                    if need as u64 > left {
                        *done = true;
                        self.stats.truncated = true;
                        log::warn!(
                            "{}: a record claims {need} bytes but only {left} remain (truncated or corrupt); {} messages before it are used",
                            self.path.display(),
                            self.seq
                        );
                        continue;
                    }
                    let want = need.max(64 * 1024);
                    let buf = reader.insert(want);
                    let n = self.file.read(buf)?;
                    reader.notify_read(n);
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    match mcap::parse_record(opcode, data) {
                        Ok(rec) => {
                            let rec = rec.into_owned();
                            self.on_record(rec);
                        }
                        Err(e) => {
                            self.stats.bad_records += 1;
                            log::warn!(
                                "{}: skipping malformed record (opcode {opcode:#x}): {e}",
                                self.path.display()
                            );
                        }
                    }
                }
                Err(e) => {
                    *done = true;
                    self.stats.truncated = true;
                    log::warn!(
                        "{}: stopped reading at an unreadable or truncated part ({e}); {} messages before it are used",
                        self.path.display(),
                        self.seq
                    );
                }
            }
        }
    }

    /// The next message in log-time order, `None` at the end. I/O errors after opening end the
    /// file with a warning (counted in `stats`) instead of failing the whole bag.
    pub fn next_message(&mut self) -> Option<FileMessage> {
        loop {
            match &mut self.mode {
                Mode::Indexed { chunks, next_chunk } => {
                    if *next_chunk < chunks.len() {
                        let c = &chunks[*next_chunk];
                        let head = self.heap.peek().map(|e| e.log_time);
                        if head.is_none_or(|t| c.message_start_time <= t) {
                            let c = c.clone();
                            *next_chunk += 1;
                            self.load_chunk(&c);
                            continue;
                        }
                    }
                }
                Mode::Linear { .. } => {
                    if let Err(e) = self.fill_linear(false) {
                        log::warn!(
                            "{}: read error, stopping this file: {e}",
                            self.path.display()
                        );
                        self.stats.truncated = true;
                        if let Mode::Linear { done, .. } = &mut self.mode {
                            *done = true;
                        }
                    }
                }
            }
            let e = self.heap.pop()?;
            self.heap_bytes -= e.msg.data.len();
            if e.log_time < self.last_out {
                self.late += 1;
            }
            self.last_out = self.last_out.max(e.log_time);
            self.stats.messages += 1;
            return Some(e.msg);
        }
    }
}
