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
    /// The crop's index in the scene.
    pub index: u32,
    /// File-name stem of the crop's images (zero-padded index).
    pub name: String,
    /// Top-left vertex of the window in the height map.
    pub row: u32,
    /// Left column of the window.
    pub col: u32,
    /// World coordinates of the top-left vertex.
    pub x_min: f64,
    /// World y of the top-left vertex (metres).
    pub y_max: f64,
    /// Fraction of the crop's vertices observed (1 for rendered crops).
    pub observed: f64,
}

/// crops/crops.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CropsFile {
    /// Version of crops.json.
    pub format_version: u32,
    /// Crop width (vertices).
    pub width: u32,
    /// Crop height (vertices).
    pub height: u32,
    /// Vertex spacing of the crops (that of the height map).
    pub cell: f64,
    /// Cut from the rendered or a fused height map.
    pub source: CropSource,
    /// Fused crops: trajectory frames fused and the observed fraction of the map.
    pub fused_frames: Option<u32>,
    /// Observed fraction of the whole map (1 for rendered crops).
    pub map_observed: f64,
    /// Crops need at least this observed fraction (fused crops).
    pub min_observed: f64,
    /// Crops asked for; fewer are written when too little of the map is observed.
    pub requested: u32,
    /// The crops written.
    pub crops: Vec<CropEntry>,
}

/// A cut-out window.
#[derive(Clone, Debug, PartialEq)]
pub struct Crop {
    /// Width (vertices).
    pub width: u32,
    /// Height (vertices).
    pub height: u32,
    /// sRGB colour per vertex.
    pub rgb: Vec<[u8; 3]>,
    /// Height above the table per vertex (metres; NaN unobserved).
    pub heights: Vec<f32>,
    /// Class id per vertex (255 unobserved).
    pub labels: Vec<u8>,
    /// Instance id per vertex (0: none or unobserved).
    pub instances: Vec<u16>,
}

/// Window placement attempts per crop before it is given up.
const PLACEMENT_TRIES: u32 = 500;

/// Counts of observed vertices over windows in O(1) (summed-area table).
struct ObservedTable {
    cols: usize,
    sums: Vec<u32>,
}

impl ObservedTable {
    fn new(map: &HeightMapImage) -> ObservedTable {
        let (rows, cols) = (map.grid.rows as usize, map.grid.cols as usize);
        let mut sums = vec![0u32; (rows + 1) * (cols + 1)];
        for r in 0..rows {
            let mut line = 0u32;
            for c in 0..cols {
                line += u32::from(map.height[r * cols + c].is_finite());
                sums[(r + 1) * (cols + 1) + c + 1] = sums[r * (cols + 1) + c + 1] + line;
            }
        }
        ObservedTable { cols, sums }
    }

    fn count(&self, row: u32, col: u32, w: u32, h: u32) -> u32 {
        let s = |r: usize, c: usize| self.sums[r * (self.cols + 1) + c];
        let (r0, c0, r1, c1) = (row as usize, col as usize, (row + h) as usize, (col + w) as usize);
        s(r1, c1) + s(r0, c0) - s(r0, c1) - s(r1, c0)
    }
}

