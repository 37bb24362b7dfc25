//! The networks' kernels on NHWC activations with a zero halo: direct 3x3
//! and 1x1 convolution with batch norm, ReLU or bias fused into the store,
//! 2x2 max pooling, nearest 2x upsampling and the skip sum; for training
//! also the weight gradient ([`weight_gradient`]) and the passes of
//! [`train`] (batch norm on batch statistics, backward passes). A convolution can
//! also pool its output while the rows are in cache
//! ([`Conv3x3::apply_pooled`]) or pass each pair of rows straight to a
//! 1x1 convolution ([`PackedConv::apply_then_1x1`]: the last layer and
//! the classifier), with the bits of the separate passes.
//!
//! Why not im2col + GEMM (what [`ops`](super::ops), the reference, does): the
//! network's full-resolution layers have 8 to 16 channels, so an im2col
//! copy is nine times the activations and the GEMM has 8 to 16 rows; the
//! copies and zeroing cost as much as the products. Here an
//! [`Activations`] buffer keeps the channels of a pixel together, padded
//! to a multiple of 8 (one 256-bit vector), and stores a one-pixel border
//! of zeros, so a 3x3 tap never tests a bound. A [`PackedConv`] holds the
//! weights as `[group][ky][kx][ci][Q * 8]` (Q output vectors per group),
//! packed once per pass. The kernel keeps P pixels x Q vectors of sums in
//! registers and streams the weights past them.
//!
//! Every sum runs over (ky, kx, ci) in that order, as fused multiply-adds
//! (one rounding each): the portable build and the AVX2 + FMA build
//! (chosen at run time) give the same bits, on every CPU and at any thread
//! count.

use rayon::prelude::*;

use super::ops::Tensor;

mod direct;
mod pool;
mod simd;
pub mod train;
mod wgrad;
mod winograd;

pub use direct::PackedConv;
pub use pool::PooledBuffer;
pub use simd::Store;
pub use wgrad::weight_gradient;
pub use winograd::WinogradConv;

use pool::{give_back, take_buffer};

/// Lanes per channel vector; channel counts are padded to a multiple.
pub const LANES: usize = 8;

/// NHWC activations with a zero border: `data[offset(b, y, x) + c]` is
/// channel c of pixel (x, y) of image b, `offset(b, y, x) = ((b * rows +
/// y + 1) * cols + x + 1) * stride`. The border is one pixel wide, plus
/// one more row (column) where the height (width) is odd, so that
/// Winograd's 4x4 patches of 2x2 tiles stay inside. Padded channels and
/// the border stay zero.
#[derive(Debug, PartialEq)]
pub struct Activations {
    /// Batch size.
    pub n: usize,
    /// Height (without the border).
    pub h: usize,
    /// Width (without the border).
    pub w: usize,
    /// Channels.
    pub c: usize,
    /// Floats per pixel: `c` rounded up to a multiple of [`LANES`].
    pub stride: usize,
    /// The values.
    pub data: PooledBuffer,
}

impl Clone for Activations {
    fn clone(&self) -> Self {
        let (mut data, _) = take_buffer(self.data.len());
        data.copy_from_slice(&self.data);
        Activations { data, ..*self }
    }
}

impl Drop for Activations {
    fn drop(&mut self) {
        give_back(std::mem::take(&mut self.data));
    }
}

impl Activations {
    /// Zeros, border included.
    pub fn zeros(n: usize, c: usize, h: usize, w: usize) -> Activations {
        let (mut a, fresh) = Activations::unfilled(n, c, h, w);
        if !fresh {
            a.data.fill(0.0);
        }
        a
    }

    /// A zero border around an interior of unspecified values: for an
    /// output whose every interior float (padded channels included) is
    /// written next.
    pub fn bordered(n: usize, c: usize, h: usize, w: usize) -> Activations {
        let (mut a, fresh) = Activations::unfilled(n, c, h, w);
        // A fresh buffer's border is zero already. Writing it anyway would
        // touch nearly every page (a border pixel ends and starts each
        // row), so this one thread would take all of the buffer's first-
        // touch page faults before the parallel kernel that fills it.
        if fresh {
            return a;
        }
        let (rows, row_len, stride) = (a.rows(), a.row_len(), a.stride);
        for image in a.data.chunks_mut(rows * row_len) {
            image[..row_len].fill(0.0);
            image[(h + 1) * row_len..].fill(0.0);
            for row in image[row_len..(h + 1) * row_len].chunks_mut(row_len) {
                row[..stride].fill(0.0);
                row[(w + 1) * stride..].fill(0.0);
            }
        }
        a
    }

