//! `wgrl train` and `wgrl eval`: a learner on an env, online, offline or offline-to-online, into a
//! run directory; and deterministic evaluation of a run's checkpoint.

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use wgrl_engine::{Backend, BackendKind};
use wgrl_learn::algo::Algo;
use wgrl_learn::train::{evaluate_checkpoint_on, Observer, RunConfig, Trainer};

#[derive(clap::Args)]
pub struct TrainArgs {
    #[arg(long)]
    env: String,
    /// sac, rlpd, cql, calql, iql, td3bc, bc, fbc or diffusion.
    #[arg(long)]
    algo: String,
    /// A TOML file with `[train]` and `[<algo>]` tables (see configs/).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Online env steps (overrides train.env_steps).
    #[arg(long)]
    steps: Option<u64>,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    num_envs: Option<usize>,
    /// Independent agents trained in this one process as one batched computation (SAC online
    /// from scratch; overrides train.seeds; their results in <out>/seed-<k>/).
    #[arg(long)]
    seeds: Option<usize>,
    /// cpu, gpu or auto (default: WGRL_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// The run directory.
    #[arg(long, default_value = "runs/latest")]
    out: PathBuf,
    /// Continue the run in this directory from its last checkpoint.
    #[arg(long)]
    resume: Option<PathBuf>,
}

struct Bar {
    bar: ProgressBar,
    stop: Arc<AtomicBool>,
    phase: String,
}

impl Observer for Bar {
    fn progress(&mut self, phase: &str, done: u64, total: u64, line: &str) {
        if self.phase != phase {
            self.phase = phase.into();
            self.bar.set_length(total);
            self.bar.reset_elapsed();
            self.bar.set_prefix(phase.to_string());
        }
        self.bar.set_position(done);
        self.bar.set_message(line.to_string());
    }
    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// The simulation backend of a run, chosen as everywhere in wgrl (`auto`: a hardware GPU if
/// there is one, else the CPU); the learners follow it (burn's wgpu backend on the same device,
/// or flex on the CPU).
fn backend(arg: Option<&str>) -> Result<Backend> {
    Ok(Backend::select(BackendKind::resolve(arg.map(str::parse).transpose()?)?)?)
}

pub fn train(args: TrainArgs) -> Result<()> {
    let algo: Algo = args.algo.parse()?;
    let backend = backend(args.backend.as_deref())?;
    let (mut cfg, dir, resume) = match &args.resume {
        Some(dir) => {
            if args.config.is_some() {
                bail!("--resume continues a run with its own config.json; drop --config");
            }
            // A run another process is starting has its lock before its config.json: say so.
            let cfg = wgrl_learn::train::read_run_config(dir).map_err(|e| {
                match wgrl_engine::WriteLock::take(&dir.join("train.lock"), dir) {
                    Err(busy @ wgrl_engine::Error::Busy { .. }) => anyhow::Error::from(busy),
                    _ => anyhow::Error::from(e),
                }
            })?;
            (cfg, dir.clone(), true)
        }
        None => {
            let text = match &args.config {
                Some(p) => Some(std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?),
                None => None,
            };
            let cfg =
                RunConfig::from_toml(&args.env, algo, backend.into(), text.as_deref()).with_context(|| match &args
                    .config
                {
                    Some(p) => format!("{}", p.display()),
                    None => "defaults".into(),
                })?;
            (cfg, args.out.clone(), false)
        }
    };
    if resume && (cfg.env != args.env || cfg.algo != algo) {
        bail!(
            "--resume {}: that run is {} on {}, not {} on {}",
            dir.display(),
            cfg.algo.name(),
            cfg.env,
            args.algo,
            args.env
        );
    }
    if let Some(s) = args.steps {
        cfg.train.env_steps = s;
    }
    if let Some(s) = args.seed {
        cfg.train.seed = s;
    }
    if let Some(n) = args.num_envs {
        if n == 0 {
            bail!("--num-envs must be at least 1");
        }
        cfg.train.num_envs = n;
    }
    if let Some(k) = args.seeds {
        if resume && k != cfg.train.seeds {
            bail!("--resume {}: that run trains {} agents; --seeds cannot change it", dir.display(), cfg.train.seeds);
        }
        cfg.train.seeds = k;
    }
    cfg.validate()?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)).context("installing the Ctrl-C handler")?;
    let bar = ProgressBar::new(cfg.train.env_steps.max(cfg.train.offline_updates));
    bar.set_style(
        ProgressStyle::with_template("{prefix:>7} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut observer = Bar { bar, stop, phase: String::new() };
    let mut trainer = Trainer::new(cfg, &dir, backend, resume)?;
    let summary = trainer.run(&mut observer)?;
    observer.bar.finish_and_clear();
    println!("{}", serde_json::to_string_pretty(&summary)?);
    eprintln!("run directory: {}", dir.display());
    if summary.interrupted {
        eprintln!("interrupted: checkpointed; continue with wgrl train --resume {}", dir.display());
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct EvalArgs {
    #[arg(long)]
    env: String,
    /// A run directory written by `wgrl train`.
    #[arg(long)]
    checkpoint: PathBuf,
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    #[arg(long, default_value_t = 1_000_003)]
    seed: u32,
    #[arg(long)]
    backend: Option<String>,
    /// Gaussian action noise, times half of each action's range (0: the deterministic policy, as
    /// training evaluates; as `collect --noise` perturbs a checkpoint's policy).
    #[arg(long, default_value_t = 0.0)]
    noise: f32,
    /// Also write each episode's record to this JSONL file (`eval.jsonl`): return, length,
    /// success, time to success, stalls and the initial observation.
    #[arg(long)]
    records: Option<PathBuf>,
    /// Steps without the task's stage advancing that count as a stall in the records.
    #[arg(long, default_value_t = 50)]
    stall_steps: usize,
}

pub fn eval(args: EvalArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let cfg = wgrl_learn::train::read_run_config(&args.checkpoint)?;
    // The same env, its parameters free: a policy fine-tuned at one site evaluated elsewhere.
    if wgrl_envs::parse_name(&cfg.env)?.0 != wgrl_envs::parse_name(&args.env)?.0 {
        bail!("--checkpoint {}: that run trained on '{}', not '{}'", args.checkpoint.display(), cfg.env, args.env);
    }
    let backend = backend(args.backend.as_deref())?;
    if !(args.noise >= 0.0 && args.noise.is_finite()) {
        bail!("--noise must be a non-negative number");
    }
    if args.stall_steps == 0 {
        bail!("--stall-steps must be at least 1");
    }
    let records = args.records.as_ref().map(|_| args.stall_steps);
    let r = evaluate_checkpoint_on(
        &args.checkpoint,
        Some(&args.env),
        args.episodes,
        args.seed,
        backend,
        args.noise,
        records,
    )?;
    if let Some(path) = &args.records {
        let mut lines = String::new();
        for record in &r.records {
            lines.push_str(&serde_json::to_string(record)?);
            lines.push('\n');
        }
        wgrl::write_atomic(path, lines.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    }
    let out = serde_json::json!({
        "env": args.env, "trained_on": cfg.env, "algo": cfg.algo.name(), "checkpoint": args.checkpoint,
        "eval_episodes": r.episodes, "eval_return_mean": r.return_mean, "eval_return_std": r.return_std,
        "eval_success_rate": r.success_rate, "noise": args.noise,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
