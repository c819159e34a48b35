//! `nav`: differential-drive goal navigation in the spirit of LiReN ([LiReN]).
//!
//! A unicycle robot (disc of radius 0.2 m) in a 10 m x 10 m walled arena with 3-8 randomized
//! obstacles (circles and rotated boxes) and two keepout zones, driving to a goal pose.
//! - action: commanded linear velocity v ∈ [-0.3, 1.0] m/s and angular velocity ω ∈ [-1.5, 1.5]
//!   rad/s, reached under acceleration limits (2 m/s², 4 rad/s²); control at 10 Hz.
//! - obs (22): 16 range rays over 360° (distance from the robot centre / 4 m range, 1 = nothing),
//!   the goal position in the robot frame, cos/sin of the goal heading relative to the robot's,
//!   and the robot's own v and ω.
//! - privileged obs (4, critic only): goal vector in the world frame, distance from the robot's
//!   surface to the nearest obstacle or wall, depth inside a keepout zone.
//! - reward (weights in [`Params::default`]): speed made good toward the goal
//!   (‖s−g‖ − ‖s′−g‖), minus a collision penalty, minus a penalty per step inside a keepout.
//! - collision: pseudo-reset as on the real robot: the robot is put back at its last free pose
//!   with zero velocity, the episode continues, and `collisions` counts it.
//! - success (terminates the episode): within 0.75 m and 45° of the goal pose. Truncated at
//!   300 steps (30 s).
//!
//! The CPU step casts rays and measures clearance with parry2d; the WGSL kernel has its own
//! geometry (`shaders/common/geometry.wgsl`), held against parry by the tests.

pub mod plan;

use parry2d::na::{Point2, Vector2};
use parry2d::query::{PointQuery, Ray, RayCast};
use parry2d::shape::{Ball, Cuboid};
use wgrl_engine::math::{angle_normalize, clip, sincos};
use wgrl_engine::rng::Draws;
use wgrl_engine::scene::{self, colors, IDENTITY};
use wgrl_engine::{
    step_lanes, ActionBound, Block, Camera, Env, EnvSpec, Preamble, Primitive, Shape, StateField, StepResult, View,
};

wgrl_engine::wgsl_consts! {
    fn declare_consts("") {
        pub const RAYS: usize = 16;
        pub const MAX_OBSTACLES: usize = 8;
        pub const KEEPOUTS: usize = 2;
        /// Tries of the rejection sampling of the start and goal poses.
        const POSE_TRIES: u32 = 16;
        pub const KIND_NONE: u32 = 0;
        pub const KIND_CIRCLE: u32 = 1;
        pub const KIND_BOX: u32 = 2;
        const V_MIN: f32 = -0.3;
        const V_MAX: f32 = 1.0;
        const W_MAX: f32 = 1.5;
        /// Draws of a site's layout: keyed by the site seed alone, so every env and episode
        /// shares it.
        pub const STREAM_SITE: u32 = 0x5349_5445; // "SITE"
        /// Nodes per side of a site's goal graph, at most (its walk's visited set is 8 words).
        pub const GRID_MAX: u32 = 16;
        /// Coverage cells per side of the arena (one bit each: 0.625 m cells in 10 m).
        pub const COVER: u32 = 16;
        /// Words of the coverage bitmap: bit c % 32 of word c / 32 is cell c = y * COVER + x.
        pub const COVER_WORDS: usize = (COVER * COVER / 32) as usize;
    }
}

wgrl_engine::wgsl_struct! {
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct State {
    pub x: f32,
    pub y: f32,
    pub heading: f32,
    pub v: f32,
    pub w: f32,
    pub goal_x: f32,
    pub goal_y: f32,
    pub goal_heading: f32,
    pub collisions: u32,
    pub _pad: u32,
    /// KIND_NONE, KIND_CIRCLE or KIND_BOX per obstacle slot.
    pub ob_kind: [u32; MAX_OBSTACLES],
    pub ob_x: [f32; MAX_OBSTACLES],
    pub ob_y: [f32; MAX_OBSTACLES],
    /// Radius of a circle, half extent along the box's own x axis.
    pub ob_a: [f32; MAX_OBSTACLES],
    /// Half extent along the box's own y axis (unused by circles).
    pub ob_b: [f32; MAX_OBSTACLES],
    /// cos and sin of the box's rotation.
    pub ob_c: [f32; MAX_OBSTACLES],
    pub ob_s: [f32; MAX_OBSTACLES],
    pub keep_x: [f32; KEEPOUTS],
    pub keep_y: [f32; KEEPOUTS],
    pub keep_r: [f32; KEEPOUTS],
    // The deployment's supervisor (zero unless `Params::deploy`), carried across episodes.
    pub dock_x: f32,
    pub dock_y: f32,
    pub dock_heading: f32,
    /// Charge left, 1 full; drains with distance driven.
    pub battery: f32,
    /// Nearest the robot has come to this goal, and the steps since it last came nearer.
    pub best_dist: f32,
    pub since_progress: u32,
    /// Goals failed in a row (stuck or timed out); at `help_after` the robot calls for help.
    pub fail_streak: u32,
    /// 1 while the goal is the dock.
    pub docking: u32,
    /// Event counts since the deployment began.
    pub goals_reached: u32,
    pub stuck: u32,
    pub help_calls: u32,
    pub dock_visits: u32,
    pub keepout_resets: u32,
    pub crashes: u32,
    /// Coverage: the cells of a COVER x COVER grid over the arena (a bit each, COVER_WORDS)
    /// the robot's centre has been in.
    pub visited: [u32; COVER_WORDS],
}
}

wgrl_engine::wgsl_struct! {
/// An obstacle of a floor plan (`Params::plan_obstacles`), as a state slot holds it.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PlanObstacle {
    pub kind: u32,
    pub x: f32,
    pub y: f32,
    pub a: f32,
    pub b: f32,
    pub c: f32,
    pub s: f32,
    pub _pad: f32,
}
}

wgrl_engine::wgsl_struct! {
/// A keepout zone of a floor plan (radius 0: none).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PlanZone {
    pub x: f32,
    pub y: f32,
    pub r: f32,
    pub _pad: f32,
}
}

wgrl_engine::wgsl_struct! {
/// A floor plan's charging dock; `given` 0 where the plan has none (then it is drawn).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PlanPose {
    pub x: f32,
    pub y: f32,
    pub heading: f32,
    pub given: u32,
}
}

