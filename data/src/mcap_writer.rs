//! A writer of indexed MCAP files (<https://mcap.dev/spec>) that compresses whole chunks, on
//! threads of their own. The `mcap` crate's writer feeds every record to a streaming zstd context
//! in about seven small writes (opcode, length, each header field, the payload); for step-sized
//! messages that per-call work, all on the recording thread, cost more CPU than the compression
//! itself (a profile of `wgrl collect --env nav`: 19 % of the process's CPU against 24 % in
//! zstd's block compressor). Here a message is appended to a plain buffer, and a full chunk is
//! compressed in one call, as MCAP's C++ writer does. Reading stays with the `mcap` crate.
//!
//! Layout: magic, header, then chunks (schemas and channels inside the chunk of their first
//! message, as the `mcap` crate writes them) each followed by its message indexes, attachments
//! and metadata between chunks, then the summary (schemas, channels, statistics, chunk,
//! attachment and metadata indexes), its offsets, the footer and the closing magic.

use mcap::records::op;
use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const COMPRESSION: &str = "zstd";
/// A chunk is closed once its records reach this size: the unit a reader decompresses and the
/// unit of damage in a torn file.
pub const CHUNK_SIZE: usize = 4 << 20;
/// zstd's fast level −3: against level 1 it compresses step data about twice as fast (`zstd -b`
/// on nav's chunks: 894 against 467 MB/s), so a collection takes 6–17 % less CPU, for files
/// 11 % (nav) to 25 % (belt) larger; reading is as fast. The CPU is what the simulation needs.
const LEVEL: i32 = -3;

/// MCAP's primitive fields, little-endian, appended to a buffer.
trait Fields {
    fn u16(&mut self, v: u16);
    fn u32(&mut self, v: u32);
    fn u64(&mut self, v: u64);
    fn str(&mut self, s: &str);
    fn string_map(&mut self, m: &BTreeMap<String, String>);
    /// Appends `op`, a length, and what `body` appends, the length patched to fit.
    fn record(&mut self, op: u8, body: impl FnOnce(&mut Self));
}

impl Fields for Vec<u8> {
    fn u16(&mut self, v: u16) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn str(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.extend_from_slice(s.as_bytes());
    }
    fn string_map(&mut self, m: &BTreeMap<String, String>) {
        let bytes: usize = m.iter().map(|(k, v)| 8 + k.len() + v.len()).sum();
        self.u32(bytes as u32);
        for (k, v) in m {
            self.str(k);
            self.str(v);
        }
    }
    fn record(&mut self, op: u8, body: impl FnOnce(&mut Self)) {
        self.push(op);
        let at = self.len();
        self.u64(0);
        body(self);
        let len = (self.len() - at - 8) as u64;
        self[at..at + 8].copy_from_slice(&len.to_le_bytes());
    }
}

/// What a chunk's indexes need of its messages.
#[derive(Default)]
struct Messages {
    /// First and last `log_time`.
    bounds: Option<(u64, u64)>,
    /// Per channel: each message's `log_time` and offset in the chunk's records.
    index: BTreeMap<u16, Vec<(u64, u64)>>,
}

/// Widens `bounds` to take in `from..=to`.
fn widen(bounds: &mut Option<(u64, u64)>, (from, to): (u64, u64)) {
    *bounds = Some(bounds.map_or((from, to), |(a, b)| (a.min(from), b.max(to))));
}

/// The chunk being filled.
#[derive(Default)]
struct Chunk {
    records: Vec<u8>,
    messages: Messages,
}

/// A chunk handed to the compressors: its messages, and where its data comes back.
struct Pending {
    messages: Messages,
    result: mpsc::Receiver<Compressed>,
}

/// A chunk's records after compression, with the buffers to reuse.
struct Compressed {
    records: Vec<u8>,
    data: io::Result<Vec<u8>>,
    crc: u32,
}

struct Job {
    records: Vec<u8>,
    out: Vec<u8>,
    done: mpsc::SyncSender<Compressed>,
}

/// Threads that compress chunks, each with its own zstd context.
struct Compressors {
    jobs: Option<mpsc::Sender<Job>>,
    threads: Vec<JoinHandle<()>>,
}

impl Compressors {
    fn start(threads: usize) -> io::Result<Self> {
        let (tx, rx) = mpsc::channel::<Job>();
        let rx = Arc::new(Mutex::new(rx));
        let threads = (0..threads)
            .map(|i| {
                let rx = rx.clone();
                std::thread::Builder::new().name(format!("wgrl-zstd-{i}")).spawn(move || compress_jobs(&rx))
            })
            .collect::<io::Result<Vec<_>>>()?;
        Ok(Self { jobs: Some(tx), threads })
    }
}

