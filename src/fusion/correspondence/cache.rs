//! The measured frame's inputs, so a second pass over the same frame
//! reuses its measurements.

use super::*;

/// The inputs the current measurements were made from. Measurements depend
/// on nothing else, so `integrate_labels` called right after
/// `integrate_depth` with the same frame (or the reverse) reuses them
/// instead of repeating the correspondence; comparing and copying the
/// inputs costs a few percent of measuring them.
#[derive(Default)]
pub(super) struct MeasuredInputs {
    /// None until the first frame is measured.
    intrinsics: Option<crate::geometry::Intrinsics>,
    pose: Option<crate::geometry::Pose>,
    grid: Option<Grid>,
    config: Option<FusionConfig>,
    depth: Vec<f32>,
    rgb: Option<Vec<[u8; 3]>>,
    pub(super) stats: FrameStats,
}

impl MeasuredInputs {
    pub(super) fn matches(&self, frame: &FrameInput, grid: &Grid, config: &FusionConfig) -> bool {
        self.intrinsics.as_ref() == Some(frame.intrinsics)
            && self.pose.as_ref() == Some(frame.pose)
            && self.grid.as_ref() == Some(grid)
            && self.config.as_ref() == Some(config)
            // Bitwise, so that NaN depth compares equal to itself.
            && bytemuck::cast_slice::<f32, u8>(&self.depth) == bytemuck::cast_slice::<f32, u8>(frame.depth)
            && self.rgb.as_deref().map(|c| c.as_flattened()) == frame.rgb.map(|c| c.as_flattened())
    }

    pub(super) fn store(&mut self, frame: &FrameInput, grid: &Grid, config: &FusionConfig, stats: FrameStats) {
        self.intrinsics = Some(*frame.intrinsics);
        self.pose = Some(*frame.pose);
        self.grid = Some(*grid);
        if self.config.as_ref() != Some(config) {
            self.config = Some(config.clone());
        }
        self.depth.clear();
        self.depth.extend_from_slice(frame.depth);
        match (frame.rgb, &mut self.rgb) {
            (Some(src), Some(dst)) => {
                dst.clear();
                dst.extend_from_slice(src);
            }
            (Some(src), None) => self.rgb = Some(src.to_vec()),
            (None, dst) => *dst = None,
        }
        self.stats = stats;
    }
}
