//! The batched env contract of docs/design.md, checked for every env on both backends:
//! CPU-vs-GPU one-step parity, same-step autoreset conformance, next-step autoreset and masked
//! resets, determinism, bad input.

use wgrl_engine::rng::Draws;
use wgrl_engine::testing::{backends, max_abs_diff, TestRng};
use wgrl_engine::{Autoreset, Backend, BatchEnv, Env, Error, Outputs, Policy, VecEnv};

/// Random actions over 1.5x the declared bounds (so clipping is exercised).
fn random_actions<E: Env>(env: &E, n: usize, rng: &mut TestRng) -> Vec<f32> {
    let bounds = env.spec().actions;
    (0..n * bounds.len())
        .map(|k| {
            let b = &bounds[k % bounds.len()];
            (b.low + b.high) / 2.0 + 0.75 * (b.high - b.low) * (rng.next_f32() * 2.0 - 1.0)
        })
        .collect()
}

/// States reached by running the env with random actions (valid, varied, mid-episode).
fn visited_states<E: Env + Clone>(env: &E, n: usize, steps: u32, seed: u32) -> Vec<E::State> {
    let mut v = VecEnv::new(env.clone(), n, seed, Backend::Cpu).unwrap();
    v.step_policy(Policy::Random, steps).unwrap();
    v.get_state().unwrap()
}

/// One step from the same states and actions on CPU and GPU agrees within `tol`.
pub fn parity<E: Env + Clone>(env: E, states: Vec<E::State>, tol: f32) {
    let Some(gpu) = wgrl_engine::testing::gpu(&format!("{} cpu-gpu parity", env.spec().name)) else {
        return;
    };
    let n = states.len();
    assert!(n >= 10_000);
    let actions = random_actions(&env, n, &mut TestRng(0x1234_5678));
    let mut outs = Vec::new();
    for backend in [Backend::Cpu, gpu] {
        let mut v = VecEnv::new(env.clone(), n, 11, backend).unwrap();
        v.set_state(&states).unwrap();
        let before = v.outputs().unwrap().clone();
        v.step(&actions).unwrap();
        outs.push((before, v.outputs().unwrap().clone(), v.state_words().unwrap()));
    }
    let ((b0, c, cs), (b1, g, gs)) = (&outs[0], &outs[1]);
    let name = env.spec().name;
    assert!(max_abs_diff(&b0.obs, &b1.obs) <= tol, "{name}: set_state obs differ");
    let report = [
        ("obs", max_abs_diff(&c.obs, &g.obs)),
        ("priv_obs", max_abs_diff(&c.priv_obs, &g.priv_obs)),
        ("reward", max_abs_diff(&c.reward, &g.reward)),
    ];
    println!("{name}: cpu-gpu parity over {n} states: {report:?}");
    for (what, err) in report {
        assert!(err <= tol, "{name}: {what} differs by {err} > {tol}");
    }
    let flag_mismatch = (0..n).filter(|&i| c.flags[i] != g.flags[i]).count();
    assert!(flag_mismatch <= n / 1000, "{name}: flags differ in {flag_mismatch} of {n} envs");
    let sf: Vec<f32> = bytemuck::cast_slice(cs).to_vec();
    let gf: Vec<f32> = bytemuck::cast_slice(gs).to_vec();
    let state_err = sf
        .iter()
        .zip(&gf)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(state_err <= tol, "{name}: state differs by {state_err}");
}

/// The counter RNG gives both backends the same episodes: the initial states of a reset agree,
/// and so do short rollouts under the runtime's random policy (its actions come from the RNG too).
/// `knife_edges` is the share of envs allowed to differ (rejection sampling decided differently
/// at a float tie).
pub fn same_episodes<E: Env + Clone>(env: E, n: usize, steps: u32, tol: f32, knife_edges: f64) {
    let name = env.spec().name;
    let Some(gpu) = wgrl_engine::testing::gpu(&format!("{name} same episodes on both backends")) else { return };
    let mut c = VecEnv::new(env.clone(), n, 9, Backend::Cpu).unwrap();
    let mut g = VecEnv::new(env.clone(), n, 9, gpu).unwrap();
    let w = env.spec().state_words();
    let differ = |a: &[u32], b: &[u32]| {
        (0..n)
            .filter(|&i| {
                a[i * w..(i + 1) * w].iter().zip(&b[i * w..(i + 1) * w]).any(|(x, y)| {
                    let (fx, fy) = (f32::from_bits(*x), f32::from_bits(*y));
                    x != y && ((fx - fy).is_nan() || (fx - fy).abs() > tol * fx.abs().max(1.0))
                })
            })
            .count()
    };
    let resets = differ(&c.state_words().unwrap(), &g.state_words().unwrap());
    c.step_policy(Policy::Random, steps).unwrap();
    g.step_policy(Policy::Random, steps).unwrap();
    // The actions the runtime's policy chose are reported, and are the same on both backends.
    let (ca, ga) = (c.outputs().unwrap().actions.clone(), g.outputs().unwrap().actions.clone());
    assert!(wgrl_engine::testing::max_abs_diff(&ca, &ga) <= 1e-6, "{name}: random policy actions differ");
    let bounds = env.spec().actions;
    assert!(ca
        .iter()
        .enumerate()
        .all(|(k, a)| (bounds[k % bounds.len()].low..=bounds[k % bounds.len()].high).contains(a)));
    let rollouts = differ(&c.state_words().unwrap(), &g.state_words().unwrap());
    println!("{name}: of {n} envs, {resets} initial states and {rollouts} states after {steps} random steps differ");
    let allowed = (knife_edges * n as f64).ceil() as usize;
    assert!(resets <= allowed && rollouts <= allowed, "{name}: backends disagree ({resets}, {rollouts} > {allowed})");
}

