//! Smoke tests of the `wgrl` binary: info, bench, replay, collect, dataset, train, eval, and
//! one-line errors.

use serde_json::Value;
use std::process::{Command, Output};

fn wgrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wgrl")).args(args).output().expect("run wgrl")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// stderr without the driver's own noise (the Vulkan loader may print a line on headless hosts).
fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).lines().filter(|l| !l.contains("XDG_RUNTIME_DIR")).collect::<Vec<_>>().join("\n")
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("wgrl-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// `wgrl collect` of `episodes` episodes on the CPU backend into `path`; `extra` adds flags.
fn collect(
    path: &std::path::Path,
    env: &str,
    policy: &str,
    episodes: usize,
    num_envs: usize,
    extra: &[&str],
) -> Output {
    let (episodes, num_envs) = (episodes.to_string(), num_envs.to_string());
    let mut args = vec!["collect", "--env", env, "--policy", policy, "--episodes", &episodes, "--num-envs", &num_envs];
    args.extend(["--backend", "cpu", "--out", path.to_str().unwrap()]);
    args.extend(extra);
    wgrl(&args)
}

/// Asserts a failure with exactly one line on stderr that contains `needle`.
fn fails_with(o: &Output, needle: &str) {
    assert!(!o.status.success(), "expected failure, stdout {}", stdout(o));
    let err = stderr(o);
    assert_eq!(err.lines().count(), 1, "error is not one line: {err:?}");
    assert!(err.starts_with("error: ") && err.contains(needle), "{err:?} does not mention {needle:?}");
}

#[test]
fn info_lists_backends() {
    let o = wgrl(&["info", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["cpu"]["backend"], "cpu");
    assert!(v["adapters"].is_array() && v["auto"].is_string());
    let o = wgrl(&["info"]);
    assert!(o.status.success() && stdout(&o).contains("cpu backend"));
}

#[test]
fn bench_writes_records() {
    let path = tmp("bench.json");
    let o = wgrl(&[
        "bench",
        "--env",
        "pendulum,nav",
        "--backend",
        "cpu",
        "--num-envs",
        "1,64",
        "--steps",
        "20",
        "--json",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let records: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(records.len(), 4);
    for r in &records {
        for key in ["env", "backend", "adapter", "num_envs", "steps", "seconds", "env_steps_per_sec", "startup_seconds"]
        {
            assert!(!r[key].is_null(), "record lacks {key}: {r}");
        }
        assert_eq!(r["steps"], 20);
        assert_eq!(r["backend"], "cpu");
        assert!(r["env_steps_per_sec"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(records[3]["env"], "nav");
    assert_eq!(records[3]["num_envs"], 64);
}

#[test]
fn bench_times_learner_updates_with_config_overrides() {
    let path = tmp("bench-learner.json");
    let o = wgrl(&[
        "bench",
        "--env",
        "nav",
        "--backend",
        "cpu",
        "--learner",
        "cql,bc",
        "--steps",
        "2",
        "--set",
        "hidden=[32,32]",
        "--set",
        "batch_size=16",
        "--json",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let records: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(records.len(), 2);
    for (r, algo) in records.iter().zip(["cql", "bc"]) {
        assert_eq!(r["algo"], algo);
        assert_eq!(r["env"], "nav");
        assert_eq!(r["updates"], 2);
        assert_eq!(r["batch_size"], 16);
        assert_eq!(r["config"]["hidden"], serde_json::json!([32, 32]), "{r}");
        assert!(r["updates_per_sec"].as_f64().unwrap() > 0.0);
    }
    // Bad input names what was wrong.
    let o = wgrl(&["bench", "--env", "pendulum", "--backend", "cpu", "--learner", "cql", "--set", "n_actoins=4"]);
    assert!(!o.status.success() && stderr(&o).contains("n_actoins: unknown key"), "{}", stderr(&o));
    let o = wgrl(&["bench", "--env", "pendulum", "--backend", "cpu", "--learner", "dqn"]);
    assert!(!o.status.success() && stderr(&o).contains("'dqn' is not one of"), "{}", stderr(&o));
    let o = wgrl(&["bench", "--env", "pendulum", "--backend", "cpu", "--set", "utd=2"]);
    assert!(!o.status.success() && stderr(&o).contains("--set: learner config overrides need --learner"));
}

#[test]
fn bench_times_recording_next_to_the_simulation_alone() {
    let path = tmp("bench-record.json");
    let args = ["bench", "--env", "pendulum", "--backend", "cpu", "--num-envs", "64", "--steps", "20", "--record"];
    let o = wgrl(&args.into_iter().chain(["--json", path.to_str().unwrap()]).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let records: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(records.len(), 2, "the simulation alone, then recorded");
    let (alone, recorded) = (&records[0], &records[1]);
    assert!(alone.get("recording_overhead").is_none());
    assert!(recorded["mode"].as_str().unwrap().starts_with("recorded to MCAP"), "{recorded}");
    // At least a second of collection: pendulum's 200-step episodes complete many times over.
    assert!(recorded["seconds"].as_f64().unwrap() >= 1.0);
    assert!(recorded["episodes"].as_u64().unwrap() >= 64);
    let overhead = recorded["recording_overhead"].as_f64().unwrap();
    let rates = (alone["env_steps_per_sec"].as_f64().unwrap(), recorded["env_steps_per_sec"].as_f64().unwrap());
    assert!((overhead - (1.0 - rates.1 / rates.0)).abs() < 1e-9, "{overhead} {rates:?}");
    assert!(recorded["bytes_per_step"].as_f64().unwrap() > 20.0);
    // The temporary file is gone.
    let left = std::fs::read_dir(std::env::temp_dir()).unwrap().filter_map(|e| e.ok()).any(|e| {
        let name = e.file_name().to_string_lossy().into_owned();
        name.starts_with("wgrl-bench-") && name.ends_with("-pendulum-64.mcap")
    });
    assert!(!left);
}

#[test]
fn bench_on_the_gpu_when_there_is_one() {
    if wgrl_engine::testing::gpu_or_skip("cli bench gpu").is_none() {
        return;
    }
    let o = wgrl(&["bench", "--env", "nav", "--backend", "gpu", "--num-envs", "256", "--steps", "100"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("steps per submit"), "{}", stdout(&o));
    // A one-env replay (the smallest buffers) agrees with the CPU backend.
    let input = tmp("replay-gpu.json");
    std::fs::write(&input, r#"{"state": {"theta": 2.5, "theta_dot": -0.5}, "actions": [[1.0], [-2.0], [0.3]]}"#)
        .unwrap();
    let run = |backend: &str| {
        let o = wgrl(&["replay", "--env", "pendulum", "--backend", backend, "--input", input.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_str::<Value>(&stdout(&o)).unwrap()
    };
    let (cpu, gpu) = (run("cpu"), run("gpu"));
    for k in 0..3 {
        for c in 0..3 {
            let (a, b) = (cpu["obs"][k][c].as_f64().unwrap(), gpu["obs"][k][c].as_f64().unwrap());
            assert!((a - b).abs() < 1e-5, "step {k}: cpu {a} gpu {b}");
        }
    }
}

#[test]
fn replay_matches_gymnasium_and_keeps_the_order() {
    let trace: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/envs/tests/data/pendulum_trace.json")).unwrap(),
    )
    .unwrap();
    let cases: Vec<Value> = trace["traces"]
        .as_array()
        .unwrap()
        .iter()
        .take(3)
        .map(|t| {
            let actions: Vec<Value> = t["actions"].as_array().unwrap()[..10].iter().map(|a| Value::from(vec![a.clone()])).collect();
            serde_json::json!({"state": {"theta": t["initial_theta"], "theta_dot": t["initial_thetadot"]}, "actions": actions})
        })
        .collect();
    let input = tmp("replay.json");
    std::fs::write(&input, serde_json::to_string(&cases).unwrap()).unwrap();
    let out = tmp("replay-out.json");
    let o = wgrl(&[
        "replay",
        "--env",
        "pendulum",
        "--backend",
        "cpu",
        "--input",
        input.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let results: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(results.len(), 3);
    for (r, t) in results.iter().zip(trace["traces"].as_array().unwrap()) {
        assert_eq!(r["obs"].as_array().unwrap().len(), 10);
        for k in 0..10 {
            for c in 0..3 {
                let got = r["obs"][k][c].as_f64().unwrap();
                let want = t["obs"][k][c].as_f64().unwrap();
                assert!((got - want).abs() < 1e-5, "{}: step {k}: {got} vs {want}", t["label"]);
            }
            assert_eq!(r["terminated"][k], false);
            assert_eq!(r["truncated"][k], false);
            assert!((r["reward"][k].as_f64().unwrap() - t["reward"][k].as_f64().unwrap()).abs() < 1e-4);
        }
    }
    // A single object gives a single result, on stdout.
    std::fs::write(&input, serde_json::to_string(&cases[0]).unwrap()).unwrap();
    let o = wgrl(&["replay", "--env", "pendulum", "--backend", "cpu", "--input", input.to_str().unwrap()]);
    let single: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(single, results[0]);
}

#[test]
fn errors_are_one_clear_line() {
    fails_with(&wgrl(&["bench", "--env", "cartpole", "--backend", "cpu"]), "unknown env 'cartpole'");
    fails_with(&wgrl(&["bench", "--env", "pendulum", "--frobnicate"]), "--frobnicate");
    fails_with(&wgrl(&["bench", "--env", "pendulum", "--backend", "tpu"]), "unknown backend 'tpu'");
    let input = tmp("bad.json");
    std::fs::write(&input, r#"{"state": {"theta": 0.1}, "actions": [[0.0]]}"#).unwrap();
    fails_with(
        &wgrl(&["replay", "--env", "pendulum", "--backend", "cpu", "--input", input.to_str().unwrap()]),
        "theta_dot",
    );
    std::fs::write(&input, r#"{"state": {"theta": 0.1, "theta_dot": 0.0}, "actions": [[0.0, 1.0]]}"#).unwrap();
    fails_with(
        &wgrl(&["replay", "--env", "pendulum", "--backend", "cpu", "--input", input.to_str().unwrap()]),
        "actions[0]",
    );
    let o = Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["bench", "--env", "pendulum", "--backend", "gpu", "--num-envs", "4", "--steps", "1"])
        .env("WGRL_ADAPTER", "no-such-adapter")
        .output()
        .unwrap();
    fails_with(&o, "no-such-adapter");
}

#[test]
fn replay_lists_and_takes_nav_state_fields() {
    let o = wgrl(&["replay", "--env", "nav", "--fields"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let fields = stdout(&o);
    for f in ["x F32", "goal_heading F32", "ob_kind U32[8]", "keep_r F32[2]"] {
        assert!(fields.contains(f), "{f} missing from {fields}");
    }
    // An open arena with the goal 1 m ahead: driving forward makes progress and no collision.
    let (none, zeros, ones, two) = (vec![0u32; 8], vec![0.0f32; 8], vec![1.0f32; 8], vec![0.0f32; 2]);
    let state = serde_json::json!({
        "x": 0.0, "y": 0.0, "heading": 0.0, "v": 0.0, "w": 0.0,
        "goal_x": 3.0, "goal_y": 0.0, "goal_heading": 0.0, "collisions": 0,
        "ob_kind": none, "ob_x": zeros, "ob_y": zeros, "ob_a": zeros, "ob_b": zeros,
        "ob_c": ones, "ob_s": zeros, "keep_x": two, "keep_y": two, "keep_r": two,
        // The deployment's supervisor fields (unused outside `deploy = 1`).
        "dock_x": 0.0, "dock_y": 0.0, "dock_heading": 0.0, "battery": 0.0, "best_dist": 0.0,
        "since_progress": 0, "fail_streak": 0, "docking": 0, "goals_reached": 0, "stuck": 0,
        "help_calls": 0, "dock_visits": 0, "keepout_resets": 0, "crashes": 0, "visited": vec![0u32; 8],
    });
    let input = tmp("nav.json");
    let actions = vec![[1.0f32, 0.0]; 5];
    std::fs::write(&input, serde_json::json!({"state": state, "actions": actions}).to_string()).unwrap();
    let o = wgrl(&["replay", "--env", "nav", "--backend", "cpu", "--input", input.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let progress: f64 = r["reward"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).sum();
    // Accelerating at 2 m/s^2 from rest for 5 steps of 0.1 s: 0.02+0.04+0.06+0.08+0.1 = 0.3 m.
    assert!((progress - 0.3).abs() < 1e-4, "progress {progress}");
    let goal_ahead = r["obs"][4][16].as_f64().unwrap();
    assert!((goal_ahead - 2.7).abs() < 1e-5, "goal in the robot frame {goal_ahead}");
}

#[test]
fn collect_and_dataset_info() {
    let path = tmp("collected.mcap");
    let o = collect(&path, "nav", "expert", 12, 8, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).starts_with("12 episodes"), "{}", stdout(&o));
    let o = wgrl(&["dataset", "info", path.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["episodes"], 12);
    assert_eq!(v["env"], "nav");
    assert!(v["success_rate"].as_f64().unwrap() > 0.5);
    fails_with(&wgrl(&["collect", "--env", "nav", "--out", "x.json"]), "must end in .mcap");
    fails_with(&wgrl(&["dataset", "info", "/nonexistent/file.mcap"]), "/nonexistent/file.mcap");
}

#[test]
fn dataset_filter_keeps_successes() {
    let path = tmp("to-filter.mcap");
    let o = collect(&path, "nav", "expert", 30, 16, &["--noise", "1.5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = tmp("filtered.mcap");
    let o = wgrl(&["dataset", "filter", path.to_str().unwrap(), "--success", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = wgrl(&["dataset", "info", out.to_str().unwrap(), "--json"]);
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["success_rate"], 1.0);
    fails_with(
        &wgrl(&["dataset", "filter", path.to_str().unwrap(), "--out", out.to_str().unwrap()]),
        "--success or --top-fraction",
    );
}

#[test]
fn dataset_export_npz_and_minari() {
    let path = tmp("to-export.mcap");
    let o = wgrl(&["collect", "--env", "pendulum", "--policy", "random", "--episodes", "3", "--num-envs", "3"]);
    assert!(!o.status.success(), "collect without --out must fail");
    let o = collect(&path, "pendulum", "random", 3, 3, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = tmp("export.npz");
    let o = wgrl(&["dataset", "export", path.to_str().unwrap(), "--format", "npz", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("3 episodes, 600 steps"), "{}", stdout(&o));
    let minari = tmp("export-minari");
    let o =
        wgrl(&["dataset", "export", path.to_str().unwrap(), "--format", "minari", "--out", minari.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(minari.join("data/main_data.hdf5").exists() && minari.join("data/metadata.json").exists());
    fails_with(
        &wgrl(&["dataset", "export", path.to_str().unwrap(), "--format", "hdf5", "--out", out.to_str().unwrap()]),
        "format 'hdf5' is not supported",
    );
}

#[test]
fn train_eval_and_resume() {
    let config = tmp("tiny-sac.toml");
    std::fs::write(
        &config,
        "[train]\nlearning_starts = 100\neval_every = 300\neval_episodes = 2\nlog_every = 100\n\
         [sac]\nhidden = [16]\nbatch_size = 32\n",
    )
    .unwrap();
    let run = tmp("run-sac");
    let (c, r) = (config.to_str().unwrap(), run.to_str().unwrap());
    let o = wgrl(&["train", "--env", "pendulum", "--algo", "sac", "--config", c, "--steps", "300", "--out", r]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(serde_json::from_str::<Value>(&stdout(&o)).unwrap(), summary);
    for k in [
        "env",
        "algo",
        "seed",
        "env_steps",
        "updates",
        "wall_seconds",
        "eval_return_mean",
        "eval_return_std",
        "eval_success_rate",
    ] {
        assert!(summary.get(k).is_some(), "summary lacks {k}");
    }
    assert_eq!(
        (summary["env"].as_str(), summary["algo"].as_str(), summary["env_steps"].as_u64()),
        (Some("pendulum"), Some("sac"), Some(300))
    );
    let config_json: Value = serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(config_json["algo_config"]["batch_size"], 32);
    assert_eq!(config_json["algo_config"]["gamma"], 0.99);

    let o = wgrl(&["eval", "--env", "pendulum", "--checkpoint", r, "--episodes", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(e["eval_episodes"], 3);
    assert!(e["eval_return_mean"].as_f64().unwrap() < 0.0);

    // The run's policy collects a dataset (and renders, where an adapter exists).
    let policy = format!("checkpoint:{r}");
    let data = tmp("from-checkpoint.mcap");
    let o = collect(&data, "pendulum", &policy, 2, 2, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let d = wgrl_data::read(&data).unwrap();
    assert_eq!((d.episodes.len(), d.info.policy.as_str()), (2, policy.as_str()));
    let o = collect(&tmp("wrong-env.mcap"), "nav", &policy, 1, 1, &[]);
    assert!(stderr(&o).contains("the run trained on pendulum, not nav"), "{}", stderr(&o));
    // --noise perturbs a checkpoint policy's actions (within the bounds), repeatably per seed.
    let noisy = |name: &str| {
        let path = tmp(name);
        let o = collect(&path, "pendulum", &policy, 2, 2, &["--noise", "0.5"]);
        assert!(o.status.success(), "{}", stderr(&o));
        wgrl_data::read(&path).unwrap().episodes
    };
    let (a, b) = (noisy("noisy-a.mcap"), noisy("noisy-b.mcap"));
    assert_eq!(a[0].actions, b[0].actions);
    assert_ne!(a[0].actions, d.episodes[0].actions);
    assert!(a.iter().flat_map(|e| &e.actions).all(|x| (-2.0..=2.0).contains(x)));
    fails_with(&collect(&tmp("noisy-random.mcap"), "pendulum", "random", 1, 1, &["--noise", "0.5"]), "takes no noise");
    if wgrl_engine::GpuContext::get().is_ok() {
        let gif = tmp("checkpoint.gif");
        let o = wgrl(&[
            "render",
            "--env",
            "pendulum",
            "--policy",
            &policy,
            "--size",
            "16x16",
            "--out",
            gif.to_str().unwrap(),
        ]);
        assert!(o.status.success() && gif.exists(), "{}", stderr(&o));
    }

    let o = wgrl(&["train", "--env", "pendulum", "--algo", "sac", "--resume", r, "--steps", "400"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let again: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(again["env_steps"], 400);

    fails_with(&wgrl(&["eval", "--env", "nav", "--checkpoint", r]), "trained on 'pendulum'");
    fails_with(&wgrl(&["train", "--env", "pendulum", "--algo", "ppo"]), "'ppo' is not one of");
    std::fs::write(&config, "[sac]\nlearning_rat = 0.1\n").unwrap();
    fails_with(
        &wgrl(&["train", "--env", "pendulum", "--algo", "sac", "--config", c, "--out", r]),
        "sac.learning_rat: unknown key",
    );
    std::fs::write(&config, "[train]\nbuffer_size = -3\n").unwrap();
    fails_with(&wgrl(&["train", "--env", "pendulum", "--algo", "sac", "--config", c, "--out", r]), "buffer_size");
    fails_with(&wgrl(&["train", "--env", "pendulum", "--algo", "cql", "--out", r]), "learns from data");
}

#[test]
fn ctrl_c_during_training_leaves_a_checkpoint_and_an_interrupted_summary() {
    let config = tmp("ctrl-c.toml");
    std::fs::write(
        &config,
        "[train]\nlearning_starts = 50\nlog_every = 50\neval_episodes = 2\n[sac]\nhidden = [16]\nbatch_size = 16\n",
    )
    .unwrap();
    let run = tmp("run-ctrl-c");
    let child = Command::new(env!("CARGO_BIN_EXE_wgrl"))
        .args(["train", "--env", "pendulum", "--algo", "sac", "--steps", "100000000"])
        .args(["--config", config.to_str().unwrap(), "--out", run.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // metrics.jsonl is opened after the Ctrl-C handler is installed; wait for a line in it.
    let metrics = run.join("metrics.jsonl");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map_or(true, |t| t.lines().count() < 2)
        && start.elapsed() < std::time::Duration::from_secs(120)
    {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "train after Ctrl-C: {:?} {}", out.status, stderr(&out));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    let steps = summary["env_steps"].as_u64().unwrap();
    assert!((100..100_000_000).contains(&steps), "{summary}");
    // Stopped short of its budget: not a finished run.
    assert_eq!(summary["interrupted"], true, "{summary}");
    assert!(stderr(&out).contains("interrupted: checkpointed; continue with wgrl train --resume"));
    let o = wgrl(&["eval", "--env", "pendulum", "--checkpoint", run.to_str().unwrap(), "--episodes", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Resumed to a small budget, it finishes.
    let r = run.to_str().unwrap();
    let o = wgrl(&["train", "--env", "pendulum", "--algo", "sac", "--resume", r, "--steps", &(steps + 20).to_string()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!((summary["interrupted"].as_bool(), summary["env_steps"].as_u64()), (Some(false), Some(steps + 20)));
}

#[test]
fn the_copilot_assists_a_simulated_operator_and_its_sweep_resumes() {
    let config = tmp("tiny-diffusion.toml");
    std::fs::write(
        &config,
        "[train]\nenv_steps = 0\noffline_updates = 200\neval_every = 200\neval_episodes = 2\nlog_every = 100\n\
         dataset_policy = \"expert\"\ndataset_episodes = 8\n[diffusion]\nhidden = [32]\nbatch_size = 64\nsteps = 20\n",
    )
    .unwrap();
    let run = tmp("run-diffusion");
    let (c, r) = (config.to_str().unwrap(), run.to_str().unwrap());
    let o =
        wgrl(&["train", "--env", "insert-side", "--algo", "diffusion", "--config", c, "--out", r, "--backend", "cpu"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let copilot = format!("copilot:{r}");
    // Collected through the copilot, which reports its departure from the operator.
    let path = tmp("copilot.mcap");
    let o = collect(&path, "insert-side", &copilot, 4, 4, &["--operator", "expert:noise=0.2,axes=2", "--k-sw", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("copilot at k_sw 5: mean ‖a_h − a_s‖²"), "{}", stdout(&o));
    // The sweep: k_sw 0 is the operator alone (no departure); a finished cell is not run again.
    let out = tmp("copilot-sweep");
    let sweep = ["copilot", "--run", r, "--operator", "expert:noise=0.2", "--k-sw", "0,20", "--seeds", "0,1"];
    let o = wgrl(&[&sweep[..], &["--episodes", "4", "--backend", "cpu", "--out", out.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let cell: Value = serde_json::from_str(&std::fs::read_to_string(out.join("k0-seed1.json")).unwrap()).unwrap();
    assert_eq!((cell["departure"].as_f64(), cell["episodes"].as_u64()), (Some(0.0), Some(4)));
    let far: Value = serde_json::from_str(&std::fs::read_to_string(out.join("k20-seed0.json")).unwrap()).unwrap();
    assert!(far["departure"].as_f64().unwrap() > 0.0);
    for f in ["copilot.md", "copilot.json", "copilot-success.png", "copilot-departure.png", "k20-seed1.mcap"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let before = std::fs::metadata(out.join("k20-seed0.mcap")).unwrap().modified().unwrap();
    let o = wgrl(&[&sweep[..], &["--episodes", "4", "--backend", "cpu", "--out", out.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::metadata(out.join("k20-seed0.mcap")).unwrap().modified().unwrap(), before);
    // Errors name what is missing or wrong.
    fails_with(&collect(&path, "insert-side", &copilot, 1, 1, &[]), "--operator SPEC and --k-sw K");
    let too_far = collect(&path, "insert-side", &copilot, 1, 1, &["--operator", "expert", "--k-sw", "21"]);
    fails_with(&too_far, "k_sw: 21 is above the policy's 20 steps");
    fails_with(&collect(&path, "insert-side", "expert", 1, 1, &["--k-sw", "3"]), "the copilot's");
    let bad = collect(&path, "insert-side", &copilot, 1, 1, &["--operator", "expert:lag=2", "--k-sw", "3"]);
    fails_with(&bad, "unknown key lag");
    fails_with(&collect(&path, "drawer", &copilot, 1, 1, &["--operator", "expert", "--k-sw", "3"]), "not drawer");
}

/// `wgrl classifier train` on a noisy expert's insert-side episodes (successes and failures):
/// held-out precision and recall printed and stored; `eval` scores other episodes; bad input is
/// one line naming it.
#[test]
fn a_success_classifier_trains_reports_held_out_scores_and_evaluates() {
    let data = tmp("classifier-data.mcap");
    let o = collect(&data, "insert-side", "expert", 40, 20, &["--noise", "0.13"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = tmp("classifier");
    let (d, o_) = (data.to_str().unwrap(), out.to_str().unwrap());
    let o = wgrl(&["classifier", "train", "--data", d, "--updates", "300", "--hidden", "32", "--out", o_]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let count = |what: &str| -> u64 {
        let rest = text.split(what).nth(1).unwrap_or_else(|| panic!("no '{what}' in {text}"));
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    // About a fifth held out, every episode in one of the two.
    let held = count("held out: ");
    assert!((5..=11).contains(&held) && held + count("trained on: ") == 40, "{text}");
    let saved: Value = serde_json::from_str(&std::fs::read_to_string(out.join("classifier.json")).unwrap()).unwrap();
    assert_eq!(saved["scores"]["episodes"].as_u64(), Some(held));
    let recall = saved["scores"]["frame_recall"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&recall), "{saved}");
    let o = wgrl(&["classifier", "eval", "--run", o_, "--data", d, "--threshold", "0.9"]);
    assert!(o.status.success() && stdout(&o).contains("40 episodes"), "{}", stderr(&o));
    fails_with(&wgrl(&["classifier", "train", "--data", d, "--holdout", "1.5", "--out", o_]), "--holdout");
    fails_with(&wgrl(&["classifier", "eval", "--run", o_, "--data", d, "--threshold", "2"]), "--threshold");
    let pendulum = tmp("classifier-pendulum.mcap");
    assert!(collect(&pendulum, "pendulum", "expert", 2, 2, &[]).status.success());
    let p = pendulum.to_str().unwrap();
    fails_with(&wgrl(&["classifier", "train", "--data", p, "--out", o_]), "no successful step");
    fails_with(&wgrl(&["classifier", "eval", "--run", o_, "--data", p]), "not of pendulum");
}

/// `wgrl bins` over records files: the table of overall and partially-solved-bin success, and
/// bad input named (a missing file, an unknown feature, records without initial observations).
#[test]
fn bins_tabulate_success_by_initial_condition_and_refuse_bad_records() {
    let dir = tmp("bins");
    std::fs::create_dir_all(&dir).unwrap();
    let line = |success: bool, x: f32| {
        let obs = [1.0f32, 0.0, x];
        format!("{{\"episode\":0,\"success\":{success},\"initial_obs\":{obs:?}}}\n")
    };
    let write = |name: &str, rows: &[(bool, f32)]| {
        let path = dir.join(name);
        std::fs::write(&path, rows.iter().map(|&(s, x)| line(s, x)).collect::<String>()).unwrap();
        path.display().to_string()
    };
    // Two bins of `theta_dot`: the selection run solves the low one sometimes, the high always.
    let select = write("select.jsonl", &[(true, -1.0), (false, -0.9), (true, 1.0), (true, 1.1)]);
    let base = write("base.jsonl", &[(false, -1.0), (false, -0.5), (true, 1.0)]);
    let new = write("new.jsonl", &[(true, -1.0), (false, -0.5), (true, 1.0)]);
    let args = ["bins", "--env", "pendulum", "--by", "theta_dot", "--bins", "2", "--select", &select, "--base", &base];
    let o = wgrl(&[&args[..], &["--new", &new]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    assert!(table.contains("| overall success | 0.3333 | 0.6667 |"), "{table}");
    assert!(table.contains("| 1 of 2 |") && table.contains("| their success | 0.0000 | 0.5000 |"), "{table}");
    assert!(table.contains("| | 1 / 0 / 1 |"), "{table}");
    fails_with(&wgrl(&[&args[..], &["--new", "/no/such.jsonl"]].concat()), "/no/such.jsonl");
    let mut bad = args.to_vec();
    bad[4] = "omega";
    fails_with(&wgrl(&[&bad[..], &["--new", &new]].concat()), "--by omega: pendulum has no such observation");
    let bare = dir.join("bare.jsonl");
    std::fs::write(&bare, "{\"success\":true}\n").unwrap();
    fails_with(&wgrl(&[&args[..], &["--new", bare.to_str().unwrap()]].concat()), "no 'initial_obs'");
    std::fs::remove_dir_all(&dir).unwrap();
}
