//! The configuration file: the TOML that `--config FILE` reads, combining
//! every module's section with documented defaults and validation.
//!
//! Each section belongs to the module that reads it (`[assets]` to
//! [`crate::assets`], `[scene]`, `[lights]`, `[camera]`, `[render]` and
//! `[trajectory]` to [`crate::scene`], `[fusion]` to [`crate::fusion`]) and
//! is re-exported here; `[dataset]` (the seed and scene counts of a whole
//! dataset) is the file's own. Every section and key is optional (defaults
//! also written out in `scenes/example.toml`) and unknown keys are errors.
//! [`Config::validate`] checks ranges and names the offending key.

use std::path::Path;

use serde::{Deserialize, Serialize};

pub use crate::assets::{AssetsConfig, CategorySource};
pub use crate::fusion::FusionConfig;
pub use crate::scene::{
    Background, CameraConfig, CropSource, LightsConfig, RenderConfig, SceneLayoutConfig, SceneSettings,
    TrajectoryConfig,
};
use crate::settings::Checker;
pub use crate::settings::ConfigError;

/// The whole configuration. Field order is the serialisation order, which
/// `dataset::config_hash` and a dataset's config.toml depend on.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// `[assets]`: the instance library.
    pub assets: AssetsConfig,
    /// `[scene]`: map area, table and object placement.
    pub scene: SceneLayoutConfig,
    /// `[lights]`: directional and ambient light.
    pub lights: LightsConfig,
    /// `[camera]`: the pinhole camera and view-pose sampling.
    pub camera: CameraConfig,
    /// `[render]`: samples, height-map resolution, views and crops.
    pub render: RenderConfig,
    /// `[trajectory]`: the evaluation trajectory.
    pub trajectory: TrajectoryConfig,
    /// `[dataset]`: seed and scene counts of `viewmap generate`.
    pub dataset: DatasetConfig,
    /// `[fusion]`: the height-map and label fusion.
    pub fusion: FusionConfig,
}

/// Scenes per split.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneCounts {
    /// Training scenes.
    pub train: u32,
    /// Validation scenes.
    pub val: u32,
    /// Test scenes.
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
    /// Scenes per split.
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

/// The embedded example configuration (all defaults, documented).
pub const EXAMPLE_TOML: &str = include_str!("../scenes/example.toml");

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

    /// Checks every section; errors name `file` and the key.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let c = Checker { file };
        self.assets.validate(&c)?;
        self.scene.validate(&c)?;
        self.lights.validate(&c)?;
        self.camera.validate(&c)?;
        self.render.validate(&c)?;
        self.trajectory.validate(&c)?;
        self.fusion.validate(&c)?;
        self.render.validate_with_fusion(&self.fusion, &c)?;
        if self.lights.needs_path_integrator() && !self.render.path_traced() {
            return Err(c.fail(
                "lights",
                "area lights and environments light only path-traced images: set render.integrator \
                 (or render.heightmap_integrator) = \"path\"",
            ));
        }
        let d = &self.dataset.scenes;
        if d.train + d.val + d.test == 0 {
            return Err(c.fail(
                "dataset.scenes",
                "at least one scene is needed (train + val + test is 0)",
            ));
        }
        Ok(())
    }

    /// The sections that scene sampling reads.
    pub fn scene_settings(&self) -> SceneSettings<'_> {
        SceneSettings {
            layout: &self.scene,
            lights: &self.lights,
            camera: &self.camera,
            render: &self.render,
            trajectory: &self.trajectory,
            fusion: &self.fusion,
        }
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

    /// Every shipped scene configuration parses and passes its checks; the
    /// matched recipe's datasets fuse crops as the bench fuses its maps.
    #[test]
    fn shipped_configs_parse() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                Config::load(&path).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 5, "{n}");
        for (name, sensor) in [("dataset-matched.toml", "ideal"), ("dataset-d405.toml", "d405")] {
            let c = Config::load(&dir.join(name)).unwrap();
            let r = &c.render;
            assert_eq!(
                (r.crop_fuse_spp, r.crop_fuse_frames, r.crop_fuse_coverage),
                (4, 1000, 1.0)
            );
            assert_eq!(r.depth_sensor.name(), sensor);
        }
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
        // Sensor-aware fusion needs a device preset's published curve.
        let e = Config::from_toml("[fusion]\nsensor_aware = true\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("fusion.sensor_aware") && e.contains("\"ideal\"") && e.contains("d405"),
            "{e}"
        );
        let ok = Config::from_toml(
            "[render]\ndepth_sensor = \"d405\"\n[fusion]\nsensor_aware = true\n",
            "x.toml",
        );
        assert!(ok.unwrap().fusion.sensor_aware);
    }
}
