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
//! - [`runner`]: one scene, every method of every model pair from the same
//!   frames ([`SceneResult`]); [`pairs`]: the model set (`--models DIR`).
//! - [`stats`]: bootstrap intervals, paired differences, quantiles.
//! - [`results`]: results.json ([`Results`]) and the CSVs.
//! - [`report`]: report.md and its findings; [`plots`]: the figures.
//!
//! Output folder: `bench.json` (what the run is: config, model pairs with
//! their hashes; a different one is refused unless `--force`, so shards of
//! another model set cannot merge), `scenes/NNNNNN/result.json` per scene
//! (the first pair's; `result.PAIR.json` for each further pair; written
//! atomically as each scene finishes, so a killed run resumes and shards
//! share one folder), then, once every scene is there, the merged
//! `results.json`, `report.md`, `*.csv`, plots and `figure.png`.

pub mod calibration;
mod csv;
pub mod hybrid_fit;
mod noise_lanes;
pub mod noise_study;
mod pair_lane;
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

use crate::assets::AssetLibrary;
use crate::config::Config;
use crate::dataset::{Shard, sample_dataset_scene};
use crate::error::{Error, Result};
use crate::io::{IoError, StagedDir, json, write_atomic};
use crate::render::ResolvedBackend;
use crate::scene::DepthSensor;
use crate::segnet::Task;
use crate::segnet::evaluate::evaluate_split;
use crate::segnet::label::bundled_model_path;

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
    /// A model set folder (`DIR/pairs.toml`); excludes `view_model` and
    /// `map_model` and overrides `$VIEWMAP_MODELS`.
    pub models: Option<PathBuf>,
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
    /// The model pairs, by path and SHA-256.
    pub pairs: Vec<pairs::PairInfo>,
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

/// Estimated wall time (seconds) of `scenes` scenes of this setup with
/// `pairs` model pairs, of which `noise_scenes` run the noise study (with
/// the first pair).
pub fn estimate_seconds(setup: &BenchSetup, scenes: usize, noise_scenes: usize, pairs: usize) -> f64 {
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
    // Frames are rendered once for every pair; the alpha layers share the
    // first pair's geometry.
    let per_pair =
        keyframes * EST_FORWARD_MS / 1e3 + map_frame_s(1.0) + (map_labellings + hybrid_passes) * EST_MAP_LABEL_S;
    let per_scene = frames * EST_RENDER_MS_PER_SPP * f64::from(b.view_spp) / 1e3
        + per_pair * pairs.max(1) as f64
        + keyframes * EST_LABEL_MS * b.alphas.len() as f64 / 1e3;
    let per_noise_scene = cells * map_frame_s(1.0)
        + keyframes * depth_inputs * EST_STEM_FORWARD_MS / 1e3
        + frames * sensor_ms / 1e3
        + cells * EST_CELL_SCORE_S;
    per_scene * scenes as f64 + per_noise_scene * noise_scenes.min(scenes) as f64
}

fn info_hash(config: &Config, bench: &BenchConfig, pairs: &[pairs::PairInfo]) -> String {
    let models: Vec<(&str, bool, &str, &str)> = pairs
        .iter()
        .map(|p| {
            (
                p.name.as_str(),
                p.matched,
                p.view.sha256.as_str(),
                p.map.sha256.as_str(),
            )
        })
        .collect();
    // A fitted hybrid joins the hash only where one is given (earlier
    // runs keep their hashes).
    let hybrids: Vec<Option<&str>> = pairs
        .iter()
        .map(|p| p.hybrid.as_ref().map(|h| h.sha256.as_str()))
        .collect();
    let text = if hybrids.iter().all(Option::is_none) {
        serde_json::to_string(&(config, bench, &models))
    } else {
        serde_json::to_string(&(config, bench, &models, &hybrids))
    }
    .expect("serialises");
    crate::checksum::sha256_hex(text.as_bytes())
}

