//! The FuseNet-style network: two encoder branches (RGB; depth or height
//! with a validity mask) of `stages` groups of `convs_per_stage`
//! conv3x3 + batch norm + ReLU modules, the depth branch summed into the
//! RGB branch after every group, 2x2 max pooling between groups with a
//! skip connection at every downsampling step, a decoder of
//! (nearest 2x upsampling, two conv modules) per step with the skip added
//! after the first, dropout, and a 1x1 classifier to C classes.
//!
//! One concern per file: `arch` (the architecture, its receptive field
//! and cost), `layers` (conv modules and the global-context module),
//! this file (the parameters and inference), `training` (the training
//! forward and backward passes), `surgery` (grow, widen, revive, add
//! global context: new networks that start computing what an old one did).

use super::nhwc::{self, Activations, Conv3x3, PackedConv, Store};
use super::ops::{
    BN_EPS, BatchNorm, ConvWeights, Tensor, channel_stats, conv_affine_relu, conv_forward, maxpool_forward,
    upsample_forward,
};
use crate::random::Rng;
use rayon::prelude::*;
use std::borrow::Cow;

mod arch;
mod layers;
mod surgery;
#[cfg(test)]
mod test_util;
mod training;
#[cfg(test)]
mod training_reference;

pub use arch::ArchConfig;
pub use layers::{ConvModule, GlobalContext, PASS_THROUGH_SHIFT};

/// All parameters of the network.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    /// The architecture.
    pub arch: ArchConfig,
    /// `encoder[branch][stage][module]`; branch 0 RGB, 1 geometry.
    pub encoder: [Vec<Vec<ConvModule>>; 2],
    /// The global-context module at the bottleneck (`arch.global_context`).
    pub context: Option<GlobalContext>,
    /// `decoder[step] = [reduce, refine]`, step 0 the deepest.
    pub decoder: Vec<[ConvModule; 2]>,
    /// The 1x1 classifier (with bias: calibration offsets live there).
    pub classifier: ConvWeights,
    /// Inference's packed conv modules.
    pub packed: PackCache,
}

/// Inference's conv modules packed for the NHWC kernels (batch norm
/// folded in), kept between calls for as long as the weights they were
/// packed from are unchanged: packing a pass's weights costs a tenth of
/// the pass. Every call compares the weights with the copy it holds, so
/// training and surgery, which change the public fields, never meet
/// stale packs. Clones start empty; it never takes part in equality.
#[derive(Default)]
pub struct PackCache(std::sync::Mutex<Option<std::sync::Arc<PackedModules>>>);

/// The packs and the weights they came from.
struct PackedModules {
    source: Vec<f32>,
    modules: Vec<Conv3x3>,
}

impl Clone for PackCache {
    fn clone(&self) -> Self {
        PackCache::default()
    }
}

impl PartialEq for PackCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for PackCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PackCache")
    }
}

/// He initialisation's weights: each call a N(0, std²) draw from `rng`
/// (the `draw` of [`ConvModule::new`]).
pub(super) fn he_draw(rng: &mut Rng) -> impl FnMut(f64) -> f32 + '_ {
    |std| (rng.normal() * std) as f32
}

/// Gradients, with the same layout as the parameters (flattened).
pub type Gradients = Vec<Vec<f32>>;

impl Network {
    /// A network of `arch`, He-initialised from `seed`.
    pub fn new(arch: ArchConfig, seed: u64) -> Network {
        let mut rng = Rng::derived(seed, "segnet-init", 0);
        Network::drawn(arch, &mut he_draw(&mut rng))
    }

    /// A network of `arch` with zero weights (batch norm the identity):
    /// the shape a model file's tensors are loaded into. Drawing He
    /// weights only to overwrite them took most of a load (38 of 51 ms
    /// for the bundled view network).
    pub fn zeroed(arch: ArchConfig) -> Network {
        Network::drawn(arch, &mut |_| 0.0)
    }

