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
//! scanning the others.

use glam::{Mat3A, Vec3A};
use rayon::prelude::*;

use super::{FrameInput, FrameStats, FusionConfig, STRIPE_ROWS, VertexState};
use crate::assets::material::srgb_to_linear;
use crate::geometry::Grid;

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
    points: Vec<Vec<Vec3A>>,
    cached: MeasuredInputs,
}

/// sRGB byte to linear, as a table.
pub fn srgb_lut() -> &'static [f32; 256] {
    static LUT: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    LUT.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as f32 / 255.0)))
}

impl Scratch {
    /// Computes every valid pixel's measurement and buckets it by grid stripe.
    pub(super) fn measure(&mut self, frame: &FrameInput, grid: &Grid, config: &FusionConfig) -> FrameStats {
        if self.cached.matches(frame, grid, config) {
            return self.cached.stats;
        }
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
        let rotation = Mat3A::from(frame.pose.rotation.as_mat3());
        let origin = frame.pose.translation.as_vec3a();
        let (inv_fx, inv_fy, cx, cy) = (1.0 / k.fx as f32, 1.0 / k.fy as f32, k.cx as f32, k.cy as f32);
        let (dmin, dmax) = (config.min_depth_m as f32, config.max_depth_m as f32);
        let depth = frame.depth;
        let cos2 = config.max_slope_deg.to_radians().cos().powi(2) as f32;
        let noise = config.depth_noise_m as f32;
        let (rows, cols) = (grid.rows as i32, grid.cols as i32);
        // Grid coordinates in f32 relative to the grid origin: sub-micrometre
        // precision over maps of several metres.
        let inv_cell = (1.0 / grid.cell) as f32;
        let (x0, y0) = (grid.x_min as f32, grid.y_max as f32);
        let (gate_sigmas, gate_min) = (config.gate_sigmas as f32, config.gate_min_m as f32);
        let (sigma_base, sigma_k, sigma_floor) = (
            config.sigma_base_m as f32,
            config.sigma_per_m2 as f32,
            config.depth_noise_m as f32,
        );
        let rows_per_chunk = h.div_ceil(CHUNKS);
        self.points.resize_with(CHUNKS, Vec::new);
        let counts: Vec<(usize, usize)> = self
            .buckets
            .par_iter_mut()
            .zip(self.points.par_iter_mut())
            .enumerate()
            .map(|(chunk, (buckets, points))| {
                let v_start = (chunk * rows_per_chunk).min(h);
                let v_end = (v_start + rows_per_chunk).min(h);
                // Camera-frame points of the chunk's rows plus one row either side.
                let (p_start, p_end) = (v_start.saturating_sub(1), (v_end + 1).min(h));
                points.clear();
                for v in p_start..p_end {
                    let ky = (v as f32 - cy) * inv_fy;
                    for u in 0..w {
                        let d = depth[v * w + u];
                        points.push(if d.is_finite() && d > dmin && d < dmax {
                            Vec3A::new((u as f32 - cx) * inv_fx * d, ky * d, d)
                        } else {
                            Vec3A::NAN
                        });
                    }
                }
                let at = |u: usize, v: usize| -> Option<Vec3A> {
                    let q = points[(v - p_start) * w + u];
                    (!q.z.is_nan()).then_some(q)
                };
                let (mut n_meas, mut n_wall) = (0, 0);
                for v in v_start..v_end {
                    for u in 0..w {
                        let i = v * w + u;
                        let Some(pc) = at(u, v) else {
                            continue;
                        };
                        let p = origin + rotation * pc;
                        let fr = (y0 - p.y) * inv_cell;
                        let fc = (p.x - x0) * inv_cell;
                        let (mut r0, mut c0) = (floor_i32(fr), floor_i32(fc));
                        // Points on the last row / column belong to the last cell.
                        if r0 == rows - 1 && fr <= (rows - 1) as f32 {
                            r0 = rows - 2;
                        }
                        if c0 == cols - 1 && fc <= (cols - 1) as f32 {
                            c0 = cols - 2;
                        }
                        if r0 < 0 || c0 < 0 || r0 >= rows - 1 || c0 >= cols - 1 {
                            continue;
                        }
                        let (a, b) = (fr - r0 as f32, fc - c0 as f32);
                        let sigma = (sigma_base + sigma_k * pc.z * pc.z).max(sigma_floor);
                        let wall = is_wall(pc, &at, w, h, u, v, &rotation, noise, cos2);
                        n_meas += 1;
                        n_wall += usize::from(wall);
                        let m = Measurement {
                            v0: (r0 * cols + c0) as u32,
                            a,
                            b,
                            z: p.z,
                            info: 1.0 / (sigma * sigma),
                            gate: (gate_sigmas * sigma).max(gate_min),
                            rgb: frame.rgb.map_or([0; 3], |c| c[i]),
                            flags: if b >= a { UPPER } else { 0 } | if wall { WALL } else { 0 },
                            px: i as u32,
                        };
                        // Vertices lie in rows r0 and r0 + 1: one or two stripes.
                        let s0 = r0 as usize / STRIPE_ROWS;
                        let s1 = (r0 as usize + 1) / STRIPE_ROWS;
                        buckets[s0].push(m);
                        if s1 != s0 {
                            buckets[s1].push(m);
                        }
                    }
                }
                (n_meas, n_wall)
            })
            .collect();
        let stats = FrameStats {
            measurements: counts.iter().map(|c| c.0).sum(),
            walls: counts.iter().map(|c| c.1).sum(),
            label_vertices: 0,
        };
        self.cached.store(frame, grid, config, stats);
        stats
    }
}

