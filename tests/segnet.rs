//! Labelling networks: learning, files, receptive field, exact tiling,
//! refusals, resume, and the label command.

use std::path::Path;
use std::process::Command;

use viewmap::metrics::Confusion;
use viewmap::random::Rng;
use viewmap::segnet::file::{InputSpec, Metrics, Model, Task, TrainingRecord};
use viewmap::segnet::infer::{Input, label_map_single, label_map_sliding_window, label_map_tiled, predict};
use viewmap::segnet::loss::cross_entropy;
use viewmap::segnet::ops::Tensor;
use viewmap::segnet::optim::{Adam, AdamConfig};
use viewmap::segnet::{ArchConfig, Network};

mod common;
use common::bin;

/// Runs a command and asserts that it succeeded (showing its stderr if not).
fn run_ok(c: &mut Command) {
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn model(arch: ArchConfig, task: Task, seed: u64) -> Model {
    Model {
        task,
        network: Network::new(arch, seed),
        input: InputSpec::for_task(task),
        training: TrainingRecord::default(),
        metrics: Metrics::default(),
        calibration: None,
    }
}

fn small_arch() -> ArchConfig {
    ArchConfig {
        widths: vec![4, 6, 8],
        convs_per_stage: 1,
        ..Default::default()
    }
}

/// A few Adam steps on a tiny synthetic batch reduce the loss.
#[test]
fn training_steps_reduce_the_loss() {
    let mut rng = Rng::new(4);
    let (n, h, w) = (2, 16, 24);
    // Class = 1 where the "geometry" is high, else 0: learnable from input.
    let geo_vals: Vec<f32> = (0..n * h * w)
        .map(|_| if rng.chance(0.3) { 1.0 } else { -1.0 })
        .collect();
    let mut geo = vec![0.0f32; n * 2 * h * w];
    for b in 0..n {
        for i in 0..h * w {
            geo[(b * 2) * h * w + i] = geo_vals[b * h * w + i];
            geo[(b * 2 + 1) * h * w + i] = 1.0;
        }
    }
    let geo = Tensor::from_vec(n, 2, h, w, geo);
    let rgb = Tensor::from_vec(
        n,
        3,
        h,
        w,
        (0..n * 3 * h * w).map(|_| rng.uniform_f32(-0.1, 0.1)).collect(),
    );
    let labels: Vec<u8> = geo_vals.iter().map(|&v| if v > 0.0 { 1 } else { 0 }).collect();
    let mut net = Network::new(small_arch(), 1);
    let mut adam = Adam::default();
    let cfg = AdamConfig {
        lr: 1e-2,
        ..Default::default()
    };
    let mut losses = Vec::new();
    for step in 0..30 {
        let (loss, grads) = net.train_step(&rgb, &geo, 1, step, |l| cross_entropy(l, &labels, &[1.0; 4]));
        let mut p = net.parameters_mut();
        adam.step(&cfg, &mut p, &grads);
        losses.push(loss);
    }
    eprintln!("loss {:.4} -> {:.4}", losses[0], losses[29]);
    assert!(losses[29] < 0.5 * losses[0], "loss {:?}", losses);
}

fn random_input(rng: &mut Rng, w: usize, h: usize) -> (Vec<[u8; 3]>, Vec<f32>) {
    let rgb = (0..w * h)
        .map(|_| [rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8])
        .collect();
    let geo = (0..w * h)
        .map(|_| {
            if rng.chance(0.05) {
                f32::NAN
            } else {
                rng.uniform_f32(0.0, 0.05)
            }
        })
        .collect();
    (rgb, geo)
}

/// Save -> load gives identical outputs; broken files are refused clearly.
#[test]
fn model_files_round_trip_and_refuse_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let mut m = model(small_arch(), Task::Map, 3);
    // Make batch-norm statistics non-trivial.
    for module in m.network.encoder[0].iter_mut().flatten() {
        module.bn.running_mean.iter_mut().for_each(|v| *v = 0.1);
        module.bn.running_var.iter_mut().for_each(|v| *v = 2.0);
    }
    let path = tmp.path().join("m.vmnet");
    m.save(&path).unwrap();
    let back = Model::load(&path).unwrap();
    assert_eq!(back, m);
    let mut rng = Rng::new(1);
    let (rgb, geo) = random_input(&mut rng, 48, 40);
    let img = Input {
        width: 48,
        height: 40,
        rgb: &rgb,
        geometry: &geo,
    };
    assert_eq!(predict(&m, &img), predict(&back, &img));

    let bytes = std::fs::read(&path).unwrap();
    let truncated = tmp.path().join("t.vmnet");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let e = Model::load(&truncated).unwrap_err().to_string();
    assert!(
        e.contains("t.vmnet") && (e.contains("truncated") || e.contains("corrupt")),
        "{e}"
    );
    assert!(Model::load(&tmp.path().join("missing.vmnet")).is_err());
    // The wrong task for the job.
    let e = Model::load_for(&path, Task::View).unwrap_err().to_string();
    assert!(e.contains("Map model") && e.contains("View"), "{e}");
    // A model with another number of classes is refused.
    let mut five = small_arch();
    five.classes = 5;
    let odd = model(five, Task::Map, 1);
    let p5 = tmp.path().join("five.vmnet");
    odd.save(&p5).unwrap();
    let e = Model::load(&p5).unwrap_err().to_string();
    assert!(e.contains("5 classes"), "{e}");
    // A model whose inputs do not match its task is refused.
    let mut wrong = m.clone();
    wrong.input = InputSpec::for_task(Task::View);
    let pw = tmp.path().join("wrong.vmnet");
    wrong.save(&pw).unwrap();
    let e = Model::load(&pw).unwrap_err().to_string();
    assert!(e.contains("height_m") && e.contains("z_depth_m"), "{e}");
    // A view model with a global-context module round-trips (its weights
    // live); a map model with one is refused (maps need a bounded
    // receptive field).
    let context_arch = ArchConfig {
        global_context: true,
        ..small_arch()
    };
    let mut v = model(context_arch.clone(), Task::View, 5);
    let g = v.network.context.as_mut().expect("has the module");
    g.out_weight
        .iter_mut()
        .enumerate()
        .for_each(|(i, w)| *w = 0.01 * (i % 7) as f32);
    let pv = tmp.path().join("context.vmnet");
    v.save(&pv).unwrap();
    let back = Model::load(&pv).unwrap();
    assert_eq!(back, v);
    assert_eq!(predict(&v, &img), predict(&back, &img));
    assert!(predict(&v, &img) != predict(&model(small_arch(), Task::View, 5), &img));
    let map_with_context = model(context_arch, Task::Map, 5);
    let pm = tmp.path().join("map-context.vmnet");
    map_with_context.save(&pm).unwrap();
    let e = Model::load(&pm).unwrap_err().to_string();
    assert!(e.contains("map-context.vmnet") && e.contains("global_context"), "{e}");
    // The CLI says the same and exits 1.
    let out = bin()
        .args(["label", "--map-only", "--map-model"])
        .arg(&truncated)
        .args(["--input", "/nonexistent", "--out"])
        .arg(tmp.path().join("o"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("t.vmnet"));
}

/// The receptive field: analytic radius bounds the empirical one.
#[test]
fn receptive_field_bounds_the_influence_of_a_pixel() {
    let arch = small_arch();
    let r = arch.receptive_radius();
    let m = model(arch, Task::Map, 7);
    let mut rng = Rng::new(2);
    let (w, h) = (96, 96);
    let (rgb, geo) = random_input(&mut rng, w, h);
    let base = predict(
        &m,
        &Input {
            width: w,
            height: h,
            rgb: &rgb,
            geometry: &geo,
        },
    );
    let (px, py) = (48, 49);
    let mut rgb2 = rgb.clone();
    rgb2[py * w + px] = [255 - rgb[py * w + px][0], 0, 255];
    let mut geo2 = geo.clone();
    geo2[py * w + px] = 0.2;
    let moved = predict(
        &m,
        &Input {
            width: w,
            height: h,
            rgb: &rgb2,
            geometry: &geo2,
        },
    );
    let mut farthest = 0usize;
    for y in 0..h {
        for x in 0..w {
            let changed = (0..4).any(|c| (base[c * w * h + y * w + x] - moved[c * w * h + y * w + x]).abs() > 1e-7);
            if changed {
                farthest = farthest.max(x.abs_diff(px).max(y.abs_diff(py)));
            }
        }
    }
    eprintln!("receptive-field radius: analytic {r}, farthest changed output {farthest}");
    assert!(farthest <= r, "an output {farthest} px away changed (r = {r})");
    assert!(farthest >= r / 2, "the perturbation reached only {farthest} px");
}

/// The exact tiled method equals one pass; the seed's sliding window is reported.
#[test]
fn tiled_labelling_equals_one_pass() {
    let m = model(ArchConfig::default(), Task::Map, 11);
    let mut rng = Rng::new(3);
    let (w, h) = (268, 201);
    let (rgb, geo) = random_input(&mut rng, w, h);
    let img = Input {
        width: w,
        height: h,
        rgb: &rgb,
        geometry: &geo,
    };
    let single = label_map_single(&m, &img);
    let tiled = label_map_tiled(&m, &img, 64);
    let worst = single
        .iter()
        .zip(&tiled)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-4, "tiled differs from one pass by {worst}");
    // The seed's sliding window is not exact (window offsets are not
    // multiples of the stride, so the pooling phase shifts), but close:
    // small on average, and exact where a window's origin is stride-aligned
    // (the first window, at the origin) more than r from its inner borders.
    let window = [240, 120 + 2 * 48];
    let sliding = label_map_sliding_window(&m, &img, window);
    let mean = single
        .iter()
        .zip(&sliding)
        .map(|(a, b)| f64::from((a - b).abs()))
        .sum::<f64>()
        / single.len() as f64;
    assert!(mean <= 1e-3, "sliding window vs one pass: mean |dp| {mean}");
    let r = m.network.arch.receptive_radius();
    let hw = w * h;
    let mut worst_inside = 0.0f32;
    for c in 0..viewmap::classes::NUM_CLASSES {
        for y in 0..window[1].min(h) - r {
            for x in 0..window[0].min(w) - r {
                let i = c * hw + y * w + x;
                worst_inside = worst_inside.max((single[i] - sliding[i]).abs());
            }
        }
    }
    assert!(
        worst_inside <= 1e-4,
        "first window's interior differs by {worst_inside}"
    );
}

