//! Loaders for user meshes: Wavefront OBJ (with MTL diffuse colours),
//! glTF 2.0 / .glb (base colour factors), and folder listings for ShapeNet
//! (`<synset>/<model_id>/models/model_normalized.obj` or `.../model.obj`)
//! and plain folders of mesh files.
//!
//! Loaded meshes are shaded flat (file normals are often unreliable in
//! ShapeNet), one material per file material.

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};
use serde::{Deserialize, Serialize};

use super::material::{Material, Rgb};
use super::{AssetError, AssetSource, Category, UpAxis, sampled_size, sorted_entries};
use crate::geometry::Mesh;
use crate::random::Rng;

/// The mesh file formats the loader reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeshFormat {
    /// Wavefront OBJ (with MTL diffuse colours).
    Obj,
    /// glTF 2.0 (`.gltf` or binary `.glb`, base colours).
    Gltf,
}

impl MeshFormat {
    /// The format of a file by its extension.
    pub fn from_path(path: &Path) -> Option<MeshFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "obj" => Some(MeshFormat::Obj),
            "gltf" | "glb" => Some(MeshFormat::Gltf),
            _ => None,
        }
    }
}

/// Hex SHA-256 of a file's bytes.
pub fn file_sha256(path: &Path) -> Result<String, AssetError> {
    crate::checksum::sha256_file(path).map_err(|e| AssetError::Read {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Loads a mesh file into a flat-shaded mesh with its materials.
pub fn load_mesh_file(path: &Path, format: MeshFormat) -> Result<(Mesh, Vec<Material>), AssetError> {
    let (positions, triangles, slots, materials) = match format {
        MeshFormat::Obj => load_obj(path)?,
        MeshFormat::Gltf => load_gltf(path)?,
    };
    let invalid = |reason: String| AssetError::Invalid {
        path: path.to_path_buf(),
        reason,
    };
    if let Some(i) = positions.iter().position(|p: &Vec3| !p.is_finite()) {
        return Err(invalid(format!(
            "vertex {i} has a non-finite coordinate ({:?})",
            positions[i]
        )));
    }
    if triangles.is_empty() {
        return Err(invalid("no triangles".into()));
    }
    let n = positions.len() as u32;
    if let Some(t) = triangles.iter().position(|t: &[u32; 3]| t.iter().any(|&i| i >= n)) {
        return Err(invalid(format!("face {t} refers to a vertex that does not exist")));
    }
    // Flat shading: every triangle gets its own three vertices.
    let mut mesh = Mesh::default();
    for (t, slot) in triangles.iter().zip(&slots) {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let normal = (b - a).cross(c - a).try_normalize();
        let Some(normal) = normal else { continue };
        let base = mesh.positions.len() as u32;
        mesh.positions.extend_from_slice(&[a, b, c]);
        mesh.normals.extend_from_slice(&[normal; 3]);
        mesh.triangles.push([base, base + 1, base + 2]);
        mesh.slots.push(*slot);
    }
    if mesh.triangles.is_empty() {
        return Err(invalid("every triangle is degenerate".into()));
    }
    Ok((mesh, materials))
}

type Loaded = (Vec<Vec3>, Vec<[u32; 3]>, Vec<u16>, Vec<Material>);

fn default_material(name: &str) -> Material {
    Material::plain(name, [0.5, 0.5, 0.5])
}

fn clamp_rgb(c: [f32; 3]) -> Rgb {
    c.map(|v| if v.is_finite() { v.clamp(0.0, 1.0) } else { 0.5 })
}

fn load_obj(path: &Path) -> Result<Loaded, AssetError> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let (models, mtl) = tobj::load_obj(path, &options).map_err(|e| AssetError::Read {
        path: path.to_path_buf(),
        reason: format!("OBJ: {e}"),
    })?;
    // A missing or broken MTL file is not fatal: the mesh renders grey.
    let file_materials = mtl.unwrap_or_default();
    let mut materials: Vec<Material> = file_materials
        .iter()
        .map(|m| match m.diffuse {
            Some(kd) => Material::plain(&m.name, clamp_rgb(kd)),
            None => default_material(&m.name),
        })
        .collect();
    let fallback = materials.len();
    materials.push(default_material("default"));
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let mut slots = Vec::new();
    for model in &models {
        let m = &model.mesh;
        if m.positions.len() % 3 != 0 || m.indices.len() % 3 != 0 {
            return Err(AssetError::Invalid {
                path: path.to_path_buf(),
                reason: format!("object '{}' has malformed position or index arrays", model.name),
            });
        }
        let base = positions.len() as u32;
        positions.extend(m.positions.chunks_exact(3).map(|p| Vec3::new(p[0], p[1], p[2])));
        let slot = m.material_id.filter(|&i| i < fallback).unwrap_or(fallback) as u16;
        for t in m.indices.chunks_exact(3) {
            triangles.push([t[0] + base, t[1] + base, t[2] + base]);
            slots.push(slot);
        }
    }
    Ok((positions, triangles, slots, materials))
}

fn load_gltf(path: &Path) -> Result<Loaded, AssetError> {
    let read_err = |reason: String| AssetError::Read {
        path: path.to_path_buf(),
        reason,
    };
    // gltf-json 1.4's validation indexes out of bounds on some malformed
    // files (an accessor a primitive names that does not exist); turn that
    // panic into an error naming the file.
    let imported = std::panic::catch_unwind(|| gltf::import(path)).map_err(|_| AssetError::Invalid {
        path: path.to_path_buf(),
        reason: "malformed glTF (its validation failed: a reference points at nothing)".into(),
    })?;
    let (document, buffers, _images) = imported.map_err(|e| read_err(format!("glTF: {e}")))?;
    let mut materials: Vec<Material> = document
        .materials()
        .map(|m| {
            let c = m.pbr_metallic_roughness().base_color_factor();
            Material::plain(m.name().unwrap_or("gltf"), clamp_rgb([c[0], c[1], c[2]]))
        })
        .collect();
    let fallback = materials.len();
    materials.push(default_material("default"));
    let scene = document
        .default_scene()
        .or_else(|| document.scenes().next())
        .ok_or_else(|| read_err("glTF file has no scene".into()))?;
    let mut out = (Vec::new(), Vec::new(), Vec::new());
    let mut stack: Vec<(gltf::Node, Mat4)> = scene.nodes().map(|n| (n, Mat4::IDENTITY)).collect();
    while let Some((node, parent)) = stack.pop() {
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    continue;
                }
                let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let Some(pos) = reader.read_positions() else { continue };
                let base = out.0.len() as u32;
                out.0.extend(pos.map(|p| world.transform_point3(Vec3::from(p))));
                let count = out.0.len() as u32 - base;
                let indices: Vec<u32> = match reader.read_indices() {
                    Some(ix) => ix.into_u32().collect(),
                    None => (0..count).collect(),
                };
                let slot = prim.material().index().filter(|&i| i < fallback).unwrap_or(fallback) as u16;
                for t in indices.chunks_exact(3) {
                    out.1.push([t[0] + base, t[1] + base, t[2] + base]);
                    out.2.push(slot);
                }
            }
        }
        stack.extend(node.children().map(|c| (c, world)));
    }
    Ok((out.0, out.1, out.2, materials))
}

