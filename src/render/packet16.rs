//! Sixteen rays (a 4x4 pixel tile: two [`Packet`]s of 4x2) traced together
//! through the 4-wide BVH in 512-bit registers on CPUs with AVX-512F: the
//! tile's primary rays ([`closest16`]) and each light's shadow rays of the
//! tile ([`any_hit16`]).
//!
//! The point is the instruction count, not the arithmetic width: on AMD's
//! Zen 4 a 512-bit operation runs as two 256-bit halves (the FMA peak is
//! the same for both widths, `cargo bench --bench segnet`), but it is one
//! instruction, so a node's box tests, a leaf's triangle tests and the
//! traversal's bookkeeping (stack, ordering, masks) serve sixteen rays for
//! the cost in instructions of eight. As in [`packet`](super::packet), a
//! node's boxes are first tested against the packet's bounds
//! ([`PacketBounds`]), and only those some ray may enter get the per-ray
//! tests.
//!
//! Every ray's answer is [`packet::closest`]'s (or [`packet::any_hit`]'s),
//! bit for bit: per lane the same slab arithmetic, the same Möller–Trumbore
//! products, sums and division in the same order with the same NaN
//! behaviour (the compares are the same predicates), and the same hit rule
//! (inside the leaf box's interval, smallest t, then smallest triangle
//! index). The best hits are kept in registers and updated by masked
//! blends.

use super::bvh::TriangleEdges;
use super::bvh4::Bvh4;
use super::packet::{LANES, Packet, any_hit_lanes, insert_farthest_first, prefetch_child};
use super::packet_bounds::PacketBounds;

/// Rays per 16-ray packet.
pub const LANES16: usize = 2 * LANES;

/// Whether the CPU can trace 16-ray packets (AVX-512F), detected at run
/// time. Callers use them only inside the AVX2 build of their loops, so
/// `VIEWMAP_PORTABLE` turns them off with it. The answers are the same
/// either way.
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Traversal stack entries: each visited node pushes at most four.
#[cfg(target_arch = "x86_64")]
const STACK_SIZE: usize = 256;

/// Sixteen rays as 512-bit lanes: lanes 0..8 from one packet, 8..16 from
/// the other.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Rays16 {
    o: [__m512; 3],
    d: [__m512; 3],
    inv: [__m512; 3],
    /// Lanes in use: bit i for ray i.
    active: u32,
}

/// Two eight-float arrays as one register (`lo` in lanes 0..8).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn join(lo: &[f32; LANES], hi: &[f32; LANES]) -> __m512 {
    // SAFETY: each load is of the eight floats of an [f32; 8].
    let (a, b) = unsafe { (_mm256_loadu_ps(lo.as_ptr()), _mm256_loadu_ps(hi.as_ptr())) };
    _mm512_castpd_ps(_mm512_insertf64x4::<1>(
        _mm512_castps_pd(_mm512_castps256_ps512(a)),
        _mm256_castps_pd(b),
    ))
}

/// A register's lanes split back into two eight-float arrays.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn split(v: __m512) -> [[f32; LANES]; 2] {
    let mut all = [0f32; LANES16];
    // SAFETY: sixteen floats into an [f32; 16].
    unsafe { _mm512_storeu_ps(all.as_mut_ptr(), v) };
    [std::array::from_fn(|i| all[i]), std::array::from_fn(|i| all[LANES + i])]
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn rays16(lo: &Packet, hi: &Packet) -> Rays16 {
    let axes =
        |a: &[[f32; LANES]; 3], b: &[[f32; LANES]; 3]| [join(&a[0], &b[0]), join(&a[1], &b[1]), join(&a[2], &b[2])];
    Rays16 {
        o: axes(&lo.o, &hi.o),
        d: axes(&lo.d, &hi.d),
        inv: axes(lo.inv(), hi.inv()),
        active: lo.active | (hi.active << LANES),
    }
}

