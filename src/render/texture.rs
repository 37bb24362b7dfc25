//! Evaluation of procedural textures at a point (object frame for objects,
//! world frame for the table). Only f32 arithmetic and the integer hash of
//! `random::pcg_hash`, so the WGSL shaders compute the same colours.

use glam::Vec3;

use crate::assets::Texture;
use crate::random::pcg_hash;

#[inline(always)]
fn lattice(ix: i32, iy: i32, iz: i32, seed: u32) -> f32 {
    // One hash of the spatially mixed lattice coordinates.
    let key = (ix as u32).wrapping_mul(73_856_093)
        ^ (iy as u32).wrapping_mul(19_349_663)
        ^ (iz as u32).wrapping_mul(83_492_791);
    let h = pcg_hash(key ^ seed.wrapping_mul(2_654_435_761));
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[inline(always)]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Trilinear value noise in [0, 1).
#[inline(always)]
pub fn value_noise(p: Vec3, seed: u32) -> f32 {
    let f = p.floor();
    let (ix, iy, iz) = (f.x as i32, f.y as i32, f.z as i32);
    let t = p - f;
    let (u, v, w) = (smooth(t.x), smooth(t.y), smooth(t.z));
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    // Wrapping (as release builds always did): points beyond 2^31 cells saturate.
    let (ix1, iy1, iz1) = (ix.wrapping_add(1), iy.wrapping_add(1), iz.wrapping_add(1));
    let x00 = lerp(lattice(ix, iy, iz, seed), lattice(ix1, iy, iz, seed), u);
    let x10 = lerp(lattice(ix, iy1, iz, seed), lattice(ix1, iy1, iz, seed), u);
    let near = lerp(x00, x10, v);
    if w == 0.0 {
        // On a lattice plane (the table top is z = 0, wood's noise is 2-D) the
        // far plane's weight is zero: `near + (far - near) * 0` is `near`
        // exactly for finite values, so its four hashes are skipped.
        return near;
    }
    let x01 = lerp(lattice(ix, iy, iz1, seed), lattice(ix1, iy, iz1, seed), u);
    let x11 = lerp(lattice(ix, iy1, iz1, seed), lattice(ix1, iy1, iz1, seed), u);
    lerp(near, lerp(x01, x11, v), w)
}

/// Fractal sum of value noise, normalised to [0, 1).
#[inline(always)]
pub fn fbm(p: Vec3, octaves: u32, seed: u32) -> f32 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut amp = 1.0;
    let mut q = p;
    for o in 0..octaves.clamp(1, 8) {
        sum += amp * value_noise(q, seed.wrapping_add(o));
        norm += amp;
        amp *= 0.5;
        q *= 2.0;
    }
    sum / norm
}

/// Points evaluated together: a packet of pixels (`render::packet::LANES`).
pub const LANES: usize = 8;

/// Points of a packet's lanes, one array per coordinate.
#[derive(Clone, Copy, Debug)]
struct Points {
    x: [f32; LANES],
    y: [f32; LANES],
    z: [f32; LANES],
}

/// [`value_noise`] of eight points, lane by lane the same arithmetic, so
/// the same bits: in AVX2 registers when `AVX` (the callers' row loops are
/// compiled for AVX2), else one point at a time.
#[inline(always)]
fn value_noise_lanes<const AVX: bool>(p: &Points, seed: u32) -> [f32; LANES] {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: `AVX` is only set by callers compiled with AVX2 (`render::cpu`).
        return unsafe { avx2::value_noise(p, seed) };
    }
    let mut out = [0f32; LANES];
    for (i, o) in out.iter_mut().enumerate() {
        *o = value_noise(Vec3::new(p.x[i], p.y[i], p.z[i]), seed);
    }
    out
}

/// [`fbm`] of eight points.
#[inline(always)]
fn fbm_lanes<const AVX: bool>(p: &Points, octaves: u32, seed: u32) -> [f32; LANES] {
    let mut sum = [0f32; LANES];
    let mut norm = 0.0f32;
    let mut amp = 1.0f32;
    let mut q = *p;
    for o in 0..octaves.clamp(1, 8) {
        let n = value_noise_lanes::<AVX>(&q, seed.wrapping_add(o));
        for i in 0..LANES {
            sum[i] += amp * n[i];
            (q.x[i], q.y[i], q.z[i]) = (q.x[i] * 2.0, q.y[i] * 2.0, q.z[i] * 2.0);
        }
        norm += amp;
        amp *= 0.5;
    }
    sum.map(|s| s / norm)
}

