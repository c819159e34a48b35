//! `nav` at a site and deployed there: the site's layout is one across envs, episodes and
//! backends; deployed episodes chain from where the last ended; each rule of the autonomy
//! supervisor fires where it should; coverage against hand-counted cells; parameters by name.

use wgrl_engine::{Backend, BatchEnv, Policy, VecEnv};
use wgrl_envs::nav::{Nav, Params, State, COVER_WORDS, KIND_CIRCLE, KIND_NONE, RAYS};

fn site(seed: u32, deploy: u32) -> Params {
    Params { site_seed: seed, deploy, ..Params::default() }
}

/// A site state with every obstacle and keepout removed, the robot at (x, y) facing `heading`
/// with the goal at `goal`: what the supervisor tests drive in (the layout is carried across
/// deployed episodes, so an emptied one stays empty).
fn open_site(nav: &Nav, x: f32, y: f32, heading: f32, goal: (f32, f32, f32)) -> State {
    let mut v = VecEnv::new(nav.clone(), 1, 0, Backend::Cpu).unwrap();
    let mut s = v.get_state().unwrap()[0];
    s.ob_kind = [KIND_NONE; 8];
    s.keep_r = [0.0; 2];
    (s.x, s.y, s.heading, s.v, s.w) = (x, y, heading, 0.0, 0.0);
    (s.goal_x, s.goal_y, s.goal_heading) = goal;
    s.best_dist = ((goal.0 - x).powi(2) + (goal.1 - y).powi(2)).sqrt();
    s.since_progress = 0;
    s
}

fn layout(s: &State) -> Vec<u32> {
    let f = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    let mut w = s.ob_kind.to_vec();
    for part in [&s.ob_x[..], &s.ob_y, &s.ob_a, &s.ob_b, &s.ob_c, &s.ob_s, &s.keep_x, &s.keep_y, &s.keep_r] {
        w.extend(f(part));
    }
    w.extend(f(&[s.dock_x, s.dock_y, s.dock_heading]));
    w
}

#[test]
fn a_site_is_one_layout_in_every_env_and_episode_and_on_both_backends() {
    let nav = Nav::new(site(7, 0));
    let mut reference = None;
    for backend in wgrl_engine::testing::backends("nav site layout") {
        let mut v = VecEnv::new(nav.clone(), 256, 3, backend).unwrap();
        let mut starts = std::collections::HashSet::new();
        for _ in 0..6 {
            let fresh: Vec<bool> = v.outputs().unwrap().episodes.iter().map(|e| e.length == 0).collect();
            for (s, fresh) in v.get_state().unwrap().iter().zip(fresh) {
                let l = layout(s);
                let want = reference.get_or_insert_with(|| l.clone());
                assert_eq!(&l, want, "{}: a state's layout is not the site's", backend.name());
                assert!(nav.clearance(s, s.goal_x, s.goal_y) >= 0.35 - 1e-4, "goal not free: {s:?}");
                if fresh {
                    assert!(nav.clearance(s, s.x, s.y) >= 0.35 - 1e-4, "start not free: {s:?}");
                    starts.insert((s.x.to_bits(), s.y.to_bits()));
                }
            }
            v.step_policy(Policy::Random, 60).unwrap();
        }
        assert!(starts.len() > 20, "{}: starts do not vary ({} seen)", backend.name(), starts.len());
        assert!(v.outputs().unwrap().episodes.iter().any(|e| e.index > 0));
    }
    // Another seed is another site; without one, every episode draws its own arena.
    let other = VecEnv::new(Nav::new(site(8, 0)), 1, 3, Backend::Cpu).unwrap().get_state().unwrap()[0];
    assert_ne!(layout(&other), reference.unwrap());
    let arenas = VecEnv::new(Nav::default(), 2, 3, Backend::Cpu).unwrap().get_state().unwrap();
    assert_ne!(layout(&arenas[0]), layout(&arenas[1]));
}

