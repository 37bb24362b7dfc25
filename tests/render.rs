//! Rendering core: each test compares the renderer against something
//! independent (analytic geometry, brute force, a second code path, the
//! file formats read back).

use std::path::Path;

use glam::{DVec3, Vec3A, dvec3};
use viewmap::assets::{AssetSource, Category, SplitSelection};
use viewmap::dataset::scene_folder;
use viewmap::geometry::{Grid, Intrinsics};
use viewmap::io::{exr, png};
use viewmap::render::bvh::TriangleEdges;
use viewmap::render::cpu::HIT_TABLE;
use viewmap::render::{CpuTracer, Traversal, World};
use viewmap::scene::Scene;

mod common;
use common::{bin, box_object, files_under};

fn base_scene(seed: u64) -> Scene {
    common::sample_default_scene(seed, SplitSelection::All)
}

fn assert_same_files_all(a: &Path, b: &Path) {
    common::assert_same_files(a, b, &[]);
}

/// Test 1: one axis-aligned box of known size and pose.
#[test]
fn analytic_box_view_and_height_map() {
    let mut scene = base_scene(3);
    let (bx, by, bz) = (0.12f32, 0.08f32, 0.045f32);
    let centre = [0.0501, -0.0302, 0.0];
    scene.objects = vec![box_object([bx, by, bz], centre, 0.0)];
    let tracer = CpuTracer::new(World::build(&scene).unwrap());

    // Nadir view 0.3 m above the box centre.
    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let cam_h = 0.3;
    let pose = viewmap::scene::look_at_pose(dvec3(centre[0], centre[1], 0.0), cam_h, 0.0, 0.7);
    let frame = tracer.render_view(&k, &pose, 1, 1, 0);
    let centre_px = 120 * 320 + 160;
    let expect = cam_h as f32 - bz;
    assert!(
        (frame.depth[centre_px] - expect).abs() < 1e-4,
        "depth {} vs {expect}",
        frame.depth[centre_px]
    );
    assert_eq!(frame.labels[centre_px], 2);
    assert_eq!(frame.instances[centre_px], 1);
    // A pixel at the image corner sees the table at depth = camera height.
    assert!((frame.depth[0] - cam_h as f32).abs() < 1e-4);
    assert_eq!((frame.labels[0], frame.instances[0]), (0, 0));

    // Height map: box height inside the footprint, 0 outside, to one cell.
    let grid = Grid::square(scene.map.x_min, scene.map.y_min, scene.map.size, 513);
    let map = tracer.render_heightmap(&grid, 1, 1);
    let (hx, hy) = (f64::from(bx) / 2.0, f64::from(by) / 2.0);
    let mut checked = 0;
    for r in 0..grid.rows {
        for c in 0..grid.cols {
            let (x, y) = (grid.x(c) - centre[0], grid.y(r) - centre[1]);
            let i = (r * grid.cols + c) as usize;
            let dist_out = (x.abs() - hx).max(y.abs() - hy); // > 0 outside
            if dist_out.abs() <= grid.cell {
                continue; // border cell
            }
            checked += 1;
            if dist_out < 0.0 {
                assert!(
                    (map.height[i] - bz).abs() < 1e-5,
                    "inside at ({r},{c}): {}",
                    map.height[i]
                );
                assert_eq!((map.labels[i], map.instances[i]), (2, 1));
            } else {
                assert_eq!(map.height[i], 0.0, "outside at ({r},{c})");
                assert_eq!((map.labels[i], map.instances[i]), (0, 0));
            }
        }
    }
    assert!(checked > 250_000);
}

