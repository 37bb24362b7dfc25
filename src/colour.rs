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

/// Luminance of a linear sRGB colour (Rec. 709 weights).
#[inline(always)]
pub fn luminance(c: Vec3) -> f32 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

/// The linear RGB colour of a black body at `kelvin` (1000–40000 K),
/// scaled to luminance 1: Tanner Helland's fit of the blackbody sRGB
/// colours, linearised. 6500 K is close to white.
pub fn blackbody_rgb(kelvin: f64) -> [f32; 3] {
    let t = kelvin.clamp(1000.0, 40000.0) / 100.0;
    let r = if t <= 66.0 {
        255.0
    } else {
        329.698_727_446 * (t - 60.0).powf(-0.133_204_759_2)
    };
    let g = if t <= 66.0 {
        99.470_802_586_1 * t.ln() - 161.119_568_166_1
    } else {
        288.122_169_528_3 * (t - 60.0).powf(-0.075_514_849_2)
    };
    let b = if t >= 66.0 {
        255.0
    } else if t <= 19.0 {
        0.0
    } else {
        138.517_731_223_1 * (t - 10.0).ln() - 305.044_792_730_7
    };
    let lin = [r, g, b].map(|v| srgb_to_linear((v.clamp(0.0, 255.0) / 255.0) as f32));
    let y = luminance(Vec3::from(lin)).max(1e-6);
    lin.map(|v| v / y)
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

/// Encodes a linear colour as 8-bit sRGB: [`linear_to_srgb8`] per channel,
/// through [`Srgb8Table`] (the same bytes for every input, without a `powf`
/// per channel).
#[inline(always)]
pub fn encode_rgb(c: Vec3) -> [u8; 3] {
    let t = Srgb8Table::get();
    [t.encode(c.x), t.encode(c.y), t.encode(c.z)]
}

/// [`linear_to_srgb8`] as tables, exact for every f32: the smallest input
/// of each output byte (found by bisection over the floats' bit patterns,
/// which are ordered like the positive floats) and, per block of 2^16
/// consecutive bit patterns, the byte at the block's start. An input is
/// encoded as its block's byte, stepped up past the thresholds it reaches:
/// a fixed number of conditional steps (the most any block needs, at most
/// a few), so no branch depends on the value. Exact because `linear_to_srgb8` is
/// non-decreasing over the floats, which a test checks on every float in
/// [0, 1] (`cargo test --release colour -- --ignored`).
pub struct Srgb8Table {
    /// `threshold[k]`: smallest input encoded as k or more (k in 1..=255);
    /// `threshold[256]` is infinite.
    threshold: [f32; 257],
    /// The byte at the first float of each block of 2^16 bit patterns in [0, 1).
    block_start: Vec<u8>,
    /// The most thresholds inside one block (steps `encode` takes).
    steps: usize,
}

/// Bit pattern of 1.0.
const ONE_BITS: u32 = 0x3f80_0000;

impl Srgb8Table {
    /// The table (built once per process, in well under a millisecond).
    pub fn get() -> &'static Srgb8Table {
        static TABLE: std::sync::OnceLock<Srgb8Table> = std::sync::OnceLock::new();
        TABLE.get_or_init(Srgb8Table::build)
    }

    fn build() -> Srgb8Table {
        let mut threshold = [f32::INFINITY; 257];
        threshold[0] = 0.0;
        for (k, t) in threshold.iter_mut().enumerate().take(256).skip(1) {
            // Smallest bit pattern in [0, 1.0] whose encoding is >= k.
            let (mut lo, mut hi) = (0u32, ONE_BITS);
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if linear_to_srgb8(f32::from_bits(mid)) as usize >= k {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            *t = f32::from_bits(lo);
        }
        let block_start: Vec<u8> = (0..=(ONE_BITS >> 16))
            .map(|b| linear_to_srgb8(f32::from_bits(b << 16)))
            .collect();
        // Block b's inputs lie between its start and the next block's, so
        // they cross at most the difference of the two starts' bytes.
        let steps = block_start
            .windows(2)
            .map(|w| usize::from(w[1] - w[0]))
            .max()
            .unwrap_or(0);
        Srgb8Table {
            threshold,
            block_start,
            steps,
        }
    }

    /// `linear_to_srgb8(v)`, bit for bit.
    #[inline(always)]
    pub fn encode(&self, v: f32) -> u8 {
        // NaN, zero and negatives encode as 0 (as the clamp does).
        if v.is_nan() || v <= 0.0 {
            return 0;
        }
        if v >= 1.0 {
            return 255;
        }
        let mut k = self.block_start[(v.to_bits() >> 16) as usize] as usize;
        // Without a data-dependent branch (the loop count is the table's):
        // past 255 the threshold is infinite, so k stays at 255.
        for _ in 0..self.steps {
            k += usize::from(v >= self.threshold[k + 1]);
        }
        k as u8
    }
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

    /// The table agrees with the formula on a sample of the floats: every
    /// 61st bit pattern in [0, 1], 256 patterns either side of every
    /// threshold, and the special values.
    #[test]
    fn srgb_table_matches_the_formula() {
        let table = Srgb8Table::get();
        let check = |v: f32| assert_eq!(table.encode(v), linear_to_srgb8(v), "{v:e} ({:#x})", v.to_bits());
        for bits in (0..=ONE_BITS).step_by(61) {
            check(f32::from_bits(bits));
        }
        for t in &table.threshold[1..256] {
            for d in 0..256 {
                check(f32::from_bits(t.to_bits() + d));
                check(f32::from_bits(t.to_bits().saturating_sub(d)));
            }
        }
        for v in [
            f32::NAN,
            -0.0,
            f32::NEG_INFINITY,
            f32::INFINITY,
            1.0,
            1.5,
            -1e-30,
            f32::MIN_POSITIVE,
        ] {
            check(v);
        }
        // Every byte is reached.
        assert!(table.threshold.windows(2).all(|w| w[0] < w[1]));
    }

    /// Every float in [0, 1]: the formula is non-decreasing and the table
    /// equals it (about 10 s in release on two cores).
    #[test]
    #[ignore]
    fn srgb_table_matches_the_formula_on_every_float() {
        use rayon::prelude::*;
        let table = Srgb8Table::get();
        let blocks = ONE_BITS >> 16;
        (0..=blocks).into_par_iter().for_each(|b| {
            let mut last = linear_to_srgb8(f32::from_bits((b << 16).saturating_sub(1)));
            for bits in (b << 16)..=((b << 16) | 0xffff).min(ONE_BITS) {
                let v = f32::from_bits(bits);
                let direct = linear_to_srgb8(v);
                assert!(direct >= last, "not monotone at {bits:#x}");
                assert_eq!(table.encode(v), direct, "{bits:#x}");
                last = direct;
            }
        });
    }
}
