//! Scenes: what is on the table and how it is lit, sampled from a seed, and
//! the camera poses from which it is viewed.
//!
//! - [`Scene`]: the table (size, texture), the mapped area, lights, and the
//!   objects (category, instance, asset source, position, yaw). It is
//!   exactly what `scene.json` holds, plus the camera and render settings
//!   needed to re-render it bit for bit.
//! - [`sample_scene`]: the seed paper's sampling — uniform object id,
//!   uniform (x, y) in the map area, uniform yaw — with rejection of
//!   footprints that overlap or leave the map.
//! - [`view_pose`]: random views (height, tilt from nadir, yaw, a look-at
//!   point in the map), one independent stream per view index.
//! - [`Trajectory`]: the evaluation trajectory, a smooth hand-held-like path
//!   over the whole map, prefix-stable.
//!
//! - [`SceneLayoutConfig`], [`LightsConfig`], [`CameraConfig`],
//!   [`RenderConfig`], [`TrajectoryConfig`]: the config sections a scene is
//!   sampled and re-rendered with.
//!
//! Nothing here knows how a scene is rendered.

mod config;
mod sampling;
mod trajectory;

use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::assets::{AssetError, AssetSource, Category, Material, Rgb, Split, SplitSelection};
use crate::fusion::FusionConfig;
use crate::geometry::Footprint;
use crate::settings::{Checker, ConfigError};
pub use config::{
    Background, CameraConfig, CropSource, LightsConfig, RenderConfig, SceneLayoutConfig, SceneSettings,
    TrajectoryConfig,
};
pub use sampling::{look_at_pose, sample_scene, view_pose, view_poses};
pub use trajectory::Trajectory;

/// Version of the scene.json schema.
pub const SCENE_FORMAT_VERSION: u32 = 1;

/// The mapped area: an axis-aligned square on the table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapArea {
    /// World x of the area's left edge (metres).
    pub x_min: f64,
    /// World y of its bottom edge (metres).
    pub y_min: f64,
    /// Side of the square (metres).
    pub size: f64,
}

impl MapArea {
    /// The corner with the smallest x and y.
    pub fn min(&self) -> DVec2 {
        DVec2::new(self.x_min, self.y_min)
    }
    /// The corner with the largest x and y.
    pub fn max(&self) -> DVec2 {
        DVec2::new(self.x_min + self.size, self.y_min + self.size)
    }
    /// World y of the top edge.
    pub fn y_max(&self) -> f64 {
        self.y_min + self.size
    }
    /// The centre.
    pub fn center(&self) -> DVec2 {
        DVec2::new(self.x_min + 0.5 * self.size, self.y_min + 0.5 * self.size)
    }
}

/// The table top: a square at z = 0 centred on the map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table {
    /// Side of the square table top (metres).
    pub size_m: f64,
    /// Its material.
    pub material: Material,
}

/// A directional light.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Light {
    /// Unit vector from the scene towards the light (z > 0).
    pub direction: [f64; 3],
    /// Linear RGB irradiance.
    pub irradiance: Rgb,
}

/// One object on the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneObject {
    /// The object's category.
    pub category: Category,
    /// Its class id (the category's).
    pub class_id: u8,
    /// Library id of the instance, e.g. `keyboard/017`.
    pub instance: String,
    /// The split the instance belongs to (None for hand-made objects).
    pub instance_split: Option<Split>,
    /// How to build the instance (stored so the scene rebuilds without the library).
    pub asset: AssetSource,
    /// Position of the object's frame origin (footprint centre, on the table).
    pub position: [f64; 3],
    /// Rotation about +z (radians).
    pub yaw_rad: f64,
    /// Half extents of the footprint in the object frame (x, y), metres.
    pub footprint_half_m: [f64; 2],
}

impl SceneObject {
    /// The object's footprint on the table.
    pub fn footprint(&self) -> Footprint {
        Footprint {
            center: DVec2::new(self.position[0], self.position[1]),
            half: DVec2::new(self.footprint_half_m[0], self.footprint_half_m[1]),
            yaw_rad: self.yaw_rad,
        }
    }
}

