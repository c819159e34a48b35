//! Short seeded runs on pendulum that must learn something real: SAC online beats a random
//! policy by a wide margin, and BC on expert data imitates the expert. Small networks keep them
//! fast on burn's CPU backend; the full-size figures are in the issue notes and the README.

use wgrl_engine::Backend;
use wgrl_learn::algo::Algo;
use wgrl_learn::train::{evaluate_checkpoint, read_run_config, Quiet, RunConfig, Trainer};

fn run_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("wgrl-learning-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A uniform random policy on pendulum scores about −1200 (rl-algorithms.md §11.1).
const RANDOM_RETURN: f64 = -1200.0;

#[test]
fn sac_learns_pendulum() {
    let toml = r#"
        [train]
        env_steps = 6000
        learning_starts = 500
        eval_every = 6000
        eval_episodes = 10
        log_every = 1000
        seed = 1
        [sac]
        hidden = [64, 64]
        batch_size = 128
        actor_lr = 1e-3
        critic_lr = 1e-3
        alpha_lr = 1e-3
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, "cpu", Some(toml)).unwrap();
    let dir = run_dir("sac");
    let mut t = Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap();
    let s = t.run(&mut Quiet).unwrap();
    eprintln!("SAC pendulum 6000 steps: {s:?}");
    assert_eq!(s.env_steps, 6000);
    assert!(s.eval_return_mean > RANDOM_RETURN + 600.0, "SAC did not learn: {}", s.eval_return_mean);
    // The run directory is complete, and its checkpoint evaluates to a similar return.
    for f in ["config.json", "metrics.jsonl", "summary.json", "checkpoint/actor.bpk", "checkpoint/progress.json"] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let lines = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let last: serde_json::Value = serde_json::from_str(lines.lines().last().unwrap()).unwrap();
    for k in ["env_steps", "updates", "critic_loss", "actor_loss", "alpha", "q_mean", "eval_return", "eval_success"] {
        assert!(last.get(k).is_some(), "metrics line lacks {k}: {last}");
    }
    assert_eq!(read_run_config(&dir).unwrap().env, "pendulum");
    let e = evaluate_checkpoint(&dir, 10, 99, Backend::Cpu).unwrap();
    assert!(e.return_mean > RANDOM_RETURN + 600.0, "{e:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resume_continues_from_the_checkpoint() {
    let toml = r#"
        [train]
        env_steps = 400
        learning_starts = 100
        eval_every = 400
        eval_episodes = 2
        log_every = 100
        [sac]
        hidden = [16]
        batch_size = 32
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, "cpu", Some(toml)).unwrap();
    let dir = run_dir("resume");
    let first = Trainer::new(cfg.clone(), &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    // Updates start once 100 random steps are stored: one per env step from step 100 on.
    assert_eq!((first.env_steps, first.updates), (400, 301));
    let mut more = read_run_config(&dir).unwrap();
    more.train.env_steps = 600;
    // The checkpoint holds the 400 stored transitions.
    let bytes = std::fs::read(dir.join("checkpoint/replay.bin")).unwrap();
    let spec = wgrl_envs::spec("pendulum").unwrap();
    let dims = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
    let d = burn::tensor::Device::flex();
    let stored = wgrl_learn::replay::Replay::from_bytes(&bytes, cfg.train.buffer_size, dims, &d).unwrap();
    assert_eq!(stored.len(), 400);
    let err = wgrl_learn::replay::Replay::from_bytes(&bytes, 7, dims, &d).err().unwrap();
    assert!(err.contains("buffer_size"), "{err}");
    let second = Trainer::new(more.clone(), &dir, Backend::Cpu, true).unwrap().run(&mut Quiet).unwrap();
    // 200 more env steps, no second random phase, and the restored buffer: one update per step.
    assert_eq!((second.env_steps, second.updates), (600, 301 + 200));
    let bytes = std::fs::read(dir.join("checkpoint/replay.bin")).unwrap();
    let grown = wgrl_learn::replay::Replay::from_bytes(&bytes, cfg.train.buffer_size, dims, &d).unwrap();
    assert_eq!(grown.len(), 600);
    // Its first 400 rows are the ones the first run stored.
    let (a, b) = (stored.contents(), grown.contents().rows(0, 400));
    let same = |x: burn::tensor::Tensor<2>, y: burn::tensor::Tensor<2>| {
        x.into_data().try_into_vec::<f32>().unwrap() == y.into_data().try_into_vec::<f32>().unwrap()
    };
    assert!(same(a.obs, b.obs) && same(a.action, b.action) && same(a.next_obs, b.next_obs));
    // Without it, a resumed run refills an empty buffer first (half a batch, 16 rows).
    let mut lean = more.clone();
    lean.train.checkpoint_replay = false;
    lean.train.env_steps = 800;
    std::fs::remove_file(dir.join("checkpoint/replay.bin")).unwrap();
    let third = Trainer::new(lean, &dir, Backend::Cpu, true).unwrap().run(&mut Quiet).unwrap();
    assert_eq!((third.env_steps, third.updates), (800, 501 + 200 - 15));
    assert!(!dir.join("checkpoint/replay.bin").exists());
    assert!(second.wall_seconds >= first.wall_seconds);
    let lines = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert!(lines.lines().count() >= 6, "{lines}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bc_on_expert_data_imitates_the_expert() {
    let toml = r#"
        [train]
        env_steps = 0
        offline_updates = 1500
        eval_every = 1500
        eval_episodes = 10
        log_every = 500
        dataset_policy = "expert"
        dataset_episodes = 20
        [bc]
        hidden = [64, 64]
        batch_size = 128
        lr = 1e-3
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Bc, "cpu", Some(toml)).unwrap();
    let dir = run_dir("bc");
    let s = Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    eprintln!("BC pendulum expert: {s:?}");
    assert!(dir.join("dataset.mcap").exists());
    assert!(s.eval_return_mean > RANDOM_RETURN + 600.0, "BC did not imitate: {}", s.eval_return_mean);
    std::fs::remove_dir_all(&dir).unwrap();
}