/// The obvhs slab trap: grid-aligned vertical rays exactly on the max faces
/// of the scene's bounding box must still hit the geometry there.
#[test]
fn rays_on_the_bounding_box_max_faces_are_not_lost() {
    let mut scene = base_scene(4);
    // A box whose +x and +y faces lie exactly on grid vertices (cell 1/512 m).
    let cell = 1.0 / 512.0;
    let (x_min, y_min) = (scene.map.x_min, scene.map.y_min);
    let half = 64.0 * cell;
    let centre = [x_min + 256.0 * cell, y_min + 256.0 * cell, 0.0];
    scene.objects = vec![box_object(
        [(2.0 * half) as f32, (2.0 * half) as f32, 0.03],
        centre,
        0.0,
    )];
    scene.map.size = 512.0 * cell;
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let b = tracer.world.bounds;
    let grid = Grid::square(x_min, y_min, scene.map.size, 513);
    let dir = Vec3A::new(0.0, 0.0, -1.0);
    let mut on_face = 0;
    for r in 0..grid.rows {
        for c in 0..grid.cols {
            let (x, y) = (grid.x(c) as f32, grid.y(r) as f32);
            if x != b.max.x && y != b.max.y {
                continue;
            }
            if x < b.min.x || y < b.min.y || x > b.max.x || y > b.max.y {
                continue;
            }
            on_face += 1;
            let o = Vec3A::new(x, y, 0.5);
            let fast = tracer.closest(o, dir, f32::INFINITY);
            let slow = tracer.closest_brute_force(o, dir, f32::INFINITY);
            assert_eq!(fast.is_hit(), slow.is_hit());
            assert!(
                slow.triangle != HIT_TABLE,
                "the box top covers its own edge at ({x}, {y})"
            );
            assert!(fast.triangle != HIT_TABLE, "BVH lost the edge ray at ({x}, {y})");
            assert!((fast.t - slow.t).abs() < 1e-6);
        }
    }
    assert!(on_face >= 256, "{on_face} rays on the max faces");
}

/// Test 2: views and the height map agree where they see the same surface.
#[test]
fn views_back_project_onto_the_height_map() {
    let scene = base_scene(11);
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let grid = Grid::square(scene.map.x_min, scene.map.y_min, scene.map.size, 1025);
    let map = tracer.render_heightmap(&grid, 1, 1);
    let k = Intrinsics::from_fov(320, 240, 60.0, 45.0);
    let poses = viewmap::scene::view_poses(&scene, 6);
    // Vertices within 2 cells of a height jump > 2 mm are excluded.
    let (rows, cols) = (grid.rows as i64, grid.cols as i64);
    let jump = |r: i64, c: i64| -> bool {
        let h0 = map.height[(r * cols + c) as usize];
        for dr in -2..=2 {
            for dc in -2..=2 {
                let (rr, cc) = (r + dr, c + dc);
                if rr < 0 || cc < 0 || rr >= rows || cc >= cols {
                    continue;
                }
                if (map.height[(rr * cols + cc) as usize] - h0).abs() > 0.002 {
                    return true;
                }
            }
        }
        false
    };
    let (mut points, mut top, mut agree) = (0usize, 0usize, 0usize);
    for (i, pose) in poses.iter().enumerate() {
        let frame = tracer.render_view(&k, pose, 1, 1, i as u32);
        for v in 0..240u32 {
            for u in 0..320u32 {
                let px = (v * 320 + u) as usize;
                let d = frame.depth[px];
                if !d.is_finite() {
                    continue;
                }
                let p_cam = k.ray_direction(f64::from(u), f64::from(v)) * f64::from(d);
                let p: DVec3 = pose.camera_to_world(p_cam);
                let Some((r, c)) = grid.nearest(p.x, p.y) else { continue };
                if jump(i64::from(r), i64::from(c)) {
                    continue;
                }
                points += 1;
                let vi = (r * grid.cols + c) as usize;
                let h = f64::from(map.height[vi]);
                assert!(
                    p.z <= h + 0.003,
                    "view {i} pixel ({u},{v}) is {:.4} m above the height map",
                    p.z - h
                );
                if (p.z - h).abs() < 0.002 {
                    top += 1;
                    if frame.labels[px] == map.labels[vi] {
                        agree += 1;
                    }
                }
            }
        }
    }
    assert!(points > 100_000, "{points} points compared");
    assert!(
        top as f64 > 0.9 * points as f64,
        "only {top} of {points} points on the top surface"
    );
    let rate = agree as f64 / top as f64;
    eprintln!("cross-consistency: {points} points, {top} on the top surface, label agreement {rate:.5}");
    assert!(rate >= 0.99, "label agreement {rate:.4}");
}

