//! `dha.Dataset`: a dataset a job trains on, in memory. Recorded trajectories handed over as
//! arrays or read from a dataset directory (checked as `dha data check` checks them), or one of
//! the built-in systems (the synthetic linear systems, the mini-cheetah recordings) named by
//! the same fields as a job file's `system`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use dha_exec::execute::{ExecContext, run_config};
use dha_koopman::data::trajectories::{
    self, Arrays, OrbitLayout, Recorded, RepMatrices, Split, SplitArray, TrainSelection,
};
use dha_koopman::data::{Dataset as Loaded, Observable, ObservableKind, Trajectory};
use dha_proto::job::JobDraft;
use dha_proto::{JobSpec, SystemSpec};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{floats, matrices, to_numpy};
use crate::errors::{Error, Kind};

/// Where a dataset comes from.
#[derive(Clone, Debug)]
pub(crate) enum Source {
    /// Recorded trajectories (arrays, or a dataset directory), checked.
    Recorded(Arc<Recorded>),
    /// A built-in system, as a job's `system` resolves it, and the data directory of its files.
    Builtin { system: SystemSpec, data_dir: PathBuf },
}

/// A dataset a job trains on: recorded trajectories (``Dataset.from_arrays``,
/// ``Dataset.open``) or a built-in system (``Dataset.linear``, ``Dataset.mini_cheetah``,
/// ``Dataset.system``). Pass it to ``dha.train(job, dataset)``; the job's ``system`` may then be
/// left out.
#[pyclass(module = "dha", name = "Dataset", frozen)]
pub struct Dataset {
    pub(crate) source: Source,
}

/// The label of a dataset given as arrays in a job's `system.path` (no such directory exists).
pub(crate) const ARRAYS_PATH: &str = "<arrays>";

fn system_error(e: dha_proto::SpecError) -> Error {
    Error::new(Kind::Config, e.to_string())
}

impl Dataset {
    /// The `system` section of a job on this dataset.
    pub(crate) fn system_value(&self) -> serde_json::Value {
        match &self.source {
            Source::Recorded(r) => {
                let path = r.dir().map_or_else(|| format!("{ARRAYS_PATH} {}", r.name()), |d| d.display().to_string());
                serde_json::json!({ "kind": "trajectories", "path": path })
            }
            Source::Builtin { system, .. } => serde_json::to_value(system).unwrap_or(serde_json::Value::Null),
        }
    }

    /// The data directory built-in recordings are read from (`None`: the default).
    pub(crate) fn data_dir(&self) -> Option<PathBuf> {
        match &self.source {
            Source::Builtin { data_dir, .. } => Some(data_dir.clone()),
            Source::Recorded(_) => None,
        }
    }

    /// The dataset as a job with this system's defaults loads it (every training trajectory).
    fn load(&self) -> Result<Loaded, Error> {
        match &self.source {
            Source::Recorded(r) => Ok(r.dataset(None, &TrainSelection::Ratio { ratio: 1.0, seed: 0 })?),
            Source::Builtin { system, data_dir } => {
                let spec = spec_of(system)?;
                let config = run_config(&spec, &ExecContext::new(data_dir.clone(), 1)).map_err(Error::from)?;
                Ok(dha_koopman::experiment::load_dataset(&config.system, config.train.hyper.horizon)?)
            }
        }
    }
}

/// A job with `system` and every other field at its default.
fn spec_of(system: &SystemSpec) -> Result<JobSpec, Error> {
    let text = serde_json::json!({ "system": system }).to_string();
    JobSpec::from_json(&text).map_err(system_error)
}

/// The data directory: `data_dir`, else `DHA_DATA_DIR`, else the repository's `data/` when the
/// package runs from a checkout, else `./data`.
pub(crate) fn resolve_data_dir(data_dir: Option<PathBuf>) -> PathBuf {
    if let Some(d) = data_dir {
        return d;
    }
    if let Some(d) = std::env::var_os("DHA_DATA_DIR") {
        return PathBuf::from(d);
    }
    let checkout = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data"));
    if checkout.is_dir() { checkout } else { PathBuf::from("data") }
}

