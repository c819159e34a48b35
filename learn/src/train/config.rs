//! A run's settings: the loop's (`[train]`), the learner's (`[<algo>]`), and the run as
//! `config.json` records it.

use crate::agent::LearnError;
use crate::algo::{self, Algo, LearnerConfig};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::PathBuf;
use wgrl_engine::Backend;

/// The loop's settings (`[train]` in a config file). Every field has a default; unknown keys are
/// errors ([`algo::overlay`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LoopConfig {
    /// Online env steps, summed over the parallel envs (0: offline only).
    pub env_steps: u64,
    /// Updates from the dataset alone before any online step (offline RL, or pretraining).
    pub offline_updates: u64,
    pub num_envs: usize,
    pub seed: u64,
    /// Env steps before the first online update: a warm-up of stored transitions, with uniform
    /// random actions online from scratch, with the policy's own from a pretrained one.
    pub learning_starts: u64,
    /// Online replay capacity, in transitions.
    pub buffer_size: usize,
    /// Agent updates per online env transition (each update may hold several minibatches: UTD).
    pub updates_per_step: f64,
    /// Evaluate every this many env steps (online) or updates (offline).
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Write a metrics line every this many env steps (online) or updates (offline).
    pub log_every: u64,
    /// Checkpoint every this many env steps (online) or updates (offline); 0: only at the end.
    pub checkpoint_every: u64,
    /// Checkpoints hold the online replay buffer (`replay.bin`, the stored rows), so `--resume`
    /// continues with the transitions it had; off, a resumed run refills an empty buffer.
    pub checkpoint_replay: bool,
    /// Normalize observations with running statistics (frozen after the offline phase).
    pub normalize_obs: bool,
    /// Scale the rewards (and Monte-Carlo returns) the learner sees by 1000 / (max − min episode
    /// return) of the offline dataset, as IQL does on D4RL's locomotion data: with returns of a
    /// few units, IQL's advantage weights exp(β·A) are nearly flat and it imitates every action
    /// alike. Evaluation returns stay in the env's units.
    pub normalize_rewards: bool,
    /// An MCAP dataset (`wgrl collect`) for offline training and 50/50 online batches.
    pub dataset: Option<PathBuf>,
    /// Or collect one in memory first: "expert", "random" or "zero" ("" = none).
    pub dataset_policy: DatasetPolicy,
    pub dataset_noise: f32,
    pub dataset_episodes: usize,
    /// Keep only successful episodes (filtered BC) or the top fraction by discounted return.
    pub dataset_filter: DatasetFilter,
    /// Online minibatches are half offline, half online (RLPD, CopRL, LiReN). Unset: on for
    /// every algorithm given a dataset except plain SAC.
    pub mix_offline: Option<bool>,
    /// Start from the networks of this `wgrl train` run directory (its latest checkpoint; bc and
    /// fbc, iql and td3bc from a bc or fbc run, the SAC family from a SAC-family or bc run: see
    /// each learner's `start_from`), and its observation-normalization statistics, kept frozen.
    pub init_from: Option<PathBuf>,
    /// With `init_from`: fit fresh observation statistics on this run's dataset instead of
    /// keeping the starting run's ([FBC]'s ablation, recomputed statistics; off: kept frozen).
    pub refit_normalizer: bool,
    /// Action chunk length h (Q-chunking, [CopRL]'s Eq. 12): the actor emits h
    /// actions executed open-loop, the critic scores the whole chunk, targets are
    /// Σ_{k<h} γ^k r_{t+k} + γ^h Q̄(s_{t+h}, ·), and chunks crossing an episode end are dropped
    /// (offline data, online collection, evaluation); 1 is off.
    pub chunk: usize,
    /// Independent agents (seeds `seed`, `seed + 1`, …) trained in this one process as one
    /// batched computation: their own networks, optimizer states, replay rows, `num_envs` envs
    /// each of one batched env, and evaluation, with each agent's results in `seed-<k>/` (SAC
    /// online from scratch; 1: one agent).
    pub seeds: usize,
    /// Online hindsight goal relabeling of `nav`'s transitions as they are sampled
    /// ([`crate::relabel::OnlineRelabel`]: `[train.online_relabel]`, [LiReN]'s shares by
    /// default); unset: none. One-step transitions of one agent only.
    pub online_relabel: Option<crate::relabel::OnlineRelabel>,
    /// Simulated interventions during online training (`[train.intervention]`,
    /// [`super::intervention::InterventionConfig`]); unset: none. One-step transitions of one
    /// agent only.
    pub intervention: Option<super::intervention::InterventionConfig>,
    /// The learner's rewards from a success classifier (`[train.reward_classifier]`,
    /// [`crate::classifier::RewardClassifier`]): online and in the dataset; unset: the env's.
    pub reward_classifier: Option<crate::classifier::RewardClassifier>,
    /// Record the online phase's episodes to `<run>/episodes.mcap` ([`super::recording`]), for
    /// later rounds' data. One agent only.
    pub record_episodes: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            env_steps: 100_000,
            offline_updates: 0,
            num_envs: 1,
            seed: 0,
            learning_starts: 5_000,
            buffer_size: 1_000_000,
            updates_per_step: 1.0,
            eval_every: 5_000,
            eval_episodes: 10,
            log_every: 1_000,
            checkpoint_every: 0,
            checkpoint_replay: true,
            normalize_obs: false,
            normalize_rewards: false,
            dataset: None,
            dataset_policy: DatasetPolicy::None,
            dataset_noise: 0.0,
            dataset_episodes: 100,
            dataset_filter: DatasetFilter::All,
            mix_offline: None,
            init_from: None,
            refit_normalizer: false,
            chunk: 1,
            seeds: 1,
            online_relabel: None,
            intervention: None,
            reward_classifier: None,
            record_episodes: false,
        }
    }
}