/// Inference agrees to 1e-5 whatever the number of threads.
#[test]
fn inference_agrees_across_thread_counts() {
    let m = model(ArchConfig::default(), Task::View, 5);
    let mut rng = Rng::new(8);
    let (rgb, mut geo) = random_input(&mut rng, 160, 120);
    geo.iter_mut().for_each(|g| *g += 0.25);
    let img = Input {
        width: 160,
        height: 120,
        rgb: &rgb,
        geometry: &geo,
    };
    let two = predict(&m, &img);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| predict(&m, &img));
    let worst = one.iter().zip(&two).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "{worst}");
}

/// The bundled weights are real: `viewmap label` without model flags labels
/// a rendered test scene (instances the networks never saw) close to its
/// ground truth.
#[test]
fn bundled_models_label_a_test_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let (scene, labelled) = (tmp.path().join("scene"), tmp.path().join("labelled"));
    run_ok(
        bin()
            .args([
                "render",
                "--seed",
                "11",
                "--split",
                "test",
                "--views",
                "4",
                "--crops",
                "0",
                "--no-previews",
            ])
            .arg("--out")
            .arg(&scene),
    );
    run_ok(bin().args(["label", "--input"]).arg(&scene).arg("--out").arg(&labelled));
    let read = |p: &Path| viewmap::io::png::read_gray8(p).unwrap().2;
    let (mut pred, mut truth) = (Vec::new(), Vec::new());
    for v in 0..4 {
        pred.extend(read(&labelled.join(format!("views/{v:06}_labels.png"))));
        truth.extend(read(&scene.join(format!("views/{v:06}_labels.png"))));
    }
    // Pixel accuracy and mIoU of one network's labels against the truth.
    let score = |name: &str, truth: &[u8], pred: &[u8]| {
        let mut c = Confusion::default();
        c.add_all(truth, pred);
        let (acc, miou) = (c.accuracy(), c.miou());
        eprintln!(
            "bundled {name} model on test seed 11: pixel accuracy {acc:.4}, mIoU {miou:.4}, IoU {:?}",
            c.iou()
        );
        (acc, miou, c.iou().to_vec())
    };
    let (acc, miou, iou) = score("view", &truth, &pred);
    // Measured 0.990 and 0.934 with the 9500-step model (a table-only guess
    // scores about 0.85 and 0.21).
    assert!(acc > 0.98, "view pixel accuracy {acc}");
    assert!(miou > 0.9, "view IoU {iou:?}");
    let (acc, miou, iou) = score(
        "map",
        &read(&scene.join("heightmap/labels.png")),
        &read(&labelled.join("heightmap/labels.png")),
    );
    // Measured 0.997 and 0.974 with the 7500-step model.
    assert!(acc > 0.99, "map pixel accuracy {acc}");
    assert!(miou > 0.9, "map IoU {iou:?}");
}

