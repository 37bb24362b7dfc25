//! The training passes' other operations on [`Activations`]: batch norm
//! on batch statistics with its ReLU, and its backward pass; the backward
//! passes of 2x2 max pooling and nearest 2x upsampling; dropout; and the
//! per-channel sums of a bias gradient.
//!
//! Each uses the arithmetic of its NCHW twin in [`ops`](super::ops) (the
//! same formulas, in the same order per value). Sums over the batch run
//! over fixed runs of rows ([`row_runs`]) added in run order, so no bit
//! depends on the thread count.

use rayon::prelude::*;

use super::{Activations, LANES};
use crate::random::{sample_hash, unit_f32};
use crate::segnet::ops::BN_EPS;

/// Runs the batch's rows are cut into for a sum (at most).
const RUNS: usize = 16;

/// The rows `0..rows` (image-major: row = b * h + y) cut into at most
/// [`RUNS`] runs of consecutive rows: a function of `rows` only.
pub(super) fn row_runs(rows: usize) -> Vec<std::ops::Range<usize>> {
    let len = rows.div_ceil(RUNS).max(1);
    (0..rows.div_ceil(len))
        .map(|i| i * len..((i + 1) * len).min(rows))
        .collect()
}

/// Two sums per channel (padded channels included) over every pixel:
/// `f(a, b, pixel)` adds the pixel's terms to `a` and `b`, in row order
/// within each of [`row_runs`]' runs; the runs' sums are then added in
/// run order.
fn channel_sums_f64(shape: &Activations, f: impl Fn(&mut [f64], &mut [f64], usize) + Sync) -> (Vec<f64>, Vec<f64>) {
    let stride = shape.stride;
    let partials: Vec<(Vec<f64>, Vec<f64>)> = row_runs(shape.n * shape.h)
        .into_par_iter()
        .map(|run| {
            let (mut a, mut b) = (vec![0.0f64; stride], vec![0.0f64; stride]);
            for row in run {
                let start = shape.offset(row / shape.h, (row % shape.h) as isize, 0);
                for x in 0..shape.w {
                    f(&mut a, &mut b, start + x * stride);
                }
            }
            (a, b)
        })
        .collect();
    let (mut a, mut b) = (vec![0.0f64; stride], vec![0.0f64; stride]);
    for (pa, pb) in partials {
        a.iter_mut().zip(pa).for_each(|(s, p)| *s += p);
        b.iter_mut().zip(pb).for_each(|(s, p)| *s += p);
    }
    a.truncate(shape.c);
    b.truncate(shape.c);
    (a, b)
}

/// The [`LANES`] values from `at`: a fixed-size block the compiler
/// turns into vector code.
#[inline(always)]
fn lanes<T>(values: &[T], at: usize) -> &[T; LANES] {
    values[at..at + LANES].try_into().expect("LANES values")
}

/// As [`lanes`], mutable.
#[inline(always)]
fn lanes_mut<T>(values: &mut [T], at: usize) -> &mut [T; LANES] {
    (&mut values[at..at + LANES]).try_into().expect("LANES values")
}

/// `values` padded with zeros to `len`.
fn padded(values: &[f32], len: usize) -> Vec<f32> {
    let mut out = values.to_vec();
    out.resize(len, 0.0);
    out
}

/// The mean and biased variance of each channel over the batch and the
/// pixels, summed in f64 (as [`channel_stats`](crate::segnet::ops) does).
pub fn channel_stats(x: &Activations) -> Vec<(f32, f32)> {
    let (stride, data) = (x.stride, &x.data[..]);
    let (sum, sq) = channel_sums_f64(x, |sum, sq, at| {
        for c8 in (0..stride).step_by(LANES) {
            let (v, sum, sq) = (lanes(data, at + c8), lanes_mut(sum, c8), lanes_mut(sq, c8));
            for i in 0..LANES {
                let v = f64::from(v[i]);
                sum[i] += v;
                sq[i] += v * v;
            }
        }
    });
    let count = (x.n * x.h * x.w) as f64;
    sum.iter()
        .zip(&sq)
        .map(|(&sum, &sq)| {
            let mean = sum / count;
            (mean as f32, (sq / count - mean * mean).max(0.0) as f32)
        })
        .collect()
}

/// Batch statistics of one batch-norm layer: what its backward pass needs.
#[derive(Clone, Debug)]
pub struct BatchStats {
    /// Mean per channel.
    pub mean: Vec<f32>,
    /// `1 / sqrt(var + eps)` per channel.
    pub inv_std: Vec<f32>,
}

impl BatchStats {
    /// From [`channel_stats`].
    pub fn new(stats: &[(f32, f32)]) -> BatchStats {
        BatchStats {
            mean: stats.iter().map(|s| s.0).collect(),
            inv_std: stats.iter().map(|&(_, v)| 1.0 / (v + BN_EPS).sqrt()).collect(),
        }
    }
}

