//! The scene's configuration sections: `[scene]` (map area, table, object
//! placement), `[lights]`, `[camera]`, `[render]` and `[trajectory]`.
//!
//! They live with the scene because scene.json embeds camera, render and
//! trajectory settings, so that a scene re-renders bit for bit from its file
//! alone. [`SceneSettings`] borrows what [`super::sample_scene`] reads.

use serde::{Deserialize, Serialize};

use super::imaging::{DepthSensor, FilmConfig, Integrator, StereoConfig, StructuredLightConfig, TofConfig};
use crate::fusion::FusionConfig;
use crate::settings::{Checker, ConfigError, is_default};

/// A family of procedural table textures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Background {
    /// Wood grain.
    Wood,
    /// Fractal noise between two colours.
    Noise,
    /// A checkerboard.
    Checker,
    /// One colour.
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
    /// `[lights.area]`: rectangular area lights (path integrator).
    #[serde(skip_serializing_if = "is_default")]
    pub area: AreaLightsConfig,
    /// `[lights.environment]`: the environment light (path integrator).
    #[serde(skip_serializing_if = "is_default")]
    pub environment: EnvironmentConfig,
}

impl Default for LightsConfig {
    fn default() -> Self {
        LightsConfig {
            count: [1, 2],
            elevation_deg: [35.0, 80.0],
            intensity: [0.45, 0.85],
            ambient: [0.15, 0.35],
            area: AreaLightsConfig::default(),
            environment: EnvironmentConfig::default(),
        }
    }
}

/// `[lights.area]`: horizontal rectangles above the table, emitting down.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AreaLightsConfig {
    /// Area lights per scene, [min, max] (0 = none, the default).
    pub count: [u32; 2],
    /// Edge lengths (metres).
    pub size_m: [f64; 2],
    /// Height above the table (metres).
    pub height_m: [f64; 2],
    /// Largest horizontal distance of a light's centre from the map centre (metres).
    pub offset_m: f64,
    /// Emitted radiance (luminance, linear units).
    pub radiance: [f64; 2],
    /// Colour temperature (kelvin; 6500 is white).
    pub temperature_k: [f64; 2],
}

impl Default for AreaLightsConfig {
    fn default() -> Self {
        AreaLightsConfig {
            count: [0, 0],
            size_m: [0.3, 0.8],
            height_m: [0.8, 1.6],
            offset_m: 0.8,
            radiance: [2.0, 6.0],
            temperature_k: [2700.0, 6500.0],
        }
    }
}

/// What lights a scene from far away.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EnvironmentKind {
    /// A uniform environment of the scene's ambient radiance.
    #[default]
    None,
    /// A procedural sky-and-room gradient.
    Gradient,
    /// An equirectangular HDR image (`image`, an RGB OpenEXR file).
    Image,
}

/// `[lights.environment]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvironmentConfig {
    /// none (the default), gradient or image.
    pub kind: EnvironmentKind,
    /// The equirectangular RGB OpenEXR file of `kind = "image"`.
    pub image: Option<String>,
    /// Radiance of the gradient's horizon, or the image's scale, [min, max].
    pub intensity: [f64; 2],
}

impl Default for EnvironmentConfig {
    fn default() -> Self {
        EnvironmentConfig {
            kind: EnvironmentKind::None,
            image: None,
            intensity: [0.15, 0.35],
        }
    }
}

impl LightsConfig {
    /// Whether scenes carry lights only the path integrator sees.
    pub fn needs_path_integrator(&self) -> bool {
        self.area.count[1] > 0 || self.environment.kind != EnvironmentKind::None
    }
}

