//! Offscreen rendering of scene descriptions, headless on any wgpu adapter (lavapipe included).
//!
//! A batch of scenes renders into one atlas texture, one tile per env, in one render pass and
//! one submit: every primitive becomes an instance of a unit mesh (cube, sphere, cylinder) with
//! its tile index, and `shaders/render/scene.wgsl` places each tile's clip space in its cell.
//! Capsules and polylines are drawn as cylinders and spheres, planes as flat boxes. Lighting: one directional light
//! and ambient; no shadows. Colours are opaque (alpha is ignored).

use crate::scene::{Camera, Primitive, Shape};
use crate::{Error, GpuContext};

/// One rendered frame of one env: RGBA8, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

const COLOR: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const BACKGROUND: wgpu::Color = wgpu::Color { r: 0.82, g: 0.86, b: 0.9, a: 1.0 };

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    position: [f32; 3],
    normal: [f32; 3],
}

/// Per instance: position and tile; the columns of rotation × scale, each with its scale in w;
/// colour (as `VertexIn` in the shader).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Instance {
    at: [f32; 4],
    c0: [f32; 4],
    c1: [f32; 4],
    c2: [f32; 4],
    color: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct FrameUniform {
    grid: [u32; 2],
    tile: [u32; 2],
    light: [f32; 4],
}

struct Mesh {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    count: u32,
}

/// Which unit mesh an instance uses.
#[derive(Clone, Copy)]
enum Kind {
    Cube,
    Sphere,
    Cylinder,
}

/// Renders batches of scenes into tiles of one atlas.
pub struct Renderer {
    ctx: &'static GpuContext,
    pipeline: wgpu::RenderPipeline,
    /// The frame uniform and the cameras, bound once (their buffers never change).
    bind: wgpu::BindGroup,
    meshes: [Mesh; 3],
    tile: (u32, u32),
    grid: (u32, u32),
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth: wgpu::TextureView,
    cameras: wgpu::Buffer,
    readback: wgpu::Buffer,
    padded_row: u32,
    instances: Option<wgpu::Buffer>,
    /// Host-side instance lists, one per mesh (kept to reuse their allocations).
    lists: [Vec<Instance>; 3],
}

