//! Fused height maps of scenes: render a scene's evaluation trajectory (or
//! read a folder of views), fuse it with the fusion engine, compare with
//! the rendered ground truth, and write the fused map in the height-map
//! layout (so `viewmap label` reads it) plus a mesh, error maps, a
//! summary and (apart, since they vary from run to run) timings.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::scene_folder::{self, CamerasFile, HeightMapMeta};
use crate::classes::NUM_CLASSES;
use crate::error::{Error, Result};
use crate::fusion::noise::NoiseConfig;
use crate::fusion::{FrameInput, FusionConfig, HeightMapFusion};
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::io::ply::PlyVertex;
use crate::io::{IoError, StagedDir, json, npy, ply, png, preview, tum, write_atomic};
use crate::metrics::{Confusion, HeightErrors, away_from_label_boundaries, height_errors};
use crate::render::sensor_preset::sensor_aware_fusion;
use crate::render::{CpuTracer, Frame, HeightMapImage, Renderer, ResolvedBackend, World, sample_seed};
use crate::scene::{Scene, Trajectory};

/// Where per-pixel labels come from when fusing a rendered trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum LabelSource {
    /// One-hot ground-truth labels of the rendered frames.
    Gt,
    /// Geometry only.
    None,
}

/// How to fuse a scene's trajectory.
#[derive(Clone, Debug)]
pub struct FuseOptions {
    /// Frames of the trajectory to fuse.
    pub frames: u32,
    /// The per-pixel labels fused with the geometry.
    pub labels: LabelSource,
    /// Depth and pose noise of the frames the system sees.
    pub noise: NoiseConfig,
    /// Fusion parameters.
    pub fusion: FusionConfig,
    /// RGB samples per pixel of the rendered frames.
    pub spp: u32,
    /// Stop once this fraction of the vertices is observed (checked every frame).
    pub stop_at_observed: Option<f64>,
}

/// Per-frame timings of the fusion engine (milliseconds).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FusionTimings {
    /// Rendering, per frame.
    pub render_ms: Vec<f64>,
    /// Depth fusion, per frame.
    pub reconstruction_ms: Vec<f64>,
    /// Label fusion, per frame.
    pub semantic_ms: Vec<f64>,
}

/// What a fused map was built from, written beside it (fuse.json and the
/// poses as TUM trajectories) so that a run can be audited and repeated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FuseRecord {
    /// Version of fuse.json.
    pub format_version: u32,
    /// "trajectory" (a scene's evaluation trajectory, rendered) or
    /// "folder" (the views of a folder, with their poses).
    pub source: String,
    /// The scene's seed (trajectory source).
    pub scene_seed: Option<u64>,
    /// Frames fused: indices `frames[0]..frames[1]` (end exclusive).
    pub frames: [u32; 2],
    /// Frame rate of the TUM timestamps (index / fps).
    pub fps: f64,
    /// Labels fused (trajectory source): "gt" or "none".
    pub labels: Option<LabelSource>,
    /// RGB samples per pixel of the rendered frames (trajectory source).
    pub spp: Option<u32>,
    /// Depth and pose noise of the frames the system saw, with its seed.
    pub noise: NoiseConfig,
    /// The fusion parameters.
    pub fusion: FusionConfig,
    /// The poses the system fused with, as a TUM file beside this one.
    pub poses_used: String,
    /// The true poses (trajectory source; the same as `poses_used` without
    /// pose noise), as a TUM file.
    pub poses_true: Option<String>,
}

/// Version of fuse.json.
pub const FUSE_RECORD_VERSION: u32 = 1;

/// The poses a fusion used (and, for a rendered trajectory, the true ones).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FusedPoses {
    /// What the system fused with (perturbed where there is pose noise).
    pub used: Vec<Pose>,
    /// The trajectory's true poses (None for a folder: its poses are given).
    pub truth: Option<Vec<Pose>>,
}

/// A fused scene with its ground truth.
pub struct FusedScene {
    /// The fused map.
    pub fusion: HeightMapFusion,
    /// The rendered height map of the same grid (ground truth).
    pub ground_truth: HeightMapImage,
    /// Frames fused.
    pub frames_used: u32,
    /// Per-frame timings.
    pub timings: FusionTimings,
    /// The poses fused.
    pub poses: FusedPoses,
    /// What it was built from.
    pub record: FuseRecord,
}

