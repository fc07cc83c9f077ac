//! The jobs of a results database as one table: the columns `dha results --format csv` prints
//! and the Python package's `results()` returns, with the values as they are stored (the CSV
//! formats them, a DataFrame keeps them).

use serde_json::{Value, json};

use crate::JobRecord;

/// The scalar fields of a result, as columns.
pub const RESULT_FIELDS: [&str; 7] =
    ["state_pred_loss", "mse", "best_epoch", "best_val_loss", "train_seconds", "params", "latent_dim"];

/// A header and one row per job: `job_id`, `sweep`, `status`, `seed`, for a model search
/// `bracket`, `trial`, `rungs` (reached), `pruned_at_check` and `pruned_why`, every parameter some job
/// has (in [`dha_proto::params::PARAMS`] order as they first appear), the result's scalar
/// fields, `spectral_radius`, `model_sha256`, `resumed`, where the result was computed
/// (`host`, `release`, `isa`, `threads`), `attempts`, `worker_id` and `error`. A cell a job
/// lacks is null.
pub fn results_table(jobs: &[JobRecord]) -> (Vec<String>, Vec<Vec<Value>>) {
    let mut params: Vec<&'static str> = Vec::new();
    for j in jobs {
        for (k, _) in &j.params {
            if !params.contains(k) {
                params.push(k);
            }
        }
    }
    let search = jobs.iter().any(|j| j.trial.is_some());
    let mut header: Vec<String> = ["job_id", "sweep", "status", "seed"].map(str::to_owned).to_vec();
    if search {
        header.extend(["bracket", "trial", "rungs", "pruned_at_check", "pruned_why"].map(str::to_owned));
    }
    header.extend(params.iter().map(|p| (*p).to_owned()));
    header.extend(RESULT_FIELDS.iter().map(|r| (*r).to_owned()));
    header.extend(
        [
            "spectral_radius",
            "model_sha256",
            "resumed",
            "host",
            "release",
            "isa",
            "threads",
            "attempts",
            "worker_id",
            "error",
        ]
        .map(str::to_owned),
    );
    let rows = jobs
        .iter()
        .map(|j| {
            let mut row = vec![json!(j.id), json!(j.sweep), json!(j.status.as_str()), json!(j.seed)];
            if search {
                match &j.trial {
                    Some(t) => row.extend([
                        json!(t.bracket),
                        json!(t.trial),
                        json!(t.rungs),
                        t.pruned.as_ref().map_or(Value::Null, |p| json!(p.checks)),
                        t.pruned.as_ref().map_or(Value::Null, |p| json!(p.why())),
                    ]),
                    None => row.extend(std::iter::repeat_n(Value::Null, 5)),
                }
            }
            for p in &params {
                row.push(j.params.iter().find(|(k, _)| k == p).map_or(Value::Null, |(_, v)| v.clone()));
            }
            let result = |field: &str| j.result.as_ref().and_then(|v| v.get(field)).cloned().unwrap_or(Value::Null);
            for r in RESULT_FIELDS {
                row.push(result(r));
            }
            row.push(result("spectral_radius"));
            row.push(json!(j.model_sha256));
            row.push(
                j.resumed.map_or(Value::Null, |r| json!(format!("epoch {} from attempt {}", r.epoch, r.from_attempt))),
            );
            match &j.provenance {
                Some(p) => row.extend([json!(p.host), json!(p.release), json!(p.isa), json!(p.threads)]),
                None => row.extend(std::iter::repeat_n(Value::Null, 4)),
            }
            row.push(json!(j.attempts));
            row.push(json!(j.worker_id));
            row.push(json!(j.error));
            row
        })
        .collect();
    (header, rows)
}

/// The trial a search chose in each of its brackets: the lowest best validation loss among its
/// trials that ran to their end (`done`; a pruned trial's best is that of its rung), ties to the
/// earlier trial. Indices into `jobs`, by bracket; grids' jobs are never chosen.
pub fn chosen(jobs: &[JobRecord]) -> Vec<usize> {
    let mut best: std::collections::BTreeMap<(String, i64), (f64, i64, usize)> = std::collections::BTreeMap::new();
    for (i, j) in jobs.iter().enumerate() {
        let Some(t) = &j.trial else { continue };
        if j.status != crate::JobStatus::Done {
            continue;
        }
        let val = j.result.as_ref().and_then(|r| r.get("best_val_loss")).and_then(Value::as_f64);
        let Some(val) = val.filter(|v| v.is_finite()) else { continue };
        let key = (j.sweep.clone(), t.bracket);
        let better = best.get(&key).is_none_or(|&(v, trial, _)| (val, t.trial) < (v, trial));
        if better {
            best.insert(key, (val, t.trial, i));
        }
    }
    best.into_values().map(|(_, _, i)| i).collect()
}
