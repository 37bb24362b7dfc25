//! Fusion engine, against independent ground truth: the rendered height map
//! and label map of the same scene, and analytic flat tables.

use std::path::Path;

use viewmap::assets::SplitSelection;
use viewmap::dataset::fused::{FuseOptions, LabelSource, fuse_scene, one_hot, summarize};
use viewmap::fusion::noise::NoiseConfig;
use viewmap::fusion::{FrameInput, FusionConfig, FusionError, HeightMapFusion};
use viewmap::geometry::{Grid, Intrinsics, Pose};
use viewmap::metrics::height_errors;
use viewmap::render::{CpuTracer, ResolvedBackend, World};
use viewmap::scene::{Scene, view_poses};

mod common;
use common::{assert_same_files, bin};

fn scene(seed: u64) -> Scene {
    common::sample_default_scene(seed, SplitSelection::Test)
}

fn assert_same_files_skip_timings(a: &Path, b: &Path) {
    assert_same_files(a, b, &["timings.json"]);
}

fn options(frames: u32, labels: LabelSource) -> FuseOptions {
    FuseOptions {
        frames,
        labels,
        noise: NoiseConfig::default(),
        fusion: FusionConfig::default(),
        spp: 1,
        stop_at_observed: None,
    }
}

/// Test 1: a flat table seen from random poses.
#[test]
fn flat_table_fuses_to_zero() {
    let mut s = scene(2);
    s.objects.clear();
    let tracer = CpuTracer::new(World::build(&s).unwrap());
    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let grid = Grid::square(s.map.x_min, s.map.y_min, s.map.size, 1025);
    let mut fusion = HeightMapFusion::new(grid, FusionConfig::default());
    for (i, pose) in view_poses(&s, 40).iter().enumerate() {
        let frame = tracer.render_view(&k, pose, 1, 1, i as u32);
        let input = FrameInput {
            intrinsics: &k,
            pose,
            depth: &frame.depth,
            rgb: Some(&frame.rgb),
        };
        fusion.integrate(&input, Some(&one_hot(&frame.labels))).unwrap();
    }
    let heights = fusion.heights();
    let observed = heights.iter().filter(|h| h.is_finite()).count();
    assert!(observed > 300_000, "{observed} observed");
    let worst = heights
        .iter()
        .filter(|h| h.is_finite())
        .fold(0.0f32, |m, h| m.max(h.abs()));
    assert!(worst <= 0.001, "worst height {worst}");
    assert!(fusion.labels().iter().all(|&l| l == 0 || l == 255));
}

/// Tests 2 and 3: geometry and labels of a random scene from ground-truth
/// depth, poses and one-hot labels (300 frames).
#[test]
fn random_scene_geometry_edges_and_labels() {
    let s = scene(3);
    let fused = fuse_scene(&s, &options(300, LabelSource::Gt), &ResolvedBackend::Cpu).unwrap();
    let summary = summarize(&fused.fusion, &fused.ground_truth, 300);
    eprintln!("interior IoU per class {:?}", summary.iou_interior);
    eprintln!(
        "observed {:.4}, height median {:.3} mm, RMSE {:.3} mm; mIoU observed {:.4}, interior {:.4}, all {:.4}",
        summary.observed_fraction,
        summary.height.median_abs_m * 1e3,
        summary.height.rmse_m * 1e3,
        summary.miou_observed,
        summary.miou_interior,
        summary.miou_all
    );
    assert!(summary.observed_fraction > 0.8);
    // The running count of observed vertices equals a recount.
    let recount = fused.fusion.states().iter().filter(|v| v.observed()).count();
    assert_eq!(fused.fusion.observed_count(), recount);
    assert!(
        summary.height.median_abs_m <= 0.001,
        "median {}",
        summary.height.median_abs_m
    );
    assert!(summary.height.rmse_m <= 0.005, "RMSE {}", summary.height.rmse_m);
    assert!(summary.miou_interior >= 0.98, "interior mIoU {}", summary.miou_interior);

    // Edges: where the fused object mask (height > 2 mm) disagrees with the
    // ground truth's, the vertex must be within 2 cells of a ground-truth edge.
    let gt = &fused.ground_truth;
    let heights = fused.fusion.heights();
    let (rows, cols) = (gt.grid.rows as i64, gt.grid.cols as i64);
    let mask = |h: f32| h > 0.002;
    let near_gt_edge = |r: i64, c: i64| -> bool {
        let m = mask(gt.height[(r * cols + c) as usize]);
        for dr in -2..=2 {
            for dc in -2..=2 {
                let (rr, cc) = (r + dr, c + dc);
                if rr >= 0 && cc >= 0 && rr < rows && cc < cols && mask(gt.height[(rr * cols + cc) as usize]) != m {
                    return true;
                }
            }
        }
        false
    };
    let (mut wrong, mut far) = (0usize, 0usize);
    for r in 0..rows {
        for c in 0..cols {
            let i = (r * cols + c) as usize;
            if !heights[i].is_finite() || mask(heights[i]) == mask(gt.height[i]) {
                continue;
            }
            wrong += 1;
            if !near_gt_edge(r, c) {
                far += 1;
            }
        }
    }
    let observed = heights.iter().filter(|h| h.is_finite()).count();
    eprintln!(
        "object-mask disagreements {wrong}, of which {far} farther than 2 cells from a true edge ({observed} observed)"
    );
    // What remains are overhangs a height map cannot hold (wing tips and
    // fuselage flanks seen mostly from below their top): at most 0.1 %.
    assert!(far * 1000 <= observed, "{far} edge vertices more than 2 cells off");
}

