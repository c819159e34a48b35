//! The arm model shared by the manipulation envs: an end-effector-level parallel gripper, as in
//! most learning benchmarks (no joints: the tool-centre point is commanded directly).
//!
//! - Pose: tool-centre point (TCP, between the fingertips) and orientation `Rz(yaw) Ry(pitch)`.
//!   At yaw = pitch = 0 the fingers point down (-z) and close along world x.
//! - Command per control step, each in [-1, 1]: TCP velocity (× `V_MAX`), yaw and pitch rates
//!   (× `ROT_RATE`), gripper (> 0 closes, otherwise opens). Velocity follows the command under
//!   an acceleration limit; the TCP stays in the workspace box; rotations stay in their ranges.
//! - The fingers close at `WIDTH_RATE` and stop on a grasped object. A box object is grasped when
//!   the closing fingers reach its width while it sits between them, centred along the closing
//!   axis within `CENTRE_TOL` and with one of its axes within 14° of the closing axis
//!   (`SQUARE_COS`); it is then held with its pose relative to the TCP (the fingers square it). A badly centred or skewed
//!   object is not grasped: the fingers close on nothing.
//!
//! `shaders/common/arm.wgsl` is the same model, function for function.

use crate::vec3::{add, mul_t, mul_tm, norm, scale, sub, M3, V3};
use wgrl_engine::math::{clip, sincos};
use wgrl_engine::EnvSpec;

wgrl_engine::wgsl_consts! {
    pub fn declare_consts("ARM_") {
        /// Top TCP speed per axis (m/s) at a command of 1.
        pub const V_MAX: f32 = 0.25;
        /// Acceleration limit per axis (m/s²).
        pub const ACC_MAX: f32 = 4.0;
        /// Top yaw and pitch rate (rad/s) at a command of 1.
        pub const ROT_RATE: f32 = 1.5;
        pub const WIDTH_OPEN: f32 = 0.085;
        /// Finger speed (m/s, the sum of both fingers).
        pub const WIDTH_RATE: f32 = 0.25;
        /// The TCP's reachable box (m): x, y, z lower and upper bounds.
        pub const WORKSPACE_LO: V3 = [-0.35, -0.35, 0.005];
        pub const WORKSPACE_HI: V3 = [0.35, 0.35, 0.40];
        pub const YAW_LIMIT: f32 = 1.6;
        pub const PITCH_LO: f32 = 0.0;
        pub const PITCH_HI: f32 = 1.2;
        /// Largest offset along the closing axis that the fingers centre (m).
        pub const CENTRE_TOL: f32 = 0.008;
        /// cos 14°: the largest skew between the closing axis and the object's nearest axis that the
        /// fingers square up.
        pub const SQUARE_COS: f32 = 0.970;
        /// The fingers' reach along their own axes from the TCP (m): sideways, and up the fingers.
        pub const FINGER_HALF_WIDTH: f32 = 0.012;
        pub const FINGER_LENGTH: f32 = 0.04;
    }
}

wgrl_engine::wgsl_struct! {
/// The arm's state: a plain value inside each manipulation env's state.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Arm {
    pub pos: V3,
    pub yaw: f32,
    pub pitch: f32,
    pub vel: V3,
    pub width: f32,
    /// 1 while an object is held.
    pub held: u32,
}
}

/// One control step's command, already scaled from the normalized action.
#[derive(Clone, Copy, Debug, Default)]
pub struct Command {
    pub vel: V3,
    pub yaw_rate: f32,
    pub pitch_rate: f32,
    pub close: bool,
}

impl Command {
    /// From normalized actions in [-1, 1] (clipped here): translation, pitch rate (if the task
    /// has that axis), yaw rate, gripper.
    pub fn from_action(t: &[f32], pitch: f32, yaw: f32, grip: f32) -> Self {
        Self {
            vel: [clip(t[0], -1.0, 1.0) * V_MAX, clip(t[1], -1.0, 1.0) * V_MAX, clip(t[2], -1.0, 1.0) * V_MAX],
            yaw_rate: clip(yaw, -1.0, 1.0) * ROT_RATE,
            pitch_rate: clip(pitch, -1.0, 1.0) * ROT_RATE,
            close: grip > 0.0,
        }
    }