/// Whether [`albedo_lanes`] evaluates this texture in lanes (the noise
/// textures; the others cost a lookup or two per point).
#[inline(always)]
pub fn has_noise(texture: &Texture) -> bool {
    matches!(texture, Texture::Noise { .. } | Texture::Wood { .. })
}

/// The points `f(p)` of eight points, one array per coordinate.
#[inline(always)]
fn points_of(p: &[Vec3; LANES], f: impl Fn(Vec3) -> Vec3) -> Points {
    let mut q = Points {
        x: [0.0; LANES],
        y: [0.0; LANES],
        z: [0.0; LANES],
    };
    for (i, &point) in p.iter().enumerate() {
        let v = f(point);
        (q.x[i], q.y[i], q.z[i]) = (v.x, v.y, v.z);
    }
    q
}

/// [`albedo`] of eight points at once, bit for bit (the noise in vector
/// lanes; wood's `sin` and every colour mix per point, as `albedo` does them).
/// `AVX`: the caller is compiled for AVX2 (see `value_noise_lanes`).
#[inline(always)]
pub fn albedo_lanes<const AVX: bool>(texture: &Texture, p: &[Vec3; LANES]) -> [Vec3; LANES] {
    match texture {
        Texture::Noise {
            color_a,
            color_b,
            scale_m,
            octaves,
        } => {
            let n = fbm_lanes::<AVX>(&points_of(p, |p| p / *scale_m), *octaves, 17);
            n.map(|t| mix(*color_a, *color_b, t))
        }
        Texture::Wood {
            color_light,
            color_dark,
            ring_spacing_m,
            distortion,
            seed,
        } => {
            let s = *ring_spacing_m;
            let warp = fbm_lanes::<AVX>(&points_of(p, |p| wood_warp_point(p, s)), 3, *seed);
            let fine = value_noise_lanes::<AVX>(&points_of(p, |p| wood_fine_point(p, s)), seed.wrapping_add(7));
            let mut out = [Vec3::ZERO; LANES];
            for (i, o) in out.iter_mut().enumerate() {
                *o = wood_colour(p[i], s, *distortion, warp[i], fine[i], color_light, color_dark);
            }
            out
        }
        _ => p.map(|q| albedo(texture, q)),
    }
}

/// Value noise in AVX2 registers: [`lattice`], `smooth` and the blends of
/// [`value_noise`] as the same IEEE operations in the same order.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{LANES, Points};

    /// `f as i32` lane by lane: truncation, saturating, NaN to 0 (`cvttps`
    /// alone gives `i32::MIN` for NaN and for values at or above 2^31).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn to_i32(f: __m256) -> __m256i {
        let i = _mm256_cvttps_epi32(f);
        let high = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GE_OQ>(f, _mm256_set1_ps(2_147_483_648.0)));
        let nan = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_UNORD_Q>(f, f));
        _mm256_andnot_si256(nan, _mm256_blendv_epi8(i, _mm256_set1_epi32(i32::MAX), high))
    }

    /// `t * t * (3 - 2 t)`.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn smooth(t: __m256) -> __m256 {
        _mm256_mul_ps(
            _mm256_mul_ps(t, t),
            _mm256_sub_ps(_mm256_set1_ps(3.0), _mm256_mul_ps(_mm256_set1_ps(2.0), t)),
        )
    }

    /// `a + (b - a) * t`.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn lerp(a: __m256, b: __m256, t: __m256) -> __m256 {
        _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), t))
    }

    /// `lattice` of mixed keys (the x, y, z products already xored):
    /// `pcg_hash(key ^ seed_mix)` scaled to [0, 1).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn lattice(key: __m256i, seed_mix: __m256i) -> __m256 {
        let input = _mm256_xor_si256(key, seed_mix);
        let state = _mm256_add_epi32(
            _mm256_mullo_epi32(input, _mm256_set1_epi32(747_796_405)),
            _mm256_set1_epi32(2_891_336_453u32 as i32),
        );
        let shift = _mm256_add_epi32(_mm256_srli_epi32::<28>(state), _mm256_set1_epi32(4));
        let word = _mm256_mullo_epi32(
            _mm256_xor_si256(_mm256_srlv_epi32(state, shift), state),
            _mm256_set1_epi32(277_803_737),
        );
        let h = _mm256_xor_si256(_mm256_srli_epi32::<22>(word), word);
        // h >> 8 < 2^24: the signed conversion is exact.
        _mm256_mul_ps(
            _mm256_cvtepi32_ps(_mm256_srli_epi32::<8>(h)),
            _mm256_set1_ps(1.0 / 16_777_216.0),
        )
    }

    /// One z plane of the lattice, blended in x then y.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn plane(kx: [__m256i; 2], ky: [__m256i; 2], kz: __m256i, seed_mix: __m256i, u: __m256, v: __m256) -> __m256 {
        let corner = |x: usize, y: usize| lattice(_mm256_xor_si256(_mm256_xor_si256(kx[x], ky[y]), kz), seed_mix);
        let x0 = lerp(corner(0, 0), corner(1, 0), u);
        let x1 = lerp(corner(0, 1), corner(1, 1), u);
        lerp(x0, x1, v)
    }

    /// `value_noise_lanes` in AVX2.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(super) unsafe fn value_noise(p: &Points, seed: u32) -> [f32; LANES] {
        // SAFETY: each pointer is to eight floats of an [f32; 8].
        let (x, y, z) = unsafe {
            (
                _mm256_loadu_ps(p.x.as_ptr()),
                _mm256_loadu_ps(p.y.as_ptr()),
                _mm256_loadu_ps(p.z.as_ptr()),
            )
        };
        let (fx, fy, fz) = (_mm256_floor_ps(x), _mm256_floor_ps(y), _mm256_floor_ps(z));
        let (u, v, w) = (
            smooth(_mm256_sub_ps(x, fx)),
            smooth(_mm256_sub_ps(y, fy)),
            smooth(_mm256_sub_ps(z, fz)),
        );
        // (i + 1) * k wraps to i * k + k, so each axis's two keys share a product.
        let keys = |f: __m256, k: i32| {
            let k0 = _mm256_mullo_epi32(to_i32(f), _mm256_set1_epi32(k));
            [k0, _mm256_add_epi32(k0, _mm256_set1_epi32(k))]
        };
        let kx = keys(fx, 73_856_093);
        let ky = keys(fy, 19_349_663);
        let kz = keys(fz, 83_492_791u32 as i32);
        let seed_mix = _mm256_set1_epi32(seed.wrapping_mul(2_654_435_761) as i32);
        let mut n = plane(kx, ky, kz[0], seed_mix, u, v);
        // As `value_noise`: the far plane only matters where w is not 0
        // (NaN included).
        if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(w, _mm256_setzero_ps())) != 0 {
            n = lerp(n, plane(kx, ky, kz[1], seed_mix, u, v), w);
        }
        let mut out = [0f32; LANES];
        // SAFETY: `out` holds eight floats.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), n) };
        out
    }
}

