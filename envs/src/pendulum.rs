//! `pendulum`: Gymnasium Pendulum-v1, exactly (g = 10, m = 1, l = 1, dt = 0.05, max speed 8,
//! max torque 2), in f32. The calibration env for the learners. θ = 0 is upright.
//!
//! - obs: (cos θ, sin θ, θ̇) with θ not wrapped, as Gymnasium.
//! - privileged obs: (θ wrapped to [-π, π), θ̇).
//! - action: torque, clipped to [-2, 2].
//! - reward: −(θ_norm² + 0.1 θ̇² + 0.001 u²) of the state before the step.
//! - never terminates; truncated after 200 steps. Reset: θ ~ U(−π, π), θ̇ ~ U(−1, 1).

use wgrl_engine::math::{angle_normalize, clip, sin, sincos};
use wgrl_engine::rng::Draws;
use wgrl_engine::scene::{self, colors};
use wgrl_engine::{ActionBound, Block, Camera, Env, EnvSpec, Primitive, StateField, View};

wgrl_engine::wgsl_struct! {
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct State {
    pub theta: f32,
    pub theta_dot: f32,
}
}

wgrl_engine::wgsl_struct! {
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub g: f32,
    pub m: f32,
    pub l: f32,
    pub dt: f32,
    pub max_speed: f32,
    pub max_torque: f32,
    pub _pad0: f32,
    pub _pad1: f32,
}
}

impl Default for Params {
    /// Gymnasium's Pendulum-v1 constants.
    fn default() -> Self {
        Self { g: 10.0, m: 1.0, l: 1.0, dt: 0.05, max_speed: 8.0, max_torque: 2.0, _pad0: 0.0, _pad1: 0.0 }
    }
}

pub const SPEC: EnvSpec = EnvSpec {
    name: "pendulum",
    obs: &["cos_theta", "sin_theta", "theta_dot"],
    priv_obs: &["theta_wrapped", "theta_dot"],
    actions: &[ActionBound { name: "torque", low: -2.0, high: 2.0 }],
    control_hz: 20.0,
    max_episode_steps: 200,
    state: &[StateField::f32("theta"), StateField::f32("theta_dot")],
};

#[derive(Clone, Debug, Default)]
pub struct Pendulum {
    pub params: Params,
}

impl Pendulum {
    /// One step of one pendulum: (new θ, new θ̇, reward). The block step below is this, per lane.
    #[inline(always)]
    fn dynamics(&self, th: f32, thd: f32, a: f32) -> (f32, f32, f32) {
        let p = &self.params;
        let u = clip(a, -p.max_torque, p.max_torque);
        let thn = angle_normalize(th);
        let cost = thn * thn + 0.1 * (thd * thd) + 0.001 * (u * u);
        let gain = 3.0 * p.g / (2.0 * p.l);
        let inv = 3.0 / (p.m * p.l * p.l);
        let nthd = clip(thd + (gain * sin(th) + inv * u) * p.dt, -p.max_speed, p.max_speed);
        (th + nthd * p.dt, nthd, -cost)
    }
}

impl Env for Pendulum {
    type State = State;
    type Params = Params;

    fn spec(&self) -> &'static EnvSpec {
        &SPEC
    }
    fn params(&self) -> Params {
        self.params
    }
    fn params_mut(&mut self) -> &mut Params {
        &mut self.params
    }
    fn wgsl(&self) -> &'static str {
        include_str!("../../shaders/envs/pendulum.wgsl")
    }

    fn reset(&self, d: &mut Draws) -> State {
        let theta = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
        let theta_dot = d.uniform(-1.0, 1.0);
        State { theta, theta_dot }
    }

    fn observe(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        let (sn, cs) = sincos(s.theta);
        obs.copy_from_slice(&[cs, sn, s.theta_dot]);
        priv_obs.copy_from_slice(&[angle_normalize(s.theta), s.theta_dot]);
    }

    #[inline(always)]
    fn step_block(&self, b: Block<'_>) {
        // Structure of arrays: θ and θ̇ are contiguous over the lanes, and the loop is written
        // with iterators (no bounds checks), so it vectorizes.
        let n = b.lanes;
        let (th, thd) = bytemuck::cast_slice_mut::<u32, f32>(b.state).split_at_mut(wgrl_engine::LANES);
        let obs: &mut [[f32; 3]] = bytemuck::cast_slice_mut(&mut b.obs[..3 * n]);
        let priv_obs: &mut [[f32; 2]] = bytemuck::cast_slice_mut(&mut b.priv_obs[..2 * n]);
        let lanes = th[..n].iter_mut().zip(&mut thd[..n]).zip(&b.actions[..n]);
        let outs = obs.iter_mut().zip(priv_obs.iter_mut()).zip(b.reward.iter_mut().zip(b.flags.iter_mut()));
        for (((th, thd), &a), ((o, p), (r, f))) in lanes.zip(outs) {
            let (nth, nthd, reward) = self.dynamics(*th, *thd, a);
            *th = nth;
            *thd = nthd;
            let (sn, cs) = sincos(nth);
            *o = [cs, sn, nthd];
            *p = [angle_normalize(nth), nthd];
            *r = reward;
            *f = 0;
        }
    }

    /// Energy pumping to the upright, then a PD hold. The pendulum's energy
    /// E = θ̇²/2 + (3g/2l) cos θ changes as dE/dt = (3/ml²) u θ̇.
    fn expert(&self, s: &State, noise: f32, d: &mut Draws, action: &mut [f32]) {
        let p = &self.params;
        let gain = 3.0 * p.g / (2.0 * p.l);
        let th = angle_normalize(s.theta);
        let energy = 0.5 * s.theta_dot * s.theta_dot + gain * sincos(th).1;
        let u = if th.abs() < 0.6 {
            -(12.0 * th + 2.5 * s.theta_dot)
        } else {
            let pump = (gain - energy) * s.theta_dot;
            p.max_torque * pump.signum()
        };
        action[0] = clip(u + noise * p.max_torque * d.normal(), -p.max_torque, p.max_torque);
    }

    /// A rod of length l from a pivot 1.2 m up, swinging in the x-z plane (θ = 0 upright).
    fn scene(&self, s: &State, out: &mut Vec<Primitive>) {
        let l = self.params.l;
        let (sn, cs) = sincos(s.theta);
        let pivot = [0.0, 0.0, 1.2];
        let dir = [-sn, 0.0, cs];
        let at = |t: f32| [pivot[0] + dir[0] * t, pivot[1], pivot[2] + dir[2] * t];
        out.push(Primitive::capsule(at(0.5 * l), scene::about_y(-s.theta), 0.06, 0.5 * l, colors::ROBOT));
        out.push(Primitive::sphere(pivot, 0.06, colors::FIXTURE));
        out.push(Primitive::sphere(at(l), 0.08, colors::OBJECT));
    }

    /// The angular speed within `max_speed`.
    fn invariant(&self, s: &State) -> Result<(), String> {
        let m = self.params.max_speed;
        if !(s.theta.is_finite() && (-m..=m).contains(&s.theta_dot)) {
            return Err(format!("theta {} turning at {}", s.theta, s.theta_dot));
        }
        Ok(())
    }

    fn camera(&self, _: &State, view: View) -> Option<Camera> {
        (view == View::Third).then(|| Camera::looking([0.0, -2.8, 1.1], [0.0, 0.0, 1.0]))
    }
}
