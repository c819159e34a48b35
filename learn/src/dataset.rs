//! Episode datasets in MCAP: recording complete episodes from a batch of envs, and reading them
//! back. The file (written by [`crate::mcap_writer`], read with the `mcap` crate) opens in Foxglove
//! and in the official MCAP readers as it is.
//!
//! Layout of a file:
//! - channel `/rl/step` (JSON, schema `wgrl.Step`): one message per env step with the pre-step
//!   observation `obs`, `priv_obs`, `action`, `reward`, `terminated`, `truncated`, `success`, the
//!   pre-step `stage` for envs with stages, and at an episode's last step its terminal
//!   observation `final_obs` and terminal privileged observation `final_priv_obs` (files
//!   written before it existed read back with the last step's `priv_obs` repeated). The
//!   channel's metadata names the
//!   env and its dimensions. `log_time` is simulation time (the run's step count / control rate).
//! - channel `/rl/episode` (JSON, schema `wgrl.Episode`): one summary message per episode.
//! - a merged file ([`merge`]) has one `/rl/step` channel per source run, each with that run's
//!   metadata; episodes are keyed by (channel, env, episode).
//! - one Metadata record named `episode` per episode (env, seed, env index, episode index, length,
//!   return, success, policy, noise), written when the file is finished.
//! - the run's configuration as the attachment `config.json`.
//! - with a camera (`wgrl collect --camera`): channel `/camera` (JSON, schema
//!   `foxglove.CompressedImage`): a PNG of each env before each step, at the step's `log_time`,
//!   `frame_id` = `env<i>`, so Foxglove shows the frames beside the step data.
//! - with scenes (`wgrl collect --scene`): channel `/scene` (JSON, schema `foxglove.SceneUpdate`):
//!   each env's scene description before each step as the entity `env<i>` (which replaces the
//!   previous one) in frame `world`, the envs laid out on a grid so they do not overlap; the 3D
//!   panel plays the episodes back.
//!
//! Only complete episodes are written. Messages are the source of truth when reading: an episode
//! is complete when its last step (terminated or truncated) has been read, so the complete
//! episodes before any damage in a truncated or corrupt file are still usable. Every chunk's CRC
//! is checked before its messages are used, so the unit of damage is a chunk (4 MiB of messages):
//! a torn last chunk or a flipped bit loses the episodes that end in that chunk and after it.

use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;

use crate::mcap_writer::McapWriter;
use serde_json::{json, Value};
use wgrl_engine::{Backend, BatchEnv, EnvSpec, Outputs, Policy};

pub const STEP_TOPIC: &str = "/rl/step";
pub const EPISODE_TOPIC: &str = "/rl/episode";
pub const CAMERA_TOPIC: &str = "/camera";
pub const SCENE_TOPIC: &str = "/scene";

/// A JSON schema of `foxglove.SceneUpdate` covering what wgrl writes (entities of cubes,
/// spheres, cylinders and line strips), with the fields Foxglove's own schema requires; the
/// primitive kinds wgrl leaves empty are plain arrays here.
pub const SCENE_UPDATE_SCHEMA: &str = r##"{
  "title": "foxglove.SceneUpdate",
  "type": "object",
  "$defs": {
    "time": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "required": ["sec", "nsec"]},
    "vector3": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}, "required": ["x", "y", "z"]},
    "quaternion": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}, "required": ["x", "y", "z", "w"]},
    "pose": {"type": "object", "properties": {"position": {"$ref": "#/$defs/vector3"}, "orientation": {"$ref": "#/$defs/quaternion"}}, "required": ["position", "orientation"]},
    "color": {"type": "object", "properties": {"r": {"type": "number"}, "g": {"type": "number"}, "b": {"type": "number"}, "a": {"type": "number"}}, "required": ["r", "g", "b", "a"]},
    "shape": {"type": "object", "properties": {"pose": {"$ref": "#/$defs/pose"}, "size": {"$ref": "#/$defs/vector3"}, "color": {"$ref": "#/$defs/color"}}, "required": ["pose", "size", "color"]},
    "cylinder": {"type": "object", "properties": {"pose": {"$ref": "#/$defs/pose"}, "size": {"$ref": "#/$defs/vector3"}, "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"}, "color": {"$ref": "#/$defs/color"}}, "required": ["pose", "size", "bottom_scale", "top_scale", "color"]},
    "line": {"type": "object", "properties": {"type": {"type": "integer", "enum": [0, 1, 2]}, "pose": {"$ref": "#/$defs/pose"}, "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": {"$ref": "#/$defs/vector3"}}, "color": {"$ref": "#/$defs/color"}, "colors": {"type": "array", "items": {"$ref": "#/$defs/color"}}, "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}}, "required": ["type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"]}
  },
  "properties": {
    "deletions": {"type": "array"},
    "entities": {"type": "array", "items": {"type": "object", "properties": {
      "timestamp": {"$ref": "#/$defs/time"},
      "frame_id": {"type": "string"},
      "id": {"type": "string"},
      "lifetime": {"$ref": "#/$defs/time"},
      "frame_locked": {"type": "boolean"},
      "metadata": {"type": "array"},
      "arrows": {"type": "array"},
      "cubes": {"type": "array", "items": {"$ref": "#/$defs/shape"}},
      "spheres": {"type": "array", "items": {"$ref": "#/$defs/shape"}},
      "cylinders": {"type": "array", "items": {"$ref": "#/$defs/cylinder"}},
      "lines": {"type": "array", "items": {"$ref": "#/$defs/line"}},
      "triangles": {"type": "array"},
      "texts": {"type": "array"},
      "models": {"type": "array"}
    }, "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"]}}
  },
  "required": ["deletions", "entities"]
}"##;

