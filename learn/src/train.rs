//! Training loops (online, offline, offline-to-online), deterministic evaluation on separate
//! envs, and the run directory: `config.json` (resolved), `metrics.jsonl`, `checkpoint/`,
//! `summary.json`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use wgrl_engine::{Backend, EnvSpec};

use crate::agent::{flush_denormals, Agent, LearnError};
use crate::algo::{self, Algo};
use crate::dataset;
use crate::link::Link;
use crate::normalize::{Normalizer, NormalizerState};
use crate::replay::{Batch, Replay};

/// The loop's settings (`[train]` in a config file). Every field has a default; unknown keys are
/// errors ([`algo::overlay`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LoopConfig {
    /// Online env steps, summed over the parallel envs (0: offline only).
    pub env_steps: u64,
    /// Updates from the dataset alone before any online step (offline RL, or pretraining).
    pub offline_updates: u64,
    pub num_envs: usize,
    pub seed: u64,
    /// Env steps with uniform random actions before the first update (online from scratch).
    pub learning_starts: u64,
    /// Online replay capacity, in transitions.
    pub buffer_size: usize,
    /// Agent updates per online env transition (each update may hold several minibatches: UTD).
    pub updates_per_step: f64,
    /// Evaluate every this many env steps (online) or updates (offline).
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Write a metrics line every this many env steps (online) or updates (offline).
    pub log_every: u64,
    /// Checkpoint every this many env steps (online) or updates (offline); 0: only at the end.
    pub checkpoint_every: u64,
    /// Checkpoints hold the online replay buffer (`replay.bin`, the stored rows), so `--resume`
    /// continues with the transitions it had; off, a resumed run refills an empty buffer.
    pub checkpoint_replay: bool,
    /// Normalize observations with running statistics (frozen after the offline phase).
    pub normalize_obs: bool,
    /// An MCAP dataset (`wgrl collect`) for offline training and 50/50 online batches.
    pub dataset: Option<PathBuf>,
    /// Or collect one in memory first: "expert", "random" or "zero" ("" = none).
    pub dataset_policy: String,
    pub dataset_noise: f32,
    pub dataset_episodes: usize,
    /// Keep only successful episodes (filtered BC) or the top fraction by discounted return.
    pub dataset_filter: String,
    /// Online minibatches are half offline, half online (RLPD, CopRL, LiReN). Unset: on for
    /// every algorithm given a dataset except plain SAC.
    pub mix_offline: Option<bool>,
    /// Fine-tune the policy of this `wgrl train` run directory (bc or fbc runs, for bc and fbc):
    /// its latest checkpoint, and its observation-normalization statistics, kept frozen.
    pub init_from: Option<PathBuf>,
    /// Action chunk length h (Q-chunking, the manipulation paper's Eq. 12): the actor emits h
    /// actions executed open-loop, the critic scores the whole chunk, targets are
    /// Σ_{k<h} γ^k r_{t+k} + γ^h Q̄(s_{t+h}, ·), and chunks crossing an episode end are dropped
    /// (offline data, online collection, evaluation); 1 is off.
    pub chunk: usize,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            env_steps: 100_000,
            offline_updates: 0,
            num_envs: 1,
            seed: 0,
            learning_starts: 5_000,
            buffer_size: 1_000_000,
            updates_per_step: 1.0,
            eval_every: 5_000,
            eval_episodes: 10,
            log_every: 1_000,
            checkpoint_every: 0,
            checkpoint_replay: true,
            normalize_obs: false,
            dataset: None,
            dataset_policy: String::new(),
            dataset_noise: 0.0,
            dataset_episodes: 100,
            dataset_filter: String::new(),
            mix_offline: None,
            init_from: None,
            chunk: 1,
        }
    }
}

impl LoopConfig {
    fn validate(&self) -> Result<(), LearnError> {
        let bad = |key: &str, why: &str| Err(LearnError::Config(format!("train.{key}: {why}")));
        if self.num_envs == 0 {
            return bad("num_envs", "must be at least 1");
        }
        if self.chunk == 0 {
            return bad("chunk", "must be at least 1");
        }
        if self.buffer_size == 0 {
            return bad("buffer_size", "must be at least 1");
        }
        if !(self.updates_per_step >= 0.0 && self.updates_per_step.is_finite()) {
            return bad("updates_per_step", "must be a non-negative number");
        }
        if self.eval_episodes == 0 {
            return bad("eval_episodes", "must be at least 1");
        }
        if self.eval_every == 0 || self.log_every == 0 {
            return bad(if self.eval_every == 0 { "eval_every" } else { "log_every" }, "must be at least 1");
        }
        if !["", "expert", "random", "zero"].contains(&self.dataset_policy.as_str()) {
            return bad("dataset_policy", "must be \"expert\", \"random\", \"zero\" or empty");
        }
        if self.dataset.is_some() && !self.dataset_policy.is_empty() {
            return bad("dataset_policy", "give either a dataset file or a policy to collect one, not both");
        }
        parse_filter(&self.dataset_filter)?;
        Ok(())
    }

    fn has_dataset(&self) -> bool {
        self.dataset.is_some() || !self.dataset_policy.is_empty()
    }
}

enum Filter {
    All,
    Success,
    Top(f64),
}

