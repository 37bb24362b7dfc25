//! The `viewmap` command line: parses arguments, calls the library, prints.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};

use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::{Config, EXAMPLE_TOML};
use viewmap::dataset::{RenderOptions, load_scene, render_scene_folder};
use viewmap::scene::sample_scene;

#[derive(Parser)]
#[command(
    name = "viewmap",
    version,
    about = "Labelled RGB-D data from random table-top scenes, and a benchmark of view-based vs map-based semantic labelling",
    long_about = None
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render one scene (height map, views, mesh, previews) for inspection.
    Render(RenderArgs),
    /// Print the embedded example configuration (all defaults, documented).
    ExampleConfig,
}

#[derive(Args)]
struct RenderArgs {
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
    /// View width in pixels (the field of view stays as configured).
    #[arg(long, requires = "height")]
    width: Option<u32>,
    /// View height in pixels.
    #[arg(long, requires = "width")]
    height: Option<u32>,
    /// RGB samples per pixel of the views.
    #[arg(long)]
    spp: Option<u32>,
    /// Skip the colourised previews and overview.png.
    #[arg(long)]
    no_previews: bool,
    /// Replace --out even if it is not an earlier render.
    #[arg(long)]
    force: bool,
}

fn run_render(args: RenderArgs) -> anyhow::Result<()> {
    let mut scene = if let Some(path) = &args.scene {
        load_scene(path)?
    } else {
        let config = match &args.config {
            Some(path) => Config::load(path)?,
            None => Config::from_toml(EXAMPLE_TOML, "built-in example config")?,
        };
        let library = AssetLibrary::from_config(&config.assets)?;
        sample_scene(&config, &library, args.seed.unwrap_or(0), args.split)?
    };
    if let Some(v) = args.views {
        scene.render.views = v;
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
        force: args.force,
    };
    let report = render_scene_folder(&scene, &args.out, &options)
        .with_context(|| format!("rendering into {}", args.out.display()))?;
    println!(
        "scene seed {} ({} objects, {} triangles): wrote {} files, {:.1} MB to {}",
        scene.seed,
        scene.objects.len(),
        report.triangles,
        report.files,
        report.bytes as f64 / 1e6,
        report.out.display()
    );
    println!(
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
    );
    let overview = report.out.join("overview.png");
    if overview.exists() {
        println!("  look at {}", overview.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Render(args) => run_render(args),
        Command::ExampleConfig => {
            print!("{EXAMPLE_TOML}");
            Ok(())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
