//! Reading a dataset: chunks read and CRC-checked on a thread of their own, decompressed on one
//! thread per core, and assembled into complete episodes in file order.

use crate::collect::*;
use crate::format::*;
use crate::record::*;
use std::collections::HashMap;
use std::path::Path;
use std::sync::mpsc;
use std::thread::JoinHandle;

/// Records of an MCAP file as read and decompressed: one buffer, and each record's opcode and
/// bytes in it.
#[derive(Default)]
struct RecordBatch {
    bytes: Vec<u8>,
    records: Vec<(u8, std::ops::Range<usize>)>,
}

impl RecordBatch {
    fn push(&mut self, opcode: u8, data: &[u8]) {
        let start = self.bytes.len();
        self.bytes.extend_from_slice(data);
        self.records.push((opcode, start..self.bytes.len()));
    }
}

/// Why reading stopped early.
enum ReadEnd {
    Io(std::io::Error),
    /// Where the file stops being MCAP (truncated, corrupt); the records before it were sent.
    Damage(String),
}

/// A piece of the file for a decompressing thread: a chunk, the records between two chunks, or
/// why the file ended early.
enum Piece {
    Chunk(mcap::records::ChunkHeader, Vec<u8>),
    Records(RecordBatch),
    End(ReadEnd),
}

/// Threads that decompress chunks (up to 4, one per core): chunks are independent, and a single
/// thread decompressing was the bottleneck of reading (belt: that thread busy all the time, the
/// decoding 60 %).
fn decompressors() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).min(4)
}

/// A file's records in file order, chunks decompressed: one thread splits the file into pieces
/// and deals them to [`decompressors`] threads in turn, and [`Records::next`] takes their
/// results in the same turns, a few pieces ahead of the decoding.
struct Records {
    turns: Vec<mpsc::Receiver<Result<RecordBatch, ReadEnd>>>,
    next: usize,
    threads: Vec<JoinHandle<()>>,
}

impl Records {
    fn open(file: std::fs::File) -> std::io::Result<Self> {
        let (mut pieces, mut turns, mut threads) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..decompressors() {
            let (piece_tx, piece_rx) = mpsc::sync_channel(2);
            let (done_tx, done_rx) = mpsc::sync_channel(2);
            let name = format!("wgrl-unzstd-{k}");
            threads.push(std::thread::Builder::new().name(name).spawn(move || decompress(piece_rx, done_tx))?);
            pieces.push(piece_tx);
            turns.push(done_rx);
        }
        threads.push(std::thread::Builder::new().name("wgrl-reader".into()).spawn(move || split(file, pieces))?);
        Ok(Self { turns, next: 0, threads })
    }

    /// The next batch of records; `None` at the end of the file.
    fn next(&mut self) -> Option<Result<RecordBatch, ReadEnd>> {
        let batch = self.turns[self.next].recv().ok();
        self.next = (self.next + 1) % self.turns.len();
        batch
    }
}

