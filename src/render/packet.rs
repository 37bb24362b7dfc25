//! Packets of eight rays traced together through the 4-wide BVH: each
//! node's four boxes are first tested against the packet's bounds
//! ([`PacketBounds`], which drops the boxes no ray enters), then those left
//! against all eight rays (eight lanes per box, which the compiler turns
//! into 256-bit operations in the tracer's AVX2 build), so neighbouring
//! pixels share node fetches and box tests;
//! in a leaf, each triangle is tested against all the live rays at once
//! ([`intersect8`]).
//!
//! Every ray's answer is the one [`Bvh4::closest`] / [`Bvh4::any_hit`]
//! gives it alone, bit for bit: per ray, the box tests are the same slab
//! arithmetic, the triangle test is [`TriangleEdges::intersect`]'s
//! arithmetic (lane by lane in [`intersect8`]) and a hit
//! counts by the same rule (inside its leaf box's interval, smallest t,
//! then smallest index), which no culling order can change.

use std::mem::MaybeUninit;

use glam::Vec3A;

use super::bvh::TriangleEdges;
use super::bvh4::Bvh4;
use super::packet_bounds::PacketBounds;

/// Rays per packet.
pub const LANES: usize = 8;

/// Stack entries: each node visited pushes at most four.
const STACK_SIZE: usize = 256;

/// Up to eight rays, structure of arrays; `active` marks the lanes in use.
#[derive(Clone, Copy, Debug)]
pub struct Packet {
    /// Origins, per axis.
    pub o: [[f32; LANES]; 3],
    /// Directions, per axis.
    pub d: [[f32; LANES]; 3],
    /// Reciprocal directions (1/eps for tiny components, as the single-ray path).
    inv: [[f32; LANES]; 3],
    /// Lanes in use: bit i for ray i.
    pub active: u32,
}

/// Up to eight rays as lanes (structure of arrays), before their
/// reciprocals: what [`Packet::from_lanes`] takes.
#[derive(Clone, Copy, Debug)]
pub struct RayLanes {
    /// Origins, per axis.
    pub o: [[f32; LANES]; 3],
    /// Directions, per axis.
    pub d: [[f32; LANES]; 3],
}

impl Packet {
    /// A packet of `active` lanes that all still hold what unused lanes
    /// hold: origin 0, direction 0, reciprocal 1.
    #[inline(always)]
    fn unused(active: u32) -> Packet {
        Packet {
            o: [[0.0; LANES]; 3],
            d: [[0.0; LANES]; 3],
            inv: [[1.0; LANES]; 3],
            active,
        }
    }

    /// A packet of the rays `(origin(i), dir(i))` for the lanes in `active`.
    #[inline(always)]
    pub fn new(active: u32, mut ray: impl FnMut(usize) -> (Vec3A, Vec3A)) -> Packet {
        let mut lanes = RayLanes {
            o: [[0.0; LANES]; 3],
            d: [[0.0; LANES]; 3],
        };
        for i in 0..LANES {
            if active & (1 << i) == 0 {
                continue;
            }
            let (o, d) = ray(i);
            for a in 0..3 {
                lanes.o[a][i] = o[a];
                lanes.d[a][i] = d[a];
            }
        }
        // SAFETY: without AVX.
        unsafe { Packet::from_lanes::<false>(active, &lanes) }
    }

    /// A packet of the rays in `rays`' lanes that `active` marks (the rest
    /// are ignored): [`Packet::new`] without a ray at a time. `AVX`: in
    /// 256-bit operations (the caller is compiled for AVX2, see [`closest`]).
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    pub unsafe fn from_lanes<const AVX: bool>(active: u32, rays: &RayLanes) -> Packet {
        #[cfg(target_arch = "x86_64")]
        if AVX {
            // SAFETY: the caller guarantees AVX2.
            return unsafe { from_lanes_avx(active, rays) };
        }
        let on: [bool; LANES] = std::array::from_fn(|i| active & (1 << i) != 0);
        let mut p = Packet::unused(active);
        // Lanes not in use get origin 0, direction 0 and reciprocal 1.
        for a in 0..3 {
            for i in 0..LANES {
                if on[i] {
                    p.o[a][i] = rays.o[a][i];
                    p.d[a][i] = rays.d[a][i];
                    p.inv[a][i] = inverse_lane(rays.d[a][i]);
                }
            }
        }
        p
    }

    /// A packet of parallel rays `(origins[..][i], dir)` for the lanes in
    /// `active` (shadow rays toward a directional light): [`Packet::new`]
    /// with one direction, whose reciprocal is computed once. `AVX` as in
    /// [`Packet::from_lanes`].
    ///
    /// # Safety
    /// With `AVX`, the CPU must have AVX2.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays
    pub unsafe fn parallel_lanes<const AVX: bool>(active: u32, dir: Vec3A, origins: &[[f32; LANES]; 3]) -> Packet {
        let inv = super::bvh::inverse(dir);
        #[cfg(target_arch = "x86_64")]
        if AVX {
            // SAFETY: the caller guarantees AVX2.
            return unsafe { parallel_lanes_avx(active, dir, inv, origins) };
        }
        let mut p = Packet::unused(active);
        for a in 0..3 {
            for i in 0..LANES {
                if active & (1 << i) != 0 {
                    p.o[a][i] = origins[a][i];
                    p.d[a][i] = dir[a];
                    p.inv[a][i] = inv[a];
                }
            }
        }
        p
    }

    /// Ray `i`'s origin.
    #[inline(always)]
    pub fn origin(&self, i: usize) -> Vec3A {
        Vec3A::new(self.o[0][i], self.o[1][i], self.o[2][i])
    }

    /// Ray `i`'s direction.
    #[inline(always)]
    pub fn dir(&self, i: usize) -> Vec3A {
        Vec3A::new(self.d[0][i], self.d[1][i], self.d[2][i])
    }

    /// Reciprocal directions, per axis (what the box tests multiply by).
    #[inline(always)]
    pub fn inv(&self) -> &[[f32; LANES]; 3] {
        &self.inv
    }
}

/// All-ones in the lanes whose bit is set in `active`, zeros elsewhere.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn lane_mask_avx(active: u32) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    let set = _mm256_and_si256(_mm256_set1_epi32(active as i32), bits);
    _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, bits))
}