fn mesh_source(
    path: PathBuf,
    up: UpAxis,
    category: Category,
    library_seed: u64,
    key: &str,
) -> Result<AssetSource, AssetError> {
    let format = MeshFormat::from_path(&path).ok_or_else(|| AssetError::Read {
        path: path.clone(),
        reason: "not an .obj, .gltf or .glb file".into(),
    })?;
    Ok(AssetSource::Mesh {
        sha256: file_sha256(&path)?,
        size_m: sampled_size(category, library_seed, key),
        path,
        format,
        up,
    })
}

/// Picks at most `limit` items, deterministically (all of them, in order,
/// when there are not more than `limit`).
fn choose<T>(mut items: Vec<T>, limit: u32, library_seed: u64, category: Category) -> Vec<T> {
    if items.len() > limit as usize {
        let mut order: Vec<usize> = (0..items.len()).collect();
        Rng::derived(library_seed, "choose", category.class_id().into()).shuffle(&mut order);
        let mut keep: Vec<usize> = order[..limit as usize].to_vec();
        keep.sort_unstable();
        let mut out = Vec::with_capacity(keep.len());
        for (i, item) in items.drain(..).enumerate() {
            if keep.binary_search(&i).is_ok() {
                out.push(item);
            }
        }
        out
    } else {
        items
    }
}

/// Lists the ShapeNet models of a category under `root/<synset>/`.
pub(crate) fn list_shapenet(
    root: &Path,
    category: Category,
    library_seed: u64,
    limit: u32,
) -> Result<Vec<(String, AssetSource)>, AssetError> {
    let synset_dir = root.join(category.shapenet_synset());
    let pattern = format!(
        "{}/<model_id>/models/model_normalized.obj or {}/<model_id>/model.obj",
        category.shapenet_synset(),
        category.shapenet_synset()
    );
    if !synset_dir.is_dir() {
        return Err(AssetError::EmptyFolder {
            root: root.to_path_buf(),
            category: category.name(),
            pattern,
        });
    }
    let mut found = Vec::new();
    for model_dir in sorted_entries(&synset_dir)? {
        let candidates = [
            model_dir.join("models").join("model_normalized.obj"),
            model_dir.join("model.obj"),
        ];
        if let Some(file) = candidates.into_iter().find(|p| p.is_file()) {
            let model_id = model_dir
                .file_name()
                .and_then(|s| s.to_str())
                .unwrap_or("model")
                .to_string();
            found.push((model_id, file));
        }
    }
    if found.is_empty() {
        return Err(AssetError::EmptyFolder {
            root: root.to_path_buf(),
            category: category.name(),
            pattern,
        });
    }
    choose(found, limit, library_seed, category)
        .into_iter()
        .map(|(model_id, file)| {
            let id = format!("{}/shapenet/{model_id}", category.name());
            Ok((id.clone(), mesh_source(file, UpAxis::Y, category, library_seed, &id)?))
        })
        .collect()
}

/// Lists the .obj / .gltf / .glb files of a folder.
pub(crate) fn list_folder(
    dir: &Path,
    category: Category,
    up: UpAxis,
    library_seed: u64,
    limit: u32,
) -> Result<Vec<(String, AssetSource)>, AssetError> {
    let files: Vec<PathBuf> = sorted_entries(dir)?
        .into_iter()
        .filter(|p| p.is_file() && MeshFormat::from_path(p).is_some())
        .collect();
    if files.is_empty() {
        return Err(AssetError::EmptyFolder {
            root: dir.to_path_buf(),
            category: category.name(),
            pattern: "*.obj, *.gltf, *.glb".into(),
        });
    }
    choose(files, limit, library_seed, category)
        .into_iter()
        .map(|file| {
            let stem = file.file_stem().and_then(|s| s.to_str()).unwrap_or("mesh").to_string();
            let id = format!("{}/file/{stem}", category.name());
            Ok((id.clone(), mesh_source(file, up, category, library_seed, &id)?))
        })
        .collect()
}
