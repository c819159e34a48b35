// Differential-drive goal navigation: the same equations as envs/src/nav.rs, line by line.
#import common/rng
#import common/math
#import common/geometry

const BIG: f32 = 3.4e38;

fn action_bounds(k: u32) -> vec2<f32> {
    if k == 0u {
        return vec2<f32>(V_MIN, V_MAX);
    }
    return vec2<f32>(-W_MAX, W_MAX);
}

fn to_local(s: ptr<function, State>, k: u32, p: vec2<f32>) -> vec2<f32> {
    let d = p - vec2<f32>((*s).ob_x[k], (*s).ob_y[k]);
    let c = (*s).ob_c[k];
    let sn = (*s).ob_s[k];
    return vec2<f32>(c * d.x + sn * d.y, -sn * d.x + c * d.y);
}

fn obstacle_distance(s: ptr<function, State>, k: u32, p: vec2<f32>) -> f32 {
    let kind = (*s).ob_kind[k];
    if kind == KIND_CIRCLE {
        return circle_distance(p - vec2<f32>((*s).ob_x[k], (*s).ob_y[k]), (*s).ob_a[k]);
    }
    if kind == KIND_BOX {
        return box_distance(to_local(s, k, p), vec2<f32>((*s).ob_a[k], (*s).ob_b[k]));
    }
    return BIG;
}

fn clearance(s: ptr<function, State>, p: vec2<f32>) -> f32 {
    let a = params.arena_half;
    var d = min(a - abs(p.x), a - abs(p.y));
    for (var k = 0u; k < MAX_OBSTACLES; k = k + 1u) {
        d = min(d, obstacle_distance(s, k, p));
    }
    return d;
}

fn keepout_depth(s: ptr<function, State>, p: vec2<f32>) -> f32 {
    var depth = -BIG;
    for (var z = 0u; z < KEEPOUTS; z = z + 1u) {
        if (*s).keep_r[z] > 0.0 {
            let d = p - vec2<f32>((*s).keep_x[z], (*s).keep_y[z]);
            depth = max(depth, (*s).keep_r[z] - sqrt(d.x * d.x + d.y * d.y));
        }
    }
    return depth;
}

fn cast_ray(s: ptr<function, State>, o: vec2<f32>, d: vec2<f32>) -> f32 {
    var t = max(min(params.max_range, ray_arena_exit(o, d, params.arena_half)), 0.0);
    for (var k = 0u; k < MAX_OBSTACLES; k = k + 1u) {
        let kind = (*s).ob_kind[k];
        var hit = -1.0;
        if kind == KIND_CIRCLE {
            hit = ray_circle(o - vec2<f32>((*s).ob_x[k], (*s).ob_y[k]), d, (*s).ob_a[k]);
        } else if kind == KIND_BOX {
            let c = (*s).ob_c[k];
            let sn = (*s).ob_s[k];
            let ld = vec2<f32>(c * d.x + sn * d.y, -sn * d.x + c * d.y);
            hit = ray_box(to_local(s, k, o), ld, vec2<f32>((*s).ob_a[k], (*s).ob_b[k]));
        }
        if hit >= 0.0 {
            t = min(t, hit);
        }
    }
    return t;
}

fn free_spawn(s: ptr<function, State>, p: vec2<f32>) -> bool {
    return clearance(s, p) >= params.robot_radius + params.spawn_margin && keepout_depth(s, p) <= -params.robot_radius;
}

