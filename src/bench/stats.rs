//! Statistics of the comparison: means with 95 % percentile-bootstrap
//! intervals over scenes, over scenes as clusters (a scene with all its
//! noise seeds), and over training seeds and scenes together (the
//! two-level bootstrap of matched network pairs); paired differences;
//! percentiles of timings. The bootstrap draws from a seeded stream, so the
//! same numbers give the same intervals on every machine.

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
    /// Where the interval resamples groups of values rather than values:
    /// how many groups (scenes of a cluster bootstrap; None otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clusters: Option<usize>,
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
        return Some(Estimate {
            mean: m,
            ci: [m, m],
            n,
            clusters: None,
        });
    }
    let mut rng = Rng::derived(seed, "bootstrap", n as u64);
    let means: Vec<f64> = (0..resamples.max(1))
        .map(|_| (0..n).map(|_| values[rng.below(n as u64) as usize]).sum::<f64>() / n as f64)
        .collect();
    Some(Estimate {
        mean: m,
        ci: [quantile(&means, 0.025)?, quantile(&means, 0.975)?],
        n,
        clusters: None,
    })
}

/// Mean of every value and its 95 % interval from resampling whole
/// clusters (a scene with all its noise seeds: the seeds of one scene are
/// not independent samples). The mean of a resample pools the values of
/// its clusters. One cluster gives a point interval; none gives None.
pub fn cluster_bootstrap(clusters: &[Vec<f64>], resamples: u32, seed: u64) -> Option<Estimate> {
    let clusters: Vec<&Vec<f64>> = clusters.iter().filter(|c| !c.is_empty()).collect();
    let values: Vec<f64> = clusters.iter().flat_map(|c| c.iter().copied()).collect();
    let m = mean(&values)?;
    let k = clusters.len();
    let ci = if k == 1 {
        [m, m]
    } else {
        let sums: Vec<(f64, usize)> = clusters.iter().map(|c| (c.iter().sum(), c.len())).collect();
        let mut rng = Rng::derived(seed, "cluster bootstrap", k as u64);
        let means: Vec<f64> = (0..resamples.max(1))
            .map(|_| {
                let (mut sum, mut count) = (0.0, 0);
                for _ in 0..k {
                    let (s, c) = sums[rng.below(k as u64) as usize];
                    sum += s;
                    count += c;
                }
                sum / count as f64
            })
            .collect();
        [quantile(&means, 0.025)?, quantile(&means, 0.975)?]
    };
    Some(Estimate {
        mean: m,
        ci,
        n: values.len(),
        clusters: Some(k),
    })
}

/// The means of a two-level bootstrap of `values[pair][scene]` (every pair
/// scored on the same scenes): each resample draws pairs with
/// replacement, then scenes with replacement, and averages the drawn
/// pairs over the drawn scenes. The scenes are drawn once per resample and
/// shared by its pairs, since every pair ran on the same scenes (a hard
/// scene is hard for every pair); the pairs' training seeds vary apart.
fn two_level_means(values: &[Vec<f64>], resamples: u32, seed: u64) -> Vec<f64> {
    let (p, s) = (values.len(), values[0].len());
    let mut rng = Rng::derived(seed, "two-level bootstrap", (p * s) as u64);
    let (mut pairs, mut scenes) = (vec![0usize; p], vec![0usize; s]);
    (0..resamples.max(1))
        .map(|_| {
            pairs.iter_mut().for_each(|i| *i = rng.below(p as u64) as usize);
            scenes.iter_mut().for_each(|j| *j = rng.below(s as u64) as usize);
            let sum: f64 = pairs
                .iter()
                .map(|&i| scenes.iter().map(|&j| values[i][j]).sum::<f64>())
                .sum();
            sum / (p * s) as f64
        })
        .collect()
}

