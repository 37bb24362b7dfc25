//! results.json: the per-scene results combined into the comparison —
//! final mIoU per method with intervals, curves over frames and over
//! compute time, paired differences, Tables I and II, the alpha and noise
//! studies — and the CSV files beside it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::protocol::BenchConfig;
use super::runner::{CurvePoint, SceneResult, Score};
use super::stats::{Estimate, bootstrap, cluster_bootstrap, mean, paired_difference, quantile};
use crate::classes::{CLASS_NAMES, NUM_CLASSES};
use crate::config::Config;
use crate::error::Result;
use crate::io::write_atomic;
use crate::metrics::Confusion;
use crate::scene::DepthSensor;
use crate::settings::is_default;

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

/// The networks used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// The view network's path.
    pub view: String,
    /// Its SHA-256.
    pub view_sha256: String,
    /// The map network's path.
    pub map: String,
    /// Its SHA-256.
    pub map_sha256: String,
    /// The view network's training budget (absent in results written before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub view_budget: Option<super::pairs::NetworkBudget>,
    /// The map network's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_budget: Option<super::pairs::NetworkBudget>,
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

/// A noise cell: per method the mean over (scene, seed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseCell {
    /// Pose noise: translation standard deviation per axis (metres).
    pub pose_t_m: f64,
    /// Pose noise: rotation standard deviation per axis (degrees).
    pub pose_r_deg: f64,
    /// Depth noise standard deviation (metres).
    pub depth_m: f64,
    /// View-based final mIoU.
    pub view: Estimate,
    /// Map-based (sliding window) final mIoU.
    pub map_window: Estimate,
    /// Hybrid final mIoU.
    pub hybrid: Estimate,
}

/// Paired drops of final mIoU from no noise to the largest level of one noise kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Robustness {
    /// The largest level (metres).
    pub level_m: f64,
    /// View-based drop (paired over scenes and seeds).
    pub view_drop: Estimate,
    /// Map-based drop.
    pub map_drop: Estimate,
    /// Hybrid drop.
    pub hybrid_drop: Estimate,
    /// Map drop minus view drop: > 0 means view-based is more robust.
    pub map_minus_view_drop: Estimate,
}

/// The pose and depth noise study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseStudy {
    /// The scenes it ran on.
    pub scenes: Vec<u32>,
    /// Noise seeds per scene.
    pub seeds: u32,
    /// Pose translation noise levels (metres).
    pub pose_noise_t_m: Vec<f64>,
    /// Rotation noise per metre of translation noise (degrees per metre).
    pub pose_rotation_deg_per_m: f64,
    /// Depth noise levels (metres).
    pub depth_noise_m: Vec<f64>,
    /// Every cell of the grid.
    pub cells: Vec<NoiseCell>,
    /// From no noise to the largest pose noise.
    pub pose: Option<Robustness>,
    /// From no noise to the largest depth noise.
    pub depth: Option<Robustness>,
    /// The sensor study, one row per model (empty: none ran).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sensors: Vec<SensorRow>,
}

/// One depth sensor model of the sensor study: final mIoU per method and
/// the paired drops from exact depth (same scenes, exact poses).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorRow {
    /// The model.
    pub sensor: DepthSensor,
    /// Fused with the preset's published sigma(z) (`[bench]
    /// sensor_aware_fusion`) rather than `[fusion]`'s fixed terms.
    #[serde(default, skip_serializing_if = "is_default")]
    pub sensor_aware: bool,
    /// View-based final mIoU.
    pub view: Estimate,
    /// Map-based (sliding window) final mIoU.
    pub map_window: Estimate,
    /// Hybrid final mIoU.
    pub hybrid: Estimate,
    /// View-based drop from exact depth.
    pub view_drop: Estimate,
    /// Map-based drop.
    pub map_drop: Estimate,
    /// Hybrid drop.
    pub hybrid_drop: Estimate,
    /// Map drop minus view drop: > 0 means view-based is more robust.
    pub map_minus_view_drop: Option<Estimate>,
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
    /// The networks.
    pub models: ModelInfo,
    /// Where it ran.
    pub machine: Machine,
    /// Per scene.
    pub scenes: Vec<SceneSummary>,
    /// Scenes whose map never reached the start coverage (labelled once at the last frame).
    pub scenes_not_started: Vec<u32>,
    /// Per method.
    pub methods: Methods,
    /// Paired differences between methods.
    pub differences: Vec<Difference>,
    /// Mean over scenes of the hybrid passes' admitted fraction (of all vertices).
    pub hybrid_admitted: Vec<CurveMean>,
    /// The seed's Table I, measured.
    pub table_i: Vec<TableIRow>,
    /// The seed's Table II, measured.
    pub table_ii: TableII,
    /// The alpha study.
    pub alpha: Vec<AlphaRow>,
    /// The noise study (None: the protocol has none).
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
    bootstrap(values, bench.bootstrap_resamples, bench.seed ^ tag).unwrap_or(Estimate {
        mean: f64::NAN,
        ci: [f64::NAN, f64::NAN],
        n: 0,
        clusters: None,
    })
}