/// [`Packet::from_lanes`] in 256-bit operations: [`inverse_lane`] as a
/// blend of `1 / x` and `±1 / EPSILON`, then the unused lanes blended out.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn from_lanes_avx(active: u32, rays: &RayLanes) -> Packet {
    use std::arch::x86_64::*;
    let mut p = Packet::unused(active);
    // SAFETY: the caller guarantees AVX2; every pointer is to eight floats.
    unsafe {
        let on = lane_mask_avx(active);
        let sign = _mm256_set1_ps(-0.0);
        let (one, eps, tiny) = (
            _mm256_set1_ps(1.0),
            _mm256_set1_ps(f32::EPSILON),
            _mm256_set1_ps(1.0 / f32::EPSILON),
        );
        for a in 0..3 {
            let o = _mm256_loadu_ps(rays.o[a].as_ptr());
            let d = _mm256_loadu_ps(rays.d[a].as_ptr());
            let small = _mm256_cmp_ps::<_CMP_LE_OQ>(_mm256_andnot_ps(sign, d), eps);
            let signed_tiny = _mm256_or_ps(_mm256_and_ps(sign, d), tiny);
            let inv = _mm256_blendv_ps(_mm256_div_ps(one, d), signed_tiny, small);
            _mm256_storeu_ps(p.o[a].as_mut_ptr(), _mm256_and_ps(o, on));
            _mm256_storeu_ps(p.d[a].as_mut_ptr(), _mm256_and_ps(d, on));
            _mm256_storeu_ps(p.inv[a].as_mut_ptr(), _mm256_blendv_ps(one, inv, on));
        }
    }
    p
}

/// [`Packet::parallel_lanes`] in 256-bit operations (`inv`: the
/// direction's reciprocal).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn parallel_lanes_avx(active: u32, dir: Vec3A, inv: Vec3A, origins: &[[f32; LANES]; 3]) -> Packet {
    use std::arch::x86_64::*;
    let mut p = Packet::unused(active);
    // SAFETY: the caller guarantees AVX2; every pointer is to eight floats.
    unsafe {
        let on = lane_mask_avx(active);
        for a in 0..3 {
            let o = _mm256_loadu_ps(origins[a].as_ptr());
            _mm256_storeu_ps(p.o[a].as_mut_ptr(), _mm256_and_ps(o, on));
            _mm256_storeu_ps(p.d[a].as_mut_ptr(), _mm256_and_ps(_mm256_set1_ps(dir[a]), on));
            let inv = _mm256_blendv_ps(_mm256_set1_ps(1.0), _mm256_set1_ps(inv[a]), on);
            _mm256_storeu_ps(p.inv[a].as_mut_ptr(), inv);
        }
    }
    p
}

/// One component of [`super::bvh::inverse`], bit for bit, without a branch:
/// a tiny or zero component's `signum(x) / EPSILON` is exactly
/// `±(1 / EPSILON)` (a power of two), and NaN takes the `1 / x` side in both.
#[inline(always)]
fn inverse_lane(x: f32) -> f32 {
    let tiny = (1.0 / f32::EPSILON).copysign(x);
    let reciprocal = 1.0 / x;
    if x.abs() <= f32::EPSILON { tiny } else { reciprocal }
}

/// A stack entry: child `lane` of wide node `node`, the rays that entered
/// its box and where each entered.
#[derive(Clone, Copy)]
struct Entry {
    node: u32,
    lane: u32,
    rays: u32,
    near: [f32; LANES],
}

/// Slab test of one child box against every ray: the rays that meet it
/// before their `t_max`, and their entry distances (the single-ray slab
/// arithmetic lane by lane).
#[inline(always)]
fn slab8<const AVX: bool>(
    bvh: &Bvh4,
    node: usize,
    child: usize,
    p: &Packet,
    t_max: &[f32; LANES],
) -> (u32, [f32; LANES]) {
    let (min, max) = bvh.child_box(node, child);
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: `AVX` is only set by callers compiled with AVX2 (see `closest`).
        let (mask, near, _) = unsafe { slab8_avx(min, max, p, t_max) };
        return (mask, near);
    }
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE is part of the x86-64 baseline; unaligned loads of
        // four floats from [f32; 8] arrays.
        let (mask, near, _) = unsafe { slab8_sse(min, max, p, t_max) };
        (mask, near)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        slab8_lanes(min, max, p, t_max)
    }
}

/// The lane-by-lane form of [`slab8`] (the reference for the SSE form).
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
#[inline(always)]
fn slab8_lanes(min: [f32; 3], max: [f32; 3], p: &Packet, t_max: &[f32; LANES]) -> (u32, [f32; LANES]) {
    let mut near = [0.0f32; LANES];
    let mut mask = 0;
    for i in 0..LANES {
        let mut n = 0.0f32;
        let mut f = t_max[i];
        for a in 0..3 {
            let t1 = (min[a] - p.o[a][i]) * p.inv[a][i];
            let t2 = (max[a] - p.o[a][i]) * p.inv[a][i];
            n = n.max(t1.min(t2));
            f = f.min(t1.max(t2));
        }
        near[i] = n;
        mask |= u32::from(n <= f) << i;
    }
    (mask & p.active, near)
}

/// [`slab8`] as two SSE halves of four rays. `minps`/`maxps` differ from
/// `f32::min`/`max` only on NaN, which these products never are (finite
/// boxes, origins and clamped reciprocals).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn slab8_sse(
    min: [f32; 3],
    max: [f32; 3],
    p: &Packet,
    t_max: &[f32; LANES],
) -> (u32, [f32; LANES], [f32; LANES]) {
    use std::arch::x86_64::*;
    let mut near = [0.0f32; LANES];
    let mut far = [0.0f32; LANES];
    let mut mask = 0;
    // SAFETY: see `slab8`; every pointer is to four floats inside an [f32; 8].
    unsafe {
        for half in 0..2 {
            let at = 4 * half;
            let mut n = _mm_setzero_ps();
            let mut f = _mm_loadu_ps(t_max.as_ptr().add(at));
            for a in 0..3 {
                let o = _mm_loadu_ps(p.o[a].as_ptr().add(at));
                let inv = _mm_loadu_ps(p.inv[a].as_ptr().add(at));
                let t1 = _mm_mul_ps(_mm_sub_ps(_mm_set1_ps(min[a]), o), inv);
                let t2 = _mm_mul_ps(_mm_sub_ps(_mm_set1_ps(max[a]), o), inv);
                n = _mm_max_ps(n, _mm_min_ps(t1, t2));
                f = _mm_min_ps(f, _mm_max_ps(t1, t2));
            }
            _mm_storeu_ps(near.as_mut_ptr().add(at), n);
            _mm_storeu_ps(far.as_mut_ptr().add(at), f);
            mask |= (_mm_movemask_ps(_mm_cmple_ps(n, f)) as u32) << at;
        }
    }
    (mask & p.active, near, far)
}