/// Sample-hash view index of trajectory frame 0 (after the random views').
pub const TRAJECTORY_VIEW_BASE: u32 = 1_000_000;

/// One-hot (C, H, W) probabilities of a label image (255: NaN).
pub fn one_hot(labels: &[u8]) -> Vec<f32> {
    let n = labels.len();
    let mut out = vec![0.0f32; n * NUM_CLASSES];
    for (i, &l) in labels.iter().enumerate() {
        if (l as usize) < NUM_CLASSES {
            out[l as usize * n + i] = 1.0;
        } else {
            for c in 0..NUM_CLASSES {
                out[c * n + i] = f32::NAN;
            }
        }
    }
    out
}

/// Renders `frames` frames of the scene's trajectory and fuses them.
pub fn fuse_scene(scene: &Scene, options: &FuseOptions, backend: &ResolvedBackend) -> Result<FusedScene> {
    scene.validate("scene")?;
    let renderer = Renderer::new(CpuTracer::new(World::build(scene)?), backend)?;
    let grid = Grid::square(
        scene.map.x_min,
        scene.map.y_min,
        scene.map.size,
        scene.render.heightmap_resolution,
    );
    let ground_truth = renderer.render_heightmap(&grid, scene.render.heightmap_spp, sample_seed(scene.seed))?;
    let run = fuse_trajectory(&renderer, scene, grid, options)?;
    let record = FuseRecord {
        format_version: FUSE_RECORD_VERSION,
        source: "trajectory".into(),
        scene_seed: Some(scene.seed),
        frames: [0, run.frames_used],
        fps: scene.camera.fps,
        labels: Some(options.labels),
        spp: Some(options.spp),
        noise: options.noise,
        fusion: run.fusion.config.clone(),
        poses_used: POSES_USED_FILE.into(),
        poses_true: Some(POSES_TRUE_FILE.into()),
    };
    Ok(FusedScene {
        fusion: run.fusion,
        ground_truth,
        frames_used: run.frames_used,
        timings: run.timings,
        poses: run.poses,
        record,
    })
}

/// The poses' TUM files beside a fused map.
pub const POSES_USED_FILE: &str = "poses_used.tum";
/// The true poses' TUM file.
pub const POSES_TRUE_FILE: &str = "poses_true.tum";

/// What [`fuse_trajectory`] made.
pub struct TrajectoryFusion {
    /// The fused map.
    pub fusion: HeightMapFusion,
    /// Frames fused.
    pub frames_used: u32,
    /// Per-frame timings.
    pub timings: FusionTimings,
    /// The poses fused with, and the true ones.
    pub poses: FusedPoses,
}

/// Follows the scene's evaluation trajectory, rendering frames (in batches
/// on the GPU) and fusing them one by one; returns the fusion, the frames
/// and poses used (the stop criterion is checked after every frame, so the
/// result does not depend on the batch size).
pub fn fuse_trajectory(
    renderer: &Renderer,
    scene: &Scene,
    grid: Grid,
    options: &FuseOptions,
) -> Result<TrajectoryFusion> {
    let seed = sample_seed(scene.seed);
    let k = Intrinsics::from_fov(
        scene.camera.width,
        scene.camera.height,
        scene.camera.hfov_deg,
        scene.camera.vfov_deg,
    );
    // The scene's own depth sensor measures the frames, so its published
    // sigma(z) is the one `[fusion] sensor_aware` asks for.
    if options.fusion.sensor_aware && !scene.render.depth_sensor.is_preset() {
        return Err(Error::Usage(format!(
            "fusion.sensor_aware needs a device preset as the scene's render.depth_sensor; scene {} has \"{}\"",
            scene.seed,
            scene.render.depth_sensor.name()
        )));
    }
    let config = sensor_aware_fusion(&options.fusion, scene.render.depth_sensor);
    let mut fusion = HeightMapFusion::new(grid, config);
    let mut trajectory = Trajectory::of_scene(scene);
    let mut timings = FusionTimings::default();
    let mut frames_used = 0;
    let (mut poses_used, mut poses_true) = (Vec::new(), Vec::new());
    let batch = renderer.batch_size() as u32;
    'frames: for start in (0..options.frames).step_by(batch as usize) {
        let end = (start + batch).min(options.frames);
        let poses: Vec<Pose> = (start..end).map(|f| trajectory.pose(f)).collect();
        let t0 = Instant::now();
        let frames = renderer.render_views(&k, &poses, options.spp, seed, TRAJECTORY_VIEW_BASE + start)?;
        let per_frame = t0.elapsed().as_secs_f64() * 1e3 / frames.len() as f64;
        for ((f, truth_pose), mut frame) in (start..end).zip(&poses).zip(frames) {
            timings.render_ms.push(per_frame);
            options.noise.perturb_depth(f, &mut frame.depth);
            let pose = options.noise.perturb_pose(f, truth_pose);
            poses_used.push(pose);
            poses_true.push(*truth_pose);
            let probs = (options.labels == LabelSource::Gt).then(|| one_hot(&frame.labels));
            integrate_timed(&mut fusion, &k, &pose, &frame, probs.as_deref(), &mut timings)?;
            frames_used = f + 1;
            if let Some(stop) = options.stop_at_observed
                && fusion.observed_fraction() >= stop
            {
                break 'frames;
            }
        }
    }
    Ok(TrajectoryFusion {
        fusion,
        frames_used,
        timings,
        poses: FusedPoses {
            used: poses_used,
            truth: Some(poses_true),
        },
    })
}

