//! `drawer`: grasp a drawer's handle and pull the drawer open ([CopRL]'s third
//! task). The drawer slides on rails along its axis; pulling must follow that axis: a lateral
//! offset of the hand from the handle's line, or a yaw misalignment, presses the drawer against
//! its rails, and when rail friction beats the pull the drawer binds (it stops until the
//! misalignment is relieved), so compliant motion matters.
//!
//! - Arm: [`crate::arm`] at 10 Hz with 4 substeps; top-down gripper (no pitch).
//! - Actions (5): TCP velocity x, y, z, yaw rate, gripper; all in [-1, 1].
//! - obs (15): TCP position, yaw, TCP velocity, finger width, held flag, handle position, drawer
//!   yaw, opening, opening speed.
//! - privileged obs (12): bound flag, lateral offset of the hand from the handle's line (m),
//!   yaw misalignment, rail friction, travel, handle radius, stage, the stage's end-effector
//!   sub-goal (position, yaw), max stage.
//! - The handle is a round bar across the drawer's front. A closing gripper grasps it when the
//!   bar lies between the fingers, centred along the closing axis within `arm::CENTRE_TOL` and
//!   within 25° of square to it; the fingers centre the hand on the bar. Held, the hand may
//!   stray from the bar by a compliance of up to `slip_offset` before the grasp slips.
//! - Rails: with the hand's axial pull `a` (its offset from the grasp point along the drawer's
//!   axis) and its misalignment `l` (lateral offset plus `LEVER`·|sin yaw error|), the drawer
//!   follows the pull when `friction · l < |a|` and binds otherwise. Released, it coasts to rest
//!   under rail friction. It stops at 0 and at its travel.
//! - Stages: 0 reach and grasp, 1 grasped, 2 half open, 3 open. Reward: `w_stage` per stage
//!   reached for the first time, `w_success` on success, `w_dense` times r_p + r_p·r_o toward
//!   the stage's sub-goal, minus `w_bind` per step the drawer is bound.
//! - Success (terminates): opened to at least `open_frac` of its travel and at rest (speed under
//!   `rest_speed`). Truncated at 150 steps.
//!
//! Simplified: the fingers do not collide with the cabinet; the hand holds the bar rigidly in
//! yaw. `shaders/envs/drawer.wgsl` is the same model, line by line.

use crate::arm::{self, nearest_half, rot, Arm, Command};
use crate::vec3::{add, dot, norm, scale, sub, V3};
use wgrl_engine::math::{clip, sincos};
use wgrl_engine::rng::Draws;
use wgrl_engine::scene::{self, colors, IDENTITY};
use wgrl_engine::{
    step_lanes, ActionBound, Block, Camera, Env, EnvSpec, Preamble, Primitive, StateField, StepResult, View,
};

wgrl_engine::wgsl_consts! {
    fn declare_consts("") {
        pub const SUBSTEPS: u32 = 4;
        /// The handle stands this far out from the drawer's front (m).
        pub const HANDLE_STANDOFF: f32 = 0.03;
        /// A yaw misalignment acts as a lateral offset of this lever arm times its sine (m).
        pub const LEVER: f32 = 0.05;
        /// sin 25°: how far from square to the bar the closing axis may be.
        pub const SKEW_SIN: f32 = 0.4226;
        pub const STAGE_REACH: u32 = 0;
        pub const STAGE_GRASPED: u32 = 1;
        pub const STAGE_HALF: u32 = 2;
        pub const STAGE_OPEN: u32 = 3;
    }
}

wgrl_engine::wgsl_struct! {
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct State {
    pub arm: Arm,
    /// Centre of the drawer's front when closed, at the handle's height.
    pub front: V3,
    /// The drawer's axis points out of the cabinet along `(-cos yaw, -sin yaw, 0)`.
    pub yaw: f32,
    pub travel: f32,
    /// Opening (m, 0 = closed) and its rate.
    pub opening: f32,
    pub speed: f32,
    pub friction: f32,
    pub handle_r: f32,
    pub handle_half: f32,
    /// Where the hand holds the bar: along it from its centre, and up from its axis.
    pub grasp_along: f32,
    pub grasp_up: f32,
    /// 1 if the drawer was bound in the last step.
    pub bound: u32,
    /// The hand's lateral offset from the handle's line at the end of the last step.
    pub lateral: f32,
    pub max_stage: u32,
    pub _pad: u32,
}
}