/// [`slab8`] as one AVX operation per step over the eight rays (the same
/// per-lane arithmetic as the SSE form). It inlines into the AVX2 row
/// functions that call it; a caller compiled without AVX calls it.
///
/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn slab8_avx(
    min: [f32; 3],
    max: [f32; 3],
    p: &Packet,
    t_max: &[f32; LANES],
) -> (u32, [f32; LANES], [f32; LANES]) {
    use std::arch::x86_64::*;
    let mut near = [0.0f32; LANES];
    let mut far = [0.0f32; LANES];
    // SAFETY: every pointer is to eight floats of an [f32; 8].
    unsafe {
        let mut n = _mm256_setzero_ps();
        let mut f = _mm256_loadu_ps(t_max.as_ptr());
        for a in 0..3 {
            let o = _mm256_loadu_ps(p.o[a].as_ptr());
            let inv = _mm256_loadu_ps(p.inv[a].as_ptr());
            let t1 = _mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(min[a]), o), inv);
            let t2 = _mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(max[a]), o), inv);
            n = _mm256_max_ps(n, _mm256_min_ps(t1, t2));
            f = _mm256_min_ps(f, _mm256_max_ps(t1, t2));
        }
        _mm256_storeu_ps(near.as_mut_ptr(), n);
        _mm256_storeu_ps(far.as_mut_ptr(), f);
        let mask = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(n, f)) as u32;
        (mask & p.active, near, far)
    }
}

/// Inserts a child entered, `(child, rays, key)`, into `order[..hits]`,
/// which stays sorted by key, largest first: pushed in this order, the
/// child the packet's first ray enters nearest pops first.
#[inline(always)]
pub(crate) fn insert_farthest_first(order: &mut [(u32, u32, f32); 4], hits: usize, entry: (u32, u32, f32)) {
    let mut k = hits;
    while k > 0 && order[k - 1].2 < entry.2 {
        order[k] = order[k - 1];
        k -= 1;
    }
    order[k] = entry;
}

/// Fetches child `child` of wide node `node` ahead of its pop: its node,
/// or its leaf's first triangle (the nearest child pops next; the others
/// wait, which is when this pays).
#[inline(always)]
pub(crate) fn prefetch_child(bvh: &Bvh4, tris: &[TriangleEdges], node: usize, child: usize) {
    let (index, count) = bvh.child(node, child);
    if count == 0 {
        bvh.prefetch(index as usize);
    } else if let Some(tri) = tris.get(index as usize) {
        prefetch(tri);
    }
}

/// Asks the CPU to fetch the cache line at `x` ahead of its use (a hint;
/// no effect on any result).
#[inline(always)]
pub(crate) fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: prefetching never faults.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((x as *const T).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// Lanes where `a[i] <= b[i]`.
#[inline(always)]
fn lanes_le(a: &[f32; LANES], b: &[f32; LANES]) -> u32 {
    lanes_below::<true>(a, b)
}

/// Lanes where `a[i] < b[i]`.
#[inline(always)]
fn lanes_lt(a: &[f32; LANES], b: &[f32; LANES]) -> u32 {
    lanes_below::<false>(a, b)
}

/// [`lanes_le`] in one 256-bit compare with `AVX` (the same ordered
/// predicate, false on NaN). `AVX` as in [`closest`].
#[inline(always)]
fn lanes_le_wide<const AVX: bool>(a: &[f32; LANES], b: &[f32; LANES]) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: `AVX` only in callers compiled with AVX2 (see `closest`).
        return unsafe { lanes_le_avx(a, b) };
    }
    lanes_le(a, b)
}

/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn lanes_le_avx(a: &[f32; LANES], b: &[f32; LANES]) -> u32 {
    use std::arch::x86_64::*;
    // SAFETY: both pointers are to eight floats of an [f32; 8].
    unsafe {
        _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(
            _mm256_loadu_ps(a.as_ptr()),
            _mm256_loadu_ps(b.as_ptr()),
        )) as u32
    }
}

/// Lanes where `a[i] <= b[i]` (`INCLUSIVE`) or `a[i] < b[i]`.
#[inline(always)]
fn lanes_below<const INCLUSIVE: bool>(a: &[f32; LANES], b: &[f32; LANES]) -> u32 {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE is part of the x86-64 baseline; loads of four floats.
    unsafe {
        use std::arch::x86_64::*;
        let half = |at: usize| {
            let (x, y) = (_mm_loadu_ps(a.as_ptr().add(at)), _mm_loadu_ps(b.as_ptr().add(at)));
            _mm_movemask_ps(if INCLUSIVE {
                _mm_cmple_ps(x, y)
            } else {
                _mm_cmplt_ps(x, y)
            }) as u32
        };
        half(0) | (half(4) << 4)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut m = 0;
        for i in 0..LANES {
            m |= u32::from(if INCLUSIVE { a[i] <= b[i] } else { a[i] < b[i] }) << i;
        }
        m
    }
}

/// Closest hits of a packet: `(t, triangle)` per lane, `(t_max, u32::MAX)`
/// where a ray hits nothing before its `t_max` — per ray the answer of
/// [`Bvh4::closest`]. `AVX`: box tests in 256-bit operations; the caller
/// must be compiled with AVX2 (the tracer's `*_avx2` row functions), so
/// only `unsafe` code may set it.
///
/// # Safety
/// With `AVX`, the CPU must have AVX.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lanes index several arrays
pub unsafe fn closest<const AVX: bool>(
    bvh: &Bvh4,
    tris: &[TriangleEdges],
    p: &Packet,
    t_max: [f32; LANES],
) -> ([f32; LANES], [u32; LANES]) {
    let mut best_t = t_max;
    let mut best = [u32::MAX; LANES];
    if bvh.node_count() == 0 || p.active == 0 {
        return (best_t, best);
    }
    let bounds = packet_bounds::<AVX>(p);
    let mut far_max = largest_limit::<AVX>(&best_t, p.active);
    let mut stack = [const { MaybeUninit::<Entry>::uninit() }; STACK_SIZE];
    let mut sp = 0usize;
    let mut node = 0usize;
    let mut rays = p.active;
    loop {
        // Test the node's children the packet may enter; push those
        // entered, farthest first (by the first ray's entry) so the
        // nearest pops first.
        let valid = bvh.valid_lanes(node) & bounds.enters(bvh, node, far_max);
        let mut order = [(0u32, 0u32, 0f32); 4];
        let mut hits = 0;
        let first = rays.trailing_zeros() as usize;
        let mut nears = [[0f32; LANES]; 4];
        for child in 0..4 {
            if valid & (1 << child) == 0 {
                continue;
            }
            let (mask, near) = slab8::<AVX>(bvh, node, child, p, &best_t);
            let mask = mask & rays;
            if mask == 0 {
                continue;
            }
            nears[child] = near;
            insert_farthest_first(&mut order, hits, (child as u32, mask, near[first]));
            hits += 1;
        }
        for &(child, mask, _) in &order[..hits] {
            prefetch_child(bvh, tris, node, child as usize);
            stack[sp].write(Entry {
                node: node as u32,
                lane: child,
                rays: mask,
                near: nears[child as usize],
            });
            sp += 1;
        }
        // Pop until an inner node; leaves are intersected on the way.
        loop {
            if sp == 0 {
                return (best_t, best);
            }
            sp -= 1;
            // SAFETY: entries below `sp` were written by the push above.
            let e = unsafe { stack[sp].assume_init() };
            let live = lanes_le_wide::<AVX>(&e.near, &best_t) & e.rays;
            if live == 0 {
                continue;
            }
            let (child, count) = bvh.child(e.node as usize, e.lane as usize);
            if count == 0 {
                node = child as usize;
                rays = live;
                break;
            }
            let (min, max) = bvh.child_box(e.node as usize, e.lane as usize);
            // Each triangle against all eight lanes at once (per lane the
            // scalar test's bits; even for one live ray this measured
            // faster than the scalar test), and the hit rule per lane.
            let (near, far) = leaf_intervals::<AVX>(min, max, p);
            let mut taken = 0;
            for i in child..child + count {
                // SAFETY: `AVX` as the caller guarantees.
                let t = unsafe { intersect8::<AVX>(&tris[i as usize], p, &best_t) };
                let (closer, tied) = hit_lanes::<AVX>(&t, &best_t, &near, &far);
                let mut take = closer & live;
                let mut tied = tied & live;
                while tied != 0 {
                    let r = tied.trailing_zeros() as usize;
                    tied &= tied - 1;
                    take |= u32::from(i < best[r]) << r;
                }
                taken |= take;
                while take != 0 {
                    let r = take.trailing_zeros() as usize;
                    take &= take - 1;
                    best_t[r] = t[r];
                    best[r] = i;
                }
            }
            // Limits only shrink: recomputed where a hit moved one.
            if taken != 0 {
                far_max = largest_limit::<AVX>(&best_t, p.active);
            }
        }
    }
}

