//! Path-tracer benchmark: `cargo bench --bench path` (add `-- --quick` for
//! fewer repetitions). Renders 320x240 views of a scene sampled with
//! scenes/dataset-photoreal.toml (area lights, gradient environment, GGX
//! finishes) at 64 samples per pixel and 4 bounces, and prints
//! milliseconds per view, rays per second (closest-hit and shadow rays,
//! counted on the same sample streams), and the direct integrator's time
//! on the same views for scale; then the structured-light and ToF models'
//! cost per view, and the active-stereo model's (two infrared renders and
//! block matching). `-- --gpu` also renders the views with the WGSL path
//! integrator on the preferred wgpu adapter (software ones included) and
//! reports its time against the CPU's, rays counted on the CPU's streams.

use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;
use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::Config;
use viewmap::geometry::Intrinsics;
use viewmap::render::camera::PerspectiveCamera;
use viewmap::render::cpu::jitter;
use viewmap::render::integrator::{LightStrategy, SampleStream};
use viewmap::render::{CpuTracer, World, sample_seed, sensor};
use viewmap::scene::{DepthSensor, Integrator, sample_scene, view_poses};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 1 } else { 3 };
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/dataset-photoreal.toml");
    let mut config = Config::load(std::path::Path::new(path)).expect("scenes/dataset-photoreal.toml");
    config.scene.objects = [8, 8];
    let spp = config.render.view_spp;
    let library = AssetLibrary::from_config(&config.assets).unwrap();
    let scene = sample_scene(&config.scene_settings(), &library, 1, SplitSelection::Test).unwrap();
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let mut direct_scene = scene.clone();
    direct_scene.render.integrator = Integrator::Direct;
    direct_scene.render.depth_sensor = DepthSensor::Ideal;
    let direct = CpuTracer::new(World::build(&direct_scene).unwrap());
    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let seed = sample_seed(scene.seed);
    let poses = view_poses(&scene, 3);
    println!(
        "scene: {} triangles, {} directional + {} area lights, environment {}, {} threads",
        tracer.world.triangle_count(),
        tracer.world.lights.len(),
        tracer.world.area_lights.len(),
        if scene.environment.is_some() {
            "gradient"
        } else {
            "uniform"
        },
        rayon::current_num_threads()
    );
    println!(
        "{:<8} {:>12} {:>12} {:>10} {:>14}",
        "view", "path ms", "Mrays/s", "rays/px", "direct 4spp ms"
    );
    let (mut all_ms, mut all_rays) = (Vec::new(), 0u64);
    let mut rays_per_view = Vec::new();
    for (v, pose) in poses.iter().enumerate() {
        // Rays of exactly these paths: the same streams, counted.
        let cam = PerspectiveCamera::new(&k, pose);
        let rays: u64 = (0..k.pixel_count())
            .into_par_iter()
            .map(|i| {
                let (col, row) = ((i % 320) as f32, (i / 320) as f32);
                (0..spp)
                    .map(|s| {
                        let (du, dv) = if s == 0 {
                            (0.0, 0.0)
                        } else {
                            jitter(seed, v as u32, i as u32, s)
                        };
                        let mut stream = SampleStream::new(seed, v as u32, i as u32, s);
                        let _: Vec3 = tracer.path_radiance(
                            cam.origin,
                            cam.direction(col + du, row + dv),
                            &mut stream,
                            LightStrategy::Mis,
                        );
                        u64::from(stream.rays())
                    })
                    .sum::<u64>()
            })
            .sum();
        let mut times = Vec::new();
        for _ in 0..reps {
            let t = Instant::now();
            std::hint::black_box(tracer.render_view(&k, pose, spp, seed, v as u32));
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let ms = median(times);
        let t = Instant::now();
        std::hint::black_box(direct.render_view(&k, pose, 4, seed, v as u32));
        let direct_ms = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "{v:<8} {ms:>12.0} {:>12.1} {:>10.1} {direct_ms:>14.1}",
            rays as f64 / ms / 1e3,
            rays as f64 / k.pixel_count() as f64
        );
        all_ms.push(ms);
        all_rays += rays;
        rays_per_view.push(rays);
    }
    let total_ms: f64 = all_ms.iter().sum();
    println!(
        "mean: {:.0} ms per 320x240 view at {spp} spp, {} bounces; {:.1} M rays/s",
        total_ms / all_ms.len() as f64,
        scene.render.max_bounces,
        all_rays as f64 / total_ms / 1e3
    );
    // Depth sensor models on the direct render of the same views.
    for sensor_kind in [DepthSensor::StructuredLight, DepthSensor::Tof, DepthSensor::Stereo] {
        let mut s = direct_scene.clone();
        s.render.depth_sensor = sensor_kind;
        let t = CpuTracer::new(World::build(&s).unwrap());
        let frames: Vec<_> = poses
            .iter()
            .enumerate()
            .map(|(v, p)| t.render_view(&k, p, 1, seed, v as u32))
            .collect();
        let start = Instant::now();
        for (v, mut f) in frames.into_iter().enumerate() {
            sensor::measure(&t, &mut f, seed, v as u32);
            std::hint::black_box(&f);
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / poses.len() as f64;
        let valid: usize = frames_valid(&t, &poses, &k, seed);
        println!(
            "depth sensor {sensor_kind:?}: {ms:.1} ms per view, {:.1} % of pixels valid",
            valid as f64 * 100.0 / (poses.len() * k.pixel_count()) as f64
        );
    }
    if std::env::args().any(|a| a == "--gpu") {
        gpu_views(&tracer, &k, &poses, spp, seed, &rays_per_view, reps);
    }
}

/// Valid sensor pixels over the views (measured again, outside the timing).
fn frames_valid(t: &CpuTracer, poses: &[viewmap::geometry::Pose], k: &Intrinsics, seed: u32) -> usize {
    poses
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let mut f = t.render_view(k, p, 1, seed, v as u32);
            sensor::measure(t, &mut f, seed, v as u32);
            f.depth.iter().filter(|d| d.is_finite()).count()
        })
        .sum()
}

/// The same views with the WGSL path integrator on the preferred adapter.
fn gpu_views(
    tracer: &CpuTracer,
    k: &Intrinsics,
    poses: &[viewmap::geometry::Pose],
    spp: u32,
    seed: u32,
    rays: &[u64],
    reps: usize,
) {
    let ctx = match viewmap::render::gpu::GpuContext::new(true) {
        Ok(ctx) => ctx,
        Err(e) => {
            println!("gpu: {e}");
            return;
        }
    };
    let scene = viewmap::render::gpu::GpuScene::new(&ctx, tracer).expect("the scene uploads");
    println!("gpu: {} ({})", ctx.adapter.name, ctx.adapter.device_type);
    let mut total = (0.0, 0u64);
    for (v, pose) in poses.iter().enumerate() {
        let mut times = Vec::new();
        for _ in 0..reps {
            let t = Instant::now();
            std::hint::black_box(scene.render_views(&ctx, k, &[*pose], spp, seed, v as u32).unwrap());
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let ms = median(times);
        println!("gpu view {v}: {ms:.0} ms, {:.1} M rays/s", rays[v] as f64 / ms / 1e3);
        total.0 += ms;
        total.1 += rays[v];
    }
    println!(
        "gpu mean: {:.0} ms per view, {:.1} M rays/s",
        total.0 / poses.len() as f64,
        total.1 as f64 / total.0 / 1e3
    );
}