wgrl_engine::wgsl_struct! {
/// Physical parameters, randomization ranges and reward weights: the one place they are set.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub dt: f32,
    pub yaw_max: f32,
    pub travel_min: f32,
    pub travel_max: f32,
    pub friction_min: f32,
    pub friction_max: f32,
    pub handle_r_min: f32,
    pub handle_r_max: f32,
    pub height_min: f32,
    pub height_max: f32,
    /// Deceleration of a released drawer per unit of rail friction (m/s²).
    pub coast_decel: f32,
    pub slip_offset: f32,
    pub open_frac: f32,
    pub rest_speed: f32,
    pub w_stage: f32,
    pub w_success: f32,
    pub w_dense: f32,
    pub w_bind: f32,
    pub sigma_pos: f32,
    pub sigma_rot: f32,
}
}

impl Default for Params {
    fn default() -> Self {
        Self {
            dt: 0.1,
            yaw_max: 0.4,
            travel_min: 0.15,
            travel_max: 0.22,
            friction_min: 0.3,
            friction_max: 0.8,
            handle_r_min: 0.006,
            handle_r_max: 0.01,
            height_min: 0.08,
            height_max: 0.15,
            coast_decel: 3.0,
            slip_offset: 0.02,
            open_frac: 0.9,
            rest_speed: 0.01,
            w_stage: 1.0,
            w_success: 10.0,
            w_dense: 0.01,
            w_bind: 0.1,
            sigma_pos: 0.1,
            sigma_rot: 0.5,
        }
    }
}

const A: ActionBound = ActionBound { name: "", low: -1.0, high: 1.0 };

pub const SPEC: EnvSpec = EnvSpec {
    name: "drawer",
    obs: &[
        "tcp_x",
        "tcp_y",
        "tcp_z",
        "tcp_yaw",
        "tcp_vx",
        "tcp_vy",
        "tcp_vz",
        "finger_width",
        "held",
        "handle_x",
        "handle_y",
        "handle_z",
        "drawer_yaw",
        "opening",
        "opening_speed",
    ],
    priv_obs: &[
        "bound",
        "lateral_offset",
        "yaw_misalignment",
        "friction",
        "travel",
        "handle_radius",
        "stage",
        "subgoal_x",
        "subgoal_y",
        "subgoal_z",
        "subgoal_yaw",
        "max_stage",
    ],
    actions: &[
        ActionBound { name: "vx", ..A },
        ActionBound { name: "vy", ..A },
        ActionBound { name: "vz", ..A },
        ActionBound { name: "yaw_rate", ..A },
        ActionBound { name: "gripper", ..A },
    ],
    control_hz: 10.0,
    max_episode_steps: 150,
    state: &[
        StateField::f32s("arm.pos", 3),
        StateField::f32("arm.yaw"),
        StateField::f32("arm.pitch"),
        StateField::f32s("arm.vel", 3),
        StateField::f32("arm.width"),
        StateField::u32("arm.held"),
        StateField::f32s("front", 3),
        StateField::f32("yaw"),
        StateField::f32("travel"),
        StateField::f32("opening"),
        StateField::f32("speed"),
        StateField::f32("friction"),
        StateField::f32("handle_r"),
        StateField::f32("handle_half"),
        StateField::f32("grasp_along"),
        StateField::f32("grasp_up"),
        StateField::u32("bound"),
        StateField::f32("lateral"),
        StateField::u32("max_stage"),
        StateField::u32("_pad"),
    ],
};

/// The drawer's axis (out of the cabinet) and the handle bar's direction, both horizontal.
#[inline(always)]
pub fn axes(s: &State) -> (V3, V3) {
    let (sn, cs) = sincos(s.yaw);
    ([-cs, -sn, 0.0], [-sn, cs, 0.0])
}

/// Centre of the handle bar at opening `q`.
#[inline(always)]
pub fn handle(s: &State, q: f32) -> V3 {
    add(&s.front, &scale(&axes(s).0, q + HANDLE_STANDOFF))
}

