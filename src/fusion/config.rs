//! `[fusion]`: the height-map fusion's measurement model, gating, wall
//! rule, valid depth range and the label likelihood's distance decay.

use serde::{Deserialize, Serialize};

use crate::settings::{Checker, ConfigError, is_default};

/// Parameters of the fusion (`[fusion]` in configs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Depth measurement standard deviation
    /// sigma(z) = base + per_m * z + per_m2 * z^2 (metres).
    pub sigma_base_m: f64,
    /// The linear term of sigma(z) (metres per metre; 0 by default, and
    /// negative in the Kinect v1's curve, whose minimum is at 0.4 m).
    #[serde(skip_serializing_if = "is_default")]
    pub sigma_per_m: f64,
    /// The depth-squared term of sigma(z) (metres per metre squared).
    pub sigma_per_m2: f64,
    /// Weight depth by the depth sensor preset's published sigma(z)
    /// instead of the three terms above (`[fusion] sensor_aware`; needs a
    /// `[render] depth_sensor` preset). Whoever runs the fusion on a
    /// sensor resolves it (`render::sensor_preset::sensor_aware_fusion`):
    /// the fusion itself knows no sensors.
    #[serde(skip_serializing_if = "is_default")]
    pub sensor_aware: bool,
    /// A measurement within max(gate_min_m, gate_sigmas * sigma) of a
    /// vertex's estimate refines it; others are an alternative hypothesis.
    pub gate_sigmas: f64,
    /// The gate's smallest half width (metres).
    pub gate_min_m: f64,
    /// The higher of two hypotheses wins with this share of the other's support.
    pub higher_share: f64,
    /// Surfaces steeper than this from horizontal are side walls (degrees).
    pub max_slope_deg: f64,
    /// Standard deviation of the sensor's depth noise (metres): 0 for
    /// rendered depth. Wall detection is skipped where it makes pixel-scale
    /// normals unreliable; `viewmap fuse --depth-noise` sets it.
    pub depth_noise_m: f64,
    /// Valid depth range (metres).
    pub min_depth_m: f64,
    /// Farthest valid depth (metres); the line above gives the nearest.
    pub max_depth_m: f64,
    /// Distance decay of the label likelihood (1/metres); the seed uses 1.0.
    pub alpha: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            sigma_base_m: 0.0005,
            sigma_per_m: 0.0,
            sigma_per_m2: 0.0015,
            sensor_aware: false,
            gate_sigmas: 3.0,
            gate_min_m: 0.003,
            higher_share: 0.05,
            max_slope_deg: 70.0,
            depth_noise_m: 0.0,
            min_depth_m: 0.02,
            max_depth_m: 10.0,
            alpha: 1.0,
        }
    }
}

impl FusionConfig {
    /// Measurement standard deviation at depth z (never below the sensor noise).
    pub fn sigma(&self, z: f64) -> f64 {
        // Horner's form: with no linear term it is base + (per_m2 z) z to
        // the bit, the form of the configs before the linear term.
        (self.sigma_base_m + z * (self.sigma_per_m + self.sigma_per_m2 * z)).max(self.depth_noise_m)
    }

    /// The smallest sigma(z) over z >= 0 before the sensor-noise floor.
    fn min_sigma_m(&self) -> f64 {
        let (a, b, c) = (self.sigma_base_m, self.sigma_per_m, self.sigma_per_m2);
        if b >= 0.0 {
            a
        } else if c > 0.0 {
            a - b * b / (4.0 * c)
        } else {
            f64::NEG_INFINITY
        }
    }
}

impl FusionConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        let f = self;
        c.positive("fusion.sigma_base_m", f.sigma_base_m)?;
        c.range("fusion.sigma_per_m", [f.sigma_per_m; 2], -1.0, 1.0)?;
        c.range("fusion.sigma_per_m2", [f.sigma_per_m2; 2], 0.0, 1.0)?;
        if f.min_sigma_m().partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(c.fail(
                "fusion.sigma_per_m",
                format!(
                    "sigma(z) = {} + {} z + {} z^2 is not positive for every depth",
                    f.sigma_base_m, f.sigma_per_m, f.sigma_per_m2
                ),
            ));
        }
        c.positive("fusion.gate_sigmas", f.gate_sigmas)?;
        c.range("fusion.gate_min_m", [f.gate_min_m; 2], 0.0, 1.0)?;
        c.range("fusion.higher_share", [f.higher_share; 2], 0.0, 1.0)?;
        c.range("fusion.max_slope_deg", [f.max_slope_deg; 2], 1.0, 90.0)?;
        c.range("fusion.depth_noise_m", [f.depth_noise_m; 2], 0.0, 1.0)?;
        c.range("fusion.depth_range", [f.min_depth_m, f.max_depth_m], 0.0, 1000.0)?;
        c.range("fusion.alpha", [f.alpha; 2], 0.0, 1e12)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without a linear term sigma(z) is base + per_m2 z^2 evaluated as
    /// before the term existed, to the bit.
    #[test]
    fn no_linear_term_keeps_the_old_sigma_bits() {
        let f = FusionConfig::default();
        for i in 0..10_000 {
            let z = 0.01 + f64::from(i) * 0.000_731;
            let old = (f.sigma_base_m + f.sigma_per_m2 * z * z).max(f.depth_noise_m);
            assert_eq!(f.sigma(z).to_bits(), old.to_bits(), "z = {z}");
        }
    }

    /// A curve that dips below zero is refused, naming the key; the Kinect
    /// v1's (minimum 1.2 mm at 0.4 m) is accepted.
    #[test]
    fn sigma_must_stay_positive_over_depth() {
        let c = Checker { file: "f.toml" };
        let kinect = FusionConfig {
            sigma_base_m: 0.001504,
            sigma_per_m: -0.00152,
            sigma_per_m2: 0.0019,
            ..FusionConfig::default()
        };
        kinect.validate(&c).unwrap();
        assert!((kinect.sigma(0.4) - 0.0012).abs() < 1e-12);
        for (per_m, per_m2) in [(-0.01, 0.001), (-0.001, 0.0)] {
            let bad = FusionConfig {
                sigma_base_m: 0.001,
                sigma_per_m: per_m,
                sigma_per_m2: per_m2,
                ..FusionConfig::default()
            };
            let e = bad.validate(&c).unwrap_err().to_string();
            assert!(e.contains("fusion.sigma_per_m") && e.contains("not positive"), "{e}");
        }
    }

    /// The new keys are left out at their defaults, so configs and
    /// scene.json keep their bytes, and read back.
    #[test]
    fn new_keys_are_skipped_at_their_defaults() {
        let text = toml::to_string(&FusionConfig::default()).unwrap();
        assert!(
            !text.contains("sigma_per_m ") && !text.contains("sensor_aware"),
            "{text}"
        );
        let aware = FusionConfig {
            sensor_aware: true,
            sigma_per_m: -0.001,
            ..FusionConfig::default()
        };
        let text = toml::to_string(&aware).unwrap();
        assert!(
            text.contains("sensor_aware = true") && text.contains("sigma_per_m = -0.001"),
            "{text}"
        );
        assert_eq!(toml::from_str::<FusionConfig>(&text).unwrap(), aware);
    }
}
