//! Scene and view sampling.

use glam::{DVec2, DVec3, dvec3};

use super::{AreaLight, Environment, Light, MapArea, SCENE_FORMAT_VERSION, Scene, SceneError, SceneObject, Table};
use super::{
    AreaLightsConfig, Background, CameraConfig, EnvironmentConfig, EnvironmentKind, LightsConfig, SceneSettings,
};
use crate::assets::material::{Palette, Texture, mix, rgb8};
use crate::assets::{AssetLibrary, Category, Finish, Material, SplitSelection};
use crate::colour::blackbody_rgb;
use crate::geometry::{Footprint, Pose};
use crate::random::Rng;

/// Position tries per object before another instance is drawn.
const POSITION_TRIES: usize = 200;
/// Instance draws per object slot before sampling gives up.
const INSTANCE_TRIES: usize = 8;

/// Samples the scene for `seed` from the instances of `selection`.
pub fn sample_scene(
    settings: &SceneSettings<'_>,
    library: &AssetLibrary,
    seed: u64,
    selection: SplitSelection,
) -> Result<Scene, SceneError> {
    let s = settings.layout;
    let half = 0.5 * s.map_size_m;
    let map = MapArea {
        x_min: s.map_center_m[0] - half,
        y_min: s.map_center_m[1] - half,
        size: s.map_size_m,
    };
    let mut rng = Rng::derived(seed, "scene", 0);
    let family = *rng.pick(&s.backgrounds);
    let table = Table {
        size_m: s.table_size_m,
        material: sample_table_material(&mut rng, family),
        finish: None,
    };
    let background_color = Palette::DarkGrey.sample(&mut rng);
    let (ambient, lights) = sample_lights(&mut rng, settings.lights);

    let pools: Vec<_> = Category::ALL.iter().map(|&c| library.pool(c, selection)).collect();
    let count = rng.range_inclusive(s.objects[0].into(), s.objects[1].into()) as usize;
    let mut objects: Vec<SceneObject> = Vec::with_capacity(count);
    let mut footprints: Vec<Footprint> = Vec::with_capacity(count);
    let mut object_materials: Vec<Vec<Material>> = Vec::with_capacity(count);
    for slot in 0..count {
        let mut placed = false;
        for _ in 0..INSTANCE_TRIES {
            // Uniform object id: a uniform category, then a uniform instance.
            let category_index = rng.below(3) as usize;
            let pool = &pools[category_index];
            if pool.is_empty() {
                return Err(SceneError::Placement(format!(
                    "split '{}' has no {} instances (assets.instances_per_category / split_fractions)",
                    selection.name(),
                    Category::ALL[category_index].name()
                )));
            }
            let instance = *rng.pick(pool);
            let built = instance.source.build()?;
            let b = built.mesh.bounds();
            let half_extent = DVec2::new(f64::from(b.size().x) * 0.5, f64::from(b.size().y) * 0.5);
            for _ in 0..POSITION_TRIES {
                let candidate = Footprint {
                    center: DVec2::new(
                        rng.uniform(map.x_min, map.x_min + map.size),
                        rng.uniform(map.y_min, map.y_max()),
                    ),
                    half: half_extent,
                    yaw_rad: rng.uniform(0.0, std::f64::consts::TAU),
                };
                if !candidate.inside(map.min(), map.max()) {
                    continue;
                }
                if footprints.iter().any(|f| f.overlaps(&candidate, s.placement_margin_m)) {
                    continue;
                }
                footprints.push(candidate);
                objects.push(SceneObject {
                    category: instance.category,
                    class_id: instance.category.class_id(),
                    instance: instance.id.clone(),
                    instance_split: Some(instance.split),
                    asset: instance.source.clone(),
                    position: [candidate.center.x, candidate.center.y, 0.0],
                    yaw_rad: candidate.yaw_rad,
                    footprint_half_m: [half_extent.x, half_extent.y],
                    finishes: Vec::new(),
                });
                object_materials.push(built.materials.clone());
                placed = true;
                break;
            }
            if placed {
                break;
            }
        }
        if !placed {
            return Err(SceneError::Placement(format!(
                "seed {seed}: could not place object {} of {count} without overlap inside the {:.3} m map; \
                 lower scene.objects or raise scene.map_size_m",
                slot + 1,
                map.size
            )));
        }
    }
    // What only the path integrator sees comes from streams of its own, so
    // the draws above (and every direct-lit scene) stay as they were.
    let mut table = table;
    if settings.render.path_traced() {
        let mut frng = Rng::derived(seed, "finish", 0);
        table.finish = Some(Finish::sample_for(
            &table.material.name,
            &table.material.albedo,
            &mut frng,
        ));
        for (i, (object, materials)) in objects.iter_mut().zip(&object_materials).enumerate() {
            let mut frng = Rng::derived(seed, "finish", i as u64 + 1);
            object.finishes = materials
                .iter()
                .map(|m| Finish::sample_for(&m.name, &m.albedo, &mut frng))
                .collect();
        }
    }
    let area_lights = sample_area_lights(seed, &map, &settings.lights.area);
    let environment = sample_environment(seed, &settings.lights.environment);
    Ok(Scene {
        format_version: SCENE_FORMAT_VERSION,
        seed,
        split: selection,
        map,
        table,
        background_color,
        ambient,
        lights,
        area_lights,
        environment,
        objects,
        camera: settings.camera.clone(),
        render: settings.render.clone(),
        trajectory: settings.trajectory.clone(),
        fusion: settings.fusion.clone(),
    })
}

