//! `[assets]`: where each category's instances come from, how many there
//! are and how they split into train / val / test.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{Category, UpAxis};
use crate::settings::{Checker, ConfigError};

/// Where a category's instances come from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case", deny_unknown_fields)]
pub enum CategorySource {
    /// viewmap's procedural generator (the default).
    #[default]
    Procedural,
    /// A ShapeNetCore folder: `root/<synset>/<model_id>/models/model_normalized.obj`.
    Shapenet {
        /// The ShapeNetCore.v2 folder (holding the synset folders).
        root: PathBuf,
    },
    /// A folder of .obj / .gltf / .glb files.
    Folder {
        /// The folder of mesh files.
        path: PathBuf,
        /// Which axis of the files points up (ShapeNet and glTF: y).
        #[serde(default = "default_up")]
        up: UpAxis,
    },
}

fn default_up() -> UpAxis {
    UpAxis::Z
}

/// `[assets]`: the instance library.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssetsConfig {
    /// Seed of the procedural library and of the instance split.
    pub library_seed: u64,
    /// Instances per category (the seed paper uses 66).
    pub instances_per_category: u32,
    /// Train / val / test fractions of each category's instances.
    pub split_fractions: [f64; 3],
    /// Where remote controls come from.
    pub remote_control: CategorySource,
    /// Where keyboards come from.
    pub keyboard: CategorySource,
    /// Where model planes come from.
    pub model_plane: CategorySource,
}

impl Default for AssetsConfig {
    fn default() -> Self {
        AssetsConfig {
            library_seed: 2019,
            instances_per_category: 66,
            split_fractions: [0.75, 0.10, 0.15],
            remote_control: CategorySource::Procedural,
            keyboard: CategorySource::Procedural,
            model_plane: CategorySource::Procedural,
        }
    }
}

impl AssetsConfig {
    /// Where `category`'s instances come from.
    pub fn source(&self, category: Category) -> &CategorySource {
        match category {
            Category::RemoteControl => &self.remote_control,
            Category::Keyboard => &self.keyboard,
            Category::ModelPlane => &self.model_plane,
        }
    }
}

impl AssetsConfig {
    /// Checks the section's ranges; errors name the key.
    pub(crate) fn validate(&self, c: &Checker) -> Result<(), ConfigError> {
        c.at_least("assets.instances_per_category", self.instances_per_category.into(), 1)?;
        if self.split_fractions.iter().any(|f| !f.is_finite() || *f < 0.0)
            || self.split_fractions.iter().sum::<f64>() <= 0.0
        {
            return Err(c.fail(
                "assets.split_fractions",
                format!(
                    "must be three non-negative numbers with a positive sum, got {:?}",
                    self.split_fractions
                ),
            ));
        }
        Ok(())
    }
}