/// Test 3: BVH traversal equals brute force, bit for bit (the canonical
/// closest-hit rule), for the binary and the 4-wide traversal.
#[test]
fn bvh_matches_brute_force() {
    let mut scene = base_scene(21);
    scene.objects.truncate(3);
    let tracer = CpuTracer::new(World::build(&scene).unwrap());
    let mut binary = CpuTracer::new(World::build(&scene).unwrap());
    binary.set_traversal(Traversal::Binary);
    assert!(tracer.world.triangle_count() > 500);
    let mut rng = viewmap::random::Rng::new(99);
    let b = tracer.world.bounds;
    let edges: Vec<TriangleEdges> = tracer.world.positions.iter().map(TriangleEdges::new).collect();
    let mut hits = 0;
    let n = 20_000;
    for i in 0..n {
        // Rays from above and from the side towards random points near the objects.
        let target = Vec3A::new(
            rng.uniform_f32(b.min.x - 0.02, b.max.x + 0.02),
            rng.uniform_f32(b.min.y - 0.02, b.max.y + 0.02),
            rng.uniform_f32(0.0, b.max.z + 0.01),
        );
        let origin = if i % 2 == 0 {
            target
                + Vec3A::new(
                    rng.uniform_f32(-0.3, 0.3),
                    rng.uniform_f32(-0.3, 0.3),
                    rng.uniform_f32(0.1, 0.5),
                )
        } else {
            target
                + Vec3A::new(
                    rng.uniform_f32(-0.5, 0.5),
                    rng.uniform_f32(-0.5, 0.5),
                    rng.uniform_f32(-0.001, 0.05),
                )
        };
        let dir = (target - origin).normalize();
        let fast = tracer.closest(origin, dir, f32::INFINITY);
        let slow = tracer.closest_brute_force(origin, dir, f32::INFINITY);
        assert_eq!(fast, slow, "ray {i}");
        assert_eq!(binary.closest(origin, dir, f32::INFINITY), slow, "ray {i}, binary");
        hits += usize::from(fast.is_hit());
        let any = edges
            .iter()
            .any(|e| e.intersect(origin, dir, f32::INFINITY).is_finite());
        assert_eq!(tracer.occluded(origin, dir), any, "ray {i}: any-hit");
        assert_eq!(binary.occluded(origin, dir), any, "ray {i}: any-hit, binary");
    }
    assert!(hits > n / 2);
}

/// Whole renders (a view at 2 spp and a height map) are the same bytes
/// whichever traversal traces them: binary single rays (the reference),
/// 4-wide single rays, 8-ray packets (the default).
#[test]
fn traversals_render_the_same_bytes() {
    let scene = base_scene(23);
    let k = Intrinsics::from_fov(160, 120, 60.0, 45.0);
    let pose = viewmap::scene::view_poses(&scene, 1)[0];
    let grid = Grid::square(scene.map.x_min, scene.map.y_min, scene.map.size, 257);
    let render = |t: Traversal| {
        let mut tracer = CpuTracer::new(World::build(&scene).unwrap());
        tracer.set_traversal(t);
        (
            tracer.render_view(&k, &pose, 2, 7, 0),
            tracer.render_heightmap(&grid, 2, 7),
        )
    };
    let (view, map) = render(Traversal::Binary);
    assert!(
        view.labels.iter().filter(|&&l| l > 1 && l != 255).count() > 100,
        "objects in view"
    );
    for t in [Traversal::Wide4, Traversal::Packet8] {
        let (v, m) = render(t);
        assert_eq!(v.rgb, view.rgb, "{t:?}");
        assert_eq!(v.labels, view.labels, "{t:?}");
        assert_eq!(v.instances, view.instances, "{t:?}");
        assert!(
            v.depth.iter().zip(&view.depth).all(|(a, b)| a.to_bits() == b.to_bits()),
            "{t:?}"
        );
        assert_eq!(m.rgb, map.rgb, "{t:?}");
        assert_eq!(m.labels, map.labels, "{t:?}");
        assert!(
            m.height
                .iter()
                .zip(&map.height)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{t:?}"
        );
    }
}

