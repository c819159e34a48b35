//! `wgrl sweep expand|run|status` and `wgrl baselines run`: a sweep (a base config and axes over
//! envs, learners, standard datasets, seeds and any config key) expanded into an ordered list of
//! trials (`ROOT/trials.jsonl`), each run into its own directory `ROOT/<trial id>/` by a `wgrl
//! train` process of its own. A finished trial (its `summary.json` says it ran its budget) is
//! skipped; an interrupted one resumes from its last checkpoint, or starts over if it wrote none.
//! `wgrl sweep slurm` writes (and submits) the Slurm job array that runs a sweep, a trial per task.
//!
//! A sweep file:
//!
//! ```toml
//! [axes]                       # the full grid of these
//! env = ["pendulum", "drawer"]
//! algo = ["bc", "iql"]
//! dataset = ["medium", "mixed"] # standard dataset kinds (made under ROOT/datasets), or "none"
//! seed = [0, 1, 2, 3, 4]
//! "iql.expectile" = [0.7, 0.9]  # any config key: train.<key> or <algo>.<key>
//! # label = [...]              # the learner's name in the scores (default: the algo)
//! [[tied]]                     # lists zipped together, as one more axis
//! algo = ["rlpd", "calql"]
//! "train.env_steps" = [2000, 1000]
//! [base.train]                 # every trial's [train] table
//! offline_updates = 5000
//! [base.cql]                   # every cql trial's [cql] table
//! n_actions = 4
//! ```

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use wgrl_learn::algo::Algo;
use wgrl_learn::train::config::RunBackend;
use wgrl_learn::train::RunConfig;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Expands a sweep file into ROOT/trials.jsonl (checks every trial's config).
    Expand {
        sweep: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Runs trials of an expanded sweep: --index I (default: $SLURM_ARRAY_TASK_ID, then
    /// $JOB_COMPLETION_INDEX), --indices a..b (b excluded), or --all.
    Run {
        root: PathBuf,
        #[arg(long, conflicts_with_all = ["indices", "all"])]
        index: Option<usize>,
        #[arg(long, conflicts_with = "all")]
        indices: Option<String>,
        #[arg(long)]
        all: bool,
        /// cpu, gpu or auto, for every trial.
        #[arg(long, default_value = "cpu")]
        backend: String,
    },
    /// Done, interrupted, failed, started (running, or killed) and missing trials.
    Status { root: PathBuf },
    /// Writes ROOT/slurm.sh, a Slurm job array that runs the sweep a trial per task (requeued
    /// and resumed when its time runs out), and with --submit submits it with sbatch.
    Slurm(SlurmArgs),
}

#[derive(clap::Args)]
pub struct SlurmArgs {
    root: PathBuf,
    #[arg(long)]
    partition: Option<String>,
    #[arg(long)]
    gpus_per_task: Option<u32>,
    /// Also the trial's threads (`SLURM_CPUS_PER_TASK` becomes `WGRL_THREADS`).
    #[arg(long, default_value_t = 2)]
    cpus_per_task: u32,
    /// Each task's time limit, in Slurm's format (`4:00:00`, `30`, `1-00:00:00`).
    #[arg(long)]
    time: Option<String>,
    /// At most this many tasks at once (`--array=...%K`).
    #[arg(long)]
    max_parallel: Option<usize>,
    /// cpu, gpu or auto, for every trial.
    #[arg(long, default_value = "cpu")]
    backend: String,
    /// Seconds before the time limit at which a trial is told to checkpoint and stop.
    #[arg(long, default_value_t = 120)]
    warn_seconds: u32,
    /// Submits the script with sbatch and prints the job id.
    #[arg(long)]
    submit: bool,
}

/// `wgrl baselines run SUITE.toml --out ROOT`: expand, run every trial, aggregate.
#[derive(clap::Subcommand)]
pub enum Baselines {
    /// Expands SUITE into --out (or continues its expansion there), runs every trial not yet
    /// done, and aggregates the scores of the finished ones.
    Run {
        suite: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "cpu")]
        backend: String,
    },
    /// Copies the results of ROOT's finished trials (their configs, summaries, metrics and
    /// metadata; not their checkpoints, logs or datasets) with the expansion into --out: a folder
    /// small enough to commit, that `wgrl aggregate` reads as it reads ROOT, and that, copied
    /// into a run root, makes `baselines run` skip those trials.
    Export {
        root: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
}

/// What `baselines export` keeps of a finished trial: everything `wgrl aggregate` and
/// `baselines run` read of it, and what made it.
const RESULT_FILES: [&str; 6] =
    ["trial.json", "trial.toml", "config.json", "summary.json", "metrics.jsonl", "meta.json"];

/// One fully resolved trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub index: usize,
    /// A short hash of everything but the seed, then the seed: stable across expansions.
    pub id: String,
    pub env: String,
    pub algo: String,
    /// A standard dataset kind, or "none".
    pub dataset: String,
    /// The learner's name in the scores (the `label` axis; default: the algo).
    pub label: String,
    pub seed: u64,
    /// The `wgrl train --config` file, without the dataset path (filled in at run time).
    pub config: String,
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Expand { sweep, out } => {
            let trials = expand_file(&sweep, &out)?;
            println!("{} trials -> {}", trials.len(), out.join("trials.jsonl").display());
            Ok(())
        }
        Command::Run { root, index, indices, all, backend } => {
            let trials = read_trials(&root)?;
            let range = match (index, indices, all) {
                (_, _, true) => 0..trials.len(),
                (Some(i), _, _) => i..i + 1,
                (None, Some(r), _) => parse_range(&r)?,
                (None, None, false) => {
                    let i = ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"]
                        .iter()
                        .find_map(|v| std::env::var(v).ok())
                        .context("sweep run: give --index, --indices or --all (or set SLURM_ARRAY_TASK_ID)")?;
                    let i: usize = i.trim().parse().with_context(|| format!("task index '{i}'"))?;
                    i..i + 1
                }
            };
            if range.end > trials.len() {
                bail!(
                    "sweep run: {} has {} trials; index {} is past them",
                    root.display(),
                    trials.len(),
                    range.end - 1
                );
            }
            run_trials(&root, &trials[range], &backend)
        }
        Command::Status { root } => {
            let trials = read_trials(&root)?;
            let mut counts = BTreeMap::new();
            for t in &trials {
                let dir = root.join(&t.id);
                let state = trial_state(&dir);
                *counts.entry(state).or_insert(0usize) += 1;
                if state != "done" {
                    let why = match state {
                        "failed" => format!(": {}", last_line(&dir.join("train.log"))),
                        _ => String::new(),
                    };
                    println!(
                        "{:>5} {} {} {} {} seed {}: {state}{why}",
                        t.index, t.id, t.env, t.algo, t.dataset, t.seed
                    );
                }
            }
            let summary: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
            println!("{} trials: {}", trials.len(), summary.join(", "));
            Ok(())
        }
        Command::Slurm(args) => slurm(args),
    }
}