wgrl_engine::wgsl_struct! {
/// Physical parameters, randomization ranges and reward weights: the one place they are set.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub arena_half: f32,
    pub robot_radius: f32,
    pub max_range: f32,
    pub dt: f32,
    pub acc_v: f32,
    pub acc_w: f32,
    pub goal_radius: f32,
    /// cos of the goal heading tolerance.
    pub goal_cos_tol: f32,
    pub min_obstacles: u32,
    pub max_obstacles: u32,
    pub circle_r_min: f32,
    pub circle_r_max: f32,
    pub box_half_min: f32,
    pub box_half_max: f32,
    pub keep_r_min: f32,
    pub keep_r_max: f32,
    /// Free space required around sampled start and goal positions, beyond the robot radius.
    pub spawn_margin: f32,
    pub min_goal_dist: f32,
    pub w_progress: f32,
    pub w_collision: f32,
    pub w_keepout: f32,
    /// 0: a new random arena every episode. Otherwise a site: the layout (obstacles, keepouts,
    /// a charging dock) drawn from this seed, the same in every env and episode; starts and
    /// goals are nodes of its goal graph.
    pub site_seed: u32,
    /// 1: deployed at the site, reset-free under the autonomy supervisor ([LiReN] §4.2).
    pub deploy: u32,
    /// 1: obstacle 0 is not seen by the rays (collisions still stop the robot).
    pub unseen_obstacle: u32,
    /// Spacing of the goal graph's nodes, a square grid over the free space.
    pub graph_spacing: f32,
    /// A proposed goal lies this far along the graph, and on average `goal_ahead_mean` more
    /// (an exponential offset, in whole hops), at most `goal_ahead_max`.
    pub goal_ahead_min: f32,
    pub goal_ahead_mean: f32,
    pub goal_ahead_max: f32,
    /// Steps without coming `progress_eps` nearer the goal after which the robot is stuck.
    pub stuck_steps: u32,
    pub progress_eps: f32,
    /// Failed goals in a row that make a call for help.
    pub help_after: u32,
    /// Charge used per metre driven, and the charge below which the next goal is the dock.
    pub battery_per_m: f32,
    pub battery_low: f32,
    /// 1: the site's layout is the floor plan below (`plan=FILE`, [`Nav::set_text_param`]),
    /// not drawn. Not a parameter by name: only a plan file sets it and the plan.
    pub _plan: u32,
    pub _pad1: f32,
    pub _pad2: f32,
    // The floor plan, in the uniform (16-byte aligned: the fields above are 36 words).
    pub plan_obstacles: [PlanObstacle; MAX_OBSTACLES],
    pub plan_keepouts: [PlanZone; KEEPOUTS],
    pub plan_dock: PlanPose,
}
}

impl Default for Params {
    fn default() -> Self {
        Self {
            arena_half: 5.0,
            robot_radius: 0.2,
            max_range: 4.0,
            dt: 0.1,
            acc_v: 2.0,
            acc_w: 4.0,
            goal_radius: 0.75,
            goal_cos_tol: std::f32::consts::FRAC_1_SQRT_2,
            min_obstacles: 3,
            max_obstacles: MAX_OBSTACLES as u32,
            circle_r_min: 0.25,
            circle_r_max: 0.7,
            box_half_min: 0.2,
            box_half_max: 0.8,
            keep_r_min: 0.4,
            keep_r_max: 0.8,
            spawn_margin: 0.15,
            min_goal_dist: 3.0,
            w_progress: 1.0,
            w_collision: 1.0,
            w_keepout: 0.2,
            site_seed: 0,
            deploy: 0,
            unseen_obstacle: 0,
            graph_spacing: 1.0,
            goal_ahead_min: 10.0,
            goal_ahead_mean: 5.0,
            goal_ahead_max: 20.0,
            stuck_steps: 100,
            progress_eps: 0.05,
            help_after: 10,
            battery_per_m: 0.002,
            battery_low: 0.25,
            _plan: 0,
            _pad1: 0.0,
            _pad2: 0.0,
            plan_obstacles: [PlanObstacle::default(); MAX_OBSTACLES],
            plan_keepouts: [PlanZone::default(); KEEPOUTS],
            plan_dock: PlanPose::default(),
        }
    }
}

/// Where the goal sits in the observation (its position in the robot frame, then cos and sin of
/// its heading relative to the robot's) and in the privileged observation (its vector from the
/// robot, world axes): what hindsight relabeling rewrites.
pub const OBS_GOAL: usize = RAYS;
pub const OBS_GOAL_HEADING: usize = RAYS + 2;
pub const PRIV_GOAL: usize = 0;

pub const SPEC: EnvSpec = EnvSpec {
    name: "nav",
    obs: &[
        "ray_0",
        "ray_1",
        "ray_2",
        "ray_3",
        "ray_4",
        "ray_5",
        "ray_6",
        "ray_7",
        "ray_8",
        "ray_9",
        "ray_10",
        "ray_11",
        "ray_12",
        "ray_13",
        "ray_14",
        "ray_15",
        "goal_x_robot",
        "goal_y_robot",
        "goal_heading_cos",
        "goal_heading_sin",
        "v",
        "w",
    ],
    priv_obs: &["goal_dx_world", "goal_dy_world", "clearance", "keepout_depth"],
    actions: &[ActionBound { name: "v", low: V_MIN, high: V_MAX }, ActionBound { name: "w", low: -W_MAX, high: W_MAX }],
    control_hz: 10.0,
    max_episode_steps: 300,
    state: &[
        StateField::f32("x"),
        StateField::f32("y"),
        StateField::f32("heading"),
        StateField::f32("v"),
        StateField::f32("w"),
        StateField::f32("goal_x"),
        StateField::f32("goal_y"),
        StateField::f32("goal_heading"),
        StateField::u32("collisions"),
        StateField::u32("_pad"),
        StateField::u32s("ob_kind", MAX_OBSTACLES),
        StateField::f32s("ob_x", MAX_OBSTACLES),
        StateField::f32s("ob_y", MAX_OBSTACLES),
        StateField::f32s("ob_a", MAX_OBSTACLES),
        StateField::f32s("ob_b", MAX_OBSTACLES),
        StateField::f32s("ob_c", MAX_OBSTACLES),
        StateField::f32s("ob_s", MAX_OBSTACLES),
        StateField::f32s("keep_x", KEEPOUTS),
        StateField::f32s("keep_y", KEEPOUTS),
        StateField::f32s("keep_r", KEEPOUTS),
        StateField::f32("dock_x"),
        StateField::f32("dock_y"),
        StateField::f32("dock_heading"),
        StateField::f32("battery"),
        StateField::f32("best_dist"),
        StateField::u32("since_progress"),
        StateField::u32("fail_streak"),
        StateField::u32("docking"),
        StateField::u32("goals_reached"),
        StateField::u32("stuck"),
        StateField::u32("help_calls"),
        StateField::u32("dock_visits"),
        StateField::u32("keepout_resets"),
        StateField::u32("crashes"),
        StateField::u32s("visited", COVER_WORDS),
    ],
};

