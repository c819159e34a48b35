//! Writing a dataset: the [`Recorder`] hands complete episodes to a writer thread that encodes
//! their steps (JSON or CDR) and appends them to an MCAP file.

use crate::cdr::*;
use crate::format::*;
use crate::foxglove::*;
use crate::mcap_writer::McapWriter;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;

/// A `/rl/step` message (schema `wgrl.Step`), serialized straight from the episode's arrays.
#[derive(serde::Serialize)]
struct StepMessage<'a> {
    env: u32,
    episode: u32,
    t: u32,
    obs: &'a [f32],
    priv_obs: &'a [f32],
    action: &'a [f32],
    reward: f32,
    terminated: bool,
    truncated: bool,
    success: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    stage: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    final_obs: Option<&'a [f32]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    final_priv_obs: Option<&'a [f32]>,
}

impl StepMessage<'_> {
    fn to_cdr(&self, buf: &mut Vec<u8>) {
        let mut w = Cdr::start(buf);
        w.u32(self.env);
        w.u32(self.episode);
        w.u32(self.t);
        w.f32s(self.obs);
        w.f32s(self.priv_obs);
        w.f32s(self.action);
        w.f32(self.reward);
        w.bool(self.terminated);
        w.bool(self.truncated);
        w.bool(self.success);
        w.u32(self.stage.map_or(u32::MAX, |s| s));
        w.f32s(self.final_obs.unwrap_or(&[]));
        w.f32s(self.final_priv_obs.unwrap_or(&[]));
    }
}

/// A `/rl/step` message as read back.
#[derive(Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct StepRecord {
    pub(crate) env: u32,
    pub(crate) episode: u32,
    pub(crate) t: usize,
    pub(crate) obs: Vec<f32>,
    pub(crate) priv_obs: Vec<f32>,
    pub(crate) action: Vec<f32>,
    pub(crate) reward: f32,
    pub(crate) terminated: bool,
    pub(crate) truncated: bool,
    pub(crate) success: bool,
    /// Also in `priv_obs`, where it is read from.
    #[serde(default, rename = "stage")]
    pub(crate) _stage: Option<u32>,
    #[serde(default)]
    pub(crate) final_obs: Option<Vec<f32>>,
    #[serde(default)]
    pub(crate) final_priv_obs: Option<Vec<f32>>,
}

impl StepRecord {
    /// Decodes a CDR step message into `self`, refilling its arrays (no allocation per step).
    pub(crate) fn read_cdr(&mut self, data: &[u8]) -> Result<(), String> {
        let mut r = CdrReader::new(data)?;
        (self.env, self.episode, self.t) = (r.u32()?, r.u32()?, r.u32()? as usize);
        r.f32s_into(&mut self.obs)?;
        r.f32s_into(&mut self.priv_obs)?;
        r.f32s_into(&mut self.action)?;
        self.reward = r.f32()?;
        (self.terminated, self.truncated, self.success) = (r.bool()?, r.bool()?, r.bool()?);
        let stage = r.u32()?;
        self._stage = (stage != u32::MAX).then_some(stage);
        let last = self.terminated || self.truncated;
        let mut final_obs = self.final_obs.take().unwrap_or_default();
        r.f32s_into(&mut final_obs)?;
        self.final_obs = last.then_some(final_obs);
        // Absent from files written before it was added.
        self.final_priv_obs = match r.at_end() {
            true => None,
            false => {
                let mut v = self.final_priv_obs.take().unwrap_or_default();
                r.f32s_into(&mut v)?;
                last.then_some(v)
            }
        };
        Ok(())
    }
}

