//! Scene descriptions: what an env state looks like, as coloured primitives with poses, for the
//! renderer and for Foxglove's 3-D panel (`foxglove.SceneUpdate` has the same primitives).
//! World frame: z up, metres.

/// A unit quaternion `[x, y, z, w]` (Foxglove's order).
pub type Quat = [f32; 4];

pub const IDENTITY: Quat = [0.0, 0.0, 0.0, 1.0];

/// The rotation `Rz(yaw) Ry(pitch)` (the arm model's convention) as a quaternion. The half
/// angles go through the engine's own `sincos`, so recorded scenes are the same bits everywhere.
pub fn yaw_pitch(yaw: f32, pitch: f32) -> Quat {
    let (sy, cy) = crate::math::sincos(0.5 * yaw);
    let (sp, cp) = crate::math::sincos(0.5 * pitch);
    [-sy * sp, cy * sp, sy * cp, cy * cp]
}

/// Rotation about the x axis.
pub fn about_x(angle: f32) -> Quat {
    let (s, c) = crate::math::sincos(0.5 * angle);
    [s, 0.0, 0.0, c]
}

/// Rotation about the y axis.
pub fn about_y(angle: f32) -> Quat {
    let (s, c) = crate::math::sincos(0.5 * angle);
    [0.0, s, 0.0, c]
}

/// `a` then `b` in the body frame (the Hamilton product a·b).
pub fn compose(a: Quat, b: Quat) -> Quat {
    (glam::Quat::from_array(a) * glam::Quat::from_array(b)).to_array()
}

/// Shapes in their own frame (centred at the pose's position).
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A box with these half extents along its x, y, z.
    Cuboid {
        half: [f32; 3],
    },
    Sphere {
        radius: f32,
    },
    /// A cylinder along its own z axis.
    Cylinder {
        radius: f32,
        half_height: f32,
    },
    /// A capsule along its own z axis (`half_height` between the centres of its caps).
    Capsule {
        radius: f32,
        half_height: f32,
    },
    /// A rectangle in its own x-y plane, facing +z.
    Plane {
        half: [f32; 2],
    },
    /// A line through points in the world frame (the pose is ignored), drawn as a tube.
    Polyline {
        points: Vec<[f32; 3]>,
        radius: f32,
    },
}

/// One coloured primitive.
#[derive(Clone, Debug, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub pos: [f32; 3],
    pub rot: Quat,
    /// Linear RGBA in [0, 1].
    pub color: [f32; 4],
}

impl Primitive {
    pub fn cuboid(pos: [f32; 3], rot: Quat, half: [f32; 3], color: [f32; 4]) -> Self {
        Self { shape: Shape::Cuboid { half }, pos, rot, color }
    }
    pub fn sphere(pos: [f32; 3], radius: f32, color: [f32; 4]) -> Self {
        Self { shape: Shape::Sphere { radius }, pos, rot: IDENTITY, color }
    }
    pub fn cylinder(pos: [f32; 3], rot: Quat, radius: f32, half_height: f32, color: [f32; 4]) -> Self {
        Self { shape: Shape::Cylinder { radius, half_height }, pos, rot, color }
    }
    pub fn capsule(pos: [f32; 3], rot: Quat, radius: f32, half_height: f32, color: [f32; 4]) -> Self {
        Self { shape: Shape::Capsule { radius, half_height }, pos, rot, color }
    }
    /// A capsule from `a` to `b` (a limb).
    pub fn segment(a: [f32; 3], b: [f32; 3], radius: f32, color: [f32; 4]) -> Self {
        let (a, b) = (glam::Vec3::from(a), glam::Vec3::from(b));
        let (d, mid) = (b - a, (0.5 * (a + b)).to_array());
        let len = d.length();
        if len < 1e-9 {
            return Self::sphere(mid, radius, color);
        }
        // The shortest rotation taking +z along the segment (a half turn when it points down).
        let rot = glam::Quat::from_rotation_arc(glam::Vec3::Z, d / len).to_array();
        Self::capsule(mid, rot, radius, 0.5 * len, color)
    }
}

/// Which camera to look through: the env's fixed third-person view, or one on the gripper
/// ([CopRL]'s wrist camera; arm envs only).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    Third,
    Wrist,
}

impl std::str::FromStr for View {
    type Err = crate::Error;
    fn from_str(s: &str) -> Result<Self, crate::Error> {
        match s {
            "third" => Ok(View::Third),
            "wrist" => Ok(View::Wrist),
            _ => Err(crate::Error::Invalid { field: "camera".into(), reason: format!("'{s}' is not third or wrist") }),
        }
    }
}

/// A pinhole camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: [f32; 3],
    pub target: [f32; 3],
    pub up: [f32; 3],
    /// Vertical field of view (rad).
    pub fov_y: f32,
}

