//! The training passes as they were written first, on NCHW tensors with
//! im2col + GEMM convolutions ([`ops`](crate::segnet::ops)): the
//! reference that the NHWC passes in `training` are checked against.

use super::layers::ContextCache;
use super::*;
use crate::segnet::ops::{
    BnCache, bn_backward, bn_forward_train, conv_backward, conv_forward, dropout_mask, maxpool_backward,
    maxpool_forward, relu_backward, relu_inplace, upsample_backward, upsample_forward,
};

/// Activations kept for backward.
struct ModuleCache {
    input: Tensor,
    bn: BnCache,
    output: Tensor,
}

struct ForwardCache {
    encoder: [Vec<Vec<ModuleCache>>; 2],
    pool_idx: [Vec<Vec<u8>>; 2],
    context: Option<ContextCache>,
    decoder: Vec<[ModuleCache; 2]>,
    dropout_in: Tensor,
    dropout_mask: Vec<f32>,
}

impl Network {
    /// Training forward pass: logits and what backward needs.
    fn forward_train_reference(
        &mut self,
        rgb: &Tensor,
        geo: &Tensor,
        dropout_seed: u32,
        step: u32,
    ) -> (Tensor, ForwardCache) {
        let run = |m: &mut ConvModule, x: Tensor| -> (Tensor, ModuleCache) {
            let y = conv_forward(&x, &m.conv.weight, None, m.conv.cout, 3);
            let (mut y, bn) = bn_forward_train(&y, &mut m.bn);
            relu_inplace(&mut y);
            (
                y.clone(),
                ModuleCache {
                    input: x,
                    bn,
                    output: y,
                },
            )
        };
        let stages = self.arch.stages();
        let mut x = [rgb.clone(), geo.clone()];
        let mut enc: [Vec<Vec<ModuleCache>>; 2] = [Vec::new(), Vec::new()];
        let mut pool_idx: [Vec<Vec<u8>>; 2] = [Vec::new(), Vec::new()];
        let mut skips = Vec::new();
        for s in 0..stages {
            for b in 0..2 {
                let mut caches = Vec::new();
                for j in 0..self.arch.convs_per_stage {
                    let input = std::mem::replace(&mut x[b], Tensor::zeros(0, 0, 0, 0));
                    let (y, c) = run(&mut self.encoder[b][s][j], input);
                    x[b] = y;
                    caches.push(c);
                }
                enc[b].push(caches);
            }
            let geo = x[1].clone();
            x[0].add_assign(&geo);
            if s + 1 < stages {
                skips.push(x[0].clone());
                for b in 0..2 {
                    let (p, idx) = maxpool_forward(&x[b]);
                    x[b] = p;
                    pool_idx[b].push(idx);
                }
            }
        }
        let mut y = std::mem::replace(&mut x[0], Tensor::zeros(0, 0, 0, 0));
        let context = self.context.as_ref().map(|g| g.forward(&mut y));
        let mut dec = Vec::new();
        for d in 0..stages - 1 {
            let s = stages - 2 - d;
            let up = upsample_forward(&y);
            let (mut a, ca) = run(&mut self.decoder[d][0], up);
            a.add_assign(&skips[s]);
            let (b, cb) = run(&mut self.decoder[d][1], a);
            y = b;
            dec.push([ca, cb]);
        }
        let mask = if self.arch.dropout > 0.0 {
            dropout_mask(y.data.len(), self.arch.dropout, dropout_seed, step)
        } else {
            vec![1.0; y.data.len()]
        };
        let mut dropped = y.clone();
        for (v, m) in dropped.data.iter_mut().zip(&mask) {
            *v *= m;
        }
        let logits = conv_forward(
            &dropped,
            &self.classifier.weight,
            self.classifier.bias.as_deref(),
            self.arch.classes,
            1,
        );
        (
            logits,
            ForwardCache {
                encoder: enc,
                pool_idx,
                context,
                decoder: dec,
                dropout_in: dropped,
                dropout_mask: mask,
            },
        )
    }

