//! Packets of eight rays traced together through the 4-wide BVH: each
//! node's four boxes are tested against all eight rays (eight lanes per
//! box, which the compiler turns into 256-bit operations in the tracer's
//! AVX2 build), so neighbouring pixels share node fetches and box tests.
//!
//! Every ray's answer is the one [`Bvh4::closest`] / [`Bvh4::any_hit`]
//! gives it alone, bit for bit: per ray, the box tests are the same slab
//! arithmetic, the triangle test is [`TriangleEdges::intersect`] and a hit
//! counts by the same rule (inside its leaf box's interval, smallest t,
//! then smallest index), which no culling order can change.

use std::mem::MaybeUninit;

use glam::Vec3A;

use super::bvh::TriangleEdges;
use super::bvh4::Bvh4;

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

impl Packet {
    /// A packet of the rays `(origin(i), dir(i))` for the lanes in `active`.
    #[inline(always)]
    pub fn new(active: u32, mut ray: impl FnMut(usize) -> (Vec3A, Vec3A)) -> Packet {
        let mut p = Packet {
            o: [[0.0; LANES]; 3],
            d: [[0.0; LANES]; 3],
            inv: [[1.0; LANES]; 3],
            active,
        };
        for i in 0..LANES {
            if active & (1 << i) == 0 {
                continue;
            }
            let (o, d) = ray(i);
            let inv = super::bvh::inverse(d);
            for a in 0..3 {
                p.o[a][i] = o[a];
                p.d[a][i] = d[a];
                p.inv[a][i] = inv[a];
            }
        }
        p
    }

    #[inline(always)]
    fn origin(&self, i: usize) -> Vec3A {
        Vec3A::new(self.o[0][i], self.o[1][i], self.o[2][i])
    }

    #[inline(always)]
    fn dir(&self, i: usize) -> Vec3A {
        Vec3A::new(self.d[0][i], self.d[1][i], self.d[2][i])
    }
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
        return unsafe { slab8_avx(min, max, p, t_max) };
    }
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE is part of the x86-64 baseline; unaligned loads of
        // four floats from [f32; 8] arrays.
        unsafe { slab8_sse(min, max, p, t_max) }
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
unsafe fn slab8_sse(min: [f32; 3], max: [f32; 3], p: &Packet, t_max: &[f32; LANES]) -> (u32, [f32; LANES]) {
    use std::arch::x86_64::*;
    let mut near = [0.0f32; LANES];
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
            mask |= (_mm_movemask_ps(_mm_cmple_ps(n, f)) as u32) << at;
        }
    }
    (mask & p.active, near)
}

/// [`slab8`] as one AVX operation per step over the eight rays (the same
/// per-lane arithmetic as the SSE form).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn slab8_avx(min: [f32; 3], max: [f32; 3], p: &Packet, t_max: &[f32; LANES]) -> (u32, [f32; LANES]) {
    use std::arch::x86_64::*;
    let mut near = [0.0f32; LANES];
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
        let mask = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(n, f)) as u32;
        (mask & p.active, near)
    }
}