/// `wgrl sweep slurm`: the job-array script, and its submission.
fn slurm(a: SlurmArgs) -> Result<()> {
    let trials = read_trials(&a.root)?;
    if a.gpus_per_task.is_some() && a.backend == "cpu" {
        bail!("--gpus-per-task with --backend cpu would run nothing on the GPUs; give --backend gpu");
    }
    if !["cpu", "gpu", "auto"].contains(&a.backend.as_str()) {
        bail!("--backend {}: expected cpu, gpu or auto", a.backend);
    }
    if a.max_parallel == Some(0) || a.cpus_per_task == 0 {
        bail!("--max-parallel and --cpus-per-task must be at least 1");
    }
    let root = std::fs::canonicalize(&a.root).with_context(|| format!("{}", a.root.display()))?;
    let logs = root.join("slurm");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let exe = std::env::current_exe().context("finding the wgrl binary")?;
    let quote = |p: &Path| format!("'{}'", p.display().to_string().replace('\'', "'\\''"));
    let name = root.file_name().map_or("sweep".into(), |n| n.to_string_lossy().to_string());
    let mut directives = vec![
        format!("--job-name=wgrl-{name}"),
        format!("--array=0-{}{}", trials.len() - 1, a.max_parallel.map_or(String::new(), |k| format!("%{k}"))),
        format!("--output={}/%A_%a.out", logs.display()),
        "--open-mode=append".into(),
        format!("--cpus-per-task={}", a.cpus_per_task),
        "--requeue".into(),
        format!("--signal=B:USR1@{}", a.warn_seconds),
    ];
    directives.extend(a.partition.map(|p| format!("--partition={p}")));
    directives.extend(a.gpus_per_task.map(|g| format!("--gpus-per-task={g}")));
    directives.extend(a.time.map(|t| format!("--time={t}")));
    let script = format!(
        r#"#!/bin/bash
# Written by `wgrl sweep slurm` for the {n} trials of {root}: a task per trial.
{directives}
set -u
# Slurm sends USR1 {warn} s before the time limit: the trial checkpoints and stops, and the task
# goes back in the queue, where `sweep run` resumes it from that checkpoint.
on_warning() {{
    kill -TERM "$pid" 2>/dev/null
    wait "$pid"
    scontrol requeue "${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
    exit 0
}}
trap on_warning USR1
{exe} sweep run {qroot} --backend {backend} &
pid=$!
wait "$pid"
"#,
        n = trials.len(),
        root = root.display(),
        directives = directives.iter().map(|d| format!("#SBATCH {d}")).collect::<Vec<_>>().join("\n"),
        warn = a.warn_seconds,
        exe = quote(&exe),
        qroot = quote(&root),
        backend = a.backend,
    );
    let path = root.join("slurm.sh");
    wgrl::write_atomic(&path, script.as_bytes())?;
    println!("{} ({} tasks)", path.display(), trials.len());
    if a.submit {
        let out = std::process::Command::new("sbatch")
            .arg("--parsable")
            .arg(&path)
            .output()
            .context("running sbatch (is this a Slurm login node?)")?;
        if !out.status.success() {
            bail!("sbatch {}: {}", path.display(), String::from_utf8_lossy(&out.stderr).trim());
        }
        let id = String::from_utf8_lossy(&out.stdout).trim().to_string();
        println!("submitted job {id}; logs in {}", logs.display());
    }
    Ok(())
}

