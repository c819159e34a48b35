//! Deterministic evaluation on envs seeded apart from training, and a run's trained policy
//! acting on host observations ([`CheckpointPolicy`]).

use super::devices::Devices;
use super::run_dir::{checkpoint_dir, read_run_config, Progress};
use super::stages::StageWatch;
use super::trainer::make_agent;
use crate::agent::{Agent, LearnError};
use crate::link::Link;
use crate::normalize::Normalizer;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use serde::Serialize;
use std::path::Path;
use wgrl_engine::{Backend, EnvSpec};

/// Mean, spread and success of deterministic evaluation episodes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalResult {
    pub episodes: usize,
    pub return_mean: f64,
    pub return_std: f64,
    pub success_rate: f64,
    /// Bytes this evaluation read back from the learner's device.
    #[serde(skip)]
    pub readback_bytes: u64,
    /// Each episode's record, where the plan asked for them ([`EvalPlan::records`]).
    #[serde(skip)]
    pub records: Vec<EpisodeRecord>,
}

/// One evaluation episode (`wgrl eval --records`, a line of `eval.jsonl`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeRecord {
    pub episode: usize,
    #[serde(rename = "return")]
    pub ret: f64,
    /// Steps until it ended (success, failure or the time limit).
    pub length: u32,
    pub success: bool,
    /// Seconds of env time until success (length over the control rate); null on failure.
    pub time_to_success: Option<f64>,
    /// Times the task's stage (the privileged observation `stage`) went `stall_steps` steps
    /// without advancing; null for envs without stages.
    pub stalls: Option<u32>,
    /// The first observation: where the episode started, for binning by initial condition.
    pub initial_obs: Vec<f32>,
}

/// Maps policy actions in `[-1, 1]` to the env's bounds, on the device.
pub(crate) struct ActionScale {
    pub(crate) low: Tensor<2>,
    pub(crate) range: Tensor<2>,
}

impl ActionScale {
    pub(crate) fn new(spec: &EnvSpec, device: &Device) -> Self {
        let row = |f: &dyn Fn(&wgrl_engine::ActionBound) -> f32| {
            let v: Vec<f32> = spec.actions.iter().map(f).collect();
            Tensor::<2>::from_data(TensorData::new(v, [1, spec.action_dim()]), device)
        };
        Self { low: row(&|b| b.low), range: row(&|b| b.high - b.low) }
    }

    pub(crate) fn apply(&self, a: Tensor<2>) -> Tensor<2> {
        (a.clamp(-1.0, 1.0) + 1.0) * 0.5 * self.range.clone() + self.low.clone()
    }

    /// Env units back to `[-1, 1]` (the inverse of [`ActionScale::apply`] within the bounds).
    pub(crate) fn unapply(&self, a: Tensor<2>) -> Tensor<2> {
        ((a - self.low.clone()) / self.range.clone() * 2.0 - 1.0).clamp(-1.0, 1.0)
    }
}

/// What an evaluation runs: `episodes` envs per agent (seeded apart from training), `agents`
/// agents trained together (`train.seeds`; their envs agent-major in one batched env), the
/// agent's `chunk` length (its chunks executed open-loop), and Gaussian action noise of `noise`
/// times half of each action's range (0: the policy's deterministic mode, as training evaluates;
/// `wgrl eval --noise`, as `collect --noise` perturbs a checkpoint's policy).
#[derive(Clone, Copy, Debug)]
pub struct EvalPlan {
    pub episodes: usize,
    pub agents: usize,
    pub seed: u32,
    pub chunk: usize,
    pub noise: f32,
    /// Per-episode records too ([`EvalResult::records`]), with stalls counted after this
    /// many steps without the stage advancing; `None`: aggregates only (training's evaluations).
    pub records: Option<usize>,
}

