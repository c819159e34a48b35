//! SAC (Haarnoja et al. 2018) with a critic ensemble, and the options RLPD and the manipulation
//! paper add: a random subset of target critics (REDQ), LayerNorm critics, UTD > 1, mean-Q actor,
//! and the paper's actor loss (its Eq. 7: Q normalized by 1/avg|Q|, entropy, BC on data actions).
//! [SAC], [RLPD].

use std::path::Path;

use burn::module::{Module, Param};
use burn::tensor::{Device, Distribution, Int, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::{side_by_side, Agent, LearnError, Trained, UpdateStats};
use crate::algo::AlgoConfig;
use crate::losses::{ensemble_mse, q_normalized_mean};
use crate::nets::{ActionSample, Critic, GaussianActor};
use crate::replay::Batch;

/// Every field has a default (SB3 / jaxrl, [SAC]); unknown keys are errors
/// (checked by [`crate::algo`] against these fields, so that CQL can flatten this struct into
/// its own).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SacConfig {
    pub gamma: f64,
    /// Polyak rate of the target critics, applied after every critic step.
    pub tau: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub alpha_lr: f64,
    /// Hidden widths of the actor and the critics, unless one of the two below is given.
    pub hidden: Vec<usize>,
    /// The actor's own hidden widths ([CopRL]'s actor has 4 layers, its critic 3).
    pub actor_hidden: Option<Vec<usize>>,
    /// The critics' own hidden widths.
    pub critic_hidden: Option<Vec<usize>>,
    pub batch_size: usize,
    /// Critic ensemble size.
    pub num_qs: usize,
    /// Target = min over a random subset of this many target critics (= num_qs: all of them).
    pub num_min_qs: usize,
    pub critic_layer_norm: bool,
    /// Actor objective over the ensemble: "min" (SAC) or "mean" (RLPD).
    pub actor_q: ActorQ,
    pub init_alpha: f64,
    /// Learn α toward the entropy target; false keeps α = `init_alpha` ([CopRL]'s fixed β = 0.01).
    pub learn_alpha: bool,
    /// Entropy target; `None` means −action_dim.
    pub target_entropy: Option<f64>,
    /// Subtract α·log π(a'|s') in the backup.
    pub backup_entropy: bool,
    /// Critic updates per actor update, each on its own minibatch (RLPD's UTD ratio).
    pub utd: usize,
    /// Scale the actor's Q term by λ = 1/mean|Q| ([CopRL]'s λ, after TD3+BC; `q_normalized_mean`).
    pub actor_q_normalize: bool,
    /// Weight η of ‖a* − a_data‖₂ in the actor loss ([CopRL]'s Eq. 7), averaged over the batch's
    /// demonstration rows (`Batch::demo`); 0 is off.
    pub actor_bc_weight: f64,
    /// The critic sees the privileged observation next to the policy observation.
    pub privileged_critic: bool,
    /// Decoupled weight decay of the actor and critic networks (AdamW, as PyTorch's `AdamW`:
    /// θ ← θ − lr·wd·θ each step); 0 is plain Adam.
    pub weight_decay: f64,
    /// Updates of the critic alone before the actor and the temperature train (RaoRFT's N1:
    /// a critic fitted to a policy it did not see train first); 0: none.
    pub critic_warmup_updates: u64,
    /// Independent agents trained together as one batched computation (`train.seeds`, set by
    /// the training loop; not a `[sac]` key): each has its own actor, critics, targets and α,
    /// stored along the networks' member axis, and its own `batch_size` rows of every batch
    /// (agent-major). Every loss is the sum of the agents' own, so each agent's gradients are
    /// those of its run alone.
    #[serde(skip)]
    pub seeds: usize,
}

/// How the actor reads the critic ensemble.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorQ {
    /// The minimum over the critics (SAC).
    Min,
    /// Their mean (RLPD).
    Mean,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            hidden: vec![256, 256],
            actor_hidden: None,
            critic_hidden: None,
            batch_size: 256,
            num_qs: 2,
            num_min_qs: 2,
            critic_layer_norm: false,
            actor_q: ActorQ::Min,
            init_alpha: 1.0,
            learn_alpha: true,
            target_entropy: None,
            backup_entropy: true,
            utd: 1,
            actor_q_normalize: false,
            actor_bc_weight: 0.0,
            privileged_critic: false,
            weight_decay: 0.0,
            critic_warmup_updates: 0,
            seeds: 1,
        }
    }
}

