//! Every WGSL file parses and validates with naga (no adapter needed), and the Rust and WGSL
//! layouts of every shared struct are equal (sizes and field offsets, from naga's layouter).

use std::mem::{offset_of, size_of};
use wgrl_engine::shader::{self, struct_layout};
use wgrl_engine::{env_kernel, Env};

const SHADERS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");

/// Composes and validates an env kernel, panicking with naga's message.
fn kernel<E: Env>(env: &E) -> naga::Module {
    let wgsl = env_kernel(env).unwrap_or_else(|e| panic!("{e}"));
    shader::validate(env.spec().name, &wgsl).unwrap()
}

#[test]
fn every_wgsl_file_validates() {
    let mut seen = 0;
    for dir in ["common", "envs", "render"] {
        for entry in std::fs::read_dir(format!("{SHADERS}/{dir}")).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_stem().unwrap().to_str().unwrap().to_string();
            let src = std::fs::read_to_string(&path).unwrap();
            let wgsl = match (dir, name.as_str()) {
                // The runtime needs an env around it: it is validated inside every env kernel.
                ("common", "runtime") => continue,
                ("common" | "render", _) => shader::compose(&name, &src).unwrap(),
                // Env kernels are validated below, as their envs compose them.
                _ => {
                    let used = wgrl_envs::NAMES.iter().any(|n| wgrl_envs::wgsl(n).unwrap().contains(&src));
                    assert!(used, "shaders/envs/{name}.wgsl belongs to no env");
                    continue;
                }
            };
            shader::validate(&name, &wgsl).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            seen += 1;
        }
    }
    assert!(seen >= 4, "found only {seen} shaders under {SHADERS}");
    for name in wgrl_envs::NAMES {
        let wgsl = shader::compose_env(name, wgrl_envs::wgsl(name).unwrap()).unwrap();
        shader::validate(name, &wgsl).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

/// Asserts that WGSL `name` has Rust's size and the given member offsets.
fn same_layout(module: &naga::Module, name: &str, size: usize, offsets: &[(&str, usize)]) {
    let (wgsl_size, members) = struct_layout(module, name).unwrap_or_else(|| panic!("no WGSL struct {name}"));
    assert_eq!(wgsl_size as usize, size, "{name}: WGSL size {wgsl_size}, Rust size {size}");
    for (field, off) in offsets {
        let (_, w) =
            members.iter().find(|(m, _)| m == field).unwrap_or_else(|| panic!("{name}.{field} missing in WGSL"));
        assert_eq!(*w as usize, *off, "{name}.{field}: WGSL offset {w}, Rust offset {off}");
    }
    assert_eq!(
        members.len(),
        offsets.len() + members.iter().filter(|(m, _)| m.starts_with("pad")).count(),
        "{name}: members {members:?}"
    );
}

/// `[(field name, Rust offset)]` of a struct's fields.
macro_rules! offsets {
    ($t:ty; $($f:ident),* $(,)?) => { &[$((stringify!($f), offset_of!($t, $f))),*] };
}

#[test]
fn runtime_structs_match_rust() {
    use wgrl_engine::Episode;
    let m = kernel(&wgrl_envs::Pendulum::default());
    same_layout(
        &m,
        "Episode",
        size_of::<Episode>(),
        offsets!(Episode; index, length, ret, final_length, final_return, successes),
    );
}

#[test]
fn pendulum_layouts_match_rust() {
    use wgrl_envs::pendulum::{Params, State};
    let m = kernel(&wgrl_envs::Pendulum::default());
    same_layout(&m, "State", size_of::<State>(), offsets!(State; theta, theta_dot));
    same_layout(&m, "Params", size_of::<Params>(), offsets!(Params; g, m, l, dt, max_speed, max_torque));
}

#[test]
fn nav_layouts_match_rust() {
    use wgrl_envs::nav::{Params, State};
    let m = kernel(&wgrl_envs::Nav::default());
    let state = offsets!(State; x, y, heading, v, w, goal_x, goal_y, goal_heading, collisions,
        ob_kind, ob_x, ob_y, ob_a, ob_b, ob_c, ob_s, keep_x, keep_y, keep_r);
    same_layout(&m, "State", size_of::<State>(), state);
    let params = offsets!(Params; arena_half, robot_radius, max_range, dt, acc_v, acc_w, goal_radius, goal_cos_tol,
        min_obstacles, max_obstacles, circle_r_min, circle_r_max, box_half_min, box_half_max, keep_r_min, keep_r_max,
        spawn_margin, min_goal_dist, w_progress, w_collision, w_keepout);
    same_layout(&m, "Params", size_of::<Params>(), params);
}

#[test]
fn insert_layouts_match_rust() {
    use wgrl_envs::arm::Arm;
    use wgrl_envs::insert::{Params, State};
    for env in [wgrl_envs::Insert::top(), wgrl_envs::Insert::side()] {
        let m = kernel(&env);
        same_layout(&m, "Arm", size_of::<Arm>(), offsets!(Arm; pos, yaw, pitch, vel, width, held));
        let state = offsets!(State; arm, cube, cube_yaw, cube_pitch, cube_vz, grasp, hole, hole_yaw, tilt, cube_half,
            clearance, friction, hole_depth, max_stage, contact);
        same_layout(&m, "State", size_of::<State>(), state);
        let params = offsets!(Params; dt, cube_half_min, cube_half_max, clearance_min, clearance_max, friction_min,
            friction_max, depth_min, depth_max, tilt_min, tilt_max, hole_yaw_max, seat_tol, pos_tol, ori_tol, w_stage,
            w_success, w_dense, w_contact, sigma_pos, sigma_rot);
        same_layout(&m, "Params", size_of::<Params>(), params);
    }
}

#[test]
fn drawer_layouts_match_rust() {
    use wgrl_envs::drawer::{Params, State};
    let m = kernel(&wgrl_envs::Drawer::default());
    let state = offsets!(State; arm, front, yaw, travel, opening, speed, friction, handle_r, handle_half, grasp_along,
        grasp_up, bound, lateral, max_stage);
    same_layout(&m, "State", size_of::<State>(), state);
    let params = offsets!(Params; dt, yaw_max, travel_min, travel_max, friction_min, friction_max, handle_r_min,
        handle_r_max, height_min, height_max, coast_decel, slip_offset, open_frac, rest_speed, w_stage, w_success,
        w_dense, w_bind, sigma_pos, sigma_rot);
    same_layout(&m, "Params", size_of::<Params>(), params);
}

#[test]
fn handover_layouts_match_rust() {
    use wgrl_envs::handover::{Params, State};
    let m = kernel(&wgrl_envs::Handover::default());
    let state = offsets!(State; a, b, bar, bar_yaw, bar_vz, grip_a, rel_a, grip_b, rel_b, half, zone, zone_r, leader,
        handed, max_stage, contact);
    same_layout(&m, "State", size_of::<State>(), state);
    let params = offsets!(Params; dt, half_x_min, half_x_max, half_y_min, half_y_max, zone_r, slip_offset, slip_yaw,
        drop_height, rest_height, w_stage, w_success, w_dense, w_drop, sigma_pos, sigma_rot);
    same_layout(&m, "Params", size_of::<Params>(), params);
}

#[test]
fn quadruped_layouts_match_rust() {
    use wgrl_envs::quadruped::{Params, State};
    for env in [wgrl_envs::Quadruped::default(), wgrl_envs::Quadruped::nav()] {
        let m = kernel(&env);
        let state = offsets!(State; pos, quat, vel, omega, q, qd, last_action, anchor, force, air, command, goal,
            friction, added_mass, kp_scale, kd_scale, contact, key, step);
        same_layout(&m, "State", size_of::<State>(), state);
        let params = offsets!(Params; dt, mass, inertia_x, inertia_y, inertia_z, rotor_inertia, kp, kd, gain_jitter,
            contact_k, contact_c, friction_min, friction_max, added_mass_min, added_mass_max, push_interval,
            push_speed, command_vx, command_vy, command_wz, command_interval, command_zero, obs_noise, min_height,
            min_up, tracking_sigma, w_lin_vel, w_ang_vel, w_lin_vel_z, w_ang_vel_xy, w_orientation, w_torques,
            w_action_rate, w_air_time, air_threshold, w_termination, nav, goal_min, goal_max, goal_radius, w_goal,
            w_step, w_effort);
        same_layout(&m, "Params", size_of::<Params>(), params);
    }
}

#[test]
fn belt_layouts_match_rust() {
    use wgrl_envs::belt::{Params, State};
    let m = kernel(&wgrl_envs::Belt::default());
    let state = offsets!(State; arm, x, prev, pulley_a, pulley_b, rest_length, stretch_k, bend_k, damping,
        table_friction, pinched, max_stage);
    same_layout(&m, "State", size_of::<State>(), state);
    let params = offsets!(Params; dt, spacing_min, spacing_max, stretch_k_min, stretch_k_max, bend_k_min, bend_k_max,
        damping_min, damping_max, friction_min, friction_max, slack_min, slack_max, max_stretch, w_stage, w_success,
        w_dense, sigma_pos, sigma_rot);
    same_layout(&m, "Params", size_of::<Params>(), params);
}
