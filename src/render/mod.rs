//! Rendering: scenes into perspective RGB-D views and orthographic height
//! maps with exact ground-truth labels.
//!
//! - [`World`]: the render-ready scene (triangles, materials, lights).
//! - [`bvh`]: the flattened obvhs BVH and our traversal (CPU and GPU layout).
//! - [`CpuTracer`]: the reference tracer (BVH + analytic table + rayon).
//! - [`gpu`]: the wgpu compute tracer (`shaders/trace.wgsl`), same outputs.
//! - [`Backend`] / [`Renderer`]: choosing CPU or GPU, one interface for both.
//! - [`camera`]: pinhole and top-down orthographic ray generation.
//! - [`shade`] and [`texture`]: Lambertian shading with shadow rays and the
//!   procedural textures.
//! - [`visibility`]: which height-map vertices a camera sees (coverage).
//! - [`Frame`] and [`HeightMapImage`]: what a render produces, in memory.
//!
//! Labels, instance ids, depth and height always come from the single
//! pixel-centre (vertex) ray, never blended; only RGB is supersampled.

pub mod backend;
pub mod bvh;
pub mod camera;
pub mod cpu;
pub mod gpu;
pub mod shade;
pub mod texture;
pub mod visibility;
pub mod world;

pub use backend::{Backend, Renderer, ResolvedBackend};
pub use cpu::CpuTracer;
pub use world::World;

use crate::classes::NO_LABEL;
use crate::geometry::{Grid, Intrinsics, Pose};

/// One rendered perspective view.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub intrinsics: Intrinsics,
    pub pose: Pose,
    /// sRGB, row-major.
    pub rgb: Vec<[u8; 3]>,
    /// z-depth in metres, NaN where the ray hit nothing.
    pub depth: Vec<f32>,
    /// Class ids, `NO_LABEL` where the ray hit nothing.
    pub labels: Vec<u8>,
    /// Instance ids (0 = no object).
    pub instances: Vec<u16>,
}

impl Frame {
    pub fn empty(intrinsics: Intrinsics, pose: Pose) -> Frame {
        let n = intrinsics.pixel_count();
        Frame {
            intrinsics,
            pose,
            rgb: vec![[0; 3]; n],
            depth: vec![f32::NAN; n],
            labels: vec![NO_LABEL; n],
            instances: vec![0; n],
        }
    }

    pub fn width(&self) -> u32 {
        self.intrinsics.width
    }

    pub fn height(&self) -> u32 {
        self.intrinsics.height
    }
}

/// A rendered height map: values at the vertices of its grid.
#[derive(Clone, Debug, PartialEq)]
pub struct HeightMapImage {
    pub grid: Grid,
    pub rgb: Vec<[u8; 3]>,
    /// Height above the table (metres), NaN where nothing was hit.
    pub height: Vec<f32>,
    pub labels: Vec<u8>,
    pub instances: Vec<u16>,
}

impl HeightMapImage {
    pub fn empty(grid: Grid) -> HeightMapImage {
        let n = grid.len();
        HeightMapImage {
            grid,
            rgb: vec![[0; 3]; n],
            height: vec![f32::NAN; n],
            labels: vec![NO_LABEL; n],
            instances: vec![0; n],
        }
    }
}

/// The 32-bit seed of a scene's per-pixel sample hash.
pub fn sample_seed(scene_seed: u64) -> u32 {
    (scene_seed ^ (scene_seed >> 32)) as u32
}