fn parse_filter(s: &str) -> Result<Filter, LearnError> {
    match s {
        "" => Ok(Filter::All),
        "success" => Ok(Filter::Success),
        _ => match s.strip_prefix("top:").and_then(|f| f.parse::<f64>().ok()) {
            Some(f) if f > 0.0 && f <= 1.0 => Ok(Filter::Top(f)),
            _ => Err(LearnError::Config(format!(
                "train.dataset_filter: '{s}' is not \"\", \"success\" or \"top:F\" with 0 < F ≤ 1"
            ))),
        },
    }
}

/// Everything a run was asked to do, as `config.json` records it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunConfig {
    pub env: String,
    pub algo: Algo,
    pub backend: String,
    pub train: LoopConfig,
    /// The algorithm's resolved config (its defaults with the file's overrides).
    pub algo_config: Value,
}

impl RunConfig {
    /// From an optional TOML text with `[train]` and `[<algo>]` tables; unknown tables or keys
    /// are errors naming them.
    pub fn from_toml(env: &str, algo: Algo, backend: &str, text: Option<&str>) -> Result<Self, LearnError> {
        let mut table: toml::Table = match text {
            Some(t) => t.parse().map_err(|e: toml::de::Error| LearnError::Config(e.message().to_string()))?,
            None => toml::Table::new(),
        };
        let train_v = table.remove("train").unwrap_or(toml::Value::Table(Default::default()));
        let algo_v = table.remove(algo.name()).unwrap_or(toml::Value::Table(Default::default()));
        if let Some(key) = table.keys().next() {
            return Err(LearnError::Config(format!(
                "unknown table or key '{key}' (expected [train] and [{}])",
                algo.name()
            )));
        }
        let json = |v: toml::Value| serde_json::to_value(v).expect("TOML is JSON");
        let mut train: LoopConfig = algo::overlay("train", LoopConfig::default(), json(train_v))?;
        if algo == Algo::Fbc && train.dataset_filter.is_empty() {
            // Filtered BC without a stated filter keeps the successful episodes (the paper's y = 1).
            train.dataset_filter = "success".into();
        }
        let spec = wgrl_envs::spec(env)?;
        let algo_config = algo::resolve_config(algo, spec, json(algo_v))?;
        let cfg = RunConfig { env: env.into(), algo, backend: backend.into(), train, algo_config };
        cfg.train.validate()?;
        if cfg.algo.needs_dataset() && !cfg.train.has_dataset() {
            return Err(LearnError::Config(format!(
                "algo {} learns from data: set train.dataset or train.dataset_policy",
                algo.name()
            )));
        }
        Ok(cfg)
    }
}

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
}

/// The learner's devices: the autodiff one for training, the plain one for everything else.
#[derive(Clone, Debug)]
pub struct Devices {
    pub train: Device,
    pub plain: Device,
}

impl Devices {
    /// burn's CPU backend (flex) beside the CPU simulation; burn's wgpu backend on the engine's
    /// own device beside the GPU simulation.
    pub fn for_backend(backend: Backend, seed: u64) -> Result<Self, LearnError> {
        let plain = match backend {
            Backend::Cpu => {
                single_threaded_flex();
                Device::flex()
            }
            Backend::Gpu(ctx) => crate::link::burn_device(ctx)?,
        };
        plain.seed(seed);
        Ok(Self { train: plain.clone().autodiff(), plain })
    }
}

/// burn's CPU backend splits kernels over rayon's global pool. For the learners' sizes (batch
/// 256, 2x256 layers) the hand-offs cost more than the second core gives: one thread measured
/// 8.0 s against 11.0 s for 1000 SAC updates on the 2-core build machine, so one thread unless
/// `RAYON_NUM_THREADS` says otherwise; the learners use the second core for whole halves of an
/// update instead ([`crate::agent::side_by_side`]). Every learner thread flushes denormals.
fn single_threaded_flex() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        flush_denormals();
        let mut pool = rayon::ThreadPoolBuilder::new().start_handler(|_| flush_denormals());
        if std::env::var_os("RAYON_NUM_THREADS").is_none() {
            pool = pool.num_threads(1);
        }
        // Fails only if the pool already exists, which then keeps its settings.
        let _ = pool.build_global();
    });
}

/// Maps policy actions in `[-1, 1]` to the env's bounds, on the device.
struct ActionScale {
    low: Tensor<2>,
    range: Tensor<2>,
}

impl ActionScale {
    fn new(spec: &EnvSpec, device: &Device) -> Self {
        let row = |f: &dyn Fn(&wgrl_engine::ActionBound) -> f32| {
            let v: Vec<f32> = spec.actions.iter().map(f).collect();
            Tensor::<2>::from_data(TensorData::new(v, [1, spec.action_dim()]), device)
        };
        Self { low: row(&|b| b.low), range: row(&|b| b.high - b.low) }
    }

    fn apply(&self, a: Tensor<2>) -> Tensor<2> {
        (a.clamp(-1.0, 1.0) + 1.0) * 0.5 * self.range.clone() + self.low.clone()
    }
}

/// Env-unit actions back to `[-1, 1]` (dataset actions).
fn unscale_actions(spec: &EnvSpec, a: &mut [f32]) {
    let d = spec.action_dim();
    for row in a.chunks_mut(d) {
        for (x, b) in row.iter_mut().zip(spec.actions) {
            *x = ((*x - b.low) / (b.high - b.low) * 2.0 - 1.0).clamp(-1.0, 1.0);
        }
    }
}

