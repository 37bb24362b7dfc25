//! `viewmap label`: class probabilities and labels for the views and the
//! height map of a folder in the scene-folder layout (a render, a dataset
//! scene, or a fused map from `viewmap fuse`), written beside the inputs'
//! names: OUT/views/NNNNNN_{labels.png, probs.npy}, OUT/heightmap/{labels.png,
//! probs.npy, meta.json}. Probabilities are (C, H, W) float32; unobserved
//! height-map vertices (NaN height) get NaN probabilities and label 255.

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::file::{Model, Task};
pub use super::infer::labels_of;
use super::infer::{Input, label_map_single, label_map_sliding_window, label_map_tiled, predict_batch};
use crate::classes::{NO_LABEL, NUM_CLASSES};
use crate::dataset::scene_folder::{CamerasFile, HeightMapMeta, view_stem};
use crate::error::{Error, Result};
use crate::io::{StagedDir, exr, json, npy, png, preview, write_atomic};
use crate::metrics::Confusion;

/// How to label a height map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MapMethod {
    /// One pass over the whole map (exact; needs memory for the whole map).
    Single,
    /// Exact tiles with a receptive-field halo (for maps too large for one pass).
    Tiled,
    /// The seed's sliding window (windows of 320x240 shifted by d - 2r).
    Sliding,
}

/// Where the bundled models are: `$VIEWMAP_MODELS`, else the source tree's models/.
pub fn bundled_model_path(task: Task) -> PathBuf {
    let dir = std::env::var_os("VIEWMAP_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models")));
    dir.join(match task {
        Task::View => "view.vmnet",
        Task::Map => "map.vmnet",
    })
}

/// Loads a model given on the command line, or the bundled one.
pub fn load_model(path: Option<&Path>, task: Task) -> Result<Model> {
    let p = path.map(Path::to_path_buf).unwrap_or_else(|| bundled_model_path(task));
    if !p.exists() {
        return Err(Error::Usage(format!(
            "{}: no {task:?} model there; pass --{}-model FILE (train one with `viewmap train --task {}`)",
            p.display(),
            if task == Task::View { "view" } else { "map" },
            if task == Task::View { "view" } else { "map" }
        )));
    }
    Ok(Model::load_for(&p, task)?)
}

/// What `label_folder` did.
#[derive(Clone, Debug, Default)]
pub struct LabelReport {
    /// Views labelled.
    pub views: usize,
    /// Time per view (ms), reading and writing files included.
    pub view_ms_per_frame: f64,
    /// The network's own time per view (ms): forward passes alone.
    pub view_forward_ms: f64,
    /// The height map's size (rows, cols), when it was labelled.
    pub map: Option<(u32, u32)>,
    /// Time for the map (s).
    pub map_s: f64,
    /// The output folder.
    pub out: PathBuf,
    /// The views' predictions against the folder's ground-truth labels
    /// (None: no views labelled, or no labels in the folder).
    pub view_truth: Option<Confusion>,
    /// The map's prediction against its ground truth (observed vertices).
    pub map_truth: Option<Confusion>,
}

/// RGB | prediction | ground truth | errors (green right, red wrong, black
/// unlabelled), as one PNG.
fn write_overview(path: &Path, w: u32, h: u32, rgb: &[[u8; 3]], predicted: &[u8], truth: &[u8]) -> Result<()> {
    let errors = preview::label_errors(predicted, truth);
    let tiles = [
        preview::to_image(w, h, rgb),
        preview::to_image(w, h, &preview::label_overlay(rgb, predicted)),
        preview::to_image(w, h, &preview::label_overlay(rgb, truth)),
        preview::to_image(w, h, &errors),
    ];
    write_atomic(
        path,
        &preview::encode(&preview::sheet(&tiles, 4, w.min(512), h.min(512))),
    )?;
    Ok(())
}

/// The ground-truth labels beside an image, if the folder has them (and
/// they are the image's size).
fn truth_labels(path: &Path, w: usize, h: usize) -> Result<Option<Vec<u8>>> {
    if !path.exists() {
        return Ok(None);
    }
    let (lw, lh, labels) = png::read_gray8(path)?;
    if (lw as usize, lh as usize) != (w, h) {
        return Err(crate::io::IoError::new(path, format!("labels are {lw}x{lh}, the image {w}x{h}")).into());
    }
    Ok(Some(labels))
}

