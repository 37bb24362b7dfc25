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
use super::packet::{self, LANES, Packet, RayLanes};
#[cfg(target_arch = "x86_64")]
use super::packet16;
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

    /// [`CpuTracer::table_hit`] (with no t_max) of a packet's lanes: the
    /// lanes that hit the table, and their distances (INFINITY elsewhere),
    /// the first step of a packet's primary rays (public for the tracer
    /// benchmark). `AVX`: in 256-bit operations, the same bits.
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2.
    #[inline(always)]
    pub unsafe fn table_hits<const AVX: bool>(&self, p: &Packet) -> (u32, [f32; LANES]) {
        #[cfg(target_arch = "x86_64")]
        if AVX {
            // SAFETY: the caller guarantees AVX2.
            return unsafe { self.table_hits_avx(p) };
        }
        let mut t = [f32::INFINITY; LANES];
        let mut hits = 0;
        for (i, t) in t.iter_mut().enumerate() {
            if p.active & (1 << i) != 0 {
                let hit = self.table_hit(p.origin(i), p.dir(i), f32::INFINITY);
                if hit.is_hit() {
                    hits |= 1 << i;
                    *t = hit.t;
                }
            }
        }
        (hits, t)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn table_hits_avx(&self, p: &Packet) -> (u32, [f32; LANES]) {
        use std::arch::x86_64::*;
        let mut t_out = [f32::INFINITY; LANES];
        // SAFETY: the caller guarantees AVX2; every pointer is to eight floats.
        unsafe {
            let (zero, sign) = (_mm256_setzero_ps(), _mm256_set1_ps(-0.0));
            let (ox, oy, oz) = (
                _mm256_loadu_ps(p.o[0].as_ptr()),
                _mm256_loadu_ps(p.o[1].as_ptr()),
                _mm256_loadu_ps(p.o[2].as_ptr()),
            );
            let (dx, dy, dz) = (
                _mm256_loadu_ps(p.d[0].as_ptr()),
                _mm256_loadu_ps(p.d[1].as_ptr()),
                _mm256_loadu_ps(p.d[2].as_ptr()),
            );
            // `table_hit`: t = -o.z / d.z, p = o + d t, on the table's square.
            let t = _mm256_div_ps(_mm256_xor_ps(oz, sign), dz);
            let px = _mm256_add_ps(ox, _mm256_mul_ps(dx, t));
            let py = _mm256_add_ps(oy, _mm256_mul_ps(dy, t));
            let half = _mm256_set1_ps(self.world.table_half_size);
            let center = self.world.table_center;
            let in_x = _mm256_cmp_ps::<_CMP_LE_OQ>(
                _mm256_andnot_ps(sign, _mm256_sub_ps(px, _mm256_set1_ps(center.x))),
                half,
            );
            let in_y = _mm256_cmp_ps::<_CMP_LE_OQ>(
                _mm256_andnot_ps(sign, _mm256_sub_ps(py, _mm256_set1_ps(center.y))),
                half,
            );
            let downward = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_LT_OQ>(dz, zero),
                _mm256_cmp_ps::<_CMP_GT_OQ>(oz, zero),
            );
            let before = _mm256_cmp_ps::<_CMP_LT_OQ>(t, _mm256_set1_ps(f32::INFINITY));
            let hit = _mm256_and_ps(
                _mm256_and_ps(_mm256_and_ps(downward, before), _mm256_and_ps(in_x, in_y)),
                packet::lane_mask_avx(p.active),
            );
            _mm256_storeu_ps(
                t_out.as_mut_ptr(),
                _mm256_blendv_ps(_mm256_set1_ps(f32::INFINITY), t, hit),
            );
            (_mm256_movemask_ps(hit) as u32, t_out)
        }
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
    /// With `AVX`, the CPU must have AVX2 (see `packet::closest`).
    #[inline(always)]
    unsafe fn radiance_packet<const AVX: bool>(&self, p: &Packet) -> PacketRadiance {
        // SAFETY: passed on from the caller.
        let (table, t_limit) = unsafe { self.table_hits::<AVX>(p) };
        // SAFETY: passed on from the caller.
        let (t, tri) = unsafe { packet::closest::<AVX>(&self.wide, &self.triangles, p, t_limit) };
        let hits = PrimaryHits { table, t_limit, t, tri };
        // SAFETY: passed on from the caller.
        let (mut out, mut shadows) = unsafe { self.surface_packet::<AVX>(p, &hits) };
        for (l, light) in self.world.lights.iter().enumerate() {
            if shadows.faces[l] != 0 {
                // SAFETY: passed on from the caller.
                let shadow = unsafe { shadows.packet::<AVX>(l, light) };
                // SAFETY: passed on from the caller.
                shadows.occluded[l] =
                    unsafe { packet::any_hit::<AVX>(&self.wide, &self.triangles, &shadow, f32::INFINITY) };
            }
        }
        self.light_packet::<AVX>(&mut out, &shadows);
        out
    }

    /// `radiance_packet` for the two halves of a 4x4 tile, their primary
    /// rays traced together as one 16-ray packet (the same hits, see
    /// `packet16`).
    ///
    /// # Safety
    /// The CPU must have AVX2 and AVX-512F (`packet16::available`).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn radiance_packets16(&self, lo: &Packet, hi: &Packet) -> [PacketRadiance; 2] {
        // SAFETY: the caller guarantees AVX2.
        let ((table_lo, limit_lo), (table_hi, limit_hi)) =
            unsafe { (self.table_hits::<true>(lo), self.table_hits::<true>(hi)) };
        // SAFETY: the caller guarantees AVX-512F.
        let [(t_lo, tri_lo), (t_hi, tri_hi)] =
            unsafe { packet16::closest16(&self.wide, &self.triangles, lo, hi, limit_lo, limit_hi) };
        let hits_lo = PrimaryHits {
            table: table_lo,
            t_limit: limit_lo,
            t: t_lo,
            tri: tri_lo,
        };
        let hits_hi = PrimaryHits {
            table: table_hi,
            t_limit: limit_hi,
            t: t_hi,
            tri: tri_hi,
        };
        // SAFETY: the caller guarantees AVX2.
        let ((mut out_lo, mut sh_lo), (mut out_hi, mut sh_hi)) = unsafe {
            (
                self.surface_packet::<true>(lo, &hits_lo),
                self.surface_packet::<true>(hi, &hits_hi),
            )
        };
        // Each light's shadow rays of both halves as one 16-ray packet.
        for (l, light) in self.world.lights.iter().enumerate() {
            if sh_lo.faces[l] | sh_hi.faces[l] != 0 {
                // SAFETY: the caller guarantees AVX2.
                let (a, b) = unsafe { (sh_lo.packet::<true>(l, light), sh_hi.packet::<true>(l, light)) };
                // SAFETY: the caller guarantees AVX-512F.
                let [occ_lo, occ_hi] =
                    unsafe { packet16::any_hit16(&self.wide, &self.triangles, &a, &b, f32::INFINITY) };
                (sh_lo.occluded[l], sh_hi.occluded[l]) = (occ_lo, occ_hi);
            }
        }
        self.light_packet::<true>(&mut out_lo, &sh_lo);
        self.light_packet::<true>(&mut out_hi, &sh_hi);
        [out_lo, out_hi]
    }

    /// The surfaces of a packet's primary hits (see `radiance_packet`) and
    /// what their shadow rays need, before any is traced.
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2 (see `packet::closest`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    unsafe fn surface_packet<const AVX: bool>(
        &self,
        p: &Packet,
        hits: &PrimaryHits,
    ) -> (PacketRadiance, PacketShadows) {
        let PrimaryHits { table, t_limit, t, tri } = *hits;
        let mut out = PacketRadiance {
            hit: [Hit::NONE; LANES],
            surface: [None; LANES],
            color: [self.world.background; LANES],
        };
        for i in 0..LANES {
            if table & (1 << i) != 0 {
                out.hit[i] = Hit {
                    t: t_limit[i],
                    triangle: HIT_TABLE,
                };
            }
        }
        // The surfaces' points and normals as lanes, for the shadow rays.
        let mut position = [[0f32; LANES]; 3];
        let mut geometric = [[0f32; LANES]; 3];
        let mut shading = [[0f32; LANES]; 3];
        let mut surfaced = 0u32;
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
            out.surface[i] = self.surface(p.origin(i), p.dir(i), out.hit[i]);
            if let Some(s) = &out.surface[i] {
                surfaced |= 1 << i;
                for a in 0..3 {
                    position[a][i] = s.surface.position[a];
                    geometric[a][i] = s.surface.geometric_normal[a];
                    shading[a][i] = s.surface.shading_normal[a];
                }
            }
        }
        // One packet of shadow rays per light (parallel rays), for the
        // lanes whose surface faces it, as `shade` casts them (the lane
        // forms of `shade::shadow_origin` and `shade::light_cosine`).
        let mut shadows = PacketShadows {
            // SAFETY: passed on from the caller.
            origins: unsafe { shade::shadow_origins::<AVX>(&position, &geometric) },
            faces: [0; MAX_PACKET_LIGHTS],
            cosine: [[0.0; LANES]; MAX_PACKET_LIGHTS],
            occluded: [0; MAX_PACKET_LIGHTS],
        };
        for (l, light) in self.world.lights.iter().enumerate() {
            let dir = Vec3A::from(light.direction);
            // SAFETY: passed on from the caller.
            let (cos_s, facing) = unsafe { shade::light_cosines::<AVX>(&geometric, &shading, dir) };
            shadows.faces[l] = facing & surfaced;
            shadows.cosine[l] = cos_s;
        }
        (out, shadows)
    }

    /// Colours the surfaces of `out` with the cosines and shadow rays of
    /// `shadows` (`shade_albedo`'s arithmetic per lane).
    #[inline(always)]
    fn light_packet<const AVX: bool>(&self, out: &mut PacketRadiance, shadows: &PacketShadows) {
        let albedo = shade::albedo_lanes::<AVX, LANES>(
            &self.world,
            out.surface.each_ref().map(|s| s.as_ref().map(|s| &s.surface)),
        );
        for (i, albedo) in albedo.into_iter().enumerate() {
            if out.surface[i].is_some() {
                out.color[i] = shade::lit(&self.world, albedo, |l| {
                    (shadows.faces[l] & !shadows.occluded[l] & (1 << i) != 0).then_some(shadows.cosine[l][i])
                });
            }
        }
    }

    /// Whether image loops trace packets (the default traversal, and few
    /// enough lights for the per-packet shadow masks).
    fn packets(&self) -> bool {
        self.traversal == Traversal::Packet8 && self.world.lights.len() <= MAX_PACKET_LIGHTS
    }

    /// A band of image rows traced eight pixels at a time, in tiles of 4x2
    /// pixels (8x1 for a band's odd last row), or where the CPU has
    /// AVX-512F and the band four rows, in 4x4 tiles whose primary rays are
    /// one 16-ray packet: `rays(rows, cols, sample)` gives the rays of
    /// sample `sample` of the pixels (rows[i], cols[i]) as lanes (lanes
    /// past the row's end are ignored; sample 0 is the pixel centre, which
    /// gives the label, instance and `depth_of` its hit), RGB the mean of
    /// `spp` samples — the single-ray rows' arithmetic, pixel by pixel.
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2 (see `packet::closest`).
    #[inline(always)]
    unsafe fn packet_rows<const AVX: bool>(
        &self,
        mut out: BandOut,
        spp: u32,
        rays: impl Fn(&[usize; LANES], &[usize; LANES], u32) -> RayLanes,
        depth_of: impl Fn(&Hit, &SurfaceHit) -> f32,
    ) {
        let (w, rows) = (out.width, out.rows());
        #[cfg(target_arch = "x86_64")]
        if AVX && rows == 4 && packet16::available() {
            for start in (0..w).step_by(LANES / 2) {
                let halves = [Tile::new(&out, 0, 2, start), Tile::new(&out, 2, 2, start)];
                let mut color = [[Vec3::ZERO; LANES]; 2];
                for sample in 0..spp.max(1) {
                    // (No closure over the halves: one that is not inlined
                    // would be compiled without AVX2.)
                    let (a, b) = (&halves[0], &halves[1]);
                    // SAFETY: passed on from the caller (AVX2).
                    let (lo, hi) = unsafe {
                        (
                            Packet::from_lanes::<AVX>(a.active, &rays(&a.rows, &a.cols, sample)),
                            Packet::from_lanes::<AVX>(b.active, &rays(&b.rows, &b.cols, sample)),
                        )
                    };
                    // SAFETY: AVX2 from the caller, AVX-512F checked above.
                    let traced = unsafe { self.radiance_packets16(&lo, &hi) };
                    for k in 0..2 {
                        halves[k].record(&mut out, sample, &traced[k], &mut color[k], &depth_of);
                    }
                }
                for k in 0..2 {
                    halves[k].finish(&mut out, &color[k], spp);
                }
            }
            return;
        }
        for row0 in (0..rows).step_by(2) {
            let tile_rows = (rows - row0).min(2);
            for start in (0..w).step_by(LANES / tile_rows) {
                let tile = Tile::new(&out, row0, tile_rows, start);
                let mut color = [Vec3::ZERO; LANES];
                for sample in 0..spp.max(1) {
                    // SAFETY: passed on from the caller.
                    let packet =
                        unsafe { Packet::from_lanes::<AVX>(tile.active, &rays(&tile.rows, &tile.cols, sample)) };
                    // SAFETY: passed on from the caller.
                    let traced = unsafe { self.radiance_packet::<AVX>(&packet) };
                    tile.record(&mut out, sample, &traced, &mut color, &depth_of);
                }
                tile.finish(&mut out, &color, spp);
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
        let band = BAND_ROWS * w;
        frame
            .rgb
            .par_chunks_mut(band)
            .zip(frame.depth.par_chunks_mut(band))
            .zip(frame.labels.par_chunks_mut(band))
            .zip(frame.instances.par_chunks_mut(band))
            .enumerate()
            .for_each(|(b, (((rgb, depth), labels), instances))| {
                let out = BandOut {
                    rgb,
                    depth,
                    labels,
                    instances,
                    width: w,
                    first_row: b * BAND_ROWS,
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
                    unsafe { self.view_rows_avx2(&ray, out) };
                    return;
                }
                let _ = avx2;
                // SAFETY: without AVX.
                unsafe { self.view_rows::<false>(&ray, out) };
            });
        debug_assert_eq!(frame.rgb.len(), w * h);
        frame
    }

    /// One band of rows of a view (see `render_view`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2 (see `packet::closest`).
    unsafe fn view_rows<const AVX: bool>(&self, ray: &ViewRays, out: BandOut) {
        let (cam, spp) = (ray.cam, ray.spp);
        let w = out.width;
        if self.packets() {
            let rays = |rows: &[usize; LANES], cols: &[usize; LANES], sample: u32| {
                let mut u: [f32; LANES] = std::array::from_fn(|i| cols[i] as f32);
                let mut v: [f32; LANES] = std::array::from_fn(|i| rows[i] as f32);
                if sample > 0 {
                    for i in 0..LANES {
                        let (du, dv) = jitter(ray.seed, ray.view_index, (rows[i] * w + cols[i]) as u32, sample);
                        u[i] += du;
                        v[i] += dv;
                    }
                }
                RayLanes {
                    o: std::array::from_fn(|a| [cam.origin[a]; LANES]),
                    // SAFETY: passed on from the caller.
                    d: unsafe { cam.directions::<AVX>(&u, &v) },
                }
            };
            // SAFETY: passed on from the caller.
            unsafe { self.packet_rows::<AVX>(out, spp, rays, |hit, _| hit.t) };
            return;
        }
        for (i, rgb) in out.rgb.iter_mut().enumerate() {
            let (row, col) = (out.first_row + i / w, i % w);
            let dir = cam.direction(col as f32, row as f32);
            let (hit, surface, mut color) = self.radiance(cam.origin, dir);
            if let Some(s) = surface {
                out.depth[i] = hit.t;
                out.labels[i] = s.class_id;
                out.instances[i] = s.instance_id;
            }
            let pixel = (row * w + col) as u32;
            for s in 1..spp {
                let (du, dv) = jitter(ray.seed, ray.view_index, pixel, s);
                let dir = cam.direction(col as f32 + du, row as f32 + dv);
                color += self.radiance(cam.origin, dir).2;
            }
            *rgb = encode_rgb(color / spp as f32);
        }
    }

    /// `view_rows` compiled with AVX2 and SSE4.1 (the texture hashes in
    /// 256-bit integer lanes, `floor` as one instruction). The same bytes:
    /// Rust never contracts a multiply and an add into an FMA, and FMA is
    /// not enabled here.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,sse4.1")]
    unsafe fn view_rows_avx2(&self, ray: &ViewRays, out: BandOut) {
        // SAFETY: this function runs only where the CPU has AVX2.
        unsafe { self.view_rows::<true>(ray, out) }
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
        let band = BAND_ROWS * cols;
        map.rgb
            .par_chunks_mut(band)
            .zip(map.height.par_chunks_mut(band))
            .zip(map.labels.par_chunks_mut(band))
            .zip(map.instances.par_chunks_mut(band))
            .enumerate()
            .for_each(|(b, (((rgb, height), labels), instances))| {
                let out = BandOut {
                    rgb,
                    depth: height,
                    labels,
                    instances,
                    width: cols,
                    first_row: b * BAND_ROWS,
                };
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    // SAFETY: the CPU has AVX2 and SSE4.1 (checked above).
                    unsafe { self.heightmap_rows_avx2(&cam, spp, seed, out) };
                    return;
                }
                let _ = avx2;
                // SAFETY: without AVX.
                unsafe { self.heightmap_rows::<false>(&cam, spp, seed, out) };
            });
        map
    }

    /// One band of rows of a height map (see `render_heightmap`).
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2 (see `packet::closest`).
    unsafe fn heightmap_rows<const AVX: bool>(&self, cam: &OrthoCamera, spp: u32, seed: u32, out: BandOut) {
        let cols = out.width;
        let dir = OrthoCamera::DIRECTION;
        let height_of = |hit: &Hit, s: &SurfaceHit| {
            if hit.triangle == HIT_TABLE {
                0.0
            } else {
                s.surface.position.z.max(0.0)
            }
        };
        if self.packets() {
            let rays = |rows: &[usize; LANES], lane_cols: &[usize; LANES], sample: u32| {
                let mut o = [[0f32; LANES]; 3];
                for i in 0..LANES {
                    let (row, col) = (rows[i], lane_cols[i]);
                    let origin = if sample == 0 {
                        cam.origin(row as f64, col as f64)
                    } else {
                        let (dr, dc) = jitter(seed, u32::MAX, (row * cols + col) as u32, sample);
                        cam.origin(row as f64 + f64::from(dr), col as f64 + f64::from(dc))
                    };
                    for a in 0..3 {
                        o[a][i] = origin[a];
                    }
                }
                RayLanes {
                    o,
                    d: std::array::from_fn(|a| [dir[a]; LANES]),
                }
            };
            // SAFETY: passed on from the caller.
            unsafe { self.packet_rows::<AVX>(out, spp, rays, height_of) };
            return;
        }
        for (i, rgb) in out.rgb.iter_mut().enumerate() {
            let (row, col) = (out.first_row + i / cols, i % cols);
            let origin = cam.origin(row as f64, col as f64);
            let (hit, surface, mut color) = self.radiance(origin, dir);
            if let Some(s) = surface {
                out.depth[i] = height_of(&hit, &s);
                out.labels[i] = s.class_id;
                out.instances[i] = s.instance_id;
            }
            let pixel = (row * cols + col) as u32;
            for s in 1..spp {
                let (dr, dc) = jitter(seed, u32::MAX, pixel, s);
                let o = cam.origin(row as f64 + f64::from(dr), col as f64 + f64::from(dc));
                color += self.radiance(o, dir).2;
            }
            *rgb = encode_rgb(color / spp as f32);
        }
    }

    /// `heightmap_rows` compiled with AVX2 and SSE4.1 (see `view_rows_avx2`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,sse4.1")]
    unsafe fn heightmap_rows_avx2(&self, cam: &OrthoCamera, spp: u32, seed: u32, out: BandOut) {
        // SAFETY: this function runs only where the CPU has AVX2.
        unsafe { self.heightmap_rows::<true>(cam, spp, seed, out) }
    }
}