#[test]
fn deployed_episodes_chain_from_where_the_last_ended() {
    let nav = Nav::new(site(7, 1));
    for backend in wgrl_engine::testing::backends("nav reset-free chaining") {
        let mut v = VecEnv::new(nav.clone(), 64, 5, backend).unwrap();
        let (mut chained, mut successes) = (0, 0);
        for _ in 0..600 {
            let before = v.get_state().unwrap();
            v.step_policy(Policy::Expert { noise: 0.1 }, 1).unwrap();
            let after = v.get_state().unwrap();
            let out = v.outputs().unwrap();
            for i in (0..64).filter(|&i| out.done(i)) {
                let (a, b) = (&after[i], &before[i]);
                if a.help_calls > b.help_calls {
                    continue;
                }
                // The robot is where the episode ended: the rays and speeds it saw last.
                assert_eq!(out.obs[i * 22..i * 22 + RAYS], out.final_obs[i * 22..i * 22 + RAYS], "env {i}: moved");
                assert_eq!(out.obs[i * 22 + 20..i * 22 + 22], out.final_obs[i * 22 + 20..i * 22 + 22]);
                if out.success(i) {
                    assert!((a.goal_x, a.goal_y) != (b.goal_x, b.goal_y) || a.docking == 1, "env {i}: same goal again");
                }
                assert_eq!(a.since_progress, 0);
                chained += 1;
                successes += out.success(i) as usize;
            }
        }
        println!("{}: {chained} chained episodes, {successes} successes", backend.name());
        assert!(chained >= 64 && successes >= 32, "{}: {chained} chained, {successes} successes", backend.name());
        let summary: std::collections::HashMap<_, _> = BatchEnv::summary(&mut v).unwrap().into_iter().collect();
        assert_eq!(
            summary["goals_reached"],
            v.get_state().unwrap().iter().map(|s| s.goals_reached as f64).sum::<f64>()
        );
        assert!(summary["goals_reached"] >= successes as f64 && summary["coverage"] > 0.0);
    }
}

/// Steps `v` with `action` (per env) `n` times.
fn drive(v: &mut VecEnv<Nav>, action: [f32; 2], n: usize) {
    for _ in 0..n {
        v.step(&action).unwrap();
    }
}

#[test]
fn a_keepout_is_a_pseudo_reset_when_deployed() {
    let nav = Nav::new(site(7, 1));
    for backend in wgrl_engine::testing::backends("nav deployed keepout") {
        let mut v = VecEnv::new(nav.clone(), 1, 0, backend).unwrap();
        let mut s = open_site(&nav, 0.0, 0.0, 0.0, (-4.0, -4.0, 0.0));
        (s.keep_x[0], s.keep_y[0], s.keep_r[0]) = (1.5, 0.0, 0.5);
        v.set_state(&[s]).unwrap();
        let mut fenced = false;
        for _ in 0..20 {
            v.step(&[1.0, 0.0]).unwrap();
            let s = v.get_state().unwrap()[0];
            assert!(s.x < 1.5 - 0.5 - 0.2 + 1e-5, "{}: drove into the keepout: {s:?}", backend.name());
            if s.keepout_resets > 0 && !fenced {
                fenced = true;
                assert_eq!((s.v, s.w, s.collisions), (0.0, 0.0, 0));
                assert!(v.outputs().unwrap().reward[0] < 0.0);
            }
        }
        assert!(fenced, "{}: no keepout pseudo-reset", backend.name());
    }
}

