//! report.md and its `## Findings`: sentences written from the measured
//! numbers and their intervals (never from expectations), so flipping the
//! inputs flips the sentences.

use std::fmt::Write as _;

use super::pairs::NetworkBudget;
use super::results::{Difference, MethodResult, NoiseStudy, Results, Robustness, SEED_FINAL, SensorRow, TimingRow};
use super::stats::{Estimate, Sign};
use crate::assets::Split;
use crate::classes::CLASS_NAMES;
use crate::scene::DepthSensor;

fn f3(x: f64) -> String {
    format!("{x:.3}")
}

fn ci(c: [f64; 2]) -> String {
    ci_decimals(c, 3)
}

fn ci_decimals(c: [f64; 2], decimals: usize) -> String {
    format!("[{:.decimals$}, {:.decimals$}]", c[0], c[1])
}

/// Decimals to print an estimate with: three, or more (up to six) when its
/// interval clearly excludes zero yet the bound nearest zero would print
/// as 0.000 — a verdict of "beats" must not stand beside "0.000 [0.000,
/// 0.000]".
fn decimals(e: &Estimate) -> usize {
    let nearest_zero = match e.sign() {
        Sign::Positive => e.ci[0],
        Sign::Negative => -e.ci[1],
        Sign::Unclear => return 3,
    };
    (3..6)
        .find(|&d| nearest_zero * 10f64.powi(d as i32) >= 1.0)
        .unwrap_or(6)
}

fn est(e: &Estimate) -> String {
    est_decimals(e, decimals(e))
}

fn est_decimals(e: &Estimate, d: usize) -> String {
    format!("{:.d$} {}", e.mean, ci_decimals(e.ci, d))
}

/// An estimate called negligible (its interval inside ±0.001): printed
/// with the decimals that show both bounds under 0.001, so the sentence
/// does not say "under 0.001" beside a printed 0.001.
fn est_negligible(e: &Estimate) -> String {
    let widest = e.ci[0].abs().max(e.ci[1].abs());
    let shows_under = |d: usize| (widest * 10f64.powi(d as i32)).round() < NEGLIGIBLE_MIOU * 10f64.powi(d as i32);
    let d = (decimals(e)..6).find(|&d| shows_under(d)).unwrap_or(6);
    est_decimals(e, d)
}

/// Differences smaller than this (in mIoU) are reported as negligible even
/// where their interval excludes zero.
const NEGLIGIBLE_MIOU: f64 = 0.001;

/// A sensor-study row's name: the model, and how it was fused.
fn sensor_row_name(row: &SensorRow) -> String {
    let name = sensor_name(row.sensor);
    if row.sensor_aware {
        format!("{name}, sensor-aware fusion")
    } else {
        name.to_string()
    }
}

fn sensor_name(s: DepthSensor) -> &'static str {
    match s {
        DepthSensor::Ideal => "ideal",
        DepthSensor::StructuredLight => "structured light",
        DepthSensor::Tof => "time of flight",
        DepthSensor::Stereo => "active stereo",
        DepthSensor::D405 => "RealSense D405",
        DepthSensor::D435 => "RealSense D435",
        DepthSensor::KinectV1 => "Kinect v1",
        DepthSensor::AzureKinectNfov => "Azure Kinect NFOV",
    }
}

fn method_est(m: &MethodResult) -> String {
    format!("{:.3} {}", m.final_miou, ci(m.final_miou_ci))
}

fn difference<'a>(r: &'a Results, prefix: &str) -> Option<&'a Difference> {
    r.differences.iter().find(|d| d.name.starts_with(prefix))
}

/// Findings need this many scenes (a noise study's scenes count once,
/// whatever their seeds); below it a finding gives its numbers and says so
/// instead of a verdict.
pub const MIN_SCENES_FOR_FINDING: usize = 5;

/// The scenes behind an estimate: its clusters, or its values (one per scene).
fn scenes_of(e: &Estimate) -> usize {
    e.clusters.unwrap_or(e.n)
}

/// The sizes behind an estimate, for the end of a sentence.
fn sample_size(e: &Estimate) -> String {
    match e.clusters {
        Some(k) => format!("n = {} over {k} scenes, resampled as clusters", e.n),
        None => format!("n = {}", e.n),
    }
}