/// Runs every one of `episodes` envs (seeded apart from training) for one episode with the
/// deterministic policy and reports their returns and success. Episode results are accumulated
/// on the device and read back once at the end.
/// Deterministic evaluation: the first episode of each of `episodes` envs. With `chunk` > 1 the
/// agent emits `chunk` actions at a time, executed open-loop.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    agent: &dyn Agent,
    norm: &Normalizer,
    env_name: &str,
    episodes: usize,
    seed: u32,
    backend: Backend,
    devices: &Devices,
    chunk: usize,
) -> Result<EvalResult, LearnError> {
    let mut env = wgrl_envs::make(env_name, episodes, seed, backend)?;
    let spec = env.spec().clone();
    let mut link = Link::new(env.as_mut(), &devices.plain)?;
    let scale = ActionScale::new(&spec, &devices.plain);
    let (mut obs, _) = link.observe(env.as_mut())?;
    let zeros = || Tensor::<1>::zeros([episodes], &devices.plain);
    let (mut finished, mut returns, mut successes) = (zeros(), zeros(), zeros());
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
        let chosen = plan.as_ref().expect("planned").clone().narrow(1, k * ad, ad);
        let action = scale.apply(chosen);
        let s = link.step(env.as_mut(), action)?;
        let first = s.done * (finished.clone().neg() + 1.0);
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
    let host = |t: Tensor<1>| t.into_data().try_into_vec::<f32>().expect("f32");
    let (finished, returns, successes) = (host(finished), host(returns), host(successes));
    let done: Vec<(f64, bool)> =
        (0..episodes).filter(|&i| finished[i] > 0.5).map(|i| (returns[i] as f64, successes[i] > 0.5)).collect();
    let n = done.len().max(1) as f64;
    let mean = done.iter().map(|r| r.0).sum::<f64>() / n;
    let var = done.iter().map(|r| (r.0 - mean).powi(2)).sum::<f64>() / n;
    Ok(EvalResult {
        episodes: done.len(),
        return_mean: mean,
        return_std: var.sqrt(),
        success_rate: done.iter().filter(|r| r.1).count() as f64 / n,
        readback_bytes,
    })
}

/// Q-chunking's online windows: every `h` env steps all envs plan a chunk together; at the
/// chunk's end its transition (the observation it started from, the chunk, Σ_{k<h} γ^k r, the
/// observation after it, the last step's mask) is kept for the envs whose episode did not end
/// before the chunk's last step (the others' chunks crossed an episode end and are dropped).
struct ChunkWindow {
    h: usize,
    gamma: f32,
    /// Steps of the current chunk taken so far.
    k: usize,
    plan: Option<Tensor<2>>,
    start: Option<(Tensor<2>, Tensor<2>)>,
    ret: Tensor<1>,
    /// 1 while the env's episode has not ended inside the chunk.
    alive: Tensor<1>,
}

impl ChunkWindow {
    fn new(h: usize, gamma: f32, n: usize, device: &Device) -> Self {
        let zeros = Tensor::<1>::zeros([n], device);
        Self { h, gamma, k: 0, plan: None, start: None, ret: zeros.clone(), alive: zeros + 1.0 }
    }

    fn begin(&mut self, plan: Tensor<2>, obs: Tensor<2>, priv_obs: Tensor<2>) {
        self.plan = Some(plan);
        self.start = Some((obs, priv_obs));
        // Without chunks every step is its own transition: nothing to accumulate.
        if self.h > 1 {
            self.ret = self.ret.zeros_like();
            self.alive = self.alive.ones_like();
        }
    }

    /// The current step's actions (stored units, `[n, ad]`).
    fn action(&self, ad: usize) -> Tensor<2> {
        self.plan.as_ref().expect("a planned chunk").clone().narrow(1, self.k * ad, ad)
    }

    /// Accounts for `step`; at the chunk's end, the transitions to store (`None` before it, or
    /// when every env's chunk crossed an episode end).
    fn record(&mut self, step: &crate::link::Step, mc_return: Tensor<1>) -> Option<Batch> {
        let (obs, priv_obs) = self.start.clone().expect("a started chunk");
        let plan = self.plan.clone().expect("a planned chunk");
        if self.h == 1 {
            return Some(step.transition(obs, priv_obs, plan, mc_return));
        }
        self.ret = self.ret.clone() + step.reward.clone() * self.alive.clone() * self.gamma.powi(self.k as i32);
        self.k += 1;
        if self.k < self.h {
            self.alive = self.alive.clone() * (step.done.clone().neg() + 1.0);
            return None;
        }
        self.k = 0;
        let mut b = step.transition(obs, priv_obs, plan, mc_return);
        b.reward = self.ret.clone();
        // An episode that ends at the chunk's last step keeps it; earlier, the chunk is dropped.
        let kept = self.alive.clone().sum().into_scalar::<f32>().round() as usize;
        let n = b.len();
        if kept == n {
            return Some(b);
        }
        if kept == 0 {
            return None;
        }
        let order = self.alive.clone().argsort_descending(0);
        Some(b.select(order).rows(0, kept))
    }
}

/// The run's learner: for action chunks of length h its actions are h env actions wide and its
/// discount is γ^h (one chunk is one decision).
fn make_agent(cfg: &RunConfig, spec: &EnvSpec, device: &Device) -> Result<Box<dyn Agent>, LearnError> {
    let dims = (spec.obs_dim(), spec.priv_dim(), cfg.train.chunk * spec.action_dim());
    algo::make_dims(cfg.algo, &agent_config(cfg), dims, device)
}

