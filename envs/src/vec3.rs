//! 3-vectors and row-major 3x3 matrices as plain arrays, the algebra every 3-D env uses. The
//! operations keep the order of their WGSL twins (`vec3`, `mat3x3` in the kernels): sums are
//! written out term by term so both backends round the same way.

pub type V3 = [f32; 3];
/// Row-major 3x3 matrix: `m[row][col]`.
pub type M3 = [[f32; 3]; 3];

#[inline(always)]
pub fn add(a: &V3, b: &V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline(always)]
pub fn sub(a: &V3, b: &V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline(always)]
pub fn scale(a: &V3, k: f32) -> V3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

#[inline(always)]
pub fn dot(a: &V3, b: &V3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
pub fn norm(a: &V3) -> f32 {
    dot(a, a).sqrt()
}

/// `m v`.
#[inline(always)]
pub fn mul(m: &M3, v: &V3) -> V3 {
    [dot(&m[0], v), dot(&m[1], v), dot(&m[2], v)]
}

/// `mᵀ v`.
#[inline(always)]
pub fn mul_t(m: &M3, v: &V3) -> V3 {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

/// `aᵀ b`.
#[inline(always)]
pub fn mul_tm(a: &M3, b: &M3) -> M3 {
    let col = |c: usize| mul_t(a, &[b[0][c], b[1][c], b[2][c]]);
    let (c0, c1, c2) = (col(0), col(1), col(2));
    [[c0[0], c1[0], c2[0]], [c0[1], c1[1], c2[1]], [c0[2], c1[2], c2[2]]]
}
