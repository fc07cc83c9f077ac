//! The extension module `dha._dha`: the Rust side of the `dha` Python package.

use pyo3::prelude::*;

#[pymodule]
fn _dha(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
