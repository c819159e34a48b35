//! The GPU path on whatever adapter exists (lavapipe on CI): burn on the engine's own wgpu
//! device, env outputs copied device-to-device into learner tensors and actions back, replay on
//! the device. Tiny networks: a software adapter is slow.

use burn::tensor::{Tensor, TensorData};
use wgrl_engine::testing::gpu_or_skip;
use wgrl_engine::Backend;
use wgrl_learn::algo::Algo;
use wgrl_learn::link::{burn_device, Link};
use wgrl_learn::replay::Replay;
use wgrl_learn::train::{Quiet, RunConfig, Trainer};

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

#[test]
fn replay_on_the_gpu_holds_exactly_what_the_env_produced() {
    let Some(ctx) = gpu_or_skip("replay_on_the_gpu_holds_exactly_what_the_env_produced") else { return };
    let device = burn_device(ctx).unwrap();
    let n = 16;
    let mut env = wgrl_envs::make("pendulum", n, 3, Backend::Gpu(ctx)).unwrap();
    let spec = env.spec().clone();
    let (od, pd, ad) = (spec.obs_dim(), spec.priv_dim(), spec.action_dim());
    let mut link = Link::new(env.as_mut(), &device).unwrap();
    let mut replay = Replay::new(64, od, pd, ad, &device);
    let (mut obs, mut priv_obs) = link.observe(env.as_mut()).unwrap();
    // Host copies of the same steps, to compare with.
    let mut want_obs = env.outputs().unwrap().obs.clone();
    let mut want = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in 0..3 {
        let a: Vec<f32> = (0..n).map(|i| ((i + k) as f32 * 0.37).sin() * 2.0).collect();
        let action = Tensor::<2>::from_data(TensorData::new(a.clone(), [n, ad]), &device);
        let step = link.step(env.as_mut(), action.clone()).unwrap();
        let out = env.outputs().unwrap().clone();
        want.0.extend_from_slice(&want_obs);
        want.1.extend_from_slice(&a);
        want.2.extend_from_slice(&out.reward);
        let mut next = out.obs.clone();
        for i in (0..n).filter(|&i| out.done(i)) {
            next[i * od..(i + 1) * od].copy_from_slice(&out.final_obs[i * od..(i + 1) * od]);
        }
        want.3.extend_from_slice(&next);
        want.4.extend((0..n).map(|i| if out.terminated(i) { 0.0 } else { 1.0 }));
        want_obs = out.obs.clone();
        replay.push(&step.transition(obs, priv_obs, action, Tensor::zeros([n], &device)));
        (obs, priv_obs) = (step.obs, step.priv_obs);
    }
    let got = replay.contents();
    assert_eq!(host(got.obs), want.0, "obs");
    assert_eq!(host(got.action), want.1, "actions");
    assert_eq!(host(got.reward), want.2, "rewards");
    assert_eq!(host(got.next_obs), want.3, "next obs");
    assert_eq!(host(got.mask), want.4, "masks");
}

#[test]
fn truncation_on_the_gpu_bootstraps_from_the_terminal_observation() {
    let Some(ctx) = gpu_or_skip("truncation_on_the_gpu_bootstraps_from_the_terminal_observation") else { return };
    let device = burn_device(ctx).unwrap();
    let n = 4;
    let mut env = wgrl_envs::make("pendulum", n, 5, Backend::Gpu(ctx)).unwrap();
    let mut link = Link::new(env.as_mut(), &device).unwrap();
    let zero = Tensor::<2>::zeros([n, 1], &device);
    for t in 1..=200 {
        let s = link.step(env.as_mut(), zero.clone()).unwrap();
        let out = env.outputs().unwrap().clone();
        let done = host(s.done.unsqueeze_dim::<2>(1));
        if t < 200 {
            assert!(done.iter().all(|&d| d == 0.0));
            continue;
        }
        // Pendulum truncates at 200 steps: done, mask 1, next_obs = final_obs ≠ the reset obs.
        assert!(done.iter().all(|&d| d == 1.0));
        assert!(host(s.mask.unsqueeze_dim::<2>(1)).iter().all(|&m| m == 1.0));
        assert_eq!(host(s.next_obs), out.final_obs);
        assert_eq!(host(s.obs), out.obs);
        let returns = host(s.final_return.unsqueeze_dim::<2>(1));
        for (r, e) in returns.iter().zip(&out.episodes) {
            assert_eq!(*r, e.final_return);
        }
    }
}

