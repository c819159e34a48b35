// Belt installation: the same model as envs/src/belt.rs, line by line.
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

fn point(s: ptr<function, State>, k: u32) -> vec3<f32> {
    return vec3<f32>((*s).x[3u * k], (*s).x[3u * k + 1u], (*s).x[3u * k + 2u]);
}

fn set_point(s: ptr<function, State>, k: u32, p: vec3<f32>) {
    (*s).x[3u * k] = p.x;
    (*s).x[3u * k + 1u] = p.y;
    (*s).x[3u * k + 2u] = p.z;
}

fn norm3(a: vec3<f32>) -> f32 {
    return sqrt(a.x * a.x + a.y * a.y + a.z * a.z);
}

fn distance(s: ptr<function, State>, i: u32, j: u32, rest: f32, k: f32, pinned: u32) {
    let wi = select(1.0, 0.0, i == pinned);
    let wj = select(1.0, 0.0, j == pinned);
    let d = point(s, j) - point(s, i);
    let len = norm3(d);
    if len < 1e-9 || wi + wj == 0.0 {
        return;
    }
    let c = k * (len - rest) / (len * (wi + wj));
    for (var a = 0u; a < 3u; a = a + 1u) {
        (*s).x[3u * i + a] = (*s).x[3u * i + a] + wi * c * d[a];
        (*s).x[3u * j + a] = (*s).x[3u * j + a] - wj * c * d[a];
    }
}