    /// A network of `arch` whose weights are `draw(std)`, in a fixed order
    /// (see [`ConvModule::new`]).
    fn drawn(arch: ArchConfig, draw: &mut dyn FnMut(f64) -> f32) -> Network {
        let branch = |cin0: usize, draw: &mut dyn FnMut(f64) -> f32| {
            let mut cin = cin0;
            arch.widths
                .iter()
                .map(|&w| {
                    (0..arch.convs_per_stage)
                        .map(|_| {
                            let m = ConvModule::new(cin, w, draw);
                            cin = w;
                            m
                        })
                        .collect()
                })
                .collect::<Vec<Vec<ConvModule>>>()
        };
        let rgb = branch(arch.rgb_channels, draw);
        let geo = branch(arch.geometry_channels, draw);
        let decoder = (0..arch.stages() - 1)
            .rev()
            .map(|s| {
                [
                    ConvModule::new(arch.widths[s + 1], arch.widths[s], draw),
                    ConvModule::new(arch.widths[s], arch.widths[s], draw),
                ]
            })
            .collect();
        let c0 = arch.widths[0];
        let std = (1.0 / c0 as f64).sqrt();
        let classifier = ConvWeights {
            cin: c0,
            cout: arch.classes,
            k: 1,
            weight: (0..arch.classes * c0).map(|_| draw(std)).collect(),
            bias: Some(vec![0.0; arch.classes]),
        };
        // Drawn last, so a network without it initialises as before.
        let context = arch
            .global_context
            .then(|| GlobalContext::new(arch.widths[arch.stages() - 1], draw));
        Network {
            arch,
            encoder: [rgb, geo],
            context,
            decoder,
            classifier,
            packed: PackCache::default(),
        }
    }

    /// Every parameter vector, in a fixed order (for the optimiser and files).
    pub fn parameters_mut(&mut self) -> Vec<&mut Vec<f32>> {
        let mut out: Vec<&mut Vec<f32>> = Vec::new();
        for branch in self.encoder.iter_mut() {
            for stage in branch.iter_mut() {
                for m in stage.iter_mut() {
                    out.push(&mut m.conv.weight);
                    out.push(&mut m.bn.gamma);
                    out.push(&mut m.bn.beta);
                }
            }
        }
        for step in self.decoder.iter_mut() {
            for m in step.iter_mut() {
                out.push(&mut m.conv.weight);
                out.push(&mut m.bn.gamma);
                out.push(&mut m.bn.beta);
            }
        }
        out.push(&mut self.classifier.weight);
        out.push(self.classifier.bias.as_mut().expect("classifier has a bias"));
        // Last, so the other parameters keep their places (and Adam state).
        if let Some(g) = self.context.as_mut() {
            out.push(&mut g.hidden_weight);
            out.push(&mut g.hidden_bias);
            out.push(&mut g.out_weight);
            out.push(&mut g.out_bias);
        }
        out
    }

    /// Named tensors for the model file: trainable parameters and running statistics.
    pub fn named_tensors(&self) -> Vec<(String, Vec<f32>)> {
        let mut out = Vec::new();
        for (b, branch) in self.encoder.iter().enumerate() {
            for (s, stage) in branch.iter().enumerate() {
                for (j, m) in stage.iter().enumerate() {
                    let p = format!("encoder.{b}.{s}.{j}");
                    push_module(&mut out, &p, m);
                }
            }
        }
        for (s, step) in self.decoder.iter().enumerate() {
            for (j, m) in step.iter().enumerate() {
                push_module(&mut out, &format!("decoder.{s}.{j}"), m);
            }
        }
        out.push(("classifier.weight".into(), self.classifier.weight.clone()));
        out.push((
            "classifier.bias".into(),
            self.classifier.bias.clone().unwrap_or_default(),
        ));
        if let Some(g) = &self.context {
            out.push(("context.hidden.weight".into(), g.hidden_weight.clone()));
            out.push(("context.hidden.bias".into(), g.hidden_bias.clone()));
            out.push(("context.out.weight".into(), g.out_weight.clone()));
            out.push(("context.out.bias".into(), g.out_bias.clone()));
        }
        out
    }