/// Trajectories `[n, T, |X|]` as one float64 array (every trajectory of one length), or a list
/// of `[T, |X|]` arrays.
fn trajectories_to_py(py: Python<'_>, ts: &[Trajectory]) -> PyResult<Py<PyAny>> {
    let Some(first) = ts.first() else {
        return Ok(to_numpy(py, &[0, 0, 0], Vec::new())?.into_any().unbind());
    };
    let (t, d) = (first.len(), first.dim());
    if ts.iter().all(|x| x.len() == t) {
        let values = ts.iter().flat_map(|x| x.as_slice().iter().copied()).collect();
        return Ok(to_numpy(py, &[ts.len(), t, d], values)?.into_any().unbind());
    }
    let list = PyList::empty(py);
    for x in ts {
        list.append(to_numpy(py, &[x.len(), d], x.as_slice().to_vec())?)?;
    }
    Ok(list.into_any().unbind())
}

/// One split argument: `[trajectories, time, |X|]`.
fn split(obj: &Bound<'_, PyAny>, name: &str) -> Result<SplitArray, Error> {
    let (shape, values) = floats(obj, name, &[3], "trajectories of shape [trajectories, time, |X|]")?;
    Ok(SplitArray { shape: (shape[0], shape[1], shape[2]), data: values.to_vec() })
}

/// `observables`: a list of `{"name", "start", "end", "kind"}` dictionaries or `(name, start,
/// end[, kind])` tuples, `kind` `plain` (default) or `angle_pairs`.
fn observables(obj: &Bound<'_, PyAny>) -> Result<Vec<Observable>, Error> {
    let bad = |i: usize, why: &str| {
        Error::arg(
            "observables",
            format!(
                "entry {i} {why}: give {{\"name\": str, \"start\": int, \"end\": int, \"kind\": \"plain\" | \"angle_pairs\"}} or (name, start, end[, kind])"
            ),
        )
    };
    let mut out = Vec::new();
    for (i, item) in obj.try_iter().map_err(|_| Error::arg("observables", "expected a list"))?.enumerate() {
        let item = item.map_err(|e| Error::arg("observables", e))?;
        let (name, start, end, kind): (String, usize, usize, String) = if let Ok(d) = item.cast::<PyDict>() {
            let get = |k: &str| d.get_item(k).ok().flatten();
            (
                get("name").and_then(|v| v.extract().ok()).ok_or_else(|| bad(i, "has no str `name`"))?,
                get("start").and_then(|v| v.extract().ok()).ok_or_else(|| bad(i, "has no int `start`"))?,
                get("end").and_then(|v| v.extract().ok()).ok_or_else(|| bad(i, "has no int `end`"))?,
                get("kind")
                    .map_or(Ok("plain".to_owned()), |v| v.extract())
                    .map_err(|_| bad(i, "has a `kind` that is not a str"))?,
            )
        } else if let Ok((name, start, end)) = item.extract::<(String, usize, usize)>() {
            (name, start, end, "plain".to_owned())
        } else if let Ok(t) = item.extract::<(String, usize, usize, String)>() {
            t
        } else {
            return Err(bad(i, "is neither a dictionary nor a tuple"));
        };
        let kind = match kind.as_str() {
            "plain" => ObservableKind::Plain,
            "angle_pairs" => ObservableKind::AnglePairs,
            other => return Err(bad(i, &format!("has kind `{other}`"))),
        };
        out.push(Observable { name, range: start..end, kind });
    }
    Ok(out)
}

