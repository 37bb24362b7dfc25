//! The path integrator and the depth sensor models against independent
//! references: a white furnace, Lambert's closed-form irradiance of a
//! polygonal light, agreement of the light-sampling strategies, a second
//! trace from the projector, the disparity quantisation, thread-count
//! determinism, and the byte-identity of the defaults.

use glam::{DVec3, Vec3, Vec3A, dvec3};
use viewmap::assets::{AssetSource, Finish, Material, SplitSelection};
use viewmap::geometry::{Intrinsics, Pose};
use viewmap::render::integrator::LightStrategy;
use viewmap::render::{CpuTracer, Frame, World, sensor};
use viewmap::scene::{AreaLight, DepthSensor, Integrator, Scene, StereoConfig, StructuredLightConfig, TofConfig};

mod common;
use common::box_object;

fn base_scene(seed: u64) -> Scene {
    let mut scene = common::sample_default_scene(seed, SplitSelection::All);
    scene.render.integrator = Integrator::Path;
    scene
}

fn white_box(size: [f32; 3], position: [f64; 3], yaw: f64) -> viewmap::scene::SceneObject {
    let mut o = box_object(size, position, yaw);
    o.asset = AssetSource::Box {
        size_m: size,
        material: Material::plain("white", [1.0, 1.0, 1.0]),
    };
    o
}

fn nadir(target: DVec3, height: f64) -> Pose {
    viewmap::scene::look_at_pose(target, height, 0.0, 0.3)
}

#[test]
fn white_furnace_a_white_lambertian_box_under_a_uniform_sky_shows_the_sky() {
    let mut scene = base_scene(3);
    scene.objects = vec![white_box([0.1, 0.08, 0.05], [0.0, 0.0, 0.0], 0.4)];
    scene.ambient = [0.5, 0.5, 0.5];
    scene.environment = None;
    scene.render.max_bounces = 8;
    let mut world = World::build(&scene).unwrap();
    // No table and no directional lights: the box alone in the environment.
    world.table_half_size = -1.0;
    world.lights.clear();
    let tracer = CpuTracer::new(world);
    let k = Intrinsics::from_fov(40, 30, 40.0, 30.0);
    let pose = viewmap::scene::look_at_pose(dvec3(0.0, 0.0, 0.02), 0.25, 0.5, 0.2);
    let frame = tracer.render_view(&k, &pose, 1, 1, 0);
    let box_pixels = frame.labels.iter().filter(|&&l| l == 2).count();
    assert!(box_pixels > 300, "the box fills much of the view ({box_pixels} pixels)");
    let radiance = tracer.view_radiance(&k, &pose, 64, 5, LightStrategy::Mis);
    let mut worst = 0.0f32;
    let mut sum = 0.0f64;
    for (v, &label) in radiance.iter().zip(&frame.labels) {
        if label == 2 {
            worst = worst.max((v.y - 0.5).abs());
            sum += f64::from(v.y);
        }
    }
    let mean = sum / box_pixels as f64;
    assert!((mean - 0.5).abs() < 0.003, "mean radiance {mean}, expected 0.5");
    assert!(worst < 0.05, "worst pixel off by {worst}");
}

/// Irradiance at `p` (normal +z) from a Lambertian polygon of radiance
/// `l`: Lambert's formula, E = L/2 sum_i angle_i (n . unit(r_i x r_i+1)).
fn lambert_irradiance(p: DVec3, corners: &[DVec3; 4], l: f64) -> f64 {
    let r: Vec<DVec3> = corners.iter().map(|c| (*c - p).normalize()).collect();
    let mut sum = 0.0;
    for i in 0..4 {
        let (a, b) = (r[i], r[(i + 1) % 4]);
        let angle = a.dot(b).clamp(-1.0, 1.0).acos();
        sum += angle * a.cross(b).normalize().z;
    }
    0.5 * l * sum.abs()
}

