//! The `bench` command: the end-to-end comparison.

use std::path::PathBuf;

use clap::Args;

use viewmap::bench::{BenchOptions, Preset};
use viewmap::dataset::Shard;

use super::shared::{BackendFlag, shard_or_env};

#[derive(Args)]
pub struct BenchArgs {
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
    /// A model set: DIR/pairs.toml lists named (view, map) pairs, matched or not, paths relative to DIR.
    /// Every pair runs on the same rendered frames; results combine the matched pairs. Replaces --view-model,
    /// --map-model and $VIEWMAP_MODELS.
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    #[command(flatten)]
    renderer: BackendFlag,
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

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let shard = shard_or_env(args.shard)?;
    let options = BenchOptions {
        preset: args.preset,
        config: args.config,
        data: args.data,
        view_model: args.view_model,
        map_model: args.map_model,
        models: args.models,
        shard,
        force: args.force,
        out: args.out,
        quiet: args.quiet,
    };
    let t0 = std::time::Instant::now();
    let outcome = viewmap::bench::run(&options, &args.renderer.backend.resolve()?)?;
    print!(
        "{}",
        Summary {
            outcome: &outcome,
            seconds: t0.elapsed().as_secs_f64()
        }
    );
    Ok(())
}

/// What `bench` prints: scenes run, then (once complete) the final mIoU per method and the findings.
struct Summary<'a> {
    outcome: &'a viewmap::bench::BenchOutcome,
    seconds: f64,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary { outcome, seconds } = *self;
        writeln!(
            f,
            "bench: {} scenes run, {} already complete, in {:.1} s -> {}",
            outcome.scenes_run,
            outcome.scenes_skipped,
            seconds,
            outcome.out.display()
        )?;
        let Some(r) = &outcome.results else {
            writeln!(
                f,
                "  {} scenes of the list still pending (other shards); run without --shard once they are done to merge and report",
                outcome.scenes_pending
            )?;
            return Ok(());
        };
        let m = &r.methods;
        writeln!(
            f,
            "  final mIoU after {} frames, mean over {} scenes [95 % CI]:",
            r.bench.frames,
            r.scenes.len()
        )?;
        let mut rows = vec![("view-based", &m.view), ("map-based (sliding window)", &m.map_window)];
        if let Some(t) = &m.map_tiled {
            rows.push(("map-based (tiled)", t));
        }
        rows.push(("hybrid", &m.hybrid));
        for (name, x) in rows {
            writeln!(
                f,
                "    {name:<28} {:.3} [{:.3}, {:.3}]",
                x.final_miou, x.final_miou_ci[0], x.final_miou_ci[1]
            )?;
        }
        writeln!(f, "  findings:")?;
        for finding in &r.findings {
            writeln!(f, "    - {finding}")?;
        }
        writeln!(f, "  report: {}", outcome.out.join("report.md").display())?;
        Ok(())
    }
}