    /// Activations of this shape in a pooled buffer of unspecified values,
    /// and whether the buffer is fresh (all zeros; see `take_buffer`).
    fn unfilled(n: usize, c: usize, h: usize, w: usize) -> (Activations, bool) {
        let stride = c.div_ceil(LANES) * LANES;
        let (rows, cols) = (h + 2 + h % 2, w + 2 + w % 2);
        let (data, fresh) = take_buffer(n * rows * cols * stride);
        (
            Activations {
                n,
                h,
                w,
                c,
                stride,
                data,
            },
            fresh,
        )
    }

    /// Padded rows per image.
    fn rows(&self) -> usize {
        self.h + 2 + self.h % 2
    }

    /// Floats per padded row.
    fn row_len(&self) -> usize {
        (self.w + 2 + self.w % 2) * self.stride
    }

    /// Offset of pixel (x, y) of image b (border coordinates from -1).
    fn offset(&self, b: usize, y: isize, x: isize) -> usize {
        let row = (b * self.rows()) as isize + y + 1;
        row as usize * self.row_len() + (x + 1) as usize * self.stride
    }

    /// Each interior row as (image, y, the padded row: pixel x's channels
    /// start at `(x + 1) * stride`), for one task each.
    pub fn interior_rows_mut(&mut self) -> Vec<(usize, usize, &mut [f32])> {
        self.row_chunks_mut(1)
    }

    /// The interior rows of each image in chunks of `rows` (the last one
    /// shorter where they do not divide the height): (image, first row y,
    /// the padded rows), one task each.
    fn row_chunks_mut(&mut self, rows: usize) -> Vec<(usize, usize, &mut [f32])> {
        let (h, image_rows, row_len) = (self.h, self.rows(), self.row_len());
        self.data
            .chunks_mut(image_rows * row_len)
            .enumerate()
            .flat_map(|(b, image)| {
                image[row_len..(h + 1) * row_len]
                    .chunks_mut(rows * row_len)
                    .enumerate()
                    .map(move |(i, chunk)| (b, i * rows, chunk))
            })
            .collect()
    }

    /// From an NCHW tensor.
    pub fn from_nchw(t: &Tensor) -> Activations {
        let mut a = Activations::zeros(t.n, t.c, t.h, t.w);
        let (c, h, w, stride) = (t.c, t.h, t.w, a.stride);
        a.interior_rows_mut().into_par_iter().for_each(|(b, y, row)| {
            for x in 0..w {
                for ch in 0..c {
                    row[(x + 1) * stride + ch] = t.data[((b * c + ch) * h + y) * w + x];
                }
            }
        });
        a
    }