/// Integrates one frame, timing reconstruction and semantic fusion apart.
pub fn integrate_timed(
    fusion: &mut HeightMapFusion,
    k: &Intrinsics,
    pose: &Pose,
    frame: &Frame,
    probs: Option<&[f32]>,
    timings: &mut FusionTimings,
) -> Result<()> {
    let input = FrameInput {
        intrinsics: k,
        pose,
        depth: &frame.depth,
        rgb: Some(&frame.rgb),
    };
    let t0 = Instant::now();
    fusion
        .integrate_depth(&input)
        .map_err(|e| Error::Usage(format!("fusion: {e}")))?;
    timings.reconstruction_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    if let Some(p) = probs {
        let t0 = Instant::now();
        fusion
            .integrate_labels(&input, p)
            .map_err(|e| Error::Usage(format!("fusion: {e}")))?;
        timings.semantic_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(())
}

/// summary.json of a fused map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionSummary {
    /// Version of summary.json.
    pub format_version: u32,
    /// Frames fused.
    pub frames: u32,
    /// Observed fraction of the vertices.
    pub observed_fraction: f64,
    /// Height errors against the rendered height map on observed vertices.
    pub height: HeightErrors,
    /// Label mIoU on observed vertices.
    pub miou_observed: f64,
    /// Label mIoU on all vertices (unobserved count as wrong).
    pub miou_all: f64,
    /// Label mIoU on observed vertices more than 2 cells from a label boundary.
    pub miou_interior: f64,
    /// Per-class IoU on observed vertices.
    pub iou_observed: [Option<f64>; NUM_CLASSES],
    /// Per-class IoU on observed vertices away from label boundaries.
    pub iou_interior: [Option<f64>; NUM_CLASSES],
}

/// timings.json of a fused map (kept apart so summary.json is deterministic).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingSummary {
    /// Medians over frames (milliseconds); absent when not measured.
    pub reconstruction_ms_median: Option<f64>,
    /// Label fusion's median (ms).
    pub semantic_ms_median: Option<f64>,
    /// Rendering's median (ms).
    pub render_ms_median: Option<f64>,
}

impl TimingSummary {
    /// Medians of the per-frame timings.
    pub fn of(t: &FusionTimings) -> TimingSummary {
        TimingSummary {
            reconstruction_ms_median: median(&t.reconstruction_ms),
            semantic_ms_median: median(&t.semantic_ms),
            render_ms_median: median(&t.render_ms),
        }
    }
}

fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
    Some(s[s.len() / 2])
}

/// Compares a fused map with the ground truth.
pub fn summarize(fusion: &HeightMapFusion, truth: &HeightMapImage, frames: u32) -> FusionSummary {
    let heights = fusion.heights();
    let labels = fusion.labels();
    let observed: Vec<bool> = heights.iter().map(|h| h.is_finite()).collect();
    let (rows, cols) = (truth.grid.rows as usize, truth.grid.cols as usize);
    let interior: Vec<bool> = away_from_label_boundaries(&truth.labels, rows, cols, 2)
        .iter()
        .zip(&observed)
        .map(|(a, b)| *a && *b)
        .collect();
    let mut obs = Confusion::default();
    obs.add_masked(&truth.labels, &labels, &observed);
    let mut all = Confusion::default();
    all.add_all(&truth.labels, &labels);
    let mut inner = Confusion::default();
    inner.add_masked(&truth.labels, &labels, &interior);
    FusionSummary {
        format_version: 1,
        frames,
        observed_fraction: fusion.observed_fraction(),
        height: height_errors(&heights, &truth.height, None),
        miou_observed: obs.miou(),
        miou_all: all.miou(),
        miou_interior: inner.miou(),
        iou_observed: obs.iou(),
        iou_interior: inner.iou(),
    }
}

