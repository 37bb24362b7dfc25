//! Per-pixel softmax cross-entropy over the classes, ignoring label 255,
//! optionally class-weighted; the mean is over the weighted labelled pixels.

use rayon::prelude::*;

use super::ops::Tensor;
use crate::classes::NO_LABEL;

/// Softmax of logits (N, C, H, W) per pixel, in place into probabilities.
pub fn softmax(logits: &Tensor) -> Tensor {
    let mut out = logits.clone();
    out.pixel_chunks_mut(4096)
        .into_par_iter()
        .for_each(|(_, _, mut planes)| {
            for p in 0..planes[0].len() {
                let max = planes.iter().map(|k| k[p]).fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0;
                for k in planes.iter_mut() {
                    let e = crate::mathf::expf(k[p] - max);
                    k[p] = e;
                    sum += e;
                }
                for k in planes.iter_mut() {
                    k[p] /= sum;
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

/// The loss [`cross_entropy`] gives one image, from its probabilities
/// (C, H, W) instead of logits: the class-weighted mean of -ln p over the
/// labelled pixels (0 when none is labelled). Hard-example sampling ranks
/// training samples by it.
pub fn weighted_nll(probs: &[f32], labels: &[u8], weights: &[f32]) -> f64 {
    let hw = labels.len();
    let c = probs.len() / hw.max(1);
    assert_eq!(probs.len(), c * hw, "probabilities size");
    let (mut loss, mut total) = (0.0f64, 0.0f64);
    for (p, &l) in labels.iter().enumerate() {
        if l == NO_LABEL || (l as usize) >= c {
            continue;
        }
        let w = f64::from(weights[l as usize]);
        loss -= w * f64::from(probs[l as usize * hw + p].max(1e-30)).ln();
        total += w;
    }
    if total > 0.0 { loss / total } else { 0.0 }
}

/// The share of an image's labelled pixels whose `predicted` class is not
/// the label (0 when none is labelled).
pub fn error_share(predicted: &[u8], labels: &[u8]) -> f64 {
    assert_eq!(predicted.len(), labels.len(), "one prediction per pixel");
    let (mut wrong, mut total) = (0usize, 0usize);
    for (&p, &l) in predicted.iter().zip(labels) {
        if l != NO_LABEL {
            wrong += usize::from(p != l);
            total += 1;
        }
    }
    if total > 0 { wrong as f64 / total as f64 } else { 0.0 }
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

    #[test]
    fn weighted_nll_of_probabilities_is_the_training_loss() {
        // 4 classes, 3x2 pixels, one unlabelled, uneven class weights.
        let logits = Tensor::from_vec(1, 4, 2, 3, (0..24).map(|i| ((i * 7) % 11) as f32 * 0.3 - 1.0).collect());
        let labels = [0, 3, 255, 1, 1, 2];
        let weights = [0.5, 2.0, 1.0, 4.0];
        let (want, _) = cross_entropy(&logits, &labels, &weights);
        let got = weighted_nll(&softmax(&logits).data, &labels, &weights);
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        // By hand for one pixel: label 3 with p = 1/4 everywhere.
        assert!((weighted_nll(&[0.25; 4], &[3], &weights) - 4.0f64.ln()).abs() < 1e-9);
        assert_eq!(weighted_nll(&[0.25; 4], &[255], &weights), 0.0);
        // Arg-max per pixel (argmax below) against the labels: count by hand.
        let probs = softmax(&logits);
        let predicted = argmax(&probs);
        let wrong = labels
            .iter()
            .zip(&predicted)
            .filter(|&(&l, &p)| l != 255 && l != p)
            .count();
        assert!(wrong > 0 && wrong < 5, "{predicted:?}");
        assert_eq!(error_share(&predicted, &labels), wrong as f64 / 5.0);
        assert_eq!(error_share(&[3], &[3]), 0.0);
        assert_eq!(error_share(&[3], &[1]), 1.0);
        assert_eq!(error_share(&[3], &[255]), 0.0);
    }
}
