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
use layout::{
    ENV_GRADIENT, ENV_IMAGE, ENV_UNIFORM, GpuAreaLight, GpuCamera, GpuLight, GpuMaterial, GpuObject, GpuParams,
    GpuPathInfo, GpuSceneInfo, GpuTri, vec4,
};
pub use layout::{MAX_AREA_LIGHTS, MAX_LIGHTS, TextureKind, shader_prelude, shader_source};

use super::camera::PerspectiveCamera;
use super::cpu::CpuTracer;
use super::film::Film;
use super::light::{EnvironmentLight, EnvironmentRadiance, RectLight};
use super::{Frame, HeightMapImage};
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::scene::{Integrator, RenderConfig};

/// Output and readback buffers, reused while large enough.
struct Scratch {
    capacity: u64,
    output: wgpu::Buffer,
    readback: wgpu::Buffer,
}

/// A scene's buffers on the GPU.
pub struct GpuScene {
    scene_buffers: [wgpu::Buffer; 7],
    /// The path integrator's bind group (its uniform and the environment's
    /// tables), when the world is path traced.
    path_group: Option<wgpu::BindGroup>,
    /// The integrators and film the world renders with.
    render: RenderConfig,
    /// Height from which orthographic rays start.
    z_top: f32,
    scratch: Mutex<Option<Scratch>>,
}

/// A path-traced pixel: the mean linear radiance of its samples, and the
/// mean of their squared luminance (for error estimates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RadianceMoments {
    /// Mean linear RGB radiance.
    pub mean: [f32; 3],
    /// Mean squared luminance of the samples.
    pub luminance_sq: f32,
}

impl RadianceMoments {
    /// The moments of `spp` samples from the shader's sums.
    fn from_sums(p: &[u32; 4], spp: u32) -> RadianceMoments {
        let n = spp.max(1) as f32;
        RadianceMoments {
            mean: [p[0], p[1], p[2]].map(|s| f32::from_bits(s) / n),
            luminance_sq: f32::from_bits(p[3]) / n,
        }
    }
}

/// Path samples one invocation traces per dispatch: llvmpipe ends every
/// loop of an invocation after 65,535 iterations in all, which a few dozen
/// path samples through a BVH reach (see `accumulate` in path.wgsl).
const PATH_SAMPLES_PER_DISPATCH: u32 = 4;

/// `params` once per dispatch of a path pass of `spp` samples.
fn sample_dispatches(params: GpuParams, spp: u32) -> Vec<GpuParams> {
    let spp = spp.max(1);
    (0..spp.div_ceil(PATH_SAMPLES_PER_DISPATCH))
        .map(|i| GpuParams {
            first_sample: i * PATH_SAMPLES_PER_DISPATCH,
            end_sample: ((i + 1) * PATH_SAMPLES_PER_DISPATCH).min(spp),
            ..params
        })
        .collect()
}

/// The path integrator's uniform and environment table for a world.
fn path_tables(area_lights: &[RectLight], env: &EnvironmentLight, max_bounces: u32) -> (GpuPathInfo, Vec<f32>) {
    let mut area = [GpuAreaLight::default(); MAX_AREA_LIGHTS];
    for (slot, l) in area.iter_mut().zip(area_lights) {
        *slot = GpuAreaLight {
            center: vec4(l.center, 0.0),
            half_u: vec4(l.half_u, 0.0),
            half_v: vec4(l.half_v, 0.0),
            normal_area: vec4(l.normal, l.area),
            radiance: vec4(l.radiance.into(), 0.0),
        };
    }
    let (rows, cols) = env.sampling_grid();
    let (marginal, conditionals) = env.sampling_cdfs();
    let mut table: Vec<f32> = marginal.to_vec();
    let conditional_offset = table.len() as u32;
    for cdf in conditionals {
        table.extend_from_slice(cdf);
    }
    let texel_offset = table.len() as u32;
    let zero = [0.0f32; 4];
    let rgb = |v: glam::Vec3, w: f32| [v.x, v.y, v.z, w];
    let (kind, zenith, horizon, ground, image) = match env.radiance_model() {
        EnvironmentRadiance::Uniform(l) => (ENV_UNIFORM, rgb(*l, 0.0), zero, zero, (0, 0)),
        EnvironmentRadiance::Gradient {
            zenith,
            horizon,
            ground,
        } => (
            ENV_GRADIENT,
            rgb(*zenith, 0.0),
            rgb(*horizon, 0.0),
            rgb(*ground, 0.0),
            (0, 0),
        ),
        EnvironmentRadiance::Image {
            width,
            height,
            texels,
            rotation_rad,
        } => {
            table.extend(texels.iter().flat_map(|t| t.to_array()));
            (ENV_IMAGE, [0.0, 0.0, 0.0, *rotation_rad], zero, zero, (*width, *height))
        }
    };
    let info = GpuPathInfo {
        config: [area_lights.len() as u32, kind, max_bounces, u32::from(env.is_black())],
        env_dims: [rows as u32, cols as u32, image.0 as u32, image.1 as u32],
        env_offsets: [0, conditional_offset, texel_offset, 0],
        zenith,
        horizon,
        ground,
        area,
    };
    (info, table)
}

