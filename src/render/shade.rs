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
    let cos_s = s.shading_normal.dot(l);
    // Written as the skip test, so NaN would cast a ray as it always did.
    if cos_s <= 0.0 || s.geometric_normal.dot(l) <= 0.0 {
        None
    } else {
        Some(cos_s)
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
