//! `viewmap train --config FILE`: the training configuration, its
//! validation and hash, and the loss's class weights.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::checksum::sha256_hex;
use crate::classes::NUM_CLASSES;
use crate::error::{Error, Result};
use crate::io::IoError;
use crate::segnet::file::{GLOBAL_CONTEXT_ON_MAPS, Task};
use crate::segnet::model::ArchConfig;
use crate::segnet::optim::AdamConfig;
use crate::segnet::record::HardExampleScore;

/// How to weight classes in the loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassWeighting {
    /// All classes 1.
    None,
    /// w_c = median(f) / f_c over the training split's class frequencies
    /// (Eigen & Fergus), clamped to [0.1, 10].
    MedianFrequency,
}

/// `viewmap train --config FILE` (all keys optional).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The architecture.
    pub arch: ArchConfig,
    /// The optimiser and its schedule.
    pub optimizer: AdamConfig,
    /// Samples per batch.
    pub batch: usize,
    /// Steps to train.
    pub steps: u64,
    /// Train on random windows of this [width, height] of the samples
    /// (cheaper steps, same scale); absent: whole samples.
    pub crop: Option<[usize; 2]>,
    /// Views only: half the samples zoomed in by a factor drawn from
    /// [1, `zoom_in`], depth divided by it (`segnet::data::zoom_in`);
    /// absent: no zoom. (Not serialised when absent, so configurations
    /// written before it keep their hash.)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zoom_in: Option<f32>,
    /// Depth-noise augmentation: every training sample's valid geometry
    /// pixels (depth of views, height of map crops) get zero-mean Gaussian
    /// noise, independently per pixel as the bench's depth-noise study
    /// draws it, with a standard deviation drawn per sample uniformly from
    /// [0, this] (metres); absent: none (not serialised, like `zoom_in`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_noise_m: Option<f32>,
    /// Hard-example sampling (needs `--init`): this share of the batch
    /// slots draws a training sample in proportion to its loss under the
    /// starting network (measured once, over the whole train split, before
    /// the first step), the rest the usual shuffled epochs; absent: none.
    /// (Not serialised when absent, like `zoom_in`.)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hard_examples: Option<f32>,
    /// What makes a sample hard (with `hard_examples`; absent: the loss).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hard_example_score: Option<HardExampleScore>,
    /// Seed of initialisation, batches, augmentation and dropout.
    pub seed: u64,
    /// How classes are weighted in the loss.
    pub class_weighting: ClassWeighting,
    /// Validate every this many steps, on this many validation samples.
    pub val_every: u64,
    /// Validation samples (spread evenly over the split).
    pub val_samples: usize,
    /// Write FILE.last and FILE.state every this many steps.
    pub checkpoint_every: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            arch: ArchConfig::default(),
            optimizer: AdamConfig::default(),
            batch: 8,
            steps: 20_000,
            crop: None,
            zoom_in: None,
            depth_noise_m: None,
            hard_examples: None,
            hard_example_score: None,
            seed: 1,
            class_weighting: ClassWeighting::MedianFrequency,
            val_every: 500,
            val_samples: 96,
            checkpoint_every: 100,
        }
    }
}

impl TrainConfig {
    /// Reads and validates a training configuration; errors name the file.
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| IoError::new(path, e))?;
        let c: TrainConfig = toml::from_str(&text).map_err(|e| crate::config::ConfigError::Parse {
            file: file.clone(),
            message: e.to_string(),
        })?;
        c.arch
            .validate()
            .map_err(|m| Error::Usage(format!("{file}: arch: {m}")))?;
        if c.batch == 0 || c.steps == 0 || c.val_every == 0 || c.checkpoint_every == 0 {
            return Err(Error::Usage(format!(
                "{file}: batch, steps, val_every and checkpoint_every must be positive"
            )));
        }
        let o = &c.optimizer;
        for (key, v, ok) in [
            ("optimizer.lr", o.lr, o.lr >= 0.0),
            (
                "optimizer.decay_rate",
                o.decay_rate,
                o.decay_rate > 0.0 && o.decay_rate <= 1.0,
            ),
            ("optimizer.decay_steps", o.decay_steps, o.decay_steps > 0.0),
            ("optimizer.beta1", o.beta1, (0.0..1.0).contains(&o.beta1)),
            ("optimizer.beta2", o.beta2, (0.0..1.0).contains(&o.beta2)),
            ("optimizer.eps", o.eps, o.eps > 0.0),
        ] {
            if !(v.is_finite() && ok) {
                return Err(Error::Usage(format!(
                    "{file}: {key} = {v} is out of range (lr >= 0, 0 < decay_rate <= 1, decay_steps > 0, \
                     0 <= beta < 1, eps > 0)"
                )));
            }
        }
        if let Some([w, h]) = c.crop {
            let s = c.arch.stride();
            if w == 0 || h == 0 || w % s != 0 || h % s != 0 {
                return Err(Error::Usage(format!(
                    "{file}: crop must be positive multiples of the stride {s}"
                )));
            }
        }
        if let Some(s) = c.depth_noise_m
            && !(s > 0.0 && s <= 0.05)
        {
            return Err(Error::Usage(format!(
                "{file}: depth_noise_m must be in (0, 0.05] metres, got {s}"
            )));
        }
        if let Some(z) = c.zoom_in
            && !(z > 1.0 && z <= 4.0)
        {
            return Err(Error::Usage(format!("{file}: zoom_in must be in (1, 4], got {z}")));
        }
        if let Some(h) = c.hard_examples
            && !(h > 0.0 && h <= 1.0)
        {
            return Err(Error::Usage(format!(
                "{file}: hard_examples must be in (0, 1], got {h}"
            )));
        }
        if c.hard_example_score.is_some() && c.hard_examples.is_none() {
            return Err(Error::Usage(format!(
                "{file}: hard_example_score needs hard_examples (the share of slots drawn by it)"
            )));
        }
        Ok(c)
    }

    /// Whether the configuration suits `task` (what [`TrainConfig::load`]
    /// cannot know): a map's scale is fixed (metres per cell), the point of
    /// the map-based method, so map crops refuse a zoom-in; and a map
    /// network must have a bounded receptive field (no global context).
    pub fn check_task(&self, task: Task) -> std::result::Result<(), String> {
        if task == Task::Map && self.zoom_in.is_some() {
            return Err("zoom_in is a view augmentation; map crops keep their scale (remove it)".into());
        }
        if task == Task::Map && self.arch.global_context {
            return Err(GLOBAL_CONTEXT_ON_MAPS.into());
        }
        Ok(())
    }

    /// Hash of everything but the step count (so a run can be extended).
    pub fn hash(&self) -> String {
        let mut c = self.clone();
        c.steps = 0;
        sha256_hex(serde_json::to_string(&c).expect("serialises").as_bytes())
    }
}

