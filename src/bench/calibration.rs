//! Calibration of a method's per-vertex class probabilities: reliability
//! bins on the top-class probability of the observed vertices and the
//! expected calibration error (ECE) over them.
//!
//! The bench measures it on each scene's final map, for the view-based
//! fused posterior, the map network's probabilities and the hybrid's
//! posterior, because the hybrid's combination rests on how far each
//! method's probabilities can be trusted: the view-based posterior
//! multiplies frames that see nearly the same image as if they were
//! independent measurements.

use serde::{Deserialize, Serialize};

use super::runner::SceneResult;
use super::stats::Estimate;
use crate::classes::NUM_CLASSES;

/// Equal-width bins on the top-class probability over [0, 1].
pub const CALIBRATION_BINS: usize = 15;

/// Reliability bins of one method: per bin, how many vertices, the sum
/// of their top-class probabilities, and how many were labelled right.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reliability {
    /// Vertices per bin.
    pub count: Vec<u64>,
    /// Sum of the top-class probabilities per bin.
    pub confidence_sum: Vec<f64>,
    /// Vertices labelled right per bin.
    pub correct: Vec<u64>,
}

impl Default for Reliability {
    fn default() -> Reliability {
        Reliability {
            count: vec![0; CALIBRATION_BINS],
            confidence_sum: vec![0.0; CALIBRATION_BINS],
            correct: vec![0; CALIBRATION_BINS],
        }
    }
}

/// One bin of a reliability diagram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bin {
    /// Its lower and upper edge.
    pub range: [f64; 2],
    /// Vertices in it.
    pub count: u64,
    /// Their mean top-class probability (None when empty).
    pub confidence: Option<f64>,
    /// Their share labelled right (None when empty).
    pub accuracy: Option<f64>,
}

/// The bin of a top-class probability (1 falls in the last bin).
fn bin_of(confidence: f32) -> usize {
    ((confidence.clamp(0.0, 1.0) as f64 * CALIBRATION_BINS as f64) as usize).min(CALIBRATION_BINS - 1)
}

impl Reliability {
    /// Adds one vertex: its top-class probability and whether its label was right.
    pub fn add(&mut self, confidence: f32, correct: bool) {
        let b = bin_of(confidence);
        self.count[b] += 1;
        self.confidence_sum[b] += f64::from(confidence);
        self.correct[b] += u64::from(correct);
    }

    /// Adds a map's observed vertices: `probs` is (C, rows, cols), `labels`
    /// the method's labels (its arg-max), `truth` the ground truth. Vertices
    /// with a non-finite probability (not labelled) are left out.
    pub fn add_map(&mut self, probs: &[f32], labels: &[u8], truth: &[u8], observed: &[bool]) {
        let n = truth.len();
        debug_assert_eq!(probs.len(), n * NUM_CLASSES);
        for v in (0..n).filter(|&v| observed[v]) {
            let p: [f32; NUM_CLASSES] = std::array::from_fn(|c| probs[c * n + v]);
            if p.iter().all(|x| x.is_finite()) {
                self.add(p.into_iter().fold(0.0, f32::max), labels[v] == truth[v]);
            }
        }
    }

    /// Pools another method's bins into these (scenes, pairs).
    pub fn merge(&mut self, other: &Reliability) {
        for b in 0..CALIBRATION_BINS {
            self.count[b] += other.count[b];
            self.confidence_sum[b] += other.confidence_sum[b];
            self.correct[b] += other.correct[b];
        }
    }

    /// Vertices in all bins.
    pub fn total(&self) -> u64 {
        self.count.iter().sum()
    }

    /// The expected calibration error: the count-weighted mean over the
    /// bins of |accuracy − mean confidence| (empty bins weigh nothing);
    /// None without vertices.
    pub fn ece(&self) -> Option<f64> {
        let total = self.total();
        (total > 0).then(|| {
            (0..CALIBRATION_BINS)
                .filter(|&b| self.count[b] > 0)
                .map(|b| (self.correct[b] as f64 - self.confidence_sum[b]).abs())
                .sum::<f64>()
                / total as f64
        })
    }

    /// The bins for a reliability diagram.
    pub fn bins(&self) -> Vec<Bin> {
        (0..CALIBRATION_BINS)
            .map(|b| {
                let n = self.count[b];
                let share = |x: f64| (n > 0).then(|| x / n as f64);
                Bin {
                    range: [b as f64, b as f64 + 1.0].map(|e| e / CALIBRATION_BINS as f64),
                    count: n,
                    confidence: share(self.confidence_sum[b]),
                    accuracy: share(self.correct[b] as f64),
                }
            })
            .collect()
    }
}

/// Each method's reliability bins on one scene's final map.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneCalibration {
    /// The view-based fused posterior.
    pub view: Reliability,
    /// The map network's sliding-window probabilities.
    pub map_window: Reliability,
    /// The map network's tiled probabilities (when the protocol runs them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_tiled: Option<Reliability>,
    /// The hybrid's posterior (view-based plus the latest map pass).
    pub hybrid: Reliability,
}

/// Each method's calibration over the scenes of a run's pairs
/// (results.json's `calibration_ece`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationEce {
    /// Equal-width bins on the top-class probability.
    pub bins: usize,
    /// ECE of the view-based posterior, observed vertices pooled over scenes.
    pub view: Option<f64>,
    /// ECE of the map network's window probabilities, likewise.
    pub map_window: Option<f64>,
    /// ECE of the map network's tiled probabilities, likewise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_tiled: Option<f64>,
    /// ECE of the hybrid's posterior, likewise.
    pub hybrid: Option<f64>,
    /// The mean over scenes of each scene's own ECE, with its interval.
    pub per_scene: PerSceneEce,
    /// The pooled bins (the report's reliability diagram).
    pub reliability: SceneCalibration,
}

