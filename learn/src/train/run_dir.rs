//! The run directory: `config.json` (resolved), `metrics.jsonl`, `checkpoint/` (swapped in
//! whole), `summary.json`.

use super::config::RunConfig;
use crate::agent::LearnError;
use crate::normalize::NormalizerState;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What `summary.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub env: String,
    pub algo: String,
    pub seed: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_seconds: f64,
    pub eval_return_mean: f64,
    pub eval_return_std: f64,
    pub eval_success_rate: f64,
    /// Bytes read back from the GPU to the host per online env step: the logged statistics and
    /// evaluation results, amortised (null on the CPU backend, where everything is host memory).
    pub readback_bytes_per_env_step: Option<f64>,
    /// Stopped by a signal (Ctrl-C, SIGTERM, a scheduler's warning) before its budget was spent:
    /// the checkpoint holds where it stopped, `--resume` continues, and sweeps and `wgrl
    /// aggregate` do not count it as finished.
    #[serde(default)]
    pub interrupted: bool,
    /// What it ran on: the wgpu adapter's name, or the CPU backend and its threads.
    #[serde(default)]
    pub adapter: String,
}

/// Where a run stands, as its checkpoint records it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct Progress {
    pub(crate) env_steps: u64,
    pub(crate) updates: u64,
    pub(crate) offline_updates_done: u64,
    pub(crate) wall_seconds: f64,
    pub(crate) normalizer: NormalizerState,
}

impl Progress {
    /// What checkpoint directory `ck` records.
    pub(crate) fn read(ck: &Path) -> Result<Self, LearnError> {
        let path = ck.join("progress.json");
        let text = std::fs::read_to_string(&path).map_err(|e| LearnError::file(&path, e))?;
        serde_json::from_str(&text).map_err(|e| LearnError::file(&path, e))
    }
}

/// Swaps the complete checkpoint `tmp` in as `dir/checkpoint`: the old one is renamed to
/// `checkpoint.old` first, so an interruption between the renames leaves one complete
/// checkpoint ([`checkpoint_dir`] finds it).
pub fn install_checkpoint(dir: &Path, tmp: &Path) -> Result<(), LearnError> {
    let ck = dir.join("checkpoint");
    let old = dir.join("checkpoint.old");
    let _ = std::fs::remove_dir_all(&old);
    if ck.exists() {
        std::fs::rename(&ck, &old).map_err(|e| LearnError::file(&ck, e))?;
    }
    std::fs::rename(tmp, &ck).map_err(|e| LearnError::file(&ck, e))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// The checkpoint directory of run `dir` (a swap interrupted between its two renames leaves
/// `checkpoint.old`, which is then the latest complete one).
pub fn checkpoint_dir(dir: &Path) -> Result<PathBuf, LearnError> {
    for name in ["checkpoint", "checkpoint.old"] {
        let p = dir.join(name);
        if p.join("progress.json").exists() {
            return Ok(p);
        }
    }
    Err(LearnError::file(dir, "holds no checkpoint (checkpoint/progress.json)"))
}

/// Reads a run's `config.json`.
pub fn read_run_config(dir: &Path) -> Result<RunConfig, LearnError> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|e| LearnError::file(&path, e))?;
    serde_json::from_str(&text).map_err(|e| LearnError::file(&path, e))
}
