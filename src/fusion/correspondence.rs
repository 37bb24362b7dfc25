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

use glam::{Mat3A, Vec3A};
use rayon::prelude::*;

use super::{FrameInput, FrameStats, FusionConfig, STRIPE_ROWS, VertexState};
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

impl Projection {
    /// Measures the image rows `rows` into `buckets` (per grid stripe);
    /// returns the counts of measurements and of walls among them.
    // Not inlined: one call per chunk, and a named frame in profiles.
    #[inline(never)]
    fn measure_chunk(
        &self,
        frame: &FrameInput,
        rows: std::ops::Range<usize>,
        points: &mut ChunkPoints,
        buckets: &mut [Vec<Measurement>],
        four_at_once: bool,
    ) -> (usize, usize) {
        let (w, h) = (self.width, self.height);
        let (v_start, v_end) = (rows.start, rows.end);
        // Rows v_start - 1 ..= v_end; the padding after a row covers the
        // right neighbours of a last group of four.
        points.stride = PAD_LEFT + w.next_multiple_of(4) + 4;
        let n = (v_end - v_start + 2) * points.stride;
        for a in [&mut points.x, &mut points.y, &mut points.z] {
            a.clear();
            a.resize(n, f32::NAN);
        }
        for row in 0..v_end - v_start + 2 {
            let Some(v) = (v_start + row).checked_sub(1).filter(|&v| v < h) else {
                continue;
            };
            let ky = (v as f32 - self.cy) * self.inv_fy;
            let base = points.index(row, 0);
            for (u, &d) in frame.depth[v * w..(v + 1) * w].iter().enumerate() {
                if d.is_finite() && d > self.min_depth && d < self.max_depth {
                    points.x[base + u] = (u as f32 - self.cx) * self.inv_fx * d;
                    points.y[base + u] = ky * d;
                    points.z[base + u] = d;
                }
            }
        }
        let cols = self.cols;
        let (mut n_meas, mut n_wall) = (0, 0);
        let mut emit = |px: usize, f: Found| {
            n_meas += 1;
            n_wall += usize::from(f.wall);
            let m = Measurement {
                v0: (f.r0 * cols + f.c0) as u32,
                a: f.a,
                b: f.b,
                z: f.z,
                info: f.info,
                gate: f.gate,
                rgb: frame.rgb.map_or([0; 3], |c| c[px]),
                flags: if f.b >= f.a { UPPER } else { 0 } | if f.wall { WALL } else { 0 },
                px: px as u32,
            };
            // Vertices lie in rows r0 and r0 + 1: one or two stripes.
            let s0 = f.r0 as usize / STRIPE_ROWS;
            let s1 = (f.r0 as usize + 1) / STRIPE_ROWS;
            buckets[s0].push(m);
            if s1 != s0 {
                buckets[s1].push(m);
            }
        };
        for v in v_start..v_end {
            let base = points.index(v - v_start + 1, 0);
            let mut u = 0;
            #[cfg(target_arch = "x86_64")]
            if four_at_once {
                while u < w {
                    // SAFETY: SSE2 is part of x86-64; every load of four
                    // stays inside the padded rows (see `stride`).
                    let (found, mask) = unsafe { lanes::four_pixels(self, points, base + u) };
                    for (lane, f) in found.iter().enumerate() {
                        if mask & (1 << lane) != 0 && u + lane < w {
                            emit(v * w + u + lane, *f);
                        }
                    }
                    u += 4;
                }
            }
            // (Unused on targets without the four-pixel path.)
            let _ = four_at_once;
            for u in u..w {
                if let Some(f) = self.pixel(points, base + u) {
                    emit(v * w + u, f);
                }
            }
        }
        (n_meas, n_wall)
    }