/// Class weights of the loss.
pub fn class_weights(weighting: ClassWeighting, freq: &[f64; 4]) -> Vec<f32> {
    match weighting {
        ClassWeighting::None => vec![1.0; NUM_CLASSES],
        ClassWeighting::MedianFrequency => {
            let mut present: Vec<f64> = freq.iter().copied().filter(|&f| f > 0.0).collect();
            present.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
            let median = if present.is_empty() {
                1.0
            } else if present.len() % 2 == 1 {
                present[present.len() / 2]
            } else {
                0.5 * (present[present.len() / 2 - 1] + present[present.len() / 2])
            };
            freq.iter()
                .map(|&f| {
                    if f > 0.0 {
                        (median / f).clamp(0.1, 10.0) as f32
                    } else {
                        1.0
                    }
                })
                .collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configurations_out_of_range_are_refused_with_the_file_named() {
        let dir = tempfile::tempdir().unwrap();
        let load = |text: &str| {
            let path = dir.path().join("train.toml");
            std::fs::write(&path, text).unwrap();
            TrainConfig::load(&path).map_err(|e| e.to_string())
        };
        let ok = load("hard_examples = 0.5\nzoom_in = 1.5\n").unwrap();
        assert_eq!((ok.hard_examples, ok.zoom_in), (Some(0.5), Some(1.5)));
        for (text, what) in [
            ("hard_examples = 0.0\n", "hard_examples must be in (0, 1]"),
            ("hard_examples = 1.5\n", "hard_examples must be in (0, 1]"),
            ("zoom_in = 1.0\n", "zoom_in must be in (1, 4]"),
            ("depth_noise_m = 0.0\n", "depth_noise_m must be in (0, 0.05]"),
            ("depth_noise_m = 0.2\n", "depth_noise_m must be in (0, 0.05]"),
            ("batch = 0\n", "must be positive"),
            ("crop = [250, 192]\n", "multiples of the stride"),
            ("hard_examples = \"yes\"\n", "hard_examples"),
            ("hard_example_score = \"errors\"\n", "needs hard_examples"),
            (
                "hard_examples = 0.5\nhard_example_score = \"pixels\"\n",
                "hard_example_score",
            ),
            ("hard_example = 0.5\n", "unknown field"),
            ("[optimizer]\nlr = nan\n", "optimizer.lr"),
            ("[optimizer]\ndecay_rate = 0.0\n", "optimizer.decay_rate"),
            ("[optimizer]\nbeta2 = 1.0\n", "optimizer.beta2"),
        ] {
            let err = load(text).unwrap_err();
            assert!(err.contains("train.toml") && err.contains(what), "{text}: {err}");
        }
        // Global context: for views, refused for maps.
        let context = load("[arch]\nwidths = [8, 16]\nconvs_per_stage = 1\nrgb_channels = 3\ngeometry_channels = 2\nclasses = 4\ndropout = 0.1\nglobal_context = true\n").unwrap();
        assert!(context.arch.global_context);
        assert_eq!(context.check_task(Task::View), Ok(()));
        assert!(
            context
                .check_task(Task::Map)
                .unwrap_err()
                .contains("global_context is for view networks")
        );
        // Unset, they leave the hash of configurations written before them.
        let mut with = TrainConfig::default();
        let json = serde_json::to_string(&with).unwrap();
        assert!(
            !json.contains("hard_examples") && !json.contains("global_context"),
            "{json}"
        );
        let before = with.hash();
        with.hard_examples = Some(0.5);
        assert_ne!(with.hash(), before);
        let mut with = TrainConfig::default();
        with.arch.global_context = true;
        assert_ne!(with.hash(), before);
    }
}