impl Drop for Records {
    fn drop(&mut self) {
        // Hanging up stops the threads at their next send.
        self.turns.clear();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Reads `file`'s records and deals them out as pieces, one to each receiver in turn, until the
/// end, the damage, or a receiver hangs up.
fn split(mut file: std::fs::File, to: Vec<mpsc::SyncSender<Piece>>) {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    use std::io::Read;
    // A corrupt length must not make the reader allocate without bound: records are refused past
    // 1 GiB (wgrl writes 4 MiB chunks), and the file is fed in pieces, so that a length pointing
    // past the end costs no more than the file has.
    let options = LinearReaderOptions::default().with_emit_chunks(true).with_record_length_limit(1 << 30);
    let mut reader = LinearReader::new_with_options(options);
    let mut turn = 0;
    let mut send = |piece| {
        let sent = to[turn].send(piece).is_ok();
        turn = (turn + 1) % to.len();
        sent
    };
    let mut between = RecordBatch::default();
    let end = loop {
        match reader.next_event() {
            None => break None,
            Some(Ok(LinearReadEvent::ReadRequest(need))) => match file.read(reader.insert(need.min(8 << 20))) {
                Ok(n) => reader.notify_read(n),
                Err(e) => break Some(ReadEnd::Io(e)),
            },
            Some(Ok(LinearReadEvent::Record { opcode: mcap::records::op::CHUNK, data })) => {
                let chunk = match mcap::parse_record(mcap::records::op::CHUNK, data) {
                    Ok(mcap::records::Record::Chunk { header, data }) => Piece::Chunk(header, data.to_vec()),
                    Ok(_) => unreachable!("a chunk opcode parses as a chunk"),
                    Err(e) => break Some(ReadEnd::Damage(e.to_string())),
                };
                if !between.records.is_empty() && !send(Piece::Records(std::mem::take(&mut between))) {
                    return;
                }
                if !send(chunk) {
                    return;
                }
            }
            // Message indexes (after every chunk) index what a linear read sees anyway; dropped
            // here, they no longer separate the chunks, which then alternate between the threads.
            Some(Ok(LinearReadEvent::Record { opcode: mcap::records::op::MESSAGE_INDEX, .. })) => {}
            Some(Ok(LinearReadEvent::Record { opcode, data })) => between.push(opcode, data),
            Some(Err(e)) => break Some(ReadEnd::Damage(e.to_string())),
        }
    };
    if between.records.is_empty() || send(Piece::Records(between)) {
        if let Some(end) = end {
            send(Piece::End(end));
        }
    }
}

/// Turns each piece into a batch of records: a chunk is decompressed, its CRC checked before
/// any of its records are used (a flipped bit in compressed data can decompress to wrong numbers
/// without zstd noticing), and split into records.
fn decompress(pieces: mpsc::Receiver<Piece>, done: mpsc::SyncSender<Result<RecordBatch, ReadEnd>>) {
    let mut zstd = zstd::bulk::Decompressor::new();
    for piece in pieces {
        let batch = match piece {
            Piece::Records(batch) => Ok(batch),
            Piece::End(end) => Err(end),
            Piece::Chunk(header, data) => match &mut zstd {
                Ok(zstd) => unchunk(zstd, &header, data).map_err(ReadEnd::Damage),
                Err(e) => Err(ReadEnd::Io(std::io::Error::new(e.kind(), e.to_string()))),
            },
        };
        if done.send(batch).is_err() {
            return;
        }
    }
}

fn unchunk(
    zstd: &mut zstd::bulk::Decompressor,
    header: &mcap::records::ChunkHeader,
    data: Vec<u8>,
) -> Result<RecordBatch, String> {
    let size = header.uncompressed_size;
    // A corrupt header must not make us allocate without bound (wgrl writes 4 MiB chunks).
    if size > 1 << 30 {
        return Err(format!("a chunk claims {size} bytes uncompressed"));
    }
    let bytes = match header.compression.as_str() {
        "" => data,
        "zstd" => {
            let mut out = Vec::with_capacity(size as usize);
            zstd.decompress_to_buffer(&data, &mut out).map_err(|e| format!("a chunk does not decompress: {e}"))?;
            out
        }
        other => return Err(format!("chunk compression '{other}' is not supported")),
    };
    if bytes.len() as u64 != size {
        return Err(format!("a chunk decompressed to {} bytes, its header says {size}", bytes.len()));
    }
    let crc = crc32fast::hash(&bytes);
    if header.uncompressed_crc != 0 && crc != header.uncompressed_crc {
        return Err(format!("chunk CRC mismatch: {crc:08x}, its header says {:08x}", header.uncompressed_crc));
    }
    let mut records = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let len = bytes.get(at + 1..at + 9).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")));
        let end = len.and_then(|n| (at as u64 + 9).checked_add(n)).filter(|&end| end <= bytes.len() as u64);
        let Some(end) = end else { return Err(format!("a record inside a chunk is cut short at byte {at}")) };
        records.push((bytes[at], at + 9..end as usize));
        at = end as usize;
    }
    Ok(RecordBatch { bytes, records })
}

/// A dataset read back from a file.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub info: RunInfo,
    /// Complete episodes, in file order.
    pub episodes: Vec<Episode>,
    /// Set when the file is truncated or corrupt: what went wrong and how much was readable.
    /// The episodes above are the complete ones before the damage.
    pub damage: Option<String>,
}