/// The mean per-scene ECE of each method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerSceneEce {
    /// View-based.
    pub view: Estimate,
    /// Map-based (window).
    pub map_window: Estimate,
    /// Map-based (tiled).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_tiled: Option<Estimate>,
    /// The hybrid.
    pub hybrid: Estimate,
}

/// A method's bins in a scene's calibration.
type BinsOf = fn(&SceneCalibration) -> Option<&Reliability>;

/// The calibration over every scene of every pair in `runs`; `estimate`
/// gives the mean and interval of per-(pair, scene) values (over scenes,
/// or seeds and scenes), tagged for its bootstrap stream. None when a
/// scene has no bins (a result written before they were measured).
pub fn calibration_over(
    runs: &[&[SceneResult]],
    estimate: impl Fn(&[Vec<f64>], u64) -> Estimate,
) -> Option<CalibrationEce> {
    let scenes: Vec<Vec<&SceneCalibration>> = runs
        .iter()
        .map(|r| r.iter().map(|s| s.calibration.as_ref()).collect::<Option<Vec<_>>>())
        .collect::<Option<Vec<_>>>()?;
    let pooled = |of: BinsOf| -> Option<Reliability> {
        let mut all = Reliability::default();
        for c in scenes.iter().flatten() {
            all.merge(of(c)?);
        }
        Some(all)
    };
    let per_scene = |of: BinsOf, tag: u64| -> Option<Estimate> {
        let values: Option<Vec<Vec<f64>>> = scenes
            .iter()
            .map(|r| r.iter().map(|c| of(c).map(|b| b.ece().unwrap_or(f64::NAN))).collect())
            .collect();
        Some(estimate(&values?, tag))
    };
    let (view, window, hybrid): (BinsOf, BinsOf, BinsOf) =
        (|c| Some(&c.view), |c| Some(&c.map_window), |c| Some(&c.hybrid));
    let tiled: BinsOf = |c| c.map_tiled.as_ref();
    let reliability = SceneCalibration {
        view: pooled(view)?,
        map_window: pooled(window)?,
        map_tiled: pooled(tiled),
        hybrid: pooled(hybrid)?,
    };
    Some(CalibrationEce {
        bins: CALIBRATION_BINS,
        view: reliability.view.ece(),
        map_window: reliability.map_window.ece(),
        map_tiled: reliability.map_tiled.as_ref().and_then(Reliability::ece),
        hybrid: reliability.hybrid.ece(),
        per_scene: PerSceneEce {
            view: per_scene(view, 41)?,
            map_window: per_scene(window, 42)?,
            map_tiled: per_scene(tiled, 43),
            hybrid: per_scene(hybrid, 44)?,
        },
        reliability,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ECE by hand: 3 vertices at 0.95 (2 right) and 1 at 0.5 (wrong), the
    /// other 13 bins empty: (|2 − 2.85| + |0 − 0.5|) / 4 = 0.3375.
    #[test]
    fn ece_matches_a_hand_computed_example_with_empty_bins() {
        let mut r = Reliability::default();
        for (c, ok) in [(0.95, true), (0.95, true), (0.95, false), (0.5, false)] {
            r.add(c, ok);
        }
        assert_eq!(r.count.iter().filter(|&&n| n > 0).count(), 2);
        assert_eq!(r.count[14], 3, "0.95 is in the last bin [14/15, 1]");
        assert_eq!(r.count[7], 1, "0.5 is in [7/15, 8/15)");
        let ece = r.ece().unwrap();
        assert!((ece - 0.3375).abs() < 1e-6, "{ece}");
        let bins = r.bins();
        assert_eq!(bins[0].accuracy, None);
        assert!((bins[14].accuracy.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(Reliability::default().ece(), None);
    }

    /// A perfectly calibrated bin gives 0; merging two scenes pools counts.
    #[test]
    fn merged_scenes_pool_their_bins() {
        let mut a = Reliability::default();
        a.add(1.0, true);
        let mut b = Reliability::default();
        b.add(0.5, true);
        b.add(0.5, false);
        assert_eq!(a.ece(), Some(0.0));
        assert_eq!(b.ece(), Some(0.0));
        a.merge(&b);
        assert_eq!(a.total(), 3);
        assert_eq!(a.ece(), Some(0.0));
    }

    /// A map's observed vertices enter with their top-class probability;
    /// unobserved and unlabelled (NaN) vertices do not.
    #[test]
    fn a_map_adds_its_observed_labelled_vertices() {
        // 3 vertices, (C, n) layout.
        let mut probs = vec![0.0f32; 3 * NUM_CLASSES];
        probs[0] = 0.7; // vertex 0, class 0
        probs[3 + 1] = 0.9; // vertex 1, class 1
        probs[2] = f32::NAN; // vertex 2 not labelled
        let labels = [0u8, 1, 0];
        let truth = [0u8, 2, 0];
        let mut r = Reliability::default();
        r.add_map(&probs, &labels, &truth, &[true, true, true]);
        assert_eq!(r.total(), 2);
        assert_eq!(r.correct.iter().sum::<u64>(), 1);
        let mut unobserved = Reliability::default();
        unobserved.add_map(&probs, &labels, &truth, &[false, true, false]);
        assert_eq!(unobserved.total(), 1);
    }
}
