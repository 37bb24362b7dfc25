//! One scene of the benchmark: render its evaluation trajectory once and
//! drive every method from the same frames.
//!
//! - One fusion (`main`) holds the geometry every method shares and the
//!   view-based label posterior: geometry fusion does not depend on labels,
//!   so the map-based method labels exactly the map the view-based method
//!   fused (its compute time counts reconstruction, not label fusion).
//! - **View-based**: the view network on every `keyframe_every`-th frame,
//!   its softmax fused by the Bayesian update.
//! - **Map-based**: the map network on the fused map (sliding window, and
//!   the exact tiled method as a second row) from the start coverage on.
//! - **Hybrid**: the view-based posterior plus, on admitted vertices, the
//!   latest map pass ([`HeightMapFusion::labels_with_vertex_probabilities`]:
//!   each pass replaces the previous one).
//! - Alpha lanes: more fusions fed the same frames and network outputs with
//!   other decay rates. Noise lanes (noise scenes only): fusions fed
//!   perturbed poses and/or depth; depth noise also changes the view
//!   network's input, so each (depth level, seed) gets its own passes.
//!
//! Scores count every map vertex, unobserved ones as wrong, so coverage
//! shows; observed-only and interior (> 2 cells from a label boundary)
//! scores are kept beside.

use std::path::Path;
use std::time::Instant;

use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::protocol::{BenchConfig, ViewLabels};
use crate::classes::{NO_LABEL, NUM_CLASSES, class_color};
use crate::config::Config;
use crate::dataset::fused::{TRAJECTORY_VIEW_BASE, one_hot};
use crate::error::{Error, Result};
use crate::fusion::noise::NoiseConfig;
use crate::fusion::{FrameInput, FusionConfig, HeightMapFusion, LabelLayer};
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::io::{preview, write_atomic};
use crate::metrics::{Confusion, away_from_label_boundaries};
use crate::random::derive_seed;
use crate::render::sensor::{self, SensorView};
use crate::render::sensor_preset::sensor_aware_fusion;
use crate::render::{CpuTracer, Renderer, ResolvedBackend, World, sample_seed};
use crate::scene::{DepthSensor, Scene, Trajectory};
use crate::segnet::Model;
use crate::segnet::infer::{Input, label_map_sliding_window, label_map_tiled, predict, predict_with_stem, rgb_stem};
use crate::segnet::label::labels_of;
use crate::settings::is_default;

/// Label-boundary margin of the interior score (cells), as `viewmap fuse`.
pub const INTERIOR_RADIUS: usize = 2;

/// Scores of one labelled map against the ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// mIoU over all vertices, unobserved ones counted as wrong, over the
    /// classes present in the ground truth ([`Confusion::miou_present`]).
    pub miou_all: f64,
    /// mIoU over observed vertices.
    pub miou_observed: f64,
    /// mIoU over observed vertices more than 2 cells from a label boundary.
    pub miou_interior: f64,
    /// Per-class IoU over all vertices (None: absent from truth and prediction).
    pub iou_all: [Option<f64>; NUM_CLASSES],
    /// Confusion over all vertices (prediction 255: unobserved).
    pub confusion_all: Confusion,
}

/// Scores `pred` against `truth` (`observed` and `away` masks per vertex).
pub fn score(truth: &[u8], pred: &[u8], observed: &[bool], away: &[bool]) -> Score {
    let mut all = Confusion::default();
    let mut obs = Confusion::default();
    let mut interior = Confusion::default();
    for i in 0..truth.len() {
        all.add(truth[i], pred[i]);
        if observed[i] {
            obs.add(truth[i], pred[i]);
            if away[i] {
                interior.add(truth[i], pred[i]);
            }
        }
    }
    Score {
        miou_all: all.miou_present(),
        miou_observed: obs.miou_present(),
        miou_interior: interior.miou_present(),
        iou_all: all.iou(),
        confusion_all: all,
    }
}

/// A point of a method's curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Frames fused so far.
    pub frames: u32,
    /// The scores at that frame.
    #[serde(flatten)]
    pub score: Score,
    /// Compute time so far as the seed counts it (seconds; varies by run).
    pub compute_s: f64,
}

/// A hybrid map pass: how much of the map it was admitted to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HybridPass {
    /// Frames fused before the pass.
    pub frames: u32,
    /// Admitted vertices over all vertices.
    pub admitted_fraction: f64,
    /// Admitted vertices over observed vertices.
    pub admitted_of_observed: f64,
}

/// Final scores of one decay rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlphaResult {
    /// The decay rate (1/m).
    pub alpha: f64,
    /// Final scores.
    pub score: Score,
}

