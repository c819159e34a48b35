//! `handover`: two arms pass a bar from one to the other ([CopRL]'s bimanual
//! task, on its 30 Hz Piper arms). Arm A (on the −y side) grasps the bar from the table and
//! brings it to the handover zone; arm B (on the +y side) grasps its other end; A releases; B
//! places the bar in a target zone on its side. A drop (the bar let go above the table) ends
//! the episode with a penalty.
//!
//! - Arms: two [`crate::arm`] grippers, top-down (no pitch), at 30 Hz with 2 substeps.
//! - Actions (10): for A then B: TCP velocity x, y, z, yaw rate, gripper; all in [-1, 1].
//! - obs (35): per arm (A then B): TCP position, yaw, TCP velocity, finger width, held flag; the
//!   bar's position and yaw; the target zone's centre; then the task's relative quantities (as in
//!   `insert`): each arm's grasp site on the bar from its TCP, the target from the bar, and the
//!   bar's half extents (where its ends are).
//! - privileged obs (16): the leading holder (0 none, 1 A, 2 B), handed flag, the follower's
//!   offset from its grasp point, the bar's half extents (3), stage, the stage's end-effector
//!   sub-goals of A and B (position, yaw each), max stage, table contact.
//! - Holding: the arm that grasped first leads (the bar follows it rigidly); an arm that grasps
//!   while the other holds follows with a compliant grasp, and slips off if its hand strays
//!   `slip_offset` from its grasp point (or 0.3 rad in yaw). When the leader lets go, the
//!   follower leads. A held bar is stopped by the table.
//! - Stages: 0 A reaches and grasps, 1 A carries to the zone, 2 both hold, 3 B carries and
//!   places. Reward: `w_stage` per stage reached for the first time, `w_success` on success,
//!   `w_dense` times the mean over both arms of r_p + r_p·r_o toward their sub-goals, minus
//!   `w_drop` on a drop.
//! - Success (terminates): the bar was held by both at once, then released onto the table at
//!   rest with its centre within the target zone. A drop (released with its bottom more than
//!   `drop_height` above the table) terminates without success. Truncated at 450 steps (15 s).
//!
//! Simplified: the arms do not collide with each other or the bar (only the bar with the
//! table); a released bar stays level. `shaders/envs/handover.wgsl` is the same model.

use crate::arm::{self, nearest_half, rot, Arm, Command};
use crate::vec3::{add, mul, mul_t, norm, scale, sub, V3};
use wgrl_engine::math::clip;
use wgrl_engine::rng::Draws;
use wgrl_engine::scene::{self, colors, IDENTITY};
use wgrl_engine::{
    step_lanes, ActionBound, Block, Camera, Env, EnvSpec, Preamble, Primitive, StateField, StepResult, View,
};

wgrl_engine::wgsl_consts! {
    fn declare_consts("") {
        pub const SUBSTEPS: u32 = 2;
        pub const GRAVITY: f32 = 9.81;
        /// Where the bar's centre is handed over (m).
        pub const HANDOVER: V3 = [0.0, 0.0, 0.15];
        /// Where each arm waits (A, B).
        pub const HOME_A: V3 = [0.0, -0.2, 0.2];
        pub const HOME_B: V3 = [0.0, 0.2, 0.2];
        /// How far in from each end of the bar the arms grasp it (m).
        pub const GRASP_INSET: f32 = 0.025;
        pub const LEADER_NONE: u32 = 0;
        pub const LEADER_A: u32 = 1;
        pub const LEADER_B: u32 = 2;
        pub const STAGE_REACH: u32 = 0;
        pub const STAGE_CARRY: u32 = 1;
        pub const STAGE_BOTH: u32 = 2;
        pub const STAGE_PLACE: u32 = 3;
    }
}