#[pymethods]
impl Dataset {
    /// Recorded trajectories handed over as arrays, checked as a dataset directory is.
    ///
    /// ``train``, ``val``, ``test``: float32 or float64 arrays ``[trajectories, time, |X|]`` in
    /// the data's own units. ``group``: a group name (``"C5"``, ``"K4xC2"``, ``"D4"``), or None to
    /// take the group the ``generators`` generate. Its action on the state: ``generators``
    /// (``[k, |X|, |X|]``, the images of the group's generators in the order of
    /// ``dha.Group(name).generator_names``) or ``elements`` (``[|G|, |X|, |X|]``, every element in
    /// the order of ``Group(name).elements``). ``dt``: seconds between states. ``observables``:
    /// named coordinate ranges whose errors are reported in original units.
    /// ``standardize``: standardise with symmetric moments of ``train``. ``val_test_orbit``:
    /// ``"absent"`` (``val`` and ``test`` hold originals; their group orbit is added),
    /// ``"element_major"`` or ``"trajectory_major"`` (they hold it already). ``subgroups``:
    /// ``{label: generators}`` of further groups a job may choose with ``system.group``.
    /// Raises ValueError naming the argument at fault.
    #[staticmethod]
    #[pyo3(signature = (train, val, test, *, group, dt, generators=None, elements=None, observables=None, standardize=false, val_test_orbit="absent", subgroups=None, name=None))]
    #[allow(clippy::too_many_arguments)]
    fn from_arrays(
        train: &Bound<'_, PyAny>,
        val: &Bound<'_, PyAny>,
        test: &Bound<'_, PyAny>,
        group: Option<String>,
        dt: f64,
        generators: Option<&Bound<'_, PyAny>>,
        elements: Option<&Bound<'_, PyAny>>,
        observables: Option<&Bound<'_, PyAny>>,
        standardize: bool,
        val_test_orbit: &str,
        subgroups: Option<&Bound<'_, PyDict>>,
        name: Option<String>,
    ) -> PyResult<Dataset> {
        let representation = match (generators, elements) {
            (Some(g), None) => RepMatrices::Generators(matrices(g, "generators")?),
            (None, Some(e)) => RepMatrices::Elements(matrices(e, "elements")?),
            (Some(_), Some(_)) => {
                return Err(Error::arg("generators", "give generators or elements, not both").into());
            }
            (None, None) => {
                return Err(Error::arg(
                    "generators",
                    "give the group's action on the state: generators=[k, |X|, |X|] (the images of the group's generators) or elements=[|G|, |X|, |X|]",
                )
                .into());
            }
        };
        let layout = match val_test_orbit {
            "absent" => OrbitLayout::Absent,
            "element_major" => OrbitLayout::ElementMajor,
            "trajectory_major" => OrbitLayout::TrajectoryMajor,
            other => {
                return Err(Error::arg(
                    "val_test_orbit",
                    format!("`{other}`: expected \"absent\", \"element_major\" or \"trajectory_major\""),
                )
                .into());
            }
        };
        let mut subs = BTreeMap::new();
        if let Some(d) = subgroups {
            for (k, v) in d.iter() {
                let label: String =
                    k.extract().map_err(|_| Error::arg("subgroups", "its keys are group labels (str)"))?;
                subs.insert(label.clone(), matrices(&v, &format!("subgroups[{label:?}]"))?);
            }
        }
        let arrays = Arrays {
            name,
            dt,
            group,
            representation,
            subgroups: subs,
            val_test_orbit: layout,
            standardize,
            observables: observables.map(self::observables).transpose()?.unwrap_or_default(),
            train: split(train, "train")?,
            val: split(val, "val")?,
            test: split(test, "test")?,
        };
        // The arguments are not files: every error here is about the data.
        let recorded = trajectories::from_arrays(arrays).map_err(|e| Error::new(Kind::Data, e.to_string()))?;
        Ok(Dataset { source: Source::Recorded(Arc::new(recorded)) })
    }

    /// A dataset directory (``train.npy``, ``val.npy``, ``test.npy``, ``dataset.json``), read
    /// and checked as a job reads it.
    #[staticmethod]
    fn open(py: Python<'_>, path: PathBuf) -> PyResult<Dataset> {
        let recorded = py.detach(|| trajectories::read(&path)).map_err(Error::from)?;
        Ok(Dataset { source: Source::Recorded(Arc::new(recorded)) })
    }

    /// A built-in system from the fields of a job file's ``system`` (``{"kind": "linear",
    /// "group": "C10", "state_dim": 30, ...}`` or ``{"kind": "mini_cheetah", "terrain":
    /// "flat", "group": "K4xC2", ...}``; anything left out takes a job's default), validated as a
    /// job file's is. ``data_dir`` holds the mini-cheetah recordings (default: ``DHA_DATA_DIR``,
    /// else the repository's ``data/``).
    #[staticmethod]
    #[pyo3(signature = (system, data_dir=None))]
    fn system(system: &Bound<'_, PyAny>, data_dir: Option<PathBuf>) -> PyResult<Dataset> {
        let text = crate::py_to_json(system, "system")?;
        Dataset::from_system_json(&text, data_dir)
    }

