//! Diffusion policy: a DDPM noise-prediction network ε_θ(s, aᵏ, k) over the action (or action
//! chunk), trained with the manipulation paper's Eq. 1, `MSE(ε, ε_θ(s, √ᾱ_k·a⁰ + √(1−ᾱ_k)·ε, k))`,
//! k uniform in 1..=K. The network is an MLP over the observation, the noised action and a
//! sinusoidal embedding of k (Diffusion Policy's low-dimensional variant, without its U-Net:
//! state inputs are a few dozen numbers, and the MLP solves the envs' expert data). Actions come
//! from DDPM's ancestral sampler or from DDIM's on a subsequence of the steps, each predicted a⁰
//! clipped to the action box `[-1, 1]` as Diffusion Policy clips it, from an exponential moving
//! average of the weights. The copilot ([`Diffusion::copilot`]) starts the same reverse process
//! from an operator's action diffused forward to step k_sw instead of from noise. [DDPM], [DDIM],
//! [DiffusionPolicy], [CopRL].

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::agent::{load_module, save_module, Agent, LearnError, Trained, UpdateStats};
use crate::algo::AlgoConfig;
use crate::nets::{Mlp, MlpShape};
use crate::replay::Batch;

/// How β_k grows over the K steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Schedule {
    /// Nichol & Dhariwal's: ᾱ(k) ∝ cos²((k/K + s)/(1 + s)·π/2), s = 0.008, β capped at 0.999
    /// (Diffusion Policy's `squaredcos_cap_v2`).
    Cosine,
    /// DDPM's: β rising linearly from 1e-4 to 0.02, scaled by 1000/K so that any K spans the same
    /// total noise as DDPM's 1000 steps.
    Linear,
}

/// Which reverse process turns noise into an action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sampler {
    /// Ancestral sampling through all K steps, with the posterior's noise at each.
    Ddpm,
    /// DDIM with η = 0 on `sample_steps` evenly spaced steps: deterministic given the start.
    Ddim,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DiffusionConfig {
    pub lr: f64,
    pub hidden: Vec<usize>,
    pub batch_size: usize,
    /// Decoupled weight decay (AdamW); 0 is plain Adam.
    pub weight_decay: f64,
    /// K, the diffusion steps ([CopRL]: 100).
    pub steps: usize,
    pub schedule: Schedule,
    /// The sampler of stochastic actions (collection, the copilot's exploration); deterministic
    /// actions (evaluation, `checkpoint:` policies) always take DDIM from the prior's mean, so
    /// that the same observation gives the same action.
    pub sampler: Sampler,
    /// DDIM's steps (DDPM takes all K).
    pub sample_steps: usize,
    /// Width of the sinusoidal step embedding (even).
    pub time_embedding: usize,
    /// The weight average actions come from: θ̄ ← d·θ̄ + (1−d)·θ, with d warmed up as
    /// min(decay, (1+t)/(10+t)) over updates t so early averages do not hold the initial weights.
    pub ema_decay: f64,
    /// Gradients scaled to at most this global norm; 0 is off.
    pub grad_clip_norm: f64,
}

impl Default for DiffusionConfig {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            hidden: vec![256, 256, 256],
            batch_size: 256,
            weight_decay: 0.0,
            steps: 100,
            schedule: Schedule::Cosine,
            sampler: Sampler::Ddpm,
            sample_steps: 10,
            time_embedding: 32,
            ema_decay: 0.995,
            grad_clip_norm: 0.0,
        }
    }
}

impl AlgoConfig for DiffusionConfig {
    fn validate(&self) -> Result<(), String> {
        if self.lr.is_nan() || self.lr <= 0.0 {
            return Err("lr: must be positive".into());
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err("weight_decay: must be a non-negative number".into());
        }
        if !(self.grad_clip_norm >= 0.0 && self.grad_clip_norm.is_finite()) {
            return Err("grad_clip_norm: must be a non-negative number (0 is off)".into());
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            return Err("ema_decay: must be in [0, 1)".into());
        }
        if self.steps == 0 {
            return Err("steps: must be at least 1".into());
        }
        if self.sample_steps == 0 || self.sample_steps > self.steps {
            return Err(format!("sample_steps: must be in 1..={} (steps)", self.steps));
        }
        if self.time_embedding < 2 || !self.time_embedding.is_multiple_of(2) {
            return Err("time_embedding: must be an even number of at least 2".into());
        }
        if self.batch_size == 0 || self.hidden.is_empty() || self.hidden.contains(&0) {
            let k = if self.batch_size == 0 { "batch_size" } else { "hidden" };
            return Err(format!("{k}: must be non-empty and positive"));
        }
        Ok(())
    }
}

