//! The class table of the data contract (docs/conventions.md): ids, names,
//! preview colours, and the object [`Category`] behind each non-surface class.

use serde::{Deserialize, Serialize};

/// Number of semantic classes, C.
pub const NUM_CLASSES: usize = 4;

/// Label of unobserved / invalid / unlabelled pixels and vertices.
pub const NO_LABEL: u8 = 255;

/// Class id of the table top.
pub const SURFACE: u8 = 0;

/// Class names indexed by id.
pub const CLASS_NAMES: [&str; NUM_CLASSES] = ["surface", "remote_control", "keyboard", "model_plane"];

/// Preview colours (sRGB) indexed by class id; `NO_LABEL` previews black.
pub const CLASS_COLORS: [[u8; 3]; NUM_CLASSES] = [[90, 90, 90], [230, 60, 40], [40, 140, 230], [250, 200, 30]];

/// One row of the class table, as written into every meta.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassEntry {
    /// The class id.
    pub id: u8,
    /// The class name.
    pub name: String,
}

/// The class table as JSON rows.
pub fn class_table() -> Vec<ClassEntry> {
    CLASS_NAMES
        .iter()
        .enumerate()
        .map(|(id, name)| ClassEntry {
            id: id as u8,
            name: (*name).to_string(),
        })
        .collect()
}

/// Name of [`NO_LABEL`] in class tables that list it.
pub const NO_LABEL_NAME: &str = "no_label";

/// The class table with [`NO_LABEL`] as its last row, for files whose
/// values can be 255 (height maps).
pub fn class_table_with_no_label() -> Vec<ClassEntry> {
    let mut t = class_table();
    t.push(ClassEntry {
        id: NO_LABEL,
        name: NO_LABEL_NAME.to_string(),
    });
    t
}

/// Preview colour of a label (black for `NO_LABEL` or unknown ids).
pub fn class_color(label: u8) -> [u8; 3] {
    CLASS_COLORS.get(label as usize).copied().unwrap_or([0, 0, 0])
}

/// An object category; its class id is its row of the class table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Category {
    /// Remote controls (class 1).
    RemoteControl,
    /// Computer keyboards (class 2).
    Keyboard,
    /// Model aeroplanes (class 3).
    ModelPlane,
}

impl Category {
    /// Every category, in class-id order.
    pub const ALL: [Category; 3] = [Category::RemoteControl, Category::Keyboard, Category::ModelPlane];

    /// The category's class id.
    pub fn class_id(self) -> u8 {
        match self {
            Category::RemoteControl => 1,
            Category::Keyboard => 2,
            Category::ModelPlane => 3,
        }
    }

    /// The class name (as in the class table).
    pub fn name(self) -> &'static str {
        CLASS_NAMES[self.class_id() as usize]
    }

    /// Real-world size range of the longest horizontal extent (metres).
    pub fn size_range_m(self) -> (f32, f32) {
        match self {
            Category::RemoteControl => (0.15, 0.25),
            Category::Keyboard => (0.30, 0.45),
            Category::ModelPlane => (0.15, 0.40),
        }
    }

    /// ShapeNetCore synset id of the category.
    pub fn shapenet_synset(self) -> &'static str {
        match self {
            Category::RemoteControl => "04074963",
            Category::Keyboard => "03085013",
            Category::ModelPlane => "02691156",
        }
    }
}
