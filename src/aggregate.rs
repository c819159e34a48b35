//! `wgrl aggregate RUN_ROOT`: every finished run under a directory (each `wgrl train` run
//! directory with a `summary.json`) into a long-format `scores.csv`, per-cell statistics over
//! seeds, and per-learner aggregates over envs (IQM of normalized scores with a stratified
//! bootstrap CI, optimality gap, probability of improvement), with `baselines.md` to read.

use anyhow::{bail, Context, Result};
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use wgrl::stats::{bootstrap_ci, bootstrap_ci_pair, iqm, mean, optimality_gap, pooled, probability_of_improvement};
use wgrl_learn::train::Summary;

#[derive(clap::Args)]
pub struct Args {
    /// The directory holding the run directories (searched recursively).
    root: PathBuf,
    /// Where scores.csv and baselines.md go (default: ROOT).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Bootstrap resamples per interval.
    #[arg(long, default_value_t = 2000)]
    reps: u32,
    /// Seed of the bootstrap (the same runs and seed give the same intervals).
    #[arg(long, default_value_t = 0)]
    seed: u32,
}

impl Args {
    /// Everything under `root`, into `root`, with the default bootstrap.
    pub fn new(root: PathBuf) -> Self {
        Self { root, out: None, reps: 2000, seed: 0 }
    }
}

/// One finished run.
#[derive(Clone, Debug)]
pub struct Score {
    pub env: String,
    pub learner: String,
    pub dataset: String,
    /// A short hash of the run's resolved config without its seed and dataset path: runs of one
    /// cell share it (a sweep over a config key makes several per learner and dataset).
    pub config: String,
    pub seed: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub ret: f64,
    pub success: f64,
    /// 100 · (score − random) / (expert − random), the score being the success rate or, where
    /// the env has no success, the return.
    pub normalized: f64,
    pub wall_seconds: f64,
    /// The run directory, relative to the root aggregated.
    pub run: String,
    /// Normalized score at each evaluation (`metrics.jsonl`), against env steps for a run
    /// with an online phase, else against updates.
    pub curve: Vec<(f64, f64)>,
}

/// env, learner, dataset, config.
type Cell = (String, String, String, String);

pub fn run(args: Args) -> Result<()> {
    let scores = read_runs(&args.root)?;
    if scores.is_empty() {
        bail!("{}: no finished run (a directory with summary.json and config.json) under it", args.root.display());
    }
    let out = args.out.clone().unwrap_or_else(|| args.root.clone());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    wgrl::write_atomic(&out.join("scores.csv"), scores_csv(&scores).as_bytes())?;
    let md = report(&scores, args.reps, args.seed);
    wgrl::write_atomic(&out.join("baselines.md"), md.as_bytes())?;
    let plots = plots(&scores, args.reps, args.seed);
    let n = plots.len();
    for (name, canvas) in plots {
        canvas.write_png(&out.join(name))?;
    }
    println!(
        "{} runs -> {}, {} and {n} PNG plots",
        scores.len(),
        out.join("scores.csv").display(),
        out.join("baselines.md").display()
    );
    Ok(())
}

/// Every run directory under `root` that has finished (an interrupted run is left out, with a
/// line saying so).
pub fn read_runs(root: &Path) -> Result<Vec<Score>> {
    let mut dirs = Vec::new();
    find_runs(root, &mut dirs)?;
    dirs.sort();
    let mut scores = Vec::new();
    for d in &dirs {
        match read_run(d, root)? {
            Some(s) => scores.push(s),
            None => eprintln!("{}: interrupted, left out (resume it to count it)", d.display()),
        }
    }
    Ok(scores)
}

fn find_runs(dir: &Path, found: &mut Vec<PathBuf>) -> Result<()> {
    if dir.join("summary.json").is_file() {
        found.push(dir.to_path_buf());
        return Ok(());
    }
    let entries = std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))?;
    for entry in entries {
        let path = entry?.path();
        if path.is_dir() {
            find_runs(&path, found)?;
        }
    }
    Ok(())
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}

