//! Binary little-endian PLY meshes with per-vertex colour, class id and
//! instance id (MeshLab, Open3D and Blender read them).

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

/// Encodes vertices and triangles as binary PLY.
pub fn encode(vertices: &[PlyVertex], faces: &[[u32; 3]], comment: &str) -> Result<Vec<u8>, String> {
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = Encoding::BinaryLittleEndian;
    ply.header.comments.push(comment.to_string());
    let mut v = ElementDef::new("vertex".to_string());
    for n in ["x", "y", "z"] {
        v.properties.add(scalar(n, ScalarType::Float));
    }
    for n in ["red", "green", "blue", "class"] {
        v.properties.add(scalar(n, ScalarType::UChar));
    }
    v.properties.add(scalar("instance", ScalarType::UShort));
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
            e.insert("class".to_string(), Property::UChar(p.class_id));
            e.insert("instance".to_string(), Property::UShort(p.instance_id));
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
pub fn write(path: &Path, vertices: &[PlyVertex], faces: &[[u32; 3]], comment: &str) -> Result<(), IoError> {
    write_atomic(
        path,
        &encode(vertices, faces, comment).map_err(|e| IoError::new(path, e))?,
    )
}

/// Reads a PLY written by [`write()`]: vertices and triangles.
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
    let mut vertices = Vec::new();
    for e in ply.payload.get("vertex").ok_or_else(|| bad("vertex element"))? {
        vertices.push(PlyVertex {
            position: [get_f(e, "x")?, get_f(e, "y")?, get_f(e, "z")?],
            rgb: [get_u8(e, "red")?, get_u8(e, "green")?, get_u8(e, "blue")?],
            class_id: get_u8(e, "class")?,
            instance_id: match e.get("instance") {
                Some(Property::UShort(v)) => *v,
                _ => return Err(bad("instance")),
            },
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
        write(&p, &verts, &[[0, 1, 2]], "test").unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
        let (v, f) = read(&p).unwrap();
        assert_eq!(v, verts);
        assert_eq!(f, vec![[0, 1, 2]]);
        assert!(encode(&verts, &[[0, 1, 3]], "x").is_err());
    }
}
