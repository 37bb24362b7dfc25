//! What a camera or a height map yields, in memory: [`Frame`] (a
//! perspective RGB-D view with labels) and [`HeightMapImage`] (values at a
//! grid's vertices). The renderer makes them from scenes and the fusion
//! makes height maps from frames; a real sensor's frames fit them too, so
//! neither side needs the other.

use crate::classes::NO_LABEL;
use crate::geometry::{Grid, Intrinsics, Pose};

/// One rendered perspective view.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The pinhole camera (image size and focal lengths).
    pub intrinsics: Intrinsics,
    /// Camera-to-world pose.
    pub pose: Pose,
    /// sRGB, row-major.
    pub rgb: Vec<[u8; 3]>,
    /// z-depth in metres as the camera measures it, NaN where the ray hit
    /// nothing or the sensor returned nothing: exact for the ideal sensor.
    pub depth: Vec<f32>,
    /// The exact z-depth when `depth` comes from a sensor model (the
    /// ground truth; None when `depth` is itself exact).
    pub ideal_depth: Option<Vec<f32>>,
    /// Class ids, `NO_LABEL` where the ray hit nothing.
    pub labels: Vec<u8>,
    /// Instance ids (0 = no object).
    pub instances: Vec<u16>,
}

impl Frame {
    /// A frame with nothing hit: black, NaN depth, `NO_LABEL`, instance 0.
    pub fn empty(intrinsics: Intrinsics, pose: Pose) -> Frame {
        let n = intrinsics.pixel_count();
        Frame {
            intrinsics,
            pose,
            rgb: vec![[0; 3]; n],
            depth: vec![f32::NAN; n],
            ideal_depth: None,
            labels: vec![NO_LABEL; n],
            instances: vec![0; n],
        }
    }

    /// The exact z-depth (the sensor's ground truth, or `depth` itself).
    pub fn exact_depth(&self) -> &[f32] {
        self.ideal_depth.as_deref().unwrap_or(&self.depth)
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.intrinsics.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.intrinsics.height
    }
}

/// A rendered height map: values at the vertices of its grid.
#[derive(Clone, Debug, PartialEq)]
pub struct HeightMapImage {
    /// The vertex grid the values sit on.
    pub grid: Grid,
    /// sRGB colour per vertex.
    pub rgb: Vec<[u8; 3]>,
    /// Height above the table (metres), NaN where nothing was hit.
    pub height: Vec<f32>,
    /// Class ids, `NO_LABEL` where nothing was hit or observed.
    pub labels: Vec<u8>,
    /// Instance ids (0 = no object).
    pub instances: Vec<u16>,
}

impl HeightMapImage {
    /// A map with nothing hit: black, NaN height, `NO_LABEL`, instance 0.
    pub fn empty(grid: Grid) -> HeightMapImage {
        let n = grid.len();
        HeightMapImage {
            grid,
            rgb: vec![[0; 3]; n],
            height: vec![f32::NAN; n],
            labels: vec![NO_LABEL; n],
            instances: vec![0; n],
        }
    }
}