    /// To an NCHW tensor (the border and padded channels dropped).
    pub fn to_nchw(&self) -> Tensor {
        let (n, c, h, w) = (self.n, self.c, self.h, self.w);
        let mut t = Tensor::zeros(n, c, h, w);
        t.data.par_chunks_mut(c * h * w).enumerate().for_each(|(b, dst)| {
            for ch in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        dst[(ch * h + y) * w + x] = self.data[self.offset(b, y as isize, x as isize) + ch];
                    }
                }
            }
        });
        t
    }

    /// Per-pixel softmax over the channels, as an NCHW tensor: the same
    /// arithmetic as [`softmax`](crate::segnet::loss::softmax) of
    /// [`to_nchw`](Self::to_nchw), bit for bit, with the channels of a
    /// pixel read together.
    pub fn softmax_nchw(&self) -> Tensor {
        let mut t = Tensor::zeros(self.n, self.c, self.h, self.w);
        let plane = self.c * self.h * self.w;
        self.softmax_into(t.data.chunks_mut(plane.max(1)).collect(), self.w, self.h);
        t
    }

    /// [`softmax_nchw`](Self::softmax_nchw) of the top-left `w` x `h`
    /// pixels, one `(C, h, w)` vector per image: the same bits, written
    /// straight where the caller wants them (no padded tensor to crop).
    pub fn softmax_cropped(&self, w: usize, h: usize) -> Vec<Vec<f32>> {
        assert!(w <= self.w && h <= self.h, "crop {w}x{h} of {}x{}", self.w, self.h);
        let mut images: Vec<Vec<f32>> = (0..self.n).map(|_| vec![0.0f32; self.c * h * w]).collect();
        self.softmax_into(images.iter_mut().map(|v| &mut v[..]).collect(), w, h);
        images
    }

    /// The softmax of the top-left `w` x `h` pixels of each image into
    /// its `(C, h, w)` slice of `images`.
    fn softmax_into(&self, mut images: Vec<&mut [f32]>, w: usize, h: usize) {
        let (c, stride) = (self.c, self.stride);
        assert_eq!(images.len(), self.n, "one output per image");
        // One task per output row: that row of each class plane.
        let mut rows: Vec<(usize, usize, Vec<&mut [f32]>)> = Vec::with_capacity(self.n * h);
        for (b, image) in images.iter_mut().enumerate() {
            let mut planes: Vec<_> = image
                .chunks_mut((h * w).max(1))
                .map(|p| p.chunks_mut(w.max(1)))
                .collect();
            for y in 0..h {
                let pieces = planes.iter_mut().map(|p| p.next().expect("a row per plane")).collect();
                rows.push((b, y, pieces));
            }
        }
        rows.into_par_iter().for_each(|(b, y, mut planes)| {
            let row = self.offset(b, y as isize, 0);
            for x in 0..w {
                let v = &self.data[row + x * stride..row + x * stride + c];
                let max = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0;
                if let Ok(&four) = <&[f32; 4]>::try_from(v) {
                    // Four classes (the bundled networks'): the exps side by side.
                    let e = crate::mathf::expf4(four.map(|l| l - max));
                    for (plane, &e) in planes.iter_mut().zip(&e) {
                        plane[x] = e;
                        sum += e;
                    }
                } else {
                    for (plane, &l) in planes.iter_mut().zip(v) {
                        let e = crate::mathf::expf(l - max);
                        plane[x] = e;
                        sum += e;
                    }
                }
                for plane in planes.iter_mut() {
                    plane[x] /= sum;
                }
            }
        });
    }

    /// Adds `other` element-wise (same shape; borders and padding stay zero).
    pub fn add_assign(&mut self, other: &Activations) {
        self.combine(other, "add", |a, b| *a += b);
    }

    /// `f(a, b)` for each value `a` of these activations and the value `b`
    /// of `other` (the same shape; `op` names the operation in the panic).
    fn combine(&mut self, other: &Activations, op: &str, f: impl Fn(&mut f32, f32) + Sync) {
        assert_eq!(
            (self.n, self.c, self.h, self.w),
            (other.n, other.c, other.h, other.w),
            "{op}: shapes differ"
        );
        self.data
            .par_chunks_mut(1 << 14)
            .zip(other.data.par_chunks(1 << 14))
            .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, &b)| f(a, b)));
    }

    /// Adds `shift[b * c + ch]` to channel ch of every pixel of image b.
    pub fn add_per_channel(&mut self, shift: &[f32]) {
        let (c, w, stride) = (self.c, self.w, self.stride);
        self.interior_rows_mut().into_par_iter().for_each(|(b, _, row)| {
            let s = &shift[b * c..(b + 1) * c];
            for x in 0..w {
                let o = (x + 1) * stride;
                row[o..o + c].iter_mut().zip(s).for_each(|(v, s)| *v += s);
            }
        });
    }

    /// The mean of each channel of each image over its pixels (`[b * c +
    /// ch]`), summed in f64 in row-major pixel order, as an NCHW plane sum.
    pub fn channel_means(&self) -> Vec<f32> {
        let (c, h, w) = (self.c, self.h, self.w);
        let mut means = vec![0.0f32; self.n * c];
        let mut sums = vec![0.0f64; c];
        for b in 0..self.n {
            sums.fill(0.0);
            for y in 0..h {
                for x in 0..w {
                    let o = self.offset(b, y as isize, x as isize);
                    sums.iter_mut()
                        .zip(&self.data[o..o + c])
                        .for_each(|(s, &v)| *s += f64::from(v));
                }
            }
            for (m, s) in means[b * c..(b + 1) * c].iter_mut().zip(&sums) {
                *m = (s / (h * w) as f64) as f32;
            }
        }
        means
    }
}