impl SacConfig {
    /// Critic input: observation (and privileged observation) with the action.
    pub fn critic_input(&self, obs: &Tensor<2>, priv_obs: &Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        match self.privileged_critic {
            true => Tensor::cat(vec![obs.clone(), priv_obs.clone(), action], 1),
            false => Tensor::cat(vec![obs.clone(), action], 1),
        }
    }

    /// Q of every critic `[E, rows]`, each agent's rows through its own critics.
    fn q(&self, critic: &Critic, input: Tensor<2>) -> Tensor<2> {
        critic.q_seeds(input, self.seeds)
    }

    /// The sum over agents of each agent's own mean loss, from `loss`, their mean (every agent
    /// has the same number of rows): agent `k`'s gradients are exactly those of its run alone.
    fn summed(&self, loss: Tensor<1>) -> Tensor<1> {
        if self.seeds == 1 {
            loss
        } else {
            loss.mul_scalar(self.seeds as f64)
        }
    }

    /// The TD target `r + γ·m·(min_{j∈S} Q̄_j(s', a') − α·log π(a'|s'))`, `[B]`, a constant on the
    /// plain device, for `next` = a' ~ π(·|s') ([`Backup::next_action`]).
    pub fn td_target(&self, target: &Critic, next: ActionSample, backup: &Backup, b: &Batch) -> Tensor<1> {
        let input = self.critic_input(&b.next_obs.clone().inner(), &b.next_priv_obs.clone().inner(), next.action);
        // Only the chosen target critics are evaluated (RLPD: 2 of 10).
        let q = match &backup.subset {
            Some(subset) => target.select(subset.clone()).q(input),
            None => self.q(target, input),
        };
        let mut v: Tensor<1> = q.min_dim(0).squeeze_dim(0);
        if self.backup_entropy {
            v = v - next.log_prob * per_row(backup.alpha.clone(), b.len());
        }
        b.reward.clone().inner() + b.mask.clone().inner() * v * self.gamma
    }

    /// One critic step towards the TD target on minibatch `b`, then the Polyak average of the
    /// targets; logs the loss and mean Q when `stats` is given. `next` gives a' ~ π(·|s'), asked
    /// for only after the critic's own forward pass (the split update computes it on the other
    /// thread meanwhile). With `split_rows`, the batch's halves run on the two learner threads
    /// ([`Trained::step_rows`]).
    fn critic_update(
        &self,
        critic: &mut Trained<Critic>,
        target: &mut Critic,
        (backup, next): (&Backup, impl Fn() -> ActionSample + Sync),
        b: &Batch,
        stats: Option<&mut UpdateStats>,
        split_rows: bool,
    ) {
        let (bs, y) = (b.len(), std::sync::OnceLock::new());
        let target_now = &*target;
        let part = |net: &Critic, rows: std::ops::Range<usize>| {
            let part = b.rows(rows.start, rows.len());
            let q = self.q(net, self.critic_input(&part.obs, &part.priv_obs, part.action.clone()));
            let y: &Tensor<1> = y.get_or_init(|| self.td_target(target_now, next(), backup, b));
            let loss = self.summed(ensemble_mse(q.clone(), y.clone().narrow(0, rows.start, rows.len()).autodiff()));
            (loss.clone(), [loss.inner(), q.inner().mean()])
        };
        let [loss, q_mean] = critic.step_rows(split_rows, bs, part);
        if let Some(stats) = stats {
            stats.push(("critic_loss", loss));
            stats.push(("q_mean", q_mean));
        }
        target.polyak(critic.net(), self.tau);
    }

