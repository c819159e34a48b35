//! The success classifier ([HIL-SERL]'s reward classifier): its loss against a hand computation,
//! training on episodes whose success is a known function of the observation, precision and
//! recall counted as defined, a save and load round trip, refusals by name, and a training run
//! whose learner's rewards are the classifier's detections.

use burn::tensor::{Device, Tensor, TensorData};
use wgrl_data::Episode;
use wgrl_engine::Backend;
use wgrl_learn::algo::Algo;
use wgrl_learn::classifier::{bce_with_logits, ClassifierConfig, SuccessClassifier};
use wgrl_learn::train::config::RunBackend;
use wgrl_learn::train::{Quiet, RunConfig, Trainer};

static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn device(seed: u64) -> (std::sync::MutexGuard<'static, ()>, Device) {
    let turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = Device::flex();
    d.seed(seed);
    (turn, d)
}

fn dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("wgrl-classifier-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// An episode of `len` steps with `od`-wide observations whose first entry walks from 0 to 0.5;
/// when it `succeeds`, its last step jumps to x₀ = 1 and succeeds. The other entries are
/// constants.
fn episode(index: u32, len: usize, od: usize, succeeds: bool) -> Episode {
    let mut obs = Vec::new();
    for t in 0..=len {
        obs.push(if t == len && succeeds { 1.0 } else { 0.5 * t as f32 / len as f32 });
        obs.extend((1..od).map(|k| k as f32 * 0.1));
    }
    let mut success = vec![false; len];
    success[len - 1] = succeeds;
    Episode {
        env_index: 0,
        index,
        obs,
        priv_obs: Vec::new(),
        actions: vec![0.0; len],
        rewards: vec![0.0; len],
        success,
        terminated: succeeds,
        start_step: 0,
        frames: Vec::new(),
        scenes: Vec::new(),
    }
}

#[test]
fn binary_cross_entropy_from_logits_matches_a_hand_computation() {
    let (_turn, d) = device(0);
    let t = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), &d);
    // −[y log σ(z) + (1 − y) log(1 − σ(z))] at z = 2, y = 1; z = −1, y = 0; z = 30, y = 0.
    let sigma = |z: f64| 1.0 / (1.0 + (-z).exp());
    let want = (-(sigma(2.0)).ln() - (1.0 - sigma(-1.0)).ln() + 30.0) / 3.0;
    let got = bce_with_logits(t(&[2.0, -1.0, 30.0]), t(&[1.0, 0.0, 0.0])).into_scalar::<f32>() as f64;
    assert!((got - want).abs() < 1e-5, "{got} against {want}");
}

#[test]
fn a_classifier_learns_a_known_success_rule_scores_as_defined_and_round_trips() {
    let (_turn, d) = device(3);
    let od = 4;
    let episodes: Vec<Episode> = (0..40).map(|i| episode(i, 10, od, i % 2 == 0)).collect();
    let cfg = ClassifierConfig { hidden: vec![32], updates: 400, batch_size: 64, lr: 3e-3, ..Default::default() };
    let c = SuccessClassifier::train("pendulum", od, &episodes, &cfg, &d).unwrap();
    let held: Vec<Episode> = (40..50).map(|i| episode(i, 10, od, i % 2 == 0)).collect();
    let s = c.score(&held, 0.5, &d);
    // Five successful episodes, one successful observation each; only x₀ = 1 is a success, and
    // the nearest negative is x₀ = 0.5.
    assert_eq!((s.episodes, s.positives), (10, 5));
    assert_eq!((s.frame_precision, s.frame_recall, s.episode_precision, s.episode_recall), (1.0, 1.0, 1.0, 1.0));
    // Relabeled rewards: 1 at the successful last step only.
    let mut relabeled = held.clone();
    c.relabel(&mut relabeled, 0.5, &d);
    assert_eq!(relabeled[0].rewards.iter().sum::<f32>(), 1.0);
    assert_eq!(relabeled[0].rewards[9], 1.0);
    assert_eq!(relabeled[1].rewards.iter().sum::<f32>(), 0.0);
    // A classifier that fires everywhere: per-observation precision is the positives' share.
    let always = c.score(&held, 1e-9, &d);
    assert_eq!(always.frame_precision, 5.0 / 110.0);
    assert_eq!(always.episode_precision, 0.5);
    // Saved and loaded: the same probabilities; another env's or width's is refused.
    let out = dir("round-trip");
    c.save(&out, Some(&s)).unwrap();
    let back = SuccessClassifier::load(&out, "pendulum", od, &d).unwrap();
    let obs = Tensor::<2>::from_data(TensorData::new(held[0].obs.clone(), [11, od]), &d);
    let p = |c: &SuccessClassifier| c.probability(obs.clone()).into_data().try_into_vec::<f32>().unwrap();
    assert_eq!(p(&c), p(&back));
    let e = SuccessClassifier::load(&out, "nav", od, &d).err().unwrap().to_string();
    assert!(e.contains("not of nav"), "{e}");
    let e = SuccessClassifier::load(&out, "pendulum", od + 1, &d).err().unwrap().to_string();
    assert!(e.contains("observations"), "{e}");
    std::fs::remove_dir_all(&out).unwrap();
    // Nothing to learn from: no success, or a bad config.
    let failures: Vec<Episode> = (0..4).map(|i| episode(i, 5, od, false)).collect();
    let e = SuccessClassifier::train("pendulum", od, &failures, &cfg, &d).err().unwrap().to_string();
    assert!(e.contains("no successful step"), "{e}");
    let bad = ClassifierConfig { threshold: 1.0, ..cfg };
    let e = SuccessClassifier::train("pendulum", od, &episodes, &bad, &d).err().unwrap().to_string();
    assert!(e.contains("threshold"), "{e}");
}

