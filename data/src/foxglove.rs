//! Foxglove's well-known schemas: `foxglove.SceneUpdate` messages of an env's scene and
//! `foxglove.CompressedImage` messages of its camera frames.

use base64::Engine as _;
use serde_json::json;

/// A JSON schema of `foxglove.SceneUpdate` covering what wgrl writes (entities of cubes,
/// spheres, cylinders and line strips), with the fields Foxglove's own schema requires; the
/// primitive kinds wgrl leaves empty are plain arrays here.
pub const SCENE_UPDATE_SCHEMA: &str = r##"{
  "title": "foxglove.SceneUpdate",
  "type": "object",
  "$defs": {
    "time": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "required": ["sec", "nsec"]},
    "vector3": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}, "required": ["x", "y", "z"]},
    "quaternion": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}, "required": ["x", "y", "z", "w"]},
    "pose": {"type": "object", "properties": {"position": {"$ref": "#/$defs/vector3"}, "orientation": {"$ref": "#/$defs/quaternion"}}, "required": ["position", "orientation"]},
    "color": {"type": "object", "properties": {"r": {"type": "number"}, "g": {"type": "number"}, "b": {"type": "number"}, "a": {"type": "number"}}, "required": ["r", "g", "b", "a"]},
    "shape": {"type": "object", "properties": {"pose": {"$ref": "#/$defs/pose"}, "size": {"$ref": "#/$defs/vector3"}, "color": {"$ref": "#/$defs/color"}}, "required": ["pose", "size", "color"]},
    "cylinder": {"type": "object", "properties": {"pose": {"$ref": "#/$defs/pose"}, "size": {"$ref": "#/$defs/vector3"}, "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"}, "color": {"$ref": "#/$defs/color"}}, "required": ["pose", "size", "bottom_scale", "top_scale", "color"]},
    "line": {"type": "object", "properties": {"type": {"type": "integer", "enum": [0, 1, 2]}, "pose": {"$ref": "#/$defs/pose"}, "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": {"$ref": "#/$defs/vector3"}}, "color": {"$ref": "#/$defs/color"}, "colors": {"type": "array", "items": {"$ref": "#/$defs/color"}}, "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}}, "required": ["type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"]}
  },
  "properties": {
    "deletions": {"type": "array"},
    "entities": {"type": "array", "items": {"type": "object", "properties": {
      "timestamp": {"$ref": "#/$defs/time"},
      "frame_id": {"type": "string"},
      "id": {"type": "string"},
      "lifetime": {"$ref": "#/$defs/time"},
      "frame_locked": {"type": "boolean"},
      "metadata": {"type": "array"},
      "arrows": {"type": "array"},
      "cubes": {"type": "array", "items": {"$ref": "#/$defs/shape"}},
      "spheres": {"type": "array", "items": {"$ref": "#/$defs/shape"}},
      "cylinders": {"type": "array", "items": {"$ref": "#/$defs/cylinder"}},
      "lines": {"type": "array", "items": {"$ref": "#/$defs/line"}},
      "triangles": {"type": "array"},
      "texts": {"type": "array"},
      "models": {"type": "array"}
    }, "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"]}}
  },
  "required": ["deletions", "entities"]
}"##;