/// Writes a fused map: heightmap/{height.exr, height.png, rgb.png,
/// labels.png, probs.npy, meta.json}, mesh.ply, error maps and summary.json.
pub fn write_fused(
    out: &Path,
    fusion: &HeightMapFusion,
    truth: Option<&HeightMapImage>,
    summary: Option<&FusionSummary>,
    timings: Option<&TimingSummary>,
    provenance: Option<(&FuseRecord, &FusedPoses)>,
) -> Result<PathBuf> {
    let staged = StagedDir::new(out)?;
    if let Some((record, poses)) = provenance {
        json::write(&staged.path().join("fuse.json"), record)?;
        tum::write(&staged.path().join(&record.poses_used), &poses.used, record.fps)?;
        if let (Some(name), Some(truth)) = (&record.poses_true, &poses.truth) {
            tum::write(&staged.path().join(name), truth, record.fps)?;
        }
    }
    let hm = staged.subdir("heightmap")?;
    let img = fusion.to_image();
    let grid = fusion.grid;
    let (w, h) = (grid.cols, grid.rows);
    png::write_rgb8(&hm.join("rgb.png"), w, h, &img.rgb)?;
    crate::io::exr::write_y(&hm.join("height.exr"), w, h, &img.height)?;
    let hp: Vec<u16> = img.height.iter().map(|&v| png::height_to_png(v)).collect();
    png::write_gray16(&hm.join("height.png"), w, h, &hp)?;
    png::write_gray8(&hm.join("labels.png"), w, h, &img.labels)?;
    npy::write_f32(
        &hm.join("probs.npy"),
        &[NUM_CLASSES as u64, u64::from(h), u64::from(w)],
        &fusion.probabilities(),
    )?;
    json::write(&hm.join("meta.json"), &HeightMapMeta::new(&grid, "fused"))?;
    let tiles = [
        preview::to_image(w, h, &img.rgb),
        preview::to_image(w, h, &scene_folder::height_preview(&img)),
        preview::to_image(w, h, &preview::label_overlay(&img.rgb, &img.labels)),
    ];
    write_atomic(
        &hm.join("preview.png"),
        &preview::encode(&preview::sheet(&tiles, 3, w.min(512), h.min(512))),
    )?;
    write_mesh(&staged.path().join("mesh.ply"), &img)?;
    if let Some(truth) = truth {
        // Height error: turbo over 0..1 cm; labels: correct / wrong / unobserved.
        let err: Vec<f32> = img
            .height
            .iter()
            .zip(&truth.height)
            .map(|(e, t)| if e.is_finite() { (e - t).abs() } else { f32::NAN })
            .collect();
        png::write_rgb8(
            &staged.path().join("height_error.png"),
            w,
            h,
            &preview::colorize(&err, 0.0, 0.01),
        )?;
        let label_err = preview::label_errors(&img.labels, &truth.labels);
        png::write_rgb8(&staged.path().join("label_error.png"), w, h, &label_err)?;
    }
    if let Some(s) = summary {
        json::write(&staged.path().join("summary.json"), s)?;
    }
    if let Some(t) = timings {
        json::write(&staged.path().join("timings.json"), t)?;
    }
    Ok(staged.commit()?)
}