/// Where wood's warp noise is looked up: long streaks along x, bent by
/// low-frequency noise (2-D, so the lattice's far plane is skipped).
#[inline(always)]
fn wood_warp_point(p: Vec3, ring_spacing_m: f32) -> Vec3 {
    Vec3::new(p.x / (40.0 * ring_spacing_m), p.y / (6.0 * ring_spacing_m), 0.0)
}

/// Where wood's fine grain noise is looked up.
#[inline(always)]
fn wood_fine_point(p: Vec3, ring_spacing_m: f32) -> Vec3 {
    Vec3::new(p.x / (4.0 * ring_spacing_m), p.y / (0.3 * ring_spacing_m), 0.0)
}

/// Wood's colour from its two noises: rings along y, displaced by the warp.
#[inline(always)]
fn wood_colour(
    p: Vec3,
    ring_spacing_m: f32,
    distortion: f32,
    warp: f32,
    fine: f32,
    light: &[f32; 3],
    dark: &[f32; 3],
) -> Vec3 {
    let f = p.y / ring_spacing_m + distortion * 6.0 * warp;
    let ring = 0.5 + 0.5 * (std::f32::consts::TAU * f).sin();
    mix(*light, *dark, (ring * ring * ring * 0.8 + 0.2 * fine).min(1.0))
}

#[inline]
fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> Vec3 {
    Vec3::from(a).lerp(Vec3::from(b), t)
}

