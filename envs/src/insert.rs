//! `insert-top` and `insert-side`: grasp a cube from the table and insert it into the square hole
//! of a container ([CopRL]'s first two tasks). The two differ only in the
//! container's tilt: upright for `insert-top` (the gripper needs position and yaw), tilted by
//! 30°–60° about a horizontal axis for `insert-side` (the gripper must also pitch to the hole's
//! axis and move in along it).
//!
//! - Arm: [`crate::arm`], at 10 Hz with 4 physics substeps.
//! - Actions: TCP velocity x, y, z, (pitch rate, side only), yaw rate, gripper; all in [-1, 1].
//! - obs (27): TCP position, yaw, pitch, TCP velocity, finger width, held flag, cube position, yaw
//!   and pitch, hole entry centre, hole yaw and tilt; then, as ManiSkill's state observations
//!   give them, the task's relative quantities: the cube from the TCP, the cube's centre in the
//!   hole's frame (lateral u, v; w out along the axis) and the cube's half size. A policy fitted
//!   to demonstrations needs them at millimetre precision, which a small MLP does not reach by
//!   differencing and rotating absolute positions itself.
//! - privileged obs (16): contact (how far this step's held-cube motion was stopped, m), in-hole
//!   flag, insertion depth of the cube's deepest point, the cube's lateral offset from the hole
//!   axis (2), its orientation error, clearance, friction, cube half size, stage, and the stage's
//!   end-effector sub-goal (position, yaw, pitch).
//! - Contacts (in the hole's frame; the cube is a box, the container a block with a square hole):
//!   a cube that does not fit the hole is stopped on the container's top face; inside the hole
//!   the walls stop lateral motion and a rotation that would not fit, and friction against a
//!   wall resists insertion (pushed sideways, the cube jams); the hole's bottom and the table
//!   stop it. A released cube falls under gravity onto whatever supports it.
//! - Stages: 0 reach and grasp, 1 carry to the hole, 2 aligned at the hole's mouth, 3 in the hole.
//!   Reward: `w_stage` per stage reached for the first time, `w_success` on success, `w_dense`
//!   times the dense term r_p + r_p·r_o toward the stage's sub-goal (the paper's Eqs. 8–10), minus
//!   `w_contact` per metre of stopped motion.
//! - Success (terminates): the cube in the hole with its deepest point within `seat_tol` of the
//!   bottom, its centre within `pos_tol` of the hole's axis and its orientation within `ori_tol`
//!   of the hole's (up to the cube's symmetry). Truncated at 200 (top) or 250 (side) steps.
//!
//! Simplified: the fingers do not collide with anything (only the held cube does); a released
//! cube keeps its orientation (it does not topple); the container is fixed.
//! `shaders/envs/insert.wgsl` is the same model, line by line.

use crate::arm::{self, cube_angle, cube_extents, nearest_quarter, rot, Arm, Command};
use crate::vec3::{add, mul, mul_t, mul_tm, norm, scale, sub, M3, V3};
use wgrl_engine::math::clip;
use wgrl_engine::rng::Draws;
use wgrl_engine::scene::{self, colors, IDENTITY};
use wgrl_engine::{
    step_lanes, ActionBound, Block, Camera, Env, EnvSpec, Preamble, Primitive, StateField, StepResult, View,
};

wgrl_engine::wgsl_consts! {
    fn declare_consts("") {
        /// A margin so that a state resting exactly on a contact (where the last step clamped it) is
        /// classified the same way by both backends.
        const EPS: f32 = 1e-5;
        pub const SUBSTEPS: u32 = 4;
        pub const GRAVITY: f32 = 9.81;
        /// Half size of the container's top face (m).
        pub const BLOCK_HALF: f32 = 0.06;
        /// The container's body reaches this far below the hole's bottom (m).
        pub const BODY_EXTRA: f32 = 0.02;
        /// A falling cube stops when a contact pushes it back by more than this (m) in a substep; a
        /// threshold, not `> 0`, so rounding on a resting contact cannot decide it.
        const CONTACT_STOP: f32 = 1e-6;
        pub const STAGE_REACH: u32 = 0;
        pub const STAGE_CARRY: u32 = 1;
        pub const STAGE_ALIGNED: u32 = 2;
        pub const STAGE_INSERT: u32 = 3;
    }
}