/// Mean over matched pairs and scenes of `values[pair][scene]`, with the
/// 95 % interval of the two-level bootstrap (pairs, then scenes): the
/// interval over training seeds and scenes together. Every pair must have
/// the same scenes; None when there is no value.
pub fn two_level_bootstrap(values: &[Vec<f64>], resamples: u32, seed: u64) -> Option<Estimate> {
    let s = values.first()?.len();
    assert!(
        values.iter().all(|v| v.len() == s),
        "every pair is scored on the same scenes"
    );
    let all: Vec<f64> = values.iter().flatten().copied().collect();
    let m = mean(&all)?;
    let means = two_level_means(values, resamples, seed);
    Some(Estimate {
        mean: m,
        ci: [quantile(&means, 0.025)?, quantile(&means, 0.975)?],
        n: all.len(),
        clusters: None,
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
    /// Clusters [0.1, 0.3] and [0.5]: the pooled mean is 0.3; resamples of
    /// two clusters are AA (0.2, p 1/4), AB or BA (0.3, p 1/2), BB (0.5,
    /// p 1/4), so the interval runs from 0.2 to 0.5.
    #[test]
    fn cluster_bootstrap_by_hand() {
        let e = cluster_bootstrap(&[vec![0.1, 0.3], vec![0.5]], 4000, 3).unwrap();
        assert!((e.mean - 0.3).abs() < 1e-12);
        assert_eq!((e.n, e.clusters), (3, Some(2)));
        assert!((e.ci[0] - 0.2).abs() < 1e-12 && (e.ci[1] - 0.5).abs() < 1e-12, "{e:?}");
        // The seeds of one scene are not independent: a value-level
        // bootstrap of [0.1, 0.3, 0.5] reaches 0.1, the cluster one cannot.
        assert!(bootstrap(&[0.1, 0.3, 0.5], 4000, 3).unwrap().ci[0] < 0.2 - 1e-9);
        let one = cluster_bootstrap(&[vec![0.4, 0.6], vec![]], 100, 0).unwrap();
        assert_eq!((one.ci, one.clusters), ([0.5, 0.5], Some(1)));
        assert_eq!(cluster_bootstrap(&[vec![]], 100, 0), None);
    }

    /// Two pairs on one scene, 0.1 and 0.3: resamples average 0.1, 0.2 or
    /// 0.3 with p 1/4, 1/2, 1/4; one pair on scenes 0.1 and 0.3 the same.
    #[test]
    fn two_level_bootstrap_by_hand() {
        for values in [vec![vec![0.1], vec![0.3]], vec![vec![0.1, 0.3]]] {
            let e = two_level_bootstrap(&values, 4000, 5).unwrap();
            assert!((e.mean - 0.2).abs() < 1e-12);
            assert!((e.ci[0] - 0.1).abs() < 1e-12 && (e.ci[1] - 0.3).abs() < 1e-12, "{e:?}");
            let means = two_level_means(&values, 4000, 5);
            let middle = means.iter().filter(|m| (*m - 0.2).abs() < 1e-12).count() as f64 / 4000.0;
            assert!((middle - 0.5).abs() < 0.03, "{middle}");
        }
        assert_eq!(two_level_bootstrap(&[], 10, 0), None);
    }

    /// y = mu + a_pair + b_scene + e with normal a, b, e: the mean over P
    /// pairs and S scenes has variance sa^2 / P + sb^2 / S + se^2 / (P S).
    /// The two-level bootstrap's variance, averaged over data sets drawn
    /// from the model, is that variance with the plug-in estimates' known
    /// bias; it is within 20 % of the analytic one, and resampling scenes
    /// alone misses the pairs' share.
    #[test]
    fn two_level_bootstrap_matches_the_variance_of_a_two_level_normal_model() {
        let (p, s, sa, sb, se) = (8usize, 27usize, 0.03, 0.05, 0.005);
        let analytic = sa * sa / p as f64 + sb * sb / s as f64 + se * se / (p * s) as f64;
        let mut rng = Rng::new(11);
        let mut normal = || {
            let (u, v) = (rng.uniform(1e-12, 1.0), rng.uniform(0.0, 1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let (mut boot_var, mut scene_only_var, data_sets) = (0.0, 0.0, 200);
        for d in 0..data_sets {
            let a: Vec<f64> = (0..p).map(|_| sa * normal()).collect();
            let b: Vec<f64> = (0..s).map(|_| sb * normal()).collect();
            let values: Vec<Vec<f64>> = (0..p)
                .map(|i| (0..s).map(|j| 0.9 + a[i] + b[j] + se * normal()).collect())
                .collect();
            let means = two_level_means(&values, 400, d);
            let m = mean(&means).unwrap();
            boot_var += means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / means.len() as f64;
            // Scenes alone (the pairs' average per scene resampled).
            let per_scene: Vec<f64> = (0..s)
                .map(|j| (0..p).map(|i| values[i][j]).sum::<f64>() / p as f64)
                .collect();
            let e = bootstrap(&per_scene, 400, d).unwrap();
            scene_only_var += ((e.ci[1] - e.ci[0]) / 3.92).powi(2);
        }
        let (boot_var, scene_only_var) = (boot_var / data_sets as f64, scene_only_var / data_sets as f64);
        // The bootstrap's plug-in variances are biased low by (P-1)/P and
        // (S-1)/S; the noise enters through the pair means, the scene
        // means and the interaction (about 3 se^2 / (P S) in all).
        let (pf, sf) = (p as f64, s as f64);
        let expected = sa * sa * (pf - 1.0) / (pf * pf)
            + sb * sb * (sf - 1.0) / (sf * sf)
            + se * se / (pf * sf) * ((pf - 1.0) / pf + (sf - 1.0) / sf + (pf - 1.0) * (sf - 1.0) / (pf * sf));
        assert!(
            (boot_var / expected - 1.0).abs() < 0.15,
            "{boot_var} vs {expected} (analytic {analytic})"
        );
        assert!((boot_var / analytic - 1.0).abs() < 0.2, "{boot_var} vs {analytic}");
        // Resampling scenes alone misses the training-seed variance.
        assert!(scene_only_var < 0.7 * analytic, "{scene_only_var} vs {analytic}");
    }
}
