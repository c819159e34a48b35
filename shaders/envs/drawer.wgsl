// Drawer pulling: the same model as envs/src/drawer.rs, line by line.
#import common/rng
#import common/math
#import common/arm


struct BarGrip {
    graspable: bool,
    width: f32,
    along: f32,
    up: f32,
    across: f32,
}

struct Subgoal {
    pos: vec3<f32>,
    yaw: f32,
}

fn action_bounds(k: u32) -> vec2<f32> {
    return vec2<f32>(-1.0, 1.0);
}

fn axis_out(s: State) -> vec3<f32> {
    let t = sincos(s.yaw);
    return vec3<f32>(-t.y, -t.x, 0.0);
}

fn axis_bar(s: State) -> vec3<f32> {
    let t = sincos(s.yaw);
    return vec3<f32>(-t.x, t.y, 0.0);
}

fn handle_at(s: State, q: f32) -> vec3<f32> {
    return v3(s.front) + axis_out(s) * (q + HANDLE_STANDOFF);
}

fn grasp_point(s: State, q: f32) -> vec3<f32> {
    let p = handle_at(s, q) + axis_bar(s) * s.grasp_along;
    return vec3<f32>(p.x, p.y, p.z + s.grasp_up);
}

fn misalignment(s: State) -> f32 {
    return s.arm.yaw - nearest_half(s.yaw, s.arm.yaw);
}

fn bar_grip(s: State, a: Arm) -> BarGrip {
    let bar = axis_bar(s);
    let r = arm_rot(a);
    let closing = r[0];
    let fingers = r[2];
    let d = v3(a.pos) - handle_at(s, s.opening);
    let along = dot(d, bar);
    let off = d - bar * along;
    let across = dot(off, closing);
    let up = dot(off, fingers);
    let skew = dot(closing, bar);
    let width = 2.0 * s.handle_r / sqrt(1.0 - skew * skew);
    let graspable = abs(skew) <= SKEW_SIN && abs(across) <= ARM_CENTRE_TOL && -up >= -s.handle_r
        && -up <= ARM_FINGER_LENGTH && abs(along) <= s.handle_half - ARM_FINGER_HALF_WIDTH;
    return BarGrip(graspable, width, along, up, across);
}

fn substep(s: ptr<function, State>, cmd: Command, h: f32) -> bool {
    let arm = (*s).arm;
    var next = arm_drive(arm, cmd, h);
    var bound = false;
    if arm.held == 1u && cmd.close {
        let out = axis_out(*s);
        let g = grasp_point(*s, (*s).opening);
        let rel = v3(next.pos) - g;
        let pull = dot(rel, out);
        let lat = rel - out * pull;
        let sm = sincos(next.yaw - nearest_half((*s).yaw, next.yaw)).x;
        let misaligned = length(lat) + LEVER * abs(sm);
        bound = (*s).friction * misaligned > abs(pull);
        var q = clip((*s).opening + pull, 0.0, (*s).travel);
        if bound {
            q = (*s).opening;
        }
        next.pos = a3(grasp_point(*s, q) + lat);
        for (var k = 0u; k < 3u; k = k + 1u) {
            next.vel[k] = (next.pos[k] - arm.pos[k]) / h;
        }
        (*s).speed = (q - (*s).opening) / h;
        (*s).opening = q;
        if length(lat) > params.slip_offset {
            next.held = 0u;
            next.width = arm_fingers(arm, true, 0.0, h);
        }
    } else {
        next.held = 0u;
        next.width = arm_fingers(arm, cmd.close, 0.0, h);
        let g = bar_grip(*s, next);
        if cmd.close && arm.held == 0u && g.graspable && arm.width >= g.width && next.width <= g.width {
            next.held = 1u;
            next.width = g.width;
            let r = arm_rot(next);
            next.pos = a3(v3(next.pos) - r[0] * g.across);
            (*s).grasp_along = g.along;
            (*s).grasp_up = g.up;
        }
        let v0 = (*s).speed;
        let slow = max(abs(v0) - params.coast_decel * (*s).friction * h, 0.0);
        let v = select(-slow, slow, v0 > 0.0);
        let moved = (*s).opening + v * h;
        let q = clip(moved, 0.0, (*s).travel);
        (*s).speed = select(0.0, v, q == moved);
        (*s).opening = q;
    }
    (*s).arm = next;
    return bound;
}

fn stage_of(s: State) -> u32 {
    if s.opening >= params.open_frac * s.travel {
        return STAGE_OPEN;
    }
    if s.arm.held == 1u {
        return select(STAGE_GRASPED, STAGE_HALF, s.opening >= 0.5 * s.travel);
    }
    return STAGE_REACH;
}

fn is_success(s: State) -> bool {
    return s.opening >= params.open_frac * s.travel && abs(s.speed) < params.rest_speed;
}

fn subgoal(s: State, stage: u32) -> Subgoal {
    let yaw = nearest_half(s.yaw, s.arm.yaw);
    if stage == STAGE_REACH {
        return Subgoal(handle_at(s, s.opening), yaw);
    }
    let p = handle_at(s, params.open_frac * s.travel + 0.01) + axis_bar(s) * s.grasp_along;
    return Subgoal(vec3<f32>(p.x, p.y, p.z + s.grasp_up), yaw);
}

