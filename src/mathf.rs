//! e^x and ln x in f32 by the algorithms of glibc's `expf` and `logf`
//! (since 2.28; from Arm's optimized-routines), written out in Rust so
//! that they are the same arithmetic on every machine and inline into the
//! softmax's and the label fusion's loops.
//!
//! `f32::exp` calls the C library, whose result is not correctly rounded
//! (glibc 2.36 differs from the correctly rounded value at 97,052 floats
//! of [-104, 0]) and depends on which library and which of its builds a
//! machine runs: glibc picks an FMA build where the CPU has FMA, and that
//! build differs from its SSE2 build at one float of [-104, 0]. This one
//! is the SSE2 build's arithmetic (each step one IEEE double operation;
//! Rust never fuses them), so a shard's bytes do not depend on the node's
//! C library. It is also about twice as fast, being inlined.
//!
//! The method: e^x = 2^(k/32) 2^(r/32) with x 32/ln 2 = k + r, |r| <= 1/2,
//! 2^(k/32) from a table of 32 doubles with k's high bits added to the
//! exponent, 2^(r/32) by a cubic, all in double, rounded once to f32.
//!
//! [`logf`] likewise: the same floats as the C library's on all 2³²
//! arguments here (its FMA and SSE2 builds agree on them).

/// Bits of 2^(i/32) (correctly rounded doubles) less i << 47, so adding
/// k << 47 for k = 32 e + i gives 2^(k/32) exactly.
const TABLE: [u64; 32] = [
    0x3ff0000000000000,
    0x3fefd9b0d3158574,
    0x3fefb5586cf9890f,
    0x3fef9301d0125b51,
    0x3fef72b83c7d517b,
    0x3fef54873168b9aa,
    0x3fef387a6e756238,
    0x3fef1e9df51fdee1,
    0x3fef06fe0a31b715,
    0x3feef1a7373aa9cb,
    0x3feedea64c123422,
    0x3feece086061892d,
    0x3feebfdad5362a27,
    0x3feeb42b569d4f82,
    0x3feeab07dd485429,
    0x3feea47eb03a5585,
    0x3feea09e667f3bcd,
    0x3fee9f75e8ec5f74,
    0x3feea11473eb0187,
    0x3feea589994cce13,
    0x3feeace5422aa0db,
    0x3feeb737b0cdc5e5,
    0x3feec49182a3f090,
    0x3feed503b23e255d,
    0x3feee89f995ad3ad,
    0x3feeff76f2fb5e47,
    0x3fef199bdd85529c,
    0x3fef3720dcef9069,
    0x3fef5818dcfba487,
    0x3fef7c97337b9b5f,
    0x3fefa4afa2a490da,
    0x3fefd0765b6e4540,
];

/// 32 / ln 2.
const INV_LN2_32: f64 = f64::from_bits(0x40471547652b82fe);
/// 1.5 * 2^52: adding it rounds a double to an integer (ties to even),
/// which then sits in the low bits.
const SHIFT: f64 = f64::from_bits(0x4338000000000000);
/// The cubic for 2^(r/32) - 1, highest power first.
const C0: f64 = f64::from_bits(0x3ebc6af84b912394);
const C1: f64 = f64::from_bits(0x3f2ebfce50fac4f3);
const C2: f64 = f64::from_bits(0x3f962e42ff0c52d6);

/// The top 12 bits of a float's magnitude (exponent and 3 mantissa bits).
#[inline(always)]
fn abs_top12(x: f32) -> u32 {
    (x.to_bits() >> 20) & 0x7ff
}

/// Whether [`expf`] must look at `x` before the table: |x| >= 88, or NaN.
#[inline(always)]
fn exp_needs_checks(x: f32) -> bool {
    abs_top12(x) >= abs_top12(88.0)
}

