//! Metrics (docs/conventions.md): one confusion matrix pooled over everything
//! evaluated, label 255 ignored in the ground truth, IoU = TP / (TP + FP +
//! FN) per class, mIoU over the classes present in the ground truth or the
//! prediction; a prediction of 255 (unobserved) counts as wrong. Also
//! height-error statistics.

use serde::{Deserialize, Serialize};

use crate::classes::{NO_LABEL, NUM_CLASSES};

/// Confusion counts: rows ground truth, columns prediction (last column:
/// predicted 255 / unobserved).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Confusion {
    /// `counts[truth][prediction]`, the last column for prediction 255.
    pub counts: [[u64; NUM_CLASSES + 1]; NUM_CLASSES],
}

impl Confusion {
    /// Counts one pixel (truth 255 is ignored).
    pub fn add(&mut self, truth: u8, prediction: u8) {
        if (truth as usize) >= NUM_CLASSES {
            return; // unlabelled ground truth is ignored
        }
        let p = if (prediction as usize) < NUM_CLASSES {
            prediction as usize
        } else {
            NUM_CLASSES
        };
        self.counts[truth as usize][p] += 1;
    }

    /// Counts every pixel of two label images.
    pub fn add_all(&mut self, truth: &[u8], prediction: &[u8]) {
        for (&t, &p) in truth.iter().zip(prediction) {
            self.add(t, p);
        }
    }

    /// Adds only where `mask` is true.
    pub fn add_masked(&mut self, truth: &[u8], prediction: &[u8], mask: &[bool]) {
        for ((&t, &p), &m) in truth.iter().zip(prediction).zip(mask) {
            if m {
                self.add(t, p);
            }
        }
    }

    /// Adds another matrix's counts.
    pub fn merge(&mut self, other: &Confusion) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
    }

    /// Pixels counted.
    pub fn total(&self) -> u64 {
        self.counts.iter().flatten().sum()
    }

    /// IoU per class; None for classes absent from truth and prediction.
    pub fn iou(&self) -> [Option<f64>; NUM_CLASSES] {
        std::array::from_fn(|c| {
            let tp = self.counts[c][c];
            let fn_: u64 = self.counts[c].iter().sum::<u64>() - tp;
            let fp: u64 = (0..NUM_CLASSES).filter(|&t| t != c).map(|t| self.counts[t][c]).sum();
            let denom = tp + fp + fn_;
            (denom > 0).then(|| tp as f64 / denom as f64)
        })
    }

    /// Precision per class, TP / (TP + FP); None for a class never predicted
    /// on labelled ground truth.
    pub fn precision(&self) -> [Option<f64>; NUM_CLASSES] {
        std::array::from_fn(|c| {
            let predicted: u64 = (0..NUM_CLASSES).map(|t| self.counts[t][c]).sum();
            (predicted > 0).then(|| self.counts[c][c] as f64 / predicted as f64)
        })
    }

    /// Recall per class, TP / (TP + FN) (a prediction of 255 counts as
    /// missed); None for a class absent from the ground truth.
    pub fn recall(&self) -> [Option<f64>; NUM_CLASSES] {
        std::array::from_fn(|c| {
            let truth: u64 = self.counts[c].iter().sum();
            (truth > 0).then(|| self.counts[c][c] as f64 / truth as f64)
        })
    }

    /// Mean IoU over the classes present in truth or prediction.
    pub fn miou(&self) -> f64 {
        let ious: Vec<f64> = self.iou().iter().flatten().copied().collect();
        if ious.is_empty() {
            return 0.0;
        }
        ious.iter().sum::<f64>() / ious.len() as f64
    }

    /// Mean IoU over the classes present in the ground truth (0 when none
    /// is): the per-scene score of the benchmark. A class absent from a
    /// scene would otherwise enter with IoU 0 from a single false vertex
    /// (or not at all without one); its false positives still count, as
    /// misses of the true class.
    pub fn miou_present(&self) -> f64 {
        let iou = self.iou();
        let present: Vec<f64> = (0..NUM_CLASSES)
            .filter(|&c| self.counts[c].iter().sum::<u64>() > 0)
            .filter_map(|c| iou[c])
            .collect();
        if present.is_empty() {
            return 0.0;
        }
        present.iter().sum::<f64>() / present.len() as f64
    }

    /// Fraction of labelled ground truth predicted correctly.
    pub fn accuracy(&self) -> f64 {
        let total = self.total();
        if total == 0 {
            return 0.0;
        }
        (0..NUM_CLASSES).map(|c| self.counts[c][c]).sum::<u64>() as f64 / total as f64
    }
}

/// Height error statistics over the vertices compared.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HeightErrors {
    /// Vertices compared.
    pub count: usize,
    /// Root-mean-square error (metres).
    pub rmse_m: f64,
    /// Median absolute error (metres).
    pub median_abs_m: f64,
    /// Mean absolute error (metres).
    pub mean_abs_m: f64,
    /// Largest absolute error (metres).
    pub max_abs_m: f64,
}

