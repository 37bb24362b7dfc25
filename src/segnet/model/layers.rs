//! The layers the network is made of: the conv module (conv3x3 + batch
//! norm + ReLU) and the global-context module.

use super::*;

/// What a pass-through reduce module outputs (`Network::grow`): small, so
/// the grown network computes what its start did, but positive, so its
/// ReLU passes gradient.
pub const PASS_THROUGH_SHIFT: f32 = 1e-3;

/// A conv module: conv3x3 (no bias: batch norm follows) + batch norm + ReLU.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvModule {
    /// The 3x3 convolution (no bias).
    pub conv: ConvWeights,
    /// Its batch norm.
    pub bn: BatchNorm,
}

impl ConvModule {
    /// `draw(std)` gives each weight: a N(0, std²) draw for He
    /// initialisation, or 0 for a shape that a file's tensors fill.
    pub(super) fn new(cin: usize, cout: usize, draw: &mut dyn FnMut(f64) -> f32) -> ConvModule {
        // He initialisation.
        let std = (2.0 / (cin * 9) as f64).sqrt();
        ConvModule {
            conv: ConvWeights {
                cin,
                cout,
                k: 3,
                weight: (0..cout * cin * 9).map(|_| draw(std)).collect(),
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
    /// b1.
    pub hidden_bias: Vec<f32>,
    /// W2 (C x C, row per output channel) and b2.
    pub out_weight: Vec<f32>,
    /// b2.
    pub out_bias: Vec<f32>,
}

/// What the context module's backward pass needs: per sample, the mean
/// and the hidden activations (N x C each).
pub(super) struct ContextCache {
    mean: Vec<f32>,
    hidden: Vec<f32>,
}

impl GlobalContext {
    /// `draw` as for [`ConvModule::new`].
    pub(super) fn new(channels: usize, draw: &mut dyn FnMut(f64) -> f32) -> GlobalContext {
        let std = (2.0 / channels as f64).sqrt();
        GlobalContext {
            channels,
            hidden_weight: (0..channels * channels).map(|_| draw(std)).collect(),
            hidden_bias: vec![0.0; channels],
            out_weight: vec![0.0; channels * channels],
            out_bias: vec![0.0; channels],
        }
    }

    /// Adds the context to `x` (N, C, H, W) in place.
    pub(super) fn forward(&self, x: &mut Tensor) -> ContextCache {
        let c = self.channels;
        assert_eq!(x.c, c, "context module width");
        let plane = x.h * x.w;
        let mut mean = vec![0.0f32; x.n * c];
        for (m, values) in mean.iter_mut().zip(x.data.chunks_exact(plane)) {
            *m = (values.iter().map(|&v| f64::from(v)).sum::<f64>() / plane as f64) as f32;
        }
        let (hidden, z) = self.hidden_and_shifts(&mean, x.n);
        for (values, &shift) in x.data.chunks_exact_mut(plane).zip(&z) {
            values.iter_mut().for_each(|v| *v += shift);
        }
        ContextCache { mean, hidden }
    }

    /// What [`forward`](Self::forward) adds to each channel of each sample
    /// (`[b * C + ch]`), given the channel means (`[b * C + ch]`).
    pub(super) fn shifts(&self, mean: &[f32], n: usize) -> Vec<f32> {
        self.hidden_and_shifts(mean, n).1
    }

    /// The hidden activations and the shifts, per sample.
    fn hidden_and_shifts(&self, mean: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        let c = self.channels;
        let mut hidden = vec![0.0f32; n * c];
        let mut z = vec![0.0f32; n * c];
        for b in 0..n {
            let m = &mean[b * c..(b + 1) * c];
            let a = &mut hidden[b * c..(b + 1) * c];
            for (k, a_k) in a.iter_mut().enumerate() {
                let row = &self.hidden_weight[k * c..(k + 1) * c];
                *a_k = (self.hidden_bias[k] + dot(row, m)).max(0.0);
            }
            for (ch, z_ch) in z[b * c..(b + 1) * c].iter_mut().enumerate() {
                *z_ch = self.out_bias[ch] + dot(&self.out_weight[ch * c..(ch + 1) * c], a);
            }
        }
        (hidden, z)
    }

    /// Given the gradient `dy` of the module's output, turns it into the
    /// gradient of its input (the identity path plus the mean's share) and
    /// returns the gradients of W1, b1, W2, b2.
    pub(super) fn backward(&self, dy: &mut Tensor, cache: &ContextCache) -> [Vec<f32>; 4] {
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