/// A `foxglove.SceneUpdate` JSON message: `scene` as the entity `id` in frame `world`, shifted
/// by `offset`, stamped `nanos`.
pub fn scene_message(scene: &[wgrl_engine::Primitive], id: &str, offset: [f32; 3], nanos: u64) -> Vec<u8> {
    use wgrl_engine::scene::IDENTITY;
    use wgrl_engine::Shape;
    let v3 = |p: [f32; 3]| json!({"x": p[0], "y": p[1], "z": p[2]});
    let pose = |p: [f32; 3], q: [f32; 4]| {
        json!({"position": v3([p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]]),
               "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}})
    };
    let color = |c: [f32; 4]| json!({"r": c[0], "g": c[1], "b": c[2], "a": c[3]});
    let shape = |p: [f32; 3], q, size: [f32; 3], c| json!({"pose": pose(p, q), "size": v3(size), "color": color(c)});
    let cylinder = |p: [f32; 3], q, size: [f32; 3], c| json!({"pose": pose(p, q), "size": v3(size), "bottom_scale": 1.0, "top_scale": 1.0, "color": color(c)});
    let (mut cubes, mut spheres, mut cylinders, mut lines) = (vec![], vec![], vec![], vec![]);
    for p in scene {
        match &p.shape {
            Shape::Cuboid { half } => cubes.push(shape(p.pos, p.rot, half.map(|h| 2.0 * h), p.color)),
            Shape::Plane { half } => cubes.push(shape(p.pos, p.rot, [2.0 * half[0], 2.0 * half[1], 1e-3], p.color)),
            Shape::Sphere { radius } => spheres.push(shape(p.pos, p.rot, [2.0 * radius; 3], p.color)),
            Shape::Cylinder { radius, half_height } => {
                cylinders.push(cylinder(p.pos, p.rot, [2.0 * radius, 2.0 * radius, 2.0 * half_height], p.color))
            }
            Shape::Capsule { radius, half_height } => {
                cylinders.push(cylinder(p.pos, p.rot, [2.0 * radius, 2.0 * radius, 2.0 * half_height], p.color));
                // The caps, along the capsule's own z axis.
                let [x, y, z, w] = p.rot;
                let axis = [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)];
                for s in [-half_height, *half_height] {
                    let c = [p.pos[0] + s * axis[0], p.pos[1] + s * axis[1], p.pos[2] + s * axis[2]];
                    spheres.push(shape(c, p.rot, [2.0 * radius; 3], p.color));
                }
            }
            Shape::Polyline { points, radius } => lines.push(json!({
                "type": 0, "pose": pose([0.0; 3], IDENTITY), "thickness": 2.0 * radius, "scale_invariant": false,
                "points": points.iter().map(|&q| v3(q)).collect::<Vec<_>>(), "color": color(p.color),
                "colors": [], "indices": [],
            })),
        }
    }
    let time = json!({"sec": nanos / 1_000_000_000, "nsec": nanos % 1_000_000_000});
    let entity = json!({
        "timestamp": time, "frame_id": "world", "id": id, "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false, "metadata": [], "arrows": [], "cubes": cubes, "spheres": spheres,
        "cylinders": cylinders, "lines": lines, "triangles": [], "texts": [], "models": [],
    });
    serde_json::to_vec(&json!({"deletions": [], "entities": [entity]})).expect("JSON")
}

/// 1.5 times the larger horizontal extent of a scene's primitive centres (at least 1 m).
fn scene_spacing(scene: &[wgrl_engine::Primitive]) -> f32 {
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in scene {
        for k in 0..2 {
            lo[k] = lo[k].min(p.pos[k]);
            hi[k] = hi[k].max(p.pos[k]);
        }
    }
    (1.5 * (hi[0] - lo[0]).max(hi[1] - lo[1])).max(1.0)
}

/// Where env `i` of `n` goes in a shared scene: a grid with `spacing` between cells.
fn grid_offset(i: usize, n: usize, spacing: f32) -> [f32; 3] {
    let cols = (n as f64).sqrt().ceil() as usize;
    [(i % cols) as f32 * spacing, (i / cols) as f32 * spacing, 0.0]
}

/// The JSON schema of `foxglove.CompressedImage` (bytes are base64 strings in JSON).
pub const COMPRESSED_IMAGE_SCHEMA: &str = r#"{
  "title": "foxglove.CompressedImage",
  "description": "A compressed image",
  "type": "object",
  "properties": {
    "timestamp": {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "required": ["sec", "nsec"]},
    "frame_id": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"},
    "format": {"type": "string"}
  },
  "required": ["timestamp", "frame_id", "data", "format"]
}"#;

/// A `foxglove.CompressedImage` JSON message holding `png`, stamped `nanos`.
pub fn camera_message(png: &[u8], nanos: u64, frame_id: &str) -> Vec<u8> {
    let msg = json!({
        "timestamp": {"sec": nanos / 1_000_000_000, "nsec": nanos % 1_000_000_000},
        "frame_id": frame_id,
        "data": base64(png),
        "format": "png",
    });
    serde_json::to_vec(&msg).expect("JSON")
}

/// Standard base64 with padding (RFC 4648), for bytes fields in JSON messages.
fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            out.push(if k <= chunk.len() { ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char } else { '=' });
        }
    }
    out
}

/// Renders the batch's envs as they are (one PNG each), for a dataset's camera channel.
pub type FrameSource<'a> = &'a mut dyn FnMut(&mut dyn BatchEnv) -> Result<Vec<Vec<u8>>, String>;

/// JSON Schema of the `/rl/step` messages.
pub const STEP_SCHEMA: &str = r#"{
  "title": "wgrl.Step",
  "description": "One step of one env: the observation before the step, the action, and what followed",
  "type": "object",
  "properties": {
    "env": {"type": "integer", "description": "env index in the batch"},
    "episode": {"type": "integer", "description": "episode index of that env"},
    "t": {"type": "integer", "description": "step within the episode"},
    "obs": {"type": "array", "items": {"type": "number"}},
    "priv_obs": {"type": "array", "items": {"type": "number"}},
    "action": {"type": "array", "items": {"type": "number"}},
    "reward": {"type": "number"},
    "terminated": {"type": "boolean"},
    "truncated": {"type": "boolean"},
    "success": {"type": "boolean"},
    "stage": {"type": "integer", "description": "task stage before the step, for envs with stages (the privileged observation 'stage')"},
    "final_obs": {"type": "array", "items": {"type": "number"}, "description": "terminal observation, at the last step only"},
    "final_priv_obs": {"type": "array", "items": {"type": "number"}, "description": "terminal privileged observation, at the last step only"}
  },
  "required": ["env", "episode", "t", "obs", "priv_obs", "action", "reward", "terminated", "truncated", "success"],
  "additionalProperties": false
}"#;

/// JSON Schema of the `/rl/episode` messages.
pub const EPISODE_SCHEMA: &str = r#"{
  "title": "wgrl.Episode",
  "type": "object",
  "properties": {
    "env": {"type": "integer"},
    "episode": {"type": "integer"},
    "length": {"type": "integer"},
    "return": {"type": "number"},
    "success": {"type": "boolean"},
    "terminated": {"type": "boolean"},
    "truncated": {"type": "boolean"}
  },
  "required": ["env", "episode", "length", "return", "success", "terminated", "truncated"],
  "additionalProperties": false
}"#;

