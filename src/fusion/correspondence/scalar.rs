//! The per-pixel path, the reference: back-projection, the grid triangle
//! under the point, the wall test, and the per-chunk loop that buckets
//! measurements by grid stripe (four pixels at a time through `simd`
//! where the target has it).

use glam::Vec3A;

use super::*;

impl Projection {
    /// Measures the image rows `rows` into `buckets` (per grid stripe);
    /// returns the counts of measurements and of walls among them.
    // Not inlined: one call per chunk, and a named frame in profiles.
    #[inline(never)]
    pub(super) fn measure_chunk(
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
                    let (found, mask) = unsafe { super::simd::four_pixels(self, points, base + u) };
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
    pub(super) fn pixel(&self, points: &ChunkPoints, i: usize) -> Option<Found> {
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
        // Horner's form, as `FusionConfig::sigma`: base + (k z) z to the
        // bit when there is no linear term.
        let sigma = (self.sigma_base + pc.z * (self.sigma_lin + self.sigma_k * pc.z)).max(self.sigma_floor);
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
    pub(super) fn is_wall(&self, pc: Vec3A, points: &ChunkPoints, i: usize) -> bool {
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

/// `x.floor() as i32` for finite x within i32's range, without the libm
/// call that `floor` is on baseline x86-64 (no SSE4.1 rounding).
#[inline(always)]
pub(super) fn floor_i32(x: f32) -> i32 {
    let t = x as i32;
    t - i32::from((t as f32) > x)
}

/// Tangent towards the neighbour on the same surface along one image axis
/// (the neighbour whose depth is closer to the pixel's).
#[inline(always)]
pub(super) fn tangent(p: Vec3A, before: Option<Vec3A>, after: Option<Vec3A>) -> Option<Vec3A> {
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