/// `[camera]`: the pinhole camera and how view poses are sampled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Horizontal field of view (degrees).
    pub hfov_deg: f64,
    /// Vertical field of view (degrees).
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
    /// Fused crops: samples per pixel of the frames fused (1 by default;
    /// the bench renders its frames with `[bench] view_spp`, 4, so a map
    /// network trained on the bench's maps sets 4 here).
    #[serde(default = "one_spp", skip_serializing_if = "is_one_spp")]
    pub crop_fuse_spp: u32,
    /// Fused crops are cut only where at least this fraction of the crop's
    /// vertices is observed.
    pub crop_min_observed: f64,
    /// The integrator of view (and trajectory-frame) RGB: "direct" or "path".
    #[serde(skip_serializing_if = "is_default")]
    pub integrator: Integrator,
    /// The integrator of the height map's RGB.
    #[serde(skip_serializing_if = "is_default")]
    pub heightmap_integrator: Integrator,
    /// Path integrator: scattering events per path (1 = direct light only).
    #[serde(skip_serializing_if = "is_default_max_bounces")]
    pub max_bounces: u32,
    /// `[render.film]`: exposure, tone curve, RGB sensor noise, vignetting.
    #[serde(skip_serializing_if = "is_default")]
    pub film: FilmConfig,
    /// The depth a view measures: "ideal", a generic model
    /// ("structured_light", "tof", "stereo") or a device preset ("d405",
    /// "d435", "kinect_v1", "azure_kinect_nfov"; docs/rendering.md).
    #[serde(skip_serializing_if = "is_default")]
    pub depth_sensor: DepthSensor,
    /// `[render.structured_light]`: the structured-light sensor model.
    #[serde(skip_serializing_if = "is_default")]
    pub structured_light: StructuredLightConfig,
    /// `[render.tof]`: the time-of-flight sensor model.
    #[serde(skip_serializing_if = "is_default")]
    pub tof: TofConfig,
    /// `[render.stereo]`: the active-stereo sensor model.
    #[serde(skip_serializing_if = "is_default")]
    pub stereo: StereoConfig,
}

/// The default of `render.max_bounces`.
pub const DEFAULT_MAX_BOUNCES: u32 = 4;

fn is_default_max_bounces(v: &u32) -> bool {
    *v == DEFAULT_MAX_BOUNCES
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
            crop_fuse_spp: 1,
            crop_min_observed: 0.95,
            integrator: Integrator::Direct,
            heightmap_integrator: Integrator::Direct,
            max_bounces: DEFAULT_MAX_BOUNCES,
            film: FilmConfig::default(),
            depth_sensor: DepthSensor::Ideal,
            structured_light: StructuredLightConfig::default(),
            tof: TofConfig::default(),
            stereo: StereoConfig::default(),
        }
    }
}

fn one_spp() -> u32 {
    1
}

/// Fused crops at 1 spp, the default, are left out of scene.json, so
/// scenes written before the key keep their bytes.
fn is_one_spp(spp: &u32) -> bool {
    *spp == 1
}

impl RenderConfig {
    /// Whether any RGB (views or the height map) is path traced: then the
    /// scene carries finishes, and may carry area lights and an environment.
    pub fn path_traced(&self) -> bool {
        self.integrator == Integrator::Path || self.heightmap_integrator == Integrator::Path
    }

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

/// The sections that sampling a scene reads (the file-level
/// `config::Config` lends them with `Config::scene_settings`).
#[derive(Clone, Copy, Debug)]
pub struct SceneSettings<'a> {
    /// `[scene]`.
    pub layout: &'a SceneLayoutConfig,
    /// `[lights]`.
    pub lights: &'a LightsConfig,
    /// `[camera]`, embedded into the scene.
    pub camera: &'a CameraConfig,
    /// `[render]`, embedded into the scene.
    pub render: &'a RenderConfig,
    /// `[trajectory]`, embedded into the scene.
    pub trajectory: &'a TrajectoryConfig,
    /// `[fusion]`, embedded into the scene (fused crops).
    pub fusion: &'a FusionConfig,
}

impl SceneLayoutConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        let s = self;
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
        // A quick feasibility bound: the smallest footprints must fit.
        let smallest = 0.15 * 0.038; // remote control, m^2
        if f64::from(s.objects[1]) * smallest > 0.6 * s.map_size_m * s.map_size_m {
            return Err(c.fail(
                "scene.objects",
                format!(
                    "{} objects cannot fit without overlap in a {} m map",
                    s.objects[1], s.map_size_m
                ),
            ));
        }
        Ok(())
    }
}