/// A complete scene description (the content of scene.json).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Version of scene.json.
    pub format_version: u32,
    /// The seed the scene was sampled from; view poses derive from it too.
    pub seed: u64,
    /// The instance pool the objects were drawn from.
    pub split: SplitSelection,
    /// The mapped area.
    pub map: MapArea,
    /// The table top.
    pub table: Table,
    /// Colour of rays that leave the table (linear RGB).
    pub background_color: Rgb,
    /// Ambient light (linear RGB).
    pub ambient: Rgb,
    /// Directional lights.
    pub lights: Vec<Light>,
    /// The objects on the table.
    pub objects: Vec<SceneObject>,
    /// Camera model and view-pose sampling ranges.
    pub camera: CameraConfig,
    /// Samples per pixel, height-map resolution, views and crops.
    pub render: RenderConfig,
    /// The evaluation trajectory (with the seed and map it is determined).
    pub trajectory: TrajectoryConfig,
    /// Fusion parameters (fused crops).
    pub fusion: FusionConfig,
}

/// Errors while sampling or checking a scene.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// An asset could not be built.
    #[error(transparent)]
    Asset(#[from] AssetError),
    /// A configuration value is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The objects could not be placed without overlap.
    #[error("{0}")]
    Placement(String),
    /// A scene file is malformed.
    #[error("{file}: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// What is wrong.
        message: String,
    },
}

impl Scene {
    /// Checks a scene read from a file; `file` names it in errors.
    pub fn validate(&self, file: &str) -> Result<(), SceneError> {
        let bad = |message: String| SceneError::Invalid {
            file: file.to_string(),
            message,
        };
        if self.format_version != SCENE_FORMAT_VERSION {
            return Err(bad(format!(
                "format_version {} is not supported (this viewmap reads {SCENE_FORMAT_VERSION})",
                self.format_version
            )));
        }
        let c = Checker { file };
        c.positive("map.size", self.map.size)?;
        if !(self.map.x_min.is_finite() && self.map.y_min.is_finite()) {
            return Err(bad("map.x_min / map.y_min must be finite".into()));
        }
        c.positive("table.size_m", self.table.size_m)?;
        self.table
            .material
            .check()
            .map_err(|m| bad(format!("table.material: {m}")))?;
        for (name, rgb) in [("background_color", &self.background_color), ("ambient", &self.ambient)] {
            if rgb.iter().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(bad(format!("{name}: {rgb:?} must be non-negative")));
            }
        }
        for (i, l) in self.lights.iter().enumerate() {
            let d = glam::DVec3::from(l.direction);
            if !d.is_finite() || (d.length() - 1.0).abs() > 1e-6 || d.z <= 0.0 {
                return Err(bad(format!(
                    "lights[{i}].direction must be a unit vector with z > 0, got {:?}",
                    l.direction
                )));
            }
            if l.irradiance.iter().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(bad(format!("lights[{i}].irradiance must be non-negative")));
            }
        }
        if self.objects.len() > 64 {
            return Err(bad(format!("{} objects; at most 64 are supported", self.objects.len())));
        }
        for (i, o) in self.objects.iter().enumerate() {
            if o.class_id != o.category.class_id() {
                return Err(bad(format!(
                    "objects[{i}].class_id is {} but category {} has class id {}",
                    o.class_id,
                    o.category.name(),
                    o.category.class_id()
                )));
            }
            if o.position.iter().any(|v| !v.is_finite()) || !o.yaw_rad.is_finite() {
                return Err(bad(format!("objects[{i}]: position and yaw_rad must be finite")));
            }
        }
        // The embedded settings pass the same checks as in a config file.
        self.camera.validate(&c)?;
        self.render.validate(&c)?;
        self.trajectory.validate(&c)?;
        self.fusion.validate(&c)?;
        Ok(())
    }

    /// The object index (0-based) whose instance id in label images is `k`.
    pub fn instance_id(object_index: usize) -> u16 {
        object_index as u16 + 1
    }
}
