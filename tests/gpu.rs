//! The GPU tracer against the CPU reference, on whatever adapter exists
//! (in CI: Mesa's software llvmpipe). Without an adapter these tests say so
//! and pass, unless VIEWMAP_REQUIRE_GPU is set (CI sets it), in which case
//! they fail: CI cannot silently stop testing the GPU path.
#![allow(clippy::needless_range_loop)] // pixel indices address several parallel images

use std::process::Command;
use std::sync::Arc;

use glam::dvec3;
use viewmap::assets::SplitSelection;
use viewmap::geometry::{Grid, Intrinsics};
use viewmap::render::cpu::HIT_NONE;
use viewmap::render::gpu::GpuContext;
use viewmap::render::{CpuTracer, Renderer, ResolvedBackend, World, sample_seed};
use viewmap::scene::{Scene, look_at_pose, view_poses};

mod common;

fn scene(seed: u64) -> Scene {
    common::sample_default_scene(seed, SplitSelection::All)
}

fn gpu() -> Option<Arc<GpuContext>> {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // Only silences a Mesa warning; tests do not need it otherwise.
        eprintln!("(XDG_RUNTIME_DIR unset: Mesa may warn)");
    }
    match GpuContext::new(true) {
        Ok(ctx) => {
            eprintln!("GPU adapter: {} ({})", ctx.adapter.name, ctx.adapter.device_type);
            Some(Arc::new(ctx))
        }
        Err(e) => {
            assert!(
                std::env::var_os("VIEWMAP_REQUIRE_GPU").is_none(),
                "VIEWMAP_REQUIRE_GPU is set but: {e}"
            );
            eprintln!("skipping GPU test: {e}");
            None
        }
    }
}

/// Test 1: random scenes, views and height maps, GPU vs CPU.
#[test]
fn gpu_matches_cpu() {
    let Some(ctx) = gpu() else { return };
    let backend = ResolvedBackend::Gpu(ctx);
    for seed in [1u64, 12] {
        let s = scene(seed);
        let renderer = Renderer::new(CpuTracer::new(World::build(&s).unwrap()), &backend).unwrap();
        let (ctx, gpu_scene) = renderer.gpu().unwrap();
        let cpu = &renderer.tracer;
        let k = Intrinsics::from_fov(160, 120, 60.0, 45.0);
        let poses = view_poses(&s, 4);
        let spp = 2;
        let sseed = sample_seed(s.seed);
        let mut tris = Vec::new();
        let gpu_frames = gpu_scene
            .render_views_traced(ctx, &k, &poses, spp, sseed, 0, Some(&mut tris))
            .unwrap();
        let (mut pixels, mut differ, mut rgb_sum) = (0usize, 0usize, 0u64);
        for (i, (pose, g)) in poses.iter().zip(&gpu_frames).enumerate() {
            let c = cpu.render_view(&k, pose, spp, sseed, i as u32);
            let cam = viewmap::render::camera::PerspectiveCamera::new(&k, pose);
            for px in 0..k.pixel_count() {
                pixels += 1;
                let (u, v) = ((px % 160) as f32, (px / 160) as f32);
                let cpu_tri = cpu.closest(cam.origin, cam.direction(u, v), f32::INFINITY).triangle;
                let gpu_tri = tris[i][px];
                if cpu_tri != gpu_tri {
                    differ += 1;
                } else if cpu_tri != HIT_NONE {
                    assert!(
                        (c.depth[px] - g.depth[px]).abs() <= 1e-4,
                        "view {i} px {px}: {} vs {}",
                        c.depth[px],
                        g.depth[px]
                    );
                    assert_eq!((c.labels[px], c.instances[px]), (g.labels[px], g.instances[px]));
                } else {
                    assert!(g.depth[px].is_nan() && g.labels[px] == 255);
                }
                for ch in 0..3 {
                    rgb_sum += u64::from(c.rgb[px][ch].abs_diff(g.rgb[px][ch]));
                }
            }
        }
        let rgb_mean = rgb_sum as f64 / (3 * pixels) as f64;
        eprintln!(
            "seed {seed} views: {differ} of {pixels} pixels hit another triangle; RGB mean |diff| {rgb_mean:.4} levels"
        );
        assert!(differ * 1000 <= pixels, "{differ} of {pixels} pixels differ");
        assert!(rgb_mean <= 1.0, "RGB mean abs difference {rgb_mean}");

        let grid = Grid::square(s.map.x_min, s.map.y_min, s.map.size, 257);
        let (gmap, gtris) = gpu_scene.render_heightmap_traced(ctx, &grid, 1, sseed).unwrap();
        let cmap = cpu.render_heightmap(&grid, 1, sseed);
        let z_top = cpu.world.bounds.max.z + 0.01;
        let ortho = viewmap::render::camera::OrthoCamera { grid, z_top };
        let (mut differ, mut rgb_sum) = (0usize, 0u64);
        for i in 0..grid.len() {
            let (r, c) = ((i / 257) as f64, (i % 257) as f64);
            let cpu_tri = cpu
                .closest(
                    ortho.origin(r, c),
                    viewmap::render::camera::OrthoCamera::DIRECTION,
                    f32::INFINITY,
                )
                .triangle;
            if cpu_tri != gtris[i] {
                differ += 1;
            } else {
                assert!((cmap.height[i] - gmap.height[i]).abs() <= 1e-4, "vertex {i}");
                assert_eq!((cmap.labels[i], cmap.instances[i]), (gmap.labels[i], gmap.instances[i]));
            }
            for ch in 0..3 {
                rgb_sum += u64::from(cmap.rgb[i][ch].abs_diff(gmap.rgb[i][ch]));
            }
        }
        let rgb_mean = rgb_sum as f64 / (3 * grid.len()) as f64;
        eprintln!(
            "seed {seed} height map: {differ} of {} vertices differ; RGB mean |diff| {rgb_mean:.4}",
            grid.len()
        );
        assert!(differ * 1000 <= grid.len());
        assert!(rgb_mean <= 1.0);
    }
}

