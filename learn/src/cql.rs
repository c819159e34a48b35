//! CQL (Kumar et al. 2020), CQL(H) with importance sampling, on the SAC networks; and Cal-QL
//! (Nakamoto et al. 2023): the same with the policy-action Q values inside the logsumexp bounded
//! below by the data's Monte-Carlo return-to-go. [CQL], [Cal-QL].
//!
//! Per critic j: `α_cql·mean_B(logsumexp_k[Q_j(s,a_k) − log p(a_k)] − Q_j(s,a_data))` over
//! `n_actions` uniform actions, actions of π(·|s) and of π(·|s′) (all evaluated at s, as the
//! official code does), added to the TD loss (no entropy in the backup by default). With
//! `target_gap` set, α_cql is a Lagrange multiplier that holds the gap at that value.

use std::path::Path;

use burn::module::{Module, Param};
use burn::tensor::{Device, Distribution, Tensor};
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, LearnError, Trained, UpdateStats};
use crate::algo::AlgoConfig;
use crate::losses::{calql_bound, cql_logsumexp, dr3, ensemble_mse};
use crate::nets::{Critic, GaussianActor};
use crate::replay::Batch;
use crate::sac::{Sac, SacConfig};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CqlConfig {
    #[serde(flatten)]
    pub sac: SacConfig,
    /// Weight of the conservative term (its start value under Lagrange).
    pub cql_alpha: f64,
    /// Actions drawn per proposal (uniform, π(·|s), π(·|s′)).
    pub n_actions: usize,
    /// Lagrange: hold the gap at this value by learning α_cql (None: fixed weight).
    pub target_gap: Option<f64>,
    pub lagrange_lr: f64,
    /// Cal-QL's bound on the policy-action Q values (the data's MC return-to-go).
    pub calql: bool,
    /// Weight of DR3's regularizer (the critics' feature dot product of (s, a) and (s′, a′),
    /// [`crate::losses::dr3`]); [LiReN] uses 1e-3. 0 is off.
    pub dr3: f64,
}

impl Default for CqlConfig {
    fn default() -> Self {
        Self {
            // CORL / official CQL: 3e-5–1e-4 actor lr, no entropy in the backup.
            sac: SacConfig { actor_lr: 1e-4, backup_entropy: false, ..SacConfig::default() },
            cql_alpha: 5.0,
            n_actions: 10,
            target_gap: None,
            lagrange_lr: 3e-4,
            calql: false,
            dr3: 0.0,
        }
    }
}

impl CqlConfig {
    /// Cal-QL's defaults: CQL with the bound on (d3rlpy / CORL: conservative weight 5).
    pub fn calql() -> Self {
        Self { calql: true, ..Self::default() }
    }

    /// The conservative gap per critic, `[E]`: mean over states of the logsumexp term minus the
    /// data Q. Returns it with the data Q values `[E, B]` (one batched critic pass for all) and the
    /// rate at which Cal-QL's bound lifted a policy action's Q.
    pub fn conservative_gap(
        &self,
        critic: &Critic,
        actor: &GaussianActor,
        b: &Batch,
        draws: &Proposals,
    ) -> (Tensor<1>, Tensor<2>, Tensor<1>) {
        let (bs, k) = (b.len(), self.n_actions);
        let ad = b.action.dims()[1];
        let device = b.obs.device();
        let repeat = |x: &Tensor<2>| {
            let d = x.dims()[1];
            x.clone().unsqueeze_dim::<3>(1).expand([bs, k, d]).reshape([bs * k, d])
        };
        let (obs_k, priv_k) = (repeat(&b.obs), repeat(&b.priv_obs));
        // π(·|s) and π(·|s′) once per state; their k samples share each state's distribution.
        let at_s = actor.sample_repeated_with(b.obs.clone(), k, draws.noise_s.clone());
        let at_next = actor.sample_repeated_with(b.next_obs.clone(), k, draws.noise_next.clone());
        let actions = Tensor::cat(vec![b.action.clone(), draws.uniform.clone(), at_s.action, at_next.action], 0);
        let obs_all = Tensor::cat(vec![b.obs.clone(), obs_k.clone(), obs_k.clone(), obs_k], 0);
        let priv_all = Tensor::cat(vec![b.priv_obs.clone(), priv_k.clone(), priv_k.clone(), priv_k], 0);
        let q = critic.q(self.sac.critic_input(&obs_all, &priv_all, actions));
        let e = q.dims()[0];
        let q_data = q.clone().narrow(1, 0, bs);
        let proposals = |i: usize| q.clone().narrow(1, bs + i * bs * k, bs * k).reshape([e, bs, k]);
        let (q_unif, mut q_s, mut q_next) = (proposals(0), proposals(1), proposals(2));
        let mut bound_rate = Tensor::<1>::zeros([1], &device);
        if self.calql {
            let mc = b.mc_return.clone();
            bound_rate = q_s.clone().inner().lower(mc.clone().reshape([1, bs, 1]).expand([e, bs, k])).float().mean();
            q_s = calql_bound(q_s, mc.clone());
            q_next = calql_bound(q_next, mc);
        }
        let log_unif = Tensor::<2>::full([bs, k], ad as f64 * 0.5f64.ln(), &device);
        let densities =
            Tensor::cat(vec![log_unif, at_s.log_prob.reshape([bs, k]), at_next.log_prob.reshape([bs, k])], 1);
        let lse = cql_logsumexp(Tensor::cat(vec![q_unif, q_s, q_next], 2), densities);
        let gap: Tensor<1> = (lse - q_data.clone()).mean_dim(1).squeeze_dim(1);
        (gap, q_data, bound_rate)
    }
}

