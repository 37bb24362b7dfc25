//! Configuration: the TOML sections that determine assets, scenes, lights,
//! cameras and rendering, with documented defaults and validation.
//!
//! [`Config`] is what `--config FILE` reads; every section and key is
//! optional (defaults below, also written out in `scenes/example.toml`) and
//! unknown keys are errors. [`Config::validate`] checks ranges and names the
//! offending key in its error.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::assets::{Category, UpAxis};

/// A configuration problem, naming the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {reason}")]
    Read { file: String, reason: String },
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: {key}: {message}")]
    Invalid { file: String, key: String, message: String },
}

/// The whole configuration.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub assets: AssetsConfig,
    pub scene: SceneLayoutConfig,
    pub lights: LightsConfig,
    pub camera: CameraConfig,
    pub render: RenderConfig,
    pub trajectory: TrajectoryConfig,
    pub dataset: DatasetConfig,
    pub fusion: FusionConfig,
}

/// Where a category's instances come from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case", deny_unknown_fields)]
pub enum CategorySource {
    /// viewmap's procedural generator (the default).
    #[default]
    Procedural,
    /// A ShapeNetCore folder: `root/<synset>/<model_id>/models/model_normalized.obj`.
    Shapenet { root: PathBuf },
    /// A folder of .obj / .gltf / .glb files.
    Folder {
        path: PathBuf,
        #[serde(default = "default_up")]
        up: UpAxis,
    },
}

fn default_up() -> UpAxis {
    UpAxis::Z
}

/// `[assets]`: the instance library.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssetsConfig {
    /// Seed of the procedural library and of the instance split.
    pub library_seed: u64,
    /// Instances per category (the seed paper uses 66).
    pub instances_per_category: u32,
    /// Train / val / test fractions of each category's instances.
    pub split_fractions: [f64; 3],
    pub remote_control: CategorySource,
    pub keyboard: CategorySource,
    pub model_plane: CategorySource,
}

impl Default for AssetsConfig {
    fn default() -> Self {
        AssetsConfig {
            library_seed: 2019,
            instances_per_category: 66,
            split_fractions: [0.75, 0.10, 0.15],
            remote_control: CategorySource::Procedural,
            keyboard: CategorySource::Procedural,
            model_plane: CategorySource::Procedural,
        }
    }
}

impl AssetsConfig {
    pub fn source(&self, category: Category) -> &CategorySource {
        match category {
            Category::RemoteControl => &self.remote_control,
            Category::Keyboard => &self.keyboard,
            Category::ModelPlane => &self.model_plane,
        }
    }
}

/// A family of procedural table textures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Background {
    Wood,
    Noise,
    Checker,
    Plain,
}

/// `[scene]`: the map area, the table and object placement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneLayoutConfig {
    /// Side of the square mapped area (metres).
    pub map_size_m: f64,
    /// Centre of the mapped area on the table (metres).
    pub map_center_m: [f64; 2],
    /// Side of the square table top, centred on the map (metres).
    pub table_size_m: f64,
    /// Objects per scene, [min, max] inclusive.
    pub objects: [u32; 2],
    /// Minimum gap between object footprints (metres).
    pub placement_margin_m: f64,
    /// Table texture families to draw from.
    pub backgrounds: Vec<Background>,
}

impl Default for SceneLayoutConfig {
    fn default() -> Self {
        SceneLayoutConfig {
            map_size_m: 1.024,
            map_center_m: [0.0, 0.0],
            table_size_m: 4.0,
            objects: [4, 8],
            placement_margin_m: 0.01,
            backgrounds: vec![
                Background::Wood,
                Background::Noise,
                Background::Checker,
                Background::Plain,
            ],
        }
    }
}

/// `[lights]`: directional lights and ambient light.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LightsConfig {
    /// Number of directional lights, [min, max] inclusive.
    pub count: [u32; 2],
    /// Elevation of each light above the table plane (degrees).
    pub elevation_deg: [f64; 2],
    /// Irradiance of each light (1 = a white surface facing it is white).
    pub intensity: [f64; 2],
    /// Ambient term, [min, max].
    pub ambient: [f64; 2],
}