/// Runs every env of `plan` for one episode with the policy and reports each agent's returns and
/// success. Episode results are accumulated on the device and read back once at the end; each
/// agent's result holds its share of the bytes read.
pub fn evaluate_agents(
    agent: &dyn Agent,
    norm: &Normalizer,
    env_name: &str,
    plan: &EvalPlan,
    backend: Backend,
    devices: &Devices,
) -> Result<Vec<EvalResult>, LearnError> {
    let EvalPlan { episodes: per_agent, agents, seed, chunk, noise, records } = *plan;
    let episodes = per_agent * agents;
    let mut env = wgrl_envs::make(env_name, episodes, seed, backend)?;
    let spec = env.spec().clone();
    let mut link = Link::new(env.as_mut(), &devices.plain)?;
    let scale = ActionScale::new(&spec, &devices.plain);
    let (mut obs, _) = link.observe(env.as_mut())?;
    let zeros = || Tensor::<1>::zeros([episodes], &devices.plain);
    let (mut finished, mut returns, mut successes) = (zeros(), zeros(), zeros());
    // Per-episode records: each episode's length, its first observation, and (for envs with
    // stages) the stalls counted.
    let mut stages = records.and_then(|_| StageWatch::new(&spec, episodes, &devices.plain));
    let initial_obs = records.map(|_| host(obs.clone()));
    let (mut lengths, mut stalls) = (zeros(), zeros());
    // Every episode ends by the time limit; the check for an earlier end reads 4 bytes.
    let limit = spec.max_episode_steps as usize + 1;
    let mut readback_bytes = 0u64;
    let ad = spec.action_dim();
    let mut plan: Option<Tensor<2>> = None;
    for step in 1..=limit {
        let k = (step - 1) % chunk;
        if k == 0 {
            plan = Some(agent.act(norm.apply(obs.clone()), true));
        }
        let mut chosen = plan.as_ref().expect("planned").clone().narrow(1, k * ad, ad);
        if noise > 0.0 {
            chosen = chosen.clone()
                + Tensor::random(chosen.shape(), Distribution::Normal(0.0, noise as f64), &devices.plain);
        }
        let action = scale.apply(chosen);
        let s = link.step(env.as_mut(), action)?;
        let running = finished.clone().neg() + 1.0;
        let first = s.done.clone() * running.clone();
        if let (Some(watch), Some(k)) = (stages.as_mut(), records) {
            stalls = stalls + watch.observe(&s.next_priv_obs).equal_elem(k as f64).float() * running;
        }
        if records.is_some() {
            lengths = lengths + first.clone().mul_scalar(step as f64);
        }
        returns = returns + first.clone() * s.final_return;
        successes = successes + first.clone() * s.success;
        finished = finished + first;
        obs = s.obs;
        if step % 25 == 0 {
            readback_bytes += 4;
            if finished.clone().sum().into_scalar::<f32>() as usize == episodes {
                break;
            }
        }
    }
    readback_bytes += 3 * 4 * episodes as u64;
    let (finished, returns, successes) = (host(finished), host(returns), host(successes));
    let od = spec.obs_dim();
    let (lengths, stalls) = match records {
        Some(_) => {
            // The records' lengths, stalls and first observations.
            readback_bytes += (2 + od as u64) * 4 * episodes as u64;
            (host(lengths), host(stalls))
        }
        None => (Vec::new(), Vec::new()),
    };
    let record = |i: usize| EpisodeRecord {
        episode: i,
        ret: returns[i] as f64,
        length: lengths[i] as u32,
        success: successes[i] > 0.5,
        time_to_success: (successes[i] > 0.5).then(|| lengths[i] as f64 / spec.control_hz as f64),
        stalls: stages.as_ref().map(|_| stalls[i] as u32),
        initial_obs: initial_obs.as_ref().map_or(Vec::new(), |o| o[i * od..(i + 1) * od].to_vec()),
    };
    let result = |rows: std::ops::Range<usize>| {
        let done: Vec<(f64, bool)> =
            rows.clone().filter(|&i| finished[i] > 0.5).map(|i| (returns[i] as f64, successes[i] > 0.5)).collect();
        let n = done.len().max(1) as f64;
        let mean = done.iter().map(|r| r.0).sum::<f64>() / n;
        let var = done.iter().map(|r| (r.0 - mean).powi(2)).sum::<f64>() / n;
        EvalResult {
            episodes: done.len(),
            return_mean: mean,
            return_std: var.sqrt(),
            success_rate: done.iter().filter(|r| r.1).count() as f64 / n,
            readback_bytes: readback_bytes / agents as u64,
            records: match records {
                Some(_) => rows.clone().filter(|&i| finished[i] > 0.5).map(&record).collect(),
                None => Vec::new(),
            },
        }
    };
    Ok((0..agents).map(|k| result(k * per_agent..(k + 1) * per_agent)).collect())
}

/// A host copy of a tensor, row-major.
pub(crate) fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32")
}

/// A run's trained policy, loaded from its checkpoint, acting deterministically on host
/// observations: `--policy checkpoint:DIR` of `wgrl collect` and `wgrl render`. (Training and
/// evaluation keep observations on the device; this crosses to the host every step.)
pub struct CheckpointPolicy {
    /// The env the run trained on.
    pub env: String,
    /// The run's learner.
    pub algo: &'static str,
    agent: Box<dyn Agent>,
    norm: Normalizer,
    scale: ActionScale,
    devices: Devices,
    /// The run's action chunk length (`train.chunk`).
    pub chunk: usize,
    /// The env's action bounds (one per action).
    bounds: &'static [wgrl_engine::ActionBound],
}

impl CheckpointPolicy {
    pub fn load(dir: &Path, backend: Backend, seed: u32) -> Result<Self, LearnError> {
        let cfg = read_run_config(dir)?;
        if cfg.train.seeds > 1 {
            return Err(LearnError::Config(format!(
                "{}: its checkpoint holds the {} agents of a train.seeds run together; a policy is read \
                 from a run of one agent (each agent's results are in seed-<k>/)",
                dir.display(),
                cfg.train.seeds
            )));
        }
        let spec = wgrl_envs::spec(&cfg.env)?;
        let devices = Devices::for_backend(backend, seed as u64)?;
        let mut agent = make_agent(&cfg, spec, &devices.train)?;
        let ck = checkpoint_dir(dir)?;
        agent.load(&ck)?;
        let progress = Progress::read(&ck)?;
        let norm = Normalizer::from_state(&progress.normalizer, &devices.plain);
        let scale = ActionScale::new(spec, &devices.plain);
        let chunk = cfg.train.chunk;
        Ok(Self { env: cfg.env, algo: cfg.algo.name(), agent, norm, scale, devices, chunk, bounds: spec.actions })
    }

