//! `quadruped` (velocity tracking) and `quadruped-nav` (walk to a goal through the velocity
//! commands of a built-in gait controller): a simplified Go1-sized robot that walks and falls.
//!
//! - Model: a rigid base (position, unit quaternion, linear velocity in the world frame, angular
//!   velocity in the base frame, mass and diagonal inertia) and four legs (FL, FR, RL, RR) of three
//!   joints each (hip abduction about x, thigh and knee pitch about y; Go1's link lengths).
//!   The legs are massless for the base; each joint has a reflected rotor inertia. A PD
//!   controller drives each joint to its target (torques clipped to the motor limits), and a
//!   spring-damper contact pushes each round foot out of the ground, with a tangential spring
//!   anchored where the foot touched down, capped by the friction cone (Coulomb: past the cap
//!   the foot slips and the anchor follows). The contact force acts on the base at the foot
//!   (force and moment about the centre of mass) and on the joints through the leg Jacobian
//!   (τ = Jᵀ f). Semi-implicit Euler at 200 Hz, 4 substeps per 50 Hz control step.
//! - Randomized per episode: friction, added base mass, PD gains (±10 %), initial joint angles
//!   and base velocity, heading. Within an episode (draws keyed per episode, so both backends and
//!   replays agree): commands (vx, vy, ωz) resampled after exponential times with per-axis
//!   zeroing, pushes (a random change of the base's horizontal velocity).
//! - `quadruped` actions (12): joint target offsets, target = default pose + 0.5·a, a in [-2, 2].
//!   obs (48, with uniform sensor noise as Isaac Lab's): base linear and angular velocity in the
//!   base frame, projected gravity, command, joint angles minus default, joint velocities, last
//!   action. privileged obs (26): the clean base velocities, gravity and height, foot contacts,
//!   normal contact forces (in units of the weight), feet air times, friction, added mass, PD
//!   gain scales. Reward (Isaac Lab / Playground's terms, times dt as they do):
//!   1.0·exp(-‖v_xy - c_xy‖²/0.25) plus 0.5·exp(-(ω_z - c_ωz)²/0.25), penalties on vertical
//!   velocity, roll/pitch rate, tilt, torques and action rate, a feet-air-time bonus while
//!   commanded to move, and a termination penalty; weights in [`Params`]. Terminated when the
//!   base tips over (its up axis below 60° from vertical) or drops below `min_height`;
//!   truncated at 20 s (1000 steps).
//! - `quadruped-nav` ([QuadVLA]'s setting): actions (3) are the velocity command
//!   (vx, vy, ωz) in [-1, 1] (scaled to the command bounds) fed to [`Quadruped::gait`]; the goal
//!   is a point 1-2.5 m away. obs (14): base velocities, projected gravity, the goal in the base
//!   frame, last action. Reward as that paper: +10 at success, -0.01 per step, -0.01 per unit of
//!   action (Σ|a|). Success (terminates): the base within `goal_radius` of the goal; a fall
//!   terminates; truncated at 5 s (250 steps).
//! - Expert: a trot gait generator (diagonal pairs, 0.3 s period) with Raibert-style foot
//!   placement, foot targets turned into joint targets by analytic leg inverse kinematics; for
//!   `quadruped-nav`, a go-to-goal command on top of it.
//!
//! Simplified: no leg mass or leg-leg/leg-body collisions, flat ground only, the base itself has
//! no contact (it terminates first). `shaders/envs/quadruped.wgsl` is the same model, line by line.

// Index loops mirror the WGSL kernel line by line.
#![allow(clippy::needless_range_loop)]

use crate::vec3::{add, mul, mul_t, scale, sub, M3, V3};
use wgrl_engine::math::{acos, atan2, clip, floor, sincos};
use wgrl_engine::rng::{self, Draws};
use wgrl_engine::scene::colors;
use wgrl_engine::spec::join_names;
use wgrl_engine::{
    step_lanes, ActionBound, Block, Camera, Env, EnvSpec, Preamble, Primitive, StateField, StepResult, View,
};

wgrl_engine::wgsl_consts! {
    fn declare_consts("") {
        pub const SUBSTEPS: u32 = 4;
        /// Hip joint origins in the base frame are at (±HIP_X, ±HIP_Y, 0); legs FL, FR, RL, RR.
        pub const HIP_X: f32 = 0.1881;
        pub const HIP_Y: f32 = 0.04675;
        /// Lateral offset of the thigh from the abduction axis, thigh and calf lengths, foot radius (m).
        pub const HIP_OFFSET: f32 = 0.08;
        pub const THIGH: f32 = 0.213;
        pub const CALF: f32 = 0.213;
        pub const FOOT_RADIUS: f32 = 0.02;
        pub const JOINT_SPEED_MAX: f32 = 30.0;
        pub const ACTION_SCALE: f32 = 0.5;
        pub const GRAVITY: f32 = 9.81;
        /// Trot: period (s), stance fraction, swing height (m), nominal foot depth below the hip (m),
        /// Raibert feedback gain (s), attitude feedback (m per unit of tilt).
        pub const GAIT_PERIOD: f32 = 0.3;
        pub const GAIT_DUTY: f32 = 0.5;
        pub const GAIT_LIFT: f32 = 0.06;
        pub const GAIT_DEPTH: f32 = 0.26;
        pub const GAIT_RAIBERT: f32 = 0.12;
        /// Stride per unit of commanded velocity (s): the stance time, lengthened for the feet's PD lag.
        pub const GAIT_STRIDE: f32 = 1.35 * GAIT_DUTY * GAIT_PERIOD;
        pub const GAIT_ATTITUDE: f32 = 1.0;
        pub const GAIT_ATTITUDE_RATE: f32 = 0.1;
        /// Largest difference between the reference velocity and the measured one (m/s).
        pub const GAIT_RAMP: f32 = 0.3;
        /// The gait walks backwards no faster than this (m/s): faster, its trot is unstable.
        pub const GAIT_BACK_MAX: f32 = 0.5;
        /// Sub-streams of the per-episode step draws.
        const DRAW_NOISE: u32 = 0;
        const DRAW_COMMAND: u32 = 1;
        const DRAW_PUSH: u32 = 2;
    }
}

