//! Bayesian per-vertex label fusion, exactly as the seed paper writes it.
//!
//! A vertex holds log P(v | M^t) over the C classes. A pixel u whose
//! measurement lands on a face adjacent to the vertex, at Euclidean
//! distance d from it, with network output m_u (a distribution over
//! classes), multiplies the vertex's distribution by
//!
//! ```text
//! g_bar(v) = sum_c g(c, v, d) m_u(c),
//! g(c, v, d) = exp(-alpha d) a + b                 if c == v
//!            = (1 - exp(-alpha d) a - b) / (C - 1)  otherwise,
//! a = (C - 1) / C,  b = 1 / C,
//! ```
//!
//! floored at [`LIKELIHOOD_FLOOR`] before the log. The posterior is
//! normalised after each frame (only the vertices the frame touched).

use crate::classes::NUM_CLASSES;
use crate::mathf::{expf, logf};

/// Likelihoods are floored here before taking the log, so one-hot inputs
/// with alpha = 0 or d = 0 never produce -inf or NaN.
pub const LIKELIHOOD_FLOOR: f64 = 1e-12;

/// log(1 / C): the uniform prior.
pub fn uniform_log_prior() -> [f32; NUM_CLASSES] {
    [-(NUM_CLASSES as f32).ln(); NUM_CLASSES]
}

/// g(c, v, d) for c == v (`same`) and c != v (`other`).
#[inline(always)]
pub fn decay(d: f64, alpha: f64) -> (f64, f64) {
    let c = NUM_CLASSES as f64;
    let (a, b) = ((c - 1.0) / c, 1.0 / c);
    let e = (-alpha * d).exp();
    let same = e * a + b;
    let other = (1.0 - e * a - b) / (c - 1.0);
    (same, other)
}

/// g_bar(m, v, d) for every class v.
#[inline(always)]
pub fn likelihood(m: &[f32; NUM_CLASSES], d: f64, alpha: f64) -> [f64; NUM_CLASSES] {
    let (same, other) = decay(d, alpha);
    let total: f64 = m.iter().map(|&x| f64::from(x)).sum();
    // sum_c g(c, v, d) m(c) = same m(v) + other (sum m - m(v)).
    let mut out = [0.0; NUM_CLASSES];
    for (v, o) in out.iter_mut().enumerate() {
        let mv = f64::from(m[v]);
        *o = (same * mv + other * (total - mv)).max(LIKELIHOOD_FLOOR);
    }
    out
}

/// g_bar for every class in f32 given the decay e = exp(-alpha d): the
/// arithmetic of [`likelihood`] on the hot path, floored at
/// [`LIKELIHOOD_FLOOR`].
#[inline(always)]
pub fn likelihood_from_decay(m: &[f32; NUM_CLASSES], e: f32) -> [f32; NUM_CLASSES] {
    let c = NUM_CLASSES as f32;
    let (a, b) = ((c - 1.0) / c, 1.0 / c);
    let same = e * a + b;
    let other = (1.0 - same) * (1.0 / (c - 1.0));
    // same m(v) + other (sum m - m(v)), as one multiply-add per class.
    let (base, slope) = (other * m.iter().sum::<f32>(), same - other);
    let floor = LIKELIHOOD_FLOOR as f32;
    m.map(|mv| (base + slope * mv).max(floor))
}

#[inline(always)]
fn likelihood_f32(m: &[f32; NUM_CLASSES], d: f32, alpha: f32) -> [f32; NUM_CLASSES] {
    likelihood_from_decay(m, exp_f32(-alpha * d))
}

/// Multiplies a log-distribution by the likelihood of one measurement.
#[inline(always)]
pub fn accumulate(log_p: &mut [f32; NUM_CLASSES], m: &[f32; NUM_CLASSES], d: f32, alpha: f32) {
    for (lp, g) in log_p.iter_mut().zip(likelihood_f32(m, d, alpha)) {
        *lp += g.ln();
    }
}

/// Below this a frame product is folded into the log-distribution: times
/// the smallest likelihood (1e-12) it stays a normal f32.
const FOLD_BELOW: f32 = 1e-20;

/// One vertex's label state: the log-posterior, and where this frame's
/// product of likelihoods for it is kept.
#[derive(Clone, Copy, Debug)]
pub struct LabelState {
    /// log P(v | M^t), normalised after every frame that touched the vertex.
    pub log_post: [f32; NUM_CLASSES],
    /// The frame `slot` belongs to (0: none).
    stamp: u32,
    /// Index of the vertex's [`FrameProduct`] in its stripe's list.
    slot: u32,
    /// Frames whose labels reached the vertex (the hybrid tempers their
    /// evidence by it: neighbouring frames are not independent).
    pub frames: u32,
}

