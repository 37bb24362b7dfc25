//! Log-linear pooling of a vertex's view-based posterior with the map
//! network's probabilities, the view evidence tempered by the frames behind
//! it: the hybrid's combination.
//!
//! ```text
//! log q(c) = a · L(c) / N^τ + w · ln max(m(c), 1e-12)     (then normalised)
//! ```
//!
//! L is the vertex's normalised view-based log-posterior, N the frames
//! whose labels reached it, m the map network's probabilities for it.
//! The seed's update multiplies every frame's likelihood as an independent
//! measurement, but neighbouring frames see nearly the same image, so a
//! vertex seen in hundreds of frames collects hundreds of nats that one map
//! pass cannot answer. τ = 0 keeps that product; τ = 1 averages it to one
//! effective view. The ratio w / a decides the labels, the size of a and w
//! the confidence (calibration). With w = 0 the labels are view-based;
//! with a = 0 they are the map network's.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::HeightMapFusion;
use super::semantic::{LIKELIHOOD_FLOOR, argmax, normalize};
use crate::classes::{NO_LABEL, NUM_CLASSES};
use crate::mathf::{expf, logf};

/// The pooling's weights.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pooling {
    /// a: the weight of the (tempered) view-based log-posterior.
    pub view_weight: f64,
    /// τ: the view evidence is divided by N^τ (N: the vertex's label frames).
    pub temper: f64,
    /// w: the weight of the map network's log-probabilities.
    pub map_weight: f64,
}

impl Pooling {
    /// The pooled normalised log-distribution of one vertex: `log_post` its
    /// view-based log-posterior from `frames` frames, `map` the map
    /// network's probabilities (all finite).
    pub fn log_pool(&self, log_post: &[f32; NUM_CLASSES], frames: u32, map: &[f32; NUM_CLASSES]) -> [f32; NUM_CLASSES] {
        // N^-τ through glibc's expf / logf (crate::mathf): the same floats on any machine.
        let view = self.view_weight as f32 * expf(-(self.temper as f32) * logf(frames.max(1) as f32));
        let w = self.map_weight as f32;
        let floor = LIKELIHOOD_FLOOR as f32;
        let mut q: [f32; NUM_CLASSES] = std::array::from_fn(|c| view * log_post[c] + w * logf(map[c].max(floor)));
        normalize(&mut q);
        q
    }
}

/// The pooled labels (`NO_LABEL` where unobserved or the pooled
/// distribution is uniform: no evidence) and probabilities (C,
/// rows, cols; NaN where unobserved) of a whole map; `map_probs` is (C,
/// rows, cols). An observed vertex without map probabilities (NaN) pools
/// its view evidence alone.
pub fn pool_map(fusion: &HeightMapFusion, map_probs: &[f32], pooling: &Pooling) -> (Vec<u8>, Vec<f32>) {
    let n = fusion.states().len();
    debug_assert_eq!(map_probs.len(), n * NUM_CLASSES);
    let pooled: Vec<Option<[f32; NUM_CLASSES]>> = (0..n)
        .into_par_iter()
        .map(|v| {
            if !fusion.states()[v].observed() {
                return None;
            }
            let m: [f32; NUM_CLASSES] = std::array::from_fn(|c| map_probs[c * n + v]);
            let m = if m.iter().all(|p| p.is_finite()) {
                m
            } else {
                [1.0; NUM_CLASSES]
            };
            Some(pooling.log_pool(fusion.log_posterior(v), fusion.label_frames(v), &m))
        })
        .collect();
    // Still uniform: no evidence reached the vertex (as view-based labels say).
    let label = |q: &[f32; NUM_CLASSES]| {
        if q.iter().all(|x| *x == q[0]) {
            NO_LABEL
        } else {
            argmax(q)
        }
    };
    let labels = pooled.iter().map(|q| q.as_ref().map_or(NO_LABEL, label)).collect();
    let mut probs = vec![f32::NAN; n * NUM_CLASSES];
    for (v, q) in pooled.iter().enumerate() {
        if let Some(q) = q {
            for (c, l) in q.iter().enumerate() {
                probs[c * n + v] = expf(*l);
            }
        }
    }
    (labels, probs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ln(p: [f32; NUM_CLASSES]) -> [f32; NUM_CLASSES] {
        p.map(f32::ln)
    }

    /// By hand: view posterior (0.7, 0.1, 0.1, 0.1) from 4 frames, map
    /// (0.2, 0.6, 0.1, 0.1), a = w = 1. Untempered, q ∝ p·m = (0.14, 0.06,
    /// 0.01, 0.01): class 0. Tempered by N^0.5 = 2, q ∝ sqrt(p)·m =
    /// (0.167332, 0.189737, 0.031623, 0.031623) / 0.420315: class 1.
    #[test]
    fn tempering_and_pooling_match_a_hand_computed_vertex() {
        let (view, map) = (ln([0.7, 0.1, 0.1, 0.1]), [0.2, 0.6, 0.1, 0.1]);
        let product = Pooling {
            view_weight: 1.0,
            temper: 0.0,
            map_weight: 1.0,
        };
        let q = product.log_pool(&view, 4, &map).map(f32::exp);
        for (got, want) in q.iter().zip([0.14, 0.06, 0.01, 0.01].map(|x| x / 0.22)) {
            assert!((got - want).abs() < 1e-5, "{q:?}");
        }
        let tempered = Pooling { temper: 0.5, ..product };
        let q = tempered.log_pool(&view, 4, &map).map(f32::exp);
        let want = [0.167_332, 0.189_737, 0.031_623, 0.031_623].map(|x| x / 0.420_315);
        for (got, want) in q.iter().zip(want) {
            assert!((got - want).abs() < 1e-5, "{q:?}");
        }
        assert_eq!(argmax(&tempered.log_pool(&view, 4, &map)), 1);
        assert_eq!(argmax(&product.log_pool(&view, 4, &map)), 0);
        // One frame: nothing to temper.
        assert_eq!(tempered.log_pool(&view, 1, &map), product.log_pool(&view, 1, &map));
    }

    /// The weights' size sets the confidence, their ratio the labels: a = w
    /// = 2 squares the distribution of a = w = 1 (renormalised).
    #[test]
    fn the_weights_scale_sets_the_confidence_not_the_labels() {
        let (view, map) = (ln([0.5, 0.3, 0.1, 0.1]), [0.4, 0.4, 0.1, 0.1]);
        let one = Pooling {
            view_weight: 1.0,
            temper: 0.0,
            map_weight: 1.0,
        };
        let two = Pooling {
            view_weight: 2.0,
            map_weight: 2.0,
            ..one
        };
        let q1 = one.log_pool(&view, 3, &map).map(f32::exp);
        let q2 = two.log_pool(&view, 3, &map).map(f32::exp);
        let z: f32 = q1.iter().map(|q| q * q).sum();
        for (a, b) in q1.iter().zip(q2) {
            assert!((a * a / z - b).abs() < 1e-5, "{q1:?} {q2:?}");
        }
        assert_eq!(argmax(&q1), argmax(&q2));
        // Map only (a = 0): the map network's arg-max, whatever the view says.
        let map_only = Pooling {
            view_weight: 0.0,
            ..one
        };
        assert_eq!(argmax(&map_only.log_pool(&ln([0.1, 0.1, 0.1, 0.7]), 9, &map)), 0);
    }
}