pub fn baselines(command: Baselines) -> Result<()> {
    match command {
        Baselines::Run { suite, out, backend } => {
            let trials = expand_file(&suite, &out)?;
            let ran = run_trials(&out, &trials, &backend);
            // The scores of what finished, also when some trials failed.
            crate::aggregate::run(crate::aggregate::Args::new(out))?;
            ran
        }
        Baselines::Export { root, out } => export(&root, &out),
    }
}

fn export(root: &Path, out: &Path) -> Result<()> {
    let trials = read_trials(root)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // `wgrl aggregate ROOT` searches ROOT's subfolders: an export inside it would count twice.
    if out.canonicalize()?.starts_with(root.canonicalize()?) {
        let _ = std::fs::remove_dir(out); // made just now, if it is empty
        bail!("--out {} is inside {}: give a folder outside the run root", out.display(), root.display());
    }
    wgrl::write_atomic(&out.join("trials.jsonl"), &std::fs::read(root.join("trials.jsonl"))?)?;
    let mut exported = 0;
    for t in trials.iter().filter(|t| trial_state(&root.join(&t.id)) == "done") {
        let (from, to) = (root.join(&t.id), out.join(&t.id));
        std::fs::create_dir_all(&to).with_context(|| format!("creating {}", to.display()))?;
        for name in RESULT_FILES {
            let file = from.join(name);
            if file.is_file() {
                let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
                wgrl::write_atomic(&to.join(name), &bytes)?;
            }
        }
        exported += 1;
    }
    println!("{exported} of {} trials finished; their results are in {}", trials.len(), out.display());
    Ok(())
}

