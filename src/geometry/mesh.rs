use glam::{Affine3A, Vec3};

/// Axis-aligned bounding box in 3-D (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb3 {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Aabb3 {
    /// The empty box (grows to the first point).
    pub const EMPTY: Aabb3 = Aabb3 {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };

    /// Extends the box to contain `p`.
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// The smallest box containing both.
    pub fn union(&self, other: &Aabb3) -> Aabb3 {
        Aabb3 {
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }

    /// Whether the box contains nothing.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x
    }

    /// Extent along each axis.
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }

    /// The centre.
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }
}

/// An indexed triangle mesh: positions, unit per-vertex normals (used for
/// smooth shading), and a material slot per triangle.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions (metres).
    pub positions: Vec<Vec3>,
    /// Unit vertex normals.
    pub normals: Vec<Vec3>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Material slot per triangle.
    pub slots: Vec<u16>,
}

impl Mesh {
    /// Triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Appends `other`, keeping its material slots.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.triangles
            .extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        self.slots.extend_from_slice(&other.slots);
    }

    /// Appends `other` with every triangle assigned to `slot`.
    pub fn append_with_slot(&mut self, other: &Mesh, slot: u16) {
        let start = self.slots.len();
        self.append(other);
        self.slots[start..].fill(slot);
    }

    /// Applies an affine transform to positions and normals.
    pub fn transform(&mut self, m: &Affine3A) {
        let normal_matrix = m.matrix3.inverse().transpose();
        for p in &mut self.positions {
            *p = m.transform_point3(*p);
        }
        for n in &mut self.normals {
            *n = Vec3::from(normal_matrix * glam::Vec3A::from(*n)).normalize_or_zero();
        }
    }

    /// The box around every vertex.
    pub fn bounds(&self) -> Aabb3 {
        let mut b = Aabb3::EMPTY;
        for &p in &self.positions {
            b.grow(p);
        }
        b
    }

    /// Checks that the mesh is usable: finite coordinates, indices in range,
    /// at least one non-degenerate triangle. Returns a description of the
    /// first problem found.
    pub fn check(&self) -> Result<(), String> {
        if self.triangles.is_empty() {
            return Err("mesh has no triangles".into());
        }
        if self.normals.len() != self.positions.len() || self.slots.len() != self.triangles.len() {
            return Err("mesh attribute arrays have inconsistent lengths".into());
        }
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(format!(
                "vertex {i} has a non-finite coordinate ({:?})",
                self.positions[i]
            ));
        }
        let n = self.positions.len() as u32;
        if let Some(t) = self.triangles.iter().position(|t| t.iter().any(|&i| i >= n)) {
            return Err(format!(
                "triangle {t} refers to a vertex index out of range ({} vertices)",
                n
            ));
        }
        let any_area = self.triangles.iter().any(|t| {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            (b - a).cross(c - a).length_squared() > 0.0
        });
        if !any_area {
            return Err("every triangle of the mesh is degenerate (zero area)".into());
        }
        Ok(())
    }

    /// Replaces normals by area-weighted averages of adjacent face normals.
    /// Vertices that are not shared keep their face's normal (flat shading).
    pub fn compute_smooth_normals(&mut self) {
        let mut acc = vec![Vec3::ZERO; self.positions.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            let n = (b - a).cross(c - a); // length = 2 * area
            for &i in t {
                acc[i as usize] += n;
            }
        }
        self.normals = acc.into_iter().map(|n| n.try_normalize().unwrap_or(Vec3::Z)).collect();
    }

    /// Removes triangles of zero area (they can never be hit and only cost time).
    pub fn drop_degenerate(&mut self) {
        let mut keep_t = Vec::with_capacity(self.triangles.len());
        let mut keep_s = Vec::with_capacity(self.slots.len());
        for (t, s) in self.triangles.iter().zip(&self.slots) {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            if (b - a).cross(c - a).length_squared() > 1e-20 {
                keep_t.push(*t);
                keep_s.push(*s);
            }
        }
        self.triangles = keep_t;
        self.slots = keep_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn append_offsets_indices_and_check_finds_nan() {
        let mut a = crate::geometry::shapes::cuboid(Vec3::ZERO, Vec3::ONE, 0);
        let b = crate::geometry::shapes::cuboid(Vec3::splat(2.0), Vec3::splat(3.0), 1);
        a.append(&b);
        assert_eq!(a.triangle_count(), 24);
        assert!(a.check().is_ok());
        assert_eq!(a.bounds().max, Vec3::splat(3.0));
        assert_eq!(a.slots[12], 1);
        a.positions[5].y = f32::NAN;
        let err = a.check().unwrap_err();
        assert!(err.contains("vertex 5"), "{err}");
    }
}
