//! The fusion engine: height-map fusion of depth frames into a grid mesh
//! (in the spirit of Height Map Fusion, Zienkiewicz et al. 3DV 2016) and
//! Bayesian per-vertex semantic label fusion exactly as the seed paper
//! writes it.
//!
//! - [`HeightMapFusion`]: the state — per vertex a height estimate and its
//!   information, colour, an observed flag and a class log-posterior, on a
//!   regular grid (two triangles per cell).
//! - Correspondence (`correspondence.rs`): each pixel's depth is
//!   back-projected and forward-projected into the grid; the cell triangle
//!   it lands in and the barycentric weights decide which three vertices it
//!   measures. Steep surfaces (side walls) are rejected for geometry.
//! - `height.rs`: the robust information-weighted per-vertex update.
//! - [`semantic`]: the Bayesian update (distance decay g, g_bar, log space).
//!   A pixel's labels go to the vertices of the face its point lands on,
//!   provided the point lies on the current mesh there (within the gate):
//!   with forward projection that is what "the pixel's ray hits the face"
//!   means; points far below the mesh were seen past an overhang.
//! - [`noise`]: depth and pose noise models.
//!
//! Every frame touches only the vertices it sees (cost independent of map
//! size). Updates are applied per horizontal stripe of the grid in parallel,
//! and within a vertex in pixel order, so fused maps are byte-identical
//! whatever the thread count.
//!
//! Out of scope (as in the project plan): HMF's multi-scale dynamic level of
//! detail, ORB-SLAM tracking and monocular motion stereo; poses are ground
//! truth or perturbed ground truth.

mod correspondence;
mod height;
pub mod noise;
pub mod semantic;

use rayon::prelude::*;

pub use correspondence::Measurement;
pub use height::{UpdateRule, VertexState};

pub use crate::config::FusionConfig;

use crate::classes::{NO_LABEL, NUM_CLASSES};
use crate::geometry::{Grid, Intrinsics, Pose, PoseError};
use crate::render::HeightMapImage;
use crate::render::shade::encode_rgb;

/// Grid rows per parallel stripe.
const STRIPE_ROWS: usize = 16;

/// Errors of frame integration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FusionError {
    #[error("invalid camera pose: {0}")]
    Pose(#[from] PoseError),
    #[error("{what} has {found} values, expected {expected}")]
    Size {
        what: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("vertex probabilities must have shape ({NUM_CLASSES}, rows, cols)")]
    VertexProbabilities,
}

/// One frame for fusion.
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    pub intrinsics: &'a Intrinsics,
    /// T_world_camera used for reconstruction (true or perturbed).
    pub pose: &'a Pose,
    /// z-depth in metres; NaN, inf, zero and negative values are ignored.
    pub depth: &'a [f32],
    /// sRGB colours (optional).
    pub rgb: Option<&'a [[u8; 3]]>,
}

/// What a frame did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    /// Pixels that landed inside the map with a valid depth.
    pub measurements: usize,
    /// Of those, rejected as side walls for geometry.
    pub walls: usize,
    /// Vertices whose label posterior the frame updated.
    pub label_vertices: usize,
}

/// What to update in a pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pass {
    Geometry,
    Labels,
    Both,
}

/// The fused height map.
pub struct HeightMapFusion {
    pub grid: Grid,
    pub config: FusionConfig,
    states: Vec<VertexState>,
    /// Number of observed vertices (kept up to date by the geometry pass,
    /// so coverage checks after every frame cost nothing).
    observed: usize,
    log_post: Vec<[f32; NUM_CLASSES]>,
    /// Frame stamp of the last label update: `slots[v]` is valid for this frame.
    stamps: Vec<u32>,
    /// Index into the stripe's `touched` list of the vertex's frame likelihood.
    slots: Vec<u32>,
    frame_counter: u32,
    /// Per-pixel scratch, reused across frames.
    scratch: correspondence::Scratch,
    /// Per stripe: vertices (stripe-relative) the frame touched and the
    /// product of their likelihoods this frame.
    touched: Vec<Vec<(u32, semantic::FrameLikelihood)>>,
}

impl HeightMapFusion {
    pub fn new(grid: Grid, config: FusionConfig) -> HeightMapFusion {
        let n = grid.len();
        let stripes = (grid.rows as usize).div_ceil(STRIPE_ROWS);
        // Write every page now (zero-filled allocations are mapped lazily),
        // so frames never pay for first touches: per-frame cost stays
        // independent of the map's size.
        let mut states = Vec::with_capacity(n);
        states.resize(n, VertexState::default());
        prefault(&mut states);
        let mut stamps = vec![0u32; n];
        prefault(&mut stamps);
        let mut slots = vec![0u32; n];
        prefault(&mut slots);
        HeightMapFusion {
            grid,
            config,
            states,
            observed: 0,
            log_post: vec![semantic::uniform_log_prior(); n],
            stamps,
            slots,
            frame_counter: 0,
            scratch: correspondence::Scratch::default(),
            touched: vec![Vec::new(); stripes],
        }
    }

