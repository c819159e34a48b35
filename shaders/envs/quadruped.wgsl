// Quadruped velocity tracking and quadruped-nav: the same model as envs/src/quadruped.rs, line
// by line. Rotations are mat3x3 built from columns (m[c] is column c of R).
// State, Params, the widths, the constants and NAV (the variant) are generated from
// envs/src/quadruped.rs.
#import common/rng
#import common/math

struct Leg {
    foot: vec3<f32>,
    jac: mat3x3<f32>,
}

fn action_bounds(k: u32) -> vec2<f32> {
    return select(vec2<f32>(-2.0, 2.0), vec2<f32>(-1.0, 1.0), NAV);
}

fn command_max() -> vec3<f32> {
    return vec3<f32>(params.command_vx, params.command_vy, params.command_wz);
}

fn default_pose(k: u32) -> f32 {
    return select(select(-1.8, 0.9, k == 1u), 0.0, k == 0u);
}

fn joint_low(k: u32) -> f32 {
    return select(select(-2.82, -0.69, k == 1u), -0.86, k == 0u);
}

fn joint_high(k: u32) -> f32 {
    return select(select(-0.89, 4.5, k == 1u), 0.86, k == 0u);
}

fn torque_max(k: u32) -> f32 {
    return select(23.7, 35.55, k == 2u);
}

fn leg_x(l: u32) -> f32 {
    return select(-1.0, 1.0, l < 2u);
}

fn leg_side(l: u32) -> f32 {
    return select(-1.0, 1.0, (l & 1u) == 0u);
}

fn hip(l: u32) -> vec3<f32> {
    return vec3<f32>(leg_x(l) * HIP_X, leg_side(l) * HIP_Y, 0.0);
}

fn quat_rot(q: array<f32, 4>) -> mat3x3<f32> {
    let w = q[0];
    let x = q[1];
    let y = q[2];
    let z = q[3];
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

// Rᵀ v with the products summed in the order of arm::mul_t.
fn mul_t(m: mat3x3<f32>, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        m[0].x * v.x + m[0].y * v.y + m[0].z * v.z,
        m[1].x * v.x + m[1].y * v.y + m[1].z * v.z,
        m[2].x * v.x + m[2].y * v.y + m[2].z * v.z,
    );
}

// R v, as arm::mul.
fn mul(m: mat3x3<f32>, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        m[0].x * v.x + m[1].x * v.y + m[2].x * v.z,
        m[0].y * v.x + m[1].y * v.y + m[2].y * v.z,
        m[0].z * v.x + m[1].z * v.y + m[2].z * v.z,
    );
}

