//! The training passes on NHWC activations: forward with batch statistics
//! and dropout, keeping what backward needs, and backward to the
//! parameters' gradients.
//!
//! The convolutions are inference's kernels ([`Conv3x3`]: direct or
//! Winograd by channel counts) for the forward pass and for the input
//! gradient (the convolution of the output gradient with the flipped,
//! transposed weights), and [`nhwc::weight_gradient`] for the weights; batch norm, pooling, upsampling
//! and dropout are [`nhwc::train`]'s. Every sum runs in an order fixed by
//! the shapes, so a step's bits depend on neither the thread count nor
//! the CPU. A module's input is the previous module's output, shared
//! (`Rc`), not copied.

use std::rc::Rc;

use super::layers::ContextCache;
use super::*;
use crate::segnet::nhwc::train::{
    BatchStats, batch_norm_relu, batch_norm_relu_backward, bias_gradient, channel_stats as batch_channel_stats,
    dropout_scales, maxpool_backward as pool_backward, scale_by, upsample_backward as up_backward,
};
use crate::segnet::nhwc::{maxpool, upsample, weight_gradient};

/// Activations kept for backward: the module's input, its convolution's
/// output `z`, the batch statistics, and its output.
struct ModuleCache {
    input: Rc<Activations>,
    z: Activations,
    stats: BatchStats,
    output: Rc<Activations>,
}

struct ForwardCache {
    encoder: [Vec<Vec<ModuleCache>>; 2],
    /// The fused RGB branch after each stage but the last (the skips and
    /// the pooling's inputs).
    fused: Vec<Rc<Activations>>,
    context: Option<ContextCache>,
    decoder: Vec<[ModuleCache; 2]>,
    /// The classifier's input (after dropout).
    dropped: Activations,
    /// Dropout's scales (none without dropout).
    dropout: Option<Activations>,
}

/// The convolution of `x` by `conv` (its bias, if any, added): a 3x3 one
/// by the kernel inference picks for its channel counts ([`Conv3x3`]).
fn convolve(x: &Activations, conv: &ConvWeights) -> Activations {
    let zero = vec![0.0f32; conv.cout];
    let bias = conv.bias.as_deref().unwrap_or(&zero);
    apply(x, conv.cin, conv.cout, conv.k, &conv.weight, bias)
}

/// The gradient of a convolution's input from its output's: the
/// convolution of `dz` with the flipped, transposed weights.
fn input_gradient(dz: &Activations, conv: &ConvWeights) -> Activations {
    let zero = vec![0.0f32; conv.cin];
    apply(dz, conv.cout, conv.cin, conv.k, &conv.flipped_transpose(), &zero)
}

/// `x` convolved by `weight` (`[co][ci * k*k + t]`), `bias` added.
fn apply(x: &Activations, cin: usize, cout: usize, k: usize, weight: &[f32], bias: &[f32]) -> Activations {
    if k == 3 {
        Conv3x3::new(cin, cout, weight, &[], bias, Store::Bias).apply(x)
    } else {
        PackedConv::new(cin, cout, k, weight, &[], bias, Store::Bias).apply(x)
    }
}

/// A conv module in training mode: convolution, batch norm on the batch's
/// statistics (the running ones updated), ReLU.
fn module_forward(m: &mut ConvModule, input: Rc<Activations>) -> ModuleCache {
    let z = convolve(&input, &m.conv);
    let stats = batch_channel_stats(&z);
    m.bn.update_running(&stats, z.n * z.h * z.w);
    let stats = BatchStats::new(&stats);
    let output = Rc::new(batch_norm_relu(&z, &stats, &m.bn.gamma, &m.bn.beta));
    ModuleCache {
        input,
        z,
        stats,
        output,
    }
}

/// A conv module's backward pass from its output's gradient: its input's
/// gradient (where `need_input`) and [dweight, dgamma, dbeta].
fn module_backward(
    m: &ConvModule,
    c: &ModuleCache,
    dy: &Activations,
    need_input: bool,
) -> (Option<Activations>, [Vec<f32>; 3]) {
    let (dz, dgamma, dbeta) = batch_norm_relu_backward(dy, &c.z, &c.output, &c.stats, &m.bn.gamma);
    let dweight = weight_gradient(&c.input, &dz, m.conv.k);
    let dx = need_input.then(|| input_gradient(&dz, &m.conv));
    (dx, [dweight, dgamma, dbeta])
}

