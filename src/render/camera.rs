//! Camera models: the perspective pinhole camera of views and the
//! orthographic top-down camera of height maps, as ray generators.

use glam::{Mat3A, Vec3A};

use crate::geometry::{Grid, Intrinsics, Pose};

/// A pinhole camera. Ray directions have camera-frame z = 1, so the ray
/// parameter of a hit is its z-depth.
#[derive(Clone, Copy, Debug)]
pub struct PerspectiveCamera {
    /// Camera centre (world).
    pub origin: Vec3A,
    /// Camera-to-world rotation.
    pub rotation: Mat3A,
    /// Focal length x (pixels).
    pub fx: f32,
    /// Focal length y (pixels).
    pub fy: f32,
    /// Principal point x (pixels).
    pub cx: f32,
    /// Principal point y (pixels).
    pub cy: f32,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
}

impl PerspectiveCamera {
    /// The camera of intrinsics `k` at `pose`.
    pub fn new(k: &Intrinsics, pose: &Pose) -> PerspectiveCamera {
        PerspectiveCamera {
            origin: pose.translation.as_vec3a(),
            rotation: Mat3A::from(pose.rotation.as_mat3()),
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            width: k.width,
            height: k.height,
        }
    }

    /// World direction of the ray through pixel coordinates (u, v); integer
    /// coordinates are pixel centres.
    #[inline(always)]
    pub fn direction(&self, u: f32, v: f32) -> Vec3A {
        self.rotation * Vec3A::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }
}

/// A top-down orthographic camera over a height-map grid: rays start at
/// `z_top` above each vertex and travel straight down.
#[derive(Clone, Copy, Debug)]
pub struct OrthoCamera {
    /// The vertex grid rays start from.
    pub grid: Grid,
    /// Height rays start from (above every object).
    pub z_top: f32,
}

impl OrthoCamera {
    /// Every ray points straight down.
    pub const DIRECTION: Vec3A = Vec3A::new(0.0, 0.0, -1.0);

    /// Origin of the ray at fractional grid coordinates (row, col).
    #[inline(always)]
    pub fn origin(&self, row: f64, col: f64) -> Vec3A {
        Vec3A::new(
            (self.grid.x_min + col * self.grid.cell) as f32,
            (self.grid.y_max - row * self.grid.cell) as f32,
            self.z_top,
        )
    }
}
