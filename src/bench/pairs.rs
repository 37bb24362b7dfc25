//! The model set of a comparison: `DIR/pairs.toml` lists (view network,
//! map network) pairs by name, with paths relative to DIR, and whether
//! each pair is matched (one recipe, one budget: `models/recipes/`) or a
//! best-effort pair of unequal budgets. Loading checks everything before a
//! bench writes anything: the file, its schema, unique names, relative
//! paths, and that every file is a model of the task its slot names.
//!
//! ```toml
//! [[pair]]
//! name = "matched-1"
//! view = "view-1.vmnet"
//! map = "map-1.vmnet"
//! matched = true
//! hybrid = "hybrid-1.json"   # optional: the hybrid's pooling, fitted on validation
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::hybrid_fit::{HybridFit, load_fit};
use crate::assets::Split;
use crate::checksum::sha256_hex;
use crate::error::{Error, Result};
use crate::fusion::pooling::Pooling;
use crate::io::{IoError, read_file};
use crate::scene::DepthSensor;
use crate::segnet::{Model, Task};
use crate::settings::ConfigError;

/// The file a model-set folder holds.
pub const PAIRS_FILE: &str = "pairs.toml";

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PairsFile {
    pair: Vec<PairEntry>,
}

/// One `[[pair]]` of pairs.toml.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairEntry {
    /// The pair's name in results and folders (letters, digits, `-`, `_`, `.`).
    pub name: String,
    /// The view network's file, relative to the set's folder.
    pub view: PathBuf,
    /// The map network's file, relative to the set's folder.
    pub map: PathBuf,
    /// Trained by one recipe with one budget (false: unequal budgets).
    pub matched: bool,
    /// The hybrid's pooling fitted on validation (`viewmap fit-hybrid`),
    /// relative to the set's folder; without it the hybrid admits map
    /// passes by the `[bench] hybrid_*` rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hybrid: Option<PathBuf>,
}

/// A loaded pair: its entry, both networks, and their paths and hashes.
#[derive(Clone, Debug)]
pub struct ModelPair {
    /// The entry as pairs.toml gives it.
    pub entry: PairEntry,
    /// The view network.
    pub view: Model,
    /// The map network.
    pub map: Model,
    /// The view network's path: the set's folder as given, joined with the entry's.
    pub view_path: PathBuf,
    /// The map network's path, likewise.
    pub map_path: PathBuf,
    /// SHA-256 of the view network's file.
    pub view_sha256: String,
    /// SHA-256 of the map network's file.
    pub map_sha256: String,
    /// The hybrid's fit, with its path and SHA-256.
    pub hybrid: Option<(HybridFit, PathBuf, String)>,
}

/// A network's training budget and provenance, side by side with its
/// pair's in results.json and report.md (from its file's records).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetworkBudget {
    /// Trainable parameters.
    pub parameters: usize,
    /// Forward FLOPs of one 240x320 pass.
    pub flops_per_pass: f64,
    /// Steps of its last training run (a fine-tuned model's earlier runs
    /// are in its start's record, `training.init`).
    pub steps: u64,
    /// Samples drawn by that run (steps x batch).
    pub samples_seen: u64,
    /// Training scenes it drew from (None: not recorded).
    pub training_scenes: Option<usize>,
    /// Wall time of that run (s).
    pub training_wall_s: f64,
    /// Its seed.
    pub training_seed: u64,
    /// Fine-tuned from another model (its budget comes on top).
    pub fine_tuned: bool,
    /// The depth sensor of its training views (None: not recorded).
    pub depth_sensor: Option<DepthSensor>,
    /// Splits that fed training, selection or calibration (None: not recorded).
    pub splits_seen: Option<Vec<Split>>,
    /// Splits it was only evaluated on (None: not recorded).
    pub evaluated_on: Option<Vec<Split>>,
}

/// One network of a pair as bench.json and results.json record it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetworkEntry {
    /// Its path: relative to the project root when inside it, else as given.
    pub path: String,
    /// SHA-256 of its file.
    pub sha256: String,
    /// Its budget and provenance.
    #[serde(flatten)]
    pub budget: NetworkBudget,
}