/// `max(0, gamma * (z - mean) * inv_std + beta)` per channel: batch norm
/// on batch statistics, then ReLU.
pub fn batch_norm_relu(z: &Activations, stats: &BatchStats, gamma: &[f32], beta: &[f32]) -> Activations {
    let (c, w, stride) = (z.c, z.w, z.stride);
    let (mean, inv_std, gamma, beta) = (&stats.mean[..c], &stats.inv_std[..c], &gamma[..c], &beta[..c]);
    let mut y = Activations::bordered(z.n, c, z.h, w);
    y.interior_rows_mut().into_par_iter().for_each(|(b, row, dst)| {
        let start = z.offset(b, row as isize, 0);
        let src = &z.data[start..start + w * stride];
        for (src, dst) in src.chunks_exact(stride).zip(dst[stride..].chunks_exact_mut(stride)) {
            let (src, (out, pad)) = (&src[..c], dst.split_at_mut(c));
            for ch in 0..c {
                let v = (src[ch] - mean[ch]) * inv_std[ch];
                out[ch] = (gamma[ch] * v + beta[ch]).max(0.0);
            }
            pad.fill(0.0);
        }
    });
    y
}

/// The backward pass of [`batch_norm_relu`]: from the gradient `dy` of
/// its output `y` (and its input `z`), the gradient of `z`, and the
/// gradients of gamma and beta.
pub fn batch_norm_relu_backward(
    dy: &Activations,
    z: &Activations,
    y: &Activations,
    stats: &BatchStats,
    gamma: &[f32],
) -> (Activations, Vec<f32>, Vec<f32>) {
    let (c, stride) = (z.c, z.stride);
    // Padded channels: zero statistics and scale, so zero terms.
    let (mean, inv_std) = (padded(&stats.mean, stride), padded(&stats.inv_std, stride));
    let (zd, yd, dyd) = (&z.data[..], &y.data[..], &dy.data[..]);
    // The ReLU passes the gradient where its output is positive.
    let (sg, sb) = channel_sums_f64(z, |sg, sb, at| {
        for c8 in (0..stride).step_by(LANES) {
            let (zv, yv, gv) = (lanes(zd, at + c8), lanes(yd, at + c8), lanes(dyd, at + c8));
            let (m, is) = (lanes(&mean, c8), lanes(&inv_std, c8));
            let (sg, sb) = (lanes_mut(sg, c8), lanes_mut(sb, c8));
            for i in 0..LANES {
                let g = if yv[i] <= 0.0 { 0.0 } else { gv[i] };
                let xh = (zv[i] - m[i]) * is[i];
                sg[i] += f64::from(g * xh);
                sb[i] += f64::from(g);
            }
        }
    });
    let dgamma: Vec<f32> = sg.iter().map(|&s| s as f32).collect();
    let dbeta: Vec<f32> = sb.iter().map(|&s| s as f32).collect();
    let count = (z.n * z.h * z.w) as f32;
    let k: Vec<f32> = (0..stride)
        .map(|ch| if ch < c { gamma[ch] * inv_std[ch] / count } else { 0.0 })
        .collect();
    let (dg, db) = (padded(&dgamma, stride), padded(&dbeta, stride));
    let w = z.w;
    let mut dz = Activations::bordered(z.n, c, z.h, w);
    dz.interior_rows_mut().into_par_iter().for_each(|(b, row, dst)| {
        let start = z.offset(b, row as isize, 0);
        for x in 0..w {
            let at = start + x * stride;
            for c8 in (0..stride).step_by(LANES) {
                let (zv, yv, gv) = (lanes(zd, at + c8), lanes(yd, at + c8), lanes(dyd, at + c8));
                let (m, is, k, dg, db) = (
                    lanes(&mean, c8),
                    lanes(&inv_std, c8),
                    lanes(&k, c8),
                    lanes(&dg, c8),
                    lanes(&db, c8),
                );
                let out = lanes_mut(dst, (x + 1) * stride + c8);
                for i in 0..LANES {
                    let g = if yv[i] <= 0.0 { 0.0 } else { gv[i] };
                    let xh = (zv[i] - m[i]) * is[i];
                    // Padded channels: k = 0 times a finite value.
                    out[i] = k[i] * (count * g - db[i] - xh * dg[i]);
                }
            }
        }
    });
    (dz, dgamma, dbeta)
}