/// The learner's config of a run: the algorithm's table, with γ^h for action chunks of length h.
pub fn agent_config(cfg: &RunConfig) -> Value {
    let h = cfg.train.chunk;
    let mut algo_cfg = cfg.algo_config.clone();
    // (CQL and Cal-QL flatten SAC's settings into theirs: `gamma` is at the top for all.)
    if let Some(g) = algo_cfg.get("gamma").and_then(Value::as_f64).filter(|_| h > 1) {
        algo_cfg["gamma"] = g.powi(h as i32).into();
    }
    algo_cfg
}

/// Chunked transitions for Q-chunking: for every window of `h` steps inside an episode, the
/// observation at its start, the `h` actions concatenated, R = Σ_{k<h} γ^k r_{t+k}, the mask
/// (0 where the window ends at a termination), the observation after it (the terminal one at an
/// episode's end) and the MC return-to-go from its start. Windows that would cross the
/// episode's end are dropped (episodes shorter than `h` contribute none).
pub fn episodes_to_chunks(
    spec: &EnvSpec,
    episodes: &[dataset::Episode],
    h: usize,
    gamma: f32,
    device: &Device,
) -> Batch {
    let (od, pd, ad) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
    let rows: usize = episodes.iter().map(|e| (e.len() + 1).saturating_sub(h)).sum();
    let mut cols = [od, pd, h * ad, 1, 1, od, pd, 1].map(|width| Vec::with_capacity(rows * width));
    for e in episodes {
        let n = e.len();
        if n < h {
            continue;
        }
        let mut a = e.actions.clone();
        unscale_actions(spec, &mut a);
        let rtg = dataset::returns_to_go(e, gamma);
        for t in 0..=n - h {
            cols[0].extend_from_slice(&e.obs[t * od..(t + 1) * od]);
            cols[1].extend_from_slice(&e.priv_obs[t * pd..(t + 1) * pd]);
            cols[2].extend_from_slice(&a[t * ad..(t + h) * ad]);
            let mut r = 0.0f32;
            for k in (0..h).rev() {
                r = e.rewards[t + k] + gamma * r;
            }
            cols[3].push(r);
            cols[4].push(if t + h == n && e.terminated { 0.0 } else { 1.0 });
            cols[5].extend_from_slice(&e.obs[(t + h) * od..(t + h + 1) * od]);
            cols[6].extend_from_slice(&e.priv_obs[(t + h) * pd..(t + h + 1) * pd]);
            cols[7].push(rtg[t]);
        }
    }
    let [obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return] = cols;
    Batch::from_host(device, obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return)
}

/// Turns complete episodes into transitions on `device`: mask 0 only at a terminated episode's
/// last step; `next_obs` and `next_priv_obs` of a last step are the terminal ones; MC returns-to-go
/// per episode (split at terminations and truncations alike).
pub fn episodes_to_batch(spec: &EnvSpec, episodes: &[dataset::Episode], gamma: f32, device: &Device) -> Batch {
    let (od, pd, ad) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
    // Sized up front: grown by doubling, the columns of a large dataset were allocated (and
    // page-faulted in) about twice over.
    let rows: usize = episodes.iter().map(|e| e.len()).sum();
    let mut cols = [od, pd, ad, 1, 1, od, pd, 1].map(|width| Vec::with_capacity(rows * width));
    for e in episodes {
        let n = e.len();
        cols[0].extend_from_slice(&e.obs[..n * od]);
        cols[1].extend_from_slice(&e.priv_obs[..n * pd]);
        let at = cols[2].len();
        cols[2].extend_from_slice(&e.actions);
        unscale_actions(spec, &mut cols[2][at..]);
        cols[3].extend_from_slice(&e.rewards);
        cols[4].extend((0..n).map(|t| if t + 1 == n && e.terminated { 0.0 } else { 1.0 }));
        cols[5].extend_from_slice(&e.obs[od..(n + 1) * od]);
        cols[6].extend_from_slice(&e.priv_obs[pd..(n + 1) * pd]);
        cols[7].extend(dataset::returns_to_go(e, gamma));
    }
    let [obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return] = cols;
    Batch::from_host(device, obs, priv_obs, action, reward, mask, next_obs, next_priv_obs, mc_return)
}

/// What `summary.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub env: String,
    pub algo: String,
    pub seed: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub wall_seconds: f64,
    pub eval_return_mean: f64,
    pub eval_return_std: f64,
    pub eval_success_rate: f64,
    /// Bytes read back from the GPU to the host per online env step: the logged statistics and
    /// evaluation results, amortised (null on the CPU backend, where everything is host memory).
    pub readback_bytes_per_env_step: Option<f64>,
}

/// Where a run stands, as its checkpoint records it.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Progress {
    env_steps: u64,
    updates: u64,
    offline_updates_done: u64,
    wall_seconds: f64,
    normalizer: NormalizerState,
}

impl Progress {
    /// What checkpoint directory `ck` records.
    fn read(ck: &Path) -> Result<Self, LearnError> {
        let path = ck.join("progress.json");
        let text = std::fs::read_to_string(&path).map_err(|e| LearnError::file(&path, e))?;
        serde_json::from_str(&text).map_err(|e| LearnError::file(&path, e))
    }
}

/// Hooks the CLI gives a run: a progress line and an interrupt flag.
pub trait Observer {
    fn progress(&mut self, _phase: &str, _done: u64, _total: u64, _line: &str) {}
    fn stop_requested(&self) -> bool {
        false
    }
}