    /// Fuses a frame's depth (and colour) into the geometry.
    pub fn integrate_depth(&mut self, frame: &FrameInput) -> Result<FrameStats, FusionError> {
        self.integrate_pass(frame, None, Pass::Geometry)
    }

    /// Fuses per-pixel class probabilities (C, H, W) onto the current mesh,
    /// without changing the geometry.
    pub fn integrate_labels(&mut self, frame: &FrameInput, probabilities: &[f32]) -> Result<FrameStats, FusionError> {
        self.integrate_pass(frame, Some(probabilities), Pass::Labels)
    }

    /// Geometry, then labels onto the updated mesh, from one correspondence pass.
    pub fn integrate(&mut self, frame: &FrameInput, probabilities: Option<&[f32]>) -> Result<FrameStats, FusionError> {
        self.integrate_pass(
            frame,
            probabilities,
            if probabilities.is_some() {
                Pass::Both
            } else {
                Pass::Geometry
            },
        )
    }

    fn integrate_pass(
        &mut self,
        frame: &FrameInput,
        probs: Option<&[f32]>,
        pass: Pass,
    ) -> Result<FrameStats, FusionError> {
        frame.pose.check()?;
        let n = frame.intrinsics.pixel_count();
        if frame.depth.len() != n {
            return Err(FusionError::Size {
                what: "depth image",
                expected: n,
                found: frame.depth.len(),
            });
        }
        if let Some(rgb) = frame.rgb
            && rgb.len() != n
        {
            return Err(FusionError::Size {
                what: "colour image",
                expected: n,
                found: rgb.len(),
            });
        }
        if let Some(p) = probs
            && p.len() != n * NUM_CLASSES
        {
            return Err(FusionError::Size {
                what: "class probabilities (C, H, W)",
                expected: n * NUM_CLASSES,
                found: p.len(),
            });
        }
        self.frame_counter = self.frame_counter.wrapping_add(1).max(1);
        let mut stats = self.scratch.measure(frame, &self.grid, &self.config, STRIPE_ROWS);
        let cols = self.grid.cols;
        let chunk = STRIPE_ROWS * cols as usize;
        let rule = UpdateRule {
            higher_share: self.config.higher_share as f32,
        };
        let measurements = &self.scratch.measurements;
        let buckets = &self.scratch.buckets;
        // The measurements of stripe s, in pixel order.
        let stripe = |s: usize| {
            buckets
                .iter()
                .flat_map(move |chunk| chunk[s].iter().map(|&px| &measurements[px as usize]))
        };
        if pass != Pass::Labels {
            let newly_observed: usize = self
                .states
                .par_chunks_mut(chunk)
                .enumerate()
                .map(|(s, states)| {
                    let (lo, hi) = ((s * chunk) as u32, (s * chunk + states.len()) as u32);
                    let mut newly = 0;
                    for m in stripe(s) {
                        if m.wall() {
                            continue;
                        }
                        let (vertices, bary, _) = m.triangle(cols);
                        let rgb = m.rgb.map(correspondence::linear);
                        for k in 0..3 {
                            let v = vertices[k];
                            if v >= lo && v < hi {
                                let state = &mut states[(v - lo) as usize];
                                let was_observed = state.observed();
                                state.update(m.z, m.info * bary[k], m.gate, rgb, rule);
                                // Observation is never undone (weights only grow).
                                newly += usize::from(!was_observed && state.observed());
                            }
                        }
                    }
                    newly
                })
                .sum();
            self.observed += newly_observed;
        }
        if let (Some(probs), true) = (probs, pass != Pass::Geometry) {
            let states = &self.states;
            let alpha = self.config.alpha as f32;
            let cell = self.grid.cell as f32;
            let stamp = self.frame_counter;
            self.log_post
                .par_chunks_mut(chunk)
                .zip(self.stamps.par_chunks_mut(chunk))
                .zip(self.slots.par_chunks_mut(chunk))
                .zip(self.touched.par_iter_mut())
                .enumerate()
                .for_each(|(s, (((log_post, stamps), slots), touched))| {
                    touched.clear();
                    let (lo, hi) = ((s * chunk) as u32, (s * chunk + log_post.len()) as u32);
                    for &px in buckets.iter().flat_map(|c| c[s].iter()) {
                        let m = &measurements[px as usize];
                        let dist: [f32; NUM_CLASSES] = std::array::from_fn(|c| probs[c * n + px as usize]);
                        if dist.iter().any(|p| !(p.is_finite() && *p >= 0.0)) {
                            continue;
                        }
                        let (vertices, bary, offsets) = m.triangle(cols);
                        let z_hit = m.surface_height(states, &vertices, &bary);
                        // A point far below the mesh (the table under a wing,
                        // seen obliquely) was not seen through these faces:
                        // its ray crossed the mesh elsewhere.
                        if (m.z - z_hit).abs() > m.gate {
                            continue;
                        }
                        for k in 0..3 {
                            let v = vertices[k];
                            if v < lo || v >= hi {
                                continue;
                            }
                            let state = &states[v as usize];
                            let dz = if state.observed() { state.height - z_hit } else { 0.0 };
                            let (dr, dc) = (offsets[k].0 - m.a, offsets[k].1 - m.b);
                            let d = ((dr * dr + dc * dc) * cell * cell + dz * dz).sqrt();
                            let local = (v - lo) as usize;
                            if stamps[local] != stamp {
                                stamps[local] = stamp;
                                slots[local] = touched.len() as u32;
                                touched.push((local as u32, semantic::FrameLikelihood::default()));
                            }
                            touched[slots[local] as usize]
                                .1
                                .multiply(&mut log_post[local], &dist, d, alpha);
                        }
                    }
                    // Fold in and normalise only the vertices this frame touched.
                    for (v, frame) in touched.iter_mut() {
                        let lp = &mut log_post[*v as usize];
                        frame.fold_into(lp);
                        semantic::normalize(lp);
                    }
                });
            stats.label_vertices = self.touched.iter().map(Vec::len).sum();
        }
        Ok(stats)
    }