pub const JOINTS: usize = 12;
pub const LEG_X: [f32; 4] = [1.0, 1.0, -1.0, -1.0];
pub const LEG_SIDE: [f32; 4] = [1.0, -1.0, 1.0, -1.0];
/// Default joint angles (abduction, thigh, knee) of every leg: standing, base 0.28 m high.
pub const DEFAULT_POSE: [f32; 3] = [0.0, 0.9, -1.8];
pub const JOINT_LOW: [f32; 3] = [-0.86, -0.69, -2.82];
pub const JOINT_HIGH: [f32; 3] = [0.86, 4.5, -0.89];
pub const TORQUE_MAX: [f32; 3] = [23.7, 23.7, 35.55];

wgrl_engine::wgsl_struct! {
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct State {
    pub pos: V3,
    /// Orientation (w, x, y, z), base to world.
    pub quat: [f32; 4],
    /// Linear velocity (world frame) and angular velocity (base frame).
    pub vel: V3,
    pub omega: V3,
    /// Joint angles and rates, leg by leg (abduction, thigh, knee).
    pub q: [f32; JOINTS],
    pub qd: [f32; JOINTS],
    /// The last action (the first 3 entries in `quadruped-nav`).
    pub last_action: [f32; JOINTS],
    /// Where each foot's tangential contact spring is anchored (x, y), valid while in contact.
    pub anchor: [f32; 8],
    /// Normal contact force of each foot in the last substep, in units of the robot's weight.
    pub force: [f32; 4],
    /// Time each foot has been in the air (s).
    pub air: [f32; 4],
    /// The commanded (vx, vy, ωz) in the base's heading frame.
    pub command: V3,
    pub goal: [f32; 2],
    pub friction: f32,
    pub added_mass: f32,
    pub kp_scale: f32,
    pub kd_scale: f32,
    /// Bit l: foot l touched the ground in the last substep.
    pub contact: u32,
    /// Key of this episode's step draws, and the step index.
    pub key: u32,
    pub step: u32,
    pub pad0: u32,
}
}

wgrl_engine::wgsl_struct! {
/// Physical parameters, randomization ranges and reward weights: the one place they are set.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub dt: f32,
    pub mass: f32,
    /// Diagonal inertia of the base (kg m²).
    pub inertia_x: f32,
    pub inertia_y: f32,
    pub inertia_z: f32,
    pub rotor_inertia: f32,
    pub kp: f32,
    pub kd: f32,
    pub gain_jitter: f32,
    pub contact_k: f32,
    pub contact_c: f32,
    pub friction_min: f32,
    pub friction_max: f32,
    pub added_mass_min: f32,
    pub added_mass_max: f32,
    /// Mean time between pushes (s; 0 = none) and the largest velocity change (m/s).
    pub push_interval: f32,
    pub push_speed: f32,
    /// Command bounds (vx, vy, ωz), mean time between resamplings (s), per-axis zeroing chance.
    pub command_vx: f32,
    pub command_vy: f32,
    pub command_wz: f32,
    pub command_interval: f32,
    pub command_zero: f32,
    /// Scale of the sensor noise (1 = Isaac Lab's levels, 0 = clean).
    pub obs_noise: f32,
    pub min_height: f32,
    /// Terminated when the base's up axis has a world z below this.
    pub min_up: f32,
    pub tracking_sigma: f32,
    pub w_lin_vel: f32,
    pub w_ang_vel: f32,
    pub w_lin_vel_z: f32,
    pub w_ang_vel_xy: f32,
    pub w_orientation: f32,
    pub w_torques: f32,
    pub w_action_rate: f32,
    pub w_air_time: f32,
    pub air_threshold: f32,
    pub w_termination: f32,
    /// `quadruped-nav`: 1 for that variant.
    pub nav: u32,
    pub goal_min: f32,
    pub goal_max: f32,
    pub goal_radius: f32,
    pub w_goal: f32,
    pub w_step: f32,
    pub w_effort: f32,
}
}

impl Params {
    /// The command bounds (vx, vy, ωz).
    pub fn command_max(&self) -> V3 {
        [self.command_vx, self.command_vy, self.command_wz]
    }
}

impl Default for Params {
    fn default() -> Self {
        Self {
            dt: 0.02,
            mass: 12.0,
            inertia_x: 0.1,
            inertia_y: 0.25,
            inertia_z: 0.28,
            rotor_inertia: 0.03,
            kp: 40.0,
            kd: 1.0,
            gain_jitter: 0.1,
            contact_k: 4000.0,
            contact_c: 30.0,
            friction_min: 0.4,
            friction_max: 1.0,
            added_mass_min: -1.0,
            added_mass_max: 2.0,
            push_interval: 10.0,
            push_speed: 0.5,
            command_vx: 1.0,
            command_vy: 0.5,
            command_wz: 1.0,
            command_interval: 5.0,
            command_zero: 0.1,
            obs_noise: 1.0,
            min_height: 0.12,
            min_up: 0.5,
            tracking_sigma: 0.25,
            w_lin_vel: 1.0,
            w_ang_vel: 0.5,
            w_lin_vel_z: -2.0,
            w_ang_vel_xy: -0.05,
            w_orientation: -5.0,
            w_torques: -2e-4,
            w_action_rate: -0.01,
            w_air_time: 0.1,
            air_threshold: 0.2,
            w_termination: -100.0,
            nav: 0,
            goal_min: 1.0,
            goal_max: 2.5,
            goal_radius: 0.3,
            w_goal: 10.0,
            w_step: -0.01,
            w_effort: -0.01,
        }
    }
}

