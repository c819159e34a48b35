//! Short seeded runs on pendulum that must learn something real: SAC online beats a random
//! policy by a wide margin, and BC on expert data imitates the expert. Small networks keep them
//! fast on burn's CPU backend; the full-size figures are in the issue notes and the README.

use wgrl_engine::Backend;
use wgrl_learn::algo::Algo;
use wgrl_learn::train::config::RunBackend;
use wgrl_learn::train::{evaluate_checkpoint, read_run_config, Quiet, RunConfig, Trainer};

fn run_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("wgrl-learning-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The online replay buffer a run in `dir` checkpointed, read back with transitions `dims`
/// (observation, privileged observation and action widths) wide.
fn checkpointed_replay(
    dir: &std::path::Path,
    capacity: usize,
    dims: (usize, usize, usize),
) -> wgrl_learn::replay::Replay {
    let bytes = std::fs::read(dir.join("checkpoint/replay.bin")).unwrap();
    wgrl_learn::replay::Replay::from_bytes(&bytes, capacity, dims, &burn::tensor::Device::flex()).unwrap()
}

/// A uniform random policy on pendulum scores about −1200 ([SAC]'s pendulum anchors).
const RANDOM_RETURN: f64 = -1200.0;

/// burn's CPU device draws from one process-wide generator that each run seeds: runs in
/// parallel test threads would interleave their draws, so these tests take turns.
static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn turn() -> std::sync::MutexGuard<'static, ()> {
    TURNS.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn sac_learns_pendulum() {
    let _turn = turn();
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
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(toml)).unwrap();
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
    let e = evaluate_checkpoint(&dir, 10, 99, Backend::Cpu, 0.0).unwrap();
    assert!(e.return_mean > RANDOM_RETURN + 600.0, "{e:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `train.seeds = 3`: three SAC agents in one process, as one batched computation, each with
/// its own envs, replay rows and evaluation: each learns, they differ, each has its results in
/// `seed-<k>/` and the run's summary is their mean; the checkpoint (three agents, one replay)
/// resumes; a one-agent reader of it says why it cannot.
#[test]
fn three_seeds_in_one_process_each_learn() {
    let _turn = turn();
    let toml = r#"
        [train]
        env_steps = 6000
        learning_starts = 500
        eval_every = 3000
        eval_episodes = 10
        log_every = 1000
        checkpoint_every = 3000
        seed = 1
        seeds = 3
        [sac]
        hidden = [64, 64]
        batch_size = 128
        actor_lr = 1e-3
        critic_lr = 1e-3
        alpha_lr = 1e-3
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(toml)).unwrap();
    let dir = run_dir("seeds");
    let s = Trainer::new(cfg.clone(), &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    assert_eq!(s.env_steps, 6000, "env steps count per agent");
    let mut returns = Vec::new();
    for k in 0..3 {
        let own: wgrl_learn::train::Summary =
            serde_json::from_str(&std::fs::read_to_string(dir.join(format!("seed-{k}/summary.json"))).unwrap())
                .unwrap();
        eprintln!("agent {k}: {own:?}");
        assert_eq!(own.seed, 1 + k as u64);
        assert!(own.eval_return_mean > RANDOM_RETURN + 400.0, "agent {k} did not learn: {}", own.eval_return_mean);
        let curve = std::fs::read_to_string(dir.join(format!("seed-{k}/metrics.jsonl"))).unwrap();
        assert_eq!(curve.lines().count(), 2, "an evaluation line every 3000 steps");
        returns.push(own.eval_return_mean);
    }
    assert!(returns[0] != returns[1] && returns[1] != returns[2], "the agents are not independent: {returns:?}");
    let mean = returns.iter().sum::<f64>() / 3.0;
    assert!((s.eval_return_mean - mean).abs() < 1e-9, "the run's summary is the agents' mean");
    // Resumed at its end, it loads three agents and their replay, and has nothing left to do.
    let again = Trainer::new(cfg, &dir, Backend::Cpu, true).unwrap().run(&mut Quiet).unwrap();
    assert_eq!(again.updates, s.updates);
    let err = evaluate_checkpoint(&dir, 10, 99, Backend::Cpu, 0.0).expect_err("refused").to_string();
    assert!(err.contains("3 agents"), "{err}");
    for (bad, why) in [("normalize_obs = true", "normalize_obs"), ("offline_updates = 10", "offline_updates")] {
        let text = toml.replace("seeds = 3", &format!("seeds = 3\n{bad}"));
        let e = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(&text)).err().unwrap().to_string();
        assert!(e.contains("train.seeds") && e.contains(why), "{e}");
    }
    let e = RunConfig::from_toml(
        "pendulum",
        Algo::Td3bc,
        RunBackend::Cpu,
        Some("[train]\nseeds = 2\ndataset_policy = \"expert\""),
    );
    assert!(e.err().unwrap().to_string().contains("train.seeds"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resume_continues_from_the_checkpoint() {
    let _turn = turn();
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
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(toml)).unwrap();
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
    let grown = checkpointed_replay(&dir, cfg.train.buffer_size, dims);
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

/// `train.record_episodes`: the online episodes are written as the env ran them (their actions
/// replayed in a fresh env of the recorded seed give back their observations and rewards), the
/// unfinished ones are not, and a resumed run keeps the episodes of the segment before it.
#[test]
fn online_episodes_are_recorded_as_the_env_ran_them_and_kept_across_a_resume() {
    let _turn = turn();
    let toml = r#"
        [train]
        env_steps = 900
        num_envs = 2
        learning_starts = 100
        eval_every = 900
        eval_episodes = 1
        record_episodes = true
        [sac]
        hidden = [16]
        batch_size = 32
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(toml)).unwrap();
    let dir = run_dir("record");
    Trainer::new(cfg.clone(), &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    let path = wgrl_learn::train::episodes_path(&dir);
    let first = wgrl_data::read(&path).unwrap();
    // 450 steps of each of 2 envs: two 200-step episodes each ended, the third is unfinished.
    let mut eps = first.episodes.clone();
    eps.sort_by_key(|e| (e.index, e.env_index));
    assert_eq!(eps.len(), 4);
    assert!(eps.iter().all(|e| e.len() == 200 && !e.terminated && e.obs.len() == 201 * 3));
    let spec = wgrl_envs::spec("pendulum").unwrap();
    let (od, ad) = (spec.obs_dim(), spec.action_dim());
    let mut env = wgrl_envs::make("pendulum", 2, first.info.seed, Backend::Cpu).unwrap();
    for k in 0..2 {
        let pair: Vec<&wgrl_data::Episode> =
            (0..2).map(|i| eps.iter().filter(|e| e.env_index == i).nth(k).unwrap()).collect();
        for t in 0..200 {
            let start = env.outputs().unwrap().obs.clone();
            let actions: Vec<f32> = pair.iter().flat_map(|e| e.actions[t * ad..(t + 1) * ad].to_vec()).collect();
            env.step(&actions).unwrap();
            let o = env.outputs().unwrap();
            for (i, e) in pair.iter().enumerate() {
                assert_eq!(&start[i * od..(i + 1) * od], &e.obs[t * od..(t + 1) * od], "episode {k} env {i} step {t}");
                assert_eq!(o.reward[i], e.rewards[t], "episode {k} env {i} step {t}");
                let reached = if t == 199 { &o.final_obs } else { &o.obs };
                assert_eq!(&reached[i * od..(i + 1) * od], &e.obs[(t + 1) * od..(t + 2) * od], "step {t}");
            }
        }
    }
    // A resumed run (300 more steps, fresh episodes) adds its own ended ones after them.
    let mut more = read_run_config(&dir).unwrap();
    more.train.env_steps = 1300;
    Trainer::new(more, &dir, Backend::Cpu, true).unwrap().run(&mut Quiet).unwrap();
    let second = wgrl_data::read(&path).unwrap().episodes;
    assert_eq!(second.len(), 6);
    let mut ids: Vec<(u32, u32)> = second.iter().map(|e| (e.env_index, e.index)).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 6, "episode ids repeat: {ids:?}");
    for e in &first.episodes {
        let kept = second.iter().find(|s| (s.env_index, s.index) == (e.env_index, e.index)).unwrap();
        assert_eq!((&kept.rewards, &kept.actions, &kept.obs), (&e.rewards, &e.actions, &e.obs));
    }
    // One agent's online episodes only.
    let offline = toml.replace("env_steps = 900", "env_steps = 0");
    let err = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(&offline)).err().unwrap().to_string();
    assert!(err.contains("train.record_episodes"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// BC on 20 pendulum expert episodes collected in memory, 1500 updates; `train` adds keys to
/// the `[train]` table.
fn bc_on_20_expert_episodes(train: &str) -> String {
    format!(
        "[train]\nenv_steps = 0\noffline_updates = 1500\neval_every = 1500\neval_episodes = 10\nlog_every = 500\n\
         dataset_policy = \"expert\"\ndataset_episodes = 20\n{train}\n\
         [bc]\nhidden = [64, 64]\nbatch_size = 128\nlr = 1e-3\n"
    )
}

#[test]
fn bc_on_expert_data_imitates_the_expert() {
    let _turn = turn();
    let cfg = RunConfig::from_toml("pendulum", Algo::Bc, RunBackend::Cpu, Some(&bc_on_20_expert_episodes(""))).unwrap();
    let dir = run_dir("bc");
    let s = Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    eprintln!("BC pendulum expert: {s:?}");
    assert!(dir.join("dataset.mcap").exists());
    assert!(s.eval_return_mean > RANDOM_RETURN + 600.0, "BC did not imitate: {}", s.eval_return_mean);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_diffusion_policy_on_expert_data_imitates_the_expert() {
    let _turn = turn();
    let toml =
        "[train]\nenv_steps = 0\noffline_updates = 12000\neval_every = 12000\neval_episodes = 10\nlog_every = 4000\n\
                dataset_policy = \"expert\"\ndataset_episodes = 20\n\
                [diffusion]\nhidden = [128, 128]\nbatch_size = 128\nlr = 1e-3\nsteps = 20\n";
    let cfg = RunConfig::from_toml("pendulum", Algo::Diffusion, RunBackend::Cpu, Some(toml)).unwrap();
    let dir = run_dir("diffusion");
    let s = Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    eprintln!("diffusion pendulum expert: {s:?}");
    assert!(s.eval_return_mean > RANDOM_RETURN + 600.0, "the diffusion policy did not imitate: {}", s.eval_return_mean);
    // Its checkpoint serves as a policy, deterministically.
    let p = wgrl_learn::train::CheckpointPolicy::load(&dir, Backend::Cpu, 0).unwrap();
    assert!(p.is_diffusion());
    let obs = [1.0, 0.0, 0.0, 0.0, 1.0, 2.0];
    assert_eq!(p.act(&obs, 2), p.act(&obs, 2));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn qc_on_expert_chunks_acts_as_well_as_the_expert_data() {
    let _turn = turn();
    // Chunks of 3, each decision the best of 4 flow proposals under the chunked critic (the
    // flow needs about 10 000 updates here: after 4000 its chunks score -990).
    let toml =
        "[train]\nenv_steps = 0\noffline_updates = 10000\neval_every = 10000\neval_episodes = 10\nlog_every = 5000\n\
                dataset_policy = \"expert\"\ndataset_episodes = 20\nchunk = 3\n\
                [qc]\nhidden = [128, 128]\nbatch_size = 128\nactor_lr = 1e-3\nsamples = 4\nflow_steps = 10\n";
    let cfg = RunConfig::from_toml("pendulum", Algo::Qc, RunBackend::Cpu, Some(toml)).unwrap();
    let dir = run_dir("qc");
    let s = Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    eprintln!("QC pendulum expert, chunks of 3: {s:?}");
    assert!(s.eval_return_mean > RANDOM_RETURN + 600.0, "QC did not act like its data: {}", s.eval_return_mean);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn chunked_transitions_match_a_hand_computation() {
    let _turn = turn();
    use wgrl_data::Episode;
    let spec = wgrl_envs::spec("pendulum").unwrap();
    let ep = |n: usize, terminated: bool| Episode {
        env_index: 0,
        index: 0,
        obs: (0..(n + 1) * 3).map(|i| i as f32).collect(),
        priv_obs: (0..(n + 1) * 2).map(|i| 100.0 + i as f32).collect(),
        // Pendulum torques in [-2, 2]: stored unscaled to [-1, 1] (halved).
        actions: (0..n).map(|t| 0.2 * t as f32).collect(),
        rewards: (1..=n).map(|r| r as f32).collect(),
        success: vec![false; n],
        terminated,
        start_step: 0,
        frames: vec![],
        scenes: vec![],
    };
    let d = burn::tensor::Device::flex();
    // A 4-step terminated episode, h = 2, γ = 0.5; a 1-step episode fits no chunk.
    let b = wgrl_learn::train::episodes_to_chunks(spec, &[ep(4, true), ep(1, false)], 2, 0.5, &d);
    let v1 = |t: burn::tensor::Tensor<1>| t.into_data().try_into_vec::<f32>().unwrap();
    let v2 = |t: burn::tensor::Tensor<2>| t.into_data().try_into_vec::<f32>().unwrap();
    assert_eq!(b.len(), 3);
    assert_eq!(v1(b.reward.clone()), [1.0 + 0.5 * 2.0, 2.0 + 0.5 * 3.0, 3.0 + 0.5 * 4.0]);
    assert_eq!(v1(b.mask.clone()), [1.0, 1.0, 0.0]);
    assert_eq!(v2(b.obs.clone()), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
    assert_eq!(v2(b.next_obs.clone()), [6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0]);
    // The last chunk's next privileged observation is the episode's terminal one (row 4).
    assert_eq!(v2(b.next_priv_obs.clone()), [104.0, 105.0, 106.0, 107.0, 108.0, 109.0]);
    let a = v2(b.action.clone());
    let want = [0.0, 0.1, 0.1, 0.2, 0.2, 0.3];
    assert!(a.iter().zip(want).all(|(x, y)| (x - y).abs() < 1e-6), "{a:?}");
    // Returns-to-go from each chunk's start: G = r_t + γ G_{t+1} over the episode.
    assert_eq!(v1(b.mc_return.clone()), [3.25, 4.5, 5.0]);

    // One-step transitions of the same episodes (h = 1): every step, the truncated one included.
    let b = wgrl_learn::train::episodes_to_batch(spec, &[ep(4, true), ep(1, false)], 0.5, &d);
    assert_eq!(b.len(), 5);
    assert_eq!(v1(b.reward.clone()), [1.0, 2.0, 3.0, 4.0, 1.0]);
    assert_eq!(v1(b.mask.clone()), [1.0, 1.0, 1.0, 0.0, 1.0]);
    let first_obs: Vec<f32> = (0..12).chain(0..3).map(|i| i as f32).collect();
    assert_eq!(v2(b.obs.clone()), first_obs);
    let next_obs: Vec<f32> = (3..15).chain(3..6).map(|i| i as f32).collect();
    assert_eq!(v2(b.next_obs.clone()), next_obs);
    let next_priv: Vec<f32> = (102..110).chain(102..104).map(|i| i as f32).collect();
    assert_eq!(v2(b.next_priv_obs.clone()), next_priv);
    let a = v2(b.action.clone());
    let want = [0.0, 0.1, 0.2, 0.3, 0.0];
    assert!(a.iter().zip(want).all(|(x, y)| (x - y).abs() < 1e-6), "{a:?}");
    assert_eq!(v1(b.mc_return.clone()), [3.25, 4.5, 5.0, 4.0, 1.0]);
}

#[test]
fn bc_on_action_chunks_imitates_the_expert_open_loop() {
    let _turn = turn();
    let toml = bc_on_20_expert_episodes("chunk = 3");
    let cfg = RunConfig::from_toml("pendulum", Algo::Bc, RunBackend::Cpu, Some(&toml)).unwrap();
    let dir = run_dir("bc-chunk");
    let s = Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    eprintln!("BC pendulum expert, chunks of 3 executed open-loop: {s:?}");
    assert!(s.eval_return_mean > RANDOM_RETURN + 600.0, "chunked BC did not imitate: {}", s.eval_return_mean);
    // Cal-QL on the same chunks runs (γ^h bootstrapping, the chunked critic) and checkpoints.
    let calql = r#"
        [train]
        env_steps = 0
        offline_updates = 20
        eval_every = 20
        eval_episodes = 2
        log_every = 10
        dataset_policy = "expert"
        dataset_episodes = 4
        chunk = 3
        [calql]
        hidden = [16]
        batch_size = 16
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Calql, RunBackend::Cpu, Some(calql));
    let cfg = cfg.unwrap_or_else(|e| panic!("{e}"));
    let dir2 = run_dir("calql-chunk");
    let s = Trainer::new(cfg, &dir2, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    assert_eq!(s.updates, 20);
    assert!(evaluate_checkpoint(&dir2, 2, 5, Backend::Cpu, 0.0).unwrap().return_mean.is_finite());
    // One chunk is one decision: the learner discounts by γ^h.
    let cfg = RunConfig::from_toml("pendulum", Algo::Calql, RunBackend::Cpu, Some(calql)).unwrap();
    let g = wgrl_learn::train::agent_config(&cfg).gamma().unwrap();
    assert!((g - 0.99f64.powi(3)).abs() < 1e-12, "gamma {g}");
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&dir2).unwrap();
}

#[test]
fn online_chunks_are_stored_per_window_and_dropped_across_episode_ends() {
    let _turn = turn();
    // One pendulum env, chunks of 3, 210 random steps: 70 windows; the one holding
    // steps 198-200 crosses the episode's end at step 200 (its second step) and is dropped.
    let toml = r#"
        [train]
        env_steps = 210
        learning_starts = 210
        eval_every = 210
        eval_episodes = 2
        log_every = 210
        chunk = 3
        [sac]
        hidden = [16]
        batch_size = 16
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(toml)).unwrap();
    let dir = run_dir("online-chunk");
    let s = Trainer::new(cfg.clone(), &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    // Updates start at learning_starts: one, at the last step.
    assert_eq!((s.env_steps, s.updates), (210, 1));
    let stored = checkpointed_replay(&dir, cfg.train.buffer_size, (3, 2, 3));
    assert_eq!(stored.len(), 69);
    // Pendulum never terminates: every stored chunk bootstraps; rewards are 3-step sums (each
    // step's reward is in [-16.3, 0]).
    let c = stored.contents();
    assert!(c.mask.into_data().try_into_vec::<f32>().unwrap().iter().all(|&m| m == 1.0));
    let r = c.reward.into_data().try_into_vec::<f32>().unwrap();
    assert!(r.iter().all(|&x| (-16.3 * 3.0..=0.0).contains(&x)) && r.iter().any(|&x| x < -16.3), "{r:?}");
    // Online fine-tuning with chunks learns from them (a few updates run).
    let mut more = read_run_config(&dir).unwrap();
    more.train.env_steps = 300;
    let s = Trainer::new(more, &dir, Backend::Cpu, true).unwrap().run(&mut Quiet).unwrap();
    assert_eq!((s.env_steps, s.updates), (300, 91));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Online Cal-QL stores each transition's discounted return-to-go once its episode has ended,
/// and no bound for an episode still running: two pendulum envs, 225 steps each (one whole
/// 200-step episode, then 25 steps of the next), against the returns computed from the stored
/// rewards by hand. (The online replay holds online steps only; the dataset has its own.)
#[test]
fn online_calql_stores_returns_to_go_as_episodes_end() {
    let _turn = turn();
    let toml = r#"
        [train]
        env_steps = 450
        num_envs = 2
        offline_updates = 1
        dataset_policy = "expert"
        dataset_episodes = 2
        eval_every = 450
        eval_episodes = 2
        log_every = 450
        [calql]
        hidden = [16]
        batch_size = 16
        n_actions = 2
        gamma = 0.9
    "#;
    let cfg = RunConfig::from_toml("pendulum", Algo::Calql, RunBackend::Cpu, Some(toml)).unwrap();
    let dir = run_dir("online-calql-returns");
    Trainer::new(cfg.clone(), &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    let stored = checkpointed_replay(&dir, cfg.train.buffer_size, (3, 2, 1));
    assert_eq!(stored.len(), 450);
    let c = stored.contents();
    let r = c.reward.into_data().try_into_vec::<f32>().unwrap();
    let mc = c.mc_return.into_data().try_into_vec::<f32>().unwrap();
    // Rows are pushed a step at a time, env 0 then env 1: row 2t + i is env i's step t.
    for env in 0..2 {
        let (mut g, row) = (0.0f64, |t: usize| 2 * t + env);
        for t in (0..200).rev() {
            g = r[row(t)] as f64 + 0.9 * g;
            let got = mc[row(t)] as f64;
            assert!((got - g).abs() <= 1e-4 * g.abs().max(1.0), "env {env} step {t}: {got} against {g}");
        }
        for t in 200..225 {
            assert_eq!(mc[row(t)], wgrl_learn::losses::NO_MC_RETURN, "env {env} step {t} is still running");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// [FBC]'s loop: a BC policy runs, its successful episodes are kept, and the
/// policy is fine-tuned on them with LoRA adapters under the original normalization statistics.
#[test]
fn filtered_bc_fine_tunes_a_trained_policy_with_lora() {
    use std::sync::atomic::AtomicBool;
    use wgrl_data::{self as dataset, ActionSource, Recorder, RunInfo};
    use wgrl_learn::bc::{Bc, BcConfig};
    use wgrl_learn::train::CheckpointPolicy;
    let _turn = turn();
    let pre = run_dir("fbc-pretrained");
    let pretrain = "[train]\nenv_steps = 0\noffline_updates = 400\neval_every = 400\neval_episodes = 10\n\
                    normalize_obs = true\ndataset_policy = \"expert\"\ndataset_noise = 0.3\ndataset_episodes = 20\n\
                    [bc]\nhidden = [32, 32]\nbatch_size = 64\nlr = 1e-3\n";
    let cfg = RunConfig::from_toml("nav", Algo::Bc, RunBackend::Cpu, Some(pretrain)).unwrap();
    Trainer::new(cfg, &pre, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();

    // Its own rollouts, recorded as `wgrl collect --policy checkpoint:DIR --noise 0.3` records them.
    let rollouts = pre.join("rollouts.mcap");
    let policy = CheckpointPolicy::load(&pre, Backend::Cpu, 5).unwrap();
    let mut env = wgrl_envs::make("nav", 16, 5, Backend::Cpu).unwrap();
    let info = RunInfo::new(env.as_ref(), 5, "checkpoint", 0.0);
    let mut rec = Recorder::create(&rollouts, info, &serde_json::json!({})).unwrap();
    // With exploration noise, as `--noise 0.3`: a deterministic policy's own actions teach it nothing.
    let step = std::cell::Cell::new(0);
    let act = |obs: &[f32]| {
        step.set(step.get() + 1);
        policy.act_noisy(obs, 16, 0.3, 5, step.get())
    };
    dataset::collect(env.as_mut(), ActionSource::Host(&act), None, false, 48, &mut rec, &AtomicBool::new(false))
        .unwrap();
    rec.finish().unwrap();
    let kept = dataset::read(&rollouts).unwrap().episodes.iter().filter(|e| e.succeeded()).count();
    assert!(kept > 0, "the pretrained policy never succeeded");

    let tuned = run_dir("fbc-lora");
    let fine_tune = format!(
        "[train]\nenv_steps = 0\noffline_updates = 200\neval_every = 200\neval_episodes = 10\n\
         dataset = {rollouts:?}\ndataset_filter = \"success\"\ninit_from = {pre:?}\n\
         [fbc]\nhidden = [32, 32]\nbatch_size = 64\nlr = 1e-3\nlora_rank = 4\nlora_alpha = 8.0\n"
    );
    let cfg = RunConfig::from_toml("nav", Algo::Fbc, RunBackend::Cpu, Some(&fine_tune)).unwrap();
    let s = Trainer::new(cfg.clone(), &tuned, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    eprintln!("FBC + LoRA on {kept} successful nav episodes: {s:?}");
    assert!(s.eval_success_rate.is_finite());

    // The normalization statistics are the pretrained run's, frozen (normalize_obs is off here).
    let progress = |dir: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("checkpoint/progress.json")).unwrap()).unwrap()
    };
    let (a, b) = (progress(&pre)["normalizer"].clone(), progress(&tuned)["normalizer"].clone());
    assert_eq!((&a["mean"], &a["var"], &a["enabled"]), (&b["mean"], &b["var"], &b["enabled"]));
    assert_eq!(b["frozen"], true);
    // refit_normalizer (FBC's recomputed statistics): fitted on the successful rollouts instead.
    let refit = run_dir("fbc-refit");
    let text = fine_tune.replace("[fbc]", "normalize_obs = true\nrefit_normalizer = true\n[fbc]");
    let cfg = RunConfig::from_toml("nav", Algo::Fbc, RunBackend::Cpu, Some(&text)).unwrap();
    Trainer::new(cfg, &refit, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    let c = progress(&refit)["normalizer"].clone();
    assert_ne!(a["mean"], c["mean"]);
    let od = wgrl_envs::spec("nav").unwrap().obs_dim();
    let episodes = dataset::read(&rollouts).unwrap().episodes;
    let kept_obs: Vec<f32> =
        episodes.iter().filter(|e| e.succeeded()).flat_map(|e| e.obs[..e.len() * od].to_vec()).collect();
    let mean0 = kept_obs.chunks_exact(od).map(|o| o[0] as f64).sum::<f64>() / (kept_obs.len() / od) as f64;
    assert!((c["mean"][0].as_f64().unwrap() - mean0).abs() < 1e-3, "{} vs {mean0}", c["mean"][0]);
    let err = RunConfig::from_toml(
        "nav",
        Algo::Fbc,
        RunBackend::Cpu,
        Some(&fine_tune.replace("[fbc]", "refit_normalizer = true\n[fbc]")),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("train.refit_normalizer") && err.contains("normalize_obs"), "{err}");
    std::fs::remove_dir_all(&refit).unwrap();

    // Under the adapters the weights are the pretrained ones, bit for bit; the adapters moved.
    let spec = wgrl_envs::spec("nav").unwrap();
    let d = burn::tensor::Device::flex().autodiff();
    let load = |dir: &std::path::Path, lora_rank| {
        let cfg = BcConfig { hidden: vec![32, 32], lora_rank, lora_alpha: 8.0, ..BcConfig::default() };
        let mut bc = Bc::new(cfg, spec.obs_dim(), spec.action_dim(), &d);
        wgrl_learn::agent::Agent::load(&mut bc, &dir.join("checkpoint")).unwrap();
        bc
    };
    let (before, after) = (load(&pre, 0), load(&tuned, 4));
    let values = |t: burn::tensor::Tensor<3>| t.into_data().try_into_vec::<f32>().unwrap();
    for (p, t) in before.actor.net().net.layers.iter().zip(&after.actor.net().net.layers) {
        assert_eq!(values(p.weight.val()), values(t.weight.base()));
        assert_eq!(values(p.bias.val()), values(t.bias.val()));
        let lora = t.weight.adapter().expect("adapted");
        assert!(lora.b.val().abs().max().into_scalar::<f32>() > 0.0, "B never moved");
    }
    // The fine-tuned run acts (and evaluates) from its own checkpoint.
    CheckpointPolicy::load(&tuned, Backend::Cpu, 0).unwrap();

    // A run on another env, or of another learner, cannot start from it.
    let bad = run_dir("fbc-bad");
    let nowhere =
        RunConfig::from_toml("nav", Algo::Fbc, RunBackend::Cpu, Some(&fine_tune.replace("fbc-pretrained", "fbc-none")))
            .unwrap();
    let err = Trainer::new(nowhere, &bad, Backend::Cpu, false).err().unwrap().to_string();
    assert!(err.contains("train.init_from: ") && err.contains("config.json"), "{err}");
    let on_pendulum = RunConfig::from_toml("pendulum", Algo::Fbc, RunBackend::Cpu, Some(&fine_tune)).unwrap();
    let err = Trainer::new(on_pendulum, &bad, Backend::Cpu, false).err().unwrap().to_string();
    assert!(err.contains("train.init_from") && err.contains("a run on nav, not pendulum"), "{err}");
    let sac = RunConfig::from_toml(
        "nav",
        Algo::Sac,
        RunBackend::Cpu,
        Some(
            &fine_tune
                .replace("[fbc]\nhidden = [32, 32]\nbatch_size = 64\nlr = 1e-3\nlora_rank = 4\nlora_alpha = 8.0\n", ""),
        ),
    )
    .unwrap();
    let err = Trainer::new(sac, &bad, Backend::Cpu, false).err().unwrap().to_string();
    // SAC starts from a BC run's policy only where the hidden layers match.
    assert!(err.contains("train.init_from") && err.contains("hidden layers"), "{err}");
    for dir in [pre, tuned, bad] {
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn reward_scale_is_a_thousand_over_the_spread_of_episode_returns() {
    let episode = |rewards: Vec<f32>| wgrl_data::Episode {
        env_index: 0,
        index: 0,
        obs: Vec::new(),
        priv_obs: Vec::new(),
        actions: Vec::new(),
        success: vec![false; rewards.len()],
        rewards,
        terminated: false,
        start_step: 0,
        frames: Vec::new(),
        scenes: Vec::new(),
    };
    let eps = [episode(vec![1.0, 1.0]), episode(vec![7.0]), episode(vec![-1.0, -2.0])];
    assert_eq!(wgrl_learn::train::reward_scale(&eps), 100.0);
    assert_eq!(wgrl_learn::train::reward_scale(&eps[1..2]), 1.0, "one return: no spread, no scaling");
}

/// `train.normalize_rewards`: the first IQL update's critic loss (a regression of near-zero
/// initial Q values on the rewards) grows with the square of the scale.
#[test]
fn normalized_rewards_reach_the_learner_scaled() {
    let _turn = turn();
    let first_critic_loss = |extra: &str, name: &str| {
        let toml = format!(
            "[train]\nenv_steps = 0\noffline_updates = 1\neval_every = 1\neval_episodes = 1\nlog_every = 1\n\
             dataset_policy = \"expert\"\ndataset_noise = 1.0\ndataset_episodes = 8\n{extra}\n\
             [iql]\nhidden = [16, 16]\nbatch_size = 64\n"
        );
        let cfg = RunConfig::from_toml("pendulum", Algo::Iql, RunBackend::Cpu, Some(&toml)).unwrap();
        let dir = run_dir(name);
        Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
        let line = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
        let m: serde_json::Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
        let episodes = wgrl_data::read(&dir.join("dataset.mcap")).unwrap().episodes;
        std::fs::remove_dir_all(&dir).unwrap();
        (m["critic_loss"].as_f64().unwrap(), wgrl_learn::train::reward_scale(&episodes) as f64)
    };
    let (plain, _) = first_critic_loss("", "iql-rewards");
    let (scaled, scale) = first_critic_loss("normalize_rewards = true", "iql-rewards-scaled");
    let ratio = scaled / plain;
    assert!(scale > 1.5, "the test needs a scale away from 1: {scale}");
    assert!(ratio > 0.5 * scale * scale && ratio < 2.0 * scale * scale, "loss ratio {ratio}, scale {scale}");
}

/// `train.init_from` for the SAC family, IQL and TD3+BC: a SAC run started from a BC run acts as
/// the BC policy does (its mean is that policy), so do IQL, CQL and TD3+BC; one started from a SAC
/// run acts as that run; shapes and runs that do not fit are refused by name.
#[test]
fn sac_family_and_iql_start_from_earlier_runs() {
    let _turn = turn();
    let base = run_dir("init-from");
    let train = |algo: Algo, name: &str, toml: &str| {
        let cfg = RunConfig::from_toml("pendulum", algo, RunBackend::Cpu, Some(toml)).unwrap();
        let dir = base.join(name);
        Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
        dir
    };
    let bc = train(
        Algo::Bc,
        "bc",
        "[train]\nenv_steps = 0\noffline_updates = 300\ndataset_policy = \"expert\"\ndataset_episodes = 4\neval_episodes = 4\n[bc]\nhidden = [32, 32]\n",
    );
    let sac = train(
        Algo::Sac,
        "sac",
        "[train]\nenv_steps = 600\nlearning_starts = 200\neval_every = 600\neval_episodes = 4\n[sac]\nhidden = [32, 32]\nbatch_size = 64\n",
    );
    // Started from a run, with no step of its own: its policy's evaluation is the earlier run's.
    let eval = |dir: &std::path::Path| evaluate_checkpoint(dir, 6, 17, Backend::Cpu, 0.0).unwrap().return_mean;
    // The same actions up to float rounding: the mean comes out of a wider last layer (the
    // log-std head beside it), whose matmul rounds differently.
    let same = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs();
    let from = |algo: Algo, name: &str, run: &std::path::Path, extra: &str| {
        let toml = format!(
            "[train]\nenv_steps = 0\neval_episodes = 4\ninit_from = \"{}\"\n{extra}\n[{}]\nhidden = [32, 32]\n",
            run.display(),
            algo.name()
        );
        train(algo, name, &toml)
    };
    let offline = "offline_updates = 0\ndataset_policy = \"expert\"\ndataset_episodes = 2";
    let (x, y) = (eval(&from(Algo::Sac, "sac-from-bc", &bc, "")), eval(&bc));
    assert!(same(x, y), "SAC's mode is the BC policy: {x} vs {y}");
    let (x, y) = (eval(&from(Algo::Iql, "iql-from-bc", &bc, offline)), eval(&bc));
    assert!(same(x, y), "IQL's mode is the BC policy: {x} vs {y}");
    let (x, y) = (eval(&from(Algo::Cql, "cql-from-bc", &bc, offline)), eval(&bc));
    assert!(same(x, y), "CQL's mode is the BC policy: {x} vs {y}");
    assert_eq!(eval(&from(Algo::Sac, "sac-from-sac", &sac, "")), eval(&sac), "SAC from SAC");
    let wide = format!("[train]\nenv_steps = 0\ninit_from = \"{}\"\n[sac]\nhidden = [64, 64]\n", sac.display());
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(&wide)).unwrap();
    let err = Trainer::new(cfg, &base.join("wide"), Backend::Cpu, false).err().expect("refused").to_string();
    assert!(err.contains("hidden layers") && err.contains("[64, 64]"), "{err}");
    // Online from a trained policy, updates still wait for `learning_starts` steps (a warm-up
    // of its own transitions, [LiReN]'s), then come one per step: 300 - 200 + 1.
    let warm = format!(
        "[train]\nenv_steps = 300\nlearning_starts = 200\neval_every = 300\neval_episodes = 2\ninit_from = \"{}\"\n[sac]\nhidden = [32, 32]\nbatch_size = 16\n",
        bc.display()
    );
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(&warm)).unwrap();
    let s = Trainer::new(cfg, &base.join("warm"), Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    assert_eq!((s.env_steps, s.updates), (300, 101));
    // Evaluation with action noise (`wgrl eval --noise`) perturbs the policy; 0 is its mode.
    let noisy = evaluate_checkpoint(&bc, 6, 17, Backend::Cpu, 0.3).unwrap().return_mean;
    assert!(noisy.is_finite() && noisy != eval(&bc), "{noisy}");
    // TD3+BC's actor is BC's kind of policy: it acts as the BC run did, exactly.
    assert_eq!(eval(&from(Algo::Td3bc, "td3bc-from-bc", &bc, offline)), eval(&bc), "TD3+BC from BC");
    let td3bc = format!("[train]\nenv_steps = 0\ninit_from = \"{}\"\ndataset_policy = \"expert\"\n", sac.display());
    let cfg = RunConfig::from_toml("pendulum", Algo::Td3bc, RunBackend::Cpu, Some(&td3bc)).unwrap();
    let err = Trainer::new(cfg, &base.join("td3bc"), Backend::Cpu, false).err().expect("refused").to_string();
    assert!(err.contains("td3bc starts from a bc or fbc run"), "{err}");
    std::fs::remove_dir_all(&base).unwrap();
}

/// QC offline to online (`train.init_from` of a QC run): with no step of its own the new run acts
/// exactly as the old one (the same flow, critics and fixed starts); online it goes on training;
/// runs of another learner or shape are refused by name.
#[test]
fn qc_starts_from_an_earlier_qc_run() {
    let _turn = turn();
    let base = run_dir("qc-init-from");
    let run = |algo: Algo, name: &str, toml: &str| {
        let cfg = RunConfig::from_toml("pendulum", algo, RunBackend::Cpu, Some(toml)).unwrap();
        let dir = base.join(name);
        let summary = Trainer::new(cfg, &dir, Backend::Cpu, false).map_err(|e| e.to_string())?.run(&mut Quiet).unwrap();
        Ok::<_, String>((dir, summary))
    };
    let train = |algo: Algo, name: &str, toml: &str| run(algo, name, toml).map(|(dir, _)| dir);
    let qc = "[qc]\nhidden = [32, 32]\nsamples = 4\nflow_steps = 3\nbatch_size = 32\n";
    let data = "dataset_policy = \"expert\"\ndataset_episodes = 2\neval_episodes = 4";
    let offline =
        train(Algo::Qc, "offline", &format!("[train]\nenv_steps = 0\noffline_updates = 200\n{data}\n{qc}")).unwrap();
    let from = |extra: &str, qc: &str| format!("[train]\ninit_from = \"{}\"\n{data}\n{extra}\n{qc}", offline.display());
    let eval = |dir: &std::path::Path| evaluate_checkpoint(dir, 6, 17, Backend::Cpu, 0.0).unwrap().return_mean;
    let copy = train(Algo::Qc, "copy", &from("env_steps = 0\noffline_updates = 0", qc)).unwrap();
    assert_eq!(eval(&copy), eval(&offline), "started from the run, untrained: the same policy");
    let (_, s) =
        run(Algo::Qc, "online", &from("env_steps = 300\nlearning_starts = 200\neval_every = 300", qc)).unwrap();
    assert_eq!((s.env_steps, s.updates), (300, 101), "online after the offline run");
    let wide = from("env_steps = 0", "[qc]\nhidden = [64, 64]\nsamples = 4\n");
    let err = train(Algo::Qc, "wide", &wide).expect_err("refused");
    assert!(err.contains("hidden layers") && err.contains("[64, 64]"), "{err}");
    let bc = train(Algo::Bc, "bc", &format!("[train]\nenv_steps = 0\noffline_updates = 10\n{data}\n")).unwrap();
    let not_qc = format!("[train]\nenv_steps = 0\ninit_from = \"{}\"\n{data}\n{qc}", bc.display());
    let err = train(Algo::Qc, "from-bc", &not_qc).expect_err("refused");
    assert!(err.contains("qc starts from a qc run"), "{err}");
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn a_deployed_nav_run_logs_the_supervisors_events_and_coverage() {
    let _turn = turn();
    let toml =
        "[train]\nenv_steps = 400\nlearning_starts = 400\nlog_every = 200\neval_every = 400\neval_episodes = 1\n\
                [sac]\nhidden = [16]\nbatch_size = 16\n";
    let cfg = RunConfig::from_toml("nav:site_seed=7,deploy=1,stuck_steps=30", Algo::Sac, RunBackend::Cpu, Some(toml))
        .unwrap();
    let dir = run_dir("deployed-nav");
    Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let last = lines.last().unwrap();
    // 400 random steps of one robot: stuck every 30 steps without progress, some coverage.
    let (stuck, coverage) = (last["env_stuck"].as_f64().unwrap(), last["env_coverage"].as_f64().unwrap());
    assert!(stuck >= 1.0 && coverage > 0.0 && coverage < 1.0, "{last}");
    for key in ["env_goals_reached", "env_help_calls", "env_dock_visits", "env_battery", "env_coverage_all"] {
        assert!(last[key].is_number(), "{key} missing: {last}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn online_relabeling_trains_at_a_site_and_is_refused_where_it_cannot_apply() {
    let _turn = turn();
    let toml =
        "[train]\nenv_steps = 300\nlearning_starts = 100\nlog_every = 300\neval_every = 300\neval_episodes = 1\n\
                num_envs = 2\n[train.online_relabel]\n[sac]\nhidden = [16]\nbatch_size = 16\n";
    let cfg = RunConfig::from_toml("nav:site_seed=7,deploy=1", Algo::Sac, RunBackend::Cpu, Some(toml)).unwrap();
    assert_eq!(cfg.train.online_relabel, Some(wgrl_learn::relabel::OnlineRelabel::default()));
    let dir = run_dir("online-relabel");
    let s = Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    // Two envs: updates from step 100 on, two per batched step.
    assert_eq!((s.env_steps, s.updates), (300, 202));
    let last: serde_json::Value =
        serde_json::from_str(std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap().lines().last().unwrap())
            .unwrap();
    assert!(last["critic_loss"].as_f64().unwrap().is_finite(), "{last}");
    // The checkpoint keeps each row's episode tag, and a resumed run's episodes are tagged
    // after them: its rows never join a stored episode, whose futures stay relabelable.
    let mut more = read_run_config(&dir).unwrap();
    let spec = wgrl_envs::spec("nav").unwrap();
    let (capacity, dims) = (more.train.replay_capacity(), (spec.obs_dim(), spec.priv_dim(), spec.action_dim()));
    let stored = checkpointed_replay(&dir, capacity, dims);
    let tags = |r: &wgrl_learn::replay::Replay| r.tags().unwrap().into_data().try_into_vec::<f32>().unwrap();
    let before = tags(&stored);
    assert_eq!(before.len(), 300);
    assert!(before.iter().all(|t| t.is_finite()) && stored.next_tag() > 0.0, "{before:?}");
    more.train.env_steps = 400;
    Trainer::new(more, &dir, Backend::Cpu, true).unwrap().run(&mut Quiet).unwrap();
    let after = tags(&checkpointed_replay(&dir, capacity, dims));
    assert_eq!(after[..300], before[..]);
    assert!(after.len() == 400 && after[300..].iter().all(|&t| t >= stored.next_tag()), "{:?}", &after[300..]);
    std::fs::remove_dir_all(&dir).unwrap();
    let refused = |env: &str, extra: &str| {
        let toml = format!("[train]\n{extra}\n[train.online_relabel]\npositive = 0.5\n");
        RunConfig::from_toml(env, Algo::Sac, RunBackend::Cpu, Some(&toml)).expect_err("refused").to_string()
    };
    assert!(refused("pendulum", "").contains("relabels nav's goals"));
    assert!(refused("nav", "").contains("summing to 1"));
    let chunked = "[train]\nchunk = 2\n[train.online_relabel]\n";
    let e = RunConfig::from_toml("nav", Algo::Sac, RunBackend::Cpu, Some(chunked)).unwrap_err().to_string();
    assert!(e.contains("chunk = 1"), "{e}");
}

/// Simulated interventions ([HIL-SERL], [CopRL]): a noiseless expert operator takes over when
/// the policy departs from it by more than the threshold. The steps it controls are logged and
/// stored flagged in the online buffer; a threshold nothing reaches leaves the agent in control.
#[test]
fn interventions_take_over_log_their_share_and_store_the_operators_steps_flagged() {
    let _turn = turn();
    let run = |threshold: f64, hold: u32| {
        let toml = format!(
            "[train]\nenv_steps = 300\nnum_envs = 2\noffline_updates = 1\ndataset_policy = \"expert\"\n\
             dataset_episodes = 2\neval_every = 300\neval_episodes = 1\nlog_every = 100\n\
             [train.intervention]\noperator = \"expert:noise=0\"\nthreshold = {threshold}\nhold_steps = {hold}\n\
             [calql]\nhidden = [16]\nbatch_size = 16\nn_actions = 2\n"
        );
        let cfg = RunConfig::from_toml("pendulum", Algo::Calql, RunBackend::Cpu, Some(&toml)).unwrap();
        let dir = run_dir(&format!("interventions-{hold}"));
        Trainer::new(cfg.clone(), &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
        let lines: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .filter(|l: &serde_json::Value| l["phase"] == "online")
            .collect();
        let steps: f64 = lines.iter().map(|l| l["intervention_steps"].as_f64().unwrap()).sum();
        let fractions: Vec<f64> = lines.iter().map(|l| l["intervention_fraction"].as_f64().unwrap()).collect();
        let demo = checkpointed_replay(&dir, cfg.train.buffer_size, (3, 2, 1)).contents().demo;
        let flagged = demo.into_data().try_into_vec::<f32>().unwrap().iter().filter(|&&d| d == 1.0).count();
        std::fs::remove_dir_all(&dir).unwrap();
        (steps, fractions, flagged)
    };
    // Threshold 0: the untrained policy always departs, so the operator holds every step.
    let (steps, fractions, flagged) = run(0.0, 1);
    assert_eq!((steps, flagged), (300.0, 300));
    assert!(fractions.iter().all(|&f| f == 1.0), "{fractions:?}");
    // A threshold beyond any departure in [-1, 1]: no intervention, nothing flagged.
    let (steps, fractions, flagged) = run(3.0, 5);
    assert_eq!((steps, flagged), (0.0, 0));
    assert!(fractions.iter().all(|&f| f == 0.0), "{fractions:?}");
    // The config says what it cannot do.
    let refused = |extra: &str, iv: &str| {
        let toml = format!("[train]\n{extra}\n[train.intervention]\n{iv}\n");
        RunConfig::from_toml("pendulum", Algo::Calql, RunBackend::Cpu, Some(&toml)).unwrap_err().to_string()
    };
    let ok = "operator = \"expert:noise=0.1\"\nthreshold = 0.2\nhold_steps = 5";
    assert!(refused("chunk = 2", ok).contains("chunk = 1"));
    assert!(refused("", "operator = \"human\"\nthreshold = 0.2\nhold_steps = 5").contains("operator"));
    assert!(refused("", &ok.replace("= 5", "= 0")).contains("hold_steps"));
    assert!(refused("", &format!("{ok}\nk_sw = 3")).contains("copilot"));
    assert!(refused("", &ok.replace("0.2", "-1")).contains("threshold"));
}

/// The stall trigger: with a threshold nothing reaches, the operator still takes over an env
/// whose stage (insert-side's privileged `stage`) has not advanced for `stall_steps` steps; an
/// env without a stage is refused by name.
#[test]
fn a_stalled_stage_calls_the_operator_in() {
    let _turn = turn();
    let run = |env: &str, stall: &str| {
        let toml = format!(
            "[train]\nenv_steps = 200\nnum_envs = 2\noffline_updates = 1\ndataset_policy = \"expert\"\n\
             dataset_episodes = 2\neval_every = 200\neval_episodes = 1\nlog_every = 200\n\
             [train.intervention]\noperator = \"expert:noise=0\"\nthreshold = 3.0\nhold_steps = 5\n{stall}\n\
             [calql]\nhidden = [16]\nbatch_size = 16\nn_actions = 2\n"
        );
        let cfg = RunConfig::from_toml(env, Algo::Calql, RunBackend::Cpu, Some(&toml)).unwrap();
        let dir = run_dir(&format!("stall-{env}"));
        let r = Trainer::new(cfg, &dir, Backend::Cpu, false).and_then(|mut t| t.run(&mut Quiet));
        let steps: f64 = std::fs::read_to_string(dir.join("metrics.jsonl"))
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter_map(|l| l["intervention_steps"].as_f64())
            .sum();
        let _ = std::fs::remove_dir_all(&dir);
        r.map(|_| steps)
    };
    let stalled = run("insert-side", "stall_steps = 20").unwrap();
    assert!(stalled > 0.0 && stalled < 200.0, "{stalled}");
    assert_eq!(run("insert-side", "").unwrap(), 0.0);
    let e = run("pendulum", "stall_steps = 20").unwrap_err().to_string();
    assert!(e.contains("stall_steps") && e.contains("'stage'"), "{e}");
}

/// `wgrl eval --records`: one record per episode, consistent with the aggregates, each
/// episode's first observation the eval env's own, time to success its length over the control
/// rate, and stalls counted only where the env has stages (insert-side, not pendulum).
#[test]
fn evaluation_records_each_episode() {
    use wgrl_learn::train::evaluate_checkpoint_on;
    let _turn = turn();
    // insert-side has stages; nav's BC policy reaches some goals; pendulum runs every episode
    // to its time limit.
    for (env, stages, updates) in [("insert-side", true, 300), ("nav", false, 2000), ("pendulum", false, 300)] {
        let toml = format!(
            "[train]\nenv_steps = 0\noffline_updates = {updates}\neval_every = {updates}\neval_episodes = 4\n\
             log_every = {updates}\ndataset_policy = \"expert\"\ndataset_episodes = 20\n\
             [bc]\nhidden = [64, 64]\nbatch_size = 128\nlr = 1e-3\n"
        );
        let cfg = RunConfig::from_toml(env, Algo::Bc, RunBackend::Cpu, Some(&toml)).unwrap();
        let dir = run_dir(&format!("records-{env}"));
        Trainer::new(cfg, &dir, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
        let (n, seed, k) = (12, 77, 20);
        let r = evaluate_checkpoint_on(&dir, None, n, seed, Backend::Cpu, 0.0, Some(k)).unwrap();
        assert_eq!(r.records.len(), n);
        let mean = r.records.iter().map(|e| e.ret).sum::<f64>() / n as f64;
        assert!((mean - r.return_mean).abs() < 1e-9 * (1.0 + mean.abs()), "{mean} vs {}", r.return_mean);
        let successes = r.records.iter().filter(|e| e.success).count();
        assert_eq!(successes as f64 / n as f64, r.success_rate);
        let spec = wgrl_envs::spec(env).unwrap();
        let first = wgrl_envs::make(env, n, seed, Backend::Cpu).unwrap().outputs().unwrap().obs.to_vec();
        for (i, e) in r.records.iter().enumerate() {
            assert_eq!(e.episode, i);
            assert!((1..=spec.max_episode_steps).contains(&e.length), "{e:?}");
            assert_eq!(e.time_to_success, e.success.then(|| e.length as f64 / spec.control_hz as f64));
            assert_eq!(e.initial_obs, first[i * spec.obs_dim()..(i + 1) * spec.obs_dim()]);
            match e.stalls {
                Some(s) => assert!(stages && s <= e.length / k as u32, "{e:?}"),
                None => assert!(!stages),
            }
        }
        match env {
            "pendulum" => assert!(r.records.iter().all(|e| e.length == spec.max_episode_steps && !e.success)),
            "nav" => assert!(successes > 0 && successes < n, "both branches of the records: {successes} of {n}"),
            _ => assert!(r.records.iter().any(|e| e.stalls > Some(0)), "a stall is counted"),
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
