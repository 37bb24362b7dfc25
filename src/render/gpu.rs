//! The GPU tracer: a wgpu compute path (Vulkan, Metal, DX12) running
//! `shaders/trace.wgsl` over the same flattened BVH, triangles, materials
//! and lights as the CPU tracer, with the same per-pixel sample hash, so
//! its images agree with the CPU reference to rounding.
//!
//! Scene building stays in Rust: a [`GpuScene`] is made from a
//! [`CpuTracer`] (whose BVH and triangle order it uploads once). Views are
//! rendered in batches (one dispatch, one readback per batch), and buffers
//! are reused across the calls of a scene.

use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

use super::cpu::CpuTracer;
use super::{Frame, HeightMapImage};
use crate::assets::Texture;
use crate::geometry::{Grid, Intrinsics, Pose};

/// The WGSL source (validated by naga in the unit tests).
pub const SHADER_SOURCE: &str = include_str!("../../shaders/trace.wgsl");

/// Most lights the shader's uniform holds.
pub const MAX_LIGHTS: usize = 8;

/// GPU problems, each with a clear message.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (install a Vulkan driver, e.g. Debian's mesa-vulkan-drivers for the software llvmpipe)"
    )]
    NoAdapter,
    #[error("the GPU adapter {0} is a software renderer; --backend auto uses the CPU tracer instead")]
    SoftwareOnly(String),
    #[error("could not open the GPU device: {0}")]
    Device(String),
    #[error("GPU out of memory: {0}")]
    OutOfMemory(String),
    #[error("GPU error: {0}")]
    Validation(String),
    #[error("the GPU device was lost: {0}")]
    Lost(String),
    #[error("reading results back from the GPU failed: {0}")]
    Readback(String),
    #[error("the scene has {0} lights; the GPU path supports at most {MAX_LIGHTS}")]
    TooManyLights(usize),
}

/// A description of one adapter.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    /// True for software rasterisers such as llvmpipe.
    pub software: bool,
}

fn summarize(info: &wgpu::AdapterInfo) -> AdapterSummary {
    AdapterSummary {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
        software: info.device_type == wgpu::DeviceType::Cpu,
    }
}

fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12,
        ..wgpu::InstanceDescriptor::new_without_display_handle_from_env()
    })
}

/// Every adapter wgpu finds.
pub fn list_adapters() -> Vec<AdapterSummary> {
    let instance = instance();
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| summarize(&a.get_info()))
        .collect()
}

/// An open device with the tracer's pipelines.
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pub adapter: AdapterSummary,
    layout: wgpu::BindGroupLayout,
    view_pipeline: wgpu::ComputePipeline,
    ortho_pipeline: wgpu::ComputePipeline,
    lost: Arc<Mutex<Option<String>>>,
    max_binding: u64,
}