    /// Actions in env units, `[n, action_dim]` row-major, for observations `[n, obs_dim]`. A
    /// chunked policy re-plans every step and executes its chunk's first action (receding
    /// horizon, as [QuadVLA] runs its chunked policy).
    pub fn act(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let o = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [n, obs.len() / n.max(1)]), &self.devices.plain);
        let plan = self.agent.act(self.norm.apply(o), true);
        let a = self.scale.apply(plan.narrow(1, 0, self.bounds.len()));
        a.into_data().try_into_vec::<f32>().expect("f32 actions")
    }

    /// The env's action bounds.
    pub fn bounds(&self) -> &'static [wgrl_engine::ActionBound] {
        self.bounds
    }

    /// Whether the run's policy is a diffusion policy (what [`CheckpointPolicy::copilot`] needs).
    pub fn is_diffusion(&self) -> bool {
        self.agent.as_diffusion().is_some()
    }

    /// The manipulation paper's copilot ([`crate::diffusion::Diffusion::copilot`]) on host
    /// arrays: shared actions in env units for observations `obs` `[n, obs_dim]` and the
    /// operator's commands `operator` `[n, action_dim]` in env units, the command diffused to
    /// step `k_sw` and denoised by this run's diffusion policy. A chunked policy gets the
    /// command held over its chunk and executes the first action of the shared chunk.
    pub fn copilot(&self, obs: &[f32], operator: &[f32], n: usize, k_sw: usize) -> Result<Vec<f32>, LearnError> {
        let Some(diffusion) = self.agent.as_diffusion() else {
            return Err(LearnError::Config(format!("the copilot needs a diffusion run's policy, not {}'s", self.algo)));
        };
        if k_sw == 0 {
            // The operator alone, bit for bit (not rescaled there and back).
            return Ok(operator.to_vec());
        }
        let device = &self.devices.plain;
        let o = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [n, obs.len() / n.max(1)]), device);
        let ad = self.bounds.len();
        let command = Tensor::<2>::from_data(TensorData::new(operator.to_vec(), [n, ad]), device);
        let command = self.scale.unapply(command).repeat_dim(1, self.chunk);
        let shared = diffusion.copilot(self.norm.apply(o), command, k_sw)?;
        let a = self.scale.apply(shared.narrow(1, 0, ad));
        Ok(a.into_data().try_into_vec::<f32>().expect("f32 actions"))
    }

    /// [`CheckpointPolicy::act`] with Gaussian exploration noise of `noise` × half of each
    /// action's range added, clipped to the bounds (as `--noise` perturbs the scripted experts).
    /// The draws come from the counter-based generator keyed by `seed`, the env and `step`, so a
    /// seeded collection repeats.
    pub fn act_noisy(&self, obs: &[f32], n: usize, noise: f32, seed: u32, step: u32) -> Vec<f32> {
        let mut a = self.act(obs, n);
        if noise > 0.0 {
            for (env, row) in a.chunks_exact_mut(self.bounds.len()).enumerate() {
                let mut draws = wgrl_engine::rng::Draws::new(seed, wgrl_engine::rng::STREAM_POLICY, env as u32, step);
                for (x, b) in row.iter_mut().zip(self.bounds) {
                    *x = (*x + noise * 0.5 * (b.high - b.low) * draws.normal()).clamp(b.low, b.high);
                }
            }
        }
        a
    }
}

/// Evaluates a run directory's checkpoint (`wgrl eval`): `episodes` episodes, with action noise
/// `noise` (0: the deterministic policy).
pub fn evaluate_checkpoint(
    dir: &Path,
    episodes: usize,
    seed: u32,
    backend: Backend,
    noise: f32,
) -> Result<EvalResult, LearnError> {
    evaluate_checkpoint_on(dir, None, episodes, seed, backend, noise, None)
}

/// [`evaluate_checkpoint`] on `env` (the run's own where `None`): the same env with other
/// parameters, such as a policy fine-tuned at one site evaluated in random arenas; with
/// `records` (stall steps), each episode's record too.
pub fn evaluate_checkpoint_on(
    dir: &Path,
    env: Option<&str>,
    episodes: usize,
    seed: u32,
    backend: Backend,
    noise: f32,
    records: Option<usize>,
) -> Result<EvalResult, LearnError> {
    let p = CheckpointPolicy::load(dir, backend, seed)?;
    let env = env.unwrap_or(&p.env);
    if wgrl_envs::parse_name(env)?.0 != wgrl_envs::parse_name(&p.env)?.0 {
        return Err(LearnError::Config(format!("{}: that run trained on '{}', not '{env}'", dir.display(), p.env)));
    }
    let plan = EvalPlan { episodes, agents: 1, seed, chunk: p.chunk, noise, records };
    Ok(evaluate_agents(p.agent.as_ref(), &p.norm, env, &plan, backend, &p.devices)?.remove(0))
}
