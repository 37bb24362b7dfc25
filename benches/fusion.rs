//! Fusion benchmark: `cargo bench --bench fusion` (`-- --quick` for fewer
//! frames, `-- --sizes 4097,1025` for other maps or another order).
//! Renders a scene's evaluation trajectory once, then times the fusion
//! engine per 320x240 frame — reconstruction (`integrate_depth`:
//! correspondence, depth and colour) and semantic fusion (`integrate_labels`
//! of the same frame right after it, which reuses the correspondence; with
//! one-hot and with soft labels), and both in one `integrate` call — on a
//! 1025x1025 map and on a 4097x4097 map of the same 1 mm cells (16x the
//! area). The last column counts the pixels whose points land on the map:
//! the larger map also holds the far table top the smaller one crops, so
//! it gets more measurements from the same frames.

use std::time::Instant;

use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::Config;
use viewmap::dataset::fused::one_hot;
use viewmap::fusion::{FrameInput, FusionConfig, HeightMapFusion};
use viewmap::geometry::{Grid, Intrinsics};
use viewmap::render::{CpuTracer, World, sample_seed};
use viewmap::scene::{Trajectory, sample_scene};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let frames = if quick { 60 } else { 300 };
    let args: Vec<String> = std::env::args().collect();
    let sizes: Vec<u32> = match args.iter().position(|a| a == "--sizes") {
        Some(i) => args
            .get(i + 1)
            .expect("--sizes takes a list such as 1025,4097")
            .split(',')
            .map(|s| {
                s.trim()
                    .parse()
                    .expect("--sizes: vertex counts per side, e.g. 1025,4097")
            })
            .collect(),
        None => vec![1025, 4097],
    };
    let mut config = Config::default();
    config.scene.objects = [8, 8];
    let library = AssetLibrary::from_config(&config.assets).unwrap();
    let scene = sample_scene(&config.scene_settings(), &library, 1, SplitSelection::Test).unwrap();
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let mut trajectory = Trajectory::of_scene(&scene);
    let seed = sample_seed(scene.seed);
    let rendered: Vec<_> = (0..frames)
        .map(|f| {
            let pose = trajectory.pose(f);
            let frame = tracer.render_view(&k, &pose, 1, seed, f);
            let probs = one_hot(&frame.labels);
            // A network's softmax is never one-hot: 0.85 on the true class.
            let soft: Vec<f32> = probs.iter().map(|&p| 0.05 + 0.8 * p).collect();
            (pose, frame, probs, soft)
        })
        .collect();
    println!(
        "viewmap fusion benchmark ({} threads, {frames} frames of 320x240)",
        rayon::current_num_threads()
    );
    println!(
        "| map | reconstruction ms/frame (median) | semantic fusion, one-hot labels | semantic fusion, soft labels | both in one call (soft) | memory of the map state | pixels on the map per frame |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    for resolution in sizes {
        let size = 0.001 * f64::from(resolution - 1);
        let c = scene.map.center();
        let grid = Grid::square(c.x - 0.5 * size, c.y - 0.5 * size, size, resolution);
        let mut fusion = HeightMapFusion::new(grid, FusionConfig::default());
        let mut soft_fusion = HeightMapFusion::new(grid, FusionConfig::default());
        let mut one_call = HeightMapFusion::new(grid, FusionConfig::default());
        let (mut rec, mut sem, mut sem_soft, mut both) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut measured = 0;
        let inputs: Vec<FrameInput> = rendered
            .iter()
            .map(|(pose, frame, _, _)| FrameInput {
                intrinsics: &k,
                pose,
                depth: &frame.depth,
                rgb: Some(&frame.rgb),
            })
            .collect();
        // Each engine fuses the whole sequence before the next starts, as
        // `viewmap fuse` does, so no engine finds its map evicted from the
        // caches by another's.
        for (input, (_, _, probs, _)) in inputs.iter().zip(&rendered) {
            let t = Instant::now();
            let stats = fusion.integrate_depth(input).unwrap();
            rec.push(t.elapsed().as_secs_f64() * 1e3);
            measured += stats.measurements;
            let t = Instant::now();
            fusion.integrate_labels(input, probs).unwrap();
            sem.push(t.elapsed().as_secs_f64() * 1e3);
        }
        for (input, (_, _, _, soft)) in inputs.iter().zip(&rendered) {
            soft_fusion.integrate_depth(input).unwrap();
            let t = Instant::now();
            soft_fusion.integrate_labels(input, soft).unwrap();
            sem_soft.push(t.elapsed().as_secs_f64() * 1e3);
        }
        for (input, (_, _, _, soft)) in inputs.iter().zip(&rendered) {
            let t = Instant::now();
            one_call.integrate(input, Some(soft)).unwrap();
            both.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let bits = |f: &HeightMapFusion| f.heights().iter().map(|h| h.to_bits()).collect::<Vec<_>>();
        assert!(one_call.labels() == soft_fusion.labels() && bits(&one_call) == bits(&soft_fusion));
        // Geometry and label state per vertex.
        let bytes = grid.len()
            * (std::mem::size_of::<viewmap::fusion::VertexState>()
                + std::mem::size_of::<viewmap::fusion::semantic::LabelState>());
        println!(
            "| {resolution}x{resolution} ({size:.3} m) | {:.2} | {:.2} | {:.2} | {:.2} | {:.0} MB | {} |",
            median(rec),
            median(sem),
            median(sem_soft),
            median(both),
            bytes as f64 / 1e6,
            measured / frames as usize
        );
    }
}
