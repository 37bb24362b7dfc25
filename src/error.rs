//! The library's error type: every failure names the file, key or value
//! at fault, so the CLI can print it and exit non-zero.

use crate::assets::AssetError;
use crate::config::ConfigError;
use crate::io::IoError;
use crate::scene::SceneError;

/// The library's error: what went wrong, naming the file or the key.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration problem.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A scene problem.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// An asset problem.
    #[error(transparent)]
    Asset(#[from] AssetError),
    /// A file problem.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A GPU problem.
    #[error(transparent)]
    Gpu(#[from] crate::render::gpu::GpuError),
    /// A request that cannot be met, explained.
    #[error("{0}")]
    Usage(String),
}

/// The library's result.
pub type Result<T, E = Error> = std::result::Result<T, E>;