/// The packet's bounds for [`PacketBounds::enters`].
#[inline(always)]
fn packet_bounds<const AVX: bool>(p: &Packet) -> PacketBounds {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        use std::arch::x86_64::*;
        // SAFETY: `AVX` is only set by callers compiled with AVX2; loads of
        // the packet's [f32; 8] arrays.
        unsafe {
            let lanes = lane_mask_avx(p.active);
            let (inf, neg) = (_mm256_set1_ps(f32::INFINITY), _mm256_set1_ps(f32::NEG_INFINITY));
            let range = |v: &[[f32; LANES]; 3]| {
                let mut lo = [0f32; 3];
                let mut hi = [0f32; 3];
                for a in 0..3 {
                    let x = _mm256_loadu_ps(v[a].as_ptr());
                    lo[a] = horizontal_min_avx(_mm256_blendv_ps(inf, x, lanes));
                    hi[a] = horizontal_max_avx(_mm256_blendv_ps(neg, x, lanes));
                }
                (lo, hi)
            };
            let (o_lo, o_hi) = range(&p.o);
            let (inv_lo, inv_hi) = range(&p.inv);
            return PacketBounds::from_ranges(p.active != 0, o_lo, o_hi, inv_lo, inv_hi);
        }
    }
    PacketBounds::of_lanes(&p.o, &p.inv, p.active)
}

/// The smallest of a register's eight lanes (a NaN lane may or may not
/// come through: `PacketBounds::from_ranges` turns the test off on one).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn horizontal_min_avx(x: std::arch::x86_64::__m256) -> f32 {
    use std::arch::x86_64::*;
    let m = _mm_min_ps(_mm256_castps256_ps128(x), _mm256_extractf128_ps::<1>(x));
    let m = _mm_min_ps(m, _mm_movehl_ps(m, m));
    _mm_cvtss_f32(_mm_min_ss(m, _mm_shuffle_ps::<1>(m, m)))
}

/// The largest of a register's eight lanes (as `horizontal_min_avx`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn horizontal_max_avx(x: std::arch::x86_64::__m256) -> f32 {
    use std::arch::x86_64::*;
    let m = _mm_max_ps(_mm256_castps256_ps128(x), _mm256_extractf128_ps::<1>(x));
    let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
    _mm_cvtss_f32(_mm_max_ss(m, _mm_shuffle_ps::<1>(m, m)))
}

/// The largest of the limits of the lanes of `active`.
#[inline(always)]
fn largest_limit<const AVX: bool>(t: &[f32; LANES], active: u32) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        use std::arch::x86_64::*;
        // SAFETY: as in `packet_bounds`.
        unsafe {
            let x = _mm256_loadu_ps(t.as_ptr());
            return horizontal_max_avx(_mm256_blendv_ps(
                _mm256_set1_ps(f32::NEG_INFINITY),
                x,
                lane_mask_avx(active),
            ));
        }
    }
    let mut m = f32::NEG_INFINITY;
    for (i, &x) in t.iter().enumerate() {
        if active & (1 << i) != 0 {
            m = m.max(x);
        }
    }
    m
}

/// The interval of ray `r` in a box: the arithmetic of `bvh::box_interval`
/// (the reference for [`leaf_intervals`]).
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
#[inline(always)]
fn leaf_interval(min: [f32; 3], max: [f32; 3], p: &Packet, r: usize) -> (f32, f32) {
    let mut n = 0.0f32;
    let mut f = f32::INFINITY;
    for a in 0..3 {
        let t1 = (min[a] - p.o[a][r]) * p.inv[a][r];
        let t2 = (max[a] - p.o[a][r]) * p.inv[a][r];
        n = n.max(t1.min(t2));
        f = f.min(t1.max(t2));
    }
    (n, f)
}

/// [`leaf_interval`] for every lane: the rays' [near, far] in a box, far
/// not clipped to their `t_max`. Both only feed comparisons, so the SSE
/// form's `minps`/`maxps` (which may pick the other zero's sign) are exact.
#[inline(always)]
fn leaf_intervals<const AVX: bool>(min: [f32; 3], max: [f32; 3], p: &Packet) -> ([f32; LANES], [f32; LANES]) {
    #[cfg(target_arch = "x86_64")]
    {
        let far = [f32::INFINITY; LANES];
        if AVX {
            // SAFETY: `AVX` only in callers compiled with AVX2 (see `closest`).
            let (_, near, far) = unsafe { slab8_avx(min, max, p, &far) };
            return (near, far);
        }
        // SAFETY: SSE is part of the x86-64 baseline.
        let (_, near, far) = unsafe { slab8_sse(min, max, p, &far) };
        (near, far)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut near = [0.0; LANES];
        let mut far = [f32::INFINITY; LANES];
        for r in 0..LANES {
            (near[r], far[r]) = leaf_interval(min, max, p, r);
        }
        (near, far)
    }
}

/// Lanes where triangle hit `t` beats the best so far inside the leaf's
/// interval (`t < best_t`), and lanes where it ties a finite best (the
/// caller breaks the tie by triangle index): the scalar rule of
/// [`closest`] lane by lane. `AVX` as in [`closest`].
#[inline(always)]
fn hit_lanes<const AVX: bool>(
    t: &[f32; LANES],
    best_t: &[f32; LANES],
    near: &[f32; LANES],
    far: &[f32; LANES],
) -> (u32, u32) {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: `AVX` only in callers compiled with AVX2 (see `closest`).
        return unsafe { hit_lanes_avx(t, best_t, near, far) };
    }
    hit_lanes_sse(t, best_t, near, far)
}

