//! The hybrid's pooling weights fitted on validation scenes.
//!
//! A bench run with `[bench] split = "val"` writes, for each scene and
//! pair, the final map's evidence on every 16th vertex that is observed
//! (`hybrid_features[.PAIR].npy`: ground truth, label frames, the
//! view-based log-posterior and the map network's probabilities). The fit
//! reads only those files and the run's results.json, which says which
//! split they come from: a run on test scenes is refused, so the weights
//! never see a test scene.
//!
//! The labels are chosen first: the temper τ and the weight ratio w / a
//! that maximise the mean per-scene mIoU over a grid (ties to the earlier
//! point). Then the confidence: one common scale of both weights that
//! minimises the negative log-likelihood of the ground truth (it leaves
//! the labels as they are).

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::calibration::Reliability;
use super::results::Results;
use crate::assets::Split;
use crate::classes::NUM_CLASSES;
use crate::error::{Error, Result};
use crate::fusion::HeightMapFusion;
use crate::fusion::pooling::Pooling;
use crate::fusion::semantic::argmax;
use crate::io::{IoError, json, npy};
use crate::mathf::expf;
use crate::metrics::Confusion;

/// Every this many vertices (in row-major order) enters the features.
pub const FEATURE_STRIDE: usize = 16;
/// Columns of a feature row: truth, label frames, L (4), m (4).
pub const FEATURE_COLUMNS: usize = 2 + 2 * NUM_CLASSES;

/// Temper values of the grid.
const TEMPERS: [f64; 5] = [0.0, 0.25, 0.5, 0.75, 1.0];

/// Map-to-view weight ratios of the grid (None: the map alone).
fn ratios() -> Vec<Option<f64>> {
    let mut r = vec![Some(0.0)];
    r.extend((-4..=10).map(|k| Some(2f64.powi(k))));
    r.push(None);
    r
}

/// A fit of the pooling, with what it was fitted on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HybridFit {
    /// Version of the record.
    pub format_version: u32,
    /// The weights.
    pub pooling: Pooling,
    /// The data it was fitted on.
    pub fitted_on: FittedOn,
    /// Its figures on that data.
    pub validation: FitFigures,
}

/// What a fit read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FittedOn {
    /// The bench folder, as given.
    pub bench: String,
    /// Its split (always `val`).
    pub split: Split,
    /// Its scene indices.
    pub scenes: Vec<u32>,
    /// Frames of each scene (the features are the last frame's).
    pub frames: u32,
    /// The pair's name.
    pub pair: String,
    /// SHA-256 of the pair's view network.
    pub view_sha256: String,
    /// SHA-256 of the pair's map network.
    pub map_sha256: String,
    /// The map probabilities pooled: `tiled` (exact) or `window`.
    pub map_probabilities: String,
    /// Every this many vertices entered.
    pub vertex_stride: usize,
    /// Vertices over all scenes.
    pub vertices: usize,
}

/// A fit's figures on its own (validation) vertices.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitFigures {
    /// Mean per-scene mIoU of the fitted pooling.
    pub miou: f64,
    /// The same of view-based labels.
    pub view_miou: f64,
    /// The same of the map network's labels.
    pub map_miou: f64,
    /// Mean negative log-likelihood of the ground truth (nats per vertex).
    pub nll: f64,
    /// Expected calibration error of the fitted probabilities (15 bins).
    pub ece: Option<f64>,
    /// Every grid point's mean per-scene mIoU.
    pub grid: Vec<GridPoint>,
}

/// One point of the grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridPoint {
    /// τ.
    pub temper: f64,
    /// w / a (None: the map alone).
    pub map_to_view: Option<f64>,
    /// Mean per-scene mIoU.
    pub miou: f64,
}

/// One vertex of the features.
#[derive(Clone, Copy)]
struct Vertex {
    truth: u8,
    frames: u32,
    log_post: [f32; NUM_CLASSES],
    map: [f32; NUM_CLASSES],
}