/// Test 2: the analytic box, on the GPU.
#[test]
fn analytic_box_on_the_gpu() {
    let Some(ctx) = gpu() else { return };
    let mut s = scene(3);
    let (bx, by, bz) = (0.12f32, 0.08f32, 0.045f32);
    let centre = [0.0501, -0.0302, 0.0];
    s.objects = vec![common::box_object([bx, by, bz], centre, 0.0)];
    let renderer = Renderer::new(CpuTracer::new(World::build(&s).unwrap()), &ResolvedBackend::Gpu(ctx)).unwrap();
    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let pose = look_at_pose(dvec3(centre[0], centre[1], 0.0), 0.3, 0.0, 0.7);
    let frame = renderer.render_views(&k, &[pose], 1, 1, 0).unwrap().remove(0);
    let px = 120 * 320 + 160;
    assert!((frame.depth[px] - (0.3 - bz)).abs() < 1e-4, "{}", frame.depth[px]);
    assert_eq!((frame.labels[px], frame.instances[px]), (2, 1));
    assert!((frame.depth[0] - 0.3).abs() < 1e-4);
    let grid = Grid::square(s.map.x_min, s.map.y_min, s.map.size, 513);
    let map = renderer.render_heightmap(&grid, 1, 1).unwrap();
    let (hx, hy) = (f64::from(bx) / 2.0, f64::from(by) / 2.0);
    for r in 0..grid.rows {
        for c in 0..grid.cols {
            let (x, y) = (grid.x(c) - centre[0], grid.y(r) - centre[1]);
            let out = (x.abs() - hx).max(y.abs() - hy);
            if out.abs() <= grid.cell {
                continue;
            }
            let i = (r * grid.cols + c) as usize;
            if out < 0.0 {
                assert!((map.height[i] - bz).abs() < 1e-5 && map.labels[i] == 2 && map.instances[i] == 1);
            } else {
                assert!(map.height[i] == 0.0 && map.labels[i] == 0 && map.instances[i] == 0);
            }
        }
    }
}