/// Same-step autoreset: final_obs is the true terminal observation (what a fresh env stepping
/// the same state and action observes), obs after the end is the fresh reset of the next
/// episode index, flags follow the rules, resets re-randomize, returns are reward sums.
pub fn autoreset<E: Env + Clone>(env: E, n: usize, steps: usize) {
    let spec = env.spec().clone();
    let (od, limit) = (spec.obs_dim(), spec.max_episode_steps);
    for backend in backends(&format!("{} autoreset", spec.name)) {
        let mut v = VecEnv::new(env.clone(), n, 5, backend).unwrap();
        let mut rng = TestRng(99);
        let mut sums = vec![0.0f64; n];
        let mut lens = vec![0u32; n];
        let mut index = vec![0u32; n];
        // First observations of env 0's episodes.
        let mut starts = vec![v.outputs().unwrap().obs[..od].to_vec()];
        let mut finished = 0;
        for _ in 0..steps {
            let states = v.get_state().unwrap();
            let actions = random_actions(&env, n, &mut rng);
            v.step(&actions).unwrap();
            let out = v.outputs().unwrap().clone();
            for i in 0..n {
                sums[i] += out.reward[i] as f64;
                lens[i] += 1;
                let e = out.episodes[i];
                assert!(!(out.terminated(i) && out.truncated(i)), "env {i}: both terminated and truncated");
                if lens[i] == limit {
                    assert!(out.terminated(i) || out.truncated(i), "env {i}: no end at the time limit");
                } else {
                    assert!(!out.truncated(i), "env {i}: truncated at length {}", lens[i]);
                }
                if !out.done(i) {
                    assert_eq!(e.length, lens[i]);
                    continue;
                }
                finished += 1;
                // The terminal observation, by a fresh single env stepping the same state.
                let mut one = VecEnv::new(env.clone(), 1, 5, Backend::Cpu).unwrap();
                one.set_state(&states[i..i + 1]).unwrap();
                one.step(&actions[i * spec.action_dim()..(i + 1) * spec.action_dim()]).unwrap();
                // A terminated step resets `one` too: its terminal obs is then in final_obs.
                let o = one.outputs().unwrap();
                let want = if o.done(0) { o.final_obs.clone() } else { o.obs.clone() };
                let got = &out.final_obs[i * od..(i + 1) * od];
                // The GPU backend rounds differently (within the parity tolerance).
                let far = got.iter().zip(&want).any(|(g, w)| (g - w).abs() > 1e-4 * w.abs().max(1.0));
                assert!(!far, "env {i}: final_obs {got:?} is not the terminal obs {want:?}");
                // And the terminal privileged observation, likewise.
                let pd = spec.priv_dim();
                let want = if o.done(0) { o.final_priv_obs.clone() } else { o.priv_obs.clone() };
                let got = &out.final_priv_obs[i * pd..(i + 1) * pd];
                let far = got.iter().zip(&want).any(|(g, w)| (g - w).abs() > 1e-4 * w.abs().max(1.0));
                assert!(!far, "env {i}: final_priv_obs {got:?} is not the terminal one {want:?}");
                // obs is already the first observation of the next episode.
                index[i] += 1;
                assert_eq!(e.index, index[i], "env {i}: episode index");
                let s = env.reset(&mut Draws::reset(5, i as u32, e.index));
                let (mut o, mut p) = (vec![0.0; od], vec![0.0; spec.priv_dim()]);
                env.observe(&s, &mut o, &mut p);
                assert!(
                    max_abs_diff(&out.obs[i * od..(i + 1) * od], &o) <= 1e-5,
                    "env {i}: obs after the end is not the reset"
                );
                assert_eq!(e.length, 0);
                assert_eq!(e.final_length, lens[i]);
                let tol = 1e-4 * sums[i].abs().max(1.0);
                assert!(
                    (e.final_return as f64 - sums[i]).abs() <= tol,
                    "env {i}: return {} != sum {}",
                    e.final_return,
                    sums[i]
                );
                if i == 0 {
                    starts.push(o);
                }
                sums[i] = 0.0;
                lens[i] = 0;
            }
        }
        assert!(finished >= n, "{}: only {finished} episodes finished", spec.name);
        assert!(
            starts.len() >= 2 && starts.windows(2).all(|w| w[0] != w[1]),
            "{}: resets do not re-randomize",
            spec.name
        );
    }
}

