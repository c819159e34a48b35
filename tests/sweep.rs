//! `wgrl sweep` and `wgrl baselines run`: expansion (grid, tied lists, stable ids, checked
//! configs), trials run into their own directories, finished ones skipped, started ones redone.

mod common;

use common::{logged_updates, wait_for};
use serde_json::Value;

fn wgrl(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = wgrl(args);
    assert!(o.status.success(), "wgrl {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).to_string()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wgrl-sweep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

const SWEEP: &str = r#"
[axes]
env = ["drawer"]
algo = ["bc", "td3bc"]
dataset = ["medium"]
seed = [0, 1]

[[tied]]
"train.offline_updates" = [4, 6]
"train.eval_episodes" = [2, 3]

[base.train]
env_steps = 0
eval_every = 2
log_every = 2

[base.td3bc]
alpha = 2.0
"#;

fn trials(root: &std::path::Path) -> Vec<Value> {
    let text = std::fs::read_to_string(root.join("trials.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn a_sweep_expands_into_ordered_trials_with_stable_ids() {
    let file = tmp("expand.toml");
    std::fs::write(&file, SWEEP).unwrap();
    let (a, b) = (tmp("expand-a"), tmp("expand-b"));
    for root in [&a, &b] {
        let _ = std::fs::remove_dir_all(root);
        ok(&["sweep", "expand", file.to_str().unwrap(), "--out", root.to_str().unwrap()]);
    }
    let t = trials(&a);
    assert_eq!(t, trials(&b), "the same sweep gives the same trials");
    // 2 algos x 2 seeds x 2 tied points, the last axis fastest.
    assert_eq!(t.len(), 8);
    let key = |x: &Value| (x["algo"].as_str().unwrap().to_string(), x["seed"].as_u64().unwrap());
    assert_eq!(key(&t[0]), ("bc".into(), 0));
    assert_eq!(key(&t[2]), ("bc".into(), 1));
    assert_eq!(key(&t[4]), ("td3bc".into(), 0));
    assert!(t[0]["config"].as_str().unwrap().contains("offline_updates = 4"));
    assert!(t[1]["config"].as_str().unwrap().contains("offline_updates = 6"));
    // The base table of a learner reaches its trials only.
    assert!(
        t[4]["config"].as_str().unwrap().contains("alpha = 2.0") && !t[0]["config"].as_str().unwrap().contains("alpha")
    );
    // Ids: the config's hash, then the seed; seeds of one config share the hash.
    let id = |i: usize| t[i]["id"].as_str().unwrap().to_string();
    assert_eq!(id(0).replace("-s0", ""), id(2).replace("-s1", ""));
    assert_ne!(id(0), id(1));
    let mut ids: Vec<String> = (0..8).map(id).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 8);
    // Axes vary in the order written, the last fastest (not in the order of their names).
    let written = tmp("written.toml");
    std::fs::write(
        &written,
        "[axes]\nseed = [0, 1]\nenv = [\"drawer\"]\nalgo = [\"bc\", \"td3bc\"]\ndataset = [\"medium\"]\n",
    )
    .unwrap();
    let w = tmp("written");
    let _ = std::fs::remove_dir_all(&w);
    ok(&["sweep", "expand", written.to_str().unwrap(), "--out", w.to_str().unwrap()]);
    let order: Vec<(String, u64)> = trials(&w).iter().map(key).collect();
    assert_eq!(order, [("bc", 0), ("td3bc", 0), ("bc", 1), ("td3bc", 1)].map(|(a, s)| (a.to_string(), s)));
    // Expanding another sweep into the same root is refused.
    std::fs::write(&file, SWEEP.replace("seed = [0, 1]", "seed = [0, 1, 2]")).unwrap();
    let o = wgrl(&["sweep", "expand", file.to_str().unwrap(), "--out", a.to_str().unwrap()]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("holds another expansion"));
}

#[test]
fn bad_sweeps_name_what_is_wrong() {
    let cases = [
        (SWEEP.replace("\"train.eval_episodes\" = [2, 3]", "\"train.eval_episodes\" = [2]"), "differ in length"),
        (SWEEP.replace("[base.td3bc]\nalpha", "[base.td3bc]\nalhpa"), "alhpa"),
        (SWEEP.replace("dataset = [\"medium\"]", "dataset = [\"meduim\"]"), "'meduim' is not a dataset kind"),
        (SWEEP.replace("seed = [0, 1]", "seed = [0, 1]\nnoise = [1]"), "axis noise"),
        (SWEEP.replace("[base.train]\n", "[base.train]\nseed = 3\n"), "train.seed: set by the sweep"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let file = tmp(&format!("bad{i}.toml"));
        std::fs::write(&file, text).unwrap();
        let o = wgrl(&["sweep", "expand", file.to_str().unwrap(), "--out", tmp(&format!("bad{i}")).to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle), "case {i}: {err}");
    }
}

#[test]
fn trials_run_once_into_their_directories_and_a_started_one_is_redone() {
    let file = tmp("run.toml");
    std::fs::write(&file, SWEEP).unwrap();
    let root = tmp("run-root");
    let _ = std::fs::remove_dir_all(&root);
    let r = root.to_str().unwrap();
    ok(&["sweep", "expand", file.to_str().unwrap(), "--out", r]);
    let t = trials(&root);
    let dir = |i: usize| root.join(t[i]["id"].as_str().unwrap());
    // SLURM_ARRAY_TASK_ID picks the trial when no index is given.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["sweep", "run", r])
        .env("SLURM_ARRAY_TASK_ID", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(dir(1).join("summary.json").exists() && !dir(0).exists());
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(dir(1).join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        (summary["algo"].as_str(), summary["seed"].as_u64(), summary["updates"].as_u64()),
        (Some("bc"), Some(0), Some(6))
    );
    let meta: Value = serde_json::from_str(&std::fs::read_to_string(dir(1).join("meta.json")).unwrap()).unwrap();
    assert_eq!(
        (meta["task"].as_str(), meta["exit"].as_i64(), meta["resumed"].as_bool()),
        (Some("1"), Some(0), Some(false))
    );
    assert!(meta["ended"].as_f64().unwrap() >= meta["started"].as_f64().unwrap());
    // The standard dataset was made once, under the root.
    assert!(root.join("datasets/drawer-medium.mcap").exists());
    // A finished trial is not run again.
    let before = std::fs::metadata(dir(1).join("summary.json")).unwrap().modified().unwrap();
    ok(&["sweep", "run", r, "--index", "1"]);
    assert_eq!(before, std::fs::metadata(dir(1).join("summary.json")).unwrap().modified().unwrap());
    // A trial that started and left no checkpoint starts over.
    std::fs::create_dir_all(dir(2)).unwrap();
    std::fs::write(dir(2).join("config.json"), "{ torn").unwrap();
    let status = ok(&["sweep", "status", r]);
    assert!(status.contains("1 done") && status.contains("1 started") && status.contains("6 missing"), "{status}");
    ok(&["sweep", "run", r, "--indices", "2..4"]);
    assert!(dir(2).join("summary.json").exists() && dir(3).join("summary.json").exists());
    // A trial killed after its last checkpoint, before its summary: resumed from the checkpoint.
    std::fs::remove_file(dir(3).join("summary.json")).unwrap();
    ok(&["sweep", "run", r, "--index", "3"]);
    let meta: Value = serde_json::from_str(&std::fs::read_to_string(dir(3).join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["resumed"].as_bool(), Some(true));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(dir(3).join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["updates"].as_u64(), Some(6));
    // A trial whose training fails is reported as failed.
    std::fs::create_dir_all(dir(4)).unwrap();
    std::fs::write(dir(4).join("meta.json"), r#"{"exit": 1, "ended": 0.0}"#).unwrap();
    std::fs::write(dir(4).join("train.log"), "starting\nerror: train.dataset: no episodes left after filtering\n\n")
        .unwrap();
    let status = ok(&["sweep", "status", r]);
    assert!(
        status.contains("1 failed") && status.contains("failed: error: train.dataset: no episodes left"),
        "{status}"
    );
    // A trial's log holds what its `wgrl train` printed.
    assert!(std::fs::read_to_string(dir(1).join("train.log")).unwrap().contains("run directory"));
    // Only finished trials are exported (1, 2 and 3; 4 failed, the others have not run).
    let exported = tmp("run-export");
    let _ = std::fs::remove_dir_all(&exported);
    let e = exported.to_str().unwrap();
    assert!(ok(&["baselines", "export", r, "--out", e]).contains("3 of 8 trials finished"));
    let trial_dirs =
        |d: &std::path::Path| std::fs::read_dir(d).unwrap().filter(|e| e.as_ref().unwrap().path().is_dir()).count();
    assert_eq!(trial_dirs(&exported), 3);
    let o = wgrl(&["sweep", "run", r, "--index", "8"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("has 8 trials"));
    // The suite command: the same expansion, the rest of the trials, then the scores.
    ok(&["baselines", "run", file.to_str().unwrap(), "--out", r]);
    assert!(ok(&["sweep", "status", r]).contains("8 trials: 8 done"));
    let csv = std::fs::read_to_string(root.join("scores.csv")).unwrap();
    assert_eq!(csv.lines().count(), 9, "{csv}");
    assert!(std::fs::read_to_string(root.join("baselines.md")).unwrap().contains("| drawer | td3bc | medium |"));
    // Exported again, all of them: without checkpoints, scored alike, and taken as done in a new
    // run root they are copied into (the suite runs nothing there, not even a dataset).
    assert!(ok(&["baselines", "export", r, "--out", e]).contains("8 of 8 trials finished"));
    let id1 = t[1]["id"].as_str().unwrap();
    assert!(dir(1).join("checkpoint").exists() && exported.join(id1).join("summary.json").exists());
    assert!(!exported.join(id1).join("checkpoint").exists() && !exported.join("datasets").exists());
    ok(&["aggregate", e]);
    assert_eq!(std::fs::read_to_string(exported.join("scores.csv")).unwrap(), csv);
    let again = tmp("run-again");
    let _ = std::fs::remove_dir_all(&again);
    assert!(std::process::Command::new("cp").arg("-r").arg(&exported).arg(&again).status().unwrap().success());
    ok(&["baselines", "run", file.to_str().unwrap(), "--out", again.to_str().unwrap()]);
    assert!(ok(&["sweep", "status", again.to_str().unwrap()]).contains("8 trials: 8 done"));
    assert!(!again.join("datasets").exists() && !again.join(id1).join("checkpoint").exists());
    // An export inside the run root would be counted twice by `wgrl aggregate ROOT`.
    let o = wgrl(&["baselines", "export", r, "--out", root.join("export").to_str().unwrap()]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("inside"));
    assert!(!root.join("export").exists());
}

/// The shipped suites expand, every trial's config checked; the recipe keeps its label.
#[test]
fn the_shipped_baseline_suites_expand() {
    for (name, count) in [("offline", 630), ("online", 180)] {
        let root = tmp(&format!("shipped-{name}"));
        let _ = std::fs::remove_dir_all(&root);
        let file = format!("{}/configs/baselines/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        ok(&["sweep", "expand", &file, "--out", root.to_str().unwrap()]);
        let t = trials(&root);
        assert_eq!(t.len(), count, "{name}");
        let envs: std::collections::BTreeSet<&str> = t.iter().map(|x| x["env"].as_str().unwrap()).collect();
        assert_eq!(envs.len(), wgrl_envs::NAMES.len(), "{name} covers every env");
    }
    let t = trials(&tmp("shipped-online"));
    let labels: std::collections::BTreeSet<&str> = t.iter().map(|x| x["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["calql", "coprl", "rlpd", "sac"].into_iter().collect());
}

fn expand_short_and_long(name: &str) -> (std::path::PathBuf, Vec<std::path::PathBuf>) {
    let file = tmp(&format!("{name}.toml"));
    std::fs::write(&file, common::short_and_long("[0]")).unwrap();
    let root = tmp(name);
    let _ = std::fs::remove_dir_all(&root);
    ok(&["sweep", "expand", file.to_str().unwrap(), "--out", root.to_str().unwrap()]);
    let dirs = trials(&root).iter().map(|t| root.join(t["id"].as_str().unwrap())).collect();
    (root, dirs)
}

/// SIGTERM to `sweep run` alone (as a scheduler's warning reaches it) reaches the trial: it
/// checkpoints and is marked interrupted, not done, and no later trial starts; the next run
/// resumes it from that checkpoint.
#[test]
fn a_signalled_sweep_checkpoints_its_trial_and_the_next_run_resumes_it() {
    let (root, dirs) = expand_short_and_long("signalled");
    let r = root.to_str().unwrap();
    ok(&["sweep", "run", r, "--index", "0"]);
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["sweep", "run", r, "--indices", "1..2"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for("the long trial's first checkpoint", 300, || dirs[1].join("checkpoint").is_dir());
    assert!(std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("interrupted: trial 1 checkpointed"), "{err}");
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(dirs[1].join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true, "{summary}");
    let stopped_at = summary["updates"].as_u64().unwrap();
    assert!((500..20000).contains(&stopped_at), "{summary}");
    assert!(ok(&["sweep", "status", r]).contains("2 trials: 1 done, 1 interrupted"));
    // An interrupted run is not a result.
    let agg = wgrl(&["aggregate", r, "--out", tmp("signalled-agg").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&agg.stderr).contains("interrupted, left out"));

    let first_started = std::fs::read_to_string(dirs[0].join("meta.json")).unwrap();
    ok(&["sweep", "run", r, "--all"]);
    assert!(ok(&["sweep", "status", r]).contains("2 trials: 2 done"));
    assert_eq!(std::fs::read_to_string(dirs[0].join("meta.json")).unwrap(), first_started, "trial 0 ran once");
    let meta: Value = serde_json::from_str(&std::fs::read_to_string(dirs[1].join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["resumed"], true);
    assert!(meta["adapter"].as_str().unwrap().starts_with("native ("), "{meta}");
    // Resumed from the checkpoint: the log goes on from where it stopped, nothing logged twice.
    let updates = logged_updates(&dirs[1]);
    assert!(updates.windows(2).all(|w| w[0] < w[1]), "{updates:?}");
    assert_eq!(*updates.last().unwrap(), 20000);
}

/// A trial another live task holds is refused, naming the lock; a dead task's lock is taken over.
#[test]
fn two_tasks_on_one_trial_do_not_interleave() {
    let (root, dirs) = expand_short_and_long("locked");
    let r = root.to_str().unwrap();
    let id = dirs[0].file_name().unwrap().to_str().unwrap().to_string();
    let lock = root.join(format!("{id}.lock"));
    let host = std::fs::read_to_string("/etc/hostname").unwrap_or_default().trim().to_string();
    // This test process is alive: its lock holds.
    std::fs::write(&lock, format!("{host} {}", std::process::id())).unwrap();
    let o = wgrl(&["sweep", "run", r, "--index", "0"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("being written by another process") && err.contains(".lock"), "{err}");
    assert!(!dirs[0].join("summary.json").exists());
    // A process id that is not running (beyond the kernel's pid_max): taken over.
    std::fs::write(&lock, format!("{host} 4194305")).unwrap();
    ok(&["sweep", "run", r, "--index", "0"]);
    assert!(dirs[0].join("summary.json").exists() && !lock.exists());
}

/// `sweep slurm` writes the job array (a task per trial, the limits asked for, requeue and the
/// warning signal) and refuses what could not run.
#[test]
fn sweep_slurm_writes_a_job_array() {
    let (root, _) = expand_short_and_long("slurm-script");
    let r = root.to_str().unwrap();
    let args = ["--partition", "gpu", "--gpus-per-task", "1", "--cpus-per-task", "4", "--time", "2:00:00"];
    ok(&[&["sweep", "slurm", r, "--max-parallel", "1", "--backend", "gpu"][..], &args[..]].concat());
    let script = std::fs::read_to_string(root.join("slurm.sh")).unwrap();
    for line in [
        "#SBATCH --array=0-1%1",
        "#SBATCH --partition=gpu",
        "#SBATCH --gpus-per-task=1",
        "#SBATCH --cpus-per-task=4",
        "#SBATCH --time=2:00:00",
        "#SBATCH --requeue",
        "#SBATCH --signal=B:USR1@120",
        "trap on_warning USR1",
    ] {
        assert!(script.lines().any(|l| l == line), "no '{line}' in\n{script}");
    }
    assert!(
        script.contains(&format!("sweep run '{}' --backend gpu &", std::fs::canonicalize(&root).unwrap().display()))
    );
    let o = wgrl(&["sweep", "slurm", r, "--gpus-per-task", "1"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--backend gpu"));
    let o = wgrl(&["sweep", "slurm", r, "--backend", "tpu"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--backend tpu"));
}
