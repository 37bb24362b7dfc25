//! The vector instruction sets the kernels are written against ([`Isa`]:
//! AVX, SSE, or one lane at a time) and the micro-kernel they share
//! ([`sums`], [`store`], [`run_tiles`]): P neighbouring pixels x V output
//! vectors of sums kept in registers while the weights stream past.
//!
//! Every lane does the same fused multiply-add (the product and the sum
//! rounded once, IEEE `fusedMultiplyAdd`), in the same order in every
//! implementation, so the AVX2 + FMA build and the portable build give
//! the same bits: the AVX2 build by the FMA instruction, the portable
//! SSE2 build by [`fused_mul_add_sse2`] (exact, about 20 instructions per
//! four lanes), other architectures by `f32::mul_add`.

/// What the kernels do to each sum before storing it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Store {
    /// `max(0, sum * scale + shift)`: batch norm on running statistics, then ReLU.
    AffineRelu,
    /// `sum + shift`: a bias.
    Bias,
}

/// What the micro-kernel's store does: a convolution's [`Store`], or the
/// two inside ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Op {
    AffineRelu,
    Bias,
    /// The sum itself (Winograd's products, transformed later).
    Raw,
    /// As `AffineRelu`, then a residual of the output's layout added (a
    /// skip connection, a branch sum).
    AffineReluAdd,
}

impl Op {
    /// The op of a convolution's store, with or without a residual.
    pub fn of(store: Store, residual: bool) -> Op {
        match (store, residual) {
            (Store::AffineRelu, false) => Op::AffineRelu,
            (Store::AffineRelu, true) => Op::AffineReluAdd,
            (Store::Bias, _) => Op::Bias,
        }
    }
}

/// The vector operations the kernel needs, on `WIDTH` lanes: one
/// implementation per instruction set, each lane the same IEEE single
/// multiply and add, so all give the same bits.
pub(super) trait Isa {
    /// A vector.
    type V: Copy;
    /// Lanes per vector.
    const WIDTH: usize;
    /// Zero in every lane.
    unsafe fn zero() -> Self::V;
    /// `*p` in every lane.
    unsafe fn splat(p: *const f32) -> Self::V;
    /// WIDTH floats from `p`.
    unsafe fn load(p: *const f32) -> Self::V;
    /// WIDTH floats to `p`.
    unsafe fn store(p: *mut f32, v: Self::V);
    /// `acc + a * b`, rounded once (fused).
    unsafe fn mul_add(acc: Self::V, a: Self::V, b: Self::V) -> Self::V;
    /// `max(v * scale + shift, 0)` (0 where v * scale + shift is NaN).
    unsafe fn affine_relu(v: Self::V, scale: Self::V, shift: Self::V) -> Self::V;
    /// `a + b`.
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V;
    /// `a - b`.
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V;
    /// `a * b`.
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V;
    /// `g` where `y > 0`, else 0 (a ReLU's backward pass from its output).
    unsafe fn where_positive(y: Self::V, g: Self::V) -> Self::V;
}

/// 256-bit AVX vectors (in the AVX2 + FMA build only: its functions
/// must enable both).
#[cfg(target_arch = "x86_64")]
pub(super) struct Avx;