/// Gymnasium's next-step autoreset gives the same transitions as same-step, bit for bit, once
/// its held steps are set aside: at an end `obs` is the terminal observation (`final_obs` too),
/// and the step after it ignores the action and shows the next episode's first observation
/// (what same-step showed at the end) with reward 0, no flags and the counters unchanged.
pub fn next_step<E: Env + Clone>(env: E, n: usize) {
    let spec = env.spec();
    let (od, steps) = (spec.obs_dim(), spec.max_episode_steps as usize + 2);
    let row = |v: &[f32], i: usize, d: usize| v[i * d..(i + 1) * d].to_vec();
    for backend in backends(&format!("{} next-step autoreset", spec.name)) {
        let at = format!("{} on {}", spec.name, backend.name());
        let mut same = VecEnv::new(env.clone(), n, 4, backend).unwrap();
        let mut next = VecEnv::new(env.clone(), n, 4, backend).unwrap();
        next.set_autoreset(Autoreset::NextStep);
        assert_eq!(next.autoreset(), Autoreset::NextStep);
        let mut a = vec![Outputs::default(); steps];
        // Every held step delays the next-step batch by one.
        let mut b = vec![Outputs::default(); 2 * steps];
        same.step_policy_history(Policy::Random, &mut a).unwrap();
        next.step_policy_history(Policy::Random, &mut b).unwrap();
        let (mut ends, mut holds) = (0, 0);
        for i in 0..n {
            let mut t = 0;
            for (j, o) in b.iter().enumerate() {
                if t == steps {
                    break;
                }
                let held = j > 0 && b[j - 1].done(i);
                if held {
                    holds += 1;
                    assert_eq!(row(&o.obs, i, od), row(&a[t - 1].obs, i, od), "{at}: env {i} held step {j}: obs");
                    assert_eq!((o.reward[i], o.flags[i]), (0.0, 0), "{at}: env {i} held step {j}: reward, flags");
                    assert_eq!(o.episodes[i], a[t - 1].episodes[i], "{at}: env {i} held step {j}: counters");
                    continue;
                }
                let want = &a[t];
                assert_eq!((o.reward[i], o.flags[i]), (want.reward[i], want.flags[i]), "{at}: env {i} step {j}");
                assert_eq!(o.episodes[i], want.episodes[i], "{at}: env {i} step {j}: counters");
                assert_eq!(row(&o.actions, i, spec.action_dim()), row(&want.actions, i, spec.action_dim()));
                let shown = if want.done(i) { &want.final_obs } else { &want.obs };
                assert_eq!(row(&o.obs, i, od), row(shown, i, od), "{at}: env {i} step {j}: obs");
                if want.done(i) {
                    ends += 1;
                    assert_eq!(row(&o.final_obs, i, od), row(&want.final_obs, i, od), "{at}: env {i}");
                    let pd = spec.priv_dim();
                    assert_eq!(row(&o.priv_obs, i, pd), row(&want.final_priv_obs, i, pd), "{at}: env {i}");
                }
                t += 1;
            }
            assert_eq!(t, steps, "{at}: env {i} did not cover the same-step run");
        }
        assert!(ends >= n && holds >= n, "{at}: {ends} ends, {holds} held steps");
    }
}