/// Errors of `estimate` against `truth` where both are finite and `mask`.
pub fn height_errors(estimate: &[f32], truth: &[f32], mask: Option<&[bool]>) -> HeightErrors {
    let mut abs: Vec<f64> = estimate
        .iter()
        .zip(truth)
        .enumerate()
        .filter(|(i, (e, t))| e.is_finite() && t.is_finite() && mask.is_none_or(|m| m[*i]))
        .map(|(_, (e, t))| f64::from(e - t).abs())
        .collect();
    if abs.is_empty() {
        return HeightErrors::default();
    }
    let n = abs.len();
    let rmse = (abs.iter().map(|a| a * a).sum::<f64>() / n as f64).sqrt();
    let mean = abs.iter().sum::<f64>() / n as f64;
    let max = abs.iter().copied().fold(0.0, f64::max);
    abs.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
    let median = if n % 2 == 1 {
        abs[n / 2]
    } else {
        0.5 * (abs[n / 2 - 1] + abs[n / 2])
    };
    HeightErrors {
        count: n,
        rmse_m: rmse,
        median_abs_m: median,
        mean_abs_m: mean,
        max_abs_m: max,
    }
}

/// Vertices farther than `radius` cells (Chebyshev) from any ground-truth
/// label change.
pub fn away_from_label_boundaries(labels: &[u8], rows: usize, cols: usize, radius: usize) -> Vec<bool> {
    // Mark boundary vertices, then dilate with a separable max filter.
    let mut boundary = vec![false; labels.len()];
    for r in 0..rows {
        for c in 0..cols {
            let l = labels[r * cols + c];
            let right = c + 1 < cols && labels[r * cols + c + 1] != l;
            let down = r + 1 < rows && labels[(r + 1) * cols + c] != l;
            if right {
                boundary[r * cols + c] = true;
                boundary[r * cols + c + 1] = true;
            }
            if down {
                boundary[r * cols + c] = true;
                boundary[(r + 1) * cols + c] = true;
            }
        }
    }
    let dilate = |src: &[bool], horizontal: bool| -> Vec<bool> {
        let mut out = vec![false; src.len()];
        for r in 0..rows {
            for c in 0..cols {
                if !src[r * cols + c] {
                    continue;
                }
                let (lo, hi) = if horizontal {
                    (c.saturating_sub(radius), (c + radius).min(cols - 1))
                } else {
                    (r.saturating_sub(radius), (r + radius).min(rows - 1))
                };
                for k in lo..=hi {
                    let i = if horizontal { r * cols + k } else { k * cols + c };
                    out[i] = true;
                }
            }
        }
        out
    };
    let near = dilate(&dilate(&boundary, true), false);
    near.iter().zip(labels).map(|(&n, &l)| !n && l != NO_LABEL).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn miou_by_hand() {
        let mut c = Confusion::default();
        // truth:      0 0 0 1 1 2 255
        // prediction: 0 0 1 1 255 2 3
        c.add_all(&[0, 0, 0, 1, 1, 2, 255], &[0, 0, 1, 1, 255, 2, 3]);
        let iou = c.iou();
        assert_eq!(iou[0], Some(2.0 / 3.0)); // tp 2, fn 1
        assert_eq!(iou[1], Some(1.0 / 3.0)); // tp 1, fp 1, fn 1 (unobserved)
        assert_eq!(iou[2], Some(1.0));
        assert_eq!(iou[3], None); // 255 truth ignored, so 3 never predicted on labelled truth
        assert!((c.miou() - (2.0 / 3.0 + 1.0 / 3.0 + 1.0) / 3.0).abs() < 1e-12);
        assert!((c.accuracy() - 4.0 / 6.0).abs() < 1e-12);
        // Precision: class 0 predicted twice, both right; class 1 predicted
        // twice (one truth 0); class 3 never on labelled truth.
        assert_eq!(c.precision(), [Some(1.0), Some(0.5), Some(1.0), None]);
        // Recall: class 0 2 of 3; class 1 1 of 2 (the other unobserved).
        assert_eq!(c.recall(), [Some(2.0 / 3.0), Some(0.5), Some(1.0), None]);
    }

    #[test]
    fn height_stats_and_boundaries() {
        let e = height_errors(&[0.0, 0.1, f32::NAN, 0.3], &[0.0, 0.0, 0.0, 0.0], None);
        assert_eq!(e.count, 3);
        assert!((e.median_abs_m - 0.1).abs() < 1e-7);
        assert!((e.rmse_m - ((0.01 + 0.09) / 3.0f64).sqrt()).abs() < 1e-6);
        let labels = [0u8, 0, 0, 0, 0, 0, 0, 1, 1, 1];
        let away = away_from_label_boundaries(&labels, 1, 10, 2);
        assert_eq!(
            away,
            vec![true, true, true, true, false, false, false, false, false, false]
        );
        let away1 = away_from_label_boundaries(&labels, 1, 10, 1);
        assert_eq!(
            away1,
            vec![true, true, true, true, true, false, false, false, false, true]
        );
    }
}
