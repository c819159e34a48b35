//! Behaviour cloning: a deterministic tanh policy regressed on dataset actions,
//! `mean (π(s) − a)²` (CORL's `any_percent_bc.py`). Filtered BC (`fbc`) is the same learner on
//! the episodes a filter keeps: the successful ones ([FBC]) or the top fraction
//! by discounted return (%BC); the training loop applies `train.dataset_filter`. Started from a
//! trained run (`train.init_from`), it fine-tunes that policy, with LoRA adapters when
//! `lora_rank` > 0 ([FBC]'s §3.6). [%BC], [FBC].

use std::path::Path;

use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, LearnError, Trained, UpdateStats};
use crate::algo::AlgoConfig;
use crate::nets::DeterministicActor;
use crate::replay::Batch;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BcConfig {
    pub lr: f64,
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    /// Decoupled weight decay of the actor and critic networks (AdamW, as PyTorch's `AdamW`:
    /// θ ← θ − lr·wd·θ each step); 0 is plain Adam.
    pub weight_decay: f64,
    /// Rank r of LoRA adapters on every layer of the policy, whose own weights are then frozen;
    /// 0: no adapters, every weight trains.
    pub lora_rank: usize,
    /// LoRA's α: adapters add (α / r)·A·B ([FBC]: r = 8, α / r = 2).
    pub lora_alpha: f64,
    /// Gradients scaled to at most this norm over all parameters together (PyTorch's
    /// `clip_grad_norm_`; [FBC]: 1.0); 0 is off.
    pub grad_clip_norm: f64,
    /// Updates over which the learning rate rises linearly to `lr` ([FBC]: 2000).
    pub warmup_updates: u64,
    /// Updates after the warm-up over which it then falls by a half cosine to
    /// `lr · final_lr_fraction`, where it stays; 0 keeps `lr` ([FBC]: cosine decay).
    pub cosine_updates: u64,
    /// Where the cosine ends, as a fraction of `lr` (openpi's default, behind [FBC]: 0.1).
    pub final_lr_fraction: f64,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            hidden: vec![256, 256],
            batch_size: 256,
            weight_decay: 0.0,
            lora_rank: 0,
            lora_alpha: 16.0,
            grad_clip_norm: 0.0,
            warmup_updates: 0,
            cosine_updates: 0,
            final_lr_fraction: 0.1,
        }
    }
}

impl BcConfig {
    /// The learning rate of update `t` (from 0): warm-up, cosine, then flat.
    pub fn lr_at(&self, t: u64) -> f64 {
        if t < self.warmup_updates {
            return self.lr * (t + 1) as f64 / self.warmup_updates as f64;
        }
        let into = t - self.warmup_updates;
        if self.cosine_updates == 0 {
            return self.lr;
        }
        let end = self.lr * self.final_lr_fraction;
        let done = (into as f64 / self.cosine_updates as f64).min(1.0);
        end + (self.lr - end) * 0.5 * (1.0 + (std::f64::consts::PI * done).cos())
    }

    fn scheduled(&self) -> bool {
        self.warmup_updates > 0 || self.cosine_updates > 0
    }
}

impl AlgoConfig for BcConfig {
    fn validate(&self) -> Result<(), String> {
        if self.lr.is_nan() || self.lr <= 0.0 {
            return Err("lr: must be positive".into());
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err("weight_decay: must be a non-negative number".into());
        }
        if !(self.lora_alpha > 0.0 && self.lora_alpha.is_finite()) {
            return Err("lora_alpha: must be a positive number".into());
        }
        if !(self.grad_clip_norm >= 0.0 && self.grad_clip_norm.is_finite()) {
            return Err("grad_clip_norm: must be a non-negative number (0 is off)".into());
        }
        if !(0.0..=1.0).contains(&self.final_lr_fraction) {
            return Err("final_lr_fraction: must be in [0, 1]".into());
        }
        if self.batch_size == 0 || self.hidden.is_empty() || self.hidden.contains(&0) {
            let k = if self.batch_size == 0 { "batch_size" } else { "hidden" };
            return Err(format!("{k}: must be non-empty and positive"));
        }
        Ok(())
    }
}

