//! results.json: the per-scene results combined into the comparison —
//! final mIoU per method with intervals, curves over frames and over
//! compute time, paired differences, Tables I and II, the alpha and noise
//! studies — and the CSV files beside it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::calibration::{CalibrationEce, calibration_over};
use super::noise_study::noise_study;
pub use super::noise_study::{NoiseCell, NoiseStudy, Robustness, SensorRow};
use super::pairs::PairInfo;
use super::protocol::BenchConfig;
use super::runner::{CurvePoint, SceneResult, Score};
use super::stats::{Estimate, bootstrap, mean, paired_difference, quantile, two_level_bootstrap};
use crate::classes::{CLASS_NAMES, NUM_CLASSES};
use crate::config::Config;
use crate::error::Result;
use crate::io::write_atomic;
use crate::metrics::Confusion;

/// The seed's Table I (test IoU: mean, surface, remote, keyboard, plane).
pub const SEED_TABLE_I_VIEW: [f64; 5] = [0.95, 0.99, 0.89, 0.74, 0.51];
/// The seed's Table I for the map network (as [`SEED_TABLE_I_VIEW`]).
pub const SEED_TABLE_I_MAP: [f64; 5] = [0.93, 0.99, 0.68, 0.91, 0.78];
/// The seed's Table II (GPU, ms per frame) and map labelling time (s).
pub const SEED_TABLE_II_MS: [(&str, f64); 4] = [
    ("data loading", 6.13),
    ("reconstruction", 1.78),
    ("semantic segmentation (1 forward pass)", 77.0),
    ("semantic fusion", 31.05),
];
/// The seed's time to label one map (seconds, GPU).
pub const SEED_MAP_LABEL_S: f64 = 8.3;
/// The seed's final mIoU at 1000 frames (view-based, map-based).
pub const SEED_FINAL: [f64; 2] = [0.889, 0.922];

/// Where the run happened (timings depend on it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// The CPU model (from /proc/cpuinfo).
    pub cpu_model: String,
    /// Worker threads.
    pub threads: usize,
    /// The renderer (`cpu` or `gpu`).
    pub backend: String,
}

impl Machine {
    /// This machine, with `backend` rendering.
    pub fn here(backend: &str) -> Machine {
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|m| m.trim().to_string())
            })
            .unwrap_or_else(|| std::env::consts::ARCH.to_string());
        Machine {
            cpu_model,
            threads: rayon::current_num_threads(),
            backend: backend.to_string(),
        }
    }
}

/// A method's mean curve point over the scenes scored at `frames`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurveMean {
    /// Frames fused.
    pub frames: u32,
    /// Mean mIoU over the scenes.
    pub mean: f64,
    /// Its 95 % bootstrap interval.
    pub ci: [f64; 2],
    /// Scenes in the mean.
    pub n: usize,
    /// Mean compute time so far over the same scenes (seconds; varies by run).
    pub compute_s: f64,
}

/// One method over all scenes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodResult {
    /// Mean over scenes of the final per-scene mIoU (all vertices).
    pub final_miou: f64,
    /// Its 95 % bootstrap interval over scenes.
    pub final_miou_ci: [f64; 2],
    /// mIoU of the confusion pooled over scenes (docs/conventions.md's figure).
    pub final_miou_pooled: f64,
    /// Final mIoU over observed vertices only.
    pub final_miou_observed: Estimate,
    /// Final mIoU over observed vertices more than 2 cells from a label boundary.
    pub final_miou_interior: Estimate,
    /// Mean of the final per-class IoU over the scenes whose ground truth has the class.
    pub final_iou: [Option<f64>; NUM_CLASSES],
    /// Mean mIoU over frames.
    pub curve: Vec<CurveMean>,
}

/// A paired difference of final mIoU over scenes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Difference {
    /// What is compared ("map − view", ...).
    pub name: String,
    /// The paired difference over scenes.
    #[serde(flatten)]
    pub estimate: Estimate,
    /// What its interval resamples: "scenes" (one network pair), or
    /// "seeds_and_scenes" (matched pairs, then scenes: the two-level bootstrap).
    pub interval_over: IntervalOver,
}

/// What a difference's interval resamples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntervalOver {
    /// The scenes of one network pair.
    Scenes,
    /// Matched pairs (training seeds), then scenes.
    SeedsAndScenes,
}

/// The methods' results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Methods {
    /// View-based labelling.
    pub view: MethodResult,
    /// Map-based labelling, the seed's sliding window.
    pub map_window: MethodResult,
    /// Map-based labelling, exact tiles (when the protocol runs it).
    pub map_tiled: Option<MethodResult>,
    /// The hybrid.
    pub hybrid: MethodResult,
    /// The oracle: per vertex whichever of view-based and map-based
    /// (tiled) is right (an upper bound; when the protocol runs tiles).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oracle: Option<MethodResult>,
}

/// One network's row of Table I.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableIRow {
    /// Which network.
    pub network: String,
    /// Its mIoU.
    pub miou: f64,
    /// Per-class IoU.
    pub iou: [Option<f64>; NUM_CLASSES],
    /// The seed's figures: mean, surface, remote, keyboard, plane.
    pub seed: [f64; 5],
    /// What was counted.
    pub source: String,
}

/// One row of Table II.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimingRow {
    /// The step timed.
    pub name: String,
    /// Median time (ms).
    pub median_ms: Option<f64>,
    /// 90th percentile (ms).
    pub p90_ms: Option<f64>,
    /// Timed samples.
    pub samples: usize,
    /// The seed's figure (ms, GPU), where it gives one.
    pub seed_ms: Option<f64>,
}

/// The seed's Table II: computation per frame and per map labelling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableII {
    /// Per-frame steps.
    pub per_frame: Vec<TimingRow>,
    /// One map labelling (sliding window / tiled / hybrid pass), ms.
    pub map_labelling: Vec<TimingRow>,
    /// Median over scenes of the time spent labelling the map during a run (s).
    pub map_labelling_per_run_s: Option<f64>,
    /// The seed's map labelling time (s).
    pub seed_map_label_s: f64,
    /// Where it was measured.
    pub machine: Machine,
}

/// Final scores at one label decay rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlphaRow {
    /// The decay rate (1/m).
    pub alpha: f64,
    /// Final mIoU over all vertices.
    pub miou_all: Estimate,
    /// Final mIoU over observed vertices.
    pub miou_observed: Estimate,
}