fn parse_range(text: &str) -> Result<std::ops::Range<usize>> {
    let (a, b) = text.split_once("..").with_context(|| format!("--indices {text}: expected a..b"))?;
    let (a, b): (usize, usize) = (a.trim().parse()?, b.trim().parse()?);
    if a >= b {
        bail!("--indices {text}: empty range");
    }
    Ok(a..b)
}

/// The last non-empty line of a log (a failed trial's error), or a note that there is none.
fn last_line(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("(no log)").trim().to_string()
}

/// done, interrupted (stopped by a signal, resumable), failed (its `wgrl train` exited with an
/// error), started (running, or killed) or missing.
fn trial_state(dir: &Path) -> &'static str {
    let meta: Option<serde_json::Value> =
        std::fs::read_to_string(dir.join("meta.json")).ok().and_then(|t| serde_json::from_str(&t).ok());
    match summary_of(dir) {
        Some(s) if !s.interrupted => "done",
        Some(_) => "interrupted",
        // Ended other than with exit code 0: an error, or a signal (no code).
        None if meta.is_some_and(|m| m.get("ended").is_some() && m["exit"].as_i64() != Some(0)) => "failed",
        None if dir.exists() => "started",
        None => "missing",
    }
}

/// The trial's `summary.json`, where it has one.
fn summary_of(dir: &Path) -> Option<wgrl_learn::train::Summary> {
    std::fs::read_to_string(dir.join("summary.json")).ok().and_then(|t| serde_json::from_str(&t).ok())
}

/// Expands `sweep` into `out/trials.jsonl`; an existing expansion must be the same one (so a
/// rerun continues it rather than renumbering its trials).
fn expand_file(sweep: &Path, out: &Path) -> Result<Vec<Trial>> {
    let text = std::fs::read_to_string(sweep).with_context(|| format!("reading {}", sweep.display()))?;
    let trials = expand(&text).with_context(|| format!("{}", sweep.display()))?;
    let lines: String = trials.iter().map(|t| serde_json::to_string(t).expect("JSON") + "\n").collect();
    let path = out.join("trials.jsonl");
    if let Ok(old) = std::fs::read_to_string(&path) {
        if old != lines {
            bail!("{}: holds another expansion; give a new --out, or remove it to start over", path.display());
        }
        return Ok(trials);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    wgrl::write_atomic(&path, lines.as_bytes())?;
    Ok(trials)
}

fn read_trials(root: &Path) -> Result<Vec<Trial>> {
    let path = root.join("trials.jsonl");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {} (run sweep expand)", path.display()))?;
    text.lines()
        .enumerate()
        .map(|(i, l)| serde_json::from_str(l).with_context(|| format!("{}: line {}", path.display(), i + 1)))
        .collect()
}

/// The trials of a sweep file, in order: the grid of `[axes]` (in the order written, the last
/// axis varying fastest) and each `[[tied]]` group as one more axis.
pub fn expand(text: &str) -> Result<Vec<Trial>> {
    let mut doc: toml::Table = text.parse().map_err(|e: toml::de::Error| anyhow::anyhow!("{}", e.message()))?;
    let take_table = |doc: &mut toml::Table, key: &str| -> Result<toml::Table> {
        match doc.remove(key) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(t)) => Ok(t),
            Some(_) => bail!("{key}: expected a table"),
        }
    };
    let axes_table = take_table(&mut doc, "axes")?;
    let base = take_table(&mut doc, "base")?;
    let tied = match doc.remove("tied") {
        None => Vec::new(),
        Some(toml::Value::Array(a)) => a,
        Some(_) => bail!("tied: expected [[tied]] tables"),
    };
    if let Some(key) = doc.keys().next() {
        bail!("unknown key '{key}' (expected [axes], [[tied]] and [base.*])");
    }
    // Each axis: a list of assignments (key, value) per point.
    let mut axes: Vec<Vec<Vec<(String, toml::Value)>>> = Vec::new();
    for (key, v) in axes_table {
        let toml::Value::Array(values) = v else { bail!("axes.{key}: expected a list") };
        if values.is_empty() {
            bail!("axes.{key}: empty list");
        }
        axes.push(values.into_iter().map(|x| vec![(key.clone(), x)]).collect());
    }
    for (i, group) in tied.into_iter().enumerate() {
        let toml::Value::Table(group) = group else { bail!("tied[{i}]: expected a table") };
        let mut len = None;
        let mut columns = Vec::new();
        for (key, v) in group {
            let toml::Value::Array(values) = v else { bail!("tied[{i}].{key}: expected a list") };
            if *len.get_or_insert(values.len()) != values.len() {
                bail!("tied[{i}]: its lists differ in length ({key} has {})", values.len());
            }
            columns.push((key, values));
        }
        let n = len.unwrap_or(0);
        axes.push((0..n).map(|j| columns.iter().map(|(k, vs)| (k.clone(), vs[j].clone())).collect()).collect());
    }
    let mut points: Vec<Vec<(String, toml::Value)>> = vec![Vec::new()];
    for axis in &axes {
        points = points.iter().flat_map(|p| axis.iter().map(move |a| [p.clone(), a.clone()].concat())).collect();
    }
    points.iter().enumerate().map(|(index, p)| resolve(index, p, &base)).collect()
}