impl Default for LightsConfig {
    fn default() -> Self {
        LightsConfig {
            count: [1, 2],
            elevation_deg: [35.0, 80.0],
            intensity: [0.45, 0.85],
            ambient: [0.15, 0.35],
        }
    }
}

/// `[camera]`: the pinhole camera and how view poses are sampled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    pub hfov_deg: f64,
    pub vfov_deg: f64,
    /// Camera height above the table, [min, max] (metres).
    pub height_m: [f64; 2],
    /// Tilt of the optical axis from straight down, [min, max] (degrees).
    pub tilt_deg: [f64; 2],
    /// Frame rate used for TUM timestamps.
    pub fps: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width: 320,
            height: 240,
            hfov_deg: 60.0,
            vfov_deg: 45.0,
            height_m: [0.18, 0.40],
            tilt_deg: [0.0, 40.0],
            fps: 30.0,
        }
    }
}

/// `[render]`: sampling and height-map resolution.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// RGB samples per pixel of perspective views (labels and depth always
    /// come from the pixel-centre ray).
    pub view_spp: u32,
    /// RGB samples per height-map vertex.
    pub heightmap_spp: u32,
    /// Vertices per side of the (square) height map.
    pub heightmap_resolution: u32,
    /// Random views per scene (`viewmap render` and `viewmap generate`).
    pub views: u32,
    /// Height-map crops per scene; absent: as many as views.
    pub crops: Option<u32>,
    /// Crop size [width, height] in height-map cells.
    pub crop_size: [u32; 2],
    /// Where crops are cut from: the rendered height map, or (the seed's
    /// choice) a height map fused along the scene's evaluation trajectory
    /// with ground-truth poses.
    pub crop_source: CropSource,
    /// Fused crops: fuse until this fraction of the vertices is observed ...
    pub crop_fuse_coverage: f64,
    /// ... or at most this many trajectory frames.
    pub crop_fuse_frames: u32,
    /// Fused crops are cut only where at least this fraction of the crop's
    /// vertices is observed.
    pub crop_min_observed: f64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            view_spp: 4,
            heightmap_spp: 1,
            heightmap_resolution: 1025,
            views: 4,
            crops: None,
            crop_size: [320, 240],
            crop_source: CropSource::Fused,
            crop_fuse_coverage: 0.99,
            crop_fuse_frames: 600,
            crop_min_observed: 0.95,
        }
    }
}

impl RenderConfig {
    /// Number of crops per scene (defaults to the number of views).
    pub fn crop_count(&self) -> u32 {
        self.crops.unwrap_or(self.views)
    }
}

/// `[trajectory]`: the evaluation trajectory every scene carries: a camera
/// wandering smoothly over the table, through waypoints that visit the
/// cells of a grid over the map in a random, mostly-neighbouring order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectoryConfig {
    /// Frames of the trajectory (coverage is tracked over them).
    pub frames: u32,
    /// Frames between consecutive waypoints (speed).
    pub frames_per_waypoint: u32,
    /// Waypoint cells per side of the map.
    pub cells: u32,
    /// The waypoint grid extends this far beyond the map on every side, so
    /// the map's edges and corners are seen as often as its middle (metres).
    pub margin_m: f64,
    /// Camera height above the table at waypoints, [min, max] (metres).
    pub height_m: [f64; 2],
    /// Tilt from straight down at waypoints, [min, max] (degrees).
    pub tilt_deg: [f64; 2],
    /// Largest change of heading between waypoints (degrees).
    pub yaw_step_deg: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        TrajectoryConfig {
            frames: 1000,
            frames_per_waypoint: 20,
            cells: 4,
            margin_m: 0.05,
            height_m: [0.18, 0.40],
            tilt_deg: [0.0, 30.0],
            yaw_step_deg: 60.0,
        }
    }
}

