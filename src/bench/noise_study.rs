//! The pose and depth noise study and the sensor study in results.json:
//! per cell the mean over (scene, noise seed) with an interval that
//! resamples scenes as clusters (each scene with all its seeds), and the
//! paired drops from the scene's noise-free run.

use serde::{Deserialize, Serialize};

use super::protocol::BenchConfig;
use super::runner::SceneResult;
use super::stats::{Estimate, cluster_bootstrap};
use crate::scene::DepthSensor;
use crate::settings::is_default;

/// A noise cell: per method the mean over (scene, seed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseCell {
    /// Pose noise: translation standard deviation per axis (metres).
    pub pose_t_m: f64,
    /// Pose noise: rotation standard deviation per axis (degrees).
    pub pose_r_deg: f64,
    /// Depth noise standard deviation (metres).
    pub depth_m: f64,
    /// View-based final mIoU.
    pub view: Estimate,
    /// Map-based (sliding window) final mIoU.
    pub map_window: Estimate,
    /// Hybrid final mIoU.
    pub hybrid: Estimate,
}

/// Paired drops of final mIoU from no noise to the largest level of one noise kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Robustness {
    /// The largest level (metres).
    pub level_m: f64,
    /// View-based drop (paired over scenes and seeds).
    pub view_drop: Estimate,
    /// Map-based drop.
    pub map_drop: Estimate,
    /// Hybrid drop.
    pub hybrid_drop: Estimate,
    /// Map drop minus view drop: > 0 means view-based is more robust.
    pub map_minus_view_drop: Estimate,
}

/// The pose and depth noise study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseStudy {
    /// The scenes it ran on.
    pub scenes: Vec<u32>,
    /// Noise seeds per scene.
    pub seeds: u32,
    /// Pose translation noise levels (metres).
    pub pose_noise_t_m: Vec<f64>,
    /// Rotation noise per metre of translation noise (degrees per metre).
    pub pose_rotation_deg_per_m: f64,
    /// Depth noise levels (metres).
    pub depth_noise_m: Vec<f64>,
    /// Every cell of the grid.
    pub cells: Vec<NoiseCell>,
    /// From no noise to the largest pose noise.
    pub pose: Option<Robustness>,
    /// From no noise to the largest depth noise.
    pub depth: Option<Robustness>,
    /// The sensor study, one row per model (empty: none ran).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sensors: Vec<SensorRow>,
}

/// One depth sensor model of the sensor study: final mIoU per method and
/// the paired drops from exact depth (same scenes, exact poses).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorRow {
    /// The model.
    pub sensor: DepthSensor,
    /// Fused with the preset's published sigma(z) (`[bench]
    /// sensor_aware_fusion`) rather than `[fusion]`'s fixed terms.
    #[serde(default, skip_serializing_if = "is_default")]
    pub sensor_aware: bool,
    /// View-based final mIoU.
    pub view: Estimate,
    /// Map-based (sliding window) final mIoU.
    pub map_window: Estimate,
    /// Hybrid final mIoU.
    pub hybrid: Estimate,
    /// View-based drop from exact depth.
    pub view_drop: Estimate,
    /// Map-based drop.
    pub map_drop: Estimate,
    /// Hybrid drop.
    pub hybrid_drop: Estimate,
    /// Map drop minus view drop: > 0 means view-based is more robust.
    pub map_minus_view_drop: Option<Estimate>,
    /// The pair whose networks labelled it, when not the first: a pair
    /// trained on this sensor's depth (None: the first pair's networks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pair: Option<String>,
}

/// A noise-study sample: (scene, noise seed, value).
type NoiseSample = (u32, u32, f64);

/// The values grouped by scene (in order of first appearance): the
/// clusters of the noise study's bootstrap, each scene with all its seeds.
fn by_scene(samples: &[NoiseSample]) -> Vec<Vec<f64>> {
    let mut scenes: Vec<u32> = Vec::new();
    let mut groups: Vec<Vec<f64>> = Vec::new();
    for &(scene, _, v) in samples {
        match scenes.iter().position(|&s| s == scene) {
            Some(i) => groups[i].push(v),
            None => {
                scenes.push(scene);
                groups.push(vec![v]);
            }
        }
    }
    groups
}

