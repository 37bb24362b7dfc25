//! The benchmark's protocol: the `[bench]` section of a bench config, its
//! two presets, and how a bench config file is read (the scene sections on
//! top of `scenes/dataset.toml`, whose test split the bundled networks were
//! tested on and never trained or calibrated on).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::assets::Split;
use crate::config::{Config, ConfigError};
use crate::dataset::scene_count;
use crate::scene::DepthSensor;
use crate::settings::is_default;

/// The dataset config whose test scenes the benchmark runs on by default.
pub const DATASET_TOML: &str = include_str!("../../scenes/dataset.toml");

/// Where the view-based method's per-pixel class probabilities come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewLabels {
    /// The view network's softmax (the method under test).
    Network,
    /// One-hot ground truth of the rendered frame: an upper bound that
    /// isolates fusion from the network.
    GroundTruth,
}

/// A named set of `[bench]` defaults.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// README's main command: every method on 2 scenes, about 3 minutes here.
    Quick,
    /// The seed's protocol: 27 scenes x 1000 frames, full alpha and noise grids.
    Paper,
}

/// `[bench]`: every number of the protocol. Keys not given keep the preset's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchConfig {
    /// The split whose scenes run: `test` (the final answer), or `val` to
    /// fit and choose on (an analysis fitted on the bench never reads test).
    #[serde(default = "test_split", skip_serializing_if = "is_test_split")]
    pub split: Split,
    /// Scene indices in `split`; empty: every scene of the split.
    pub scenes: Vec<u32>,
    /// Frames of each scene's evaluation trajectory.
    pub frames: u32,
    /// RGB samples per pixel of the frames (the view network's training data had 4).
    pub view_spp: u32,
    /// A view-network pass (and label fusion) on every k-th frame.
    pub keyframe_every: u32,
    /// Where the view-based method's labels come from (the network, or ground truth as an upper bound).
    pub view_labels: ViewLabels,
    /// View-based (and hybrid) map mIoU every this many frames (and at the last).
    pub view_eval_every: u32,
    /// Map-based labelling every this many frames once started (and at the last).
    pub map_eval_every: u32,
    /// Map-based labelling starts once fusion's observed fraction reaches this.
    pub start_coverage: f64,
    /// Also label with the exact tiled method (a second map-based row).
    pub map_tiled: bool,
    /// Core size (cells) of the tiled method's tiles.
    pub tile_core: u32,
    /// A hybrid map-network pass every this many frames (and at the last).
    pub hybrid_every: u32,
    /// Hybrid admission: posterior height standard deviation at most this (metres).
    pub hybrid_max_height_std_m: f64,
    /// Hybrid admission: the alternative height hypothesis has at most this
    /// share of the estimate's information.
    pub hybrid_max_alt_share: f64,
    /// Hybrid admission: every vertex within this many cells is observed.
    pub hybrid_context_cells: u32,
    /// Label-decay rates of the alpha study (1/metres).
    pub alphas: Vec<f64>,
    /// Positions in the scene list of the noise-study scenes.
    pub noise_scenes: Vec<u32>,
    /// Noise seeds per noise-study scene.
    pub noise_seeds: u32,
    /// Pose-noise levels: translation standard deviation per axis (metres); first 0.
    pub pose_noise_t_m: Vec<f64>,
    /// Rotation standard deviation per axis (degrees) per metre of translation sigma.
    pub pose_rotation_deg_per_m: f64,
    /// Depth-noise levels: per-pixel standard deviation (metres); first 0.
    pub depth_noise_m: Vec<f64>,
    /// Depth sensor models of the sensor study (`structured_light`, `tof`;
    /// see docs/rendering.md): on the noise scenes, per noise seed, each
    /// one's depth replaces the exact depth for the view network and the
    /// fusion, with exact poses. Empty: no sensor study.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub depth_sensors: Vec<DepthSensor>,
    /// The sensor study's opt-in row: each device preset of
    /// `depth_sensors` once more, fused with sigma(z) from the preset's
    /// published figures (`[fusion] sensor_aware`) instead of `[fusion]`'s
    /// fixed terms, on the same depth.
    #[serde(default, skip_serializing_if = "is_default")]
    pub sensor_aware_fusion: bool,
    /// Bootstrap resamples of every interval.
    pub bootstrap_resamples: u32,
    /// Seed of the noise streams and of the bootstrap.
    pub seed: u64,
    /// Frame counts of the qualitative figure (first scene).
    pub figure_frames: Vec<u32>,
}

