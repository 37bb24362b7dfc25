//! The FuseNet-style network: two encoder branches (RGB; depth or height
//! with a validity mask) of `stages` groups of `convs_per_stage`
//! conv3x3 + batch norm + ReLU modules, the depth branch summed into the
//! RGB branch after every group, 2x2 max pooling between groups with a
//! skip connection at every downsampling step, a decoder of
//! (nearest 2x upsampling, two conv modules) per step with the skip added
//! after the first, dropout, and a 1x1 classifier to C classes.

use serde::{Deserialize, Serialize};

use super::ops::{
    BN_EPS, BatchNorm, BnCache, ConvWeights, Tensor, bn_backward, bn_forward_train, channel_stats, conv_affine_relu,
    conv_backward, conv_forward, dropout_mask, maxpool_backward, maxpool_forward, relu_backward, relu_inplace,
    upsample_backward, upsample_forward,
};
use crate::random::Rng;

/// The architecture (stored in every model file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArchConfig {
    /// Channels per encoder stage (one pooling between consecutive stages).
    pub widths: Vec<usize>,
    /// Conv modules per encoder stage (the seed: 8 modules over 4 stages).
    pub convs_per_stage: usize,
    /// Input channels of the RGB branch (3) and of the depth/height branch
    /// (value and validity mask: 2).
    pub rgb_channels: usize,
    pub geometry_channels: usize,
    pub classes: usize,
    pub dropout: f32,
    /// A global-context module at the bottleneck ([`GlobalContext`]): the
    /// mean of the deepest features over the whole input, through a small
    /// MLP, added back at every position, so every output sees the whole
    /// input. Views only: map labelling tiles a map and needs a bounded
    /// receptive field. (Not serialised when off, so older files and
    /// configuration hashes are unchanged.)
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub global_context: bool,
}

impl Default for ArchConfig {
    fn default() -> Self {
        ArchConfig {
            widths: vec![16, 32, 64, 128],
            convs_per_stage: 2,
            rgb_channels: 3,
            geometry_channels: 2,
            classes: crate::classes::NUM_CLASSES,
            dropout: 0.1,
            global_context: false,
        }
    }
}

impl ArchConfig {
    pub fn stages(&self) -> usize {
        self.widths.len()
    }

    /// Total downsampling factor; inputs are padded to multiples of it.
    pub fn stride(&self) -> usize {
        1 << (self.stages() - 1)
    }

    /// The input interval [lo, hi] (1-D, per axis) that output position `x`
    /// depends on, propagated backwards through the layers of the deepest
    /// path: a 3x3 conv widens by one pixel each side, nearest upsampling
    /// maps i to i / 2, a 2x2 pooling maps j to [2j, 2j + 1]. (Skips add
    /// shallower paths, whose intervals lie inside this one.)
    fn input_interval(&self, x: i64) -> (i64, i64) {
        let (mut lo, mut hi) = (x, x);
        let conv = |lo: &mut i64, hi: &mut i64| {
            *lo -= 1;
            *hi += 1;
        };
        for _ in 0..self.stages() - 1 {
            conv(&mut lo, &mut hi);
            conv(&mut lo, &mut hi);
            lo = lo.div_euclid(2);
            hi = hi.div_euclid(2);
        }
        for s in (0..self.stages()).rev() {
            for _ in 0..self.convs_per_stage {
                conv(&mut lo, &mut hi);
            }
            if s > 0 {
                lo *= 2;
                hi = 2 * hi + 1;
            }
        }
        (lo, hi)
    }

    /// Receptive field size (pixels along an axis) of the convolutions: the
    /// widest input interval an output depends on, over the pooling phases.
    /// With `global_context`, every output also depends on the whole input
    /// through the bottleneck's mean; this is the local part.
    pub fn receptive_field(&self) -> usize {
        let s = self.stride() as i64;
        (0..s)
            .map(|x| {
                let (lo, hi) = self.input_interval(x + 4 * s);
                (hi - lo + 1) as usize
            })
            .max()
            .expect("at least one phase")
    }

    /// Receptive-field radius r: an output depends on inputs up to r pixels
    /// away (the pooling phase makes the interval asymmetric, so this is
    /// the larger side, which can exceed (size - 1) / 2).
    pub fn receptive_radius(&self) -> usize {
        let s = self.stride() as i64;
        (0..s)
            .map(|p| {
                let x = p + 4 * s;
                let (lo, hi) = self.input_interval(x);
                (x - lo).max(hi - x) as usize
            })
            .max()
            .expect("at least one phase")
    }