/// Lights whose shadow rays a packet traces (more fall back to single rays).
const MAX_PACKET_LIGHTS: usize = 8;

/// A packet's primary hits: the lanes that hit the table (`table`, at
/// `t_limit`) and the triangle hits `(t, tri)` (`u32::MAX` where none).
#[derive(Clone, Copy)]
struct PrimaryHits {
    table: u32,
    t_limit: [f32; LANES],
    t: [f32; LANES],
    tri: [u32; LANES],
}

/// A packet's shadow rays, one packet per light: their origins (lanes),
/// the lanes whose surface faces each light, the cosines, and (once traced)
/// the lanes occluded.
struct PacketShadows {
    origins: [[f32; LANES]; 3],
    faces: [u32; MAX_PACKET_LIGHTS],
    cosine: [[f32; LANES]; MAX_PACKET_LIGHTS],
    occluded: [u32; MAX_PACKET_LIGHTS],
}

impl PacketShadows {
    /// The shadow rays toward light `l` (all parallel), for its facing lanes.
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2.
    #[inline(always)]
    unsafe fn packet<const AVX: bool>(&self, l: usize, light: &super::world::DirectionalLight) -> Packet {
        // SAFETY: passed on from the caller.
        unsafe { Packet::parallel_lanes::<AVX>(self.faces[l], Vec3A::from(light.direction), &self.origins) }
    }
}

