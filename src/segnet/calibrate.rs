//! Class-offset calibration: `viewmap calibrate`.
//!
//! The networks are trained with class-weighted cross-entropy (median
//! frequency weights, up to ~20x for the rare remote), which tilts their
//! scores towards the rare classes: a weighted loss is minimised by
//! p_w(c|x) ∝ w_c p(c|x), so the arg-max over-predicts them (the bundled
//! view network's false remotes outnumber its missed ones several times).
//! Adding an offset δ_c to the classifier's bias for class c adds δ_c to
//! every logit of c — exact, free at inference, and it moves each class's
//! decision boundary (δ_c = -ln w_c undoes the weighting for accuracy;
//! mIoU wants something in between, so it is fitted).
//!
//! - [`PixelScores`]: the log-probabilities and labels of every labelled
//!   pixel of a split under a model.
//! - [`offset_sweep`]: the confusion matrix at every candidate offset of one
//!   class, the others held, from one pass over the pixels (each pixel
//!   flips to that class above one threshold: a histogram of thresholds).
//! - [`fit_offsets`]: coordinate ascent on mIoU over the classes' offsets
//!   (only their differences matter: softmax and arg-max ignore a common
//!   shift, so moving one class against all others is one more direction).
//! - [`calibrate_model`]: fit on the validation split, fold the offsets
//!   into the classifier bias, measure the test split once, record it all
//!   in the model file ([`CalibrationRecord`]).

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::data::SampleIndex;
use super::evaluate::{evaluate, for_each_prediction, picks, sample_progress};
use super::file::{Model, SplitRecord, Task};
use super::infer::labels_of;
pub use super::record::CalibrationRecord;
use crate::assets::Split;
use crate::checksum::sha256_hex;
use crate::classes::NUM_CLASSES;
use crate::error::{Error, Result};
use crate::io::read_file;
use crate::metrics::Confusion;

/// Log-probabilities (pixel-major, `NUM_CLASSES` per pixel) and labels of
/// the labelled pixels of some samples; pixels labelled 255 are left out.
#[derive(Clone, Debug, Default)]
pub struct PixelScores {
    /// Log-probabilities, `NUM_CLASSES` per labelled pixel.
    pub log_probs: Vec<f32>,
    /// The labels of those pixels.
    pub labels: Vec<u8>,
}

/// Probabilities are clamped to this before the logarithm, so a zero (or
/// NaN) gives a very low, finite score.
const MIN_PROB: f32 = 1e-30;

/// Rounds of [`fit_offsets`] that [`calibrate_model`] allows (it stops
/// earlier once no offset moves).
pub const MAX_ROUNDS: usize = 40;

/// Pixels per parallel work item of the sweeps.
const CHUNK: usize = 1 << 15;

impl PixelScores {
    /// Adds one sample's probabilities (C, H, W) and labels (H*W).
    pub fn push_sample(&mut self, probs: &[f32], labels: &[u8]) {
        let hw = labels.len();
        assert_eq!(probs.len(), NUM_CLASSES * hw, "probabilities must be (C, H, W)");
        for (i, &l) in labels.iter().enumerate() {
            if (l as usize) < NUM_CLASSES {
                self.labels.push(l);
                for c in 0..NUM_CLASSES {
                    self.log_probs.push(probs[c * hw + i].max(MIN_PROB).ln());
                }
            }
        }
    }

    /// Labelled pixels.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// The confusion matrix of arg-max(log p + offsets) (ties to the lower
    /// class, as [`super::label::labels_of`] breaks them) — the brute-force
    /// reference of [`offset_sweep`].
    pub fn confusion(&self, offsets: &[f32; NUM_CLASSES]) -> Confusion {
        self.log_probs
            .par_chunks(CHUNK * NUM_CLASSES)
            .zip(self.labels.par_chunks(CHUNK))
            .map(|(scores, labels)| {
                let mut confusion = Confusion::default();
                for (s, &l) in scores.chunks_exact(NUM_CLASSES).zip(labels) {
                    let mut best = 0;
                    for c in 1..NUM_CLASSES {
                        if s[c] + offsets[c] > s[best] + offsets[best] {
                            best = c;
                        }
                    }
                    confusion.counts[l as usize][best] += 1;
                }
                confusion
            })
            .reduce(Confusion::default, |mut a, b| {
                a.merge(&b);
                a
            })
    }
}

