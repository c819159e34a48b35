// Cube insertion, top and side: the same model as envs/src/insert.rs, line by line. State, Params,
// the widths, the constants and SIDE (the variant) are generated from envs/src/insert.rs.
#import common/rng
#import common/math
#import common/arm

const FRAC_PI_4: f32 = 0.785398163397448;

struct HoleView {
    q: vec3<f32>,
    e: vec3<f32>,
    deep: f32,
    in_hole: bool,
    angle: f32,
}

struct Resolved {
    pos: vec3<f32>,
    rotated_back: bool,
    cut: f32,
}

struct Subgoal {
    pos: vec3<f32>,
    yaw: f32,
    pitch: f32,
}

fn action_bounds(k: u32) -> vec2<f32> {
    return vec2<f32>(-1.0, 1.0);
}

fn hole_rot(s: State) -> mat3x3<f32> {
    return rot(s.hole_yaw, s.tilt);
}

fn cube_rot(s: State) -> mat3x3<f32> {
    return rot(s.cube_yaw, s.cube_pitch);
}

fn view(s: State, pos: vec3<f32>, r: mat3x3<f32>) -> HoleView {
    let rh = hole_rot(s);
    let q = transpose(rh) * (pos - v3(s.hole));
    let rel = transpose(rh) * r;
    let e = cube_extents(rel, s.cube_half);
    let w = s.cube_half + s.clearance;
    let deep = e.z - q.z;
    // Lined up with the hole beneath the container's body is not in it.
    let in_hole = deep > EPS && deep < s.hole_depth + BODY_EXTRA && abs(q.x) + e.x <= w + EPS
        && abs(q.y) + e.y <= w + EPS;
    return HoleView(q, e, deep, in_hole, cube_angle(rel));
}

fn copysign(x: f32, s: f32) -> f32 {
    return select(abs(x), -abs(x), s < 0.0 || (s == 0.0 && (bitcast<u32>(s) & 0x80000000u) != 0u));
}

fn resolve(s: State, pos: vec3<f32>, r: mat3x3<f32>) -> Resolved {
    let rh = hole_rot(s);
    let prev = view(s, v3(s.cube), cube_rot(s));
    let w = s.cube_half + s.clearance;
    let prev_beside = prev.deep > EPS && !prev.in_hole;
    var rotated_back = false;
    var e = cube_extents(transpose(rh) * r, s.cube_half);
    if prev.in_hole && (e.x > w || e.y > w) {
        rotated_back = true;
        e = prev.e;
    }
    let q0 = transpose(rh) * (pos - v3(s.hole));
    var q = q0;
    var cut = 0.0;
    let deep = e.z - q.z;
    let fits = abs(q.x) + e.x <= w + EPS && abs(q.y) + e.y <= w + EPS;
    if prev.in_hole || (deep > EPS && fits && !prev_beside) {
        let lu = max(w - e.x, 0.0);
        let lv = max(w - e.y, 0.0);
        let u = clip(q.x, -lu, lu);
        let v = clip(q.y, -lv, lv);
        let lateral = abs(u - q.x) + abs(v - q.y);
        q.x = u;
        q.y = v;
        let inward = prev.q.z - q.z;
        if inward > 0.0 {
            q.z = q.z + min(inward, s.friction * lateral);
        }
        let bottom = max(e.z - q.z - s.hole_depth, 0.0);
        q.z = q.z + bottom;
        cut = cut + lateral + bottom;
    } else if deep > EPS && deep - 2.0 * e.z < s.hole_depth + BODY_EXTRA {
        let over = abs(q.x) - e.x < BLOCK_HALF - EPS && abs(q.y) - e.y < BLOCK_HALF - EPS;
        if over && prev_beside {
            if abs(prev.q.x) - prev.e.x >= BLOCK_HALF - EPS {
                let u = copysign(BLOCK_HALF + e.x, prev.q.x);
                cut = cut + abs(u - q.x);
                q.x = u;
            } else if abs(prev.q.y) - prev.e.y >= BLOCK_HALF - EPS {
                let v = copysign(BLOCK_HALF + e.y, prev.q.y);
                cut = cut + abs(v - q.y);
                q.y = v;
            } else {
                let stop = vec3<f32>(prev.q.x, prev.q.y, min(prev.q.z, -(s.hole_depth + BODY_EXTRA) - e.z));
                cut = cut + length(stop - q);
                q = stop;
            }
        } else if over {
            cut = cut + deep;
            q.z = e.z;
        }
    }
    var p = pos + rh * (q - q0);
    var world = r;
    if rotated_back {
        world = cube_rot(s);
    }
    let ez = cube_extents(world, s.cube_half).z;
    if p.z < ez {
        cut = cut + ez - p.z;
        p.z = ez;
    }
    return Resolved(p, rotated_back, cut);
}

