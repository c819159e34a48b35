//! Floor plans: a user's own site for `nav`, from a TOML file (`--env nav:plan=office.toml`).
//!
//! ```toml
//! arena_half = 6.0                                 # optional: a 12 m x 12 m walled floor
//! dock = { x = -5.0, y = -5.0, heading_deg = 90 }  # optional: else drawn on a free node
//!
//! [[obstacle]]                                     # at most 8, in state slot order
//! shape = "box"                                    # a rectangle, rotated by angle_deg
//! x = -2.0
//! y = 0.0
//! half_x = 1.5
//! half_y = 0.2
//! angle_deg = 30
//!
//! [[obstacle]]
//! shape = "circle"
//! x = 1.0
//! y = 2.0
//! r = 0.5
//!
//! [[keepout]]                                      # at most 2 discs
//! x = 3.0
//! y = 3.0
//! r = 0.6
//! ```
//!
//! Obstacles are nav's two shapes, circles and rotated rectangles: a polygon of another shape
//! has to be drawn as rectangles. The first obstacle is the one `unseen_obstacle` hides. The
//! plan is copied into `Params` (the kernel's uniform), so both backends build the same site.

use super::{Nav, Params, PlanObstacle, PlanPose, PlanZone, KEEPOUTS, KIND_BOX, KIND_CIRCLE, KIND_NONE, MAX_OBSTACLES};
use serde::Deserialize;
use wgrl_engine::math::sincos;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlanFile {
    arena_half: Option<f32>,
    dock: Option<Dock>,
    #[serde(default)]
    obstacle: Vec<Obstacle>,
    #[serde(default)]
    keepout: Vec<Disc>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Dock {
    x: f32,
    y: f32,
    #[serde(default)]
    heading_deg: f32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Disc {
    x: f32,
    y: f32,
    r: f32,
}

#[derive(Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
enum Obstacle {
    Circle {
        x: f32,
        y: f32,
        r: f32,
    },
    Box {
        x: f32,
        y: f32,
        half_x: f32,
        half_y: f32,
        #[serde(default)]
        angle_deg: f32,
    },
}

/// Reads the floor plan at `path` into `params` (its layout, dock and arena size); an error
/// names the file and what is wrong in it.
pub fn load(params: &mut Params, path: &std::path::Path) -> Result<(), String> {
    let at = |e: String| format!("plan {}: {e}", path.display());
    let text = std::fs::read_to_string(path).map_err(|e| at(e.to_string()))?;
    let plan: PlanFile = toml::from_str(&text).map_err(|e| at(e.to_string()))?;
    apply(params, &plan).map_err(at)
}

fn apply(params: &mut Params, plan: &PlanFile) -> Result<(), String> {
    if plan.obstacle.len() > MAX_OBSTACLES {
        return Err(format!("{} obstacles (at most {MAX_OBSTACLES})", plan.obstacle.len()));
    }
    if plan.keepout.len() > KEEPOUTS {
        return Err(format!("{} keepouts (at most {KEEPOUTS})", plan.keepout.len()));
    }
    if let Some(a) = plan.arena_half {
        params.arena_half = a;
    }
    params.plan_obstacles = [PlanObstacle { kind: KIND_NONE, c: 1.0, ..Default::default() }; MAX_OBSTACLES];
    for (k, o) in plan.obstacle.iter().enumerate() {
        let slot = &mut params.plan_obstacles[k];
        match *o {
            Obstacle::Circle { x, y, r } => {
                positive(&format!("obstacle {k}"), &[("r", r)])?;
                *slot = PlanObstacle { kind: KIND_CIRCLE, x, y, a: r, b: 0.0, c: 1.0, s: 0.0, _pad: 0.0 };
            }
            Obstacle::Box { x, y, half_x, half_y, angle_deg } => {
                positive(&format!("obstacle {k}"), &[("half_x", half_x), ("half_y", half_y)])?;
                let (sn, cs) = sincos(angle_deg.to_radians());
                *slot = PlanObstacle { kind: KIND_BOX, x, y, a: half_x, b: half_y, c: cs, s: sn, _pad: 0.0 };
            }
        }
    }
    params.plan_keepouts = [PlanZone::default(); KEEPOUTS];
    for (z, d) in plan.keepout.iter().enumerate() {
        positive(&format!("keepout {z}"), &[("r", d.r)])?;
        params.plan_keepouts[z] = PlanZone { x: d.x, y: d.y, r: d.r, _pad: 0.0 };
    }
    params.plan_dock = match &plan.dock {
        Some(d) => PlanPose { x: d.x, y: d.y, heading: d.heading_deg.to_radians(), given: 1 },
        None => PlanPose::default(),
    };
    params._plan = 1;
    Ok(())
}

/// Sizes must be positive numbers (NaN is not).
fn positive(what: &str, values: &[(&str, f32)]) -> Result<(), String> {
    for &(name, v) in values {
        if v.is_nan() || v <= 0.0 {
            return Err(format!("{what}: {name} {v} must be positive"));
        }
    }
    Ok(())
}

/// What only the whole env can say of a plan (after every parameter is set): everything lies
/// inside the arena, the dock is free, and the goal graph has room for a start and a goal.
pub fn check(nav: &Nav) -> Result<(), String> {
    let p = &nav.params;
    let a = p.arena_half;
    let inside = |x: f32, y: f32| x.is_finite() && y.is_finite() && x.abs() < a && y.abs() < a;
    for (k, o) in p.plan_obstacles.iter().enumerate() {
        if o.kind != KIND_NONE && !inside(o.x, o.y) {
            return Err(format!("plan: obstacle {k} at ({}, {}) lies outside the {a} m half-arena", o.x, o.y));
        }
    }
    for (z, k) in p.plan_keepouts.iter().enumerate() {
        if k.r > 0.0 && !inside(k.x, k.y) {
            return Err(format!("plan: keepout {z} at ({}, {}) lies outside the {a} m half-arena", k.x, k.y));
        }
    }
    let d = &p.plan_dock;
    if d.given != 0 {
        let layout = nav.site_layout();
        if !inside(d.x, d.y) || !nav.free_spawn(&layout, d.x, d.y) {
            return Err(format!("plan: the dock at ({}, {}) is not free space the robot fits in", d.x, d.y));
        }
    }
    let free = nav.free_nodes();
    if free < 2 {
        return Err(format!(
            "plan: {free} free nodes on its goal graph (graph_spacing {} m); a site needs at least 2",
            p.graph_spacing
        ));
    }
    Ok(())
}
