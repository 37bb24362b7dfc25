//! The `label` command: a folder's views and height map, labelled.

use std::path::PathBuf;

use super::shared::at_least_one;
use clap::Args;

use viewmap::segnet::Task;
use viewmap::segnet::label::{MapMethod, label_folder, load_model};

#[derive(Args)]
pub struct LabelArgs {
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
    #[arg(long, default_value_t = 4, value_parser = at_least_one::<usize>)]
    batch: usize,
    /// Only the views / only the height map.
    #[arg(long, conflicts_with = "map_only")]
    views_only: bool,
    #[arg(long)]
    map_only: bool,
}

pub fn run(args: LabelArgs) -> anyhow::Result<()> {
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
    print!(
        "{}",
        Summary {
            report: &report,
            method: args.map_method
        }
    );
    Ok(())
}

/// What `label` prints: views and map labelled, and how fast.
struct Summary<'a> {
    report: &'a viewmap::segnet::label::LabelReport,
    method: MapMethod,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Summary { report, method } = *self;
        writeln!(
            f,
            "labelled {} views ({:.1} ms each; forward {:.1} ms per view) -> {}",
            report.views,
            report.view_ms_per_frame,
            report.view_forward_ms,
            report.out.display()
        )?;
        if let Some((r, c)) = report.map {
            writeln!(f, "  height map {r}x{c} ({:?}) in {:.2} s", method, report.map_s)?;
        }
        let scored = [
            ("views", &report.view_truth, "views/NNNNNN_overview.png"),
            ("map (observed vertices)", &report.map_truth, "heightmap/overview.png"),
        ];
        for (what, truth, overview) in scored {
            let Some(c) = truth else { continue };
            let cell = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
            let per_class: Vec<String> = viewmap::classes::CLASS_NAMES
                .iter()
                .zip(c.iou())
                .map(|(name, v)| format!("{name} {}", cell(v)))
                .collect();
            writeln!(
                f,
                "  {what} against the folder's labels: mIoU {:.4}; IoU {}; see {}",
                c.miou(),
                per_class.join(", "),
                report.out.join(overview).display()
            )?;
        }
        Ok(())
    }
}