/// β_k, α_k = 1 − β_k and ᾱ_k = Π_{i≤k} α_i for k = 0..=K (index 0 is the clean action:
/// β_0 = 0, ᾱ_0 = 1), in f64 on the host.
#[derive(Clone, Debug)]
pub struct NoiseSchedule {
    pub beta: Vec<f64>,
    pub alpha_bar: Vec<f64>,
}

impl NoiseSchedule {
    pub fn new(kind: Schedule, k: usize) -> Self {
        let mut beta = vec![0.0];
        match kind {
            Schedule::Cosine => {
                let s = 0.008;
                let f = |t: f64| (((t / k as f64) + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2).cos().powi(2);
                beta.extend((1..=k).map(|t| (1.0 - f(t as f64) / f(t as f64 - 1.0)).min(0.999)));
            }
            Schedule::Linear => {
                let scale = 1000.0 / k as f64;
                let (lo, hi) = (scale * 1e-4, (scale * 0.02).min(0.999));
                beta.extend((1..=k).map(|t| lo + (hi - lo) * (t - 1) as f64 / (k - 1).max(1) as f64));
            }
        }
        let mut alpha_bar = Vec::with_capacity(k + 1);
        let mut prod = 1.0;
        for b in &beta {
            prod *= 1.0 - b;
            alpha_bar.push(prod);
        }
        Self { beta, alpha_bar }
    }

    /// K.
    pub fn steps(&self) -> usize {
        self.beta.len() - 1
    }

    /// The standard deviation of DDPM's posterior q(x_{k−1} | x_k, x_0): √β̃_k,
    /// β̃_k = (1 − ᾱ_{k−1}) / (1 − ᾱ_k) · β_k.
    pub fn posterior_std(&self, k: usize) -> f64 {
        ((1.0 - self.alpha_bar[k - 1]) / (1.0 - self.alpha_bar[k]) * self.beta[k]).sqrt()
    }
}

pub struct Diffusion {
    pub cfg: DiffusionConfig,
    pub net: Trained<Mlp>,
    /// The moving average of `net`'s weights, on the plain device: what acts.
    pub ema: Mlp,
    pub schedule: NoiseSchedule,
    /// √ᾱ_k and √(1−ᾱ_k), `[K+1, 1]`, and the step embeddings `[K+1, E]`, on the plain device.
    sqrt_alpha_bar: Tensor<2>,
    sqrt_one_minus: Tensor<2>,
    embedding: Tensor<2>,
    action_dim: usize,
    updates: u64,
}

/// The checkpoint files of the update count (the EMA warm-up's position) and the average.
const COUNT: &str = "diffusion_updates.json";
const EMA: &str = "ema.bpk";

impl Diffusion {
    pub fn new(cfg: DiffusionConfig, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let d_in = obs_dim + action_dim + cfg.time_embedding;
        let shape = MlpShape { members: 1, d_in, hidden: cfg.hidden.clone(), d_out: action_dim, layer_norm: false };
        let net = Mlp::new(&shape, device);
        let schedule = NoiseSchedule::new(cfg.schedule, cfg.steps);
        let plain = device.clone().inner();
        let column = |f: &dyn Fn(f64) -> f64| {
            let v: Vec<f32> = schedule.alpha_bar.iter().map(|&ab| f(ab) as f32).collect();
            Tensor::<2>::from_data(TensorData::new(v, [cfg.steps + 1, 1]), &plain)
        };
        let (sqrt_alpha_bar, sqrt_one_minus) = (column(&|ab| ab.sqrt()), column(&|ab| (1.0 - ab).sqrt()));
        let embedding = Tensor::from_data(step_embedding(cfg.steps, cfg.time_embedding), &plain);
        let mut trained = Trained::with_decay(net, cfg.lr, cfg.weight_decay);
        trained.max_grad_norm = (cfg.grad_clip_norm > 0.0).then_some(cfg.grad_clip_norm);
        Self {
            ema: trained.net().valid(),
            net: trained,
            schedule,
            sqrt_alpha_bar,
            sqrt_one_minus,
            embedding,
            action_dim,
            updates: 0,
            cfg,
        }
    }

