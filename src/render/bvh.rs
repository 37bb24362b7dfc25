//! The flattened BVH both tracers traverse: obvhs builds a binary BVH
//! (PLOC + reinsertion + leaf collapsing) over padded triangle boxes, and
//! it is stored here as 32-byte nodes — the layout the WGSL shader reads
//! from a storage buffer — with triangles in leaf order as (v0, e1, e2).
//!
//! Traversal is ours: closest-hit and any-hit loops with near-child-first
//! ordering and a fixed-size stack, no allocation per ray.

use std::time::Duration;

use glam::{Vec3, Vec3A};
use obvhs::aabb::Aabb;
use obvhs::bvh2::builder::build_bvh2;
use obvhs::triangle::Triangle;
use obvhs::{Boundable, BvhBuildParams};

/// Padding of primitive boxes (metres). A ray lying exactly on a box's max
/// face with a zero direction component fails the slab test (obvhs 0.4 and
/// any IEEE slab test); padding makes every node box strictly contain its
/// geometry, so rays through geometry edges are never on a box face.
pub const BOX_PADDING_M: f32 = 1e-6;

/// Further padding of every node box after the build (metres; the tree and
/// its leaf order are those of the build over `BOX_PADDING_M` boxes).
/// Möller–Trumbore's t carries a rounding error, and on flat triangles the
/// computed hit point can lie a few micrometres outside the triangle's
/// padded box; the closest-hit rule counts a hit only inside its leaf's
/// box, so boxes get this margin, above that error (12 µm on a 0.2 m sliver of a keyboard, measured) and far below the
/// assets' millimetre features.
pub const TRAVERSAL_PADDING_M: f32 = 1e-4;

/// Traversal stack depth; the builder's trees for our scenes are far shallower.
const STACK_SIZE: usize = 64;

/// A BVH node: inner nodes (`count == 0`) have children `index` and
/// `index + 1`; leaves hold triangles `index .. index + count`.
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct FlatNode {
    /// Box minimum.
    pub min: [f32; 3],
    /// Leaf: triangle count; inner node: 0.
    pub count: u32,
    /// Box maximum.
    pub max: [f32; 3],
    /// Leaf: first triangle (leaf order); inner node: index of the second child (the first follows).
    pub index: u32,
}

/// A triangle prepared for Möller–Trumbore: v0, e1 = v1 - v0, e2 = v2 - v0,
/// packed in 36 bytes (not three 16-byte `Vec3A`s: 48), so a leaf's
/// triangles span fewer cache lines; the arithmetic is in `Vec3A` as before.
#[derive(Clone, Copy, Debug)]
pub struct TriangleEdges {
    /// The first vertex.
    pub v0: Vec3,
    /// v1 − v0.
    pub e1: Vec3,
    /// v2 − v0.
    pub e2: Vec3,
}

const _: () = assert!(std::mem::size_of::<TriangleEdges>() == 36);

impl TriangleEdges {
    /// The edges of triangle `p`.
    pub fn new(p: &[Vec3A; 3]) -> TriangleEdges {
        TriangleEdges {
            v0: p[0].into(),
            e1: (p[1] - p[0]).into(),
            e2: (p[2] - p[0]).into(),
        }
    }

    /// Hit distance in (0, t_max], edges inclusive, either side; or INFINITY.
    /// `t_max` is inclusive so that a hit at the same distance as the best
    /// so far reaches the closest-hit rule (smallest t, then smallest
    /// triangle index), which makes the result independent of traversal order.
    #[inline(always)]
    pub fn intersect(&self, o: Vec3A, d: Vec3A, t_max: f32) -> f32 {
        let (v0, e1, e2) = (Vec3A::from(self.v0), Vec3A::from(self.e1), Vec3A::from(self.e2));
        let p = d.cross(e2);
        let det = e1.dot(p);
        if det == 0.0 {
            return f32::INFINITY;
        }
        let inv_det = 1.0 / det;
        let s = o - v0;
        let u = s.dot(p) * inv_det;
        if !(0.0..=1.0).contains(&u) {
            return f32::INFINITY;
        }
        let q = s.cross(e1);
        let v = d.dot(q) * inv_det;
        if v < 0.0 || u + v > 1.0 {
            return f32::INFINITY;
        }
        let t = e2.dot(q) * inv_det;
        if t > 0.0 && t <= t_max { t } else { f32::INFINITY }
    }
}

struct Padded<'a>(&'a Triangle);

