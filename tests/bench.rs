//! `viewmap bench` end to end on a tiny protocol (one or two scenes, 60
//! frames, a 257² map): every output, the ground-truth upper bound, the
//! hybrid's replace-not-accumulate rule against the fusion engine's own
//! update, resume and shard merging, and bad input.

use std::path::{Path, PathBuf};
use std::process::Output;

use serde_json::Value;
use viewmap::assets::{AssetLibrary, Split};
use viewmap::bench::runner::{admitted_vertices, hybrid_labels, view_labels};
use viewmap::bench::{BenchSetup, Preset};
use viewmap::dataset::fused::{FuseOptions, LabelSource, fuse_scene};
use viewmap::dataset::sample_dataset_scene;
use viewmap::fusion::noise::NoiseConfig;
use viewmap::render::ResolvedBackend;

mod common;

const TINY: &str = r#"
[render]
heightmap_resolution = 257
crop_size = [128, 96]

[bench]
scenes = [0]
frames = 60
keyframe_every = 5
start_coverage = 0.3
map_eval_every = 20
hybrid_every = 30
hybrid_max_height_std_m = 0.001
hybrid_context_cells = 2
alphas = [0.0, 1000.0]
noise_scenes = [0]
pose_noise_t_m = [0.0, 0.01]
depth_noise_m = [0.0, 0.01]
depth_sensors = ["structured_light"]
figure_frames = [20, 60]
bootstrap_resamples = 200
"#;

fn viewmap(args: &[&str]) -> Output {
    common::bin()
        .args(args)
        .env("RAYON_NUM_THREADS", "2")
        .output()
        .expect("viewmap runs")
}