/// The slab test of one box against the sixteen rays: entry and exit
/// distances, `far` starting from `far0` (the rays' limits for node tests,
/// infinity for a leaf's interval). The operand order of every min/max is
/// `packet::slab8_avx`'s.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn slab16(min: [f32; 3], max: [f32; 3], r: &Rays16, far0: __m512) -> (__m512, __m512) {
    let mut n = _mm512_setzero_ps();
    let mut f = far0;
    for a in 0..3 {
        let t1 = _mm512_mul_ps(_mm512_sub_ps(_mm512_set1_ps(min[a]), r.o[a]), r.inv[a]);
        let t2 = _mm512_mul_ps(_mm512_sub_ps(_mm512_set1_ps(max[a]), r.o[a]), r.inv[a]);
        n = _mm512_max_ps(n, _mm512_min_ps(t1, t2));
        f = _mm512_min_ps(f, _mm512_max_ps(t1, t2));
    }
    (n, f)
}

/// Möller–Trumbore for sixteen lanes: `packet`'s `moller_trumbore!`
/// arithmetic in the same order, its compares as masks (the same
/// predicates, so the same NaN behaviour); INFINITY where the scalar test
/// returns a miss.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn intersect16(tri: &TriangleEdges, r: &Rays16, t_max: __m512) -> __m512 {
    let (zero, one) = (_mm512_setzero_ps(), _mm512_set1_ps(1.0));
    let v0 = [
        _mm512_set1_ps(tri.v0.x),
        _mm512_set1_ps(tri.v0.y),
        _mm512_set1_ps(tri.v0.z),
    ];
    let e1 = [
        _mm512_set1_ps(tri.e1.x),
        _mm512_set1_ps(tri.e1.y),
        _mm512_set1_ps(tri.e1.z),
    ];
    let e2 = [
        _mm512_set1_ps(tri.e2.x),
        _mm512_set1_ps(tri.e2.y),
        _mm512_set1_ps(tri.e2.z),
    ];
    // glam's cross and dot: x = a.y*b.z - a.z*b.y, ...; (x*x' + y*y') + z*z'.
    let cross = |a: &[__m512; 3], b: &[__m512; 3]| {
        [
            _mm512_sub_ps(_mm512_mul_ps(a[1], b[2]), _mm512_mul_ps(a[2], b[1])),
            _mm512_sub_ps(_mm512_mul_ps(a[2], b[0]), _mm512_mul_ps(a[0], b[2])),
            _mm512_sub_ps(_mm512_mul_ps(a[0], b[1]), _mm512_mul_ps(a[1], b[0])),
        ]
    };
    let dot = |a: &[__m512; 3], b: &[__m512; 3]| {
        _mm512_add_ps(
            _mm512_add_ps(_mm512_mul_ps(a[0], b[0]), _mm512_mul_ps(a[1], b[1])),
            _mm512_mul_ps(a[2], b[2]),
        )
    };
    let pv = cross(&r.d, &e2);
    let det = dot(&e1, &pv);
    let inv_det = _mm512_div_ps(one, det);
    let s = [
        _mm512_sub_ps(r.o[0], v0[0]),
        _mm512_sub_ps(r.o[1], v0[1]),
        _mm512_sub_ps(r.o[2], v0[2]),
    ];
    let u = _mm512_mul_ps(dot(&s, &pv), inv_det);
    let q = cross(&s, &e1);
    let v = _mm512_mul_ps(dot(&r.d, &q), inv_det);
    let t = _mm512_mul_ps(dot(&e2, &q), inv_det);
    // The scalar test continues where: det != 0 (true on NaN), 0 <= u <= 1
    // (false on NaN), !(v < 0), !(u + v > 1) (true on NaN), 0 < t <= t_max.
    let ok = _mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(det, zero)
        & _mm512_cmp_ps_mask::<_CMP_GE_OQ>(u, zero)
        & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(u, one)
        & _mm512_cmp_ps_mask::<_CMP_NLT_UQ>(v, zero)
        & _mm512_cmp_ps_mask::<_CMP_NGT_UQ>(_mm512_add_ps(u, v), one)
        & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(t, zero)
        & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(t, t_max);
    _mm512_mask_blend_ps(ok, _mm512_set1_ps(f32::INFINITY), t)
}