fn area_lit_table(finish: Option<Finish>) -> (CpuTracer, AreaLight) {
    let mut scene = base_scene(4);
    scene.objects.clear();
    scene.lights.clear();
    scene.ambient = [0.0; 3];
    scene.environment = None;
    scene.render.max_bounces = 1;
    scene.table.material = Material::plain("grey", [0.5, 0.5, 0.5]);
    scene.table.finish = finish;
    let light = AreaLight {
        center: [0.05, -0.03, 0.5],
        half_u: [0.15, 0.05, 0.0],
        half_v: [0.05, -0.15, 0.0],
        radiance: [4.0, 4.0, 4.0],
    };
    scene.area_lights = vec![light.clone()];
    (CpuTracer::new(World::build(&scene).unwrap()), light)
}

#[test]
fn a_lambertian_table_under_a_rectangle_matches_lamberts_formula_with_every_strategy() {
    let (tracer, light) = area_lit_table(None);
    let (c, u, v) = (
        DVec3::from(light.center),
        DVec3::from(light.half_u),
        DVec3::from(light.half_v),
    );
    let corners = [c - u - v, c + u - v, c + u + v, c - u + v];
    let k = Intrinsics::from_fov(16, 12, 30.0, 22.5);
    let pose = nadir(dvec3(0.1, 0.0, 0.0), 0.3);
    let frame = tracer.render_view(&k, &pose, 1, 1, 0);
    let cam = viewmap::render::camera::PerspectiveCamera::new(&k, &pose);
    let exact: Vec<f64> = (0..k.pixel_count())
        .map(|i| {
            let dir = cam.direction((i % 16) as f32, (i / 16) as f32);
            let p = cam.origin + dir * frame.depth[i];
            let p = dvec3(f64::from(p.x), f64::from(p.y), 0.0);
            0.5 / std::f64::consts::PI * lambert_irradiance(p, &corners, 4.0)
        })
        .collect();
    for (strategy, spp, pixel_tol, mean_tol) in [
        // Tolerances are about 5 standard errors of these sample counts.
        (LightStrategy::Mis, 1024, 0.03, 0.004),
        (LightStrategy::LightOnly, 1024, 0.03, 0.004),
        (LightStrategy::BsdfOnly, 8192, 0.1, 0.01),
    ] {
        let radiance = tracer.view_radiance(&k, &pose, spp, 9, strategy);
        let mut rel_sum = 0.0;
        for (v, e) in radiance.iter().zip(&exact) {
            let rel = (f64::from(v.y) - e) / e;
            assert!(rel.abs() < pixel_tol, "{strategy:?}: {} vs {e}", v.y);
            rel_sum += rel;
        }
        let mean = rel_sum / exact.len() as f64;
        assert!(mean.abs() < mean_tol, "{strategy:?}: mean relative error {mean}");
    }
}

#[test]
fn the_three_strategies_agree_on_a_glossy_table() {
    let (tracer, _) = area_lit_table(Some(Finish {
        roughness: 0.35,
        metalness: 0.0,
        specular: 0.04,
    }));
    let k = Intrinsics::from_fov(16, 12, 40.0, 30.0);
    let pose = viewmap::scene::look_at_pose(dvec3(0.1, 0.0, 0.0), 0.3, 0.5, 1.0);
    let mean = |strategy, spp| {
        let r = tracer.view_radiance(&k, &pose, spp, 11, strategy);
        r.iter().map(|v| f64::from(v.y)).sum::<f64>() / r.len() as f64
    };
    let mis = mean(LightStrategy::Mis, 512);
    let light = mean(LightStrategy::LightOnly, 512);
    let bsdf = mean(LightStrategy::BsdfOnly, 4096);
    assert!(mis > 0.0);
    assert!((light - mis).abs() < 0.02 * mis, "light-only {light} vs MIS {mis}");
    assert!((bsdf - mis).abs() < 0.04 * mis, "BSDF-only {bsdf} vs MIS {mis}");
}

