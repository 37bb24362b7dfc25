//! Our tracer against Embree on the same rays: `tools/embree/compare.sh`
//! runs this and the C harness in `tools/embree/` alternately.
//!
//! `cargo bench --bench tracer_rays -- dump DIR [--subdivide N]` writes a
//! held-out scene's triangles (the table as two more) and its rays: the
//! primary rays of a 1025² height map and six 320x240 views, in 4x4 tiles
//! (so 16 consecutive rays make one coherent packet), and one shadow ray
//! per light for every hit that faces it, as our renderer casts them.
//! `--subdivide N` splits every triangle into 4^N (the same surfaces, a
//! ShapeNet-sized mesh count).
//!
//! `cargo bench --bench tracer_rays -- trace DIR [--binary | --wide |
//! --sixteen] [--reps N]` traces those rays with our CPU tracer (closest hits, then
//! shadow any-hits, rayon over tiles; by default as 8-ray packets, each
//! half of a 4x4 tile or eight consecutive shadow rays; `--sixteen`: 16-ray
//! packets, a whole tile or sixteen shadow rays, where the CPU has
//! AVX-512F, as the renderer does there) and
//! prints milliseconds (the best of `--reps N` passes, 5 by default), rays
//! per second and hit counts; it rebuilds the scene from the same seed
//! rather than reading the triangles.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3A;
use rayon::prelude::*;
use viewmap::assets::{AssetLibrary, SplitSelection};
use viewmap::config::Config;
use viewmap::geometry::{Grid, Intrinsics};
use viewmap::render::bvh::TriangleEdges;
use viewmap::render::bvh4::Bvh4;
use viewmap::render::camera::{OrthoCamera, PerspectiveCamera};
use viewmap::render::packet::{self, LANES, Packet, RayLanes};
use viewmap::render::packet16;
use viewmap::render::shade::SHADOW_EPSILON_M;
use viewmap::render::{CpuTracer, Traversal, World};
use viewmap::scene::{sample_scene, view_poses};

/// The held-out scene traced (a test-split scene of the default config).
const SCENE_SEED: u64 = 11;
const TILE: usize = 4;

fn world(subdivide: u32) -> (viewmap::scene::Scene, World) {
    let config = Config::default();
    let library = AssetLibrary::from_config(&config.assets).expect("asset library");
    let scene = sample_scene(&config.scene_settings(), &library, SCENE_SEED, SplitSelection::Test).expect("scene");
    let mut world = World::build(&scene).expect("world");
    for _ in 0..subdivide {
        let mut positions = Vec::with_capacity(world.positions.len() * 4);
        let mut normals = Vec::with_capacity(world.positions.len() * 4);
        let mut info = Vec::with_capacity(world.positions.len() * 4);
        for ((p, n), i) in world.positions.iter().zip(&world.normals).zip(&world.info) {
            let mid = |a: usize, b: usize, v: &[Vec3A; 3]| (v[a] + v[b]) * 0.5;
            let (pm, nm) = (
                [mid(0, 1, p), mid(1, 2, p), mid(2, 0, p)],
                [mid(0, 1, n), mid(1, 2, n), mid(2, 0, n)],
            );
            for (tp, tn) in [
                ([p[0], pm[0], pm[2]], [n[0], nm[0], nm[2]]),
                ([pm[0], p[1], pm[1]], [nm[0], n[1], nm[1]]),
                ([pm[2], pm[1], p[2]], [nm[2], nm[1], n[2]]),
                ([pm[0], pm[1], pm[2]], [nm[0], nm[1], nm[2]]),
            ] {
                positions.push(tp);
                normals.push(tn);
                info.push(*i);
            }
        }
        world.positions = positions;
        world.normals = normals;
        world.info = info;
    }
    (scene, world)
}

/// Primary rays in 4x4 tiles: the height map's, then each view's.
fn primary_rays(scene: &viewmap::scene::Scene, world: &World) -> Vec<[Vec3A; 2]> {
    let mut rays = Vec::new();
    let mut tiles = |w: usize, h: usize, ray: &dyn Fn(usize, usize) -> [Vec3A; 2]| {
        for ty in (0..h).step_by(TILE) {
            for tx in (0..w).step_by(TILE) {
                for y in ty..(ty + TILE).min(h) {
                    for x in tx..(tx + TILE).min(w) {
                        rays.push(ray(x, y));
                    }
                }
            }
        }
    };
    let grid = Grid::square(scene.map.x_min, scene.map.y_min, scene.map.size, 1025);
    let ortho = OrthoCamera {
        grid,
        z_top: world.bounds.max.z.max(0.0) + 0.01,
    };
    tiles(1025, 1025, &|c, r| {
        [ortho.origin(r as f64, c as f64), OrthoCamera::DIRECTION]
    });
    let k = Intrinsics::from_fov(320, 240, scene.camera.hfov_deg, scene.camera.vfov_deg);
    for pose in view_poses(scene, 6) {
        let cam = PerspectiveCamera::new(&k, &pose);
        tiles(320, 240, &|c, r| [cam.origin, cam.direction(c as f32, r as f32)]);
    }
    rays
}

