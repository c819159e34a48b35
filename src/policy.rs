//! `--policy expert|random|zero|checkpoint:DIR` for the commands that run whole episodes
//! (`collect`, `render`): a runtime policy next to the simulation, or a trained run's policy.

use anyhow::{bail, Context, Result};
use wgrl_data::ActionSource;
use wgrl_engine::{Backend, Policy};
use wgrl_learn::train::CheckpointPolicy;

pub enum PolicyArg {
    Runtime(Policy),
    /// A trained run's deterministic policy, with Gaussian action `noise` added.
    Checkpoint {
        policy: Box<CheckpointPolicy>,
        noise: f32,
        seed: u32,
    },
}

impl PolicyArg {
    /// `noise` applies to the expert and to checkpoints (random and zero take none); a
    /// checkpoint must come from a run on `env`.
    pub fn parse(text: &str, noise: f32, env: &str, backend: Backend, seed: u32) -> Result<Self> {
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
        }
    }
}