wgrl_engine::wgsl_struct! {
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct State {
    pub arm: Arm,
    pub cube: V3,
    pub cube_yaw: f32,
    pub cube_pitch: f32,
    /// Vertical speed of a falling cube.
    pub cube_vz: f32,
    /// The held cube's centre in the gripper frame.
    pub grasp: V3,
    /// Centre of the hole's entry face.
    pub hole: V3,
    pub hole_yaw: f32,
    pub tilt: f32,
    pub cube_half: f32,
    pub clearance: f32,
    pub friction: f32,
    pub hole_depth: f32,
    /// Highest stage reached this episode (stage rewards are paid once).
    pub max_stage: u32,
    /// Held-cube motion stopped by contacts in the last step (m).
    pub contact: f32,
}
}

wgrl_engine::wgsl_struct! {
/// Physical parameters, randomization ranges and reward weights: the one place they are set.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub dt: f32,
    pub cube_half_min: f32,
    pub cube_half_max: f32,
    pub clearance_min: f32,
    pub clearance_max: f32,
    pub friction_min: f32,
    pub friction_max: f32,
    pub depth_min: f32,
    pub depth_max: f32,
    pub tilt_min: f32,
    pub tilt_max: f32,
    pub hole_yaw_max: f32,
    pub seat_tol: f32,
    pub pos_tol: f32,
    pub ori_tol: f32,
    pub w_stage: f32,
    pub w_success: f32,
    pub w_dense: f32,
    pub w_contact: f32,
    pub sigma_pos: f32,
    pub sigma_rot: f32,
    pub _pad0: f32,
    pub _pad1: f32,
    pub _pad2: f32,
}
}

impl Params {
    /// `insert-top`: an upright container.
    pub fn top() -> Self {
        Self {
            dt: 0.1,
            cube_half_min: 0.018,
            cube_half_max: 0.024,
            clearance_min: 0.002,
            clearance_max: 0.004,
            friction_min: 0.3,
            friction_max: 0.8,
            depth_min: 0.03,
            depth_max: 0.04,
            tilt_min: 0.0,
            tilt_max: 0.0,
            hole_yaw_max: 0.5,
            seat_tol: 0.003,
            pos_tol: 0.0025,
            ori_tol: 0.1,
            w_stage: 1.0,
            w_success: 10.0,
            w_dense: 0.01,
            w_contact: 10.0,
            sigma_pos: 0.1,
            sigma_rot: 0.5,
            _pad0: 0.0,
            _pad1: 0.0,
            _pad2: 0.0,
        }
    }

    /// `insert-side`: the container tilted by 30°–60°.
    pub fn side() -> Self {
        Self { tilt_min: std::f32::consts::FRAC_PI_6, tilt_max: std::f32::consts::FRAC_PI_3, ..Self::top() }
    }
}