/// The mean of noise-study samples with its interval over scenes as
/// clusters (NaN when there are none).
fn cluster_estimate(samples: &[NoiseSample], bench: &BenchConfig, tag: u64) -> Estimate {
    cluster_bootstrap(&by_scene(samples), bench.bootstrap_resamples, bench.seed ^ tag).unwrap_or(Estimate {
        mean: f64::NAN,
        ci: [f64::NAN, f64::NAN],
        n: 0,
        clusters: None,
    })
}

/// a − b of two paired sample lists (same scenes and seeds, in order).
fn sample_difference(a: &[NoiseSample], b: &[NoiseSample]) -> Vec<NoiseSample> {
    a.iter().zip(b).map(|(x, y)| (x.0, x.1, x.2 - y.2)).collect()
}

pub(super) fn noise_study(scenes: &[SceneResult], bench: &BenchConfig) -> Option<NoiseStudy> {
    let noisy: Vec<&SceneResult> = scenes.iter().filter(|s| !s.noise.is_empty()).collect();
    if noisy.is_empty() {
        return None;
    }
    type Pick = fn(&super::runner::NoiseResult) -> f64;
    let picks: [Pick; 3] = [|c| c.view.miou_all, |c| c.map_window.miou_all, |c| c.hybrid.miou_all];
    // Samples of a cell (a grid cell, or a sensor with no pose or depth
    // noise): one per (scene, seed); the noise-free cell once per scene.
    // `pair`: None for the first pair's cells, else a sensor-trained pair's.
    let samples_of = |p: f64, d: f64, sensor: Option<(DepthSensor, bool)>, pair: Option<&str>, pick: Pick| {
        noisy
            .iter()
            .flat_map(|s| {
                s.noise
                    .iter()
                    .filter(move |c| {
                        c.pose_t_m == p
                            && c.depth_m == d
                            && c.sensor.map(|m| (m, c.sensor_aware)) == sensor
                            && c.pair.as_deref() == pair
                    })
                    .map(move |c| (s.index, c.seed_index, pick(c)))
            })
            .collect::<Vec<NoiseSample>>()
    };
    let samples = |p: f64, d: f64, pick: Pick| samples_of(p, d, None, None, pick);
    // Paired drops: the scene's zero-noise score (with the same pair's
    // networks) minus each (scene, seed) score.
    let drops_of = |noisy_samples: Vec<NoiseSample>, pick: Pick, pair: Option<&str>| -> Vec<NoiseSample> {
        let zero = samples_of(0.0, 0.0, None, pair, pick);
        noisy_samples
            .iter()
            .filter_map(|&(scene, seed, v)| zero.iter().find(|z| z.0 == scene).map(|z| (scene, seed, z.2 - v)))
            .collect()
    };
    let drops = |noisy_samples: Vec<NoiseSample>, pick: Pick| drops_of(noisy_samples, pick, None);
    let mut cells = Vec::new();
    for (di, &d) in bench.depth_noise_m.iter().enumerate() {
        for (pi, &p) in bench.pose_noise_t_m.iter().enumerate() {
            let tag = 100 + (di * 64 + pi) as u64 * 4;
            let est = |k: usize| cluster_estimate(&samples(p, d, picks[k]), bench, tag + k as u64);
            cells.push(NoiseCell {
                pose_t_m: p,
                pose_r_deg: p * bench.pose_rotation_deg_per_m,
                depth_m: d,
                view: est(0),
                map_window: est(1),
                hybrid: est(2),
            });
        }
    }
    // Paired drops: zero-noise score of the scene minus the noisy (scene, seed) score.
    let robustness = |p: f64, d: f64, level: f64, tag: u64| -> Option<Robustness> {
        if level == 0.0 {
            return None;
        }
        let drops = |pick: Pick| drops(samples(p, d, pick), pick);
        let (dv, dm, dh) = (drops(picks[0]), drops(picks[1]), drops(picks[2]));
        let difference = sample_difference(&dm, &dv);
        Some(Robustness {
            level_m: level,
            view_drop: cluster_estimate(&dv, bench, tag),
            map_drop: cluster_estimate(&dm, bench, tag + 1),
            hybrid_drop: cluster_estimate(&dh, bench, tag + 2),
            map_minus_view_drop: cluster_bootstrap(
                &by_scene(&difference),
                bench.bootstrap_resamples,
                bench.seed ^ (tag + 3),
            )?,
        })
    };
    // One row per model, the opt-in sensor-aware row after each preset's,
    // then each pair trained on that sensor's depth.
    let rows = bench.depth_sensors.iter().enumerate().flat_map(|(i, &sensor)| {
        let aware = bench.sensor_aware_fusion && sensor.is_preset();
        let trained = sensor_trained_pairs(&noisy, sensor);
        [(i, sensor, false, None)]
            .into_iter()
            .chain(aware.then_some((i, sensor, true, None)))
            .chain(trained.into_iter().map(move |name| (i, sensor, false, Some(name))))
    });
    let sensors = rows
        .enumerate()
        .map(|(row, (i, sensor, sensor_aware, pair))| {
            // Bootstrap streams apart from the grid's (100 + 4 per cell);
            // a sensor-trained pair's rows apart from the first pair's.
            let tag = match pair {
                None => 10_000 + 8 * i as u64 + if sensor_aware { 5_000 } else { 0 },
                Some(_) => 20_000 + 8 * row as u64,
            };
            let pair_name = pair.as_deref();
            let of = |pick: Pick| samples_of(0.0, 0.0, Some((sensor, sensor_aware)), pair_name, pick);
            let finals = |k: usize| cluster_estimate(&of(picks[k]), bench, tag + k as u64);
            let drop = |k: usize| drops_of(of(picks[k]), picks[k], pair_name);
            let (dv, dm, dh) = (drop(0), drop(1), drop(2));
            SensorRow {
                sensor,
                sensor_aware,
                view: finals(0),
                map_window: finals(1),
                hybrid: finals(2),
                view_drop: cluster_estimate(&dv, bench, tag + 3),
                map_drop: cluster_estimate(&dm, bench, tag + 4),
                hybrid_drop: cluster_estimate(&dh, bench, tag + 5),
                map_minus_view_drop: cluster_bootstrap(
                    &by_scene(&sample_difference(&dm, &dv)),
                    bench.bootstrap_resamples,
                    bench.seed ^ (tag + 6),
                ),
                pair,
            }
        })
        .collect();
    let pmax = *bench.pose_noise_t_m.last().expect("validated non-empty");
    let dmax = *bench.depth_noise_m.last().expect("validated non-empty");
    Some(NoiseStudy {
        scenes: noisy.iter().map(|s| s.index).collect(),
        seeds: bench.noise_seeds,
        pose_noise_t_m: bench.pose_noise_t_m.clone(),
        pose_rotation_deg_per_m: bench.pose_rotation_deg_per_m,
        depth_noise_m: bench.depth_noise_m.clone(),
        cells,
        pose: robustness(pmax, 0.0, pmax, 500),
        depth: robustness(0.0, dmax, dmax, 600),
        sensors,
    })
}

/// The pairs (by name, in order of appearance) that ran `sensor`'s lanes
/// besides the first: those trained on its depth.
fn sensor_trained_pairs(noisy: &[&SceneResult], sensor: DepthSensor) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for c in noisy.iter().flat_map(|s| &s.noise) {
        if let (Some(name), Some(m)) = (&c.pair, c.sensor)
            && m == sensor
            && !names.contains(name)
        {
            names.push(name.clone());
        }
    }
    names
}
