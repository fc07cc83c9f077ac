//! Helpers shared by the integration tests.
#![allow(dead_code)] // each test binary uses a subset

use dha_harmonics::Group;
use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;

/// C1..C12, D1..D8, K4 and products exercising every combination of irrep types (real x real,
/// real x complex, complex x real, complex x complex, and a split piece times complex).
pub fn groups_under_test() -> Vec<Group> {
    let mut names: Vec<String> = (1..=12).map(|n| format!("C{n}")).collect();
    names.extend((1..=8).map(|n| format!("D{n}")));
    names.extend(
        ["K4", "K4xC2", "C2xD3", "C3xC4", "D4xC3", "C5xC5", "C3xC4xC5", "D3xD4", "C4xD5", "C2xC2xC2xC2"]
            .map(String::from),
    );
    names.iter().map(|n| Group::parse(n).unwrap()).collect()
}

/// A Haar-random orthogonal matrix (QR of a Gaussian matrix with the signs of R's diagonal fixed).
pub fn random_orthogonal(dim: usize, rng: &mut impl Rng) -> DMatrix<f64> {
    let a = DMatrix::from_fn(dim, dim, |_, _| rng.sample::<f64, _>(StandardNormal));
    let qr = a.qr();
    let (mut q, r) = (qr.q(), qr.r());
    for j in 0..dim {
        if r[(j, j)] < 0.0 {
            q.column_mut(j).neg_mut();
        }
    }
    q
}

/// A Gaussian `rows x cols` matrix.
pub fn gaussian(rows: usize, cols: usize, rng: &mut impl Rng) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |_, _| rng.sample::<f64, _>(StandardNormal))
}

/// Tolerance for exact-arithmetic identities computed in floating point on dimension `dim`.
pub fn tol(dim: usize) -> f64 {
    1e-14 * (dim.max(4) as f64)
}

pub fn max_abs_diff(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    assert_eq!(a.shape(), b.shape());
    (a - b).amax()
}
