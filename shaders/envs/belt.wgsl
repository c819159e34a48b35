// Belt installation: the same model as envs/src/belt.rs, line by line. One workgroup per
// belt (Belt::gpu_threads; common/runtime_group): its state in workgroup memory, one lane per
// particle, the constraints solved in rounds of disjoint pairs.
#import common/rng
#import common/math
#import common/arm

const F32_MAX: f32 = 3.40282347e38;

struct Carry {
    u: vec2<f32>,
    beyond: vec2<f32>,
}

fn action_bounds(k: u32) -> vec2<f32> {
    return vec2<f32>(-1.0, 1.0);
}

// The particles of the workgroup's belt (common/runtime_group's `state`).
fn point(k: u32) -> vec3<f32> {
    return vec3<f32>(state.x[3u * k], state.x[3u * k + 1u], state.x[3u * k + 2u]);
}

fn set_point(k: u32, p: vec3<f32>) {
    state.x[3u * k] = p.x;
    state.x[3u * k + 1u] = p.y;
    state.x[3u * k + 2u] = p.z;
}

fn norm3(a: vec3<f32>) -> f32 {
    return sqrt(a.x * a.x + a.y * a.y + a.z * a.z);
}

fn distance(i: u32, j: u32, rest: f32, k: f32, pinned: u32) {
    let wi = select(1.0, 0.0, i == pinned);
    let wj = select(1.0, 0.0, j == pinned);
    let d = point(j) - point(i);
    let len = norm3(d);
    if len < 1e-9 || wi + wj == 0.0 {
        return;
    }
    let c = k * (len - rest) / (len * (wi + wj));
    set_point(i, point(i) + wi * c * d);
    set_point(j, point(j) - wj * c * d);
}

fn collide(k: u32) {
    var p = point(k);
    for (var which = 0u; which < 2u; which = which + 1u) {
        let c = select(pulley(state.pulley_b), pulley(state.pulley_a), which == 0u);
        let dx = p.x - c.x;
        let dy = p.y - c.y;
        let d = sqrt(dx * dx + dy * dy);
        let top = PEG_HEIGHT + BELT_RADIUS;
        let in_cap = p.z > PEG_HEIGHT - CAP_THICKNESS - BELT_RADIUS;
        let radius = select(PEG_RADIUS, CAP_RADIUS, in_cap) + BELT_RADIUS;
        if p.z >= top || d >= radius {
            continue;
        }
        let side = radius - d;
        let up = top - p.z;
        let below = PEG_HEIGHT - CAP_THICKNESS - BELT_RADIUS;
        let down = select(F32_MAX, p.z - below, in_cap && d >= PEG_RADIUS + BELT_RADIUS);
        if side <= up && side <= down {
            var ux = 1.0;
            var uy = 0.0;
            if d > 1e-9 {
                ux = dx / d;
                uy = dy / d;
            }
            p.x = c.x + ux * radius;
            p.y = c.y + uy * radius;
        } else if up <= down {
            p.z = top;
        } else {
            p.z = below;
        }
    }
    if p.z < BELT_RADIUS {
        p.z = BELT_RADIUS;
    }
    set_point(k, p);
}

fn encloses(c: vec2<f32>) -> bool {
    var inside = false;
    for (var i = 0u; i < PARTICLES; i = i + 1u) {
        let j = (i + 1u) % PARTICLES;
        let xi = state.x[3u * i];
        let yi = state.x[3u * i + 1u];
        let xj = state.x[3u * j];
        let yj = state.x[3u * j + 1u];
        if (yi > c.y) != (yj > c.y) {
            let x = xi + (c.y - yi) * (xj - xi) / (yj - yi);
            if x > c.x {
                inside = !inside;
            }
        }
    }
    return inside;
}

fn stretch_ratio() -> f32 {
    var len = 0.0;
    for (var i = 0u; i < PARTICLES; i = i + 1u) {
        let j = (i + 1u) % PARTICLES;
        let d = vec3<f32>(state.x[3u * j] - state.x[3u * i], state.x[3u * j + 1u] - state.x[3u * i + 1u], state.x[3u * j + 2u] - state.x[3u * i + 2u]);
        len = len + norm3(d);
    }
    return len / state.rest_length;
}

fn carry_point() -> Carry {
    let dx = state.pulley_b[0] - state.pulley_a[0];
    let dy = state.pulley_b[1] - state.pulley_a[1];
    let d = sqrt(dx * dx + dy * dy);
    let u = vec2<f32>(dx / d, dy / d);
    return Carry(u, vec2<f32>(state.pulley_b[0] + u.x * CARRY_BEYOND, state.pulley_b[1] + u.y * CARRY_BEYOND));
}

fn pulley(a: array<f32, 2>) -> vec2<f32> {
    return vec2<f32>(a[0], a[1]);
}

