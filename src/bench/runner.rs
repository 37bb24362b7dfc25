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
//!   other decay rates. Noise lanes (noise scenes only,
//!   [`super::noise_lanes`]): fusions fed perturbed poses and/or depth.
//! - Model pairs ([`super::pair_lane`]): the frames are rendered once and
//!   every pair of the model set steps its own lane with them; the alpha
//!   and noise studies run with the first pair.
//!
//! Scores count every map vertex, unobserved ones as wrong, so coverage
//! shows; observed-only and interior (> 2 cells from a label boundary)
//! scores are kept beside.

use std::path::Path;
use std::time::Instant;

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use super::calibration::SceneCalibration;
use super::noise_lanes::NoiseLanes;
use super::pair_lane::{FigureRow, PairLane, Truth};
use super::protocol::{BenchConfig, ViewLabels};
use crate::classes::{NO_LABEL, NUM_CLASSES, class_color};
use crate::config::Config;
use crate::dataset::fused::{TRAJECTORY_VIEW_BASE, one_hot};
use crate::error::{Error, Result};
use crate::fusion::pooling::Pooling;
use crate::fusion::{FrameInput, HeightMapFusion, LabelLayer};
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::io::{preview, write_atomic};
use crate::metrics::{Confusion, away_from_label_boundaries};
use crate::render::sensor_preset::sensor_aware_fusion;
use crate::render::{CpuTracer, Renderer, ResolvedBackend, World, sample_seed};
use crate::scene::{DepthSensor, Scene, Trajectory};
use crate::segnet::Model;
use crate::segnet::infer::{Input, label_map_sliding_window, label_map_tiled, predict};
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
    /// The pair whose networks label it, when not the first: a pair
    /// trained on the cell's sensor (None: the first pair).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pair: Option<String>,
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

/// Everything measured on one scene with one model pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneResult {
    /// Version of result.json.
    pub format_version: u32,
    /// The model pair's name (the model set's; `bundled` or `given` for a
    /// run without one).
    #[serde(default)]
    pub pair: String,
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
    /// The oracle's scores: per vertex whichever of view-based and
    /// map-based (tiled) is right, at the frames where both are scored (an
    /// upper bound of any per-vertex choice between the two).
    #[serde(default)]
    pub oracle: Vec<CurvePoint>,
    /// Reliability bins of each method's probabilities on the final map.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<SceneCalibration>,
    /// The hybrid fit's features of the final map (validation runs only;
    /// written beside the result as an npy file, not into it).
    #[serde(skip)]
    pub fit_features: Option<Vec<f32>>,
    /// Table I: view network on the keyframes vs their rendered labels.
    pub table_i_view: Confusion,
    /// Table I: map network's final window labelling vs truth, observed vertices.
    pub table_i_map: Confusion,
    /// The alpha lanes' final scores (the first pair's result only).
    pub alpha: Vec<AlphaResult>,
    /// The noise lanes' final scores (the first pair's result only).
    pub noise: Vec<NoiseResult>,
    /// Timings (vary by run; rendering, the studies and the wall time are
    /// in the first pair's result only).
    pub timings: SceneTimings,
}

/// One pair's networks, by the pair's name.
#[derive(Clone, Copy, Debug)]
pub struct PairNetworks<'a> {
    /// The pair's name.
    pub name: &'a str,
    /// The view network.
    pub view: &'a Model,
    /// The map network.
    pub map: &'a Model,
    /// The hybrid's fitted pooling (None: the admission rule).
    pub pooling: Option<Pooling>,
}

/// What every scene of a run shares.
pub struct RunContext<'a> {
    /// The configuration the scene is sampled and rendered with.
    pub config: &'a Config,
    /// The protocol.
    pub bench: &'a BenchConfig,
    /// The model set's pairs, in order (at least one); the first also runs
    /// the alpha and noise studies.
    pub pairs: &'a [PairNetworks<'a>],
    /// The renderer.
    pub backend: &'a ResolvedBackend,
}

/// Which map labelling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum MapMethod {
    Window,
    Tiled,
}

