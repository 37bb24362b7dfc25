//! `viewmap bench`: the end-to-end comparison the project exists for —
//! view-based labelling (a CNN on every keyframe, Bayesian fusion into the
//! map) against map-based labelling (a CNN on the fused map), plus the
//! hybrid the seed proposes, on the test scenes, over frames and over
//! compute time, with the seed's Tables I and II, the alpha study and the
//! pose / depth noise studies, intervals over scenes, a report and plots.
//!
//! The top of the data flow: it calls the scene sampler, the renderer,
//! the fusion engine and the networks through their public APIs.
//!
//! - [`protocol`]: `[bench]` settings ([`BenchConfig`]), presets, config files.
//! - [`runner`]: one scene, every method from the same frames ([`SceneResult`]).
//! - [`stats`]: bootstrap intervals, paired differences, quantiles.
//! - [`results`]: results.json ([`Results`]) and the CSVs.
//! - [`report`]: report.md and its findings; [`plots`]: the figures.
//!
//! Output folder: `bench.json` (what the run is: config, models; a
//! different one is refused unless `--force`), `scenes/NNNNNN/result.json`
//! per scene (written atomically as each finishes, so a killed run resumes
//! and shards share one folder), then, once every scene is there, the
//! merged `results.json`, `report.md`, `*.csv`, plots and `figure.png`.

pub mod pairs;
pub mod plots;
pub mod protocol;
pub mod report;
pub mod results;
pub mod runner;
pub mod sensor_profile;
pub mod stats;

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

pub use protocol::{BenchConfig, BenchSetup, Preset, ViewLabels};
pub use results::Results;
pub use runner::SceneResult;

use crate::assets::{AssetLibrary, Split};
use crate::checksum::sha256_file;
use crate::config::Config;
use crate::dataset::{Shard, sample_dataset_scene};
use crate::error::{Error, Result};
use crate::io::{IoError, StagedDir, json, write_atomic};
use crate::render::ResolvedBackend;
use crate::scene::DepthSensor;
use crate::segnet::evaluate::evaluate_split;
use crate::segnet::label::{bundled_model_path, load_model};
use crate::segnet::{Model, Task};

/// How to run the benchmark.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// The protocol preset the config file's `[bench]` keys go over.
    pub preset: Preset,
    /// A TOML file: `[bench]` over the preset, other sections over scenes/dataset.toml.
    pub config: Option<PathBuf>,
    /// A dataset folder whose test split Table I is measured on.
    pub data: Option<PathBuf>,
    /// The view network (None: the bundled one).
    pub view_model: Option<PathBuf>,
    /// The map network (None: the bundled one).
    pub map_model: Option<PathBuf>,
    /// This process's shard of the scene list (None: the whole list).
    pub shard: Option<Shard>,
    /// Start over when the folder holds results of another run.
    pub force: bool,
    /// The output folder.
    pub out: PathBuf,
    /// No progress bar.
    pub quiet: bool,
}

/// What a run did.
#[derive(Debug)]
pub struct BenchOutcome {
    /// Scenes this call ran.
    pub scenes_run: usize,
    /// Scenes already complete in the folder.
    pub scenes_skipped: usize,
    /// Scenes of the list not yet complete (other shards).
    pub scenes_pending: usize,
    /// The merged results, once every scene of the list is complete.
    pub results: Option<Results>,
    /// The output folder.
    pub out: PathBuf,
}

/// bench.json: what the folder's results were made with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchInfo {
    /// Version of bench.json.
    pub format_version: u32,
    /// The viewmap version that wrote it.
    pub tool_version: String,
    /// SHA-256 of the configuration, protocol and models: what a resume must match.
    pub hash: String,
    /// The scene and rendering configuration.
    pub config: Config,
    /// The protocol.
    pub bench: BenchConfig,
    /// The networks, by path and SHA-256.
    pub models: results::ModelInfo,
}

const INFO_FILE: &str = "bench.json";