fn resolve(index: usize, point: &[(String, toml::Value)], base: &toml::Table) -> Result<Trial> {
    let get = |name: &str| point.iter().rev().find(|(k, _)| k == name).map(|(_, v)| v.clone());
    let text = |name: &str| -> Result<String> {
        match get(name) {
            Some(toml::Value::String(s)) => Ok(s),
            Some(v) => bail!("trial {index}: {name} = {v}: expected a string"),
            None => bail!("trial {index}: no {name} (give it an axis)"),
        }
    };
    let (env, algo) = (text("env")?, text("algo")?);
    let label = match get("label") {
        None => algo.clone(),
        Some(_) => text("label")?,
    };
    let parsed: Algo = algo.parse().map_err(|e| anyhow::anyhow!("trial {index}: {e}"))?;
    let dataset = match get("dataset") {
        None => "none".to_string(),
        Some(_) => text("dataset")?,
    };
    if dataset != "none" {
        dataset.parse::<wgrl_data::standard::Kind>().map_err(|e| anyhow::anyhow!("trial {index}: dataset: {e}"))?;
    }
    let seed = match get("seed") {
        None => 0,
        Some(toml::Value::Integer(s)) if s >= 0 => s as u64,
        Some(v) => bail!("trial {index}: seed = {v}: expected a non-negative integer"),
    };
    // [train] and [<algo>]: the base tables, then the point's keys for them.
    let mut tables: BTreeMap<String, toml::Table> = BTreeMap::new();
    for name in ["train", algo.as_str()] {
        if let Some(toml::Value::Table(t)) = base.get(name) {
            tables.insert(name.to_string(), t.clone());
        }
    }
    for (key, value) in point {
        if let Some((table, field)) = key.split_once('.') {
            // Another learner's keys do not apply to this trial.
            if table == "train" || table == algo {
                tables.entry(table.to_string()).or_default().insert(field.to_string(), value.clone());
            } else if table.parse::<Algo>().is_err() {
                bail!("axis {key}: '{table}' is neither train nor a learner");
            }
        } else if !["env", "algo", "dataset", "seed", "label"].contains(&key.as_str()) {
            bail!("axis {key}: expected env, algo, dataset, seed, label, train.<key> or <algo>.<key>");
        }
    }
    if let Some(train) = tables.get("train") {
        for reserved in ["dataset", "seed"] {
            if train.contains_key(reserved) {
                bail!("train.{reserved}: set by the sweep (the dataset and seed axes)");
            }
        }
    }
    let config = toml::to_string(&tables).expect("TOML");
    // Checked now, with a stand-in dataset, so that a bad key fails the expansion, not trial 57.
    let check = with_dataset(&config, (dataset != "none").then_some(Path::new("check.mcap")));
    RunConfig::from_toml(&env, parsed, RunBackend::Cpu, Some(&check))
        .map_err(|e| anyhow::anyhow!("trial {index}: {e}"))?;
    let id = format!("{}-s{seed}", wgrl::short_hash(&format!("{env}\n{algo}\n{label}\n{dataset}\n{config}")));
    Ok(Trial { index, id, env, algo, dataset, label, seed, config })
}

