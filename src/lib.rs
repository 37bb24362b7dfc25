//! viewmap: labelled RGB-D data from random table-top scenes, and the
//! machinery to compare view-based and map-based semantic labelling in a
//! height-map SLAM system (Landgraf et al., "Comparing View-Based and
//! Map-Based Semantic Labelling in Real-Time SLAM").
//!
//! Data flows one way; a module imports only modules above it here (the
//! test `tests/layering.rs` reads every `crate::` path and enforces it):
//!
//! | module | owns |
//! | --- | --- |
//! | [`random`], [`checksum`], [`mathf`] | seeded randomness, SHA-256, e^x and ln x the same on every machine |
//! | [`classes`] | the class table and the object categories behind it |
//! | [`settings`] | configuration errors that name file and key; range checks |
//! | [`colour`] | sRGB and linear colour |
//! | [`metrics`] | confusion matrices, IoU / mIoU, height errors |
//! | [`geometry`] | meshes, shapes, poses, intrinsics, grids, footprints |
//! | [`io`] | formats: EXR, PNG, JSON, .npy, PLY, TUM, previews, atomic writes |
//! | [`frame`] | what a camera or a height map yields in memory |
//! | [`fusion`] | height-map fusion of depth, Bayesian label fusion, noise models, `[fusion]` |
//! | [`assets`] | procedural instances, mesh loaders, the split, `[assets]` |
//! | [`scene`] | scene and view sampling, scene.json, `[scene]` `[lights]` `[camera]` `[render]` `[trajectory]` |
//! | [`config`] | the configuration file: every section, plus `[dataset]` |
//! | [`render`] | the world, cameras, the CPU and GPU tracers, shading, textures, the path integrator, depth sensors |
//! | [`error`] | the library's top-level error |
//! | [`dataset`] | scene folders and their layout, fused maps, whole datasets, shards, manifests |
//! | [`segnet`] | the FuseNet-style labelling networks: layers, training, inference |
//! | [`bench`](mod@bench) | the comparison: view-based vs map-based vs hybrid, statistics, report, plots |
//!
//! The fusion sits above the synthetic side on purpose: it knows frames,
//! poses and grids and nothing of how they were made, so a real sensor's
//! frames go through it unchanged. Conventions (frames, units, class ids,
//! file formats) are the data contract in `docs/conventions.md`.

#![warn(missing_docs)]

pub mod assets;
pub mod bench;
pub mod checksum;
pub mod classes;
pub mod colour;
pub mod config;
pub mod dataset;
pub mod error;
pub mod frame;
pub mod fusion;
pub mod geometry;
pub mod io;
pub mod mathf;
pub mod metrics;
pub mod random;
pub mod render;
pub mod scene;
pub mod segnet;
pub mod settings;

pub use error::{Error, Result};
