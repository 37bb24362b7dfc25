//! Property tests of every parser behind a file a user hands viewmap:
//! scene.json, config TOML, .vmnet, OBJ and glTF meshes, and the PNG, EXR
//! and .npy readers behind `fuse --input` and `label --input`. Each starts
//! from a valid file and feeds seeded mutations of it (bit flips, extreme
//! values over length fields, truncation, insertion, deletion, repeated
//! slices); no input may panic or take longer than a bound. Headers that
//! claim more data than the file holds are refused before anything is
//! allocated for them.
//!
//! `VIEWMAP_PARSER_CASES=N` sets the cases per parser (default 2000; a
//! longer run: `VIEWMAP_PARSER_CASES=50000 cargo test --release --test parsers`).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::time::{Duration, Instant};

use viewmap::random::Rng;

mod common;

fn cases() -> usize {
    std::env::var("VIEWMAP_PARSER_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000)
}

/// One seeded mutation of `base`.
fn mutate(rng: &mut Rng, base: &[u8]) -> Vec<u8> {
    let mut b = base.to_vec();
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        if b.is_empty() {
            b.push(rng.below(256) as u8);
        }
        let at = rng.below(b.len() as u64) as usize;
        match rng.below(7) {
            0 => b[at] ^= 1 << rng.below(8),
            1 => {
                // An extreme value over what may be a length or size field.
                let v: [u8; 8] = match rng.below(4) {
                    0 => [0xff; 8],
                    1 => [0x7f, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff],
                    2 => 1_000_000_000_000u64.to_le_bytes(),
                    _ => [0; 8],
                };
                let n = (1 + rng.below(8) as usize).min(b.len() - at);
                b[at..at + n].copy_from_slice(&v[..n]);
            }
            2 => b.truncate(at),
            3 => {
                let n = 1 + rng.below(16) as usize;
                let bytes: Vec<u8> = (0..n).map(|_| rng.below(256) as u8).collect();
                b.splice(at..at, bytes);
            }
            4 => {
                let end = (at + 1 + rng.below(64) as usize).min(b.len());
                b.drain(at..end);
            }
            5 => {
                let end = (at + 1 + rng.below(64) as usize).min(b.len());
                let slice = b[at..end].to_vec();
                b.splice(at..at, slice);
            }
            _ => {
                // Text formats: a digit or a sign where one was.
                let c = b"0123456789-.eE\"{}[],:nN"[rng.below(23) as usize];
                b[at] = c;
            }
        }
    }
    b
}

/// Feeds `cases()` mutations of `base`, written to `file`, to `parse`;
/// fails on a panic or a case slower than `bound`. Returns how many were
/// accepted (some mutations leave a valid file).
fn fuzz(name: &str, base: &[u8], file: &Path, bound: Duration, parse: impl Fn(&Path) -> bool) -> usize {
    let mut rng = Rng::derived(7, name, 0);
    let mut accepted = 0;
    // The unmutated file must parse, or the test proves nothing.
    std::fs::write(file, base).unwrap();
    assert!(parse(file), "{name}: the valid base file is refused");
    for case in 0..cases() {
        let bytes = mutate(&mut rng, base);
        std::fs::write(file, &bytes).unwrap();
        let t0 = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| parse(file)));
        let took = t0.elapsed();
        let keep = std::env::temp_dir().join(format!("viewmap-parser-{name}-{case}"));
        match result {
            Ok(ok) => accepted += usize::from(ok),
            Err(_) => {
                std::fs::write(&keep, &bytes).unwrap();
                panic!("{name}: case {case} panicked; input kept at {}", keep.display());
            }
        }
        if took > bound {
            std::fs::write(&keep, &bytes).unwrap();
            panic!("{name}: case {case} took {took:?}; input kept at {}", keep.display());
        }
    }
    accepted
}

const BOUND: Duration = Duration::from_secs(5);

#[test]
fn scene_json_and_config_readers_survive_mutations() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = common::sample_default_scene(3, viewmap::assets::SplitSelection::All);
    let text = viewmap::io::json::to_string(&scene);
    fuzz("scene", text.as_bytes(), &tmp.path().join("scene.json"), BOUND, |p| {
        viewmap::dataset::load_scene(p).is_ok()
    });
    fuzz(
        "config",
        viewmap::config::EXAMPLE_TOML.as_bytes(),
        &tmp.path().join("c.toml"),
        BOUND,
        |p| viewmap::config::Config::load(p).is_ok(),
    );
}

#[test]
fn image_and_array_readers_survive_mutations() {
    use viewmap::io::{exr, npy, png};
    let tmp = tempfile::tempdir().unwrap();
    let (w, h) = (23u32, 17u32);
    let values: Vec<f32> = (0..w * h)
        .map(|i| if i % 7 == 0 { f32::NAN } else { i as f32 * 1e-3 })
        .collect();
    let rgb: Vec<[u8; 3]> = (0..w * h).map(|i| [i as u8, (i * 3) as u8, 7]).collect();
    let gray: Vec<u16> = (0..w * h).map(|i| (i * 97) as u16).collect();
    let cases = [
        ("png-rgb", png::encode_rgb8(w, h, &rgb).unwrap(), "x.png"),
        ("png-gray16", png::encode_gray16(w, h, &gray).unwrap(), "x.png"),
        ("exr", exr::encode_y(w, h, &values).unwrap(), "x.exr"),
        (
            "npy",
            npy::encode_f32(&[1, u64::from(h), u64::from(w)], &values).unwrap(),
            "x.npy",
        ),
    ];
    for (name, base, file) in cases {
        let path = tmp.path().join(file);
        fuzz(name, &base, &path, BOUND, |p| match name {
            "png-rgb" => png::read_rgb8(p).is_ok(),
            "png-gray16" => png::read_gray16(p).is_ok(),
            "exr" => exr::read_y(p).is_ok(),
            _ => npy::read_f32(p).is_ok(),
        });
    }
}