    /// Multiply-accumulates x 2 of one forward pass on an h x w input.
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let mut total = 0.0;
        let mut px = (h * w) as f64;
        let conv = |cin: usize, cout: usize, px: f64| 2.0 * 9.0 * (cin * cout) as f64 * px;
        let (mut c_rgb, mut c_geo) = (self.rgb_channels, self.geometry_channels);
        for (s, &width) in self.widths.iter().enumerate() {
            for _ in 0..self.convs_per_stage {
                total += conv(c_rgb, width, px) + conv(c_geo, width, px);
                c_rgb = width;
                c_geo = width;
            }
            if s + 1 < self.stages() {
                px /= 4.0;
            }
        }
        for s in (0..self.stages() - 1).rev() {
            px *= 4.0;
            total += conv(self.widths[s + 1], self.widths[s], px) + conv(self.widths[s], self.widths[s], px);
        }
        let context = if self.global_context {
            let c = self.widths[self.stages() - 1] as f64;
            // The mean, the two layers and the broadcast sum.
            4.0 * c * c + 2.0 * c * px / (1u64 << (2 * (self.stages() - 1))) as f64
        } else {
            0.0
        };
        total + context + 2.0 * (self.widths[0] * self.classes) as f64 * px
    }

    /// Whether this architecture is `start`'s with stages appended, all
    /// else equal (dropout, not a weight, may differ): what `Network::grow`
    /// accepts.
    pub fn appends_stages_to(&self, start: &ArchConfig) -> bool {
        // A global-context module is as wide as the bottleneck: grow first, then add it.
        !self.global_context
            && self.stages() > start.stages()
            && ArchConfig {
                widths: self.widths[..start.stages()].to_vec(),
                dropout: start.dropout,
                ..self.clone()
            } == *start
    }

    /// Whether this architecture is `start`'s with wider stages (no width
    /// smaller, at least one larger), all else equal (dropout may differ):
    /// what `Network::widen` accepts.
    pub fn widens(&self, start: &ArchConfig) -> bool {
        !self.global_context
            && self.stages() == start.stages()
            && self.widths != start.widths
            && self.widths.iter().zip(&start.widths).all(|(new, old)| new >= old)
            && ArchConfig {
                widths: start.widths.clone(),
                dropout: start.dropout,
                ..self.clone()
            } == *start
    }

    /// Whether this architecture is `start`'s with a global-context module
    /// added, all else equal (dropout may differ): what
    /// `Network::add_global_context` accepts.
    pub fn adds_global_context_to(&self, start: &ArchConfig) -> bool {
        self.global_context
            && !start.global_context
            && ArchConfig {
                global_context: false,
                dropout: start.dropout,
                ..self.clone()
            } == *start
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.widths.is_empty() || self.widths.len() > 6 || self.widths.contains(&0) {
            return Err(format!(
                "widths must be 1 to 6 positive channel counts, got {:?}",
                self.widths
            ));
        }
        if self.convs_per_stage == 0 || self.convs_per_stage > 4 {
            return Err("convs_per_stage must be 1 to 4".into());
        }
        if self.rgb_channels != 3 || self.geometry_channels != 2 {
            return Err("inputs are RGB (3 channels) and geometry + validity mask (2 channels)".into());
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err("dropout must be in [0, 1)".into());
        }
        Ok(())
    }
}

/// What a pass-through reduce module outputs (`Network::grow`): small, so
/// the grown network computes what its start did, but positive, so its
/// ReLU passes gradient.
pub const PASS_THROUGH_SHIFT: f32 = 1e-3;

/// A conv module: conv3x3 (no bias: batch norm follows) + batch norm + ReLU.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvModule {
    pub conv: ConvWeights,
    pub bn: BatchNorm,
}

impl ConvModule {
    fn new(cin: usize, cout: usize, rng: &mut Rng) -> ConvModule {
        // He initialisation.
        let std = (2.0 / (cin * 9) as f64).sqrt();
        ConvModule {
            conv: ConvWeights {
                cin,
                cout,
                k: 3,
                weight: (0..cout * cin * 9).map(|_| (rng.normal() * std) as f32).collect(),
                bias: None,
            },
            bn: BatchNorm {
                gamma: vec![1.0; cout],
                beta: vec![0.0; cout],
                running_mean: vec![0.0; cout],
                running_var: vec![1.0; cout],
            },
        }
    }
}

/// Global context at the bottleneck (ParseNet / PSPNet's image-level
/// feature, in its cheapest form): per sample, the mean m of the deepest
/// fused features over all positions, a hidden layer a = ReLU(W1 m + b1)
/// and z = W2 a + b2 added to the features at every position. The
/// decoder then sees, everywhere, what the whole input holds (a keyboard's
/// keys look like a remote's buttons to a window smaller than the
/// keyboard). It costs two C x C products per sample. The output layer
/// starts at zero, so a network given the module first computes what it
/// did without it.
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalContext {
    /// C, the bottleneck's channels (hidden units too).
    pub channels: usize,
    /// W1 (C x C, row per hidden unit) and b1.
    pub hidden_weight: Vec<f32>,
    pub hidden_bias: Vec<f32>,
    /// W2 (C x C, row per output channel) and b2.
    pub out_weight: Vec<f32>,
    pub out_bias: Vec<f32>,
}

/// What the context module's backward pass needs: per sample, the mean
/// and the hidden activations (N x C each).
struct ContextCache {
    mean: Vec<f32>,
    hidden: Vec<f32>,
}

impl GlobalContext {
    fn new(channels: usize, rng: &mut Rng) -> GlobalContext {
        let std = (2.0 / channels as f64).sqrt();
        GlobalContext {
            channels,
            hidden_weight: (0..channels * channels).map(|_| (rng.normal() * std) as f32).collect(),
            hidden_bias: vec![0.0; channels],
            out_weight: vec![0.0; channels * channels],
            out_bias: vec![0.0; channels],
        }
    }

    /// Adds the context to `x` (N, C, H, W) in place.
    fn forward(&self, x: &mut Tensor) -> ContextCache {
        let c = self.channels;
        assert_eq!(x.c, c, "context module width");
        let plane = x.h * x.w;
        let mut mean = vec![0.0f32; x.n * c];
        for (m, values) in mean.iter_mut().zip(x.data.chunks_exact(plane)) {
            *m = (values.iter().map(|&v| f64::from(v)).sum::<f64>() / plane as f64) as f32;
        }
        let mut hidden = vec![0.0f32; x.n * c];
        let mut z = vec![0.0f32; c];
        for b in 0..x.n {
            let m = &mean[b * c..(b + 1) * c];
            let a = &mut hidden[b * c..(b + 1) * c];
            for (k, a_k) in a.iter_mut().enumerate() {
                let row = &self.hidden_weight[k * c..(k + 1) * c];
                *a_k = (self.hidden_bias[k] + dot(row, m)).max(0.0);
            }
            for (ch, z_ch) in z.iter_mut().enumerate() {
                *z_ch = self.out_bias[ch] + dot(&self.out_weight[ch * c..(ch + 1) * c], a);
            }
            for (ch, &shift) in z.iter().enumerate() {
                let start = (b * c + ch) * plane;
                for v in &mut x.data[start..start + plane] {
                    *v += shift;
                }
            }
        }
        ContextCache { mean, hidden }
    }