pub struct Bc {
    pub cfg: BcConfig,
    pub actor: Trained<DeterministicActor>,
    /// Updates so far (the learning-rate schedule's position; checkpointed).
    updates: u64,
}

/// The checkpoint file of the update count.
const SCHEDULE: &str = "bc_schedule.json";

impl Bc {
    /// With `cfg.lora_rank` > 0 the policy carries adapters from the start (a fine-tuned run's
    /// checkpoint loads into it); [`Agent::start_from`] puts a trained policy under them.
    pub fn new(cfg: BcConfig, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let actor = DeterministicActor::new(obs_dim, action_dim, &cfg.hidden, device);
        Self { actor: trained(&cfg, actor), cfg, updates: 0 }
    }
}

/// `actor` under a fresh optimizer, with adapters when `cfg` asks for them.
fn trained(cfg: &BcConfig, actor: DeterministicActor) -> Trained<DeterministicActor> {
    let actor = match cfg.lora_rank {
        0 => actor,
        rank => actor.with_lora(rank, cfg.lora_alpha),
    };
    let mut t = Trained::with_decay(actor, cfg.lr, cfg.weight_decay);
    t.max_grad_norm = (cfg.grad_clip_norm > 0.0).then_some(cfg.grad_clip_norm);
    t
}

impl Agent for Bc {
    fn act(&self, obs: Tensor<2>, _deterministic: bool) -> Tensor<2> {
        use burn::module::Module;
        self.actor.net().valid().forward(obs.inner())
    }

    fn update(&mut self, b: &Batch) -> UpdateStats {
        let pred = self.actor.net().forward(b.obs.clone().autodiff());
        let loss = (pred - b.action.clone().autodiff()).square().mean();
        let mut stats = vec![("bc_loss", loss.clone().inner())];
        if self.cfg.scheduled() {
            self.actor.lr = self.cfg.lr_at(self.updates);
            stats.push(("lr", Tensor::from_floats([self.actor.lr as f32], &b.obs.device())));
        }
        self.actor.step(loss);
        self.updates += 1;
        stats
    }

    fn batch_size(&self) -> usize {
        self.cfg.batch_size
    }

    fn save(&self, dir: &Path) -> Result<(), LearnError> {
        self.actor.save(dir, "actor")?;
        crate::agent::save_count(dir, SCHEDULE, self.updates)
    }

    fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        self.actor.load(dir, "actor")?;
        // A checkpoint from before the schedule existed: only a constant rate can go on.
        self.updates = crate::agent::load_count(dir, SCHEDULE, self.cfg.scheduled())?;
        Ok(())
    }

    fn start_from(&mut self, from: &crate::algo::LearnerConfig, checkpoint: &Path) -> Result<(), LearnError> {
        let crate::algo::LearnerConfig::Bc(from) = from else {
            return Err(LearnError::Config("train.init_from: a bc or fbc run's policy is needed".into()));
        };
        let policy = load_policy(from, self.actor.net().untrained_copy(), checkpoint)?;
        self.actor = trained(&self.cfg, policy);
        Ok(())
    }
}

/// The policy a BC run with config `from` checkpointed in `checkpoint`, into a policy shaped like
/// `like` (untrained; an error where their hidden layers differ): as that run built it (with its
/// own adapters, if any), then merged dense. Every learner's `train.init_from` of a BC run.
pub fn load_policy(
    from: &BcConfig,
    like: DeterministicActor,
    checkpoint: &Path,
) -> Result<DeterministicActor, LearnError> {
    let hidden = like.net.hidden();
    if from.hidden != hidden {
        return Err(LearnError::Config(format!(
            "train.init_from: its policy's hidden layers are {:?}, this run's {hidden:?}",
            from.hidden
        )));
    }
    let policy = match from.lora_rank {
        0 => like,
        rank => like.with_lora(rank, from.lora_alpha),
    };
    Ok(crate::agent::load_module(policy, &checkpoint.join("actor.bpk"))?.merged())
}
