//! Collection: running a batch of envs under an action source until enough episodes are
//! complete, handing each to a [`Recorder`](crate::Recorder).

use crate::format::*;
use crate::foxglove::*;
use crate::record::*;
use std::sync::atomic::{AtomicBool, Ordering};
use wgrl_engine::{Backend, BatchEnv, Outputs, Policy};

/// Renders the batch's envs as they are (one PNG each), for a dataset's camera channel.
pub type FrameSource<'a> = &'a mut dyn FnMut(&mut dyn BatchEnv) -> Result<Vec<Vec<u8>>, String>;

/// What a collection did.
#[derive(Clone, Debug, PartialEq)]
pub struct CollectStats {
    pub episodes: usize,
    pub steps: u64,
    /// Env steps simulated (including those of episodes left unfinished at the end).
    pub simulated_steps: u64,
    pub interrupted: bool,
}

/// An episode being recorded.
#[derive(Default)]
pub(crate) struct Running {
    pub(crate) obs: Vec<f32>,
    pub(crate) priv_obs: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    pub(crate) rewards: Vec<f32>,
    pub(crate) success: Vec<bool>,
    pub(crate) frames: Vec<Vec<u8>>,
    pub(crate) scenes: Vec<Vec<u8>>,
    pub(crate) start_step: u64,
}

impl Running {
    /// An episode starting at `start_step` from `obs` and `priv_obs`, in `spare`'s buffers (a
    /// written episode's) when there is one, else in buffers sized for `steps` steps of
    /// `action_dim` actions: growing them step by step would copy and page-fault them in
    /// several times over, the costliest part of a collection's first episodes.
    pub(crate) fn start(
        spare: Option<Episode>,
        obs: &[f32],
        priv_obs: &[f32],
        start_step: u64,
        steps: usize,
        action_dim: usize,
    ) -> Self {
        let mut r = match spare {
            Some(e) => Running {
                obs: e.obs,
                priv_obs: e.priv_obs,
                actions: e.actions,
                rewards: e.rewards,
                success: e.success,
                frames: e.frames,
                scenes: e.scenes,
                start_step,
            },
            None => Running {
                obs: Vec::with_capacity((steps + 1) * obs.len()),
                priv_obs: Vec::with_capacity((steps + 1) * priv_obs.len()),
                actions: Vec::with_capacity(steps * action_dim),
                rewards: Vec::with_capacity(steps),
                success: Vec::with_capacity(steps),
                start_step,
                ..Running::default()
            },
        };
        for v in [&mut r.obs, &mut r.priv_obs, &mut r.actions, &mut r.rewards] {
            v.clear();
        }
        r.success.clear();
        r.frames.clear();
        r.scenes.clear();
        r.obs.extend_from_slice(obs);
        r.priv_obs.extend_from_slice(priv_obs);
        r
    }
}

/// Actions `[N, action_dim]` from the whole batch (its observations and its states).
pub type BatchActor<'a> = &'a dyn Fn(&mut dyn BatchEnv) -> Result<Vec<f32>, wgrl_engine::Error>;

/// Where a collection's actions come from.
#[derive(Clone, Copy)]
pub enum ActionSource<'a> {
    /// A runtime policy, next to the simulation.
    Runtime(Policy),
    /// A function of the batch's observations `[N, obs_dim]` giving its actions
    /// `[N, action_dim]`, e.g. a trained policy ([`crate::train::CheckpointPolicy`]).
    Host(&'a dyn Fn(&[f32]) -> Vec<f32>),
    /// A function of the whole batch (its observations and its states) giving its actions, e.g.
    /// a copilot that reads a simulated operator's commands ([`crate::Operator`]).
    Batch(BatchActor<'a>),
}

impl ActionSource<'_> {
    /// One step of `env` with this actor's actions.
    pub fn step(&self, env: &mut dyn BatchEnv) -> Result<(), wgrl_engine::Error> {
        match self {
            ActionSource::Runtime(policy) => env.step_policy(*policy, 1),
            ActionSource::Host(act) => {
                let actions = act(&env.outputs()?.obs);
                env.step(&actions)
            }
            ActionSource::Batch(act) => {
                let actions = act(env)?;
                env.step(&actions)
            }
        }
    }
}

/// Steps per readback when a runtime policy steps a GPU batch with nothing to look at between
/// steps (no scenes, no camera): one submit and one mapped copy per block instead of per step.
const GPU_BLOCK: usize = 32;