/// A pair as bench.json and results.json record it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairInfo {
    /// The pair's name.
    pub name: String,
    /// Trained by one recipe with one budget (false: unequal budgets).
    pub matched: bool,
    /// The view network.
    pub view: NetworkEntry,
    /// The map network.
    pub map: NetworkEntry,
    /// The hybrid's fitted pooling (None: the admission rule).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hybrid: Option<HybridInfo>,
}

/// A pair's hybrid fit as bench.json and results.json record it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HybridInfo {
    /// Its path, as [`recorded_path`] gives it.
    pub path: String,
    /// SHA-256 of its file.
    pub sha256: String,
    /// Its weights.
    pub pooling: Pooling,
    /// The validation scenes it was fitted on.
    pub fitted_on_scenes: Vec<u32>,
}

/// A path as results record it: relative to the project root when it lies
/// inside it (the bundled models), else as given, so results name no
/// folder of the machine that made them.
pub fn recorded_path(p: &Path) -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    p.strip_prefix(root).unwrap_or(p).display().to_string()
}

impl ModelPair {
    /// What bench.json and results.json record of the pair.
    pub fn info(&self) -> PairInfo {
        let entry = |path: &Path, sha256: &str, model: &Model| NetworkEntry {
            path: recorded_path(path),
            sha256: sha256.to_string(),
            budget: NetworkBudget::of(model),
        };
        PairInfo {
            name: self.entry.name.clone(),
            matched: self.entry.matched,
            view: entry(&self.view_path, &self.view_sha256, &self.view),
            map: entry(&self.map_path, &self.map_sha256, &self.map),
            hybrid: self.hybrid.as_ref().map(|(fit, path, sha256)| HybridInfo {
                path: recorded_path(path),
                sha256: sha256.clone(),
                pooling: fit.pooling,
                fitted_on_scenes: fit.fitted_on.scenes.clone(),
            }),
        }
    }
}

impl NetworkBudget {
    /// The budget a model file records.
    pub fn of(model: &Model) -> NetworkBudget {
        let t = &model.training;
        NetworkBudget {
            parameters: model.network.parameter_count(),
            flops_per_pass: model.network.arch.flops(240, 320),
            steps: t.steps,
            samples_seen: t.steps * t.batch as u64,
            training_scenes: t.train_scenes,
            training_wall_s: t.wall_s,
            training_seed: t.seed,
            fine_tuned: t.init.is_some(),
            depth_sensor: t.depth_sensor,
            splits_seen: model.splits.as_ref().map(|s| s.splits_seen.clone()),
            evaluated_on: model.splits.as_ref().map(|s| s.evaluated_on.clone()),
        }
    }
}

/// Reads `dir/pairs.toml` and every network it names; errors name the
/// file and the problem.
pub fn load_model_set(dir: &Path) -> Result<Vec<ModelPair>> {
    let path = dir.join(PAIRS_FILE);
    let text = String::from_utf8(read_file(&path)?).map_err(|_| IoError::new(&path, "is not UTF-8"))?;
    let file = path.display().to_string();
    let parse = |message: String| ConfigError::Parse {
        file: file.clone(),
        message,
    };
    let pairs: PairsFile = toml::from_str(&text).map_err(|e| parse(e.to_string().trim_end().to_string()))?;
    if pairs.pair.is_empty() {
        return Err(parse("lists no [[pair]]".into()).into());
    }
    for (i, entry) in pairs.pair.iter().enumerate() {
        check_entry(entry, &pairs.pair[..i]).map_err(|m| parse(format!("pair \"{}\": {m}", entry.name)))?;
    }
    pairs.pair.into_iter().map(|entry| load_pair(dir, entry)).collect()
}

