//! Column-wise Euclidean error norms and their gradients: the building blocks of the loss.
//!
//! The loss uses norms, not squared norms (SPEC 2): `d ||a - b|| / d b = -(a - b) / ||a - b||`,
//! taken as zero where `a = b` (a subgradient). The matrices are feature-major (`d x n`, one
//! sample per column); the per-column sums of squares accumulate row by row in `acc` (one value
//! per column), in the same order as a per-sample loop.

use faer::reborrow::ReborrowMut;
use faer::{MatMut, MatRef};

use crate::nn::mat::{row_of, row_of_mut};
use crate::real::Real;

/// `acc[j] = ||a_j - b_j||`.
fn column_norms<T: Real>(a: MatRef<'_, T>, b: MatRef<'_, T>, acc: &mut [T]) {
    let n = a.ncols();
    let acc = &mut acc[..n];
    acc.fill(T::ZERO);
    for f in 0..a.nrows() {
        for ((s, &x), &y) in acc.iter_mut().zip(row_of(a, f)).zip(row_of(b, f)) {
            let e = x - y;
            *s += e * e;
        }
    }
    for s in acc {
        *s = s.root();
    }
}

/// `sum_j ||a_j - b_j||` over the columns of two `d x n` matrices, in f64; `acc` holds `n`.
pub(crate) fn norm_sum<T: Real>(a: MatRef<'_, T>, b: MatRef<'_, T>, acc: &mut [T]) -> f64 {
    column_norms(a, b, acc);
    acc[..a.ncols()].iter().map(|v| v.f64()).sum()
}

/// Turns the norms in `acc` into the factors `scale / ||a_j - b_j||` (zero where the norm is),
/// returning the sum of the norms.
fn factors<T: Real>(acc: &mut [T], scale: f64) -> f64 {
    let s = T::of(scale);
    let mut total = 0.0;
    for v in acc {
        total += v.f64();
        *v = if *v > T::ZERO { s / *v } else { T::ZERO };
    }
    total
}

/// As [`norm_sum`], and writes `grad_b = scale * d/db sum_j ||a_j - b_j||` (replacing).
pub(crate) fn norm_sum_grad<T: Real>(
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    scale: f64,
    mut grad_b: MatMut<'_, T>,
    acc: &mut [T],
) -> f64 {
    let n = a.ncols();
    column_norms(a, b, acc);
    let total = factors(&mut acc[..n], scale);
    for f in 0..a.nrows() {
        for (((g, &x), &y), &k) in
            row_of_mut(grad_b.rb_mut(), f).iter_mut().zip(row_of(a, f)).zip(row_of(b, f)).zip(&acc[..n])
        {
            *g = k * (y - x);
        }
    }
    total
}

/// As [`norm_sum`], and adds `scale * d/da` into `grad_a` and `scale * d/db` into `grad_b`.
pub(crate) fn norm_sum_grad_both<T: Real>(
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    scale: f64,
    mut grad_a: MatMut<'_, T>,
    mut grad_b: MatMut<'_, T>,
    acc: &mut [T],
) -> f64 {
    let n = a.ncols();
    column_norms(a, b, acc);
    let total = factors(&mut acc[..n], scale);
    for f in 0..a.nrows() {
        let (ga, gb) = (row_of_mut(grad_a.rb_mut(), f), row_of_mut(grad_b.rb_mut(), f));
        for ((((ga, gb), &x), &y), &k) in
            ga.iter_mut().zip(gb.iter_mut()).zip(row_of(a, f)).zip(row_of(b, f)).zip(&acc[..n])
        {
            let u = k * (x - y);
            *ga += u;
            *gb -= u;
        }
    }
    total
}

/// The reconstruction of distinct states: `norms[j] = ||a_j - b_j||` (kept for
/// [`counted_grad`]); returns `sum_j uses_j norms[j]` and the sum of the norms of the columns
/// `first(i)`, `i < windows`, in f64.
pub(crate) fn counted_norms<T: Real>(
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    uses: &[u32],
    first: impl Fn(usize) -> usize,
    windows: usize,
    norms: &mut [T],
) -> (f64, f64) {
    let n = a.ncols();
    column_norms(a, b, norms);
    let total = norms[..n].iter().zip(&uses[..n]).map(|(v, &u)| f64::from(u) * v.f64()).sum();
    let firsts = (0..windows).map(|i| norms[first(i)].f64()).sum();
    (total, firsts)
}

/// `grad_b = scale * d/db sum_j uses_j ||a_j - b_j||` (replacing), from the norms
/// [`counted_norms`] left in `norms`.
pub(crate) fn counted_grad<T: Real>(
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    uses: &[u32],
    scale: f64,
    mut grad_b: MatMut<'_, T>,
    norms: &mut [T],
) {
    let n = a.ncols();
    for (v, &u) in norms[..n].iter_mut().zip(&uses[..n]) {
        *v = if *v > T::ZERO { T::of(scale * f64::from(u)) / *v } else { T::ZERO };
    }
    for f in 0..a.nrows() {
        for (((g, &x), &y), &k) in
            row_of_mut(grad_b.rb_mut(), f).iter_mut().zip(row_of(a, f)).zip(row_of(b, f)).zip(&norms[..n])
        {
            *g = k * (y - x);
        }
    }
}
