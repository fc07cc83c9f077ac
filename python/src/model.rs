//! `dha.Model`: a trained model file, checked on load, run with the evaluation's products.

use std::path::PathBuf;
use std::sync::Arc;

use dha_exec::model_file;
use dha_koopman::artifact::{self, ModelFile, SavedModel};
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::arrays::{floats, to_numpy};
use crate::errors::{Error, Kind};

/// A trained Koopman model: ``Model.load(path)``, ``Model.from_db(db, job_id)``, or a
/// training result's ``.model``. Every file is checked on load (its checksums, the tensors its
/// header declares, the dense form against the structured one), so a damaged copy raises,
/// never runs.
#[pyclass(module = "dha", name = "Model", frozen)]
pub struct Model {
    saved: Arc<SavedModel>,
    bytes: Arc<Vec<u8>>,
}

impl Model {
    pub(crate) fn from_file_bytes(bytes: Vec<u8>, what: &str) -> Result<Model, Error> {
        match artifact::load(&bytes, model_file::READ_LIMIT) {
            Ok(ModelFile::Koopman(m)) => Ok(Model { saved: Arc::new(*m), bytes: Arc::new(bytes) }),
            Ok(ModelFile::Noop { .. }) => Err(Error::new(
                Kind::ModelFile,
                format!("{what}: the stand-in model of a no-op job: it has no dynamics to run or analyse"),
            )),
            Err(e) => Err(Error::new(Kind::ModelFile, format!("{what}: {e}"))),
        }
    }

    /// States `x` (`[n, |X|]` or `[|X|]`): the values in C order and `n`.
    fn states<'py>(
        &self,
        x: &Bound<'py, PyAny>,
        name: &str,
        dim: usize,
        what: &str,
    ) -> Result<(usize, crate::arrays::Floats<'py>), Error> {
        let (shape, values) = floats(x, name, &[1, 2], what)?;
        let n = match shape[..] {
            [d] if d == dim => 1,
            [n, d] if d == dim => n,
            _ => {
                return Err(Error::new(
                    Kind::Config,
                    format!(
                        "{name}: expected {what} ({dim} per state), got shape {}",
                        crate::arrays::shape_text(&shape)
                    ),
                ));
            }
        };
        Ok((n, values))
    }
}