fn test_split() -> Split {
    Split::Test
}

/// Test, the default, is left out of written configs (their bytes predate the key).
fn is_test_split(split: &Split) -> bool {
    *split == Split::Test
}

impl BenchConfig {
    /// The protocol of a preset.
    pub fn preset(preset: Preset) -> BenchConfig {
        match preset {
            Preset::Quick => BenchConfig {
                split: Split::Test,
                scenes: vec![0, 1],
                frames: 650,
                view_spp: 4,
                keyframe_every: 10,
                view_labels: ViewLabels::Network,
                view_eval_every: 20,
                map_eval_every: 40,
                start_coverage: 0.99,
                map_tiled: true,
                tile_core: 512,
                hybrid_every: 100,
                hybrid_max_height_std_m: 0.0003,
                hybrid_max_alt_share: 0.05,
                hybrid_context_cells: 8,
                alphas: vec![0.0, 100.0, 3000.0],
                noise_scenes: vec![0],
                noise_seeds: 1,
                pose_noise_t_m: vec![0.0, 0.005],
                pose_rotation_deg_per_m: 100.0,
                depth_noise_m: vec![0.0, 0.005],
                depth_sensors: Vec::new(),
                sensor_aware_fusion: false,
                bootstrap_resamples: 2000,
                seed: 0,
                figure_frames: vec![100, 300, 650],
            },
            Preset::Paper => BenchConfig {
                scenes: Vec::new(),
                frames: 1000,
                keyframe_every: 1,
                alphas: vec![0.0, 10.0, 100.0, 1e3, 3e3, 1e4],
                noise_scenes: vec![0, 9, 18],
                noise_seeds: 3,
                pose_noise_t_m: vec![0.0, 0.00125, 0.0025, 0.005, 0.01],
                depth_noise_m: vec![0.0, 0.00125, 0.0025, 0.005, 0.01],
                depth_sensors: vec![DepthSensor::StructuredLight, DepthSensor::Tof, DepthSensor::Stereo],
                figure_frames: vec![100, 300, 600, 1000],
                ..BenchConfig::preset(Preset::Quick)
            },
        }
    }

