//! Training: `viewmap train --task view|map --data DIR --out FILE`.
//!
//! Adam with exponential decay, per-pixel cross-entropy (label 255
//! ignored, optional median-frequency class weights), batches from a
//! background loader, validation mIoU at intervals, the best model in FILE,
//! the last in FILE.last, optimiser state in FILE.state, and a training
//! curve in FILE.curve.json. `--resume` continues from FILE.last and
//! FILE.state: batch composition, augmentation and dropout depend only on
//! the seed and the step, so a resumed run sees exactly the batches an
//! uninterrupted one would. `--init MODEL` fine-tunes: the weights start
//! from MODEL (same architecture), the optimiser and the schedule start
//! afresh from this configuration, and the file records where it came from;
//! with `hard_examples`, a share of the batch slots draws samples in
//! proportion to their loss under that starting network.

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};

use super::data::{Batch, HardExampleScore, Loader, LoaderSpec, SampleIndex, encode_into};
use super::evaluate::{evaluate, sample_progress, sample_scores};
use super::file::{GLOBAL_CONTEXT_ON_MAPS, InitRecord, InputSpec, Metrics, Model, Task, TrainingRecord};
use super::loss::cross_entropy;
use super::model::{ArchConfig, Network};
use super::optim::{Adam, AdamConfig};
use crate::checksum::sha256_hex;
use crate::classes::NUM_CLASSES;
use crate::error::{Error, Result};
use crate::io::{IoError, json, read_file, write_atomic};
use crate::metrics::Confusion;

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
    pub arch: ArchConfig,
    pub optimizer: AdamConfig,
    pub batch: usize,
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
    pub seed: u64,
    pub class_weighting: ClassWeighting,
    /// Validate every this many steps, on this many validation samples.
    pub val_every: u64,
    pub val_samples: usize,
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
        if let Some([w, h]) = c.crop {
            let s = c.arch.stride();
            if w == 0 || h == 0 || w % s != 0 || h % s != 0 {
                return Err(Error::Usage(format!(
                    "{file}: crop must be positive multiples of the stride {s}"
                )));
            }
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

/// One point of the training curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub step: u64,
    pub loss: f64,
    pub lr: f64,
    pub wall_s: f64,
    pub val_miou: Option<f64>,
}

/// FILE.state: what `--resume` needs besides FILE.last.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct StateHeader {
    step: u64,
    config_hash: String,
    best_val: Option<f64>,
    wall_s: f64,
    curve: Vec<CurvePoint>,
    adam_t: u64,
    lens: Vec<usize>,
    #[serde(default)]
    init: Option<InitRecord>,
    /// Hard-example sampling: each training sample's score (loss or error
    /// share) under the starting network (kept so that `--resume` draws the
    /// same).
    #[serde(default, skip_serializing_if = "Option::is_none", alias = "sample_losses")]
    sample_scores: Option<Vec<f32>>,
}

fn sibling(out: &Path, suffix: &str) -> PathBuf {
    PathBuf::from(format!("{}{suffix}", out.display()))
}

fn save_state(path: &Path, header: &StateHeader, adam: &Adam) -> std::result::Result<(), IoError> {
    let json = serde_json::to_vec(header).expect("serialises");
    let mut out = Vec::new();
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for v in adam.m.iter().chain(&adam.v) {
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    let digest = sha256_hex(&out);
    out.extend_from_slice(digest.as_bytes());
    write_atomic(path, &out)
}

fn load_state(path: &Path) -> std::result::Result<(StateHeader, Adam), IoError> {
    let bytes = read_file(path)?;
    let bad = |m: &str| IoError::new(path, m);
    if bytes.len() < 72 {
        return Err(bad("training state is truncated"));
    }
    let (body, digest) = bytes.split_at(bytes.len() - 64);
    if sha256_hex(body).as_bytes() != digest {
        return Err(bad("training state is truncated or corrupt (checksum mismatch)"));
    }
    let len = u64::from_le_bytes(body[..8].try_into().expect("8 bytes")) as usize;
    let header: StateHeader = serde_json::from_slice(body.get(8..8 + len).ok_or_else(|| bad("truncated header"))?)
        .map_err(|e| IoError::new(path, e))?;
    let mut data = &body[8 + len..];
    let mut read = |n: usize| -> std::result::Result<Vec<f32>, IoError> {
        if data.len() < 4 * n {
            return Err(bad("training state is truncated"));
        }
        let (a, rest) = data.split_at(4 * n);
        data = rest;
        Ok(a.chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().expect("4")))
            .collect())
    };
    let m = header
        .lens
        .iter()
        .map(|&n| read(n))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let v = header
        .lens
        .iter()
        .map(|&n| read(n))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let t = header.adam_t;
    Ok((header, Adam { m, v, t }))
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