impl AlgoConfig for CqlConfig {
    fn validate(&self) -> Result<(), String> {
        self.sac.validate()?;
        if self.n_actions == 0 {
            return Err("n_actions: must be at least 1".into());
        }
        if self.cql_alpha.is_nan() || self.cql_alpha < 0.0 {
            return Err("cql_alpha: must be non-negative".into());
        }
        if !(self.dr3 >= 0.0 && self.dr3.is_finite()) {
            return Err("dr3: must be a non-negative number".into());
        }
        if self.target_gap.is_some() && self.cql_alpha <= 0.0 {
            return Err("cql_alpha: must be positive when target_gap (Lagrange) is set".into());
        }
        Ok(())
    }
}

/// The Lagrange multiplier α_cql = exp(log α_cql), clamped to [0, 1e6].
#[derive(Module, Debug)]
pub struct Multiplier {
    pub log_value: Param<Tensor<1>>,
}

pub struct Cql {
    pub cfg: CqlConfig,
    pub sac: Sac,
    multiplier: Trained<Multiplier>,
}

impl Cql {
    pub fn new(cfg: CqlConfig, obs_dim: usize, priv_dim: usize, action_dim: usize, device: &Device) -> Self {
        let sac = Sac::new(cfg.sac.clone(), obs_dim, priv_dim, action_dim, device);
        let init = Tensor::from_floats([cfg.cql_alpha.max(1e-8).ln() as f32], device);
        let multiplier = Trained::new(Multiplier { log_value: Param::from_tensor(init) }, cfg.lagrange_lr);
        Self { cfg, sac, multiplier }
    }

    /// The conservative weight α_cql now (the Lagrange multiplier's value, or the fixed weight's
    /// start value when there is none), on the plain device.
    pub fn multiplier_value(&self) -> Tensor<1> {
        self.multiplier.net().log_value.val().inner().exp()
    }

