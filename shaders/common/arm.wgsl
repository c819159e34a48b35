// The arm model shared by the manipulation envs: the same as envs/src/arm.rs, function for
// function. Vectors in the state are array<f32, 3> (4-byte aligned, as in Rust); the math here
// uses vec3 and mat3x3 (column-major: m[c] is column c).
#import common/math

const FRAC_PI_2: f32 = 1.57079632679490;

struct Command {
    vel: vec3<f32>,
    yaw_rate: f32,
    pitch_rate: f32,
    close: bool,
}

struct Grip {
    local: vec3<f32>,
    width: f32,
    held_width: f32,
    graspable: bool,
}

fn v3(a: array<f32, 3>) -> vec3<f32> {
    return vec3<f32>(a[0], a[1], a[2]);
}

fn a3(v: vec3<f32>) -> array<f32, 3> {
    return array<f32, 3>(v.x, v.y, v.z);
}

fn command_from_action(t: vec3<f32>, pitch: f32, yaw: f32, grip: f32) -> Command {
    let v = vec3<f32>(clip(t.x, -1.0, 1.0), clip(t.y, -1.0, 1.0), clip(t.z, -1.0, 1.0)) * ARM_V_MAX;
    return Command(v, clip(yaw, -1.0, 1.0) * ARM_ROT_RATE, clip(pitch, -1.0, 1.0) * ARM_ROT_RATE, grip > 0.0);
}

fn arm_at(pos: vec3<f32>, yaw: f32, pitch: f32) -> Arm {
    return Arm(a3(pos), yaw, pitch, array<f32, 3>(0.0, 0.0, 0.0), ARM_WIDTH_OPEN, 0u);
}

// Rz(yaw) Ry(pitch), as arm::rot (columns: the gripper's x, y and z axes).
fn rot(yaw: f32, pitch: f32) -> mat3x3<f32> {
    let y = sincos(yaw);
    let p = sincos(pitch);
    return mat3x3<f32>(
        vec3<f32>(y.y * p.y, y.x * p.y, -p.x),
        vec3<f32>(-y.x, y.y, 0.0),
        vec3<f32>(y.y * p.x, y.x * p.x, p.y),
    );
}

fn arm_rot(a: Arm) -> mat3x3<f32> {
    return rot(a.yaw, a.pitch);
}

fn arm_drive(arm: Arm, cmd: Command, h: f32) -> Arm {
    var a = arm;
    let lo = ARM_WORKSPACE_LO;
    let hi = ARM_WORKSPACE_HI;
    let vc = cmd.vel;
    for (var k = 0u; k < 3u; k = k + 1u) {
        let v = arm.vel[k] + clip(vc[k] - arm.vel[k], -ARM_ACC_MAX * h, ARM_ACC_MAX * h);
        let p = arm.pos[k] + v * h;
        a.pos[k] = clip(p, lo[k], hi[k]);
        a.vel[k] = select(0.0, v, a.pos[k] == p);
    }
    a.yaw = clip(arm.yaw + cmd.yaw_rate * h, -ARM_YAW_LIMIT, ARM_YAW_LIMIT);
    a.pitch = clip(arm.pitch + cmd.pitch_rate * h, ARM_PITCH_LO, ARM_PITCH_HI);
    return a;
}

fn arm_fingers(a: Arm, close: bool, stop: f32, h: f32) -> f32 {
    if close {
        return max(a.width - ARM_WIDTH_RATE * h, stop);
    }
    return min(a.width + ARM_WIDTH_RATE * h, ARM_WIDTH_OPEN);
}

// Half extent along gripper axis k of a box with rotation rel (in the gripper frame).
fn extent_along(rel: mat3x3<f32>, half: vec3<f32>, k: u32) -> f32 {
    return abs(rel[0][k]) * half.x + abs(rel[1][k]) * half.y + abs(rel[2][k]) * half.z;
}

fn grip(arm_r: mat3x3<f32>, tcp: vec3<f32>, pos: vec3<f32>, r: mat3x3<f32>, half: vec3<f32>) -> Grip {
    let local = transpose(arm_r) * (pos - tcp);
    let rel = transpose(arm_r) * r;
    let extent = extent_along(rel, half, 0u);
    let c0 = abs(rel[0][0]);
    let c1 = abs(rel[1][0]);
    let c2 = abs(rel[2][0]);
    var cos_skew = c2;
    var across = half.z;
    if c0 >= c1 && c0 >= c2 {
        cos_skew = c0;
        across = half.x;
    } else if c1 >= c2 {
        cos_skew = c1;
        across = half.y;
    }
    let square = cos_skew >= ARM_SQUARE_COS;
    let between = abs(local.x) <= ARM_CENTRE_TOL && abs(local.y) <= ARM_FINGER_HALF_WIDTH + extent_along(rel, half, 1u)
        && local.z >= -extent_along(rel, half, 2u) && local.z <= ARM_FINGER_LENGTH;
    return Grip(local, 2.0 * extent, 2.0 * across, square && between);
}

