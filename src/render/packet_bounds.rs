//! A conservative test of a wide node's four child boxes against a whole
//! packet of rays at once, before the exact per-ray slab tests: the
//! packet's rays share a node's traversal, and most of the boxes a packet
//! tests (about two in three, `benches/tracer_rays.rs`'s scenes) are ones
//! no ray of it enters. One 4-wide test of the packet's bounds rejects
//! those, so only the boxes some ray may enter get the per-ray tests.
//!
//! Why it changes no result: a ray's slab distances are
//! `fl(fl(plane - o) * inv)`, and correctly rounded subtraction and
//! multiplication are monotonic in each operand (no fused multiply-add:
//! the two roundings are the per-ray test's own). So the same two
//! operations on the ends of the rays' ranges of `o` and `inv` (per axis)
//! give a lower bound of every ray's entry distance and an upper bound of
//! every ray's exit distance, each one a value the per-ray test could
//! have computed, not an estimate. Where the bounds say the box is
//! missed, every ray's exact test says so too, and the traversal skips
//! exactly the boxes whose per-ray mask would have been empty: the same
//! nodes, leaves and hits, in the same order.
//!
//! The bounds need the entry plane per axis, so every ray's inverse
//! direction on an axis must share a sign; where one axis's do not (a
//! packet whose directions straddle an axis plane), the test lets every
//! box through.

use super::bvh4::Bvh4;

/// Per axis, the ends of a packet's ranges that bound its rays' slab
/// distances ([`PacketBounds::enters`]).
#[derive(Clone, Copy, Debug)]
pub struct PacketBounds {
    /// Whether every axis's inverse directions share a sign (and there is
    /// a ray at all); otherwise [`PacketBounds::enters`] passes every box.
    usable: bool,
    /// Per axis: whether the rays run toward -axis (the box's max plane is
    /// the entry plane).
    negative: [bool; 3],
    /// Per axis: the origin end where `entry plane - o` is smallest (the
    /// largest origin for rays toward +axis, the smallest otherwise)...
    o_entry: [f32; 3],
    /// ...and the one where `exit plane - o` is largest.
    o_exit: [f32; 3],
    /// Per axis: the smallest and largest inverse direction.
    inv_lo: [f32; 3],
    inv_hi: [f32; 3],
}

impl PacketBounds {
    /// The bounds of rays whose origins lie in `o_lo..=o_hi` and inverse
    /// directions in `inv_lo..=inv_hi`, per axis (`any`: whether there is
    /// a ray at all).
    #[inline(always)]
    pub fn from_ranges(any: bool, o_lo: [f32; 3], o_hi: [f32; 3], inv_lo: [f32; 3], inv_hi: [f32; 3]) -> PacketBounds {
        let mut b = PacketBounds {
            usable: any,
            negative: [false; 3],
            o_entry: [0.0; 3],
            o_exit: [0.0; 3],
            inv_lo,
            inv_hi,
        };
        for a in 0..3 {
            // A NaN among the ends (a reduction may pass one on from a ray
            // with a NaN origin, which enters no box itself) would reject
            // every box, so it turns the test off.
            if o_lo[a].is_nan() || o_hi[a].is_nan() {
                b.usable = false;
            }
            if inv_lo[a] > 0.0 {
                // Entry at the min plane, `min - o` smallest at the largest
                // origin; exit at the max plane, `max - o` largest at the
                // smallest.
                (b.o_entry[a], b.o_exit[a]) = (o_hi[a], o_lo[a]);
            } else if inv_hi[a] < 0.0 {
                // Entry at the max plane: `(max - o) * inv` is smallest
                // where `max - o` is largest, at the smallest origin; exit
                // at the min plane, largest at the largest origin.
                b.negative[a] = true;
                (b.o_entry[a], b.o_exit[a]) = (o_lo[a], o_hi[a]);
            } else {
                b.usable = false;
            }
        }
        b
    }

