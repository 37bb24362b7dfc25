//! The `train` command: a labelling network from a dataset.

use std::path::PathBuf;

use super::shared::{at_least_one, non_negative_f64};
use clap::Args;

use viewmap::segnet::Task;
use viewmap::segnet::train::{TrainConfig, TrainOptions, train};

#[derive(Args)]
pub struct TrainArgs {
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
    /// zoom_in, hard_examples, ...; see docs/networks.md).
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
    #[arg(long, value_parser = at_least_one::<u64>)]
    steps: Option<u64>,
    /// Override the seed (initialisation, batches, augmentation, dropout):
    /// the matched pairs of a recipe differ only in it.
    #[arg(long)]
    seed: Option<u64>,
    /// Stop at the first checkpoint after this many minutes (the best model
    /// is then tested as at the end); continue later with --resume.
    #[arg(long, value_name = "MINUTES", value_parser = non_negative_f64, allow_negative_numbers = true)]
    max_minutes: Option<f64>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(s) = args.steps {
        config.steps = s;
    }
    if let Some(s) = args.seed {
        config.seed = s;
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
    // --max-minutes is finite and >= 0 (its parser refuses the rest).
    let time_limit = args.max_minutes.map(|m| std::time::Duration::from_secs_f64(m * 60.0));
    let options = TrainOptions {
        resume: args.resume,
        init: args.init.clone(),
        quiet: args.quiet,
        time_limit,
    };
    let report = train(args.task, &args.data, &args.out, &config, &options)?;
    print!(
        "{}",
        Summary {
            report: &report,
            steps: config.steps
        }
    );
    Ok(())
}

/// What `train` prints at the end: steps, the best model and its accuracy.
struct Summary<'a> {
    report: &'a viewmap::segnet::train::TrainReport,
    steps: u64,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary { report, steps } = *self;
        if report.steps < steps {
            writeln!(
                f,
                "stopped at the time limit after step {} of {}; continue with --resume",
                report.steps, steps
            )?;
        }
        writeln!(
            f,
            "{} steps in {:.0} s -> {}",
            report.steps,
            report.wall_s,
            report.best.display()
        )?;
        if let Some(v) = report.best_val_miou {
            writeln!(f, "  best validation mIoU {v:.4}")?;
        }
        if let Some(c) = &report.test {
            let iou: Vec<String> = c
                .iou()
                .iter()
                .map(|v| v.map_or("-".into(), |x| format!("{x:.3}")))
                .collect();
            writeln!(
                f,
                "  test mIoU {:.4}, per class (surface, remote, keyboard, plane) {}",
                c.miou(),
                iou.join(" ")
            )?;
        }
        Ok(())
    }
}