/// Per-scene final figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneSummary {
    /// Index in the test split.
    pub index: u32,
    /// The scene's seed.
    pub seed: u64,
    /// Frame at which map-based labelling started (None: never reached; labelled at the end).
    pub start_frame: Option<u32>,
    /// Observed fraction after the last frame.
    pub final_coverage: f64,
    /// View-based final mIoU.
    pub view: f64,
    /// Map-based (sliding window) final mIoU.
    pub map_window: f64,
    /// Map-based (tiled) final mIoU.
    pub map_tiled: Option<f64>,
    /// Hybrid final mIoU.
    pub hybrid: f64,
}

/// One model pair's results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairResult {
    /// Its name, networks and budgets.
    #[serde(flatten)]
    pub info: PairInfo,
    /// Its methods (intervals over scenes).
    pub methods: Methods,
    /// Its paired differences (intervals over scenes).
    pub differences: Vec<Difference>,
    /// Its methods' calibration on the final maps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_ece: Option<CalibrationEce>,
    /// Its Table I.
    pub table_i: Vec<TableIRow>,
}

/// One pair's per-scene results, as [`combine`] takes them.
pub struct PairRun {
    /// Its name, networks and budgets.
    pub info: PairInfo,
    /// Its scenes, in scene-list order (every pair has the same list).
    pub scenes: Vec<SceneResult>,
    /// Table I measured elsewhere (`bench --data`), else from the scenes.
    pub table_i: Option<Vec<TableIRow>>,
}

/// results.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// Version of results.json.
    pub format_version: u32,
    /// The viewmap version that wrote it.
    pub tool_version: String,
    /// The scene and rendering configuration.
    pub config: Config,
    /// The protocol.
    pub bench: BenchConfig,
    /// Every model pair: its networks and budgets, its own methods and
    /// differences (intervals over its scenes) and its Table I.
    pub model_pairs: Vec<PairResult>,
    /// The pairs `methods` and `differences` combine: every matched pair
    /// (the first pair when none is matched).
    pub methods_over: Vec<String>,
    /// Where it ran.
    pub machine: Machine,
    /// Per scene (the mean over the pairs of `methods_over`).
    pub scenes: Vec<SceneSummary>,
    /// Scenes whose map never reached the start coverage (labelled once at the last frame).
    pub scenes_not_started: Vec<u32>,
    /// Per method, over the pairs of `methods_over` (intervals over
    /// training seeds and scenes when they are several).
    pub methods: Methods,
    /// Paired differences between methods, likewise.
    pub differences: Vec<Difference>,
    /// The methods' calibration on the final maps, likewise (None for
    /// results measured before it was).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_ece: Option<CalibrationEce>,
    /// Mean over scenes of the hybrid passes' admitted fraction (of all
    /// vertices), first pair.
    pub hybrid_admitted: Vec<CurveMean>,
    /// The seed's Table I, measured (the first pair of `methods_over`).
    pub table_i: Vec<TableIRow>,
    /// The seed's Table II, measured.
    pub table_ii: TableII,
    /// The alpha study (first pair).
    pub alpha: Vec<AlphaRow>,
    /// The noise study, first pair (None: the protocol has none).
    pub noise: Option<NoiseStudy>,
    /// The findings, written from the numbers.
    pub findings: Vec<String>,
    /// Wall time of the scenes (sum, seconds; varies by run).
    pub wall_s: f64,
}

fn final_score(curve: &[CurvePoint]) -> &Score {
    &curve.last().expect("every method is scored at the last frame").score
}

fn estimate(values: &[f64], bench: &BenchConfig, tag: u64) -> Estimate {
    bootstrap(values, bench.bootstrap_resamples, bench.seed ^ tag).unwrap_or(NAN_ESTIMATE)
}

const NAN_ESTIMATE: Estimate = Estimate {
    mean: f64::NAN,
    ci: [f64::NAN, f64::NAN],
    n: 0,
    clusters: None,
};

/// The mean of per-(pair, scene) values with its interval: over scenes
/// for one pair, over pairs then scenes (the two-level bootstrap) for
/// several; pairs scored on different scene counts pool their values.
fn estimate_over_pairs(values: &[Vec<f64>], bench: &BenchConfig, tag: u64) -> Estimate {
    match values {
        [one] => estimate(one, bench, tag),
        _ if values.iter().all(|v| v.len() == values[0].len()) => {
            two_level_bootstrap(values, bench.bootstrap_resamples, bench.seed ^ tag).unwrap_or(NAN_ESTIMATE)
        }
        _ => estimate(&values.concat(), bench, tag),
    }
}

/// What an interval of [`estimate_over_pairs`] resamples.
fn interval_over(pairs: usize) -> IntervalOver {
    if pairs > 1 {
        IntervalOver::SeedsAndScenes
    } else {
        IntervalOver::Scenes
    }
}

/// A method's curve of one pair.
type CurveOf = fn(&SceneResult) -> &[CurvePoint];

/// One method over the scenes of every pair in `runs`.
fn method_result(runs: &[&[SceneResult]], bench: &BenchConfig, curve_of: CurveOf) -> MethodResult {
    let per_pair = |f: &dyn Fn(&Score) -> f64| -> Vec<Vec<f64>> {
        runs.iter()
            .map(|scenes| scenes.iter().map(|s| f(final_score(curve_of(s)))).collect())
            .collect()
    };
    let e = estimate_over_pairs(&per_pair(&|s| s.miou_all), bench, 1);
    let finals: Vec<&Score> = runs
        .iter()
        .flat_map(|r| r.iter())
        .map(|s| final_score(curve_of(s)))
        .collect();
    let mut pooled = Confusion::default();
    for s in &finals {
        pooled.merge(&s.confusion_all);
    }
    // Per class over the scenes that have the class (an absent class's IoU
    // is 0 or undefined, whatever the method does on the others).
    let final_iou = std::array::from_fn(|c| {
        let v: Vec<f64> = finals
            .iter()
            .filter(|s| s.confusion_all.counts[c].iter().sum::<u64>() > 0)
            .filter_map(|s| s.iou_all[c])
            .collect();
        mean(&v)
    });
    MethodResult {
        final_miou: e.mean,
        final_miou_ci: e.ci,
        final_miou_pooled: pooled.miou(),
        final_miou_observed: estimate_over_pairs(&per_pair(&|s| s.miou_observed), bench, 3),
        final_miou_interior: estimate_over_pairs(&per_pair(&|s| s.miou_interior), bench, 4),
        final_iou,
        curve: mean_curve(runs, bench, curve_of),
    }
}

