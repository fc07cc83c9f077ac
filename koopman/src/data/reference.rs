//! Conversion of the paper's own synthetic datasets, as exported from its code, into a
//! [`trajectories`](super::trajectories) dataset directory.
//!
//! The export holds `train.npy`, `val.npy`, `test.npy` (`[trajectories, time, |X|]`, float32),
//! `rep_state.npy` (`rho(g_k)` for `g_k` the rotation by `2 pi k / n`, `[n, |X|, |X|]`) and
//! `params.json` (`group` such as `C10`, `dt`, `val_test_augmented_with_group_orbit`);
//! validation and test hold every group-transformed copy element-major (copy `k` of
//! trajectory `i` at `k n_orig + i`). Files other than these (`train_subset_*.json`, the
//! generator's matrices) are copied along.
//!
//! [`import`] checks everything the loader checks, then writes the directory: by default with
//! validation and test reduced to their originals (`val_test_orbit = "absent"`: the loader
//! adds the copies back, to float32 rounding of the stored ones, so the scored windows are the
//! same), or with the files as they are (`full_orbit`).

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use super::npy;
use super::trajectories::{self, METADATA, OrbitLayout, TrainSelection, TrajectoriesConfig};
use crate::error::KoopmanError;

/// What an import wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Imported {
    pub dir: PathBuf,
    pub group: String,
    pub dt: f64,
    pub state_dim: usize,
    /// Trajectories written per split.
    pub train: usize,
    pub val: usize,
    pub test: usize,
    /// Files copied unchanged.
    pub copied: Vec<String>,
}

fn read_params(src: &Path) -> Result<(String, f64, bool), KoopmanError> {
    let path = src.join("params.json");
    let text = std::fs::read_to_string(&path).map_err(|e| KoopmanError::data(&path, format!("cannot read: {e}")))?;
    let p: Value = serde_json::from_str(&text).map_err(|e| KoopmanError::data(&path, format!("invalid JSON: {e}")))?;
    let group = p
        .get("group")
        .and_then(Value::as_str)
        .ok_or_else(|| KoopmanError::data(&path, "group: expected a group name"))?;
    let dt = p
        .get("dt")
        .and_then(Value::as_f64)
        .filter(|d| d.is_finite() && *d > 0.0)
        .ok_or_else(|| KoopmanError::data(&path, "dt: expected a positive number"))?;
    let augmented = p.get("val_test_augmented_with_group_orbit").and_then(Value::as_bool).unwrap_or(false);
    Ok((group.to_owned(), dt, augmented))
}

/// Copies a file, or a directory recursively, leaving the copies writable.
fn copy_tree(from: &Path, to: &Path) -> Result<(), KoopmanError> {
    if from.is_dir() {
        std::fs::create_dir_all(to).map_err(|e| KoopmanError::data(to, format!("cannot create: {e}")))?;
        let entries = std::fs::read_dir(from).map_err(|e| KoopmanError::data(from, format!("cannot list: {e}")))?;
        for e in entries {
            let e = e.map_err(|e| KoopmanError::data(from, format!("cannot list: {e}")))?;
            copy_tree(&e.path(), &to.join(e.file_name()))?;
        }
        return Ok(());
    }
    let _ = std::fs::remove_file(to);
    std::fs::copy(from, to).map_err(|e| KoopmanError::data(from, format!("cannot copy: {e}")))?;
    // The export may be read-only; the copies are the user's files (rw-r--r--).
    #[cfg(unix)]
    let perms = {
        use std::os::unix::fs::PermissionsExt;
        std::fs::Permissions::from_mode(0o644)
    };
    #[cfg(not(unix))]
    let perms = {
        let mut p =
            std::fs::metadata(to).map_err(|e| KoopmanError::data(to, format!("cannot stat: {e}")))?.permissions();
        #[allow(clippy::permissions_set_readonly_false)]
        p.set_readonly(false);
        p
    };
    std::fs::set_permissions(to, perms).map_err(|e| KoopmanError::data(to, format!("cannot make writable: {e}")))
}

