//! Rendering benchmark: `cargo bench --bench render` (add `-- --quick` for
//! fewer repetitions). Prints BVH build time, rays per second, milliseconds
//! per 320x240 view (1 spp and the default 4 spp) and per 1025x1025 height
//! map, and file-encoding time, on a typical scene (table + 8 objects).

use std::time::{Duration, Instant};

use glam::Vec3A;
use obvhs::BvhBuildParams;
use obvhs::bvh2::builder::build_bvh2_from_tris;
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::ray::{Ray, RayHit};
use obvhs::triangle::Triangle;
use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::Config;
use viewmap::dataset::scene_folder;
use viewmap::geometry::{Grid, Intrinsics};
use viewmap::render::camera::{OrthoCamera, PerspectiveCamera};
use viewmap::render::{CpuTracer, World, sample_seed};
use viewmap::scene::{sample_scene, view_poses};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn time_ms<T>(reps: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut samples = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        std::hint::black_box(f());
        samples.push(t.elapsed().as_secs_f64() * 1e3);
    }
    median(samples)
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 3 } else { 11 };
    let mut config = Config::default();
    config.scene.objects = [8, 8];
    let library = AssetLibrary::from_config(&config.assets).unwrap();
    let scene = sample_scene(&config.scene_settings(), &library, 1, SplitSelection::All).unwrap();
    let world = World::build(&scene).unwrap();
    let triangles = world.triangle_count();

    // BVH builds.
    let build_ours = time_ms(reps, || CpuTracer::new(world.clone()).build_time);
    let tris: Vec<Triangle> = world
        .positions
        .iter()
        .map(|p| Triangle {
            v0: p[0],
            v1: p[1],
            v2: p[2],
        })
        .collect();
    let build_cw = time_ms(reps, || {
        build_cwbvh_from_tris(&tris, BvhBuildParams::medium_build(), &mut Duration::default())
    });
    let tracer = CpuTracer::new(world);
    let bvh2 = build_bvh2_from_tris(&tris, BvhBuildParams::medium_build(), &mut Duration::default());
    let cwbvh = build_cwbvh_from_tris(&tris, BvhBuildParams::medium_build(), &mut Duration::default());

    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let poses = view_poses(&scene, 8);
    let seed = sample_seed(scene.seed);
    let threads = rayon::current_num_threads();

    // Primary rays only: CwBvh vs Bvh2 on the same rays (single thread).
    let mut rays: Vec<(Vec3A, Vec3A)> = Vec::new();
    for pose in &poses {
        let cam = PerspectiveCamera::new(&k, pose);
        for v in 0..240 {
            for u in 0..320 {
                rays.push((cam.origin, cam.direction(u as f32, v as f32)));
            }
        }
    }
    let ours_ms = time_ms(reps.min(5), || {
        rays.iter()
            .filter(|(o, d)| tracer.closest(*o, *d, f32::INFINITY).triangle < u32::MAX - 1)
            .count()
    });
    // obvhs's own traversals on the same rays, clipped at the table as ours are.
    let table_t = |o: &Vec3A, d: &Vec3A| if d.z < 0.0 { -o.z / d.z } else { f32::INFINITY };
    let cw_ms = time_ms(reps.min(5), || {
        rays.iter()
            .filter(|(o, d)| {
                let mut hit = RayHit::none();
                cwbvh.ray_traverse(Ray::new(*o, *d, 0.0, table_t(o, d)), &mut hit, |r, i| {
                    tris[cwbvh.primitive_indices[i] as usize].intersect(r)
                })
            })
            .count()
    });
    let b2_ms = time_ms(reps.min(5), || {
        rays.iter()
            .filter(|(o, d)| {
                let mut hit = RayHit::none();
                bvh2.ray_traverse(Ray::new(*o, *d, 0.0, table_t(o, d)), &mut hit, |r, i| {
                    tris[bvh2.primitive_indices[i] as usize].intersect(r)
                })
            })
            .count()
    });

    // Rays cast by a 1-spp view: one primary ray per pixel plus one shadow
    // ray per light facing the hit surface.
    let lights: Vec<Vec3A> = tracer.world.lights.iter().map(|l| Vec3A::from(l.direction)).collect();
    let count_rays = |origin: Vec3A, dir: Vec3A| -> u64 {
        let hit = tracer.closest(origin, dir, f32::INFINITY);
        match tracer.surface(origin, dir, hit) {
            Some(s) => {
                1 + lights
                    .iter()
                    .filter(|l| s.surface.shading_normal.dot(**l) > 0.0 && s.surface.geometric_normal.dot(**l) > 0.0)
                    .count() as u64
            }
            None => 1,
        }
    };
    let view_rays: u64 = {
        let cam = PerspectiveCamera::new(&k, &poses[0]);
        (0..240)
            .flat_map(|v| (0..320).map(move |u| (u, v)))
            .map(|(u, v)| count_rays(cam.origin, cam.direction(u as f32, v as f32)))
            .sum::<u64>()
    };
    let grid = Grid::square(scene.map.x_min, scene.map.y_min, scene.map.size, 1025);
    let ortho = OrthoCamera {
        grid,
        z_top: tracer.world.bounds.max.z + 0.01,
    };
    let map_rays: u64 = (0..1025u32)
        .flat_map(|r| (0..1025u32).map(move |c| (r, c)))
        .map(|(r, c)| count_rays(ortho.origin(f64::from(r), f64::from(c)), OrthoCamera::DIRECTION))
        .sum();

    let view_1spp = {
        let mut per_view = Vec::new();
        for _ in 0..reps {
            let t = Instant::now();
            for (i, p) in poses.iter().enumerate() {
                std::hint::black_box(tracer.render_view(&k, p, 1, seed, i as u32));
            }
            per_view.push(t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64);
        }
        median(per_view)
    };
    let view_4spp = {
        let mut per_view = Vec::new();
        for _ in 0..reps.min(5) {
            let t = Instant::now();
            for (i, p) in poses.iter().enumerate() {
                std::hint::black_box(tracer.render_view(&k, p, 4, seed, i as u32));
            }
            per_view.push(t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64);
        }
        median(per_view)
    };
    let map_ms = time_ms(reps.min(7), || tracer.render_heightmap(&grid, 1, seed));

    // Encoding (PNG, EXR, JSON) of one view and one height map.
    let frame = tracer.render_view(&k, &poses[0], 4, seed, 0);
    let map = tracer.render_heightmap(&grid, 1, seed);
    let dir = tempfile::tempdir().unwrap();
    let enc_view = time_ms(reps, || scene_folder::write_view(dir.path(), 0, &frame, false).unwrap());
    let enc_map = time_ms(reps.min(5), || {
        scene_folder::write_heightmap(dir.path(), &map, "rendered", false).unwrap()
    });

    // The GPU path on whatever adapter is present, beside the CPU numbers.
    let gpu_rows = match viewmap::render::gpu::GpuContext::new(true) {
        Err(e) => vec![format!("| GPU | not measured: {e} |")],
        Ok(ctx) => {
            let ctx = std::sync::Arc::new(ctx);
            let name = ctx.adapter.name.clone();
            let renderer = viewmap::render::Renderer::new(
                CpuTracer::new(World::build(&scene).unwrap()),
                &viewmap::render::ResolvedBackend::Gpu(ctx),
            )
            .unwrap();
            let batch: Vec<_> = (0..8).flat_map(|_| poses.iter().copied()).collect();
            let views_ms = time_ms(reps.min(3), || renderer.render_views(&k, &batch, 1, seed, 0).unwrap());
            let views4_ms = time_ms(reps.min(3), || renderer.render_views(&k, &batch, 4, seed, 0).unwrap());
            let map_gpu_ms = time_ms(reps.min(3), || renderer.render_heightmap(&grid, 1, seed).unwrap());
            let n = batch.len() as f64;
            vec![
                format!("| GPU adapter | {name} |"),
                format!(
                    "| GPU 320x240 views, 1 spp, batches of {} (incl. readback) | {:.2} ms/view = {:.0} views/s |",
                    batch.len(),
                    views_ms / n,
                    n / views_ms * 1e3
                ),
                format!("| GPU 320x240 views, 4 spp | {:.2} ms/view |", views4_ms / n),
                format!("| GPU 1025x1025 height map, 1 spp (incl. readback) | {map_gpu_ms:.1} ms |"),
            ]
        }
    };

    println!(
        "viewmap render benchmark ({threads} threads, {} objects, {triangles} triangles)",
        scene.objects.len()
    );
    println!("| measurement | value |");
    println!("| --- | --- |");
    println!("| BVH build, obvhs Bvh2 flattened (used) | {build_ours:.2} ms |");
    println!("| BVH build, obvhs CwBvh (for comparison) | {build_cw:.2} ms |");
    let n = rays.len() as f64;
    println!(
        "| primary rays, 1 thread, our traversal (used) | {:.2} M rays/s |",
        n / ours_ms / 1e3
    );
    println!(
        "| primary rays, 1 thread, obvhs CwBvh traversal | {:.2} M rays/s |",
        n / cw_ms / 1e3
    );
    println!(
        "| primary rays, 1 thread, obvhs Bvh2 traversal | {:.2} M rays/s |",
        n / b2_ms / 1e3
    );
    println!(
        "| 320x240 view, 1 spp (rays incl. shadow: {view_rays}) | {view_1spp:.2} ms = {:.1} M rays/s |",
        view_rays as f64 / view_1spp / 1e3
    );
    println!("| 320x240 view, 4 spp | {view_4spp:.2} ms |");
    println!(
        "| 1025x1025 height map, 1 spp (rays: {map_rays}) | {map_ms:.1} ms = {:.1} M rays/s |",
        map_rays as f64 / map_ms / 1e3
    );
    println!("| encode + write one view (rgb, depth exr/png, labels, instances) | {enc_view:.2} ms |");
    println!("| encode + write one height map (rgb, height exr/png, labels, instances, meta) | {enc_map:.1} ms |");
    for row in gpu_rows {
        println!("{row}");
    }
}