// One substep of the workgroup's belt, every lane calling: the arm and the pinch on lane 0,
// then one particle (or one constraint) per lane, in the order of envs/src/belt.rs.
fn substep(lane: u32, cmd: Command, h: f32) {
    if lane == 0u {
        var next = arm_drive(state.arm, cmd, h);
        if state.arm.held == 1u && cmd.close {
            next.width = arm_fingers(state.arm, true, 2.0 * BELT_RADIUS, h);
        } else {
            next.held = 0u;
            next.width = arm_fingers(state.arm, cmd.close, 0.0, h);
            if cmd.close && state.arm.held == 0u && state.arm.width > 2.0 * BELT_RADIUS && next.width <= 2.0 * BELT_RADIUS {
                var best = 0u;
                var best_d = F32_MAX;
                for (var k = 0u; k < PARTICLES; k = k + 1u) {
                    let d = norm3(point(k) - v3(next.pos));
                    if d < best_d {
                        best = k;
                        best_d = d;
                    }
                }
                if best_d <= PINCH_RADIUS {
                    next.held = 1u;
                    next.width = 2.0 * BELT_RADIUS;
                    state.pinched = best;
                }
            }
        }
        state.arm = next;
    }
    workgroupBarrier();
    let pinned = select(PARTICLES, state.pinched, state.arm.held == 1u);
    if lane < PARTICLES {
        let x = point(lane);
        let prev = vec3<f32>(state.prev[3u * lane], state.prev[3u * lane + 1u], state.prev[3u * lane + 2u]);
        var p = x + (x - prev) * (1.0 - state.damping * h);
        p.z = p.z - GRAVITY * h * h;
        if lane == pinned {
            p = v3(state.arm.pos);
        }
        set_point(lane, p);
        state.prev[3u * lane] = x.x;
        state.prev[3u * lane + 1u] = x.y;
        state.prev[3u * lane + 2u] = x.z;
    }
    workgroupBarrier();
    let seg = state.rest_length / f32(PARTICLES);
    for (var it = 0u; it < ITERATIONS; it = it + 1u) {
        // Each round's pairs are disjoint: one lane each, no two touching a particle.
        for (var round = 0u; round < 2u; round = round + 1u) {
            if lane < PARTICLES / 2u {
                let a = 2u * lane + round;
                distance(a, (a + 1u) % PARTICLES, seg, state.stretch_k, pinned);
            }
            workgroupBarrier();
        }
        for (var round = 0u; round < 2u; round = round + 1u) {
            if lane < PARTICLES / 2u {
                let a = 4u * (lane / 2u) + lane % 2u + 2u * round;
                distance(a, (a + 2u) % PARTICLES, 2.0 * seg, state.bend_k, pinned);
            }
            workgroupBarrier();
        }
        if lane < PARTICLES && lane != pinned {
            collide(lane);
        }
        workgroupBarrier();
    }
    if lane < PARTICLES && state.x[3u * lane + 2u] <= BELT_RADIUS + 1e-4 && lane != pinned {
        for (var a = 0u; a < 2u; a = a + 1u) {
            let p = state.prev[3u * lane + a];
            state.x[3u * lane + a] = p + (state.x[3u * lane + a] - p) * (1.0 - state.table_friction);
        }
    }
    workgroupBarrier();
}

fn in_grooves() -> bool {
    for (var k = 0u; k < PARTICLES; k = k + 1u) {
        if !(state.x[3u * k + 2u] < PEG_HEIGHT - CAP_THICKNESS) {
            return false;
        }
    }
    return true;
}

fn around_both() -> bool {
    return encloses(pulley(state.pulley_a)) && encloses(pulley(state.pulley_b));
}

fn seated(stretch: f32, around: bool) -> bool {
    return state.arm.held == 0u && around && in_grooves() && stretch >= 1.0 && stretch <= params.max_stretch;
}

fn stage_of(stretch: f32) -> u32 {
    let around = around_both();
    if seated(stretch, around) {
        return STAGE_SEATED;
    }
    if around {
        return STAGE_OVER;
    }
    if state.arm.held == 1u && stretch >= 1.0 {
        return STAGE_TAUT;
    }
    return select(STAGE_REACH, STAGE_PINCHED, state.arm.held == 1u);
}

fn pinch_target() -> u32 {
    let c = carry_point();
    var best = 0u;
    var best_d = -F32_MAX;
    for (var k = 0u; k < PARTICLES; k = k + 1u) {
        let d = (state.x[3u * k] - state.pulley_a[0]) * c.u.x + (state.x[3u * k + 1u] - state.pulley_a[1]) * c.u.y;
        if d > best_d {
            best = k;
            best_d = d;
        }
    }
    return best;
}

