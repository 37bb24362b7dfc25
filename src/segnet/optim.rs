//! Adam with exponential learning-rate decay, lr(step) = lr0 * rate^(step / interval).

use serde::{Deserialize, Serialize};

/// Adam's moment estimates for every parameter vector.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Adam {
    /// First moments, per parameter vector.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
    /// Steps taken.
    pub t: u64,
}

/// Learning-rate schedule and Adam's constants (keys left out of a
/// configuration take the defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Learning rate at step 0.
    pub lr: f64,
    /// Factor the rate decays by every `decay_steps` steps.
    pub decay_rate: f64,
    /// Steps per decay (continuous: lr * rate^(step / decay_steps)).
    pub decay_steps: f64,
    /// Adam's first-moment decay.
    pub beta1: f64,
    /// Adam's second-moment decay.
    pub beta2: f64,
    /// Adam's epsilon.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            decay_rate: 0.96,
            decay_steps: 1e5,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

impl AdamConfig {
    /// Learning rate at `step` (continuous exponential decay).
    pub fn lr_at(&self, step: u64) -> f64 {
        self.lr * self.decay_rate.powf(step as f64 / self.decay_steps)
    }
}

impl Adam {
    /// One update of `params` with `grads` (same layout).
    pub fn step(&mut self, config: &AdamConfig, params: &mut [&mut Vec<f32>], grads: &[Vec<f32>]) {
        assert_eq!(params.len(), grads.len(), "one gradient per parameter vector");
        if self.m.is_empty() {
            self.m = grads.iter().map(|g| vec![0.0; g.len()]).collect();
            self.v = self.m.clone();
        }
        let lr = config.lr_at(self.t);
        self.t += 1;
        let t = self.t as f64;
        let (b1, b2) = (config.beta1, config.beta2);
        let alpha = (lr * (1.0 - b2.powf(t)).sqrt() / (1.0 - b1.powf(t))) as f32;
        let (b1, b2, eps) = (b1 as f32, b2 as f32, config.eps as f32);
        for (((p, g), m), v) in params.iter_mut().zip(grads).zip(&mut self.m).zip(&mut self.v) {
            for i in 0..g.len() {
                m[i] = b1 * m[i] + (1.0 - b1) * g[i];
                v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
                p[i] -= alpha * m[i] / (v[i].sqrt() + eps);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic_and_decays() {
        let config = AdamConfig {
            lr: 0.1,
            ..Default::default()
        };
        let mut x = vec![vec![3.0f32, -2.0]];
        let mut adam = Adam::default();
        for _ in 0..500 {
            let g = vec![vec![2.0 * x[0][0], 2.0 * x[0][1]]];
            let mut refs: Vec<&mut Vec<f32>> = x.iter_mut().collect();
            adam.step(&config, &mut refs, &g);
        }
        assert!(x[0][0].abs() < 1e-2 && x[0][1].abs() < 1e-2, "{x:?}");
        let c = AdamConfig::default();
        assert!((c.lr_at(100_000) - 0.96e-3).abs() < 1e-12);
    }
}