/// Writes episodes to an MCAP file from a thread of its own, so serialization and compression
/// do not hold up the simulation. The file is written as `<path>.partial` and renamed to `path`
/// when finished; a run that dies leaves the `.partial` file, readable up to the damage.
pub struct Recorder {
    tx: Option<mpsc::SyncSender<WriteBatch>>,
    /// Written episodes of [`collect`]'s batches, handed back so that it refills their buffers
    /// instead of allocating (and page-faulting in) fresh ones for every episode. Unbounded, as
    /// the collector takes one back for each episode it hands over.
    spares: mpsc::Receiver<Episode>,
    thread: Option<JoinHandle<Result<u64, DatasetError>>>,
    path: PathBuf,
    /// `<path>.lock`: one writer of `path` at a time.
    _lock: wgrl_engine::WriteLock,
}

impl Recorder {
    /// Starts a file for episodes of `info`'s run, with `config` attached as `config.json`.
    pub fn create(path: &Path, info: RunInfo, config: &Value) -> Result<Self, DatasetError> {
        let lock = wgrl_engine::WriteLock::beside(path)?;
        let partial = PathBuf::from(format!("{}.partial", path.display()));
        let file =
            std::fs::File::create(&partial).map_err(|source| DatasetError::Io { path: partial.clone(), source })?;
        let io_err = |source| DatasetError::Io { path: partial.clone(), source };
        let mut w = McapWriter::create(file, "wgrl").map_err(io_err)?;
        let (message_encoding, schema, schema_encoding, schema_data) = info.encoding.channel();
        let step_schema = w.add_schema(schema, schema_encoding, schema_data);
        let episode_schema = w.add_schema("wgrl.Episode", "jsonschema", EPISODE_SCHEMA.as_bytes());
        let meta = info.channel_metadata();
        let step = w.add_channel(step_schema, STEP_TOPIC, message_encoding, &meta);
        let episode = w.add_channel(episode_schema, EPISODE_TOPIC, "json", &meta);
        let config = serde_json::to_vec_pretty(config).expect("JSON");
        w.attach("config.json", "application/json", &config).map_err(io_err)?;
        // A short queue: if the writer falls behind, the simulation waits rather than memory grows.
        // A batch is one step's finished episodes, which can be every env's (1024 belt episodes
        // are 120 MB): at 256 batches, pendulum ran 13 s ahead of its writer.
        let (tx, rx) = mpsc::sync_channel::<WriteBatch>(4);
        let (spare_tx, spares) = mpsc::channel::<Episode>();
        let final_path = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("wgrl-recorder".into())
            .spawn(move || write_all(w, rx, spare_tx, info, step, episode, partial, final_path))
            .map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
        Ok(Self { tx: Some(tx), spares, thread: Some(thread), path: path.to_path_buf(), _lock: lock })
    }

    /// A written episode whose buffers can be refilled, if the writer has one to spare.
    pub(crate) fn spare(&self) -> Option<Episode> {
        self.spares.try_recv().ok()
    }

    /// Queues complete episodes of the recorder's run for writing.
    pub fn write(&mut self, episodes: Vec<Episode>) -> Result<(), DatasetError> {
        self.send(WriteBatch { source: None, episodes, recycle: false })
    }

    /// Queues complete episodes of another run of the same env (a merged dataset): they go to a
    /// step channel of their own whose metadata is `source`, so each episode keeps its policy,
    /// noise and seed.
    pub fn write_from(&mut self, source: &RunInfo, episodes: Vec<Episode>) -> Result<(), DatasetError> {
        self.send(WriteBatch { source: Some(source.clone()), episodes, recycle: false })
    }

    pub(crate) fn send(&mut self, batch: WriteBatch) -> Result<(), DatasetError> {
        if batch.episodes.is_empty() {
            return Ok(());
        }
        let tx = self.tx.as_ref().expect("recorder is open");
        if tx.send(batch).is_err() {
            // The writer stopped: its error says why.
            return Err(self.join().err().unwrap_or_else(|| DatasetError::Format {
                path: self.path.clone(),
                message: "the recorder thread stopped".into(),
            }));
        }
        Ok(())
    }

