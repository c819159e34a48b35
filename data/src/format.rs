//! The file format's names and values: topics, message schemas, a recorded [`Episode`], what a
//! file says about its run ([`RunInfo`]) and how steps are encoded ([`StepEncoding`]).

use crate::cdr::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use wgrl_engine::BatchEnv;

pub const STEP_TOPIC: &str = "/rl/step";

pub const EPISODE_TOPIC: &str = "/rl/episode";

pub const CAMERA_TOPIC: &str = "/camera";

pub const SCENE_TOPIC: &str = "/scene";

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

impl DatasetError {
    /// An I/O error's wrapper naming `path`, for `map_err`.
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> DatasetError {
        let path = path.to_path_buf();
        move |source| DatasetError::Io { path, source }
    }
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

impl RunInfo {
    /// What a recording of `env` says of it: its name with the parameters it was made with
    /// (`nav:site_seed=7`, which rebuilds it) and its widths.
    pub fn new(env: &dyn BatchEnv, seed: u32, policy: &str, noise: f32) -> Self {
        let spec = env.spec();
        Self {
            env: env.name().to_string(),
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

    pub(crate) fn channel_metadata(&self) -> BTreeMap<String, String> {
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

    pub(crate) fn from_channel_metadata(m: &BTreeMap<String, String>) -> Result<Self, String> {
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
    pub(crate) fn channel(self) -> (&'static str, &'static str, &'static str, &'static [u8]) {
        match self {
            Self::Json => ("json", "wgrl.Step", "jsonschema", STEP_SCHEMA.as_bytes()),
            Self::Cdr => ("cdr", "wgrl/msg/Step", "ros2msg", STEP_MSG.as_bytes()),
        }
    }
}