fn subgoal(stage: u32) -> vec3<f32> {
    let c = carry_point();
    if stage == STAGE_REACH {
        return point(pinch_target());
    }
    if stage == STAGE_PINCHED {
        return vec3<f32>(c.beyond, PEG_HEIGHT + 0.03);
    }
    if stage == STAGE_TAUT || stage == STAGE_OVER {
        return vec3<f32>(c.beyond, 0.008);
    }
    return vec3<f32>(c.beyond, 0.15);
}

// Moves the belt between `states[i]` and the workgroup's `state`: the particles a share per
// lane, the rest on lane 0 (no whole-struct copy: see common/runtime_group).
fn env_load(i: u32, lane: u32) {
    for (var k = lane; k < 3u * PARTICLES; k = k + GROUP_THREADS) {
        state.x[k] = states[i].x[k];
        state.prev[k] = states[i].prev[k];
    }
    if lane == 0u {
        state.arm = states[i].arm;
        state.pulley_a = states[i].pulley_a;
        state.pulley_b = states[i].pulley_b;
        state.rest_length = states[i].rest_length;
        state.stretch_k = states[i].stretch_k;
        state.bend_k = states[i].bend_k;
        state.damping = states[i].damping;
        state.table_friction = states[i].table_friction;
        state.pinched = states[i].pinched;
        state.max_stage = states[i].max_stage;
        state.pad0 = states[i].pad0;
    }
}

fn env_store(i: u32, lane: u32) {
    for (var k = lane; k < 3u * PARTICLES; k = k + GROUP_THREADS) {
        states[i].x[k] = state.x[k];
        states[i].prev[k] = state.prev[k];
    }
    if lane == 0u {
        states[i].arm = state.arm;
        states[i].pulley_a = state.pulley_a;
        states[i].pulley_b = state.pulley_b;
        states[i].rest_length = state.rest_length;
        states[i].stretch_k = state.stretch_k;
        states[i].bend_k = state.bend_k;
        states[i].damping = state.damping;
        states[i].table_friction = state.table_friction;
        states[i].pinched = state.pinched;
        states[i].max_stage = state.max_stage;
        states[i].pad0 = state.pad0;
    }
}

// Every lane draws the same numbers (counter-based); lane 0 writes the belt's parameters and
// the arm, lane k particle k.
fn env_reset(i: u32, episode: u32, lane: u32) {
    var d = rng_new(rt.seed, STREAM_RESET, i, episode);
    let spacing = rng_uniform(&d, params.spacing_min, params.spacing_max);
    let shift = rng_uniform(&d, -0.03, 0.03);
    let a = vec2<f32>(PULLEY_X, shift - 0.5 * spacing);
    let stretch_k = rng_uniform(&d, params.stretch_k_min, params.stretch_k_max);
    let bend_k = rng_uniform(&d, params.bend_k_min, params.bend_k_max);
    let damping = rng_uniform(&d, params.damping_min, params.damping_max);
    let table_friction = rng_uniform(&d, params.friction_min, params.friction_max);
    let around = 2.0 * spacing + TAU * (PEG_RADIUS + BELT_RADIUS);
    let rest_length = rng_uniform(&d, params.slack_min, params.slack_max) * around;
    let radius = rest_length / TAU;
    let room = radius - PEG_RADIUS - 2.0 * BELT_RADIUS - 0.005;
    let o = sincos(rng_uniform(&d, -PI, PI));
    let off = rng_uniform(&d, 0.0, room);
    let cx = a.x + off * o.y;
    let cy = a.y + off * o.x;
    let phase = rng_uniform(&d, 0.0, TAU);
    if lane < PARTICLES {
        let t = sincos(phase + TAU * f32(lane) / f32(PARTICLES));
        let p = vec3<f32>(cx + radius * t.y, cy + radius * t.x, BELT_RADIUS);
        set_point(lane, p);
        state.prev[3u * lane] = p.x;
        state.prev[3u * lane + 1u] = p.y;
        state.prev[3u * lane + 2u] = p.z;
    }
    let ax = rng_uniform(&d, 0.0, 0.1);
    let ay = rng_uniform(&d, -0.1, 0.1);
    let az = rng_uniform(&d, 0.12, 0.18);
    if lane == 0u {
        state.pulley_a = array<f32, 2>(a.x, a.y);
        state.pulley_b = array<f32, 2>(PULLEY_X, shift + 0.5 * spacing);
        state.stretch_k = stretch_k;
        state.bend_k = bend_k;
        state.damping = damping;
        state.table_friction = table_friction;
        state.rest_length = rest_length;
        state.arm = arm_at(vec3<f32>(ax, ay, az), 0.0, 0.0);
        state.pinched = 0u;
        state.max_stage = 0u;
        state.pad0 = 0u;
    }
}

