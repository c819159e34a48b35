//! The scripted experts solve their tasks without noise, and the noise knob degrades them; the
//! WGSL ports of the experts do as well on the GPU.

use wgrl_engine::{Backend, BatchEnv, Env, Policy, VecEnv};

struct Stats {
    success: f64,
    ret: f64,
    length: f64,
    episodes: usize,
}

/// Success rate, mean return and mean length of the episodes that finish within `steps` steps.
fn rollout<E: Env>(env: E, n: usize, steps: u32, policy: Policy) -> Stats {
    rollout_on(Backend::Cpu, env, n, steps, policy)
}

fn rollout_on<E: Env>(backend: Backend, env: E, n: usize, steps: u32, policy: Policy) -> Stats {
    let mut v = VecEnv::new(env, n, 17, backend).unwrap();
    let (mut done, mut wins, mut ret, mut len) = (0usize, 0usize, 0.0f64, 0.0f64);
    for _ in 0..steps {
        v.step_policy(policy, 1).unwrap();
        let out = v.outputs().unwrap();
        for i in 0..n {
            if out.done(i) {
                done += 1;
                wins += out.success(i) as usize;
                ret += out.episodes[i].final_return as f64;
                len += out.episodes[i].final_length as f64;
            }
        }
    }
    let d = done.max(1) as f64;
    Stats { success: wins as f64 / d, ret: ret / d, length: len / d, episodes: done }
}

#[test]
fn nav_expert_reaches_the_goal() {
    let nav = wgrl_envs::Nav::default;
    let expert = rollout(nav(), 512, 900, Policy::Expert { noise: 0.0 });
    let noisy = rollout(nav(), 512, 900, Policy::Expert { noise: 2.0 });
    let random = rollout(nav(), 512, 900, Policy::Random);
    for (name, s) in [("expert", &expert), ("expert, noise 2", &noisy), ("random", &random)] {
        println!(
            "nav {name}: success {:.3}, return {:.2}, length {:.1} over {} episodes",
            s.success, s.ret, s.length, s.episodes
        );
    }
    assert!(expert.success >= 0.9, "expert success {}", expert.success);
    assert!(noisy.length > expert.length * 1.3 && noisy.ret < expert.ret, "noise does not degrade the expert");
    assert!(random.success < 0.1 * expert.success);
}

#[test]
fn pendulum_expert_swings_up() {
    let p = wgrl_envs::Pendulum::default;
    let expert = rollout(p(), 256, 600, Policy::Expert { noise: 0.0 }).ret;
    let noisy = rollout(p(), 256, 600, Policy::Expert { noise: 0.5 }).ret;
    let random = rollout(p(), 256, 600, Policy::Random).ret;
    println!("pendulum return: expert {expert:.1}, noise 0.5 {noisy:.1}, random {random:.1}");
    // Gymnasium's Pendulum: a good controller scores about -150 per episode, random about -1200.
    assert!(expert > -250.0, "expert return {expert}");
    assert!(noisy < expert && random < expert - 500.0);
}

#[test]
fn gpu_experts_do_as_well() {
    let Some(gpu) = wgrl_engine::testing::gpu("experts on the gpu") else { return };
    let expert = Policy::Expert { noise: 0.0 };
    let nav = rollout_on(gpu, wgrl_envs::Nav::default(), 256, 600, expert);
    let pendulum = rollout_on(gpu, wgrl_envs::Pendulum::default(), 128, 400, expert);
    println!(
        "gpu: nav expert success {:.3} over {} episodes, pendulum expert return {:.1}",
        nav.success, nav.episodes, pendulum.ret
    );
    assert!(nav.success >= 0.9, "gpu nav expert success {}", nav.success);
    assert!(pendulum.ret > -250.0, "gpu pendulum expert return {}", pendulum.ret);
    let noisy = rollout_on(gpu, wgrl_envs::Nav::default(), 256, 600, Policy::Expert { noise: 2.0 });
    assert!(noisy.length > nav.length * 1.2, "gpu expert noise has no effect: {} vs {}", noisy.length, nav.length);
}