/// Rough cost of each step on this project's 2-core reference machine in
/// one of its slow hours (2026-12-18, when the sgemm yardstick ran at
/// 69-78 GFLOP/s against 183-187 in quiet hours), from the per-step
/// timings of `viewmap bench --preset paper` scenes; quiet hours run up to
/// 2x faster.
const EST_RENDER_MS_PER_SPP: f64 = 8.0;
/// The view network on one frame.
const EST_FORWARD_MS: f64 = 34.0;
/// The view network on a noise-study input, from the frame's RGB stem.
const EST_STEM_FORWARD_MS: f64 = 31.0;
/// Correspondence and geometry update of one map, per frame.
const EST_GEOMETRY_MS: f64 = 3.5;
/// One label pass (a map's own posterior or an alpha layer), per keyframe.
const EST_LABEL_MS: f64 = 7.0;
/// One map labelling (sliding window or tiled) or hybrid pass.
const EST_MAP_LABEL_S: f64 = 0.8;
/// A noise cell's final map labelling, admission and scores.
const EST_CELL_SCORE_S: f64 = 1.0;
/// A depth sensor model on one 320x240 frame (`cargo bench --bench path`).
fn est_sensor_ms(sensor: DepthSensor) -> f64 {
    match sensor {
        DepthSensor::Ideal => 0.0,
        DepthSensor::StructuredLight | DepthSensor::D405 | DepthSensor::D435 | DepthSensor::KinectV1 => 12.0,
        DepthSensor::Tof | DepthSensor::AzureKinectNfov => 16.0,
        // Two infrared renders and block matching.
        DepthSensor::Stereo => 85.0,
    }
}

/// Estimated wall time (seconds) of `scenes` scenes of this setup, of
/// which `noise_scenes` run the noise study.
pub fn estimate_seconds(setup: &BenchSetup, scenes: usize, noise_scenes: usize) -> f64 {
    let b = &setup.bench;
    let frames = f64::from(b.frames);
    let keyframes = (frames / f64::from(b.keyframe_every)).ceil();
    let sensors = (b.depth_sensors.len() as u32 * b.noise_seeds) as f64;
    let sensor_ms: f64 = b.depth_sensors.iter().map(|s| est_sensor_ms(*s)).sum::<f64>() * f64::from(b.noise_seeds);
    // The opt-in sensor-aware row fuses each preset's depth once more.
    let aware_lanes = if b.sensor_aware_fusion {
        (b.depth_sensors.iter().filter(|s| s.is_preset()).count() as u32 * b.noise_seeds) as f64
    } else {
        0.0
    };
    let cells = (b.pose_noise_t_m.len() * b.depth_noise_m.len()).saturating_sub(1) as f64 * f64::from(b.noise_seeds)
        + sensors
        + aware_lanes;
    let depth_inputs = (b.depth_noise_m.len().saturating_sub(1) as u32 * b.noise_seeds) as f64 + sensors;
    // Map labellings from about 55 % of the trajectory on (where coverage
    // usually reaches 99 %), plus the last frame.
    let map_labellings =
        ((frames * 0.45 / f64::from(b.map_eval_every)).ceil() + 1.0) * if b.map_tiled { 2.0 } else { 1.0 };
    let hybrid_passes = (frames / f64::from(b.hybrid_every)).ceil();
    let map_frame_s = |label_passes: f64| (frames * EST_GEOMETRY_MS + keyframes * EST_LABEL_MS * label_passes) / 1e3;
    // The alpha layers share the main map's geometry.
    let per_scene = frames * EST_RENDER_MS_PER_SPP * f64::from(b.view_spp) / 1e3
        + keyframes * EST_FORWARD_MS / 1e3
        + map_frame_s(1.0 + b.alphas.len() as f64)
        + (map_labellings + hybrid_passes) * EST_MAP_LABEL_S;
    let per_noise_scene = cells * map_frame_s(1.0)
        + keyframes * depth_inputs * EST_STEM_FORWARD_MS / 1e3
        + frames * sensor_ms / 1e3
        + cells * EST_CELL_SCORE_S;
    per_scene * scenes as f64 + per_noise_scene * noise_scenes.min(scenes) as f64
}

/// A model's path as results record it: relative to the project root when
/// it lies inside it (the bundled models), else as given, so results name
/// no folder of the machine that made them.
fn recorded_path(p: &Path) -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    p.strip_prefix(root).unwrap_or(p).display().to_string()
}

