//! Pixel-to-mesh correspondence by forward projection: each valid pixel is
//! back-projected with its depth and pose, and the grid cell triangle under
//! the point (cells split along the (r, c)-(r+1, c+1) diagonal) gives the
//! three vertices it measures and their barycentric weights.
//!
//! Side walls carry no information about a height map's top surface and
//! would drag edges down, so pixels whose surface normal (from neighbouring
//! pixels, taking on each axis the neighbour on the same surface) is
//! steeper than `max_slope_deg` are rejected for geometry — unless the
//! sensor's depth noise (`depth_noise_m`) makes the normal unreliable at
//! pixel scale, in which case the robust vertex update copes on its own.
//!
//! Measurements are compact (32 bytes) and stored, while they are made, in
//! buckets by image chunk and grid stripe, so that the update passes read
//! each stripe's measurements in pixel order, contiguously, without
//! scanning the others. On x86-64 four pixels are measured at once (SSE2,
//! from camera-frame points stored one array per coordinate with NaN
//! padding, so neighbours are plain loads), giving the per-pixel path's
//! bits exactly.
//!
//! Files: this one (measurements, buckets, the per-frame entry), `scalar`
//! (the per-pixel reference path), `simd` (four pixels at once), `cache`
//! (reusing a frame's measurements between its depth and label passes).

use glam::{Mat3A, Vec3A};
use rayon::prelude::*;

use super::{FrameInput, FrameStats, FusionConfig, STRIPE_ROWS, VertexState};
use crate::geometry::Grid;
use cache::MeasuredInputs;

mod cache;
mod scalar;
#[cfg(target_arch = "x86_64")]
mod simd;

/// Image row chunks measured in parallel (each appends to its own buckets).
const CHUNKS: usize = 8;

const UPPER: u8 = 1;
const WALL: u8 = 2;

/// One pixel's measurement.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Measurement {
    /// Index of the cell's top-left vertex (r0, c0).
    pub v0: u32,
    /// Fractional position in the cell: a along rows, b along columns.
    pub a: f32,
    /// Fractional position along columns (with `a` along rows).
    pub b: f32,
    /// Measured height (world z).
    pub z: f32,
    /// Information 1 / sigma^2 for geometry.
    pub info: f32,
    /// Gate of the robust update (metres).
    pub gate: f32,
    /// sRGB colour of the pixel.
    pub rgb: [u8; 3],
    flags: u8,
    /// Pixel index (row-major), for the per-pixel class probabilities.
    pub px: u32,
}

impl Measurement {
    /// Rejected as a side wall for geometry.
    pub fn wall(&self) -> bool {
        self.flags & WALL != 0
    }

    /// The triangle's vertices, their barycentric weights, and their
    /// (row, col) offsets from the cell's top-left vertex.
    #[inline(always)]
    pub fn triangle(&self, cols: u32) -> ([u32; 3], [f32; 3], [(f32, f32); 3]) {
        let (v0, a, b) = (self.v0, self.a, self.b);
        if self.flags & UPPER != 0 {
            (
                [v0, v0 + 1, v0 + cols + 1],
                [1.0 - b, b - a, a],
                [(0.0, 0.0), (0.0, 1.0), (1.0, 1.0)],
            )
        } else {
            (
                [v0, v0 + cols + 1, v0 + cols],
                [1.0 - a, b, a - b],
                [(0.0, 0.0), (1.0, 1.0), (1.0, 0.0)],
            )
        }
    }

    /// Height of the current mesh under the measurement (interpolated when
    /// all three vertices are observed, else the measured height).
    #[inline(always)]
    pub fn surface_height(&self, states: &[VertexState], vertices: &[u32; 3], bary: &[f32; 3]) -> f32 {
        let s = vertices.map(|v| &states[v as usize]);
        if s.iter().all(|s| s.observed()) {
            bary[0] * s[0].height + bary[1] * s[1].height + bary[2] * s[2].height
        } else {
            self.z
        }
    }
}