fn cross3(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

fn leg_fk(q0: f32, q1: f32, q2: f32, side: f32) -> Leg {
    let t0 = sincos(q0);
    let t1 = sincos(q1);
    let t12 = sincos(q1 + q2);
    let s0 = t0.x;
    let c0 = t0.y;
    let b = side * HIP_OFFSET;
    let a = -THIGH * t1.x - CALF * t12.x;
    let c = -THIGH * t1.y - CALF * t12.y;
    let da1 = -THIGH * t1.y - CALF * t12.y;
    let dc1 = THIGH * t1.x + CALF * t12.x;
    let da2 = -CALF * t12.y;
    let dc2 = CALF * t12.x;
    let foot = vec3<f32>(a, b * c0 - c * s0, b * s0 + c * c0);
    // Columns: ∂p/∂q0, ∂p/∂q1, ∂p/∂q2.
    let jac = mat3x3<f32>(
        vec3<f32>(0.0, -b * s0 - c * c0, b * c0 - c * s0),
        vec3<f32>(da1, -dc1 * s0, dc1 * c0),
        vec3<f32>(da2, -dc2 * s0, dc2 * c0),
    );
    return Leg(foot, jac);
}

fn leg_ik(p: vec3<f32>, side: f32) -> vec3<f32> {
    let b = side * HIP_OFFSET;
    let c = -sqrt(max(p.y * p.y + p.z * p.z - b * b, 1e-4));
    let q0 = atan2_poly(p.z, p.y) - atan2_poly(c, b);
    let r2 = p.x * p.x + c * c;
    let q2 = -acos_poly((r2 - THIGH * THIGH - CALF * CALF) / (2.0 * THIGH * CALF));
    let t2 = sincos(q2);
    let q1 = atan2_poly(-p.x, -c) - atan2_poly(CALF * t2.x, THIGH + CALF * t2.y);
    return vec3<f32>(q0, q1, q2);
}

fn step_unit(key: u32, what: u32, step: u32, k: u32) -> f32 {
    return rng_unit(rng_hash(key, STREAM_STEP, what, step, k));
}

fn step_draw(key: u32, what: u32, step: u32, k: u32) -> f32 {
    return 2.0 * step_unit(key, what, step, k) - 1.0;
}

fn draw_command(key: u32, step: u32) -> array<f32, 3> {
    let m = command_max();
    var c: array<f32, 3>;
    for (var k = 0u; k < 3u; k = k + 1u) {
        let zero = step_unit(key, DRAW_COMMAND, step, 3u + k) < params.command_zero;
        c[k] = select(m[k] * step_draw(key, DRAW_COMMAND, step, k), 0.0, zero);
    }
    return c;
}

fn v3(a: array<f32, 3>) -> vec3<f32> {
    return vec3<f32>(a[0], a[1], a[2]);
}

fn substep(s: ptr<function, State>, goal_q: array<f32, 12>, h: f32) -> f32 {
    let r = quat_rot((*s).quat);
    let kp = params.kp * (*s).kp_scale;
    let kd = params.kd * (*s).kd_scale;
    var force = vec3<f32>(0.0);
    var moment = vec3<f32>(0.0);
    var torque_sq = 0.0;
    var contact = 0u;
    let weight = (params.mass + (*s).added_mass) * GRAVITY;
    let pos = v3((*s).pos);
    let vel = v3((*s).vel);
    let omega = v3((*s).omega);
    for (var l = 0u; l < 4u; l = l + 1u) {
        let j0 = 3u * l;
        let lg = leg_fk((*s).q[j0], (*s).q[j0 + 1u], (*s).q[j0 + 2u], leg_side(l));
        let pb = hip(l) + lg.foot;
        let qd = vec3<f32>((*s).qd[j0], (*s).qd[j0 + 1u], (*s).qd[j0 + 2u]);
        let pw = pos + mul(r, pb);
        let vw = vel + mul(r, cross3(omega, pb) + mul(lg.jac, qd));
        let depth = FOOT_RADIUS - pw.z;
        var f = vec3<f32>(0.0);
        (*s).force[l] = 0.0;
        if depth > 0.0 {
            let normal = max(params.contact_k * depth - params.contact_c * vw.z, 0.0);
            if ((*s).contact & (1u << l)) == 0u {
                (*s).anchor[2u * l] = pw.x;
                (*s).anchor[2u * l + 1u] = pw.y;
            }
            var fx = -params.contact_k * (pw.x - (*s).anchor[2u * l]) - params.contact_c * vw.x;
            var fy = -params.contact_k * (pw.y - (*s).anchor[2u * l + 1u]) - params.contact_c * vw.y;
            let cap = (*s).friction * normal;
            let ft = sqrt(fx * fx + fy * fy);
            if ft > cap {
                let k = cap / ft;
                fx = fx * k;
                fy = fy * k;
                (*s).anchor[2u * l] = pw.x + fx / params.contact_k;
                (*s).anchor[2u * l + 1u] = pw.y + fy / params.contact_k;
            }
            f = vec3<f32>(fx, fy, normal);
            (*s).force[l] = normal / weight;
            contact = contact | (1u << l);
        }
        let fb = mul_t(r, f);
        force = force + f;
        moment = moment + cross3(pb, fb);
        let ext = mul_t(lg.jac, fb);
        for (var k = 0u; k < 3u; k = k + 1u) {
            let j = j0 + k;
            let tau = clip(kp * (goal_q[j] - (*s).q[j]) - kd * (*s).qd[j], -torque_max(k), torque_max(k));
            torque_sq = torque_sq + tau * tau;
            (*s).qd[j] = clip((*s).qd[j] + h * (tau + ext[k]) / params.rotor_inertia, -JOINT_SPEED_MAX, JOINT_SPEED_MAX);
        }
    }
    (*s).contact = contact;
    let m = params.mass + (*s).added_mass;
    for (var k = 0u; k < 3u; k = k + 1u) {
        (*s).vel[k] = (*s).vel[k] + h * force[k] / m;
    }
    (*s).vel[2] = (*s).vel[2] - h * GRAVITY;
    let i = vec3<f32>(params.inertia_x, params.inertia_y, params.inertia_z);
    let gyro = cross3(omega, i * omega);
    for (var k = 0u; k < 3u; k = k + 1u) {
        (*s).omega[k] = (*s).omega[k] + h * (moment[k] - gyro[k]) / i[k];
    }
    for (var k = 0u; k < 3u; k = k + 1u) {
        (*s).pos[k] = (*s).pos[k] + h * (*s).vel[k];
    }
    let qw = (*s).quat[0];
    let qx = (*s).quat[1];
    let qy = (*s).quat[2];
    let qz = (*s).quat[3];
    let wx = (*s).omega[0];
    let wy = (*s).omega[1];
    let wz = (*s).omega[2];
    let hh = 0.5 * h;
    let n0 = qw - hh * (qx * wx + qy * wy + qz * wz);
    let n1 = qx + hh * (qw * wx + qy * wz - qz * wy);
    let n2 = qy + hh * (qw * wy - qx * wz + qz * wx);
    let n3 = qz + hh * (qw * wz + qx * wy - qy * wx);
    let n = sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3);
    (*s).quat = array<f32, 4>(n0 / n, n1 / n, n2 / n, n3 / n);
    for (var j = 0u; j < 12u; j = j + 1u) {
        let lo = joint_low(j % 3u);
        let hi = joint_high(j % 3u);
        let q = (*s).q[j] + h * (*s).qd[j];
        if q < lo {
            (*s).q[j] = lo;
            (*s).qd[j] = max((*s).qd[j], 0.0);
        } else if q > hi {
            (*s).q[j] = hi;
            (*s).qd[j] = min((*s).qd[j], 0.0);
        } else {
            (*s).q[j] = q;
        }
    }
    return torque_sq;
}