/// What a training run did.
#[derive(Clone, Debug)]
pub struct TrainReport {
    pub steps: u64,
    pub wall_s: f64,
    pub best_val_miou: Option<f64>,
    pub test: Option<Confusion>,
    pub best: PathBuf,
}

/// How a training run starts and stops (besides its configuration).
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// Continue from FILE.last and FILE.state.
    pub resume: bool,
    /// Start from this model's weights (fine-tuning) instead of a fresh
    /// initialisation.
    pub init: Option<PathBuf>,
    /// No progress bar.
    pub quiet: bool,
    /// Stop at the first checkpoint after this much wall time (then
    /// evaluate the best model on the test split as at the end).
    pub time_limit: Option<std::time::Duration>,
}

/// Loads fine-tuning weights and says where they came from. The start's
/// architecture is the configuration's, or the configuration's with fewer
/// stages (then `train` grows it, see `Network::grow`), or with narrower
/// ones (then `train` widens it, see `Network::widen`).
fn load_init(path: &Path, task: Task, config: &TrainConfig) -> Result<(Model, InitRecord)> {
    // Read once: the hash and the weights come from the same bytes.
    let bytes = read_file(path)?;
    let mut model = Model::from_bytes_for(path, &bytes, task)?;
    let revived_steps = model.network.revive_pass_through();
    if !revived_steps.is_empty() {
        eprintln!(
            "note: {}: decoder step {revived_steps:?}'s reduce module is dead (batch-norm scale and shift 0, \
             so no gradient passes its ReLU); revived with shift {} so the stage below it can learn",
            path.display(),
            super::model::PASS_THROUGH_SHIFT
        );
    }
    let start = &model.network.arch;
    let grows = config.arch.appends_stages_to(start);
    let widens = config.arch.widens(start);
    let adds_context = config.arch.adds_global_context_to(start);
    if *start != config.arch && !grows && !widens && !adds_context {
        return Err(Error::Usage(format!(
            "{}: its architecture {:?} is neither the configuration's {:?}, nor its first stages, nor narrower, \
             nor the same without global context; --init needs the same [arch], one that appends stages, \
             one with wider stages, or one that adds global_context",
            path.display(),
            start,
            config.arch
        )));
    }
    let record = InitRecord {
        file: path
            .file_name()
            .map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned()),
        sha256: sha256_hex(&bytes),
        config_hash: model.training.config_hash.clone(),
        steps: model.training.steps,
        test_miou: model.metrics.test_miou,
        grown_from: grows.then(|| start.widths.clone()),
        widened_from: widens.then(|| start.widths.clone()),
        context_added: adds_context,
        revived_steps,
    };
    Ok((model, record))
}

/// One training sample's hardness under the starting network (FILE.hard.json).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleScore {
    /// The sample's path stem, relative to the dataset folder.
    pub sample: String,
    /// Its loss or error share (the configuration's `hard_example_score`).
    pub score: f32,
}

