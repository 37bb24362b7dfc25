//! results.json: the per-scene results combined into the comparison —
//! final mIoU per method with intervals, curves over frames and over
//! compute time, paired differences, Tables I and II, the alpha and noise
//! studies — and its schema (the CSV files beside it: `csv.rs`).

use serde::{Deserialize, Serialize};

use super::calibration::{CalibrationEce, calibration_over};
use super::noise_study::noise_study;
pub use super::noise_study::{NoiseCell, NoiseStudy, Robustness, SensorRow};
use super::pairs::PairInfo;
use super::protocol::BenchConfig;
use super::runner::{CurvePoint, SceneResult, Score};
use super::stats::{Estimate, bootstrap, mean, paired_difference, quantile, two_level_bootstrap};
use crate::classes::NUM_CLASSES;
use crate::config::Config;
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

#[cfg(test)]
#[path = "results_tests.rs"]
mod tests;
