// The batched runtime around an env kernel: one invocation per env steps it, keeps the
// episode bookkeeping and does the same-step autoreset, as engine/src/cpu.rs does.
// The preamble generated from Rust (engine/src/gpu.rs, env_preamble) declares the FLAG_,
// POLICY_, AUTORESET_ and STREAM_ constants, Runtime, EpisodeCounters, and the env's widths, State and Params;
// the env source defines action_bounds, env_reset, env_step, env_observe and env_expert.
#import common/rng
#import common/math

struct StepResult {
    reward: f32,
    terminated: bool,
    success: bool,
}

@group(0) @binding(0) var<uniform> rt: Runtime;
@group(0) @binding(1) var<uniform> params: Params;
@group(0) @binding(2) var<storage, read_write> states: array<State>;
// Host or device actions in; under a runtime policy the kernel writes the actions it chose.
@group(0) @binding(3) var<storage, read_write> actions: array<f32>;
@group(0) @binding(4) var<storage, read_write> obs: array<f32>;
@group(0) @binding(5) var<storage, read_write> priv_obs: array<f32>;
@group(0) @binding(6) var<storage, read_write> reward: array<f32>;
@group(0) @binding(7) var<storage, read_write> flags: array<u32>;
@group(0) @binding(8) var<storage, read_write> final_obs: array<f32>;
@group(0) @binding(9) var<storage, read_write> final_priv_obs: array<f32>;
@group(0) @binding(10) var<storage, read_write> episodes: array<EpisodeCounters>;
// Nonzero for the envs `reset_masked_main` restarts.
@group(0) @binding(11) var<storage, read> reset_mask: array<u32>;

var<private> nonfinite_action: bool;
var<private> expert_action: array<f32, ACT_DIM>;

// Action k of env i under the runtime's policy, not yet clipped (the env clips).
// A NaN/Inf from the buffer becomes 0 and is reported in the env's flags.
fn action(i: u32, k: u32) -> f32 {
    if rt.policy == POLICY_ZERO {
        return 0.0;
    }
    if rt.policy == POLICY_EXPERT {
        return expert_action[k];
    }
    if rt.policy == POLICY_RANDOM {
        let e = episodes[i];
        let b = action_bounds(k);
        return b.x + (b.y - b.x) * rng_unit(rng_hash(rt.seed, STREAM_POLICY, i, e.index, e.length * ACT_DIM + k));
    }
    let a = actions[i * ACT_DIM + k];
    if !is_finite(a) {
        nonfinite_action = true;
        return 0.0;
    }
    return a;
}

// Under a runtime policy, the actions it chose (clipped) go to the actions buffer.
fn write_policy_actions(i: u32) {
    if rt.policy != POLICY_BUFFER {
        for (var k = 0u; k < ACT_DIM; k = k + 1u) {
            let b = action_bounds(k);
            actions[i * ACT_DIM + k] = clip(action(i, k), b.x, b.y);
        }
    }
}

fn env_index(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * rt.row_threads;
}

@compute @workgroup_size(64)
fn step_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if i >= rt.num_envs {
        return;
    }
    nonfinite_action = false;
    var s = states[i];
    if rt.policy == POLICY_EXPERT {
        let e = episodes[i];
        var r = rng_new(rt.seed, STREAM_EXPERT, i, e.index);
        r.next = e.length * EXPERT_DRAWS_PER_STEP;
        expert_action = env_expert(s, rt.noise, &r);
    }
    // Autoreset NextStep: an env whose episode ended at the last step is held for this one; it
    // shows the next episode's first observation (its state since the end).
    if rt.autoreset == AUTORESET_NEXT_STEP && (flags[i] & (FLAG_TERMINATED | FLAG_TRUNCATED)) != 0u {
        write_policy_actions(i);
        env_observe(i, s);
        reward[i] = 0.0;
        flags[i] = 0u;
        return;
    }
    let r = env_step(i, &s);
    env_observe(i, s);
    var e = episodes[i];
    e.length = e.length + 1u;
    e.ret = e.ret + r.reward;
    write_policy_actions(i);
    var f = select(0u, FLAG_TERMINATED, r.terminated) | select(0u, FLAG_SUCCESS, r.success);
    f = f | select(0u, FLAG_NONFINITE_ACTION, nonfinite_action);
    if !r.terminated && e.length >= rt.max_steps {
        f = f | FLAG_TRUNCATED;
    }
    reward[i] = r.reward;
    if (f & (FLAG_TERMINATED | FLAG_TRUNCATED)) != 0u {
        for (var k = 0u; k < OBS_DIM; k = k + 1u) {
            final_obs[i * OBS_DIM + k] = obs[i * OBS_DIM + k];
        }
        for (var k = 0u; k < PRIV_DIM; k = k + 1u) {
            final_priv_obs[i * PRIV_DIM + k] = priv_obs[i * PRIV_DIM + k];
        }
        e.final_length = e.length;
        e.final_return = e.ret;
        e.successes = e.successes + select(0u, 1u, (f & FLAG_SUCCESS) != 0u);
        e.index = e.index + 1u;
        e.length = 0u;
        e.ret = 0.0;
        s = env_reset(i, e.index);
        // Under NextStep obs keeps the terminal observation until the held step.
        if rt.autoreset != AUTORESET_NEXT_STEP {
            env_observe(i, s);
        }
    }
    flags[i] = f;
    states[i] = s;
    episodes[i] = e;
}

// Resets every env to the episode index already in `episodes` (0 after a host reset).
@compute @workgroup_size(64)
fn reset_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if i >= rt.num_envs {
        return;
    }
    let s = env_reset(i, episodes[i].index);
    env_observe(i, s);
    states[i] = s;
    flags[i] = 0u;
    reward[i] = 0.0;
}

// Recomputes the observations of states written by the host.
@compute @workgroup_size(64)
fn observe_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if i >= rt.num_envs {
        return;
    }
    env_observe(i, states[i]);
}

// Starts a fresh episode in every masked env: a running one (length > 0) is abandoned for the
// next episode index; one at its first step keeps its state. As CpuRuntime::reset_envs does.
@compute @workgroup_size(64)
fn reset_masked_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = env_index(gid);
    if i >= rt.num_envs || reset_mask[i] == 0u {
        return;
    }
    var s = states[i];
    var e = episodes[i];
    if e.length > 0u {
        e.index = e.index + 1u;
        e.length = 0u;
        e.ret = 0.0;
        s = env_reset(i, e.index);
        states[i] = s;
        episodes[i] = e;
    }
    env_observe(i, s);
    reward[i] = 0.0;
    flags[i] = 0u;
}