    /// One actor step and (unless α is fixed) one temperature step on minibatch `b`, scoring the
    /// actor's actions (reparameterised with `noise`) with `critic`, a copy without gradients.
    fn actor_update(
        &self,
        actor: &mut Trained<GaussianActor>,
        temperature: &mut Trained<Temperature>,
        target_entropy: f64,
        critic: &Critic,
        b: &Batch,
        noise: Tensor<2>,
    ) -> UpdateStats {
        let mut stats = UpdateStats::new();
        let obs = b.obs.clone().autodiff();
        let sample = actor.net().sample_with(obs.clone(), noise.autodiff());
        let q = self.q(critic, self.critic_input(&obs, &b.priv_obs.clone().autodiff(), sample.action.clone()));
        let q: Tensor<1> = match self.actor_q {
            ActorQ::Mean => q.mean_dim(0).squeeze_dim(0),
            ActorQ::Min => q.min_dim(0).squeeze_dim(0),
        };
        let alpha = per_row(temperature.net().alpha(), b.len()).autodiff();
        let q_term = if self.actor_q_normalize { q_normalized_mean(q) } else { q.mean() };
        let entropy_term = (sample.log_prob.clone() * alpha).mean();
        let mut loss = entropy_term - q_term;
        if self.actor_bc_weight > 0.0 {
            // Over the demonstration rows only (the mean over them; nothing without any).
            let dist = (sample.action.clone() - b.action.clone().autodiff()).square().sum_dim(1).sqrt();
            let demo = b.demo.clone();
            let rows = demo.clone().sum().clamp_min(1.0);
            loss = loss + ((dist.squeeze_dim::<1>(1) * demo.autodiff()).sum() / rows.autodiff()) * self.actor_bc_weight;
        }
        stats.push(("actor_loss", loss.clone().inner()));
        actor.step(self.summed(loss));
        let log_prob = sample.log_prob.inner().detach();
        stats.push(("entropy", log_prob.clone().mean().neg()));
        if self.learn_alpha {
            let log_alpha = per_row(temperature.net().log_alpha.val(), b.len());
            let alpha_loss = (log_alpha * (log_prob.add_scalar(target_entropy)).autodiff()).mean().neg();
            temperature.step(self.summed(alpha_loss));
        }
        stats.push(("alpha", temperature.net().alpha().mean()));
        stats
    }
}

/// What a TD target takes from the actor, the temperature and the random number generator,
/// drawn before an update's critic and actor halves run side by side (so that a seeded run
/// draws the same numbers in the same order whichever half finishes first).
pub struct Backup {
    /// The actor of a' ~ π(·|s') as it was before the update's actor step (a copy without
    /// autodiff), and the standard normal noise of that sample, `[B, A]`: a' itself is computed
    /// inside the update's halves ([`Backup::next_action`]).
    actor: GaussianActor,
    noise: Tensor<2>,
    alpha: Tensor<1>,
    /// The target critics to take the minimum over (REDQ); `None`: all of them.
    subset: Option<Tensor<1, Int>>,
}

impl Backup {
    /// a' ~ π(·|s') and log π(a'|s') on minibatch `b`, from the drawn noise.
    pub fn next_action(&self, b: &Batch) -> ActionSample {
        self.actor.sample_with(b.next_obs.clone().inner(), self.noise.clone())
    }
}

impl AlgoConfig for SacConfig {
    fn validate(&self) -> Result<(), String> {
        let bad = |key: &str, why: &str| Err(format!("{key}: {why}"));
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return bad("tau", "must be in [0, 1]");
        }
        if self.num_qs == 0 {
            return bad("num_qs", "must be at least 1");
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err("weight_decay: must be a non-negative number".into());
        }
        if self.num_min_qs == 0 || self.num_min_qs > self.num_qs {
            return bad("num_min_qs", "must be in 1..=num_qs");
        }
        if self.batch_size == 0 || self.utd == 0 {
            return bad(if self.utd == 0 { "utd" } else { "batch_size" }, "must be at least 1");
        }
        let widths = [("hidden", Some(&self.hidden)), ("actor_hidden", self.actor_hidden.as_ref())];
        for (key, w) in widths.into_iter().chain([("critic_hidden", self.critic_hidden.as_ref())]) {
            if w.is_some_and(|w| w.is_empty() || w.contains(&0)) {
                return bad(key, "needs at least one layer, every width ≥ 1");
            }
        }
        for (k, v) in [("actor_lr", self.actor_lr), ("critic_lr", self.critic_lr), ("alpha_lr", self.alpha_lr)] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(k, "must be a positive number");
            }
        }
        if self.init_alpha <= 0.0 {
            return bad("init_alpha", "must be positive");
        }
        if self.seeds > 1 {
            // Each of these reads the batch as one agent's (one subset, one λ, one demo mean).
            let one_agent = [
                ("num_min_qs < num_qs", self.num_min_qs < self.num_qs),
                ("actor_q_normalize", self.actor_q_normalize),
                ("actor_bc_weight > 0", self.actor_bc_weight > 0.0),
            ];
            if let Some((what, _)) = one_agent.iter().find(|(_, on)| *on) {
                return Err(format!("{what}: not supported with train.seeds > 1"));
            }
        }
        Ok(())
    }
}

/// The entropy temperature, α = exp(log α), learned as a one-parameter module.
#[derive(Module, Debug)]
pub struct Temperature {
    pub log_alpha: Param<Tensor<1>>,
}

