//! Assets: the object categories, procedural instance generators, loaders
//! for user meshes (OBJ, glTF, ShapeNet folders), and the instance library
//! with its deterministic train/val/test split.
//!
//! - [`AssetsConfig`]: the `[assets]` section (library seed, counts, split,
//!   where each category comes from).
//! - [`Category`] (from the class table): remote control (class 1),
//!   keyboard (2), model plane (3).
//! - [`AssetSource`]: how one instance is made — procedural parameters, a
//!   mesh file, or an analytic box (tests). It is what `scene.json` records,
//!   so a scene can be rebuilt without the library that produced it.
//! - [`AssetMesh`]: a built instance: a [`Mesh`] in the object frame
//!   (centred in x-y, resting on z = 0, metres) and its materials.
//! - [`AssetLibrary`]: per category, the list of instances and their split.
//!
//! Procedural generators live one per file (`keyboard.rs`, `remote.rs`,
//! `plane.rs`); materials and colour families in `material.rs`.

mod config;
pub mod keyboard;
mod loader;
pub mod material;
pub mod plane;
pub mod remote;

use std::path::{Path, PathBuf};

use glam::{Affine3A, Vec3};
use serde::{Deserialize, Serialize};

pub use crate::classes::Category;
use crate::geometry::{Mesh, shapes};
use crate::random::Rng;
pub use config::{AssetsConfig, CategorySource};
pub use loader::{MeshFormat, file_sha256, load_mesh_file};
pub use material::{Finish, Material, Rgb, Texture};

/// A data split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// The training split.
    Train,
    /// The validation split.
    Val,
    /// The test split.
    Test,
}

impl Split {
    /// Every split, in order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// The split's name in folders and files (`train`, `val`, `test`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// Which instances a scene may draw from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SplitSelection {
    /// Training instances only.
    Train,
    /// Validation instances only.
    Val,
    /// Test instances only.
    Test,
    /// Every instance.
    All,
}

impl SplitSelection {
    /// Whether instances of `split` may be drawn.
    pub fn includes(self, split: Split) -> bool {
        matches!(
            (self, split),
            (SplitSelection::All, _)
                | (SplitSelection::Train, Split::Train)
                | (SplitSelection::Val, Split::Val)
                | (SplitSelection::Test, Split::Test)
        )
    }

    /// The selection's name (`train`, `val`, `test`, `all`).
    pub fn name(self) -> &'static str {
        match self {
            SplitSelection::Train => "train",
            SplitSelection::Val => "val",
            SplitSelection::Test => "test",
            SplitSelection::All => "all",
        }
    }
}

impl From<Split> for SplitSelection {
    fn from(s: Split) -> Self {
        match s {
            Split::Train => SplitSelection::Train,
            Split::Val => SplitSelection::Val,
            Split::Test => SplitSelection::Test,
        }
    }
}

/// Parameters of a procedural instance, by category.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "category", rename_all = "snake_case")]
pub enum ProceduralParams {
    /// A procedural remote control.
    RemoteControl(remote::RemoteParams),
    /// A procedural keyboard.
    Keyboard(keyboard::KeyboardParams),
    /// A procedural model plane.
    ModelPlane(plane::PlaneParams),
}

impl ProceduralParams {
    /// Samples instance `index` of `category` from the library seed.
    pub fn sample(category: Category, library_seed: u64, index: u32) -> ProceduralParams {
        let mut rng = Rng::derived(library_seed, category.name(), u64::from(index));
        match category {
            Category::RemoteControl => ProceduralParams::RemoteControl(remote::sample(&mut rng)),
            Category::Keyboard => ProceduralParams::Keyboard(keyboard::sample(&mut rng)),
            Category::ModelPlane => ProceduralParams::ModelPlane(plane::sample(&mut rng)),
        }
    }

    /// The category the parameters build.
    pub fn category(&self) -> Category {
        match self {
            ProceduralParams::RemoteControl(_) => Category::RemoteControl,
            ProceduralParams::Keyboard(_) => Category::Keyboard,
            ProceduralParams::ModelPlane(_) => Category::ModelPlane,
        }
    }

