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
pub mod imaging;
mod sampling;
mod trajectory;

use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::assets::{AssetError, AssetSource, Category, Finish, Material, Rgb, Split, SplitSelection};
use crate::fusion::FusionConfig;
use crate::geometry::Footprint;
use crate::settings::{Checker, ConfigError};
pub use config::{
    AreaLightsConfig, Background, CameraConfig, CropSource, DEFAULT_MAX_BOUNCES, EnvironmentConfig, EnvironmentKind,
    LightsConfig, RenderConfig, SceneLayoutConfig, SceneSettings, TrajectoryConfig,
};
pub use imaging::{DepthSensor, FilmConfig, Integrator, StereoConfig, StructuredLightConfig, TofConfig, ToneCurve};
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
    /// Its gloss under the path integrator (absent: Lambertian).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finish: Option<Finish>,
}

/// A rectangular area light facing down at the table (path integrator):
/// the rectangle `center + s * half_u + t * half_v`, s, t in [-1, 1],
/// emitting from the side of `half_u x half_v`, which points down.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AreaLight {
    /// Centre of the rectangle (world, metres).
    pub center: [f64; 3],
    /// Half of one edge (metres).
    pub half_u: [f64; 3],
    /// Half of the other edge, perpendicular to `half_u` (metres).
    pub half_v: [f64; 3],
    /// Emitted radiance (linear RGB; a Lambertian emitter).
    pub radiance: Rgb,
}

/// Light arriving from far away in every direction (path integrator).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Environment {
    /// A procedural sky-and-room gradient: `ground` below the horizon,
    /// `horizon` blending into `zenith` above it (linear RGB radiance).
    Gradient {
        /// Radiance straight up.
        zenith: Rgb,
        /// Radiance at the horizon.
        horizon: Rgb,
        /// Radiance below the horizon.
        ground: Rgb,
    },
    /// An equirectangular HDR image (RGB OpenEXR; +z up, the image's
    /// centre column looking along +x), scaled and turned about +z.
    Image {
        /// The EXR file.
        path: String,
        /// Radiance scale.
        scale: f32,
        /// Rotation about +z (radians).
        rotation_rad: f64,
    },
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
    /// The gloss of each of its materials under the path integrator, in
    /// the asset's material order (absent: Lambertian).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub finishes: Vec<Finish>,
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
    /// Rectangular area lights (path integrator).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub area_lights: Vec<AreaLight>,
    /// The environment (path integrator; absent: a uniform environment of
    /// the ambient radiance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<Environment>,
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
        if let Some(f) = &self.table.finish {
            f.check().map_err(|m| bad(format!("table.{m}")))?;
        }
        for (i, a) in self.area_lights.iter().enumerate() {
            let (u, v) = (glam::DVec3::from(a.half_u), glam::DVec3::from(a.half_v));
            let n = u.cross(v);
            if !(glam::DVec3::from(a.center).is_finite() && n.is_finite()) || n.length() <= 0.0 || n.z >= 0.0 {
                return Err(bad(format!(
                    "area_lights[{i}]: half_u x half_v must be a non-zero vector pointing down (z < 0)"
                )));
            }
            if u.dot(v).abs() > 1e-9 * u.length() * v.length() {
                return Err(bad(format!(
                    "area_lights[{i}]: half_u and half_v must be perpendicular"
                )));
            }
            if a.radiance.iter().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(bad(format!("area_lights[{i}].radiance must be non-negative")));
            }
        }
        match &self.environment {
            Some(Environment::Gradient {
                zenith,
                horizon,
                ground,
            }) => {
                for (name, c) in [("zenith", zenith), ("horizon", horizon), ("ground", ground)] {
                    if c.iter().any(|v| !v.is_finite() || *v < 0.0) {
                        return Err(bad(format!("environment.{name} must be non-negative")));
                    }
                }
            }
            Some(Environment::Image {
                scale, rotation_rad, ..
            }) if !(scale.is_finite() && *scale >= 0.0 && rotation_rad.is_finite()) => {
                return Err(bad("environment: scale must be >= 0 and rotation_rad finite".into()));
            }
            Some(Environment::Image { .. }) | None => {}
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
            for f in &o.finishes {
                f.check().map_err(|m| bad(format!("objects[{i}].{m}")))?;
            }
        }
        // The embedded settings pass the same checks as in a config file.
        self.camera.validate(&c)?;
        self.render.validate(&c)?;
        self.trajectory.validate(&c)?;
        self.fusion.validate(&c)?;
        self.render.validate_with_fusion(&self.fusion, &c)?;
        Ok(())
    }

    /// The object index (0-based) whose instance id in label images is `k`.
    pub fn instance_id(object_index: usize) -> u16 {
        object_index as u16 + 1
    }
}