    /// Checks every value; errors name `file` and the key.
    pub fn validate(&self, file: &str, config: &Config) -> Result<(), ConfigError> {
        let fail = |key: &str, message: String| ConfigError::Invalid {
            file: file.to_string(),
            key: format!("bench.{key}"),
            message,
        };
        if self.split == Split::Train {
            return Err(fail(
                "split",
                "must be \"test\" or \"val\" (the networks were trained on \"train\")".into(),
            ));
        }
        let (split, available) = (self.split.name(), scene_count(config, self.split));
        for &s in &self.scenes {
            if s >= available {
                return Err(fail(
                    "scenes",
                    format!("scene {s} is not in the {split} split ({available} scenes)"),
                ));
            }
        }
        if self.scene_list(config).is_empty() {
            return Err(fail("scenes", format!("no {split} scene to run")));
        }
        for (key, v) in [
            ("frames", self.frames),
            ("view_spp", self.view_spp),
            ("keyframe_every", self.keyframe_every),
            ("view_eval_every", self.view_eval_every),
            ("map_eval_every", self.map_eval_every),
            ("tile_core", self.tile_core),
            ("hybrid_every", self.hybrid_every),
            ("noise_seeds", self.noise_seeds),
            ("bootstrap_resamples", self.bootstrap_resamples),
        ] {
            if v == 0 {
                return Err(fail(key, "must be at least 1".into()));
            }
        }
        if !(self.start_coverage > 0.0 && self.start_coverage <= 1.0) {
            return Err(fail(
                "start_coverage",
                format!("must lie in (0, 1], got {}", self.start_coverage),
            ));
        }
        for (key, v) in [
            ("hybrid_max_height_std_m", self.hybrid_max_height_std_m),
            ("hybrid_max_alt_share", self.hybrid_max_alt_share),
            ("pose_rotation_deg_per_m", self.pose_rotation_deg_per_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(fail(key, format!("must be a non-negative number, got {v}")));
            }
        }
        if self.alphas.iter().any(|a| !(a.is_finite() && *a >= 0.0)) {
            return Err(fail("alphas", format!("values must be >= 0, got {:?}", self.alphas)));
        }
        for (key, levels) in [
            ("pose_noise_t_m", &self.pose_noise_t_m),
            ("depth_noise_m", &self.depth_noise_m),
        ] {
            if levels.first() != Some(&0.0) {
                return Err(fail(key, format!("the first level must be 0, got {levels:?}")));
            }
            if levels.windows(2).any(|w| !(w[1].is_finite() && w[1] > w[0])) {
                return Err(fail(key, format!("levels must increase, got {levels:?}")));
            }
        }
        for (i, sensor) in self.depth_sensors.iter().enumerate() {
            // The bench's cameras are 0.18-0.40 m above the table: of the
            // device presets only the D405's range reaches down there.
            if sensor.is_preset() && *sensor != DepthSensor::D405 {
                return Err(fail(
                    "depth_sensors",
                    format!(
                        "\"{}\" does not measure at the bench's 0.18-0.40 m camera heights (its range starts further out); of the device presets only \"d405\" does",
                        sensor.name()
                    ),
                ));
            }
            if *sensor == DepthSensor::Ideal || self.depth_sensors[..i].contains(sensor) {
                return Err(fail(
                    "depth_sensors",
                    format!(
                        "models must be distinct and not \"ideal\" (the noise-free run), got {:?}",
                        self.depth_sensors
                    ),
                ));
            }
        }
        if self.sensor_aware_fusion && !self.depth_sensors.iter().any(|s| s.is_preset()) {
            return Err(fail(
                "sensor_aware_fusion",
                format!(
                    "fuses a device preset's depth with its published sigma(z), but depth_sensors = {:?} has no preset (add \"d405\")",
                    self.depth_sensors.iter().map(|s| s.name()).collect::<Vec<_>>()
                ),
            ));
        }
        let scenes = self.scene_list(config).len() as u32;
        for &p in &self.noise_scenes {
            if p >= scenes {
                return Err(fail(
                    "noise_scenes",
                    format!("position {p} is past the {scenes} scenes of bench.scenes"),
                ));
            }
        }
        Ok(())
    }

    /// The indices of the scenes to run (in `split`), in order.
    pub fn scene_list(&self, config: &Config) -> Vec<u32> {
        if self.scenes.is_empty() {
            (0..scene_count(config, self.split)).collect()
        } else {
            self.scenes.clone()
        }
    }

    /// Whether a noise grid is run at all (more than the zero cell).
    pub fn has_noise_grid(&self) -> bool {
        !self.noise_scenes.is_empty()
            && (self.pose_noise_t_m.len() > 1 || self.depth_noise_m.len() > 1 || !self.depth_sensors.is_empty())
    }

    /// Frame counts n (1-based) at which view-based maps are scored.
    pub fn is_view_eval(&self, n: u32) -> bool {
        n.is_multiple_of(self.view_eval_every) || n == self.frames
    }

    /// Whether the view network runs on frame `frame` (1-based).
    pub fn is_keyframe(&self, frame: u32) -> bool {
        frame.is_multiple_of(self.keyframe_every)
    }

    /// Whether the hybrid makes a map pass after `n` frames.
    pub fn is_hybrid_pass(&self, n: u32) -> bool {
        n.is_multiple_of(self.hybrid_every) || n == self.frames
    }