    fn materials(&self) -> &[Material] {
        match self {
            ProceduralParams::RemoteControl(p) => &p.materials,
            ProceduralParams::Keyboard(p) => &p.materials,
            ProceduralParams::ModelPlane(p) => &p.materials,
        }
    }

    fn build_mesh(&self) -> Mesh {
        match self {
            ProceduralParams::RemoteControl(p) => remote::build(p),
            ProceduralParams::Keyboard(p) => keyboard::build(p),
            ProceduralParams::ModelPlane(p) => plane::build(p),
        }
    }
}

/// Which way is up in a mesh file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpAxis {
    /// y is up (ShapeNet, glTF).
    Y,
    /// z is up (our frame).
    Z,
}

/// How an instance is made. Recorded verbatim in scene.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case", deny_unknown_fields)]
pub enum AssetSource {
    /// A procedural instance, fully described by its parameters.
    Procedural {
        /// Index of the instance within its category.
        index: u32,
        /// The generator's parameters.
        params: ProceduralParams,
    },
    /// A mesh file, normalised so its longest horizontal side is `size_m`.
    Mesh {
        /// The mesh file.
        path: PathBuf,
        /// Its format.
        format: MeshFormat,
        /// Its up axis.
        up: UpAxis,
        /// The size its longest horizontal side is scaled to (metres).
        size_m: f32,
        /// SHA-256 of the file when the scene was made (checked on load).
        sha256: String,
    },
    /// An axis-aligned box of the given size (analytic tests).
    Box {
        /// Extent along x, y, z (metres).
        size_m: [f32; 3],
        /// Its material.
        material: Material,
    },
}

/// A built instance in its object frame: centred in x-y, bottom at z = 0.
#[derive(Clone, Debug)]
pub struct AssetMesh {
    /// The mesh in the object frame.
    pub mesh: Mesh,
    /// Its materials, indexed by the triangles' slots.
    pub materials: Vec<Material>,
}

/// Errors while building or loading assets.
#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    /// A file could not be read.
    #[error("{path}: cannot read mesh: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A file is not a valid mesh.
    #[error("{path}: invalid mesh: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A mesh file changed since scene.json recorded it.
    #[error("{path}: file changed since the scene was made (sha256 {found}, scene.json expects {expected})")]
    Changed {
        /// The file.
        path: PathBuf,
        /// The SHA-256 scene.json records.
        expected: String,
        /// The file's SHA-256 now.
        found: String,
    },
    /// A mesh folder holds no usable file for a category.
    #[error("{root}: no {category} models found (looked for {pattern})")]
    EmptyFolder {
        /// The folder.
        root: PathBuf,
        /// The category.
        category: &'static str,
        /// The files looked for.
        pattern: String,
    },
    /// Procedural parameters out of range.
    #[error("invalid asset: {0}")]
    Params(String),
}

impl AssetSource {
    /// Builds the instance's mesh and materials.
    pub fn build(&self) -> Result<AssetMesh, AssetError> {
        let (mut mesh, materials, target_size) = match self {
            AssetSource::Procedural { params, .. } => {
                for m in params.materials() {
                    m.check().map_err(AssetError::Params)?;
                }
                let mesh = params.build_mesh();
                // Generators aim inside the category's size range; swept tails
                // and wing tips can overshoot, so clamp the longest side.
                let b = mesh.bounds();
                let longest = b.size().x.max(b.size().y);
                let (lo, hi) = params.category().size_range_m();
                let target = (longest < lo || longest > hi).then(|| longest.clamp(lo, hi));
                (mesh, params.materials().to_vec(), target)
            }
            AssetSource::Mesh {
                path,
                format,
                up,
                size_m,
                sha256,
            } => {
                let found = file_sha256(path)?;
                if !sha256.is_empty() && found != *sha256 {
                    return Err(AssetError::Changed {
                        path: path.clone(),
                        expected: sha256.clone(),
                        found,
                    });
                }
                if !(size_m.is_finite() && *size_m > 0.0) {
                    return Err(AssetError::Params(format!("{}: size_m must be > 0", path.display())));
                }
                let (mut mesh, materials) = load_mesh_file(path, *format)?;
                if *up == UpAxis::Y {
                    // ShapeNet and glTF are y-up: (x, y, z) -> (x, -z, y).
                    mesh.transform(&Affine3A::from_cols_array(&[
                        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0,
                    ]));
                }
                (mesh, materials, Some(*size_m))
            }
            AssetSource::Box { size_m, material } => {
                if size_m.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                    return Err(AssetError::Params(format!("box size {size_m:?} must be positive")));
                }
                material.check().map_err(AssetError::Params)?;
                let half = Vec3::new(0.5 * size_m[0], 0.5 * size_m[1], 0.0);
                let mesh = shapes::cuboid(-half, half + Vec3::Z * size_m[2], 0);
                (mesh, vec![material.clone()], None)
            }
        };
        if let AssetSource::Mesh { path, .. } = self {
            mesh.check().map_err(|reason| AssetError::Invalid {
                path: path.clone(),
                reason,
            })?;
        } else {
            mesh.check().map_err(AssetError::Params)?;
        }
        rest_on_table(&mut mesh, target_size);
        let max_slot = mesh.slots.iter().copied().max().unwrap_or(0) as usize;
        if max_slot >= materials.len() {
            return Err(AssetError::Params(format!(
                "mesh uses material slot {max_slot} but only {} materials are given",
                materials.len()
            )));
        }
        Ok(AssetMesh { mesh, materials })
    }
}

