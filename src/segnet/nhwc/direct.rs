//! Direct convolution (3x3 or 1x1, stride 1, "same" zero padding) on
//! [`Activations`]: the weights packed as `[group][ky][kx][ci][Q *
//! LANES]`, one output row per task, P pixels x Q vectors of sums in
//! registers.

use rayon::prelude::*;

#[cfg(not(target_arch = "x86_64"))]
use super::simd::Scalar;
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx, Sse};
use super::simd::{Epilogue, Isa, Op, Store, Taps, run_tiles, run_tiles_two_rows};
use super::{Activations, LANES, has_avx2_fma, maxpool, pool_rows, pooled_rows_of, pooled_shape, upsample};

/// A convolution's weights packed for the kernel, with its per-channel
/// scale and shift (padded channels: zero).
#[derive(Clone, Debug)]
pub struct PackedConv {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size: 3 or 1.
    pub k: usize,
    /// Output vectors per group (Q).
    pub group: usize,
    /// `[group][ky][kx][ci][Q][LANES]`.
    weights: Vec<f32>,
    scale: Vec<f32>,
    shift: Vec<f32>,
    store: Store,
}

/// Output vectors per group for `cout` channels: two where they pair up.
pub(super) fn group_for(cout: usize) -> usize {
    if cout.div_ceil(LANES).is_multiple_of(2) { 2 } else { 1 }
}

/// The per-channel scale and shift of a store, padded with zeros to a
/// multiple of [`LANES`] (`scale` only for [`Store::AffineRelu`]).
pub(super) fn padded_scale_shift(cout: usize, scale: &[f32], shift: &[f32], store: Store) -> (Vec<f32>, Vec<f32>) {
    let padded = cout.div_ceil(LANES) * LANES;
    let mut sc = vec![0.0f32; padded];
    let mut sh = vec![0.0f32; padded];
    if store == Store::AffineRelu {
        sc[..cout].copy_from_slice(scale);
    }
    sh[..cout].copy_from_slice(shift);
    (sc, sh)
}

impl PackedConv {
    /// Packs `weight[co][ci * k*k + ky*k + kx]` (the layout of
    /// [`ConvWeights`](super::ops::ConvWeights)); `scale` is used by
    /// [`Store::AffineRelu`] only (pass an empty slice for a bias).
    pub fn new(
        cin: usize,
        cout: usize,
        k: usize,
        weight: &[f32],
        scale: &[f32],
        shift: &[f32],
        store: Store,
    ) -> PackedConv {
        assert!(k == 1 || k == 3, "kernel size {k}");
        assert_eq!(weight.len(), cout * cin * k * k, "conv weight size");
        assert_eq!(shift.len(), cout, "shift size");
        let q = group_for(cout);
        let padded = cout.div_ceil(LANES) * LANES;
        let groups = padded / (q * LANES);
        let kk = k * k;
        let mut weights = vec![0.0f32; groups * kk * cin * q * LANES];
        for co in 0..cout {
            let (g, within) = (co / (q * LANES), co % (q * LANES));
            for ci in 0..cin {
                for t in 0..kk {
                    weights[((g * kk + t) * cin + ci) * q * LANES + within] = weight[(co * cin + ci) * kk + t];
                }
            }
        }
        let (sc, sh) = padded_scale_shift(cout, scale, shift, store);
        PackedConv {
            cin,
            cout,
            k,
            group: q,
            weights,
            scale: sc,
            shift: sh,
            store,
        }
    }

    /// The convolution (stride 1, "same" zero padding) of `x`.
    pub fn apply(&self, x: &Activations) -> Activations {
        self.apply_isa(x, None, has_avx2_fma())
    }

    /// The convolution of `x` with `residual` (of the output's shape) added
    /// after batch norm and ReLU.
    pub fn apply_add(&self, x: &Activations, residual: &Activations) -> Activations {
        self.apply_isa(x, Some(residual), has_avx2_fma())
    }

    /// The convolution of the nearest 2x upsampling of `x`, with `residual`
    /// (of the output's shape) added after batch norm and ReLU: the same
    /// bits as [`apply_add`](Self::apply_add) of
    /// [`upsample`](super::upsample)`(x)`. A 3x3 convolution with one
    /// vector of outputs reads the upsampling in place (each input pixel
    /// stands for two columns and two rows of it); others convolve a copy.
    pub fn apply_upsampled_add(&self, x: &Activations, residual: &Activations) -> Activations {
        self.apply_upsampled_isa(x, residual, has_avx2_fma())
    }

