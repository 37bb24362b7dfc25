//! The network's operations, forward and backward, on NCHW f32 tensors:
//! 3x3 / 1x1 convolution (im2col + GEMM over row tiles, in parallel),
//! batch normalisation, ReLU, 2x2 max pooling, nearest 2x upsampling,
//! dropout, and the element-wise sum used for fusion and skips.
//!
//! Neither inference nor training runs these any more (both run
//! [`nhwc`](super::nhwc)'s kernels): they are the reference the NHWC
//! passes are tested against, and the benchmark's baseline. Each tile of
//! output rows is an independent GEMM (the `gemm` crate's kernels, one
//! thread each, rayon across tiles), with per-worker scratch buffers.

use rayon::prelude::*;

use crate::random::{sample_hash, unit_f32};

/// A dense NCHW tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Batch size.
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Values, NCHW.
    pub data: Vec<f32>,
}

impl Tensor {
    /// A tensor of zeros.
    pub fn zeros(n: usize, c: usize, h: usize, w: usize) -> Tensor {
        Tensor {
            n,
            c,
            h,
            w,
            data: vec![0.0; n * c * h * w],
        }
    }

    /// A tensor holding `data` (NCHW; its length must match).
    pub fn from_vec(n: usize, c: usize, h: usize, w: usize, data: Vec<f32>) -> Tensor {
        assert_eq!(data.len(), n * c * h * w, "tensor size");
        Tensor { n, c, h, w, data }
    }

    /// [n, c, h, w].
    pub fn shape(&self) -> [usize; 4] {
        [self.n, self.c, self.h, self.w]
    }

    /// Values per channel plane (h x w).
    pub fn plane(&self) -> usize {
        self.h * self.w
    }

    /// The value at (batch, channel, row, column).
    #[inline(always)]
    pub fn at(&self, b: usize, c: usize, y: usize, x: usize) -> f32 {
        self.data[((b * self.c + c) * self.h + y) * self.w + x]
    }

    /// Element-wise sum (fusion of branches, skip connections).
    pub fn add(&self, other: &Tensor) -> Tensor {
        assert_eq!(self.shape(), other.shape(), "add: shapes differ");
        let mut out = self.clone();
        out.data.par_iter_mut().zip(&other.data).for_each(|(a, b)| *a += b);
        out
    }

    /// The tensor cut into runs of up to `chunk` pixels of one image, each
    /// as (image, first pixel, its slice of every channel plane): disjoint
    /// pieces that per-pixel work can run on in parallel.
    pub fn pixel_chunks_mut(&mut self, chunk: usize) -> Vec<(usize, usize, Vec<&mut [f32]>)> {
        let (c, hw) = (self.c, self.plane());
        let mut out = Vec::new();
        for (b, image) in self.data.chunks_mut(c * hw).enumerate() {
            let mut planes: Vec<_> = image.chunks_mut(hw).map(|p| p.chunks_mut(chunk)).collect();
            for start in (0..hw).step_by(chunk) {
                let pieces = planes
                    .iter_mut()
                    .map(|p| p.next().expect("one piece per plane"))
                    .collect();
                out.push((b, start, pieces));
            }
        }
        out
    }

    /// Adds `other` element-wise (same shape).
    pub fn add_assign(&mut self, other: &Tensor) {
        assert_eq!(self.shape(), other.shape(), "add: shapes differ");
        self.data.par_iter_mut().zip(&other.data).for_each(|(a, b)| *a += b);
    }
}