/// Test 5: depth noise averages out; invalid depth and poses are handled.
#[test]
fn depth_noise_averages_out_and_bad_input_is_handled() {
    let s = scene(4);
    let mut opts = options(50, LabelSource::None);
    opts.noise.depth_sigma_m = 0.01;
    opts.noise.seed = 9;
    opts.fusion.depth_noise_m = 0.01;
    let early = fuse_scene(&s, &opts, &ResolvedBackend::Cpu).unwrap();
    opts.frames = 300;
    let late = fuse_scene(&s, &opts, &ResolvedBackend::Cpu).unwrap();
    let seen_early: Vec<bool> = early.fusion.heights().iter().map(|h| h.is_finite()).collect();
    let e50 = height_errors(&early.fusion.heights(), &early.ground_truth.height, Some(&seen_early));
    let e300 = height_errors(&late.fusion.heights(), &late.ground_truth.height, Some(&seen_early));
    eprintln!(
        "1 cm depth noise: RMSE {:.2} mm at frame 50, {:.2} mm at frame 300",
        e50.rmse_m * 1e3,
        e300.rmse_m * 1e3
    );
    assert!(e300.rmse_m < e50.rmse_m);
    assert!(e50.count > 100_000);

    // NaN, inf, zero and negative depth are ignored.
    let k = Intrinsics::from_fov(32, 24, 60.0, 45.0);
    let grid = Grid::square(-0.5, -0.5, 1.0, 201);
    let pose = viewmap::scene::look_at_pose(glam::dvec3(0.0, 0.0, 0.0), 0.3, 0.0, 0.0);
    let mut fusion = HeightMapFusion::new(grid, FusionConfig::default());
    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.3];
    let depth: Vec<f32> = (0..k.pixel_count()).map(|i| bad[i % bad.len()]).collect();
    let input = FrameInput {
        intrinsics: &k,
        pose: &pose,
        depth: &depth,
        rgb: None,
    };
    let stats = fusion.integrate_depth(&input).unwrap();
    assert_eq!(stats.measurements, 0);
    assert_eq!(fusion.observed_count(), 0);
    // One valid pixel among them is used.
    let mut one_valid = depth.clone();
    one_valid[12 * 32 + 16] = 0.3;
    let input = FrameInput {
        depth: &one_valid,
        ..input
    };
    assert_eq!(fusion.integrate_depth(&input).unwrap().measurements, 1);
    assert!(fusion.observed_count() >= 1);
    // A pose whose rotation is not orthonormal is rejected.
    let mut skew = pose;
    skew.rotation.x_axis *= 1.05;
    let input = FrameInput { pose: &skew, ..input };
    let err = fusion.integrate_depth(&input).unwrap_err();
    assert!(matches!(err, FusionError::Pose(_)), "{err}");
    assert!(err.to_string().contains("orthonormal"), "{err}");
    // Wrong image sizes are errors, not panics.
    let short = vec![0.3f32; 10];
    let input = FrameInput {
        depth: &short,
        pose: &pose,
        ..input
    };
    assert!(matches!(fusion.integrate_depth(&input), Err(FusionError::Size { .. })));
}

