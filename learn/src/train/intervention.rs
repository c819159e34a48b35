//! Simulated interventions during online training ([CopRL]'s CopRL, [HIL-SERL]): a simulated
//! operator watches every env and takes over when the policy's action departs from what the
//! expert would do by more than a threshold, or when the task's stage has not advanced for
//! `stall_steps` steps, keeps control for `hold_steps` steps, then hands back. Its commands can pass through a diffusion run's copilot first. The steps it controls
//! are stored twice, as HIL-SERL stores them: with the agent's own transitions, and with the
//! demonstrations, flagged, so that the actor's BC term (`actor_bc_weight`) clones them.
//!
//! The operator reads each env's state, so on the GPU backend an intervening run reads the
//! states back every step (the CPU backend holds them in memory); the takeover decision and the
//! mixing stay on the device, and only the mask of the envs it controls comes back, to store
//! their rows with the demonstrations.

use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use wgrl_data::{Operator, OperatorSpec};
use wgrl_engine::{Backend, BatchEnv};

use super::evaluation::{ActionScale, CheckpointPolicy};
use super::stages::StageWatch;
use crate::agent::LearnError;

/// `[train.intervention]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterventionConfig {
    /// The simulated operator: `expert:noise=N,axes=A,delay=D` (`wgrl_data::OperatorSpec`).
    pub operator: String,
    /// The operator takes over when the RMS per axis of the policy's action minus the expert's
    /// (in `[-1, 1]` action units) exceeds this.
    pub threshold: f64,
    /// Steps the operator keeps control once it has taken over.
    pub hold_steps: u32,
    /// The operator also takes over when the task's stage (the privileged observation `stage`)
    /// has not risen above its best of the episode for this many steps; unset: never.
    #[serde(default)]
    pub stall_steps: Option<u32>,
    /// A diffusion run whose copilot refines the operator's commands (CopRL); unset: the
    /// operator's own commands (HIL-SERL).
    #[serde(default)]
    pub copilot: Option<std::path::PathBuf>,
    /// The copilot's switching step.
    #[serde(default)]
    pub k_sw: usize,
}

impl InterventionConfig {
    pub fn validate(&self) -> Result<(), String> {
        self.operator.parse::<OperatorSpec>().map_err(|e| e.to_string())?;
        if !(self.threshold >= 0.0 && self.threshold.is_finite()) {
            return Err(format!("threshold: must be a non-negative number (got {})", self.threshold));
        }
        if self.hold_steps == 0 {
            return Err("hold_steps: must be at least 1".into());
        }
        if self.stall_steps == Some(0) {
            return Err("stall_steps: must be at least 1 (leave it out for no stall trigger)".into());
        }
        if self.copilot.is_none() && self.k_sw != 0 {
            return Err("k_sw: is the copilot's; give copilot = \"RUN_DIR\" too".into());
        }
        Ok(())
    }
}

/// An online run's interventions: the operator, the copilot, and each env's remaining control.
pub struct Interventions {
    cfg: InterventionConfig,
    operator: Operator,
    copilot: Option<CheckpointPolicy>,
    /// Steps of control each env's operator has left, `[rows]`, on the learner's plain device.
    remaining: Tensor<1>,
    step: u32,
    /// Operator-controlled env steps since the last [`Interventions::take_stats`] (device).
    taken: Tensor<1>,
    /// With `stall_steps`: each env's progress through the task's stages.
    stall: Option<StageWatch>,
    env_steps: u64,
}

