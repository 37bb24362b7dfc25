//! The network commands end to end on a tiny dataset (3 train scenes of 3
//! views): `train` (exact resume, what a model file records, `--init`
//! fine-tuning, growing, widening, global context, hard examples),
//! `evaluate`, `calibrate` and `label`. One test per claim; they share a
//! dataset and a trained view model made once per run (`tiny`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use viewmap::assets::Split;
use viewmap::scene::DepthSensor;
use viewmap::segnet::Network;
use viewmap::segnet::Task;
use viewmap::segnet::data::SampleIndex;
use viewmap::segnet::evaluate::EvaluationReport;
use viewmap::segnet::file::Model;
use viewmap::segnet::infer::{Input, predict};
use viewmap::segnet::train::TrainConfig;

mod common;
use common::bin;

/// The shared fixture: a tiny dataset, a view training configuration and
/// the view model trained from it for 6 steps.
struct Tiny {
    root: PathBuf,
    data: PathBuf,
    cfg: PathBuf,
    straight: PathBuf,
}

/// Runs a command and asserts that it succeeded (showing its stderr if not).
fn run_ok(c: &mut Command) -> Output {
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// A command's stderr, asserting that it failed.
fn failure(c: &mut Command) -> String {
    let o = c.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "expected a failure: {err}");
    err
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn tiny() -> &'static Tiny {
    static TINY: OnceLock<Tiny> = OnceLock::new();
    TINY.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("training-tiny");
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let tiny_toml = root.join("tiny.toml");
        std::fs::write(
            &tiny_toml,
            "[render]\nheightmap_resolution = 129\nviews = 3\ncrops = 3\ncrop_size = [64, 48]\ncrop_source = \"rendered\"\n\
             view_spp = 1\n[camera]\nwidth = 80\nheight = 64\n[trajectory]\nframes = 10\n\
             [dataset]\nscenes = { train = 3, val = 1, test = 1 }\n",
        )
        .unwrap();
        let data = root.join("data");
        run_ok(bin().args(["generate", "--quiet", "--config"]).arg(&tiny_toml).arg("--out").arg(&data));
        let cfg = root.join("train.toml");
        std::fs::write(
            &cfg,
            "batch = 2\nsteps = 6\nval_every = 3\nval_samples = 2\ncheckpoint_every = 3\ndepth_noise_m = 0.002\nzoom_in = 1.5\n\
             [arch]\nwidths = [4, 8]\nconvs_per_stage = 1\nrgb_channels = 3\ngeometry_channels = 2\nclasses = 4\ndropout = 0.1\n",
        )
        .unwrap();
        let straight = root.join("a.vmnet");
        let o = run_ok(train(&data, &cfg, &straight, "view").args(["--steps", "6"]));
        assert!(stdout(&o).contains("test mIoU"), "{}", stdout(&o));
        Tiny {
            root,
            data,
            cfg,
            straight,
        }
    })
}

/// `viewmap train --task TASK` on `data`.
fn train(data: &Path, config: &Path, out: &Path, task: &str) -> Command {
    let mut c = bin();
    c.args(["train", "--quiet", "--task", task, "--data"])
        .arg(data)
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out);
    c
}