impl Dataset {
    pub fn steps(&self) -> usize {
        self.episodes.iter().map(Episode::len).sum()
    }
}

/// Reads every complete episode of a file. A damaged file is not an error: the complete
/// episodes before the damage are returned, with `damage` saying what happened.
pub fn read(path: &Path) -> Result<Dataset, DatasetError> {
    let mut episodes = Vec::new();
    let (info, damage) = stream(path, |_, ep| {
        episodes.push(ep);
        Ok(())
    })?;
    Ok(Dataset { info, episodes, damage })
}

/// Hands every complete episode of a file to `each`, in file order, reading the file a piece
/// at a time ([`Records`]): only a few chunks and the episodes still being assembled are in
/// memory, so files larger than memory stream through. Returns the run
/// info and, for a damaged file, what happened (the complete episodes before it were handed
/// over), as [`read`].
pub fn stream(
    path: &Path,
    mut each: impl FnMut(&RunInfo, Episode) -> Result<(), DatasetError>,
) -> Result<(RunInfo, Option<String>), DatasetError> {
    let io = |source| DatasetError::Io { path: path.into(), source };
    let file = std::fs::File::open(path).map_err(io)?;
    let format = |message: String| DatasetError::Format { path: path.into(), message };
    // Reading and decompressing run on threads of their own, a few chunks ahead.
    let mut batches = Records::open(file).map_err(io)?;
    let mut assembly = Assembly::default();
    let mut damage = None;
    'file: while let Some(batch) = batches.next() {
        let RecordBatch { bytes, records } = match batch {
            Ok(batch) => batch,
            Err(ReadEnd::Io(source)) => return Err(io(source)),
            Err(ReadEnd::Damage(e)) => {
                damage = Some(assembly.damaged(&e));
                break;
            }
        };
        for (opcode, span) in records {
            match mcap::parse_record(opcode, &bytes[span]) {
                Ok(record) => {
                    if let Some((info, episode)) = assembly.take(record).map_err(format)? {
                        each(info, episode)?;
                    }
                }
                Err(e) => {
                    damage = Some(assembly.damaged(&e));
                    break 'file;
                }
            }
        }
    }
    drop(batches);
    let info = assembly.info.ok_or_else(|| match &damage {
        Some(d) if assembly.topics.is_empty() => DatasetError::Mcap { path: path.into(), message: d.clone() },
        Some(d) => format(format!("no {STEP_TOPIC} channel before the damage: {d}")),
        None => format(format!("no {STEP_TOPIC} channel: not a wgrl dataset")),
    })?;
    Ok((info, damage))
}

/// Episodes put together from a file's records, one record at a time in file order.
#[derive(Default)]
struct Assembly {
    topics: HashMap<u16, String>,
    /// The file's run: its first step channel's (a merged file has one step channel per run).
    info: Option<RunInfo>,
    runs: HashMap<u16, RunInfo>,
    /// Episodes begun, by (channel, env, episode).
    partial: HashMap<(u16, u32, u32), Running>,
    complete: usize,
    messages: usize,
    /// The step message being taken, its arrays reused from one message to the next.
    step: StepRecord,
}

impl Assembly {
    /// What to report where the file stops being readable.
    fn damaged(&self, e: &dyn std::fmt::Display) -> String {
        format!("{e} after {} messages; {} complete episodes before it are kept", self.messages, self.complete)
    }

