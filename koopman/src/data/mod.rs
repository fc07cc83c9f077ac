//! Datasets: trajectories split into train/validation/test, the group acting on the state, and
//! what evaluation needs to report errors in original units.
//!
//! - [`linear`]: the synthetic constrained symmetric linear systems of SPEC 3.1 (generated).
//! - [`mini_cheetah`]: the mini-cheetah recordings of SPEC 3.2.
//! - [`trajectories`]: recorded trajectories a user brings (a directory of `.npy` arrays and
//!   a `dataset.json`).
//! - [`reference`]: conversion of the paper's own exported datasets into [`trajectories`]
//!   directories.
//! - [`npy`]: reading and writing `.npy` arrays. These modules are the only code of the crate
//!   that touches files.

pub mod linear;
pub mod mini_cheetah;
pub mod npy;
pub mod reference;
pub mod stats;
pub mod trajectories;

use std::ops::Range;
use std::path::PathBuf;

use dha_harmonics::Representation;

use crate::error::KoopmanError;
use crate::symmetry::StateSymmetry;

/// A trajectory of states: `dim x len`, column-major (state `t` at `t dim ..`).
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    dim: usize,
    data: Vec<f64>,
}

impl Trajectory {
    pub fn new(dim: usize, data: Vec<f64>) -> Trajectory {
        assert!(dim > 0 && data.len().is_multiple_of(dim), "a trajectory holds whole states");
        Trajectory { dim, data }
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of states.
    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn state(&self, t: usize) -> &[f64] {
        &self.data[t * self.dim..(t + 1) * self.dim]
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    /// The first `len` states.
    pub fn prefix(&self, len: usize) -> Trajectory {
        Trajectory::new(self.dim, self.data[..len * self.dim].to_vec())
    }

    /// States `range`.
    pub fn segment(&self, range: Range<usize>) -> Trajectory {
        Trajectory::new(self.dim, self.data[range.start * self.dim..range.end * self.dim].to_vec())
    }

    /// Every state multiplied by the `dim x dim` matrix `m` (column-major).
    pub fn mapped(&self, m: &[f64]) -> Trajectory {
        let d = self.dim;
        assert_eq!(m.len(), d * d);
        let mut out = vec![0.0; self.data.len()];
        for (x, y) in self.data.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            for (j, &xj) in x.iter().enumerate() {
                if xj != 0.0 {
                    for (yi, &mij) in y.iter_mut().zip(&m[j * d..(j + 1) * d]) {
                        *yi += mij * xj;
                    }
                }
            }
        }
        Trajectory::new(d, out)
    }
}

/// Every trajectory transformed by every group element (trajectory-major, elements in order;
/// element 0, the identity, first).
pub fn orbit(trajectories: &[Trajectory], rep: &Representation) -> Vec<Trajectory> {
    let mats: Vec<&[f64]> = rep.matrices().iter().map(|m| m.as_slice()).collect();
    trajectories.iter().flat_map(|t| mats.iter().map(move |m| t.mapped(m))).collect()
}

/// How an observable's error is measured in original units.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObservableKind {
    /// Interleaved `[cos q, sin q]` pairs: errors are of the angles `q = atan2(sin, cos)`,
    /// wrapped to `(-pi, pi]`.
    AnglePairs,
    /// Errors of the coordinates themselves.
    Plain,
}

/// A named slice of a structured state.
#[derive(Clone, Debug, PartialEq)]
pub struct Observable {
    pub name: String,
    pub range: Range<usize>,
    pub kind: ObservableKind,
}