impl Boundable for Padded<'_> {
    fn aabb(&self) -> Aabb {
        let b = self.0.aabb();
        Aabb::new(b.min - Vec3A::splat(BOX_PADDING_M), b.max + Vec3A::splat(BOX_PADDING_M))
    }
}

/// A flattened BVH over a triangle list.
#[derive(Clone, Debug, Default)]
pub struct FlatBvh {
    /// The nodes, depth first (the root first).
    pub nodes: Vec<FlatNode>,
    /// `order[i]`: index in the input list of the i-th triangle in leaf order.
    pub order: Vec<u32>,
    /// Depth of the deepest leaf.
    pub depth: usize,
}

/// Precomputed reciprocal direction of a ray (1/eps for zero components, as
/// obvhs, so slab products stay finite).
#[inline(always)]
pub fn inverse(d: Vec3A) -> Vec3A {
    let f = |x: f32| {
        if x.abs() <= f32::EPSILON {
            x.signum() / f32::EPSILON
        } else {
            1.0 / x
        }
    };
    Vec3A::new(f(d.x), f(d.y), f(d.z))
}

/// The ray's parameter interval [near, far] inside a box (near clamped to
/// 0; empty when near > far): the same arithmetic as the traversal's slab test.
#[inline(always)]
pub fn box_interval(node: &FlatNode, o: Vec3A, inv: Vec3A) -> (f32, f32) {
    let t1 = (Vec3A::from(node.min) - o) * inv;
    let t2 = (Vec3A::from(node.max) - o) * inv;
    (t1.min(t2).max_element().max(0.0), t1.max(t2).min_element())
}

/// Slab test: entry distance if the ray meets the box before `t_max`.
#[inline(always)]
fn slab(node: &FlatNode, o: Vec3A, inv: Vec3A, t_max: f32) -> f32 {
    let t1 = (Vec3A::from(node.min) - o) * inv;
    let t2 = (Vec3A::from(node.max) - o) * inv;
    let near = t1.min(t2).max_element().max(0.0);
    let far = t1.max(t2).min_element().min(t_max);
    if near <= far { near } else { f32::INFINITY }
}

impl FlatBvh {
    /// Builds the BVH (obvhs, medium quality) over the triangles.
    pub fn build(triangles: &[[Vec3A; 3]]) -> FlatBvh {
        if triangles.is_empty() {
            return FlatBvh::default();
        }
        let tris: Vec<Triangle> = triangles
            .iter()
            .map(|p| Triangle {
                v0: p[0],
                v1: p[1],
                v2: p[2],
            })
            .collect();
        let padded: Vec<Padded> = tris.iter().map(Padded).collect();
        let bvh = build_bvh2(&padded, BvhBuildParams::medium_build(), &mut Duration::default());
        let nodes: Vec<FlatNode> = bvh
            .nodes
            .iter()
            .map(|n| FlatNode {
                min: (n.aabb.min - Vec3A::splat(TRAVERSAL_PADDING_M)).into(),
                count: n.prim_count,
                max: (n.aabb.max + Vec3A::splat(TRAVERSAL_PADDING_M)).into(),
                index: n.first_index,
            })
            .collect();
        let mut flat = FlatBvh {
            nodes,
            order: bvh.primitive_indices.clone(),
            depth: 0,
        };
        flat.depth = flat.measure_depth();
        assert!(
            flat.depth < STACK_SIZE,
            "BVH depth {} exceeds the traversal stack",
            flat.depth
        );
        flat
    }

    /// The edge form of `triangles` (the soup this tree was built from),
    /// in leaf order: what the traversals take.
    pub fn edges_in_leaf_order(&self, triangles: &[[Vec3A; 3]]) -> Vec<TriangleEdges> {
        self.order
            .iter()
            .map(|&i| TriangleEdges::new(&triangles[i as usize]))
            .collect()
    }

    /// For each triangle (leaf order), the index of its leaf node.
    pub fn leaf_of_triangles(&self) -> Vec<u32> {
        let mut leaf = vec![0; self.order.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            if n.count > 0 {
                leaf[n.index as usize..(n.index + n.count) as usize].fill(i as u32);
            }
        }
        leaf
    }