    /// The bounds of the lanes of `active` of a packet given as origins and
    /// inverse directions per axis (`N` lanes).
    #[inline(always)]
    pub fn of_lanes<const N: usize>(o: &[[f32; N]; 3], inv: &[[f32; N]; 3], active: u32) -> PacketBounds {
        let (mut o_lo, mut o_hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        let (mut inv_lo, mut inv_hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for a in 0..3 {
            for i in 0..N {
                if active & (1 << i) != 0 {
                    o_lo[a] = o_lo[a].min(o[a][i]);
                    o_hi[a] = o_hi[a].max(o[a][i]);
                    inv_lo[a] = inv_lo[a].min(inv[a][i]);
                    inv_hi[a] = inv_hi[a].max(inv[a][i]);
                }
            }
        }
        PacketBounds::from_ranges(active != 0, o_lo, o_hi, inv_lo, inv_hi)
    }

    /// The children of wide node `node` that some ray of the packet may
    /// enter before `far_max` (at least the largest limit of its rays): bit
    /// i for child i, a superset of the union of the per-ray slab masks.
    /// All four bits where the bounds are not usable; lanes outside
    /// [`Bvh4::valid_lanes`] are for the caller to mask.
    #[inline(always)]
    pub fn enters(&self, bvh: &Bvh4, node: usize, far_max: f32) -> u32 {
        if !self.usable {
            return 0xf;
        }
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: SSE and SSE2 are part of the x86-64 baseline.
            unsafe { self.enters_sse(bvh, node, far_max) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            self.enters_lanes(bvh, node, far_max)
        }
    }

    /// The lane-by-lane form of [`PacketBounds::enters`] (the reference for
    /// the SSE form).
    #[cfg_attr(target_arch = "x86_64", allow(dead_code))]
    #[allow(clippy::needless_range_loop)] // i indexes all six box arrays
    #[inline(always)]
    fn enters_lanes(&self, bvh: &Bvh4, node: usize, far_max: f32) -> u32 {
        let boxes = bvh.child_boxes(node);
        let mut mask = 0;
        for i in 0..4 {
            let (mut near, mut far) = (0.0f32, far_max);
            for a in 0..3 {
                let (entry, exit) = if self.negative[a] {
                    (boxes[3 + a][i], boxes[a][i])
                } else {
                    (boxes[a][i], boxes[3 + a][i])
                };
                // The smallest product of a difference d and an inverse in
                // [lo, hi] is d * lo where d >= 0 and d * hi where d < 0,
                // whatever the inverses' sign (rounding is monotonic): the
                // smaller of the two; the largest is the larger.
                let d_entry = entry - self.o_entry[a];
                let t_entry = (d_entry * self.inv_lo[a]).min(d_entry * self.inv_hi[a]);
                let d_exit = exit - self.o_exit[a];
                let t_exit = (d_exit * self.inv_lo[a]).max(d_exit * self.inv_hi[a]);
                near = near.max(t_entry);
                far = far.min(t_exit);
            }
            mask |= u32::from(near <= far) << i;
        }
        mask
    }

    /// [`PacketBounds::enters`] for the four children in SSE registers.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn enters_sse(&self, bvh: &Bvh4, node: usize, far_max: f32) -> u32 {
        use std::arch::x86_64::*;
        let boxes = bvh.child_boxes(node);
        // SAFETY: SSE/SSE2 only; every load is of an aligned [f32; 4].
        unsafe {
            let mut near = _mm_setzero_ps();
            let mut far = _mm_set1_ps(far_max);
            for a in 0..3 {
                let (entry, exit) = if self.negative[a] {
                    (boxes[3 + a], boxes[a])
                } else {
                    (boxes[a], boxes[3 + a])
                };
                let (lo, hi) = (_mm_set1_ps(self.inv_lo[a]), _mm_set1_ps(self.inv_hi[a]));
                let d_entry = _mm_sub_ps(_mm_load_ps(entry.as_ptr()), _mm_set1_ps(self.o_entry[a]));
                let t_entry = _mm_min_ps(_mm_mul_ps(d_entry, lo), _mm_mul_ps(d_entry, hi));
                let d_exit = _mm_sub_ps(_mm_load_ps(exit.as_ptr()), _mm_set1_ps(self.o_exit[a]));
                let t_exit = _mm_max_ps(_mm_mul_ps(d_exit, lo), _mm_mul_ps(d_exit, hi));
                // No NaN here (finite boxes, origins and clamped inverses),
                // so minps/maxps are f32::min/max.
                near = _mm_max_ps(near, t_entry);
                far = _mm_min_ps(far, t_exit);
            }
            _mm_movemask_ps(_mm_cmple_ps(near, far)) as u32
        }
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3A;

    use super::*;
    use crate::random::Rng;
    use crate::render::bvh::{FlatBvh, inverse};
    use crate::render::bvh4::test_soup::random_soup;

    /// The per-ray slab test every traversal makes (`packet`'s
    /// `slab8_lanes`): whether the ray enters the box before `t_max`.
    fn enters_exact(min: [f32; 3], max: [f32; 3], o: Vec3A, inv: Vec3A, t_max: f32) -> bool {
        let (mut n, mut f) = (0.0f32, t_max);
        for a in 0..3 {
            let t1 = (min[a] - o[a]) * inv[a];
            let t2 = (max[a] - o[a]) * inv[a];
            n = n.max(t1.min(t2));
            f = f.min(t1.max(t2));
        }
        n <= f
    }

    /// Every box some ray of a packet enters passes the packet's test, on
    /// every node of random trees, for the packets the tracer makes (one
    /// origin and spread directions, one direction and spread origins),
    /// general ones, ones aimed at box corners and faces (where the exact
    /// test's entry equals its exit), and with finite limits; and the test
    /// does reject most boxes (it is not passing everything). On x86-64
    /// the SSE form is also checked against the lane-by-lane one.
    #[test]
    fn bounds_pass_every_box_a_ray_enters() {
        let mut rng = Rng::new(5);
        let (mut entered, mut rejected, mut tested, mut usable) = (0usize, 0usize, 0usize, 0usize);
        for soup_seed in 0..4 {
            let soup = random_soup(&mut Rng::new(40 + soup_seed), 600);
            let flat = FlatBvh::build(&soup);
            let wide = Bvh4::from_binary(&flat);
            for k in 0..400 {
                // A box corner or face centre some rays aim at exactly.
                let node = rng.below(wide.node_count() as u64) as usize;
                let lane = rng.below(4) as usize;
                let (bmin, bmax) = wide.child_box(node, lane);
                let target = match k % 3 {
                    0 => Vec3A::from(bmin),
                    1 => Vec3A::from(bmax),
                    _ => Vec3A::new(bmin[0], 0.5 * (bmin[1] + bmax[1]), 0.5 * (bmin[2] + bmax[2])),
                };
                let base_o = Vec3A::new(
                    rng.uniform_f32(-0.5, 1.5),
                    rng.uniform_f32(-0.5, 1.5),
                    rng.uniform_f32(0.5, 2.0),
                );
                let spread = [0.0, 1e-6, 1e-3, 0.05][k % 4];
                let rays: Vec<(Vec3A, Vec3A)> = (0..16)
                    .map(|_| {
                        let jitter = Vec3A::new(
                            rng.uniform_f32(-spread, spread),
                            rng.uniform_f32(-spread, spread),
                            rng.uniform_f32(-spread, spread),
                        );
                        match k % 5 {
                            // One origin (a pinhole camera).
                            0 | 1 => (base_o, target + jitter - base_o),
                            // One direction (shadows, the height map).
                            2 => (base_o + jitter, target - base_o),
                            // Axis-aligned, spread origins (zero components).
                            3 => (base_o + jitter, Vec3A::new(0.0, 0.0, -1.0)),
                            // Both spread.
                            _ => (base_o + jitter, target - base_o + 3.0 * jitter),
                        }
                    })
                    .collect();
                let active: u32 = if k % 7 == 0 { 0b1010_0110_0011_1001 } else { 0xffff };
                let limit = |i: usize| {
                    if (k + i).is_multiple_of(3) {
                        rng_limit(k, i)
                    } else {
                        f32::INFINITY
                    }
                };
                let mut o = [[0f32; 16]; 3];
                let mut inv = [[1f32; 16]; 3];
                let mut far_max = f32::NEG_INFINITY;
                for (i, &(ro, rd)) in rays.iter().enumerate() {
                    if active & (1 << i) != 0 {
                        let ri = inverse(rd);
                        for a in 0..3 {
                            o[a][i] = ro[a];
                            inv[a][i] = ri[a];
                        }
                        far_max = far_max.max(limit(i));
                    }
                }
                let bounds = PacketBounds::of_lanes(&o, &inv, active);
                usable += usize::from(bounds.usable);
                for n in 0..wide.node_count() {
                    let got = bounds.enters(&wide, n, far_max);
                    #[cfg(target_arch = "x86_64")]
                    if bounds.usable {
                        assert_eq!(got, bounds.enters_lanes(&wide, n, far_max), "SSE form, node {n}");
                    }
                    for c in 0..4 {
                        if wide.valid_lanes(n) & (1 << c) == 0 {
                            continue;
                        }
                        let (min, max) = wide.child_box(n, c);
                        let any = rays.iter().enumerate().any(|(i, &(ro, rd))| {
                            active & (1 << i) != 0 && enters_exact(min, max, ro, inverse(rd), limit(i))
                        });
                        tested += 1;
                        if any {
                            entered += 1;
                            assert!(got & (1 << c) != 0, "soup {soup_seed} packet {k} node {n} child {c}");
                        } else if got & (1 << c) == 0 {
                            rejected += 1;
                        }
                    }
                }
            }
        }
        assert!(usable > 1200, "only {usable} of 1600 packets had usable bounds");
        assert!(entered > 10_000, "only {entered} boxes entered");
        assert!(rejected * 2 > tested, "only {rejected} of {tested} boxes rejected");
    }

    /// Directions that straddle an axis plane turn the test off, and so
    /// does a NaN among the ranges' ends.
    #[test]
    fn mixed_signs_and_nan_pass_every_box() {
        let soup = random_soup(&mut Rng::new(3), 200);
        let wide = Bvh4::from_binary(&FlatBvh::build(&soup));
        let o = [[0.5f32; 2], [0.5; 2], [5.0; 2]];
        let inv = [[1.0f32, -1.0], [1.0; 2], [-1.0; 2]];
        let mixed = PacketBounds::of_lanes(&o, &inv, 0b11);
        let nan = PacketBounds::from_ranges(true, [f32::NAN, 0.5, 5.0], [0.5; 3], [1.0; 3], [1.0, 1.0, -1.0]);
        let nan_inv = PacketBounds::from_ranges(true, [0.5; 3], [0.5; 3], [f32::NAN, 1.0, -1.0], [1.0; 3]);
        for n in 0..wide.node_count() {
            for b in [&mixed, &nan, &nan_inv] {
                assert_eq!(b.enters(&wide, n, f32::INFINITY), 0xf, "node {n}: {b:?}");
            }
        }
    }

    fn rng_limit(k: usize, i: usize) -> f32 {
        0.3 + ((k * 31 + i * 17) % 23) as f32 * 0.1
    }
}
