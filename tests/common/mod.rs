//! What the sweep tests (tests/sweep.rs, tests/slurm.rs) share.

use std::path::Path;

/// Pendulum BC on the `expert` dataset, one short (300 updates) and one long (20 000, some
/// seconds, checkpointing every 500) trial per seed of `seeds` (a TOML list), the seed varying
/// fastest.
pub fn short_and_long(seeds: &str) -> String {
    format!(
        r#"
[axes]
env = ["pendulum"]
algo = ["bc"]
dataset = ["expert"]
"train.offline_updates" = [300, 20000]
seed = {seeds}

[base.train]
env_steps = 0
eval_every = 20000
eval_episodes = 2
checkpoint_every = 500
log_every = 500

[base.bc]
hidden = [64, 64]
"#
    )
}

pub fn wait_for(what: &str, secs: u64, mut done: impl FnMut() -> bool) {
    let start = std::time::Instant::now();
    while !done() {
        assert!(start.elapsed().as_secs() < secs, "waited {secs} s for {what}");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// Every `updates` a run logged, in order.
pub fn logged_updates(dir: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["updates"].as_u64().unwrap()).collect()
}