impl Default for LabelState {
    fn default() -> Self {
        LabelState {
            log_post: uniform_log_prior(),
            stamp: 0,
            slot: 0,
            frames: 0,
        }
    }
}

impl LabelState {
    /// The slot of the vertex's product in frame `stamp`; `None` if the
    /// frame has not touched it yet, in which case it takes `next_slot`.
    #[inline(always)]
    pub fn slot(&mut self, stamp: u32, next_slot: usize) -> Option<usize> {
        if self.stamp == stamp {
            Some(self.slot as usize)
        } else {
            self.stamp = stamp;
            self.slot = next_slot as u32;
            None
        }
    }
}

/// The product of one frame's likelihoods at one vertex (kept in a compact
/// per-stripe list, so the map-sized state stays small).
///
/// The product is kept linear so that a vertex pays C logarithms per frame
/// rather than C per pixel: log P += sum_u ln g_bar_u = ln prod_u g_bar_u.
/// It is folded into the log-distribution before it could leave f32's
/// normal range, so the result is the seed's sum of logarithms up to
/// rounding, however many pixels the vertex gets.
#[derive(Clone, Copy, Debug)]
pub struct FrameProduct {
    /// The vertex (stripe-relative).
    pub vertex: u32,
    product: [f32; NUM_CLASSES],
}

impl FrameProduct {
    /// The product after the frame's first likelihood `g` at `vertex`.
    #[inline(always)]
    pub fn new(vertex: u32, g: [f32; NUM_CLASSES]) -> FrameProduct {
        FrameProduct { vertex, product: g }
    }

    /// Multiplies in one more likelihood; folds into `log_post` when the
    /// product gets small.
    #[inline(always)]
    pub fn multiply(&mut self, log_post: &mut [f32; NUM_CLASSES], g: [f32; NUM_CLASSES]) {
        let mut min = f32::INFINITY;
        for (p, gv) in self.product.iter_mut().zip(g) {
            *p *= gv;
            min = min.min(*p);
        }
        if min < FOLD_BELOW {
            for (lp, l) in log_post.iter_mut().zip(ln4_f32(self.product)) {
                *lp += l;
            }
            self.product = [1.0; NUM_CLASSES];
        }
    }

    /// Ends the frame: folds the product into `log_post` and normalises, in
    /// one step: with s = log_post - max(log_post) and Z = sum_c e^(s_c) P_c,
    /// log_post <- s + ln(P / Z) (the normalised log of e^s P). P >= 1e-32
    /// and e^(s_max) = 1, so P / Z stays within f32's normal range.
    #[inline(always)]
    pub fn finish(&self, log_post: &mut [f32; NUM_CLASSES]) {
        let max = log_post.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let shifted = log_post.map(|l| l - max);
        let weights = exp4_f32(shifted);
        let z: f32 = weights.iter().zip(self.product).map(|(w, p)| w * p).sum();
        let inv_z = 1.0 / z;
        let log_ratio = ln4_f32(self.product.map(|p| p * inv_z));
        for c in 0..NUM_CLASSES {
            log_post[c] = shifted[c] + log_ratio[c];
        }
    }
}

/// Fuses one frame's likelihoods into a single vertex (the engine's path,
/// for tests and one-off use).
pub fn fuse_frame(log_post: &mut [f32; NUM_CLASSES], measurements: &[([f32; NUM_CLASSES], f32)], alpha: f32) {
    let mut product: Option<FrameProduct> = None;
    for (m, d) in measurements {
        let g = likelihood_f32(m, *d, alpha);
        match &mut product {
            None => product = Some(FrameProduct::new(0, g)),
            Some(p) => p.multiply(log_post, g),
        }
    }
    if let Some(p) = product {
        p.finish(log_post);
    }
}

/// e^x in f32 for the hot loops: Cephes' expf (range reduction by ln 2 in
/// two parts, degree-7 polynomial), within 2 ulp of `f32::exp` over
/// [-87, 88], branch-free so that it vectorises. Inputs are clamped to
/// that range (NaN to its low end): the result is then 1.6e-38 rather
/// than 0 and never inf.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    // Not `clamp`: that keeps NaN, and NaN must not reach the bit tricks.
    #[allow(clippy::manual_clamp)]
    let x = x.max(-87.0).min(88.0);
    let t = x * std::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC;
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p =
        ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1) * r + 0.5;
    let y = p * r * r + r + 1.0;
    let k = t.to_bits() as i32 - MAGIC.to_bits() as i32;
    y * f32::from_bits(((k + 127) << 23) as u32)
}

