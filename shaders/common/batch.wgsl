// What both runtimes (common/runtime: one invocation per env; common/runtime_group: one
// workgroup per env) share: the bindings, the actions under each policy, and the episode
// bookkeeping and autoreset of engine/src/cpu.rs, so that an env's episodes do not depend
// on its runtime. The preamble generated from Rust
// (engine/src/gpu.rs, env_preamble) declares the FLAG_, POLICY_, AUTORESET_ and STREAM_
// constants, Runtime, EpisodeCounters, and the env's widths, State and Params; the env source
// defines action_bounds, env_reset, env_step, env_observe and env_expert (and, reset-free,
// env_reset_from).
#import common/rng
#import common/math

struct StepResult {
    reward: f32,
    terminated: bool,
    // The env's own truncation (the time limit's is added by finish_step).
    truncated: bool,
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

// The expert's draws for env i's current step.
fn expert_rng(i: u32) -> Rng {
    let e = episodes[i];
    var r = rng_new(rt.seed, STREAM_EXPERT, i, e.index);
    r.next = e.length * EXPERT_DRAWS_PER_STEP;
    return r;
}

// The counters of the episode after e's, as engine/src/cpu.rs's next_episode starts it.
fn next_episode(e: EpisodeCounters) -> EpisodeCounters {
    var n = e;
    n.index = e.index + 1u;
    n.length = 0u;
    n.ret = 0.0;
    return n;
}

// Autoreset NextStep: an env whose episode ended at the last step is held for this one; it
// shows the next episode's first observation (its state since the end), which the caller
// observes. Returns whether env i is held.
fn hold_for_next_step(i: u32) -> bool {
    if rt.autoreset == AUTORESET_NEXT_STEP && (flags[i] & (FLAG_TERMINATED | FLAG_TRUNCATED)) != 0u {
        write_policy_actions(i);
        reward[i] = 0.0;
        flags[i] = 0u;
        return true;
    }
    return false;
}

// The bookkeeping of env i's step with result r, its observation already written: counters,
// flags, reward and, where the episode ended, the final observations. Returns whether it
// ended; the caller then resets the env to `episodes[i].index` and, unless under NextStep
// (where obs keeps the terminal observation until the held step), observes it.
fn finish_step(i: u32, r: StepResult) -> bool {
    var e = episodes[i];
    e.length = e.length + 1u;
    e.ret = e.ret + r.reward;
    write_policy_actions(i);
    var f = select(0u, FLAG_TERMINATED, r.terminated) | select(0u, FLAG_SUCCESS, r.success);
    f = f | select(0u, FLAG_TRUNCATED, r.truncated) | select(0u, FLAG_NONFINITE_ACTION, nonfinite_action);
    if !r.terminated && e.length >= rt.max_steps {
        f = f | FLAG_TRUNCATED;
    }
    reward[i] = r.reward;
    let ended = (f & (FLAG_TERMINATED | FLAG_TRUNCATED)) != 0u;
    if ended {
        for (var k = 0u; k < OBS_DIM; k = k + 1u) {
            final_obs[i * OBS_DIM + k] = obs[i * OBS_DIM + k];
        }
        for (var k = 0u; k < PRIV_DIM; k = k + 1u) {
            final_priv_obs[i * PRIV_DIM + k] = priv_obs[i * PRIV_DIM + k];
        }
        e.final_length = e.length;
        e.final_return = e.ret;
        e.successes = e.successes + select(0u, 1u, (f & FLAG_SUCCESS) != 0u);
        e = next_episode(e);
    }
    flags[i] = f;
    episodes[i] = e;
    return ended;
}