/// The albedo (linear RGB) of a texture at point `p`.
#[inline(always)]
pub fn albedo(texture: &Texture, p: Vec3) -> Vec3 {
    match texture {
        Texture::Plain { color } => Vec3::from(*color),
        Texture::Noise {
            color_a,
            color_b,
            scale_m,
            octaves,
        } => mix(*color_a, *color_b, fbm(p / *scale_m, *octaves, 17)),
        Texture::Checker {
            color_a,
            color_b,
            square_m,
        } => {
            let q = (p / *square_m).floor();
            let odd = ((q.x as i32) + (q.y as i32)) & 1;
            Vec3::from(if odd == 0 { *color_a } else { *color_b })
        }
        Texture::Wood {
            color_light,
            color_dark,
            ring_spacing_m,
            distortion,
            seed,
        } => {
            let s = *ring_spacing_m;
            let warp = fbm(wood_warp_point(p, s), 3, *seed);
            let fine = value_noise(wood_fine_point(p, s), seed.wrapping_add(7));
            wood_colour(p, s, *distortion, warp, fine, color_light, color_dark)
        }
        Texture::Speckle {
            base,
            fleck,
            cell_m,
            density,
        } => {
            let q = (p / *cell_m).floor();
            let h = lattice(q.x as i32, q.y as i32, q.z as i32, 101);
            Vec3::from(if h < *density { *fleck } else { *base })
        }
        Texture::Band {
            color_a,
            color_b,
            axis,
            offset_m,
            half_width_m,
        } => {
            let d = p.dot(Vec3::from(*axis)) - offset_m;
            Vec3::from(if d.abs() < *half_width_m { *color_b } else { *color_a })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::cpu::has_avx2;

    #[test]
    fn value_noise_in_lanes_has_the_bits_of_one_point_at_a_time() {
        let mut rng = crate::random::Rng::new(5);
        // Beyond 2^31 cells `as i32` saturates (and NaN gives 0): the lanes must too.
        let special = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            3e9,
            -3e9,
            2_147_483_648.0,
            -2_147_483_648.0,
            1e30,
            -1e30,
        ];
        for case in 0..20_000u32 {
            let mut coord = |i: usize| match (case + i as u32) % 7 {
                0 => special[rng.range_inclusive(0, special.len() as u64 - 1) as usize],
                1 => 0.0,
                _ => rng.uniform_f32(-1000.0, 1000.0),
            };
            let mut p = Points {
                x: [0.0; LANES],
                y: [0.0; LANES],
                z: [0.0; LANES],
            };
            for i in 0..LANES {
                (p.x[i], p.y[i], p.z[i]) = (coord(i), coord(i + 3), coord(i + 5));
            }
            let seed = case.wrapping_mul(2_246_822_519);
            let portable = value_noise_lanes::<false>(&p, seed);
            let avx2 = has_avx2().then(|| value_noise_lanes::<true>(&p, seed));
            for i in 0..LANES {
                let one = value_noise(Vec3::new(p.x[i], p.y[i], p.z[i]), seed).to_bits();
                assert_eq!(portable[i].to_bits(), one, "lane {i} of {p:?}");
                if let Some(avx2) = avx2 {
                    assert_eq!(avx2[i].to_bits(), one, "AVX2 lane {i} of {p:?}");
                }
            }
        }
        // NaN and infinities give NaN, in lanes as one by one.
        let p = Points {
            x: [f32::NAN, f32::INFINITY, 1.0, 1.0, f32::NEG_INFINITY, 0.0, 2.0, 3.0],
            y: [0.0, 0.0, f32::NAN, 1.0, 0.0, 0.0, 2.0, 3.0],
            z: [0.0, 0.0, 0.0, f32::NAN, 0.0, f32::INFINITY, 2.0, 3.0],
        };
        let avx2 = has_avx2().then(|| value_noise_lanes::<true>(&p, 9));
        for (i, n) in value_noise_lanes::<false>(&p, 9).into_iter().enumerate() {
            let one = value_noise(Vec3::new(p.x[i], p.y[i], p.z[i]), 9);
            assert_eq!(n.is_nan(), one.is_nan(), "lane {i}");
            assert_eq!(i < 6, one.is_nan(), "lane {i}");
            if let Some(avx2) = avx2 {
                assert_eq!(avx2[i].is_nan(), one.is_nan(), "AVX2 lane {i}");
                if !one.is_nan() {
                    assert_eq!(avx2[i].to_bits(), one.to_bits());
                }
            }
        }
    }

    #[test]
    fn noise_is_bounded_continuous_and_varied() {
        let mut lo: f32 = 1.0;
        let mut hi: f32 = 0.0;
        for i in 0..2000 {
            let p = Vec3::new(i as f32 * 0.137, i as f32 * 0.071, -(i as f32) * 0.03);
            let n = fbm(p, 3, 5);
            assert!((0.0..1.0).contains(&n));
            lo = lo.min(n);
            hi = hi.max(n);
            let near = fbm(p + Vec3::splat(1e-4), 3, 5);
            assert!((near - n).abs() < 0.01, "noise must be continuous");
        }
        assert!(hi - lo > 0.5, "noise range {lo}..{hi}");
    }

    /// Value noise by its definition: all eight corners, always blended.
    fn value_noise_all_corners(p: Vec3, seed: u32) -> f32 {
        let f = p.floor();
        let (ix, iy, iz) = (f.x as i32, f.y as i32, f.z as i32);
        let t = p - f;
        let (u, v, w) = (smooth(t.x), smooth(t.y), smooth(t.z));
        let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
        let corner =
            |dx: i32, dy: i32, dz: i32| lattice(ix.wrapping_add(dx), iy.wrapping_add(dy), iz.wrapping_add(dz), seed);
        let x00 = lerp(corner(0, 0, 0), corner(1, 0, 0), u);
        let x10 = lerp(corner(0, 1, 0), corner(1, 1, 0), u);
        let x01 = lerp(corner(0, 0, 1), corner(1, 0, 1), u);
        let x11 = lerp(corner(0, 1, 1), corner(1, 1, 1), u);
        lerp(lerp(x00, x10, v), lerp(x01, x11, v), w)
    }

    #[test]
    fn noise_on_a_lattice_plane_has_the_bits_of_all_eight_corners() {
        let mut rng = crate::random::Rng::new(11);
        let mut planar = 0;
        for i in 0..100_000 {
            let x = rng.uniform_f32(-300.0, 300.0);
            let y = rng.uniform_f32(-300.0, 300.0);
            // z on a lattice plane (0, -0, integers) half the time, else anywhere.
            let z = match i % 4 {
                0 => 0.0,
                1 => -0.0,
                2 => rng.range_inclusive(0, 40) as f32 - 20.0,
                _ => rng.uniform_f32(-50.0, 50.0),
            };
            let p = Vec3::new(x, y, z);
            let seed = i as u32;
            planar += usize::from(smooth(p.z - p.z.floor()) == 0.0);
            assert_eq!(
                value_noise(p, seed).to_bits(),
                value_noise_all_corners(p, seed).to_bits(),
                "at {p:?}, seed {seed}"
            );
        }
        assert!(planar >= 70_000, "the plane case must be exercised: {planar}");
    }

    #[test]
    fn albedo_of_eight_points_has_the_bits_of_one_at_a_time() {
        let mut rng = crate::random::Rng::new(23);
        let textures = [
            Texture::Noise {
                color_a: [0.8, 0.3, 0.1],
                color_b: [0.1, 0.5, 0.9],
                scale_m: 0.013,
                octaves: 4,
            },
            Texture::Noise {
                color_a: [0.2, 0.2, 0.2],
                color_b: [0.9, 0.7, 0.4],
                scale_m: 0.004,
                octaves: 1,
            },
            Texture::Wood {
                color_light: [0.7, 0.5, 0.3],
                color_dark: [0.4, 0.25, 0.1],
                ring_spacing_m: 0.007,
                distortion: 1.7,
                seed: 0xdead_beef,
            },
            Texture::Checker {
                color_a: [0.0; 3],
                color_b: [1.0; 3],
                square_m: 0.05,
            },
        ];
        for (k, texture) in textures.iter().enumerate() {
            for case in 0..4000 {
                // Table points (z = 0), object points (any z), and packets
                // that mix the two, as a row of pixels does.
                let p: [Vec3; LANES] = std::array::from_fn(|i| {
                    let z = match (case % 3, i % 2) {
                        (0, _) | (2, 0) => 0.0,
                        _ => rng.uniform_f32(-0.3, 0.3),
                    };
                    Vec3::new(rng.uniform_f32(-0.6, 0.6), rng.uniform_f32(-0.6, 0.6), z)
                });
                let portable = albedo_lanes::<false>(texture, &p);
                let avx2 = has_avx2().then(|| albedo_lanes::<true>(texture, &p));
                for i in 0..LANES {
                    let one = albedo(texture, p[i]).to_array().map(f32::to_bits);
                    assert_eq!(
                        portable[i].to_array().map(f32::to_bits),
                        one,
                        "texture {k}, point {:?}",
                        p[i]
                    );
                    if let Some(avx2) = avx2 {
                        assert_eq!(
                            avx2[i].to_array().map(f32::to_bits),
                            one,
                            "AVX2: texture {k}, point {:?}",
                            p[i]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn checker_alternates() {
        let t = Texture::Checker {
            color_a: [0.0; 3],
            color_b: [1.0; 3],
            square_m: 0.1,
        };
        assert_eq!(albedo(&t, Vec3::new(0.05, 0.05, 0.0)), Vec3::ZERO);
        assert_eq!(albedo(&t, Vec3::new(0.15, 0.05, 0.0)), Vec3::ONE);
        assert_eq!(albedo(&t, Vec3::new(-0.05, 0.05, 0.0)), Vec3::ONE);
        assert_eq!(albedo(&t, Vec3::new(-0.05, -0.05, 0.0)), Vec3::ZERO);
    }
}
