//! Manifests and per-scene checksums.
//!
//! Every scene folder ends with `SHA256SUMS` (`sha256sum -c` format, all
//! other files, sorted) and `stats.json` (label histograms). A scene is
//! complete when its SHA256SUMS verifies and lists exactly the files
//! present. Manifests (`manifest.json`, `manifest.shard-K-of-N.json`) are
//! assembled from these, so `viewmap index` can rebuild them at any time.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::checksum::sha256_file;
use crate::config::Config;
use crate::io::{IoError, json, write_atomic};

/// Version of the manifests.
pub const MANIFEST_VERSION: u32 = 1;
/// Each scene folder's checksum file (`sha256sum -c` format).
pub const CHECKSUMS_FILE: &str = "SHA256SUMS";
/// Each scene folder's label histograms.
pub const STATS_FILE: &str = "stats.json";

/// One file of a scene folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileEntry {
    /// Path relative to the scene folder, `/`-separated.
    pub path: String,
    /// Size in bytes.
    pub bytes: u64,
    /// SHA-256 (hex).
    pub sha256: String,
}

/// Label histograms of a scene: classes 0..3, then 255 (no label).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassPixels {
    /// Pixels of the views per class.
    pub views: [u64; 5],
    /// Vertices of the height map per class.
    pub heightmap: [u64; 5],
    /// Vertices of the crops per class.
    pub crops: [u64; 5],
}

impl ClassPixels {
    fn add(&mut self, o: &ClassPixels) {
        for i in 0..5 {
            self.views[i] += o.views[i];
            self.heightmap[i] += o.heightmap[i];
            self.crops[i] += o.crops[i];
        }
    }
}

/// stats.json of a scene folder.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneStats {
    /// Version of stats.json.
    pub format_version: u32,
    /// Objects in the scene.
    pub objects: u32,
    /// Views written.
    pub views: u32,
    /// Crops written.
    pub crops: u32,
    /// Label histograms.
    pub class_pixels: ClassPixels,
}

/// A scene in a manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneEntry {
    /// `split/NNNNNN`, the folder relative to the dataset root.
    pub name: String,
    /// Index in its split.
    pub index: u32,
    /// The scene's seed.
    pub seed: u64,
    /// Objects in the scene.
    pub objects: u32,
    /// Views.
    pub views: u32,
    /// Crops.
    pub crops: u32,
    /// Bytes of its files.
    pub bytes: u64,
    /// Label histograms.
    pub class_pixels: ClassPixels,
    /// Every file with its size and SHA-256.
    pub files: Vec<FileEntry>,
}

/// Totals of a split.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitCounts {
    /// Scenes.
    pub scenes: u32,
    /// Views.
    pub views: u64,
    /// Crops.
    pub crops: u64,
    /// Height maps.
    pub heightmaps: u64,
    /// Bytes.
    pub bytes: u64,
}

/// Class frequencies (fractions of labelled pixels, classes 0..3).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassFrequencies {
    /// Of the views' labelled pixels.
    pub views: [f64; 4],
    /// Of the height maps' vertices.
    pub heightmap: [f64; 4],
    /// Of the crops' labelled vertices.
    pub crops: [f64; 4],
}

/// One split of a manifest.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitManifest {
    /// Totals.
    pub counts: SplitCounts,
    /// Label histograms, summed.
    pub class_pixels: ClassPixels,
    /// Class frequencies (what training weights classes by).
    pub class_frequencies: ClassFrequencies,
    /// Every scene, by index.
    pub scenes: Vec<SceneEntry>,
}

/// Which part of a sharded run a manifest covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardInfo {
    /// This shard, K of N.
    pub index: u32,
    /// Shards, N.
    pub count: u32,
}

/// manifest.json / manifest.shard-K-of-N.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Version of the manifest.
    pub format_version: u32,
    /// The viewmap version that wrote it.
    pub tool_version: String,
    /// SHA-256 of the configuration.
    pub config_hash: String,
    /// The configuration.
    pub config: Config,
    /// "cpu", "gpu" or "mixed".
    pub backend: String,
    /// The shard covered (None: the whole dataset).
    pub shard: Option<ShardInfo>,
    /// Whether every scene of every split is present.
    pub complete: bool,
    /// Per split.
    pub splits: BTreeMap<String, SplitManifest>,
}

fn frequencies(h: &[u64; 5]) -> [f64; 4] {
    let total: u64 = h[..4].iter().sum();
    if total == 0 {
        return [0.0; 4];
    }
    [0, 1, 2, 3].map(|i| h[i] as f64 / total as f64)
}

impl SplitManifest {
    /// Totals, histograms and frequencies of `scenes` (sorted by index).
    pub fn from_scenes(mut scenes: Vec<SceneEntry>) -> SplitManifest {
        scenes.sort_by_key(|s| s.index);
        let mut m = SplitManifest::default();
        for s in &scenes {
            m.counts.scenes += 1;
            m.counts.views += u64::from(s.views);
            m.counts.crops += u64::from(s.crops);
            m.counts.heightmaps += 1;
            m.counts.bytes += s.bytes;
            m.class_pixels.add(&s.class_pixels);
        }
        m.class_frequencies = ClassFrequencies {
            views: frequencies(&m.class_pixels.views),
            heightmap: frequencies(&m.class_pixels.heightmap),
            crops: frequencies(&m.class_pixels.crops),
        };
        m.scenes = scenes;
        m
    }
}