/// 2x2 max pooling (even sizes): the first of the largest, as
/// [`maxpool_forward`](super::ops::maxpool_forward) picks it.
pub fn maxpool(x: &Activations) -> Activations {
    let mut out = pooled_shape(x.n, x.c, x.h, x.w);
    let (row_len, rows) = (x.row_len(), x.rows());
    out.interior_rows_mut().into_par_iter().for_each(|(b, y, row)| {
        let top = (b * rows + 2 * y + 1) * row_len;
        let pair = &x.data[top..top + 2 * row_len];
        pool_rows(pair, row, x.w, x.stride);
    });
    out
}

/// The output of [`maxpool`] of an (n, c, h, w) input, its interior unset.
fn pooled_shape(n: usize, c: usize, h: usize, w: usize) -> Activations {
    assert!(
        h.is_multiple_of(2) && w.is_multiple_of(2),
        "max pooling needs even sizes, got {h}x{w}"
    );
    Activations::bordered(n, c, h / 2, w / 2)
}

/// One pooled row per task of a convolution that pools its output
/// (`pooled`: the pooling of an (n, c, h, w) output, whose tasks are its
/// `tasks` pairs of rows), or None for each task where it does not.
fn pooled_rows_of(
    pooled: Option<&mut Activations>,
    (n, c, h, w): (usize, usize, usize, usize),
    tasks: usize,
) -> Vec<Option<&mut [f32]>> {
    let rows: Vec<Option<&mut [f32]>> = match pooled {
        Some(p) => {
            assert_eq!((p.n, p.c, 2 * p.h, 2 * p.w), (n, c, h, w), "pooled shape");
            p.interior_rows_mut().into_iter().map(|(_, _, row)| Some(row)).collect()
        }
        None => (0..tasks).map(|_| None).collect(),
    };
    assert_eq!(rows.len(), tasks, "one pooled row per pair of rows");
    rows
}

/// One row of [`maxpool`]: `pair` holds two padded input rows of width
/// `w` (pixel x's channels at `(x + 1) * stride`), `dst` the padded
/// pooled row. Shared by the convolutions that pool their own output
/// while it is in cache ([`Conv3x3::apply_pooled`]), so both give the
/// same bits.
fn pool_rows(pair: &[f32], dst: &mut [f32], w: usize, stride: usize) {
    let (top, bottom) = pair.split_at(pair.len() / 2);
    for xo in 0..w / 2 {
        let o = (xo + 1) * stride;
        let (s0, s1) = ((2 * xo + 1) * stride, (2 * xo + 2) * stride);
        let (a, b1) = (&top[s0..s0 + stride], &top[s1..s1 + stride]);
        let (c2, d) = (&bottom[s0..s0 + stride], &bottom[s1..s1 + stride]);
        // Padded channels: the largest of zeros, zero.
        for ((((dst, &a), &b1), &c2), &d) in dst[o..o + stride].iter_mut().zip(a).zip(b1).zip(c2).zip(d) {
            let mut best = a;
            for v in [b1, c2, d] {
                if v > best {
                    best = v;
                }
            }
            *dst = best;
        }
    }
}

/// Nearest-neighbour 2x upsampling.
pub fn upsample(x: &Activations) -> Activations {
    let (oh, ow) = (2 * x.h, 2 * x.w);
    let mut out = Activations::bordered(x.n, x.c, oh, ow);
    let stride = x.stride;
    out.interior_rows_mut().into_par_iter().for_each(|(b, y, row)| {
        for xo in 0..ow {
            let s = x.offset(b, (y / 2) as isize, (xo / 2) as isize);
            row[(xo + 1) * stride..(xo + 2) * stride].copy_from_slice(&x.data[s..s + stride]);
        }
    });
    out
}

/// Input and output channels from which a 3x3 convolution takes
/// Winograd's F(2x2, 3x3): with fewer, the transforms cost as much as the
/// multiplies they save (`cargo bench --bench segnet -- --layers`).
pub const WINOGRAD_MIN_CIN: usize = 8;
/// See [`WINOGRAD_MIN_CIN`].
pub const WINOGRAD_MIN_COUT: usize = 16;

/// A 3x3 convolution packed for the kernel that suits its channel
/// counts: Winograd's F(2x2, 3x3) where it pays, else direct.
#[derive(Clone, Debug)]
pub enum Conv3x3 {
    /// Direct convolution.
    Direct(PackedConv),
    /// Winograd's F(2x2, 3x3).
    Winograd(WinogradConv),
}

