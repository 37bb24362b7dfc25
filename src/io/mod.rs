//! The data contract in code (docs/conventions.md): readers and writers for
//! OpenEXR depth/height, 8/16-bit PNG, JSON, binary PLY and TUM
//! trajectories, atomic writes of files and folders, colourised previews.
//! Formats only: which files a scene folder holds is the dataset's
//! (`dataset::scene_folder`).
//!
//! Every writer produces bytes that depend only on its input (no
//! timestamps, fixed key order, sequential EXR blocks in increasing line
//! order), so equal inputs give byte-identical files.

pub mod exr;
pub mod json;
pub mod npy;
pub mod ply;
pub mod png;
pub mod preview;
pub mod tum;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// An I/O or format error, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// A file could not be read or written, or is malformed.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

impl IoError {
    /// An error about the file at `path`.
    pub fn new(path: &Path, reason: impl std::fmt::Display) -> IoError {
        IoError::File {
            path: path.to_path_buf(),
            reason: reason.to_string(),
        }
    }
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

fn temp_sibling(path: &Path, tag: &str) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    path.with_file_name(format!(".{name}.{tag}-{}-{n}", std::process::id()))
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder,
/// then a rename, so readers see the old file or the complete new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    let tmp = temp_sibling(path, "tmp");
    std::fs::write(&tmp, bytes).map_err(|e| IoError::new(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        IoError::new(path, e)
    })
}

/// Reads a whole file, naming it in the error.
pub fn read_file(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|e| IoError::new(path, e))
}

/// A folder that appears at its final path only when complete: written as a
/// hidden sibling, renamed into place by [`StagedDir::commit`], and removed
/// if dropped uncommitted (an error or panic leaves nothing behind).
pub struct StagedDir {
    staging: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Starts staging `target` (whose parent is created if needed).
    pub fn new(target: &Path) -> Result<StagedDir, IoError> {
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| IoError::new(&parent, e))?;
        let staging = temp_sibling(target, "partial");
        std::fs::create_dir_all(&staging).map_err(|e| IoError::new(&staging, e))?;
        Ok(StagedDir {
            staging,
            target: target.to_path_buf(),
            committed: false,
        })
    }

    /// Where to write the folder's contents.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// Creates a sub-folder of the staged folder.
    pub fn subdir(&self, name: &str) -> Result<PathBuf, IoError> {
        let p = self.staging.join(name);
        std::fs::create_dir_all(&p).map_err(|e| IoError::new(&p, e))?;
        Ok(p)
    }

    /// Moves the folder into place, replacing an existing one at the target.
    pub fn commit(mut self) -> Result<PathBuf, IoError> {
        if self.target.exists() {
            let old = temp_sibling(&self.target, "old");
            std::fs::rename(&self.target, &old).map_err(|e| IoError::new(&self.target, e))?;
            std::fs::rename(&self.staging, &self.target).map_err(|e| IoError::new(&self.target, e))?;
            std::fs::remove_dir_all(&old).map_err(|e| IoError::new(&old, e))?;
        } else {
            std::fs::rename(&self.staging, &self.target).map_err(|e| IoError::new(&self.target, e))?;
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staged_dir_appears_only_on_commit() {
        let root = tempfile::tempdir().unwrap();
        let target = root.path().join("out");
        {
            let staged = StagedDir::new(&target).unwrap();
            std::fs::write(staged.path().join("a.txt"), b"x").unwrap();
            assert!(!target.exists());
        } // dropped: nothing left behind
        assert_eq!(std::fs::read_dir(root.path()).unwrap().count(), 0);
        let staged = StagedDir::new(&target).unwrap();
        write_atomic(&staged.path().join("a.txt"), b"y").unwrap();
        staged.commit().unwrap();
        assert_eq!(std::fs::read(target.join("a.txt")).unwrap(), b"y");
        // Replacing an existing folder.
        let staged = StagedDir::new(&target).unwrap();
        write_atomic(&staged.path().join("b.txt"), b"z").unwrap();
        staged.commit().unwrap();
        assert!(!target.join("a.txt").exists() && target.join("b.txt").exists());
        assert_eq!(std::fs::read_dir(root.path()).unwrap().count(), 1);
    }
}
