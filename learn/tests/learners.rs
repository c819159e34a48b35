//! The learners' pieces against hand-computed values, and small seeded runs on burn's CPU
//! backend (flex): losses, the tanh-Gaussian density, Polyak, the batched ensemble, replay,
//! RLPD's symmetric batches, config errors, checkpoint round trips.

use burn::tensor::{Device, Tensor, TensorData};
use wgrl_learn::algo::{self, Algo};
use wgrl_learn::losses::{calql_bound, cql_logsumexp, dr3, expectile_loss, q_normalized_mean};
use wgrl_learn::nets::{tanh_gaussian_log_prob, Critic, EnsembleLayerNorm, GaussianActor, Mlp, MlpShape};
use wgrl_learn::replay::{Batch, Replay};
use wgrl_learn::train::config::RunBackend;
use wgrl_learn::train::RunConfig;

/// burn's CPU device draws from one process-wide generator: tests in parallel threads would
/// interleave their draws, so each holds its turn while it runs and gets a freshly seeded device.
static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn device() -> (std::sync::MutexGuard<'static, ()>, Device) {
    let turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = Device::flex();
    d.seed(7);
    (turn, d)
}

fn t1(v: &[f32], d: &Device) -> Tensor<1> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), d)
}

fn vec1(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

fn vec_any<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

fn scalar(t: Tensor<1>) -> f64 {
    vec1(t)[0] as f64
}

#[test]
fn the_normalized_q_term_divides_by_the_mean_absolute_q() {
    let (_turn, d) = device();
    // mean Q = -1, mean |Q| = 3: λ·mean Q = -1/3 (1/|mean Q| would give -1).
    assert!((scalar(q_normalized_mean(t1(&[2.0, -4.0], &d))) + 1.0 / 3.0).abs() < 1e-6);
    // Same sign everywhere: ±1, whatever the scale.
    assert!((scalar(q_normalized_mean(t1(&[300.0, 500.0, 400.0], &d))) - 1.0).abs() < 1e-6);
    assert!((scalar(q_normalized_mean(t1(&[-0.02, -0.06], &d))) + 1.0).abs() < 1e-4);
}

#[test]
fn dr3_is_the_feature_dot_product_averaged_over_the_batch_and_summed_over_critics() {
    let (_turn, d) = device();
    let t3 = |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [2, 2, 2]), &d);
    // Critic 0: rows (1, 2)·(1, 0) = 1 and (3, 4)·(0, 1) = 4, mean 2.5; critic 1: (−1, 0.5)·(2, 2)
    // = −1 and (0, 0)·(5, 5) = 0, mean −0.5. Sum 2.
    let phi = t3(&[1.0, 2.0, 3.0, 4.0, -1.0, 0.5, 0.0, 0.0]);
    let next = t3(&[1.0, 0.0, 0.0, 1.0, 2.0, 2.0, 5.0, 5.0]);
    assert!((scalar(dr3(phi, next)) - 2.0).abs() < 1e-6);
    // The critic's features are what its output layer reads: Q = last layer(φ).
    let critic = Critic::new(2, 3, &[8, 4], true, &d);
    let x = Tensor::<2>::random([5, 3], burn::tensor::Distribution::Uniform(-1.0, 1.0), &d);
    let phi = critic.features(x.clone());
    assert_eq!(phi.dims(), [2, 5, 4]);
    let last = &critic.net.layers[2];
    let q: Tensor<2> = last.forward(phi).squeeze_dim(2);
    let diff = vec_any(q - critic.q(x)).iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(diff < 1e-6, "{diff}");
}

#[test]
fn expectile_at_one_half_is_half_the_mse() {
    let (_turn, d) = device();
    let u = [-2.0f32, -0.5, 0.0, 0.25, 3.0];
    let mse = u.iter().map(|x| (x * x) as f64).sum::<f64>() / u.len() as f64;
    assert!((scalar(expectile_loss(t1(&u, &d), 0.5)) - 0.5 * mse).abs() < 1e-6);
    // τ = 0.9 weighs positive residuals by 0.9 and negative ones by 0.1.
    let want = u.iter().map(|&x| if x < 0.0 { 0.1 } else { 0.9 } * (x * x) as f64).sum::<f64>() / u.len() as f64;
    assert!((scalar(expectile_loss(t1(&u, &d), 0.9)) - want).abs() < 1e-5);
}

#[test]
fn cql_logsumexp_of_a_constant_q_matches_float64() {
    // With Q = c for every sampled action: c + log Σ_k exp(−log p_k) = c + log Σ_k 1/p_k.
    let (_turn, d) = device();
    let c = 3.5f64;
    let log_p = [-0.5f32, -0.25, 0.2, -1.7, 0.9, -3.0];
    let q = Tensor::<3>::full([2, 1, log_p.len()], c, &d);
    let lp = Tensor::<2>::from_data(TensorData::new(log_p.to_vec(), [1, log_p.len()]), &d);
    let got = vec_any(cql_logsumexp(q, lp));
    let want = c + log_p.iter().map(|&l| (-(l as f64)).exp()).sum::<f64>().ln();
    for g in got {
        assert!((g as f64 - want).abs() < 1e-5, "{g} vs {want}");
    }
    // Large values do not overflow (the max is subtracted first).
    let q = Tensor::<3>::full([1, 1, 3], 1e4, &d);
    let lp = Tensor::<2>::zeros([1, 3], &d);
    let got = vec_any(cql_logsumexp(q, lp))[0] as f64;
    assert!((got - (1e4 + 3f64.ln())).abs() < 1e-2, "{got}");
}

#[test]
fn calql_bound_is_a_no_op_where_the_mc_return_is_below_q() {
    let (_turn, d) = device();
    let q = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, -1.0, 0.5, 4.0], [1, 2, 3]), &d);
    let below = t1(&[0.0, -2.0], &d);
    assert_eq!(vec_any(calql_bound(q.clone(), below)), vec![1.0, 2.0, 3.0, -1.0, 0.5, 4.0]);
    let mixed = t1(&[2.5, 0.0], &d);
    assert_eq!(vec_any(calql_bound(q, mixed)), vec![2.5, 2.5, 3.0, 0.0, 0.5, 4.0]);
}

#[test]
fn tanh_gaussian_log_prob_matches_the_density_of_the_squashed_normal() {
    let (_turn, d) = device();
    let (m, s) = (0.3f64, 0.7f64);
    let us: Vec<f32> = (-20..=20).map(|i| i as f32 * 0.15).collect();
    let n = us.len();
    let pre = Tensor::<2>::from_data(TensorData::new(us.clone(), [n, 1]), &d);
    let mean = Tensor::<2>::full([n, 1], m, &d);
    let log_std = Tensor::<2>::full([n, 1], s.ln(), &d);
    let got = vec1(tanh_gaussian_log_prob(pre, mean, log_std));
    for (u, g) in us.iter().zip(got) {
        let u = *u as f64;
        let a = u.tanh();
        // p(a) = N(atanh a; m, s) / (1 − a²)
        let normal = (-(u - m).powi(2) / (2.0 * s * s)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt());
        let want = (normal / (1.0 - a * a)).ln();
        assert!((g as f64 - want).abs() < 1e-4 * want.abs().max(1.0), "u {u}: {g} vs {want}");
    }
    // It is a density: the integral over a ∈ (−1, 1) is 1 (midpoint rule in u, da = (1 − a²) du).
    let du = 1e-3f64;
    let total: f64 = (-8000..8000)
        .map(|i| {
            let u = (i as f64 + 0.5) * du;
            (-(u - m).powi(2) / (2.0 * s * s)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt()) * du
        })
        .sum();
    assert!((total - 1.0).abs() < 1e-6);
}