impl Renderer {
    /// A renderer for batches of up to `tiles` scenes of `width` x `height` pixels each.
    pub fn new(ctx: &'static GpuContext, width: u32, height: u32, tiles: usize) -> Result<Self, Error> {
        if width == 0 || height == 0 || tiles == 0 {
            return Err(Error::Invalid {
                field: "size".into(),
                reason: "tiles must be at least 1x1, and at least one".into(),
            });
        }
        let device = &ctx.device;
        let cols = (tiles as f64).sqrt().ceil() as u32;
        let rows = (tiles as u32).div_ceil(cols);
        let (aw, ah) = (cols * width, rows * height);
        let max = device.limits().max_texture_dimension_2d;
        if aw > max || ah > max {
            return Err(Error::Invalid {
                field: "size".into(),
                reason: format!("{tiles} tiles of {width}x{height} need a {aw}x{ah} atlas; this adapter allows {max}"),
            });
        }
        let source = crate::shader::compose("render/scene", include_str!("../../shaders/render/scene.wgsl"))?;
        crate::shader::validate("render/scene", &source)?;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render/scene"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let entry = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("render"),
            entries: &[
                entry(0, wgpu::BufferBindingType::Uniform),
                entry(1, wgpu::BufferBindingType::Storage { read_only: true }),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let vertex_attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
        let instance_attrs =
            wgpu::vertex_attr_array![2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4, 6 => Float32x4];
        let buffers = [
            Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &vertex_attrs,
            }),
            Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Instance>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &instance_attrs,
            }),
        ];
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("render/scene"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &buffers,
            },
            primitive: wgpu::PrimitiveState { cull_mode: Some(wgpu::Face::Back), ..Default::default() },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(COLOR.into())],
            }),
            multiview_mask: None,
            cache: None,
        });
        let texture = |format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some("render"),
                size: wgpu::Extent3d { width: aw, height: ah, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let color = texture(COLOR, wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC);
        let depth = texture(DEPTH, wgpu::TextureUsages::RENDER_ATTACHMENT).create_view(&Default::default());
        let padded_row = (aw * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buffer = |size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("render"),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        use wgpu::BufferUsages as U;
        let readback = buffer(padded_row as u64 * ah as u64, U::MAP_READ | U::COPY_DST);
        let frame = buffer(std::mem::size_of::<FrameUniform>() as u64, U::UNIFORM | U::COPY_DST);
        let cameras = buffer(64 * (cols * rows) as u64, U::STORAGE | U::COPY_DST);
        let meshes = [cube(), sphere(16, 10), cylinder(20)].map(|(v, i)| upload(ctx, &v, &i));
        // The grid, the tile size and the light never change: written once.
        let l = [0.35f32, -0.45, 0.82];
        let n = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let uniform =
            FrameUniform { grid: [cols, rows], tile: [width, height], light: [l[0] / n, l[1] / n, l[2] / n, 0.35] };
        ctx.queue.write_buffer(&frame, 0, bytemuck::bytes_of(&uniform));
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("render"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: frame.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: cameras.as_entire_binding() },
            ],
        });
        Ok(Self {
            ctx,
            pipeline,
            bind,
            meshes,
            tile: (width, height),
            grid: (cols, rows),
            color_view: color.create_view(&Default::default()),
            color,
            depth,
            cameras,
            readback,
            padded_row,
            instances: None,
            lists: Default::default(),
        })
    }

    /// The most scenes one call renders.
    pub fn capacity(&self) -> usize {
        (self.grid.0 * self.grid.1) as usize
    }

    /// Renders `scenes[i]` through `cameras[i]` into tile i, in one submit, and returns one
    /// image per scene.
    pub fn render(&mut self, scenes: &[Vec<Primitive>], cameras: &[Camera]) -> Result<Vec<Image>, Error> {
        if scenes.len() != cameras.len() || scenes.len() > self.capacity() {
            return Err(Error::Invalid {
                field: "scenes".into(),
                reason: format!("{} scenes, {} cameras, room for {}", scenes.len(), cameras.len(), self.capacity()),
            });
        }
        let (ctx, (w, h)) = (self.ctx, self.tile);
        for list in &mut self.lists {
            list.clear();
        }
        for (tile, scene) in scenes.iter().enumerate() {
            for p in scene {
                push_instances(&mut self.lists, tile as f32, p);
            }
        }
        let total: usize = self.lists.iter().map(Vec::len).sum();
        let bytes = (total.max(1) * std::mem::size_of::<Instance>()) as u64;
        if self.instances.as_ref().is_none_or(|b| b.size() < bytes) {
            self.instances = Some(ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("render instances"),
                size: bytes.next_power_of_two(),
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        let instances = self.instances.as_ref().unwrap();
        let mut offset = 0u64;
        let mut ranges = [(0u64, 0u32); 3];
        for (k, list) in self.lists.iter().enumerate() {
            ranges[k] = (offset, list.len() as u32);
            if !list.is_empty() {
                ctx.queue.write_buffer(instances, offset, bytemuck::cast_slice(list));
            }
            offset += (list.len() * std::mem::size_of::<Instance>()) as u64;
        }
        let aspect = w as f32 / h as f32;
        let matrices: Vec<[[f32; 4]; 4]> = cameras.iter().map(|c| c.view_proj(aspect)).collect();
        if !matrices.is_empty() {
            ctx.queue.write_buffer(&self.cameras, 0, bytemuck::cast_slice(&matrices));
        }
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("render"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &self.color_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations { load: wgpu::LoadOp::Clear(BACKGROUND), store: wgpu::StoreOp::Store },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth,
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind, &[]);
            for (mesh, &(start, count)) in self.meshes.iter().zip(&ranges) {
                if count == 0 {
                    continue;
                }
                pass.set_vertex_buffer(0, mesh.vertices.slice(..));
                pass.set_vertex_buffer(1, instances.slice(start..));
                pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..mesh.count, 0, 0..count);
            }
        }
        let (cols, rows) = self.grid;
        let size = wgpu::Extent3d { width: cols * w, height: rows * h, depth_or_array_layers: 1 };
        enc.copy_texture_to_buffer(
            self.color.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row),
                    rows_per_image: None,
                },
            },
            size,
        );
        ctx.queue.submit([enc.finish()]);
        let slice = self.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        ctx.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| Error::Gpu(e.to_string()))?;
        rx.recv().map_err(|e| Error::Gpu(e.to_string()))?.map_err(|e| Error::Gpu(e.to_string()))?;
        let data = slice.get_mapped_range().map_err(|e| Error::Gpu(format!("{e:?}")))?;
        let images = (0..scenes.len() as u32)
            .map(|t| {
                let (x0, y0) = ((t % cols) * w, (t / cols) * h);
                let mut rgba = Vec::with_capacity((w * h * 4) as usize);
                for y in y0..y0 + h {
                    let row = (y * self.padded_row + x0 * 4) as usize;
                    rgba.extend_from_slice(&data[row..row + (w * 4) as usize]);
                }
                Image { width: w, height: h, rgba }
            })
            .collect();
        drop(data);
        self.readback.unmap();
        Ok(images)
    }
}

