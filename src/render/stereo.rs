//! The active-stereo depth sensor (`render.depth_sensor = "stereo"`,
//! `[render.stereo]`), the step beyond a noise model: depth is measured the
//! way a RealSense D4xx measures it, from images.
//!
//! - **Images.** Two infrared imagers with the view's intrinsics, the left
//!   one at the view's camera and the right one `baseline_m` along its +x
//!   axis (a rectified pair: rows are epipolar lines), each render the
//!   scene lit by a projector halfway between them. The projector casts a
//!   pseudo-random dot pattern (`dot_density` of its cells lit, bilinear
//!   between cells) with irradiance `projector_power / r^2`, blocked where a
//!   shadow ray from the point to the projector is; every surface also sees
//!   a uniform `ambient`. A pixel's value is its surface's reflectance (the
//!   albedo's luminance) times the light it receives, plus Gaussian read
//!   noise.
//! - **Matching.** Sums of absolute differences over `window_px`-square
//!   windows for every disparity from fx·b/max_range to fx·b/min_range
//!   (box sums, one image row per task); the smallest cost wins, ties to
//!   the smallest disparity. A match is dropped when its window has too
//!   little texture (`min_texture`), when the next best cost (more than one
//!   pixel away) is within `uniqueness` of it, or when the right image's own
//!   best match of that pixel disagrees by more than `left_right_px`
//!   (occlusions). A parabola through the three costs around the minimum
//!   gives the sub-pixel disparity, quantised to `disparity_step_px`;
//!   depth is fx·b / disparity.
//!
//! So holes come from where they come from on the device: points one of
//! the imagers cannot see, the projector's shadows on untextured surfaces,
//! the left band the right imager does not cover, and the range limits;
//! error grows with z^2 through the disparity's resolution. Noise draws are
//! counter-based per (view, pixel, imager): the same bytes at any thread
//! count.

use glam::{Mat3A, Vec3A};
use rayon::prelude::*;

use super::camera::PerspectiveCamera;
use super::cpu::CpuTracer;
use super::film::gaussian;
use super::sensor::{SensorView, centre_surface, reflectance};
use super::shade::shadow_origin;
use crate::random::{sample_hash, unit_f32};
use crate::scene::StereoConfig;

/// Salt of the imagers' noise and the pattern's cells.
const STEREO_SALT: u32 = 0x3C6E_F372;

/// The dot projector: a pinhole with the view's intrinsics.
#[derive(Clone, Copy, Debug)]
pub struct Projector {
    origin: Vec3A,
    /// World to projector frame.
    world_to_local: Mat3A,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    cells_per_px: f32,
    density: f32,
    power: f32,
    seed: u32,
}

impl Projector {
    /// Whether pattern cell (i, j) is a lit dot.
    #[inline(always)]
    fn cell(&self, i: i32, j: i32) -> f32 {
        let u = unit_f32(sample_hash(self.seed, i as u32, j as u32, 0));
        if u < self.density { 1.0 } else { 0.0 }
    }

    /// The pattern's intensity (0..1) on the ray towards world point `p`.
    #[inline(always)]
    pub fn pattern(&self, p: Vec3A) -> f32 {
        let q = self.world_to_local * (p - self.origin);
        if q.z <= 0.0 {
            return 0.0;
        }
        let u = (self.fx * q.x / q.z + self.cx) * self.cells_per_px;
        let v = (self.fy * q.y / q.z + self.cy) * self.cells_per_px;
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let (i, j) = (u0 as i32, v0 as i32);
        let top = self.cell(i, j) + (self.cell(i + 1, j) - self.cell(i, j)) * fu;
        let bottom = self.cell(i, j + 1) + (self.cell(i + 1, j + 1) - self.cell(i, j + 1)) * fu;
        top + (bottom - top) * fv
    }
}

/// Depth measured by the active-stereo sensor of a view (see the module
/// docs): z-depth in the view's camera, NaN where there is no match.
pub fn measure(tracer: &CpuTracer, sv: &SensorView, c: &StereoConfig, seed: u32, view: u32) -> Vec<f32> {
    let k = *sv.intrinsics;
    let left = PerspectiveCamera::new(&k, sv.pose);
    let offset = |m: f64| left.rotation * Vec3A::new(m as f32, 0.0, 0.0);
    let right = PerspectiveCamera {
        origin: left.origin + offset(c.baseline_m),
        ..left
    };
    let projector = Projector {
        origin: left.origin + offset(c.baseline_m / 2.0),
        world_to_local: left.rotation.transpose(),
        fx: left.fx,
        fy: left.fy,
        cx: left.cx,
        cy: left.cy,
        cells_per_px: c.pattern_cells_per_px as f32,
        density: c.dot_density as f32,
        power: c.projector_power as f32,
        seed: seed ^ STEREO_SALT,
    };
    let [left_ir, right_ir] = [(&left, 0), (&right, 1)]
        .map(|(cam, imager)| infrared_image(tracer, cam, &projector, c, (seed ^ STEREO_SALT, view, imager)));
    let fb = (k.fx * c.baseline_m) as f32;
    let disparities = match_rows(&left_ir, &right_ir, k.width as usize, k.height as usize, fb, c);
    disparities
        .into_iter()
        .map(|d| {
            let z = fb / d;
            if d > 0.0 && z >= c.min_range_m as f32 && z <= c.max_range_m as f32 {
                z
            } else {
                f32::NAN
            }
        })
        .collect()
}