const A: ActionBound = ActionBound { name: "", low: -1.0, high: 1.0 };
const OBS: &[&str] = &[
    "tcp_x",
    "tcp_y",
    "tcp_z",
    "tcp_yaw",
    "tcp_pitch",
    "tcp_vx",
    "tcp_vy",
    "tcp_vz",
    "finger_width",
    "held",
    "cube_x",
    "cube_y",
    "cube_z",
    "cube_yaw",
    "cube_pitch",
    "hole_x",
    "hole_y",
    "hole_z",
    "hole_yaw",
    "hole_tilt",
    "cube_from_tcp_x",
    "cube_from_tcp_y",
    "cube_from_tcp_z",
    "cube_in_hole_u",
    "cube_in_hole_v",
    "cube_in_hole_w",
    "cube_half",
];
const PRIV: &[&str] = &[
    "contact",
    "in_hole",
    "insert_depth",
    "hole_offset_u",
    "hole_offset_v",
    "orientation_error",
    "clearance",
    "friction",
    "cube_half",
    "stage",
    "subgoal_x",
    "subgoal_y",
    "subgoal_z",
    "subgoal_yaw",
    "subgoal_pitch",
    "max_stage",
];
const STATE: &[StateField] = &[
    StateField::f32s("arm.pos", 3),
    StateField::f32("arm.yaw"),
    StateField::f32("arm.pitch"),
    StateField::f32s("arm.vel", 3),
    StateField::f32("arm.width"),
    StateField::u32("arm.held"),
    StateField::f32s("cube", 3),
    StateField::f32("cube_yaw"),
    StateField::f32("cube_pitch"),
    StateField::f32("cube_vz"),
    StateField::f32s("grasp", 3),
    StateField::f32s("hole", 3),
    StateField::f32("hole_yaw"),
    StateField::f32("tilt"),
    StateField::f32("cube_half"),
    StateField::f32("clearance"),
    StateField::f32("friction"),
    StateField::f32("hole_depth"),
    StateField::u32("max_stage"),
    StateField::f32("contact"),
];

const fn spec(name: &'static str, actions: &'static [ActionBound], max_episode_steps: u32) -> EnvSpec {
    EnvSpec { name, obs: OBS, priv_obs: PRIV, actions, control_hz: 10.0, max_episode_steps, state: STATE }
}

pub const SPEC_TOP: EnvSpec = spec(
    "insert-top",
    &[
        ActionBound { name: "vx", ..A },
        ActionBound { name: "vy", ..A },
        ActionBound { name: "vz", ..A },
        ActionBound { name: "yaw_rate", ..A },
        ActionBound { name: "gripper", ..A },
    ],
    200,
);

pub const SPEC_SIDE: EnvSpec = spec(
    "insert-side",
    &[
        ActionBound { name: "vx", ..A },
        ActionBound { name: "vy", ..A },
        ActionBound { name: "vz", ..A },
        ActionBound { name: "pitch_rate", ..A },
        ActionBound { name: "yaw_rate", ..A },
        ActionBound { name: "gripper", ..A },
    ],
    250,
);

/// Where the cube is relative to the hole.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HoleView {
    /// Cube centre in the hole frame (u, v lateral; the third axis points out of the hole).
    pub q: V3,
    /// The cube's half extents along the hole frame's axes.
    pub e: V3,
    /// Depth of the cube's deepest point below the entry face.
    pub deep: f32,
    pub in_hole: bool,
    /// Orientation error to the hole's frame, up to the cube's symmetry.
    pub angle: f32,
}

/// The outcome of moving the cube toward a proposed pose against the container and the table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Resolved {
    pub pos: V3,
    /// The proposed rotation would not fit the hole: the previous one is kept.
    pub rotated_back: bool,
    /// Motion stopped along contact normals (m).
    pub cut: f32,
}

#[derive(Clone, Debug)]
pub struct Insert {
    pub params: Params,
    side: bool,
}

impl Insert {
    pub fn top() -> Self {
        Self { params: Params::top(), side: false }
    }
    pub fn side() -> Self {
        Self { params: Params::side(), side: true }
    }

    pub fn hole_rot(s: &State) -> M3 {
        rot(s.hole_yaw, s.tilt)
    }

    /// The cube at `pos` with rotation `r`, seen from the hole.
    #[inline(always)]
    pub fn view(s: &State, pos: &V3, r: &M3) -> HoleView {
        Self::view_in(&Self::hole_rot(s), s, pos, r)
    }