fn write_f32s(path: &Path, values: impl Iterator<Item = f32>) {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    for v in values {
        out.write_all(&v.to_le_bytes()).expect("write");
    }
}

fn read_rays(path: &Path) -> Vec<[Vec3A; 2]> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let f: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    f.chunks_exact(6)
        .map(|r| [Vec3A::new(r[0], r[1], r[2]), Vec3A::new(r[3], r[4], r[5])])
        .collect()
}

fn dump(dir: &Path, subdivide: u32) {
    std::fs::create_dir_all(dir).expect("create dir");
    let (scene, world) = world(subdivide);
    let (c, h) = (world.table_center, world.table_half_size);
    let table = [
        [
            Vec3A::new(c.x - h, c.y - h, 0.0),
            Vec3A::new(c.x + h, c.y - h, 0.0),
            Vec3A::new(c.x + h, c.y + h, 0.0),
        ],
        [
            Vec3A::new(c.x - h, c.y - h, 0.0),
            Vec3A::new(c.x + h, c.y + h, 0.0),
            Vec3A::new(c.x - h, c.y + h, 0.0),
        ],
    ];
    let tris: Vec<[Vec3A; 3]> = world.positions.iter().copied().chain(table).collect();
    write_f32s(
        &dir.join("triangles.f32"),
        tris.iter().flatten().flat_map(|v| v.to_array()),
    );
    let primary = primary_rays(&scene, &world);
    let lights: Vec<Vec3A> = world.lights.iter().map(|l| Vec3A::from(l.direction)).collect();
    let tracer = CpuTracer::new(world);
    let shadow: Vec<[Vec3A; 2]> = primary
        .par_iter()
        .flat_map_iter(|&[o, d]| {
            let hit = tracer.closest(o, d, f32::INFINITY);
            let surface = tracer.surface(o, d, hit);
            let lights = &lights;
            surface.into_iter().flat_map(move |s| {
                let s = s.surface;
                let origin = s.position + s.geometric_normal * SHADOW_EPSILON_M;
                lights
                    .iter()
                    .filter(move |l| s.shading_normal.dot(**l) > 0.0 && s.geometric_normal.dot(**l) > 0.0)
                    .map(move |&l| [origin, l])
            })
        })
        .collect();
    for (name, rays) in [("primary.f32", &primary), ("shadow.f32", &shadow)] {
        write_f32s(&dir.join(name), rays.iter().flatten().flat_map(|v| v.to_array()));
    }
    println!(
        "{}: {} triangles (+2 table), {} primary rays, {} shadow rays",
        dir.display(),
        tris.len() - 2,
        primary.len(),
        shadow.len()
    );
}

/// Primary rays as 8-ray packets; the table first, analytic, as the
/// renderer's packets test it (`CpuTracer::table_hits`). Returns the rays
/// that hit something.
#[inline(always)]
fn primary_packets<const AVX: bool>(
    tracer: &CpuTracer,
    wide: &Bvh4,
    tris: &[TriangleEdges],
    rays: &[[Vec3A; 2]],
) -> usize {
    // A plain loop, not an iterator chain: the chain's closures would not
    // inherit the caller's AVX2 build.
    let mut hits = 0;
    for r in rays.chunks(LANES) {
        // SAFETY: `AVX` only from `primary_dispatch`'s AVX2 path.
        let p = unsafe { packet_of::<AVX>(r) };
        // The table first, as the renderer's packets test it.
        // SAFETY: as above.
        let (table, limit) = unsafe { tracer.table_hits::<AVX>(&p) };
        // SAFETY: as above.
        let (_, tri) = unsafe { packet::closest::<AVX>(wide, tris, &p, limit) };
        hits += (0..r.len())
            .filter(|&i| tri[i] != u32::MAX || table & (1 << i) != 0)
            .count();
    }
    hits
}

