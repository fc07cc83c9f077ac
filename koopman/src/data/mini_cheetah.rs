//! Mini-cheetah closed-loop trotting recordings (paper Fig. 3; SPEC 3.2). The only module of
//! the crate that reads files.
//!
//! A recording is a directory `<data_dir>/mini_cheetah/<terrain>/` with one `.npy` per
//! observable (float32, shape `(1, T, dim)`) and `metadata.json` (`dynamics_parameters.dt`,
//! `obs_moments`). The state (46 dims) is, in order, joint_pos (24: `[cos q, sin q]` per joint),
//! joint_vel (12), base_z (1), base_vel (3), base_ori (3), base_ang_vel (3); the group (`K4xC2`
//! or its subgroups `K4`, `C2`) acts by the signed permutations of `dha_harmonics`' built-in
//! mini-cheetah description.
//!
//! - Split along time 70/15/15 into train/validation/test; validation and test are augmented
//!   with all 8 elements of K4xC2, whatever group the model uses, so models of the full group
//!   and of its subgroups are scored on the same data.
//! - Standardisation with symmetric moments: `metadata.json`'s `obs_moments` (mean, variance per
//!   observable) are moments of the whole recording with the mean projected onto the invariant
//!   subspace and one variance per irrep copy (joint_pos is left as is: mean 0, variance 1).
//!   The reference implementation computes moments only for observables that lack stored ones,
//!   so it used exactly these, and so do we (whole-recording statistics thus enter the
//!   standardisation, as in the reference; they agree with the shipped frames to a few percent).
//!   Loading checks that they commute with the group.
//! - `train_ratio` keeps the first `ceil(r N)` of the `N` training windows (a prefix in time).

use std::path::{Path, PathBuf};

use dha_harmonics::Robot;
use serde_json::Value;

use super::{Dataset, EnergyProbe, Observable, ObservableKind, Standardization, Trajectory, orbit};
use crate::error::KoopmanError;
use crate::symmetry::StateSymmetry;

/// The observables of the state, in order, with their dimensions.
pub const STATE_LAYOUT: [(&str, usize, ObservableKind); 6] = [
    ("joint_pos", 24, ObservableKind::AnglePairs),
    ("joint_vel", 12, ObservableKind::Plain),
    ("base_z", 1, ObservableKind::Plain),
    ("base_vel", 3, ObservableKind::Plain),
    ("base_ori", 3, ObservableKind::Plain),
    ("base_ang_vel", 3, ObservableKind::Plain),
];
/// Fractions of the recording (in time) for training and validation; the rest is the test set.
pub const SPLIT: (f64, f64) = (0.70, 0.15);
pub const GROUPS: [&str; 3] = ["K4xC2", "K4", "C2"];

/// What determines a mini-cheetah dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct MiniCheetahConfig {
    /// The directory holding `mini_cheetah/<terrain>/`.
    pub data_dir: PathBuf,
    pub terrain: String,
    /// `K4xC2`, `K4` or `C2`.
    pub group: String,
    /// Fraction of the training windows kept, in (0, 1].
    pub train_ratio: f64,
}

/// A recording as stored: the 46-dim state over time, in original units, and its moments.
#[derive(Clone, Debug)]
pub struct Recording {
    pub dir: PathBuf,
    pub dt: f64,
    pub state: Trajectory,
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
}

fn read_npy(path: &Path, dim: usize) -> Result<Vec<f64>, KoopmanError> {
    let array = super::npy::read(path)?;
    if array.shape.len() != 3 || array.shape[0] != 1 || array.shape[2] != dim || array.shape[1] == 0 {
        return Err(KoopmanError::data(path, format!("expected shape (1, T, {dim}), found {:?}", array.shape)));
    }
    Ok(array.data)
}