impl Temperature {
    /// One α per agent (`seeds` of them), each starting at `init`.
    pub fn new(init: f64, seeds: usize, device: &Device) -> Self {
        Self { log_alpha: Param::from_tensor(Tensor::full([seeds], init.ln(), device)) }
    }
    /// α as a constant on the plain device.
    pub fn alpha(&self) -> Tensor<1> {
        self.log_alpha.val().inner().exp()
    }
}

/// Each agent's value of `per_agent` `[K]` on each of its rows of a batch of `rows` (agent-major);
/// one agent's broadcasts as it is.
fn per_row(per_agent: Tensor<1>, rows: usize) -> Tensor<1> {
    let k = per_agent.dims()[0];
    if k == 1 {
        return per_agent;
    }
    per_agent.reshape([k, 1]).expand([k, rows / k]).reshape([rows])
}

/// The networks of a SAC-family learner and the steps they share (CQL and Cal-QL build on it).
pub struct Sac {
    pub cfg: SacConfig,
    pub actor: Trained<GaussianActor>,
    pub critic: Trained<Critic>,
    /// Target critics, on the plain device.
    pub target: Critic,
    pub temperature: Trained<Temperature>,
    pub target_entropy: f64,
    /// Run an update's last critic step and its actor step on two threads (set on the CPU
    /// backend; a GPU queues both on one stream anyway).
    pub split: bool,
    /// Updates so far (the critic warm-up's position; checkpointed).
    pub updates: u64,
}

/// The checkpoint file of the update count.
const PROGRESS: &str = "sac_updates.json";

impl Sac {
    /// `device` must be an autodiff device.
    pub fn new(mut cfg: SacConfig, obs_dim: usize, priv_dim: usize, action_dim: usize, device: &Device) -> Self {
        cfg.seeds = cfg.seeds.max(1);
        let critic_in = obs_dim + if cfg.privileged_critic { priv_dim } else { 0 } + action_dim;
        let critic_hidden = cfg.critic_hidden.as_ref().unwrap_or(&cfg.hidden);
        let k = cfg.seeds;
        let critic = Critic::new(k * cfg.num_qs, critic_in, critic_hidden, cfg.critic_layer_norm, device);
        let target = critic.valid();
        let actor_hidden = cfg.actor_hidden.as_ref().unwrap_or(&cfg.hidden);
        let actor = GaussianActor::seeds(k, obs_dim, action_dim, actor_hidden, device);
        let target_entropy = cfg.target_entropy.unwrap_or(-(action_dim as f64));
        Self {
            actor: Trained::with_decay(actor, cfg.actor_lr, cfg.weight_decay),
            critic: Trained::with_decay(critic, cfg.critic_lr, cfg.weight_decay),
            target,
            temperature: Trained::new(Temperature::new(cfg.init_alpha, k, device), cfg.alpha_lr),
            target_entropy,
            split: crate::agent::split_halves(device),
            updates: 0,
            cfg,
        }
    }

    /// The draws of a TD target on minibatch `b`; `actor` is the current actor without autodiff
    /// (`valid()`), made once per update: critic steps do not change it.
    pub fn backup(&self, actor: &GaussianActor, b: &Batch) -> Backup {
        self.backup_with(actor, b, None)
    }

    /// [`Sac::backup`] with a' ~ π(·|s')'s noise given (drawn here when `None`).
    fn backup_with(&self, actor: &GaussianActor, b: &Batch, noise: Option<Tensor<2>>) -> Backup {
        let noise = noise.unwrap_or_else(|| actor.noise(b.len()));
        let (e, k) = (self.cfg.num_qs, self.cfg.num_min_qs);
        let subset = (k < e).then(|| {
            let device = noise.device();
            Tensor::<1>::random([e], Distribution::Default, &device).argsort(0).narrow(0, 0, k)
        });
        Backup { actor: actor.clone(), noise, alpha: self.temperature.net().alpha(), subset }
    }

    /// The TD target `r + γ·m·(min_{j∈S} Q̄_j(s', a') − α·log π(a'|s'))`, `[B]`, a constant on the
    /// plain device (S: a random subset of `num_min_qs` target critics).
    pub fn td_target(&self, actor: &GaussianActor, b: &Batch) -> Tensor<1> {
        let backup = self.backup(actor, b);
        self.cfg.td_target(&self.target, backup.next_action(b), &backup, b)
    }