wgrl_engine::wgsl_struct! {
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct State {
    pub a: Arm,
    pub b: Arm,
    pub bar: V3,
    pub bar_yaw: f32,
    pub bar_vz: f32,
    /// Each arm's TCP in the bar's frame while it holds, and the bar's yaw minus the arm's.
    pub grip_a: V3,
    pub rel_a: f32,
    pub grip_b: V3,
    pub rel_b: f32,
    pub half: V3,
    pub zone: [f32; 2],
    pub zone_r: f32,
    pub leader: u32,
    /// 1 once both arms have held the bar at the same time.
    pub handed: u32,
    pub max_stage: u32,
    /// How far the table pushed the held bar back in the last step (m).
    pub contact: f32,
    pub _pad: u32,
}
}

wgrl_engine::wgsl_struct! {
/// Physical parameters, randomization ranges and reward weights: the one place they are set.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub dt: f32,
    pub half_x_min: f32,
    pub half_x_max: f32,
    pub half_y_min: f32,
    pub half_y_max: f32,
    pub zone_r: f32,
    pub slip_offset: f32,
    pub slip_yaw: f32,
    pub drop_height: f32,
    pub rest_height: f32,
    pub w_stage: f32,
    pub w_success: f32,
    pub w_dense: f32,
    pub w_drop: f32,
    pub sigma_pos: f32,
    pub sigma_rot: f32,
}
}

impl Default for Params {
    fn default() -> Self {
        Self {
            dt: 1.0 / 30.0,
            half_x_min: 0.012,
            half_x_max: 0.02,
            half_y_min: 0.07,
            half_y_max: 0.1,
            zone_r: 0.05,
            slip_offset: 0.015,
            slip_yaw: 0.3,
            drop_height: 0.015,
            rest_height: 0.002,
            w_stage: 1.0,
            w_success: 10.0,
            w_dense: 0.004,
            w_drop: 5.0,
            sigma_pos: 0.1,
            sigma_rot: 0.5,
        }
    }
}

const A: ActionBound = ActionBound { name: "", low: -1.0, high: 1.0 };

pub const SPEC: EnvSpec = EnvSpec {
    name: "handover",
    obs: &[
        "a_tcp_x",
        "a_tcp_y",
        "a_tcp_z",
        "a_tcp_yaw",
        "a_tcp_vx",
        "a_tcp_vy",
        "a_tcp_vz",
        "a_finger_width",
        "a_held",
        "b_tcp_x",
        "b_tcp_y",
        "b_tcp_z",
        "b_tcp_yaw",
        "b_tcp_vx",
        "b_tcp_vy",
        "b_tcp_vz",
        "b_finger_width",
        "b_held",
        "bar_x",
        "bar_y",
        "bar_z",
        "bar_yaw",
        "target_x",
        "target_y",
        "a_site_from_tcp_x",
        "a_site_from_tcp_y",
        "a_site_from_tcp_z",
        "b_site_from_tcp_x",
        "b_site_from_tcp_y",
        "b_site_from_tcp_z",
        "target_from_bar_x",
        "target_from_bar_y",
        "bar_half_x",
        "bar_half_y",
        "bar_half_z",
    ],
    priv_obs: &[
        "leader",
        "handed",
        "follower_offset",
        "bar_half_x",
        "bar_half_y",
        "bar_half_z",
        "stage",
        "a_subgoal_x",
        "a_subgoal_y",
        "a_subgoal_z",
        "a_subgoal_yaw",
        "b_subgoal_x",
        "b_subgoal_y",
        "b_subgoal_z",
        "b_subgoal_yaw",
        "max_stage",
    ],
    actions: &[
        ActionBound { name: "a_vx", ..A },
        ActionBound { name: "a_vy", ..A },
        ActionBound { name: "a_vz", ..A },
        ActionBound { name: "a_yaw_rate", ..A },
        ActionBound { name: "a_gripper", ..A },
        ActionBound { name: "b_vx", ..A },
        ActionBound { name: "b_vy", ..A },
        ActionBound { name: "b_vz", ..A },
        ActionBound { name: "b_yaw_rate", ..A },
        ActionBound { name: "b_gripper", ..A },
    ],
    control_hz: 30.0,
    max_episode_steps: 450,
    state: &[
        StateField::f32s("a.pos", 3),
        StateField::f32("a.yaw"),
        StateField::f32("a.pitch"),
        StateField::f32s("a.vel", 3),
        StateField::f32("a.width"),
        StateField::u32("a.held"),
        StateField::f32s("b.pos", 3),
        StateField::f32("b.yaw"),
        StateField::f32("b.pitch"),
        StateField::f32s("b.vel", 3),
        StateField::f32("b.width"),
        StateField::u32("b.held"),
        StateField::f32s("bar", 3),
        StateField::f32("bar_yaw"),
        StateField::f32("bar_vz"),
        StateField::f32s("grip_a", 3),
        StateField::f32("rel_a"),
        StateField::f32s("grip_b", 3),
        StateField::f32("rel_b"),
        StateField::f32s("half", 3),
        StateField::f32s("zone", 2),
        StateField::f32("zone_r"),
        StateField::u32("leader"),
        StateField::u32("handed"),
        StateField::u32("max_stage"),
        StateField::f32("contact"),
        StateField::u32("_pad"),
    ],
};

