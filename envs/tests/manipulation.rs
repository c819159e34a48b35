//! The manipulation envs' own rules: success just inside and just outside each tolerance, the
//! contact model held against parry3d, grasping, jamming.

use parry3d::na::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use parry3d::shape::Cuboid;
use wgrl_engine::testing::TestRng;
use wgrl_engine::{Backend, BatchEnv, Env, Policy, VecEnv};
use wgrl_envs::arm::{self, rot, Arm};
use wgrl_envs::insert::{self, Insert, State, BLOCK_HALF, BODY_EXTRA};
use wgrl_envs::vec3::{self, add, mul, M3, V3};

mod insert_rules {
    use super::*;

    /// A container at a fixed pose, and the cube at `q` in the hole's frame, rotated from the
    /// hole's orientation by `yaw_err` about the hole's axis (exactly, for the top task).
    fn with_cube(tilt: f32, q: V3, yaw_err: f32) -> State {
        let mut s = State {
            hole: [0.1, 0.0, 0.06],
            hole_yaw: 0.2,
            tilt,
            cube_half: 0.02,
            clearance: 0.003,
            friction: 0.5,
            hole_depth: 0.035,
            ..Default::default()
        };
        s.cube = add(&s.hole, &mul(&Insert::hole_rot(&s), &q));
        s.cube_yaw = s.hole_yaw + yaw_err;
        s.cube_pitch = tilt;
        s.arm = Arm::at([0.0, 0.0, 0.2], 0.0, 0.0);
        s
    }

    fn success(env: &Insert, s: &State) -> bool {
        env.success(s, &Insert::view(s, &s.cube, &Insert::cube_rot(s)))
    }

    #[test]
    fn seated_means_near_the_bottom() {
        let env = Insert::top();
        let tol = env.params.seat_tol;
        // The cube's centre sits half a cube above its deepest point.
        let at = |deep: f32| with_cube(0.0, [0.0, 0.0, 0.02 - deep], 0.0);
        assert!(success(&env, &at(0.035)));
        assert!(success(&env, &at(0.035 - tol + 1e-4)));
        assert!(!success(&env, &at(0.035 - tol - 1e-4)));
        assert!(!success(&env, &at(0.0)), "at the mouth is not inserted");
    }

    #[test]
    fn centred_within_the_position_tolerance() {
        let env = Insert::top();
        let tol = env.params.pos_tol;
        let at = |u: f32, v: f32| with_cube(0.0, [u, v, 0.02 - 0.035], 0.0);
        assert!(success(&env, &at(tol - 1e-4, 0.0)));
        assert!(!success(&env, &at(tol + 1e-4, 0.0)));
        let d = (tol - 1e-4) / std::f32::consts::SQRT_2;
        assert!(success(&env, &at(d, d)));
        let d = (tol + 1e-4) / std::f32::consts::SQRT_2;
        assert!(!success(&env, &at(d, d)), "the tolerance is on the distance, not per axis");
    }

    #[test]
    fn oriented_within_the_orientation_tolerance() {
        let env = Insert::top();
        let tol = env.params.ori_tol;
        // 0.1 rad of yaw does not fit 3 mm of clearance, so widen the hole for this test.
        let at = |yaw: f32| {
            let mut s = with_cube(0.0, [0.0, 0.0, 0.02 - 0.035], yaw);
            s.clearance = 0.006;
            s
        };
        assert!(success(&env, &at(tol - 0.005)));
        assert!(!success(&env, &at(tol + 0.005)));
        assert!(success(&env, &at(std::f32::consts::FRAC_PI_2)), "a quarter turn is the same cube");
        // The side task's tolerance is about the tilted axis too.
        let side = Insert::side();
        assert!(success(&side, &with_cube(0.7, [0.0, 0.0, 0.02 - 0.035], 0.0)));
        let mut tilted = with_cube(0.7, [0.0, 0.0, 0.02 - 0.035], 0.0);
        tilted.clearance = 0.006;
        tilted.cube_pitch = 0.7 + tol + 0.01;
        assert!(!success(&side, &tilted));
    }

