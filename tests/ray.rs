//! `scripts/ray_sweep.py` on a real local Ray (`ray start --head`, two CPUs, its own token and
//! temp dir): a sweep's trials run as Ray tasks, at most two at once, each once, and a rerun
//! submits nothing. Needs Python with `ray` (`.ci/run` installs it); without it the test prints a
//! SKIP line, and fails instead under `WGRL_REQUIRE_PYTHON=1`.

use std::process::Command;

use serde_json::Value;
use wgrl_engine::testing::python_has;

fn ok(cmd: &mut Command) -> String {
    let o = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        o.status.success(),
        "{cmd:?}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

const SWEEP: &str = r#"
[axes]
env = ["pendulum"]
algo = ["bc", "td3bc"]
dataset = ["expert"]
seed = [0, 1, 2, 3]

[base.train]
env_steps = 0
offline_updates = 300
eval_every = 300
eval_episodes = 2

[base.bc]
hidden = [32]

[base.td3bc]
hidden = [32]
"#;

/// Stops the test's Ray however the test ends.
struct Ray(Vec<(String, String)>);

impl Drop for Ray {
    fn drop(&mut self) {
        let _ = Command::new("ray").arg("stop").envs(self.0.iter().cloned()).output();
    }
}

#[test]
fn a_sweep_runs_as_ray_tasks() {
    if !python_has("ray", "a_sweep_runs_as_ray_tasks") {
        return;
    }
    let base = std::env::temp_dir().join(format!("wgrl-ray-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    // Ray asks for a token; this cluster's own.
    let token = base.join("token");
    std::fs::write(&token, format!("{:032x}{:032x}", std::process::id(), rand_bits())).unwrap();
    let env = vec![("RAY_AUTH_TOKEN_PATH".to_string(), token.display().to_string())];
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let address = format!("127.0.0.1:{port}");
    let ray_tmp = base.join("ray");
    ok(Command::new("ray")
        .args(["start", "--head", "--node-ip-address", "127.0.0.1", "--port", &port.to_string()])
        .args(["--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats", "--temp-dir"])
        .arg(&ray_tmp)
        .envs(env.iter().cloned()));
    let _ray = Ray(env.clone());

    let file = base.join("sweep.toml");
    std::fs::write(&file, SWEEP).unwrap();
    let root = base.join("root");
    let wgrl = env!("CARGO_BIN_EXE_wgrl");
    ok(Command::new(wgrl).args(["sweep", "expand"]).arg(&file).arg("--out").arg(&root));
    let script = format!("{}/scripts/ray_sweep.py", env!("CARGO_MANIFEST_DIR"));
    let launch = || {
        let mut c = Command::new("python3");
        c.arg(&script).arg(&root).args(["--address", &address, "--cpus-per-trial", "1", "--max-parallel", "2"]);
        c.args(["--wgrl", wgrl]).envs(env.iter().cloned());
        c
    };
    let out = ok(&mut launch());
    assert!(out.contains("8 trials to run of 8"), "{out}");
    assert_eq!(out.lines().filter(|l| l.ends_with(": done")).count(), 8, "{out}");
    let status = ok(Command::new(wgrl).args(["sweep", "status"]).arg(&root));
    assert!(status.contains("8 trials: 8 done"), "{status}");
    for line in std::fs::read_to_string(root.join("trials.jsonl")).unwrap().lines() {
        let t: Value = serde_json::from_str(line).unwrap();
        let meta: Value = serde_json::from_str(
            &std::fs::read_to_string(root.join(t["id"].as_str().unwrap()).join("meta.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(meta["resumed"], false, "each trial ran once, from the start");
    }
    // Done trials are not submitted again.
    assert!(ok(&mut launch()).contains("0 trials to run of 8"));
}

fn rand_bits() -> u128 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos()
}