    /// [`Self::view`] with the hole's rotation `rh` already known.
    #[inline(always)]
    fn view_in(rh: &M3, s: &State, pos: &V3, r: &M3) -> HoleView {
        let q = mul_t(rh, &sub(pos, &s.hole));
        let rel = mul_tm(rh, r);
        let e = cube_extents(&rel, s.cube_half);
        let w = s.cube_half + s.clearance;
        let deep = e[2] - q[2];
        // Lined up with the hole beneath the container's body is not in it.
        let in_hole = deep > EPS
            && deep < s.hole_depth + BODY_EXTRA
            && q[0].abs() + e[0] <= w + EPS
            && q[1].abs() + e[1] <= w + EPS;
        HoleView { q, e, deep, in_hole, angle: cube_angle(&rel) }
    }

    pub fn cube_rot(s: &State) -> M3 {
        rot(s.cube_yaw, s.cube_pitch)
    }

    /// Moves the cube from its current pose toward `pos` with rotation `r`, stopping it on
    /// contacts (see the module docs). `rh` is the hole's rotation ([`Self::hole_rot`]), `prev_r`
    /// the cube's current one ([`Self::cube_rot`]).
    #[inline(always)]
    pub fn resolve(&self, s: &State, rh: &M3, prev_r: &M3, pos: &V3, r: &M3) -> Resolved {
        let prev = Self::view_in(rh, s, &s.cube, prev_r);
        let w = s.cube_half + s.clearance;
        let prev_beside = prev.deep > EPS && !prev.in_hole;
        let mut rotated_back = false;
        let mut e = cube_extents(&mul_tm(rh, r), s.cube_half);
        if prev.in_hole && (e[0] > w || e[1] > w) {
            rotated_back = true;
            e = prev.e;
        }
        let q0 = mul_t(rh, &sub(pos, &s.hole));
        let mut q = q0;
        let mut cut = 0.0;
        let deep = e[2] - q[2];
        let fits = q[0].abs() + e[0] <= w + EPS && q[1].abs() + e[1] <= w + EPS;
        if prev.in_hole || (deep > EPS && fits && !prev_beside) {
            // Inside: the walls stop lateral motion, and friction against them resists insertion.
            let (lu, lv) = ((w - e[0]).max(0.0), (w - e[1]).max(0.0));
            let (u, v) = (clip(q[0], -lu, lu), clip(q[1], -lv, lv));
            let lateral = (u - q[0]).abs() + (v - q[1]).abs();
            q[0] = u;
            q[1] = v;
            let inward = prev.q[2] - q[2];
            if inward > 0.0 {
                q[2] += inward.min(s.friction * lateral);
            }
            let bottom = (e[2] - q[2] - s.hole_depth).max(0.0);
            q[2] += bottom;
            cut += lateral + bottom;
        } else if deep > EPS && deep - 2.0 * e[2] < s.hole_depth + BODY_EXTRA {
            // Level with the container's body: over its footprint means on its top or at its side.
            let over = q[0].abs() - e[0] < BLOCK_HALF - EPS && q[1].abs() - e[1] < BLOCK_HALF - EPS;
            if over && prev_beside {
                // Beside the container: its side wall pushes back along the axis it was clear on.
                // Below it (a tilted container's underside faces the table), it stops.
                if prev.q[0].abs() - prev.e[0] >= BLOCK_HALF - EPS {
                    let u = (BLOCK_HALF + e[0]).copysign(prev.q[0]);
                    cut += (u - q[0]).abs();
                    q[0] = u;
                } else if prev.q[1].abs() - prev.e[1] >= BLOCK_HALF - EPS {
                    let v = (BLOCK_HALF + e[1]).copysign(prev.q[1]);
                    cut += (v - q[1]).abs();
                    q[1] = v;
                } else {
                    // From below, wedged between the underside and the table: it stops where it was.
                    let stop = [prev.q[0], prev.q[1], prev.q[2].min(-(s.hole_depth + BODY_EXTRA) - e[2])];
                    cut += norm(&sub(&stop, &q));
                    q = stop;
                }
            } else if over {
                // On the top face.
                cut += deep;
                q[2] = e[2];
            }
        }
        // Moved by the correction only (an untouched pose stays bit for bit what was proposed).
        let mut p = add(pos, &mul(rh, &sub(&q, &q0)));
        let world = if rotated_back { prev_r } else { r };
        let ez = cube_extents(world, s.cube_half)[2];
        if p[2] < ez {
            cut += ez - p[2];
            p[2] = ez;
        }
        Resolved { pos: p, rotated_back, cut }
    }