fn numbers(v: &Value, path: &Path, what: &str) -> Result<Vec<f64>, KoopmanError> {
    v.as_array()
        .and_then(|a| a.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
        .ok_or_else(|| KoopmanError::data(path, format!("{what}: expected an array of numbers")))
}

/// Reads the recording in `dir` (`<data_dir>/mini_cheetah/<terrain>`).
pub fn load_recording(dir: &Path) -> Result<Recording, KoopmanError> {
    if !dir.is_dir() {
        return Err(KoopmanError::data(
            dir,
            "recording directory not found (set --data-dir or DHA_DATA_DIR to the directory holding mini_cheetah/)",
        ));
    }
    let meta_path = dir.join("metadata.json");
    let text =
        std::fs::read_to_string(&meta_path).map_err(|e| KoopmanError::data(&meta_path, format!("cannot read: {e}")))?;
    let meta: Value =
        serde_json::from_str(&text).map_err(|e| KoopmanError::data(&meta_path, format!("invalid JSON: {e}")))?;
    let dt = meta
        .pointer("/dynamics_parameters/dt")
        .and_then(Value::as_f64)
        .filter(|dt| dt.is_finite() && *dt > 0.0)
        .ok_or_else(|| KoopmanError::data(&meta_path, "dynamics_parameters.dt: expected a positive number"))?;
    let dim: usize = STATE_LAYOUT.iter().map(|(_, d, _)| d).sum();
    let mut columns: Vec<Vec<f64>> = Vec::new();
    let mut frames = None;
    let (mut mean, mut var) = (Vec::with_capacity(dim), Vec::with_capacity(dim));
    for (name, d, _) in STATE_LAYOUT {
        let path = dir.join(format!("{name}.npy"));
        let values = read_npy(&path, d)?;
        let t = values.len() / d;
        match frames {
            None => frames = Some(t),
            Some(f) if f != t => {
                return Err(KoopmanError::data(&path, format!("{t} frames, but the other observables have {f}")));
            }
            Some(_) => {}
        }
        columns.push(values);
        let moments = meta
            .pointer(&format!("/obs_moments/{name}"))
            .and_then(Value::as_array)
            .filter(|m| m.len() == 2)
            .ok_or_else(|| KoopmanError::data(&meta_path, format!("obs_moments.{name}: expected [mean, variance]")))?;
        let (m, v) = (
            numbers(&moments[0], &meta_path, &format!("obs_moments.{name}[0]"))?,
            numbers(&moments[1], &meta_path, &format!("obs_moments.{name}[1]"))?,
        );
        if m.len() != d || v.len() != d {
            return Err(KoopmanError::data(
                &meta_path,
                format!("obs_moments.{name}: expected {d} means and variances"),
            ));
        }
        if let Some(bad) = v.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
            return Err(KoopmanError::data(&meta_path, format!("obs_moments.{name}: variance {bad} is not positive")));
        }
        mean.extend(m);
        var.extend(v);
    }
    let frames = frames.unwrap_or(0);
    let mut data = Vec::with_capacity(frames * dim);
    for t in 0..frames {
        for ((_, d, _), col) in STATE_LAYOUT.iter().zip(&columns) {
            data.extend_from_slice(&col[t * d..(t + 1) * d]);
        }
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        let (obs, _, _) = STATE_LAYOUT[STATE_LAYOUT
            .iter()
            .scan(0, |acc, (_, d, _)| {
                *acc += d;
                Some(*acc)
            })
            .position(|end| i % dim < end)
            .unwrap_or(0)];
        return Err(KoopmanError::data(
            dir.join(format!("{obs}.npy")),
            format!("non-finite value at frame {}", i / dim),
        ));
    }
    Ok(Recording { dir: dir.to_owned(), dt, state: Trajectory::new(dim, data), mean, var })
}

/// The recording directory of `config`.
pub fn recording_dir(config: &MiniCheetahConfig) -> PathBuf {
    config.data_dir.join("mini_cheetah").join(&config.terrain)
}