const J: ActionBound = ActionBound { name: "", low: -2.0, high: 2.0 };
const C: ActionBound = ActionBound { name: "", low: -1.0, high: 1.0 };

const STATE_FIELDS: &[StateField] = &[
    StateField::f32s("pos", 3),
    StateField::f32s("quat", 4),
    StateField::f32s("vel", 3),
    StateField::f32s("omega", 3),
    StateField::f32s("q", 12),
    StateField::f32s("qd", 12),
    StateField::f32s("last_action", 12),
    StateField::f32s("anchor", 8),
    StateField::f32s("force", 4),
    StateField::f32s("air", 4),
    StateField::f32s("command", 3),
    StateField::f32s("goal", 2),
    StateField::f32("friction"),
    StateField::f32("added_mass"),
    StateField::f32("kp_scale"),
    StateField::f32("kd_scale"),
    StateField::u32("contact"),
    StateField::u32("key"),
    StateField::u32("step"),
    StateField::u32("pad0"),
];

macro_rules! legs {
    ($p:literal) => {
        [
            concat!($p, "_fl_hip"),
            concat!($p, "_fl_thigh"),
            concat!($p, "_fl_knee"),
            concat!($p, "_fr_hip"),
            concat!($p, "_fr_thigh"),
            concat!($p, "_fr_knee"),
            concat!($p, "_rl_hip"),
            concat!($p, "_rl_thigh"),
            concat!($p, "_rl_knee"),
            concat!($p, "_rr_hip"),
            concat!($p, "_rr_thigh"),
            concat!($p, "_rr_knee"),
        ]
    };
}

const BASE: [&str; 9] = [
    "lin_vel_x",
    "lin_vel_y",
    "lin_vel_z",
    "ang_vel_x",
    "ang_vel_y",
    "ang_vel_z",
    "gravity_x",
    "gravity_y",
    "gravity_z",
];
const OBS: [&str; 48] = join_names(&[
    &BASE,
    &["command_vx", "command_vy", "command_wz"],
    &legs!("joint_pos"),
    &legs!("joint_vel"),
    &legs!("action"),
]);
const PRIV_WALK: [&str; 26] = join_names(&[
    &BASE,
    &["height"],
    &["contact_fl", "contact_fr", "contact_rl", "contact_rr"],
    &["force_fl", "force_fr", "force_rl", "force_rr"],
    &["air_fl", "air_fr", "air_rl", "air_rr"],
    &["friction", "added_mass", "kp_scale", "kd_scale"],
]);
const OBS_NAV: [&str; 14] = join_names(&[&BASE, &["goal_x", "goal_y"], &["action_vx", "action_vy", "action_wz"]]);
const PRIV_NAV: [&str; 18] = join_names(&[
    &BASE,
    &["height", "goal_distance"],
    &["contact_fl", "contact_fr", "contact_rl", "contact_rr"],
    &["friction", "added_mass", "kp_scale"],
]);

pub const SPEC: EnvSpec = EnvSpec {
    name: "quadruped",
    obs: &OBS,
    priv_obs: &PRIV_WALK,
    actions: &[
        ActionBound { name: "fl_hip", ..J },
        ActionBound { name: "fl_thigh", ..J },
        ActionBound { name: "fl_knee", ..J },
        ActionBound { name: "fr_hip", ..J },
        ActionBound { name: "fr_thigh", ..J },
        ActionBound { name: "fr_knee", ..J },
        ActionBound { name: "rl_hip", ..J },
        ActionBound { name: "rl_thigh", ..J },
        ActionBound { name: "rl_knee", ..J },
        ActionBound { name: "rr_hip", ..J },
        ActionBound { name: "rr_thigh", ..J },
        ActionBound { name: "rr_knee", ..J },
    ],
    control_hz: 50.0,
    max_episode_steps: 1000,
    state: STATE_FIELDS,
};

pub const SPEC_NAV: EnvSpec = EnvSpec {
    name: "quadruped-nav",
    obs: &OBS_NAV,
    priv_obs: &PRIV_NAV,
    actions: &[ActionBound { name: "vx", ..C }, ActionBound { name: "vy", ..C }, ActionBound { name: "wz", ..C }],
    control_hz: 50.0,
    max_episode_steps: 250,
    state: STATE_FIELDS,
};

