//! How a run starts from an existing model (`--init`): loading it (and
//! reviving dead modules), growing, widening or adding global context, and
//! scoring the training samples for hard-example sampling.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::checkpoint::sibling;
use super::config::TrainConfig;
use crate::checksum::sha256_hex;
use crate::error::{Error, Result};
use crate::io::{json, read_file};
use crate::segnet::data::{Loader, LoaderSpec, SampleIndex};
use crate::segnet::evaluate::{sample_progress, sample_scores};
use crate::segnet::file::{Model, Task};
use crate::segnet::model::Network;
use crate::segnet::record::{HardExampleScore, InitRecord, InputSpec};

/// Loads fine-tuning weights and says where they came from. The start's
/// architecture is the configuration's, or the configuration's with fewer
/// stages (then `train` grows it, see `Network::grow`), or with narrower
/// ones (then `train` widens it, see `Network::widen`).
pub(super) fn load_init(path: &Path, task: Task, config: &TrainConfig) -> Result<(Model, InitRecord)> {
    // Read once: the hash and the weights come from the same bytes.
    let bytes = read_file(path)?;
    let mut model = Model::from_bytes_for(path, &bytes, task)?;
    let revived_steps = model.network.revive_pass_through();
    if !revived_steps.is_empty() {
        eprintln!(
            "note: {}: decoder step {revived_steps:?}'s reduce module is dead (batch-norm scale and shift 0, \
             so no gradient passes its ReLU); revived with shift {} so the stage below it can learn",
            path.display(),
            crate::segnet::model::PASS_THROUGH_SHIFT
        );
    }
    let start = &model.network.arch;
    let grows = config.arch.appends_stages_to(start);
    let widens = config.arch.widens(start);
    let adds_context = config.arch.adds_global_context_to(start);
    if *start != config.arch && !grows && !widens && !adds_context {
        return Err(Error::Usage(format!(
            "{}: its architecture {:?} is neither the configuration's {:?}, nor its first stages, nor narrower, \
             nor the same without global context; --init needs the same [arch], one that appends stages, \
             one with wider stages, or one that adds global_context",
            path.display(),
            start,
            config.arch
        )));
    }
    let record = InitRecord {
        file: path
            .file_name()
            .map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned()),
        sha256: sha256_hex(&bytes),
        config_hash: model.training.config_hash.clone(),
        steps: model.training.steps,
        test_miou: model.metrics.test_miou,
        grown_from: grows.then(|| start.widths.clone()),
        widened_from: widens.then(|| start.widths.clone()),
        context_added: adds_context,
        revived_steps,
    };
    Ok((model, record))
}

/// One training sample's hardness under the starting network (FILE.hard.json).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleScore {
    /// The sample's path stem, relative to the dataset folder.
    pub sample: String,
    /// Its loss or error share (the configuration's `hard_example_score`).
    pub score: f32,
}

/// Hard-example sampling's weights: every training sample's score under
/// the network that training starts from, also written to FILE.hard.json
/// (so that one can see which samples are hard).
pub(super) fn mine_hard_examples(
    model: &Model,
    index: &SampleIndex,
    score: HardExampleScore,
    weights: &[f32],
    out: &Path,
    quiet: bool,
) -> Result<Vec<f32>> {
    let progress = sample_progress(
        index.items.len(),
        quiet,
        format!("finding hard examples ({score:?} of the starting network)").to_lowercase(),
    );
    let scores = sample_scores(model, index, score, weights, &progress)?;
    progress.finish_and_clear();
    if scores.iter().all(|&l| l <= 0.0) {
        return Err(Error::Usage(
            "hard_examples: the starting network labels every training sample perfectly; nothing to weight by".into(),
        ));
    }
    let listing: Vec<SampleScore> = index
        .items
        .iter()
        .zip(&scores)
        .map(|(item, &score)| SampleScore {
            sample: item.strip_prefix(&index.root).unwrap_or(item).display().to_string(),
            score,
        })
        .collect();
    json::write(&sibling(out, ".hard.json"), &listing)?;
    Ok(scores)
}

/// The network a fresh run starts from: `init`'s, grown, widened or given
/// global context as the configuration asks (see [`load_init`]), or a new
/// one from the configuration's seed.
pub(super) fn starting_network(
    init: Option<&Path>,
    task: Task,
    config: &TrainConfig,
    train_index: &SampleIndex,
    input: &InputSpec,
) -> Result<(Network, Option<InitRecord>)> {
    let Some(path) = init else {
        return Ok((Network::new(config.arch.clone(), config.seed), None));
    };
    let (m, record) = load_init(path, task, config)?;
    let surgery = |e: String| Error::Usage(format!("{}: {e}", path.display()));
    let network = if record.grown_from.is_some() {
        // Calibrated on the first training batch (which step 0 then trains on).
        let first = Loader::start(LoaderSpec {
            index: train_index.clone(),
            input: input.clone(),
            batch: config.batch,
            crop: config.crop,
            zoom_in: config.zoom_in,
            depth_noise_m: config.depth_noise_m,
            hard_examples: None,
            seed: config.seed,
            first_step: 0,
            steps: 1,
        })
        .next()
        .map_err(Error::Usage)?;
        Network::grow(
            &m.network,
            config.arch.clone(),
            config.seed,
            &first.rgb,
            &first.geometry,
        )
        .map_err(surgery)?
    } else if record.widened_from.is_some() {
        Network::widen(&m.network, config.arch.clone(), config.seed).map_err(surgery)?
    } else if record.context_added {
        Network::add_global_context(&m.network, config.arch.clone(), config.seed).map_err(surgery)?
    } else {
        m.network
    };
    Ok((network, Some(record)))
}