#[test]
fn a_robot_held_still_is_stuck_and_ten_failures_call_for_help() {
    let nav = Nav::new(Params { stuck_steps: 5, help_after: 3, ..site(7, 1) });
    for backend in wgrl_engine::testing::backends("nav stuck and help") {
        let mut v = VecEnv::new(nav.clone(), 1, 0, backend).unwrap();
        let start = open_site(&nav, 0.3, 0.2, 0.5, (-3.3, -3.3, 0.0));
        v.set_state(&[start]).unwrap();
        drive(&mut v, [0.0, 0.0], 4);
        assert!(!v.outputs().unwrap().done(0));
        drive(&mut v, [0.0, 0.0], 1);
        let out = v.outputs().unwrap().clone();
        assert!(out.truncated(0) && !out.terminated(0), "{}: not stuck after 5 still steps", backend.name());
        let s = v.get_state().unwrap()[0];
        assert_eq!((s.stuck, s.fail_streak, s.help_calls), (1, 1, 0));
        assert_eq!((s.x, s.y, s.heading), (start.x, start.y, start.heading), "a new goal, not a new pose");
        assert_ne!((s.goal_x, s.goal_y), (start.goal_x, start.goal_y));
        // Two more failures make three: a call for help, and the robot is moved.
        drive(&mut v, [0.0, 0.0], 10);
        let s = v.get_state().unwrap()[0];
        assert_eq!((s.stuck, s.fail_streak, s.help_calls), (3, 0, 1), "{}", backend.name());
        assert_ne!((s.x, s.y), (start.x, start.y), "{}: help did not move the robot", backend.name());
    }
    // The default streak is ten, as in the paper.
    assert_eq!(Params::default().help_after, 10);
}

#[test]
fn a_low_battery_sends_the_robot_to_the_dock_which_charges_it() {
    let p = Params { stuck_steps: 3, ..site(7, 1) };
    let nav = Nav::new(p);
    for backend in wgrl_engine::testing::backends("nav battery and dock") {
        let mut v = VecEnv::new(nav.clone(), 1, 0, backend).unwrap();
        // Driving drains the battery by the distance driven.
        let mut s = open_site(&nav, -2.0, 0.0, 0.0, (4.0, 0.0, 0.0));
        s.battery = 0.3;
        v.set_state(&[s]).unwrap();
        drive(&mut v, [1.0, 0.0], 10);
        let moved = v.get_state().unwrap()[0];
        let drained = 0.3 - moved.battery;
        assert!(
            (drained - p.battery_per_m * (moved.x + 2.0)).abs() < 1e-5,
            "drained {drained} over {} m",
            moved.x + 2.0
        );
        // Below 25 %, the next goal is the dock.
        let mut low = moved;
        (low.battery, low.v, low.since_progress) = (0.2, 0.0, 0);
        v.set_state(&[low]).unwrap();
        drive(&mut v, [0.0, 0.0], 3);
        let s = v.get_state().unwrap()[0];
        assert_eq!(s.docking, 1, "{}", backend.name());
        assert_eq!((s.goal_x, s.goal_y, s.goal_heading), (s.dock_x, s.dock_y, s.dock_heading));
        // At the dock, facing it: success, charged, counted; then back to proposed goals.
        let mut at_dock = s;
        (at_dock.x, at_dock.y, at_dock.heading) = (s.dock_x, s.dock_y, s.dock_heading);
        v.set_state(&[at_dock]).unwrap();
        drive(&mut v, [0.0, 0.0], 1);
        assert!(v.outputs().unwrap().success(0));
        let s = v.get_state().unwrap()[0];
        assert_eq!((s.battery, s.dock_visits, s.docking, s.fail_streak), (1.0, 1, 0, 0), "{}", backend.name());
        assert_ne!((s.goal_x, s.goal_y), (s.dock_x, s.dock_y));
    }
}

