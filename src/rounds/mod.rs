//! `wgrl rounds RECIPE.toml --out ROOT`: training in rounds, as RaoRFT (supervised fine-tuning
//! on the successes, then rounds of offline RL on the data gathered so far, each critic fitted
//! alone first) and CopRL (offline updates between collections) do it. Each round builds its
//! dataset (standard datasets, files, earlier rounds' rollouts; merged, filtered, annotated,
//! relabeled),
//! trains a learner on it (from the previous round's networks unless told otherwise), and may
//! then roll its policy out into an MCAP file for the rounds after it. Every step is skipped when
//! its output is already there and a killed training run resumes, so rerunning the command
//! continues where it stopped; `ROOT/rounds.md` tabulates the rounds that finished.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

mod report;
use report::{plot_iterations, plot_online_rounds, summarize, write_table};

#[derive(clap::Args)]
pub struct Args {
    /// The recipe: `env`, then `[[round]]` tables (see recipes/).
    recipe: PathBuf,
    /// The run root: one directory per round, and rounds.md.
    #[arg(long)]
    out: PathBuf,
    /// cpu, gpu or auto (default: WGRL_BACKEND, else auto).
    #[arg(long)]
    backend: Option<String>,
    /// The recipe's seed, overridden: one root per seed of the same recipe.
    #[arg(long, conflicts_with = "seeds")]
    seed: Option<u64>,
    /// Run the recipe once per seed, into `<out>/seed-<S>`, then summarize them in
    /// `<out>/summary.md`: per round, the mean and a 95 % bootstrap interval over the seeds.
    #[arg(long, value_delimiter = ',')]
    seeds: Vec<u64>,
    /// With --seeds: run nothing, only summarize the rounds that have finished (each seed's
    /// rounds.json), e.g. of seeds still running elsewhere.
    #[arg(long, requires = "seeds")]
    report: bool,
    /// The recipe's env, overridden: one recipe for several envs (the manipulation paper's
    /// Table I runs one on all five).
    #[arg(long)]
    env: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Recipe {
    env: String,
    #[serde(default)]
    seed: u64,
    /// Every round's trained policy also evaluated on another env (nav in random arenas for a
    /// policy trained at a site: [LiReN]'s Table 2, performance elsewhere); unset: none.
    elsewhere: Option<Elsewhere>,
    /// Every round's trained policy evaluated again on the recipe's env with per-episode
    /// records (`records.jsonl`, as `wgrl eval --records` writes them), for the cycle time:
    /// the mean time to success of the successful episodes ([CopRL]'s Table I); unset: none.
    records: Option<Records>,
    /// With `--seeds`: the summary also compares every other round with this one seed by seed
    /// (the mean of the paired differences, with its interval), as Table I compares RaoRFT with
    /// the SFT round it started from; unset: none.
    baseline: Option<String>,
    round: Vec<Round>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Records {
    #[serde(default = "hundred")]
    episodes: usize,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Elsewhere {
    env: String,
    #[serde(default = "hundred")]
    episodes: usize,
}

fn hundred() -> usize {
    100
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct Round {
    name: String,
    algo: String,
    /// Standard dataset kinds (made on demand, seed 0; `kind@env` for another env's, such as
    /// `mixed@nav` for a deployment's pretraining on other sites), `rollouts:<round>`,
    /// `training:<round>` (an online round's own episodes: `train.record_episodes`), or `.mcap`
    /// paths (relative to the recipe); merged in this order.
    #[serde(default)]
    data: Vec<String>,
    /// "" (all), "success", or "top:F".
    #[serde(default)]
    filter: String,
    /// The stage dense reward (`dataset annotate --dense-stage`) with this σ, added to the
    /// recorded reward; unset: none.
    dense_stage: Option<f32>,
    /// With `dense_stage`: add it as potential-based shaping (γ·Φ(s′) − Φ(s), γ the round
    /// learner's), which leaves the task's optimal policies as they are, instead of the
    /// paper's positive per-step reward, which pays a policy to linger before finishing.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    dense_potential: bool,
    /// Hindsight goal relabeling of nav data (`dataset relabel`), last; unset: none.
    relabel: Option<Relabel>,
    /// The round whose networks this one starts from; unset: the previous round (classifier
    /// rounds aside); "": none.
    init_from: Option<String>,
    /// An earlier diffusion round whose copilot refines this round's simulated interventions
    /// (`[train.intervention]`, CopRL); unset: the operator's own commands.
    copilot: Option<String>,
    /// An earlier `classifier` round whose success classifier gives this round's rewards, online
    /// and in its data (`[train.reward_classifier]`, [HIL-SERL]'s); unset: the env's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reward_classifier: Option<String>,
    /// `[train]` and `[<algo>]` tables, as a `wgrl train` config file holds them.
    #[serde(default)]
    config: toml::Table,
    /// Roll the trained policy out afterwards, for later rounds' `rollouts:<name>`.
    collect: Option<Collect>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct Relabel {
    #[serde(default = "one")]
    per_step: usize,
    #[serde(default = "twenty")]
    mean_offset: f64,
    /// Share of negatives (other trajectories' displacements); GCBC's relabeling has none.
    #[serde(default)]
    negatives: f64,
}

fn one() -> usize {
    1
}

fn twenty() -> f64 {
    20.0
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct Collect {
    episodes: usize,
    #[serde(default)]
    noise: f32,
    /// Robots (envs) collecting side by side: `wgrl collect`'s 64 by default; 1 for one
    /// robot's rollouts over a deployment's stretch of time.
    #[serde(default = "collect_envs")]
    num_envs: usize,
}

fn collect_envs() -> usize {
    64
}

/// A round's `algo` that fits a success classifier (`wgrl classifier train`) on its data
/// instead of training a policy; later rounds take their rewards from it by name.
const CLASSIFIER: &str = "classifier";

/// A classifier round's `[classifier]` table: `wgrl classifier train`'s settings (unset: its
/// defaults).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ClassifierSettings {
    updates: Option<u64>,
    hidden: Option<Vec<usize>>,
    holdout: Option<f64>,
    threshold: Option<f64>,
}

impl Round {
    /// A key of the round's `[round.config.train]` table.
    fn train_key(&self, key: &str) -> Option<&toml::Value> {
        self.config.get("train")?.get(key)
    }
}

impl ClassifierSettings {
    fn of(round: &Round) -> Result<Self> {
        let table = round.config.get(CLASSIFIER).cloned().unwrap_or(toml::Value::Table(toml::Table::new()));
        table.try_into().with_context(|| format!("round '{}': [classifier]", round.name))
    }
}

pub fn run(args: Args) -> Result<()> {
    let text = std::fs::read_to_string(&args.recipe).with_context(|| format!("reading {}", args.recipe.display()))?;
    let mut recipe: Recipe = toml::from_str(&text).with_context(|| format!("{}", args.recipe.display()))?;
    recipe.env = args.env.clone().unwrap_or(recipe.env);
    check(&recipe).with_context(|| format!("{}", args.recipe.display()))?;
    let backend = args.backend.clone().unwrap_or_else(|| std::env::var("WGRL_BACKEND").unwrap_or("auto".into()));
    if args.seeds.is_empty() {
        recipe.seed = args.seed.unwrap_or(recipe.seed);
        run_seed(&recipe, &args.recipe, &args.out, &backend)?;
        println!("{}", std::fs::read_to_string(args.out.join("rounds.md"))?);
        return Ok(());
    }
    let mut per_seed = Vec::new();
    for &seed in &args.seeds {
        recipe.seed = seed;
        let out = args.out.join(format!("seed-{seed}"));
        per_seed.push(match args.report {
            true => finished_rows(&recipe, &out)?,
            false => run_seed(&recipe, &args.recipe, &out, &backend)?,
        });
    }
    let summary = summarize(&recipe, &args.seeds, &per_seed, &args.out)?;
    wgrl::write_atomic(&args.out.join("summary.md"), summary.as_bytes())?;
    plot_online_rounds(&recipe, &args.seeds, &args.out)?;
    plot_iterations(&recipe, &args.seeds, &per_seed, &args.out)?;
    println!("{summary}");
    Ok(())
}

/// A seed's rows as its `rounds.json` holds them, one per recipe round (null where the round has
/// not finished, or the seed has not started).
fn finished_rows(recipe: &Recipe, out: &Path) -> Result<Vec<Value>> {
    let path = out.join("rounds.json");
    let rows: Vec<Value> = match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?,
        Err(_) => Vec::new(),
    };
    let row = |name: &str| rows.iter().find(|r| r["round"] == name).cloned().unwrap_or(Value::Null);
    Ok(recipe.round.iter().map(|r| row(&r.name)).collect())
}

/// The recipe's rounds under its seed into `out`; the rows of `rounds.json`.
fn run_seed(recipe: &Recipe, path: &Path, out: &Path, backend: &str) -> Result<Vec<Value>> {
    let here = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let _lock = wgrl_engine::WriteLock::take(&out.join("rounds.lock"), out)?;
    let mut rows = Vec::new();
    for (k, round) in recipe.round.iter().enumerate() {
        // The networks a round starts from by default: the last round before it that trained some.
        let previous = recipe.round[..k].iter().rev().find(|r| r.algo != CLASSIFIER).map(|r| r.name.as_str());
        rows.push(run_round(recipe, round, previous, here, out, backend)?);
        write_table(out, &rows)?;
    }
    Ok(rows)
}

/// Round names are unique path components, and every round refers only to earlier rounds.
fn check(recipe: &Recipe) -> Result<()> {
    wgrl_envs::spec(&recipe.env)?;
    for (k, r) in recipe.round.iter().enumerate() {
        let name = r.name.as_str();
        let earlier = |from: &str| recipe.round[..k].iter().find(|e| e.name == from);
        if name.is_empty() || name.contains(['/', '\\']) || name == "." || name == ".." || name == "datasets" {
            bail!("round '{name}': a name must be a plain directory name (and not 'datasets')");
        }
        if earlier(name).is_some() {
            bail!("round '{name}' appears twice");
        }
        if r.algo == CLASSIFIER {
            ClassifierSettings::of(r)?;
            let trains = r.config.contains_key("train") || r.init_from.is_some() || r.collect.is_some();
            if r.data.is_empty() || trains || r.copilot.is_some() || r.reward_classifier.is_some() {
                bail!("round '{name}': a classifier round takes data and a [classifier] table only");
            }
        } else {
            r.algo.parse::<wgrl_learn::algo::Algo>().with_context(|| format!("round '{name}'"))?;
        }
        for source in &r.data {
            if let Some(from) = source.strip_prefix("rollouts:") {
                if earlier(from).is_none_or(|e| e.collect.is_none()) {
                    bail!("round '{name}': data '{source}' needs an earlier round '{from}' with a [collect] table");
                }
            }
            if let Some(from) = source.strip_prefix("training:") {
                let records = |e: &Round| e.train_key("record_episodes").and_then(|v| v.as_bool()) == Some(true);
                if earlier(from).is_none_or(|e| !records(e)) {
                    bail!(
                        "round '{name}': data '{source}' needs an earlier round '{from}' that records its \
                         online episodes ([round.config.train] record_episodes = true)"
                    );
                }
            }
        }
        if let Some(from) = r.init_from.as_deref().filter(|f| !f.is_empty()) {
            if earlier(from).is_none_or(|e| e.algo == CLASSIFIER) {
                bail!("round '{name}': init_from '{from}' is not an earlier round that trains a policy");
            }
        }
        if let Some(from) = &r.copilot {
            if earlier(from).is_none_or(|e| e.algo != "diffusion") {
                bail!("round '{name}': copilot '{from}' is not an earlier diffusion round");
            }
            if r.train_key("intervention").is_none() {
                bail!("round '{name}': copilot '{from}' refines interventions: add [round.config.train.intervention]");
            }
        }
        if let Some(from) = &r.reward_classifier {
            if earlier(from).is_none_or(|e| e.algo != CLASSIFIER) {
                bail!("round '{name}': reward_classifier '{from}' is not an earlier classifier round");
            }
        }
        if r.dense_potential && r.dense_stage.is_none() {
            bail!("round '{name}': dense_potential shapes the stage reward: set dense_stage = σ too");
        }
        if r.config.keys().any(|k| k != "train" && k != &r.algo) {
            bail!("round '{name}': config holds only [train] and [{}] tables", r.algo);
        }
    }
    if recipe.round.is_empty() {
        bail!("a recipe needs at least one [[round]]");
    }
    if let Some(b) = &recipe.baseline {
        if recipe.round.iter().all(|r| &r.name != b || r.algo == CLASSIFIER) {
            bail!("baseline '{b}' is not a round that trains a policy");
        }
    }
    Ok(())
}

/// Builds the round's data, trains (or resumes), collects; returns its row of the table.
fn run_round(
    recipe: &Recipe,
    round: &Round,
    previous: Option<&str>,
    here: &Path,
    root: &Path,
    backend: &str,
) -> Result<Value> {
    let dir = root.join(&round.name);
    std::fs::create_dir_all(&dir)?;
    // What the round's outputs were made from: a round edited since cannot reuse them.
    let made_from = serde_json::to_string_pretty(&json!({"env": recipe.env, "seed": recipe.seed, "round": round}))?;
    let record = dir.join("round.json");
    match std::fs::read_to_string(&record) {
        Ok(old) if old != made_from => bail!(
            "round '{}' changed since {} was made from it: remove that directory to run the round again",
            round.name,
            dir.display()
        ),
        Ok(_) => {}
        Err(_) => wgrl::write_atomic(&record, made_from.as_bytes())?,
    }
    let data = round_data(recipe, round, here, root, &dir)?;
    if round.algo == CLASSIFIER {
        return classifier_round(recipe, round, &data.context("a classifier round has data")?, &dir);
    }
    let run = dir.join("run");
    let init = match &round.init_from {
        Some(f) if f.is_empty() => None,
        Some(f) => Some(root.join(f).join("run")),
        None => previous.map(|p| root.join(p).join("run")),
    };
    let done = |run: &Path| {
        std::fs::read_to_string(run.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<wgrl_learn::train::Summary>(&t).ok())
            .filter(|s| !s.interrupted)
    };
    if done(&run).is_none() {
        let mut cmd = wgrl_command();
        cmd.args(["train", "--env", &recipe.env, "--algo", &round.algo, "--backend", backend]);
        if wgrl_learn::train::checkpoint_dir(&run).is_ok() {
            eprintln!("round {}: resuming {}", round.name, run.display());
            cmd.arg("--resume").arg(&run);
        } else {
            let _ = std::fs::remove_dir_all(&run);
            let config = dir.join("round.toml");
            let copilot = round.copilot.as_ref().map(|c| root.join(c).join("run"));
            let classifier = round.reward_classifier.as_ref().map(|c| root.join(c).join("run"));
            let text =
                round_config(round, data.as_deref(), init.as_deref(), copilot.as_deref(), classifier.as_deref())?;
            wgrl::write_atomic(&config, text.as_bytes())?;
            eprintln!(
                "round {}: {} on {}",
                round.name,
                round.algo,
                data.as_ref().map_or("no data".into(), |d| d.display().to_string())
            );
            cmd.args(["--seed", &recipe.seed.to_string(), "--config"]).arg(&config).arg("--out").arg(&run);
        }
        run_logged(cmd, &dir, "train")?;
    }
    let summary =
        done(&run).with_context(|| format!("round {}: {} has no finished summary", round.name, run.display()))?;
    let rollouts = dir.join("rollouts.mcap");
    if let Some(c) = &round.collect {
        if !rollouts.exists() {
            let mut cmd = wgrl_command();
            let policy = format!("checkpoint:{}", run.display());
            cmd.args(["collect", "--env", &recipe.env, "--policy", &policy, "--encoding", "cdr", "--backend", backend]);
            cmd.args(["--noise", &c.noise.to_string(), "--episodes", &c.episodes.to_string()]);
            cmd.args(["--num-envs", &c.num_envs.to_string()]);
            cmd.args(["--seed", &(recipe.seed as u32).wrapping_add(0x5eed).to_string(), "--out"]).arg(&rollouts);
            run_logged(cmd, &dir, "collect")?;
        }
    }
    let log = metrics_log(&run);
    // The env's own statistics at the run's last log line (nav deployed: coverage, events).
    let last_log = log.last();
    // A round that only collects (offline learners) reports its rollouts' coverage instead,
    // from `wgrl collect`'s summary line (`<env>: ..., coverage C, ...`).
    let collected = std::fs::read_to_string(dir.join("collect.log")).unwrap_or_default();
    let collected_coverage = collected.lines().rev().find_map(|l| {
        let value = l.split(", ").find_map(|kv| kv.strip_prefix("coverage "))?;
        value.parse::<f64>().ok().map(Value::from)
    });
    let env_stat = |k: &str| last_log.and_then(|l| l.get(k).cloned());
    let elsewhere = match &recipe.elsewhere {
        Some(e) => Some(evaluate(&run, &dir.join("elsewhere.json"), &e.env, e.episodes, None, backend)?),
        None => None,
    };
    let records = match &recipe.records {
        Some(r) => {
            let file = dir.join("records.jsonl");
            let eval = evaluate(&run, &dir.join("records.json"), &recipe.env, r.episodes, Some(&file), backend)?;
            Some((eval, cycle_time(&file)?))
        }
        None => None,
    };
    let interventions = intervention_totals(&log);
    let online_success = online_success_mean(&log);
    let info = |p: &Path| wgrl_data::summarize(p).ok();
    let (data_info, rollout_info) =
        (data.as_deref().and_then(info), round.collect.as_ref().and_then(|_| info(&rollouts)));
    Ok(json!({
        "round": round.name,
        "algo": round.algo,
        "init_from": init.as_ref().map(|p| p.display().to_string()),
        "data_episodes": data_info.as_ref().map(|d| d["episodes"].clone()),
        "data_success": data_info.as_ref().map(|d| d["success_rate"].clone()),
        "updates": summary.updates,
        "env_steps": summary.env_steps,
        "eval_success": summary.eval_success_rate,
        "eval_return": summary.eval_return_mean,
        "wall_seconds": summary.wall_seconds,
        "rollout_episodes": rollout_info.as_ref().map(|d| d["episodes"].clone()),
        "rollout_success": rollout_info.as_ref().map(|d| d["success_rate"].clone()),
        "coverage": env_stat("env_coverage").or(collected_coverage),
        "help_calls": env_stat("env_help_calls"),
        "intervention_steps": interventions.map(|i| i.0),
        "intervention_steps_to_80": interventions.and_then(|i| i.1),
        "elsewhere_env": elsewhere.as_ref().map(|e| e["env"].clone()),
        "elsewhere_success": elsewhere.as_ref().map(|e| e["eval_success_rate"].clone()),
        "records_success": records.as_ref().map(|(e, _)| e["eval_success_rate"].clone()),
        "cycle_time": records.and_then(|(_, t)| t),
        "online_success_mean": online_success,
    }))
}

/// A classifier round: `wgrl classifier train` on the round's data into `dir/run` (skipped
/// where its classifier.json is there); its row carries the held-out precision and recall.
fn classifier_round(recipe: &Recipe, round: &Round, data: &Path, dir: &Path) -> Result<Value> {
    let run = dir.join("run");
    let saved = run.join("classifier.json");
    if !saved.exists() {
        let s = ClassifierSettings::of(round)?;
        let mut cmd = wgrl_command();
        cmd.args(["classifier", "train", "--seed", &recipe.seed.to_string(), "--data"]).arg(data);
        let flags = [
            ("--updates", s.updates.map(|u| u.to_string())),
            ("--hidden", s.hidden.map(|h| h.iter().map(|w| w.to_string()).collect::<Vec<_>>().join(","))),
            ("--holdout", s.holdout.map(|h| h.to_string())),
            ("--threshold", s.threshold.map(|t| t.to_string())),
        ];
        for (flag, value) in flags {
            if let Some(v) = value {
                cmd.args([flag, &v]);
            }
        }
        eprintln!("round {}: classifier on {}", round.name, data.display());
        cmd.arg("--out").arg(&run);
        run_logged(cmd, dir, "classifier")?;
    }
    let text = std::fs::read_to_string(&saved).with_context(|| format!("reading {}", saved.display()))?;
    let scores =
        serde_json::from_str::<Value>(&text).with_context(|| format!("{}", saved.display()))?["scores"].clone();
    let info = wgrl_data::summarize(data).ok();
    Ok(json!({
        "round": round.name,
        "algo": round.algo,
        "data_episodes": info.as_ref().map(|d| d["episodes"].clone()),
        "data_success": info.as_ref().map(|d| d["success_rate"].clone()),
        "classifier_precision": scores["frame_precision"],
        "classifier_recall": scores["frame_recall"],
        "classifier_episode_precision": scores["episode_precision"],
        "classifier_episode_recall": scores["episode_recall"],
    }))
}

/// `wgrl eval` of the round's policy `run` on `env` (the recipe's other env, or its own with
/// per-episode records into `records`), its result kept in `path` and made again only where the
/// env or the episode count changed.
fn evaluate(
    run: &Path,
    path: &Path,
    env: &str,
    episodes: usize,
    records: Option<&Path>,
    backend: &str,
) -> Result<Value> {
    let old = std::fs::read_to_string(path).ok().and_then(|t| serde_json::from_str::<Value>(&t).ok());
    let kept = records.is_none_or(|r| r.exists());
    if let Some(v) = old.filter(|v| kept && v["env"] == env && v["eval_episodes"] == episodes) {
        return Ok(v);
    }
    let mut cmd = wgrl_command();
    cmd.args(["eval", "--env", env, "--episodes", &episodes.to_string(), "--backend", backend]);
    if let Some(r) = records {
        cmd.arg("--records").arg(r);
    }
    let out = cmd.arg("--checkpoint").arg(run).output().context("starting wgrl eval")?;
    if !out.status.success() {
        bail!("wgrl eval --env {env} of {} failed: {}", run.display(), String::from_utf8_lossy(&out.stderr).trim());
    }
    let v: Value = serde_json::from_slice(&out.stdout).context("reading wgrl eval's output")?;
    wgrl::write_atomic(path, serde_json::to_string_pretty(&v)?.as_bytes())?;
    Ok(v)
}

/// Each episode's `time_to_success` (seconds) in an evaluation's records, in episode order;
/// `None` for an episode that did not succeed.
fn success_times(records: &Path) -> Result<Vec<Option<f64>>> {
    let text = std::fs::read_to_string(records).with_context(|| format!("reading {}", records.display()))?;
    let mut times = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let v: Value = serde_json::from_str(line).with_context(|| format!("{} line {}", records.display(), i + 1))?;
        times.push(v["time_to_success"].as_f64());
    }
    Ok(times)
}

/// The cycle time of an evaluation's records: the mean `time_to_success` (seconds) of its
/// successful episodes; `None` where none succeeded.
fn cycle_time(records: &Path) -> Result<Option<f64>> {
    let times: Vec<f64> = success_times(records)?.into_iter().flatten().collect();
    Ok((!times.is_empty()).then(|| wgrl::stats::mean(&times)))
}

/// How much slower the policy of records `b` is than that of records `a` on the starts both
/// solved (the evaluation's episode k starts alike for every policy): the mean over those
/// episodes of b's time to success minus a's. Unlike the difference of the two cycle times, a
/// policy that solves more, and harder, starts is not charged for their longer times. `None`
/// where no start was solved by both.
fn common_cycle_difference(a: &Path, b: &Path) -> Result<Option<f64>> {
    let (ta, tb) = (success_times(a)?, success_times(b)?);
    if ta.len() != tb.len() {
        bail!(
            "{} and {} hold {} and {} episodes: not the same evaluation",
            a.display(),
            b.display(),
            ta.len(),
            tb.len()
        );
    }
    let both: Vec<f64> = ta.iter().zip(&tb).filter_map(|(x, y)| Some(y.as_ref()? - x.as_ref()?)).collect();
    Ok((!both.is_empty()).then(|| wgrl::stats::mean(&both)))
}

/// The round's dataset: its sources merged (`data.mcap`), filtered (`data-kept.mcap`) and
/// annotated (`data-dense.mcap`), each step only where its file is missing; a lone source with
/// nothing to do is used as it is. `None` without data.
fn round_data(recipe: &Recipe, round: &Round, here: &Path, root: &Path, dir: &Path) -> Result<Option<PathBuf>> {
    let mut sources = Vec::new();
    for s in &round.data {
        let (rollouts, training) = (s.strip_prefix("rollouts:"), s.strip_prefix("training:"));
        sources.push(match (rollouts, training) {
            (Some(from), _) => root.join(from).join("rollouts.mcap"),
            (_, Some(from)) => wgrl_learn::train::episodes_path(&root.join(from).join("run")),
            _ if s.ends_with(".mcap") => here.join(s),
            _ => match s.split_once('@') {
                Some((kind, env)) => crate::sweep::standard_dataset(root, env, kind)?,
                None => crate::sweep::standard_dataset(root, &recipe.env, s)?,
            },
        });
    }
    let Some(first) = sources.first().cloned() else { return Ok(None) };
    let mut path = first;
    if sources.len() > 1 {
        let merged = dir.join("data.mcap");
        if !merged.exists() {
            wgrl_data::merge(&sources, &merged, &json!({"round": round.name, "merged_from": sources}))?;
        }
        path = merged;
    }
    if !round.filter.is_empty() {
        let kept = dir.join("data-kept.mcap");
        if !kept.exists() {
            let keep = match round.filter.as_str() {
                "success" => wgrl_data::Keep::Success,
                f => match f.strip_prefix("top:").and_then(|x| x.parse().ok()) {
                    Some(fraction) => wgrl_data::Keep::TopFraction { fraction, gamma: 0.99 },
                    None => bail!("round '{}': filter '{f}' is not \"success\" or \"top:F\"", round.name),
                },
            };
            let config = |k: usize, of: usize| json!({"round": round.name, "filtered_from": path, "rule": round.filter, "episodes_in": of, "episodes_out": k});
            wgrl_data::filter_file(&path, &kept, keep, config)?;
        }
        path = kept;
    }
    if let Some(sigma) = round.dense_stage {
        let dense = dir.join("data-dense.mcap");
        if !dense.exists() {
            let spec = wgrl_envs::spec(&recipe.env)?;
            let gamma = round.config.get(&round.algo).and_then(|t| t.get("gamma")).and_then(|g| g.as_float());
            let gamma = gamma.unwrap_or(0.99) as f32;
            let annotation = if round.dense_potential { "dense-stage-potential" } else { "dense-stage" };
            let reward =
                wgrl_envs::arm::StageReward { sigma, arm: None, shaping_gamma: round.dense_potential.then_some(gamma) };
            let config = json!({"round": round.name, "annotated_from": path, "annotation": annotation, "sigma": sigma, "gamma": gamma, "added": true});
            wgrl_data::map_file(&path, &dense, &config, |_, _, mut ep| {
                let dense = reward
                    .of(spec, &ep.obs, &ep.priv_obs, ep.succeeded(), ep.terminated)
                    .map_err(|e| wgrl_data::DatasetError::Format { path: path.clone(), message: e })?;
                ep.rewards.iter_mut().zip(dense).for_each(|(r, x)| *r += x);
                Ok(vec![ep])
            })?;
        }
        path = dense;
    }
    if let Some(r) = &round.relabel {
        let relabeled = dir.join("data-relabeled.mcap");
        if !relabeled.exists() {
            let seed = recipe.seed as u32;
            let cfg = wgrl_data::nav::RelabelConfig {
                per_step: r.per_step,
                mean_offset: r.mean_offset,
                negatives: r.negatives,
                seed,
                ..Default::default()
            };
            crate::dataset::relabel_file(&path, &relabeled, cfg).with_context(|| format!("round '{}'", round.name))?;
        }
        path = relabeled;
    }
    Ok(Some(path))
}

/// The round's `wgrl train` config: its tables, with the dataset and the run to start from.
fn round_config(
    round: &Round,
    data: Option<&Path>,
    init: Option<&Path>,
    copilot: Option<&Path>,
    classifier: Option<&Path>,
) -> Result<String> {
    let mut table = round.config.clone();
    let train = table.entry("train").or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(t) = train else { bail!("round '{}': config.train must be a table", round.name) };
    if let Some(d) = data {
        t.insert("dataset".into(), toml::Value::String(d.display().to_string()));
    }
    if let Some(i) = init {
        t.insert("init_from".into(), toml::Value::String(i.display().to_string()));
    }
    if let (Some(c), Some(toml::Value::Table(iv))) = (copilot, t.get_mut("intervention")) {
        iv.insert("copilot".into(), toml::Value::String(c.display().to_string()));
    }
    if let Some(c) = classifier {
        let mut reward = toml::Table::new();
        reward.insert("run".into(), toml::Value::String(c.display().to_string()));
        t.insert("reward_classifier".into(), toml::Value::Table(reward));
    }
    Ok(toml::to_string(&table)?)
}

/// A training run's `metrics.jsonl`, a line each (none where the file is missing).
fn metrics_log(run: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap_or_default();
    text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
}

/// The mean of an online run's evaluations of success over its online phase (the area under
/// its success curve over env steps, per evaluation): what converging sooner raises, where the
/// last evaluation alone does not tell ([CopRL]'s Fig. 8); `None` for a run without online
/// evaluations.
fn online_success_mean(log: &[Value]) -> Option<f64> {
    let online = log.iter().filter(|l| l["phase"] == "online");
    let evals: Vec<f64> = online.filter_map(|l| l["eval_success"].as_f64()).collect();
    (!evals.is_empty()).then(|| wgrl::stats::mean(&evals))
}

/// An intervening run's operator steps in all (`intervention_steps` summed over its log), and
/// those up to its first evaluation at 80 % success or more ([CopRL]'s Fig. 5), if it got there;
/// `None` for a run without interventions.
fn intervention_totals(log: &[Value]) -> Option<(f64, Option<f64>)> {
    let (mut total, mut to_80, mut any) = (0.0, None, false);
    for line in log {
        if let Some(steps) = line["intervention_steps"].as_f64() {
            (total, any) = (total + steps, true);
        }
        if to_80.is_none() && line["eval_success"].as_f64().is_some_and(|s| s >= 0.8) {
            to_80 = Some(total);
        }
    }
    any.then_some((total, to_80))
}

fn wgrl_command() -> std::process::Command {
    let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("wgrl"));
    std::process::Command::new(exe)
}

/// Runs `cmd` with its output appended to `dir/<what>.log`; an error names the log.
fn run_logged(mut cmd: std::process::Command, dir: &Path, what: &str) -> Result<()> {
    let path = dir.join(format!("{what}.log"));
    let log = std::fs::OpenOptions::new().create(true).append(true).open(&path)?;
    let status = cmd.stdout(log.try_clone()?).stderr(log).status().with_context(|| format!("starting wgrl {what}"))?;
    if !status.success() {
        let tail = std::fs::read_to_string(&path).unwrap_or_default();
        let last = tail.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
        bail!("wgrl {what} failed ({status}): {last} (log: {})", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cycle time is the mean time to success over the successful episodes only; none
    /// without a success; a line that is not a record is an error naming it.
    #[test]
    fn cycle_time_is_the_mean_time_to_success_of_the_successes() {
        let dir = std::env::temp_dir().join(format!("wgrl-cycle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("records.jsonl");
        let line = |t: &str| format!("{{\"success\": {}, \"time_to_success\": {t}}}\n", t != "null");
        std::fs::write(&file, [line("2.0"), line("null"), line("5.0")].concat()).unwrap();
        assert_eq!(cycle_time(&file).unwrap(), Some(3.5));
        std::fs::write(&file, [line("null"), line("null")].concat()).unwrap();
        assert_eq!(cycle_time(&file).unwrap(), None);
        std::fs::write(&file, [line("1.0"), "not json\n".to_string()].concat()).unwrap();
        let err = format!("{:#}", cycle_time(&file).unwrap_err());
        assert!(err.contains("records.jsonl line 2"), "{err}");
        // On the starts both solved only: episodes 0 and 3 (+1.0 and −3.0 s), not 1 or 2.
        let other = dir.join("other.jsonl");
        std::fs::write(&file, [line("2.0"), line("null"), line("5.0"), line("6.0")].concat()).unwrap();
        std::fs::write(&other, [line("3.0"), line("4.0"), line("null"), line("3.0")].concat()).unwrap();
        assert_eq!(common_cycle_difference(&file, &other).unwrap(), Some(-1.0));
        std::fs::write(&other, [line("null"), line("4.0"), line("null"), line("null")].concat()).unwrap();
        assert_eq!(common_cycle_difference(&file, &other).unwrap(), None);
        std::fs::write(&other, line("1.0")).unwrap();
        let err = format!("{:#}", common_cycle_difference(&file, &other).unwrap_err());
        assert!(err.contains("not the same evaluation"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The shipped recipes hold together: rounds refer to earlier ones, and every round's
    /// `wgrl train` config parses for its learner.
    #[test]
    fn every_shipped_recipe_checks_and_its_rounds_configs_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("recipes");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let recipe: Recipe = toml::from_str(&std::fs::read_to_string(&path).unwrap())
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            check(&recipe).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            for (k, round) in recipe.round.iter().enumerate() {
                if round.algo == CLASSIFIER {
                    continue;
                }
                let copilot = round.copilot.as_ref().map(|c| Path::new("root").join(c).join("run"));
                let classifier = round.reward_classifier.as_ref().map(|c| Path::new("root").join(c).join("run"));
                let data = (!round.data.is_empty()).then(|| Path::new("data.mcap"));
                // A round starts from the previous one's run unless it says otherwise.
                let init = match round.init_from.as_deref() {
                    Some("") => None,
                    Some(_) => Some(Path::new("root/from/run")),
                    None => (k > 0).then(|| Path::new("root/previous/run")),
                };
                let text = round_config(round, data, init, copilot.as_deref(), classifier.as_deref()).unwrap();
                let algo = round.algo.parse().unwrap();
                let backend = wgrl_learn::train::config::RunBackend::Cpu;
                wgrl_learn::train::RunConfig::from_toml(&recipe.env, algo, backend, Some(&text))
                    .unwrap_or_else(|e| panic!("{} round {}: {e}", path.display(), round.name));
            }
            seen += 1;
        }
        assert!(seen >= 3, "{seen} recipes in {}", dir.display());
    }
}
