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
    file_len: u64,
    /// Messages delivered earlier than one already delivered (linear mode only).
    pub late: u64,
    pub stats: ReadStats,
}

/// What `open` needs from the summary section: channels (with their schema's name and
/// encoding) and chunk indexes.
struct Summary {
    channels: Vec<(u16, ChannelInfo)>,
    chunk_indexes: Vec<mcap::records::ChunkIndex>,
}

/// Reads the summary section through the footer (`Ok(None)`: the file has none). Every
/// record is bounded by the section and checked by [`parse_record_checked`]; any damage is an
/// error, and `open` then reads the file linearly. (Replaces the mcap crate's summary reader,
/// which parses the records unchecked: a string claiming 4 GiB was reserved — fuzz finding.)
fn read_summary(file: &mut File, len: u64) -> Result<Option<Summary>, BagError> {
    use mcap::records::op;
    // Footer record (opcode, length 20, summary_start, summary_offset_start, crc) + magic.
    const TAIL: u64 = 1 + 8 + 20 + 8;
    if len < 8 + TAIL {
        return Ok(None);
    }
    let mut tail = [0u8; TAIL as usize];
    file.seek(SeekFrom::Start(len - TAIL))?;
    file.read_exact(&mut tail)?;
    if &tail[29..] != mcap::MAGIC || tail[0] != op::FOOTER || tail[1..9] != 20u64.to_le_bytes() {
        return Ok(None);
    }
    let word = |i: usize| u64::from_le_bytes(tail[i..i + 8].try_into().expect("8 bytes"));
    let (start, offsets) = (word(9), word(17));
    if start == 0 {
        return Ok(None);
    }
    let footer_at = len - TAIL;
    let end = if offsets != 0 { offsets } else { footer_at };
    if start < 8 || start > end || end > footer_at {
        return Err(BagError::Corrupt(format!(
            "summary section {start}..{end} outside the file (footer at {footer_at})"
        )));
    }
    let mut buf = vec![0u8; (end - start) as usize];
    file.seek(SeekFrom::Start(start))?;
    file.read_exact(&mut buf)?;
    let mut schemas = HashMap::new();
    let mut channels = Vec::new();
    let mut chunk_indexes = Vec::new();
    let mut bad = None;
    chunk_records(&buf, |opcode, body| {
        if bad.is_some() {
            return;
        }
        match parse_record_checked(opcode, body) {
            Ok(Record::Schema { header, .. }) => {
                schemas.insert(header.id, (header.name, header.encoding));
            }
            Ok(Record::Channel(c)) => channels.push(c),
            Ok(Record::ChunkIndex(c)) => chunk_indexes.push(c),
            Ok(_) => {}
            Err(e) => bad = Some(e),
        }
    })?;
    if let Some(e) = bad {
        return Err(e);
    }
    let channels = channels
        .into_iter()
        .map(|c| {
            let (type_name, schema_encoding) =
                schemas.get(&c.schema_id).cloned().unwrap_or_default();
            (
                c.id,
                ChannelInfo {
                    topic: c.topic,
                    type_name,
                    encoding: c.message_encoding,
                    schema_encoding,
                },
            )
        })
        .collect();
    Ok(Some(Summary {
        channels,
        chunk_indexes,
    }))
}