    /// Loads tensors by name (shapes must match this architecture).
    pub fn load_named(&mut self, tensors: &std::collections::BTreeMap<String, Vec<f32>>) -> Result<(), String> {
        let take = |name: &str, dst: &mut Vec<f32>| -> Result<(), String> {
            let src = tensors.get(name).ok_or_else(|| format!("tensor {name} is missing"))?;
            if src.len() != dst.len() {
                return Err(format!(
                    "tensor {name} has {} values, the architecture needs {}",
                    src.len(),
                    dst.len()
                ));
            }
            dst.copy_from_slice(src);
            Ok(())
        };
        let module = |p: &str, m: &mut ConvModule| -> Result<(), String> {
            take(&format!("{p}.weight"), &mut m.conv.weight)?;
            take(&format!("{p}.gamma"), &mut m.bn.gamma)?;
            take(&format!("{p}.beta"), &mut m.bn.beta)?;
            take(&format!("{p}.running_mean"), &mut m.bn.running_mean)?;
            take(&format!("{p}.running_var"), &mut m.bn.running_var)
        };
        for (b, branch) in self.encoder.iter_mut().enumerate() {
            for (s, stage) in branch.iter_mut().enumerate() {
                for (j, m) in stage.iter_mut().enumerate() {
                    module(&format!("encoder.{b}.{s}.{j}"), m)?;
                }
            }
        }
        for (s, step) in self.decoder.iter_mut().enumerate() {
            for (j, m) in step.iter_mut().enumerate() {
                module(&format!("decoder.{s}.{j}"), m)?;
            }
        }
        take("classifier.weight", &mut self.classifier.weight)?;
        take("classifier.bias", self.classifier.bias.as_mut().expect("bias"))?;
        if let Some(g) = self.context.as_mut() {
            take("context.hidden.weight", &mut g.hidden_weight)?;
            take("context.hidden.bias", &mut g.hidden_bias)?;
            take("context.out.weight", &mut g.out_weight)?;
            take("context.out.bias", &mut g.out_bias)?;
        }
        Ok(())
    }