    /// [`train_step`](Network::train_step) as it was on NCHW tensors
    /// (im2col + GEMM): the reference the NHWC passes are checked against.
    pub(crate) fn train_step_reference(
        &mut self,
        rgb: &Tensor,
        geo: &Tensor,
        dropout_seed: u32,
        step: u32,
        loss: impl FnOnce(&Tensor) -> (f64, Tensor),
    ) -> (f64, Gradients) {
        let (logits, cache) = self.forward_train_reference(rgb, geo, dropout_seed, step);
        let (value, dlogits) = loss(&logits);
        let grads = self.backward_reference(&dlogits, cache);
        (value, grads)
    }

    fn backward_reference(&self, dlogits: &Tensor, cache: ForwardCache) -> Gradients {
        let stages = self.arch.stages();
        let module_back = |m: &ConvModule, c: &ModuleCache, mut dy: Tensor| -> (Tensor, [Vec<f32>; 3]) {
            relu_backward(&mut dy, &c.output);
            let (mut dg, mut db) = (vec![0.0; m.bn.gamma.len()], vec![0.0; m.bn.beta.len()]);
            let dconv = bn_backward(&dy, &c.bn, &m.bn.gamma, &mut dg, &mut db);
            let mut dw = vec![0.0; m.conv.weight.len()];
            let dx = conv_backward(&c.input, &dconv, &m.conv, &mut dw, None);
            (dx, [dw, dg, db])
        };
        // Classifier and dropout.
        let mut dw_cls = vec![0.0; self.classifier.weight.len()];
        let mut db_cls = vec![0.0; self.arch.classes];
        let mut dy = conv_backward(
            &cache.dropout_in,
            dlogits,
            &self.classifier,
            &mut dw_cls,
            Some(&mut db_cls),
        );
        for (g, m) in dy.data.iter_mut().zip(&cache.dropout_mask) {
            *g *= m;
        }
        // Decoder, deepest step first in the cache; walk it backwards.
        let mut dec_grads: Vec<[[Vec<f32>; 3]; 2]> = vec![Default::default(); stages - 1];
        let mut dskips: Vec<Option<Tensor>> = vec![None; stages - 1];
        for d in (0..stages - 1).rev() {
            let s = stages - 2 - d;
            let (da, g1) = module_back(&self.decoder[d][1], &cache.decoder[d][1], dy);
            dskips[s] = Some(da.clone());
            let (dup, g0) = module_back(&self.decoder[d][0], &cache.decoder[d][0], da);
            dy = upsample_backward(&dup);
            dec_grads[d] = [g0, g1];
        }
        let context_grads = match (&self.context, &cache.context) {
            (Some(g), Some(c)) => Some(g.backward(&mut dy, c)),
            _ => None,
        };
        // Encoder: dy is the gradient of the bottleneck (fused RGB at the last stage).
        let mut enc_grads: [Vec<Vec<[Vec<f32>; 3]>>; 2] = [vec![Vec::new(); stages], vec![Vec::new(); stages]];
        let mut d_rgb = dy;
        let mut d_geo: Option<Tensor> = None;
        for s in (0..stages).rev() {
            if s + 1 < stages {
                // Through the pooling, plus the skip taken before it.
                d_rgb = maxpool_backward(&d_rgb, &cache.pool_idx[0][s]);
                d_rgb.add_assign(dskips[s].as_ref().expect("skip gradient"));
                d_geo = Some(maxpool_backward(
                    d_geo.as_ref().expect("geo gradient"),
                    &cache.pool_idx[1][s],
                ));
            }
            // The fusion sum: both branches receive the fused gradient; the
            // geometry branch also carries its own from the next stage.
            let mut dg = d_rgb.clone();
            if let Some(g) = &d_geo {
                dg.add_assign(g);
            }
            let mut grads_rgb = Vec::new();
            let mut grads_geo = Vec::new();
            for j in (0..self.arch.convs_per_stage).rev() {
                let (dx, g) = module_back(&self.encoder[0][s][j], &cache.encoder[0][s][j], d_rgb);
                d_rgb = dx;
                grads_rgb.push(g);
                let (dx, g) = module_back(&self.encoder[1][s][j], &cache.encoder[1][s][j], dg);
                dg = dx;
                grads_geo.push(g);
            }
            grads_rgb.reverse();
            grads_geo.reverse();
            enc_grads[0][s] = grads_rgb;
            enc_grads[1][s] = grads_geo;
            d_geo = Some(dg);
        }
        super::training::in_parameter_order(enc_grads, dec_grads, [dw_cls, db_cls], context_grads)
    }
}