/// Hybrid entry point: per-vertex probabilities move the posterior exactly
/// like one more measurement at d = 0.
#[test]
fn vertex_probabilities_are_a_bayesian_measurement() {
    let grid = Grid::square(0.0, 0.0, 0.01, 3);
    let mut fusion = HeightMapFusion::new(grid, FusionConfig::default());
    let n = grid.len();
    let mut probs = vec![0.0f32; 4 * n];
    for v in 0..n {
        let m = [0.1f32, 0.2, 0.3, 0.4];
        for c in 0..4 {
            probs[c * n + v] = m[c];
        }
    }
    probs[0] = f32::NAN; // vertex 0 skipped
    assert_eq!(fusion.integrate_vertex_probabilities(&probs).unwrap(), n - 1);
    assert_eq!(fusion.integrate_vertex_probabilities(&probs).unwrap(), n - 1);
    // Uniform prior x m x m, normalised.
    let z: f64 = [0.1f64, 0.2, 0.3, 0.4].iter().map(|m| m * m).sum();
    let lp = fusion.log_posterior(4);
    for (c, m) in [0.1f64, 0.2, 0.3, 0.4].iter().enumerate() {
        assert!((f64::from(lp[c].exp()) - m * m / z).abs() < 1e-6);
    }
    assert!((f64::from(fusion.log_posterior(0)[0].exp()) - 0.25).abs() < 1e-6);
    assert!(fusion.integrate_vertex_probabilities(&probs[1..]).is_err());
}