/// One imager's infrared image of the projected pattern (row-major);
/// `key` = (noise seed, view, imager) keys its read noise.
pub fn infrared_image(
    tracer: &CpuTracer,
    cam: &PerspectiveCamera,
    projector: &Projector,
    c: &StereoConfig,
    (s, view, imager): (u32, u32, u32),
) -> Vec<f32> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let ambient = c.ambient as f32;
    let noise = c.read_noise as f32;
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, out) in row.iter_mut().enumerate() {
            let pixel = (y * w + x) as u32;
            let mut value = 0.0;
            if let Some((_, surface)) = centre_surface(tracer, cam, x, y) {
                let surface = &surface;
                let mut light = ambient;
                let to_projector = projector.origin - surface.position;
                let distance = to_projector.length();
                let l = to_projector / distance;
                let cos = surface.geometric_normal.dot(l);
                if cos > 0.0 && projector.power > 0.0 && !tracer.segment_blocked(shadow_origin(surface), l, distance) {
                    light += projector.power * projector.pattern(surface.position) * cos / (distance * distance);
                }
                value = reflectance(tracer, surface) * light;
            }
            *out = value + noise * gaussian(s, view, pixel, 8 + imager);
        }
    });
    out
}

/// The costs of one row: `costs[d * w + x]` is the window SAD of left
/// pixel x at disparity `d_min + d` (infinite where a window leaves an
/// image), with the scratch rows that build it.
struct RowCosts {
    costs: Vec<f32>,
    column: Vec<f32>,
}

/// Sub-pixel disparities of the left image's pixels (NaN: no match).
fn match_rows(left: &[f32], right: &[f32], w: usize, h: usize, fb: f32, c: &StereoConfig) -> Vec<f32> {
    let r = (c.window_px / 2) as usize;
    let d_min = (fb / c.max_range_m as f32).floor().max(0.0) as usize;
    let d_max = ((fb / c.min_range_m as f32).ceil() as usize).min(w.saturating_sub(2 * r + 1));
    let mut out = vec![f32::NAN; w * h];
    if d_max < d_min + 2 || h < 2 * r + 1 || w < 2 * r + 1 {
        return out;
    }
    let nd = d_max - d_min + 1;
    let area = ((2 * r + 1) * (2 * r + 1)) as f32;
    let step = c.disparity_step_px as f32;
    out.par_chunks_mut(w).enumerate().for_each_init(
        || RowCosts {
            costs: vec![0.0; nd * w],
            column: vec![0.0; w],
        },
        |scratch, (y, row)| {
            if y < r || y + r >= h {
                return;
            }
            row_costs(left, right, w, y, r, d_min, scratch);
            let costs = &scratch.costs;
            for (x, out) in row.iter_mut().enumerate() {
                if x < r || x + r >= w {
                    continue;
                }
                // Texture: the left window's standard deviation.
                let (mut sum, mut sum_sq) = (0.0f32, 0.0f32);
                for yy in y - r..=y + r {
                    for &v in &left[yy * w + x - r..=yy * w + x + r] {
                        sum += v;
                        sum_sq += v * v;
                    }
                }
                let mean = sum / area;
                if (sum_sq / area - mean * mean).max(0.0).sqrt() < c.min_texture as f32 {
                    continue;
                }
                let Some(best) = best_disparity(|d| costs[d * w + x], nd) else {
                    continue;
                };
                let c0 = costs[best * w + x];
                let rival = (0..nd)
                    .filter(|d| d.abs_diff(best) > 1)
                    .map(|d| costs[d * w + x])
                    .fold(f32::INFINITY, f32::min);
                if rival.is_finite() && c0 > c.uniqueness as f32 * rival {
                    continue;
                }
                // The right image's own best match of the pixel it matched.
                let xr = x - (d_min + best);
                let right_best = best_disparity(
                    |d| {
                        if xr + d_min + d < w {
                            costs[d * w + xr + d_min + d]
                        } else {
                            f32::INFINITY
                        }
                    },
                    nd,
                );
                match right_best {
                    Some(rb) if (rb as f32 - best as f32).abs() <= c.left_right_px as f32 => {}
                    _ => continue,
                }
                let mut disparity = (d_min + best) as f32;
                if best > 0 && best + 1 < nd {
                    let (cm, cp) = (costs[(best - 1) * w + x], costs[(best + 1) * w + x]);
                    let denom = cm - 2.0 * c0 + cp;
                    if cm.is_finite() && cp.is_finite() && denom > 0.0 {
                        disparity += (0.5 * (cm - cp) / denom).clamp(-0.5, 0.5);
                    }
                }
                *out = (disparity / step).round() * step;
            }
        },
    );
    out
}