/// Per-module gradients ([dweight, dgamma, dbeta]: encoder
/// `[branch][stage][module]`, decoder `[step][module]`), the classifier's
/// [dweight, dbias] and the context module's, in `parameters_mut` order.
pub(super) fn in_parameter_order(
    encoder: [Vec<Vec<[Vec<f32>; 3]>>; 2],
    decoder: Vec<[[Vec<f32>; 3]; 2]>,
    classifier: [Vec<f32>; 2],
    context: Option<[Vec<f32>; 4]>,
) -> Gradients {
    let modules = encoder
        .into_iter()
        .flatten()
        .flatten()
        .chain(decoder.into_iter().flatten());
    modules
        .flatten()
        .chain(classifier)
        .chain(context.into_iter().flatten())
        .collect()
}

/// `a + b`, a new buffer.
fn sum(a: &Activations, b: &Activations) -> Activations {
    let mut out = a.clone();
    out.add_assign(b);
    out
}

impl Network {
    /// Training forward pass: logits (NCHW) and what backward needs.
    fn forward_train(&mut self, rgb: &Tensor, geo: &Tensor, dropout_seed: u32, step: u32) -> (Tensor, ForwardCache) {
        let stages = self.arch.stages();
        let mut x = [
            Rc::new(Activations::from_nchw(rgb)),
            Rc::new(Activations::from_nchw(geo)),
        ];
        let mut enc: [Vec<Vec<ModuleCache>>; 2] = [Vec::new(), Vec::new()];
        let mut fused = Vec::new();
        for s in 0..stages {
            for b in 0..2 {
                let mut caches = Vec::new();
                for j in 0..self.arch.convs_per_stage {
                    let c = module_forward(&mut self.encoder[b][s][j], x[b].clone());
                    x[b] = c.output.clone();
                    caches.push(c);
                }
                enc[b].push(caches);
            }
            let f = Rc::new(sum(&x[0], &x[1]));
            if s + 1 < stages {
                x = [Rc::new(maxpool(&f)), Rc::new(maxpool(&x[1]))];
                fused.push(f);
            } else {
                x[0] = f;
            }
        }
        let mut y = x[0].clone();
        let context = self.context.as_ref().map(|g| {
            let mut t = y.to_nchw();
            let cache = g.forward(&mut t);
            y = Rc::new(Activations::from_nchw(&t));
            cache
        });
        let mut dec = Vec::new();
        for d in 0..stages - 1 {
            let s = stages - 2 - d;
            let ca = module_forward(&mut self.decoder[d][0], Rc::new(upsample(&y)));
            let with_skip = Rc::new(sum(&ca.output, &fused[s]));
            let cb = module_forward(&mut self.decoder[d][1], with_skip);
            y = cb.output.clone();
            dec.push([ca, cb]);
        }
        let mut dropped = (*y).clone();
        let dropout =
            (self.arch.dropout > 0.0).then(|| dropout_scales(&dropped, self.arch.dropout, dropout_seed, step));
        if let Some(scales) = &dropout {
            scale_by(&mut dropped, scales);
        }
        let logits = convolve(&dropped, &self.classifier).to_nchw();
        (
            logits,
            ForwardCache {
                encoder: enc,
                fused,
                context,
                decoder: dec,
                dropped,
                dropout,
            },
        )
    }

    /// One training pass: forward, loss gradient `dlogits = loss(logits)`,
    /// backward; returns the loss and gradients in `parameters_mut` order.
    pub fn train_step(
        &mut self,
        rgb: &Tensor,
        geo: &Tensor,
        dropout_seed: u32,
        step: u32,
        loss: impl FnOnce(&Tensor) -> (f64, Tensor),
    ) -> (f64, Gradients) {
        let (logits, cache) = self.forward_train(rgb, geo, dropout_seed, step);
        let (value, dlogits) = loss(&logits);
        let grads = self.backward(&dlogits, cache);
        (value, grads)
    }

    fn backward(&self, dlogits: &Tensor, cache: ForwardCache) -> Gradients {
        let stages = self.arch.stages();
        // Classifier and dropout.
        let dlogits = Activations::from_nchw(dlogits);
        let dw_cls = weight_gradient(&cache.dropped, &dlogits, 1);
        let db_cls = bias_gradient(&dlogits);
        let mut dy = input_gradient(&dlogits, &self.classifier);
        drop(dlogits);
        if let Some(scales) = &cache.dropout {
            scale_by(&mut dy, scales);
        }
        // Decoder, deepest step first in the cache; walk it backwards.
        let mut dec_grads: Vec<[[Vec<f32>; 3]; 2]> = vec![Default::default(); stages - 1];
        let mut dskips: Vec<Option<Activations>> = (0..stages - 1).map(|_| None).collect();
        for d in (0..stages - 1).rev() {
            let s = stages - 2 - d;
            let (da, g1) = module_backward(&self.decoder[d][1], &cache.decoder[d][1], &dy, true);
            let da = da.expect("asked for");
            let (dup, g0) = module_backward(&self.decoder[d][0], &cache.decoder[d][0], &da, true);
            dskips[s] = Some(da);
            dy = up_backward(&dup.expect("asked for"));
            dec_grads[d] = [g0, g1];
        }
        let context_grads = match (&self.context, &cache.context) {
            (Some(g), Some(c)) => {
                let mut t = dy.to_nchw();
                let grads = g.backward(&mut t, c);
                dy = Activations::from_nchw(&t);
                Some(grads)
            }
            _ => None,
        };
        let enc_grads = self.encoder_backward(dy, &cache, dskips);
        in_parameter_order(enc_grads, dec_grads, [dw_cls, db_cls], context_grads)
    }