/// Candidate offsets `i * step` for `i` in `-half..=half`: symmetric about
/// an exact 0 (no offset is always a candidate).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OffsetGrid {
    /// Spacing of the candidates.
    pub step: f32,
    /// Candidates either side of 0.
    pub half: usize,
}

impl OffsetGrid {
    /// A grid covering ±`range` in steps of `step`.
    pub fn new(range: f32, step: f32) -> Result<OffsetGrid> {
        if !(step > 0.0 && step.is_finite() && range >= step && range.is_finite()) {
            return Err(Error::Usage(format!(
                "offset grid: need 0 < step <= range (got range {range}, step {step})"
            )));
        }
        let half = (range / step).round() as usize;
        if half > 100_000 {
            return Err(Error::Usage(format!(
                "offset grid: {} candidates per class are too many (range {range}, step {step})",
                2 * half + 1
            )));
        }
        Ok(OffsetGrid { step, half })
    }

    /// Candidates.
    pub fn len(&self) -> usize {
        2 * self.half + 1
    }

    /// Whether there are none (never, for a valid grid).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Candidate `j` (0-based): `(j - half) * step`.
    pub fn value(&self, j: usize) -> f32 {
        (j as i64 - self.half as i64) as f32 * self.step
    }
}

/// The confusion matrix at every candidate offset of `class` (index `j`:
/// `grid.value(j)`), the other classes' offsets as in `offsets`; equal to
/// [`PixelScores::confusion`] at each candidate. One pass: with the others
/// fixed, a pixel is labelled `class` exactly for the candidates from some
/// index on (its score rises with the offset), else its best other class.
pub fn offset_sweep(
    scores: &PixelScores,
    offsets: &[f32; NUM_CLASSES],
    class: usize,
    grid: OffsetGrid,
) -> Vec<Confusion> {
    assert!(class < NUM_CLASSES);
    let n = grid.len();
    // counts[truth][other][first]: pixels of `truth` whose best other class
    // is `other` and which turn to `class` from candidate `first` on (n: never).
    let bins = n + 1;
    let histogram = scores
        .log_probs
        .par_chunks(CHUNK * NUM_CLASSES)
        .zip(scores.labels.par_chunks(CHUNK))
        .map(|(chunk, labels)| {
            let mut h = vec![0u64; NUM_CLASSES * NUM_CLASSES * bins];
            for (s, &l) in chunk.chunks_exact(NUM_CLASSES).zip(labels) {
                let mut other = usize::from(class == 0);
                for k in 0..NUM_CLASSES {
                    if k != class && s[k] + offsets[k] > s[other] + offsets[other] {
                        other = k;
                    }
                }
                let rival = s[other] + offsets[other];
                // The same comparison as the arg-max: a tie goes to the lower class.
                let wins = |j: usize| {
                    let own = s[class] + grid.value(j);
                    if class < other { own >= rival } else { own > rival }
                };
                // Estimate the first winning candidate, then settle it exactly.
                let estimate = ((rival - s[class]) / grid.step).ceil() + grid.half as f32;
                let mut first = if estimate.is_finite() {
                    estimate.clamp(0.0, n as f32) as usize
                } else {
                    n
                };
                while first > 0 && wins(first - 1) {
                    first -= 1;
                }
                while first < n && !wins(first) {
                    first += 1;
                }
                h[(l as usize * NUM_CLASSES + other) * bins + first] += 1;
            }
            h
        })
        .reduce(
            || vec![0u64; NUM_CLASSES * NUM_CLASSES * bins],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        );
    let mut out = vec![Confusion::default(); n];
    for truth in 0..NUM_CLASSES {
        for other in (0..NUM_CLASSES).filter(|&k| k != class) {
            let cell = &histogram[(truth * NUM_CLASSES + other) * bins..][..bins];
            let total: u64 = cell.iter().sum();
            let mut turned = 0u64;
            for (j, confusion) in out.iter_mut().enumerate() {
                turned += cell[j];
                confusion.counts[truth][class] += turned;
                confusion.counts[truth][other] += total - turned;
            }
        }
    }
    out
}