    /// One actor step and one temperature step on minibatch `b`, against the current critic.
    pub fn actor_step(&mut self, b: &Batch, stats: &mut UpdateStats) {
        let noise = self.actor.net().noise(b.len());
        let critic = self.critic.net().clone().no_grad();
        let entropy = self.target_entropy;
        stats.extend(self.cfg.actor_update(&mut self.actor, &mut self.temperature, entropy, &critic, b, noise));
    }

    pub fn save(&self, dir: &Path) -> Result<(), LearnError> {
        self.actor.save(dir, "actor")?;
        self.critic.save(dir, "critic")?;
        self.temperature.save(dir, "temperature")?;
        crate::agent::save_count(dir, PROGRESS, self.updates)?;
        crate::agent::save_module(&self.target, &dir.join("target.bpk"))
    }

    /// With several agents: every number an update draws, drawn agent by agent, each agent's in
    /// the order its run alone draws them (a' noise for each minibatch, then the actor's), and
    /// laid out agent-major per minibatch; `None` for one agent, whose update draws in place.
    /// Agent k of a batched learner given agent k's stretch of the stream draws what its run
    /// alone would (the test of the batched update relies on it).
    fn agent_major_noise(&self, actor_trains: bool) -> Option<(Vec<Tensor<2>>, Option<Tensor<2>>)> {
        let (k, b, utd) = (self.cfg.seeds, self.cfg.batch_size, self.cfg.utd);
        if k == 1 {
            return None;
        }
        let actor = self.actor.net();
        let mut backups = vec![Vec::with_capacity(k); utd];
        let mut actors = Vec::with_capacity(k);
        for _ in 0..k {
            for slice in backups.iter_mut() {
                slice.push(actor.noise(b));
            }
            if actor_trains {
                actors.push(actor.noise(b));
            }
        }
        let actor_noise = actor_trains.then(|| Tensor::cat(actors, 0));
        Some((backups.into_iter().map(|s| Tensor::cat(s, 0)).collect(), actor_noise))
    }

    /// Starts from an earlier run's networks (`train.init_from`), with fresh optimizer states: a
    /// SAC-family run's (sac, rlpd, cql, calql) actor, critics, targets and α; or a BC run's
    /// policy as the actor's mean (its mode is then that policy's action; the critics start
    /// untrained, for `critic_warmup_updates` to fit first, as RaoRFT's rounds after SFT do).
    pub fn start_from_run(&mut self, from: &crate::algo::LearnerConfig, ck: &Path) -> Result<(), LearnError> {
        use crate::algo::LearnerConfig as L;
        let bad = |what: &str, theirs: String, ours: String| {
            Err(LearnError::Config(format!("train.init_from: its {what} is {theirs}, this run's {ours}")))
        };
        let actor_hidden = |c: &SacConfig| c.actor_hidden.clone().unwrap_or_else(|| c.hidden.clone());
        let critic_hidden = |c: &SacConfig| c.critic_hidden.clone().unwrap_or_else(|| c.hidden.clone());
        let from_sac = match from {
            L::Sac(c) => c,
            L::Cql(c) => &c.sac,
            L::Bc(b) => {
                let policy = crate::bc::load_policy(b, self.actor.net().mean_shaped(), ck)?;
                let actor = self.actor.net().with_mean_of(&policy);
                self.actor = Trained::with_decay(actor, self.cfg.actor_lr, self.cfg.weight_decay);
                return Ok(());
            }
            _ => {
                return Err(LearnError::Config(
                    "train.init_from: the SAC family starts from a sac, rlpd, cql, calql, bc or fbc run".into(),
                ))
            }
        };
        let c = &self.cfg;
        let shapes = [
            ("actor's hidden layers", format!("{:?}", actor_hidden(from_sac)), format!("{:?}", actor_hidden(c))),
            ("critics' hidden layers", format!("{:?}", critic_hidden(from_sac)), format!("{:?}", critic_hidden(c))),
            ("num_qs", from_sac.num_qs.to_string(), c.num_qs.to_string()),
            ("critic_layer_norm", from_sac.critic_layer_norm.to_string(), c.critic_layer_norm.to_string()),
            ("privileged_critic", from_sac.privileged_critic.to_string(), c.privileged_critic.to_string()),
        ];
        if let Some((what, theirs, ours)) = shapes.into_iter().find(|(_, a, b)| a != b) {
            return bad(what, theirs, ours);
        }
        self.actor.load_net(ck, "actor")?;
        self.critic.load_net(ck, "critic")?;
        self.temperature.load_net(ck, "temperature")?;
        self.target = crate::agent::load_module(self.target.clone(), &ck.join("target.bpk"))?;
        Ok(())
    }