/// Converts the export in `src` into a dataset directory `out` (created; existing files of
/// the same names are replaced).
pub fn import(src: &Path, out: &Path, full_orbit: bool) -> Result<Imported, KoopmanError> {
    let (group, dt, augmented) = read_params(src)?;
    std::fs::create_dir_all(out).map_err(|e| KoopmanError::data(out, format!("cannot create: {e}")))?;
    let layout = if augmented { OrbitLayout::ElementMajor } else { OrbitLayout::Absent };
    let meta = |orbit: OrbitLayout| {
        json!({
            "format": trajectories::FORMAT,
            "name": format!("{group} reference dataset (the paper's generator), from {}", src.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned())),
            "dt": dt,
            "group": group,
            "representation": { "elements": "rep_state.npy" },
            "val_test_orbit": orbit.as_str(),
            "standardize": false,
        })
    };
    let write_meta = |v: Value| {
        let path = out.join(METADATA);
        std::fs::write(&path, serde_json::to_string_pretty(&v).expect("JSON") + "\n")
            .map_err(|e| KoopmanError::data(&path, format!("cannot write: {e}")))
    };
    let copy = |name: &str| copy_tree(&src.join(name), &out.join(name));
    // First as stored, checked by the loader (shapes, NaN, representation, orbit layout).
    for name in ["train.npy", "val.npy", "test.npy", "rep_state.npy"] {
        copy(name)?;
    }
    write_meta(meta(layout))?;
    let config =
        TrajectoriesConfig { dir: out.to_owned(), group: None, train: TrainSelection::Ratio { ratio: 1.0, seed: 0 } };
    let full = trajectories::dataset(&config)?;
    let order = full.orbit;
    let mut copied = Vec::new();
    let entries = std::fs::read_dir(src).map_err(|e| KoopmanError::data(src, format!("cannot list: {e}")))?;
    let mut names: Vec<String> =
        entries.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    for name in names {
        if ["train.npy", "val.npy", "test.npy", "rep_state.npy", "params.json", METADATA].contains(&name.as_str()) {
            continue;
        }
        // The export's README describes the export; it is kept under another name.
        let target = if name == "README.md" { "export-README.md".to_owned() } else { name.clone() };
        copy_tree(&src.join(&name), &out.join(&target))?;
        copied.push(target);
    }
    copy("params.json")?;
    copied.push("params.json".to_owned());
    let (mut val, mut test) = (full.val.len(), full.test.len());
    if augmented && !full_orbit {
        // Keep the originals (element 0 of each orbit, trajectory-major in the loaded set).
        for (split, n) in [("val", &mut val), ("test", &mut test)] {
            let path = out.join(format!("{split}.npy"));
            let stored = npy::read(&path)?;
            let &[count, t, d] = stored.shape.as_slice() else { unreachable!("checked by the loader") };
            let originals = count / order;
            npy::write(&path, &[originals, t, d], &stored.data[..originals * t * d], true)?;
            *n = originals;
        }
        write_meta(meta(OrbitLayout::Absent))?;
        // The reduced directory loads to the same orbit, to float32 rounding.
        let reduced = trajectories::dataset(&config)?;
        for (a, b) in reduced.val.iter().chain(&reduced.test).zip(full.val.iter().chain(&full.test)) {
            let diff = a.as_slice().iter().zip(b.as_slice()).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
            if diff > 1e-5 {
                return Err(KoopmanError::data(
                    out,
                    format!("regenerated orbit copies differ from the stored ones by {diff:.3e}"),
                ));
            }
        }
    }
    Ok(Imported {
        dir: out.to_owned(),
        group,
        dt,
        state_dim: full.state_dim(),
        train: full.train.len(),
        val,
        test,
        copied,
    })
}

/// One run of the paper's own code on a reference dataset (`curves/<model>_seed<n>.json`).
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceRun {
    /// `dae` or `edae`.
    pub model: String,
    pub seed: u64,
    pub config: ReferenceConfig,
    /// Per epoch, in order.
    pub history: Vec<ReferenceEpoch>,
    pub best_epoch: u32,
    /// Test `state_pred_loss` of the best-validation model (absent for runs not tested).
    pub test_state_pred_loss: Option<f64>,
    /// Test horizon (`derived.test_steps`).
    pub test_steps: usize,
    /// The latent loss weight `w` (`derived.obs_pred_w`).
    pub latent_weight: f64,
}

/// The configuration the reference run used (its `config`).
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceConfig {
    pub max_epochs: u32,
    pub train_ratio: f64,
    pub obs_state_ratio: f64,
    pub num_hidden_units: usize,
    pub num_layers: usize,
    /// `ELU` or `ReLU`.
    pub activation: String,
    pub batch_size: usize,
    pub lr: f64,
    pub pred_horizon: usize,
    pub eval_pred_horizon: usize,
    pub check_val_every_n_epoch: u32,
    pub early_stop_epochs: u32,
}

/// One epoch of a reference run: the training loss, and on validation epochs the validation
/// loss and its terms.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceEpoch {
    pub epoch: u32,
    pub train_loss: f64,
    pub val: Option<ReferenceVal>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReferenceVal {
    pub loss: f64,
    pub state_pred_loss: f64,
    pub state_rec_loss: f64,
    pub obs_pred_loss: f64,
}

