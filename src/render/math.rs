//! Transcendental functions of the path integrator, its lights and BSDF,
//! the film and the depth sensors, from the pure-Rust `libm` crate (a port
//! of musl's), so that the same seed gives the same bits on every CPU.
//!
//! Why not `f32::sin` and friends: they call the system libm, and glibc
//! picks FMA variants of them at run time, which round differently now and
//! then. Measured here (glibc 2.36, 20 M arguments each, FMA variants
//! against `GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA`): `cosf` differed on
//! 4; in f64, `sin` on 7,171, `cos` 6,821, `atan2` 2,330, `acos` 2,460,
//! `log` 234. Shards of one dataset run on different nodes.
//!
//! The direct integrator's wood texture and the scene sampling still call
//! the system libm (changing them would change every default output); see
//! the note in docs/conventions.md.

/// sin(x).
#[inline(always)]
pub fn sin(x: f32) -> f32 {
    libm::sinf(x)
}

/// cos(x).
#[inline(always)]
pub fn cos(x: f32) -> f32 {
    libm::cosf(x)
}

/// (sin(x), cos(x)).
#[inline(always)]
pub fn sin_cos(x: f32) -> (f32, f32) {
    libm::sincosf(x)
}

/// The angle of (x, y) from +x, in (-pi, pi].
#[inline(always)]
pub fn atan2(y: f32, x: f32) -> f32 {
    libm::atan2f(y, x)
}

/// acos(x).
#[inline(always)]
pub fn acos(x: f32) -> f32 {
    libm::acosf(x)
}

/// The natural logarithm.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    libm::logf(x)
}

/// x^y in f64.
#[inline(always)]
pub fn pow(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}

#[cfg(test)]
mod tests {
    /// The portable functions agree with the system's to an ulp or two
    /// (they are not expected to agree bit for bit).
    #[test]
    fn they_agree_with_the_system_libm() {
        for i in 0..10_000 {
            let x = (i as f32 - 5000.0) * 0.00137;
            let ulps = |a: f32, b: f32| (a - b).abs() / (f32::EPSILON * b.abs().max(1e-3));
            assert!(ulps(super::sin(x), x.sin()) <= 2.0, "sin {x}");
            assert!(ulps(super::cos(x), x.cos()) <= 2.0, "cos {x}");
            let (s, c) = super::sin_cos(x);
            assert_eq!((s, c), (super::sin(x), super::cos(x)));
            assert!(ulps(super::atan2(x, 0.7), x.atan2(0.7)) <= 2.0, "atan2 {x}");
            let u = (x * 0.1).clamp(-1.0, 1.0);
            assert!(ulps(super::acos(u), u.acos()) <= 2.0, "acos {u}");
            let l = x.abs() + 1e-3;
            assert!(ulps(super::ln(l), l.ln()) <= 2.0, "ln {l}");
        }
        assert_eq!(super::pow(2.0, 3.0), 8.0);
    }
}
