//! 3x3 convolution by Winograd's minimal filtering F(2x2, 3x3) (Lavin &
//! Gray 2016): each 2x2 block of outputs takes 16 multiplies per input
//! and output channel pair instead of 36.
//!
//! Per task, one row of 2x2 output tiles of one image, in blocks of P
//! tiles (the products' tile) so that a block's V and M stay in the
//! first-level cache from step to step:
//! 1. each tile's 4x4 input patch d becomes V = Bᵀ d B, per channel
//!    (adds and subtracts only; Bᵀ d once per input column, which
//!    neighbouring tiles share), stored `[ξ][tile][ci]` for the 16 ξ;
//! 2. for each ξ, M[ξ] = V[ξ] · U[ξ], a (tiles x cin) by (cin x cout)
//!    product by the direct kernels' micro-kernel (U = G g Gᵀ, the
//!    transformed weights, packed once as `[group][ξ][ci][Q * LANES]`);
//! 3. Y = Aᵀ M A per tile and channel, through batch norm and ReLU, to
//!    the 2x2 output pixels.
//!
//! The arithmetic differs from the direct sum by rounding only (about
//! 1e-7 relative on this network's activations; tests bound it against
//! an f64 reference), and is the same in every build.

use rayon::prelude::*;

use super::direct::{check_residual, group_for, padded_scale_shift};
#[cfg(not(target_arch = "x86_64"))]
use super::simd::Scalar;
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx, Sse};
use super::simd::{Epilogue, Isa, Op, Store, Taps, finish, run_tiles};
use super::{Activations, LANES, has_avx2_fma, pool_rows, pooled_rows_of, pooled_shape};

/// A 3x3 convolution's weights transformed and packed for F(2x2, 3x3),
/// with its per-channel scale and shift.
#[derive(Clone, Debug)]
pub struct WinogradConv {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Output vectors per group (Q).
    group: usize,
    /// `[group][ξ][ci][Q * LANES]`, ξ = 4 * row + column of U = G g Gᵀ.
    weights: Vec<f32>,
    scale: Vec<f32>,
    shift: Vec<f32>,
    store: Store,
}

/// G of F(2x2, 3x3).
const G: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

