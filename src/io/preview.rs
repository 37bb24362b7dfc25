//! Colourised previews for people: depth and height through the turbo
//! colour map, labels blended over RGB, and sheets of tiles.

use image::{RgbImage, imageops};

use crate::classes::{NO_LABEL, SURFACE, class_color};

/// Google's turbo colour map (polynomial fit), t in [0, 1].
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.135_721_38 + t * (4.615_392_6 + t * (-42.660_32 + t * (132.131_08 + t * (-152.942_4 + t * 59.286_38))));
    let g =
        0.091_402_61 + t * (2.194_188_4 + t * (4.842_966_6 + t * (-14.185_033 + t * (4.277_298_6 + t * 2.829_566))));
    let b = 0.106_673_3 + t * (12.641_946 + t * (-60.582_05 + t * (110.362_76 + t * (-89.903_11 + t * 27.348_25))));
    [r, g, b].map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
}

/// Colourises a float image between `lo` and `hi` (non-finite: black).
pub fn colorize(values: &[f32], lo: f32, hi: f32) -> Vec<[u8; 3]> {
    let span = (hi - lo).max(1e-9);
    values
        .iter()
        .map(|&v| {
            if v.is_finite() {
                turbo((v - lo) / span)
            } else {
                [0, 0, 0]
            }
        })
        .collect()
}

/// Finite minimum and maximum (None if there is no finite value).
pub fn finite_range(values: &[f32]) -> Option<(f32, f32)> {
    values.iter().filter(|v| v.is_finite()).fold(None, |acc, &v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// Labels over RGB: objects tinted with their class colour, the table
/// darkened, unlabelled pixels black.
pub fn label_overlay(rgb: &[[u8; 3]], labels: &[u8]) -> Vec<[u8; 3]> {
    rgb.iter()
        .zip(labels)
        .map(|(c, &l)| match l {
            NO_LABEL => [0, 0, 0],
            SURFACE => c.map(|v| (u16::from(v) * 3 / 5) as u8),
            _ => {
                let k = class_color(l);
                [0, 1, 2].map(|i| ((u16::from(c[i]) * 2 + u16::from(k[i]) * 3) / 5) as u8)
            }
        })
        .collect()
}

/// A label error map: green where `predicted` equals `truth`, red where it
/// does not, black where either is unlabelled (255).
pub fn label_errors(predicted: &[u8], truth: &[u8]) -> Vec<[u8; 3]> {
    predicted
        .iter()
        .zip(truth)
        .map(|(&p, &t)| match (p, t) {
            (_, NO_LABEL) | (NO_LABEL, _) => [0, 0, 0],
            (p, t) if p == t => [40, 160, 60],
            _ => [220, 40, 40],
        })
        .collect()
}

/// sRGB pixels as an image (for previews and overview sheets).
pub fn to_image(width: u32, height: u32, rgb: &[[u8; 3]]) -> RgbImage {
    RgbImage::from_raw(width, height, rgb.as_flattened().to_vec()).expect("pixel count matches size")
}

/// Tiles laid out left to right, top to bottom, `columns` per row, each
/// resized (triangle filter, deterministic) to `tile_w` x `tile_h`.
pub fn sheet(tiles: &[RgbImage], columns: u32, tile_w: u32, tile_h: u32) -> RgbImage {
    let rows = (tiles.len() as u32).div_ceil(columns).max(1);
    let mut out = RgbImage::from_pixel(columns * tile_w, rows * tile_h, image::Rgb([24, 24, 24]));
    for (i, tile) in tiles.iter().enumerate() {
        let resized = if tile.dimensions() == (tile_w, tile_h) {
            tile.clone()
        } else {
            imageops::resize(tile, tile_w, tile_h, imageops::FilterType::Triangle)
        };
        let (x, y) = ((i as u32 % columns) * tile_w, (i as u32 / columns) * tile_h);
        imageops::replace(&mut out, &resized, i64::from(x), i64::from(y));
    }
    out
}

/// Encodes an `RgbImage` as PNG bytes.
pub fn encode(img: &RgbImage) -> Vec<u8> {
    let (w, h) = img.dimensions();
    let rgb: Vec<[u8; 3]> = img.as_raw().chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    super::png::encode_rgb8(w, h, &rgb).expect("sizes match")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_endpoints_and_overlay() {
        let lo = turbo(0.0);
        let mid = turbo(0.5);
        let hi = turbo(1.0);
        assert!(
            lo.iter().map(|&v| u32::from(v)).sum::<u32>() < 150,
            "turbo starts dark: {lo:?}"
        );
        assert!(mid[1] > mid[2], "turbo is green-yellow in the middle: {mid:?}");
        assert!(
            hi[0] > 4 * u16::from(hi[2]) as u8 / 4 && hi[0] > hi[1],
            "turbo ends red: {hi:?}"
        );
        assert_eq!(finite_range(&[f32::NAN, 2.0, -1.0]), Some((-1.0, 2.0)));
        let o = label_overlay(&[[100, 100, 100]; 3], &[0, 2, 255]);
        assert_eq!(o[0], [60, 60, 60]);
        assert_eq!(o[2], [0, 0, 0]);
        let s = sheet(
            &[RgbImage::new(4, 4), RgbImage::new(8, 8), RgbImage::new(2, 2)],
            2,
            4,
            4,
        );
        assert_eq!(s.dimensions(), (8, 8));
    }
}
