use glam::{DMat3, DMat4, DQuat, DVec3, dvec3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels (OpenCV: integer pixel coordinates at pixel
/// centres, so the default principal point is ((w-1)/2, (h-1)/2)).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Focal length along x (pixels).
    pub fx: f64,
    /// Focal length along y (pixels).
    pub fy: f64,
    /// Principal point x (pixels; integer coordinates at pixel centres).
    pub cx: f64,
    /// Principal point y (pixels).
    pub cy: f64,
}

impl Intrinsics {
    /// Intrinsics for a field of view: fx = (w/2) / tan(hfov/2), as SceneNet RGB-D.
    pub fn from_fov(width: u32, height: u32, hfov_deg: f64, vfov_deg: f64) -> Intrinsics {
        Intrinsics {
            width,
            height,
            fx: 0.5 * f64::from(width) / (0.5 * hfov_deg.to_radians()).tan(),
            fy: 0.5 * f64::from(height) / (0.5 * vfov_deg.to_radians()).tan(),
            cx: 0.5 * (f64::from(width) - 1.0),
            cy: 0.5 * (f64::from(height) - 1.0),
        }
    }

    /// Direction in the camera frame of the ray through pixel (u, v), scaled
    /// so that its z component is 1 (ray parameter t = z-depth).
    pub fn ray_direction(&self, u: f64, v: f64) -> DVec3 {
        dvec3((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Pixel coordinates of a camera-frame point (None behind the camera).
    pub fn project(&self, p_camera: DVec3) -> Option<(f64, f64)> {
        (p_camera.z > 0.0).then(|| {
            (
                self.fx * p_camera.x / p_camera.z + self.cx,
                self.fy * p_camera.y / p_camera.z + self.cy,
            )
        })
    }

    /// Pixels in the image.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// A problem with a pose read from a file.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PoseError {
    /// A value is NaN or infinite.
    #[error("pose has non-finite entries")]
    NotFinite,
    /// The last row of the 4x4 matrix is not (0, 0, 0, 1).
    #[error("pose's last row is {0:?}, expected [0, 0, 0, 1]")]
    BadLastRow([f64; 4]),
    /// The rotation is not orthonormal (its largest deviation).
    #[error("pose rotation is not orthonormal (max |R^T R - I| = {0:.2e})")]
    NotOrthonormal(f64),
    /// The rotation is a reflection (its determinant).
    #[error("pose rotation is a reflection (det = {0:.3})")]
    Reflection(f64),
}

/// A rigid transform `T_world_camera` (camera-to-world): a point p_c in the
/// camera frame is at `rotation * p_c + translation` in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation, camera to world.
    pub rotation: DMat3,
    /// Camera centre in the world (metres).
    pub translation: DVec3,
}

impl Pose {
    /// Tolerance on |R^T R - I| for poses read from files.
    pub const ORTHONORMAL_TOL: f64 = 1e-5;

    /// A camera at `eye` whose optical axis is `forward` and whose image x
    /// axis is `right` (re-orthogonalised); OpenCV frame: y = z x x.
    pub fn from_forward_right(eye: DVec3, forward: DVec3, right: DVec3) -> Pose {
        let z = forward.normalize();
        let x = (right - z * right.dot(z)).normalize();
        let y = z.cross(x);
        Pose {
            rotation: DMat3::from_cols(x, y, z),
            translation: eye,
        }
    }

    /// The 4x4 matrix T_world_camera.
    pub fn matrix(&self) -> DMat4 {
        DMat4::from_cols(
            self.rotation.x_axis.extend(0.0),
            self.rotation.y_axis.extend(0.0),
            self.rotation.z_axis.extend(0.0),
            self.translation.extend(1.0),
        )
    }

    /// Row-major 4x4, as written to JSON.
    pub fn to_rows(&self) -> [[f64; 4]; 4] {
        let m = self.matrix().transpose().to_cols_array_2d();
        [m[0], m[1], m[2], m[3]]
    }

    /// Reads a row-major 4x4 and checks that it is a rigid transform.
    pub fn from_rows(rows: &[[f64; 4]; 4]) -> Result<Pose, PoseError> {
        if rows.iter().flatten().any(|v| !v.is_finite()) {
            return Err(PoseError::NotFinite);
        }
        if rows[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(PoseError::BadLastRow(rows[3]));
        }
        let rotation = DMat3::from_cols(
            dvec3(rows[0][0], rows[1][0], rows[2][0]),
            dvec3(rows[0][1], rows[1][1], rows[2][1]),
            dvec3(rows[0][2], rows[1][2], rows[2][2]),
        );
        let pose = Pose {
            rotation,
            translation: dvec3(rows[0][3], rows[1][3], rows[2][3]),
        };
        pose.check()?;
        Ok(pose)
    }

    /// Checks orthonormality and handedness of the rotation.
    pub fn check(&self) -> Result<(), PoseError> {
        let e = self.rotation.transpose() * self.rotation - DMat3::IDENTITY;
        let err = e.to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if !err.is_finite() {
            return Err(PoseError::NotFinite);
        }
        if err > Self::ORTHONORMAL_TOL {
            return Err(PoseError::NotOrthonormal(err));
        }
        let det = self.rotation.determinant();
        if det < 0.0 {
            return Err(PoseError::Reflection(det));
        }
        Ok(())
    }

    /// The rotation as a unit quaternion.
    pub fn quaternion(&self) -> DQuat {
        DQuat::from_mat3(&self.rotation).normalize()
    }

    /// A pose from a rotation quaternion and a translation.
    pub fn from_quaternion(q: DQuat, translation: DVec3) -> Pose {
        Pose {
            rotation: DMat3::from_quat(q.normalize()),
            translation,
        }
    }

    /// A camera-frame point in the world.
    pub fn camera_to_world(&self, p_camera: DVec3) -> DVec3 {
        self.rotation * p_camera + self.translation
    }

    /// A world point in the camera frame.
    pub fn world_to_camera(&self, p_world: DVec3) -> DVec3 {
        self.rotation.transpose() * (p_world - self.translation)
    }

    /// Largest absolute difference between the two 4x4 matrices.
    pub fn max_abs_diff(&self, other: &Pose) -> f64 {
        (self.matrix() - other.matrix())
            .to_cols_array()
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()))
    }

    /// The optical axis in world coordinates.
    pub fn forward(&self) -> DVec3 {
        self.rotation.z_axis
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_intrinsics_match_conventions() {
        let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
        assert!((k.fx - 277.128).abs() < 1e-3, "{}", k.fx);
        assert!((k.fy - 289.706).abs() < 1e-3, "{}", k.fy);
        assert_eq!((k.cx, k.cy), (159.5, 119.5));
        let (u, v) = k.project(k.ray_direction(12.0, 200.0) * 0.7).unwrap();
        assert!((u - 12.0).abs() < 1e-9 && (v - 200.0).abs() < 1e-9);
    }

    #[test]
    fn pose_rows_round_trip_and_reject_bad_rotations() {
        let p = Pose::from_forward_right(dvec3(0.1, -0.2, 0.3), dvec3(0.2, 0.1, -1.0), dvec3(1.0, 0.0, 0.0));
        assert!(p.check().is_ok());
        let q = Pose::from_rows(&p.to_rows()).unwrap();
        assert!(q.max_abs_diff(&p) < 1e-12);
        let world = dvec3(0.3, 0.4, 0.0);
        assert!((p.camera_to_world(p.world_to_camera(world)) - world).length() < 1e-12);
        let qq = Pose::from_quaternion(p.quaternion(), p.translation);
        assert!(qq.max_abs_diff(&p) < 1e-12);

        let mut rows = p.to_rows();
        rows[0][0] *= 1.01;
        assert!(matches!(Pose::from_rows(&rows), Err(PoseError::NotOrthonormal(_))));
        let mut rows = p.to_rows();
        for r in rows.iter_mut().take(3) {
            r[0] = -r[0];
        }
        assert!(matches!(Pose::from_rows(&rows), Err(PoseError::Reflection(_))));
        let mut rows = p.to_rows();
        rows[3][0] = 1.0;
        assert!(matches!(Pose::from_rows(&rows), Err(PoseError::BadLastRow(_))));
    }
}
