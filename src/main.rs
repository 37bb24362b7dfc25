//! The `viewmap` command line: parses arguments, calls the library, prints.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Parser, Subcommand, ValueEnum};

use viewmap::assets::{AssetLibrary, Split, SplitSelection};
use viewmap::bench::{BenchOptions, Preset};
use viewmap::config::{Config, EXAMPLE_TOML};
use viewmap::dataset::fused::{
    FuseOptions, LabelSource, TimingSummary, fuse_folder, fuse_scene, parse_map_arg, summarize, write_fused,
};
use viewmap::dataset::{
    GenerateOptions, RenderOptions, Shard, generate, index, load_scene, peak_memory_mb, render_scene_folder,
};
use viewmap::fusion::noise::NoiseConfig;
use viewmap::render::Backend;
use viewmap::scene::sample_scene;
use viewmap::segnet::Task;
use viewmap::segnet::evaluate::evaluate_split;
use viewmap::segnet::label::{MapMethod, bundled_model_path, label_folder, load_model};
use viewmap::segnet::train::{TrainConfig, TrainOptions, train};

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
    /// The end-to-end comparison: view-based vs map-based vs hybrid labelling on the test scenes (results.json, report.md, plots).
    Bench(BenchArgs),
    /// Render one scene (height map, views, crops, mesh, previews) for inspection.
    Render(RenderArgs),
    /// Generate a dataset (train/val/test scene folders) from a config.
    Generate(GenerateArgs),
    /// Rebuild DIR/manifest.json from the scene folders (e.g. after sharded runs).
    Index(IndexArgs),
    /// Fuse a scene's evaluation trajectory (or a folder of views) into a labelled height map.
    Fuse(FuseArgs),
    /// Train a labelling network (view: RGB-D views; map: RGB + height crops).
    Train(TrainArgs),
    /// Label a folder's views and height map with the view and map networks.
    Label(LabelArgs),
    /// Per-class IoU, precision and recall of a network on a dataset split.
    Evaluate(EvaluateArgs),
    /// Fit per-class offsets on a network's classifier bias to the validation mIoU (undoes the tilt of class-weighted training) and write the calibrated model.
    Calibrate(CalibrateArgs),
    /// Print the GPU adapters found, the backend `--backend auto` would use, and the bundled models.
    Info(InfoArgs),
    /// Print the embedded example configuration (all defaults, documented).
    ExampleConfig,
}