// Every lane calls; lane 0 judges the new state once, for the reward and the observation it
// writes (as Belt::step_one and observe_at do), and its result is the step's.
fn env_step(i: u32, lane: u32) -> StepResult {
    var cmd: Command;
    if lane == 0u {
        cmd = command_from_action(vec3<f32>(action(i, 0u), action(i, 1u), action(i, 2u)), 0.0, action(i, 3u), action(i, 4u));
    }
    let h = params.dt / f32(SUBSTEPS);
    for (var k = 0u; k < SUBSTEPS; k = k + 1u) {
        substep(lane, cmd, h);
    }
    var out = StepResult(0.0, false, false, false);
    if lane == 0u {
        let stretch = stretch_ratio();
        let stage = stage_of(stretch);
        let new_stages = select(0u, stage - state.max_stage, stage > state.max_stage);
        state.max_stage = max(state.max_stage, stage);
        let success = stage == STAGE_SEATED;
        let goal = subgoal(stage);
        let a = state.arm;
        let dense = pose_reward(v3(a.pos), arm_rot(a), goal, rot(a.yaw, 0.0), params.sigma_pos, params.sigma_rot);
        let reward = params.w_stage * f32(new_stages) + select(0.0, params.w_success, success) + params.w_dense * dense;
        out = StepResult(reward, success, false, success);
        observe_at(i, stretch, stage, goal);
    }
    return out;
}

// Of the workgroup's state (lane 0).
fn env_observe(i: u32) {
    let stretch = stretch_ratio();
    let stage = stage_of(stretch);
    observe_at(i, stretch, stage, subgoal(stage));
}

fn observe_at(i: u32, stretch: f32, stage: u32, goal: vec3<f32>) {
    let a = state.arm;
    let b = i * OBS_DIM;
    let ao = arm_observation(a);
    for (var k = 0u; k < 9u; k = k + 1u) {
        obs[b + k] = ao[k];
    }
    obs[b + 9u] = state.pulley_a[0];
    obs[b + 10u] = state.pulley_a[1];
    obs[b + 11u] = state.pulley_b[0];
    obs[b + 12u] = state.pulley_b[1];
    for (var k = 0u; k < 8u; k = k + 1u) {
        for (var c = 0u; c < 3u; c = c + 1u) {
            obs[b + 13u + 3u * k + c] = state.x[9u * k + c];
        }
    }
    let p = i * PRIV_DIM;
    for (var k = 0u; k < 3u * PARTICLES; k = k + 1u) {
        priv_obs[p + k] = state.x[k];
    }
    let t = p + 3u * PARTICLES;
    priv_obs[t] = state.stretch_k;
    priv_obs[t + 1u] = state.bend_k;
    priv_obs[t + 2u] = state.damping;
    priv_obs[t + 3u] = state.rest_length;
    priv_obs[t + 4u] = stretch;
    priv_obs[t + 5u] = select(-1.0, f32(state.pinched), a.held == 1u);
    priv_obs[t + 6u] = f32(stage);
    priv_obs[t + 7u] = goal.x;
    priv_obs[t + 8u] = goal.y;
    priv_obs[t + 9u] = goal.z;
    priv_obs[t + 10u] = f32(state.max_stage);
    priv_obs[t + 11u] = state.table_friction;
}

// The expert of Belt::expert, for the workgroup's state (lane 0).
fn env_expert(noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    let a = state.arm;
    let c = carry_point();
    let high = PEG_HEIGHT + 0.03;
    let past_b = (a.pos[0] - state.pulley_b[0]) * c.u.x + (a.pos[1] - state.pulley_b[1]) * c.u.y > 0.6 * CARRY_BEYOND;
    var goal: vec3<f32>;
    var close: bool;
    if a.held == 1u {
        if !past_b {
            if a.pos[2] < high - 0.01 {
                goal = vec3<f32>(a.pos[0], a.pos[1], high);
            } else {
                goal = vec3<f32>(c.beyond, high);
            }
            close = true;
        } else if a.pos[2] > 0.015 {
            goal = vec3<f32>(c.beyond, 0.008);
            close = true;
        } else {
            goal = v3(a.pos);
            close = false;
        }
    } else if around_both() {
        goal = vec3<f32>(a.pos[0], a.pos[1], 0.15);
        close = false;
    } else {
        let g = approach(a, point(pinch_target()), 0.0, 2.0 * BELT_RADIUS);
        goal = g.goal;
        close = g.close;
    }
    let st = steer(a, goal, 0.0, 0.0, close);
    var out: array<f32, ACT_DIM>;
    for (var k = 0u; k < 3u; k = k + 1u) {
        out[k] = st.t[k] + noise * rng_normal(r);
    }
    out[3] = st.yaw + noise * rng_normal(r);
    out[4] = st.grip + noise * rng_normal(r);
    return out;
}