    /// The convolution (plus `residual`, as [`apply_add`](Self::apply_add))
    /// and its [`maxpool`](super::maxpool), by the AVX2 build (`avx2`) or
    /// the portable one. With one vector of outputs (3x3) each two-row
    /// task pools its rows as it finishes them; otherwise the pooling is
    /// a pass of its own.
    pub(super) fn apply_pooled_isa(
        &self,
        x: &Activations,
        residual: Option<&Activations>,
        avx2: bool,
    ) -> (Activations, Activations) {
        if self.k == 3 && self.group == 1 {
            let mut pooled = pooled_shape(x.n, self.cout, x.h, x.w);
            let out = self.apply_from(x, false, residual, Some(&mut pooled), avx2);
            (out, pooled)
        } else {
            let out = self.apply_isa(x, residual, avx2);
            let pooled = maxpool(&out);
            (out, pooled)
        }
    }

    /// `next` (a 1x1 convolution) of this convolution's output: the same
    /// bits as `next.apply(&self.apply(x))`. With one vector of outputs
    /// (3x3), each task writes its two rows of this output to scratch and
    /// convolves them with `next` from there, so the whole intermediate
    /// is never written out (the network's last 3x3 layer and its
    /// classifier, at full resolution).
    pub fn apply_then_1x1(&self, x: &Activations, next: &PackedConv) -> Activations {
        self.apply_then_1x1_isa(x, next, has_avx2_fma())
    }

    /// [`apply_then_1x1`](Self::apply_then_1x1) by the AVX2 build (`avx2`)
    /// or the portable one.
    pub(super) fn apply_then_1x1_isa(&self, x: &Activations, next: &PackedConv, avx2: bool) -> Activations {
        assert_eq!(next.k, 1, "the second convolution is 1x1");
        assert_eq!(next.cin, self.cout, "1x1 input channels");
        if !(self.k == 3 && self.group == 1) {
            return next.apply_isa(&self.apply_isa(x, None, avx2), None, avx2);
        }
        assert_eq!(x.c, self.cin, "conv input channels");
        let (h, w) = (x.h, x.w);
        let mut out = Activations::bordered(x.n, next.cout, h, w);
        let (row_len, out_stride) = (out.row_len(), out.stride);
        let tasks = out.row_chunks_mut(2);
        tasks.into_par_iter().for_each(|(b, y, dst)| {
            MIDDLE.with_borrow_mut(|middle| {
                // Two rows of this convolution's output (borders unused: the
                // 1x1 reads pixels 0..w only).
                if middle.as_ref().is_none_or(|m| (m.c, m.w) != (self.cout, w)) {
                    *middle = Some(Activations::zeros(1, self.cout, 2, w));
                }
                let middle = middle.as_mut().expect("just set");
                let mid_row = middle.row_len();
                let n_rows = dst.len() / row_len;
                let job = RowJob {
                    conv: self,
                    x,
                    upsampled: false,
                    w,
                    b,
                    y,
                    out_stride: middle.stride,
                    residual: None,
                };
                job.run_isa(&mut middle.data[mid_row..(n_rows + 1) * mid_row], avx2);
                for (r, dst_row) in dst.chunks_mut(row_len).enumerate() {
                    let second = RowJob {
                        conv: next,
                        x: middle,
                        upsampled: false,
                        w,
                        b: 0,
                        y: r,
                        out_stride,
                        residual: None,
                    };
                    second.run_isa(dst_row, avx2);
                }
            })
        });
        out
    }

    /// [`apply_upsampled_add`](Self::apply_upsampled_add) by the AVX2
    /// build (`avx2`: AVX2 and FMA, which the CPU must have) or the portable one.
    pub(super) fn apply_upsampled_isa(&self, x: &Activations, residual: &Activations, avx2: bool) -> Activations {
        if self.k == 3 && self.group == 1 {
            self.apply_from(x, true, Some(residual), None, avx2)
        } else {
            self.apply_isa(&upsample(x), Some(residual), avx2)
        }
    }

    /// [`apply`](Self::apply) or [`apply_add`](Self::apply_add) by the AVX2
    /// build (`avx2`: AVX2 and FMA, which the CPU must have) or the portable one.
    pub(super) fn apply_isa(&self, x: &Activations, residual: Option<&Activations>, avx2: bool) -> Activations {
        self.apply_from(x, false, residual, None, avx2)
    }