fn collide(s: ptr<function, State>, k: u32) {
    var p = point(s, k);
    for (var which = 0u; which < 2u; which = which + 1u) {
        let c = select(vec2<f32>((*s).pulley_b[0], (*s).pulley_b[1]), vec2<f32>((*s).pulley_a[0], (*s).pulley_a[1]), which == 0u);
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
    set_point(s, k, p);
}

fn encloses(s: State, c: vec2<f32>) -> bool {
    var inside = false;
    for (var i = 0u; i < PARTICLES; i = i + 1u) {
        let j = (i + 1u) % PARTICLES;
        let xi = s.x[3u * i];
        let yi = s.x[3u * i + 1u];
        let xj = s.x[3u * j];
        let yj = s.x[3u * j + 1u];
        if (yi > c.y) != (yj > c.y) {
            let x = xi + (c.y - yi) * (xj - xi) / (yj - yi);
            if x > c.x {
                inside = !inside;
            }
        }
    }
    return inside;
}

fn stretch_ratio(s: State) -> f32 {
    var len = 0.0;
    for (var i = 0u; i < PARTICLES; i = i + 1u) {
        let j = (i + 1u) % PARTICLES;
        let d = vec3<f32>(s.x[3u * j] - s.x[3u * i], s.x[3u * j + 1u] - s.x[3u * i + 1u], s.x[3u * j + 2u] - s.x[3u * i + 2u]);
        len = len + norm3(d);
    }
    return len / s.rest_length;
}

fn carry_point(s: State) -> Carry {
    let dx = s.pulley_b[0] - s.pulley_a[0];
    let dy = s.pulley_b[1] - s.pulley_a[1];
    let d = sqrt(dx * dx + dy * dy);
    let u = vec2<f32>(dx / d, dy / d);
    return Carry(u, vec2<f32>(s.pulley_b[0] + u.x * CARRY_BEYOND, s.pulley_b[1] + u.y * CARRY_BEYOND));
}

fn pulley(a: array<f32, 2>) -> vec2<f32> {
    return vec2<f32>(a[0], a[1]);
}

fn substep(s: ptr<function, State>, cmd: Command, h: f32) {
    var next = arm_drive((*s).arm, cmd, h);
    if (*s).arm.held == 1u && cmd.close {
        next.width = arm_fingers((*s).arm, true, 2.0 * BELT_RADIUS, h);
    } else {
        next.held = 0u;
        next.width = arm_fingers((*s).arm, cmd.close, 0.0, h);
        if cmd.close && (*s).arm.held == 0u && (*s).arm.width > 2.0 * BELT_RADIUS && next.width <= 2.0 * BELT_RADIUS {
            var best = 0u;
            var best_d = F32_MAX;
            for (var k = 0u; k < PARTICLES; k = k + 1u) {
                let d = norm3(point(s, k) - v3(next.pos));
                if d < best_d {
                    best = k;
                    best_d = d;
                }
            }
            if best_d <= PINCH_RADIUS {
                next.held = 1u;
                next.width = 2.0 * BELT_RADIUS;
                (*s).pinched = best;
            }
        }
    }
    (*s).arm = next;
    let pinned = select(PARTICLES, (*s).pinched, (*s).arm.held == 1u);
    let keep = 1.0 - (*s).damping * h;
    let fall = GRAVITY * h * h;
    for (var k = 0u; k < PARTICLES; k = k + 1u) {
        for (var a = 0u; a < 3u; a = a + 1u) {
            let x = (*s).x[3u * k + a];
            (*s).x[3u * k + a] = x + (x - (*s).prev[3u * k + a]) * keep;
            (*s).prev[3u * k + a] = x;
        }
        (*s).x[3u * k + 2u] = (*s).x[3u * k + 2u] - fall;
    }
    if pinned < PARTICLES {
        set_point(s, pinned, v3((*s).arm.pos));
    }
    let seg = (*s).rest_length / f32(PARTICLES);
    for (var it = 0u; it < ITERATIONS; it = it + 1u) {
        for (var k = 0u; k < PARTICLES; k = k + 1u) {
            distance(s, k, (k + 1u) % PARTICLES, seg, (*s).stretch_k, pinned);
        }
        for (var k = 0u; k < PARTICLES; k = k + 1u) {
            distance(s, k, (k + 2u) % PARTICLES, 2.0 * seg, (*s).bend_k, pinned);
        }
        for (var k = 0u; k < PARTICLES; k = k + 1u) {
            if k != pinned {
                collide(s, k);
            }
        }
    }
    for (var k = 0u; k < PARTICLES; k = k + 1u) {
        if (*s).x[3u * k + 2u] <= BELT_RADIUS + 1e-4 && k != pinned {
            for (var a = 0u; a < 2u; a = a + 1u) {
                let p = (*s).prev[3u * k + a];
                (*s).x[3u * k + a] = p + ((*s).x[3u * k + a] - p) * (1.0 - (*s).table_friction);
            }
        }
    }
}

fn in_grooves(s: State) -> bool {
    for (var k = 0u; k < PARTICLES; k = k + 1u) {
        if !(s.x[3u * k + 2u] < PEG_HEIGHT - CAP_THICKNESS) {
            return false;
        }
    }
    return true;
}

fn around_both(s: State) -> bool {
    return encloses(s, pulley(s.pulley_a)) && encloses(s, pulley(s.pulley_b));
}

fn seated(s: State, stretch: f32, around: bool) -> bool {
    return s.arm.held == 0u && around && in_grooves(s) && stretch >= 1.0 && stretch <= params.max_stretch;
}

fn stage_of(s: State, stretch: f32) -> u32 {
    let around = around_both(s);
    if seated(s, stretch, around) {
        return STAGE_SEATED;
    }
    if around {
        return STAGE_OVER;
    }
    if s.arm.held == 1u && stretch >= 1.0 {
        return STAGE_TAUT;
    }
    return select(STAGE_REACH, STAGE_PINCHED, s.arm.held == 1u);
}

fn pinch_target(s: State) -> u32 {
    let c = carry_point(s);
    var best = 0u;
    var best_d = -F32_MAX;
    for (var k = 0u; k < PARTICLES; k = k + 1u) {
        let d = (s.x[3u * k] - s.pulley_a[0]) * c.u.x + (s.x[3u * k + 1u] - s.pulley_a[1]) * c.u.y;
        if d > best_d {
            best = k;
            best_d = d;
        }
    }
    return best;
}

fn particle(s: State, k: u32) -> vec3<f32> {
    return vec3<f32>(s.x[3u * k], s.x[3u * k + 1u], s.x[3u * k + 2u]);
}

fn subgoal(s: State, stage: u32) -> vec3<f32> {
    let c = carry_point(s);
    if stage == STAGE_REACH {
        return particle(s, pinch_target(s));
    }
    if stage == STAGE_PINCHED {
        return vec3<f32>(c.beyond, PEG_HEIGHT + 0.03);
    }
    if stage == STAGE_TAUT || stage == STAGE_OVER {
        return vec3<f32>(c.beyond, 0.008);
    }
    return vec3<f32>(c.beyond, 0.15);
}

fn env_reset(i: u32, episode: u32) -> State {
    var d = rng_new(rt.seed, STREAM_RESET, i, episode);
    var s: State;
    let spacing = rng_uniform(&d, params.spacing_min, params.spacing_max);
    let shift = rng_uniform(&d, -0.03, 0.03);
    s.pulley_a = array<f32, 2>(PULLEY_X, shift - 0.5 * spacing);
    s.pulley_b = array<f32, 2>(PULLEY_X, shift + 0.5 * spacing);
    s.stretch_k = rng_uniform(&d, params.stretch_k_min, params.stretch_k_max);
    s.bend_k = rng_uniform(&d, params.bend_k_min, params.bend_k_max);
    s.damping = rng_uniform(&d, params.damping_min, params.damping_max);
    s.table_friction = rng_uniform(&d, params.friction_min, params.friction_max);
    let around = 2.0 * spacing + TAU * (PEG_RADIUS + BELT_RADIUS);
    s.rest_length = rng_uniform(&d, params.slack_min, params.slack_max) * around;
    let radius = s.rest_length / TAU;
    let room = radius - PEG_RADIUS - 2.0 * BELT_RADIUS - 0.005;
    let o = sincos(rng_uniform(&d, -PI, PI));
    let off = rng_uniform(&d, 0.0, room);
    let cx = s.pulley_a[0] + off * o.y;
    let cy = s.pulley_a[1] + off * o.x;
    let phase = rng_uniform(&d, 0.0, TAU);
    for (var k = 0u; k < PARTICLES; k = k + 1u) {
        let t = sincos(phase + TAU * f32(k) / f32(PARTICLES));
        s.x[3u * k] = cx + radius * t.y;
        s.x[3u * k + 1u] = cy + radius * t.x;
        s.x[3u * k + 2u] = BELT_RADIUS;
    }
    s.prev = s.x;
    let ax = rng_uniform(&d, 0.0, 0.1);
    let ay = rng_uniform(&d, -0.1, 0.1);
    let az = rng_uniform(&d, 0.12, 0.18);
    s.arm = arm_at(vec3<f32>(ax, ay, az), 0.0, 0.0);
    s.pinched = 0u;
    s.max_stage = 0u;
    s.pad0 = 0u;
    return s;
}

fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    let cmd = command_from_action(vec3<f32>(action(i, 0u), action(i, 1u), action(i, 2u)), 0.0, action(i, 3u), action(i, 4u));
    let h = params.dt / f32(SUBSTEPS);
    for (var k = 0u; k < SUBSTEPS; k = k + 1u) {
        substep(s, cmd, h);
    }
    let stretch = stretch_ratio(*s);
    let stage = stage_of(*s, stretch);
    let new_stages = select(0u, stage - (*s).max_stage, stage > (*s).max_stage);
    (*s).max_stage = max((*s).max_stage, stage);
    let success = stage == STAGE_SEATED;
    let goal = subgoal(*s, stage);
    let dense = pose_reward(v3((*s).arm.pos), arm_rot((*s).arm), goal, rot((*s).arm.yaw, 0.0), params.sigma_pos, params.sigma_rot);
    let reward = params.w_stage * f32(new_stages) + select(0.0, params.w_success, success) + params.w_dense * dense;
    return StepResult(reward, success, success);
}

