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
