//! Flags that several commands share, defined once and flattened into each.

use clap::Args;
use viewmap::dataset::Shard;
use viewmap::render::Backend;

/// `--backend`: which tracer renders.
#[derive(Args, Clone, Copy, Debug)]
pub struct BackendFlag {
    /// Renderer: the CPU tracer (reference), the GPU tracer, or a hardware GPU if present.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
}

/// The shard from the environment of an array job (SLURM, Kubernetes
/// indexed jobs), when no `--shard` was given.
pub fn shard_or_env(shard: Option<Shard>) -> anyhow::Result<Option<Shard>> {
    Ok(match shard {
        Some(s) => Some(s),
        None => Shard::from_env(|k| std::env::var(k).ok())?,
    })
}
