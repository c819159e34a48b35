//! `wgrl rounds`: a recipe's rounds run in order into one root, each on the data it names (a
//! standard dataset, an earlier round's rollouts) and from the previous round's networks; a
//! second run finds everything done and runs nothing; recipes that refer to what is not there
//! are refused by name.

use std::process::Command;

const RECIPE: &str = r#"
env = "pendulum"
seed = 1

[[round]]
name = "sft"
algo = "bc"
data = ["expert"]
[round.config.train]
env_steps = 0
offline_updates = 300
eval_episodes = 4
[round.config.bc]
hidden = [32, 32]
[round.collect]
episodes = 8
noise = 0.1

[[round]]
name = "rl"
algo = "calql"
data = ["expert", "rollouts:sft"]
[round.config.train]
env_steps = 0
offline_updates = 200
eval_episodes = 4
[round.config.calql]
hidden = [32, 32]
batch_size = 64
n_actions = 2
critic_warmup_updates = 100
"#;

fn rounds(recipe: &std::path::Path, out: &std::path::Path) -> std::process::Output {
    rounds_with(recipe, out, &[])
}

/// `wgrl rounds` on the CPU backend, with `extra` flags (`--seeds`).
fn rounds_with(recipe: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["rounds"])
        .arg(recipe)
        .arg("--out")
        .arg(out)
        .args(["--backend", "cpu"])
        .args(extra)
        .output()
        .unwrap()
}

/// A JSON file the command wrote.
fn json(path: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A fresh scratch directory for one test.
fn scratch(name: &str) -> std::path::PathBuf {
    let base = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    base
}

/// Each recipe text written to `recipe` is refused, its error containing the reason given.
fn refused<const N: usize>(recipe: &std::path::Path, base: &std::path::Path, cases: [(String, &str); N]) {
    for (bad, why) in cases {
        std::fs::write(recipe, bad).unwrap();
        let o = rounds(recipe, &base.join("bad"));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(why), "{err}");
    }
}

#[test]
fn rounds_run_in_order_from_each_other_and_resume_as_done() {
    let base = scratch("wgrl-rounds");
    let (recipe, out) = (base.join("recipe.toml"), base.join("out"));
    std::fs::write(&recipe, RECIPE).unwrap();
    let first = rounds(&recipe, &out);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let rows = json(&out.join("rounds.json"));
    assert_eq!(rows.as_array().map(Vec::len), Some(2));
    assert_eq!((rows[0]["round"].as_str(), rows[0]["rollout_episodes"].as_u64()), (Some("sft"), Some(8)));
    // Round 2 trained on the expert data and round 1's rollouts, from round 1's policy.
    assert_eq!(rows[1]["data_episodes"].as_u64(), Some(208));
    assert_eq!(rows[1]["updates"].as_u64(), Some(200));
    let round2 = std::fs::read_to_string(out.join("rl/round.toml")).unwrap();
    assert!(round2.contains("init_from") && round2.contains("sft/run"), "{round2}");
    let config = json(&out.join("rl/run/config.json"));
    assert_eq!(config["algo_config"]["critic_warmup_updates"], 100);
    let log = |r: &str| std::fs::read_to_string(out.join(r).join("train.log")).unwrap();
    let (log1, log2) = (log("sft"), log("rl"));
    let second = rounds(&recipe, &out);
    assert!(second.status.success(), "{}", String::from_utf8_lossy(&second.stderr));
    assert_eq!((log("sft"), log("rl")), (log1, log2), "a finished round runs again");
    // A round edited after it ran is refused, naming it, rather than reusing its outputs.
    std::fs::write(&recipe, RECIPE.replace("offline_updates = 200", "offline_updates = 300")).unwrap();
    let edited = rounds(&recipe, &out);
    let err = String::from_utf8_lossy(&edited.stderr);
    assert!(!edited.status.success() && err.contains("round 'rl' changed"), "{err}");
    // Refused: a round's rollouts that no earlier round collects, and an unknown key.
    refused(
        &recipe,
        &base,
        [
            (RECIPE.replace("rollouts:sft", "rollouts:later"), "rollouts:later"),
            (RECIPE.replace("noise = 0.1", "noise = 0.1\nepsiodes = 3"), "epsiodes"),
            (RECIPE.replace("name = \"rl\"", "name = \"rl\"\ndense_potential = true"), "set dense_stage"),
        ],
    );
    std::fs::remove_dir_all(&base).unwrap();
}