/// Final scores of one noise cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseResult {
    /// Pose noise: translation standard deviation per axis (metres).
    pub pose_t_m: f64,
    /// Pose noise: rotation standard deviation per axis (degrees).
    pub pose_r_deg: f64,
    /// Depth noise standard deviation (metres).
    pub depth_m: f64,
    /// The depth sensor model of a sensor-study lane (None: the noise grid).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor: Option<DepthSensor>,
    /// A sensor-study lane fused with the preset's published sigma(z)
    /// (`[bench] sensor_aware_fusion`).
    #[serde(default, skip_serializing_if = "is_default")]
    pub sensor_aware: bool,
    /// Index of the noise seed (0 for the noise-free cell).
    pub seed_index: u32,
    /// View-based final scores.
    pub view: Score,
    /// Map-based (sliding window) final scores.
    pub map_window: Score,
    /// Hybrid final scores.
    pub hybrid: Score,
}

/// Per-frame and per-labelling timings (milliseconds; vary by run).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneTimings {
    /// Rendering, per frame (ms).
    pub render_ms: Vec<f64>,
    /// Depth fusion, per frame (ms).
    pub reconstruction_ms: Vec<f64>,
    /// One view-network forward pass per keyframe.
    pub segmentation_ms: Vec<f64>,
    /// Label fusion, per keyframe (ms).
    pub semantic_fusion_ms: Vec<f64>,
    /// Sliding-window map labelling, per labelling (ms).
    pub map_window_ms: Vec<f64>,
    /// Tiled map labelling, per labelling (ms).
    pub map_tiled_ms: Vec<f64>,
    /// Hybrid pass (labelling and admission), per pass (ms).
    pub hybrid_pass_ms: Vec<f64>,
    /// The alpha study's label layers, per keyframe (ms).
    #[serde(default)]
    pub alpha_layers_ms: Vec<f64>,
    /// The noise study's inputs (noisy depth, the sensor models, and the
    /// view network on each), per frame of a noise scene (ms).
    #[serde(default)]
    pub noise_inputs_ms: Vec<f64>,
    /// The noise study's fusion lanes, per frame of a noise scene (ms).
    #[serde(default)]
    pub noise_lanes_ms: Vec<f64>,
    /// The noise lanes' final labelling and scores, per noise scene (s).
    #[serde(default)]
    pub noise_scoring_s: f64,
    /// Wall time of the whole scene, noise and alpha lanes included.
    pub wall_s: f64,
}

/// Everything measured on one scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneResult {
    /// Version of result.json.
    pub format_version: u32,
    /// Test-split index and position in the bench's scene list.
    pub index: u32,
    /// Position in the bench's scene list.
    pub position: u32,
    /// The scene's seed.
    pub seed: u64,
    /// Frames run.
    pub frames: u32,
    /// Frames after which fusion's observed fraction first reached the start coverage.
    pub start_frame: Option<u32>,
    /// Observed fraction at every view evaluation.
    pub coverage: Vec<(u32, f64)>,
    /// View-based scores over frames.
    pub view: Vec<CurvePoint>,
    /// Map-based (sliding window) scores over frames.
    pub map_window: Vec<CurvePoint>,
    /// Map-based (tiled) scores over frames.
    pub map_tiled: Vec<CurvePoint>,
    /// Hybrid scores over frames.
    pub hybrid: Vec<CurvePoint>,
    /// The hybrid's map passes.
    pub hybrid_passes: Vec<HybridPass>,
    /// Table I: view network on the keyframes vs their rendered labels.
    pub table_i_view: Confusion,
    /// Table I: map network's final window labelling vs truth, observed vertices.
    pub table_i_map: Confusion,
    /// The alpha lanes' final scores.
    pub alpha: Vec<AlphaResult>,
    /// The noise lanes' final scores.
    pub noise: Vec<NoiseResult>,
    /// Timings (vary by run).
    pub timings: SceneTimings,
}

/// What every scene of a run shares.
pub struct RunContext<'a> {
    /// The configuration the scene is sampled and rendered with.
    pub config: &'a Config,
    /// The protocol.
    pub bench: &'a BenchConfig,
    /// The view network.
    pub view_model: &'a Model,
    /// The map network.
    pub map_model: &'a Model,
    /// The renderer.
    pub backend: &'a ResolvedBackend,
}

/// Which map labelling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MapMethod {
    Window,
    Tiled,
}