fn env_reset(i: u32, episode: u32) -> State {
    var r = rng_new(rt.seed, STREAM_RESET, i, episode);
    var s: State;
    let fx = rng_uniform(&r, 0.15, 0.25);
    let fy = rng_uniform(&r, -0.1, 0.1);
    let fz = rng_uniform(&r, params.height_min, params.height_max);
    s.front = array<f32, 3>(fx, fy, fz);
    s.yaw = rng_uniform(&r, -params.yaw_max, params.yaw_max);
    s.travel = rng_uniform(&r, params.travel_min, params.travel_max);
    s.opening = rng_uniform(&r, 0.0, 0.02);
    s.friction = rng_uniform(&r, params.friction_min, params.friction_max);
    s.handle_r = rng_uniform(&r, params.handle_r_min, params.handle_r_max);
    s.handle_half = rng_uniform(&r, 0.04, 0.06);
    let ax = rng_uniform(&r, -0.1, 0.0);
    let ay = rng_uniform(&r, -0.05, 0.05);
    let az = rng_uniform(&r, 0.17, 0.23);
    s.arm = arm_at(vec3<f32>(ax, ay, az), 0.0, 0.0);
    s.speed = 0.0;
    s.grasp_along = 0.0;
    s.grasp_up = 0.0;
    s.bound = 0u;
    s.lateral = 0.0;
    s.max_stage = 0u;
    s._pad = 0u;
    return s;
}

fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    let cmd = command_from_action(vec3<f32>(action(i, 0u), action(i, 1u), action(i, 2u)), 0.0, action(i, 3u), action(i, 4u));
    let h = params.dt / f32(SUBSTEPS);
    var bound = false;
    for (var k = 0u; k < SUBSTEPS; k = k + 1u) {
        bound = substep(s, cmd, h) || bound;
    }
    (*s).bound = select(0u, 1u, bound);
    (*s).lateral = 0.0;
    if (*s).arm.held == 1u {
        let out = axis_out(*s);
        let rel = v3((*s).arm.pos) - grasp_point(*s, (*s).opening);
        (*s).lateral = length(rel - out * dot(rel, out));
    }
    let stage = stage_of(*s);
    let new_stages = select(0u, stage - (*s).max_stage, stage > (*s).max_stage);
    (*s).max_stage = max((*s).max_stage, stage);
    let success = is_success(*s);
    let goal = subgoal(*s, stage);
    let dense = pose_reward(v3((*s).arm.pos), arm_rot((*s).arm), goal.pos, rot(goal.yaw, 0.0), params.sigma_pos, params.sigma_rot);
    let reward = params.w_stage * f32(new_stages) + select(0.0, params.w_success, success) + params.w_dense * dense
        - select(0.0, params.w_bind, bound);
    return StepResult(reward, success, false, success);
}

fn env_observe(i: u32, s: State) {
    let a = s.arm;
    let hd = handle_at(s, s.opening);
    let b = i * OBS_DIM;
    let ao = arm_observation(a);
    for (var k = 0u; k < 9u; k = k + 1u) {
        obs[b + k] = ao[k];
    }
    obs[b + 9u] = hd.x;
    obs[b + 10u] = hd.y;
    obs[b + 11u] = hd.z;
    obs[b + 12u] = s.yaw;
    obs[b + 13u] = s.opening;
    obs[b + 14u] = s.speed;
    let stage = stage_of(s);
    let goal = subgoal(s, stage);
    let p = i * PRIV_DIM;
    priv_obs[p] = f32(s.bound);
    priv_obs[p + 1u] = s.lateral;
    priv_obs[p + 2u] = misalignment(s);
    priv_obs[p + 3u] = s.friction;
    priv_obs[p + 4u] = s.travel;
    priv_obs[p + 5u] = s.handle_r;
    priv_obs[p + 6u] = f32(stage);
    priv_obs[p + 7u] = goal.pos.x;
    priv_obs[p + 8u] = goal.pos.y;
    priv_obs[p + 9u] = goal.pos.z;
    priv_obs[p + 10u] = goal.yaw;
    priv_obs[p + 11u] = f32(s.max_stage);
}

// The expert of Drawer::expert.
fn env_expert(s: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    let a = s.arm;
    let yaw = nearest_half(s.yaw, a.yaw);
    var goal: vec3<f32>;
    var close: bool;
    if a.held == 1u {
        let want = params.open_frac * s.travel + 0.01;
        let q = select(min(s.opening + 0.03, want), s.opening, s.opening >= want);
        goal = grasp_point(s, q);
        close = true;
    } else {
        let g = approach(a, handle_at(s, s.opening), yaw, 2.0 * s.handle_r);
        goal = g.goal;
        close = g.close;
    }
    let c = steer(a, goal, yaw, 0.0, close);
    var out: array<f32, ACT_DIM>;
    for (var k = 0u; k < 3u; k = k + 1u) {
        out[k] = c.t[k] + noise * rng_normal(r);
    }
    out[3] = c.yaw + noise * rng_normal(r);
    out[4] = c.grip + noise * rng_normal(r);
    return out;
}
