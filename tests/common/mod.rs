//! Helpers shared by the integration tests (each test crate uses some).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// Whether python3 imports `modules`. CI installs what the tools'
/// scripts need and sets VIEWMAP_REQUIRE_PYTHON=1, so there a missing one
/// fails the test; elsewhere the caller skips (this says so).
pub fn python_with(modules: &[&str]) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {}", modules.join(", "))])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var("VIEWMAP_REQUIRE_PYTHON").is_err(),
            "python3 with {modules:?} is required but missing"
        );
        eprintln!("skipping: python3 with {modules:?} not available");
    }
    ok
}

/// Whether python3 with numpy and Pillow can run the tools' scripts.
pub fn python_with_numpy_and_pillow() -> bool {
    python_with(&["numpy", "PIL"])
}

/// The `viewmap` binary of this build.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_viewmap"))
}

/// The scene sampled from `seed` with the default configuration, drawing
/// from `selection`'s instances (as `viewmap render --seed`).
pub fn sample_default_scene(seed: u64, selection: viewmap::assets::SplitSelection) -> viewmap::scene::Scene {
    let config = viewmap::config::Config::default();
    let library = viewmap::assets::AssetLibrary::from_config(&config.assets).unwrap();
    viewmap::scene::sample_scene(&config.scene_settings(), &library, seed, selection).unwrap()
}

/// Every file under `dir`, relative to it, sorted.
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// `a` and `b` hold the same files with the same bytes, except files
/// named in `skip` (timings).
pub fn assert_same_files(a: &Path, b: &Path, skip: &[&str]) {
    let keep = |files: Vec<PathBuf>| -> Vec<PathBuf> {
        files
            .into_iter()
            .filter(|f| !skip.iter().any(|s| f.file_name().is_some_and(|n| n == *s)))
            .collect()
    };
    let (fa, fb) = (keep(files_under(a)), keep(files_under(b)));
    assert_eq!(fa, fb, "file lists differ");
    for f in &fa {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{} differs",
            f.display()
        );
    }
}

/// An analytic box of `size` (metres) standing at `position`, turned by
/// `yaw_rad`, labelled as a keyboard (class 2), the scene's first object.
pub fn box_object(size: [f32; 3], position: [f64; 3], yaw_rad: f64) -> viewmap::scene::SceneObject {
    use viewmap::assets::{AssetSource, Category, Material};
    viewmap::scene::SceneObject {
        category: Category::Keyboard,
        class_id: 2,
        instance: "test/box".into(),
        instance_split: None,
        asset: AssetSource::Box {
            size_m: size,
            material: Material::plain("box", [0.6, 0.3, 0.2]),
        },
        position,
        yaw_rad,
        footprint_half_m: [f64::from(size[0]) / 2.0, f64::from(size[1]) / 2.0],
        finishes: Vec::new(),
    }
}