/// Fused maps are byte-identical with 1 and 2 threads; `fuse --input`
/// fuses a render folder, with label PNGs or with probs.npy files alike.
#[test]
fn fuse_command_is_deterministic_and_reads_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let run = |threads: &str, args: &[&str]| {
        let out = bin()
            .env("RAYON_NUM_THREADS", threads)
            .arg("fuse")
            .args(args)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let (a, b) = (t.join("a"), t.join("b"));
    let args = |out: &Path| -> Vec<String> {
        [
            "--seed",
            "5",
            "--split",
            "test",
            "--frames",
            "40",
            "--depth-noise",
            "0.002",
            "--pose-noise-t",
            "0.001",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.to_str().unwrap().to_string()])
        .collect()
    };
    let a_args = args(&a);
    let b_args = args(&b);
    run("1", &a_args.iter().map(String::as_str).collect::<Vec<_>>());
    run("2", &b_args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_same_files_skip_timings(&a, &b);
    for f in [
        "heightmap/height.exr",
        "heightmap/probs.npy",
        "heightmap/labels.png",
        "mesh.ply",
        "summary.json",
    ] {
        assert!(a.join(f).exists(), "{f}");
    }
    let (shape, probs) = viewmap::io::npy::read_f32(&a.join("heightmap/probs.npy")).unwrap();
    assert_eq!(shape, vec![4, 1025, 1025]);
    let (_, labels) = viewmap::dataset::scene_folder::read_heightmap(&a.join("heightmap")).unwrap();
    let n = 1025 * 1025;
    for v in (0..n).step_by(997) {
        let p: Vec<f32> = (0..4).map(|c| probs[c * n + v]).collect();
        if labels.labels[v] == 255 {
            assert!(p.iter().all(|x| x.is_nan()));
        } else {
            assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    // A render folder, fused from its label PNGs and from probs.npy files.
    let render = t.join("render");
    let st = bin()
        .args(["render", "--seed", "8", "--views", "6", "--no-previews", "--out"])
        .arg(&render)
        .output()
        .unwrap();
    assert!(st.status.success());
    let probs_dir = t.join("probs");
    std::fs::create_dir_all(probs_dir.join("views")).unwrap();
    for i in 0..6 {
        let (_, _, l) = viewmap::io::png::read_gray8(&render.join(format!("views/{i:06}_labels.png"))).unwrap();
        viewmap::io::npy::write_f32(
            &probs_dir.join(format!("views/{i:06}_probs.npy")),
            &[4, 240, 320],
            &one_hot(&l),
        )
        .unwrap();
    }
    let (f1, f2) = (t.join("f1"), t.join("f2"));
    let stdout = run(
        "2",
        &["--input", render.to_str().unwrap(), "--out", f1.to_str().unwrap()],
    );
    assert!(stdout.contains("fused 6 frames"), "{stdout}");
    run(
        "2",
        &[
            "--input",
            render.to_str().unwrap(),
            "--probs",
            probs_dir.to_str().unwrap(),
            "--out",
            f2.to_str().unwrap(),
        ],
    );
    assert_same_files_skip_timings(&f1, &f2);
    // Without a height map in the folder, --map gives the grid.
    std::fs::remove_dir_all(render.join("heightmap")).unwrap();
    let f3 = t.join("f3");
    let out = bin()
        .args(["fuse", "--input"])
        .arg(&render)
        .arg("--out")
        .arg(&f3)
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--map"));
    run(
        "2",
        &[
            "--input",
            render.to_str().unwrap(),
            "--map=-0.512,-0.512,1.024,513",
            "--out",
            f3.to_str().unwrap(),
        ],
    );
    let (meta, _) = viewmap::dataset::scene_folder::read_heightmap(&f3.join("heightmap")).unwrap();
    assert_eq!((meta.rows, meta.source.as_str()), (513, "fused"));
}

/// `integrate_depth` then `integrate_labels` of a frame (which reuses the
/// first call's correspondence) equals one `integrate` call, bit for bit;
/// and reuse never goes stale: buffers refilled in place with another
/// frame, or the same depth under another pose, are measured afresh (their
/// measurement counts are those of a fresh engine, not the cached ones).
#[test]
fn separate_calls_equal_one_call_and_reuse_is_exact() {
    let s = scene(4);
    let tracer = CpuTracer::new(World::build(&s).unwrap());
    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let grid = Grid::square(s.map.x_min, s.map.y_min, s.map.size, 513);
    let new = || HeightMapFusion::new(grid, FusionConfig::default());
    let (mut split, mut joint) = (new(), new());
    let poses = view_poses(&s, 12);
    let frames: Vec<_> = poses
        .iter()
        .enumerate()
        .map(|(i, pose)| tracer.render_view(&k, pose, 1, 1, i as u32))
        .collect();
    // One set of buffers, refilled every frame, as a capture loop would.
    let (mut depth, mut rgb) = (Vec::new(), Vec::new());
    for (pose, frame) in poses.iter().zip(&frames) {
        depth.clone_from(&frame.depth);
        rgb.clone_from(&frame.rgb);
        let probs = one_hot(&frame.labels);
        let input = FrameInput {
            intrinsics: &k,
            pose,
            depth: &depth,
            rgb: Some(&rgb),
        };
        split.integrate_depth(&input).unwrap();
        split.integrate_labels(&input, &probs).unwrap();
        joint.integrate(&input, Some(&probs)).unwrap();
    }
    let bits = |f: &HeightMapFusion| f.heights().iter().map(|h| h.to_bits()).collect::<Vec<_>>();
    let posterior = |f: &HeightMapFusion| {
        (0..grid.len())
            .flat_map(|v| f.log_posterior(v).map(f32::to_bits))
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&split), bits(&joint));
    assert_eq!(posterior(&split), posterior(&joint));
    assert!(posterior(&split) != posterior(&new()), "labels were fused");

    fn depth_only<'a>(k: &'a Intrinsics, pose: &'a Pose, depth: &'a [f32]) -> FrameInput<'a> {
        FrameInput {
            intrinsics: k,
            pose,
            depth,
            rgb: None,
        }
    }

    // What a fresh engine measures: (measurements, wall pixels).
    let count = |pose, depth: &[f32]| {
        let stats = new().integrate_depth(&depth_only(&k, pose, depth)).unwrap();
        (stats.measurements, stats.walls)
    };
    let counts = |stats: viewmap::fusion::FrameStats| (stats.measurements, stats.walls);
    let probs = one_hot(&frames[1].labels);
    // Refilled in place with frame 1.
    let mut engine = new();
    depth.clone_from(&frames[0].depth);
    let first = counts(engine.integrate_depth(&depth_only(&k, &poses[0], &depth)).unwrap());
    depth.clone_from(&frames[1].depth);
    let second = counts(
        engine
            .integrate_labels(&depth_only(&k, &poses[1], &depth), &probs)
            .unwrap(),
    );
    assert_ne!(first, second);
    assert_eq!(second, count(&poses[1], &frames[1].depth));
    // Same depth, another pose.
    let mut engine = new();
    engine
        .integrate_depth(&depth_only(&k, &poses[0], &frames[0].depth))
        .unwrap();
    let moved = counts(
        engine
            .integrate_labels(&depth_only(&k, &poses[1], &frames[0].depth), &probs)
            .unwrap(),
    );
    assert_eq!(moved, count(&poses[1], &frames[0].depth));
    assert_ne!(moved, first);
}

