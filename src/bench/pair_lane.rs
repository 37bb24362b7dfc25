//! One model pair's methods on one scene, stepped frame by frame from the
//! frames the scene renders once for every pair.
//!
//! A lane owns a fusion: the geometry is the same in every pair's (it does
//! not depend on labels, and the fusion is deterministic), the label
//! posterior is its own view network's. Its map labellings, hybrid passes,
//! compute-time sums and curves are its own; each pair's compute time
//! counts its own reconstruction, as a run of that pair alone would.

use std::time::Instant;

use super::protocol::BenchConfig;
use super::runner::{
    CurvePoint, HybridPass, MapMethod, PairNetworks, SceneResult, admitted_vertices, fusion_error, hybrid_labels,
    label_map, masked, score, view_labels, view_probs,
};
use crate::error::Result;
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
        if n == bench.frames {
            self.result.table_i_map.add_masked(truth.labels, &labels, observed);
        }
        self.last_map_labels = Some(labels);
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
        }
        p
    }

    /// A hybrid pass: the map network's window probabilities (reused from
    /// this frame's map-based labelling when there was one; its time still
    /// counts) on the admitted vertices.
    fn hybrid_pass(&mut self, bench: &BenchConfig, n: u32, window_probs: Option<Vec<f32>>, observed: &[bool]) {
        let t0 = Instant::now();
        let p = match window_probs {
            Some(p) => {
                self.compute.hybrid_extra_ms += self.result.timings.map_window_ms.last().copied().unwrap_or(0.0);
                p
            }
            None => label_map(self.nets.map, bench, &self.fusion, MapMethod::Window).0,
        };
        let mask = admitted_vertices(&self.fusion, bench);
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
        let hybrid = match &self.hybrid_probs {
            Some(p) => hybrid_labels(&self.fusion, p)?,
            None => view.clone(),
        };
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
}
