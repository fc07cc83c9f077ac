//! numpy arrays in and out: float32 or float64 of the expected rank, finite, read without a
//! copy where the layout allows (a C-contiguous float64 array); results handed over without a
//! copy (a Rust vector becomes the array's buffer).

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{
    IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::errors::{Error, Kind};

/// A float array borrowed from Python.
pub(crate) enum Floats<'py> {
    F64(PyReadonlyArrayDyn<'py, f64>),
    F32(PyReadonlyArrayDyn<'py, f32>),
}

impl Floats<'_> {
    /// `f(values)` in C order, without a copy for a C-contiguous float64 array.
    pub fn with_slice<R>(&self, f: impl FnOnce(&[f64]) -> R) -> R {
        match self {
            Floats::F64(a) => match a.as_slice() {
                Ok(s) => f(s),
                Err(_) => f(&a.as_array().iter().copied().collect::<Vec<f64>>()),
            },
            Floats::F32(a) => f(&a.as_array().iter().map(|&v| f64::from(v)).collect::<Vec<f64>>()),
        }
    }

    /// The values in C order as float64 (exact for float32).
    pub fn to_vec(&self) -> Vec<f64> {
        self.with_slice(<[f64]>::to_vec)
    }
}

/// The argument `name` as a float array of one of the ranks `ranks`, every value finite. `what`
/// says what the array holds (`[n, |X|]`). Lists and other array-likes go through
/// `numpy.asarray` first.
pub(crate) fn floats<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    ranks: &[usize],
    what: &str,
) -> Result<(Vec<usize>, Floats<'py>), Error> {
    let py = obj.py();
    let array = match obj.cast::<PyUntypedArray>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let converted = py
                .import("numpy")
                .and_then(|np| np.call_method1("asarray", (obj,)))
                .map_err(|e| Error::arg(name, format!("expected {what} as a numpy array: {e}")))?;
            converted
                .cast_into::<PyUntypedArray>()
                .map_err(|_| Error::arg(name, format!("expected {what} as a numpy array")))?
        }
    };
    let shape = array.shape().to_vec();
    let dtype = array.dtype();
    let described = || format!("an array of dtype {} and shape {}", dtype_name(&array), shape_text(&shape));
    if !ranks.contains(&shape.len()) {
        return Err(Error::new(Kind::Config, format!("{name}: expected {what}, got {}", described())));
    }
    let values = if dtype.is_equiv_to(&numpy::dtype::<f64>(py)) {
        Floats::F64(array.cast::<PyArrayDyn<f64>>().map_err(|_| Error::arg(name, described()))?.readonly())
    } else if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        Floats::F32(array.cast::<PyArrayDyn<f32>>().map_err(|_| Error::arg(name, described()))?.readonly())
    } else {
        return Err(Error::new(
            Kind::Config,
            format!("{name}: expected {what} of float32 or float64, got {}", described()),
        ));
    };
    let bad = values.with_slice(|v| v.iter().position(|x| !x.is_finite()).map(|i| (i, v[i])));
    if let Some((i, v)) = bad {
        return Err(Error::new(
            Kind::Data,
            format!("{name}: the value at index {} is {v}: give finite values", index_text(i, &shape)),
        ));
    }
    Ok((shape, values))
}

fn dtype_name(array: &Bound<'_, PyUntypedArray>) -> String {
    array.dtype().str().map(|s| s.to_string()).unwrap_or_else(|_| "?".to_owned())
}

/// `(2, 3)`, as numpy writes a shape.
pub(crate) fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
    }
}

/// The multi-index of flat C-order position `i`.
fn index_text(mut i: usize, shape: &[usize]) -> String {
    let mut idx = vec![0; shape.len()];
    for (k, &n) in shape.iter().enumerate().rev() {
        if n > 0 {
            idx[k] = i % n;
            i /= n;
        }
    }
    shape_text(&idx)
}

/// `values` (C order) as a float64 array of `shape`, without a copy.
pub(crate) fn to_numpy<'py>(
    py: Python<'py>,
    shape: &[usize],
    values: Vec<f64>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let array = ArrayD::from_shape_vec(IxDyn(shape), values)
        .map_err(|e| PyErr::from(Error::new(Kind::Internal, format!("an array of shape {shape:?}: {e}"))))?;
    Ok(array.into_pyarray(py))
}

/// Square matrices `[k, d, d]` of a float array.
pub(crate) fn matrices(obj: &Bound<'_, PyAny>, name: &str) -> Result<Vec<nalgebra::DMatrix<f64>>, Error> {
    let (shape, values) = floats(obj, name, &[3], "matrices of shape [k, |X|, |X|]")?;
    let (k, r, c) = (shape[0], shape[1], shape[2]);
    if r != c {
        return Err(Error::arg(
            name,
            format!("matrices of shape [k, |X|, |X|] are square, got {}", shape_text(&shape)),
        ));
    }
    if k == 0 {
        return Err(Error::arg(name, "give at least one matrix"));
    }
    Ok(values.with_slice(|v| v.chunks_exact(r * c).map(|m| nalgebra::DMatrix::from_row_slice(r, c, m)).collect()))
}

/// Matrices as a float64 array `[k, d, d]`.
pub(crate) fn matrices_to_numpy<'py>(
    py: Python<'py>,
    mats: &[nalgebra::DMatrix<f64>],
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let (r, c) = mats.first().map_or((0, 0), |m| (m.nrows(), m.ncols()));
    let values = mats.iter().flat_map(|m| (0..r).flat_map(move |i| (0..c).map(move |j| m[(i, j)]))).collect();
    to_numpy(py, &[mats.len(), r, c], values)
}

/// One matrix as a float64 array `[r, c]`.
pub(crate) fn matrix_to_numpy<'py>(
    py: Python<'py>,
    m: &nalgebra::DMatrix<f64>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let values = (0..m.nrows()).flat_map(|i| (0..m.ncols()).map(move |j| m[(i, j)])).collect();
    to_numpy(py, &[m.nrows(), m.ncols()], values)
}
