//! The CPU ray tracer: the flattened obvhs BVH of [`super::bvh`] over every
//! object triangle, the table intersected analytically, rays traced in
//! parallel with rayon one image row per task.
//!
//! obvhs 0.4's `Triangle::compute_barycentric` returns values scaled by
//! |e1 x e2|, so barycentrics are computed by [`barycentric`] instead; the
//! box-face trap of grid-aligned rays is handled by padding in `bvh`.

use std::time::{Duration, Instant};

use glam::{Vec3, Vec3A};
use rayon::prelude::*;

use super::bvh::{FlatBvh, TriangleEdges};
use super::camera::{OrthoCamera, PerspectiveCamera};
use super::shade::{self, Surface};
use super::world::{TABLE_MATERIAL, World};
use super::{Frame, HeightMapImage};
use crate::classes::SURFACE;
use crate::colour::encode_rgb;
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::random::{sample_hash, unit_f32};

/// Height above the tallest object from which orthographic rays start.
const ORTHO_CLEARANCE_M: f32 = 0.01;

/// `Hit::triangle` of a table hit.
pub const HIT_TABLE: u32 = u32::MAX - 1;
/// `Hit::triangle` of a miss.
pub const HIT_NONE: u32 = u32::MAX;

/// A ray hit: distance (in units of the ray direction) and what was hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the ray (in units of its direction).
    pub t: f32,
    /// Triangle index into the tracer's world, or `HIT_TABLE` / `HIT_NONE`.
    pub triangle: u32,
}

impl Hit {
    /// No hit.
    pub const NONE: Hit = Hit {
        t: f32::INFINITY,
        triangle: HIT_NONE,
    };

    /// Whether something was hit.
    pub fn is_hit(&self) -> bool {
        self.triangle != HIT_NONE
    }
}

/// Label, instance id and shading data of a hit.
#[derive(Clone, Copy, Debug)]
pub struct SurfaceHit {
    /// What shading needs.
    pub surface: Surface,
    /// The class id at the hit (table: surface).
    pub class_id: u8,
    /// The instance id (0 = none).
    pub instance_id: u16,
}

/// Barycentric weights (w0, w1, w2) of the point where the ray o + t d meets
/// the plane of triangle (a, b, c) (Möller–Trumbore, unscaled).
#[inline(always)]
pub fn barycentric(a: Vec3A, b: Vec3A, c: Vec3A, o: Vec3A, d: Vec3A) -> Vec3A {
    let e1 = b - a;
    let e2 = c - a;
    let p = d.cross(e2);
    let inv_det = 1.0 / e1.dot(p);
    let s = o - a;
    let u = s.dot(p) * inv_det;
    let q = s.cross(e1);
    let v = d.dot(q) * inv_det;
    Vec3A::new(1.0 - u - v, u, v)
}

/// The BVH ray tracer over a [`World`].
pub struct CpuTracer {
    /// The world, its triangles in BVH leaf order.
    pub world: World,
    bvh: FlatBvh,
    triangles: Vec<TriangleEdges>,
    /// Time taken to build the BVH.
    pub build_time: Duration,
}

impl CpuTracer {
    /// Builds the BVH and reorders the world's triangles into leaf order.
    pub fn new(mut world: World) -> CpuTracer {
        let start = Instant::now();
        let bvh = FlatBvh::build(&world.positions);
        if !bvh.order.is_empty() {
            world.permute(&bvh.order);
        }
        let triangles = world.positions.iter().map(TriangleEdges::new).collect();
        CpuTracer {
            world,
            bvh,
            triangles,
            build_time: start.elapsed(),
        }
    }

    /// The flattened BVH (leaf triangle indices refer to `world` directly).
    pub fn bvh(&self) -> &FlatBvh {
        &self.bvh
    }

    /// The analytic table: a hit before t_max on the table top, if any.
    #[inline(always)]
    fn table_hit(&self, origin: Vec3A, dir: Vec3A, t_max: f32) -> Hit {
        if dir.z < 0.0 && origin.z > 0.0 {
            let t = -origin.z / dir.z;
            let p = origin + dir * t;
            if t < t_max && self.world.on_table(p.x, p.y) {
                return Hit { t, triangle: HIT_TABLE };
            }
        }
        Hit::NONE
    }