#[test]
fn path_traced_views_are_the_same_at_any_thread_count_and_keep_the_ground_truth() {
    let mut scene = base_scene(7);
    let direct = CpuTracer::new(
        World::build(&{
            let mut s = scene.clone();
            s.render.integrator = Integrator::Direct;
            s
        })
        .unwrap(),
    );
    scene.render.depth_sensor = DepthSensor::StructuredLight;
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let k = Intrinsics::from_fov(64, 48, 60.0, 45.0);
    let pose = viewmap::scene::look_at_pose(dvec3(0.05, 0.02, 0.0), 0.3, 0.4, 0.8);
    let render = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut f = tracer.render_view(&k, &pose, 4, 3, 2);
            sensor::measure(&tracer, &mut f, 3, 2);
            f
        })
    };
    let one = render(1);
    let two = render(2);
    assert!(one.rgb == two.rgb, "RGB differs between 1 and 2 threads");
    assert!(
        one.depth
            .iter()
            .zip(&two.depth)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "sensor depth differs between 1 and 2 threads"
    );
    // Labels, instances and the exact depth are the direct render's.
    let reference = direct.render_view(&k, &pose, 4, 3, 2);
    assert!(one.labels == reference.labels && one.instances == reference.instances);
    let exact = one.ideal_depth.as_ref().expect("the sensor keeps the exact depth");
    assert!(
        exact
            .iter()
            .zip(&reference.depth)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    assert_ne!(one.rgb, reference.rgb, "path-traced RGB differs from direct RGB");
}

/// A box on the table seen from above with a wide baseline, and a sensor
/// without noise.
fn sensor_scene(sensor: DepthSensor, config: StructuredLightConfig) -> (CpuTracer, Frame) {
    let mut scene = base_scene(5);
    scene.render.integrator = Integrator::Direct;
    scene.objects = vec![box_object([0.12, 0.1, 0.06], [0.0, 0.0, 0.0], 0.3)];
    scene.render.depth_sensor = sensor;
    scene.render.structured_light = config;
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let k = Intrinsics::from_fov(160, 120, 60.0, 45.0);
    let pose = viewmap::scene::look_at_pose(dvec3(0.02, 0.0, 0.0), 0.3, 0.2, 0.0);
    let frame = tracer.render_view(&k, &pose, 1, 1, 0);
    (tracer, frame)
}

fn noiseless() -> StructuredLightConfig {
    StructuredLightConfig {
        baseline_m: 0.08,
        min_range_m: 0.0,
        max_range_m: 100.0,
        disparity_noise_px: 0.0,
        lateral_noise_px: 0.0,
        angle_noise_m: 0.0,
        max_incidence_deg: 90.0,
        edge_dropout: 0.0,
        ..StructuredLightConfig::default()
    }
}

#[test]
fn structured_light_holes_are_where_the_projector_cannot_see() {
    let (tracer, mut frame) = sensor_scene(DepthSensor::StructuredLight, noiseless());
    sensor::measure(&tracer, &mut frame, 1, 0);
    let exact = frame.ideal_depth.clone().unwrap();
    let cam = viewmap::render::camera::PerspectiveCamera::new(&frame.intrinsics, &frame.pose);
    let projector = cam.origin + cam.rotation * Vec3A::new(0.08, 0.0, 0.0);
    let w = frame.intrinsics.width as usize;
    let blocked_from_projector = |point: Vec3A| {
        let to = point - projector;
        let distance = to.length();
        let hit = tracer.closest(projector, to / distance, f32::INFINITY);
        (distance - hit.t, hit)
    };
    let (mut holes, mut checked, mut grazing) = (0, 0, 0);
    for (i, &z) in exact.iter().enumerate() {
        if !z.is_finite() {
            continue;
        }
        let point = cam.origin + cam.direction((i % w) as f32, (i / w) as f32) * z;
        // The independent check: a ray from the projector to the point.
        let (gap, _) = blocked_from_projector(point);
        let expect_hole = if gap.abs() < 2e-3 {
            false // the projector's ray ends at the point
        } else if gap > 2e-3 {
            true // it is blocked on the way
        } else {
            continue;
        };
        checked += 1;
        holes += usize::from(expect_hole);
        if frame.depth[i].is_nan() != expect_hole {
            // Only a ray that grazes an edge may disagree: moving the
            // point by a millimetre must flip the projector's answer.
            let flips = [Vec3A::X, -Vec3A::X, Vec3A::Y, -Vec3A::Y]
                .iter()
                .any(|d| (blocked_from_projector(point + *d * 1e-3).0 > 2e-3) != expect_hole);
            assert!(
                flips,
                "pixel {i}: hole {} but the projector's ray says {expect_hole} (gap {gap} m)",
                frame.depth[i].is_nan()
            );
            grazing += 1;
        }
    }
    assert!(grazing * 1000 <= checked, "{grazing} of {checked} pixels graze an edge");
    assert!(holes > 200, "the box casts a projector shadow ({holes} holes)");
    assert!(
        checked > exact.len() * 9 / 10,
        "{checked} of {} pixels decided",
        exact.len()
    );
}