/// A verdict on a difference, read as the rules say: too few scenes (under
/// [`MIN_SCENES_FOR_FINDING`]) gives no verdict, a mean under 0.001 mIoU is
/// no measurable difference, and otherwise the interval's side decides
/// (`above`, `below` zero, `unclear` across it).
fn verdict(e: &Estimate, above: &str, below: &str, unclear: &str) -> String {
    let scenes = scenes_of(e);
    if scenes < MIN_SCENES_FOR_FINDING {
        format!("too few scenes for a conclusion ({scenes}; a finding needs {MIN_SCENES_FOR_FINDING})")
    } else if e.mean.abs() < NEGLIGIBLE_MIOU {
        "no measurable difference (under 0.001 mIoU)".to_string()
    } else {
        match e.sign() {
            Sign::Positive => above.to_string(),
            Sign::Negative => below.to_string(),
            Sign::Unclear => unclear.to_string(),
        }
    }
}

/// An estimate as a sentence prints it: with the decimals that show it
/// under 0.001 when the verdict says so.
fn est_in_sentence(e: &Estimate) -> String {
    if e.mean.abs() < NEGLIGIBLE_MIOU && e.ci[0] > -NEGLIGIBLE_MIOU && e.ci[1] < NEGLIGIBLE_MIOU {
        est_negligible(e)
    } else {
        est(e)
    }
}

/// A robustness finding: `claim`, the verdict on map drop − view drop
/// (`verdicts`: above, below and across zero) and the drops.
fn robustness_sentence(rb: &Robustness, claim: &str, verdicts: [&str; 3]) -> String {
    let d = &rb.map_minus_view_drop;
    let verdict = verdict(d, verdicts[0], verdicts[1], verdicts[2]);
    format!(
        "{claim}: {verdict} — from no noise to {:.4} m, view-based drops {}, map-based {}; map drop − view drop {} ({}).",
        rb.level_m,
        est(&rb.view_drop),
        est(&rb.map_drop),
        est_in_sentence(d),
        sample_size(d)
    )
}

/// The findings, each stated as measured with its interval.
pub fn findings(r: &Results) -> Vec<String> {
    let m = &r.methods;
    let mut out = Vec::new();
    if let Some(d) = difference(r, "map_window - view") {
        let verdict = verdict(
            &d.estimate,
            "map-based beats view-based",
            "view-based beats map-based",
            "map-based and view-based cannot be told apart",
        );
        out.push(format!(
            "Without noise, {verdict}: final mIoU map-based (sliding window) {} vs view-based {} after {} frames; paired difference map − view {} over {} scenes (the seed: 0.922 vs 0.889).",
            method_est(&m.map_window),
            method_est(&m.view),
            r.bench.frames,
            est_in_sentence(&d.estimate),
            d.estimate.n
        ));
    }
    if let Some(d) = difference(r, "contour loss") {
        let loss = |x: &MethodResult| x.final_miou_interior.mean - x.final_miou_observed.mean;
        let verdict = verdict(
            &d.estimate,
            "view-based loses less at object contours than map-based",
            "map-based loses less at object contours than view-based",
            "the methods' losses at object contours cannot be told apart",
        );
        out.push(format!(
            "Contours (the seed: map-based is better at object borders): {verdict} — interior minus observed mIoU is {:.3} for map-based and {:.3} for view-based; paired difference {} over {} scenes.",
            loss(&m.map_window),
            loss(&m.view),
            est_in_sentence(&d.estimate),
            d.estimate.n
        ));
    }
    match &r.noise {
        Some(noise) => noise_findings(noise, &mut out),
        None => out.push("Noise: no noise study in this run.".into()),
    }
    if let Some(d) = difference(r, "hybrid - ") {
        let best = d.name.trim_start_matches("hybrid - ");
        let verdict = verdict(
            &d.estimate,
            "the hybrid beats both single methods",
            "the hybrid does not beat the better single method; it is worse",
            "the hybrid cannot be told apart from the better single method",
        );
        out.push(format!(
            "Hybrid: {verdict}: final mIoU {} vs {best} {}; paired difference hybrid − {best} {} over {} scenes.",
            method_est(&m.hybrid),
            if best == "view" {
                method_est(&m.view)
            } else {
                method_est(&m.map_window)
            },
            est_in_sentence(&d.estimate),
            d.estimate.n
        ));
    }
    if !r.scenes_not_started.is_empty() {
        out.push(format!(
            "{} of {} scenes never reached the map-based start coverage ({}); they were labelled once, at the last frame.",
            r.scenes_not_started.len(),
            r.scenes.len(),
            r.scenes_not_started.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")
        ));
    }
    out
}