/// The one pair of a run without a model set: `view` and `map` as given
/// (named `given`, or `bundled` when both are the bundled files), never
/// counted as matched.
pub fn single_pair(view_path: &Path, map_path: &Path, bundled: bool) -> Result<ModelPair> {
    let view = crate::segnet::label::load_model(Some(view_path), Task::View)?;
    let map = crate::segnet::label::load_model(Some(map_path), Task::Map)?;
    let hash = |p: &Path| -> Result<String> { Ok(sha256_hex(&read_file(p)?)) };
    Ok(ModelPair {
        entry: PairEntry {
            name: if bundled { "bundled" } else { "given" }.to_string(),
            view: view_path.to_path_buf(),
            map: map_path.to_path_buf(),
            matched: false,
            hybrid: None,
        },
        view_sha256: hash(view_path)?,
        map_sha256: hash(map_path)?,
        view,
        map,
        view_path: view_path.to_path_buf(),
        map_path: map_path.to_path_buf(),
        hybrid: None,
    })
}

/// A valid entry: a safe, new name and relative paths.
fn check_entry(entry: &PairEntry, before: &[PairEntry]) -> std::result::Result<(), String> {
    let safe = |c: char| c.is_ascii_alphanumeric() || "-_.".contains(c);
    if entry.name.is_empty() || !entry.name.chars().all(safe) || entry.name.starts_with('.') {
        return Err("a name needs letters, digits, '-', '_' or '.' (not first)".into());
    }
    if before.iter().any(|b| b.name == entry.name) {
        return Err("the name is used twice".into());
    }
    for (slot, p) in [("view", &entry.view), ("map", &entry.map)]
        .into_iter()
        .chain(entry.hybrid.as_ref().map(|h| ("hybrid", h)))
    {
        if p.is_absolute() {
            return Err(format!(
                "{slot} = \"{}\" is absolute; paths are relative to the folder of pairs.toml",
                p.display()
            ));
        }
    }
    Ok(())
}

