//! Binary little-endian PLY meshes with per-vertex colour, class id and
//! instance id (MeshLab, Open3D and Blender read them).
//!
//! Class and instance ids are `int` properties: Open3D's readers keep only
//! int and float extra properties. The header has a comment per property
//! saying what it holds. A mesh without instances (a fused map) leaves the
//! `instance` column out.

use std::path::Path;

use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef, PropertyType, ScalarType,
};
use ply_rs_bw::writer::Writer;

use super::{IoError, read_file, write_atomic};

/// One exported vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlyVertex {
    /// Position (metres).
    pub position: [f32; 3],
    /// sRGB colour.
    pub rgb: [u8; 3],
    /// Class id.
    pub class_id: u8,
    /// Instance id (0 = none).
    pub instance_id: u16,
}

fn scalar(name: &str, t: ScalarType) -> PropertyDef {
    PropertyDef::new(name.to_string(), PropertyType::Scalar(t))
}

/// Whether a mesh carries instance ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Instances {
    /// Each vertex's instance id, in an `instance` column.
    Written,
    /// No `instance` column (the ids would all be 0).
    Omitted,
}

/// The header comments: what the mesh is, then one line per property.
fn property_comments(instances: Instances) -> Vec<String> {
    let mut c = vec![
        "x y z: position in metres, world frame (right-handed, z up, table top z = 0)".to_string(),
        "red green blue: sRGB colour".to_string(),
        format!(
            "class: semantic class id ({}; 255 no label)",
            crate::classes::CLASS_NAMES
                .iter()
                .enumerate()
                .map(|(i, n)| format!("{i} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    ];
    if instances == Instances::Written {
        c.push("instance: instance id (0 none; k = index + 1 of the object in scene.json)".to_string());
    }
    c
}

/// Encodes vertices and triangles as binary PLY; `comment` says what the
/// mesh is (the header also names every property).
pub fn encode(
    vertices: &[PlyVertex],
    faces: &[[u32; 3]],
    comment: &str,
    instances: Instances,
) -> Result<Vec<u8>, String> {
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = Encoding::BinaryLittleEndian;
    ply.header.comments.push(comment.to_string());
    ply.header.comments.extend(property_comments(instances));
    let mut v = ElementDef::new("vertex".to_string());
    for n in ["x", "y", "z"] {
        v.properties.add(scalar(n, ScalarType::Float));
    }
    for n in ["red", "green", "blue"] {
        v.properties.add(scalar(n, ScalarType::UChar));
    }
    v.properties.add(scalar("class", ScalarType::Int));
    if instances == Instances::Written {
        v.properties.add(scalar("instance", ScalarType::Int));
    }
    ply.header.elements.add(v);
    let mut f = ElementDef::new("face".to_string());
    f.properties.add(PropertyDef::new(
        "vertex_indices".to_string(),
        PropertyType::List(ScalarType::UChar, ScalarType::Int),
    ));
    ply.header.elements.add(f);
    let verts = vertices
        .iter()
        .map(|p| {
            let mut e = DefaultElement::new();
            e.insert("x".to_string(), Property::Float(p.position[0]));
            e.insert("y".to_string(), Property::Float(p.position[1]));
            e.insert("z".to_string(), Property::Float(p.position[2]));
            e.insert("red".to_string(), Property::UChar(p.rgb[0]));
            e.insert("green".to_string(), Property::UChar(p.rgb[1]));
            e.insert("blue".to_string(), Property::UChar(p.rgb[2]));
            e.insert("class".to_string(), Property::Int(i32::from(p.class_id)));
            if instances == Instances::Written {
                e.insert("instance".to_string(), Property::Int(i32::from(p.instance_id)));
            }
            e
        })
        .collect();
    ply.payload.insert("vertex".to_string(), verts);
    let n = vertices.len() as u32;
    let faces = faces
        .iter()
        .map(|t| {
            if t.iter().any(|&i| i >= n) {
                return Err(format!("face {t:?} refers to a missing vertex"));
            }
            let mut e = DefaultElement::new();
            e.insert(
                "vertex_indices".to_string(),
                Property::ListInt(t.iter().map(|&i| i as i32).collect()),
            );
            Ok(e)
        })
        .collect::<Result<Vec<_>, _>>()?;
    ply.payload.insert("face".to_string(), faces);
    let mut out = Vec::new();
    Writer::new().write_ply(&mut out, &mut ply).map_err(|e| e.to_string())?;
    Ok(out)
}

/// Writes a binary PLY atomically.
pub fn write(
    path: &Path,
    vertices: &[PlyVertex],
    faces: &[[u32; 3]],
    comment: &str,
    instances: Instances,
) -> Result<(), IoError> {
    write_atomic(
        path,
        &encode(vertices, faces, comment, instances).map_err(|e| IoError::new(path, e))?,
    )
}

/// Reads a PLY written by [`write()`]: vertices and triangles (a missing
/// `instance` column reads as 0; files from before the `int` ids, with
/// `uchar` class and `ushort` instance, are read too).
pub fn read(path: &Path) -> Result<(Vec<PlyVertex>, Vec<[u32; 3]>), IoError> {
    let bytes = read_file(path)?;
    let mut cursor = std::io::Cursor::new(bytes);
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut cursor)
        .map_err(|e| IoError::new(path, format!("not a readable PLY: {e}")))?;
    let bad = |what: &str| IoError::new(path, format!("PLY lacks {what}"));
    let get_f = |e: &DefaultElement, k: &str| match e.get(k) {
        Some(Property::Float(v)) => Ok(*v),
        _ => Err(bad(k)),
    };
    let get_u8 = |e: &DefaultElement, k: &str| match e.get(k) {
        Some(Property::UChar(v)) => Ok(*v),
        _ => Err(bad(k)),
    };
    let get_id = |e: &DefaultElement, k: &str, max: i64| -> Result<Option<i64>, IoError> {
        let v = match e.get(k) {
            None => return Ok(None),
            Some(Property::Int(v)) => i64::from(*v),
            Some(Property::UChar(v)) => i64::from(*v),
            Some(Property::UShort(v)) => i64::from(*v),
            Some(_) => return Err(IoError::new(path, format!("PLY property {k} is not an integer"))),
        };
        if !(0..=max).contains(&v) {
            return Err(IoError::new(path, format!("PLY {k} id {v} is out of range 0..={max}")));
        }
        Ok(Some(v))
    };
    let mut vertices = Vec::new();
    for e in ply.payload.get("vertex").ok_or_else(|| bad("vertex element"))? {
        vertices.push(PlyVertex {
            position: [get_f(e, "x")?, get_f(e, "y")?, get_f(e, "z")?],
            rgb: [get_u8(e, "red")?, get_u8(e, "green")?, get_u8(e, "blue")?],
            class_id: get_id(e, "class", 255)?.ok_or_else(|| bad("class"))? as u8,
            instance_id: get_id(e, "instance", i64::from(u16::MAX))?.unwrap_or(0) as u16,
        });
    }
    let mut faces = Vec::new();
    for e in ply.payload.get("face").ok_or_else(|| bad("face element"))? {
        match e.get("vertex_indices") {
            Some(Property::ListInt(v)) if v.len() == 3 => faces.push([v[0] as u32, v[1] as u32, v[2] as u32]),
            _ => return Err(bad("triangular faces")),
        }
    }
    Ok((vertices, faces))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ply_round_trip() {
        let verts = vec![
            PlyVertex {
                position: [0.0, 0.0, 0.0],
                rgb: [1, 2, 3],
                class_id: 2,
                instance_id: 7,
            },
            PlyVertex {
                position: [1.0, 0.5, -0.25],
                rgb: [255, 0, 9],
                class_id: 0,
                instance_id: 0,
            },
            PlyVertex {
                position: [0.0, 1.0, 0.125],
                rgb: [4, 5, 6],
                class_id: 3,
                instance_id: 300,
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.ply");
        write(&p, &verts, &[[0, 1, 2]], "test", Instances::Written).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
        let (v, f) = read(&p).unwrap();
        assert_eq!(v, verts);
        assert_eq!(f, vec![[0, 1, 2]]);
        assert!(encode(&verts, &[[0, 1, 3]], "x", Instances::Written).is_err());
        // Without the instance column, ids read as 0.
        write(&p, &verts, &[[0, 1, 2]], "test", Instances::Omitted).unwrap();
        let (v, _) = read(&p).unwrap();
        assert!(
            v.iter()
                .zip(&verts)
                .all(|(a, b)| a.class_id == b.class_id && a.instance_id == 0)
        );
    }

    /// What Open3D needs: `class` and `instance` are `int` properties, and
    /// the header names what each property holds.
    #[test]
    fn ids_are_int_properties_named_in_the_header() {
        let verts = [PlyVertex {
            position: [0.0; 3],
            rgb: [0; 3],
            class_id: 1,
            instance_id: 2,
        }; 3];
        for (instances, with_instance) in [(Instances::Written, true), (Instances::Omitted, false)] {
            let bytes = encode(&verts, &[[0, 1, 2]], "what", instances).unwrap();
            let end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap();
            let header = std::str::from_utf8(&bytes[..end]).unwrap();
            assert!(header.contains("property int class\n"), "{header}");
            assert_eq!(header.contains("property int instance\n"), with_instance, "{header}");
            assert!(
                !header.contains("uchar class") && !header.contains("ushort"),
                "{header}"
            );
            assert!(header.contains("comment what\n"), "{header}");
            assert!(
                header.contains("comment class: semantic class id (0 surface, 1 remote_control"),
                "{header}"
            );
            assert_eq!(
                header.contains("comment instance: instance id"),
                with_instance,
                "{header}"
            );
        }
    }
}