/// The mean curve over the pairs' scenes scored at each frame count.
fn mean_curve(runs: &[&[SceneResult]], bench: &BenchConfig, curve_of: CurveOf) -> Vec<CurveMean> {
    let mut frames: Vec<u32> = runs
        .iter()
        .flat_map(|r| r.iter())
        .flat_map(|s| curve_of(s).iter().map(|p| p.frames))
        .collect();
    frames.sort_unstable();
    frames.dedup();
    frames
        .iter()
        .map(|&f| {
            let points: Vec<Vec<&CurvePoint>> = runs
                .iter()
                .map(|r| {
                    r.iter()
                        .filter_map(|s| curve_of(s).iter().find(|p| p.frames == f))
                        .collect()
                })
                .collect();
            let v: Vec<Vec<f64>> = points
                .iter()
                .map(|p| p.iter().map(|p| p.score.miou_all).collect())
                .collect();
            let t: Vec<f64> = points.iter().flatten().map(|p| p.compute_s).collect();
            let e = estimate_over_pairs(&v, bench, 2 + u64::from(f));
            CurveMean {
                frames: f,
                mean: e.mean,
                ci: e.ci,
                n: e.n,
                compute_s: mean(&t).unwrap_or(0.0),
            }
        })
        .collect()
}

fn timing_row(name: &str, values: Vec<f64>, seed_ms: Option<f64>) -> TimingRow {
    TimingRow {
        name: name.to_string(),
        median_ms: quantile(&values, 0.5),
        p90_ms: quantile(&values, 0.9),
        samples: values.len(),
        seed_ms,
    }
}

fn table_i_row(network: &str, c: &Confusion, seed: [f64; 5], source: &str) -> TableIRow {
    TableIRow {
        network: network.to_string(),
        miou: c.miou(),
        iou: c.iou(),
        seed,
        source: source.to_string(),
    }
}

/// Every method and the paired differences over the pairs in `runs`.
fn methods_and_differences(runs: &[&[SceneResult]], bench: &BenchConfig) -> (Methods, Vec<Difference>) {
    let view = method_result(runs, bench, |s| &s.view);
    let map_window = method_result(runs, bench, |s| &s.map_window);
    let map_tiled = bench.map_tiled.then(|| method_result(runs, bench, |s| &s.map_tiled));
    let hybrid = method_result(runs, bench, |s| &s.hybrid);
    // Per pair, per scene.
    let finals =
        |f: &dyn Fn(&SceneResult) -> f64| -> Vec<Vec<f64>> { runs.iter().map(|r| r.iter().map(f).collect()).collect() };
    let last = |f: CurveOf| move |s: &SceneResult| final_score(f(s)).miou_all;
    let (v, mw, h) = (
        finals(&last(|s| &s.view)),
        finals(&last(|s| &s.map_window)),
        finals(&last(|s| &s.hybrid)),
    );
    let diff = |name: &str, a: &[Vec<f64>], b: &[Vec<f64>], tag: u64| {
        let d: Vec<Vec<f64>> = a
            .iter()
            .zip(b)
            .map(|(x, y)| x.iter().zip(y).map(|(x, y)| x - y).collect())
            .collect();
        let estimate = match (a, b) {
            ([a], [b]) => {
                paired_difference(a, b, bench.bootstrap_resamples, bench.seed ^ tag).expect("at least one scene")
            }
            _ => estimate_over_pairs(&d, bench, tag),
        };
        Difference {
            name: name.to_string(),
            estimate,
            interval_over: interval_over(runs.len()),
        }
    };
    let mut differences = vec![diff("map_window - view", &mw, &v, 11)];
    if bench.map_tiled {
        let mt = finals(&last(|s| &s.map_tiled));
        differences.push(diff("map_tiled - view", &mt, &v, 12));
        differences.push(diff("map_tiled - map_window", &mt, &mw, 13));
    }
    // What each method loses at object contours: interior minus observed mIoU.
    let contour = |f: CurveOf| {
        finals(&move |s: &SceneResult| {
            let sc = final_score(f(s));
            sc.miou_interior - sc.miou_observed
        })
    };
    differences.push(diff(
        "contour loss map_window - view",
        &contour(|s| &s.map_window),
        &contour(|s| &s.view),
        15,
    ));
    let (best_name, best) = if map_window.final_miou >= view.final_miou {
        ("map_window", &mw)
    } else {
        ("view", &v)
    };
    differences.push(diff(&format!("hybrid - {best_name}"), &h, best, 14));
    let best_single = best_single_per_pair(
        &v,
        &finals(&last(if bench.map_tiled {
            |s| &s.map_tiled
        } else {
            |s| &s.map_window
        })),
    );
    differences.push(diff("hybrid - best single", &h, &best_single, 16));
    let has_oracle = runs.iter().flat_map(|r| r.iter()).all(|s| !s.oracle.is_empty());
    let oracle = has_oracle.then(|| {
        differences.push(diff(
            "oracle - best single",
            &finals(&last(|s| &s.oracle)),
            &best_single,
            17,
        ));
        method_result(runs, bench, |s| &s.oracle)
    });
    let methods = Methods {
        view,
        map_window,
        map_tiled,
        hybrid,
        oracle,
    };
    (methods, differences)
}

/// Per pair, the per-scene finals of whichever of view-based (`view`) and
/// map-based (`map`) has the higher mean over that pair's scenes.
fn best_single_per_pair(view: &[Vec<f64>], map: &[Vec<f64>]) -> Vec<Vec<f64>> {
    view.iter()
        .zip(map)
        .map(|(v, m)| {
            let better = if mean(m) > mean(v) { m } else { v };
            better.clone()
        })
        .collect()
}

/// Per-scene finals: the mean over the pairs in `runs`.
fn scene_summaries(runs: &[&[SceneResult]], bench: &BenchConfig) -> Vec<SceneSummary> {
    let mean_of =
        |i: usize, f: CurveOf| runs.iter().map(|r| final_score(f(&r[i])).miou_all).sum::<f64>() / runs.len() as f64;
    runs[0]
        .iter()
        .enumerate()
        .map(|(i, s)| SceneSummary {
            index: s.index,
            seed: s.seed,
            start_frame: s.start_frame,
            final_coverage: s.coverage.last().map_or(0.0, |c| c.1),
            view: mean_of(i, |s| &s.view),
            map_window: mean_of(i, |s| &s.map_window),
            map_tiled: bench.map_tiled.then(|| mean_of(i, |s| &s.map_tiled)),
            hybrid: mean_of(i, |s| &s.hybrid),
        })
        .collect()
}