fn env_reset(i: u32, episode: u32) -> State {
    var r = rng_new(rt.seed, STREAM_RESET, i, episode);
    var s: State;
    let inner = params.arena_half - 0.5;
    let span = params.max_obstacles - params.min_obstacles + 1u;
    let count = params.min_obstacles + rng_u32(&r) % span;
    for (var k = 0u; k < MAX_OBSTACLES; k = k + 1u) {
        let is_box = rng_uniform(&r, 0.0, 1.0) < 0.5;
        let x = rng_uniform(&r, -inner, inner);
        let y = rng_uniform(&r, -inner, inner);
        let ua = rng_uniform(&r, 0.0, 1.0);
        let ub = rng_uniform(&r, 0.0, 1.0);
        let sc = sincos(rng_uniform(&r, -PI, PI));
        s.ob_kind[k] = select(select(KIND_CIRCLE, KIND_BOX, is_box), KIND_NONE, k >= count);
        s.ob_x[k] = x;
        s.ob_y[k] = y;
        if is_box {
            s.ob_a[k] = params.box_half_min + (params.box_half_max - params.box_half_min) * ua;
            s.ob_b[k] = params.box_half_min + (params.box_half_max - params.box_half_min) * ub;
            s.ob_c[k] = sc.y;
            s.ob_s[k] = sc.x;
        } else {
            s.ob_a[k] = params.circle_r_min + (params.circle_r_max - params.circle_r_min) * ua;
            s.ob_b[k] = 0.0;
            s.ob_c[k] = 1.0;
            s.ob_s[k] = 0.0;
        }
    }
    for (var z = 0u; z < KEEPOUTS; z = z + 1u) {
        s.keep_x[z] = rng_uniform(&r, -inner, inner);
        s.keep_y[z] = rng_uniform(&r, -inner, inner);
        s.keep_r[z] = rng_uniform(&r, params.keep_r_min, params.keep_r_max);
    }
    for (var t = 0u; t < POSE_TRIES; t = t + 1u) {
        s.x = rng_uniform(&r, -inner, inner);
        s.y = rng_uniform(&r, -inner, inner);
        s.heading = rng_uniform(&r, -PI, PI);
        if free_spawn(&s, vec2<f32>(s.x, s.y)) {
            break;
        }
    }
    for (var t = 0u; t < POSE_TRIES; t = t + 1u) {
        s.goal_x = rng_uniform(&r, -inner, inner);
        s.goal_y = rng_uniform(&r, -inner, inner);
        s.goal_heading = rng_uniform(&r, -PI, PI);
        let gx = s.goal_x - s.x;
        let gy = s.goal_y - s.y;
        let far = gx * gx + gy * gy >= params.min_goal_dist * params.min_goal_dist;
        if far && free_spawn(&s, vec2<f32>(s.goal_x, s.goal_y)) {
            break;
        }
    }
    let need = params.robot_radius + params.spawn_margin;
    for (var k = 0u; k < MAX_OBSTACLES; k = k + 1u) {
        if obstacle_distance(&s, k, vec2<f32>(s.x, s.y)) < need || obstacle_distance(&s, k, vec2<f32>(s.goal_x, s.goal_y)) < need {
            s.ob_kind[k] = KIND_NONE;
        }
    }
    for (var z = 0u; z < KEEPOUTS; z = z + 1u) {
        let a = vec2<f32>(s.x - s.keep_x[z], s.y - s.keep_y[z]);
        let b = vec2<f32>(s.goal_x - s.keep_x[z], s.goal_y - s.keep_y[z]);
        let lim = s.keep_r[z] + params.robot_radius;
        if sqrt(a.x * a.x + a.y * a.y) < lim || sqrt(b.x * b.x + b.y * b.y) < lim {
            s.keep_r[z] = 0.0;
        }
    }
    s.v = 0.0;
    s.w = 0.0;
    s.collisions = 0u;
    s._pad = 0u;
    return s;
}

fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    let v_cmd = clip(action(i, 0u), V_MIN, V_MAX);
    let w_cmd = clip(action(i, 1u), -W_MAX, W_MAX);
    let dt = params.dt;
    let v = (*s).v + clip(v_cmd - (*s).v, -params.acc_v * dt, params.acc_v * dt);
    let w = (*s).w + clip(w_cmd - (*s).w, -params.acc_w * dt, params.acc_w * dt);
    let m = sincos((*s).heading + 0.5 * w * dt);
    let nx = (*s).x + v * m.y * dt;
    let ny = (*s).y + v * m.x * dt;
    let g0 = vec2<f32>((*s).x - (*s).goal_x, (*s).y - (*s).goal_y);
    let d0 = sqrt(g0.x * g0.x + g0.y * g0.y);
    let collided = clearance(s, vec2<f32>(nx, ny)) < params.robot_radius;
    if collided {
        (*s).v = 0.0;
        (*s).w = 0.0;
        (*s).collisions = (*s).collisions + 1u;
    } else {
        (*s).x = nx;
        (*s).y = ny;
        (*s).heading = angle_normalize((*s).heading + w * dt);
        (*s).v = v;
        (*s).w = w;
    }
    let gdx = (*s).goal_x - (*s).x;
    let gdy = (*s).goal_y - (*s).y;
    let d1 = sqrt(gdx * gdx + gdy * gdy);
    let in_keepout = keepout_depth(s, vec2<f32>((*s).x, (*s).y)) > -params.robot_radius;
    let reward = params.w_progress * (d0 - d1) - select(0.0, params.w_collision, collided) - select(0.0, params.w_keepout, in_keepout);
    let h = sincos((*s).heading);
    let g = sincos((*s).goal_heading);
    let success = d1 < params.goal_radius && h.y * g.y + h.x * g.x >= params.goal_cos_tol;
    return StepResult(reward, success, success);
}

