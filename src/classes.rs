//! The class table of CONVENTIONS.md: ids, names and preview colours.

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
    pub id: u8,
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

/// Preview colour of a label (black for `NO_LABEL` or unknown ids).
pub fn class_color(label: u8) -> [u8; 3] {
    CLASS_COLORS.get(label as usize).copied().unwrap_or([0, 0, 0])
}
