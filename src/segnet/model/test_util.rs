//! Helpers of the model's unit tests.

use super::*;
use crate::segnet::loss::cross_entropy;

pub(crate) fn small() -> ArchConfig {
    ArchConfig {
        widths: vec![3, 4, 5],
        convs_per_stage: 1,
        dropout: 0.0,
        ..Default::default()
    }
}

pub(crate) fn random_input(rng: &mut Rng, n: usize, c: usize, h: usize, w: usize) -> Tensor {
    Tensor::from_vec(
        n,
        c,
        h,
        w,
        (0..n * c * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
    )
}

pub(crate) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    a.data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

/// Batch-norm statistics and affine parameters like a trained network's.
pub(crate) fn randomise_batch_norm(net: &mut Network, rng: &mut Rng) {
    for m in net
        .encoder
        .iter_mut()
        .flat_map(|b| b.iter_mut().flatten())
        .chain(net.decoder.iter_mut().flatten())
    {
        for c in 0..m.conv.cout {
            m.bn.running_mean[c] = rng.uniform_f32(-0.5, 0.5);
            m.bn.running_var[c] = rng.uniform_f32(0.2, 2.0);
            m.bn.gamma[c] = rng.uniform_f32(0.5, 1.5);
            m.bn.beta[c] = rng.uniform_f32(-0.2, 0.5);
        }
    }
}

/// Asserts that two networks give the same logits (inference mode) to
/// `tolerance` of their scale; returns the first's logits and scale.
pub(crate) fn assert_same_function(
    a: &Network,
    b: &Network,
    rgb: &Tensor,
    geo: &Tensor,
    tolerance: f32,
) -> (Tensor, f32) {
    let (ya, yb) = (a.infer(rgb, geo), b.infer(rgb, geo));
    assert_eq!(ya.shape(), yb.shape());
    let scale = ya.data.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let worst = max_abs_diff(&ya, &yb);
    assert!(
        scale > 0.1 && worst <= tolerance * scale,
        "{:?} differs from {:?} by {worst} (scale {scale})",
        b.arch.widths,
        a.arch.widths
    );
    (ya, scale)
}

/// Checks a network's backward pass against central finite
/// differences on a small batch, for every third parameter vector and
/// those in `also` (three entries of each).
pub(crate) fn check_gradients(net: &Network, also: std::ops::Range<usize>) {
    let mut rng = Rng::new(5);
    let (n, h, w) = (2, 8, 12);
    let rgb = Tensor::from_vec(
        n,
        3,
        h,
        w,
        (0..n * 3 * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
    );
    let geo = Tensor::from_vec(
        n,
        2,
        h,
        w,
        (0..n * 2 * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
    );
    let labels: Vec<u8> = (0..n * h * w)
        .map(|i| if i % 11 == 0 { 255 } else { (i % 4) as u8 })
        .collect();
    let weights = [1.0f32, 2.0, 0.5, 1.0];
    let loss_of = |net: &Network| -> f64 {
        let mut copy = net.clone();
        copy.train_step(&rgb, &geo, 0, 0, |l| cross_entropy(l, &labels, &weights))
            .0
    };
    let (_, grads) = net
        .clone()
        .train_step(&rgb, &geo, 0, 0, |l| cross_entropy(l, &labels, &weights));
    // Central differences in f32; ReLU kinks and pooling switches make a
    // few entries noisy, so most must agree closely and all roughly.
    let eps = 1e-3f32;
    let (mut checked, mut close) = (0, 0);
    let n_params = net.clone().parameters_mut().len();
    assert_eq!(grads.len(), n_params);
    let mut which: Vec<usize> = (0..n_params).step_by(3).chain(also).collect();
    which.sort_unstable();
    which.dedup();
    for p in which {
        let len = grads[p].len();
        for i in [0, len / 2, len - 1] {
            let mut plus = net.clone();
            plus.parameters_mut()[p][i] += eps;
            let mut minus = net.clone();
            minus.parameters_mut()[p][i] -= eps;
            let num = (loss_of(&plus) - loss_of(&minus)) / (2.0 * f64::from(eps));
            let ana = f64::from(grads[p][i]);
            let err = (num - ana).abs() / (2e-3 + num.abs().max(ana.abs()));
            assert!(err < 0.3, "param {p}[{i}]: numeric {num}, analytic {ana}");
            close += usize::from(err < 0.03);
            checked += 1;
        }
    }
    assert!(
        checked >= 30 && close * 10 >= checked * 8,
        "{close} of {checked} gradients within 3 %"
    );
}
