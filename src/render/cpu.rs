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
use super::bvh4::Bvh4;
use super::camera::{OrthoCamera, PerspectiveCamera};
use super::packet::{self, LANES, Packet};
use super::shade::{self, Surface};
use super::world::{TABLE_MATERIAL, World};
use super::{Frame, HeightMapImage};
use crate::classes::SURFACE;
use crate::colour::encode_rgb;
use crate::geometry::{Grid, Intrinsics, Pose};
use crate::random::{sample_hash, unit_f32};
use crate::scene::Integrator;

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

/// Which BVH the CPU tracer traverses, and how. All give the same bits
/// (the canonical closest-hit rule); the binary one is the reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Traversal {
    /// The binary BVH, one ray and one box per step (the GPU shader's layout).
    Binary,
    /// The 4-wide BVH, one ray and four boxes per step.
    Wide4,
    /// The 4-wide BVH, with images traced eight neighbouring pixels at a
    /// time (primary and shadow rays; single rays as `Wide4`). The default.
    Packet8,
}

/// The BVH ray tracer over a [`World`].
pub struct CpuTracer {
    /// The world, its triangles in BVH leaf order.
    pub world: World,
    bvh: FlatBvh,
    wide: Bvh4,
    traversal: Traversal,
    triangles: Vec<TriangleEdges>,
    /// Unit geometric normal of each triangle (zero for a degenerate one),
    /// computed once rather than at every hit.
    geometric_normals: Vec<Vec3A>,
    /// Time taken to build the BVH (binary build and collapse).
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
        let geometric_normals = world
            .positions
            .iter()
            .map(|&[a, b, c]| (b - a).cross(c - a).normalize_or_zero())
            .collect();
        let wide = Bvh4::from_binary(&bvh);
        CpuTracer {
            world,
            bvh,
            wide,
            traversal: Traversal::Packet8,
            triangles,
            geometric_normals,
            build_time: start.elapsed(),
        }
    }

    /// The flattened BVH (leaf triangle indices refer to `world` directly).
    pub fn bvh(&self) -> &FlatBvh {
        &self.bvh
    }

    /// The 4-wide BVH over the same triangles.
    pub fn wide_bvh(&self) -> &Bvh4 {
        &self.wide
    }

    /// The triangles in leaf order, prepared for intersection.
    pub fn triangle_edges(&self) -> &[TriangleEdges] {
        &self.triangles
    }

    /// Chooses the traversal (the outputs are the same; for tests and benchmarks).
    pub fn set_traversal(&mut self, traversal: Traversal) {
        self.traversal = traversal;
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

    /// The table's hit alone (the first step of [`CpuTracer::closest`]).
    pub fn closest_table(&self, origin: Vec3A, dir: Vec3A) -> Hit {
        self.table_hit(origin, dir, f32::INFINITY)
    }

    /// Closest hit of the ray `o + t d`, 0 < t < t_max: the smallest t, ties
    /// to the smallest triangle index (a triangle at the table's distance
    /// wins over the table, whose id `HIT_TABLE` is larger than any).
    #[inline(always)]
    pub fn closest(&self, origin: Vec3A, dir: Vec3A, t_max: f32) -> Hit {
        let mut best = self.table_hit(origin, dir, t_max);
        let t_limit = best.t.min(t_max);
        let hit = match self.traversal {
            Traversal::Wide4 | Traversal::Packet8 => self.wide.closest(&self.triangles, origin, dir, t_limit),
            Traversal::Binary => self.bvh.closest(&self.triangles, origin, dir, t_limit),
        };
        if let Some((t, i)) = hit {
            best = Hit { t, triangle: i };
        }
        best
    }

    /// True if any object triangle blocks the ray (the table cannot: shadow
    /// rays go up).
    #[inline(always)]
    pub fn occluded(&self, origin: Vec3A, dir: Vec3A) -> bool {
        match self.traversal {
            Traversal::Wide4 | Traversal::Packet8 => self.wide.any_hit(&self.triangles, origin, dir, f32::INFINITY),
            Traversal::Binary => self.bvh.any_hit(&self.triangles, origin, dir, f32::INFINITY),
        }
    }

    /// True if any object triangle lies on the ray before `t_max`.
    #[inline(always)]
    pub fn occluded_before(&self, origin: Vec3A, dir: Vec3A, t_max: f32) -> bool {
        match self.traversal {
            Traversal::Wide4 | Traversal::Packet8 => self.wide.any_hit(&self.triangles, origin, dir, t_max),
            Traversal::Binary => self.bvh.any_hit(&self.triangles, origin, dir, t_max),
        }
    }

    /// True if the table or an object triangle lies on the ray before
    /// `t_max` (shadow rays to a point light, a projector or an area light).
    #[inline(always)]
    pub fn segment_blocked(&self, origin: Vec3A, dir: Vec3A, t_max: f32) -> bool {
        self.table_hit(origin, dir, t_max).is_hit() || self.occluded_before(origin, dir, t_max)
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
    #[inline(always)]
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
                let geometric = self.geometric_normals[i];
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
    #[inline(always)]
    fn radiance(&self, origin: Vec3A, dir: Vec3A) -> (Hit, Option<SurfaceHit>, Vec3) {
        let hit = self.closest(origin, dir, f32::INFINITY);
        let surface = self.surface(origin, dir, hit);
        let color = match &surface {
            Some(s) => shade::shade(&self.world, &s.surface, |_, o, d| self.occluded(o, d)),
            None => self.world.background,
        };
        (hit, surface, color)
    }

    /// `radiance` for a packet of rays: hit, surface and colour per lane
    /// (lanes outside `p.active` are left as misses).
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX (see `packet::closest`).
    #[inline(always)]
    unsafe fn radiance_packet<const AVX: bool>(&self, p: &Packet, rays: &[(Vec3A, Vec3A); LANES]) -> PacketRadiance {
        let mut out = PacketRadiance {
            hit: [Hit::NONE; LANES],
            surface: [None; LANES],
            color: [self.world.background; LANES],
        };
        let mut t_limit = [f32::INFINITY; LANES];
        for i in 0..LANES {
            if p.active & (1 << i) != 0 {
                out.hit[i] = self.table_hit(rays[i].0, rays[i].1, f32::INFINITY);
                t_limit[i] = out.hit[i].t;
            }
        }
        // SAFETY: passed on from the caller.
        let (t, tri) = unsafe { packet::closest::<AVX>(&self.wide, &self.triangles, p, t_limit) };
        for i in 0..LANES {
            if p.active & (1 << i) == 0 {
                continue;
            }
            if tri[i] != u32::MAX {
                out.hit[i] = Hit {
                    t: t[i],
                    triangle: tri[i],
                };
            }
            out.surface[i] = self.surface(rays[i].0, rays[i].1, out.hit[i]);
        }
        // One packet of shadow rays per light (parallel rays), for the
        // lanes whose surface faces it, as `shade` casts them.
        let mut occluded = [0u32; MAX_PACKET_LIGHTS];
        let mut cosine = [[0f32; LANES]; MAX_PACKET_LIGHTS];
        let mut faces = [0u32; MAX_PACKET_LIGHTS];
        for (l, light) in self.world.lights.iter().enumerate() {
            let dir = Vec3A::from(light.direction);
            let mut origins = [Vec3A::ZERO; LANES];
            for i in 0..LANES {
                if let Some(s) = &out.surface[i]
                    && let Some(c) = shade::light_cosine(&s.surface, dir)
                {
                    faces[l] |= 1 << i;
                    cosine[l][i] = c;
                    origins[i] = shade::shadow_origin(&s.surface);
                }
            }
            if faces[l] != 0 {
                let shadow = Packet::parallel(faces[l], dir, |i| origins[i]);
                // SAFETY: passed on from the caller.
                occluded[l] = unsafe { packet::any_hit::<AVX>(&self.wide, &self.triangles, &shadow, f32::INFINITY) };
            }
        }
        let albedo = shade::albedo_lanes::<AVX, LANES>(
            &self.world,
            out.surface.each_ref().map(|s| s.as_ref().map(|s| &s.surface)),
        );
        for (i, albedo) in albedo.into_iter().enumerate() {
            if out.surface[i].is_some() {
                // `shade_albedo` with the cosines and shadow rays above.
                out.color[i] = shade::lit(&self.world, albedo, |l| {
                    (faces[l] & !occluded[l] & (1 << i) != 0).then_some(cosine[l][i])
                });
            }
        }
        out
    }

    /// Whether image loops trace packets (the default traversal, and few
    /// enough lights for the per-packet shadow masks).
    fn packets(&self) -> bool {
        self.traversal == Traversal::Packet8 && self.world.lights.len() <= MAX_PACKET_LIGHTS
    }

    /// One image row traced eight pixels at a time: `ray(col, sample)` is
    /// the ray of a pixel's sample (sample 0 the pixel centre, which gives
    /// the label, instance and `depth_of` its hit), RGB the mean of `spp`
    /// samples — the single-ray rows' arithmetic, pixel by pixel.
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX (see `packet::closest`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    unsafe fn packet_row<const AVX: bool>(
        &self,
        out: RowOut,
        spp: u32,
        ray: impl Fn(usize, u32) -> (Vec3A, Vec3A),
        depth_of: impl Fn(&Hit, &SurfaceHit) -> f32,
    ) {
        let w = out.rgb.len();
        for start in (0..w).step_by(LANES) {
            let n = (w - start).min(LANES);
            let active = (1u32 << n) - 1;
            let mut rays = [(Vec3A::ZERO, Vec3A::ZERO); LANES];
            let mut color = [Vec3::ZERO; LANES];
            for sample in 0..spp.max(1) {
                for (i, r) in rays.iter_mut().enumerate().take(n) {
                    *r = ray(start + i, sample);
                }
                // SAFETY: passed on from the caller.
                let traced = unsafe { self.radiance_packet::<AVX>(&Packet::new(active, |i| rays[i]), &rays) };
                for i in 0..n {
                    if sample == 0 {
                        color[i] = traced.color[i];
                        if let Some(s) = &traced.surface[i] {
                            out.depth[start + i] = depth_of(&traced.hit[i], s);
                            out.labels[start + i] = s.class_id;
                            out.instances[start + i] = s.instance_id;
                        }
                    } else {
                        color[i] += traced.color[i];
                    }
                }
            }
            for i in 0..n {
                out.rgb[start + i] = encode_rgb(color[i] / spp as f32);
            }
        }
    }

    /// Renders a perspective view: RGB from `spp` samples (sample 0 at the
    /// pixel centre, the rest jittered by the counter-based hash), depth,
    /// labels and instance ids from the pixel-centre ray.
    /// Under the path integrator RGB is path traced (`integrator`), the rest as here.
    pub fn render_view(&self, k: &Intrinsics, pose: &Pose, spp: u32, seed: u32, view_index: u32) -> Frame {
        if self.world.render.integrator == Integrator::Path {
            let mut frame = self.render_view_direct(k, pose, 1, seed, view_index);
            self.path_trace_view(&mut frame, spp, seed, view_index);
            return frame;
        }
        self.render_view_direct(k, pose, spp, seed, view_index)
    }

    /// `render_view` with the direct integrator.
    fn render_view_direct(&self, k: &Intrinsics, pose: &Pose, spp: u32, seed: u32, view_index: u32) -> Frame {
        let cam = PerspectiveCamera::new(k, pose);
        let (w, h) = (k.width as usize, k.height as usize);
        let mut frame = Frame::empty(*k, *pose);
        let avx2 = has_avx2();
        frame
            .rgb
            .par_chunks_mut(w)
            .zip(frame.depth.par_chunks_mut(w))
            .zip(frame.labels.par_chunks_mut(w))
            .zip(frame.instances.par_chunks_mut(w))
            .enumerate()
            .for_each(|(row, (((rgb, depth), labels), instances))| {
                let out = RowOut {
                    rgb,
                    depth,
                    labels,
                    instances,
                };
                let ray = ViewRays {
                    cam: &cam,
                    spp,
                    seed,
                    view_index,
                };
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    // SAFETY: the CPU has AVX2 and SSE4.1 (checked above).
                    unsafe { self.view_row_avx2(&ray, row, out) };
                    return;
                }
                let _ = avx2;
                // SAFETY: without AVX.
                unsafe { self.view_row::<false>(&ray, row, out) };
            });
        debug_assert_eq!(frame.rgb.len(), w * h);
        frame
    }

    /// One row of a view (see `render_view`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX (see `packet::closest`).
    unsafe fn view_row<const AVX: bool>(&self, ray: &ViewRays, row: usize, out: RowOut) {
        let RowOut {
            rgb,
            depth,
            labels,
            instances,
        } = out;
        let (cam, spp) = (ray.cam, ray.spp);
        let w = rgb.len();
        if self.packets() {
            let out = RowOut {
                rgb,
                depth,
                labels,
                instances,
            };
            let ray = |col: usize, sample: u32| {
                if sample == 0 {
                    return (cam.origin, cam.direction(col as f32, row as f32));
                }
                let (du, dv) = jitter(ray.seed, ray.view_index, (row * w + col) as u32, sample);
                (cam.origin, cam.direction(col as f32 + du, row as f32 + dv))
            };
            // SAFETY: passed on from the caller.
            unsafe { self.packet_row::<AVX>(out, spp, ray, |hit, _| hit.t) };
            return;
        }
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
                let (du, dv) = jitter(ray.seed, ray.view_index, pixel, s);
                let dir = cam.direction(col as f32 + du, row as f32 + dv);
                color += self.radiance(cam.origin, dir).2;
            }
            rgb[col] = encode_rgb(color / spp as f32);
        }
    }

    /// `view_row` compiled with AVX2 and SSE4.1 (the texture hashes in
    /// 256-bit integer lanes, `floor` as one instruction). The same bytes:
    /// Rust never contracts a multiply and an add into an FMA, and FMA is
    /// not enabled here.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,sse4.1")]
    unsafe fn view_row_avx2(&self, ray: &ViewRays, row: usize, out: RowOut) {
        // SAFETY: this function runs only where the CPU has AVX2.
        unsafe { self.view_row::<true>(ray, row, out) }
    }

    /// Renders a top-down orthographic height map sampled at the grid's
    /// vertices: height of the top-most surface, its label and instance, and
    /// RGB lit by the scene's lights seen from above.
    /// Under `render.heightmap_integrator = "path"` RGB is path traced.
    pub fn render_heightmap(&self, grid: &Grid, spp: u32, seed: u32) -> HeightMapImage {
        if self.world.render.heightmap_integrator == Integrator::Path {
            let mut map = self.render_heightmap_direct(grid, 1, seed);
            self.path_trace_heightmap(&mut map, &self.ortho_camera(grid), spp, seed);
            return map;
        }
        self.render_heightmap_direct(grid, spp, seed)
    }

    /// The orthographic camera of a height map over `grid`.
    pub fn ortho_camera(&self, grid: &Grid) -> OrthoCamera {
        let top = if self.world.bounds.is_empty() {
            0.0
        } else {
            self.world.bounds.max.z.max(0.0)
        };
        OrthoCamera {
            grid: *grid,
            z_top: top + ORTHO_CLEARANCE_M,
        }
    }

    /// `render_heightmap` with the direct integrator.
    fn render_heightmap_direct(&self, grid: &Grid, spp: u32, seed: u32) -> HeightMapImage {
        let cam = self.ortho_camera(grid);
        let cols = grid.cols as usize;
        let mut map = HeightMapImage::empty(*grid);
        let avx2 = has_avx2();
        map.rgb
            .par_chunks_mut(cols)
            .zip(map.height.par_chunks_mut(cols))
            .zip(map.labels.par_chunks_mut(cols))
            .zip(map.instances.par_chunks_mut(cols))
            .enumerate()
            .for_each(|(row, (((rgb, height), labels), instances))| {
                let out = RowOut {
                    rgb,
                    depth: height,
                    labels,
                    instances,
                };
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    // SAFETY: the CPU has AVX2 and SSE4.1 (checked above).
                    unsafe { self.heightmap_row_avx2(&cam, spp, seed, row, out) };
                    return;
                }
                let _ = avx2;
                // SAFETY: without AVX.
                unsafe { self.heightmap_row::<false>(&cam, spp, seed, row, out) };
            });
        map
    }

    /// One row of a height map (see `render_heightmap`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX (see `packet::closest`).
    unsafe fn heightmap_row<const AVX: bool>(&self, cam: &OrthoCamera, spp: u32, seed: u32, row: usize, out: RowOut) {
        let RowOut {
            rgb,
            depth: height,
            labels,
            instances,
        } = out;
        let cols = rgb.len();
        let dir = OrthoCamera::DIRECTION;
        if self.packets() {
            let out = RowOut {
                rgb,
                depth: height,
                labels,
                instances,
            };
            let ray = |col: usize, sample: u32| {
                if sample == 0 {
                    return (cam.origin(row as f64, col as f64), dir);
                }
                let (dr, dc) = jitter(seed, u32::MAX, (row * cols + col) as u32, sample);
                (cam.origin(row as f64 + f64::from(dr), col as f64 + f64::from(dc)), dir)
            };
            let height_of = |hit: &Hit, s: &SurfaceHit| {
                if hit.triangle == HIT_TABLE {
                    0.0
                } else {
                    s.surface.position.z.max(0.0)
                }
            };
            // SAFETY: passed on from the caller.
            unsafe { self.packet_row::<AVX>(out, spp, ray, height_of) };
            return;
        }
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
    }

    /// `heightmap_row` compiled with AVX2 and SSE4.1 (see `view_row_avx2`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,sse4.1")]
    unsafe fn heightmap_row_avx2(&self, cam: &OrthoCamera, spp: u32, seed: u32, row: usize, out: RowOut) {
        // SAFETY: this function runs only where the CPU has AVX2.
        unsafe { self.heightmap_row::<true>(cam, spp, seed, row, out) }
    }
}

/// Lights whose shadow rays a packet traces (more fall back to single rays).
const MAX_PACKET_LIGHTS: usize = 8;

/// What `radiance_packet` finds per lane.
struct PacketRadiance {
    hit: [Hit; LANES],
    surface: [Option<SurfaceHit>; LANES],
    color: [Vec3; LANES],
}

/// One image row's outputs (depth for views, height for height maps).
struct RowOut<'a> {
    rgb: &'a mut [[u8; 3]],
    depth: &'a mut [f32],
    labels: &'a mut [u8],
    instances: &'a mut [u16],
}

/// What generates a view's rays.
struct ViewRays<'a> {
    cam: &'a PerspectiveCamera,
    spp: u32,
    seed: u32,
    view_index: u32,
}

/// Whether the row loops can run their AVX2 + SSE4.1 build (the same
/// arithmetic; the portable build is the reference and runs elsewhere).
pub(crate) fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::env::var_os("VIEWMAP_PORTABLE").is_none()
            && is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("sse4.1")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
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