    #[test]
    fn a_cube_pressed_on_a_wall_jams() {
        let env = Insert::top();
        // In the hole, pushed down and sideways into the wall: friction holds it.
        let s = with_cube(0.0, [0.0029, 0.0, 0.02 - 0.01], 0.0);
        let r = Insert::cube_rot(&s);
        let rh = Insert::hole_rot(&s);
        let push = |lateral: f32, down: f32| {
            let q = [0.0029 + lateral, 0.0, 0.02 - 0.01 - down];
            env.resolve(&s, &rh, &r, &add(&s.hole, &mul(&rh, &q)), &r)
        };
        let straight = push(0.0, 0.002);
        let sideways = push(0.004, 0.002);
        let depth = |p: &V3| -vec3::mul_t(&rh, &vec3::sub(p, &s.hole))[2];
        assert!((depth(&straight.pos) - (0.01 - 0.02 + 0.002)).abs() < 1e-6, "straight in moves in");
        assert!(depth(&sideways.pos) < depth(&straight.pos) - 0.0019, "friction stops the sideways push");
        assert!(sideways.cut > 0.004 - 0.0002);
    }
}

/// The container's solid parts in the hole frame: four walls around the hole and its bottom.
fn container(s: &State) -> Vec<(Isometry3<f32>, Cuboid)> {
    let (w, b, depth) = (s.cube_half + s.clearance, BLOCK_HALF, s.hole_depth);
    let body = depth + BODY_EXTRA;
    let slab = |cx: f32, cy: f32, cz: f32, hx: f32, hy: f32, hz: f32| {
        (Isometry3::translation(cx, cy, cz), Cuboid::new(Vector3::new(hx, hy, hz)))
    };
    let wall = (b - w) / 2.0;
    vec![
        slab(w + wall, 0.0, -body / 2.0, wall, b, body / 2.0),
        slab(-w - wall, 0.0, -body / 2.0, wall, b, body / 2.0),
        slab(0.0, w + wall, -body / 2.0, w, wall, body / 2.0),
        slab(0.0, -w - wall, -body / 2.0, w, wall, body / 2.0),
        slab(0.0, 0.0, -(depth + body) / 2.0, w, w, (body - depth) / 2.0),
    ]
}

fn iso(p: &V3, r: &M3) -> Isometry3<f32> {
    let m = Matrix3::new(r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2]);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), q)
}

/// Whether a cube (shrunk by `shrink`) at `pos`, `r` touches the container or the table.
fn touches(s: &State, pos: &V3, r: &M3, shrink: f32) -> bool {
    touches_container(s, pos, r, shrink) || pos[2] < arm::cube_extents(r, s.cube_half)[2] - shrink
}

fn touches_container(s: &State, pos: &V3, r: &M3, shrink: f32) -> bool {
    let rh = Insert::hole_rot(s);
    let q = vec3::mul_t(&rh, &vec3::sub(pos, &s.hole));
    let cube = Cuboid::new(Vector3::repeat(s.cube_half - shrink));
    let at = iso(&q, &vec3::mul_tm(&rh, r));
    container(s).iter().any(|(p, c)| parry3d::query::intersection_test(p, c, &at, &cube).unwrap())
}

/// States from expert and random episodes of both tasks (at the container, in the hole, on it).
fn visited(env: &Insert) -> Vec<State> {
    let mut v = VecEnv::new(env.clone(), 2048, 3, Backend::Cpu).unwrap();
    let mut out = Vec::new();
    for policy in [Policy::Expert { noise: 0.0 }, Policy::Expert { noise: 0.4 }, Policy::Random] {
        v.reset();
        for _ in 0..6 {
            v.step_policy(policy, 7).unwrap();
            out.extend(v.get_state().unwrap());
        }
    }
    out
}