/// Primary rays as 16-ray packets (a 4x4 tile, two 8-ray halves) through
/// `packet16::closest16` (AVX-512F); the table as in `primary_packets`.
///
/// # Safety
/// The CPU must have AVX-512F, AVX2 and SSE4.1.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,sse4.1,avx512f")]
unsafe fn primary_packets16(tracer: &CpuTracer, wide: &Bvh4, tris: &[TriangleEdges], rays: &[[Vec3A; 2]]) -> usize {
    let mut hits = 0;
    for r in rays.chunks(2 * LANES) {
        let (lo, hi) = r.split_at(r.len().min(LANES));
        // SAFETY: the CPU has AVX2 (the caller's promise).
        let (p_lo, p_hi) = unsafe { (packet_of::<true>(lo), packet_of::<true>(hi)) };
        // The table first, as the renderer's packets test it.
        // SAFETY: as above.
        let ((t_lo, l_lo), (t_hi, l_hi)) =
            unsafe { (tracer.table_hits::<true>(&p_lo), tracer.table_hits::<true>(&p_hi)) };
        let table = t_lo | (t_hi << LANES);
        // SAFETY: the CPU has AVX-512F (the caller's promise).
        let [(_, tri_lo), (_, tri_hi)] = unsafe { packet16::closest16(wide, tris, &p_lo, &p_hi, l_lo, l_hi) };
        hits += (0..r.len())
            .filter(|&i| {
                let tri = if i < LANES { tri_lo[i] } else { tri_hi[i - LANES] };
                tri != u32::MAX || table & (1 << i) != 0
            })
            .count();
    }
    hits
}

/// Shadow rays as 16-ray packets (two of eight consecutive rays) through
/// `packet16::any_hit16`; returns the rays blocked.
///
/// # Safety
/// The CPU must have AVX-512F, AVX2 and SSE4.1.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,sse4.1,avx512f")]
unsafe fn shadow_packets16(wide: &Bvh4, tris: &[TriangleEdges], rays: &[[Vec3A; 2]]) -> usize {
    let mut blocked = 0;
    for r in rays.chunks(2 * LANES) {
        let (lo, hi) = r.split_at(r.len().min(LANES));
        // SAFETY: the CPU has AVX2 (the caller's promise).
        let (p_lo, p_hi) = unsafe { (packet_of::<true>(lo), packet_of::<true>(hi)) };
        // SAFETY: the CPU has AVX-512F (the caller's promise).
        let [a, b] = unsafe { packet16::any_hit16(wide, tris, &p_lo, &p_hi, f32::INFINITY) };
        blocked += (a.count_ones() + b.count_ones()) as usize;
    }
    blocked
}

/// A packet of up to eight rays, built as the renderer builds its packets
/// (`Packet::from_lanes`).
///
/// # Safety
/// With `AVX`, the CPU must have AVX2.
#[inline(always)]
unsafe fn packet_of<const AVX: bool>(r: &[[Vec3A; 2]]) -> Packet {
    let mut lanes = RayLanes {
        o: [[0.0; LANES]; 3],
        d: [[0.0; LANES]; 3],
    };
    for (i, [o, d]) in r.iter().enumerate() {
        for a in 0..3 {
            lanes.o[a][i] = o[a];
            lanes.d[a][i] = d[a];
        }
    }
    // SAFETY: passed on from the caller.
    unsafe { Packet::from_lanes::<AVX>((1u32 << r.len()) - 1, &lanes) }
}

/// Shadow rays as 8-ray packets; returns the rays blocked.
#[inline(always)]
fn shadow_packets<const AVX: bool>(wide: &Bvh4, tris: &[TriangleEdges], rays: &[[Vec3A; 2]]) -> usize {
    let mut blocked = 0;
    for r in rays.chunks(LANES) {
        // SAFETY: `AVX` only from `shadow_dispatch`'s AVX2 path.
        let p = unsafe { packet_of::<AVX>(r) };
        // SAFETY: as above.
        blocked += unsafe { packet::any_hit::<AVX>(wide, tris, &p, f32::INFINITY) }.count_ones() as usize;
    }
    blocked
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return is_x86_feature_detected!("avx2") && is_x86_feature_detected!("sse4.1");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// `primary_packets` compiled for AVX2 + SSE4.1 where the CPU has them, as
/// the renderer's row loops are (`CpuTracer::view_row_avx2`).
fn primary_dispatch(tracer: &CpuTracer, wide: &Bvh4, tris: &[TriangleEdges], rays: &[[Vec3A; 2]]) -> usize {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        #[target_feature(enable = "avx2,sse4.1")]
        unsafe fn run(tracer: &CpuTracer, wide: &Bvh4, tris: &[TriangleEdges], rays: &[[Vec3A; 2]]) -> usize {
            primary_packets::<true>(tracer, wide, tris, rays)
        }
        // SAFETY: the CPU has the features (checked above).
        return unsafe { run(tracer, wide, tris, rays) };
    }
    primary_packets::<false>(tracer, wide, tris, rays)
}