/// The disparity index of the smallest finite cost (ties: the smallest).
#[inline(always)]
fn best_disparity(cost: impl Fn(usize) -> f32, nd: usize) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for d in 0..nd {
        let v = cost(d);
        if v.is_finite() && best.is_none_or(|(_, b)| v < b) {
            best = Some((d, v));
        }
    }
    best.map(|(d, _)| d)
}

/// Fills `scratch.costs` for row `y`: column sums of |L - R| over the
/// window's rows, then window sums of the columns. Each sum adds its terms
/// in one fixed order (top row first, then left column first; no running
/// sum), so a pixel's cost does not depend on where its row starts; the
/// loops run along the row so that they vectorise, which leaves every
/// sum's order, and so its bits, as [`window_cost`] gives them.
fn row_costs(left: &[f32], right: &[f32], w: usize, y: usize, r: usize, d_min: usize, scratch: &mut RowCosts) {
    let nd = scratch.costs.len() / w;
    for di in 0..nd {
        let d = d_min + di;
        let column = &mut scratch.column;
        column[..d.min(w)].fill(f32::INFINITY);
        if d < w {
            let sums = &mut column[d..];
            sums.fill(0.0);
            for yy in y - r..=y + r {
                let l = &left[yy * w + d..(yy + 1) * w];
                let rr = &right[yy * w..(yy + 1) * w - d];
                for ((s, &a), &b) in sums.iter_mut().zip(l).zip(rr) {
                    *s += (a - b).abs();
                }
            }
        }
        let costs = &mut scratch.costs[di * w..(di + 1) * w];
        costs.fill(f32::INFINITY);
        let (start, end) = (d + r, w.saturating_sub(r));
        if start < end {
            let sums = &mut costs[start..end];
            sums.fill(0.0);
            for o in 0..=2 * r {
                for (s, &v) in sums.iter_mut().zip(&column[start - r + o..end - r + o]) {
                    *s += v;
                }
            }
        }
    }
}

/// The window SAD of left pixel (x, y) at disparity d by its definition
/// (infinite where the window leaves the right image): the column sums
/// top row first, then the columns left first.
#[cfg(test)]
fn window_cost(left: &[f32], right: &[f32], w: usize, (x, y): (usize, usize), r: usize, d: usize) -> f32 {
    if x < d + r || x + r >= w {
        return f32::INFINITY;
    }
    let mut total = 0.0f32;
    for xx in x - r..=x + r {
        let mut column = 0.0f32;
        for yy in y - r..=y + r {
            column += (left[yy * w + xx] - right[yy * w + xx - d]).abs();
        }
        total += column;
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every cost of a row is its window's SAD by the definition, bit for
    /// bit, at every disparity (windows cut by either image's edge
    /// included).
    #[test]
    fn row_costs_are_the_window_sums_by_definition() {
        let (w, h, r, d_min, nd) = (53, 9, 3, 2, 40);
        let image = |salt: u32| -> Vec<f32> {
            (0..w * h)
                .map(|i| unit_f32(sample_hash(salt, i as u32, 0, 0)) * 3.0)
                .collect()
        };
        let (left, right) = (image(1), image(2));
        let mut scratch = RowCosts {
            costs: vec![0.0; nd * w],
            column: vec![0.0; w],
        };
        let mut finite = 0;
        for y in r..h - r {
            row_costs(&left, &right, w, y, r, d_min, &mut scratch);
            for di in 0..nd {
                for x in 0..w {
                    let want = window_cost(&left, &right, w, (x, y), r, d_min + di);
                    let got = scratch.costs[di * w + x];
                    assert_eq!(got.to_bits(), want.to_bits(), "x {x} y {y} d {}", d_min + di);
                    finite += usize::from(want.is_finite());
                }
            }
        }
        assert!(finite > 1000, "{finite} finite costs");
    }
}