#[derive(Clone, Debug)]
pub struct Nav {
    pub params: Params,
    /// Unit direction of each ray in the robot frame (from the shared sincos, as in WGSL).
    ray_dirs: [(f32, f32); RAYS],
}

impl Default for Nav {
    fn default() -> Self {
        Self::new(Params::default())
    }
}

/// Obstacle `k` as a parry shape query in its own frame: the point or ray is moved there first.
#[inline(always)]
fn to_local(s: &State, k: usize, px: f32, py: f32) -> (f32, f32) {
    let (dx, dy) = (px - s.ob_x[k], py - s.ob_y[k]);
    (s.ob_c[k] * dx + s.ob_s[k] * dy, -s.ob_s[k] * dx + s.ob_c[k] * dy)
}

/// Node (i, j)'s neighbour in direction `k` of the goal graph: +x, +y, −x, −y (off the grid,
/// a coordinate wraps past any side).
#[inline(always)]
fn neighbour(i: u32, j: u32, k: u32) -> (u32, u32) {
    match k {
        0 => (i + 1, j),
        1 => (i, j + 1),
        2 => (i.wrapping_sub(1), j),
        _ => (i, j.wrapping_sub(1)),
    }
}

/// Radius of a circle around obstacle `k` that holds all of it.
#[inline(always)]
fn bounding_radius(s: &State, k: usize) -> f32 {
    if s.ob_kind[k] == KIND_CIRCLE {
        s.ob_a[k]
    } else {
        (s.ob_a[k] * s.ob_a[k] + s.ob_b[k] * s.ob_b[k]).sqrt()
    }
}

/// Signed distance from point (x, y) to obstacle `k`'s surface (negative inside; MAX if empty).
/// parry's non-solid point query is signed: negative inside the shape.
#[inline(always)]
fn obstacle_distance(s: &State, k: usize, x: f32, y: f32) -> f32 {
    match s.ob_kind[k] {
        KIND_CIRCLE => Ball::new(s.ob_a[k]).distance_to_local_point(&Point2::new(x - s.ob_x[k], y - s.ob_y[k]), false),
        KIND_BOX => {
            let (lx, ly) = to_local(s, k, x, y);
            Cuboid::new(Vector2::new(s.ob_a[k], s.ob_b[k])).distance_to_local_point(&Point2::new(lx, ly), false)
        }
        _ => f32::MAX,
    }
}

impl Nav {
    pub fn new(params: Params) -> Self {
        let ray_dirs = std::array::from_fn(|k| {
            let (s, c) = sincos(k as f32 * (std::f32::consts::TAU / RAYS as f32));
            (c, s)
        });
        Self { params, ray_dirs }
    }

    /// Distance from point (x, y) to the nearest obstacle surface or wall (negative inside).
    #[inline(always)]
    pub fn clearance(&self, s: &State, x: f32, y: f32) -> f32 {
        let a = self.params.arena_half;
        let mut d = (a - x.abs()).min(a - y.abs());
        for k in 0..MAX_OBSTACLES {
            // Ask parry only about obstacles whose bounding circle is nearer than the best so far.
            let (rx, ry) = (s.ob_x[k] - x, s.ob_y[k] - y);
            let reach = d + bounding_radius(s, k);
            if s.ob_kind[k] != KIND_NONE && rx * rx + ry * ry < reach * reach {
                d = d.min(obstacle_distance(s, k, x, y));
            }
        }
        d
    }

    /// Depth of (x, y) inside the deepest keepout zone (negative outside; MIN without zones).
    #[inline(always)]
    fn keepout_depth(&self, s: &State, x: f32, y: f32) -> f32 {
        let mut depth = f32::MIN;
        for z in 0..KEEPOUTS {
            let (dx, dy) = (x - s.keep_x[z], y - s.keep_y[z]);
            if s.keep_r[z] > 0.0 {
                depth = depth.max(s.keep_r[z] - (dx * dx + dy * dy).sqrt());
            }
        }
        depth
    }

    /// The ray fan of a robot whose heading has sine `sh` and cosine `ch`: world (dx, dy) per ray.
    #[inline(always)]
    fn ray_fan(&self, sh: f32, ch: f32) -> ([f32; RAYS], [f32; RAYS]) {
        let (mut dx, mut dy) = ([0.0; RAYS], [0.0; RAYS]);
        for (k, &(ux, uy)) in self.ray_dirs.iter().enumerate() {
            dx[k] = ch * ux - sh * uy;
            dy[k] = sh * ux + ch * uy;
        }
        (dx, dy)
    }