#[test]
fn coverage_counts_the_free_cells_visited() {
    let nav = Nav::new(site(7, 1));
    let mut s = open_site(&nav, 0.1, 0.1, 0.0, (3.0, 3.0, 0.0));
    // Cells of 10 m / 16 = 0.625 m, numbered y * 16 + x; the outermost ring's centres are
    // 0.3125 m from a wall, clear of the robot's radius (0.2 m): all 256 are free when empty.
    let free = nav.free_cells(&s);
    assert_eq!(free, [u32::MAX; COVER_WORDS]);
    s.visited = [0; COVER_WORDS];
    s.visited[0] = 0b101;
    s.visited[7] = 1 << 31;
    assert_eq!(Nav::coverage(&free, &s.visited), 3.0 / 256.0);
    // A keepout of 0.5 m at the centre removes the cells whose centre is within 0.5 + 0.2 m of
    // it: the four at (±0.3125, ±0.3125), cells 7 and 8 of rows 7 and 8.
    let mut zoned = s;
    (zoned.keep_x[0], zoned.keep_y[0], zoned.keep_r[0]) = (0.0, 0.0, 0.5);
    let zoned_free = nav.free_cells(&zoned);
    assert_eq!(zoned_free.iter().map(|r| r.count_ones()).sum::<u32>(), 252);
    for c in [7 * 16 + 7, 7 * 16 + 8, 8 * 16 + 7, 8 * 16 + 8] {
        assert_eq!(zoned_free[c / 32] >> (c % 32) & 1, 0, "cell {c}");
    }
    // A box along the west wall (x from -5 to -3.2) takes the first three columns: their
    // centres (x = -4.69, -4.06, -3.44) are inside it.
    let mut walled = s;
    (
        walled.ob_kind[0],
        walled.ob_x[0],
        walled.ob_y[0],
        walled.ob_a[0],
        walled.ob_b[0],
        walled.ob_c[0],
        walled.ob_s[0],
    ) = (wgrl_envs::nav::KIND_BOX, -4.1, 0.0, 0.9, 5.0, 1.0, 0.0);
    assert_eq!(nav.free_cells(&walled).iter().map(|r| r.count_ones()).sum::<u32>(), 256 - 16 * 3);
    // Stepping marks the robot's cell: (0.1 + 5) / 10 * 16 = 8.16, cell 8 * 16 + 8 = 136.
    for backend in wgrl_engine::testing::backends("nav coverage") {
        let mut v = VecEnv::new(nav.clone(), 1, 0, backend).unwrap();
        let mut fresh = s;
        fresh.visited = [0; COVER_WORDS];
        v.set_state(&[fresh]).unwrap();
        drive(&mut v, [0.0, 0.0], 1);
        let visited = v.get_state().unwrap()[0].visited;
        let mut want = [0; COVER_WORDS];
        want[136 / 32] = 1 << (136 % 32);
        assert_eq!(visited, want, "{}", backend.name());
        let summary: std::collections::HashMap<_, _> = v.summary().unwrap().into_iter().collect();
        assert!((summary["coverage"] - 1.0 / 256.0).abs() < 1e-12, "{summary:?}");
    }
}

#[test]
fn an_unseen_obstacle_stops_the_robot_but_not_the_rays() {
    for unseen in [0, 1] {
        let nav = Nav::new(Params { unseen_obstacle: unseen, ..site(7, 0) });
        for backend in wgrl_engine::testing::backends("nav unseen obstacle") {
            let mut s = open_site(&nav, 0.0, 0.0, 0.0, (-4.0, -4.0, 0.0));
            (s.ob_kind[0], s.ob_x[0], s.ob_y[0], s.ob_a[0], s.ob_b[0], s.ob_c[0], s.ob_s[0]) =
                (KIND_CIRCLE, 1.5, 0.0, 0.5, 0.0, 1.0, 0.0);
            let mut v = VecEnv::new(nav.clone(), 1, 0, backend).unwrap();
            v.set_state(&[s]).unwrap();
            let ahead = v.outputs().unwrap().obs[0];
            let want = if unseen == 1 { 1.0 } else { 1.0 / 4.0 };
            assert!((ahead - want).abs() < 1e-5, "{}: unseen {unseen}: ray ahead {ahead}", backend.name());
            drive(&mut v, [1.0, 0.0], 15);
            let s = v.get_state().unwrap()[0];
            assert!(s.collisions > 0 && s.x < 1.0 - 0.2 + 1e-5, "unseen {unseen}: {s:?}");
        }
    }
}