    /// One physics substep; returns the held cube's stopped motion.
    #[inline(always)]
    fn substep(&self, s: &mut State, rh: &M3, cmd: &Command, h: f32) -> f32 {
        let cube_r = Self::cube_rot(s);
        let mut next = s.arm.drive(cmd, h);
        let mut cut = 0.0;
        if s.arm.held == 1 && cmd.close {
            let r = next.rot();
            let c = self.resolve(s, rh, &cube_r, &add(&next.pos, &mul(&r, &s.grasp)), &r);
            if c.rotated_back {
                next.yaw = s.arm.yaw;
                next.pitch = s.arm.pitch;
            }
            let r = next.rot();
            next.pos = sub(&c.pos, &mul(&r, &s.grasp));
            for k in 0..3 {
                next.vel[k] = (next.pos[k] - s.arm.pos[k]) / h;
            }
            s.cube = c.pos;
            s.cube_yaw = next.yaw;
            s.cube_pitch = next.pitch;
            s.cube_vz = 0.0;
            cut = c.cut;
        } else {
            // Opening releases a held cube; closing fingers grasp one they reach.
            next.held = 0;
            next.width = s.arm.fingers(cmd.close, 0.0, h);
            let half = [s.cube_half; 3];
            let g = arm::grip(&next.rot(), &next.pos, &s.cube, &cube_r, &half);
            if cmd.close && s.arm.held == 0 && g.graspable && s.arm.width >= g.width && next.width <= g.width {
                next.held = 1;
                next.width = g.held_width;
                s.grasp = [0.0, g.local[1], g.local[2]];
                s.cube = add(&next.pos, &mul(&next.rot(), &s.grasp));
                s.cube_yaw = next.yaw;
                s.cube_pitch = next.pitch;
                s.cube_vz = 0.0;
            } else {
                s.cube_vz -= GRAVITY * h;
                let c = self.resolve(s, rh, &cube_r, &[s.cube[0], s.cube[1], s.cube[2] + s.cube_vz * h], &cube_r);
                if c.cut > CONTACT_STOP {
                    s.cube_vz = 0.0;
                }
                s.cube = c.pos;
            }
        }
        s.arm = next;
        cut
    }

    /// The stage a state is in (module docs).
    #[inline(always)]
    pub fn stage(&self, s: &State, v: &HoleView) -> u32 {
        if v.in_hole {
            STAGE_INSERT
        } else if s.arm.held == 1 {
            let mouth = v.q[0].abs() <= 0.005 && v.q[1].abs() <= 0.005 && v.deep > -0.05 && v.angle <= 0.15;
            if mouth {
                STAGE_ALIGNED
            } else {
                STAGE_CARRY
            }
        } else {
            STAGE_REACH
        }
    }

    /// The success rule (module docs), written once.
    #[inline(always)]
    pub fn success(&self, s: &State, v: &HoleView) -> bool {
        let p = &self.params;
        v.in_hole
            && v.deep >= s.hole_depth - p.seat_tol
            && (v.q[0] * v.q[0] + v.q[1] * v.q[1]).sqrt() <= p.pos_tol
            && v.angle <= p.ori_tol
    }

    /// The gripper orientation that squares the cube to the hole: the hole's own, or for an
    /// upright hole any quarter turn of it (the nearest to the arm's yaw). A quarter turn about
    /// a tilted hole's axis needs a roll the arm does not have.
    fn aligned_rot(s: &State) -> (f32, f32) {
        let yaw = if s.tilt > 0.0 { s.hole_yaw } else { nearest_quarter(s.hole_yaw, s.arm.yaw) };
        (yaw, s.tilt)
    }