/// Checks (or records) that `out` holds this run; `--force` clears other results.
fn claim(out: &Path, info: &BenchInfo, force: bool) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| IoError::new(out, e))?;
    let path = out.join(INFO_FILE);
    if path.exists() {
        // A bench.json this version cannot read is another run too.
        let existing = json::read::<BenchInfo>(&path).map(|e| e.hash);
        if existing.as_deref().ok() == Some(info.hash.as_str()) {
            return Ok(());
        }
        if !force {
            let what = match &existing {
                Ok(hash) => format!("hash {} != {}", &hash[..12.min(hash.len())], &info.hash[..12]),
                Err(_) => "written by another version of viewmap".to_string(),
            };
            return Err(Error::Usage(format!(
                "{}: holds results of a different bench configuration or model set ({what}); use another --out, or --force to start over",
                path.display()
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

pub(super) fn scene_dir(out: &Path, index: u32) -> PathBuf {
    out.join("scenes").join(format!("{index:06}"))
}

/// A scene folder's file `stem.ext` of pair `k` (named `name`): the first
/// pair's is `stem.ext`, a later pair's `stem.NAME.ext`.
pub(super) fn pair_file(stem: &str, ext: &str, k: usize, name: &str) -> String {
    match k {
        0 => format!("{stem}.{ext}"),
        _ => format!("{stem}.{name}.{ext}"),
    }
}

/// A scene's result file of pair `k` (named `name`).
fn result_file(k: usize, name: &str) -> String {
    pair_file("result", "json", k, name)
}

/// A complete scene's results, one per pair, if its folder holds them.
fn read_scene(out: &Path, index: u32, pairs: &[pairs::ModelPair]) -> Option<Vec<SceneResult>> {
    let dir = scene_dir(out, index);
    pairs
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let path = dir.join(result_file(k, &p.entry.name));
            json::read::<SceneResult>(&path)
                .ok()
                .filter(|r| r.index == index && r.pair == p.entry.name)
        })
        .collect()
}

/// The run's model pairs: the set's, or the one pair of `--view-model` /
/// `--map-model` (the bundled networks by default).
fn model_pairs(options: &BenchOptions) -> Result<Vec<pairs::ModelPair>> {
    if let Some(dir) = &options.models {
        if options.view_model.is_some() || options.map_model.is_some() {
            return Err(Error::Usage(format!(
                "{}: a model set replaces --view-model and --map-model; give one or the other",
                dir.join(pairs::PAIRS_FILE).display()
            )));
        }
        return pairs::load_model_set(dir);
    }
    let bundled = options.view_model.is_none() && options.map_model.is_none();
    let view = options
        .view_model
        .clone()
        .unwrap_or_else(|| bundled_model_path(Task::View));
    let map = options
        .map_model
        .clone()
        .unwrap_or_else(|| bundled_model_path(Task::Map));
    Ok(vec![pairs::single_pair(&view, &map, bundled)?])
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
    let set = model_pairs(options)?;
    // Table I from a dataset first: a folder without a test split fails
    // before anything is written.
    let table_i: Vec<Option<Vec<results::TableIRow>>> = match (&options.data, options.shard) {
        (Some(data), None) => set
            .iter()
            .map(|p| table_i_from_data(data, &p.view_path, &p.map_path, options.quiet).map(Some))
            .collect::<Result<_>>()?,
        (Some(data), Some(_)) => {
            crate::segnet::data::SampleIndex::open(data, "test", Task::View)?;
            vec![None; set.len()]
        }
        (None, _) => vec![None; set.len()],
    };
    let infos: Vec<pairs::PairInfo> = set.iter().map(pairs::ModelPair::info).collect();
    let info = BenchInfo {
        format_version: 2,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        hash: info_hash(config, bench, &infos),
        config: config.clone(),
        bench: bench.clone(),
        pairs: infos.clone(),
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
        .filter(|&(_, i)| read_scene(&options.out, i, &set).is_none())
        .collect();
    let skipped = mine.len() - todo.len();
    if !options.quiet {
        let noise = todo.iter().filter(|(p, _)| bench.noise_scenes.contains(p)).count();
        let est = estimate_seconds(&setup, todo.len(), noise, set.len());
        eprintln!(
            "bench: {} of {} scenes to run ({} already complete), {} frames each, {} model pair(s); estimated {:.1} min on the 2-core reference machine in a slow hour (quiet hours run up to 2x faster)",
            todo.len(),
            list.len(),
            skipped,
            bench.frames,
            set.len(),
            est / 60.0
        );
    }
    let nets: Vec<runner::PairNetworks> = set
        .iter()
        .map(|p| runner::PairNetworks {
            name: &p.entry.name,
            view: &p.view,
            map: &p.map,
            pooling: p.hybrid.as_ref().map(|h| h.0.pooling),
        })
        .collect();
    let ctx = runner::RunContext {
        config,
        bench,
        pairs: &nets,
        backend,
    };
    run_scenes(&ctx, &library, &todo, options)?;

    let complete: Vec<Option<Vec<SceneResult>>> = list.iter().map(|&i| read_scene(&options.out, i, &set)).collect();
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
    let mut runs: Vec<results::PairRun> = infos
        .into_iter()
        .zip(table_i)
        .map(|(info, table_i)| results::PairRun {
            info,
            scenes: Vec::new(),
            table_i,
        })
        .collect();
    for scene in complete.into_iter().flatten() {
        for (run, result) in runs.iter_mut().zip(scene) {
            run.scenes.push(result);
        }
    }
    let machine = results::Machine::here(backend.name());
    let results = results::combine(&runs, config, bench, machine);
    write_report(&options.out, &results, &runs[0].scenes)?;
    outcome.results = Some(results);
    Ok(outcome)
}

/// Runs the scenes of `todo` ((position, index) pairs), each written
/// atomically into its folder as it finishes.
fn run_scenes(
    ctx: &runner::RunContext,
    library: &AssetLibrary,
    todo: &[(u32, u32)],
    options: &BenchOptions,
) -> Result<()> {
    let progress = if options.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(todo.len() as u64 * u64::from(ctx.bench.frames))
    };
    progress.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames, {elapsed} elapsed, ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    for (k, &(position, index)) in todo.iter().enumerate() {
        progress.set_message(format!("scene {index} ({}/{})", k + 1, todo.len()));
        let scene = sample_dataset_scene(ctx.config, library, ctx.bench.split, index)?;
        let staged = StagedDir::new(&scene_dir(&options.out, index))?;
        let figure = (position == 0).then(|| staged.path().to_path_buf());
        let results = runner::run_scene(ctx, &scene, index, position, figure.as_deref(), &progress)?;
        for (j, result) in results.iter().enumerate() {
            json::write(&staged.path().join(result_file(j, &result.pair)), result)?;
            if let Some(f) = &result.fit_features {
                let path = staged.path().join(hybrid_fit::features_file(j, &result.pair));
                let rows = (f.len() / hybrid_fit::FEATURE_COLUMNS) as u64;
                crate::io::npy::write_f32(&path, &[rows, hybrid_fit::FEATURE_COLUMNS as u64], f)?;
            }
        }
        staged.commit()?;
        let last = |c: &[runner::CurvePoint]| c.last().map_or(0.0, |p| p.score.miou_all);
        let result = &results[0];
        let line = format!(
            "scene {index}: final mIoU view {:.3}, map {:.3}, hybrid {:.3}{}; map start {} ({:.0} s)",
            last(&result.view),
            last(&result.map_window),
            last(&result.hybrid),
            if results.len() > 1 {
                format!(" (pair {}; {} more pairs)", result.pair, results.len() - 1)
            } else {
                String::new()
            },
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
    Ok(())
}

/// results.json, report.md, the CSVs, the plots and the figure.
pub fn write_report(out: &Path, results: &Results, scenes: &[SceneResult]) -> Result<()> {
    json::write(&out.join("results.json"), results)?;
    csv::write_csvs(out, results)?;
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