/// Per-frame buffers, reused so frames allocate nothing once warm.
#[derive(Default)]
pub(super) struct Scratch {
    /// `buckets[chunk][stripe]`: the valid measurements of the chunk's
    /// pixels with a vertex in the stripe, in pixel order (a measurement
    /// whose triangle spans two stripes is in both).
    pub(super) buckets: Vec<Vec<Vec<Measurement>>>,
    /// Camera-frame points per chunk (its rows and one either side).
    points: Vec<ChunkPoints>,
    cached: MeasuredInputs,
}

/// Camera-frame points of an image chunk's rows and the row either side,
/// one array per coordinate, each row padded with NaN (invalid) on both
/// sides: a pixel's neighbours, inside the image or not, are plain loads,
/// and four pixels' are one load.
#[derive(Default)]
struct ChunkPoints {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    stride: usize,
}

/// Columns of padding before a row's first pixel (its left neighbour).
const PAD_LEFT: usize = 1;

impl ChunkPoints {
    /// Index of pixel u of the chunk's `row` (0 = the row above the chunk).
    #[inline(always)]
    fn index(&self, row: usize, u: usize) -> usize {
        row * self.stride + PAD_LEFT + u
    }

    #[inline(always)]
    fn at(&self, i: usize) -> Option<Vec3A> {
        let z = self.z[i];
        (!z.is_nan()).then(|| Vec3A::new(self.x[i], self.y[i], z))
    }
}

/// Everything a pixel's measurement depends on besides its neighbourhood.
struct Projection {
    width: usize,
    height: usize,
    inv_fx: f32,
    inv_fy: f32,
    cx: f32,
    cy: f32,
    min_depth: f32,
    max_depth: f32,
    rotation: Mat3A,
    origin: Vec3A,
    cos2: f32,
    noise: f32,
    rows: i32,
    cols: i32,
    inv_cell: f32,
    x0: f32,
    y0: f32,
    gate_sigmas: f32,
    gate_min: f32,
    sigma_base: f32,
    sigma_lin: f32,
    sigma_k: f32,
    sigma_floor: f32,
}

/// What the measuring of one pixel found (before it is bucketed).
#[derive(Clone, Copy)]
struct Found {
    r0: i32,
    c0: i32,
    a: f32,
    b: f32,
    z: f32,
    info: f32,
    gate: f32,
    wall: bool,
}

impl Scratch {
    /// Computes every valid pixel's measurement and buckets it by grid stripe.
    pub(super) fn measure(&mut self, frame: &FrameInput, grid: &Grid, config: &FusionConfig) -> FrameStats {
        if self.cached.matches(frame, grid, config) {
            return self.cached.stats;
        }
        let stats = self.measure_with(frame, grid, config, true);
        self.cached.store(frame, grid, config, stats);
        stats
    }