/// A label layer over a map's geometry gives the bits of a separate map
/// fused with the layer's alpha (the benchmark's alpha study relies on it),
/// and refuses a map of another size.
#[test]
fn label_layers_equal_separate_maps_with_their_alpha() {
    let s = scene(6);
    let tracer = CpuTracer::new(World::build(&s).unwrap());
    let k = Intrinsics::from_fov(160, 120, 60.0, 45.0);
    let grid = Grid::square(s.map.x_min, s.map.y_min, s.map.size, 257);
    let config = |alpha| FusionConfig {
        alpha,
        ..FusionConfig::default()
    };
    let alphas = [0.0, 100.0, 3000.0];
    let mut main = HeightMapFusion::new(grid, config(1.0));
    let mut layers: Vec<_> = alphas.iter().map(|&a| main.label_layer(a)).collect();
    let mut separate: Vec<_> = alphas.iter().map(|&a| HeightMapFusion::new(grid, config(a))).collect();
    for (i, pose) in view_poses(&s, 8).iter().enumerate() {
        let frame = tracer.render_view(&k, pose, 1, 1, i as u32);
        // Soft labels, so that the decay matters; every third frame is
        // geometry only, as between the benchmark's keyframes.
        let probs: Vec<f32> = one_hot(&frame.labels).iter().map(|p| 0.1 + 0.6 * p).collect();
        let probs = (i % 3 != 2).then_some(&probs[..]);
        let input = FrameInput {
            intrinsics: &k,
            pose,
            depth: &frame.depth,
            rgb: Some(&frame.rgb),
        };
        main.integrate_depth(&input).unwrap();
        if let Some(p) = probs {
            main.integrate_labels(&input, p).unwrap();
            main.integrate_layer_labels(&mut layers, &input, p).unwrap();
        }
        for map in &mut separate {
            map.integrate(&input, probs).unwrap();
        }
    }
    let bits = |lp: &[f32; 4]| lp.map(f32::to_bits);
    for (layer, map) in layers.iter().zip(&separate) {
        assert_eq!(
            map.heights().iter().map(|h| h.to_bits()).collect::<Vec<_>>(),
            main.heights().iter().map(|h| h.to_bits()).collect::<Vec<_>>()
        );
        for v in 0..grid.len() {
            assert_eq!(
                bits(layer.log_posterior(v)),
                bits(map.log_posterior(v)),
                "alpha {} vertex {v}",
                layer.alpha
            );
        }
        assert_eq!(main.layer_labels(layer), map.labels());
    }
    // The alphas give different posteriors (the comparison above can fail).
    let differ = (0..grid.len())
        .filter(|&v| bits(layers[0].log_posterior(v)) != bits(layers[2].log_posterior(v)))
        .count();
    assert!(differ > 1000, "{differ} vertices differ between alpha 0 and 3000");

    let other = HeightMapFusion::new(Grid::square(s.map.x_min, s.map.y_min, s.map.size, 129), config(1.0));
    let mut foreign = [main.label_layer(1.0), other.label_layer(1.0)];
    let frame = tracer.render_view(&k, &view_poses(&s, 1)[0], 1, 1, 0);
    let input = FrameInput {
        intrinsics: &k,
        pose: &view_poses(&s, 1)[0],
        depth: &frame.depth,
        rgb: None,
    };
    let err = main
        .integrate_layer_labels(&mut foreign[..], &input, &one_hot(&frame.labels))
        .unwrap_err();
    assert!(
        matches!(
            err,
            FusionError::Size {
                what: "label layer",
                ..
            }
        ),
        "{err}"
    );
}

