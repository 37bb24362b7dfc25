//! Geometry: triangle meshes, mesh-building primitives, rigid transforms,
//! camera intrinsics and poses, and 2-D footprints for placement.
//!
//! - [`Mesh`]: an indexed triangle mesh with per-vertex normals and a
//!   material slot per triangle; assets are built from and into it.
//! - [`shapes`]: boxes and lofts (rings of points joined into a surface),
//!   from which every procedural asset is made.
//! - [`Intrinsics`] and [`Pose`]: the pinhole model and `T_world_camera`
//!   of docs/conventions.md (OpenCV camera frame, z-up world).
//! - [`Grid`]: the regular vertex grid of height maps (rows, cols, cell).
//! - [`Footprint`]: an oriented rectangle on the table, used to reject
//!   interpenetrating object placements.
//!
//! Nothing here knows about files or rendering.

mod footprint;
mod grid;
mod mesh;
mod pose;
pub mod shapes;

pub use footprint::Footprint;
pub use grid::Grid;
pub use mesh::{Aabb3, Mesh};
pub use pose::{Intrinsics, Pose, PoseError};
