//! The generative action models against closed forms and known distributions: the diffusion
//! policy's noise schedules and forward process q(x_k | x_0), a denoiser and a flow that must
//! recover both modes of a two-mode action distribution, DDIM's determinism, the copilot's two
//! ends (k_sw = 0 keeps the operator's action, k_sw = K forgets it) with the trade-off in
//! between, and QC's best of N (the critic's argmax over the proposals).

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use wgrl_learn::agent::Agent;
use wgrl_learn::diffusion::{Diffusion, DiffusionConfig, NoiseSchedule, Sampler, Schedule};
use wgrl_learn::qc::{Qc, QcConfig};
use wgrl_learn::replay::Batch;

/// burn's CPU generator is process-wide: one test at a time, each on a freshly seeded device.
static TURNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn device(seed: u64) -> (std::sync::MutexGuard<'static, ()>, Device) {
    let turn = TURNS.lock().unwrap_or_else(|e| e.into_inner());
    let d = Device::flex();
    d.seed(seed);
    (turn, d)
}

fn host(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

fn mean_var(v: &[f32]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    (m, v.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / n)
}

#[test]
fn the_cosine_schedule_is_the_squared_cosine_and_the_linear_one_spans_ddpms_range() {
    let s = NoiseSchedule::new(Schedule::Cosine, 100);
    let f = |t: f64| ((t / 100.0 + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
    // Below the cap, ᾱ_k is exactly f(k)/f(0): the β's product telescopes.
    for k in [1, 10, 50, 90] {
        assert!((s.alpha_bar[k] - f(k as f64) / f(0.0)).abs() < 1e-12, "k = {k}");
    }
    assert_eq!((s.alpha_bar[0], s.beta[0], s.steps()), (1.0, 0.0, 100));
    assert!((s.beta[100] - 0.999).abs() < 1e-12, "the last β is capped");
    assert!(s.alpha_bar[100] < 1e-6, "x_K is almost pure noise: ᾱ_K = {}", s.alpha_bar[100]);
    let l = NoiseSchedule::new(Schedule::Linear, 100);
    assert!((l.beta[1] - 1e-3).abs() < 1e-12 && (l.beta[100] - 0.2).abs() < 1e-12);
    let prod: f64 = l.beta[1..].iter().map(|b| 1.0 - b).product();
    assert!((l.alpha_bar[100] - prod).abs() < 1e-15);
    // DDPM's posterior variance β̃_k = (1 − ᾱ_{k−1})/(1 − ᾱ_k)·β_k; β̃_1 = 0.
    assert_eq!(s.posterior_std(1), 0.0);
    let want = ((1.0 - s.alpha_bar[49]) / (1.0 - s.alpha_bar[50]) * s.beta[50]).sqrt();
    assert!((s.posterior_std(50) - want).abs() < 1e-15);
}

#[test]
fn the_forward_process_matches_its_closed_form() {
    let (_turn, d) = device(3);
    let cfg = DiffusionConfig { hidden: vec![8], ..DiffusionConfig::default() };
    let policy = Diffusion::new(cfg, 1, 1, &d.clone().autodiff());
    let n = 40_000;
    let x0 = Tensor::<2>::full([n, 1], 0.7, &d);
    for k in [1, 20, 60, 100] {
        let ab = policy.schedule.alpha_bar[k];
        // The closed form's one draw, and the chain of k one-step transitions
        // x_j = √α_j·x_{j−1} + √β_j·ε, which it must equal in distribution.
        let (m, v) = mean_var(&host(policy.forward_diffuse(x0.clone(), k)));
        let mut x = x0.clone();
        for j in 1..=k {
            let b = policy.schedule.beta[j];
            x = x.mul_scalar((1.0 - b).sqrt())
                + Tensor::random([n, 1], Distribution::Normal(0.0, 1.0), &d).mul_scalar(b.sqrt());
        }
        let (mc, vc) = mean_var(&host(x));
        for (what, m, v) in [("closed form", m, v), ("chain", mc, vc)] {
            assert!((m - 0.7 * ab.sqrt()).abs() < 0.02, "k = {k}, {what}: mean {m}, want {}", 0.7 * ab.sqrt());
            assert!((v - (1.0 - ab)).abs() < 0.03, "k = {k}, {what}: variance {v}, want {}", 1.0 - ab);
        }
    }
}

/// A diffusion policy trained on actions ±0.6 (half each, tiny spread) at one observation.
fn two_mode_policy(d: &Device, sampler: Sampler) -> Diffusion {
    let cfg = DiffusionConfig {
        hidden: vec![64, 64],
        steps: 50,
        lr: 1e-3,
        batch_size: 256,
        sampler,
        ..DiffusionConfig::default()
    };
    let ad = d.clone().autodiff();
    let mut policy = Diffusion::new(cfg, 1, 1, &ad);
    for _ in 0..4000 {
        policy.update(&two_mode_batch(d, 256));
    }
    policy
}

/// Shares of samples near −0.6, near +0.6, and between the modes (|a| < 0.3).
fn modes(a: &[f32]) -> (f64, f64, f64) {
    let share = |f: &dyn Fn(f32) -> bool| a.iter().filter(|&&x| f(x)).count() as f64 / a.len() as f64;
    (share(&|x| (x + 0.6).abs() < 0.15), share(&|x| (x - 0.6).abs() < 0.15), share(&|x| x.abs() < 0.3))
}

#[test]
fn ddpm_and_ddim_sampling_recover_both_modes_of_a_two_mode_distribution() {
    for sampler in [Sampler::Ddpm, Sampler::Ddim] {
        let (_turn, d) = device(11);
        let policy = two_mode_policy(&d, sampler);
        let obs = Tensor::<2>::zeros([2000, 1], &d);
        let (low, high, between) = modes(&host(policy.act(obs.clone(), false)));
        eprintln!("{sampler:?}: {low:.3} near -0.6, {high:.3} near +0.6, {between:.3} between");
        assert!(low > 0.35 && high > 0.35, "{sampler:?} lost a mode: {low:.3} / {high:.3}");
        assert!(between < 0.05, "{sampler:?} put {between:.3} of its samples between the modes");
        // Deterministic actions repeat exactly.
        let (a, b) = (host(policy.act(obs.clone(), true)), host(policy.act(obs, true)));
        assert_eq!(a, b);
    }
}

#[test]
fn the_copilot_keeps_the_operator_at_k_sw_zero_forgets_it_at_k_and_trades_off_between() {
    let (_turn, d) = device(5);
    let policy = two_mode_policy(&d, Sampler::Ddpm);
    let n = 2000;
    let obs = Tensor::<2>::zeros([n, 1], &d);
    let operator = Tensor::<2>::random([n, 1], Distribution::Uniform(-0.2, 0.2), &d);
    let op = host(operator.clone());
    assert_eq!(host(policy.copilot(obs.clone(), operator.clone(), 0).unwrap()), op);
    // At k_sw = K, two operators far apart give (with the same draws) the same actions.
    d.seed(9);
    let a = host(policy.copilot(obs.clone(), Tensor::full([n, 1], -1.0, &d), policy.steps()).unwrap());
    d.seed(9);
    let b = host(policy.copilot(obs.clone(), Tensor::full([n, 1], 1.0, &d), policy.steps()).unwrap());
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(worst < 0.02, "at k_sw = K the operator still moved an action by {worst}");
    // In between: the shared action leaves the operator's further as k_sw grows, toward a mode.
    let mut last = 0.0;
    for k_sw in [2, 15, 50] {
        let shared = host(policy.copilot(obs.clone(), operator.clone(), k_sw).unwrap());
        let departure = shared.iter().zip(&op).map(|(s, o)| ((s - o) as f64).powi(2)).sum::<f64>() / n as f64;
        let (low, high, _) = modes(&shared);
        eprintln!("k_sw {k_sw}: mean ‖a_h − a_s‖² {departure:.4}, in a mode {:.3}", low + high);
        assert!(departure > last, "k_sw {k_sw}: departure {departure} did not grow past {last}");
        last = departure;
        if k_sw == 50 {
            assert!(low + high > 0.9, "k_sw = K should land in the modes: {:.3}", low + high);
        }
    }
    assert!(policy.copilot(obs, operator, 51).is_err());
}

#[test]
fn bad_configs_name_the_key() {
    let spec = wgrl_envs::spec("pendulum").unwrap();
    let bad = |v: serde_json::Value| {
        wgrl_learn::algo::resolve_config(wgrl_learn::algo::Algo::Diffusion, spec, v).err().unwrap().to_string()
    };
    assert!(bad(serde_json::json!({"sample_steps": 101})).contains("diffusion.sample_steps"));
    assert!(bad(serde_json::json!({"time_embedding": 7})).contains("diffusion.time_embedding"));
    assert!(bad(serde_json::json!({"schedule": "sigmoid"})).contains("diffusion.schedule"));
    assert!(bad(serde_json::json!({"ema_decay": 1.0})).contains("diffusion.ema_decay"));
}

/// Two-mode data (±0.6 at one observation) as a batch of `n` rows.
fn two_mode_batch(d: &Device, n: usize) -> Batch {
    let sign = Tensor::<2>::random([n, 1], Distribution::Bernoulli(0.5), d).mul_scalar(2.0).sub_scalar(1.0);
    let spread = Tensor::<2>::random([n, 1], Distribution::Normal(0.0, 0.02), d);
    let mut b = Batch::random(n, (1, 1, 1), d);
    b.obs = Tensor::zeros([n, 1], d);
    b.action = sign.mul_scalar(0.6) + spread;
    b.next_obs = Tensor::zeros([n, 1], d);
    b
}

#[test]
fn the_flow_policy_recovers_both_modes_and_best_of_n_picks_the_critics_argmax() {
    let (_turn, d) = device(13);
    let cfg = QcConfig { hidden: vec![64, 64], actor_lr: 1e-3, samples: 8, flow_steps: 10, ..QcConfig::default() };
    let mut qc = Qc::new(cfg, 1, 1, &d.clone().autodiff());
    for _ in 0..3000 {
        qc.update(&two_mode_batch(&d, 256));
    }
    // The flow's own samples (the proposals) cover both modes.
    let obs = Tensor::<2>::zeros([250, 1], &d);
    let (low, high, between) = modes(&host(qc.propose(&obs, false)));
    eprintln!("flow: {low:.3} near -0.6, {high:.3} near +0.6, {between:.3} between");
    assert!(low > 0.35 && high > 0.35 && between < 0.05, "{low:.3} / {high:.3} / {between:.3}");
    // Best of N: each observation's chosen candidate is the argmax of the aggregated critic.
    let obs = Tensor::<2>::random([5, 1], Distribution::Normal(0.0, 1.0), &d);
    let candidates = Tensor::<2>::random([5 * 8, 1], Distribution::Uniform(-1.0, 1.0), &d);
    let critic = qc.critic.net().valid();
    let (chosen, value) = qc.best_of(&critic, &obs, candidates.clone());
    let rep: Vec<f32> = host(obs.clone()).iter().flat_map(|&o| [o; 8]).collect();
    let input =
        Tensor::cat(vec![Tensor::from_data(burn::tensor::TensorData::new(rep, [40, 1]), &d), candidates.clone()], 1);
    let q = host(critic.q(input).min_dim(0));
    let (cand, chosen, value) = (host(candidates), host(chosen), value.into_data().try_into_vec::<f32>().unwrap());
    for b in 0..5 {
        let row = &q[b * 8..(b + 1) * 8];
        let j = (0..8).max_by(|&i, &k| row[i].total_cmp(&row[k])).unwrap();
        assert_eq!(chosen[b], cand[b * 8 + j], "state {b}");
        assert!((value[b] - row[j]).abs() < 1e-6, "state {b}");
    }
    // Deterministic actions come from fixed starts: repeatable.
    let obs = Tensor::<2>::zeros([4, 1], &d);
    assert_eq!(host(qc.act(obs.clone(), true)), host(qc.act(obs, true)));
}