/// Test 4: same seed, byte-identical files, whatever the thread count;
/// `render --scene scene.json` reproduces the folder bit for bit.
#[test]
fn renders_are_byte_identical_across_threads_and_from_scene_json() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |threads: &str, out: &Path, extra: &[&str]| {
        let st = bin()
            .env("RAYON_NUM_THREADS", threads)
            .args(["render", "--out"])
            .arg(out)
            .args(["--views", "3", "--width", "160", "--height", "120"])
            .args(extra)
            .output()
            .unwrap();
        assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    };
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    run("1", &a, &["--seed", "42", "--split", "test"]);
    run("2", &b, &["--seed", "42", "--split", "test"]);
    assert_same_files_all(&a, &b);
    let kinds: Vec<String> = files_under(&a)
        .iter()
        .map(|p| {
            p.extension()
                .map(|e| e.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    assert!(a.join("SHA256SUMS").exists() && a.join("stats.json").exists());
    for ext in ["png", "exr", "json", "tum", "ply"] {
        assert!(kinds.iter().any(|k| k == ext), "no .{ext} file written");
    }
    let scene_json = a.join("scene.json");
    run("2", &c, &["--scene", scene_json.to_str().unwrap()]);
    assert_same_files_all(&a, &c);
}

/// Test 5: formats round-trip (EXR channel, PNG scales, JSON schema).
#[test]
fn files_follow_the_data_contract() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let st = bin()
        .args(["render", "--seed", "7", "--views", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(st.status.success());

    let cameras = scene_folder::CamerasFile::read(&out.join("cameras.json")).unwrap();
    assert_eq!(cameras.frames.len(), 2);
    let k = cameras.intrinsics;
    assert_eq!((k.width, k.height), (320, 240));
    assert!((k.fx - 277.128).abs() < 1e-3 && (k.cx - 159.5).abs() < 1e-12);
    let views = out.join("views");
    let frame = scene_folder::read_view(&views, 1, &k, cameras.poses()[1]).unwrap();

    // The EXR has one channel named Y; the PNG holds millimetres.
    let exr_bytes = std::fs::read(views.join("000001_depth.exr")).unwrap();
    assert!(exr_bytes.windows(2).any(|w| w == b"Y\0"), "channel Y in the header");
    let (_, _, mm) = png::read_gray16(&views.join("000001_depth.png")).unwrap();
    let mut compared = 0;
    for (d, m) in frame.depth.iter().zip(&mm) {
        if d.is_finite() {
            assert!((f32::from(*m) / 1000.0 - d).abs() <= 0.0005 + 1e-6);
            compared += 1;
        } else {
            assert_eq!(*m, 0);
        }
    }
    assert!(compared > 70_000);
    assert!(frame.labels.iter().all(|&l| l < 4 || l == 255));

    // Height map: EXR metres, PNG tenths of a millimetre, meta.json grid.
    let (meta, map) = scene_folder::read_heightmap(&out.join("heightmap")).unwrap();
    assert_eq!((meta.rows, meta.cols, meta.format_version), (1025, 1025, 1));
    // The class table lists the four classes and 255 (no label).
    assert!((meta.cell - 0.001).abs() < 1e-12 && meta.classes.len() == 5);
    assert_eq!(meta.classes[4].id, 255);
    let (_, _, hp) = png::read_gray16(&out.join("heightmap/height.png")).unwrap();
    for (h, p) in map.height.iter().zip(&hp) {
        assert!((f32::from(*p) / 10_000.0 - h).abs() <= 0.00005 + 1e-7);
    }
    let (w, h, values) = exr::read_y(&out.join("heightmap/height.exr")).unwrap();
    assert_eq!((w, h, values.len()), (1025, 1025, 1025 * 1025));

    // JSON schema fields.
    for f in ["scene.json", "cameras.json", "heightmap/meta.json"] {
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join(f)).unwrap()).unwrap();
        assert_eq!(v["format_version"], 1, "{f}");
    }
    let scene: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("scene.json")).unwrap()).unwrap();
    assert!(
        scene["objects"]
            .as_array()
            .unwrap()
            .iter()
            .all(|o| o["asset"]["source"] == "procedural")
    );
    // The TUM trajectory holds the same poses.
    let tum = viewmap::io::tum::read(&out.join("trajectory.tum")).unwrap();
    for ((_, a), b) in tum.iter().zip(cameras.poses()) {
        assert!(a.max_abs_diff(&b) < 1e-6);
    }
    // The PLY has the table quad plus every object triangle.
    let (verts, faces) = viewmap::io::ply::read(&out.join("scene.ply")).unwrap();
    let world = World::build(&viewmap::dataset::load_scene(&out.join("scene.json")).unwrap()).unwrap();
    assert_eq!(faces.len(), world.triangle_count() + 2);
    assert_eq!(verts.len(), world.triangle_count() * 3 + 4);
}