/// The dataset of `config` for training windows of horizon `train_horizon` (SPEC 3.2).
pub fn dataset(config: &MiniCheetahConfig, train_horizon: usize) -> Result<Dataset, KoopmanError> {
    if !GROUPS.contains(&config.group.as_str()) {
        return Err(KoopmanError::config(
            "system.group",
            format!("unknown group `{}` for the mini-cheetah: expected one of {}", config.group, GROUPS.join(", ")),
        ));
    }
    if !(config.train_ratio > 0.0 && config.train_ratio <= 1.0) {
        return Err(KoopmanError::config(
            "system.train_ratio",
            format!("must be in (0, 1], got {}", config.train_ratio),
        ));
    }
    let robot = Robot::builtin("mini_cheetah")?;
    let layout_ok = robot.observables().len() == STATE_LAYOUT.len()
        && robot.observables().iter().zip(STATE_LAYOUT).all(|(o, (name, d, _))| o.name() == name && o.dim() == d);
    if !layout_ok {
        return Err(KoopmanError::Numerics(
            "the built-in mini-cheetah description does not have the expected state layout".into(),
        ));
    }
    // The model's group (K4xC2 or a subgroup) and the robot's full symmetry group, whose orbit
    // augments validation and test for every model alike.
    let rep = robot.representation(&config.group)?.clone();
    let full = robot.representation(GROUPS[0])?.clone();
    let rec = load_recording(&recording_dir(config))?;
    let dim = rec.state.dim();
    let std: Vec<f64> = rec.var.iter().map(|v| v.sqrt()).collect();
    check_symmetric_moments(&full, &rec, &std)?;
    let standardization = Standardization { mean: rec.mean.clone(), std };
    let t = rec.state.len();
    let n_train = (SPLIT.0 * t as f64).floor() as usize;
    let n_val = (SPLIT.1 * t as f64).floor() as usize;
    if n_train <= train_horizon + 1 || n_val < 2 || t - n_train - n_val < 2 {
        return Err(KoopmanError::data(&rec.dir, format!("recording of {t} frames is too short to split")));
    }
    let train_seg = rec.state.segment(0..n_train);
    let windows = n_train - train_horizon;
    let keep = ((windows as f64 * config.train_ratio - 1e-9).ceil() as usize).clamp(1, windows);
    let train = standardization.apply(&train_seg.prefix(keep + train_horizon));
    let val = standardization.apply(&rec.state.segment(n_train..n_train + n_val));
    let test_raw = rec.state.segment(n_train + n_val..t);
    let test = standardization.apply(&test_raw);
    let mut offset = 0;
    let observables = STATE_LAYOUT
        .iter()
        .map(|&(name, d, kind)| {
            offset += d;
            Observable { name: name.to_owned(), range: offset - d..offset, kind }
        })
        .collect();
    debug_assert_eq!(offset, dim);
    let energy = EnergyProbe {
        name: "joint kinetic energy 0.5 |qdot|^2".to_owned(),
        range: robot.observable("joint_vel")?.range(),
        rep: robot.observable_representation(&config.group, "joint_vel")?,
        trajectory: test_raw,
    };
    Ok(Dataset {
        name: format!("mini_cheetah {} {}", config.terrain, config.group),
        dt: rec.dt,
        train: vec![train],
        val: orbit(&[val], &full),
        test: orbit(&[test], &full),
        symmetry: StateSymmetry::new(&rep)?,
        observables,
        standardization: Some(standardization),
        orbit: full.group().order(),
        energy,
        files: None,
    })
}

