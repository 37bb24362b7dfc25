//! Export of a scene's evaluation trajectory as a TUM RGB-D sequence, so an
//! external SLAM system can run on it:
//!
//! ```text
//! rgb/T.png  depth/T.png (16-bit, metres x 5000, 0 = invalid)  depth_exr/T.exr (exact)
//! rgb.txt  depth.txt  groundtruth.txt  associations.txt  calibration.txt
//! ```
//!
//! with T = frame / fps formatted with six decimals.

use std::fmt::Write as _;
use std::path::Path;

use rayon::prelude::*;

use super::fused::TRAJECTORY_VIEW_BASE;
use super::manifest::write_checksums;
use crate::error::Result;
use crate::geometry::Intrinsics;
use crate::io::{StagedDir, exr, png, tum, write_atomic};
use crate::render::{CpuTracer, Renderer, ResolvedBackend, World, sample_seed};
use crate::scene::{Scene, Trajectory};

/// TUM depth PNG scale: value = metres x 5000.
pub const TUM_DEPTH_FACTOR: f32 = 5000.0;

fn tum_depth(d: f32) -> u16 {
    if d.is_finite() && d > 0.0 {
        (d * TUM_DEPTH_FACTOR).round().clamp(1.0, 65_535.0) as u16
    } else {
        0
    }
}

/// Renders `frames` frames of the scene's trajectory into a TUM sequence at `out`.
pub fn export_tum_sequence(scene: &Scene, frames: u32, out: &Path, backend: &ResolvedBackend) -> Result<()> {
    let renderer = Renderer::new(CpuTracer::new(World::build(scene)?), backend)?;
    let k = Intrinsics::from_fov(
        scene.camera.width,
        scene.camera.height,
        scene.camera.hfov_deg,
        scene.camera.vfov_deg,
    );
    let poses = Trajectory::of_scene(scene).poses(frames);
    let fps = scene.camera.fps;
    let stamps: Vec<String> = (0..frames).map(|i| format!("{:.6}", f64::from(i) / fps)).collect();
    let staged = StagedDir::new(out)?;
    let rgb_dir = staged.subdir("rgb")?;
    let depth_dir = staged.subdir("depth")?;
    let exr_dir = staged.subdir("depth_exr")?;
    let seed = sample_seed(scene.seed);
    // In chunks: render (batched on the GPU), then encode in parallel.
    for start in (0..frames as usize).step_by(32) {
        let end = (start + 32).min(frames as usize);
        let rendered = renderer.render_views(
            &k,
            &poses[start..end],
            scene.render.view_spp,
            seed,
            TRAJECTORY_VIEW_BASE + start as u32,
        )?;
        rendered
            .par_iter()
            .enumerate()
            .try_for_each(|(j, frame)| -> Result<()> {
                let i = start + j;
                let (w, h) = (k.width, k.height);
                png::write_rgb8(&rgb_dir.join(format!("{}.png", stamps[i])), w, h, &frame.rgb)?;
                let d: Vec<u16> = frame.depth.iter().map(|&d| tum_depth(d)).collect();
                png::write_gray16(&depth_dir.join(format!("{}.png", stamps[i])), w, h, &d)?;
                exr::write_y(&exr_dir.join(format!("{}.exr", stamps[i])), w, h, &frame.depth)?;
                Ok(())
            })?;
    }
    let dir = staged.path();
    let list = |kind: &str, folder: &str| {
        let mut s = format!(
            "# {kind} images\n# viewmap scene seed {}\n# timestamp filename\n",
            scene.seed
        );
        for t in &stamps {
            let _ = writeln!(s, "{t} {folder}/{t}.png");
        }
        s
    };
    write_atomic(&dir.join("rgb.txt"), list("color", "rgb").as_bytes())?;
    write_atomic(&dir.join("depth.txt"), list("depth", "depth").as_bytes())?;
    let mut assoc = String::new();
    for t in &stamps {
        let _ = writeln!(assoc, "{t} rgb/{t}.png {t} depth/{t}.png");
    }
    write_atomic(&dir.join("associations.txt"), assoc.as_bytes())?;
    tum::write(&dir.join("groundtruth.txt"), &poses, fps)?;
    let calib = format!(
        "# fx fy cx cy width height (pinhole, no distortion; depth factor {TUM_DEPTH_FACTOR})\n{} {} {} {} {} {}\n",
        k.fx, k.fy, k.cx, k.cy, k.width, k.height
    );
    write_atomic(&dir.join("calibration.txt"), calib.as_bytes())?;
    write_checksums(dir)?;
    staged.commit()?;
    Ok(())
}