/// `[train.reward_classifier]`: the online replay's rewards are the classifier's detections on
/// the observation each step reached (0 or 1), and a detection ends its transition (mask 0).
#[test]
fn a_run_takes_its_rewards_from_the_classifier() {
    let (_turn, d) = device(5);
    let spec = wgrl_envs::spec("pendulum").unwrap();
    let od = spec.obs_dim();
    // Pendulum observations are (cos θ, sin θ, θ̇), here drawn at random; this classifier
    // calls θ̇ > 0 a success (it alternates as the pendulum swings).
    let mut x = 12345u64;
    let mut uniform = |lo: f32, hi: f32| {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((x >> 40) as f32 / (1u64 << 24) as f32)
    };
    let episodes: Vec<Episode> = (0..20)
        .map(|i| {
            let mut e = episode(i, 50, od, false);
            for row in e.obs.chunks_mut(od) {
                row.copy_from_slice(&[uniform(-1.0, 1.0), uniform(-1.0, 1.0), uniform(-8.0, 8.0)]);
            }
            for (t, s) in e.success.iter_mut().enumerate() {
                *s = e.obs[(t + 1) * od + 2] > 0.0;
            }
            e
        })
        .collect();
    let cfg = ClassifierConfig { hidden: vec![16], updates: 200, batch_size: 32, lr: 3e-3, ..Default::default() };
    let c = SuccessClassifier::train("pendulum", od, &episodes, &cfg, &d).unwrap();
    let clf = dir("run-clf");
    c.save(&clf, None).unwrap();
    let toml = format!(
        "[train]\nenv_steps = 200\nlearning_starts = 200\neval_every = 200\neval_episodes = 1\nlog_every = 200\n\
         [train.reward_classifier]\nrun = \"{}\"\n[sac]\nhidden = [16]\nbatch_size = 16\n",
        clf.display()
    );
    let cfg = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(&toml)).unwrap();
    let run = dir("run");
    Trainer::new(cfg.clone(), &run, Backend::Cpu, false).unwrap().run(&mut Quiet).unwrap();
    let bytes = std::fs::read(run.join("checkpoint/replay.bin")).unwrap();
    let stored = wgrl_learn::replay::Replay::from_bytes(&bytes, cfg.train.buffer_size, (3, 2, 1), &d).unwrap();
    let s = stored.contents();
    let v = |t: Tensor<1>| t.into_data().try_into_vec::<f32>().unwrap();
    let (reward, mask, next) = (v(s.reward), v(s.mask), s.next_obs.into_data().try_into_vec::<f32>().unwrap());
    let fired = v(c.probability(Tensor::from_data(TensorData::new(next, [200, od]), &d)).greater_elem(0.5).float());
    assert_eq!(reward, fired);
    assert!(reward.contains(&1.0) && reward.contains(&0.0), "{reward:?}");
    for (r, m) in reward.iter().zip(&mask) {
        assert_eq!(*m, 1.0 - r, "pendulum never terminates: only a detection ends a transition");
    }
    // A threshold outside (0, 1) is refused by name.
    let bad = toml.replace("[sac]", "threshold = 1.5\n[sac]");
    let e = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some(&bad)).unwrap_err().to_string();
    assert!(e.contains("reward_classifier") && e.contains("threshold"), "{e}");
    std::fs::remove_dir_all(&clf).unwrap();
    std::fs::remove_dir_all(&run).unwrap();
}
