//! Choosing a renderer: the CPU tracer, or the GPU tracer on a wgpu
//! adapter, behind one interface for the dataset pipeline.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::gpu::{GpuContext, GpuError, GpuScene};
use super::{CpuTracer, Frame, HeightMapImage};
use crate::geometry::{Grid, Intrinsics, Pose};

/// Which renderer makes the images.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// The CPU tracer (the reference).
    Cpu,
    /// The GPU tracer on the preferred adapter (software adapters included).
    Gpu,
    /// A hardware GPU adapter if there is one, otherwise the CPU tracer.
    Auto,
}

/// A backend once chosen: the CPU, or an open GPU device.
#[derive(Clone)]
pub enum ResolvedBackend {
    /// The CPU tracer.
    Cpu,
    /// The GPU tracer on this device.
    Gpu(Arc<GpuContext>),
}

impl ResolvedBackend {
    /// `cpu` or `gpu`, as datasets record it.
    pub fn name(&self) -> &'static str {
        match self {
            ResolvedBackend::Cpu => "cpu",
            ResolvedBackend::Gpu(_) => "gpu",
        }
    }
}

impl Backend {
    /// Opens the backend. `Auto` falls back to the CPU (saying why on
    /// stderr) when there is no hardware adapter; `Gpu` fails instead.
    pub fn resolve(self) -> Result<ResolvedBackend, GpuError> {
        match self {
            Backend::Cpu => Ok(ResolvedBackend::Cpu),
            Backend::Gpu => Ok(ResolvedBackend::Gpu(Arc::new(GpuContext::new(true)?))),
            Backend::Auto => match GpuContext::new(false) {
                Ok(ctx) => Ok(ResolvedBackend::Gpu(Arc::new(ctx))),
                Err(e) => {
                    eprintln!("note: --backend auto: {e}; rendering on the CPU");
                    Ok(ResolvedBackend::Cpu)
                }
            },
        }
    }
}

/// A scene ready to render on the chosen backend. The CPU tracer is always
/// there: visibility queries and the GPU's scene buffers come from it.
pub struct Renderer {
    /// The CPU tracer (it holds the world and BVH the GPU path uploads).
    pub tracer: CpuTracer,
    gpu: Option<(Arc<GpuContext>, GpuScene)>,
}

impl Renderer {
    /// A renderer of `tracer`'s world on `backend`.
    pub fn new(tracer: CpuTracer, backend: &ResolvedBackend) -> Result<Renderer, GpuError> {
        let gpu = match backend {
            ResolvedBackend::Cpu => None,
            ResolvedBackend::Gpu(ctx) => {
                let scene = GpuScene::new(ctx, &tracer)?;
                Some((ctx.clone(), scene))
            }
        };
        Ok(Renderer { tracer, gpu })
    }

    /// The GPU context and scene, when rendering on the GPU.
    pub fn gpu(&self) -> Option<(&GpuContext, &GpuScene)> {
        self.gpu.as_ref().map(|(c, s)| (c.as_ref(), s))
    }

    /// `cpu` or `gpu`.
    pub fn backend_name(&self) -> &'static str {
        if self.gpu.is_some() { "gpu" } else { "cpu" }
    }

    /// Renders views; view i uses sample-hash view index `first_view + i`.
    pub fn render_views(
        &self,
        k: &Intrinsics,
        poses: &[Pose],
        spp: u32,
        seed: u32,
        first_view: u32,
    ) -> Result<Vec<Frame>, GpuError> {
        let mut frames = match &self.gpu {
            Some((ctx, scene)) => scene.render_views(ctx, k, poses, spp, seed, first_view)?,
            None => poses
                .iter()
                .enumerate()
                .map(|(i, p)| self.tracer.render_view(k, p, spp, seed, first_view + i as u32))
                .collect(),
        };
        // The depth sensor model runs on the CPU for either backend.
        for (i, frame) in frames.iter_mut().enumerate() {
            super::sensor::measure(&self.tracer, frame, seed, first_view + i as u32);
        }
        Ok(frames)
    }

    /// Renders the height map on `grid` with `spp` RGB samples per vertex.
    pub fn render_heightmap(&self, grid: &Grid, spp: u32, seed: u32) -> Result<HeightMapImage, GpuError> {
        match &self.gpu {
            Some((ctx, scene)) => scene.render_heightmap(ctx, grid, spp, seed),
            None => Ok(self.tracer.render_heightmap(grid, spp, seed)),
        }
    }

    /// Frames rendered per call when following a trajectory (the GPU wants
    /// batches; the CPU gains nothing from them).
    pub fn batch_size(&self) -> usize {
        if self.gpu.is_some() { 32 } else { 1 }
    }
}