    /// Closest hit of the ray `o + t d`, 0 < t < t_max: the smallest t, ties
    /// to the smallest triangle index (a triangle at the table's distance
    /// wins over the table, whose id `HIT_TABLE` is larger than any).
    #[inline]
    pub fn closest(&self, origin: Vec3A, dir: Vec3A, t_max: f32) -> Hit {
        let mut best = self.table_hit(origin, dir, t_max);
        let t_limit = best.t.min(t_max);
        if let Some((t, i)) = self.bvh.closest(&self.triangles, origin, dir, t_limit) {
            best = Hit { t, triangle: i };
        }
        best
    }

    /// True if any object triangle blocks the ray (the table cannot: shadow
    /// rays go up).
    #[inline]
    pub fn occluded(&self, origin: Vec3A, dir: Vec3A) -> bool {
        self.bvh.any_hit(&self.triangles, origin, dir, f32::INFINITY)
    }

    /// Reference closest hit by testing every triangle, with the canonical
    /// rule of [`FlatBvh::closest`] (for tests).
    pub fn closest_brute_force(&self, origin: Vec3A, dir: Vec3A, t_max: f32) -> Hit {
        let mut best = self.table_hit(origin, dir, t_max);
        let t_limit = best.t.min(t_max);
        let leaf_of = self.bvh.leaf_of_triangles();
        if let Some((t, i)) = self
            .bvh
            .closest_brute_force(&self.triangles, &leaf_of, origin, dir, t_limit)
        {
            best = Hit { t, triangle: i };
        }
        best
    }

    /// Shading data, class and instance of a hit (None for a miss).
    #[inline]
    pub fn surface(&self, origin: Vec3A, dir: Vec3A, hit: Hit) -> Option<SurfaceHit> {
        let position = origin + dir * hit.t;
        match hit.triangle {
            HIT_NONE => None,
            HIT_TABLE => Some(SurfaceHit {
                surface: Surface {
                    position: Vec3A::new(position.x, position.y, 0.0),
                    geometric_normal: Vec3A::Z,
                    shading_normal: Vec3A::Z,
                    material: TABLE_MATERIAL,
                    object: None,
                },
                class_id: SURFACE,
                instance_id: 0,
            }),
            i => {
                let i = i as usize;
                let [a, b, c] = self.world.positions[i];
                let w = barycentric(a, b, c, origin, dir);
                let [na, nb, nc] = self.world.normals[i];
                let geometric = (b - a).cross(c - a).normalize_or_zero();
                let shading = (na * w.x + nb * w.y + nc * w.z).normalize_or(geometric);
                let (g, s) = shade::orient_normals(geometric, shading, dir);
                let info = self.world.info[i];
                let object = &self.world.objects[info.object as usize];
                Some(SurfaceHit {
                    surface: Surface {
                        position,
                        geometric_normal: g,
                        shading_normal: s,
                        material: info.material,
                        object: Some(info.object),
                    },
                    class_id: object.class_id,
                    instance_id: object.instance_id,
                })
            }
        }
    }

    /// Linear radiance along a ray (background colour for a miss).
    #[inline]
    fn radiance(&self, origin: Vec3A, dir: Vec3A) -> (Hit, Option<SurfaceHit>, Vec3) {
        let hit = self.closest(origin, dir, f32::INFINITY);
        let surface = self.surface(origin, dir, hit);
        let color = match &surface {
            Some(s) => shade::shade(&self.world, &s.surface, |o, d| self.occluded(o, d)),
            None => self.world.background,
        };
        (hit, surface, color)
    }

