//! The model file: `VIEWMAP-NET\0`, a format version, a JSON header
//! (architecture, class table, task and input normalisation, training
//! record, metrics, tensor table), the tensors as little-endian f32, and a
//! SHA-256 of everything before it — so a truncated or altered file is
//! refused with a clear message rather than loaded.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::model::{ArchConfig, Network};
pub use super::record::{
    CalibrationRecord, GLOBAL_CONTEXT_ON_MAPS, HardExampleScore, InitRecord, InputSpec, Metrics, SplitRecord, Task,
    TrainingRecord,
};
use crate::checksum::sha256_hex;
use crate::classes::{ClassEntry, class_table};
use crate::io::{IoError, read_file, write_atomic};

const MAGIC: &[u8; 12] = b"VIEWMAP-NET\0";
const VERSION: u32 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TensorEntry {
    name: String,
    len: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    format_version: u32,
    task: Task,
    arch: ArchConfig,
    classes: Vec<ClassEntry>,
    input: InputSpec,
    training: TrainingRecord,
    metrics: Metrics,
    /// Class offsets folded into the classifier bias (`viewmap calibrate`);
    /// absent in uncalibrated models.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    calibration: Option<CalibrationRecord>,
    /// The splits it touched; absent in files written before the record.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    splits: Option<SplitRecord>,
    tensors: Vec<TensorEntry>,
}

/// A network with everything needed to use it.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    /// What the network labels.
    pub task: Task,
    /// The weights.
    pub network: Network,
    /// How inputs are normalised.
    pub input: InputSpec,
    /// How it was trained.
    pub training: TrainingRecord,
    /// Its accuracy.
    pub metrics: Metrics,
    /// Class offsets folded into the classifier bias, if calibrated.
    pub calibration: Option<CalibrationRecord>,
    /// Which splits it touched (None: written before viewmap recorded it).
    pub splits: Option<SplitRecord>,
}