/// Rotates v by the unit quaternion q.
fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    (glam::Quat::from_array(q) * glam::Vec3::from(v)).to_array()
}

fn instance(tile: f32, pos: [f32; 3], rot: [f32; 4], scale: [f32; 3], color: [f32; 4]) -> Instance {
    let col = |k: usize| {
        let mut e = [0.0; 3];
        e[k] = 1.0;
        let c = rotate(rot, e);
        [c[0] * scale[k], c[1] * scale[k], c[2] * scale[k], scale[k]]
    };
    Instance { at: [pos[0], pos[1], pos[2], tile], c0: col(0), c1: col(1), c2: col(2), color }
}

/// The rotation taking z onto the unit vector d (a half turn where d is −z).
fn z_onto(d: [f32; 3]) -> [f32; 4] {
    glam::Quat::from_rotation_arc(glam::Vec3::Z, glam::Vec3::from(d)).to_array()
}

fn push_instances(lists: &mut [Vec<Instance>; 3], tile: f32, p: &Primitive) {
    let mut add = |kind: Kind, inst: Instance| lists[kind as usize].push(inst);
    match &p.shape {
        Shape::Cuboid { half } => add(Kind::Cube, instance(tile, p.pos, p.rot, *half, p.color)),
        Shape::Sphere { radius } => add(Kind::Sphere, instance(tile, p.pos, p.rot, [*radius; 3], p.color)),
        // A box a micrometre thick.
        Shape::Plane { half } => add(Kind::Cube, instance(tile, p.pos, p.rot, [half[0], half[1], 1e-6], p.color)),
        Shape::Cylinder { radius, half_height } => {
            add(Kind::Cylinder, instance(tile, p.pos, p.rot, [*radius, *radius, *half_height], p.color))
        }
        Shape::Capsule { radius, half_height } => {
            add(Kind::Cylinder, instance(tile, p.pos, p.rot, [*radius, *radius, *half_height], p.color));
            let axis = rotate(p.rot, [0.0, 0.0, *half_height]);
            for s in [-1.0, 1.0] {
                let c = [p.pos[0] + s * axis[0], p.pos[1] + s * axis[1], p.pos[2] + s * axis[2]];
                add(Kind::Sphere, instance(tile, c, p.rot, [*radius; 3], p.color));
            }
        }
        Shape::Polyline { points, radius } => {
            for pair in points.windows(2) {
                let (a, b) = (pair[0], pair[1]);
                let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                if len > 0.0 {
                    let mid = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])];
                    let rot = z_onto([d[0] / len, d[1] / len, d[2] / len]);
                    add(Kind::Cylinder, instance(tile, mid, rot, [*radius, *radius, 0.5 * len], p.color));
                }
            }
            for &c in points {
                add(Kind::Sphere, instance(tile, c, crate::scene::IDENTITY, [*radius; 3], p.color));
            }
        }
    }
}

