//! Statistics of the comparison: means with 95 % percentile-bootstrap
//! intervals over scenes (or scene x noise seed), paired differences, and
//! percentiles of timings. The bootstrap draws from a seeded stream, so
//! the same numbers give the same intervals on every machine.

use serde::{Deserialize, Serialize};

use crate::random::Rng;

/// A mean with its 95 % bootstrap interval over `n` samples.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The mean.
    pub mean: f64,
    /// Its 95 % interval.
    pub ci: [f64; 2],
    /// Values in the mean.
    pub n: usize,
}

/// Mean of the values (None when empty).
pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// The `p`-quantile (0..=1) by linear interpolation between order
/// statistics (numpy's default); None when empty.
pub fn quantile(values: &[f64], p: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = p.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    Some(v[lo] + (v[hi] - v[lo]) * (pos - lo as f64))
}

/// Mean and 95 % percentile-bootstrap interval of the mean, from
/// `resamples` resamples drawn with `seed`. One sample gives a point
/// interval; none gives None.
pub fn bootstrap(values: &[f64], resamples: u32, seed: u64) -> Option<Estimate> {
    let m = mean(values)?;
    let n = values.len();
    if n == 1 {
        return Some(Estimate { mean: m, ci: [m, m], n });
    }
    let mut rng = Rng::derived(seed, "bootstrap", n as u64);
    let means: Vec<f64> = (0..resamples.max(1))
        .map(|_| (0..n).map(|_| values[rng.below(n as u64) as usize]).sum::<f64>() / n as f64)
        .collect();
    Some(Estimate {
        mean: m,
        ci: [quantile(&means, 0.025)?, quantile(&means, 0.975)?],
        n,
    })
}

/// Mean difference a − b over paired samples with its bootstrap interval
/// (pairs resampled together).
pub fn paired_difference(a: &[f64], b: &[f64], resamples: u32, seed: u64) -> Option<Estimate> {
    assert_eq!(a.len(), b.len(), "paired samples");
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    bootstrap(&d, resamples, seed)
}

/// How an interval of a difference reads: above zero, below, or across.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sign {
    /// The interval lies above zero.
    Positive,
    /// The interval lies below zero.
    Negative,
    /// The interval contains zero.
    Unclear,
}

impl Estimate {
    /// Whether the interval excludes zero, and on which side.
    pub fn sign(&self) -> Sign {
        if self.ci[0] > 0.0 {
            Sign::Positive
        } else if self.ci[1] < 0.0 {
            Sign::Negative
        } else {
            Sign::Unclear
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy() {
        // numpy.quantile([3, 1, 4, 1, 5], [0, 0.5, 0.9, 1]) = [1, 3, 4.6, 5]
        let v = [3.0, 1.0, 4.0, 1.0, 5.0];
        assert_eq!(quantile(&v, 0.0), Some(1.0));
        assert_eq!(quantile(&v, 0.5), Some(3.0));
        assert!((quantile(&v, 0.9).unwrap() - 4.6).abs() < 1e-12);
        assert_eq!(quantile(&v, 1.0), Some(5.0));
        assert_eq!(quantile(&[], 0.5), None);
    }

    #[test]
    fn bootstrap_interval_brackets_the_mean_and_is_reproducible() {
        let v = [0.80, 0.85, 0.90, 0.95, 0.88, 0.91];
        let e = bootstrap(&v, 4000, 7).unwrap();
        assert!((e.mean - 0.881_666_666_666_666_7).abs() < 1e-12);
        assert!(e.ci[0] < e.mean && e.mean < e.ci[1]);
        // Never wider than the data, and narrower than it.
        assert!(e.ci[0] >= 0.80 && e.ci[1] <= 0.95);
        assert!(e.ci[1] - e.ci[0] < 0.15);
        // The standard error is sd / sqrt(n) = 0.0485 / 2.449 = 0.0198 (population
        // sd); a 95 % interval is about +-1.96 of it.
        let half = (e.ci[1] - e.ci[0]) / 2.0;
        assert!((half - 1.96 * 0.0198).abs() < 0.01, "{half}");
        assert_eq!(bootstrap(&v, 4000, 7), Some(e));
        assert_eq!(bootstrap(&[0.5], 100, 0).unwrap().ci, [0.5, 0.5]);
        assert_eq!(bootstrap(&[], 100, 0), None);
    }

    #[test]
    fn paired_difference_by_hand() {
        // Differences 0.1, 0.2, 0.3: mean 0.2; a constant shift has a point interval.
        let a = [0.6, 0.7, 0.8];
        let b = [0.5, 0.5, 0.5];
        let d = paired_difference(&a, &b, 2000, 1).unwrap();
        assert!((d.mean - 0.2).abs() < 1e-12);
        assert!(d.ci[0] >= 0.1 - 1e-12 && d.ci[1] <= 0.3 + 1e-12);
        assert_eq!(d.sign(), Sign::Positive);
        let c = paired_difference(&[0.6, 0.6], &[0.5, 0.5], 100, 1).unwrap();
        assert!((c.ci[0] - 0.1).abs() < 1e-12 && (c.ci[1] - 0.1).abs() < 1e-12);
        let mixed = paired_difference(&[0.6, 0.4], &[0.5, 0.5], 2000, 1).unwrap();
        assert_eq!(mixed.sign(), Sign::Unclear);
        assert_eq!(paired_difference(&b, &a, 2000, 1).unwrap().sign(), Sign::Negative);
    }
}
