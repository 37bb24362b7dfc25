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

/// `--export`: annotation formats written beside the images.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormat {
    /// COCO instance annotations (RLE masks, boxes, areas) of the views and
    /// the crops.
    Coco,
}

/// The shard from the environment of an array job (SLURM, Kubernetes
/// indexed jobs), when no `--shard` was given.
pub fn shard_or_env(shard: Option<Shard>) -> anyhow::Result<Option<Shard>> {
    Ok(match shard {
        Some(s) => Some(s),
        None => Shard::from_env(|k| std::env::var(k).ok())?,
    })
}

/// A flag value that must be a finite number >= 0 (noise levels, decay
/// rates): NaN, infinities and negatives are refused, naming the flag.
pub fn non_negative_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(v) => Err(format!("must be a finite number >= 0, got {v}")),
        Err(e) => Err(e.to_string()),
    }
}

/// A flag value that must be a finite number > 0.
pub fn positive_f32(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("must be a finite number > 0, got {v}")),
        Err(e) => Err(e.to_string()),
    }
}

/// A count that must be at least 1 (frames, samples per pixel, threads,
/// batch sizes): `value_parser = at_least_one::<u32>`.
pub fn at_least_one<T: std::str::FromStr<Err = std::num::ParseIntError> + PartialEq + From<u8>>(
    s: &str,
) -> Result<T, String> {
    match s.parse::<T>() {
        Ok(v) if v == T::from(0) => Err("must be at least 1".into()),
        Ok(v) => Ok(v),
        Err(e) => Err(e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numeric_flags_refuse_nan_negatives_and_zero_counts() {
        for bad in ["nan", "NaN", "inf", "-0.1", "x"] {
            assert!(non_negative_f64(bad).is_err(), "{bad}");
        }
        assert_eq!(non_negative_f64("0.003"), Ok(0.003));
        assert!(positive_f32("0").is_err() && positive_f32("nan").is_err());
        assert!(at_least_one::<u32>("0").is_err() && at_least_one::<u32>("-1").is_err());
        assert_eq!(at_least_one::<u32>("12"), Ok(12));
        assert!(at_least_one::<usize>("0").is_err() && at_least_one::<u64>("0").is_err());
    }
}