fn substep(s: ptr<function, State>, cmd: Command, h: f32) -> f32 {
    let arm = (*s).arm;
    var next = arm_drive(arm, cmd, h);
    var cut = 0.0;
    let grasp = v3((*s).grasp);
    if arm.held == 1u && cmd.close {
        let r = arm_rot(next);
        let c = resolve(*s, v3(next.pos) + r * grasp, r);
        if c.rotated_back {
            next.yaw = arm.yaw;
            next.pitch = arm.pitch;
        }
        let r2 = arm_rot(next);
        next.pos = a3(c.pos - r2 * grasp);
        for (var k = 0u; k < 3u; k = k + 1u) {
            next.vel[k] = (next.pos[k] - arm.pos[k]) / h;
        }
        (*s).cube = a3(c.pos);
        (*s).cube_yaw = next.yaw;
        (*s).cube_pitch = next.pitch;
        (*s).cube_vz = 0.0;
        cut = c.cut;
    } else {
        next.held = 0u;
        next.width = arm_fingers(arm, cmd.close, 0.0, h);
        let half = vec3<f32>((*s).cube_half);
        let g = grip(arm_rot(next), v3(next.pos), v3((*s).cube), cube_rot(*s), half);
        if cmd.close && arm.held == 0u && g.graspable && arm.width >= g.width && next.width <= g.width {
            next.held = 1u;
            next.width = g.held_width;
            let local = vec3<f32>(0.0, g.local.y, g.local.z);
            (*s).grasp = a3(local);
            (*s).cube = a3(v3(next.pos) + arm_rot(next) * local);
            (*s).cube_yaw = next.yaw;
            (*s).cube_pitch = next.pitch;
            (*s).cube_vz = 0.0;
        } else {
            (*s).cube_vz = (*s).cube_vz - GRAVITY * h;
            let r = cube_rot(*s);
            let cube = v3((*s).cube);
            let c = resolve(*s, vec3<f32>(cube.x, cube.y, cube.z + (*s).cube_vz * h), r);
            if c.cut > CONTACT_STOP {
                (*s).cube_vz = 0.0;
            }
            (*s).cube = a3(c.pos);
        }
    }
    (*s).arm = next;
    return cut;
}

fn stage_of(s: State, v: HoleView) -> u32 {
    if v.in_hole {
        return STAGE_INSERT;
    }
    if s.arm.held == 1u {
        let mouth = abs(v.q.x) <= 0.005 && abs(v.q.y) <= 0.005 && v.deep > -0.05 && v.angle <= 0.15;
        return select(STAGE_CARRY, STAGE_ALIGNED, mouth);
    }
    return STAGE_REACH;
}

fn is_success(s: State, v: HoleView) -> bool {
    return v.in_hole && v.deep >= s.hole_depth - params.seat_tol && sqrt(v.q.x * v.q.x + v.q.y * v.q.y) <= params.pos_tol
        && v.angle <= params.ori_tol;
}

// The hole's yaw, or for an upright hole its quarter turn nearest the arm's (Insert::aligned_rot).
fn aligned_yaw(s: State) -> f32 {
    return select(nearest_quarter(s.hole_yaw, s.arm.yaw), s.hole_yaw, s.tilt > 0.0);
}