#[test]
fn structured_light_depth_comes_in_disparity_steps() {
    let config = StructuredLightConfig {
        disparity_step_px: 0.25,
        ..noiseless()
    };
    let (tracer, mut frame) = sensor_scene(DepthSensor::StructuredLight, config);
    sensor::measure(&tracer, &mut frame, 1, 0);
    let exact = frame.ideal_depth.clone().unwrap();
    let fb = frame.intrinsics.fx * 0.08;
    let mut valid = 0;
    for (&m, &z) in frame.depth.iter().zip(&exact) {
        if !m.is_finite() {
            continue;
        }
        valid += 1;
        let steps = fb / f64::from(m) / 0.25;
        assert!(
            (steps - steps.round()).abs() < 1e-3,
            "disparity {} px is not a step",
            steps * 0.25
        );
        // The error is at most half a step, which grows with z^2.
        let bound = f64::from(z).powi(2) / fb * 0.125 * 1.001 + 1e-6;
        assert!((f64::from(m) - f64::from(z)).abs() <= bound, "{m} vs {z}");
    }
    assert!(valid > 10_000);
}

#[test]
fn structured_light_noise_grows_with_distance_squared() {
    let config = StructuredLightConfig {
        disparity_noise_px: 0.5,
        disparity_step_px: 1e-3,
        ..noiseless()
    };
    let (tracer, mut frame) = sensor_scene(DepthSensor::StructuredLight, config);
    sensor::measure(&tracer, &mut frame, 1, 0);
    let exact = frame.ideal_depth.clone().unwrap();
    let fb = frame.intrinsics.fx * 0.08;
    // Normalised residuals (m - z) / (z^2 / fb * sigma_d) are ~ N(0, 1).
    let r: Vec<f64> = frame
        .depth
        .iter()
        .zip(&exact)
        .filter(|(m, _)| m.is_finite())
        .map(|(&m, &z)| (f64::from(m) - f64::from(z)) / (f64::from(z).powi(2) / fb * 0.5))
        .collect();
    let mean = r.iter().sum::<f64>() / r.len() as f64;
    let var = r.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / r.len() as f64;
    assert!(
        mean.abs() < 0.05 && (var.sqrt() - 1.0).abs() < 0.05,
        "mean {mean}, sd {}",
        var.sqrt()
    );
}