    /// The end-effector pose (position, yaw, pitch) that ends `stage`: at the cube for reaching,
    /// the cube at the hole's mouth for carrying, seated for aligning and inserting.
    pub fn subgoal(&self, s: &State, stage: u32) -> (V3, f32, f32) {
        let grasp = if s.arm.held == 1 { s.grasp } else { [0.0; 3] };
        if stage == STAGE_REACH {
            return (s.cube, nearest_quarter(s.cube_yaw, s.arm.yaw), s.cube_pitch);
        }
        let (yaw, pitch) = Self::aligned_rot(s);
        let r = rot(yaw, pitch);
        let out = [r[0][2], r[1][2], r[2][2]];
        let along = if stage == STAGE_CARRY { s.cube_half + 0.03 } else { s.cube_half - s.hole_depth };
        let cube = add(&s.hole, &scale(&out, along));
        (sub(&cube, &mul(&r, &grasp)), yaw, pitch)
    }

    /// Where a state stands: its view of the hole, stage and the stage's sub-goal.
    #[inline(always)]
    fn now(&self, s: &State, rh: &M3) -> Now {
        let view = Self::view_in(rh, s, &s.cube, &Self::cube_rot(s));
        let stage = self.stage(s, &view);
        Now { view, stage, goal: self.subgoal(s, stage) }
    }

    #[inline(always)]
    fn step_one(&self, s: &mut State, a: &[f32]) -> (StepResult, Now) {
        let p = &self.params;
        let (pitch, yaw, grip) = if self.side { (a[3], a[4], a[5]) } else { (0.0, a[3], a[4]) };
        let cmd = Command::from_action(a, pitch, yaw, grip);
        let h = p.dt / SUBSTEPS as f32;
        let rh = Self::hole_rot(s);
        let mut cut = 0.0;
        for _ in 0..SUBSTEPS {
            cut += self.substep(s, &rh, &cmd, h);
        }
        s.contact = cut;
        let now = self.now(s, &rh);
        let new_stages = now.stage.saturating_sub(s.max_stage);
        s.max_stage = s.max_stage.max(now.stage);
        let success = self.success(s, &now.view);
        let (goal, gyaw, gpitch) = now.goal;
        let dense = arm::pose_reward(&s.arm.pos, &s.arm.rot(), &goal, &rot(gyaw, gpitch), p.sigma_pos, p.sigma_rot);
        let reward = p.w_stage * new_stages as f32 + if success { p.w_success } else { 0.0 } + p.w_dense * dense
            - p.w_contact * cut;
        (StepResult { reward, terminated: success, truncated: false, success }, now)
    }

    #[inline(always)]
    fn observe_now(&self, s: &State, now: &Now, obs: &mut [f32], priv_obs: &mut [f32]) {
        let a = &s.arm;
        obs.copy_from_slice(&[
            a.pos[0],
            a.pos[1],
            a.pos[2],
            a.yaw,
            a.pitch,
            a.vel[0],
            a.vel[1],
            a.vel[2],
            a.width,
            a.held as f32,
            s.cube[0],
            s.cube[1],
            s.cube[2],
            s.cube_yaw,
            s.cube_pitch,
            s.hole[0],
            s.hole[1],
            s.hole[2],
            s.hole_yaw,
            s.tilt,
            s.cube[0] - a.pos[0],
            s.cube[1] - a.pos[1],
            s.cube[2] - a.pos[2],
            now.view.q[0],
            now.view.q[1],
            now.view.q[2],
            s.cube_half,
        ]);
        let (v, (goal, gyaw, gpitch)) = (&now.view, now.goal);
        priv_obs.copy_from_slice(&[
            s.contact,
            v.in_hole as u32 as f32,
            v.deep,
            v.q[0],
            v.q[1],
            v.angle,
            s.clearance,
            s.friction,
            s.cube_half,
            now.stage as f32,
            goal[0],
            goal[1],
            goal[2],
            gyaw,
            gpitch,
            s.max_stage as f32,
        ]);
    }
}