    /// Distance from the robot along each unit ray (dx[k], dy[k]) to the first obstacle or wall,
    /// capped at the sensor range. Obstacle-major, so the per-ray culling loops vectorize and
    /// parry is asked only about rays that can hit.
    #[inline(always)]
    pub fn cast_rays(&self, s: &State, dx: &[f32; RAYS], dy: &[f32; RAYS]) -> [f32; RAYS] {
        let p = &self.params;
        let (a, ox, oy) = (p.arena_half, s.x, s.y);
        // Walls: the exit from the arena's inside, analytically (as in WGSL).
        let mut t = [0.0f32; RAYS];
        for k in 0..RAYS {
            let tx = if dx[k] > 0.0 {
                (a - ox) / dx[k]
            } else if dx[k] < 0.0 {
                (-a - ox) / dx[k]
            } else {
                f32::MAX
            };
            let ty = if dy[k] > 0.0 {
                (a - oy) / dy[k]
            } else if dy[k] < 0.0 {
                (-a - oy) / dy[k]
            } else {
                f32::MAX
            };
            t[k] = p.max_range.min(tx).min(ty).max(0.0);
        }
        for k in 0..MAX_OBSTACLES {
            if s.ob_kind[k] == KIND_NONE || (k == 0 && p.unseen_obstacle != 0) {
                continue;
            }
            let (rx, ry) = (s.ob_x[k] - ox, s.ob_y[k] - oy);
            // A circle around the obstacle bounds where rays can hit it.
            let bound = bounding_radius(s, k);
            if rx * rx + ry * ry > (p.max_range + bound) * (p.max_range + bound) {
                continue;
            }
            let mut hits = 0u32;
            for r in 0..RAYS {
                let along = rx * dx[r] + ry * dy[r];
                let across = rx * dy[r] - ry * dx[r];
                hits |= ((along >= -bound && across.abs() <= bound && along - bound <= t[r]) as u32) << r;
            }
            // The ray origin in the obstacle's own frame (used by boxes).
            let (lx, ly) = to_local(s, k, ox, oy);
            while hits != 0 {
                let r = hits.trailing_zeros() as usize;
                hits &= hits - 1;
                let hit = match s.ob_kind[k] {
                    KIND_CIRCLE => {
                        let ray = Ray::new(Point2::new(-rx, -ry), Vector2::new(dx[r], dy[r]));
                        Ball::new(s.ob_a[k]).cast_local_ray(&ray, t[r], true)
                    }
                    _ => {
                        let (c, sn) = (s.ob_c[k], s.ob_s[k]);
                        let ray = Ray::new(
                            Point2::new(lx, ly),
                            Vector2::new(c * dx[r] + sn * dy[r], -sn * dx[r] + c * dy[r]),
                        );
                        Cuboid::new(Vector2::new(s.ob_a[k], s.ob_b[k])).cast_local_ray(&ray, t[r], true)
                    }
                };
                if let Some(h) = hit {
                    t[r] = t[r].min(h);
                }
            }
        }
        t
    }

    /// Obstacles and keepout zones, from `d` (an episode's draws, or a site's).
    fn draw_layout(&self, s: &mut State, d: &mut Draws) {
        let p = &self.params;
        let inner = p.arena_half - 0.5;
        let span = p.max_obstacles - p.min_obstacles + 1;
        let count = p.min_obstacles + d.u32() % span;
        for k in 0..MAX_OBSTACLES {
            // Six draws per slot whatever it holds, so slot k's draws do not depend on others.
            let is_box = d.uniform(0.0, 1.0) < 0.5;
            let x = d.uniform(-inner, inner);
            let y = d.uniform(-inner, inner);
            let ua = d.uniform(0.0, 1.0);
            let ub = d.uniform(0.0, 1.0);
            let (sn, cs) = sincos(d.uniform(-std::f32::consts::PI, std::f32::consts::PI));
            s.ob_kind[k] = if (k as u32) >= count {
                KIND_NONE
            } else if is_box {
                KIND_BOX
            } else {
                KIND_CIRCLE
            };
            s.ob_x[k] = x;
            s.ob_y[k] = y;
            if is_box {
                s.ob_a[k] = p.box_half_min + (p.box_half_max - p.box_half_min) * ua;
                s.ob_b[k] = p.box_half_min + (p.box_half_max - p.box_half_min) * ub;
                s.ob_c[k] = cs;
                s.ob_s[k] = sn;
            } else {
                s.ob_a[k] = p.circle_r_min + (p.circle_r_max - p.circle_r_min) * ua;
                s.ob_b[k] = 0.0;
                s.ob_c[k] = 1.0;
                s.ob_s[k] = 0.0;
            }
        }
        for z in 0..KEEPOUTS {
            s.keep_x[z] = d.uniform(-inner, inner);
            s.keep_y[z] = d.uniform(-inner, inner);
            s.keep_r[z] = d.uniform(p.keep_r_min, p.keep_r_max);
        }
    }

    /// Whether (x, y) is a valid spawn point: free with a margin and outside keepouts.
    fn free_spawn(&self, s: &State, x: f32, y: f32) -> bool {
        let p = &self.params;
        self.clearance(s, x, y) >= p.robot_radius + p.spawn_margin && self.keepout_depth(s, x, y) <= -p.robot_radius
    }

    /// The full step of one env (the WGSL `env_step` is the same, line by line). Returns the
    /// step's result and the clearance at the pose it ends in (for `observe_at`).
    #[inline(always)]
    fn step_one(&self, s: &mut State, a: &[f32]) -> (StepResult, f32) {
        let p = &self.params;
        let v_cmd = clip(a[0], V_MIN, V_MAX);
        let w_cmd = clip(a[1], -W_MAX, W_MAX);
        let v = s.v + clip(v_cmd - s.v, -p.acc_v * p.dt, p.acc_v * p.dt);
        let w = s.w + clip(w_cmd - s.w, -p.acc_w * p.dt, p.acc_w * p.dt);
        let (sm, cm) = sincos(s.heading + 0.5 * w * p.dt);
        let nx = s.x + v * cm * p.dt;
        let ny = s.y + v * sm * p.dt;
        let d0 = ((s.x - s.goal_x).powi(2) + (s.y - s.goal_y).powi(2)).sqrt();
        let moved_clearance = self.clearance(s, nx, ny);
        let collided = moved_clearance < p.robot_radius;
        // Deployed, the supervisor keeps the robot out of keepouts: entering one is a
        // pseudo-reset as a collision is.
        let fenced = p.deploy != 0 && !collided && self.keepout_depth(s, nx, ny) > -p.robot_radius;
        if collided || fenced {
            // Pseudo-reset: back to the last free pose, at rest.
            s.v = 0.0;
            s.w = 0.0;
            s.collisions += collided as u32;
        } else {
            s.x = nx;
            s.y = ny;
            s.heading = angle_normalize(s.heading + w * p.dt);
            s.v = v;
            s.w = w;
        }
        let (gdx, gdy) = (s.goal_x - s.x, s.goal_y - s.y);
        let d1 = (gdx * gdx + gdy * gdy).sqrt();
        let in_keepout = self.keepout_depth(s, s.x, s.y) > -p.robot_radius;
        let reward = p.w_progress * (d0 - d1)
            - if collided { p.w_collision } else { 0.0 }
            - if in_keepout || fenced { p.w_keepout } else { 0.0 };
        let success = self.at_goal(s);
        let mut truncated = false;
        if p.deploy != 0 {
            let driven = if collided || fenced { 0.0 } else { s.v.abs() * p.dt };
            s.battery = (s.battery - p.battery_per_m * driven).max(0.0);
            self.mark_visited(s);
            if d1 < s.best_dist - p.progress_eps {
                s.best_dist = d1;
                s.since_progress = 0;
            } else {
                s.since_progress += 1;
            }
            truncated = !success && s.since_progress >= p.stuck_steps;
            s.goals_reached += success as u32;
            s.stuck += truncated as u32;
            s.crashes += collided as u32;
            s.keepout_resets += fenced as u32;
        }
        let clearance = if collided || fenced { self.clearance(s, s.x, s.y) } else { moved_clearance };
        (StepResult { reward, terminated: success, truncated, success }, clearance)
    }