    /// Map-based labelling at n frames: on the common 40-frame grid once
    /// started (so scenes average at the same frame counts), and at the last
    /// frame always (a scene that never reaches the start coverage is
    /// labelled once, as its map is then).
    pub fn is_map_eval(&self, n: u32, started_at: Option<u32>) -> bool {
        n == self.frames || started_at.is_some_and(|s| n >= s && n.is_multiple_of(self.map_eval_every))
    }
}

/// A bench config: the scene sections and `[bench]`.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchSetup {
    /// The scenes, rendering and fusion configuration.
    pub config: Config,
    /// The protocol.
    pub bench: BenchConfig,
}

fn parse_table(text: &str, file: &str) -> Result<toml::Table, ConfigError> {
    toml::from_str::<toml::Table>(text).map_err(|e| ConfigError::Parse {
        file: file.to_string(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// Puts `top`'s keys over `base`'s, table by table.
fn overlay(base: &mut toml::Table, top: toml::Table) {
    for (key, value) in top {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => overlay(b, t),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

impl BenchSetup {
    /// The preset, with `file`'s `[bench]` keys over it and its other
    /// sections over `scenes/dataset.toml`.
    pub fn load(preset: Preset, file: Option<&Path>) -> Result<BenchSetup, ConfigError> {
        match file {
            None => BenchSetup::from_toml(preset, "", "built-in scenes/dataset.toml"),
            Some(p) => {
                let name = p.display().to_string();
                let text = std::fs::read_to_string(p).map_err(|e| ConfigError::Read {
                    file: name.clone(),
                    reason: e.to_string(),
                })?;
                BenchSetup::from_toml(preset, &text, &name)
            }
        }
    }

    /// As [`BenchSetup::load`], from text; `file` names it in errors.
    pub fn from_toml(preset: Preset, text: &str, file: &str) -> Result<BenchSetup, ConfigError> {
        let mut top = parse_table(text, file)?;
        let mut bench_table = toml::Table::try_from(BenchConfig::preset(preset)).expect("preset serialises");
        match top.remove("bench") {
            Some(toml::Value::Table(t)) => overlay(&mut bench_table, t),
            Some(_) => {
                return Err(ConfigError::Parse {
                    file: file.to_string(),
                    message: "`bench` must be a table ([bench])".into(),
                });
            }
            None => {}
        }
        let bench: BenchConfig = toml::Value::Table(bench_table)
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                file: file.to_string(),
                message: format!("[bench]: {}", e.to_string().trim_end()),
            })?;
        let mut scene_table = parse_table(DATASET_TOML, "scenes/dataset.toml")?;
        overlay(&mut scene_table, top);
        let merged = toml::to_string(&scene_table).expect("a TOML table serialises");
        let config = Config::from_toml(&merged, file)?;
        bench.validate(file, &config)?;
        Ok(BenchSetup { config, bench })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_paper_runs_the_seed_protocol() {
        for p in [Preset::Quick, Preset::Paper] {
            let s = BenchSetup::from_toml(p, "", "x").unwrap();
            assert_eq!(s.bench, BenchConfig::preset(p));
        }
        let paper = BenchSetup::from_toml(Preset::Paper, "", "x").unwrap();
        assert_eq!(paper.bench.scene_list(&paper.config).len(), 27);
        assert_eq!(paper.bench.frames, 1000);
        assert_eq!(paper.config.render.heightmap_resolution, 1025);
    }

    #[test]
    fn file_keys_override_preset_and_dataset() {
        let s = BenchSetup::from_toml(
            Preset::Quick,
            "[bench]\nframes = 60\n[render]\nheightmap_resolution = 257\ncrop_size = [128, 96]\n",
            "f.toml",
        )
        .unwrap();
        assert_eq!(s.bench.frames, 60);
        assert_eq!(s.bench.keyframe_every, 10);
        assert_eq!(s.config.render.heightmap_resolution, 257);
        assert_eq!(s.config.render.view_spp, 4, "dataset.toml's other keys stay");
    }

    /// `split = "val"` runs validation scenes (dataset.toml has 120), and
    /// a written config keeps today's bytes for the test split.
    #[test]
    fn the_validation_split_is_indexed_by_its_own_count() {
        let val = |scenes: &str| {
            BenchSetup::from_toml(Preset::Quick, &format!("[bench]\nsplit = \"val\"\n{scenes}"), "f.toml")
        };
        let s = val("scenes = []\nnoise_scenes = []\n").unwrap();
        assert_eq!((s.bench.split, s.bench.scene_list(&s.config).len()), (Split::Val, 120));
        assert!(val("scenes = [119]\n").is_ok(), "scene 119 of 120 val scenes");
        let e = val("scenes = [120]\n").unwrap_err().to_string();
        assert!(
            e.contains("bench.scenes") && e.contains("val split (120 scenes)"),
            "{e}"
        );
        let e = BenchSetup::from_toml(Preset::Quick, "[bench]\nsplit = \"train\"\n", "f.toml").unwrap_err();
        assert!(e.to_string().contains("bench.split"), "{e}");
        let quick = toml::to_string(&BenchConfig::preset(Preset::Quick)).unwrap();
        assert!(!quick.contains("split"), "{quick}");
        assert!(toml::to_string(&s.bench).unwrap().contains("split = \"val\""));
    }

    #[test]
    fn bad_configs_name_file_and_key() {
        let e = BenchSetup::from_toml(Preset::Quick, "[bench]\nframez = 3\n", "f.toml").unwrap_err();
        assert!(
            e.to_string().contains("f.toml") && e.to_string().contains("framez"),
            "{e}"
        );
        let e = BenchSetup::from_toml(Preset::Quick, "[bench]\nstart_coverage = 1.5\n", "f.toml").unwrap_err();
        assert!(e.to_string().contains("bench.start_coverage"), "{e}");
        let e = BenchSetup::from_toml(Preset::Quick, "[bench]\nscenes = [99]\n", "f.toml").unwrap_err();
        assert!(e.to_string().contains("bench.scenes"), "{e}");
        let e = BenchSetup::from_toml(Preset::Quick, "[rendr]\nx = 1\n", "f.toml").unwrap_err();
        assert!(e.to_string().contains("f.toml"), "{e}");
        let e = BenchSetup::from_toml(Preset::Quick, "[bench]\ndepth_noise_m = [0.01]\n", "f.toml").unwrap_err();
        assert!(e.to_string().contains("first level must be 0"), "{e}");
        // Of the device presets only the D405 measures at the bench's heights.
        let e =
            BenchSetup::from_toml(Preset::Quick, "[bench]\ndepth_sensors = [\"kinect_v1\"]\n", "f.toml").unwrap_err();
        assert!(
            e.to_string().contains("kinect_v1") && e.to_string().contains("d405"),
            "{e}"
        );
        let s = BenchSetup::from_toml(Preset::Quick, "[bench]\ndepth_sensors = [\"d405\"]\n", "f.toml").unwrap();
        assert_eq!(s.bench.depth_sensors, vec![DepthSensor::D405]);
        // The sensor-aware row needs a preset to take sigma(z) from.
        let e = BenchSetup::from_toml(
            Preset::Quick,
            "[bench]\ndepth_sensors = [\"tof\"]\nsensor_aware_fusion = true\n",
            "f.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("bench.sensor_aware_fusion"), "{e}");
        let text = "[bench]\ndepth_sensors = [\"tof\", \"d405\"]\nsensor_aware_fusion = true\n";
        assert!(
            BenchSetup::from_toml(Preset::Quick, text, "f.toml")
                .unwrap()
                .bench
                .sensor_aware_fusion
        );
    }

    #[test]
    fn schedules() {
        let b = BenchConfig {
            frames: 650,
            ..BenchConfig::preset(Preset::Quick)
        };
        assert!(b.is_view_eval(20) && b.is_view_eval(650) && !b.is_view_eval(21));
        assert!(!b.is_map_eval(600, None) && b.is_map_eval(650, None));
        assert!(!b.is_map_eval(520, Some(530)) && b.is_map_eval(560, Some(530)));
        assert!(b.is_hybrid_pass(100) && b.is_hybrid_pass(650) && !b.is_hybrid_pass(640));
    }
}