/// [`hit_lanes`] in 128-bit halves (the baseline; the reference for the
/// AVX form).
#[inline(always)]
fn hit_lanes_sse(t: &[f32; LANES], best_t: &[f32; LANES], near: &[f32; LANES], far: &[f32; LANES]) -> (u32, u32) {
    let inside = lanes_le(near, t) & lanes_le(t, far);
    let closer = lanes_lt(t, best_t);
    let finite = lanes_lt(t, &[f32::INFINITY; LANES]);
    let tied = lanes_le(t, best_t) & !closer & finite;
    (closer & inside, tied & inside)
}

/// [`hit_lanes`] in 256-bit compares: the same ordered predicates (false
/// on NaN) as the SSE form's `cmpleps` / `cmpltps`, so the same masks.
///
/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn hit_lanes_avx(
    t: &[f32; LANES],
    best_t: &[f32; LANES],
    near: &[f32; LANES],
    far: &[f32; LANES],
) -> (u32, u32) {
    use std::arch::x86_64::*;
    // SAFETY: every pointer is to eight floats of an [f32; 8].
    unsafe {
        let t = _mm256_loadu_ps(t.as_ptr());
        let best = _mm256_loadu_ps(best_t.as_ptr());
        let inside = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_LE_OQ>(_mm256_loadu_ps(near.as_ptr()), t),
            _mm256_cmp_ps::<_CMP_LE_OQ>(t, _mm256_loadu_ps(far.as_ptr())),
        );
        let closer = _mm256_cmp_ps::<_CMP_LT_OQ>(t, best);
        let finite = _mm256_cmp_ps::<_CMP_LT_OQ>(t, _mm256_set1_ps(f32::INFINITY));
        let tied = _mm256_andnot_ps(closer, _mm256_and_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(t, best), finite));
        (
            _mm256_movemask_ps(_mm256_and_ps(closer, inside)) as u32,
            _mm256_movemask_ps(_mm256_and_ps(tied, inside)) as u32,
        )
    }
}

/// [`TriangleEdges::intersect`] of one triangle against all eight rays,
/// each lane with its own `t_max`: per lane the same bits (the same
/// products, sums and division in the same order, never fused; the scalar
/// test's early exits become masks with the same NaN behaviour).
///
/// # Safety
/// With `AVX`, the CPU must have AVX (see [`closest`]).
#[inline(always)]
unsafe fn intersect8<const AVX: bool>(tri: &TriangleEdges, p: &Packet, t_max: &[f32; LANES]) -> [f32; LANES] {
    #[cfg(target_arch = "x86_64")]
    {
        let mut t = [0.0; LANES];
        if AVX {
            // SAFETY: the caller guarantees AVX.
            unsafe { intersect8_avx(tri, p, t_max, &mut t) };
        } else {
            // SAFETY: SSE2 is part of the x86-64 baseline.
            unsafe {
                intersect4_sse(tri, p, t_max, 0, &mut t);
                intersect4_sse(tri, p, t_max, 4, &mut t);
            }
        }
        t
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::array::from_fn(|r| tri.intersect(p.origin(r), p.dir(r), t_max[r]))
    }
}

/// Möller–Trumbore over lanes, written once for SSE and AVX registers: the
/// register type's operations are passed in (broadcast, load, store,
/// arithmetic, bitwise and/andnot/or, and the six compares with the
/// scalar test's NaN behaviour); the result goes to `$out[$at..]`.
macro_rules! moller_trumbore {
    ($tri:expr, $p:expr, $t_max:expr, $at:expr, $out:expr,
     $set1:ident, $load:ident, $store:ident, $add:ident, $sub:ident, $mul:ident, $div:ident,
     $and:ident, $andnot:ident, $or:ident,
     $neq_uq:expr, $ge_oq:expr, $le_oq:expr, $nlt_uq:expr, $ngt_uq:expr, $gt_oq:expr) => {{
        let tri = $tri;
        let p = $p;
        let at = $at;
        // No closures here: a closure that is not inlined would compile
        // without AVX and call every intrinsic out of line.
        let (v0, e1, e2) = (
            [$set1(tri.v0.x), $set1(tri.v0.y), $set1(tri.v0.z)],
            [$set1(tri.e1.x), $set1(tri.e1.y), $set1(tri.e1.z)],
            [$set1(tri.e2.x), $set1(tri.e2.y), $set1(tri.e2.z)],
        );
        let o = [
            $load(p.o[0].as_ptr().add(at)),
            $load(p.o[1].as_ptr().add(at)),
            $load(p.o[2].as_ptr().add(at)),
        ];
        let d = [
            $load(p.d[0].as_ptr().add(at)),
            $load(p.d[1].as_ptr().add(at)),
            $load(p.d[2].as_ptr().add(at)),
        ];
        // glam's cross and dot: x = a.y*b.z - a.z*b.y, ...; (x*x' + y*y') + z*z'.
        macro_rules! cross {
            ($a:expr, $b:expr) => {{
                let (a, b) = ($a, $b);
                [
                    $sub($mul(a[1], b[2]), $mul(a[2], b[1])),
                    $sub($mul(a[2], b[0]), $mul(a[0], b[2])),
                    $sub($mul(a[0], b[1]), $mul(a[1], b[0])),
                ]
            }};
        }
        macro_rules! dot {
            ($a:expr, $b:expr) => {{
                let (a, b) = ($a, $b);
                $add($add($mul(a[0], b[0]), $mul(a[1], b[1])), $mul(a[2], b[2]))
            }};
        }
        let pv = cross!(d, e2);
        let det = dot!(e1, pv);
        let inv_det = $div($set1(1.0), det);
        let s = [$sub(o[0], v0[0]), $sub(o[1], v0[1]), $sub(o[2], v0[2])];
        let u = $mul(dot!(s, pv), inv_det);
        let q = cross!(s, e1);
        let v = $mul(dot!(d, q), inv_det);
        let t = $mul(dot!(e2, q), inv_det);
        let (zero, one) = ($set1(0.0), $set1(1.0));
        let t_max = $load($t_max.as_ptr().add(at));
        // The scalar test continues where: det != 0 (true on NaN), 0 <= u
        // <= 1 (false on NaN), !(v < 0), !(u + v > 1) (true on NaN),
        // 0 < t <= t_max.
        let ok = $and(
            $and(
                $and($neq_uq(det, zero), $ge_oq(u, zero)),
                $and($le_oq(u, one), $nlt_uq(v, zero)),
            ),
            $and($and($ngt_uq($add(u, v), one), $gt_oq(t, zero)), $le_oq(t, t_max)),
        );
        let result = $or($and(ok, t), $andnot(ok, $set1(f32::INFINITY)));
        $store($out.as_mut_ptr().add(at), result);
    }};
}