/// Hard-example sampling's weights: every training sample's score under
/// the network that training starts from, also written to FILE.hard.json
/// (so that one can see which samples are hard).
fn mine_hard_examples(
    model: &Model,
    index: &SampleIndex,
    score: HardExampleScore,
    weights: &[f32],
    out: &Path,
    quiet: bool,
) -> Result<Vec<f32>> {
    let progress = sample_progress(
        index.items.len(),
        quiet,
        format!("finding hard examples ({score:?} of the starting network)").to_lowercase(),
    );
    let scores = sample_scores(model, index, score, weights, &progress)?;
    progress.finish_and_clear();
    if scores.iter().all(|&l| l <= 0.0) {
        return Err(Error::Usage(
            "hard_examples: the starting network labels every training sample perfectly; nothing to weight by".into(),
        ));
    }
    let listing: Vec<SampleScore> = index
        .items
        .iter()
        .zip(&scores)
        .map(|(item, &score)| SampleScore {
            sample: item.strip_prefix(&index.root).unwrap_or(item).display().to_string(),
            score,
        })
        .collect();
    json::write(&sibling(out, ".hard.json"), &listing)?;
    Ok(scores)
}

/// Trains a network for `task` on the dataset in `data`; `options.resume`
/// continues an interrupted run exactly.
pub fn train(task: Task, data: &Path, out: &Path, config: &TrainConfig, options: &TrainOptions) -> Result<TrainReport> {
    let TrainOptions {
        resume,
        quiet,
        time_limit,
        ..
    } = *options;
    config.check_task(task).map_err(Error::Usage)?;
    if config.hard_examples.is_some() && options.init.is_none() {
        return Err(Error::Usage(
            "hard_examples ranks the training samples by how well the starting network labels them, so it needs --init MODEL".into(),
        ));
    }
    let train_index = SampleIndex::open(data, "train", task)?;
    let val_index = SampleIndex::open(data, "val", task).ok();
    let test_index = SampleIndex::open(data, "test", task).ok();
    let weights = class_weights(config.class_weighting, &train_index.class_frequencies);
    let input = InputSpec::for_task(task);
    let config_hash = config.hash();
    let (last, state_path) = (sibling(out, ".last"), sibling(out, ".state"));
    let (mut model, mut adam, mut header) = if resume && last.exists() && state_path.exists() {
        let model = Model::load_for(&last, task)?;
        let (header, adam) = load_state(&state_path)?;
        if header.config_hash != config_hash {
            return Err(Error::Usage(format!(
                "{}: was trained with another configuration; resume with the same --config",
                state_path.display()
            )));
        }
        if let Some(init) = &options.init {
            let (_, record) = load_init(init, task, config)?;
            if header.init.as_ref().map(|r| &r.sha256) != Some(&record.sha256) {
                return Err(Error::Usage(format!(
                    "{}: was not started from {}; resume with the same --init (or none)",
                    state_path.display(),
                    init.display()
                )));
            }
        }
        // Batches are drawn by index from the sample list, so other data
        // (e.g. more shards indexed since) would not continue the same run.
        if let (Some(scenes), Some(samples)) = (model.training.train_scenes, model.training.train_samples)
            && (scenes, samples) != (train_index.scenes, train_index.items.len())
        {
            return Err(Error::Usage(format!(
                "{}: was trained on {scenes} train scenes ({samples} samples), but {} indexes {} ({}); \
                 resume on the same data, or start a new run from it with --init",
                last.display(),
                data.join("manifest.json").display(),
                train_index.scenes,
                train_index.items.len()
            )));
        }
        if config.hard_examples.is_some()
            && header.sample_scores.as_ref().map(Vec::len) != Some(train_index.items.len())
        {
            return Err(Error::Usage(format!(
                "{}: holds no score for each of the {} training samples, which hard_examples draws by",
                state_path.display(),
                train_index.items.len()
            )));
        }
        (model, adam, header)
    } else {
        if resume {
            eprintln!("note: nothing to resume at {}; starting from scratch", last.display());
        }
        let (network, init) = match &options.init {
            Some(path) => {
                let (m, record) = load_init(path, task, config)?;
                if record.grown_from.is_some() {
                    // Calibrated on the first training batch (which step 0 then trains on).
                    let first = Loader::start(LoaderSpec {
                        index: train_index.clone(),
                        input: input.clone(),
                        batch: config.batch,
                        crop: config.crop,
                        zoom_in: config.zoom_in,
                        hard_examples: None,
                        seed: config.seed,
                        first_step: 0,
                        steps: 1,
                    })
                    .next()
                    .map_err(Error::Usage)?;
                    let grown = Network::grow(
                        &m.network,
                        config.arch.clone(),
                        config.seed,
                        &first.rgb,
                        &first.geometry,
                    )
                    .map_err(|e| Error::Usage(format!("{}: {e}", path.display())))?;
                    (grown, Some(record))
                } else if record.widened_from.is_some() {
                    let wide = Network::widen(&m.network, config.arch.clone(), config.seed)
                        .map_err(|e| Error::Usage(format!("{}: {e}", path.display())))?;
                    (wide, Some(record))
                } else if record.context_added {
                    let with_context = Network::add_global_context(&m.network, config.arch.clone(), config.seed)
                        .map_err(|e| Error::Usage(format!("{}: {e}", path.display())))?;
                    (with_context, Some(record))
                } else {
                    (m.network, Some(record))
                }
            }
            None => (Network::new(config.arch.clone(), config.seed), None),
        };
        let model = Model {
            task,
            network,
            input: input.clone(),
            training: TrainingRecord::default(),
            metrics: Metrics::default(),
            calibration: None,
        };
        let sample_scores = match config.hard_examples {
            Some(_) => Some(mine_hard_examples(
                &model,
                &train_index,
                config.hard_example_score.unwrap_or_default(),
                &weights,
                out,
                quiet,
            )?),
            None => None,
        };
        let header = StateHeader {
            step: 0,
            config_hash: config_hash.clone(),
            best_val: None,
            wall_s: 0.0,
            curve: Vec::new(),
            adam_t: 0,
            lens: Vec::new(),
            init,
            sample_scores,
        };
        (model, Adam::default(), header)
    };
    let start_step = header.step;
    let bar = if quiet {
        ProgressBar::with_draw_target(Some(config.steps), ProgressDrawTarget::hidden())
    } else {
        ProgressBar::new(config.steps)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} {bar:30} step {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]")
            .expect("template"),
    );
    bar.set_position(start_step);
    let loader = Loader::start(LoaderSpec {
        index: train_index.clone(),
        input: input.clone(),
        batch: config.batch,
        crop: config.crop,
        zoom_in: config.zoom_in,
        hard_examples: config
            .hard_examples
            .zip(header.sample_scores.clone())
            .map(|(share, scores)| (f64::from(share), std::sync::Arc::new(scores))),
        seed: config.seed,
        first_step: start_step,
        steps: config.steps,
    });
    let t_start = Instant::now();
    let wall0 = header.wall_s;
    let seed32 = (config.seed ^ (config.seed >> 32)) as u32;
    let init_record = header.init.clone();
    let record = |model: &mut Model, steps: u64, wall: f64| {
        model.training = TrainingRecord {
            config_hash: config_hash.clone(),
            dataset_config_hash: train_index.dataset_config_hash.clone(),
            steps,
            batch: config.batch,
            crop: config.crop,
            zoom_in: config.zoom_in,
            hard_examples: config.hard_examples,
            hard_example_score: config
                .hard_examples
                .map(|_| config.hard_example_score.unwrap_or_default()),
            lr: config.optimizer.lr,
            decay_rate: config.optimizer.decay_rate,
            decay_steps: config.optimizer.decay_steps,
            class_weights: weights.clone(),
            seed: config.seed,
            wall_s: wall,
            hardware: hardware(),
            train_scenes: Some(train_index.scenes),
            train_samples: Some(train_index.items.len()),
            init: init_record.clone(),
        };
    };
    let mut recent = Vec::new();
    let mut steps_done = start_step;
    for step in start_step..config.steps {
        let batch: Batch = loader.next().map_err(Error::Usage)?;
        let (loss, grads) = model
            .network
            .train_step(&batch.rgb, &batch.geometry, seed32, step as u32, |logits| {
                cross_entropy(logits, &batch.labels, &weights)
            });
        if !loss.is_finite() {
            return Err(Error::Usage(format!("training diverged at step {step} (loss {loss})")));
        }
        let mut params = model.network.parameters_mut();
        adam.step(&config.optimizer, &mut params, &grads);
        recent.push(loss);
        let done = step + 1;
        let wall = wall0 + t_start.elapsed().as_secs_f64();
        let rate = (done - start_step) as f64 / t_start.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(done);
        bar.set_message(format!(
            "loss {:.4} lr {:.2e} {:.2} steps/s",
            recent.iter().rev().take(20).sum::<f64>() / recent.len().min(20) as f64,
            config.optimizer.lr_at(step),
            rate
        ));
        let mut val = None;
        if done % config.val_every == 0 || done == config.steps {
            if let Some(vi) = &val_index {
                let c = evaluate(&model, vi, Some(config.val_samples), &ProgressBar::hidden())?;
                let miou = c.miou();
                val = Some(miou);
                if header.best_val.is_none_or(|b| miou > b) {
                    header.best_val = Some(miou);
                    model.metrics.val_miou = Some(miou);
                    model.metrics.val_iou = c.iou().to_vec();
                    model.metrics.val_step = Some(done);
                    record(&mut model, done, wall);
                    model.save(out)?;
                }
            }
        }
        if val.is_some() || done % 10 == 0 {
            header.curve.push(CurvePoint {
                step: done,
                loss: recent.iter().sum::<f64>() / recent.len().max(1) as f64,
                lr: config.optimizer.lr_at(step),
                wall_s: wall,
                val_miou: val,
            });
            recent.clear();
        }
        if done % config.checkpoint_every == 0 || done == config.steps {
            record(&mut model, done, wall);
            model.save(&last)?;
            header.step = done;
            header.wall_s = wall;
            header.adam_t = adam.t;
            header.lens = adam.m.iter().map(Vec::len).collect();
            save_state(&state_path, &header, &adam)?;
            json::write(&sibling(out, ".curve.json"), &header.curve)?;
            if time_limit.is_some_and(|limit| t_start.elapsed() >= limit) {
                steps_done = done;
                break;
            }
        }
        steps_done = done;
    }
    bar.finish_and_clear();
    let wall = wall0 + t_start.elapsed().as_secs_f64();
    if !out.exists() {
        // No validation split: the last model is the model.
        record(&mut model, steps_done, wall);
        model.save(out)?;
    }
    // Per-class test IoU goes into the best model's file.
    let mut best = Model::load_for(out, task)?;
    let test = match &test_index {
        Some(ti) => {
            let c = evaluate(&best, ti, None, &ProgressBar::hidden())?;
            best.metrics.test_miou = Some(c.miou());
            best.metrics.test_iou = c.iou().to_vec();
            best.training.wall_s = wall;
            best.save(out)?;
            Some(c)
        }
        None => None,
    };
    Ok(TrainReport {
        steps: steps_done,
        wall_s: wall,
        best_val_miou: header.best_val,
        test,
        best: out.to_path_buf(),
    })
}

/// A short description of the machine (for model files).
pub fn hardware() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    format!("{cpu}, {} threads (CPU)", rayon::current_num_threads())
}

/// Encodes samples for callers that build batches themselves (tests).
pub fn batch_of(samples: &[super::data::Sample], input: &InputSpec) -> Batch {
    let (h, w) = (samples[0].height, samples[0].width);
    let mut b = Batch::new(samples.len(), h, w);
    for (i, s) in samples.iter().enumerate() {
        encode_into(s, input, &mut b, i);
    }
    b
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
            ("batch = 0\n", "must be positive"),
            ("crop = [250, 192]\n", "multiples of the stride"),
            ("hard_examples = \"yes\"\n", "hard_examples"),
            ("hard_example_score = \"errors\"\n", "needs hard_examples"),
            (
                "hard_examples = 0.5\nhard_example_score = \"pixels\"\n",
                "hard_example_score",
            ),
            ("hard_example = 0.5\n", "unknown field"),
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