// The trot gait generator of Quadruped::gait.
fn gait(s: State, cmd_in: vec3<f32>) -> array<f32, 12> {
    let r = quat_rot(s.quat);
    let v = mul_t(r, v3(s.vel));
    let gx = -r[0].z;
    let gy = -r[1].z;
    let t = f32(s.step) * params.dt / GAIT_PERIOD;
    let phase = t - floor(t);
    let weight = 0.5 * (params.mass + s.added_mass) * GRAVITY;
    let kp = params.kp * s.kp_scale;
    let cmd = vec3<f32>(
        v.x + clip(clip(cmd_in.x, -GAIT_BACK_MAX, 1.0) - v.x, -GAIT_RAMP, GAIT_RAMP),
        v.y + clip(cmd_in.y - v.y, -GAIT_RAMP, GAIT_RAMP),
        cmd_in.z,
    );
    var out: array<f32, 12>;
    for (var l = 0u; l < 4u; l = l + 1u) {
        var u = phase + select(0.0, 0.5, l == 1u || l == 2u);
        u = u - floor(u);
        let hx = leg_x(l) * HIP_X;
        let hy = leg_side(l) * (HIP_Y + HIP_OFFSET);
        let stride = vec2<f32>(GAIT_STRIDE * (cmd.x - cmd.z * hy), GAIT_STRIDE * (cmd.y + cmd.z * hx));
        let ox = clip(GAIT_RAIBERT * (v.x - cmd.x), -0.1, 0.1);
        let oy = clip(GAIT_RAIBERT * (v.y - cmd.y), -0.1, 0.1);
        var k: f32;
        var z: f32;
        if u < GAIT_DUTY {
            k = 0.5 - u / GAIT_DUTY;
            let tilt = gx * hx + gy * hy;
            let tilt_rate = s.omega[1] * hx - s.omega[0] * hy;
            z = -GAIT_DEPTH - GAIT_ATTITUDE * tilt - GAIT_ATTITUDE_RATE * tilt_rate;
        } else {
            let w = sincos(PI * (u - GAIT_DUTY) / (1.0 - GAIT_DUTY));
            k = -0.5 * w.y;
            z = -GAIT_DEPTH + GAIT_LIFT * w.x;
        }
        let x = stride.x * k + ox;
        let y = stride.y * k + oy + leg_side(l) * HIP_OFFSET;
        var q = leg_ik(vec3<f32>(x, y, z), leg_side(l));
        if u < GAIT_DUTY {
            let lg = leg_fk(q.x, q.y, q.z, leg_side(l));
            let f = vec3<f32>(r[0].z, r[1].z, r[2].z) * weight;
            let tau = mul_t(lg.jac, f);
            q = q - tau / kp;
        }
        out[3u * l] = q.x;
        out[3u * l + 1u] = q.y;
        out[3u * l + 2u] = q.z;
    }
    return out;
}