/// The mean admitted fraction of the hybrid passes over scenes.
fn hybrid_admitted(scenes: &[SceneResult], bench: &BenchConfig) -> Vec<CurveMean> {
    let mut pass_frames: Vec<u32> = scenes
        .iter()
        .flat_map(|s| s.hybrid_passes.iter().map(|p| p.frames))
        .collect();
    pass_frames.sort_unstable();
    pass_frames.dedup();
    pass_frames
        .iter()
        .map(|&f| {
            let v: Vec<f64> = scenes
                .iter()
                .filter_map(|s| s.hybrid_passes.iter().find(|p| p.frames == f))
                .map(|p| p.admitted_fraction)
                .collect();
            let e = estimate(&v, bench, 20 + u64::from(f));
            CurveMean {
                frames: f,
                mean: e.mean,
                ci: e.ci,
                n: e.n,
                compute_s: 0.0,
            }
        })
        .collect()
}

/// Table I from the scenes: the keyframes against their rendered labels,
/// the final window labelling against the truth.
fn table_i_of(scenes: &[SceneResult]) -> Vec<TableIRow> {
    let mut cv = Confusion::default();
    let mut cm = Confusion::default();
    for s in scenes {
        cv.merge(&s.table_i_view);
        cm.merge(&s.table_i_map);
    }
    vec![
        table_i_row(
            "view",
            &cv,
            SEED_TABLE_I_VIEW,
            "the bench's keyframes against their rendered labels",
        ),
        table_i_row(
            "map",
            &cm,
            SEED_TABLE_I_MAP,
            "the final sliding-window labelling of the fused maps, observed vertices",
        ),
    ]
}

/// Table II from every pair's timings (the frames are rendered once, so
/// rendering samples only the first pair's).
fn table_ii(runs: &[PairRun], machine: &Machine) -> TableII {
    let all = || runs.iter().flat_map(|r| r.scenes.iter());
    let gather = |f: fn(&SceneResult) -> &Vec<f64>| -> Vec<f64> { all().flat_map(|s| f(s).clone()).collect() };
    let seed_ms = |i: usize| Some(SEED_TABLE_II_MS[i].1);
    TableII {
        per_frame: vec![
            timing_row("rendering", gather(|s| &s.timings.render_ms), None),
            timing_row("reconstruction", gather(|s| &s.timings.reconstruction_ms), seed_ms(1)),
            timing_row(
                "semantic segmentation (1 forward pass)",
                gather(|s| &s.timings.segmentation_ms),
                seed_ms(2),
            ),
            timing_row("semantic fusion", gather(|s| &s.timings.semantic_fusion_ms), seed_ms(3)),
        ],
        map_labelling: vec![
            timing_row(
                "map labelling, sliding window",
                gather(|s| &s.timings.map_window_ms),
                Some(SEED_MAP_LABEL_S * 1e3),
            ),
            timing_row("map labelling, tiled", gather(|s| &s.timings.map_tiled_ms), None),
            timing_row(
                "hybrid pass (labelling + admission)",
                gather(|s| &s.timings.hybrid_pass_ms),
                None,
            ),
        ],
        map_labelling_per_run_s: quantile(
            &all()
                .map(|s| s.timings.map_window_ms.iter().sum::<f64>() / 1e3)
                .collect::<Vec<_>>(),
            0.5,
        ),
        seed_map_label_s: SEED_MAP_LABEL_S,
        machine: machine.clone(),
    }
}

fn alpha_rows(scenes: &[SceneResult], bench: &BenchConfig) -> Vec<AlphaRow> {
    bench
        .alphas
        .iter()
        .enumerate()
        .map(|(i, &a)| {
            let pick = |f: fn(&Score) -> f64| -> Vec<f64> { scenes.iter().map(|s| f(&s.alpha[i].score)).collect() };
            AlphaRow {
                alpha: a,
                miou_all: estimate(&pick(|s| s.miou_all), bench, 30 + i as u64),
                miou_observed: estimate(&pick(|s| s.miou_observed), bench, 40 + i as u64),
            }
        })
        .collect()
}

/// Combines every pair's per-scene results (the first pair's also hold
/// the alpha and noise studies and the rendering times).
pub fn combine(runs: &[PairRun], config: &Config, bench: &BenchConfig, machine: Machine) -> Results {
    assert!(!runs.is_empty(), "a model set has at least one pair");
    let matched: Vec<usize> = (0..runs.len()).filter(|&i| runs[i].info.matched).collect();
    let over = if matched.is_empty() { vec![0] } else { matched };
    let top: Vec<&[SceneResult]> = over.iter().map(|&i| &runs[i].scenes[..]).collect();
    let (methods, differences) = methods_and_differences(&top, bench);
    let model_pairs = runs
        .iter()
        .map(|r| {
            let (methods, differences) = methods_and_differences(&[&r.scenes[..]], bench);
            PairResult {
                info: r.info.clone(),
                methods,
                differences,
                calibration_ece: calibration_over(&[&r.scenes[..]], |v, tag| estimate_over_pairs(v, bench, tag)),
                table_i: r.table_i.clone().unwrap_or_else(|| table_i_of(&r.scenes)),
            }
        })
        .collect::<Vec<_>>();
    let first = &runs[0].scenes;
    let mut results = Results {
        format_version: 2,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        config: config.clone(),
        bench: bench.clone(),
        methods_over: over.iter().map(|&i| runs[i].info.name.clone()).collect(),
        table_i: model_pairs[over[0]].table_i.clone(),
        model_pairs,
        table_ii: table_ii(runs, &machine),
        machine,
        scenes: scene_summaries(&top, bench),
        scenes_not_started: first
            .iter()
            .filter(|s| s.start_frame.is_none())
            .map(|s| s.index)
            .collect(),
        methods,
        differences,
        calibration_ece: calibration_over(&top, |v, tag| estimate_over_pairs(v, bench, tag)),
        hybrid_admitted: hybrid_admitted(first, bench),
        alpha: alpha_rows(first, bench),
        noise: noise_study(first, bench),
        findings: Vec::new(),
        wall_s: runs.iter().flat_map(|r| &r.scenes).map(|s| s.timings.wall_s).sum(),
    };
    results.findings = super::report::findings(&results);
    results
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x}"))
}

/// A text field of a CSV row, quoted as RFC 4180 asks when it holds a
/// comma, a quote or a line break (step names such as "map labelling,
/// tiled" do).
fn csv_text(s: &str) -> std::borrow::Cow<'_, str> {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\"")).into()
    } else {
        s.into()
    }
}

fn write_csv(path: &Path, header: &str, rows: impl IntoIterator<Item = String>) -> Result<()> {
    let mut text = String::from(header);
    text.push('\n');
    for r in rows {
        text.push_str(&r);
        text.push('\n');
    }
    Ok(write_atomic(path, text.as_bytes())?)
}