impl LightsConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        let l = self;
        if l.count[0] > l.count[1] || l.count[1] == 0 || l.count[1] > 8 {
            return Err(c.fail(
                "lights.count",
                format!("must be [min, max] with 1 <= max <= 8, got {:?}", l.count),
            ));
        }
        c.range("lights.elevation_deg", l.elevation_deg, 1.0, 90.0)?;
        c.range("lights.intensity", l.intensity, 0.0, 10.0)?;
        c.range("lights.ambient", l.ambient, 0.0, 10.0)?;
        let a = &l.area;
        if a.count[0] > a.count[1] || a.count[1] > 8 {
            return Err(c.fail(
                "lights.area.count",
                format!("must be [min, max] with max <= 8, got {:?}", a.count),
            ));
        }
        c.range("lights.area.size_m", a.size_m, 1e-3, 100.0)?;
        c.range("lights.area.height_m", a.height_m, 0.05, 100.0)?;
        c.range("lights.area.offset_m", [a.offset_m; 2], 0.0, 100.0)?;
        c.range("lights.area.radiance", a.radiance, 0.0, 1e6)?;
        c.range("lights.area.temperature_k", a.temperature_k, 1000.0, 40000.0)?;
        let e = &l.environment;
        c.range("lights.environment.intensity", e.intensity, 0.0, 1e6)?;
        match (e.kind, &e.image) {
            (EnvironmentKind::Image, None) => {
                return Err(c.fail(
                    "lights.environment.image",
                    "kind = \"image\" needs an image (an RGB OpenEXR file)",
                ));
            }
            (EnvironmentKind::Image, Some(path)) if !std::path::Path::new(path).is_file() => {
                return Err(c.fail("lights.environment.image", format!("{path}: no such file")));
            }
            (EnvironmentKind::None | EnvironmentKind::Gradient, Some(_)) => {
                return Err(c.fail("lights.environment.image", "is used only with kind = \"image\""));
            }
            _ => {}
        }
        Ok(())
    }
}

impl CameraConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        let k = self;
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
        Ok(())
    }
}

impl RenderConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        let r = self;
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
        c.at_least("render.crop_fuse_spp", r.crop_fuse_spp.into(), 1)?;
        c.range("render.crop_min_observed", [r.crop_min_observed; 2], 0.0, 1.0)?;
        if !(1..=64).contains(&r.max_bounces) {
            return Err(c.fail(
                "render.max_bounces",
                format!("must be in 1..=64, got {}", r.max_bounces),
            ));
        }
        r.film.validate(c)?;
        if !r.film.is_identity() && !r.path_traced() {
            return Err(c.fail(
                "render.film",
                "the film develops path-traced images: set render.integrator = \"path\"",
            ));
        }
        r.structured_light.validate(c)?;
        r.tof.validate(c)?;
        r.stereo.validate(c)?;
        if r.depth_sensor.is_preset() {
            // A preset's parameters are the device's: a generic model's
            // table beside it would be silently ignored.
            for (table, changed) in [
                (
                    "render.structured_light",
                    r.structured_light != StructuredLightConfig::default(),
                ),
                ("render.tof", r.tof != TofConfig::default()),
                ("render.stereo", r.stereo != StereoConfig::default()),
            ] {
                if changed {
                    return Err(c.fail(
                        table,
                        format!(
                            "depth_sensor = \"{}\" is a device preset with fixed parameters; it cannot be mixed with [{table}] (use a generic model to set parameters)",
                            r.depth_sensor.name()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `[fusion] sensor_aware` takes sigma(z) from the depth sensor's
    /// published figures, which only the device presets have.
    pub(crate) fn validate_with_fusion(&self, fusion: &FusionConfig, c: &Checker) -> Result<(), ConfigError> {
        if fusion.sensor_aware && !self.depth_sensor.is_preset() {
            let presets: Vec<&str> = DepthSensor::PRESETS.iter().map(|s| s.name()).collect();
            return Err(c.fail(
                "fusion.sensor_aware",
                format!(
                    "weights depth by a device preset's published sigma(z), but render.depth_sensor = \"{}\" has none: set render.depth_sensor to one of {} (or sensor_aware = false)",
                    self.depth_sensor.name(),
                    presets.join(", ")
                ),
            ));
        }
        Ok(())
    }
}

impl TrajectoryConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        let t = self;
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
        Ok(())
    }
}