/// The standardisation must commute with the group: `rho(g) mean = mean` and `rho(g)` maps
/// coordinates onto coordinates of equal standard deviation.
fn check_symmetric_moments(
    rep: &dha_harmonics::Representation,
    rec: &Recording,
    std: &[f64],
) -> Result<(), KoopmanError> {
    let dim = std.len();
    for g in rep.group().elements() {
        let m = rep.matrix(g);
        for i in 0..dim {
            let gm: f64 = (0..dim).map(|j| m[(i, j)] * rec.mean[j]).sum();
            let scale = rec.mean[i].abs().max(std[i]).max(1e-12);
            if (gm - rec.mean[i]).abs() > 1e-6 * scale {
                return Err(KoopmanError::data(
                    rec.dir.join("metadata.json"),
                    format!("obs_moments: the mean of state coordinate {i} is not invariant under the group"),
                ));
            }
            for j in 0..dim {
                if m[(i, j)] != 0.0 && (std[i] - std[j]).abs() > 1e-6 * std[i].max(std[j]) {
                    return Err(KoopmanError::data(
                        rec.dir.join("metadata.json"),
                        format!(
                            "obs_moments: state coordinates {i} and {j} are related by the group but have different variances"
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn data_dir() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data"))
    }

    #[test]
    fn loads_the_flat_recording_with_the_documented_split() {
        let config =
            MiniCheetahConfig { data_dir: data_dir(), terrain: "flat".into(), group: "K4xC2".into(), train_ratio: 1.0 };
        let data = dataset(&config, 30).unwrap();
        let t = 7771;
        let (n_train, n_val) = (5439, 1165);
        assert_eq!(data.train.len(), 1);
        assert_eq!(data.train[0].len(), n_train);
        assert_eq!(data.val.len(), 8);
        assert_eq!(data.test.len(), 8);
        assert!(data.val.iter().all(|v| v.len() == n_val && v.dim() == 46));
        assert!(data.test.iter().all(|v| v.len() == t - n_train - n_val));
        assert_eq!(data.dt, 0.003);
        assert_eq!(data.energy.range, 24..36);
        // Every window of 31 states of the training split is a training window.
        let series: Vec<crate::eval::Series<f32>> =
            data.train.iter().map(|t| crate::eval::Series::from_f64(46, t.as_slice(), None)).collect();
        assert_eq!(crate::train::windows(&series, 30).len(), n_train - 30);
        // Standardised joint velocities have unit second moment per irrep copy on the whole
        // recording; on the training split they are of order one.
        let jv: f64 =
            (0..n_train).map(|s| data.train[0].state(s)[24..36].iter().map(|v| v * v).sum::<f64>()).sum::<f64>()
                / (12 * n_train) as f64;
        assert!(jv > 0.3 && jv < 3.0, "{jv}");
        // train_ratio keeps a prefix of the windows.
        let small = dataset(&MiniCheetahConfig { train_ratio: 0.1, ..config.clone() }, 30).unwrap();
        assert_eq!(small.train[0].len(), (0.1 * (n_train - 30) as f64).ceil() as usize + 30);
        assert_eq!(small.train[0].as_slice(), &data.train[0].as_slice()[..small.train[0].len() * 46]);
        // A subgroup changes the model's group, not the test data.
        let c2 = dataset(&MiniCheetahConfig { group: "C2".into(), ..config }, 30).unwrap();
        assert_eq!(c2.val, data.val);
        assert_eq!(c2.symmetry.order(), 2);
    }

    #[test]
    fn stored_moments_are_close_to_the_symmetric_moments_of_the_recording() {
        // joint_vel: the group permutes the legs (with signs), so the symmetric mean is zero and
        // the symmetric variance of a joint is its second moment averaged over the four legs.
        // The stored values agree with the shipped recording to about 3% (they were computed
        // by the reference on its copy of the data), and are exactly symmetric.
        let rec = load_recording(&data_dir().join("mini_cheetah/flat")).unwrap();
        let n = rec.state.len();
        for joint in 0..3 {
            let second: f64 = (0..n)
                .map(|t| (0..4).map(|leg| rec.state.state(t)[24 + 3 * leg + joint].powi(2)).sum::<f64>() / 4.0)
                .sum::<f64>()
                / n as f64;
            for leg in 0..4 {
                let stored = rec.var[24 + 3 * leg + joint];
                assert!((second - stored).abs() < 0.05 * stored, "joint {joint}: {second} vs stored {stored}");
                assert!((stored - rec.var[24 + joint]).abs() < 1e-12 * stored);
                assert_eq!(rec.mean[24 + 3 * leg + joint], 0.0);
            }
        }
        // base_vel: a vector, each axis its own irrep copy.
        for axis in 0..3 {
            let second: f64 = (0..n).map(|t| rec.state.state(t)[37 + axis].powi(2)).sum::<f64>() / n as f64;
            let stored = rec.var[37 + axis];
            assert!((second - stored).abs() < 0.05 * stored, "base_vel {axis}: {second} vs {stored}");
        }
        // joint_pos is not standardised.
        assert!(rec.mean[..24].iter().all(|&m| m == 0.0) && rec.var[..24].iter().all(|&v| v == 1.0));
    }

    #[test]
    fn missing_data_names_the_path() {
        let config = MiniCheetahConfig {
            data_dir: PathBuf::from("/nonexistent/data"),
            terrain: "flat".into(),
            group: "K4xC2".into(),
            train_ratio: 1.0,
        };
        let err = dataset(&config, 30).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/data/mini_cheetah/flat"), "{err}");
        let err = read_npy(&data_dir().join("mini_cheetah/flat/metadata.json"), 3).unwrap_err().to_string();
        assert!(err.contains("metadata.json") && err.contains("not a .npy"), "{err}");
        let err = read_npy(&data_dir().join("mini_cheetah/flat/base_vel.npy"), 4).unwrap_err().to_string();
        assert!(err.contains("expected shape (1, T, 4)"), "{err}");
    }
}