/// A raw pointer that may be shared between tasks writing disjoint parts.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// `dst (m x n, row stride dst_rs) (+)= lhs (m x k, row-major) * rhs (k x n, row-major)`.
///
/// # Safety
/// `dst` must be valid for `m` rows of `n` elements at stride `dst_rs`.
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: &[f32],
    rhs: &[f32],
) {
    debug_assert!(lhs.len() >= m * k && rhs.len() >= k * n);
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Output rows per convolution tile (about 4k pixels).
fn tile_rows(w: usize, h: usize) -> usize {
    (4096 / w.max(1)).clamp(1, h.max(1))
}

/// Output rows per tile at inference: as `tile_rows`, but at least four
/// tiles per call, so that the deep, small layers of a single view
/// (30x40, 15x20) still keep both cores busy. (Training keeps `tile_rows`:
/// its batches give enough tiles, and its sums stay in the order that
/// `--resume` reproduces.)
fn infer_tile_rows(n: usize, w: usize, h: usize) -> usize {
    tile_rows(w, h).min((n * h).div_ceil(4)).max(1)
}

/// im2col of rows y0..y1 of image `b`: `col[(ci * k*k + ky*k + kx) * P + p]`.
fn im2col(x: &Tensor, b: usize, y0: usize, y1: usize, k: usize, col: &mut Vec<f32>) {
    let (c, h, w) = (x.c, x.h, x.w);
    let p = (y1 - y0) * w;
    let pad = k / 2;
    col.clear();
    col.resize(c * k * k * p, 0.0);
    for ci in 0..c {
        let plane = &x.data[(b * c + ci) * h * w..(b * c + ci + 1) * h * w];
        for ky in 0..k {
            for kx in 0..k {
                let row = &mut col[((ci * k + ky) * k + kx) * p..((ci * k + ky) * k + kx + 1) * p];
                for (ty, y) in (y0..y1).enumerate() {
                    let sy = y as isize + ky as isize - pad as isize;
                    let out = &mut row[ty * w..(ty + 1) * w];
                    if sy < 0 || sy >= h as isize {
                        out.fill(0.0);
                        continue;
                    }
                    let src = &plane[sy as usize * w..(sy as usize + 1) * w];
                    let dx = kx as isize - pad as isize;
                    if dx == 0 {
                        out.copy_from_slice(src);
                    } else if dx > 0 {
                        let d = dx as usize;
                        out[..w - d].copy_from_slice(&src[d..]);
                        out[w - d..].fill(0.0);
                    } else {
                        let d = (-dx) as usize;
                        out[d..].copy_from_slice(&src[..w - d]);
                        out[..d].fill(0.0);
                    }
                }
            }
        }
    }
}

/// A convolution's weights: `weight[co][ci * k*k + ky*k + kx]`, bias per output.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvWeights {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size (k x k).
    pub k: usize,
    /// The weights.
    pub weight: Vec<f32>,
    /// Bias per output channel (None: none).
    pub bias: Option<Vec<f32>>,
}

impl ConvWeights {
    /// The weights of the transposed, flipped convolution that maps output
    /// gradients to input gradients.
    pub(crate) fn flipped_transpose(&self) -> Vec<f32> {
        let (cin, cout, k) = (self.cin, self.cout, self.k);
        let kk = k * k;
        let mut out = vec![0.0; cin * cout * kk];
        for co in 0..cout {
            for ci in 0..cin {
                for t in 0..kk {
                    out[ci * cout * kk + co * kk + (kk - 1 - t)] = self.weight[co * cin * kk + ci * kk + t];
                }
            }
        }
        out
    }
}

/// What happens to each output tile after its GEMM, while it is in cache.
#[derive(Clone, Copy)]
enum Epilogue<'a> {
    None,
    Bias(&'a [f32]),
    /// `y = max(0, x * scale + shift)` per channel (batch norm folded in, ReLU).
    AffineRelu(&'a [f32], &'a [f32]),
}