/// `x_model = (x - mean) / std` per coordinate.
#[derive(Clone, Debug, PartialEq)]
pub struct Standardization {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl Standardization {
    pub fn apply(&self, t: &Trajectory) -> Trajectory {
        let mut data = t.as_slice().to_vec();
        for x in data.chunks_exact_mut(t.dim()) {
            for ((v, m), s) in x.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
        Trajectory::new(t.dim(), data)
    }

    /// Back to original units, in place, for one state.
    pub fn undo(&self, x: &mut [f64]) {
        for ((v, m), s) in x.iter_mut().zip(&self.mean).zip(&self.std) {
            *v = *v * s + m;
        }
    }
}

/// The trajectory and quadratic energy of the DHA energy decomposition.
#[derive(Clone, Debug)]
pub struct EnergyProbe {
    /// E.g. `"joint kinetic energy"`.
    pub name: String,
    /// The coordinates of the state whose energy `0.5 |v|^2` is decomposed.
    pub range: Range<usize>,
    /// The group's action on those coordinates.
    pub rep: Representation,
    /// A trajectory of full states in original units.
    pub trajectory: Trajectory,
}

/// A dataset ready for training: trajectories in the coordinates the models read (before the
/// eDAE's change to isotypic coordinates), validation and test already orbit-augmented.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub name: String,
    /// Seconds between states.
    pub dt: f64,
    pub train: Vec<Trajectory>,
    pub val: Vec<Trajectory>,
    pub test: Vec<Trajectory>,
    /// The group acting on the states (in these coordinates).
    pub symmetry: StateSymmetry,
    /// Structured states (mini-cheetah): per-observable errors are reported.
    pub observables: Vec<Observable>,
    /// Set when the states were standardised; undone for per-observable errors.
    pub standardization: Option<Standardization>,
    /// Validation and test hold, for each original trajectory, its `orbit` transformed copies
    /// in a row (identity first), under the system's full symmetry group (which may be larger
    /// than the model's group [`Dataset::symmetry`]).
    pub orbit: usize,
    pub energy: EnergyProbe,
    /// The files the splits were read from (recorded trajectories), named by errors about them.
    pub files: Option<SplitFiles>,
}

/// Where a dataset's splits were read from.
#[derive(Clone, Debug, PartialEq)]
pub struct SplitFiles {
    pub train: PathBuf,
    pub val: PathBuf,
    pub test: PathBuf,
}

/// The horizons of a run's windows: training windows of `train + 1` states, validation
/// windows of `eval + 1`, test windows of `test + 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Horizons {
    pub train: usize,
    pub eval: usize,
    pub test: usize,
}

impl Dataset {
    pub fn state_dim(&self) -> usize {
        self.symmetry.representation().dim()
    }

    /// Checks that the splits are long enough for windows of `h`: some training trajectory
    /// holds a training window, every validation and test trajectory a window of its horizon.
    /// The error names the split's file when the dataset was read from files (else the job
    /// field), its length and the window it needs.
    pub fn check_horizons(&self, h: Horizons) -> Result<(), KoopmanError> {
        let files = self.files.as_ref();
        let splits = [
            (&self.train, h.train, "training", "training.horizon", files.map(|f| &f.train)),
            (&self.val, h.eval, "validation", "training.eval_horizon", files.map(|f| &f.val)),
            (&self.test, h.test, "test", "training.test_horizon", files.map(|f| &f.test)),
        ];
        for (trajs, horizon, what, field, file) in splits {
            let (longest, shortest) = trajs.iter().fold((0, usize::MAX), |(l, s), t| (l.max(t.len()), s.min(t.len())));
            // Training needs one window; validation and test score every trajectory.
            let len = if what == "training" { longest } else { shortest };
            if trajs.is_empty() || len > horizon {
                continue;
            }
            let message = if what == "training" {
                format!("no training trajectory is longer than {len} frames")
            } else {
                format!("{what} trajectories of {len} frames (the shortest)")
            } + &format!(
                ", too short for {what} windows of {} states ({field} = {horizon}): use {field} <= {} or longer trajectories",
                horizon + 1,
                len.saturating_sub(1)
            );
            return Err(match file {
                Some(path) => KoopmanError::data(path, message),
                None => KoopmanError::config(field, message),
            });
        }
        Ok(())
    }
}