fn subgoal(s: State, stage: u32) -> Subgoal {
    let grasp = select(vec3<f32>(0.0), v3(s.grasp), s.arm.held == 1u);
    if stage == STAGE_REACH {
        return Subgoal(v3(s.cube), nearest_quarter(s.cube_yaw, s.arm.yaw), s.cube_pitch);
    }
    let yaw = aligned_yaw(s);
    let pitch = s.tilt;
    let r = rot(yaw, pitch);
    let along = select(s.cube_half - s.hole_depth, s.cube_half + 0.03, stage == STAGE_CARRY);
    let cube = v3(s.hole) + r[2] * along;
    return Subgoal(cube - r * grasp, yaw, pitch);
}

fn env_reset(i: u32, episode: u32) -> State {
    var r = rng_new(rt.seed, STREAM_RESET, i, episode);
    var s: State;
    let cube_half = rng_uniform(&r, params.cube_half_min, params.cube_half_max);
    let cx = rng_uniform(&r, -0.2, -0.05);
    let cy = rng_uniform(&r, -0.15, 0.15);
    s.cube = array<f32, 3>(cx, cy, cube_half);
    s.cube_yaw = rng_uniform(&r, -FRAC_PI_4, FRAC_PI_4);
    s.tilt = rng_uniform(&r, params.tilt_min, params.tilt_max);
    s.hole_yaw = rng_uniform(&r, -params.hole_yaw_max, params.hole_yaw_max);
    s.hole_depth = rng_uniform(&r, params.depth_min, params.depth_max);
    let t = sincos(s.tilt);
    let hx = rng_uniform(&r, 0.06, 0.16);
    let hy = rng_uniform(&r, -0.12, 0.12);
    s.hole = array<f32, 3>(hx, hy, (s.hole_depth + BODY_EXTRA) * t.y + BLOCK_HALF * t.x);
    let ax = rng_uniform(&r, -0.03, 0.03);
    let ay = rng_uniform(&r, -0.03, 0.03);
    let az = rng_uniform(&r, 0.17, 0.23);
    s.arm = arm_at(vec3<f32>(ax, ay, az), 0.0, 0.0);
    s.cube_pitch = 0.0;
    s.cube_vz = 0.0;
    s.grasp = array<f32, 3>(0.0, 0.0, 0.0);
    s.cube_half = cube_half;
    s.clearance = rng_uniform(&r, params.clearance_min, params.clearance_max);
    s.friction = rng_uniform(&r, params.friction_min, params.friction_max);
    s.max_stage = 0u;
    s.contact = 0.0;
    return s;
}

fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    var pitch = 0.0;
    var yaw = action(i, 3u);
    var g = action(i, 4u);
    if SIDE {
        pitch = action(i, 3u);
        yaw = action(i, 4u);
        g = action(i, 5u);
    }
    let cmd = command_from_action(vec3<f32>(action(i, 0u), action(i, 1u), action(i, 2u)), pitch, yaw, g);
    let h = params.dt / f32(SUBSTEPS);
    var cut = 0.0;
    for (var k = 0u; k < SUBSTEPS; k = k + 1u) {
        cut = cut + substep(s, cmd, h);
    }
    (*s).contact = cut;
    let v = view(*s, v3((*s).cube), cube_rot(*s));
    let stage = stage_of(*s, v);
    let new_stages = select(0u, stage - (*s).max_stage, stage > (*s).max_stage);
    (*s).max_stage = max((*s).max_stage, stage);
    let success = is_success(*s, v);
    let goal = subgoal(*s, stage);
    let dense = pose_reward(v3((*s).arm.pos), arm_rot((*s).arm), goal.pos, rot(goal.yaw, goal.pitch), params.sigma_pos, params.sigma_rot);
    let reward = params.w_stage * f32(new_stages) + select(0.0, params.w_success, success) + params.w_dense * dense
        - params.w_contact * cut;
    return StepResult(reward, success, false, success);
}