#[test]
fn time_of_flight_loses_dark_surfaces_and_keeps_bright_ones() {
    let mut scene = base_scene(5);
    scene.render.integrator = Integrator::Direct;
    let mut dark = box_object([0.12, 0.1, 0.06], [0.0, 0.0, 0.0], 0.3);
    dark.asset = AssetSource::Box {
        size_m: [0.12, 0.1, 0.06],
        material: Material::plain("black", [0.004, 0.004, 0.004]),
    };
    scene.objects = vec![dark];
    scene.table.material = Material::plain("white", [0.8, 0.8, 0.8]);
    scene.render.depth_sensor = DepthSensor::Tof;
    scene.render.tof = TofConfig {
        lateral_noise_px: 0.0,
        ..TofConfig::default()
    };
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let k = Intrinsics::from_fov(160, 120, 60.0, 45.0);
    let pose = nadir(dvec3(0.0, 0.0, 0.0), 0.35);
    let mut frame = tracer.render_view(&k, &pose, 1, 1, 0);
    sensor::measure(&tracer, &mut frame, 1, 0);
    let exact = frame.ideal_depth.clone().unwrap();
    let (mut box_valid, mut box_all, mut table_valid, mut table_all) = (0, 0, 0, 0);
    let mut residuals = Vec::new();
    for ((&label, &measured), &z) in frame.labels.iter().zip(&frame.depth).zip(&exact) {
        if label == 2 {
            box_all += 1;
            box_valid += usize::from(measured.is_finite());
        } else if label == 0 {
            table_all += 1;
            if measured.is_finite() {
                table_valid += 1;
                residuals.push(f64::from(measured - z));
            }
        }
    }
    assert!(
        box_all > 1000 && box_valid == 0,
        "{box_valid} of {box_all} dark pixels measured"
    );
    assert_eq!(table_valid, table_all, "every bright table pixel is measured");
    // The white table at 0.35-0.43 m: sigma_r = 1 mm + 1e-3 r^2 / (0.8 cos),
    // 1.15 mm straight down to 1.28 mm in the corners, about 1.1 mm in z.
    let sd = (residuals.iter().map(|v| v * v).sum::<f64>() / residuals.len() as f64).sqrt();
    assert!((0.0009..0.0014).contains(&sd), "ToF noise sd {sd}");
}

#[test]
fn the_defaults_add_nothing_to_scene_files() {
    let scene = common::sample_default_scene(1, SplitSelection::All);
    let json = serde_json::to_string(&scene).unwrap();
    for key in [
        "integrator",
        "max_bounces",
        "film",
        "depth_sensor",
        "structured_light",
        "tof",
        "area_lights",
        "environment",
        "finish",
    ] {
        assert!(!json.contains(key), "scene.json of a default scene mentions {key}");
    }
    let config = viewmap::config::Config::default();
    let toml = toml::to_string(&config).unwrap();
    assert!(!toml.contains("integrator") && !toml.contains("lights.area"), "{toml}");
    // A path-traced scene carries its finishes and lights, and reads back.
    let mut config = viewmap::config::Config::from_toml(
        "[render]\nintegrator = \"path\"\n[lights.area]\ncount = [1, 1]\n[lights.environment]\nkind = \"gradient\"\n",
        "test.toml",
    )
    .unwrap();
    config.assets.instances_per_category = 8;
    let library = viewmap::assets::AssetLibrary::from_config(&config.assets).unwrap();
    let scene = viewmap::scene::sample_scene(&config.scene_settings(), &library, 1, SplitSelection::All).unwrap();
    assert!(scene.table.finish.is_some() && scene.objects.iter().all(|o| !o.finishes.is_empty()));
    assert_eq!(scene.area_lights.len(), 1);
    let back: Scene = serde_json::from_str(&serde_json::to_string(&scene).unwrap()).unwrap();
    assert_eq!(back.area_lights.len(), 1);
    assert_eq!(back.environment.is_some(), scene.environment.is_some());
    assert_eq!(back.table.finish, scene.table.finish);
    back.validate("scene.json").unwrap();
    // The path-only keys sample from their own streams: objects, poses and
    // table are those of the direct-lit scene of the same seed.
    let mut direct = config.clone();
    direct.render.integrator = Integrator::Direct;
    direct.lights = viewmap::config::Config::default().lights;
    let plain = viewmap::scene::sample_scene(&direct.scene_settings(), &library, 1, SplitSelection::All).unwrap();
    assert_eq!(plain.table.material, scene.table.material);
    assert_eq!(plain.lights, scene.lights);
    assert_eq!(plain.objects.len(), scene.objects.len());
    for (a, b) in plain.objects.iter().zip(&scene.objects) {
        assert_eq!(
            (a.position, a.yaw_rad, &a.instance),
            (b.position, b.yaw_rad, &b.instance)
        );
    }
}

