//! PNG images: 8-bit sRGB colour, 8-bit class labels, 16-bit depth
//! (millimetres, 0 = invalid), 16-bit height (tenths of a millimetre,
//! 0 = table top, 65535 = invalid) and 16-bit instance ids.

use std::path::Path;

use image::{ImageBuffer, ImageEncoder, Luma, Rgb, codecs::png::PngEncoder};

use super::{IoError, read_file, write_atomic};

/// Depth PNG scale: values are millimetres.
pub const DEPTH_PNG_PER_M: f32 = 1000.0;
/// Height PNG scale: values are tenths of a millimetre.
pub const HEIGHT_PNG_PER_M: f32 = 10_000.0;
/// Height PNG value of invalid / unobserved vertices.
pub const HEIGHT_PNG_INVALID: u16 = 65_535;

fn encode(width: u32, height: u32, bytes: &[u8], color: image::ExtendedColorType) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(bytes, width, height, color)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

fn check_len(len: usize, width: u32, height: u32) -> Result<(), String> {
    if len == width as usize * height as usize {
        Ok(())
    } else {
        Err(format!("{len} pixels for a {width}x{height} image"))
    }
}

/// An 8-bit RGB PNG in memory.
pub fn encode_rgb8(width: u32, height: u32, rgb: &[[u8; 3]]) -> Result<Vec<u8>, String> {
    check_len(rgb.len(), width, height)?;
    encode(width, height, rgb.as_flattened(), image::ExtendedColorType::Rgb8)
}

/// An 8-bit grey PNG in memory.
pub fn encode_gray8(width: u32, height: u32, v: &[u8]) -> Result<Vec<u8>, String> {
    check_len(v.len(), width, height)?;
    encode(width, height, v, image::ExtendedColorType::L8)
}

/// A 16-bit grey PNG in memory.
pub fn encode_gray16(width: u32, height: u32, v: &[u16]) -> Result<Vec<u8>, String> {
    check_len(v.len(), width, height)?;
    // PNG stores 16-bit samples big-endian; the encoder takes native order.
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_ne_bytes()).collect();
    encode(width, height, &bytes, image::ExtendedColorType::L16)
}

/// Writes an 8-bit RGB PNG atomically.
pub fn write_rgb8(path: &Path, width: u32, height: u32, rgb: &[[u8; 3]]) -> Result<(), IoError> {
    write_atomic(
        path,
        &encode_rgb8(width, height, rgb).map_err(|e| IoError::new(path, e))?,
    )
}

/// Writes an 8-bit grey PNG atomically.
pub fn write_gray8(path: &Path, width: u32, height: u32, v: &[u8]) -> Result<(), IoError> {
    write_atomic(
        path,
        &encode_gray8(width, height, v).map_err(|e| IoError::new(path, e))?,
    )
}

/// Writes a 16-bit grey PNG atomically.
pub fn write_gray16(path: &Path, width: u32, height: u32, v: &[u16]) -> Result<(), IoError> {
    write_atomic(
        path,
        &encode_gray16(width, height, v).map_err(|e| IoError::new(path, e))?,
    )
}

/// Metres to a depth PNG value (rounded millimetres; 0 for invalid or
/// non-positive depth, saturating at 65535).
#[inline]
pub fn depth_to_png(d: f32) -> u16 {
    if d.is_finite() && d > 0.0 {
        (d * DEPTH_PNG_PER_M).round().clamp(1.0, 65_535.0) as u16
    } else {
        0
    }
}

/// Metres above the table to a height PNG value (65535 for invalid).
#[inline]
pub fn height_to_png(h: f32) -> u16 {
    if h.is_finite() {
        (h * HEIGHT_PNG_PER_M).round().clamp(0.0, 65_534.0) as u16
    } else {
        HEIGHT_PNG_INVALID
    }
}

fn decode(path: &Path) -> Result<image::DynamicImage, IoError> {
    let bytes = read_file(path)?;
    image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| IoError::new(path, format!("not a readable PNG: {e}")))
}

/// Reads an 8-bit RGB PNG.
pub fn read_rgb8(path: &Path) -> Result<(u32, u32, Vec<[u8; 3]>), IoError> {
    let img = decode(path)?;
    if !matches!(img.color(), image::ColorType::Rgb8 | image::ColorType::Rgba8) {
        return Err(IoError::new(
            path,
            format!("expected 8-bit RGB, found {:?}", img.color()),
        ));
    }
    let rgb: ImageBuffer<Rgb<u8>, Vec<u8>> = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    Ok((
        w,
        h,
        rgb.into_raw().chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
    ))
}

/// Reads an 8-bit grey PNG (labels).
pub fn read_gray8(path: &Path) -> Result<(u32, u32, Vec<u8>), IoError> {
    let img = decode(path)?;
    if img.color() != image::ColorType::L8 {
        return Err(IoError::new(
            path,
            format!("expected 8-bit grey, found {:?}", img.color()),
        ));
    }
    let g: ImageBuffer<Luma<u8>, Vec<u8>> = img.to_luma8();
    let (w, h) = g.dimensions();
    Ok((w, h, g.into_raw()))
}

/// Reads a 16-bit grey PNG (depth, height, instances).
pub fn read_gray16(path: &Path) -> Result<(u32, u32, Vec<u16>), IoError> {
    let img = decode(path)?;
    if img.color() != image::ColorType::L16 {
        return Err(IoError::new(
            path,
            format!("expected 16-bit grey, found {:?}", img.color()),
        ));
    }
    let g: ImageBuffer<Luma<u16>, Vec<u16>> = img.to_luma16();
    let (w, h) = g.dimensions();
    Ok((w, h, g.into_raw()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_and_scales() {
        let dir = tempfile::tempdir().unwrap();
        let p16 = dir.path().join("d.png");
        let depth = [0.0f32, 0.2345, f32::NAN, 70.0, -1.0, 1.0];
        let v: Vec<u16> = depth.iter().map(|&d| depth_to_png(d)).collect();
        assert_eq!(v, vec![0, 235, 0, 65535, 0, 1000]);
        write_gray16(&p16, 3, 2, &v).unwrap();
        assert_eq!(read_gray16(&p16).unwrap(), (3, 2, v));
        assert_eq!(height_to_png(0.0), 0);
        assert_eq!(height_to_png(0.01234), 123);
        assert_eq!(height_to_png(f32::NAN), HEIGHT_PNG_INVALID);
        let p8 = dir.path().join("l.png");
        write_gray8(&p8, 2, 2, &[0, 1, 2, 255]).unwrap();
        assert_eq!(read_gray8(&p8).unwrap(), (2, 2, vec![0, 1, 2, 255]));
        let prgb = dir.path().join("c.png");
        write_rgb8(&prgb, 1, 2, &[[1, 2, 3], [250, 251, 252]]).unwrap();
        assert_eq!(read_rgb8(&prgb).unwrap().2, vec![[1, 2, 3], [250, 251, 252]]);
        assert!(read_gray8(&prgb).is_err(), "wrong type must be refused");
        assert!(write_gray8(&p8, 3, 3, &[0]).is_err());
    }
}
