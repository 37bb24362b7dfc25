//! viewmap: labelled RGB-D data from random table-top scenes, and the
//! machinery to compare view-based and map-based semantic labelling in a
//! height-map SLAM system (Landgraf et al., "Comparing View-Based and
//! Map-Based Semantic Labelling in Real-Time SLAM").
//!
//! Data flows one way; a module imports only modules above it here:
//!
//! | module | owns |
//! | --- | --- |
//! | [`random`], [`checksum`], [`classes`], [`config`] | seeded randomness, SHA-256, the class table, TOML configuration |
//! | [`metrics`] | confusion matrices, IoU / mIoU, height errors |
//! | [`geometry`] | meshes, shapes, poses, intrinsics, grids, footprints |
//! | [`assets`] | object categories, procedural instances, mesh loaders, the split |
//! | [`scene`] | scene and view sampling, scene.json |
//! | [`render`] | the world, cameras, the CPU BVH tracer, shading, textures |
//! | [`io`] | EXR, PNG, JSON, .npy, PLY, TUM, previews, the scene folder layout |
//! | [`fusion`] | height-map fusion of depth, Bayesian label fusion, noise models |
//! | [`dataset`] | scene folders, fused maps, whole datasets, shards, manifests |
//! | [`segnet`] | the FuseNet-style labelling networks: layers, training, inference |
//! | [`bench`] | the comparison: view-based vs map-based vs hybrid, statistics, report, plots |
//!
//! Conventions (frames, units, class ids, file formats) follow
//! `CONVENTIONS.md`, summarised in the README.

pub mod assets;
pub mod bench;
pub mod checksum;
pub mod classes;
pub mod config;
pub mod dataset;
pub mod error;
pub mod fusion;
pub mod geometry;
pub mod io;
pub mod metrics;
pub mod random;
pub mod render;
pub mod scene;
pub mod segnet;

pub use error::{Error, Result};
