//! The noise and sensor studies' fusions on a noise scene, stepped with
//! the frames the scene renders once.
//!
//! - The noise grid: every (pose noise, depth noise) cell but the
//!   noise-free one, per noise seed, with the first pair's networks (the
//!   noise-free cell is that pair's main run).
//! - The sensor study: each depth sensor model's measurement of the exact
//!   depth, exact poses, with the first pair; the opt-in sensor-aware row
//!   fuses a preset's depth once more with its published sigma(z).
//! - Sensor-trained pairs: a later pair whose networks were trained on a
//!   sensor of the study's list runs that sensor's lanes too, so its row
//!   sits beside the first pair's (drops against its own main run).
//!
//! Depth noise changes the view network's input, so each (depth level or
//! sensor, seed, pair) is one input with its own network passes; lanes
//! with clean depth reuse the first pair's keyframe output.

use std::time::Instant;

use rayon::prelude::*;

use super::pair_lane::{PairLane, Truth};
use super::protocol::{BenchConfig, ViewLabels};
use super::runner::{
    CurvePoint, MapMethod, NoiseResult, RunContext, admitted_vertices, fusion_error, hybrid_labels, label_map, masked,
    score, view_labels, view_probs,
};
use crate::error::Result;
use crate::fusion::noise::NoiseConfig;
use crate::fusion::pooling::pool_map;
use crate::fusion::{FrameInput, FusionConfig, HeightMapFusion};
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::random::derive_seed;
use crate::render::sensor::{self, SensorView};
use crate::render::sensor_preset::sensor_aware_fusion;
use crate::render::{CpuTracer, Frame, sample_seed};
use crate::scene::DepthSensor;
use crate::segnet::infer::{predict_with_stem, rgb_stem};
use crate::segnet::label::labels_of;

use crate::dataset::fused::TRAJECTORY_VIEW_BASE;

/// A noise cell's fusion.
struct NoiseLane {
    /// Which pair's networks label it (its index in the model set).
    pair: usize,
    pose_t_m: f64,
    depth_m: f64,
    sensor: Option<DepthSensor>,
    sensor_aware: bool,
    seed_index: u32,
    noise: NoiseConfig,
    /// Index into the depth inputs, None for clean depth.
    depth_input: Option<usize>,
    fusion: HeightMapFusion,
}

/// Where a noisy depth input comes from.
enum DepthSource {
    /// Gaussian noise on the frame's depth.
    Gaussian(NoiseConfig),
    /// A depth sensor model applied to the exact depth, with its noise seed.
    Sensor(DepthSensor, u32),
}

/// One (depth level or sensor, seed, pair): its source and this frame's
/// noisy depth and network output.
struct DepthInput {
    pair: usize,
    source: DepthSource,
    depth: Vec<f32>,
    probs: Option<Vec<f32>>,
}

/// The noise study's inputs and lanes of one scene.
pub(super) struct NoiseLanes {
    inputs: Vec<DepthInput>,
    lanes: Vec<NoiseLane>,
}

/// The noise seed of a scene's seed index (shared by its pose and depth noise).
fn noise_seed(bench: &BenchConfig, index: u32, seed_index: u32) -> u64 {
    derive_seed(
        bench.seed,
        "bench-noise",
        u64::from(index) * 1024 + u64::from(seed_index),
    )
}

/// The pairs after the first whose networks were trained on `sensor`'s depth.
pub(super) fn sensor_trained_pairs(ctx: &RunContext, sensor: DepthSensor) -> Vec<usize> {
    (1..ctx.pairs.len())
        .filter(|&j| sensor != DepthSensor::Ideal && ctx.pairs[j].view.training.depth_sensor == Some(sensor))
        .collect()
}

impl NoiseLanes {
    /// No lanes: a scene without the noise study.
    pub fn none() -> NoiseLanes {
        NoiseLanes {
            inputs: Vec::new(),
            lanes: Vec::new(),
        }
    }