/// `reset_envs` starts a fresh episode in the masked envs only: a running episode is abandoned
/// for the next index, an env at its start keeps it, a repeat changes nothing, a mask of the
/// wrong length is refused; `reset_seed` gives a new batch's states under that seed.
pub fn masked_reset<E: Env + Clone>(env: E) {
    let spec = env.spec();
    let (n, od) = (16, spec.obs_dim());
    for backend in backends(&format!("{} masked reset", spec.name)) {
        let at = format!("{} on {}", spec.name, backend.name());
        let mut v = VecEnv::new(env.clone(), n, 6, backend).unwrap();
        let (initial, initial_obs) = (v.state_words().unwrap(), v.outputs().unwrap().obs.clone());
        v.step_policy(Policy::Random, 3).unwrap();
        // Env 1 at an episode's start, as after an end.
        v.reset_envs(&(0..n).map(|i| i == 1).collect::<Vec<_>>()).unwrap();
        let before = v.outputs().unwrap().clone();
        let states = v.state_words().unwrap();
        let mask: Vec<bool> = (0..n).map(|i| i % 3 == 1).collect();
        v.reset_envs(&mask).unwrap();
        let after = v.outputs().unwrap().clone();
        let words = spec.state_words();
        let new_states = v.state_words().unwrap();
        for i in 0..n {
            let (e0, e1) = (before.episodes[i], after.episodes[i]);
            let state = |w: &[u32]| w[i * words..(i + 1) * words].to_vec();
            if !mask[i] {
                assert_eq!(state(&new_states), state(&states), "{at}: unmasked env {i} changed");
                assert_eq!(after.obs[i * od..(i + 1) * od], before.obs[i * od..(i + 1) * od], "{at}: env {i}");
                assert_eq!((e1, after.reward[i], after.flags[i]), (e0, before.reward[i], before.flags[i]));
                continue;
            }
            assert_eq!((after.reward[i], after.flags[i], e1.length, e1.ret), (0.0, 0, 0, 0.0), "{at}: env {i}");
            assert_eq!(
                (e1.final_length, e1.final_return, e1.successes),
                (e0.final_length, e0.final_return, e0.successes)
            );
            if e0.length == 0 {
                assert_eq!(e1.index, e0.index, "{at}: env {i} at its start was restarted");
                assert_eq!(state(&new_states), state(&states), "{at}: env {i} at its start changed");
            } else {
                assert_eq!(e1.index, e0.index + 1, "{at}: env {i}: episode index");
            }
            let s = env.reset(&mut Draws::reset(6, i as u32, e1.index));
            let (mut o, mut p) = (vec![0.0; od], vec![0.0; spec.priv_dim()]);
            env.observe(&s, &mut o, &mut p);
            assert!(max_abs_diff(&after.obs[i * od..(i + 1) * od], &o) <= 1e-5, "{at}: env {i}: not the reset obs");
        }
        assert!(before.episodes[1].length == 0 && before.episodes[4].length > 0, "{at}: both cases covered");
        v.reset_envs(&mask).unwrap();
        assert_eq!(v.state_words().unwrap(), new_states, "{at}: a repeated reset changed states");
        let e = v.reset_envs(&[true; 3]).unwrap_err();
        assert!(e.to_string().contains("reset_mask") && e.to_string().contains("3 entries for 16"), "{e}");
        v.reset_seed(9);
        assert_eq!(v.seed(), 9);
        let reseeded = v.state_words().unwrap();
        assert!(reseeded != initial, "{at}: seed 9 drew the states of seed 6");
        v.reset_seed(6);
        assert_eq!(v.state_words().unwrap(), initial, "{at}: reset_seed(6) is not a new batch under seed 6");
        assert_eq!(v.outputs().unwrap().obs, initial_obs, "{at}: reset_seed(6) obs");
    }
}

/// Same backend, seed and actions give bit-identical outputs; another seed differs.
pub fn determinism<E: Env + Clone>(env: E, n: usize, steps: u32) {
    for backend in backends(&format!("{} determinism", env.spec().name)) {
        let run = |seed: u32| {
            let mut v = VecEnv::new(env.clone(), n, seed, backend).unwrap();
            let mut bits = Vec::new();
            for _ in 0..steps {
                v.step_policy(Policy::Random, 1).unwrap();
                let o = v.outputs().unwrap();
                bits.extend(o.obs.iter().chain(&o.reward).chain(&o.priv_obs).map(|x| x.to_bits()));
                bits.extend(&o.flags);
            }
            bits.extend(v.state_words().unwrap());
            bits
        };
        let a = run(1);
        assert!(a == run(1), "{} on {}: same seed, different bits", env.spec().name, backend.name());
        assert!(a != run(2), "{} on {}: different seeds, same bits", env.spec().name, backend.name());
    }
}