/// The fit's features of a final map: one row per entering vertex
/// ([`FEATURE_COLUMNS`] values; shape (rows, columns) in the npy file).
pub fn fit_features(fusion: &HeightMapFusion, map_probs: &[f32], truth: &[u8]) -> Vec<f32> {
    let n = truth.len();
    let mut out = Vec::new();
    for v in (0..n).step_by(FEATURE_STRIDE) {
        let m: [f32; NUM_CLASSES] = std::array::from_fn(|c| map_probs[c * n + v]);
        if !fusion.states()[v].observed() || usize::from(truth[v]) >= NUM_CLASSES || !m.iter().all(|p| p.is_finite()) {
            continue;
        }
        out.push(f32::from(truth[v]));
        out.push(fusion.label_frames(v) as f32);
        out.extend_from_slice(fusion.log_posterior(v));
        out.extend_from_slice(&m);
    }
    out
}

/// The features file of pair `k` (named `name`) in a scene folder.
pub fn features_file(k: usize, name: &str) -> String {
    super::pair_file("hybrid_features", "npy", k, name)
}

fn read_features(path: &Path) -> Result<Vec<Vertex>> {
    let (shape, data) = npy::read_f32(path)?;
    if shape.len() != 2 || shape[1] != FEATURE_COLUMNS as u64 {
        return Err(IoError::new(path, format!("has shape {shape:?}, not (rows, {FEATURE_COLUMNS})")).into());
    }
    Ok(data
        .chunks_exact(FEATURE_COLUMNS)
        .map(|r| Vertex {
            truth: r[0] as u8,
            frames: r[1] as u32,
            log_post: std::array::from_fn(|c| r[2 + c]),
            map: std::array::from_fn(|c| r[2 + NUM_CLASSES + c]),
        })
        .collect())
}

/// The pooling of a grid point at weight scale `scale`.
fn pooling_at(temper: f64, ratio: Option<f64>, scale: f64) -> Pooling {
    match ratio {
        Some(r) => Pooling {
            view_weight: scale,
            temper,
            map_weight: scale * r,
        },
        None => Pooling {
            view_weight: 0.0,
            temper,
            map_weight: scale,
        },
    }
}

/// Mean per-scene mIoU of labels `label_of` gives.
fn mean_miou(scenes: &[Vec<Vertex>], label_of: &(dyn Fn(&Vertex) -> u8 + Sync)) -> f64 {
    let per_scene: Vec<f64> = scenes
        .par_iter()
        .map(|s| {
            let mut c = Confusion::default();
            for v in s {
                c.add(v.truth, label_of(v));
            }
            c.miou_present()
        })
        .collect();
    per_scene.iter().sum::<f64>() / per_scene.len().max(1) as f64
}

/// Mean negative log-likelihood of the truth under `pooling`.
fn mean_nll(scenes: &[Vec<Vertex>], pooling: &Pooling) -> f64 {
    let per_scene: Vec<(f64, usize)> = scenes
        .par_iter()
        .map(|s| {
            let sum: f64 = s
                .iter()
                .map(|v| -f64::from(pooling.log_pool(&v.log_post, v.frames, &v.map)[usize::from(v.truth)]))
                .sum();
            (sum, s.len())
        })
        .collect();
    let (sum, n) = per_scene.iter().fold((0.0, 0), |(a, n), (b, m)| (a + b, n + m));
    sum / n.max(1) as f64
}