#[test]
fn contacts_never_let_the_cube_into_the_container_and_leave_free_motion_alone() {
    for env in [Insert::top(), Insert::side()] {
        let name = env.spec().name;
        let mut rng = TestRng(77);
        let (mut cases, mut free, mut free_kept, mut near) = (0, 0, 0, 0);
        for s in visited(&env) {
            if touches(&s, &s.cube, &Insert::cube_rot(&s), 5e-4) {
                continue; // (a start state resting exactly on the table is fine; a deep one is not)
            }
            for _ in 0..4 {
                let d = [rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01)];
                let (yaw, pitch) =
                    (s.cube_yaw + rng.uniform(-0.1, 0.1), (s.cube_pitch + rng.uniform(-0.1, 0.1)).max(0.0));
                let (pos, r) = (add(&s.cube, &d), rot(yaw, pitch));
                let out = env.resolve(&s, &Insert::hole_rot(&s), &Insert::cube_rot(&s), &pos, &r);
                let kept = if out.rotated_back { Insert::cube_rot(&s) } else { r };
                cases += 1;
                assert!(
                    !touches(&s, &out.pos, &kept, 5e-4),
                    "{name}: resolved into the container: {s:?} -> {pos:?} {yaw} {pitch} gave {out:?}"
                );
                near += touches_container(&s, &pos, &r, -5e-4) as usize;
                if !touches(&s, &pos, &r, -5e-4) {
                    free += 1;
                    free_kept += (out.cut == 0.0 && out.pos == pos && !out.rotated_back) as usize;
                }
            }
        }
        let kept = free_kept as f64 / free as f64;
        println!("{name}: {cases} proposed motions ({near} against the container); {free} free by parry3d, {kept:.4} of them left alone");
        assert!(near > cases / 50, "{name}: too few cases against the container");
        // The model is conservative only for cubes tilted across the hole's edge.
        assert!(kept > 0.99, "{name}: free motion stopped in {:.4} of cases", 1.0 - kept);
    }
}

#[test]
fn expert_states_only_touch_where_they_rest() {
    // Nothing the expert or random play reaches is inside the container or the table.
    for env in [Insert::top(), Insert::side()] {
        let bad = visited(&env).iter().filter(|s| touches(s, &s.cube, &Insert::cube_rot(s), 5e-4)).count();
        assert_eq!(bad, 0, "{}: {bad} states with the cube inside something", env.spec().name);
    }
}

#[test]
fn stages_and_subgoals_follow_the_expert() {
    let env = Insert::side();
    let mut v = VecEnv::new(env.clone(), 64, 5, Backend::Cpu).unwrap();
    let mut seen = [false; 4];
    for _ in 0..80 {
        v.step_policy(Policy::Expert { noise: 0.0 }, 1).unwrap();
        let out = v.outputs().unwrap();
        for i in 0..64 {
            let p = &out.priv_obs[i * 16..(i + 1) * 16];
            seen[p[9] as usize] = true;
            assert!(p[15] >= p[9] || out.done(i), "max_stage below stage");
        }
    }
    assert_eq!(seen, [true; 4], "every stage is visited");
    let s = v.get_state().unwrap()[0];
    let (goal, yaw, pitch) = env.subgoal(&s, insert::STAGE_ALIGNED);
    assert!((pitch - s.tilt).abs() < 1e-6 && (yaw - s.hole_yaw).abs() < 1e-6, "aligned means the hole's frame");
    assert!(goal[2] < s.hole[2] + 0.02, "the insert sub-goal is at the bottom of the hole");
}

mod drawer_rules {
    use super::*;
    use wgrl_envs::drawer::{self, Drawer, State};

    /// A held handle of a drawer 5 cm open, the hand `lateral` off the handle's line and `yaw_err`
    /// off square.
    fn held(lateral: f32, yaw_err: f32) -> State {
        let mut s = State {
            front: [0.2, 0.0, 0.1],
            yaw: 0.2,
            travel: 0.2,
            opening: 0.05,
            friction: 0.5,
            handle_r: 0.008,
            handle_half: 0.05,
            ..Default::default()
        };
        let (_, bar) = drawer::axes(&s);
        let pos = add(&drawer::handle(&s, s.opening), &vec3::scale(&bar, lateral));
        s.arm = Arm { held: 1, width: 0.016, ..Arm::at(pos, s.yaw + yaw_err, 0.0) };
        s
    }