impl Camera {
    /// Looking from `eye` at `target`, z up, 50° field of view.
    pub fn looking(eye: [f32; 3], target: [f32; 3]) -> Self {
        Self { eye, target, up: [0.0, 0.0, 1.0], fov_y: 50f32.to_radians() }
    }

    /// The view-projection matrix for WebGPU clip space (depth in [0, 1]), column-major.
    pub fn view_proj(&self, aspect: f32) -> [[f32; 4]; 4] {
        use glam::{Mat4, Vec3};
        let view = Mat4::look_at_rh(Vec3::from(self.eye), Vec3::from(self.target), Vec3::from(self.up));
        (Mat4::perspective_rh(self.fov_y, aspect, 0.01, 50.0) * view).to_cols_array_2d()
    }
}

/// Colours shared by the envs' scenes, so the same thing looks the same everywhere.
pub mod colors {
    pub const FLOOR: [f32; 4] = [0.55, 0.55, 0.52, 1.0];
    pub const TABLE: [f32; 4] = [0.62, 0.5, 0.38, 1.0];
    pub const FIXTURE: [f32; 4] = [0.35, 0.38, 0.45, 1.0];
    pub const OBJECT: [f32; 4] = [0.85, 0.3, 0.2, 1.0];
    pub const ROBOT: [f32; 4] = [0.2, 0.45, 0.85, 1.0];
    pub const ROBOT_B: [f32; 4] = [0.2, 0.7, 0.45, 1.0];
    pub const GOAL: [f32; 4] = [0.25, 0.8, 0.3, 0.6];
    pub const KEEPOUT: [f32; 4] = [0.9, 0.2, 0.2, 0.5];
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rotates v by q (q v q*).
    fn apply(q: Quat, v: [f32; 3]) -> [f32; 3] {
        let p = compose(compose(q, [v[0], v[1], v[2], 0.0]), [-q[0], -q[1], -q[2], q[3]]);
        [p[0], p[1], p[2]]
    }

    #[test]
    fn the_camera_puts_its_target_at_the_centre_and_depth_in_range() {
        let cam = Camera::looking([1.0, -2.0, 1.5], [0.1, 0.2, 0.0]);
        let m = cam.view_proj(1.5);
        let project = |p: [f32; 3]| {
            let v: Vec<f32> = (0..4).map(|r| m[0][r] * p[0] + m[1][r] * p[1] + m[2][r] * p[2] + m[3][r]).collect();
            [v[0] / v[3], v[1] / v[3], v[2] / v[3]]
        };
        let c = project(cam.target);
        assert!(c[0].abs() < 1e-5 && c[1].abs() < 1e-5 && c[2] > 0.0 && c[2] < 1.0, "{c:?}");
        // Above the target is up on the screen.
        assert!(project([0.1, 0.2, 0.3])[1] > 0.0);
        assert_eq!("wrist".parse::<View>().unwrap(), View::Wrist);
        assert!("side".parse::<View>().is_err());
    }

    #[test]
    fn a_segment_spans_its_end_points() {
        for (a, b) in
            [([0.0, 0.0, 0.0], [0.3, -0.2, 0.1]), ([1.0, 1.0, 1.0], [1.0, 1.0, 0.5]), ([0.0; 3], [0.0, 0.0, 2.0])]
        {
            let p = Primitive::segment(a, b, 0.01, [1.0; 4]);
            let Shape::Capsule { half_height, .. } = p.shape else { panic!() };
            let tip = apply(p.rot, [0.0, 0.0, half_height]);
            for k in 0..3 {
                assert!((p.pos[k] + tip[k] - b[k]).abs() < 1e-6, "{a:?} -> {b:?}: {:?}", p);
            }
        }
    }

    #[test]
    fn yaw_pitch_matches_the_arm_convention() {
        // Rz(yaw) Ry(pitch) applied to x: (cy cp, sy cp, -sp).
        let (yaw, pitch) = (0.7f32, 0.4f32);
        let x = apply(yaw_pitch(yaw, pitch), [1.0, 0.0, 0.0]);
        let want = [yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), -pitch.sin()];
        for k in 0..3 {
            assert!((x[k] - want[k]).abs() < 1e-6, "{x:?} vs {want:?}");
        }
        let q = compose(about_x(0.3), about_y(-0.2));
        assert!((q.iter().map(|c| c * c).sum::<f32>() - 1.0).abs() < 1e-6);
        let z = apply(about_x(std::f32::consts::FRAC_PI_2), [0.0, 0.0, 1.0]);
        assert!((z[1] + 1.0).abs() < 1e-6, "about x takes z to -y: {z:?}");
    }
}