impl WinogradConv {
    /// Transforms and packs `weight[co][ci * 9 + ky * 3 + kx]` (the layout
    /// of [`ConvWeights`](crate::segnet::ops::ConvWeights)); the store as
    /// [`PackedConv::new`](super::PackedConv::new)'s.
    pub fn new(cin: usize, cout: usize, weight: &[f32], scale: &[f32], shift: &[f32], store: Store) -> WinogradConv {
        assert_eq!(weight.len(), cout * cin * 9, "conv weight size");
        assert_eq!(shift.len(), cout, "shift size");
        let q = group_for(cout);
        let lanes = q * LANES;
        let groups = cout.div_ceil(LANES) * LANES / lanes;
        let mut weights = vec![0.0f32; groups * 16 * cin * lanes];
        for co in 0..cout {
            let (g, within) = (co / lanes, co % lanes);
            for ci in 0..cin {
                let k = &weight[(co * cin + ci) * 9..(co * cin + ci + 1) * 9];
                // U = G g Gᵀ in f64, rounded once.
                for i in 0..4 {
                    for j in 0..4 {
                        let mut u = 0.0f64;
                        for a in 0..3 {
                            for b in 0..3 {
                                u += G[i][a] * f64::from(k[a * 3 + b]) * G[j][b];
                            }
                        }
                        weights[((g * 16 + i * 4 + j) * cin + ci) * lanes + within] = u as f32;
                    }
                }
            }
        }
        let (scale, shift) = padded_scale_shift(cout, scale, shift, store);
        WinogradConv {
            cin,
            cout,
            group: q,
            weights,
            scale,
            shift,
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
    /// [`upsample`](super::upsample)`(x)`, without writing the upsampled
    /// copy (each 4x4 patch of it is a 3x3 patch of `x` with its middle row
    /// and column repeated).
    pub fn apply_upsampled_add(&self, x: &Activations, residual: &Activations) -> Activations {
        self.apply_from(x, true, Some(residual), None, has_avx2_fma())
    }

    /// [`apply`](Self::apply) or [`apply_add`](Self::apply_add) by the AVX2
    /// build (`avx2`: AVX2 and FMA, which the CPU must have) or the portable one.
    pub(super) fn apply_isa(&self, x: &Activations, residual: Option<&Activations>, avx2: bool) -> Activations {
        self.apply_from(x, false, residual, None, avx2)
    }

    /// The convolution (plus `residual`, as [`apply_add`](Self::apply_add))
    /// and its [`maxpool`](super::maxpool), each task pooling the two
    /// rows it has just written, by the AVX2 build (`avx2`) or the
    /// portable one.
    pub(super) fn apply_pooled_isa(
        &self,
        x: &Activations,
        residual: Option<&Activations>,
        avx2: bool,
    ) -> (Activations, Activations) {
        let mut pooled = pooled_shape(x.n, self.cout, x.h, x.w);
        let out = self.apply_from(x, false, residual, Some(&mut pooled), avx2);
        (out, pooled)
    }

    /// The convolution of `x`, or of its upsampling (`upsampled`);
    /// `pooled`: the output's max pooling (even sizes), filled by the task
    /// that writes each pair of rows.
    pub(super) fn apply_from(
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
        // Two output rows per task (one where the height is odd): (image,
        // first row, the rows).
        let pairs = out.row_chunks_mut(2);
        let tiles = w.div_ceil(2);
        // V and M of one block of tiles (see `TileRow::steps`).
        let block = tiles.min(MAX_BLOCK);
        let (v_len, m_len) = (16 * block * x.stride, 16 * block * self.cout.div_ceil(LANES) * LANES);
        // Each task's pooled row, where pooling is fused.
        let pooled_rows = pooled_rows_of(pooled, (x.n, self.cout, h, w), pairs.len());
        pairs
            .into_par_iter()
            .zip(pooled_rows)
            .for_each(|((b, y, rows), pooled_row)| {
                SCRATCH.with_borrow_mut(|(v, m)| {
                    // Grown once per thread; every float of V and M is written
                    // before it is read, so old values never reach an output.
                    if v.len() < v_len {
                        v.resize(v_len, 0.0);
                    }
                    if m.len() < m_len {
                        m.resize(m_len, 0.0);
                    }
                    let (v, m) = (&mut v[..v_len], &mut m[..m_len]);
                    let job = TileRow {
                        conv: self,
                        x,
                        upsampled,
                        w,
                        b,
                        ty: y / 2,
                        residual,
                    };
                    job.run_isa(rows, v, m, avx2);
                });
                if let Some(row) = pooled_row {
                    pool_rows(rows, row, w, out_stride);
                }
            });
        out
    }
}

/// The most tiles a block of the three steps holds: the largest P of
/// any build's products.
const MAX_BLOCK: usize = 8;

thread_local! {
    /// Each thread's V and M (a task's transformed inputs and products),
    /// kept between tasks and calls: fresh ones were zeroed for every
    /// task split, 4 % of a view's time.
    static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// One row of 2x2 output tiles of one image.
struct TileRow<'a> {
    conv: &'a WinogradConv,
    x: &'a Activations,
    /// Whether the input is the nearest 2x upsampling of `x`.
    upsampled: bool,
    /// The output's width.
    w: usize,
    b: usize,
    ty: usize,
    /// What the store adds after batch norm and ReLU (the output's layout).
    residual: Option<&'a Activations>,
}

impl TileRow<'_> {
    /// Fills the rows (as [`run`](Self::run)) by the AVX2 build (`avx2`:
    /// AVX2 and FMA, which the CPU must have) or the portable one.
    fn run_isa(&self, rows: &mut [f32], v: &mut [f32], m: &mut [f32], avx2: bool) {
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: the CPU has AVX2 and FMA (checked by the caller at run time).
            unsafe { self.run_avx2(rows, v, m) };
            return;
        }
        let _ = avx2;
        self.run(rows, v, m);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run_avx2(&self, rows: &mut [f32], v: &mut [f32], m: &mut [f32]) {
        // SAFETY: as `run`'s; AVX and FMA are enabled here.
        unsafe {
            match self.conv.group {
                2 => self.steps::<Avx, 2, 6>(rows, v, m),
                _ => self.steps::<Avx, 1, 8>(rows, v, m),
            }
        }
    }

    /// Fills two output rows, or the last one of an odd height (`rows`:
    /// the output's padded rows; `v`, `m`: scratch for V and M).
    fn run(&self, rows: &mut [f32], v: &mut [f32], m: &mut [f32]) {
        // SAFETY: SSE is part of the x86-64 baseline; `steps` stays in bounds.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            match self.conv.group {
                2 => self.steps::<Sse, 4, 3>(rows, v, m),
                _ => self.steps::<Sse, 2, 6>(rows, v, m),
            }
        }
        // SAFETY: `steps` stays in bounds.
        #[cfg(not(target_arch = "x86_64"))]
        unsafe {
            match self.conv.group {
                2 => self.steps::<Scalar, 16, 1>(rows, v, m),
                _ => self.steps::<Scalar, 8, 1>(rows, v, m),
            }
        }
    }

    /// The three steps, V vectors (of I::WIDTH lanes) per group, P tiles at
    /// a time in the products.
    ///
    /// # Safety
    /// The instruction set must be available.
    #[inline(always)]
    unsafe fn steps<I: Isa, const V: usize, const P: usize>(&self, rows: &mut [f32], v: &mut [f32], m: &mut [f32]) {
        let (conv, x, w) = (self.conv, self.x, self.w);
        let tiles = w.div_ceil(2);
        let (cs, row_len) = (x.stride, x.row_len());
        let lanes = conv.group * LANES;
        let cp = conv.cout.div_ceil(LANES) * LANES;
        assert_eq!(V * I::WIDTH, lanes, "vectors per group");
        assert!(P <= MAX_BLOCK, "blocks of P tiles");
        let block = P.min(tiles);
        assert!(v.len() >= 16 * block * cs && m.len() >= 16 * block * cp);
        // The output's padded rows: w + 2 pixels, one more for an odd width.
        let out_row = (w + 2 + w % 2) * cp;
        let out_rows = rows.len() / out_row;
        assert!(
            rows.len().is_multiple_of(out_row) && (1..=2).contains(&out_rows),
            "one or two output rows"
        );
        // Patch element (i, j) of tile t: at src0 + rows[i] * row_len +
        // (cols[j] + step * t) * cs. Plain input: padded rows 2ty..2ty+3,
        // columns 2t..2t+3 (the last tile's reach the extra column of an odd
        // width). Upsampled: rows ty..ty+2 and columns t..t+2 of `x`, the
        // middle ones twice.
        let (src0, rows_at, cols_at, step) = if self.upsampled {
            (
                x.offset(self.b, self.ty as isize - 1, -1),
                [0, 1, 1, 2],
                [0, 1, 1, 2],
                1,
            )
        } else {
            (
                x.offset(self.b, 2 * self.ty as isize - 1, -1),
                [0, 1, 2, 3],
                [0, 1, 2, 3],
                2,
            )
        };
        assert!(
            src0 + rows_at[3] * row_len + (step * (tiles - 1) + cols_at[3] + 1) * cs <= x.data.len(),
            "patch rows"
        );
        let groups = cp / lanes;
        // SAFETY: the asserts above bound every read and write: patches
        // lie in rows 2ty..2ty+3 of the padded input, V and M hold 16
        // planes of a block of tiles, outputs lie in the two rows.
        unsafe {
            let src = x.data.as_ptr().add(src0);
            let taps = Taps {
                k: 1,
                cin: conv.cin,
                pixel_stride: cs,
                row_len: 0,
            };
            let raw = Epilogue {
                op: Op::Raw,
                scale: std::ptr::null(),
                shift: std::ptr::null(),
                residual: std::ptr::null(),
            };
            // The residual's element at the first output row's padded column 0.
            let epilogue = Epilogue {
                op: Op::of(conv.store, self.residual.is_some()),
                scale: conv.scale.as_ptr(),
                shift: conv.shift.as_ptr(),
                residual: self.residual.map_or(std::ptr::null(), |r| {
                    r.data.as_ptr().add(r.offset(self.b, 2 * self.ty as isize, -1))
                }),
            };
            let out = rows.as_mut_ptr();
            let (vp, mp) = (v.as_mut_ptr(), m.as_mut_ptr());
            // The three steps run P tiles at a time (one tile of the
            // products), so that their V and M stay in the first-level
            // cache between steps: a whole row's (16 planes of up to 160
            // tiles) went through the second level, 0.93x the time of a
            // view's pass, 0.81x for 16-128 channels (2026-12-20).
            let mut t0 = 0;
            while t0 < tiles {
                let nb = block.min(tiles - t0);
                // 1. V = Bᵀ d B: Bᵀ d once per input column (neighbouring
                // tiles' patches share two columns, or one upsampled), kept
                // for the last four columns, then · B per tile.
                let mut columns = [[I::zero(); 4]; 4];
                let mut c = 0;
                while c < cs {
                    // The first input column not yet transformed.
                    let mut next = step * t0;
                    for k in 0..nb {
                        let t = t0 + k;
                        let last = step * t + cols_at[3];
                        while next <= last {
                            columns[next % 4] = column_transform::<I>(src.add(next * cs + c), rows_at, row_len);
                            next += 1;
                        }
                        let r = row_transform::<I>(cols_at.map(|cj| columns[(step * t + cj) % 4]));
                        for (xi, &e) in r.iter().flatten().enumerate() {
                            I::store(vp.add((xi * nb + k) * cs + c), e);
                        }
                    }
                    c += I::WIDTH;
                }
                // 2. M[ξ] = V[ξ] · U[ξ].
                for xi in 0..16 {
                    for g in 0..groups {
                        run_tiles::<I, V, P>(
                            taps,
                            vp.add(xi * nb * cs),
                            nb,
                            conv.weights.as_ptr().add((g * 16 + xi) * conv.cin * lanes),
                            mp.add(xi * nb * cp + g * lanes),
                            cp,
                            raw,
                        );
                    }
                }
                // 3. Y = Aᵀ M A, through the epilogue.
                for k in 0..nb {
                    let t = t0 + k;
                    // An odd width's last tile has one column.
                    let cols = (w - 2 * t).min(2);
                    let mut c = 0;
                    while c < cp {
                        let mut mm = [[I::zero(); 4]; 4];
                        for (xi, e) in mm.iter_mut().flatten().enumerate() {
                            *e = I::load(mp.add((xi * nb + k) * cp + c));
                        }
                        let y = output_transform::<I>(&mm);
                        for (i, row) in y.iter().enumerate().take(out_rows) {
                            for (j, &val) in row.iter().enumerate().take(cols) {
                                let o = i * out_row + (2 * t + j + 1) * cp + c;
                                I::store(out.add(o), finish::<I>(val, epilogue, c, o));
                            }
                        }
                        c += I::WIDTH;
                    }
                }
                t0 += nb;
            }
        }
    }
}

