//! What `wgrl rounds` writes about its rounds: each root's `rounds.md` and `rounds.json`, and
//! over seeds `summary.md` (with the paired comparison against a baseline round) and its plots.

use super::{common_cycle_difference, Recipe, CLASSIFIER};
use anyhow::Result;
use serde_json::Value;
use std::path::Path;

/// Per round, over the seeds: the mean and a 95 % stratified-bootstrap interval (2000
/// resamples, seed 0: the same runs give the same intervals) of the evaluation's success and of
/// coverage, with the seeds' values.
pub(super) fn summarize(recipe: &Recipe, seeds: &[u64], per_seed: &[Vec<Value>], out: &Path) -> Result<String> {
    use wgrl::stats::{mean, mean_ci};
    // The columns only some recipes fill: (header, the rows' key).
    let mut extra: Vec<(String, &str)> = Vec::new();
    if let Some(e) = &recipe.elsewhere {
        extra.push((format!("success on {}", e.env), "elsewhere_success"));
    }
    if recipe.records.is_some() {
        extra.extend([("records: success".into(), "records_success"), ("cycle time s".into(), "cycle_time")]);
    }
    if recipe.round.iter().any(|r| r.algo == CLASSIFIER) {
        extra.push(("classifier held out: precision per step".into(), "classifier_precision"));
        extra.push(("recall per step".into(), "classifier_recall"));
    }
    if per_seed.iter().flatten().any(|row| row["online_success_mean"].is_number()) {
        extra.push(("online success, mean over evaluations".into(), "online_success_mean"));
    }
    let head: String = extra.iter().map(|(h, _)| format!(" {h} |")).collect();
    let rule = "---|".repeat(extra.len());
    let mut md = format!(
        "{} over seeds {seeds:?}: mean [95 % bootstrap interval] (values per seed)\n\n\
         | round | learner | eval success |{head} coverage | intervention steps | intervention steps to 80 % (seeds that got there) | env steps | wall s (mean) |\n|---|---|---|{rule}---|---|---|---|---|\n",
        recipe.env
    );
    let cell = |xs: &[f64]| -> String {
        if xs.is_empty() {
            return "–".into();
        }
        let (m, lo, hi) = mean_ci(xs);
        let each: Vec<String> = xs.iter().map(|x| format!("{x:.2}")).collect();
        format!("{m:.3} [{lo:.3}, {hi:.3}] ({})", each.join(", "))
    };
    for (k, round) in recipe.round.iter().enumerate() {
        let col = |key: &str| -> Vec<f64> { per_seed.iter().filter_map(|rows| rows.get(k)?[key].as_f64()).collect() };
        let steps = col("env_steps").first().copied().unwrap_or(0.0);
        let (to_80, intervening) = (col("intervention_steps_to_80"), col("intervention_steps").len());
        let reached = match intervening {
            0 => "–".to_string(),
            n => format!("{} ({}/{n})", cell(&to_80), to_80.len()),
        };
        let other: String = extra.iter().map(|(_, key)| format!(" {} |", cell(&col(key)))).collect();
        md.push_str(&format!(
            "| {} | {} | {} |{other} {} | {} | {reached} | {steps:.0} | {} |\n",
            round.name,
            round.algo,
            cell(&col("eval_success")),
            cell(&col("coverage")),
            cell(&col("intervention_steps")),
            match col("wall_seconds") {
                w if w.is_empty() => "–".to_string(),
                w => format!("{:.0}", mean(&w)),
            },
        ));
    }
    if let Some(b) = &recipe.baseline {
        md.push_str(&paired(recipe, b, seeds, per_seed, out, &cell)?);
    }
    Ok(md)
}