    /// Every lane of the noise study on test scene `index`.
    pub fn build(ctx: &RunContext, grid: Grid, fusion_config: &FusionConfig, index: u32) -> NoiseLanes {
        let bench = ctx.bench;
        let mut study = NoiseLanes::none();
        for seed_index in 0..bench.noise_seeds {
            let nseed = noise_seed(bench, index, seed_index);
            for &d in &bench.depth_noise_m {
                let depth_input = (d > 0.0).then(|| {
                    let source = DepthSource::Gaussian(NoiseConfig {
                        depth_sigma_m: d,
                        seed: nseed,
                        ..NoiseConfig::default()
                    });
                    study.push_input(0, source)
                });
                for &p in &bench.pose_noise_t_m {
                    if p == 0.0 && d == 0.0 {
                        continue;
                    }
                    let noise = NoiseConfig {
                        depth_sigma_m: d,
                        pose_sigma_t_m: p,
                        pose_sigma_r_deg: p * bench.pose_rotation_deg_per_m,
                        seed: nseed,
                    };
                    let config = FusionConfig {
                        depth_noise_m: fusion_config.depth_noise_m.max(d),
                        ..fusion_config.clone()
                    };
                    study.lanes.push(NoiseLane {
                        pair: 0,
                        pose_t_m: p,
                        depth_m: d,
                        sensor: None,
                        sensor_aware: false,
                        seed_index,
                        noise,
                        depth_input,
                        fusion: HeightMapFusion::new(grid, config),
                    });
                }
            }
            for &sensor in &bench.depth_sensors {
                study.add_sensor_lanes(ctx, grid, sensor, seed_index, nseed);
            }
        }
        study
    }

    fn push_input(&mut self, pair: usize, source: DepthSource) -> usize {
        self.inputs.push(DepthInput {
            pair,
            source,
            depth: Vec::new(),
            probs: None,
        });
        self.inputs.len() - 1
    }

    /// The sensor study's lanes of one sensor and seed: the first pair's
    /// (plain, and sensor-aware where opted in), then each pair trained on
    /// that sensor's depth.
    fn add_sensor_lanes(&mut self, ctx: &RunContext, grid: Grid, sensor: DepthSensor, seed_index: u32, nseed: u64) {
        let bench = ctx.bench;
        let aware = bench.sensor_aware_fusion && sensor.is_preset();
        let mut lanes: Vec<(usize, bool)> = vec![(0, false)];
        if aware {
            lanes.push((0, true));
        }
        lanes.extend(sensor_trained_pairs(ctx, sensor).into_iter().map(|j| (j, false)));
        let mut input_of_pair: Vec<(usize, usize)> = Vec::new();
        for (pair, sensor_aware) in lanes {
            // One measurement per pair (the same bits: same sensor and
            // seed), so each pair's network runs on its own input.
            let input = match input_of_pair.iter().find(|(p, _)| *p == pair) {
                Some(&(_, i)) => i,
                None => {
                    let i = self.push_input(pair, DepthSource::Sensor(sensor, sample_seed(nseed)));
                    input_of_pair.push((pair, i));
                    i
                }
            };
            let config = FusionConfig {
                sensor_aware,
                ..ctx.config.fusion.clone()
            };
            self.lanes.push(NoiseLane {
                pair,
                pose_t_m: 0.0,
                depth_m: 0.0,
                sensor: Some(sensor),
                sensor_aware,
                seed_index,
                noise: NoiseConfig {
                    seed: nseed,
                    ..NoiseConfig::default()
                },
                depth_input: Some(input),
                fusion: HeightMapFusion::new(grid, sensor_aware_fusion(&config, sensor)),
            });
        }
    }