/// The noise study's findings: pose, depth and each sensor row.
fn noise_findings(noise: &NoiseStudy, out: &mut Vec<String>) {
    match &noise.pose {
        Some(rb) => out.push(robustness_sentence(
            rb,
            "Pose noise (the seed: view-based is the more robust)",
            [
                "view-based is more robust to pose noise than map-based",
                "map-based is more robust to pose noise than view-based",
                "the two methods' robustness to pose noise cannot be told apart",
            ],
        )),
        None => out.push("Pose noise: not measured (one pose level).".into()),
    }
    match &noise.depth {
        Some(rb) => out.push(robustness_sentence(
            rb,
            "Depth noise (the seed: view-based degrades faster)",
            [
                "map-based degrades faster with depth noise than view-based",
                "view-based degrades faster with depth noise than map-based",
                "neither method degrades measurably faster with depth noise",
            ],
        )),
        None => out.push("Depth noise: not measured (one depth level).".into()),
    }
    for row in &noise.sensors {
        let (verdict, size) = match &row.map_minus_view_drop {
            Some(d) => (
                verdict(
                    d,
                    "view-based loses less than map-based",
                    "map-based loses less than view-based",
                    "the two methods' losses cannot be told apart",
                ),
                sample_size(d),
            ),
            None => ("no paired drops".to_string(), sample_size(&row.view_drop)),
        };
        out.push(format!(
            "Depth sensor {}: {verdict} — against exact depth, view-based drops {}, map-based {}; map drop − view drop {} ({size}).",
            sensor_row_name(row),
            est(&row.view_drop),
            est(&row.map_drop),
            row.map_minus_view_drop.as_ref().map_or("–".to_string(), est_in_sentence),
        ));
    }
}

fn ms(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.2}"))
}

fn timing_line(s: &mut String, t: &TimingRow, scale: f64, unit: &str) {
    let scaled = |v: Option<f64>| v.map(|x| x / scale);
    let _ = writeln!(
        s,
        "| {} | {} | {} | {} | {} |",
        t.name,
        ms(scaled(t.median_ms)),
        ms(scaled(t.p90_ms)),
        t.samples,
        t.seed_ms.map_or("–".into(), |x| format!("{:.2} {unit}", x / scale))
    );
}

/// What the headline intervals resample, in words.
fn intervals_over(r: &Results) -> String {
    match r.methods_over.as_slice() {
        [one] => format!("scenes (model pair {one})"),
        many => format!(
            "{} matched pairs (training seeds: {}), then scenes",
            many.len(),
            many.join(", ")
        ),
    }
}

