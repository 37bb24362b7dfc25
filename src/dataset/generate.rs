//! `viewmap generate`: a whole dataset from a config — sharded, resumable,
//! verified.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::manifest::{
    CHECKSUMS_FILE, FileEntry, Incomplete, MANIFEST_VERSION, Manifest, SceneEntry, ShardInfo, SplitManifest,
    scene_entry, shard_manifest_path, verify_checksums,
};
use super::scene_render::{RenderOptions, render_scene_folder};
use super::shard::Shard;
use super::tum_export::export_tum_sequence;
use crate::assets::{AssetLibrary, Split};
use crate::checksum::sha256_hex;
use crate::config::Config;
use crate::error::{Error, Result};
use crate::io::{IoError, json, write_atomic};
use crate::random::derive_seed;
use crate::render::{Backend, ResolvedBackend};
use crate::scene::{Scene, sample_scene};

/// Options of a `generate` run.
#[derive(Clone, Debug)]
pub struct GenerateOptions {
    /// The splits to generate.
    pub splits: Vec<Split>,
    /// This process's shard of each split's scenes.
    pub shard: Shard,
    /// The renderer.
    pub backend: Backend,
    /// Accept a changed config or a different backend under an existing dataset.
    pub force: bool,
    /// No progress bar.
    pub quiet: bool,
    /// Also write each test scene's trajectory as a TUM RGB-D sequence.
    pub export_tum: bool,
    /// Also write COCO instance annotations per split (once the dataset is
    /// complete): `coco_{split}_views.json`, `coco_{split}_crops.json`.
    pub export_coco: bool,
    /// Frames per exported sequence (default: the trajectory's frames).
    pub sequence_frames: Option<u32>,
}

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct GenerateSummary {
    /// Scenes of this shard.
    pub scenes: usize,
    /// Scenes rendered by this run.
    pub rendered: usize,
    /// Scenes already complete and verified.
    pub skipped: usize,
    /// Views per scene, summed over the shard's scenes.
    pub views: u64,
    /// Crops, summed.
    pub crops: u64,
    /// Height maps (one per scene).
    pub heightmaps: u64,
    /// Bytes written and present.
    pub bytes: u64,
    /// Wall time (s).
    pub seconds: f64,
    /// TUM sequences exported.
    pub sequences: usize,
    /// COCO annotation files written (empty: not asked for, or the dataset
    /// is not complete yet).
    pub coco: Vec<PathBuf>,
    /// The shard's manifest, when the run is one shard of several.
    pub shard_manifest: Option<PathBuf>,
    /// The dataset manifest, once every split and shard is complete.
    pub manifest: Option<PathBuf>,
}

/// dataset.json: identity of a dataset folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetInfo {
    /// Version of dataset.json.
    pub format_version: u32,
    /// The viewmap version that wrote it.
    pub tool_version: String,
    /// SHA-256 of the configuration (JSON).
    pub config_hash: String,
    /// "cpu", "gpu" or "mixed".
    pub backend: String,
}

/// The file at a dataset's root that records its config and backend.
pub const DATASET_FILE: &str = "dataset.json";
/// The config as written at a dataset's root.
pub const CONFIG_FILE: &str = "config.toml";

/// SHA-256 of the canonical JSON form of a config (comments and key order
/// of the TOML do not matter).
pub fn config_hash(config: &Config) -> String {
    sha256_hex(serde_json::to_string(config).expect("config serialises").as_bytes())
}

/// Seed of scene `index` of `split`.
pub fn scene_seed(config: &Config, split: Split, index: u32) -> u64 {
    derive_seed(config.dataset.seed, split.name(), u64::from(index))
}

/// Folder of a scene relative to the dataset root.
pub fn scene_name(split: Split, index: u32) -> String {
    format!("{}/{index:06}", split.name())
}

/// Scenes of `split` in the config.
pub fn scene_count(config: &Config, split: Split) -> u32 {
    let s = &config.dataset.scenes;
    match split {
        Split::Train => s.train,
        Split::Val => s.val,
        Split::Test => s.test,
    }
}

/// Samples the scene descriptions (cheap; fails before anything is written).
pub fn sample_dataset_scene(config: &Config, library: &AssetLibrary, split: Split, index: u32) -> Result<Scene> {
    Ok(sample_scene(
        &config.scene_settings(),
        library,
        scene_seed(config, split, index),
        split.into(),
    )?)
}