/// A TUM file read as plain text: (timestamp, translation) per line.
fn tum_translations(path: &Path) -> Vec<(f64, [f64; 3])> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), 8, "{l}");
            (v[0], [v[1], v[2], v[3]])
        })
        .collect()
}

/// `fuse` says what it fused: fuse.json holds the frame range, the noise
/// levels and seed, and the TUM files hold the true trajectory poses and
/// the perturbed ones the system used, one per fused frame.
#[test]
fn fuse_records_its_frames_noise_and_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("fused");
    let o = bin()
        .args([
            "fuse",
            "--seed",
            "4",
            "--split",
            "test",
            "--frames",
            "12",
            "--pose-noise-t",
            "0.003",
            "--pose-noise-r-deg",
            "0.2",
            "--noise-seed",
            "9",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let record: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("fuse.json")).unwrap()).unwrap();
    assert_eq!(record["source"], "trajectory");
    assert_eq!(record["scene_seed"], 4);
    assert_eq!(record["frames"], serde_json::json!([0, 12]));
    assert_eq!(record["noise"]["pose_sigma_t_m"], 0.003);
    assert_eq!(record["noise"]["seed"], 9);
    let scene = scene(4);
    let mut trajectory = viewmap::scene::Trajectory::of_scene(&scene);
    let noise = NoiseConfig {
        depth_sigma_m: 0.0,
        pose_sigma_t_m: 0.003,
        pose_sigma_r_deg: 0.2,
        seed: 9,
    };
    let truth = tum_translations(&out.join("poses_true.tum"));
    let used = tum_translations(&out.join("poses_used.tum"));
    assert_eq!((truth.len(), used.len()), (12, 12));
    for (f, ((t_true, p_true), (t_used, p_used))) in truth.iter().zip(&used).enumerate() {
        let expect = trajectory.pose(f as u32);
        let perturbed = noise.perturb_pose(f as u32, &expect);
        assert!((t_true - f as f64 / scene.camera.fps).abs() < 1e-6 && (t_used - t_true).abs() < 1e-9);
        for k in 0..3 {
            assert!((p_true[k] - expect.translation[k]).abs() < 1e-8, "frame {f}");
            assert!((p_used[k] - perturbed.translation[k]).abs() < 1e-8, "frame {f}");
        }
        assert!(
            glam::DVec3::from(*p_used).distance(glam::DVec3::from(*p_true)) > 0.0,
            "pose noise reached frame {f}"
        );
    }
}

/// Numbers that make no sense are refused before anything runs, naming the
/// flag: NaN or negative noise, zero frames or samples per pixel.
#[test]
fn nonsense_numeric_flags_are_refused_naming_the_flag() {
    let tmp = tempfile::tempdir().unwrap();
    for (flag, value) in [
        ("--pose-noise-t", "nan"),
        ("--depth-noise", "-0.01"),
        ("--pose-noise-r-deg", "inf"),
        ("--alpha", "NaN"),
        ("--frames", "0"),
        ("--spp", "0"),
    ] {
        let out = tmp.path().join("never");
        let o = bin()
            .args(["fuse", "--seed", "1", flag, value, "--out"])
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{flag} {value} was accepted");
        assert!(err.contains(flag), "{flag} {value}: {err}");
        assert!(!out.exists(), "{flag} {value} wrote output");
    }
    for args in [
        &["render", "--spp", "0", "--out"][..],
        &["label", "--batch", "0", "--input", "x", "--out"][..],
    ] {
        let o = bin().args(args).arg(tmp.path().join("never")).output().unwrap();
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(String::from_utf8_lossy(&o.stderr).contains("at least 1"), "{args:?}");
    }
}
