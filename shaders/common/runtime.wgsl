// The batched runtime of most envs: one invocation per env steps it (`env_step(i, &s)` on
// the invocation's own copy of the state), in workgroups of 64 envs. The bookkeeping is
// common/batch's.
#import common/batch

// 2-D dispatches for batches over 65535 workgroups.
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
        var r = expert_rng(i);
        expert_action = env_expert(s, rt.noise, &r);
    }
    if hold_for_next_step(i) {
        env_observe(i, s);
        return;
    }
    let r = env_step(i, &s);
    env_observe(i, s);
    if finish_step(i, r) {
        s = env_reset_from(i, episodes[i].index, s);
        if rt.autoreset != AUTORESET_NEXT_STEP {
            env_observe(i, s);
        }
    }
    states[i] = s;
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
    if i < rt.num_envs {
        env_observe(i, states[i]);
    }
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
    let e = episodes[i];
    if e.length > 0u {
        episodes[i] = next_episode(e);
        s = env_reset(i, e.index + 1u);
        states[i] = s;
    }
    env_observe(i, s);
    reward[i] = 0.0;
    flags[i] = 0u;
}