/// What a step did besides moving things: whether the bar was dropped, and the table's push.
#[derive(Clone, Copy, Debug, Default)]
struct Events {
    dropped: bool,
    contact: f32,
}

#[derive(Clone, Debug, Default)]
pub struct Handover {
    pub params: Params,
}

/// Where arm `which` (0 A, 1 B) grasps the bar, in the bar's frame: near its own end.
#[inline(always)]
pub fn grasp_site(s: &State, which: u32) -> V3 {
    let y = s.half[1] - GRASP_INSET;
    [0.0, if which == 0 { -y } else { y }, 0.0]
}

impl Handover {
    /// The TCP that holds the bar at `bar`, yaw `bar_yaw` at its own grasp point.
    #[inline(always)]
    fn hand_for(bar: &V3, bar_yaw: f32, grip: &V3) -> V3 {
        add(bar, &mul(&rot(bar_yaw, 0.0), grip))
    }

    /// One physics substep.
    #[inline(always)]
    fn substep(&self, s: &mut State, cmd_a: &Command, cmd_b: &Command, h: f32) -> Events {
        let p = &self.params;
        let mut ev = Events::default();
        let (mut na, mut nb) = (s.a.drive(cmd_a, h), s.b.drive(cmd_b, h));
        let held_before = s.leader != LEADER_NONE;
        // Opening releases.
        if s.a.held == 1 && !cmd_a.close {
            na.held = 0;
        }
        if s.b.held == 1 && !cmd_b.close {
            nb.held = 0;
        }
        if na.held == 0 {
            na.width = s.a.fingers(cmd_a.close, 0.0, h);
        }
        if nb.held == 0 {
            nb.width = s.b.fingers(cmd_b.close, 0.0, h);
        }
        // The leader: the first holder; when it lets go, the other if it still holds.
        s.leader = if s.leader == LEADER_A && na.held == 1 {
            LEADER_A
        } else if s.leader == LEADER_B && nb.held == 1 {
            LEADER_B
        } else if na.held == 1 {
            LEADER_A
        } else if nb.held == 1 {
            LEADER_B
        } else {
            LEADER_NONE
        };
        if s.leader != LEADER_NONE {
            // The bar follows its leader, stopped by the table; the leader with it.
            let lead_a = s.leader == LEADER_A;
            let (lead, grip, rel) = if lead_a { (&mut na, s.grip_a, s.rel_a) } else { (&mut nb, s.grip_b, s.rel_b) };
            let yaw = lead.yaw + rel;
            let mut bar = sub(&lead.pos, &mul(&rot(yaw, 0.0), &grip));
            let lift = (s.half[2] - bar[2]).max(0.0);
            bar[2] += lift;
            lead.pos[2] += lift;
            if lift > 0.0 {
                lead.vel[2] = 0.0;
            }
            ev.contact = lift;
            s.bar = bar;
            s.bar_yaw = yaw;
            s.bar_vz = 0.0;
            // The follower's compliant grasp slips if its hand strays too far.
            let follower = if lead_a { &mut nb } else { &mut na };
            let (fgrip, frel) = if lead_a { (s.grip_b, s.rel_b) } else { (s.grip_a, s.rel_a) };
            if follower.held == 1 {
                let off = norm(&sub(&follower.pos, &Self::hand_for(&s.bar, s.bar_yaw, &fgrip)));
                let twist = (follower.yaw + frel - s.bar_yaw).abs();
                if off > p.slip_offset || twist > p.slip_yaw {
                    follower.held = 0;
                    follower.width = if lead_a { s.b.fingers(true, 0.0, h) } else { s.a.fingers(true, 0.0, h) };
                }
            }
        } else {
            // A free bar falls onto the table; let go above it, it is dropped.
            if held_before && s.bar[2] - s.half[2] > p.drop_height {
                ev.dropped = true;
            }
            s.bar_vz -= GRAVITY * h;
            let z = s.bar[2] + s.bar_vz * h;
            if z < s.half[2] {
                s.bar[2] = s.half[2];
                s.bar_vz = 0.0;
            } else {
                s.bar[2] = z;
            }
        }
        // Closing fingers grasp the bar they reach (A first, so A leads a simultaneous grasp).
        let bar_rot = rot(s.bar_yaw, 0.0);
        for which in 0..2u32 {
            let (arm, prev, close) =
                if which == 0 { (&mut na, &s.a, cmd_a.close) } else { (&mut nb, &s.b, cmd_b.close) };
            if !close || prev.held == 1 || arm.held == 1 {
                continue;
            }
            let r = arm.rot();
            let g = arm::grip(&r, &arm.pos, &s.bar, &bar_rot, &s.half);
            if g.graspable && prev.width >= g.width && arm.width <= g.width {
                arm.held = 1;
                arm.width = g.held_width;
                // The fingers centre the hand on the bar.
                arm.pos = add(&arm.pos, &scale(&[r[0][0], r[1][0], r[2][0]], g.local[0]));
                let grip = mul_t(&bar_rot, &sub(&arm.pos, &s.bar));
                let rel = nearest_half(s.bar_yaw - arm.yaw, 0.0);
                if which == 0 {
                    s.grip_a = grip;
                    s.rel_a = rel;
                } else {
                    s.grip_b = grip;
                    s.rel_b = rel;
                }
                if s.leader == LEADER_NONE {
                    s.leader = which + 1;
                }
            }
        }
        if na.held == 1 && nb.held == 1 {
            s.handed = 1;
        }
        s.a = na;
        s.b = nb;
        ev
    }