/// The bundled models record the hash of the training configuration in
/// models/ that made them (options added later, such as `zoom_in`, are
/// left out of the hash when unset), so models/README.md's commands
/// reproduce and resume their runs.
#[test]
fn bundled_models_record_their_training_configuration() {
    use viewmap::segnet::train::TrainConfig;
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for (config, model) in [("view-context.toml", "view.vmnet"), ("map-train.toml", "map.vmnet")] {
        let recorded = Model::load(&models.join(model)).unwrap().training.config_hash;
        assert_eq!(
            TrainConfig::load(&models.join(config)).unwrap().hash(),
            recorded,
            "{config}"
        );
    }
}

/// The bundled models are calibrated (`viewmap calibrate`): each carries
/// the fit's record, whose offsets are per class, whose validation mIoU
/// rose, and which names the uncalibrated file (in git history) by hash.
#[test]
fn bundled_models_are_calibrated_and_name_their_uncalibrated_file() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for name in ["view.vmnet", "map.vmnet"] {
        let bundled = Model::load(&models.join(name)).unwrap();
        let record = bundled.calibration.clone().expect("calibrated");
        assert_eq!(record.offsets.len(), viewmap::classes::NUM_CLASSES, "{name}");
        assert!(record.miou_after > record.miou_before, "{name}: {record:?}");
        assert_eq!(record.uncalibrated_sha256.len(), 64, "{name}");
        assert!(
            record.uncalibrated_sha256.chars().all(|c| c.is_ascii_hexdigit()),
            "{name}"
        );
    }
}