/// Convolution (stride 1, "same" zero padding) over row tiles in parallel.
fn conv_tiles(x: &Tensor, weight: &[f32], cout: usize, k: usize, epilogue: Epilogue, rows: usize) -> Tensor {
    let (n, cin, h, w) = (x.n, x.c, x.h, x.w);
    assert_eq!(weight.len(), cout * cin * k * k, "conv weight size");
    let mut out = Tensor::zeros(n, cout, h, w);
    let tiles: Vec<(usize, usize)> = (0..n).flat_map(|b| (0..h).step_by(rows).map(move |y| (b, y))).collect();
    let dst = SharedMut(out.data.as_mut_ptr());
    let kdim = cin * k * k;
    tiles.par_iter().for_each_init(Vec::new, |col, &(b, y0)| {
        let y1 = (y0 + rows).min(h);
        let p = (y1 - y0) * w;
        im2col(x, b, y0, y1, k, col);
        let d = dst;
        // SAFETY: each tile writes rows y0..y1 of every channel of image b only.
        unsafe {
            let base = d.0.add(b * cout * h * w + y0 * w);
            sgemm(cout, p, kdim, base, h * w, false, weight, col);
            for co in 0..cout {
                let row = std::slice::from_raw_parts_mut(base.add(co * h * w), p);
                match epilogue {
                    Epilogue::None => {}
                    Epilogue::Bias(bias) => row.iter_mut().for_each(|v| *v += bias[co]),
                    Epilogue::AffineRelu(scale, shift) => {
                        let (sc, sh) = (scale[co], shift[co]);
                        row.iter_mut().for_each(|v| *v = (*v * sc + sh).max(0.0));
                    }
                }
            }
        }
    });
    out
}

/// Convolution with stride 1 and "same" zero padding.
pub fn conv_forward(x: &Tensor, weight: &[f32], bias: Option<&[f32]>, cout: usize, k: usize) -> Tensor {
    conv_tiles(
        x,
        weight,
        cout,
        k,
        bias.map_or(Epilogue::None, Epilogue::Bias),
        tile_rows(x.w, x.h),
    )
}

/// Inference conv module: 3x3 convolution, then per-channel
/// `y = max(0, x * scale + shift)` (batch norm on running statistics folded
/// in) applied to each tile while it is in cache.
pub fn conv_affine_relu(x: &Tensor, weight: &[f32], scale: &[f32], shift: &[f32], cout: usize) -> Tensor {
    conv_tiles(
        x,
        weight,
        cout,
        3,
        Epilogue::AffineRelu(scale, shift),
        infer_tile_rows(x.n, x.w, x.h),
    )
}

/// Partial sums a weight gradient is split into (at most): enough runs of
/// tiles to keep 16 threads busy, few enough that adding them is cheap.
const WEIGHT_GRADIENT_PARTIALS: usize = 16;

/// Gradients of a convolution: returns dx, adds to dweight / dbias. Every
/// sum runs in an order fixed by the shapes, so the bits do not depend on
/// the thread count.
pub fn conv_backward(
    x: &Tensor,
    dy: &Tensor,
    conv: &ConvWeights,
    dweight: &mut [f32],
    dbias: Option<&mut [f32]>,
) -> Tensor {
    let (n, cin, h, w, cout, k) = (x.n, x.c, x.h, x.w, conv.cout, conv.k);
    let kdim = cin * k * k;
    if let Some(db) = dbias {
        let sums: Vec<f32> = (0..cout)
            .into_par_iter()
            .map(|co| {
                (0..n)
                    .map(|b| {
                        dy.data[(b * cout + co) * h * w..(b * cout + co + 1) * h * w]
                            .iter()
                            .sum::<f32>()
                    })
                    .sum()
            })
            .collect();
        for (d, s) in db.iter_mut().zip(sums) {
            *d += s;
        }
    }
    // dW = sum over tiles of dY_tile (cout x P) * col_tile^T (P x K), with
    // the transposes expressed as strides (no copies). The tiles are cut
    // into a fixed number of runs of consecutive tiles (a function of the
    // shapes only); each run sums its tiles in order into its own partial,
    // and the partials are added in run order: the same roundings at any
    // thread count and whatever rayon's work stealing does.
    let rows = tile_rows(w, h);
    let tiles: Vec<(usize, usize)> = (0..n).flat_map(|b| (0..h).step_by(rows).map(move |y| (b, y))).collect();
    let run_len = tiles.len().div_ceil(WEIGHT_GRADIENT_PARTIALS);
    let partials: Vec<Vec<f32>> = tiles
        .par_chunks(run_len)
        .map_init(Vec::new, |col, run| {
            let mut acc = vec![0.0f32; cout * kdim];
            for &(b, y0) in run {
                let y1 = (y0 + rows).min(h);
                let p = (y1 - y0) * w;
                im2col(x, b, y0, y1, k, col);
                let dy_tile = &dy.data[(b * cout) * h * w + y0 * w..];
                // SAFETY: acc is cout x kdim, owned by this run; the lhs view
                // reads cout rows of p values at stride h*w inside dy; the rhs
                // view reads col (kdim x p) as p x kdim.
                unsafe {
                    gemm::gemm(
                        cout,
                        kdim,
                        p,
                        acc.as_mut_ptr(),
                        1,
                        kdim as isize,
                        true,
                        dy_tile.as_ptr(),
                        1,
                        (h * w) as isize,
                        col.as_ptr(),
                        p as isize,
                        1,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    );
                }
            }
            acc
        })
        .collect();
    let mut partial = vec![0.0f32; cout * kdim];
    for run in partials {
        for (x, y) in partial.iter_mut().zip(run) {
            *x += y;
        }
    }
    for (d, p) in dweight.iter_mut().zip(partial) {
        *d += p;
    }
    // dX = conv(dY, flipped transposed weights).
    conv_forward(dy, &conv.flipped_transpose(), None, cin, k)
}

