//! Labelling networks: learning, files, receptive field, exact tiling,
//! refusals, resume, and the label command.

use std::path::Path;
use std::process::Command;

use viewmap::metrics::Confusion;
use viewmap::random::Rng;
use viewmap::segnet::file::{InputSpec, Metrics, Model, Task, TrainingRecord};
use viewmap::segnet::infer::{
    Input, label_map_single, label_map_sliding_window, label_map_tiled, predict, predict_with_stem, rgb_stem,
};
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
        splits: None,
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

/// A colour image's RGB stem, shared by views that differ only in depth,
/// gives the bits of a whole pass: on the bundled view network (two conv
/// modules per stage, global context) and on a one-module architecture,
/// at a size that is not a multiple of the stride.
#[test]
fn shared_rgb_stem_gives_the_bits_of_a_whole_pass() {
    let bundled = Model::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/view.vmnet")).unwrap();
    let mut rng = Rng::new(31);
    for (m, w, h) in [(bundled, 100, 52), (model(small_arch(), Task::View, 3), 37, 22)] {
        let (rgb, geo) = random_input(&mut rng, w, h);
        let stem = rgb_stem(&m, w, h, &rgb);
        let mut differ = 0;
        for k in 0..3 {
            // Another depth image each time, over the same colours.
            let depth: Vec<f32> = geo.iter().map(|&g| g * (1.0 + 0.5 * k as f32) + 0.2).collect();
            let img = Input {
                width: w,
                height: h,
                rgb: &rgb,
                geometry: &depth,
            };
            let whole = predict(&m, &img);
            let shared = predict_with_stem(&m, &stem, &depth);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&shared), bits(&whole), "{w}x{h}, depth {k}");
            if k > 0 {
                differ += usize::from(whole != predict(&m, &Input { geometry: &geo, ..img }));
            }
        }
        assert_eq!(
            differ, 2,
            "depth must change the output, or the comparison proves nothing"
        );
    }
}

/// Inference that takes its inputs, and drops them once the first layers
/// have read them, gives the bits of inference on borrowed inputs: on the
/// bundled view network (two modules per stage, global context) and on
/// one module per stage (the first module's other branch).
#[test]
fn owned_inputs_give_the_bits_of_borrowed_ones() {
    use viewmap::segnet::nhwc::Activations;
    let bundled = Model::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/view.vmnet")).unwrap();
    let mut rng = Rng::new(33);
    let mut random = |c: usize, h: usize, w: usize| {
        Activations::from_nchw(&Tensor::from_vec(
            1,
            c,
            h,
            w,
            (0..c * h * w).map(|_| rng.normal() as f32).collect(),
        ))
    };
    for m in [bundled, model(small_arch(), Task::View, 4)] {
        let s = m.network.arch.stride();
        let (h, w) = (3 * s, 5 * s);
        let (rgb, geo) = (random(3, h, w), random(2, h, w));
        let borrowed = m.network.infer_nhwc(&rgb, &geo);
        let other = m.network.infer_nhwc(&rgb, &random(2, h, w));
        assert_ne!(borrowed.data, other.data, "the depth input must matter");
        let owned = m.network.infer_nhwc_owned(rgb.clone(), geo.clone());
        let bits = |a: &Activations| a.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&owned), bits(&borrowed));
    }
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

/// An f64 image: (channels, h, w, values).
struct F64Image {
    c: usize,
    h: usize,
    w: usize,
    v: Vec<f64>,
}

