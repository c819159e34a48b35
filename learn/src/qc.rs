//! QC, Q-chunking's best-of-N learner: a flow-matching behaviour policy over action chunks and
//! a chunked critic whose every use takes the best of N chunks the policy proposes. Acting
//! samples N chunks and executes the one the critic scores highest; the TD target is the
//! target critics' value of the best of N chunks proposed at s′ (an expected-max backup, so the
//! critic never evaluates chunks the data would not propose). The policy itself is only cloned
//! from the data (flow matching) and never follows a policy gradient. With `train.chunk` = h the
//! trainer gives it chunks of h actions and γ^h. [QC], [FlowMatching].

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::agent::{load_module, save_module, Agent, LearnError, Trained, UpdateStats};
use crate::algo::AlgoConfig;
use crate::losses::ensemble_mse;
use crate::nets::{Critic, Mlp, MlpShape};
use crate::replay::Batch;
pub use crate::sac::ActorQ;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct QcConfig {
    pub gamma: f64,
    pub tau: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Hidden widths of the flow policy and of the critics.
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    pub num_qs: usize,
    pub critic_layer_norm: bool,
    /// How the best of N reads the critic ensemble: its minimum or its mean.
    pub q_agg: ActorQ,
    /// N, the chunks proposed per decision and per backup ([QC]: 32). The cost of an
    /// update grows with it: N·batch_size proposals, each `flow_steps` network evaluations.
    pub samples: usize,
    /// Euler steps of the flow from noise to a chunk ([QC]: 10).
    pub flow_steps: usize,
    /// Decoupled weight decay (AdamW); 0 is plain Adam.
    pub weight_decay: f64,
}

impl Default for QcConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            hidden: vec![256, 256],
            batch_size: 256,
            num_qs: 2,
            critic_layer_norm: true,
            q_agg: ActorQ::Min,
            samples: 32,
            flow_steps: 10,
            weight_decay: 0.0,
        }
    }
}

impl AlgoConfig for QcConfig {
    fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.tau) {
            return Err(format!(
                "{}: must be in [0, 1]",
                if (0.0..=1.0).contains(&self.gamma) { "tau" } else { "gamma" }
            ));
        }
        for (k, lr) in [("actor_lr", self.actor_lr), ("critic_lr", self.critic_lr)] {
            if lr.is_nan() || lr <= 0.0 {
                return Err(format!("{k}: must be positive"));
            }
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err("weight_decay: must be a non-negative number".into());
        }
        for (k, v) in [("samples", self.samples), ("flow_steps", self.flow_steps), ("num_qs", self.num_qs)] {
            if v == 0 {
                return Err(format!("{k}: must be at least 1"));
            }
        }
        if self.batch_size == 0 || self.hidden.is_empty() || self.hidden.contains(&0) {
            let k = if self.batch_size == 0 { "batch_size" } else { "hidden" };
            return Err(format!("{k}: must be non-empty and positive"));
        }
        Ok(())
    }
}

/// A flow-matching policy (conditional flow matching on the linear path): a velocity
/// v_θ(s, x_t, t) regressed on x₁ − x₀ at x_t = (1−t)·x₀ + t·x₁, x₀ ~ N(0, I) and x₁ the data's
/// action (chunk); sampled by Euler steps from x₀ at t = 0 to t = 1.
#[derive(Module, Debug)]
pub struct FlowPolicy {
    pub net: Mlp,
}

impl FlowPolicy {
    pub fn new(obs_dim: usize, action_dim: usize, hidden: &[usize], device: &Device) -> Self {
        let d_in = obs_dim + action_dim + 1;
        let shape = MlpShape { members: 1, d_in, hidden: hidden.to_vec(), d_out: action_dim, layer_norm: false };
        Self { net: Mlp::new(&shape, device) }
    }

    /// v_θ(s, x, t) for rows of observations, points and times `[n, 1]`.
    pub fn velocity(&self, obs: Tensor<2>, x: Tensor<2>, t: Tensor<2>) -> Tensor<2> {
        self.net.forward(Tensor::cat(vec![obs, x, t], 1).unsqueeze_dim(0)).squeeze_dim(0)
    }

