//! The records a model file carries, in one place: what the network labels
//! ([`Task`]) and how its inputs are normalised ([`InputSpec`]), how it was
//! trained ([`TrainingRecord`], [`InitRecord`], [`HardExampleScore`]),
//! calibrated ([`CalibrationRecord`]) and scored ([`Metrics`]), and which
//! data splits it has touched ([`SplitRecord`]). They are the
//! schema of a persisted file ([`super::file`]), so the commands that fill
//! them (train, calibrate, evaluate) import them from here and cannot change
//! the format by accident.

use serde::{Deserialize, Serialize};

use crate::assets::Split;
use crate::scene::DepthSensor;

/// What a network labels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// RGB-D camera views (geometry input: z-depth).
    View,
    /// Height-map crops and maps (geometry input: height above the table).
    Map,
}

/// How inputs are normalised: rgb' = (rgb/255 - 0.5) / 0.25;
/// g' = (g - geometry_offset_m) / geometry_scale_m where valid, else 0,
/// with a second channel that is 1 where valid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// "z_depth_m" (views) or "height_m" (maps).
    pub geometry: String,
    /// Subtracted from the geometry input (metres).
    pub geometry_offset_m: f32,
    /// The geometry input is divided by this (metres).
    pub geometry_scale_m: f32,
    /// Subtracted from RGB in [0, 1].
    pub rgb_mean: f32,
    /// RGB is divided by this.
    pub rgb_std: f32,
}

impl InputSpec {
    /// The normalisation of a task: depth around a typical camera height,
    /// heights from the table, both scaled so values span a few units.
    pub fn for_task(task: Task) -> InputSpec {
        match task {
            Task::View => InputSpec {
                geometry: "z_depth_m".into(),
                geometry_offset_m: 0.30,
                geometry_scale_m: 0.10,
                rgb_mean: 0.5,
                rgb_std: 0.25,
            },
            Task::Map => InputSpec {
                geometry: "height_m".into(),
                geometry_offset_m: 0.0,
                geometry_scale_m: 0.02,
                rgb_mean: 0.5,
                rgb_std: 0.25,
            },
        }
    }
}

/// How the model was trained.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingRecord {
    /// SHA-256 of the training configuration (steps left out).
    pub config_hash: String,
    /// The dataset's configuration hash.
    pub dataset_config_hash: String,
    /// Steps trained.
    pub steps: u64,
    /// Samples per batch.
    pub batch: usize,
    /// The training windows [width, height] (None: whole samples).
    pub crop: Option<[usize; 2]>,
    /// Views: the largest zoom-in factor of the augmentation (absent: none,
    /// and in files written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zoom_in: Option<f32>,
    /// The depth-noise augmentation's largest standard deviation (metres;
    /// absent: none, and in files written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_noise_m: Option<f32>,
    /// The share of batch slots drawn by hard-example sampling (absent:
    /// none, and in files written before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hard_examples: Option<f32>,
    /// What made a sample hard (with `hard_examples`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hard_example_score: Option<HardExampleScore>,
    /// Learning rate at step 0.
    pub lr: f64,
    /// Its decay factor ...
    pub decay_rate: f64,
    /// ... every this many steps.
    pub decay_steps: f64,
    /// The loss's class weights.
    pub class_weights: Vec<f32>,
    /// The run's seed.
    pub seed: u64,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// The machine it ran on.
    pub hardware: String,
    /// How many training scenes and samples the run drew from (a dataset
    /// config hash names the whole dataset; a run may see a subset of its
    /// shards). Absent in files written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_scenes: Option<usize>,
    /// Training samples the run drew from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_samples: Option<usize>,
    /// The model this one was fine-tuned from (`viewmap train --init`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<InitRecord>,
    /// The depth sensor that measured the training views' depth (the
    /// dataset's `[render] depth_sensor`; `ideal`: exact depth). Absent in
    /// files written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_sensor: Option<DepthSensor>,
}

/// Provenance of a fine-tuning run's starting weights.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitRecord {
    /// File name of the starting model, as given.
    pub file: String,
    /// SHA-256 of that file's bytes.
    pub sha256: String,
    /// Its training configuration hash, steps and test mIoU.
    pub config_hash: String,
    /// Its steps.
    pub steps: u64,
    /// Its test mIoU.
    pub test_miou: Option<f64>,
    /// Widths of the starting model when the run grew it by appending
    /// stages (`Network::grow`); absent when the architectures are equal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grown_from: Option<Vec<usize>>,
    /// Widths of the starting model when the run widened its stages
    /// (`Network::widen`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub widened_from: Option<Vec<usize>>,
    /// Whether the run added a global-context module to the start
    /// (`Network::add_global_context`); absent when not.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub context_added: bool,
    /// Decoder steps of the start whose reduce module was dead and was
    /// revived (`Network::revive_pass_through`); absent when none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub revived_steps: Vec<usize>,
}