    /// From the five normalized actions of an arm without a pitch axis: translation, yaw rate,
    /// gripper.
    pub fn from_yaw_arm_action(a: &[f32]) -> Self {
        Self::from_action(&a[0..3], 0.0, a[3], a[4])
    }
}

impl Arm {
    /// An open gripper at rest.
    pub fn at(pos: V3, yaw: f32, pitch: f32) -> Self {
        Self { pos, yaw, pitch, vel: [0.0; 3], width: WIDTH_OPEN, held: 0 }
    }

    pub fn rot(&self) -> M3 {
        rot(self.yaw, self.pitch)
    }

    /// What every arm state keeps: the TCP inside the workspace, yaw, pitch and finger width in
    /// their ranges, and its speed within the acceleration-limited command: at most V_MAX per
    /// axis while it holds nothing, and at most the command's largest speed, √3·V_MAX, while a
    /// held object's contacts set it from the displacement (sliding along a tilted wall turns
    /// motion from one axis into another, and a contact only ever takes motion away)
    /// ([`Env::invariant`](wgrl_engine::Env::invariant) of every arm env).
    pub fn invariant(&self) -> Result<(), String> {
        const EPS: f32 = 1e-5;
        for k in 0..3 {
            if !(WORKSPACE_LO[k] - EPS..=WORKSPACE_HI[k] + EPS).contains(&self.pos[k]) {
                return Err(format!("TCP axis {k} at {} outside the workspace", self.pos[k]));
            }
            if self.held == 0 && !(-V_MAX - EPS..=V_MAX + EPS).contains(&self.vel[k]) {
                return Err(format!("TCP speed {} on axis {k} above {V_MAX}", self.vel[k]));
            }
        }
        let speed = norm(&self.vel);
        if speed.is_nan() || speed > 3f32.sqrt() * V_MAX + EPS {
            return Err(format!("TCP speed {speed} above the command's largest, √3·{V_MAX}"));
        }
        if !((-YAW_LIMIT - EPS..=YAW_LIMIT + EPS).contains(&self.yaw)
            && (PITCH_LO - EPS..=PITCH_HI + EPS).contains(&self.pitch))
        {
            return Err(format!("TCP yaw {} or pitch {} out of range", self.yaw, self.pitch));
        }
        if !(-EPS..=WIDTH_OPEN + EPS).contains(&self.width) || self.held > 1 {
            return Err(format!("finger width {} or held flag {} out of range", self.width, self.held));
        }
        Ok(())
    }

    /// A top-down arm's observation: TCP position, yaw, TCP velocity, finger width, held.
    #[inline(always)]
    pub fn observation(&self) -> [f32; 9] {
        let (p, v) = (self.pos, self.vel);
        [p[0], p[1], p[2], self.yaw, v[0], v[1], v[2], self.width, self.held as f32]
    }

    /// The pose this arm moves to in one substep of `h` seconds, before contacts: velocity
    /// toward the command under the acceleration limit, then the workspace and rotation ranges
    /// (a clamped axis stops).
    #[inline(always)]
    pub fn drive(&self, cmd: &Command, h: f32) -> Arm {
        let mut a = *self;
        for k in 0..3 {
            let v = self.vel[k] + clip(cmd.vel[k] - self.vel[k], -ACC_MAX * h, ACC_MAX * h);
            let p = self.pos[k] + v * h;
            a.pos[k] = clip(p, WORKSPACE_LO[k], WORKSPACE_HI[k]);
            a.vel[k] = if a.pos[k] == p { v } else { 0.0 };
        }
        a.yaw = clip(self.yaw + cmd.yaw_rate * h, -YAW_LIMIT, YAW_LIMIT);
        a.pitch = clip(self.pitch + cmd.pitch_rate * h, PITCH_LO, PITCH_HI);
        a
    }