impl Model {
    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let tensors = self.network.named_tensors();
        let header = Header {
            format_version: VERSION,
            task: self.task,
            arch: self.network.arch.clone(),
            classes: class_table(),
            input: self.input.clone(),
            training: self.training.clone(),
            metrics: self.metrics.clone(),
            calibration: self.calibration.clone(),
            splits: self.splits.clone(),
            tensors: tensors
                .iter()
                .map(|(name, v)| TensorEntry {
                    name: name.clone(),
                    len: v.len(),
                })
                .collect(),
        };
        let json = serde_json::to_vec(&header).expect("header serialises");
        let mut out = Vec::with_capacity(json.len() + 4 * self.network.parameter_count() * 2 + 64);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(json.len() as u64).to_le_bytes());
        out.extend_from_slice(&json);
        for (_, v) in &tensors {
            for x in v {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        let digest = sha256_hex(&out);
        out.extend_from_slice(digest.as_bytes());
        out
    }

    /// Writes the file atomically.
    pub fn save(&self, path: &Path) -> Result<(), IoError> {
        write_atomic(path, &self.to_bytes())
    }

    /// Parses a model file, checking integrity and compatibility.
    pub fn from_bytes(bytes: &[u8]) -> Result<Model, String> {
        if bytes.len() < MAGIC.len() + 12 + 64 || &bytes[..MAGIC.len()] != MAGIC {
            return Err("not a viewmap model file (bad magic or too short)".into());
        }
        let (body, digest) = bytes.split_at(bytes.len() - 64);
        if sha256_hex(body).as_bytes() != digest {
            return Err("model file is truncated or corrupt (checksum mismatch)".into());
        }
        let version = u32::from_le_bytes(body[12..16].try_into().expect("4 bytes"));
        if version != VERSION {
            return Err(format!(
                "model format version {version} is not supported (this viewmap reads {VERSION})"
            ));
        }
        let len = u64::from_le_bytes(body[16..24].try_into().expect("8 bytes"));
        let len = usize::try_from(len)
            .ok()
            .filter(|&l| l <= body.len() - 24)
            .ok_or("model header is truncated")?;
        let json = &body[24..24 + len];
        let header: Header = serde_json::from_slice(json).map_err(|e| format!("model header: {e}"))?;
        if header.classes != class_table() {
            return Err(format!(
                "model classes {:?} do not match viewmap's class table {:?}",
                header.classes.iter().map(|c| &c.name).collect::<Vec<_>>(),
                class_table().iter().map(|c| c.name.clone()).collect::<Vec<_>>()
            ));
        }
        if header.arch.classes != header.classes.len() {
            return Err(format!(
                "model outputs {} classes but lists {}",
                header.arch.classes,
                header.classes.len()
            ));
        }
        header.arch.validate().map_err(|e| format!("model architecture: {e}"))?;
        // Checked with the architecture, before any tensor is read.
        if header.task == Task::Map && header.arch.global_context {
            return Err(format!("model architecture: {GLOBAL_CONTEXT_ON_MAPS}"));
        }
        let mut data = &body[24 + len..];
        let mut tensors = BTreeMap::new();
        for t in &header.tensors {
            let n = t.len.saturating_mul(4);
            if data.len() < n {
                return Err(format!("model tensor {} is truncated", t.name));
            }
            let (chunk, rest) = data.split_at(n);
            tensors.insert(
                t.name.clone(),
                chunk
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
                    .collect(),
            );
            data = rest;
        }
        if !data.is_empty() {
            return Err("model file has trailing bytes".into());
        }
        let mut network = Network::zeroed(header.arch.clone());
        network.load_named(&tensors)?;
        let expected = InputSpec::for_task(header.task);
        if header.input.geometry != expected.geometry {
            return Err(format!(
                "a {:?} model must take {} input, this one takes {}",
                header.task, expected.geometry, header.input.geometry
            ));
        }
        Ok(Model {
            task: header.task,
            network,
            input: header.input,
            training: header.training,
            metrics: header.metrics,
            calibration: header.calibration,
            splits: header.splits,
        })
    }

    /// Reads and checks a model file (any task).
    pub fn load(path: &Path) -> Result<Model, IoError> {
        Model::from_bytes(&read_file(path)?).map_err(|e| IoError::new(path, e))
    }

    /// A few lines describing the model: task, architecture, training and
    /// accuracy (for `viewmap info` and model cards).
    pub fn summary(&self) -> String {
        let arch = &self.network.arch;
        let fmt_iou = |v: &[Option<f64>]| {
            v.iter()
                .map(|x| x.map_or("-".to_string(), |x| format!("{x:.3}")))
                .collect::<Vec<_>>()
                .join(" / ")
        };
        let t = &self.training;
        let mut out = format!(
            "{:?} network: widths {:?}, {} conv modules per stage, {} parameters, {:.2} GFLOP per 240x320, receptive field {} px (r = {}){}\n",
            self.task,
            arch.widths,
            arch.convs_per_stage,
            self.network.parameter_count(),
            arch.flops(240, 320) / 1e9,
            arch.receptive_field(),
            arch.receptive_radius(),
            if arch.global_context {
                " and global context (the whole input)"
            } else {
                ""
            }
        );
        out += &format!(
            "  trained {} steps{}, batch {}, {}, lr {} x {}^(step/{}), {:.1} min on {}\n  dataset config {}, training config {}\n",
            t.steps,
            match (t.train_scenes, t.train_samples) {
                (Some(scenes), Some(samples)) => format!(" on {scenes} scenes ({samples} samples)"),
                _ => String::new(),
            },
            t.batch,
            t.crop.map_or("whole samples".to_string(), |c| format!(
                "random {}x{} windows",
                c[0], c[1]
            )) + &t
                .zoom_in
                .map_or(String::new(), |z| format!(", half zoomed in by 1 to {z}x"))
                + &t.depth_noise_m.map_or(String::new(), |s| format!(
                    ", depth noise of sigma up to {:.1} mm",
                    s * 1e3
                ))
                + &t.hard_examples.map_or(String::new(), |h| format!(
                    ", {:.0} % of them from samples drawn by the starting network's {}",
                    100.0 * h,
                    match t.hard_example_score.unwrap_or_default() {
                        HardExampleScore::Loss => "loss",
                        HardExampleScore::Errors => "error share",
                    }
                )),
            t.lr,
            t.decay_rate,
            t.decay_steps,
            t.wall_s / 60.0,
            t.hardware,
            t.dataset_config_hash,
            t.config_hash
        );
        if let Some(sensor) = t.depth_sensor {
            out += &format!(
                "  training views' depth: {}\n",
                if sensor == crate::scene::DepthSensor::Ideal {
                    "exact (ideal sensor)".to_string()
                } else {
                    format!("measured by the {} depth sensor model", sensor.name())
                }
            );
        }
        if let Some(init) = &t.init {
            out += &format!(
                "  fine-tuned from {} (sha256 {}, {} steps, training config {}, test mIoU {})\n",
                init.file,
                init.sha256,
                init.steps,
                init.config_hash,
                init.test_miou.map_or("-".to_string(), |v| format!("{v:.4}"))
            );
            if let Some(w) = &init.grown_from {
                out += &format!("  grown from widths {w:?} by appending stages (new stages freshly initialised)\n");
            }
            if let Some(w) = &init.widened_from {
                out += &format!(
                    "  widened from widths {w:?} (function kept: new channels copy old ones, outgoing weights split)\n"
                );
            }
            if !init.revived_steps.is_empty() {
                out += &format!(
                    "  the start's dead pass-through in decoder step {:?} revived (batch-norm shift {}, so its ReLU passes gradient)\n",
                    init.revived_steps,
                    super::model::PASS_THROUGH_SHIFT
                );
            }
            if init.context_added {
                out += "  given a global-context module (function kept: its output layer started at zero)\n";
            }
        }
        for d in self.network.dead_reduce_modules() {
            out += &format!(
                "  note: decoder step {d}'s reduce module is dead (batch-norm scale and shift 0: ReLU passes no gradient), \
                 so encoder stage {} (from 0) and any deeper add nothing; fine-tuning with --init revives it\n",
                self.network.arch.stages() - 1 - d
            );
        }
        let m = &self.metrics;
        if let Some(v) = m.val_miou {
            out += &format!(
                "  validation mIoU {v:.4} at step {} (surface / remote / keyboard / plane: {})\n",
                m.val_step.unwrap_or(0),
                fmt_iou(&m.val_iou)
            );
        }
        if let Some(c) = &self.calibration {
            out += &format!(
                "  calibrated: class offsets {} added to the classifier bias, fitted on {} {} samples \
                 ({} pixels, dataset config {}): mIoU {:.4} -> {:.4} ({} -> {}); uncalibrated file sha256 {}\n",
                c.offsets
                    .iter()
                    .map(|o| format!("{o:+.2}"))
                    .collect::<Vec<_>>()
                    .join(" / "),
                c.samples,
                c.split,
                c.pixels,
                c.dataset_config_hash,
                c.miou_before,
                c.miou_after,
                fmt_iou(&c.iou_before),
                fmt_iou(&c.iou_after),
                c.uncalibrated_sha256
            );
        }
        if let Some(v) = m.test_miou {
            out += &format!(
                "  test mIoU {v:.4} ({}){}\n",
                fmt_iou(&m.test_iou),
                if self.calibration.is_some() {
                    ", with the offsets"
                } else {
                    ""
                }
            );
        }
        match &self.splits {
            Some(r) => out += &r.describe(),
            None => out += "  splits seen: not recorded (the file predates the record)\n",
        }
        out
    }

    /// Loads a model and checks it labels `task`.
    pub fn load_for(path: &Path, task: Task) -> Result<Model, IoError> {
        Model::from_bytes_for(path, &read_file(path)?, task)
    }

    /// Parses the bytes of the model file `path` and checks it labels `task`.
    pub fn from_bytes_for(path: &Path, bytes: &[u8], task: Task) -> Result<Model, IoError> {
        let m = Model::from_bytes(bytes).map_err(|e| IoError::new(path, e))?;
        if m.task != task {
            return Err(IoError::new(
                path,
                format!("is a {:?} model; a {task:?} model is needed here", m.task),
            ));
        }
        Ok(m)
    }
}