/// Batch-normalisation state and parameters of one layer.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm {
    /// Scale per channel.
    pub gamma: Vec<f32>,
    /// Shift per channel.
    pub beta: Vec<f32>,
    /// Running mean (inference).
    pub running_mean: Vec<f32>,
    /// Running variance (inference).
    pub running_var: Vec<f32>,
}

impl BatchNorm {
    /// Moves the running statistics towards a batch's (mean, biased
    /// variance) per channel over `count` values (the variance made unbiased).
    pub fn update_running(&mut self, stats: &[(f32, f32)], count: usize) {
        let count = count as f32;
        for (ch, &(m, v)) in stats.iter().enumerate() {
            let unbiased = if count > 1.0 { v * count / (count - 1.0) } else { v };
            self.running_mean[ch] = (1.0 - BN_MOMENTUM) * self.running_mean[ch] + BN_MOMENTUM * m;
            self.running_var[ch] = (1.0 - BN_MOMENTUM) * self.running_var[ch] + BN_MOMENTUM * unbiased;
        }
    }
}

/// Added to the variance before the square root.
pub const BN_EPS: f32 = 1e-5;
/// Weight of a batch's statistics in the running ones.
pub const BN_MOMENTUM: f32 = 0.1;

/// What batch-norm backward needs.
#[derive(Clone, Debug)]
pub struct BnCache {
    /// The normalised input.
    pub x_hat: Tensor,
    /// 1 / sqrt(var + eps) per channel.
    pub inv_std: Vec<f32>,
}

/// Per-channel mean and (biased) variance over batch and pixels.
pub(crate) fn channel_stats(x: &Tensor) -> Vec<(f32, f32)> {
    let (n, c, hw) = (x.n, x.c, x.plane());
    (0..c)
        .into_par_iter()
        .map(|ch| {
            let mut sum = 0.0f64;
            let mut sq = 0.0f64;
            for b in 0..n {
                for &v in &x.data[(b * c + ch) * hw..(b * c + ch + 1) * hw] {
                    sum += f64::from(v);
                    sq += f64::from(v) * f64::from(v);
                }
            }
            let count = (n * hw) as f64;
            let mean = sum / count;
            ((mean) as f32, (sq / count - mean * mean).max(0.0) as f32)
        })
        .collect()
}

/// Batch norm in training mode (batch statistics; updates running stats).
pub fn bn_forward_train(x: &Tensor, bn: &mut BatchNorm) -> (Tensor, BnCache) {
    let stats = channel_stats(x);
    let (n, c, hw) = (x.n, x.c, x.plane());
    let inv_std: Vec<f32> = stats.iter().map(|&(_, v)| 1.0 / (v + BN_EPS).sqrt()).collect();
    bn.update_running(&stats, n * hw);
    let mut x_hat = x.clone();
    let mut y = x.clone();
    x_hat
        .data
        .par_chunks_mut(hw)
        .zip(y.data.par_chunks_mut(hw))
        .enumerate()
        .for_each(|(i, (xh, yy))| {
            let ch = i % c;
            let (m, is) = (stats[ch].0, inv_std[ch]);
            let (g, bta) = (bn.gamma[ch], bn.beta[ch]);
            for (a, o) in xh.iter_mut().zip(yy.iter_mut()) {
                let v = (*a - m) * is;
                *a = v;
                *o = g * v + bta;
            }
        });
    (y, BnCache { x_hat, inv_std })
}

