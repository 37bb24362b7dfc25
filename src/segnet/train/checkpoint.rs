//! The checkpoint files beside a model: FILE.state (what `--resume` needs
//! besides FILE.last: step, curve, optimiser moments, hard-example scores)
//! and the training curve.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::checksum::sha256_hex;
use crate::io::{IoError, read_file, write_atomic};
use crate::segnet::optim::Adam;
use crate::segnet::record::InitRecord;

/// One point of the training curve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Steps done.
    pub step: u64,
    /// Mean loss since the last point.
    pub loss: f64,
    /// Learning rate.
    pub lr: f64,
    /// Wall time so far (s).
    pub wall_s: f64,
    /// Validation mIoU, at validation steps.
    pub val_miou: Option<f64>,
}

/// FILE.state: what `--resume` needs besides FILE.last.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(super) struct StateHeader {
    pub(super) step: u64,
    pub(super) config_hash: String,
    pub(super) best_val: Option<f64>,
    pub(super) wall_s: f64,
    pub(super) curve: Vec<CurvePoint>,
    pub(super) adam_t: u64,
    pub(super) lens: Vec<usize>,
    #[serde(default)]
    pub(super) init: Option<InitRecord>,
    /// Hard-example sampling: each training sample's score (loss or error
    /// share) under the starting network (kept so that `--resume` draws the
    /// same).
    #[serde(default, skip_serializing_if = "Option::is_none", alias = "sample_losses")]
    pub(super) sample_scores: Option<Vec<f32>>,
}

/// FILE with `suffix` appended (FILE.last, FILE.state, FILE.curve.json).
pub(super) fn sibling(out: &Path, suffix: &str) -> PathBuf {
    PathBuf::from(format!("{}{suffix}", out.display()))
}

/// Writes FILE.state: its header as JSON, Adam's moments, a SHA-256.
pub(super) fn save_state(path: &Path, header: &StateHeader, adam: &Adam) -> std::result::Result<(), IoError> {
    let json = serde_json::to_vec(header).expect("serialises");
    let mut out = Vec::new();
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for v in adam.m.iter().chain(&adam.v) {
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    let digest = sha256_hex(&out);
    out.extend_from_slice(digest.as_bytes());
    write_atomic(path, &out)
}

/// Reads FILE.state, refusing a truncated or altered file.
pub(super) fn load_state(path: &Path) -> std::result::Result<(StateHeader, Adam), IoError> {
    let bytes = read_file(path)?;
    let bad = |m: &str| IoError::new(path, m);
    if bytes.len() < 72 {
        return Err(bad("training state is truncated"));
    }
    let (body, digest) = bytes.split_at(bytes.len() - 64);
    if sha256_hex(body).as_bytes() != digest {
        return Err(bad("training state is truncated or corrupt (checksum mismatch)"));
    }
    let len = u64::from_le_bytes(body[..8].try_into().expect("8 bytes")) as usize;
    let header: StateHeader = serde_json::from_slice(body.get(8..8 + len).ok_or_else(|| bad("truncated header"))?)
        .map_err(|e| IoError::new(path, e))?;
    let mut data = &body[8 + len..];
    let mut read = |n: usize| -> std::result::Result<Vec<f32>, IoError> {
        if data.len() < 4 * n {
            return Err(bad("training state is truncated"));
        }
        let (a, rest) = data.split_at(4 * n);
        data = rest;
        Ok(a.chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().expect("4")))
            .collect())
    };
    let m = header
        .lens
        .iter()
        .map(|&n| read(n))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let v = header
        .lens
        .iter()
        .map(|&n| read(n))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let t = header.adam_t;
    Ok((header, Adam { m, v, t }))
}