/// The inputs the current measurements were made from. Measurements depend
/// on nothing else, so `integrate_labels` called right after
/// `integrate_depth` with the same frame (or the reverse) reuses them
/// instead of repeating the correspondence; comparing and copying the
/// inputs costs a few percent of measuring them.
#[derive(Default)]
struct MeasuredInputs {
    /// None until the first frame is measured.
    intrinsics: Option<crate::geometry::Intrinsics>,
    pose: Option<crate::geometry::Pose>,
    grid: Option<Grid>,
    config: Option<FusionConfig>,
    depth: Vec<f32>,
    rgb: Option<Vec<[u8; 3]>>,
    stats: FrameStats,
}

impl MeasuredInputs {
    fn matches(&self, frame: &FrameInput, grid: &Grid, config: &FusionConfig) -> bool {
        self.intrinsics.as_ref() == Some(frame.intrinsics)
            && self.pose.as_ref() == Some(frame.pose)
            && self.grid.as_ref() == Some(grid)
            && self.config.as_ref() == Some(config)
            // Bitwise, so that NaN depth compares equal to itself.
            && bytemuck::cast_slice::<f32, u8>(&self.depth) == bytemuck::cast_slice::<f32, u8>(frame.depth)
            && self.rgb.as_deref().map(|c| c.as_flattened()) == frame.rgb.map(|c| c.as_flattened())
    }

    fn store(&mut self, frame: &FrameInput, grid: &Grid, config: &FusionConfig, stats: FrameStats) {
        self.intrinsics = Some(*frame.intrinsics);
        self.pose = Some(*frame.pose);
        self.grid = Some(*grid);
        if self.config.as_ref() != Some(config) {
            self.config = Some(config.clone());
        }
        self.depth.clear();
        self.depth.extend_from_slice(frame.depth);
        match (frame.rgb, &mut self.rgb) {
            (Some(src), Some(dst)) => {
                dst.clear();
                dst.extend_from_slice(src);
            }
            (Some(src), None) => self.rgb = Some(src.to_vec()),
            (None, dst) => *dst = None,
        }
        self.stats = stats;
    }
}

/// `x.floor() as i32` for finite x within i32's range, without the libm
/// call that `floor` is on baseline x86-64 (no SSE4.1 rounding).
#[inline(always)]
fn floor_i32(x: f32) -> i32 {
    let t = x as i32;
    t - i32::from((t as f32) > x)
}

/// Tangent towards the neighbour on the same surface along one image axis
/// (the neighbour whose depth is closer to the pixel's).
#[inline(always)]
fn tangent(p: Vec3A, before: Option<Vec3A>, after: Option<Vec3A>) -> Option<Vec3A> {
    match (before, after) {
        (Some(a), Some(b)) => {
            if (a.z - p.z).abs() <= (b.z - p.z).abs() {
                Some(p - a)
            } else {
                Some(b - p)
            }
        }
        (Some(a), None) => Some(p - a),
        (None, Some(b)) => Some(b - p),
        (None, None) => None,
    }
}

/// True if pixel (u, v), at camera-frame point `pc`, sees a surface steeper
/// than the wall threshold (`cos2` = cos^2 of the largest slope).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn is_wall(
    pc: Vec3A,
    cam_point: &impl Fn(usize, usize) -> Option<Vec3A>,
    w: usize,
    h: usize,
    u: usize,
    v: usize,
    rotation: &Mat3A,
    noise: f32,
    cos2: f32,
) -> bool {
    let tx = tangent(
        pc,
        (u > 0).then(|| cam_point(u - 1, v)).flatten(),
        (u + 1 < w).then(|| cam_point(u + 1, v)).flatten(),
    );
    let ty = tangent(
        pc,
        (v > 0).then(|| cam_point(u, v - 1)).flatten(),
        (v + 1 < h).then(|| cam_point(u, v + 1)).flatten(),
    );
    let (Some(tx), Some(ty)) = (tx, ty) else {
        return false;
    };
    if noise > 0.0 {
        // With depth noise comparable to the pixel spacing the normal is noise.
        let baseline = tx.length().min(ty.length());
        if baseline <= 0.0 || 1.5 * noise > 0.25 * baseline {
            return false;
        }
    }
    let mut n = tx.cross(ty);
    // Face the camera (at the origin of the camera frame).
    if n.dot(pc) > 0.0 {
        n = -n;
    }
    let nz = (*rotation * n).z;
    // nz / |n| < cos(max slope), without the square root.
    nz < 0.0 || nz * nz < cos2 * n.length_squared()
}