fn sample_lights(rng: &mut Rng, l: &LightsConfig) -> ([f32; 3], Vec<Light>) {
    // A shared colour temperature: warm to cool white.
    let warmth = rng.uniform(-1.0, 1.0) as f32;
    let tint = [1.0 + 0.06 * warmth, 1.0, 1.0 - 0.08 * warmth];
    let ambient_level = rng.uniform(l.ambient[0], l.ambient[1]) as f32;
    let ambient = [ambient_level * 0.97, ambient_level, ambient_level * 1.04];
    let count = rng.range_inclusive(l.count[0].into(), l.count[1].into()).max(1);
    let lights = (0..count)
        .map(|_| {
            let elevation = rng.uniform(l.elevation_deg[0], l.elevation_deg[1]).to_radians();
            let azimuth = rng.uniform(0.0, std::f64::consts::TAU);
            let e = rng.uniform(l.intensity[0], l.intensity[1]) as f32;
            Light {
                direction: [
                    elevation.cos() * azimuth.cos(),
                    elevation.cos() * azimuth.sin(),
                    elevation.sin(),
                ],
                irradiance: tint.map(|t| t * e),
            }
        })
        .collect();
    (ambient, lights)
}

/// Area lights from their own stream: horizontal rectangles of random size,
/// height, position around the map centre and heading, coloured by a
/// colour temperature.
fn sample_area_lights(seed: u64, map: &MapArea, a: &AreaLightsConfig) -> Vec<AreaLight> {
    if a.count[1] == 0 {
        return Vec::new();
    }
    let mut rng = Rng::derived(seed, "area_lights", 0);
    let count = rng.range_inclusive(a.count[0].into(), a.count[1].into());
    let center = map.center();
    (0..count)
        .map(|_| {
            let (w, h) = (
                rng.uniform(a.size_m[0], a.size_m[1]),
                rng.uniform(a.size_m[0], a.size_m[1]),
            );
            let height = rng.uniform(a.height_m[0], a.height_m[1]);
            // Uniform over a disc of radius offset_m.
            let r = a.offset_m * rng.unit().sqrt();
            let phi = rng.uniform(0.0, std::f64::consts::TAU);
            let yaw = rng.uniform(0.0, std::f64::consts::PI);
            let level = rng.uniform(a.radiance[0], a.radiance[1]) as f32;
            let tint = blackbody_rgb(rng.uniform(a.temperature_k[0], a.temperature_k[1]));
            let (c, s) = (yaw.cos(), yaw.sin());
            AreaLight {
                center: [center.x + r * phi.cos(), center.y + r * phi.sin(), height],
                // half_u x half_v points down: the light faces the table.
                half_u: [0.5 * w * c, 0.5 * w * s, 0.0],
                half_v: [0.5 * h * s, -0.5 * h * c, 0.0],
                radiance: tint.map(|t| t * level),
            }
        })
        .collect()
}