fn env_observe(i: u32, s: State) {
    let a = s.arm;
    let b = i * OBS_DIM;
    obs[b] = a.pos[0];
    obs[b + 1u] = a.pos[1];
    obs[b + 2u] = a.pos[2];
    obs[b + 3u] = a.yaw;
    obs[b + 4u] = a.pitch;
    obs[b + 5u] = a.vel[0];
    obs[b + 6u] = a.vel[1];
    obs[b + 7u] = a.vel[2];
    obs[b + 8u] = a.width;
    obs[b + 9u] = f32(a.held);
    obs[b + 10u] = s.cube[0];
    obs[b + 11u] = s.cube[1];
    obs[b + 12u] = s.cube[2];
    obs[b + 13u] = s.cube_yaw;
    obs[b + 14u] = s.cube_pitch;
    obs[b + 15u] = s.hole[0];
    obs[b + 16u] = s.hole[1];
    obs[b + 17u] = s.hole[2];
    obs[b + 18u] = s.hole_yaw;
    obs[b + 19u] = s.tilt;
    let v = view(s, v3(s.cube), cube_rot(s));
    obs[b + 20u] = s.cube[0] - a.pos[0];
    obs[b + 21u] = s.cube[1] - a.pos[1];
    obs[b + 22u] = s.cube[2] - a.pos[2];
    obs[b + 23u] = v.q.x;
    obs[b + 24u] = v.q.y;
    obs[b + 25u] = v.q.z;
    obs[b + 26u] = s.cube_half;
    let stage = stage_of(s, v);
    let goal = subgoal(s, stage);
    let p = i * PRIV_DIM;
    priv_obs[p] = s.contact;
    priv_obs[p + 1u] = select(0.0, 1.0, v.in_hole);
    priv_obs[p + 2u] = v.deep;
    priv_obs[p + 3u] = v.q.x;
    priv_obs[p + 4u] = v.q.y;
    priv_obs[p + 5u] = v.angle;
    priv_obs[p + 6u] = s.clearance;
    priv_obs[p + 7u] = s.friction;
    priv_obs[p + 8u] = s.cube_half;
    priv_obs[p + 9u] = f32(stage);
    priv_obs[p + 10u] = goal.pos.x;
    priv_obs[p + 11u] = goal.pos.y;
    priv_obs[p + 12u] = goal.pos.z;
    priv_obs[p + 13u] = goal.yaw;
    priv_obs[p + 14u] = goal.pitch;
    priv_obs[p + 15u] = f32(s.max_stage);
}

// The state machine of Insert::expert.
fn env_expert(s: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    let a = s.arm;
    var goal: vec3<f32>;
    var yaw: f32;
    var pitch: f32;
    var close: bool;
    if a.held == 1u {
        yaw = aligned_yaw(s);
        pitch = s.tilt;
        let v = view(s, v3(s.cube), cube_rot(s));
        let miss = max(sqrt(v.q.x * v.q.x + v.q.y * v.q.y) / 0.004, v.angle / 0.05);
        let off_axis = select(held_back(miss), 0.0, v.in_hole);
        let standoff = s.cube_half + 0.03;
        let deeper = min(max(v.q.z - 0.01, s.cube_half - s.hole_depth), standoff);
        let along = deeper + off_axis * (standoff - deeper);
        let rr = rot(yaw, pitch);
        goal = v3(s.hole) + rr[2] * along - rr * v3(s.grasp);
        let dx = goal.x - a.pos[0];
        let dy = goal.y - a.pos[1];
        let rise = clip((sqrt(dx * dx + dy * dy) - 0.015) / 0.01, 0.0, 1.0);
        let high = s.hole[2] + 0.08;
        goal.z = goal.z + rise * max(high - goal.z, 0.0);
        let cross = 1.0 - rise * (1.0 - clip((a.pos[2] - high + 0.05) / 0.04, 0.0, 1.0));
        goal.x = a.pos[0] + cross * dx;
        goal.y = a.pos[1] + cross * dy;
        close = true;
    } else {
        yaw = nearest_quarter(s.cube_yaw, a.yaw);
        pitch = s.cube_pitch;
        let g = approach(a, v3(s.cube), yaw, 2.0 * s.cube_half);
        goal = g.goal;
        close = g.close;
    }
    let c = steer(a, goal, yaw, pitch, close);
    var out: array<f32, ACT_DIM>;
    for (var k = 0u; k < 3u; k = k + 1u) {
        out[k] = c.t[k] + noise * rng_normal(r);
    }
    var ky = 3u;
    if SIDE {
        out[3] = c.pitch + noise * rng_normal(r);
        ky = 4u;
    }
    out[ky] = c.yaw + noise * rng_normal(r);
    out[ky + 1u] = c.grip + noise * rng_normal(r);
    return out;
}