fn goal_in_base(s: State) -> vec2<f32> {
    let r = quat_rot(s.quat);
    let b = mul_t(r, vec3<f32>(s.goal[0] - s.pos[0], s.goal[1] - s.pos[1], 0.0));
    return b.xy;
}

fn goal_command(s: State) -> vec3<f32> {
    let g = goal_in_base(s);
    let d = sqrt(g.x * g.x + g.y * g.y);
    let heading = atan2_poly(g.y, g.x);
    let m = command_max();
    let wz = clip(2.0 * heading, -m.z, m.z);
    let vx = clip(1.5 * d, 0.0, m.x) * clip(1.0 - abs(heading), 0.0, 1.0);
    return vec3<f32>(vx, 0.0, wz);
}

fn fallen(s: State) -> bool {
    return quat_rot(s.quat)[2].z < params.min_up || s.pos[2] < params.min_height;
}

fn chance(s: State, what: u32, interval: f32) -> bool {
    return interval > 0.0 && step_unit(s.key, what, s.step, 7u) < params.dt / interval;
}

fn advance(s: ptr<function, State>) {
    (*s).step = (*s).step + 1u;
    if !NAV && chance(*s, DRAW_COMMAND, params.command_interval) {
        (*s).command = draw_command((*s).key, (*s).step);
    }
    if chance(*s, DRAW_PUSH, params.push_interval) {
        (*s).vel[0] = (*s).vel[0] + params.push_speed * step_draw((*s).key, DRAW_PUSH, (*s).step, 0u);
        (*s).vel[1] = (*s).vel[1] + params.push_speed * step_draw((*s).key, DRAW_PUSH, (*s).step, 1u);
    }
}