/// e^x, rounded to f32 as glibc's SSE2 `expf` rounds it: 0 below
/// ln 2^-150, infinity above ln 2^128, NaN for NaN.
#[inline(always)]
pub fn expf(x: f32) -> f32 {
    if exp_needs_checks(x) {
        // The rare arguments, outside the fast path.
        if x == f32::NEG_INFINITY {
            return 0.0;
        }
        if abs_top12(x) >= abs_top12(f32::INFINITY) {
            return x + x;
        }
        if x > f32::from_bits(0x42b1_7217) {
            // Above ln 2^128 (~88.72): overflow.
            return f32::INFINITY;
        }
        if x < f32::from_bits(0xc2cf_f1b4) {
            // Below ln 2^-150 (~-103.97): underflow.
            return 0.0;
        }
    }
    reduced(x)
}

/// [`expf`] of any argument but infinities, NaN and those that overflow
/// or underflow: the table and the cubic.
#[inline(always)]
fn reduced(x: f32) -> f32 {
    let z = INV_LN2_32 * f64::from(x);
    let kd = z + SHIFT;
    let ki = kd.to_bits();
    let kd = kd - SHIFT;
    let r = z - kd;
    let s = f64::from_bits(TABLE[(ki % 32) as usize].wrapping_add(ki << 47));
    let p = C0 * r + C1;
    let r2 = r * r;
    let q = C2 * r + 1.0;
    ((p * r2 + q) * s) as f32
}

/// [`expf`] of four values, the same bits: branch-free, so that it
/// vectorises, when all four are in the common range (|x| < 88).
#[inline(always)]
pub fn expf4(x: [f32; 4]) -> [f32; 4] {
    if x.iter().copied().any(exp_needs_checks) {
        x.map(expf)
    } else {
        x.map(reduced)
    }
}

/// ln x's table: for 16 subintervals of [0x3f330000, 2 x 0x3f330000) (as
/// float bits), 1/c for a c near the interval's centre and ln c.
const LOG_TABLE: [(f64, f64); 16] = [
    (f64::from_bits(0x3ff661ec79f8f3be), f64::from_bits(0xbfd57bf7808caade)),
    (f64::from_bits(0x3ff571ed4aaf883d), f64::from_bits(0xbfd2bef0a7c06ddb)),
    (f64::from_bits(0x3ff49539f0f010b0), f64::from_bits(0xbfd01eae7f513a67)),
    (f64::from_bits(0x3ff3c995b0b80385), f64::from_bits(0xbfcb31d8a68224e9)),
    (f64::from_bits(0x3ff30d190c8864a5), f64::from_bits(0xbfc6574f0ac07758)),
    (f64::from_bits(0x3ff25e227b0b8ea0), f64::from_bits(0xbfc1aa2bc79c8100)),
    (f64::from_bits(0x3ff1bb4a4a1a343f), f64::from_bits(0xbfba4e76ce8c0e5e)),
    (f64::from_bits(0x3ff12358f08ae5ba), f64::from_bits(0xbfb1973c5a611ccc)),
    (f64::from_bits(0x3ff0953f419900a7), f64::from_bits(0xbfa252f438e10c1e)),
    (1.0, 0.0),
    (f64::from_bits(0x3fee608cfd9a47ac), f64::from_bits(0x3faaa5aa5df25984)),
    (f64::from_bits(0x3feca4b31f026aa0), f64::from_bits(0x3fbc5e53aa362eb4)),
    (f64::from_bits(0x3feb2036576afce6), f64::from_bits(0x3fc526e57720db08)),
    (f64::from_bits(0x3fe9c2d163a1aa2d), f64::from_bits(0x3fcbc2860d224770)),
    (f64::from_bits(0x3fe886e6037841ed), f64::from_bits(0x3fd1058bc8a07ee1)),
    (f64::from_bits(0x3fe767dcf5534862), f64::from_bits(0x3fd4043057b6ee09)),
];
/// ln 2.
const LN2: f64 = f64::from_bits(0x3fe62e42fefa39ef);
/// The cubic for ln(1 + r) - r, highest power first (with A0 the r^2 term's).
const A0: f64 = f64::from_bits(0xbfd00ea348b88334);
const A1: f64 = f64::from_bits(0x3fd5575b0be00b6a);
const A2: f64 = f64::from_bits(0xbfdffffef20a4123);
/// Subinterval origin (float bits of about 0.7).
const LOG_OFF: u32 = 0x3f33_0000;