    /// A synthetic constrained symmetric linear system (the paper's Sec. 5): the fields of a
    /// ``linear`` system (``group``, ``state_dim``, ``noise_level``, ``n_constraints``,
    /// ``train_ratio``, ``data_seed``), each at a job's default when left out.
    #[staticmethod]
    #[pyo3(signature = (**fields))]
    fn linear(fields: Option<&Bound<'_, PyDict>>) -> PyResult<Dataset> {
        Dataset::builtin_kind(fields, "linear", None)
    }

    /// The mini-cheetah's closed-loop trotting recordings: the fields of a ``mini_cheetah``
    /// system (``terrain``, ``group``, ``train_ratio``) and ``data_dir``.
    #[staticmethod]
    #[pyo3(signature = (data_dir=None, **fields))]
    fn mini_cheetah(data_dir: Option<PathBuf>, fields: Option<&Bound<'_, PyDict>>) -> PyResult<Dataset> {
        Dataset::builtin_kind(fields, "mini_cheetah", data_dir)
    }

    /// Its name.
    #[getter]
    fn name(&self) -> String {
        match &self.source {
            Source::Recorded(r) => r.name().to_owned(),
            Source::Builtin { system, .. } => serde_json::to_string(system).unwrap_or_default(),
        }
    }

    /// ``trajectories`` (recorded), ``linear`` or ``mini_cheetah``.
    #[getter]
    fn kind(&self) -> &'static str {
        match &self.source {
            Source::Recorded(_) => "trajectories",
            Source::Builtin { system: SystemSpec::Linear { .. }, .. } => "linear",
            Source::Builtin { .. } => "mini_cheetah",
        }
    }

    /// The directory it was read from (None for arrays and built-in systems).
    #[getter]
    fn path(&self) -> Option<PathBuf> {
        match &self.source {
            Source::Recorded(r) => r.dir().map(ToOwned::to_owned),
            Source::Builtin { .. } => None,
        }
    }

    /// The ``system`` section of a job on this dataset, as JSON text.
    fn _system_json(&self) -> String {
        self.system_value().to_string()
    }

    /// Seconds between states.
    #[getter]
    fn dt(&self, py: Python<'_>) -> PyResult<f64> {
        match &self.source {
            Source::Recorded(r) => Ok(r.dt()),
            Source::Builtin { .. } => Ok(py.detach(|| self.load())?.dt),
        }
    }

    /// |X|.
    #[getter]
    fn state_dim(&self, py: Python<'_>) -> PyResult<usize> {
        match &self.source {
            Source::Recorded(r) => Ok(r.state_dim()),
            Source::Builtin { .. } => Ok(py.detach(|| self.load())?.state_dim()),
        }
    }

    /// The name of the group acting on the states (a model's group unless its job names a
    /// subgroup).
    #[getter]
    fn group(&self, py: Python<'_>) -> PyResult<String> {
        match &self.source {
            Source::Recorded(r) => {
                Ok(r.group().map_or_else(|| r.representation().group().name().to_owned(), str::to_owned))
            }
            Source::Builtin { .. } => Ok(py.detach(|| self.load())?.symmetry.group().name().to_owned()),
        }
    }

    /// The training trajectories, ``[n, T, |X|]`` in the data's own units (a list of ``[T,
    /// |X|]`` arrays when their lengths differ).
    #[getter]
    fn train(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        match &self.source {
            Source::Recorded(r) => trajectories_to_py(py, r.train()),
            Source::Builtin { .. } => {
                let d = py.detach(|| self.load())?;
                trajectories_to_py(py, &original_units(&d, &d.train))
            }
        }
    }

    /// The validation trajectories as given (recorded data), or with every group-transformed
    /// copy (built-in systems), in the data's own units.
    #[getter]
    fn val(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        match &self.source {
            Source::Recorded(r) => trajectories_to_py(py, &r.originals(Split::Val)),
            Source::Builtin { .. } => {
                let d = py.detach(|| self.load())?;
                trajectories_to_py(py, &original_units(&d, &d.val))
            }
        }
    }

    /// The test trajectories, as ``val``.
    #[getter]
    fn test(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        match &self.source {
            Source::Recorded(r) => trajectories_to_py(py, &r.originals(Split::Test)),
            Source::Builtin { .. } => {
                let d = py.detach(|| self.load())?;
                trajectories_to_py(py, &original_units(&d, &d.test))
            }
        }
    }

    /// What ``dha data check`` reports (for recorded trajectories: the same lines): loads the
    /// dataset as a job with model group ``group`` would and checks that every split fits
    /// windows of the horizons (a job's defaults unless given). Returns a ``DataCheck`` whose
    /// ``str()`` is the report and whose ``as_dict()`` its fields; raises when the dataset does
    /// not fit.
    #[pyo3(signature = (group=None, horizon=None, eval_horizon=None, test_horizon=None))]
    fn check(
        &self,
        py: Python<'_>,
        group: Option<String>,
        horizon: Option<usize>,
        eval_horizon: Option<usize>,
        test_horizon: Option<usize>,
    ) -> PyResult<DataCheck> {
        for (h, name) in [(horizon, "horizon"), (eval_horizon, "eval_horizon"), (test_horizon, "test_horizon")] {
            if h == Some(0) {
                return Err(Error::arg(name, "a horizon is a whole number of steps, at least 1").into());
            }
        }
        let horizons = [horizon, eval_horizon, test_horizon];
        match &self.source {
            Source::Recorded(r) => {
                let r = r.clone();
                let report = py
                    .detach(move || dha_exec::data_check::check(&r, group.as_deref(), horizons))
                    .map_err(Error::from)?;
                Ok(DataCheck { text: report.to_string(), json: serde_json::to_string(&report).unwrap_or_default() })
            }
            Source::Builtin { system, .. } => {
                let spec = spec_of(system)?;
                let t = &spec.training;
                let h = dha_koopman::data::Horizons {
                    train: horizon.unwrap_or(t.horizon),
                    eval: eval_horizon.unwrap_or(t.eval_horizon),
                    test: test_horizon.unwrap_or(t.test_horizon),
                };
                let d = py.detach(|| self.load())?;
                d.check_horizons(h).map_err(Error::from)?;
                let sym = &d.symmetry;
                let isotypic: Vec<(String, usize)> = sym
                    .decomposition()
                    .subspaces()
                    .iter()
                    .map(|s| (sym.irrep_id(s.irrep()).to_owned(), s.multiplicity()))
                    .collect();
                let fields = serde_json::json!({
                    "name": d.name, "dt": d.dt, "state_dim": d.state_dim(),
                    "train": [d.train.len(), d.train.first().map_or(0, Trajectory::len)],
                    "val_with_orbit": d.val.len(), "test_with_orbit": d.test.len(),
                    "group": sym.group().name(), "order": sym.order(), "isotypic": isotypic,
                    "horizon": h.train, "eval_horizon": h.eval, "test_horizon": h.test,
                    "standardized": d.standardization.is_some(),
                });
                let mults: Vec<String> = isotypic.iter().map(|(k, m)| format!("{k} x{m}")).collect();
                let text = format!(
                    "dataset       {}\ndt            {} s\nstate         {} dims\ntrain         {} trajectories\nval / test    {} / {} with the orbit\ngroup         {} (order {})\nisotypic      {}\nhorizons      training {}, validation {}, test {}\nstandardised  {}\n",
                    d.name,
                    d.dt,
                    d.state_dim(),
                    d.train.len(),
                    d.val.len(),
                    d.test.len(),
                    sym.group().name(),
                    sym.order(),
                    mults.join(", "),
                    h.train,
                    h.eval,
                    h.test,
                    if d.standardization.is_some() { "yes" } else { "no" }
                );
                Ok(DataCheck { text, json: fields.to_string() })
            }
        }
    }

    /// Writes recorded trajectories as a dataset directory (created) that ``Dataset.open`` and
    /// ``dha train`` read back to the same numbers, bit for bit: every array as float64, the
    /// representation as given. A linear system is written as ``dha data export-linear``
    /// writes it.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        match &self.source {
            Source::Recorded(r) => Ok(py.detach(|| r.write(&path)).map_err(Error::from)?),
            Source::Builtin { system: system @ SystemSpec::Linear { .. }, data_dir } => {
                let config = run_config(&spec_of(system)?, &ExecContext::new(data_dir.clone(), 1)).map_err(Error::from)?;
                let dha_koopman::SystemConfig::Linear(linear) = config.system else {
                    return Err(Error::new(Kind::Internal, "a linear system maps onto a linear dataset").into());
                };
                let all = dha_koopman::data::linear::LinearConfig { train_ratio: 1.0, ..linear };
                Ok(py.detach(|| dha_koopman::data::linear::export(&all, &path)).map_err(Error::from)?)
            }
            Source::Builtin { .. } => Err(Error::config(
                "the mini-cheetah recordings are files already: they are in the data directory (mini_cheetah/<terrain>/)",
            )
            .into()),
        }
    }

    fn __repr__(&self) -> String {
        match &self.source {
            Source::Recorded(r) => {
                let s = r.summary();
                format!(
                    "Dataset({:?}: {} train / {} val / {} test trajectories, |X| = {}, group {}, dt {} s{})",
                    s.name,
                    s.train.0,
                    s.val.0,
                    s.test.0,
                    s.state_dim,
                    s.group.as_deref().unwrap_or(r.representation().group().name()),
                    s.dt,
                    r.dir().map_or(String::new(), |d| format!(", from {}", d.display()))
                )
            }
            Source::Builtin { system, .. } => format!("Dataset({})", serde_json::to_string(system).unwrap_or_default()),
        }
    }
}

