//! The `fit-hybrid` command: the hybrid's pooling weights fitted on a
//! validation bench run's final maps.

use std::path::PathBuf;

use clap::Args;

use viewmap::bench::hybrid_fit::fit;

#[derive(Args)]
pub struct FitHybridArgs {
    /// A finished `viewmap bench` folder of validation scenes (`[bench] split = "val"`).
    #[arg(long, value_name = "DIR")]
    bench: PathBuf,
    /// The pair to fit (default: the first pair its results combine).
    #[arg(long, value_name = "NAME")]
    pair: Option<String>,
    /// Where to write the fit (JSON); name it in the model set's pairs.toml as `hybrid = "FILE"`.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

pub fn run(args: FitHybridArgs) -> anyhow::Result<()> {
    let f = fit(&args.bench, args.pair.as_deref())?;
    viewmap::io::json::write(&args.out, &f)?;
    let p = &f.pooling;
    let v = &f.validation;
    println!(
        "pair {} on {} validation scenes ({} vertices, every {}th, {} map probabilities):",
        f.fitted_on.pair,
        f.fitted_on.scenes.len(),
        f.fitted_on.vertices,
        f.fitted_on.vertex_stride,
        f.fitted_on.map_probabilities
    );
    println!(
        "  pooling: view weight {:.4}, temper {:.2}, map weight {:.4}",
        p.view_weight, p.temper, p.map_weight
    );
    println!(
        "  validation mIoU {:.4} (view-based {:.4}, map network {:.4}); NLL {:.4} nats, ECE {}",
        v.miou,
        v.view_miou,
        v.map_miou,
        v.nll,
        v.ece.map_or("–".to_string(), |e| format!("{e:.4}"))
    );
    println!("  -> {}", args.out.display());
    Ok(())
}
