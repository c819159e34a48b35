//! Physical sanity of `quadruped` and `quadruped-nav` (it stands, it does not blow up) and what
//! their scripted experts achieve: velocity tracking without falling, goals reached.

use wgrl_engine::{Backend, BatchEnv, Policy, VecEnv};
use wgrl_envs::quadruped::{quat_rot, Params, State};
use wgrl_envs::Quadruped;

/// Forward and sideways base velocity and yaw rate, in the base frame.
fn base_velocity(s: &State) -> [f32; 3] {
    let v = wgrl_envs::vec3::mul_t(&quat_rot(&s.quat), &s.vel);
    [v[0], v[1], s.omega[2]]
}

struct Run {
    episodes: usize,
    falls: usize,
    successes: usize,
    /// Mean ‖v_xy - command_xy‖ and |ω_z - command_ωz| over all steps.
    lin_err: f64,
    yaw_err: f64,
}

fn run(env: Quadruped, n: usize, steps: u32, policy: Policy) -> Run {
    let mut v = VecEnv::new(env, n, 7, Backend::Cpu).unwrap();
    let mut r = Run { episodes: 0, falls: 0, successes: 0, lin_err: 0.0, yaw_err: 0.0 };
    for _ in 0..steps {
        v.step_policy(policy, 1).unwrap();
        let out = v.outputs().unwrap().clone();
        for (i, s) in v.get_state().unwrap().iter().enumerate() {
            r.episodes += out.done(i) as usize;
            r.falls += (out.terminated(i) && !out.success(i)) as usize;
            r.successes += out.success(i) as usize;
            let b = base_velocity(s);
            r.lin_err += (((b[0] - s.command[0]).powi(2) + (b[1] - s.command[1]).powi(2)) as f64).sqrt();
            r.yaw_err += (b[2] - s.command[2]).abs() as f64;
        }
    }
    let samples = (n as f64) * steps as f64;
    r.lin_err /= samples;
    r.yaw_err /= samples;
    r
}

fn no_pushes() -> Params {
    Params { push_interval: 0.0, ..Params::default() }
}

#[test]
fn it_stands_still_in_the_default_pose_for_20_seconds() {
    let env = Quadruped { params: no_pushes() };
    let n = 256;
    let mut v = VecEnv::new(env, n, 3, Backend::Cpu).unwrap();
    for step in 1..1000 {
        v.step_policy(Policy::Zero, 1).unwrap();
        let out = v.outputs().unwrap().clone();
        assert!((0..n).all(|i| !out.done(i)), "an env fell or ended at step {step}");
        if step % 100 == 0 {
            for (i, s) in v.get_state().unwrap().iter().enumerate() {
                assert!((0.22..0.32).contains(&s.pos[2]), "env {i} at step {step}: height {}", s.pos[2]);
                // Under the PD's sag the loads shift backwards and the base pitches up a little.
                let up = quat_rot(&s.quat)[2][2];
                assert!(up > 0.97, "env {i} at step {step}: tilted (up axis z {up})");
                let b = base_velocity(s);
                // The initial velocity (up to 0.2 m/s) dies out.
                let drift = if step >= 300 { 0.02 } else { 0.2 };
                assert!(b[0].abs() < drift && b[1].abs() < drift, "env {i} at step {step}: drifting {b:?}");
            }
        }
    }
    // Step 1000 is the time limit: every episode is truncated there, none terminated.
    v.step_policy(Policy::Zero, 1).unwrap();
    let out = v.outputs().unwrap();
    assert!((0..n).all(|i| out.truncated(i) && !out.terminated(i)));
}

#[test]
fn random_actions_never_blow_up() {
    // 1024 envs x 1000 steps = 1.02e6 random steps, falls and resets included.
    for env in [Quadruped::default(), Quadruped::nav()] {
        let name = wgrl_engine::Env::spec(&env).name;
        let mut v = VecEnv::new(env, 1024, 11, Backend::Cpu).unwrap();
        let mut ends = 0;
        for step in 0..1000 {
            v.step_policy(Policy::Random, 1).unwrap();
            let out = v.outputs().unwrap();
            let finite = out.obs.iter().chain(&out.priv_obs).chain(&out.reward).all(|x| x.is_finite());
            assert!(finite, "{name}: non-finite output at step {step}");
            ends += (0..1024).filter(|&i| out.done(i)).count();
        }
        for s in v.get_state().unwrap() {
            let speed = s.vel.iter().chain(&s.omega).fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(speed < 50.0, "{name}: base speed {speed}");
        }
        println!("{name}: 1.02e6 random steps, {ends} episodes ended, all outputs finite");
    }
}