#[test]
fn actor_log_prob_of_its_own_samples_agrees_with_the_sampling_path() {
    let (_turn, d) = device();
    let d = d.autodiff();
    let actor = GaussianActor::new(3, 2, &[16], &d);
    let obs = Tensor::<2>::random([64, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let s = actor.sample(obs.clone());
    let again = actor.log_prob(obs, s.action.clone());
    let (a, b) = (vec1(s.log_prob.inner()), vec1(again.inner()));
    let actions = vec_any(s.action.inner());
    for i in 0..a.len() {
        // atanh is ill-conditioned near ±1, where the clip to ±(1 − 1e-5) applies.
        if actions[2 * i].abs() < 0.999 && actions[2 * i + 1].abs() < 0.999 {
            assert!((a[i] - b[i]).abs() < 2e-3 * a[i].abs().max(1.0), "{} vs {}", a[i], b[i]);
        }
    }
}

#[test]
fn repeated_samples_equal_samples_of_the_repeated_observations() {
    let (_turn, d) = device();
    let actor = GaussianActor::new(3, 2, &[8, 8], &d);
    let (b, k) = (4, 5);
    let obs = Tensor::<2>::random([b, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let noise = actor.noise(b * k);
    let repeated = obs.clone().unsqueeze_dim::<3>(1).expand([b, k, 3]).reshape([b * k, 3]);
    let once = actor.sample_repeated_with(obs, k, noise.clone());
    let each = actor.sample_with(repeated, noise);
    let (a1, a2) = (vec_any(once.action), vec_any(each.action));
    assert!(max_rel_diff(&a1, &a2) < 1e-6, "{a1:?} vs {a2:?}");
    let (l1, l2) = (vec1(once.log_prob), vec1(each.log_prob));
    assert!(max_rel_diff(&l1, &l2) < 1e-5, "{l1:?} vs {l2:?}");
    // State-major rows: sample j of state i is row i·k + j, so the rows of one state differ.
    assert_ne!(a1[0..2], a1[2..4]);
}

#[test]
fn polyak_with_tau_one_copies_and_with_tau_zero_keeps() {
    let (_turn, d) = device();
    let shape = MlpShape { members: 3, d_in: 4, hidden: vec![8], d_out: 1, layer_norm: true };
    let online = Mlp::new(&shape, &d);
    let mut target = Mlp::new(&shape, &d);
    let before = vec_any(target.layers[0].weight.val());
    target.polyak(&online, 0.0);
    assert_eq!(vec_any(target.layers[0].weight.val()), before);
    target.polyak(&online, 1.0);
    for (t, o) in target.layers.iter().zip(&online.layers) {
        assert_eq!(vec_any(t.weight.val()), vec_any(o.weight.val()));
        assert_eq!(vec_any(t.bias.val()), vec_any(o.bias.val()));
    }
    // τ = 0.25 mixes: θ̄ = 0.25 θ + 0.75 θ̄.
    let mut mixed = Mlp::new(&shape, &d);
    let old = vec_any(mixed.layers[1].weight.val());
    mixed.polyak(&online, 0.25);
    let new = vec_any(mixed.layers[1].weight.val());
    for ((n, o), t) in new.iter().zip(&old).zip(vec_any(online.layers[1].weight.val())) {
        assert!((n - (0.25 * t + 0.75 * o)).abs() < 1e-6);
    }
}

#[test]
fn layer_norm_matches_a_hand_computation() {
    let (_turn, d) = device();
    let mut norm = EnsembleLayerNorm::new(2, 4, &d);
    let param = |v: [f32; 8]| {
        burn::module::Param::from_tensor(Tensor::<3>::from_data(TensorData::new(v.to_vec(), [2, 1, 4]), &d))
    };
    norm.gamma = param([1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0]);
    norm.beta = param([0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5]);
    // Member 0 row 0: mean 2.5, biased variance 1.25; member 1 scales by 2 and shifts by 0.5.
    let x = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0, 1.0, 2.0, 3.0, 4.0], [2, 1, 4]), &d);
    let y = vec_any(norm.forward(x));
    let s = (1.25f64 + 1e-5).sqrt();
    for (i, v) in [1.0f64, 2.0, 3.0, 4.0].iter().enumerate() {
        let z = (v - 2.5) / s;
        assert!((y[i] as f64 - z).abs() < 1e-6, "member 0, {i}: {} vs {z}", y[i]);
        assert!((y[4 + i] as f64 - (2.0 * z + 0.5)).abs() < 1e-6, "member 1, {i}");
    }
}

#[test]
fn a_subset_of_critics_computes_what_those_members_do() {
    let (_turn, d) = device();
    let critic = Critic::new(5, 3, &[8], true, &d);
    let x = Tensor::<2>::random([6, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let all = vec_any(critic.q(x.clone()));
    let members = Tensor::<1, burn::tensor::Int>::from_data(TensorData::new(vec![3i64, 1], [2]), &d);
    let some = vec_any(critic.select(members).q(x));
    assert_eq!(some[..6], all[18..24]);
    assert_eq!(some[6..], all[6..12]);
}

#[test]
fn a_sac_update_split_over_two_threads_equals_the_one_thread_update() {
    use wgrl_learn::agent::Agent;
    use wgrl_learn::sac::{Sac, SacConfig};
    let (_turn, d) = device();
    let d = d.autodiff();
    let cfg = SacConfig { hidden: vec![16, 16], batch_size: 8, ..SacConfig::default() };
    let mut split = Sac::new(cfg.clone(), 3, 2, 1, &d);
    let dir = std::env::temp_dir().join(format!("wgrl-split-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    split.save(&dir).unwrap();
    let mut one = Sac::new(cfg, 3, 2, 1, &d);
    one.load(&dir).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(split.split, "the CPU backend splits updates");
    one.split = false;
    let batch = rows(&d.clone().inner(), 8, 0.5, -1.0);
    let obs = Tensor::<2>::random([4, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d.clone().inner());
    for agent in [&mut split, &mut one] {
        d.seed(11);
        for _ in 0..3 {
            agent.update(&batch);
        }
    }
    assert_eq!(vec_any(split.act(obs.clone(), true)), vec_any(one.act(obs.clone(), true)));
    let q = |s: &Sac| vec_any(s.critic.net().q(Tensor::cat(vec![obs.clone(), obs.clone().narrow(1, 0, 1)], 1)));
    assert_eq!(q(&split), q(&one));
    assert_eq!(vec_any(split.temperature.net().alpha()), vec_any(one.temperature.net().alpha()));
}

/// [CopRL]'s Eq. 7 clones the demonstrations: with no demonstration row in the batch, the BC
/// term changes nothing (the same networks, bit for bit, as without it); with them it does. And
/// a checkpointed online buffer comes back holding no demonstrations.
#[test]
fn the_bc_term_clones_the_demonstration_rows_only() {
    use wgrl_learn::agent::Agent;
    use wgrl_learn::sac::{Sac, SacConfig};
    let (_turn, d) = device();
    let d = d.autodiff();
    let plain = SacConfig { hidden: vec![16, 16], batch_size: 8, ..SacConfig::default() };
    let bc = SacConfig { actor_bc_weight: 2.0, ..plain.clone() };
    let obs = Tensor::<2>::random([4, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d.clone().inner());
    // Actions after three updates on `batch`, from the same start.
    let start = Sac::new(plain.clone(), 3, 2, 1, &d);
    let acts = |cfg: SacConfig, batch: &Batch, tag: &str| {
        let mut agent = twin(&start, Sac::new(cfg, 3, 2, 1, &d), tag);
        d.seed(11);
        for _ in 0..3 {
            agent.update(batch);
        }
        vec_any(agent.act(obs.clone(), true))
    };
    let online = rows(&d.clone().inner(), 8, 0.5, -1.0).with_demo(false);
    assert_eq!(acts(plain.clone(), &online, "p0"), acts(bc.clone(), &online, "b0"));
    let demos = rows(&d.clone().inner(), 8, 0.5, -1.0);
    assert!(acts(plain, &demos, "p1") != acts(bc, &demos, "b1"), "the BC term did nothing on demonstrations");
    let mut replay = Replay::new(16, 3, 2, 1, &d.clone().inner());
    replay.push(&rows(&d.clone().inner(), 8, 0.5, -1.0).with_demo(false));
    let back = Replay::from_bytes(&replay.to_bytes(), 16, (3, 2, 1), &d.clone().inner()).unwrap();
    assert_eq!(vec_any(back.contents().demo), vec![0.0; 8]);
}

/// [CopRL]'s settings: a fixed entropy weight β and an actor deeper than the critic.
#[test]
fn sac_keeps_a_fixed_alpha_and_builds_separate_actor_and_critic_depths() {
    use wgrl_learn::agent::Agent;
    use wgrl_learn::algo::AlgoConfig;
    use wgrl_learn::sac::{Sac, SacConfig};
    let (_turn, d) = device();
    let d = d.autodiff();
    let base = SacConfig { hidden: vec![16, 16], batch_size: 8, init_alpha: 0.01, ..SacConfig::default() };
    let fixed = SacConfig {
        learn_alpha: false,
        actor_hidden: Some(vec![8, 8, 8, 8]),
        critic_hidden: Some(vec![8, 8, 8]),
        ..base.clone()
    };
    let batch = rows(&d.clone().inner(), 8, 0.5, -1.0);
    // α before and after three updates.
    let alphas = |cfg: SacConfig| {
        let mut agent = Sac::new(cfg, 3, 2, 1, &d);
        let before = vec_any(agent.temperature.net().alpha())[0];
        for _ in 0..3 {
            agent.update(&batch);
        }
        ((before, vec_any(agent.temperature.net().alpha())[0]), agent)
    };
    let ((before, after), agent) = alphas(fixed);
    assert!((before - 0.01).abs() < 1e-7 && after == before, "a fixed alpha moved: {before} -> {after}");
    // Four hidden layers and an output layer; three and one.
    assert_eq!((agent.actor.net().net.layers.len(), agent.critic.net().net.layers.len()), (5, 4));
    let ((before, after), agent) = alphas(base);
    assert!(after != before, "the default learns alpha");
    assert_eq!((agent.actor.net().net.layers.len(), agent.critic.net().net.layers.len()), (3, 3));
    let bad = SacConfig { actor_hidden: Some(vec![]), ..SacConfig::default() };
    assert!(bad.validate().unwrap_err().starts_with("actor_hidden:"));
    let bad = SacConfig { critic_hidden: Some(vec![4, 0]), ..SacConfig::default() };
    assert!(bad.validate().unwrap_err().starts_with("critic_hidden:"));
}

/// A learner's copy through its checkpoint files (the same networks and optimizer states).
fn twin<A: wgrl_learn::agent::Agent>(a: &A, mut b: A, tag: &str) -> A {
    let dir = std::env::temp_dir().join(format!("wgrl-twin-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    a.save(&dir).unwrap();
    b.load(&dir).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    b
}

fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1e-3)).fold(0.0, f32::max)
}

/// CQL and RLPD's critic steps run the batch's halves on two threads and sum their gradients
/// ([`wgrl_learn::agent::Trained::step_rows`]): the same update as the whole batch on one thread,
/// up to the order of float additions (1e-6; weighting the halves equally instead of by their
/// rows moves the critics by 2e-5 (CQL) and 8e-3 (RLPD) here).
#[test]
fn critic_steps_over_the_batch_halves_equal_the_whole_batch_step() {
    use wgrl_learn::agent::Agent;
    use wgrl_learn::cql::{Cql, CqlConfig};
    use wgrl_learn::sac::{Sac, SacConfig};
    let (_turn, d) = device();
    let d = d.autodiff();
    // An odd batch: halves of 3 and 4 rows, whose shares of the loss differ (with equal halves a
    // wrong weighting would only scale the gradient, which Adam does not see).
    let small = SacConfig { hidden: vec![16, 16], batch_size: 7, ..SacConfig::default() };
    let obs = Tensor::<2>::random([4, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d.clone().inner());
    let input = Tensor::cat(vec![obs.clone(), obs.clone().narrow(1, 0, 1)], 1);
    // CQL with the Lagrange multiplier (its step reads the summed gap) and Cal-QL's bound.
    let cql = CqlConfig { sac: small.clone(), target_gap: Some(1.0), calql: true, ..CqlConfig::default() };
    let mut halves = Cql::new(cql.clone(), 3, 2, 1, &d);
    let mut whole = twin(&halves, Cql::new(cql, 3, 2, 1, &d), "cql");
    whole.sac.split = false;
    // RLPD: utd 3, so two of its critic steps run over halves.
    let rlpd = SacConfig { utd: 3, num_qs: 4, critic_layer_norm: true, ..small };
    let mut rlpd_halves = Sac::new(rlpd.clone(), 3, 2, 1, &d);
    let mut rlpd_whole = twin(&rlpd_halves, Sac::new(rlpd, 3, 2, 1, &d), "rlpd");
    rlpd_whole.split = false;
    let batch = rows(&d.clone().inner(), 7, 0.5, -1.0);
    let batch3 = rows(&d.clone().inner(), 21, -0.5, 1.0);
    let q = |c: &wgrl_learn::nets::Critic| vec_any(c.q(input.clone()));
    let (cql_before, rlpd_before) = (q(halves.sac.critic.net()), q(rlpd_halves.critic.net()));
    for agent in [&mut halves, &mut whole] {
        d.seed(11);
        for _ in 0..10 {
            agent.update(&batch);
        }
    }
    for agent in [&mut rlpd_halves, &mut rlpd_whole] {
        d.seed(12);
        for _ in 0..5 {
            agent.update(&batch3);
        }
    }
    assert!(halves.sac.split && rlpd_halves.split, "the CPU backend splits critic steps");
    let (a, b) = (q(halves.sac.critic.net()), q(whole.sac.critic.net()));
    assert!(max_rel_diff(&a, &b) < 1e-6, "CQL critics differ: {a:?} vs {b:?}");
    assert!(max_rel_diff(&a, &cql_before) > 1e-3, "the CQL updates moved the critics");
    let (a, b) = (q(rlpd_halves.critic.net()), q(rlpd_whole.critic.net()));
    assert!(max_rel_diff(&a, &b) < 1e-6, "RLPD critics differ: {a:?} vs {b:?}");
    assert!(max_rel_diff(&a, &rlpd_before) > 1e-3, "the RLPD updates moved the critics");
    let alpha = |c: &Cql| vec_any(c.multiplier_value());
    assert!(max_rel_diff(&alpha(&halves), &alpha(&whole)) < 1e-6, "the Lagrange multipliers differ");
}

/// IQL's actor and critic steps side by side, and TD3+BC's critic step over the batch halves:
/// the same networks as the one-thread updates.
#[test]
fn iql_and_td3bc_on_two_threads_equal_their_one_thread_updates() {
    use wgrl_learn::agent::Agent;
    use wgrl_learn::iql::{Iql, IqlConfig};
    use wgrl_learn::td3bc::{Td3Bc, Td3BcConfig};
    let (_turn, d) = device();
    let d = d.autodiff();
    let obs = Tensor::<2>::random([4, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d.clone().inner());
    let input = Tensor::cat(vec![obs.clone(), obs.clone().narrow(1, 0, 1)], 1);
    let iql = IqlConfig { hidden: vec![16, 16], batch_size: 7, ..IqlConfig::default() };
    let mut iql_split = Iql::new(iql.clone(), 3, 1, &d);
    let mut iql_one = twin(&iql_split, Iql::new(iql, 3, 1, &d), "iql");
    iql_one.split = false;
    let td3 = Td3BcConfig { hidden: vec![16, 16], batch_size: 7, ..Td3BcConfig::default() };
    let mut td3_split = Td3Bc::new(td3.clone(), 3, 1, &d);
    let mut td3_one = twin(&td3_split, Td3Bc::new(td3, 3, 1, &d), "td3bc");
    td3_one.split = false;
    assert!(iql_split.split && td3_split.split, "the CPU backend splits updates");
    let batch = rows(&d.clone().inner(), 7, 0.5, -1.0);
    let agents: [&mut dyn Agent; 4] = [&mut iql_split, &mut iql_one, &mut td3_split, &mut td3_one];
    for agent in agents {
        d.seed(13);
        for _ in 0..10 {
            agent.update(&batch);
        }
    }
    let q = |c: &wgrl_learn::nets::Critic| vec_any(c.q(input.clone()));
    assert_eq!(q(iql_split.critic.net()), q(iql_one.critic.net()));
    assert_eq!(vec_any(iql_split.act(obs.clone(), true)), vec_any(iql_one.act(obs.clone(), true)));
    let (a, b) = (q(td3_split.critic.net()), q(td3_one.critic.net()));
    assert!(max_rel_diff(&a, &b) < 1e-6, "TD3+BC critics differ: {a:?} vs {b:?}");
    let (a, b) = (vec_any(td3_split.act(obs.clone(), true)), vec_any(td3_one.act(obs, true)));
    assert!(max_rel_diff(&a, &b) < 1e-6, "TD3+BC actors differ: {a:?} vs {b:?}");
}

#[test]
fn the_batched_ensemble_equals_its_members_evaluated_one_by_one() {
    let (_turn, d) = device();
    let critic = Critic::new(4, 5, &[16, 16], true, &d);
    let x = Tensor::<2>::random([7, 5], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let all = vec_any(critic.q(x.clone()));
    for j in 0..4 {
        // Member j alone: slice its parameters out into a one-member network.
        let mut one = Critic::new(1, 5, &[16, 16], true, &d).net;
        for (l, src) in one.layers.iter_mut().zip(&critic.net.layers) {
            l.weight = burn::module::Param::from_tensor(src.weight.val().narrow(0, j, 1));
            l.bias = burn::module::Param::from_tensor(src.bias.val().narrow(0, j, 1));
        }
        for (n, src) in one.norms.iter_mut().zip(&critic.net.norms) {
            n.gamma = burn::module::Param::from_tensor(src.gamma.val().narrow(0, j, 1));
            n.beta = burn::module::Param::from_tensor(src.beta.val().narrow(0, j, 1));
        }
        let alone = vec_any(one.forward(x.clone().unsqueeze_dim(0)));
        for (a, b) in alone.iter().zip(&all[j * 7..(j + 1) * 7]) {
            assert!((a - b).abs() < 1e-5);
        }
    }
}

fn rows(d: &Device, n: usize, base: f32, reward: f32) -> Batch {
    let v = |w: usize, off: f32| (0..n * w).map(|i| base + off + i as f32).collect::<Vec<_>>();
    Batch::from_host(
        d,
        v(3, 0.0),
        v(2, 0.5),
        v(1, 0.25),
        vec![reward; n],
        vec![1.0; n],
        v(3, 100.0),
        v(2, 100.5),
        vec![0.0; n],
    )
}

#[test]
fn replay_stores_what_was_pushed_and_overwrites_the_oldest_when_full() {
    let (_turn, d) = device();
    let mut r = Replay::new(10, 3, 2, 1, &d);
    let a = rows(&d, 6, 0.0, 1.0);
    r.push(&a);
    assert_eq!(r.len(), 6);
    let c = r.contents();
    assert_eq!(vec_any(c.obs), vec_any(a.obs.clone()));
    assert_eq!(vec_any(c.next_priv_obs), vec_any(a.next_priv_obs.clone()));
    let b = rows(&d, 6, 1000.0, 2.0);
    r.push(&b);
    assert_eq!(r.len(), 10);
    // Slots 0..2 now hold b's last two rows, 2..6 a's last four, 6..10 b's first four.
    let rew = vec_any(r.contents().reward);
    assert_eq!(rew, vec![2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0]);
    let obs = vec_any(r.contents().obs);
    assert_eq!(&obs[0..3], &vec_any(b.obs.clone().narrow(0, 4, 1))[..]);
    assert_eq!(&obs[6 * 3..7 * 3], &vec_any(b.obs.narrow(0, 0, 1))[..]);
    assert_eq!(r.bytes(), 10 * (2 * 3 + 2 * 2 + 1 + 3) * 4);
    // Sampling draws stored rows only.
    let s = r.sample(500);
    assert!(vec_any(s.reward).iter().all(|&x| x == 1.0 || x == 2.0));
    // A checkpoint round trip of the wrapped ring: same rows, and the next push lands in the
    // same slots.
    let mut back = Replay::from_bytes(&r.to_bytes(), 10, (3, 2, 1), &d).unwrap();
    assert_eq!(vec_any(back.contents().obs), vec_any(r.contents().obs));
    assert_eq!(vec_any(back.contents().mc_return), vec_any(r.contents().mc_return));
    // The demonstration flags (an intervening operator's steps) survive it too; a v1 file,
    // which had none, reads as the agent's own rows.
    let mut flagged = Replay::new(4, 3, 2, 1, &d);
    flagged.push(&rows(&d, 2, 0.0, 1.0).with_demo(false));
    flagged.push(&rows(&d, 1, 10.0, 1.0));
    let bytes = flagged.to_bytes();
    let read = |b: &[u8]| vec_any(Replay::from_bytes(b, 4, (3, 2, 1), &d).unwrap().contents().demo);
    assert_eq!(read(&bytes), vec![0.0, 0.0, 1.0]);
    let nl = bytes.iter().position(|&b| b == b'\n').unwrap();
    let header = |v: &str| String::from_utf8(bytes[..nl].to_vec()).unwrap().replace("replay.v3", v);
    let v1 = [header("replay.v1").as_bytes(), &bytes[nl..bytes.len() - 3 * 4]].concat();
    assert_eq!(read(&v1), vec![0.0, 0.0, 0.0]);
    // A v2 file has the flags but no episode tags.
    let v2 = [header("replay.v2").as_bytes(), &bytes[nl..]].concat();
    assert_eq!(read(&v2), vec![0.0, 0.0, 1.0]);
    // Online relabeling's episode tags survive too (untagged rows as NaN), and a resumed run's
    // tags start after the largest stored.
    let mut tagged = Replay::new(4, 3, 2, 1, &d);
    assert_eq!(tagged.next_tag(), 0.0);
    tagged.push_tagged(&rows(&d, 2, 0.0, 1.0), Tensor::from_data(TensorData::new(vec![3.0f32, 7.0], [2]), &d));
    tagged.push(&rows(&d, 1, 10.0, 1.0));
    let back_tagged = Replay::from_bytes(&tagged.to_bytes(), 4, (3, 2, 1), &d).unwrap();
    let bits = |r: &Replay| vec_any(r.tags().unwrap()).iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back_tagged), bits(&tagged));
    assert_eq!(bits(&tagged), [3.0f32, 7.0, f32::NAN].map(f32::to_bits));
    assert_eq!(back_tagged.next_tag(), 8.0);
    assert!(Replay::from_bytes(&flagged.to_bytes(), 4, (3, 2, 1), &d).unwrap().tags().is_none());
    let c = rows(&d, 3, 5000.0, 3.0);
    r.push(&c);
    back.push(&c);
    assert_eq!(vec_any(back.contents().reward), vec_any(r.contents().reward));
    let bytes = r.to_bytes();
    assert!(Replay::from_bytes(&bytes, 10, (4, 2, 1), &d).err().unwrap().contains("dims"));
    assert!(Replay::from_bytes(&bytes[..bytes.len() - 4], 10, (3, 2, 1), &d).err().unwrap().contains("expected"));
}

/// The newest rows' Monte-Carlo returns are rewritten where they lie, across the ring's wrap,
/// and no further back than the buffer holds.
#[test]
fn recent_mc_returns_land_on_the_newest_rows_across_the_wrap() {
    let (_turn, d) = device();
    let mut r = Replay::new(5, 3, 2, 1, &d);
    r.push(&rows(&d, 4, 0.0, 1.0));
    r.set_recent_mc_returns(t1(&[10.0, 11.0], &d));
    assert_eq!(vec_any(r.contents().mc_return)[2..4], [10.0, 11.0]);
    // Two more rows wrap into slots 4 and 0: the newest four are in slots 2, 3, 4 and 0.
    r.push(&rows(&d, 2, 100.0, 2.0));
    r.set_recent_mc_returns(t1(&[21.0, 22.0, 23.0, 24.0], &d));
    let mc = vec_any(r.contents().mc_return);
    assert_eq!((mc[2], mc[3], mc[4], mc[0]), (21.0, 22.0, 23.0, 24.0));
    // More values than rows: only the newest five count.
    r.set_recent_mc_returns(t1(&[9.0, 31.0, 32.0, 33.0, 34.0, 35.0], &d));
    assert_eq!(vec_any(r.contents().mc_return), vec![35.0, 31.0, 32.0, 33.0, 34.0]);
}

#[test]
fn rlpd_minibatches_are_exactly_half_offline() {
    let (_turn, d) = device();
    let offline = Replay::from_batch(rows(&d, 50, 0.0, 1.0));
    let mut online = Replay::new(100, 3, 2, 1, &d);
    online.push(&rows(&d, 40, 5000.0, 0.0).with_demo(false));
    let (bs, slices) = (16, 5);
    let mixed = Batch::interleave(&offline.sample(bs / 2 * slices), &online.sample(bs / 2 * slices), slices);
    assert_eq!(mixed.len(), bs * slices);
    for k in 0..slices {
        let r = vec_any(mixed.rows(k * bs, bs).reward);
        assert_eq!(r.iter().filter(|&&x| x == 1.0).count(), bs / 2, "slice {k}: {r:?}");
        // The offline rows, and only they, are demonstrations (the BC term's rows).
        let demo = vec_any(mixed.rows(k * bs, bs).demo);
        assert!(demo.iter().zip(&r).all(|(&m, &x)| m == (x == 1.0) as u8 as f32), "slice {k}: {demo:?}");
        // Rows stay whole: the observation of an offline row is an offline observation.
        let o = vec_any(mixed.rows(k * bs, bs).obs);
        for (i, &x) in r.iter().enumerate() {
            assert_eq!(x == 1.0, o[i * 3] < 5000.0);
        }
    }
}

#[test]
fn config_errors_name_the_key() {
    let err = |text: &str, algo: Algo| {
        RunConfig::from_toml("pendulum", algo, RunBackend::Cpu, Some(text)).unwrap_err().to_string()
    };
    assert!(err("[sac]\nlearning_rate = 1.0\n", Algo::Sac).contains("sac.learning_rate: unknown key"));
    assert!(err("[sac]\ngamma = 2.0\n", Algo::Sac).contains("sac.gamma"));
    assert!(err("[train]\nnum_env = 4\n", Algo::Sac).contains("num_env"));
    assert!(err("[iql]\nexpectile = 1.5\n", Algo::Iql).contains("expectile"));
    assert!(err("[sacc]\n", Algo::Sac).contains("'sacc'"));
    assert!(err("[train]\ndataset_filter = \"best\"\n", Algo::Sac).contains("dataset_filter"));
    assert!(err("[sac]\nhidden = \"big\"\n", Algo::Sac).contains("hidden"));
    // Offline learners need data.
    assert!(RunConfig::from_toml("pendulum", Algo::Iql, RunBackend::Cpu, None)
        .unwrap_err()
        .to_string()
        .contains("dataset"));
    // Defaults resolve, and RLPD's differ from SAC's.
    let rlpd =
        RunConfig::from_toml("pendulum", Algo::Rlpd, RunBackend::Cpu, Some("[train]\ndataset_policy = \"expert\"\n"))
            .unwrap();
    let rlpd = rlpd.algo_config.to_value();
    assert_eq!(rlpd["num_qs"], 10);
    assert_eq!(rlpd["utd"], 20);
    assert_eq!(rlpd["critic_layer_norm"], true);
}

#[test]
fn every_algorithm_updates_saves_and_loads_to_identical_actions() {
    let spec = wgrl_envs::spec("pendulum").unwrap();
    let (_turn, d) = device();
    let d = d.autodiff();
    let small = serde_json::json!({"hidden": [16, 16], "batch_size": 8});
    let mut offline = Replay::new(64, 3, 2, 1, &d.clone().inner());
    let mut b = rows(&d.clone().inner(), 64, 0.0, -1.0);
    b.obs = b.obs.clone() / 100.0;
    b.next_obs = b.next_obs.clone() / 100.0;
    b.action = b.action.clone().clamp(-0.9, 0.9) / 100.0;
    offline.push(&b);
    let obs = Tensor::<2>::random([5, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d.clone().inner());
    for algo in Algo::ALL {
        let mut overrides = small.clone();
        if matches!(algo, Algo::Rlpd) {
            overrides["utd"] = 2.into();
        }
        let cfg = algo::resolve_config(algo, spec, overrides).unwrap();
        let mut agent = algo::make(&cfg, spec, &d);
        for _ in 0..3 {
            let stats = agent.update(&offline.sample(agent.batch_size() * agent.minibatches()));
            for (name, v) in stats {
                assert!(scalar(v).is_finite(), "{}: {name} is not finite", algo.name());
            }
        }
        let dir = std::env::temp_dir().join(format!("wgrl-ck-{}-{}", algo.name(), std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        agent.save(&dir).unwrap();
        let mut fresh = algo::make(&cfg, spec, &d);
        let before = vec_any(fresh.act(obs.clone(), true));
        fresh.load(&dir).unwrap();
        let (a, b) = (vec_any(agent.act(obs.clone(), true)), vec_any(fresh.act(obs.clone(), true)));
        assert_eq!(a, b, "{}: loaded policy differs", algo.name());
        assert_ne!(a, before, "{}: loading changed nothing", algo.name());
        // The restored optimizer state carries on.
        let batch = offline.sample(fresh.batch_size() * fresh.minibatches());
        for (name, v) in fresh.update(&batch) {
            assert!(scalar(v).is_finite(), "{}: {name} after load", algo.name());
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn a_privileged_critic_reads_the_privileged_observation() {
    // nav: obs 22, privileged 4; with privileged_critic the critic's input is obs ⊕ priv ⊕ action.
    let spec = wgrl_envs::spec("nav").unwrap();
    let (_turn, d) = device();
    let d = d.autodiff();
    for algo in [Algo::Sac, Algo::Cql] {
        let overrides = serde_json::json!({"hidden": [8], "batch_size": 4, "privileged_critic": true});
        let cfg = algo::resolve_config(algo, spec, overrides).unwrap();
        let sac = wgrl_learn::sac::Sac::new(serde_json::from_value(cfg.to_value()).unwrap(), 22, 4, 2, &d);
        assert_eq!(sac.critic.net().net.layers[0].weight.dims(), [2, 22 + 4 + 2, 8]);
        let mut agent = algo::make(&cfg, spec, &d);
        let plain = d.clone().inner();
        let v = |n: usize, w: usize| (0..n * w).map(|i| (i % 7) as f32 * 0.1).collect::<Vec<_>>();
        let b = Batch::from_host(
            &plain,
            v(4, 22),
            v(4, 4),
            v(4, 2),
            vec![0.5; 4],
            vec![1.0; 4],
            v(4, 22),
            v(4, 4),
            vec![0.0; 4],
        );
        for (name, s) in agent.update(&b) {
            assert!(scalar(s).is_finite(), "{}: {name}", algo.name());
        }
    }
}

#[test]
fn cql_with_dr3_logs_its_regularizer_and_it_moves_the_critic() {
    let spec = wgrl_envs::spec("pendulum").unwrap();
    // Two updates; the logged statistics of each (the TD loss is taken before the critic steps).
    let run = |dr3: f64| {
        let (_turn, d) = device();
        let d = d.autodiff();
        let mut offline = Replay::new(64, 3, 2, 1, &d.clone().inner());
        offline.push(&rows(&d.clone().inner(), 64, 0.0, -1.0));
        let overrides = serde_json::json!({"hidden": [16, 16], "batch_size": 8, "dr3": dr3});
        let cfg = algo::resolve_config(Algo::Cql, spec, overrides).unwrap();
        let mut agent = algo::make(&cfg, spec, &d);
        let mut stat = |b: &Batch| -> std::collections::HashMap<&str, f64> {
            agent.update(b).into_iter().map(|(k, v)| (k, scalar(v))).collect()
        };
        [stat(&offline.sample(8)), stat(&offline.sample(8))]
    };
    let [off1, off2] = run(0.0);
    let [on1, on2] = run(1.0);
    assert!(!off1.contains_key("dr3"), "dr3 logged while off");
    // ReLU features are non-negative: their dot product is positive for a fresh critic.
    assert!(on1["dr3"].is_finite() && on1["dr3"] > 0.0, "{on1:?}");
    // The same draws either way, so the first TD loss is the same; the regularizer moved the
    // critic's first step, so the second is not.
    assert_eq!(on1["critic_loss"], off1["critic_loss"]);
    assert_ne!(on2["critic_loss"], off2["critic_loss"]);
}

#[test]
fn adamw_decays_weights_decoupled_from_the_gradient() {
    use wgrl_learn::agent::Trained;
    let (_turn, d) = device();
    let d = d.autodiff();
    let shape = MlpShape { members: 1, d_in: 3, hidden: vec![4], d_out: 1, layer_norm: false };
    let x = Tensor::<3>::ones([1, 2, 3], &d);
    for (wd, factor) in [(0.0, 1.0), (0.5, 1.0 - 0.1 * 0.5)] {
        let mut net = Trained::with_decay(Mlp::new(&shape, &d), 0.1, wd);
        let before = vec_any(net.net().layers[0].weight.val());
        // A zero gradient: Adam leaves the weights alone, AdamW shrinks them by 1 - lr·wd.
        let loss = net.net().forward(x.clone()).sum() * 0.0;
        net.step(loss);
        let after = vec_any(net.net().layers[0].weight.val());
        for (a, b) in after.iter().zip(&before) {
            assert!((a - factor * b).abs() < 1e-6, "wd {wd}: {a} vs {factor} x {b}");
        }
    }
    let err =
        RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some("[sac]\nweight_decay = -1.0\n")).unwrap_err();
    assert!(err.to_string().contains("weight_decay"), "{err}");
    let ok =
        RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, Some("[sac]\nweight_decay = 0.01\n")).unwrap();
    assert_eq!(ok.algo_config.to_value()["weight_decay"], 0.01);
}

#[test]
fn lora_adapters_start_at_the_base_policy_and_train_alone() {
    use wgrl_learn::agent::Trained;
    use wgrl_learn::nets::DeterministicActor;
    let (_turn, d) = device();
    let d = d.autodiff();
    let base = DeterministicActor::new(3, 2, &[16, 16], &d);
    let obs = Tensor::<2>::random([32, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let before = vec_any(base.forward(obs.clone()));
    let (rank, alpha) = (4, 8.0);
    let mut tuned = Trained::new(base.clone().with_lora(rank, alpha), 1e-2);
    // B = 0: the adapted policy computes exactly what its base did.
    assert_eq!(vec_any(tuned.net().forward(obs.clone())), before);
    for layer in &tuned.net().net.layers {
        let [_, i, o] = layer.weight.dims();
        let lora = layer.weight.adapter().expect("every weight is adapted");
        assert_eq!((lora.a.dims(), lora.b.dims(), lora.scale), ([i, rank], [rank, o], alpha / rank as f64));
    }
    let target = Tensor::<2>::full([32, 2], 0.5, &d);
    for _ in 0..20 {
        let loss = (tuned.net().forward(obs.clone()) - target.clone()).square().mean();
        tuned.step(loss);
    }
    let after = vec_any(tuned.net().forward(obs.clone()));
    assert!(after.iter().zip(&before).any(|(a, b)| (a - b).abs() > 1e-3), "the adapters did not train");
    for (t, b) in tuned.net().net.layers.iter().zip(&base.net.layers) {
        // The frozen weights and biases are bit for bit the base's; only A and B moved.
        assert_eq!(vec_any(t.weight.base()), vec_any(b.weight.val()));
        assert_eq!(vec_any(t.bias.val()), vec_any(b.bias.val()));
        // The effective weight is W + (α/r)·A·B.
        let lora = t.weight.adapter().unwrap();
        let ab: Tensor<2> = lora.a.val().matmul(lora.b.val()) * (alpha / rank as f64);
        let want = vec_any(b.weight.val().squeeze_dim::<2>(0) + ab);
        for (g, w) in vec_any(t.weight.val()).iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "{g} vs {w}");
        }
    }
    // Merged into dense weights, the policy acts the same.
    let merged = tuned.net().merged();
    assert!(merged.net.layers.iter().all(|l| l.weight.adapter().is_none()));
    for (m, a) in vec_any(merged.forward(obs)).iter().zip(&after) {
        assert!((m - a).abs() < 1e-5, "{m} vs {a}");
    }
}

#[test]
fn every_shipped_config_parses() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            // configs/baselines holds sweep files, which tests/sweep.rs expands.
            continue;
        }
        let name = path.file_stem().unwrap().to_str().unwrap().to_string();
        // Files are named <algo>-<what>.toml, <what> ending in the env they are for.
        let algo: Algo = name.split('-').next().unwrap().parse().unwrap();
        let env = wgrl_envs::NAMES.iter().filter(|e| name.ends_with(*e)).max_by_key(|e| e.len()).unwrap_or(&"pendulum");
        let text = std::fs::read_to_string(&path).unwrap();
        RunConfig::from_toml(env, algo, RunBackend::Cpu, Some(&text)).unwrap_or_else(|e| panic!("{name}: {e}"));
        seen += 1;
    }
    assert!(seen >= 7, "{seen} configs in {}", dir.display());
}

#[test]
fn run_configs_read_back_as_their_learners_configs() {
    for algo in Algo::ALL {
        let text = algo.needs_dataset().then_some("[train]\ndataset_policy = \"expert\"\n");
        let cfg = RunConfig::from_toml("pendulum", algo, RunBackend::Cpu, text).unwrap();
        let back: RunConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back.algo_config.to_value(), cfg.algo_config.to_value(), "{}", algo.name());
        // Only the discounting learners have a γ; the imitation learners are never given one.
        assert_eq!(back.gamma(), cfg.gamma());
        let imitates = matches!(algo, Algo::Bc | Algo::Fbc | Algo::Diffusion);
        assert_eq!(cfg.gamma().is_none(), imitates, "{}", algo.name());
    }
    // A config.json whose learner table is not its algo's config is refused, naming the algo.
    let sac = RunConfig::from_toml("pendulum", Algo::Sac, RunBackend::Cpu, None).unwrap();
    let mut v = serde_json::to_value(&sac).unwrap();
    v["algo_config"]["hidden"] = serde_json::json!("wide");
    let err = serde_json::from_value::<RunConfig>(v).unwrap_err().to_string();
    assert!(err.contains("sac"), "{err}");
}

/// [FBC]'s schedule: a linear warm-up to the peak, a half cosine down to a tenth of it, then
/// flat.
#[test]
fn bc_learning_rate_warms_up_then_falls_by_a_cosine() {
    use wgrl_learn::bc::BcConfig;
    let cfg = BcConfig { lr: 1.0, warmup_updates: 4, cosine_updates: 4, ..BcConfig::default() };
    let lr: Vec<f64> = [0, 3, 4, 6, 8, 100].iter().map(|&t| cfg.lr_at(t)).collect();
    let want = [0.25, 1.0, 1.0, 0.1 + 0.9 * 0.5, 0.1, 0.1];
    for (got, want) in lr.iter().zip(want) {
        assert!((got - want).abs() < 1e-12, "{lr:?}");
    }
    assert_eq!(BcConfig::default().lr_at(12345), BcConfig::default().lr);
}

/// Clipping scales every gradient by max / ‖g‖, the norm over all of them together: weight
/// gradients 3 and 3, bias gradient 4, ‖g‖ = √34.
#[test]
fn gradients_are_clipped_by_their_global_norm() {
    use burn::optim::GradientsParams;
    use wgrl_learn::nets::EnsembleLinear;
    let (_turn, d) = device();
    let layer = EnsembleLinear::new(1, 2, 1, &d.clone().autodiff());
    let loss = layer.weight.val().sum().mul_scalar(3.0) + layer.bias.val().sum().mul_scalar(4.0);
    let grads = GradientsParams::from_grads(loss.backward(), &layer);
    let norm = 34f64.sqrt();
    let clipped = wgrl_learn::agent::clip_global_norm(&layer, grads, 1.0);
    let w = vec_any(clipped.get::<3>(layer.weight.id).unwrap());
    let b = vec_any(clipped.get::<3>(layer.bias.id).unwrap());
    let close = |x: f32, want: f64| (x as f64 - want).abs() < 1e-5;
    assert!(w.iter().all(|&x| close(x, 3.0 / norm)) && close(b[0], 4.0 / norm), "{w:?} {b:?}");
    // Under the bound, nothing changes.
    let loss = layer.weight.val().sum().mul_scalar(3.0) + layer.bias.val().sum().mul_scalar(4.0);
    let grads = GradientsParams::from_grads(loss.backward(), &layer);
    let kept = wgrl_learn::agent::clip_global_norm(&layer, grads, 10.0);
    assert!(vec_any(kept.get::<3>(layer.bias.id).unwrap()).iter().all(|&x| close(x, 4.0)));
}

/// A scheduled BC run's position survives a checkpoint: the loaded learner's next rate is the
/// uninterrupted one's.
#[test]
fn bc_schedule_resumes_where_it_stopped() {
    use wgrl_learn::agent::Agent;
    use wgrl_learn::bc::{Bc, BcConfig};
    let (_turn, d) = device();
    let cfg = BcConfig {
        hidden: vec![8],
        batch_size: 4,
        warmup_updates: 3,
        cosine_updates: 5,
        grad_clip_norm: 1.0,
        ..BcConfig::default()
    };
    let mut bc = Bc::new(cfg.clone(), 3, 1, &d.clone().autodiff());
    let batch = rows(&d, 4, 0.0, 1.0);
    for _ in 0..4 {
        bc.update(&batch);
    }
    let dir = std::env::temp_dir().join(format!("wgrl-bc-schedule-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    bc.save(&dir).unwrap();
    let mut back = Bc::new(cfg.clone(), 3, 1, &d.clone().autodiff());
    back.load(&dir).unwrap();
    let lr = |stats: Vec<(&str, Tensor<1>)>| scalar(stats.into_iter().find(|(k, _)| *k == "lr").unwrap().1);
    let (a, b) = (lr(bc.update(&batch)), lr(back.update(&batch)));
    assert!((a - cfg.lr_at(4)).abs() < 1e-9 && a == b, "{a} {b}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The critic warm-up (RaoRFT's N1): the first `critic_warmup_updates` updates train the critic
/// alone, the actor stays as it was; then both train. The count survives a checkpoint.
#[test]
fn critic_warmup_leaves_the_actor_untouched_and_resumes() {
    use wgrl_learn::agent::Agent;
    use wgrl_learn::sac::{Sac, SacConfig};
    let (_turn, d) = device();
    let cfg = SacConfig { hidden: vec![8], batch_size: 4, critic_warmup_updates: 2, ..SacConfig::default() };
    let mut sac = Sac::new(cfg.clone(), 3, 2, 1, &d.clone().autodiff());
    let batch = rows(&d, 4, 0.0, 1.0);
    let obs = batch.obs.clone();
    let acts = |s: &Sac| vec_any(s.act(obs.clone(), true));
    // The target critics, which every critic step moves toward the critic.
    let q = |s: &Sac| vec_any(s.target.q(s.cfg.critic_input(&obs, &batch.priv_obs, batch.action.clone())));
    let (before, q_before) = (acts(&sac), q(&sac));
    for _ in 0..2 {
        let stats = sac.update(&batch);
        assert!(stats.iter().any(|(k, _)| *k == "critic_loss") && !stats.iter().any(|(k, _)| *k == "actor_loss"));
    }
    assert_eq!(acts(&sac), before, "the actor trained in the warm-up");
    assert_ne!(q(&sac), q_before, "the critic did not train in the warm-up");
    let dir = std::env::temp_dir().join(format!("wgrl-critic-warmup-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    sac.save(&dir).unwrap();
    let mut back = Sac::new(cfg, 3, 2, 1, &d.clone().autodiff());
    back.load(&dir).unwrap();
    assert_eq!(back.updates, 2);
    let stats = back.update(&batch);
    assert!(stats.iter().any(|(k, _)| *k == "actor_loss"));
    assert_ne!(acts(&back), before, "the actor did not train after the warm-up");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `train.seeds`: K agents as one batched computation. Two agents of one K = 2 learner, started
/// from the networks of two separate learners and given their minibatches as one agent-major
/// batch, end three updates (critics, targets, actor, α) where the two separate learners end:
/// each agent's update is its run's alone, bit for bit where the float sums allow.
#[test]
fn k_agents_batched_update_as_each_alone() {
    use burn::module::Param;
    use wgrl_learn::agent::{Agent, Trained};
    use wgrl_learn::nets::EnsembleLinear;
    use wgrl_learn::sac::{Sac, SacConfig, Temperature};
    let (_turn, d) = device();
    let d = d.autodiff();
    let cfg = SacConfig { hidden: vec![16, 16], batch_size: 8, ..SacConfig::default() };
    let alone = [Sac::new(cfg.clone(), 3, 2, 1, &d), Sac::new(cfg.clone(), 3, 2, 1, &d)];
    // Every parameter of the two, stacked along the member axis (agent-major).
    let stack = |a: &Mlp, b: &Mlp, grad: bool| {
        let cat = |x: &Param<Tensor<3>>, y: &Param<Tensor<3>>| {
            let t = Tensor::cat(vec![x.val().inner(), y.val().inner()], 0);
            Param::from_tensor(if grad { t.autodiff() } else { t })
        };
        let layers = a.layers.iter().zip(&b.layers);
        Mlp {
            layers: layers
                .map(|(x, y)| EnsembleLinear { weight: cat(&x.weight, &y.weight), bias: cat(&x.bias, &y.bias) })
                .collect(),
            norms: vec![],
        }
    };
    let mut both = Sac::new(SacConfig { seeds: 2, ..cfg.clone() }, 3, 2, 1, &d);
    let actor = GaussianActor { net: stack(&alone[0].actor.net().net, &alone[1].actor.net().net, true) };
    both.actor = Trained::new(actor, cfg.actor_lr);
    both.critic = Trained::new(
        Critic { net: stack(&alone[0].critic.net().net, &alone[1].critic.net().net, true) },
        cfg.critic_lr,
    );
    both.target = Critic { net: stack(&alone[0].target.net, &alone[1].target.net, false) };
    let log_alpha = Tensor::cat(alone.iter().map(|s| s.temperature.net().log_alpha.val().inner()).collect(), 0);
    both.temperature = Trained::new(Temperature { log_alpha: Param::from_tensor(log_alpha.autodiff()) }, cfg.alpha_lr);
    let plain = d.clone().inner();
    let batches = [rows(&plain, 8, 0.5, -1.0), rows(&plain, 8, -0.3, 0.0)];
    let joined = |a: Tensor<2>, b: Tensor<2>| Tensor::cat(vec![a, b], 0);
    let joined1 = |a: Tensor<1>, b: Tensor<1>| Tensor::cat(vec![a, b], 0);
    let [b0, b1] = batches.clone();
    let batch = Batch {
        obs: joined(b0.obs, b1.obs),
        priv_obs: joined(b0.priv_obs, b1.priv_obs),
        action: joined(b0.action, b1.action),
        reward: joined1(b0.reward, b1.reward),
        mask: joined1(b0.mask, b1.mask),
        next_obs: joined(b0.next_obs, b1.next_obs),
        next_priv_obs: joined(b0.next_priv_obs, b1.next_priv_obs),
        mc_return: joined1(b0.mc_return, b1.mc_return),
        demo: joined1(b0.demo, b1.demo),
    };
    // Each update from one seed: the batched learner draws agent 0's numbers, then agent 1's;
    // agent 1 alone skips agent 0's 16 (8 rows of a' noise, 8 of the actor's).
    let mut alone = alone;
    for step in 0..3 {
        d.seed(100 + step);
        both.update(&batch);
        for (k, (agent, b)) in alone.iter_mut().zip(&batches).enumerate() {
            d.seed(100 + step);
            let _skipped = Tensor::<1>::random([16 * k], burn::tensor::Distribution::Normal(0.0, 1.0), &plain);
            agent.update(b);
        }
    }
    let params = |m: &Mlp, members: std::ops::Range<usize>| -> Vec<f32> {
        m.layers
            .iter()
            .flat_map(|l| {
                let pick = |p: &Param<Tensor<3>>| vec_any(p.val().inner().narrow(0, members.start, members.len()));
                [pick(&l.weight), pick(&l.bias)].concat()
            })
            .collect()
    };
    for (k, agent) in alone.iter().enumerate() {
        let pairs = [
            ("actor", params(&both.actor.net().net, k..k + 1), params(&agent.actor.net().net, 0..1)),
            ("critics", params(&both.critic.net().net, 2 * k..2 * k + 2), params(&agent.critic.net().net, 0..2)),
            ("targets", params(&both.target.net, 2 * k..2 * k + 2), params(&agent.target.net, 0..2)),
            ("alpha", vec![vec1(both.temperature.net().alpha())[k]], vec1(agent.temperature.net().alpha())),
        ];
        for (what, batched, own) in pairs {
            assert_eq!(batched, own, "agent {k}'s {what} moved apart from its run alone");
        }
    }
    // The two agents did learn different things (their data differ).
    assert!(max_rel_diff(&params(&both.actor.net().net, 0..1), &params(&both.actor.net().net, 1..2)) > 1e-2);
}
