//! The architecture ([`ArchConfig`], stored in every model file), its
//! receptive field computed from the layers, and its cost in FLOPs.

use serde::{Deserialize, Serialize};

/// The architecture (stored in every model file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArchConfig {
    /// Channels per encoder stage (one pooling between consecutive stages).
    pub widths: Vec<usize>,
    /// Conv modules per encoder stage (the seed: 8 modules over 4 stages).
    pub convs_per_stage: usize,
    /// Input channels of the RGB branch (3) and of the depth/height branch
    /// (value and validity mask: 2).
    pub rgb_channels: usize,
    /// Input channels of the depth/height branch.
    pub geometry_channels: usize,
    /// Output classes.
    pub classes: usize,
    /// Dropout before the classifier (training only).
    pub dropout: f32,
    /// A global-context module at the bottleneck ([`GlobalContext`](super::GlobalContext)): the
    /// mean of the deepest features over the whole input, through a small
    /// MLP, added back at every position, so every output sees the whole
    /// input. Views only: map labelling tiles a map and needs a bounded
    /// receptive field. (Not serialised when off, so older files and
    /// configuration hashes are unchanged.)
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub global_context: bool,
}

impl Default for ArchConfig {
    fn default() -> Self {
        ArchConfig {
            widths: vec![16, 32, 64, 128],
            convs_per_stage: 2,
            rgb_channels: 3,
            geometry_channels: 2,
            classes: crate::classes::NUM_CLASSES,
            dropout: 0.1,
            global_context: false,
        }
    }
}

impl ArchConfig {
    /// Encoder stages.
    pub fn stages(&self) -> usize {
        self.widths.len()
    }

    /// Total downsampling factor; inputs are padded to multiples of it.
    pub fn stride(&self) -> usize {
        1 << (self.stages() - 1)
    }

    /// The input interval [lo, hi] (1-D, per axis) that output position `x`
    /// depends on, propagated backwards through the layers of the deepest
    /// path: a 3x3 conv widens by one pixel each side, nearest upsampling
    /// maps i to i / 2, a 2x2 pooling maps j to [2j, 2j + 1]. (Skips add
    /// shallower paths, whose intervals lie inside this one.)
    fn input_interval(&self, x: i64) -> (i64, i64) {
        let (mut lo, mut hi) = (x, x);
        let conv = |lo: &mut i64, hi: &mut i64| {
            *lo -= 1;
            *hi += 1;
        };
        for _ in 0..self.stages() - 1 {
            conv(&mut lo, &mut hi);
            conv(&mut lo, &mut hi);
            lo = lo.div_euclid(2);
            hi = hi.div_euclid(2);
        }
        for s in (0..self.stages()).rev() {
            for _ in 0..self.convs_per_stage {
                conv(&mut lo, &mut hi);
            }
            if s > 0 {
                lo *= 2;
                hi = 2 * hi + 1;
            }
        }
        (lo, hi)
    }

    /// Receptive field size (pixels along an axis) of the convolutions: the
    /// widest input interval an output depends on, over the pooling phases.
    /// With `global_context`, every output also depends on the whole input
    /// through the bottleneck's mean; this is the local part.
    pub fn receptive_field(&self) -> usize {
        let s = self.stride() as i64;
        (0..s)
            .map(|x| {
                let (lo, hi) = self.input_interval(x + 4 * s);
                (hi - lo + 1) as usize
            })
            .max()
            .expect("at least one phase")
    }

    /// Receptive-field radius r: an output depends on inputs up to r pixels
    /// away (the pooling phase makes the interval asymmetric, so this is
    /// the larger side, which can exceed (size - 1) / 2).
    pub fn receptive_radius(&self) -> usize {
        let s = self.stride() as i64;
        (0..s)
            .map(|p| {
                let x = p + 4 * s;
                let (lo, hi) = self.input_interval(x);
                (x - lo).max(hi - x) as usize
            })
            .max()
            .expect("at least one phase")
    }

