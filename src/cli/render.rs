//! The `render` command: one scene into a folder, for inspection.

use std::path::PathBuf;

use super::shared::{BackendFlag, ExportFormat, at_least_one};
use anyhow::Context;
use clap::Args;

use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::{Config, EXAMPLE_TOML};
use viewmap::dataset::{RenderOptions, load_scene, render_scene_folder};

use viewmap::scene::sample_scene;

#[derive(Args)]
pub struct RenderArgs {
    /// Re-render a scene.json written by an earlier render.
    #[arg(long, conflicts_with_all = ["seed", "split", "config"])]
    scene: Option<PathBuf>,
    /// Sample the scene from this seed (default 0 when --scene is absent).
    #[arg(long)]
    seed: Option<u64>,
    /// Which instances the scene draws from.
    #[arg(long, value_enum, default_value_t = SplitSelection::All)]
    split: SplitSelection,
    /// TOML configuration (defaults: `viewmap example-config`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder (replaced if it holds an earlier render).
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Number of random views.
    #[arg(long)]
    views: Option<u32>,
    /// Number of height-map crops (default: as many as views).
    #[arg(long)]
    crops: Option<u32>,
    /// View width in pixels (the field of view stays as configured).
    #[arg(long, requires = "height", value_parser = at_least_one::<u32>)]
    width: Option<u32>,
    /// View height in pixels.
    #[arg(long, requires = "width", value_parser = at_least_one::<u32>)]
    height: Option<u32>,
    /// RGB samples per pixel of the views.
    #[arg(long, value_parser = at_least_one::<u32>)]
    spp: Option<u32>,
    /// Also follow the evaluation trajectory and write eval/ (trajectory.tum, coverage.json).
    #[arg(long)]
    eval: bool,
    #[command(flatten)]
    renderer: BackendFlag,
    /// Also write annotations of the views and crops (coco: OUT/coco_views.json and coco_crops.json).
    #[arg(long, value_enum)]
    export: Option<ExportFormat>,
    /// Skip the colourised previews and overview.png.
    #[arg(long)]
    no_previews: bool,
    /// Replace --out even if it is not an earlier render.
    #[arg(long)]
    force: bool,
}

pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    let mut scene = if let Some(path) = &args.scene {
        load_scene(path)?
    } else {
        let config = match &args.config {
            Some(path) => Config::load(path)?,
            None => Config::from_toml(EXAMPLE_TOML, "built-in example config")?,
        };
        let library = AssetLibrary::from_config(&config.assets)?;
        sample_scene(&config.scene_settings(), &library, args.seed.unwrap_or(0), args.split)?
    };
    if let Some(v) = args.views {
        scene.render.views = v;
    }
    if let Some(c) = args.crops {
        scene.render.crops = Some(c);
    }
    if let (Some(w), Some(h)) = (args.width, args.height) {
        scene.camera.width = w;
        scene.camera.height = h;
    }
    if let Some(s) = args.spp {
        scene.render.view_spp = s;
    }
    let options = RenderOptions {
        previews: !args.no_previews,
        mesh: true,
        eval: args.eval,
        force: args.force,
        coco: args.export == Some(ExportFormat::Coco),
    };
    let backend = args.renderer.backend.resolve()?;
    let report = render_scene_folder(&scene, &args.out, &options, &backend)
        .with_context(|| format!("rendering into {}", args.out.display()))?;
    print!(
        "{}",
        Summary {
            scene: &scene,
            report: &report
        }
    );
    Ok(())
}

/// What `render` prints: the scene, what was written, and how long each step took.
struct Summary<'a> {
    scene: &'a viewmap::scene::Scene,
    report: &'a viewmap::dataset::RenderReport,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary { scene, report } = *self;
        writeln!(
            f,
            "scene seed {} ({} objects, {} triangles): wrote {} files, {:.1} MB to {}",
            scene.seed,
            scene.objects.len(),
            report.triangles,
            report.files.len() + 1,
            report.bytes() as f64 / 1e6,
            report.out.display()
        )?;
        writeln!(
            f,
            "  BVH build {:.1} ms | height map {}x{} {:.1} ms | {} views {}x{} @ {} spp {:.1} ms | encode+write {:.1} ms",
            report.bvh_build_ms,
            scene.render.heightmap_resolution,
            scene.render.heightmap_resolution,
            report.heightmap_ms,
            report.views,
            scene.camera.width,
            scene.camera.height,
            scene.render.view_spp,
            report.views_ms,
            report.write_ms
        )?;
        if let Some(frames) = report.fused_frames {
            writeln!(
                f,
                "  fused {frames} trajectory frames for the map crops ({:.0} ms)",
                report.fuse_ms
            )?;
        }
        if let Some(c) = &report.coverage {
            let fmt = |f: Option<u32>| f.map_or("not reached".to_string(), |f| format!("{f} frames"));
            writeln!(
                f,
                "  evaluation trajectory: {} frames, coverage {:.4}; 95% at {}, 99% at {}, 100% at {} ({:.0} ms)",
                c.frames,
                c.coverage.last().copied().unwrap_or(0.0),
                fmt(c.frames_95),
                fmt(c.frames_99),
                fmt(c.frames_100),
                report.coverage_ms
            )?;
        }
        let overview = report.out.join("overview.png");
        if overview.exists() {
            writeln!(f, "  look at {}", overview.display())?;
        }
        Ok(())
    }
}