/// Map-network probabilities (C, rows, cols) of the fused map, NaN where
/// unobserved, and the time taken (ms).
fn label_map(ctx: &RunContext, fusion: &HeightMapFusion, method: MapMethod) -> (Vec<f32>, f64) {
    let t0 = Instant::now();
    let img = fusion.to_image();
    let (w, h) = (img.grid.cols as usize, img.grid.rows as usize);
    let input = Input {
        width: w,
        height: h,
        rgb: &img.rgb,
        geometry: &img.height,
    };
    let mut probs = match method {
        MapMethod::Window => label_map_sliding_window(ctx.map_model, &input, [320, 240]),
        MapMethod::Tiled => label_map_tiled(ctx.map_model, &input, ctx.bench.tile_core as usize),
    };
    for (i, z) in img.height.iter().enumerate() {
        if !z.is_finite() {
            for c in 0..NUM_CLASSES {
                probs[c * w * h + i] = f32::NAN;
            }
        }
    }
    (probs, t0.elapsed().as_secs_f64() * 1e3)
}

/// Hybrid admission: observed, posterior height standard deviation at most
/// `hybrid_max_height_std_m`, the alternative hypothesis weak, and every
/// vertex within `hybrid_context_cells` observed (the map network then sees
/// a complete neighbourhood).
pub fn admitted_vertices(fusion: &HeightMapFusion, bench: &BenchConfig) -> Vec<bool> {
    let (rows, cols) = (fusion.grid.rows as usize, fusion.grid.cols as usize);
    let states = fusion.states();
    // Integral image of unobserved vertices.
    let mut integral = vec![0u32; (rows + 1) * (cols + 1)];
    for r in 0..rows {
        let mut run = 0u32;
        for c in 0..cols {
            run += u32::from(!states[r * cols + c].observed());
            integral[(r + 1) * (cols + 1) + c + 1] = integral[r * (cols + 1) + c + 1] + run;
        }
    }
    let min_weight = if bench.hybrid_max_height_std_m > 0.0 {
        (1.0 / (bench.hybrid_max_height_std_m * bench.hybrid_max_height_std_m)) as f32
    } else {
        f32::INFINITY
    };
    let k = bench.hybrid_context_cells as usize;
    let share = bench.hybrid_max_alt_share as f32;
    (0..rows * cols)
        .map(|v| {
            let s = &states[v];
            if !(s.observed() && s.weight >= min_weight && s.alt_weight <= share * s.weight) {
                return false;
            }
            let (r, c) = (v / cols, v % cols);
            let (r0, r1, c0, c1) = (
                r.saturating_sub(k),
                (r + k + 1).min(rows),
                c.saturating_sub(k),
                (c + k + 1).min(cols),
            );
            let at = |rr: usize, cc: usize| integral[rr * (cols + 1) + cc];
            at(r1, c1) + at(r0, c0) - at(r0, c1) - at(r1, c0) == 0
        })
        .collect()
}

/// `probs` where `mask` is true, NaN elsewhere.
fn masked(probs: &[f32], mask: &[bool]) -> Vec<f32> {
    let n = mask.len();
    let mut out = probs.to_vec();
    for (v, &m) in mask.iter().enumerate() {
        if !m {
            for c in 0..NUM_CLASSES {
                out[c * n + v] = f32::NAN;
            }
        }
    }
    out
}

/// The view-based labels: arg-max of the posterior, `NO_LABEL` where
/// unobserved or where no label measurement arrived (the posterior is
/// still uniform: with `keyframe_every` > 1 geometry is fused on frames
/// the network skipped, and an arg-max of a uniform posterior would label
/// such vertices "surface" by accident).
pub fn view_labels(fusion: &HeightMapFusion) -> Vec<u8> {
    unlabelled_as_none(fusion.labels(), |v| fusion.log_posterior(v))
}

/// `labels` with `NO_LABEL` where the posterior is still uniform.
fn unlabelled_as_none<'a>(mut labels: Vec<u8>, log_posterior: impl Fn(usize) -> &'a [f32; NUM_CLASSES]) -> Vec<u8> {
    for (v, l) in labels.iter_mut().enumerate() {
        let lp = log_posterior(v);
        if lp.iter().all(|x| *x == lp[0]) {
            *l = NO_LABEL;
        }
    }
    labels
}

/// The hybrid's labels: the view-based posterior plus the latest map pass
/// (`probs`, NaN where not admitted); `NO_LABEL` where neither labelled.
pub fn hybrid_labels(fusion: &HeightMapFusion, probs: &[f32]) -> Result<Vec<u8>> {
    let mut labels = fusion.labels_with_vertex_probabilities(probs).map_err(fusion_error)?;
    for (v, l) in labels.iter_mut().enumerate() {
        let lp = fusion.log_posterior(v);
        if probs[v].is_nan() && lp.iter().all(|x| *x == lp[0]) {
            *l = NO_LABEL;
        }
    }
    Ok(labels)
}

