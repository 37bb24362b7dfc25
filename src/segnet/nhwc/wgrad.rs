//! The weight gradient of a convolution (3x3 or 1x1, stride 1, "same"
//! zero padding) on [`Activations`]: `dW[co][ci][ky][kx] = sum over
//! pixels p of x[p + (ky - 1, kx - 1)][ci] * dz[p][co]`, the correlation
//! of the layer's input with the gradient of its output.
//!
//! Per tap and input row, a block of R input channels x NV vectors of
//! output channels stays in registers while the row's pixels stream past
//! (R broadcasts and NV loads per pixel, R x NV fused multiply-adds); the
//! input's zero border stands in for the padding, so no tap tests a bound.
//!
//! The rows of the whole batch are cut into a fixed number of runs of
//! consecutive rows (a function of the shapes only). Each run adds its
//! rows, in order, to a partial sum of its own (each element a chain of
//! fused multiply-adds over the row's pixels, then stored), and the
//! partials are added in run order. So the bits depend on neither the
//! thread count nor the instruction set: the AVX2 + FMA build and the
//! portable one do the same roundings (see [`simd`](super::simd)).

use rayon::prelude::*;

use super::simd::Isa;
#[cfg(not(target_arch = "x86_64"))]
use super::simd::Scalar;
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx, Sse};
use super::{Activations, has_avx2_fma};

/// Runs the batch's rows are cut into (at most): enough to keep 16
/// threads busy, few enough that adding the partials is cheap.
const PARTIALS: usize = 16;

/// Input channels per register block (at most).
const BLOCK_CHANNELS: usize = 6;

/// The weight gradient of a `k` x `k` convolution (3 or 1) whose input is
/// `x` and whose output's gradient is `dz`, in the layout of
/// [`ConvWeights`](crate::segnet::ops::ConvWeights):
/// `[co][ci * k*k + ky*k + kx]`.
pub fn weight_gradient(x: &Activations, dz: &Activations, k: usize) -> Vec<f32> {
    weight_gradient_isa(x, dz, k, has_avx2_fma())
}

/// [`weight_gradient`] by the AVX2 + FMA build (`avx2`: the CPU must
/// have both) or the portable one.
pub(super) fn weight_gradient_isa(x: &Activations, dz: &Activations, k: usize, avx2: bool) -> Vec<f32> {
    assert!(k == 1 || k == 3, "kernel size {k}");
    assert_eq!(
        (x.n, x.h, x.w),
        (dz.n, dz.h, dz.w),
        "weight gradient: input and output sizes differ"
    );
    let partial_len = k * k * x.c * dz.stride;
    let rows = x.n * x.h;
    let run_len = rows.div_ceil(PARTIALS).max(1);
    let partials: Vec<Vec<f32>> = (0..rows.div_ceil(run_len))
        .into_par_iter()
        .map(|run| {
            let mut acc = vec![0.0f32; partial_len];
            for row in run * run_len..((run + 1) * run_len).min(rows) {
                let (b, y) = (row / x.h, row % x.h);
                add_row(&mut acc, x, dz, k, b, y, avx2);
            }
            acc
        })
        .collect();
    let mut sum = vec![0.0f32; partial_len];
    for partial in partials {
        sum.iter_mut().zip(partial).for_each(|(s, p)| *s += p);
    }
    // [t][ci][co (padded)] -> [co][ci][t].
    let (kk, cin, cout, stride) = (k * k, x.c, dz.c, dz.stride);
    let mut out = vec![0.0f32; cout * cin * kk];
    for t in 0..kk {
        for ci in 0..cin {
            for co in 0..cout {
                out[(co * cin + ci) * kk + t] = sum[(t * cin + ci) * stride + co];
            }
        }
    }
    out
}

