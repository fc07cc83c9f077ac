//! `dha.train`: one job in this process, through the worker's own execution
//! (`dha_exec::execute`), as `dha train` runs it: the same spec and seed give the CLI's numbers
//! bit for bit. The interpreter is released while Rust trains; Ctrl-C stops the run at the next
//! batch and raises KeyboardInterrupt; an `on_epoch` callback is told of every epoch and may
//! stop training.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use dha_exec::execute::{EpochObserver, ExecContext, Poll, execute, memory_estimate};
use dha_koopman::{EpochReport, Flow};
use dha_proto::job::JobDraft;
use dha_proto::{JobSpec, MetricPoint, SystemSpec};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes};

use crate::data::{Dataset, Source, resolve_data_dir};
use crate::errors::{Error, Kind};
use crate::model::Model;

/// What a run hands back: the result (as `dha train` prints it), every metric point, the
/// model and the resolved job.
#[pyclass(module = "dha._dha", name = "Outcome", frozen)]
pub struct Outcome {
    result: String,
    spec: String,
    points: Vec<(u64, String, f64)>,
    model: Option<Vec<u8>>,
}

#[pymethods]
impl Outcome {
    /// The result as JSON text (what ``dha train`` prints).
    #[getter]
    fn result(&self) -> &str {
        &self.result
    }

    /// The resolved job (every default filled) as JSON text.
    #[getter]
    fn spec(&self) -> &str {
        &self.spec
    }

    /// ``(step, name, value)`` of every metric point, in order.
    #[getter]
    fn points(&self) -> Vec<(u64, String, f64)> {
        self.points.clone()
    }

    /// The trained model.
    #[getter]
    fn model(&self, py: Python<'_>) -> PyResult<Option<Model>> {
        match &self.model {
            Some(bytes) => Ok(Some(py.detach(|| Model::from_file_bytes(bytes.clone(), "the trained model"))?)),
            None => Ok(None),
        }
    }

    /// The model file's bytes.
    fn model_bytes<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyBytes>> {
        self.model.as_ref().map(|b| PyBytes::new(py, b))
    }
}

/// The job of `job_json` on `dataset`: a job without a `system` takes the dataset's; a
/// `trajectories` system without a `path` takes the dataset's recorded data.
fn resolve(job_json: &str, dataset: Option<&Dataset>) -> Result<JobSpec, Error> {
    let draft = JobDraft::from_json(job_json)?;
    let Some(d) = dataset else {
        return Ok(draft.resolve()?);
    };
    let mut value: serde_json::Value = serde_json::from_str(job_json).map_err(|e| Error::arg("job", e))?;
    let system = d.system_value();
    match value.get_mut("system") {
        None | Some(serde_json::Value::Null) => value["system"] = system,
        Some(given) => match (&d.source, given.get("kind").and_then(|k| k.as_str())) {
            (Source::Recorded(_), Some("trajectories")) if given.get("path").is_none() => {
                given["path"] = system["path"].clone();
            }
            _ => {
                return Err(Error::arg(
                    "system",
                    "a dataset was given and the job names a system too: leave the job's system out (it is the dataset's), or give only the fields a trajectories system adds to recorded data ({\"kind\": \"trajectories\", \"group\", \"train_ratio\", \"train_trajectories\"})",
                ));
            }
        },
    }
    Ok(JobDraft::from_json(&value.to_string())?.resolve()?)
}

/// The job of `job_json` on `dataset` with every default filled, as JSON text: what `train`
/// runs (and validates, with a job file's messages).
#[pyfunction]
#[pyo3(signature = (job_json, dataset=None))]
pub fn resolve_job(job_json: &str, dataset: Option<&Dataset>) -> PyResult<String> {
    let spec = resolve(job_json, dataset)?;
    Ok(serde_json::to_string(&spec).map_err(|e| Error::new(Kind::Internal, e.to_string()))?)
}

