//! Four neighbouring pixels at once with SSE2 (baseline x86-64): the same
//! operations as [`Projection::pixel`] in the same order, without fused
//! multiply-adds, so the same bits.

use std::arch::x86_64::*;

use super::{ChunkPoints, Found, Projection};

/// A point per lane.
#[derive(Clone, Copy)]
struct P4 {
    x: __m128,
    y: __m128,
    z: __m128,
}

#[inline(always)]
unsafe fn load(points: &ChunkPoints, i: usize) -> P4 {
    debug_assert!(i + 4 <= points.z.len());
    unsafe {
        P4 {
            x: _mm_loadu_ps(points.x.as_ptr().add(i)),
            y: _mm_loadu_ps(points.y.as_ptr().add(i)),
            z: _mm_loadu_ps(points.z.as_ptr().add(i)),
        }
    }
}

#[inline(always)]
unsafe fn select(mask: __m128, a: __m128, b: __m128) -> __m128 {
    unsafe { _mm_or_ps(_mm_and_ps(mask, a), _mm_andnot_ps(mask, b)) }
}

#[inline(always)]
unsafe fn select_i(mask: __m128i, a: __m128i, b: __m128i) -> __m128i {
    unsafe { _mm_or_si128(_mm_and_si128(mask, a), _mm_andnot_si128(mask, b)) }
}

#[inline(always)]
unsafe fn splat(v: f32) -> __m128 {
    unsafe { _mm_set1_ps(v) }
}

/// (m x + n y) + o z: one row of a matrix-vector product as glam's
/// Mat3A computes it.
#[inline(always)]
unsafe fn row(m: f32, n: f32, o: f32, p: &P4) -> __m128 {
    unsafe {
        _mm_add_ps(
            _mm_add_ps(_mm_mul_ps(splat(m), p.x), _mm_mul_ps(splat(n), p.y)),
            _mm_mul_ps(splat(o), p.z),
        )
    }
}

#[inline(always)]
unsafe fn dot(a: &P4, b: &P4) -> __m128 {
    unsafe {
        _mm_add_ps(
            _mm_add_ps(_mm_mul_ps(a.x, b.x), _mm_mul_ps(a.y, b.y)),
            _mm_mul_ps(a.z, b.z),
        )
    }
}

#[inline(always)]
unsafe fn sub(a: &P4, b: &P4) -> P4 {
    unsafe {
        P4 {
            x: _mm_sub_ps(a.x, b.x),
            y: _mm_sub_ps(a.y, b.y),
            z: _mm_sub_ps(a.z, b.z),
        }
    }
}

#[inline(always)]
unsafe fn valid(p: &P4) -> __m128 {
    unsafe { _mm_cmpord_ps(p.z, p.z) }
}

/// The tangent towards the neighbour on the same surface along one
/// axis (`tangent`), and whether there is one.
#[inline(always)]
unsafe fn tangent(p: &P4, before: &P4, after: &P4) -> (P4, __m128) {
    unsafe {
        let abs = _mm_castsi128_ps(_mm_set1_epi32(0x7fff_ffff));
        let (vb, va) = (valid(before), valid(after));
        let db = _mm_and_ps(_mm_sub_ps(before.z, p.z), abs);
        let da = _mm_and_ps(_mm_sub_ps(after.z, p.z), abs);
        let take_before = _mm_and_ps(vb, _mm_or_ps(_mm_andnot_ps(va, vb), _mm_cmple_ps(db, da)));
        let (tb, ta) = (sub(p, before), sub(after, p));
        (
            P4 {
                x: select(take_before, tb.x, ta.x),
                y: select(take_before, tb.y, ta.y),
                z: select(take_before, tb.z, ta.z),
            },
            _mm_or_ps(vb, va),
        )
    }
}

#[inline(always)]
unsafe fn floor_i32(x: __m128) -> __m128i {
    unsafe {
        let t = _mm_cvttps_epi32(x);
        // Minus one (all bits set) where truncation rounded up.
        _mm_add_epi32(t, _mm_castps_si128(_mm_cmpgt_ps(_mm_cvtepi32_ps(t), x)))
    }
}