/// The trial's config with `train.dataset` set.
fn with_dataset(config: &str, dataset: Option<&Path>) -> String {
    let mut table: toml::Table = config.parse().expect("the sweep wrote it");
    if let Some(path) = dataset {
        let train = table.entry("train").or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(t) = train {
            t.insert("dataset".into(), toml::Value::String(path.display().to_string()));
        }
    }
    toml::to_string(&table).expect("TOML")
}

/// Runs `trials` in order; a failed trial does not stop the others, and the error at the end
/// names every one that failed. SIGINT or SIGTERM (Ctrl-C, `scancel`, the Slurm script's
/// warning before the time limit) is passed on to the running trial, which checkpoints and
/// stops; no further trial starts, and the error says so.
fn run_trials(root: &Path, trials: &[Trial], backend: &str) -> Result<()> {
    ctrlc::set_handler(|| {
        STOP.store(true, Ordering::SeqCst);
        let pid = CHILD.load(Ordering::SeqCst);
        if pid != 0 {
            // The trial may not share our process group (a signal sent to this process alone).
            let _ = std::process::Command::new("kill").args(["-TERM", &pid.to_string()]).status();
        }
    })
    .context("installing the signal handler")?;
    let mut failed = Vec::new();
    for (k, t) in trials.iter().enumerate() {
        if let Err(e) = run_trial(root, t, backend) {
            eprintln!("error: {e:#}");
            failed.push(t.index.to_string());
        }
        if STOP.load(Ordering::SeqCst) {
            bail!("interrupted: trial {} checkpointed, {} trials not started", t.index, trials.len() - k - 1);
        }
    }
    match failed.len() {
        0 => Ok(()),
        n => bail!("{n} of {} trials failed: {} (see `wgrl sweep status`)", trials.len(), failed.join(", ")),
    }
}

/// Set by a signal: no further trial starts.
static STOP: AtomicBool = AtomicBool::new(false);
/// The running trial's process id (0: none), for passing a signal on.
static CHILD: AtomicU32 = AtomicU32::new(0);

