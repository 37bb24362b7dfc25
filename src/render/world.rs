//! The render-ready scene: every object triangle in world coordinates with
//! its vertex normals, object and material, plus the analytic table, lights
//! and materials. Built once per scene in Rust; the CPU tracer and the GPU
//! path both consume it.

use glam::{Affine3A, Vec2, Vec3, Vec3A};

use super::light::{EnvironmentLight, RectLight};
use crate::assets::{AssetMesh, Finish, Material};
use crate::geometry::Aabb3;
use crate::scene::{RenderConfig, Scene, SceneError};

/// Per-triangle attributes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TriangleInfo {
    /// Index into [`World::objects`].
    pub object: u16,
    /// Index into [`World::materials`].
    pub material: u16,
}

/// Per-object data needed at a hit.
#[derive(Clone, Debug)]
pub struct WorldObject {
    /// Class id of the object.
    pub class_id: u8,
    /// Instance id written to instance images (object index + 1).
    pub instance_id: u16,
    /// World to object frame (textures are evaluated in the object frame).
    pub world_to_local: Affine3A,
}

/// A directional light in render form.
#[derive(Clone, Copy, Debug)]
pub struct DirectionalLight {
    /// Unit vector towards the light.
    pub direction: Vec3,
    /// Irradiance (linear RGB; 1 = a white surface facing it is white).
    pub irradiance: Vec3,
}

/// The render-ready scene.
#[derive(Clone, Debug)]
pub struct World {
    /// Triangle vertices, world coordinates.
    pub positions: Vec<[Vec3A; 3]>,
    /// Unit vertex normals per triangle, world coordinates.
    pub normals: Vec<[Vec3A; 3]>,
    /// Object and material of each triangle.
    pub info: Vec<TriangleInfo>,
    /// Per object.
    pub objects: Vec<WorldObject>,
    /// Material 0 is the table.
    pub materials: Vec<Material>,
    /// The gloss of each material (path integrator; Lambertian if unset).
    pub finishes: Vec<Finish>,
    /// Centre of the square table top (world x, y).
    pub table_center: Vec2,
    /// Half its side (metres).
    pub table_half_size: f32,
    /// Directional lights.
    pub lights: Vec<DirectionalLight>,
    /// Ambient light (linear RGB).
    pub ambient: Vec3,
    /// Colour of rays that leave the table.
    pub background: Vec3,
    /// Bounds of the object triangles (empty if there are none).
    pub bounds: Aabb3,
    /// Rectangular area lights (path integrator).
    pub area_lights: Vec<RectLight>,
    /// The environment (path integrator): the scene's, or a uniform one of
    /// the ambient radiance.
    pub environment: EnvironmentLight,
    /// Integrators, film and depth sensor.
    pub render: RenderConfig,
}

/// Material index of the table.
pub const TABLE_MATERIAL: u16 = 0;

impl World {
    /// Builds every object's asset and places it.
    pub fn build(scene: &Scene) -> Result<World, SceneError> {
        let meshes = scene
            .objects
            .iter()
            .map(|o| o.asset.build())
            .collect::<Result<Vec<_>, _>>()?;
        World::from_meshes(scene, &meshes)
    }

    /// Places already built assets (one per scene object, same order);
    /// fails only on an unreadable environment image.
    pub fn from_meshes(scene: &Scene, meshes: &[AssetMesh]) -> Result<World, SceneError> {
        assert_eq!(meshes.len(), scene.objects.len(), "one mesh per object");
        let environment = match &scene.environment {
            Some(e) => EnvironmentLight::from_scene(e)?,
            None => EnvironmentLight::uniform(Vec3::from(scene.ambient)),
        };
        let mut world = World {
            positions: Vec::new(),
            normals: Vec::new(),
            info: Vec::new(),
            objects: Vec::with_capacity(meshes.len()),
            materials: vec![scene.table.material.clone()],
            finishes: vec![scene.table.finish.unwrap_or(Finish::LAMBERTIAN)],
            table_center: scene.map.center().as_vec2(),
            table_half_size: (0.5 * scene.table.size_m) as f32,
            lights: scene
                .lights
                .iter()
                .map(|l| DirectionalLight {
                    direction: glam::DVec3::from(l.direction).normalize().as_vec3(),
                    irradiance: Vec3::from(l.irradiance),
                })
                .collect(),
            ambient: Vec3::from(scene.ambient),
            background: Vec3::from(scene.background_color),
            bounds: Aabb3::EMPTY,
            area_lights: scene.area_lights.iter().map(RectLight::new).collect(),
            environment,
            render: scene.render.clone(),
        };
        for (index, (object, asset)) in scene.objects.iter().zip(meshes).enumerate() {
            let local_to_world = Affine3A::from_rotation_translation(
                glam::Quat::from_rotation_z(object.yaw_rad as f32),
                glam::DVec3::from(object.position).as_vec3(),
            );
            let mut mesh = asset.mesh.clone();
            mesh.transform(&local_to_world);
            let material_base = world.materials.len() as u16;
            world.materials.extend(asset.materials.iter().cloned());
            world.finishes.extend(
                (0..asset.materials.len()).map(|m| object.finishes.get(m).copied().unwrap_or(Finish::LAMBERTIAN)),
            );
            for (t, slot) in mesh.triangles.iter().zip(&mesh.slots) {
                let p = t.map(|i| Vec3A::from(mesh.positions[i as usize]));
                let n = t.map(|i| Vec3A::from(mesh.normals[i as usize]));
                for v in &p {
                    world.bounds.grow(Vec3::from(*v));
                }
                world.positions.push(p);
                world.normals.push(n);
                world.info.push(TriangleInfo {
                    object: index as u16,
                    material: material_base + slot,
                });
            }
            world.objects.push(WorldObject {
                class_id: object.class_id,
                instance_id: Scene::instance_id(index),
                world_to_local: local_to_world.inverse(),
            });
        }
        Ok(world)
    }

    /// Triangles of the objects.
    pub fn triangle_count(&self) -> usize {
        self.positions.len()
    }

    /// Reorders triangles (e.g. into BVH leaf order): `new[i] = old[order[i]]`.
    pub fn permute(&mut self, order: &[u32]) {
        let pick = |v: &Vec<[Vec3A; 3]>| order.iter().map(|&i| v[i as usize]).collect::<Vec<_>>();
        self.positions = pick(&self.positions);
        self.normals = pick(&self.normals);
        self.info = order.iter().map(|&i| self.info[i as usize]).collect();
    }

    /// True if (x, y) lies on the table top.
    pub fn on_table(&self, x: f32, y: f32) -> bool {
        (x - self.table_center.x).abs() <= self.table_half_size
            && (y - self.table_center.y).abs() <= self.table_half_size
    }
}