#[test]
fn parameters_are_set_by_name_and_bad_ones_refused() {
    let v = wgrl_envs::make("nav:site_seed=7,deploy=1,graph_spacing=1", 2, 0, Backend::Cpu).unwrap();
    assert_eq!(v.name(), "nav:deploy=1,site_seed=7", "the canonical name leaves defaults out, sorted");
    let params: std::collections::HashMap<_, _> = v.params().into_iter().collect();
    assert_eq!((params["site_seed"], params["deploy"], params["arena_half"]), (7.0, 1.0, 5.0));
    assert_eq!(wgrl_envs::make("nav", 1, 0, Backend::Cpu).unwrap().name(), "nav");
    assert_eq!(wgrl_envs::canonical_name("nav:w_keepout=0.3").unwrap(), "nav:w_keepout=0.3");
    let err = |name: &str| wgrl_envs::make(name, 1, 0, Backend::Cpu).err().expect(name).to_string();
    let e = err("nav:site_sed=7");
    assert!(e.contains("unknown parameter 'site_sed'") && e.contains("site_seed"), "{e}");
    assert!(err("nav:deploy=1").contains("deploy = 1 needs a site"));
    assert!(err("nav:site_seed=7,graph_spacing=0.5").contains("use at least"));
    assert!(err("nav:max_obstacles=9").contains("max_obstacles 9"));
    assert!(err("nav:site_seed").contains("not key=value"));
    assert!(err("nav:site_seed=x").contains("'x' is not a number"));
    assert!(err("nav:site_seed=1.5").contains("not a whole number"));
    assert!(err("nav:deploy=1,deploy=1").contains("given twice"));
    assert!(err("pendulum:site_seed=1").contains("unknown parameter"));
    // Any env's params can be set: pendulum's gravity.
    let g = wgrl_envs::make("pendulum:g=9.81", 1, 0, Backend::Cpu).unwrap();
    assert_eq!(g.name(), "pendulum:g=9.81");
}