/// Every round against round `baseline`, seed by seed: per column, the mean of the paired
/// differences (this round's value minus the baseline's, same seed) with its interval and each
/// seed's difference; a seed where either value is missing is left out of that column.
fn paired(
    recipe: &Recipe,
    baseline: &str,
    seeds: &[u64],
    per_seed: &[Vec<Value>],
    out: &Path,
    cell: &dyn Fn(&[f64]) -> String,
) -> Result<String> {
    let kb = recipe.round.iter().position(|r| r.name == baseline).expect("checked");
    let mut keys = vec![("eval success", "eval_success"), ("eval return", "eval_return")];
    if recipe.records.is_some() {
        keys.extend([("records: success", "records_success"), ("cycle time s", "cycle_time")]);
    }
    if per_seed.iter().flatten().any(|row| row["online_success_mean"].is_number()) {
        keys.push(("online success, mean over evaluations", "online_success_mean"));
    }
    let mut head: Vec<&str> = keys.iter().map(|k| k.0).collect();
    if recipe.records.is_some() {
        head.push("cycle time on the starts both solved s");
    }
    let mut md = format!(
        "\nAgainst `{baseline}`, seed by seed: the mean difference [95 % bootstrap interval] (per seed)\n\n\
         | round | {} |\n|---|{}\n",
        head.join(" | "),
        "---|".repeat(head.len())
    );
    let records = |seed: u64, round: &str| out.join(format!("seed-{seed}")).join(round).join("records.jsonl");
    for (k, round) in recipe.round.iter().enumerate().filter(|(k, r)| *k != kb && r.algo != CLASSIFIER) {
        let diff = |key: &str| -> Vec<f64> {
            per_seed
                .iter()
                .filter_map(|rows| Some(rows.get(k)?[key].as_f64()? - rows.get(kb)?[key].as_f64()?))
                .collect()
        };
        let mut cells: Vec<String> = keys.iter().map(|(_, key)| cell(&diff(key))).collect();
        if recipe.records.is_some() {
            let mut common = Vec::new();
            // Seeds where both rounds finished.
            for (&seed, rows) in seeds.iter().zip(per_seed) {
                if rows.get(k).is_some_and(|r| !r.is_null()) && rows.get(kb).is_some_and(|r| !r.is_null()) {
                    common.extend(common_cycle_difference(&records(seed, baseline), &records(seed, &round.name))?);
                }
            }
            cells.push(cell(&common));
        }
        md.push_str(&format!("| {} | {} |\n", round.name, cells.join(" | ")));
    }
    Ok(md)
}

/// For the rounds that train online, over the seeds: the evaluations' success against env
/// steps (`summary-success.png`) and, where the operator intervened, its steps so far
/// (`summary-interventions.png`); the mean with a 95 % bootstrap band at each evaluation.
pub(super) fn plot_online_rounds(recipe: &Recipe, seeds: &[u64], out: &Path) -> Result<()> {
    use std::collections::BTreeMap;
    use wgrl::plot::{line_chart, Series};
    use wgrl::stats::mean_ci;
    let (mut success, mut interventions) = (Vec::new(), Vec::new());
    for round in &recipe.round {
        // Per env step: each seed's value there.
        let (mut evals, mut taken) = (BTreeMap::<u64, Vec<f64>>::new(), BTreeMap::<u64, Vec<f64>>::new());
        for seed in seeds {
            let metrics = out.join(format!("seed-{seed}")).join(&round.name).join("run/metrics.jsonl");
            let text = std::fs::read_to_string(&metrics).unwrap_or_default();
            let mut so_far = 0.0;
            for line in text.lines().filter_map(|l| serde_json::from_str::<Value>(l).ok()) {
                let Some(step) = line["env_steps"].as_u64().filter(|_| line["phase"] == "online") else { continue };
                if let Some(k) = line["intervention_steps"].as_f64() {
                    so_far += k;
                    taken.entry(step).or_default().push(so_far);
                }
                if let Some(e) = line["eval_success"].as_f64() {
                    evals.entry(step).or_default().push(e);
                }
            }
        }
        let series = |by_step: BTreeMap<u64, Vec<f64>>| Series {
            name: round.name.clone(),
            points: by_step
                .into_iter()
                .map(|(step, xs)| {
                    let (m, lo, hi) = mean_ci(&xs);
                    (step as f64, m, lo, hi)
                })
                .collect(),
        };
        if evals.is_empty() {
            continue;
        }
        // Every online round has a series in both charts (an empty one where no operator
        // intervened), so that a round has one colour in both.
        success.push(series(evals));
        interventions.push(series(taken));
    }
    let title = format!("{} over seeds {seeds:?}", recipe.env);
    let top = interventions.iter().flat_map(|s| s.points.iter().map(|p| p.3)).fold(1.0, f64::max);
    for (file, label, span, series) in [
        ("summary-success.png", "eval success", (0.0, 1.0), success),
        ("summary-interventions.png", "intervention steps", (0.0, top), interventions),
    ] {
        if series.iter().all(|s| s.points.is_empty()) {
            continue;
        }
        line_chart(&title, "env steps", label, span, &series).write_png(&out.join(file))?;
    }
    Ok(())
}