#[test]
fn the_expert_tracks_commands_without_falling() {
    // With pushes, sensor noise and commands resampled within the episode.
    let r = run(Quadruped::default(), 128, 2000, Policy::Expert { noise: 0.0 });
    println!(
        "quadruped expert: {} episodes, {} falls, mean |v_xy - cmd| {:.3} m/s, mean |wz - cmd| {:.3} rad/s",
        r.episodes, r.falls, r.lin_err, r.yaw_err
    );
    assert!(r.episodes >= 128);
    assert!(r.falls as f64 <= 0.02 * r.episodes as f64, "{} falls in {} episodes", r.falls, r.episodes);
    assert!(r.lin_err < 0.3 && r.yaw_err < 0.4, "tracking {:.3} {:.3}", r.lin_err, r.yaw_err);
    let zero = run(Quadruped::default(), 128, 500, Policy::Zero);
    assert!(zero.lin_err > 1.5 * r.lin_err, "standing still tracks as well ({:.3})", zero.lin_err);
    // Noise degrades it gracefully.
    for noise in [0.1, 0.2] {
        let r = run(Quadruped::default(), 64, 1000, Policy::Expert { noise });
        println!(
            "quadruped expert noise {noise}: {} episodes, {} falls, |v - cmd| {:.3}",
            r.episodes, r.falls, r.lin_err
        );
    }
}

#[test]
fn the_gait_follows_fixed_commands() {
    for (cmd, axis, lo, hi) in
        [([0.5, 0.0, 0.0], 0, 0.4, 0.6), ([0.0, 0.0, 1.0], 2, 0.8, 1.3), ([-0.4, 0.0, 0.0], 0, -0.5, -0.3)]
    {
        let env = Quadruped { params: Params { command_interval: 0.0, obs_noise: 0.0, ..no_pushes() } };
        let mut v = VecEnv::new(env, 32, 1, Backend::Cpu).unwrap();
        let mut states = v.get_state().unwrap();
        for s in &mut states {
            s.command = cmd;
        }
        v.set_state(&states).unwrap();
        v.step_policy(Policy::Expert { noise: 0.0 }, 100).unwrap();
        let mut mean = 0.0;
        for _ in 0..100 {
            v.step_policy(Policy::Expert { noise: 0.0 }, 1).unwrap();
            mean += v.get_state().unwrap().iter().map(|s| base_velocity(s)[axis]).sum::<f32>() / 3200.0;
        }
        println!("command {cmd:?}: mean {mean:.3}");
        assert!((lo..hi).contains(&mean), "command {cmd:?}: mean velocity {mean}");
    }
}

#[test]
fn the_nav_expert_reaches_its_goals() {
    let r = run(Quadruped::nav(), 128, 1000, Policy::Expert { noise: 0.0 });
    let rate = r.successes as f64 / r.episodes as f64;
    println!("quadruped-nav expert: {} episodes, success {rate:.3}, {} falls", r.episodes, r.falls);
    assert!(r.episodes >= 256 && rate >= 0.85, "success {rate} over {}", r.episodes);
    let random = run(Quadruped::nav(), 128, 500, Policy::Random);
    let rate = random.successes as f64 / random.episodes.max(1) as f64;
    println!("quadruped-nav random play: success {rate:.3}");
    assert!(rate < 0.15, "random play reaches {rate} of the goals");
}

#[test]
fn the_success_and_fall_rules() {
    let step_from = |env: Quadruped, edit: &dyn Fn(&mut State)| {
        let mut v = VecEnv::new(env.clone(), 1, 2, Backend::Cpu).unwrap();
        let mut s = v.get_state().unwrap();
        edit(&mut s[0]);
        v.set_state(&s).unwrap();
        let zero = vec![0.0; wgrl_engine::Env::spec(&env).action_dim()];
        v.step(&zero).unwrap();
        v.outputs().unwrap().clone()
    };
    // quadruped-nav: the goal under the base is reached at once: +10, -0.01 per step, no effort.
    let out = step_from(Quadruped::nav(), &|s| s.goal = [s.pos[0] + 0.1, s.pos[1]]);
    assert!(out.success(0) && out.terminated(0));
    assert!((out.reward[0] - (10.0 - 0.01)).abs() < 1e-5, "reward {}", out.reward[0]);
    let out = step_from(Quadruped::nav(), &|s| s.goal = [s.pos[0] + 0.5, s.pos[1]]);
    assert!(!out.done(0) && (out.reward[0] + 0.01).abs() < 1e-6);
    // Tipped on its side (90° about x): a fall, terminated without success, penalized.
    let side = [std::f32::consts::FRAC_1_SQRT_2, std::f32::consts::FRAC_1_SQRT_2, 0.0, 0.0];
    for env in [Quadruped::default(), Quadruped::nav()] {
        let out = step_from(env, &|s| s.quat = side);
        assert!(out.terminated(0) && !out.success(0));
    }
    let out = step_from(Quadruped::default(), &|s| s.quat = side);
    assert!(out.reward[0] < 0.02 * -100.0 + 0.1, "fall reward {}", out.reward[0]);
    // Dropped below 0.12 m: a fall too.
    let out = step_from(Quadruped::default(), &|s| s.pos[2] = 0.05);
    assert!(out.terminated(0));
}