/// What [`fit_offsets`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct OffsetFit {
    /// The offset per class.
    pub offsets: [f32; NUM_CLASSES],
    /// Rounds over the classes until none moved (at most the limit).
    pub rounds: usize,
    /// The confusion without the offsets.
    pub before: Confusion,
    /// The confusion with them.
    pub after: Confusion,
}

/// Coordinate ascent on mIoU: for each class in turn, the candidate offset
/// with the highest mIoU given the others (ties: the one nearest 0), taken
/// only if it beats the current mIoU; rounds over the classes until none
/// moves or `max_rounds`. mIoU never falls, and 0 offsets stay 0 where
/// nothing beats them.
pub fn fit_offsets(scores: &PixelScores, grid: OffsetGrid, max_rounds: usize) -> OffsetFit {
    let mut offsets = [0.0f32; NUM_CLASSES];
    let before = scores.confusion(&offsets);
    let mut best_miou = before.miou();
    let mut rounds = 0;
    while rounds < max_rounds {
        rounds += 1;
        let mut moved = false;
        for class in 0..NUM_CLASSES {
            let sweep = offset_sweep(scores, &offsets, class, grid);
            let mut pick: Option<(usize, f64)> = None;
            for (j, confusion) in sweep.iter().enumerate() {
                let miou = confusion.miou();
                let better = match pick {
                    None => true,
                    Some((pj, pm)) => miou > pm || (miou == pm && grid.value(j).abs() < grid.value(pj).abs()),
                };
                if better {
                    pick = Some((j, miou));
                }
            }
            let (j, miou) = pick.expect("the grid has candidates");
            if miou > best_miou && grid.value(j) != offsets[class] {
                offsets[class] = grid.value(j);
                best_miou = miou;
                moved = true;
            }
        }
        if !moved {
            break;
        }
    }
    let after = scores.confusion(&offsets);
    OffsetFit {
        offsets,
        rounds,
        before,
        after,
    }
}

/// What [`calibrate_model`] did.
#[derive(Clone, Debug)]
pub struct CalibrationReport {
    /// The record the calibrated model carries.
    pub record: CalibrationRecord,
    /// The test split without and with the offsets (None: the dataset has
    /// no test samples; the model's test figures are then cleared).
    pub test_before: Option<Confusion>,
    /// The test split with the offsets.
    pub test_after: Option<Confusion>,
    /// The calibrated model.
    pub model: Model,
}