/// Batch norm in inference mode (running statistics), in place.
pub fn bn_forward_infer(x: &mut Tensor, bn: &BatchNorm) {
    let (c, hw) = (x.c, x.plane());
    x.data.par_chunks_mut(hw).enumerate().for_each(|(i, plane)| {
        let ch = i % c;
        let scale = bn.gamma[ch] / (bn.running_var[ch] + BN_EPS).sqrt();
        let shift = bn.beta[ch] - bn.running_mean[ch] * scale;
        for v in plane {
            *v = *v * scale + shift;
        }
    });
}

/// Batch-norm backward: returns dx, adds to dgamma / dbeta.
pub fn bn_backward(dy: &Tensor, cache: &BnCache, gamma: &[f32], dgamma: &mut [f32], dbeta: &mut [f32]) -> Tensor {
    let (n, c, hw) = (dy.n, dy.c, dy.plane());
    let sums: Vec<(f64, f64)> = (0..c)
        .into_par_iter()
        .map(|ch| {
            let (mut sg, mut sb) = (0.0f64, 0.0f64);
            for b in 0..n {
                let r = (b * c + ch) * hw..(b * c + ch + 1) * hw;
                for (g, xh) in dy.data[r.clone()].iter().zip(&cache.x_hat.data[r]) {
                    sg += f64::from(g * xh);
                    sb += f64::from(*g);
                }
            }
            (sg, sb)
        })
        .collect();
    let count = (n * hw) as f32;
    for (ch, &(sg, sb)) in sums.iter().enumerate() {
        dgamma[ch] += sg as f32;
        dbeta[ch] += sb as f32;
    }
    let mut dx = dy.clone();
    dx.data.par_chunks_mut(hw).enumerate().for_each(|(i, plane)| {
        let ch = i % c;
        let b = i / c;
        let (dg, db) = (sums[ch].0 as f32, sums[ch].1 as f32);
        let k = gamma[ch] * cache.inv_std[ch] / count;
        let xh = &cache.x_hat.data[(b * c + ch) * hw..(b * c + ch + 1) * hw];
        for (v, &x) in plane.iter_mut().zip(xh) {
            *v = k * (count * *v - db - x * dg);
        }
    });
    dx
}

/// ReLU in place.
pub fn relu_inplace(x: &mut Tensor) {
    x.data.par_iter_mut().for_each(|v| *v = v.max(0.0));
}

/// ReLU backward from the ReLU's output.
pub fn relu_backward(dy: &mut Tensor, y: &Tensor) {
    dy.data.par_iter_mut().zip(&y.data).for_each(|(g, &o)| {
        if o <= 0.0 {
            *g = 0.0;
        }
    });
}

/// 2x2 max pooling (even sizes); returns the argmax (0..4) per output.
pub fn maxpool_forward(x: &Tensor) -> (Tensor, Vec<u8>) {
    let (n, c, h, w) = (x.n, x.c, x.h, x.w);
    assert!(h % 2 == 0 && w % 2 == 0, "max pooling needs even sizes, got {h}x{w}");
    let (oh, ow) = (h / 2, w / 2);
    let mut out = Tensor::zeros(n, c, oh, ow);
    let mut idx = vec![0u8; n * c * oh * ow];
    out.data
        .par_chunks_mut(oh * ow)
        .zip(idx.par_chunks_mut(oh * ow))
        .enumerate()
        .for_each(|(i, (o, ix))| {
            let src = &x.data[i * h * w..(i + 1) * h * w];
            for y in 0..oh {
                for xx in 0..ow {
                    let base = 2 * y * w + 2 * xx;
                    let cand = [src[base], src[base + 1], src[base + w], src[base + w + 1]];
                    let mut best = 0;
                    for k in 1..4 {
                        if cand[k] > cand[best] {
                            best = k;
                        }
                    }
                    o[y * ow + xx] = cand[best];
                    ix[y * ow + xx] = best as u8;
                }
            }
        });
    (out, idx)
}

