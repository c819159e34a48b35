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
        var kind = (*s).ob_kind[k];
        if k == 0u && params.unseen_obstacle != 0u {
            kind = KIND_NONE;
        }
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

// Obstacles and keepout zones, from r (an episode's draws, or a site's).
fn draw_layout(s: ptr<function, State>, r: ptr<function, Rng>) {
    let inner = params.arena_half - 0.5;
    let span = params.max_obstacles - params.min_obstacles + 1u;
    let count = params.min_obstacles + rng_u32(r) % span;
    for (var k = 0u; k < MAX_OBSTACLES; k = k + 1u) {
        let is_box = rng_uniform(r, 0.0, 1.0) < 0.5;
        let x = rng_uniform(r, -inner, inner);
        let y = rng_uniform(r, -inner, inner);
        let ua = rng_uniform(r, 0.0, 1.0);
        let ub = rng_uniform(r, 0.0, 1.0);
        let sc = sincos(rng_uniform(r, -PI, PI));
        (*s).ob_kind[k] = select(select(KIND_CIRCLE, KIND_BOX, is_box), KIND_NONE, k >= count);
        (*s).ob_x[k] = x;
        (*s).ob_y[k] = y;
        if is_box {
            (*s).ob_a[k] = params.box_half_min + (params.box_half_max - params.box_half_min) * ua;
            (*s).ob_b[k] = params.box_half_min + (params.box_half_max - params.box_half_min) * ub;
            (*s).ob_c[k] = sc.y;
            (*s).ob_s[k] = sc.x;
        } else {
            (*s).ob_a[k] = params.circle_r_min + (params.circle_r_max - params.circle_r_min) * ua;
            (*s).ob_b[k] = 0.0;
            (*s).ob_c[k] = 1.0;
            (*s).ob_s[k] = 0.0;
        }
    }
    for (var z = 0u; z < KEEPOUTS; z = z + 1u) {
        (*s).keep_x[z] = rng_uniform(r, -inner, inner);
        (*s).keep_y[z] = rng_uniform(r, -inner, inner);
        (*s).keep_r[z] = rng_uniform(r, params.keep_r_min, params.keep_r_max);
    }
}

// A floor plan's obstacles and keepouts, as Params holds them (nav/plan.rs).
fn plan_layout(s: ptr<function, State>) {
    for (var k = 0u; k < MAX_OBSTACLES; k = k + 1u) {
        let o = params.plan_obstacles[k];
        (*s).ob_kind[k] = o.kind;
        (*s).ob_x[k] = o.x;
        (*s).ob_y[k] = o.y;
        (*s).ob_a[k] = o.a;
        (*s).ob_b[k] = o.b;
        (*s).ob_c[k] = o.c;
        (*s).ob_s[k] = o.s;
    }
    for (var z = 0u; z < KEEPOUTS; z = z + 1u) {
        (*s).keep_x[z] = params.plan_keepouts[z].x;
        (*s).keep_y[z] = params.plan_keepouts[z].y;
        (*s).keep_r[z] = params.plan_keepouts[z].r;
    }
}

fn at_goal(s: ptr<function, State>) -> bool {
    let gdx = (*s).goal_x - (*s).x;
    let gdy = (*s).goal_y - (*s).y;
    let h = sincos((*s).heading);
    let g = sincos((*s).goal_heading);
    return sqrt(gdx * gdx + gdy * gdy) < params.goal_radius && h.y * g.y + h.x * g.x >= params.goal_cos_tol;
}

fn cover_cell(u: f32) -> u32 {
    let a = params.arena_half;
    return u32(clamp((u + a) / (2.0 * a) * f32(COVER), 0.0, f32(COVER) - 1.0));
}

fn mark_visited(s: ptr<function, State>) {
    let c = cover_cell((*s).y) * COVER + cover_cell((*s).x);
    (*s).visited[c / 32u] = (*s).visited[c / 32u] | (1u << (c % 32u));
}

// Nodes per side of the site's goal graph.
fn grid_side() -> u32 {
    let inner = params.arena_half - 0.5;
    return min(u32(floor(2.0 * inner / params.graph_spacing)) + 1u, GRID_MAX);
}

fn node_pos_of(n: vec2<u32>) -> vec2<f32> {
    return node_pos(n.x, n.y);
}

fn node_pos(i: u32, j: u32) -> vec2<f32> {
    let first = -(params.arena_half - 0.5);
    return vec2<f32>(first + f32(i) * params.graph_spacing, first + f32(j) * params.graph_spacing);
}