/// What `radiance_packet` finds per lane.
struct PacketRadiance {
    hit: [Hit; LANES],
    surface: [Option<SurfaceHit>; LANES],
    color: [Vec3; LANES],
}

/// Image rows a task renders together: four, so packets are 4x2 tiles,
/// whose rays stay closer together than a row's eight, or 4x4 tiles of
/// sixteen primary rays where the CPU has AVX-512F (a last band of fewer
/// rows is traced in 4x2 tiles, and an odd last row 8x1).
const BAND_ROWS: usize = 4;

/// A band of image rows' outputs (depth for views, height for height
/// maps), row-major, `width` pixels a row, starting at image row `first_row`.
struct BandOut<'a> {
    rgb: &'a mut [[u8; 3]],
    depth: &'a mut [f32],
    labels: &'a mut [u8],
    instances: &'a mut [u16],
    width: usize,
    first_row: usize,
}

impl BandOut<'_> {
    /// Rows in the band.
    fn rows(&self) -> usize {
        self.rgb.len() / self.width
    }
}

/// A packet's pixels: `LANES / tile_rows` columns from `start` by
/// `tile_rows` rows from band row `row0`, lane i at column i % width, row
/// i / width (lanes past the image's last column inactive).
struct Tile {
    rows: [usize; LANES],
    cols: [usize; LANES],
    /// Where each lane's pixel lies in the band's outputs.
    at: [usize; LANES],
    active: u32,
}