/// Where map crops are cut from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CropSource {
    /// The rendered (ground-truth) height map.
    Rendered,
    /// A height map fused from the evaluation trajectory (labels: ground truth).
    Fused,
}

/// Scenes per split.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneCounts {
    pub train: u32,
    pub val: u32,
    pub test: u32,
}

impl Default for SceneCounts {
    fn default() -> Self {
        SceneCounts {
            train: 500,
            val: 120,
            test: 27,
        }
    }
}

/// `[dataset]`: what `viewmap generate` writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetConfig {
    /// Master seed: scene i of split s has seed derive(seed, s, i).
    pub seed: u64,
    pub scenes: SceneCounts,
    /// Colourised previews per scene (costs time and space).
    pub previews: bool,
    /// scene.ply per scene.
    pub mesh: bool,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            seed: 1,
            scenes: SceneCounts::default(),
            previews: false,
            mesh: false,
        }
    }
}

/// Parameters of the fusion (`[fusion]` in configs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Depth measurement standard deviation sigma(z) = base + per_m2 * z^2 (metres).
    pub sigma_base_m: f64,
    pub sigma_per_m2: f64,
    /// A measurement within max(gate_min_m, gate_sigmas * sigma) of a
    /// vertex's estimate refines it; others are an alternative hypothesis.
    pub gate_sigmas: f64,
    pub gate_min_m: f64,
    /// The higher of two hypotheses wins with this share of the other's support.
    pub higher_share: f64,
    /// Surfaces steeper than this from horizontal are side walls (degrees).
    pub max_slope_deg: f64,
    /// Standard deviation of the sensor's depth noise (metres): 0 for
    /// rendered depth. Wall detection is skipped where it makes pixel-scale
    /// normals unreliable; `viewmap fuse --depth-noise` sets it.
    pub depth_noise_m: f64,
    /// Valid depth range (metres).
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// Distance decay of the label likelihood (1/metres); the seed uses 1.0.
    pub alpha: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            sigma_base_m: 0.0005,
            sigma_per_m2: 0.0015,
            gate_sigmas: 3.0,
            gate_min_m: 0.003,
            higher_share: 0.05,
            max_slope_deg: 70.0,
            depth_noise_m: 0.0,
            min_depth_m: 0.02,
            max_depth_m: 10.0,
            alpha: 1.0,
        }
    }
}

impl FusionConfig {
    /// Measurement standard deviation at depth z (never below the sensor noise).
    pub fn sigma(&self, z: f64) -> f64 {
        (self.sigma_base_m + self.sigma_per_m2 * z * z).max(self.depth_noise_m)
    }
}

/// The embedded example configuration (all defaults, documented).
pub const EXAMPLE_TOML: &str = include_str!("../scenes/example.toml");

/// A validation helper that knows the file being checked.
pub(crate) struct Checker<'a> {
    pub file: &'a str,
}

impl Checker<'_> {
    pub fn fail(&self, key: &str, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_string(),
            key: key.to_string(),
            message: message.into(),
        }
    }

    pub fn range(&self, key: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<(), ConfigError> {
        if !(r[0].is_finite() && r[1].is_finite()) {
            return Err(self.fail(key, format!("values must be finite, got {r:?}")));
        }
        if r[0] > r[1] {
            return Err(self.fail(key, format!("minimum {} is larger than maximum {}", r[0], r[1])));
        }
        if r[0] < lo || r[1] > hi {
            return Err(self.fail(key, format!("values must lie within [{lo}, {hi}], got {r:?}")));
        }
        Ok(())
    }

    pub fn positive(&self, key: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.fail(key, format!("must be a positive number, got {v}")))
        }
    }

    pub fn at_least(&self, key: &str, v: u64, min: u64) -> Result<(), ConfigError> {
        if v >= min {
            Ok(())
        } else {
            Err(self.fail(key, format!("must be at least {min}, got {v}")))
        }
    }
}

impl Config {
    /// Parses and validates TOML; `file` names the source in errors.
    pub fn from_toml(text: &str, file: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        config.validate(file)?;
        Ok(config)
    }