/// The environment from its own stream: a sky-and-room gradient (a bright,
/// slightly blue zenith over a warm horizon and a dim floor) or a user's
/// image at a random heading.
fn sample_environment(seed: u64, e: &EnvironmentConfig) -> Option<Environment> {
    let mut rng = Rng::derived(seed, "environment", 0);
    let level = rng.uniform(e.intensity[0], e.intensity[1]) as f32;
    match e.kind {
        EnvironmentKind::None => None,
        EnvironmentKind::Gradient => {
            let warmth = rng.uniform_f32(-1.0, 1.0);
            let zenith_gain = rng.uniform_f32(1.2, 2.0);
            let ground_gain = rng.uniform_f32(0.15, 0.4);
            let horizon = [level * (1.0 + 0.08 * warmth), level, level * (1.0 - 0.1 * warmth)];
            Some(Environment::Gradient {
                zenith: [
                    level * zenith_gain * 0.9,
                    level * zenith_gain * 0.97,
                    level * zenith_gain * 1.1,
                ],
                horizon,
                ground: horizon.map(|v| v * ground_gain),
            })
        }
        EnvironmentKind::Image => Some(Environment::Image {
            path: e.image.clone().unwrap_or_default(),
            scale: level,
            rotation_rad: rng.uniform(0.0, std::f64::consts::TAU),
        }),
    }
}

/// A table texture of the given family; light and dark tables both occur.
fn sample_table_material(rng: &mut Rng, family: Background) -> Material {
    let any_palette = |rng: &mut Rng| {
        *rng.pick(&[
            Palette::Black,
            Palette::DarkGrey,
            Palette::Grey,
            Palette::Silver,
            Palette::White,
            Palette::Beige,
            Palette::Wood,
            Palette::Accent,
        ])
    };
    let albedo = match family {
        Background::Wood => {
            let light = Palette::Wood.sample(rng);
            let k = rng.uniform_f32(0.5, 0.8);
            Texture::Wood {
                color_light: light,
                color_dark: light.map(|v| v * k),
                ring_spacing_m: rng.uniform_f32(0.003, 0.012),
                distortion: rng.uniform_f32(0.5, 2.5),
                seed: (rng.next_u64() & 0xffff_ffff) as u32,
            }
        }
        Background::Noise => {
            let a = any_palette(rng).sample(rng);
            let b = if rng.chance(0.5) {
                a.map(|v| v * rng.uniform_f32(0.5, 0.85))
            } else {
                mix(a, any_palette(rng).sample(rng), 0.5)
            };
            Texture::Noise {
                color_a: a,
                color_b: b,
                scale_m: rng.uniform_f32(0.005, 0.08),
                octaves: rng.range_inclusive(1, 4) as u32,
            }
        }
        Background::Checker => {
            let a = any_palette(rng).sample(rng);
            let b = if rng.chance(0.5) {
                any_palette(rng).sample(rng)
            } else {
                a.map(|v| v * 0.7)
            };
            Texture::Checker {
                color_a: a,
                color_b: b,
                square_m: rng.uniform_f32(0.02, 0.15),
            }
        }
        Background::Plain => Texture::Plain {
            color: if rng.chance(0.5) {
                any_palette(rng).sample(rng)
            } else {
                rgb8(
                    rng.range_inclusive(20, 240) as u8,
                    rng.range_inclusive(20, 240) as u8,
                    rng.range_inclusive(20, 240) as u8,
                )
            },
        },
    };
    Material {
        name: "table".into(),
        albedo,
    }
}

/// Samples one view pose: height above the table, tilt from nadir, yaw,
/// and a look-at point on the table inside the map area.
pub fn view_pose(camera: &CameraConfig, map: &MapArea, rng: &mut Rng) -> Pose {
    let target = dvec3(
        rng.uniform(map.x_min, map.x_min + map.size),
        rng.uniform(map.y_min, map.y_max()),
        0.0,
    );
    let height = rng.uniform(camera.height_m[0], camera.height_m[1]);
    let tilt = rng.uniform(camera.tilt_deg[0], camera.tilt_deg[1]).to_radians();
    let yaw = rng.uniform(0.0, std::f64::consts::TAU);
    look_at_pose(target, height, tilt, yaw)
}