    /// Fuses per-vertex class probabilities (C, rows, cols), e.g. from the
    /// map network, as one more measurement per vertex (d = 0). NaN entries
    /// are skipped.
    pub fn integrate_vertex_probabilities(&mut self, probabilities: &[f32]) -> Result<usize, FusionError> {
        let n = self.grid.len();
        if probabilities.len() != n * NUM_CLASSES {
            return Err(FusionError::VertexProbabilities);
        }
        let alpha = self.config.alpha as f32;
        let count = self
            .log_post
            .par_iter_mut()
            .enumerate()
            .map(|(v, lp)| {
                let m: [f32; NUM_CLASSES] = std::array::from_fn(|c| probabilities[c * n + v]);
                if m.iter().any(|p| !(p.is_finite() && *p >= 0.0)) {
                    return 0;
                }
                semantic::accumulate(lp, &m, 0.0, alpha);
                semantic::normalize(lp);
                1
            })
            .sum();
        Ok(count)
    }

    pub fn states(&self) -> &[VertexState] {
        &self.states
    }

    pub fn observed_count(&self) -> usize {
        debug_assert_eq!(self.observed, self.states.iter().filter(|s| s.observed()).count());
        self.observed
    }

    pub fn observed_fraction(&self) -> f64 {
        self.observed_count() as f64 / self.states.len() as f64
    }

    /// Heights (metres), NaN where unobserved.
    pub fn heights(&self) -> Vec<f32> {
        self.states
            .iter()
            .map(|s| if s.observed() { s.height } else { f32::NAN })
            .collect()
    }

    /// The normalised log-posterior of a vertex.
    pub fn log_posterior(&self, vertex: usize) -> &[f32; NUM_CLASSES] {
        &self.log_post[vertex]
    }

    /// Arg-max labels, `NO_LABEL` where unobserved.
    pub fn labels(&self) -> Vec<u8> {
        self.states
            .iter()
            .zip(&self.log_post)
            .map(|(s, lp)| if s.observed() { semantic::argmax(lp) } else { NO_LABEL })
            .collect()
    }

    /// Posterior probabilities, shape (C, rows, cols), NaN where unobserved.
    pub fn probabilities(&self) -> Vec<f32> {
        let n = self.states.len();
        let mut out = vec![f32::NAN; n * NUM_CLASSES];
        for (v, (s, lp)) in self.states.iter().zip(&self.log_post).enumerate() {
            if s.observed() {
                for (c, p) in semantic::probabilities(lp).iter().enumerate() {
                    out[c * n + v] = *p;
                }
            }
        }
        out
    }

    /// The fused map as a height-map image (fused sRGB colour, heights, labels).
    pub fn to_image(&self) -> HeightMapImage {
        HeightMapImage {
            grid: self.grid,
            rgb: self
                .states
                .iter()
                .map(|s| {
                    if s.observed() {
                        encode_rgb(glam::Vec3::from(s.color))
                    } else {
                        [0, 0, 0]
                    }
                })
                .collect(),
            height: self.heights(),
            labels: self.labels(),
            instances: vec![0; self.states.len()],
        }
    }
}

/// Writes one element per 4 KiB page so the pages are resident.
fn prefault<T: Copy + Default>(v: &mut [T]) {
    let step = (4096 / std::mem::size_of::<T>().max(1)).max(1);
    for i in (0..v.len()).step_by(step) {
        v[i] = T::default();
    }
    // Keep the writes (the allocator's zero pages would make them look redundant).
    std::hint::black_box(v);
}