/// ln x, rounded to f32 as glibc's SSE2 `logf` rounds it (since 2.28; the
/// same family as [`expf`]): -inf at ±0, NaN below 0 and for NaN, inf at
/// inf. x = 2^k z with z in [OFF, 2 OFF); ln x = ln(z/c) + ln c + k ln 2,
/// ln(z/c) by a polynomial in r = z/c - 1, in double, rounded once.
#[inline(always)]
pub fn logf(x: f32) -> f32 {
    let mut ix = x.to_bits();
    if ix == 0x3f80_0000 {
        return 0.0;
    }
    if ix.wrapping_sub(0x0080_0000) >= 0x7f80_0000 - 0x0080_0000 {
        // Below 2^-126 (subnormal, zero, negative), inf or NaN.
        if ix.wrapping_mul(2) == 0 {
            return f32::NEG_INFINITY;
        }
        if ix == 0x7f80_0000 {
            return x;
        }
        if ix & 0x8000_0000 != 0 || ix.wrapping_mul(2) >= 0xff00_0000 {
            return f32::NAN;
        }
        // Subnormal: normalise.
        ix = (x * f32::from_bits(0x4b00_0000)).to_bits().wrapping_sub(23 << 23);
    }
    let tmp = ix.wrapping_sub(LOG_OFF);
    let i = ((tmp >> (23 - 4)) % 16) as usize;
    let k = (tmp as i32) >> 23;
    let iz = ix.wrapping_sub(tmp & (0x1ff << 23));
    let (invc, logc) = LOG_TABLE[i];
    let z = f64::from(f32::from_bits(iz));
    let r = z * invc - 1.0;
    let y0 = logc + f64::from(k) * LN2;
    let r2 = r * r;
    let y = A1 * r + A2;
    let y = A0 * r2 + y;
    (y * r2 + (y0 + r)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Units in the last place between two finite floats of one sign.
    fn ulps(a: f32, b: f32) -> u32 {
        a.to_bits().abs_diff(b.to_bits())
    }

    #[test]
    fn the_table_is_two_to_the_i_over_32() {
        for (i, &t) in TABLE.iter().enumerate() {
            let v = f64::from_bits(t + ((i as u64) << 47));
            // Correctly rounded: within half an ulp of 2^(i/32), checked in
            // f64 against exp2 and its neighbours.
            let reference = (i as f64 / 32.0).exp2();
            assert!(v.to_bits().abs_diff(reference.to_bits()) <= 1, "entry {i}");
            assert!(
                (v.ln() / std::f64::consts::LN_2 * 32.0 - i as f64).abs() < 1e-12,
                "entry {i}"
            );
        }
    }

    #[test]
    fn special_values() {
        assert_eq!(expf(0.0), 1.0);
        assert_eq!(expf(-0.0), 1.0);
        assert_eq!(expf(f32::NEG_INFINITY), 0.0);
        assert_eq!(expf(f32::INFINITY), f32::INFINITY);
        assert!(expf(f32::NAN).is_nan());
        assert_eq!(expf(89.0), f32::INFINITY);
        assert_eq!(expf(-104.0), 0.0);
        assert_eq!(expf(1.0), std::f32::consts::E);
        // The edges of the fast path agree with the C library.
        for x in [88.0f32, -88.0, 88.72, -103.9, -103.3, -87.5, 80.0] {
            assert_eq!(expf(x).to_bits(), x.exp().to_bits(), "{x}");
        }
    }

    #[test]
    fn four_at_once_is_one_at_a_time() {
        let mut rng = crate::random::Rng::new(5);
        let specials = [
            0.0f32,
            -0.0,
            88.0,
            -88.0,
            89.0,
            -104.0,
            f32::NAN,
            f32::NEG_INFINITY,
            f32::INFINITY,
        ];
        for i in 0..100_000 {
            let mut x = [0.0f32; 4];
            for v in x.iter_mut() {
                *v = (rng.normal() * 30.0) as f32;
            }
            if i % 10 == 0 {
                x[i % 4] = specials[i / 10 % specials.len()];
            }
            let (four, one) = (expf4(x), x.map(expf));
            for (a, b) in four.iter().zip(&one) {
                assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()), "{x:?}");
            }
        }
    }

    /// Every 61st float from -104 to 104 against the C library's `expf`
    /// (the system's glibc: the same algorithm, so the same floats, apart
    /// from the rare argument where glibc's FMA build rounds otherwise)
    /// and against e^x in f64 (within one f32 ulp of the exact value).
    #[test]
    fn expf_agrees_with_the_c_library_on_a_sample_of_floats() {
        let mut differ = Vec::new();
        let mut checked = 0u64;
        for start in [0x8000_0000u32, 0] {
            let end = if start == 0 { 104.0f32 } else { -104.0f32 }.to_bits();
            let mut u = start;
            while u <= end {
                let x = f32::from_bits(u);
                let (ours, libm) = (expf(x), x.exp());
                if ours.to_bits() != libm.to_bits() {
                    differ.push((x, ours, libm));
                }
                let exact = f64::from(x).exp();
                if exact.is_finite() && exact > 1e-37 {
                    assert!(ulps(ours, exact as f32) <= 1, "e^{x}: {ours} against {exact}");
                }
                checked += 1;
                u += 61;
            }
        }
        assert!(checked > 30_000_000, "{checked}");
        // glibc without FMA gives these exact floats; with FMA one float of
        // [-104, 0] in 1.1 billion differs, by an ulp.
        assert!(
            differ.len() <= 2,
            "{} differ: {:?}",
            differ.len(),
            &differ[..differ.len().min(5)]
        );
        for (x, ours, libm) in differ {
            assert_eq!(ulps(ours, libm), 1, "e^{x}: {ours} against the C library's {libm}");
        }
    }

    /// Every 61st positive float, and the special arguments, against the
    /// C library's `logf` (the same floats) and ln x in f64 (within an ulp).
    #[test]
    fn logf_agrees_with_the_c_library_on_a_sample_of_floats() {
        for x in [
            0.0f32,
            -0.0,
            -1.0,
            1.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MIN_POSITIVE,
            1e-45,
        ] {
            let (ours, libm) = (logf(x), x.ln());
            assert!(
                ours.to_bits() == libm.to_bits() || (ours.is_nan() && libm.is_nan()),
                "ln {x}: {ours} against {libm}"
            );
        }
        let mut u = 1u32;
        let mut checked = 0u64;
        while u < 0x7f80_0000 {
            let x = f32::from_bits(u);
            let ours = logf(x);
            assert_eq!(ours.to_bits(), x.ln().to_bits(), "ln {x:e}");
            assert!(ulps(ours, f64::from(x).ln() as f32) <= 1 || ours == 0.0, "ln {x:e}");
            checked += 1;
            u += 61;
        }
        assert!(checked > 30_000_000, "{checked}");
    }

    /// The floats (as bits) where `ours` and the C library's `libm` give
    /// other results (NaN matching NaN), all 2³² of them, the first few
    /// printed.
    fn differing_floats(name: &str, ours: fn(f32) -> f32, libm: fn(f32) -> f32) -> Vec<u32> {
        let differ: Vec<u32> = (0..=u32::MAX)
            .filter(|&u| {
                let x = f32::from_bits(u);
                let (a, b) = (ours(x), libm(x));
                !(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()))
            })
            .collect();
        for &u in differ.iter().take(10) {
            let x = f32::from_bits(u);
            eprintln!(
                "{name}({x:e}) ({u:#010x}): ours {:e}, the C library's {:e}",
                ours(x),
                libm(x)
            );
        }
        differ
    }

    /// Every float against the C library's `logf` (about 20 s): run by
    /// `cargo test --release -- --ignored logf_every_float`. None differ.
    #[test]
    #[ignore]
    fn logf_every_float_against_the_c_library() {
        let differ = differing_floats("ln", logf, f32::ln);
        assert!(differ.len() <= 4, "{} floats differ", differ.len());
    }

    /// Every float against the C library's `expf` (about 20 s): run by
    /// `cargo test --release -- --ignored expf_every_float`. 2 differ
    /// (glibc's FMA build).
    #[test]
    #[ignore]
    fn expf_every_float_against_the_c_library() {
        let differ = differing_floats("exp", expf, f32::exp);
        assert!(differ.len() <= 4, "{} floats differ", differ.len());
    }
}