/// Wrong length and NaN/Inf are errors before anything steps; out-of-range actions are clipped.
/// `step_policy_history` keeps, for every step of its block, exactly what `outputs()` gives
/// after stepping one at a time, episode ends included, on each backend.
#[test]
fn a_block_of_steps_keeps_every_steps_outputs() {
    for backend in backends("step_policy_history") {
        let (n, block) = (32, 40);
        // The noisy expert reaches its goals within the blocks (terminations and resets).
        let policy = Policy::Expert { noise: 0.3 };
        let mut batched = wgrl_envs::make("nav", n, 3, backend).unwrap();
        let mut single = wgrl_envs::make("nav", n, 3, backend).unwrap();
        let mut history = vec![wgrl_engine::Outputs::default(); block];
        let mut ends = 0;
        for _ in 0..5 {
            batched.step_policy_history(policy, &mut history).unwrap();
            for (j, h) in history.iter().enumerate() {
                single.step_policy(policy, 1).unwrap();
                let o = single.outputs().unwrap();
                let at = format!("{} step {j}", backend.name());
                assert_eq!(h.obs, o.obs, "{at}: obs");
                assert_eq!(h.priv_obs, o.priv_obs, "{at}: priv_obs");
                assert_eq!(h.actions, o.actions, "{at}: actions");
                assert_eq!(h.reward, o.reward, "{at}: reward");
                assert_eq!(h.flags, o.flags, "{at}: flags");
                assert_eq!(h.episodes, o.episodes, "{at}: episodes");
                for i in (0..n).filter(|&i| o.done(i)) {
                    let od = batched.spec().obs_dim();
                    assert_eq!(h.final_obs[i * od..(i + 1) * od], o.final_obs[i * od..(i + 1) * od], "{at}");
                    ends += 1;
                }
            }
        }
        assert!(ends > 0, "{}: the blocks cover episode ends", backend.name());
        // The batched env's own outputs are those of its last step.
        assert_eq!(batched.outputs().unwrap().obs, history[block - 1].obs);
    }
}

pub fn bad_input<E: Env + Clone>(env: E) {
    let spec = env.spec().clone();
    let ad = spec.action_dim();
    for backend in backends(&format!("{} bad input", spec.name)) {
        let n = 8;
        let mut v = VecEnv::new(env.clone(), n, 3, backend).unwrap();
        let before = v.state_words().unwrap();
        match v.step(&vec![0.0; n * ad + 1]) {
            Err(Error::ActionLength { got, expected, .. }) => {
                assert_eq!((got, expected), (n * ad + 1, n * ad))
            }
            other => panic!("wrong length accepted: {other:?}"),
        }
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut a = vec![0.0; n * ad];
            a[5 * ad + ad - 1] = bad;
            let e = v.step(&a).unwrap_err();
            assert!(matches!(e, Error::NonFiniteAction { env: 5, .. }), "{e:?}");
            assert!(e.to_string().contains("env 5"), "{e}");
        }
        // NaN payloads (quiet, negative, signalling) are NaN too.
        for bits in [0x7fc0_0001u32, 0xffc1_2345, 0x7f80_0001] {
            let mut a = vec![0.0; n * ad];
            a[2 * ad] = f32::from_bits(bits);
            assert!(matches!(v.step(&a), Err(Error::NonFiniteAction { env: 2, .. })), "NaN {bits:#x} accepted");
        }
        assert_eq!(v.state_words().unwrap(), before, "a refused step changed the state");
        // Every finite class steps (clipped where beyond the bounds) to finite outputs:
        // subnormals, ±0, the smallest normal, ±f32::MAX.
        let mut u = VecEnv::new(env.clone(), n, 3, backend).unwrap();
        for x in [f32::from_bits(1), -f32::from_bits(0x7f_ffff), 0.0, -0.0, f32::MIN_POSITIVE, f32::MAX, f32::MIN] {
            u.step(&vec![x; n * ad]).unwrap();
            let out = u.outputs().unwrap();
            let finite = out.obs.iter().chain(&out.priv_obs).chain(&out.reward).all(|y| y.is_finite());
            assert!(finite, "{}: action {x:e} gave a non-finite output", spec.name);
        }
        // Out of range = clipped to the bounds.
        let (lo, hi): (Vec<f32>, Vec<f32>) = spec.actions.iter().map(|b| (b.low, b.high)).unzip();
        let far: Vec<f32> = (0..n)
            .flat_map(|i| {
                if i % 2 == 0 {
                    lo.iter().map(|x| x - 100.0).collect::<Vec<_>>()
                } else {
                    hi.iter().map(|x| x + 100.0).collect()
                }
            })
            .collect();
        let edge: Vec<f32> = (0..n).flat_map(|i| if i % 2 == 0 { lo.clone() } else { hi.clone() }).collect();
        let mut w = VecEnv::new(env.clone(), n, 3, backend).unwrap();
        v.step(&far).unwrap();
        w.step(&edge).unwrap();
        assert_eq!(v.state_words().unwrap(), w.state_words().unwrap(), "out-of-range actions are not clipped");
    }
}

/// The checks every registered env gets by itself, with the same sizes for all.
struct Deterministic;
impl wgrl_envs::EnvVisitor for Deterministic {
    type Output = ();
    fn visit<E: Env + Clone>(self, env: E) {
        determinism(env, 64, 200);
    }
}