fn fusion_error(e: crate::fusion::FusionError) -> Error {
    Error::Usage(format!("fusion: {e}"))
}

/// A noise cell's fusion.
struct NoiseLane {
    pose_t_m: f64,
    depth_m: f64,
    sensor: Option<DepthSensor>,
    sensor_aware: bool,
    seed_index: u32,
    noise: NoiseConfig,
    /// Index into the depth-noise inputs, None for clean depth.
    depth_input: Option<usize>,
    fusion: HeightMapFusion,
}

/// Where a noisy depth input comes from.
enum DepthSource {
    /// Gaussian noise on the frame's depth.
    Gaussian(NoiseConfig),
    /// A depth sensor model applied to the exact depth, with its noise seed.
    Sensor(DepthSensor, u32),
}

/// One (depth level or sensor, seed): its source and this frame's noisy
/// depth and network output.
struct DepthInput {
    source: DepthSource,
    depth: Vec<f32>,
    probs: Option<Vec<f32>>,
}

/// Label images of the qualitative figure at one frame count.
struct FigureRow {
    frames: u32,
    view: Vec<u8>,
    map: Option<Vec<u8>>,
    hybrid: Vec<u8>,
}

/// The noise seed of a scene's seed index (shared by its pose and depth noise).
fn noise_seed(bench: &BenchConfig, index: u32, seed_index: u32) -> u64 {
    derive_seed(
        bench.seed,
        "bench-noise",
        u64::from(index) * 1024 + u64::from(seed_index),
    )
}

/// The view-based method's per-pixel probabilities of a frame.
fn view_probs(ctx: &RunContext, w: usize, h: usize, rgb: &[[u8; 3]], depth: &[f32], labels: &[u8]) -> Vec<f32> {
    match ctx.bench.view_labels {
        ViewLabels::GroundTruth => one_hot(labels),
        ViewLabels::Network => predict(
            ctx.view_model,
            &Input {
                width: w,
                height: h,
                rgb,
                geometry: depth,
            },
        ),
    }
}