fn load_pair(dir: &Path, entry: PairEntry) -> Result<ModelPair> {
    let (view_path, map_path) = (dir.join(&entry.view), dir.join(&entry.map));
    let load = |p: &Path, task: Task| -> Result<(Model, String)> {
        let bytes = read_file(p)?;
        let model = Model::from_bytes_for(p, &bytes, task).map_err(Error::from)?;
        Ok((model, sha256_hex(&bytes)))
    };
    let (view, view_sha256) = load(&view_path, Task::View)?;
    let (map, map_sha256) = load(&map_path, Task::Map)?;
    let hybrid = match &entry.hybrid {
        Some(h) => {
            let path = dir.join(h);
            let fit = load_fit(&path, &view_sha256, &map_sha256)?;
            Some((fit, path.clone(), sha256_hex(&read_file(&path)?)))
        }
        None => None,
    };
    Ok(ModelPair {
        hybrid,
        entry,
        view,
        map,
        view_path,
        map_path,
        view_sha256,
        map_sha256,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segnet::ArchConfig;
    use crate::segnet::Network;
    use crate::segnet::file::{InputSpec, Metrics, TrainingRecord};

    fn save(dir: &Path, name: &str, task: Task, seed: u64) {
        let arch = ArchConfig {
            widths: vec![4, 6],
            convs_per_stage: 1,
            ..Default::default()
        };
        let model = Model {
            task,
            network: Network::new(arch, seed),
            input: InputSpec::for_task(task),
            training: TrainingRecord::default(),
            metrics: Metrics::default(),
            calibration: None,
            splits: None,
        };
        model.save(&dir.join(name)).unwrap();
    }

    fn pair(name: &str, view: &str, map: &str, matched: bool) -> String {
        format!("[[pair]]\nname = \"{name}\"\nview = \"{view}\"\nmap = \"{map}\"\nmatched = {matched}\n")
    }

    fn error_with(dir: &Path, text: &str) -> String {
        std::fs::write(dir.join(PAIRS_FILE), text).unwrap();
        load_model_set(dir).unwrap_err().to_string()
    }

    /// The committed sets stay loadable: a changed bundled network would
    /// orphan their hybrid fits (refused as fitted for other networks).
    #[test]
    fn the_committed_model_sets_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/bundled-pooled");
        let set = load_model_set(&dir).unwrap();
        let (fit, _, _) = set[0].hybrid.as_ref().expect("the set names its fit");
        assert_eq!(fit.fitted_on.split, Split::Val);
        assert_eq!(set[0].info().view.path, "models/bundled-pooled/../view.vmnet");
    }

    #[test]
    fn a_model_set_loads_its_pairs_in_order_with_their_hashes() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for (i, seed) in [(1, 10), (2, 20)] {
            save(d, &format!("view-{i}.vmnet"), Task::View, seed);
            save(d, &format!("map-{i}.vmnet"), Task::Map, seed + 1);
        }
        let text = pair("matched-1", "view-1.vmnet", "map-1.vmnet", true)
            + &pair("unequal", "view-2.vmnet", "map-2.vmnet", false);
        std::fs::write(d.join(PAIRS_FILE), text).unwrap();
        let set = load_model_set(d).unwrap();
        assert_eq!(set.len(), 2);
        assert_eq!((set[0].entry.name.as_str(), set[0].entry.matched), ("matched-1", true));
        assert_eq!((set[1].entry.name.as_str(), set[1].entry.matched), ("unequal", false));
        assert_eq!(set[1].view_path, d.join("view-2.vmnet"));
        let bytes = std::fs::read(d.join("map-1.vmnet")).unwrap();
        assert_eq!(set[0].map_sha256, sha256_hex(&bytes));
        assert_eq!((set[0].view.task, set[0].map.task), (Task::View, Task::Map));
    }

    /// A budget is read from the file's records: parameters and FLOPs from
    /// the architecture, samples from steps x batch.
    #[test]
    fn budgets_come_from_the_model_records() {
        let dir = tempfile::tempdir().unwrap();
        save(dir.path(), "v.vmnet", Task::View, 3);
        let mut m = Model::load(&dir.path().join("v.vmnet")).unwrap();
        m.training.steps = 500;
        m.training.batch = 8;
        m.training.seed = 4;
        m.training.train_scenes = Some(125);
        m.training.depth_sensor = Some(DepthSensor::D405);
        let b = NetworkBudget::of(&m);
        assert_eq!((b.steps, b.samples_seen, b.training_seed), (500, 4000, 4));
        assert_eq!(
            (b.training_scenes, b.depth_sensor),
            (Some(125), Some(DepthSensor::D405))
        );
        assert_eq!(b.parameters, m.network.parameter_count());
        assert_eq!(b.flops_per_pass, m.network.arch.flops(240, 320));
        assert_eq!((b.splits_seen, b.fine_tuned), (None, false));
    }

    /// Every bad set is refused with the file and the problem named.
    #[test]
    fn bad_model_sets_name_the_file_and_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let e = load_model_set(d).unwrap_err().to_string();
        assert!(e.contains("pairs.toml"), "{e}");
        save(d, "view.vmnet", Task::View, 1);
        save(d, "map.vmnet", Task::Map, 2);
        let cases = [
            ("[[pair]]\nname = \"a\"\n", "missing field"),
            ("pair = []\n", "lists no [[pair]]"),
            (
                "[[pair]]\nname = \"a\"\nview = \"view.vmnet\"\nmap = \"map.vmnet\"\nmatched = true\nextra = 1\n",
                "extra",
            ),
            (
                &(pair("a", "view.vmnet", "map.vmnet", true) + &pair("a", "view.vmnet", "map.vmnet", true)),
                "used twice",
            ),
            (&pair("a/b", "view.vmnet", "map.vmnet", true), "a name needs"),
            (&pair("a", "/abs/view.vmnet", "map.vmnet", true), "is absolute"),
            (&pair("a", "missing.vmnet", "map.vmnet", true), "missing.vmnet"),
            (
                &pair("a", "map.vmnet", "view.vmnet", true),
                "is a Map model; a View model is needed",
            ),
        ];
        for (text, expected) in cases {
            let e = error_with(d, text);
            assert!(e.contains(expected), "{text}: {e}");
            assert!(e.contains(d.to_str().unwrap()), "names the file: {e}");
        }
    }
}