/// report.md.
pub fn markdown(r: &Results) -> String {
    let mut s = String::new();
    let b = &r.bench;
    let _ = writeln!(s, "# viewmap bench: view-based vs map-based semantic labelling\n");
    let _ = writeln!(
        s,
        "{} {} scenes x {} frames; a view-network pass every {} frame(s) ({:?}); map-based labelling every {} frames from {:.0} % observed; hybrid pass every {} frames. Fractions, 3 decimals; intervals are 95 % bootstrap intervals over {} ({} resamples). Machine: {} ({} threads, {} rendering). Wall time {:.0} s.\n",
        r.scenes.len(),
        match b.split {
            Split::Val => "validation",
            _ => "test",
        },
        b.frames,
        b.keyframe_every,
        b.view_labels,
        b.map_eval_every,
        100.0 * b.start_coverage,
        b.hybrid_every,
        intervals_over(r),
        b.bootstrap_resamples,
        r.machine.cpu_model,
        r.machine.threads,
        r.machine.backend,
        r.wall_s
    );
    let _ = writeln!(s, "## Findings\n");
    for f in &r.findings {
        let _ = writeln!(s, "- {f}");
    }
    let _ = writeln!(s, "\n## Final mIoU after {} frames\n", b.frames);
    let _ = writeln!(
        s,
        "| method | mean over scenes [95 % CI] | pooled | observed vertices | interior (> 2 cells from a boundary) | {} | seed |",
        CLASS_NAMES.join(" | ")
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    let m = &r.methods;
    let rows: Vec<(&str, &MethodResult, Option<f64>)> = [
        ("view-based", &m.view, Some(SEED_FINAL[0])),
        ("map-based (sliding window)", &m.map_window, Some(SEED_FINAL[1])),
    ]
    .into_iter()
    .chain(m.map_tiled.as_ref().map(|t| ("map-based (tiled, exact)", t, None)))
    .chain([("hybrid", &m.hybrid, None)])
    .chain(
        m.oracle
            .as_ref()
            .map(|o| ("oracle (upper bound: view or tiled, whichever is right)", o, None)),
    )
    .collect();
    for (name, x, seed) in rows {
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} | {} | {} | {} |",
            method_est(x),
            f3(x.final_miou_pooled),
            est(&x.final_miou_observed),
            est(&x.final_miou_interior),
            x.final_iou.map(|v| v.map_or("–".into(), f3)).join(" | "),
            seed.map_or("–".into(), f3)
        );
    }
    let over = if r.methods_over.len() > 1 {
        "per pair and scene; intervals over training seeds, then scenes"
    } else {
        "per scene"
    };
    let _ = writeln!(s, "\nPaired differences of final mIoU ({over}):\n");
    for d in &r.differences {
        let _ = writeln!(s, "- {}: {} (n = {})", d.name, est(&d.estimate), d.estimate.n);
    }
    pairs_table(&mut s, r);
    let _ = writeln!(
        s,
        "\nScores count every map vertex, unobserved ones as wrong. Before a scene's map-based start its map curve is undefined; the map curves average the scenes started by then (n in curve_*.csv). The map-based start waits for {:.0} % coverage, as the seed waits for full coverage: labelling an incomplete map shows the network windows unlike its training crops. A scene that never reaches it is labelled once, at the last frame, as its map is then.\n",
        100.0 * b.start_coverage
    );
    let _ = writeln!(
        s,
        "![mIoU over frames](miou_vs_frames.png)\n\n![mIoU over compute time](miou_vs_time.png)\n"
    );
    hybrid_rule(&mut s, r);
    let _ = writeln!(s, "| frames | admitted fraction of all vertices | n |\n|---|---|---|");
    for p in &r.hybrid_admitted {
        let _ = writeln!(s, "| {} | {} {} | {} |", p.frames, f3(p.mean), ci(p.ci), p.n);
    }
    headroom_section(&mut s, r);
    calibration_section(&mut s, r);
    let _ = writeln!(s, "\n## Table I: networks on the test split\n");
    let _ = writeln!(
        s,
        "| network | mIoU | {} | seed mIoU | seed per class | counted |",
        CLASS_NAMES.join(" | ")
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for t in &r.table_i {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            t.network,
            f3(t.miou),
            t.iou.map(|v| v.map_or("–".into(), f3)).join(" | "),
            f3(t.seed[0]),
            t.seed[1..]
                .iter()
                .map(|x| format!("{x:.2}"))
                .collect::<Vec<_>>()
                .join(" / "),
            t.source
        );
    }
    let t2 = &r.table_ii;
    let _ = writeln!(
        s,
        "\n## Table II: computation ({}, {} threads, {})\n",
        t2.machine.cpu_model, t2.machine.threads, t2.machine.backend
    );
    let _ = writeln!(
        s,
        "| per frame | median ms | p90 ms | samples | seed (GPU) |\n|---|---|---|---|---|"
    );
    for t in &t2.per_frame {
        timing_line(&mut s, t, 1.0, "ms");
    }
    let _ = writeln!(
        s,
        "\n| one map labelling | median s | p90 s | samples | seed (GPU) |\n|---|---|---|---|---|"
    );
    for t in &t2.map_labelling {
        timing_line(&mut s, t, 1e3, "s");
    }
    let _ = writeln!(
        s,
        "\nMap labelling as repeated during a run: {} s per scene (median; the seed labels a map once in {} s). Rendering is our synthetic sensor, not the seed's data loading (6.13 ms, frames read from disk); the compute-time axis leaves it out, as the seed does.\n",
        ms(t2.map_labelling_per_run_s),
        t2.seed_map_label_s
    );
    let _ = writeln!(s, "## Alpha (label decay rate)\n");
    let _ = writeln!(
        s,
        "The decay distance d is at most a cell diagonal (~{:.1} mm), so alpha can only matter at large values.\n",
        1.5
    );
    let _ = writeln!(s, "| alpha (1/m) | final mIoU [95 % CI] | observed |\n|---|---|---|");
    for a in &r.alpha {
        let _ = writeln!(s, "| {} | {} | {} |", a.alpha, est(&a.miou_all), est(&a.miou_observed));
    }
    if let Some(n) = &r.noise {
        let _ = writeln!(
            s,
            "\n## Noise\n\nScenes {:?} x {} noise seeds, {} frames. Pose noise perturbs only the poses used for fusion, independently per frame: translation sigma per axis, rotation sigma per axis = {} degrees per metre of translation sigma. Depth noise perturbs the depth the system sees, the view network's input included. Pose levels {:?} m, depth levels {:?} m.\n",
            n.scenes, n.seeds, b.frames, n.pose_rotation_deg_per_m, n.pose_noise_t_m, n.depth_noise_m
        );
        let _ = writeln!(
            s,
            "| pose t (m) | depth (m) | view-based | map-based | hybrid | n |\n|---|---|---|---|---|---|"
        );
        for c in &n.cells {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                c.pose_t_m,
                c.depth_m,
                est(&c.view),
                est(&c.map_window),
                est(&c.hybrid),
                c.view.n
            );
        }
        if !n.sensors.is_empty() {
            let _ = writeln!(
                s,
                "\nDepth sensor models (docs/rendering.md), exact poses; drops are paired with the scene's exact-depth run.\n\n| sensor | view-based | map-based | hybrid | view drop | map drop | map − view drop | n |\n|---|---|---|---|---|---|---|---|"
            );
            for r in &n.sensors {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {} | {} | {} | {} |",
                    sensor_row_name(r),
                    est(&r.view),
                    est(&r.map_window),
                    est(&r.hybrid),
                    est(&r.view_drop),
                    est(&r.map_drop),
                    r.map_minus_view_drop.as_ref().map_or("–".to_string(), est),
                    r.view.n
                );
            }
        }
        let _ = writeln!(
            s,
            "\n![pose noise](noise_pose.png) ![depth noise](noise_depth.png)\n\n![view-based](noise_heatmap_view.png) ![map-based](noise_heatmap_map_window.png) ![hybrid](noise_heatmap_hybrid.png)\n"
        );
    }
    let _ = writeln!(
        s,
        "## Qualitative (first scene)\n\nRows: frame counts; columns: ground truth, view-based, map-based (its latest labelling, black before its start), hybrid, then their errors (green right, red wrong, black unobserved).\n\n![labels](figure.png)\n"
    );
    let _ = writeln!(
        s,
        "## Per scene\n\n| scene | start frame | final coverage | view | map (window) | map (tiled) | hybrid |\n|---|---|---|---|---|---|---|"
    );
    for sc in &r.scenes {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            sc.index,
            sc.start_frame.map_or("never".into(), |f| f.to_string()),
            f3(sc.final_coverage),
            f3(sc.view),
            f3(sc.map_window),
            sc.map_tiled.map_or("–".into(), f3),
            f3(sc.hybrid)
        );
    }
    let sha = |x: &str| x[..16.min(x.len())].to_string();
    for p in &r.model_pairs {
        let _ = writeln!(
            s,
            "\nModels, pair {} ({}): view {} (sha256 {}), map {} (sha256 {}).",
            p.info.name,
            if p.info.matched { "matched" } else { "unequal budgets" },
            p.info.view.path,
            sha(&p.info.view.sha256),
            p.info.map.path,
            sha(&p.info.map.sha256)
        );
        budget_table(&mut s, &p.info.view.budget, &p.info.map.budget);
    }
    s
}