// Half extents along the frame's axes of a cube of half size h with rotation rel in it.
fn cube_extents(rel: mat3x3<f32>, h: f32) -> vec3<f32> {
    let a = abs(rel[0]) + abs(rel[1]) + abs(rel[2]);
    return a * h;
}

// The angle of a rotation from its chord ‖rel − I‖, as arm::angle.
fn rot_angle(rel: mat3x3<f32>) -> f32 {
    let d = (rel[0][0] - 1.0) * (rel[0][0] - 1.0) + (rel[1][1] - 1.0) * (rel[1][1] - 1.0) + (rel[2][2] - 1.0) * (rel[2][2] - 1.0);
    var off = rel[1][0] * rel[1][0] + rel[2][0] * rel[2][0] + rel[0][1] * rel[0][1];
    off = off + rel[2][1] * rel[2][1] + rel[0][2] * rel[0][2] + rel[1][2] * rel[1][2];
    return chord_angle(d + off);
}

// (largest |entry| of row r, sum of squares of the other two), as in arm::cube_angle.
fn row_split(rel: mat3x3<f32>, r: u32) -> vec2<f32> {
    let a = abs(rel[0][r]);
    let b = abs(rel[1][r]);
    let c = abs(rel[2][r]);
    if a >= b && a >= c {
        return vec2<f32>(a, b * b + c * c);
    }
    if b >= c {
        return vec2<f32>(b, a * a + c * c);
    }
    return vec2<f32>(c, a * a + b * b);
}

fn cube_angle(rel: mat3x3<f32>) -> f32 {
    let r0 = row_split(rel, 0u);
    let r1 = row_split(rel, 1u);
    let r2 = row_split(rel, 2u);
    let d = (r0.x - 1.0) * (r0.x - 1.0) + (r1.x - 1.0) * (r1.x - 1.0) + (r2.x - 1.0) * (r2.x - 1.0);
    return chord_angle(d + r0.y + r1.y + r2.y);
}

fn chord_angle(sq: f32) -> f32 {
    return 2.0 * asin_poly(sqrt(sq) * (0.25 * 1.41421356237310));
}

fn nearest_quarter(a: f32, near: f32) -> f32 {
    return a - FRAC_PI_2 * floor((a - near) / FRAC_PI_2 + 0.5);
}

fn nearest_half(a: f32, near: f32) -> f32 {
    return a - PI * floor((a - near) / PI + 0.5);
}

// arm::pose_reward: the dense reward r_p + r_p r_o toward a sub-goal pose.
fn pose_reward(pos: vec3<f32>, r: mat3x3<f32>, goal: vec3<f32>, goal_r: mat3x3<f32>, sigma_pos: f32, sigma_rot: f32) -> f32 {
    let r_p = exp(-length(pos - goal) / sigma_pos);
    return r_p + r_p * exp(-rot_angle(transpose(goal_r) * r) / sigma_rot);
}

// arm::steer without the noise: the commands (translation, pitch and yaw rates, gripper).
struct Steer {
    t: vec3<f32>,
    pitch: f32,
    yaw: f32,
    grip: f32,
}

fn steer(arm: Arm, goal: vec3<f32>, yaw: f32, pitch: f32, close: bool) -> Steer {
    let v = (goal - v3(arm.pos)) * (5.0 / ARM_V_MAX);
    let fast = max(max(max(abs(v.x), abs(v.y)), abs(v.z)), 1.0);
    let gain = 5.0 / ARM_ROT_RATE;
    return Steer(v / fast, clip((pitch - arm.pitch) * gain, -1.0, 1.0), clip((yaw - arm.yaw) * gain, -1.0, 1.0), select(-1.0, 1.0, close));
}

// arm::approach: the TCP goal and whether to close, to grasp at `site`.
struct Approach {
    goal: vec3<f32>,
    close: bool,
}

// arm::held_back: how far an expert holds back from its next move at `miss` tolerances.
fn held_back(miss: f32) -> f32 {
    return clip(miss - 0.5, 0.0, 1.0);
}

fn approach(arm: Arm, site: vec3<f32>, yaw: f32, narrow: f32) -> Approach {
    let dx = site.x - arm.pos[0];
    let dy = site.y - arm.pos[1];
    let closing = arm.width < ARM_WIDTH_OPEN - 0.001 && arm.width >= narrow;
    let tol = select(0.004, 0.007, closing);
    let yaw_tol = select(0.08, 0.15, closing);
    let miss = max(sqrt(dx * dx + dy * dy) / tol, abs(yaw - arm.yaw) / yaw_tol);
    let low = abs(arm.pos[2] - site.z) < select(0.005, 0.01, closing);
    var goal = site;
    goal.z = goal.z + 0.04 * held_back(miss);
    return Approach(goal, miss < 1.0 && low && arm.width >= narrow);
}

// A top-down arm's observation: TCP position, yaw, TCP velocity, finger width, held (as
// Arm::observation).
fn arm_observation(a: Arm) -> array<f32, 9> {
    return array<f32, 9>(a.pos[0], a.pos[1], a.pos[2], a.yaw, a.vel[0], a.vel[1], a.vel[2], a.width, f32(a.held));
}
