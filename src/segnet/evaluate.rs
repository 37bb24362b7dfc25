//! Evaluation: `viewmap evaluate` — a model's confusion matrix, per-class
//! IoU, precision and recall on a dataset split (all of it, or a fixed,
//! spread-out subset). Training's validation and final test use the same
//! [`evaluate`], so a figure from `viewmap evaluate` on a whole split is the
//! one a training run records.

use std::path::Path;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};

use super::data::{HardExampleScore, Sample, SampleIndex};
use super::file::{Model, Task};
use super::infer::{Input, labels_of, predict_batch};
use super::loss::{error_share, weighted_nll};
use crate::checksum::sha256_hex;
use crate::classes::CLASS_NAMES;
use crate::error::Result;
use crate::io::read_file;
use crate::metrics::Confusion;

/// Which of a split's samples [`evaluate`] uses: `Some(n)` picks `n`
/// spread evenly over the list (sample `i * len / n`), the same ones every
/// time; `None` all of them.
pub fn picks(len: usize, limit: Option<usize>) -> Vec<usize> {
    let n = limit.map_or(len, |l| l.min(len));
    if n < len {
        (0..n).map(|i| i * len / n).collect()
    } else {
        (0..n).collect()
    }
}

/// Runs `model` on (a spread subset of `limit` of) a split's samples, whole
/// samples at their stored size, four at a time, and hands each sample
/// with its probabilities (C, H, W) to `each`. `progress` advances by one
/// per sample.
pub(crate) fn for_each_prediction(
    model: &Model,
    index: &SampleIndex,
    limit: Option<usize>,
    progress: &ProgressBar,
    mut each: impl FnMut(&Sample, &[f32]),
) -> Result<()> {
    for chunk in picks(index.items.len(), limit).chunks(4) {
        let samples = chunk
            .iter()
            .map(|&i| index.load(i))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let inputs: Vec<Input> = samples
            .iter()
            .map(|s| Input {
                width: s.width,
                height: s.height,
                rgb: &s.rgb,
                geometry: &s.geometry,
            })
            .collect();
        let same = inputs
            .iter()
            .all(|i| i.width == inputs[0].width && i.height == inputs[0].height);
        let probs = if same {
            predict_batch(model, &inputs)
        } else {
            inputs.iter().map(|i| predict_batch(model, &[*i]).remove(0)).collect()
        };
        for (s, p) in samples.iter().zip(&probs) {
            each(s, p);
        }
        progress.inc(chunk.len() as u64);
    }
    Ok(())
}

/// Confusion matrix of a model on (a spread subset of `limit` of) a split's
/// samples, whole samples at their stored size (320x240 by default),
/// arg-max of the probabilities. `progress` advances by one per sample.
pub fn evaluate(model: &Model, index: &SampleIndex, limit: Option<usize>, progress: &ProgressBar) -> Result<Confusion> {
    let mut confusion = Confusion::default();
    for_each_prediction(model, index, limit, progress, |s, p| {
        confusion.add_all(&s.labels, &labels_of(p, s.width * s.height));
    })?;
    Ok(confusion)
}

/// Each of a split's samples' hardness under `model` (inference mode, whole
/// samples), in the index's order: the class-weighted cross-entropy of
/// training with `weights` ([`weighted_nll`]) or the share of wrongly
/// labelled pixels ([`error_share`]). Hard-example sampling draws training
/// samples in proportion to it.
pub fn sample_scores(
    model: &Model,
    index: &SampleIndex,
    score: HardExampleScore,
    weights: &[f32],
    progress: &ProgressBar,
) -> Result<Vec<f32>> {
    let mut scores = Vec::with_capacity(index.items.len());
    for_each_prediction(model, index, None, progress, |s, p| {
        scores.push(match score {
            HardExampleScore::Loss => weighted_nll(p, &s.labels, weights),
            HardExampleScore::Errors => error_share(&labels_of(p, s.width * s.height), &s.labels),
        } as f32);
    })?;
    Ok(scores)
}

/// A progress bar over `len` samples (hidden when `quiet`).
pub fn sample_progress(len: usize, quiet: bool, message: String) -> ProgressBar {
    let progress = if quiet {
        ProgressBar::with_draw_target(Some(len as u64), ProgressDrawTarget::hidden())
    } else {
        ProgressBar::new(len as u64)
    };
    progress.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} samples, {per_sec}, ETA {eta}")
            .expect("static template")
            .progress_chars("=> "),
    );
    progress.set_message(message);
    progress
}

/// What `viewmap evaluate` measured (written as JSON with `--json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationReport {
    /// The model file, as given.
    pub model: String,
    /// Its SHA-256.
    pub model_sha256: String,
    /// Views or map crops.
    pub task: Task,
    /// The dataset folder, as given.
    pub data: String,
    /// The dataset's configuration hash.
    pub dataset_config_hash: String,
    /// The split evaluated.
    pub split: String,
    /// Samples evaluated, of `split_samples` in the split (`scenes` scenes).
    pub samples: usize,
    /// Samples in the split.
    pub split_samples: usize,
    /// Scenes the samples come from.
    pub scenes: usize,
    /// Class names, in id order.
    pub classes: Vec<String>,
    /// Per-class IoU (None: the class is absent from truth and prediction).
    pub iou: Vec<Option<f64>>,
    /// Per-class precision.
    pub precision: Vec<Option<f64>>,
    /// Per-class recall.
    pub recall: Vec<Option<f64>>,
    /// Mean IoU over the classes present.
    pub miou: f64,
    /// Share of labelled pixels labelled right.
    pub pixel_accuracy: f64,
    /// Rows ground truth, columns prediction (the last column is unused
    /// here: a network always predicts a class).
    pub confusion: Confusion,
}

/// Evaluates the model file `model_path` (of `task`) on `split` of the
/// dataset `data`, with a progress bar unless `quiet`.
pub fn evaluate_split(
    model_path: &Path,
    task: Task,
    data: &Path,
    split: &str,
    limit: Option<usize>,
    quiet: bool,
) -> Result<EvaluationReport> {
    let bytes = read_file(model_path)?;
    let model = Model::from_bytes_for(model_path, &bytes, task)?;
    let index = SampleIndex::open(data, split, task)?;
    // (SampleIndex::open refuses a split without samples, naming the manifest.)
    let chosen = picks(index.items.len(), limit).len();
    let progress = sample_progress(chosen, quiet, format!("evaluating on {split}"));
    let confusion = evaluate(&model, &index, limit, &progress)?;
    progress.finish_and_clear();
    Ok(EvaluationReport {
        model: model_path.display().to_string(),
        model_sha256: sha256_hex(&bytes),
        task,
        data: data.display().to_string(),
        dataset_config_hash: index.dataset_config_hash.clone(),
        split: split.to_string(),
        samples: chosen,
        split_samples: index.items.len(),
        scenes: index.scenes,
        classes: CLASS_NAMES.iter().map(|s| s.to_string()).collect(),
        iou: confusion.iou().to_vec(),
        precision: confusion.precision().to_vec(),
        recall: confusion.recall().to_vec(),
        miou: confusion.miou(),
        pixel_accuracy: confusion.accuracy(),
        confusion,
    })
}

#[cfg(test)]
mod tests {
    use super::picks;

    #[test]
    fn picks_spread_and_all() {
        assert_eq!(picks(10, Some(4)), vec![0, 2, 5, 7]);
        assert_eq!(picks(3, Some(8)), vec![0, 1, 2]);
        assert_eq!(picks(5, None), vec![0, 1, 2, 3, 4]);
        assert!(picks(0, Some(3)).is_empty());
    }
}