impl Conv3x3 {
    /// Packs `weight[co][ci * 9 + ky * 3 + kx]`; the store as [`PackedConv::new`]'s.
    pub fn new(cin: usize, cout: usize, weight: &[f32], scale: &[f32], shift: &[f32], store: Store) -> Conv3x3 {
        if cin >= WINOGRAD_MIN_CIN && cout >= WINOGRAD_MIN_COUT {
            Conv3x3::Winograd(WinogradConv::new(cin, cout, weight, scale, shift, store))
        } else {
            Conv3x3::Direct(PackedConv::new(cin, cout, 3, weight, scale, shift, store))
        }
    }

    /// The convolution (stride 1, "same" zero padding) of `x`.
    pub fn apply(&self, x: &Activations) -> Activations {
        match self {
            Conv3x3::Direct(c) => c.apply(x),
            Conv3x3::Winograd(c) => c.apply(x),
        }
    }

    /// The convolution of `x` with `residual` (of the output's shape)
    /// added after batch norm and ReLU: the same bits as
    /// [`apply`](Self::apply) followed by [`Activations::add_assign`].
    pub fn apply_add(&self, x: &Activations, residual: &Activations) -> Activations {
        match self {
            Conv3x3::Direct(c) => c.apply_add(x, residual),
            Conv3x3::Winograd(c) => c.apply_add(x, residual),
        }
    }

    /// [`apply`](Self::apply) (`residual` None) or
    /// [`apply_add`](Self::apply_add), and the [`maxpool`] of that output,
    /// pooled by each task from the two rows it has just written: the
    /// same bits as the convolution followed by [`maxpool`].
    pub fn apply_pooled(&self, x: &Activations, residual: Option<&Activations>) -> (Activations, Activations) {
        let avx2 = has_avx2_fma();
        match self {
            Conv3x3::Direct(c) => c.apply_pooled_isa(x, residual, avx2),
            Conv3x3::Winograd(c) => c.apply_pooled_isa(x, residual, avx2),
        }
    }

    /// `next` (a 1x1 convolution) of [`apply`](Self::apply)`(x)`, bit for
    /// bit; the direct kernel never writes the intermediate out
    /// ([`PackedConv::apply_then_1x1`]).
    pub fn apply_then_1x1(&self, x: &Activations, next: &PackedConv) -> Activations {
        match self {
            Conv3x3::Direct(c) => c.apply_then_1x1(x, next),
            Conv3x3::Winograd(c) => next.apply(&c.apply(x)),
        }
    }

    /// [`apply_add`](Self::apply_add) of [`upsample`]`(x)`, bit for bit
    /// (both kernels read the upsampling from `x` without writing it).
    pub fn apply_upsampled_add(&self, x: &Activations, residual: &Activations) -> Activations {
        match self {
            Conv3x3::Direct(c) => c.apply_upsampled_add(x, residual),
            Conv3x3::Winograd(c) => c.apply_upsampled_add(x, residual),
        }
    }
}