    /// The stage a state is in (module docs).
    #[inline(always)]
    pub fn stage(&self, s: &State) -> u32 {
        if s.a.held == 1 && s.b.held == 1 {
            STAGE_BOTH
        } else if s.handed == 1 {
            STAGE_PLACE
        } else if s.a.held == 1 {
            STAGE_CARRY
        } else {
            STAGE_REACH
        }
    }

    /// Resting on the table, let go by both.
    #[inline(always)]
    pub fn resting(&self, s: &State) -> bool {
        s.leader == LEADER_NONE && s.bar_vz == 0.0 && s.bar[2] - s.half[2] <= self.params.rest_height
    }

    /// The success rule (module docs), written once.
    #[inline(always)]
    pub fn success(&self, s: &State) -> bool {
        let (dx, dy) = (s.bar[0] - s.zone[0], s.bar[1] - s.zone[1]);
        s.handed == 1 && self.resting(s) && (dx * dx + dy * dy).sqrt() <= s.zone_r
    }

    /// The bar's pose (centre, yaw) at the end of `stage`: on the table for reaching, at the
    /// handover zone for carrying and handing over, in the target zone for placing.
    fn bar_goal(s: &State, stage: u32) -> (V3, f32) {
        if stage == STAGE_REACH {
            (s.bar, s.bar_yaw)
        } else if stage == STAGE_PLACE {
            ([s.zone[0], s.zone[1], s.half[2]], 0.0)
        } else {
            (HANDOVER, 0.0)
        }
    }

