//! `wgrl dataset info|filter|annotate|relabel|merge|export`: what an episode dataset holds, the
//! filtered-BC / %BC filters, the stage-based dense reward, hindsight relabeling, merging, and
//! NumPy and Minari (HDF5) export.

use anyhow::{bail, Result};
use serde_json::json;
use wgrl_data::{export_minari, export_npz, merge, read, successful, summarize, top_fraction, write};
use wgrl_envs::arm::dense_stage_rewards;

#[derive(clap::Subcommand)]
pub enum Command {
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
    /// per stage, r = r_p + r_p r_o toward the end-effector pose where the stage ends.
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
        /// Which end effector: "" (tcp_*), or a_ / b_ for a handover arm.
        #[arg(long, default_value = "")]
        ee: String,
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
            let d = read(&path)?;
            warn_damage(&path, &d.damage);
            let (kept, rule) = match (success, fraction) {
                (true, _) => (successful(&d.episodes), "success".to_string()),
                (false, Some(f)) => (
                    top_fraction(&d.episodes, f, gamma).map_err(anyhow::Error::msg)?,
                    format!("top {f} by return (gamma {gamma})"),
                ),
                (false, None) => bail!("dataset filter: give --success or --top-fraction F"),
            };
            let config = json!({"filtered_from": path, "rule": rule, "episodes_in": d.episodes.len(), "episodes_out": kept.len()});
            let n = kept.len();
            write(&out, &d.info, kept, &config)?;
            println!("{}: kept {n} of {} episodes ({rule}) -> {}", path.display(), d.episodes.len(), out.display());
            Ok(())
        }
        Command::Annotate { path, dense_stage: _, sigma, add, ee, out } => {
            let d = read(&path)?;
            warn_damage(&path, &d.damage);
            let spec = wgrl_envs::spec(&d.info.env)?;
            let mut episodes = d.episodes.clone();
            for ep in &mut episodes {
                let dense = dense_stage_rewards(spec, &ep.obs, &ep.priv_obs, sigma, &ee).map_err(anyhow::Error::msg)?;
                for (r, x) in ep.rewards.iter_mut().zip(dense) {
                    *r = if add { *r + x } else { x };
                }
            }
            let config =
                json!({"annotated_from": path, "annotation": "dense-stage", "sigma": sigma, "added": add, "ee": ee});
            write(&out, &d.info, episodes, &config)?;
            println!(
                "{}: {} episodes annotated (dense stage reward, sigma {sigma}) -> {}",
                path.display(),
                d.episodes.len(),
                out.display()
            );
            Ok(())
        }
        Command::Relabel { path, per_step, mean_offset, negatives, seed, out } => {
            let d = read(&path)?;
            warn_damage(&path, &d.damage);
            if d.info.env != "nav" {
                bail!(
                    "dataset relabel: {} holds {} episodes; relabeling is for goal-conditioned nav data",
                    path.display(),
                    d.info.env
                );
            }
            let cfg = wgrl_data::nav::RelabelConfig { per_step, mean_offset, negatives, seed };
            let relabeled = wgrl_data::nav::relabel(&d.episodes, &cfg).map_err(anyhow::Error::msg)?;
            let reached = relabeled.iter().filter(|e| e.terminated).count();
            let n = relabeled.len();
            let config = json!({"relabeled_from": path, "per_step": per_step, "mean_offset": mean_offset, "negatives": negatives, "seed": seed});
            write(&out, &d.info, relabeled, &config)?;
            println!(
                "{}: {} steps -> {n} relabeled transitions ({reached} reach their goal) -> {}",
                path.display(),
                d.steps(),
                out.display()
            );
            Ok(())
        }
        Command::Merge { paths, out } => {
            if paths.iter().any(|p| p == &out) {
                bail!("dataset merge: --out {} is also an input", out.display());
            }
            let (counts, notes) = merge(&paths, &out)?;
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

fn warn_damage(path: &std::path::Path, damage: &Option<String>) {
    if let Some(damage) = damage {
        eprintln!("warning: {}: damaged file: {damage}", path.display());
    }
}