/// Iterated rounds, named `<stem>-<k>` (iterated GCBC's `gcbc-0`, `gcbc-1`, ...): each
/// family's evaluation success against its iteration k, over the seeds, with a 95 % bootstrap
/// band (`summary-iterations.png`, [LiReN]'s Fig. 7). Nothing where no family has two rounds.
pub(super) fn plot_iterations(recipe: &Recipe, seeds: &[u64], per_seed: &[Vec<Value>], out: &Path) -> Result<()> {
    use std::collections::BTreeMap;
    use wgrl::plot::{line_chart, Series};
    use wgrl::stats::mean_ci;
    let mut families = BTreeMap::<&str, Vec<(f64, f64, f64, f64)>>::new();
    for (k, round) in recipe.round.iter().enumerate() {
        let Some((stem, Ok(i))) = round.name.rsplit_once('-').map(|(s, i)| (s, i.parse::<u32>())) else { continue };
        let xs: Vec<f64> = per_seed.iter().filter_map(|rows| rows.get(k)?["eval_success"].as_f64()).collect();
        if xs.is_empty() {
            continue;
        }
        let (m, lo, hi) = mean_ci(&xs);
        families.entry(stem).or_default().push((i as f64, m, lo, hi));
    }
    let series: Vec<Series> = families
        .into_iter()
        .filter(|(_, points)| points.len() >= 2)
        .map(|(stem, points)| Series { name: stem.to_string(), points })
        .collect();
    if series.is_empty() {
        return Ok(());
    }
    let title = format!("{} over seeds {seeds:?}", recipe.env);
    line_chart(&title, "iteration", "eval success", (0.0, 1.0), &series).write_png(&out.join("summary-iterations.png"))
}

/// `ROOT/rounds.md` and `ROOT/rounds.json`: one row per finished round.
pub(super) fn write_table(root: &Path, rows: &[Value]) -> Result<()> {
    let num = |v: &Value, k: &str| v[k].as_f64().map_or("–".to_string(), |x| format!("{x:.3}"));
    let int = |v: &Value, k: &str| v[k].as_u64().map_or("–".to_string(), |x| x.to_string());
    let interventions = |v: &Value| match (v["intervention_steps"].as_f64(), v["intervention_steps_to_80"].as_f64()) {
        (Some(all), Some(to)) => format!("{all:.0} ({to:.0})"),
        (Some(all), None) => format!("{all:.0} (not reached)"),
        _ => "–".into(),
    };
    let classifier = |v: &Value| match v["classifier_precision"].as_f64() {
        Some(p) => format!(
            "{p:.3}, {}; {}, {}",
            num(v, "classifier_recall"),
            num(v, "classifier_episode_precision"),
            num(v, "classifier_episode_recall")
        ),
        None => "–".into(),
    };
    let cells: Vec<[String; 17]> = rows
        .iter()
        .map(|r| {
            let from = r["init_from"].as_str().and_then(|p| Path::new(p).parent()?.file_name()?.to_str());
            [
                r["round"].as_str().unwrap_or("").to_string(),
                r["algo"].as_str().unwrap_or("").to_string(),
                from.unwrap_or("–").to_string(),
                int(r, "data_episodes"),
                num(r, "data_success"),
                int(r, "updates"),
                int(r, "env_steps"),
                num(r, "eval_success"),
                num(r, "eval_return"),
                match r["elsewhere_env"].as_str() {
                    Some(env) => format!("{} ({env})", num(r, "elsewhere_success")),
                    None => "–".into(),
                },
                match r["records_success"].as_f64() {
                    Some(success) => format!("{success:.3}, {}", num(r, "cycle_time")),
                    None => "–".into(),
                },
                int(r, "rollout_episodes"),
                num(r, "rollout_success"),
                num(r, "coverage"),
                interventions(r),
                classifier(r),
                r["wall_seconds"].as_f64().map_or("–".to_string(), |w| format!("{w:.0}")),
            ]
        })
        .collect();
    let head = [
        "round",
        "learner",
        "from",
        "data episodes",
        "data success",
        "updates",
        "env steps",
        "eval success",
        "eval return",
        "success elsewhere",
        "records: success, cycle time s",
        "rollouts",
        "rollout success",
        "coverage",
        "intervention steps (to 80 %)",
        "classifier held out: precision, recall per step; per episode",
        "wall s",
    ];
    // Only the columns some round fills (a recipe without interventions has no such column).
    let shown: Vec<usize> = (0..head.len()).filter(|&c| c < 3 || cells.iter().any(|row| row[c] != "–")).collect();
    let line = |cols: Vec<&str>| format!("| {} |\n", cols.join(" | "));
    let mut md = line(shown.iter().map(|&c| head[c]).collect());
    md.push_str(&line(shown.iter().map(|_| "---").collect()));
    for row in &cells {
        md.push_str(&line(shown.iter().map(|&c| row[c].as_str()).collect()));
    }
    wgrl::write_atomic(&root.join("rounds.md"), md.as_bytes())?;
    wgrl::write_atomic(&root.join("rounds.json"), serde_json::to_string_pretty(rows)?.as_bytes())?;
    Ok(())
}
