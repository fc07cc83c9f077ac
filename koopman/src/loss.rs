//! Column-wise Euclidean error norms and their gradients: the building blocks of the loss.
//!
//! The loss uses norms, not squared norms (SPEC 2): `d ||a - b|| / d b = -(a - b) / ||a - b||`,
//! taken as zero where `a = b` (a subgradient).

use crate::real::Real;

/// `sum_j ||a_j - b_j||` over the `n` columns of two `dim x n` buffers, in f64.
pub(crate) fn norm_sum<T: Real>(a: &[T], b: &[T], dim: usize, n: usize) -> f64 {
    let mut total = 0.0;
    for (ca, cb) in a[..dim * n].chunks_exact(dim).zip(b[..dim * n].chunks_exact(dim)) {
        total += sq_dist(ca, cb).root().f64();
    }
    total
}

/// As [`norm_sum`], and writes `grad_b = scale * d/db sum_j ||a_j - b_j||` (replacing).
pub(crate) fn norm_sum_grad<T: Real>(a: &[T], b: &[T], dim: usize, n: usize, scale: f64, grad_b: &mut [T]) -> f64 {
    let mut total = 0.0;
    let s = T::of(scale);
    for ((ca, cb), g) in a[..dim * n]
        .chunks_exact(dim)
        .zip(b[..dim * n].chunks_exact(dim))
        .zip(grad_b[..dim * n].chunks_exact_mut(dim))
    {
        let norm = sq_dist(ca, cb).root();
        total += norm.f64();
        if norm > T::ZERO {
            let f = s / norm;
            for ((g, &x), &y) in g.iter_mut().zip(ca).zip(cb) {
                *g = f * (y - x);
            }
        } else {
            g.fill(T::ZERO);
        }
    }
    total
}

/// As [`norm_sum`], and adds `scale * d/da` into `grad_a` and `scale * d/db` into `grad_b`.
pub(crate) fn norm_sum_grad_both<T: Real>(
    a: &[T],
    b: &[T],
    dim: usize,
    n: usize,
    scale: f64,
    grad_a: &mut [T],
    grad_b: &mut [T],
) -> f64 {
    let mut total = 0.0;
    let s = T::of(scale);
    for (((ca, cb), ga), gb) in a[..dim * n]
        .chunks_exact(dim)
        .zip(b[..dim * n].chunks_exact(dim))
        .zip(grad_a[..dim * n].chunks_exact_mut(dim))
        .zip(grad_b[..dim * n].chunks_exact_mut(dim))
    {
        let norm = sq_dist(ca, cb).root();
        total += norm.f64();
        if norm > T::ZERO {
            let f = s / norm;
            for (((ga, gb), &x), &y) in ga.iter_mut().zip(gb.iter_mut()).zip(ca).zip(cb) {
                let u = f * (x - y);
                *ga += u;
                *gb -= u;
            }
        }
    }
    total
}

#[inline]
fn sq_dist<T: Real>(a: &[T], b: &[T]) -> T {
    let mut s = T::ZERO;
    for (&x, &y) in a.iter().zip(b) {
        let e = x - y;
        s += e * e;
    }
    s
}
