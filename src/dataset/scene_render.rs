use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geometry::{Grid, Intrinsics};
use crate::io::{StagedDir, json, scene_folder, write_atomic};
use crate::render::{CpuTracer, Frame, World, sample_seed};
use crate::scene::{Scene, SceneError, view_poses};

/// What to write besides the core files.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Colourised previews and overview.png.
    pub previews: bool,
    /// scene.ply.
    pub mesh: bool,
    /// Replace an existing output folder that is not a viewmap scene folder.
    pub force: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            previews: true,
            mesh: true,
            force: false,
        }
    }
}

/// What a render did and how long it took.
#[derive(Clone, Debug)]
pub struct RenderReport {
    pub out: PathBuf,
    pub triangles: usize,
    pub views: usize,
    pub bvh_build_ms: f64,
    pub heightmap_ms: f64,
    pub views_ms: f64,
    pub write_ms: f64,
    pub files: usize,
    pub bytes: u64,
}

/// Reads and validates a scene.json.
pub fn load_scene(path: &Path) -> Result<Scene> {
    let scene: Scene = json::read(path)?;
    scene.validate(&path.display().to_string())?;
    Ok(scene)
}

fn folder_stats(dir: &Path) -> (usize, u64) {
    let mut files = 0;
    let mut bytes = 0;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        if let Ok(rd) = std::fs::read_dir(&d) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p);
                } else if let Ok(m) = e.metadata() {
                    files += 1;
                    bytes += m.len();
                }
            }
        }
    }
    (files, bytes)
}

/// Renders `scene` (its height map and `scene.render.views` random views)
/// into the folder `out`, which appears complete or not at all.
pub fn render_scene_folder(scene: &Scene, out: &Path, options: &RenderOptions) -> Result<RenderReport> {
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
    let tracer = CpuTracer::new(world);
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
    let heightmap = tracer.render_heightmap(&grid, scene.render.heightmap_spp, seed);
    let heightmap_ms = t0.elapsed().as_secs_f64() * 1e3;

    let t0 = Instant::now();
    let poses = view_poses(scene, scene.render.views as usize);
    let views: Vec<Frame> = poses
        .iter()
        .enumerate()
        .map(|(i, pose)| tracer.render_view(&k, pose, scene.render.view_spp, seed, i as u32))
        .collect();
    let views_ms = t0.elapsed().as_secs_f64() * 1e3;

    let t0 = Instant::now();
    let staged = StagedDir::new(out)?;
    let dir = staged.path().to_path_buf();
    json::write(&dir.join("scene.json"), scene)?;
    scene_folder::write_cameras(&dir, k, &poses, scene.camera.fps)?;
    let hm_dir = staged.subdir("heightmap")?;
    let views_dir = staged.subdir("views")?;
    let (hm, vs) = rayon::join(
        || scene_folder::write_heightmap(&hm_dir, &heightmap, "rendered", options.previews),
        || {
            views
                .par_iter()
                .enumerate()
                .try_for_each(|(i, f)| scene_folder::write_view(&views_dir, i, f, options.previews))
        },
    );
    hm?;
    vs?;
    if options.mesh {
        scene_folder::write_scene_ply(&dir.join("scene.ply"), &tracer.world)?;
    }
    if options.previews {
        let sheet = scene_folder::overview(&heightmap, &views, 4);
        write_atomic(&dir.join("overview.png"), &crate::io::preview::encode(&sheet))?;
    }
    let out = staged.commit()?;
    let write_ms = t0.elapsed().as_secs_f64() * 1e3;
    let (files, bytes) = folder_stats(&out);
    Ok(RenderReport {
        out,
        triangles: tracer.world.triangle_count(),
        views: views.len(),
        bvh_build_ms: tracer.build_time.as_secs_f64() * 1e3,
        heightmap_ms,
        views_ms,
        write_ms,
        files,
        bytes,
    })
}

impl From<crate::geometry::PoseError> for Error {
    fn from(e: crate::geometry::PoseError) -> Self {
        Error::Scene(SceneError::Placement(e.to_string()))
    }
}