impl GpuScene {
    /// Uploads the tracer's world and BVH.
    pub fn new(ctx: &GpuContext, tracer: &CpuTracer) -> Result<GpuScene, GpuError> {
        let world = &tracer.world;
        if world.lights.len() > MAX_LIGHTS {
            return Err(GpuError::TooManyLights(world.lights.len()));
        }
        if world.area_lights.len() > MAX_AREA_LIGHTS {
            return Err(GpuError::TooManyAreaLights(world.area_lights.len()));
        }
        if world.render.path_traced()
            && let Err(why) = &ctx.path_pipelines
        {
            return Err(GpuError::Unsupported(why.clone()));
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
        let materials: Vec<GpuMaterial> = world
            .materials
            .iter()
            .zip(&world.finishes)
            .map(|(m, f)| GpuMaterial::new(&m.albedo, f))
            .collect();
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
        let path_group = world.render.path_traced().then(|| {
            let (info, table) = path_tables(&world.area_lights, &world.environment, world.render.max_bounces);
            let uniform = mk("path", bytemuck::bytes_of(&info), wgpu::BufferUsages::UNIFORM);
            let table = mk("environment", bytemuck::cast_slice(&table), storage);
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("path"),
                layout: &ctx.path_layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: uniform.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: table.as_entire_binding(),
                    },
                ],
            })
        });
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
            path_group,
            render: world.render.clone(),
            z_top: top + 0.01,
            scratch: Mutex::new(None),
        })
    }

    /// Runs `pipeline` and reads back `pixels` results. A path pipeline
    /// (given the path group, bound as group 1) runs `params.spp` samples
    /// in several dispatches of one submission (see `sample_dispatches`).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        ctx: &GpuContext,
        pipeline: &wgpu::ComputePipeline,
        path_group: Option<&wgpu::BindGroup>,
        cameras: &[GpuCamera],
        params: GpuParams,
        groups: (u32, u32, u32),
        pixels: u64,
    ) -> Result<Vec<[u32; 4]>, GpuError> {
        ctx.check_lost()?;
        let params = match path_group {
            Some(_) => sample_dispatches(params, params.spp),
            None => vec![params],
        };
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
        let params_buffers: Vec<wgpu::Buffer> = params
            .iter()
            .map(|p| {
                device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("params"),
                    contents: bytemuck::bytes_of(p),
                    usage: wgpu::BufferUsages::UNIFORM,
                })
            })
            .collect();
        if let Some(e) = pollster::block_on(scope.pop()) {
            *scratch = None;
            return Err(GpuError::OutOfMemory(e.to_string()));
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let output = wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: &s.output,
            offset: 0,
            size: std::num::NonZeroU64::new(bytes),
        });
        let bind_groups: Vec<wgpu::BindGroup> = params_buffers
            .iter()
            .map(|params_buffer| {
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
                    resource: output.clone(),
                });
                device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("trace"),
                    layout: &ctx.layout,
                    entries: &entries,
                })
            })
            .collect();
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("trace") });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("trace"),
                timestamp_writes: None,
            });
            pass.set_pipeline(pipeline);
            if let Some(group) = path_group {
                pass.set_bind_group(1, group, &[]);
            }
            // Each dispatch is its own usage scope: the next one sees its writes.
            for bind_group in &bind_groups {
                pass.set_bind_group(0, bind_group, &[]);
                pass.dispatch_workgroups(groups.0, groups.1, groups.2);
            }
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
        let per_batch = batch_views(ctx, k);
        let path = self.render.integrator == Integrator::Path;
        // Under the path integrator the direct render gives the ground truth
        // (one sample, as on the CPU) and the path pass the colour.
        let direct_spp = if path { 1 } else { spp };
        let mut frames = Vec::with_capacity(poses.len());
        for (b, chunk) in poses.chunks(per_batch).enumerate() {
            let batch = (chunk, first_view + (b * per_batch) as u32);
            let out = self.view_batch(ctx, &ctx.view_pipeline, None, k, batch, direct_spp, seed)?;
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
        if path {
            let radiance = self.view_radiance(ctx, k, poses, spp, seed, first_view)?;
            let film = Film::new(&self.render.film);
            for (i, (frame, moments)) in frames.iter_mut().zip(&radiance).enumerate() {
                develop_view(&film, frame, moments, seed, first_view + i as u32);
            }
        }
        Ok(frames)
    }

    /// One dispatch batch of views through `pipeline`: `batch` = (poses,
    /// sample-hash view index of the first).
    #[allow(clippy::too_many_arguments)]
    fn view_batch(
        &self,
        ctx: &GpuContext,
        pipeline: &wgpu::ComputePipeline,
        path_group: Option<&wgpu::BindGroup>,
        k: &Intrinsics,
        (poses, first_view): (&[Pose], u32),
        spp: u32,
        seed: u32,
    ) -> Result<Vec<[u32; 4]>, GpuError> {
        let cameras = view_cameras(k, poses, spp, first_view);
        let params = GpuParams {
            spp,
            sample_seed: seed,
            views: cameras.len() as u32,
            ..GpuParams::default()
        };
        let groups = (k.width.div_ceil(8), k.height.div_ceil(8), cameras.len() as u32);
        let pixels = (k.pixel_count() * poses.len()) as u64;
        self.run(ctx, pipeline, path_group, &cameras, params, groups, pixels)
    }

    /// The path integrator's pipelines and bind group, or why there are none.
    fn path_pass<'a>(
        &'a self,
        ctx: &'a GpuContext,
    ) -> Result<(&'a (wgpu::ComputePipeline, wgpu::ComputePipeline), &'a wgpu::BindGroup), GpuError> {
        let pipelines = ctx
            .path_pipelines
            .as_ref()
            .map_err(|why| GpuError::Unsupported(why.clone()))?;
        let group = self.path_group.as_ref().ok_or_else(|| {
            GpuError::Unsupported("the scene is not path traced (render.integrator = \"direct\")".into())
        })?;
        Ok((pipelines, group))
    }

    /// Path-traced radiance of views (view i uses sample-stream view index
    /// `first_view + i`), per pixel before the film: what the CPU's
    /// `CpuTracer::view_radiance` estimates.
    pub fn view_radiance(
        &self,
        ctx: &GpuContext,
        k: &Intrinsics,
        poses: &[Pose],
        spp: u32,
        seed: u32,
        first_view: u32,
    ) -> Result<Vec<Vec<RadianceMoments>>, GpuError> {
        let ((view_pipeline, _), group) = self.path_pass(ctx)?;
        let pixels = k.pixel_count();
        let per_batch = batch_views(ctx, k);
        let mut views = Vec::with_capacity(poses.len());
        for (b, chunk) in poses.chunks(per_batch).enumerate() {
            let batch = (chunk, first_view + (b * per_batch) as u32);
            let out = self.view_batch(ctx, view_pipeline, Some(group), k, batch, spp, seed)?;
            views.extend(
                out.chunks(pixels)
                    .map(|px| px.iter().map(|p| RadianceMoments::from_sums(p, spp)).collect()),
            );
        }
        Ok(views)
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
        let path = self.render.heightmap_integrator == Integrator::Path;
        let params = self.ortho_params(grid, if path { 1 } else { spp }, seed);
        let groups = (grid.cols.div_ceil(8), grid.rows.div_ceil(8), 1);
        let out = self.run(ctx, &ctx.ortho_pipeline, None, &[], params, groups, grid.len() as u64)?;
        let mut map = HeightMapImage::empty(*grid);
        for (j, p) in out.iter().enumerate() {
            map.rgb[j] = [p[0] as u8, (p[0] >> 8) as u8, (p[0] >> 16) as u8];
            map.height[j] = f32::from_bits(p[1]);
            map.labels[j] = p[2] as u8;
            map.instances[j] = (p[2] >> 8) as u16;
        }
        let triangles = out.iter().map(|p| p[3]).collect();
        if path {
            let film = Film::new(&self.render.film);
            let radiance = self.heightmap_radiance(ctx, grid, spp, seed)?;
            for (pixel, (rgb, m)) in map.rgb.iter_mut().zip(&radiance).enumerate() {
                *rgb = film.develop(glam::Vec3::from(m.mean), 1.0, seed, u32::MAX, pixel as u32);
            }
        }
        Ok((map, triangles))
    }

    /// A height map's path-traced radiance per vertex, before the film.
    pub fn heightmap_radiance(
        &self,
        ctx: &GpuContext,
        grid: &Grid,
        spp: u32,
        seed: u32,
    ) -> Result<Vec<RadianceMoments>, GpuError> {
        let ((_, ortho_pipeline), group) = self.path_pass(ctx)?;
        let params = self.ortho_params(grid, spp, seed);
        let groups = (grid.cols.div_ceil(8), grid.rows.div_ceil(8), 1);
        let out = self.run(ctx, ortho_pipeline, Some(group), &[], params, groups, grid.len() as u64)?;
        Ok(out.iter().map(|p| RadianceMoments::from_sums(p, spp)).collect())
    }

    fn ortho_params(&self, grid: &Grid, spp: u32, seed: u32) -> GpuParams {
        GpuParams {
            x_min: grid.x_min as f32,
            y_max: grid.y_max as f32,
            cell_m: grid.cell as f32,
            z_top: self.z_top,
            rows: grid.rows,
            cols: grid.cols,
            spp,
            sample_seed: seed,
            ..GpuParams::default()
        }
    }
}