#[pymethods]
impl Model {
    /// Reads and checks a model file (``dha train --save-model``, ``dha model export``).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Model> {
        let (bytes, what) = py.detach(|| -> Result<(Vec<u8>, String), Error> {
            let meta = std::fs::metadata(&path).map_err(|e| {
                let kind = if e.kind() == std::io::ErrorKind::NotFound { Kind::NotFound } else { Kind::Internal };
                Error::new(kind, format!("cannot read {}: {e}", path.display()))
            })?;
            if meta.len() > model_file::READ_LIMIT {
                return Err(Error::new(
                    Kind::ModelFile,
                    format!(
                        "{}: {} bytes, larger than any dha model ({} bytes at most)",
                        path.display(),
                        meta.len(),
                        model_file::READ_LIMIT
                    ),
                ));
            }
            let bytes = std::fs::read(&path)
                .map_err(|e| Error::new(Kind::Internal, format!("cannot read {}: {e}", path.display())))?;
            Ok((bytes, path.display().to_string()))
        })?;
        Ok(py.detach(|| Model::from_file_bytes(bytes, &what))?)
    }

    /// A model from the bytes of a model file.
    #[staticmethod]
    fn from_bytes(py: Python<'_>, data: &[u8]) -> PyResult<Model> {
        let bytes = data.to_vec();
        Ok(py.detach(|| Model::from_file_bytes(bytes, "the model bytes"))?)
    }

    /// The model a results database keeps for job ``job_id`` (read-only, through the read
    /// layer; safe while a coordinator writes the database).
    #[staticmethod]
    fn from_db(py: Python<'_>, db: PathBuf, job_id: i64) -> PyResult<Model> {
        let bytes = py.detach(|| {
            crate::runtime()?.block_on(async {
                let reader = dha_db::Db::open(&db).await?;
                let found = reader.job_model(job_id).await;
                reader.close().await;
                match found? {
                    Ok((_, bytes)) => Ok(bytes),
                    Err(why) => Err(Error::new(Kind::NotFound, format!("job {job_id} of {}: {why}", db.display()))),
                }
            })
        })?;
        Ok(py.detach(|| Model::from_file_bytes(bytes, &format!("the model of job {job_id}")))?)
    }

    /// Forecasts ``steps`` steps from each initial state of ``x0`` (``[n, |X|]``, or ``[|X|]``
    /// for one, float32 or float64, in the data's own units): ``[n, steps + 1, |X|]`` float64,
    /// the initial states first, as ``dha predict`` writes them (the same numbers, bit for
    /// bit). ``threads`` splits the states in chunks of 256 over that many threads, by default
    /// one per core this process may use (as numpy's BLAS does); the numbers do not depend on it.
    #[pyo3(signature = (x0, steps, threads=None))]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        x0: &Bound<'py, PyAny>,
        steps: usize,
        threads: Option<usize>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let threads = threads.unwrap_or_else(dha_exec::policy::available_cores);
        let d = self.saved.state_dim();
        let (n, values) = self.states(x0, "x0", d, "initial states of shape [n, |X|]")?;
        let total = n.checked_mul(steps + 1).and_then(|v| v.checked_mul(d)).filter(|&v| v <= 1 << 31);
        if total.is_none() {
            return Err(Error::new(
                Kind::Config,
                format!(
                    "{n} states x {} steps x {d} dimensions is too large a forecast (at most 2^31 values)",
                    steps + 1
                ),
            )
            .into());
        }
        if threads == 0 {
            return Err(Error::arg("threads", "at least 1").into());
        }
        let saved = self.saved.clone();
        let traj = values.with_slice(|v| py.detach(|| saved.forecast_on(v, steps, threads))).map_err(Error::from)?;
        to_numpy(py, &[n, steps + 1, d], traj)
    }

    /// The latent states ``enc(x)`` of states ``x`` (``[n, |X|]``): ``[n, |Z|]``, in the
    /// coordinates of ``koopman`` (the isotypic basis for the eDAE).
    fn encode<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let d = self.saved.state_dim();
        let (n, values) = self.states(x, "x", d, "states of shape [n, |X|]")?;
        let saved = self.saved.clone();
        let z = values.with_slice(|v| py.detach(|| saved.encode(v)));
        to_numpy(py, &[n, self.saved.model.latent_dim()], z)
    }

    /// The states ``dec(z)`` of latent states ``z`` (``[n, |Z|]``): ``[n, |X|]`` in the data's
    /// own units.
    fn decode<'py>(&self, py: Python<'py>, z: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let dz = self.saved.model.latent_dim();
        let (n, values) = self.states(z, "z", dz, "latent states of shape [n, |Z|]")?;
        let saved = self.saved.clone();
        let x = values.with_slice(|v| py.detach(|| saved.decode(v)));
        to_numpy(py, &[n, self.saved.state_dim()], x)
    }

    /// The Koopman operator ``K`` (``[|Z|, |Z|]``): ``z_{t+1} = K z_t + koopman_bias``.
    #[getter]
    fn koopman<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let dz = self.saved.model.latent_dim();
        to_numpy(py, &[dz, dz], self.saved.koopman_matrix().0)
    }

    /// The Koopman operator's bias ``b`` (``[|Z|]``; nonzero only on the invariant subspace of
    /// the eDAE).
    #[getter]
    fn koopman_bias<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let dz = self.saved.model.latent_dim();
        to_numpy(py, &[dz], self.saved.koopman_matrix().1)
    }

    /// ``K`` as its isotypic blocks: a list of ``{"isotypic", "start", "end", "matrix"}``, the
    /// latent rows ``start:end`` of each subspace and ``K[start:end, start:end]`` (for the eDAE
    /// every other entry of ``K`` is zero; a DAE has one block, the whole of ``K``).
    fn koopman_blocks<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let dz = self.saved.model.latent_dim();
        let (k, _) = self.saved.koopman_matrix();
        self.saved
            .koopman_blocks()
            .into_iter()
            .map(|(id, start, n)| {
                let block: Vec<f64> =
                    (start..start + n).flat_map(|i| k[i * dz + start..i * dz + start + n].to_vec()).collect();
                let d = PyDict::new(py);
                d.set_item("isotypic", id)?;
                d.set_item("start", start)?;
                d.set_item("end", start + n)?;
                d.set_item("matrix", to_numpy(py, &[n, n], block)?)?;
                Ok(d)
            })
            .collect()
    }

    /// What ``dha model analyze`` reports, as a dict: the eigenvalues of ``K`` per isotypic
    /// subspace (with continuous-time growth rates and frequencies), the modes, the spectral
    /// radius and whether it exceeds 1.
    fn spectrum<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let saved = self.saved.clone();
        let report = py.detach(move || saved.spectrum_report()).map_err(Error::from)?;
        crate::json_to_py(py, &report.to_string())
    }

    /// The file's header (what ``dha model info --json`` prints): the job it came from, sizes,
    /// group and isotypic layout, training and test record, and the tensors.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let h = &self.saved.header;
        let v = serde_json::json!({
            "file_bytes": self.bytes.len(),
            "tensors_sha256": self.saved.tensors_sha256,
            "unstable": h.record.unstable(),
            "header": h,
        });
        crate::json_to_py(py, &v.to_string())
    }

    /// ``dae``, ``dae_aug`` or ``edae``.
    #[getter]
    fn kind(&self) -> &'static str {
        self.saved.kind_name()
    }

    /// |X|.
    #[getter]
    fn state_dim(&self) -> usize {
        self.saved.state_dim()
    }

    /// |Z|.
    #[getter]
    fn latent_dim(&self) -> usize {
        self.saved.model.latent_dim()
    }

    /// Seconds between states.
    #[getter]
    fn dt(&self) -> f64 {
        self.saved.header.dt
    }

    /// The name of the model's group.
    #[getter]
    fn group(&self) -> String {
        self.saved.header.group.name.clone()
    }

    /// The group's action on the states, ``[order, |X|, |X|]`` (in the data's coordinates).
    #[getter]
    fn group_matrices<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        crate::arrays::matrices_to_numpy(py, self.saved.symmetry.representation().matrices())
    }

    /// The model file's bytes.
    fn to_bytes<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.bytes)
    }

    /// Writes the model file to ``path`` (whole: through a temporary file renamed into place).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let bytes = self.bytes.clone();
        py.detach(|| model_file::write_atomically(&path, &bytes))
            .map_err(|e| Error::new(Kind::Internal, e.to_string()))?;
        Ok(())
    }

    fn __repr__(&self) -> String {
        let r = &self.saved.header.record;
        format!(
            "Model({} on {}, |X| = {}, |Z| = {}, test state_pred_loss {})",
            self.saved.kind_name(),
            self.saved.header.group.name,
            self.saved.state_dim(),
            self.saved.model.latent_dim(),
            r.state_pred_loss.map_or("-".to_owned(), |v| format!("{v:.6}"))
        )
    }
}