    /// The flow-matching loss of `action` at the draws `x0` `[n, A]` and `t` `[n, 1]`.
    pub fn loss(&self, obs: Tensor<2>, action: Tensor<2>, x0: Tensor<2>, t: Tensor<2>) -> Tensor<1> {
        let xt = x0.clone() * (t.clone().neg() + 1.0) + action.clone() * t.clone();
        (self.velocity(obs, xt, t) - (action - x0)).square().mean()
    }

    /// Actions from the starts `x0`, `steps` Euler steps, clipped to the box `[-1, 1]`.
    pub fn sample(&self, obs: &Tensor<2>, mut x: Tensor<2>, steps: usize) -> Tensor<2> {
        let n = x.dims()[0];
        let dt = 1.0 / steps as f64;
        for i in 0..steps {
            let t = Tensor::full([n, 1], i as f64 * dt, &x.device());
            x = x.clone() + self.velocity(obs.clone(), x, t).mul_scalar(dt);
        }
        x.clamp(-1.0, 1.0)
    }
}

pub struct Qc {
    pub cfg: QcConfig,
    pub flow: Trained<FlowPolicy>,
    pub critic: Trained<Critic>,
    pub target: Critic,
    /// The starts of the deterministic policy's N proposals `[N, A]`, the same in every
    /// instance (drawn from the counter-based generator at a fixed key), so a loaded policy
    /// acts exactly as the one that was saved.
    fixed_starts: Tensor<2>,
    action_dim: usize,
}

/// The key of the deterministic proposals' starts.
const STARTS_SEED: u32 = 0x5143_0000; // "QC"

impl Qc {
    pub fn new(cfg: QcConfig, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let flow = FlowPolicy::new(obs_dim, action_dim, &cfg.hidden, device);
        let critic = Critic::new(cfg.num_qs, obs_dim + action_dim, &cfg.hidden, cfg.critic_layer_norm, device);
        let starts: Vec<f32> = (0..cfg.samples)
            .flat_map(|j| {
                let mut d = wgrl_engine::rng::Draws::new(STARTS_SEED, wgrl_engine::rng::STREAM_LEARNER, 0, j as u32);
                (0..action_dim).map(move |_| d.normal()).collect::<Vec<_>>()
            })
            .collect();
        let fixed_starts =
            Tensor::from_data(TensorData::new(starts, [cfg.samples, action_dim]), &device.clone().inner());
        Self {
            target: critic.valid(),
            flow: Trained::with_decay(flow, cfg.actor_lr, cfg.weight_decay),
            critic: Trained::with_decay(critic, cfg.critic_lr, cfg.weight_decay),
            fixed_starts,
            action_dim,
            cfg,
        }
    }

    /// The ensemble's value of rows `[E, n]` read as the config says: `[n]`.
    fn aggregate(&self, q: Tensor<2>) -> Tensor<1> {
        match self.cfg.q_agg {
            ActorQ::Min => q.min_dim(0).squeeze_dim(0),
            ActorQ::Mean => q.mean_dim(0).squeeze_dim(0),
        }
    }

    /// Each observation's row repeated N times, state-major (row b·N + j is state b).
    fn repeated(&self, obs: &Tensor<2>) -> Tensor<2> {
        let [b, d] = obs.dims();
        let n = self.cfg.samples;
        obs.clone().unsqueeze_dim::<3>(1).expand([b, n, d]).reshape([b * n, d])
    }

    /// N chunks per observation from the policy (plain device), state-major: from random starts,
    /// or from the fixed ones.
    pub fn propose(&self, obs: &Tensor<2>, fixed: bool) -> Tensor<2> {
        let rows = obs.dims()[0] * self.cfg.samples;
        let starts = match fixed {
            true => self.fixed_starts.clone().repeat_dim(0, obs.dims()[0]),
            false => Tensor::random([rows, self.action_dim], Distribution::Normal(0.0, 1.0), &obs.device()),
        };
        self.flow.net().valid().sample(&self.repeated(obs), starts, self.cfg.flow_steps)
    }

