//! Per-pixel softmax cross-entropy over the classes, ignoring label 255,
//! optionally class-weighted; the mean is over the weighted labelled pixels.

use rayon::prelude::*;

use super::ops::Tensor;
use crate::classes::NO_LABEL;

/// Softmax of logits (N, C, H, W) per pixel, in place into probabilities.
pub fn softmax(logits: &Tensor) -> Tensor {
    let (c, hw) = (logits.c, logits.plane());
    let mut out = logits.clone();
    out.data.par_chunks_mut(c * hw).for_each(|img| {
        for p in 0..hw {
            let max = (0..c).map(|k| img[k * hw + p]).fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0.0;
            for k in 0..c {
                let e = (img[k * hw + p] - max).exp();
                img[k * hw + p] = e;
                sum += e;
            }
            for k in 0..c {
                img[k * hw + p] /= sum;
            }
        }
    });
    out
}

/// Cross-entropy and its gradient w.r.t. the logits. `labels` has N x H x W
/// entries; `weights` (per class) scale each pixel's term.
pub fn cross_entropy(logits: &Tensor, labels: &[u8], weights: &[f32]) -> (f64, Tensor) {
    let (n, c, hw) = (logits.n, logits.c, logits.plane());
    assert_eq!(labels.len(), n * hw, "labels size");
    let mut grad = softmax(logits);
    let per_image: Vec<(f64, f64)> = grad
        .data
        .par_chunks_mut(c * hw)
        .zip(labels.par_chunks(hw))
        .map(|(img, lab)| {
            let (mut loss, mut total) = (0.0f64, 0.0f64);
            for p in 0..hw {
                let l = lab[p];
                if l == NO_LABEL || (l as usize) >= c {
                    for k in 0..c {
                        img[k * hw + p] = 0.0;
                    }
                    continue;
                }
                let w = weights[l as usize];
                loss -= f64::from(w) * f64::from(img[l as usize * hw + p].max(1e-30)).ln();
                total += f64::from(w);
                img[l as usize * hw + p] -= 1.0;
                for k in 0..c {
                    img[k * hw + p] *= w;
                }
            }
            (loss, total)
        })
        .collect();
    let (loss, total) = per_image.iter().fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    if total > 0.0 {
        let inv = (1.0 / total) as f32;
        grad.data.par_iter_mut().for_each(|g| *g *= inv);
        (loss / total, grad)
    } else {
        (0.0, grad)
    }
}

/// Arg-max labels of logits or probabilities (N, C, H, W) -> N x H x W.
pub fn argmax(t: &Tensor) -> Vec<u8> {
    let (c, hw) = (t.c, t.plane());
    t.data
        .chunks(c * hw)
        .flat_map(|img| {
            (0..hw).map(move |p| {
                let mut best = 0;
                for k in 1..c {
                    if img[k * hw + p] > img[best * hw + p] {
                        best = k;
                    }
                }
                best as u8
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_entropy_value_and_gradient() {
        // One image, 3 classes, 2 pixels; pixel 1 unlabelled.
        let logits = Tensor::from_vec(1, 3, 1, 2, vec![1.0, 5.0, 2.0, 5.0, 0.5, 5.0]);
        let (loss, grad) = cross_entropy(&logits, &[1, 255], &[1.0, 1.0, 1.0]);
        let z: f64 = [1.0f64, 2.0, 0.5].iter().map(|v| v.exp()).sum();
        assert!((loss - (z.ln() - 2.0)).abs() < 1e-6);
        let p1 = 2.0f64.exp() / z;
        assert!((f64::from(grad.data[2]) - (p1 - 1.0)).abs() < 1e-6);
        assert_eq!(grad.data[1], 0.0); // ignored pixel
        // Finite difference on logit (class 0, pixel 0).
        let eps = 1e-3;
        let mut lp = logits.clone();
        lp.data[0] += eps;
        let (l2, _) = cross_entropy(&lp, &[1, 255], &[1.0, 1.0, 1.0]);
        assert!(((l2 - loss) / f64::from(eps) - f64::from(grad.data[0])).abs() < 1e-3);
        assert_eq!(argmax(&logits), vec![1, 0]);
    }
}