impl Tile {
    #[inline(always)]
    fn new(out: &BandOut, row0: usize, tile_rows: usize, start: usize) -> Tile {
        let tile_w = LANES / tile_rows;
        let n = (out.width - start).min(tile_w);
        let cols: [usize; LANES] = std::array::from_fn(|i| start + i % tile_w);
        Tile {
            rows: std::array::from_fn(|i| out.first_row + row0 + i / tile_w),
            cols,
            at: std::array::from_fn(|i| (row0 + i / tile_w) * out.width + cols[i]),
            active: (0..LANES).fold(0u32, |m, i| m | (u32::from(i % tile_w < n) << i)),
        }
    }

    /// Takes sample `sample`'s results: depth, label and instance from the
    /// pixel centre (sample 0), colour summed into `color`.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    fn record(
        &self,
        out: &mut BandOut,
        sample: u32,
        traced: &PacketRadiance,
        color: &mut [Vec3; LANES],
        depth_of: &impl Fn(&Hit, &SurfaceHit) -> f32,
    ) {
        for i in 0..LANES {
            if self.active & (1 << i) == 0 {
                continue;
            }
            if sample == 0 {
                color[i] = traced.color[i];
                if let Some(s) = &traced.surface[i] {
                    out.depth[self.at[i]] = depth_of(&traced.hit[i], s);
                    out.labels[self.at[i]] = s.class_id;
                    out.instances[self.at[i]] = s.instance_id;
                }
            } else {
                color[i] += traced.color[i];
            }
        }
    }

    /// Writes the mean colour of the `spp` samples.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    fn finish(&self, out: &mut BandOut, color: &[Vec3; LANES], spp: u32) {
        for i in 0..LANES {
            if self.active & (1 << i) != 0 {
                out.rgb[self.at[i]] = encode_rgb(color[i] / spp as f32);
            }
        }
    }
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
    use crate::random::Rng;

    /// The table test of a packet's lanes, portable and AVX2, has the bits
    /// and decisions of `table_hit` ray by ray: rays down onto the table
    /// and past its edges, up, horizontal, grazing, from below, NaN.
    #[test]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    fn table_hits_of_a_packet_match_one_ray_at_a_time() {
        let config = crate::config::Config::default();
        let library = crate::assets::AssetLibrary::from_config(&config.assets).unwrap();
        let scene = crate::scene::sample_scene(
            &config.scene_settings(),
            &library,
            3,
            crate::assets::SplitSelection::All,
        )
        .unwrap();
        let tracer = CpuTracer::new(World::build(&scene).unwrap());
        let mut rng = Rng::new(12);
        let odd = [0.0, -0.0, 1e-30, -1e-30, f32::NAN, -1.0, 1.0];
        let (mut on, mut off) = (0, 0);
        for k in 0..20_000 {
            let active = if k % 3 == 0 { rng.next_u64() as u32 & 0xff } else { 0xff };
            let ray = |i: usize| {
                let mut rng = Rng::new((k * 8 + i) as u64);
                let o = Vec3A::new(
                    rng.uniform_f32(-1.0, 1.0),
                    rng.uniform_f32(-1.0, 1.0),
                    rng.uniform_f32(-0.1, 0.6),
                );
                let mut d = Vec3A::new(
                    rng.uniform_f32(-1.0, 1.0),
                    rng.uniform_f32(-1.0, 1.0),
                    rng.uniform_f32(-1.0, 0.3),
                );
                if (k + i).is_multiple_of(13) {
                    d.z = odd[(k + i) % odd.len()];
                }
                (o, d)
            };
            let p = Packet::new(active, ray);
            // SAFETY: without AVX.
            let mut forms = vec![unsafe { tracer.table_hits::<false>(&p) }];
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2.
                forms.push(unsafe { tracer.table_hits::<true>(&p) });
            }
            for (hits, t) in forms {
                for i in 0..LANES {
                    let expected = if active & (1 << i) != 0 {
                        let (o, d) = ray(i);
                        tracer.table_hit(o, d, f32::INFINITY)
                    } else {
                        Hit::NONE
                    };
                    assert_eq!(hits & (1 << i) != 0, expected.is_hit(), "packet {k} lane {i}");
                    assert_eq!(t[i].to_bits(), expected.t.to_bits(), "packet {k} lane {i}");
                    on += usize::from(expected.is_hit());
                    off += usize::from(!expected.is_hit());
                }
            }
        }
        assert!(on > 10_000 && off > 10_000, "{on} on the table, {off} off");
    }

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