    /// Of the `candidates` (N per observation, state-major), each observation's highest under
    /// `critic` read by `q_agg`: the chunks `[B, A]` and their values `[B]`.
    pub fn best_of(&self, critic: &Critic, obs: &Tensor<2>, candidates: Tensor<2>) -> (Tensor<2>, Tensor<1>) {
        let (b, n) = (obs.dims()[0], self.cfg.samples);
        let q = self.aggregate(critic.q(Tensor::cat(vec![self.repeated(obs), candidates.clone()], 1)));
        let q = q.reshape([b, n]);
        let best: Tensor<1, Int> = q.clone().argmax(1).reshape([b]);
        let rows = Tensor::<1, Int>::arange(0..b as i64, &obs.device()).mul_scalar(n as i64) + best;
        (candidates.select(0, rows), q.max_dim(1).reshape([b]))
    }
}

impl Agent for Qc {
    /// The best of N proposals under the online critics; deterministic: from the fixed starts.
    fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2> {
        let obs = obs.inner();
        let candidates = self.propose(&obs, deterministic);
        self.best_of(&self.critic.net().valid(), &obs, candidates).0
    }

    fn update(&mut self, b: &Batch) -> UpdateStats {
        let (n, device) = (b.len(), b.obs.device());
        // The expected-max backup: the target critics' best of N proposals at s′.
        let next = self.propose(&b.next_obs, false);
        let (_, q_next) = self.best_of(&self.target, &b.next_obs, next);
        let y = b.reward.clone() + b.mask.clone() * q_next.mul_scalar(self.cfg.gamma);
        let q = self.critic.net().q(Tensor::cat(vec![b.obs.clone(), b.action.clone()], 1).autodiff());
        let critic_loss = ensemble_mse(q.clone(), y.autodiff());
        let mut stats = vec![("critic_loss", critic_loss.clone().inner()), ("q_mean", q.inner().mean())];
        self.critic.step(critic_loss);
        self.target.polyak(self.critic.net(), self.cfg.tau);
        // The policy: flow matching on the data's chunks.
        let x0 = Tensor::random([n, self.action_dim], Distribution::Normal(0.0, 1.0), &device);
        let t = Tensor::random([n, 1], Distribution::Uniform(0.0, 1.0), &device);
        let flow_loss =
            self.flow.net().loss(b.obs.clone().autodiff(), b.action.clone().autodiff(), x0.autodiff(), t.autodiff());
        stats.push(("flow_loss", flow_loss.clone().inner()));
        self.flow.step(flow_loss);
        stats
    }

    fn batch_size(&self) -> usize {
        self.cfg.batch_size
    }

    fn save(&self, dir: &Path) -> Result<(), LearnError> {
        self.flow.save(dir, "flow")?;
        self.critic.save(dir, "critic")?;
        save_module(&self.target, &dir.join("target.bpk"))
    }

    fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        self.flow.load(dir, "flow")?;
        self.critic.load(dir, "critic")?;
        self.target = load_module(self.target.clone(), &dir.join("target.bpk"))?;
        Ok(())
    }

    /// From an earlier QC run (`train.init_from`, offline to online): its flow policy, critics
    /// and target critics, with fresh optimizer states. N and the flow's steps may differ.
    fn start_from(&mut self, from: &crate::algo::LearnerConfig, checkpoint: &Path) -> Result<(), LearnError> {
        let crate::algo::LearnerConfig::Qc(theirs) = from else {
            return Err(LearnError::Config("train.init_from: qc starts from a qc run".into()));
        };
        let ours = &self.cfg;
        let shapes = [
            ("hidden layers", format!("{:?}", theirs.hidden), format!("{:?}", ours.hidden)),
            ("num_qs", theirs.num_qs.to_string(), ours.num_qs.to_string()),
            ("critic_layer_norm", theirs.critic_layer_norm.to_string(), ours.critic_layer_norm.to_string()),
        ];
        if let Some((what, theirs, ours)) = shapes.into_iter().find(|(_, a, b)| a != b) {
            return Err(LearnError::Config(format!("train.init_from: its {what} is {theirs}, this run's {ours}")));
        }
        self.flow.load_net(checkpoint, "flow")?;
        self.critic.load_net(checkpoint, "critic")?;
        self.target = load_module(self.target.clone(), &checkpoint.join("target.bpk"))?;
        Ok(())
    }
}