/// The packet's bounds for [`PacketBounds::enters`]: the ranges of its
/// active rays' origins and inverse directions.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn packet_bounds(r: &Rays16) -> PacketBounds {
    let m = r.active as u16;
    let range = |v: &[__m512; 3], f: fn(__mmask16, __m512) -> f32| [f(m, v[0]), f(m, v[1]), f(m, v[2])];
    PacketBounds::from_ranges(
        m != 0,
        range(&r.o, _mm512_mask_reduce_min_ps),
        range(&r.o, _mm512_mask_reduce_max_ps),
        range(&r.inv, _mm512_mask_reduce_min_ps),
        range(&r.inv, _mm512_mask_reduce_max_ps),
    )
}

/// Closest hits of the sixteen rays of `lo` (lanes 0..8) and `hi` (lanes
/// 8..16): per lane `(t, triangle)`, `(t_max, u32::MAX)` where the ray hits
/// nothing before its `t_max` — per half exactly what
/// [`packet::closest`](super::packet::closest) returns for that packet.
///
/// # Safety
/// The CPU must have AVX-512F ([`available`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // children index the node and `nears`
pub unsafe fn closest16(
    bvh: &Bvh4,
    tris: &[TriangleEdges],
    lo: &Packet,
    hi: &Packet,
    t_max_lo: [f32; LANES],
    t_max_hi: [f32; LANES],
) -> [([f32; LANES], [u32; LANES]); 2] {
    use std::mem::MaybeUninit;

    /// A pushed child: its node and slot, the rays that entered its box and
    /// where they entered it.
    #[derive(Clone, Copy)]
    struct Entry {
        near: __m512,
        node: u32,
        lane: u32,
        rays: u32,
    }

    let r = rays16(lo, hi);
    let mut best_t = join(&t_max_lo, &t_max_hi);
    let mut best = _mm512_set1_epi32(-1);
    let result = |best_t: __m512, best: __m512i| {
        let mut idx = [0u32; LANES16];
        // SAFETY: sixteen u32 into a [u32; 16].
        unsafe { _mm512_storeu_si512(idx.as_mut_ptr().cast(), best) };
        let [t_lo, t_hi] = split(best_t);
        [
            (t_lo, std::array::from_fn(|i| idx[i])),
            (t_hi, std::array::from_fn(|i| idx[LANES + i])),
        ]
    };
    if bvh.node_count() == 0 || r.active == 0 {
        return result(best_t, best);
    }
    let inf = _mm512_set1_ps(f32::INFINITY);
    let bounds = packet_bounds(&r);
    let mut far_max = _mm512_mask_reduce_max_ps(r.active as u16, best_t);
    let mut stack = [const { MaybeUninit::<Entry>::uninit() }; STACK_SIZE];
    let mut sp = 0usize;
    let mut node = 0usize;
    let mut rays = r.active;
    loop {
        // Test the node's children the packet may enter; push those
        // entered, farthest first (by the first ray's entry) so the
        // nearest pops first.
        let valid = bvh.valid_lanes(node) & bounds.enters(bvh, node, far_max);
        let mut order = [(0u32, 0u32, 0f32); 4];
        let mut nears = [_mm512_setzero_ps(); 4];
        let mut hits = 0;
        let first = rays.trailing_zeros() as usize;
        for child in 0..4 {
            if valid & (1 << child) == 0 {
                continue;
            }
            let (min, max) = bvh.child_box(node, child);
            let (n, f) = slab16(min, max, &r, best_t);
            let mask = u32::from(_mm512_cmp_ps_mask::<_CMP_LE_OQ>(n, f)) & rays;
            if mask == 0 {
                continue;
            }
            nears[child] = n;
            let key = _mm512_cvtss_f32(_mm512_permutexvar_ps(_mm512_set1_epi32(first as i32), n));
            insert_farthest_first(&mut order, hits, (child as u32, mask, key));
            hits += 1;
        }
        for &(child, mask, _) in &order[..hits] {
            prefetch_child(bvh, tris, node, child as usize);
            stack[sp].write(Entry {
                near: nears[child as usize],
                node: node as u32,
                lane: child,
                rays: mask,
            });
            sp += 1;
        }
        // Pop until an inner node; leaves are intersected on the way.
        loop {
            if sp == 0 {
                return result(best_t, best);
            }
            sp -= 1;
            // SAFETY: entries below `sp` were written by the push above.
            let e = unsafe { stack[sp].assume_init() };
            let live = u32::from(_mm512_cmp_ps_mask::<_CMP_LE_OQ>(e.near, best_t)) & e.rays;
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
            let (near, far) = slab16(min, max, &r, inf);
            let live = live as u16;
            let mut taken = 0;
            for i in child..child + count {
                let t = intersect16(&tris[i as usize], &r, best_t);
                // `packet::hit_lanes`' rule: inside the leaf's interval, and
                // closer, or tied with a finite best and of a smaller index
                // (unsigned: no hit yet is u32::MAX).
                let inside = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(near, t) & _mm512_cmp_ps_mask::<_CMP_LE_OQ>(t, far);
                let closer = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(t, best_t);
                let finite = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(t, inf);
                let tied = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(t, best_t) & !closer & finite;
                let index = _mm512_set1_epi32(i as i32);
                let smaller = _mm512_cmplt_epu32_mask(index, best);
                let take = (closer | (tied & smaller)) & inside & live;
                best_t = _mm512_mask_blend_ps(take, best_t, t);
                best = _mm512_mask_blend_epi32(take, best, index);
                taken |= take;
            }
            // Limits only shrink: recomputed where a hit moved one.
            if taken != 0 {
                far_max = _mm512_mask_reduce_max_ps(r.active as u16, best_t);
            }
        }
    }
}