/// Views per dispatch: as many as one output binding holds (at most 256).
fn batch_views(ctx: &GpuContext, k: &Intrinsics) -> usize {
    (ctx.max_binding / (k.pixel_count() as u64 * 16)).clamp(1, 256) as usize
}

/// The cameras of `poses`; pose i gets sample-hash view index `first_view + i`.
fn view_cameras(k: &Intrinsics, poses: &[Pose], spp: u32, first_view: u32) -> Vec<GpuCamera> {
    poses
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
                dims: [k.width, k.height, spp, first_view + i as u32],
            }
        })
        .collect()
}

/// A view's RGB from its path-traced radiance, through the film, as
/// `CpuTracer::path_trace_view` develops it.
fn develop_view(film: &Film, frame: &mut Frame, moments: &[RadianceMoments], seed: u32, view: u32) {
    let cam = PerspectiveCamera::new(&frame.intrinsics, &frame.pose);
    let w = frame.intrinsics.width as usize;
    for (pixel, (rgb, m)) in frame.rgb.iter_mut().zip(moments).enumerate() {
        let axis = cam.direction((pixel % w) as f32, (pixel / w) as f32);
        *rgb = film.develop(glam::Vec3::from(m.mean), 1.0 / axis.length(), seed, view, pixel as u32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shader module (prelude, trace.wgsl, path.wgsl) parses and
    /// validates with naga on any machine, and holds every file in shaders/.
    #[test]
    fn shaders_validate_with_naga() {
        let source = shader_source();
        let module = naga::front::wgsl::parse_str(&source).unwrap_or_else(|e| panic!("{}", e.emit_to_string(&source)));
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
            .validate(&module)
            .unwrap_or_else(|e| panic!("{e:?}"));
        let entry_points: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
        for entry in ["view_main", "ortho_main", "path_view_main", "path_ortho_main"] {
            assert!(entry_points.contains(&entry), "{entry} missing: {entry_points:?}");
        }
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
        let mut files = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().and_then(|e| e.to_str()) == Some("wgsl") {
                let text = std::fs::read_to_string(&path).unwrap();
                assert!(source.contains(&text), "{} is not compiled", path.display());
                files += 1;
            }
        }
        assert_eq!(files, 2);
    }
}
