//! `nav` specifics: WGSL geometry held against parry2d, reset invariants, pseudo-resets on
//! collision, success, keepout penalty.

use parry2d::na::{Isometry2, Point2, UnitComplex, Vector2};
use parry2d::query::{Ray, RayCast};
use parry2d::shape::{Ball, Cuboid, Shape};
use wgrl_engine::{Backend, BatchEnv, VecEnv};
use wgrl_envs::nav::{Nav, Params, State, KIND_BOX, KIND_CIRCLE, MAX_OBSTACLES, RAYS};

/// The obstacles of a state as parry shapes with their poses (independent of the env's code).
fn shapes(s: &State) -> Vec<(Isometry2<f32>, Box<dyn Shape>)> {
    (0..MAX_OBSTACLES)
        .filter_map(|k| {
            let rot = UnitComplex::from_cos_sin_unchecked(s.ob_c[k], s.ob_s[k]);
            let iso = Isometry2::from_parts(Vector2::new(s.ob_x[k], s.ob_y[k]).into(), rot);
            let shape: Box<dyn Shape> = match s.ob_kind[k] {
                KIND_CIRCLE => Box::new(Ball::new(s.ob_a[k])),
                KIND_BOX => Box::new(Cuboid::new(Vector2::new(s.ob_a[k], s.ob_b[k]))),
                _ => return None,
            };
            Some((iso, shape))
        })
        .collect()
}

/// Ray readings by parry: obstacles, and the arena's walls as the inside of a cuboid.
fn parry_rays(s: &State, p: &Params) -> Vec<f32> {
    let arena = Cuboid::new(Vector2::new(p.arena_half, p.arena_half));
    let obstacles = shapes(s);
    (0..RAYS)
        .map(|k| {
            let a = s.heading + k as f32 * std::f32::consts::TAU / RAYS as f32;
            let ray = Ray::new(Point2::new(s.x, s.y), Vector2::new(a.cos(), a.sin()));
            let wall = arena.cast_ray(&Isometry2::identity(), &ray, f32::MAX, false).unwrap_or(f32::MAX);
            let hit = obstacles
                .iter()
                .filter_map(|(iso, sh)| sh.cast_ray(iso, &ray, p.max_range, true))
                .fold(wall.min(p.max_range), f32::min);
            hit / p.max_range
        })
        .collect()
}

fn reset_states(n: usize, seed: u32) -> Vec<State> {
    VecEnv::new(Nav::default(), n, seed, Backend::Cpu).unwrap().get_state().unwrap()
}

#[test]
fn rays_and_clearance_agree_with_parry_on_both_backends() {
    let p = Params::default();
    // Fresh resets and states reached by random driving (close to obstacles after collisions).
    let mut states = reset_states(1500, 1);
    let mut driven = VecEnv::new(Nav::default(), 1500, 2, Backend::Cpu).unwrap();
    driven.step_policy(wgrl_engine::Policy::Random, 80).unwrap();
    states.extend(driven.get_state().unwrap());
    for backend in wgrl_engine::testing::backends("nav rays vs parry") {
        let mut v = VecEnv::new(Nav::default(), states.len(), 0, backend).unwrap();
        v.set_state(&states).unwrap();
        let out = v.outputs().unwrap();
        let (mut ray_err, mut clear_err) = (0.0f32, 0.0f32);
        for (i, s) in states.iter().enumerate() {
            let want = parry_rays(s, &p);
            let got = &out.obs[i * 22..i * 22 + RAYS];
            ray_err = ray_err.max(wgrl_engine::testing::max_abs_diff(got, &want));
            let pt = Point2::new(s.x, s.y);
            let walls = (p.arena_half - s.x.abs()).min(p.arena_half - s.y.abs());
            let clear = shapes(s).iter().map(|(iso, sh)| sh.distance_to_point(iso, &pt, false)).fold(walls, f32::min);
            clear_err = clear_err.max((out.priv_obs[i * 4 + 2] - (clear - p.robot_radius)).abs());
        }
        println!(
            "{}: max ray error {ray_err:.2e} (x 4 m), max clearance error {clear_err:.2e} m",
            backend.adapter_name()
        );
        assert!(ray_err < 2e-5, "{}: rays differ from parry by {ray_err}", backend.name());
        assert!(clear_err < 1e-4, "{}: clearance differs from parry by {clear_err}", backend.name());
    }
}