    /// One pixel (the reference the four-pixel path is tested against):
    /// `None` if its depth is invalid or its point falls off the grid.
    #[inline(always)]
    fn pixel(&self, points: &ChunkPoints, i: usize) -> Option<Found> {
        let pc = points.at(i)?;
        let p = self.origin + self.rotation * pc;
        let fr = (self.y0 - p.y) * self.inv_cell;
        let fc = (p.x - self.x0) * self.inv_cell;
        let (mut r0, mut c0) = (floor_i32(fr), floor_i32(fc));
        let (rows, cols) = (self.rows, self.cols);
        // Points on the last row / column belong to the last cell.
        if r0 == rows - 1 && fr <= (rows - 1) as f32 {
            r0 = rows - 2;
        }
        if c0 == cols - 1 && fc <= (cols - 1) as f32 {
            c0 = cols - 2;
        }
        if r0 < 0 || c0 < 0 || r0 >= rows - 1 || c0 >= cols - 1 {
            return None;
        }
        let sigma = (self.sigma_base + self.sigma_k * pc.z * pc.z).max(self.sigma_floor);
        Some(Found {
            r0,
            c0,
            a: fr - r0 as f32,
            b: fc - c0 as f32,
            z: p.z,
            info: 1.0 / (sigma * sigma),
            gate: (self.gate_sigmas * sigma).max(self.gate_min),
            wall: self.is_wall(pc, points, i),
        })
    }

    /// True if the pixel at `i`, at camera-frame point `pc`, sees a surface
    /// steeper than the wall threshold (`cos2` = cos^2 of the largest slope).
    #[inline(always)]
    fn is_wall(&self, pc: Vec3A, points: &ChunkPoints, i: usize) -> bool {
        let s = points.stride;
        let (Some(tx), Some(ty)) = (
            tangent(pc, points.at(i - 1), points.at(i + 1)),
            tangent(pc, points.at(i - s), points.at(i + s)),
        ) else {
            return false;
        };
        if self.noise > 0.0 {
            // With depth noise comparable to the pixel spacing the normal is noise.
            let baseline = tx.length().min(ty.length());
            if baseline <= 0.0 || 1.5 * self.noise > 0.25 * baseline {
                return false;
            }
        }
        let mut n = tx.cross(ty);
        // Face the camera (at the origin of the camera frame).
        if n.dot(pc) > 0.0 {
            n = -n;
        }
        let nz = (self.rotation * n).z;
        // nz / |n| < cos(max slope), without the square root.
        nz < 0.0 || nz * nz < self.cos2 * n.length_squared()
    }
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

/// Four neighbouring pixels at once with SSE2 (baseline x86-64): the same
/// operations as [`Projection::pixel`] in the same order, without fused
/// multiply-adds, so the same bits.
#[cfg(target_arch = "x86_64")]
mod lanes {
    use std::arch::x86_64::*;

    use super::{ChunkPoints, Found, Projection};

    /// A point per lane.
    #[derive(Clone, Copy)]
    struct P4 {
        x: __m128,
        y: __m128,
        z: __m128,
    }

    #[inline(always)]
    unsafe fn load(points: &ChunkPoints, i: usize) -> P4 {
        debug_assert!(i + 4 <= points.z.len());
        unsafe {
            P4 {
                x: _mm_loadu_ps(points.x.as_ptr().add(i)),
                y: _mm_loadu_ps(points.y.as_ptr().add(i)),
                z: _mm_loadu_ps(points.z.as_ptr().add(i)),
            }
        }
    }

    #[inline(always)]
    unsafe fn select(mask: __m128, a: __m128, b: __m128) -> __m128 {
        unsafe { _mm_or_ps(_mm_and_ps(mask, a), _mm_andnot_ps(mask, b)) }
    }

    #[inline(always)]
    unsafe fn select_i(mask: __m128i, a: __m128i, b: __m128i) -> __m128i {
        unsafe { _mm_or_si128(_mm_and_si128(mask, a), _mm_andnot_si128(mask, b)) }
    }

    #[inline(always)]
    unsafe fn splat(v: f32) -> __m128 {
        unsafe { _mm_set1_ps(v) }
    }

    /// (m x + n y) + o z: one row of a matrix-vector product as glam's
    /// Mat3A computes it.
    #[inline(always)]
    unsafe fn row(m: f32, n: f32, o: f32, p: &P4) -> __m128 {
        unsafe {
            _mm_add_ps(
                _mm_add_ps(_mm_mul_ps(splat(m), p.x), _mm_mul_ps(splat(n), p.y)),
                _mm_mul_ps(splat(o), p.z),
            )
        }
    }

    #[inline(always)]
    unsafe fn dot(a: &P4, b: &P4) -> __m128 {
        unsafe {
            _mm_add_ps(
                _mm_add_ps(_mm_mul_ps(a.x, b.x), _mm_mul_ps(a.y, b.y)),
                _mm_mul_ps(a.z, b.z),
            )
        }
    }