    /// Finger width after `h` seconds toward open or closed, stopping at `stop` when closing
    /// on a held object.
    #[inline(always)]
    pub fn fingers(&self, close: bool, stop: f32, h: f32) -> f32 {
        if close {
            (self.width - WIDTH_RATE * h).max(stop)
        } else {
            (self.width + WIDTH_RATE * h).min(WIDTH_OPEN)
        }
    }
}

/// Where a box object sits between the fingers, and whether closing fingers grasp it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Grip {
    /// The object's centre in the gripper frame.
    pub local: V3,
    /// The object's extent along the closing axis (its full width there): where closing
    /// fingers first touch it.
    pub width: f32,
    /// Its width across the fingers once squared up (what a grasp holds).
    pub held_width: f32,
    /// Between the fingers, centred and square enough to be grasped.
    pub graspable: bool,
}

/// The object (centre `pos`, rotation `r`, half extents `half`) seen from the gripper.
#[inline(always)]
pub fn grip(arm_rot: &M3, tcp: &V3, pos: &V3, r: &M3, half: &V3) -> Grip {
    let local = mul_t(arm_rot, &sub(pos, tcp));
    let rel = mul_tm(arm_rot, r);
    let extent = rel[0][0].abs() * half[0] + rel[0][1].abs() * half[1] + rel[0][2].abs() * half[2];
    // The object's axis nearest the closing axis.
    let (c0, c1, c2) = (rel[0][0].abs(), rel[0][1].abs(), rel[0][2].abs());
    let (cos_skew, across) = if c0 >= c1 && c0 >= c2 {
        (c0, half[0])
    } else if c1 >= c2 {
        (c1, half[1])
    } else {
        (c2, half[2])
    };
    let square = cos_skew >= SQUARE_COS;
    let between = local[0].abs() <= CENTRE_TOL
        && local[1].abs() <= FINGER_HALF_WIDTH + extent_along(&rel, half, 1)
        && local[2] >= -extent_along(&rel, half, 2)
        && local[2] <= FINGER_LENGTH;
    Grip { local, width: 2.0 * extent, held_width: 2.0 * across, graspable: square && between }
}

/// Half extent along gripper axis `k` of a box with rotation `rel` in the gripper frame.
#[inline(always)]
fn extent_along(rel: &M3, half: &V3, k: usize) -> f32 {
    rel[k][0].abs() * half[0] + rel[k][1].abs() * half[1] + rel[k][2].abs() * half[2]
}

/// `Rz(yaw) Ry(pitch)`.
#[inline(always)]
pub fn rot(yaw: f32, pitch: f32) -> M3 {
    let (sy, cy) = sincos(yaw);
    let (sp, cp) = sincos(pitch);
    [[cy * cp, -sy, cy * sp], [sy * cp, cy, sy * sp], [-sp, 0.0, cp]]
}

/// Half extents along the frame's axes of a cube of half size `h` with rotation `rel` in it.
#[inline(always)]
pub fn cube_extents(rel: &M3, h: f32) -> V3 {
    let row = |r: usize| (rel[r][0].abs() + rel[r][1].abs() + rel[r][2].abs()) * h;
    [row(0), row(1), row(2)]
}

/// The angle of the rotation `rel` (the SO(3) distance ‖log rel‖), from the chord
/// ‖rel − I‖ = 2√2 sin(θ/2): unlike the trace formula it stays accurate for small angles.
#[inline(always)]
pub fn angle(rel: &M3) -> f32 {
    let d = |i: usize| (rel[i][i] - 1.0) * (rel[i][i] - 1.0);
    let off = rel[0][1] * rel[0][1] + rel[0][2] * rel[0][2] + rel[1][0] * rel[1][0];
    let off = off + rel[1][2] * rel[1][2] + rel[2][0] * rel[2][0] + rel[2][1] * rel[2][1];
    chord_angle(d(0) + d(1) + d(2) + off)
}