    /// One step pulling along the drawer's axis at full speed; the state after it and its
    /// privileged observation.
    fn pull(s: State, along: f32, sideways: f32) -> (State, Vec<f32>) {
        let (out, bar) = drawer::axes(&s);
        let v = add(&vec3::scale(&out, along), &vec3::scale(&bar, sideways));
        let mut e = VecEnv::new(Drawer::default(), 1, 0, Backend::Cpu).unwrap();
        e.set_state(&[s]).unwrap();
        e.step(&[v[0], v[1], v[2], 0.0, 1.0]).unwrap();
        (e.get_state().unwrap()[0], e.outputs().unwrap().priv_obs.clone())
    }

    #[test]
    fn a_straight_pull_opens_it() {
        let (s, p) = pull(held(0.0, 0.0), 1.0, 0.0);
        // Velocity ramps up to 0.25 m/s under the acceleration limit over four 25 ms substeps:
        // about 2 cm.
        assert!(s.opening > 0.05 + 0.019 && s.opening < 0.05 + 0.022, "opening {}", s.opening);
        assert_eq!((s.arm.held, p[0]), (1, 0.0));
    }

    #[test]
    fn a_sideways_offset_or_a_skewed_hand_binds_it() {
        let (s, p) = pull(held(0.015, 0.0), 1.0, 0.0);
        assert_eq!((s.opening, p[0], s.arm.held), (0.05, 1.0, 1), "friction 0.5 x 15 mm beats a 6 mm pull");
        let (s, p) = pull(held(0.0, 0.3), 1.0, 0.0);
        assert_eq!((s.opening, p[0]), (0.05, 1.0), "a 0.3 rad skew acts as 15 mm of offset");
        // Relieved (hand back on the line), it follows again.
        let (s, _) = pull(held(0.015, 0.0), 1.0, 0.0);
        let (s, _) = pull(s, 0.3, -0.5);
        let (s, p) = pull(s, 1.0, 0.0);
        assert!(s.opening > 0.051 && p[0] == 0.0, "still bound: {s:?}");
    }

    #[test]
    fn straying_past_the_compliance_loses_the_grasp() {
        let (s, _) = pull(held(0.019, 0.0), 0.0, 1.0);
        assert_eq!(s.arm.held, 0, "moving a further 5 mm sideways slips off");
    }

    #[test]
    fn a_released_drawer_coasts_to_rest() {
        let mut s = held(0.0, 0.0);
        s.arm.held = 0;
        s.arm.pos[2] += 0.1;
        s.speed = 0.2;
        let (s1, _) = pull(s, 0.0, 0.0);
        assert!(s1.opening > 0.05 && s1.speed < 0.2 && s1.speed > 0.0);
        let mut s = s1;
        for _ in 0..5 {
            s = pull(s, 0.0, 0.0).0;
        }
        assert_eq!(s.speed, 0.0);
    }

    #[test]
    fn open_and_at_rest_is_success() {
        let env = Drawer::default();
        let at = |frac: f32, speed: f32| State { opening: frac * 0.2, speed, ..held(0.0, 0.0) };
        let f = env.params.open_frac;
        assert!(env.success(&at(f + 1e-3, 0.0)));
        assert!(!env.success(&at(f - 1e-3, 0.0)));
        assert!(env.success(&at(1.0, env.params.rest_speed - 1e-3)));
        assert!(!env.success(&at(1.0, env.params.rest_speed + 1e-3)), "still moving is not done");
    }