fn write_config(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn bench(config: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "bench",
        "--quiet",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    viewmap(&args)
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "viewmap failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// results.json without what varies between runs (timings, machine).
fn deterministic(mut v: Value) -> Value {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(m) => {
                for k in ["compute_s", "table_ii", "machine", "timings", "wall_s", "findings"] {
                    m.remove(k);
                }
                m.values_mut().for_each(strip);
            }
            Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut v);
    v
}

#[test]
fn tiny_run_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    // The sensor study with a device preset and its sensor-aware row.
    let text = TINY.replace(
        "depth_sensors = [\"structured_light\"]",
        "depth_sensors = [\"structured_light\", \"d405\"]\nsensor_aware_fusion = true",
    );
    let config = write_config(dir.path(), "tiny.toml", &text);
    let out = dir.path().join("out");
    let o = bench(&config, &out, &[]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("final mIoU after 60 frames"), "{stdout}");
    for f in [
        "bench.json",
        "results.json",
        "report.md",
        "figure.png",
        "curve_view.csv",
        "curve_map_window.csv",
        "curve_map_tiled.csv",
        "curve_hybrid.csv",
        "curve_oracle.csv",
        "final.csv",
        "scenes.csv",
        "differences.csv",
        "table_i.csv",
        "table_ii.csv",
        "alpha.csv",
        "noise.csv",
        "hybrid_admitted.csv",
        "miou_vs_frames.png",
        "miou_vs_frames.svg",
        "miou_vs_time.png",
        "reliability.png",
        "reliability.svg",
        "noise_pose.png",
        "noise_depth.svg",
        "noise_heatmap_view.png",
        "noise_heatmap_map_window.png",
        "noise_heatmap_hybrid.png",
        "scenes/000000/result.json",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
        // Every CSV row has its header's number of fields (quoted commas
        // are inside a field, RFC 4180).
        if f.ends_with(".csv") {
            let text = std::fs::read_to_string(out.join(f)).unwrap();
            let fields = |line: &str| {
                let mut quoted = false;
                1 + line
                    .chars()
                    .filter(|&c| {
                        if c == '"' {
                            quoted = !quoted;
                        }
                        c == ',' && !quoted
                    })
                    .count()
            };
            let mut lines = text.lines();
            let header = fields(lines.next().unwrap());
            for line in lines {
                assert_eq!(fields(line), header, "{f}: {line}");
            }
        }
    }
    let r = json(&out.join("results.json"));
    assert_eq!(r["format_version"], 2);
    // Every difference says what its interval resamples.
    for d in r["differences"].as_array().unwrap() {
        assert_eq!(d["interval_over"], "scenes", "{d}");
    }
    // One pair, the bundled one (unequal budgets, so not matched); the
    // networks' budgets side by side; paths name no folder of this machine.
    assert_eq!(r["methods_over"], serde_json::json!(["bundled"]));
    let pair = &r["model_pairs"][0];
    assert_eq!((&pair["name"], &pair["matched"]), (&"bundled".into(), &false.into()));
    assert_eq!(pair["view"]["path"], "models/view.vmnet");
    assert_eq!(pair["methods"], r["methods"]);
    for net in ["view", "map"] {
        let b = &pair[net];
        assert!(b["parameters"].as_u64().unwrap() > 1000, "{b}");
        assert_eq!(
            b["samples_seen"].as_u64(),
            Some(b["steps"].as_u64().unwrap() * 8),
            "{b}"
        );
    }
    for m in ["view", "map_window", "map_tiled", "hybrid"] {
        let method = &r["methods"][m];
        let f = method["final_miou"].as_f64().unwrap_or_else(|| panic!("{m}: {method}"));
        assert!((0.0..=1.0).contains(&f), "{m}: {f}");
        let ci = method["final_miou_ci"].as_array().unwrap();
        assert!(ci[0].as_f64().unwrap() <= f && f <= ci[1].as_f64().unwrap());
        let curve = method["curve"].as_array().unwrap();
        assert!(!curve.is_empty());
        assert_eq!(curve.last().unwrap()["frames"], 60);
    }
    // The view curve is scored every 20 frames; the map one from its start.
    let frames: Vec<u64> = r["methods"]["view"]["curve"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["frames"].as_u64().unwrap())
        .collect();
    assert_eq!(frames, [20, 40, 60]);
    assert_eq!(r["table_i"].as_array().unwrap().len(), 2);
    assert_eq!(r["table_ii"]["per_frame"].as_array().unwrap().len(), 4);
    assert_eq!(r["alpha"].as_array().unwrap().len(), 2);
    assert_eq!(r["noise"]["cells"].as_array().unwrap().len(), 4);
    assert!(r["noise"]["pose"]["map_minus_view_drop"]["mean"].is_number());
    // The sensor study: a row per model and the preset's sensor-aware
    // row, their mIoU real scores, their drops paired.
    let sensors = r["noise"]["sensors"].as_array().unwrap();
    let rows: Vec<(&str, bool)> = sensors
        .iter()
        .map(|s| {
            (
                s["sensor"].as_str().unwrap(),
                s["sensor_aware"].as_bool().unwrap_or(false),
            )
        })
        .collect();
    assert_eq!(rows, [("structured_light", false), ("d405", false), ("d405", true)]);
    for row in sensors {
        for key in ["view", "map_window", "hybrid"] {
            let v = row[key]["mean"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{key}: {v}");
        }
        assert!(row["view_drop"]["mean"].is_number());
    }
    assert!(r["findings"].as_array().unwrap().len() >= 4);
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for heading in [
        "## Findings",
        "## Table I",
        "## Table II",
        "## Alpha",
        "## Noise",
        "## Hybrid",
        "Depth sensor models",
        "| RealSense D405, sensor-aware fusion |",
        "| network budget | view network | map network |",
    ] {
        assert!(report.contains(heading), "report lacks {heading}");
    }
    // The oracle, right wherever view-based or map-based (tiled) is, scores
    // better than either (flipping a vertex to its true class
    // raises both classes' IoU); the hybrid is measured against it.
    let scene = json(&out.join("scenes/000000/result.json"));
    let last = |m: &str| scene[m].as_array().unwrap().last().unwrap().clone();
    for key in ["miou_all", "miou_observed"] {
        let oracle = last("oracle")[key].as_f64().unwrap();
        for m in ["view", "map_tiled"] {
            // Strictly: somewhere one method is right where the other is not.
            assert!(oracle > last(m)[key].as_f64().unwrap(), "oracle {key} not above {m}");
        }
    }
    let names: Vec<&str> = r["differences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["name"].as_str().unwrap())
        .collect();
    for d in ["hybrid - best single", "oracle - best single"] {
        assert!(names.contains(&d), "{names:?}");
    }
    assert!(r["methods"]["oracle"]["final_miou"].is_number());
    // Calibration on the final map: every method's ECE in [0, 1], the
    // bins counting every observed vertex once.
    let ece = &r["calibration_ece"];
    for m in ["view", "map_window", "map_tiled", "hybrid"] {
        let e = ece[m].as_f64().unwrap_or_else(|| panic!("{m}: {ece}"));
        assert!((0.0..=1.0).contains(&e), "{m}: {e}");
        let counted: u64 = ece["reliability"][m]["count"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_u64().unwrap())
            .sum();
        let observed = scene["coverage"].as_array().unwrap().last().unwrap()[1]
            .as_f64()
            .unwrap()
            * 257.0
            * 257.0;
        assert!((counted as f64 - observed).abs() < 0.5, "{m}: {counted} of {observed}");
    }
    assert!(report.contains("## Calibration") && report.contains("of the oracle's headroom"));
    // Coverage never falls, and the start is where it first reached the threshold.
    let cov: Vec<f64> = scene["coverage"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c[1].as_f64().unwrap())
        .collect();
    assert!(cov.windows(2).all(|w| w[1] >= w[0]), "{cov:?}");
    let start = scene["start_frame"].as_u64().expect("a 0.3 start coverage is reached");
    let map_frames: Vec<u64> = scene["map_window"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["frames"].as_u64().unwrap())
        .collect();
    assert!(map_frames.iter().all(|&f| f >= start), "{map_frames:?} start {start}");
    assert_eq!(*map_frames.last().unwrap(), 60);
    // Hybrid passes at 30 and 60 frames, each admitting part of the map.
    let passes = scene["hybrid_passes"].as_array().unwrap();
    assert_eq!(passes.len(), 2);
    for p in passes {
        let a = p["admitted_fraction"].as_f64().unwrap();
        assert!(a > 0.0 && a < 1.0, "{p}");
    }
    // A second run finds everything done and changes nothing but timings.
    let before = deterministic(r);
    ok(&bench(&config, &out, &[]));
    assert_eq!(deterministic(json(&out.join("results.json"))), before);
}

#[test]
fn ground_truth_labels_bound_the_view_based_method() {
    // Every frame labelled with its rendered ground truth, on the full 1 mm
    // map, until the scene is well covered: what is left wrong is fusion's
    // own (label boundaries, overhangs a height map cannot hold).
    let dir = tempfile::tempdir().unwrap();
    let text = r#"
[bench]
scenes = [1]
frames = 200
view_spp = 1
keyframe_every = 1
view_labels = "ground_truth"
start_coverage = 0.3
map_eval_every = 200
map_tiled = false
hybrid_every = 200
alphas = []
noise_scenes = []
figure_frames = [200]
bootstrap_resamples = 100
"#;
    let config = write_config(dir.path(), "gt.toml", text);
    let out = dir.path().join("out");
    ok(&bench(&config, &out, &[]));
    let r = json(&out.join("results.json"));
    let view = &r["methods"]["view"];
    let observed = view["final_miou_observed"]["mean"].as_f64().unwrap();
    let interior = view["final_miou_interior"]["mean"].as_f64().unwrap();
    assert!(
        observed >= 0.95,
        "view-based with ground-truth labels, observed vertices: {observed}"
    );
    assert!(interior >= 0.99, "interior: {interior}");
    // Coverage shows in the all-vertex score, which is lower.
    assert!(view["final_miou"].as_f64().unwrap() < observed);
    // Table I of ground-truth labels is perfect.
    assert_eq!(r["table_i"][0]["miou"].as_f64().unwrap(), 1.0);
    assert!(r["noise"].is_null());
}

#[test]
fn resumed_and_sharded_runs_equal_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let text = TINY
        .replace("scenes = [0]", "scenes = [0, 1]")
        .replace("alphas = [0.0, 1000.0]", "alphas = [1000.0]")
        .replace("pose_noise_t_m = [0.0, 0.01]", "pose_noise_t_m = [0.0]");
    let config = write_config(dir.path(), "two.toml", &text);
    let whole = dir.path().join("whole");
    ok(&bench(&config, &whole, &[]));
    let one_run = deterministic(json(&whole.join("results.json")));

    // Stopped after its first scene (shard 0/2 runs only it), then resumed.
    let resumed = dir.path().join("resumed");
    let o = bench(&config, &resumed, &["--shard", "0/2"]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 scenes of the list still pending"));
    assert!(!resumed.join("results.json").exists(), "a shard does not report");
    let sharded = dir.path().join("sharded");
    copy_dir(&resumed, &sharded);
    let o = common::bin()
        .args(["bench", "--quiet", "--config", config.to_str().unwrap(), "--out"])
        .arg(&resumed)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 scenes run, 1 already complete"));
    assert_eq!(deterministic(json(&resumed.join("results.json"))), one_run);

    // Shard 1/2 into the same folder, then a merging run that runs nothing.
    ok(&bench(&config, &sharded, &["--shard", "1/2"]));
    let o = bench(&config, &sharded, &[]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 scenes run, 2 already complete"));
    assert_eq!(deterministic(json(&sharded.join("results.json"))), one_run);

    // A changed protocol under the same folder is refused unless --force.
    let changed = write_config(dir.path(), "changed.toml", &text.replace("frames = 60", "frames = 40"));
    let o = bench(&changed, &whole, &[]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bench.json") && err.contains("--force"), "{err}");
}

/// A model set in `dir`: pair `bundled` (the bundled networks, unequal
/// budgets) and pair `small` (small random networks, matched, recorded as
/// trained on structured-light depth, so the sensor study runs it too).
fn model_set(dir: &Path, small_seed: u64) -> PathBuf {
    use viewmap::scene::DepthSensor;
    use viewmap::segnet::file::{InputSpec, Metrics, TrainingRecord};
    use viewmap::segnet::{ArchConfig, Model, Network, Task};
    std::fs::create_dir_all(dir).unwrap();
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for f in ["view.vmnet", "map.vmnet"] {
        std::fs::copy(models.join(f), dir.join(f)).unwrap();
    }
    for (task, name, seed) in [
        (Task::View, "small-view.vmnet", small_seed),
        (Task::Map, "small-map.vmnet", small_seed + 1),
    ] {
        let arch = ArchConfig {
            widths: vec![4, 6],
            convs_per_stage: 1,
            ..Default::default()
        };
        let model = Model {
            task,
            network: Network::new(arch, seed),
            input: InputSpec::for_task(task),
            training: TrainingRecord {
                depth_sensor: Some(DepthSensor::StructuredLight),
                ..TrainingRecord::default()
            },
            metrics: Metrics::default(),
            calibration: None,
            splits: None,
        };
        model.save(&dir.join(name)).unwrap();
    }
    std::fs::write(
        dir.join("pairs.toml"),
        "[[pair]]\nname = \"bundled\"\nview = \"view.vmnet\"\nmap = \"map.vmnet\"\nmatched = false\n\n\
         [[pair]]\nname = \"small\"\nview = \"small-view.vmnet\"\nmap = \"small-map.vmnet\"\nmatched = true\n",
    )
    .unwrap();
    dir.to_path_buf()
}

/// Two pairs on one rendering: each pair's figures are what it scores
/// alone, the frames are rendered once (Table II's rendering samples), the
/// top level is the matched pair's, a sensor-trained pair has its own
/// sensor row, and shards of another model set do not merge.
#[test]
fn a_model_set_runs_every_pair_on_one_rendering() {
    let dir = tempfile::tempdir().unwrap();
    let text = TINY
        .replace("alphas = [0.0, 1000.0]", "alphas = [1000.0]")
        .replace("pose_noise_t_m = [0.0, 0.01]", "pose_noise_t_m = [0.0]");
    let config = write_config(dir.path(), "tiny.toml", &text);
    let set = model_set(&dir.path().join("set"), 7);
    let out = dir.path().join("out");
    ok(&bench(&config, &out, &["--models", set.to_str().unwrap()]));
    let r = json(&out.join("results.json"));
    let names: Vec<&str> = r["model_pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["bundled", "small"]);
    assert_eq!(r["methods_over"], serde_json::json!(["small"]));
    let small = &r["model_pairs"][1];
    assert_eq!(
        deterministic(r["methods"].clone()),
        deterministic(small["methods"].clone())
    );
    assert_eq!(
        small["view"]["path"],
        set.join("small-view.vmnet").display().to_string()
    );
    assert!(out.join("scenes/000000/result.small.json").exists());
    // Rendered once: one rendering sample per frame of the one scene.
    let rendering = &r["table_ii"]["per_frame"][0];
    assert_eq!(rendering["name"], "rendering");
    assert_eq!(rendering["samples"], 60);
    assert_eq!(
        r["table_ii"]["per_frame"][2]["samples"],
        2 * 12,
        "each pair's 12 keyframes"
    );
    // The bundled pair's figures are those of a run with it alone.
    let alone = dir.path().join("alone");
    ok(&bench(&config, &alone, &[]));
    let a = json(&alone.join("results.json"));
    assert_eq!(
        deterministic(r["model_pairs"][0]["methods"].clone()),
        deterministic(a["methods"].clone())
    );
    assert_eq!(
        r["noise"]["cells"], a["noise"]["cells"],
        "the noise study is the first pair's"
    );
    // The sensor-trained pair's row comes after the first pair's.
    let rows: Vec<(&str, Option<&str>)> = r["noise"]["sensors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["sensor"].as_str().unwrap(), s["pair"].as_str()))
        .collect();
    assert_eq!(rows, [("structured_light", None), ("structured_light", Some("small"))]);
    assert_ne!(r["noise"]["sensors"][0]["view"], r["noise"]["sensors"][1]["view"]);
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("## Model pairs"), "{report}");

    // A shard of another model set (other small networks) cannot join.
    let sharded = dir.path().join("sharded");
    let text2 = text.replace("scenes = [0]", "scenes = [0, 1]");
    let config2 = write_config(dir.path(), "two.toml", &text2);
    ok(&bench(
        &config2,
        &sharded,
        &["--models", set.to_str().unwrap(), "--shard", "0/2"],
    ));
    let other = model_set(&dir.path().join("other"), 8);
    let o = bench(
        &config2,
        &sharded,
        &["--models", other.to_str().unwrap(), "--shard", "1/2"],
    );
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bench.json") && err.contains("model set"), "{err}");
    assert!(!sharded.join("scenes/000001").exists());
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// A model-set folder `name` with the bundled networks and `pairs` as its pairs.toml.
fn bad_set(dir: &Path, name: &str, pairs: &str) -> String {
    let d = dir.join(name);
    std::fs::create_dir_all(&d).unwrap();
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for f in ["view.vmnet", "map.vmnet"] {
        std::fs::copy(models.join(f), d.join(f)).unwrap();
    }
    std::fs::write(d.join("pairs.toml"), pairs).unwrap();
    d.display().to_string()
}

#[test]
fn bad_input_is_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                "--config".into(),
                write_config(dir.path(), "broken.toml", "[bench\nframes = 3")
                    .display()
                    .to_string(),
            ],
            "broken.toml",
        ),
        (
            vec![
                "--config".into(),
                write_config(dir.path(), "unknown.toml", "[bench]\nframez = 3\n")
                    .display()
                    .to_string(),
            ],
            "framez",
        ),
        (
            vec![
                "--view-model".into(),
                concat!(env!("CARGO_MANIFEST_DIR"), "/models/map.vmnet").into(),
            ],
            "map.vmnet",
        ),
        (
            vec!["--data".into(), dir.path().join("empty").display().to_string()],
            "manifest.json",
        ),
        (
            vec!["--models".into(), dir.path().join("empty").display().to_string()],
            "pairs.toml",
        ),
        (
            vec![
                "--models".into(),
                bad_set(dir.path(), "malformed", "[[pair]]\nname = 1\n"),
            ],
            "malformed",
        ),
        (
            vec![
                "--models".into(),
                bad_set(
                    dir.path(),
                    "wrong-task",
                    "[[pair]]\nname = \"a\"\nview = \"map.vmnet\"\nmap = \"map.vmnet\"\nmatched = true\n",
                ),
            ],
            "is a Map model",
        ),
        (
            vec![
                "--models".into(),
                bad_set(
                    dir.path(),
                    "both",
                    "[[pair]]\nname = \"a\"\nview = \"view.vmnet\"\nmap = \"map.vmnet\"\nmatched = true\n",
                ),
                "--view-model".into(),
                concat!(env!("CARGO_MANIFEST_DIR"), "/models/view.vmnet").into(),
            ],
            "replaces --view-model",
        ),
    ];
    std::fs::create_dir_all(dir.path().join("empty")).unwrap();
    for (args, needle) in cases {
        let mut all = vec![
            "bench".to_string(),
            "--quiet".into(),
            "--out".into(),
            out.display().to_string(),
        ];
        all.extend(args);
        let o = common::bin().args(&all).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{all:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{all:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists(), "{all:?} wrote {}", out.display());
    }
}

/// The hybrid's labels are the view-based posterior plus only the latest
/// map pass: exactly what the fusion engine's own
/// `integrate_vertex_probabilities` gives when applied once to the same
/// map, and exactly the view-based labels when nothing is admitted.
#[test]
fn hybrid_pass_equals_the_engine_update_and_an_empty_mask_is_view_based() {
    let setup = BenchSetup::from_toml(Preset::Quick, TINY, "tiny").unwrap();
    let library = AssetLibrary::from_config(&setup.config.assets).unwrap();
    let scene = sample_dataset_scene(&setup.config, &library, Split::Test, 0).unwrap();
    let options = FuseOptions {
        frames: 30,
        // Geometry only: a uniform posterior, so a pass decides the admitted labels.
        labels: LabelSource::None,
        noise: NoiseConfig::default(),
        fusion: setup.config.fusion.clone(),
        spp: 1,
        stop_at_observed: None,
    };
    let a = fuse_scene(&scene, &options, &ResolvedBackend::Cpu).unwrap();
    let mut b = fuse_scene(&scene, &options, &ResolvedBackend::Cpu).unwrap();
    let n = a.fusion.grid.len();
    // A confident map pass that says "keyboard" everywhere.
    let mut probs = vec![0.0f32; 4 * n];
    probs[2 * n..3 * n].fill(0.97);
    for c in [0, 1, 3] {
        probs[c * n..(c + 1) * n].fill(0.01);
    }
    let mask = admitted_vertices(&a.fusion, &setup.bench);
    let admitted = mask.iter().filter(|&&m| m).count();
    assert!(admitted > 0 && admitted < a.fusion.observed_count(), "{admitted}");
    let mut masked = probs.clone();
    for (v, &m) in mask.iter().enumerate() {
        if !m {
            for c in 0..4 {
                masked[c * n + v] = f32::NAN;
            }
        }
    }
    let hybrid = a.fusion.labels_with_vertex_probabilities(&masked).unwrap();
    b.fusion.integrate_vertex_probabilities(&masked).unwrap();
    assert_eq!(hybrid, b.fusion.labels());
    assert_ne!(hybrid, a.fusion.labels(), "the pass changed labels");
    // Nothing admitted: exactly view-based.
    let empty = vec![f32::NAN; 4 * n];
    assert_eq!(
        a.fusion.labels_with_vertex_probabilities(&empty).unwrap(),
        a.fusion.labels()
    );
    assert_eq!(hybrid_labels(&a.fusion, &empty).unwrap(), view_labels(&a.fusion));
    // No label was fused: the view-based method has labelled nothing (an
    // arg-max of the uniform posterior would say "surface"), the hybrid
    // exactly the admitted vertices.
    assert!(view_labels(&a.fusion).iter().all(|&l| l == 255));
    let h = hybrid_labels(&a.fusion, &masked).unwrap();
    assert!(h.iter().zip(&mask).all(|(&l, &m)| if m { l == 2 } else { l == 255 }));
    // Admission: observed, low height variance, a fully observed neighbourhood.
    let states = a.fusion.states();
    let cols = a.fusion.grid.cols as usize;
    let k = setup.bench.hybrid_context_cells as usize;
    for (v, &m) in mask.iter().enumerate() {
        if m {
            assert!(states[v].observed() && states[v].weight >= 1e6 - 1.0);
            let (r, c) = (v / cols, v % cols);
            for rr in r.saturating_sub(k)..=(r + k).min(a.fusion.grid.rows as usize - 1) {
                for cc in c.saturating_sub(k)..=(c + k).min(cols - 1) {
                    assert!(states[rr * cols + cc].observed());
                }
            }
        }
    }
}

/// Two validation scenes of a dataset without a test split, so a fit on
/// them cannot have read a test scene.
const TINY_VAL: &str = r#"
[render]
heightmap_resolution = 257
crop_size = [128, 96]

[dataset]
scenes = { train = 0, val = 2, test = 0 }

[bench]
split = "val"
scenes = [0, 1]
frames = 60
keyframe_every = 5
start_coverage = 0.3
map_eval_every = 20
hybrid_every = 30
hybrid_max_height_std_m = 0.001
hybrid_context_cells = 2
alphas = [0.0]
noise_scenes = []
figure_frames = [60]
bootstrap_resamples = 200
"#;

/// A model set of the bundled networks whose pair uses the hybrid fit
/// `fit`, with its pooling replaced by `pooling` when given.
fn set_with_fit(dir: &Path, name: &str, fit: &Path, pooling: Option<Value>) -> String {
    let pairs =
        "[[pair]]\nname = \"b\"\nview = \"view.vmnet\"\nmap = \"map.vmnet\"\nmatched = false\nhybrid = \"fit.json\"\n";
    let set = bad_set(dir, name, pairs);
    let mut record = json(fit);
    if let Some(p) = pooling {
        record["pooling"] = p;
    }
    std::fs::write(Path::new(&set).join("fit.json"), record.to_string()).unwrap();
    set
}

/// The final scores of a scene result's curve `method`.
fn final_scores(scene: &Value, method: &str) -> Value {
    scene[method].as_array().unwrap().last().unwrap().clone()
}

#[test]
fn the_hybrid_is_fitted_on_validation_only_and_its_limits_are_the_two_methods() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), "val.toml", TINY_VAL);
    let val = dir.path().join("val");
    ok(&bench(&config, &val, &[]));
    assert!(val.join("scenes/000001/hybrid_features.npy").is_file());
    // The fit reads the validation run only, names it, and reproduces.
    let fit = dir.path().join("fit.json");
    let fit_again = dir.path().join("again.json");
    for out in [&fit, &fit_again] {
        let o = viewmap(&[
            "fit-hybrid",
            "--bench",
            val.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        ok(&o);
    }
    assert_eq!(std::fs::read(&fit).unwrap(), std::fs::read(&fit_again).unwrap());
    let record = json(&fit);
    assert_eq!(record["fitted_on"]["split"], "val");
    assert_eq!(record["fitted_on"]["scenes"], serde_json::json!([0, 1]));
    let v = &record["validation"];
    assert!(
        v["miou"].as_f64().unwrap() >= v["view_miou"].as_f64().unwrap().max(v["map_miou"].as_f64().unwrap()) - 1e-12,
        "the grid holds view-only (ratio 0) and map-only: {v}"
    );
    // A test-split run is refused.
    let test_run = dir.path().join("test-run");
    let test_config = write_config(dir.path(), "test.toml", TINY);
    ok(&bench(&test_config, &test_run, &[]));
    let o = viewmap(&[
        "fit-hybrid",
        "--bench",
        test_run.to_str().unwrap(),
        "--out",
        "/dev/null",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("validation scenes only"));

    // With the map weight at 0 the hybrid is view-based, bit for bit.
    let run = |set: &str, out: &str| {
        let out = dir.path().join(out);
        ok(&bench(&config, &out, &["--models", set]));
        (
            json(&out.join("results.json")),
            json(&out.join("scenes/000000/result.json")),
        )
    };
    let no_map = set_with_fit(
        dir.path(),
        "no-map",
        &fit,
        Some(serde_json::json!({"view_weight": 1.0, "temper": 0.5, "map_weight": 0.0})),
    );
    // (So in the noise lanes too: the depth-noise cell runs the pooling.)
    let noisy = write_config(
        dir.path(),
        "noisy.toml",
        &TINY_VAL.replace(
            "noise_scenes = []",
            "noise_scenes = [0]\npose_noise_t_m = [0.0]\ndepth_noise_m = [0.0, 0.01]",
        ),
    );
    let no_map_run = dir.path().join("no-map-run");
    ok(&bench(&noisy, &no_map_run, &["--models", &no_map]));
    let (r, scene) = (
        json(&no_map_run.join("results.json")),
        json(&no_map_run.join("scenes/000000/result.json")),
    );
    let cells = scene["noise"].as_array().unwrap();
    assert_eq!(cells.len(), 2, "the noise-free cell and the depth-noise lane");
    for cell in cells {
        assert_eq!(cell["hybrid"]["confusion_all"], cell["view"]["confusion_all"], "{cell}");
    }
    assert_eq!(r["model_pairs"][0]["hybrid"]["pooling"]["temper"], 0.5);
    let scores = |s: &Value, m: &str| -> Vec<Value> {
        s[m].as_array()
            .unwrap()
            .iter()
            .map(|p| p["confusion_all"].clone())
            .collect()
    };
    assert_eq!(scores(&scene, "hybrid"), scores(&scene, "view"));
    // With the view weight at 0 (every vertex admitted), the last frame's
    // pass is the map-based tiled labelling of that frame.
    let map_only = set_with_fit(
        dir.path(),
        "map-only",
        &fit,
        Some(serde_json::json!({"view_weight": 0.0, "temper": 0.0, "map_weight": 1.0})),
    );
    let (_, scene) = run(&map_only, "map-only-run");
    assert_eq!(
        final_scores(&scene, "hybrid")["confusion_all"],
        final_scores(&scene, "map_tiled")["confusion_all"]
    );
    let passes = scene["hybrid_passes"].as_array().unwrap();
    assert_eq!(passes.last().unwrap()["admitted_of_observed"], 1.0);
    // The fitted weights run as they were fitted.
    let fitted = set_with_fit(dir.path(), "fitted", &fit, None);
    let (r, _) = run(&fitted, "fitted-run");
    assert_eq!(r["model_pairs"][0]["hybrid"]["pooling"], record["pooling"]);
    let report = std::fs::read_to_string(dir.path().join("fitted-run/report.md")).unwrap();
    assert!(report.contains("a · L / N^τ + w · ln m") && report.contains("fitted on validation scenes [0, 1]"));
    // A fit of other networks is refused, naming the file.
    let mut other = record.clone();
    other["fitted_on"]["view_sha256"] = "0".repeat(64).into();
    let other_path = dir.path().join("other.json");
    std::fs::write(&other_path, other.to_string()).unwrap();
    let wrong = set_with_fit(dir.path(), "wrong", &other_path, None);
    let o = bench(&config, &dir.path().join("wrong-run"), &["--models", &wrong]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("fit.json") && err.contains("other networks"), "{err}");
    assert!(!dir.path().join("wrong-run/results.json").exists());
}
