//! One model pair's methods on one scene, stepped frame by frame from the
//! frames the scene renders once for every pair.
//!
//! A lane owns a fusion: the geometry is the same in every pair's (it does
//! not depend on labels, and the fusion is deterministic), the label
//! posterior is its own view network's. Its map labellings, hybrid passes,
//! compute-time sums and curves are its own; each pair's compute time
//! counts its own reconstruction, as a run of that pair alone would.

use std::time::Instant;

use super::calibration::{Reliability, SceneCalibration};
use super::hybrid_fit::fit_features;
use super::protocol::BenchConfig;
use super::runner::{
    CurvePoint, HybridPass, MapMethod, PairNetworks, SceneResult, admitted_vertices, fusion_error, hybrid_labels,
    label_map, masked, score, view_labels, view_probs,
};
use crate::assets::Split;
use crate::error::Result;
use crate::fusion::pooling::pool_map;
use crate::fusion::{FrameInput, FusionConfig, HeightMapFusion};
use crate::geometry::Grid;
use crate::render::Frame;
use crate::segnet::label::labels_of;

/// Label images of the qualitative figure at one frame count.
pub(super) struct FigureRow {
    pub frames: u32,
    pub view: Vec<u8>,
    pub map: Option<Vec<u8>>,
    pub hybrid: Vec<u8>,
}

/// Cumulative compute (ms) as the seed counts it, per method.
#[derive(Default)]
struct Compute {
    view_ms: f64,
    reconstruction_ms: f64,
    window_ms: f64,
    tiled_ms: f64,
    hybrid_extra_ms: f64,
}

/// What a scene's evaluations score against.
pub(super) struct Truth<'t> {
    /// Ground-truth labels of the map's vertices.
    pub labels: &'t [u8],
    /// Vertices away from label boundaries (the interior score).
    pub away: &'t [bool],
}

/// One pair's fusion, labellings and curves on a scene.
pub(super) struct PairLane<'a> {
    /// The pair's networks.
    pub nets: PairNetworks<'a>,
    /// Its fusion: the shared geometry and its view network's posterior.
    pub fusion: HeightMapFusion,
    /// Its curves, Table I counts and timings so far.
    pub result: SceneResult,
    compute: Compute,
    /// The latest hybrid pass: map probabilities on admitted vertices.
    hybrid_probs: Option<Vec<f32>>,
    last_map_labels: Option<Vec<u8>>,
    /// The latest tiled labelling's frame count, labels and probabilities
    /// (the oracle's map side; a pooled hybrid pass at that frame reuses it).
    tiled: Option<(u32, Vec<u8>, Vec<f32>)>,
    /// The last frame's window probabilities when there are no tiles (the
    /// hybrid fit's map side).
    final_window: Option<Vec<f32>>,
    /// The qualitative figure's rows (kept when the scene draws one).
    pub figure_rows: Vec<FigureRow>,
}