/// Checks (or records) that `out` holds this config and backend.
fn claim_dataset_folder(config: &Config, out: &Path, backend: &ResolvedBackend, force: bool) -> Result<()> {
    std::fs::create_dir_all(out).map_err(|e| IoError::new(out, e))?;
    let hash = config_hash(config);
    let info_path = out.join(DATASET_FILE);
    let mut info = DatasetInfo {
        format_version: 1,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        config_hash: hash.clone(),
        backend: backend.name().to_string(),
    };
    if info_path.exists() {
        let existing: DatasetInfo = json::read(&info_path)?;
        if existing.config_hash != hash && !force {
            return Err(Error::Usage(format!(
                "{}: holds a dataset made with a different configuration (config hash {} != {}); \
                 use another --out, or --force to regenerate the scenes that differ",
                out.display(),
                &existing.config_hash[..12],
                &hash[..12]
            )));
        }
        if existing.backend != info.backend {
            if !force {
                return Err(Error::Usage(format!(
                    "{}: was rendered with the {} backend, this run uses {}; mixing backends needs --force",
                    out.display(),
                    existing.backend,
                    info.backend
                )));
            }
            info.backend = "mixed".into();
        }
        if existing == info {
            return Ok(());
        }
    }
    let toml_text =
        toml::to_string(config).map_err(|e| Error::Usage(format!("cannot write the config as TOML: {e}")))?;
    write_atomic(&out.join(CONFIG_FILE), toml_text.as_bytes())?;
    json::write(&info_path, &info)?;
    // Another shard may have raced us with another config: read back.
    let back: DatasetInfo = json::read(&info_path)?;
    if back.config_hash != hash {
        return Err(Error::Usage(format!(
            "{}: another run wrote a different configuration concurrently",
            out.display()
        )));
    }
    Ok(())
}