/// Centres the mesh in x-y, puts its lowest point on z = 0 and, if given,
/// scales it uniformly so its longest horizontal side is `size_m`.
fn rest_on_table(mesh: &mut Mesh, size_m: Option<f32>) {
    let b = mesh.bounds();
    let scale = match size_m {
        Some(s) => s / b.size().x.max(b.size().y).max(1e-9),
        None => 1.0,
    };
    let c = b.center();
    let shift = Vec3::new(-c.x, -c.y, -b.min.z);
    mesh.transform(&(Affine3A::from_scale(Vec3::splat(scale)) * Affine3A::from_translation(shift)));
}

/// One instance of the library.
#[derive(Clone, Debug)]
pub struct Instance {
    /// Stable id, e.g. `keyboard/017` or `keyboard/shapenet/<model_id>`.
    pub id: String,
    /// The instance's category.
    pub category: Category,
    /// The split it belongs to.
    pub split: Split,
    /// How it is built.
    pub source: AssetSource,
}

/// The instances of every category and their split.
#[derive(Clone, Debug)]
pub struct AssetLibrary {
    /// Every instance, category by category.
    pub instances: Vec<Instance>,
}

/// Sizes of the train/val/test parts of `n` items by the largest-remainder
/// method (66 at 75/10/15 gives 49/7/10).
pub fn split_sizes(n: usize, fractions: [f64; 3]) -> [usize; 3] {
    let total: f64 = fractions.iter().sum();
    let exact = fractions.map(|f| f / total * n as f64);
    let mut sizes = exact.map(|e| e.floor() as usize);
    let mut rest = n - sizes.iter().sum::<usize>();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| {
        (exact[b] - exact[b].floor())
            .partial_cmp(&(exact[a] - exact[a].floor()))
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.cmp(&b))
    });
    for &i in order.iter().cycle() {
        if rest == 0 {
            break;
        }
        sizes[i] += 1;
        rest -= 1;
    }
    sizes
}

impl AssetLibrary {
    /// Builds the library described by the config (no meshes are built yet).
    pub fn from_config(config: &AssetsConfig) -> Result<AssetLibrary, AssetError> {
        let mut instances = Vec::new();
        for category in Category::ALL {
            let sources: Vec<(String, AssetSource)> = match config.source(category) {
                CategorySource::Procedural => (0..config.instances_per_category)
                    .map(|i| {
                        (
                            format!("{}/{i:03}", category.name()),
                            AssetSource::Procedural {
                                index: i,
                                params: ProceduralParams::sample(category, config.library_seed, i),
                            },
                        )
                    })
                    .collect(),
                CategorySource::Shapenet { root } => {
                    loader::list_shapenet(root, category, config.library_seed, config.instances_per_category)?
                }
                CategorySource::Folder { path, up } => {
                    loader::list_folder(path, category, *up, config.library_seed, config.instances_per_category)?
                }
            };
            let sizes = split_sizes(sources.len(), config.split_fractions);
            let mut order: Vec<usize> = (0..sources.len()).collect();
            Rng::derived(config.library_seed, "split", category.class_id().into()).shuffle(&mut order);
            let mut split_of = vec![Split::Train; sources.len()];
            for (rank, &i) in order.iter().enumerate() {
                split_of[i] = if rank < sizes[0] {
                    Split::Train
                } else if rank < sizes[0] + sizes[1] {
                    Split::Val
                } else {
                    Split::Test
                };
            }
            for ((id, source), split) in sources.into_iter().zip(split_of) {
                instances.push(Instance {
                    id,
                    category,
                    split,
                    source,
                });
            }
        }
        Ok(AssetLibrary { instances })
    }

