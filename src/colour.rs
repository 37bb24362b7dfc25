//! Colour encoding: sRGB bytes and linear RGB, one place for the renderer
//! (which encodes), the assets (whose palettes are given in sRGB) and the
//! fusion (which averages colour in linear space).

use glam::Vec3;

/// sRGB (0..1) to linear.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear [0, 1] to an 8-bit sRGB value (rounded, clamped).
#[inline(always)]
pub fn linear_to_srgb8(v: f32) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let s = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// Encodes a linear colour as 8-bit sRGB.
#[inline(always)]
pub fn encode_rgb(c: Vec3) -> [u8; 3] {
    [linear_to_srgb8(c.x), linear_to_srgb8(c.y), linear_to_srgb8(c.z)]
}

/// sRGB byte to linear, as a table.
pub fn srgb_lut() -> &'static [f32; 256] {
    static LUT: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    LUT.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as f32 / 255.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_encoding_endpoints_and_monotone() {
        assert_eq!(linear_to_srgb8(0.0), 0);
        assert_eq!(linear_to_srgb8(1.0), 255);
        assert_eq!(linear_to_srgb8(2.0), 255);
        assert_eq!(linear_to_srgb8(-1.0), 0);
        assert_eq!(linear_to_srgb8(0.215_861), 128); // sRGB 128/255
        let mut last = 0;
        for i in 0..=1000 {
            let v = linear_to_srgb8(i as f32 / 1000.0);
            assert!(v >= last);
            last = v;
        }
    }
}