/// Adds row y of image b's products to `acc` (`[t][ci][co (padded)]`).
fn add_row(acc: &mut [f32], x: &Activations, dz: &Activations, k: usize, b: usize, y: usize, avx2: bool) {
    #[cfg(target_arch = "x86_64")]
    {
        if avx2 {
            // SAFETY: the caller checked AVX2 and FMA.
            unsafe { add_row_avx2(acc, x, dz, k, b, y) };
        } else {
            add_row_with::<Sse>(acc, x, dz, k, b, y);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = avx2;
        add_row_with::<Scalar>(acc, x, dz, k, b, y);
    }
}

/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn add_row_avx2(acc: &mut [f32], x: &Activations, dz: &Activations, k: usize, b: usize, y: usize) {
    add_row_with::<Avx>(acc, x, dz, k, b, y);
}

/// [`add_row`] on the vectors of `I`: output channels in groups of two
/// vectors where they pair up (else one), input channels in blocks of
/// [`BLOCK_CHANNELS`].
#[inline(always)]
fn add_row_with<I: Isa>(acc: &mut [f32], x: &Activations, dz: &Activations, k: usize, b: usize, y: usize) {
    let vectors = dz.stride / I::WIDTH;
    let group = if vectors.is_multiple_of(2) { 2 } else { 1 };
    let pad = (k / 2) as isize;
    let dz_row = dz.offset(b, y as isize, 0);
    for t in 0..k * k {
        let (ky, kx) = ((t / k) as isize - pad, (t % k) as isize - pad);
        let x_row = x.offset(b, y as isize + ky, kx);
        for ci in (0..x.c).step_by(BLOCK_CHANNELS) {
            let channels = BLOCK_CHANNELS.min(x.c - ci);
            for v in (0..vectors).step_by(group) {
                let at = (t * x.c + ci) * dz.stride + v * I::WIDTH;
                let job = RowBlock {
                    acc: acc[at..].as_mut_ptr(),
                    acc_stride: dz.stride,
                    x: x.data[x_row + ci..].as_ptr(),
                    x_stride: x.stride,
                    dz: dz.data[dz_row + v * I::WIDTH..].as_ptr(),
                    dz_stride: dz.stride,
                    pixels: x.w,
                };
                // SAFETY: the block lies inside acc (channels rows of
                // group vectors from `at`), and the pixels' loads inside
                // the padded rows of x and dz (x's taps reach the border).
                unsafe {
                    match (group, channels) {
                        (2, 6) => job.run::<I, 6, 2>(),
                        (2, 5) => job.run::<I, 5, 2>(),
                        (2, 4) => job.run::<I, 4, 2>(),
                        (2, 3) => job.run::<I, 3, 2>(),
                        (2, 2) => job.run::<I, 2, 2>(),
                        (2, _) => job.run::<I, 1, 2>(),
                        (_, 6) => job.run::<I, 6, 1>(),
                        (_, 5) => job.run::<I, 5, 1>(),
                        (_, 4) => job.run::<I, 4, 1>(),
                        (_, 3) => job.run::<I, 3, 1>(),
                        (_, 2) => job.run::<I, 2, 1>(),
                        (_, _) => job.run::<I, 1, 1>(),
                    }
                }
            }
        }
    }
}

/// One register block over one row: `acc[r][v] += x[p][r] * dz[p][v]`
/// for the row's pixels p in order.
struct RowBlock {
    acc: *mut f32,
    acc_stride: usize,
    x: *const f32,
    x_stride: usize,
    dz: *const f32,
    dz_stride: usize,
    pixels: usize,
}

impl RowBlock {
    /// # Safety
    /// `acc` must hold R rows (`acc_stride` apart) of NV vectors, and `x`
    /// and `dz` R channels and NV vectors at each of `pixels` pixels.
    #[inline(always)]
    unsafe fn run<I: Isa, const R: usize, const NV: usize>(&self) {
        unsafe {
            let mut sums = [[I::zero(); NV]; R];
            for (r, row) in sums.iter_mut().enumerate() {
                for (v, s) in row.iter_mut().enumerate() {
                    *s = I::load(self.acc.add(r * self.acc_stride + v * I::WIDTH));
                }
            }
            for p in 0..self.pixels {
                let g = self.dz.add(p * self.dz_stride);
                let grads: [I::V; NV] = std::array::from_fn(|v| I::load(g.add(v * I::WIDTH)));
                let xp = self.x.add(p * self.x_stride);
                for (r, row) in sums.iter_mut().enumerate() {
                    let xv = I::splat(xp.add(r));
                    for (s, &gv) in row.iter_mut().zip(&grads) {
                        *s = I::mul_add(*s, xv, gv);
                    }
                }
            }
            for (r, row) in sums.iter().enumerate() {
                for (v, &s) in row.iter().enumerate() {
                    I::store(self.acc.add(r * self.acc_stride + v * I::WIDTH), s);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;
    use crate::segnet::ops::Tensor;

    fn random_tensor(rng: &mut Rng, n: usize, c: usize, h: usize, w: usize) -> Tensor {
        Tensor::from_vec(n, c, h, w, (0..n * c * h * w).map(|_| rng.normal() as f32).collect())
    }

    /// The weight gradient in f64, written from the definition on NCHW.
    fn reference(x: &Tensor, dz: &Tensor, k: usize) -> Vec<f64> {
        let pad = (k / 2) as isize;
        let mut out = vec![0.0f64; dz.c * x.c * k * k];
        for b in 0..x.n {
            for co in 0..dz.c {
                for ci in 0..x.c {
                    for t in 0..k * k {
                        let (ky, kx) = ((t / k) as isize - pad, (t % k) as isize - pad);
                        let mut s = 0.0f64;
                        for y in 0..x.h as isize {
                            for xx in 0..x.w as isize {
                                let (sy, sx) = (y + ky, xx + kx);
                                if sy >= 0 && sx >= 0 && sy < x.h as isize && sx < x.w as isize {
                                    s += f64::from(x.at(b, ci, sy as usize, sx as usize))
                                        * f64::from(dz.at(b, co, y as usize, xx as usize));
                                }
                            }
                        }
                        out[(co * x.c + ci) * k * k + t] += s;
                    }
                }
            }
        }
        out
    }

    /// Against the definition in f64, for channel counts that fill,
    /// straddle and undershoot the register blocks, odd sizes, both
    /// kernel sizes; and the AVX2 and portable builds bit for bit.
    #[test]
    fn weight_gradient_matches_the_definition_and_builds_agree() {
        let mut rng = Rng::new(11);
        for (k, cin, cout, h, w) in [
            (3usize, 3usize, 8usize, 7usize, 9usize),
            (3, 13, 16, 6, 5),
            (3, 16, 24, 4, 11),
            (1, 8, 4, 5, 6),
            (3, 2, 32, 9, 4),
        ] {
            let x = random_tensor(&mut rng, 2, cin, h, w);
            let dz = random_tensor(&mut rng, 2, cout, h, w);
            let (xa, dza) = (Activations::from_nchw(&x), Activations::from_nchw(&dz));
            let portable = weight_gradient_isa(&xa, &dza, k, false);
            let want = reference(&x, &dz, k);
            let scale = (2 * h * w) as f64;
            for (i, (&got, &want)) in portable.iter().zip(&want).enumerate() {
                assert!(
                    (f64::from(got) - want).abs() < 1e-5 * scale.sqrt() * 4.0,
                    "k {k}, {cin} -> {cout}: dw[{i}] {got} vs {want}"
                );
            }
            if has_avx2_fma() {
                assert_eq!(
                    weight_gradient_isa(&xa, &dza, k, true),
                    portable,
                    "AVX2 and portable builds differ"
                );
            }
        }
    }

    /// 1, 2 and 3 threads give the same bits (a batch of 4 x 40 rows: 16 runs).
    #[test]
    fn weight_gradient_does_not_depend_on_the_thread_count() {
        let mut rng = Rng::new(12);
        let x = Activations::from_nchw(&random_tensor(&mut rng, 4, 8, 40, 16));
        let dz = Activations::from_nchw(&random_tensor(&mut rng, 4, 16, 40, 16));
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| weight_gradient(&x, &dz, 3))
        };
        let one = on(1);
        for threads in [2, 3, 2] {
            assert_eq!(on(threads), one, "{threads} threads");
        }
    }
}