    /// Instances of a category available to a split selection, in library order.
    pub fn pool(&self, category: Category, selection: SplitSelection) -> Vec<&Instance> {
        self.instances
            .iter()
            .filter(|i| i.category == category && selection.includes(i.split))
            .collect()
    }
}

/// Deterministic per-file target size for loaded meshes.
pub(crate) fn sampled_size(category: Category, library_seed: u64, key: &str) -> f32 {
    let mut h = 0u64;
    for b in key.bytes() {
        h = crate::random::mix64(h ^ u64::from(b));
    }
    let (lo, hi) = category.size_range_m();
    Rng::derived(library_seed, "size", h).uniform_f32(lo, hi)
}

/// Lists `dir` entries sorted by name (deterministic across file systems).
pub(crate) fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>, AssetError> {
    let read = std::fs::read_dir(dir).map_err(|e| AssetError::Read {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })?;
    let mut out: Vec<PathBuf> = read.filter_map(|e| e.ok().map(|e| e.path())).collect();
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_sizes_follow_largest_remainder() {
        assert_eq!(split_sizes(66, [0.75, 0.10, 0.15]), [49, 7, 10]);
        assert_eq!(split_sizes(10, [0.75, 0.10, 0.15]), [8, 1, 1]);
        assert_eq!(split_sizes(3, [0.75, 0.10, 0.15]), [2, 0, 1]);
        for n in 0..200 {
            assert_eq!(split_sizes(n, [0.75, 0.10, 0.15]).iter().sum::<usize>(), n);
        }
    }

    #[test]
    fn procedural_instances_are_in_size_range_and_distinct() {
        for category in Category::ALL {
            let (lo, hi) = category.size_range_m();
            let mut seen = Vec::new();
            for i in 0..66 {
                let params = ProceduralParams::sample(category, 2019, i);
                let asset = AssetSource::Procedural { index: i, params }.build().unwrap();
                let b = asset.mesh.bounds();
                let longest = b.size().x.max(b.size().y);
                assert!(
                    longest >= lo * 0.97 && longest <= hi * 1.05,
                    "{category:?} {i}: longest side {longest}"
                );
                assert!(b.min.z.abs() < 1e-6, "{category:?} {i} not on the table");
                assert!(b.center().x.abs() < 1e-5 && b.center().y.abs() < 1e-5);
                assert!(b.size().z < 0.12, "{category:?} {i}: height {}", b.size().z);
                let size = b.size() * 1e5;
                let key = (asset.mesh.triangle_count(), size.x as i64, size.y as i64, size.z as i64);
                assert!(!seen.contains(&key), "{category:?} {i} duplicates an earlier instance");
                seen.push(key);
            }
        }
    }

    #[test]
    fn library_split_is_deterministic_and_disjoint() {
        let config = AssetsConfig::default();
        let a = AssetLibrary::from_config(&config).unwrap();
        let b = AssetLibrary::from_config(&config).unwrap();
        for category in Category::ALL {
            let counts = Split::ALL.map(|s| a.pool(category, s.into()).len());
            assert_eq!(counts, [49, 7, 10]);
            assert_eq!(a.pool(category, SplitSelection::All).len(), 66);
        }
        for (x, y) in a.instances.iter().zip(&b.instances) {
            assert_eq!((&x.id, x.split), (&y.id, y.split));
        }
    }
}