    /// The end-effector sub-goals (position, yaw) of A and B for `stage`: the active arm where
    /// it holds (or will hold) the bar in the bar's goal pose, the other waiting at home (B
    /// above its grasp site while A carries).
    pub fn subgoals(&self, s: &State, stage: u32) -> [(V3, f32); 2] {
        let (bar, yaw) = Self::bar_goal(s, stage);
        let site = |which: u32| {
            let (arm, grip) = if which == 0 { (&s.a, &s.grip_a) } else { (&s.b, &s.grip_b) };
            let grip = if arm.held == 1 { *grip } else { grasp_site(s, which) };
            (Self::hand_for(&bar, yaw, &grip), nearest_half(yaw, arm.yaw))
        };
        let home = |p: V3| (p, 0.0);
        match stage {
            STAGE_REACH => [site(0), home(HOME_B)],
            STAGE_CARRY => {
                let (b, yaw_b) = site(1);
                [site(0), ([b[0], b[1], b[2] + 0.04], yaw_b)]
            }
            STAGE_BOTH => [home(HOME_A), site(1)],
            _ => [home(HOME_A), site(1)],
        }
    }

    #[inline(always)]
    fn step_one(&self, s: &mut State, a: &[f32]) -> (StepResult, u32, [(V3, f32); 2]) {
        let p = &self.params;
        let cmd_a = Command::from_yaw_arm_action(&a[0..5]);
        let cmd_b = Command::from_yaw_arm_action(&a[5..10]);
        let h = p.dt / SUBSTEPS as f32;
        let (mut dropped, mut contact) = (false, 0.0);
        for _ in 0..SUBSTEPS {
            let ev = self.substep(s, &cmd_a, &cmd_b, h);
            dropped |= ev.dropped;
            contact += ev.contact;
        }
        s.contact = contact;
        let stage = self.stage(s);
        let new_stages = stage.saturating_sub(s.max_stage);
        s.max_stage = s.max_stage.max(stage);
        let success = self.success(s);
        let goals = self.subgoals(s, stage);
        let mut dense = 0.0;
        for (arm, (goal, gyaw)) in [&s.a, &s.b].into_iter().zip(goals) {
            dense += 0.5 * arm::pose_reward(&arm.pos, &arm.rot(), &goal, &rot(gyaw, 0.0), p.sigma_pos, p.sigma_rot);
        }
        let reward = p.w_stage * new_stages as f32 + if success { p.w_success } else { 0.0 } + p.w_dense * dense
            - if dropped { p.w_drop } else { 0.0 };
        (StepResult { reward, terminated: success || dropped, truncated: false, success }, stage, goals)
    }

    /// The follower's offset from its grasp point (0 without one).
    fn follower_offset(s: &State) -> f32 {
        if s.a.held == 1 && s.b.held == 1 {
            let (arm, grip) = if s.leader == LEADER_A { (&s.b, &s.grip_b) } else { (&s.a, &s.grip_a) };
            norm(&sub(&arm.pos, &Self::hand_for(&s.bar, s.bar_yaw, grip)))
        } else {
            0.0
        }
    }

