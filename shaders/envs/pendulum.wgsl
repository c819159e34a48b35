// Gymnasium Pendulum-v1, the same equations as envs/src/pendulum.rs, in f32. State, Params and
// the widths are generated from envs/src/pendulum.rs.
#import common/rng
#import common/math

fn action_bounds(k: u32) -> vec2<f32> {
    return vec2<f32>(-params.max_torque, params.max_torque);
}

fn env_reset(i: u32, episode: u32) -> State {
    var r = rng_new(rt.seed, STREAM_RESET, i, episode);
    let theta = rng_uniform(&r, -PI, PI);
    let theta_dot = rng_uniform(&r, -1.0, 1.0);
    return State(theta, theta_dot);
}

fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    let u = clip(action(i, 0u), -params.max_torque, params.max_torque);
    let th = (*s).theta;
    let thd = (*s).theta_dot;
    let thn = angle_normalize(th);
    let cost = thn * thn + 0.1 * (thd * thd) + 0.001 * (u * u);
    let gain = 3.0 * params.g / (2.0 * params.l);
    let inv = 3.0 / (params.m * params.l * params.l);
    let sn = sincos(th).x;
    let nthd = clip(thd + (gain * sn + inv * u) * params.dt, -params.max_speed, params.max_speed);
    (*s).theta = th + nthd * params.dt;
    (*s).theta_dot = nthd;
    return StepResult(-cost, false, false, false);
}

fn env_observe(i: u32, s: State) {
    let sc = sincos(s.theta);
    obs[i * OBS_DIM] = sc.y;
    obs[i * OBS_DIM + 1u] = sc.x;
    obs[i * OBS_DIM + 2u] = s.theta_dot;
    priv_obs[i * PRIV_DIM] = angle_normalize(s.theta);
    priv_obs[i * PRIV_DIM + 1u] = s.theta_dot;
}

// Energy pumping to the upright, then a PD hold (as Pendulum::expert).
fn env_expert(s: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    let gain = 3.0 * params.g / (2.0 * params.l);
    let th = angle_normalize(s.theta);
    let energy = 0.5 * s.theta_dot * s.theta_dot + gain * sincos(th).y;
    var u = -(12.0 * th + 2.5 * s.theta_dot);
    if abs(th) >= 0.6 {
        u = params.max_torque * select(-1.0, 1.0, (gain - energy) * s.theta_dot >= 0.0);
    }
    let a = clip(u + noise * params.max_torque * rng_normal(r), -params.max_torque, params.max_torque);
    return array<f32, ACT_DIM>(a);
}
