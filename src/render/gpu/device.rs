//! Device set-up: finding adapters, the wgpu device and queue, the
//! pipelines and their bind-group layout, and the errors of the GPU path.

use std::sync::{Arc, Mutex};

use super::layout::{MAX_AREA_LIGHTS, MAX_LIGHTS, shader_source};

/// Storage buffers the path pipelines bind in one shader stage.
const PATH_STORAGE_BUFFERS: u32 = 9;

/// GPU problems, each with a clear message.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (install a Vulkan driver, e.g. Debian's mesa-vulkan-drivers for the software llvmpipe)"
    )]
    /// No adapter was found.
    NoAdapter,
    /// Only a software adapter was found (and software was not allowed).
    #[error("the GPU adapter {0} is a software renderer; --backend auto uses the CPU tracer instead")]
    SoftwareOnly(String),
    /// The device could not be created.
    #[error("could not open the GPU device: {0}")]
    Device(String),
    /// The GPU ran out of memory.
    #[error("GPU out of memory: {0}")]
    OutOfMemory(String),
    /// The shader or a pipeline failed validation.
    #[error("GPU error: {0}")]
    Validation(String),
    /// The device was lost.
    #[error("the GPU device was lost: {0}")]
    Lost(String),
    /// Reading results back failed.
    #[error("reading results back from the GPU failed: {0}")]
    Readback(String),
    /// The scene needs something the GPU path does not do.
    #[error("{0}")]
    Unsupported(String),
    /// The scene has more lights than the shader holds.
    #[error("the scene has {0} lights; the GPU path supports at most {MAX_LIGHTS}")]
    TooManyLights(usize),
    /// The scene has more area lights than the shader holds.
    #[error("the scene has {0} area lights; the GPU path integrator supports at most {MAX_AREA_LIGHTS}")]
    TooManyAreaLights(usize),
}

/// A description of one adapter.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    /// The adapter's name.
    pub name: String,
    /// Its API (Vulkan, Metal, DX12).
    pub backend: String,
    /// Discrete, integrated, CPU, ...
    pub device_type: String,
    /// The driver and its version.
    pub driver: String,
    /// True for software rasterisers such as llvmpipe.
    pub software: bool,
}

fn summarize(info: &wgpu::AdapterInfo) -> AdapterSummary {
    AdapterSummary {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
        software: info.device_type == wgpu::DeviceType::Cpu,
    }
}

pub(super) fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12,
        ..wgpu::InstanceDescriptor::new_without_display_handle_from_env()
    })
}

/// Every adapter wgpu finds.
pub fn list_adapters() -> Vec<AdapterSummary> {
    let instance = instance();
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| summarize(&a.get_info()))
        .collect()
}

/// An open device with the tracer's pipelines.
pub struct GpuContext {
    pub(super) device: wgpu::Device,
    pub(super) queue: wgpu::Queue,
    /// The adapter in use.
    pub adapter: AdapterSummary,
    pub(super) layout: wgpu::BindGroupLayout,
    pub(super) view_pipeline: wgpu::ComputePipeline,
    pub(super) ortho_pipeline: wgpu::ComputePipeline,
    /// The path integrator's own bind group (group 1): its uniform and the
    /// environment's tables.
    pub(super) path_layout: wgpu::BindGroupLayout,
    /// The path integrator's view and height-map pipelines, or why the
    /// adapter cannot run them.
    pub(super) path_pipelines: Result<(wgpu::ComputePipeline, wgpu::ComputePipeline), String>,
    pub(super) lost: Arc<Mutex<Option<String>>>,
    pub(super) max_binding: u64,
}

pub(super) fn storage(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

pub(super) fn uniform(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl GpuContext {
    /// Opens the preferred adapter; `allow_software` accepts llvmpipe-like
    /// CPU adapters (tests, `--backend gpu`), otherwise they are refused.
    pub fn new(allow_software: bool) -> Result<GpuContext, GpuError> {
        let instance = instance();
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|_| GpuError::NoAdapter)?;
        let summary = summarize(&adapter.get_info());
        if summary.software && !allow_software {
            return Err(GpuError::SoftwareOnly(summary.name));
        }
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("viewmap"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        let lost = Arc::new(Mutex::new(None));
        let flag = lost.clone();
        device.set_device_lost_callback(move |reason, message| {
            *flag.lock().expect("no poisoning") = Some(format!("{reason:?}: {message}"));
        });
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("trace.wgsl"),
            source: wgpu::ShaderSource::Wgsl(shader_source().into()),
        });
        let mut entries: Vec<wgpu::BindGroupLayoutEntry> = (0..6).map(|b| storage(b, true)).collect();
        entries.push(uniform(6));
        entries.push(storage(7, true));
        entries.push(uniform(8));
        entries.push(storage(9, false));
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("trace"),
            entries: &entries,
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("trace"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let view_pipeline = pipeline("view_main");
        let ortho_pipeline = pipeline("ortho_main");
        let path_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("path"),
            entries: &[uniform(0), storage(1, true)],
        });
        // The path pipelines bind one storage buffer more than the tracer's
        // eight (the environment's tables), which the smallest adapters lack.
        let path_pipelines = if limits.max_storage_buffers_per_shader_stage >= PATH_STORAGE_BUFFERS {
            let path_pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("path"),
                bind_group_layouts: &[Some(&layout), Some(&path_layout)],
                immediate_size: 0,
            });
            let pipeline = |entry: &str| {
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: Some(&path_pipeline_layout),
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                })
            };
            Ok((pipeline("path_view_main"), pipeline("path_ortho_main")))
        } else {
            Err(format!(
                "the GPU adapter {} binds {} storage buffers per shader, and the path integrator needs {PATH_STORAGE_BUFFERS}; render with --backend cpu",
                summary.name, limits.max_storage_buffers_per_shader_stage
            ))
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Validation(e.to_string()));
        }
        Ok(GpuContext {
            device,
            queue,
            adapter: summary,
            layout,
            view_pipeline,
            ortho_pipeline,
            path_layout,
            path_pipelines,
            lost,
            max_binding: limits.max_storage_buffer_binding_size.min(limits.max_buffer_size),
        })
    }

    pub(super) fn check_lost(&self) -> Result<(), GpuError> {
        match self.lost.lock().expect("no poisoning").as_ref() {
            Some(m) => Err(GpuError::Lost(m.clone())),
            None => Ok(()),
        }
    }
}
