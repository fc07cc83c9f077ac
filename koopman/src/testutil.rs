//! Helpers for the gradient checks: central finite differences in f64.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub(crate) fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub(crate) fn randn(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

/// Checks `analytic` against central differences of `f` at `x` (step `h`); fails with the worst
/// coordinate. Tolerance: `|a - fd| <= tol * max(1, |fd|)`.
pub(crate) fn check_grad(name: &str, x: &[f64], analytic: &[f64], mut f: impl FnMut(&[f64]) -> f64, tol: f64) {
    assert_eq!(x.len(), analytic.len());
    let h = 1e-6;
    let mut xp = x.to_vec();
    let mut worst = (0.0, 0, 0.0, 0.0);
    for i in 0..x.len() {
        xp[i] = x[i] + h;
        let fp = f(&xp);
        xp[i] = x[i] - h;
        let fm = f(&xp);
        xp[i] = x[i];
        let fd = (fp - fm) / (2.0 * h);
        let err = (analytic[i] - fd).abs() / fd.abs().max(1.0);
        if err > worst.0 {
            worst = (err, i, analytic[i], fd);
        }
    }
    assert!(
        worst.0 <= tol,
        "{name}: gradient mismatch at {} of {}: analytic {} vs finite difference {} (rel. err {:e})",
        worst.1,
        x.len(),
        worst.2,
        worst.3,
        worst.0
    );
}
