//! A 4-wide BVH collapsed from the binary [`FlatBvh`], traversed one ray at
//! a time with the four child boxes tested together (SSE on x86-64, where
//! SSE2 is the baseline, so no feature detection is needed; the same
//! arithmetic lane by lane elsewhere).
//!
//! The results are the same bits as the binary traversal's: the boxes are
//! the binary tree's own boxes (a wide node's children are binary nodes two
//! levels apart, so a ray tests a subset of the binary traversal's boxes and
//! visits a superset of its leaves), the triangle test is
//! [`TriangleEdges::intersect`], and the closest hit follows the canonical
//! rule (smallest t, then smallest triangle index), which makes the answer
//! independent of the order leaves are met in. Unit tests check both
//! queries against the binary traversal ray by ray, and whole renders are
//! compared by `tools/output_hashes.sh`.

use std::mem::MaybeUninit;

use glam::Vec3A;

use super::bvh::{FlatBvh, TriangleEdges};

/// Traversal stack entries: each visited node pushes at most four.
const STACK_SIZE: usize = 256;

/// Four child boxes, structure of arrays, and what each child is: 124
/// bytes, so a node is two cache lines (with `u32` counts `valid` spilled
/// into a third line, which every visit touched first).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct Node4 {
    min_x: [f32; 4],
    min_y: [f32; 4],
    min_z: [f32; 4],
    max_x: [f32; 4],
    max_y: [f32; 4],
    max_z: [f32; 4],
    /// Inner child: index of its node; leaf: first triangle (leaf order).
    child: [u32; 4],
    /// Leaf: triangle count (obvhs leaves hold at most
    /// `max_prims_per_leaf`, 8); inner child: 0.
    count: [u16; 4],
    /// Lanes in use: bit i for child i.
    valid: u32,
}

const _: () = assert!(std::mem::size_of::<Node4>() == 128);

impl Node4 {
    const EMPTY: Node4 = Node4 {
        min_x: [0.0; 4],
        min_y: [0.0; 4],
        min_z: [0.0; 4],
        max_x: [0.0; 4],
        max_y: [0.0; 4],
        max_z: [0.0; 4],
        child: [0; 4],
        count: [0; 4],
        valid: 0,
    };
}

/// A traversal stack entry: a node (count 0) or a leaf, and the distance at
/// which the ray enters its box.
#[derive(Clone, Copy)]
struct Entry {
    child: u32,
    count: u32,
    near: f32,
    /// Exit distance of the box, not clipped to the ray's t_max (leaves:
    /// a hit counts only inside [near, far], see `FlatBvh::closest`).
    far: f32,
}

/// A 4-wide BVH over the same triangles (in the same leaf order) as the
/// binary BVH it was collapsed from.
#[derive(Clone, Debug, Default)]
pub struct Bvh4 {
    nodes: Vec<Node4>,
    /// Depth of the deepest wide node.
    pub depth: usize,
}

/// The ray's origin and reciprocal direction, splatted for four lanes.
#[derive(Clone, Copy)]
struct RayLanes {
    o: [f32; 3],
    inv: [f32; 3],
}

/// Entry distances of the four child boxes (INFINITY where missed) as a
/// hit mask and the distances: the binary slab test lane by lane
/// (`near = max(min(t1, t2)..., 0)`, `far = min(max(t1, t2)..., t_max)`,
/// hit if `near <= far`).
#[inline(always)]
fn slab4(node: &Node4, ray: &RayLanes, t_max: f32) -> (u32, [f32; 4], [f32; 4]) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE and SSE2 are part of the x86-64 baseline; loads are
        // from aligned arrays of four floats.
        unsafe { slab4_sse(node, ray, t_max) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        slab4_lanes(node, ray, t_max)
    }
}