/// The angle between a cube's orientation and a frame, up to the cube's symmetry: the angle of
/// `rel` with its rows matched to their largest entries (for errors under 45°).
#[inline(always)]
pub fn cube_angle(rel: &M3) -> f32 {
    let row = |r: usize| {
        let (a, b, c) = (rel[r][0].abs(), rel[r][1].abs(), rel[r][2].abs());
        // (largest, sum of squares of the other two)
        if a >= b && a >= c {
            (a, b * b + c * c)
        } else if b >= c {
            (b, a * a + c * c)
        } else {
            (c, a * a + b * b)
        }
    };
    let (r0, r1, r2) = (row(0), row(1), row(2));
    let d = (r0.0 - 1.0) * (r0.0 - 1.0) + (r1.0 - 1.0) * (r1.0 - 1.0) + (r2.0 - 1.0) * (r2.0 - 1.0);
    chord_angle(d + r0.1 + r1.1 + r2.1)
}

/// θ from the squared chord ‖R − I‖² = 8 sin²(θ/2).
#[inline(always)]
fn chord_angle(sq: f32) -> f32 {
    2.0 * wgrl_engine::math::asin(sq.sqrt() * (0.25 * std::f32::consts::SQRT_2))
}

/// `a` shifted by a multiple of 90° to lie within 45° of `near` (a cube's yaw symmetry).
#[inline(always)]
pub fn nearest_quarter(a: f32, near: f32) -> f32 {
    let q = std::f32::consts::FRAC_PI_2;
    a - q * wgrl_engine::math::floor((a - near) / q + 0.5)
}

/// `a` shifted by a multiple of 180° to lie within 90° of `near` (a parallel gripper's symmetry).
#[inline(always)]
pub fn nearest_half(a: f32, near: f32) -> f32 {
    let h = std::f32::consts::PI;
    a - h * wgrl_engine::math::floor((a - near) / h + 0.5)
}

/// [CopRL]'s dense reward toward a sub-goal pose (its Eqs. 8–10):
/// r_p + r_p·r_o with r_p = exp(−d_p/σ_pos), r_o = exp(−d_θ/σ_rot), d_p the distance between the
/// positions and d_θ = ‖log(R* Rᵀ)‖ the angle between the orientations.
#[inline(always)]
pub fn pose_reward(pos: &V3, r: &M3, goal: &V3, goal_rot: &M3, sigma_pos: f32, sigma_rot: f32) -> f32 {
    let r_p = (-norm(&sub(pos, goal)) / sigma_pos).exp();
    r_p + r_p * (-angle(&mul_tm(goal_rot, r)) / sigma_rot).exp()
}

/// The scripted experts' way of moving: the TCP straight at `goal` (the velocity command scaled
/// as a whole, not clipped per axis, so the path stays straight) and yaw and pitch toward
/// theirs, all at 5/s; the gripper closed or open. Written into `out` with Gaussian action
/// noise: translation, pitch rate (only if `with_pitch`), yaw rate, gripper.
#[allow(clippy::too_many_arguments)]
pub fn steer(
    arm: &Arm,
    goal: &V3,
    yaw: f32,
    pitch: f32,
    close: bool,
    with_pitch: bool,
    noise: f32,
    d: &mut wgrl_engine::rng::Draws,
    out: &mut [f32],
) {
    let v = scale(&sub(goal, &arm.pos), 5.0 / V_MAX);
    let fast = v[0].abs().max(v[1].abs()).max(v[2].abs()).max(1.0);
    for k in 0..3 {
        out[k] = v[k] / fast + noise * d.normal();
    }
    let rate = |to: f32, from: f32| clip((to - from) * (5.0 / ROT_RATE), -1.0, 1.0);
    let mut k = 3;
    if with_pitch {
        out[k] = rate(pitch, arm.pitch) + noise * d.normal();
        k += 1;
    }
    out[k] = rate(yaw, arm.yaw) + noise * d.normal();
    out[k + 1] = if close { 1.0 } else { -1.0 } + noise * d.normal();
}

/// How far a scripted expert holds back from its next move (0: not at all, 1: wholly) when its
/// misalignment is `miss` tolerances: none within half a tolerance, wholly from 1.5, linear
/// between. A switch at one tolerance instead makes the average of noisy demonstrations, which
/// is what a regression learner fits, stop short of it (docs/envs.md).
#[inline(always)]
pub fn held_back(miss: f32) -> f32 {
    clip(miss - 0.5, 0.0, 1.0)
}