fn assert_fails(args: &[&str], needles: &[&str]) -> String {
    let out = bin().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "expected failure for {args:?}");
    assert_eq!(out.status.code(), Some(1), "clean error exit, not a panic: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "stderr lacks {n:?}: {stderr}");
    }
    stderr
}

/// Test 6: bad input gets a clear error and leaves nothing behind.
#[test]
fn bad_input_is_refused_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let out = t.join("out");
    let out_s = out.to_str().unwrap();
    let write = |name: &str, text: &str| {
        let p = t.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let cases: Vec<(String, Vec<&str>)> = vec![
        (write("syntax.toml", "[camera\nwidth = 3"), vec!["syntax.toml"]),
        (
            write("unknown.toml", "[camera]\nwidht = 320\n"),
            vec!["unknown.toml", "widht"],
        ),
        (
            write("negative.toml", "[scene]\nmap_size_m = -1.0\n"),
            vec!["negative.toml", "scene.map_size_m"],
        ),
        (
            write("zero.toml", "[render]\nheightmap_resolution = 0\n"),
            vec!["zero.toml", "render.heightmap_resolution"],
        ),
        (
            write("tilt.toml", "[camera]\ntilt_deg = [0.0, 95.0]\n"),
            vec!["tilt.toml", "camera.tilt_deg"],
        ),
        (
            write("type.toml", "[render]\nview_spp = \"many\"\n"),
            vec!["type.toml", "view_spp"],
        ),
    ];
    for (file, needles) in &cases {
        assert_fails(&["render", "--config", file, "--out", out_s], needles);
        assert!(!out.exists(), "no output for {file}");
    }

    // Malformed scene.json: bad JSON, unknown key, out-of-range value.
    let good = t.join("good");
    let st = bin()
        .args(["render", "--views", "1", "--out"])
        .arg(&good)
        .output()
        .unwrap();
    assert!(st.status.success());
    let scene_text = std::fs::read_to_string(good.join("scene.json")).unwrap();
    let bad_json = write("bad.json", &scene_text[..scene_text.len() / 2]);
    assert_fails(&["render", "--scene", &bad_json, "--out", out_s], &["bad.json"]);
    let unknown = write(
        "unknown.json",
        &scene_text.replacen("\"seed\"", "\"colour\": 1, \"seed\"", 1),
    );
    assert_fails(
        &["render", "--scene", &unknown, "--out", out_s],
        &["unknown.json", "colour"],
    );
    let mut v: serde_json::Value = serde_json::from_str(&scene_text).unwrap();
    v["camera"]["tilt_deg"] = serde_json::json!([0.0, 120.0]);
    let tilt = write("tilt.json", &v.to_string());
    assert_fails(
        &["render", "--scene", &tilt, "--out", out_s],
        &["tilt.json", "camera.tilt_deg"],
    );
    let mut v: serde_json::Value = serde_json::from_str(&scene_text).unwrap();
    v["map"]["size"] = serde_json::json!(-2.0);
    let neg = write("neg.json", &v.to_string());
    assert_fails(&["render", "--scene", &neg, "--out", out_s], &["neg.json", "map.size"]);
    assert!(!out.exists());

    // User meshes: missing, corrupt, NaN vertices.
    let meshes = t.join("meshes");
    std::fs::create_dir(&meshes).unwrap();
    let folder_config = |dir: &Path| {
        write(
            "folder.toml",
            &format!(
                "[assets]\nkeyboard = {{ source = \"folder\", path = \"{}\" }}\n",
                dir.display()
            ),
        )
    };
    let cfg = folder_config(&t.join("does_not_exist"));
    assert_fails(&["render", "--config", &cfg, "--out", out_s], &["does_not_exist"]);
    std::fs::write(meshes.join("broken.obj"), "v 0 0 0\nv 1 0 0\nf 1 2 9\n").unwrap();
    let cfg = folder_config(&meshes);
    assert_fails(
        &["render", "--config", &cfg, "--out", out_s, "--seed", "1"],
        &["broken.obj"],
    );
    std::fs::remove_file(meshes.join("broken.obj")).unwrap();
    std::fs::write(meshes.join("nan.obj"), "v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n").unwrap();
    assert_fails(
        &["render", "--config", &cfg, "--out", out_s, "--seed", "1"],
        &["nan.obj", "non-finite"],
    );
    std::fs::remove_file(meshes.join("nan.obj")).unwrap();
    std::fs::write(meshes.join("corrupt.glb"), b"glTF\x02\x00\x00\x00garbage").unwrap();
    assert_fails(
        &["render", "--config", &cfg, "--out", out_s, "--seed", "1"],
        &["corrupt.glb"],
    );
    assert!(!out.exists());
    // Nothing half-written anywhere in the temp folder.
    for e in std::fs::read_dir(t).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.contains("partial"), "left behind: {name}");
    }
    // An existing folder that is not a render is not replaced.
    let precious = t.join("precious");
    std::fs::create_dir(&precious).unwrap();
    std::fs::write(precious.join("thesis.tex"), "x").unwrap();
    assert_fails(&["render", "--out", precious.to_str().unwrap()], &["--force"]);
    assert!(precious.join("thesis.tex").exists());
}