/// Lanes where `a[i] <= b[i]`.
#[inline(always)]
fn lanes_le(a: &[f32; LANES], b: &[f32; LANES]) -> u32 {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE is part of the x86-64 baseline; loads of four floats.
    unsafe {
        use std::arch::x86_64::*;
        let lo = _mm_movemask_ps(_mm_cmple_ps(_mm_loadu_ps(a.as_ptr()), _mm_loadu_ps(b.as_ptr())));
        let hi = _mm_movemask_ps(_mm_cmple_ps(
            _mm_loadu_ps(a.as_ptr().add(4)),
            _mm_loadu_ps(b.as_ptr().add(4)),
        ));
        (lo | (hi << 4)) as u32
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut m = 0;
        for i in 0..LANES {
            m |= u32::from(a[i] <= b[i]) << i;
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
    let mut stack = [const { MaybeUninit::<Entry>::uninit() }; STACK_SIZE];
    let mut sp = 0usize;
    let mut node = 0usize;
    let mut rays = p.active;
    loop {
        // Test the node's children; push those entered, farthest first (by
        // the first ray's entry) so the nearest pops first.
        let valid = bvh.valid_lanes(node);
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
            let key = near[first];
            let mut k = hits;
            while k > 0 && order[k - 1].2 < key {
                order[k] = order[k - 1];
                k -= 1;
            }
            order[k] = (child as u32, mask, key);
            hits += 1;
        }
        for &(child, mask, _) in &order[..hits] {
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
            let live = lanes_le(&e.near, &best_t) & e.rays;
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
            let mut lanes = live;
            while lanes != 0 {
                let r = lanes.trailing_zeros() as usize;
                lanes &= lanes - 1;
                let (o, d) = (p.origin(r), p.dir(r));
                let mut interval = None;
                for i in child..child + count {
                    let t = tris[i as usize].intersect(o, d, best_t[r]);
                    if t < best_t[r] || (t == best_t[r] && i < best[r] && t != f32::INFINITY) {
                        let (near, far) = *interval.get_or_insert_with(|| leaf_interval(min, max, p, r));
                        if near <= t && t <= far {
                            best_t[r] = t;
                            best[r] = i;
                        }
                    }
                }
            }
        }
    }
}

/// The interval of ray `r` in a box: the arithmetic of `bvh::box_interval`.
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

/// Which rays of a packet hit any triangle in (0, t_max): a bit per lane —
/// per ray the answer of [`Bvh4::any_hit`]. `AVX` as in [`closest`].
///
/// # Safety
/// With `AVX`, the CPU must have AVX.
#[inline(always)]
pub unsafe fn any_hit<const AVX: bool>(bvh: &Bvh4, tris: &[TriangleEdges], p: &Packet, t_max: f32) -> u32 {
    let mut blocked = 0u32;
    if bvh.node_count() == 0 || p.active == 0 {
        return 0;
    }
    let limit = [t_max; LANES];
    let mut stack = [const { MaybeUninit::<(u32, u32)>::uninit() }; STACK_SIZE];
    let mut sp = 0usize;
    stack[0].write((0, p.active));
    sp += 1;
    while sp > 0 {
        sp -= 1;
        // SAFETY: entries below `sp` were written before.
        let (node, rays) = unsafe { stack[sp].assume_init() };
        let rays = rays & !blocked;
        if rays == 0 {
            continue;
        }
        let node = node as usize;
        let valid = bvh.valid_lanes(node);
        for lane in 0..4 {
            if valid & (1 << lane) == 0 {
                continue;
            }
            let (mask, _) = slab8::<AVX>(bvh, node, lane, p, &limit);
            let mask = mask & rays & !blocked;
            if mask == 0 {
                continue;
            }
            let (child, count) = bvh.child(node, lane);
            if count == 0 {
                stack[sp].write((child, mask));
                sp += 1;
                continue;
            }
            let mut lanes = mask;
            while lanes != 0 {
                let r = lanes.trailing_zeros() as usize;
                lanes &= lanes - 1;
                let (o, d) = (p.origin(r), p.dir(r));
                for i in child..child + count {
                    if tris[i as usize].intersect(o, d, t_max) < t_max {
                        blocked |= 1 << r;
                        break;
                    }
                }
            }
            if blocked & p.active == p.active {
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
            let (ma, na) = unsafe { slab8_sse(min, max, &p, &t_max) };
            let (mb, nb) = slab8_lanes(min, max, &p, &t_max);
            assert_eq!(ma, mb, "box {k}");
            if is_x86_feature_detected!("avx") {
                // SAFETY: the CPU has AVX.
                let (mc, nc) = unsafe { slab8_avx(min, max, &p, &t_max) };
                assert_eq!(mc, mb, "box {k}");
                for i in 0..LANES {
                    if mc & (1 << i) != 0 {
                        assert_eq!(nc[i].to_bits(), nb[i].to_bits());
                    }
                }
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
        }
        assert!(hits > 10_000, "{hits}");
    }

    /// A fixed pseudo-random value in [0, 1) per (packet, lane).
    fn rng_free(k: usize, i: usize) -> f32 {
        crate::random::unit_f32(crate::random::sample_hash(k as u32, 7, i as u32, 0))
    }
}
