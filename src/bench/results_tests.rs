//! Tests of results.rs: the combination of per-scene results.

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