#[test]
fn gpu_manipulation_experts_do_as_well() {
    let Some(gpu) = wgrl_engine::testing::gpu("manipulation experts on the gpu") else { return };
    let expert = Policy::Expert { noise: 0.0 };
    let runs = [
        ("insert-top", rollout_on(gpu, wgrl_envs::Insert::top(), 64, 300, expert)),
        ("insert-side", rollout_on(gpu, wgrl_envs::Insert::side(), 64, 300, expert)),
        ("drawer", rollout_on(gpu, wgrl_envs::Drawer::default(), 64, 300, expert)),
        ("handover", rollout_on(gpu, wgrl_envs::Handover::default(), 64, 900, expert)),
        ("belt", rollout_on(gpu, wgrl_envs::Belt::default(), 64, 300, expert)),
        ("quadruped-nav", rollout_on(gpu, wgrl_envs::Quadruped::nav(), 64, 500, expert)),
    ];
    for (name, s) in runs {
        println!("gpu: {name} expert success {:.3} over {} episodes", s.success, s.episodes);
        // quadruped-nav's gait controller reaches about 90 % of its goals in 5 s.
        let bar = if name == "quadruped-nav" { 0.8 } else { 0.9 };
        assert!(s.success >= bar && s.episodes >= 64, "gpu {name} expert: {} over {}", s.success, s.episodes);
    }
    // The walking expert on the GPU: 300 steps (6 s) of 64 robots; the episodes that end are falls.
    let walk = rollout_on(gpu, wgrl_envs::Quadruped::default(), 64, 300, expert);
    println!("gpu: quadruped expert, {} of 64 fell within 6 s", walk.episodes);
    assert!(walk.episodes <= 2, "gpu quadruped expert: {} falls", walk.episodes);
}

/// Success rate over noise levels for a task (at least 1000 episodes without noise), printed as
/// the curve the note reports.
fn noise_curve<E: Env + Clone>(name: &str, env: E, n: usize, noises: &[f32]) -> Vec<Stats> {
    let steps = env.spec().max_episode_steps * 5;
    let curve: Vec<Stats> =
        noises.iter().map(|&noise| rollout(env.clone(), n, steps, Policy::Expert { noise })).collect();
    for (noise, s) in noises.iter().zip(&curve) {
        println!(
            "{name} expert, noise {noise}: success {:.3}, return {:.2}, length {:.1} over {} episodes",
            s.success, s.ret, s.length, s.episodes
        );
    }
    assert!(curve[0].episodes >= 1000, "{name}: only {} episodes", curve[0].episodes);
    assert!(curve[0].success >= 0.9, "{name}: expert success {}", curve[0].success);
    let last = curve.last().unwrap();
    assert!(last.success < curve[0].success - 0.2, "{name}: noise does not degrade the expert");
    curve
}

#[test]
fn insert_experts_seat_the_cube() {
    let noises = [0.0, 0.05, 0.1, 0.112, 0.115, 0.15, 0.2];
    noise_curve("insert-top", wgrl_envs::Insert::top(), 256, &noises);
    noise_curve("insert-side", wgrl_envs::Insert::side(), 256, &noises);
    for env in [wgrl_envs::Insert::top(), wgrl_envs::Insert::side()] {
        let random = rollout(env, 256, 1000, Policy::Random);
        assert!(random.success < 0.01, "random play inserts {}", random.success);
    }
}

#[test]
fn drawer_expert_opens_the_drawer() {
    noise_curve("drawer", wgrl_envs::Drawer::default(), 256, &[0.0, 0.1, 0.15, 0.2, 0.3]);
    let random = rollout(wgrl_envs::Drawer::default(), 256, 600, Policy::Random);
    assert!(random.success < 0.01, "random play opens the drawer {}", random.success);
}

#[test]
fn handover_expert_passes_the_bar() {
    noise_curve("handover", wgrl_envs::Handover::default(), 256, &[0.0, 0.1, 0.15, 0.2, 0.3]);
    let random = rollout(wgrl_envs::Handover::default(), 256, 1000, Policy::Random);
    assert!(random.success < 0.01, "random play hands over {}", random.success);
}

#[test]
fn belt_expert_installs_the_belt() {
    noise_curve("belt", wgrl_envs::Belt::default(), 256, &[0.0, 0.1, 0.2, 0.3, 0.5]);
    let random = rollout(wgrl_envs::Belt::default(), 256, 600, Policy::Random);
    assert!(random.success < 0.01, "random play installs {}", random.success);
}

/// Runs the WGSL expert on the GPU and, at every state it visits, the CPU expert on the same
/// state: the share of (env, step) pairs whose actions differ by more than `TOL` in any entry,
/// and the largest difference seen.
struct ExpertParity(Backend);

/// Float differences between the backends' expert arithmetic (sin/cos, sqrt, fused ops).
const TOL: f32 = 1e-3;

impl wgrl_envs::EnvVisitor for ExpertParity {
    type Output = (f64, f32);
    fn visit<E: Env + Clone>(self, env: E) -> (f64, f32) {
        let Backend::Gpu(ctx) = self.0 else { unreachable!() };
        let (n, steps) = (64, 120);
        let ad = env.spec().action_dim();
        let mut v = VecEnv::new(env.clone(), n, 23, self.0).unwrap();
        let (mut differ, mut worst) = (0usize, 0.0f32);
        let mut cpu = vec![0.0f32; ad];
        for _ in 0..steps {
            let states = v.get_state().unwrap();
            v.step_policy(Policy::Expert { noise: 0.0 }, 1).unwrap();
            let gpu = wgrl_engine::testing::read_f32(ctx, v.gpu_buffers().unwrap().actions, (n * ad * 4) as u64);
            for (i, s) in states.iter().enumerate() {
                // Noise 0: the draws are not used.
                let mut draws = wgrl_engine::rng::Draws::new(23, wgrl_engine::rng::STREAM_EXPERT, i as u32, 0);
                env.expert(s, 0.0, &mut draws, &mut cpu);
                // The kernel records the actions it applied: clipped to the bounds.
                for (a, b) in cpu.iter_mut().zip(env.spec().actions) {
                    *a = a.clamp(b.low, b.high);
                }
                let d = wgrl_engine::testing::max_abs_diff(&cpu, &gpu[i * ad..(i + 1) * ad]);
                worst = worst.max(d);
                differ += (d > TOL) as usize;
            }
        }
        (differ as f64 / (n * steps) as f64, worst)
    }
}