    #[test]
    fn only_a_centred_square_hand_grasps_the_bar() {
        let s = held(0.0, 0.0);
        let a = |across: f32, yaw_err: f32, up: f32| {
            let (out, _) = drawer::axes(&s);
            let p = add(&drawer::handle(&s, s.opening), &vec3::scale(&out, across));
            drawer::bar_grip(&s, &Arm::at([p[0], p[1], p[2] + up], s.yaw + yaw_err, 0.0))
        };
        assert!(a(0.0, 0.0, 0.0).graspable && (a(0.0, 0.0, 0.0).width - 0.016).abs() < 1e-6);
        assert!(a(arm::CENTRE_TOL - 1e-4, 0.0, 0.0).graspable && !a(arm::CENTRE_TOL + 1e-4, 0.0, 0.0).graspable);
        assert!(a(0.0, 0.42, 0.0).graspable && !a(0.0, 0.46, 0.0).graspable, "25° of skew");
        assert!(a(0.0, std::f32::consts::PI, 0.0).graspable, "a half turn is the same grip");
        assert!(!a(0.0, 0.0, 0.009).graspable, "fingertips above the bar miss it");
        assert!(
            a(0.0, 0.0, -0.03).graspable && !a(0.0, 0.0, -0.045).graspable,
            "the bar must be within the fingers' length"
        );
    }
}

mod handover_rules {
    use super::*;
    use wgrl_envs::handover::{self, Handover, State, LEADER_A, LEADER_B};

    /// The bar at the handover zone held by A (and by B too if `both`).
    fn held(both: bool) -> State {
        let mut s = State {
            bar: handover::HANDOVER,
            half: [0.015, 0.08, 0.015],
            zone: [0.0, 0.2],
            zone_r: 0.05,
            leader: LEADER_A,
            ..Default::default()
        };
        s.grip_a = handover::grasp_site(&s, 0);
        s.a = Arm { held: 1, width: 0.03, ..Arm::at(add(&s.bar, &s.grip_a), 0.0, 0.0) };
        s.b = Arm::at(handover::HOME_B, 0.0, 0.0);
        if both {
            s.grip_b = handover::grasp_site(&s, 1);
            s.b = Arm { held: 1, width: 0.03, ..Arm::at(add(&s.bar, &s.grip_b), 0.0, 0.0) };
            s.handed = 1;
        }
        s
    }

    fn step(s: State, a: [f32; 10]) -> (State, f32, u32) {
        let mut e = VecEnv::new(Handover::default(), 1, 0, Backend::Cpu).unwrap();
        e.set_state(&[s]).unwrap();
        e.step(&a).unwrap();
        let (reward, flags) = (e.outputs().unwrap().reward[0], e.outputs().unwrap().flags[0]);
        (e.get_state().unwrap()[0], reward, flags)
    }

    const HOLD: [f32; 10] = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

    #[test]
    fn letting_go_in_the_air_is_a_drop() {
        let mut a = HOLD;
        a[4] = -1.0;
        let (s, r, flags) = step(held(false), a);
        let p = Handover::default().params;
        assert_eq!(flags & wgrl_engine::FLAG_TERMINATED, wgrl_engine::FLAG_TERMINATED, "a drop ends the episode");
        assert_eq!(flags & wgrl_engine::FLAG_SUCCESS, 0);
        assert!(r < -p.w_drop + 0.1, "drop penalty: reward {r}");
        assert_eq!(s.a.held, 0);
    }

    #[test]
    fn when_the_leader_lets_go_the_follower_leads() {
        let mut a = HOLD;
        a[4] = -1.0;
        a[7] = 1.0; // B lifts
        let (s, _, flags) = step(held(true), a);
        assert_eq!((s.leader, s.a.held, s.b.held, flags & wgrl_engine::FLAG_TERMINATED), (LEADER_B, 0, 1, 0));
        assert!(s.bar[2] > handover::HANDOVER[2], "the bar goes up with B");
    }

    #[test]
    fn a_follower_pulled_away_slips() {
        let mut a = HOLD;
        a[6] = 1.0; // B pulls away along +y, speeding up: 3, 11, then 19 mm away after 1, 2, 3 steps
        let (s, _, _) = step(held(true), a);
        let (s, _, _) = step(s, a);
        assert_eq!(s.b.held, 1, "11 mm is within the compliance");
        let (s, _, _) = step(s, a);
        assert_eq!((s.b.held, s.a.held, s.leader), (0, 1, LEADER_A), "past 15 mm B slips off");
    }