/// Why a map model may not have a global-context module.
pub const GLOBAL_CONTEXT_ON_MAPS: &str = "global_context is for view networks: a map is labelled in tiles or \
     windows, which needs a bounded receptive field (set global_context = false)";

/// Accuracy of the model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Metrics {
    /// Best validation mIoU.
    pub val_miou: Option<f64>,
    /// Per-class validation IoU of that model.
    pub val_iou: Vec<Option<f64>>,
    /// The step it was reached at.
    pub val_step: Option<u64>,
    /// Test mIoU of the best model.
    pub test_miou: Option<f64>,
    /// Its per-class test IoU.
    pub test_iou: Vec<Option<f64>>,
}

/// How a model's class offsets were fitted (`viewmap calibrate`), kept in
/// its file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRecord {
    /// Added to the classifier's bias, per class (the total, if the model
    /// was calibrated more than once).
    pub offsets: Vec<f32>,
    /// The split fitted on, its samples and pixels, and its dataset.
    pub split: String,
    /// Samples fitted on.
    pub samples: usize,
    /// Labelled pixels fitted on.
    pub pixels: usize,
    /// The dataset's configuration hash.
    pub dataset_config_hash: String,
    /// SHA-256 of the uncalibrated model file.
    pub uncalibrated_sha256: String,
    /// The fit split's mIoU and per-class IoU without and with the offsets,
    /// as `viewmap evaluate` measures them (with them it is an in-sample
    /// figure: the offsets were chosen on it).
    pub miou_before: f64,
    /// mIoU with the offsets (in-sample).
    pub miou_after: f64,
    /// Per-class IoU without the offsets.
    pub iou_before: Vec<Option<f64>>,
    /// Per-class IoU with them.
    pub iou_after: Vec<Option<f64>>,
    /// Spacing of the candidate offsets.
    pub grid_step: f32,
    /// Candidates spanned ± this.
    pub grid_range: f32,
    /// Rounds of coordinate ascent.
    pub rounds: usize,
}

/// What makes a training sample hard, for hard-example sampling (measured
/// with the starting network in inference mode, on the whole sample).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HardExampleScore {
    /// The training loss: class-weighted cross-entropy
    /// (`segnet::loss::weighted_nll`). With median-frequency weights a
    /// missed remote pixel counts about 5x a keyboard pixel taken for one.
    #[default]
    Loss,
    /// The share of labelled pixels whose arg-max class is wrong
    /// (`segnet::loss::error_share` of the arg-max labels): every pixel counts alike.
    Errors,
}

/// Which data splits a model has touched, by purpose. The test split is for
/// the final answer only: a model whose training, checkpoint selection or
/// calibration used it, or whose variants a person picked on its figures,
/// has test figures that are no unbiased estimate of its accuracy.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitRecord {
    /// Splits that fed training, checkpoint selection or calibration, or
    /// that a person chose between variants on (in split order).
    pub splits_seen: Vec<Split>,
    /// Splits the model was only evaluated on: figures recorded, nothing
    /// chosen on them.
    pub evaluated_on: Vec<Split>,
    /// Choices a person made by looking at figures, in their words
    /// (`viewmap note`), and gaps in the record (a start model's unknown splits).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

impl SplitRecord {
    /// Records that `split` fed training, selection or calibration.
    pub fn saw(&mut self, split: Split) {
        if !self.splits_seen.contains(&split) {
            self.splits_seen.push(split);
            self.splits_seen.sort();
        }
    }

    /// Records that the model was evaluated on `split`.
    pub fn evaluated(&mut self, split: Split) {
        if !self.evaluated_on.contains(&split) {
            self.evaluated_on.push(split);
            self.evaluated_on.sort();
        }
    }

    /// Adds what a start model (`train --init`) saw and the notes on it:
    /// the new model inherits every choice made for its start.
    pub fn inherit(&mut self, start: &SplitRecord) {
        for &s in &start.splits_seen {
            self.saw(s);
        }
        for n in &start.notes {
            if !self.notes.contains(n) {
                self.notes.push(n.clone());
            }
        }
    }

    /// Whether the test split fed training, selection or calibration.
    pub fn saw_test(&self) -> bool {
        self.splits_seen.contains(&Split::Test)
    }

    /// The lines `viewmap info` prints.
    pub fn describe(&self) -> String {
        let list = |v: &[Split]| {
            if v.is_empty() {
                "none".to_string()
            } else {
                v.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
            }
        };
        let mut out = format!(
            "  splits seen (training, checkpoint selection, calibration, choices): {}; evaluated on: {}\n",
            list(&self.splits_seen),
            list(&self.evaluated_on)
        );
        for n in &self.notes {
            out += &format!("  note: {n}\n");
        }
        if self.saw_test() {
            out += "  WARNING: this model saw the test split, so its test figures are not an unbiased estimate of its accuracy\n";
        }
        out
    }
}