#[derive(Args)]
struct InfoArgs {
    /// Describe this model file (architecture, training, accuracy) instead.
    #[arg(long)]
    model: Option<PathBuf>,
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
    /// Number of height-map crops (default: as many as views).
    #[arg(long)]
    crops: Option<u32>,
    /// View width in pixels (the field of view stays as configured).
    #[arg(long, requires = "height")]
    width: Option<u32>,
    /// View height in pixels.
    #[arg(long, requires = "width")]
    height: Option<u32>,
    /// RGB samples per pixel of the views.
    #[arg(long)]
    spp: Option<u32>,
    /// Also follow the evaluation trajectory and write eval/ (trajectory.tum, coverage.json).
    #[arg(long)]
    eval: bool,
    /// Renderer: the CPU tracer (reference), the GPU tracer, or a hardware GPU if present.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    backend: Backend,
    /// Skip the colourised previews and overview.png.
    #[arg(long)]
    no_previews: bool,
    /// Replace --out even if it is not an earlier render.
    #[arg(long)]
    force: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum SplitArg {
    Train,
    Val,
    Test,
    All,
}

#[derive(Clone, Copy, ValueEnum)]
enum SequenceFormat {
    Tum,
}

#[derive(Args)]
struct BenchArgs {
    /// Protocol defaults: quick (2 scenes, every method, about 3 min) or paper (27 scenes x 1000 frames, full studies).
    #[arg(long, value_enum, default_value_t = Preset::Quick)]
    preset: Preset,
    /// TOML file: a [bench] section over the preset, other sections over scenes/dataset.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// A dataset folder (viewmap generate) whose test split Table I is measured on.
    #[arg(long)]
    data: Option<PathBuf>,
    /// View network (default: the bundled models/view.vmnet).
    #[arg(long)]
    view_model: Option<PathBuf>,
    /// Map network (default: the bundled models/map.vmnet).
    #[arg(long)]
    map_model: Option<PathBuf>,
    /// Renderer of the frames.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    backend: Backend,
    /// This process's shard K/N of the scene list (positions p with p mod N == K); a final run without --shard merges.
    /// Default: from SLURM_ARRAY_TASK_ID/COUNT or JOB_COMPLETION_INDEX + VIEWMAP_SHARD_COUNT, else the whole list.
    #[arg(long)]
    shard: Option<Shard>,
    /// Start over when --out holds results of another configuration or model.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Output folder (resumed when it holds the same run).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct GenerateArgs {
    /// TOML configuration (see scenes/dataset.toml and scenes/quick.toml).
    #[arg(long)]
    config: PathBuf,
    /// Dataset folder (created; an existing dataset of the same config is resumed).
    #[arg(long)]
    out: PathBuf,
    /// Which split(s) to generate.
    #[arg(long, value_enum, default_value_t = SplitArg::All)]
    split: SplitArg,
    /// This process's shard K/N: scenes i with i mod N == K. Default: from
    /// SLURM_ARRAY_TASK_ID/COUNT or JOB_COMPLETION_INDEX + VIEWMAP_SHARD_COUNT, else 0/1.
    #[arg(long)]
    shard: Option<Shard>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Renderer.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    backend: Backend,
    /// Accept a changed config or a different backend under an existing --out.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Also write each test scene's evaluation trajectory as a sequence (DIR/sequences/test_NNNNNN).
    #[arg(long, value_enum)]
    export_sequence: Option<SequenceFormat>,
    /// Frames per exported sequence (default: trajectory.frames).
    #[arg(long)]
    sequence_frames: Option<u32>,
}

#[derive(Args)]
struct FuseArgs {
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
    #[arg(long)]
    frames: Option<u32>,
    /// Per-pixel labels fused with the geometry.
    #[arg(long, value_enum, default_value_t = LabelSource::Gt)]
    labels: LabelSource,
    /// Gaussian depth noise (metres) added to the depth the system sees.
    #[arg(long, default_value_t = 0.0)]
    depth_noise: f64,
    /// Pose noise: translation standard deviation per axis (metres).
    #[arg(long, default_value_t = 0.0)]
    pose_noise_t: f64,
    /// Pose noise: rotation standard deviation per axis (degrees).
    #[arg(long, default_value_t = 0.0)]
    pose_noise_r_deg: f64,
    /// Seed of the noise.
    #[arg(long, default_value_t = 0)]
    noise_seed: u64,
    /// Distance decay of the label likelihood (1/m).
    #[arg(long)]
    alpha: Option<f64>,
    /// RGB samples per pixel of the rendered frames.
    #[arg(long, default_value_t = 1)]
    spp: u32,
    /// Renderer of the trajectory frames.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    backend: Backend,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct TrainArgs {
    /// Which network: views (RGB + depth) or map crops (RGB + height).
    #[arg(long, value_enum)]
    task: Task,
    /// Dataset folder written by `viewmap generate` (train, val and test splits).
    #[arg(long)]
    data: PathBuf,
    /// Model file to write (the best by validation mIoU; FILE.last, FILE.state
    /// and FILE.curve.json beside it).
    #[arg(long)]
    out: PathBuf,
    /// Training configuration TOML (architecture, optimiser, batch, steps, crop,
    /// zoom_in, hard_examples, ...; see README.md, "Labelling networks").
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue from FILE.last and FILE.state.
    #[arg(long)]
    resume: bool,
    /// Fine-tune: start from this model's weights with a fresh optimiser and
    /// this configuration's schedule; the configuration's architecture is the
    /// model's, the model's with encoder stages appended (the network is
    /// grown: the new stages start as a pass-through), the model's with
    /// wider stages (the network is widened, keeping its function), or the
    /// model's with `global_context = true` (a view network gets a
    /// global-context module whose output starts at zero). A configuration
    /// with `hard_examples` ranks the training samples by this model's
    /// score (listed in FILE.hard.json).
    #[arg(long, value_name = "MODEL")]
    init: Option<PathBuf>,
    /// Override the number of steps.
    #[arg(long)]
    steps: Option<u64>,
    /// Stop at the first checkpoint after this many minutes (the best model
    /// is then tested as at the end); continue later with --resume.
    #[arg(long, value_name = "MINUTES")]
    max_minutes: Option<f64>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
struct EvaluateArgs {
    /// Which network: views (RGB + depth) or map crops (RGB + height).
    #[arg(long, value_enum)]
    task: Task,
    /// Model file (default: the bundled models/view.vmnet or models/map.vmnet).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Dataset folder written by `viewmap generate` and indexed.
    #[arg(long)]
    data: PathBuf,
    /// Which split's samples (views or crops).
    #[arg(long, value_enum, default_value_t = Split::Test)]
    split: Split,
    /// Only this many samples, spread evenly over the split (training's
    /// validation uses the same subset for its `val_samples`).
    #[arg(long, value_name = "N")]
    samples: Option<usize>,
    /// Also write the figures and the confusion matrix to this JSON file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
struct CalibrateArgs {
    /// Which network: views (RGB + depth) or map crops (RGB + height).
    #[arg(long, value_enum)]
    task: Task,
    /// Model file to calibrate (default: the bundled models/view.vmnet or models/map.vmnet).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Dataset folder written by `viewmap generate` and indexed; the offsets
    /// are fitted on its validation split, and its test split (if any) is
    /// measured with and without them.
    #[arg(long)]
    data: PathBuf,
    /// Calibrated model file to write (atomically; may not be the input).
    #[arg(long)]
    out: PathBuf,
    /// Fit on only this many validation samples, spread evenly.
    #[arg(long, value_name = "N")]
    samples: Option<usize>,
    /// Candidate offsets span +-RANGE (natural-log units: an offset of -ln 2
    /// halves a class's odds)...
    #[arg(long, default_value_t = 5.0, value_name = "RANGE")]
    range: f32,
    /// ...in steps of STEP.
    #[arg(long, default_value_t = 0.01, value_name = "STEP")]
    step: f32,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
struct LabelArgs {
    /// View network (default: the bundled models/view.vmnet).
    #[arg(long)]
    view_model: Option<PathBuf>,
    /// Map network (default: the bundled models/map.vmnet).
    #[arg(long)]
    map_model: Option<PathBuf>,
    /// Folder in the scene-folder layout (cameras.json + views/, and/or heightmap/).
    #[arg(long)]
    input: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// How to label the height map.
    #[arg(long, value_enum, default_value_t = MapMethod::Single)]
    map_method: MapMethod,
    /// Views per forward pass.
    #[arg(long, default_value_t = 4)]
    batch: usize,
    /// Only the views / only the height map.
    #[arg(long, conflicts_with = "map_only")]
    views_only: bool,
    #[arg(long)]
    map_only: bool,
}

#[derive(Args)]
struct IndexArgs {
    /// Dataset folder.
    dir: PathBuf,
    /// Re-hash every file instead of trusting the scene folders' SHA256SUMS.
    #[arg(long)]
    verify: bool,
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
    };
    let backend = args.backend.resolve()?;
    let report = render_scene_folder(&scene, &args.out, &options, &backend)
        .with_context(|| format!("rendering into {}", args.out.display()))?;
    println!(
        "scene seed {} ({} objects, {} triangles): wrote {} files, {:.1} MB to {}",
        scene.seed,
        scene.objects.len(),
        report.triangles,
        report.files.len() + 1,
        report.bytes() as f64 / 1e6,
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
    if let Some(frames) = report.fused_frames {
        println!(
            "  fused {frames} trajectory frames for the map crops ({:.0} ms)",
            report.fuse_ms
        );
    }
    if let Some(c) = &report.coverage {
        let fmt = |f: Option<u32>| f.map_or("not reached".to_string(), |f| format!("{f} frames"));
        println!(
            "  evaluation trajectory: {} frames, coverage {:.4}; 95% at {}, 99% at {}, 100% at {} ({:.0} ms)",
            c.frames,
            c.coverage.last().copied().unwrap_or(0.0),
            fmt(c.frames_95),
            fmt(c.frames_99),
            fmt(c.frames_100),
            report.coverage_ms
        );
    }
    let overview = report.out.join("overview.png");
    if overview.exists() {
        println!("  look at {}", overview.display());
    }
    Ok(())
}

fn run_bench(args: BenchArgs) -> anyhow::Result<()> {
    let shard = match args.shard {
        Some(s) => Some(s),
        None => Shard::from_env(|k| std::env::var(k).ok())?,
    };
    let options = BenchOptions {
        preset: args.preset,
        config: args.config,
        data: args.data,
        view_model: args.view_model,
        map_model: args.map_model,
        shard,
        force: args.force,
        out: args.out,
        quiet: args.quiet,
    };
    let t0 = std::time::Instant::now();
    let outcome = viewmap::bench::run(&options, &args.backend.resolve()?)?;
    println!(
        "bench: {} scenes run, {} already complete, in {:.1} s -> {}",
        outcome.scenes_run,
        outcome.scenes_skipped,
        t0.elapsed().as_secs_f64(),
        outcome.out.display()
    );
    let Some(r) = &outcome.results else {
        println!(
            "  {} scenes of the list still pending (other shards); run without --shard once they are done to merge and report",
            outcome.scenes_pending
        );
        return Ok(());
    };
    let m = &r.methods;
    println!(
        "  final mIoU after {} frames, mean over {} scenes [95 % CI]:",
        r.bench.frames,
        r.scenes.len()
    );
    let mut rows = vec![("view-based", &m.view), ("map-based (sliding window)", &m.map_window)];
    if let Some(t) = &m.map_tiled {
        rows.push(("map-based (tiled)", t));
    }
    rows.push(("hybrid", &m.hybrid));
    for (name, x) in rows {
        println!(
            "    {name:<28} {:.3} [{:.3}, {:.3}]",
            x.final_miou, x.final_miou_ci[0], x.final_miou_ci[1]
        );
    }
    println!("  findings:");
    for f in &r.findings {
        println!("    - {f}");
    }
    println!("  report: {}", outcome.out.join("report.md").display());
    Ok(())
}

fn run_generate(args: GenerateArgs) -> anyhow::Result<()> {
    let config = Config::load(&args.config)?;
    let splits = match args.split {
        SplitArg::Train => vec![Split::Train],
        SplitArg::Val => vec![Split::Val],
        SplitArg::Test => vec![Split::Test],
        SplitArg::All => Split::ALL.to_vec(),
    };
    let shard = match args.shard {
        Some(s) => s,
        None => Shard::from_env(|k| std::env::var(k).ok())?.unwrap_or(Shard::WHOLE),
    };
    let options = GenerateOptions {
        splits,
        shard,
        backend: args.backend,
        force: args.force,
        quiet: args.quiet,
        export_tum: args.export_sequence.is_some(),
        sequence_frames: args.sequence_frames,
    };
    let run = || generate(&config, &args.out, &options);
    let summary = match args.jobs {
        Some(j) => rayon::ThreadPoolBuilder::new()
            .num_threads(j.max(1))
            .build()
            .context("starting the worker threads")?
            .install(run),
        None => run(),
    }
    .with_context(|| format!("generating into {} from {}", args.out.display(), args.config.display()))?;
    let per_scene = summary.bytes as f64 / summary.scenes.max(1) as f64 / 1e6;
    println!(
        "shard {}/{}: {} scenes ({} rendered, {} already complete) in {:.1} s -> {}",
        shard.index,
        shard.count,
        summary.scenes,
        summary.rendered,
        summary.skipped,
        summary.seconds,
        args.out.display()
    );
    println!(
        "  {} views, {} crops, {} height maps, {:.1} MB ({per_scene:.2} MB/scene); peak memory {:.0} MB",
        summary.views,
        summary.crops,
        summary.heightmaps,
        summary.bytes as f64 / 1e6,
        peak_memory_mb().unwrap_or(f64::NAN)
    );
    if summary.rendered > 0 {
        println!(
            "  {:.2} scenes/min, {:.1} views/s rendered",
            summary.rendered as f64 / summary.seconds * 60.0,
            summary.views as f64 * summary.rendered as f64 / summary.scenes.max(1) as f64 / summary.seconds
        );
    }
    if summary.sequences > 0 {
        println!(
            "  {} TUM sequences in {}",
            summary.sequences,
            args.out.join("sequences").display()
        );
    }
    if let Some(p) = &summary.shard_manifest {
        println!("  shard manifest {}", p.display());
    }
    match &summary.manifest {
        Some(p) => println!("  dataset complete: {}", p.display()),
        None => println!(
            "  dataset not complete yet (other shards or splits pending); `viewmap index` rebuilds the manifest"
        ),
    }
    Ok(())
}

fn run_fuse(args: FuseArgs) -> anyhow::Result<()> {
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
        fuse_folder(input, args.probs.as_deref(), grid, fusion)?
    } else {
        let scene = match (&args.scene, args.seed) {
            (Some(p), _) => load_scene(p)?,
            (None, seed) => {
                let library = AssetLibrary::from_config(&config.assets)?;
                sample_scene(&config, &library, seed.unwrap_or(0), args.split)?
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
        (fuse_scene(&scene, &options, &args.backend.resolve()?)?, true)
    };
    let summary = has_truth.then(|| summarize(&fused.fusion, &fused.ground_truth, fused.frames_used));
    let timings = TimingSummary::of(&fused.timings);
    let out = write_fused(
        &args.out,
        &fused.fusion,
        has_truth.then_some(&fused.ground_truth),
        summary.as_ref(),
        Some(&timings),
    )
    .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "fused {} frames in {:.1} s -> {}",
        fused.frames_used,
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    if let Some(s) = &summary {
        let ms = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2} ms"));
        println!(
            "  observed {:.2}% | height error median {:.2} mm, RMSE {:.2} mm | label mIoU {:.4} observed, {:.4} interior, {:.4} all",
            100.0 * s.observed_fraction,
            1e3 * s.height.median_abs_m,
            1e3 * s.height.rmse_m,
            s.miou_observed,
            s.miou_interior,
            s.miou_all
        );
        println!(
            "  per frame (median): reconstruction {}, semantic fusion {}",
            ms(timings.reconstruction_ms_median),
            ms(timings.semantic_ms_median)
        );
    }
    Ok(())
}

fn run_index(args: IndexArgs) -> anyhow::Result<()> {
    let report = index(&args.dir, args.verify)?;
    println!("{} scenes indexed into {}", report.scenes, report.manifest.display());
    if !report.missing.is_empty() {
        println!("  {} scenes missing (e.g. {})", report.missing.len(), report.missing[0]);
    }
    for (name, why) in &report.corrupt {
        eprintln!("  {name}: {why}");
    }
    if !report.corrupt.is_empty() {
        anyhow::bail!(
            "{} scene folders are incomplete or corrupt; rerun `viewmap generate` to redo them",
            report.corrupt.len()
        );
    }
    Ok(())
}

fn run_train(args: TrainArgs) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(s) = args.steps {
        config.steps = s;
    }
    if let Some(p) = &args.config {
        config
            .check_task(args.task)
            .map_err(|m| anyhow::anyhow!("{}: {m}", p.display()))?;
    }
    let net = viewmap::segnet::Network::new(config.arch.clone(), config.seed);
    println!(
        "training a {:?} network: widths {:?}, {} parameters, receptive field {} px, {:.2} GFLOP per 240x320 forward",
        args.task,
        config.arch.widths,
        net.parameter_count(),
        config.arch.receptive_field(),
        config.arch.flops(240, 320) / 1e9
    );
    let time_limit = match args.max_minutes {
        Some(m) if m.is_finite() && m >= 0.0 => Some(std::time::Duration::from_secs_f64(m * 60.0)),
        Some(m) => anyhow::bail!("--max-minutes must be a non-negative number of minutes, not {m}"),
        None => None,
    };
    let options = TrainOptions {
        resume: args.resume,
        init: args.init.clone(),
        quiet: args.quiet,
        time_limit,
    };
    let report = train(args.task, &args.data, &args.out, &config, &options)?;
    if report.steps < config.steps {
        println!(
            "stopped at the time limit after step {} of {}; continue with --resume",
            report.steps, config.steps
        );
    }
    println!(
        "{} steps in {:.0} s -> {}",
        report.steps,
        report.wall_s,
        report.best.display()
    );
    if let Some(v) = report.best_val_miou {
        println!("  best validation mIoU {v:.4}");
    }
    if let Some(c) = &report.test {
        let iou: Vec<String> = c
            .iou()
            .iter()
            .map(|v| v.map_or("-".into(), |x| format!("{x:.3}")))
            .collect();
        println!(
            "  test mIoU {:.4}, per class (surface, remote, keyboard, plane) {}",
            c.miou(),
            iou.join(" ")
        );
    }
    Ok(())
}

fn run_label(args: LabelArgs) -> anyhow::Result<()> {
    let view = (!args.map_only)
        .then(|| load_model(args.view_model.as_deref(), Task::View))
        .transpose()?;
    let map = (!args.views_only)
        .then(|| load_model(args.map_model.as_deref(), Task::Map))
        .transpose()?;
    let report = label_folder(
        &args.input,
        &args.out,
        view.as_ref(),
        map.as_ref(),
        args.map_method,
        args.batch,
    )?;
    println!(
        "labelled {} views ({:.1} ms each) -> {}",
        report.views,
        report.view_ms_per_frame,
        report.out.display()
    );
    if let Some((r, c)) = report.map {
        println!("  height map {r}x{c} ({:?}) in {:.2} s", args.map_method, report.map_s);
    }
    Ok(())
}

fn run_evaluate(args: EvaluateArgs) -> anyhow::Result<()> {
    let model = args.model.clone().unwrap_or_else(|| bundled_model_path(args.task));
    if args.samples == Some(0) {
        anyhow::bail!("--samples must be at least 1");
    }
    let report = evaluate_split(
        &model,
        args.task,
        &args.data,
        args.split.name(),
        args.samples,
        args.quiet,
    )?;
    println!(
        "{} on {} {} ({} of {} samples, {} scenes): mIoU {:.4}, pixel accuracy {:.4}",
        report.model,
        report.data,
        report.split,
        report.samples,
        report.split_samples,
        report.scenes,
        report.miou,
        report.pixel_accuracy
    );
    let cell = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
    println!("  {:<16} {:>8} {:>9} {:>8}", "class", "IoU", "precision", "recall");
    for (c, name) in report.classes.iter().enumerate() {
        println!(
            "  {:<16} {:>8} {:>9} {:>8}",
            name,
            cell(report.iou[c]),
            cell(report.precision[c]),
            cell(report.recall[c])
        );
    }
    if let Some(path) = &args.json {
        viewmap::io::json::write(path, &report)?;
        println!("  -> {}", path.display());
    }
    Ok(())
}

fn run_calibrate(args: CalibrateArgs) -> anyhow::Result<()> {
    use viewmap::segnet::calibrate::{OffsetGrid, calibrate_model};
    let model = args.model.clone().unwrap_or_else(|| bundled_model_path(args.task));
    if args.samples == Some(0) {
        anyhow::bail!("--samples must be at least 1");
    }
    if std::path::absolute(&model)? == std::path::absolute(&args.out)? {
        anyhow::bail!(
            "--out {} is the input model: write the calibrated model to a new file",
            args.out.display()
        );
    }
    let grid = OffsetGrid::new(args.range, args.step)?;
    // Before the long part, so a bad --out folder costs nothing.
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let report = calibrate_model(
        &model,
        args.task,
        &args.data,
        Split::Val.name(),
        args.samples,
        grid,
        args.quiet,
    )?;
    let r = &report.record;
    let cell = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
    println!(
        "{}: offsets fitted on {} {} samples ({} pixels) in {} rounds",
        model.display(),
        r.samples,
        r.split,
        r.pixels,
        r.rounds
    );
    println!("  {:<16} {:>8} {:>10} {:>10}", "class", "offset", "val IoU", "with it");
    for (c, name) in viewmap::classes::CLASS_NAMES.iter().enumerate() {
        println!(
            "  {:<16} {:>8.2} {:>10} {:>10}",
            name,
            r.offsets[c],
            cell(r.iou_before[c]),
            cell(r.iou_after[c])
        );
    }
    println!(
        "  val mIoU {:.4} -> {:.4} (in-sample: the offsets were chosen on it)",
        r.miou_before, r.miou_after
    );
    if r.offsets.iter().any(|o| o.abs() >= r.grid_range) {
        println!(
            "  note: an offset reached the edge of the candidates (+-{}); a larger --range may fit better",
            r.grid_range
        );
    }
    match (&report.test_before, &report.test_after) {
        (Some(before), Some(after)) => {
            println!("  test mIoU {:.4} -> {:.4}", before.miou(), after.miou());
            println!(
                "  {:<16} {:>8} {:>9} {:>8}",
                "test, with it", "IoU", "precision", "recall"
            );
            for (c, name) in viewmap::classes::CLASS_NAMES.iter().enumerate() {
                println!(
                    "  {:<16} {:>8} {:>9} {:>8}   (without: {} / {} / {})",
                    name,
                    cell(after.iou()[c]),
                    cell(after.precision()[c]),
                    cell(after.recall()[c]),
                    cell(before.iou()[c]),
                    cell(before.precision()[c]),
                    cell(before.recall()[c])
                );
            }
        }
        _ => println!(
            "  no test split in {}: the model's test figures are cleared",
            args.data.display()
        ),
    }
    report.model.save(&args.out)?;
    println!("  -> {}", args.out.display());
    Ok(())
}

fn run_info(args: InfoArgs) -> anyhow::Result<()> {
    if let Some(path) = args.model {
        let model = viewmap::segnet::Model::load(&path)?;
        print!("{}: {}", path.display(), model.summary());
        return Ok(());
    }
    let adapters = viewmap::render::gpu::list_adapters();
    if adapters.is_empty() {
        println!("no GPU adapters found (on Debian, `apt install mesa-vulkan-drivers` gives the software llvmpipe)");
    }
    for a in &adapters {
        println!(
            "adapter: {} | {} | {}{} | {}",
            a.name,
            a.backend,
            a.device_type,
            if a.software { " (software)" } else { "" },
            a.driver
        );
    }
    match Backend::Auto.resolve()? {
        viewmap::render::ResolvedBackend::Gpu(ctx) => println!("--backend auto uses the GPU: {}", ctx.adapter.name),
        viewmap::render::ResolvedBackend::Cpu => println!("--backend auto uses the CPU tracer"),
    }
    println!("rayon threads: {}", rayon::current_num_threads());
    for task in [viewmap::segnet::Task::View, viewmap::segnet::Task::Map] {
        let path = viewmap::segnet::label::bundled_model_path(task);
        match viewmap::segnet::Model::load_for(&path, task) {
            Ok(model) => print!("bundled {}: {}", path.display(), model.summary()),
            Err(e) => println!("bundled {task:?} model: {e}"),
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, so `viewmap info | head` would make println!
    // panic on the closed pipe; restore the Unix default (end quietly, as
    // cat and grep do).
    #[cfg(unix)]
    // SAFETY: no other thread exists yet; SIG_DFL is a valid handler.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Mesa's Vulkan drivers warn on every instance unless XDG_RUNTIME_DIR
    // points at a private folder; give them one.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
        let dir = std::env::temp_dir().join(format!("viewmap-runtime-{user}"));
        if std::fs::create_dir_all(&dir).is_ok() {
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
            }
            // SAFETY: no other thread exists yet.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
        }
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bench(args) => run_bench(args),
        Command::Render(args) => run_render(args),
        Command::Generate(args) => run_generate(args),
        Command::Index(args) => run_index(args),
        Command::Fuse(args) => run_fuse(args),
        Command::Info(args) => run_info(args),
        Command::Train(args) => run_train(args),
        Command::Label(args) => run_label(args),
        Command::Evaluate(args) => run_evaluate(args),
        Command::Calibrate(args) => run_calibrate(args),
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
