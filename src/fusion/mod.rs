//! The fusion engine: height-map fusion of depth frames into a grid mesh
//! (in the spirit of Height Map Fusion, Zienkiewicz et al. 3DV 2016) and
//! Bayesian per-vertex semantic label fusion exactly as the seed paper
//! writes it.
//!
//! - [`HeightMapFusion`]: the state — per vertex a height estimate and its
//!   information, colour, an observed flag and a class log-posterior, on a
//!   regular grid (two triangles per cell).
//! - [`LabelLayer`]: one more class posterior over a map's geometry with a
//!   decay of its own, fused from the same correspondence (the alpha
//!   study).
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
//! size). For speed: measurements are stored by value in per-stripe
//! buckets (read contiguously), `integrate_labels` right after
//! `integrate_depth` of the same frame reuses its correspondence, the
//! map-sized arrays live on transparent huge pages and the update loops
//! prefetch the vertices a few measurements ahead, and the label update
//! uses a vectorised exp / ln (`semantic`). Updates are applied per
//! horizontal stripe of the grid in parallel, and within a vertex in pixel
//! order, so fused maps are byte-identical whatever the thread count.
//!
//! Out of scope (as in the project plan): HMF's multi-scale dynamic level of
//! detail, ORB-SLAM tracking and monocular motion stereo; poses are ground
//! truth or perturbed ground truth.

mod config;
mod correspondence;
mod height;
pub mod noise;
pub mod pooling;
pub mod semantic;

use rayon::prelude::*;

pub use correspondence::Measurement;
pub use height::{UpdateRule, VertexState};

pub use config::FusionConfig;

use crate::classes::{NO_LABEL, NUM_CLASSES};
use crate::colour::{encode_rgb, srgb_lut};
use crate::frame::HeightMapImage;
use crate::geometry::{Grid, Intrinsics, Pose, PoseError};

/// Grid rows per stripe: the unit of parallel, deterministic updates.
const STRIPE_ROWS: usize = 16;

/// Errors of frame integration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FusionError {
    /// The camera pose is not a rigid transform.
    #[error("invalid camera pose: {0}")]
    Pose(#[from] PoseError),
    /// An image or array has the wrong number of values.
    #[error("{what} has {found} values, expected {expected}")]
    Size {
        /// Which input.
        what: &'static str,
        /// Values it should have.
        expected: usize,
        /// Values it has.
        found: usize,
    },
    /// Vertex probabilities of the wrong shape.
    #[error("vertex probabilities must have shape ({NUM_CLASSES}, rows, cols)")]
    VertexProbabilities,
}

/// One frame for fusion.
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    /// The pinhole camera of the depth image.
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
    /// The vertex grid.
    pub grid: Grid,
    /// The fusion parameters.
    pub config: FusionConfig,
    states: Vec<VertexState>,
    /// Number of observed vertices (kept up to date by the geometry pass,
    /// so coverage checks after every frame cost nothing).
    observed: usize,
    /// The class posterior (its decay is `config.alpha`).
    posterior: Posterior,
    /// Per-pixel scratch, reused across frames.
    scratch: correspondence::Scratch,
}

impl HeightMapFusion {
    /// An empty map on `grid`.
    pub fn new(grid: Grid, config: FusionConfig) -> HeightMapFusion {
        // Every page is written now (zero-filled allocations are mapped
        // lazily), so per-frame cost stays independent of the map's size.
        let states = map_sized(grid.len(), VertexState::default());
        HeightMapFusion {
            grid,
            config,
            states,
            observed: 0,
            posterior: Posterior::new(&grid),
            scratch: correspondence::Scratch::default(),
        }
    }

    /// A second class posterior over this map's geometry, with distance
    /// decay `alpha`, that no frame has reached yet (fuse into it with
    /// [`integrate_layer_labels`](HeightMapFusion::integrate_layer_labels)).
    pub fn label_layer(&self, alpha: f64) -> LabelLayer {
        LabelLayer {
            alpha,
            posterior: Posterior::new(&self.grid),
        }
    }

    /// Fuses a frame's depth (and colour) into the geometry.
    pub fn integrate_depth(&mut self, frame: &FrameInput) -> Result<FrameStats, FusionError> {
        self.fuse(frame, None, Pass::Geometry, None)
    }