fn read_run(dir: &Path, root: &Path) -> Result<Option<Score>> {
    let path = dir.join("summary.json");
    let summary: Summary = serde_json::from_value(read_json(&path)?).with_context(|| format!("{}", path.display()))?;
    if summary.interrupted {
        return Ok(None);
    }
    let config = read_json(&dir.join("config.json"))?;
    // A sweep's trial (`trial.json`) may name its learner and says which overrides made it.
    let trial: Option<crate::sweep::Trial> =
        read_json(&dir.join("trial.json")).ok().and_then(|t| serde_json::from_value(t).ok());
    let recipe = wgrl_data::standard::recipe(&summary.env).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let online = summary.env_steps > 0;
    let curve = std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|m| m.get("eval_return").is_some())
        .map(|m| {
            let x = m[if online { "env_steps" } else { "updates" }].as_f64().unwrap_or(0.0);
            let num = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
            (x, recipe.normalized(num("eval_return"), num("eval_success")))
        })
        .collect();
    Ok(Some(Score {
        learner: trial.as_ref().map_or(summary.algo.clone(), |t| t.label.clone()),
        dataset: dataset_label(&summary.env, &config["train"]),
        config: config_hash(trial.as_ref(), &config),
        seed: summary.seed,
        env_steps: summary.env_steps,
        updates: summary.updates,
        normalized: recipe.normalized(summary.eval_return_mean, summary.eval_success_rate),
        wall_seconds: summary.wall_seconds,
        ret: summary.eval_return_mean,
        success: summary.eval_success_rate,
        env: summary.env,
        run: dir.strip_prefix(root).unwrap_or(dir).display().to_string(),
        curve,
    }))
}

/// What a run trained from: a dataset file's name (`nav-medium.mcap` of nav: `medium`), the
/// in-memory collection it asked for, or `online`.
fn dataset_label(env: &str, train: &Value) -> String {
    if let Some(path) = train["dataset"].as_str() {
        let stem = Path::new(path).file_stem().and_then(|s| s.to_str()).unwrap_or(path);
        return stem.strip_prefix(&format!("{env}-")).unwrap_or(stem).to_string();
    }
    match train["dataset_policy"].as_str() {
        Some(p) if !p.is_empty() => format!("{p}-noise{}", train["dataset_noise"].as_f64().unwrap_or(0.0)),
        _ => "online".to_string(),
    }
}

/// A sweep trial's config overrides (`trial.json`: the same on every env), else the run's
/// resolved config without what differs between the runs of one setting (env, backend, seed,
/// dataset path; the resolved learner config can still depend on the env's widths).
fn config_hash(trial: Option<&crate::sweep::Trial>, config: &Value) -> String {
    let text = match trial {
        Some(t) => t.config.clone(),
        None => {
            let mut c = config.clone();
            if let Some(obj) = c.as_object_mut() {
                obj.remove("env");
                obj.remove("backend");
            }
            if let Some(train) = c.get_mut("train").and_then(Value::as_object_mut) {
                train.remove("seed");
                train.remove("dataset");
            }
            c.to_string()
        }
    };
    wgrl::short_hash(&text)
}

fn scores_csv(scores: &[Score]) -> String {
    let mut s =
        String::from("env,learner,dataset,config,seed,env_steps,updates,return,success,normalized,wall_seconds,run\n");
    let quote =
        |x: &str| if x.contains([',', '"', '\n']) { format!("\"{}\"", x.replace('"', "\"\"")) } else { x.into() };
    for r in scores {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            quote(&r.env),
            quote(&r.learner),
            quote(&r.dataset),
            r.config,
            r.seed,
            r.env_steps,
            r.updates,
            r.ret,
            r.success,
            r.normalized,
            r.wall_seconds,
            quote(&r.run)
        );
    }
    s
}

/// The cells of `scores`: runs grouped by env, learner, dataset and config.
fn cells(scores: &[Score]) -> BTreeMap<Cell, Vec<&Score>> {
    let mut cells: BTreeMap<Cell, Vec<&Score>> = BTreeMap::new();
    for s in scores {
        cells.entry((s.env.clone(), s.learner.clone(), s.dataset.clone(), s.config.clone())).or_default().push(s);
    }
    cells
}