    /// Reads, parses and validates a TOML file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        Config::from_toml(&text, &file)
    }

    /// Checks every range; errors name `file` and the key.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let c = Checker { file };
        let a = &self.assets;
        c.at_least("assets.instances_per_category", a.instances_per_category.into(), 1)?;
        if a.split_fractions.iter().any(|f| !f.is_finite() || *f < 0.0) || a.split_fractions.iter().sum::<f64>() <= 0.0
        {
            return Err(c.fail(
                "assets.split_fractions",
                format!(
                    "must be three non-negative numbers with a positive sum, got {:?}",
                    a.split_fractions
                ),
            ));
        }
        let s = &self.scene;
        c.positive("scene.map_size_m", s.map_size_m)?;
        if !(s.map_center_m[0].is_finite() && s.map_center_m[1].is_finite()) {
            return Err(c.fail("scene.map_center_m", "must be finite"));
        }
        c.positive("scene.table_size_m", s.table_size_m)?;
        if s.table_size_m < s.map_size_m {
            return Err(c.fail(
                "scene.table_size_m",
                format!(
                    "the table ({} m) must be at least as large as the map ({} m)",
                    s.table_size_m, s.map_size_m
                ),
            ));
        }
        if s.objects[0] > s.objects[1] {
            return Err(c.fail(
                "scene.objects",
                format!("minimum {} is larger than maximum {}", s.objects[0], s.objects[1]),
            ));
        }
        if s.objects[1] > 64 {
            return Err(c.fail(
                "scene.objects",
                format!("at most 64 objects per scene, got {}", s.objects[1]),
            ));
        }
        if !(s.placement_margin_m.is_finite() && s.placement_margin_m >= 0.0) {
            return Err(c.fail("scene.placement_margin_m", "must be >= 0"));
        }
        if s.backgrounds.is_empty() {
            return Err(c.fail("scene.backgrounds", "list at least one background family"));
        }
        let l = &self.lights;
        if l.count[0] > l.count[1] || l.count[1] == 0 || l.count[1] > 8 {
            return Err(c.fail(
                "lights.count",
                format!("must be [min, max] with 1 <= max <= 8, got {:?}", l.count),
            ));
        }
        c.range("lights.elevation_deg", l.elevation_deg, 1.0, 90.0)?;
        c.range("lights.intensity", l.intensity, 0.0, 10.0)?;
        c.range("lights.ambient", l.ambient, 0.0, 10.0)?;
        let k = &self.camera;
        c.at_least("camera.width", k.width.into(), 1)?;
        c.at_least("camera.height", k.height.into(), 1)?;
        if k.width > 8192 || k.height > 8192 {
            return Err(c.fail("camera", format!("image size {}x{} exceeds 8192", k.width, k.height)));
        }
        c.range("camera.hfov_deg", [k.hfov_deg; 2], 1.0, 170.0)?;
        c.range("camera.vfov_deg", [k.vfov_deg; 2], 1.0, 170.0)?;
        c.range("camera.height_m", k.height_m, 0.01, 100.0)?;
        c.range("camera.tilt_deg", k.tilt_deg, 0.0, 89.0)?;
        c.positive("camera.fps", k.fps)?;
        let r = &self.render;
        c.at_least("render.view_spp", r.view_spp.into(), 1)?;
        c.at_least("render.heightmap_spp", r.heightmap_spp.into(), 1)?;
        c.at_least("render.heightmap_resolution", r.heightmap_resolution.into(), 2)?;
        if r.view_spp > 1024 || r.heightmap_spp > 1024 {
            return Err(c.fail("render", "at most 1024 samples per pixel"));
        }
        if r.views > 100_000 {
            return Err(c.fail("render.views", "at most 100000 views"));
        }
        if r.heightmap_resolution > 16385 {
            return Err(c.fail("render.heightmap_resolution", "at most 16385 vertices per side"));
        }
        if r.crop_count() > 100_000 {
            return Err(c.fail("render.crops", "at most 100000 crops"));
        }
        let [cw, ch] = r.crop_size;
        if cw == 0 || ch == 0 || cw > r.heightmap_resolution || ch > r.heightmap_resolution {
            return Err(c.fail(
                "render.crop_size",
                format!(
                    "[{cw}, {ch}] must be positive and fit the {0}x{0} height map",
                    r.heightmap_resolution
                ),
            ));
        }
        c.range("render.crop_fuse_coverage", [r.crop_fuse_coverage; 2], 0.0, 1.0)?;
        c.at_least("render.crop_fuse_frames", r.crop_fuse_frames.into(), 1)?;
        c.range("render.crop_min_observed", [r.crop_min_observed; 2], 0.0, 1.0)?;
        let t = &self.trajectory;
        c.at_least("trajectory.frames", t.frames.into(), 1)?;
        c.at_least("trajectory.frames_per_waypoint", t.frames_per_waypoint.into(), 1)?;
        c.at_least("trajectory.cells", t.cells.into(), 1)?;
        if t.cells > 64 {
            return Err(c.fail("trajectory.cells", "at most 64 cells per side"));
        }
        if !(t.margin_m.is_finite() && t.margin_m >= 0.0) {
            return Err(c.fail("trajectory.margin_m", "must be >= 0"));
        }
        c.range("trajectory.height_m", t.height_m, 0.01, 100.0)?;
        c.range("trajectory.tilt_deg", t.tilt_deg, 0.0, 80.0)?;
        c.range("trajectory.yaw_step_deg", [t.yaw_step_deg; 2], 0.0, 180.0)?;
        let f = &self.fusion;
        c.positive("fusion.sigma_base_m", f.sigma_base_m)?;
        c.range("fusion.sigma_per_m2", [f.sigma_per_m2; 2], 0.0, 1.0)?;
        c.positive("fusion.gate_sigmas", f.gate_sigmas)?;
        c.range("fusion.gate_min_m", [f.gate_min_m; 2], 0.0, 1.0)?;
        c.range("fusion.higher_share", [f.higher_share; 2], 0.0, 1.0)?;
        c.range("fusion.max_slope_deg", [f.max_slope_deg; 2], 1.0, 90.0)?;
        c.range("fusion.depth_noise_m", [f.depth_noise_m; 2], 0.0, 1.0)?;
        c.range("fusion.depth_range", [f.min_depth_m, f.max_depth_m], 0.0, 1000.0)?;
        c.range("fusion.alpha", [f.alpha; 2], 0.0, 1e12)?;
        let d = &self.dataset.scenes;
        if d.train + d.val + d.test == 0 {
            return Err(c.fail(
                "dataset.scenes",
                "at least one scene is needed (train + val + test is 0)",
            ));
        }
        // A quick feasibility bound: the smallest footprints must fit.
        let smallest = 0.15 * 0.038; // remote control, m^2
        let layout = &self.scene;
        if f64::from(layout.objects[1]) * smallest > 0.6 * layout.map_size_m * layout.map_size_m {
            return Err(c.fail(
                "scene.objects",
                format!(
                    "{} objects cannot fit without overlap in a {} m map",
                    layout.objects[1], layout.map_size_m
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_file_documents_the_defaults() {
        let parsed = Config::from_toml(EXAMPLE_TOML, "scenes/example.toml").unwrap();
        assert_eq!(parsed, Config::default());
    }

    #[test]
    fn errors_name_the_key() {
        let e = Config::from_toml("[camera]\ntilt_deg = [0, 95]\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("camera.tilt_deg"), "{e}");
        let e = Config::from_toml("[camera]\nwidht = 3\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("widht"), "{e}");
        let e = Config::from_toml("[render]\nview_spp = \"four\"\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("view_spp"), "{e}");
        let e = Config::from_toml("[camera]\nwidth = 0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera.width"), "{e}");
        let e = Config::from_toml("[scene]\nmap_size_m = -1.0\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("scene.map_size_m"), "{e}");
    }
}
