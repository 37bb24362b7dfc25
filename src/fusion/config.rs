//! `[fusion]`: the height-map fusion's measurement model, gating, wall
//! rule, valid depth range and the label likelihood's distance decay.

use serde::{Deserialize, Serialize};

use crate::settings::{Checker, ConfigError};

/// Parameters of the fusion (`[fusion]` in configs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Depth measurement standard deviation sigma(z) = base + per_m2 * z^2 (metres).
    pub sigma_base_m: f64,
    /// The depth-squared term of sigma(z) (metres per metre squared).
    pub sigma_per_m2: f64,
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
            sigma_per_m2: 0.0015,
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
        (self.sigma_base_m + self.sigma_per_m2 * z * z).max(self.depth_noise_m)
    }
}

impl FusionConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        let f = self;
        c.positive("fusion.sigma_base_m", f.sigma_base_m)?;
        c.range("fusion.sigma_per_m2", [f.sigma_per_m2; 2], 0.0, 1.0)?;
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