/// An object's invariant in the arm envs: its centre on or above the table and over it.
pub fn object_invariant(what: &str, c: &V3) -> Result<(), String> {
    if !((0.0..).contains(&c[2]) && (-0.4..=0.4).contains(&c[0]) && (-0.4..=0.4).contains(&c[1])) {
        return Err(format!("{what} at {c:?}: below the table or off it"));
    }
    Ok(())
}

/// The scripted experts' grasp: over `site` with the fingers at `yaw` until lined up, then down
/// to it, then close; open again if the fingers closed past an object `narrow` wide (a failed
/// grasp). Tighter to start closing than to go on closing, so jitter does not restart it.
/// Returns the TCP goal and whether to close.
#[inline(always)]
pub fn approach(arm: &Arm, site: &V3, yaw: f32, narrow: f32) -> (V3, bool) {
    let (dx, dy) = (site[0] - arm.pos[0], site[1] - arm.pos[1]);
    let closing = arm.width < WIDTH_OPEN - 0.001 && arm.width >= narrow;
    let (tol, yaw_tol, height) = if closing { (0.007, 0.15, 0.01) } else { (0.004, 0.08, 0.005) };
    let miss = ((dx * dx + dy * dy).sqrt() / tol).max((yaw - arm.yaw).abs() / yaw_tol);
    let low = (arm.pos[2] - site[2]).abs() < height;
    let mut goal = *site;
    goal[2] += 0.04 * held_back(miss);
    (goal, miss < 1.0 && low && arm.width >= narrow)
}

/// The gripper as primitives: two fingers at the current width and the palm above them.
pub fn scene(arm: &Arm, color: [f32; 4], out: &mut Vec<wgrl_engine::Primitive>) {
    use wgrl_engine::{scene, Primitive};
    let r = arm.rot();
    let q = scene::yaw_pitch(arm.yaw, arm.pitch);
    let (x, z) = ([r[0][0], r[1][0], r[2][0]], [r[0][2], r[1][2], r[2][2]]);
    let finger = [0.004, FINGER_HALF_WIDTH, 0.5 * FINGER_LENGTH];
    for side in [-1.0, 1.0] {
        let c = add(&add(&arm.pos, &scale(&x, side * (0.5 * arm.width + finger[0]))), &scale(&z, finger[2]));
        out.push(Primitive::cuboid(c, q, finger, color));
    }
    let palm = [0.5 * WIDTH_OPEN + 2.0 * finger[0], FINGER_HALF_WIDTH + 0.004, 0.01];
    out.push(Primitive::cuboid(add(&arm.pos, &scale(&z, FINGER_LENGTH + palm[2])), q, palm, color));
}

/// A camera on the wrist, beside the palm, looking down past the fingers (the paper's wrist
/// camera).
pub fn wrist_camera(arm: &Arm) -> wgrl_engine::Camera {
    let r = arm.rot();
    let (y, z) = ([r[0][1], r[1][1], r[2][1]], [r[0][2], r[1][2], r[2][2]]);
    let eye = sub(&add(&arm.pos, &scale(&z, FINGER_LENGTH + 0.02)), &scale(&y, 0.06));
    let target = sub(&arm.pos, &scale(&z, 0.1));
    wgrl_engine::Camera { eye, target, up: y, fov_y: 75f32.to_radians() }
}

/// [CopRL]'s stage-based dense reward (its Eqs. 8–10), for one episode: the
/// episode is split into runs of equal stage index (the privileged observation `stage`); each
/// run's sub-goal is the end-effector pose where the run ends (the observation after its last
/// step), except for the stage a failed episode (`succeeded` false) ends in: that run never
/// reached its sub-goal, so the env's own (the privileged `<prefix>subgoal_x`, `_y`, `_z`,
/// `_yaw` and, where present, `_pitch` of its terminal observation) is taken instead of the
/// failure pose. The reward of step t is r = r_p + r_p·r_o with r_p = exp(−d_p/σ), r_o = exp(−d_θ/σ),
/// d_p the distance from the end-effector position after the step to the sub-goal's and d_θ
/// = ‖log(R* Rᵀ)‖ the angle between their orientations. The end effector is read from the
/// observations `<prefix>tcp_x`, `_y`, `_z`, `_yaw` and, where present, `_pitch` (prefix `""`,
/// or `a_` / `b_` for one handover arm).
///
/// `obs` and `priv_obs` hold `steps + 1` rows: the observation before every step, then the
/// terminal one.
pub fn dense_stage_rewards(
    spec: &EnvSpec,
    obs: &[f32],
    priv_obs: &[f32],
    sigma: f32,
    prefix: &str,
    succeeded: bool,
) -> Result<Vec<f32>, String> {
    let e = Staged::new(spec, obs, priv_obs, sigma, prefix, succeeded)?;
    Ok((0..e.goals.len()).map(|t| e.reward(t + 1, &e.goals[t])).collect())
}