// A free node of the goal graph: scanning on from a random one (node 0 if none is free).
fn random_free_node(s: ptr<function, State>, r: ptr<function, Rng>) -> vec2<u32> {
    let side = grid_side();
    let count = side * side;
    let first = rng_u32(r) % count;
    for (var k = 0u; k < count; k = k + 1u) {
        let n = (first + k) % count;
        if free_spawn(s, node_pos(n % side, n / side)) {
            return vec2<u32>(n % side, n / side);
        }
    }
    return vec2<u32>(0u, 0u);
}

// Node n joins a goal walk's visited set.
fn mark_seen(seen: ptr<function, array<u32, 8>>, n: u32) {
    (*seen)[n / 32u] = (*seen)[n / 32u] | (1u << (n % 32u));
}

// Node (i, j)'s neighbour in direction k: +x, +y, -x, -y (as nav.rs's `neighbour`).
fn neighbour(i: u32, j: u32, k: u32) -> vec2<u32> {
    if k == 0u {
        return vec2<u32>(i + 1u, j);
    }
    if k == 1u {
        return vec2<u32>(i, j + 1u);
    }
    if k == 2u {
        return vec2<u32>(i - 1u, j);
    }
    return vec2<u32>(i, j - 1u);
}

// The supervisor's next goal: a self-avoiding walk along the goal graph (as Nav::propose_goal).
fn propose_goal(s: ptr<function, State>, r: ptr<function, Rng>) {
    let side = grid_side();
    let first = -(params.arena_half - 0.5);
    let sp = params.graph_spacing;
    var i = u32(clamp(((*s).x - first) / sp + 0.5, 0.0, f32(side - 1u)));
    var j = u32(clamp(((*s).y - first) / sp + 0.5, 0.0, f32(side - 1u)));
    var seen: array<u32, 8>;
    let gi = u32(clamp(((*s).goal_x - first) / sp + 0.5, 0.0, f32(side - 1u)));
    let gj = u32(clamp(((*s).goal_y - first) / sp + 0.5, 0.0, f32(side - 1u)));
    mark_seen(&seen, gj * side + gi);
    mark_seen(&seen, j * side + i);
    var hops = u32(params.goal_ahead_min / sp + 0.5);
    let most = u32(params.goal_ahead_max / sp + 0.5);
    let extra = params.goal_ahead_mean / sp;
    let carry_on = extra / (1.0 + extra);
    loop {
        if hops >= most {
            break;
        }
        if rng_unit(rng_u32(r)) >= carry_on {
            break;
        }
        hops = hops + 1u;
    }
    var last = 4u;
    for (var h = 0u; h < hops; h = h + 1u) {
        var options: array<u32, 4>;
        var count = 0u;
        for (var k = 0u; k < 4u; k = k + 1u) {
            let nb = neighbour(i, j, k);
            let ni = nb.x;
            let nj = nb.y;
            if ni >= side || nj >= side {
                continue;
            }
            let n = nj * side + ni;
            if (seen[n / 32u] & (1u << (n % 32u))) != 0u {
                continue;
            }
            let p0 = node_pos(i, j);
            let p1 = node_pos(ni, nj);
            var clear = true;
            for (var q = 1u; q <= 4u; q = q + 1u) {
                let f = f32(q) * 0.25;
                if clear && !free_spawn(s, vec2<f32>(p0.x + (p1.x - p0.x) * f, p0.y + (p1.y - p0.y) * f)) {
                    clear = false;
                }
            }
            if clear {
                options[count] = k;
                count = count + 1u;
            }
        }
        if count == 0u {
            break;
        }
        last = options[rng_u32(r) % count];
        let nb = neighbour(i, j, last);
        i = nb.x;
        j = nb.y;
        mark_seen(&seen, j * side + i);
    }
    if last == 4u {
        let n = random_free_node(s, r);
        i = n.x;
        j = n.y;
        (*s).goal_heading = rng_uniform(r, -PI, PI);
    } else {
        (*s).goal_heading = array<f32, 4>(0.0, 0.5 * PI, PI, -0.5 * PI)[last];
    }
    let g = node_pos(i, j);
    (*s).goal_x = g.x;
    (*s).goal_y = g.y;
}

fn goal_distance(s: ptr<function, State>) -> f32 {
    let dx = (*s).goal_x - (*s).x;
    let dy = (*s).goal_y - (*s).y;
    return sqrt(dx * dx + dy * dy);
}

