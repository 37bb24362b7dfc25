//! JSON files: pretty-printed, struct fields in declaration order, maps as
//! sorted `BTreeMap`s, a trailing newline; reads name the file, line and
//! column of a problem.

use std::path::Path;

use serde::{Serialize, de::DeserializeOwned};

use super::{IoError, read_file, write_atomic};

/// Pretty JSON of `value`, as the writers write it (serialisation of our types cannot fail).
pub fn to_string<T: Serialize>(value: &T) -> String {
    let mut s = serde_json::to_string_pretty(value).expect("JSON serialisation of viewmap types cannot fail");
    s.push('\n');
    s
}

/// Writes `value` as JSON atomically.
pub fn write<T: Serialize>(path: &Path, value: &T) -> Result<(), IoError> {
    write_atomic(path, to_string(value).as_bytes())
}

/// Reads JSON into `T`, naming the file in errors.
pub fn read<T: DeserializeOwned>(path: &Path) -> Result<T, IoError> {
    let bytes = read_file(path)?;
    serde_json::from_slice(&bytes).map_err(|e| IoError::new(path, format!("invalid JSON: {e}")))
}