    /// `measure` without the cache; `four_at_once` picks the vectorised
    /// path where the target has one (it gives the same bits as the
    /// per-pixel path, which tests check).
    fn measure_with(
        &mut self,
        frame: &FrameInput,
        grid: &Grid,
        config: &FusionConfig,
        four_at_once: bool,
    ) -> FrameStats {
        let k = frame.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let stripes = (grid.rows as usize).div_ceil(STRIPE_ROWS);
        self.buckets.resize_with(CHUNKS, Vec::new);
        for chunk in &mut self.buckets {
            chunk.resize_with(stripes, Vec::new);
            for b in chunk.iter_mut() {
                b.clear();
            }
        }
        // Grid coordinates in f32 relative to the grid origin: sub-micrometre
        // precision over maps of several metres.
        let projection = Projection {
            width: w,
            height: h,
            inv_fx: 1.0 / k.fx as f32,
            inv_fy: 1.0 / k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            min_depth: config.min_depth_m as f32,
            max_depth: config.max_depth_m as f32,
            rotation: Mat3A::from(frame.pose.rotation.as_mat3()),
            origin: frame.pose.translation.as_vec3a(),
            cos2: config.max_slope_deg.to_radians().cos().powi(2) as f32,
            noise: config.depth_noise_m as f32,
            rows: grid.rows as i32,
            cols: grid.cols as i32,
            inv_cell: (1.0 / grid.cell) as f32,
            x0: grid.x_min as f32,
            y0: grid.y_max as f32,
            gate_sigmas: config.gate_sigmas as f32,
            gate_min: config.gate_min_m as f32,
            sigma_base: config.sigma_base_m as f32,
            sigma_lin: config.sigma_per_m as f32,
            sigma_k: config.sigma_per_m2 as f32,
            sigma_floor: config.depth_noise_m as f32,
        };
        let rows_per_chunk = h.div_ceil(CHUNKS);
        self.points.resize_with(CHUNKS, ChunkPoints::default);
        let counts: Vec<(usize, usize)> = self
            .buckets
            .par_iter_mut()
            .zip(self.points.par_iter_mut())
            .enumerate()
            .map(|(chunk, (buckets, points))| {
                let v_start = (chunk * rows_per_chunk).min(h);
                let v_end = (v_start + rows_per_chunk).min(h);
                projection.measure_chunk(frame, v_start..v_end, points, buckets, four_at_once)
            })
            .collect();
        FrameStats {
            measurements: counts.iter().map(|c| c.0).sum(),
            walls: counts.iter().map(|c| c.1).sum(),
            label_vertices: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use glam::{DVec3, dvec3};

    use super::*;
    use crate::geometry::{Intrinsics, Pose};
    use crate::random::Rng;

    fn bits(m: &Measurement) -> (u32, [u32; 6], [u8; 3], u8, u32) {
        let f = [m.a, m.b, m.z, m.info, m.gate, 0.0].map(f32::to_bits);
        (m.v0, f, m.rgb, m.flags, m.px)
    }

    /// A table top with boxes (walls), seen obliquely, with holes, zeros,
    /// infinities, negative depth, and noise or (odd seeds) quantisation.
    fn frame(seed: u64, w: u32, h: u32, noise_m: f32) -> (Intrinsics, Pose, Vec<f32>, Vec<[u8; 3]>) {
        let mut rng = Rng::new(seed);
        let k = Intrinsics::from_fov(w, h, 60.0, 45.0);
        let eye = dvec3(rng.uniform(-0.05, 0.05), rng.uniform(-0.35, -0.25), 0.4);
        let pose = Pose::from_forward_right(eye, DVec3::new(rng.uniform(-0.2, 0.2), 0.6, -0.5), DVec3::X);
        let mut depth = vec![0.0f32; (w * h) as usize];
        for v in 0..h {
            for u in 0..w {
                let base = 0.45 + 0.002 * v as f32 - 0.0005 * u as f32;
                // Boxes: steps in depth over blocks of pixels.
                let step = if (u / 7 + v / 5) % 3 == 0 { -0.04 } else { 0.0 };
                depth[(v * w + u) as usize] = match rng.uniform(0.0, 1.0) {
                    x if x < 0.03 => f32::NAN,
                    x if x < 0.04 => 0.0,
                    x if x < 0.045 => f32::INFINITY,
                    x if x < 0.05 => -0.3,
                    // Millimetre steps, as a sensor quantises: equal depth
                    // differences on either side are common.
                    _ if seed % 2 == 1 => ((base + step) * 1000.0).round() / 1000.0,
                    _ => base + step + noise_m * rng.uniform_f32(-1.0, 1.0),
                };
            }
        }
        let rgb = (0..w * h).map(|i| [i as u8, (i / 3) as u8, 7]).collect();
        (k, pose, depth, rgb)
    }

    /// The four-pixel path gives the per-pixel path's measurements, bit for
    /// bit, in the same order: on widths that are and are not multiples of
    /// four, with and without depth noise, on grids the points overhang.
    #[test]
    fn four_at_once_equals_per_pixel() {
        let mut total = 0;
        for (seed, w, h, noise, size_m, resolution) in [
            (1, 64, 48, 0.0f32, 0.6, 601),
            (2, 37, 23, 0.0, 0.3, 301),
            (3, 41, 30, 0.0, 0.6, 257),
            (6, 41, 30, 0.002, 0.6, 257),
            (4, 80, 60, 0.0005, 0.2, 129),
        ] {
            let (k, pose, depth, rgb) = frame(seed, w, h, noise);
            let grid = Grid::square(-0.5 * size_m, 0.1 - 0.5 * size_m, size_m, resolution);
            let config = FusionConfig {
                depth_noise_m: noise as f64,
                ..FusionConfig::default()
            };
            let input = FrameInput {
                intrinsics: &k,
                pose: &pose,
                depth: &depth,
                rgb: Some(&rgb),
            };
            let (mut lanes, mut single) = (Scratch::default(), Scratch::default());
            let a = lanes.measure_with(&input, &grid, &config, true);
            let b = single.measure_with(&input, &grid, &config, false);
            assert_eq!((a.measurements, a.walls), (b.measurements, b.walls), "seed {seed}");
            assert!(a.walls > 0 && a.measurements > a.walls, "seed {seed}: {a:?}");
            for (ca, cb) in lanes.buckets.iter().zip(&single.buckets) {
                for (ba, bb) in ca.iter().zip(cb) {
                    let (ba, bb): (Vec<_>, Vec<_>) = (ba.iter().map(bits).collect(), bb.iter().map(bits).collect());
                    assert_eq!(ba, bb, "seed {seed}");
                    total += ba.len();
                }
            }
            // Some points fall off the grid.
            assert!(a.measurements < depth.iter().filter(|d| d.is_finite() && **d > 0.0).count());
        }
        assert!(total > 5000, "{total}");
    }
    /// A sigma(z) with a linear term (the Kinect v1 preset's, whose
    /// minimum is at 0.4 m): every measurement's information is 1 /
    /// sigma(z)^2 and its gate gate_sigmas * sigma(z) at its pixel's depth,
    /// against `FusionConfig::sigma` in f64, on both paths, bit-equal.
    #[test]
    fn measurements_carry_the_configured_sigma_of_depth() {
        let (k, pose, depth, rgb) = frame(6, 41, 30, 0.002);
        let grid = Grid::square(-0.3, -0.2, 0.6, 257);
        let config = FusionConfig {
            sigma_base_m: 0.001504,
            sigma_per_m: -0.00152,
            sigma_per_m2: 0.0019,
            gate_min_m: 0.0,
            ..FusionConfig::default()
        };
        let input = FrameInput {
            intrinsics: &k,
            pose: &pose,
            depth: &depth,
            rgb: Some(&rgb),
        };
        let (mut lanes, mut single) = (Scratch::default(), Scratch::default());
        lanes.measure_with(&input, &grid, &config, true);
        single.measure_with(&input, &grid, &config, false);
        let collect = |s: &Scratch| -> Vec<Measurement> { s.buckets.iter().flatten().flatten().copied().collect() };
        let (a, b) = (collect(&lanes), collect(&single));
        assert_eq!(
            a.iter().map(bits).collect::<Vec<_>>(),
            b.iter().map(bits).collect::<Vec<_>>()
        );
        assert!(a.len() > 500, "{}", a.len());
        let mut sigmas = Vec::new();
        for m in &a {
            let sigma = config.sigma(f64::from(depth[m.px as usize]));
            let info = 1.0 / (sigma * sigma);
            assert!((f64::from(m.info) / info - 1.0).abs() < 1e-5, "{} vs {info}", m.info);
            assert!((f64::from(m.gate) / (3.0 * sigma) - 1.0).abs() < 1e-5);
            sigmas.push(sigma);
        }
        // The frame's depths (0.4-0.55 m) span the curve's minimum region.
        let (lo, hi) = sigmas
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), &s| (l.min(s), h.max(s)));
        assert!(lo >= 0.0012 - 1e-9 && hi > lo, "{lo} {hi}");
    }
}