    #[inline(always)]
    unsafe fn sub(a: &P4, b: &P4) -> P4 {
        unsafe {
            P4 {
                x: _mm_sub_ps(a.x, b.x),
                y: _mm_sub_ps(a.y, b.y),
                z: _mm_sub_ps(a.z, b.z),
            }
        }
    }

    #[inline(always)]
    unsafe fn valid(p: &P4) -> __m128 {
        unsafe { _mm_cmpord_ps(p.z, p.z) }
    }

    /// The tangent towards the neighbour on the same surface along one
    /// axis (`tangent`), and whether there is one.
    #[inline(always)]
    unsafe fn tangent(p: &P4, before: &P4, after: &P4) -> (P4, __m128) {
        unsafe {
            let abs = _mm_castsi128_ps(_mm_set1_epi32(0x7fff_ffff));
            let (vb, va) = (valid(before), valid(after));
            let db = _mm_and_ps(_mm_sub_ps(before.z, p.z), abs);
            let da = _mm_and_ps(_mm_sub_ps(after.z, p.z), abs);
            let take_before = _mm_and_ps(vb, _mm_or_ps(_mm_andnot_ps(va, vb), _mm_cmple_ps(db, da)));
            let (tb, ta) = (sub(p, before), sub(after, p));
            (
                P4 {
                    x: select(take_before, tb.x, ta.x),
                    y: select(take_before, tb.y, ta.y),
                    z: select(take_before, tb.z, ta.z),
                },
                _mm_or_ps(vb, va),
            )
        }
    }

    #[inline(always)]
    unsafe fn floor_i32(x: __m128) -> __m128i {
        unsafe {
            let t = _mm_cvttps_epi32(x);
            // Minus one (all bits set) where truncation rounded up.
            _mm_add_epi32(t, _mm_castps_si128(_mm_cmpgt_ps(_mm_cvtepi32_ps(t), x)))
        }
    }