/// Everything that can go wrong with a dataset file, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a readable MCAP file: {message}")]
    Mcap { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error(transparent)]
    Engine(#[from] wgrl_engine::Error),
    #[error("rendering the camera frames: {0}")]
    Camera(String),
}

/// One complete episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub env_index: u32,
    pub index: u32,
    /// `(len + 1) x obs_dim`: the observation before every step, then the terminal one.
    pub obs: Vec<f32>,
    /// `(len + 1) x priv_dim`: the privileged observation before every step, then the terminal
    /// one.
    pub priv_obs: Vec<f32>,
    /// `len x action_dim`.
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    /// Per step (true at most at the last).
    pub success: Vec<bool>,
    /// How the episode ended: an MDP terminal, else the time limit.
    pub terminated: bool,
    /// Global step count of the run when the episode began (its simulation start time).
    pub start_step: u64,
    /// A PNG of the env before every step (`len` of them), or none without a camera.
    pub frames: Vec<Vec<u8>>,
    /// A `foxglove.SceneUpdate` message of the env before every step, or none.
    pub scenes: Vec<Vec<u8>>,
}

impl Episode {
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
    pub fn ret(&self) -> f64 {
        self.rewards.iter().map(|&r| r as f64).sum()
    }
    /// Whether the episode succeeded (at its last step).
    pub fn succeeded(&self) -> bool {
        self.success.last().copied().unwrap_or(false)
    }
}

/// What a file says about the run that produced it.
#[derive(Clone, Debug, PartialEq)]
pub struct RunInfo {
    pub env: String,
    pub obs_dim: usize,
    pub priv_dim: usize,
    pub action_dim: usize,
    pub control_hz: f32,
    pub seed: u32,
    pub policy: String,
    pub noise: f32,
    /// How the file's `/rl/step` messages are encoded.
    pub encoding: StepEncoding,
}

/// How `/rl/step` messages are encoded: JSON (schema `wgrl.Step`, a JSON schema), or CDR with a
/// ros2msg schema (`wgrl/msg/Step`, [`STEP_MSG`]), which Foxglove and the official readers'
/// ROS 2 decoders read too, and which is much cheaper to write and smaller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum StepEncoding {
    #[default]
    Json,
    Cdr,
}

impl std::str::FromStr for StepEncoding {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "json" => Ok(Self::Json),
            "cdr" => Ok(Self::Cdr),
            _ => Err(format!("step encoding '{s}' is not json or cdr")),
        }
    }
}

impl StepEncoding {
    /// The channel's `message_encoding` and the schema's name, encoding and text.
    fn channel(self) -> (&'static str, &'static str, &'static str, &'static [u8]) {
        match self {
            Self::Json => ("json", "wgrl.Step", "jsonschema", STEP_SCHEMA.as_bytes()),
            Self::Cdr => ("cdr", "wgrl/msg/Step", "ros2msg", STEP_MSG.as_bytes()),
        }
    }
}

/// The ros2msg definition of a CDR-encoded `/rl/step` message: the JSON schema's fields in
/// order; `stage` is -1 for envs without stages and `final_obs` and `final_priv_obs` are empty
/// but at an episode's last step.
pub const STEP_MSG: &str = "uint32 env\nuint32 episode\nuint32 t\nfloat32[] obs\nfloat32[] priv_obs\nfloat32[] action\nfloat32 reward\nbool terminated\nbool truncated\nbool success\nint32 stage\nfloat32[] final_obs\nfloat32[] final_priv_obs\n";

/// Little-endian CDR (XCDR1) writing: values aligned to their size from the body's start.
struct Cdr<'a>(&'a mut Vec<u8>);

impl Cdr<'_> {
    fn start(buf: &mut Vec<u8>) -> Cdr<'_> {
        buf.clear();
        buf.extend_from_slice(&[0, 1, 0, 0]);
        Cdr(buf)
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32s(&mut self, v: &[f32]) {
        self.u32(v.len() as u32);
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn bool(&mut self, v: bool) {
        self.0.push(v as u8);
    }
}

/// Reading what [`Cdr`] writes.
struct CdrReader<'a> {
    data: &'a [u8],
    at: usize,
}