/// Each pair's final mIoU and its own paired difference (over its scenes),
/// when the run has several pairs.
/// How the top level's hybrid combines the two methods: the admission
/// rule, or the pair's pooling fitted on validation.
fn hybrid_rule(s: &mut String, r: &Results) {
    let b = &r.bench;
    let top = r.model_pairs.iter().find(|p| p.info.name == r.methods_over[0]);
    match top.and_then(|p| p.info.hybrid.as_ref()) {
        None => {
            let _ = writeln!(
                s,
                "## Hybrid\n\nView-based fusion from the start; every {} frames the map network labels the map and its output is fused (d = 0) into the vertices admitted: observed, posterior height standard deviation <= {} m, alternative hypothesis <= {} of the estimate's information, and every vertex within {} cells observed. Each pass replaces the previous pass's contribution.\n",
                b.hybrid_every, b.hybrid_max_height_std_m, b.hybrid_max_alt_share, b.hybrid_context_cells
            );
        }
        Some(h) => {
            let p = &h.pooling;
            let _ = writeln!(
                s,
                "## Hybrid\n\nView-based fusion from the start; every {} frames the map network labels the map ({}) and the hybrid pools, on every observed vertex, the view-based log-posterior L (tempered by the frames N whose labels reached it) with the map network's probabilities m: a · L / N^τ + w · ln m, with a = {:.4}, τ = {:.2}, w = {:.4}, fitted on validation scenes {:?} ({}). Each pass replaces the previous one.\n",
                b.hybrid_every,
                if b.map_tiled { "tiled" } else { "sliding window" },
                p.view_weight,
                p.temper,
                p.map_weight,
                h.fitted_on_scenes,
                h.path
            );
        }
    }
}

