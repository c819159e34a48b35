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
    pub _pad0: f32,
    pub _pad1: f32,
    pub _pad2: f32,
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
            _pad0: 0.0,
            _pad1: 0.0,
            _pad2: 0.0,
        }
    }
}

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
            if s.ob_kind[k] == KIND_NONE {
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
        if collided {
            // Pseudo-reset: back to the last free pose, at rest.
            s.v = 0.0;
            s.w = 0.0;
            s.collisions += 1;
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
            - if in_keepout { p.w_keepout } else { 0.0 };
        let (sh, ch) = sincos(s.heading);
        let (sg, cg) = sincos(s.goal_heading);
        let success = d1 < p.goal_radius && ch * cg + sh * sg >= p.goal_cos_tol;
        let clearance = if collided { self.clearance(s, s.x, s.y) } else { moved_clearance };
        (StepResult { reward, terminated: success, success }, clearance)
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
    fn wgsl(&self) -> &'static str {
        include_str!("../../shaders/envs/nav.wgsl")
    }
    fn wgsl_consts(&self, out: &mut Preamble) {
        declare_consts(out);
    }

    fn reset(&self, d: &mut Draws) -> State {
        let p = &self.params;
        let mut s = State::default();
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
        Ok(())
    }

    fn camera(&self, _: &State, view: View) -> Option<Camera> {
        (view == View::Third).then(|| Camera::looking([0.0, -8.5, 9.0], [0.0, -0.5, 0.0]))
    }
}