/// User meshes load: OBJ with MTL colours and glTF with base colour, both
/// normalised onto the table at the category's size.
#[test]
fn obj_and_gltf_meshes_load_and_render() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(dir.join("cube.mtl"), "newmtl red\nKd 0.8 0.1 0.1\n").unwrap();
    let mut obj = String::from("mtllib cube.mtl\nusemtl red\n");
    for z in [0.0, 1.0] {
        for (x, y) in [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (0.0, 1.0)] {
            obj += &format!("v {x} {y} {z}\n");
        }
    }
    obj += "f 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n";
    std::fs::write(dir.join("cube.obj"), obj).unwrap();
    // A glTF triangle (y-up) with an embedded buffer.
    let positions: [f32; 9] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.2, -1.0];
    let bytes: Vec<u8> = positions.iter().flat_map(|v| v.to_le_bytes()).collect();
    let b64 = base64_encode(&bytes);
    let gltf = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"material":0}}]}}],
        "materials":[{{"pbrMetallicRoughness":{{"baseColorFactor":[0.1,0.7,0.2,1.0]}}}}],
        "buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{b64}"}}],
        "bufferViews":[{{"buffer":0,"byteLength":36}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,-1],"max":[1,0.2,0]}}]}}"#
    );
    std::fs::write(dir.join("tri.gltf"), gltf).unwrap();

    let (mesh, materials) =
        viewmap::assets::load_mesh_file(&dir.join("cube.obj"), viewmap::assets::MeshFormat::Obj).unwrap();
    assert_eq!(mesh.triangle_count(), 10);
    assert!(materials.iter().any(|m| m.mean_color() == [0.8, 0.1, 0.1]));
    let source = AssetSource::Mesh {
        path: dir.join("cube.obj"),
        format: viewmap::assets::MeshFormat::Obj,
        up: viewmap::assets::UpAxis::Z,
        size_m: 0.3,
        sha256: viewmap::assets::file_sha256(&dir.join("cube.obj")).unwrap(),
    };
    let built = source.build().unwrap();
    let b = built.mesh.bounds();
    assert!((b.size().x - 0.3).abs() < 1e-5 && (b.size().y - 0.15).abs() < 1e-5 && (b.size().z - 0.15).abs() < 1e-5);
    assert!(b.min.z.abs() < 1e-7 && b.center().x.abs() < 1e-6);

    let gl = AssetSource::Mesh {
        path: dir.join("tri.gltf"),
        format: viewmap::assets::MeshFormat::Gltf,
        up: viewmap::assets::UpAxis::Y,
        size_m: 0.2,
        sha256: String::new(),
    };
    let built = gl.build().unwrap();
    let b = built.mesh.bounds();
    // y-up: the triangle's 0.2 "height" becomes z; its -z extent becomes +y.
    assert!(
        (b.size().x - 0.2).abs() < 1e-5 && (b.size().y - 0.2).abs() < 1e-5,
        "{:?}",
        b.size()
    );
    assert!((b.size().z - 0.04).abs() < 1e-5);
    assert_eq!(built.materials[0].mean_color(), [0.1, 0.7, 0.2]);

    // A whole render with a folder of user keyboards.
    let kb = dir.join("keyboards");
    std::fs::create_dir(&kb).unwrap();
    std::fs::copy(dir.join("cube.obj"), kb.join("cube.obj")).unwrap();
    std::fs::copy(dir.join("cube.mtl"), kb.join("cube.mtl")).unwrap();
    let cfg = dir.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "[assets]\nkeyboard = {{ source = \"folder\", path = \"{}\" }}\n",
            kb.display()
        ),
    )
    .unwrap();
    let out = dir.join("out");
    let st = bin()
        .args(["render", "--views", "1", "--seed", "5", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let scene = viewmap::dataset::load_scene(&out.join("scene.json")).unwrap();
    for o in scene.objects.iter().filter(|o| o.category == Category::Keyboard) {
        assert!(matches!(o.asset, AssetSource::Mesh { .. }));
    }
}

fn base64_encode(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(T[((n >> (18 - 6 * i)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// heightmap/meta.json describes its own mapping: read as plain JSON (no
/// viewmap types), its `xy_from_row_col` affine puts every vertex of the
/// rendered height.exr where the renderer saw it — the box's top inside
/// the box's footprint, the table outside — and it says "vertex" and lists
/// class 255.
#[test]
fn heightmap_meta_maps_row_col_to_world_as_rendered() {
    let tmp = tempfile::tempdir().unwrap();
    let mut scene = base_scene(5);
    let (bx, by, bz) = (0.16f32, 0.06f32, 0.03f32);
    let centre = [0.21, -0.17, 0.0];
    scene.objects = vec![box_object([bx, by, bz], centre, 0.0)];
    scene.render.heightmap_resolution = 257;
    scene.render.crop_size = [64, 48];
    let scene_json = tmp.path().join("scene.json");
    viewmap::io::json::write(&scene_json, &scene).unwrap();
    let out = tmp.path().join("out");
    let o = bin()
        .args(["render", "--views", "1", "--crops", "1", "--no-previews", "--scene"])
        .arg(&scene_json)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("heightmap/meta.json")).unwrap()).unwrap();
    assert_eq!(meta["registration"], "vertex");
    assert_eq!(meta["units"], "metre");
    let classes = meta["classes"].as_array().unwrap();
    assert!(
        classes.iter().any(|c| c["id"] == 255 && c["name"] == "no_label"),
        "{classes:?}"
    );
    let a: Vec<Vec<f64>> = serde_json::from_value(meta["xy_from_row_col"].clone()).unwrap();
    let (w, h, height) = exr::read_y(&out.join("heightmap/height.exr")).unwrap();
    let cell = meta["cell"].as_f64().unwrap();
    let (hx, hy) = (f64::from(bx) / 2.0, f64::from(by) / 2.0);
    let (mut inside, mut outside) = (0, 0);
    for r in 0..h as usize {
        for c in 0..w as usize {
            let (rf, cf) = (r as f64, c as f64);
            let x = a[0][0] * rf + a[0][1] * cf + a[0][2];
            let y = a[1][0] * rf + a[1][1] * cf + a[1][2];
            let dist_out = ((x - centre[0]).abs() - hx).max((y - centre[1]).abs() - hy);
            if dist_out.abs() <= cell {
                continue;
            }
            let z = height[r * w as usize + c];
            if dist_out < 0.0 {
                assert!(
                    (z - bz).abs() < 1e-5,
                    "({r}, {c}) -> ({x:.4}, {y:.4}) is on the box but has height {z}"
                );
                inside += 1;
            } else {
                assert_eq!(z, 0.0, "({r}, {c}) -> ({x:.4}, {y:.4}) is off the box");
                outside += 1;
            }
        }
    }
    assert!(inside > 400 && outside > 50_000, "{inside} {outside}");
}