#[test]
fn wgsl_experts_act_as_the_cpu_experts_step_by_step() {
    let Some(gpu) = wgrl_engine::testing::gpu("expert parity") else { return };
    for name in wgrl_envs::NAMES {
        let (share, worst) = wgrl_envs::visit(name, ExpertParity(gpu)).unwrap();
        println!(
            "{name}: {:.3} % of expert actions differ by more than {TOL}, largest difference {worst:.2e}",
            100.0 * share
        );
        // A state within float noise of one of the experts' switches (a stage change, a grasp
        // test) may take the other branch on one backend: rare, never systematic.
        assert!(
            share <= 0.01,
            "{name}: {:.2} % of the WGSL expert's actions differ from the CPU expert's",
            100.0 * share
        );
    }
}

/// Along noisy expert episodes (near every threshold of the state machine), the largest change
/// of the TCP commands (the action entries `from..to` in `tcp`) when `nudge` moves one coordinate of the
/// state by 0.1 mm (coordinates `0..moves`).
fn largest_command_jump<E: Env + Clone>(
    env: E,
    noise: f32,
    moves: usize,
    nudge: impl Fn(&mut E::State, usize),
    tcp: &[(usize, usize)],
) -> f32 {
    let (n, ad) = (64, env.spec().action_dim());
    let mut v = VecEnv::new(env.clone(), n, 29, Backend::Cpu).unwrap();
    let (mut here, mut there) = (vec![0.0f32; ad], vec![0.0f32; ad]);
    let mut worst = 0.0f32;
    for _ in 0..env.spec().max_episode_steps {
        for s in v.get_state().unwrap() {
            for k in 0..moves {
                let mut moved = s;
                nudge(&mut moved, k);
                // Noise 0: the draws are not used.
                let mut draws = wgrl_engine::rng::Draws::new(29, wgrl_engine::rng::STREAM_EXPERT, 0, 0);
                env.expert(&s, 0.0, &mut draws, &mut here);
                env.expert(&moved, 0.0, &mut draws, &mut there);
                for &(from, to) in tcp {
                    worst = worst.max(wgrl_engine::testing::max_abs_diff(&here[from..to], &there[from..to]));
                }
            }
        }
        v.step_policy(Policy::Expert { noise }, 1).unwrap();
    }
    worst
}

/// The manipulation experts' TCP commands are continuous in the state: moving the TCP or the
/// object 0.1 mm changes them by a few hundredths at most. A switch there (hover 4 cm up until
/// lined up within 4 mm; hold at the hole's mouth until on its axis; wait until the bar is at
/// the handover pose; carry high until over the target) makes the average of noisy
/// demonstrations, which is what a regression learner fits, stop short of the switch: BC then
/// hovers over the cube forever (insert-side's BC on medium data: 66 % of its episodes).
#[test]
fn manipulation_experts_steer_continuously() {
    const STEP: f32 = 1e-4;
    const BOUND: f32 = 0.05;
    for env in [wgrl_envs::Insert::top(), wgrl_envs::Insert::side()] {
        let name = env.spec().name;
        let nudge = |s: &mut wgrl_envs::insert::State, k: usize| s.arm.pos[k] += STEP;
        let worst = largest_command_jump(env, 0.12, 3, nudge, &[(0, 3)]);
        println!("{name}: largest change of the TCP command for a 0.1 mm move: {worst:.4}");
        assert!(worst < BOUND, "{name}: the expert's TCP command jumps by {worst} for a 0.1 mm move");
    }
    let nudge = |s: &mut wgrl_envs::handover::State, k: usize| match k {
        0..3 => s.a.pos[k] += STEP,
        3..6 => s.b.pos[k - 3] += STEP,
        _ => s.bar[k - 6] += STEP,
    };
    let worst = largest_command_jump(wgrl_envs::Handover::default(), 0.165, 9, nudge, &[(0, 3), (5, 8)]);
    println!("handover: largest change of a TCP command for a 0.1 mm move: {worst:.4}");
    assert!(worst < BOUND, "handover: the expert's TCP command jumps by {worst} for a 0.1 mm move");
}