/// The stage reward as potential-based shaping ([Shaping]): step t gets γ·Φ(s_{t+1}) − Φ(s_t),
/// with Φ(s_{t+1}) = 0 after a terminating step, where Φ(s) = 2·stage + r_p + r_p·r_o toward
/// the sub-goal of s's stage ([`dense_stage_rewards`]' sub-goals; after the last step, the env's
/// own sub-goal). Added to the sparse reward it leaves the task's optimal policies as they were,
/// where the dense reward of [`dense_stage_rewards`], positive at every step, pays a policy to
/// linger near a sub-goal rather than finish. 2 is the most r_p + r_p·r_o can be, so Φ does
/// not drop when a stage is reached.
#[allow(clippy::too_many_arguments)]
pub fn shaped_stage_rewards(
    spec: &EnvSpec,
    obs: &[f32],
    priv_obs: &[f32],
    sigma: f32,
    prefix: &str,
    succeeded: bool,
    terminated: bool,
    gamma: f32,
) -> Result<Vec<f32>, String> {
    let e = Staged::new(spec, obs, priv_obs, sigma, prefix, succeeded)?;
    let n = e.goals.len();
    let last = e.env_goal()?;
    let phi = |t: usize| 2.0 * e.stages[t] + e.reward(t, if t < n { &e.goals[t] } else { &last });
    Ok((0..n).map(|t| if t + 1 == n && terminated { 0.0 } else { gamma * phi(t + 1) } - phi(t)).collect())
}

/// An episode's end-effector poses, stages and each step's sub-goal, for the stage rewards.
struct Staged<'a> {
    spec: &'a EnvSpec,
    priv_obs: &'a [f32],
    prefix: &'a str,
    sigma: f32,
    /// The end effector before every step and after the last (`steps + 1`).
    poses: Vec<(V3, M3)>,
    stages: Vec<f32>,
    /// Each step's sub-goal: where its run of equal stage ends, or the env's own for the run a
    /// failed episode ends in.
    goals: Vec<(V3, M3)>,
}

impl<'a> Staged<'a> {
    fn new(
        spec: &'a EnvSpec,
        obs: &[f32],
        priv_obs: &'a [f32],
        sigma: f32,
        prefix: &'a str,
        succeeded: bool,
    ) -> Result<Self, String> {
        let find = |names: &[&str], name: &str| names.iter().position(|n| *n == name);
        let need = |name: String| {
            find(spec.obs, &name)
                .ok_or_else(|| format!("{} has no observation '{name}' (an end-effector pose)", spec.name))
        };
        let [x, y, z, yaw] = ["x", "y", "z", "yaw"].map(|k| need(format!("{prefix}tcp_{k}")));
        let (x, y, z, yaw) = (x?, y?, z?, yaw?);
        let pitch = find(spec.obs, &format!("{prefix}tcp_pitch"));
        let stage = find(spec.priv_obs, "stage")
            .ok_or_else(|| format!("{} has no privileged observation 'stage' to split episodes by", spec.name))?;
        if sigma.is_nan() || sigma <= 0.0 {
            return Err(format!("sigma must be positive, not {sigma}"));
        }
        let (od, pd) = (spec.obs_dim(), spec.priv_dim());
        let n = (obs.len() / od).checked_sub(1).ok_or("an episode has at least its terminal observation")?;
        if priv_obs.len() != (n + 1) * pd {
            return Err(format!("{} observations but {} privileged ones", n + 1, priv_obs.len() / pd));
        }
        let poses = (0..=n)
            .map(|t| {
                let o = &obs[t * od..(t + 1) * od];
                ([o[x], o[y], o[z]], rot(o[yaw], pitch.map_or(0.0, |k| o[k])))
            })
            .collect();
        let stages: Vec<f32> = (0..=n).map(|t| priv_obs[t * pd + stage]).collect();
        let mut e = Staged { spec, priv_obs, prefix, sigma, poses, stages, goals: Vec::with_capacity(n) };
        let mut start = 0;
        while start < n {
            let end = (start..n).find(|&t| e.stages[t] != e.stages[start]).unwrap_or(n);
            let goal = if end == n && !succeeded { e.env_goal()? } else { e.poses[end] };
            e.goals.extend(std::iter::repeat_n(goal, end - start));
            start = end;
        }
        Ok(e)
    }

