//! Statistics of a dataset directory's training trajectories, for comparing two generators of
//! the same kind of system (ours and the paper's): the scale of the state, its energy per
//! isotypic subspace, the spectrum of `A` and the constraint activity.

use std::fmt;
use std::path::Path;

use nalgebra::DMatrix;
use serde::Serialize;

use super::npy;
use super::trajectories::{self, TrainSelection, TrajectoriesConfig};
use crate::error::KoopmanError;

/// A state is on a constraint when `n . x - z` is within this distance of zero (the planes
/// are stored with unit normals; float32 states).
pub const ON_PLANE: f64 = 1e-5;

#[derive(Clone, Debug, Serialize)]
pub struct DatasetStats {
    pub name: String,
    pub dt: f64,
    pub state_dim: usize,
    pub train_trajectories: usize,
    pub frames: usize,
    /// `sqrt(mean |x|^2)` over every training state.
    pub rms_norm: f64,
    /// Mean `|x_0|` of the training trajectories' initial states, and its minimum.
    pub initial_norm_mean: f64,
    pub initial_norm_min: f64,
    /// `sqrt(mean |x_{t+1} - x_t|^2)`.
    pub rms_step: f64,
    /// `(isotypic subspace, share of the mean squared norm)`.
    pub energy: Vec<(String, f64)>,
    pub spectrum: Option<Spectrum>,
    pub constraints: Option<ConstraintActivity>,
}

/// Eigenvalues of the continuous-time `A`.
#[derive(Clone, Debug, Serialize)]
pub struct Spectrum {
    pub eigenvalues: usize,
    /// With `|re| < 1e-9`: modes that neither decay nor grow.
    pub marginal: usize,
    /// Over the decaying modes: the largest and smallest `-1/re` (time constants, seconds).
    pub time_constant_max: Option<f64>,
    pub time_constant_min: Option<f64>,
    /// Over eigenvalues with `im > 1e-9`: the range of `im`.
    pub im_min: Option<f64>,
    pub im_max: Option<f64>,
}

/// How often the trajectories touch their constraints `n . x >= z`.
#[derive(Clone, Debug, Serialize)]
pub struct ConstraintActivity {
    pub rows: usize,
    /// Fraction of training states on some plane (within [`ON_PLANE`]).
    pub states_on_a_plane: f64,
    /// Fraction of training trajectories with at least one state on a plane.
    pub trajectories_touching: f64,
    /// Fraction of initial states on a plane.
    pub initial_states_on_a_plane: f64,
    /// Smallest `n . x - z` over the training states (negative: infeasible).
    pub min_gap: f64,
    /// Mean distance of the planes from the origin (`-z` for unit normals).
    pub mean_plane_distance: f64,
}

fn opt_matrix(path: &Path) -> Result<Option<npy::Array>, KoopmanError> {
    if !path.is_file() {
        return Ok(None);
    }
    npy::read(path).map(Some)
}

