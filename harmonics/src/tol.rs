//! Tolerances and error measures shared by the modules (crate-private).

use nalgebra::DMatrix;

/// Tolerance for accepting user-supplied matrices as orthogonal or as a homomorphism, and for
/// identifying two group elements given as matrices: `1e-9` per unit of dimension.
pub(crate) fn input(dim: usize) -> f64 {
    1e-9 * dim.max(1) as f64
}

/// Largest entry of |a - b|; infinite if the shapes differ or an entry is not a number, so
/// that every `error <= tol` check rejects NaN.
pub(crate) fn max_abs_diff(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    if a.shape() != b.shape() {
        return f64::INFINITY;
    }
    a.iter().zip(b.iter()).fold(0.0, |m, (x, y)| {
        let d = (x - y).abs();
        if d.is_nan() { f64::INFINITY } else { m.max(d) }
    })
}

/// Largest entry of |M^T M - I|; infinite for a non-square matrix.
pub(crate) fn orthogonality_error(m: &DMatrix<f64>) -> f64 {
    if !m.is_square() {
        return f64::INFINITY;
    }
    max_abs_diff(&(m.transpose() * m), &DMatrix::identity(m.nrows(), m.ncols()))
}