/// Does nothing (tests, library callers).
pub struct Quiet;
impl Observer for Quiet {}

/// A training run in `dir`.
pub struct Trainer {
    cfg: RunConfig,
    dir: PathBuf,
    spec: EnvSpec,
    backend: Backend,
    devices: Devices,
    agent: Box<dyn Agent>,
    norm: Normalizer,
    progress: Progress,
    metrics: std::fs::File,
    started: Instant,
    last_eval: Option<EvalResult>,
    readback_bytes: u64,
    online_env_steps: u64,
    /// Training episodes finished since the last log line, summed on the device.
    train_episodes: EpisodeSums,
    /// The online replay buffer between online phases (restored from a checkpoint on resume).
    replay: Option<Replay>,
}

/// Return, count and successes of finished episodes, accumulated on the device.
#[derive(Default)]
struct EpisodeSums {
    sums: Option<[Tensor<1>; 3]>,
}

impl EpisodeSums {
    fn add(&mut self, s: &crate::link::Step) {
        let new = [
            (s.done.clone() * s.final_return.clone()).sum(),
            s.done.clone().sum(),
            (s.done.clone() * s.success.clone()).sum(),
        ];
        self.sums = Some(match self.sums.take() {
            None => new,
            Some([r, c, k]) => {
                let [nr, nc, nk] = new;
                [r + nr, c + nc, k + nk]
            }
        });
    }

    /// `train_return_sum`, `train_episodes`, `train_successes` since the last call.
    fn take(&mut self) -> Vec<(&'static str, Tensor<1>)> {
        match self.sums.take() {
            None => Vec::new(),
            Some([r, c, k]) => vec![("train_return_sum", r), ("train_episodes", c), ("train_successes", k)],
        }
    }
}