    /// The encoder's backward pass from the bottleneck's gradient `dy`
    /// (the fused RGB branch at the last stage) and the skips' gradients:
    /// `[branch][stage][module]` gradients.
    fn encoder_backward(
        &self,
        dy: Activations,
        cache: &ForwardCache,
        mut dskips: Vec<Option<Activations>>,
    ) -> [Vec<Vec<[Vec<f32>; 3]>>; 2] {
        let stages = self.arch.stages();
        let convs = self.arch.convs_per_stage;
        let mut grads: [Vec<Vec<[Vec<f32>; 3]>>; 2] = [vec![Vec::new(); stages], vec![Vec::new(); stages]];
        let mut d_rgb = dy;
        let mut d_geo: Option<Activations> = None;
        for s in (0..stages).rev() {
            if s + 1 < stages {
                // Through the pooling, plus the skip taken before it.
                d_rgb = pool_backward(&d_rgb, &cache.fused[s]);
                d_rgb.add_assign(&dskips[s].take().expect("skip gradient"));
                let geo_out = &cache.encoder[1][s][convs - 1].output;
                d_geo = Some(pool_backward(d_geo.as_ref().expect("geo gradient"), geo_out));
            }
            // The fusion sum: both branches receive the fused gradient; the
            // geometry branch also carries its own from the next stage.
            let mut dg = match &d_geo {
                Some(g) => sum(&d_rgb, g),
                None => d_rgb.clone(),
            };
            let mut grads_rgb = Vec::new();
            let mut grads_geo = Vec::new();
            for j in (0..convs).rev() {
                // The network's input needs no gradient.
                let need_input = s > 0 || j > 0;
                let (dx, g) = module_backward(&self.encoder[0][s][j], &cache.encoder[0][s][j], &d_rgb, need_input);
                grads_rgb.push(g);
                let (dgx, gg) = module_backward(&self.encoder[1][s][j], &cache.encoder[1][s][j], &dg, need_input);
                grads_geo.push(gg);
                if let (Some(dx), Some(dgx)) = (dx, dgx) {
                    d_rgb = dx;
                    dg = dgx;
                }
            }
            grads_rgb.reverse();
            grads_geo.reverse();
            grads[0][s] = grads_rgb;
            grads[1][s] = grads_geo;
            d_geo = Some(dg);
        }
        grads
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segnet::loss::cross_entropy;
    use crate::segnet::model::test_util::*;
    /// The whole network's backward pass against finite differences.
    #[test]
    fn network_gradients_match_finite_differences() {
        check_gradients(&Network::new(small(), 3), 0..0);
    }

    /// The same with a global-context module whose output layer is live
    /// (all four of its parameter vectors checked).
    #[test]
    fn global_context_gradients_match_finite_differences() {
        let mut rng = Rng::new(8);
        let arch = ArchConfig {
            global_context: true,
            ..small()
        };
        let mut net = Network::new(arch, 3);
        let g = net.context.as_mut().expect("has the module");
        for v in g.out_weight.iter_mut().chain(&mut g.out_bias).chain(&mut g.hidden_bias) {
            *v = rng.uniform_f32(-0.5, 0.5);
        }
        let n = net.parameters_mut().len();
        check_gradients(&net, n - 4..n);
    }

    /// The NHWC passes against the NCHW reference (im2col + GEMM, other
    /// summation orders) on a four-stage network with two modules per
    /// stage, dropout and global context, whose deepest stage is 3x5 (odd
    /// sizes, as 160x120 windows give 20x15): the same loss, running
    /// statistics and gradients to f32 rounding.
    #[test]
    fn training_step_matches_the_nchw_reference() {
        let mut rng = Rng::new(10);
        let arch = ArchConfig {
            widths: vec![8, 16, 24, 16],
            convs_per_stage: 2,
            global_context: true,
            dropout: 0.2,
            ..small()
        };
        let mut net = Network::new(arch, 4);
        randomise_batch_norm(&mut net, &mut rng);
        let g = net.context.as_mut().expect("has the module");
        for v in g.out_weight.iter_mut().chain(&mut g.out_bias) {
            *v = rng.uniform_f32(-0.5, 0.5);
        }
        let (n, h, w) = (3, 24, 40);
        let rgb = random_input(&mut rng, n, 3, h, w);
        let geo = random_input(&mut rng, n, 2, h, w);
        let labels: Vec<u8> = (0..n * h * w).map(|i| ((i / 5) % 4) as u8).collect();
        let weights = [1.0f32, 2.0, 0.5, 1.0];
        let (mut a, mut b) = (net.clone(), net.clone());
        let (la, ga) = a.train_step(&rgb, &geo, 7, 3, |l| cross_entropy(l, &labels, &weights));
        let (lb, gb) = b.train_step_reference(&rgb, &geo, 7, 3, |l| cross_entropy(l, &labels, &weights));
        assert!((la - lb).abs() < 1e-6 * lb.abs(), "loss {la} vs {lb}");
        assert_eq!(ga.len(), gb.len());
        for (p, (x, y)) in ga.iter().zip(&gb).enumerate() {
            assert_eq!(x.len(), y.len(), "parameter {p}");
            let scale = y.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let worst = x.iter().zip(y).fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                worst <= 1e-4 * scale + 1e-9,
                "parameter {p}: off by {worst} (scale {scale})"
            );
        }
        // Running statistics.
        let running = |net: &Network| -> Vec<f32> {
            (net.encoder.iter().flat_map(|b| b.iter().flatten()))
                .chain(net.decoder.iter().flatten())
                .flat_map(|m| {
                    m.bn.running_mean
                        .iter()
                        .chain(&m.bn.running_var)
                        .copied()
                        .collect::<Vec<_>>()
                })
                .collect()
        };
        for (u, v) in running(&a).iter().zip(&running(&b)) {
            assert!((u - v).abs() <= 1e-5 * (1.0 + v.abs()), "running statistic {u} vs {v}");
        }
    }