/// `shadow_packets`, dispatched as `primary_dispatch`.
fn shadow_dispatch(wide: &Bvh4, tris: &[TriangleEdges], rays: &[[Vec3A; 2]]) -> usize {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        #[target_feature(enable = "avx2,sse4.1")]
        unsafe fn run(wide: &Bvh4, tris: &[TriangleEdges], rays: &[[Vec3A; 2]]) -> usize {
            shadow_packets::<true>(wide, tris, rays)
        }
        // SAFETY: the CPU has the features (checked above).
        return unsafe { run(wide, tris, rays) };
    }
    shadow_packets::<false>(wide, tris, rays)
}

/// `trace`'s primary rays: one ray at a time, 8-ray packets, or with
/// `sixteen` (and AVX-512F) 16-ray packets.
fn primary_hits(tracer: &CpuTracer, packets: bool, sixteen: bool, c: &[[Vec3A; 2]]) -> usize {
    let (wide, tris) = (tracer.wide_bvh(), tracer.triangle_edges());
    if !packets {
        return c
            .iter()
            .filter(|[o, d]| tracer.closest(*o, *d, f32::INFINITY).is_hit())
            .count();
    }
    #[cfg(target_arch = "x86_64")]
    if sixteen {
        // SAFETY: `trace` asks for sixteen only where AVX-512F, AVX2 and
        // SSE4.1 are present.
        return unsafe { primary_packets16(tracer, wide, tris, c) };
    }
    let _ = sixteen;
    primary_dispatch(tracer, wide, tris, c)
}

fn trace(dir: &Path, subdivide: u32, traversal: Traversal, sixteen: bool, reps: usize) {
    let sixteen = sixteen && traversal == Traversal::Packet8 && has_avx2() && packet16::available();
    let (_, world) = world(subdivide);
    let mut tracer = CpuTracer::new(world);
    tracer.set_traversal(traversal);
    let (wide, tris) = (tracer.wide_bvh(), tracer.triangle_edges());
    let packets = traversal == Traversal::Packet8;
    let primary = read_rays(&dir.join("primary.f32"));
    let shadow = read_rays(&dir.join("shadow.f32"));
    let tile = TILE * TILE;
    let mut best = (f64::INFINITY, f64::INFINITY);
    let (mut hits, mut blocked) = (0, 0);
    for _ in 0..reps {
        let t0 = Instant::now();
        hits = primary
            .par_chunks(tile * 16)
            .map(|c| primary_hits(&tracer, packets, sixteen, c))
            .sum::<usize>();
        let t1 = Instant::now();
        blocked = shadow
            .par_chunks(tile * 16)
            .map(|c| {
                if !packets {
                    return c.iter().filter(|[o, d]| tracer.occluded(*o, *d)).count();
                }
                #[cfg(target_arch = "x86_64")]
                if sixteen {
                    // SAFETY: as for the primary rays.
                    return unsafe { shadow_packets16(wide, tris, c) };
                }
                shadow_dispatch(wide, tris, c)
            })
            .sum::<usize>();
        let t2 = Instant::now();
        let (p, s) = ((t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3);
        if p + s < best.0 + best.1 {
            best = (p, s);
        }
    }
    let rays = (primary.len() + shadow.len()) as f64;
    let name = if sixteen {
        "Packet16".to_string()
    } else {
        format!("{traversal:?}")
    };
    println!(
        "viewmap {name}: primary {:.1} ms + shadow {:.1} ms = {:.1} ms, {:.1} M rays/s ({hits} hits, {blocked} occluded, {} threads)",
        best.0,
        best.1,
        best.0 + best.1,
        rays / (best.0 + best.1) / 1e3,
        rayon::current_num_threads()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let flag = |name: &str| args.iter().position(|a| a == name);
    let subdivide = flag("--subdivide").map_or(0, |i| args[i + 1].parse().expect("--subdivide N"));
    let traversal = if flag("--binary").is_some() {
        Traversal::Binary
    } else if flag("--wide").is_some() {
        Traversal::Wide4
    } else {
        Traversal::Packet8
    };
    match (args.first().map(String::as_str), args.get(1)) {
        (Some("dump"), Some(dir)) => dump(&PathBuf::from(dir), subdivide),
        (Some("trace"), Some(dir)) => trace(
            &PathBuf::from(dir),
            subdivide,
            traversal,
            flag("--sixteen").is_some(),
            flag("--reps").map_or(5, |i| args[i + 1].parse().expect("--reps N")),
        ),
        // `cargo bench` with no arguments runs every bench: nothing to do here.
        (None, _) => println!("tracer_rays: dump DIR | trace DIR (see tools/embree/compare.sh)"),
        _ => {
            eprintln!(
                "usage: tracer_rays dump DIR [--subdivide N] | trace DIR [--subdivide N] [--binary | --wide | --sixteen] [--reps N]"
            );
            std::process::exit(2);
        }
    }
}
