// Draws scene primitives (unit meshes scaled, rotated and placed per instance) into one tile of
// an atlas per env: the vertex stage maps each tile's clip space into its cell, the fragment
// stage discards what falls outside the cell, and lighting is one directional light plus ambient.

struct Frame {
    // Atlas grid (columns, rows) and tile size in pixels.
    grid: vec2<u32>,
    tile: vec2<u32>,
    light: vec4<f32>,
}

@group(0) @binding(0) var<uniform> frame: Frame;
// One view-projection matrix per tile.
@group(0) @binding(1) var<storage, read> cameras: array<mat4x4<f32>>;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    // Instance: position and tile index; the linear part's columns with their scale in w;
    // colour.
    @location(2) at: vec4<f32>,
    @location(3) c0: vec4<f32>,
    @location(4) c1: vec4<f32>,
    @location(5) c2: vec4<f32>,
    @location(6) color: vec4<f32>,
}

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) normal: vec3<f32>,
    @location(1) color: vec4<f32>,
    // Tile cell in pixels: x0, y0, x1, y1.
    @location(2) @interpolate(flat) cell: vec4<f32>,
}

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    let world = v.at.xyz + v.c0.xyz * v.position.x + v.c1.xyz * v.position.y + v.c2.xyz * v.position.z;
    // The inverse transpose of (rotation x scale) is rotation / scale.
    let n = v.c0.xyz * (v.normal.x / (v.c0.w * v.c0.w)) + v.c1.xyz * (v.normal.y / (v.c1.w * v.c1.w))
        + v.c2.xyz * (v.normal.z / (v.c2.w * v.c2.w));
    let tile = u32(v.at.w);
    let col = tile % frame.grid.x;
    let row = tile / frame.grid.x;
    let c = cameras[tile] * vec4<f32>(world, 1.0);
    // Tile clip space [-w, w] onto its cell of the atlas (row 0 at the top).
    let cols = f32(frame.grid.x);
    let rows = f32(frame.grid.y);
    let x = (c.x + c.w * (1.0 + 2.0 * f32(col))) / cols - c.w;
    let y = (c.y + c.w * (1.0 + 2.0 * (rows - 1.0 - f32(row)))) / rows - c.w;
    var out: VertexOut;
    out.clip = vec4<f32>(x, y, c.z, c.w);
    out.normal = n;
    out.color = v.color;
    let w = f32(frame.tile.x);
    let h = f32(frame.tile.y);
    out.cell = vec4<f32>(f32(col) * w, f32(row) * h, f32(col + 1u) * w, f32(row + 1u) * h);
    return out;
}

@fragment
fn fs_main(v: VertexOut) -> @location(0) vec4<f32> {
    let p = v.clip.xy;
    if p.x < v.cell.x || p.y < v.cell.y || p.x >= v.cell.z || p.y >= v.cell.w {
        discard;
    }
    let n = normalize(v.normal);
    let diffuse = max(dot(n, frame.light.xyz), 0.0);
    // Light from below the horizon a little too, so undersides are not black.
    let fill = 0.15 * max(-dot(n, frame.light.xyz), 0.0);
    let shade = frame.light.w + (1.0 - frame.light.w) * diffuse + fill;
    return vec4<f32>(v.color.rgb * shade, 1.0);
}
