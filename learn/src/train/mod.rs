//! Training runs: online, offline and offline-to-online, one module per job.
//!
//! - [`config`]: the loop's and the learner's settings, as `config.json` records them.
//! - [`devices`]: where the learner runs beside the simulation.
//! - [`transitions`]: episodes and online steps to transitions (Q-chunking's windows too).
//! - [`evaluation`]: deterministic evaluation, and a checkpoint's policy for the CLI.
//! - [`intervention`]: a simulated operator taking over during online training.
//! - [`recording`]: the online episodes written to MCAP (`train.record_episodes`).
//! - [`stages`]: per-env progress through a task's stages (stalls).
//! - [`run_dir`]: the run directory's records (progress, summary, checkpoints).
//! - [`trainer`]: the loops.

pub mod config;
pub mod devices;
pub mod evaluation;
pub mod intervention;
pub mod recording;
pub mod run_dir;
pub(crate) mod stages;
pub mod trainer;
pub mod transitions;

pub use config::{LoopConfig, RunConfig};
pub use devices::Devices;
pub use evaluation::{
    evaluate_agents, evaluate_checkpoint, evaluate_checkpoint_on, CheckpointPolicy, EpisodeRecord, EvalPlan, EvalResult,
};
pub use recording::episodes_path;
pub use run_dir::{checkpoint_dir, read_run_config, Summary};
pub use trainer::{agent_config, reward_scale, Observer, Quiet, Trainer};
pub use transitions::{episodes_to_batch, episodes_to_chunks};