fn storage(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn uniform(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl GpuContext {
    /// Opens the preferred adapter; `allow_software` accepts llvmpipe-like
    /// CPU adapters (tests, `--backend gpu`), otherwise they are refused.
    pub fn new(allow_software: bool) -> Result<GpuContext, GpuError> {
        let instance = instance();
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|_| GpuError::NoAdapter)?;
        let summary = summarize(&adapter.get_info());
        if summary.software && !allow_software {
            return Err(GpuError::SoftwareOnly(summary.name));
        }
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("viewmap"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        let lost = Arc::new(Mutex::new(None));
        let flag = lost.clone();
        device.set_device_lost_callback(move |reason, message| {
            *flag.lock().expect("no poisoning") = Some(format!("{reason:?}: {message}"));
        });
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("trace.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER_SOURCE.into()),
        });
        let mut entries: Vec<wgpu::BindGroupLayoutEntry> = (0..6).map(|b| storage(b, true)).collect();
        entries.push(uniform(6));
        entries.push(storage(7, true));
        entries.push(uniform(8));
        entries.push(storage(9, false));
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("trace"),
            entries: &entries,
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("trace"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let view_pipeline = pipeline("view_main");
        let ortho_pipeline = pipeline("ortho_main");
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Validation(e.to_string()));
        }
        Ok(GpuContext {
            device,
            queue,
            adapter: summary,
            layout,
            view_pipeline,
            ortho_pipeline,
            lost,
            max_binding: limits.max_storage_buffer_binding_size.min(limits.max_buffer_size),
        })
    }

    fn check_lost(&self) -> Result<(), GpuError> {
        match self.lost.lock().expect("no poisoning").as_ref() {
            Some(m) => Err(GpuError::Lost(m.clone())),
            None => Ok(()),
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuTri {
    v0: [f32; 4],
    e1: [f32; 4],
    e2: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuObject {
    rows: [[f32; 4]; 3],
    ids: [u32; 4],
}

/// Texture parameters (see `albedo` in trace.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuMaterial {
    a: [f32; 4],
    b: [f32; 4],
    c: [f32; 4],
    d: [f32; 4],
    kind: [u32; 4],
}

fn rgb4(c: [f32; 3], w: f32) -> [f32; 4] {
    [c[0], c[1], c[2], w]
}

impl GpuMaterial {
    fn new(t: &Texture) -> GpuMaterial {
        let mut m = GpuMaterial::default();
        match t {
            Texture::Plain { color } => m.a = rgb4(*color, 0.0),
            Texture::Noise {
                color_a,
                color_b,
                scale_m,
                octaves,
            } => {
                m.a = rgb4(*color_a, 0.0);
                m.b = rgb4(*color_b, *scale_m);
                m.kind = [1, *octaves, 0, 0];
            }
            Texture::Checker {
                color_a,
                color_b,
                square_m,
            } => {
                m.a = rgb4(*color_a, 0.0);
                m.b = rgb4(*color_b, *square_m);
                m.kind = [2, 0, 0, 0];
            }
            Texture::Wood {
                color_light,
                color_dark,
                ring_spacing_m,
                distortion,
                seed,
            } => {
                m.a = rgb4(*color_light, 0.0);
                m.b = rgb4(*color_dark, *ring_spacing_m);
                m.d = [*distortion, 0.0, 0.0, 0.0];
                m.kind = [3, *seed, 0, 0];
            }
            Texture::Speckle {
                base,
                fleck,
                cell_m,
                density,
            } => {
                m.a = rgb4(*base, 0.0);
                m.b = rgb4(*fleck, *cell_m);
                m.d = [*density, 0.0, 0.0, 0.0];
                m.kind = [4, 0, 0, 0];
            }
            Texture::Band {
                color_a,
                color_b,
                axis,
                offset_m,
                half_width_m,
            } => {
                m.a = rgb4(*color_a, 0.0);
                m.b = rgb4(*color_b, 0.0);
                m.c = [axis[0], axis[1], axis[2], *offset_m];
                m.d = [*half_width_m, 0.0, 0.0, 0.0];
                m.kind = [5, 0, 0, 0];
            }
        }
        m
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuSceneInfo {
    table: [f32; 4],
    ambient: [f32; 4],
    background: [f32; 4],
    counts: [u32; 4],
    lights: [[f32; 8]; MAX_LIGHTS],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuCamera {
    origin: [f32; 4],
    c0: [f32; 4],
    c1: [f32; 4],
    c2: [f32; 4],
    k: [f32; 4],
    dims: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuParams {
    ortho: [f32; 4],
    grid: [u32; 4],
    misc: [u32; 4],
}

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

fn vec4(v: glam::Vec3A, w: f32) -> [f32; 4] {
    [v.x, v.y, v.z, w]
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
                    rows: [[x.x, y.x, z.x, t.x], [x.y, y.y, z.y, t.y], [x.z, y.z, z.z, t.z]],
                    ids: [u32::from(o.class_id), u32::from(o.instance_id), 0, 0],
                }
            })
            .collect();
        let materials: Vec<GpuMaterial> = world.materials.iter().map(|m| GpuMaterial::new(&m.albedo)).collect();
        let mut lights = [[0.0f32; 8]; MAX_LIGHTS];
        for (slot, l) in lights.iter_mut().zip(&world.lights) {
            *slot = [
                l.direction.x,
                l.direction.y,
                l.direction.z,
                0.0,
                l.irradiance.x,
                l.irradiance.y,
                l.irradiance.z,
                0.0,
            ];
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
                ortho: [0.0; 4],
                grid: [0; 4],
                misc: [seed, cameras.len() as u32, 0, 0],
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
            ortho: [grid.x_min as f32, grid.y_max as f32, grid.cell as f32, self.z_top],
            grid: [grid.rows, grid.cols, spp, seed],
            misc: [seed, 0, 0, 0],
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
            let source = std::fs::read_to_string(&path).unwrap();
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

    #[test]
    fn layouts_match_the_shader() {
        assert_eq!(std::mem::size_of::<GpuTri>(), 48);
        assert_eq!(std::mem::size_of::<GpuObject>(), 64);
        assert_eq!(std::mem::size_of::<GpuMaterial>(), 80);
        assert_eq!(std::mem::size_of::<GpuCamera>(), 96);
        assert_eq!(std::mem::size_of::<GpuParams>(), 48);
        assert_eq!(std::mem::size_of::<GpuSceneInfo>(), 64 + 32 * MAX_LIGHTS);
        assert_eq!(std::mem::size_of::<super::super::bvh::FlatNode>(), 32);
    }
}