/// Out-of-range training options are refused, naming the file and the key.
#[test]
fn bad_training_configurations_name_file_and_key() {
    use viewmap::segnet::train::TrainConfig;
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "zoom_in = 0.5\n").unwrap();
    let err = TrainConfig::load(&bad).unwrap_err().to_string();
    assert!(err.contains("bad.toml") && err.contains("zoom_in"), "{err}");
}

/// tools/view_confusion.py --per-scene against a hand count on a 4x2
/// view (python3 with numpy and Pillow, as the dataset reader's test).
#[test]
fn view_confusion_tool_counts_a_scene_by_hand() {
    if !common::python_with_numpy_and_pillow() {
        return;
    }
    let t = tempfile::tempdir().unwrap();
    let (truth, predicted) = (t.path().join("data/test/000000"), t.path().join("out/000000"));
    let write = |dir: &Path, labels: [u8; 8]| {
        std::fs::create_dir_all(dir.join("views")).unwrap();
        image::GrayImage::from_raw(4, 2, labels.to_vec())
            .unwrap()
            .save(dir.join("views/000000_labels.png"))
            .unwrap();
    };
    // Remote: one found, one called keyboard; two keyboard pixels and one
    // table pixel called remote; the unlabelled (255) pixel is not counted.
    write(&truth, [0, 1, 1, 2, 2, 2, 0, 255]);
    write(&predicted, [0, 1, 2, 1, 1, 2, 1, 0]);
    std::fs::write(
        truth.join("scene.json"),
        r#"{"objects": [{"class_id": 1, "instance": "remote_control/007"},
                         {"class_id": 2, "instance": "keyboard/003", "asset": {"params": {"layout": "compact75"}}},
                         {"class_id": 2, "instance": "keyboard/004"}]}"#,
    )
    .unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/view_confusion.py");
    let r = Command::new("python3")
        .arg(script)
        .arg("--per-scene")
        .arg(t.path().join("out"))
        .arg("000000")
        .env("VIEWMAP_DATA", t.path().join("data"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        stdout.contains(
            "000000 remote IoU 0.200 precision 0.250 recall 0.500 pixels 2 false 3 \
             (keyboard 2, table 1, plane 0) remotes remote_control/007; \
             keyboards keyboard/003 (compact75), keyboard/004"
        ),
        "{stdout}"
    );
}