/// A fresh folder of the test's own inside the fixture's.
fn workdir(name: &str) -> PathBuf {
    let dir = tiny().root.join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A copy of the fixture's training configuration with `from` replaced by `to`.
fn config_with(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let path = dir.join(name);
    let text = std::fs::read_to_string(&tiny().cfg).unwrap();
    assert!(text.contains(from), "{from}");
    std::fs::write(&path, text.replace(from, to)).unwrap();
    path
}

fn last(p: &Path) -> Model {
    Model::load(Path::new(&format!("{}.last", p.display()))).unwrap()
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

/// A run stopped by `--max-minutes` at its first checkpoint and resumed
/// equals an uninterrupted run (batches, augmentation and dropout depend
/// only on the seed and the step).
#[test]
fn a_resumed_run_equals_an_uninterrupted_one() {
    let t = tiny();
    let dir = workdir("resume");
    let split = dir.join("b.vmnet");
    let o = run_ok(train(&t.data, &t.cfg, &split, "view").args(["--steps", "6", "--max-minutes", "0"]));
    assert!(
        stdout(&o).contains("stopped at the time limit after step 3 of 6"),
        "{}",
        stdout(&o)
    );
    run_ok(train(&t.data, &t.cfg, &split, "view").args(["--steps", "6", "--resume"]));
    assert_eq!(last(&t.straight).network, last(&split).network);
}

/// Training gives the same weights at 1 and 2 threads, twice at 2, at the
/// machine's default (the fixture's run), and by the portable kernels
/// (`VIEWMAP_PORTABLE=1`, what a CPU without AVX2 and FMA runs): every sum
/// has an order fixed by the shapes, not by rayon's work stealing, and
/// every instruction set does the same roundings.
#[test]
fn training_does_not_depend_on_the_thread_count_or_the_cpu() {
    let t = tiny();
    let dir = workdir("threads");
    let straight = Model::load(&t.straight).unwrap().network;
    for (i, (threads, portable)) in [("1", false), ("2", false), ("2", false), ("2", true)]
        .iter()
        .enumerate()
    {
        let out = dir.join(format!("{i}.vmnet"));
        let mut cmd = train(&t.data, &t.cfg, &out, "view");
        cmd.env("RAYON_NUM_THREADS", threads);
        if *portable {
            cmd.env("VIEWMAP_PORTABLE", "1");
        }
        run_ok(&mut cmd);
        assert!(
            Model::load(&out).unwrap().network == straight && last(&out).network == last(&t.straight).network,
            "{threads} threads (run {i}, portable {portable}) trained other weights than the fixture's run"
        );
    }
}

/// Resuming on other data is refused: batches are drawn by index from the
/// sample list, so the run would not continue. `half` indexes 2 of the 3
/// train scenes.
#[test]
fn resuming_on_other_data_is_refused() {
    let t = tiny();
    let dir = workdir("other-data");
    let half = dir.join("half");
    run_ok(
        bin()
            .args(["generate", "--quiet", "--config"])
            .arg(t.root.join("tiny.toml"))
            .arg("--out")
            .arg(&half)
            .args(["--split", "train", "--shard", "0/2"]),
    );
    run_ok(bin().arg("index").arg(&half));
    let run = dir.join("c.vmnet");
    for suffix in ["", ".last", ".state"] {
        std::fs::copy(
            format!("{}{suffix}", t.straight.display()),
            format!("{}{suffix}", run.display()),
        )
        .unwrap();
    }
    let err = failure(train(&half, &t.cfg, &run, "view").args(["--steps", "9", "--resume"]));
    assert!(
        err.contains("was trained on 3 train scenes (9 samples)") && err.contains("indexes 2 (6)"),
        "{err}"
    );
}

/// The best model records its validation and test figures, its batch, its
/// zoom-in and depth-noise augmentation and the scenes and samples it drew from, and a
/// training curve lies beside it.
#[test]
fn a_model_file_records_its_training() {
    let t = tiny();
    let best = Model::load(&t.straight).unwrap();
    assert!(best.metrics.val_miou.is_some() && best.metrics.test_iou.len() == 4);
    assert_eq!(best.training.batch, 2);
    assert_eq!(best.training.zoom_in, Some(1.5));
    assert_eq!(best.training.depth_noise_m, Some(0.002));
    assert_eq!(
        (best.training.train_scenes, best.training.train_samples),
        (Some(3), Some(9))
    );
    assert!(Path::new(&format!("{}.curve.json", t.straight.display())).exists());
    // Train fed it and val picked its checkpoint; test only scored it.
    let splits = best.splits.expect("a split record");
    assert_eq!(splits.splits_seen, [Split::Train, Split::Val]);
    assert_eq!(splits.evaluated_on, [Split::Test]);
    assert!(!splits.saw_test() && splits.notes.is_empty());
}

/// `viewmap note` records a choice made on test figures; `info --model`
/// prints every split record and flags the model; a note needs content
/// and leaves the file untouched when refused.
#[test]
fn a_model_that_saw_the_test_split_is_flagged() {
    let t = tiny();
    let dir = workdir("note");
    let model = dir.join("noted.vmnet");
    std::fs::copy(&t.straight, &model).unwrap();
    let info = |m: &Path| stdout(&run_ok(bin().arg("info").arg("--model").arg(m)));
    let before = info(&model);
    assert!(
        before.contains(
            "splits seen (training, checkpoint selection, calibration, choices): train, val; evaluated on: test"
        ),
        "{before}"
    );
    assert!(!before.contains("WARNING"), "{before}");
    let bytes = std::fs::read(&model).unwrap();
    let err = failure(bin().arg("note").arg("--model").arg(&model));
    assert!(err.contains("nothing to record"), "{err}");
    assert_eq!(std::fs::read(&model).unwrap(), bytes, "a refused note writes nothing");
    run_ok(bin().arg("note").arg("--model").arg(&model).args([
        "--saw",
        "test",
        "--text",
        "variants accepted or refused on test figures",
    ]));
    let after = info(&model);
    assert!(after.contains("train, val, test; evaluated on: test"), "{after}");
    assert!(
        after.contains("note: variants accepted or refused on test figures"),
        "{after}"
    );
    assert!(after.contains("WARNING: this model saw the test split"), "{after}");
    // The weights are the same; only the record changed.
    let (a, b) = (Model::load(&model).unwrap(), Model::load(&t.straight).unwrap());
    assert_eq!(a.network, b.network);
    assert!(a.splits.unwrap().saw_test());
}

/// `viewmap evaluate MODEL --split SPLIT --json FILE`, parsed.
fn evaluate(model: &Path, split: &str, samples: Option<&str>, json: &Path) -> EvaluationReport {
    let mut c = bin();
    c.args(["evaluate", "--quiet", "--task", "view", "--split", split, "--data"])
        .arg(&tiny().data)
        .arg("--model")
        .arg(model)
        .arg("--json")
        .arg(json);
    if let Some(n) = samples {
        c.args(["--samples", n]);
    }
    run_ok(&mut c);
    serde_json::from_slice::<EvaluationReport>(&std::fs::read(json).unwrap()).unwrap()
}

/// `viewmap evaluate` on the whole test split reproduces the test figures
/// the run recorded; its precision and recall agree with its IoU (1/IoU =
/// 1/p + 1/r - 1); a spread subset counts fewer pixels; a map evaluation
/// of a view model is refused naming the file.
#[test]
fn evaluate_reproduces_the_recorded_test_figures() {
    let t = tiny();
    let dir = workdir("evaluate");
    let best = Model::load(&t.straight).unwrap();
    let whole = evaluate(&t.straight, "test", None, &dir.join("eval.json"));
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
    let part = evaluate(&t.straight, "test", Some("2"), &dir.join("eval2.json"));
    assert_eq!(part.samples, 2);
    assert!(part.confusion.total() < whole.confusion.total() && part.confusion.total() > 0);
    let err = failure(
        bin()
            .args(["evaluate", "--quiet", "--task", "map", "--data"])
            .arg(&t.data)
            .arg("--model")
            .arg(&t.straight),
    );
    assert!(err.contains("a.vmnet"), "{err}");
}

/// `viewmap calibrate` fits class offsets on val and writes a model that
/// differs from its input only by those offsets on the classifier bias;
/// its val mIoU with them (as `evaluate` measures it) is the recorded one
/// and not below the input's; its test figures are what `evaluate`
/// measures; it names the input's hash; writing over the input is refused.
#[test]
fn calibrate_moves_only_the_classifier_bias_and_records_the_fit() {
    let t = tiny();
    let dir = workdir("calibrate");
    let calibrated = dir.join("cal/a-cal.vmnet");
    let o = run_ok(
        bin()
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
            .arg(&t.data)
            .arg("--model")
            .arg(&t.straight)
            .arg("--out")
            .arg(&calibrated),
    );
    assert!(
        stdout(&o).contains("val mIoU") && stdout(&o).contains("test mIoU"),
        "{}",
        stdout(&o)
    );
    let best = Model::load(&t.straight).unwrap();
    let cal = Model::load(&calibrated).unwrap();
    let record = cal.calibration.clone().expect("a calibration record");
    assert_eq!(
        record.uncalibrated_sha256,
        viewmap::checksum::sha256_hex(&std::fs::read(&t.straight).unwrap())
    );
    assert_eq!((record.split.as_str(), record.samples), ("val", 3));
    assert!(record.miou_after >= record.miou_before, "{record:?}");
    assert_eq!(cal.network, with_class_offsets(&best.network, &record.offsets));
    assert_eq!(
        (&cal.training, &cal.metrics.val_miou),
        (&best.training, &best.metrics.val_miou)
    );
    let val_before = evaluate(&t.straight, "val", None, &dir.join("val-a.json"));
    let val_after = evaluate(&calibrated, "val", None, &dir.join("val-cal.json"));
    assert!((val_before.miou - record.miou_before).abs() < 1e-12);
    assert!((val_after.miou - record.miou_after).abs() < 1e-12);
    let test_after = evaluate(&calibrated, "test", None, &dir.join("test-cal.json"));
    assert_eq!(Some(test_after.miou), cal.metrics.test_miou);
    assert_eq!(test_after.iou, cal.metrics.test_iou);
    let info = run_ok(bin().arg("info").arg("--model").arg(&calibrated));
    assert!(stdout(&info).contains("calibrated: class offsets"));
    // Calibrated on val, which the model had seen already; tested after.
    let splits = cal.splits.clone().expect("a split record");
    assert_eq!(
        (splits.splits_seen, splits.evaluated_on),
        (vec![Split::Train, Split::Val], vec![Split::Test])
    );
    let err = failure(
        bin()
            .args(["calibrate", "--quiet", "--task", "view", "--data"])
            .arg(&t.data)
            .arg("--model")
            .arg(&calibrated)
            .arg("--out")
            .arg(&calibrated),
    );
    assert!(err.contains("is the input model"), "{err}");
}

/// The fine-tuning configuration: the fixture's with another seed, learning
/// rate 0 (so the weights stay the start's) and `extra` lines in `[arch]`
/// replacing its widths.
fn fine_tune_config(dir: &Path, name: &str, widths: &str) -> PathBuf {
    let path = dir.join(name);
    let text = std::fs::read_to_string(&tiny().cfg)
        .unwrap()
        .replace("steps = 6\n", "steps = 6\nseed = 5\n")
        .replace("widths = [4, 8]", &format!("widths = {widths}"))
        + "[optimizer]\nlr = 0.0\n";
    std::fs::write(&path, text).unwrap();
    path
}

/// `viewmap train --init INIT` for 3 steps.
fn fine_tune(init: &Path, config: &Path, out: &Path) -> Command {
    let mut c = train(&tiny().data, config, out, "view");
    c.args(["--steps", "3", "--init"]).arg(init);
    c
}

/// `--init` starts from a model's weights: with lr 0 they stay the start's
/// (a fresh start would not), and the file records the start's name, hash,
/// steps and configuration hash.
#[test]
fn fine_tuning_starts_from_the_given_weights_and_records_them() {
    let t = tiny();
    let dir = workdir("fine-tune");
    let best = Model::load(&t.straight).unwrap();
    let cfg = fine_tune_config(&dir, "ft.toml", "[4, 8]");
    let tuned = dir.join("tuned.vmnet");
    run_ok(&mut fine_tune(&t.straight, &cfg, &tuned));
    assert_eq!(last(&tuned).network.classifier, best.network.classifier);
    assert_ne!(
        Network::new(best.network.arch.clone(), 5).classifier,
        best.network.classifier
    );
    // What the start saw, the tuned model saw (its notes too).
    let mut noted = best.clone();
    noted.splits.as_mut().unwrap().notes.push("picked on val".into());
    let noted_path = dir.join("noted-start.vmnet");
    noted.save(&noted_path).unwrap();
    let from_noted = dir.join("from-noted.vmnet");
    run_ok(&mut fine_tune(&noted_path, &cfg, &from_noted));
    let inherited = Model::load(&from_noted).unwrap().splits.unwrap();
    assert_eq!(
        (inherited.splits_seen.len(), inherited.notes),
        (2, vec!["picked on val".to_string()])
    );
    let record = Model::load(&tuned).unwrap().training.init.expect("init recorded");
    assert_eq!(record.file, "a.vmnet");
    assert_eq!(
        record.sha256,
        viewmap::checksum::sha256_hex(&std::fs::read(&t.straight).unwrap())
    );
    assert_eq!(
        (record.steps, record.config_hash),
        (best.training.steps, best.training.config_hash.clone())
    );
    // Resuming it from another start (the same architecture, other bytes)
    // is refused with the file named.
    let mut other = best.clone();
    other.network.classifier.weight[0] += 1.0;
    let other_path = dir.join("other.vmnet");
    other.save(&other_path).unwrap();
    let err = failure(fine_tune(&other_path, &cfg, &tuned).arg("--resume"));
    assert!(err.contains("was not started from"), "{err}");
}

/// `--init` from an architecture that is neither the configuration's, nor
/// its first stages, nor narrower is refused, naming the file.
#[test]
fn init_refuses_an_unrelated_architecture() {
    let t = tiny();
    let dir = workdir("init-refused");
    let cfg = fine_tune_config(&dir, "narrow.toml", "[4, 4]");
    let err = failure(&mut fine_tune(&t.straight, &cfg, &dir.join("n.vmnet")));
    assert!(err.contains("a.vmnet") && err.contains("architecture"), "{err}");
}

/// Growing: a configuration that appends a stage starts from the start's
/// stages (the new decoder step comes first), and the file and `info` say so.
#[test]
fn init_grows_a_network_by_appended_stages() {
    let t = tiny();
    let dir = workdir("grow");
    let best = Model::load(&t.straight).unwrap();
    let deep = dir.join("deep.vmnet");
    run_ok(&mut fine_tune(
        &t.straight,
        &fine_tune_config(&dir, "deep.toml", "[4, 8, 8]"),
        &deep,
    ));
    let grown = last(&deep);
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
    let info = stdout(&run_ok(bin().args(["info", "--model"]).arg(&deep)));
    assert!(info.contains("grown from widths [4, 8]"), "{info}");
    assert!(info.contains("on 3 scenes (9 samples)"), "{info}");
}

/// Widening: a configuration with wider stages starts from the start's
/// function (`Network::widen`), and the file and `info` say so.
#[test]
fn init_widens_a_network() {
    let t = tiny();
    let dir = workdir("widen");
    let broad = dir.join("broad.vmnet");
    run_ok(&mut fine_tune(
        &t.straight,
        &fine_tune_config(&dir, "broad.toml", "[6, 8]"),
        &broad,
    ));
    let model = Model::load(&broad).unwrap();
    let record = model.training.init.clone().expect("init recorded");
    assert_eq!((record.widened_from, record.grown_from), (Some(vec![4, 8]), None));
    assert_eq!(
        model.network.arch.widths,
        [6, 8],
        "the widened architecture is the configuration's"
    );
    let info = stdout(&run_ok(bin().args(["info", "--model"]).arg(&broad)));
    assert!(info.contains("widened from widths [4, 8]"), "{info}");
}

/// Global context: the start's layers are copied and the module added, and
/// the file and `info` say so.
#[test]
fn init_adds_a_global_context_module() {
    let t = tiny();
    let dir = workdir("context");
    let context = dir.join("context.vmnet");
    let cfg = fine_tune_config(&dir, "context.toml", "[4, 8]\nglobal_context = true");
    run_ok(&mut fine_tune(&t.straight, &cfg, &context));
    let with_context = Model::load(&context).unwrap();
    assert!(with_context.training.init.expect("init recorded").context_added);
    assert!(with_context.network.context.is_some());
    let info = stdout(&run_ok(bin().args(["info", "--model"]).arg(&context)));
    assert!(
        info.contains("and global context") && info.contains("given a global-context module"),
        "{info}"
    );
}

/// A hard-example run from the fixture's model (`--init`).
fn hard_run(config: &Path, out: &Path, resume: bool, stop: bool) {
    let mut c = train(&tiny().data, config, out, "view");
    c.arg("--init").arg(&tiny().straight);
    if resume {
        c.arg("--resume");
    }
    if stop {
        c.args(["--max-minutes", "0"]);
    }
    run_ok(&mut c);
}

/// Training view 000001 of train scene 000001: its probabilities under the
/// fixture's model and its labels.
fn probabilities_of_a_training_view() -> (Vec<f32>, Vec<u8>, usize) {
    let t = tiny();
    let stem = t.data.join("train/000001/views/000001");
    let file = |suffix: &str| PathBuf::from(format!("{}{suffix}", stem.display()));
    let (w, h, rgb) = viewmap::io::png::read_rgb8(&file("_rgb.png")).unwrap();
    let (_, _, depth) = viewmap::io::exr::read_y(&file("_depth.exr")).unwrap();
    let (_, _, labels) = viewmap::io::png::read_gray8(&file("_labels.png")).unwrap();
    let probs = predict(
        &Model::load(&t.straight).unwrap(),
        &Input {
            width: w as usize,
            height: h as usize,
            rgb: &rgb,
            geometry: &depth,
        },
    );
    (probs, labels, (w * h) as usize)
}

fn hard_listing(model: &Path) -> Vec<serde_json::Value> {
    serde_json::from_slice(&std::fs::read(format!("{}.hard.json", model.display())).unwrap()).unwrap()
}

/// Hard-example sampling is refused without a starting network; with one,
/// every training view's loss under it is listed (equal to the
/// class-weighted cross-entropy of its probabilities, computed here), and
/// an interrupted run resumes exactly.
#[test]
fn hard_examples_are_scored_by_the_starting_loss_and_resume_exactly() {
    let t = tiny();
    let dir = workdir("hard");
    let hard_cfg = config_with(&dir, "hard.toml", "zoom_in = 1.5\n", "hard_examples = 0.5\nseed = 6\n");
    let err = failure(&mut train(&t.data, &hard_cfg, &dir.join("nohard.vmnet"), "view"));
    assert!(err.contains("needs --init"), "{err}");
    let (hard_a, hard_b) = (dir.join("hard-a.vmnet"), dir.join("hard-b.vmnet"));
    hard_run(&hard_cfg, &hard_a, false, false);
    hard_run(&hard_cfg, &hard_b, false, true);
    hard_run(&hard_cfg, &hard_b, true, false);
    assert!(
        last(&hard_a).network == last(&hard_b).network,
        "a resumed hard-example run must equal an uninterrupted one"
    );
    assert_eq!(last(&hard_a).training.steps, 6);
    let hard_model = Model::load(&hard_a).unwrap();
    assert_eq!(hard_model.training.hard_examples, Some(0.5));
    let info = stdout(&run_ok(bin().args(["info", "--model"]).arg(&hard_a)));
    assert!(
        info.contains("50 % of them from samples drawn by the starting network's loss"),
        "{info}"
    );
    let listing = hard_listing(&hard_a);
    assert_eq!(listing.len(), 9, "3 train scenes of 3 views");
    assert_eq!(listing[4]["sample"], "train/000001/views/000001");
    let (probs, labels, hw) = probabilities_of_a_training_view();
    let weights = &hard_model.training.class_weights;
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
}

/// Scored by the share of wrongly labelled pixels instead, counted here.
#[test]
fn hard_examples_scored_by_errors_count_wrong_pixels() {
    let dir = workdir("hard-errors");
    let cfg = config_with(
        &dir,
        "hard-errors.toml",
        "zoom_in = 1.5\n",
        "hard_examples = 0.5\nhard_example_score = \"errors\"\nseed = 6\n",
    );
    let model = dir.join("hard-errors.vmnet");
    hard_run(&cfg, &model, false, false);
    let (probs, labels, hw) = probabilities_of_a_training_view();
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
    let listed = hard_listing(&model)[4]["score"].as_f64().unwrap();
    assert!((listed - share).abs() < 1e-6, "{listed} vs {share}");
    let info = stdout(&run_ok(bin().args(["info", "--model"]).arg(&model)));
    assert!(info.contains("drawn by the starting network's error share"), "{info}");
}

/// Map crops keep their scale (a zoom-in is refused for them) and a map
/// network keeps a bounded receptive field (no global context), both
/// refused naming the file.
#[test]
fn map_training_refuses_zoom_in_and_global_context() {
    let t = tiny();
    let dir = workdir("map-refused");
    let out = dir.join("map.vmnet");
    let err = failure(train(&t.data, &t.cfg, &out, "map").args(["--steps", "2"]));
    assert!(err.contains("zoom_in") && err.contains("train.toml"), "{err}");
    let cfg = config_with(
        &dir,
        "map-context.toml",
        "zoom_in = 1.5\n[arch]\nwidths = [4, 8]",
        "[arch]\nwidths = [4, 8]\nglobal_context = true",
    );
    let err = failure(train(&t.data, &cfg, &out, "map").args(["--steps", "2"]));
    assert!(err.contains("global_context is for view networks"), "{err}");
}

/// `viewmap label` writes per-view probabilities (C, H, W) that sum to 1,
/// labels of the height map, and its probabilities in the `fuse --probs`
/// layout.
#[test]
fn label_writes_probabilities_and_labels_of_views_and_map() {
    let t = tiny();
    let dir = workdir("label");
    let map_cfg = config_with(&dir, "map.toml", "zoom_in = 1.5\n", "");
    let map_out = dir.join("map.vmnet");
    run_ok(train(&t.data, &map_cfg, &map_out, "map").args(["--steps", "2"]));
    let labelled = dir.join("labelled");
    let input = t.data.join("test/000000");
    let o = run_ok(
        bin()
            .args(["label", "--view-model"])
            .arg(&t.straight)
            .arg("--map-model")
            .arg(&map_out)
            .arg("--input")
            .arg(&input)
            .arg("--out")
            .arg(&labelled),
    );
    // The folder has ground truth: label prints the views' mIoU (equal to
    // the confusion of the written labels against the folder's) and writes
    // an overview per view and for the map.
    let printed = stdout(&o);
    let mut c = viewmap::metrics::Confusion::default();
    for i in 0..3 {
        let read = |p: PathBuf| viewmap::io::png::read_gray8(&p).unwrap().2;
        let truth = read(input.join(format!("views/{i:06}_labels.png")));
        let predicted = read(labelled.join(format!("views/{i:06}_labels.png")));
        c.add_all(&truth, &predicted);
        let (ow, oh, _) = viewmap::io::png::read_rgb8(&labelled.join(format!("views/{i:06}_overview.png"))).unwrap();
        assert_eq!((ow, oh), (4 * 80, 64), "RGB | prediction | truth | errors");
    }
    assert!(
        printed.contains(&format!("views against the folder's labels: mIoU {:.4}", c.miou())),
        "{printed}"
    );
    assert!(
        printed.contains("map (observed vertices) against the folder's labels: mIoU"),
        "{printed}"
    );
    assert!(labelled.join("heightmap/overview.png").exists());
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
    let (shape, _) = viewmap::io::npy::read_f32(&labelled.join("heightmap/probs.npy")).unwrap();
    assert_eq!(shape, vec![4, 129, 129]);
}

/// The matched recipe is valid for both tasks, and one configuration trains
/// both with the same settings: checked from the two model files' records
/// (architecture, steps, batch, windows, optimiser, schedule, weighting
/// rule, seed, training scenes and samples, configuration hash), not from
/// the configuration's text. The recipe's windows are cut to the tiny
/// fixture's 64x48 crops and its steps to 4.
#[test]
fn the_matched_recipe_trains_both_tasks_alike() {
    let recipe_path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/recipes/matched.toml");
    let recipe = TrainConfig::load(Path::new(recipe_path)).unwrap();
    recipe.check_task(Task::View).unwrap();
    recipe.check_task(Task::Map).unwrap();
    assert!(recipe.zoom_in.is_none() && recipe.hard_examples.is_none());
    let t = tiny();
    let dir = workdir("recipe");
    let text = std::fs::read_to_string(recipe_path).unwrap();
    let small = text
        .replace("crop = [160, 120]", "crop = [48, 32]")
        .replace("val_samples = 96", "val_samples = 2");
    assert_ne!(small, text);
    let cfg = dir.join("recipe.toml");
    std::fs::write(&cfg, small).unwrap();
    let trained = |task: &str| {
        let out = dir.join(format!("{task}.vmnet"));
        run_ok(train(&t.data, &cfg, &out, task).args(["--steps", "4", "--seed", "3"]));
        Model::load(&out).unwrap()
    };
    let (view, map) = (trained("view"), trained("map"));
    assert_eq!((view.task, map.task), (Task::View, Task::Map));
    assert_eq!(view.network.arch, map.network.arch);
    let same = |m: &Model| {
        let r = m.training.clone();
        (
            r.config_hash,
            r.steps,
            r.batch,
            r.crop,
            r.zoom_in,
            r.lr,
            r.decay_rate,
            r.decay_steps,
            r.seed,
            r.train_scenes,
            r.train_samples,
        )
    };
    assert_eq!(same(&view), same(&map));
    assert_eq!((view.training.seed, view.training.steps), (3, 4));
    assert!(view.calibration.is_none() && map.calibration.is_none());
    assert_eq!(view.splits, map.splits);
}

/// A dataset rendered with a depth sensor feeds the view network the
/// sensor's measurement (what a camera delivers), not the exact depth, and
/// the model records which sensor; an exact-depth dataset records `ideal`.
#[test]
fn views_train_on_the_depth_sensor_of_their_dataset() {
    let dir = workdir("sensor-data");
    let toml = dir.join("d405.toml");
    std::fs::write(
        &toml,
        "[render]\nheightmap_resolution = 129\nviews = 2\ncrops = 2\ncrop_size = [64, 48]\ncrop_source = \"rendered\"\n\
         view_spp = 1\ndepth_sensor = \"d405\"\n[camera]\nwidth = 80\nheight = 64\n[trajectory]\nframes = 10\n\
         [dataset]\nscenes = { train = 1, val = 1, test = 0 }\n",
    )
    .unwrap();
    let data = dir.join("data");
    run_ok(
        bin()
            .args(["generate", "--quiet", "--config"])
            .arg(&toml)
            .arg("--out")
            .arg(&data),
    );
    let index = SampleIndex::open(&data, "train", Task::View).unwrap();
    assert_eq!(index.depth_sensor, DepthSensor::D405);
    let stem = index.items[0].display().to_string();
    let (_, _, sensor) = viewmap::io::exr::read_y(Path::new(&format!("{stem}_depth_sensor.exr"))).unwrap();
    let (_, _, exact) = viewmap::io::exr::read_y(Path::new(&format!("{stem}_depth.exr"))).unwrap();
    let sample = index.load(0).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&sample.geometry), bits(&sensor));
    assert_ne!(bits(&sample.geometry), bits(&exact));
    let out = dir.join("v.vmnet");
    let cfg = config_with(&dir, "c.toml", "val_samples = 2", "val_samples = 1");
    run_ok(train(&data, &cfg, &out, "view").args(["--steps", "2"]));
    let model = Model::load(&out).unwrap();
    assert_eq!(model.training.depth_sensor, Some(DepthSensor::D405));
    let info = stdout(&run_ok(bin().arg("info").arg("--model").arg(&out)));
    assert!(info.contains("measured by the d405 depth sensor model"), "{info}");
    assert_eq!(
        Model::load(&tiny().straight).unwrap().training.depth_sensor,
        Some(DepthSensor::Ideal)
    );
}