/// The camera at `height` above the table whose optical axis passes through
/// `target` at `tilt` from straight down, heading `yaw` (image x stays
/// horizontal: no roll).
pub fn look_at_pose(target: DVec3, height: f64, tilt: f64, yaw: f64) -> Pose {
    let heading = dvec3(yaw.cos(), yaw.sin(), 0.0);
    let forward = dvec3(tilt.sin() * heading.x, tilt.sin() * heading.y, -tilt.cos());
    let eye = target - forward * (height / tilt.cos());
    let right = DVec3::new(yaw.sin(), -yaw.cos(), 0.0);
    Pose::from_forward_right(eye, forward, right)
}

/// The first `count` random view poses of a scene (prefix-stable: view i
/// depends only on the scene seed and i).
pub fn view_poses(scene: &Scene, count: usize) -> Vec<Pose> {
    (0..count)
        .map(|i| {
            view_pose(
                &scene.camera,
                &scene.map,
                &mut Rng::derived(scene.seed, "view", i as u64),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assets::AssetsConfig;
    use crate::fusion::FusionConfig;
    use crate::scene::{RenderConfig, SceneLayoutConfig, TrajectoryConfig};

    /// Default sections, owned, to lend as [`SceneSettings`].
    #[derive(Default)]
    struct Sections {
        layout: SceneLayoutConfig,
        lights: LightsConfig,
        camera: CameraConfig,
        render: RenderConfig,
        trajectory: TrajectoryConfig,
        fusion: FusionConfig,
    }

    impl Sections {
        fn settings(&self) -> SceneSettings<'_> {
            SceneSettings {
                layout: &self.layout,
                lights: &self.lights,
                camera: &self.camera,
                render: &self.render,
                trajectory: &self.trajectory,
                fusion: &self.fusion,
            }
        }
    }

    #[test]
    fn look_at_pose_geometry() {
        let target = dvec3(0.1, -0.2, 0.0);
        let p = look_at_pose(target, 0.3, 30f64.to_radians(), 1.0);
        assert!((p.translation.z - 0.3).abs() < 1e-12);
        // The optical axis hits the target.
        let t = -p.translation.z / p.forward().z;
        assert!((p.translation + p.forward() * t - target).length() < 1e-12);
        assert!((p.forward().z + 30f64.to_radians().cos()).abs() < 1e-12);
        assert!(p.rotation.x_axis.z.abs() < 1e-12, "no roll");
        // Image up (-y) points away from the camera along the heading.
        let up = -p.rotation.y_axis;
        assert!(up.dot(dvec3(1f64.cos(), 1f64.sin(), 0.0)) > 0.0);
        assert!(p.check().is_ok());
        let nadir = look_at_pose(target, 0.2, 0.0, 0.3);
        assert!((nadir.forward() - dvec3(0.0, 0.0, -1.0)).length() < 1e-12);
    }

    #[test]
    fn scenes_are_reproducible_and_valid() {
        let config = Sections::default();
        let library = AssetLibrary::from_config(&AssetsConfig::default()).unwrap();
        let a = sample_scene(&config.settings(), &library, 5, SplitSelection::Test).unwrap();
        let b = sample_scene(&config.settings(), &library, 5, SplitSelection::Test).unwrap();
        assert_eq!(a, b);
        a.validate("test").unwrap();
        assert!((4..=8).contains(&a.objects.len()));
        for o in &a.objects {
            assert_eq!(o.instance_split, Some(crate::assets::Split::Test));
            assert!(o.footprint().inside(a.map.min(), a.map.max()));
        }
        for (i, x) in a.objects.iter().enumerate() {
            for y in &a.objects[i + 1..] {
                assert!(!x.footprint().overlaps(&y.footprint(), 0.0));
            }
        }
        let c = sample_scene(&config.settings(), &library, 6, SplitSelection::Test).unwrap();
        assert_ne!(a, c);
    }

    #[test]
    fn impossible_placement_is_an_error() {
        let mut config = Sections::default();
        config.layout.objects = [40, 40];
        config.layout.map_size_m = 0.5;
        let library = AssetLibrary::from_config(&AssetsConfig::default()).unwrap();
        let e = sample_scene(&config.settings(), &library, 1, SplitSelection::All)
            .unwrap_err()
            .to_string();
        assert!(e.contains("could not place"), "{e}");
    }
}
