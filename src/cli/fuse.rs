//! The `fuse` command: a trajectory or a folder of views into a labelled height map.

use std::path::PathBuf;

use super::shared::{BackendFlag, at_least_one, non_negative_f64};
use anyhow::Context;
use clap::Args;

use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::{Config, EXAMPLE_TOML};
use viewmap::dataset::fused::{
    FuseOptions, LabelSource, TimingSummary, fuse_folder, fuse_scene, parse_map_arg, summarize, write_fused,
};
use viewmap::dataset::load_scene;
use viewmap::fusion::noise::NoiseConfig;

use viewmap::render::sensor_preset::sensor_aware_fusion;
use viewmap::scene::sample_scene;

#[derive(Args)]
pub struct FuseArgs {
    /// Fuse the trajectory of this scene.json.
    #[arg(long, conflicts_with_all = ["seed", "input"])]
    scene: Option<PathBuf>,
    /// Fuse the trajectory of the scene sampled from this seed (as `render --seed`).
    #[arg(long, conflicts_with = "input")]
    seed: Option<u64>,
    /// Instances the seeded scene draws from.
    #[arg(long, value_enum, default_value_t = SplitSelection::All)]
    split: SplitSelection,
    /// TOML configuration for --seed (scene sampling, [fusion] parameters).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Fuse the views of a folder in the `viewmap render` layout instead.
    #[arg(long)]
    input: Option<PathBuf>,
    /// With --input: DIR2/views/NNNNNN_probs.npy (C, H, W) class probabilities per view.
    #[arg(long, requires = "input")]
    probs: Option<PathBuf>,
    /// With --input and no DIR/heightmap/meta.json: the grid X_MIN,Y_MIN,SIZE,COLS.
    #[arg(long, requires = "input")]
    map: Option<String>,
    /// Frames of the trajectory to fuse (default: the scene's trajectory.frames).
    #[arg(long, value_parser = at_least_one::<u32>)]
    frames: Option<u32>,
    /// Per-pixel labels fused with the geometry.
    #[arg(long, value_enum, default_value_t = LabelSource::Gt)]
    labels: LabelSource,
    /// Gaussian depth noise (metres) added to the depth the system sees.
    #[arg(long, default_value_t = 0.0, value_parser = non_negative_f64, allow_negative_numbers = true)]
    depth_noise: f64,
    /// Pose noise: translation standard deviation per axis (metres).
    #[arg(long, default_value_t = 0.0, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pose_noise_t: f64,
    /// Pose noise: rotation standard deviation per axis (degrees).
    #[arg(long, default_value_t = 0.0, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pose_noise_r_deg: f64,
    /// Seed of the noise.
    #[arg(long, default_value_t = 0)]
    noise_seed: u64,
    /// Distance decay of the label likelihood (1/m).
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    alpha: Option<f64>,
    /// RGB samples per pixel of the rendered frames.
    #[arg(long, default_value_t = 1, value_parser = at_least_one::<u32>)]
    spp: u32,
    #[command(flatten)]
    renderer: BackendFlag,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: FuseArgs) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::from_toml(EXAMPLE_TOML, "built-in example config")?,
    };
    let mut fusion = config.fusion.clone();
    if let Some(a) = args.alpha {
        fusion.alpha = a;
    }
    fusion.depth_noise_m = fusion.depth_noise_m.max(args.depth_noise);
    let t0 = std::time::Instant::now();
    let (fused, has_truth) = if let Some(input) = &args.input {
        let grid = args
            .map
            .as_deref()
            .map(parse_map_arg)
            .transpose()
            .map_err(anyhow::Error::msg)?;
        // A folder's views carry no sensor name: the config's
        // render.depth_sensor says which device measured them.
        let fusion = sensor_aware_fusion(&fusion, config.render.depth_sensor);
        fuse_folder(input, args.probs.as_deref(), grid, fusion)?
    } else {
        let scene = match (&args.scene, args.seed) {
            (Some(p), _) => load_scene(p)?,
            (None, seed) => {
                let library = AssetLibrary::from_config(&config.assets)?;
                sample_scene(&config.scene_settings(), &library, seed.unwrap_or(0), args.split)?
            }
        };
        let options = FuseOptions {
            frames: args.frames.unwrap_or(scene.trajectory.frames),
            labels: args.labels,
            noise: NoiseConfig {
                depth_sigma_m: args.depth_noise,
                pose_sigma_t_m: args.pose_noise_t,
                pose_sigma_r_deg: args.pose_noise_r_deg,
                seed: args.noise_seed,
            },
            fusion,
            spp: args.spp.max(1),
            stop_at_observed: None,
        };
        (fuse_scene(&scene, &options, &args.renderer.backend.resolve()?)?, true)
    };
    let summary = has_truth.then(|| summarize(&fused.fusion, &fused.ground_truth, fused.frames_used));
    let timings = TimingSummary::of(&fused.timings);
    let out = write_fused(
        &args.out,
        &fused.fusion,
        has_truth.then_some(&fused.ground_truth),
        summary.as_ref(),
        Some(&timings),
        Some((&fused.record, &fused.poses)),
    )
    .with_context(|| format!("writing {}", args.out.display()))?;
    print!(
        "{}",
        Summary {
            frames: fused.frames_used,
            seconds: t0.elapsed().as_secs_f64(),
            out: &out,
            truth: summary.as_ref(),
            timings: &timings,
        }
    );
    Ok(())
}

/// What `fuse` prints: frames fused, and against the ground truth, how well.
struct Summary<'a> {
    frames: u32,
    seconds: f64,
    out: &'a std::path::Path,
    truth: Option<&'a viewmap::dataset::fused::FusionSummary>,
    timings: &'a TimingSummary,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary {
            frames,
            seconds,
            out,
            truth,
            timings,
        } = *self;
        writeln!(f, "fused {} frames in {:.1} s -> {}", frames, seconds, out.display())?;
        if let Some(s) = truth {
            let ms = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2} ms"));
            writeln!(
                f,
                "  observed {:.2}% | height error median {:.2} mm, RMSE {:.2} mm | label mIoU {:.4} observed, {:.4} interior, {:.4} all",
                100.0 * s.observed_fraction,
                1e3 * s.height.median_abs_m,
                1e3 * s.height.rmse_m,
                s.miou_observed,
                s.miou_interior,
                s.miou_all
            )?;
            writeln!(
                f,
                "  per frame (median): reconstruction {}, semantic fusion {}",
                ms(timings.reconstruction_ms_median),
                ms(timings.semantic_ms_median)
            )?;
        }
        Ok(())
    }
}