    #[test]
    fn success_needs_a_handover_and_the_zone() {
        let env = Handover::default();
        let resting =
            |handed: u32, y: f32| State { bar: [0.0, y, 0.015], leader: handover::LEADER_NONE, handed, ..held(false) };
        assert!(env.success(&resting(1, 0.2)));
        assert!(env.success(&resting(1, 0.2 + 0.05 - 1e-3)));
        assert!(!env.success(&resting(1, 0.2 + 0.05 + 1e-3)), "outside the zone");
        assert!(!env.success(&resting(0, 0.2)), "placed by A alone is not a handover");
        let mut lifted = resting(1, 0.2);
        lifted.bar[2] += 0.005;
        assert!(!env.success(&lifted), "not resting");
    }
}

/// A tilted container's underside faces the table, so the side task can carry the cube beneath
/// it. Found by `wgrl soak`'s invariants (2026-12-18): a cube there lined up with the hole was
/// classified as in the hole, and the hole's bottom then lifted it through the body (the TCP
/// moved at 2.5 m/s); and one off the hole's line was pushed out sideways by a full block. Wedged
/// between the underside and the table, it now stops where it was.
#[test]
fn the_containers_underside_stops_a_cube_from_below() {
    let env = Insert::side();
    for u in [0.0, 0.03] {
        let s = with_cube_below(u);
        let (r, rh) = (Insert::cube_rot(&s), Insert::hole_rot(&s));
        let bottom = -(s.hole_depth + BODY_EXTRA) - s.cube_half;
        let up = [u, 0.0, bottom + 0.01];
        let c = env.resolve(&s, &rh, &r, &add(&s.hole, &mul(&rh, &up)), &r);
        let q = vec3::mul_t(&rh, &vec3::sub(&c.pos, &s.hole));
        assert!((q[2] - (bottom - 0.005)).abs() < 1e-6, "u = {u}: stopped where it was, at {q:?}");
        assert!((q[0] - u).abs() < 1e-6 && q[1].abs() < 1e-6, "u = {u}: not pushed sideways: {q:?}");
        assert!((c.cut - 0.015).abs() < 1e-5, "u = {u}: the stopped motion, {}", c.cut);
        assert!(!Insert::view(&s, &s.cube, &r).in_hole, "beneath the body is not in the hole");
    }
}

/// The cube's centre 5 mm below the container's bottom face, at `u` across the hole's axis, held
/// square to the tilted hole.
fn with_cube_below(u: f32) -> State {
    let mut s = State {
        hole: [0.1, 0.0, 0.2],
        hole_yaw: 0.2,
        tilt: 0.7,
        cube_half: 0.02,
        clearance: 0.003,
        friction: 0.5,
        hole_depth: 0.035,
        ..Default::default()
    };
    let q = [u, 0.0, -(s.hole_depth + BODY_EXTRA) - s.cube_half - 0.005];
    s.cube = add(&s.hole, &mul(&Insert::hole_rot(&s), &q));
    s.cube_yaw = s.hole_yaw;
    s.cube_pitch = s.tilt;
    s
}

/// Held-cube contacts only take motion away: over whole episodes of the expert (at two noise
/// levels) and of random actions, the TCP never moves faster than the command allows
/// ([`arm::Arm::invariant`]).
#[test]
fn a_held_cube_never_moves_the_arm_faster_than_commanded() {
    for env in [Insert::top(), Insert::side()] {
        for policy in [Policy::Expert { noise: 0.1 }, Policy::Expert { noise: 0.4 }, Policy::Random] {
            let mut v = VecEnv::new(env.clone(), 512, 3, Backend::Cpu).unwrap();
            let mut held = 0;
            for step in 0..150 {
                v.step_policy(policy, 1).unwrap();
                for (i, s) in v.get_state().unwrap().iter().enumerate() {
                    held += s.arm.held as usize;
                    let ok = s.arm.invariant();
                    assert_eq!(ok, Ok(()), "{} {policy:?} step {step} env {i}", env.spec().name);
                }
            }
            assert!(held > 0 || policy == Policy::Random, "{}: the expert grasped", env.spec().name);
        }
    }
}