/// Labels a folder's views (with `view_model`) and height map (with `map_model`).
pub fn label_folder(
    input: &Path,
    out: &Path,
    view_model: Option<&Model>,
    map_model: Option<&Model>,
    method: MapMethod,
    batch: usize,
) -> Result<LabelReport> {
    let cameras_path = input.join("cameras.json");
    let meta_path = input.join("heightmap").join("meta.json");
    if !cameras_path.exists() && !meta_path.exists() {
        return Err(Error::Usage(format!(
            "{}: neither cameras.json (views) nor heightmap/meta.json (a height map) found",
            input.display()
        )));
    }
    let staged = StagedDir::new(out)?;
    let mut report = LabelReport::default();
    if let (Some(model), true) = (view_model, cameras_path.exists()) {
        let cameras = CamerasFile::read(&cameras_path)?;
        let (w, h) = (cameras.intrinsics.width as usize, cameras.intrinsics.height as usize);
        let views_out = staged.subdir("views")?;
        let t0 = Instant::now();
        let n = cameras.frames.len();
        let mut forward_s = 0.0;
        for start in (0..n).step_by(batch.max(1)) {
            let end = (start + batch.max(1)).min(n);
            let mut data = Vec::new();
            for i in start..end {
                let stem = input.join("views").join(view_stem(i));
                let rgb_path = PathBuf::from(format!("{}_rgb.png", stem.display()));
                // What the camera delivers: the sensor's measurement where
                // the folder has one, as `scene_folder::read_view` reads it.
                let sensor_path = PathBuf::from(format!("{}_depth_sensor.exr", stem.display()));
                let depth_path = if sensor_path.exists() {
                    sensor_path
                } else {
                    PathBuf::from(format!("{}_depth.exr", stem.display()))
                };
                let (rw, rh, rgb) = png::read_rgb8(&rgb_path)?;
                let (dw, dh, depth) = exr::read_y(&depth_path)?;
                for (p, (ww, hh)) in [(&rgb_path, (rw, rh)), (&depth_path, (dw, dh))] {
                    if (ww as usize, hh as usize) != (w, h) {
                        return Err(crate::io::IoError::new(
                            p,
                            format!("image is {ww}x{hh}, cameras.json says {w}x{h}"),
                        )
                        .into());
                    }
                }
                data.push((rgb, depth));
            }
            let truths: Vec<Option<Vec<u8>>> = (start..end)
                .map(|i| {
                    let stem = input.join("views").join(view_stem(i));
                    truth_labels(&PathBuf::from(format!("{}_labels.png", stem.display())), w, h)
                })
                .collect::<Result<_>>()?;
            let inputs: Vec<Input> = data
                .iter()
                .map(|(rgb, depth)| Input {
                    width: w,
                    height: h,
                    rgb,
                    geometry: depth,
                })
                .collect();
            let t_forward = Instant::now();
            let batch_probs = predict_batch(model, &inputs);
            forward_s += t_forward.elapsed().as_secs_f64();
            for (j, probs) in batch_probs.iter().enumerate() {
                let stem = view_stem(start + j);
                npy::write_f32(
                    &views_out.join(format!("{stem}_probs.npy")),
                    &[NUM_CLASSES as u64, h as u64, w as u64],
                    probs,
                )?;
                let predicted = labels_of(probs, w * h);
                png::write_gray8(
                    &views_out.join(format!("{stem}_labels.png")),
                    w as u32,
                    h as u32,
                    &predicted,
                )?;
                if let Some(truth) = &truths[j] {
                    report
                        .view_truth
                        .get_or_insert_with(Confusion::default)
                        .add_all(truth, &predicted);
                    write_overview(
                        &views_out.join(format!("{stem}_overview.png")),
                        w as u32,
                        h as u32,
                        &data[j].0,
                        &predicted,
                        truth,
                    )?;
                }
            }
        }
        report.views = n;
        report.view_ms_per_frame = t0.elapsed().as_secs_f64() * 1e3 / n.max(1) as f64;
        report.view_forward_ms = forward_s * 1e3 / n.max(1) as f64;
    }
    if let (Some(model), true) = (map_model, meta_path.exists()) {
        let meta: HeightMapMeta = json::read(&meta_path)?;
        let dir = input.join("heightmap");
        let (w, h) = (meta.cols as usize, meta.rows as usize);
        let (rw, rh, rgb) = png::read_rgb8(&dir.join("rgb.png"))?;
        let (hw_, hh, height) = exr::read_y(&dir.join("height.exr"))?;
        if (rw as usize, rh as usize, hw_ as usize, hh as usize) != (w, h, w, h) {
            return Err(Error::Usage(format!(
                "{}: image sizes do not match meta.json ({w}x{h})",
                dir.display()
            )));
        }
        let img = Input {
            width: w,
            height: h,
            rgb: &rgb,
            geometry: &height,
        };
        let t0 = Instant::now();
        let mut probs = match method {
            MapMethod::Single => label_map_single(model, &img),
            MapMethod::Tiled => label_map_tiled(model, &img, 512),
            MapMethod::Sliding => label_map_sliding_window(model, &img, [320, 240]),
        };
        report.map_s = t0.elapsed().as_secs_f64();
        // Unobserved vertices carry no label.
        for (i, hgt) in height.iter().enumerate() {
            if !hgt.is_finite() {
                for c in 0..NUM_CLASSES {
                    probs[c * w * h + i] = f32::NAN;
                }
            }
        }
        let hm_out = staged.subdir("heightmap")?;
        npy::write_f32(
            &hm_out.join("probs.npy"),
            &[NUM_CLASSES as u64, h as u64, w as u64],
            &probs,
        )?;
        let predicted = labels_of(&probs, w * h);
        png::write_gray8(&hm_out.join("labels.png"), w as u32, h as u32, &predicted)?;
        if let Some(truth) = truth_labels(&dir.join("labels.png"), w, h)? {
            // Scored where the map is observed (unobserved vertices carry no prediction).
            let observed_truth: Vec<u8> = truth
                .iter()
                .zip(&height)
                .map(|(&t, hgt)| if hgt.is_finite() { t } else { NO_LABEL })
                .collect();
            let mut c = Confusion::default();
            c.add_all(&observed_truth, &predicted);
            report.map_truth = Some(c);
            write_overview(
                &hm_out.join("overview.png"),
                w as u32,
                h as u32,
                &rgb,
                &predicted,
                &observed_truth,
            )?;
        }
        json::write(&hm_out.join("meta.json"), &meta)?;
        report.map = Some((meta.rows, meta.cols));
    }
    report.out = staged.commit()?;
    Ok(report)
}
