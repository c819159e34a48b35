//! `wgrl dataset make|info|filter|annotate|relabel|merge|export`: the standard datasets of every
//! env, what an episode dataset holds, the filtered-BC / %BC filters, the stage-based dense
//! reward, hindsight relabeling, merging, and NumPy and Minari (HDF5) export.

use anyhow::{bail, Result};
use serde_json::json;
use wgrl_data::{export_minari, export_npz, filter_file, map_file, merge, read, summarize, DatasetError, Keep};
use wgrl_envs::arm::StageReward;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Makes one of an env's standard datasets (expert, medium, random, mixed: docs/datasets.md),
    /// deterministically: the same env, kind and seed give the same bytes on every machine.
    Make {
        #[arg(long)]
        env: String,
        /// expert, medium, random or mixed.
        #[arg(long)]
        kind: String,
        #[arg(long, default_value_t = 0)]
        seed: u32,
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Episodes, steps, success rate and return statistics.
    Info {
        path: std::path::PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Keeps the successful episodes (--success) or the top fraction by discounted return.
    Filter {
        path: std::path::PathBuf,
        #[arg(long, conflicts_with = "top_fraction")]
        success: bool,
        #[arg(long)]
        top_fraction: Option<f64>,
        /// Discount of the return that --top-fraction ranks by.
        #[arg(long, default_value_t = 0.99)]
        gamma: f32,
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Rewrites the rewards as [CopRL]'s stage-based dense reward (Eqs. 8-10):
    /// per stage, r = r_p + r_p r_o toward the end-effector pose where the stage ends (for the
    /// stage a failed episode ends in, the env's own sub-goal).
    Annotate {
        path: std::path::PathBuf,
        /// The stage-based dense reward (the one annotation there is; required, to be explicit).
        #[arg(long, required = true)]
        dense_stage: bool,
        #[arg(long, default_value_t = 0.25)]
        sigma: f32,
        /// Add the dense reward to the recorded one instead of replacing it.
        #[arg(long)]
        add: bool,
        /// One handover arm's end effector (a_ or b_); unset: every arm the env has, averaged
        /// (a single arm's tcp_*, or both handover arms).
        #[arg(long)]
        ee: Option<String>,
        /// The stage reward as potential-based shaping, γ·Φ(s′) − Φ(s) (with --add: the sparse
        /// reward's optimal policies unchanged), instead of the paper's positive per-step reward.
        #[arg(long)]
        potential: bool,
        /// γ of the shaping (the learner's discount).
        #[arg(long, default_value_t = 0.99, requires = "potential")]
        gamma: f32,
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Hindsight goal relabeling of a `nav` dataset ([LiReN]'s): each transition
    /// with future states of its trajectory (positives) and other trajectories' displacements
    /// (negatives) as goals, rewards and success recomputed; written as one-step episodes.
    Relabel {
        path: std::path::PathBuf,
        /// Relabeled samples per transition.
        #[arg(long, default_value_t = 2)]
        per_step: usize,
        /// Mean offset (steps) of positive goals into the future (geometric).
        #[arg(long, default_value_t = 20.0)]
        mean_offset: f64,
        /// Share of negatives.
        #[arg(long, default_value_t = 0.3)]
        negatives: f64,
        #[arg(long, default_value_t = 0)]
        seed: u32,
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Merges datasets of one env (e.g. expert demonstrations and policy rollouts) into one file;
    /// every episode keeps its policy, noise, seed and indices.
    Merge {
        #[arg(required = true, num_args = 2..)]
        paths: Vec<std::path::PathBuf>,
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Writes the episodes for readers outside Rust: `--format npz` (NumPy arrays, Minari-style
    /// observations with each episode's terminal one; `--out` is the file) or `--format minari`
    /// (Minari's HDF5 layout; `--out` is the dataset directory, given `data/main_data.hdf5`).
    Export {
        path: std::path::PathBuf,
        #[arg(long, default_value = "npz")]
        format: String,
        #[arg(long)]
        out: std::path::PathBuf,
    },
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Make { env, kind, seed, out } => make(&env, &kind, seed, &out),
        Command::Info { path, json } => {
            // Streamed: files larger than memory are fine.
            let s = summarize(&path)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                let r = &s["return"];
                println!(
                    "{}: {} episodes of {} ({} policy, noise {}), {} steps, success {:.3}, return mean {:.3} std {:.3} min {:.3} max {:.3}, {} terminated / {} truncated",
                    path.display(),
                    s["episodes"],
                    s["env"].as_str().unwrap_or(""),
                    s["policy"].as_str().unwrap_or(""),
                    // The noise is an f32: printed as one, not as its f64 widening.
                    s["noise"].as_f64().unwrap_or(0.0) as f32,
                    s["steps"],
                    s["success_rate"].as_f64().unwrap_or(0.0),
                    r["mean"].as_f64().unwrap_or(0.0),
                    r["std"].as_f64().unwrap_or(0.0),
                    r["min"].as_f64().unwrap_or(0.0),
                    r["max"].as_f64().unwrap_or(0.0),
                    s["terminated"],
                    s["truncated"],
                );
            }
            warn_damage(&path, &s["damage"].as_str().map(String::from));
            Ok(())
        }
        Command::Filter { path, success, top_fraction: fraction, gamma, out } => {
            let (keep, rule) = match (success, fraction) {
                (true, _) => (Keep::Success, "success".to_string()),
                (false, Some(f)) => {
                    (Keep::TopFraction { fraction: f, gamma }, format!("top {f} by return (gamma {gamma})"))
                }
                (false, None) => bail!("dataset filter: give --success or --top-fraction F"),
            };
            let config = |kept: usize, of: usize| json!({"filtered_from": path, "rule": rule, "episodes_in": of, "episodes_out": kept});
            let done = filter_file(&path, &out, keep, config)?;
            warn_damage(&path, &done.damage);
            println!("{}: kept {} of {} episodes ({rule}) -> {}", path.display(), done.kept, done.of, out.display());
            Ok(())
        }
        Command::Annotate { path, dense_stage: _, sigma, add, ee, potential, gamma, out } => {
            let annotation = if potential { "dense-stage-potential" } else { "dense-stage" };
            let gamma = potential.then_some(gamma);
            let config = json!({"annotated_from": path, "annotation": annotation, "sigma": sigma, "gamma": gamma, "added": add, "ee": ee});
            let reward = StageReward { sigma, arm: ee.as_deref(), shaping_gamma: gamma };
            // An episode at a time: memory stays that of one episode, whatever the file's size.
            let (n, damage) = map_file(&path, &out, &config, |run, _, mut ep| {
                let spec = wgrl_envs::spec(&run.env).map_err(|e| format_error(&path, e))?;
                let dense = reward
                    .of(spec, &ep.obs, &ep.priv_obs, ep.succeeded(), ep.terminated)
                    .map_err(|e| format_error(&path, e))?;
                for (r, x) in ep.rewards.iter_mut().zip(dense) {
                    *r = if add { *r + x } else { x };
                }
                Ok(vec![ep])
            })?;
            warn_damage(&path, &damage);
            println!(
                "{}: {n} episodes annotated (dense stage reward, sigma {sigma}) -> {}",
                path.display(),
                out.display()
            );
            Ok(())
        }
        Command::Relabel { path, per_step, mean_offset, negatives, seed, out } => {
            let cfg = wgrl_data::nav::RelabelConfig { per_step, mean_offset, negatives, seed, ..Default::default() };
            let (steps, made, reached) = relabel_file(&path, &out, cfg)?;
            println!(
                "{}: {steps} steps -> {made} relabeled transitions ({reached} reach their goal) -> {}",
                path.display(),
                out.display()
            );
            Ok(())
        }
        Command::Merge { paths, out } => {
            if paths.iter().any(|p| p == &out) {
                bail!("dataset merge: --out {} is also an input", out.display());
            }
            let (counts, notes) = merge(&paths, &out, &json!({"merged_from": paths}))?;
            for note in notes {
                eprintln!("warning: damaged file: {note}");
            }
            let parts: Vec<String> = paths.iter().zip(&counts).map(|(p, n)| format!("{} ({n})", p.display())).collect();
            println!("merged {} episodes from {} -> {}", counts.iter().sum::<usize>(), parts.join(", "), out.display());
            Ok(())
        }
        Command::Export { path, format, out } => export(&path, &format, &out),
    }
}

/// Envs per collection of a standard dataset: fixed, since it decides which episodes finish first.
const MAKE_NUM_ENVS: usize = 64;

pub(crate) fn make(env: &str, kind: &str, seed: u32, out: &std::path::Path) -> Result<()> {
    use wgrl_data::standard::{recipe, Kind};
    use wgrl_data::{collect, Recorder, RunInfo, StepEncoding};
    if out.extension().and_then(|e| e.to_str()) != Some("mcap") {
        bail!("--out {}: the dataset file must end in .mcap", out.display());
    }
    let kind: Kind = kind.parse().map_err(|e: String| anyhow::anyhow!("--kind: {e}"))?;
    let recipe = recipe(env).map_err(|e| anyhow::anyhow!("--env: {e}"))?;
    // The CPU backend: its results do not depend on the machine or its thread count.
    let backend = wgrl_engine::Backend::Cpu;
    let parts = recipe.parts(kind);
    let made_by = |part: Option<usize>| {
        json!({"wgrl dataset make": {"env": env, "kind": kind.name(), "seed": seed, "episodes": recipe.episodes,
            "part": part, "parts": parts.iter().map(|p| json!({"policy": p.policy, "noise": p.noise,
            "episodes": p.episodes, "seed": part_seed(seed, p.seed_offset)})).collect::<Vec<_>>()},
            "num_envs": MAKE_NUM_ENVS, "backend": "cpu", "wgrl": env!("CARGO_PKG_VERSION")})
    };
    let never = std::sync::atomic::AtomicBool::new(false);
    let mut files = Vec::new();
    for (i, part) in parts.iter().enumerate() {
        let path = match parts.len() {
            1 => out.to_path_buf(),
            _ => std::path::PathBuf::from(format!("{}.part{i}.mcap", out.display())),
        };
        let part_seed = part_seed(seed, part.seed_offset);
        let policy =
            crate::policy::PolicyArg::parse(part.policy, part.noise, &Default::default(), env, backend, part_seed)?;
        let mut batch = wgrl_envs::make(env, MAKE_NUM_ENVS, part_seed, backend)?;
        let info =
            RunInfo { encoding: StepEncoding::Cdr, ..RunInfo::new(batch.as_ref(), part_seed, part.policy, part.noise) };
        let mut recorder = Recorder::create(&path, info, &made_by(Some(i)))?;
        policy.with(MAKE_NUM_ENVS, |actor| {
            collect(batch.as_mut(), actor, None, false, part.episodes, &mut recorder, &never)
        })?;
        recorder.finish()?;
        files.push(path);
    }
    if files.len() > 1 {
        let merged = merge(&files, out, &made_by(None));
        for f in &files {
            let _ = std::fs::remove_file(f);
        }
        merged?;
    }
    let s = summarize(out)?;
    println!(
        "{env} {}: {} episodes, {} steps, success {:.3}, return mean {:.3} -> {}",
        kind.name(),
        s["episodes"],
        s["steps"],
        s["success_rate"].as_f64().unwrap_or(0.0),
        s["return"]["mean"].as_f64().unwrap_or(0.0),
        out.display()
    );
    Ok(())
}

/// The seed of one collection of a standard dataset: apart for every part of every kind.
fn part_seed(seed: u32, offset: u32) -> u32 {
    seed.wrapping_mul(8).wrapping_add(offset)
}

fn export(path: &std::path::Path, format: &str, out: &std::path::Path) -> Result<()> {
    if format != "npz" && format != "minari" {
        bail!("dataset export: format '{format}' is not supported (supported: npz, minari)");
    }
    let d = read(path)?;
    warn_damage(path, &d.damage);
    match format {
        "npz" => export_npz(&d, out)?,
        _ => export_minari(&d, out)?,
    }
    println!("{}: {} episodes, {} steps -> {}", path.display(), d.episodes.len(), d.steps(), out.display());
    Ok(())
}

/// An error of the dataset at `path` (what a per-episode transform refused).
fn format_error(path: &std::path::Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Format { path: path.into(), message: e.to_string() }
}

/// Hindsight relabeling of a `nav` dataset file into `out` (`wgrl dataset relabel`; rounds'
/// `relabel`), under the parameters of the env that made it. Returns the steps read, the
/// transitions written and how many of them reach their goal.
pub fn relabel_file(
    path: &std::path::Path,
    out: &std::path::Path,
    mut cfg: wgrl_data::nav::RelabelConfig,
) -> Result<(usize, usize, usize)> {
    use wgrl_data::nav::{poses, relabel_episode};
    cfg.check().map_err(anyhow::Error::msg)?;
    // Two streaming passes: every episode's poses (12 bytes a step), then each episode
    // relabeled against them.
    let mut all = Vec::new();
    let (info, _) = wgrl_data::stream(path, |_, ep| {
        all.push(poses(&ep));
        Ok(())
    })?;
    if wgrl_envs::parse_name(&info.env)?.0 != "nav" {
        bail!(
            "dataset relabel: {} holds {} episodes; relabeling is for goal-conditioned nav data",
            path.display(),
            info.env
        );
    }
    // Rewards and success are recomputed under the parameters the data was made with.
    cfg.params = wgrl_envs::configure(wgrl_envs::Nav::default(), &info.env)?.params;
    let config = json!({"relabeled_from": path, "per_step": cfg.per_step, "mean_offset": cfg.mean_offset, "negatives": cfg.negatives, "seed": cfg.seed});
    let (mut made, mut reached) = (0, 0);
    let (_, damage) = map_file(path, out, &config, |_, e, ep| {
        let relabeled = relabel_episode(e, &ep, &all, &cfg);
        made += relabeled.len();
        reached += relabeled.iter().filter(|t| t.terminated).count();
        Ok(relabeled)
    })?;
    warn_damage(path, &damage);
    let steps: usize = all.iter().map(|p| p.len() - 1).sum();
    Ok((steps, made, reached))
}

fn warn_damage(path: &std::path::Path, damage: &Option<String>) {
    if let Some(damage) = damage {
        eprintln!("warning: {}: damaged file: {damage}", path.display());
    }
}
