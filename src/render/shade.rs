//! Shading: Lambertian reflection of directional lights (with shadow rays)
//! plus ambient light, and the linear-to-sRGB encoding of the result.

use glam::{Vec3, Vec3A};

use super::texture;
use super::world::{TABLE_MATERIAL, World};

/// Offset of shadow-ray origins along the geometric normal (metres):
/// far below the millimetre features of the assets, far above f32 noise.
pub const SHADOW_EPSILON_M: f32 = 1e-4;

/// What shading needs to know about a hit.
#[derive(Clone, Copy, Debug)]
pub struct Surface {
    /// Hit point (world).
    pub position: Vec3A,
    /// Geometric normal, facing the incoming ray.
    pub geometric_normal: Vec3A,
    /// Interpolated normal, on the same side as the geometric normal.
    pub shading_normal: Vec3A,
    /// Material index.
    pub material: u16,
    /// Object index, or `None` for the table.
    pub object: Option<u16>,
}

/// Orients normals: geometric towards the viewer, shading on its side.
#[inline(always)]
pub fn orient_normals(geometric: Vec3A, shading: Vec3A, ray_dir: Vec3A) -> (Vec3A, Vec3A) {
    let g = if geometric.dot(ray_dir) > 0.0 {
        -geometric
    } else {
        geometric
    };
    let s = if shading.dot(g) < 0.0 { -shading } else { shading };
    (g, s)
}

/// The texture lookup point of a surface: object frame, or world for the table.
#[inline(always)]
pub fn texture_point(world: &World, s: &Surface) -> Vec3 {
    match s.object {
        Some(o) => world.objects[o as usize]
            .world_to_local
            .transform_point3a(s.position)
            .into(),
        None => s.position.into(),
    }
}

/// Origin of a surface's shadow rays: off the surface along its normal.
#[inline(always)]
pub fn shadow_origin(s: &Surface) -> Vec3A {
    s.position + s.geometric_normal * SHADOW_EPSILON_M
}

/// Whether a light can reach a surface at all (it faces both normals), and
/// the cosine of the shading normal with it: only then is a shadow ray cast.
#[inline(always)]
pub fn light_cosine(s: &Surface, l: Vec3A) -> Option<f32> {
    facing_cosine(s.shading_normal, s.geometric_normal, l)
}

/// [`light_cosine`] of a shading and a geometric normal.
#[inline(always)]
fn facing_cosine(shading: Vec3A, geometric: Vec3A, l: Vec3A) -> Option<f32> {
    let cos_s = shading.dot(l);
    // Written as the skip test, so NaN would cast a ray as it always did.
    if cos_s <= 0.0 || geometric.dot(l) <= 0.0 {
        None
    } else {
        Some(cos_s)
    }
}

/// [`shadow_origin`] of eight surfaces given as lanes (per axis): the same
/// bits. `AVX`: in 256-bit operations (the caller is compiled for AVX2).
///
/// # Safety
/// With `AVX`, the CPU must have AVX.
#[inline(always)]
pub unsafe fn shadow_origins<const AVX: bool>(position: &[[f32; 8]; 3], geometric: &[[f32; 8]; 3]) -> [[f32; 8]; 3] {
    let mut out = [[0.0; 8]; 3];
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: the caller guarantees AVX.
        unsafe { shadow_origins_avx(position, geometric, &mut out) };
        return out;
    }
    for a in 0..3 {
        for i in 0..8 {
            out[a][i] = position[a][i] + geometric[a][i] * SHADOW_EPSILON_M;
        }
    }
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn shadow_origins_avx(position: &[[f32; 8]; 3], geometric: &[[f32; 8]; 3], out: &mut [[f32; 8]; 3]) {
    use std::arch::x86_64::*;
    // SAFETY: the caller guarantees AVX; every pointer is to eight floats.
    unsafe {
        let eps = _mm256_set1_ps(SHADOW_EPSILON_M);
        for a in 0..3 {
            let p = _mm256_loadu_ps(position[a].as_ptr());
            let g = _mm256_loadu_ps(geometric[a].as_ptr());
            _mm256_storeu_ps(out[a].as_mut_ptr(), _mm256_add_ps(p, _mm256_mul_ps(g, eps)));
        }
    }
}