    /// The success rule: within `goal_radius` of the goal and facing its heading.
    #[inline(always)]
    fn at_goal(&self, s: &State) -> bool {
        let p = &self.params;
        let (gdx, gdy) = (s.goal_x - s.x, s.goal_y - s.y);
        let (sh, ch) = sincos(s.heading);
        let (sg, cg) = sincos(s.goal_heading);
        (gdx * gdx + gdy * gdy).sqrt() < p.goal_radius && ch * cg + sh * sg >= p.goal_cos_tol
    }

    /// The coverage cell of (x, y): y * COVER + x of the COVER x COVER grid.
    #[inline(always)]
    fn cover_cell(&self, x: f32, y: f32) -> usize {
        let a = self.params.arena_half;
        let cell = |u: f32| ((u + a) / (2.0 * a) * COVER as f32).clamp(0.0, COVER as f32 - 1.0) as usize;
        cell(y) * COVER as usize + cell(x)
    }

    #[inline(always)]
    fn mark_visited(&self, s: &mut State) {
        let c = self.cover_cell(s.x, s.y);
        s.visited[c / 32] |= 1 << (c % 32);
    }

    /// The coverage cells whose centre the robot's centre can occupy (clear of obstacles and
    /// walls by its radius, outside keepouts), as `visited` marks cells.
    pub fn free_cells(&self, s: &State) -> [u32; COVER_WORDS] {
        let p = &self.params;
        let size = 2.0 * p.arena_half / COVER as f32;
        let mut free = [0u32; COVER_WORDS];
        for c in 0..(COVER * COVER) as usize {
            let centre = |k: usize| -p.arena_half + (k as f32 + 0.5) * size;
            let (x, y) = (centre(c % COVER as usize), centre(c / COVER as usize));
            if self.clearance(s, x, y) >= p.robot_radius && self.keepout_depth(s, x, y) <= -p.robot_radius {
                free[c / 32] |= 1 << (c % 32);
            }
        }
        free
    }

    /// The share of a site's free cells ([`Nav::free_cells`]) that `visited` holds.
    pub fn coverage(free: &[u32; COVER_WORDS], visited: &[u32; COVER_WORDS]) -> f64 {
        let count = |rows: &mut dyn Iterator<Item = u32>| rows.map(u32::count_ones).sum::<u32>() as f64;
        let total = count(&mut free.iter().copied());
        if total == 0.0 {
            return 0.0;
        }
        count(&mut free.iter().zip(visited).map(|(f, v)| f & v)) / total
    }

    /// Nodes per side of the site's goal graph, and where the first lies (its x and y).
    #[inline(always)]
    fn grid(&self) -> (u32, f32) {
        let p = &self.params;
        let inner = p.arena_half - 0.5;
        let side = (2.0 * inner / p.graph_spacing).floor() as u32 + 1;
        (side.min(GRID_MAX), -inner)
    }

    #[inline(always)]
    fn node_pos(&self, i: u32, j: u32) -> (f32, f32) {
        let (_, first) = self.grid();
        (first + i as f32 * self.params.graph_spacing, first + j as f32 * self.params.graph_spacing)
    }

    /// A node of the goal graph the robot may stand on, from draw `d`: scanning on from a
    /// random node to the first free one (node 0 if the site has none).
    fn random_free_node(&self, s: &State, d: &mut Draws) -> (u32, u32) {
        let (side, _) = self.grid();
        let count = side * side;
        let first = d.u32() % count;
        (0..count).map(|k| (first + k) % count).find(|&n| self.free_node(s, n)).map_or((0, 0), |n| (n % side, n / side))
    }

    /// Whether node `n` (row-major) of the goal graph is free for the robot to stand on.
    fn free_node(&self, s: &State, n: u32) -> bool {
        let (side, _) = self.grid();
        let (x, y) = self.node_pos(n % side, n / side);
        self.free_spawn(s, x, y)
    }

    /// Proposes the next goal as the supervisor does: a walk along the goal graph from the node
    /// nearest the robot, `goal_ahead_min` plus a geometric (discrete exponential) number of
    /// hops with mean `goal_ahead_mean`, at most `goal_ahead_max`, never visiting a node twice
    /// nor the last goal's (which keeps goals off short cycles back to where they began). Edges join free 4-neighbours
    /// whose segment is free at its quarter points. The goal faces the walk's last hop; a
    /// robot with nowhere to walk gets a random free node.
    fn propose_goal(&self, s: &mut State, d: &mut Draws) {
        let p = &self.params;
        let (side, first) = self.grid();
        let sp = p.graph_spacing;
        let nearest = |u: f32| ((u - first) / sp + 0.5).clamp(0.0, (side - 1) as f32) as u32;
        let (mut i, mut j) = (nearest(s.x), nearest(s.y));
        // The walk's visited nodes, a bit each; the last goal's counts as visited.
        let mut seen = [0u32; (GRID_MAX * GRID_MAX / 32) as usize];
        let bit = |i: u32, j: u32| ((j * side + i) / 32, 1u32 << ((j * side + i) % 32));
        for (i, j) in [(nearest(s.goal_x), nearest(s.goal_y)), (i, j)] {
            let (w, b) = bit(i, j);
            seen[w as usize] |= b;
        }
        let mut hops = (p.goal_ahead_min / sp + 0.5) as u32;
        let most = (p.goal_ahead_max / sp + 0.5) as u32;
        let extra = p.goal_ahead_mean / sp;
        let carry_on = extra / (1.0 + extra);
        while hops < most && wgrl_engine::rng::unit_f32(d.u32()) < carry_on {
            hops += 1;
        }
        let mut last = 4;
        for _ in 0..hops {
            let (mut options, mut count) = ([0u32; 4], 0);
            for k in 0..4u32 {
                let (ni, nj) = neighbour(i, j, k);
                if ni >= side || nj >= side || seen[bit(ni, nj).0 as usize] & bit(ni, nj).1 != 0 {
                    continue;
                }
                let (x0, y0) = self.node_pos(i, j);
                let (x1, y1) = self.node_pos(ni, nj);
                let clear =
                    [0.25, 0.5, 0.75, 1.0].iter().all(|&f| self.free_spawn(s, x0 + (x1 - x0) * f, y0 + (y1 - y0) * f));
                if clear {
                    options[count] = k;
                    count += 1;
                }
            }
            if count == 0 {
                break;
            }
            last = options[(d.u32() % count as u32) as usize];
            (i, j) = neighbour(i, j, last);
            let (w, b) = bit(i, j);
            seen[w as usize] |= b;
        }
        if last == 4 {
            (i, j) = self.random_free_node(s, d);
            s.goal_heading = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
        } else {
            s.goal_heading =
                [0.0, std::f32::consts::FRAC_PI_2, std::f32::consts::PI, -std::f32::consts::FRAC_PI_2][last as usize];
        }
        (s.goal_x, s.goal_y) = self.node_pos(i, j);
    }