    /// r_p + r_p·r_o of the pose at observation t toward `goal`.
    fn reward(&self, t: usize, (goal, goal_rot): &(V3, M3)) -> f32 {
        let (p, r) = &self.poses[t];
        pose_reward(p, r, goal, goal_rot, self.sigma, self.sigma)
    }

    /// The env's sub-goal in the terminal observation (`<prefix>subgoal_*`). Where it has no
    /// orientation (belt's is a position), the end effector's own at the end stands in: any
    /// orientation there meets the sub-goal.
    fn env_goal(&self) -> Result<(V3, M3), String> {
        let spec = self.spec;
        let find = |name: &str| spec.priv_obs.iter().position(|n| *n == name);
        let need = |k: &str| {
            let name = format!("{}subgoal_{k}", self.prefix);
            find(&name)
                .ok_or_else(|| format!("{} has no privileged observation '{name}' (a stage's sub-goal)", spec.name))
        };
        let [gx, gy, gz] = ["x", "y", "z"].map(need);
        let pd = spec.priv_dim();
        let p = &self.priv_obs[self.priv_obs.len() - pd..];
        let gpitch = find(&format!("{}subgoal_pitch", self.prefix)).map_or(0.0, |k| p[k]);
        let orientation = match find(&format!("{}subgoal_yaw", self.prefix)) {
            Some(k) => rot(p[k], gpitch),
            None => self.poses[self.poses.len() - 1].1,
        };
        Ok(([p[gx?], p[gy?], p[gz?]], orientation))
    }
}

/// How an episode's stage reward is annotated (`dataset annotate --dense-stage`, rounds'
/// `dense_stage`): σ, one arm (`a_`, `b_`) or every arm averaged, and the paper's form or, with
/// the learner's γ, potential-based shaping.
pub struct StageReward<'a> {
    pub sigma: f32,
    pub arm: Option<&'a str>,
    pub shaping_gamma: Option<f32>,
}

impl StageReward<'_> {
    /// The per-step rewards of one episode (`steps + 1` rows of `obs` and `priv_obs`).
    pub fn of(
        &self,
        spec: &EnvSpec,
        obs: &[f32],
        priv_obs: &[f32],
        succeeded: bool,
        terminated: bool,
    ) -> Result<Vec<f32>, String> {
        let one = |arm: &str| match self.shaping_gamma {
            Some(g) => shaped_stage_rewards(spec, obs, priv_obs, self.sigma, arm, succeeded, terminated, g),
            None => dense_stage_rewards(spec, obs, priv_obs, self.sigma, arm, succeeded),
        };
        match self.arm {
            Some(arm) => one(arm),
            None => mean_over_arms(spec, one),
        }
    }
}