/// generate --backend gpu records the backend; mixing needs --force.
#[test]
fn datasets_record_the_gpu_backend() {
    if gpu().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "[render]\nheightmap_resolution = 129\nviews = 2\ncrops = 1\ncrop_size = [64, 48]\ncrop_source = \"rendered\"\n\
         [camera]\nwidth = 80\nheight = 60\n[trajectory]\nframes = 20\n[dataset]\nscenes = { train = 2, val = 0, test = 1 }\n",
    )
    .unwrap();
    let out = tmp.path().join("ds");
    let bin = env!("CARGO_BIN_EXE_viewmap");
    let run = |backend: &str, force: bool| {
        let mut c = Command::new(bin);
        c.args(["generate", "--quiet", "--backend", backend, "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let r = run("gpu", false);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(info["backend"], "gpu");
    let r = run("cpu", false);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("mixing backends"));
    let r = run("cpu", true);
    assert!(r.status.success());
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(info["backend"], "mixed");
}

/// A scene of `scenes/dataset-photoreal.toml`: path traced, with area
/// lights, the gradient environment and sampled finishes.
fn photoreal_scene(seed: u64) -> Scene {
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/dataset-photoreal.toml"));
    let config = viewmap::config::Config::load(path).unwrap();
    let library = viewmap::assets::AssetLibrary::from_config(&config.assets).unwrap();
    viewmap::scene::sample_scene(&config.scene_settings(), &library, seed, SplitSelection::All).unwrap()
}

/// Per-pixel luminance of CPU path-traced means.
fn luminance(v: glam::Vec3) -> f64 {
    f64::from(viewmap::colour::luminance(v))
}

/// The CPU and GPU estimates of the same views with independent sample
/// streams: (z scores per pixel, z of the summed image). The standard
/// error comes from the GPU's per-pixel second moments, which estimate
/// the same distribution as the CPU's under the hypothesis of agreement.
fn path_z_scores(
    cpu: &[Vec<glam::Vec3>],
    gpu: &[Vec<viewmap::render::gpu::RadianceMoments>],
    spp: u32,
) -> (Vec<f64>, f64) {
    let n = f64::from(spp);
    let (mut z, mut diff_sum, mut var_sum) = (Vec::new(), 0.0, 0.0);
    for (c_view, g_view) in cpu.iter().zip(gpu) {
        for (c, g) in c_view.iter().zip(g_view) {
            let mean = luminance(glam::Vec3::from(g.mean));
            let var = (f64::from(g.luminance_sq) - mean * mean).max(0.0);
            // Two independent means of n samples each.
            let var_diff = 2.0 * var / n;
            let diff = mean - luminance(*c);
            diff_sum += diff;
            var_sum += var_diff;
            if var_diff > 0.0 {
                z.push(diff / var_diff.sqrt());
            } else {
                assert!(diff.abs() < 1e-6, "zero variance but {diff}");
            }
        }
    }
    (z, diff_sum / var_sum.sqrt())
}

/// Test 4: the WGSL path integrator against the CPU's, within Monte Carlo
/// error: per-pixel means of independent sample streams, a z test per pixel
/// and on the whole image; a GPU scene with fewer bounces (missing part of
/// the inter-reflected light) must fail the same test.
#[test]
fn gpu_path_integrator_matches_the_cpu_within_monte_carlo_error() {
    let Some(ctx) = gpu() else { return };
    let backend = ResolvedBackend::Gpu(ctx);
    let s = photoreal_scene(11);
    assert!(!s.area_lights.is_empty() && s.environment.is_some());
    let renderer = Renderer::new(CpuTracer::new(World::build(&s).unwrap()), &backend).unwrap();
    let (ctx, gpu_scene) = renderer.gpu().unwrap();
    let cpu = &renderer.tracer;
    let k = Intrinsics::from_fov(48, 36, 60.0, 45.0);
    let poses: Vec<_> = view_poses(&s, 2);
    let spp = 256;
    let (cpu_seed, gpu_seed) = (101u32, 202u32);
    let cpu_means: Vec<Vec<glam::Vec3>> = poses
        .iter()
        .map(|p| cpu.view_radiance(&k, p, spp, cpu_seed, viewmap::render::integrator::LightStrategy::Mis))
        .collect();
    // `view_radiance` on the CPU uses view index 0 for every pose.
    let gpu_moments: Vec<_> = poses
        .iter()
        .map(|p| {
            gpu_scene
                .view_radiance(ctx, &k, &[*p], spp, gpu_seed, 0)
                .unwrap()
                .remove(0)
        })
        .collect();
    let (z, z_image) = path_z_scores(&cpu_means, &gpu_moments, spp);
    let outliers = z.iter().filter(|z| z.abs() > 4.0).count();
    let mean_z2 = z.iter().map(|z| z * z).sum::<f64>() / z.len() as f64;
    eprintln!(
        "GPU vs CPU path radiance: {} pixels, {outliers} with |z| > 4, mean z^2 {mean_z2:.3}, image z {z_image:.2}",
        z.len()
    );
    assert!(z.len() > 3000);
    assert!(
        outliers * 200 <= z.len(),
        "{outliers} of {} pixels beyond 4 sigma",
        z.len()
    );
    assert!(
        z_image.abs() < 4.0,
        "the image means differ by {z_image:.2} standard errors"
    );
    assert!((0.5..2.0).contains(&mean_z2), "mean z^2 {mean_z2}");

    // The same sample streams on both: the estimates agree closely wherever
    // rounding did not send a path another way.
    let same: Vec<_> = poses
        .iter()
        .map(|p| {
            gpu_scene
                .view_radiance(ctx, &k, &[*p], spp, cpu_seed, 0)
                .unwrap()
                .remove(0)
        })
        .collect();
    let (mut close, mut total) = (0usize, 0usize);
    for (c_view, g_view) in cpu_means.iter().zip(&same) {
        for (c, g) in c_view.iter().zip(g_view) {
            total += 1;
            let (c, g) = (luminance(*c), luminance(glam::Vec3::from(g.mean)));
            if (c - g).abs() <= 1e-3 * c.max(0.05) {
                close += 1;
            }
        }
    }
    eprintln!("same streams: {close} of {total} pixels within 0.1 %");
    assert!(close * 10 >= total * 9, "only {close} of {total} pixels agree");

    // Power: two bounces instead of four is darker by more than the noise.
    let mut short = s.clone();
    short.render.max_bounces = 2;
    let short_renderer = Renderer::new(CpuTracer::new(World::build(&short).unwrap()), &backend).unwrap();
    let (_, short_scene) = short_renderer.gpu().unwrap();
    let short_moments: Vec<_> = poses
        .iter()
        .map(|p| {
            short_scene
                .view_radiance(ctx, &k, &[*p], spp, gpu_seed, 0)
                .unwrap()
                .remove(0)
        })
        .collect();
    let (_, z_short) = path_z_scores(&cpu_means, &short_moments, spp);
    eprintln!("two bounces on the GPU: image z {z_short:.2}");
    assert!(z_short < -5.0, "the test cannot tell 2 bounces from 4 (z {z_short:.2})");
}

/// Test 5: path-traced renders through the Renderer on the GPU keep the
/// ground truth of the CPU's (labels, instances, depth from the direct
/// pixel-centre ray) and develop nearly the same sRGB, views and height map.
#[test]
fn gpu_path_traced_renders_keep_the_ground_truth() {
    let Some(ctx) = gpu() else { return };
    let mut s = photoreal_scene(12);
    s.render.heightmap_integrator = viewmap::scene::Integrator::Path;
    let renderer = Renderer::new(CpuTracer::new(World::build(&s).unwrap()), &ResolvedBackend::Gpu(ctx)).unwrap();
    let cpu = &renderer.tracer;
    let k = Intrinsics::from_fov(64, 48, 60.0, 45.0);
    let poses = view_poses(&s, 2);
    let sseed = sample_seed(s.seed);
    let gpu_frames = renderer.render_views(&k, &poses, 16, sseed, 3).unwrap();
    let (mut levels, mut values, mut same_truth, mut pixels) = (0u64, 0u64, 0usize, 0usize);
    for (i, (pose, g)) in poses.iter().zip(&gpu_frames).enumerate() {
        let mut c = cpu.render_view(&k, pose, 16, sseed, 3 + i as u32);
        viewmap::render::sensor::measure(cpu, &mut c, sseed, 3 + i as u32);
        for px in 0..k.pixel_count() {
            pixels += 1;
            let depth_same = c.exact_depth()[px].to_bits() == g.exact_depth()[px].to_bits()
                || (c.exact_depth()[px] - g.exact_depth()[px]).abs() <= 1e-4;
            if depth_same && (c.labels[px], c.instances[px]) == (g.labels[px], g.instances[px]) {
                same_truth += 1;
            }
            for ch in 0..3 {
                levels += u64::from(c.rgb[px][ch].abs_diff(g.rgb[px][ch]));
                values += 1;
            }
        }
    }
    let mean_levels = levels as f64 / values as f64;
    eprintln!(
        "path-traced views: ground truth equal in {same_truth} of {pixels} pixels; RGB mean |diff| {mean_levels:.3} levels"
    );
    assert!(same_truth * 1000 >= pixels * 998);
    assert!(mean_levels <= 1.0, "RGB differs by {mean_levels} levels on average");

    let grid = Grid::square(s.map.x_min, s.map.y_min, s.map.size, 65);
    let g = renderer.render_heightmap(&grid, 8, sseed).unwrap();
    let c = cpu.render_heightmap(&grid, 8, sseed);
    let levels: u64 = c
        .rgb
        .iter()
        .zip(&g.rgb)
        .map(|(a, b)| (0..3).map(|ch| u64::from(a[ch].abs_diff(b[ch]))).sum::<u64>())
        .sum();
    let mean_levels = levels as f64 / (3 * grid.len()) as f64;
    let labels_same = c.labels.iter().zip(&g.labels).filter(|(a, b)| a == b).count();
    eprintln!(
        "path-traced height map: RGB mean |diff| {mean_levels:.3} levels, labels equal at {labels_same} of {}",
        grid.len()
    );
    assert!(mean_levels <= 1.0);
    assert!(labels_same * 1000 >= grid.len() * 998);
}

/// Test 6: an equirectangular environment image (importance sampled through
/// its uploaded tables, rotated) gives the GPU the CPU's radiance on the
/// same sample streams, and the test notices a rotation it was not given.
#[test]
fn gpu_path_integrator_samples_an_environment_image_as_the_cpu_does() {
    let Some(ctx) = gpu() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("room.exr");
    // A dim room with one bright window and a warm floor.
    let (w, h) = (32u32, 16u32);
    let texels: Vec<[f32; 3]> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if (4..7).contains(&y) && (20..25).contains(&x) {
                [6.0, 6.0, 5.5]
            } else if y >= h / 2 {
                [0.3, 0.2, 0.1]
            } else {
                [0.1, 0.12, 0.15 + 0.01 * x as f32]
            }
        })
        .collect();
    viewmap::io::exr::write_rgb(&path, w, h, &texels).unwrap();
    let render = |rotation_rad: f64| {
        let mut s = photoreal_scene(11);
        s.environment = Some(viewmap::scene::Environment::Image {
            path: path.display().to_string(),
            scale: 1.0,
            rotation_rad,
        });
        let renderer = Renderer::new(
            CpuTracer::new(World::build(&s).unwrap()),
            &ResolvedBackend::Gpu(ctx.clone()),
        )
        .unwrap();
        let k = Intrinsics::from_fov(32, 24, 60.0, 45.0);
        let pose = view_poses(&s, 1)[0];
        let (gctx, scene) = renderer.gpu().unwrap();
        let g = scene.view_radiance(gctx, &k, &[pose], 64, 7, 0).unwrap().remove(0);
        let c = renderer
            .tracer
            .view_radiance(&k, &pose, 64, 7, viewmap::render::integrator::LightStrategy::Mis);
        (c, g)
    };
    let (c, g) = render(0.3);
    let close = c
        .iter()
        .zip(&g)
        .filter(|(c, g)| {
            let (c, g) = (luminance(**c), luminance(glam::Vec3::from(g.mean)));
            (c - g).abs() <= 1e-3 * c.max(0.05)
        })
        .count();
    eprintln!(
        "environment image, same streams: {close} of {} pixels within 0.1 %",
        c.len()
    );
    assert!(close * 10 >= c.len() * 9, "only {close} of {} pixels agree", c.len());
    // A GPU that ignored the rotation would not agree.
    let (_, unrotated) = render(0.0);
    let mean = |v: &[glam::Vec3]| v.iter().map(|x| luminance(*x)).sum::<f64>() / v.len() as f64;
    let g_mean: Vec<glam::Vec3> = g.iter().map(|m| glam::Vec3::from(m.mean)).collect();
    let u_mean: Vec<glam::Vec3> = unrotated.iter().map(|m| glam::Vec3::from(m.mean)).collect();
    eprintln!(
        "image means: cpu {:.4}, gpu {:.4}, gpu unrotated {:.4}",
        mean(&c),
        mean(&g_mean),
        mean(&u_mean)
    );
    let far = c
        .iter()
        .zip(&unrotated)
        .filter(|(c, u)| (luminance(**c) - luminance(glam::Vec3::from(u.mean))).abs() > 1e-3 * luminance(**c).max(0.05))
        .count();
    assert!(
        far * 2 > c.len(),
        "an unrotated environment agrees on {} of {} pixels",
        c.len() - far,
        c.len()
    );
}
