use glam::{DVec2, dvec2};

/// An oriented rectangle on the table: an object's footprint, used to keep
/// placements inside the map and apart from each other.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Centre of the rectangle (metres).
    pub center: DVec2,
    /// Half extents along the rectangle's own axes (metres).
    pub half: DVec2,
    /// Rotation about z of the rectangle's first axis from world x (radians).
    pub yaw_rad: f64,
}

impl Footprint {
    /// The rectangle's unit axes in world coordinates.
    fn axes(&self) -> [DVec2; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        [dvec2(c, s), dvec2(-s, c)]
    }

    /// The four corners, counter-clockwise.
    pub fn corners(&self) -> [DVec2; 4] {
        let [u, v] = self.axes();
        let (a, b) = (u * self.half.x, v * self.half.y);
        [
            self.center + a + b,
            self.center - a + b,
            self.center - a - b,
            self.center + a - b,
        ]
    }

    /// True if the two rectangles, each grown by `margin`, overlap
    /// (separating-axis test on the four candidate axes).
    pub fn overlaps(&self, other: &Footprint, margin: f64) -> bool {
        let grow = |f: &Footprint| Footprint {
            half: f.half + DVec2::splat(margin * 0.5),
            ..*f
        };
        let (a, b) = (grow(self), grow(other));
        let (ca, cb) = (a.corners(), b.corners());
        for axis in a.axes().into_iter().chain(b.axes()) {
            let project = |cs: &[DVec2; 4]| {
                cs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    let d = p.dot(axis);
                    (lo.min(d), hi.max(d))
                })
            };
            let (a_lo, a_hi) = project(&ca);
            let (b_lo, b_hi) = project(&cb);
            if a_hi < b_lo || b_hi < a_lo {
                return false;
            }
        }
        true
    }

    /// True if every corner lies inside the axis-aligned rectangle.
    pub fn inside(&self, min: DVec2, max: DVec2) -> bool {
        self.corners()
            .iter()
            .all(|p| p.x >= min.x && p.y >= min.y && p.x <= max.x && p.y <= max.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separating_axis_cases() {
        let a = Footprint {
            center: dvec2(0.0, 0.0),
            half: dvec2(1.0, 0.1),
            yaw_rad: 0.0,
        };
        let far = Footprint {
            center: dvec2(0.0, 0.5),
            ..a
        };
        assert!(!a.overlaps(&far, 0.0));
        assert!(a.overlaps(&far, 0.35)); // margins close the 0.3 gap
        // A rotated rectangle whose AABB overlaps but whose body does not.
        let diag = Footprint {
            center: dvec2(1.2, 0.45),
            half: dvec2(0.3, 0.02),
            yaw_rad: std::f64::consts::FRAC_PI_4,
        };
        assert!(!a.overlaps(&diag, 0.0));
        let crossing = Footprint {
            center: dvec2(0.5, 0.0),
            half: dvec2(0.5, 0.02),
            yaw_rad: 1.2,
        };
        assert!(a.overlaps(&crossing, 0.0));
        assert!(a.inside(dvec2(-1.0, -1.0), dvec2(1.0, 1.0)));
        assert!(!diag.inside(dvec2(-1.0, -1.0), dvec2(1.3, 1.0)));
    }
}