    /// Whether the scene runs the study.
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// Steps every input and lane by frame `f`; `clean_probs` is the first
    /// pair's keyframe output on the exact depth. Returns the inputs' wall
    /// time (ms; None without inputs) and the lanes'.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        ctx: &RunContext,
        tracer: &CpuTracer,
        k: &Intrinsics,
        f: u32,
        pose: &Pose,
        frame: &Frame,
        key: bool,
        clean_probs: Option<&[f32]>,
    ) -> Result<(Option<f64>, f64)> {
        let (w, h) = (k.width as usize, k.height as usize);
        let bench = ctx.bench;
        let t0 = Instant::now();
        // The first pair's inputs share the frame's colours, so its view
        // network's RGB stem runs once for all of them (the same bits).
        let first_pair_inputs = self.inputs.iter().any(|d| d.pair == 0);
        let stem = (key && first_pair_inputs && bench.view_labels == ViewLabels::Network)
            .then(|| rgb_stem(ctx.pairs[0].view, w, h, &frame.rgb));
        // The inputs and lanes are independent of each other: each is
        // computed in parallel with the rest (its bits do not depend on
        // the schedule).
        self.inputs.par_iter_mut().for_each(|d| {
            match d.source {
                DepthSource::Gaussian(noise) => {
                    d.depth.clone_from(&frame.depth);
                    noise.perturb_depth(f, &mut d.depth);
                }
                DepthSource::Sensor(sensor, sensor_seed) => {
                    let view = SensorView {
                        intrinsics: k,
                        pose,
                        exact: frame.exact_depth(),
                    };
                    d.depth = sensor::measure_depth(tracer, sensor, &view, sensor_seed, TRAJECTORY_VIEW_BASE + f)
                        .expect("the sensor study has no ideal sensor");
                }
            }
            let view = ctx.pairs[d.pair].view;
            d.probs = key.then(|| match (&stem, d.pair) {
                (Some(stem), 0) => predict_with_stem(view, stem, &d.depth),
                _ => view_probs(bench, view, w, h, &frame.rgb, &d.depth, &frame.labels),
            });
        });
        let inputs_ms = (!self.inputs.is_empty()).then(|| t0.elapsed().as_secs_f64() * 1e3);
        let t0 = Instant::now();
        let inputs = &self.inputs;
        self.lanes.par_iter_mut().try_for_each(|lane| {
            let lane_pose = lane.noise.perturb_pose(f, pose);
            let (depth, lane_probs) = match lane.depth_input {
                Some(i) => (&inputs[i].depth[..], inputs[i].probs.as_deref()),
                None => (&frame.depth[..], clean_probs),
            };
            let input = FrameInput {
                intrinsics: k,
                pose: &lane_pose,
                depth,
                rgb: Some(&frame.rgb),
            };
            lane.fusion
                .integrate(&input, lane_probs)
                .map(|_| ())
                .map_err(fusion_error)
        })?;
        Ok((inputs_ms, t0.elapsed().as_secs_f64() * 1e3))
    }

    /// Final scores: each pair's noise-free cell (its main run's final
    /// state; the first pair's, then each sensor-trained pair's), then
    /// every lane's.
    pub fn finish(&self, ctx: &RunContext, truth: &Truth, pairs: &[PairLane]) -> Result<Vec<NoiseResult>> {
        let last = |c: &[CurvePoint]| c.last().expect("scored at the last frame").score.clone();
        let mut with_lanes: Vec<usize> = self.lanes.iter().map(|l| l.pair).collect();
        with_lanes.sort_unstable();
        with_lanes.dedup();
        let mut out: Vec<NoiseResult> = with_lanes
            .iter()
            .map(|&j| NoiseResult {
                pair: (j > 0).then(|| ctx.pairs[j].name.to_string()),
                pose_t_m: 0.0,
                pose_r_deg: 0.0,
                depth_m: 0.0,
                sensor: None,
                sensor_aware: false,
                seed_index: 0,
                view: last(&pairs[j].result.view),
                map_window: last(&pairs[j].result.map_window),
                hybrid: last(&pairs[j].result.hybrid),
            })
            .collect();
        for lane in &self.lanes {
            let f = &lane.fusion;
            let obs: Vec<bool> = f.states().iter().map(|s| s.observed()).collect();
            let (p, _) = label_map(ctx.pairs[lane.pair].map, ctx.bench, f, MapMethod::Window);
            // A fitted pooling runs as in the main lane, on the tiled
            // labelling (weights fitted on exact depth, used as fitted).
            let hybrid = match &ctx.pairs[lane.pair].pooling {
                None => hybrid_labels(f, &masked(&p, &admitted_vertices(f, ctx.bench)))?,
                Some(pooling) if ctx.bench.map_tiled => {
                    pool_map(
                        f,
                        &label_map(ctx.pairs[lane.pair].map, ctx.bench, f, MapMethod::Tiled).0,
                        pooling,
                    )
                    .0
                }
                Some(pooling) => pool_map(f, &p, pooling).0,
            };
            out.push(NoiseResult {
                pair: (lane.pair > 0).then(|| ctx.pairs[lane.pair].name.to_string()),
                pose_t_m: lane.pose_t_m,
                pose_r_deg: lane.noise.pose_sigma_r_deg,
                depth_m: lane.depth_m,
                sensor: lane.sensor,
                sensor_aware: lane.sensor_aware,
                seed_index: lane.seed_index,
                view: score(truth.labels, &view_labels(f), &obs, truth.away),
                map_window: score(truth.labels, &labels_of(&p, obs.len()), &obs, truth.away),
                hybrid: score(truth.labels, &hybrid, &obs, truth.away),
            });
        }
        Ok(out)
    }
}