/// The gradient through 2x2 max pooling (`idx`: each window's arg-max).
pub fn maxpool_backward(dy: &Tensor, idx: &[u8]) -> Tensor {
    let (n, c, oh, ow) = (dy.n, dy.c, dy.h, dy.w);
    let (h, w) = (oh * 2, ow * 2);
    let mut dx = Tensor::zeros(n, c, h, w);
    dx.data.par_chunks_mut(h * w).enumerate().for_each(|(i, d)| {
        let g = &dy.data[i * oh * ow..(i + 1) * oh * ow];
        let ix = &idx[i * oh * ow..(i + 1) * oh * ow];
        for y in 0..oh {
            for x in 0..ow {
                let k = ix[y * ow + x] as usize;
                d[(2 * y + k / 2) * w + 2 * x + k % 2] = g[y * ow + x];
            }
        }
    });
    dx
}

/// Nearest-neighbour 2x upsampling.
pub fn upsample_forward(x: &Tensor) -> Tensor {
    let (n, c, h, w) = (x.n, x.c, x.h, x.w);
    let mut out = Tensor::zeros(n, c, 2 * h, 2 * w);
    out.data.par_chunks_mut(4 * h * w).enumerate().for_each(|(i, o)| {
        let src = &x.data[i * h * w..(i + 1) * h * w];
        for y in 0..2 * h {
            for xx in 0..2 * w {
                o[y * 2 * w + xx] = src[(y / 2) * w + xx / 2];
            }
        }
    });
    out
}

/// The gradient through nearest 2x upsampling.
pub fn upsample_backward(dy: &Tensor) -> Tensor {
    let (n, c, h, w) = (dy.n, dy.c, dy.h / 2, dy.w / 2);
    let mut dx = Tensor::zeros(n, c, h, w);
    dx.data.par_chunks_mut(h * w).enumerate().for_each(|(i, d)| {
        let g = &dy.data[i * 4 * h * w..(i + 1) * 4 * h * w];
        for y in 0..h {
            for x in 0..w {
                let (a, b) = (2 * y * 2 * w + 2 * x, (2 * y + 1) * 2 * w + 2 * x);
                d[y * w + x] = g[a] + g[a + 1] + g[b] + g[b + 1];
            }
        }
    });
    dx
}

