//! Dataset generation: sharding, resume, splits, TUM export, bad configs,
//! and the Python reader.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use viewmap::dataset::manifest::Manifest;
use viewmap::scene::Scene;

mod common;
use common::{bin, files_under};

const QUICK: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/quick.toml");

fn generate(config: &str, out: &Path, extra: &[&str]) -> std::process::Output {
    let out = bin()
        .args(["generate", "--quiet", "--config", config, "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "generate failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn read_manifest(dir: &Path) -> Manifest {
    serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap()
}

/// Test 1: one process and three concurrent shards give identical scenes.
#[test]
fn three_shards_equal_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let (one, three) = (tmp.path().join("one"), tmp.path().join("three"));
    generate(QUICK, &one, &[]);
    let children: Vec<_> = (0..3)
        .map(|k| {
            bin()
                .args(["generate", "--quiet", "--config", QUICK, "--out"])
                .arg(&three)
                .args(["--shard", &format!("{k}/3")])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let out = c.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    for split in ["train", "val", "test"] {
        let (a, b) = (one.join(split), three.join(split));
        let fa = files_under(&a);
        assert_eq!(fa, files_under(&b), "{split}: file lists differ");
        for f in &fa {
            assert!(
                std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
                "{split}/{} differs",
                f.display()
            );
        }
    }
    for k in 0..3 {
        assert!(three.join(format!("manifest.shard-{k}-of-3.json")).exists());
    }
    // The last shard to finish found the dataset complete and wrote the
    // same manifest a single run writes.
    assert_eq!(
        std::fs::read(one.join("manifest.json")).unwrap(),
        std::fs::read(three.join("manifest.json")).unwrap()
    );
    // Environment variables select the shard just like --shard.
    let env_run = tmp.path().join("env");
    let out = bin()
        .args(["generate", "--quiet", "--config", QUICK, "--split", "val", "--out"])
        .arg(&env_run)
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "2")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(env_run.join("manifest.shard-1-of-2.json").exists());
    assert!(env_run.join("val/000001").exists() && !env_run.join("val/000000").exists());
}

/// A committed scene folder's name: six digits.
fn is_scene_folder_name(name: &str) -> bool {
    name.len() == 6 && name.chars().all(|c| c.is_ascii_digit())
}

/// Test 2: a run killed part-way resumes to a complete, valid dataset.
#[test]
fn killed_run_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    // More scenes than quick.toml, one worker, so the kill lands mid-run.
    let config = tmp.path().join("resume.toml");
    let text = std::fs::read_to_string(QUICK).unwrap().replace(
        "scenes = { train = 12, val = 3, test = 3 }",
        "scenes = { train = 30, val = 3, test = 3 }",
    );
    std::fs::write(&config, text).unwrap();
    let config = config.to_str().unwrap().to_string();
    let out = tmp.path().join("ds");
    let mut child = bin()
        .args(["generate", "--quiet", "--jobs", "1", "--config", &config, "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let complete = |out: &Path| -> usize {
        ["train", "val", "test"]
            .iter()
            .map(|s| {
                std::fs::read_dir(out.join(s))
                    .map(|rd| {
                        rd.flatten()
                            // Only committed folders: a staging folder
                            // (`.000000.partial-*`) holds SHA256SUMS for a
                            // moment before its rename, and a kill there
                            // leaves nothing complete.
                            .filter(|e| is_scene_folder_name(&e.file_name().to_string_lossy()))
                            .filter(|e| e.path().join("SHA256SUMS").exists())
                            .count()
                    })
                    .unwrap_or(0)
            })
            .sum()
    };
    let start = Instant::now();
    while complete(&out) == 0 {
        assert!(start.elapsed() < Duration::from_secs(120), "no scene finished");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let done_before = complete(&out);
    assert!(done_before < 36, "the run finished before it was killed");
    assert!(!out.join("manifest.json").exists());

    let rerun = generate(&config, &out, &[]);
    let stdout = String::from_utf8_lossy(&rerun.stdout);
    assert!(stdout.contains(&format!("{done_before} already complete")), "{stdout}");
    // No staging leftovers, every manifest checksum valid.
    for split in ["train", "val", "test"] {
        for e in std::fs::read_dir(out.join(split)).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(is_scene_folder_name(&name), "unexpected {split}/{name}");
        }
    }
    let manifest = read_manifest(&out);
    assert!(manifest.complete);
    let mut files = 0;
    for split in manifest.splits.values() {
        for scene in &split.scenes {
            let dir = out.join(&scene.name);
            let listed: BTreeSet<String> = scene.files.iter().map(|f| f.path.clone()).collect();
            let present: BTreeSet<String> = files_under(&dir)
                .iter()
                .map(|p| p.to_string_lossy().into_owned())
                .filter(|p| p != "SHA256SUMS")
                .collect();
            assert_eq!(listed, present, "{}", scene.name);
            for f in &scene.files {
                let bytes = std::fs::read(dir.join(&f.path)).unwrap();
                assert_eq!(bytes.len() as u64, f.bytes);
                assert_eq!(
                    viewmap::checksum::sha256_hex(&bytes),
                    f.sha256,
                    "{}/{}",
                    scene.name,
                    f.path
                );
                files += 1;
            }
        }
    }
    assert!(files > 36 * 20);
    // A third run renders nothing, and `index --verify` agrees.
    let again = generate(&config, &out, &[]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("(0 rendered, 36 already complete)"));
    let idx = bin().args(["index", "--verify"]).arg(&out).output().unwrap();
    assert!(idx.status.success(), "{}", String::from_utf8_lossy(&idx.stderr));
    // A corrupted file is detected and redone.
    let victim = out.join("train/000004/views/000001_rgb.png");
    std::fs::write(&victim, b"broken").unwrap();
    let idx = bin().args(["index", "--verify"]).arg(&out).output().unwrap();
    assert!(!idx.status.success());
    assert!(String::from_utf8_lossy(&idx.stderr).contains("train/000004"));
    let fixed = generate(&config, &out, &[]);
    assert!(String::from_utf8_lossy(&fixed.stdout).contains("(1 rendered, 35 already complete)"));
}

/// Test 3: splits use disjoint instances; counts are as configured.
#[test]
fn splits_are_disjoint_and_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    generate(QUICK, &out, &[]);
    let manifest = read_manifest(&out);
    let expect = [("train", 12u32), ("val", 3), ("test", 3)];
    let mut owner: BTreeMap<String, String> = BTreeMap::new();
    for (split, n) in expect {
        let entry = &manifest.splits[split];
        assert_eq!(entry.counts.scenes, n);
        assert_eq!(entry.counts.views, u64::from(n) * 6);
        assert_eq!(entry.counts.crops, u64::from(n) * 6);
        for s in &entry.scenes {
            let scene: Scene =
                serde_json::from_slice(&std::fs::read(out.join(&s.name).join("scene.json")).unwrap()).unwrap();
            assert_eq!(files_under(&out.join(&s.name).join("views")).len(), 6 * 5);
            // rgb, height.exr, height.png, labels, instances per crop, and crops.json.
            assert_eq!(files_under(&out.join(&s.name).join("crops")).len(), 6 * 5 + 1);
            assert_eq!(out.join(&s.name).join("eval/coverage.json").exists(), split == "test");
            for o in &scene.objects {
                assert_eq!(o.instance_split.map(|x| x.name()), Some(split));
                if let Some(prev) = owner.insert(o.instance.clone(), split.to_string()) {
                    assert_eq!(prev, split, "instance {} in two splits", o.instance);
                }
            }
        }
        let f = &entry.class_frequencies.views;
        assert!((f.iter().sum::<f64>() - 1.0).abs() < 1e-9 && f[0] > 0.3);
    }
    // Crops are windows of a map fused along the trajectory, at the recorded
    // positions: ground-truth labels where observed, 255 and NaN elsewhere.
    let crops: viewmap::dataset::crops::CropsFile =
        serde_json::from_slice(&std::fs::read(out.join("train/000002/crops/crops.json")).unwrap()).unwrap();
    assert_eq!(crops.source, viewmap::config::CropSource::Fused);
    assert_eq!(crops.fused_frames, Some(60));
    let (_, map) = viewmap::dataset::scene_folder::read_heightmap(&out.join("train/000002/heightmap")).unwrap();
    let c = &crops.crops[3];
    assert!(c.observed >= crops.min_observed);
    let (w, _, labels) = viewmap::io::png::read_gray8(&out.join("train/000002/crops/000003_labels.png")).unwrap();
    let (_, _, heights) = viewmap::io::exr::read_y(&out.join("train/000002/crops/000003_height.exr")).unwrap();
    let (mut observed, mut close) = (0, 0);
    for r in 0..crops.height {
        for col in 0..crops.width {
            let mi = ((c.row + r) * map.grid.cols + c.col + col) as usize;
            let ci = (r * w + col) as usize;
            if heights[ci].is_finite() {
                observed += 1;
                assert_eq!(labels[ci], map.labels[mi]);
                close += usize::from((heights[ci] - map.height[mi]).abs() < 0.002);
            } else {
                assert_eq!(labels[ci], 255);
            }
        }
    }
    let n = (crops.width * crops.height) as f64;
    assert!((observed as f64 / n - c.observed).abs() < 1e-9);
    assert!(
        close as f64 > 0.95 * observed as f64,
        "{close} of {observed} fused heights within 2 mm"
    );
    // Coverage curves rise monotonically and pass 95%.
    let cov: viewmap::dataset::CoverageFile =
        serde_json::from_slice(&std::fs::read(out.join("test/000001/eval/coverage.json")).unwrap()).unwrap();
    assert_eq!(cov.coverage.len(), 600);
    assert!(cov.coverage.windows(2).all(|w| w[1] >= w[0]));
    let f95 = cov.frames_95.expect("95% coverage within 600 frames");
    assert!(cov.coverage[f95 as usize - 1] >= 0.95 && cov.coverage[f95 as usize - 2] < 0.95);
    let tum = viewmap::io::tum::read(&out.join("test/000001/eval/trajectory.tum")).unwrap();
    assert_eq!(tum.len(), 600);

    // Rerunning with a changed config is refused without --force.
    let changed = tmp.path().join("changed.toml");
    std::fs::write(
        &changed,
        std::fs::read_to_string(QUICK).unwrap().replace("seed = 7", "seed = 8"),
    )
    .unwrap();
    let r = bin()
        .args(["generate", "--quiet", "--config"])
        .arg(&changed)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("different configuration"));
}

/// Test 4: the TUM RGB-D export is consistent.
#[test]
fn tum_sequence_export() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    generate(
        QUICK,
        &out,
        &["--split", "test", "--export-sequence", "tum", "--sequence-frames", "12"],
    );
    let seq = out.join("sequences/test_000000");
    let lines = |f: &str| -> Vec<String> {
        std::fs::read_to_string(seq.join(f))
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(str::to_string)
            .collect()
    };
    let (rgb, depth, gt, assoc) = (
        lines("rgb.txt"),
        lines("depth.txt"),
        lines("groundtruth.txt"),
        lines("associations.txt"),
    );
    assert_eq!((rgb.len(), depth.len(), gt.len(), assoc.len()), (12, 12, 12, 12));
    for i in 0..12 {
        let t = format!("{:.6}", i as f64 / 30.0);
        assert_eq!(rgb[i], format!("{t} rgb/{t}.png"));
        assert_eq!(depth[i], format!("{t} depth/{t}.png"));
        assert!(gt[i].starts_with(&format!("{t} ")));
        assert_eq!(assoc[i], format!("{t} rgb/{t}.png {t} depth/{t}.png"));
        let (w, h, d16) = viewmap::io::png::read_gray16(&seq.join(format!("depth/{t}.png"))).unwrap();
        let (_, _, exact) = viewmap::io::exr::read_y(&seq.join(format!("depth_exr/{t}.exr"))).unwrap();
        assert_eq!((w, h), (320, 240));
        for (p, e) in d16.iter().zip(&exact) {
            if e.is_finite() {
                assert!((f32::from(*p) / 5000.0 - e).abs() <= 0.0002, "{p} vs {e}");
            } else {
                assert_eq!(*p, 0);
            }
        }
    }
    // The ground truth equals the scene's evaluation trajectory.
    let gt_poses = viewmap::io::tum::read(&seq.join("groundtruth.txt")).unwrap();
    let eval = viewmap::io::tum::read(&out.join("test/000000/eval/trajectory.tum")).unwrap();
    for ((_, a), (_, b)) in gt_poses.iter().zip(&eval) {
        assert!(a.max_abs_diff(b) < 1e-8);
    }
}

