//! Trajectory-frame benchmark: `cargo bench --bench trajectory` renders the
//! fused-crop workload of `viewmap generate` (320x240 trajectory frames at
//! 1 spp over scenes of scenes/dataset.toml) and prints the fastest of
//! several passes per frame, which hides the noise of shared machines.
//! Options: `--threads N` (default: all), `--frames N` (default 120),
//! `--scenes N` (default 3), `--passes N` (default 5).

use std::time::Instant;

use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::Config;
use viewmap::dataset::fused::TRAJECTORY_VIEW_BASE;
use viewmap::geometry::Intrinsics;
use viewmap::render::{CpuTracer, World, sample_seed};
use viewmap::scene::{Trajectory, sample_scene};

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let (frames, scenes, passes) = (arg("--frames", 120), arg("--scenes", 3), arg("--passes", 5));
    let threads = arg("--threads", 0);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .unwrap();
    let config = Config::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/dataset.toml"
    )))
    .unwrap();
    let library = AssetLibrary::from_config(&config.assets).unwrap();
    let mut total_best = 0.0;
    for s in 0..scenes {
        let scene = sample_scene(&config.scene_settings(), &library, 1 + s as u64, SplitSelection::All).unwrap();
        let tracer = CpuTracer::new(World::build(&scene).unwrap());
        let k = Intrinsics::from_fov(
            scene.camera.width,
            scene.camera.height,
            scene.camera.hfov_deg,
            scene.camera.vfov_deg,
        );
        let mut trajectory = Trajectory::of_scene(&scene);
        let poses: Vec<_> = (0..frames as u32).map(|f| trajectory.pose(f)).collect();
        let seed = sample_seed(scene.seed);
        let mut best = f64::INFINITY;
        for _ in 0..passes {
            let t = Instant::now();
            for (f, pose) in poses.iter().enumerate() {
                std::hint::black_box(tracer.render_view(&k, pose, 1, seed, TRAJECTORY_VIEW_BASE + f as u32));
            }
            best = best.min(t.elapsed().as_secs_f64() * 1e3 / frames as f64);
        }
        println!("scene {s}: {best:.3} ms per frame (best of {passes})");
        total_best += best;
    }
    println!("mean: {:.3} ms per frame", total_best / scenes as f64);
}
