//! Datasets: turning scenes into folders of files.
//!
//! [`render_scene_folder`] renders one scene — its height map and views —
//! into the scene folder layout of `io::scene_folder`, atomically (the
//! folder appears complete or not at all). `viewmap render` is exactly
//! this for one scene.

mod scene_render;

pub use scene_render::{RenderOptions, RenderReport, load_scene, render_scene_folder};