// The episode that starts in env i: afresh, or (deployed, `fresh` false) from where `last`
// ended. One function for both, so that each entry point inlines the goal walk once (llvmpipe
// compiles an entry point's inlined size); the draws are Nav::reset's and Nav::reset_from's.
fn start_episode(i: u32, episode: u32, last: State, fresh: bool) -> State {
    var r = rng_new(rt.seed, STREAM_RESET, i, episode);
    let from_scratch = fresh || params.deploy == 0u;
    if from_scratch && params.site_seed == 0u && params._plan == 0u {
        return arena_reset(&r);
    }
    var s = last;
    // Whether the robot is put on a random free node: a fresh start, or a call for help.
    var place = from_scratch;
    if from_scratch {
        // The site's layout and dock, from the site's own draws.
        var fresh_state: State;
        s = fresh_state;
        var site = rng_new(params.site_seed, STREAM_SITE, 0u, 0u);
        if params._plan != 0u {
            plan_layout(&s);
        } else {
            draw_layout(&s, &site);
        }
        if params.plan_dock.given != 0u {
            s.dock_x = params.plan_dock.x;
            s.dock_y = params.plan_dock.y;
            s.dock_heading = params.plan_dock.heading;
        } else {
            let dock = node_pos_of(random_free_node(&s, &site));
            s.dock_x = dock.x;
            s.dock_y = dock.y;
            s.dock_heading = rng_uniform(&site, -PI, PI);
        }
        s.battery = 1.0;
    } else {
        s.collisions = 0u;
        if at_goal(&s) {
            s.fail_streak = 0u;
            if s.docking != 0u {
                s.battery = 1.0;
                s.dock_visits = s.dock_visits + 1u;
            }
        } else {
            s.fail_streak = s.fail_streak + 1u;
            if s.fail_streak >= params.help_after {
                s.help_calls = s.help_calls + 1u;
                s.fail_streak = 0u;
                place = true;
            }
        }
    }
    if place {
        let p = node_pos_of(random_free_node(&s, &r));
        s.x = p.x;
        s.y = p.y;
        s.heading = rng_uniform(&r, -PI, PI);
        s.v = 0.0;
        s.w = 0.0;
    }
    s.docking = select(0u, 1u, s.battery < params.battery_low);
    if s.docking != 0u {
        s.goal_x = s.dock_x;
        s.goal_y = s.dock_y;
        s.goal_heading = s.dock_heading;
    } else {
        propose_goal(&s, &r);
    }
    s.best_dist = goal_distance(&s);
    s.since_progress = 0u;
    if from_scratch && params.deploy != 0u {
        mark_visited(&s);
    }
    return s;
}

fn env_reset(i: u32, episode: u32) -> State {
    var none: State;
    return start_episode(i, episode, none, true);
}

fn env_reset_from(i: u32, episode: u32, last: State) -> State {
    return start_episode(i, episode, last, false);
}

// A fresh episode in a random arena (as Nav::reset without a site).
fn arena_reset(r: ptr<function, Rng>) -> State {
    var s: State;
    let inner = params.arena_half - 0.5;
    draw_layout(&s, r);
    for (var t = 0u; t < POSE_TRIES; t = t + 1u) {
        s.x = rng_uniform(r, -inner, inner);
        s.y = rng_uniform(r, -inner, inner);
        s.heading = rng_uniform(r, -PI, PI);
        if free_spawn(&s, vec2<f32>(s.x, s.y)) {
            break;
        }
    }
    for (var t = 0u; t < POSE_TRIES; t = t + 1u) {
        s.goal_x = rng_uniform(r, -inner, inner);
        s.goal_y = rng_uniform(r, -inner, inner);
        s.goal_heading = rng_uniform(r, -PI, PI);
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
    let fenced = params.deploy != 0u && !collided && keepout_depth(s, vec2<f32>(nx, ny)) > -params.robot_radius;
    if collided || fenced {
        (*s).v = 0.0;
        (*s).w = 0.0;
        (*s).collisions = (*s).collisions + select(0u, 1u, collided);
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
    let reward = params.w_progress * (d0 - d1) - select(0.0, params.w_collision, collided) - select(0.0, params.w_keepout, in_keepout || fenced);
    let success = at_goal(s);
    var truncated = false;
    if params.deploy != 0u {
        let driven = select(abs((*s).v) * dt, 0.0, collided || fenced);
        (*s).battery = max((*s).battery - params.battery_per_m * driven, 0.0);
        mark_visited(s);
        if d1 < (*s).best_dist - params.progress_eps {
            (*s).best_dist = d1;
            (*s).since_progress = 0u;
        } else {
            (*s).since_progress = (*s).since_progress + 1u;
        }
        truncated = !success && (*s).since_progress >= params.stuck_steps;
        (*s).goals_reached = (*s).goals_reached + select(0u, 1u, success);
        (*s).stuck = (*s).stuck + select(0u, 1u, truncated);
        (*s).crashes = (*s).crashes + select(0u, 1u, collided);
        (*s).keepout_resets = (*s).keepout_resets + select(0u, 1u, fenced);
    }
    return StepResult(reward, success, truncated, success);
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