    /// Fuses per-pixel class probabilities (C, H, W) onto the current mesh,
    /// without changing the geometry.
    pub fn integrate_labels(&mut self, frame: &FrameInput, probabilities: &[f32]) -> Result<FrameStats, FusionError> {
        self.fuse(frame, Some(probabilities), Pass::Labels, None)
    }

    /// Geometry, then labels onto the updated mesh, from one correspondence pass.
    pub fn integrate(&mut self, frame: &FrameInput, probabilities: Option<&[f32]>) -> Result<FrameStats, FusionError> {
        let pass = if probabilities.is_some() {
            Pass::Both
        } else {
            Pass::Geometry
        };
        self.fuse(frame, probabilities, pass, None)
    }

    /// Fuses per-pixel class probabilities (C, H, W) into each of `layers`
    /// on the current mesh, as [`integrate_labels`](HeightMapFusion::integrate_labels)
    /// does into the map's own posterior but with each layer's alpha; the
    /// geometry is unchanged. Right after `integrate_depth` or
    /// `integrate_labels` of the same frame it reuses their correspondence,
    /// so each layer gets the bits of a second map fused with its alpha, at
    /// the cost of its label update alone (the layers in parallel).
    pub fn integrate_layer_labels(
        &mut self,
        layers: &mut [LabelLayer],
        frame: &FrameInput,
        probabilities: &[f32],
    ) -> Result<FrameStats, FusionError> {
        if let Some(layer) = layers.iter().find(|l| l.posterior.states.len() != self.grid.len()) {
            return Err(FusionError::Size {
                what: "label layer",
                expected: self.grid.len(),
                found: layer.posterior.states.len(),
            });
        }
        self.fuse(frame, Some(probabilities), Pass::Labels, Some(layers))
    }