/// The pixels at `i .. i + 4` of `points`: what each found, and a bit
/// mask of the lanes with a measurement.
#[inline(always)]
pub(super) unsafe fn four_pixels(pr: &Projection, points: &ChunkPoints, i: usize) -> ([Found; 4], u32) {
    unsafe {
        let s = points.stride;
        let pc = load(points, i);
        let ok = valid(&pc);
        let r = &pr.rotation;
        let wx = _mm_add_ps(splat(pr.origin.x), row(r.x_axis.x, r.y_axis.x, r.z_axis.x, &pc));
        let wy = _mm_add_ps(splat(pr.origin.y), row(r.x_axis.y, r.y_axis.y, r.z_axis.y, &pc));
        let wz = _mm_add_ps(splat(pr.origin.z), row(r.x_axis.z, r.y_axis.z, r.z_axis.z, &pc));
        let fr = _mm_mul_ps(_mm_sub_ps(splat(pr.y0), wy), splat(pr.inv_cell));
        let fc = _mm_mul_ps(_mm_sub_ps(wx, splat(pr.x0)), splat(pr.inv_cell));
        let (last_r, last_c) = (_mm_set1_epi32(pr.rows - 1), _mm_set1_epi32(pr.cols - 1));
        let (mut r0, mut c0) = (floor_i32(fr), floor_i32(fc));
        let on_last_r = _mm_and_si128(
            _mm_cmpeq_epi32(r0, last_r),
            _mm_castps_si128(_mm_cmple_ps(fr, splat((pr.rows - 1) as f32))),
        );
        r0 = select_i(on_last_r, _mm_set1_epi32(pr.rows - 2), r0);
        let on_last_c = _mm_and_si128(
            _mm_cmpeq_epi32(c0, last_c),
            _mm_castps_si128(_mm_cmple_ps(fc, splat((pr.cols - 1) as f32))),
        );
        c0 = select_i(on_last_c, _mm_set1_epi32(pr.cols - 2), c0);
        let minus_one = _mm_set1_epi32(-1);
        let inside = _mm_and_si128(
            _mm_and_si128(_mm_cmpgt_epi32(r0, minus_one), _mm_cmpgt_epi32(c0, minus_one)),
            _mm_and_si128(_mm_cmplt_epi32(r0, last_r), _mm_cmplt_epi32(c0, last_c)),
        );
        let mask = _mm_movemask_ps(_mm_and_ps(ok, _mm_castsi128_ps(inside))) as u32;
        if mask == 0 {
            return ([Found::EMPTY; 4], 0);
        }
        let a = _mm_sub_ps(fr, _mm_cvtepi32_ps(r0));
        let b = _mm_sub_ps(fc, _mm_cvtepi32_ps(c0));
        let sigma = _mm_max_ps(
            _mm_add_ps(
                splat(pr.sigma_base),
                _mm_mul_ps(
                    pc.z,
                    _mm_add_ps(splat(pr.sigma_lin), _mm_mul_ps(splat(pr.sigma_k), pc.z)),
                ),
            ),
            splat(pr.sigma_floor),
        );
        let info = _mm_div_ps(splat(1.0), _mm_mul_ps(sigma, sigma));
        let gate = _mm_max_ps(_mm_mul_ps(splat(pr.gate_sigmas), sigma), splat(pr.gate_min));

        // Side walls (`Projection::is_wall`).
        let (tx, tx_ok) = tangent(&pc, &load(points, i - 1), &load(points, i + 1));
        let (ty, ty_ok) = tangent(&pc, &load(points, i - s), &load(points, i + s));
        let mut candidate = _mm_and_ps(tx_ok, ty_ok);
        if pr.noise > 0.0 {
            let baseline = _mm_min_ps(_mm_sqrt_ps(dot(&tx, &tx)), _mm_sqrt_ps(dot(&ty, &ty)));
            let unreliable = _mm_or_ps(
                _mm_cmple_ps(baseline, _mm_setzero_ps()),
                _mm_cmpgt_ps(splat(1.5 * pr.noise), _mm_mul_ps(splat(0.25), baseline)),
            );
            candidate = _mm_andnot_ps(unreliable, candidate);
        }
        let n = P4 {
            x: _mm_sub_ps(_mm_mul_ps(tx.y, ty.z), _mm_mul_ps(tx.z, ty.y)),
            y: _mm_sub_ps(_mm_mul_ps(tx.z, ty.x), _mm_mul_ps(tx.x, ty.z)),
            z: _mm_sub_ps(_mm_mul_ps(tx.x, ty.y), _mm_mul_ps(tx.y, ty.x)),
        };
        // Facing the camera; negating n negates its world z exactly.
        let away = _mm_cmpgt_ps(dot(&n, &pc), _mm_setzero_ps());
        let nz_up = row(r.x_axis.z, r.y_axis.z, r.z_axis.z, &n);
        let sign = _mm_and_ps(away, _mm_castsi128_ps(_mm_set1_epi32(i32::MIN)));
        let nz = _mm_xor_ps(nz_up, sign);
        let steep = _mm_or_ps(
            _mm_cmplt_ps(nz, _mm_setzero_ps()),
            _mm_cmplt_ps(_mm_mul_ps(nz, nz), _mm_mul_ps(splat(pr.cos2), dot(&n, &n))),
        );
        let wall = _mm_movemask_ps(_mm_and_ps(candidate, steep)) as u32;

        let mut out = [Found::EMPTY; 4];
        let (mut r0s, mut c0s) = ([0i32; 4], [0i32; 4]);
        let (mut as_, mut bs, mut zs, mut infos, mut gates) = ([0f32; 4], [0f32; 4], [0f32; 4], [0f32; 4], [0f32; 4]);
        _mm_storeu_si128(r0s.as_mut_ptr().cast(), r0);
        _mm_storeu_si128(c0s.as_mut_ptr().cast(), c0);
        _mm_storeu_ps(as_.as_mut_ptr(), a);
        _mm_storeu_ps(bs.as_mut_ptr(), b);
        _mm_storeu_ps(zs.as_mut_ptr(), wz);
        _mm_storeu_ps(infos.as_mut_ptr(), info);
        _mm_storeu_ps(gates.as_mut_ptr(), gate);
        for (lane, f) in out.iter_mut().enumerate() {
            *f = Found {
                r0: r0s[lane],
                c0: c0s[lane],
                a: as_[lane],
                b: bs[lane],
                z: zs[lane],
                info: infos[lane],
                gate: gates[lane],
                wall: wall & (1 << lane) != 0,
            };
        }
        (out, mask)
    }
}

impl Found {
    #[cfg(target_arch = "x86_64")]
    const EMPTY: Found = Found {
        r0: 0,
        c0: 0,
        a: 0.0,
        b: 0.0,
        z: 0.0,
        info: 0.0,
        gate: 0.0,
        wall: false,
    };
}