/// All files under `dir` (relative, `/`-separated, sorted), except SHA256SUMS.
fn list_files(dir: &Path) -> Result<Vec<String>, IoError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).map_err(|e| IoError::new(&d, e))? {
            let p = e.map_err(|e| IoError::new(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).expect("under dir");
                let rel = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy())
                    .collect::<Vec<_>>()
                    .join("/");
                if rel != CHECKSUMS_FILE {
                    out.push(rel);
                }
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Hashes every file of a scene folder (in parallel) and writes SHA256SUMS.
pub fn write_checksums(dir: &Path) -> Result<Vec<FileEntry>, IoError> {
    let files = list_files(dir)?;
    let entries = files
        .par_iter()
        .map(|rel| {
            let p = dir.join(rel);
            let bytes = std::fs::metadata(&p).map_err(|e| IoError::new(&p, e))?.len();
            let sha256 = sha256_file(&p).map_err(|e| IoError::new(&p, e))?;
            Ok(FileEntry {
                path: rel.clone(),
                bytes,
                sha256,
            })
        })
        .collect::<Result<Vec<_>, IoError>>()?;
    let text: String = entries.iter().map(|e| format!("{}  {}\n", e.sha256, e.path)).collect();
    write_atomic(&dir.join(CHECKSUMS_FILE), text.as_bytes())?;
    Ok(entries)
}

/// Why a scene folder is not complete.
#[derive(Debug, Clone, PartialEq)]
pub enum Incomplete {
    /// The folder or its stats.json is missing.
    Missing,
    /// SHA256SUMS is missing.
    NoChecksums,
    /// A file is missing or fails its checksum (named).
    Mismatch(String),
}

impl std::fmt::Display for Incomplete {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Incomplete::Missing => write!(f, "missing"),
            Incomplete::NoChecksums => write!(f, "incomplete (no {CHECKSUMS_FILE})"),
            Incomplete::Mismatch(m) => write!(f, "corrupt: {m}"),
        }
    }
}

/// Verifies a scene folder against its SHA256SUMS: every listed file
/// present with its hash, and no other file.
pub fn verify_checksums(dir: &Path) -> Result<Vec<FileEntry>, Incomplete> {
    if !dir.is_dir() {
        return Err(Incomplete::Missing);
    }
    let text = std::fs::read_to_string(dir.join(CHECKSUMS_FILE)).map_err(|_| Incomplete::NoChecksums)?;
    let mut listed = Vec::new();
    for line in text.lines() {
        let (hash, path) = line
            .split_once("  ")
            .ok_or_else(|| Incomplete::Mismatch(format!("malformed {CHECKSUMS_FILE} line '{line}'")))?;
        listed.push((hash.to_string(), path.to_string()));
    }
    let present = list_files(dir).map_err(|e| Incomplete::Mismatch(e.to_string()))?;
    let names: Vec<&String> = listed.iter().map(|(_, p)| p).collect();
    if present.iter().collect::<Vec<_>>() != names {
        return Err(Incomplete::Mismatch(
            "the files present differ from those listed".into(),
        ));
    }
    listed
        .par_iter()
        .map(|(hash, rel)| {
            let p = dir.join(rel);
            let found = sha256_file(&p).map_err(|e| Incomplete::Mismatch(format!("{rel}: {e}")))?;
            if &found != hash {
                return Err(Incomplete::Mismatch(format!("{rel}: checksum differs")));
            }
            let bytes = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
            Ok(FileEntry {
                path: rel.clone(),
                bytes,
                sha256: found,
            })
        })
        .collect()
}

/// The manifest entry of a complete scene folder (`name` = `split/NNNNNN`).
pub fn scene_entry(root: &Path, name: &str, files: Vec<FileEntry>) -> Result<SceneEntry, IoError> {
    let dir = root.join(name);
    let stats: SceneStats = json::read(&dir.join(STATS_FILE))?;
    let scene: crate::scene::Scene = json::read(&dir.join("scene.json"))?;
    let index = name
        .rsplit('/')
        .next()
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| IoError::new(&dir, "scene folder name is not a number"))?;
    Ok(SceneEntry {
        name: name.to_string(),
        index,
        seed: scene.seed,
        objects: stats.objects,
        views: stats.views,
        crops: stats.crops,
        bytes: files.iter().map(|f| f.bytes).sum(),
        class_pixels: stats.class_pixels,
        files,
    })
}

/// Path of a shard manifest.
pub fn shard_manifest_path(root: &Path, shard: ShardInfo) -> PathBuf {
    root.join(format!("manifest.shard-{}-of-{}.json", shard.index, shard.count))
}