fn upload(ctx: &GpuContext, vertices: &[Vertex], indices: &[u32]) -> Mesh {
    use wgpu::util::DeviceExt;
    let vertices = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("mesh vertices"),
        contents: bytemuck::cast_slice(vertices),
        usage: wgpu::BufferUsages::VERTEX,
    });
    let count = indices.len() as u32;
    let indices = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("mesh indices"),
        contents: bytemuck::cast_slice(indices),
        usage: wgpu::BufferUsages::INDEX,
    });
    Mesh { vertices, indices, count }
}

/// The cube [-1, 1]³ with a normal per face; counter-clockwise seen from outside.
fn cube() -> (Vec<Vertex>, Vec<u32>) {
    let (mut v, mut i) = (Vec::new(), Vec::new());
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let mut n = [0.0; 3];
            n[axis] = sign;
            // Two tangents with t1 × t2 = n.
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = v.len() as u32;
            for (s, t) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                let mut p = [0.0; 3];
                p[axis] = sign;
                p[a] = s * sign;
                p[b] = t;
                v.push(Vertex { position: p, normal: n });
            }
            i.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
        }
    }
    (v, i)
}

/// The unit sphere, `seg` around and `rings` from pole to pole.
fn sphere(seg: u32, rings: u32) -> (Vec<Vertex>, Vec<u32>) {
    let (mut v, mut i) = (Vec::new(), Vec::new());
    for r in 0..=rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..=seg {
            let phi = std::f32::consts::TAU * s as f32 / seg as f32;
            let p = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
            v.push(Vertex { position: p, normal: p });
        }
    }
    let row = seg + 1;
    for r in 0..rings {
        for s in 0..seg {
            let (a, b) = (r * row + s, (r + 1) * row + s);
            i.extend([a, b, b + 1, a, b + 1, a + 1]);
        }
    }
    (v, i)
}

/// The cylinder of radius 1 from z = -1 to 1, with caps.
fn cylinder(seg: u32) -> (Vec<Vertex>, Vec<u32>) {
    let (mut v, mut i) = (Vec::new(), Vec::new());
    for s in 0..=seg {
        let phi = std::f32::consts::TAU * s as f32 / seg as f32;
        let (c, sn) = (phi.cos(), phi.sin());
        v.push(Vertex { position: [c, sn, -1.0], normal: [c, sn, 0.0] });
        v.push(Vertex { position: [c, sn, 1.0], normal: [c, sn, 0.0] });
    }
    for s in 0..seg {
        let (a, b) = (2 * s, 2 * s + 2);
        i.extend([a, b, b + 1, a, b + 1, a + 1]);
    }
    for z in [-1.0f32, 1.0] {
        let centre = v.len() as u32;
        v.push(Vertex { position: [0.0, 0.0, z], normal: [0.0, 0.0, z] });
        for s in 0..=seg {
            let phi = std::f32::consts::TAU * s as f32 / seg as f32;
            v.push(Vertex { position: [phi.cos(), phi.sin(), z], normal: [0.0, 0.0, z] });
        }
        for s in 0..seg {
            let (a, b) = (centre + 1 + s, centre + 2 + s);
            i.extend(if z > 0.0 { [centre, a, b] } else { [centre, b, a] });
        }
    }
    (v, i)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every triangle of a closed mesh winds counter-clockwise seen from outside: its normal
    /// points away from the centre.
    #[test]
    fn meshes_wind_outward() {
        for (name, (v, i)) in [("cube", cube()), ("sphere", sphere(16, 10)), ("cylinder", cylinder(20))] {
            for t in i.chunks(3) {
                let [a, b, c] = [t[0], t[1], t[2]].map(|k| v[k as usize].position);
                let (u, w) = ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
                let n = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
                let m = [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0, (a[2] + b[2] + c[2]) / 3.0];
                let area = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if area > 1e-6 {
                    assert!(n[0] * m[0] + n[1] * m[1] + n[2] * m[2] > 0.0, "{name}: inward triangle {t:?}");
                }
            }
        }
    }

    #[test]
    fn z_onto_takes_z_to_the_direction() {
        for d in [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.6, -0.8, 0.0]] {
            let r = rotate(z_onto(d), [0.0, 0.0, 1.0]);
            assert!((0..3).all(|k| (r[k] - d[k]).abs() < 1e-5), "{d:?} -> {r:?}");
        }
    }
}
