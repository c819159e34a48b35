//! The `#[cube]` pendulum is held to the native CPU backend and to the hand-written WGSL kernel
//! at every step: integers (flags, episode counters) equal, floats to rounding. Through two time
//! limits (truncation, autoreset, `final_obs`) under the random policy, with out-of-range host
//! actions, and with a NaN action.

use wgrl_cube_pilot::CubePendulum;

/// CubeCL fuses every `a * b + c` into `fma` (see the crate docs), so floats agree to rounding,
/// not bit for bit.
const TOLERANCE: f32 = 1e-5;
use wgrl_engine::testing::{gpu_or_skip, max_abs_diff, TestRng};
use wgrl_engine::{Backend, BatchEnv, Outputs, Policy, FLAG_NONFINITE_ACTION, FLAG_TRUNCATED};

/// Largest |cube − engine| over the float outputs, relative to each field's scale, after
/// checking that the integer outputs (flags, episode indices and lengths, successes) are equal;
/// panics naming the first field that differs.
fn compare(what: &str, (cube_states, cube): &(Vec<f32>, Outputs), out: &Outputs, states: &[u32]) -> f32 {
    let counts = |o: &Outputs| -> Vec<[u32; 4]> {
        o.episodes.iter().map(|e| [e.index, e.length, e.final_length, e.successes]).collect()
    };
    assert_eq!(cube.flags, out.flags, "{what}: flags differ");
    assert_eq!(counts(cube), counts(out), "{what}: episode counters differ");
    let returns = |o: &Outputs| -> Vec<f32> { o.episodes.iter().flat_map(|e| [e.ret, e.final_return]).collect() };
    let engine_states: &[f32] = bytemuck::cast_slice(states);
    let fields: [(&str, &[f32], &[f32]); 8] = [
        ("states", cube_states, engine_states),
        ("actions", &cube.actions, &out.actions),
        ("obs", &cube.obs, &out.obs),
        ("priv_obs", &cube.priv_obs, &out.priv_obs),
        ("reward", &cube.reward, &out.reward),
        ("final_obs", &cube.final_obs, &out.final_obs),
        ("final_priv_obs", &cube.final_priv_obs, &out.final_priv_obs),
        ("returns", &returns(cube), &returns(out)),
    ];
    let mut worst = 0.0f32;
    for (name, got, want) in fields {
        let d = max_abs_diff(got, want);
        assert!(d.is_finite(), "{what}: {name} is not finite");
        worst = worst.max(d / want.iter().fold(1.0f32, |m, x| m.max(x.abs())));
    }
    worst
}

#[test]
fn cube_pendulum_matches_the_native_and_wgsl_backends_to_rounding() {
    let Some(ctx) = gpu_or_skip("cube_pendulum_matches_the_native_and_wgsl_backends_to_rounding") else {
        return;
    };
    // Not a multiple of the workgroup, so the bounds check is exercised too.
    let (n, seed) = (1000, 7);
    let mut cube = CubePendulum::new(ctx, n, seed);
    let mut engines: Vec<Box<dyn BatchEnv>> = [Backend::Cpu, Backend::Gpu(ctx)]
        .into_iter()
        .map(|b| wgrl_envs::make("pendulum", n, seed, b).unwrap())
        .collect();
    let mut worst = 0.0f32;
    let mut check = |what: &str, cube: &CubePendulum, engines: &mut [Box<dyn BatchEnv>]| {
        let got = cube.read();
        for e in engines.iter_mut() {
            let states = e.state_words().unwrap();
            let name = format!("{what} ({})", e.backend().name());
            worst = worst.max(compare(&name, &got, e.outputs().unwrap(), &states));
        }
    };
    check("after reset", &cube, &mut engines);

    // 450 steps: two time limits of 200, so every env truncates and resets twice.
    let mut truncations = 0;
    for t in 0..450 {
        cube.step_random(1);
        for e in engines.iter_mut() {
            e.step_policy(Policy::Random, 1).unwrap();
        }
        check(&format!("random step {t}"), &cube, &mut engines);
        truncations += cube.read().1.flags.iter().filter(|&&f| f & FLAG_TRUNCATED != 0).count();
    }
    assert_eq!(truncations, 2 * n, "every env reaches the time limit twice");

    // Host torques beyond the bounds (the kernels clip them).
    let mut rng = TestRng(11);
    for t in 0..20 {
        let actions: Vec<f32> = (0..n).map(|_| rng.uniform(-5.0, 5.0)).collect();
        cube.step(&actions);
        for e in engines.iter_mut() {
            e.step(&actions).unwrap();
        }
        check(&format!("host step {t}"), &cube, &mut engines);
    }

    // A NaN action steps as 0 and is flagged; the CPU reference steps with 0.
    let mut actions = vec![0.5; n];
    actions[3] = f32::NAN;
    cube.step(&actions);
    actions[3] = 0.0;
    let cpu = &mut engines[0];
    cpu.step(&actions).unwrap();
    let mut got = cube.read();
    assert_eq!(got.1.flags[3] & FLAG_NONFINITE_ACTION, FLAG_NONFINITE_ACTION, "the NaN is reported");
    got.1.flags[3] &= !FLAG_NONFINITE_ACTION;
    got.1.actions[3] = 0.0;
    let states = cpu.state_words().unwrap();
    worst = worst.max(compare("NaN step (cpu)", &got, cpu.outputs().unwrap(), &states));
    eprintln!("largest difference, relative to each field's scale: {worst:e}");
    assert!(worst < TOLERANCE, "the cube kernel drifted {worst:e} from the engine's (tolerance {TOLERANCE:e})");
}