    /// The closest hit by testing every triangle, with the rule of
    /// [`FlatBvh::closest`] (`leaf_of` from [`FlatBvh::leaf_of_triangles`]).
    pub fn closest_brute_force(
        &self,
        tris: &[TriangleEdges],
        leaf_of: &[u32],
        o: Vec3A,
        d: Vec3A,
        t_max: f32,
    ) -> Option<(f32, u32)> {
        let inv = inverse(d);
        let (mut best_t, mut best) = (t_max, u32::MAX);
        for (i, tri) in tris.iter().enumerate() {
            let t = tri.intersect(o, d, best_t);
            let (near, far) = box_interval(&self.nodes[leaf_of[i] as usize], o, inv);
            if t != f32::INFINITY && near <= t && t <= far && (t < best_t || (t == best_t && (i as u32) < best)) {
                best_t = t;
                best = i as u32;
            }
        }
        (best != u32::MAX).then_some((best_t, best))
    }

    fn measure_depth(&self) -> usize {
        let mut max = 0;
        let mut stack = vec![(0usize, 1usize)];
        while let Some((i, d)) = stack.pop() {
            max = max.max(d);
            let n = &self.nodes[i];
            if n.count == 0 {
                stack.push((n.index as usize, d + 1));
                stack.push((n.index as usize + 1, d + 1));
            }
        }
        max
    }

    /// Closest triangle hit in (0, t_max]: (t, triangle index in leaf order).
    ///
    /// The canonical rule every traversal follows, which makes the answer
    /// independent of the order nodes are visited and boxes culled in: a
    /// triangle's hit counts only if its t lies in its leaf box's interval
    /// ([`box_interval`]; Möller–Trumbore's t can fall just outside a flat
    /// triangle's padded box, and whether such a hit was found used to
    /// depend on the culling), and among the hits that count the smallest
    /// t wins, ties to the smallest index. A box holding a counted hit is
    /// never culled: an ancestor's interval contains its leaf's, because
    /// rounding is monotone.
    #[inline]
    pub fn closest(&self, tris: &[TriangleEdges], o: Vec3A, d: Vec3A, t_max: f32) -> Option<(f32, u32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv = inverse(d);
        let mut best_t = t_max;
        let mut best = u32::MAX;
        let root = &self.nodes[0];
        if slab(root, o, inv, best_t) == f32::INFINITY {
            return None;
        }
        let mut stack = [0u32; STACK_SIZE];
        let mut sp = 0usize;
        let mut node = root;
        loop {
            if node.count > 0 {
                let mut interval = None;
                for i in node.index..node.index + node.count {
                    let t = tris[i as usize].intersect(o, d, best_t);
                    // A miss is INFINITY, which must not tie with an unbounded t_max.
                    if t < best_t || (t == best_t && i < best && t != f32::INFINITY) {
                        let (near, far) = *interval.get_or_insert_with(|| box_interval(node, o, inv));
                        if near <= t && t <= far {
                            best_t = t;
                            best = i;
                        }
                    }
                }
            } else {
                let (a, b) = (&self.nodes[node.index as usize], &self.nodes[node.index as usize + 1]);
                let ta = slab(a, o, inv, best_t);
                let tb = slab(b, o, inv, best_t);
                let (near, far, t_near, t_far) = if ta <= tb {
                    (node.index, node.index + 1, ta, tb)
                } else {
                    (node.index + 1, node.index, tb, ta)
                };
                if t_near != f32::INFINITY {
                    if t_far != f32::INFINITY {
                        stack[sp] = far;
                        sp += 1;
                    }
                    node = &self.nodes[near as usize];
                    continue;
                }
            }
            // Pop, skipping boxes now beyond the closest hit.
            loop {
                if sp == 0 {
                    return (best != u32::MAX).then_some((best_t, best));
                }
                sp -= 1;
                let candidate = &self.nodes[stack[sp] as usize];
                if slab(candidate, o, inv, best_t) != f32::INFINITY {
                    node = candidate;
                    break;
                }
            }
        }
    }