/// Which of the sixteen rays of `lo` (lanes 0..8) and `hi` (8..16) hit any
/// triangle in (0, t_max): per half the bits
/// [`packet::any_hit`](super::packet::any_hit) returns for that packet.
///
/// # Safety
/// The CPU must have AVX-512F ([`available`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub unsafe fn any_hit16(bvh: &Bvh4, tris: &[TriangleEdges], lo: &Packet, hi: &Packet, t_max: f32) -> [u32; 2] {
    let r = rays16(lo, hi);
    let limit = _mm512_set1_ps(t_max);
    let bounds = packet_bounds(&r);
    let blocked = any_hit_lanes(
        bvh,
        tris,
        r.active,
        |node| bounds.enters(bvh, node, t_max),
        |node, lane| {
            let (min, max) = bvh.child_box(node, lane);
            let (n, f) = slab16(min, max, &r, limit);
            u32::from(_mm512_cmp_ps_mask::<_CMP_LE_OQ>(n, f))
        },
        |tri| u32::from(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(intersect16(tri, &r, limit), limit)),
    );
    [blocked & 0xff, blocked >> LANES]
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::random::Rng;
    use crate::render::bvh::FlatBvh;
    use crate::render::bvh4::test_soup::random_soup;
    use crate::render::packet;
    use glam::Vec3A;

    /// Both halves get [`packet::closest`]'s answer bit for bit, and
    /// [`packet::any_hit`]'s, on soups with slivers and coincident copies,
    /// for coherent 4x4 tiles, random rays, partial packets and per-lane
    /// limits.
    #[test]
    fn sixteen_lanes_match_two_packets_of_eight() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            eprintln!("skipped: no AVX-512F");
            return;
        }
        let mut rng = Rng::new(21);
        let (mut compared, mut occluded) = (0, 0);
        for soup_seed in 0..6 {
            let tris_raw = random_soup(&mut Rng::new(100 + soup_seed), 400);
            let flat = FlatBvh::build(&tris_raw);
            let tris = flat.edges_in_leaf_order(&tris_raw);
            let wide = Bvh4::from_binary(&flat);
            for k in 0..300 {
                let coherent = k % 3 != 0;
                let origin = Vec3A::new(rng.uniform_f32(0.1, 0.9), rng.uniform_f32(0.1, 0.9), 2.5);
                let base = Vec3A::new(rng.uniform_f32(-0.1, 0.1), rng.uniform_f32(-0.1, 0.1), -1.0);
                let mut ray = |lane: usize| -> (Vec3A, Vec3A) {
                    if coherent {
                        let (x, y) = ((lane % 4) as f32, (lane / 4) as f32);
                        (origin, base + Vec3A::new(x * 0.01, y * 0.01, 0.0))
                    } else {
                        let o = Vec3A::new(
                            rng.uniform_f32(-1.0, 2.0),
                            rng.uniform_f32(-1.0, 2.0),
                            rng.uniform_f32(-1.0, 3.0),
                        );
                        let d = Vec3A::new(
                            rng.uniform_f32(-1.0, 1.0),
                            rng.uniform_f32(-1.0, 1.0),
                            rng.uniform_f32(-1.0, 1.0),
                        );
                        (o, if lane == 5 { Vec3A::new(0.0, 0.0, -1.0) } else { d })
                    }
                };
                let rays: Vec<(Vec3A, Vec3A)> = (0..LANES16).map(&mut ray).collect();
                let active_lo = if k % 7 == 0 { 0b1011_0110 } else { 0xff };
                let active_hi = if k % 5 == 0 { 0b0000_0011 } else { 0xff };
                let lo = Packet::new(active_lo, |i| rays[i]);
                let hi = Packet::new(active_hi, |i| rays[LANES + i]);
                let limit = |i: usize| {
                    if (k + i).is_multiple_of(4) {
                        rng_limit(k, i)
                    } else {
                        f32::INFINITY
                    }
                };
                let (t_lo, t_hi): ([f32; LANES], [f32; LANES]) =
                    (std::array::from_fn(limit), std::array::from_fn(|i| limit(LANES + i)));
                // SAFETY: the CPU has AVX-512F (checked above), hence AVX.
                let got = unsafe { closest16(&wide, &tris, &lo, &hi, t_lo, t_hi) };
                // Any-hits, with a finite limit for some packets.
                let any_limit = if k % 4 == 1 { rng_limit(k, 3) } else { f32::INFINITY };
                // SAFETY: as above.
                let blocked = unsafe { any_hit16(&wide, &tris, &lo, &hi, any_limit) };
                for (half, p) in [&lo, &hi].into_iter().enumerate() {
                    // SAFETY: as above.
                    let want = unsafe { packet::any_hit::<true>(&wide, &tris, p, any_limit) } & p.active;
                    assert_eq!(
                        blocked[half] & p.active,
                        want,
                        "soup {soup_seed} packet {k} half {half}"
                    );
                    occluded += want.count_ones();
                }
                for (half, (p, t_max)) in [(&lo, t_lo), (&hi, t_hi)].into_iter().enumerate() {
                    // SAFETY: as above.
                    let want = unsafe { packet::closest::<true>(&wide, &tris, p, t_max) };
                    for i in 0..LANES {
                        if p.active & (1 << i) == 0 {
                            continue;
                        }
                        assert_eq!(
                            (got[half].0[i].to_bits(), got[half].1[i]),
                            (want.0[i].to_bits(), want.1[i]),
                            "soup {soup_seed} packet {k} half {half} lane {i}"
                        );
                        compared += usize::from(want.1[i] != u32::MAX);
                    }
                }
            }
        }
        assert!(compared > 4000, "only {compared} hits compared");
        assert!(occluded > 4000, "only {occluded} occluded rays compared");
    }

    fn rng_limit(k: usize, i: usize) -> f32 {
        0.5 + ((k * 31 + i * 17) % 23) as f32 * 0.1
    }
}