fn env_reset(i: u32, episode: u32) -> State {
    var d = rng_new(rt.seed, STREAM_RESET, i, episode);
    var s: State;
    s.key = rng_u32(&d);
    let yaw = rng_uniform(&d, -PI, PI);
    let t = sincos(0.5 * yaw);
    for (var j = 0u; j < 12u; j = j + 1u) {
        s.q[j] = default_pose(j % 3u) + rng_uniform(&d, -0.05, 0.05);
        s.qd[j] = 0.0;
        s.last_action[j] = 0.0;
    }
    let vx = rng_uniform(&d, -0.2, 0.2);
    let vy = rng_uniform(&d, -0.2, 0.2);
    s.friction = rng_uniform(&d, params.friction_min, params.friction_max);
    s.added_mass = rng_uniform(&d, params.added_mass_min, params.added_mass_max);
    s.kp_scale = rng_uniform(&d, 1.0 - params.gain_jitter, 1.0 + params.gain_jitter);
    s.kd_scale = rng_uniform(&d, 1.0 - params.gain_jitter, 1.0 + params.gain_jitter);
    let dist = rng_uniform(&d, params.goal_min, params.goal_max);
    let g = sincos(rng_uniform(&d, -PI, PI));
    s.pos = array<f32, 3>(0.0, 0.0, 0.29);
    s.quat = array<f32, 4>(t.y, 0.0, 0.0, t.x);
    s.vel = array<f32, 3>(vx, vy, 0.0);
    s.omega = array<f32, 3>(0.0, 0.0, 0.0);
    for (var k = 0u; k < 8u; k = k + 1u) {
        s.anchor[k] = 0.0;
    }
    for (var l = 0u; l < 4u; l = l + 1u) {
        s.force[l] = 0.0;
        s.air[l] = 0.0;
    }
    if NAV {
        s.command = array<f32, 3>(0.0, 0.0, 0.0);
    } else {
        s.command = draw_command(s.key, 0u);
    }
    s.goal = array<f32, 2>(dist * g.y, dist * g.x);
    s.contact = 0u;
    s.step = 0u;
    s.pad0 = 0u;
    return s;
}

fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    var a: array<f32, 12>;
    for (var k = 0u; k < 12u; k = k + 1u) {
        a[k] = 0.0;
    }
    for (var k = 0u; k < ACT_DIM; k = k + 1u) {
        let b = action_bounds(k);
        a[k] = clip(action(i, k), b.x, b.y);
    }
    var goal_q: array<f32, 12>;
    if NAV {
        let m = command_max();
        (*s).command = array<f32, 3>(a[0] * m.x, a[1] * m.y, a[2] * m.z);
        goal_q = gait(*s, v3((*s).command));
    } else {
        for (var j = 0u; j < 12u; j = j + 1u) {
            goal_q[j] = default_pose(j % 3u) + ACTION_SCALE * a[j];
        }
    }
    let h = params.dt / f32(SUBSTEPS);
    let was_down = (*s).contact;
    var torque_sq = 0.0;
    for (var k = 0u; k < SUBSTEPS; k = k + 1u) {
        torque_sq = substep(s, goal_q, h);
    }
    var air_bonus = 0.0;
    for (var l = 0u; l < 4u; l = l + 1u) {
        let down = ((*s).contact & (1u << l)) != 0u;
        if down && (was_down & (1u << l)) == 0u {
            air_bonus = air_bonus + (*s).air[l] - params.air_threshold;
        }
        (*s).air[l] = select((*s).air[l] + params.dt, 0.0, down);
    }
    let fell = fallen(*s);
    var result: StepResult;
    if NAV {
        let g = goal_in_base(*s);
        let reached = g.x * g.x + g.y * g.y < params.goal_radius * params.goal_radius;
        let effort = abs(a[0]) + abs(a[1]) + abs(a[2]);
        let reward = params.w_step + params.w_effort * effort + select(0.0, params.w_goal, reached);
        result = StepResult(reward, reached || fell, false, reached);
    } else {
        let r = quat_rot((*s).quat);
        let v = mul_t(r, v3((*s).vel));
        let w = v3((*s).omega);
        let c = v3((*s).command);
        let lin = ((v.x - c.x) * (v.x - c.x) + (v.y - c.y) * (v.y - c.y)) / params.tracking_sigma;
        let ang = (w.z - c.z) * (w.z - c.z) / params.tracking_sigma;
        var rate = 0.0;
        for (var j = 0u; j < 12u; j = j + 1u) {
            rate = rate + (a[j] - (*s).last_action[j]) * (a[j] - (*s).last_action[j]);
        }
        let moving = c.x * c.x + c.y * c.y > 0.01;
        let terms = params.w_lin_vel * exp(-lin)
            + params.w_ang_vel * exp(-ang)
            + params.w_lin_vel_z * v.z * v.z
            + params.w_ang_vel_xy * (w.x * w.x + w.y * w.y)
            + params.w_orientation * (r[0].z * r[0].z + r[1].z * r[1].z)
            + params.w_torques * torque_sq
            + params.w_action_rate * rate
            + select(0.0, params.w_air_time * air_bonus, moving)
            + select(0.0, params.w_termination, fell);
        result = StepResult(params.dt * terms, fell, false, false);
    }
    (*s).last_action = a;
    advance(s);
    return result;
}