/// `mcap::parse_record` after checking that every length-prefixed string and map of the
/// record fits in its body. The mcap crate reserves a string's claimed length (u32) before
/// reading it, so one corrupted length meant a 4 GiB allocation per string (fuzz finding:
/// a Header record in a damaged file). Layouts from the MCAP specification; fields too short
/// to hold a length are left to the crate, which reports them without allocating.
pub fn parse_record_checked(opcode: u8, body: &[u8]) -> Result<Record<'_>, BagError> {
    use mcap::records::op;
    struct Walk<'a> {
        b: &'a [u8],
        i: usize,
    }
    impl Walk<'_> {
        fn skip(&mut self, n: usize) -> Option<()> {
            (self.b.len() - self.i >= n).then(|| self.i += n)
        }
        fn u32(&mut self) -> Option<usize> {
            let v = self.b.get(self.i..self.i + 4)?;
            self.i += 4;
            Some(u32::from_le_bytes(v.try_into().ok()?) as usize)
        }
        /// A length-prefixed string (or byte-length-prefixed map): `Err` if it overruns.
        fn string(&mut self) -> Result<Option<usize>, usize> {
            let Some(n) = self.u32() else {
                return Ok(None);
            };
            if n > self.b.len() - self.i {
                return Err(n);
            }
            let at = self.i;
            self.i += n;
            Ok(Some(at))
        }
        fn string_map(&mut self) -> Result<Option<()>, usize> {
            let Some(at) = self.string()? else {
                return Ok(None);
            };
            let end = self.i;
            self.i = at;
            while self.i < end {
                if self.string()?.is_none() || self.string()?.is_none() {
                    break;
                }
            }
            self.i = end;
            Ok(Some(()))
        }
    }
    let mut w = Walk { b: body, i: 0 };
    let check = (|| -> Result<Option<()>, usize> {
        match opcode {
            op::HEADER => {
                w.string()?;
                w.string()?;
            }
            op::SCHEMA => {
                let _ = w.skip(2);
                w.string()?;
                w.string()?;
            }
            op::CHANNEL => {
                if w.skip(4).is_some() && w.string()?.is_some() && w.string()?.is_some() {
                    w.string_map()?;
                }
            }
            op::CHUNK => {
                if w.skip(28).is_some() {
                    w.string()?;
                }
            }
            op::CHUNK_INDEX => {
                if w.skip(32).is_some() && w.string()?.is_some() && w.skip(8).is_some() {
                    w.string()?;
                }
            }
            op::ATTACHMENT | op::ATTACHMENT_INDEX => {
                let fixed = if opcode == op::ATTACHMENT { 16 } else { 40 };
                if w.skip(fixed).is_some() && w.string()?.is_some() {
                    w.string()?;
                }
            }
            op::METADATA => {
                if w.string()?.is_some() {
                    w.string_map()?;
                }
            }
            op::METADATA_INDEX => {
                if w.skip(16).is_some() {
                    w.string()?;
                }
            }
            // Footer, Message, MessageIndex, Statistics, SummaryOffset, DataEnd: no strings.
            _ => {}
        }
        Ok(Some(()))
    })();
    if let Err(n) = check {
        return Err(BagError::Corrupt(format!(
            "a string or map in a record (opcode {opcode:#x}) claims {n} bytes, the record has {}",
            body.len()
        )));
    }
    Ok(mcap::parse_record(opcode, body)?)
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
        let file_len = f.metadata()?.len();
        let summary = match read_summary(&mut f, file_len) {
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
            // Chunks come out whole and are unpacked by `unpack_chunk` (bounded by the chunk's
            // actual contents; the mcap crate's own chunk reader reserves whatever length a
            // record inside a chunk claims — fuzz finding: abort on a 3.6e17-byte reserve).
            // Every other record must fit in the file.
            mode: Mode::Linear {
                reader: Box::new(LinearReader::new_with_options(
                    mcap::sans_io::linear_reader::LinearReaderOptions::default()
                        .with_emit_chunks(true)
                        .with_record_length_limit(usize::try_from(file_len).unwrap_or(usize::MAX)),
                )),
                done: false,
            },
            file_len,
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
                me.channels.extend(s.channels);
                let mut chunks = s.chunk_indexes;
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

    /// Reads one chunk of the index (its record, bounded by the file's size) and unpacks it
    /// into the heap ([`Self::unpack_chunk`]); a chunk that cannot be read counts as bad.
    fn load_chunk(&mut self, idx: &mcap::records::ChunkIndex) {
        let r = (|| -> Result<(), BagError> {
            // The index's chunk length is untrusted: it must fit in the file (a corrupted one
            // would otherwise become a huge zero-filled buffer).
            let left = self.file_len.saturating_sub(idx.chunk_start_offset);
            if idx.chunk_length < 9 || idx.chunk_length > left {
                return Err(BagError::Corrupt(format!(
                    "chunk length {} at offset {} (the file has {left} bytes from there)",
                    idx.chunk_length, idx.chunk_start_offset
                )));
            }
            let len = usize::try_from(idx.chunk_length)
                .map_err(|_| BagError::Corrupt("chunk length".into()))?;
            self.file.seek(SeekFrom::Start(idx.chunk_start_offset))?;
            let mut buf = vec![0u8; len];
            self.file.read_exact(&mut buf)?;
            if buf[0] != mcap::records::op::CHUNK {
                return Err(BagError::Corrupt(format!(
                    "no chunk record at offset {}",
                    idx.chunk_start_offset
                )));
            }
            let rec = parse_record_checked(mcap::records::op::CHUNK, &buf[9..])?;
            let Record::Chunk { header, data } = rec else {
                return Err(BagError::Corrupt("chunk record expected".into()));
            };
            self.unpack_chunk(&header, &data, idx.chunk_start_offset);
            Ok(())
        })();
        if let Err(e) = r {
            self.stats.bad_chunks += 1;
            log::warn!(
                "{}: unreadable chunk at offset {} ({} – {} ns), skipped: {e}",
                self.path.display(),
                idx.chunk_start_offset,
                idx.message_start_time,
                idx.message_end_time
            );
        }
    }

    /// Decompresses one chunk ([`decompress_chunk`]) and feeds its records to the heap
    /// ([`chunk_records`]). Records before a decompression error, a truncation or a corrupt
    /// record are kept (only the rest of the chunk is lost; counted as a bad chunk). A chunk
    /// whose CRC does not match keeps its records — each message is still checked by its CDR
    /// decoding, and dropping a whole chunk of frames for one flipped bit would lose more than
    /// it protects — and is counted in [`ReadStats::crc_mismatches`]. `offset`: for messages.
    fn unpack_chunk(&mut self, header: &mcap::records::ChunkHeader, data: &[u8], offset: u64) {
        let (records, mut problem) = decompress_chunk(header, data);
        if problem.is_none() && header.uncompressed_crc != 0 {
            let calculated = crc32fast::hash(&records);
            if calculated != header.uncompressed_crc {
                self.stats.crc_mismatches += 1;
                log::warn!(
                    "{}: chunk at offset {offset} fails its CRC (saved {:#010x}, computed {calculated:#010x}); its messages are kept",
                    self.path.display(),
                    header.uncompressed_crc
                );
            }
        }
        let mut bad = 0u64;
        let r = chunk_records(&records, |opcode, body| {
            match parse_record_checked(opcode, body) {
                Ok(rec) => self.on_record(rec),
                Err(e) => {
                    bad += 1;
                    log::warn!(
                        "{}: skipping a malformed record (opcode {opcode:#x}) in the chunk at offset {offset}: {e}",
                        self.path.display()
                    );
                }
            }
        });
        self.stats.bad_records += bad;
        if let Err(e) = r {
            problem.get_or_insert(e);
        }
        if let Some(e) = problem {
            self.stats.bad_chunks += 1;
            log::warn!(
                "{}: chunk at offset {offset} is damaged, the rest of it is skipped: {e}",
                self.path.display()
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
                    let left = match self.file.stream_position() {
                        Ok(pos) => self.file_len.saturating_sub(pos),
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
                    match parse_record_checked(opcode, data) {
                        Ok(Record::Chunk { header, data }) => {
                            let data = data.into_owned();
                            let offset = self.file.stream_position().unwrap_or(0);
                            self.unpack_chunk(&header, &data, offset);
                        }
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

/// Largest uncompressed chunk accepted (1 GiB). Writers close a chunk at a target size of
/// around 1 MB (rosbag2: 768 KiB) or after a single larger message; a claim beyond this is
/// treated as corrupt rather than allocated.
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// The records field of a chunk, decompressed. The output grows with the bytes the
/// decompressor actually produces (never reserved from the header's claim) and stops at the
/// header's `uncompressed_size`, itself capped at [`MAX_CHUNK_BYTES`]. On a decompression
/// error or short output, what was decompressed is returned with the error, so the records
/// before the damage can still be used.
pub fn decompress_chunk<'a>(
    header: &mcap::records::ChunkHeader,
    data: &'a [u8],
) -> (std::borrow::Cow<'a, [u8]>, Option<BagError>) {
    use std::borrow::Cow;
    let declared = header.uncompressed_size;
    if header.compression.is_empty() {
        return (Cow::Borrowed(data), None);
    }
    if declared > MAX_CHUNK_BYTES {
        return (
            Cow::Borrowed(&[]),
            Some(BagError::Corrupt(format!(
                "chunk claims {declared} uncompressed bytes (more than the {MAX_CHUNK_BYTES} accepted)"
            ))),
        );
    }
    // Start small: the claim is untrusted, the Vec grows as output arrives.
    let mut out = Vec::with_capacity((declared as usize).min(data.len().saturating_mul(4)));
    let r = match header.compression.as_str() {
        "zstd" => zstd::stream::read::Decoder::with_buffer(data)
            .and_then(|d| d.take(declared).read_to_end(&mut out)),
        "lz4" => lz4::Decoder::new(data).and_then(|d| d.take(declared).read_to_end(&mut out)),
        other => {
            return (
                Cow::Borrowed(&[]),
                Some(mcap::McapError::UnsupportedCompression(other.into()).into()),
            );
        }
    };
    let problem = match r {
        Err(e) => Some(BagError::Corrupt(format!(
            "{} decompression failed after {} bytes: {e}",
            header.compression,
            out.len()
        ))),
        Ok(_) if (out.len() as u64) < declared => Some(BagError::Corrupt(format!(
            "chunk decompresses to {} bytes, its header says {declared}",
            out.len()
        ))),
        Ok(_) => None,
    };
    (Cow::Owned(out), problem)
}

/// Splits a decompressed chunk into its records (`opcode u8, length u64 LE, body`), calling
/// `f(opcode, body)` for each. Every length is checked against the bytes that remain in the
/// chunk; the first record that does not fit (or stray bytes too short for a record header)
/// ends the chunk with [`BagError::Corrupt`], after the records before it were delivered.
pub fn chunk_records(mut rest: &[u8], mut f: impl FnMut(u8, &[u8])) -> Result<(), BagError> {
    while !rest.is_empty() {
        let Some((head, tail)) = rest.split_first_chunk::<9>() else {
            return Err(BagError::Corrupt(format!(
                "{} stray bytes at the end of a chunk",
                rest.len()
            )));
        };
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        if len > tail.len() as u64 {
            return Err(BagError::Corrupt(format!(
                "a record (opcode {opcode:#x}) claims {len} bytes, its chunk holds {} more",
                tail.len()
            )));
        }
        let (body, next) = tail.split_at(len as usize);
        f(opcode, body);
        rest = next;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use mcap::records::{ChunkHeader, op};

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend((body.len() as u64).to_le_bytes());
        r.extend(body);
        r
    }

    fn message(channel: u16, log_time: u64, payload: &[u8]) -> Vec<u8> {
        let mut b = channel.to_le_bytes().to_vec();
        b.extend(7u32.to_le_bytes()); // sequence
        b.extend(log_time.to_le_bytes());
        b.extend(log_time.to_le_bytes()); // publish time
        b.extend(payload);
        record(op::MESSAGE, &b)
    }

    fn header(compression: &str, records: &[u8], data: &[u8]) -> ChunkHeader {
        ChunkHeader {
            message_start_time: 1,
            message_end_time: 2,
            uncompressed_size: records.len() as u64,
            uncompressed_crc: crc32fast::hash(records),
            compression: compression.into(),
            compressed_size: data.len() as u64,
        }
    }

    fn compress(compression: &str, records: &[u8]) -> Vec<u8> {
        use std::io::Write;
        match compression {
            "zstd" => zstd::encode_all(records, 3).unwrap(),
            "lz4" => {
                let mut e = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
                e.write_all(records).unwrap();
                let (v, r) = e.finish();
                r.unwrap();
                v
            }
            _ => records.to_vec(),
        }
    }

    /// The fuzz finding: a record inside a compressed chunk claiming ~3.6e17 bytes made the
    /// mcap crate's chunk reader reserve that much (abort). Now it is a typed error after the
    /// records before it, in every compression.
    #[test]
    fn record_claiming_more_than_its_chunk_is_an_error_after_the_good_records() {
        for c in ["", "zstd", "lz4"] {
            let mut records = message(1, 10, b"first");
            records.extend(message(1, 11, b"second"));
            let mut bad = vec![op::MESSAGE];
            bad.extend(360_848_695_181_307_378u64.to_le_bytes());
            bad.extend([0u8; 30]);
            records.extend(&bad);
            let data = compress(c, &records);
            let (out, problem) = decompress_chunk(&header(c, &records, &data), &data);
            assert!(problem.is_none(), "{c}: {problem:?}");
            assert_eq!(&out[..], &records[..]);
            let mut got = Vec::new();
            let r = chunk_records(&out, |opcode, body| {
                if let Ok(Record::Message { data, .. }) = mcap::parse_record(opcode, body) {
                    got.push(data.into_owned());
                }
            });
            assert!(
                matches!(r, Err(BagError::Corrupt(ref m)) if m.contains("claims 360848695181307378")),
                "{c}: {r:?}"
            );
            assert_eq!(got, vec![b"first".to_vec(), b"second".to_vec()], "{c}");
        }
    }

    /// Fuzz finding: a Header record whose string claims ~4 GiB made the mcap crate reserve
    /// it. Strings and maps are now checked against the record first.
    #[test]
    fn strings_claiming_more_than_their_record_are_refused() {
        let mut header = 0xFFFF_0000u32.to_le_bytes().to_vec();
        header.extend(b"ros2");
        let r = parse_record_checked(op::HEADER, &header);
        assert!(
            matches!(r, Err(BagError::Corrupt(ref m)) if m.contains("4294901760")),
            "{r:?}"
        );
        // A channel whose metadata map holds a string longer than the map.
        let mut ch = vec![1, 0, 2, 0];
        for s in ["/cam", "cdr"] {
            ch.extend((s.len() as u32).to_le_bytes());
            ch.extend(s.as_bytes());
        }
        let mut good = ch.clone();
        good.extend(13u32.to_le_bytes());
        good.extend(1u32.to_le_bytes());
        good.extend(b"k");
        good.extend(4u32.to_le_bytes());
        good.extend(b"v123");
        match parse_record_checked(op::CHANNEL, &good) {
            Ok(Record::Channel(c)) => {
                assert_eq!((c.id, c.schema_id, c.topic.as_str()), (1, 2, "/cam"));
                assert_eq!(c.metadata.get("k").map(String::as_str), Some("v123"));
            }
            r => panic!("{r:?}"),
        }
        let mut bad = ch;
        bad.extend(9u32.to_le_bytes());
        bad.extend(1u32.to_le_bytes());
        bad.extend(b"k");
        bad.extend(u32::MAX.to_le_bytes());
        assert!(matches!(
            parse_record_checked(op::CHANNEL, &bad),
            Err(BagError::Corrupt(_))
        ));
        // Short fixed fields are the crate's (typed) error, not a panic.
        assert!(parse_record_checked(op::CHUNK_INDEX, &[0; 5]).is_err());
        assert!(parse_record_checked(op::ATTACHMENT, &[]).is_err());
    }

    #[test]
    fn uncompressed_size_claims_are_bounded() {
        let records = message(1, 10, &[0u8; 4096]);
        for c in ["zstd", "lz4"] {
            let data = compress(c, &records);
            // An absurd claim is refused without allocating it.
            let mut h = header(c, &records, &data);
            h.uncompressed_size = u64::MAX / 3;
            let (out, problem) = decompress_chunk(&h, &data);
            assert!(
                out.is_empty() && matches!(problem, Some(BagError::Corrupt(_))),
                "{c}"
            );
            // A large but accepted claim only costs what the data really decompresses to.
            h.uncompressed_size = MAX_CHUNK_BYTES;
            let (out, problem) = decompress_chunk(&h, &data);
            assert_eq!(&out[..], &records[..], "{c}");
            assert!(out.len() < 1 << 20);
            assert!(
                matches!(problem, Some(BagError::Corrupt(ref m)) if m.contains("decompresses to")),
                "{c}"
            );
            // A claim shorter than the data stops there (the rest is not records).
            h.uncompressed_size = 100;
            let (out, problem) = decompress_chunk(&h, &data);
            assert_eq!((out.len(), problem.is_none()), (100, true), "{c}");
        }
    }

    #[test]
    fn damaged_compressed_data_keeps_what_decompressed() {
        let mut records = Vec::new();
        for i in 0..2000u64 {
            records.extend(message(
                1,
                i,
                &(0..200).map(|k| (k * 7 + i) as u8).collect::<Vec<_>>(),
            ));
        }
        for c in ["zstd", "lz4"] {
            let data = compress(c, &records);
            // Truncated compressed stream: a prefix decompresses, then an error.
            let cut = &data[..data.len() / 2];
            let (out, problem) = decompress_chunk(&header(c, &records, cut), cut);
            assert!(problem.is_some(), "{c}");
            assert_eq!(&out[..], &records[..out.len()], "{c}: prefix");
            let mut n = 0;
            let _ = chunk_records(&out, |_, _| n += 1);
            assert!(n > 0 && n < 2000, "{c}: {n} records before the cut");
        }
        let h = header("brotli", &records, &records);
        let (_, problem) = decompress_chunk(&h, &records);
        assert!(matches!(
            problem,
            Some(BagError::Mcap(mcap::McapError::UnsupportedCompression(_)))
        ));
        assert!(matches!(
            chunk_records(&[1, 2, 3], |_, _| ()),
            Err(BagError::Corrupt(_))
        ));
        assert!(chunk_records(&[], |_, _| panic!()).is_ok());
    }
}