    /// Given the gradient `dy` of the module's output, turns it into the
    /// gradient of its input (the identity path plus the mean's share) and
    /// returns the gradients of W1, b1, W2, b2.
    fn backward(&self, dy: &mut Tensor, cache: &ContextCache) -> [Vec<f32>; 4] {
        let c = self.channels;
        let plane = dy.h * dy.w;
        let (mut dw1, mut db1) = (vec![0.0f32; c * c], vec![0.0f32; c]);
        let (mut dw2, mut db2) = (vec![0.0f32; c * c], vec![0.0f32; c]);
        let mut dz = vec![0.0f32; c];
        let mut dpre = vec![0.0f32; c];
        for b in 0..dy.n {
            for (ch, d) in dz.iter_mut().enumerate() {
                let start = (b * c + ch) * plane;
                *d = dy.data[start..start + plane].iter().map(|&v| f64::from(v)).sum::<f64>() as f32;
            }
            let a = &cache.hidden[b * c..(b + 1) * c];
            let m = &cache.mean[b * c..(b + 1) * c];
            for ch in 0..c {
                db2[ch] += dz[ch];
                for k in 0..c {
                    dw2[ch * c + k] += dz[ch] * a[k];
                }
            }
            for (k, d) in dpre.iter_mut().enumerate() {
                *d = if a[k] > 0.0 {
                    (0..c).map(|ch| self.out_weight[ch * c + k] * dz[ch]).sum()
                } else {
                    0.0
                };
            }
            for k in 0..c {
                db1[k] += dpre[k];
                for j in 0..c {
                    dw1[k * c + j] += dpre[k] * m[j];
                }
            }
            // dL/dm_j = sum_k W1[k, j] dpre_k, spread evenly over the positions.
            for j in 0..c {
                let dm: f32 = (0..c).map(|k| self.hidden_weight[k * c + j] * dpre[k]).sum();
                let share = dm / plane as f32;
                let start = (b * c + j) * plane;
                for v in &mut dy.data[start..start + plane] {
                    *v += share;
                }
            }
        }
        [dw1, db1, dw2, db2]
    }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// All parameters of the network.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    pub arch: ArchConfig,
    /// encoder[branch][stage][module]; branch 0 RGB, 1 geometry.
    pub encoder: [Vec<Vec<ConvModule>>; 2],
    /// The global-context module at the bottleneck (`arch.global_context`).
    pub context: Option<GlobalContext>,
    /// decoder[step] = [reduce, refine], step 0 the deepest.
    pub decoder: Vec<[ConvModule; 2]>,
    pub classifier: ConvWeights,
}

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

/// Gradients, with the same layout as the parameters (flattened).
pub type Gradients = Vec<Vec<f32>>;