    /// Writes what is queued, the per-episode metadata and the summary, and renames the file
    /// into place. Returns the file's size in bytes.
    pub fn finish(mut self) -> Result<u64, DatasetError> {
        self.join()
    }

    fn join(&mut self) -> Result<u64, DatasetError> {
        self.tx.take();
        match self.thread.take() {
            Some(t) => t.join().unwrap_or_else(|_| {
                Err(DatasetError::Format { path: self.path.clone(), message: "the recorder thread panicked".into() })
            }),
            None => Ok(0),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.join();
    }
}

/// Episodes for the writer thread.
pub(crate) struct WriteBatch {
    /// The run they come from (`None`: the recorder's own).
    pub(crate) source: Option<RunInfo>,
    pub(crate) episodes: Vec<Episode>,
    /// Hand the episodes back once written ([`Recorder::spare`]).
    pub(crate) recycle: bool,
}

#[allow(clippy::too_many_arguments)]
fn write_all(
    mut w: McapWriter,
    rx: mpsc::Receiver<WriteBatch>,
    spares: mpsc::Sender<Episode>,
    info: RunInfo,
    step: u16,
    episode: u16,
    partial: PathBuf,
    path: PathBuf,
) -> Result<u64, DatasetError> {
    let io_err = |source| DatasetError::Io { path: partial.clone(), source };
    let ns_per_step = 1e9 / info.control_hz as f64;
    let (od, pd, ad) = (info.obs_dim, info.priv_dim, info.action_dim);
    // One step channel per run the episodes come from; the recorder's own is the first.
    let mut sources = vec![(info.clone(), step)];
    // Envs with stages name one of their privileged observations `stage`.
    let stage = wgrl_envs::spec(&info.env).ok().and_then(|s| s.priv_obs.iter().position(|n| *n == "stage"));
    let mut sequence = 0u32;
    let mut summaries = Vec::new();
    // Added with the first episode that has frames (scenes).
    let mut camera: Option<u16> = None;
    let mut scene: Option<u16> = None;
    let mut buf = Vec::with_capacity(4096);
    let put = |w: &mut McapWriter, channel, sequence: &mut u32, time: u64, buf: &[u8]| {
        let this = *sequence;
        *sequence = this.wrapping_add(1);
        w.write_message(channel, this, time, buf).map_err(io_err)
    };
    for WriteBatch { source, episodes: batch, recycle } in rx {
        let k = match source {
            None => 0,
            // Every step channel of a file has the file's encoding.
            Some(src) => {
                match sources.iter().position(|(i, _)| *i == RunInfo { encoding: info.encoding, ..src.clone() }) {
                    Some(k) => k,
                    None => {
                        let same = src.env == info.env
                            && (src.obs_dim, src.priv_dim, src.action_dim) == (od, pd, ad)
                            && src.control_hz == info.control_hz;
                        if !same {
                            return Err(DatasetError::Format {
                                path: path.clone(),
                                message: format!(
                                    "episodes of {} ({}/{}/{} dims) cannot join a file of {} ({od}/{pd}/{ad})",
                                    src.env, src.obs_dim, src.priv_dim, src.action_dim, info.env
                                ),
                            });
                        }
                        let (message_encoding, schema, schema_encoding, schema_data) = info.encoding.channel();
                        let schema = w.add_schema(schema, schema_encoding, schema_data);
                        let c = w.add_channel(schema, STEP_TOPIC, message_encoding, &src.channel_metadata());
                        sources.push((RunInfo { encoding: info.encoding, ..src }, c));
                        sources.len() - 1
                    }
                }
            }
        };
        let step = sources[k].1;
        for ep in batch {
            let n = ep.len();
            for t in 0..n {
                let last = t + 1 == n;
                let msg = StepMessage {
                    env: ep.env_index,
                    episode: ep.index,
                    t: t as u32,
                    obs: &ep.obs[t * od..(t + 1) * od],
                    priv_obs: &ep.priv_obs[t * pd..(t + 1) * pd],
                    action: &ep.actions[t * ad..(t + 1) * ad],
                    reward: ep.rewards[t],
                    terminated: last && ep.terminated,
                    truncated: last && !ep.terminated,
                    success: ep.success[t],
                    stage: stage.map(|k| ep.priv_obs[t * pd + k] as u32),
                    final_obs: last.then(|| &ep.obs[n * od..(n + 1) * od]),
                    final_priv_obs: last.then(|| &ep.priv_obs[n * pd..(n + 1) * pd]),
                };
                match info.encoding {
                    StepEncoding::Json => {
                        buf.clear();
                        serde_json::to_writer(&mut buf, &msg).expect("JSON");
                    }
                    StepEncoding::Cdr => msg.to_cdr(&mut buf),
                }
                let time = ((ep.start_step + t as u64) as f64 * ns_per_step) as u64;
                put(&mut w, step, &mut sequence, time, &buf)?;
                if let Some(png) = ep.frames.get(t) {
                    let channel = match camera {
                        Some(c) => c,
                        None => {
                            let schema = w.add_schema(
                                "foxglove.CompressedImage",
                                "jsonschema",
                                COMPRESSED_IMAGE_SCHEMA.as_bytes(),
                            );
                            let c = w.add_channel(schema, CAMERA_TOPIC, "json", &info.channel_metadata());
                            *camera.insert(c)
                        }
                    };
                    let msg = camera_message(png, time, &format!("env{}", ep.env_index));
                    put(&mut w, channel, &mut sequence, time, &msg)?;
                }
                if let Some(msg) = ep.scenes.get(t) {
                    let channel = match scene {
                        Some(c) => c,
                        None => {
                            let schema =
                                w.add_schema("foxglove.SceneUpdate", "jsonschema", SCENE_UPDATE_SCHEMA.as_bytes());
                            let c = w.add_channel(schema, SCENE_TOPIC, "json", &info.channel_metadata());
                            *scene.insert(c)
                        }
                    };
                    put(&mut w, channel, &mut sequence, time, msg)?;
                }
            }
            let summary = json!({
                "env": ep.env_index,
                "episode": ep.index,
                "length": n,
                "return": ep.ret(),
                "success": ep.succeeded(),
                "terminated": ep.terminated,
                "truncated": !ep.terminated,
            });
            buf.clear();
            serde_json::to_writer(&mut buf, &summary).expect("JSON");
            let time = ((ep.start_step + n as u64) as f64 * ns_per_step) as u64;
            put(&mut w, episode, &mut sequence, time, &buf)?;
            summaries.push((k, ep.env_index, ep.index, n, ep.ret(), ep.succeeded()));
            if recycle {
                // The collector may have stopped taking them back.
                let _ = spares.send(ep);
            }
        }
    }
    // Metadata records end chunks, so they are written together at the end, one per episode.
    for (k, env_index, index, length, ret, success) in summaries {
        let info = &sources[k].0;
        let metadata = BTreeMap::from([
            ("env".to_string(), info.env.clone()),
            ("seed".to_string(), info.seed.to_string()),
            ("env_index".to_string(), env_index.to_string()),
            ("episode_index".to_string(), index.to_string()),
            ("length".to_string(), length.to_string()),
            ("return".to_string(), ret.to_string()),
            ("success".to_string(), success.to_string()),
            ("policy".to_string(), info.policy.clone()),
            ("noise".to_string(), info.noise.to_string()),
        ]);
        w.write_metadata("episode", &metadata).map_err(io_err)?;
    }
    w.finish().map_err(io_err)?;
    std::fs::rename(&partial, &path).map_err(|source| DatasetError::Io { path: path.clone(), source })?;
    std::fs::metadata(&path).map(|m| m.len()).map_err(|source| DatasetError::Io { path, source })
}