fn model_info(view: (&Path, &Model), map: (&Path, &Model)) -> Result<results::ModelInfo> {
    let hash = |p: &Path| sha256_file(p).map_err(|e| Error::from(IoError::new(p, e)));
    Ok(results::ModelInfo {
        view: recorded_path(view.0),
        view_sha256: hash(view.0)?,
        map: recorded_path(map.0),
        map_sha256: hash(map.0)?,
        view_budget: Some(pairs::NetworkBudget::of(view.1)),
        map_budget: Some(pairs::NetworkBudget::of(map.1)),
    })
}

fn info_hash(config: &Config, bench: &BenchConfig, models: &results::ModelInfo) -> String {
    let text = serde_json::to_string(&(config, bench, &models.view_sha256, &models.map_sha256)).expect("serialises");
    crate::checksum::sha256_hex(text.as_bytes())
}

/// Checks (or records) that `out` holds this run; `--force` clears other results.
fn claim(out: &Path, info: &BenchInfo, force: bool) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| IoError::new(out, e))?;
    let path = out.join(INFO_FILE);
    if path.exists() {
        let existing: BenchInfo = json::read(&path)?;
        if existing.hash == info.hash {
            return Ok(());
        }
        if !force {
            return Err(Error::Usage(format!(
                "{}: holds results of a different bench configuration or model (hash {} != {}); use another --out, or --force to start over",
                path.display(),
                &existing.hash[..12],
                &info.hash[..12]
            )));
        }
        let scenes = out.join("scenes");
        if scenes.exists() {
            std::fs::remove_dir_all(&scenes).map_err(|e| IoError::new(&scenes, e))?;
        }
    }
    json::write(&path, info)?;
    Ok(())
}

fn scene_dir(out: &Path, index: u32) -> PathBuf {
    out.join("scenes").join(format!("{index:06}"))
}

/// A complete scene's result, if its folder holds one.
fn read_scene(out: &Path, index: u32) -> Option<SceneResult> {
    let path = scene_dir(out, index).join("result.json");
    json::read::<SceneResult>(&path).ok().filter(|r| r.index == index)
}

/// Table I on a dataset's test split with `viewmap evaluate`'s code.
fn table_i_from_data(data: &Path, view: &Path, map: &Path, quiet: bool) -> Result<Vec<results::TableIRow>> {
    let mut rows = Vec::new();
    for (task, path, name, seed) in [
        (Task::View, view, "view", results::SEED_TABLE_I_VIEW),
        (Task::Map, map, "map", results::SEED_TABLE_I_MAP),
    ] {
        let r = evaluate_split(path, task, data, "test", None, quiet)?;
        rows.push(results::TableIRow {
            network: name.to_string(),
            miou: r.miou,
            iou: std::array::from_fn(|c| r.iou.get(c).copied().flatten()),
            seed,
            source: format!("`viewmap evaluate` on {} test ({} samples)", data.display(), r.samples),
        });
    }
    Ok(rows)
}