    /// Renders a perspective view: RGB from `spp` samples (sample 0 at the
    /// pixel centre, the rest jittered by the counter-based hash), depth,
    /// labels and instance ids from the pixel-centre ray.
    pub fn render_view(&self, k: &Intrinsics, pose: &Pose, spp: u32, seed: u32, view_index: u32) -> Frame {
        let cam = PerspectiveCamera::new(k, pose);
        let (w, h) = (k.width as usize, k.height as usize);
        let mut frame = Frame::empty(*k, *pose);
        frame
            .rgb
            .par_chunks_mut(w)
            .zip(frame.depth.par_chunks_mut(w))
            .zip(frame.labels.par_chunks_mut(w))
            .zip(frame.instances.par_chunks_mut(w))
            .enumerate()
            .for_each(|(row, (((rgb, depth), labels), instances))| {
                for col in 0..w {
                    let dir = cam.direction(col as f32, row as f32);
                    let (hit, surface, mut color) = self.radiance(cam.origin, dir);
                    if let Some(s) = surface {
                        depth[col] = hit.t;
                        labels[col] = s.class_id;
                        instances[col] = s.instance_id;
                    }
                    let pixel = (row * w + col) as u32;
                    for s in 1..spp {
                        let (du, dv) = jitter(seed, view_index, pixel, s);
                        let dir = cam.direction(col as f32 + du, row as f32 + dv);
                        color += self.radiance(cam.origin, dir).2;
                    }
                    rgb[col] = encode_rgb(color / spp as f32);
                }
            });
        debug_assert_eq!(frame.rgb.len(), w * h);
        frame
    }

    /// Renders a top-down orthographic height map sampled at the grid's
    /// vertices: height of the top-most surface, its label and instance, and
    /// RGB lit by the scene's lights seen from above.
    pub fn render_heightmap(&self, grid: &Grid, spp: u32, seed: u32) -> HeightMapImage {
        let top = if self.world.bounds.is_empty() {
            0.0
        } else {
            self.world.bounds.max.z.max(0.0)
        };
        let cam = OrthoCamera {
            grid: *grid,
            z_top: top + ORTHO_CLEARANCE_M,
        };
        let cols = grid.cols as usize;
        let mut map = HeightMapImage::empty(*grid);
        let dir = OrthoCamera::DIRECTION;
        map.rgb
            .par_chunks_mut(cols)
            .zip(map.height.par_chunks_mut(cols))
            .zip(map.labels.par_chunks_mut(cols))
            .zip(map.instances.par_chunks_mut(cols))
            .enumerate()
            .for_each(|(row, (((rgb, height), labels), instances))| {
                for col in 0..cols {
                    let origin = cam.origin(row as f64, col as f64);
                    let (hit, surface, mut color) = self.radiance(origin, dir);
                    if let Some(s) = surface {
                        height[col] = if hit.triangle == HIT_TABLE {
                            0.0
                        } else {
                            s.surface.position.z.max(0.0)
                        };
                        labels[col] = s.class_id;
                        instances[col] = s.instance_id;
                    }
                    let pixel = (row * cols + col) as u32;
                    for s in 1..spp {
                        let (dr, dc) = jitter(seed, u32::MAX, pixel, s);
                        let o = cam.origin(row as f64 + f64::from(dr), col as f64 + f64::from(dc));
                        color += self.radiance(o, dir).2;
                    }
                    rgb[col] = encode_rgb(color / spp as f32);
                }
            });
        map
    }
}

/// Sub-pixel offset in [-0.5, 0.5)^2 of sample `s` of a pixel.
#[inline(always)]
pub fn jitter(seed: u32, view: u32, pixel: u32, s: u32) -> (f32, f32) {
    (
        unit_f32(sample_hash(seed, view, pixel, 2 * s)) - 0.5,
        unit_f32(sample_hash(seed, view, pixel, 2 * s + 1)) - 0.5,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barycentric_weights_reconstruct_the_hit() {
        let (a, b, c) = (
            Vec3A::new(0.0, 0.0, 0.0),
            Vec3A::new(2.0, 0.0, 0.1),
            Vec3A::new(0.0, 3.0, 0.2),
        );
        let o = Vec3A::new(0.5, 0.7, 5.0);
        let d = Vec3A::new(0.01, -0.02, -1.0);
        let t = super::super::bvh::TriangleEdges::new(&[a, b, c]).intersect(o, d, f32::INFINITY);
        let w = barycentric(a, b, c, o, d);
        assert!((w.x + w.y + w.z - 1.0).abs() < 1e-6);
        let p = a * w.x + b * w.y + c * w.z;
        assert!((p - (o + d * t)).length() < 1e-5, "{p:?} vs {:?}", o + d * t);
        assert!(w.min_element() >= 0.0);
    }
}