/// Inverted dropout with a counter-based mask (seed, step): returns the mask scale per element.
pub fn dropout_mask(len: usize, p: f32, seed: u32, step: u32) -> Vec<f32> {
    let keep = 1.0 - p;
    (0..len)
        .into_par_iter()
        .map(|i| {
            if unit_f32(sample_hash(seed, step, i as u32, 7)) < p {
                0.0
            } else {
                1.0 / keep
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    fn random_tensor(rng: &mut Rng, n: usize, c: usize, h: usize, w: usize) -> Tensor {
        Tensor::from_vec(
            n,
            c,
            h,
            w,
            (0..n * c * h * w).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
        )
    }

    /// Direct (naive) convolution as the reference.
    fn conv_naive(x: &Tensor, weight: &[f32], bias: Option<&[f32]>, cout: usize, k: usize) -> Tensor {
        let pad = (k / 2) as isize;
        let mut out = Tensor::zeros(x.n, cout, x.h, x.w);
        for b in 0..x.n {
            for co in 0..cout {
                for y in 0..x.h {
                    for xx in 0..x.w {
                        let mut s = bias.map_or(0.0, |bb| bb[co]);
                        for ci in 0..x.c {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let (sy, sx) = (y as isize + ky as isize - pad, xx as isize + kx as isize - pad);
                                    if sy >= 0 && sx >= 0 && sy < x.h as isize && sx < x.w as isize {
                                        s += weight[co * x.c * k * k + ci * k * k + ky * k + kx]
                                            * x.at(b, ci, sy as usize, sx as usize);
                                    }
                                }
                            }
                        }
                        out.data[((b * cout + co) * x.h + y) * x.w + xx] = s;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn conv_matches_direct_convolution() {
        let mut rng = Rng::new(1);
        for (k, cin, cout, h, w) in [
            (3usize, 3usize, 5usize, 7usize, 9usize),
            (1, 4, 2, 5, 6),
            (3, 2, 3, 40, 130),
        ] {
            let x = random_tensor(&mut rng, 2, cin, h, w);
            let wt: Vec<f32> = (0..cout * cin * k * k).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
            let bias: Vec<f32> = (0..cout).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
            let fast = conv_forward(&x, &wt, Some(&bias), cout, k);
            let slow = conv_naive(&x, &wt, Some(&bias), cout, k);
            for (a, b) in fast.data.iter().zip(&slow.data) {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            }
        }
    }

    /// Finite differences of a scalar loss L = sum(out * g) for random g.
    #[test]
    fn conv_gradients_match_finite_differences() {
        let mut rng = Rng::new(2);
        let (cin, cout, k, h, w) = (2, 3, 3, 5, 6);
        let x = random_tensor(&mut rng, 2, cin, h, w);
        let conv = ConvWeights {
            cin,
            cout,
            k,
            weight: (0..cout * cin * 9).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
            bias: Some((0..cout).map(|_| rng.uniform_f32(-1.0, 1.0)).collect()),
        };
        let g = random_tensor(&mut rng, 2, cout, h, w);
        let loss = |x: &Tensor, wt: &[f32], bias: &[f32]| -> f64 {
            let y = conv_forward(x, wt, Some(bias), cout, k);
            y.data.iter().zip(&g.data).map(|(a, b)| f64::from(a * b)).sum()
        };
        let mut dw = vec![0.0; conv.weight.len()];
        let mut db = vec![0.0; cout];
        let dx = conv_backward(&x, &g, &conv, &mut dw, Some(&mut db));
        let eps = 1e-2f32;
        let bias = conv.bias.clone().unwrap();
        for i in [0usize, 7, 20, 40, 53] {
            let mut wp = conv.weight.clone();
            wp[i] += eps;
            let mut wm = conv.weight.clone();
            wm[i] -= eps;
            let num = (loss(&x, &wp, &bias) - loss(&x, &wm, &bias)) / (2.0 * f64::from(eps));
            assert!(
                (num - f64::from(dw[i])).abs() < 1e-2 * (1.0 + num.abs()),
                "dw[{i}] {num} vs {}",
                dw[i]
            );
        }
        for i in [0usize, 13, 37, 59] {
            let mut xp = x.clone();
            xp.data[i] += eps;
            let mut xm = x.clone();
            xm.data[i] -= eps;
            let num = (loss(&xp, &conv.weight, &bias) - loss(&xm, &conv.weight, &bias)) / (2.0 * f64::from(eps));
            assert!(
                (num - f64::from(dx.data[i])).abs() < 1e-2 * (1.0 + num.abs()),
                "dx[{i}] {num} vs {}",
                dx.data[i]
            );
        }
        let sum_g: f32 = (0..2)
            .map(|b| g.data[(b * cout) * h * w..(b * cout + 1) * h * w].iter().sum::<f32>())
            .sum();
        assert!((db[0] - sum_g).abs() < 1e-3);
    }

    /// `f` run on a pool of `threads` threads of its own.
    fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(f)
    }

    /// The weight gradient sums 16 tiles (4 images of 4 row tiles): the
    /// same bits on 1, 2 and 3 threads and from one run to the next.
    #[test]
    fn conv_gradients_do_not_depend_on_the_thread_count() {
        let mut rng = Rng::new(4);
        let (cin, cout, k, h, w) = (3, 4, 3, 256, 64);
        let x = random_tensor(&mut rng, 4, cin, h, w);
        let g = random_tensor(&mut rng, 4, cout, h, w);
        let conv = ConvWeights {
            cin,
            cout,
            k,
            weight: (0..cout * cin * 9).map(|_| rng.uniform_f32(-1.0, 1.0)).collect(),
            bias: Some(vec![0.0; cout]),
        };
        let gradients = || {
            let (mut dw, mut db) = (vec![0.0; conv.weight.len()], vec![0.0; cout]);
            let dx = conv_backward(&x, &g, &conv, &mut dw, Some(&mut db));
            (dx, dw, db)
        };
        let one = on_threads(1, gradients);
        for threads in [2, 2, 3, 2] {
            let many = on_threads(threads, gradients);
            assert!(one == many, "{threads} threads give other bits than one");
        }
    }

    #[test]
    fn batchnorm_pool_upsample_gradients() {
        let mut rng = Rng::new(3);
        let x = random_tensor(&mut rng, 2, 3, 4, 6);
        let g = random_tensor(&mut rng, 2, 3, 4, 6);
        let bn = BatchNorm {
            gamma: vec![1.5, -0.5, 0.8],
            beta: vec![0.1, 0.2, -0.3],
            running_mean: vec![0.0; 3],
            running_var: vec![1.0; 3],
        };
        let loss = |x: &Tensor, bn: &mut BatchNorm| -> f64 {
            let (y, _) = bn_forward_train(x, bn);
            y.data.iter().zip(&g.data).map(|(a, b)| f64::from(a * b)).sum()
        };
        let (_, cache) = bn_forward_train(&x, &mut bn.clone());
        let (mut dgam, mut dbet) = (vec![0.0; 3], vec![0.0; 3]);
        let dx = bn_backward(&g, &cache, &bn.gamma, &mut dgam, &mut dbet);
        let eps = 1e-3f32;
        for i in [0usize, 5, 30, 47] {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp.data[i] += eps;
            xm.data[i] -= eps;
            let num = (loss(&xp, &mut bn.clone()) - loss(&xm, &mut bn.clone())) / (2.0 * f64::from(eps));
            assert!(
                (num - f64::from(dx.data[i])).abs() < 2e-2 * (1.0 + num.abs()),
                "bn dx[{i}] {num} vs {}",
                dx.data[i]
            );
        }
        let mut bp = bn.clone();
        bp.gamma[1] += eps;
        let mut bm = bn.clone();
        bm.gamma[1] -= eps;
        let num = (loss(&x, &mut bp) - loss(&x, &mut bm)) / (2.0 * f64::from(eps));
        assert!((num - f64::from(dgam[1])).abs() < 1e-2 * (1.0 + num.abs()));

        let (p, idx) = maxpool_forward(&x);
        assert_eq!(p.shape(), [2, 3, 2, 3]);
        let gp = random_tensor(&mut rng, 2, 3, 2, 3);
        let dxp = maxpool_backward(&gp, &idx);
        // Each pooled gradient lands on its window's maximum.
        let s: f32 = dxp.data.iter().sum();
        assert!((s - gp.data.iter().sum::<f32>()).abs() < 1e-5);
        assert_eq!(
            p.at(0, 0, 0, 0),
            [x.at(0, 0, 0, 0), x.at(0, 0, 0, 1), x.at(0, 0, 1, 0), x.at(0, 0, 1, 1)]
                .iter()
                .copied()
                .fold(f32::MIN, f32::max)
        );
        let u = upsample_forward(&p);
        assert_eq!(u.shape(), [2, 3, 4, 6]);
        assert_eq!(u.at(1, 2, 3, 5), p.at(1, 2, 1, 2));
        let du = upsample_backward(&g);
        assert!(
            (du.at(0, 1, 1, 2) - (g.at(0, 1, 2, 4) + g.at(0, 1, 2, 5) + g.at(0, 1, 3, 4) + g.at(0, 1, 3, 5))).abs()
                < 1e-6
        );
        let m = dropout_mask(10_000, 0.1, 1, 2);
        let dropped = m.iter().filter(|&&v| v == 0.0).count();
        assert!((800..1200).contains(&dropped));
    }
}