/// Runs the job `job_json` (JSON text of a job file's fields), optionally on `dataset`, on
/// `threads` threads. `on_epoch(epoch, metrics)` is called after every epoch with that epoch's
/// metric points (a dict); a return value of ``False`` stops training as early stopping does.
#[pyfunction]
#[pyo3(signature = (job_json, dataset=None, threads=1, on_epoch=None, data_dir=None))]
pub fn train_job(
    py: Python<'_>,
    job_json: &str,
    dataset: Option<&Dataset>,
    threads: usize,
    on_epoch: Option<Py<PyAny>>,
    data_dir: Option<PathBuf>,
) -> PyResult<Outcome> {
    if threads == 0 {
        return Err(Error::arg("threads", "at least 1").into());
    }
    let spec = resolve(job_json, dataset)?;
    if matches!(spec.system, SystemSpec::Noop { .. }) {
        return Err(Error::arg("system", "a no-op job trains nothing: it is for the orchestrator's tests").into());
    }
    let data_dir = resolve_data_dir(data_dir.or_else(|| dataset.and_then(Dataset::data_dir)));
    let mut ctx = ExecContext::new(data_dir, threads);
    if let Some(Dataset { source: Source::Recorded(r), .. }) = dataset
        && matches!(spec.system, SystemSpec::Trajectories { .. })
    {
        ctx.dataset = Some(r.clone());
    }
    // A missing dataset directory is a missing file, said before anything runs.
    match &spec.system {
        SystemSpec::Trajectories { path, .. } if ctx.dataset.is_none() => {
            let dir = ctx.dataset_dir(path);
            if !dir.is_dir() {
                return Err(
                    Error::new(Kind::NotFound, format!("system.path: no dataset directory {}", dir.display())).into()
                );
            }
        }
        SystemSpec::MiniCheetah { terrain, .. } => {
            let dir = ctx.data_dir.join("mini_cheetah").join(terrain);
            if !dir.is_dir() {
                return Err(Error::new(
                    Kind::NotFound,
                    format!("{}: dataset directory not found (give data_dir=, or set DHA_DATA_DIR)", dir.display()),
                )
                .into());
            }
        }
        _ => {}
    }
    // Refused before anything is allocated, as `dha train` refuses it.
    if let Some(why) = dha_exec::machine::too_large_here(&spec, &memory_estimate(&spec, &ctx)) {
        return Err(Error::config(why).into());
    }
    // Ctrl-C: polled at every batch (the training thread is the caller's, the main thread).
    let interrupt: Arc<Mutex<Option<PyErr>>> = Arc::new(Mutex::new(None));
    let callback_error: Arc<Mutex<Option<PyErr>>> = Arc::new(Mutex::new(None));
    let cancel = ctx.cancel.clone();
    let observer = {
        let (callback_error, cancel) = (callback_error.clone(), cancel.clone());
        let on_epoch = on_epoch.map(Arc::new);
        EpochObserver(Arc::new(move |r: &EpochReport| -> Flow {
            Python::attach(|py| {
                let Some(f) = &on_epoch else { return Flow::Continue };
                let metrics = epoch_metrics(r);
                match f.call1(py, (r.epoch, metrics)) {
                    Ok(answer)
                        if answer.bind(py).is_instance_of::<PyBool>()
                            && !answer.bind(py).is_truthy().unwrap_or(true) =>
                    {
                        Flow::Stop
                    }
                    Ok(_) => Flow::Continue,
                    Err(e) => {
                        *callback_error.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(e);
                        cancel.store(true, Ordering::Relaxed);
                        Flow::Continue
                    }
                }
            })
        }))
    };
    ctx.observer = Some(observer);
    // Ctrl-C: Python's signal handlers run on the main thread, which trains (the hooks of a run
    // are called on the calling thread), between batches.
    ctx.poll = Some(Poll(Arc::new({
        let interrupt = interrupt.clone();
        move || {
            Python::attach(|py| match py.check_signals() {
                Ok(()) => false,
                Err(e) => {
                    *interrupt.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(e);
                    true
                }
            })
        }
    })));
    let mut points = Vec::new();
    let result = py.detach(|| execute(&spec, &ctx, &mut |p: MetricPoint| points.push((p.step, p.name, p.value))));
    if let Some(e) = interrupt.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take() {
        return Err(e);
    }
    if let Some(e) = callback_error.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take() {
        return Err(e);
    }
    let done = result.map_err(Error::from)?;
    let result = serde_json::to_string(&done.result).map_err(|e| Error::new(Kind::Internal, e.to_string()))?;
    let spec = serde_json::to_string(&spec).map_err(|e| Error::new(Kind::Internal, e.to_string()))?;
    Ok(Outcome { result, spec, points, model: done.model })
}

/// An epoch's metrics as `dha train` streams them: `train_loss` and its terms, and at a
/// validation check `val_loss` and its terms.
fn epoch_metrics(r: &EpochReport) -> Vec<(&'static str, f64)> {
    let mut m = vec![
        ("train_loss", r.train_loss),
        ("train_reconstruction", r.parts.reconstruction),
        ("train_prediction", r.parts.prediction),
        ("train_latent", r.parts.latent),
    ];
    if let Some(v) = r.val_loss {
        m.extend([
            ("val_loss", v.total),
            ("val_reconstruction", v.reconstruction),
            ("val_prediction", v.prediction),
            ("val_latent", v.latent),
        ]);
    }
    m.push(("best_val_loss", r.best_val_loss));
    m.push(("elapsed", r.elapsed));
    m
}
