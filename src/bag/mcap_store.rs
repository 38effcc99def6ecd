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
    file_len: u64,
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
        let file_len = f.metadata()?.len();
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
            let rec = mcap::parse_record(mcap::records::op::CHUNK, &buf[9..])?;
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
            match mcap::parse_record(opcode, body) {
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
                    match mcap::parse_record(opcode, data) {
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
