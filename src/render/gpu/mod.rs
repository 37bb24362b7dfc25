//! The GPU tracer: a wgpu compute path (Vulkan, Metal, DX12) running
//! `shaders/trace.wgsl` over the same flattened BVH, triangles, materials
//! and lights as the CPU tracer, with the same per-pixel sample hash, so
//! its images agree with the CPU reference to rounding.
//!
//! Scene building stays in Rust: a [`GpuScene`] is made from a
//! [`CpuTracer`] (whose BVH and triangle order it uploads once). Views are
//! rendered in batches (one dispatch, one readback per batch), and buffers
//! are reused across the calls of a scene.
//!
//! Files: `device` (adapters, device, pipelines, errors), `layout` (the
//! `#[repr(C)]` structs and the generated shader prelude), this file (scene
//! upload and dispatch).

mod device;
mod layout;

use std::sync::Mutex;

use wgpu::util::DeviceExt;

pub use device::{AdapterSummary, GpuContext, GpuError, list_adapters};
use layout::{GpuCamera, GpuLight, GpuMaterial, GpuObject, GpuParams, GpuSceneInfo, GpuTri, vec4};
pub use layout::{MAX_LIGHTS, TextureKind, shader_prelude, shader_source};

use super::cpu::CpuTracer;
use super::{Frame, HeightMapImage};
use crate::geometry::{Grid, Intrinsics, Pose};

/// Output and readback buffers, reused while large enough.
struct Scratch {
    capacity: u64,
    output: wgpu::Buffer,
    readback: wgpu::Buffer,
}

/// A scene's buffers on the GPU.
pub struct GpuScene {
    scene_buffers: [wgpu::Buffer; 7],
    /// Height from which orthographic rays start.
    z_top: f32,
    scratch: Mutex<Option<Scratch>>,
}