    #[inline(always)]
    fn observe_at(&self, s: &State, stage: u32, goals: [(V3, f32); 2], obs: &mut [f32], priv_obs: &mut [f32]) {
        for (k, arm) in [&s.a, &s.b].into_iter().enumerate() {
            obs[9 * k..9 * k + 9].copy_from_slice(&arm.observation());
        }
        obs[18..24].copy_from_slice(&[s.bar[0], s.bar[1], s.bar[2], s.bar_yaw, s.zone[0], s.zone[1]]);
        for (k, arm) in [&s.a, &s.b].into_iter().enumerate() {
            let site = sub(&Self::hand_for(&s.bar, s.bar_yaw, &grasp_site(s, k as u32)), &arm.pos);
            obs[24 + 3 * k..27 + 3 * k].copy_from_slice(&site);
        }
        obs[30..35].copy_from_slice(&[s.zone[0] - s.bar[0], s.zone[1] - s.bar[1], s.half[0], s.half[1], s.half[2]]);
        let [(ga, ya), (gb, yb)] = goals;
        priv_obs.copy_from_slice(&[
            s.leader as f32,
            s.handed as f32,
            Self::follower_offset(s),
            s.half[0],
            s.half[1],
            s.half[2],
            stage as f32,
            ga[0],
            ga[1],
            ga[2],
            ya,
            gb[0],
            gb[1],
            gb[2],
            yb,
            s.max_stage as f32,
        ]);
    }

    /// Reach and grasp arm `which`'s site of the bar where it is: above it until lined up, then
    /// down, then close (and open again after a failed grasp). Returns (goal, yaw, close).
    fn reach(s: &State, which: u32) -> (V3, f32, bool) {
        let arm = if which == 0 { &s.a } else { &s.b };
        let site = Self::hand_for(&s.bar, s.bar_yaw, &grasp_site(s, which));
        let yaw = nearest_half(s.bar_yaw, arm.yaw);
        let (goal, close) = arm::approach(arm, &site, yaw, 2.0 * s.half[0]);
        (goal, yaw, close)
    }
}

