//! Deterministic, portable randomness.
//!
//! Two kinds of randomness, both independent of thread count, platform and
//! crate versions of `rand`:
//! - [`Rng`]: a seeded ChaCha8 stream for sampling scenes, cameras and noise.
//!   Floats are made from the raw 64-bit output with our own conversion, so
//!   a `rand` upgrade cannot change a dataset.
//! - [`sample_hash`]: a counter-based hash of (seed, view, pixel, sample) for
//!   per-pixel jitter. It is a pure function of its inputs, so pixels can be
//!   rendered in any order, and the WGSL shaders compute the same values.
//!
//! Seeds for sub-streams come from [`derive_seed`], so that e.g. adding a
//! view never changes the objects of a scene.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng as _, SeedableRng};

/// SplitMix64 finaliser: a bijective 64-bit mixer.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a over the bytes of a tag, so that streams are named, not numbered.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// Seed of the sub-stream `tag`/`index` of `parent`.
pub fn derive_seed(parent: u64, tag: &str, index: u64) -> u64 {
    mix64(mix64(parent ^ fnv1a64(tag.as_bytes())) ^ mix64(index.wrapping_add(0x5851_F42D_4C95_7F2D)))
}

/// A seeded random stream with portable float conversion.
#[derive(Clone, Debug)]
pub struct Rng(ChaCha8Rng);

impl Rng {
    /// A stream seeded by `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(ChaCha8Rng::seed_from_u64(seed))
    }

    /// A stream for `tag`/`index` derived from `seed`.
    pub fn derived(seed: u64, tag: &str, index: u64) -> Self {
        Rng::new(derive_seed(seed, tag, index))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi) (or exactly `lo` when `hi == lo`).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in [lo, hi) as f32.
    pub fn uniform_f32(&mut self, lo: f32, hi: f32) -> f32 {
        self.uniform(f64::from(lo), f64::from(hi)) as f32
    }

    /// Uniform integer in [0, n), unbiased (rejection sampling). `n` must be > 0.
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "Rng::below(0)");
        let zone = u64::MAX - (u64::MAX % n);
        loop {
            let x = self.next_u64();
            if x < zone {
                return x % n;
            }
        }
    }

    /// Uniform integer in [lo, hi] (inclusive).
    pub fn range_inclusive(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.below(hi - lo + 1)
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// A uniformly chosen element.
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len() as u64) as usize]
    }

    /// Standard normal deviate (Box–Muller, one value per call).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit(); // (0, 1]
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    }
}

/// PCG-style 32-bit integer hash (Jarzynski & Olano 2020), cheap in WGSL too.
#[inline(always)]
pub fn pcg_hash(input: u32) -> u32 {
    let state = input.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28).wrapping_add(4))) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Counter-based random u32 for (seed, view, pixel, sample); order independent.
#[inline(always)]
pub fn sample_hash(seed: u32, view: u32, pixel: u32, sample: u32) -> u32 {
    let mut h = pcg_hash(seed ^ 0x6A09_E667);
    h = pcg_hash(h ^ view);
    h = pcg_hash(h ^ pixel);
    pcg_hash(h ^ sample)
}

/// Maps a u32 to [0, 1) using its top 24 bits (exact in f32).
#[inline(always)]
pub fn unit_f32(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::new(7).next_u64()).collect();
        assert!(a.iter().all(|&x| x == a[0]));
        let mut r1 = Rng::derived(7, "scene", 0);
        let mut r2 = Rng::derived(7, "scene", 1);
        let mut r3 = Rng::derived(7, "views", 0);
        let (x1, x2, x3) = (r1.next_u64(), r2.next_u64(), r3.next_u64());
        assert!(x1 != x2 && x1 != x3 && x2 != x3);
    }

    #[test]
    fn uniform_ranges_and_moments() {
        let mut r = Rng::new(1);
        let n = 20_000;
        let mut sum = 0.0;
        let mut sum_sq = 0.0;
        for _ in 0..n {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
            let k = r.below(3);
            assert!(k < 3);
            let g = r.normal();
            sum += g;
            sum_sq += g * g;
        }
        let mean = sum / n as f64;
        let var = sum_sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.03, "normal mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "normal variance {var}");
    }

    #[test]
    fn sample_hash_is_spread() {
        let mut buckets = [0u32; 16];
        for p in 0..16_000u32 {
            buckets[(unit_f32(sample_hash(3, 1, p, 0)) * 16.0) as usize] += 1;
        }
        for b in buckets {
            assert!((800..1200).contains(&b), "bucket {b}");
        }
        assert_ne!(sample_hash(1, 0, 0, 0), sample_hash(2, 0, 0, 0));
        assert_ne!(sample_hash(1, 0, 0, 0), sample_hash(1, 0, 0, 1));
    }
}