impl LoopConfig {
    fn validate(&self) -> Result<(), LearnError> {
        let bad = |key: &str, why: &str| Err(LearnError::Config(format!("train.{key}: {why}")));
        if self.num_envs == 0 {
            return bad("num_envs", "must be at least 1");
        }
        if self.refit_normalizer && !(self.init_from.is_some() && self.normalize_obs && self.has_dataset()) {
            return bad(
                "refit_normalizer",
                "refits a starting run's statistics: it needs init_from, normalize_obs and a dataset",
            );
        }
        if self.chunk == 0 {
            return bad("chunk", "must be at least 1");
        }
        if self.seeds == 0 {
            return bad("seeds", "must be at least 1");
        }
        if self.buffer_size == 0 {
            return bad("buffer_size", "must be at least 1");
        }
        if !(self.updates_per_step >= 0.0 && self.updates_per_step.is_finite()) {
            return bad("updates_per_step", "must be a non-negative number");
        }
        if self.eval_episodes == 0 {
            return bad("eval_episodes", "must be at least 1");
        }
        if self.eval_every == 0 || self.log_every == 0 {
            return bad(if self.eval_every == 0 { "eval_every" } else { "log_every" }, "must be at least 1");
        }
        if self.dataset.is_some() && self.dataset_policy != DatasetPolicy::None {
            return bad("dataset_policy", "give either a dataset file or a policy to collect one, not both");
        }
        if let Some(r) = &self.online_relabel {
            r.validate().or_else(|e| bad("online_relabel", &e))?;
            if self.chunk > 1 || self.seeds > 1 {
                return bad("online_relabel", "relabels one-step transitions of one agent (chunk = 1, seeds = 1)");
            }
        }
        if let Some(t) = self.reward_classifier.as_ref().and_then(|r| r.threshold) {
            if !(t > 0.0 && t < 1.0) {
                return bad("reward_classifier", &format!("threshold must be in (0, 1) (got {t})"));
            }
        }
        if self.record_episodes && (self.seeds > 1 || self.env_steps == 0) {
            return bad("record_episodes", "records one agent's online episodes: seeds = 1 and env_steps > 0");
        }
        if let Some(i) = &self.intervention {
            i.validate().or_else(|e| bad("intervention", &e))?;
            if self.chunk > 1 || self.seeds > 1 {
                return bad("intervention", "takes over one-step transitions of one agent (chunk = 1, seeds = 1)");
            }
        }
        Ok(())
    }