/// [`intersect8`] for lanes `at..at + 4` in SSE2.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn intersect4_sse(tri: &TriangleEdges, p: &Packet, t_max: &[f32; LANES], at: usize, out: &mut [f32; LANES]) {
    use std::arch::x86_64::*;
    // SAFETY: SSE2 is the x86-64 baseline; every pointer is to four floats
    // inside an [f32; 8] (`at` is 0 or 4).
    unsafe {
        moller_trumbore!(
            tri,
            p,
            t_max,
            at,
            out,
            _mm_set1_ps,
            _mm_loadu_ps,
            _mm_storeu_ps,
            _mm_add_ps,
            _mm_sub_ps,
            _mm_mul_ps,
            _mm_div_ps,
            _mm_and_ps,
            _mm_andnot_ps,
            _mm_or_ps,
            _mm_cmpneq_ps,
            _mm_cmpge_ps,
            _mm_cmple_ps,
            _mm_cmpnlt_ps,
            _mm_cmpngt_ps,
            _mm_cmpgt_ps
        );
    }
}

/// [`intersect8`] in one AVX register (inlined into the AVX2 row
/// functions, as [`slab8_avx`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn intersect8_avx(tri: &TriangleEdges, p: &Packet, t_max: &[f32; LANES], out: &mut [f32; LANES]) {
    use std::arch::x86_64::*;
    // SAFETY: the caller guarantees AVX; every pointer is to eight floats
    // of an [f32; 8].
    unsafe {
        moller_trumbore!(
            tri,
            p,
            t_max,
            0,
            out,
            _mm256_set1_ps,
            _mm256_loadu_ps,
            _mm256_storeu_ps,
            _mm256_add_ps,
            _mm256_sub_ps,
            _mm256_mul_ps,
            _mm256_div_ps,
            _mm256_and_ps,
            _mm256_andnot_ps,
            _mm256_or_ps,
            _mm256_cmp_ps::<_CMP_NEQ_UQ>,
            _mm256_cmp_ps::<_CMP_GE_OQ>,
            _mm256_cmp_ps::<_CMP_LE_OQ>,
            _mm256_cmp_ps::<_CMP_NLT_UQ>,
            _mm256_cmp_ps::<_CMP_NGT_UQ>,
            _mm256_cmp_ps::<_CMP_GT_OQ>
        );
    }
}

/// Which rays of a packet hit any triangle in (0, t_max): a bit per lane —
/// per ray the answer of [`Bvh4::any_hit`]. `AVX` as in [`closest`].
///
/// # Safety
/// With `AVX`, the CPU must have AVX.
#[inline(always)]
pub unsafe fn any_hit<const AVX: bool>(bvh: &Bvh4, tris: &[TriangleEdges], p: &Packet, t_max: f32) -> u32 {
    let limit = [t_max; LANES];
    let bounds = packet_bounds::<AVX>(p);
    any_hit_lanes(
        bvh,
        tris,
        p.active,
        |node| bounds.enters(bvh, node, t_max),
        |node, lane| slab8::<AVX>(bvh, node, lane, p, &limit).0,
        // SAFETY: `AVX` as the caller guarantees.
        |tri| lanes_lt(&unsafe { intersect8::<AVX>(tri, p, &limit) }, &limit),
    )
}

