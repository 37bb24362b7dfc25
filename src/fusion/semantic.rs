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

/// g_bar for every class in f32: the arithmetic of [`likelihood`] on the
/// hot path, floored at [`LIKELIHOOD_FLOOR`].
#[inline(always)]
fn likelihood_f32(m: &[f32; NUM_CLASSES], d: f32, alpha: f32) -> [f32; NUM_CLASSES] {
    let c = NUM_CLASSES as f32;
    let (a, b) = ((c - 1.0) / c, 1.0 / c);
    let e = (-alpha * d).exp();
    let same = e * a + b;
    let other = (1.0 - e * a - b) / (c - 1.0);
    let total: f32 = m.iter().sum();
    let floor = LIKELIHOOD_FLOOR as f32;
    m.map(|mv| (same * mv + other * (total - mv)).max(floor))
}

/// Multiplies a log-distribution by the likelihood of one measurement.
#[inline(always)]
pub fn accumulate(log_p: &mut [f32; NUM_CLASSES], m: &[f32; NUM_CLASSES], d: f32, alpha: f32) {
    for (lp, g) in log_p.iter_mut().zip(likelihood_f32(m, d, alpha)) {
        *lp += g.ln();
    }
}

/// The product of one frame's likelihoods at one vertex, kept linear (f64)
/// so that a vertex pays C logarithms per frame rather than C per pixel:
/// log P += sum_u ln g_bar_u = ln prod_u g_bar_u. The product is folded
/// into the log-distribution before it could underflow, so the result is
/// the seed's sum of logarithms up to rounding, however many pixels the
/// vertex gets.
#[derive(Clone, Copy, Debug)]
pub struct FrameLikelihood {
    product: [f64; NUM_CLASSES],
}

impl Default for FrameLikelihood {
    fn default() -> Self {
        FrameLikelihood {
            product: [1.0; NUM_CLASSES],
        }
    }
}

/// Below this an entry is folded into the log-distribution; 1e-12^20 is
/// still far above f64's smallest normal number.
const FOLD_BELOW: f64 = 1e-240;

impl FrameLikelihood {
    /// Multiplies in one measurement's likelihood; folds into `log_p` when
    /// the product gets small.
    #[inline(always)]
    pub fn multiply(&mut self, log_p: &mut [f32; NUM_CLASSES], m: &[f32; NUM_CLASSES], d: f32, alpha: f32) {
        let g = likelihood_f32(m, d, alpha);
        let mut min = f64::INFINITY;
        for (p, gv) in self.product.iter_mut().zip(g) {
            *p *= f64::from(gv);
            min = min.min(*p);
        }
        if min < FOLD_BELOW {
            self.fold_into(log_p);
        }
    }

    /// Adds the product's logarithm to `log_p` and resets it.
    #[inline(always)]
    pub fn fold_into(&mut self, log_p: &mut [f32; NUM_CLASSES]) {
        for (lp, p) in log_p.iter_mut().zip(self.product) {
            *lp += p.ln() as f32;
        }
        self.product = [1.0; NUM_CLASSES];
    }
}

/// Normalises a log-distribution (log-sum-exp).
#[inline(always)]
pub fn normalize(log_p: &mut [f32; NUM_CLASSES]) {
    let max = log_p.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = log_p.iter().map(|&l| (l - max).exp()).sum();
    let log_z = max + sum.ln();
    for l in log_p.iter_mut() {
        *l -= log_z;
    }
}

/// Linear probabilities of a normalised log-distribution.
pub fn probabilities(log_p: &[f32; NUM_CLASSES]) -> [f32; NUM_CLASSES] {
    log_p.map(f32::exp)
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

        let mut lp = uniform_log_prior();
        accumulate(&mut lp, &m1, d1 as f32, alpha as f32);
        accumulate(&mut lp, &m2, d2 as f32, alpha as f32);
        normalize(&mut lp);
        let p = probabilities(&lp);
        for v in 0..4 {
            assert!(
                (f64::from(p[v]) - expect[v]).abs() < 1e-6,
                "class {v}: {} vs {}",
                p[v],
                expect[v]
            );
        }
        assert_eq!(argmax(&lp), 1);
    }

    /// The per-frame linear product equals the per-pixel sum of logarithms,
    /// also across folds (hundreds of floored one-hot measurements).
    #[test]
    fn frame_product_equals_sum_of_logs() {
        let mut rng = crate::random::Rng::new(7);
        for (count, one_hot) in [(5usize, false), (40, false), (300, true)] {
            let (mut by_log, mut by_product) = (uniform_log_prior(), uniform_log_prior());
            let mut frame = FrameLikelihood::default();
            for _ in 0..count {
                let mut m = [0f32; 4];
                if one_hot {
                    m[rng.below(4) as usize] = 1.0;
                } else {
                    m = std::array::from_fn(|_| rng.uniform_f32(0.0, 1.0));
                }
                let d = rng.uniform_f32(0.0, 0.01);
                accumulate(&mut by_log, &m, d, 1.0);
                frame.multiply(&mut by_product, &m, d, 1.0);
            }
            frame.fold_into(&mut by_product);
            normalize(&mut by_log);
            normalize(&mut by_product);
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