/// The name of each (learner, config): the learner's, with the config's hash where the learner
/// ran under several configs.
fn learner_names(cells: &BTreeMap<Cell, Vec<&Score>>) -> BTreeMap<(String, String), String> {
    let mut configs: BTreeMap<&String, std::collections::BTreeSet<&String>> = BTreeMap::new();
    for (_, learner, _, config) in cells.keys() {
        configs.entry(learner).or_default().insert(config);
    }
    let mut names = BTreeMap::new();
    for (_, learner, _, config) in cells.keys() {
        let name = if configs[learner].len() > 1 { format!("{learner} ({config})") } else { learner.clone() };
        names.insert((learner.clone(), config.clone()), name);
    }
    names
}

/// Learning curves per env (`curves-<env>.png`: each cell's mean normalized score over its
/// seeds at every evaluation, with a 95 % bootstrap band) and the per-learner IQM with its CI
/// (`aggregate.png`).
pub fn plots(scores: &[Score], reps: u32, seed: u32) -> Vec<(String, wgrl::plot::Canvas)> {
    use wgrl::plot::{interval_chart, line_chart, Interval, Series};
    let cells = cells(scores);
    let names = learner_names(&cells);
    let mut by_env: BTreeMap<&String, Vec<Series>> = BTreeMap::new();
    for ((env, learner, dataset, config), runs) in &cells {
        // The evaluations every seed of the cell has.
        let xs: Vec<f64> = runs[0]
            .curve
            .iter()
            .map(|p| p.0)
            .filter(|x| runs.iter().all(|r| r.curve.iter().any(|p| p.0 == *x)))
            .collect();
        let points = xs
            .iter()
            .map(|&x| {
                let ys: Vec<f64> = runs.iter().filter_map(|r| r.curve.iter().find(|p| p.0 == x).map(|p| p.1)).collect();
                let (lo, hi) = bootstrap_ci(std::slice::from_ref(&ys), |t| mean(&pooled(t)), reps.min(500), seed, 0.95);
                (x, mean(&ys), lo, hi)
            })
            .collect();
        let name = format!("{} {dataset}", names[&(learner.clone(), config.clone())]);
        by_env.entry(env).or_default().push(Series { name, points });
    }
    let mut out = Vec::new();
    for (env, series) in by_env {
        let online = scores.iter().any(|s| &s.env == env && s.env_steps > 0);
        let x_label = if online { "env steps" } else { "updates" };
        let title = format!("{env}: normalized score, mean over seeds, 95% CI");
        out.push((format!("curves-{env}.png"), line_chart(&title, x_label, "score", (0.0, 100.0), &series)));
    }
    let mut by_learner: BTreeMap<String, Vec<Vec<f64>>> = BTreeMap::new();
    for ((_, learner, _, config), runs) in &cells {
        let name = names[&(learner.clone(), config.clone())].clone();
        by_learner.entry(name).or_default().push(runs.iter().map(|r| r.normalized).collect());
    }
    let rows: Vec<Interval> = by_learner
        .iter()
        .map(|(name, tasks)| {
            let (lo, hi) = bootstrap_ci(tasks, |t| iqm(&pooled(t)), reps, seed, 0.95);
            Interval { name: name.clone(), value: iqm(&pooled(tasks)), lo, hi }
        })
        .collect();
    out.push((
        "aggregate.png".into(),
        interval_chart("IQM of normalized scores over envs, 95% CI", "normalized score", &rows),
    ));
    out
}