struct Resets;
impl wgrl_envs::EnvVisitor for Resets {
    type Output = ();
    fn visit<E: Env + Clone>(self, env: E) {
        next_step(env.clone(), 8);
        masked_reset(env);
    }
}

#[test]
fn every_env_autoresets_next_step_and_resets_masked_envs() {
    for name in wgrl_envs::NAMES {
        wgrl_envs::visit(name, Resets).unwrap();
    }
}

struct BadInput;
impl wgrl_envs::EnvVisitor for BadInput {
    type Output = ();
    fn visit<E: Env + Clone>(self, env: E) {
        bad_input(env);
    }
}

#[test]
fn every_env_is_deterministic() {
    for name in wgrl_envs::NAMES {
        wgrl_envs::visit(name, Deterministic).unwrap();
    }
}

#[test]
fn every_env_refuses_or_clips_bad_input() {
    for name in wgrl_envs::NAMES {
        wgrl_envs::visit(name, BadInput).unwrap();
    }
}

mod pendulum {
    use super::*;
    use wgrl_envs::pendulum::{Pendulum, State};

    #[test]
    fn cpu_gpu_parity() {
        // Random states well outside the usual range, including the speed clip.
        let mut r = TestRng(7);
        let states: Vec<State> =
            (0..20_000).map(|_| State { theta: r.uniform(-12.0, 12.0), theta_dot: r.uniform(-8.0, 8.0) }).collect();
        parity(Pendulum::default(), states, 2e-5);
    }

    #[test]
    fn same_episodes_on_both_backends() {
        same_episodes(Pendulum::default(), 4096, 30, 1e-5, 0.0);
    }

    #[test]
    fn autoreset_conformance() {
        autoreset(Pendulum::default(), 16, 450);
    }
}

mod nav {
    use super::*;
    use wgrl_envs::Nav;

    #[test]
    fn cpu_gpu_parity() {
        // States visited by random driving: mid-episode, near obstacles, after collisions.
        let states = visited_states(&Nav::default(), 10_240, 57, 21);
        parity(Nav::default(), states, 1e-4);
    }

    #[test]
    fn same_episodes_on_both_backends() {
        same_episodes(Nav::default(), 4096, 30, 1e-4, 0.002);
    }

    #[test]
    fn autoreset_conformance() {
        autoreset(Nav::default(), 16, 650);
    }

    /// Deployed at a site: the supervisor's step (battery, coverage, progress, keepout
    /// pseudo-resets) and its reset-free episodes (the goal graph's walks) agree too.
    #[test]
    fn deployed_at_a_site_both_backends_agree() {
        let env = Nav::new(wgrl_envs::nav::Params { site_seed: 7, deploy: 1, ..Default::default() });
        parity(env.clone(), visited_states(&env, 10_240, 57, 21), 1e-4);
        same_episodes(env, 4096, 150, 1e-4, 0.002);
    }
}

mod insert {
    use super::*;
    use wgrl_envs::Insert;

    #[test]
    fn cpu_gpu_parity() {
        for env in [Insert::top(), Insert::side()] {
            parity(env.clone(), expert_and_random_states(&env, 5120), 1e-4);
        }
    }

    #[test]
    fn same_episodes_on_both_backends() {
        same_episodes(Insert::top(), 2048, 30, 1e-4, 0.0);
        same_episodes(Insert::side(), 2048, 30, 1e-4, 0.0);
    }

    #[test]
    fn autoreset_conformance() {
        autoreset(Insert::top(), 16, 450);
        autoreset(Insert::side(), 16, 550);
    }
}

/// States of expert episodes with and without noise (grasping, pulling, bound, coasting) and of
/// random play.
fn expert_and_random_states<E: Env + Clone>(env: &E, n: usize) -> Vec<E::State> {
    let mut v = VecEnv::new(env.clone(), n, 21, Backend::Cpu).unwrap();
    let mut out = Vec::new();
    for noise in [0.0, 0.3] {
        v.reset();
        for _ in 0..4 {
            v.step_policy(Policy::Expert { noise }, 9).unwrap();
            out.extend(v.get_state().unwrap().into_iter().step_by(8));
        }
    }
    out.extend(visited_states(env, n, 23, 5));
    out
}

mod drawer {
    use super::*;
    use wgrl_envs::Drawer;

    #[test]
    fn cpu_gpu_parity() {
        parity(Drawer::default(), expert_and_random_states(&Drawer::default(), 5120), 1e-4);
    }

    #[test]
    fn same_episodes_on_both_backends() {
        same_episodes(Drawer::default(), 2048, 30, 1e-4, 0.0);
    }

    #[test]
    fn autoreset_conformance() {
        autoreset(Drawer::default(), 16, 350);
    }
}