/// Fits the pooling on the features of pair `pair` (default: the first
/// pair `methods` combines) of the validation bench in `bench_dir`.
pub fn fit(bench_dir: &Path, pair: Option<&str>) -> Result<HybridFit> {
    let results_path = bench_dir.join("results.json");
    let results: Results = json::read(&results_path)?;
    if results.bench.split != Split::Val {
        return Err(Error::Usage(format!(
            "{}: ran on the {} split; the hybrid is fitted on validation scenes only ([bench] split = \"val\")",
            results_path.display(),
            results.bench.split.name()
        )));
    }
    let name = pair.unwrap_or(&results.methods_over[0]);
    let (k, info) = results
        .model_pairs
        .iter()
        .enumerate()
        .find(|(_, p)| p.info.name == name)
        .ok_or_else(|| Error::Usage(format!("{}: has no pair \"{name}\"", results_path.display())))?;
    let scenes: Vec<Vec<Vertex>> = results
        .scenes
        .iter()
        .map(|s| read_features(&super::scene_dir(bench_dir, s.index).join(features_file(k, name))))
        .collect::<Result<_>>()?;
    let grid: Vec<GridPoint> = TEMPERS
        .iter()
        .flat_map(|&temper| ratios().into_iter().map(move |r| (temper, r)))
        .map(|(temper, ratio)| {
            let p = pooling_at(temper, ratio, 1.0);
            GridPoint {
                temper,
                map_to_view: ratio,
                miou: mean_miou(&scenes, &|v| argmax(&p.log_pool(&v.log_post, v.frames, &v.map))),
            }
        })
        .collect();
    let best = grid.iter().fold(&grid[0], |b, g| if g.miou > b.miou { g } else { b });
    // The scale: 2^(k/4) from 1/256 to 16, the lowest NLL (ties to the smaller).
    let quarter_powers = [
        1.0,
        std::f64::consts::SQRT_2.sqrt(),
        std::f64::consts::SQRT_2,
        std::f64::consts::SQRT_2 * std::f64::consts::SQRT_2.sqrt(),
    ];
    let scale = (-32i32..=16)
        .map(|k| 2f64.powi(k.div_euclid(4)) * quarter_powers[k.rem_euclid(4) as usize])
        .map(|s| (s, mean_nll(&scenes, &pooling_at(best.temper, best.map_to_view, s))))
        .fold((1.0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
    let pooling = pooling_at(best.temper, best.map_to_view, scale.0);
    let mut reliability = Reliability::default();
    for v in scenes.iter().flatten() {
        let q = pooling.log_pool(&v.log_post, v.frames, &v.map);
        let label = argmax(&q);
        reliability.add(expf(q[usize::from(label)]), label == v.truth);
    }
    Ok(HybridFit {
        format_version: 1,
        pooling,
        fitted_on: FittedOn {
            bench: bench_dir.display().to_string(),
            split: results.bench.split,
            scenes: results.scenes.iter().map(|s| s.index).collect(),
            frames: results.bench.frames,
            pair: name.to_string(),
            view_sha256: info.info.view.sha256.clone(),
            map_sha256: info.info.map.sha256.clone(),
            map_probabilities: if results.bench.map_tiled { "tiled" } else { "window" }.to_string(),
            vertex_stride: FEATURE_STRIDE,
            vertices: scenes.iter().map(Vec::len).sum(),
        },
        validation: FitFigures {
            miou: best.miou,
            view_miou: mean_miou(&scenes, &|v| argmax(&v.log_post)),
            map_miou: mean_miou(&scenes, &|v| argmax(&v.map)),
            nll: scale.1,
            ece: reliability.ece(),
            grid,
        },
    })
}

/// Reads a fit for a pair whose networks have these hashes; a fit of other
/// networks, or not on validation, is refused naming the file.
pub fn load_fit(path: &Path, view_sha256: &str, map_sha256: &str) -> Result<HybridFit> {
    let fit: HybridFit = json::read(path)?;
    let f = &fit.fitted_on;
    let problem = if f.split != Split::Val {
        Some(format!("was fitted on the {} split, not val", f.split.name()))
    } else if f.view_sha256 != view_sha256 || f.map_sha256 != map_sha256 {
        Some("was fitted for other networks than the pair's (view or map SHA-256 differs)".to_string())
    } else {
        None
    };
    match problem {
        Some(p) => Err(IoError::new(path, p).into()),
        None => Ok(fit),
    }
}
