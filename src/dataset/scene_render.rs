use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::crops::{CropSpec, accumulate, write_crops};
use super::fused::{FuseOptions, LabelSource, fuse_trajectory};
use super::manifest::{ClassPixels, FileEntry, STATS_FILE, SceneStats, write_checksums};
use super::scene_folder;
use crate::config::CropSource;
use crate::error::{Error, Result};
use crate::fusion::noise::NoiseConfig;
use crate::geometry::{Grid, Intrinsics};
use crate::io::{StagedDir, json, tum, write_atomic};
use crate::render::visibility::Coverage;
use crate::render::{CpuTracer, Frame, HeightMapImage, Renderer, ResolvedBackend, World, sample_seed};
use crate::scene::{Scene, Trajectory, view_poses};

/// What to write besides the core files.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Colourised previews and overview.png.
    pub previews: bool,
    /// scene.ply.
    pub mesh: bool,
    /// eval/: the evaluation trajectory and its coverage curve.
    pub eval: bool,
    /// Replace an existing output folder that is not a viewmap scene folder.
    pub force: bool,
    /// COCO instance annotations of the views and crops (coco_views.json,
    /// coco_crops.json).
    pub coco: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            previews: true,
            mesh: true,
            eval: false,
            force: false,
            coco: false,
        }
    }
}

/// What a render did and how long it took.
#[derive(Clone, Debug)]
pub struct RenderReport {
    /// The folder written.
    pub out: PathBuf,
    /// Triangles of the scene.
    pub triangles: usize,
    /// Views rendered.
    pub views: usize,
    /// Crops written.
    pub crops: usize,
    /// BVH build (ms).
    pub bvh_build_ms: f64,
    /// Height-map render (ms).
    pub heightmap_ms: f64,
    /// View renders (ms).
    pub views_ms: f64,
    /// Coverage along the evaluation trajectory (ms).
    pub coverage_ms: f64,
    /// Fused crops: frames fused and the time it took.
    pub fused_frames: Option<u32>,
    /// Fusion for fused crops (ms).
    pub fuse_ms: f64,
    /// Encoding and writing the files (ms).
    pub write_ms: f64,
    /// Every file written.
    pub files: Vec<FileEntry>,
    /// The coverage curve (with `eval`).
    pub coverage: Option<CoverageFile>,
}

impl RenderReport {
    /// Bytes written.
    pub fn bytes(&self) -> u64 {
        self.files.iter().map(|f| f.bytes).sum()
    }
}

/// eval/coverage.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoverageFile {
    /// Version of coverage.json.
    pub format_version: u32,
    /// Trajectory frames followed.
    pub frames: u32,
    /// Frames needed to see 95% / 99% / 100% of the vertices (None: not
    /// reached within `frames`).
    pub frames_95: Option<u32>,
    /// Frames to 99 %.
    pub frames_99: Option<u32>,
    /// Frames to 100 %.
    pub frames_100: Option<u32>,
    /// Fraction of height-map vertices seen after each frame.
    pub coverage: Vec<f64>,
}

/// Reads and validates a scene.json.
pub fn load_scene(path: &Path) -> Result<Scene> {
    let scene: Scene = json::read(path)?;
    scene.validate(&path.display().to_string())?;
    Ok(scene)
}

/// Follows the scene's evaluation trajectory, tracking coverage of the
/// ground-truth height map.
pub fn trajectory_coverage(tracer: &CpuTracer, scene: &Scene, map: &HeightMapImage) -> CoverageFile {
    let k = Intrinsics::from_fov(
        scene.camera.width,
        scene.camera.height,
        scene.camera.hfov_deg,
        scene.camera.vfov_deg,
    );
    let mut coverage = Coverage::new(map);
    let mut trajectory = Trajectory::of_scene(scene);
    let frames = scene.trajectory.frames;
    let mut curve = Vec::with_capacity(frames as usize);
    for f in 0..frames {
        coverage.add_view(tracer, &k, &trajectory.pose(f));
        curve.push(coverage.fraction());
    }
    let first = |level: f64| curve.iter().position(|&c| c >= level - 1e-12).map(|i| i as u32 + 1);
    CoverageFile {
        format_version: 1,
        frames,
        frames_95: first(0.95),
        frames_99: first(0.99),
        frames_100: first(1.0),
        coverage: curve,
    }
}