/// The point of the bar the hand holds, at opening `q`.
#[inline(always)]
fn grasp_point(s: &State, q: f32) -> V3 {
    let (_, bar) = axes(s);
    let p = add(&handle(s, q), &scale(&bar, s.grasp_along));
    [p[0], p[1], p[2] + s.grasp_up]
}

/// The yaw misalignment of the hand to the drawer's axis, in [-π/2, π/2) (the gripper is
/// symmetric under a half turn).
#[inline(always)]
pub fn misalignment(s: &State) -> f32 {
    s.arm.yaw - nearest_half(s.yaw, s.arm.yaw)
}

/// Whether closing fingers at the arm's pose grasp the bar, and where along and up it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BarGrip {
    pub graspable: bool,
    /// The bar's width across the fingers.
    pub width: f32,
    pub along: f32,
    pub up: f32,
    /// The hand's offset from the bar's axis along the closing axis (centred away on grasp).
    pub across: f32,
}

#[inline(always)]
pub fn bar_grip(s: &State, a: &Arm) -> BarGrip {
    let (_, bar) = axes(s);
    let r = a.rot();
    let (closing, fingers) = ([r[0][0], r[1][0], r[2][0]], [r[0][2], r[1][2], r[2][2]]);
    let d = sub(&a.pos, &handle(s, s.opening));
    let along = dot(&d, &bar);
    // The hand's offset from the bar's axis, split along the closing axis and up the fingers.
    let off = sub(&d, &scale(&bar, along));
    let across = dot(&off, &closing);
    let up = dot(&off, &fingers);
    let skew = dot(&closing, &bar);
    let width = 2.0 * s.handle_r / (1.0 - skew * skew).sqrt();
    let graspable = skew.abs() <= SKEW_SIN
        && across.abs() <= arm::CENTRE_TOL
        && -up >= -s.handle_r
        && -up <= arm::FINGER_LENGTH
        && along.abs() <= s.handle_half - arm::FINGER_HALF_WIDTH;
    BarGrip { graspable, width, along, up, across }
}

#[derive(Clone, Debug, Default)]
pub struct Drawer {
    pub params: Params,
}

impl Drawer {
    /// One physics substep; returns whether the drawer was bound.
    #[inline(always)]
    fn substep(&self, s: &mut State, cmd: &Command, h: f32) -> bool {
        let p = &self.params;
        let mut next = s.arm.drive(cmd, h);
        let mut bound = false;
        if s.arm.held == 1 && cmd.close {
            let (out, _) = axes(s);
            let g = grasp_point(s, s.opening);
            let rel = sub(&next.pos, &g);
            let pull = dot(&rel, &out);
            let lat = sub(&rel, &scale(&out, pull));
            let (sm, _) = sincos(next.yaw - nearest_half(s.yaw, next.yaw));
            let misaligned = norm(&lat) + LEVER * sm.abs();
            bound = s.friction * misaligned > pull.abs();
            let q = if bound { s.opening } else { clip(s.opening + pull, 0.0, s.travel) };
            // The hand stays on the bar axially; sideways it strays by the grasp's compliance.
            next.pos = add(&grasp_point(s, q), &lat);
            for k in 0..3 {
                next.vel[k] = (next.pos[k] - s.arm.pos[k]) / h;
            }
            s.speed = (q - s.opening) / h;
            s.opening = q;
            if norm(&lat) > p.slip_offset {
                // Slipped off: the fingers close on nothing.
                next.held = 0;
                next.width = s.arm.fingers(true, 0.0, h);
            }
        } else {
            next.held = 0;
            next.width = s.arm.fingers(cmd.close, 0.0, h);
            let g = bar_grip(s, &next);
            if cmd.close && s.arm.held == 0 && g.graspable && s.arm.width >= g.width && next.width <= g.width {
                // The fingers centre the hand on the bar.
                next.held = 1;
                next.width = g.width;
                let r = next.rot();
                next.pos = sub(&next.pos, &scale(&[r[0][0], r[1][0], r[2][0]], g.across));
                s.grasp_along = g.along;
                s.grasp_up = g.up;
            }
            // A free drawer coasts to rest under rail friction.
            let v = s.speed;
            let slow = (v.abs() - p.coast_decel * s.friction * h).max(0.0);
            let v = if v > 0.0 { slow } else { -slow };
            let q = clip(s.opening + v * h, 0.0, s.travel);
            s.speed = if q == s.opening + v * h { v } else { 0.0 };
            s.opening = q;
        }
        s.arm = next;
        bound
    }