/// The reference runs in `dir/curves/`, by model, seed and epoch budget: every `.json` file
/// there holds one run, or an array of runs.
pub fn read_curves(dir: &Path) -> Result<Vec<ReferenceRun>, KoopmanError> {
    let curves = dir.join("curves");
    let entries = std::fs::read_dir(&curves)
        .map_err(|e| KoopmanError::data(&curves, format!("cannot list the reference runs: {e}")))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    let mut runs = Vec::new();
    for path in paths {
        let text =
            std::fs::read_to_string(&path).map_err(|e| KoopmanError::data(&path, format!("cannot read: {e}")))?;
        let doc: Value =
            serde_json::from_str(&text).map_err(|e| KoopmanError::data(&path, format!("invalid JSON: {e}")))?;
        let items = match doc {
            Value::Array(items) => items,
            one => vec![one],
        };
        for v in &items {
            runs.push(parse_run(&path, v)?);
        }
    }
    runs.sort_by(|a, b| (&a.model, a.seed, a.config.max_epochs).cmp(&(&b.model, b.seed, b.config.max_epochs)));
    Ok(runs)
}

fn parse_run(path: &Path, v: &Value) -> Result<ReferenceRun, KoopmanError> {
    let bad = |what: &str| KoopmanError::data(path, format!("{what}: missing or not of the expected type"));
    let num = |v: &Value, key: &str| v.get(key).and_then(Value::as_f64).ok_or_else(|| bad(key));
    let c = v.get("config").ok_or_else(|| bad("config"))?;
    let config = ReferenceConfig {
        max_epochs: num(c, "max_epochs")? as u32,
        train_ratio: num(c, "train_ratio")?,
        obs_state_ratio: num(c, "obs_state_ratio")?,
        num_hidden_units: num(c, "num_hidden_units")? as usize,
        num_layers: num(c, "num_layers")? as usize,
        activation: c.get("activation").and_then(Value::as_str).ok_or_else(|| bad("config.activation"))?.to_owned(),
        batch_size: num(c, "batch_size")? as usize,
        lr: num(c, "lr")?,
        pred_horizon: num(c, "pred_horizon")? as usize,
        eval_pred_horizon: num(c, "eval_pred_horizon")? as usize,
        check_val_every_n_epoch: num(c, "check_val_every_n_epoch")? as u32,
        early_stop_epochs: num(c, "early_stop_epochs")? as u32,
    };
    let derived = v.get("derived").ok_or_else(|| bad("derived"))?;
    let mut history = Vec::new();
    for h in v.get("history").and_then(Value::as_array).ok_or_else(|| bad("history"))? {
        let val = match h.get("val_loss").and_then(Value::as_f64) {
            Some(loss) => Some(ReferenceVal {
                loss,
                state_pred_loss: num(h, "val_state_pred_loss")?,
                state_rec_loss: num(h, "val_state_rec_loss")?,
                obs_pred_loss: num(h, "val_obs_pred_loss")?,
            }),
            None => None,
        };
        history.push(ReferenceEpoch { epoch: num(h, "epoch")? as u32, train_loss: num(h, "train_loss")?, val });
    }
    Ok(ReferenceRun {
        model: v.get("model").and_then(Value::as_str).ok_or_else(|| bad("model"))?.to_owned(),
        seed: num(v, "seed")? as u64,
        config,
        history,
        best_epoch: num(v, "best_epoch")? as u32,
        test_state_pred_loss: v.get("test_best").and_then(|t| t.get("state_pred_loss")).and_then(Value::as_f64),
        test_steps: num(derived, "test_steps")? as usize,
        latent_weight: num(derived, "obs_pred_w")?,
    })
}

/// The training subset file `train_subset_<ratio>.json` of a reference dataset: indices into
/// `train.npy`.
pub fn read_train_subset(dir: &Path, ratio: f64) -> Result<Vec<usize>, KoopmanError> {
    let path = dir.join(format!("train_subset_{ratio}.json"));
    let text = std::fs::read_to_string(&path).map_err(|e| KoopmanError::data(&path, format!("cannot read: {e}")))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| KoopmanError::data(&path, format!("invalid JSON: {e}")))?;
    v.get("indices_into_train_npy")
        .and_then(Value::as_array)
        .and_then(|a| a.iter().map(|i| i.as_u64().map(|i| i as usize)).collect::<Option<Vec<_>>>())
        .ok_or_else(|| KoopmanError::data(&path, "indices_into_train_npy: expected an array of indices"))
}