/// Per-cell statistics over seeds and per-learner aggregates, as Markdown.
pub fn report(scores: &[Score], reps: u32, seed: u32) -> String {
    let cells = cells(scores);
    let mut md = String::from("# Baselines\n\n");
    let _ = writeln!(
        md,
        "Made by `wgrl aggregate` from {} runs; 95 % confidence intervals from {reps} stratified bootstrap \
         resamples (seed {seed}); normalized score = 100 · (score − random) / (expert − random), the score being \
         the evaluation success rate, or the return where the env has no success.\n",
        scores.len()
    );
    md.push_str("| env | learner | dataset | config | seeds | return (mean) | success (mean) | normalized: mean | IQM [95 % CI] | wall s (mean) |\n");
    md.push_str("|---|---|---|---|---|---|---|---|---|---|\n");
    for ((env, learner, dataset, config), runs) in &cells {
        let norm: Vec<f64> = runs.iter().map(|r| r.normalized).collect();
        let (lo, hi) = bootstrap_ci(std::slice::from_ref(&norm), |t| iqm(&pooled(t)), reps, seed, 0.95);
        let avg = |f: fn(&Score) -> f64| mean(&runs.iter().map(|r| f(r)).collect::<Vec<_>>());
        let _ = writeln!(
            md,
            "| {env} | {learner} | {dataset} | {config} | {} | {:.2} | {:.3} | {:.1} | {:.1} [{lo:.1}, {hi:.1}] | {:.0} |",
            runs.len(),
            avg(|r| r.ret),
            avg(|r| r.success),
            mean(&norm),
            iqm(&norm),
            avg(|r| r.wall_seconds)
        );
    }
    // Across envs: the tasks of a learner (of one config) are its (env, dataset) cells.
    let names = learner_names(&cells);
    let mut by_learner: BTreeMap<String, BTreeMap<(String, String), Vec<f64>>> = BTreeMap::new();
    for ((env, learner, dataset, config), runs) in &cells {
        let name = names[&(learner.clone(), config.clone())].clone();
        let tasks = by_learner.entry(name).or_default();
        tasks.insert((env.clone(), dataset.clone()), runs.iter().map(|r| r.normalized).collect());
    }
    md.push_str("\n## Per learner, over its envs and datasets\n\n");
    md.push_str(
        "| learner | tasks | runs | IQM [95 % CI] | mean | optimality gap [95 % CI] |\n|---|---|---|---|---|---|\n",
    );
    for (learner, tasks) in &by_learner {
        let t: Vec<Vec<f64>> = tasks.values().cloned().collect();
        let (lo, hi) = bootstrap_ci(&t, |t| iqm(&pooled(t)), reps, seed, 0.95);
        let (glo, ghi) = bootstrap_ci(&t, |t| optimality_gap(&pooled(t), 100.0), reps, seed, 0.95);
        let all = pooled(&t);
        let _ = writeln!(
            md,
            "| {learner} | {} | {} | {:.1} [{lo:.1}, {hi:.1}] | {:.1} | {:.1} [{glo:.1}, {ghi:.1}] |",
            t.len(),
            all.len(),
            iqm(&all),
            mean(&all),
            optimality_gap(&all, 100.0)
        );
    }
    let learners: Vec<&String> = by_learner.keys().collect();
    if learners.len() > 1 {
        md.push_str("\n## Probability of improvement, P(row > column) [95 % CI], over the tasks both ran\n\n|   |");
        for l in &learners {
            let _ = write!(md, " {l} |");
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(learners.len()));
        md.push('\n');
        for x in &learners {
            let _ = write!(md, "| {x} |");
            for y in &learners {
                let common: Vec<&(String, String)> =
                    by_learner[*x].keys().filter(|k| by_learner[*y].contains_key(*k)).collect();
                if x == y || common.is_empty() {
                    md.push_str(" – |");
                    continue;
                }
                let xs: Vec<Vec<f64>> = common.iter().map(|k| by_learner[*x][*k].clone()).collect();
                let ys: Vec<Vec<f64>> = common.iter().map(|k| by_learner[*y][*k].clone()).collect();
                let p = probability_of_improvement(&xs, &ys);
                let (lo, hi) = bootstrap_ci_pair(&xs, &ys, probability_of_improvement, reps, seed, 0.95);
                let _ = write!(md, " {p:.2} [{lo:.2}, {hi:.2}] |");
            }
            md.push('\n');
        }
    }
    md
}
