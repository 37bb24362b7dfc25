//! Mesh-building primitives: cuboids and lofts.
//!
//! A loft joins a sequence of closed rings of equal point count into a
//! surface (quads split into two triangles) and optionally caps the ends
//! with a fan. Every procedural asset is built from lofts: a key cap is a
//! stack of shrinking rounded rectangles, a fuselage a run of ellipses, a
//! wing a run of aerofoil sections. Caps get their own vertices so that
//! smooth normals on the sides never bleed across a sharp cap edge.

use glam::{Vec2, Vec3, vec2, vec3};

use super::Mesh;

/// Which ends of a loft get a cap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Caps {
    /// Cap the first ring.
    pub start: bool,
    /// Cap the last ring.
    pub end: bool,
}

impl Caps {
    /// Open at both ends.
    pub const NONE: Caps = Caps {
        start: false,
        end: false,
    };
    /// Capped at the end only.
    pub const END: Caps = Caps {
        start: false,
        end: true,
    };
    /// Capped at both ends.
    pub const BOTH: Caps = Caps { start: true, end: true };
}

/// An axis-aligned box with flat faces (24 vertices, 12 triangles).
pub fn cuboid(min: Vec3, max: Vec3, slot: u16) -> Mesh {
    let c = |x: bool, y: bool, z: bool| {
        vec3(
            if x { max.x } else { min.x },
            if y { max.y } else { min.y },
            if z { max.z } else { min.z },
        )
    };
    // Each face: four corners counter-clockwise seen from outside, and its normal.
    let faces = [
        (
            [
                c(true, false, false),
                c(true, true, false),
                c(true, true, true),
                c(true, false, true),
            ],
            Vec3::X,
        ),
        (
            [
                c(false, true, false),
                c(false, false, false),
                c(false, false, true),
                c(false, true, true),
            ],
            -Vec3::X,
        ),
        (
            [
                c(true, true, false),
                c(false, true, false),
                c(false, true, true),
                c(true, true, true),
            ],
            Vec3::Y,
        ),
        (
            [
                c(false, false, false),
                c(true, false, false),
                c(true, false, true),
                c(false, false, true),
            ],
            -Vec3::Y,
        ),
        (
            [
                c(false, false, true),
                c(true, false, true),
                c(true, true, true),
                c(false, true, true),
            ],
            Vec3::Z,
        ),
        (
            [
                c(false, true, false),
                c(true, true, false),
                c(true, false, false),
                c(false, false, false),
            ],
            -Vec3::Z,
        ),
    ];
    let mut mesh = Mesh::default();
    for (corners, normal) in faces {
        let base = mesh.positions.len() as u32;
        mesh.positions.extend_from_slice(&corners);
        mesh.normals.extend_from_slice(&[normal; 4]);
        mesh.triangles.push([base, base + 1, base + 2]);
        mesh.triangles.push([base, base + 2, base + 3]);
        mesh.slots.extend_from_slice(&[slot, slot]);
    }
    mesh
}

/// Joins closed rings (all of the same length) into a surface.
///
/// `smooth` shares vertices around and along the rings and averages normals
/// (rounded bodies); otherwise every quad has its own vertices (faceted).
pub fn loft(rings: &[Vec<Vec3>], caps: Caps, smooth: bool, slot: u16) -> Mesh {
    assert!(rings.len() >= 2, "a loft needs two rings");
    let n = rings[0].len();
    assert!(
        n >= 3 && rings.iter().all(|r| r.len() == n),
        "rings must share a point count >= 3"
    );
    let mut mesh = Mesh::default();
    if smooth {
        for ring in rings {
            mesh.positions.extend_from_slice(ring);
        }
        for k in 0..rings.len() - 1 {
            for i in 0..n {
                let j = (i + 1) % n;
                let a = (k * n + i) as u32;
                let b = (k * n + j) as u32;
                let c = ((k + 1) * n + j) as u32;
                let d = ((k + 1) * n + i) as u32;
                mesh.triangles.push([a, b, c]);
                mesh.triangles.push([a, c, d]);
            }
        }
        mesh.slots = vec![slot; mesh.triangles.len()];
        mesh.compute_smooth_normals();
    } else {
        for k in 0..rings.len() - 1 {
            for i in 0..n {
                let j = (i + 1) % n;
                let quad = [rings[k][i], rings[k][j], rings[k + 1][j], rings[k + 1][i]];
                push_flat_polygon(&mut mesh, &quad, slot);
            }
        }
    }
    if caps.start {
        let mut ring = rings[0].clone();
        ring.reverse();
        push_fan_cap(&mut mesh, &ring, slot);
    }
    if caps.end {
        push_fan_cap(&mut mesh, &rings[rings.len() - 1], slot);
    }
    mesh.drop_degenerate();
    mesh
}

/// A loft of 2-D outlines placed at heights: `(outline, z)` from bottom to top.
/// The top is capped; the bottom (which rests on something) is not, unless asked.
pub fn stack(levels: &[(Vec<Vec2>, f32)], cap_bottom: bool, smooth: bool, slot: u16) -> Mesh {
    let rings: Vec<Vec<Vec3>> = levels
        .iter()
        .map(|(outline, z)| outline.iter().map(|p| p.extend(*z)).collect())
        .collect();
    loft(
        &rings,
        Caps {
            start: cap_bottom,
            end: true,
        },
        smooth,
        slot,
    )
}