fn env_observe(i: u32, s: State) {
    let a = s.arm;
    let b = i * OBS_DIM;
    let ao = arm_observation(a);
    for (var k = 0u; k < 9u; k = k + 1u) {
        obs[b + k] = ao[k];
    }
    obs[b + 9u] = s.pulley_a[0];
    obs[b + 10u] = s.pulley_a[1];
    obs[b + 11u] = s.pulley_b[0];
    obs[b + 12u] = s.pulley_b[1];
    for (var k = 0u; k < 8u; k = k + 1u) {
        for (var c = 0u; c < 3u; c = c + 1u) {
            obs[b + 13u + 3u * k + c] = s.x[9u * k + c];
        }
    }
    let stretch = stretch_ratio(s);
    let stage = stage_of(s, stretch);
    let goal = subgoal(s, stage);
    let p = i * PRIV_DIM;
    for (var k = 0u; k < 3u * PARTICLES; k = k + 1u) {
        priv_obs[p + k] = s.x[k];
    }
    let t = p + 3u * PARTICLES;
    priv_obs[t] = s.stretch_k;
    priv_obs[t + 1u] = s.bend_k;
    priv_obs[t + 2u] = s.damping;
    priv_obs[t + 3u] = s.rest_length;
    priv_obs[t + 4u] = stretch;
    priv_obs[t + 5u] = select(-1.0, f32(s.pinched), a.held == 1u);
    priv_obs[t + 6u] = f32(stage);
    priv_obs[t + 7u] = goal.x;
    priv_obs[t + 8u] = goal.y;
    priv_obs[t + 9u] = goal.z;
    priv_obs[t + 10u] = f32(s.max_stage);
    priv_obs[t + 11u] = s.table_friction;
}

// The expert of Belt::expert.
fn env_expert(s: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    let a = s.arm;
    let c = carry_point(s);
    let high = PEG_HEIGHT + 0.03;
    let past_b = (a.pos[0] - s.pulley_b[0]) * c.u.x + (a.pos[1] - s.pulley_b[1]) * c.u.y > 0.6 * CARRY_BEYOND;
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
    } else if around_both(s) {
        goal = vec3<f32>(a.pos[0], a.pos[1], 0.15);
        close = false;
    } else {
        let g = approach(a, particle(s, pinch_target(s)), 0.0, 2.0 * BELT_RADIUS);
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