fn method_result(
    scenes: &[SceneResult],
    bench: &BenchConfig,
    curve_of: fn(&SceneResult) -> &[CurvePoint],
) -> MethodResult {
    let finals: Vec<&Score> = scenes.iter().map(|s| final_score(curve_of(s))).collect();
    let all: Vec<f64> = finals.iter().map(|s| s.miou_all).collect();
    let e = estimate(&all, bench, 1);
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
    let mut frames: Vec<u32> = scenes
        .iter()
        .flat_map(|s| curve_of(s).iter().map(|p| p.frames))
        .collect();
    frames.sort_unstable();
    frames.dedup();
    let curve = frames
        .iter()
        .map(|&f| {
            let points: Vec<&CurvePoint> = scenes
                .iter()
                .filter_map(|s| curve_of(s).iter().find(|p| p.frames == f))
                .collect();
            let v: Vec<f64> = points.iter().map(|p| p.score.miou_all).collect();
            let t: Vec<f64> = points.iter().map(|p| p.compute_s).collect();
            let e = estimate(&v, bench, 2 + u64::from(f));
            CurveMean {
                frames: f,
                mean: e.mean,
                ci: e.ci,
                n: e.n,
                compute_s: mean(&t).unwrap_or(0.0),
            }
        })
        .collect();
    MethodResult {
        final_miou: e.mean,
        final_miou_ci: e.ci,
        final_miou_pooled: pooled.miou(),
        final_miou_observed: estimate(&finals.iter().map(|s| s.miou_observed).collect::<Vec<_>>(), bench, 3),
        final_miou_interior: estimate(&finals.iter().map(|s| s.miou_interior).collect::<Vec<_>>(), bench, 4),
        final_iou,
        curve,
    }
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

/// Combines the per-scene results (in scene-list order).
pub fn combine(
    scenes: &[SceneResult],
    config: &Config,
    bench: &BenchConfig,
    models: ModelInfo,
    machine: Machine,
    table_i_override: Option<Vec<TableIRow>>,
) -> Results {
    let view = method_result(scenes, bench, |s| &s.view);
    let map_window = method_result(scenes, bench, |s| &s.map_window);
    let map_tiled = bench.map_tiled.then(|| method_result(scenes, bench, |s| &s.map_tiled));
    let hybrid = method_result(scenes, bench, |s| &s.hybrid);
    let finals = |f: fn(&SceneResult) -> &[CurvePoint]| -> Vec<f64> {
        scenes.iter().map(|s| final_score(f(s)).miou_all).collect()
    };
    let (v, mw, h) = (finals(|s| &s.view), finals(|s| &s.map_window), finals(|s| &s.hybrid));
    let diff = |name: &str, a: &[f64], b: &[f64], tag: u64| Difference {
        name: name.to_string(),
        estimate: paired_difference(a, b, bench.bootstrap_resamples, bench.seed ^ tag).expect("at least one scene"),
        interval_over: IntervalOver::Scenes,
    };
    let mut differences = vec![diff("map_window - view", &mw, &v, 11)];
    if bench.map_tiled {
        let mt = finals(|s| &s.map_tiled);
        differences.push(diff("map_tiled - view", &mt, &v, 12));
        differences.push(diff("map_tiled - map_window", &mt, &mw, 13));
    }
    // What each method loses at object contours: interior minus observed mIoU.
    let contour = |f: fn(&SceneResult) -> &[CurvePoint]| -> Vec<f64> {
        scenes
            .iter()
            .map(|s| {
                let sc = final_score(f(s));
                sc.miou_interior - sc.miou_observed
            })
            .collect()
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

    let summaries = scenes
        .iter()
        .map(|s| SceneSummary {
            index: s.index,
            seed: s.seed,
            start_frame: s.start_frame,
            final_coverage: s.coverage.last().map_or(0.0, |c| c.1),
            view: final_score(&s.view).miou_all,
            map_window: final_score(&s.map_window).miou_all,
            map_tiled: bench.map_tiled.then(|| final_score(&s.map_tiled).miou_all),
            hybrid: final_score(&s.hybrid).miou_all,
        })
        .collect();
    let mut pass_frames: Vec<u32> = scenes
        .iter()
        .flat_map(|s| s.hybrid_passes.iter().map(|p| p.frames))
        .collect();
    pass_frames.sort_unstable();
    pass_frames.dedup();
    let hybrid_admitted = pass_frames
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
        .collect();

    let table_i = table_i_override.unwrap_or_else(|| {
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
    });

    let gather = |f: fn(&SceneResult) -> &Vec<f64>| -> Vec<f64> { scenes.iter().flat_map(|s| f(s).clone()).collect() };
    let seed_ms = |i: usize| Some(SEED_TABLE_II_MS[i].1);
    let table_ii = TableII {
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
            &scenes
                .iter()
                .map(|s| s.timings.map_window_ms.iter().sum::<f64>() / 1e3)
                .collect::<Vec<_>>(),
            0.5,
        ),
        seed_map_label_s: SEED_MAP_LABEL_S,
        machine: machine.clone(),
    };

    let alpha = bench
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
        .collect();

    let noise = noise_study(scenes, bench);
    let mut results = Results {
        format_version: 1,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        config: config.clone(),
        bench: bench.clone(),
        models,
        machine,
        scenes: summaries,
        scenes_not_started: scenes
            .iter()
            .filter(|s| s.start_frame.is_none())
            .map(|s| s.index)
            .collect(),
        methods: Methods {
            view,
            map_window,
            map_tiled,
            hybrid,
        },
        differences,
        hybrid_admitted,
        table_i,
        table_ii,
        alpha,
        noise,
        findings: Vec::new(),
        wall_s: scenes.iter().map(|s| s.timings.wall_s).sum(),
    };
    results.findings = super::report::findings(&results);
    results
}

/// A noise-study sample: (scene, noise seed, value).
type NoiseSample = (u32, u32, f64);

/// The values grouped by scene (in order of first appearance): the
/// clusters of the noise study's bootstrap, each scene with all its seeds.
fn by_scene(samples: &[NoiseSample]) -> Vec<Vec<f64>> {
    let mut scenes: Vec<u32> = Vec::new();
    let mut groups: Vec<Vec<f64>> = Vec::new();
    for &(scene, _, v) in samples {
        match scenes.iter().position(|&s| s == scene) {
            Some(i) => groups[i].push(v),
            None => {
                scenes.push(scene);
                groups.push(vec![v]);
            }
        }
    }
    groups
}

/// The mean of noise-study samples with its interval over scenes as
/// clusters (NaN when there are none).
fn cluster_estimate(samples: &[NoiseSample], bench: &BenchConfig, tag: u64) -> Estimate {
    cluster_bootstrap(&by_scene(samples), bench.bootstrap_resamples, bench.seed ^ tag).unwrap_or(Estimate {
        mean: f64::NAN,
        ci: [f64::NAN, f64::NAN],
        n: 0,
        clusters: None,
    })
}

/// a − b of two paired sample lists (same scenes and seeds, in order).
fn sample_difference(a: &[NoiseSample], b: &[NoiseSample]) -> Vec<NoiseSample> {
    a.iter().zip(b).map(|(x, y)| (x.0, x.1, x.2 - y.2)).collect()
}

fn noise_study(scenes: &[SceneResult], bench: &BenchConfig) -> Option<NoiseStudy> {
    let noisy: Vec<&SceneResult> = scenes.iter().filter(|s| !s.noise.is_empty()).collect();
    if noisy.is_empty() {
        return None;
    }
    type Pick = fn(&super::runner::NoiseResult) -> f64;
    let picks: [Pick; 3] = [|c| c.view.miou_all, |c| c.map_window.miou_all, |c| c.hybrid.miou_all];
    // Samples of a cell (a grid cell, or a sensor with no pose or depth
    // noise): one per (scene, seed); the noise-free cell once per scene.
    let samples_of = |p: f64, d: f64, sensor: Option<(DepthSensor, bool)>, pick: Pick| -> Vec<NoiseSample> {
        noisy
            .iter()
            .flat_map(|s| {
                s.noise
                    .iter()
                    .filter(move |c| {
                        c.pose_t_m == p && c.depth_m == d && c.sensor.map(|m| (m, c.sensor_aware)) == sensor
                    })
                    .map(move |c| (s.index, c.seed_index, pick(c)))
            })
            .collect()
    };
    let samples = |p: f64, d: f64, pick: Pick| samples_of(p, d, None, pick);
    // Paired drops: the scene's zero-noise score minus each (scene, seed) score.
    let drops = |noisy_samples: Vec<NoiseSample>, pick: Pick| -> Vec<NoiseSample> {
        let zero = samples(0.0, 0.0, pick);
        noisy_samples
            .iter()
            .filter_map(|&(scene, seed, v)| zero.iter().find(|z| z.0 == scene).map(|z| (scene, seed, z.2 - v)))
            .collect()
    };
    let mut cells = Vec::new();
    for (di, &d) in bench.depth_noise_m.iter().enumerate() {
        for (pi, &p) in bench.pose_noise_t_m.iter().enumerate() {
            let tag = 100 + (di * 64 + pi) as u64 * 4;
            let est = |k: usize| cluster_estimate(&samples(p, d, picks[k]), bench, tag + k as u64);
            cells.push(NoiseCell {
                pose_t_m: p,
                pose_r_deg: p * bench.pose_rotation_deg_per_m,
                depth_m: d,
                view: est(0),
                map_window: est(1),
                hybrid: est(2),
            });
        }
    }
    // Paired drops: zero-noise score of the scene minus the noisy (scene, seed) score.
    let robustness = |p: f64, d: f64, level: f64, tag: u64| -> Option<Robustness> {
        if level == 0.0 {
            return None;
        }
        let drops = |pick: Pick| drops(samples(p, d, pick), pick);
        let (dv, dm, dh) = (drops(picks[0]), drops(picks[1]), drops(picks[2]));
        let difference = sample_difference(&dm, &dv);
        Some(Robustness {
            level_m: level,
            view_drop: cluster_estimate(&dv, bench, tag),
            map_drop: cluster_estimate(&dm, bench, tag + 1),
            hybrid_drop: cluster_estimate(&dh, bench, tag + 2),
            map_minus_view_drop: cluster_bootstrap(
                &by_scene(&difference),
                bench.bootstrap_resamples,
                bench.seed ^ (tag + 3),
            )?,
        })
    };
    // One row per model, and the opt-in sensor-aware row after each preset's.
    let rows = bench.depth_sensors.iter().enumerate().flat_map(|(i, &sensor)| {
        let aware = bench.sensor_aware_fusion && sensor.is_preset();
        [(i, sensor, false)]
            .into_iter()
            .chain(aware.then_some((i, sensor, true)))
    });
    let sensors = rows
        .map(|(i, sensor, sensor_aware)| {
            // Bootstrap streams apart from the grid's (100 + 4 per cell).
            let tag = 10_000 + 8 * i as u64 + if sensor_aware { 5_000 } else { 0 };
            let of = |pick: Pick| samples_of(0.0, 0.0, Some((sensor, sensor_aware)), pick);
            let finals = |k: usize| cluster_estimate(&of(picks[k]), bench, tag + k as u64);
            let (dv, dm, dh) = (
                drops(of(picks[0]), picks[0]),
                drops(of(picks[1]), picks[1]),
                drops(of(picks[2]), picks[2]),
            );
            SensorRow {
                sensor,
                sensor_aware,
                view: finals(0),
                map_window: finals(1),
                hybrid: finals(2),
                view_drop: cluster_estimate(&dv, bench, tag + 3),
                map_drop: cluster_estimate(&dm, bench, tag + 4),
                hybrid_drop: cluster_estimate(&dh, bench, tag + 5),
                map_minus_view_drop: cluster_bootstrap(
                    &by_scene(&sample_difference(&dm, &dv)),
                    bench.bootstrap_resamples,
                    bench.seed ^ (tag + 6),
                ),
            }
        })
        .collect();
    let pmax = *bench.pose_noise_t_m.last().expect("validated non-empty");
    let dmax = *bench.depth_noise_m.last().expect("validated non-empty");
    Some(NoiseStudy {
        scenes: noisy.iter().map(|s| s.index).collect(),
        seeds: bench.noise_seeds,
        pose_noise_t_m: bench.pose_noise_t_m.clone(),
        pose_rotation_deg_per_m: bench.pose_rotation_deg_per_m,
        depth_noise_m: bench.depth_noise_m.clone(),
        cells,
        pose: robustness(pmax, 0.0, pmax, 500),
        depth: robustness(0.0, dmax, dmax, 600),
        sensors,
    })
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
    for (name, method) in curves {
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
        [("view", &m.view), ("map_window", &m.map_window), ("hybrid", &m.hybrid)]
            .into_iter()
            .chain(m.map_tiled.as_ref().map(|t| ("map_tiled", t)))
            .map(|(n, x)| {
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
        let bench = BenchConfig {
            frames: 100,
            alphas: Vec::new(),
            pose_noise_t_m: vec![0.0, 0.01],
            depth_noise_m: vec![0.0, 0.01],
            depth_sensors,
            ..BenchConfig::preset(Preset::Quick)
        };
        let models = ModelInfo {
            view: "v".into(),
            view_sha256: "0".repeat(64),
            map: "m".into(),
            map_sha256: "0".repeat(64),
            view_budget: None,
            map_budget: None,
        };
        let machine = Machine {
            cpu_model: "test".into(),
            threads: 1,
            backend: "cpu".into(),
        };
        combine(scenes, &Config::default(), &bench, models, machine, None)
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