    /// x_k ~ q(x_k | x_0) = N(√ᾱ_k·x_0, (1−ᾱ_k)·I) for one step `k` of every row.
    pub fn forward_diffuse(&self, x0: Tensor<2>, k: usize) -> Tensor<2> {
        let eps = Tensor::random(x0.shape(), Distribution::Normal(0.0, 1.0), &x0.device());
        let ab = self.schedule.alpha_bar[k];
        x0.mul_scalar(ab.sqrt()) + eps.mul_scalar((1.0 - ab).sqrt())
    }

    /// The averaged network's noise prediction at step `k` for every row.
    fn predict(&self, obs: &Tensor<2>, x: &Tensor<2>, k: usize) -> Tensor<2> {
        let n = obs.dims()[0];
        let emb = self.embedding.clone().narrow(0, k, 1).expand([n, self.cfg.time_embedding]);
        let input = Tensor::cat(vec![obs.clone(), x.clone(), emb], 1);
        self.ema.forward(input.unsqueeze_dim(0)).squeeze_dim(0)
    }

    /// The clean action that x at step `k` with predicted noise `eps` implies, clipped to the box.
    fn predicted_x0(&self, x: Tensor<2>, eps: Tensor<2>, k: usize) -> Tensor<2> {
        let ab = self.schedule.alpha_bar[k];
        (x - eps.mul_scalar((1.0 - ab).sqrt())).div_scalar(ab.sqrt()).clamp(-1.0, 1.0)
    }

    /// DDPM's reverse process from x at step `from` down to 0: each step the posterior mean
    /// `c₀·x̂⁰ + c₁·x` (x̂⁰ the clipped prediction) plus √β̃_k of fresh noise, none at the last.
    pub fn ddpm_from(&self, obs: &Tensor<2>, mut x: Tensor<2>, from: usize) -> Tensor<2> {
        let s = &self.schedule;
        for k in (1..=from).rev() {
            let x0 = self.predicted_x0(x.clone(), self.predict(obs, &x, k), k);
            let (ab, ab_prev) = (s.alpha_bar[k], s.alpha_bar[k - 1]);
            let c0 = ab_prev.sqrt() * s.beta[k] / (1.0 - ab);
            let c1 = (1.0 - s.beta[k]).sqrt() * (1.0 - ab_prev) / (1.0 - ab);
            x = x0.mul_scalar(c0) + x.mul_scalar(c1);
            if k > 1 {
                let z = Tensor::random(x.shape(), Distribution::Normal(0.0, 1.0), &x.device());
                x = x + z.mul_scalar(s.posterior_std(k));
            }
        }
        x.clamp(-1.0, 1.0)
    }

    /// DDIM (η = 0) from x at step `from` down to 0 through `sample_steps` evenly spaced steps.
    pub fn ddim_from(&self, obs: &Tensor<2>, mut x: Tensor<2>, from: usize) -> Tensor<2> {
        let n = self.cfg.sample_steps.min(from);
        let at = |i: usize| (from * i).div_ceil(n);
        for i in (1..=n).rev() {
            let (k, prev) = (at(i), at(i - 1));
            let x0 = self.predicted_x0(x.clone(), self.predict(obs, &x, k), k);
            let (ab, ab_prev) = (self.schedule.alpha_bar[k], self.schedule.alpha_bar[prev]);
            // The noise the clipped x̂⁰ implies, carried to the earlier step.
            let eps = (x - x0.clone().mul_scalar(ab.sqrt())).div_scalar((1.0 - ab).sqrt());
            x = x0.mul_scalar(ab_prev.sqrt()) + eps.mul_scalar((1.0 - ab_prev).sqrt());
        }
        x.clamp(-1.0, 1.0)
    }

    /// Actions sampled by the configured sampler from x_K ~ N(0, I).
    pub fn sample(&self, obs: Tensor<2>) -> Tensor<2> {
        let n = obs.dims()[0];
        let x = Tensor::random([n, self.action_dim], Distribution::Normal(0.0, 1.0), &obs.device());
        match self.cfg.sampler {
            Sampler::Ddpm => self.ddpm_from(&obs, x, self.cfg.steps),
            Sampler::Ddim => self.ddim_from(&obs, x, self.cfg.steps),
        }
    }