    /// Takes one record; a step message that ends an episode gives back that episode and the
    /// run of its channel. Errors are the file's format faults, described.
    fn take(&mut self, record: mcap::records::Record<'_>) -> Result<Option<(&RunInfo, Episode)>, String> {
        match record {
            mcap::records::Record::Channel(c) => {
                if c.topic == STEP_TOPIC {
                    let mut run = RunInfo::from_channel_metadata(&c.metadata)?;
                    run.encoding = match c.message_encoding.as_str() {
                        "json" => StepEncoding::Json,
                        "cdr" => StepEncoding::Cdr,
                        other => return Err(format!("{STEP_TOPIC}: unknown message encoding '{other}'")),
                    };
                    if let Some(first) = &self.info {
                        let dims = |r: &RunInfo| (r.env.clone(), r.obs_dim, r.priv_dim, r.action_dim);
                        if dims(first) != dims(&run) {
                            return Err(format!(
                                "step channels disagree: {} {}/{}/{} and {} {}/{}/{}",
                                first.env,
                                first.obs_dim,
                                first.priv_dim,
                                first.action_dim,
                                run.env,
                                run.obs_dim,
                                run.priv_dim,
                                run.action_dim
                            ));
                        }
                    }
                    self.info.get_or_insert_with(|| run.clone());
                    self.runs.insert(c.id, run);
                }
                self.topics.insert(c.id, c.topic);
                Ok(None)
            }
            mcap::records::Record::Message { header, data } => {
                self.messages += 1;
                if self.topics.get(&header.channel_id).map(String::as_str) != Some(STEP_TOPIC) {
                    return Ok(None);
                }
                let messages = self.messages;
                let info = self
                    .runs
                    .get(&header.channel_id)
                    .ok_or_else(|| format!("a step message precedes the {STEP_TOPIC} channel"))?;
                match info.encoding {
                    StepEncoding::Json => {
                        serde_json::from_slice(&data).map(|m| self.step = m).map_err(|e| e.to_string())
                    }
                    StepEncoding::Cdr => self.step.read_cdr(&data),
                }
                .map_err(|e| format!("step message {messages}: {e}"))?;
                let m = &self.step;
                let key = (header.channel_id, m.env, m.episode);
                let check = |what: &str, v: &[f32], dim: usize| match v.len() == dim {
                    true => Ok(()),
                    false => {
                        Err(format!("step message {messages}: '{what}' has {} values, the channel says {dim}", v.len()))
                    }
                };
                check("obs", &m.obs, info.obs_dim)?;
                check("priv_obs", &m.priv_obs, info.priv_dim)?;
                check("action", &m.action, info.action_dim)?;
                let r = self.partial.entry(key).or_default();
                if m.t != r.rewards.len() {
                    let prev = r.rewards.len() as i64 - 1;
                    return Err(format!("env {} episode {}: step {} follows step {prev}", key.1, key.2, m.t));
                }
                if m.t == 0 {
                    r.start_step = header.log_time;
                }
                r.obs.extend_from_slice(&m.obs);
                r.priv_obs.extend_from_slice(&m.priv_obs);
                r.actions.extend_from_slice(&m.action);
                r.rewards.push(m.reward);
                r.success.push(m.success);
                if !(m.terminated || m.truncated) {
                    return Ok(None);
                }
                let final_obs = m
                    .final_obs
                    .as_deref()
                    .ok_or_else(|| format!("step message {messages} ends an episode without 'final_obs'"))?;
                check("final_obs", final_obs, info.obs_dim)?;
                let final_priv_obs = m.final_priv_obs.as_deref().unwrap_or(&m.priv_obs);
                check("final_priv_obs", final_priv_obs, info.priv_dim)?;
                let mut r = self.partial.remove(&key).expect("entry exists");
                r.obs.extend_from_slice(final_obs);
                r.priv_obs.extend_from_slice(final_priv_obs);
                let start_step = (r.start_step as f64 * info.control_hz as f64 / 1e9).round() as u64;
                self.complete += 1;
                let episode = Episode {
                    env_index: key.1,
                    index: key.2,
                    obs: r.obs,
                    priv_obs: r.priv_obs,
                    actions: r.actions,
                    rewards: r.rewards,
                    success: r.success,
                    terminated: m.terminated,
                    start_step,
                    // Camera frames and scenes are for looking at, not for learning: not read back.
                    frames: Vec::new(),
                    scenes: Vec::new(),
                };
                Ok(Some((info, episode)))
            }
            _ => Ok(None),
        }
    }
}