/// Runs (or resumes) the benchmark into `options.out`.
pub fn run(options: &BenchOptions, backend: &ResolvedBackend) -> Result<BenchOutcome> {
    let setup = BenchSetup::load(options.preset, options.config.as_deref())?;
    let (config, bench) = (&setup.config, &setup.bench);
    let view_path = options
        .view_model
        .clone()
        .unwrap_or_else(|| bundled_model_path(Task::View));
    let map_path = options
        .map_model
        .clone()
        .unwrap_or_else(|| bundled_model_path(Task::Map));
    let view_model = load_model(Some(&view_path), Task::View)?;
    let map_model = load_model(Some(&map_path), Task::Map)?;
    let models = model_info((&view_path, &view_model), (&map_path, &map_model))?;
    // Table I from a dataset first: a folder without a test split fails
    // before anything is written.
    let table_i = match (&options.data, options.shard) {
        (Some(data), None) => Some(table_i_from_data(data, &view_path, &map_path, options.quiet)?),
        (Some(data), Some(_)) => {
            crate::segnet::data::SampleIndex::open(data, "test", Task::View)?;
            None
        }
        (None, _) => None,
    };
    let info = BenchInfo {
        format_version: 1,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        hash: info_hash(config, bench, &models),
        config: config.clone(),
        bench: bench.clone(),
        models: models.clone(),
    };
    claim(&options.out, &info, options.force)?;

    let library = AssetLibrary::from_config(&config.assets)?;
    let list = bench.scene_list(config);
    let shard = options.shard.unwrap_or(Shard::WHOLE);
    let mine: Vec<(u32, u32)> = list
        .iter()
        .enumerate()
        .map(|(p, &i)| (p as u32, i))
        .filter(|(p, _)| shard.owns(*p))
        .collect();
    let todo: Vec<(u32, u32)> = mine
        .iter()
        .copied()
        .filter(|&(_, i)| read_scene(&options.out, i).is_none())
        .collect();
    let skipped = mine.len() - todo.len();
    if !options.quiet {
        let noise = todo.iter().filter(|(p, _)| bench.noise_scenes.contains(p)).count();
        let est = estimate_seconds(&setup, todo.len(), noise);
        eprintln!(
            "bench: {} of {} scenes to run ({} already complete), {} frames each; estimated {:.1} min on the 2-core reference machine in a slow hour (quiet hours run up to 2x faster)",
            todo.len(),
            list.len(),
            skipped,
            bench.frames,
            est / 60.0
        );
    }
    let ctx = runner::RunContext {
        config,
        bench,
        view_model: &view_model,
        map_model: &map_model,
        backend,
    };
    let progress = if options.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(todo.len() as u64 * u64::from(bench.frames))
    };
    progress.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames, {elapsed} elapsed, ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    for (k, &(position, index)) in todo.iter().enumerate() {
        progress.set_message(format!("scene {index} ({}/{})", k + 1, todo.len()));
        let scene = sample_dataset_scene(config, &library, Split::Test, index)?;
        let staged = StagedDir::new(&scene_dir(&options.out, index))?;
        let figure = (position == 0).then(|| staged.path().to_path_buf());
        let result = runner::run_scene(&ctx, &scene, index, position, figure.as_deref(), &progress)?;
        json::write(&staged.path().join("result.json"), &result)?;
        staged.commit()?;
        let last = |c: &[runner::CurvePoint]| c.last().map_or(0.0, |p| p.score.miou_all);
        let line = format!(
            "scene {index}: final mIoU view {:.3}, map {:.3}, hybrid {:.3}; map start {} ({:.0} s)",
            last(&result.view),
            last(&result.map_window),
            last(&result.hybrid),
            result.start_frame.map_or("never".into(), |f| format!("at {f} frames")),
            result.timings.wall_s
        );
        // A hidden bar (not a terminal) drops println; say it on stderr then.
        if progress.is_hidden() {
            if !options.quiet {
                eprintln!("{line}");
            }
        } else {
            progress.println(line);
        }
    }
    progress.finish_and_clear();

    let complete: Vec<Option<SceneResult>> = list.iter().map(|&i| read_scene(&options.out, i)).collect();
    let pending = complete.iter().filter(|r| r.is_none()).count();
    let mut outcome = BenchOutcome {
        scenes_run: todo.len(),
        scenes_skipped: skipped,
        scenes_pending: pending,
        results: None,
        out: options.out.clone(),
    };
    if options.shard.is_some() || pending > 0 {
        return Ok(outcome);
    }
    let scenes: Vec<SceneResult> = complete.into_iter().flatten().collect();
    let machine = results::Machine::here(backend.name());
    let results = results::combine(&scenes, config, bench, models, machine, table_i);
    write_report(&options.out, &results, &scenes)?;
    outcome.results = Some(results);
    Ok(outcome)
}

/// results.json, report.md, the CSVs, the plots and the figure.
pub fn write_report(out: &Path, results: &Results, scenes: &[SceneResult]) -> Result<()> {
    json::write(&out.join("results.json"), results)?;
    results::write_csvs(out, results)?;
    plots::write_plots(out, results, scenes)?;
    if let Some(first) = scenes.iter().find(|s| s.position == 0) {
        let fig = scene_dir(out, first.index).join("figure.png");
        if fig.exists() {
            write_atomic(&out.join("figure.png"), &crate::io::read_file(&fig)?)?;
        }
    }
    write_atomic(&out.join("report.md"), report::markdown(results).as_bytes())?;
    Ok(())
}