impl<'a> PairLane<'a> {
    /// A lane with an empty fusion; `result` holds the scene's fields.
    pub fn new(nets: PairNetworks<'a>, grid: Grid, config: FusionConfig, result: SceneResult) -> PairLane<'a> {
        PairLane {
            nets,
            fusion: HeightMapFusion::new(grid, config),
            result,
            compute: Compute::default(),
            hybrid_probs: None,
            last_map_labels: None,
            tiled: None,
            final_window: None,
            figure_rows: Vec::new(),
        }
    }

    /// Fuses one frame: the view network on a keyframe (its output is
    /// returned for the studies that reuse it), then depth, then labels.
    pub fn fuse_frame(
        &mut self,
        bench: &BenchConfig,
        frame: &Frame,
        input: &FrameInput,
        key: bool,
    ) -> Result<Option<Vec<f32>>> {
        let (w, h) = (input.intrinsics.width as usize, input.intrinsics.height as usize);
        let timings = &mut self.result.timings;
        let probs = key.then(|| {
            let t0 = Instant::now();
            let p = view_probs(bench, self.nets.view, w, h, &frame.rgb, &frame.depth, &frame.labels);
            timings.segmentation_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            self.result.table_i_view.add_all(&frame.labels, &labels_of(&p, w * h));
            p
        });
        let t0 = Instant::now();
        self.fusion.integrate_depth(input).map_err(fusion_error)?;
        let recon_ms = t0.elapsed().as_secs_f64() * 1e3;
        timings.reconstruction_ms.push(recon_ms);
        self.compute.reconstruction_ms += recon_ms;
        self.compute.view_ms += recon_ms;
        if let Some(p) = &probs {
            let t0 = Instant::now();
            self.fusion.integrate_labels(input, p).map_err(fusion_error)?;
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            timings.semantic_fusion_ms.push(ms);
            self.compute.view_ms += ms + timings.segmentation_ms.last().copied().unwrap_or(0.0);
        }
        Ok(probs)
    }

    /// The evaluations due after `n` frames: map-based labelling, the
    /// hybrid pass, and the view-based and hybrid scores (with a figure
    /// row at the figure's frame counts when `figure` is set).
    pub fn evaluate(&mut self, bench: &BenchConfig, n: u32, truth: &Truth, figure: bool) -> Result<()> {
        let start = self.result.start_frame;
        if !(bench.is_view_eval(n) || bench.is_map_eval(n, start) || bench.is_hybrid_pass(n)) {
            return Ok(());
        }
        let observed: Vec<bool> = self.fusion.states().iter().map(|s| s.observed()).collect();
        let window_probs = bench
            .is_map_eval(n, start)
            .then(|| self.label_map_based(bench, n, truth, &observed));
        if bench.is_hybrid_pass(n) {
            self.hybrid_pass(bench, n, window_probs, &observed);
        }
        if bench.is_view_eval(n) {
            self.score_view_and_hybrid(bench, n, truth, &observed, figure)?;
        }
        Ok(())
    }

    /// The map network on the fused map (window, then tiled); returns the
    /// window's probabilities for the hybrid pass.
    fn label_map_based(&mut self, bench: &BenchConfig, n: u32, truth: &Truth, observed: &[bool]) -> Vec<f32> {
        let cells = observed.len();
        let (p, ms) = label_map(self.nets.map, bench, &self.fusion, MapMethod::Window);
        self.result.timings.map_window_ms.push(ms);
        self.compute.window_ms += ms;
        let labels = labels_of(&p, cells);
        self.result.map_window.push(CurvePoint {
            frames: n,
            score: score(truth.labels, &labels, observed, truth.away),
            compute_s: (self.compute.reconstruction_ms + self.compute.window_ms) / 1e3,
        });
        let last = n == bench.frames;
        if last {
            self.result.table_i_map.add_masked(truth.labels, &labels, observed);
            self.calibration()
                .map_window
                .add_map(&p, &labels, truth.labels, observed);
        }
        self.last_map_labels = Some(labels);
        if last && !bench.map_tiled {
            self.final_window = Some(p.clone());
        }
        if bench.map_tiled {
            let (pt, ms) = label_map(self.nets.map, bench, &self.fusion, MapMethod::Tiled);
            self.result.timings.map_tiled_ms.push(ms);
            self.compute.tiled_ms += ms;
            let lt = labels_of(&pt, cells);
            self.result.map_tiled.push(CurvePoint {
                frames: n,
                score: score(truth.labels, &lt, observed, truth.away),
                compute_s: (self.compute.reconstruction_ms + self.compute.tiled_ms) / 1e3,
            });
            if last {
                let mut tiled = Reliability::default();
                tiled.add_map(&pt, &lt, truth.labels, observed);
                self.calibration().map_tiled = Some(tiled);
            }
            self.tiled = Some((n, lt, pt));
        }
        p
    }

    /// The scene's reliability bins, started empty at the last frame.
    fn calibration(&mut self) -> &mut SceneCalibration {
        self.result.calibration.get_or_insert_with(SceneCalibration::default)
    }

    /// A hybrid pass. By the admission rule: the map network's window
    /// probabilities on the admitted vertices. Pooled: its tiled ones (the
    /// window's without tiles) on every vertex. A labelling of this frame's
    /// map-based evaluation is reused; its time still counts.
    fn hybrid_pass(&mut self, bench: &BenchConfig, n: u32, window_probs: Option<Vec<f32>>, observed: &[bool]) {
        let t0 = Instant::now();
        let timings = &self.result.timings;
        let (p, reused_ms) = match (self.nets.pooling.is_some() && bench.map_tiled, window_probs) {
            (true, _) => match self.tiled.as_ref().filter(|t| t.0 == n) {
                Some(t) => (t.2.clone(), timings.map_tiled_ms.last().copied()),
                None => (label_map(self.nets.map, bench, &self.fusion, MapMethod::Tiled).0, None),
            },
            (false, Some(p)) => (p, timings.map_window_ms.last().copied()),
            (false, None) => (label_map(self.nets.map, bench, &self.fusion, MapMethod::Window).0, None),
        };
        self.compute.hybrid_extra_ms += reused_ms.unwrap_or(0.0);
        let mask = match self.nets.pooling {
            Some(_) => observed.to_vec(),
            None => admitted_vertices(&self.fusion, bench),
        };
        let admitted = mask.iter().filter(|&&m| m).count();
        let observed_count = observed.iter().filter(|&&o| o).count();
        self.hybrid_probs = Some(masked(&p, &mask));
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        self.compute.hybrid_extra_ms += ms;
        self.result.timings.hybrid_pass_ms.push(ms);
        self.result.hybrid_passes.push(HybridPass {
            frames: n,
            admitted_fraction: admitted as f64 / mask.len() as f64,
            admitted_of_observed: admitted as f64 / observed_count.max(1) as f64,
        });
    }

    fn score_view_and_hybrid(
        &mut self,
        bench: &BenchConfig,
        n: u32,
        truth: &Truth,
        observed: &[bool],
        figure: bool,
    ) -> Result<()> {
        let view = view_labels(&self.fusion);
        let (hybrid, pooled_probs) = self.hybrid_now(&view)?;
        self.result.coverage.push((n, self.fusion.observed_fraction()));
        self.result.view.push(CurvePoint {
            frames: n,
            score: score(truth.labels, &view, observed, truth.away),
            compute_s: self.compute.view_ms / 1e3,
        });
        self.result.hybrid.push(CurvePoint {
            frames: n,
            score: score(truth.labels, &hybrid, observed, truth.away),
            compute_s: (self.compute.view_ms + self.compute.hybrid_extra_ms) / 1e3,
        });
        self.score_oracle(n, truth, &view, observed);
        if n == bench.frames {
            self.calibrate_view_and_hybrid(truth, &view, &hybrid, pooled_probs, observed)?;
            if bench.split == Split::Val {
                let map = self.tiled.as_ref().map(|t| &t.2).or(self.final_window.as_ref());
                self.result.fit_features = map.map(|m| fit_features(&self.fusion, m, truth.labels));
            }
        }
        let figure_frames = bench.figure_frames.iter().map(|&f| f.min(bench.frames));
        if figure && figure_frames.clone().any(|f| f == n) {
            self.figure_rows.push(FigureRow {
                frames: n,
                view,
                map: self.last_map_labels.clone(),
                hybrid,
            });
        }
        Ok(())
    }

    /// The oracle at `n` frames, where the tiled labelling ran at `n` too:
    /// per vertex the ground truth where view-based or map-based is right,
    /// view-based's label where neither is.
    fn score_oracle(&mut self, n: u32, truth: &Truth, view: &[u8], observed: &[bool]) {
        let Some((_, tiled, _)) = self.tiled.as_ref().filter(|t| t.0 == n) else {
            return;
        };
        let oracle: Vec<u8> = view
            .iter()
            .zip(tiled)
            .zip(truth.labels)
            .map(|((&v, &t), &g)| if v != g && t == g { t } else { v })
            .collect();
        self.result.oracle.push(CurvePoint {
            frames: n,
            score: score(truth.labels, &oracle, observed, truth.away),
            compute_s: (self.compute.view_ms + self.compute.tiled_ms) / 1e3,
        });
    }

    /// The hybrid's labels now, and its probabilities where pooled: the
    /// latest pass fused (admission rule) or pooled; view-based before any.
    fn hybrid_now(&self, view: &[u8]) -> Result<(Vec<u8>, Option<Vec<f32>>)> {
        Ok(match (&self.hybrid_probs, &self.nets.pooling) {
            (None, _) => (view.to_vec(), None),
            (Some(p), None) => (hybrid_labels(&self.fusion, p)?, None),
            (Some(p), Some(pooling)) => {
                let (labels, probs) = pool_map(&self.fusion, p, pooling);
                (labels, Some(probs))
            }
        })
    }

    /// Reliability bins of the view-based posterior and the hybrid's on the final map.
    fn calibrate_view_and_hybrid(
        &mut self,
        truth: &Truth,
        view: &[u8],
        hybrid: &[u8],
        pooled_probs: Option<Vec<f32>>,
        observed: &[bool],
    ) -> Result<()> {
        let view_probs = self.fusion.probabilities();
        let hybrid_probs = match (pooled_probs, &self.hybrid_probs) {
            (Some(q), _) => q,
            (None, Some(p)) => self
                .fusion
                .probabilities_with_vertex_probabilities(p)
                .map_err(fusion_error)?,
            (None, None) => view_probs.clone(),
        };
        let c = self.calibration();
        c.view.add_map(&view_probs, view, truth.labels, observed);
        c.hybrid.add_map(&hybrid_probs, hybrid, truth.labels, observed);
        Ok(())
    }
}