/// A floor plan in a fresh temporary folder; its path.
fn plan_file(name: &str, text: &str) -> String {
    let dir = std::env::temp_dir().join(format!("wgrl-plan-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("plan.toml");
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

const OFFICE: &str = r#"
arena_half = 6.0
dock = { x = -5.0, y = -5.0, heading_deg = 90 }

[[obstacle]]
shape = "box"
x = 0.0
y = 1.0
half_x = 3.0
half_y = 0.2
angle_deg = 30

[[obstacle]]
shape = "circle"
x = 3.5
y = -3.0
r = 0.6

[[keepout]]
x = -3.0
y = 3.5
r = 0.7
"#;

#[test]
fn a_floor_plan_from_a_file_is_the_site_on_both_backends() {
    let path = plan_file("office", OFFICE);
    let name = format!("nav:plan={path},deploy=1");
    let nav = wgrl_envs::configure(Nav::default(), &name).unwrap();
    assert!(nav.at_site() && nav.params.arena_half == 6.0);
    let (sn, cs) = wgrl_engine::math::sincos(30f32.to_radians());
    for backend in wgrl_engine::testing::backends("nav floor plan") {
        let mut v = VecEnv::new(nav.clone(), 32, 1, backend).unwrap();
        for round in 0..3 {
            for s in v.get_state().unwrap() {
                let b = backend.name();
                assert_eq!(s.ob_kind, [2, 1, 0, 0, 0, 0, 0, 0], "{b}");
                assert_eq!(
                    (s.ob_x[0], s.ob_y[0], s.ob_a[0], s.ob_b[0], s.ob_c[0], s.ob_s[0]),
                    (0.0, 1.0, 3.0, 0.2, cs, sn)
                );
                assert_eq!((s.ob_x[1], s.ob_y[1], s.ob_a[1]), (3.5, -3.0, 0.6), "{b}");
                assert_eq!((s.keep_x, s.keep_y, s.keep_r), ([-3.0, 0.0], [3.5, 0.0], [0.7, 0.0]), "{b}");
                assert_eq!((s.dock_x, s.dock_y, s.dock_heading), (-5.0, -5.0, 90f32.to_radians()), "{b}");
                assert!(nav.clearance(&s, s.x, s.y) >= 0.2, "{b}: robot in an obstacle: {s:?}");
                assert!(round == 0 || s.goals_reached + s.stuck > 0 || s.x != 0.0);
            }
            v.step_policy(Policy::Expert { noise: 0.1 }, 300).unwrap();
        }
        let summary: std::collections::HashMap<_, _> = v.summary().unwrap().into_iter().collect();
        assert!(
            summary["goals_reached"] > 32.0,
            "{}: the expert reaches goals on the plan: {summary:?}",
            backend.name()
        );
    }
    // The recorded name keeps the plan, and rebuilds the same env from it.
    let recorded = wgrl_envs::make(&name, 1, 0, Backend::Cpu).unwrap().name().to_string();
    assert_eq!(recorded, format!("nav:arena_half=6,deploy=1,plan={path}"));
    assert_eq!(wgrl_envs::configure(Nav::default(), &recorded).unwrap().params, nav.params);
}

#[test]
fn bad_floor_plans_are_refused_with_what_is_wrong() {
    let err = |text: &str| {
        let path = plan_file(&format!("bad{}", text.len()), text);
        wgrl_envs::make(&format!("nav:plan={path}"), 1, 0, Backend::Cpu).err().expect(text).to_string()
    };
    let missing = wgrl_envs::make("nav:plan=/no/such/plan.toml", 1, 0, Backend::Cpu).err().unwrap().to_string();
    assert!(missing.contains("plan /no/such/plan.toml"), "{missing}");
    assert!(err("wall = 1").contains("unknown field `wall`"));
    assert!(err("[[obstacle]]\nshape = \"star\"\nx = 0\ny = 0").contains("star"));
    assert!(err("[[obstacle]]\nshape = \"circle\"\nx = 0\ny = 0\nr = -1").contains("obstacle 0: r -1 must be positive"));
    let nine = "[[obstacle]]\nshape = \"circle\"\nx = 0\ny = 0\nr = 0.1\n".repeat(9);
    assert!(err(&nine).contains("9 obstacles (at most 8)"));
    assert!(err("[[obstacle]]\nshape = \"circle\"\nx = 7\ny = 0\nr = 0.5").contains("outside the 5 m half-arena"));
    let e = err("dock = { x = 0, y = 0 }\n[[obstacle]]\nshape = \"circle\"\nx = 0\ny = 0\nr = 1");
    assert!(e.contains("the dock at (0, 0) is not free"), "{e}");
    let e = err("[[obstacle]]\nshape = \"box\"\nx = 0\ny = 0\nhalf_x = 4.9\nhalf_y = 4.9");
    assert!(e.contains("0 free nodes"), "{e}");
    let e = wgrl_envs::make("nav:site_seed=x", 1, 0, Backend::Cpu).err().unwrap().to_string();
    assert!(e.contains("'x' is not a number") && e.contains("plan=FILE"), "{e}");
}

#[test]
fn the_shipped_office_plan_is_a_site_the_expert_works_in() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/sites/office.toml");
    let nav = wgrl_envs::configure(Nav::default(), &format!("nav:plan={path},deploy=1")).unwrap();
    assert!(nav.free_nodes() > 80, "{} free nodes of 144", nav.free_nodes());
    let mut v = VecEnv::new(nav, 16, 0, Backend::Cpu).unwrap();
    v.step_policy(Policy::Expert { noise: 0.1 }, 3000).unwrap();
    let summary: std::collections::HashMap<_, _> = v.summary().unwrap().into_iter().collect();
    assert!(summary["goals_reached"] > 16.0 * 5.0 && summary["collisions"] == 0.0, "{summary:?}");
    assert!(summary["coverage"] > 0.3, "{summary:?}");
}
