// The batched runtime of envs whose step is parallel inside one env (belt's particles): one
// workgroup of GROUP_THREADS invocations per env, its state in workgroup memory (`state`).
// Every lane calls `env_load(i, lane)` and `env_store(i, lane)` (between `states[i]` and
// `state`, each lane its share), `env_reset(i, episode, lane)` and `env_step(i, lane)`, which
// may use workgroup barriers and writes the new state's observation (the env judges the
// state once for reward and observation, as its CPU step does); `env_observe(i)` and
// `env_expert(noise, &r)` run on lane 0, which
// also keeps the books (common/batch). Why no `State` values and no whole-struct copies: a
// private copy of a large state is what GPUs handle worst, and llvmpipe compiles either into
// code that took minutes to build.
#import common/batch

// From the workgroup id, which is uniform, so that the early return keeps later barriers in
// uniform control flow (2-D dispatches for batches over 65535 workgroups).
fn group_index(wg: vec3<u32>) -> u32 {
    return wg.x + wg.y * (rt.row_threads / GROUP_THREADS);
}

var<workgroup> state: State;
// Lane 0's answer to a question every lane branches on (a barrier must be reached by all),
// and the episode it started.
var<workgroup> lane0_says: u32;
var<workgroup> lane0_episode: u32;

@compute @workgroup_size(GROUP_THREADS)
fn step_main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let i = group_index(wg);
    if i >= rt.num_envs {
        return;
    }
    env_load(i, lane);
    workgroupBarrier();
    if lane == 0u {
        nonfinite_action = false;
        if rt.policy == POLICY_EXPERT {
            var r = expert_rng(i);
            expert_action = env_expert(rt.noise, &r);
        }
        lane0_says = select(0u, 1u, hold_for_next_step(i));
        if lane0_says == 1u {
            env_observe(i);
        }
    }
    if workgroupUniformLoad(&lane0_says) == 1u {
        return;
    }
    let r = env_step(i, lane);
    if lane == 0u {
        lane0_says = select(0u, 1u, finish_step(i, r));
        lane0_episode = episodes[i].index;
    }
    if workgroupUniformLoad(&lane0_says) == 1u {
        env_reset(i, lane0_episode, lane);
        workgroupBarrier();
        if lane == 0u && rt.autoreset != AUTORESET_NEXT_STEP {
            env_observe(i);
        }
    }
    workgroupBarrier();
    env_store(i, lane);
}

// Resets every env to the episode index already in `episodes` (0 after a host reset).
@compute @workgroup_size(GROUP_THREADS)
fn reset_main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let i = group_index(wg);
    if i >= rt.num_envs {
        return;
    }
    env_reset(i, episodes[i].index, lane);
    workgroupBarrier();
    if lane == 0u {
        env_observe(i);
        flags[i] = 0u;
        reward[i] = 0.0;
    }
    env_store(i, lane);
}

// Recomputes the observations of states written by the host.
@compute @workgroup_size(GROUP_THREADS)
fn observe_main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let i = group_index(wg);
    if i >= rt.num_envs {
        return;
    }
    env_load(i, lane);
    workgroupBarrier();
    if lane == 0u {
        env_observe(i);
    }
}

// As common/runtime's reset_masked_main.
@compute @workgroup_size(GROUP_THREADS)
fn reset_masked_main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let i = group_index(wg);
    if i >= rt.num_envs {
        return;
    }
    // Read by every lane before lane 0 may write it.
    let e = episodes[i];
    if lane == 0u {
        // 0: not masked; 1: masked at its first step, observed as it is; 2: a fresh episode.
        lane0_says = select(0u, select(1u, 2u, e.length > 0u), reset_mask[i] != 0u);
    }
    let what = workgroupUniformLoad(&lane0_says);
    if what == 0u {
        return;
    }
    if what == 2u {
        env_reset(i, e.index + 1u, lane);
    } else {
        env_load(i, lane);
    }
    workgroupBarrier();
    if lane == 0u {
        if what == 2u {
            episodes[i] = next_episode(e);
        }
        env_observe(i);
        reward[i] = 0.0;
        flags[i] = 0u;
    }
    if what == 2u {
        env_store(i, lane);
    }
}