impl Interventions {
    /// For `rows` envs, with the learner's plain `device`.
    pub fn new(
        cfg: &InterventionConfig,
        env: &wgrl_engine::EnvSpec,
        rows: usize,
        backend: Backend,
        seed: u32,
        device: &Device,
    ) -> Result<Self, LearnError> {
        let spec: OperatorSpec = cfg.operator.parse()?;
        let copilot = match &cfg.copilot {
            Some(dir) => {
                let p = CheckpointPolicy::load(dir, backend, seed)?;
                if !p.is_diffusion() {
                    return Err(LearnError::Config(format!(
                        "train.intervention.copilot: {} is a {} run; the copilot is a diffusion run's",
                        dir.display(),
                        p.algo
                    )));
                }
                Some(p)
            }
            None => None,
        };
        let stall = match cfg.stall_steps {
            Some(_) => Some(StageWatch::new(env, rows, device).ok_or_else(|| {
                LearnError::Config(format!(
                    "train.intervention.stall_steps: {} has no privileged observation 'stage'",
                    env.name
                ))
            })?),
            None => None,
        };
        Ok(Self {
            cfg: cfg.clone(),
            operator: Operator::new(spec),
            copilot,
            remaining: Tensor::zeros([rows], device),
            step: 0,
            taken: Tensor::zeros([1], device),
            stall,
            env_steps: 0,
        })
    }

    /// The actions to execute (`[rows, A]` in `[-1, 1]`) given the policy's and the envs'
    /// privileged observations, and the mask `[rows]` of the envs the operator controls.
    pub(crate) fn mix(
        &mut self,
        env: &mut dyn BatchEnv,
        policy: Tensor<2>,
        priv_obs: &Tensor<2>,
        scale: &ActionScale,
    ) -> Result<(Tensor<2>, Tensor<1>), LearnError> {
        let device = policy.device();
        let [rows, ad] = policy.dims();
        self.step += 1;
        let upload = |v: Vec<f32>| scale.unapply(Tensor::<2>::from_data(TensorData::new(v, [rows, ad]), &device));
        let expert = upload(env.expert_actions(0.0, self.step)?);
        let mut command = self.operator.act(env)?;
        if let Some(c) = &self.copilot {
            command = c.copilot(&env.outputs()?.obs, &command, rows, self.cfg.k_sw)?;
        }
        let command = upload(command);
        let departure: Tensor<1> = (policy.clone() - expert).square().mean_dim(1).squeeze_dim(1);
        let idle = self.remaining.clone().lower_equal_elem(0.0).float();
        let mut trigger = departure.greater_elem(self.cfg.threshold.powi(2)).float();
        if let (Some(watch), Some(k)) = (self.stall.as_mut(), self.cfg.stall_steps) {
            let stalled = watch.observe(priv_obs).greater_equal_elem(k as f64).float();
            trigger = (trigger + stalled).clamp_max(1.0);
        }
        let starts = trigger * idle;
        if let Some(watch) = self.stall.as_mut() {
            // A takeover restarts the count: the stage has `stall_steps` more after it.
            watch.restart(starts.clone());
        }
        let remaining = self.remaining.clone() + starts.mul_scalar(self.cfg.hold_steps as f64);
        let mask = remaining.clone().greater_elem(0.0).float();
        self.remaining = (remaining - 1.0).clamp_min(0.0);
        self.taken = self.taken.clone() + mask.clone().sum();
        self.env_steps += rows as u64;
        let m = mask.clone().unsqueeze_dim::<2>(1);
        Ok((command * m.clone() + policy * (m.neg() + 1.0), mask))
    }

    /// Ends the control of envs whose episode ended (`done` `[rows]`, 1 where it did).
    pub fn episodes_ended(&mut self, done: &Tensor<1>) {
        let running = done.clone().neg() + 1.0;
        self.remaining = self.remaining.clone() * running.clone();
        if let Some(watch) = self.stall.as_mut() {
            watch.episodes_ended(done.clone());
        }
    }

    /// `intervention_steps` and `intervention_fraction` since the last call (one readback).
    pub fn take_stats(&mut self) -> Vec<(&'static str, f64)> {
        let taken = self.taken.clone().into_scalar::<f32>() as f64;
        let fraction = taken / self.env_steps.max(1) as f64;
        self.taken = Tensor::zeros([1], &self.taken.device());
        self.env_steps = 0;
        vec![("intervention_steps", taken), ("intervention_fraction", fraction)]
    }
}