    /// The online replay's capacity in transitions: `buffer_size` (at least one step of every
    /// env); with `seeds` > 1 that for each agent, rounded up to whole steps of its envs, so
    /// that every agent's rows keep their place in each step's block ([`crate::replay::Replay::sample_agents`]).
    pub fn replay_capacity(&self) -> usize {
        let own = self.buffer_size.max(self.num_envs);
        match self.seeds {
            // Online relabeling finds a row's future a whole number of steps on.
            1 if self.online_relabel.is_some() => own.div_ceil(self.num_envs) * self.num_envs,
            1 => own,
            k => k * own.div_ceil(self.num_envs) * self.num_envs,
        }
    }

    fn has_dataset(&self) -> bool {
        self.dataset.is_some() || self.dataset_policy != DatasetPolicy::None
    }
}

/// Which of a dataset's episodes a run keeps (`train.dataset_filter`: "", "success" or "top:F").
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DatasetFilter {
    #[default]
    All,
    /// The successful episodes (filtered BC).
    Success,
    /// The top fraction `F` (0 < F ≤ 1) by discounted return (%BC).
    Top(f64),
}

impl TryFrom<String> for DatasetFilter {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        match s.as_str() {
            "" => Ok(Self::All),
            "success" => Ok(Self::Success),
            _ => match s.strip_prefix("top:").and_then(|f| f.parse::<f64>().ok()) {
                Some(f) if f > 0.0 && f <= 1.0 => Ok(Self::Top(f)),
                _ => Err(format!("'{s}' is not \"\", \"success\" or \"top:F\" with 0 < F ≤ 1")),
            },
        }
    }
}

impl From<DatasetFilter> for String {
    fn from(f: DatasetFilter) -> String {
        match f {
            DatasetFilter::All => String::new(),
            DatasetFilter::Success => "success".into(),
            DatasetFilter::Top(f) => format!("top:{f}"),
        }
    }
}

/// The policy that collects a run's own dataset (`train.dataset_policy`; "" for none).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DatasetPolicy {
    #[default]
    None,
    Expert,
    Random,
    Zero,
}

impl TryFrom<String> for DatasetPolicy {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        match s.as_str() {
            "" => Ok(Self::None),
            "expert" => Ok(Self::Expert),
            "random" => Ok(Self::Random),
            "zero" => Ok(Self::Zero),
            _ => Err(format!("'{s}' is not \"expert\", \"random\", \"zero\" or empty")),
        }
    }
}

impl From<DatasetPolicy> for String {
    fn from(p: DatasetPolicy) -> String {
        p.name().into()
    }
}

impl DatasetPolicy {
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "",
            Self::Expert => "expert",
            Self::Random => "random",
            Self::Zero => "zero",
        }
    }

    /// The runtime policy that collects, with the expert's action noise.
    pub fn policy(self, noise: f32) -> Option<wgrl_engine::Policy> {
        match self {
            Self::None => None,
            Self::Expert => Some(wgrl_engine::Policy::Expert { noise }),
            Self::Random => Some(wgrl_engine::Policy::Random),
            Self::Zero => Some(wgrl_engine::Policy::Zero),
        }
    }
}

/// Where a run's simulation and learner ran (`config.json`'s `backend`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunBackend {
    Cpu,
    Gpu,
}

impl From<Backend> for RunBackend {
    fn from(b: Backend) -> Self {
        match b {
            Backend::Cpu => Self::Cpu,
            Backend::Gpu(_) => Self::Gpu,
        }
    }
}

/// Everything a run was asked to do, as `config.json` records it.
#[derive(Clone, Debug, Serialize)]
pub struct RunConfig {
    pub env: String,
    pub algo: Algo,
    pub backend: RunBackend,
    pub train: LoopConfig,
    /// The algorithm's resolved config (its defaults with the file's overrides).
    pub algo_config: LearnerConfig,
}