/// The lane-by-lane form of [`slab4`] (the reference for the SSE form).
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
#[inline(always)]
fn slab4_lanes(node: &Node4, ray: &RayLanes, t_max: f32) -> (u32, [f32; 4], [f32; 4]) {
    let mut mask = 0;
    let mut near = [f32::INFINITY; 4];
    let mut far = [f32::INFINITY; 4];
    for i in 0..4 {
        let axis = |lo: f32, hi: f32, a: usize| {
            let t1 = (lo - ray.o[a]) * ray.inv[a];
            let t2 = (hi - ray.o[a]) * ray.inv[a];
            (t1.min(t2), t1.max(t2))
        };
        let (nx, fx) = axis(node.min_x[i], node.max_x[i], 0);
        let (ny, fy) = axis(node.min_y[i], node.max_y[i], 1);
        let (nz, fz) = axis(node.min_z[i], node.max_z[i], 2);
        let n = nx.max(ny).max(nz).max(0.0);
        let f = fx.min(fy).min(fz);
        if n <= f.min(t_max) {
            mask |= 1 << i;
            near[i] = n;
            far[i] = f;
        }
    }
    (mask & node.valid, near, far)
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn slab4_sse(node: &Node4, ray: &RayLanes, t_max: f32) -> (u32, [f32; 4], [f32; 4]) {
    use std::arch::x86_64::*;
    // SAFETY: see `slab4`; every pointer is to a [f32; 4] inside a 64-byte
    // aligned node.
    unsafe {
        let axis = |lo: *const f32, hi: *const f32, a: usize| {
            let o = _mm_set1_ps(ray.o[a]);
            let inv = _mm_set1_ps(ray.inv[a]);
            let t1 = _mm_mul_ps(_mm_sub_ps(_mm_load_ps(lo), o), inv);
            let t2 = _mm_mul_ps(_mm_sub_ps(_mm_load_ps(hi), o), inv);
            (_mm_min_ps(t1, t2), _mm_max_ps(t1, t2))
        };
        let (nx, fx) = axis(node.min_x.as_ptr(), node.max_x.as_ptr(), 0);
        let (ny, fy) = axis(node.min_y.as_ptr(), node.max_y.as_ptr(), 1);
        let (nz, fz) = axis(node.min_z.as_ptr(), node.max_z.as_ptr(), 2);
        let near = _mm_max_ps(_mm_max_ps(_mm_max_ps(nx, ny), nz), _mm_setzero_ps());
        let far = _mm_min_ps(_mm_min_ps(fx, fy), fz);
        let hit = _mm_cmple_ps(near, _mm_min_ps(far, _mm_set1_ps(t_max)));
        let mask = _mm_movemask_ps(hit) as u32 & node.valid;
        let (mut near_out, mut far_out) = ([0f32; 4], [0f32; 4]);
        _mm_storeu_ps(near_out.as_mut_ptr(), near);
        _mm_storeu_ps(far_out.as_mut_ptr(), far);
        (mask, near_out, far_out)
    }
}

/// The ray with the binary traversal's reciprocal direction.
#[inline(always)]
fn ray_lanes(o: Vec3A, d: Vec3A) -> RayLanes {
    RayLanes {
        o: o.to_array(),
        inv: super::bvh::inverse(d).to_array(),
    }
}

impl Bvh4 {
    /// Collapses a binary BVH: each wide node takes the binary node's
    /// children and keeps opening its largest inner child (by box surface
    /// area) until it has four children or only leaves.
    pub fn from_binary(bvh: &FlatBvh) -> Bvh4 {
        let mut out = Bvh4::default();
        if bvh.nodes.is_empty() {
            return out;
        }
        out.nodes.push(Node4::EMPTY);
        // (wide node to fill, binary node it stands for, depth)
        let mut todo = vec![(0usize, 0usize, 1usize)];
        while let Some((slot, binary, depth)) = todo.pop() {
            out.depth = out.depth.max(depth);
            let mut children: Vec<usize> = if bvh.nodes[binary].count > 0 {
                vec![binary]
            } else {
                let i = bvh.nodes[binary].index as usize;
                vec![i, i + 1]
            };
            while children.len() < 4 {
                let open = children
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| bvh.nodes[**c].count == 0)
                    .max_by(|a, b| area(&bvh.nodes[*a.1]).total_cmp(&area(&bvh.nodes[*b.1])))
                    .map(|(k, _)| k);
                let Some(k) = open else { break };
                let i = bvh.nodes[children[k]].index as usize;
                children[k] = i;
                children.insert(k + 1, i + 1);
            }
            let mut node = Node4::EMPTY;
            for (lane, &c) in children.iter().enumerate() {
                let b = &bvh.nodes[c];
                node.min_x[lane] = b.min[0];
                node.min_y[lane] = b.min[1];
                node.min_z[lane] = b.min[2];
                node.max_x[lane] = b.max[0];
                node.max_y[lane] = b.max[1];
                node.max_z[lane] = b.max[2];
                node.valid |= 1 << lane;
                if b.count > 0 {
                    node.child[lane] = b.index;
                    node.count[lane] = u16::try_from(b.count).expect("BVH leaves hold at most 8 triangles");
                } else {
                    let wide = out.nodes.len();
                    out.nodes.push(Node4::EMPTY);
                    node.child[lane] = wide as u32;
                    todo.push((wide, c, depth + 1));
                }
            }
            out.nodes[slot] = node;
        }
        assert!(
            4 * out.depth < STACK_SIZE,
            "wide BVH depth {} exceeds the traversal stack",
            out.depth
        );
        out
    }

    /// Number of wide nodes.
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Asks the CPU to fetch wide node `node` (both its cache lines) into
    /// the cache ahead of its test; a hint only, no effect on any result.
    #[inline(always)]
    pub fn prefetch(&self, node: usize) {
        #[cfg(target_arch = "x86_64")]
        if let Some(n) = self.nodes.get(node) {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            let p = (n as *const Node4).cast::<i8>();
            // SAFETY: prefetching never faults; both addresses lie inside the node.
            unsafe {
                _mm_prefetch::<_MM_HINT_T0>(p);
                _mm_prefetch::<_MM_HINT_T0>(p.add(64));
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = node;
    }

    /// Box (min, max) of child `lane` of wide node `node`.
    #[inline(always)]
    pub fn child_box(&self, node: usize, lane: usize) -> ([f32; 3], [f32; 3]) {
        let n = &self.nodes[node];
        (
            [n.min_x[lane], n.min_y[lane], n.min_z[lane]],
            [n.max_x[lane], n.max_y[lane], n.max_z[lane]],
        )
    }

    /// The four child boxes of wide node `node`, structure of arrays:
    /// `[min_x, min_y, min_z, max_x, max_y, max_z]`, each 16-byte aligned
    /// (lanes outside [`Bvh4::valid_lanes`] hold zeros).
    #[inline(always)]
    pub fn child_boxes(&self, node: usize) -> [&[f32; 4]; 6] {
        let n = &self.nodes[node];
        [&n.min_x, &n.min_y, &n.min_z, &n.max_x, &n.max_y, &n.max_z]
    }

    /// Child `lane` of wide node `node`: (wide node index, 0) for an inner
    /// child, (first triangle, count) for a leaf.
    #[inline(always)]
    pub fn child(&self, node: usize, lane: usize) -> (u32, u32) {
        let n = &self.nodes[node];
        (n.child[lane], u32::from(n.count[lane]))
    }

    /// The children in use of wide node `node`: bit i for child i.
    #[inline(always)]
    pub fn valid_lanes(&self, node: usize) -> u32 {
        self.nodes[node].valid
    }

    /// Closest triangle hit in (0, t_max]: (t, triangle index in leaf
    /// order), ties to the smallest index — the same answer as
    /// [`FlatBvh::closest`].
    #[inline(always)]
    pub fn closest(&self, tris: &[TriangleEdges], o: Vec3A, d: Vec3A, t_max: f32) -> Option<(f32, u32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let ray = ray_lanes(o, d);
        let mut best_t = t_max;
        let mut best = u32::MAX;
        let mut stack = [const { MaybeUninit::<Entry>::uninit() }; STACK_SIZE];
        let mut sp = 0usize;
        let mut node = 0usize;
        loop {
            let n = &self.nodes[node];
            let (mut mask, near, far) = slab4(n, &ray, best_t);
            // Push the children hit, farthest first, so the nearest pops first.
            let mut order = [0usize; 4];
            let mut hits = 0;
            while mask != 0 {
                let lane = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let mut k = hits;
                while k > 0 && near[order[k - 1]] < near[lane] {
                    order[k] = order[k - 1];
                    k -= 1;
                }
                order[k] = lane;
                hits += 1;
            }
            for &lane in &order[..hits] {
                stack[sp].write(Entry {
                    child: n.child[lane],
                    count: u32::from(n.count[lane]),
                    near: near[lane],
                    far: far[lane],
                });
                sp += 1;
            }
            // Pop until a node to open; leaves are intersected on the way.
            loop {
                if sp == 0 {
                    return (best != u32::MAX).then_some((best_t, best));
                }
                sp -= 1;
                // SAFETY: entries below `sp` were written by the push above.
                let e = unsafe { stack[sp].assume_init() };
                if e.near > best_t {
                    continue;
                }
                if e.count == 0 {
                    node = e.child as usize;
                    break;
                }
                for i in e.child..e.child + e.count {
                    let t = tris[i as usize].intersect(o, d, best_t);
                    // A miss is INFINITY, which must not tie with an unbounded t_max.
                    if (t < best_t || (t == best_t && i < best && t != f32::INFINITY)) && e.near <= t && t <= e.far {
                        best_t = t;
                        best = i;
                    }
                }
            }
        }
    }

    /// True if any triangle is hit in (0, t_max) — the same answer as
    /// [`FlatBvh::any_hit`].
    #[inline(always)]
    pub fn any_hit(&self, tris: &[TriangleEdges], o: Vec3A, d: Vec3A, t_max: f32) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        let ray = ray_lanes(o, d);
        let mut stack = [const { MaybeUninit::<Entry>::uninit() }; STACK_SIZE];
        let mut sp = 0usize;
        let mut node = 0usize;
        loop {
            let n = &self.nodes[node];
            let (mut mask, _, _) = slab4(n, &ray, t_max);
            while mask != 0 {
                let lane = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if n.count[lane] > 0 {
                    let first = n.child[lane];
                    for i in first..first + u32::from(n.count[lane]) {
                        if tris[i as usize].intersect(o, d, t_max) < t_max {
                            return true;
                        }
                    }
                } else {
                    stack[sp].write(Entry {
                        child: n.child[lane],
                        count: 0,
                        near: 0.0,
                        far: 0.0,
                    });
                    sp += 1;
                }
            }
            if sp == 0 {
                return false;
            }
            sp -= 1;
            // SAFETY: entries below `sp` were written above.
            node = unsafe { stack[sp].assume_init() }.child as usize;
        }
    }
}

/// Half the surface area of a node's box (the collapse's opening order).
fn area(n: &super::bvh::FlatNode) -> f32 {
    let e = [n.max[0] - n.min[0], n.max[1] - n.min[1], n.max[2] - n.min[2]];
    e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
}

/// Random triangle soups for the traversal tests (here and in `packet`).
#[cfg(test)]
pub(crate) mod test_soup {
    use glam::Vec3A;

    use crate::random::Rng;

    /// `n` triangles in the unit square up to 0.3 m: mostly small, every
    /// 7th large, every 3rd a flat 1 mm sliver (hits with large rounding),
    /// plus a copy of every 5th (coincident triangles, so ties occur).
    pub(crate) fn random_soup(rng: &mut Rng, n: usize) -> Vec<[Vec3A; 3]> {
        let mut soup: Vec<[Vec3A; 3]> = (0..n)
            .map(|k| {
                let c = Vec3A::new(
                    rng.uniform_f32(0.0, 1.0),
                    rng.uniform_f32(0.0, 1.0),
                    rng.uniform_f32(0.0, 0.3),
                );
                let s = if k % 7 == 0 { 0.2 } else { 0.03 };
                let mut v = || c + Vec3A::new(rng.uniform_f32(-s, s), rng.uniform_f32(-s, s), rng.uniform_f32(-s, s));
                if k % 3 == 0 {
                    let (a, b) = (v(), v());
                    let b = Vec3A::new(b.x, b.y, a.z);
                    [a, b, b + Vec3A::new(1e-3, 0.0, 0.0)]
                } else {
                    [v(), v(), v()]
                }
            })
            .collect();
        let copies: Vec<_> = soup.iter().step_by(5).copied().collect();
        soup.extend(copies);
        soup
    }
}

#[cfg(test)]
mod tests {
    use super::test_soup::random_soup;
    use super::*;
    use crate::random::Rng;

    /// Both queries give the binary traversal's answers bit for bit, on
    /// random soups (with coincident copies, so ties occur) and rays from
    /// above, from the side and axis-aligned ones (zero direction components).
    #[test]
    fn wide_traversal_matches_the_binary_one() {
        let mut rng = Rng::new(11);
        for &n in &[1usize, 2, 3, 5, 40, 3000] {
            let soup = random_soup(&mut rng, n);
            let bvh = FlatBvh::build(&soup);
            let wide = Bvh4::from_binary(&bvh);
            let tris = bvh.edges_in_leaf_order(&soup);
            let leaf_of = bvh.leaf_of_triangles();
            let (mut hits, mut blocked) = (0, 0);
            for k in 0..4000 {
                let o = Vec3A::new(
                    rng.uniform_f32(-0.1, 1.1),
                    rng.uniform_f32(-0.1, 1.1),
                    rng.uniform_f32(0.4, 0.6),
                );
                let d = match k % 4 {
                    0 => Vec3A::new(0.0, 0.0, -1.0),
                    1 => Vec3A::new(rng.uniform_f32(-0.5, 0.5), rng.uniform_f32(-0.5, 0.5), -1.0),
                    2 => Vec3A::new(1.0, rng.uniform_f32(-0.1, 0.1), -0.3),
                    _ => Vec3A::new(rng.uniform_f32(-1.0, 1.0), rng.uniform_f32(-1.0, 1.0), 0.7),
                };
                let o = if k % 4 == 2 { Vec3A::new(-0.5, o.y, o.z) } else { o };
                for t_max in [f32::INFINITY, 0.45] {
                    let a = bvh.closest(&tris, o, d, t_max);
                    assert_eq!(wide.closest(&tris, o, d, t_max), a, "n {n} ray {k}");
                    assert_eq!(
                        bvh.closest_brute_force(&tris, &leaf_of, o, d, t_max),
                        a,
                        "n {n} ray {k}"
                    );
                    hits += usize::from(a.is_some());
                    let b = bvh.any_hit(&tris, o, d, t_max);
                    assert_eq!(wide.any_hit(&tris, o, d, t_max), b, "n {n} ray {k}");
                    blocked += usize::from(b);
                }
            }
            assert!(
                n < 40 || (hits > 100 && blocked > 100),
                "n {n}: {hits} hits, {blocked} blocked"
            );
        }
    }

    #[test]
    fn sse_slab_test_matches_the_lane_form() {
        let mut rng = Rng::new(3);
        let soup = random_soup(&mut rng, 500);
        let wide = Bvh4::from_binary(&FlatBvh::build(&soup));
        for node in &wide.nodes {
            for _ in 0..50 {
                let o = Vec3A::new(
                    rng.uniform_f32(-1.0, 2.0),
                    rng.uniform_f32(-1.0, 2.0),
                    rng.uniform_f32(-1.0, 2.0),
                );
                let d = Vec3A::new(rng.uniform_f32(-1.0, 1.0), 0.0, rng.uniform_f32(-1.0, 1.0));
                let ray = ray_lanes(o, d);
                let t_max = rng.uniform_f32(0.0, 3.0);
                let (ma, na, fa) = slab4(node, &ray, t_max);
                let (mb, nb, fb) = slab4_lanes(node, &ray, t_max);
                assert_eq!(ma, mb);
                for i in 0..4 {
                    if ma & (1 << i) != 0 {
                        assert_eq!(na[i].to_bits(), nb[i].to_bits());
                        assert_eq!(fa[i].to_bits(), fb[i].to_bits());
                    }
                }
            }
        }
    }
}
