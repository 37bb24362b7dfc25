//! The `evaluate` command: per-class IoU, precision and recall of a network.

use std::path::PathBuf;

use super::shared::at_least_one;
use clap::Args;

use viewmap::assets::Split;
use viewmap::segnet::Task;
use viewmap::segnet::evaluate::evaluate_split;
use viewmap::segnet::label::bundled_model_path;

#[derive(Args)]
pub struct EvaluateArgs {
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
    #[arg(long, value_name = "N", value_parser = at_least_one::<usize>)]
    samples: Option<usize>,
    /// Also write the figures and the confusion matrix to this JSON file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: EvaluateArgs) -> anyhow::Result<()> {
    let model = args.model.clone().unwrap_or_else(|| bundled_model_path(args.task));
    let report = evaluate_split(
        &model,
        args.task,
        &args.data,
        args.split.name(),
        args.samples,
        args.quiet,
    )?;
    print!("{}", Summary { report: &report });
    if let Some(path) = &args.json {
        viewmap::io::json::write(path, &report)?;
        println!("  -> {}", path.display());
    }
    Ok(())
}

/// What `evaluate` prints: the model on the split, per class.
struct Summary<'a> {
    report: &'a viewmap::segnet::evaluate::EvaluationReport,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary { report } = *self;
        writeln!(
            f,
            "{} on {} {} ({} of {} samples, {} scenes): mIoU {:.4}, pixel accuracy {:.4}",
            report.model,
            report.data,
            report.split,
            report.samples,
            report.split_samples,
            report.scenes,
            report.miou,
            report.pixel_accuracy
        )?;
        let cell = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
        writeln!(f, "  {:<16} {:>8} {:>9} {:>8}", "class", "IoU", "precision", "recall")?;
        for (c, name) in report.classes.iter().enumerate() {
            writeln!(
                f,
                "  {:<16} {:>8} {:>9} {:>8}",
                name,
                cell(report.iou[c]),
                cell(report.precision[c]),
                cell(report.recall[c])
            )?;
        }
        Ok(())
    }
}
