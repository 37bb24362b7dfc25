//! Sensor noise models, seeded and reproducible: per-pixel Gaussian depth
//! noise (what the system sees) and normally distributed pose disturbances
//! (applied only to the poses used for reconstruction), as in the seed.

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::geometry::Pose;
use crate::random::Rng;

/// Noise levels (all zero: perfect sensing).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Standard deviation of additive per-pixel depth noise (metres).
    pub depth_sigma_m: f64,
    /// Standard deviation of each translation component of the pose (metres).
    pub pose_sigma_t_m: f64,
    /// Standard deviation of each rotation-vector component (degrees).
    pub pose_sigma_r_deg: f64,
    /// Seed of the noise streams.
    pub seed: u64,
}

impl NoiseConfig {
    /// Whether the configuration adds no noise at all.
    pub fn is_zero(&self) -> bool {
        self.depth_sigma_m == 0.0 && self.pose_sigma_t_m == 0.0 && self.pose_sigma_r_deg == 0.0
    }

    /// Adds depth noise to frame `frame` in place (invalid pixels stay invalid).
    pub fn perturb_depth(&self, frame: u32, depth: &mut [f32]) {
        if self.depth_sigma_m <= 0.0 {
            return;
        }
        let mut rng = Rng::derived(self.seed, "depth-noise", u64::from(frame));
        for d in depth.iter_mut() {
            // Draw for every pixel so the noise of a pixel does not depend on others' validity.
            let n = rng.normal() * self.depth_sigma_m;
            if d.is_finite() && *d > 0.0 {
                *d = (f64::from(*d) + n).max(1e-4) as f32;
            }
        }
    }

    /// The reconstruction's (disturbed) pose of frame `frame`.
    pub fn perturb_pose(&self, frame: u32, pose: &Pose) -> Pose {
        if self.pose_sigma_t_m <= 0.0 && self.pose_sigma_r_deg <= 0.0 {
            return *pose;
        }
        let mut rng = Rng::derived(self.seed, "pose-noise", u64::from(frame));
        let t = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * self.pose_sigma_t_m;
        let r = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * self.pose_sigma_r_deg.to_radians();
        let delta = if r.length() > 0.0 {
            DMat3::from_axis_angle(r.normalize(), r.length())
        } else {
            DMat3::IDENTITY
        };
        Pose {
            rotation: delta * pose.rotation,
            translation: pose.translation + t,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::dvec3;

    #[test]
    fn noise_is_seeded_and_has_the_right_spread() {
        let n = NoiseConfig {
            depth_sigma_m: 0.01,
            pose_sigma_t_m: 0.002,
            pose_sigma_r_deg: 0.5,
            seed: 3,
        };
        let mut a = vec![1.0f32; 20_000];
        a[7] = f32::NAN;
        let mut b = a.clone();
        n.perturb_depth(4, &mut a);
        n.perturb_depth(4, &mut b);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(a[7].is_nan());
        let valid: Vec<f64> = a
            .iter()
            .filter(|v| v.is_finite())
            .map(|&v| f64::from(v) - 1.0)
            .collect();
        let sd = (valid.iter().map(|v| v * v).sum::<f64>() / valid.len() as f64).sqrt();
        assert!((sd - 0.01).abs() < 0.0005, "sd {sd}");
        let p = Pose::from_forward_right(dvec3(0.0, 0.0, 0.3), dvec3(0.0, 0.0, -1.0), dvec3(1.0, 0.0, 0.0));
        let q = n.perturb_pose(2, &p);
        assert!(q.check().is_ok());
        assert_eq!(q, n.perturb_pose(2, &p));
        assert!((q.translation - p.translation).length() < 0.02);
        assert_eq!(NoiseConfig::default().perturb_pose(2, &p), p);
    }
}
