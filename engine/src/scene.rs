//! Scene descriptions: what an env state looks like, as coloured primitives with poses, for the
//! renderer and for Foxglove's 3-D panel (`foxglove.SceneUpdate` has the same primitives).
//! World frame: z up, metres.

/// A unit quaternion `[x, y, z, w]` (Foxglove's order).
pub type Quat = [f32; 4];

pub const IDENTITY: Quat = [0.0, 0.0, 0.0, 1.0];

/// The rotation `Rz(yaw) Ry(pitch)` (the arm model's convention) as a quaternion.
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
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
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