/// Base-to-world rotation of a unit quaternion (w, x, y, z).
#[inline(always)]
pub fn quat_rot(q: &[f32; 4]) -> M3 {
    let [w, x, y, z] = *q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

#[inline(always)]
fn cross(a: &V3, b: &V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Hip joint origin of leg `l` in the base frame.
#[inline(always)]
pub fn hip(l: usize) -> V3 {
    [LEG_X[l] * HIP_X, LEG_SIDE[l] * HIP_Y, 0.0]
}

/// Forward kinematics of a leg: the foot's centre relative to its hip origin (base frame), and
/// the Jacobian `j[r][c]` = ∂p_r/∂q_c.
#[inline(always)]
pub fn leg(q0: f32, q1: f32, q2: f32, side: f32) -> (V3, M3) {
    let (s0, c0) = sincos(q0);
    let (s1, c1) = sincos(q1);
    let (s12, c12) = sincos(q1 + q2);
    let b = side * HIP_OFFSET;
    let a = -THIGH * s1 - CALF * s12;
    let c = -THIGH * c1 - CALF * c12;
    let (da1, dc1) = (-THIGH * c1 - CALF * c12, THIGH * s1 + CALF * s12);
    let (da2, dc2) = (-CALF * c12, CALF * s12);
    let p = [a, b * c0 - c * s0, b * s0 + c * c0];
    let j = [[0.0, da1, da2], [-b * s0 - c * c0, -dc1 * s0, -dc2 * s0], [b * c0 - c * s0, dc1 * c0, dc2 * c0]];
    (p, j)
}

/// Inverse kinematics: joint angles that put the foot at `p` relative to the hip origin (the
/// knee bent backwards; unreachable targets come as close as the leg allows).
#[inline(always)]
pub fn leg_ik(p: &V3, side: f32) -> V3 {
    let b = side * HIP_OFFSET;
    let c = -(p[1] * p[1] + p[2] * p[2] - b * b).max(1e-4).sqrt();
    let q0 = atan2(p[2], p[1]) - atan2(c, b);
    let r2 = p[0] * p[0] + c * c;
    let q2 = -acos((r2 - THIGH * THIGH - CALF * CALF) / (2.0 * THIGH * CALF));
    let (s2, c2) = sincos(q2);
    let q1 = atan2(-p[0], -c) - atan2(CALF * s2, THIGH + CALF * c2);
    [q0, q1, q2]
}

/// Uniform in [0, 1) from draw `k` of sub-stream `what` at step `step` of the episode `key`.
#[inline(always)]
fn step_unit(key: u32, what: u32, step: u32, k: u32) -> f32 {
    rng::unit_f32(rng::hash(key, rng::STREAM_STEP, what, step, k))
}

/// Uniform in [-1, 1), as [`step_unit`].
#[inline(always)]
fn step_draw(key: u32, what: u32, step: u32, k: u32) -> f32 {
    2.0 * step_unit(key, what, step, k) - 1.0
}

#[derive(Clone, Debug, Default)]
pub struct Quadruped {
    pub params: Params,
}

impl Quadruped {
    /// The `quadruped-nav` variant.
    pub fn nav() -> Self {
        Self { params: Params { nav: 1, ..Params::default() } }
    }

    fn is_nav(&self) -> bool {
        self.params.nav != 0
    }

    /// The command drawn at `step` of episode `key`: uniform within the bounds, each axis zeroed
    /// with probability `command_zero`.
    fn draw_command(&self, key: u32, step: u32) -> V3 {
        let p = &self.params;
        let mut c = [0.0; 3];
        for k in 0..3 {
            let zero = step_unit(key, DRAW_COMMAND, step, 3 + k as u32) < p.command_zero;
            c[k] = if zero { 0.0 } else { p.command_max()[k] * step_draw(key, DRAW_COMMAND, step, k as u32) };
        }
        c
    }

    /// One physics substep under joint targets `target`; returns Σ τ² of the joint torques.
    #[inline(always)]
    fn substep(&self, s: &mut State, target: &[f32; JOINTS], h: f32) -> f32 {
        let p = &self.params;
        let r = quat_rot(&s.quat);
        let (kp, kd) = (p.kp * s.kp_scale, p.kd * s.kd_scale);
        let (mut force, mut moment) = ([0.0f32; 3], [0.0f32; 3]);
        let mut torque_sq = 0.0;
        let mut contact = 0u32;
        let weight = (p.mass + s.added_mass) * GRAVITY;
        for l in 0..4 {
            let j0 = 3 * l;
            let (foot, jac) = leg(s.q[j0], s.q[j0 + 1], s.q[j0 + 2], LEG_SIDE[l]);
            let pb = add(&hip(l), &foot);
            let qd = [s.qd[j0], s.qd[j0 + 1], s.qd[j0 + 2]];
            let pw = add(&s.pos, &mul(&r, &pb));
            let vw = add(&s.vel, &mul(&r, &add(&cross(&s.omega, &pb), &mul(&jac, &qd))));
            let depth = FOOT_RADIUS - pw[2];
            let mut f = [0.0f32; 3];
            s.force[l] = 0.0;
            if depth > 0.0 {
                let normal = (p.contact_k * depth - p.contact_c * vw[2]).max(0.0);
                if s.contact & (1 << l) == 0 {
                    s.anchor[2 * l] = pw[0];
                    s.anchor[2 * l + 1] = pw[1];
                }
                let mut fx = -p.contact_k * (pw[0] - s.anchor[2 * l]) - p.contact_c * vw[0];
                let mut fy = -p.contact_k * (pw[1] - s.anchor[2 * l + 1]) - p.contact_c * vw[1];
                let cap = s.friction * normal;
                let ft = (fx * fx + fy * fy).sqrt();
                if ft > cap {
                    // Slipping: the force is on the cone and the anchor follows the foot.
                    let k = cap / ft;
                    fx *= k;
                    fy *= k;
                    s.anchor[2 * l] = pw[0] + fx / p.contact_k;
                    s.anchor[2 * l + 1] = pw[1] + fy / p.contact_k;
                }
                f = [fx, fy, normal];
                s.force[l] = normal / weight;
                contact |= 1 << l;
            }
            let fb = mul_t(&r, &f);
            force = add(&force, &f);
            moment = add(&moment, &cross(&pb, &fb));
            let ext = mul_t(&jac, &fb);
            for k in 0..3 {
                let tau = clip(kp * (target[j0 + k] - s.q[j0 + k]) - kd * s.qd[j0 + k], -TORQUE_MAX[k], TORQUE_MAX[k]);
                torque_sq += tau * tau;
                s.qd[j0 + k] =
                    clip(s.qd[j0 + k] + h * (tau + ext[k]) / p.rotor_inertia, -JOINT_SPEED_MAX, JOINT_SPEED_MAX);
            }
        }
        s.contact = contact;
        let m = p.mass + s.added_mass;
        for k in 0..3 {
            s.vel[k] += h * force[k] / m;
        }
        s.vel[2] -= h * GRAVITY;
        let (w, i) = (s.omega, [p.inertia_x, p.inertia_y, p.inertia_z]);
        let gyro = cross(&w, &[i[0] * w[0], i[1] * w[1], i[2] * w[2]]);
        for k in 0..3 {
            s.omega[k] += h * (moment[k] - gyro[k]) / i[k];
        }
        for k in 0..3 {
            s.pos[k] += h * s.vel[k];
        }
        // q <- normalize(q + h/2 · q ⊗ (0, ω)).
        let [qw, qx, qy, qz] = s.quat;
        let [wx, wy, wz] = s.omega;
        let hh = 0.5 * h;
        let nq = [
            qw - hh * (qx * wx + qy * wy + qz * wz),
            qx + hh * (qw * wx + qy * wz - qz * wy),
            qy + hh * (qw * wy - qx * wz + qz * wx),
            qz + hh * (qw * wz + qx * wy - qy * wx),
        ];
        let n = (nq[0] * nq[0] + nq[1] * nq[1] + nq[2] * nq[2] + nq[3] * nq[3]).sqrt();
        s.quat = [nq[0] / n, nq[1] / n, nq[2] / n, nq[3] / n];
        for j in 0..JOINTS {
            let (lo, hi) = (JOINT_LOW[j % 3], JOINT_HIGH[j % 3]);
            let q = s.q[j] + h * s.qd[j];
            if q < lo {
                s.q[j] = lo;
                s.qd[j] = s.qd[j].max(0.0);
            } else if q > hi {
                s.q[j] = hi;
                s.qd[j] = s.qd[j].min(0.0);
            } else {
                s.q[j] = q;
            }
        }
        torque_sq
    }

    /// Joint targets of the trot gait generator tracking the body-frame command `cmd` at the
    /// state's gait phase: stance feet sweep backwards under the commanded motion, swing feet
    /// land ahead by half a stride plus a Raibert correction for the velocity error, and stance
    /// legs lengthen on the side the base tilts towards.
    pub fn gait(&self, s: &State, cmd: &V3) -> [f32; JOINTS] {
        let r = quat_rot(&s.quat);
        let v = mul_t(&r, &s.vel);
        // Projected gravity (-z of the world in the base frame).
        let (gx, gy) = (-r[2][0], -r[2][1]);
        let t = s.step as f32 * self.params.dt / GAIT_PERIOD;
        let phase = t - floor(t);
        let p = &self.params;
        let weight = 0.5 * (p.mass + s.added_mass) * GRAVITY;
        let kp = p.kp * s.kp_scale;
        // The reference velocity ramps towards the command, so that a step change of the command
        // does not throw the base over.
        let cmd = [
            v[0] + clip(clip(cmd[0], -GAIT_BACK_MAX, 1.0) - v[0], -GAIT_RAMP, GAIT_RAMP),
            v[1] + clip(cmd[1] - v[1], -GAIT_RAMP, GAIT_RAMP),
            cmd[2],
        ];
        let mut out = [0.0; JOINTS];
        for l in 0..4 {
            let u = phase + if l == 1 || l == 2 { 0.5 } else { 0.0 };
            let u = u - floor(u);
            let (hx, hy) = (LEG_X[l] * HIP_X, LEG_SIDE[l] * (HIP_Y + HIP_OFFSET));
            let stride = [GAIT_STRIDE * (cmd[0] - cmd[2] * hy), GAIT_STRIDE * (cmd[1] + cmd[2] * hx)];
            // Raibert feedback: a base faster than commanded puts its feet further ahead.
            let ox = clip(GAIT_RAIBERT * (v[0] - cmd[0]), -0.1, 0.1);
            let oy = clip(GAIT_RAIBERT * (v[1] - cmd[1]), -0.1, 0.1);
            let (k, z);
            if u < GAIT_DUTY {
                k = 0.5 - u / GAIT_DUTY;
                // Lengthen the legs on the low side (gravity leans towards it in the base frame).
                let tilt = gx * hx + gy * hy;
                let tilt_rate = s.omega[1] * hx - s.omega[0] * hy;
                z = -GAIT_DEPTH - GAIT_ATTITUDE * tilt - GAIT_ATTITUDE_RATE * tilt_rate;
            } else {
                let (sw, cw) = sincos(std::f32::consts::PI * (u - GAIT_DUTY) / (1.0 - GAIT_DUTY));
                k = -0.5 * cw;
                z = -GAIT_DEPTH + GAIT_LIFT * sw;
            }
            let x = stride[0] * k + ox;
            let y = stride[1] * k + oy + LEG_SIDE[l] * HIP_OFFSET;
            let mut q = leg_ik(&[x, y, z], LEG_SIDE[l]);
            if u < GAIT_DUTY {
                // Feed-forward: offset the targets by the PD deflection that carrying half the
                // weight would cause (τ = Jᵀ f), so the stance legs do not sag.
                let (_, jac) = leg(q[0], q[1], q[2], LEG_SIDE[l]);
                let f = scale(&[r[2][0], r[2][1], r[2][2]], weight);
                let tau = mul_t(&jac, &f);
                for k in 0..3 {
                    q[k] -= tau[k] / kp;
                }
            }
            out[3 * l..3 * l + 3].copy_from_slice(&q);
        }
        out
    }

    /// The command `quadruped-nav`'s expert gives: turn towards the goal, walk to it.
    pub fn goal_command(&self, s: &State) -> V3 {
        let g = self.goal_in_base(s);
        let d = (g[0] * g[0] + g[1] * g[1]).sqrt();
        let heading = atan2(g[1], g[0]);
        let max = &self.params.command_max();
        let wz = clip(2.0 * heading, -max[2], max[2]);
        let vx = clip(1.5 * d, 0.0, max[0]) * clip(1.0 - heading.abs(), 0.0, 1.0);
        [vx, 0.0, wz]
    }

    /// The goal relative to the base, in the base's heading frame (x forward, y left).
    #[inline(always)]
    pub fn goal_in_base(&self, s: &State) -> [f32; 2] {
        let r = quat_rot(&s.quat);
        let d = [s.goal[0] - s.pos[0], s.goal[1] - s.pos[1], 0.0];
        let b = mul_t(&r, &d);
        [b[0], b[1]]
    }

    /// Whether the base has tipped over or dropped too low.
    #[inline(always)]
    pub fn fallen(&self, s: &State) -> bool {
        quat_rot(&s.quat)[2][2] < self.params.min_up || s.pos[2] < self.params.min_height
    }

    #[inline(always)]
    fn step_one(&self, s: &mut State, action: &[f32]) -> StepResult {
        let p = &self.params;
        let nav = self.is_nav();
        let bounds = self.spec().actions;
        let mut a = [0.0; JOINTS];
        for (k, b) in bounds.iter().enumerate() {
            a[k] = clip(action[k], b.low, b.high);
        }
        let mut target = [0.0; JOINTS];
        if nav {
            let max = p.command_max();
            s.command = [a[0] * max[0], a[1] * max[1], a[2] * max[2]];
            target = self.gait(s, &s.command);
        } else {
            for j in 0..JOINTS {
                target[j] = DEFAULT_POSE[j % 3] + ACTION_SCALE * a[j];
            }
        }
        let h = p.dt / SUBSTEPS as f32;
        let was_down = s.contact;
        let mut torque_sq = 0.0;
        for _ in 0..SUBSTEPS {
            torque_sq = self.substep(s, &target, h);
        }
        let mut air_bonus = 0.0;
        for l in 0..4 {
            let down = s.contact & (1 << l) != 0;
            if down && was_down & (1 << l) == 0 {
                air_bonus += s.air[l] - p.air_threshold;
            }
            s.air[l] = if down { 0.0 } else { s.air[l] + p.dt };
        }
        let fallen = self.fallen(s);
        let result = if nav {
            let g = self.goal_in_base(s);
            let reached = g[0] * g[0] + g[1] * g[1] < p.goal_radius * p.goal_radius;
            let effort = a[0].abs() + a[1].abs() + a[2].abs();
            let reward = p.w_step + p.w_effort * effort + if reached { p.w_goal } else { 0.0 };
            StepResult { reward, terminated: reached || fallen, truncated: false, success: reached }
        } else {
            let r = quat_rot(&s.quat);
            let v = mul_t(&r, &s.vel);
            let w = s.omega;
            let c = s.command;
            let lin = ((v[0] - c[0]) * (v[0] - c[0]) + (v[1] - c[1]) * (v[1] - c[1])) / p.tracking_sigma;
            let ang = (w[2] - c[2]) * (w[2] - c[2]) / p.tracking_sigma;
            let mut rate = 0.0;
            for j in 0..JOINTS {
                rate += (a[j] - s.last_action[j]) * (a[j] - s.last_action[j]);
            }
            let moving = c[0] * c[0] + c[1] * c[1] > 0.01;
            let terms = p.w_lin_vel * (-lin).exp()
                + p.w_ang_vel * (-ang).exp()
                + p.w_lin_vel_z * v[2] * v[2]
                + p.w_ang_vel_xy * (w[0] * w[0] + w[1] * w[1])
                + p.w_orientation * (r[2][0] * r[2][0] + r[2][1] * r[2][1])
                + p.w_torques * torque_sq
                + p.w_action_rate * rate
                + if moving { p.w_air_time * air_bonus } else { 0.0 }
                + if fallen { p.w_termination } else { 0.0 };
            StepResult { reward: p.dt * terms, terminated: fallen, truncated: false, success: false }
        };
        s.last_action = a;
        self.advance(s);
        result
    }

    /// Moves to the next step: resamples the command and pushes the base when their draws say so.
    #[inline(always)]
    fn advance(&self, s: &mut State) {
        let p = &self.params;
        s.step += 1;
        let chance = |what, interval: f32| interval > 0.0 && step_unit(s.key, what, s.step, 7) < p.dt / interval;
        if !self.is_nav() && chance(DRAW_COMMAND, p.command_interval) {
            s.command = self.draw_command(s.key, s.step);
        }
        if chance(DRAW_PUSH, p.push_interval) {
            s.vel[0] += p.push_speed * step_draw(s.key, DRAW_PUSH, s.step, 0);
            s.vel[1] += p.push_speed * step_draw(s.key, DRAW_PUSH, s.step, 1);
        }
    }

    /// Uniform sensor noise of observation entry `k`, `level` wide on each side at `obs_noise` 1.
    #[inline(always)]
    fn noise(&self, s: &State, k: usize, level: f32) -> f32 {
        self.params.obs_noise * level * step_draw(s.key, DRAW_NOISE, s.step, k as u32)
    }

    /// What both variants observe first: base velocities and projected gravity (obs 0..9, with
    /// noise; privileged 0..9 clean), and the base height (privileged 9).
    #[inline(always)]
    fn observe_base(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        let r = quat_rot(&s.quat);
        let v = mul_t(&r, &s.vel);
        let g = [-r[2][0], -r[2][1], -r[2][2]];
        for k in 0..3 {
            obs[k] = v[k] + self.noise(s, k, 0.1);
            obs[3 + k] = s.omega[k] + self.noise(s, 3 + k, 0.2);
            obs[6 + k] = g[k] + self.noise(s, 6 + k, 0.05);
        }
        priv_obs[..3].copy_from_slice(&v);
        priv_obs[3..6].copy_from_slice(&s.omega);
        priv_obs[6..9].copy_from_slice(&g);
        priv_obs[9] = s.pos[2];
    }

    fn observe_walk(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        self.observe_base(s, obs, priv_obs);
        obs[9..12].copy_from_slice(&s.command);
        for j in 0..JOINTS {
            obs[12 + j] = s.q[j] - DEFAULT_POSE[j % 3] + self.noise(s, 12 + j, 0.01);
            obs[24 + j] = s.qd[j] + self.noise(s, 24 + j, 1.5);
            obs[36 + j] = s.last_action[j];
        }
        for l in 0..4 {
            priv_obs[10 + l] = ((s.contact >> l) & 1) as f32;
            priv_obs[14 + l] = s.force[l];
            priv_obs[18 + l] = s.air[l];
        }
        priv_obs[22..26].copy_from_slice(&[s.friction, s.added_mass, s.kp_scale, s.kd_scale]);
    }

    fn observe_nav(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        self.observe_base(s, obs, priv_obs);
        let goal = self.goal_in_base(s);
        obs[9..11].copy_from_slice(&goal);
        obs[11..14].copy_from_slice(&s.last_action[..3]);
        priv_obs[10] = (goal[0] * goal[0] + goal[1] * goal[1]).sqrt();
        for l in 0..4 {
            priv_obs[11 + l] = ((s.contact >> l) & 1) as f32;
        }
        priv_obs[15..18].copy_from_slice(&[s.friction, s.added_mass, s.kp_scale]);
    }

    /// World positions of a leg's hip origin, knee and foot centre.
    pub fn leg_points(s: &State, l: usize) -> [V3; 3] {
        let r = quat_rot(&s.quat);
        let j0 = 3 * l;
        let (foot, _) = leg(s.q[j0], s.q[j0 + 1], s.q[j0 + 2], LEG_SIDE[l]);
        let (s0, c0) = sincos(s.q[j0]);
        let (s1, c1) = sincos(s.q[j0 + 1]);
        let (b, a, c) = (LEG_SIDE[l] * HIP_OFFSET, -THIGH * s1, -THIGH * c1);
        let knee = [a, b * c0 - c * s0, b * s0 + c * c0];
        let world = |v: &V3| add(&s.pos, &mul(&r, &add(&hip(l), v)));
        [world(&[0.0; 3]), world(&knee), world(&foot)]
    }
}

impl Env for Quadruped {
    type State = State;
    type Params = Params;

    fn spec(&self) -> &'static EnvSpec {
        if self.is_nav() {
            &SPEC_NAV
        } else {
            &SPEC
        }
    }
    fn params(&self) -> Params {
        self.params
    }
    fn params_mut(&mut self) -> &mut Params {
        &mut self.params
    }
    fn wgsl(&self) -> &'static str {
        include_str!("../../shaders/envs/quadruped.wgsl")
    }
    fn wgsl_consts(&self, out: &mut Preamble) {
        declare_consts(out);
        out.constant("NAV", &self.is_nav());
    }

    fn reset(&self, d: &mut Draws) -> State {
        let p = &self.params;
        let key = d.u32();
        let yaw = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
        let (sy, cy) = sincos(0.5 * yaw);
        let mut q = [0.0; JOINTS];
        for (j, x) in q.iter_mut().enumerate() {
            *x = DEFAULT_POSE[j % 3] + d.uniform(-0.05, 0.05);
        }
        let vel = [d.uniform(-0.2, 0.2), d.uniform(-0.2, 0.2), 0.0];
        let friction = d.uniform(p.friction_min, p.friction_max);
        let added_mass = d.uniform(p.added_mass_min, p.added_mass_max);
        let kp_scale = d.uniform(1.0 - p.gain_jitter, 1.0 + p.gain_jitter);
        let kd_scale = d.uniform(1.0 - p.gain_jitter, 1.0 + p.gain_jitter);
        let dist = d.uniform(p.goal_min, p.goal_max);
        let (sg, cg) = sincos(d.uniform(-std::f32::consts::PI, std::f32::consts::PI));
        let command = if self.is_nav() { [0.0; 3] } else { self.draw_command(key, 0) };
        State {
            pos: [0.0, 0.0, 0.29],
            quat: [cy, 0.0, 0.0, sy],
            vel,
            omega: [0.0; 3],
            q,
            qd: [0.0; JOINTS],
            last_action: [0.0; JOINTS],
            anchor: [0.0; 8],
            force: [0.0; 4],
            air: [0.0; 4],
            command,
            goal: [dist * cg, dist * sg],
            friction,
            added_mass,
            kp_scale,
            kd_scale,
            contact: 0,
            key,
            step: 0,
            pad0: 0,
        }
    }

    fn observe(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        if self.is_nav() {
            self.observe_nav(s, obs, priv_obs)
        } else {
            self.observe_walk(s, obs, priv_obs)
        }
    }

    #[inline(always)]
    fn step_block(&self, block: Block<'_>) {
        step_lanes(self, block, |s, a, obs, priv_obs| {
            let r = self.step_one(s, a);
            self.observe(s, obs, priv_obs);
            r
        });
    }

    /// `quadruped`: the trot gait tracking the command, as joint target offsets. `quadruped-nav`:
    /// the go-to-goal command.
    fn expert(&self, s: &State, noise: f32, d: &mut Draws, action: &mut [f32]) {
        let p = &self.params;
        if self.is_nav() {
            let c = self.goal_command(s);
            for k in 0..3 {
                action[k] = c[k] / p.command_max()[k] + noise * d.normal();
            }
        } else {
            let t = self.gait(s, &s.command);
            for j in 0..JOINTS {
                action[j] = (t[j] - DEFAULT_POSE[j % 3]) / ACTION_SCALE + noise * d.normal();
            }
        }
    }

    /// The ground, the base, the legs (thigh and calf as capsules, round feet) and, for
    /// `quadruped-nav`, the goal.
    fn scene(&self, s: &State, out: &mut Vec<Primitive>) {
        let [w, x, y, z] = s.quat;
        let c = [s.pos[0], s.pos[1], 0.0];
        out.push(Primitive {
            shape: wgrl_engine::Shape::Plane { half: [3.0, 3.0] },
            pos: c,
            rot: wgrl_engine::scene::IDENTITY,
            color: colors::FLOOR,
        });
        out.push(Primitive::cuboid(s.pos, [x, y, z, w], [0.19, 0.06, 0.05], colors::ROBOT));
        for l in 0..4 {
            let [h, k, f] = Self::leg_points(s, l);
            out.push(Primitive::segment(h, k, 0.022, colors::ROBOT));
            out.push(Primitive::segment(k, f, 0.015, colors::FIXTURE));
            out.push(Primitive::sphere(f, FOOT_RADIUS, colors::FIXTURE));
        }
        if self.is_nav() {
            out.push(Primitive::cylinder(
                [s.goal[0], s.goal[1], 0.005],
                wgrl_engine::scene::IDENTITY,
                self.params.goal_radius,
                0.005,
                colors::GOAL,
            ));
        }
    }

    /// Joint angles within their limits, joint rates within the motors', a unit orientation.
    fn invariant(&self, s: &State) -> Result<(), String> {
        for j in 0..JOINTS {
            let (lo, hi) = (JOINT_LOW[j % 3], JOINT_HIGH[j % 3]);
            if !(lo - 1e-5..=hi + 1e-5).contains(&s.q[j]) {
                return Err(format!("joint {j} at {} outside [{lo}, {hi}]", s.q[j]));
            }
            if !(-JOINT_SPEED_MAX - 1e-3..=JOINT_SPEED_MAX + 1e-3).contains(&s.qd[j]) {
                return Err(format!("joint {j} turning at {} rad/s", s.qd[j]));
            }
        }
        let n: f32 = s.quat.iter().map(|x| x * x).sum();
        if !(1.0 - 1e-3..=1.0 + 1e-3).contains(&n) {
            return Err(format!("orientation quaternion of squared norm {n}"));
        }
        Ok(())
    }

    fn camera(&self, s: &State, view: View) -> Option<Camera> {
        match view {
            View::Third => {
                let eye = add(&s.pos, &[-0.9, -0.9, 0.5]);
                Some(Camera::looking(eye, sub(&s.pos, &scale(&[0.0, 0.0, 1.0], 0.1))))
            }
            View::Wrist => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vec3::dot;

    #[test]
    fn inverse_kinematics_inverts_forward_kinematics() {
        for (i, base) in [[0.1, 0.7, -1.5], [-0.2, 1.1, -2.0], [0.0, 0.9, -1.8], [0.3, 0.4, -1.2]].iter().enumerate() {
            for side in [1.0, -1.0] {
                let (p, _) = leg(base[0], base[1], base[2], side);
                let q = leg_ik(&p, side);
                let (back, _) = leg(q[0], q[1], q[2], side);
                let err = sub(&back, &p).iter().map(|x| x.abs()).fold(0.0, f32::max);
                assert!(err < 1e-4, "case {i} side {side}: {q:?} -> {back:?} vs {p:?}");
            }
        }
    }

    #[test]
    fn the_jacobian_is_the_derivative_of_the_foot_position() {
        let q = [0.2, 0.8, -1.6];
        for side in [1.0, -1.0] {
            let (_, j) = leg(q[0], q[1], q[2], side);
            for c in 0..3 {
                let e = 1e-3;
                let (mut a, mut b) = (q, q);
                a[c] += e;
                b[c] -= e;
                let (pa, _) = leg(a[0], a[1], a[2], side);
                let (pb, _) = leg(b[0], b[1], b[2], side);
                for r in 0..3 {
                    let num = (pa[r] - pb[r]) / (2.0 * e);
                    assert!((num - j[r][c]).abs() < 1e-3, "side {side} d{r}/dq{c}: {num} vs {}", j[r][c]);
                }
            }
        }
    }

    #[test]
    fn the_rotation_of_a_quaternion_is_orthonormal() {
        let n = (0.9f32 * 0.9 + 0.1 * 0.1 + 0.3 * 0.3 + 0.2 * 0.2).sqrt();
        let r = quat_rot(&[0.9 / n, 0.1 / n, -0.3 / n, 0.2 / n]);
        for a in 0..3 {
            for b in 0..3 {
                let d = dot(&[r[0][a], r[1][a], r[2][a]], &[r[0][b], r[1][b], r[2][b]]);
                assert!((d - if a == b { 1.0 } else { 0.0 }).abs() < 1e-6);
            }
        }
    }
}
