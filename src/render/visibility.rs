//! Visibility queries: which height-map vertices a camera sees.
//!
//! [`Coverage`] tracks, over a sequence of frames, the vertices whose
//! top-surface point (x, y, height) has been visible in at least one frame:
//! inside the image, in front of the camera, and not occluded (the first
//! surface along the ray from the camera lies within [`VISIBILITY_TOL_M`]
//! of the point). Each frame only tests vertices not yet seen and inside
//! the frame's footprint on the grid, so a whole trajectory costs little
//! more than one ray per vertex.

use glam::{DVec3, Vec3A};
use rayon::prelude::*;

use super::{CpuTracer, HeightMapImage};
use crate::geometry::{Grid, Intrinsics, Pose};

/// How close (metres) the first hit must be to a vertex's top point.
pub const VISIBILITY_TOL_M: f32 = 0.001;

/// Coverage of a height map's vertices over a sequence of frames.
#[derive(Clone, Debug)]
pub struct Coverage {
    grid: Grid,
    heights: Vec<f32>,
    max_height: f32,
    seen: Vec<bool>,
    seen_count: usize,
}

impl Coverage {
    /// Starts with nothing seen; `map` gives the top surface (a ground-truth
    /// height map; NaN vertices never count as seen).
    pub fn new(map: &HeightMapImage) -> Coverage {
        let max_height = map
            .height
            .iter()
            .copied()
            .filter(|h| h.is_finite())
            .fold(0.0f32, f32::max);
        Coverage {
            grid: map.grid,
            heights: map.height.clone(),
            max_height,
            seen: vec![false; map.grid.len()],
            seen_count: 0,
        }
    }

    /// Share of the vertices seen.
    pub fn fraction(&self) -> f64 {
        self.seen_count as f64 / self.seen.len() as f64
    }

    /// Whether each vertex was seen, row-major.
    pub fn seen(&self) -> &[bool] {
        &self.seen
    }

    /// Grid rows and columns that the frame can possibly see: the bounding
    /// box of the image-corner rays between the table and the tallest point.
    fn footprint(&self, k: &Intrinsics, pose: &Pose) -> (u32, u32, u32, u32) {
        let g = &self.grid;
        let full = (0, g.rows - 1, 0, g.cols - 1);
        let (w, h) = (f64::from(k.width), f64::from(k.height));
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for (u, v) in [(-0.5, -0.5), (w - 0.5, -0.5), (-0.5, h - 0.5), (w - 0.5, h - 0.5)] {
            let d = pose.rotation * k.ray_direction(u, v);
            if d.z >= -1e-9 {
                return full; // a corner ray never reaches the table
            }
            for z in [0.0, f64::from(self.max_height)] {
                let t = (z - pose.translation.z) / d.z;
                if t < 0.0 {
                    return full;
                }
                let p = pose.translation + d * t;
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        let (r_top, c_lo) = g.to_grid(lo.x, hi.y);
        let (r_bot, c_hi) = g.to_grid(hi.x, lo.y);
        let clamp_r = |r: f64| r.clamp(0.0, f64::from(g.rows - 1));
        let clamp_c = |c: f64| c.clamp(0.0, f64::from(g.cols - 1));
        (
            clamp_r(r_top.floor()) as u32,
            clamp_r(r_bot.ceil()) as u32,
            clamp_c(c_lo.floor()) as u32,
            clamp_c(c_hi.ceil()) as u32,
        )
    }

    /// Marks the vertices visible in one frame; returns how many were new.
    pub fn add_view(&mut self, tracer: &CpuTracer, k: &Intrinsics, pose: &Pose) -> usize {
        let (r0, r1, c0, c1) = self.footprint(k, pose);
        let g = self.grid;
        let origin = pose.translation;
        let origin_f = origin.as_vec3a();
        let r_wc = pose.rotation.transpose();
        let (w, h) = (f64::from(k.width) - 0.5, f64::from(k.height) - 0.5);
        let (seen, heights) = (&self.seen, &self.heights);
        let newly: Vec<Vec<u32>> = (r0..=r1)
            .into_par_iter()
            .map(|r| {
                let mut out = Vec::new();
                for c in c0..=c1 {
                    let i = (r * g.cols + c) as usize;
                    if seen[i] || !heights[i].is_finite() {
                        continue;
                    }
                    let p = DVec3::new(g.x(c), g.y(r), f64::from(heights[i]));
                    let pc = r_wc * (p - origin);
                    if pc.z <= 1e-6 {
                        continue;
                    }
                    let u = k.fx * pc.x / pc.z + k.cx;
                    let v = k.fy * pc.y / pc.z + k.cy;
                    if !(u >= -0.5 && u < w && v >= -0.5 && v < h) {
                        continue;
                    }
                    // Ray from the camera with t = 1 at the point.
                    let dir: Vec3A = (p - origin).as_vec3a();
                    let len = dir.length();
                    let tol = VISIBILITY_TOL_M / len;
                    let hit = tracer.closest(origin_f, dir, 1.0 + tol);
                    if !hit.is_hit() || hit.t >= 1.0 - tol {
                        out.push(i as u32);
                    }
                }
                out
            })
            .collect();
        let mut added = 0;
        for i in newly.into_iter().flatten() {
            if !self.seen[i as usize] {
                self.seen[i as usize] = true;
                added += 1;
            }
        }
        self.seen_count += added;
        added
    }
}
