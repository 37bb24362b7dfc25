//! Shards: `--shard K/N` takes scenes i with i mod N == K. Without the flag
//! the shard comes from a Slurm job array (`SLURM_ARRAY_TASK_ID`,
//! `SLURM_ARRAY_TASK_COUNT`, minus `SLURM_ARRAY_TASK_MIN`) or a Kubernetes
//! Indexed Job (`JOB_COMPLETION_INDEX` with `VIEWMAP_SHARD_COUNT`).

use std::str::FromStr;

use crate::error::Error;

/// One shard of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// This shard, K (0-based).
    pub index: u32,
    /// Shards, N.
    pub count: u32,
}

impl Shard {
    /// One shard holding everything.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Whether scene `scene_index` belongs to this shard (index mod N == K).
    pub fn owns(&self, scene_index: u32) -> bool {
        scene_index % self.count == self.index
    }

    fn checked(index: u32, count: u32, source: &str) -> Result<Shard, Error> {
        if count == 0 || index >= count {
            return Err(Error::Usage(format!(
                "{source}: shard {index}/{count} is invalid (need 0 <= K < N)"
            )));
        }
        Ok(Shard { index, count })
    }

    /// The shard from the environment of a Slurm array or an Indexed Job.
    pub fn from_env(var: impl Fn(&str) -> Option<String>) -> Result<Option<Shard>, Error> {
        let num = |name: &str| -> Result<Option<u32>, Error> {
            match var(name) {
                None => Ok(None),
                Some(v) => v
                    .trim()
                    .parse::<u32>()
                    .map(Some)
                    .map_err(|_| Error::Usage(format!("environment variable {name}={v:?} is not a number"))),
            }
        };
        if let (Some(id), Some(count)) = (num("SLURM_ARRAY_TASK_ID")?, num("SLURM_ARRAY_TASK_COUNT")?) {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let index = id
                .checked_sub(min)
                .ok_or_else(|| Error::Usage("SLURM_ARRAY_TASK_ID < SLURM_ARRAY_TASK_MIN".into()))?;
            return Shard::checked(index, count, "Slurm array").map(Some);
        }
        if let Some(index) = num("JOB_COMPLETION_INDEX")? {
            let count = num("VIEWMAP_SHARD_COUNT")?.ok_or_else(|| {
                Error::Usage(
                    "JOB_COMPLETION_INDEX is set but VIEWMAP_SHARD_COUNT (the Job's completions) is not".into(),
                )
            })?;
            return Shard::checked(index, count, "Indexed Job").map(Some);
        }
        Ok(None)
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Shard, String> {
        let (k, n) = s.split_once('/').ok_or_else(|| format!("'{s}' is not K/N"))?;
        let k: u32 = k.trim().parse().map_err(|_| format!("'{s}': K is not a number"))?;
        let n: u32 = n.trim().parse().map_err(|_| format!("'{s}': N is not a number"))?;
        Shard::checked(k, n, "--shard").map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_environment() {
        assert_eq!("2/5".parse::<Shard>().unwrap(), Shard { index: 2, count: 5 });
        assert!("5/5".parse::<Shard>().is_err());
        assert!("x/2".parse::<Shard>().is_err());
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string())
        };
        let slurm = Shard::from_env(env(&[
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "2"),
        ]));
        assert_eq!(slurm.unwrap(), Some(Shard { index: 2, count: 3 }));
        let k8s = Shard::from_env(env(&[("JOB_COMPLETION_INDEX", "1"), ("VIEWMAP_SHARD_COUNT", "4")]));
        assert_eq!(k8s.unwrap(), Some(Shard { index: 1, count: 4 }));
        assert!(Shard::from_env(env(&[("JOB_COMPLETION_INDEX", "1")])).is_err());
        assert_eq!(Shard::from_env(env(&[])).unwrap(), None);
        let s = Shard { index: 1, count: 3 };
        assert_eq!((0..9).filter(|&i| s.owns(i)).collect::<Vec<_>>(), vec![1, 4, 7]);
    }
}
