//! The extension module `dha._dha`: the Rust side of the `dha` Python package (`python/dha/`
//! holds the Python side: the exception classes, `train`'s progress bar and DataFrames, the
//! type stubs). Every call that computes releases the interpreter while Rust works; every Rust
//! error reaches Python as an exception of `dha._errors` with the CLI's message; no input from
//! Python panics across the boundary.

mod arrays;
mod cluster;
mod data;
mod errors;
mod harmonics;
mod model;
mod results;
mod train;

use pyo3::prelude::*;

/// A small runtime for the database and cluster calls (the training needs none).
pub(crate) fn runtime() -> Result<tokio::runtime::Runtime, errors::Error> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| errors::Error::new(errors::Kind::Internal, format!("cannot start a runtime: {e}")))
}

/// JSON text as Python objects (through the `json` module).
pub(crate) fn json_to_py<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// A Python value as JSON text, through `dha._json` (numpy scalars and arrays become numbers
/// and lists); `what` names it in errors.
pub(crate) fn py_to_json(value: &Bound<'_, PyAny>, what: &str) -> PyResult<String> {
    value.py().import("dha._json")?.call_method1("dumps", (value, what))?.extract()
}

/// The release this module was built from: checked against the Python side's on import.
#[pyfunction]
fn release() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

/// Does the CPU have bf16 products (AMX or AVX-512 BF16)? The instruction set, or None.
#[pyfunction]
fn bf16_isa() -> Option<String> {
    dha_koopman::bf16::isa().ok().map(|i| i.name().to_owned())
}

#[pymodule]
fn _dha(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<harmonics::Group>()?;
    m.add_class::<harmonics::Irrep>()?;
    m.add_class::<harmonics::Representation>()?;
    m.add_class::<harmonics::Decomposition>()?;
    m.add_class::<harmonics::EquivariantMaps>()?;
    m.add_class::<data::Dataset>()?;
    m.add_class::<data::DataCheck>()?;
    m.add_class::<model::Model>()?;
    m.add_class::<train::Outcome>()?;
    m.add_function(wrap_pyfunction!(harmonics::equivariant_basis, m)?)?;
    m.add_function(wrap_pyfunction!(harmonics::project_equivariant, m)?)?;
    m.add_function(wrap_pyfunction!(train::train_job, m)?)?;
    m.add_function(wrap_pyfunction!(train::resolve_job, m)?)?;
    m.add_function(wrap_pyfunction!(results::results_table, m)?)?;
    m.add_function(wrap_pyfunction!(results::metric_points, m)?)?;
    m.add_function(wrap_pyfunction!(cluster::submit, m)?)?;
    m.add_function(wrap_pyfunction!(cluster::status, m)?)?;
    m.add_function(wrap_pyfunction!(cluster::cancel, m)?)?;
    m.add_function(wrap_pyfunction!(cluster::retry, m)?)?;
    m.add_function(wrap_pyfunction!(cluster::estimate, m)?)?;
    m.add_function(wrap_pyfunction!(release, m)?)?;
    m.add_function(wrap_pyfunction!(bf16_isa, m)?)?;
    Ok(())
}
