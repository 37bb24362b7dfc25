//! Map crops: windows of a height map at random locations, in the map's
//! canonical orientation (north up), the map network's training samples.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::classes::NO_LABEL;
use crate::config::CropSource;
use crate::io::{IoError, exr, json, png};
use crate::random::Rng;
use crate::render::HeightMapImage;

/// One crop's position.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CropEntry {
    pub index: u32,
    pub name: String,
    /// Top-left vertex of the window in the height map.
    pub row: u32,
    pub col: u32,
    /// World coordinates of the top-left vertex.
    pub x_min: f64,
    pub y_max: f64,
}

/// crops/crops.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CropsFile {
    pub format_version: u32,
    pub width: u32,
    pub height: u32,
    /// Vertex spacing of the crops (that of the height map).
    pub cell: f64,
    pub source: CropSource,
    pub crops: Vec<CropEntry>,
}

/// A cut-out window.
#[derive(Clone, Debug, PartialEq)]
pub struct Crop {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<[u8; 3]>,
    pub heights: Vec<f32>,
    pub labels: Vec<u8>,
}

/// Random window positions: crop i depends only on the scene seed and i.
pub fn crop_positions(scene_seed: u64, map: &HeightMapImage, count: u32, size: [u32; 2]) -> Vec<(u32, u32)> {
    let [w, h] = size;
    let (rows, cols) = (map.grid.rows, map.grid.cols);
    (0..count)
        .map(|i| {
            let mut rng = Rng::derived(scene_seed, "crop", u64::from(i));
            let row = rng.below(u64::from(rows - h + 1)) as u32;
            let col = rng.below(u64::from(cols - w + 1)) as u32;
            (row, col)
        })
        .collect()
}

/// Cuts the window with top-left vertex (row, col).
pub fn cut(map: &HeightMapImage, row: u32, col: u32, size: [u32; 2]) -> Crop {
    let [w, h] = size;
    let cols = map.grid.cols as usize;
    let mut crop = Crop {
        width: w,
        height: h,
        rgb: Vec::with_capacity((w * h) as usize),
        heights: Vec::with_capacity((w * h) as usize),
        labels: Vec::with_capacity((w * h) as usize),
    };
    for r in row as usize..(row + h) as usize {
        let span = r * cols + col as usize..r * cols + (col + w) as usize;
        crop.rgb.extend_from_slice(&map.rgb[span.clone()]);
        crop.heights.extend_from_slice(&map.height[span.clone()]);
        crop.labels.extend(
            map.labels[span.clone()]
                .iter()
                .zip(&map.height[span])
                .map(|(&l, h)| if h.is_finite() { l } else { NO_LABEL }),
        );
    }
    crop
}

/// Cuts and writes the crops of a height map into `dir`; returns the label
/// histogram over all crops (classes 0..3, then 255).
pub fn write_crops(
    dir: &Path,
    scene_seed: u64,
    map: &HeightMapImage,
    count: u32,
    size: [u32; 2],
    source: CropSource,
) -> Result<[u64; 5], IoError> {
    let positions = crop_positions(scene_seed, map, count, size);
    let mut entries = Vec::with_capacity(positions.len());
    let mut histogram = [0u64; 5];
    for (i, &(row, col)) in positions.iter().enumerate() {
        let crop = cut(map, row, col, size);
        let name = format!("{i:06}");
        let p = |suffix: &str| dir.join(format!("{name}_{suffix}"));
        png::write_rgb8(&p("rgb.png"), crop.width, crop.height, &crop.rgb)?;
        exr::write_y(&p("height.exr"), crop.width, crop.height, &crop.heights)?;
        let hp: Vec<u16> = crop.heights.iter().map(|&v| png::height_to_png(v)).collect();
        png::write_gray16(&p("height.png"), crop.width, crop.height, &hp)?;
        png::write_gray8(&p("labels.png"), crop.width, crop.height, &crop.labels)?;
        accumulate(&mut histogram, &crop.labels);
        entries.push(CropEntry {
            index: i as u32,
            name,
            row,
            col,
            x_min: map.grid.x(col),
            y_max: map.grid.y(row),
        });
    }
    json::write(
        &dir.join("crops.json"),
        &CropsFile {
            format_version: 1,
            width: size[0],
            height: size[1],
            cell: map.grid.cell,
            source,
            crops: entries,
        },
    )?;
    Ok(histogram)
}

/// Adds a label image to a histogram of classes 0..3 and 255 (last bin).
pub fn accumulate(histogram: &mut [u64; 5], labels: &[u8]) {
    for &l in labels {
        histogram[(l as usize).min(4)] += 1;
    }
}