/// One CSV per curve and table into `dir`.
pub fn write_csvs(dir: &Path, r: &Results) -> Result<()> {
    let m = &r.methods;
    let mut curves = vec![("view", &m.view), ("map_window", &m.map_window), ("hybrid", &m.hybrid)];
    if let Some(t) = &m.map_tiled {
        curves.push(("map_tiled", t));
    }
    if let Some(o) = &m.oracle {
        curves.push(("oracle", o));
    }
    for (name, method) in curves.iter().copied() {
        write_csv(
            &dir.join(format!("curve_{name}.csv")),
            "frames,mean_miou,ci_lo,ci_hi,n,compute_s",
            method.curve.iter().map(|p| {
                format!(
                    "{},{},{},{},{},{}",
                    p.frames, p.mean, p.ci[0], p.ci[1], p.n, p.compute_s
                )
            }),
        )?;
    }
    write_csv(
        &dir.join("final.csv"),
        "method,final_miou,ci_lo,ci_hi,pooled_miou,observed_miou,interior_miou",
        curves.into_iter().map(|(n, x)| {
            format!(
                "{n},{},{},{},{},{},{}",
                x.final_miou,
                x.final_miou_ci[0],
                x.final_miou_ci[1],
                x.final_miou_pooled,
                x.final_miou_observed.mean,
                x.final_miou_interior.mean
            )
        }),
    )?;
    write_csv(
        &dir.join("scenes.csv"),
        "index,seed,start_frame,final_coverage,view,map_window,map_tiled,hybrid",
        r.scenes.iter().map(|s| {
            format!(
                "{},{},{},{},{},{},{},{}",
                s.index,
                s.seed,
                s.start_frame.map_or(String::new(), |f| f.to_string()),
                s.final_coverage,
                s.view,
                s.map_window,
                opt(s.map_tiled),
                s.hybrid
            )
        }),
    )?;
    write_csv(
        &dir.join("differences.csv"),
        "difference,mean,ci_lo,ci_hi,n,interval_over",
        r.differences.iter().map(|d| {
            let over = match d.interval_over {
                IntervalOver::Scenes => "scenes",
                IntervalOver::SeedsAndScenes => "seeds_and_scenes",
            };
            format!(
                "{},{},{},{},{},{over}",
                d.name, d.estimate.mean, d.estimate.ci[0], d.estimate.ci[1], d.estimate.n
            )
        }),
    )?;
    write_csv(
        &dir.join("table_i.csv"),
        &format!(
            "network,miou,{},seed_miou,{}",
            CLASS_NAMES.join(","),
            CLASS_NAMES.map(|c| format!("seed_{c}")).join(",")
        ),
        r.table_i.iter().map(|t| {
            format!(
                "{},{},{},{}",
                csv_text(&t.network),
                t.miou,
                t.iou.map(opt).join(","),
                t.seed.map(|x| x.to_string()).join(",")
            )
        }),
    )?;
    write_csv(
        &dir.join("table_ii.csv"),
        "step,median_ms,p90_ms,samples,seed_ms",
        r.table_ii.per_frame.iter().chain(&r.table_ii.map_labelling).map(|t| {
            format!(
                "{},{},{},{},{}",
                csv_text(&t.name),
                opt(t.median_ms),
                opt(t.p90_ms),
                t.samples,
                opt(t.seed_ms)
            )
        }),
    )?;
    write_csv(
        &dir.join("alpha.csv"),
        "alpha_per_m,miou_all,ci_lo,ci_hi,miou_observed,n",
        r.alpha.iter().map(|a| {
            format!(
                "{},{},{},{},{},{}",
                a.alpha, a.miou_all.mean, a.miou_all.ci[0], a.miou_all.ci[1], a.miou_observed.mean, a.miou_all.n
            )
        }),
    )?;
    write_csv(
        &dir.join("hybrid_admitted.csv"),
        "frames,mean_admitted_fraction,ci_lo,ci_hi,n",
        r.hybrid_admitted
            .iter()
            .map(|p| format!("{},{},{},{},{}", p.frames, p.mean, p.ci[0], p.ci[1], p.n)),
    )?;
    if let Some(n) = &r.noise {
        write_csv(
            &dir.join("noise.csv"),
            "pose_t_m,pose_r_deg,depth_m,view,view_lo,view_hi,map_window,map_lo,map_hi,hybrid,hybrid_lo,hybrid_hi,n",
            n.cells.iter().map(|c| {
                format!(
                    "{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    c.pose_t_m,
                    c.pose_r_deg,
                    c.depth_m,
                    c.view.mean,
                    c.view.ci[0],
                    c.view.ci[1],
                    c.map_window.mean,
                    c.map_window.ci[0],
                    c.map_window.ci[1],
                    c.hybrid.mean,
                    c.hybrid.ci[0],
                    c.hybrid.ci[1],
                    c.view.n
                )
            }),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn csv_text_quotes_as_rfc_4180_asks() {
        assert_eq!(super::csv_text("rendering"), "rendering");
        assert_eq!(super::csv_text("map labelling, tiled"), "\"map labelling, tiled\"");
        assert_eq!(super::csv_text("a \"b\""), "\"a \"\"b\"\"\"");
        assert_eq!(super::csv_text("two\nlines"), "\"two\nlines\"");
    }

    use super::*;
    use crate::bench::protocol::Preset;
    use crate::bench::runner::{NoiseResult, SceneTimings};
    use crate::scene::DepthSensor;

    fn score(miou: f64) -> Score {
        Score {
            miou_all: miou,
            miou_observed: miou,
            miou_interior: miou,
            iou_all: [Some(miou); NUM_CLASSES],
            confusion_all: Confusion::default(),
        }
    }

    fn point(frames: u32, miou: f64) -> CurvePoint {
        CurvePoint {
            frames,
            score: score(miou),
            compute_s: f64::from(frames),
        }
    }

    /// A scene whose final view / map / hybrid mIoU are given, and whose
    /// noise cells drop view-based by `view_drop` (pose) and map-based by
    /// `map_drop` (pose); depth the other way round.
    fn scene(index: u32, view: f64, map: f64, hybrid: f64, view_drop: f64, map_drop: f64) -> SceneResult {
        let cell = |p: f64, d: f64, dv: f64, dm: f64| NoiseResult {
            pair: None,
            pose_t_m: p,
            pose_r_deg: 0.0,
            depth_m: d,
            sensor: None,
            sensor_aware: false,
            seed_index: 0,
            view: score(view - dv),
            map_window: score(map - dm),
            hybrid: score(hybrid - dv.min(dm)),
        };
        SceneResult {
            format_version: 1,
            pair: "p".into(),
            index,
            position: index,
            seed: 0,
            frames: 100,
            start_frame: Some(60),
            coverage: vec![(100, 1.0)],
            view: vec![point(50, view - 0.1), point(100, view)],
            map_window: vec![point(100, map)],
            map_tiled: vec![point(100, map)],
            hybrid: vec![point(50, view - 0.1), point(100, hybrid)],
            hybrid_passes: Vec::new(),
            oracle: Vec::new(),
            calibration: None,
            fit_features: None,
            table_i_view: Confusion::default(),
            table_i_map: Confusion::default(),
            alpha: Vec::new(),
            noise: vec![
                cell(0.0, 0.0, 0.0, 0.0),
                cell(0.01, 0.0, view_drop, map_drop),
                cell(0.0, 0.01, map_drop, view_drop),
            ],
            timings: SceneTimings::default(),
        }
    }

    fn combine_scenes(scenes: &[SceneResult]) -> Results {
        combine_with(scenes, Vec::new())
    }

    /// `combine` on a 100-frame protocol with one pose and one depth level
    /// (and `depth_sensors`).
    fn combine_with(scenes: &[SceneResult], depth_sensors: Vec<DepthSensor>) -> Results {
        let runs = [PairRun {
            info: pair_info("p", false),
            scenes: scenes.to_vec(),
            table_i: None,
        }];
        combine(&runs, &Config::default(), &test_bench(depth_sensors), test_machine())
    }

    /// A 100-frame protocol with one pose and one depth level (and `depth_sensors`).
    fn test_bench(depth_sensors: Vec<DepthSensor>) -> BenchConfig {
        BenchConfig {
            frames: 100,
            alphas: Vec::new(),
            pose_noise_t_m: vec![0.0, 0.01],
            depth_noise_m: vec![0.0, 0.01],
            depth_sensors,
            ..BenchConfig::preset(Preset::Quick)
        }
    }

    fn test_machine() -> Machine {
        Machine {
            cpu_model: "test".into(),
            threads: 1,
            backend: "cpu".into(),
        }
    }

    fn pair_info(name: &str, matched: bool) -> PairInfo {
        let net = || super::super::pairs::NetworkEntry {
            path: format!("{name}.vmnet"),
            sha256: "0".repeat(64),
            budget: super::super::pairs::NetworkBudget {
                parameters: 1,
                flops_per_pass: 1.0,
                steps: 1,
                samples_seen: 8,
                training_scenes: None,
                training_wall_s: 0.0,
                training_seed: 1,
                fine_tuned: false,
                depth_sensor: None,
                splits_seen: None,
                evaluated_on: None,
            },
        };
        PairInfo {
            name: name.into(),
            matched,
            view: net(),
            map: net(),
            hybrid: None,
        }
    }

    /// Pairs' scenes: pair k's view finals are `view[k]`, its map finals
    /// `map[k]` (one per scene).
    fn pair_runs(pairs: &[(&str, bool, &[f64], &[f64])]) -> Vec<PairRun> {
        pairs
            .iter()
            .map(|&(name, matched, view, map)| PairRun {
                info: pair_info(name, matched),
                scenes: view
                    .iter()
                    .zip(map)
                    .enumerate()
                    .map(|(i, (&v, &m))| {
                        let mut sc = scene(i as u32, v, m, v.max(m), 0.05, 0.3);
                        sc.pair = name.into();
                        sc
                    })
                    .collect(),
                table_i: None,
            })
            .collect()
    }

    /// The top level combines the matched pairs only, with intervals over
    /// seeds and scenes (wider than one pair's over scenes when the seeds
    /// disagree); each pair keeps its own figures over its scenes.
    #[test]
    fn matched_pairs_combine_at_the_top_with_a_two_level_interval() {
        let runs = pair_runs(&[
            ("bundled", false, &[0.99, 0.99, 0.99], &[0.10, 0.10, 0.10]),
            ("m1", true, &[0.80, 0.70, 0.90], &[0.90, 0.82, 0.95]),
            ("m2", true, &[0.84, 0.74, 0.94], &[0.86, 0.78, 0.91]),
        ]);
        let r = combine(&runs, &Config::default(), &test_bench(Vec::new()), test_machine());
        assert_eq!(r.format_version, 2);
        assert_eq!(r.methods_over, ["m1", "m2"]);
        let names: Vec<&str> = r.model_pairs.iter().map(|p| p.info.name.as_str()).collect();
        assert_eq!(names, ["bundled", "m1", "m2"]);
        // Means over both matched pairs' scenes (by hand).
        assert!((r.methods.view.final_miou - 4.92 / 6.0).abs() < 1e-12);
        assert!((r.methods.map_window.final_miou - 5.22 / 6.0).abs() < 1e-12);
        let top = &r.differences[0];
        assert_eq!(top.name, "map_window - view");
        assert_eq!(top.interval_over, IntervalOver::SeedsAndScenes);
        assert_eq!(top.estimate.n, 6);
        // Pair m1's differences are +0.10, +0.12, +0.05; m2's +0.02, +0.04, -0.03.
        assert!((top.estimate.mean - 0.30 / 6.0).abs() < 1e-12);
        let m1 = &r.model_pairs[1];
        let d1 = &m1.differences[0];
        assert_eq!(d1.interval_over, IntervalOver::Scenes);
        assert!((d1.estimate.mean - 0.09).abs() < 1e-12);
        assert!((m1.methods.view.final_miou - 0.80).abs() < 1e-12);
        // The seeds disagree, so the two-level interval reaches below m1's
        // smallest scene difference.
        assert!(top.estimate.ci[0] < d1.estimate.ci[0], "{top:?} vs {d1:?}");
        // The unmatched pair keeps its own figures and stays out of the top level.
        let b = &r.model_pairs[0];
        assert!((b.methods.map_window.final_miou - 0.10).abs() < 1e-12);
        // Per-scene summaries are the matched pairs' means.
        assert!((r.scenes[0].view - 0.82).abs() < 1e-12);
        // Without a matched pair the first pair is the top level.
        let r = combine(&runs[..1], &Config::default(), &test_bench(Vec::new()), test_machine());
        assert_eq!(r.methods_over, ["bundled"]);
        assert_eq!(r.differences[0].interval_over, IntervalOver::Scenes);
    }

    /// "hybrid - best single" pairs each pair's hybrid with that pair's
    /// better method (m1: view-based, m2: map-based), the oracle likewise.
    #[test]
    fn the_best_single_method_is_chosen_per_pair() {
        let mut runs = pair_runs(&[
            ("m1", true, &[0.80, 0.90], &[0.70, 0.70]),
            ("m2", true, &[0.60, 0.60], &[0.80, 0.90]),
        ]);
        let finals = [([0.85, 0.90], [0.90, 0.95]), ([0.85, 0.85], [0.90, 0.95])];
        for (run, (hybrid, oracle)) in runs.iter_mut().zip(finals) {
            for (sc, (h, o)) in run.scenes.iter_mut().zip(hybrid.iter().zip(oracle)) {
                *sc.hybrid.last_mut().unwrap() = point(100, *h);
                sc.oracle = vec![point(100, o)];
            }
        }
        let r = combine(&runs, &Config::default(), &test_bench(Vec::new()), test_machine());
        let d = |r: &[Difference], name: &str| r.iter().find(|d| d.name == name).unwrap().estimate;
        // m1: +0.05, 0.00 against view; m2: +0.05, -0.05 against map.
        let hybrid = d(&r.differences, "hybrid - best single");
        assert!((hybrid.mean - 0.05 / 4.0).abs() < 1e-12, "{hybrid:?}");
        assert_eq!(hybrid.n, 4);
        assert!((d(&r.differences, "oracle - best single").mean - 0.075).abs() < 1e-12);
        assert!(d(&r.model_pairs[1].differences, "hybrid - best single").mean.abs() < 1e-12);
        let oracle = r.methods.oracle.as_ref().expect("every scene has an oracle");
        assert!((oracle.final_miou - 0.925).abs() < 1e-12);
    }

    /// A pair trained on a sensor's depth gets its own sensor row after the
    /// first pair's, its drops paired with its own exact-depth run.
    #[test]
    fn a_sensor_trained_pair_has_its_own_row_paired_with_its_own_run() {
        let scenes: Vec<SceneResult> = [(0, 0.80, 0.90), (1, 0.70, 0.82)]
            .iter()
            .map(|&(i, v, m)| {
                let mut sc = scene(i, v, m, 0.9, 0.05, 0.3);
                let zero = sc.noise[0].clone();
                let mut first = zero.clone();
                first.sensor = Some(DepthSensor::D405);
                first.view = score(v - 0.3);
                first.map_window = score(m - 0.02);
                // The sensor-trained pair: 0.05 below the first pair on
                // exact depth, 0.01 below its own exact run on the sensor's.
                let mut own_zero = zero.clone();
                own_zero.pair = Some("d405".into());
                own_zero.view = score(v - 0.05);
                let mut own = own_zero.clone();
                own.sensor = Some(DepthSensor::D405);
                own.view = score(v - 0.06);
                own.map_window = score(m - 0.01);
                sc.noise.extend([first, own_zero, own]);
                sc
            })
            .collect();
        let r = combine_with(&scenes, vec![DepthSensor::D405]);
        let noise = r.noise.as_ref().unwrap();
        let rows: Vec<Option<&str>> = noise.sensors.iter().map(|s| s.pair.as_deref()).collect();
        assert_eq!(rows, [None, Some("d405")]);
        let (first, own) = (&noise.sensors[0], &noise.sensors[1]);
        assert!((first.view_drop.mean - 0.3).abs() < 1e-12);
        assert!((own.view_drop.mean - 0.01).abs() < 1e-12);
        assert!((own.map_drop.mean - 0.01).abs() < 1e-12);
        assert!((own.view.mean - 0.69).abs() < 1e-12);
        // The sensor-trained pair's exact-depth cell stays out of the grid.
        assert!((noise.cells[0].view.mean - 0.75).abs() < 1e-12);
        assert_eq!(noise.cells[0].view.n, 2);
    }

    #[test]
    fn means_intervals_and_pairs_by_hand() {
        let r = combine_scenes(&[
            scene(0, 0.80, 0.90, 0.92, 0.05, 0.3),
            scene(1, 0.70, 0.82, 0.85, 0.06, 0.2),
            scene(2, 0.90, 0.95, 0.96, 0.04, 0.25),
        ]);
        assert!((r.methods.view.final_miou - 0.8).abs() < 1e-12);
        assert!((r.methods.map_window.final_miou - 0.89).abs() < 1e-12);
        let d = &r.differences[0];
        assert_eq!(d.name, "map_window - view");
        assert!((d.estimate.mean - 0.09).abs() < 1e-12);
        // Differences 0.10, 0.12, 0.05: the interval lies within them.
        assert!(d.estimate.ci[0] >= 0.05 - 1e-12 && d.estimate.ci[1] <= 0.12 + 1e-12);
        // The view curve at 50 frames averages three scenes; the map curve starts later.
        assert_eq!(r.methods.view.curve[0].frames, 50);
        assert_eq!(r.methods.view.curve[0].n, 3);
        assert!((r.methods.view.curve[0].mean - 0.7).abs() < 1e-12);
        assert_eq!(r.methods.map_window.curve.len(), 1);
        let pose = r.noise.as_ref().unwrap().pose.as_ref().unwrap();
        assert!((pose.view_drop.mean - 0.05).abs() < 1e-12);
        assert!((pose.map_drop.mean - 0.25).abs() < 1e-12);
    }

    #[test]
    fn sensor_rows_pair_each_model_with_exact_depth() {
        // Structured light costs view-based 0.1 and map-based 0.02 on every
        // scene; the grid's cells are left out of the sensor row and vice versa.
        let scenes: Vec<SceneResult> = [(0, 0.80, 0.90), (1, 0.70, 0.82)]
            .iter()
            .map(|&(i, v, m)| {
                let mut sc = scene(i, v, m, 0.9, 0.05, 0.3);
                let mut cell = sc.noise[0].clone();
                cell.sensor = Some(DepthSensor::StructuredLight);
                cell.view = score(v - 0.1);
                cell.map_window = score(m - 0.02);
                sc.noise.push(cell);
                sc
            })
            .collect();
        let r = combine_with(&scenes, vec![DepthSensor::StructuredLight]);
        let noise = r.noise.as_ref().unwrap();
        let row = &noise.sensors[0];
        assert_eq!(row.sensor, DepthSensor::StructuredLight);
        assert!((row.view.mean - 0.65).abs() < 1e-12);
        assert!((row.view_drop.mean - 0.1).abs() < 1e-12);
        assert!((row.map_drop.mean - 0.02).abs() < 1e-12);
        assert!((row.map_minus_view_drop.as_ref().unwrap().mean + 0.08).abs() < 1e-12);
        // The grid's depth cell still pairs only with grid cells.
        assert!((noise.depth.as_ref().unwrap().view_drop.mean - 0.3).abs() < 1e-12);
        assert_eq!(noise.cells.iter().map(|c| c.view.n).max(), Some(2));
    }

    /// The opt-in sensor-aware lanes make a row of their own after their
    /// preset's plain row (none for a generic model), each paired with
    /// exact depth.
    #[test]
    fn sensor_aware_lanes_make_their_own_row() {
        let scenes: Vec<SceneResult> = [(0, 0.80, 0.90), (1, 0.70, 0.82)]
            .iter()
            .map(|&(i, v, m)| {
                let mut sc = scene(i, v, m, 0.9, 0.05, 0.3);
                let zero = sc.noise[0].clone();
                for (sensor, aware, cost) in [
                    (DepthSensor::Tof, false, 0.2),
                    (DepthSensor::D405, false, 0.1),
                    (DepthSensor::D405, true, 0.04),
                ] {
                    let mut cell = zero.clone();
                    cell.sensor = Some(sensor);
                    cell.sensor_aware = aware;
                    cell.view = score(v - cost);
                    cell.map_window = score(m - cost / 2.0);
                    sc.noise.push(cell);
                }
                sc
            })
            .collect();
        let r = {
            let mut b = combine_with(&scenes, vec![DepthSensor::Tof, DepthSensor::D405]);
            // combine_with's bench has the row off: the lanes are ignored.
            assert_eq!(b.noise.as_ref().unwrap().sensors.len(), 2);
            b.bench.sensor_aware_fusion = true;
            b.noise = noise_study(&scenes, &b.bench);
            b
        };
        let rows = &r.noise.as_ref().unwrap().sensors;
        let keys: Vec<_> = rows.iter().map(|r| (r.sensor, r.sensor_aware)).collect();
        assert_eq!(
            keys,
            vec![
                (DepthSensor::Tof, false),
                (DepthSensor::D405, false),
                (DepthSensor::D405, true)
            ]
        );
        for (row, cost) in rows.iter().zip([0.2, 0.1, 0.04]) {
            assert!((row.view_drop.mean - cost).abs() < 1e-12, "{row:?}");
            assert!((row.map_drop.mean - cost / 2.0).abs() < 1e-12);
            assert_eq!(row.view.n, 2);
        }
    }

    #[test]
    fn findings_follow_the_numbers() {
        // Map better, view more robust to pose noise, view worse with depth
        // noise, hybrid better than both: the seed's story.
        let seedlike = combine_scenes(&[
            scene(0, 0.80, 0.90, 0.95, 0.05, 0.3),
            scene(1, 0.70, 0.82, 0.88, 0.06, 0.2),
            scene(2, 0.90, 0.95, 0.99, 0.04, 0.25),
            scene(3, 0.85, 0.91, 0.93, 0.05, 0.22),
            scene(4, 0.75, 0.86, 0.90, 0.07, 0.28),
        ]);
        let f = seedlike.findings.join("\n");
        assert!(f.contains("Without noise, map-based beats view-based"), "{f}");
        assert!(
            f.contains("view-based is more robust to pose noise than map-based"),
            "{f}"
        );
        assert!(
            f.contains("view-based degrades faster with depth noise than map-based"),
            "{f}"
        );
        assert!(f.contains("the hybrid beats both single methods"), "{f}");
        // Flip every input: every sentence flips.
        let flipped = combine_scenes(&[
            scene(0, 0.90, 0.80, 0.70, 0.3, 0.05),
            scene(1, 0.82, 0.70, 0.60, 0.2, 0.06),
            scene(2, 0.95, 0.90, 0.80, 0.25, 0.04),
            scene(3, 0.91, 0.85, 0.83, 0.22, 0.05),
            scene(4, 0.86, 0.75, 0.71, 0.28, 0.07),
        ]);
        let f = flipped.findings.join("\n");
        assert!(f.contains("Without noise, view-based beats map-based"), "{f}");
        assert!(
            f.contains("map-based is more robust to pose noise than view-based"),
            "{f}"
        );
        assert!(
            f.contains("map-based degrades faster with depth noise than view-based"),
            "{f}"
        );
        assert!(f.contains("the hybrid does not beat the better single method"), "{f}");
        assert!(
            f.contains("hybrid − view"),
            "the better single method is view-based here: {f}"
        );
        // Mixed signs: cannot be told apart.
        let mixed = combine_scenes(&[
            scene(0, 0.80, 0.90, 0.85, 0.1, 0.1),
            scene(1, 0.90, 0.80, 0.85, 0.1, 0.1),
            scene(2, 0.80, 0.90, 0.85, 0.1, 0.1),
            scene(3, 0.90, 0.80, 0.85, 0.1, 0.1),
            scene(4, 0.85, 0.86, 0.85, 0.1, 0.1),
        ]);
        let f = mixed.findings.join("\n");
        assert!(f.contains("cannot be told apart"), "{f}");
        // Below five scenes no finding has a verdict, only its numbers.
        let few = combine_scenes(&[
            scene(0, 0.80, 0.90, 0.95, 0.05, 0.3),
            scene(1, 0.70, 0.82, 0.88, 0.06, 0.2),
        ]);
        for line in few.findings.iter().filter(|l| !l.starts_with("Pose noise: not")) {
            if line.contains(" − ") {
                assert!(
                    line.contains("too few scenes for a conclusion (2; a finding needs 5)"),
                    "{line}"
                );
                assert!(!line.contains("beats") && !line.contains("more robust to"), "{line}");
            }
        }
        // The report prints the findings and the numbers as results.json holds them.
        let md = crate::bench::report::markdown(&seedlike);
        assert!(md.contains("## Findings") && md.contains("0.888"), "{md}");
    }

    #[test]
    fn a_tiny_clear_difference_is_printed_and_called_no_measurable_difference() {
        // The hybrid above view-based by 0.00005-0.00007 in every scene (the
        // paper preset's case): no measurable difference, though its
        // interval excludes zero, and the numbers show it, not "0.000
        // [0.000, 0.000]".
        let tiny = combine_scenes(&[
            scene(0, 0.970, 0.90, 0.97005, 0.1, 0.1),
            scene(1, 0.960, 0.91, 0.96006, 0.1, 0.1),
            scene(2, 0.980, 0.92, 0.98007, 0.1, 0.1),
            scene(3, 0.970, 0.91, 0.97006, 0.1, 0.1),
            scene(4, 0.960, 0.90, 0.96006, 0.1, 0.1),
        ]);
        let f = tiny.findings.join("\n");
        assert!(
            f.contains("Hybrid: no measurable difference (under 0.001 mIoU)") && !f.contains("hybrid beats"),
            "{f}"
        );
        assert!(f.contains("hybrid − view 0.00006 [0.00005, 0.00007]"), "{f}");
        let hybrid = tiny.findings.iter().find(|l| l.starts_with("Hybrid:")).unwrap();
        assert!(!hybrid.contains("0.000 [0.000, 0.000]"), "{hybrid}");
    }
}
