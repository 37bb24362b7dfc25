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
//!
//! Files: `config` (the configuration), `checkpoint` (FILE.state and the
//! curve), `init` (starting from a model, hard examples), this file (the
//! run: resume or start, step, validate, checkpoint).

mod checkpoint;
mod config;
mod init;

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

pub use checkpoint::CurvePoint;
use checkpoint::{StateHeader, load_state, save_state, sibling};
pub use config::{ClassWeighting, TrainConfig, class_weights};
pub use init::SampleScore;
use init::{load_init, mine_hard_examples, starting_network};

use super::data::{Batch, Loader, LoaderSpec, SampleIndex, encode_into};
use super::evaluate::evaluate;
use super::file::{InputSpec, Metrics, Model, SplitRecord, Task, TrainingRecord};
use super::loss::cross_entropy;
use super::optim::Adam;
use crate::assets::Split;
use crate::error::{Error, Result};
use crate::io::json;
use crate::metrics::Confusion;

/// What a training run did.
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// Steps done (all of them, or up to the time limit).
    pub steps: u64,
    /// Wall time of the whole run, sessions before a resume included (s).
    pub wall_s: f64,
    /// The best validation mIoU (None: no validation split).
    pub best_val_miou: Option<f64>,
    /// The best model on the test split (None: no test split).
    pub test: Option<Confusion>,
    /// The best model's file.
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

/// What every part of a run shares: its task, data, files and settings.
struct Run<'a> {
    task: Task,
    data: &'a Path,
    out: &'a Path,
    config: &'a TrainConfig,
    options: &'a TrainOptions,
    train_index: SampleIndex,
    input: InputSpec,
    weights: Vec<f32>,
    config_hash: String,
    last: PathBuf,
    state_path: PathBuf,
    /// The splits the run's model has seen (train, val where it selects
    /// the checkpoint, and whatever its start model saw).
    splits: SplitRecord,
}

/// The splits a training run feeds on: train, val when it selects its
/// checkpoint by validation, and what the `--init` model saw (or a note
/// that its record is missing).
fn training_splits(options: &TrainOptions, selects_on_val: bool) -> Result<SplitRecord> {
    let mut splits = SplitRecord::default();
    splits.saw(Split::Train);
    if selects_on_val {
        splits.saw(Split::Val);
    }
    if let Some(init) = &options.init {
        match Model::load(init)?.splits {
            Some(start) => splits.inherit(&start),
            None => splits.notes.push(format!(
                "started from {}, whose splits are not recorded",
                init.file_name()
                    .map_or(init.display().to_string(), |n| n.to_string_lossy().into())
            )),
        }
    }
    Ok(splits)
}