/// The hybrid against the better single method and the oracle's headroom.
fn headroom_section(s: &mut String, r: &Results) {
    let (Some(hybrid), Some(oracle)) = (
        difference(r, "hybrid - best single"),
        difference(r, "oracle - best single"),
    ) else {
        return;
    };
    let share = if oracle.estimate.mean > 0.0 {
        format!(
            "{:.1} % of the oracle's headroom",
            100.0 * hybrid.estimate.mean / oracle.estimate.mean
        )
    } else {
        "no headroom to take (the oracle is not ahead)".to_string()
    };
    let _ = writeln!(
        s,
        "\nAgainst the better single method of each pair (view-based or map-based tiled, by its mean over the scenes): hybrid {}, oracle {}; the hybrid takes {share}. The oracle picks per vertex whichever of the two is right, the bound of any per-vertex choice between them.",
        est(&hybrid.estimate),
        est(&oracle.estimate)
    );
}

/// Each method's expected calibration error on the final maps.
fn calibration_section(s: &mut String, r: &Results) {
    let Some(c) = &r.calibration_ece else {
        return;
    };
    let _ = writeln!(
        s,
        "\n## Calibration\n\nExpected calibration error of each method's probabilities on the final maps: {} equal-width bins on the top-class probability, observed vertices, pooled over the scenes (and the per-scene mean with its interval). 0 is calibrated; the view-based posterior multiplies frames that see nearly the same image as if they were independent.\n",
        c.bins
    );
    let _ = writeln!(
        s,
        "| method | ECE, pooled | ECE, mean over scenes [95 % CI] |\n|---|---|---|"
    );
    let p = &c.per_scene;
    let rows = [
        ("view-based", c.view, Some(&p.view)),
        ("map-based (sliding window)", c.map_window, Some(&p.map_window)),
        ("map-based (tiled, exact)", c.map_tiled, p.map_tiled.as_ref()),
        ("hybrid", c.hybrid, Some(&p.hybrid)),
    ];
    for (name, pooled, scene) in rows {
        if let (Some(pooled), Some(scene)) = (pooled, scene) {
            let _ = writeln!(s, "| {name} | {} | {} |", f3(pooled), est(scene));
        }
    }
    let _ = writeln!(s, "\n![Reliability diagrams](reliability.png)");
}