/// Removes staging folders a killed run left for this scene.
fn remove_stale_staging(split_dir: &Path, stem: &str) {
    let Ok(rd) = std::fs::read_dir(split_dir) else { return };
    let prefix = format!(".{stem}.partial-");
    for e in rd.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// True if the scene folder is complete, verified, and of this scene.
fn verified(dir: &Path, scene: &Scene) -> Option<Vec<FileEntry>> {
    let files = verify_checksums(dir).ok()?;
    let on_disk = std::fs::read(dir.join("scene.json")).ok()?;
    (on_disk == json::to_string(scene).into_bytes()).then_some(files)
}

fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Peak resident memory of this process so far (Linux), in MB.
pub fn peak_memory_mb() -> Option<f64> {
    peak_rss_mb()
}

/// Generates (or completes) the dataset described by `config` in `out`.
pub fn generate(config: &Config, out: &Path, options: &GenerateOptions) -> Result<GenerateSummary> {
    config.validate("config")?;
    let start = Instant::now();
    let library = AssetLibrary::from_config(&config.assets)?;
    // Every scene of this shard, described (and checked) before any output.
    let jobs: Vec<(Split, u32)> = options
        .splits
        .iter()
        .flat_map(|&split| (0..scene_count(config, split)).map(move |i| (split, i)))
        .filter(|(_, i)| options.shard.owns(*i))
        .collect();
    let scenes: Vec<Scene> = jobs
        .par_iter()
        .map(|&(split, i)| sample_dataset_scene(config, &library, split, i))
        .collect::<Result<_>>()?;
    let backend = options.backend.resolve()?;
    claim_dataset_folder(config, out, &backend, options.force)?;
    for split in &options.splits {
        let d = out.join(split.name());
        std::fs::create_dir_all(&d).map_err(|e| IoError::new(&d, e))?;
    }

    let bar = if options.quiet {
        ProgressBar::with_draw_target(Some(jobs.len() as u64), ProgressDrawTarget::hidden())
    } else {
        ProgressBar::new(jobs.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {bar:30} {pos}/{len} scenes  {msg}  [{elapsed_precise} < {eta_precise}]",
        )
        .expect("valid template"),
    );
    let frames_done = AtomicU64::new(0);
    let entries: Mutex<Vec<(Split, SceneEntry)>> = Mutex::new(Vec::new());
    let rendered = AtomicU64::new(0);
    jobs.par_iter()
        .zip(&scenes)
        .try_for_each(|(&(split, index), scene)| -> Result<()> {
            let name = scene_name(split, index);
            let dir = out.join(&name);
            let files = match verified(&dir, scene) {
                Some(files) => files,
                None => {
                    remove_stale_staging(&out.join(split.name()), &format!("{index:06}"));
                    let render_options = RenderOptions {
                        previews: config.dataset.previews,
                        mesh: config.dataset.mesh,
                        eval: split == Split::Test,
                        force: true,
                        // The split's annotation files are written at the root.
                        coco: false,
                    };
                    let report = render_scene_folder(scene, &dir, &render_options, &backend)?;
                    rendered.fetch_add(1, Ordering::Relaxed);
                    frames_done.fetch_add((report.views + report.crops + 1) as u64, Ordering::Relaxed);
                    report.files
                }
            };
            let entry = scene_entry(out, &name, files)?;
            entries.lock().expect("no poisoning").push((split, entry));
            bar.inc(1);
            let secs = start.elapsed().as_secs_f64().max(1e-9);
            bar.set_message(format!(
                "{:.1} frames/s",
                frames_done.load(Ordering::Relaxed) as f64 / secs
            ));
            Ok(())
        })?;
    bar.finish_and_clear();

    let entries = entries.into_inner().expect("no poisoning");
    let mut summary = GenerateSummary {
        scenes: jobs.len(),
        rendered: rendered.load(Ordering::Relaxed) as usize,
        ..Default::default()
    };
    summary.skipped = summary.scenes - summary.rendered;
    for (_, e) in &entries {
        summary.views += u64::from(e.views);
        summary.crops += u64::from(e.crops);
        summary.heightmaps += 1;
        summary.bytes += e.bytes;
    }
    let info: DatasetInfo = json::read(&out.join(DATASET_FILE))?;
    let manifest_of = |entries: Vec<(Split, SceneEntry)>, shard: Option<ShardInfo>, complete: bool| {
        let mut by_split: BTreeMap<String, Vec<SceneEntry>> = BTreeMap::new();
        for (split, e) in entries {
            by_split.entry(split.name().to_string()).or_default().push(e);
        }
        Manifest {
            format_version: MANIFEST_VERSION,
            tool_version: env!("CARGO_PKG_VERSION").to_string(),
            config_hash: info.config_hash.clone(),
            config: config.clone(),
            backend: info.backend.clone(),
            shard,
            complete,
            splits: by_split
                .into_iter()
                .map(|(k, v)| (k, SplitManifest::from_scenes(v)))
                .collect(),
        }
    };
    if options.shard != Shard::WHOLE || options.splits.len() < 3 {
        let shard = ShardInfo {
            index: options.shard.index,
            count: options.shard.count,
        };
        let path = shard_manifest_path(out, shard);
        json::write(&path, &manifest_of(entries.clone(), Some(shard), false))?;
        summary.shard_manifest = Some(path);
    }
    // Whoever finds the whole dataset complete writes manifest.json.
    if let Some(path) = build_manifest_if_complete(config, out, &manifest_of)? {
        summary.manifest = Some(path);
    }

    if options.export_tum && options.splits.contains(&Split::Test) {
        for (&(split, index), scene) in jobs.iter().zip(&scenes).filter(|((s, _), _)| *s == Split::Test) {
            let dir = out.join("sequences").join(format!("{}_{index:06}", split.name()));
            if verify_checksums(&dir).is_ok() {
                continue;
            }
            let frames = options.sequence_frames.unwrap_or(scene.trajectory.frames);
            export_tum_sequence(scene, frames, &dir, &backend)?;
            summary.sequences += 1;
        }
    }
    if options.export_coco {
        let manifest_path = out.join("manifest.json");
        if manifest_path.exists() {
            let manifest: Manifest = json::read(&manifest_path)?;
            if manifest.complete {
                for (split, entries) in &manifest.splits {
                    let names: Vec<String> = entries.scenes.iter().map(|s| s.name.clone()).collect();
                    summary.coco.extend(super::coco::export_split(out, split, &names)?);
                }
            }
        }
    }
    summary.seconds = start.elapsed().as_secs_f64();
    Ok(summary)
}

type ManifestBuilder<'a> = dyn Fn(Vec<(Split, SceneEntry)>, Option<ShardInfo>, bool) -> Manifest + 'a;

/// Writes manifest.json if every scene of every split is present (their
/// SHA256SUMS are read, not re-verified: `viewmap index --verify` does that).
fn build_manifest_if_complete(config: &Config, out: &Path, make: &ManifestBuilder) -> Result<Option<PathBuf>> {
    let mut all = Vec::new();
    for split in Split::ALL {
        for index in 0..scene_count(config, split) {
            let name = scene_name(split, index);
            let dir = out.join(&name);
            let Ok(text) = std::fs::read_to_string(dir.join(CHECKSUMS_FILE)) else {
                return Ok(None);
            };
            let files = parse_checksums(&dir, &text)?;
            all.push((split, scene_entry(out, &name, files)?));
        }
    }
    let path = out.join("manifest.json");
    json::write(&path, &make(all, None, true))?;
    Ok(Some(path))
}

fn parse_checksums(dir: &Path, text: &str) -> Result<Vec<FileEntry>> {
    text.lines()
        .map(|line| {
            let (hash, rel) = line
                .split_once("  ")
                .ok_or_else(|| IoError::new(&dir.join(CHECKSUMS_FILE), format!("malformed line '{line}'")))?;
            let p = dir.join(rel);
            let bytes = std::fs::metadata(&p).map_err(|e| IoError::new(&p, e))?.len();
            Ok(FileEntry {
                path: rel.to_string(),
                bytes,
                sha256: hash.to_string(),
            })
        })
        .collect()
}

/// Result of `viewmap index`.
#[derive(Clone, Debug, Default)]
pub struct IndexReport {
    /// Scenes indexed.
    pub scenes: usize,
    /// Scene folders the config calls for that are missing.
    pub missing: Vec<String>,
    /// Scene folders that are incomplete or fail their checksums, and why.
    pub corrupt: Vec<(String, String)>,
    /// The manifest written.
    pub manifest: PathBuf,
}

/// Rebuilds manifest.json from the scene folders (verifying every checksum
/// when `verify`).
pub fn index(out: &Path, verify: bool) -> Result<IndexReport> {
    let config = Config::load(&out.join(CONFIG_FILE))?;
    let info: DatasetInfo = json::read(&out.join(DATASET_FILE))?;
    if info.config_hash != config_hash(&config) {
        return Err(Error::Usage(format!(
            "{}: {CONFIG_FILE} does not match the config hash in {DATASET_FILE}",
            out.display()
        )));
    }
    let mut report = IndexReport::default();
    let names: Vec<(Split, String)> = Split::ALL
        .iter()
        .flat_map(|&s| (0..scene_count(&config, s)).map(move |i| (s, scene_name(s, i))))
        .collect();
    let results: Vec<(Split, String, std::result::Result<Vec<FileEntry>, Incomplete>)> = names
        .into_par_iter()
        .map(|(split, name)| {
            let dir = out.join(&name);
            let files = if verify {
                verify_checksums(&dir)
            } else {
                match std::fs::read_to_string(dir.join(CHECKSUMS_FILE)) {
                    Ok(text) => parse_checksums(&dir, &text).map_err(|e| Incomplete::Mismatch(e.to_string())),
                    Err(_) if dir.exists() => Err(Incomplete::NoChecksums),
                    Err(_) => Err(Incomplete::Missing),
                }
            };
            (split, name, files)
        })
        .collect();
    let mut by_split: BTreeMap<String, Vec<SceneEntry>> = BTreeMap::new();
    for (split, name, files) in results {
        match files {
            Ok(files) => {
                by_split
                    .entry(split.name().to_string())
                    .or_default()
                    .push(scene_entry(out, &name, files)?);
                report.scenes += 1;
            }
            Err(Incomplete::Missing) => report.missing.push(name),
            Err(e) => report.corrupt.push((name, e.to_string())),
        }
    }
    let manifest = Manifest {
        format_version: MANIFEST_VERSION,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        config_hash: info.config_hash,
        config,
        backend: info.backend,
        shard: None,
        complete: report.missing.is_empty() && report.corrupt.is_empty(),
        splits: by_split
            .into_iter()
            .map(|(k, v)| (k, SplitManifest::from_scenes(v)))
            .collect(),
    };
    report.manifest = out.join("manifest.json");
    json::write(&report.manifest, &manifest)?;
    Ok(report)
}
