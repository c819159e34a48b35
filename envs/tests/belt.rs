//! Physical sanity of `belt`: the chain keeps its length when nothing pulls it, stays finite
//! under random play, and a seated belt is looped around both pulleys under tension.

use wgrl_engine::{Backend, BatchEnv, Policy, VecEnv};
use wgrl_envs::belt::{encloses, stretch_ratio, Belt, PARTICLES};

#[test]
fn random_play_stays_finite_and_released_belts_relax_to_their_length() {
    let n = 1024;
    let mut v = VecEnv::new(Belt::default(), n, 5, Backend::Cpu).unwrap();
    // 1024 envs x 1000 steps = 1.02e6 random steps.
    for step in 0..1000 {
        v.step_policy(Policy::Random, 1).unwrap();
        let out = v.outputs().unwrap();
        let finite = out.obs.iter().chain(&out.priv_obs).chain(&out.reward).all(|x| x.is_finite());
        assert!(finite, "non-finite output at step {step}");
    }
    // Let go and leave: every belt comes back to its rest length (PBD's tolerance).
    let open_and_up: Vec<f32> = (0..n).flat_map(|_| [0.0, 0.0, 1.0, 0.0, -1.0]).collect();
    for _ in 0..30 {
        v.step(&open_and_up).unwrap();
    }
    let worst = v.get_state().unwrap().iter().map(|s| (stretch_ratio(s) - 1.0).abs()).fold(0.0, f32::max);
    println!("belt: after 1.02e6 random steps and 3 s released, worst |length / rest - 1| = {worst:.4}");
    assert!(worst < 0.02, "a released belt is {worst} off its rest length");
}

#[test]
fn a_seated_belt_encloses_both_pulleys_under_tension() {
    use wgrl_engine::env::{load_lane, store_lane};
    use wgrl_engine::{Block, Env, LANES};
    use wgrl_envs::belt::{State, CAP_THICKNESS, PEG_HEIGHT};
    let env = Belt::default();
    let n = 256;
    let mut v = VecEnv::new(env.clone(), n, 9, Backend::Cpu).unwrap();
    let (mut seated, mut tension) = (0, Vec::new());
    for _ in 0..60 {
        let before = v.get_state().unwrap();
        v.step_policy(Policy::Expert { noise: 0.0 }, 1).unwrap();
        let out = v.outputs().unwrap().clone();
        for i in (0..n).filter(|&i| out.success(i)) {
            // Step the same state and action outside the runtime, which would reset it.
            let mut words = vec![0u32; env.spec().state_words() * LANES];
            store_lane(&mut words, 0, &before[i]);
            let (mut obs, mut priv_obs, mut reward, mut flags) = (vec![0.0; 37], vec![0.0; 84], [0.0], [0]);
            let actions = &out.actions[i * 5..(i + 1) * 5];
            env.step_block(Block {
                lanes: 1,
                state: &mut words,
                actions,
                obs: &mut obs,
                priv_obs: &mut priv_obs,
                reward: &mut reward,
                flags: &mut flags,
            });
            let s: State = load_lane(&words, 0);
            assert!(encloses(&s, s.pulley_a) && encloses(&s, s.pulley_b), "env {i}: not around both pulleys");
            assert!((0..PARTICLES).all(|k| s.x[3 * k + 2] < PEG_HEIGHT - CAP_THICKNESS), "env {i}: above a cap");
            assert_eq!(s.arm.held, 0);
            let r = stretch_ratio(&s);
            assert!((1.0..=env.params.max_stretch).contains(&r), "env {i}: stretch {r}");
            tension.push(r);
            seated += 1;
        }
    }
    let mean = tension.iter().sum::<f32>() / tension.len().max(1) as f32;
    println!("belt: {seated} seated belts, mean stretch ratio {mean:.4}");
    assert!(seated >= n / 2, "only {seated} belts seated");
}