/// The any-hit traversal of a packet of up to 32 lanes, whatever their
/// width in registers (this module's eight, `packet16`'s sixteen): the
/// lanes of `active` that `enter(node, child)` (a child box's slab test)
/// and then `hit(triangle)` (a triangle's test) let through, depth first,
/// a lane leaving as soon as it is blocked. The answer is each lane's own,
/// whatever the order.
#[inline(always)]
pub(crate) fn any_hit_lanes(
    bvh: &Bvh4,
    tris: &[TriangleEdges],
    active: u32,
    mut cull: impl FnMut(usize) -> u32,
    mut enter: impl FnMut(usize, usize) -> u32,
    mut hit: impl FnMut(&TriangleEdges) -> u32,
) -> u32 {
    let mut blocked = 0u32;
    if bvh.node_count() == 0 || active == 0 {
        return 0;
    }
    let mut stack = [const { MaybeUninit::<(u32, u32)>::uninit() }; STACK_SIZE];
    stack[0].write((0, active));
    let mut sp = 1usize;
    while sp > 0 {
        sp -= 1;
        // SAFETY: entries below `sp` were written before.
        let (node, rays) = unsafe { stack[sp].assume_init() };
        let rays = rays & !blocked;
        if rays == 0 {
            continue;
        }
        let node = node as usize;
        let valid = bvh.valid_lanes(node) & cull(node);
        for lane in 0..4 {
            if valid & (1 << lane) == 0 {
                continue;
            }
            let mask = enter(node, lane) & rays & !blocked;
            if mask == 0 {
                continue;
            }
            let (child, count) = bvh.child(node, lane);
            if count == 0 {
                // Popped after this node's other children: fetch it now.
                bvh.prefetch(child as usize);
                stack[sp].write((child, mask));
                sp += 1;
                continue;
            }
            let mut open = mask;
            for i in child..child + count {
                let blocks = hit(&tris[i as usize]) & open;
                blocked |= blocks;
                open &= !blocks;
                if open == 0 {
                    break;
                }
            }
            if blocked & active == active {
                return blocked;
            }
        }
    }
    blocked
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;
    use crate::render::bvh::FlatBvh;
    use crate::render::bvh4::test_soup::random_soup;

    /// Every lane gets the single-ray answer, on soups with slivers and
    /// coincident copies, for coherent packets (a camera's neighbouring
    /// pixels, parallel shadow rays) and incoherent ones, full and partial.
    #[test]
    fn packets_match_single_rays() {
        let mut rng = Rng::new(21);
        let soup = random_soup(&mut rng, 3000);
        let bvh = FlatBvh::build(&soup);
        let wide = Bvh4::from_binary(&bvh);
        let tris = bvh.edges_in_leaf_order(&soup);
        let (mut hits, mut blocked) = (0, 0);
        for k in 0..3000 {
            let active = if k % 5 == 0 {
                (rng.next_u64() as u32) & 0xff
            } else {
                0xff
            };
            let eye = Vec3A::new(rng.uniform_f32(-0.2, 1.2), rng.uniform_f32(-0.2, 1.2), 0.6);
            let base = Vec3A::new(rng.uniform_f32(-0.5, 0.5), rng.uniform_f32(-0.5, 0.5), -1.0);
            let light = Vec3A::new(rng.uniform_f32(-0.5, 0.5), rng.uniform_f32(-0.5, 0.5), 1.0).normalize();
            let ray = |i: usize| -> (Vec3A, Vec3A) {
                match k % 3 {
                    0 => (eye, base + Vec3A::new(i as f32 * 0.003, (i / 4) as f32 * 0.003, 0.0)),
                    1 => (Vec3A::new(eye.x + i as f32 * 0.002, eye.y, rng_free(k, i) * 0.3), light),
                    _ => (
                        Vec3A::new(rng_free(k, i), rng_free(k + 1, i), 0.5),
                        Vec3A::new(rng_free(k + 2, i) - 0.5, rng_free(k + 3, i) - 0.5, -1.0),
                    ),
                }
            };
            let p = Packet::new(active, ray);
            let t_max = [
                f32::INFINITY,
                0.5,
                f32::INFINITY,
                0.4,
                f32::INFINITY,
                1.0,
                0.3,
                f32::INFINITY,
            ];
            // SAFETY: without AVX.
            let (t, tri) = unsafe { closest::<false>(&wide, &tris, &p, t_max) };
            let occluded = unsafe { any_hit::<false>(&wide, &tris, &p, f32::INFINITY) };
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx") {
                // SAFETY: the CPU has AVX.
                assert_eq!(unsafe { closest::<true>(&wide, &tris, &p, t_max) }, (t, tri));
                assert_eq!(unsafe { any_hit::<true>(&wide, &tris, &p, f32::INFINITY) }, occluded);
            }
            for i in 0..LANES {
                if active & (1 << i) == 0 {
                    assert_eq!(occluded & (1 << i), 0);
                    continue;
                }
                let (o, d) = ray(i);
                let single = wide.closest(&tris, o, d, t_max[i]);
                let packed = (tri[i] != u32::MAX).then_some((t[i], tri[i]));
                assert_eq!(packed, single, "packet {k} lane {i}");
                let b = wide.any_hit(&tris, o, d, f32::INFINITY);
                assert_eq!(occluded & (1 << i) != 0, b, "packet {k} lane {i}");
                hits += usize::from(single.is_some());
                blocked += usize::from(b);
            }
        }
        assert!(hits > 3000 && blocked > 3000, "{hits} hits, {blocked} blocked");
    }

    /// The hit masks in 256-bit compares against the rule written per lane
    /// (`closest`'s: inside [near, far], closer, or tied and finite), on
    /// values with ties, zeros of both signs, infinities and NaN.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx_hit_masks_match_the_rule_per_lane() {
        if !is_x86_feature_detected!("avx") {
            return;
        }
        let specials = [
            0.0,
            -0.0,
            1.0,
            0.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MIN_POSITIVE,
        ];
        let mut rng = Rng::new(9);
        let pick = |rng: &mut Rng| -> [f32; LANES] {
            std::array::from_fn(|_| {
                if rng.below(3) == 0 {
                    specials[rng.below(specials.len() as u64) as usize]
                } else {
                    (rng.below(5) as f32) * 0.25
                }
            })
        };
        let (mut closers, mut ties) = (0, 0);
        for _ in 0..20_000 {
            let (t, best, near, far) = (pick(&mut rng), pick(&mut rng), pick(&mut rng), pick(&mut rng));
            let (mut closer, mut tied) = (0u32, 0u32);
            for i in 0..LANES {
                let inside = near[i] <= t[i] && t[i] <= far[i];
                let c = t[i] < best[i];
                closer |= u32::from(inside && c) << i;
                tied |= u32::from(inside && !c && t[i] <= best[i] && t[i] < f32::INFINITY) << i;
            }
            // SAFETY: the CPU has AVX.
            let avx = unsafe { hit_lanes_avx(&t, &best, &near, &far) };
            assert_eq!(avx, (closer, tied), "t {t:?} best {best:?} near {near:?} far {far:?}");
            assert_eq!(hit_lanes_sse(&t, &best, &near, &far), (closer, tied));
            let le: u32 = (0..LANES).map(|i| u32::from(near[i] <= best[i]) << i).sum();
            // SAFETY: the CPU has AVX.
            assert_eq!(unsafe { lanes_le_avx(&near, &best) }, le);
            closers += closer.count_ones();
            ties += tied.count_ones();
        }
        assert!(closers > 1000 && ties > 1000, "{closers} closer, {ties} tied");
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn sse_slab_test_matches_the_lane_form() {
        let mut rng = Rng::new(4);
        let mut hits = 0;
        for k in 0..20_000usize {
            let mut v = || rng.uniform_f32(-1.0, 2.0);
            let (a, b) = ([v(), v(), v()], [v(), v(), v()]);
            let min = [a[0].min(b[0]), a[1].min(b[1]), a[2].min(b[2])];
            let max = [a[0].max(b[0]), a[1].max(b[1]), a[2].max(b[2])];
            let p = Packet::new(0xff, |i| {
                let f = |j: usize| rng_free(8 * k + i, j);
                let o = Vec3A::new(f(1) * 3.0 - 1.0, f(2) * 3.0 - 1.0, 1.5);
                let d = Vec3A::new(f(3) - 0.5, if i % 3 == 0 { 0.0 } else { f(4) - 0.5 }, -1.0);
                (o, d)
            });
            let t_max = std::array::from_fn(|i| {
                if i % 2 == 0 {
                    f32::INFINITY
                } else {
                    rng_free(8 * k + i, 5) * 2.0
                }
            });
            // SAFETY: SSE is part of the x86-64 baseline.
            let (ma, na, _) = unsafe { slab8_sse(min, max, &p, &t_max) };
            let (mb, nb) = slab8_lanes(min, max, &p, &t_max);
            assert_eq!(ma, mb, "box {k}");
            if is_x86_feature_detected!("avx") {
                // SAFETY: the CPU has AVX.
                let (mc, nc, _) = unsafe { slab8_avx(min, max, &p, &t_max) };
                assert_eq!(mc, mb, "box {k}");
                for i in 0..LANES {
                    if mc & (1 << i) != 0 {
                        assert_eq!(nc[i].to_bits(), nb[i].to_bits());
                    }
                }
            }
            // The leaf intervals (unclipped far) against the per-ray form;
            // they feed only comparisons, so values, not zero signs.
            let (near, far) = leaf_intervals::<false>(min, max, &p);
            for i in 0..LANES {
                assert_eq!((near[i], far[i]), leaf_interval(min, max, &p, i), "box {k} lane {i}");
            }
            if is_x86_feature_detected!("avx") {
                assert_eq!(leaf_intervals::<true>(min, max, &p), (near, far), "box {k}");
            }
            hits += ma.count_ones();
            for i in 0..LANES {
                if ma & (1 << i) != 0 {
                    assert_eq!(na[i].to_bits(), nb[i].to_bits());
                }
            }
            let (x, y) = (
                std::array::from_fn(|i| rng_free(k, i)),
                std::array::from_fn(|i| rng_free(k + 1, i)),
            );
            let expected = (0..LANES).fold(0, |m, i| m | (u32::from(x[i] <= y[i]) << i));
            assert_eq!(lanes_le(&x, &y), expected);
            let strict = (0..LANES).fold(0, |m, i| m | (u32::from(x[i] < y[i]) << i));
            assert_eq!(lanes_lt(&x, &y), strict);
            assert_eq!(lanes_lt(&x, &x), 0);
            assert_eq!(lanes_le(&x, &x), 0xff);
        }
        assert!(hits > 10_000, "{hits}");
    }

    /// Lane by lane the scalar test's bits, in both register forms: random
    /// triangles and rays, rays in the triangle's plane (det 0), through
    /// its vertices and edges, tiny and huge triangles, and per-lane t_max
    /// at, below and above the hit.
    #[test]
    fn intersect8_matches_the_scalar_test_bit_for_bit() {
        let mut rng = Rng::new(9);
        let mut hits = 0;
        for k in 0..40_000usize {
            let scale = [1e-4f32, 1.0, 30.0][k % 3];
            let mut v = || {
                Vec3A::new(
                    rng.uniform_f32(-1.0, 1.0),
                    rng.uniform_f32(-1.0, 1.0),
                    rng.uniform_f32(-1.0, 1.0),
                )
            };
            let corners = [v() * scale, v() * scale, v() * scale];
            let tri = TriangleEdges::new(&corners);
            let target = [corners[0], (corners[0] + corners[1]) * 0.5, v() * 0.2 * scale];
            let eye = v() * 2.0 * scale;
            let p = Packet::new(0xff, |i| match i {
                // In the triangle's plane: det is 0 or nearly.
                0 => (corners[0] - Vec3A::from(tri.e1), tri.e1.into()),
                // Through a vertex, an edge's midpoint, the centroid.
                1 | 2 => (eye, target[i - 1] - eye),
                3 => (eye, (corners[0] + corners[1] + corners[2]) / 3.0 - eye),
                _ => (eye, target[2] + v() * 0.3 * scale - eye),
            });
            let exact: [f32; LANES] = std::array::from_fn(|r| tri.intersect(p.origin(r), p.dir(r), f32::INFINITY));
            let t_max: [f32; LANES] = std::array::from_fn(|r| match (k + r) % 4 {
                0 => f32::INFINITY,
                1 => exact[r],
                2 => f32::from_bits(exact[r].to_bits().wrapping_sub(1)),
                _ => rng.uniform_f32(0.0, 3.0) * scale,
            });
            let expected: [f32; LANES] = std::array::from_fn(|r| tri.intersect(p.origin(r), p.dir(r), t_max[r]));
            // SAFETY: without AVX.
            let sse = unsafe { intersect8::<false>(&tri, &p, &t_max) };
            assert_eq!(sse.map(f32::to_bits), expected.map(f32::to_bits), "case {k}");
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx") {
                // SAFETY: the CPU has AVX.
                let avx = unsafe { intersect8::<true>(&tri, &p, &t_max) };
                assert_eq!(avx.map(f32::to_bits), expected.map(f32::to_bits), "case {k}");
            }
            hits += expected.iter().filter(|t| t.is_finite()).count();
        }
        assert!(hits > 50_000, "{hits}");
    }

    /// The branch-free reciprocal has the bits of `bvh::inverse` on every
    /// kind of component, and a packet of parallel rays is the packet of
    /// the same rays built one by one.
    #[test]
    fn packet_reciprocals_have_the_bits_of_one_ray_at_a_time() {
        let eps = f32::EPSILON;
        let mut special = vec![
            0.0,
            -0.0,
            eps,
            -eps,
            f32::from_bits(eps.to_bits() + 1),
            f32::from_bits(eps.to_bits() - 1),
            -f32::from_bits(eps.to_bits() + 1),
            1e-30,
            -1e-30,
            f32::from_bits(1),
            f32::MIN_POSITIVE,
            1.0,
            -3.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MAX,
        ];
        let mut rng = Rng::new(5);
        special.extend((0..10_000).map(|k| rng.uniform_f32(-1.0, 1.0) * [1.0, 1e-6, 1e-7][k % 3]));
        for (k, x) in special.chunks(3).enumerate() {
            let d = Vec3A::new(x[0], x[1 % x.len()], x[2 % x.len()]);
            let expected = crate::render::bvh::inverse(d);
            for a in 0..3 {
                assert_eq!(inverse_lane(d[a]).to_bits(), expected[a].to_bits(), "{:e}", d[a]);
            }
            let active = [0xff, 0x5a, 0x01, 0x80][k % 4];
            let origin = |i: usize| Vec3A::new(i as f32 * 0.1, x[0], 2.0);
            // Garbage (NaN) in the unused lanes.
            let mut origins = [[f32::NAN; LANES]; 3];
            for i in (0..LANES).filter(|i| active & (1 << i) != 0) {
                for (axis, x) in origins.iter_mut().zip(origin(i).to_array()) {
                    axis[i] = x;
                }
            }
            let (one, many) = (
                // SAFETY: without AVX.
                unsafe { Packet::parallel_lanes::<false>(active, d, &origins) },
                Packet::new(active, |i| (origin(i), d)),
            );
            let bits = |p: &Packet| {
                [p.o, p.d, p.inv]
                    .iter()
                    .flatten()
                    .flatten()
                    .map(|x| x.to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(&one), bits(&many), "{d:?}");
            assert_eq!(one.active, many.active);
            // The 256-bit forms, with lanes of different directions.
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx2") {
                let mut lanes = RayLanes {
                    o: [[f32::NAN; LANES]; 3],
                    d: [[f32::NAN; LANES]; 3],
                };
                for i in (0..LANES).filter(|i| active & (1 << i) != 0) {
                    for a in 0..3 {
                        lanes.o[a][i] = origin(i)[a];
                        lanes.d[a][i] = x[(a + i) % x.len()];
                    }
                }
                let dir = |i: usize| Vec3A::from_array(std::array::from_fn(|a| lanes.d[a][i]));
                let reference = Packet::new(active, |i| (origin(i), dir(i)));
                // SAFETY: the CPU has AVX2.
                let (portable, wide) = unsafe {
                    (
                        Packet::from_lanes::<false>(active, &lanes),
                        Packet::from_lanes::<true>(active, &lanes),
                    )
                };
                assert_eq!(bits(&portable), bits(&reference), "{d:?}");
                assert_eq!(bits(&wide), bits(&reference), "{d:?}");
                // SAFETY: the CPU has AVX2.
                let wide = unsafe { Packet::parallel_lanes::<true>(active, d, &origins) };
                assert_eq!(bits(&wide), bits(&one), "{d:?}");
            }
        }
    }

    /// A fixed pseudo-random value in [0, 1) per (packet, lane).
    fn rng_free(k: usize, i: usize) -> f32 {
        crate::random::unit_f32(crate::random::sample_hash(k as u32, 7, i as u32, 0))
    }
}