/// Map-network probabilities (C, rows, cols) of the fused map, NaN where
/// unobserved, and the time taken (ms).
pub(super) fn label_map(
    map_model: &Model,
    bench: &BenchConfig,
    fusion: &HeightMapFusion,
    method: MapMethod,
) -> (Vec<f32>, f64) {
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
        MapMethod::Window => label_map_sliding_window(map_model, &input, [320, 240]),
        MapMethod::Tiled => label_map_tiled(map_model, &input, bench.tile_core as usize),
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
pub(super) fn masked(probs: &[f32], mask: &[bool]) -> Vec<f32> {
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
pub(super) fn unlabelled_as_none<'a>(
    mut labels: Vec<u8>,
    log_posterior: impl Fn(usize) -> &'a [f32; NUM_CLASSES],
) -> Vec<u8> {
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

pub(super) fn fusion_error(e: crate::fusion::FusionError) -> Error {
    Error::Usage(format!("fusion: {e}"))
}

/// The view-based method's per-pixel probabilities of a frame: the view
/// network's, or the rendered labels one-hot.
pub(super) fn view_probs(
    bench: &BenchConfig,
    view_model: &Model,
    w: usize,
    h: usize,
    rgb: &[[u8; 3]],
    depth: &[f32],
    labels: &[u8],
) -> Vec<f32> {
    match bench.view_labels {
        ViewLabels::GroundTruth => one_hot(labels),
        ViewLabels::Network => predict(
            view_model,
            &Input {
                width: w,
                height: h,
                rgb,
                geometry: depth,
            },
        ),
    }
}

/// A scene's result with nothing measured yet.
fn empty_result(scene: &Scene, bench: &BenchConfig, pair: &str, index: u32, position: u32) -> SceneResult {
    SceneResult {
        format_version: 1,
        pair: pair.to_string(),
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
        oracle: Vec::new(),
        calibration: None,
        fit_features: None,
        table_i_view: Confusion::default(),
        table_i_map: Confusion::default(),
        alpha: Vec::new(),
        noise: Vec::new(),
        timings: SceneTimings::default(),
    }
}

/// Runs every method of every pair on test scene `index` (position
/// `position` in the list) from one rendering of its trajectory; returns
/// one result per pair, in the set's order. The first pair's also holds
/// the alpha and noise studies and the rendering times, and its
/// qualitative figure is written into `figure_dir` if given.
pub fn run_scene(
    ctx: &RunContext,
    scene: &Scene,
    index: u32,
    position: u32,
    figure_dir: Option<&Path>,
    progress: &ProgressBar,
) -> Result<Vec<SceneResult>> {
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
    let truth_map = renderer.render_heightmap(&grid, scene.render.heightmap_spp, seed)?;
    let (rows, cols) = (grid.rows as usize, grid.cols as usize);
    let away = away_from_label_boundaries(&truth_map.labels, rows, cols, INTERIOR_RADIUS);
    let truth = Truth {
        labels: &truth_map.labels,
        away: &away,
    };
    let k = Intrinsics::from_fov(
        scene.camera.width,
        scene.camera.height,
        scene.camera.hfov_deg,
        scene.camera.vfov_deg,
    );
    let fusion_config = sensor_aware_fusion(&ctx.config.fusion, scene.render.depth_sensor);
    let mut lanes: Vec<PairLane> = ctx
        .pairs
        .iter()
        .map(|&nets| {
            let result = empty_result(scene, bench, nets.name, index, position);
            PairLane::new(nets, grid, fusion_config.clone(), result)
        })
        .collect();
    // The alpha study: label layers over the first pair's geometry, which
    // does not depend on alpha (the bits of a separate map per alpha).
    let mut alpha_layers: Vec<LabelLayer> = bench.alphas.iter().map(|&a| lanes[0].fusion.label_layer(a)).collect();
    let mut noise = if bench.noise_scenes.contains(&position) {
        NoiseLanes::build(ctx, grid, &fusion_config, index)
    } else {
        NoiseLanes::none()
    };

    let mut trajectory = Trajectory::of_scene(scene);
    let mut start_frame = None;
    let batch = renderer.batch_size() as u32;
    for start in (0..bench.frames).step_by(batch as usize) {
        let end = (start + batch).min(bench.frames);
        let poses: Vec<Pose> = (start..end).map(|f| trajectory.pose(f)).collect();
        let t0 = Instant::now();
        let frames = renderer.render_views(&k, &poses, bench.view_spp, seed, TRAJECTORY_VIEW_BASE + start)?;
        let render_ms = t0.elapsed().as_secs_f64() * 1e3 / frames.len() as f64;
        for ((f, pose), frame) in (start..end).zip(&poses).zip(&frames) {
            let n = f + 1;
            lanes[0].result.timings.render_ms.push(render_ms);
            let key = bench.is_keyframe(f);
            let input = FrameInput {
                intrinsics: &k,
                pose,
                depth: &frame.depth,
                rgb: Some(&frame.rgb),
            };
            let mut first_probs = None;
            for (j, lane) in lanes.iter_mut().enumerate() {
                let probs = lane.fuse_frame(bench, frame, &input, key)?;
                if j == 0 {
                    first_probs = probs;
                }
            }
            let first = &mut lanes[0];
            if let Some(p) = &first_probs
                && !alpha_layers.is_empty()
            {
                let t0 = Instant::now();
                first
                    .fusion
                    .integrate_layer_labels(&mut alpha_layers, &input, p)
                    .map_err(fusion_error)?;
                first
                    .result
                    .timings
                    .alpha_layers_ms
                    .push(t0.elapsed().as_secs_f64() * 1e3);
            }
            if !noise.is_empty() {
                let (inputs_ms, lanes_ms) =
                    noise.step(ctx, &renderer.tracer, &k, f, pose, frame, key, first_probs.as_deref())?;
                let timings = &mut first.result.timings;
                timings.noise_inputs_ms.extend(inputs_ms);
                timings.noise_lanes_ms.push(lanes_ms);
            }
            // Every pair's geometry is the first's: one start frame.
            if start_frame.is_none() && first.fusion.observed_fraction() >= bench.start_coverage {
                start_frame = Some(n);
            }
            for (j, lane) in lanes.iter_mut().enumerate() {
                lane.result.start_frame = start_frame;
                lane.evaluate(bench, n, &truth, j == 0 && figure_dir.is_some())?;
            }
            progress.inc(1);
        }
    }
    finish_scene(ctx, lanes, &alpha_layers, &noise, &truth, figure_dir, wall)
}

/// The alpha and noise lanes' final scores, the figure and the wall time.
fn finish_scene(
    ctx: &RunContext,
    mut lanes: Vec<PairLane>,
    alpha_layers: &[LabelLayer],
    noise: &NoiseLanes,
    truth: &Truth,
    figure_dir: Option<&Path>,
    wall: Instant,
) -> Result<Vec<SceneResult>> {
    let first = &lanes[0];
    let obs: Vec<bool> = first.fusion.states().iter().map(|s| s.observed()).collect();
    let alpha: Vec<AlphaResult> = alpha_layers
        .iter()
        .map(|layer| {
            let labels = unlabelled_as_none(first.fusion.layer_labels(layer), |v| layer.log_posterior(v));
            AlphaResult {
                alpha: layer.alpha,
                score: score(truth.labels, &labels, &obs, truth.away),
            }
        })
        .collect();
    let (noise_results, noise_scoring_s) = if noise.is_empty() {
        (Vec::new(), 0.0)
    } else {
        let t0 = Instant::now();
        (noise.finish(ctx, truth, &lanes)?, t0.elapsed().as_secs_f64())
    };
    if let Some(dir) = figure_dir {
        let (rows, cols) = (first.fusion.grid.rows as usize, first.fusion.grid.cols as usize);
        write_figure(dir, truth.labels, rows, cols, &first.figure_rows)?;
    }
    let first = &mut lanes[0].result;
    first.alpha = alpha;
    first.noise = noise_results;
    first.timings.noise_scoring_s = noise_scoring_s;
    first.timings.wall_s = wall.elapsed().as_secs_f64();
    Ok(lanes.into_iter().map(|l| l.result).collect())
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
