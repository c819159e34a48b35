//! IQL (Kostrikov et al. 2021): an expectile value function on the target critics' min at data
//! actions, Q regressed on r + γ·m·V(s′), and an advantage-weighted (AWR) actor with the
//! exponentiated advantage clipped at 100. Q is never evaluated at policy actions.
//! Update order as the official `learner.py`: V, actor, Q, Polyak. [IQL].

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::{save_module, side_by_side, Agent, LearnError, Trained, UpdateStats};
use crate::algo::AlgoConfig;
use crate::losses::{ensemble_mse, expectile_loss};
use crate::nets::{Critic, GaussianActor, Mlp, MlpShape};
use crate::replay::Batch;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct IqlConfig {
    pub gamma: f64,
    pub tau: f64,
    /// The expectile τ of the value loss (0.7 locomotion, 0.9 antmaze).
    pub expectile: f64,
    /// Inverse temperature β of the advantage weights (3.0 locomotion, 10.0 antmaze).
    pub beta: f64,
    /// Clip of exp(β·A).
    pub max_weight: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub value_lr: f64,
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    /// Decoupled weight decay of the actor and critic networks (AdamW, as PyTorch's `AdamW`:
    /// θ ← θ − lr·wd·θ each step); 0 is plain Adam.
    pub weight_decay: f64,
}

impl Default for IqlConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            tau: 0.005,
            expectile: 0.7,
            beta: 3.0,
            max_weight: 100.0,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            value_lr: 3e-4,
            hidden: vec![256, 256],
            batch_size: 256,
            weight_decay: 0.0,
        }
    }
}

impl AlgoConfig for IqlConfig {
    fn validate(&self) -> Result<(), String> {
        let bad = |k: &str, w: &str| Err(format!("{k}: {w}"));
        if !(self.expectile > 0.0 && self.expectile < 1.0) {
            return bad("expectile", "must be in (0, 1)");
        }
        if self.beta.is_nan() || self.beta < 0.0 {
            return bad("beta", "must be non-negative");
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err("weight_decay: must be a non-negative number".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.tau) {
            return bad(if (0.0..=1.0).contains(&self.gamma) { "tau" } else { "gamma" }, "must be in [0, 1]");
        }
        if self.batch_size == 0 || self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(if self.batch_size == 0 { "batch_size" } else { "hidden" }, "must be non-empty and positive");
        }
        Ok(())
    }
}

pub struct Iql {
    pub cfg: IqlConfig,
    pub actor: Trained<GaussianActor>,
    pub critic: Trained<Critic>,
    pub target: Critic,
    pub value: Trained<Mlp>,
    /// Run the actor and critic steps on two threads (set on the CPU backend).
    pub split: bool,
}

impl Iql {
    pub fn new(cfg: IqlConfig, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let critic = Critic::new(2, obs_dim + action_dim, &cfg.hidden, false, device);
        let target = critic.valid();
        let value_shape =
            MlpShape { members: 1, d_in: obs_dim, hidden: cfg.hidden.clone(), d_out: 1, layer_norm: false };
        Self {
            actor: Trained::with_decay(
                GaussianActor::new(obs_dim, action_dim, &cfg.hidden, device),
                cfg.actor_lr,
                cfg.weight_decay,
            ),
            critic: Trained::with_decay(critic, cfg.critic_lr, cfg.weight_decay),
            target,
            value: Trained::new(Mlp::new(&value_shape, device), cfg.value_lr),
            split: crate::agent::split_halves(device),
            cfg,
        }
    }

    fn v(net: &Mlp, obs: Tensor<2>) -> Tensor<1> {
        let b = obs.dims()[0];
        net.forward(obs.unsqueeze_dim(0)).reshape([b])
    }
}

impl Agent for Iql {
    fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2> {
        self.actor.net().act(obs, deterministic)
    }

    fn update(&mut self, b: &Batch) -> UpdateStats {
        let mut stats = UpdateStats::new();
        let obs = b.obs.clone().inner();
        let data_in = Tensor::cat(vec![obs.clone(), b.action.clone().inner()], 1);
        let q_target: Tensor<1> = self.target.q(data_in.clone()).min_dim(0).squeeze_dim(0);
        // V: expectile regression towards the target critics' min.
        let v = Self::v(self.value.net(), obs.clone().autodiff());
        let value_loss = expectile_loss(q_target.clone().autodiff() - v, self.cfg.expectile);
        stats.push(("value_loss", value_loss.clone().inner()));
        self.value.step(value_loss);
        // Actor (AWR with the new V) and Q (towards r + γ·m·V(s′)) depend on V alone: on the CPU
        // backend they run side by side, on the two learner threads (neither draws a number).
        let value = self.value.net().valid();
        let (mut actor_stats, mut critic_stats) = (UpdateStats::new(), UpdateStats::new());
        let Iql { cfg, actor, critic, target, split, .. } = self;
        side_by_side(
            *split,
            || {
                let next_v = Self::v(&value, b.next_obs.clone().inner());
                let y = b.reward.clone().inner() + b.mask.clone().inner() * next_v * cfg.gamma;
                let q = critic.net().q(data_in);
                let critic_loss = ensemble_mse(q.clone(), y.autodiff());
                critic_stats.push(("critic_loss", critic_loss.clone().inner()));
                critic_stats.push(("q_mean", q.inner().mean()));
                critic.step(critic_loss);
                target.polyak(critic.net(), cfg.tau);
            },
            || {
                let adv = q_target - Self::v(&value, obs.clone());
                let weight = (adv.clone() * cfg.beta).exp().clamp_max(cfg.max_weight);
                actor_stats.push(("adv_mean", adv.mean()));
                actor_stats
                    .push(("weight_clip_rate", weight.clone().greater_equal_elem(cfg.max_weight).float().mean()));
                let log_prob = actor.net().log_prob(obs.clone().autodiff(), b.action.clone().autodiff());
                let actor_loss = (log_prob * weight.autodiff()).mean().neg();
                actor_stats.push(("actor_loss", actor_loss.clone().inner()));
                actor.step(actor_loss);
            },
        );
        stats.extend(actor_stats);
        stats.extend(critic_stats);
        stats
    }

    fn batch_size(&self) -> usize {
        self.cfg.batch_size
    }

    fn save(&self, dir: &Path) -> Result<(), LearnError> {
        self.actor.save(dir, "actor")?;
        self.critic.save(dir, "critic")?;
        self.value.save(dir, "value")?;
        save_module(&self.target, &dir.join("target.bpk"))
    }

    /// From a BC run's policy, as the actor's mean (`train.init_from`; the value and critics
    /// start untrained).
    fn start_from(&mut self, from: &crate::algo::LearnerConfig, checkpoint: &Path) -> Result<(), LearnError> {
        let crate::algo::LearnerConfig::Bc(b) = from else {
            return Err(LearnError::Config("train.init_from: iql starts from a bc or fbc run".into()));
        };
        let like = self.actor.net().mean_shaped();
        let actor = self.actor.net().with_mean_of(&crate::bc::load_policy(b, like, checkpoint)?);
        self.actor = Trained::with_decay(actor, self.cfg.actor_lr, self.cfg.weight_decay);
        Ok(())
    }

    fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        self.actor.load(dir, "actor")?;
        self.critic.load(dir, "critic")?;
        self.value.load(dir, "value")?;
        self.target = crate::agent::load_module(self.target.clone(), &dir.join("target.bpk"))?;
        Ok(())
    }
}