mod handover {
    use super::*;
    use wgrl_envs::Handover;

    #[test]
    fn cpu_gpu_parity() {
        // Expert states at 30 Hz take longer to reach the handover: sample later too.
        let mut states = expert_and_random_states(&Handover::default(), 4096);
        let mut v = VecEnv::new(Handover::default(), 2048, 29, Backend::Cpu).unwrap();
        for _ in 0..4 {
            v.step_policy(Policy::Expert { noise: 0.05 }, 40).unwrap();
            states.extend(v.get_state().unwrap().into_iter().step_by(4));
        }
        parity(Handover::default(), states, 1e-4);
    }

    #[test]
    fn same_episodes_on_both_backends() {
        same_episodes(Handover::default(), 2048, 30, 1e-4, 0.0);
    }

    #[test]
    fn autoreset_conformance() {
        autoreset(Handover::default(), 16, 950);
    }
}

mod belt {
    use super::*;
    use wgrl_envs::Belt;

    #[test]
    fn cpu_gpu_parity() {
        // Pinched, carried, stretched, released and seated belts (expert states) and random play.
        parity(Belt::default(), expert_and_random_states(&Belt::default(), 5120), 1e-4);
    }

    #[test]
    fn same_episodes_on_both_backends() {
        same_episodes(Belt::default(), 2048, 30, 1e-4, 0.0);
    }

    #[test]
    fn autoreset_conformance() {
        autoreset(Belt::default(), 16, 450);
    }
}

mod quadruped {
    use super::*;
    use wgrl_envs::Quadruped;

    #[test]
    fn cpu_gpu_parity() {
        // Walking (expert with and without noise), falling and flailing (random) states, with
        // contacts sticking and slipping and joints at their limits among them.
        for env in [Quadruped::default(), Quadruped::nav()] {
            parity(env.clone(), expert_and_random_states(&env, 5120), 1e-4);
        }
    }

    #[test]
    fn same_episodes_on_both_backends() {
        // Legged contact dynamics are chaotic: under random flailing, the backends' last-bit
        // rounding differences grow through the stiff foot contacts until, after 30 steps, about
        // 1.5 % of the envs differ by more than 1e-4; none do after a reset.
        same_episodes(Quadruped::default(), 2048, 30, 1e-4, 0.03);
        same_episodes(Quadruped::nav(), 2048, 30, 1e-4, 0.03);
    }

    #[test]
    fn autoreset_conformance() {
        autoreset(Quadruped::default(), 16, 400);
        autoreset(Quadruped::nav(), 16, 600);
    }
}

#[test]
fn every_named_env_has_a_spec_and_makes_a_batch() {
    for name in wgrl_envs::NAMES {
        assert_eq!(wgrl_envs::spec(name).unwrap().name, *name);
        assert_eq!(wgrl_envs::make(name, 2, 0, Backend::Cpu).unwrap().spec().name, *name);
    }
    assert!(wgrl_envs::spec("cartpole").unwrap_err().to_string().contains("unknown env 'cartpole'"));
}

/// Every env keeps its invariant (`Env::invariant`) along random and expert play, and a state
/// that breaks one is named: a TCP (or a pendulum, a robot, a joint) moved out of its range.
#[test]
fn every_env_keeps_its_invariant_and_a_broken_state_is_named() {
    for name in wgrl_envs::NAMES {
        for policy in [Policy::Random, Policy::Expert { noise: 0.1 }] {
            let mut env = wgrl_envs::make(name, 32, 3, Backend::Cpu).unwrap();
            for _ in 0..40 {
                env.step_policy(policy, 5).unwrap();
                let words = env.state_words().unwrap();
                assert_eq!(env.broken_invariant(&words).unwrap(), None, "{name} {policy:?}");
            }
        }
        // The first state word is the first field: the TCP's (or arm A's) x, the pendulum's
        // angle, nav's x, the quadruped's base x; state 1 gets a value no range allows.
        let mut env = wgrl_envs::make(name, 2, 3, Backend::Cpu).unwrap();
        let mut words = env.state_words().unwrap();
        let w = words.len() / 2;
        let bad = match *name {
            "pendulum" => Some(f32::INFINITY),
            "quadruped" | "quadruped-nav" => None,
            _ => Some(50.0),
        };
        if let Some(bad) = bad {
            words[w] = bad.to_bits();
            let (i, why) = env.broken_invariant(&words).unwrap().unwrap_or_else(|| panic!("{name}: not caught"));
            assert_eq!(i, 1, "{name}: {why}");
        }
        assert!(env.broken_invariant(&words[..w]).is_err(), "{name}: one state's words for a batch of two");
    }
    // The quadruped's knee (joint 2) bent past its limit.
    let q = wgrl_envs::Quadruped::default();
    let mut s = q.reset(&mut Draws::new(3, wgrl_engine::rng::STREAM_RESET, 0, 0));
    assert_eq!(q.invariant(&s), Ok(()));
    s.q[2] = 0.5;
    assert!(q.invariant(&s).unwrap_err().contains("joint 2"), "{:?}", q.invariant(&s));
}