/// Iterated GCBC at a site ([LiReN]'s Fig. 7 baseline): BC on another env's relabeled data
/// (random arenas), rolled out reset-free at the site, then BC again on its own relabeled
/// rollouts there, under the site's parameters; each round's policy is also evaluated in
/// random arenas (Table 2's "elsewhere"), and the iterations are plotted (Fig. 7).
#[test]
fn iterated_gcbc_relabels_each_rounds_data_under_its_envs_parameters() {
    let recipe_text = r#"
env = "nav:site_seed=7,deploy=1"
elsewhere = { env = "nav", episodes = 6 }

[[round]]
name = "gcbc-0"
algo = "bc"
data = ["expert@nav"]
relabel = { mean_offset = 10.0 }
[round.config.train]
env_steps = 0
offline_updates = 200
eval_episodes = 4
[round.config.bc]
hidden = [32, 32]
[round.collect]
episodes = 6
noise = 0.2

[[round]]
name = "gcbc-1"
algo = "bc"
data = ["rollouts:gcbc-0"]
relabel = {}
[round.config.train]
env_steps = 0
offline_updates = 100
eval_episodes = 4
[round.config.bc]
hidden = [32, 32]
"#;
    let base = scratch("wgrl-rounds-gcbc");
    let (recipe, out) = (base.join("recipe.toml"), base.join("out"));
    std::fs::write(&recipe, recipe_text).unwrap();
    let o = rounds_with(&recipe, &out, &["--seeds", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (root, out) = (out.clone(), out.join("seed-2"));
    let rows = json(&out.join("rounds.json"));
    let summary = |p: std::path::PathBuf| wgrl_data::summarize(&p).unwrap();
    // Every step of the random-arena expert data, relabeled once: one-step episodes.
    let expert = summary(out.join("datasets/nav-expert.mcap"));
    assert_eq!(rows[0]["data_episodes"], expert["steps"]);
    // The rollouts were made at the site and say so; the next round relabeled each of their steps.
    let rollouts = out.join("gcbc-0/rollouts.mcap");
    assert_eq!(wgrl_data::read(&rollouts).unwrap().info.env, "nav:deploy=1,site_seed=7");
    assert_eq!(rows[1]["data_episodes"], summary(rollouts)["steps"]);
    assert_eq!(rows[1]["updates"].as_u64(), Some(100));
    // Elsewhere: `wgrl eval` in random arenas, as the command gives it.
    let eval = Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["eval", "--env", "nav", "--episodes", "6", "--backend", "cpu", "--checkpoint"])
        .arg(out.join("gcbc-1/run"))
        .output()
        .unwrap();
    let direct: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert_eq!(rows[1]["elsewhere_env"], "nav");
    assert_eq!(rows[1]["elsewhere_success"], direct["eval_success_rate"]);
    assert!(rows[0]["elsewhere_success"].as_f64().is_some_and(|s| (0.0..=1.0).contains(&s)));
    let summary = std::fs::read_to_string(root.join("summary.md")).unwrap();
    assert!(summary.contains("| eval success | success on nav |"), "{summary}");
    assert!(root.join("summary-iterations.png").exists(), "Fig. 7's plot of the gcbc rounds");
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn seeds_run_into_their_own_roots_and_are_summarized_with_intervals() {
    let recipe_text = r#"
env = "pendulum"
baseline = "sft"
records = { episodes = 2 }
[[round]]
name = "sft"
algo = "bc"
data = ["expert"]
[round.config.train]
env_steps = 0
offline_updates = 100
eval_episodes = 2
[round.config.bc]
hidden = [16]

[[round]]
name = "more"
algo = "bc"
data = ["expert"]
[round.config.train]
env_steps = 0
offline_updates = 50
eval_episodes = 2
[round.config.bc]
hidden = [16]
"#;
    let base = scratch("wgrl-rounds-seeds");
    let (recipe, out) = (base.join("recipe.toml"), base.join("out"));
    std::fs::write(&recipe, recipe_text).unwrap();
    let o = rounds_with(&recipe, &out, &["--seeds", "1,2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let seed = |s: u64| json(&out.join(format!("seed-{s}/sft/run/config.json")));
    assert_eq!((seed(1)["train"]["seed"].as_u64(), seed(2)["train"]["seed"].as_u64()), (Some(1), Some(2)));
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    let row = summary.lines().find(|l| l.starts_with("| sft | bc |")).expect("a row for the round");
    // The mean, its interval and both seeds' values.
    assert!(row.contains('[') && row.matches(", ").count() >= 2, "{summary}");
    // Against the baseline round, seed by seed: the paired differences of the returns.
    let diffs: Vec<f64> = [1, 2]
        .iter()
        .map(|s| {
            let rows = json(&out.join(format!("seed-{s}/rounds.json")));
            rows[1]["eval_return"].as_f64().unwrap() - rows[0]["eval_return"].as_f64().unwrap()
        })
        .collect();
    let paired = summary.split("Against `sft`").nth(1).expect("the paired table");
    let row = paired.lines().find(|l| l.starts_with("| more |")).expect("a row for the other round");
    let cells: Vec<&str> = row.trim_end_matches(" |").split(" | ").collect();
    let want = format!("{:.3} [", (diffs[0] + diffs[1]) / 2.0);
    assert!(cells[2].starts_with(&want) && cells[2].ends_with(&format!("({:.2}, {:.2})", diffs[0], diffs[1])), "{row}");
    // Pendulum has no success: both rounds' rates are 0, and no start was solved by both.
    assert!(cells[1].starts_with("0.000 [0.000, 0.000]") && !paired.contains("| sft |"), "{paired}");
    assert!(paired.contains("cycle time on the starts both solved s") && cells.last() == Some(&"–"), "{paired}");
    // --report summarizes what finished and runs nothing: seed 3 never ran.
    let o = rounds_with(&recipe, &out, &["--seeds", "1,2,3", "--report"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!out.join("seed-3").exists());
    let report = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(report.starts_with("pendulum over seeds [1, 2, 3]"), "{report}");
    // Two seeds' values per cell, and the paired table of the two.
    let row = report.lines().find(|l| l.starts_with("| more | bc |")).unwrap();
    assert!(row.contains("| 0.000 [0.000, 0.000] (0.00, 0.00) |"), "{report}");
    let want = format!("({:.2}, {:.2})", diffs[0], diffs[1]);
    assert!(report.split("Against `sft`").nth(1).unwrap().contains(&want), "{report}");
    refused(&recipe, &base, [(recipe_text.replace("baseline = \"sft\"", "baseline = \"rl\""), "baseline 'rl'")]);
    std::fs::remove_dir_all(&base).unwrap();
}

/// One recipe on another env (`--env`, the manipulation paper's Table I runs one on all five),
/// each round's policy evaluated again with per-episode records: rounds.json's cycle time is
/// the mean time to success of the records' successful episodes.
#[test]
fn a_recipe_runs_on_another_env_with_records_and_cycle_time() {
    let recipe_text = r#"
env = "pendulum"
records = { episodes = 6 }
[[round]]
name = "sft"
algo = "bc"
data = ["expert"]
[round.config.train]
env_steps = 0
offline_updates = 300
eval_episodes = 2
normalize_obs = true
"#;
    let base = scratch("wgrl-rounds-env");
    let (recipe, out) = (base.join("recipe.toml"), base.join("out"));
    std::fs::write(&recipe, recipe_text).unwrap();
    let o = rounds_with(&recipe, &out, &["--env", "nav"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let config = json(&out.join("sft/run/config.json"));
    assert_eq!(config["env"], "nav");
    let records: Vec<serde_json::Value> = std::fs::read_to_string(out.join("sft/records.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(records.len(), 6);
    let times: Vec<f64> = records.iter().filter_map(|r| r["time_to_success"].as_f64()).collect();
    let rows = json(&out.join("rounds.json"));
    assert_eq!(rows[0]["records_success"].as_f64(), Some(times.len() as f64 / 6.0), "{}", rows[0]);
    match times.len() {
        0 => assert!(rows[0]["cycle_time"].is_null()),
        n => {
            let want = times.iter().sum::<f64>() / n as f64;
            assert!((rows[0]["cycle_time"].as_f64().unwrap() - want).abs() < 1e-9, "{}", rows[0]);
        }
    }
    let table = std::fs::read_to_string(out.join("rounds.md")).unwrap();
    // Only the columns some round fills: records, but no interventions or coverage.
    assert!(table.contains("cycle time s") && !table.contains("intervention steps"), "{table}");
    assert!(!table.contains("coverage") && table.lines().all(|l| l.matches('|').count() == 12), "{table}");
    std::fs::remove_dir_all(&base).unwrap();
}

/// CopRL's online round ([CopRL]'s Fig. 5): a diffusion round's copilot refines a simulated
/// operator's interventions in a later Cal-QL round; rounds.json counts the operator's steps.
#[test]
fn an_online_round_intervenes_through_an_earlier_rounds_copilot() {
    let recipe_text = r#"
env = "pendulum"

[[round]]
name = "copilot"
algo = "diffusion"
data = ["expert"]
[round.config.train]
env_steps = 0
offline_updates = 50
eval_episodes = 1
[round.config.diffusion]
hidden = [16]
steps = 10

[[round]]
name = "coprl"
algo = "calql"
data = ["expert"]
init_from = ""
copilot = "copilot"
[round.config.train]
env_steps = 200
offline_updates = 20
eval_episodes = 1
[round.config.train.intervention]
operator = "expert:noise=0.3"
threshold = 0.0
hold_steps = 4
k_sw = 2
[round.config.calql]
hidden = [16]
batch_size = 16
n_actions = 2
"#;
    let base = scratch("wgrl-rounds-copilot");
    let (recipe, out) = (base.join("recipe.toml"), base.join("out"));
    std::fs::write(&recipe, recipe_text).unwrap();
    let o = rounds_with(&recipe, &out, &["--seeds", "0"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Over the seeds: the online round's success and intervention curves.
    for png in ["summary-success.png", "summary-interventions.png"] {
        assert!(std::fs::read(out.join(png)).unwrap().starts_with(b"\x89PNG"), "{png}");
    }
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    let row = summary.lines().find(|l| l.starts_with("| coprl |")).expect("a row for the round");
    assert!(row.contains("| 200.000 [200.000, 200.000] (200.00) |"), "{summary}");
    let out = out.join("seed-0");
    let rows = json(&out.join("rounds.json"));
    // Threshold 0: the operator holds every online step of the one env.
    assert_eq!(rows[1]["intervention_steps"].as_f64(), Some(200.0), "{}", rows[1]);
    assert!(rows[0]["intervention_steps"].is_null(), "{}", rows[0]);
    let config = json(&out.join("coprl/run/config.json"));
    let copilot = config["train"]["intervention"]["copilot"].as_str().unwrap();
    assert!(copilot.ends_with("copilot/run"), "{config}");
    // The online round's evaluations of success, averaged (its curve's area); none offline.
    let metrics = std::fs::read_to_string(out.join("coprl/run/metrics.jsonl")).unwrap();
    let evals: Vec<f64> = metrics
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|l| l["phase"] == "online")
        .filter_map(|l| l["eval_success"].as_f64())
        .collect();
    assert!(!evals.is_empty());
    let want = evals.iter().sum::<f64>() / evals.len() as f64;
    assert!((rows[1]["online_success_mean"].as_f64().unwrap() - want).abs() < 1e-12, "{}", rows[1]);
    assert!(rows[0]["online_success_mean"].is_null(), "{}", rows[0]);
    assert!(summary.contains("online success, mean over evaluations"), "{summary}");
    assert!(std::fs::read_to_string(out.join("rounds.md")).unwrap().contains("| 200 (not reached) |"));
    // Refused by name: a copilot that is not an earlier diffusion round, or without interventions.
    refused(
        &recipe,
        &base,
        [
            (recipe_text.replace("copilot = \"copilot\"", "copilot = \"coprl\""), "not an earlier diffusion round"),
            (
                recipe_text.replace("[round.config.train.intervention]", "[round.config.other]"),
                "add [round.config.train.intervention]",
            ),
        ],
    );
    std::fs::remove_dir_all(&base).unwrap();
}

/// CopRL's reward classifier ([HIL-SERL]'s): a classifier round fits one on its data, and a
/// later round that names it takes its rewards from it; rounds.md shows the held-out scores.
#[test]
fn a_classifier_round_gives_a_later_round_its_rewards() {
    let base = scratch("wgrl-rounds-classifier");
    let o = Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["collect", "--env", "nav", "--policy", "expert", "--noise", "0.3", "--episodes", "20"])
        .args(["--backend", "cpu", "--out"])
        .arg(base.join("episodes.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let recipe_text = r#"
env = "nav"

[[round]]
name = "clf"
algo = "classifier"
data = ["episodes.mcap"]
[round.config.classifier]
updates = 50
hidden = [16]
holdout = 0.25

[[round]]
name = "iql"
algo = "iql"
data = ["episodes.mcap"]
reward_classifier = "clf"
[round.config.train]
env_steps = 0
offline_updates = 20
eval_episodes = 1
[round.config.iql]
hidden = [16]
batch_size = 16
"#;
    let (recipe, out) = (base.join("recipe.toml"), base.join("out"));
    std::fs::write(&recipe, recipe_text).unwrap();
    for _ in 0..2 {
        let o = rounds(&recipe, &out);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    // The second run found the classifier there and trained none.
    let log = std::fs::read_to_string(out.join("clf/classifier.log")).unwrap();
    assert_eq!(log.matches("held out:").count(), 1, "{log}");
    let saved = json(&out.join("clf/run/classifier.json"));
    let rows = json(&out.join("rounds.json"));
    assert_eq!(rows[0]["classifier_precision"], saved["scores"]["frame_precision"], "{}", rows[0]);
    assert_eq!(rows[0]["classifier_recall"], saved["scores"]["frame_recall"], "{}", rows[0]);
    assert_eq!(rows[0]["data_episodes"].as_u64(), Some(20), "{}", rows[0]);
    let config = json(&out.join("iql/run/config.json"));
    let run = config["train"]["reward_classifier"]["run"].as_str().unwrap();
    assert!(run.ends_with("clf/run"), "{config}");
    let table = std::fs::read_to_string(out.join("rounds.md")).unwrap();
    assert!(table.contains("classifier held out") && table.lines().nth(2).unwrap().starts_with("| clf |"), "{table}");
    // Refused by name: rewards from a round that is no classifier, a classifier that trains.
    refused(
        &recipe,
        &base,
        [
            (
                recipe_text.replace("reward_classifier = \"clf\"", "reward_classifier = \"iql\""),
                "not an earlier classifier round",
            ),
            (
                recipe_text.replace("[round.config.classifier]", "[round.config.train]"),
                "takes data and a [classifier] table only",
            ),
            (recipe_text.replace("holdout = 0.25", "holdout = 0.25\nlayers = 2"), "unknown field `layers`"),
            (
                recipe_text.replace("reward_classifier = \"clf\"", "init_from = \"clf\""),
                "init_from 'clf' is not an earlier round that trains a policy",
            ),
        ],
    );
    std::fs::remove_dir_all(&base).unwrap();
}

/// CopRL's interleaving: an online round records its own training episodes
/// (`record_episodes`), and a later round trains on them (`training:<round>`).
#[test]
fn a_later_round_trains_on_an_online_rounds_own_episodes() {
    let recipe_text = r#"
env = "pendulum"

[[round]]
name = "online"
algo = "sac"
[round.config.train]
env_steps = 400
num_envs = 2
learning_starts = 100
eval_episodes = 1
record_episodes = true
[round.config.sac]
hidden = [16]
batch_size = 16

[[round]]
name = "bc"
algo = "bc"
data = ["training:online"]
init_from = ""
[round.config.train]
env_steps = 0
offline_updates = 20
eval_episodes = 1
"#;
    let base = scratch("wgrl-rounds-training");
    let (recipe, out) = (base.join("recipe.toml"), base.join("out"));
    std::fs::write(&recipe, recipe_text).unwrap();
    let o = rounds(&recipe, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = json(&out.join("rounds.json"));
    // 200 steps of each of the 2 envs: one whole episode each.
    assert_eq!(rows[1]["data_episodes"].as_u64(), Some(2), "{}", rows[1]);
    let config = json(&out.join("bc/run/config.json"));
    assert!(config["train"]["dataset"].as_str().unwrap().ends_with("online/run/episodes.mcap"), "{config}");
    refused(&recipe, &base, [(recipe_text.replace("record_episodes = true", ""), "that records its online episodes")]);
    std::fs::remove_dir_all(&base).unwrap();
}
