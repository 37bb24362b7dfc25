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