    /// The stage a state is in (module docs).
    #[inline(always)]
    pub fn stage(&self, s: &State) -> u32 {
        if s.opening >= self.params.open_frac * s.travel {
            STAGE_OPEN
        } else if s.arm.held == 1 {
            if s.opening >= 0.5 * s.travel {
                STAGE_HALF
            } else {
                STAGE_GRASPED
            }
        } else {
            STAGE_REACH
        }
    }

    /// The success rule (module docs), written once.
    #[inline(always)]
    pub fn success(&self, s: &State) -> bool {
        s.opening >= self.params.open_frac * s.travel && s.speed.abs() < self.params.rest_speed
    }

    /// The end-effector pose (position, yaw) that ends `stage`: on the handle for reaching, at
    /// the handle of the open drawer for the rest.
    pub fn subgoal(&self, s: &State, stage: u32) -> (V3, f32) {
        let yaw = nearest_half(s.yaw, s.arm.yaw);
        if stage == STAGE_REACH {
            return (handle(s, s.opening), yaw);
        }
        let (_, bar) = axes(s);
        let open = handle(s, self.params.open_frac * s.travel + 0.01);
        let p = add(&open, &scale(&bar, s.grasp_along));
        ([p[0], p[1], p[2] + s.grasp_up], yaw)
    }

    #[inline(always)]
    fn step_one(&self, s: &mut State, a: &[f32]) -> (StepResult, u32, (V3, f32)) {
        let p = &self.params;
        let cmd = Command::from_yaw_arm_action(a);
        let h = p.dt / SUBSTEPS as f32;
        let mut bound = false;
        for _ in 0..SUBSTEPS {
            bound |= self.substep(s, &cmd, h);
        }
        s.bound = bound as u32;
        s.lateral = if s.arm.held == 1 {
            let (out, _) = axes(s);
            let rel = sub(&s.arm.pos, &grasp_point(s, s.opening));
            norm(&sub(&rel, &scale(&out, dot(&rel, &out))))
        } else {
            0.0
        };
        let stage = self.stage(s);
        let new_stages = stage.saturating_sub(s.max_stage);
        s.max_stage = s.max_stage.max(stage);
        let success = self.success(s);
        let (goal, gyaw) = self.subgoal(s, stage);
        let dense = arm::pose_reward(&s.arm.pos, &s.arm.rot(), &goal, &rot(gyaw, 0.0), p.sigma_pos, p.sigma_rot);
        let reward = p.w_stage * new_stages as f32 + if success { p.w_success } else { 0.0 } + p.w_dense * dense
            - if bound { p.w_bind } else { 0.0 };
        (StepResult { reward, terminated: success, truncated: false, success }, stage, (goal, gyaw))
    }

    #[inline(always)]
    fn observe_at(&self, s: &State, stage: u32, goal: (V3, f32), obs: &mut [f32], priv_obs: &mut [f32]) {
        let a = &s.arm;
        let hd = handle(s, s.opening);
        obs[..9].copy_from_slice(&a.observation());
        obs[9..].copy_from_slice(&[hd[0], hd[1], hd[2], s.yaw, s.opening, s.speed]);
        let (g, gyaw) = goal;
        priv_obs.copy_from_slice(&[
            s.bound as f32,
            s.lateral,
            misalignment(s),
            s.friction,
            s.travel,
            s.handle_r,
            stage as f32,
            g[0],
            g[1],
            g[2],
            gyaw,
            s.max_stage as f32,
        ]);
    }
}