/// The statistics of the dataset in `dir` (its dataset group; training trajectories only).
pub fn dataset_stats(dir: &Path) -> Result<DatasetStats, KoopmanError> {
    let summary = trajectories::summary(dir)?;
    let data = trajectories::dataset(&TrajectoriesConfig {
        dir: dir.to_owned(),
        group: None,
        train: TrainSelection::Ratio { ratio: 1.0, seed: 0 },
    })?;
    let d = data.state_dim();
    let states: Vec<&[f64]> = data.train.iter().flat_map(|t| t.as_slice().chunks_exact(d)).collect();
    let n = states.len() as f64;
    let sq = |x: &[f64]| x.iter().map(|v| v * v).sum::<f64>();
    let rms_norm = (states.iter().map(|x| sq(x)).sum::<f64>() / n).sqrt();
    let x0: Vec<f64> = data.train.iter().map(|t| sq(t.state(0)).sqrt()).collect();
    let mut steps = 0.0;
    let mut n_steps = 0usize;
    for t in &data.train {
        for k in 1..t.len() {
            steps += t.state(k).iter().zip(t.state(k - 1)).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
            n_steps += 1;
        }
    }
    let dec = data.symmetry.decomposition();
    let total: f64 = states.iter().map(|x| sq(x)).sum();
    let energy = dec
        .subspaces()
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let b = dec.basis(i);
            let e: f64 =
                states.iter().map(|x| (b.transpose() * nalgebra::DVector::from_column_slice(x)).norm_squared()).sum();
            (data.symmetry.irrep_id(s.irrep()).to_owned(), e / total)
        })
        .collect();
    let spectrum = match opt_matrix(&dir.join("transition_matrix.npy"))? {
        Some(a) if a.shape == [d, d] => {
            let m = DMatrix::from_row_slice(d, d, &a.data);
            let eig = m.complex_eigenvalues();
            let marginal = eig.iter().filter(|l| l.re.abs() < 1e-9).count();
            let tau: Vec<f64> = eig.iter().filter(|l| l.re < -1e-9).map(|l| -1.0 / l.re).collect();
            let im: Vec<f64> = eig.iter().filter(|l| l.im > 1e-9).map(|l| l.im).collect();
            let fold = |v: &[f64], f: fn(f64, f64) -> f64| v.iter().copied().reduce(f);
            Some(Spectrum {
                eigenvalues: eig.len(),
                marginal,
                time_constant_max: fold(&tau, f64::max),
                time_constant_min: fold(&tau, f64::min),
                im_min: fold(&im, f64::min),
                im_max: fold(&im, f64::max),
            })
        }
        _ => None,
    };
    let constraints =
        match (opt_matrix(&dir.join("constraint_matrix.npy"))?, opt_matrix(&dir.join("constraint_vector.npy"))?) {
            (Some(pa), Some(za)) if pa.shape.len() == 2 && pa.shape[1] == d && za.data.len() == pa.shape[0] => {
                let (rows, p, z) = (pa.shape[0], &pa.data, &za.data);
                let normals: Vec<(Vec<f64>, f64)> = (0..rows)
                    .map(|r| {
                        let row = &p[r * d..(r + 1) * d];
                        let norm = sq(row).sqrt();
                        (row.iter().map(|v| v / norm).collect(), z[r] / norm)
                    })
                    .collect();
                let gap = |x: &[f64]| {
                    normals
                        .iter()
                        .map(|(nv, zr)| nv.iter().zip(x).map(|(a, b)| a * b).sum::<f64>() - zr)
                        .fold(f64::INFINITY, f64::min)
                };
                let on = |x: &[f64]| gap(x).abs() <= ON_PLANE * (1.0 + sq(x).sqrt());
                let touching = data.train.iter().filter(|t| t.as_slice().chunks_exact(d).any(on)).count();
                Some(ConstraintActivity {
                    rows,
                    states_on_a_plane: states.iter().filter(|x| on(x)).count() as f64 / n,
                    trajectories_touching: touching as f64 / data.train.len() as f64,
                    initial_states_on_a_plane: data.train.iter().filter(|t| on(t.state(0))).count() as f64
                        / data.train.len() as f64,
                    min_gap: states.iter().map(|x| gap(x)).fold(f64::INFINITY, f64::min),
                    mean_plane_distance: normals.iter().map(|(_, zr)| -zr).sum::<f64>() / rows as f64,
                })
            }
            _ => None,
        };
    Ok(DatasetStats {
        name: summary.name,
        dt: summary.dt,
        state_dim: d,
        train_trajectories: data.train.len(),
        frames: summary.train.1,
        rms_norm,
        initial_norm_mean: x0.iter().sum::<f64>() / x0.len() as f64,
        initial_norm_min: x0.iter().copied().fold(f64::INFINITY, f64::min),
        rms_step: (steps / n_steps as f64).sqrt(),
        energy,
        spectrum,
        constraints,
    })
}

impl fmt::Display for DatasetStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.4}"));
        writeln!(f, "dataset            {}", self.name)?;
        writeln!(
            f,
            "train              {} trajectories x {} frames, |X| = {}, dt {:.5} s",
            self.train_trajectories, self.frames, self.state_dim, self.dt
        )?;
        writeln!(f, "rms |x|            {:.4}", self.rms_norm)?;
        writeln!(f, "|x_0| mean / min   {:.4} / {:.4}", self.initial_norm_mean, self.initial_norm_min)?;
        writeln!(f, "rms |x_t+1 - x_t|  {:.4}", self.rms_step)?;
        let shares: Vec<String> = self.energy.iter().map(|(k, v)| format!("{k} {:.3}", v)).collect();
        writeln!(f, "energy shares      {}", shares.join(", "))?;
        if let Some(s) = &self.spectrum {
            writeln!(
                f,
                "spectrum of A      {} eigenvalues, {} marginal (re = 0); time constants {} .. {} s; im {} .. {}",
                s.eigenvalues,
                s.marginal,
                o(s.time_constant_min),
                o(s.time_constant_max),
                o(s.im_min),
                o(s.im_max)
            )?;
        }
        if let Some(c) = &self.constraints {
            writeln!(
                f,
                "constraints        {} planes at mean distance {:.4}; states on a plane {:.4}; trajectories touching {:.3}; initial states on a plane {:.3}; min gap {:.2e}",
                c.rows,
                c.mean_plane_distance,
                c.states_on_a_plane,
                c.trajectories_touching,
                c.initial_states_on_a_plane,
                c.min_gap
            )?;
        }
        Ok(())
    }
}