impl Network {
    pub fn new(arch: ArchConfig, seed: u64) -> Network {
        let mut rng = Rng::derived(seed, "segnet-init", 0);
        let branch = |cin0: usize, rng: &mut Rng| {
            let mut cin = cin0;
            arch.widths
                .iter()
                .map(|&w| {
                    (0..arch.convs_per_stage)
                        .map(|_| {
                            let m = ConvModule::new(cin, w, rng);
                            cin = w;
                            m
                        })
                        .collect()
                })
                .collect::<Vec<Vec<ConvModule>>>()
        };
        let rgb = branch(arch.rgb_channels, &mut rng);
        let geo = branch(arch.geometry_channels, &mut rng);
        let decoder = (0..arch.stages() - 1)
            .rev()
            .map(|s| {
                [
                    ConvModule::new(arch.widths[s + 1], arch.widths[s], &mut rng),
                    ConvModule::new(arch.widths[s], arch.widths[s], &mut rng),
                ]
            })
            .collect();
        let c0 = arch.widths[0];
        let std = (1.0 / c0 as f64).sqrt();
        let classifier = ConvWeights {
            cin: c0,
            cout: arch.classes,
            k: 1,
            weight: (0..arch.classes * c0).map(|_| (rng.normal() * std) as f32).collect(),
            bias: Some(vec![0.0; arch.classes]),
        };
        // Drawn last, so a network without it initialises as before.
        let context = arch
            .global_context
            .then(|| GlobalContext::new(arch.widths[arch.stages() - 1], &mut rng));
        Network {
            arch,
            encoder: [rgb, geo],
            context,
            decoder,
            classifier,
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

    pub fn parameter_count(&self) -> usize {
        self.named_tensors()
            .iter()
            .filter(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var"))
            .map(|(_, v)| v.len())
            .sum()
    }

    /// Inference: logits (N, C, H, W) of inputs whose H and W are multiples
    /// of the stride (batch norm on running statistics, no dropout).
    pub fn infer(&self, rgb: &Tensor, geo: &Tensor) -> Tensor {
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

    /// The encoder in inference mode: the bottleneck (fused features of the
    /// deepest stage) and the skips (fused features of every other stage,
    /// shallowest first).
    fn encode(&self, rgb: &Tensor, geo: &Tensor) -> (Tensor, Vec<Tensor>) {
        let stride = self.arch.stride();
        assert!(
            rgb.h % stride == 0 && rgb.w % stride == 0,
            "input {}x{} not a multiple of {stride}",
            rgb.h,
            rgb.w
        );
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

    /// A deeper network grown from a trained one (fine-tuning with a larger
    /// receptive field): `arch` is `start`'s architecture with more stages
    /// appended. The start's encoder stages, decoder steps and classifier
    /// are copied; the new stages are freshly initialised (seeded), and the
    /// new decoder step that meets the start's bottleneck begins as a pass
    /// through, so the grown network first computes what the start did:
    /// its reduce module's batch-norm scale and shift are zero (it adds
    /// nothing until training gives it a scale, as in zero-initialised
    /// residual blocks), and its refine module is an identity convolution
    /// whose batch norm undoes the normalisation with the statistics of the
    /// start's bottleneck on the calibration batch `rgb`, `geo` (exact in
    /// inference mode, where the bottleneck, a sum of ReLU outputs, is
    /// never negative; close in training mode).
    pub fn grow(start: &Network, arch: ArchConfig, seed: u64, rgb: &Tensor, geo: &Tensor) -> Result<Network, String> {
        arch.validate()?;
        let old = start.arch.stages();
        if !arch.appends_stages_to(&start.arch) {
            return Err(refusal("grow", &start.arch, &arch, "append stages"));
        }
        let added = arch.stages() - old;
        let mut net = Network::new(arch, seed);
        for b in 0..2 {
            for s in 0..old {
                net.encoder[b][s] = start.encoder[b][s].clone();
            }
        }
        for (d, step) in start.decoder.iter().enumerate() {
            net.decoder[d + added] = step.clone();
        }
        net.classifier = start.classifier.clone();
        // The copied stages alone give the start's bottleneck.
        let (_, skips) = net.encode(rgb, geo);
        let x = &skips[old - 1];
        let [reduce, refine] = &mut net.decoder[added - 1];
        // Scale 0 and a small positive shift: the module outputs the
        // constant PASS_THROUGH_SHIFT, so its ReLU is on and passes the
        // gradient that makes the scale grow. (Scale and shift both 0 kill
        // it for good: ReLU(0) passes no gradient. The files grown before
        // this have such a dead module; `revive_pass_through` mends them.)
        reduce.bn.gamma.fill(0.0);
        reduce.bn.beta.fill(PASS_THROUGH_SHIFT);
        let c = refine.conv.cout;
        refine.conv.weight.fill(0.0);
        for ch in 0..c {
            refine.conv.weight[ch * c * 9 + ch * 9 + 4] = 1.0; // centre tap
        }
        for (ch, (mean, var)) in channel_stats(x).into_iter().enumerate() {
            // The refine module sees the skip plus the shift; its running
            // mean takes the shift back out.
            refine.bn.running_mean[ch] = mean + PASS_THROUGH_SHIFT;
            refine.bn.running_var[ch] = var;
            refine.bn.gamma[ch] = (var + BN_EPS).sqrt();
            refine.bn.beta[ch] = mean;
        }
        Ok(net)
    }

    /// Decoder steps whose first (reduce) module is dead: batch-norm scale
    /// and shift all zero, so it outputs ReLU(0) = 0 and passes no
    /// gradient, and the encoder stage below it never learns (what
    /// `grow` made before its pass-through had a shift).
    pub fn dead_reduce_modules(&self) -> Vec<usize> {
        self.decoder
            .iter()
            .enumerate()
            .filter(|(_, [reduce, _])| {
                reduce.bn.gamma.iter().all(|&g| g == 0.0) && reduce.bn.beta.iter().all(|&b| b == 0.0)
            })
            .map(|(d, _)| d)
            .collect()
    }

    /// Brings dead reduce modules (`dead_reduce_modules`) to life as
    /// `grow` now starts them: shift PASS_THROUGH_SHIFT, so the ReLU passes
    /// gradient, and the refine module that reads it takes the shift back
    /// out of its running mean (by the shift times the sum of each output
    /// channel's weights: exact away from the border, where zero padding
    /// drops taps, so the function moves there by about the shift).
    /// Returns the steps revived.
    pub fn revive_pass_through(&mut self) -> Vec<usize> {
        let dead = self.dead_reduce_modules();
        for &d in &dead {
            let [reduce, refine] = &mut self.decoder[d];
            reduce.bn.beta.fill(PASS_THROUGH_SHIFT);
            let per_out = refine.conv.cin * refine.conv.k * refine.conv.k;
            for (co, mean) in refine.bn.running_mean.iter_mut().enumerate() {
                let taps: f32 = refine.conv.weight[co * per_out..(co + 1) * per_out].iter().sum();
                *mean += PASS_THROUGH_SHIFT * taps;
            }
        }
        dead
    }

    /// A wider network made from a trained one (fine-tuning with more
    /// channels), computing the same function (Net2Net's "wider"
    /// operation): `arch` is `start`'s architecture with some widths
    /// larger. A widened stage keeps the start's channels and adds copies
    /// of randomly chosen ones (seeded): each copy takes its source's
    /// incoming weights and batch-norm parameters and statistics, so it
    /// computes the same activation, in training mode too; every layer that
    /// reads a copied channel splits the source's outgoing weight between
    /// the source and its copies in random shares that sum to one, so the
    /// sum it computes is unchanged while the copies get different
    /// gradients and drift apart (equal shares would keep them equal
    /// forever). One channel map per stage serves both branches, the
    /// fusion sum, the skip and the decoder at that resolution, so the
    /// element-wise sums add matching channels.
    pub fn widen(start: &Network, arch: ArchConfig, seed: u64) -> Result<Network, String> {
        arch.validate()?;
        if !arch.widens(&start.arch) {
            return Err(refusal(
                "widen",
                &start.arch,
                &arch,
                "have the same stages, none narrower, at least one wider,",
            ));
        }
        let mut rng = Rng::derived(seed, "segnet-widen", 0);
        let maps: Vec<ChannelMap> = start
            .arch
            .widths
            .iter()
            .zip(&arch.widths)
            .map(|(&old, &new)| ChannelMap::widened(old, new, &mut rng))
            .collect();
        let inputs = [
            ChannelMap::identity(arch.rgb_channels),
            ChannelMap::identity(arch.geometry_channels),
        ];
        let stages = arch.stages();
        let mut encoder: [Vec<Vec<ConvModule>>; 2] = [Vec::new(), Vec::new()];
        for (b, branch) in start.encoder.iter().enumerate() {
            for (s, stage) in branch.iter().enumerate() {
                let modules = stage
                    .iter()
                    .enumerate()
                    .map(|(j, m)| {
                        let from = match (s, j) {
                            (0, 0) => &inputs[b],
                            (_, 0) => &maps[s - 1],
                            _ => &maps[s],
                        };
                        m.widened(from, &maps[s], &mut rng)
                    })
                    .collect();
                encoder[b].push(modules);
            }
        }
        let decoder = start
            .decoder
            .iter()
            .enumerate()
            .map(|(d, [reduce, refine])| {
                let s = stages - 2 - d;
                [
                    reduce.widened(&maps[s + 1], &maps[s], &mut rng),
                    refine.widened(&maps[s], &maps[s], &mut rng),
                ]
            })
            .collect();
        let classifier = widen_conv(
            &start.classifier,
            &maps[0],
            &ChannelMap::identity(arch.classes),
            &mut rng,
        );
        Ok(Network {
            arch,
            encoder,
            context: None,
            decoder,
            classifier,
        })
    }

    /// A trained network given a global-context module (fine-tuning with
    /// whole-input context): `arch` is `start`'s with `global_context`.
    /// Every layer is copied; the module's output layer starts at zero, so
    /// the network first computes what the start did, in training mode
    /// too, while its hidden layer starts random (seeded) so that the output
    /// layer's first gradients are not zero.
    pub fn add_global_context(start: &Network, arch: ArchConfig, seed: u64) -> Result<Network, String> {
        arch.validate()?;
        if !arch.adds_global_context_to(&start.arch) {
            return Err(refusal(
                "add a global-context module to",
                &start.arch,
                &arch,
                "set global_context (the start has none)",
            ));
        }
        let mut rng = Rng::derived(seed, "segnet-context", 0);
        let channels = arch.widths[arch.stages() - 1];
        Ok(Network {
            arch,
            context: Some(GlobalContext::new(channels, &mut rng)),
            ..start.clone()
        })
    }

    /// Training forward pass: logits and what backward needs.
    fn forward_train(&mut self, rgb: &Tensor, geo: &Tensor, dropout_seed: u32, step: u32) -> (Tensor, ForwardCache) {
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
        let mut out = Vec::new();
        for branch in enc_grads {
            for stage in branch {
                for g in stage {
                    out.extend(g);
                }
            }
        }
        for step in dec_grads {
            for g in step {
                out.extend(g);
            }
        }
        out.push(dw_cls);
        out.push(db_cls);
        out.extend(context_grads.into_iter().flatten());
        out
    }
}

/// A conv module in inference mode: batch norm on running statistics,
/// folded into the convolution's epilogue with the ReLU.
/// Why `Network::grow` or `widen` (`verb`) refuses to turn `start` into
/// `arch`: the new architecture must `rule` and keep everything else.
fn refusal(verb: &str, start: &ArchConfig, arch: &ArchConfig, rule: &str) -> String {
    format!(
        "cannot {verb} widths {:?} ({} conv modules per stage, {} classes) into {:?} ({} per stage, {} classes): \
         the new architecture must {rule} and keep everything else",
        start.widths, start.convs_per_stage, start.classes, arch.widths, arch.convs_per_stage, arch.classes
    )
}

/// Where the channels of a widened layer come from (`Network::widen`).
struct ChannelMap {
    /// `source[j]`: the start's channel that new channel j copies.
    source: Vec<usize>,
    /// `copies[i]`: the new channels that copy the start's channel i
    /// (i itself first).
    copies: Vec<Vec<usize>>,
}

impl ChannelMap {
    fn identity(n: usize) -> ChannelMap {
        ChannelMap::from_source((0..n).collect(), n)
    }

    /// `old` channels kept, `new - old` copies of random ones added.
    fn widened(old: usize, new: usize, rng: &mut Rng) -> ChannelMap {
        let source = (0..new)
            .map(|j| if j < old { j } else { rng.below(old as u64) as usize })
            .collect();
        ChannelMap::from_source(source, old)
    }

    fn from_source(source: Vec<usize>, old: usize) -> ChannelMap {
        let mut copies = vec![Vec::new(); old];
        for (j, &i) in source.iter().enumerate() {
            copies[i].push(j);
        }
        ChannelMap { source, copies }
    }
}

impl ConvModule {
    fn widened(&self, inputs: &ChannelMap, outputs: &ChannelMap, rng: &mut Rng) -> ConvModule {
        let pick = |v: &[f32]| outputs.source.iter().map(|&o| v[o]).collect::<Vec<f32>>();
        ConvModule {
            conv: widen_conv(&self.conv, inputs, outputs, rng),
            bn: BatchNorm {
                gamma: pick(&self.bn.gamma),
                beta: pick(&self.bn.beta),
                running_mean: pick(&self.bn.running_mean),
                running_var: pick(&self.bn.running_var),
            },
        }
    }
}

/// A convolution reading `inputs`' channels and writing `outputs`': an
/// output copies its source's filter, and each input weight is split
/// between the input's copies in random shares that sum to one.
fn widen_conv(conv: &ConvWeights, inputs: &ChannelMap, outputs: &ChannelMap, rng: &mut Rng) -> ConvWeights {
    let taps = conv.k * conv.k;
    let (cin, cout) = (inputs.source.len(), outputs.source.len());
    let mut weight = vec![0.0f32; cout * cin * taps];
    let mut shares = Vec::new();
    for (co, &o) in outputs.source.iter().enumerate() {
        for (i, copies) in inputs.copies.iter().enumerate() {
            for t in 0..taps {
                let w = conv.weight[(o * conv.cin + i) * taps + t];
                shares.clear();
                shares.extend(copies.iter().map(|_| rng.uniform_f32(0.5, 1.5)));
                let total: f32 = shares.iter().sum();
                for (&ci, &share) in copies.iter().zip(&shares) {
                    weight[(co * cin + ci) * taps + t] = w * (share / total);
                }
            }
        }
    }
    ConvWeights {
        cin,
        cout,
        k: conv.k,
        weight,
        bias: conv
            .bias
            .as_ref()
            .map(|b| outputs.source.iter().map(|&o| b[o]).collect()),
    }
}

fn run_infer(m: &ConvModule, x: &Tensor) -> Tensor {
    let (scale, shift): (Vec<f32>, Vec<f32>) = (0..m.conv.cout)
        .map(|c| {
            let s = m.bn.gamma[c] / (m.bn.running_var[c] + BN_EPS).sqrt();
            (s, m.bn.beta[c] - m.bn.running_mean[c] * s)
        })
        .unzip();
    conv_affine_relu(x, &m.conv.weight, &scale, &shift, m.conv.cout)
}

fn push_module(out: &mut Vec<(String, Vec<f32>)>, p: &str, m: &ConvModule) {
    out.push((format!("{p}.weight"), m.conv.weight.clone()));
    out.push((format!("{p}.gamma"), m.bn.gamma.clone()));
    out.push((format!("{p}.beta"), m.bn.beta.clone()));
    out.push((format!("{p}.running_mean"), m.bn.running_mean.clone()));
    out.push((format!("{p}.running_var"), m.bn.running_var.clone()));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segnet::loss::cross_entropy;

    fn small() -> ArchConfig {
        ArchConfig {
            widths: vec![3, 4, 5],
            convs_per_stage: 1,
            dropout: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn receptive_field_of_small_stacks_by_hand() {
        let one = ArchConfig {
            widths: vec![4],
            convs_per_stage: 1,
            ..Default::default()
        };
        assert_eq!((one.receptive_field(), one.receptive_radius()), (3, 1));
        let two = ArchConfig {
            convs_per_stage: 2,
            ..one.clone()
        };
        assert_eq!((two.receptive_field(), two.receptive_radius()), (5, 2));
        // Two stages, one conv each: output x at stride 1 sees x-2..x+2 after
        // the decoder's two convs; upsampling maps that to cells (x-2)/2 ..
        // (x+2)/2, the stride-2 conv widens by one cell, pooling spans two
        // pixels per cell, and the first conv one more pixel each side. For
        // even x: cells x/2-2 .. x/2+2 -> pixels x-4 .. x+5 -> x-5 .. x+6.
        let pooled = ArchConfig {
            widths: vec![4, 4],
            convs_per_stage: 1,
            ..Default::default()
        };
        assert_eq!(pooled.input_interval(10), (5, 16));
        assert_eq!(pooled.input_interval(11), (5, 16));
        assert_eq!(pooled.receptive_field(), 12);
        assert_eq!(pooled.receptive_radius(), 6);
        let d = ArchConfig::default();
        assert!(
            d.receptive_field() >= 90 && d.receptive_field() <= 110,
            "{}",
            d.receptive_field()
        );
    }

    fn random_input(rng: &mut Rng, n: usize, c: usize, h: usize, w: usize) -> Tensor {
        Tensor::from_vec(
            n,
            c,
            h,
            w,
            (0..n * c * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
        )
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        a.data
            .iter()
            .zip(&b.data)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    }

    /// Batch-norm statistics and affine parameters like a trained network's.
    fn randomise_batch_norm(net: &mut Network, rng: &mut Rng) {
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
    fn assert_same_function(a: &Network, b: &Network, rgb: &Tensor, geo: &Tensor, tolerance: f32) -> (Tensor, f32) {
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

    /// A grown network first computes what its start did (inference mode),
    /// whatever batch calibrates it; the appended stage is really there.
    #[test]
    fn grown_network_starts_as_its_start() {
        let mut rng = Rng::new(9);
        let mut start = Network::new(small(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let deeper = ArchConfig {
            widths: vec![3, 4, 5, 6],
            ..small()
        };
        let (calib_rgb, calib_geo) = (
            random_input(&mut rng, 2, 3, 16, 24),
            random_input(&mut rng, 2, 2, 16, 24),
        );
        let grown = Network::grow(&start, deeper.clone(), 7, &calib_rgb, &calib_geo).expect("grows");
        assert_eq!(grown.arch.stages(), 4);
        assert_eq!(grown.decoder.len(), 3);
        assert!(grown.arch.receptive_field() > start.arch.receptive_field());
        let (rgb, geo) = (
            random_input(&mut rng, 1, 3, 32, 16),
            random_input(&mut rng, 1, 2, 32, 16),
        );
        let (a, scale) = assert_same_function(&start, &grown, &rgb, &geo, 1e-4);
        // Once the new reduce module has a scale, the new stage contributes.
        let mut live = grown.clone();
        live.decoder[0][0].bn.gamma.fill(1.0);
        let c = live.infer(&rgb, &geo);
        let moved = max_abs_diff(&a, &c);
        assert!(moved > 1e-3 * scale, "the appended stage changes nothing ({moved})");
        // And training reaches it: the pass-through's scale gets a gradient
        // at once, and after a few Adam steps so does the new encoder stage
        // (parameters 25 and 9: decoder step 0's reduce scale, the RGB
        // branch's stage-3 weights).
        let labels: Vec<u8> = (0..2 * 16 * 24).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let mut learning = grown.clone();
        let mut adam = crate::segnet::optim::Adam::default();
        let config = crate::segnet::optim::AdamConfig {
            lr: 1e-2,
            ..Default::default()
        };
        let norm = |g: &[f32]| g.iter().map(|v| v.abs()).sum::<f32>();
        for step in 0..3 {
            let (_, grads) = learning.train_step(&calib_rgb, &calib_geo, 1, step, loss);
            assert!(
                norm(&grads[25]) > 0.0,
                "step {step}: the pass-through's scale gets no gradient"
            );
            if step == 2 {
                assert!(norm(&grads[9]) > 0.0, "the new encoder stage gets no gradient");
            }
            adam.step(&config, &mut learning.parameters_mut(), &grads);
        }
        assert!(grown.dead_reduce_modules().is_empty());
        // Anything but appended stages is refused.
        for bad in [
            small(),
            ArchConfig {
                widths: vec![3, 5, 5, 6],
                ..small()
            },
            ArchConfig {
                convs_per_stage: 2,
                ..deeper.clone()
            },
            ArchConfig { classes: 3, ..deeper },
        ] {
            let err = Network::grow(&start, bad.clone(), 7, &calib_rgb, &calib_geo).expect_err("refused");
            assert!(err.contains("cannot grow"), "{bad:?}: {err}");
        }
    }

    /// A widened network computes what its start did, in inference and in
    /// training mode, yet its copied channels learn apart; anything but
    /// wider stages is refused.
    #[test]
    fn widened_network_computes_what_its_start_did() {
        let mut rng = Rng::new(11);
        let arch = ArchConfig {
            convs_per_stage: 2,
            ..small()
        };
        let mut start = Network::new(arch.clone(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let wider = ArchConfig {
            widths: vec![3, 7, 11],
            ..arch.clone()
        };
        let wide = Network::widen(&start, wider.clone(), 7).expect("widens");
        assert_eq!(wide.arch, wider);
        assert!(wide.parameter_count() > start.parameter_count());
        let (rgb, geo) = (
            random_input(&mut rng, 2, 3, 16, 24),
            random_input(&mut rng, 2, 2, 16, 24),
        );
        assert_same_function(&start, &wide, &rgb, &geo, 1e-5);
        // Training mode (batch statistics): the same loss.
        let labels: Vec<u8> = (0..2 * 16 * 24).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let (mut s_train, mut w_train) = (start.clone(), wide.clone());
        let (l_start, _) = s_train.train_step(&rgb, &geo, 1, 0, loss);
        let (l_wide, grads) = w_train.train_step(&rgb, &geo, 1, 0, loss);
        assert!((l_start - l_wide).abs() <= 1e-5 * l_start, "{l_start} vs {l_wide}");
        // Stage 1's first RGB module (parameter 7 is its batch-norm scale):
        // channel 4 onwards are copies, whose source has the same scale;
        // the random shares give them a different gradient.
        let gamma = &wide.encoder[0][1][0].bn.gamma;
        let grad = &grads[7];
        assert_eq!(grad.len(), 7);
        for copy in 4..7 {
            let source = (0..4).find(|&i| gamma[i] == gamma[copy]).expect("a copy has a source");
            let gap = (grad[copy] - grad[source]).abs();
            assert!(
                gap > 1e-3 * grad[source].abs().max(1e-6),
                "copy {copy} and source {source} get the same gradient {}",
                grad[copy]
            );
        }
        // The same seed widens the same way.
        assert_eq!(Network::widen(&start, wider.clone(), 7).unwrap(), wide);
        for bad in [
            arch.clone(),
            ArchConfig {
                widths: vec![3, 3, 11],
                ..arch.clone()
            },
            ArchConfig {
                widths: vec![3, 7, 11, 11],
                ..arch.clone()
            },
            ArchConfig {
                convs_per_stage: 1,
                ..wider.clone()
            },
            ArchConfig { classes: 3, ..wider },
        ] {
            let err = Network::widen(&start, bad.clone(), 7).expect_err("refused");
            assert!(err.contains("cannot widen"), "{bad:?}: {err}");
        }
    }

    /// A reduce module with batch-norm scale and shift 0 (what `grow` made
    /// before) is dead: no gradient reaches it or the stage below. Revived,
    /// it learns, and the function moves by about the pass-through shift.
    #[test]
    fn dead_pass_through_is_found_and_revived() {
        let mut rng = Rng::new(21);
        let mut start = Network::new(small(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let deeper = ArchConfig {
            widths: vec![3, 4, 5, 6],
            ..small()
        };
        let (rgb, geo) = (
            random_input(&mut rng, 2, 3, 16, 24),
            random_input(&mut rng, 2, 2, 16, 24),
        );
        let mut dead = Network::grow(&start, deeper, 7, &rgb, &geo).expect("grows");
        // As the old pass-through: shift 0; and a refine module that has
        // learnt (random weights), as in a trained file.
        dead.decoder[0][0].bn.beta.fill(0.0);
        for w in dead.decoder[0][1].conv.weight.iter_mut() {
            *w = rng.uniform_f32(-0.3, 0.3);
        }
        assert_eq!(dead.dead_reduce_modules(), vec![0]);
        let labels: Vec<u8> = (0..2 * 16 * 24).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let norm = |g: &[f32]| g.iter().map(|v| v.abs()).sum::<f32>();
        let (_, grads) = dead.clone().train_step(&rgb, &geo, 1, 0, loss);
        assert_eq!((norm(&grads[25]), norm(&grads[26]), norm(&grads[9])), (0.0, 0.0, 0.0));
        let mut revived = dead.clone();
        assert_eq!(revived.revive_pass_through(), vec![0]);
        assert!(revived.dead_reduce_modules().is_empty());
        assert!(revived.revive_pass_through().is_empty(), "a live module is left alone");
        let (_, grads) = revived.clone().train_step(&rgb, &geo, 1, 0, loss);
        assert!(norm(&grads[25]) > 0.0, "the revived scale gets no gradient");
        // The running mean takes the shift back out: equal in the
        // interior, and within a few shifts at the border.
        let (a, b) = (dead.infer(&rgb, &geo), revived.infer(&rgb, &geo));
        let worst = max_abs_diff(&a, &b);
        let scale = a.data.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(
            worst > 0.0 && worst <= 0.05 * scale,
            "revived network moved by {worst} (scale {scale})"
        );
    }

    /// A network given a global-context module computes what its start did
    /// (inference and training mode); once the module's output layer has
    /// weights, one pixel moves outputs beyond the convolutions' receptive
    /// field; anything but adding the module is refused.
    #[test]
    fn global_context_starts_as_its_start_and_sees_the_whole_input() {
        let mut rng = Rng::new(13);
        let mut start = Network::new(small(), 4);
        randomise_batch_norm(&mut start, &mut rng);
        let arch = ArchConfig {
            global_context: true,
            ..small()
        };
        let net = Network::add_global_context(&start, arch.clone(), 7).expect("adds the module");
        assert_eq!(net.parameter_count(), start.parameter_count() + 2 * (5 * 5 + 5));
        let (h, w) = (64, 64);
        let (rgb, geo) = (random_input(&mut rng, 2, 3, h, w), random_input(&mut rng, 2, 2, h, w));
        assert_same_function(&start, &net, &rgb, &geo, 1e-6);
        let labels: Vec<u8> = (0..2 * h * w).map(|_| rng.below(4) as u8).collect();
        let loss = |l: &Tensor| cross_entropy(l, &labels, &[1.0; 4]);
        let (l_start, _) = start.clone().train_step(&rgb, &geo, 1, 0, loss);
        let (l_net, grads) = net.clone().train_step(&rgb, &geo, 1, 0, loss);
        assert!((l_start - l_net).abs() <= 1e-6 * l_start, "{l_start} vs {l_net}");
        // The output layer learns first (the hidden layer's gradient goes
        // through it, zero at the start).
        let n = grads.len();
        assert!(
            grads[n - 2].iter().any(|g| g.abs() > 0.0),
            "no gradient for the output layer"
        );
        // With weights in the output layer, a pixel in one corner moves
        // the logits in the opposite corner, far outside the receptive
        // field of the convolutions (which the start respects).
        let mut live = net.clone();
        let g = live.context.as_mut().expect("has the module");
        for v in g.out_weight.iter_mut().chain(&mut g.out_bias) {
            *v = rng.uniform_f32(-0.5, 0.5);
        }
        let (r, patch) = (small().receptive_radius(), 8);
        assert!(r + patch < h, "the test image must exceed the receptive field ({r})");
        let one = |x: &Tensor| Tensor::from_vec(1, x.c, h, w, x.data[..x.c * h * w].to_vec());
        let (rgb1, geo1) = (one(&rgb), one(&geo));
        // A patch, not one pixel: pooling may drop a single pixel's change.
        let mut poked = rgb1.clone();
        for c in 0..3 {
            for y in 0..patch {
                for x in 0..patch {
                    poked.data[(c * h + y) * w + x] = rng.uniform_f32(-3.0, 3.0);
                }
            }
        }
        // The largest change of a logit beyond the patch's reach (a single
        // position may sit behind ReLUs that are off).
        let far_change = |net: &Network| {
            let (a, b) = (net.infer(&rgb1, &geo1), net.infer(&poked, &geo1));
            let mut most = 0.0f32;
            for c in 0..4 {
                for y in patch + r..h {
                    for x in patch + r..w {
                        most = most.max((a.at(0, c, y, x) - b.at(0, c, y, x)).abs());
                    }
                }
            }
            most
        };
        assert_eq!(far_change(&start), 0.0, "the start is local");
        let moved = far_change(&live);
        assert!(moved > 1e-4, "the context does not carry the patch ({moved})");
        // Anything else is refused: a start that has one, other widths, and
        // growing or widening into a network with the module.
        for (start_arch, bad) in [
            (arch.clone(), arch.clone()),
            (
                small(),
                ArchConfig {
                    widths: vec![3, 4, 6],
                    ..arch.clone()
                },
            ),
        ] {
            let from = Network::new(start_arch, 1);
            let err = Network::add_global_context(&from, bad.clone(), 7).expect_err("refused");
            assert!(err.contains("cannot add a global-context module"), "{bad:?}: {err}");
        }
        let deeper = ArchConfig {
            widths: vec![3, 4, 5, 6],
            ..arch.clone()
        };
        assert!(Network::grow(&start, deeper, 7, &rgb, &geo).is_err());
        let wider = ArchConfig {
            widths: vec![3, 4, 7],
            ..arch
        };
        assert!(Network::widen(&start, wider, 7).is_err());
    }

    /// Checks a network's backward pass against central finite
    /// differences on a small batch, for every third parameter vector and
    /// those in `also` (three entries of each).
    fn check_gradients(net: &Network, also: std::ops::Range<usize>) {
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
}