#[test]
fn model_reader_survives_mutations_behind_a_valid_checksum() {
    use viewmap::segnet::file::Model;
    let tmp = tempfile::tempdir().unwrap();
    let arch = viewmap::segnet::ArchConfig {
        widths: vec![2, 3],
        convs_per_stage: 1,
        ..Default::default()
    };
    let model = Model {
        task: viewmap::segnet::Task::View,
        network: viewmap::segnet::Network::new(arch, 1),
        input: viewmap::segnet::file::InputSpec::for_task(viewmap::segnet::Task::View),
        training: Default::default(),
        metrics: Default::default(),
        calibration: None,
        splits: None,
    };
    let bytes = model.to_bytes();
    let (body, _) = bytes.split_at(bytes.len() - 64);
    // Mutate the body and seal it again, so the parser behind the checksum
    // is reached (a plain mutation fails the checksum, which is tested too).
    let reseal = |b: &[u8]| {
        let mut out = b.to_vec();
        out.extend_from_slice(viewmap::checksum::sha256_hex(b).as_bytes());
        out
    };
    let path = tmp.path().join("m.vmnet");
    let mut rng = Rng::derived(7, "vmnet", 0);
    std::fs::write(&path, reseal(body)).unwrap();
    assert!(Model::load(&path).is_ok());
    for case in 0..cases() {
        let sealed = reseal(&mutate(&mut rng, body));
        let t0 = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| Model::from_bytes(&sealed).is_ok()));
        assert!(result.is_ok(), "vmnet case {case} panicked");
        assert!(t0.elapsed() < BOUND, "vmnet case {case} took {:?}", t0.elapsed());
    }
    fuzz("vmnet-raw", &bytes, &path, BOUND, |p| Model::load(p).is_ok());
}

#[test]
fn mesh_loaders_survive_mutations() {
    use viewmap::assets::{MeshFormat, load_mesh_file};
    let tmp = tempfile::tempdir().unwrap();
    let obj = "mtllib box.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
               usemtl red\nf 1 2 3\nf 1 3 4\nf 5 6 7\nf 5 7 8\nf 1 2 6 5\nf 2 3 7 6\n";
    std::fs::write(tmp.path().join("box.mtl"), "newmtl red\nKd 0.8 0.1 0.1\n").unwrap();
    fuzz("obj", obj.as_bytes(), &tmp.path().join("m.obj"), BOUND, |p| {
        load_mesh_file(p, MeshFormat::Obj).is_ok()
    });
    let gltf = minimal_gltf();
    fuzz("gltf", gltf.as_bytes(), &tmp.path().join("m.gltf"), BOUND, |p| {
        load_mesh_file(p, MeshFormat::Gltf).is_ok()
    });
}

/// One triangle as a glTF with an embedded base64 buffer.
fn minimal_gltf() -> String {
    let mut bin = Vec::new();
    for v in [0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bin.extend_from_slice(&v.to_le_bytes());
    }
    for i in [0u16, 1, 2] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    bin.extend_from_slice(&[0, 0]);
    use base64_lite::encode;
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
"bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],
"buffers":[{{"byteLength":{},"uri":"data:application/octet-stream;base64,{}"}}]}}"#,
        bin.len(),
        encode(&bin)
    )
}

/// A small base64 encoder (the glTF's embedded buffer).
mod base64_lite {
    pub fn encode(bytes: &[u8]) -> String {
        const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut s = String::new();
        for c in bytes.chunks(3) {
            let n = (u32::from(c[0]) << 16)
                | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
                | u32::from(*c.get(2).unwrap_or(&0));
            s.push(T[(n >> 18) as usize & 63] as char);
            s.push(T[(n >> 12) as usize & 63] as char);
            s.push(if c.len() > 1 {
                T[(n >> 6) as usize & 63] as char
            } else {
                '='
            });
            s.push(if c.len() > 2 { T[n as usize & 63] as char } else { '=' });
        }
        s
    }
}

/// Headers that claim more than the file holds are refused, not allocated.
#[test]
fn headers_claiming_huge_sizes_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    // A .npy whose shape claims 10^12 float32 values in a file of 144
    // bytes; the header keeps its length (padding spaces give way).
    let npy = viewmap::io::npy::encode_f32(&[4], &[0.0; 4]).unwrap();
    let find = |hay: &[u8], needle: &[u8]| hay.windows(needle.len()).position(|w| w == needle).unwrap();
    let at = find(&npy, b"'shape': (") + b"'shape': ".len();
    let end = at + find(&npy[at..], b")") + 1;
    let newline = find(&npy, b"\n");
    let replacement = b"(1000000000000, )";
    let grown = replacement.len() - (end - at);
    assert!(
        npy[newline - grown..newline].iter().all(|&b| b == b' '),
        "no padding to give way"
    );
    let mut huge = npy[..at].to_vec();
    huge.extend_from_slice(replacement);
    huge.extend_from_slice(&npy[end..newline - grown]);
    huge.extend_from_slice(&npy[newline..]);
    assert_eq!(huge.len(), npy.len());
    let p = tmp.path().join("huge.npy");
    std::fs::write(&p, &huge).unwrap();
    let e = viewmap::io::npy::read_f32(&p).unwrap_err().to_string();
    assert!(e.contains("huge.npy") && e.contains("claims"), "{e}");
}