    /// One frame's pass: labels go into `layers` (each with its alpha), or
    /// into the map's own posterior where it is None.
    fn fuse(
        &mut self,
        frame: &FrameInput,
        probs: Option<&[f32]>,
        pass: Pass,
        layers: Option<&mut [LabelLayer]>,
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
        let mut stats = self.scratch.measure(frame, &self.grid, &self.config);
        let cols = self.grid.cols;
        let chunk = STRIPE_ROWS * cols as usize;
        let rule = UpdateRule {
            higher_share: self.config.higher_share as f32,
        };
        let buckets = &self.scratch.buckets;
        if pass != Pass::Labels {
            let newly_observed: usize = self
                .states
                .par_chunks_mut(chunk)
                .enumerate()
                .map(|(s, states)| {
                    update_geometry_stripe(states, s * chunk, buckets.iter().map(|b| &b[s][..]), cols, rule)
                })
                .sum();
            self.observed += newly_observed;
        }
        if let (Some(probs), true) = (probs, pass != Pass::Geometry) {
            let label = LabelPass {
                states: &self.states,
                buckets,
                probs,
                pixels: n,
                cols,
                cell_m: self.grid.cell as f32,
            };
            stats.label_vertices = match layers {
                None => label.update(&mut self.posterior, self.config.alpha as f32),
                // Every layer updates the same vertices (which ones a frame
                // reaches does not depend on alpha).
                Some(layers) => layers
                    .par_iter_mut()
                    .map(|l| label.update(&mut l.posterior, l.alpha as f32))
                    .max()
                    .unwrap_or(0),
            };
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
            .posterior
            .states
            .par_iter_mut()
            .enumerate()
            .map(|(v, label)| {
                let lp = &mut label.log_post;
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

    /// The arg-max labels the map would have if `probabilities` (C, rows,
    /// cols) were fused now by [`integrate_vertex_probabilities`]
    /// (the same update, d = 0), without changing the map: the hybrid
    /// method's view-based posterior plus only the *latest* map pass, so a
    /// new pass replaces the previous one instead of piling correlated
    /// evidence up. NaN entries (vertices not admitted) keep their
    /// posterior; unobserved vertices are `NO_LABEL`.
    ///
    /// [`integrate_vertex_probabilities`]: HeightMapFusion::integrate_vertex_probabilities
    pub fn labels_with_vertex_probabilities(&self, probabilities: &[f32]) -> Result<Vec<u8>, FusionError> {
        let n = self.grid.len();
        if probabilities.len() != n * NUM_CLASSES {
            return Err(FusionError::VertexProbabilities);
        }
        Ok(self
            .states
            .par_iter()
            .enumerate()
            .map(|(v, s)| {
                if !s.observed() {
                    return NO_LABEL;
                }
                semantic::argmax(&self.log_posterior_with(v, probabilities))
            })
            .collect())
    }

    /// The posterior probabilities (C, rows, cols) that
    /// [`labels_with_vertex_probabilities`] takes its arg-max of, NaN where
    /// unobserved.
    ///
    /// [`labels_with_vertex_probabilities`]: HeightMapFusion::labels_with_vertex_probabilities
    pub fn probabilities_with_vertex_probabilities(&self, probabilities: &[f32]) -> Result<Vec<f32>, FusionError> {
        let n = self.grid.len();
        if probabilities.len() != n * NUM_CLASSES {
            return Err(FusionError::VertexProbabilities);
        }
        let mut out = vec![f32::NAN; n * NUM_CLASSES];
        for (v, s) in self.states.iter().enumerate() {
            if s.observed() {
                let p = semantic::probabilities(&self.log_posterior_with(v, probabilities));
                for (c, p) in p.iter().enumerate() {
                    out[c * n + v] = *p;
                }
            }
        }
        Ok(out)
    }

    /// Vertex `v`'s normalised log-posterior with `probabilities`' entry
    /// fused at d = 0 (unchanged where the entry is NaN or negative).
    fn log_posterior_with(&self, v: usize, probabilities: &[f32]) -> [f32; NUM_CLASSES] {
        let n = self.grid.len();
        let mut lp = self.posterior.states[v].log_post;
        let m: [f32; NUM_CLASSES] = std::array::from_fn(|c| probabilities[c * n + v]);
        if m.iter().all(|p| p.is_finite() && *p >= 0.0) {
            semantic::accumulate(&mut lp, &m, 0.0, self.config.alpha as f32);
            semantic::normalize(&mut lp);
        }
        lp
    }

    /// Geometry and colour of every vertex, row-major.
    pub fn states(&self) -> &[VertexState] {
        &self.states
    }

    /// Vertices that any measurement reached.
    pub fn observed_count(&self) -> usize {
        debug_assert_eq!(self.observed, self.states.iter().filter(|s| s.observed()).count());
        self.observed
    }

    /// The observed share of the vertices.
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
        &self.posterior.states[vertex].log_post
    }

    /// Frames whose labels reached a vertex.
    pub fn label_frames(&self, vertex: usize) -> u32 {
        self.posterior.states[vertex].frames
    }

    /// Arg-max labels, `NO_LABEL` where unobserved.
    pub fn labels(&self) -> Vec<u8> {
        self.labels_of(&self.posterior)
    }

    /// Arg-max labels of a layer over this map, `NO_LABEL` where unobserved.
    pub fn layer_labels(&self, layer: &LabelLayer) -> Vec<u8> {
        self.labels_of(&layer.posterior)
    }

    fn labels_of(&self, posterior: &Posterior) -> Vec<u8> {
        self.states
            .iter()
            .zip(&posterior.states)
            .map(|(s, l)| {
                if s.observed() {
                    semantic::argmax(&l.log_post)
                } else {
                    NO_LABEL
                }
            })
            .collect()
    }

    /// Posterior probabilities, shape (C, rows, cols), NaN where unobserved.
    pub fn probabilities(&self) -> Vec<f32> {
        let n = self.states.len();
        let mut out = vec![f32::NAN; n * NUM_CLASSES];
        for (v, (s, l)) in self.states.iter().zip(&self.posterior.states).enumerate() {
            if s.observed() {
                for (c, p) in semantic::probabilities(&l.log_post).iter().enumerate() {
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

/// Class log-posteriors of every vertex (and the slot of each one's frame
/// product), with the per-stripe lists of the vertices a frame touched.
struct Posterior {
    states: Vec<semantic::LabelState>,
    /// Per stripe: the vertices the frame touched and their likelihood products.
    touched: Vec<Vec<semantic::FrameProduct>>,
    /// The latest label pass (0: none yet).
    stamp: u32,
}

impl Posterior {
    fn new(grid: &Grid) -> Posterior {
        Posterior {
            states: map_sized(grid.len(), semantic::LabelState::default()),
            touched: vec![Vec::new(); (grid.rows as usize).div_ceil(STRIPE_ROWS)],
            stamp: 0,
        }
    }
}

/// A second class posterior over a [`HeightMapFusion`]'s geometry, with a
/// distance decay (alpha) of its own: the benchmark's alpha study fuses
/// every frame's labels with several alphas, and the correspondence and
/// geometry, which do not depend on alpha, are computed once.
pub struct LabelLayer {
    /// The distance decay of the likelihood (1/m).
    pub alpha: f64,
    posterior: Posterior,
}

impl LabelLayer {
    /// The normalised log-posterior of a vertex.
    pub fn log_posterior(&self, vertex: usize) -> &[f32; NUM_CLASSES] {
        &self.posterior.states[vertex].log_post
    }

    /// Frames whose labels reached a vertex.
    pub fn label_frames(&self, vertex: usize) -> u32 {
        self.posterior.states[vertex].frames
    }
}

/// Geometry update of one stripe of vertices (global indices from `first`)
/// from the stripe's measurements, in pixel order; returns how many
/// vertices it observed for the first time.
// Not inlined: one call per stripe, and a named frame in profiles.
#[inline(never)]
fn update_geometry_stripe<'a>(
    states: &mut [VertexState],
    first: usize,
    measurements: impl Iterator<Item = &'a [Measurement]>,
    cols: u32,
    rule: UpdateRule,
) -> usize {
    let (lo, hi) = (first as u32, (first + states.len()) as u32);
    let lut = srgb_lut();
    let mut newly = 0;
    for bucket in measurements {
        for (i, m) in bucket.iter().enumerate() {
            if let Some(ahead) = bucket.get(i + PREFETCH_AHEAD) {
                prefetch_triangle(states, ahead.v0.wrapping_sub(lo), cols);
            }
            if m.wall() {
                continue;
            }
            let (vertices, bary, _) = m.triangle(cols);
            let rgb = m.rgb.map(|c| lut[c as usize]);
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
    }
    newly
}

/// What the label update of every stripe shares: one frame's measurements
/// on the current mesh.
struct LabelPass<'a> {
    states: &'a [VertexState],
    /// Per pixel chunk, per stripe: the frame's measurements.
    buckets: &'a [Vec<Vec<Measurement>>],
    /// Class probabilities (C, H, W).
    probs: &'a [f32],
    pixels: usize,
    cols: u32,
    cell_m: f32,
}

impl LabelPass<'_> {
    /// Fuses the frame into `posterior` with decay `alpha`, stripes in
    /// parallel; returns how many vertices it updated.
    fn update(&self, posterior: &mut Posterior, alpha: f32) -> usize {
        // A new stamp per label pass marks which vertices it has touched.
        posterior.stamp = posterior.stamp.wrapping_add(1).max(1);
        let stamp = posterior.stamp;
        let chunk = STRIPE_ROWS * self.cols as usize;
        posterior
            .states
            .par_chunks_mut(chunk)
            .zip(posterior.touched.par_iter_mut())
            .enumerate()
            .for_each(|(s, (labels, touched))| {
                let measurements = self.buckets.iter().map(|b| &b[s][..]);
                self.update_stripe(labels, touched, s * chunk, measurements, alpha, stamp)
            });
        posterior.touched.iter().map(Vec::len).sum()
    }

    /// Label update of one stripe (global indices from `first`): every
    /// pixel's likelihood multiplies into the frame product of the vertices
    /// of its face; then the touched vertices fold and normalise.
    #[inline(never)]
    fn update_stripe<'a>(
        &self,
        labels: &mut [semantic::LabelState],
        touched: &mut Vec<semantic::FrameProduct>,
        first: usize,
        measurements: impl Iterator<Item = &'a [Measurement]>,
        alpha: f32,
        stamp: u32,
    ) {
        touched.clear();
        let (lo, hi) = (first as u32, (first + labels.len()) as u32);
        let (n, cell) = (self.pixels, self.cell_m);
        for bucket in measurements {
            for (i, m) in bucket.iter().enumerate() {
                if let Some(ahead) = bucket.get(i + PREFETCH_AHEAD) {
                    prefetch_triangle(labels, ahead.v0.wrapping_sub(lo), self.cols);
                    prefetch_triangle(self.states, ahead.v0, self.cols);
                }
                let px = m.px as usize;
                let dist: [f32; NUM_CLASSES] = std::array::from_fn(|c| self.probs[c * n + px]);
                if dist.iter().any(|p| !(p.is_finite() && *p >= 0.0)) {
                    continue;
                }
                let (vertices, bary, offsets) = m.triangle(self.cols);
                let z_hit = m.surface_height(self.states, &vertices, &bary);
                // A point far below the mesh (the table under a wing, seen
                // obliquely) was not seen through these faces: its ray crossed
                // the mesh elsewhere.
                if (m.z - z_hit).abs() > m.gate {
                    continue;
                }
                // Distances from the hit point to the three vertices, and their
                // decays exp(-alpha d), computed together (vectorised).
                let mut d = [0.0f32; 4];
                for k in 0..3 {
                    let state = &self.states[vertices[k] as usize];
                    let dz = if state.observed() { state.height - z_hit } else { 0.0 };
                    let (dr, dc) = (offsets[k].0 - m.a, offsets[k].1 - m.b);
                    d[k] = ((dr * dr + dc * dc) * cell * cell + dz * dz).sqrt();
                }
                let decay = semantic::exp4_f32(d.map(|d| -alpha * d));
                for k in 0..3 {
                    let v = vertices[k];
                    if v < lo || v >= hi {
                        continue;
                    }
                    let local = v - lo;
                    let g = semantic::likelihood_from_decay(&dist, decay[k]);
                    let label = &mut labels[local as usize];
                    match label.slot(stamp, touched.len()) {
                        Some(slot) => touched[slot].multiply(&mut label.log_post, g),
                        None => touched.push(semantic::FrameProduct::new(local, g)),
                    }
                }
            }
        }
        // Fold in and normalise only the vertices this frame touched.
        for (i, product) in touched.iter().enumerate() {
            if let Some(ahead) = touched.get(i + PREFETCH_AHEAD) {
                prefetch(labels, ahead.vertex as usize);
            }
            let label = &mut labels[product.vertex as usize];
            product.finish(&mut label.log_post);
            label.frames += 1;
        }
    }
}

/// How many measurements ahead the update loops prefetch vertex state:
/// the vertices a frame touches are scattered over a map far larger than
/// the caches, and their addresses are known in advance.
const PREFETCH_AHEAD: usize = 8;

/// Prefetches `items[index]` (a hint: out-of-range indices are ignored).
#[inline(always)]
fn prefetch<T>(items: &[T], index: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(item) = items.get(index) {
        // SAFETY: a prefetch of a valid address; it has no effect on memory.
        unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((item as *const T).cast()) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (items, index);
}

/// Prefetches the state of a cell's vertices in its two rows.
#[inline(always)]
fn prefetch_triangle<T>(items: &[T], v0: u32, cols: u32) {
    prefetch(items, v0 as usize);
    prefetch(items, v0 as usize + 1);
    prefetch(items, v0 as usize + cols as usize);
    prefetch(items, v0 as usize + cols as usize + 1);
}

/// A map-sized array filled with `value`, on transparent huge pages where
/// the OS offers them: a frame's vertices are scattered over the whole
/// array, and with 4 KiB pages most of their accesses would miss the TLB.
/// Every page is written now, so frames never pay for first touches.
fn map_sized<T: Copy>(n: usize, value: T) -> Vec<T> {
    let mut v: Vec<T> = Vec::with_capacity(n);
    advise_huge_pages(v.as_mut_ptr().cast(), n * std::mem::size_of::<T>());
    v.resize(n, value);
    v
}

#[cfg(target_os = "linux")]
fn advise_huge_pages(ptr: *mut u8, bytes: usize) {
    const HUGE: usize = 2 << 20;
    let start = (ptr as usize).next_multiple_of(HUGE);
    let end = (ptr as usize + bytes) / HUGE * HUGE;
    if end > start {
        // SAFETY: advice on pages of an allocation this function's caller
        // owns; it changes how they are backed, never their contents.
        unsafe {
            libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_huge_pages(_ptr: *mut u8, _bytes: usize) {}
