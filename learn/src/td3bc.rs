//! TD3+BC (Fujimoto & Gu 2021): TD3's clipped double-Q critic with target policy smoothing, and
//! every `policy_freq` critic steps an actor step on `−λ·mean Q₁(s, π(s)) + mean (π(s) − a)²`
//! with λ = α / mean|Q₁| (detached; [CopRL]'s normalized actor loss comes from
//! here). Targets move only on actor steps. [TD3+BC].

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::{load_module, save_module, Agent, LearnError, Trained, UpdateStats};
use crate::algo::AlgoConfig;
use crate::losses::{ensemble_mse, q_normalized_mean};
use crate::nets::{Critic, DeterministicActor};
use crate::replay::Batch;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Td3BcConfig {
    pub gamma: f64,
    pub tau: f64,
    /// α of λ = α / mean|Q|.
    pub alpha: f64,
    /// Target policy smoothing noise and its clip (fractions of the [-1, 1] action range).
    pub policy_noise: f64,
    pub noise_clip: f64,
    pub policy_freq: usize,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    /// Exploration noise σ of online steps.
    pub exploration_noise: f64,
    /// Decoupled weight decay of the actor and critic networks (AdamW, as PyTorch's `AdamW`:
    /// θ ← θ − lr·wd·θ each step); 0 is plain Adam.
    pub weight_decay: f64,
}

impl Default for Td3BcConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            tau: 0.005,
            alpha: 2.5,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_freq: 2,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            hidden: vec![256, 256],
            batch_size: 256,
            exploration_noise: 0.1,
            weight_decay: 0.0,
        }
    }
}

impl AlgoConfig for Td3BcConfig {
    fn validate(&self) -> Result<(), String> {
        let bad = |k: &str, w: &str| Err(format!("{k}: {w}"));
        if self.policy_freq == 0 {
            return bad("policy_freq", "must be at least 1");
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err("weight_decay: must be a non-negative number".into());
        }
        if self.alpha.is_nan() || self.alpha < 0.0 {
            return bad("alpha", "must be non-negative");
        }
        if self.batch_size == 0 || self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(if self.batch_size == 0 { "batch_size" } else { "hidden" }, "must be non-empty and positive");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.tau) {
            return bad(if (0.0..=1.0).contains(&self.gamma) { "tau" } else { "gamma" }, "must be in [0, 1]");
        }
        Ok(())
    }
}

pub struct Td3Bc {
    pub cfg: Td3BcConfig,
    pub actor: Trained<DeterministicActor>,
    pub actor_target: DeterministicActor,
    pub critic: Trained<Critic>,
    pub target: Critic,
    steps: u64,
    /// Run the critic step's batch halves on two threads (set on the CPU backend).
    pub split: bool,
}

impl Td3Bc {
    pub fn new(cfg: Td3BcConfig, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let actor = DeterministicActor::new(obs_dim, action_dim, &cfg.hidden, device);
        let critic = Critic::new(2, obs_dim + action_dim, &cfg.hidden, false, device);
        Self {
            actor_target: actor.valid(),
            target: critic.valid(),
            actor: Trained::with_decay(actor, cfg.actor_lr, cfg.weight_decay),
            critic: Trained::with_decay(critic, cfg.critic_lr, cfg.weight_decay),
            split: crate::agent::split_halves(device),
            cfg,
            steps: 0,
        }
    }
}

impl Agent for Td3Bc {
    fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2> {
        let a = self.actor.net().valid().forward(obs.inner());
        match deterministic {
            true => a,
            false => {
                let noise =
                    Tensor::random(a.shape(), Distribution::Normal(0.0, self.cfg.exploration_noise), &a.device());
                (a + noise).clamp(-1.0, 1.0)
            }
        }
    }

    fn update(&mut self, b: &Batch) -> UpdateStats {
        let mut stats = UpdateStats::new();
        let next_obs = b.next_obs.clone().inner();
        let next_a = self.actor_target.forward(next_obs.clone());
        let noise = Tensor::random(next_a.shape(), Distribution::Normal(0.0, self.cfg.policy_noise), &next_a.device())
            .clamp(-self.cfg.noise_clip, self.cfg.noise_clip);
        let next_a = (next_a + noise).clamp(-1.0, 1.0);
        let q_next: Tensor<1> = self.target.q(Tensor::cat(vec![next_obs, next_a], 1)).min_dim(0).squeeze_dim(0);
        let y = b.reward.clone().inner() + b.mask.clone().inner() * q_next * self.cfg.gamma;
        // The critic step over the batch's halves on the two learner threads (CPU backend).
        let part = |critic: &Critic, rows: std::ops::Range<usize>| {
            let part = b.rows(rows.start, rows.len());
            let q = critic.q(Tensor::cat(vec![part.obs, part.action], 1));
            let loss = ensemble_mse(q.clone(), y.clone().narrow(0, rows.start, rows.len()).autodiff());
            (loss.clone(), [loss.inner(), q.inner().mean()])
        };
        let [loss, q_mean] = self.critic.step_rows(self.split, b.len(), part);
        stats.push(("critic_loss", loss));
        stats.push(("q_mean", q_mean));
        self.steps += 1;
        if self.steps.is_multiple_of(self.cfg.policy_freq as u64) {
            let obs = b.obs.clone().autodiff();
            let pi = self.actor.net().forward(obs.clone());
            let critic = self.critic.net().clone().no_grad();
            let q1: Tensor<1> = critic.q(Tensor::cat(vec![obs, pi.clone()], 1)).narrow(0, 0, 1).reshape([b.len()]);
            let bc = (pi - b.action.clone().autodiff()).square().mean();
            let actor_loss = q_normalized_mean(q1).mul_scalar(-self.cfg.alpha) + bc.clone();
            stats.push(("actor_loss", actor_loss.clone().inner()));
            stats.push(("bc_loss", bc.inner()));
            self.actor.step(actor_loss);
            self.actor_target.polyak(self.actor.net(), self.cfg.tau);
            self.target.polyak(self.critic.net(), self.cfg.tau);
        }
        stats
    }

    fn batch_size(&self) -> usize {
        self.cfg.batch_size
    }

    fn save(&self, dir: &Path) -> Result<(), LearnError> {
        self.actor.save(dir, "actor")?;
        self.critic.save(dir, "critic")?;
        save_module(&self.actor_target, &dir.join("actor_target.bpk"))?;
        save_module(&self.target, &dir.join("target.bpk"))
    }

    fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        self.actor.load(dir, "actor")?;
        self.critic.load(dir, "critic")?;
        self.actor_target = load_module(self.actor_target.clone(), &dir.join("actor_target.bpk"))?;
        self.target = load_module(self.target.clone(), &dir.join("target.bpk"))?;
        Ok(())
    }

    /// From a BC run's policy (`train.init_from`): the actor and its target become that policy
    /// (the same deterministic tanh actor); the critics start untrained.
    fn start_from(&mut self, from: &crate::algo::LearnerConfig, checkpoint: &Path) -> Result<(), LearnError> {
        let crate::algo::LearnerConfig::Bc(b) = from else {
            return Err(LearnError::Config("train.init_from: td3bc starts from a bc or fbc run".into()));
        };
        let policy = crate::bc::load_policy(b, self.actor.net().untrained_copy(), checkpoint)?;
        self.actor_target = policy.valid();
        self.actor = Trained::with_decay(policy, self.cfg.actor_lr, self.cfg.weight_decay);
        Ok(())
    }
}
