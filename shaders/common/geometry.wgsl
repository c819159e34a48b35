// 2-D geometry for ray casts and clearance, held against parry2d by the tests.
// Shapes are queried in their own frame: the caller moves the point or ray there first.

// Distance along the unit ray o + t d to a circle of radius r at the origin; 0 if o is inside,
// -1 on a miss.
fn ray_circle(o: vec2<f32>, d: vec2<f32>, r: f32) -> f32 {
    let b = dot(o, d);
    let c = dot(o, o) - r * r;
    if c > 0.0 && b > 0.0 {
        return -1.0;
    }
    let disc = b * b - c;
    if disc < 0.0 {
        return -1.0;
    }
    return max(-b - sqrt(disc), 0.0);
}

// Slab test against the box [-h, h]; 0 if o is inside, -1 on a miss.
fn ray_box(o: vec2<f32>, d: vec2<f32>, h: vec2<f32>) -> f32 {
    var tmin = 0.0;
    var tmax = 3.4e38;
    for (var a = 0; a < 2; a = a + 1) {
        if abs(d[a]) < 1e-12 {
            if abs(o[a]) > h[a] {
                return -1.0;
            }
        } else {
            let t1 = (-h[a] - o[a]) / d[a];
            let t2 = (h[a] - o[a]) / d[a];
            tmin = max(tmin, min(t1, t2));
            tmax = min(tmax, max(t1, t2));
        }
    }
    if tmin > tmax {
        return -1.0;
    }
    return tmin;
}

// Signed distance from p to a circle of radius r at the origin.
fn circle_distance(p: vec2<f32>, r: f32) -> f32 {
    return length(p) - r;
}

// Signed distance from p to the box [-h, h].
fn box_distance(p: vec2<f32>, h: vec2<f32>) -> f32 {
    let q = abs(p) - h;
    return length(max(q, vec2<f32>(0.0))) + min(max(q.x, q.y), 0.0);
}

// Distance along the unit ray o + t d to the inside walls of the square [-a, a]^2.
fn ray_arena_exit(o: vec2<f32>, d: vec2<f32>, a: f32) -> f32 {
    var t = 3.4e38;
    for (var k = 0; k < 2; k = k + 1) {
        if d[k] > 0.0 {
            t = min(t, (a - o[k]) / d[k]);
        } else if d[k] < 0.0 {
            t = min(t, (-a - o[k]) / d[k]);
        }
    }
    return max(t, 0.0);
}