impl Drop for Compressors {
    fn drop(&mut self) {
        self.jobs.take();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn compress_jobs(jobs: &Mutex<mpsc::Receiver<Job>>) {
    let mut zstd = zstd::bulk::Compressor::new(LEVEL);
    loop {
        let job = jobs.lock().unwrap_or_else(|e| e.into_inner()).recv();
        let Ok(Job { records, mut out, done }) = job else { return };
        let crc = crc32fast::hash(&records);
        let data = match &mut zstd {
            Ok(z) => {
                out.clear();
                out.reserve(zstd::zstd_safe::compress_bound(records.len()));
                z.compress_to_buffer(&records, &mut out).map(|_| out)
            }
            Err(e) => Err(io::Error::new(e.kind(), e.to_string())),
        };
        let _ = done.send(Compressed { records, data, crc });
    }
}

/// Writes an MCAP file. Channel and schema ids count from 1 in the order they are added.
pub struct McapWriter {
    out: BufWriter<File>,
    /// Bytes written so far.
    pos: u64,
    /// CRC of the bytes written so far: the data section's, then the summary's.
    crc: crc32fast::Hasher,
    chunk: Chunk,
    compressors: Compressors,
    /// Chunks being compressed, oldest first (they are written in this order).
    in_flight: VecDeque<Pending>,
    /// Record buffers back from written chunks.
    spare: Vec<(Vec<u8>, Vec<u8>)>,
    /// The summary's records, by group.
    schemas: Vec<u8>,
    channels: Vec<u8>,
    chunk_indexes: Vec<u8>,
    attachment_indexes: Vec<u8>,
    metadata_indexes: Vec<u8>,
    schema_count: u16,
    channel_count: u16,
    chunk_count: u32,
    attachment_count: u32,
    metadata_count: u32,
    message_counts: BTreeMap<u16, u64>,
    bounds: Option<(u64, u64)>,
}

impl McapWriter {
    /// Starts a file: magic and header, chunks compressed on one thread per core.
    pub fn create(file: File, library: &str) -> io::Result<Self> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(8);
        let mut w = Self {
            out: BufWriter::with_capacity(1 << 20, file),
            pos: 0,
            crc: crc32fast::Hasher::new(),
            chunk: Chunk::default(),
            compressors: Compressors::start(threads)?,
            in_flight: VecDeque::new(),
            spare: Vec::new(),
            schemas: Vec::new(),
            channels: Vec::new(),
            chunk_indexes: Vec::new(),
            attachment_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            schema_count: 0,
            channel_count: 0,
            chunk_count: 0,
            attachment_count: 0,
            metadata_count: 0,
            message_counts: BTreeMap::new(),
            bounds: None,
        };
        let mut header = MAGIC.to_vec();
        header.record(op::HEADER, |r| {
            r.str("");
            r.str(library);
        });
        w.emit(&header)?;
        Ok(w)
    }

    /// Adds a schema; returns its id.
    pub fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> u16 {
        self.schema_count += 1;
        let id = self.schema_count;
        let at = self.schemas.len();
        self.schemas.record(op::SCHEMA, |r| {
            r.u16(id);
            r.str(name);
            r.str(encoding);
            r.u32(data.len() as u32);
            r.extend_from_slice(data);
        });
        self.chunk.records.extend_from_slice(&self.schemas[at..]);
        id
    }

    /// Adds a channel of messages with `schema`; returns its id.
    pub fn add_channel(
        &mut self,
        schema: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> u16 {
        self.channel_count += 1;
        let id = self.channel_count;
        let at = self.channels.len();
        self.channels.record(op::CHANNEL, |r| {
            r.u16(id);
            r.u16(schema);
            r.str(topic);
            r.str(message_encoding);
            r.string_map(metadata);
        });
        self.chunk.records.extend_from_slice(&self.channels[at..]);
        id
    }

    /// Adds a message to the current chunk (publish time = log time).
    pub fn write_message(&mut self, channel: u16, sequence: u32, log_time: u64, data: &[u8]) -> io::Result<()> {
        let c = &mut self.chunk;
        c.messages.index.entry(channel).or_default().push((log_time, c.records.len() as u64));
        widen(&mut c.messages.bounds, (log_time, log_time));
        c.records.push(op::MESSAGE);
        c.records.u64(22 + data.len() as u64);
        c.records.u16(channel);
        c.records.u32(sequence);
        c.records.u64(log_time);
        c.records.u64(log_time);
        c.records.extend_from_slice(data);
        *self.message_counts.entry(channel).or_default() += 1;
        if c.records.len() >= CHUNK_SIZE {
            self.close_chunk()?;
        }
        Ok(())
    }

    /// Writes an attachment (after the chunks so far).
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> io::Result<()> {
        let mut rec = Vec::with_capacity(data.len() + 64);
        rec.record(op::ATTACHMENT, |r| {
            r.u64(0);
            r.u64(0);
            r.str(name);
            r.str(media_type);
            r.u64(data.len() as u64);
            r.extend_from_slice(data);
            let crc = crc32fast::hash(&r[9..]);
            r.u32(crc);
        });
        let offset = self.write_between(&rec)?;
        self.attachment_count += 1;
        self.attachment_indexes.record(op::ATTACHMENT_INDEX, |r| {
            r.u64(offset);
            r.u64(rec.len() as u64);
            r.u64(0);
            r.u64(0);
            r.u64(data.len() as u64);
            r.str(name);
            r.str(media_type);
        });
        Ok(())
    }

    /// Writes a metadata record (after the chunks so far).
    pub fn write_metadata(&mut self, name: &str, metadata: &BTreeMap<String, String>) -> io::Result<()> {
        let mut rec = Vec::new();
        rec.record(op::METADATA, |r| {
            r.str(name);
            r.string_map(metadata);
        });
        let offset = self.write_between(&rec)?;
        self.metadata_count += 1;
        self.metadata_indexes.record(op::METADATA_INDEX, |r| {
            r.u64(offset);
            r.u64(rec.len() as u64);
            r.str(name);
        });
        Ok(())
    }

    /// Writes the last chunks, the data end, the summary and the footer, and flushes.
    pub fn finish(mut self) -> io::Result<()> {
        self.drain()?;
        let data_crc = self.crc.clone().finalize();
        let mut end = Vec::new();
        end.record(op::DATA_END, |r| r.u32(data_crc));
        self.emit(&end)?;

        let summary_start = self.pos;
        self.crc = crc32fast::Hasher::new();
        let mut statistics = Vec::new();
        statistics.record(op::STATISTICS, |r| {
            r.u64(self.message_counts.values().sum());
            r.u16(self.schema_count);
            r.u32(self.channel_count as u32);
            r.u32(self.attachment_count);
            r.u32(self.metadata_count);
            r.u32(self.chunk_count);
            let (start, end) = self.bounds.unwrap_or((0, 0));
            r.u64(start);
            r.u64(end);
            r.u32(10 * self.message_counts.len() as u32);
            for (&channel, &count) in &self.message_counts {
                r.u16(channel);
                r.u64(count);
            }
        });
        let groups = [
            (op::SCHEMA, std::mem::take(&mut self.schemas)),
            (op::CHANNEL, std::mem::take(&mut self.channels)),
            (op::STATISTICS, statistics),
            (op::CHUNK_INDEX, std::mem::take(&mut self.chunk_indexes)),
            (op::ATTACHMENT_INDEX, std::mem::take(&mut self.attachment_indexes)),
            (op::METADATA_INDEX, std::mem::take(&mut self.metadata_indexes)),
        ];
        let mut offsets = Vec::new();
        for (group, records) in groups.iter().filter(|(_, r)| !r.is_empty()) {
            offsets.record(op::SUMMARY_OFFSET, |r| {
                r.push(*group);
                r.u64(self.pos);
                r.u64(records.len() as u64);
            });
            self.emit(records)?;
        }
        let summary_offset_start = self.pos;
        self.emit(&offsets)?;
        let mut footer = vec![op::FOOTER];
        footer.u64(8 + 8 + 4);
        footer.u64(summary_start);
        footer.u64(summary_offset_start);
        // The summary's CRC covers the footer up to the CRC itself.
        self.crc.update(&footer);
        footer.u32(self.crc.clone().finalize());
        self.out.write_all(&footer)?;
        self.out.write_all(MAGIC)?;
        self.out.flush()
    }

    /// Writes a record between chunks, after those so far; returns its offset.
    fn write_between(&mut self, record: &[u8]) -> io::Result<u64> {
        self.drain()?;
        let offset = self.pos;
        self.emit(record)?;
        Ok(offset)
    }

    /// Writes raw bytes, counting them and folding them into the CRC.
    fn emit(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.out.write_all(bytes)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }

    /// Hands the current chunk to the compressors; writes the oldest ones while more are in
    /// flight than there are threads to compress them.
    fn close_chunk(&mut self) -> io::Result<()> {
        if self.chunk.records.is_empty() {
            return Ok(());
        }
        // The chunk's records go to a compressor; a spare buffer takes their place.
        let (mut records, out) = self.spare.pop().unwrap_or_default();
        records.clear();
        std::mem::swap(&mut records, &mut self.chunk.records);
        let (done, result) = mpsc::sync_channel(1);
        let jobs = self.compressors.jobs.as_ref().expect("compressors run until drop");
        jobs.send(Job { records, out, done }).map_err(|_| io::Error::other("the chunk compressors stopped"))?;
        self.in_flight.push_back(Pending { messages: std::mem::take(&mut self.chunk.messages), result });
        while self.in_flight.len() > self.compressors.threads.len() {
            self.write_oldest()?;
        }
        Ok(())
    }

    /// Closes the current chunk and writes every chunk in flight, for a record that goes between
    /// chunks.
    fn drain(&mut self) -> io::Result<()> {
        // Schemas and channels with no message yet go between chunks too: a chunk without
        // messages would have no message index, which indexed readers refuse.
        let bare = self.chunk.messages.index.is_empty();
        if !bare {
            self.close_chunk()?;
        }
        while !self.in_flight.is_empty() {
            self.write_oldest()?;
        }
        if bare {
            let mut records = std::mem::take(&mut self.chunk.records);
            self.emit(&records)?;
            records.clear();
            self.chunk.records = records;
        }
        Ok(())
    }

    /// Waits for the oldest chunk in flight and writes it, its message indexes, and its entry in
    /// the chunk index.
    fn write_oldest(&mut self) -> io::Result<()> {
        let Some(Pending { messages, result }) = self.in_flight.pop_front() else { return Ok(()) };
        let Compressed { records, data, crc } =
            result.recv().map_err(|_| io::Error::other("a chunk compressor stopped"))?;
        let data = data?;
        let (start, end) = messages.bounds.unwrap_or((0, 0));
        let mut head = Vec::with_capacity(64);
        head.push(op::CHUNK);
        head.u64(8 + 8 + 8 + 4 + 4 + COMPRESSION.len() as u64 + 8 + data.len() as u64);
        head.u64(start);
        head.u64(end);
        head.u64(records.len() as u64);
        head.u32(crc);
        head.str(COMPRESSION);
        head.u64(data.len() as u64);
        let chunk_start = self.pos;
        self.emit(&head)?;
        self.emit(&data)?;
        let chunk_length = self.pos - chunk_start;

        let mut indexes = Vec::new();
        let mut offsets = BTreeMap::new();
        for (&channel, entries) in &messages.index {
            offsets.insert(channel, self.pos + indexes.len() as u64);
            indexes.record(op::MESSAGE_INDEX, |r| {
                r.u16(channel);
                r.u32(16 * entries.len() as u32);
                for &(time, offset) in entries {
                    r.u64(time);
                    r.u64(offset);
                }
            });
        }
        self.emit(&indexes)?;

        self.chunk_count += 1;
        if let Some(chunk_bounds) = messages.bounds {
            widen(&mut self.bounds, chunk_bounds);
        }
        self.chunk_indexes.record(op::CHUNK_INDEX, |r| {
            r.u64(start);
            r.u64(end);
            r.u64(chunk_start);
            r.u64(chunk_length);
            r.u32(10 * offsets.len() as u32);
            for (&channel, &offset) in &offsets {
                r.u16(channel);
                r.u64(offset);
            }
            r.u64(indexes.len() as u64);
            r.str(COMPRESSION);
            r.u64(data.len() as u64);
            r.u64(records.len() as u64);
        });
        self.spare.push((records, data));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

    /// Every record of `bytes` through the `mcap` crate's linear reader with all CRCs checked
    /// (chunks, data section, summary section), as (opcode, record count).
    fn read_linear(bytes: &[u8]) -> Result<BTreeMap<u8, usize>, mcap::McapError> {
        let options = LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true);
        let mut reader = LinearReader::new_with_options(options);
        let mut rest = bytes;
        let mut counts = BTreeMap::new();
        while let Some(event) = reader.next_event() {
            match event? {
                LinearReadEvent::ReadRequest(n) => {
                    let n = n.min(rest.len());
                    reader.insert(n).copy_from_slice(&rest[..n]);
                    reader.notify_read(n);
                    rest = &rest[n..];
                }
                LinearReadEvent::Record { opcode, .. } => *counts.entry(opcode).or_default() += 1,
            }
        }
        Ok(counts)
    }

    #[test]
    fn files_read_back_through_the_mcap_crate_linearly_and_by_their_indexes() {
        let path = std::env::temp_dir().join(format!("wgrl-mcap-writer-{}.mcap", std::process::id()));
        let meta = BTreeMap::from([("env".to_string(), "nav".to_string())]);
        let mut w = McapWriter::create(File::create(&path).unwrap(), "wgrl test").unwrap();
        let schema = w.add_schema("s", "jsonschema", b"{}");
        let a = w.add_channel(schema, "/a", "json", &meta);
        w.attach("config.json", "application/json", b"{\"x\": 1}").unwrap();
        // A channel added after the first chunk started, and enough messages for several chunks.
        let b = w.add_channel(schema, "/b", "json", &BTreeMap::new());
        let n = 3 * CHUNK_SIZE / 1000;
        let payload = |i: usize| format!("{i:0>990}").into_bytes();
        for i in 0..n {
            w.write_message(if i % 3 == 0 { b } else { a }, i as u32, 1000 * i as u64, &payload(i)).unwrap();
        }
        w.write_metadata("episode", &meta).unwrap();
        w.finish().unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(&path).unwrap();

        let counts = read_linear(&bytes).unwrap();
        assert_eq!(counts[&op::MESSAGE], n);
        assert_eq!((counts[&op::ATTACHMENT], counts[&op::METADATA]), (1, 1));
        // Channels in their chunks and again in the summary.
        assert_eq!((counts[&op::SCHEMA], counts[&op::CHANNEL]), (2, 4));

        let messages = mcap::MessageStream::new(&bytes).unwrap().collect::<Result<Vec<_>, _>>().unwrap();
        for (i, m) in messages.iter().enumerate() {
            assert_eq!(m.channel.topic, if i % 3 == 0 { "/b" } else { "/a" });
            assert_eq!((m.sequence, m.log_time, m.publish_time), (i as u32, 1000 * i as u64, 1000 * i as u64));
            assert_eq!(m.data.as_ref(), payload(i).as_slice());
        }
        assert_eq!(messages[1].channel.metadata, meta);

        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let stats = summary.stats.clone().unwrap();
        assert_eq!(stats.message_count, n as u64);
        assert_eq!(
            stats.channel_message_counts,
            BTreeMap::from([(a, (n - n.div_ceil(3)) as u64), (b, n.div_ceil(3) as u64)])
        );
        assert_eq!(
            (stats.schema_count, stats.channel_count, stats.attachment_count, stats.metadata_count),
            (1, 2, 1, 1)
        );
        assert_eq!((stats.message_start_time, stats.message_end_time), (0, 1000 * (n as u64 - 1)));
        assert!(summary.chunk_indexes.len() >= 3, "{} chunks", summary.chunk_indexes.len());
        assert_eq!(stats.chunk_count as usize, summary.chunk_indexes.len());
        // Every message index entry leads to its message.
        let mut indexed = 0;
        for chunk in &summary.chunk_indexes {
            for (channel, entries) in summary.read_message_indexes(&bytes, chunk).unwrap() {
                for e in &entries {
                    assert!(chunk.message_start_time <= e.log_time && e.log_time <= chunk.message_end_time);
                }
                // Seeking decompresses the chunk up to the message: a few per chunk.
                for e in entries.iter().step_by(997) {
                    let m = summary.seek_message(&bytes, chunk, e).unwrap();
                    assert_eq!((m.channel.id, m.log_time), (channel.id, e.log_time));
                    assert_eq!(m.data.as_ref(), payload((m.log_time / 1000) as usize).as_slice());
                }
                indexed += entries.len();
            }
        }
        assert_eq!(indexed, n);
        let attachment = mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).unwrap();
        assert_eq!((attachment.name.as_str(), attachment.data.as_ref()), ("config.json", b"{\"x\": 1}".as_slice()));
        assert_eq!(mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap().metadata, meta);

        // The CRCs are real: one flipped bit in the summary is caught.
        // (40 bytes from the end: a summary offset's group length, 3 bytes before the footer.)
        let at = bytes.len() - 40;
        assert!(at as u64 > mcap::read::footer(&bytes).unwrap().summary_offset_start);
        bytes[at] ^= 1;
        assert!(matches!(read_linear(&bytes), Err(mcap::McapError::BadSummaryCrc { .. })));
    }
}