/// A `foxglove.SceneUpdate` JSON message: `scene` as the entity `id` in frame `world`, shifted
/// by `offset`, stamped `nanos`.
pub fn scene_message(scene: &[wgrl_engine::Primitive], id: &str, offset: [f32; 3], nanos: u64) -> Vec<u8> {
    use wgrl_engine::scene::IDENTITY;
    use wgrl_engine::Shape;
    let v3 = |p: [f32; 3]| json!({"x": p[0], "y": p[1], "z": p[2]});
    let pose = |p: [f32; 3], q: [f32; 4]| {
        json!({"position": v3([p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]]),
               "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}})
    };
    let color = |c: [f32; 4]| json!({"r": c[0], "g": c[1], "b": c[2], "a": c[3]});
    let shape = |p: [f32; 3], q, size: [f32; 3], c| json!({"pose": pose(p, q), "size": v3(size), "color": color(c)});
    let cylinder = |p: [f32; 3], q, size: [f32; 3], c| json!({"pose": pose(p, q), "size": v3(size), "bottom_scale": 1.0, "top_scale": 1.0, "color": color(c)});
    let (mut cubes, mut spheres, mut cylinders, mut lines) = (vec![], vec![], vec![], vec![]);
    for p in scene {
        match &p.shape {
            Shape::Cuboid { half } => cubes.push(shape(p.pos, p.rot, half.map(|h| 2.0 * h), p.color)),
            Shape::Plane { half } => cubes.push(shape(p.pos, p.rot, [2.0 * half[0], 2.0 * half[1], 1e-3], p.color)),
            Shape::Sphere { radius } => spheres.push(shape(p.pos, p.rot, [2.0 * radius; 3], p.color)),
            Shape::Cylinder { radius, half_height } => {
                cylinders.push(cylinder(p.pos, p.rot, [2.0 * radius, 2.0 * radius, 2.0 * half_height], p.color))
            }
            Shape::Capsule { radius, half_height } => {
                cylinders.push(cylinder(p.pos, p.rot, [2.0 * radius, 2.0 * radius, 2.0 * half_height], p.color));
                // The caps, along the capsule's own z axis.
                let [x, y, z, w] = p.rot;
                let axis = [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)];
                for s in [-half_height, *half_height] {
                    let c = [p.pos[0] + s * axis[0], p.pos[1] + s * axis[1], p.pos[2] + s * axis[2]];
                    spheres.push(shape(c, p.rot, [2.0 * radius; 3], p.color));
                }
            }
            Shape::Polyline { points, radius } => lines.push(json!({
                "type": 0, "pose": pose([0.0; 3], IDENTITY), "thickness": 2.0 * radius, "scale_invariant": false,
                "points": points.iter().map(|&q| v3(q)).collect::<Vec<_>>(), "color": color(p.color),
                "colors": [], "indices": [],
            })),
        }
    }
    let time = json!({"sec": nanos / 1_000_000_000, "nsec": nanos % 1_000_000_000});
    let entity = json!({
        "timestamp": time, "frame_id": "world", "id": id, "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false, "metadata": [], "arrows": [], "cubes": cubes, "spheres": spheres,
        "cylinders": cylinders, "lines": lines, "triangles": [], "texts": [], "models": [],
    });
    serde_json::to_vec(&json!({"deletions": [], "entities": [entity]})).expect("JSON")
}

/// 1.5 times the larger horizontal extent of a scene's primitive centres (at least 1 m).
pub(crate) fn scene_spacing(scene: &[wgrl_engine::Primitive]) -> f32 {
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in scene {
        for k in 0..2 {
            lo[k] = lo[k].min(p.pos[k]);
            hi[k] = hi[k].max(p.pos[k]);
        }
    }
    (1.5 * (hi[0] - lo[0]).max(hi[1] - lo[1])).max(1.0)
}

/// Where env `i` of `n` goes in a shared scene: a grid with `spacing` between cells.
pub(crate) fn grid_offset(i: usize, n: usize, spacing: f32) -> [f32; 3] {
    let cols = (n as f64).sqrt().ceil() as usize;
    [(i % cols) as f32 * spacing, (i / cols) as f32 * spacing, 0.0]
}

/// The JSON schema of `foxglove.CompressedImage` (bytes are base64 strings in JSON).
pub const COMPRESSED_IMAGE_SCHEMA: &str = r#"{
  "title": "foxglove.CompressedImage",
  "description": "A compressed image",
  "type": "object",
  "properties": {
    "timestamp": {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "required": ["sec", "nsec"]},
    "frame_id": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"},
    "format": {"type": "string"}
  },
  "required": ["timestamp", "frame_id", "data", "format"]
}"#;

/// A `foxglove.CompressedImage` JSON message holding `png`, stamped `nanos`.
pub fn camera_message(png: &[u8], nanos: u64, frame_id: &str) -> Vec<u8> {
    let msg = json!({
        "timestamp": {"sec": nanos / 1_000_000_000, "nsec": nanos % 1_000_000_000},
        "frame_id": frame_id,
        "data": base64::engine::general_purpose::STANDARD.encode(png),
        "format": "png",
    });
    serde_json::to_vec(&msg).expect("JSON")
}
