//! Per-vertex height estimation: information-weighted least squares with
//! the previous estimate as prior, made robust to the measurements a height
//! map cannot represent.
//!
//! Each vertex keeps two hypotheses (height, information): the estimate and
//! an alternative. A measurement within the gate of the estimate refines it
//! (h <- (w h + i z) / (w + i), w <- w + i); one outside goes to the
//! alternative. When both have support, the estimate is the *higher*
//! hypothesis as long as it has at least `higher_share` of the other's
//! information — a height map holds the top-most surface, and the lower
//! measurements there are sides, undersides or noise — otherwise the
//! better-supported one. Side walls are mostly rejected before they get
//! here (see `correspondence`); this keeps the rest from dragging top
//! surfaces down or smearing edges.

/// Geometry and colour state of one vertex.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct VertexState {
    /// The height estimate (world z, metres).
    pub height: f32,
    /// Information (sum of inverse variances) of `height`; 0 = unobserved.
    pub weight: f32,
    /// The alternative hypothesis: a height measured outside the gate ...
    pub alt_height: f32,
    /// ... and its information.
    pub alt_weight: f32,
    /// Running mean of linear RGB over the measurements fused into `height`.
    pub color: [f32; 3],
    /// The weight behind `color`.
    pub color_weight: f32,
}

/// Parameters of the robust update.
#[derive(Clone, Copy, Debug)]
pub struct UpdateRule {
    /// The higher of two hypotheses wins with this share of the other's support.
    pub higher_share: f32,
}

impl VertexState {
    /// Whether any measurement reached the vertex.
    pub fn observed(&self) -> bool {
        self.weight > 0.0
    }

    /// Fuses a height measurement `z` with information `info` (already
    /// scaled by the barycentric weight) and colour `rgb` (linear).
    #[inline(always)]
    pub fn update(&mut self, z: f32, info: f32, gate: f32, rgb: [f32; 3], rule: UpdateRule) {
        if info <= 0.0 {
            return;
        }
        if self.weight == 0.0 {
            self.height = z;
            self.weight = info;
            self.add_color(rgb, info);
            return;
        }
        if (z - self.height).abs() <= gate {
            let w = self.weight + info;
            self.height = (self.weight * self.height + info * z) / w;
            self.weight = w;
            self.add_color(rgb, info);
            return;
        }
        if self.alt_weight == 0.0 || (z - self.alt_height).abs() <= gate {
            let w = self.alt_weight + info;
            self.alt_height = (self.alt_weight * self.alt_height + info * z) / w;
            self.alt_weight = w;
        } else if info > self.alt_weight {
            self.alt_height = z;
            self.alt_weight = info;
        }
        // Which hypothesis is the estimate?
        let alt_wins = if self.alt_height > self.height {
            self.alt_weight >= rule.higher_share * self.weight
        } else {
            self.alt_weight * rule.higher_share > self.weight
        };
        if alt_wins {
            std::mem::swap(&mut self.height, &mut self.alt_height);
            std::mem::swap(&mut self.weight, &mut self.alt_weight);
            // The colour belonged to the old estimate: start again.
            self.color = rgb;
            self.color_weight = 0.0;
        }
    }

    #[inline(always)]
    fn add_color(&mut self, rgb: [f32; 3], w: f32) {
        let total = self.color_weight + w;
        let k = w / total;
        for (c, x) in self.color.iter_mut().zip(rgb) {
            *c += (x - *c) * k;
        }
        self.color_weight = total;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: UpdateRule = UpdateRule { higher_share: 0.2 };
    // (the engine's default is 0.05; 0.2 makes the hand-checked steps clearer)

    #[test]
    fn least_squares_with_prior() {
        let mut v = VertexState::default();
        v.update(1.0, 1.0, 0.5, [0.0; 3], RULE);
        v.update(1.3, 2.0, 0.5, [1.0; 3], RULE);
        assert!((v.height - (1.0 + 2.0 * 1.3) / 3.0).abs() < 1e-6);
        assert!((v.weight - 3.0).abs() < 1e-6);
        assert!((v.color[0] - 2.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn lower_outliers_do_not_drag_and_higher_surfaces_win() {
        let mut v = VertexState::default();
        for _ in 0..10 {
            v.update(0.02, 1.0, 0.003, [0.5; 3], RULE);
        }
        // Side-wall or underside measurements: lower, even many of them.
        for _ in 0..30 {
            v.update(0.005, 1.0, 0.003, [0.1; 3], RULE);
        }
        assert!((v.height - 0.02).abs() < 1e-6, "{}", v.height);
        // The vertex was first seen from the side (low); the top surface
        // arrives later and wins once it has a fifth of the support.
        let mut w = VertexState::default();
        for _ in 0..10 {
            w.update(0.0, 1.0, 0.003, [0.5; 3], RULE);
        }
        w.update(0.03, 1.0, 0.003, [0.9; 3], RULE);
        assert_eq!(w.height, 0.0);
        w.update(0.03, 1.0, 0.003, [0.9; 3], RULE);
        assert!((w.height - 0.03).abs() < 1e-6);
        assert!((w.color[0] - 0.9).abs() < 1e-6);
    }
}