    /// The pixels at `i .. i + 4` of `points`: what each found, and a bit
    /// mask of the lanes with a measurement.
    #[inline(always)]
    pub(super) unsafe fn four_pixels(pr: &Projection, points: &ChunkPoints, i: usize) -> ([Found; 4], u32) {
        unsafe {
            let s = points.stride;
            let pc = load(points, i);
            let ok = valid(&pc);
            let r = &pr.rotation;
            let wx = _mm_add_ps(splat(pr.origin.x), row(r.x_axis.x, r.y_axis.x, r.z_axis.x, &pc));
            let wy = _mm_add_ps(splat(pr.origin.y), row(r.x_axis.y, r.y_axis.y, r.z_axis.y, &pc));
            let wz = _mm_add_ps(splat(pr.origin.z), row(r.x_axis.z, r.y_axis.z, r.z_axis.z, &pc));
            let fr = _mm_mul_ps(_mm_sub_ps(splat(pr.y0), wy), splat(pr.inv_cell));
            let fc = _mm_mul_ps(_mm_sub_ps(wx, splat(pr.x0)), splat(pr.inv_cell));
            let (last_r, last_c) = (_mm_set1_epi32(pr.rows - 1), _mm_set1_epi32(pr.cols - 1));
            let (mut r0, mut c0) = (floor_i32(fr), floor_i32(fc));
            let on_last_r = _mm_and_si128(
                _mm_cmpeq_epi32(r0, last_r),
                _mm_castps_si128(_mm_cmple_ps(fr, splat((pr.rows - 1) as f32))),
            );
            r0 = select_i(on_last_r, _mm_set1_epi32(pr.rows - 2), r0);
            let on_last_c = _mm_and_si128(
                _mm_cmpeq_epi32(c0, last_c),
                _mm_castps_si128(_mm_cmple_ps(fc, splat((pr.cols - 1) as f32))),
            );
            c0 = select_i(on_last_c, _mm_set1_epi32(pr.cols - 2), c0);
            let minus_one = _mm_set1_epi32(-1);
            let inside = _mm_and_si128(
                _mm_and_si128(_mm_cmpgt_epi32(r0, minus_one), _mm_cmpgt_epi32(c0, minus_one)),
                _mm_and_si128(_mm_cmplt_epi32(r0, last_r), _mm_cmplt_epi32(c0, last_c)),
            );
            let mask = _mm_movemask_ps(_mm_and_ps(ok, _mm_castsi128_ps(inside))) as u32;
            if mask == 0 {
                return ([Found::EMPTY; 4], 0);
            }
            let a = _mm_sub_ps(fr, _mm_cvtepi32_ps(r0));
            let b = _mm_sub_ps(fc, _mm_cvtepi32_ps(c0));
            let sigma = _mm_max_ps(
                _mm_add_ps(
                    splat(pr.sigma_base),
                    _mm_mul_ps(_mm_mul_ps(splat(pr.sigma_k), pc.z), pc.z),
                ),
                splat(pr.sigma_floor),
            );
            let info = _mm_div_ps(splat(1.0), _mm_mul_ps(sigma, sigma));
            let gate = _mm_max_ps(_mm_mul_ps(splat(pr.gate_sigmas), sigma), splat(pr.gate_min));

            // Side walls (`Projection::is_wall`).
            let (tx, tx_ok) = tangent(&pc, &load(points, i - 1), &load(points, i + 1));
            let (ty, ty_ok) = tangent(&pc, &load(points, i - s), &load(points, i + s));
            let mut candidate = _mm_and_ps(tx_ok, ty_ok);
            if pr.noise > 0.0 {
                let baseline = _mm_min_ps(_mm_sqrt_ps(dot(&tx, &tx)), _mm_sqrt_ps(dot(&ty, &ty)));
                let unreliable = _mm_or_ps(
                    _mm_cmple_ps(baseline, _mm_setzero_ps()),
                    _mm_cmpgt_ps(splat(1.5 * pr.noise), _mm_mul_ps(splat(0.25), baseline)),
                );
                candidate = _mm_andnot_ps(unreliable, candidate);
            }
            let n = P4 {
                x: _mm_sub_ps(_mm_mul_ps(tx.y, ty.z), _mm_mul_ps(tx.z, ty.y)),
                y: _mm_sub_ps(_mm_mul_ps(tx.z, ty.x), _mm_mul_ps(tx.x, ty.z)),
                z: _mm_sub_ps(_mm_mul_ps(tx.x, ty.y), _mm_mul_ps(tx.y, ty.x)),
            };
            // Facing the camera; negating n negates its world z exactly.
            let away = _mm_cmpgt_ps(dot(&n, &pc), _mm_setzero_ps());
            let nz_up = row(r.x_axis.z, r.y_axis.z, r.z_axis.z, &n);
            let sign = _mm_and_ps(away, _mm_castsi128_ps(_mm_set1_epi32(i32::MIN)));
            let nz = _mm_xor_ps(nz_up, sign);
            let steep = _mm_or_ps(
                _mm_cmplt_ps(nz, _mm_setzero_ps()),
                _mm_cmplt_ps(_mm_mul_ps(nz, nz), _mm_mul_ps(splat(pr.cos2), dot(&n, &n))),
            );
            let wall = _mm_movemask_ps(_mm_and_ps(candidate, steep)) as u32;

            let mut out = [Found::EMPTY; 4];
            let (mut r0s, mut c0s) = ([0i32; 4], [0i32; 4]);
            let (mut as_, mut bs, mut zs, mut infos, mut gates) =
                ([0f32; 4], [0f32; 4], [0f32; 4], [0f32; 4], [0f32; 4]);
            _mm_storeu_si128(r0s.as_mut_ptr().cast(), r0);
            _mm_storeu_si128(c0s.as_mut_ptr().cast(), c0);
            _mm_storeu_ps(as_.as_mut_ptr(), a);
            _mm_storeu_ps(bs.as_mut_ptr(), b);
            _mm_storeu_ps(zs.as_mut_ptr(), wz);
            _mm_storeu_ps(infos.as_mut_ptr(), info);
            _mm_storeu_ps(gates.as_mut_ptr(), gate);
            for (lane, f) in out.iter_mut().enumerate() {
                *f = Found {
                    r0: r0s[lane],
                    c0: c0s[lane],
                    a: as_[lane],
                    b: bs[lane],
                    z: zs[lane],
                    info: infos[lane],
                    gate: gates[lane],
                    wall: wall & (1 << lane) != 0,
                };
            }
            (out, mask)
        }
    }
}

impl Found {
    #[cfg(target_arch = "x86_64")]
    const EMPTY: Found = Found {
        r0: 0,
        c0: 0,
        a: 0.0,
        b: 0.0,
        z: 0.0,
        info: 0.0,
        gate: 0.0,
        wall: false,
    };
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
}
