//! What `dha data check` (and the Python package's `Dataset.check`) reports of a recorded
//! dataset: sizes, group and isotypic multiplicities, orbit layout, the horizons its splits fit.

use std::path::PathBuf;

use dha_koopman::KoopmanError;
use dha_koopman::data::Horizons;
use dha_koopman::data::trajectories::{Recorded, TrainSelection};
use dha_proto::job::{JobDraft, SystemDraft};
use serde::Serialize;

/// A dataset, loaded as a job would load it, and checked.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckReport {
    pub name: String,
    /// The directory it was read from (none for arrays).
    pub directory: Option<PathBuf>,
    pub dt: f64,
    pub state_dim: usize,
    /// Training trajectories and frames of each.
    pub train: (usize, usize),
    /// Validation and test trajectories as stored (orbit copies included when stored).
    pub val: usize,
    pub test: usize,
    /// How validation and test hold their orbits (`element_major`, `trajectory_major`, `absent`).
    pub orbit: String,
    /// Validation and test trajectories with every orbit copy.
    pub val_with_orbit: usize,
    pub test_with_orbit: usize,
    /// The model's group and its order.
    pub group: String,
    pub order: usize,
    /// `(irrep, multiplicity)` of each isotypic subspace of the state, trivial first.
    pub isotypic: Vec<(String, usize)>,
    pub subgroups: Vec<String>,
    pub horizon: usize,
    pub eval_horizon: usize,
    pub test_horizon: usize,
    /// Whether the horizons are a job's defaults (none was given).
    pub default_horizons: bool,
    pub standardized: bool,
    /// `(name, start, end)` of each observable.
    pub observables: Vec<(String, usize, usize)>,
}

/// Loads `recorded` as a job with model group `group` would (all of its training trajectories)
/// and checks that its splits fit windows of the horizons (a job's defaults where `None`).
pub fn check(
    recorded: &Recorded,
    group: Option<&str>,
    horizons: [Option<usize>; 3],
) -> Result<CheckReport, KoopmanError> {
    let data = recorded.dataset(group, &TrainSelection::Ratio { ratio: 1.0, seed: 0 })?;
    // The horizons a job on this dataset gets unless it sets them.
    let draft = JobDraft {
        system: Some(SystemDraft::Trajectories {
            path: Some("dataset".to_owned()),
            group: None,
            train_ratio: None,
            train_trajectories: None,
        }),
        ..JobDraft::default()
    };
    let defaults = draft.resolve().map_err(|e| KoopmanError::config(&e.field, e.message))?.training;
    let [train, eval, test] = horizons;
    let h = Horizons {
        train: train.unwrap_or(defaults.horizon),
        eval: eval.unwrap_or(defaults.eval_horizon),
        test: test.unwrap_or(defaults.test_horizon),
    };
    data.check_horizons(h)?;
    let summary = recorded.summary();
    let sym = &data.symmetry;
    Ok(CheckReport {
        name: summary.name,
        directory: recorded.dir().map(ToOwned::to_owned),
        dt: summary.dt,
        state_dim: summary.state_dim,
        train: summary.train,
        val: summary.val.0,
        test: summary.test.0,
        orbit: summary.orbit.as_str().to_owned(),
        val_with_orbit: data.val.len(),
        test_with_orbit: data.test.len(),
        group: sym.group().name().to_owned(),
        order: sym.order(),
        isotypic: sym
            .decomposition()
            .subspaces()
            .iter()
            .map(|s| (sym.irrep_id(s.irrep()).to_owned(), s.multiplicity()))
            .collect(),
        subgroups: summary.subgroups,
        horizon: h.train,
        eval_horizon: h.eval,
        test_horizon: h.test,
        default_horizons: horizons.iter().all(Option::is_none),
        standardized: data.standardization.is_some(),
        observables: data.observables.iter().map(|o| (o.name.clone(), o.range.start, o.range.end)).collect(),
    })
}

impl std::fmt::Display for CheckReport {
    /// The lines `dha data check` prints.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "dataset       {}", self.name)?;
        if let Some(dir) = &self.directory {
            writeln!(f, "directory     {}", dir.display())?;
        }
        writeln!(f, "dt            {} s", self.dt)?;
        writeln!(f, "state         {} dims", self.state_dim)?;
        writeln!(f, "train         {} trajectories of {} frames", self.train.0, self.train.1)?;
        writeln!(
            f,
            "val / test    {} / {} trajectories (orbit {} as stored), {} / {} with the orbit",
            self.val, self.test, self.orbit, self.val_with_orbit, self.test_with_orbit
        )?;
        writeln!(f, "group         {} (order {})", self.group, self.order)?;
        let mults: Vec<String> = self.isotypic.iter().map(|(k, m)| format!("{k} x{m}")).collect();
        writeln!(f, "isotypic      {}", mults.join(", "))?;
        if !self.subgroups.is_empty() {
            writeln!(f, "subgroups     {}", self.subgroups.join(", "))?;
        }
        writeln!(
            f,
            "horizons      training {}, validation {}, test {} (windows of H + 1 states fit every split{})",
            self.horizon,
            self.eval_horizon,
            self.test_horizon,
            if self.default_horizons { "; a job's defaults" } else { "" }
        )?;
        writeln!(f, "standardised  {}", if self.standardized { "yes" } else { "no" })?;
        for (name, start, end) in &self.observables {
            writeln!(f, "observable    {name} {start}..{end}")?;
        }
        Ok(())
    }
}