/// Random window positions with at least `min_observed` of their vertices
/// observed: crop i depends only on the scene seed, i and the map.
pub fn crop_positions(
    scene_seed: u64,
    map: &HeightMapImage,
    count: u32,
    size: [u32; 2],
    min_observed: f64,
) -> Vec<(u32, u32, f64)> {
    let [w, h] = size;
    let (rows, cols) = (map.grid.rows, map.grid.cols);
    let table = ObservedTable::new(map);
    let area = f64::from(w * h);
    (0..count)
        .filter_map(|i| {
            let mut rng = Rng::derived(scene_seed, "crop", u64::from(i));
            (0..PLACEMENT_TRIES).find_map(|_| {
                let row = rng.below(u64::from(rows - h + 1)) as u32;
                let col = rng.below(u64::from(cols - w + 1)) as u32;
                let observed = f64::from(table.count(row, col, w, h)) / area;
                (observed >= min_observed).then_some((row, col, observed))
            })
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
        instances: Vec::with_capacity((w * h) as usize),
    };
    for r in row as usize..(row + h) as usize {
        let span = r * cols + col as usize..r * cols + (col + w) as usize;
        crop.rgb.extend_from_slice(&map.rgb[span.clone()]);
        crop.heights.extend_from_slice(&map.height[span.clone()]);
        crop.labels.extend(
            map.labels[span.clone()]
                .iter()
                .zip(&map.height[span.clone()])
                .map(|(&l, h)| if h.is_finite() { l } else { NO_LABEL }),
        );
        crop.instances.extend(
            map.instances[span.clone()]
                .iter()
                .zip(&map.height[span])
                .map(|(&k, h)| if h.is_finite() { k } else { 0 }),
        );
    }
    crop
}

/// How crops are cut.
#[derive(Clone, Copy, Debug)]
pub struct CropSpec {
    /// Crops asked for.
    pub count: u32,
    /// [width, height] of a crop (vertices).
    pub size: [u32; 2],
    /// Cut from the rendered or a fused height map.
    pub source: CropSource,
    /// Least observed fraction of a fused crop's vertices.
    pub min_observed: f64,
    /// Fused crops: trajectory frames the map was fused from.
    pub fused_frames: Option<u32>,
}

/// Cuts and writes the crops of a height map into `dir` (the map's NaN
/// heights mark unobserved vertices); returns the label histogram over all
/// crops (classes 0..3, then 255) and the number of crops written.
pub fn write_crops(
    dir: &Path,
    scene_seed: u64,
    map: &HeightMapImage,
    spec: &CropSpec,
) -> Result<([u64; 5], u32), IoError> {
    let size = spec.size;
    let positions = crop_positions(scene_seed, map, spec.count, size, spec.min_observed);
    let mut entries = Vec::with_capacity(positions.len());
    let mut histogram = [0u64; 5];
    for (i, &(row, col, observed)) in positions.iter().enumerate() {
        let crop = cut(map, row, col, size);
        let name = format!("{i:06}");
        let p = |suffix: &str| dir.join(format!("{name}_{suffix}"));
        png::write_rgb8(&p("rgb.png"), crop.width, crop.height, &crop.rgb)?;
        exr::write_y(&p("height.exr"), crop.width, crop.height, &crop.heights)?;
        let hp: Vec<u16> = crop.heights.iter().map(|&v| png::height_to_png(v)).collect();
        png::write_gray16(&p("height.png"), crop.width, crop.height, &hp)?;
        png::write_gray8(&p("labels.png"), crop.width, crop.height, &crop.labels)?;
        png::write_gray16(&p("instances.png"), crop.width, crop.height, &crop.instances)?;
        accumulate(&mut histogram, &crop.labels);
        entries.push(CropEntry {
            index: i as u32,
            name,
            row,
            col,
            x_min: map.grid.x(col),
            y_max: map.grid.y(row),
            observed,
        });
    }
    let map_observed = map.height.iter().filter(|h| h.is_finite()).count() as f64 / map.height.len() as f64;
    json::write(
        &dir.join("crops.json"),
        &CropsFile {
            format_version: 1,
            width: size[0],
            height: size[1],
            cell: map.grid.cell,
            source: spec.source,
            fused_frames: spec.fused_frames,
            map_observed,
            min_observed: spec.min_observed,
            requested: spec.count,
            crops: entries,
        },
    )?;
    Ok((histogram, positions.len() as u32))
}

/// Adds a label image to a histogram of classes 0..3 and 255 (last bin).
pub fn accumulate(histogram: &mut [u64; 5], labels: &[u8]) {
    for &l in labels {
        histogram[(l as usize).min(4)] += 1;
    }
}