/// The network's inference in f64 from the definitions (3x3 same-padded
/// convolutions, batch norm on running statistics, ReLU, 2x2 max pooling,
/// nearest upsampling, the global context, the 1x1 classifier): the exact
/// answer both fp32 paths are measured against.
fn infer_f64(net: &Network, rgb: &Tensor, geo: &Tensor) -> Vec<f64> {
    use rayon::prelude::*;
    use viewmap::segnet::model::ConvModule;
    let to64 = |t: &Tensor| F64Image {
        c: t.c,
        h: t.h,
        w: t.w,
        v: t.data.iter().map(|&x| f64::from(x)).collect(),
    };
    let conv = |x: &F64Image, m: &ConvModule| -> F64Image {
        let (h, w, cin, cout) = (x.h, x.w, x.c, m.conv.cout);
        let eps = f64::from(viewmap::segnet::ops::BN_EPS);
        let v: Vec<f64> = (0..cout)
            .into_par_iter()
            .flat_map_iter(|co| {
                let mut plane = vec![0.0f64; h * w];
                for ci in 0..cin {
                    let src = &x.v[ci * h * w..(ci + 1) * h * w];
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let k = f64::from(m.conv.weight[(co * cin + ci) * 9 + ky * 3 + kx]);
                            for y in 0..h {
                                let sy = y as isize + ky as isize - 1;
                                if sy < 0 || sy >= h as isize {
                                    continue;
                                }
                                for xx in 0..w {
                                    let sx = xx as isize + kx as isize - 1;
                                    if sx >= 0 && sx < w as isize {
                                        plane[y * w + xx] += k * src[sy as usize * w + sx as usize];
                                    }
                                }
                            }
                        }
                    }
                }
                let bn = &m.bn;
                let scale = f64::from(bn.gamma[co]) / (f64::from(bn.running_var[co]) + eps).sqrt();
                let shift = f64::from(bn.beta[co]) - f64::from(bn.running_mean[co]) * scale;
                plane.into_iter().map(move |v| (v * scale + shift).max(0.0))
            })
            .collect();
        F64Image { c: cout, h, w, v }
    };
    let add = |a: &mut F64Image, b: &F64Image| a.v.iter_mut().zip(&b.v).for_each(|(a, b)| *a += b);
    let pool = |x: &F64Image| {
        let (h, w) = (x.h / 2, x.w / 2);
        let mut v = vec![0.0; x.c * h * w];
        for c in 0..x.c {
            for y in 0..h {
                for xx in 0..w {
                    let at = |dy: usize, dx: usize| x.v[(c * x.h + 2 * y + dy) * x.w + 2 * xx + dx];
                    v[(c * h + y) * w + xx] = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
                }
            }
        }
        F64Image { c: x.c, h, w, v }
    };
    let up = |x: &F64Image| {
        let (h, w) = (2 * x.h, 2 * x.w);
        let mut v = vec![0.0; x.c * h * w];
        for c in 0..x.c {
            for y in 0..h {
                for xx in 0..w {
                    v[(c * h + y) * w + xx] = x.v[(c * x.h + y / 2) * x.w + xx / 2];
                }
            }
        }
        F64Image { c: x.c, h, w, v }
    };
    let (mut a, mut b) = (to64(rgb), to64(geo));
    let mut skips = Vec::new();
    let stages = net.arch.stages();
    for s in 0..stages {
        for j in 0..net.arch.convs_per_stage {
            a = conv(&a, &net.encoder[0][s][j]);
            b = conv(&b, &net.encoder[1][s][j]);
        }
        add(&mut a, &b);
        if s + 1 < stages {
            let pooled = pool(&a);
            skips.push(std::mem::replace(&mut a, pooled));
            b = pool(&b);
        }
    }
    if let Some(g) = &net.context {
        let (c, hw) = (g.channels, a.h * a.w);
        let mean: Vec<f64> = (0..c)
            .map(|ch| a.v[ch * hw..(ch + 1) * hw].iter().sum::<f64>() / hw as f64)
            .collect();
        let hidden: Vec<f64> = (0..c)
            .map(|k| {
                let s: f64 = (0..c).map(|j| f64::from(g.hidden_weight[k * c + j]) * mean[j]).sum();
                (f64::from(g.hidden_bias[k]) + s).max(0.0)
            })
            .collect();
        for ch in 0..c {
            let z: f64 = f64::from(g.out_bias[ch])
                + (0..c)
                    .map(|k| f64::from(g.out_weight[ch * c + k]) * hidden[k])
                    .sum::<f64>();
            a.v[ch * hw..(ch + 1) * hw].iter_mut().for_each(|v| *v += z);
        }
    }
    for (d, step) in net.decoder.iter().enumerate() {
        let s = stages - 2 - d;
        a = conv(&up(&a), &step[0]);
        add(&mut a, &skips[s]);
        a = conv(&a, &step[1]);
    }
    let cl = &net.classifier;
    let hw = a.h * a.w;
    let mut logits = vec![0.0f64; cl.cout * hw];
    for co in 0..cl.cout {
        let bias = cl.bias.as_ref().map_or(0.0, |b| f64::from(b[co]));
        for p in 0..hw {
            logits[co * hw + p] = bias
                + (0..cl.cin)
                    .map(|ci| f64::from(cl.weight[co * cl.cin + ci]) * a.v[ci * hw + p])
                    .sum::<f64>();
        }
    }
    // Softmax per pixel.
    let c = cl.cout;
    for p in 0..hw {
        let max = (0..c).map(|k| logits[k * hw + p]).fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = (0..c).map(|k| (logits[k * hw + p] - max).exp()).sum();
        for k in 0..c {
            logits[k * hw + p] = (logits[k * hw + p] - max).exp() / sum;
        }
    }
    logits
}

