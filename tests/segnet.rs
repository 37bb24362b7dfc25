//! Labelling networks: learning, files, receptive field, exact tiling,
//! refusals, resume, and the label command.

use std::path::{Path, PathBuf};
use std::process::Command;

use viewmap::metrics::Confusion;
use viewmap::random::Rng;
use viewmap::segnet::evaluate::EvaluationReport;
use viewmap::segnet::file::{InputSpec, Metrics, Model, Task, TrainingRecord};
use viewmap::segnet::infer::{Input, label_map_single, label_map_sliding_window, label_map_tiled, predict};
use viewmap::segnet::loss::cross_entropy;
use viewmap::segnet::ops::Tensor;
use viewmap::segnet::optim::{Adam, AdamConfig};
use viewmap::segnet::{ArchConfig, Network};

mod common;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_viewmap"))
}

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

/// `net` with `offsets` added to its classifier's bias, by hand (what a
/// calibrated model must be).
fn with_class_offsets(net: &Network, offsets: &[f32]) -> Network {
    let mut out = net.clone();
    let bias = out.classifier.bias.as_mut().expect("the classifier has a bias");
    assert_eq!(bias.len(), offsets.len());
    for (b, o) in bias.iter_mut().zip(offsets) {
        *b += o;
    }
    out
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
    let sliding = label_map_sliding_window(&m, &img, [240, 120 + 2 * 48]);
    let diff = single.iter().zip(&sliding).map(|(a, b)| (a - b).abs());
    let (max, mean) = diff.fold((0.0f32, 0.0f64), |(m, s), d| (m.max(d), s + f64::from(d)));
    eprintln!(
        "seed's sliding window vs one pass: max |dp| {max:.4}, mean {:.6} (pooling phase shifts)",
        mean / single.len() as f64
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

fn tiny_dataset(dir: &Path) {
    let cfg = dir.join("tiny.toml");
    std::fs::write(
        &cfg,
        "[render]\nheightmap_resolution = 129\nviews = 3\ncrops = 3\ncrop_size = [64, 48]\ncrop_source = \"rendered\"\n\
         view_spp = 1\n[camera]\nwidth = 80\nheight = 64\n[trajectory]\nframes = 10\n\
         [dataset]\nscenes = { train = 3, val = 1, test = 1 }\n",
    )
    .unwrap();
    let out = bin()
        .args(["generate", "--quiet", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("data"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// `viewmap train` end to end; a resumed run equals an uninterrupted one;
/// `viewmap label` writes probabilities and labels.
#[test]
fn train_resume_and_label_commands() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    tiny_dataset(t);
    let cfg = t.join("train.toml");
    std::fs::write(
        &cfg,
        "batch = 2\nsteps = 6\nval_every = 3\nval_samples = 2\ncheckpoint_every = 3\nzoom_in = 1.5\n\
         [arch]\nwidths = [4, 8]\nconvs_per_stage = 1\nrgb_channels = 3\ngeometry_channels = 2\nclasses = 4\ndropout = 0.1\n",
    )
    .unwrap();
    let train = |out: &Path, steps: &str, resume: bool| {
        let mut c = bin();
        c.args(["train", "--quiet", "--task", "view", "--data"])
            .arg(t.join("data"))
            .arg("--out")
            .arg(out);
        c.arg("--config").arg(&cfg).args(["--steps", steps]);
        if resume {
            c.arg("--resume");
        } else if out.ends_with("b.vmnet") {
            // Interrupted by the time limit at its first checkpoint.
            c.args(["--max-minutes", "0"]);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let straight = t.join("a.vmnet");
    let stdout = train(&straight, "6", false);
    assert!(stdout.contains("test mIoU"), "{stdout}");
    let split = t.join("b.vmnet");
    let stopped = train(&split, "6", false);
    assert!(
        stopped.contains("stopped at the time limit after step 3 of 6"),
        "{stopped}"
    );
    train(&split, "6", true);
    // Resuming on other data is refused: batches are drawn from the sample
    // list, so the run would not continue. `half` indexes 2 of the 3 train scenes.
    let half = t.join("half");
    run_ok(
        bin()
            .args(["generate", "--quiet", "--config"])
            .arg(t.join("tiny.toml"))
            .arg("--out")
            .arg(&half)
            .args(["--split", "train", "--shard", "0/2"]),
    );
    run_ok(bin().arg("index").arg(&half));
    let o = bin()
        .args(["train", "--quiet", "--task", "view", "--data"])
        .arg(&half)
        .arg("--out")
        .arg(&split)
        .arg("--config")
        .arg(&cfg)
        .args(["--steps", "9", "--resume"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("was trained on 3 train scenes (9 samples)") && err.contains("indexes 2 (6)"),
        "{err}"
    );
    let a = Model::load(Path::new(&format!("{}.last", straight.display()))).unwrap();
    let b = Model::load(Path::new(&format!("{}.last", split.display()))).unwrap();
    assert_eq!(a.network, b.network, "a resumed run must equal an uninterrupted one");
    let best = Model::load(&straight).unwrap();
    assert!(best.metrics.val_miou.is_some() && best.metrics.test_iou.len() == 4);
    assert_eq!(best.training.batch, 2);
    // The zoom-in augmentation (drawn per sample like the rest, so the
    // resumed run above equals the straight one with it) is recorded.
    assert_eq!(best.training.zoom_in, Some(1.5));
    // 3 train scenes of 3 views each (tiny_dataset).
    assert_eq!(
        (best.training.train_scenes, best.training.train_samples),
        (Some(3), Some(9))
    );
    assert!(Path::new(&format!("{}.curve.json", straight.display())).exists());

    // `viewmap evaluate` on the whole test split reproduces the test figures
    // the run recorded (the model file holds them); its precision and
    // recall agree with its IoU (1/IoU = 1/p + 1/r - 1); a spread subset
    // counts fewer pixels; a map evaluation of a view model is refused.
    let evaluate = |samples: Option<&str>, json: &Path| {
        let mut c = bin();
        c.args(["evaluate", "--quiet", "--task", "view", "--data"])
            .arg(t.join("data"))
            .arg("--model")
            .arg(&straight)
            .arg("--json")
            .arg(json);
        if let Some(n) = samples {
            c.args(["--samples", n]);
        }
        run_ok(&mut c);
        serde_json::from_slice::<EvaluationReport>(&std::fs::read(json).unwrap()).unwrap()
    };
    let whole = evaluate(None, &t.join("eval.json"));
    assert_eq!(
        (whole.split.as_str(), whole.samples, whole.split_samples),
        ("test", 3, 3)
    );
    assert_eq!(whole.iou, best.metrics.test_iou);
    assert_eq!(Some(whole.miou), best.metrics.test_miou);
    for c in 0..4 {
        if let (Some(iou), Some(p), Some(r)) = (whole.iou[c], whole.precision[c], whole.recall[c])
            && iou > 0.0
        {
            assert!((1.0 / iou - (1.0 / p + 1.0 / r - 1.0)).abs() < 1e-9, "class {c}");
        }
    }
    let part = evaluate(Some("2"), &t.join("eval2.json"));
    assert_eq!(part.samples, 2);
    assert!(part.confusion.total() < whole.confusion.total() && part.confusion.total() > 0);
    let o = bin()
        .args(["evaluate", "--quiet", "--task", "map", "--data"])
        .arg(t.join("data"))
        .arg("--model")
        .arg(&straight)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("a.vmnet"), "{err}");

    // `viewmap calibrate` fits class offsets on val (into a new folder) and
    // writes a model that differs from its input only by those offsets on
    // the classifier bias; its val mIoU with them (as `viewmap evaluate`
    // measures it) is the recorded one and not below the input's; its test
    // figures are what `viewmap evaluate` measures; it names the input's
    // hash; writing over the input is refused.
    let calibrated = t.join("cal/a-cal.vmnet");
    let o = bin()
        .args([
            "calibrate",
            "--quiet",
            "--task",
            "view",
            "--range",
            "2",
            "--step",
            "0.05",
            "--data",
        ])
        .arg(t.join("data"))
        .arg("--model")
        .arg(&straight)
        .arg("--out")
        .arg(&calibrated)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("val mIoU") && stdout.contains("test mIoU"), "{stdout}");
    let cal = Model::load(&calibrated).unwrap();
    let record = cal.calibration.clone().expect("a calibration record");
    assert_eq!(
        record.uncalibrated_sha256,
        viewmap::checksum::sha256_hex(&std::fs::read(&straight).unwrap())
    );
    assert_eq!((record.split.as_str(), record.samples), ("val", 3));
    assert!(record.miou_after >= record.miou_before, "{record:?}");
    assert_eq!(cal.network, with_class_offsets(&best.network, &record.offsets));
    assert_eq!(
        (&cal.training, &cal.metrics.val_miou),
        (&best.training, &best.metrics.val_miou)
    );
    let evaluate_model = |model: &Path, split: &str, json: &Path| {
        run_ok(
            bin()
                .args(["evaluate", "--quiet", "--task", "view", "--split", split, "--data"])
                .arg(t.join("data"))
                .arg("--model")
                .arg(model)
                .arg("--json")
                .arg(json),
        );
        serde_json::from_slice::<EvaluationReport>(&std::fs::read(json).unwrap()).unwrap()
    };
    let val_before = evaluate_model(&straight, "val", &t.join("val-a.json"));
    let val_after = evaluate_model(&calibrated, "val", &t.join("val-cal.json"));
    assert!((val_before.miou - record.miou_before).abs() < 1e-12);
    assert!((val_after.miou - record.miou_after).abs() < 1e-12);
    let test_after = evaluate_model(&calibrated, "test", &t.join("test-cal.json"));
    assert_eq!(Some(test_after.miou), cal.metrics.test_miou);
    assert_eq!(test_after.iou, cal.metrics.test_iou);
    let info = bin().arg("info").arg("--model").arg(&calibrated).output().unwrap();
    assert!(String::from_utf8_lossy(&info.stdout).contains("calibrated: class offsets"));
    let o = bin()
        .args(["calibrate", "--quiet", "--task", "view", "--data"])
        .arg(t.join("data"))
        .arg("--model")
        .arg(&calibrated)
        .arg("--out")
        .arg(&calibrated)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("is the input model"), "{err}");

    // Fine-tuning: --init starts from a model's weights. With lr 0 the
    // weights stay the starting model's (a fresh start would not), and the
    // file records the start's hash and steps.
    let ft_cfg = t.join("ft.toml");
    std::fs::write(
        &ft_cfg,
        std::fs::read_to_string(&cfg)
            .unwrap()
            .replace("steps = 6\n", "steps = 6\nseed = 5\n")
            + "[optimizer]\nlr = 0.0\n",
    )
    .unwrap();
    let fine_tune = |init: &Path, config: &Path, out: &Path, resume: bool| {
        let mut c = bin();
        c.args(["train", "--quiet", "--task", "view", "--steps", "3", "--data"])
            .arg(t.join("data"))
            .arg("--init")
            .arg(init)
            .arg("--config")
            .arg(config)
            .arg("--out")
            .arg(out);
        if resume {
            c.arg("--resume");
        }
        c.output().unwrap()
    };
    let tuned = t.join("tuned.vmnet");
    let o = fine_tune(&straight, &ft_cfg, &tuned, false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let tuned_model = Model::load(Path::new(&format!("{}.last", tuned.display()))).unwrap();
    assert_eq!(tuned_model.network.classifier, best.network.classifier);
    assert_ne!(
        Network::new(best.network.arch.clone(), 5).classifier,
        best.network.classifier
    );
    let record = Model::load(&tuned).unwrap().training.init.expect("init recorded");
    assert_eq!(record.file, "a.vmnet");
    assert_eq!(
        record.sha256,
        viewmap::checksum::sha256_hex(&std::fs::read(&straight).unwrap())
    );
    assert_eq!(
        (record.steps, record.config_hash),
        (best.training.steps, best.training.config_hash.clone())
    );
    // Resuming it from another start, or starting from another
    // architecture, is refused with the file named.
    let o = fine_tune(&split, &ft_cfg, &tuned, true);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("was not started from"), "{err}");
    // The fine-tuning configuration with other widths.
    let with_widths = |name: &str, widths: &str| {
        let path = t.join(name);
        std::fs::write(
            &path,
            std::fs::read_to_string(&ft_cfg)
                .unwrap()
                .replace("widths = [4, 8]", &format!("widths = {widths}")),
        )
        .unwrap();
        path
    };
    let wide_cfg = with_widths("wide.toml", "[4, 4]");
    let o = fine_tune(&straight, &wide_cfg, &t.join("wide.vmnet"), false);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("a.vmnet") && err.contains("architecture"),
        "{err}"
    );
    // Growing: a configuration that appends a stage starts from the
    // start's stages (the new decoder step comes first), and says so.
    let deep_cfg = with_widths("deep.toml", "[4, 8, 8]");
    let deep = t.join("deep.vmnet");
    let o = fine_tune(&straight, &deep_cfg, &deep, false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let grown = Model::load(Path::new(&format!("{}.last", deep.display()))).unwrap();
    assert_eq!(grown.network.arch.widths, [4, 8, 8]);
    for b in 0..2 {
        for s in 0..2 {
            let conv = |n: &Network| n.encoder[b][s].iter().map(|m| m.conv.clone()).collect::<Vec<_>>();
            assert_eq!(conv(&grown.network), conv(&best.network), "encoder {b} stage {s}");
        }
    }
    assert_eq!(grown.network.decoder[1][0].conv, best.network.decoder[0][0].conv);
    assert_eq!(grown.network.classifier, best.network.classifier);
    let record = Model::load(&deep).unwrap().training.init.expect("init recorded");
    assert_eq!(record.grown_from, Some(vec![4, 8]));
    let info = bin().args(["info", "--model"]).arg(&deep).output().unwrap();
    let info = String::from_utf8_lossy(&info.stdout);
    assert!(info.contains("grown from widths [4, 8]"), "{info}");
    assert!(info.contains("on 3 scenes (9 samples)"), "{info}");
    // Widening: a configuration with wider stages starts from the start's
    // function (Network::widen), its old channels kept, and says so.
    let broad_cfg = with_widths("broad.toml", "[6, 8]");
    let broad = t.join("broad.vmnet");
    let o = fine_tune(&straight, &broad_cfg, &broad, false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let record = Model::load(&broad).unwrap().training.init.expect("init recorded");
    assert_eq!((record.widened_from, record.grown_from), (Some(vec![4, 8]), None));
    assert_eq!(
        Model::load(&broad).unwrap().network.arch.widths,
        [6, 8],
        "the widened architecture is the configuration's"
    );
    let info = bin().args(["info", "--model"]).arg(&broad).output().unwrap();
    let info = String::from_utf8_lossy(&info.stdout);
    assert!(info.contains("widened from widths [4, 8]"), "{info}");
    // Global context: the start's layers are copied and the module added
    // (its output layer at zero until trained), and the file says so.
    let context_cfg = with_widths("context.toml", "[4, 8]\nglobal_context = true");
    let context = t.join("context.vmnet");
    let o = fine_tune(&straight, &context_cfg, &context, false);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let with_context = Model::load(&context).unwrap();
    assert!(with_context.training.init.expect("init recorded").context_added);
    assert!(with_context.network.context.is_some());
    let info = bin().args(["info", "--model"]).arg(&context).output().unwrap();
    let info = String::from_utf8_lossy(&info.stdout);
    assert!(
        info.contains("and global context") && info.contains("given a global-context module"),
        "{info}"
    );

    // Hard-example sampling: refused without a starting network; with one,
    // every training view's loss under it is listed (and equals the
    // class-weighted cross-entropy of its probabilities, computed here),
    // and an interrupted run resumes exactly.
    let hard_cfg = t.join("hard.toml");
    std::fs::write(
        &hard_cfg,
        std::fs::read_to_string(&cfg)
            .unwrap()
            .replace("zoom_in = 1.5\n", "hard_examples = 0.5\nseed = 6\n"),
    )
    .unwrap();
    // `viewmap train --task TASK` on the tiny dataset.
    let train_on_tiny = |task: &str, config: &Path, out: &Path| {
        let mut c = bin();
        c.args(["train", "--quiet", "--task", task, "--data"])
            .arg(t.join("data"))
            .arg("--config")
            .arg(config)
            .arg("--out")
            .arg(out);
        c
    };
    let o = train_on_tiny("view", &hard_cfg, &t.join("nohard.vmnet"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("needs --init"), "{err}");
    let hard_run = |config: &Path, out: &Path, resume: bool, stop: bool| {
        let mut c = train_on_tiny("view", config, out);
        c.arg("--init").arg(&straight);
        if resume {
            c.arg("--resume");
        }
        if stop {
            c.args(["--max-minutes", "0"]);
        }
        run_ok(&mut c);
    };
    let (hard_a, hard_b) = (t.join("hard-a.vmnet"), t.join("hard-b.vmnet"));
    hard_run(&hard_cfg, &hard_a, false, false);
    hard_run(&hard_cfg, &hard_b, false, true);
    hard_run(&hard_cfg, &hard_b, true, false);
    let last = |p: &Path| Model::load(Path::new(&format!("{}.last", p.display()))).unwrap();
    assert!(
        last(&hard_a).network == last(&hard_b).network,
        "a resumed hard-example run must equal an uninterrupted one"
    );
    assert_eq!(last(&hard_a).training.steps, 6);
    let hard_model = Model::load(&hard_a).unwrap();
    assert_eq!(hard_model.training.hard_examples, Some(0.5));
    let info = bin().args(["info", "--model"]).arg(&hard_a).output().unwrap();
    let info = String::from_utf8_lossy(&info.stdout);
    assert!(
        info.contains("50 % of them from samples drawn by the starting network's loss"),
        "{info}"
    );
    let listing: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(format!("{}.hard.json", hard_a.display())).unwrap()).unwrap();
    assert_eq!(listing.len(), 9, "3 train scenes of 3 views");
    assert_eq!(listing[4]["sample"], "train/000001/views/000001");
    let start = Model::load(&straight).unwrap();
    let weights = &hard_model.training.class_weights;
    let stem = t.join("data/train/000001/views/000001");
    let (w, h, rgb) = viewmap::io::png::read_rgb8(&PathBuf::from(format!("{}_rgb.png", stem.display()))).unwrap();
    let (_, _, depth) = viewmap::io::exr::read_y(&PathBuf::from(format!("{}_depth.exr", stem.display()))).unwrap();
    let (_, _, labels) =
        viewmap::io::png::read_gray8(&PathBuf::from(format!("{}_labels.png", stem.display()))).unwrap();
    let hw = (w * h) as usize;
    let probs = predict(
        &start,
        &Input {
            width: w as usize,
            height: h as usize,
            rgb: &rgb,
            geometry: &depth,
        },
    );
    let (mut sum, mut total) = (0.0f64, 0.0f64);
    for (p, &l) in labels.iter().enumerate() {
        if l != 255 {
            let wl = f64::from(weights[l as usize]);
            sum -= wl * f64::from(probs[l as usize * hw + p]).ln();
            total += wl;
        }
    }
    let listed = listing[4]["score"].as_f64().unwrap();
    assert!(
        listed > 0.0 && (listed - sum / total).abs() < 1e-4 * (sum / total),
        "{listed} vs {}",
        sum / total
    );
    // Scored by the share of wrongly labelled pixels instead, counted here.
    let errors_cfg = t.join("hard-errors.toml");
    std::fs::write(
        &errors_cfg,
        std::fs::read_to_string(&hard_cfg).unwrap().replace(
            "hard_examples = 0.5\n",
            "hard_examples = 0.5\nhard_example_score = \"errors\"\n",
        ),
    )
    .unwrap();
    let hard_errors = t.join("hard-errors.vmnet");
    hard_run(&errors_cfg, &hard_errors, false, false);
    let listing: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(format!("{}.hard.json", hard_errors.display())).unwrap()).unwrap();
    let (mut wrong, mut labelled) = (0usize, 0usize);
    for (p, &l) in labels.iter().enumerate() {
        if l != 255 {
            let best = (0..4)
                .max_by(|&a, &b| probs[a * hw + p].total_cmp(&probs[b * hw + p]))
                .unwrap();
            wrong += usize::from(best != l as usize);
            labelled += 1;
        }
    }
    let share = wrong as f64 / labelled as f64;
    assert!(
        (listing[4]["score"].as_f64().unwrap() - share).abs() < 1e-6,
        "{} vs {share}",
        listing[4]["score"]
    );
    let info = bin().args(["info", "--model"]).arg(&hard_errors).output().unwrap();
    let info = String::from_utf8_lossy(&info.stdout);
    assert!(info.contains("drawn by the starting network's error share"), "{info}");

    // A map model for the label command.
    let map_out = t.join("map.vmnet");
    let train_map = |config: &Path| {
        let mut c = train_on_tiny("map", config, &map_out);
        c.args(["--steps", "2"]);
        c
    };
    // Map crops keep their scale: a zoom-in is refused for them.
    let o = train_map(&cfg).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("zoom_in") && err.contains("train.toml"),
        "{err}"
    );
    let map_cfg = t.join("map.toml");
    std::fs::write(
        &map_cfg,
        std::fs::read_to_string(&cfg).unwrap().replace("zoom_in = 1.5\n", ""),
    )
    .unwrap();
    // A map network must keep a bounded receptive field.
    let map_context_cfg = t.join("map-context.toml");
    std::fs::write(
        &map_context_cfg,
        std::fs::read_to_string(&map_cfg)
            .unwrap()
            .replace("widths = [4, 8]", "widths = [4, 8]\nglobal_context = true"),
    )
    .unwrap();
    let o = train_map(&map_context_cfg).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("global_context is for view networks"),
        "{err}"
    );
    run_ok(&mut train_map(&map_cfg));
    let scene = t.join("data/test/000000");
    let labelled = t.join("labelled");
    run_ok(
        bin()
            .args(["label", "--view-model"])
            .arg(&straight)
            .arg("--map-model")
            .arg(&map_out)
            .arg("--input")
            .arg(&scene)
            .arg("--out")
            .arg(&labelled),
    );
    let (shape, probs) = viewmap::io::npy::read_f32(&labelled.join("views/000002_probs.npy")).unwrap();
    assert_eq!(shape, vec![4, 64, 80]);
    let hw = 64 * 80;
    for i in (0..hw).step_by(97) {
        let s: f32 = (0..4).map(|c| probs[c * hw + i]).sum();
        assert!((s - 1.0).abs() < 1e-5);
    }
    let (w, h, labels) = viewmap::io::png::read_gray8(&labelled.join("heightmap/labels.png")).unwrap();
    assert_eq!((w, h), (129, 129));
    assert!(labels.iter().all(|&l| l < 4 || l == 255));
    // The fused-map probabilities feed `viewmap fuse --probs` conventions: (C, H, W).
    let (shape, _) = viewmap::io::npy::read_f32(&labelled.join("heightmap/probs.npy")).unwrap();
    assert_eq!(shape, vec![4, 129, 129]);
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
