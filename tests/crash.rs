//! `kill -9` anywhere in an offline `wgrl train` loses nothing. After every kill the run
//! directory holds a whole checkpoint or none yet, `--resume` goes on from it, and the run ends
//! bit for bit where an uninterrupted run ends: the same losses at every logged update (each
//! logged once), the same normalizer statistics and position, the same summary. `WGRL_KILLS` sets the kills (default 6;
//! the note's longer run used more).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

const CONFIG: &str = r#"
[train]
env_steps = 0
offline_updates = 3000
dataset_policy = "expert"
dataset_noise = 0.3
dataset_episodes = 8
eval_every = 1000
eval_episodes = 2
log_every = 100
checkpoint_every = 100
normalize_obs = true

[td3bc]
hidden = [32, 32]
batch_size = 64
"#;

fn train(dir: &Path, config: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_wgrl"));
    if dir.join("checkpoint").is_dir() {
        c.args(["train", "--env", "pendulum", "--algo", "td3bc", "--resume"]).arg(dir);
    } else {
        let _ = std::fs::remove_dir_all(dir);
        c.args(["train", "--env", "pendulum", "--algo", "td3bc", "--seed", "3", "--config"])
            .arg(config)
            .arg("--out")
            .arg(dir);
    }
    c.stdout(Stdio::null()).stderr(Stdio::null());
    c
}

/// A JSON file without its wall-clock fields.
fn without_wall(text: &str) -> Value {
    let mut v: Value = serde_json::from_str(text).unwrap();
    if let Some(m) = v.as_object_mut() {
        m.remove("wall_seconds");
    }
    v
}

fn metrics(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap().lines().map(without_wall).collect()
}

/// The checkpoint's progress (position, normalizer statistics) without its wall time.
fn progress(dir: &Path) -> Value {
    without_wall(&std::fs::read_to_string(dir.join("checkpoint/progress.json")).unwrap())
}

#[test]
fn an_offline_run_killed_anywhere_resumes_to_the_uninterrupted_result() {
    let kills: usize = std::env::var("WGRL_KILLS").ok().and_then(|v| v.parse().ok()).unwrap_or(6);
    let base = std::env::temp_dir().join(format!("wgrl-crash-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let config = base.join("run.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let (whole, killed) = (base.join("whole"), base.join("killed"));
    assert!(train(&whole, &config).status().unwrap().success());
    let whole_run = std::time::Instant::now();
    assert!(train(&base.join("timing"), &config).status().unwrap().success());
    let run_ms = whole_run.elapsed().as_millis() as u64;

    // Kills at moments spread over a run's length (a small LCG: the same moments every time).
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    let mut killed_at = Vec::new();
    for _ in 0..kills {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let after = 50 + (x >> 33) % (run_ms / 3).max(100);
        let mut child = train(&killed, &config).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(after));
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        // Whatever the moment: a whole checkpoint, or none yet.
        if killed.join("checkpoint").is_dir() {
            let p: Value =
                serde_json::from_str(&std::fs::read_to_string(killed.join("checkpoint/progress.json")).unwrap())
                    .expect("the checkpoint's progress is whole");
            killed_at.push(p["updates"].as_u64().unwrap());
        }
    }
    // Then let it finish (resumed once more, or it had already finished before a kill).
    if !killed.join("summary.json").exists() {
        assert!(train(&killed, &config).status().unwrap().success());
    }
    eprintln!("{kills} kills; checkpoints at kill time: {killed_at:?}");
    assert!(killed_at.iter().any(|&u| u > 0 && u < 3000), "some kill landed mid-run: {killed_at:?}");
    assert_eq!(metrics(&killed), metrics(&whole), "every update logged once, with the same numbers");
    let summary = |d: &Path| without_wall(&std::fs::read_to_string(d.join("summary.json")).unwrap());
    assert_eq!(summary(&killed), summary(&whole));
    // The network files themselves differ in burn's per-process parameter ids; the losses logged
    // every 100 updates above, equal to the last bit, are what holds them to each other.
    assert_eq!(progress(&killed), progress(&whole), "the same position and normalizer statistics");
}
