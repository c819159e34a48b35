//! `--policy expert|random|zero|checkpoint:DIR` for the commands that run whole episodes
//! (`collect`, `render`): a runtime policy next to the simulation, or a trained run's policy.

use anyhow::{bail, Context, Result};
use wgrl_engine::{Backend, Policy};
use wgrl_learn::dataset::Actor;
use wgrl_learn::train::CheckpointPolicy;

pub enum PolicyArg {
    Runtime(Policy),
    Checkpoint(Box<CheckpointPolicy>),
}

impl PolicyArg {
    /// `noise` applies to the expert; a checkpoint must come from a run on `env`.
    pub fn parse(text: &str, noise: f32, env: &str, backend: Backend, seed: u32) -> Result<Self> {
        if let Some(dir) = text.strip_prefix("checkpoint:") {
            let p = CheckpointPolicy::load(std::path::Path::new(dir), backend, seed)
                .with_context(|| format!("--policy {text}"))?;
            if p.env != env {
                bail!("--policy {text}: the run trained on {}, not {env}", p.env);
            }
            return Ok(Self::Checkpoint(Box::new(p)));
        }
        let mut policy: Policy = text.parse()?;
        if let Policy::Expert { noise: n } = &mut policy {
            *n = noise;
        }
        Ok(Self::Runtime(policy))
    }

    /// Runs `f` with the actor of this policy for a batch of `n` envs.
    pub fn with<R>(&self, n: usize, f: impl FnOnce(Actor<'_>) -> R) -> R {
        match self {
            Self::Runtime(p) => f(Actor::Runtime(*p)),
            Self::Checkpoint(p) => {
                let act = |obs: &[f32]| p.act(obs, n);
                f(Actor::Host(&act))
            }
        }
    }
}