impl Trainer {
    /// Starts a run in `dir` (created), or continues the one there when `resume` is set.
    pub fn new(cfg: RunConfig, dir: &Path, backend: Backend, resume: bool) -> Result<Self, LearnError> {
        let spec = wgrl_envs::spec(&cfg.env)?.clone();
        let devices = Devices::for_backend(backend, cfg.train.seed)?;
        std::fs::create_dir_all(dir).map_err(|e| LearnError::file(dir, e))?;
        let mut agent = make_agent(&cfg, &spec, &devices.train)?;
        let mut norm = Normalizer::new(spec.obs_dim(), cfg.train.normalize_obs, &devices.plain);
        let mut progress =
            Progress { env_steps: 0, updates: 0, offline_updates_done: 0, wall_seconds: 0.0, normalizer: norm.state() };
        let mut replay = None;
        if resume {
            let ck = checkpoint_dir(dir)?;
            agent.load(&ck)?;
            progress = Progress::read(&ck)?;
            norm = Normalizer::from_state(&progress.normalizer, &devices.plain);
            let path = ck.join("replay.bin");
            if path.exists() {
                let bytes = std::fs::read(&path).map_err(|e| LearnError::file(&path, e))?;
                let capacity = cfg.train.buffer_size.max(cfg.train.num_envs);
                let dims = (spec.obs_dim(), spec.priv_dim(), cfg.train.chunk * spec.action_dim());
                let r = Replay::from_bytes(&bytes, capacity, dims, &devices.plain)
                    .map_err(|e| LearnError::file(&path, e))?;
                replay = Some(r);
            }
        } else if let Some(from) = &cfg.train.init_from {
            norm = start_from(&cfg, from, agent.as_mut(), &devices)?;
            progress.normalizer = norm.state();
        }
        let config_path = dir.join("config.json");
        let text = serde_json::to_string_pretty(&cfg).expect("JSON");
        wgrl_engine::write_atomic(&config_path, text.as_bytes()).map_err(|e| LearnError::file(&config_path, e))?;
        let metrics_path = dir.join("metrics.jsonl");
        let metrics = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&metrics_path)
            .map_err(|e| LearnError::file(&metrics_path, e))?;
        Ok(Self {
            cfg,
            dir: dir.to_path_buf(),
            spec,
            backend,
            devices,
            agent,
            norm,
            progress,
            metrics,
            started: Instant::now(),
            last_eval: None,
            readback_bytes: 0,
            online_env_steps: 0,
            train_episodes: EpisodeSums::default(),
            replay,
        })
    }

    fn wall(&self) -> f64 {
        self.progress.wall_seconds + self.started.elapsed().as_secs_f64()
    }

    fn eval(&mut self) -> Result<EvalResult, LearnError> {
        let seed = (self.cfg.train.seed as u32) ^ 0x5eed_e7a1;
        let r = evaluate(
            self.agent.as_ref(),
            &self.norm,
            &self.cfg.env,
            self.cfg.train.eval_episodes,
            seed,
            self.backend,
            &self.devices,
            self.cfg.train.chunk,
        )?;
        self.readback_bytes += r.readback_bytes;
        self.last_eval = Some(r.clone());
        Ok(r)
    }

    fn log(
        &mut self,
        phase: &str,
        stats: &crate::agent::UpdateStats,
        eval: Option<&EvalResult>,
    ) -> Result<(), LearnError> {
        let mut line = json!({
            "phase": phase,
            "env_steps": self.progress.env_steps,
            "updates": self.progress.updates,
            "wall_seconds": self.wall(),
        });
        for (name, t) in stats.iter().cloned().chain(self.train_episodes.take()) {
            line[name] = json!(t.into_scalar::<f32>() as f64);
            self.readback_bytes += 4;
        }
        if let Some(e) = eval {
            line["eval_return"] = json!(e.return_mean);
            line["eval_return_std"] = json!(e.return_std);
            line["eval_success"] = json!(e.success_rate);
        }
        let path = self.dir.join("metrics.jsonl");
        writeln!(self.metrics, "{line}").map_err(|e| LearnError::file(&path, e))
    }

    /// Writes `checkpoint/` atomically: into `checkpoint.tmp/`, then swapped in.
    pub fn checkpoint(&mut self) -> Result<(), LearnError> {
        let replay = self.replay.take();
        let done = self.checkpoint_with(replay.as_ref());
        self.replay = replay;
        done
    }

    /// [`Trainer::checkpoint`], with the online replay buffer the running phase holds.
    fn checkpoint_with(&mut self, replay: Option<&Replay>) -> Result<(), LearnError> {
        let tmp = self.dir.join("checkpoint.tmp");
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(&tmp).map_err(|e| LearnError::file(&tmp, e))?;
        self.agent.save(&tmp)?;
        if let Some(r) = replay.filter(|_| self.cfg.train.checkpoint_replay) {
            let path = tmp.join("replay.bin");
            wgrl_engine::write_atomic(&path, &r.to_bytes()).map_err(|e| LearnError::file(&path, e))?;
        }
        self.progress.normalizer = self.norm.state();
        let mut p = self.progress.clone();
        p.wall_seconds = self.wall();
        let path = tmp.join("progress.json");
        let text = serde_json::to_string_pretty(&p).expect("JSON");
        wgrl_engine::write_atomic(&path, text.as_bytes()).map_err(|e| LearnError::file(&path, e))?;
        let ck = self.dir.join("checkpoint");
        let old = self.dir.join("checkpoint.old");
        let _ = std::fs::remove_dir_all(&old);
        if ck.exists() {
            std::fs::rename(&ck, &old).map_err(|e| LearnError::file(&ck, e))?;
        }
        std::fs::rename(&tmp, &ck).map_err(|e| LearnError::file(&ck, e))?;
        let _ = std::fs::remove_dir_all(&old);
        Ok(())
    }

    /// The dataset the config names (read or collected), filtered, as one offline buffer.
    fn offline_buffer(&mut self) -> Result<Option<Replay>, LearnError> {
        let t = &self.cfg.train;
        let episodes = if let Some(path) = &t.dataset {
            let d = dataset::read(path)?;
            if d.info.env != self.cfg.env {
                return Err(LearnError::Config(format!(
                    "train.dataset: {} holds env '{}', not '{}'",
                    path.display(),
                    d.info.env,
                    self.cfg.env
                )));
            }
            d.episodes
        } else if !t.dataset_policy.is_empty() {
            let path = self.dir.join("dataset.mcap");
            if !path.exists() {
                let policy: wgrl_engine::Policy = match t.dataset_policy.as_str() {
                    "expert" => wgrl_engine::Policy::Expert { noise: t.dataset_noise },
                    p => p.parse()?,
                };
                let n = t.dataset_episodes.min(1024);
                let mut env = wgrl_envs::make(&self.cfg.env, n, (t.seed as u32) ^ 0xda7a, self.backend)?;
                // CDR: the run's own copy of its data, written and read back at binary speed.
                let info = dataset::RunInfo {
                    encoding: dataset::StepEncoding::Cdr,
                    ..dataset::RunInfo::new(env.spec(), env.seed(), &t.dataset_policy, t.dataset_noise)
                };
                let mut rec = dataset::Recorder::create(&path, info, &json!({"collected_by": "wgrl train"}))?;
                let stop = std::sync::atomic::AtomicBool::new(false);
                dataset::collect(
                    env.as_mut(),
                    dataset::Actor::Runtime(policy),
                    None,
                    false,
                    t.dataset_episodes,
                    &mut rec,
                    &stop,
                )?;
                rec.finish()?;
            }
            dataset::read(&path)?.episodes
        } else {
            return Ok(None);
        };
        let episodes = match parse_filter(&t.dataset_filter)? {
            Filter::All => episodes,
            Filter::Success => dataset::successful(&episodes),
            Filter::Top(f) => dataset::top_fraction(&episodes, f, 0.99).map_err(LearnError::Config)?,
        };
        if episodes.is_empty() {
            return Err(LearnError::Config("train.dataset: no episodes left after filtering".into()));
        }
        let gamma = self.cfg.algo_config.get("gamma").and_then(Value::as_f64).unwrap_or(0.99) as f32;
        let batch = match self.cfg.train.chunk {
            1 => episodes_to_batch(&self.spec, &episodes, gamma, &self.devices.plain),
            h => episodes_to_chunks(&self.spec, &episodes, h, gamma, &self.devices.plain),
        };
        if batch.is_empty() {
            return Err(LearnError::Config(format!(
                "train.chunk: no episode is {} steps long: no chunk fits",
                self.cfg.train.chunk
            )));
        }
        if self.cfg.train.normalize_obs && !self.norm.frozen {
            self.norm.update(&batch.obs);
        }
        Ok(Some(Replay::from_batch(batch)))
    }

    fn normalized(&self, mut b: Batch) -> Batch {
        b.obs = self.norm.apply(b.obs);
        b.next_obs = self.norm.apply(b.next_obs);
        b
    }

    /// Runs the offline phase (if any), then the online phase (if any); writes `summary.json`.
    pub fn run(&mut self, observer: &mut dyn Observer) -> Result<Summary, LearnError> {
        let offline = self.offline_buffer()?;
        let bs = self.agent.batch_size();
        let mb = self.agent.minibatches();
        let t = self.cfg.train.clone();
        if let Some(off) = &offline {
            while self.progress.offline_updates_done < t.offline_updates {
                if observer.stop_requested() {
                    break;
                }
                let batch = self.normalized(off.sample(bs * mb));
                let stats = self.agent.update(&batch);
                self.progress.updates += 1;
                self.progress.offline_updates_done += 1;
                let k = self.progress.offline_updates_done;
                let eval =
                    if k.is_multiple_of(t.eval_every) || k == t.offline_updates { Some(self.eval()?) } else { None };
                if k.is_multiple_of(t.log_every) || eval.is_some() {
                    self.log("offline", &stats, eval.as_ref())?;
                    let line = self.status_line();
                    observer.progress("offline", k, t.offline_updates, &line);
                }
                if t.checkpoint_every > 0 && k.is_multiple_of(t.checkpoint_every) {
                    self.checkpoint()?;
                }
            }
        }
        // Fine-tuning keeps the statistics the offline data gave (the filtered-BC paper's finding).
        if offline.is_some() {
            self.norm.frozen = true;
        }
        if t.env_steps > self.progress.env_steps && !observer.stop_requested() {
            let mix = t.mix_offline.unwrap_or(self.cfg.algo != Algo::Sac);
            self.online(offline.as_ref().filter(|_| mix), observer)?;
        }
        self.checkpoint()?;
        let eval = match self.last_eval.clone() {
            Some(e) => e,
            None => self.eval()?,
        };
        let summary = Summary {
            env: self.cfg.env.clone(),
            algo: self.cfg.algo.name().into(),
            seed: t.seed,
            env_steps: self.progress.env_steps,
            updates: self.progress.updates,
            wall_seconds: self.wall(),
            eval_return_mean: eval.return_mean,
            eval_return_std: eval.return_std,
            eval_success_rate: eval.success_rate,
            readback_bytes_per_env_step: match (self.backend, self.online_env_steps) {
                (Backend::Cpu, _) | (_, 0) => None,
                (_, n) => Some(self.readback_bytes as f64 / n as f64),
            },
        };
        let path = self.dir.join("summary.json");
        let text = serde_json::to_string_pretty(&summary).expect("JSON");
        wgrl_engine::write_atomic(&path, text.as_bytes()).map_err(|e| LearnError::file(&path, e))?;
        Ok(summary)
    }

    fn status_line(&self) -> String {
        match &self.last_eval {
            Some(e) => format!("eval return {:.1} success {:.2}", e.return_mean, e.success_rate),
            None => String::new(),
        }
    }

    fn online(&mut self, offline: Option<&Replay>, observer: &mut dyn Observer) -> Result<(), LearnError> {
        let t = self.cfg.train.clone();
        let (n, spec) = (t.num_envs, self.spec.clone());
        let (od, pd, ad) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
        let plain = self.devices.plain.clone();
        let seed = (t.seed as u32).wrapping_add(self.progress.env_steps as u32);
        let mut env = wgrl_envs::make(&self.cfg.env, n, seed, self.backend)?;
        let mut link = Link::new(env.as_mut(), &plain)?;
        let scale = ActionScale::new(&spec, &plain);
        let mut replay = match self.replay.take() {
            Some(r) => r,
            // Transitions hold whole chunks of actions.
            None => Replay::new(t.buffer_size.max(n), od, pd, t.chunk * ad, &plain),
        };
        let (bs, mb) = (self.agent.batch_size(), self.agent.minibatches());
        let no_mc_return = Tensor::<1>::zeros([n], &plain);
        let mut owed_updates = 0.0f64;
        let mut stats = Vec::new();
        // Uniform random actions first, unless the agent was pretrained (offline, or resumed).
        let pretrained = t.offline_updates > 0 || self.progress.updates > 0;
        let random_phase = if pretrained { 0 } else { t.learning_starts };
        let start_steps = self.progress.env_steps;
        let (mut obs, mut priv_obs) = link.observe(env.as_mut())?;
        let h = t.chunk;
        let gamma = self.cfg.algo_config.get("gamma").and_then(Value::as_f64).unwrap_or(0.99) as f32;
        let mut window = ChunkWindow::new(h, gamma, n, &plain);
        while self.progress.env_steps < t.env_steps {
            if observer.stop_requested() {
                break;
            }
            self.norm.update(&obs);
            // A chunk of h actions is planned every h steps (h = 1: every step).
            if window.k == 0 {
                let plan = if self.progress.env_steps < random_phase {
                    Tensor::<2>::random([n, h * ad], Distribution::Uniform(-1.0, 1.0), &plain)
                } else {
                    self.agent.act(self.norm.apply(obs.clone()), false)
                };
                window.begin(plan, obs.clone(), priv_obs.clone());
            }
            let action = window.action(ad);
            let step = link.step(env.as_mut(), scale.apply(action))?;
            self.train_episodes.add(&step);
            if let Some(done) = window.record(&step, no_mc_return.clone()) {
                if h > 1 {
                    self.readback_bytes += 4;
                }
                replay.push(&done);
            }
            (obs, priv_obs) = (step.obs, step.priv_obs);
            self.progress.env_steps += n as u64;
            self.online_env_steps += n as u64;
            if self.progress.env_steps >= random_phase.min(t.env_steps) && replay.len() >= bs / 2 {
                owed_updates += t.updates_per_step * n as f64;
                while owed_updates >= 1.0 {
                    owed_updates -= 1.0;
                    let sample = match offline {
                        Some(off) => {
                            let half = bs / 2;
                            Batch::interleave(&off.sample(half * mb), &replay.sample(half * mb), mb)
                        }
                        None => replay.sample(bs * mb),
                    };
                    stats = self.agent.update(&self.normalized(sample));
                    self.progress.updates += 1;
                }
            }
            let (s, prev) = (self.progress.env_steps, self.progress.env_steps - n as u64);
            let crossed = |every: u64| s / every != prev / every || s >= t.env_steps;
            let eval = if crossed(t.eval_every) { Some(self.eval()?) } else { None };
            if crossed(t.log_every) || eval.is_some() {
                self.log("online", &stats, eval.as_ref())?;
                let line = self.status_line();
                observer.progress("online", s - start_steps, t.env_steps - start_steps, &line);
            }
            if t.checkpoint_every > 0 && crossed(t.checkpoint_every) {
                self.checkpoint_with(Some(&replay))?;
            }
        }
        self.replay = Some(replay);
        Ok(())
    }
}