#[cfg(target_arch = "x86_64")]
impl Isa for Avx {
    type V = std::arch::x86_64::__m256;
    const WIDTH: usize = 8;
    #[inline(always)]
    unsafe fn zero() -> Self::V {
        unsafe { std::arch::x86_64::_mm256_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn splat(p: *const f32) -> Self::V {
        unsafe { std::arch::x86_64::_mm256_broadcast_ss(&*p) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self::V {
        unsafe { std::arch::x86_64::_mm256_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self::V) {
        unsafe { std::arch::x86_64::_mm256_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn mul_add(acc: Self::V, a: Self::V, b: Self::V) -> Self::V {
        unsafe { std::arch::x86_64::_mm256_fmadd_ps(a, b, acc) }
    }
    #[inline(always)]
    unsafe fn affine_relu(v: Self::V, scale: Self::V, shift: Self::V) -> Self::V {
        use std::arch::x86_64::*;
        // max_ps returns its second operand (zero) where the first is NaN.
        unsafe { _mm256_max_ps(_mm256_add_ps(_mm256_mul_ps(v, scale), shift), _mm256_setzero_ps()) }
    }
    #[inline(always)]
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V {
        unsafe { std::arch::x86_64::_mm256_add_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V {
        unsafe { std::arch::x86_64::_mm256_sub_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V {
        unsafe { std::arch::x86_64::_mm256_mul_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn where_positive(y: Self::V, g: Self::V) -> Self::V {
        use std::arch::x86_64::*;
        unsafe { _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(y, _mm256_setzero_ps()), g) }
    }
}

/// 128-bit SSE vectors (the x86-64 baseline: the portable build).
#[cfg(target_arch = "x86_64")]
pub(super) struct Sse;

#[cfg(target_arch = "x86_64")]
impl Isa for Sse {
    type V = std::arch::x86_64::__m128;
    const WIDTH: usize = 4;
    #[inline(always)]
    unsafe fn zero() -> Self::V {
        unsafe { std::arch::x86_64::_mm_setzero_ps() }
    }
    #[inline(always)]
    unsafe fn splat(p: *const f32) -> Self::V {
        unsafe { std::arch::x86_64::_mm_set1_ps(*p) }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self::V {
        unsafe { std::arch::x86_64::_mm_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self::V) {
        unsafe { std::arch::x86_64::_mm_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn mul_add(acc: Self::V, a: Self::V, b: Self::V) -> Self::V {
        unsafe { fused_mul_add_sse2(a, b, acc) }
    }
    #[inline(always)]
    unsafe fn affine_relu(v: Self::V, scale: Self::V, shift: Self::V) -> Self::V {
        use std::arch::x86_64::*;
        unsafe { _mm_max_ps(_mm_add_ps(_mm_mul_ps(v, scale), shift), _mm_setzero_ps()) }
    }
    #[inline(always)]
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V {
        unsafe { std::arch::x86_64::_mm_add_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V {
        unsafe { std::arch::x86_64::_mm_sub_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V {
        unsafe { std::arch::x86_64::_mm_mul_ps(a, b) }
    }
    #[inline(always)]
    unsafe fn where_positive(y: Self::V, g: Self::V) -> Self::V {
        use std::arch::x86_64::*;
        unsafe { _mm_and_ps(_mm_cmpgt_ps(y, _mm_setzero_ps()), g) }
    }
}

/// `a * b + c` in each of four lanes, rounded once (what the FMA
/// instruction computes), by SSE2 alone, for the portable build.
///
/// The product of two f32 is exact in f64 (48 of 53 bits). Their sum with
/// `c` is rounded to odd in f64: rounded to nearest, then, where that was
/// inexact and the last bit is even, moved one unit toward the exact sum
/// (Knuth's TwoSum gives the rounding error, so the side). Rounding that
/// to f32 (to nearest) is the exact sum rounded once, because f64 holds
/// more than two bits beyond f32's (Boldo & Melquiond, "Emulation of FMA
/// and correctly rounded sums: proved algorithms using rounding to odd",
/// IEEE TC 2008). Rounding the f64 sum to f32 without the odd step would
/// round twice, which differs where the f64 sum lands on an f32 tie.
/// Finite results have the FMA instruction's bits; a NaN's payload may
/// differ (the kernels' stores turn NaN into 0 after batch norm).
///
/// # Safety
/// None beyond SSE2, which every x86-64 CPU has.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(super) unsafe fn fused_mul_add_sse2(
    a: std::arch::x86_64::__m128,
    b: std::arch::x86_64::__m128,
    c: std::arch::x86_64::__m128,
) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::*;
    // Two lanes in f64.
    #[inline(always)]
    unsafe fn pair(a: __m128d, b: __m128d, c: __m128d) -> __m128 {
        unsafe {
            let p = _mm_mul_pd(a, b);
            let s = _mm_add_pd(p, c);
            // TwoSum: s + e = p + c exactly.
            let bv = _mm_sub_pd(s, p);
            let av = _mm_sub_pd(s, bv);
            let e = _mm_add_pd(_mm_sub_pd(p, av), _mm_sub_pd(c, bv));
            let inexact = _mm_castpd_si128(_mm_cmpneq_pd(e, _mm_setzero_pd()));
            let magnitude = _mm_and_pd(s, _mm_castsi128_pd(_mm_set1_epi64x(i64::MAX)));
            let finite = _mm_castpd_si128(_mm_cmplt_pd(magnitude, _mm_set1_pd(f64::INFINITY)));
            let bits = _mm_castpd_si128(s);
            let one = _mm_set1_epi64x(1);
            // All ones where the last bit is 0.
            let even = _mm_sub_epi64(_mm_setzero_si128(), _mm_andnot_si128(bits, one));
            // One unit of magnitude up where e has s's sign (the exact sum
            // lies further from zero), else down.
            let differ = _mm_srli_epi64::<63>(_mm_castpd_si128(_mm_xor_pd(e, s)));
            let step = _mm_sub_epi64(one, _mm_slli_epi64::<1>(differ));
            let odd = _mm_and_si128(_mm_and_si128(step, even), _mm_and_si128(inexact, finite));
            _mm_cvtpd_ps(_mm_castsi128_pd(_mm_add_epi64(bits, odd)))
        }
    }
    unsafe {
        let high = |v: __m128| _mm_cvtps_pd(_mm_movehl_ps(v, v));
        let lo = pair(_mm_cvtps_pd(a), _mm_cvtps_pd(b), _mm_cvtps_pd(c));
        let hi = pair(high(a), high(b), high(c));
        _mm_movelh_ps(lo, hi)
    }
}

/// One lane at a time (other architectures).
#[cfg(not(target_arch = "x86_64"))]
pub(super) struct Scalar;

#[cfg(not(target_arch = "x86_64"))]
impl Isa for Scalar {
    type V = f32;
    const WIDTH: usize = 1;
    #[inline(always)]
    unsafe fn zero() -> f32 {
        0.0
    }
    #[inline(always)]
    unsafe fn splat(p: *const f32) -> f32 {
        unsafe { *p }
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> f32 {
        unsafe { *p }
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: f32) {
        unsafe { *p = v }
    }
    #[inline(always)]
    unsafe fn mul_add(acc: f32, a: f32, b: f32) -> f32 {
        a.mul_add(b, acc)
    }
    #[inline(always)]
    unsafe fn affine_relu(v: f32, scale: f32, shift: f32) -> f32 {
        let y = v * scale + shift;
        if y > 0.0 { y } else { 0.0 }
    }
    #[inline(always)]
    unsafe fn add(a: f32, b: f32) -> f32 {
        a + b
    }
    #[inline(always)]
    unsafe fn sub(a: f32, b: f32) -> f32 {
        a - b
    }
    #[inline(always)]
    unsafe fn mul(a: f32, b: f32) -> f32 {
        a * b
    }
    #[inline(always)]
    unsafe fn where_positive(y: f32, g: f32) -> f32 {
        if y > 0.0 { g } else { 0.0 }
    }
}

/// Where the micro-kernel reads: `k x k` taps of `cin` channels at each
/// pixel, pixels `pixel_stride` floats apart, tap rows `row_len` apart.
#[derive(Clone, Copy)]
pub(super) struct Taps {
    pub k: usize,
    pub cin: usize,
    pub pixel_stride: usize,
    pub row_len: usize,
}

/// Per-channel scale and shift of a store (pointers at its first
/// channel), and for `Op::AffineReluAdd` the residual's element that
/// matches the output pointer the store is given (it moves with it).
#[derive(Clone, Copy)]
pub(super) struct Epilogue {
    pub op: Op,
    pub scale: *const f32,
    pub shift: *const f32,
    pub residual: *const f32,
}

impl Epilogue {
    /// The epilogue for an output pointer `k` floats further on.
    #[inline(always)]
    pub fn advanced(self, k: usize) -> Epilogue {
        Epilogue {
            residual: self.residual.wrapping_add(k),
            ..self
        }
    }
}

/// Calls `$f::<I, V, R>(args)` for the R = `$rest` pixels left after the
/// full tiles (0 to 7; the const parameter needs a literal per case).
macro_rules! by_rest {
    ($rest:expr, $f:ident($($arg:expr),*)) => {
        match $rest {
            0 => {}
            1 => $f::<I, V, 1>($($arg),*),
            2 => $f::<I, V, 2>($($arg),*),
            3 => $f::<I, V, 3>($($arg),*),
            4 => $f::<I, V, 4>($($arg),*),
            5 => $f::<I, V, 5>($($arg),*),
            6 => $f::<I, V, 6>($($arg),*),
            _ => $f::<I, V, 7>($($arg),*),
        }
    };
    // With one more const parameter after the pixel count.
    ($rest:expr, $f:ident::<$extra:ident>($($arg:expr),*)) => {
        match $rest {
            0 => {}
            1 => $f::<I, V, 1, $extra>($($arg),*),
            2 => $f::<I, V, 2, $extra>($($arg),*),
            3 => $f::<I, V, 3, $extra>($($arg),*),
            4 => $f::<I, V, 4, $extra>($($arg),*),
            5 => $f::<I, V, 5, $extra>($($arg),*),
            6 => $f::<I, V, 6, $extra>($($arg),*),
            _ => $f::<I, V, 7, $extra>($($arg),*),
        }
    };
}

/// The sums over (ky, kx, ci) of P pixels x V vectors; `src` is the first
/// pixel's first tap, `weights` `[ky][kx][ci][V * WIDTH]`.
///
/// # Safety
/// The instruction set must be available and every read in bounds.
#[inline(always)]
pub(super) unsafe fn sums<I: Isa, const V: usize, const P: usize>(
    taps: Taps,
    src: *const f32,
    weights: *const f32,
) -> [[I::V; V]; P] {
    unsafe {
        let mut acc = [[I::zero(); V]; P];
        let mut wp = weights;
        for ky in 0..taps.k {
            for kx in 0..taps.k {
                let base = src.add(ky * taps.row_len + kx * taps.pixel_stride);
                for ci in 0..taps.cin {
                    let mut wv = [I::zero(); V];
                    for (v, w) in wv.iter_mut().enumerate() {
                        *w = I::load(wp.add(v * I::WIDTH));
                    }
                    wp = wp.add(V * I::WIDTH);
                    for (p, acc_p) in acc.iter_mut().enumerate() {
                        let s = I::splat(base.add(p * taps.pixel_stride + ci));
                        for (a, &w) in acc_p.iter_mut().zip(&wv) {
                            *a = I::mul_add(*a, s, w);
                        }
                    }
                }
            }
        }
        acc
    }
}

/// The sums of two neighbouring output rows at once (3x3 taps): each
/// input value loaded feeds both rows' sums (input row r is tap row r of
/// the upper output row and r - 1 of the lower), so a load serves two
/// multiply-adds where the one-row kernel spends one per multiply-add.
/// Each sum still runs over (ky, kx, ci) in order: the same bits as
/// [`sums`] of each row.
///
/// UP: the input is the nearest 2x upsampling of the activations at
/// `src`, read in place. The output rows are 2j and 2j + 1 and `src` is
/// pixel (x0 / 2, j - 1) of the activations (x0, the first output pixel,
/// even): upsampled rows 2j - 1 ..= 2j + 2 are rows j - 1, j, j, j + 1 of
/// them, and upsampled column x0 + p + kx - 1 is column x0 / 2 +
/// ⌊(p + kx - 1) / 2⌋. The values are the upsampled copy's, so the bits
/// are those of the convolution of that copy.
///
/// # Safety
/// As [`sums`], with four input rows from `src` (the upper row's first
/// tap; UP: three rows, one column either side).
#[inline(always)]
pub(super) unsafe fn sums_two_rows<I: Isa, const V: usize, const P: usize, const UP: bool>(
    taps: Taps,
    src: *const f32,
    weights: *const f32,
) -> [[[I::V; V]; P]; 2] {
    debug_assert_eq!(taps.k, 3);
    debug_assert!(!UP || P.is_multiple_of(2), "upsampled tiles start at even pixels");
    unsafe {
        let mut acc = [[[I::zero(); V]; P]; 2];
        // Input row r: tap row r of the upper row (r < 3), r - 1 of the lower (r > 0).
        input_row::<I, V, P, true, false, UP>(&mut acc, taps, src, weights, 0);
        input_row::<I, V, P, true, true, UP>(&mut acc, taps, src, weights, 1);
        input_row::<I, V, P, true, true, UP>(&mut acc, taps, src, weights, 2);
        input_row::<I, V, P, false, true, UP>(&mut acc, taps, src, weights, 3);
        acc
    }
}

/// Input row `r`'s terms of [`sums_two_rows`], into the upper row's sums
/// (UPPER: tap row r) and the lower row's (LOWER: tap row r - 1).
///
/// # Safety
/// As [`sums_two_rows`].
#[inline(always)]
#[allow(clippy::needless_range_loop)] // acc[0][p] and acc[1][p] side by side
unsafe fn input_row<I: Isa, const V: usize, const P: usize, const UPPER: bool, const LOWER: bool, const UP: bool>(
    acc: &mut [[[I::V; V]; P]; 2],
    taps: Taps,
    src: *const f32,
    weights: *const f32,
    r: usize,
) {
    unsafe {
        let tap_len = taps.cin * V * I::WIDTH;
        let row = if UP { [0, 1, 1, 2][r] } else { r };
        for kx in 0..3 {
            let base = src.wrapping_add(row * taps.row_len);
            let w_upper = weights.wrapping_add((r * 3 + kx) * tap_len);
            let w_lower = weights.wrapping_add(((r + 2) % 3 * 3 + kx) * tap_len);
            for ci in 0..taps.cin {
                let (mut wu, mut wl) = ([I::zero(); V], [I::zero(); V]);
                for v in 0..V {
                    let o = ci * V * I::WIDTH + v * I::WIDTH;
                    if UPPER {
                        wu[v] = I::load(w_upper.add(o));
                    }
                    if LOWER {
                        wl[v] = I::load(w_lower.add(o));
                    }
                }
                for p in 0..P {
                    // The pixel's column, from `src`'s.
                    let col = if UP {
                        (p + kx + 1) as isize / 2 - 1
                    } else {
                        (p + kx) as isize
                    };
                    let s = I::splat(base.offset(col * taps.pixel_stride as isize).add(ci));
                    if UPPER {
                        for v in 0..V {
                            acc[0][p][v] = I::mul_add(acc[0][p][v], s, wu[v]);
                        }
                    }
                    if LOWER {
                        for v in 0..V {
                            acc[1][p][v] = I::mul_add(acc[1][p][v], s, wl[v]);
                        }
                    }
                }
            }
        }
    }
}

/// As [`run_tiles`] for two neighbouring output rows (`out[0]`, `out[1]`,
/// with their epilogues) from [`sums_two_rows`] (UP: of the upsampled
/// input, `n` and P even).
///
/// # Safety
/// As [`sums_two_rows`] and [`store`] for every pixel of both rows.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn run_tiles_two_rows<I: Isa, const V: usize, const P: usize, const UP: bool>(
    taps: Taps,
    src: *const f32,
    n: usize,
    weights: *const f32,
    out: [*mut f32; 2],
    out_stride: usize,
    e: [Epilogue; 2],
) {
    debug_assert!(P <= 8);
    debug_assert!(!UP || (P.is_multiple_of(2) && n.is_multiple_of(2)));
    unsafe {
        let mut px = 0;
        while px + P <= n {
            two_row_tile::<I, V, P, UP>(taps, src, px, weights, out, out_stride, e);
            px += P;
        }
        by_rest!(n - px, two_row_tile::<UP>(taps, src, px, weights, out, out_stride, e));
    }
}

/// Pixels px..px + P of both rows: sums and stores.
///
/// # Safety
/// As [`run_tiles_two_rows`].
#[inline(always)]
unsafe fn two_row_tile<I: Isa, const V: usize, const P: usize, const UP: bool>(
    taps: Taps,
    src: *const f32,
    px: usize,
    weights: *const f32,
    out: [*mut f32; 2],
    out_stride: usize,
    e: [Epilogue; 2],
) {
    unsafe {
        // An upsampled tile's first pixel px reads column px / 2 of the input.
        let first = if UP { px / 2 } else { px };
        let acc = sums_two_rows::<I, V, P, UP>(taps, src.add(first * taps.pixel_stride), weights);
        for row in 0..2 {
            let k = px * out_stride;
            store::<I, V, P>(&acc[row], out[row].add(k), out_stride, e[row].advanced(k));
        }
    }
}

/// One vector through the epilogue (`c`: its first channel's offset from
/// the epilogue's scale and shift; `o`: its offset from the output
/// pointer the epilogue matches).
///
/// # Safety
/// As [`sums`]; the epilogue's pointers reach channel `c + WIDTH` and
/// the residual offset `o + WIDTH`.
#[inline(always)]
pub(super) unsafe fn finish<I: Isa>(a: I::V, e: Epilogue, c: usize, o: usize) -> I::V {
    unsafe {
        match e.op {
            Op::AffineRelu => I::affine_relu(a, I::load(e.scale.add(c)), I::load(e.shift.add(c))),
            Op::Bias => I::add(a, I::load(e.shift.add(c))),
            Op::Raw => a,
            Op::AffineReluAdd => I::add(
                I::affine_relu(a, I::load(e.scale.add(c)), I::load(e.shift.add(c))),
                I::load(e.residual.add(o)),
            ),
        }
    }
}

/// Stores P pixels x V vectors through the epilogue (pixel p at `out + p * out_stride`).
///
/// # Safety
/// As [`finish`]; every write in bounds.
#[inline(always)]
pub(super) unsafe fn store<I: Isa, const V: usize, const P: usize>(
    acc: &[[I::V; V]; P],
    out: *mut f32,
    out_stride: usize,
    e: Epilogue,
) {
    unsafe {
        for (p, acc_p) in acc.iter().enumerate() {
            for (v, &a) in acc_p.iter().enumerate() {
                let o = p * out_stride + v * I::WIDTH;
                I::store(out.add(o), finish::<I>(a, e, v * I::WIDTH, o));
            }
        }
    }
}

/// `n` pixels, P at a time, then the rest (fewer than P, at most 7) in
/// one tile of their own: sums and store.
///
/// # Safety
/// As [`sums`] and [`store`] for every pixel.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn run_tiles<I: Isa, const V: usize, const P: usize>(
    taps: Taps,
    src: *const f32,
    n: usize,
    weights: *const f32,
    out: *mut f32,
    out_stride: usize,
    e: Epilogue,
) {
    debug_assert!(P <= 8);
    unsafe {
        let mut px = 0;
        while px + P <= n {
            one_tile::<I, V, P>(taps, src, px, weights, out, out_stride, e);
            px += P;
        }
        // A single pixel's sums are one chain of dependent adds: the rest
        // goes as one tile, so that its chains overlap.
        by_rest!(n - px, one_tile(taps, src, px, weights, out, out_stride, e));
    }
}

/// Pixels px..px + P: sums and store.
///
/// # Safety
/// As [`run_tiles`].
#[inline(always)]
unsafe fn one_tile<I: Isa, const V: usize, const P: usize>(
    taps: Taps,
    src: *const f32,
    px: usize,
    weights: *const f32,
    out: *mut f32,
    out_stride: usize,
    e: Epilogue,
) {
    unsafe {
        let acc = sums::<I, V, P>(taps, src.add(px * taps.pixel_stride), weights);
        store::<I, V, P>(&acc, out.add(px * out_stride), out_stride, e.advanced(px * out_stride));
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::fused_mul_add_sse2;
    use crate::random::Rng;
    use std::arch::x86_64::*;

    /// Lane-wise `fused_mul_add_sse2` of four triples.
    fn emulated(t: [(f32, f32, f32); 4]) -> [f32; 4] {
        let lanes = |k: fn(&(f32, f32, f32)) -> f32| {
            let v = t.map(|x| k(&x));
            // SAFETY: SSE2 is part of x86-64.
            unsafe { _mm_loadu_ps(v.as_ptr()) }
        };
        let mut out = [0.0f32; 4];
        // SAFETY: as above; `out` holds four floats.
        unsafe {
            let r = fused_mul_add_sse2(lanes(|x| x.0), lanes(|x| x.1), lanes(|x| x.2));
            _mm_storeu_ps(out.as_mut_ptr(), r);
        }
        out
    }

    /// Checks triples against `f32::mul_add` (IEEE fusedMultiplyAdd,
    /// correctly rounded), bit for bit.
    fn check(triples: &[(f32, f32, f32)]) {
        for chunk in triples.chunks(4) {
            let mut t = [(0.0f32, 0.0f32, 0.0f32); 4];
            t[..chunk.len()].copy_from_slice(chunk);
            let got = emulated(t);
            for (&(a, b, c), g) in t.iter().zip(got) {
                let want = a.mul_add(b, c);
                assert_eq!(
                    g.to_bits(),
                    want.to_bits(),
                    "fma({a:e}, {b:e}, {c:e}): {g:e} vs {want:e}"
                );
            }
        }
    }

    #[test]
    fn sse2_emulation_is_the_fused_multiply_add_bit_for_bit() {
        // Ties: (1 + 2^-12)^2 = 1 + 2^-11 + 2^-24 is halfway between two
        // f32; a tiny addend decides the side. Rounding the f64 sum
        // straight to f32 gets these wrong (checked below).
        let a = 1.0 + 2f32.powi(-12);
        let ties = [
            (a, a, 2f32.powi(-70)),
            (a, a, -(2f32.powi(-70))),
            (-a, a, 2f32.powi(-70)),
            (a, -a, -(2f32.powi(-70))),
            (a, a, 2f32.powi(-60)),
            (a, a, 0.0),
        ];
        check(&ties);
        let twice = |(a, b, c): (f32, f32, f32)| ((f64::from(a) * f64::from(b)) + f64::from(c)) as f32;
        assert!(
            ties.iter()
                .any(|&t| twice(t).to_bits() != t.0.mul_add(t.1, t.2).to_bits()),
            "the ties must tell rounding once from rounding twice"
        );
        // Cancellation, signed zeros, subnormals, overflow, infinities.
        let m = f32::MAX;
        let tiny = f32::from_bits(1);
        let mut special = vec![
            (1.5, 2.0, -3.0),
            (-1.5, 2.0, 3.0),
            (0.0, 1.0, -0.0),
            (-0.0, 1.0, -0.0),
            (0.0, -1.0, 0.0),
            (tiny, 0.5, 0.0),
            (tiny, 0.5, tiny),
            (f32::MIN_POSITIVE, 0.5, -tiny),
            (1e-30, 1e-15, 0.0),
            (m, 2.0, -m),
            (m, 1.0, m),
            (f32::INFINITY, 1.0, 1.0),
            (f32::INFINITY, -1.0, 2.0),
            (3.0, 1.0 / 3.0, -1.0),
        ];
        let mut rng = Rng::new(77);
        for _ in 0..200_000 {
            let a = (rng.normal() * 10f64.powi(rng.below(7) as i32 - 3)) as f32;
            let b = (rng.normal() * 10f64.powi(rng.below(7) as i32 - 3)) as f32;
            // An addend near -a * b (cancellation) half of the time.
            let c = if rng.below(2) == 0 {
                -(a * b) * (1.0 + (rng.normal() * 1e-6) as f32)
            } else {
                (rng.normal() * 10f64.powi(rng.below(9) as i32 - 4)) as f32
            };
            special.push((a, b, c));
        }
        check(&special);
    }
}