/// Test 5: bad configs name the key and write nothing.
#[test]
fn bad_dataset_configs_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let cases = [
        ("[dataset]\nscenez = 3\n", "scenez"),
        ("[dataset]\nscenes = { train = \"many\" }\n", "train"),
        (
            "[dataset]\nscenes = { train = 0, val = 0, test = 0 }\n",
            "dataset.scenes",
        ),
        ("[scene]\nobjects = [60, 60]\nmap_size_m = 0.3\n", "scene.objects"),
        ("[render]\ncrop_size = [2000, 100]\n", "render.crop_size"),
        ("[trajectory]\nframes = 0\n", "trajectory.frames"),
    ];
    for (i, (text, key)) in cases.iter().enumerate() {
        let cfg = tmp.path().join(format!("bad{i}.toml"));
        std::fs::write(&cfg, text).unwrap();
        let r = bin()
            .args(["generate", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{text}: {stderr}");
        assert!(
            stderr.contains(key) && stderr.contains(&format!("bad{i}.toml")),
            "{text}: {stderr}"
        );
        assert!(!stderr.contains("panicked"));
        assert!(!out.exists(), "{text} left output behind");
    }
    // Objects that pass the area bound but cannot actually be placed.
    let cfg = tmp.path().join("crowded.toml");
    std::fs::write(
        &cfg,
        "[scene]\nobjects = [20, 20]\nmap_size_m = 0.6\ntable_size_m = 4.0\n",
    )
    .unwrap();
    let r = bin()
        .args(["generate", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("scene.objects"), "{stderr}");
    assert!(!out.exists());
}

/// The Python reader reads a generated dataset (CI installs numpy and
/// Pillow and sets VIEWMAP_REQUIRE_PYTHON=1; elsewhere it is skipped if
/// they are missing).
#[test]
fn python_reader_reads_the_dataset() {
    if !common::python_with_numpy_and_pillow() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    generate(QUICK, &out, &[]);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/test_viewmap_dataset.py");
    let r = Command::new("python3").arg(script).arg(&out).output().unwrap();
    assert!(
        r.status.success(),
        "{}{}",
        String::from_utf8_lossy(&r.stdout),
        String::from_utf8_lossy(&r.stderr)
    );
}

/// Output into a pipe nobody reads (`viewmap example-config | head -0`)
/// ends the process quietly by SIGPIPE, as for other Unix tools, instead
/// of a println! panic. The read end is closed before the process starts,
/// so its first write always meets a closed pipe.
#[cfg(unix)]
#[test]
fn closed_stdout_ends_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = bin()
        .arg("example-config")
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "panicked on a closed pipe: {stderr}");
    assert_eq!(
        out.status.signal(),
        Some(libc::SIGPIPE),
        "status {:?}, stderr {stderr}",
        out.status
    );
}