/// [`exp_f32`] of four values at once (vectorised). When all four are
/// within 1/64 of 0 — distance decays are, d being millimetres — the Taylor
/// polynomial 1 + x + x^2/2 + x^3/6 is exact to f32 rounding (the next
/// term is below 3e-9 relative) and a third of the work.
#[inline(always)]
pub fn exp4_f32(x: [f32; 4]) -> [f32; 4] {
    const SMALL: f32 = 1.0 / 64.0;
    let mut out = [0.0; 4];
    if x.iter().fold(0.0f32, |m, v| m.max(v.abs())) <= SMALL {
        for i in 0..4 {
            out[i] = 1.0 + x[i] * (1.0 + x[i] * (0.5 + x[i] * (1.0 / 6.0)));
        }
    } else {
        for i in 0..4 {
            out[i] = exp_f32(x[i]);
        }
    }
    out
}

/// [`ln_f32`] of four values at once (vectorised).
#[inline(always)]
pub fn ln4_f32(x: [f32; 4]) -> [f32; 4] {
    let mut out = [0.0; 4];
    for i in 0..4 {
        out[i] = ln_f32(x[i]);
    }
    out
}

/// ln x in f32 for positive normal x (as the frame products are): exponent
/// and mantissa split, mantissa centred on 1 and the atanh series
/// ln m = 2 (s + s^3/3 + ... + s^9/9), s = (m - 1) / (m + 1); within 2 ulp
/// of `f32::ln`, branch-free.
#[inline(always)]
pub fn ln_f32(x: f32) -> f32 {
    let bits = x.to_bits();
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > std::f32::consts::SQRT_2;
    let m = if big { 0.5 * m } else { m };
    let e = ((bits >> 23) as i32 - 127 + i32::from(big)) as f32;
    let f = m - 1.0;
    let s = f / (2.0 + f);
    let s2 = s * s;
    let series = 2.0 * s * (1.0 + s2 * (1.0 / 3.0 + s2 * (0.2 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0)))));
    e * 0.693_359_4 + (series + e * -2.121_944_4e-4)
}

/// Normalises a log-distribution (log-sum-exp).
#[inline(always)]
pub fn normalize(log_p: &mut [f32; NUM_CLASSES]) {
    let max = log_p.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    // glibc's algorithms in Rust (crate::mathf): the same floats on any machine.
    let sum: f32 = log_p.iter().map(|&l| expf(l - max)).sum();
    let log_z = max + logf(sum);
    for l in log_p.iter_mut() {
        *l -= log_z;
    }
}

/// Linear probabilities of a normalised log-distribution.
pub fn probabilities(log_p: &[f32; NUM_CLASSES]) -> [f32; NUM_CLASSES] {
    log_p.map(expf)
}