/// A flat fan cap with its own vertices; the ring must be star-shaped
/// around its centroid.
fn push_fan_cap(mesh: &mut Mesh, ring: &[Vec3], slot: u16) {
    let centroid = ring.iter().copied().sum::<Vec3>() / ring.len() as f32;
    let mut normal = Vec3::ZERO;
    for i in 0..ring.len() {
        normal += (ring[i] - centroid).cross(ring[(i + 1) % ring.len()] - centroid);
    }
    let normal = normal.try_normalize().unwrap_or(Vec3::Z);
    let base = mesh.positions.len() as u32;
    mesh.positions.push(centroid);
    mesh.positions.extend_from_slice(ring);
    mesh.normals.extend(std::iter::repeat_n(normal, ring.len() + 1));
    let n = ring.len() as u32;
    for i in 0..n {
        mesh.triangles.push([base, base + 1 + i, base + 1 + (i + 1) % n]);
        mesh.slots.push(slot);
    }
}

/// A planar convex polygon with its own vertices and face normal.
fn push_flat_polygon(mesh: &mut Mesh, poly: &[Vec3], slot: u16) {
    let mut normal = Vec3::ZERO;
    for i in 1..poly.len() - 1 {
        normal += (poly[i] - poly[0]).cross(poly[i + 1] - poly[0]);
    }
    let normal = normal.try_normalize().unwrap_or(Vec3::Z);
    let base = mesh.positions.len() as u32;
    mesh.positions.extend_from_slice(poly);
    mesh.normals.extend(std::iter::repeat_n(normal, poly.len()));
    for i in 1..poly.len() as u32 - 1 {
        mesh.triangles.push([base, base + i, base + i + 1]);
        mesh.slots.push(slot);
    }
}

/// A rounded rectangle of size `w` x `h` centred at the origin, counter-
/// clockwise, with `segments` points per quarter-circle corner (radius
/// clamped to fit). Always `4 * (segments + 1)` points, so rounded
/// rectangles of different sizes can be lofted together.
pub fn rounded_rect(w: f32, h: f32, radius: f32, segments: usize) -> Vec<Vec2> {
    let r = radius.clamp(0.0, 0.5 * w.min(h));
    let (hx, hy) = (0.5 * w - r, 0.5 * h - r);
    let centres = [vec2(hx, hy), vec2(-hx, hy), vec2(-hx, -hy), vec2(hx, -hy)];
    let mut out = Vec::with_capacity(4 * (segments + 1));
    for (q, c) in centres.iter().enumerate() {
        for s in 0..=segments {
            let a = (q as f32 + s as f32 / segments.max(1) as f32) * std::f32::consts::FRAC_PI_2;
            out.push(*c + r * vec2(a.cos(), a.sin()));
        }
    }
    out
}

/// An ellipse with semi-axes `rx`, `ry`, `n` points, counter-clockwise.
pub fn ellipse(rx: f32, ry: f32, n: usize) -> Vec<Vec2> {
    (0..n)
        .map(|i| {
            let a = i as f32 / n as f32 * std::f32::consts::TAU;
            vec2(rx * a.cos(), ry * a.sin())
        })
        .collect()
}

/// A symmetric aerofoil outline (NACA 4-digit thickness) in (chord, thickness)
/// coordinates, leading edge at x = 0, trailing edge at x = chord, `n` points
/// per surface. `thickness` is the maximum thickness as a fraction of chord.
pub fn aerofoil(chord: f32, thickness: f32, n: usize) -> Vec<Vec2> {
    let half = |x: f32| {
        5.0 * thickness * (0.2969 * x.sqrt() - 0.1260 * x - 0.3516 * x * x + 0.2843 * x.powi(3) - 0.1036 * x.powi(4))
    };
    let mut out = Vec::with_capacity(2 * n);
    // Cosine spacing: dense at the rounded leading edge.
    for i in 0..n {
        let x = 0.5 * (1.0 - (std::f32::consts::PI * i as f32 / (n - 1) as f32).cos());
        out.push(vec2(x * chord, half(x).max(2e-4) * chord));
    }
    for i in (1..n - 1).rev() {
        let x = 0.5 * (1.0 - (std::f32::consts::PI * i as f32 / (n - 1) as f32).cos());
        out.push(vec2(x * chord, -half(x).max(2e-4) * chord));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_normals_point_outwards() {
        let m = cuboid(Vec3::ZERO, vec3(1.0, 2.0, 3.0), 0);
        assert_eq!(m.triangle_count(), 12);
        let c = vec3(0.5, 1.0, 1.5);
        for t in &m.triangles {
            let [a, b, d] = t.map(|i| m.positions[i as usize]);
            let n = (b - a).cross(d - a);
            assert!(n.dot((a + b + d) / 3.0 - c) > 0.0, "inward face");
            assert!((m.normals[t[0] as usize] - n.normalize()).length() < 1e-6);
        }
    }

    #[test]
    fn stack_of_squares_is_a_closed_box_top() {
        let sq = rounded_rect(1.0, 1.0, 0.0, 1);
        let m = stack(&[(sq.clone(), 0.0), (sq, 1.0)], true, false, 3);
        assert!(m.check().is_ok());
        let b = m.bounds();
        assert!((b.size() - Vec3::ONE).length() < 1e-6);
        // Surface area of a unit cube.
        let area: f32 = m
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.positions[i as usize]);
                0.5 * (b - a).cross(c - a).length()
            })
            .sum();
        assert!((area - 6.0).abs() < 1e-5, "area {area}");
    }

    #[test]
    fn rounded_rect_fits_its_box() {
        let pts = rounded_rect(0.2, 0.1, 0.02, 4);
        assert_eq!(pts.len(), 20);
        for p in &pts {
            assert!(p.x.abs() <= 0.1 + 1e-6 && p.y.abs() <= 0.05 + 1e-6);
        }
        let foil = aerofoil(1.0, 0.12, 16);
        let max_t = foil.iter().map(|p| p.y).fold(0.0, f32::max);
        assert!((max_t - 0.06).abs() < 0.002, "half thickness {max_t}");
    }
}