/// Runs one trial (if it has not finished) by a `wgrl train` process of its own.
fn run_trial(root: &Path, t: &Trial, backend: &str) -> Result<()> {
    let dir = root.join(&t.id);
    if trial_state(&dir) == "done" {
        return Ok(());
    }
    // `ROOT/<trial id>.lock`: two tasks given the same index (a requeue racing the old task, a
    // mistyped array) cannot interleave in the trial's directory.
    let _lock = wgrl_engine::WriteLock::beside(&dir).with_context(|| format!("trial {} ({})", t.index, t.id))?;
    let mut exe = std::env::current_exe().context("finding the wgrl binary")?;
    // Rebuilt while a long sweep runs, the binary's old file is gone: Linux then names it
    // "<path> (deleted)", and the new build at <path> runs the remaining trials.
    if let Some(path) = exe.to_str().and_then(|p| p.strip_suffix(" (deleted)")) {
        exe = PathBuf::from(path);
    }
    let mut cmd = std::process::Command::new(&exe);
    let resume = wgrl_learn::train::checkpoint_dir(&dir).is_ok();
    if resume {
        cmd.args(["train", "--env", &t.env, "--algo", &t.algo, "--backend", backend, "--resume"]).arg(&dir);
    } else {
        let _ = std::fs::remove_dir_all(&dir);
        let dataset = match t.dataset.as_str() {
            "none" => None,
            kind => Some(standard_dataset(root, &t.env, kind)?),
        };
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        // What `wgrl aggregate` names the learner by.
        wgrl::write_atomic(&dir.join("trial.json"), serde_json::to_string_pretty(t)?.as_bytes())?;
        let config = dir.join("trial.toml");
        wgrl::write_atomic(&config, with_dataset(&t.config, dataset.as_deref()).as_bytes())?;
        cmd.args(["train", "--env", &t.env, "--algo", &t.algo, "--backend", backend, "--seed", &t.seed.to_string()])
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(&dir);
    }
    eprintln!(
        "trial {} ({}): {} {} {} seed {}{}",
        t.index,
        t.id,
        t.env,
        t.algo,
        t.dataset,
        t.seed,
        if resume { ", resumed" } else { "" }
    );
    let env_of = |names: [&str; 2]| names.iter().find_map(|v| std::env::var(v).ok());
    let (job, task) =
        (env_of(["SLURM_JOB_ID", "SLURM_ARRAY_JOB_ID"]), env_of(["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"]));
    let mut meta = serde_json::json!({
        "wgrl": env!("CARGO_PKG_VERSION"),
        "host": wgrl_engine::lock::host(),
        "backend": backend,
        // The GPUs a scheduler gave the task (wgrl picks the adapter on the first).
        "cuda_visible_devices": std::env::var("CUDA_VISIBLE_DEVICES").ok(),
        "job": job,
        "task": task,
        "resumed": resume,
        "started": unix_seconds(),
    });
    wgrl::write_atomic(&dir.join("meta.json"), serde_json::to_string_pretty(&meta)?.as_bytes())?;
    // The trial's own log: what `wgrl train` printed, appended across resumes.
    let log = std::fs::OpenOptions::new().create(true).append(true).open(dir.join("train.log"))?;
    // Threads follow the scheduler's allotment.
    if let (Ok(c), Err(_)) = (std::env::var("SLURM_CPUS_PER_TASK"), std::env::var("WGRL_THREADS")) {
        cmd.env("WGRL_THREADS", c);
    }
    let mut child = cmd.stdout(log.try_clone()?).stderr(log).spawn().context("starting wgrl train")?;
    CHILD.store(child.id(), Ordering::SeqCst);
    let status = child.wait().context("waiting for wgrl train");
    CHILD.store(0, Ordering::SeqCst);
    let status = status?;
    meta["ended"] = unix_seconds().into();
    meta["adapter"] = summary_of(&dir).map(|s| s.adapter).into();
    meta["exit"] = status.code().into();
    wgrl::write_atomic(&dir.join("meta.json"), serde_json::to_string_pretty(&meta)?.as_bytes())?;
    if !status.success() {
        bail!("trial {} ({}) failed: {status}; its directory is {}", t.index, t.id, dir.display());
    }
    Ok(())
}

fn unix_seconds() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// `ROOT/datasets/<env>-<kind>.mcap`, made (seed 0) if it is not there yet.
pub(crate) fn standard_dataset(root: &Path, env: &str, kind: &str) -> Result<PathBuf> {
    let path = root.join("datasets").join(format!("{env}-{kind}.mcap"));
    if !path.exists() {
        std::fs::create_dir_all(root.join("datasets"))?;
        // Made under a name of this process's own, then renamed: tasks of a cluster array that
        // need the same dataset at once each make the same bytes, and none sees a partial file.
        let tmp = root.join("datasets").join(format!("{env}-{kind}.{}.mcap", std::process::id()));
        crate::dataset::make(env, kind, 0, &tmp)?;
        std::fs::rename(&tmp, &path).with_context(|| format!("renaming to {}", path.display()))?;
    }
    Ok(path)
}