/// Trains a network for `task` on the dataset in `data`; `options.resume`
/// continues an interrupted run exactly.
pub fn train(task: Task, data: &Path, out: &Path, config: &TrainConfig, options: &TrainOptions) -> Result<TrainReport> {
    config.check_task(task).map_err(Error::Usage)?;
    if config.hard_examples.is_some() && options.init.is_none() {
        return Err(Error::Usage(
            "hard_examples ranks the training samples by how well the starting network labels them, so it needs --init MODEL".into(),
        ));
    }
    let train_index = SampleIndex::open(data, "train", task)?;
    let val_index = SampleIndex::open(data, "val", task).ok();
    let test_index = SampleIndex::open(data, "test", task).ok();
    let run = Run {
        task,
        data,
        out,
        config,
        options,
        splits: training_splits(options, val_index.is_some())?,
        weights: class_weights(config.class_weighting, &train_index.class_frequencies),
        train_index,
        input: InputSpec::for_task(task),
        config_hash: config.hash(),
        last: sibling(out, ".last"),
        state_path: sibling(out, ".state"),
    };
    let (mut model, mut adam, mut header) = if options.resume && run.last.exists() && run.state_path.exists() {
        run.resume()?
    } else {
        if options.resume {
            eprintln!(
                "note: nothing to resume at {}; starting from scratch",
                run.last.display()
            );
        }
        run.start()?
    };
    let start_step = header.step;
    let bar = if options.quiet {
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
        index: run.train_index.clone(),
        input: run.input.clone(),
        batch: config.batch,
        crop: config.crop,
        zoom_in: config.zoom_in,
        depth_noise_m: config.depth_noise_m,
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
    let mut recent = Vec::new();
    let mut steps_done = start_step;
    for step in start_step..config.steps {
        let batch: Batch = loader.next().map_err(Error::Usage)?;
        let loss = run.step(&mut model, &mut adam, &batch, seed32, step)?;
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
        if (done % config.val_every == 0 || done == config.steps)
            && let Some(vi) = &val_index
        {
            val = Some(run.validate(&mut model, &mut header, vi, done, wall, &init_record)?);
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
            run.checkpoint(&mut model, &mut header, &adam, done, wall, &init_record)?;
            if options.time_limit.is_some_and(|limit| t_start.elapsed() >= limit) {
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
        run.record(&mut model, steps_done, wall, &init_record);
        model.save(out)?;
    }
    // Per-class test IoU goes into the best model's file.
    let mut best = Model::load_for(out, task)?;
    let test = match &test_index {
        Some(ti) => {
            let c = evaluate(&best, ti, None, &ProgressBar::hidden())?;
            best.metrics.test_miou = Some(c.miou());
            best.metrics.test_iou = c.iou().to_vec();
            best.splits
                .get_or_insert_with(|| run.splits.clone())
                .evaluated(Split::Test);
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

impl Run<'_> {
    /// Continues from FILE.last and FILE.state, refusing another
    /// configuration, another start, or other data.
    fn resume(&self) -> Result<(Model, Adam, StateHeader)> {
        let (config, state_path, last) = (self.config, &self.state_path, &self.last);
        let model = Model::load_for(last, self.task)?;
        let (header, adam) = load_state(state_path)?;
        if header.config_hash != self.config_hash {
            return Err(Error::Usage(format!(
                "{}: was trained with another configuration; resume with the same --config",
                state_path.display()
            )));
        }
        if let Some(init) = &self.options.init {
            let (_, record) = load_init(init, self.task, config)?;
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
        let index = &self.train_index;
        if let (Some(scenes), Some(samples)) = (model.training.train_scenes, model.training.train_samples)
            && (scenes, samples) != (index.scenes, index.items.len())
        {
            return Err(Error::Usage(format!(
                "{}: was trained on {scenes} train scenes ({samples} samples), but {} indexes {} ({}); \
                 resume on the same data, or start a new run from it with --init",
                last.display(),
                self.data.join("manifest.json").display(),
                index.scenes,
                index.items.len()
            )));
        }
        if config.hard_examples.is_some() && header.sample_scores.as_ref().map(Vec::len) != Some(index.items.len()) {
            return Err(Error::Usage(format!(
                "{}: holds no score for each of the {} training samples, which hard_examples draws by",
                state_path.display(),
                index.items.len()
            )));
        }
        Ok((model, adam, header))
    }

    /// A new run: the starting network, and the hard-example scores if the
    /// configuration samples by them.
    fn start(&self) -> Result<(Model, Adam, StateHeader)> {
        let config = self.config;
        let (network, init) = starting_network(
            self.options.init.as_deref(),
            self.task,
            config,
            &self.train_index,
            &self.input,
        )?;
        let model = Model {
            task: self.task,
            network,
            input: self.input.clone(),
            training: TrainingRecord::default(),
            metrics: Metrics::default(),
            calibration: None,
            splits: Some(self.splits.clone()),
        };
        let sample_scores = match config.hard_examples {
            Some(_) => Some(mine_hard_examples(
                &model,
                &self.train_index,
                config.hard_example_score.unwrap_or_default(),
                &self.weights,
                self.out,
                self.options.quiet,
            )?),
            None => None,
        };
        let header = StateHeader {
            step: 0,
            config_hash: self.config_hash.clone(),
            best_val: None,
            wall_s: 0.0,
            curve: Vec::new(),
            adam_t: 0,
            lens: Vec::new(),
            init,
            sample_scores,
        };
        Ok((model, Adam::default(), header))
    }

    /// One optimiser step on `batch`; returns its loss.
    fn step(&self, model: &mut Model, adam: &mut Adam, batch: &Batch, seed32: u32, step: u64) -> Result<f64> {
        let (loss, grads) = model
            .network
            .train_step(&batch.rgb, &batch.geometry, seed32, step as u32, |logits| {
                cross_entropy(logits, &batch.labels, &self.weights)
            });
        if !loss.is_finite() {
            return Err(Error::Usage(format!("training diverged at step {step} (loss {loss})")));
        }
        let mut params = model.network.parameters_mut();
        adam.step(&self.config.optimizer, &mut params, &grads);
        Ok(loss)
    }

    /// Validation mIoU after step `done`; a new best is written to FILE.
    fn validate(
        &self,
        model: &mut Model,
        header: &mut StateHeader,
        val_index: &SampleIndex,
        done: u64,
        wall: f64,
        init: &Option<super::record::InitRecord>,
    ) -> Result<f64> {
        let c = evaluate(model, val_index, Some(self.config.val_samples), &ProgressBar::hidden())?;
        let miou = c.miou();
        if header.best_val.is_none_or(|b| miou > b) {
            header.best_val = Some(miou);
            model.metrics.val_miou = Some(miou);
            model.metrics.val_iou = c.iou().to_vec();
            model.metrics.val_step = Some(done);
            self.record(model, done, wall, init);
            model.save(self.out)?;
        }
        Ok(miou)
    }

    /// FILE.last, FILE.state and FILE.curve.json after step `done`.
    fn checkpoint(
        &self,
        model: &mut Model,
        header: &mut StateHeader,
        adam: &Adam,
        done: u64,
        wall: f64,
        init: &Option<super::record::InitRecord>,
    ) -> Result<()> {
        self.record(model, done, wall, init);
        model.save(&self.last)?;
        header.step = done;
        header.wall_s = wall;
        header.adam_t = adam.t;
        header.lens = adam.m.iter().map(Vec::len).collect();
        save_state(&self.state_path, header, adam)?;
        json::write(&sibling(self.out, ".curve.json"), &header.curve)?;
        Ok(())
    }

    /// The training record a saved model carries.
    fn record(&self, model: &mut Model, steps: u64, wall: f64, init: &Option<super::record::InitRecord>) {
        let config = self.config;
        model.training = TrainingRecord {
            config_hash: self.config_hash.clone(),
            dataset_config_hash: self.train_index.dataset_config_hash.clone(),
            steps,
            batch: config.batch,
            crop: config.crop,
            zoom_in: config.zoom_in,
            depth_noise_m: config.depth_noise_m,
            hard_examples: config.hard_examples,
            hard_example_score: config
                .hard_examples
                .map(|_| config.hard_example_score.unwrap_or_default()),
            lr: config.optimizer.lr,
            decay_rate: config.optimizer.decay_rate,
            decay_steps: config.optimizer.decay_steps,
            class_weights: self.weights.clone(),
            seed: config.seed,
            wall_s: wall,
            hardware: hardware(),
            train_scenes: Some(self.train_index.scenes),
            train_samples: Some(self.train_index.items.len()),
            init: init.clone(),
            depth_sensor: Some(self.train_index.depth_sensor),
        };
        model.splits = Some(self.splits.clone());
    }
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