fn pairs_table(s: &mut String, r: &Results) {
    if r.model_pairs.len() < 2 {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Model pairs\n\nEach pair on the same frames; intervals over its scenes. The table above combines {}.\n",
        r.methods_over.join(", ")
    );
    let _ = writeln!(
        s,
        "| pair | budgets | view-based | map-based (window) | map-based (tiled) | hybrid | map (window) − view |\n|---|---|---|---|---|---|---|"
    );
    for p in &r.model_pairs {
        let m = &p.methods;
        let diff = p.differences.iter().find(|d| d.name == "map_window - view");
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            p.info.name,
            match (p.info.matched, p.info.hybrid.is_some()) {
                (true, false) => "matched",
                (true, true) => "matched, pooled hybrid",
                (false, false) => "unequal",
                (false, true) => "unequal, pooled hybrid",
            },
            method_est(&m.view),
            method_est(&m.map_window),
            m.map_tiled.as_ref().map_or("–".into(), method_est),
            method_est(&m.hybrid),
            diff.map_or("–".into(), |d| est(&d.estimate))
        );
    }
}

/// The two networks' budgets side by side: a comparison of methods is fair
/// only where these agree.
fn budget_table(s: &mut String, v: &NetworkBudget, m: &NetworkBudget) {
    let splits = |x: &Option<Vec<Split>>| {
        x.as_ref().map_or("not recorded".to_string(), |v| {
            v.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
        })
    };
    let depth = |b: &NetworkBudget| {
        b.depth_sensor
            .map_or("not recorded".to_string(), |d| d.name().to_string())
    };
    let steps = |b: &NetworkBudget| {
        format!(
            "{}{}",
            b.steps,
            if b.fine_tuned {
                " (last run; fine-tuned from another model)"
            } else {
                ""
            }
        )
    };
    let scenes = |b: &NetworkBudget| b.training_scenes.map_or("not recorded".to_string(), |n| n.to_string());
    let rows: [(&str, String, String); 10] = [
        ("parameters", v.parameters.to_string(), m.parameters.to_string()),
        (
            "GFLOP per 240x320 pass",
            format!("{:.2}", v.flops_per_pass / 1e9),
            format!("{:.2}", m.flops_per_pass / 1e9),
        ),
        ("steps", steps(v), steps(m)),
        ("samples seen", v.samples_seen.to_string(), m.samples_seen.to_string()),
        ("training scenes", scenes(v), scenes(m)),
        (
            "training time (min)",
            format!("{:.0}", v.training_wall_s / 60.0),
            format!("{:.0}", m.training_wall_s / 60.0),
        ),
        ("seed", v.training_seed.to_string(), m.training_seed.to_string()),
        ("training depth", depth(v), depth(m)),
        ("splits seen", splits(&v.splits_seen), splits(&m.splits_seen)),
        ("evaluated on", splits(&v.evaluated_on), splits(&m.evaluated_on)),
    ];
    let _ = writeln!(s, "\n| network budget | view network | map network |\n|---|---|---|");
    for (name, a, b) in rows {
        let _ = writeln!(s, "| {name} | {a} | {b} |");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e(mean: f64, lo: f64, hi: f64) -> Estimate {
        Estimate {
            mean,
            ci: [lo, hi],
            n: 3,
            clusters: None,
        }
    }

    #[test]
    fn estimates_print_enough_decimals_to_show_their_sign() {
        assert_eq!(est(&e(0.162, 0.15, 0.17)), "0.162 [0.150, 0.170]");
        // Across zero: three decimals, whatever the size.
        assert_eq!(est(&e(0.00001, -0.00002, 0.00004)), "0.000 [-0.000, 0.000]");
        // Clearly above / below zero, but under 0.0005: more decimals.
        assert_eq!(est(&e(5.9e-5, 4.4e-5, 7.6e-5)), "0.00006 [0.00004, 0.00008]");
        assert_eq!(est(&e(-0.0012, -0.0020, -0.0004)), "-0.0012 [-0.0020, -0.0004]");
        // Beyond six decimals it stops.
        assert_eq!(est(&e(2e-9, 1e-9, 3e-9)), "0.000000 [0.000000, 0.000000]");
        // Called negligible (inside ±0.001): the bounds print under 0.001.
        assert_eq!(
            est_negligible(&e(0.0008, 0.0007, 0.00096)),
            "0.00080 [0.00070, 0.00096]"
        );
        assert_eq!(est_negligible(&e(0.0008, 0.0007, 0.0009)), "0.0008 [0.0007, 0.0009]");
        assert_eq!(est_negligible(&e(5.9e-5, 4.4e-5, 7.6e-5)), "0.00006 [0.00004, 0.00008]");
    }
}