    /// True if any triangle is hit in (0, t_max).
    #[inline]
    pub fn any_hit(&self, tris: &[TriangleEdges], o: Vec3A, d: Vec3A, t_max: f32) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        let inv = inverse(d);
        if slab(&self.nodes[0], o, inv, t_max) == f32::INFINITY {
            return false;
        }
        let mut stack = [0u32; STACK_SIZE];
        let mut sp = 0usize;
        let mut node = &self.nodes[0];
        loop {
            if node.count > 0 {
                for i in node.index..node.index + node.count {
                    if tris[i as usize].intersect(o, d, t_max) < t_max {
                        return true;
                    }
                }
            } else {
                let (ia, ib) = (node.index, node.index + 1);
                let ha = slab(&self.nodes[ia as usize], o, inv, t_max) != f32::INFINITY;
                let hb = slab(&self.nodes[ib as usize], o, inv, t_max) != f32::INFINITY;
                match (ha, hb) {
                    (true, true) => {
                        stack[sp] = ib;
                        sp += 1;
                        node = &self.nodes[ia as usize];
                        continue;
                    }
                    (true, false) => {
                        node = &self.nodes[ia as usize];
                        continue;
                    }
                    (false, true) => {
                        node = &self.nodes[ib as usize];
                        continue;
                    }
                    (false, false) => {}
                }
            }
            if sp == 0 {
                return false;
            }
            sp -= 1;
            node = &self.nodes[stack[sp] as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    /// A 0.2 m sliver of a keyboard (from a dataset scene) and a camera ray
    /// whose Möller–Trumbore hit point lies 12 µm above the triangle's
    /// plane: outside the build's padded box, so without the traversal
    /// padding the closest-hit rule would reject it (a hole in the object)
    /// or, without the rule, the traversal order would decide whether it
    /// was found.
    #[test]
    fn traversal_padding_covers_the_rounding_of_sliver_hits() {
        let tri = [
            Vec3A::new(0.186_202_45, -0.144_271_8, 0.011_417_720_5),
            Vec3A::new(0.322_854_04, -0.321_003_02, 0.011_417_723),
            Vec3A::new(0.323_077_92, -0.320_046_9, 0.011_417_723),
        ];
        let o = Vec3A::new(0.632_569_85, -0.465_820_64, 0.391_577_06);
        let d = Vec3A::new(-0.682_578_8, 0.337_163_27, -0.812_830_45);
        let t = TriangleEdges::new(&tri).intersect(o, d, f32::INFINITY);
        assert!(t.is_finite());
        let above = (o + d * t).z - 0.011_417_723;
        assert!(above > BOX_PADDING_M && above < TRAVERSAL_PADDING_M / 4.0, "{above}");
        let bvh = FlatBvh::build(&[tri]);
        let tris = [TriangleEdges::new(&tri)];
        assert_eq!(bvh.closest(&tris, o, d, f32::INFINITY), Some((t, 0)));
    }

    /// Coincident triangles (one square copied many times, among other
    /// geometry at random heights) hit at the same t: the closest hit is the
    /// smallest index, whatever order the traversal meets them in, exactly
    /// as brute force with the same rule finds.
    #[test]
    fn ties_in_t_go_to_the_smallest_triangle_index() {
        let mut rng = Rng::new(5);
        let mut input = Vec::new();
        for k in 0..120 {
            let (x, y) = (rng.uniform_f32(0.0, 4.0), rng.uniform_f32(0.0, 4.0));
            let z = if k % 12 == 0 { 0.5 } else { rng.uniform_f32(0.0, 0.45) };
            let (x, y) = if k % 12 == 0 { (1.0, 1.0) } else { (x, y) };
            let tall = rng.uniform_f32(0.0, 1.0);
            input.push([
                Vec3A::new(x, y, z),
                Vec3A::new(x + 1.0, y, z),
                Vec3A::new(x + 1.0, y + 1.0, z + tall * (k % 12 != 0) as u8 as f32),
            ]);
            input.push([
                Vec3A::new(x, y, z),
                Vec3A::new(x + 1.0, y + 1.0, z),
                Vec3A::new(x, y + 1.0, z),
            ]);
        }
        let bvh = FlatBvh::build(&input);
        let tris = bvh.edges_in_leaf_order(&input);
        let mut tied_rays = 0;
        for _ in 0..2000 {
            let (px, py) = (rng.uniform_f32(1.0, 2.0), rng.uniform_f32(1.0, 2.0));
            let o = Vec3A::new(px, py, 2.0);
            let d = Vec3A::new(rng.uniform_f32(-0.01, 0.01), rng.uniform_f32(-0.01, 0.01), -1.0);
            let Some((t, i)) = bvh.closest(&tris, o, d, f32::INFINITY) else {
                continue;
            };
            let brute = bvh.closest_brute_force(&tris, &bvh.leaf_of_triangles(), o, d, f32::INFINITY);
            assert_eq!(Some((t, i)), brute, "ray from ({px}, {py})");
            tied_rays += usize::from(
                tris.iter()
                    .filter(|tri| tri.intersect(o, d, f32::INFINITY) == t)
                    .count()
                    > 1,
            );
        }
        assert!(tied_rays > 100, "{tied_rays} rays met a tie");
    }
}