/// `config.json` as read: the learner's table is parsed as the config of the run's `algo`.
#[derive(Deserialize)]
struct StoredRunConfig {
    env: String,
    algo: Algo,
    backend: RunBackend,
    train: LoopConfig,
    algo_config: Value,
}

impl<'de> Deserialize<'de> for RunConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = StoredRunConfig::deserialize(d)?;
        let algo_config = LearnerConfig::parse(s.algo, &s.algo_config).map_err(serde::de::Error::custom)?;
        Ok(Self { env: s.env, algo: s.algo, backend: s.backend, train: s.train, algo_config })
    }
}

impl RunConfig {
    /// Checks what the loop's settings and the learner's say together (again after a command
    /// line changes the loop's).
    pub fn validate(&self) -> Result<(), LearnError> {
        self.train.validate()?;
        self.validate_seeds()
    }

    /// `train.seeds > 1` batches SAC agents learning online from scratch, each with its own
    /// envs: a dataset, normalization statistics or a starting run would be shared between them.
    fn validate_seeds(&self) -> Result<(), LearnError> {
        let t = &self.train;
        if t.seeds == 1 {
            return Ok(());
        }
        let shared = [
            ("algo other than sac", self.algo != Algo::Sac),
            ("a dataset", t.has_dataset()),
            ("offline_updates", t.offline_updates > 0),
            ("normalize_obs", t.normalize_obs),
            ("init_from", t.init_from.is_some()),
            ("chunk > 1", t.chunk > 1),
        ];
        if let Some((what, _)) = shared.iter().find(|(_, on)| *on) {
            return Err(LearnError::Config(format!(
                "train.seeds = {}: trains SAC online from scratch; {what} is not supported with it",
                t.seeds
            )));
        }
        if let LearnerConfig::Sac(c) = &self.algo_config {
            let c = crate::sac::SacConfig { seeds: t.seeds, ..c.clone() };
            algo::AlgoConfig::validate(&c).map_err(|e| LearnError::Config(format!("sac.{e}")))?;
        }
        Ok(())
    }

    /// The learner's discount γ; `None` for the learners without one (BC, filtered BC).
    pub fn gamma(&self) -> Option<f32> {
        self.algo_config.gamma().map(|g| g as f32)
    }

    /// From an optional TOML text with `[train]` and `[<algo>]` tables; unknown tables or keys
    /// are errors naming them.
    pub fn from_toml(env: &str, algo: Algo, backend: RunBackend, text: Option<&str>) -> Result<Self, LearnError> {
        let mut table: toml::Table = match text {
            Some(t) => t.parse().map_err(|e: toml::de::Error| LearnError::Config(e.message().to_string()))?,
            None => toml::Table::new(),
        };
        let train_v = table.remove("train").unwrap_or(toml::Value::Table(Default::default()));
        let algo_v = table.remove(algo.name()).unwrap_or(toml::Value::Table(Default::default()));
        if let Some(key) = table.keys().next() {
            return Err(LearnError::Config(format!(
                "unknown table or key '{key}' (expected [train] and [{}])",
                algo.name()
            )));
        }
        let json = |v: toml::Value| serde_json::to_value(v).expect("TOML is JSON");
        let mut train: LoopConfig = algo::overlay("train", LoopConfig::default(), json(train_v))?;
        if algo == Algo::Fbc && train.dataset_filter == DatasetFilter::All {
            // Filtered BC without a stated filter keeps the successful episodes (the paper's y = 1).
            train.dataset_filter = DatasetFilter::Success;
        }
        let spec = wgrl_envs::spec(env)?;
        if train.online_relabel.is_some() && spec.name != "nav" {
            return Err(LearnError::Config(format!("train.online_relabel: relabels nav's goals, not {}'s", spec.name)));
        }
        let algo_config = algo::resolve_config(algo, spec, json(algo_v))?;
        let cfg = RunConfig { env: env.into(), algo, backend, train, algo_config };
        cfg.validate()?;
        if cfg.algo.needs_dataset() && !cfg.train.has_dataset() {
            return Err(LearnError::Config(format!(
                "algo {} learns from data: set train.dataset or train.dataset_policy",
                algo.name()
            )));
        }
        Ok(cfg)
    }
}