/// A per-step reward of every end effector the env has (`arm_reward(prefix)`), averaged over
/// them: its one arm's (`tcp_*`), or the mean of handover's two (`a_`, `b_`), each toward its
/// own sub-goals, as the handover env's own dense reward averages its arms.
pub fn mean_over_arms(
    spec: &EnvSpec,
    arm_reward: impl Fn(&str) -> Result<Vec<f32>, String>,
) -> Result<Vec<f32>, String> {
    let has = |prefix: &str| spec.obs.iter().any(|n| *n == format!("{prefix}tcp_x"));
    let arms: Vec<&str> = match has("") {
        true => vec![""],
        false => ["a_", "b_"].into_iter().filter(|p| has(p)).collect(),
    };
    let Some((first, others)) = arms.split_first() else {
        return Err(format!("{} has no end effector (an observation 'tcp_x', 'a_tcp_x' or 'b_tcp_x')", spec.name));
    };
    let mut sum = arm_reward(first)?;
    for prefix in others {
        sum.iter_mut().zip(arm_reward(prefix)?).for_each(|(s, x)| *s += x);
    }
    let k = arms.len() as f32;
    Ok(sum.into_iter().map(|s| s / k).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vec3::mul;

    #[test]
    fn rotation_columns_are_the_gripper_axes() {
        let r = rot(0.3, 0.5);
        // Orthonormal, and the fingers (-z column) point down at pitch 0.
        let rtr = mul_tm(&r, &r);
        for (i, row) in rtr.iter().enumerate() {
            for (j, x) in row.iter().enumerate() {
                assert!((x - if i == j { 1.0 } else { 0.0 }).abs() < 1e-6);
            }
        }
        assert_eq!(mul(&rot(0.0, 0.0), &[0.0, 0.0, -1.0]), [0.0, 0.0, -1.0]);
        assert!((angle(&mul_tm(&rot(0.0, 0.0), &rot(0.4, 0.0))) - 0.4).abs() < 1e-4);
        assert!(cube_angle(&mul_tm(&rot(0.0, 0.0), &rot(std::f32::consts::FRAC_PI_2 + 0.1, 0.0))) < 0.1001);
        assert!((nearest_quarter(1.5, 0.0) - (1.5 - std::f32::consts::FRAC_PI_2)).abs() < 1e-6);
    }

    #[test]
    fn drive_respects_acceleration_and_workspace() {
        let a = Arm::at([0.0, 0.0, 0.1], 0.0, 0.0);
        let cmd = Command::from_action(&[1.0, 0.0, -1.0], 0.0, 0.0, 1.0);
        let b = a.drive(&cmd, 0.025);
        assert!((b.vel[0] - ACC_MAX * 0.025).abs() < 1e-6 && (b.pos[0] - ACC_MAX * 0.025 * 0.025).abs() < 1e-7);
        let mut c = Arm::at([0.0, 0.0, 0.006], 0.0, 0.0);
        c.vel[2] = -0.2;
        let c = c.drive(&cmd, 0.025);
        assert_eq!((c.pos[2], c.vel[2]), (WORKSPACE_LO[2], 0.0));
    }

    #[test]
    fn only_a_centred_square_object_is_graspable() {
        let arm = Arm::at([0.0, 0.0, 0.02], 0.0, 0.0);
        let half = [0.02; 3];
        let at = |x: f32, yaw: f32| grip(&arm.rot(), &arm.pos, &[x, 0.0, 0.02], &rot(yaw, 0.0), &half);
        assert!(at(0.0, 0.0).graspable && (at(0.0, 0.0).width - 0.04).abs() < 1e-6);
        assert!(at(CENTRE_TOL - 1e-4, 0.0).graspable && !at(CENTRE_TOL + 1e-4, 0.0).graspable);
        assert!(at(0.0, 0.2).graspable && !at(0.0, 0.3).graspable, "skew tolerance is about 14°");
        assert!((at(0.0, 0.2).held_width - 0.04).abs() < 1e-6 && at(0.0, 0.2).width > 0.045);
        // A long bar across the fingers: the same skew tolerance, and its short side is held.
        let bar = |yaw: f32| grip(&arm.rot(), &arm.pos, &[0.0, 0.03, 0.02], &rot(yaw, 0.0), &[0.015, 0.08, 0.02]);
        assert!(bar(0.2).graspable && !bar(0.3).graspable && (bar(0.2).held_width - 0.03).abs() < 1e-6);
        assert!(at(0.0, std::f32::consts::FRAC_PI_2).graspable, "a cube is square every 90°");
    }
}