/// Puts the policy of the run in `from` (its latest checkpoint) into `agent` and returns that
/// run's observation normalizer, frozen: fine-tuning keeps the statistics the policy was trained
/// with (the filtered-BC paper's §3.5 found that recomputing them on its own rollouts hurt).
fn start_from(
    cfg: &RunConfig,
    from: &Path,
    agent: &mut dyn Agent,
    devices: &Devices,
) -> Result<Normalizer, LearnError> {
    let bad = |why: String| LearnError::Config(format!("train.init_from: {}: {why}", from.display()));
    let named = |e: LearnError| LearnError::Config(format!("train.init_from: {e}"));
    let run = read_run_config(from).map_err(named)?;
    if run.env != cfg.env {
        return Err(bad(format!("a run on {}, not {}", run.env, cfg.env)));
    }
    if !matches!(run.algo, Algo::Bc | Algo::Fbc) {
        return Err(bad(format!("a {} run; bc and fbc start from bc or fbc runs", run.algo.name())));
    }
    if run.train.chunk != cfg.train.chunk {
        return Err(bad(format!("its train.chunk is {}, this run's {}", run.train.chunk, cfg.train.chunk)));
    }
    let ck = checkpoint_dir(from).map_err(named)?;
    agent.start_from(&run.algo_config, &ck)?;
    let mut norm = Normalizer::from_state(&Progress::read(&ck).map_err(named)?.normalizer, &devices.plain);
    norm.frozen = true;
    Ok(norm)
}