/// Runs `env` under `actor` until `episodes` episodes are complete (or `stop` is set, e.g. by
/// Ctrl-C) and hands each complete episode to `recorder`, in completion order. Each step's
/// outputs come back from the GPU in one mapped copy, or, for a runtime policy without scenes
/// or camera, [`GPU_BLOCK`] steps' outputs in one.
pub fn collect(
    env: &mut dyn BatchEnv,
    actor: ActionSource<'_>,
    mut camera: Option<FrameSource<'_>>,
    scenes: bool,
    episodes: usize,
    recorder: &mut Recorder,
    stop: &AtomicBool,
) -> Result<CollectStats, DatasetError> {
    let spec = env.spec().clone();
    let (n, od, pd) = (env.num_envs(), spec.obs_dim(), spec.priv_dim());
    let mut running: Vec<Running> = {
        let out = env.outputs()?;
        (0..n)
            .map(|i| {
                let (obs, priv_obs) = (&out.obs[i * od..(i + 1) * od], &out.priv_obs[i * pd..(i + 1) * pd]);
                Running::start(None, obs, priv_obs, 0, spec.max_episode_steps as usize, spec.action_dim())
            })
            .collect()
    };
    let mut stats = CollectStats { episodes: 0, steps: 0, simulated_steps: 0, interrupted: false };
    let block_policy = match actor {
        ActionSource::Runtime(policy) if !scenes && camera.is_none() && matches!(env.backend(), Backend::Gpu(_)) => {
            Some(policy)
        }
        _ => None,
    };
    let mut history = vec![Outputs::default(); if block_policy.is_some() { GPU_BLOCK } else { 0 }];
    // Grid spacing of the envs' scenes, from the first one's extent.
    let mut spacing = 0.0f32;
    let mut step = 0u64;
    while stats.episodes < episodes {
        if stop.load(Ordering::Relaxed) {
            stats.interrupted = true;
            break;
        }
        if let Some(policy) = block_policy {
            env.step_policy_history(policy, &mut history)?;
            for out in &history {
                step += 1;
                record_step(&mut running, out, step, episodes, &mut stats, recorder)?;
            }
            continue;
        }
        if scenes {
            let now = (step as f64 * 1e9 / spec.control_hz as f64) as u64;
            let all = env.scenes()?;
            if spacing == 0.0 {
                spacing = scene_spacing(&all[0]);
            }
            for (i, (r, sc)) in running.iter_mut().zip(&all).enumerate() {
                r.scenes.push(scene_message(sc, &format!("env{i}"), grid_offset(i, n, spacing), now));
            }
        }
        if let Some(render) = camera.as_mut() {
            for (r, png) in running.iter_mut().zip(render(env).map_err(DatasetError::Camera)?) {
                r.frames.push(png);
            }
        }
        actor.step(env)?;
        step += 1;
        record_step(&mut running, env.outputs()?, step, episodes, &mut stats, recorder)?;
    }
    Ok(stats)
}

/// Appends one step's outputs to every env's running episode and hands the episodes it ends to
/// `recorder` (up to `episodes` in all), each replaced by the env's next episode.
fn record_step(
    running: &mut [Running],
    out: &Outputs,
    step: u64,
    episodes: usize,
    stats: &mut CollectStats,
    recorder: &mut Recorder,
) -> Result<(), DatasetError> {
    let n = running.len();
    let (od, pd, ad) = (out.obs.len() / n, out.priv_obs.len() / n, out.actions.len() / n);
    stats.simulated_steps += n as u64;
    let mut done = Vec::new();
    for (i, r) in running.iter_mut().enumerate() {
        r.actions.extend_from_slice(&out.actions[i * ad..(i + 1) * ad]);
        r.rewards.push(out.reward[i]);
        r.success.push(out.success(i));
        if !out.done(i) {
            r.obs.extend_from_slice(&out.obs[i * od..(i + 1) * od]);
            r.priv_obs.extend_from_slice(&out.priv_obs[i * pd..(i + 1) * pd]);
            continue;
        }
        r.obs.extend_from_slice(&out.final_obs[i * od..(i + 1) * od]);
        r.priv_obs.extend_from_slice(&out.final_priv_obs[i * pd..(i + 1) * pd]);
        let (obs, priv_obs) = (&out.obs[i * od..(i + 1) * od], &out.priv_obs[i * pd..(i + 1) * pd]);
        // A fresh episode is sized like the one that just ended.
        let next = Running::start(recorder.spare(), obs, priv_obs, step, r.rewards.len(), ad);
        let r = std::mem::replace(r, next);
        if stats.episodes + done.len() < episodes {
            stats.steps += r.rewards.len() as u64;
            done.push(Episode {
                env_index: i as u32,
                index: out.episodes[i].index - 1,
                obs: r.obs,
                priv_obs: r.priv_obs,
                actions: r.actions,
                rewards: r.rewards,
                success: r.success,
                terminated: out.terminated(i),
                start_step: r.start_step,
                frames: r.frames,
                scenes: r.scenes,
            });
        }
    }
    stats.episodes += done.len();
    recorder.send(WriteBatch { source: None, episodes: done, recycle: true })
}