/// Inference's direct NHWC kernels (Winograd for most layers) against the
/// im2col + GEMM path the training uses, both against the exact (f64)
/// answer, on both bundled models and a rendered test scene's views and
/// height map. Neither fp32 path is exact: the deep view network (with
/// its global context) turns rounding into probability differences of
/// about 1e-4, so the direct kernels must be as close to the exact
/// answer as the GEMM path within a small factor, and give the same
/// label wherever the exact answer's top two classes are more than 1e-3
/// apart.
#[test]
fn direct_kernels_are_as_exact_as_the_gemm_path_on_the_bundled_models() {
    use viewmap::segnet::label::load_model;
    use viewmap::segnet::loss::softmax;
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("scene");
    run_ok(
        bin()
            .args([
                "render", "--seed", "11", "--split", "test", "--views", "2", "--crops", "0",
            ])
            .args(["--no-previews", "--out"])
            .arg(&scene),
    );
    let mut cases = Vec::new();
    for v in 0..2 {
        let rgb = viewmap::io::png::read_rgb8(&scene.join(format!("views/{v:06}_rgb.png"))).unwrap();
        let depth = viewmap::io::exr::read_y(&scene.join(format!("views/{v:06}_depth.exr"))).unwrap();
        cases.push((Task::View, rgb, depth.2));
    }
    let rgb = viewmap::io::png::read_rgb8(&scene.join("heightmap/rgb.png")).unwrap();
    let height = viewmap::io::exr::read_y(&scene.join("heightmap/height.exr")).unwrap();
    cases.push((Task::Map, rgb, height.2));
    for (task, (w, h, rgb), geometry) in cases {
        let model = load_model(None, task).unwrap();
        let spec = &model.input;
        let s = model.network.arch.stride();
        let (w, h) = (w as usize, h as usize);
        let (pw, ph) = (w.div_ceil(s) * s, h.div_ceil(s) * s);
        let mut rgb_t = Tensor::zeros(1, 3, ph, pw);
        let mut geo_t = Tensor::zeros(1, 2, ph, pw);
        for y in 0..h {
            for x in 0..w {
                let (i, o) = (y * w + x, y * pw + x);
                for (c, &v) in rgb[i].iter().enumerate() {
                    rgb_t.data[c * ph * pw + o] = (f32::from(v) / 255.0 - spec.rgb_mean) / spec.rgb_std;
                }
                let g = geometry[i];
                if g.is_finite() && (task == Task::Map || g > 0.0) {
                    geo_t.data[o] = (g - spec.geometry_offset_m) / spec.geometry_scale_m;
                    geo_t.data[ph * pw + o] = 1.0;
                }
            }
        }
        let direct = softmax(&model.network.infer(&rgb_t, &geo_t));
        let reference = softmax(&model.network.infer_gemm(&rgb_t, &geo_t));
        let exact = infer_f64(&model.network, &rgb_t, &geo_t);
        let worst = |t: &Tensor| {
            t.data
                .iter()
                .zip(&exact)
                .map(|(&a, &b)| (f64::from(a) - b).abs())
                .fold(0.0f64, f64::max)
        };
        let between = direct
            .data
            .iter()
            .zip(&reference.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        let (err_direct, err_gemm) = (worst(&direct), worst(&reference));
        let plane = ph * pw;
        let argmax = |p: usize, v: &dyn Fn(usize) -> f64| {
            (0..4)
                .max_by(|&a, &b| v(a * plane + p).total_cmp(&v(b * plane + p)))
                .unwrap()
        };
        let (mut flips, mut clear) = (0, 0);
        for p in 0..plane {
            let mut e: Vec<f64> = (0..4).map(|c| exact[c * plane + p]).collect();
            let truth = argmax(p, &|i| exact[i]);
            e.sort_by(|a, b| b.total_cmp(a));
            if e[0] - e[1] > 1e-3 {
                clear += 1;
                flips += usize::from(argmax(p, &|i| f64::from(direct.data[i])) != truth);
            }
        }
        eprintln!(
            "{task:?}: max |dp| against f64: direct kernels {err_direct:.2e}, im2col + GEMM {err_gemm:.2e}; \
             between them {between:.2e}; {flips} labels differ from f64's of {clear} clear pixels"
        );
        // Measured: 6.5e-5 / 4.9e-5 and 2.8e-5 / 0.9e-5 on the views,
        // 0.8e-5 / 0.7e-5 on the map (separate multiplies and adds round
        // twice where the GEMM's fused multiply-adds round once).
        assert!(
            err_direct <= 1e-4 && err_direct <= 4.0 * err_gemm + 1e-6,
            "{task:?}: direct kernels {err_direct} from the exact answer, GEMM {err_gemm}"
        );
        assert!(between <= 1e-3, "{task:?}: the two paths differ by {between}");
        assert_eq!(flips, 0, "{task:?}: labels changed");
    }
}

/// Inference's packed weights follow the weights: after a change in place
/// (what training and surgery do), a network infers what a fresh copy of
/// it infers, not what it inferred before.
#[test]
fn inference_never_uses_stale_packed_weights() {
    let mut rng = Rng::new(4);
    let mut net = Network::new(small_arch(), 9);
    let (w, h) = (24, 16);
    let rgb = Tensor::from_vec(1, 3, h, w, (0..3 * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect());
    let geo = Tensor::from_vec(1, 2, h, w, (0..2 * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect());
    let before = net.infer(&rgb, &geo);
    assert_eq!(net.infer(&rgb, &geo), before, "the cached packs give the same answer");
    net.encoder[1][0][0].conv.weight[3] += 0.5;
    net.decoder[0][1].bn.running_mean[0] -= 0.25;
    let after = net.infer(&rgb, &geo);
    assert_ne!(after, before, "the change reached the output");
    assert_eq!(after, net.clone().infer(&rgb, &geo), "as a fresh copy infers");
}
