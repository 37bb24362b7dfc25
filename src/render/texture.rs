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
    let x00 = lerp(lattice(ix, iy, iz, seed), lattice(ix + 1, iy, iz, seed), u);
    let x10 = lerp(lattice(ix, iy + 1, iz, seed), lattice(ix + 1, iy + 1, iz, seed), u);
    let x01 = lerp(lattice(ix, iy, iz + 1, seed), lattice(ix + 1, iy, iz + 1, seed), u);
    let x11 = lerp(
        lattice(ix, iy + 1, iz + 1, seed),
        lattice(ix + 1, iy + 1, iz + 1, seed),
        u,
    );
    lerp(lerp(x00, x10, v), lerp(x01, x11, v), w)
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
            // Long streaks along x, bent by low-frequency noise.
            let s = *ring_spacing_m;
            let warp = fbm(Vec3::new(p.x / (40.0 * s), p.y / (6.0 * s), 0.0), 3, *seed);
            let f = p.y / s + distortion * 6.0 * warp;
            let ring = 0.5 + 0.5 * (std::f32::consts::TAU * f).sin();
            let fine = value_noise(Vec3::new(p.x / (4.0 * s), p.y / (0.3 * s), 0.0), seed.wrapping_add(7));
            mix(
                *color_light,
                *color_dark,
                (ring * ring * ring * 0.8 + 0.2 * fine).min(1.0),
            )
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