impl Env for Drawer {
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
        include_str!("../../shaders/envs/drawer.wgsl")
    }
    fn wgsl_consts(&self, out: &mut Preamble) {
        crate::arm::declare_consts(out);
        declare_consts(out);
    }

    fn reset(&self, d: &mut Draws) -> State {
        let p = &self.params;
        let front = [d.uniform(0.15, 0.25), d.uniform(-0.1, 0.1), d.uniform(p.height_min, p.height_max)];
        let yaw = d.uniform(-p.yaw_max, p.yaw_max);
        let travel = d.uniform(p.travel_min, p.travel_max);
        let opening = d.uniform(0.0, 0.02);
        let friction = d.uniform(p.friction_min, p.friction_max);
        let handle_r = d.uniform(p.handle_r_min, p.handle_r_max);
        let handle_half = d.uniform(0.04, 0.06);
        let arm = Arm::at([d.uniform(-0.1, 0.0), d.uniform(-0.05, 0.05), d.uniform(0.17, 0.23)], 0.0, 0.0);
        State {
            arm,
            front,
            yaw,
            travel,
            opening,
            speed: 0.0,
            friction,
            handle_r,
            handle_half,
            grasp_along: 0.0,
            grasp_up: 0.0,
            bound: 0,
            lateral: 0.0,
            max_stage: 0,
            _pad: 0,
        }
    }

    fn observe(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        let stage = self.stage(s);
        self.observe_at(s, stage, self.subgoal(s, stage), obs, priv_obs);
    }

    #[inline(always)]
    fn step_block(&self, block: Block<'_>) {
        step_lanes(self, block, |s, a, obs, priv_obs| {
            let (r, stage, goal) = self.step_one(s, a);
            self.observe_at(s, stage, goal, obs, priv_obs);
            r
        });
    }

    /// Line the open fingers up over the bar (closing along the drawer's axis), descend, close;
    /// then pull along the axis a few centimetres at a time, on the handle's line, and hold
    /// still once open. A lost or failed grasp opens and tries again.
    fn expert(&self, s: &State, noise: f32, d: &mut Draws, action: &mut [f32]) {
        let a = &s.arm;
        let yaw = nearest_half(s.yaw, a.yaw);
        let (target, close) = if a.held == 1 {
            let want = self.params.open_frac * s.travel + 0.01;
            let q = if s.opening >= want { s.opening } else { (s.opening + 0.03).min(want) };
            (grasp_point(s, q), true)
        } else {
            arm::approach(a, &handle(s, s.opening), yaw, 2.0 * s.handle_r)
        };
        arm::steer(a, &target, yaw, 0.0, close, false, noise, d, action);
    }

    /// The table, the cabinet behind the drawer's front, the drawer (its front and the part of
    /// its tray that is out), the handle bar and the gripper.
    fn scene(&self, s: &State, out: &mut Vec<Primitive>) {
        out.push(Primitive::cuboid([0.0, 0.0, -0.02], IDENTITY, [0.4, 0.4, 0.02], colors::TABLE));
        let (outward, _) = axes(s);
        let q = scene::yaw_pitch(s.yaw, 0.0);
        let depth = 0.25;
        let cabinet = add(&s.front, &scale(&outward, -0.5 * depth - 0.012));
        out.push(Primitive::cuboid(cabinet, q, [0.5 * depth, 0.14, 0.09], colors::FIXTURE));
        let front = add(&s.front, &scale(&outward, s.opening));
        out.push(Primitive::cuboid(front, q, [0.01, 0.12, 0.05], colors::OBJECT));
        if s.opening > 0.0 {
            let tray = add(&s.front, &scale(&outward, 0.5 * s.opening - 0.01));
            out.push(Primitive::cuboid(
                [tray[0], tray[1], tray[2] - 0.01],
                q,
                [0.5 * s.opening, 0.11, 0.035],
                colors::OBJECT,
            ));
        }
        let along_bar = scene::compose(q, scene::about_x(-std::f32::consts::FRAC_PI_2));
        out.push(Primitive::cylinder(handle(s, s.opening), along_bar, s.handle_r, s.handle_half, colors::FIXTURE));
        arm::scene(&s.arm, colors::ROBOT, out);
    }

    /// The arm's ranges, and the drawer between shut and its travel.
    fn invariant(&self, s: &State) -> Result<(), String> {
        s.arm.invariant()?;
        if !(0.0..=s.travel).contains(&s.opening) {
            return Err(format!("opening {} outside [0, travel {}]", s.opening, s.travel));
        }
        Ok(())
    }

    fn camera(&self, s: &State, view: View) -> Option<Camera> {
        Some(match view {
            View::Third => Camera::looking([-0.3, -0.5, 0.45], [0.15, 0.0, 0.08]),
            View::Wrist => arm::wrist_camera(&s.arm),
        })
    }
}