    fn critic_update(&mut self, actor: &GaussianActor, b: &Batch, stats: &mut UpdateStats, log: bool) {
        let bs = b.len();
        // Every random draw happens here, before the batch's halves run side by side.
        let backup = self.sac.backup(actor, b);
        let next = backup.next_action(b);
        let y = self.sac.cfg.td_target(&self.sac.target, next.clone(), &backup, b);
        let draws = Proposals::draw(bs * self.cfg.n_actions, b.action.dims()[1], actor);
        let weight = match self.cfg.target_gap {
            Some(_) => self.multiplier.net().log_value.val().inner().exp().clamp(0.0, 1e6),
            None => Tensor::from_floats([self.cfg.cql_alpha as f32], &y.device()),
        };
        let shift = self.cfg.target_gap.unwrap_or(0.0);
        let k = self.cfg.n_actions;
        let cfg = &self.cfg;
        let part = |critic: &Critic, rows: std::ops::Range<usize>| {
            let (b, draws) = (b.rows(rows.start, rows.len()), draws.states(rows.clone(), k));
            let (gap, q_data, bound_rate) = cfg.conservative_gap(critic, actor, &b, &draws);
            let td = ensemble_mse(q_data.clone(), y.clone().narrow(0, rows.start, rows.len()).autodiff());
            let conservative = ((gap.clone() - shift) * weight.clone().autodiff()).sum();
            // DR3 against the features' co-adaptation, at (s, a) and (s′, a′ of the backup).
            let reg = match cfg.dr3 > 0.0 {
                true => {
                    let a_next = next.action.clone().narrow(0, rows.start, rows.len()).autodiff();
                    let phi = critic.features(cfg.sac.critic_input(&b.obs, &b.priv_obs, b.action.clone()));
                    let phi_next = critic.features(cfg.sac.critic_input(&b.next_obs, &b.next_priv_obs, a_next));
                    dr3(phi, phi_next)
                }
                false => Tensor::zeros([1], &b.obs.device()),
            };
            let loss = td.clone() + conservative + reg.clone().mul_scalar(cfg.dr3);
            (loss, [td.inner(), gap.inner().mean(), q_data.inner().mean(), bound_rate, reg.inner()])
        };
        let [td, gap, q_mean, bound_rate, reg] = self.sac.critic.step_rows(self.sac.split, bs, part);
        self.sac.target.polyak(self.sac.critic.net(), self.sac.cfg.tau);
        if log {
            stats.push(("critic_loss", td));
            stats.push(("cql_gap", gap.clone()));
            stats.push(("cql_alpha", weight));
            stats.push(("q_mean", q_mean));
            if self.cfg.calql {
                stats.push(("calql_bound_rate", bound_rate));
            }
            if self.cfg.dr3 > 0.0 {
                stats.push(("dr3", reg));
            }
        }
        if self.cfg.target_gap.is_some() {
            // Maximise α·(gap − target) over α ≥ 0: minimise its negative (the gap averaged over
            // the critics).
            let gap_const = gap.sub_scalar(shift).autodiff();
            let alpha = self.multiplier.net().log_value.val().exp();
            self.multiplier.step((alpha * gap_const).neg().sum());
        }
    }
}

/// The random draws of CQL's action proposals for one minibatch, `[B·k, A]` each, state-major:
/// uniform actions and the standard normal noise of the samples of π(·|s) and π(·|s′).
pub struct Proposals {
    uniform: Tensor<2>,
    noise_s: Tensor<2>,
    noise_next: Tensor<2>,
}

impl Proposals {
    fn draw(rows: usize, action_dim: usize, actor: &GaussianActor) -> Self {
        let device = actor.net.layers[0].weight.val().inner().device();
        Self {
            uniform: Tensor::random([rows, action_dim], Distribution::Uniform(-1.0, 1.0), &device),
            noise_s: actor.noise(rows),
            noise_next: actor.noise(rows),
        }
    }

    /// The draws of the states `states` (`k` rows each).
    fn states(&self, states: std::ops::Range<usize>, k: usize) -> Self {
        let rows = |t: &Tensor<2>| t.clone().narrow(0, states.start * k, states.len() * k);
        Self { uniform: rows(&self.uniform), noise_s: rows(&self.noise_s), noise_next: rows(&self.noise_next) }
    }
}

impl Agent for Cql {
    fn act(&self, obs: Tensor<2>, deterministic: bool) -> Tensor<2> {
        self.sac.act(obs, deterministic)
    }
    fn update(&mut self, batch: &Batch) -> UpdateStats {
        let bs = self.cfg.sac.batch_size;
        let mut stats = UpdateStats::new();
        let utd = self.cfg.sac.utd;
        let actor = self.sac.actor.net().valid();
        let actor_trains = self.sac.begin_update();
        for k in 0..utd {
            self.critic_update(&actor, &batch.rows(k * bs, bs), &mut stats, k + 1 == utd);
        }
        if actor_trains {
            self.sac.actor_step(&batch.rows((utd - 1) * bs, bs), &mut stats);
        }
        stats
    }
    fn batch_size(&self) -> usize {
        self.cfg.sac.batch_size
    }
    fn minibatches(&self) -> usize {
        self.cfg.sac.utd
    }
    fn save(&self, dir: &Path) -> Result<(), LearnError> {
        self.sac.save(dir)?;
        self.multiplier.save(dir, "cql_multiplier")
    }
    fn load(&mut self, dir: &Path) -> Result<(), LearnError> {
        self.sac.load(dir)?;
        self.multiplier.load(dir, "cql_multiplier")
    }
    fn start_from(&mut self, from: &crate::algo::LearnerConfig, checkpoint: &Path) -> Result<(), LearnError> {
        // CQL's multiplier α′ starts afresh.
        self.sac.start_from_run(from, checkpoint)
    }
}