/// Arg-max class (ties to the lowest id).
pub fn argmax(log_p: &[f32; NUM_CLASSES]) -> u8 {
    let mut best = 0;
    for c in 1..NUM_CLASSES {
        if log_p[c] > log_p[best] {
            best = c;
        }
    }
    best as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Test 4: two measurements on one vertex against values computed by hand.
    #[test]
    fn bayesian_update_matches_hand_computation() {
        let alpha = 1.0;
        // C = 4: a = 3/4, b = 1/4.
        let m1 = [0.1f32, 0.6, 0.2, 0.1];
        let m2 = [0.25f32, 0.25, 0.4, 0.1];
        let (d1, d2) = (0.5f64, 2.0f64);
        let hand = |m: &[f32; 4], d: f64| -> [f64; 4] {
            let e = (-alpha * d).exp();
            let same = e * 0.75 + 0.25;
            let other = (1.0 - e * 0.75 - 0.25) / 3.0;
            let mut g = [0.0; 4];
            for (v, gv) in g.iter_mut().enumerate() {
                for (c, mc) in m.iter().enumerate() {
                    *gv += if c == v { same } else { other } * f64::from(*mc);
                }
            }
            g
        };
        let (g1, g2) = (hand(&m1, d1), hand(&m2, d2));
        let unnorm: Vec<f64> = (0..4).map(|v| 0.25 * g1[v] * g2[v]).collect();
        let z: f64 = unnorm.iter().sum();
        let expect: Vec<f64> = unnorm.iter().map(|u| u / z).collect();
        let assert_matches = |lp: &[f32; 4]| {
            let p = probabilities(lp);
            for v in 0..4 {
                assert!(
                    (f64::from(p[v]) - expect[v]).abs() < 1e-6,
                    "class {v}: {} vs {}",
                    p[v],
                    expect[v]
                );
            }
        };

        let mut lp = uniform_log_prior();
        accumulate(&mut lp, &m1, d1 as f32, alpha as f32);
        accumulate(&mut lp, &m2, d2 as f32, alpha as f32);
        normalize(&mut lp);
        assert_matches(&lp);
        assert_eq!(argmax(&lp), 1);
        // The engine's path: one frame's product, folded and normalised.
        let mut lp = uniform_log_prior();
        fuse_frame(&mut lp, &[(m1, d1 as f32), (m2, d2 as f32)], alpha as f32);
        assert_matches(&lp);
    }

    /// The per-frame linear product equals the per-pixel sum of logarithms,
    /// also across folds (hundreds of floored one-hot measurements).
    #[test]
    fn frame_product_equals_sum_of_logs() {
        let mut rng = crate::random::Rng::new(7);
        for (count, one_hot) in [(5usize, false), (40, false), (300, true)] {
            let mut by_log = uniform_log_prior();
            let mut frame = Vec::new();
            for _ in 0..count {
                let mut m = [0f32; 4];
                if one_hot {
                    m[rng.below(4) as usize] = 1.0;
                } else {
                    m = std::array::from_fn(|_| rng.uniform_f32(0.0, 1.0));
                }
                let d = rng.uniform_f32(0.0, 0.01);
                accumulate(&mut by_log, &m, d, 1.0);
                frame.push((m, d));
            }
            let mut by_product = uniform_log_prior();
            fuse_frame(&mut by_product, &frame, 1.0);
            normalize(&mut by_log);
            for c in 0..4 {
                let (a, b) = (by_log[c], by_product[c]);
                assert!(a.is_finite() && b.is_finite());
                assert!(
                    (a - b).abs() <= 1e-4 * a.abs().max(1.0),
                    "{count} measurements, class {c}: {a} vs {b}"
                );
            }
        }
    }

    /// The hot-path exp and ln against the standard library's.
    #[test]
    fn fast_exp_and_ln_are_within_two_ulp() {
        let ulps = |a: f32, b: f32| (a.to_bits() as i64 - b.to_bits() as i64).abs();
        let mut x = -87.0f32;
        while x < 88.0 {
            assert!(
                ulps(exp_f32(x), x.exp()) <= 2,
                "exp({x}): {} vs {}",
                exp_f32(x),
                x.exp()
            );
            x += 0.000_37 * (1.0 + x.abs());
        }
        assert_eq!(exp_f32(0.0), 1.0);
        // Both paths of the four-wide version.
        let mut x = -0.02f32;
        while x < 0.02 {
            let quad = exp4_f32([x, 0.5 * x, -x, 0.0]);
            for (q, v) in quad.iter().zip([x, 0.5 * x, -x, 0.0]) {
                assert!(ulps(*q, v.exp()) <= 2, "exp4({v}): {q} vs {}", v.exp());
            }
            x += 1e-5;
        }
        assert!(exp_f32(f32::NEG_INFINITY) < 1e-37 && exp_f32(f32::NAN) < 1e-37);
        let mut x = f32::MIN_POSITIVE;
        while x < 1e38 {
            assert!(ulps(ln_f32(x), x.ln()) <= 2, "ln({x}): {} vs {}", ln_f32(x), x.ln());
            x *= 1.000_31;
        }
        for x in [
            1.0f32,
            1.0 + f32::EPSILON,
            1.0 - f32::EPSILON / 2.0,
            2.0,
            0.5,
            1e-12,
            1e-20,
        ] {
            assert!(ulps(ln_f32(x), x.ln()) <= 2, "ln({x}): {} vs {}", ln_f32(x), x.ln());
        }
    }

    #[test]
    fn far_measurements_carry_no_information_and_floors_hold() {
        let m = [0.0f32, 1.0, 0.0, 0.0];
        // alpha -> infinity (or d -> infinity): g is uniform, the posterior does not move.
        let mut lp = uniform_log_prior();
        accumulate(&mut lp, &m, 0.01, 1e9);
        normalize(&mut lp);
        for p in probabilities(&lp) {
            assert!((p - 0.25).abs() < 1e-6);
        }
        // One-hot at d = 0: likelihood 0 for the other classes, floored, finite.
        let mut lp = uniform_log_prior();
        for _ in 0..1000 {
            accumulate(&mut lp, &m, 0.0, 1.0);
            normalize(&mut lp);
        }
        assert!(lp.iter().all(|l| l.is_finite()), "{lp:?}");
        assert!((probabilities(&lp)[1] - 1.0).abs() < 1e-6);
        // alpha = 0: exp(0) = 1, same as d = 0.
        let g = likelihood(&m, 5.0, 0.0);
        assert_eq!(g, [LIKELIHOOD_FLOOR, 1.0, LIKELIHOOD_FLOOR, LIKELIHOOD_FLOOR]);
    }
}