    /// The convolution of `x`, or of its upsampling (`upsampled`: 3x3,
    /// one vector of outputs); `pooled` (two-row tasks only): the output's
    /// max pooling, filled by the task that writes each pair of rows.
    fn apply_from(
        &self,
        x: &Activations,
        upsampled: bool,
        residual: Option<&Activations>,
        pooled: Option<&mut Activations>,
        avx2: bool,
    ) -> Activations {
        assert_eq!(x.c, self.cin, "conv input channels");
        let scale = if upsampled { 2 } else { 1 };
        let (h, w) = (x.h * scale, x.w * scale);
        check_residual(residual, self.cout, (x.n, h, w), self.store);
        let mut out = Activations::bordered(x.n, self.cout, h, w);
        let out_stride = out.stride;
        // One vector of outputs per pixel: two rows per task, sharing loads.
        let pairs = self.k == 3 && self.group == 1;
        assert!(
            pairs || !upsampled,
            "the upsampling is read in place by the two-row kernel only"
        );
        let tasks = out.row_chunks_mut(if pairs { 2 } else { 1 });
        assert!(pairs || pooled.is_none(), "pooled by the two-row kernel only");
        // Each two-row task's pooled row, where pooling is fused.
        let pooled_rows = pooled_rows_of(pooled, (x.n, self.cout, h, w), tasks.len());
        tasks
            .into_par_iter()
            .zip(pooled_rows)
            .for_each(|((b, y, dst), pooled_row)| {
                let job = RowJob {
                    conv: self,
                    x,
                    upsampled,
                    w,
                    b,
                    y,
                    out_stride,
                    residual,
                };
                job.run_isa(dst, avx2);
                if let Some(row) = pooled_row {
                    pool_rows(dst, row, w, out_stride);
                }
            });
        out
    }
}

/// Checks that a residual has the output's shape (`cout` channels, `(n,
/// h, w)`), and that the store is one a residual can follow.
pub(super) fn check_residual(
    residual: Option<&Activations>,
    cout: usize,
    (n, h, w): (usize, usize, usize),
    store: Store,
) {
    if let Some(r) = residual {
        assert_eq!((r.n, r.c, r.h, r.w), (n, cout, h, w), "residual shape");
        assert_eq!(store, Store::AffineRelu, "a residual follows batch norm and ReLU");
    }
}

thread_local! {
    /// Each thread's two rows of the first convolution's output in
    /// [`PackedConv::apply_then_1x1`], kept between tasks and calls.
    static MIDDLE: std::cell::RefCell<Option<Activations>> = const { std::cell::RefCell::new(None) };
}

/// One output row of one image.
struct RowJob<'a> {
    conv: &'a PackedConv,
    x: &'a Activations,
    /// Whether the input is the nearest 2x upsampling of `x`.
    upsampled: bool,
    /// The output's width.
    w: usize,
    b: usize,
    y: usize,
    /// Floats per output pixel.
    out_stride: usize,
    /// What the store adds after batch norm and ReLU (the output's layout).
    residual: Option<&'a Activations>,
}