    /// Three steps of plain gradient descent, each pass on buffers the
    /// last one gave back to the pool: the NHWC passes stay with the NCHW
    /// reference (no value left over from an earlier step leaks in).
    #[test]
    fn training_steps_on_reused_buffers_match_the_nchw_reference() {
        let mut rng = Rng::new(13);
        let arch = ArchConfig {
            widths: vec![8, 16, 16],
            convs_per_stage: 2,
            dropout: 0.1,
            ..small()
        };
        let net = Network::new(arch, 4);
        let (n, h, w) = (2, 20, 28);
        let rgb = random_input(&mut rng, n, 3, h, w);
        let geo = random_input(&mut rng, n, 2, h, w);
        let labels: Vec<u8> = (0..n * h * w).map(|i| ((i / 3) % 4) as u8).collect();
        let (mut a, mut b) = (net.clone(), net);
        for step in 0..3 {
            let (_, ga) = a.train_step(&rgb, &geo, 1, step, |l| cross_entropy(l, &labels, &[1.0; 4]));
            let (_, gb) = b.train_step_reference(&rgb, &geo, 1, step, |l| cross_entropy(l, &labels, &[1.0; 4]));
            for (net, grads) in [(&mut a, ga), (&mut b, gb)] {
                for (p, g) in net.parameters_mut().into_iter().zip(grads) {
                    p.iter_mut().zip(g).for_each(|(p, g)| *p -= 0.05 * g);
                }
            }
        }
        let flat = |net: &mut Network| -> Vec<f32> { net.parameters_mut().into_iter().flatten().map(|v| *v).collect() };
        let (pa, pb) = (flat(&mut a), flat(&mut b));
        let worst = pa.iter().zip(&pb).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(worst < 1e-4, "parameters differ by {worst} after three steps");
    }

    /// A training step's loss and every gradient have the same bits on 1,
    /// 2 and 3 threads, and from one run to the next (batch 4 at 96x64:
    /// the weight gradients of the full-resolution layers sum 16 runs of rows).
    #[test]
    fn a_training_step_does_not_depend_on_the_thread_count() {
        let mut rng = Rng::new(9);
        let arch = ArchConfig {
            widths: vec![8, 16],
            global_context: true,
            dropout: 0.1,
            ..small()
        };
        let net = Network::new(arch, 4);
        let (n, h, w) = (4, 96, 64);
        let rgb = random_input(&mut rng, n, 3, h, w);
        let geo = random_input(&mut rng, n, 2, h, w);
        let labels: Vec<u8> = (0..n * h * w).map(|i| ((i / 7) % 4) as u8).collect();
        let step = || {
            let mut copy = net.clone();
            let (loss, grads) = copy.train_step(&rgb, &geo, 3, 5, |l| cross_entropy(l, &labels, &[1.0, 2.0, 0.5, 1.0]));
            (loss.to_bits(), grads, copy)
        };
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(step)
        };
        let one = on(1);
        for threads in [2, 2, 3] {
            assert!(one == on(threads), "{threads} threads give other bits than one");
        }
    }
}
