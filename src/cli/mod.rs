//! The command line, in ripgrep's shape: [`Cli`] and its [`Command`]s
//! here, one file per command with its flags and what it prints; flags that
//! several commands share are defined once in [`shared`]. Every command
//! calls the library and prints its report; nothing here computes.

mod bench;
mod calibrate;
mod evaluate;
mod fit_hybrid;
mod fuse;
mod generate;
mod index;
mod info;
mod label;
mod note;
mod render;
mod sensor_profile;
pub mod shared;
mod train;

use clap::{Parser, Subcommand};
use viewmap::config::EXAMPLE_TOML;

#[derive(Parser)]
#[command(
    name = "viewmap",
    version,
    about = "Labelled RGB-D data from random table-top scenes, and a benchmark of view-based vs map-based semantic labelling",
    long_about = None
)]
pub struct Cli {
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// The end-to-end comparison: view-based vs map-based vs hybrid labelling on the test scenes (results.json, report.md, plots).
    Bench(bench::BenchArgs),
    /// Render one scene (height map, views, crops, mesh, previews) for inspection.
    Render(render::RenderArgs),
    /// Generate a dataset (train/val/test scene folders) from a config.
    Generate(generate::GenerateArgs),
    /// Rebuild DIR/manifest.json from the scene folders (e.g. after sharded runs).
    Index(index::IndexArgs),
    /// Fuse a scene's evaluation trajectory (or a folder of views) into a labelled height map.
    Fuse(fuse::FuseArgs),
    /// Train a labelling network (view: RGB-D views; map: RGB + height crops).
    Train(train::TrainArgs),
    /// Label a folder's views and height map with the view and map networks.
    Label(label::LabelArgs),
    /// Per-class IoU, precision and recall of a network on a dataset split.
    Evaluate(evaluate::EvaluateArgs),
    /// Fit per-class offsets on a network's classifier bias to the validation mIoU (undoes the tilt of class-weighted training) and write the calibrated model.
    Calibrate(calibrate::CalibrateArgs),
    /// Measure a depth sensor model on planar targets over its range and at 0-70 degrees, beside the device's published noise figures (CSV, JSON, plots).
    SensorProfile(sensor_profile::SensorProfileArgs),
    /// Print the GPU adapters found, the backend `--backend auto` would use, and the bundled models.
    Info(info::InfoArgs),
    /// Fit the hybrid's pooling of view-based and map-based evidence on a validation bench run (`[bench] split = "val"`); name the fit in a model set's pairs.toml.
    FitHybrid(fit_hybrid::FitHybridArgs),
    /// Record in a model file which splits fed a choice a person made, and what it was (shown by `info --model`).
    Note(note::NoteArgs),
    /// Print the embedded example configuration (all defaults, documented).
    ExampleConfig,
}

impl Command {
    /// Runs the command.
    pub fn run(self) -> anyhow::Result<()> {
        match self {
            Command::Bench(args) => bench::run(args),
            Command::Render(args) => render::run(args),
            Command::Generate(args) => generate::run(args),
            Command::Index(args) => index::run(args),
            Command::Fuse(args) => fuse::run(args),
            Command::Train(args) => train::run(args),
            Command::Label(args) => label::run(args),
            Command::Evaluate(args) => evaluate::run(args),
            Command::Calibrate(args) => calibrate::run(args),
            Command::SensorProfile(args) => sensor_profile::run(args),
            Command::Note(args) => note::run(args),
            Command::FitHybrid(args) => fit_hybrid::run(args),
            Command::Info(args) => info::run(args),
            Command::ExampleConfig => {
                print!("{EXAMPLE_TOML}");
                Ok(())
            }
        }
    }
}