    /// Trainable parameters.
    pub fn parameter_count(&self) -> usize {
        self.named_tensors()
            .iter()
            .filter(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var"))
            .map(|(_, v)| v.len())
            .sum()
    }

    /// The conv modules in a fixed order: encoder branch, stage, module;
    /// then decoder step, module.
    fn modules(&self) -> impl Iterator<Item = &ConvModule> {
        self.encoder
            .iter()
            .flatten()
            .flatten()
            .chain(self.decoder.iter().flatten())
    }

    /// Index in [`modules`](Self::modules) of encoder module j of stage s of a branch.
    fn encoder_index(&self, branch: usize, s: usize, j: usize) -> usize {
        (branch * self.arch.stages() + s) * self.arch.convs_per_stage + j
    }

    /// The packed conv modules, from the cache when the weights match it.
    fn packed_modules(&self) -> std::sync::Arc<PackedModules> {
        let source: Vec<&[f32]> = self
            .modules()
            .flat_map(|m| {
                let bn = &m.bn;
                [
                    &m.conv.weight[..],
                    &bn.gamma,
                    &bn.beta,
                    &bn.running_mean,
                    &bn.running_var,
                ]
            })
            .collect();
        {
            let cache = self.packed.0.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(p) = cache.as_ref() {
                // Bit patterns compared as bytes (a memcmp per slice).
                let mut held: &[f32] = &p.source;
                let same = source.iter().all(|s| {
                    held.len() >= s.len() && {
                        let (head, rest) = held.split_at(s.len());
                        held = rest;
                        as_bytes(head) == as_bytes(s)
                    }
                });
                if same && held.is_empty() {
                    return p.clone();
                }
            }
        }
        // Packed with the lock released: the packing runs on the thread
        // pool, whose workers may be waiting for the lock themselves.
        let modules: Vec<&ConvModule> = self.modules().collect();
        let packed = std::sync::Arc::new(PackedModules {
            source: source.concat(),
            modules: modules
                .par_iter()
                .map(|m| {
                    let (scale, shift) = folded_batch_norm(m);
                    Conv3x3::new(
                        m.conv.cin,
                        m.conv.cout,
                        &m.conv.weight,
                        &scale,
                        &shift,
                        Store::AffineRelu,
                    )
                })
                .collect(),
        });
        *self.packed.0.lock().unwrap_or_else(|e| e.into_inner()) = Some(packed.clone());
        packed
    }

    /// Inference: logits (N, C, H, W) of inputs whose H and W are multiples
    /// of the stride (batch norm on running statistics, no dropout), by the
    /// direct NHWC kernels of [`nhwc`](crate::segnet::nhwc).
    pub fn infer(&self, rgb: &Tensor, geo: &Tensor) -> Tensor {
        self.infer_nhwc(&Activations::from_nchw(rgb), &Activations::from_nchw(geo))
            .to_nchw()
    }

    /// Class probabilities (N, C, H, W) of NHWC inputs (the softmax of
    /// [`infer`](Self::infer)'s logits, bit for bit).
    pub fn probabilities(&self, rgb: &Activations, geo: &Activations) -> Tensor {
        self.infer_nhwc(rgb, geo).softmax_nchw()
    }

    /// [`infer`](Self::infer) on NHWC inputs, to NHWC logits.
    pub fn infer_nhwc(&self, rgb: &Activations, geo: &Activations) -> Activations {
        self.check_input_size(rgb.h, rgb.w);
        let packed = self.packed_modules();
        self.decode_nhwc(
            &packed.modules,
            RgbBranch::Image(Cow::Borrowed(rgb)),
            Cow::Borrowed(geo),
        )
    }

    /// [`infer_nhwc`](Self::infer_nhwc), the same bits, taking the inputs:
    /// they are dropped once the first layers have read them, so their
    /// buffers serve the layers after (a cold pass faults in fewer fresh
    /// pages).
    pub fn infer_nhwc_owned(&self, rgb: Activations, geo: Activations) -> Activations {
        self.check_input_size(rgb.h, rgb.w);
        let packed = self.packed_modules();
        self.decode_nhwc(&packed.modules, RgbBranch::Image(Cow::Owned(rgb)), Cow::Owned(geo))
    }

    /// The RGB branch's first stage, before the depth branch is added to
    /// it: a function of the colour image alone, so views that differ only
    /// in depth (the bench's noise study) can share it
    /// ([`infer_nhwc_with_stem`](Self::infer_nhwc_with_stem)).
    pub fn rgb_stem_nhwc(&self, rgb: &Activations) -> Activations {
        self.check_input_size(rgb.h, rgb.w);
        let packed = self.packed_modules();
        let mut x = packed.modules[self.encoder_index(0, 0, 0)].apply(rgb);
        for j in 1..self.arch.convs_per_stage {
            x = packed.modules[self.encoder_index(0, 0, j)].apply(&x);
        }
        x
    }

    /// [`infer_nhwc`](Self::infer_nhwc) from the RGB branch's first stage
    /// ([`rgb_stem_nhwc`](Self::rgb_stem_nhwc)) instead of the image: the
    /// same bits (the stage's last convolution adds the depth branch as it
    /// stores, which is the same sum as adding it afterwards).
    pub fn infer_nhwc_with_stem(&self, stem: &Activations, geo: Activations) -> Activations {
        self.check_input_size(geo.h, geo.w);
        let packed = self.packed_modules();
        self.decode_nhwc(&packed.modules, RgbBranch::Stem(stem), Cow::Owned(geo))
    }

    /// The encoder, the global context and the decoder, to logits.
    fn decode_nhwc(&self, modules: &[Conv3x3], rgb: RgbBranch, geo: Cow<Activations>) -> Activations {
        let (mut y, skips) = self.encode_nhwc(modules, rgb, geo);
        if let Some(g) = &self.context {
            let shift = g.shifts(&y.channel_means(), y.n);
            y.add_per_channel(&shift);
        }
        let c = &self.classifier;
        let bias = c.bias.clone().unwrap_or_else(|| vec![0.0; c.cout]);
        let classifier = PackedConv::new(c.cin, c.cout, c.k, &c.weight, &[], &bias, Store::Bias);
        let decoder0 = self.encoder_index(2, 0, 0);
        let steps = self.decoder.len();
        for d in 0..steps {
            let s = self.arch.stages() - 2 - d;
            y = modules[decoder0 + 2 * d].apply_upsampled_add(&y, &skips[s]);
            let refine = &modules[decoder0 + 2 * d + 1];
            if d + 1 == steps && classifier.k == 1 {
                // The last module and the classifier in one pass.
                return refine.apply_then_1x1(&y, &classifier);
            }
            y = refine.apply(&y);
        }
        classifier.apply(&y)
    }

    /// [`infer`](Self::infer) by the NCHW operations of [`ops`](crate::segnet::ops)
    /// (im2col + GEMM): the reference the direct kernels are tested against, and the
    /// benchmark's baseline.
    pub fn infer_gemm(&self, rgb: &Tensor, geo: &Tensor) -> Tensor {
        let (mut y, skips) = self.encode(rgb, geo);
        if let Some(g) = &self.context {
            g.forward(&mut y);
        }
        for (d, step) in self.decoder.iter().enumerate() {
            let s = self.arch.stages() - 2 - d;
            y = upsample_forward(&y);
            y = run_infer(&step[0], &y);
            y.add_assign(&skips[s]);
            y = run_infer(&step[1], &y);
        }
        conv_forward(
            &y,
            &self.classifier.weight,
            self.classifier.bias.as_deref(),
            self.arch.classes,
            1,
        )
    }

    /// Inputs must be a multiple of the stride in both directions.
    fn check_input_size(&self, h: usize, w: usize) {
        let stride = self.arch.stride();
        assert!(
            h.is_multiple_of(stride) && w.is_multiple_of(stride),
            "input {h}x{w} not a multiple of {stride}"
        );
    }

    /// [`encode`](Self::encode) on NHWC activations.
    fn encode_nhwc(
        &self,
        modules: &[Conv3x3],
        rgb: RgbBranch,
        geo: Cow<Activations>,
    ) -> (Activations, Vec<Activations>) {
        let module = |branch, s, j| &modules[self.encoder_index(branch, s, j)];
        let stem = matches!(rgb, RgbBranch::Stem(_));
        let mut skips = Vec::new();
        let last = self.arch.convs_per_stage - 1;
        // Stage 0's first modules read the inputs.
        let (mut x_geo, mut x_rgb) = match rgb {
            RgbBranch::Image(rgb) if last == 0 => {
                let x_geo = module(1, 0, 0).apply(&geo);
                let x_rgb = module(0, 0, 0).apply_add(&rgb, &x_geo);
                (x_geo, x_rgb)
            }
            // The branches are independent until their sum: run side by
            // side, each fills the other's idle ends of a layer.
            RgbBranch::Image(rgb) => rayon::join(|| module(1, 0, 0).apply(&geo), || module(0, 0, 0).apply(&rgb)),
            RgbBranch::Stem(stem) => {
                // The rest of stage 0's depth branch, then its sum.
                let mut x_geo = module(1, 0, 0).apply(&geo);
                for j in 1..=last {
                    x_geo = module(1, 0, j).apply(&x_geo);
                }
                assert_eq!(
                    (stem.n, stem.c, stem.h, stem.w),
                    (x_geo.n, x_geo.c, x_geo.h, x_geo.w),
                    "RGB stem shape"
                );
                let mut x = stem.clone();
                x.add_assign(&x_geo);
                (x_geo, x)
            }
        };
        // The inputs are read: owned ones give their buffers back to the pool.
        drop(geo);
        for s in 0..self.arch.stages() {
            // Stage 0 starts at its second modules, or after it, from a stem.
            let first = match (s, stem) {
                (0, true) => last + 1,
                (0, false) => 1,
                _ => 0,
            };
            // Above the deepest stage, the stage's last modules also pool
            // their outputs while they are in cache.
            let pool = s + 1 < self.arch.stages();
            let (mut pooled_geo, mut pooled_rgb) = (None, None);
            for j in first..last {
                // Before the sum, the branches' modules are independent.
                (x_geo, x_rgb) = rayon::join(|| module(1, s, j).apply(&x_geo), || module(0, s, j).apply(&x_rgb));
            }
            if first <= last {
                // The stage's last RGB module adds the depth branch as it stores.
                if pool {
                    let (full, pooled) = module(1, s, last).apply_pooled(&x_geo, None);
                    (x_geo, pooled_geo) = (full, Some(pooled));
                    let (full, pooled) = module(0, s, last).apply_pooled(&x_rgb, Some(&x_geo));
                    (x_rgb, pooled_rgb) = (full, Some(pooled));
                } else {
                    x_geo = module(1, s, last).apply(&x_geo);
                    x_rgb = module(0, s, last).apply_add(&x_rgb, &x_geo);
                }
            }
            if pool {
                // (From a stem, stage 0 has no modules left to pool.)
                let pooled = pooled_rgb.unwrap_or_else(|| nhwc::maxpool(&x_rgb));
                skips.push(std::mem::replace(&mut x_rgb, pooled));
                x_geo = pooled_geo.unwrap_or_else(|| nhwc::maxpool(&x_geo));
            }
        }
        (x_rgb, skips)
    }

    /// The encoder in inference mode: the bottleneck (fused features of the
    /// deepest stage) and the skips (fused features of every other stage,
    /// shallowest first).
    fn encode(&self, rgb: &Tensor, geo: &Tensor) -> (Tensor, Vec<Tensor>) {
        self.check_input_size(rgb.h, rgb.w);
        let mut x_rgb = run_infer(&self.encoder[0][0][0], rgb);
        let mut x_geo = run_infer(&self.encoder[1][0][0], geo);
        let mut skips: Vec<Tensor> = Vec::new();
        for s in 0..self.arch.stages() {
            for j in 0..self.arch.convs_per_stage {
                if s == 0 && j == 0 {
                    continue; // done above, straight from the inputs
                }
                x_rgb = run_infer(&self.encoder[0][s][j], &x_rgb);
                x_geo = run_infer(&self.encoder[1][s][j], &x_geo);
            }
            x_rgb.add_assign(&x_geo);
            if s + 1 < self.arch.stages() {
                // The fused map is the skip; the pooled copy goes deeper.
                let pooled = maxpool_forward(&x_rgb).0;
                skips.push(std::mem::replace(&mut x_rgb, pooled));
                x_geo = maxpool_forward(&x_geo).0;
            }
        }
        (x_rgb, skips)
    }
}

/// The bytes of floats (to compare bit patterns with a memcmp).
fn as_bytes(v: &[f32]) -> &[u8] {
    // SAFETY: any f32 is four initialised bytes; u8 has no alignment.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) }
}

/// A conv module's batch norm on running statistics as a per-channel
/// scale and shift.
fn folded_batch_norm(m: &ConvModule) -> (Vec<f32>, Vec<f32>) {
    (0..m.conv.cout)
        .map(|c| {
            let s = m.bn.gamma[c] / (m.bn.running_var[c] + BN_EPS).sqrt();
            (s, m.bn.beta[c] - m.bn.running_mean[c] * s)
        })
        .unzip()
}

/// A conv module in inference mode: batch norm on running statistics,
/// folded into the convolution's epilogue with the ReLU.
fn run_infer(m: &ConvModule, x: &Tensor) -> Tensor {
    let (scale, shift) = folded_batch_norm(m);
    conv_affine_relu(x, &m.conv.weight, &scale, &shift, m.conv.cout)
}

fn push_module(out: &mut Vec<(String, Vec<f32>)>, p: &str, m: &ConvModule) {
    out.push((format!("{p}.weight"), m.conv.weight.clone()));
    out.push((format!("{p}.gamma"), m.bn.gamma.clone()));
    out.push((format!("{p}.beta"), m.bn.beta.clone()));
    out.push((format!("{p}.running_mean"), m.bn.running_mean.clone()));
    out.push((format!("{p}.running_var"), m.bn.running_var.clone()));
}

/// Where the NHWC encoder's RGB branch starts.
enum RgbBranch<'a> {
    /// The encoded colour image (owned: dropped once read).
    Image(Cow<'a, Activations>),
    /// The branch's first stage, computed already ([`Network::rgb_stem_nhwc`]).
    Stem(&'a Activations),
}
