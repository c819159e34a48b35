//! wgrl-data: episode datasets in MCAP, without burn. Recording complete episodes from a batch
//! of envs ([`record`], [`collect`]), reading them back ([`read`]), transforms ([`transform`],
//! [`nav`]'s hindsight relabeling), exports ([`export`], [`hdf5`]) and rendering episodes to
//! files ([`render`]). Files are written by [`mcap_writer`] and open in Foxglove and in the
//! official MCAP readers as they are.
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

pub mod cdr;
pub mod collect;
pub mod export;
pub mod format;
pub mod foxglove;
pub mod hdf5;
pub mod mcap_writer;
pub mod nav;
pub mod operator;
pub mod read;
pub mod record;
pub mod render;
pub mod standard;
pub mod transform;

pub use collect::{collect, ActionSource, CollectStats, FrameSource};
pub use export::{export_minari, export_npz};
pub use format::{
    DatasetError, Episode, RunInfo, StepEncoding, CAMERA_TOPIC, EPISODE_SCHEMA, EPISODE_TOPIC, SCENE_TOPIC,
    STEP_SCHEMA, STEP_TOPIC,
};
pub use operator::{Operator, OperatorSpec};
pub use read::{read, stream, Dataset};
pub use record::Recorder;
pub use transform::{
    filter_file, map_file, merge, returns_to_go, successful, summarize, summary, top_fraction, write, Filtered, Keep,
};