#[test]
fn resets_start_free_and_away_from_the_goal() {
    let p = Params::default();
    let nav = Nav::default();
    for s in reset_states(10_000, 3) {
        assert!(nav.clearance(&s, s.x, s.y) >= p.robot_radius + p.spawn_margin, "start not free: {s:?}");
        assert!(nav.clearance(&s, s.goal_x, s.goal_y) >= p.robot_radius + p.spawn_margin, "goal not free: {s:?}");
        assert_eq!((s.v, s.w, s.collisions), (0.0, 0.0, 0));
    }
}

/// A state with no obstacles and no keepouts, robot at (x, y) facing `heading`.
fn open_arena(x: f32, y: f32, heading: f32, goal: (f32, f32, f32)) -> State {
    State { x, y, heading, goal_x: goal.0, goal_y: goal.1, goal_heading: goal.2, ..State::default() }
}

#[test]
fn collision_pushes_back_to_free_space_and_the_episode_continues() {
    for backend in wgrl_engine::testing::backends("nav collision") {
        // 0.25 m from the east wall, driving into it at full speed.
        let mut v = VecEnv::new(Nav::default(), 1, 0, backend).unwrap();
        v.set_state(&[open_arena(4.55, 0.0, 0.0, (-4.0, 0.0, 0.0))]).unwrap();
        let mut collisions = 0;
        for _ in 0..20 {
            v.step(&[1.0, 0.0]).unwrap();
            let s = v.get_state().unwrap()[0];
            let out = v.outputs().unwrap();
            assert!(!out.done(0), "a collision must not end the episode");
            assert!(s.x <= 5.0 - 0.2, "robot went into the wall: {s:?}");
            if s.collisions > collisions {
                collisions = s.collisions;
                assert_eq!((s.v, s.w), (0.0, 0.0), "pseudo-reset leaves the robot at rest");
                assert!(out.reward[0] <= -1.0 + 0.2, "collision penalty missing: {}", out.reward[0]);
            }
        }
        assert!(collisions >= 3, "{}: only {collisions} collisions counted", backend.name());
    }
}

#[test]
fn reaching_the_goal_pose_is_success_and_terminates() {
    for backend in wgrl_engine::testing::backends("nav success") {
        let mut v = VecEnv::new(Nav::default(), 2, 0, backend).unwrap();
        // Env 0 sits at its goal with the right heading; env 1 at the goal but turned 90 degrees.
        let at = open_arena(1.0, 1.0, 0.3, (1.2, 1.0, 0.3 + 0.5));
        let turned = open_arena(1.0, 1.0, 0.3, (1.2, 1.0, 0.3 + 1.6));
        v.set_state(&[at, turned]).unwrap();
        v.step(&[0.0, 0.0, 0.0, 0.0]).unwrap();
        let out = v.outputs().unwrap();
        assert!(out.terminated(0) && out.success(0) && !out.truncated(0));
        assert!(!out.done(1) && !out.success(1), "45 degree heading tolerance not applied");
    }
}

#[test]
fn keepout_costs_reward_per_step_inside() {
    let p = Params::default();
    for backend in wgrl_engine::testing::backends("nav keepout") {
        let mut v = VecEnv::new(Nav::default(), 2, 0, backend).unwrap();
        let mut inside = open_arena(0.0, 0.0, 0.0, (4.0, 4.0, 0.0));
        inside.keep_r = [0.5, 0.0];
        let outside = open_arena(0.0, 0.0, 0.0, (4.0, 4.0, 0.0));
        v.set_state(&[inside, outside]).unwrap();
        v.step(&[0.0; 4]).unwrap();
        let out = v.outputs().unwrap();
        assert!((out.reward[0] - (-p.w_keepout)).abs() < 1e-6, "inside: {}", out.reward[0]);
        assert_eq!(out.reward[1], 0.0);
        assert!(out.priv_obs[3] > 0.69 && out.priv_obs[4 + 3] == 0.0, "keepout depth {:?}", out.priv_obs);
    }
}