    /// The manipulation paper's copilot (Eqs. 2–5): the operator's action (chunk) `operator`
    /// diffused forward to step `k_sw` by q(x_k | x_0), then denoised to 0 by DDPM's reverse
    /// steps (its Eq. 4 with α = 1/√α_k, γ = β_k/√(1−ᾱ_k), σ = √β̃_k). k_sw = 0 returns the
    /// operator's action; k_sw = K starts from (almost) pure noise, a plain diffusion-policy sample.
    pub fn copilot(&self, obs: Tensor<2>, operator: Tensor<2>, k_sw: usize) -> Result<Tensor<2>, LearnError> {
        if k_sw > self.cfg.steps {
            return Err(LearnError::Config(format!("k_sw: {k_sw} is above the policy's {} steps", self.cfg.steps)));
        }
        if k_sw == 0 {
            return Ok(operator);
        }
        let x = self.forward_diffuse(operator.clamp(-1.0, 1.0), k_sw);
        Ok(self.ddpm_from(&obs, x, k_sw))
    }

    pub fn steps(&self) -> usize {
        self.cfg.steps
    }
}

/// Sinusoidal embeddings of the steps 0..=K, `[K+1, dim]`: sin and cos of k·10000^(−j/(dim/2−1))
/// (Diffusion Policy's `SinusoidalPosEmb`).
fn step_embedding(k: usize, dim: usize) -> TensorData {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half.max(2) - 1) as f64;
    let mut v = Vec::with_capacity((k + 1) * dim);
    for t in 0..=k {
        let args: Vec<f64> = (0..half).map(|j| t as f64 * (-scale * j as f64).exp()).collect();
        v.extend(args.iter().map(|a| a.sin() as f32));
        v.extend(args.iter().map(|a| a.cos() as f32));
    }
    TensorData::new(v, [k + 1, dim])
}

impl Agent for Diffusion {
    /// Sampled by the configured sampler, or (deterministic) DDIM from x_K = 0.
    fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2> {
        let obs = obs.inner();
        if !deterministic {
            return self.sample(obs);
        }
        let x = Tensor::zeros([obs.dims()[0], self.action_dim], &obs.device());
        self.ddim_from(&obs, x, self.cfg.steps)
    }

    fn update(&mut self, b: &Batch) -> UpdateStats {
        let (n, device) = (b.len(), b.obs.device());
        // Each row's step k in 1..=K and its noise.
        let k = Tensor::<1>::random([n], Distribution::Uniform(1.0, self.cfg.steps as f64 + 1.0), &device)
            .floor()
            .int()
            .clamp(1, self.cfg.steps as i64);
        let eps = Tensor::<2>::random([n, self.action_dim], Distribution::Normal(0.0, 1.0), &device);
        let noised = b.action.clone() * self.sqrt_alpha_bar.clone().select(0, k.clone())
            + eps.clone() * self.sqrt_one_minus.clone().select(0, k.clone());
        let input = Tensor::cat(vec![b.obs.clone(), noised, self.embedding.clone().select(0, k)], 1).autodiff();
        let pred: Tensor<2> = self.net.net().forward(input.unsqueeze_dim(0)).squeeze_dim(0);
        let loss = (pred - eps.autodiff()).square().mean();
        let stats = vec![("diffusion_loss", loss.clone().inner())];
        self.net.step(loss);
        let decay = self.cfg.ema_decay.min((1.0 + self.updates as f64) / (10.0 + self.updates as f64));
        self.ema.polyak(self.net.net(), 1.0 - decay);
        self.updates += 1;
        stats
    }

    fn batch_size(&self) -> usize {
        self.cfg.batch_size
    }

    fn save(&self, dir: &Path) -> Result<(), LearnError> {
        self.net.save(dir, "noise_net")?;
        save_module(&self.ema, &dir.join(EMA))?;
        crate::agent::save_count(dir, COUNT, self.updates)
    }

    fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        self.net.load(dir, "noise_net")?;
        self.ema = load_module(self.ema.clone(), &dir.join(EMA))?;
        self.updates = crate::agent::load_count(dir, COUNT, true)?;
        Ok(())
    }

    fn as_diffusion(&self) -> Option<&Diffusion> {
        Some(self)
    }
}
