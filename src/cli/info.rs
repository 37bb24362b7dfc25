//! The `info` command: GPU adapters, the backend, the bundled models.

use std::path::PathBuf;

use clap::Args;

use viewmap::render::Backend;

#[derive(Args)]
pub struct InfoArgs {
    /// Describe this model file (architecture, training, accuracy) instead.
    #[arg(long)]
    model: Option<PathBuf>,
}

pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    if let Some(path) = args.model {
        let model = viewmap::segnet::Model::load(&path)?;
        print!("{}: {}", path.display(), model.summary());
        return Ok(());
    }
    let adapters = viewmap::render::gpu::list_adapters();
    if adapters.is_empty() {
        println!("no GPU adapters found (on Debian, `apt install mesa-vulkan-drivers` gives the software llvmpipe)");
    }
    for a in &adapters {
        println!(
            "adapter: {} | {} | {}{} | {}",
            a.name,
            a.backend,
            a.device_type,
            if a.software { " (software)" } else { "" },
            a.driver
        );
    }
    match Backend::Auto.resolve()? {
        viewmap::render::ResolvedBackend::Gpu(ctx) => println!("--backend auto uses the GPU: {}", ctx.adapter.name),
        viewmap::render::ResolvedBackend::Cpu => println!("--backend auto uses the CPU tracer"),
    }
    println!("rayon threads: {}", rayon::current_num_threads());
    for task in [viewmap::segnet::Task::View, viewmap::segnet::Task::Map] {
        let path = viewmap::segnet::label::bundled_model_path(task);
        match viewmap::segnet::Model::load_for(&path, task) {
            Ok(model) => print!("bundled {}: {}", path.display(), model.summary()),
            Err(e) => println!("bundled {task:?} model: {e}"),
        }
    }
    Ok(())
}