/// See [`Insert::now`].
struct Now {
    view: HoleView,
    stage: u32,
    goal: (V3, f32, f32),
}

impl Env for Insert {
    type State = State;
    type Params = Params;

    fn spec(&self) -> &'static EnvSpec {
        if self.side {
            &SPEC_SIDE
        } else {
            &SPEC_TOP
        }
    }
    fn params(&self) -> Params {
        self.params
    }
    fn params_mut(&mut self) -> &mut Params {
        &mut self.params
    }
    fn wgsl(&self) -> &'static str {
        include_str!("../../shaders/envs/insert.wgsl")
    }
    fn wgsl_consts(&self, out: &mut Preamble) {
        crate::arm::declare_consts(out);
        declare_consts(out);
        out.constant("SIDE", &self.side);
    }

    fn reset(&self, d: &mut Draws) -> State {
        let p = &self.params;
        let cube_half = d.uniform(p.cube_half_min, p.cube_half_max);
        let cube = [d.uniform(-0.2, -0.05), d.uniform(-0.15, 0.15), cube_half];
        let cube_yaw = d.uniform(-std::f32::consts::FRAC_PI_4, std::f32::consts::FRAC_PI_4);
        let tilt = d.uniform(p.tilt_min, p.tilt_max);
        let hole_yaw = d.uniform(-p.hole_yaw_max, p.hole_yaw_max);
        let hole_depth = d.uniform(p.depth_min, p.depth_max);
        // The container's body rests on the table (its lowest edge touches it).
        let (st, ct) = wgrl_engine::math::sincos(tilt);
        let hole = [d.uniform(0.06, 0.16), d.uniform(-0.12, 0.12), (hole_depth + BODY_EXTRA) * ct + BLOCK_HALF * st];
        let arm = Arm::at([d.uniform(-0.03, 0.03), d.uniform(-0.03, 0.03), d.uniform(0.17, 0.23)], 0.0, 0.0);
        State {
            arm,
            cube,
            cube_yaw,
            cube_pitch: 0.0,
            cube_vz: 0.0,
            grasp: [0.0; 3],
            hole,
            hole_yaw,
            tilt,
            cube_half,
            clearance: d.uniform(p.clearance_min, p.clearance_max),
            friction: d.uniform(p.friction_min, p.friction_max),
            hole_depth,
            max_stage: 0,
            contact: 0.0,
        }
    }

    fn observe(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        self.observe_now(s, &self.now(s, &Self::hole_rot(s)), obs, priv_obs);
    }

    #[inline(always)]
    fn step_block(&self, block: Block<'_>) {
        step_lanes(self, block, |s, a, obs, priv_obs| {
            let (r, now) = self.step_one(s, a);
            self.observe_now(s, &now, obs, priv_obs);
            r
        });
    }

    /// A state machine: line the open fingers up over the cube (yaw to its nearest face), descend,
    /// close; carry the cube above the hole's mouth squared to the hole, then move in along the
    /// hole's axis. A failed grasp (fingers closed past the cube) opens and tries again.
    fn expert(&self, s: &State, noise: f32, d: &mut Draws, action: &mut [f32]) {
        let a = &s.arm;
        let (target, yaw, pitch, close) = if a.held == 1 {
            let (yaw, pitch) = Self::aligned_rot(s);
            let v = Self::view(s, &s.cube, &Self::cube_rot(s));
            // The cube's target along the hole's axis: a centimetre deeper than now, no deeper
            // than seated, never farther out than the mouth's standoff; held back to the
            // standoff as far off the axis as the cube is (tolerances 4 mm and 0.05 rad).
            let miss = ((v.q[0] * v.q[0] + v.q[1] * v.q[1]).sqrt() / 0.004).max(v.angle / 0.05);
            let off_axis = if v.in_hole { 0.0 } else { arm::held_back(miss) };
            let standoff = s.cube_half + 0.03;
            let deeper = (v.q[2] - 0.01).max(s.cube_half - s.hole_depth).min(standoff);
            let along = deeper + off_axis * (standoff - deeper);
            let r = rot(yaw, pitch);
            let out = [r[0][2], r[1][2], r[2][2]];
            let mut goal = sub(&add(&s.hole, &scale(&out, along)), &mul(&r, &s.grasp));
            // Carry high until over the mouth, so the cube clears the container (rising from
            // 1.5 cm away to 2.5 cm, continuously), and lift before crossing: the horizontal
            // motion waits until within 5 cm of that height (fully from 1 cm), since a tilted
            // container's underside, facing the table, would stop a cube carried under it.
            let (dx, dy) = (goal[0] - a.pos[0], goal[1] - a.pos[1]);
            let rise = clip(((dx * dx + dy * dy).sqrt() - 0.015) / 0.01, 0.0, 1.0);
            let high = s.hole[2] + 0.08;
            goal[2] += rise * (high - goal[2]).max(0.0);
            let cross = 1.0 - rise * (1.0 - clip((a.pos[2] - high + 0.05) / 0.04, 0.0, 1.0));
            goal[0] = a.pos[0] + cross * dx;
            goal[1] = a.pos[1] + cross * dy;
            (goal, yaw, pitch, true)
        } else {
            let yaw = nearest_quarter(s.cube_yaw, a.yaw);
            let (goal, close) = arm::approach(a, &s.cube, yaw, 2.0 * s.cube_half);
            (goal, yaw, s.cube_pitch, close)
        };
        arm::steer(a, &target, yaw, pitch, close, self.side, noise, d, action);
    }

    /// The table, the container (four walls round the hole and its bottom, in the hole's
    /// frame), the cube and the gripper.
    fn scene(&self, s: &State, out: &mut Vec<Primitive>) {
        out.push(Primitive::cuboid([0.0, 0.0, -0.02], IDENTITY, [0.4, 0.4, 0.02], colors::TABLE));
        let (rh, q) = (Self::hole_rot(s), scene::yaw_pitch(s.hole_yaw, s.tilt));
        let (w, b, depth) = (s.cube_half + s.clearance, BLOCK_HALF, s.hole_depth);
        let body = depth + BODY_EXTRA;
        let wall = 0.5 * (b - w);
        let parts = [
            ([w + wall, 0.0, -0.5 * body], [wall, b, 0.5 * body]),
            ([-w - wall, 0.0, -0.5 * body], [wall, b, 0.5 * body]),
            ([0.0, w + wall, -0.5 * body], [w, wall, 0.5 * body]),
            ([0.0, -w - wall, -0.5 * body], [w, wall, 0.5 * body]),
            ([0.0, 0.0, -0.5 * (depth + body)], [w, w, 0.5 * (body - depth)]),
        ];
        for (centre, half) in parts {
            out.push(Primitive::cuboid(add(&s.hole, &mul(&rh, &centre)), q, half, colors::FIXTURE));
        }
        let cube = scene::yaw_pitch(s.cube_yaw, s.cube_pitch);
        out.push(Primitive::cuboid(s.cube, cube, [s.cube_half; 3], colors::OBJECT));
        arm::scene(&s.arm, colors::ROBOT, out);
    }

    /// The arm's ranges, and the cube on or above the table, inside the workspace's footprint.
    fn invariant(&self, s: &State) -> Result<(), String> {
        s.arm.invariant()?;
        arm::object_invariant("cube", &s.cube)
    }

    fn camera(&self, s: &State, view: View) -> Option<Camera> {
        Some(match view {
            View::Third => Camera::looking([0.45, -0.45, 0.38], [0.03, 0.0, 0.05]),
            View::Wrist => arm::wrist_camera(&s.arm),
        })
    }
}