/// The fused grid as a triangle mesh (observed vertices; faces whose three
/// vertices are observed), per-vertex fused colour and class.
fn write_mesh(path: &Path, img: &HeightMapImage) -> std::result::Result<(), IoError> {
    let g = img.grid;
    let (rows, cols) = (g.rows as usize, g.cols as usize);
    let mut index = vec![u32::MAX; rows * cols];
    let mut vertices = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            if img.height[i].is_finite() {
                index[i] = vertices.len() as u32;
                let label = img.labels[i];
                vertices.push(PlyVertex {
                    position: [g.x(c as u32) as f32, g.y(r as u32) as f32, img.height[i]],
                    rgb: img.rgb[i],
                    class_id: label,
                    instance_id: 0,
                });
            }
        }
    }
    let mut faces = Vec::new();
    for r in 0..rows - 1 {
        for c in 0..cols - 1 {
            let v = |rr: usize, cc: usize| index[rr * cols + cc];
            for t in [
                [v(r, c), v(r, c + 1), v(r + 1, c + 1)],
                [v(r, c), v(r + 1, c + 1), v(r + 1, c)],
            ] {
                if t.iter().all(|&x| x != u32::MAX) {
                    faces.push(t);
                }
            }
        }
    }
    ply::write(
        path,
        &vertices,
        &faces,
        "viewmap fused height map: a vertex per observed grid vertex, fused colour and class",
        ply::Instances::Omitted,
    )
}

/// Grid of `--map X_MIN,Y_MIN,SIZE,COLS`.
pub fn parse_map_arg(s: &str) -> std::result::Result<Grid, String> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 4 {
        return Err(format!("--map '{s}': expected X_MIN,Y_MIN,SIZE,COLS"));
    }
    let f = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("--map '{s}': '{t}' is not a number"))
    };
    let (x, y, size) = (f(v[0])?, f(v[1])?, f(v[2])?);
    let cols: u32 = v[3]
        .trim()
        .parse()
        .map_err(|_| format!("--map '{s}': COLS must be an integer"))?;
    if !(size > 0.0 && size.is_finite() && cols >= 2 && x.is_finite() && y.is_finite()) {
        return Err(format!("--map '{s}': need a positive SIZE and COLS >= 2"));
    }
    Ok(Grid::square(x, y, size, cols))
}

/// Fuses the views of a folder in the `viewmap render` layout, in index order.
/// `probs_dir` holds `views/NNNNNN_probs.npy` (C, H, W) per view; without it
/// the views' label PNGs are used as one-hot probabilities.
pub fn fuse_folder(
    input: &Path,
    probs_dir: Option<&Path>,
    grid: Option<Grid>,
    config: FusionConfig,
) -> Result<(FusedScene, bool)> {
    let cameras = CamerasFile::read(&input.join("cameras.json"))?;
    let truth = if input.join("heightmap/meta.json").exists() {
        Some(scene_folder::read_heightmap(&input.join("heightmap"))?.1)
    } else {
        None
    };
    let grid = match (grid, &truth) {
        (Some(g), _) => g,
        (None, Some(t)) => t.grid,
        (None, None) => {
            return Err(Error::Usage(format!(
                "{}: no heightmap/meta.json; give the grid with --map X_MIN,Y_MIN,SIZE,COLS",
                input.display()
            )));
        }
    };
    let k = cameras.intrinsics;
    let mut fusion = HeightMapFusion::new(grid, config);
    let mut timings = FusionTimings::default();
    let views = input.join("views");
    for (i, pose) in cameras.poses().iter().enumerate() {
        let frame = scene_folder::read_view(&views, i, &k, *pose)?;
        let probs = match probs_dir {
            Some(dir) => {
                let path = dir
                    .join("views")
                    .join(format!("{}_probs.npy", scene_folder::view_stem(i)));
                let (shape, data) = npy::read_f32(&path)?;
                let expect = [NUM_CLASSES as u64, u64::from(k.height), u64::from(k.width)];
                if shape != expect {
                    return Err(IoError::new(&path, format!("shape {shape:?}, expected {expect:?} (C, H, W)")).into());
                }
                data
            }
            None => one_hot(&frame.labels),
        };
        integrate_timed(&mut fusion, &k, pose, &frame, Some(&probs), &mut timings)?;
    }
    let has_truth = truth.is_some();
    let ground_truth = truth.unwrap_or_else(|| HeightMapImage::empty(grid));
    let frames_used = cameras.frames.len() as u32;
    let record = FuseRecord {
        format_version: FUSE_RECORD_VERSION,
        source: "folder".into(),
        scene_seed: None,
        frames: [0, frames_used],
        fps: cameras.fps,
        labels: None,
        spp: None,
        noise: NoiseConfig::default(),
        fusion: fusion.config.clone(),
        poses_used: POSES_USED_FILE.into(),
        poses_true: None,
    };
    Ok((
        FusedScene {
            fusion,
            ground_truth,
            frames_used,
            timings,
            poses: FusedPoses {
                used: cameras.poses(),
                truth: None,
            },
            record,
        },
        has_truth,
    ))
}