/// The gradient through 2x2 max pooling of `x`: each window's gradient
/// goes to the first of its largest inputs (the one the pooling picked).
pub fn maxpool_backward(dy: &Activations, x: &Activations) -> Activations {
    assert_eq!(
        (dy.n, dy.c, 2 * dy.h, 2 * dy.w),
        (x.n, x.c, x.h, x.w),
        "pooling gradient shape"
    );
    let (c, stride, ow) = (x.c, x.stride, dy.w);
    let (xd, gd) = (&x.data[..], &dy.data[..]);
    let mut dx = Activations::bordered(x.n, c, x.h, x.w);
    let row_len = dx.row_len();
    dx.row_chunks_mut(2).into_par_iter().for_each(|(b, row, dst)| {
        let (top, bottom) = (x.offset(b, row as isize, 0), x.offset(b, row as isize + 1, 0));
        let g = dy.offset(b, (row / 2) as isize, 0);
        let (dst_top, dst_bottom) = dst.split_at_mut(row_len);
        for ox in 0..ow {
            let (l, r) = (2 * ox * stride, (2 * ox + 1) * stride);
            let cand = [
                &xd[top + l..top + l + c],
                &xd[top + r..top + r + c],
                &xd[bottom + l..bottom + l + c],
                &xd[bottom + r..bottom + r + c],
            ];
            let grad = &gd[g + ox * stride..g + ox * stride + c];
            let (t, u) = dst_top[(2 * ox + 1) * stride..(2 * ox + 3) * stride].split_at_mut(stride);
            let (v, q) = dst_bottom[(2 * ox + 1) * stride..(2 * ox + 3) * stride].split_at_mut(stride);
            for ch in 0..c {
                // The first of the largest, as the forward pass's
                // `if cand[k] > cand[best] { best = k }`.
                let (mut best, mut max) = (0u8, cand[0][ch]);
                for (k, cand) in cand.iter().enumerate().skip(1) {
                    if cand[ch] > max {
                        (best, max) = (k as u8, cand[ch]);
                    }
                }
                let pick = |k: u8| if best == k { grad[ch] } else { 0.0 };
                (t[ch], u[ch], v[ch], q[ch]) = (pick(0), pick(1), pick(2), pick(3));
            }
            for pixel in [t, u, v, q] {
                pixel[c..].fill(0.0);
            }
        }
    });
    dx
}

/// The gradient through nearest 2x upsampling: each input pixel's is the
/// sum of its four outputs' (top-left, top-right, bottom-left,
/// bottom-right, as [`upsample_backward`](crate::segnet::ops::upsample_backward)).
pub fn upsample_backward(dy: &Activations) -> Activations {
    let (c, stride, w) = (dy.c, dy.stride, dy.w / 2);
    let g = &dy.data[..];
    let mut dx = Activations::bordered(dy.n, c, dy.h / 2, w);
    dx.interior_rows_mut().into_par_iter().for_each(|(b, row, dst)| {
        let top = dy.offset(b, (2 * row) as isize, 0);
        let bottom = dy.offset(b, (2 * row + 1) as isize, 0);
        let (top, bottom) = (&g[top..top + 2 * w * stride], &g[bottom..bottom + 2 * w * stride]);
        let pairs = top.chunks_exact(2 * stride).zip(bottom.chunks_exact(2 * stride));
        for ((t, l), d) in pairs.zip(dst[stride..].chunks_exact_mut(stride)) {
            for ch in 0..stride {
                d[ch] = t[ch] + t[stride + ch] + l[ch] + l[stride + ch];
            }
        }
    });
    dx
}

/// Inverted dropout in place, with the mask of
/// [`dropout_mask`](crate::segnet::ops::dropout_mask) over the NCHW
/// order of the values: a value is dropped where the hash of (seed, step,
/// its NCHW index) falls below `p`, the rest scaled by `1 / (1 - p)`.
/// The same call on the output's gradient is the backward pass.
pub fn dropout(x: &mut Activations, p: f32, seed: u32, step: u32) {
    let (c, h, w, stride) = (x.c, x.h, x.w, x.stride);
    let keep = 1.0 - p;
    x.interior_rows_mut().into_par_iter().for_each(|(b, row, dst)| {
        for xx in 0..w {
            for ch in 0..c {
                let index = ((b * c + ch) * h + row) * w + xx;
                let scale = if unit_f32(sample_hash(seed, step, index as u32, 7)) < p {
                    0.0
                } else {
                    1.0 / keep
                };
                dst[(xx + 1) * stride + ch] *= scale;
            }
        }
    });
}

/// Per channel, the sum over the batch of each image's f32 sum over its
/// pixels in row order (the order of a bias gradient over NCHW planes).
pub fn bias_gradient(dy: &Activations) -> Vec<f32> {
    let (c, stride, data) = (dy.c, dy.stride, &dy.data[..]);
    let per_image: Vec<Vec<f32>> = (0..dy.n)
        .into_par_iter()
        .map(|b| {
            let mut sums = vec![0.0f32; c];
            for y in 0..dy.h {
                let start = dy.offset(b, y as isize, 0);
                for x in 0..dy.w {
                    let at = start + x * stride;
                    sums.iter_mut().zip(&data[at..at + c]).for_each(|(s, v)| *s += v);
                }
            }
            sums
        })
        .collect();
    let mut total = vec![0.0f32; c];
    for sums in per_image {
        total.iter_mut().zip(sums).for_each(|(t, s)| *t += s);
    }
    total
}