#[test]
fn lights_for_the_path_integrator_need_it_and_images_must_exist() {
    let e = viewmap::config::Config::from_toml("[lights.area]\ncount = [1, 2]\n", "x.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.toml") && e.contains("integrator"), "{e}");
    // A path-traced height map alone is enough for them.
    viewmap::config::Config::from_toml(
        "[render]\nheightmap_integrator = \"path\"\n[lights.area]\ncount = [1, 2]\n",
        "x.toml",
    )
    .unwrap();
    let e = viewmap::config::Config::from_toml(
        "[render]\nintegrator = \"path\"\n[lights.environment]\nkind = \"image\"\nimage = \"/nonexistent/sky.exr\"\n",
        "y.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("/nonexistent/sky.exr"), "{e}");
    let e = viewmap::config::Config::from_toml("[render.film]\ntone_curve = \"filmic\"\n", "z.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("render.film"), "{e}");
}

#[test]
fn an_environment_image_lights_the_scene_and_bad_images_are_named() {
    let dir = std::env::temp_dir().join(format!("viewmap-env-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("sky.exr");
    // A uniform image: the table then sees radiance albedo x L (white furnace
    // of a plane: the table blocks the lower half, which is what it sees).
    let (w, h) = (16u32, 8u32);
    viewmap::io::exr::write_rgb(&path, w, h, &vec![[0.4, 0.4, 0.4]; (w * h) as usize]).unwrap();
    let mut scene = base_scene(6);
    scene.objects.clear();
    scene.lights.clear();
    scene.render.max_bounces = 2;
    scene.table.material = Material::plain("grey", [0.5, 0.5, 0.5]);
    scene.environment = Some(viewmap::scene::Environment::Image {
        path: path.display().to_string(),
        scale: 1.0,
        rotation_rad: 0.3,
    });
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let k = Intrinsics::from_fov(8, 6, 30.0, 22.5);
    let r = tracer.view_radiance(&k, &nadir(dvec3(0.0, 0.0, 0.0), 0.3), 256, 2, LightStrategy::Mis);
    let mean = r.iter().map(|v| v.y).sum::<f32>() / r.len() as f32;
    assert!((mean - 0.2).abs() < 0.004, "{mean}");
    assert!(r.iter().all(|v| (*v - Vec3::splat(0.2)).abs().max_element() < 0.03));
    // A corrupt file names itself.
    std::fs::write(&path, b"not an exr").unwrap();
    let e = World::build(&scene).unwrap_err().to_string();
    assert!(e.contains("sky.exr"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The box scene of the structured-light tests at 240x180, measured by the
/// active-stereo sensor with `config`.
fn stereo_frame(config: StereoConfig, objects: bool) -> (CpuTracer, Frame) {
    let mut scene = base_scene(5);
    scene.render.integrator = Integrator::Direct;
    scene.objects = if objects {
        vec![box_object([0.12, 0.1, 0.06], [0.0, 0.0, 0.0], 0.3)]
    } else {
        Vec::new()
    };
    if !objects {
        scene.table.material = Material::plain("grey", [0.5, 0.5, 0.5]);
    }
    scene.render.depth_sensor = DepthSensor::Stereo;
    scene.render.stereo = config;
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let k = Intrinsics::from_fov(240, 180, 60.0, 45.0);
    let pose = viewmap::scene::look_at_pose(dvec3(0.02, 0.0, 0.0), 0.3, 0.2, 0.0);
    let mut frame = tracer.render_view(&k, &pose, 1, 1, 0);
    sensor::measure(&tracer, &mut frame, 1, 0);
    (tracer, frame)
}

#[test]
fn stereo_matches_exact_depth_where_both_imagers_see_and_drops_what_the_right_one_cannot() {
    let config = StereoConfig {
        baseline_m: 0.05,
        ..StereoConfig::default()
    };
    let (tracer, frame) = stereo_frame(config.clone(), true);
    let exact = frame.ideal_depth.clone().unwrap();
    let k = frame.intrinsics;
    let cam = viewmap::render::camera::PerspectiveCamera::new(&k, &frame.pose);
    let right = cam.origin + cam.rotation * Vec3A::new(0.05, 0.0, 0.0);
    let w = k.width as usize;
    let fb = (k.fx * 0.05) as f32;
    let margin = (config.window_px / 2) as usize;
    let (mut seen, mut seen_valid, mut hidden, mut hidden_holes) = (0, 0, 0, 0);
    let mut errors = Vec::new();
    for (i, &z) in exact.iter().enumerate() {
        let (x, y) = (i % w, i / w);
        if !z.is_finite() || y < margin || y + margin >= k.height as usize || x + margin >= w {
            continue;
        }
        let point = cam.origin + cam.direction(x as f32, y as f32) * z;
        // The independent check: does the right imager's ray reach the point?
        let to = point - right;
        let distance = to.length();
        let gap = distance - tracer.closest(right, to / distance, f32::INFINITY).t;
        // ... and is it inside the right image (x_r = x - fb / z)?
        let inside = x as f32 - fb / z >= margin as f32;
        let measured = frame.depth[i];
        if gap > 2e-3 {
            hidden += 1;
            hidden_holes += usize::from(measured.is_nan());
        } else if gap.abs() < 1e-3 && inside {
            seen += 1;
            if measured.is_finite() {
                seen_valid += 1;
                errors.push((measured - z).abs());
                // Depth comes in disparity steps.
                let steps = fb / measured / config.disparity_step_px as f32;
                assert!((steps - steps.round()).abs() < 2e-2, "pixel {i}: {steps} steps");
            }
        }
    }
    errors.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let median = errors[errors.len() / 2];
    let p95 = errors[errors.len() * 95 / 100];
    eprintln!(
        "stereo: {seen_valid} of {seen} seen pixels valid, median error {:.2} mm, 95th percentile {:.2} mm; {hidden_holes} of {hidden} hidden pixels are holes",
        median * 1e3,
        p95 * 1e3
    );
    assert!(seen > 25_000 && hidden > 500, "{seen} seen, {hidden} hidden");
    assert!(
        seen_valid * 100 >= seen * 85,
        "only {seen_valid} of {seen} seen pixels valid"
    );
    assert!(median < 2e-3 && p95 < 1e-2, "median {median} m, p95 {p95} m");
    assert!(
        hidden_holes * 100 >= hidden * 70,
        "only {hidden_holes} of {hidden} hidden pixels are holes"
    );
}

#[test]
fn stereo_needs_the_projector_on_a_plain_table_and_is_the_same_on_one_thread() {
    let valid = |power: f64| {
        let config = StereoConfig {
            projector_power: power,
            ..StereoConfig::default()
        };
        let (_, frame) = stereo_frame(config, false);
        frame.depth.iter().filter(|d| d.is_finite()).count() as f64 / frame.depth.len() as f64
    };
    let (lit, dark) = (valid(StereoConfig::default().projector_power), valid(0.0));
    // The same bits on one thread as on the default pool.
    let (_, many) = stereo_frame(StereoConfig::default(), true);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let (_, one) = pool.install(|| stereo_frame(StereoConfig::default(), true));
    assert!(
        many.depth
            .iter()
            .zip(&one.depth)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    assert!(many.depth.iter().filter(|d| d.is_finite()).count() > many.depth.len() / 2);
    eprintln!(
        "plain table: {:.1} % valid with the projector, {:.1} % without",
        lit * 100.0,
        dark * 100.0
    );
    assert!(lit > 0.8, "{lit}");
    assert!(dark < 0.05, "{dark}");
}