impl Env for Handover {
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
        include_str!("../../shaders/envs/handover.wgsl")
    }
    fn wgsl_consts(&self, out: &mut Preamble) {
        crate::arm::declare_consts(out);
        declare_consts(out);
    }

    fn reset(&self, d: &mut Draws) -> State {
        let p = &self.params;
        let half_x = d.uniform(p.half_x_min, p.half_x_max);
        let half = [half_x, d.uniform(p.half_y_min, p.half_y_max), half_x];
        let bar = [d.uniform(-0.1, 0.1), d.uniform(-0.25, -0.15), half[2]];
        let bar_yaw = d.uniform(-0.3, 0.3);
        let zone = [d.uniform(-0.1, 0.1), d.uniform(0.15, 0.25)];
        let a =
            Arm::at(add(&HOME_A, &[d.uniform(-0.03, 0.03), d.uniform(-0.03, 0.03), d.uniform(-0.03, 0.03)]), 0.0, 0.0);
        let b =
            Arm::at(add(&HOME_B, &[d.uniform(-0.03, 0.03), d.uniform(-0.03, 0.03), d.uniform(-0.03, 0.03)]), 0.0, 0.0);
        State { a, b, bar, bar_yaw, half, zone, zone_r: p.zone_r, ..Default::default() }
    }

    fn observe(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        let stage = self.stage(s);
        self.observe_at(s, stage, self.subgoals(s, stage), obs, priv_obs);
    }

    #[inline(always)]
    fn step_block(&self, block: Block<'_>) {
        step_lanes(self, block, |s, a, obs, priv_obs| {
            let (r, stage, goals) = self.step_one(s, a);
            self.observe_at(s, stage, goals, obs, priv_obs);
            r
        });
    }

    /// A grasps its end of the bar and carries it to the handover zone while B waits above its
    /// end; B grasps; A lets go and goes home; B carries the bar over the target, lowers it and
    /// lets go. If the bar is left on the table after the handover, B picks it up again.
    fn expert(&self, s: &State, noise: f32, d: &mut Draws, action: &mut [f32]) {
        let stage = self.stage(s);
        let (ga, gb);
        match stage {
            STAGE_REACH => {
                ga = Self::reach(s, 0);
                gb = (HOME_B, 0.0, false);
            }
            STAGE_CARRY => {
                let goals = self.subgoals(s, STAGE_CARRY);
                let (dx, dy, dz) = (s.bar[0] - HANDOVER[0], s.bar[1] - HANDOVER[1], s.bar[2] - HANDOVER[2]);
                // B waits at its end as far as the bar is from the handover pose (tolerances
                // 1 cm and 0.05 rad), and reaches as it arrives.
                let miss = ((dx * dx + dy * dy + dz * dz).sqrt() / 0.01).max(s.bar_yaw.abs() / 0.05);
                let wait = arm::held_back(miss);
                ga = (goals[0].0, goals[0].1, true);
                let (goal, yaw, close) = Self::reach(s, 1);
                gb = (
                    add(&goal, &scale(&sub(&goals[1].0, &goal), wait)),
                    yaw + wait * (goals[1].1 - yaw),
                    close && miss < 1.0,
                );
            }
            STAGE_BOTH => {
                // A lets go first and backs up; B holds still.
                ga = (add(&s.a.pos, &[0.0, 0.0, 0.01]), s.a.yaw, false);
                gb = (s.b.pos, s.b.yaw, true);
            }
            _ => {
                if s.b.held == 1 {
                    let (bar, _) = Self::bar_goal(s, STAGE_PLACE);
                    let (dx, dy) = (s.bar[0] - bar[0], s.bar[1] - bar[1]);
                    // Carried 6 cm high, lowered as it comes within 4 cm of the target's centre
                    // (continuously; the zone's radius is 5 cm), pressed onto the table within
                    // 2 cm, and let go there once it is down (a drop is a release above 1.5 cm).
                    let off = (dx * dx + dy * dy).sqrt();
                    let lift = 0.06 * clip((off - 0.02) / 0.02, 0.0, 1.0) - 0.005;
                    let hand = Self::hand_for(&[bar[0], bar[1], bar[2] + lift], 0.0, &s.grip_b);
                    let down = off < 0.02 && s.bar[2] - s.half[2] < 0.005;
                    gb = (hand, nearest_half(0.0 - s.rel_b, s.b.yaw), !down);
                } else {
                    gb = Self::reach(s, 1);
                }
                ga = (HOME_A, 0.0, false);
            }
        }
        arm::steer(&s.a, &ga.0, ga.1, 0.0, ga.2, false, noise, d, &mut action[0..5]);
        arm::steer(&s.b, &gb.0, gb.1, 0.0, gb.2, false, noise, d, &mut action[5..10]);
    }

    /// The table, the target zone (a green disc), the bar and both grippers (A blue, B green).
    fn scene(&self, s: &State, out: &mut Vec<Primitive>) {
        out.push(Primitive::cuboid([0.0, 0.0, -0.02], IDENTITY, [0.4, 0.4, 0.02], colors::TABLE));
        out.push(Primitive::cylinder([s.zone[0], s.zone[1], 0.001], IDENTITY, s.zone_r, 0.001, colors::GOAL));
        out.push(Primitive::cuboid(s.bar, scene::yaw_pitch(s.bar_yaw, 0.0), s.half, colors::OBJECT));
        arm::scene(&s.a, colors::ROBOT, out);
        arm::scene(&s.b, colors::ROBOT_B, out);
    }

    /// Both arms' ranges, and the bar on or above the table, inside the workspace's footprint.
    fn invariant(&self, s: &State) -> Result<(), String> {
        s.a.invariant().map_err(|e| format!("arm A: {e}"))?;
        s.b.invariant().map_err(|e| format!("arm B: {e}"))?;
        arm::object_invariant("bar", &s.bar)
    }

    fn camera(&self, s: &State, view: View) -> Option<Camera> {
        Some(match view {
            View::Third => Camera::looking([0.7, 0.0, 0.45], [0.0, 0.0, 0.08]),
            View::Wrist => arm::wrist_camera(&s.a),
        })
    }
}