    /// Rows of one minibatch: `batch_size` for each agent.
    pub fn rows(&self) -> usize {
        self.cfg.batch_size * self.cfg.seeds
    }

    /// Counts the update that starts; returns whether the actor trains in it (the critic
    /// warm-up is over).
    pub fn begin_update(&mut self) -> bool {
        self.updates += 1;
        self.updates > self.cfg.critic_warmup_updates
    }

    pub fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        self.actor.load(dir, "actor")?;
        self.critic.load(dir, "critic")?;
        self.temperature.load(dir, "temperature")?;
        self.target = crate::agent::load_module(self.target.clone(), &dir.join("target.bpk"))?;
        self.updates = crate::agent::load_count(dir, PROGRESS, self.cfg.critic_warmup_updates > 0)?;
        Ok(())
    }

    /// `utd` critic steps, each on its own minibatch, and one actor and temperature step on the
    /// last minibatch (RLPD's `update`; with utd = 1 the SAC update). The last critic step and the
    /// actor step run side by side, on two threads on the CPU backend: the actor scores its
    /// actions with the critic as it was before that step (one critic step older than in SB3's
    /// sequential order; SAC on pendulum scores the same, and the update takes 0.6x the time).
    pub fn update_sac(&mut self, batch: &Batch) -> UpdateStats {
        let (bs, utd) = (self.rows(), self.cfg.utd);
        let actor = self.actor.net().valid();
        let actor_trains = self.begin_update();
        let (backup_noise, actor_noise) = match self.agent_major_noise(actor_trains) {
            Some((backups, actor)) => (backups.into_iter().map(Some).collect(), actor),
            None => (vec![None; utd], None),
        };
        let mut backup_noise = backup_noise.into_iter();
        let mut warmup_stats = UpdateStats::new();
        // In the critic warm-up the last minibatch is a critic step of its own too (logged).
        let critic_alone = if actor_trains { utd - 1 } else { utd };
        for k in 0..critic_alone {
            let b = batch.rows(k * bs, bs);
            let backup = self.backup_with(&actor, &b, backup_noise.next().flatten());
            let next = || backup.next_action(&b);
            let stats = (!actor_trains && k + 1 == utd).then_some(&mut warmup_stats);
            // Halves of the rows would cut an agent's rows apart.
            let split_rows = self.split && self.cfg.seeds == 1;
            self.cfg.critic_update(&mut self.critic, &mut self.target, (&backup, next), &b, stats, split_rows);
        }
        if !actor_trains {
            return warmup_stats;
        }
        let b = batch.rows((utd - 1) * bs, bs);
        let backup = self.backup_with(&actor, &b, backup_noise.next().flatten());
        let noise = actor_noise.unwrap_or_else(|| self.actor.net().noise(bs));
        let scorer = self.critic.net().clone().no_grad();
        let Sac { cfg, actor, critic, target, temperature, target_entropy, split, .. } = self;
        let (mut critic_stats, mut actor_stats) = (UpdateStats::new(), UpdateStats::new());
        // The actor half computes a' first and hands it over while the critic half runs its own
        // forward pass: the critic half is the longer one.
        let next_action = std::sync::OnceLock::<ActionSample>::new();
        side_by_side(
            *split,
            || {
                let next = || next_action.wait().clone();
                cfg.critic_update(critic, target, (&backup, next), &b, Some(&mut critic_stats), false)
            },
            || {
                // The cell is fresh, so this set always succeeds.
                let _ = next_action.set(backup.next_action(&b));
                actor_stats = cfg.actor_update(actor, temperature, *target_entropy, &scorer, &b, noise)
            },
        );
        critic_stats.extend(actor_stats);
        critic_stats
    }
}

impl Agent for Sac {
    fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2> {
        self.actor.net().act(obs, deterministic)
    }
    fn update(&mut self, batch: &Batch) -> UpdateStats {
        self.update_sac(batch)
    }
    fn batch_size(&self) -> usize {
        self.rows()
    }
    fn minibatches(&self) -> usize {
        self.cfg.utd
    }
    fn save(&self, dir: &Path) -> Result<(), LearnError> {
        Sac::save(self, dir)
    }
    fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        Sac::load(self, dir)
    }
    fn start_from(&mut self, from: &crate::algo::LearnerConfig, checkpoint: &Path) -> Result<(), LearnError> {
        self.start_from_run(from, checkpoint)
    }
}