/// The checkpoint directory of run `dir` (a swap interrupted between its two renames leaves
/// `checkpoint.old`, which is then the latest complete one).
pub fn checkpoint_dir(dir: &Path) -> Result<PathBuf, LearnError> {
    for name in ["checkpoint", "checkpoint.old"] {
        let p = dir.join(name);
        if p.join("progress.json").exists() {
            return Ok(p);
        }
    }
    Err(LearnError::file(dir, "holds no checkpoint (checkpoint/progress.json)"))
}

/// Reads a run's `config.json`.
pub fn read_run_config(dir: &Path) -> Result<RunConfig, LearnError> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|e| LearnError::file(&path, e))?;
    serde_json::from_str(&text).map_err(|e| LearnError::file(&path, e))
}

/// A run's trained policy, loaded from its checkpoint, acting deterministically on host
/// observations: `--policy checkpoint:DIR` of `wgrl collect` and `wgrl render`. (Training and
/// evaluation keep observations on the device; this crosses to the host every step.)
pub struct CheckpointPolicy {
    /// The env the run trained on.
    pub env: String,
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
        let spec = wgrl_envs::spec(&cfg.env)?;
        let devices = Devices::for_backend(backend, seed as u64)?;
        let mut agent = make_agent(&cfg, spec, &devices.train)?;
        let ck = checkpoint_dir(dir)?;
        agent.load(&ck)?;
        let progress = Progress::read(&ck)?;
        let norm = Normalizer::from_state(&progress.normalizer, &devices.plain);
        let scale = ActionScale::new(spec, &devices.plain);
        let chunk = cfg.train.chunk;
        Ok(Self { env: cfg.env, agent, norm, scale, devices, chunk, bounds: spec.actions })
    }

    /// Actions in env units, `[n, action_dim]` row-major, for observations `[n, obs_dim]`. A
    /// chunked policy re-plans every step and executes its chunk's first action (receding
    /// horizon, as the quadruped paper runs its chunked policy).
    pub fn act(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let o = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [n, obs.len() / n.max(1)]), &self.devices.plain);
        let plan = self.agent.act(self.norm.apply(o), true);
        let a = self.scale.apply(plan.narrow(1, 0, self.bounds.len()));
        a.into_data().try_into_vec::<f32>().expect("f32 actions")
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

/// Evaluates a run directory's checkpoint (`wgrl eval`).
pub fn evaluate_checkpoint(dir: &Path, episodes: usize, seed: u32, backend: Backend) -> Result<EvalResult, LearnError> {
    let p = CheckpointPolicy::load(dir, backend, seed)?;
    evaluate(p.agent.as_ref(), &p.norm, &p.env, episodes, seed, backend, &p.devices, p.chunk)
}