    /// Whether the env is a site (a layout kept across episodes): seeded, or a floor plan.
    #[inline(always)]
    pub fn at_site(&self) -> bool {
        self.params.site_seed != 0 || self.params._plan != 0
    }

    /// The site's layout: obstacles and keepouts from the floor plan or else the site seed's
    /// draws, and the dock where the plan puts it or else on a free node of the goal graph.
    fn site_layout(&self) -> State {
        let p = &self.params;
        let mut s = State::default();
        let mut d = Draws::new(p.site_seed, STREAM_SITE, 0, 0);
        if p._plan != 0 {
            for (k, o) in p.plan_obstacles.iter().enumerate() {
                (s.ob_kind[k], s.ob_x[k], s.ob_y[k], s.ob_a[k]) = (o.kind, o.x, o.y, o.a);
                (s.ob_b[k], s.ob_c[k], s.ob_s[k]) = (o.b, o.c, o.s);
            }
            for (z, k) in p.plan_keepouts.iter().enumerate() {
                (s.keep_x[z], s.keep_y[z], s.keep_r[z]) = (k.x, k.y, k.r);
            }
        } else {
            self.draw_layout(&mut s, &mut d);
        }
        if p.plan_dock.given != 0 {
            (s.dock_x, s.dock_y, s.dock_heading) = (p.plan_dock.x, p.plan_dock.y, p.plan_dock.heading);
        } else {
            let (i, j) = self.random_free_node(&s, &mut d);
            (s.dock_x, s.dock_y) = self.node_pos(i, j);
            s.dock_heading = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
        }
        s
    }

    /// The free nodes of the site's goal graph (where starts, goals and rescues go).
    pub fn free_nodes(&self) -> usize {
        let s = self.site_layout();
        let (side, _) = self.grid();
        (0..side * side).filter(|&n| self.free_node(&s, n)).count()
    }

    /// A fresh episode at the site: the robot on a random free node, full, its first goal
    /// proposed from there.
    fn site_reset(&self, d: &mut Draws) -> State {
        let mut s = self.site_layout();
        let (i, j) = self.random_free_node(&s, d);
        (s.x, s.y) = self.node_pos(i, j);
        s.heading = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
        s.battery = 1.0;
        self.propose_goal(&mut s, d);
        s.best_dist = ((s.goal_x - s.x).powi(2) + (s.goal_y - s.y).powi(2)).sqrt();
        if self.params.deploy != 0 {
            self.mark_visited(&mut s);
        }
        s
    }

    /// Observations of a state whose clearance is known.
    #[inline(always)]
    fn observe_at(&self, s: &State, clearance: f32, obs: &mut [f32], priv_obs: &mut [f32]) {
        let p = &self.params;
        let (sh, ch) = sincos(s.heading);
        let (dx, dy) = self.ray_fan(sh, ch);
        for (o, t) in obs[..RAYS].iter_mut().zip(self.cast_rays(s, &dx, &dy)) {
            *o = t / p.max_range;
        }
        let (gdx, gdy) = (s.goal_x - s.x, s.goal_y - s.y);
        let (sg, cg) = sincos(s.goal_heading);
        obs[RAYS] = ch * gdx + sh * gdy;
        obs[RAYS + 1] = -sh * gdx + ch * gdy;
        obs[RAYS + 2] = cg * ch + sg * sh;
        obs[RAYS + 3] = sg * ch - cg * sh;
        obs[RAYS + 4] = s.v;
        obs[RAYS + 5] = s.w;
        priv_obs[0] = gdx;
        priv_obs[1] = gdy;
        priv_obs[2] = clearance - p.robot_radius;
        priv_obs[3] = (self.keepout_depth(s, s.x, s.y) + p.robot_radius).max(0.0);
    }
}