    /// Multiply-accumulates x 2 of one forward pass on an h x w input.
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let mut total = 0.0;
        let mut px = (h * w) as f64;
        let conv = |cin: usize, cout: usize, px: f64| 2.0 * 9.0 * (cin * cout) as f64 * px;
        let (mut c_rgb, mut c_geo) = (self.rgb_channels, self.geometry_channels);
        for (s, &width) in self.widths.iter().enumerate() {
            for _ in 0..self.convs_per_stage {
                total += conv(c_rgb, width, px) + conv(c_geo, width, px);
                c_rgb = width;
                c_geo = width;
            }
            if s + 1 < self.stages() {
                px /= 4.0;
            }
        }
        for s in (0..self.stages() - 1).rev() {
            px *= 4.0;
            total += conv(self.widths[s + 1], self.widths[s], px) + conv(self.widths[s], self.widths[s], px);
        }
        let context = if self.global_context {
            let c = self.widths[self.stages() - 1] as f64;
            // The mean, the two layers and the broadcast sum.
            4.0 * c * c + 2.0 * c * px / (1u64 << (2 * (self.stages() - 1))) as f64
        } else {
            0.0
        };
        total + context + 2.0 * (self.widths[0] * self.classes) as f64 * px
    }

    /// Whether this architecture is `start`'s with stages appended, all
    /// else equal (dropout, not a weight, may differ): what `Network::grow`
    /// accepts.
    pub fn appends_stages_to(&self, start: &ArchConfig) -> bool {
        // A global-context module is as wide as the bottleneck: grow first, then add it.
        !self.global_context
            && self.stages() > start.stages()
            && ArchConfig {
                widths: self.widths[..start.stages()].to_vec(),
                dropout: start.dropout,
                ..self.clone()
            } == *start
    }

    /// Whether this architecture is `start`'s with wider stages (no width
    /// smaller, at least one larger), all else equal (dropout may differ):
    /// what `Network::widen` accepts.
    pub fn widens(&self, start: &ArchConfig) -> bool {
        !self.global_context
            && self.stages() == start.stages()
            && self.widths != start.widths
            && self.widths.iter().zip(&start.widths).all(|(new, old)| new >= old)
            && ArchConfig {
                widths: start.widths.clone(),
                dropout: start.dropout,
                ..self.clone()
            } == *start
    }

    /// Whether this architecture is `start`'s with a global-context module
    /// added, all else equal (dropout may differ): what
    /// `Network::add_global_context` accepts.
    pub fn adds_global_context_to(&self, start: &ArchConfig) -> bool {
        self.global_context
            && !start.global_context
            && ArchConfig {
                global_context: false,
                dropout: start.dropout,
                ..self.clone()
            } == *start
    }

    /// Checks that the architecture can be built; says why not.
    pub fn validate(&self) -> Result<(), String> {
        if self.widths.is_empty() || self.widths.len() > 6 || self.widths.iter().any(|&w| w == 0 || w > 4096) {
            return Err(format!(
                "widths must be 1 to 6 channel counts of 1 to 4096, got {:?}",
                self.widths
            ));
        }
        if self.convs_per_stage == 0 || self.convs_per_stage > 4 {
            return Err("convs_per_stage must be 1 to 4".into());
        }
        if self.rgb_channels != 3 || self.geometry_channels != 2 {
            return Err("inputs are RGB (3 channels) and geometry + validity mask (2 channels)".into());
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err("dropout must be in [0, 1)".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn receptive_field_of_small_stacks_by_hand() {
        let one = ArchConfig {
            widths: vec![4],
            convs_per_stage: 1,
            ..Default::default()
        };
        assert_eq!((one.receptive_field(), one.receptive_radius()), (3, 1));
        let two = ArchConfig {
            convs_per_stage: 2,
            ..one.clone()
        };
        assert_eq!((two.receptive_field(), two.receptive_radius()), (5, 2));
        // Two stages, one conv each: output x at stride 1 sees x-2..x+2 after
        // the decoder's two convs; upsampling maps that to cells (x-2)/2 ..
        // (x+2)/2, the stride-2 conv widens by one cell, pooling spans two
        // pixels per cell, and the first conv one more pixel each side. For
        // even x: cells x/2-2 .. x/2+2 -> pixels x-4 .. x+5 -> x-5 .. x+6.
        let pooled = ArchConfig {
            widths: vec![4, 4],
            convs_per_stage: 1,
            ..Default::default()
        };
        assert_eq!(pooled.input_interval(10), (5, 16));
        assert_eq!(pooled.input_interval(11), (5, 16));
        assert_eq!(pooled.receptive_field(), 12);
        assert_eq!(pooled.receptive_radius(), 6);
        let d = ArchConfig::default();
        assert!(
            d.receptive_field() >= 90 && d.receptive_field() <= 110,
            "{}",
            d.receptive_field()
        );
    }
}