/// Fits class offsets for the model file `model_path` on `split` of `data`
/// (a spread subset of `limit` samples, or all), folds them into the
/// classifier bias, measures the test split with and without them, and
/// returns the calibrated model (its test metrics replaced, its
/// calibration recorded). Progress bars unless `quiet`.
pub fn calibrate_model(
    model_path: &Path,
    task: Task,
    data: &Path,
    split: &str,
    limit: Option<usize>,
    grid: OffsetGrid,
    quiet: bool,
) -> Result<CalibrationReport> {
    let bytes = read_file(model_path)?;
    let mut model = Model::from_bytes_for(model_path, &bytes, task)?;
    let index = SampleIndex::open(data, split, task)?;
    let chosen = picks(index.items.len(), limit).len();
    let progress = sample_progress(chosen, quiet, format!("scoring {split}"));
    let mut scores = PixelScores::default();
    // The figures without offsets, exactly as `viewmap evaluate` counts them.
    let mut before = Confusion::default();
    for_each_prediction(&model, &index, limit, &progress, |s, p| {
        scores.push_sample(p, &s.labels);
        before.add_all(&s.labels, &labels_of(p, s.width * s.height));
    })?;
    progress.finish_and_clear();
    if scores.is_empty() {
        return Err(Error::Usage(format!(
            "{}: the {split} split has no labelled pixels to calibrate on",
            data.display()
        )));
    }
    let fit = fit_offsets(&scores, grid, MAX_ROUNDS);
    drop(scores);

    // A dataset may hold no test split (its figures are then cleared).
    let test = SampleIndex::open(data, "test", task).ok();
    let measure = |model: &Model, what: &str| -> Result<Option<Confusion>> {
        let Some(test) = &test else { return Ok(None) };
        let progress = sample_progress(test.items.len(), quiet, format!("testing {what}"));
        let c = evaluate(model, test, None, &progress)?;
        progress.finish_and_clear();
        Ok(Some(c))
    };
    let test_before = measure(&model, "without offsets")?;

    let previous = model.calibration.take();
    let bias = model
        .network
        .classifier
        .bias
        .as_mut()
        .expect("the classifier has a bias");
    for (b, o) in bias.iter_mut().zip(&fit.offsets) {
        *b += o;
    }
    let total: Vec<f32> = match &previous {
        Some(p) => p.offsets.iter().zip(&fit.offsets).map(|(a, b)| a + b).collect(),
        None => fit.offsets.to_vec(),
    };
    // The fit split with the offsets, measured on the calibrated network
    // itself (the fit's own count, from log-probabilities, can differ from
    // it at float near-ties).
    let progress = sample_progress(chosen, quiet, format!("measuring {split} with offsets"));
    let after = evaluate(&model, &index, limit, &progress)?;
    progress.finish_and_clear();
    let test_after = measure(&model, "with offsets")?;
    match &test_after {
        Some(c) => {
            model.metrics.test_miou = Some(c.miou());
            model.metrics.test_iou = c.iou().to_vec();
        }
        None => {
            model.metrics.test_miou = None;
            model.metrics.test_iou.clear();
        }
    }
    let record = CalibrationRecord {
        offsets: total,
        split: split.to_string(),
        samples: chosen,
        pixels: before.total() as usize,
        dataset_config_hash: index.dataset_config_hash.clone(),
        uncalibrated_sha256: previous
            .as_ref()
            .map_or_else(|| sha256_hex(&bytes), |p| p.uncalibrated_sha256.clone()),
        miou_before: before.miou(),
        miou_after: after.miou(),
        iou_before: before.iou().to_vec(),
        iou_after: after.iou().to_vec(),
        grid_step: grid.step,
        grid_range: grid.half as f32 * grid.step,
        rounds: fit.rounds,
    };
    model.calibration = Some(record.clone());
    record_splits(&mut model, split, test_after.is_some());
    Ok(CalibrationReport {
        record,
        test_before,
        test_after,
        model,
    })
}