/// Runs every method on test scene `index` (position `position` in the
/// list); writes the qualitative figure into `figure_dir` if given.
pub fn run_scene(
    ctx: &RunContext,
    scene: &Scene,
    index: u32,
    position: u32,
    figure_dir: Option<&Path>,
    progress: &ProgressBar,
) -> Result<SceneResult> {
    let wall = Instant::now();
    let bench = ctx.bench;
    let renderer = Renderer::new(CpuTracer::new(World::build(scene)?), ctx.backend)?;
    let grid = Grid::square(
        scene.map.x_min,
        scene.map.y_min,
        scene.map.size,
        scene.render.heightmap_resolution,
    );
    let seed = sample_seed(scene.seed);
    let truth = renderer.render_heightmap(&grid, scene.render.heightmap_spp, seed)?;
    let (rows, cols) = (grid.rows as usize, grid.cols as usize);
    let away = away_from_label_boundaries(&truth.labels, rows, cols, INTERIOR_RADIUS);
    let k = Intrinsics::from_fov(
        scene.camera.width,
        scene.camera.height,
        scene.camera.hfov_deg,
        scene.camera.vfov_deg,
    );
    let (w, h) = (k.width as usize, k.height as usize);
    let fusion_config = sensor_aware_fusion(&ctx.config.fusion, scene.render.depth_sensor);
    let mut main = HeightMapFusion::new(grid, fusion_config.clone());
    // The alpha study: label layers over the main run's geometry, which
    // does not depend on alpha (the bits of a separate map per alpha).
    let mut alpha_layers: Vec<LabelLayer> = bench.alphas.iter().map(|&a| main.label_layer(a)).collect();
    // Noise lanes: every cell of the grid but the noise-free one, per seed.
    let mut depth_inputs: Vec<DepthInput> = Vec::new();
    let mut noise_lanes: Vec<NoiseLane> = Vec::new();
    if bench.noise_scenes.contains(&position) {
        for seed_index in 0..bench.noise_seeds {
            let nseed = noise_seed(bench, index, seed_index);
            for &d in &bench.depth_noise_m {
                let depth_input = (d > 0.0).then(|| {
                    depth_inputs.push(DepthInput {
                        source: DepthSource::Gaussian(NoiseConfig {
                            depth_sigma_m: d,
                            seed: nseed,
                            ..NoiseConfig::default()
                        }),
                        depth: Vec::new(),
                        probs: None,
                    });
                    depth_inputs.len() - 1
                });
                for &p in &bench.pose_noise_t_m {
                    if p == 0.0 && d == 0.0 {
                        continue;
                    }
                    let noise = NoiseConfig {
                        depth_sigma_m: d,
                        pose_sigma_t_m: p,
                        pose_sigma_r_deg: p * bench.pose_rotation_deg_per_m,
                        seed: nseed,
                    };
                    let config = FusionConfig {
                        depth_noise_m: fusion_config.depth_noise_m.max(d),
                        ..fusion_config.clone()
                    };
                    noise_lanes.push(NoiseLane {
                        pose_t_m: p,
                        depth_m: d,
                        sensor: None,
                        sensor_aware: false,
                        seed_index,
                        noise,
                        depth_input,
                        fusion: HeightMapFusion::new(grid, config),
                    });
                }
            }
            // The sensor study: each model's depth, exact poses.
            for &sensor in &bench.depth_sensors {
                depth_inputs.push(DepthInput {
                    source: DepthSource::Sensor(sensor, sample_seed(nseed)),
                    depth: Vec::new(),
                    probs: None,
                });
                // The opt-in row fuses the same depth once more, weighted
                // by the preset's published sigma(z).
                let aware = bench.sensor_aware_fusion && sensor.is_preset();
                for sensor_aware in [false, true].into_iter().filter(|&a| !a || aware) {
                    let config = FusionConfig {
                        sensor_aware,
                        ..ctx.config.fusion.clone()
                    };
                    noise_lanes.push(NoiseLane {
                        pose_t_m: 0.0,
                        depth_m: 0.0,
                        sensor: Some(sensor),
                        sensor_aware,
                        seed_index,
                        noise: NoiseConfig {
                            seed: nseed,
                            ..NoiseConfig::default()
                        },
                        depth_input: Some(depth_inputs.len() - 1),
                        fusion: HeightMapFusion::new(grid, sensor_aware_fusion(&config, sensor)),
                    });
                }
            }
        }
    }

    let mut trajectory = Trajectory::of_scene(scene);
    let mut timings = SceneTimings::default();
    let mut result = SceneResult {
        format_version: 1,
        index,
        position,
        seed: scene.seed,
        frames: bench.frames,
        start_frame: None,
        coverage: Vec::new(),
        view: Vec::new(),
        map_window: Vec::new(),
        map_tiled: Vec::new(),
        hybrid: Vec::new(),
        hybrid_passes: Vec::new(),
        table_i_view: Confusion::default(),
        table_i_map: Confusion::default(),
        alpha: Vec::new(),
        noise: Vec::new(),
        timings: SceneTimings::default(),
    };
    // Cumulative compute (ms) as the seed counts it.
    let mut view_compute = 0.0;
    let mut recon_compute = 0.0;
    let mut window_compute = 0.0;
    let mut tiled_compute = 0.0;
    let mut hybrid_extra = 0.0;
    // The latest hybrid pass: map probabilities on admitted vertices.
    let mut hybrid_probs: Option<Vec<f32>> = None;
    let mut last_map_labels: Option<Vec<u8>> = None;
    let mut figure_rows: Vec<FigureRow> = Vec::new();
    let figure_frames: Vec<u32> = bench.figure_frames.iter().map(|&f| f.min(bench.frames)).collect();

    let batch = renderer.batch_size() as u32;
    for start in (0..bench.frames).step_by(batch as usize) {
        let end = (start + batch).min(bench.frames);
        let poses: Vec<Pose> = (start..end).map(|f| trajectory.pose(f)).collect();
        let t0 = Instant::now();
        let frames = renderer.render_views(&k, &poses, bench.view_spp, seed, TRAJECTORY_VIEW_BASE + start)?;
        let render_ms = t0.elapsed().as_secs_f64() * 1e3 / frames.len() as f64;
        for ((f, pose), frame) in (start..end).zip(&poses).zip(&frames) {
            let n = f + 1;
            timings.render_ms.push(render_ms);
            let key = bench.is_keyframe(f);
            let probs = key.then(|| {
                let t0 = Instant::now();
                let p = view_probs(ctx, w, h, &frame.rgb, &frame.depth, &frame.labels);
                timings.segmentation_ms.push(t0.elapsed().as_secs_f64() * 1e3);
                result.table_i_view.add_all(&frame.labels, &labels_of(&p, w * h));
                p
            });
            let input = FrameInput {
                intrinsics: &k,
                pose,
                depth: &frame.depth,
                rgb: Some(&frame.rgb),
            };
            let t0 = Instant::now();
            main.integrate_depth(&input).map_err(fusion_error)?;
            let recon_ms = t0.elapsed().as_secs_f64() * 1e3;
            timings.reconstruction_ms.push(recon_ms);
            recon_compute += recon_ms;
            view_compute += recon_ms;
            if let Some(p) = &probs {
                let t0 = Instant::now();
                main.integrate_labels(&input, p).map_err(fusion_error)?;
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                timings.semantic_fusion_ms.push(ms);
                view_compute += ms + timings.segmentation_ms.last().copied().unwrap_or(0.0);
            }
            if let Some(p) = &probs
                && !alpha_layers.is_empty()
            {
                let t0 = Instant::now();
                main.integrate_layer_labels(&mut alpha_layers, &input, p)
                    .map_err(fusion_error)?;
                timings.alpha_layers_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            let t0 = Instant::now();
            // The noise study's inputs share the frame's colours, so the view
            // network's RGB stem runs once for all of them (the same bits).
            let stem = (key && !depth_inputs.is_empty() && ctx.bench.view_labels == ViewLabels::Network)
                .then(|| rgb_stem(ctx.view_model, w, h, &frame.rgb));
            // The noise study's inputs and lanes are independent of each
            // other: each is computed in parallel with the rest (its bits do
            // not depend on the schedule).
            depth_inputs.par_iter_mut().for_each(|d| {
                match d.source {
                    DepthSource::Gaussian(noise) => {
                        d.depth.clone_from(&frame.depth);
                        noise.perturb_depth(f, &mut d.depth);
                    }
                    DepthSource::Sensor(sensor, sensor_seed) => {
                        let view = SensorView {
                            intrinsics: &k,
                            pose,
                            exact: frame.exact_depth(),
                        };
                        d.depth = sensor::measure_depth(
                            &renderer.tracer,
                            sensor,
                            &view,
                            sensor_seed,
                            TRAJECTORY_VIEW_BASE + f,
                        )
                        .expect("the sensor study has no ideal sensor");
                    }
                }
                d.probs = key.then(|| match &stem {
                    Some(stem) => predict_with_stem(ctx.view_model, stem, &d.depth),
                    None => view_probs(ctx, w, h, &frame.rgb, &d.depth, &frame.labels),
                });
            });
            if !depth_inputs.is_empty() {
                timings.noise_inputs_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            let t0 = Instant::now();
            noise_lanes.par_iter_mut().try_for_each(|lane| {
                let lane_pose = lane.noise.perturb_pose(f, pose);
                let (depth, lane_probs) = match lane.depth_input {
                    Some(i) => (&depth_inputs[i].depth[..], depth_inputs[i].probs.as_deref()),
                    None => (&frame.depth[..], probs.as_deref()),
                };
                let input = FrameInput {
                    intrinsics: &k,
                    pose: &lane_pose,
                    depth,
                    rgb: Some(&frame.rgb),
                };
                lane.fusion
                    .integrate(&input, lane_probs)
                    .map(|_| ())
                    .map_err(fusion_error)
            })?;
            if !noise_lanes.is_empty() {
                timings.noise_lanes_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            }

            if result.start_frame.is_none() && main.observed_fraction() >= bench.start_coverage {
                result.start_frame = Some(n);
            }
            let observed: Option<Vec<bool>> =
                (bench.is_view_eval(n) || bench.is_map_eval(n, result.start_frame) || bench.is_hybrid_pass(n))
                    .then(|| main.states().iter().map(|s| s.observed()).collect());
            // Map-based labelling (and its reuse by the hybrid pass).
            let mut window_probs: Option<Vec<f32>> = None;
            if bench.is_map_eval(n, result.start_frame) {
                let obs = observed.as_deref().expect("computed above");
                let (p, ms) = label_map(ctx, &main, MapMethod::Window);
                timings.map_window_ms.push(ms);
                window_compute += ms;
                let labels = labels_of(&p, rows * cols);
                result.map_window.push(CurvePoint {
                    frames: n,
                    score: score(&truth.labels, &labels, obs, &away),
                    compute_s: (recon_compute + window_compute) / 1e3,
                });
                if n == bench.frames {
                    result.table_i_map.add_masked(&truth.labels, &labels, obs);
                }
                last_map_labels = Some(labels);
                if bench.map_tiled {
                    let (pt, ms) = label_map(ctx, &main, MapMethod::Tiled);
                    timings.map_tiled_ms.push(ms);
                    tiled_compute += ms;
                    let lt = labels_of(&pt, rows * cols);
                    result.map_tiled.push(CurvePoint {
                        frames: n,
                        score: score(&truth.labels, &lt, obs, &away),
                        compute_s: (recon_compute + tiled_compute) / 1e3,
                    });
                }
                window_probs = Some(p);
            }
            if bench.is_hybrid_pass(n) {
                let obs = observed.as_deref().expect("computed above");
                let t0 = Instant::now();
                let p = match window_probs.take() {
                    Some(p) => {
                        // Reused from the map-based labelling; its time still counts.
                        hybrid_extra += timings.map_window_ms.last().copied().unwrap_or(0.0);
                        p
                    }
                    None => label_map(ctx, &main, MapMethod::Window).0,
                };
                let mask = admitted_vertices(&main, bench);
                let admitted = mask.iter().filter(|&&m| m).count();
                let observed_count = obs.iter().filter(|&&o| o).count();
                hybrid_probs = Some(masked(&p, &mask));
                hybrid_extra += t0.elapsed().as_secs_f64() * 1e3;
                timings.hybrid_pass_ms.push(t0.elapsed().as_secs_f64() * 1e3);
                result.hybrid_passes.push(HybridPass {
                    frames: n,
                    admitted_fraction: admitted as f64 / mask.len() as f64,
                    admitted_of_observed: admitted as f64 / observed_count.max(1) as f64,
                });
            }
            if bench.is_view_eval(n) {
                let obs = observed.as_deref().expect("computed above");
                let view = view_labels(&main);
                let hybrid = match &hybrid_probs {
                    Some(p) => hybrid_labels(&main, p)?,
                    None => view.clone(),
                };
                result.coverage.push((n, main.observed_fraction()));
                result.view.push(CurvePoint {
                    frames: n,
                    score: score(&truth.labels, &view, obs, &away),
                    compute_s: view_compute / 1e3,
                });
                result.hybrid.push(CurvePoint {
                    frames: n,
                    score: score(&truth.labels, &hybrid, obs, &away),
                    compute_s: (view_compute + hybrid_extra) / 1e3,
                });
                if figure_dir.is_some() && figure_frames.contains(&n) {
                    figure_rows.push(FigureRow {
                        frames: n,
                        view,
                        map: last_map_labels.clone(),
                        hybrid,
                    });
                }
            }
            progress.inc(1);
        }
    }

    // Final scores of the alpha and noise lanes.
    let obs: Vec<bool> = main.states().iter().map(|s| s.observed()).collect();
    for layer in &alpha_layers {
        let labels = unlabelled_as_none(main.layer_labels(layer), |v| layer.log_posterior(v));
        result.alpha.push(AlphaResult {
            alpha: layer.alpha,
            score: score(&truth.labels, &labels, &obs, &away),
        });
    }
    if !noise_lanes.is_empty() {
        let t0 = Instant::now();
        // The noise-free cell is the main run's final state.
        let last = |c: &[CurvePoint]| c.last().expect("scored at the last frame").score.clone();
        result.noise.push(NoiseResult {
            pose_t_m: 0.0,
            pose_r_deg: 0.0,
            depth_m: 0.0,
            sensor: None,
            sensor_aware: false,
            seed_index: 0,
            view: last(&result.view),
            map_window: last(&result.map_window),
            hybrid: last(&result.hybrid),
        });
        for lane in &noise_lanes {
            let f = &lane.fusion;
            let obs: Vec<bool> = f.states().iter().map(|s| s.observed()).collect();
            let (p, _) = label_map(ctx, f, MapMethod::Window);
            let hybrid = hybrid_labels(f, &masked(&p, &admitted_vertices(f, bench)))?;
            result.noise.push(NoiseResult {
                pose_t_m: lane.pose_t_m,
                pose_r_deg: lane.noise.pose_sigma_r_deg,
                depth_m: lane.depth_m,
                sensor: lane.sensor,
                sensor_aware: lane.sensor_aware,
                seed_index: lane.seed_index,
                view: score(&truth.labels, &view_labels(f), &obs, &away),
                map_window: score(&truth.labels, &labels_of(&p, rows * cols), &obs, &away),
                hybrid: score(&truth.labels, &hybrid, &obs, &away),
            });
        }
        timings.noise_scoring_s = t0.elapsed().as_secs_f64();
    }
    if let Some(dir) = figure_dir {
        write_figure(dir, &truth.labels, rows, cols, &figure_rows)?;
    }
    timings.wall_s = wall.elapsed().as_secs_f64();
    result.timings = timings;
    Ok(result)
}

fn label_tile(labels: &[u8], w: u32, h: u32) -> image::RgbImage {
    let rgb: Vec<[u8; 3]> = labels.iter().map(|&l| class_color(l)).collect();
    preview::to_image(w, h, &rgb)
}

/// Green where `pred` equals the truth, red where it differs, black unobserved.
fn error_tile(truth: &[u8], pred: &[u8], w: u32, h: u32) -> image::RgbImage {
    let rgb: Vec<[u8; 3]> = truth
        .iter()
        .zip(pred)
        .map(|(&t, &p)| match p {
            NO_LABEL => [0, 0, 0],
            _ if p == t => [40, 170, 60],
            _ => [220, 40, 40],
        })
        .collect();
    preview::to_image(w, h, &rgb)
}

/// The qualitative figure (the seed's Fig. 1): one row per frame count —
/// ground truth, view-based, map-based (its latest labelling; dark before
/// the map-based start), hybrid, then the three error maps.
fn write_figure(dir: &Path, truth: &[u8], rows: usize, cols: usize, figure: &[FigureRow]) -> Result<()> {
    let (w, h) = (cols as u32, rows as u32);
    let mut tiles = Vec::new();
    let blank = vec![NO_LABEL; truth.len()];
    for row in figure {
        let map = row.map.as_deref().unwrap_or(&blank);
        tiles.push(label_tile(truth, w, h));
        tiles.push(label_tile(&row.view, w, h));
        tiles.push(label_tile(map, w, h));
        tiles.push(label_tile(&row.hybrid, w, h));
        tiles.push(error_tile(truth, &row.view, w, h));
        tiles.push(error_tile(truth, map, w, h));
        tiles.push(error_tile(truth, &row.hybrid, w, h));
    }
    let tile = 256u32;
    let sheet = preview::sheet(&tiles, 7, tile, tile * h / w.max(1));
    let columns = [
        "ground truth",
        "view-based",
        "map-based (window)",
        "hybrid",
        "view-based errors",
        "map-based (window) errors",
        "hybrid errors",
    ];
    let rows: Vec<String> = figure.iter().map(|r| format!("{} frames", r.frames)).collect();
    let sheet = super::plots::titled_sheet(&sheet, &columns, &rows)?;
    write_atomic(&dir.join("figure.png"), &preview::encode(&sheet))?;
    let frames: Vec<u32> = figure.iter().map(|r| r.frames).collect();
    crate::io::json::write(&dir.join("figure.json"), &frames)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_by_hand() {
        // truth 0 0 1 1 2 ; pred 0 1 1 255 2 ; vertex 3 unobserved.
        let truth = [0u8, 0, 1, 1, 2];
        let pred = [0u8, 1, 1, NO_LABEL, 2];
        let observed = [true, true, true, false, true];
        let away = [true, false, true, true, true];
        let s = score(&truth, &pred, &observed, &away);
        // All: class 0 IoU 1/2, class 1: TP 1, FP 1, FN 1 -> 1/3, class 2: 1, class 3 absent.
        assert_eq!(s.iou_all, [Some(0.5), Some(1.0 / 3.0), Some(1.0), None]);
        assert!((s.miou_all - (0.5 + 1.0 / 3.0 + 1.0) / 3.0).abs() < 1e-12);
        // Observed: class 1 TP 1 FP 1 FN 0 -> 1/2.
        assert!((s.miou_observed - (0.5 + 0.5 + 1.0) / 3.0).abs() < 1e-12);
        // Interior (vertices 0, 2, 4): all correct.
        assert!((s.miou_interior - 1.0).abs() < 1e-12);
        // A class predicted but absent from the truth has IoU 0 but stays out
        // of the scene's mIoU; its false positive still costs the true class.
        let s = score(&[0, 0], &[0, 3], &[true, true], &[true, true]);
        assert_eq!(s.iou_all, [Some(0.5), None, None, Some(0.0)]);
        assert_eq!(s.miou_all, 0.5);
        assert_eq!(s.confusion_all.miou(), 0.25, "the pooled convention counts it");
        // No observed vertex: nothing to score on observed vertices (0 by convention).
        let s = score(&[0, 1], &[NO_LABEL, NO_LABEL], &[false, false], &[true, true]);
        assert_eq!(s.miou_all, 0.0);
        assert_eq!(s.miou_observed, 0.0);
        assert_eq!(s.confusion_all.counts[0][NUM_CLASSES], 1);
    }
}