fn env_observe(i: u32, s: State) {
    let r = quat_rot(s.quat);
    let v = mul_t(r, v3(s.vel));
    let g = vec3<f32>(-r[0].z, -r[1].z, -r[2].z);
    let b = i * OBS_DIM;
    let p = i * PRIV_DIM;
    let noise = params.obs_noise;
    for (var k = 0u; k < 3u; k = k + 1u) {
        obs[b + k] = v[k] + noise * 0.1 * step_draw(s.key, DRAW_NOISE, s.step, k);
        obs[b + 3u + k] = s.omega[k] + noise * 0.2 * step_draw(s.key, DRAW_NOISE, s.step, 3u + k);
        obs[b + 6u + k] = g[k] + noise * 0.05 * step_draw(s.key, DRAW_NOISE, s.step, 6u + k);
        priv_obs[p + k] = v[k];
        priv_obs[p + 3u + k] = s.omega[k];
        priv_obs[p + 6u + k] = g[k];
    }
    priv_obs[p + 9u] = s.pos[2];
    if NAV {
        let goal = goal_in_base(s);
        obs[b + 9u] = goal.x;
        obs[b + 10u] = goal.y;
        for (var k = 0u; k < 3u; k = k + 1u) {
            obs[b + 11u + k] = s.last_action[k];
        }
        priv_obs[p + 10u] = sqrt(goal.x * goal.x + goal.y * goal.y);
        for (var l = 0u; l < 4u; l = l + 1u) {
            priv_obs[p + 11u + l] = f32((s.contact >> l) & 1u);
        }
        priv_obs[p + 15u] = s.friction;
        priv_obs[p + 16u] = s.added_mass;
        priv_obs[p + 17u] = s.kp_scale;
    } else {
        for (var k = 0u; k < 3u; k = k + 1u) {
            obs[b + 9u + k] = s.command[k];
        }
        for (var j = 0u; j < 12u; j = j + 1u) {
            obs[b + 12u + j] = s.q[j] - default_pose(j % 3u) + noise * 0.01 * step_draw(s.key, DRAW_NOISE, s.step, 12u + j);
            obs[b + 24u + j] = s.qd[j] + noise * 1.5 * step_draw(s.key, DRAW_NOISE, s.step, 24u + j);
            obs[b + 36u + j] = s.last_action[j];
        }
        for (var l = 0u; l < 4u; l = l + 1u) {
            priv_obs[p + 10u + l] = f32((s.contact >> l) & 1u);
            priv_obs[p + 14u + l] = s.force[l];
            priv_obs[p + 18u + l] = s.air[l];
        }
        priv_obs[p + 22u] = s.friction;
        priv_obs[p + 23u] = s.added_mass;
        priv_obs[p + 24u] = s.kp_scale;
        priv_obs[p + 25u] = s.kd_scale;
    }
}

// The expert of Quadruped::expert.
fn env_expert(s: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    var out: array<f32, ACT_DIM>;
    if NAV {
        let c = goal_command(s);
        let m = command_max();
        for (var k = 0u; k < ACT_DIM; k = k + 1u) {
            out[k] = c[k] / m[k] + noise * rng_normal(r);
        }
    } else {
        let t = gait(s, v3(s.command));
        for (var j = 0u; j < ACT_DIM; j = j + 1u) {
            out[j] = (t[j] - default_pose(j % 3u)) / ACTION_SCALE + noise * rng_normal(r);
        }
    }
    return out;
}
