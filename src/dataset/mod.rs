//! Datasets: scenes turned into folders of files.
//!
//! - [`render_scene_folder`]: one scene — height map, random views, map
//!   crops, optionally its evaluation coverage — into the scene-folder
//!   layout of [`scene_folder`], atomically, ending with `stats.json` and
//!   `SHA256SUMS`. `viewmap render` is exactly this.
//! - [`generate`]: a whole dataset from a config: train/val/test splits,
//!   scene i of split s seeded by (master seed, s, i) only, so shards
//!   (`Shard`) and reruns produce the same files; complete scenes are
//!   verified and skipped, so a killed run resumes.
//! - [`manifest`]: per-scene checksums and the dataset manifests;
//!   [`index`] rebuilds manifest.json from the scene folders.
//! - [`fused`]: fused height maps of scenes (`viewmap fuse`).
//! - [`scene_folder`]: the files of a scene folder (cameras.json,
//!   heightmap/, views/, scene.ply, overview.png) and their readers.
//! - [`crops`]: map crops; [`tum_export`]: TUM RGB-D sequences.

pub mod coco;
pub mod crops;
pub mod fused;
mod generate;
pub mod manifest;
pub mod scene_folder;
mod scene_render;
mod shard;
pub mod tum_export;

pub use generate::{
    CONFIG_FILE, DATASET_FILE, DatasetInfo, GenerateOptions, GenerateSummary, IndexReport, config_hash, generate,
    index, peak_memory_mb, sample_dataset_scene, scene_count, scene_name, scene_seed,
};
pub use scene_render::{
    CoverageFile, RenderOptions, RenderReport, load_scene, render_scene_folder, trajectory_coverage,
};
pub use shard::Shard;
