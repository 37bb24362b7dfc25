//! The `generate` command: dataset splits from a config.

use std::path::PathBuf;

use super::shared::{BackendFlag, ExportFormat, at_least_one, shard_or_env};
use anyhow::Context;
use clap::{Args, ValueEnum};

use viewmap::assets::Split;
use viewmap::config::Config;
use viewmap::dataset::{GenerateOptions, Shard, generate, peak_memory_mb};

#[derive(Args)]
pub struct GenerateArgs {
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
    #[arg(long, value_parser = at_least_one::<usize>)]
    jobs: Option<usize>,
    #[command(flatten)]
    renderer: BackendFlag,
    /// Accept a changed config or a different backend under an existing --out.
    #[arg(long)]
    force: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Also write each test scene's evaluation trajectory as a sequence (DIR/sequences/test_NNNNNN).
    #[arg(long, value_enum)]
    export_sequence: Option<SequenceFormat>,
    /// Also write annotations per split once the dataset is complete (coco: DIR/coco_SPLIT_views.json and _crops.json).
    #[arg(long, value_enum)]
    export: Option<ExportFormat>,
    /// Frames per exported sequence (default: trajectory.frames).
    #[arg(long, value_parser = at_least_one::<u32>)]
    sequence_frames: Option<u32>,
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

pub fn run(args: GenerateArgs) -> anyhow::Result<()> {
    let config = Config::load(&args.config)?;
    let splits = match args.split {
        SplitArg::Train => vec![Split::Train],
        SplitArg::Val => vec![Split::Val],
        SplitArg::Test => vec![Split::Test],
        SplitArg::All => Split::ALL.to_vec(),
    };
    let shard = shard_or_env(args.shard)?.unwrap_or(Shard::WHOLE);
    let options = GenerateOptions {
        splits,
        shard,
        backend: args.renderer.backend,
        force: args.force,
        quiet: args.quiet,
        export_tum: args.export_sequence.is_some(),
        export_coco: args.export == Some(ExportFormat::Coco),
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
    print!(
        "{}",
        Summary {
            shard,
            summary: &summary,
            out: &args.out
        }
    );
    Ok(())
}

/// What `generate` prints: the shard's scenes, output and speed, and where the manifests are.
struct Summary<'a> {
    shard: Shard,
    summary: &'a viewmap::dataset::GenerateSummary,
    out: &'a std::path::Path,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary { shard, summary, out } = *self;
        let per_scene = summary.bytes as f64 / summary.scenes.max(1) as f64 / 1e6;
        writeln!(
            f,
            "shard {}/{}: {} scenes ({} rendered, {} already complete) in {:.1} s -> {}",
            shard.index,
            shard.count,
            summary.scenes,
            summary.rendered,
            summary.skipped,
            summary.seconds,
            out.display()
        )?;
        writeln!(
            f,
            "  {} views, {} crops, {} height maps, {:.1} MB ({per_scene:.2} MB/scene); peak memory {:.0} MB",
            summary.views,
            summary.crops,
            summary.heightmaps,
            summary.bytes as f64 / 1e6,
            peak_memory_mb().unwrap_or(f64::NAN)
        )?;
        if summary.rendered > 0 {
            writeln!(
                f,
                "  {:.2} scenes/min, {:.1} views/s rendered",
                summary.rendered as f64 / summary.seconds * 60.0,
                summary.views as f64 * summary.rendered as f64 / summary.scenes.max(1) as f64 / summary.seconds
            )?;
        }
        if summary.sequences > 0 {
            writeln!(
                f,
                "  {} TUM sequences in {}",
                summary.sequences,
                out.join("sequences").display()
            )?;
        }
        for p in &summary.coco {
            writeln!(f, "  COCO annotations {}", p.display())?;
        }
        if let Some(p) = &summary.shard_manifest {
            writeln!(f, "  shard manifest {}", p.display())?;
        }
        match &summary.manifest {
            Some(p) => writeln!(f, "  dataset complete: {}", p.display())?,
            None => writeln!(
                f,
                "  dataset not complete yet (other shards or splits pending); `viewmap index` rebuilds the manifest"
            )?,
        }
        Ok(())
    }
}