fn env_observe(i: u32, state: State) {
    var s = state;
    let h = sincos(s.heading);
    let o = vec2<f32>(s.x, s.y);
    for (var k = 0u; k < RAYS; k = k + 1u) {
        let u = sincos(f32(k) * (TAU / f32(RAYS)));
        let d = vec2<f32>(h.y * u.y - h.x * u.x, h.x * u.y + h.y * u.x);
        obs[i * OBS_DIM + k] = cast_ray(&s, o, d) / params.max_range;
    }
    let gdx = s.goal_x - s.x;
    let gdy = s.goal_y - s.y;
    let g = sincos(s.goal_heading);
    let b = i * OBS_DIM + RAYS;
    obs[b] = h.y * gdx + h.x * gdy;
    obs[b + 1u] = -h.x * gdx + h.y * gdy;
    obs[b + 2u] = g.y * h.y + g.x * h.x;
    obs[b + 3u] = g.x * h.y - g.y * h.x;
    obs[b + 4u] = s.v;
    obs[b + 5u] = s.w;
    let p = i * PRIV_DIM;
    priv_obs[p] = gdx;
    priv_obs[p + 1u] = gdy;
    priv_obs[p + 2u] = clearance(&s, o) - params.robot_radius;
    priv_obs[p + 3u] = max(keepout_depth(&s, o) + params.robot_radius, 0.0);
}

// Potential field toward the goal, away from close ray hits and keepouts (as Nav::expert).
fn env_expert(state: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    var s = state;
    let gdx = s.goal_x - s.x;
    let gdy = s.goal_y - s.y;
    let dist = sqrt(gdx * gdx + gdy * gdy);
    let h = sincos(s.heading);
    var v = 0.0;
    var w = 2.0 * angle_normalize(s.goal_heading - s.heading);
    if dist >= 0.6 * params.goal_radius {
        var f = vec2<f32>(gdx, gdy) / dist;
        let reach = 1.2;
        var front = params.max_range;
        let o = vec2<f32>(s.x, s.y);
        for (var k = 0u; k < RAYS; k = k + 1u) {
            let u = sincos(f32(k) * (TAU / f32(RAYS)));
            let d = vec2<f32>(h.y * u.y - h.x * u.x, h.x * u.y + h.y * u.x);
            let range = cast_ray(&s, o, d) - params.robot_radius;
            if u.y > 0.7 {
                front = min(front, range);
            }
            if range < reach {
                let q = (reach - range) / reach;
                let push = 1.5 * q * q;
                let side = select(-1.0, 1.0, d.x * gdy - d.y * gdx > 0.0);
                f = f - push * vec2<f32>(d.x + side * 0.8 * d.y, d.y - side * 0.8 * d.x);
            }
        }
        for (var z = 0u; z < KEEPOUTS; z = z + 1u) {
            let kv = vec2<f32>(s.x - s.keep_x[z], s.y - s.keep_y[z]);
            let kd = max(length(kv), 1e-3);
            let gap = kd - s.keep_r[z] - params.robot_radius;
            if s.keep_r[z] > 0.0 && gap < 0.6 {
                f = f + (0.6 - gap) / 0.6 * kv / kd;
            }
        }
        let err = atan2(h.y * f.y - h.x * f.x, h.y * f.x + h.x * f.y);
        let slow = clamp(dist / 1.5, 0.15, 1.0) * clamp((front - 0.05) / 0.6, 0.0, 1.0);
        v = V_MAX * max(cos(err), 0.0) * slow;
        w = 2.5 * err;
    }
    let nv = rng_normal(r);
    let nw = rng_normal(r);
    return array<f32, ACT_DIM>(v + noise * (V_MAX - V_MIN) * 0.5 * nv, w + noise * W_MAX * nw);
}
