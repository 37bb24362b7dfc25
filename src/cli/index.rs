//! The `index` command: a dataset manifest rebuilt from its scene folders.

use std::path::PathBuf;

use clap::Args;

use viewmap::dataset::index;

#[derive(Args)]
pub struct IndexArgs {
    /// Dataset folder.
    dir: PathBuf,
    /// Re-hash every file instead of trusting the scene folders' SHA256SUMS.
    #[arg(long)]
    verify: bool,
}

pub fn run(args: IndexArgs) -> anyhow::Result<()> {
    let report = index(&args.dir, args.verify)?;
    println!("{} scenes indexed into {}", report.scenes, report.manifest.display());
    if !report.missing.is_empty() {
        println!("  {} scenes missing (e.g. {})", report.missing.len(), report.missing[0]);
    }
    for (name, why) in &report.corrupt {
        eprintln!("  {name}: {why}");
    }
    if !report.corrupt.is_empty() {
        anyhow::bail!(
            "{} scene folders are incomplete or corrupt; rerun `viewmap generate` to redo them",
            report.corrupt.len()
        );
    }
    Ok(())
}