impl Env for Nav {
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
        include_str!("../../shaders/envs/nav.wgsl")
    }
    fn wgsl_consts(&self, out: &mut Preamble) {
        declare_consts(out);
    }

    fn reset(&self, d: &mut Draws) -> State {
        if self.at_site() {
            return self.site_reset(d);
        }
        let p = &self.params;
        let mut s = State::default();
        let inner = p.arena_half - 0.5;
        self.draw_layout(&mut s, d);
        for _ in 0..POSE_TRIES {
            s.x = d.uniform(-inner, inner);
            s.y = d.uniform(-inner, inner);
            s.heading = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
            if self.free_spawn(&s, s.x, s.y) {
                break;
            }
        }
        for _ in 0..POSE_TRIES {
            s.goal_x = d.uniform(-inner, inner);
            s.goal_y = d.uniform(-inner, inner);
            s.goal_heading = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
            let far = (s.goal_x - s.x).powi(2) + (s.goal_y - s.y).powi(2) >= p.min_goal_dist * p.min_goal_dist;
            if far && self.free_spawn(&s, s.goal_x, s.goal_y) {
                break;
            }
        }
        // Where sampling ran out of tries, clear the obstacles and keepouts in the way.
        let need = p.robot_radius + p.spawn_margin;
        for k in 0..MAX_OBSTACLES {
            if obstacle_distance(&s, k, s.x, s.y) < need || obstacle_distance(&s, k, s.goal_x, s.goal_y) < need {
                s.ob_kind[k] = KIND_NONE;
            }
        }
        for z in 0..KEEPOUTS {
            for (x, y) in [(s.x, s.y), (s.goal_x, s.goal_y)] {
                let (dx, dy) = (x - s.keep_x[z], y - s.keep_y[z]);
                if (dx * dx + dy * dy).sqrt() < s.keep_r[z] + p.robot_radius {
                    s.keep_r[z] = 0.0;
                }
            }
        }
        s
    }

    /// Deployed, the robot stays where the last goal left it and the supervisor picks the
    /// next: after a success the failure streak ends (and a reached dock charges); after a
    /// failure it grows, and at `help_after` the robot calls for help and is put on a free
    /// node, as a person would. A low battery sends it to the dock, else a goal is proposed.
    fn reset_from(&self, last: &State, d: &mut Draws) -> State {
        let p = &self.params;
        if p.deploy == 0 {
            return self.reset(d);
        }
        let mut s = *last;
        s.collisions = 0;
        if self.at_goal(last) {
            s.fail_streak = 0;
            if s.docking != 0 {
                s.battery = 1.0;
                s.dock_visits += 1;
            }
        } else {
            s.fail_streak += 1;
            if s.fail_streak >= p.help_after {
                s.help_calls += 1;
                s.fail_streak = 0;
                let (i, j) = self.random_free_node(&s, d);
                (s.x, s.y) = self.node_pos(i, j);
                s.heading = d.uniform(-std::f32::consts::PI, std::f32::consts::PI);
                s.v = 0.0;
                s.w = 0.0;
            }
        }
        s.docking = (s.battery < p.battery_low) as u32;
        if s.docking != 0 {
            (s.goal_x, s.goal_y, s.goal_heading) = (s.dock_x, s.dock_y, s.dock_heading);
        } else {
            self.propose_goal(&mut s, d);
        }
        s.best_dist = ((s.goal_x - s.x).powi(2) + (s.goal_y - s.y).powi(2)).sqrt();
        s.since_progress = 0;
        s
    }

    /// `plan=FILE`: the site's layout from a floor plan (TOML: [`plan`], docs/envs.md).
    fn set_text_param(&mut self, key: &str, value: &str) -> Result<(), String> {
        if key != "plan" {
            return Err(format!("{key}: '{value}' is not a number (nav's only text parameter is plan=FILE)"));
        }
        plan::load(&mut self.params, std::path::Path::new(value))
    }

    fn check_params(&self) -> Result<(), String> {
        let p = &self.params;
        if !(p.min_obstacles <= p.max_obstacles && p.max_obstacles as usize <= MAX_OBSTACLES) {
            return Err(format!(
                "min_obstacles {} and max_obstacles {} must satisfy min <= max <= {MAX_OBSTACLES}",
                p.min_obstacles, p.max_obstacles
            ));
        }
        if !(p.arena_half >= 1.0 && p.robot_radius > 0.0 && p.max_range > 0.0 && p.dt > 0.0) {
            return Err("arena_half (at least 1 m), robot_radius, max_range and dt must be positive".into());
        }
        if p.deploy != 0 && !self.at_site() {
            return Err("deploy = 1 needs a site: set site_seed (nonzero) or a floor plan (plan=FILE)".into());
        }
        if self.at_site() {
            let inner = p.arena_half - 0.5;
            let side = (2.0 * inner / p.graph_spacing).floor() + 1.0;
            if !(p.graph_spacing >= 0.5 && side <= GRID_MAX as f32) {
                let least = (2.0 * inner / (GRID_MAX - 1) as f32).max(0.5);
                return Err(format!(
                    "graph_spacing {} gives {side} graph nodes per side of a {} m arena (at most {GRID_MAX}): use at least {least}",
                    p.graph_spacing,
                    2.0 * p.arena_half
                ));
            }
            if !(0.0 <= p.goal_ahead_min && p.goal_ahead_min <= p.goal_ahead_max && p.goal_ahead_mean >= 0.0) {
                return Err(
                    "goal_ahead_min, goal_ahead_mean and goal_ahead_max must satisfy 0 <= min <= max, mean >= 0".into(),
                );
            }
            if p._plan != 0 {
                plan::check(self)?;
            }
        }
        if p.deploy != 0
            && !(p.stuck_steps >= 1
                && p.help_after >= 1
                && (0.0..1.0).contains(&p.battery_low)
                && p.battery_per_m >= 0.0)
        {
            return Err(
                "stuck_steps and help_after must be at least 1, battery_low in [0, 1), battery_per_m >= 0".into()
            );
        }
        Ok(())
    }

    /// Deployed: the supervisor's event counts summed over the envs (goals reached, stuck,
    /// calls for help, dock visits, keepout pseudo-resets, collisions), the mean battery, and
    /// coverage: the mean share of the site's free cells each robot has visited, and the share
    /// all of them together have.
    fn summarizes(&self) -> bool {
        self.params.deploy != 0
    }

    fn summary(&self, states: &[State]) -> Vec<(&'static str, f64)> {
        if self.params.deploy == 0 || states.is_empty() {
            return Vec::new();
        }
        let sum = |f: fn(&State) -> u32| states.iter().map(|s| f(s) as f64).sum::<f64>();
        let n = states.len() as f64;
        let free = self.free_cells(&states[0]);
        let mut all = [0u32; COVER_WORDS];
        for s in states {
            for (a, v) in all.iter_mut().zip(&s.visited) {
                *a |= v;
            }
        }
        vec![
            ("goals_reached", sum(|s| s.goals_reached)),
            ("stuck", sum(|s| s.stuck)),
            ("help_calls", sum(|s| s.help_calls)),
            ("dock_visits", sum(|s| s.dock_visits)),
            ("keepout_resets", sum(|s| s.keepout_resets)),
            ("collisions", sum(|s| s.crashes)),
            ("battery", states.iter().map(|s| s.battery as f64).sum::<f64>() / n),
            ("coverage", states.iter().map(|s| Self::coverage(&free, &s.visited)).sum::<f64>() / n),
            ("coverage_all", Self::coverage(&free, &all)),
        ]
    }

    fn observe(&self, s: &State, obs: &mut [f32], priv_obs: &mut [f32]) {
        self.observe_at(s, self.clearance(s, s.x, s.y), obs, priv_obs);
    }

    #[inline(always)]
    fn step_block(&self, block: Block<'_>) {
        step_lanes(
            self,
            block,
            #[inline(always)]
            |s, a, obs, priv_obs| {
                let (result, clearance) = self.step_one(s, a);
                self.observe_at(s, clearance, obs, priv_obs);
                result
            },
        );
    }

    /// A potential-field follower: attraction to the goal, repulsion from close ray hits and
    /// keepout zones; within reach of the goal it stops and turns to the goal heading.
    fn expert(&self, s: &State, noise: f32, d: &mut Draws, action: &mut [f32]) {
        let p = &self.params;
        let (gdx, gdy) = (s.goal_x - s.x, s.goal_y - s.y);
        let dist = (gdx * gdx + gdy * gdy).sqrt();
        let (sh, ch) = sincos(s.heading);
        let (v, w) = if dist < 0.6 * p.goal_radius {
            (0.0, 2.0 * angle_normalize(s.goal_heading - s.heading))
        } else {
            let (mut fx, mut fy) = (gdx / dist, gdy / dist);
            let reach = 1.2;
            let mut front = p.max_range;
            let (ray_dx, ray_dy) = self.ray_fan(sh, ch);
            let ranges = self.cast_rays(s, &ray_dx, &ray_dy);
            for k in 0..RAYS {
                let (dx, dy) = (ray_dx[k], ray_dy[k]);
                let r = ranges[k] - p.robot_radius;
                if self.ray_dirs[k].0 > 0.7 {
                    front = front.min(r);
                }
                if r < reach {
                    let push = 1.5 * ((reach - r) / reach).powi(2);
                    // Away from the hit, and around it on the side of the goal.
                    let side = if dx * gdy - dy * gdx > 0.0 { 1.0 } else { -1.0 };
                    fx -= push * (dx + side * 0.8 * dy);
                    fy -= push * (dy - side * 0.8 * dx);
                }
            }
            for z in 0..KEEPOUTS {
                let (kx, ky) = (s.x - s.keep_x[z], s.y - s.keep_y[z]);
                let kd = (kx * kx + ky * ky).sqrt().max(1e-3);
                let gap = kd - s.keep_r[z] - p.robot_radius;
                if s.keep_r[z] > 0.0 && gap < 0.6 {
                    let push = 1.0 * (0.6 - gap) / 0.6;
                    fx += push * kx / kd;
                    fy += push * ky / kd;
                }
            }
            let err = (ch * fy - sh * fx).atan2(ch * fx + sh * fy);
            // Slow down near the goal and stop short of whatever is ahead (then only turn).
            let slow = (dist / 1.5).clamp(0.15, 1.0) * ((front - 0.05) / 0.6).clamp(0.0, 1.0);
            (V_MAX * err.cos().max(0.0) * slow, 2.5 * err)
        };
        action[0] = v + noise * (V_MAX - V_MIN) * 0.5 * d.normal();
        action[1] = w + noise * W_MAX * d.normal();
    }

    /// The arena's floor and walls, obstacles (0.5 m tall), keepout zones (flat, red), the goal
    /// pose (a green disc and an arrow) and the robot (a disc with a heading marker).
    fn scene(&self, s: &State, out: &mut Vec<Primitive>) {
        let p = &self.params;
        let a = p.arena_half;
        out.push(Primitive {
            shape: Shape::Plane { half: [a, a] },
            pos: [0.0; 3],
            rot: IDENTITY,
            color: colors::FLOOR,
        });
        for (x, y, hx, hy) in
            [(a + 0.05, 0.0, 0.05, a), (-a - 0.05, 0.0, 0.05, a), (0.0, a + 0.05, a, 0.05), (0.0, -a - 0.05, a, 0.05)]
        {
            out.push(Primitive::cuboid([x, y, 0.15], IDENTITY, [hx, hy, 0.15], colors::FIXTURE));
        }
        for k in 0..MAX_OBSTACLES {
            let at = [s.ob_x[k], s.ob_y[k], 0.25];
            match s.ob_kind[k] {
                KIND_CIRCLE => out.push(Primitive::cylinder(at, IDENTITY, s.ob_a[k], 0.25, colors::FIXTURE)),
                KIND_BOX => {
                    let q = scene::yaw_pitch(s.ob_s[k].atan2(s.ob_c[k]), 0.0);
                    out.push(Primitive::cuboid(at, q, [s.ob_a[k], s.ob_b[k], 0.25], colors::FIXTURE));
                }
                _ => {}
            }
        }
        for z in 0..KEEPOUTS {
            if s.keep_r[z] > 0.0 {
                out.push(Primitive::cylinder(
                    [s.keep_x[z], s.keep_y[z], 0.002],
                    IDENTITY,
                    s.keep_r[z],
                    0.002,
                    colors::KEEPOUT,
                ));
            }
        }
        if self.at_site() {
            let pad = scene::yaw_pitch(s.dock_heading, 0.0);
            out.push(Primitive::cuboid([s.dock_x, s.dock_y, 0.004], pad, [0.3, 0.25, 0.004], colors::ROBOT_B));
        }
        let (gs, gc) = sincos(s.goal_heading);
        out.push(Primitive::cylinder([s.goal_x, s.goal_y, 0.003], IDENTITY, p.goal_radius, 0.003, colors::GOAL));
        let arrow = [s.goal_x + 0.3 * gc, s.goal_y + 0.3 * gs, 0.01];
        out.push(Primitive::cuboid(arrow, scene::yaw_pitch(s.goal_heading, 0.0), [0.3, 0.04, 0.01], colors::GOAL));
        let (hs, hc) = sincos(s.heading);
        out.push(Primitive::cylinder([s.x, s.y, 0.1], IDENTITY, p.robot_radius, 0.1, colors::ROBOT));
        let nose = [s.x + 0.12 * hc, s.y + 0.12 * hs, 0.22];
        out.push(Primitive::cuboid(nose, scene::yaw_pitch(s.heading, 0.0), [0.08, 0.03, 0.02], colors::OBJECT));
    }

    /// From behind and above the arena (no wrist camera: the robot has no arm).
    /// The robot inside the arena's walls, its speeds within the action bounds.
    fn invariant(&self, s: &State) -> Result<(), String> {
        let a = self.params.arena_half;
        if !((-a..=a).contains(&s.x) && (-a..=a).contains(&s.y)) {
            return Err(format!("robot at ({}, {}) outside the {a} m half-arena", s.x, s.y));
        }
        if !((V_MIN - 1e-5..=V_MAX + 1e-5).contains(&s.v) && (-W_MAX - 1e-5..=W_MAX + 1e-5).contains(&s.w)) {
            return Err(format!("speeds v {} w {} outside the bounds", s.v, s.w));
        }
        if self.params.deploy != 0 && !(0.0..=1.0).contains(&s.battery) {
            return Err(format!("battery {} outside [0, 1]", s.battery));
        }
        Ok(())
    }

    fn camera(&self, _: &State, view: View) -> Option<Camera> {
        (view == View::Third).then(|| Camera::looking([0.0, -8.5, 9.0], [0.0, -0.5, 0.0]))
    }
}