/// Renders `scene` — its height map, `render.views` random views and
/// `render.crops` map crops, optionally its evaluation coverage — into the
/// folder `out`, which appears complete (ending with stats.json and
/// SHA256SUMS) or not at all.
pub fn render_scene_folder(
    scene: &Scene,
    out: &Path,
    options: &RenderOptions,
    backend: &ResolvedBackend,
) -> Result<RenderReport> {
    scene.validate("scene")?;
    if out.exists() && !options.force {
        let is_scene_folder = out.join("scene.json").is_file();
        let is_empty = std::fs::read_dir(out).map(|mut d| d.next().is_none()).unwrap_or(false);
        if !(is_scene_folder || is_empty) {
            return Err(Error::Usage(format!(
                "{}: exists and is not a viewmap scene folder; choose another --out or pass --force to replace it",
                out.display()
            )));
        }
    }
    // Build everything that can fail on input before touching the disk.
    let world = World::build(scene)?;
    let renderer = Renderer::new(CpuTracer::new(world), backend)?;
    let tracer = &renderer.tracer;
    let k = Intrinsics::from_fov(
        scene.camera.width,
        scene.camera.height,
        scene.camera.hfov_deg,
        scene.camera.vfov_deg,
    );
    let grid = Grid::square(
        scene.map.x_min,
        scene.map.y_min,
        scene.map.size,
        scene.render.heightmap_resolution,
    );
    let seed = sample_seed(scene.seed);

    let t0 = Instant::now();
    let heightmap = renderer.render_heightmap(&grid, scene.render.heightmap_spp, seed)?;
    let heightmap_ms = t0.elapsed().as_secs_f64() * 1e3;

    let t0 = Instant::now();
    let poses = view_poses(scene, scene.render.views as usize);
    let views: Vec<Frame> = renderer.render_views(&k, &poses, scene.render.view_spp, seed, 0)?;
    let views_ms = t0.elapsed().as_secs_f64() * 1e3;

    let t0 = Instant::now();
    let coverage = options.eval.then(|| trajectory_coverage(tracer, scene, &heightmap));
    let coverage_ms = t0.elapsed().as_secs_f64() * 1e3;

    // The map crops are cut from: the rendered map, or one fused along the
    // evaluation trajectory with ground-truth poses (labels: ground truth
    // where observed).
    let t0 = Instant::now();
    let r = &scene.render;
    let (crop_map, fused_frames) = match r.crop_source {
        CropSource::Rendered => (None, None),
        CropSource::Fused => {
            let fuse = FuseOptions {
                frames: r.crop_fuse_frames,
                labels: LabelSource::None,
                noise: NoiseConfig::default(),
                fusion: scene.fusion.clone(),
                spp: r.crop_fuse_spp,
                stop_at_observed: Some(r.crop_fuse_coverage),
            };
            let run = fuse_trajectory(&renderer, scene, grid, &fuse)?;
            let (fusion, frames) = (run.fusion, run.frames_used);
            let mut map = fusion.to_image();
            for ((label, truth), h) in map.labels.iter_mut().zip(&heightmap.labels).zip(&map.height) {
                *label = if h.is_finite() {
                    *truth
                } else {
                    crate::classes::NO_LABEL
                };
            }
            map.instances = heightmap.instances.clone();
            (Some(map), Some(frames))
        }
    };
    let fuse_ms = t0.elapsed().as_secs_f64() * 1e3;

    let t0 = Instant::now();
    let staged = StagedDir::new(out)?;
    let dir = staged.path().to_path_buf();
    json::write(&dir.join("scene.json"), scene)?;
    scene_folder::write_cameras(&dir, k, &poses, scene.camera.fps)?;
    let hm_dir = staged.subdir("heightmap")?;
    let views_dir = staged.subdir("views")?;
    let crops_dir = staged.subdir("crops")?;
    let crop_count = scene.render.crop_count();
    let ((hm, vs), crops) = rayon::join(
        || {
            rayon::join(
                || scene_folder::write_heightmap(&hm_dir, &heightmap, "rendered", options.previews),
                || {
                    views
                        .par_iter()
                        .enumerate()
                        .try_for_each(|(i, f)| scene_folder::write_view(&views_dir, i, f, options.previews))
                },
            )
        },
        || {
            let spec = CropSpec {
                count: crop_count,
                size: r.crop_size,
                source: r.crop_source,
                min_observed: if crop_map.is_some() { r.crop_min_observed } else { 0.0 },
                fused_frames,
            };
            write_crops(&crops_dir, scene.seed, crop_map.as_ref().unwrap_or(&heightmap), &spec)
        },
    );
    hm?;
    vs?;
    let (crop_pixels, crops_written) = crops?;
    if let Some(cov) = &coverage {
        let eval_dir = staged.subdir("eval")?;
        let poses = Trajectory::of_scene(scene).poses(cov.frames);
        tum::write(&eval_dir.join("trajectory.tum"), &poses, scene.camera.fps)?;
        json::write(&eval_dir.join("coverage.json"), cov)?;
    }
    if options.mesh {
        scene_folder::write_scene_ply(&dir.join("scene.ply"), &tracer.world)?;
    }
    if options.previews {
        let sheet = scene_folder::overview(&heightmap, &views, 4);
        write_atomic(&dir.join("overview.png"), &crate::io::preview::encode(&sheet))?;
    }
    let mut class_pixels = ClassPixels {
        crops: crop_pixels,
        ..Default::default()
    };
    accumulate(&mut class_pixels.heightmap, &heightmap.labels);
    for v in &views {
        accumulate(&mut class_pixels.views, &v.labels);
    }
    json::write(
        &dir.join(STATS_FILE),
        &SceneStats {
            format_version: 1,
            objects: scene.objects.len() as u32,
            views: views.len() as u32,
            crops: crops_written,
            class_pixels,
        },
    )?;
    if options.coco {
        super::coco::export_scene_folder(&dir)?;
    }
    let files = write_checksums(&dir)?;
    let out = staged.commit()?;
    let write_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(RenderReport {
        out,
        triangles: tracer.world.triangle_count(),
        views: views.len(),
        crops: crops_written as usize,
        fused_frames,
        fuse_ms,
        bvh_build_ms: tracer.build_time.as_secs_f64() * 1e3,
        heightmap_ms,
        views_ms,
        coverage_ms,
        write_ms,
        files,
        coverage,
    })
}
