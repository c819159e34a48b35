//! `--policy expert|random|zero|checkpoint:DIR|copilot:DIR` for the commands that run whole
//! episodes (`collect`, `render`): a runtime policy next to the simulation, a trained run's
//! policy, or a simulated operator assisted by a diffusion run's copilot.

use std::cell::{Cell, RefCell};

use anyhow::{bail, Context, Result};
use wgrl_data::{ActionSource, Operator, OperatorSpec};
use wgrl_engine::{Backend, BatchEnv, Policy};
use wgrl_learn::train::CheckpointPolicy;

/// The copilot's settings (`--policy copilot:DIR`).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct CopilotArgs {
    /// The simulated operator the copilot assists: expert:noise=N,axes=A,delay=D (noise in half
    /// action ranges, axes moved per step, 0 = all; reaction delay in steps).
    #[arg(long)]
    pub operator: Option<String>,
    /// The copilot's switching step k_sw: the operator's action is diffused forward to it, then
    /// denoised (0 passes the operator through; the policy's K forgets it).
    #[arg(long)]
    pub k_sw: Option<usize>,
}

pub enum PolicyArg {
    Runtime(Policy),
    /// A trained run's deterministic policy, with Gaussian action `noise` added.
    Checkpoint {
        policy: Box<CheckpointPolicy>,
        noise: f32,
        seed: u32,
    },
    /// A simulated operator's commands through a diffusion run's copilot at `k_sw`, with the
    /// running sum of ‖a_h − a_s‖² (in `[-1, 1]` action units) over the steps taken.
    Copilot {
        policy: Box<CheckpointPolicy>,
        operator: RefCell<Operator>,
        k_sw: usize,
        departure: Cell<(f64, u64)>,
    },
}

impl PolicyArg {
    /// `noise` applies to the expert and to checkpoints (random and zero take none); a
    /// checkpoint must come from a run on `env`.
    pub fn parse(
        text: &str,
        noise: f32,
        copilot: &CopilotArgs,
        env: &str,
        backend: Backend,
        seed: u32,
    ) -> Result<Self> {
        if let Some(dir) = text.strip_prefix("copilot:") {
            let (Some(operator), Some(k_sw)) = (&copilot.operator, copilot.k_sw) else {
                bail!("--policy {text}: the copilot needs --operator SPEC and --k-sw K");
            };
            let operator: OperatorSpec = operator.parse().context("--operator")?;
            if noise != 0.0 {
                bail!("--noise {noise}: the copilot's noise is its operator's (--operator expert:noise=N)");
            }
            let p = CheckpointPolicy::load(std::path::Path::new(dir), backend, seed)
                .with_context(|| format!("--policy {text}"))?;
            if wgrl_envs::parse_name(&p.env)?.0 != wgrl_envs::parse_name(env)?.0 {
                bail!("--policy {text}: the run trained on {}, not {env}", p.env);
            }
            if !p.is_diffusion() {
                bail!("--policy {text}: the copilot needs a diffusion run (--algo diffusion), not a {} run", p.algo);
            }
            let operator = RefCell::new(Operator::new(operator));
            return Ok(Self::Copilot { policy: Box::new(p), operator, k_sw, departure: Cell::new((0.0, 0)) });
        }
        if copilot.operator.is_some() || copilot.k_sw.is_some() {
            bail!("--operator and --k-sw are the copilot's (--policy copilot:DIR), not {text}'s");
        }
        if let Some(dir) = text.strip_prefix("checkpoint:") {
            let p = CheckpointPolicy::load(std::path::Path::new(dir), backend, seed)
                .with_context(|| format!("--policy {text}"))?;
            if p.env != env {
                bail!("--policy {text}: the run trained on {}, not {env}", p.env);
            }
            return Ok(Self::Checkpoint { policy: Box::new(p), noise, seed });
        }
        let mut policy: Policy = text.parse()?;
        match &mut policy {
            Policy::Expert { noise: n } => *n = noise,
            _ if noise != 0.0 => bail!("--noise {noise}: the {text} policy takes no noise"),
            _ => {}
        }
        Ok(Self::Runtime(policy))
    }

    /// Runs `f` with the actor of this policy for a batch of `n` envs.
    pub fn with<R>(&self, n: usize, f: impl FnOnce(ActionSource<'_>) -> R) -> R {
        match self {
            Self::Runtime(p) => f(ActionSource::Runtime(*p)),
            Self::Checkpoint { policy, noise, seed } => {
                let step = std::cell::Cell::new(0u32);
                let act = |obs: &[f32]| {
                    step.set(step.get() + 1);
                    policy.act_noisy(obs, n, *noise, *seed, step.get())
                };
                f(ActionSource::Host(&act))
            }
            Self::Copilot { policy, operator, k_sw, departure } => {
                let bounds = policy.bounds();
                let act = |env: &mut dyn BatchEnv| {
                    let command = operator.borrow_mut().act(env)?;
                    let obs = &env.outputs()?.obs;
                    let shared = policy
                        .copilot(obs, &command, n, *k_sw)
                        .map_err(|e| wgrl_engine::Error::Invalid { field: "copilot".into(), reason: e.to_string() })?;
                    let (sum, steps) = departure.get();
                    let d: f64 = command
                        .iter()
                        .zip(&shared)
                        .zip(bounds.iter().cycle())
                        .map(|((h, s), b)| (2.0 * (h - s) as f64 / (b.high - b.low) as f64).powi(2))
                        .sum();
                    departure.set((sum + d, steps + n as u64));
                    Ok(shared)
                };
                f(ActionSource::Batch(&act))
            }
        }
    }

    /// The copilot's mean ‖a_h − a_s‖² per step so far (in `[-1, 1]` action units), and the
    /// steps it is over; `None` for other policies.
    pub fn copilot_departure(&self) -> Option<(f64, u64)> {
        match self {
            Self::Copilot { departure, .. } => {
                let (sum, steps) = departure.get();
                Some((sum / steps.max(1) as f64, steps))
            }
            _ => None,
        }
    }
}