#[test]
fn sac_trains_on_the_gpu_path_and_reads_back_a_constant() {
    let Some(_) = gpu_or_skip("sac_trains_on_the_gpu_path_and_reads_back_a_constant") else { return };
    let toml = r#"
        [train]
        env_steps = 256
        num_envs = 8
        learning_starts = 64
        updates_per_step = 0.125
        eval_every = 256
        eval_episodes = 2
        log_every = 128
        [sac]
        hidden = [8]
        batch_size = 16
    "#;
    let mut by_n = Vec::new();
    for n in [8usize, 32] {
        let mut cfg =
            RunConfig::from_toml("pendulum", Algo::Sac, wgrl_learn::train::config::RunBackend::Gpu, Some(toml))
                .unwrap();
        cfg.train.num_envs = n;
        let dir = std::env::temp_dir().join(format!("wgrl-gpu-sac-{n}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let ctx = wgrl_engine::GpuContext::get().unwrap();
        let s = Trainer::new(cfg, &dir, Backend::Gpu(ctx), false).unwrap().run(&mut Quiet).unwrap();
        assert_eq!(s.env_steps, 256);
        assert!(s.eval_return_mean.is_finite() && s.eval_return_mean < 0.0);
        by_n.push(s.readback_bytes_per_env_step.expect("gpu run reports its readback"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
    eprintln!("readback bytes per env step at N = 8, 32: {by_n:?}");
    // The same log and eval schedule reads back the same bytes whatever N: nothing per env.
    assert_eq!(by_n[0], by_n[1], "{by_n:?}");
    assert!(by_n[0] < 2.0, "{by_n:?} bytes per env step");
}

/// `train.seeds` on burn's wgpu backend: two agents' envs, replay rows (the agent-striped
/// sampling's integer arithmetic on the device) and evaluations, each agent with its results.
#[test]
fn two_seeds_train_together_on_the_gpu_path() {
    let Some(_) = gpu_or_skip("two_seeds_train_together_on_the_gpu_path") else { return };
    let toml = r#"
        [train]
        env_steps = 128
        num_envs = 8
        seeds = 2
        learning_starts = 64
        updates_per_step = 0.125
        eval_every = 128
        eval_episodes = 2
        log_every = 128
        [sac]
        hidden = [8]
        batch_size = 16
    "#;
    let cfg =
        RunConfig::from_toml("pendulum", Algo::Sac, wgrl_learn::train::config::RunBackend::Gpu, Some(toml)).unwrap();
    let dir = std::env::temp_dir().join(format!("wgrl-gpu-seeds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let ctx = wgrl_engine::GpuContext::get().unwrap();
    let s = Trainer::new(cfg, &dir, Backend::Gpu(ctx), false).unwrap().run(&mut Quiet).unwrap();
    assert_eq!(s.env_steps, 128);
    for k in 0..2 {
        let text = std::fs::read_to_string(dir.join(format!("seed-{k}/summary.json"))).unwrap();
        let own: wgrl_learn::train::Summary = serde_json::from_str(&text).unwrap();
        assert!(own.eval_return_mean.is_finite() && own.eval_return_mean < 0.0, "agent {k}: {own:?}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Interventions on burn's wgpu backend: the operator reads the envs' states back, the takeover
/// and the mixing stay on the device, and the mask comes back to store the operator's rows.
/// Threshold 0: it holds every step, as on the CPU (tests/learning.rs).
#[test]
fn interventions_take_over_on_the_gpu_path() {
    let Some(ctx) = gpu_or_skip("interventions_take_over_on_the_gpu_path") else { return };
    let toml = r#"
        [train]
        env_steps = 64
        num_envs = 4
        offline_updates = 1
        dataset_policy = "expert"
        dataset_episodes = 2
        eval_every = 64
        eval_episodes = 1
        log_every = 64
        [train.intervention]
        operator = "expert:noise=0.1"
        threshold = 0.0
        hold_steps = 2
        [calql]
        hidden = [8]
        batch_size = 16
        n_actions = 2
    "#;
    let cfg =
        RunConfig::from_toml("pendulum", Algo::Calql, wgrl_learn::train::config::RunBackend::Gpu, Some(toml)).unwrap();
    let dir = std::env::temp_dir().join(format!("wgrl-gpu-interventions-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    Trainer::new(cfg, &dir, Backend::Gpu(ctx), false).unwrap().run(&mut Quiet).unwrap();
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let online: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|l: &serde_json::Value| l["phase"] == "online")
        .collect();
    let steps: f64 = online.iter().map(|l| l["intervention_steps"].as_f64().unwrap()).sum();
    assert_eq!(steps, 64.0, "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}