/// [`light_cosine`] of eight surfaces given as lanes: the shading cosines
/// and the lanes whose surface faces the light `l` (bit i), the same bits
/// and the same NaN behaviour (glam's dot, `(x x' + y y') + z z'`).
///
/// # Safety
/// With `AVX`, the CPU must have AVX.
#[inline(always)]
pub unsafe fn light_cosines<const AVX: bool>(
    geometric: &[[f32; 8]; 3],
    shading: &[[f32; 8]; 3],
    l: Vec3A,
) -> ([f32; 8], u32) {
    #[cfg(target_arch = "x86_64")]
    if AVX {
        // SAFETY: the caller guarantees AVX.
        return unsafe { light_cosines_avx(geometric, shading, l) };
    }
    let lane = |v: &[[f32; 8]; 3], i: usize| Vec3A::new(v[0][i], v[1][i], v[2][i]);
    let mut cos_s = [0.0; 8];
    let mut faces = 0;
    for (i, c) in cos_s.iter_mut().enumerate() {
        *c = lane(shading, i).dot(l);
        faces |= u32::from(facing_cosine(lane(shading, i), lane(geometric, i), l).is_some()) << i;
    }
    (cos_s, faces)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn light_cosines_avx(geometric: &[[f32; 8]; 3], shading: &[[f32; 8]; 3], l: Vec3A) -> ([f32; 8], u32) {
    use std::arch::x86_64::*;
    let mut cos_s = [0.0; 8];
    // SAFETY: the caller guarantees AVX; every pointer is to eight floats.
    unsafe {
        let (lx, ly, lz) = (_mm256_set1_ps(l.x), _mm256_set1_ps(l.y), _mm256_set1_ps(l.z));
        // (No closure: one that is not inlined would compile without AVX.)
        macro_rules! dot {
            ($v:expr) => {{
                let (x, y, z) = (
                    _mm256_loadu_ps($v[0].as_ptr()),
                    _mm256_loadu_ps($v[1].as_ptr()),
                    _mm256_loadu_ps($v[2].as_ptr()),
                );
                _mm256_add_ps(
                    _mm256_add_ps(_mm256_mul_ps(x, lx), _mm256_mul_ps(y, ly)),
                    _mm256_mul_ps(z, lz),
                )
            }};
        }
        let (s, g) = (dot!(shading), dot!(geometric));
        _mm256_storeu_ps(cos_s.as_mut_ptr(), s);
        let zero = _mm256_setzero_ps();
        // Skipped where cos <= 0 (ordered: NaN casts a ray).
        let skip = _mm256_or_ps(
            _mm256_cmp_ps::<_CMP_LE_OQ>(s, zero),
            _mm256_cmp_ps::<_CMP_LE_OQ>(g, zero),
        );
        (cos_s, !(_mm256_movemask_ps(skip) as u32) & 0xff)
    }
}

/// Outgoing linear radiance of a Lambertian surface; `occluded(light,
/// origin, dir)` answers the shadow ray toward light number `light`.
#[inline(always)]
pub fn shade(world: &World, s: &Surface, occluded: impl FnMut(usize, Vec3A, Vec3A) -> bool) -> Vec3 {
    let material = &world.materials[s.material as usize];
    debug_assert!(s.object.is_some() || s.material == TABLE_MATERIAL);
    shade_albedo(
        world,
        s,
        texture::albedo(&material.albedo, texture_point(world, s)),
        occluded,
    )
}

/// The albedos of a packet's surfaces: lanes that share a noise texture are
/// evaluated together (`texture::albedo_lanes`, the same bits as one by one;
/// `AVX`: the caller is compiled for AVX2).
#[inline(always)]
pub fn albedo_lanes<const AVX: bool, const N: usize>(world: &World, surfaces: [Option<&Surface>; N]) -> [Vec3; N] {
    const { assert!(N == texture::LANES) };
    let mut out = [Vec3::ZERO; N];
    let mut todo = surfaces
        .iter()
        .enumerate()
        .fold(0u32, |m, (i, s)| m | (u32::from(s.is_some()) << i));
    while todo != 0 {
        let first = surfaces[todo.trailing_zeros() as usize].expect("a lane to do has a surface");
        let same = surfaces.iter().enumerate().fold(0u32, |m, (i, s)| {
            m | (u32::from(todo & (1 << i) != 0 && s.is_some_and(|s| s.material == first.material)) << i)
        });
        let texture = &world.materials[first.material as usize].albedo;
        if same.count_ones() > 1 && texture::has_noise(texture) {
            // Lanes of other materials look up the first lane's point.
            let first_point = texture_point(world, first);
            let mut points = [first_point; texture::LANES];
            for (i, p) in points.iter_mut().enumerate() {
                if let Some(s) = surfaces[i]
                    && same & (1 << i) != 0
                {
                    *p = texture_point(world, s);
                }
            }
            let albedo = texture::albedo_lanes::<AVX>(texture, &points);
            for (i, a) in out.iter_mut().enumerate() {
                if same & (1 << i) != 0 {
                    *a = albedo[i];
                }
            }
        } else {
            for (i, a) in out.iter_mut().enumerate() {
                if let Some(s) = surfaces[i]
                    && same & (1 << i) != 0
                {
                    *a = texture::albedo(texture, texture_point(world, s));
                }
            }
        }
        todo &= !same;
    }
    out
}

/// [`shade`] with the surface's albedo given.
#[inline(always)]
pub fn shade_albedo(
    world: &World,
    s: &Surface,
    albedo: Vec3,
    mut occluded: impl FnMut(usize, Vec3A, Vec3A) -> bool,
) -> Vec3 {
    let origin = shadow_origin(s);
    lit(world, albedo, |i| {
        let l = Vec3A::from(world.lights[i].direction);
        light_cosine(s, l).filter(|_| !occluded(i, origin, l))
    })
}

/// Ambient plus the lights that reach a surface, times its albedo:
/// `lit_cosine(i)` is the cosine of light `i` where it faces the surface
/// and is not occluded (lights in order, as [`shade_albedo`] adds them).
#[inline(always)]
pub fn lit(world: &World, albedo: Vec3, mut lit_cosine: impl FnMut(usize) -> Option<f32>) -> Vec3 {
    let mut irradiance = world.ambient;
    for (i, light) in world.lights.iter().enumerate() {
        if let Some(cos_s) = lit_cosine(i) {
            irradiance += light.irradiance * cos_s;
        }
    }
    albedo * irradiance
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::Rng;

    /// The lane forms of `shadow_origin` and `light_cosine` give the bits
    /// and the decisions of one surface at a time, on normals facing
    /// toward, away from and across the light, zeros and NaNs.
    #[test]
    fn shadow_lanes_match_one_surface_at_a_time() {
        let mut rng = Rng::new(9);
        let unit = |rng: &mut Rng| {
            Vec3A::new(
                rng.uniform_f32(-1.0, 1.0),
                rng.uniform_f32(-1.0, 1.0),
                rng.uniform_f32(-1.0, 1.0),
            )
            .normalize_or_zero()
        };
        let odd = [Vec3A::ZERO, Vec3A::NAN, Vec3A::Z, -Vec3A::Z, Vec3A::X];
        for k in 0..2000 {
            let l = if k % 7 == 0 { Vec3A::Z } else { unit(&mut rng) };
            let surfaces: Vec<Surface> = (0..8)
                .map(|i| {
                    let pick = |rng: &mut Rng, j: usize| {
                        if (k + i + j).is_multiple_of(11) {
                            odd[(k + i + j) % odd.len()]
                        } else {
                            unit(rng)
                        }
                    };
                    Surface {
                        position: Vec3A::new(
                            rng.uniform_f32(-0.5, 0.5),
                            rng.uniform_f32(-0.5, 0.5),
                            rng.uniform_f32(0.0, 0.2),
                        ),
                        geometric_normal: pick(&mut rng, 0),
                        shading_normal: pick(&mut rng, 1),
                        material: 0,
                        object: None,
                    }
                })
                .collect();
            let lanes = |f: fn(&Surface) -> Vec3A| -> [[f32; 8]; 3] {
                std::array::from_fn(|a| std::array::from_fn(|i| f(&surfaces[i])[a]))
            };
            let (position, geometric, shading) = (
                lanes(|s| s.position),
                lanes(|s| s.geometric_normal),
                lanes(|s| s.shading_normal),
            );
            // SAFETY: without AVX.
            let mut forms = vec![unsafe {
                (
                    shadow_origins::<false>(&position, &geometric),
                    light_cosines::<false>(&geometric, &shading, l),
                )
            }];
            #[cfg(target_arch = "x86_64")]
            if is_x86_feature_detected!("avx") {
                // SAFETY: the CPU has AVX.
                forms.push(unsafe {
                    (
                        shadow_origins::<true>(&position, &geometric),
                        light_cosines::<true>(&geometric, &shading, l),
                    )
                });
            }
            for (origins, (cosines, faces)) in forms {
                for (i, s) in surfaces.iter().enumerate() {
                    let origin = shadow_origin(s);
                    for a in 0..3 {
                        assert_eq!(origins[a][i].to_bits(), origin[a].to_bits());
                    }
                    let expected = light_cosine(s, l);
                    assert_eq!(faces & (1 << i) != 0, expected.is_some(), "{s:?} {l:?}");
                    if let Some(c) = expected {
                        assert_eq!(cosines[i].to_bits(), c.to_bits());
                    }
                }
            }
        }
    }
}
