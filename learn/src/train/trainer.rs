//! The training loops: offline updates, then online collection with updates (UTD), evaluation,
//! logging and checkpoints; fine-tuning starts from another run's policy.

use super::config::{DatasetFilter, RunConfig};
use super::devices::Devices;
use super::evaluation::{evaluate_agents, ActionScale, EvalPlan, EvalResult};
use super::intervention::Interventions;
use super::recording::EpisodeRecorder;
use super::run_dir::{checkpoint_dir, install_checkpoint, read_run_config, Progress, Summary};
use super::transitions::{episodes_to_batch, episodes_to_chunks, ChunkWindow, OnlineReturns};
use crate::agent::{Agent, LearnError};
use crate::algo::{self, Algo, LearnerConfig};
use crate::classifier::SuccessClassifier;
use crate::link::{Link, Step};
use crate::normalize::Normalizer;
use crate::replay::{Batch, Replay};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use wgrl_data as dataset;
use wgrl_engine::{Backend, EnvSpec};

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
    /// The online env's [`wgrl_engine::Env::summary`] at the last log, logged as `env_<name>`.
    env_summary: Vec<(&'static str, f64)>,
    /// The interventions' statistics since the previous log ([`Interventions::take_stats`]).
    intervention_log: Vec<(&'static str, f64)>,
    started: Instant,
    last_eval: Option<EvalResult>,
    /// With `train.seeds` > 1: each agent's latest evaluation (`last_eval` is their mean).
    agent_evals: Vec<EvalResult>,
    readback_bytes: u64,
    online_env_steps: u64,
    /// Training episodes finished since the last log line, summed on the device.
    train_episodes: EpisodeSums,
    /// The online replay buffer between online phases (restored from a checkpoint on resume).
    replay: Option<Replay>,
    /// What the learner's rewards are multiplied by (`train.normalize_rewards`), set from the
    /// offline dataset; 1 without one.
    reward_scale: f32,
    /// Continued from a checkpoint, whose normalizer already holds the offline data.
    resumed: bool,
    /// `train.reward_classifier`: the classifier whose detections are the learner's rewards,
    /// and its threshold.
    reward_classifier: Option<(SuccessClassifier, f64)>,
    /// `<dir>/train.lock`: one process trains a run directory at a time.
    _lock: wgrl_engine::WriteLock,
}

/// IQL's reward scale: 1000 / (max − min episode return); 1 where every return is the same.
pub fn reward_scale(episodes: &[dataset::Episode]) -> f32 {
    let returns = episodes.iter().map(|e| e.ret());
    let (lo, hi) = returns.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| (a.min(r), b.max(r)));
    if hi - lo > 1e-9 {
        (1000.0 / (hi - lo)) as f32
    } else {
        1.0
    }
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
        let lock = wgrl_engine::WriteLock::take(&dir.join("train.lock"), dir)?;
        let mut agent = make_agent(&cfg, &spec, &devices.train)?;
        let reward_classifier = match &cfg.train.reward_classifier {
            Some(r) => {
                let c = SuccessClassifier::load(&r.run, &cfg.env, spec.obs_dim(), &devices.train)?;
                let threshold = r.threshold.unwrap_or(c.config.threshold);
                Some((c, threshold))
            }
            None => None,
        };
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
                let capacity = cfg.train.replay_capacity();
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
        if resume {
            keep_metrics_up_to(&metrics_path, &progress)?;
            for k in agent_dirs(dir, cfg.train.seeds) {
                keep_metrics_up_to(&k.join("metrics.jsonl"), &progress)?;
            }
        }
        let metrics = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&metrics_path)
            .map_err(|e| LearnError::file(&metrics_path, e))?;
        let trainer = Self {
            cfg,
            dir: dir.to_path_buf(),
            spec,
            backend,
            devices,
            agent,
            norm,
            progress,
            metrics,
            env_summary: Vec::new(),
            intervention_log: Vec::new(),
            started: Instant::now(),
            last_eval: None,
            agent_evals: Vec::new(),
            readback_bytes: 0,
            online_env_steps: 0,
            train_episodes: EpisodeSums::default(),
            replay,
            reward_scale: 1.0,
            resumed: resume,
            reward_classifier,
            _lock: lock,
        };
        trainer.reseed();
        Ok(trainer)
    }

    /// Seeds the learner's random stream from the run's seed and where the run stands, at the
    /// start and after every checkpoint. A run resumed from a checkpoint then draws what the
    /// uninterrupted run drew after it, so an offline run killed anywhere and resumed ends bit for
    /// bit where an uninterrupted one does. (Online runs start fresh episodes on resume.)
    fn reseed(&self) {
        use wgrl_engine::rng::{hash, STREAM_LEARNER};
        let p = &self.progress;
        let (seed, updates, steps) = (self.cfg.train.seed as u32, p.updates as u32, p.env_steps as u32);
        let word = |draw| hash(seed, STREAM_LEARNER, updates, steps, draw) as u64;
        self.devices.plain.seed(word(0) << 32 | word(1));
    }

    fn wall(&self) -> f64 {
        self.progress.wall_seconds + self.started.elapsed().as_secs_f64()
    }

    /// A lost GPU device, reported before burn reads anything back (its reads would panic):
    /// the last checkpoint stays as it was.
    fn device_ok(&self) -> Result<(), LearnError> {
        if let Backend::Gpu(ctx) = self.backend {
            ctx.check()?;
        }
        Ok(())
    }

    fn eval(&mut self) -> Result<EvalResult, LearnError> {
        self.device_ok()?;
        let t = &self.cfg.train;
        let seed = (t.seed as u32) ^ 0x5eed_e7a1;
        let plan =
            EvalPlan { episodes: t.eval_episodes, agents: t.seeds, seed, chunk: t.chunk, noise: 0.0, records: None };
        let agents =
            evaluate_agents(self.agent.as_ref(), &self.norm, &self.cfg.env, &plan, self.backend, &self.devices)?;
        self.readback_bytes += agents.iter().map(|r| r.readback_bytes).sum::<u64>();
        let r = mean_of(&agents);
        if t.seeds > 1 {
            for (dir, e) in agent_dirs(&self.dir, t.seeds).zip(&agents) {
                let line = json!({
                    "phase": "online",
                    "env_steps": self.progress.env_steps,
                    "updates": self.progress.updates,
                    "wall_seconds": self.wall(),
                    "eval_return": e.return_mean,
                    "eval_return_std": e.return_std,
                    "eval_success": e.success_rate,
                });
                append_line(&dir.join("metrics.jsonl"), &line.to_string())?;
            }
            self.agent_evals = agents;
        }
        self.last_eval = Some(r.clone());
        Ok(r)
    }

    fn log(
        &mut self,
        phase: &str,
        stats: &crate::agent::UpdateStats,
        eval: Option<&EvalResult>,
    ) -> Result<(), LearnError> {
        self.device_ok()?;
        let mut line = json!({
            "phase": phase,
            "env_steps": self.progress.env_steps,
            "updates": self.progress.updates,
            "wall_seconds": self.wall(),
        });
        for (name, t) in stats.iter().cloned().chain(self.train_episodes.take()) {
            // A device lost since the check reads back as an error, not a panic.
            let value =
                t.try_into_scalar::<f32>().map_err(|e| wgrl_engine::Error::Gpu(format!("reading {name}: {e:?}")))?;
            line[name] = json!(value as f64);
            self.readback_bytes += 4;
        }
        for (name, value) in &self.env_summary {
            line[format!("env_{name}")] = json!(value);
        }
        for (name, value) in &self.intervention_log {
            line[*name] = json!(value);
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
        self.device_ok()?;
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
        install_checkpoint(&self.dir, &tmp)?;
        self.reseed();
        Ok(())
    }

    /// The dataset the config names (read or collected), filtered, as one offline buffer.
    fn offline_buffer(&mut self) -> Result<Option<Replay>, LearnError> {
        let t = &self.cfg.train;
        let episodes = if let Some(path) = &t.dataset {
            let d = dataset::read(path)?;
            // The same env, its parameters free: data from other sites pretrains a deployment.
            if wgrl_envs::parse_name(&d.info.env)?.0 != wgrl_envs::parse_name(&self.cfg.env)?.0 {
                return Err(LearnError::Config(format!(
                    "train.dataset: {} holds env '{}', not '{}'",
                    path.display(),
                    d.info.env,
                    self.cfg.env
                )));
            }
            d.episodes
        } else if let Some(policy) = t.dataset_policy.policy(t.dataset_noise) {
            let path = self.dir.join("dataset.mcap");
            if !path.exists() {
                let n = t.dataset_episodes.min(1024);
                let mut env = wgrl_envs::make(&self.cfg.env, n, (t.seed as u32) ^ 0xda7a, self.backend)?;
                // CDR: the run's own copy of its data, written and read back at binary speed.
                let info = dataset::RunInfo {
                    encoding: dataset::StepEncoding::Cdr,
                    ..dataset::RunInfo::new(env.as_ref(), env.seed(), t.dataset_policy.name(), t.dataset_noise)
                };
                let mut rec = dataset::Recorder::create(&path, info, &json!({"collected_by": "wgrl train"}))?;
                let stop = std::sync::atomic::AtomicBool::new(false);
                dataset::collect(
                    env.as_mut(),
                    dataset::ActionSource::Runtime(policy),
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
        let mut episodes = match t.dataset_filter {
            DatasetFilter::All => episodes,
            DatasetFilter::Success => dataset::successful(&episodes),
            // %BC ranks episodes by their return discounted at the usual 0.99, whatever learns.
            DatasetFilter::Top(f) => dataset::top_fraction(&episodes, f, 0.99).map_err(LearnError::Config)?,
        };
        if episodes.is_empty() {
            return Err(LearnError::Config("train.dataset: no episodes left after filtering".into()));
        }
        if let Some((c, threshold)) = &self.reward_classifier {
            // The data's rewards are the classifier's too, as the online ones will be.
            c.relabel(&mut episodes, *threshold, &self.devices.plain);
        }
        let gamma = undiscounted_without_gamma(self.cfg.gamma());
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
        if self.cfg.train.normalize_obs && !self.norm.frozen && !self.resumed {
            self.norm.update(&batch.obs);
        }
        if self.cfg.train.normalize_rewards {
            self.reward_scale = reward_scale(&episodes);
        }
        Ok(Some(Replay::from_batch(batch)))
    }

    fn normalized(&self, mut b: Batch) -> Batch {
        b.obs = self.norm.apply(b.obs);
        b.next_obs = self.norm.apply(b.next_obs);
        if self.reward_scale != 1.0 {
            b.reward = b.reward.mul_scalar(self.reward_scale);
            b.mc_return = b.mc_return.mul_scalar(self.reward_scale);
        }
        b
    }

    /// Runs the offline phase (if any), then the online phase (if any); writes `summary.json`.
    pub fn run(&mut self, observer: &mut dyn Observer) -> Result<Summary, LearnError> {
        let mut offline = self.offline_buffer()?;
        if self.cfg.train.intervention.is_some() {
            // The operator's steps join the demonstrations without displacing any.
            offline = offline.map(|off| off.with_room(self.cfg.train.env_steps as usize));
        }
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
        // Fine-tuning keeps the statistics the offline data gave ([FBC]'s finding).
        if offline.is_some() {
            self.norm.frozen = true;
        }
        if t.env_steps > self.progress.env_steps && !observer.stop_requested() {
            let mix = t.mix_offline.unwrap_or(self.cfg.algo != Algo::Sac);
            self.online(offline.as_mut().filter(|_| mix), observer)?;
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
            interrupted: self.progress.offline_updates_done < t.offline_updates && offline.is_some()
                || self.progress.env_steps < t.env_steps,
            adapter: self.backend.adapter_name(),
        };
        write_summary(&self.dir, &summary)?;
        // Each agent's own summary, as its run alone would have written it (seed `seed + k`).
        for (k, (dir, e)) in agent_dirs(&self.dir, t.seeds).zip(&self.agent_evals).enumerate() {
            let own = Summary {
                seed: t.seed + k as u64,
                eval_return_mean: e.return_mean,
                eval_return_std: e.return_std,
                eval_success_rate: e.success_rate,
                ..summary.clone()
            };
            write_summary(&dir, &own)?;
        }
        Ok(summary)
    }

    fn status_line(&self) -> String {
        match &self.last_eval {
            Some(e) => format!("eval return {:.1} success {:.2}", e.return_mean, e.success_rate),
            None => String::new(),
        }
    }

    fn online(&mut self, mut offline: Option<&mut Replay>, observer: &mut dyn Observer) -> Result<(), LearnError> {
        let t = self.cfg.train.clone();
        // With `train.seeds` = K, K agents' envs in one batched env, agent-major: `rows` of them.
        let (n, spec) = (t.num_envs, self.spec.clone());
        let rows = n * t.seeds;
        let (od, pd, ad) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
        let plain = self.devices.plain.clone();
        let seed = (t.seed as u32).wrapping_add(self.progress.env_steps as u32);
        let mut env = wgrl_envs::make(&self.cfg.env, rows, seed, self.backend)?;
        let mut link = Link::new(env.as_mut(), &plain)?;
        let scale = ActionScale::new(&spec, &plain);
        let mut replay = match self.replay.take() {
            Some(r) => r,
            // Transitions hold whole chunks of actions.
            None => Replay::new(t.replay_capacity(), od, pd, t.chunk * ad, &plain),
        };
        if let (Some(off), true) = (offline.as_deref_mut(), t.intervention.is_some() && !replay.is_empty()) {
            // A resumed run's operator steps rejoin the demonstrations, which were reloaded.
            let stored = replay.contents();
            let flagged = flagged_rows(&stored.demo, &plain);
            if let Some(idx) = flagged {
                let rows = stored.select(idx);
                let n = rows.len();
                off.push(&Batch { mc_return: Tensor::full([n], crate::losses::NO_MC_RETURN as f64, &plain), ..rows });
            }
        }
        let (bs, mb) = (self.agent.batch_size(), self.agent.minibatches());
        let no_mc_return = Tensor::<1>::full([rows], crate::losses::NO_MC_RETURN as f64, &plain);
        let mut owed_updates = 0.0f64;
        let mut stats = Vec::new();
        // Uniform random actions first, unless the agent was pretrained (offline, or resumed).
        let pretrained = t.offline_updates > 0 || self.progress.updates > 0 || t.init_from.is_some();
        let random_phase = if pretrained { 0 } else { t.learning_starts };
        let start_steps = self.progress.env_steps;
        let (mut obs, mut priv_obs) = link.observe(env.as_mut())?;
        let h = t.chunk;
        let gamma = undiscounted_without_gamma(self.cfg.gamma());
        let mut window = ChunkWindow::new(h, gamma, rows, &plain);
        // Cal-QL's bound needs each transition's return-to-go (one-step transitions; chunked
        // ones keep NO_MC_RETURN: their rows are not pushed in step order).
        let mut returns = (h == 1 && agent_config(&self.cfg).reads_mc_returns())
            .then(|| OnlineReturns::new(gamma, spec.max_episode_steps as usize, n, &plain));
        // Online relabeling: each env's episodes tagged by count, the env's reward and success rule.
        let relabel = match t.online_relabel {
            Some(r) => Some((r, wgrl_envs::configure(wgrl_envs::Nav::default(), &self.cfg.env)?.params)),
            None => None,
        };
        // A resumed run's episodes start after the stored ones' tags.
        let mut episode_tags =
            Tensor::<1>::full([rows], if relabel.is_some() { replay.next_tag() } else { 0.0 }, &plain);
        let mut interventions = match &t.intervention {
            Some(c) => Some(Interventions::new(c, &spec, rows, self.backend, seed, &plain)?),
            None => None,
        };
        let mut operated = None;
        let mut recording = match t.record_episodes {
            true => Some(EpisodeRecorder::start(
                &self.dir,
                env.as_ref(),
                seed,
                obs.clone(),
                priv_obs.clone(),
                self.progress.env_steps,
            )?),
            false => None,
        };
        while self.progress.env_steps < t.env_steps {
            if observer.stop_requested() {
                break;
            }
            self.norm.update(&obs);
            // A chunk of h actions is planned every h steps (h = 1: every step).
            if window.k == 0 {
                let plan = if self.progress.env_steps < random_phase {
                    Tensor::<2>::random([rows, h * ad], Distribution::Uniform(-1.0, 1.0), &plain)
                } else {
                    self.agent.act(self.norm.apply(obs.clone()), false)
                };
                // The operator may take over (one-step plans only: the config checks it).
                let plan = match interventions.as_mut() {
                    Some(iv) => {
                        let (plan, mask) = iv.mix(env.as_mut(), plan, &priv_obs, &scale)?;
                        operated = Some(mask);
                        plan
                    }
                    None => plan,
                };
                window.begin(plan, obs.clone(), priv_obs.clone());
            }
            let action = scale.apply(window.action(ad));
            let step = link.step(env.as_mut(), action.clone())?;
            self.train_episodes.add(&step);
            if let Some(r) = recording.as_mut() {
                self.readback_bytes += r.record(action, &step, self.progress.env_steps + n as u64)?;
            }
            // The learner's reward: the env's, or the classifier's detection of success,
            // which ends the transition there (the logged episodes keep the env's).
            let step = match &self.reward_classifier {
                Some((c, threshold)) => {
                    let fired = c.fires(step.next_obs.clone(), *threshold);
                    Step { reward: fired.clone(), mask: step.mask * (fired.neg() + 1.0), ..step }
                }
                None => step,
            };
            if let Some(done) = window.record(&step, no_mc_return.clone()) {
                // The operator's steps are flagged in the online buffer too (the BC term's rows).
                let done = match &operated {
                    Some(mask) => Batch { demo: mask.clone(), ..done },
                    None => done,
                };
                if h > 1 {
                    self.readback_bytes += 4;
                }
                match relabel {
                    Some(_) => replay.push_tagged(&done, episode_tags.clone()),
                    None => replay.push(&done),
                }
                // The operator's steps also join the demonstrations, flagged for the BC term.
                if let (Some(mask), Some(off)) = (operated.take(), offline.as_deref_mut()) {
                    self.readback_bytes += 4 * rows as u64;
                    if let Some(idx) = flagged_rows(&mask, &plain) {
                        off.push(&done.select(idx));
                    }
                }
            }
            if let Some(iv) = interventions.as_mut() {
                iv.episodes_ended(&step.done);
            }
            if relabel.is_some() {
                episode_tags = episode_tags + step.done.clone();
            }
            if let Some(returns) = returns.as_mut() {
                replay.set_recent_mc_returns(returns.record(&step.reward, &step.done));
            }
            (obs, priv_obs) = (step.obs, step.priv_obs);
            self.progress.env_steps += n as u64;
            self.online_env_steps += n as u64;
            // Updates wait for `learning_starts` stored steps, pretrained or not.
            if self.progress.env_steps >= t.learning_starts.min(t.env_steps) && replay.len() >= bs / 2 {
                owed_updates += t.updates_per_step * n as f64;
                while owed_updates >= 1.0 {
                    owed_updates -= 1.0;
                    let online = |count: usize| match &relabel {
                        Some((r, params)) => r.sample(&replay, count, rows, params),
                        None => replay.sample(count),
                    };
                    let sample = match offline.as_deref() {
                        Some(off) => {
                            let half = bs / 2;
                            Batch::interleave(&off.sample(half * mb), &online(half * mb), mb)
                        }
                        None if t.seeds > 1 => replay.sample_agents(t.seeds, n, bs / t.seeds, mb),
                        None => online(bs * mb),
                    };
                    stats = self.agent.update(&self.normalized(sample));
                    self.progress.updates += 1;
                }
            }
            let (s, prev) = (self.progress.env_steps, self.progress.env_steps - n as u64);
            let crossed = |every: u64| s / every != prev / every || s >= t.env_steps;
            let eval = if crossed(t.eval_every) { Some(self.eval()?) } else { None };
            if crossed(t.log_every) || eval.is_some() {
                // The env's own statistics (nav deployed: the supervisor's events, coverage).
                let summary = env.summary()?;
                if !summary.is_empty() {
                    self.readback_bytes += (rows * spec.state_words() * 4) as u64;
                }
                self.env_summary = summary;
                if let Some(iv) = interventions.as_mut() {
                    self.intervention_log = iv.take_stats();
                    self.readback_bytes += 4;
                }
                self.log("online", &stats, eval.as_ref())?;
                let line = self.status_line();
                observer.progress("online", s - start_steps, t.env_steps - start_steps, &line);
            }
            if t.checkpoint_every > 0 && crossed(t.checkpoint_every) {
                self.checkpoint_with(Some(&replay))?;
            }
        }
        self.replay = Some(replay);
        if let Some(r) = recording {
            r.finish()?;
        }
        Ok(())
    }
}

/// The run's learner: for action chunks of length h its actions are h env actions wide and its
/// discount is γ^h (one chunk is one decision).
pub(crate) fn make_agent(cfg: &RunConfig, spec: &EnvSpec, device: &Device) -> Result<Box<dyn Agent>, LearnError> {
    let dims = (spec.obs_dim(), spec.priv_dim(), cfg.train.chunk * spec.action_dim());
    Ok(algo::make_dims(&agent_config(cfg), dims, device))
}

/// The learner's config of a run: the algorithm's table, with γ^h for action chunks of length h.
pub fn agent_config(cfg: &RunConfig) -> LearnerConfig {
    let h = cfg.train.chunk;
    let mut out = match cfg.algo_config.gamma() {
        Some(g) if h > 1 => cfg.algo_config.clone().with_gamma(g.powi(h as i32)),
        _ => cfg.algo_config.clone(),
    };
    if let LearnerConfig::Sac(c) = &mut out {
        c.seeds = cfg.train.seeds;
    }
    out
}

/// The discount of the reward sums and returns-to-go stored with transitions. A learner
/// without γ (BC) reads neither: they are kept undiscounted rather than given a made-up γ.
fn undiscounted_without_gamma(gamma: Option<f32>) -> f32 {
    gamma.unwrap_or(1.0)
}

/// Puts the policy of the run in `from` (its latest checkpoint) into `agent` and returns that
/// run's observation normalizer, frozen: fine-tuning keeps the statistics the policy was trained
/// with ([FBC]'s §3.5 found that recomputing them on its own rollouts hurt).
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
    if run.train.chunk != cfg.train.chunk {
        return Err(bad(format!("its train.chunk is {}, this run's {}", run.train.chunk, cfg.train.chunk)));
    }
    let ck = checkpoint_dir(from).map_err(named)?;
    agent.start_from(&run.algo_config, &ck)?;
    if cfg.train.refit_normalizer {
        if !run.train.normalize_obs {
            return Err(bad("train.refit_normalizer: that run did not normalize its observations".into()));
        }
        // Fresh statistics, fitted on this run's dataset as a run from scratch fits them.
        return Ok(Normalizer::new(wgrl_envs::spec(&cfg.env)?.obs_dim(), true, &devices.plain));
    }
    let mut norm = Normalizer::from_state(&Progress::read(&ck).map_err(named)?.normalizer, &devices.plain);
    norm.frozen = true;
    Ok(norm)
}

/// The run directories of the agents of a `train.seeds` > 1 run (`seed-<k>/`); none for one agent.
fn agent_dirs(dir: &Path, seeds: usize) -> impl Iterator<Item = PathBuf> + '_ {
    (0..seeds).filter(move |_| seeds > 1).map(move |k| dir.join(format!("seed-{k}")))
}

/// The mean over agents of their evaluations (one agent's as it is).
fn mean_of(agents: &[EvalResult]) -> EvalResult {
    let n = agents.len() as f64;
    let mean = |f: fn(&EvalResult) -> f64| agents.iter().map(f).sum::<f64>() / n;
    EvalResult {
        episodes: agents.iter().map(|r| r.episodes).sum(),
        return_mean: mean(|r| r.return_mean),
        return_std: mean(|r| r.return_std),
        success_rate: mean(|r| r.success_rate),
        readback_bytes: agents.iter().map(|r| r.readback_bytes).sum(),
        records: Vec::new(),
    }
}

fn write_summary(dir: &Path, summary: &Summary) -> Result<(), LearnError> {
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(summary).expect("JSON");
    wgrl_engine::write_atomic(&path, text.as_bytes()).map_err(|e| LearnError::file(&path, e))
}

/// Appends one line to `path` (its directory made first).
fn append_line(path: &Path, line: &str) -> Result<(), LearnError> {
    let dir = path.parent().expect("a file in a directory");
    std::fs::create_dir_all(dir).map_err(|e| LearnError::file(dir, e))?;
    let mut f =
        std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| LearnError::file(path, e))?;
    writeln!(f, "{line}").map_err(|e| LearnError::file(path, e))
}

/// Drops the lines of `metrics.jsonl` written after the checkpoint a run resumes from (a run
/// killed between checkpoints logged them, and logs them again), so every update is logged once.
fn keep_metrics_up_to(path: &Path, at: &Progress) -> Result<(), LearnError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l).is_ok_and(|m| {
                m["updates"].as_u64().is_some_and(|u| u <= at.updates)
                    && m["env_steps"].as_u64().is_some_and(|e| e <= at.env_steps)
            })
        })
        .map(|l| format!("{l}\n"))
        .collect();
    if kept.len() != text.len() {
        wgrl_engine::write_atomic(path, kept.as_bytes()).map_err(|e| LearnError::file(path, e))?;
    }
    Ok(())
}

/// The indices of the rows flagged 1 in `flags` (`[rows]`; one readback), if any.
fn flagged_rows(flags: &Tensor<1>, device: &Device) -> Option<Tensor<1, Int>> {
    let flags = flags.clone().into_data().try_into_vec::<f32>().expect("f32 flags");
    let idx: Vec<i64> = (0..flags.len() as i64).filter(|&i| flags[i as usize] > 0.5).collect();
    (!idx.is_empty()).then(|| Tensor::from_data(TensorData::new(idx.clone(), [idx.len()]), device))
}