/// The calibration's split joins the splits the model has seen, and the
/// test split its evaluations (a file without the record gets one that
/// says what came before is unknown).
fn record_splits(model: &mut Model, split: &str, tested: bool) {
    let splits = model.splits.get_or_insert_with(|| SplitRecord {
        notes: vec!["splits before calibration are not recorded (the file predates the record)".into()],
        ..SplitRecord::default()
    });
    if let Some(&s) = Split::ALL.iter().find(|s| s.name() == split) {
        splits.saw(s);
    }
    if tested {
        splits.evaluated(Split::Test);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    /// Scores with ties and near-ties, so the sweep's threshold search is
    /// exercised at its edges.
    fn random_scores(n: usize, seed: u64) -> PixelScores {
        let mut rng = Rng::new(seed);
        let mut s = PixelScores::default();
        for _ in 0..n {
            let label = (rng.next_u64() % NUM_CLASSES as u64) as u8;
            let mut p = [0f32; NUM_CLASSES];
            for (c, v) in p.iter_mut().enumerate() {
                // Quantised, so exact ties between classes happen.
                *v = ((rng.next_u64() % 40) as f32 * 0.05 + if c as u8 == label { 0.6 } else { 0.0 }).exp();
            }
            let sum: f32 = p.iter().sum();
            let probs: Vec<f32> = p.iter().map(|v| v / sum).collect();
            s.push_sample(&probs, &[label]);
        }
        s
    }

    #[test]
    fn sweep_equals_brute_force_at_every_candidate() {
        let scores = random_scores(3000, 7);
        let grid = OffsetGrid::new(1.0, 0.05).unwrap();
        for class in 0..NUM_CLASSES {
            for offsets in [[0.0, 0.0, 0.0, 0.0], [0.0, 0.3, -0.25, 0.1]] {
                let sweep = offset_sweep(&scores, &offsets, class, grid);
                assert_eq!(sweep.len(), grid.len());
                for (j, got) in sweep.iter().enumerate() {
                    let mut o = offsets;
                    o[class] = grid.value(j);
                    assert_eq!(got, &scores.confusion(&o), "class {class}, candidate {j}");
                }
            }
        }
    }

    #[test]
    fn fit_finds_the_offset_that_undoes_a_known_tilt() {
        // Two well-separated classes whose scores are tilted towards class 1
        // by +1.5: the best offset of class 1 against class 0 is about -1.5
        // and the fit makes the labelling perfect.
        let mut rng = Rng::new(3);
        let mut s = PixelScores::default();
        for _ in 0..4000 {
            let label = (rng.next_u64() % 2) as u8;
            let margin = 0.2 + (rng.next_u64() % 100) as f32 * 0.02;
            let l0 = if label == 0 { margin } else { -margin };
            let logits = [l0, 1.5, -30.0, -30.0];
            let m = logits.iter().cloned().fold(f32::MIN, f32::max);
            let e: Vec<f32> = logits.iter().map(|l| (l - m).exp()).collect();
            let sum: f32 = e.iter().sum();
            let probs: Vec<f32> = e.iter().map(|v| v / sum).collect();
            s.push_sample(&probs, &[label]);
        }
        let grid = OffsetGrid::new(3.0, 0.01).unwrap();
        let fit = fit_offsets(&s, grid, 8);
        assert!(fit.before.miou() < 0.8, "the tilt must hurt: {}", fit.before.miou());
        assert!(fit.after.accuracy() == 1.0, "accuracy {}", fit.after.accuracy());
        let relative = fit.offsets[1] - fit.offsets[0];
        assert!((-1.7..=-1.3).contains(&relative), "offsets {:?}", fit.offsets);
        assert_eq!(fit.after, s.confusion(&fit.offsets));
    }

    #[test]
    fn fit_never_lowers_miou_and_keeps_zero_when_nothing_helps() {
        let scores = random_scores(2000, 11);
        let grid = OffsetGrid::new(2.0, 0.05).unwrap();
        let fit = fit_offsets(&scores, grid, 8);
        assert!(fit.after.miou() >= fit.before.miou());
        // Perfectly separated scores: every offset near 0 is as good, so the
        // fit keeps 0.
        let mut s = PixelScores::default();
        for label in 0..NUM_CLASSES as u8 {
            let mut p = vec![0.01f32; NUM_CLASSES];
            p[label as usize] = 0.97;
            s.push_sample(&p, &[label]);
        }
        let fit = fit_offsets(&s, grid, 8);
        assert_eq!(fit.offsets, [0.0; NUM_CLASSES]);
        assert_eq!(fit.rounds, 1);
    }

    #[test]
    fn unlabelled_pixels_are_left_out_and_bad_grids_refused() {
        let mut s = PixelScores::default();
        let probs = [0.7, 0.1, 0.3, 0.2, 0.0, 0.3, 0.0, 0.4];
        s.push_sample(&probs, &[1, 255]);
        assert_eq!(s.len(), 1);
        assert_eq!(s.log_probs.len(), NUM_CLASSES);
        assert_eq!(s.log_probs[2], MIN_PROB.ln());
        assert_eq!(s.log_probs[0], 0.7f32.ln());
        assert!(OffsetGrid::new(1.0, 0.0).is_err());
        assert!(OffsetGrid::new(0.01, 0.05).is_err());
        assert!(OffsetGrid::new(f32::NAN, 0.05).is_err());
        let g = OffsetGrid::new(1.0, 0.1).unwrap();
        assert_eq!(g.len(), 21);
        assert_eq!(g.value(10), 0.0);
        assert_eq!(g.value(0), -1.0);
    }
}
