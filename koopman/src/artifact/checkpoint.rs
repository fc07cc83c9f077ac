//! A training checkpoint as bytes: a [`TrainState`] in the model file's container ([`super::container`],
//! the same checksums and declared tensors), header `kind = "checkpoint"`. It names the job it
//! belongs to (the caller's `job`, e.g. its config hash): [`load_checkpoint`] refuses a
//! checkpoint of another job, so a run never resumes from another run's state.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::container::{self, ModelFileError, Tensor, Values};
use crate::hooks::EpochReport;
use crate::model::LossParts;
use crate::optim::AdamState;
use crate::train::{EpochProgress, TrainState};

/// The `kind` of a checkpoint file.
pub const CHECKPOINT_KIND: &str = "checkpoint";

/// Exact in JSON: f64 values are written as their bit patterns where they could be non-finite.
fn bits(x: f64) -> u64 {
    x.to_bits()
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Report {
    epoch: u32,
    /// Bit patterns of train_loss and the parts, then of the validation parts when checked.
    train: [u64; 4],
    val: Option<[u64; 4]>,
    best_val_loss: u64,
    elapsed: u64,
}

fn parts_bits(p: &LossParts) -> [u64; 4] {
    [bits(p.total), bits(p.reconstruction), bits(p.prediction), bits(p.latent)]
}

fn parts_of(b: [u64; 4]) -> LossParts {
    LossParts {
        total: f64::from_bits(b[0]),
        reconstruction: f64::from_bits(b[1]),
        prediction: f64::from_bits(b[2]),
        latent: f64::from_bits(b[3]),
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    kind: String,
    dha_version: String,
    job: Value,
    epochs_done: u32,
    /// `(batches, sum bits, seen)` of the epoch under way.
    in_epoch: Option<(usize, [u64; 4], usize)>,
    adam_step: u64,
    /// Decimal strings: JSON numbers cannot hold 128 bits.
    order_rng: String,
    aug_rng: String,
    best_val: u64,
    best_epoch: u32,
    bad_checks: u32,
    history: Vec<Report>,
}

/// The checkpoint file of `state`, naming `job`. The same state gives the same bytes.
pub fn save_checkpoint(state: &TrainState<f32>, job: Value, dha_version: &str) -> Result<Vec<u8>, ModelFileError> {
    let n = state.params.len();
    let mut tensors = BTreeMap::new();
    tensors.insert("params".to_owned(), Tensor::f32(vec![n], state.params.clone()));
    tensors.insert("best".to_owned(), Tensor::f32(vec![n], state.best.clone()));
    tensors.insert("adam.m".to_owned(), Tensor::f32(vec![n], state.adam.m.clone()));
    tensors.insert("adam.v".to_owned(), Tensor::f32(vec![n], state.adam.v.clone()));
    let order: Vec<u8> =
        state.order.iter().flat_map(|&(t, s)| t.to_le_bytes().into_iter().chain(s.to_le_bytes())).collect();
    tensors.insert("order".to_owned(), Tensor { shape: vec![state.order.len(), 2, 4], values: Values::U8(order) });
    let header = Header {
        kind: CHECKPOINT_KIND.to_owned(),
        dha_version: dha_version.to_owned(),
        job,
        epochs_done: state.epochs_done,
        in_epoch: state.in_epoch.map(|p| (p.batches, parts_bits(&p.sum), p.seen)),
        adam_step: state.adam.step,
        order_rng: state.order_rng.to_string(),
        aug_rng: state.aug_rng.to_string(),
        best_val: bits(state.best_val),
        best_epoch: state.best_epoch,
        bad_checks: state.bad_checks,
        history: state
            .history
            .iter()
            .map(|r| Report {
                epoch: r.epoch,
                train: parts_bits(&r.parts),
                val: r.val_loss.as_ref().map(parts_bits),
                best_val_loss: bits(r.best_val_loss),
                elapsed: bits(r.elapsed),
            })
            .collect(),
    };
    let Value::Object(map) = serde_json::to_value(&header).expect("plain data serialises") else {
        unreachable!("a struct serialises to an object")
    };
    container::write(map, &tensors)
}

fn inconsistent(m: impl Into<String>) -> ModelFileError {
    ModelFileError::Inconsistent(m.into())
}

/// Reads a checkpoint file and checks it belongs to `job` (compared as JSON values).
pub fn load_checkpoint(bytes: &[u8], job: &Value) -> Result<TrainState<f32>, ModelFileError> {
    let c = container::read(bytes)?;
    let mut map: Map<String, Value> = c.header;
    if map.get("kind").and_then(Value::as_str) != Some(CHECKPOINT_KIND) {
        return Err(ModelFileError::NotDha("not a checkpoint".into()));
    }
    map.remove("tensors");
    let h: Header =
        serde_json::from_value(Value::Object(map)).map_err(|e| inconsistent(format!("checkpoint header: {e}")))?;
    if h.job != *job {
        return Err(inconsistent(format!("the checkpoint belongs to another job ({}), not this one ({job})", h.job)));
    }
    let f32s = |name: &str| match c.tensors.get(name).map(|t| &t.values) {
        Some(Values::F32(v)) => Ok(v.clone()),
        _ => Err(inconsistent(format!("checkpoint tensor `{name}` missing or not F32"))),
    };
    let (params, best, m, v) = (f32s("params")?, f32s("best")?, f32s("adam.m")?, f32s("adam.v")?);
    let order = match c.tensors.get("order") {
        Some(Tensor { shape, values: Values::U8(b) }) if shape.len() == 3 && shape[1..] == [2, 4] => b
            .chunks_exact(8)
            .map(|w| {
                (u32::from_le_bytes(w[..4].try_into().expect("4")), u32::from_le_bytes(w[4..].try_into().expect("4")))
            })
            .collect(),
        _ => return Err(inconsistent("checkpoint tensor `order` missing or malformed")),
    };
    let rng = |s: &str| s.parse::<u128>().map_err(|_| inconsistent(format!("random stream position `{s}`")));
    Ok(TrainState {
        epochs_done: h.epochs_done,
        in_epoch: h.in_epoch.map(|(batches, sum, seen)| EpochProgress { batches, sum: parts_of(sum), seen }),
        params,
        adam: AdamState { step: h.adam_step, m, v },
        order,
        order_rng: rng(&h.order_rng)?,
        aug_rng: rng(&h.aug_rng)?,
        best,
        best_val: f64::from_bits(h.best_val),
        best_epoch: h.best_epoch,
        bad_checks: h.bad_checks,
        history: h
            .history
            .into_iter()
            .map(|r| EpochReport {
                epoch: r.epoch,
                train_loss: f64::from_bits(r.train[0]),
                parts: parts_of(r.train),
                val_loss: r.val.map(parts_of),
                best_val_loss: f64::from_bits(r.best_val_loss),
                elapsed: f64::from_bits(r.elapsed),
            })
            .collect(),
    })
}

/// The `kind` of a progress checkpoint: how far a job without a training state got (a no-op job
/// of the orchestrator's tests and benchmarks: its next metric point).
pub const PROGRESS_KIND: &str = "progress";

/// A progress checkpoint: `next` steps done, naming `job`.
pub fn save_progress(next: u64, job: Value, dha_version: &str) -> Result<Vec<u8>, ModelFileError> {
    let mut header = Map::new();
    header.insert("kind".to_owned(), Value::from(PROGRESS_KIND));
    header.insert("dha_version".to_owned(), Value::from(dha_version));
    header.insert("job".to_owned(), job);
    header.insert("next".to_owned(), Value::from(next));
    let mut tensors = BTreeMap::new();
    tensors.insert("next".to_owned(), Tensor::u8(next.to_le_bytes().to_vec()));
    container::write(header, &tensors)
}

/// The steps done of a progress checkpoint of `job`.
pub fn load_progress(bytes: &[u8], job: &Value) -> Result<u64, ModelFileError> {
    let c = container::read(bytes)?;
    if c.header.get("kind").and_then(Value::as_str) != Some(PROGRESS_KIND) {
        return Err(ModelFileError::NotDha("not a progress checkpoint".into()));
    }
    if c.header.get("job") != Some(job) {
        return Err(inconsistent("the checkpoint belongs to another job"));
    }
    let next = c.header.get("next").and_then(Value::as_u64).ok_or_else(|| inconsistent("no `next`"))?;
    match c.tensors.get("next").map(|t| &t.values) {
        Some(Values::U8(b)) if b.as_slice() == next.to_le_bytes() => Ok(next),
        _ => Err(inconsistent("its header and tensor disagree")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> TrainState<f32> {
        let report = |e: u32, val: bool| EpochReport {
            epoch: e,
            train_loss: 0.5 / f64::from(e),
            parts: LossParts { total: 0.5 / f64::from(e), reconstruction: 0.1, prediction: 0.3, latent: 1.0 / 3.0 },
            val_loss: val.then_some(LossParts {
                total: f64::NAN,
                reconstruction: 0.2,
                prediction: f64::INFINITY,
                latent: 0.0,
            }),
            best_val_loss: f64::INFINITY,
            elapsed: 0.125,
        };
        TrainState {
            epochs_done: 2,
            in_epoch: Some(EpochProgress {
                batches: 3,
                sum: LossParts { total: 1.0 / 7.0, reconstruction: 2.0, prediction: 3.0, latent: 4.0 },
                seen: 99,
            }),
            params: vec![1.0, -2.5, f32::MIN_POSITIVE],
            adam: AdamState { step: 17, m: vec![0.1, 0.2, 0.3], v: vec![1e-9, 2e-9, 3e-9] },
            order: vec![(0, 5), (2, 1), (u32::MAX, 7)],
            order_rng: u128::MAX - 5,
            aug_rng: 12345,
            best: vec![0.5, 0.25, 0.125],
            best_val: 0.3,
            best_epoch: 2,
            bad_checks: 1,
            history: vec![report(1, false), report(2, true)],
        }
    }

    fn same(a: &TrainState<f32>, b: &TrainState<f32>) -> bool {
        // NaN != NaN: compare the encoded forms.
        save_checkpoint(a, Value::Null, "t").unwrap() == save_checkpoint(b, Value::Null, "t").unwrap()
    }

    #[test]
    fn progress_round_trips_for_its_job_only() {
        let job = serde_json::json!({"seed": 1});
        let b = save_progress(41, job.clone(), "t").unwrap();
        assert_eq!(load_progress(&b, &job).unwrap(), 41);
        assert!(load_progress(&b, &serde_json::json!({"seed": 2})).is_err());
        assert!(load_checkpoint(&b, &job).is_err(), "not a training checkpoint");
    }

    #[test]
    fn a_checkpoint_round_trips_exactly_and_only_for_its_job() {
        let s = state();
        let job = serde_json::json!({"config_hash": "abc"});
        let bytes = save_checkpoint(&s, job.clone(), "t").unwrap();
        let back = load_checkpoint(&bytes, &job).unwrap();
        assert!(same(&back, &s));
        assert_eq!(back.order, s.order);
        assert_eq!(back.order_rng, s.order_rng);
        let other = serde_json::json!({"config_hash": "abd"});
        assert!(load_checkpoint(&bytes, &other).unwrap_err().to_string().contains("another job"));
        let mut bad = bytes.clone();
        let last = bad.len() - 1;
        bad[last] ^= 1;
        assert!(matches!(load_checkpoint(&bad, &job), Err(ModelFileError::Checksum { .. })));
    }
}