/// Whether the kernels can run their AVX2 + FMA build (the same
/// arithmetic; `VIEWMAP_PORTABLE=1` forces the portable one).
fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::env::var_os("VIEWMAP_PORTABLE").is_none()
            && is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    fn random_tensor(rng: &mut Rng, n: usize, c: usize, h: usize, w: usize) -> Tensor {
        Tensor::from_vec(n, c, h, w, (0..n * c * h * w).map(|_| rng.normal() as f32).collect())
    }

    /// Direct convolution in f64, written from the definition.
    fn conv_reference(x: &Tensor, weight: &[f32], cout: usize, k: usize) -> Vec<f64> {
        let (n, cin, h, w) = (x.n, x.c, x.h, x.w);
        let pad = (k / 2) as isize;
        let mut out = vec![0.0f64; n * cout * h * w];
        for b in 0..n {
            for co in 0..cout {
                for y in 0..h {
                    for xx in 0..w {
                        let mut s = 0.0f64;
                        for ci in 0..cin {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let (sy, sx) = (y as isize + ky as isize - pad, xx as isize + kx as isize - pad);
                                    if sy >= 0 && sx >= 0 && (sy as usize) < h && (sx as usize) < w {
                                        s += f64::from(weight[(co * cin + ci) * k * k + ky * k + kx])
                                            * f64::from(x.at(b, ci, sy as usize, sx as usize));
                                    }
                                }
                            }
                        }
                        out[((b * cout + co) * h + y) * w + xx] = s;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn conv_matches_the_definition_for_every_shape_and_tail() {
        let mut rng = Rng::new(41);
        // Channel counts below, at and past a vector, odd and paired groups,
        // widths that leave every tail length.
        for &(cin, cout, k, h, w) in &[
            (3, 8, 3, 5, 9),
            (2, 8, 3, 4, 13),
            (8, 16, 3, 3, 11),
            (16, 24, 3, 6, 7),
            (5, 4, 1, 3, 10),
            (8, 4, 1, 2, 15),
            (12, 32, 3, 4, 6),
            (16, 16, 3, 6, 10),
            (8, 8, 3, 2, 18),
            (32, 24, 3, 4, 4),
        ] {
            let x = random_tensor(&mut rng, 2, cin, h, w);
            let weight: Vec<f32> = (0..cout * cin * k * k).map(|_| rng.normal() as f32).collect();
            let scale: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            let shift: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            let want = conv_reference(&x, &weight, cout, k);
            let input = Activations::from_nchw(&x);
            for (store, winograd) in [
                (Store::AffineRelu, false),
                (Store::Bias, false),
                (Store::AffineRelu, true),
                (Store::Bias, true),
            ] {
                if winograd && k != 3 {
                    continue;
                }
                let got = if winograd {
                    WinogradConv::new(cin, cout, &weight, &scale, &shift, store).apply(&input)
                } else {
                    PackedConv::new(cin, cout, k, &weight, &scale, &shift, store).apply(&input)
                };
                assert_eq!((got.c, got.h, got.w), (cout, h, w));
                let got = got.to_nchw();
                for (i, (&g, &s)) in got.data.iter().zip(&want).enumerate() {
                    let co = (i / (h * w)) % cout;
                    let e = match store {
                        Store::AffineRelu => (s * f64::from(scale[co]) + f64::from(shift[co])).max(0.0),
                        Store::Bias => s + f64::from(shift[co]),
                    };
                    assert!(
                        (f64::from(g) - e).abs() <= 1e-4 * (1.0 + e.abs()),
                        "cin {cin} cout {cout} k {k} {h}x{w} {store:?} winograd {winograd} at {i}: {g} vs {e}"
                    );
                }
            }
        }
    }

    #[test]
    fn border_and_padded_channels_stay_zero() {
        let mut rng = Rng::new(3);
        let x = random_tensor(&mut rng, 1, 3, 4, 6);
        let weight: Vec<f32> = (0..5 * 3 * 9).map(|_| rng.normal() as f32).collect();
        let shift = vec![1.0f32; 5];
        let input = Activations::from_nchw(&x);
        for out in [
            PackedConv::new(3, 5, 3, &weight, &[], &shift, Store::Bias).apply(&input),
            WinogradConv::new(3, 5, &weight, &[], &shift, Store::Bias).apply(&input),
        ] {
            for y in -1..=4isize {
                for xx in -1..=6isize {
                    let o = out.offset(0, y, xx);
                    let inside = (0..4).contains(&y) && (0..6).contains(&xx);
                    for c in 0..out.stride {
                        if !inside || c >= 5 {
                            assert_eq!(out.data[o + c], 0.0, "({xx}, {y}) channel {c}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn pooling_upsampling_sums_and_means_match_the_nchw_ops() {
        let mut rng = Rng::new(8);
        let x = random_tensor(&mut rng, 2, 11, 6, 8);
        let a = Activations::from_nchw(&x);
        assert_eq!(a.to_nchw(), x);
        assert_eq!(maxpool(&a).to_nchw(), crate::segnet::ops::maxpool_forward(&x).0);
        assert_eq!(upsample(&a).to_nchw(), crate::segnet::ops::upsample_forward(&x));
        let y = random_tensor(&mut rng, 2, 11, 6, 8);
        let mut sum = a.clone();
        sum.add_assign(&Activations::from_nchw(&y));
        assert_eq!(sum.to_nchw(), x.add(&y));
        let means = a.channel_means();
        for (i, plane) in x.data.chunks_exact(48).enumerate() {
            let m = (plane.iter().map(|&v| f64::from(v)).sum::<f64>() / 48.0) as f32;
            assert_eq!(means[i], m);
        }
        let shift: Vec<f32> = (0..22).map(|i| i as f32).collect();
        let mut shifted = a.clone();
        shifted.add_per_channel(&shift);
        let back = shifted.to_nchw();
        for (i, plane) in back.data.chunks_exact(48).enumerate() {
            for (j, &v) in plane.iter().enumerate() {
                assert_eq!(v, x.data[i * 48 + j] + shift[i]);
            }
        }
    }

    #[test]
    fn softmax_whole_and_cropped_is_the_nchw_softmax_bit_for_bit() {
        let mut rng = Rng::new(13);
        let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        // 4 classes (one vector, half padding) and 11 (two vectors).
        for c in [4, 11] {
            let mut x = random_tensor(&mut rng, 2, c, 7, 9);
            x.data.iter_mut().for_each(|v| *v *= 8.0);
            let reference = crate::segnet::loss::softmax(&x);
            let a = Activations::from_nchw(&x);
            assert_eq!(bits(&a.softmax_nchw().data), bits(&reference.data));
            for (w, h) in [(9, 7), (5, 3), (1, 7), (9, 1)] {
                let cropped = a.softmax_cropped(w, h);
                assert_eq!(cropped.len(), 2);
                for (b, image) in cropped.iter().enumerate() {
                    let mut expected = Vec::new();
                    for ch in 0..c {
                        for y in 0..h {
                            let start = ((b * c + ch) * 7 + y) * 9;
                            expected.extend_from_slice(&reference.data[start..start + w]);
                        }
                    }
                    assert_eq!(bits(image), bits(&expected), "{c} classes, {w}x{h}, image {b}");
                }
            }
        }
    }

    #[test]
    fn fused_residuals_are_the_separate_sum_bit_for_bit() {
        let mut rng = Rng::new(21);
        let bits = |a: &Activations| a.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        // One output vector (the direct kernel reads the upsampling in
        // place) with every tail of its 6-pixel tiles, and two (a copy).
        for &(cin, cout, h, w) in &[
            (8, 8, 5, 11),
            (16, 8, 7, 14),
            (12, 5, 4, 2),
            (3, 8, 9, 26),
            (16, 8, 4, 18),
            (16, 32, 6, 9),
            (4, 16, 3, 4),
        ] {
            let x = Activations::from_nchw(&random_tensor(&mut rng, 2, cin, h, w));
            let residual = Activations::from_nchw(&random_tensor(&mut rng, 2, cout, h, w));
            let weight: Vec<f32> = (0..cout * cin * 9).map(|_| rng.normal() as f32).collect();
            let scale: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            let shift: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            for conv in [
                Conv3x3::Direct(PackedConv::new(
                    cin,
                    cout,
                    3,
                    &weight,
                    &scale,
                    &shift,
                    Store::AffineRelu,
                )),
                Conv3x3::Winograd(WinogradConv::new(cin, cout, &weight, &scale, &shift, Store::AffineRelu)),
            ] {
                let mut separate = conv.apply(&x);
                separate.add_assign(&residual);
                let fused = conv.apply_add(&x, &residual);
                assert_eq!(bits(&fused), bits(&separate), "{cin}->{cout} {h}x{w}");
                // The upsampling read in place, from a half-size input.
                let half = Activations::from_nchw(&random_tensor(&mut rng, 2, cin, h.div_ceil(2), w.div_ceil(2)));
                let big = Activations::from_nchw(&random_tensor(&mut rng, 2, cout, 2 * half.h, 2 * half.w));
                assert_eq!(
                    bits(&conv.apply_upsampled_add(&half, &big)),
                    bits(&conv.apply_add(&upsample(&half), &big)),
                    "upsampled {cin}->{cout} {h}x{w}"
                );
            }
        }
    }

    #[test]
    fn fused_pooling_and_classifier_are_the_separate_passes_bit_for_bit() {
        let mut rng = Rng::new(34);
        let bits = |a: &Activations| a.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let builds: &[bool] = if has_avx2_fma() { &[false, true] } else { &[false] };
        // Direct with one output vector (pooled and 1x1 fused per two-row
        // task), direct with two (separate passes), Winograd; odd heights
        // leave the 1x1 fusion a one-row last task.
        for &(cin, cout, h, w) in &[
            (3, 8, 6, 10),
            (8, 8, 4, 26),
            (16, 8, 8, 6),
            (3, 16, 4, 8),
            (8, 16, 6, 12),
            (16, 32, 4, 20),
        ] {
            let x = Activations::from_nchw(&random_tensor(&mut rng, 2, cin, h, w));
            let residual = Activations::from_nchw(&random_tensor(&mut rng, 2, cout, h, w));
            let weight: Vec<f32> = (0..cout * cin * 9).map(|_| rng.normal() as f32).collect();
            let scale: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            let shift: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            let direct = PackedConv::new(cin, cout, 3, &weight, &scale, &shift, Store::AffineRelu);
            let winograd = WinogradConv::new(cin, cout, &weight, &scale, &shift, Store::AffineRelu);
            for &avx2 in builds {
                for r in [None, Some(&residual)] {
                    let (full, pooled) = direct.apply_pooled_isa(&x, r, avx2);
                    let separate = direct.apply_isa(&x, r, avx2);
                    assert_eq!(bits(&full), bits(&separate), "direct {cin}->{cout} avx2 {avx2}");
                    assert_eq!(bits(&pooled), bits(&maxpool(&separate)), "direct pooled {cin}->{cout}");
                    let (full, pooled) = winograd.apply_pooled_isa(&x, r, avx2);
                    let separate = winograd.apply_isa(&x, r, avx2);
                    assert_eq!(bits(&full), bits(&separate), "winograd {cin}->{cout} avx2 {avx2}");
                    assert_eq!(
                        bits(&pooled),
                        bits(&maxpool(&separate)),
                        "winograd pooled {cin}->{cout}"
                    );
                }
                // A classifier of 4 and of 11 classes (one and two vectors).
                for classes in [4, 11] {
                    let wc: Vec<f32> = (0..classes * cout).map(|_| rng.normal() as f32).collect();
                    let bias: Vec<f32> = (0..classes).map(|_| rng.normal() as f32).collect();
                    let classifier = PackedConv::new(cout, classes, 1, &wc, &[], &bias, Store::Bias);
                    for height in [h, h - 1] {
                        let xs = Activations::from_nchw(&random_tensor(&mut rng, 2, cin, height, w));
                        let separate = classifier.apply_isa(&direct.apply_isa(&xs, None, avx2), None, avx2);
                        let fused = direct.apply_then_1x1_isa(&xs, &classifier, avx2);
                        assert_eq!(
                            bits(&fused),
                            bits(&separate),
                            "{cin}->{cout}->{classes} {height}x{w} avx2 {avx2}"
                        );
                    }
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn portable_and_avx2_builds_give_the_same_bits() {
        if !has_avx2_fma() {
            return;
        }
        let mut rng = Rng::new(12);
        let bits = |a: &Activations| a.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for &(cin, cout, h, w) in &[
            (16, 32, 6, 22),
            (3, 8, 4, 13),
            (8, 24, 2, 10),
            (64, 16, 4, 6),
            (16, 8, 6, 30),
        ] {
            let x = Activations::from_nchw(&random_tensor(&mut rng, 2, cin, h, w));
            let weight: Vec<f32> = (0..cout * cin * 9).map(|_| rng.normal() as f32).collect();
            let scale: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            let shift: Vec<f32> = (0..cout).map(|_| rng.normal() as f32).collect();
            let residual = Activations::from_nchw(&random_tensor(&mut rng, 2, cout, h, w));
            let direct = PackedConv::new(cin, cout, 3, &weight, &scale, &shift, Store::AffineRelu);
            let winograd = WinogradConv::new(cin, cout, &weight, &scale, &shift, Store::AffineRelu);
            for r in [None, Some(&residual)] {
                let portable = direct.apply_isa(&x, r, false);
                assert!(portable.data.iter().any(|&v| v != 0.0));
                assert_eq!(
                    bits(&portable),
                    bits(&direct.apply_isa(&x, r, true)),
                    "direct {cin}->{cout}"
                );
                let portable = winograd.apply_isa(&x, r, false);
                assert_eq!(
                    bits(&portable),
                    bits(&winograd.apply_isa(&x, r, true)),
                    "winograd {cin}->{cout}"
                );
            }
            // The upsampling read in place (one output vector) or copied.
            let half = Activations::from_nchw(&random_tensor(&mut rng, 2, cin, h.div_ceil(2), w.div_ceil(2)));
            let big = Activations::from_nchw(&random_tensor(&mut rng, 2, cout, 2 * half.h, 2 * half.w));
            assert_eq!(
                bits(&direct.apply_upsampled_isa(&half, &big, false)),
                bits(&direct.apply_upsampled_isa(&half, &big, true)),
                "upsampled direct {cin}->{cout}"
            );
        }
    }
}
