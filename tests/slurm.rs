//! `wgrl sweep slurm --submit` on a real Slurm: the sweep runs as a job array, at most two tasks
//! at once, and a task cancelled mid-trial (`scancel`) and requeued resumes its trial from the
//! checkpoint while nothing else runs twice. Needs a cluster the Slurm commands reach
//! (`scripts/slurm-local.sh start DIR` starts a single-node one; `.ci/run` does); without one the
//! test prints a SKIP line, and fails instead under `WGRL_REQUIRE_SLURM=1`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;

use common::{logged_updates, wait_for};
use serde_json::Value;

fn ok(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().unwrap();
    assert!(o.status.success(), "wgrl {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).to_string()
}

fn slurm(cmd: &str, args: &[&str]) -> String {
    let o = Command::new(cmd).args(args).output().unwrap_or_else(|e| panic!("{cmd}: {e}"));
    assert!(o.status.success(), "{cmd} {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).to_string()
}

fn cluster_or_skip(test: &str) -> bool {
    let up = Command::new("sinfo").arg("-h").output().is_ok_and(|o| o.status.success());
    if !up {
        assert!(
            std::env::var("WGRL_REQUIRE_SLURM").as_deref() != Ok("1"),
            "{test}: WGRL_REQUIRE_SLURM=1 but no Slurm cluster answers sinfo"
        );
        eprintln!("SKIP {test}: no Slurm cluster (scripts/slurm-local.sh starts one)");
    }
    up
}

fn queued(job: &str) -> bool {
    !slurm("squeue", &["-h", "-j", job]).trim().is_empty()
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_sweep_runs_as_a_slurm_array_and_a_cancelled_task_resumes_when_requeued() {
    if !cluster_or_skip("a_sweep_runs_as_a_slurm_array_and_a_cancelled_task_resumes_when_requeued") {
        return;
    }
    let base = std::env::temp_dir().join(format!("wgrl-slurm-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let file = base.join("sweep.toml");
    std::fs::write(&file, common::short_and_long("[0, 1, 2, 3]")).unwrap();
    let root = base.join("root");
    let r = root.to_str().unwrap();
    ok(&["sweep", "expand", file.to_str().unwrap(), "--out", r]);
    let trials: Vec<Value> = std::fs::read_to_string(root.join("trials.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let dir = |i: usize| -> PathBuf { root.join(trials[i]["id"].as_str().unwrap()) };
    // The last axis (the seed) varies fastest: trials 0-3 short, 4-7 long.
    let long: Vec<usize> =
        (0..8).filter(|&i| trials[i]["config"].as_str().unwrap().contains("offline_updates = 20000")).collect();
    assert_eq!(long, [4, 5, 6, 7]);

    let started = Instant::now();
    let out = ok(&["sweep", "slurm", r, "--max-parallel", "2", "--cpus-per-task", "1", "--submit"]);
    let job = out.split("submitted job ").nth(1).unwrap().split(';').next().unwrap().trim().to_string();
    // Cancel trial 5's task once it has checkpointed.
    let task = format!("{job}_5");
    wait_for("trial 5's first checkpoint", 600, || dir(5).join("checkpoint").is_dir());
    slurm("scancel", &[&task]);
    wait_for("the cancelled task to end", 120, || !queued(&task));
    wait_for("the others", 900, || !queued(&job));
    let all_done = started.elapsed();
    let status = ok(&["sweep", "status", r]);
    assert!(status.contains("8 trials: 7 done, 1 interrupted"), "{status}");
    let cut = json(&dir(5).join("summary.json"));
    assert_eq!(cut["interrupted"], true, "{cut}");
    let stopped_at = cut["updates"].as_u64().unwrap();
    let metas: Vec<String> = (0..8).map(|i| std::fs::read_to_string(dir(i).join("meta.json")).unwrap()).collect();

    // Requeued (and let start now: Slurm holds a requeued job back a while), it resumes.
    slurm("scontrol", &["requeue", &task]);
    slurm("scontrol", &["update", &format!("JobId={task}"), "StartTime=now"]);
    wait_for("the requeued task", 600, || {
        std::thread::sleep(Duration::from_secs(1));
        !queued(&task)
    });
    assert!(ok(&["sweep", "status", r]).contains("8 trials: 8 done"));
    for (i, before) in metas.iter().enumerate() {
        let s = json(&dir(i).join("summary.json"));
        assert_eq!(s["interrupted"], false);
        assert_eq!(s["updates"].as_u64().unwrap(), if i < 4 { 300 } else { 20000 }, "trial {i}");
        let meta = json(&dir(i).join("meta.json"));
        assert_eq!(meta["task"].as_str(), Some(i.to_string().as_str()), "trial {i} ran as task {i}");
        if i != 5 {
            let now = std::fs::read_to_string(dir(i).join("meta.json")).unwrap();
            assert_eq!(&now, before, "trial {i} ran once");
        }
    }
    let meta = json(&dir(5).join("meta.json"));
    assert_eq!(meta["resumed"], true);
    let updates = logged_updates(&dir(5));
    assert!(updates.windows(2).all(|w| w[0] < w[1]), "resumed from the checkpoint, nothing twice: {updates:?}");
    eprintln!(
        "slurm: 8 trials (one cancelled at {stopped_at} updates) in {:.1} s from sbatch; the requeued one in {:.1} s more",
        all_done.as_secs_f64(),
        started.elapsed().as_secs_f64() - all_done.as_secs_f64()
    );
}
