//! `wgrl dataset info PATH [--json]`: what an episode dataset holds.

use anyhow::Result;
use wgrl_learn::dataset::{read, summary};

#[derive(clap::Subcommand)]
pub enum Command {
    /// Episodes, steps, success rate and return statistics.
    Info {
        path: std::path::PathBuf,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Info { path, json } => {
            let d = read(&path)?;
            let s = summary(&d);
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                let r = &s["return"];
                println!(
                    "{}: {} episodes of {} ({} policy, noise {}), {} steps, success {:.3}, return mean {:.3} std {:.3} min {:.3} max {:.3}, {} terminated / {} truncated",
                    path.display(),
                    s["episodes"],
                    d.info.env,
                    d.info.policy,
                    d.info.noise,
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
            if let Some(damage) = &d.damage {
                eprintln!("warning: {}: damaged file: {damage}", path.display());
            }
            Ok(())
        }
    }
}
