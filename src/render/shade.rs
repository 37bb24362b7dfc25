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

/// Outgoing linear radiance of a Lambertian surface; `occluded(origin, dir)`
/// answers shadow rays.
#[inline(always)]
pub fn shade(world: &World, s: &Surface, mut occluded: impl FnMut(Vec3A, Vec3A) -> bool) -> Vec3 {
    let material = &world.materials[s.material as usize];
    debug_assert!(s.object.is_some() || s.material == TABLE_MATERIAL);
    let albedo = texture::albedo(&material.albedo, texture_point(world, s));
    let mut irradiance = world.ambient;
    let origin = s.position + s.geometric_normal * SHADOW_EPSILON_M;
    for light in &world.lights {
        let l = Vec3A::from(light.direction);
        let cos_s = s.shading_normal.dot(l);
        if cos_s <= 0.0 || s.geometric_normal.dot(l) <= 0.0 {
            continue;
        }
        if !occluded(origin, l) {
            irradiance += light.irradiance * cos_s;
        }
    }
    albedo * irradiance
}