impl GpuScene {
    /// Uploads the tracer's world and BVH.
    pub fn new(ctx: &GpuContext, tracer: &CpuTracer) -> Result<GpuScene, GpuError> {
        let world = &tracer.world;
        if world.lights.len() > MAX_LIGHTS {
            return Err(GpuError::TooManyLights(world.lights.len()));
        }
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let mk = |label: &str, bytes: &[u8], usage: wgpu::BufferUsages| {
            // Buffers may not be empty: pad with zeros.
            let padded;
            let contents = if bytes.is_empty() {
                padded = vec![0u8; 64];
                &padded[..]
            } else {
                bytes
            };
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage,
            })
        };
        let storage = wgpu::BufferUsages::STORAGE;
        let nodes = &tracer.bvh().nodes;
        let tris: Vec<GpuTri> = world
            .positions
            .iter()
            .map(|p| GpuTri {
                v0: vec4(p[0], 0.0),
                e1: vec4(p[1] - p[0], 0.0),
                e2: vec4(p[2] - p[0], 0.0),
            })
            .collect();
        let normals: Vec<GpuTri> = world
            .normals
            .iter()
            .map(|n| GpuTri {
                v0: vec4(n[0], 0.0),
                e1: vec4(n[1], 0.0),
                e2: vec4(n[2], 0.0),
            })
            .collect();
        let info: Vec<u32> = world
            .info
            .iter()
            .map(|i| u32::from(i.object) | (u32::from(i.material) << 16))
            .collect();
        let objects: Vec<GpuObject> = world
            .objects
            .iter()
            .map(|o| {
                let m = o.world_to_local;
                let (x, y, z, t) = (m.matrix3.x_axis, m.matrix3.y_axis, m.matrix3.z_axis, m.translation);
                GpuObject {
                    r0: [x.x, y.x, z.x, t.x],
                    r1: [x.y, y.y, z.y, t.y],
                    r2: [x.z, y.z, z.z, t.z],
                    ids: [u32::from(o.class_id), u32::from(o.instance_id), 0, 0],
                }
            })
            .collect();
        let materials: Vec<GpuMaterial> = world.materials.iter().map(|m| GpuMaterial::new(&m.albedo)).collect();
        let mut lights = [GpuLight::default(); MAX_LIGHTS];
        for (slot, l) in lights.iter_mut().zip(&world.lights) {
            *slot = GpuLight {
                dir: [l.direction.x, l.direction.y, l.direction.z, 0.0],
                irr: [l.irradiance.x, l.irradiance.y, l.irradiance.z, 0.0],
            };
        }
        let info_uniform = GpuSceneInfo {
            table: [world.table_center.x, world.table_center.y, world.table_half_size, 0.0],
            ambient: vec4(world.ambient.into(), 0.0),
            background: vec4(world.background.into(), 0.0),
            counts: [world.lights.len() as u32, nodes.len() as u32, tris.len() as u32, 0],
            lights,
        };
        let buffers = [
            mk("nodes", bytemuck::cast_slice(nodes), storage),
            mk("tris", bytemuck::cast_slice(&tris), storage),
            mk("normals", bytemuck::cast_slice(&normals), storage),
            mk("tri_info", bytemuck::cast_slice(&info), storage),
            mk("objects", bytemuck::cast_slice(&objects), storage),
            mk("materials", bytemuck::cast_slice(&materials), storage),
            mk("scene", bytemuck::bytes_of(&info_uniform), wgpu::BufferUsages::UNIFORM),
        ];
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::OutOfMemory(e.to_string()));
        }
        let top = if world.bounds.is_empty() {
            0.0
        } else {
            world.bounds.max.z.max(0.0)
        };
        Ok(GpuScene {
            scene_buffers: buffers,
            z_top: top + 0.01,
            scratch: Mutex::new(None),
        })
    }

    /// Runs one dispatch of `pipeline` and reads back `pixels` results.
    fn run(
        &self,
        ctx: &GpuContext,
        pipeline: &wgpu::ComputePipeline,
        cameras: &[GpuCamera],
        params: GpuParams,
        groups: (u32, u32, u32),
        pixels: u64,
    ) -> Result<Vec<[u32; 4]>, GpuError> {
        ctx.check_lost()?;
        let device = &ctx.device;
        let bytes = pixels * 16;
        let scope = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let mut scratch = self.scratch.lock().expect("no poisoning");
        if scratch.as_ref().is_none_or(|s| s.capacity < bytes) {
            *scratch = Some(Scratch {
                capacity: bytes,
                output: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("pixels"),
                    size: bytes,
                    usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                readback: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("readback"),
                    size: bytes,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
            });
        }
        let s = scratch.as_ref().expect("just made");
        let dummy_camera = [bytemuck::Zeroable::zeroed()];
        let camera_bytes: &[GpuCamera] = if cameras.is_empty() { &dummy_camera } else { cameras };
        let camera_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("cameras"),
            contents: bytemuck::cast_slice(camera_bytes),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let params_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("params"),
            contents: bytemuck::bytes_of(&params),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            *scratch = None;
            return Err(GpuError::OutOfMemory(e.to_string()));
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut entries: Vec<wgpu::BindGroupEntry> = self
            .scene_buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        entries.push(wgpu::BindGroupEntry {
            binding: 7,
            resource: camera_buffer.as_entire_binding(),
        });
        entries.push(wgpu::BindGroupEntry {
            binding: 8,
            resource: params_buffer.as_entire_binding(),
        });
        entries.push(wgpu::BindGroupEntry {
            binding: 9,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &s.output,
                offset: 0,
                size: std::num::NonZeroU64::new(bytes),
            }),
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("trace"),
            layout: &ctx.layout,
            entries: &entries,
        });
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("trace") });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("trace"),
                timestamp_writes: None,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(groups.0, groups.1, groups.2);
        }
        encoder.copy_buffer_to_buffer(&s.output, 0, &s.readback, 0, bytes);
        ctx.queue.submit([encoder.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Validation(e.to_string()));
        }
        let slice = s.readback.slice(0..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        rx.recv()
            .map_err(|e| GpuError::Readback(e.to_string()))?
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        let out = {
            let view = slice
                .get_mapped_range()
                .map_err(|e| GpuError::Readback(e.to_string()))?;
            bytemuck::cast_slice::<u8, [u32; 4]>(&view).to_vec()
        };
        s.readback.unmap();
        ctx.check_lost()?;
        Ok(out)
    }

    /// Renders views (same intrinsics, several poses) in batches of one
    /// dispatch each; view i uses sample-hash view index `first_view + i`.
    pub fn render_views(
        &self,
        ctx: &GpuContext,
        k: &Intrinsics,
        poses: &[Pose],
        spp: u32,
        seed: u32,
        first_view: u32,
    ) -> Result<Vec<Frame>, GpuError> {
        self.render_views_traced(ctx, k, poses, spp, seed, first_view, None)
    }

    /// As [`GpuScene::render_views`], also collecting each pixel's hit
    /// triangle (index in the tracer's world; `u32::MAX - 1` table,
    /// `u32::MAX` miss) per view when `triangles` is given.
    #[allow(clippy::too_many_arguments)]
    pub fn render_views_traced(
        &self,
        ctx: &GpuContext,
        k: &Intrinsics,
        poses: &[Pose],
        spp: u32,
        seed: u32,
        first_view: u32,
        mut triangles: Option<&mut Vec<Vec<u32>>>,
    ) -> Result<Vec<Frame>, GpuError> {
        let pixels = k.pixel_count() as u64;
        let per_batch = (ctx.max_binding / (pixels * 16)).clamp(1, 256) as usize;
        let mut frames = Vec::with_capacity(poses.len());
        for (b, chunk) in poses.chunks(per_batch).enumerate() {
            let cameras: Vec<GpuCamera> = chunk
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let r = p.rotation.as_mat3();
                    GpuCamera {
                        origin: vec4(p.translation.as_vec3a(), 0.0),
                        c0: vec4(r.x_axis.into(), 0.0),
                        c1: vec4(r.y_axis.into(), 0.0),
                        c2: vec4(r.z_axis.into(), 0.0),
                        k: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
                        dims: [k.width, k.height, spp, first_view + (b * per_batch + i) as u32],
                    }
                })
                .collect();
            let params = GpuParams {
                sample_seed: seed,
                views: cameras.len() as u32,
                ..GpuParams::default()
            };
            let groups = (k.width.div_ceil(8), k.height.div_ceil(8), cameras.len() as u32);
            let out = self.run(
                ctx,
                &ctx.view_pipeline,
                &cameras,
                params,
                groups,
                pixels * chunk.len() as u64,
            )?;
            for (i, pose) in chunk.iter().enumerate() {
                let mut frame = Frame::empty(*k, *pose);
                let px = &out[i * pixels as usize..(i + 1) * pixels as usize];
                for (j, p) in px.iter().enumerate() {
                    frame.rgb[j] = [p[0] as u8, (p[0] >> 8) as u8, (p[0] >> 16) as u8];
                    frame.depth[j] = f32::from_bits(p[1]);
                    frame.labels[j] = p[2] as u8;
                    frame.instances[j] = (p[2] >> 8) as u16;
                }
                frames.push(frame);
                if let Some(t) = triangles.as_deref_mut() {
                    t.push(px.iter().map(|p| p[3]).collect());
                }
            }
        }
        Ok(frames)
    }

    /// Renders the orthographic height map of a grid.
    pub fn render_heightmap(
        &self,
        ctx: &GpuContext,
        grid: &Grid,
        spp: u32,
        seed: u32,
    ) -> Result<HeightMapImage, GpuError> {
        Ok(self.render_heightmap_traced(ctx, grid, spp, seed)?.0)
    }

    /// The height map and each vertex's hit triangle.
    pub fn render_heightmap_traced(
        &self,
        ctx: &GpuContext,
        grid: &Grid,
        spp: u32,
        seed: u32,
    ) -> Result<(HeightMapImage, Vec<u32>), GpuError> {
        let params = GpuParams {
            x_min: grid.x_min as f32,
            y_max: grid.y_max as f32,
            cell_m: grid.cell as f32,
            z_top: self.z_top,
            rows: grid.rows,
            cols: grid.cols,
            spp,
            sample_seed: seed,
            ..GpuParams::default()
        };
        let groups = (grid.cols.div_ceil(8), grid.rows.div_ceil(8), 1);
        let out = self.run(ctx, &ctx.ortho_pipeline, &[], params, groups, grid.len() as u64)?;
        let mut map = HeightMapImage::empty(*grid);
        for (j, p) in out.iter().enumerate() {
            map.rgb[j] = [p[0] as u8, (p[0] >> 8) as u8, (p[0] >> 16) as u8];
            map.height[j] = f32::from_bits(p[1]);
            map.labels[j] = p[2] as u8;
            map.instances[j] = (p[2] >> 8) as u16;
        }
        let triangles = out.iter().map(|p| p[3]).collect();
        Ok((map, triangles))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every shader parses and validates with naga, on any machine.
    #[test]
    fn shaders_validate_with_naga() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
        let mut checked = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
                continue;
            }
            // Shaders are compiled behind the generated prelude.
            let source = shader_prelude() + &std::fs::read_to_string(&path).unwrap();
            let module = naga::front::wgsl::parse_str(&source)
                .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&source)));
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
                .validate(&module)
                .unwrap_or_else(|e| panic!("{}: {:?}", path.display(), e));
            let entry_points: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
            if path.ends_with("trace.wgsl") {
                assert!(entry_points.contains(&"view_main") && entry_points.contains(&"ortho_main"));
            }
            checked += 1;
        }
        assert!(checked >= 1);
    }
}