/// Bᵀ d of one column of a patch (the column's four patch rows, at
/// `rows_at` rows of `row_len` floats from `p`), with Bᵀ = [[1, 0, -1, 0],
/// [0, 1, 1, 0], [0, -1, 1, 0], [0, 1, 0, -1]].
///
/// # Safety
/// The rows must be in bounds.
#[inline(always)]
unsafe fn column_transform<I: Isa>(p: *const f32, rows_at: [usize; 4], row_len: usize) -> [I::V; 4] {
    unsafe {
        let d = rows_at.map(|ri| I::load(p.add(ri * row_len)));
        [
            I::sub(d[0], d[2]),
            I::add(d[1], d[2]),
            I::sub(d[2], d[1]),
            I::sub(d[1], d[3]),
        ]
    }
}

/// (Bᵀ d) B from the patch's four transformed columns (`t[j][i]`: row i
/// of column j of Bᵀ d): V's 16 values, row-major.
#[inline(always)]
unsafe fn row_transform<I: Isa>(t: [[I::V; 4]; 4]) -> [[I::V; 4]; 4] {
    unsafe {
        let mut r = [[I::zero(); 4]; 4];
        for (i, r) in r.iter_mut().enumerate() {
            r[0] = I::sub(t[0][i], t[2][i]);
            r[1] = I::add(t[1][i], t[2][i]);
            r[2] = I::sub(t[2][i], t[1][i]);
            r[3] = I::sub(t[1][i], t[3][i]);
        }
        r
    }
}

/// Aᵀ M A, with Aᵀ = [[1, 1, 1, 0], [0, 1, -1, -1]].
#[inline(always)]
unsafe fn output_transform<I: Isa>(m: &[[I::V; 4]; 4]) -> [[I::V; 2]; 2] {
    unsafe {
        let mut s = [[I::zero(); 4]; 2];
        for j in 0..4 {
            s[0][j] = I::add(I::add(m[0][j], m[1][j]), m[2][j]);
            s[1][j] = I::sub(I::sub(m[1][j], m[2][j]), m[3][j]);
        }
        let mut y = [[I::zero(); 2]; 2];
        for i in 0..2 {
            y[i][0] = I::add(I::add(s[i][0], s[i][1]), s[i][2]);
            y[i][1] = I::sub(I::sub(s[i][1], s[i][2]), s[i][3]);
        }
        y
    }
}
