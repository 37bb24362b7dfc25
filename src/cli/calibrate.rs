//! The `calibrate` command: class offsets fitted to validation mIoU.

use std::path::PathBuf;

use super::shared::{at_least_one, positive_f32};
use anyhow::Context;
use clap::Args;

use viewmap::assets::Split;
use viewmap::segnet::Task;
use viewmap::segnet::label::bundled_model_path;

#[derive(Args)]
pub struct CalibrateArgs {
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
    #[arg(long, value_name = "N", value_parser = at_least_one::<usize>)]
    samples: Option<usize>,
    /// Candidate offsets span +-RANGE (natural-log units: an offset of -ln 2
    /// halves a class's odds)...
    #[arg(long, default_value_t = 5.0, value_name = "RANGE", value_parser = positive_f32)]
    range: f32,
    /// ...in steps of STEP.
    #[arg(long, default_value_t = 0.01, value_name = "STEP", value_parser = positive_f32)]
    step: f32,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    use viewmap::segnet::calibrate::{OffsetGrid, calibrate_model};
    let model = args.model.clone().unwrap_or_else(|| bundled_model_path(args.task));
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
    print!(
        "{}",
        Summary {
            model: &model,
            report: &report,
            data: &args.data
        }
    );
    report.model.save(&args.out)?;
    println!("  -> {}", args.out.display());
    Ok(())
}

/// What `calibrate` prints: the fitted offsets, validation and test before and after.
struct Summary<'a> {
    model: &'a std::path::Path,
    report: &'a viewmap::segnet::calibrate::CalibrationReport,
    data: &'a std::path::Path,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary { model, report, data } = *self;
        let r = &report.record;
        let cell = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
        writeln!(
            f,
            "{}: offsets fitted on {} {} samples ({} pixels) in {} rounds",
            model.display(),
            r.samples,
            r.split,
            r.pixels,
            r.rounds
        )?;
        writeln!(
            f,
            "  {:<16} {:>8} {:>10} {:>10}",
            "class", "offset", "val IoU", "with it"
        )?;
        for (c, name) in viewmap::classes::CLASS_NAMES.iter().enumerate() {
            writeln!(
                f,
                "  {:<16} {:>8.2} {:>10} {:>10}",
                name,
                r.offsets[c],
                cell(r.iou_before[c]),
                cell(r.iou_after[c])
            )?;
        }
        writeln!(
            f,
            "  val mIoU {:.4} -> {:.4} (in-sample: the offsets were chosen on it)",
            r.miou_before, r.miou_after
        )?;
        if r.offsets.iter().any(|o| o.abs() >= r.grid_range) {
            writeln!(
                f,
                "  note: an offset reached the edge of the candidates (+-{}); a larger --range may fit better",
                r.grid_range
            )?;
        }
        match (&report.test_before, &report.test_after) {
            (Some(before), Some(after)) => {
                writeln!(f, "  test mIoU {:.4} -> {:.4}", before.miou(), after.miou())?;
                writeln!(
                    f,
                    "  {:<16} {:>8} {:>9} {:>8}",
                    "test, with it", "IoU", "precision", "recall"
                )?;
                for (c, name) in viewmap::classes::CLASS_NAMES.iter().enumerate() {
                    writeln!(
                        f,
                        "  {:<16} {:>8} {:>9} {:>8}   (without: {} / {} / {})",
                        name,
                        cell(after.iou()[c]),
                        cell(after.precision()[c]),
                        cell(after.recall()[c]),
                        cell(before.iou()[c]),
                        cell(before.precision()[c]),
                        cell(before.recall()[c])
                    )?;
                }
            }
            _ => writeln!(
                f,
                "  no test split in {}: the model's test figures are cleared",
                data.display()
            )?,
        }
        Ok(())
    }
}