#[test]
fn every_env_describes_its_scene() {
    use wgrl_engine::Shape;
    for name in wgrl_envs::NAMES {
        let mut v = wgrl_envs::make(name, 8, 3, Backend::Cpu).unwrap();
        v.step_policy(Policy::Expert { noise: 0.0 }, 20).unwrap();
        let scenes = v.scenes().unwrap();
        assert_eq!(scenes.len(), 8);
        for scene in &scenes {
            assert!(scene.len() >= 3, "{name}: {} primitives", scene.len());
            for p in scene {
                let sizes: Vec<f32> = match &p.shape {
                    Shape::Cuboid { half } => half.to_vec(),
                    Shape::Plane { half } => half.to_vec(),
                    Shape::Sphere { radius } => vec![*radius],
                    Shape::Cylinder { radius, half_height } | Shape::Capsule { radius, half_height } => {
                        vec![*radius, *half_height]
                    }
                    Shape::Polyline { points, radius } => {
                        // Points are world positions (any sign); only the radius is a size.
                        assert!(points.len() >= 2 && points.iter().flatten().all(|x| x.is_finite()), "{name}: {p:?}");
                        vec![*radius]
                    }
                };
                assert!(sizes.iter().all(|x| x.is_finite() && *x >= 0.0), "{name}: bad size in {p:?}");
                assert!(p.pos.iter().chain(&p.rot).all(|x| x.is_finite()), "{name}: {p:?}");
                assert!((p.rot.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-4, "{name}: rotation not unit");
                assert!(p.color.iter().all(|c| (0.0..=1.0).contains(c)));
            }
        }
        // The scene follows the state: after more steps it changes.
        v.step_policy(Policy::Random, 5).unwrap();
        assert_ne!(v.scenes().unwrap(), scenes, "{name}: scene does not follow the state");
        let words = v.state_words().unwrap();
        let w = v.spec().state_words();
        assert_eq!(v.scene_of(&words[..w]).unwrap(), v.scenes().unwrap()[0]);
        assert!(v.scene_of(&words[..w - 1]).unwrap_err().to_string().contains("words given"));
    }
}

/// A batch that cannot fit is refused before anything is allocated, naming the limit and the
/// largest batch that fits.
#[test]
fn batches_that_cannot_fit_are_refused_naming_the_largest_that_fits() {
    let e = match wgrl_envs::make("pendulum", 100_000_000_000, 0, wgrl_engine::Backend::Cpu) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("1e11 envs accepted"),
    };
    assert!(e.contains("host memory") && e.contains("at most"), "{e}");
    if let Some(gpu) = wgrl_engine::testing::gpu("batches that cannot fit") {
        let limit = match gpu {
            wgrl_engine::Backend::Gpu(ctx) => ctx.device.limits().max_storage_buffer_binding_size,
            _ => unreachable!(),
        };
        let per = 4 * wgrl_envs::spec("belt").unwrap().state_words() as u64;
        let fits = (limit / per) as usize;
        let e = match wgrl_envs::make("belt", fits + 1, 0, gpu) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("a belt batch over the binding limit accepted"),
        };
        assert!(e.contains("storage binding limit") && e.contains(&format!("at most {fits} fit")), "{e}");
    }
}

/// Batches over 65535 workgroups are dispatched in two dimensions: under the grouped runtime
/// (one workgroup per belt) that is any batch over 65535 belts. Every env of such a batch must
/// step as on the CPU, those past the first row included.
#[test]
fn grouped_batches_over_65535_workgroups_step_every_env() {
    let Some(gpu) = wgrl_engine::testing::gpu("a 2-D grouped dispatch") else { return };
    let n = 65_535 + 5;
    let stepped = |backend| {
        let mut e = wgrl_envs::make("belt", n, 7, backend).unwrap();
        e.reset();
        e.step_policy(wgrl_engine::Policy::Random, 1).unwrap();
        let o = e.outputs().unwrap();
        (o.obs.clone(), o.episodes.iter().map(|c| c.length).collect::<Vec<_>>())
    };
    let (cpu, gpu) = (stepped(wgrl_engine::Backend::Cpu), stepped(gpu));
    assert!(gpu.1.iter().all(|&l| l == 1), "an env of the second row did not step");
    let worst = cpu.0.iter().zip(&gpu.0).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-4, "obs differ by {worst}");
}