impl RowJob<'_> {
    /// Fills `dst` (as [`run`](Self::run)) by the AVX2 build (`avx2`: AVX2
    /// and FMA, which the CPU must have) or the portable one.
    fn run_isa(&self, dst: &mut [f32], avx2: bool) {
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: the CPU has AVX2 and FMA (checked by the caller at run time).
            unsafe { self.run_avx2(dst) };
            return;
        }
        let _ = avx2;
        self.run(dst);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run_avx2(&self, dst: &mut [f32]) {
        let two = dst.len() > (self.w + 2 + self.w % 2) * self.out_stride;
        // SAFETY: as `run`'s; AVX and FMA are enabled here.
        unsafe {
            match (self.conv.group, two, self.upsampled) {
                (_, true, true) => self.groups::<Avx, 1, 6, true, true>(dst),
                (2, _, _) => self.groups::<Avx, 2, 6, false, false>(dst),
                (_, true, _) => self.groups::<Avx, 1, 5, true, false>(dst),
                _ => self.groups::<Avx, 1, 8, false, false>(dst),
            }
        }
    }

    /// Fills the row's pixels (`dst`: the output's padded row, or two
    /// padded rows where the conv has one vector of outputs, 3x3).
    fn run(&self, dst: &mut [f32]) {
        let two = dst.len() > (self.w + 2 + self.w % 2) * self.out_stride;
        // SAFETY: SSE is part of the x86-64 baseline; `groups` stays in bounds.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            match (self.conv.group, two, self.upsampled) {
                (_, true, true) => self.groups::<Sse, 2, 2, true, true>(dst),
                (2, _, _) => self.groups::<Sse, 4, 3, false, false>(dst),
                (_, true, _) => self.groups::<Sse, 2, 3, true, false>(dst),
                _ => self.groups::<Sse, 2, 6, false, false>(dst),
            }
        }
        // SAFETY: `groups` stays in bounds.
        #[cfg(not(target_arch = "x86_64"))]
        unsafe {
            match (self.conv.group, two, self.upsampled) {
                (_, true, true) => self.groups::<Scalar, 8, 2, true, true>(dst),
                (2, _, _) => self.groups::<Scalar, 16, 1, false, false>(dst),
                (_, true, _) => self.groups::<Scalar, 8, 1, true, false>(dst),
                _ => self.groups::<Scalar, 8, 1, false, false>(dst),
            }
        }
    }

    /// Every group of output channels of the row (of rows y and y + 1:
    /// TWO), V vectors (of I::WIDTH lanes) per pixel, P pixels at a time
    /// (UP: of the upsampled input, TWO and P even).
    ///
    /// # Safety
    /// The instruction set must be available; `dst` is the output's padded
    /// row (two rows: TWO).
    #[inline(always)]
    unsafe fn groups<I: Isa, const V: usize, const P: usize, const TWO: bool, const UP: bool>(&self, dst: &mut [f32]) {
        let (conv, x) = (self.conv, self.x);
        let w = self.w;
        assert_eq!(UP, self.upsampled, "kernel for the input");
        assert!(
            !UP || (TWO && P.is_multiple_of(2) && self.y.is_multiple_of(2)),
            "upsampled: rows 2j, 2j + 1, even tiles"
        );
        let out_stride = self.out_stride;
        let lanes = conv.group * LANES;
        let out_row = (w + 2 + w % 2) * out_stride;
        assert_eq!(V * I::WIDTH, lanes, "vectors per group");
        assert!(out_stride >= lanes && x.stride >= conv.cin);
        assert_eq!(dst.len(), if TWO { 2 * out_row } else { out_row }, "output rows");
        assert!(
            !TWO || (conv.k == 3 && self.y + 1 < if UP { 2 * x.h } else { x.h }),
            "two rows of a 3x3 convolution"
        );
        let per_group = conv.k * conv.k * conv.cin * lanes;
        let groups = conv.weights.len() / per_group;
        // The tap of output pixel 0 that is top-left (3x3) or centre (1x1);
        // upsampled: pixel 0 of the input row above the output rows'.
        let src0 = if UP {
            x.offset(self.b, (self.y / 2) as isize - 1, 0)
        } else {
            let (dy, dx) = if conv.k == 3 { (-1, -1) } else { (0, 0) };
            x.offset(self.b, self.y as isize + dy, dx)
        };
        if UP {
            // Three rows of pixels -1..=w / 2 from src0.
            assert!(src0 >= x.stride && src0 + 2 * x.row_len() + (x.w + 1) * x.stride <= x.data.len());
        } else {
            // The taps reach `k` rows (one more: TWO) of `w + k - 1` pixels from src0.
            let reach = conv.k - 1 + usize::from(TWO);
            assert!(src0 + reach * x.row_len() + (w + conv.k - 2) * x.stride + x.stride <= x.data.len());
        }
        let taps = Taps {
            k: conv.k,
            cin: conv.cin,
            pixel_stride: x.stride,
            row_len: x.row_len(),
        };
        for g in 0..groups {
            let c0 = g * lanes;
            // SAFETY: the asserts above bound every read; writes stay in
            // pixels 1..=w of the row, channels c0..c0 + lanes.
            unsafe {
                let epilogue = |y: usize| Epilogue {
                    op: Op::of(conv.store, self.residual.is_some()),
                    scale: conv.scale.as_ptr().add(c0),
                    shift: conv.shift.as_ptr().add(c0),
                    residual: self.residual.map_or(std::ptr::null(), |r| {
                        r.data.as_ptr().add(r.offset(self.b, y as isize, 0) + c0)
                    }),
                };
                let (src, weights) = (x.data.as_ptr().add(src0), conv.weights.as_ptr().add(g * per_group));
                let out = dst.as_mut_ptr().add(out_stride + c0);
                if TWO {
                    run_tiles_two_rows::<I, V, P, UP>(
                        taps,
                        src,
                        w,
                        weights,
                        [out, out.add(out_row)],
                        out_stride,
                        [epilogue(self.y), epilogue(self.y + 1)],
                    );
                } else {
                    run_tiles::<I, V, P>(taps, src, w, weights, out, out_stride, epilogue(self.y));
                }
            }
        }
    }
}