/// `generate --export coco` writes a views and a crops annotations file per
/// split, and `render --export coco` a pair in the scene folder (listed in
/// its SHA256SUMS); pycocotools decodes every mask back to exactly the
/// pixels of its instance in instances.png (tools/check_coco.py).
#[test]
fn coco_annotations_decode_to_the_instance_images() {
    if !common::python_with(&["numpy", "PIL", "pycocotools"]) {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "[render]\nheightmap_resolution = 257\nviews = 3\ncrops = 2\ncrop_size = [96, 64]\nview_spp = 1\n\
         crop_source = \"fused\"\ncrop_fuse_frames = 40\ncrop_min_observed = 0.5\n\
         [trajectory]\nframes = 40\n[dataset]\nscenes = { train = 2, val = 1, test = 1 }\n",
    )
    .unwrap();
    let out = tmp.path().join("ds");
    generate(cfg.to_str().unwrap(), &out, &["--export", "coco"]);
    let mut files = Vec::new();
    for split in ["train", "val", "test"] {
        for kind in ["views", "crops"] {
            let p = out.join(format!("coco_{split}_{kind}.json"));
            assert!(p.exists(), "{} missing", p.display());
            files.push(p);
        }
    }
    let scene = tmp.path().join("scene");
    let o = bin()
        .args([
            "render",
            "--seed",
            "2",
            "--views",
            "2",
            "--crops",
            "2",
            "--no-previews",
            "--export",
            "coco",
            "--out",
        ])
        .arg(&scene)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let sums = std::fs::read_to_string(scene.join("SHA256SUMS")).unwrap();
    assert!(
        sums.contains("coco_views.json") && sums.contains("coco_crops.json"),
        "{sums}"
    );
    files.push(scene.join("coco_views.json"));
    files.push(scene.join("coco_crops.json"));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/check_coco.py");
    let r = Command::new("python3").arg(script).args(&files).output().unwrap();
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&r.stdout),
        String::from_utf8_lossy(&r.stderr)
    );
    assert!(r.status.success(), "{report}");
    // Something was checked: the views hold objects.
    assert!(!report.contains(" 0 masks"), "{report}");
}