/// Trajectories of a loaded dataset back in the data's own units.
fn original_units(d: &Loaded, ts: &[Trajectory]) -> Vec<Trajectory> {
    match &d.standardization {
        None => ts.to_vec(),
        Some(s) => ts
            .iter()
            .map(|t| {
                let mut data = t.as_slice().to_vec();
                for x in data.chunks_exact_mut(t.dim()) {
                    s.undo(x);
                }
                Trajectory::new(t.dim(), data)
            })
            .collect(),
    }
}

/// What ``Dataset.check`` reports: ``str()`` gives the report's lines (those of ``dha data
/// check`` for recorded trajectories), ``as_dict()`` its fields.
#[pyclass(module = "dha", name = "DataCheck", frozen)]
pub struct DataCheck {
    text: String,
    json: String,
}

#[pymethods]
impl DataCheck {
    /// The report's fields as a dictionary (sizes, group, isotypic multiplicities, horizons).
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        crate::json_to_py(py, &self.json)
    }

    fn __str__(&self) -> String {
        self.text.clone()
    }

    fn __repr__(&self) -> String {
        self.text.clone()
    }
}

impl Dataset {
    /// A built-in system of `kind` with the fields of a keyword call.
    fn builtin_kind(fields: Option<&Bound<'_, PyDict>>, kind: &str, data_dir: Option<PathBuf>) -> PyResult<Dataset> {
        let text = match fields {
            Some(f) => {
                let d = f.copy()?;
                d.set_item("kind", kind)?;
                crate::py_to_json(d.as_any(), "system")?
            }
            None => format!(r#"{{"kind": "{kind}"}}"#),
        };
        Dataset::from_system_json(&text, data_dir)
    }

    /// A built-in system from a job file's `system` section as JSON text.
    fn from_system_json(system_json: &str, data_dir: Option<PathBuf>) -> PyResult<Dataset> {
        // Parsed and resolved as a job file's `system` is, its errors naming the field.
        let spec = JobDraft::from_json(&format!(r#"{{"system": {system_json}}}"#))
            .and_then(|d| d.resolve())
            .map_err(system_error)?;
        match spec.system {
            SystemSpec::Trajectories { path, .. } => Err(Error::arg(
                "system",
                format!("a trajectories system is a dataset directory: use dha.Dataset.open({path:?})"),
            )
            .into()),
            SystemSpec::Noop { .. } => Err(Error::arg("system", "a no-op system has no data").into()),
            system => Ok(Dataset { source: Source::Builtin { system, data_dir: resolve_data_dir(data_dir) } }),
        }
    }
}