impl CdrReader<'_> {
    fn new(data: &[u8]) -> Result<CdrReader<'_>, String> {
        match data.get(..4) {
            Some([0, 1, _, _]) => Ok(CdrReader { data, at: 4 }),
            _ => Err("not little-endian CDR".into()),
        }
    }
    fn take(&mut self, n: usize, align: usize) -> Result<&[u8], String> {
        while !(self.at - 4).is_multiple_of(align) {
            self.at += 1;
        }
        let v = self.data.get(self.at..self.at + n).ok_or_else(|| format!("ends at byte {}", self.data.len()))?;
        self.at += n;
        Ok(v)
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().expect("4 bytes")))
    }
    fn f32(&mut self) -> Result<f32, String> {
        Ok(f32::from_le_bytes(self.take(4, 4)?.try_into().expect("4 bytes")))
    }
    fn f32s_into(&mut self, v: &mut Vec<f32>) -> Result<(), String> {
        let n = self.u32()? as usize;
        let bytes = self.take(4 * n, 4)?;
        v.clear();
        v.extend(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
        Ok(())
    }
    fn bool(&mut self) -> Result<bool, String> {
        Ok(self.take(1, 1)?[0] != 0)
    }
    fn at_end(&self) -> bool {
        self.at >= self.data.len()
    }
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

impl StepRecord {
    /// Decodes a CDR step message into `self`, refilling its arrays (no allocation per step).
    fn read_cdr(&mut self, data: &[u8]) -> Result<(), String> {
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

impl RunInfo {
    pub fn new(spec: &EnvSpec, seed: u32, policy: &str, noise: f32) -> Self {
        Self {
            env: spec.name.to_string(),
            obs_dim: spec.obs_dim(),
            priv_dim: spec.priv_dim(),
            action_dim: spec.action_dim(),
            control_hz: spec.control_hz,
            seed,
            policy: policy.to_string(),
            noise,
            encoding: StepEncoding::Json,
        }
    }

    fn channel_metadata(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            ("env".into(), self.env.clone()),
            ("obs_dim".into(), self.obs_dim.to_string()),
            ("priv_dim".into(), self.priv_dim.to_string()),
            ("action_dim".into(), self.action_dim.to_string()),
            ("control_hz".into(), self.control_hz.to_string()),
            ("seed".into(), self.seed.to_string()),
            ("policy".into(), self.policy.clone()),
            ("noise".into(), self.noise.to_string()),
        ])
    }

    fn from_channel_metadata(m: &BTreeMap<String, String>) -> Result<Self, String> {
        let get = |k: &str| m.get(k).ok_or_else(|| format!("channel {STEP_TOPIC} lacks metadata '{k}'"));
        let num =
            |k: &str| -> Result<f64, String> { get(k)?.parse().map_err(|_| format!("metadata '{k}' is not a number")) };
        Ok(Self {
            env: get("env")?.clone(),
            obs_dim: num("obs_dim")? as usize,
            priv_dim: num("priv_dim")? as usize,
            action_dim: num("action_dim")? as usize,
            control_hz: num("control_hz")? as f32,
            seed: num("seed")? as u32,
            policy: get("policy")?.clone(),
            noise: num("noise")? as f32,
            // Set from the channel's message encoding by the reader.
            encoding: StepEncoding::Json,
        })
    }
}

/// Writes episodes to an MCAP file from a thread of its own, so serialization and compression
/// do not hold up the simulation. The file is written as `<path>.partial` and renamed to `path`
/// when finished; a run that dies leaves the `.partial` file, readable up to the damage.
pub struct Recorder {
    tx: Option<mpsc::SyncSender<Batch>>,
    /// Written episodes of [`collect`]'s batches, handed back so that it refills their buffers
    /// instead of allocating (and page-faulting in) fresh ones for every episode. Unbounded, as
    /// the collector takes one back for each episode it hands over.
    spares: mpsc::Receiver<Episode>,
    thread: Option<JoinHandle<Result<u64, DatasetError>>>,
    path: PathBuf,
}

impl Recorder {
    /// Starts a file for episodes of `info`'s run, with `config` attached as `config.json`.
    pub fn create(path: &Path, info: RunInfo, config: &Value) -> Result<Self, DatasetError> {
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
        let (tx, rx) = mpsc::sync_channel::<Batch>(4);
        let (spare_tx, spares) = mpsc::channel::<Episode>();
        let final_path = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("wgrl-recorder".into())
            .spawn(move || write_all(w, rx, spare_tx, info, step, episode, partial, final_path))
            .map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
        Ok(Self { tx: Some(tx), spares, thread: Some(thread), path: path.to_path_buf() })
    }

    /// A written episode whose buffers can be refilled, if the writer has one to spare.
    fn spare(&self) -> Option<Episode> {
        self.spares.try_recv().ok()
    }

    /// Queues complete episodes of the recorder's run for writing.
    pub fn write(&mut self, episodes: Vec<Episode>) -> Result<(), DatasetError> {
        self.send(Batch { source: None, episodes, recycle: false })
    }

    /// Queues complete episodes of another run of the same env (a merged dataset): they go to a
    /// step channel of their own whose metadata is `source`, so each episode keeps its policy,
    /// noise and seed.
    pub fn write_from(&mut self, source: &RunInfo, episodes: Vec<Episode>) -> Result<(), DatasetError> {
        self.send(Batch { source: Some(source.clone()), episodes, recycle: false })
    }

    fn send(&mut self, batch: Batch) -> Result<(), DatasetError> {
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
struct Batch {
    /// The run they come from (`None`: the recorder's own).
    source: Option<RunInfo>,
    episodes: Vec<Episode>,
    /// Hand the episodes back once written ([`Recorder::spare`]).
    recycle: bool,
}

#[allow(clippy::too_many_arguments)]
fn write_all(
    mut w: McapWriter,
    rx: mpsc::Receiver<Batch>,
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
    for Batch { source, episodes: batch, recycle } in rx {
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

/// A `/rl/step` message as read back.
#[derive(Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct StepRecord {
    env: u32,
    episode: u32,
    t: usize,
    obs: Vec<f32>,
    priv_obs: Vec<f32>,
    action: Vec<f32>,
    reward: f32,
    terminated: bool,
    truncated: bool,
    success: bool,
    /// Also in `priv_obs`, where it is read from.
    #[serde(default, rename = "stage")]
    _stage: Option<u32>,
    #[serde(default)]
    final_obs: Option<Vec<f32>>,
    #[serde(default)]
    final_priv_obs: Option<Vec<f32>>,
}

/// What a collection did.
#[derive(Clone, Debug, PartialEq)]
pub struct CollectStats {
    pub episodes: usize,
    pub steps: u64,
    /// Env steps simulated (including those of episodes left unfinished at the end).
    pub simulated_steps: u64,
    pub interrupted: bool,
}

/// An episode being recorded.
#[derive(Default)]
struct Running {
    obs: Vec<f32>,
    priv_obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    success: Vec<bool>,
    frames: Vec<Vec<u8>>,
    scenes: Vec<Vec<u8>>,
    start_step: u64,
}

impl Running {
    /// An episode starting at `start_step` from `obs` and `priv_obs`, in `spare`'s buffers (a
    /// written episode's) when there is one, else in buffers sized for `steps` steps of
    /// `action_dim` actions: growing them step by step would copy and page-fault them in
    /// several times over, the costliest part of a collection's first episodes.
    fn start(
        spare: Option<Episode>,
        obs: &[f32],
        priv_obs: &[f32],
        start_step: u64,
        steps: usize,
        action_dim: usize,
    ) -> Self {
        let mut r = match spare {
            Some(e) => Running {
                obs: e.obs,
                priv_obs: e.priv_obs,
                actions: e.actions,
                rewards: e.rewards,
                success: e.success,
                frames: e.frames,
                scenes: e.scenes,
                start_step,
            },
            None => Running {
                obs: Vec::with_capacity((steps + 1) * obs.len()),
                priv_obs: Vec::with_capacity((steps + 1) * priv_obs.len()),
                actions: Vec::with_capacity(steps * action_dim),
                rewards: Vec::with_capacity(steps),
                success: Vec::with_capacity(steps),
                start_step,
                ..Running::default()
            },
        };
        for v in [&mut r.obs, &mut r.priv_obs, &mut r.actions, &mut r.rewards] {
            v.clear();
        }
        r.success.clear();
        r.frames.clear();
        r.scenes.clear();
        r.obs.extend_from_slice(obs);
        r.priv_obs.extend_from_slice(priv_obs);
        r
    }
}

/// Where a collection's actions come from.
#[derive(Clone, Copy)]
pub enum Actor<'a> {
    /// A runtime policy, next to the simulation.
    Runtime(Policy),
    /// A function of the batch's observations `[N, obs_dim]` giving its actions
    /// `[N, action_dim]`, e.g. a trained policy ([`crate::train::CheckpointPolicy`]).
    Host(&'a dyn Fn(&[f32]) -> Vec<f32>),
}

impl Actor<'_> {
    /// One step of `env` with this actor's actions.
    pub fn step(&self, env: &mut dyn BatchEnv) -> Result<(), wgrl_engine::Error> {
        match self {
            Actor::Runtime(policy) => env.step_policy(*policy, 1),
            Actor::Host(act) => {
                let actions = act(&env.outputs()?.obs);
                env.step(&actions)
            }
        }
    }
}

/// Steps per readback when a runtime policy steps a GPU batch with nothing to look at between
/// steps (no scenes, no camera): one submit and one mapped copy per block instead of per step.
const GPU_BLOCK: usize = 32;

/// Runs `env` under `actor` until `episodes` episodes are complete (or `stop` is set, e.g. by
/// Ctrl-C) and hands each complete episode to `recorder`, in completion order. Each step's
/// outputs come back from the GPU in one mapped copy, or, for a runtime policy without scenes
/// or camera, [`GPU_BLOCK`] steps' outputs in one.
pub fn collect(
    env: &mut dyn BatchEnv,
    actor: Actor<'_>,
    mut camera: Option<FrameSource<'_>>,
    scenes: bool,
    episodes: usize,
    recorder: &mut Recorder,
    stop: &AtomicBool,
) -> Result<CollectStats, DatasetError> {
    let spec = env.spec().clone();
    let (n, od, pd) = (env.num_envs(), spec.obs_dim(), spec.priv_dim());
    let mut running: Vec<Running> = {
        let out = env.outputs()?;
        (0..n)
            .map(|i| {
                let (obs, priv_obs) = (&out.obs[i * od..(i + 1) * od], &out.priv_obs[i * pd..(i + 1) * pd]);
                Running::start(None, obs, priv_obs, 0, spec.max_episode_steps as usize, spec.action_dim())
            })
            .collect()
    };
    let mut stats = CollectStats { episodes: 0, steps: 0, simulated_steps: 0, interrupted: false };
    let block_policy = match actor {
        Actor::Runtime(policy) if !scenes && camera.is_none() && matches!(env.backend(), Backend::Gpu(_)) => {
            Some(policy)
        }
        _ => None,
    };
    let mut history = vec![Outputs::default(); if block_policy.is_some() { GPU_BLOCK } else { 0 }];
    // Grid spacing of the envs' scenes, from the first one's extent.
    let mut spacing = 0.0f32;
    let mut step = 0u64;
    while stats.episodes < episodes {
        if stop.load(Ordering::Relaxed) {
            stats.interrupted = true;
            break;
        }
        if let Some(policy) = block_policy {
            env.step_policy_history(policy, &mut history)?;
            for out in &history {
                step += 1;
                record_step(&mut running, out, step, episodes, &mut stats, recorder)?;
            }
            continue;
        }
        if scenes {
            let now = (step as f64 * 1e9 / spec.control_hz as f64) as u64;
            let all = env.scenes()?;
            if spacing == 0.0 {
                spacing = scene_spacing(&all[0]);
            }
            for (i, (r, sc)) in running.iter_mut().zip(&all).enumerate() {
                r.scenes.push(scene_message(sc, &format!("env{i}"), grid_offset(i, n, spacing), now));
            }
        }
        if let Some(render) = camera.as_mut() {
            for (r, png) in running.iter_mut().zip(render(env).map_err(DatasetError::Camera)?) {
                r.frames.push(png);
            }
        }
        actor.step(env)?;
        step += 1;
        record_step(&mut running, env.outputs()?, step, episodes, &mut stats, recorder)?;
    }
    Ok(stats)
}

/// Appends one step's outputs to every env's running episode and hands the episodes it ends to
/// `recorder` (up to `episodes` in all), each replaced by the env's next episode.
fn record_step(
    running: &mut [Running],
    out: &Outputs,
    step: u64,
    episodes: usize,
    stats: &mut CollectStats,
    recorder: &mut Recorder,
) -> Result<(), DatasetError> {
    let n = running.len();
    let (od, pd, ad) = (out.obs.len() / n, out.priv_obs.len() / n, out.actions.len() / n);
    stats.simulated_steps += n as u64;
    let mut done = Vec::new();
    for (i, r) in running.iter_mut().enumerate() {
        r.actions.extend_from_slice(&out.actions[i * ad..(i + 1) * ad]);
        r.rewards.push(out.reward[i]);
        r.success.push(out.success(i));
        if !out.done(i) {
            r.obs.extend_from_slice(&out.obs[i * od..(i + 1) * od]);
            r.priv_obs.extend_from_slice(&out.priv_obs[i * pd..(i + 1) * pd]);
            continue;
        }
        r.obs.extend_from_slice(&out.final_obs[i * od..(i + 1) * od]);
        r.priv_obs.extend_from_slice(&out.final_priv_obs[i * pd..(i + 1) * pd]);
        let (obs, priv_obs) = (&out.obs[i * od..(i + 1) * od], &out.priv_obs[i * pd..(i + 1) * pd]);
        // A fresh episode is sized like the one that just ended.
        let next = Running::start(recorder.spare(), obs, priv_obs, step, r.rewards.len(), ad);
        let r = std::mem::replace(r, next);
        if stats.episodes + done.len() < episodes {
            stats.steps += r.rewards.len() as u64;
            done.push(Episode {
                env_index: i as u32,
                index: out.episodes[i].index - 1,
                obs: r.obs,
                priv_obs: r.priv_obs,
                actions: r.actions,
                rewards: r.rewards,
                success: r.success,
                terminated: out.terminated(i),
                start_step: r.start_step,
                frames: r.frames,
                scenes: r.scenes,
            });
        }
    }
    stats.episodes += done.len();
    recorder.send(Batch { source: None, episodes: done, recycle: true })
}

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
    let mut reader = LinearReader::new_with_options(LinearReaderOptions::default().with_emit_chunks(true));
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
            Some(Ok(LinearReadEvent::ReadRequest(need))) => match file.read(reader.insert(need)) {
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

/// `wgrl dataset info`: counts, success rate and return statistics.
pub fn summary(d: &Dataset) -> Value {
    let stats: Vec<EpisodeStats> = d.episodes.iter().map(EpisodeStats::of).collect();
    summary_of(&d.info, &stats, &d.damage, &[(d.info.clone(), d.episodes.len())])
}

/// [`summary`] of a file, streamed (for files larger than memory), with the episodes of each
/// run a merged file holds.
pub fn summarize(path: &Path) -> Result<Value, DatasetError> {
    let mut stats = Vec::new();
    let mut sources: Vec<(RunInfo, usize)> = Vec::new();
    let (info, damage) = stream(path, |run, ep| {
        stats.push(EpisodeStats::of(&ep));
        match sources.iter_mut().find(|(r, _)| r == run) {
            Some((_, n)) => *n += 1,
            None => sources.push((run.clone(), 1)),
        }
        Ok(())
    })?;
    Ok(summary_of(&info, &stats, &damage, &sources))
}

/// What a summary needs of an episode.
struct EpisodeStats {
    ret: f64,
    len: usize,
    success: bool,
    terminated: bool,
}

impl EpisodeStats {
    fn of(e: &Episode) -> Self {
        Self { ret: e.ret(), len: e.len(), success: e.succeeded(), terminated: e.terminated }
    }
}

fn summary_of(
    info: &RunInfo,
    episodes: &[EpisodeStats],
    damage: &Option<String>,
    sources: &[(RunInfo, usize)],
) -> Value {
    let n = episodes.len().max(1) as f64;
    let mean = episodes.iter().map(|e| e.ret).sum::<f64>() / n;
    let std = (episodes.iter().map(|e| (e.ret - mean).powi(2)).sum::<f64>() / n).sqrt();
    let successes = episodes.iter().filter(|e| e.success).count();
    let terminated = episodes.iter().filter(|e| e.terminated).count();
    json!({
        "env": info.env,
        "policy": info.policy,
        "noise": info.noise,
        "seed": info.seed,
        "episodes": episodes.len(),
        "steps": episodes.iter().map(|e| e.len).sum::<usize>(),
        "success_rate": successes as f64 / n,
        "terminated": terminated,
        "truncated": episodes.len() - terminated,
        "return": {
            "mean": mean,
            "std": std,
            "min": episodes.iter().map(|e| e.ret).fold(f64::INFINITY, f64::min),
            "max": episodes.iter().map(|e| e.ret).fold(f64::NEG_INFINITY, f64::max),
        },
        "per_task": { info.env.clone(): episodes.len() },
        "sources": sources
            .iter()
            .map(|(r, n)| json!({"policy": r.policy, "noise": r.noise, "seed": r.seed, "episodes": n}))
            .collect::<Vec<_>>(),
        "damage": damage,
    })
}

/// Discounted returns-to-go of one episode, `G_t = r_t + γ G_{t+1}` with `G` = 0 after its last
/// step: episodes are already split at terminations and truncations, and a truncated episode's
/// tail is not estimated (Cal-QL's Monte-Carlo lower bound uses these).
pub fn returns_to_go(episode: &Episode, gamma: f32) -> Vec<f32> {
    let mut g = 0.0f64;
    let mut out = vec![0.0f32; episode.len()];
    for (o, &r) in out.iter_mut().zip(&episode.rewards).rev() {
        g = r as f64 + gamma as f64 * g;
        *o = g as f32;
    }
    out
}

/// The filtered-BC paper's success filter: the episodes that end in success (y = 1).
pub fn successful(episodes: &[Episode]) -> Vec<Episode> {
    episodes.iter().filter(|e| e.succeeded()).cloned().collect()
}

/// The manipulation paper's stage-based dense reward (its Eqs. 8–10), for one episode: the
/// episode is split into runs of equal stage index (the privileged observation `stage`); each
/// run's sub-goal is the end-effector pose where the run ends (the observation after its last
/// step); the reward of step t is r = r_p + r_p·r_o with r_p = exp(−d_p/σ), r_o = exp(−d_θ/σ),
/// d_p the distance from the end-effector position after the step to the sub-goal's and d_θ
/// = ‖log(R* Rᵀ)‖ the angle between their orientations. The end effector is read from the
/// observations `<prefix>tcp_x`, `_y`, `_z`, `_yaw` and, where present, `_pitch` (prefix `""`,
/// or `a_` / `b_` for one handover arm).
pub fn dense_stage_rewards(spec: &EnvSpec, ep: &Episode, sigma: f32, prefix: &str) -> Result<Vec<f32>, String> {
    use wgrl_envs::arm::{pose_reward, rot};
    let find = |names: &[&str], name: &str| names.iter().position(|n| *n == name);
    let need = |name: String| {
        find(spec.obs, &name).ok_or_else(|| format!("{} has no observation '{name}' (an end-effector pose)", spec.name))
    };
    let [x, y, z, yaw] = ["x", "y", "z", "yaw"].map(|k| need(format!("{prefix}tcp_{k}")));
    let (x, y, z, yaw) = (x?, y?, z?, yaw?);
    let pitch = find(spec.obs, &format!("{prefix}tcp_pitch"));
    let stage = find(spec.priv_obs, "stage")
        .ok_or_else(|| format!("{} has no privileged observation 'stage' to split episodes by", spec.name))?;
    if sigma.is_nan() || sigma <= 0.0 {
        return Err(format!("sigma must be positive, not {sigma}"));
    }
    let (od, pd, n) = (spec.obs_dim(), spec.priv_dim(), ep.len());
    let pose = |t: usize| {
        let o = &ep.obs[t * od..(t + 1) * od];
        ([o[x], o[y], o[z]], rot(o[yaw], pitch.map_or(0.0, |k| o[k])))
    };
    let mut rewards = Vec::with_capacity(n);
    let mut start = 0;
    while start < n {
        let s = ep.priv_obs[start * pd + stage];
        let end = (start..n).find(|&t| ep.priv_obs[t * pd + stage] != s).unwrap_or(n);
        let (goal, goal_rot) = pose(end);
        for t in start..end {
            let (p, r) = pose(t + 1);
            rewards.push(pose_reward(&p, &r, &goal, &goal_rot, sigma, sigma));
        }
        start = end;
    }
    Ok(rewards)
}

/// %BC: the top `fraction` of episodes (at least one when there are any) by discounted return
/// `G_0`, kept in their original order; ties keep the earlier episode.
pub fn top_fraction(episodes: &[Episode], fraction: f64, gamma: f32) -> Result<Vec<Episode>, String> {
    if !(fraction > 0.0 && fraction <= 1.0) {
        return Err(format!("top fraction {fraction} is not in (0, 1]"));
    }
    let keep = ((episodes.len() as f64 * fraction).ceil() as usize).min(episodes.len());
    let mut order: Vec<(usize, f32)> = episodes
        .iter()
        .enumerate()
        .map(|(i, e)| (i, returns_to_go(e, gamma).first().copied().unwrap_or(0.0)))
        .collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut chosen: Vec<usize> = order[..keep].iter().map(|&(i, _)| i).collect();
    chosen.sort_unstable();
    Ok(chosen.into_iter().map(|i| episodes[i].clone()).collect())
}

/// Writes `episodes` of a dataset's run to a new file (a filtered or merged dataset).
pub fn write(path: &Path, info: &RunInfo, episodes: Vec<Episode>, config: &Value) -> Result<u64, DatasetError> {
    let mut recorder = Recorder::create(path, info.clone(), config)?;
    recorder.write(episodes)?;
    recorder.finish()
}

/// Merges datasets of one env into `out` (e.g. expert demonstrations and policy rollouts, as
/// CopRL's offline buffers are built), streaming: each input's episodes keep their run's policy,
/// noise and seed (a step channel per run) and their env and episode indices; later inputs'
/// simulation times follow the earlier ones'. Damaged inputs contribute their complete episodes
/// (the returned notes say so). Returns the episodes taken from each input and the notes.
pub fn merge(inputs: &[PathBuf], out: &Path) -> Result<(Vec<usize>, Vec<String>), DatasetError> {
    let config = json!({"merged_from": inputs});
    // Opened at the first episode, under its run (the file-level run of the merged file).
    let mut rec: Option<(Recorder, RunInfo, PathBuf)> = None;
    let (mut counts, mut notes) = (Vec::new(), Vec::new());
    let mut offset = 0u64;
    let mut each_input = |path: &PathBuf, rec: &mut Option<(Recorder, RunInfo, PathBuf)>| -> Result<(), DatasetError> {
        let (mut n, mut end) = (0usize, offset);
        let (_, damage) = stream(path, |run, mut ep| {
            let (r, head, first) = match rec {
                Some(open) => open,
                None => rec.insert((Recorder::create(out, run.clone(), &config)?, run.clone(), path.clone())),
            };
            let dims = |r: &RunInfo| (r.env.clone(), r.obs_dim, r.priv_dim, r.action_dim);
            if dims(run) != dims(head) {
                return Err(DatasetError::Format {
                    path: path.clone(),
                    message: format!(
                        "holds {} ({}/{}/{} obs/priv/action dims) but {} holds {} ({}/{}/{}): only one env's datasets merge",
                        run.env,
                        run.obs_dim,
                        run.priv_dim,
                        run.action_dim,
                        first.display(),
                        head.env,
                        head.obs_dim,
                        head.priv_dim,
                        head.action_dim
                    ),
                });
            }
            ep.start_step += offset;
            end = end.max(ep.start_step + ep.len() as u64);
            n += 1;
            if run == head {
                r.write(vec![ep])
            } else {
                r.write_from(run, vec![ep])
            }
        })?;
        if let Some(d) = damage {
            notes.push(format!("{}: {d}", path.display()));
        }
        counts.push(n);
        offset = end;
        Ok(())
    };
    for path in inputs {
        if let Err(e) = each_input(path, &mut rec) {
            // No half-merged file: the recorder would finish what it has, so remove it.
            if let Some((r, _, _)) = rec.take() {
                drop(r);
                let _ = std::fs::remove_file(out);
            }
            return Err(e);
        }
    }
    let (rec, _, _) = rec.ok_or_else(|| DatasetError::Format {
        path: out.into(),
        message: "no complete episode in the inputs: nothing to merge".into(),
    })?;
    rec.finish()?;
    Ok((counts, notes))
}

/// One array of an `.npz` file: little-endian data and its NumPy dtype and shape.
struct NpyArray {
    name: &'static str,
    descr: &'static str,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl NpyArray {
    fn f32(name: &'static str, rows: usize, cols: usize, v: impl Iterator<Item = f32>) -> Self {
        let shape = if cols == 1 { vec![rows] } else { vec![rows, cols] };
        Self { name, descr: "<f4", shape, data: v.flat_map(f32::to_le_bytes).collect() }
    }
    fn bools(name: &'static str, v: impl Iterator<Item = bool>) -> Self {
        let data: Vec<u8> = v.map(u8::from).collect();
        Self { name, descr: "|b1", shape: vec![data.len()], data }
    }
    fn i64s(name: &'static str, v: impl Iterator<Item = i64>) -> Self {
        let data: Vec<u8> = v.flat_map(i64::to_le_bytes).collect();
        Self { name, descr: "<i8", shape: vec![data.len() / 8], data }
    }

    /// The `.npy` (format 1.0) bytes: magic, header dict padded to 64 bytes, data.
    fn npy(&self) -> Vec<u8> {
        let shape = match self.shape.as_slice() {
            [n] => format!("({n},)"),
            dims => format!("({})", dims.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
        };
        let mut header = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", self.descr);
        let unpadded = 10 + header.len() + 1;
        header.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(&self.data);
        out
    }
}

/// Exports a dataset as NumPy `.npz` arrays, Minari-style: `observations` and
/// `priv_observations` hold each episode's `len + 1` rows (its terminal one included), the
/// per-step arrays hold `len` rows per episode, and `episode_lengths` splits them. Written
/// atomically (temporary file, then rename).
pub fn export_npz(d: &Dataset, path: &Path) -> Result<(), DatasetError> {
    let eps = &d.episodes;
    let steps = d.steps();
    let (od, pd, ad) = (d.info.obs_dim, d.info.priv_dim, d.info.action_dim);
    // Per step of every episode: whether it is the episode's last step, and how it ended.
    let ends = || eps.iter().flat_map(|e| (0..e.len()).map(move |t| (t + 1 == e.len(), e.terminated)));
    let arrays = [
        NpyArray::f32("observations", steps + eps.len(), od, eps.iter().flat_map(|e| e.obs.iter().copied())),
        NpyArray::f32("priv_observations", steps + eps.len(), pd, eps.iter().flat_map(|e| e.priv_obs.iter().copied())),
        NpyArray::f32("actions", steps, ad, eps.iter().flat_map(|e| e.actions.iter().copied())),
        NpyArray::f32("rewards", steps, 1, eps.iter().flat_map(|e| e.rewards.iter().copied())),
        NpyArray::bools("terminations", ends().map(|(last, term)| last && term)),
        NpyArray::bools("truncations", ends().map(|(last, term)| last && !term)),
        NpyArray::bools("success", eps.iter().flat_map(|e| e.success.iter().copied())),
        NpyArray::i64s("episode_lengths", eps.iter().map(|e| e.len() as i64)),
        NpyArray::i64s("episode_env_index", eps.iter().map(|e| e.env_index as i64)),
        NpyArray::i64s("episode_index", eps.iter().map(|e| e.index as i64)),
    ];
    let tmp = PathBuf::from(format!("{}.partial", path.display()));
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| DatasetError::Io { path: p, source }
    };
    let zip_err = |e: zip::result::ZipError| DatasetError::Format { path: path.into(), message: e.to_string() };
    let file = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    let mut z = zip::ZipWriter::new(BufWriter::new(file));
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated).large_file(true);
    for a in &arrays {
        z.start_file(format!("{}.npy", a.name), options).map_err(zip_err)?;
        std::io::Write::write_all(&mut z, &a.npy()).map_err(io(&tmp))?;
    }
    let mut w = z.finish().map_err(zip_err)?;
    std::io::Write::flush(&mut w).map_err(io(&tmp))?;
    drop(w);
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Exports a dataset as a Minari dataset directory (Minari 0.5's HDF5 format): `<dir>/data/`
/// holds `metadata.json` (`dataset_id` `wgrl/<env>/<policy>-v0`, `minari_version`,
/// `total_episodes`, `total_steps`, `data_format`, the observation and action spaces as
/// serialized Gymnasium `Box`es, `algorithm_name` (the policy), `author`) and `main_data.hdf5`
/// with one group `episode_<i>` per episode (file order) holding `observations` (`len + 1`
/// rows, the terminal one included), `actions`, `rewards`, `terminations`, `truncations` (`len`
/// rows), and `infos` with `priv_obs` and `success` (`len + 1` rows: the reset, then every step;
/// success is false at the reset); episode attributes `id`, `total_steps`, `env_index`,
/// `episode_index`. `minari.MinariDataset(<dir>/data)` opens it. There is no `env_spec`: wgrl's
/// envs are not Gymnasium envs, so Minari's `recover_environment` has nothing to build and says
/// so. Observations are unbounded `Box`es, as Gymnasium's MuJoCo tasks declare theirs. Each file
/// is written atomically (temporary file, then rename).
pub fn export_minari(d: &Dataset, dir: &Path) -> Result<(), DatasetError> {
    use crate::hdf5::{Dtype, H5Writer};
    let spec = wgrl_envs::spec(&d.info.env)?;
    let data_dir = dir.join("data");
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| DatasetError::Io { path: p, source }
    };
    std::fs::create_dir_all(&data_dir).map_err(io(&data_dir))?;
    let path = data_dir.join("main_data.hdf5");
    let tmp = data_dir.join("main_data.hdf5.partial");
    let file = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    let mut h = H5Writer::new(BufWriter::new(file)).map_err(io(&tmp))?;
    let (od, pd, ad) = (d.info.obs_dim as u64, d.info.priv_dim as u64, d.info.action_dim as u64);
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let bools = |v: &mut dyn Iterator<Item = bool>| v.map(u8::from).collect::<Vec<u8>>();
    let mut episodes = Vec::with_capacity(d.episodes.len());
    for (i, e) in d.episodes.iter().enumerate() {
        let n = e.len() as u64;
        let end = |t: usize, terminated: bool| t + 1 == e.len() && e.terminated == terminated;
        let mut put = |name: &str, dtype, shape: &[u64], data: &[u8]| {
            h.dataset(dtype, shape, data, &[]).map(|address| (name.to_string(), address)).map_err(io(&tmp))
        };
        let mut links = vec![
            put("observations", Dtype::F32, &[n + 1, od], &f32s(&e.obs))?,
            put("actions", Dtype::F32, &[n, ad], &f32s(&e.actions))?,
            put("rewards", Dtype::F32, &[n], &f32s(&e.rewards))?,
            put("terminations", Dtype::Bool, &[n], &bools(&mut (0..e.len()).map(|t| end(t, true))))?,
            put("truncations", Dtype::Bool, &[n], &bools(&mut (0..e.len()).map(|t| end(t, false))))?,
        ];
        let at_reset_then_steps = &mut std::iter::once(false).chain(e.success.iter().copied());
        let infos = [
            put("priv_obs", Dtype::F32, &[n + 1, pd], &f32s(&e.priv_obs))?,
            put("success", Dtype::Bool, &[n + 1], &bools(at_reset_then_steps))?,
        ];
        links.push(("infos".to_string(), h.group(&infos, &[]).map_err(io(&tmp))?));
        let attrs = [
            ("id", i as i64),
            ("total_steps", n as i64),
            ("env_index", e.env_index as i64),
            ("episode_index", e.index as i64),
        ];
        episodes.push((format!("episode_{i}"), h.group(&links, &attrs).map_err(io(&tmp))?));
    }
    let root = h.group(&episodes, &[]).map_err(io(&tmp))?;
    drop(h.finish(root).map_err(io(&tmp))?);
    std::fs::rename(&tmp, &path).map_err(io(&path))?;

    // Gymnasium's Box serialization; observations are unbounded (Python's JSON reads Infinity).
    let join = |v: &mut dyn Iterator<Item = String>| v.collect::<Vec<_>>().join(", ");
    let obs_space = format!(
        r#"{{"type": "Box", "dtype": "float32", "shape": [{od}], "low": [{}], "high": [{}]}}"#,
        join(&mut (0..od).map(|_| "-Infinity".into())),
        join(&mut (0..od).map(|_| "Infinity".into()))
    );
    let action_space = format!(
        r#"{{"type": "Box", "dtype": "float32", "shape": [{ad}], "low": [{}], "high": [{}]}}"#,
        join(&mut spec.actions.iter().map(|a| format!("{:?}", a.low as f64))),
        join(&mut spec.actions.iter().map(|a| format!("{:?}", a.high as f64)))
    );
    let metadata = serde_json::json!({
        "dataset_id": format!("wgrl/{}/{}-v0", d.info.env, d.info.policy),
        // The dataset layout matches (tested against) Minari 0.5.4's.
        "minari_version": "0.5.4",
        "total_episodes": d.episodes.len(),
        "total_steps": d.steps(),
        "data_format": "hdf5",
        "observation_space": obs_space,
        "action_space": action_space,
        "algorithm_name": d.info.policy,
        "author": ["wgrl"],
        "code_permalink": "",
        "wgrl": {"env": d.info.env, "seed": d.info.seed, "noise": d.info.noise, "control_hz": d.info.control_hz},
    });
    let meta = data_dir.join("metadata.json");
    wgrl_engine::write_atomic(&meta, metadata.to_string().as_bytes()).map_err(io(&meta))
}

#[cfg(test)]
mod tests {
    #[test]
    fn base64_matches_rfc_4648() {
        let cases = [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ];
        for (raw, enc) in cases {
            assert_eq!(super::base64(raw.as_bytes()), enc);
        }
    }
}
