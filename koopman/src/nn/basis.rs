//! Moving copies of the regular representation between the group-element basis (where the
//! pointwise activations are equivariant) and the isotypic basis (where the linear maps are
//! block-diagonal).
//!
//! For `C` copies of the regular representation of a group of order `G`, coordinate `c G + g`
//! is element `g` of copy `c`. The isotypic coordinates of one copy are `Q^T x_c`, with `Q` the
//! (copy-major) isotypic basis of the regular representation; viewing the `CG x n` batch as a
//! `G x Cn` matrix, all copies change basis in one `G x G` product, followed by a row
//! permutation into the component-major [`IsoLayout`](super::IsoLayout). Cost per sample:
//! `C G^2` multiply-adds, against `(C G)^2` for a dense layer of the same width.

use faer::{Accum, Par};

use super::mat::{gemm, mat, mat_mut};
use crate::real::Real;

#[derive(Clone, Debug)]
pub struct RegularBasis<T> {
    order: usize,
    copies: usize,
    /// `Q` (`G x G`, column-major): its columns are the isotypic basis of one regular copy in
    /// copy-major order.
    q: Vec<T>,
    /// `perm[c G + r]`: the row of the component-major layout holding isotypic coordinate `r`
    /// of copy `c`.
    perm: Vec<usize>,
}

impl<T: Real> RegularBasis<T> {
    /// `q`: the `G x G` orthogonal isotypic basis of the regular representation (column-major);
    /// `perm`: see the field documentation (from
    /// [`IsoLayout::permutation_from_copy_major`](super::IsoLayout::permutation_from_copy_major)).
    pub fn new(order: usize, copies: usize, q: &[f64], perm: Vec<usize>) -> RegularBasis<T> {
        assert_eq!(q.len(), order * order);
        assert_eq!(perm.len(), order * copies);
        RegularBasis { order, copies, q: q.iter().map(|&v| T::of(v)).collect(), perm }
    }

    pub fn dim(&self) -> usize {
        self.order * self.copies
    }

    /// Multiply-adds per sample of one change of basis.
    pub fn macs_per_sample(&self) -> usize {
        self.copies * self.order * self.order
    }

    /// Group-element basis `x` to isotypic `y` (both `dim x n`); `tmp` holds `dim x n`.
    pub fn to_iso(&self, x: &[T], y: &mut [T], tmp: &mut [T], n: usize, par: Par) {
        let (g, d) = (self.order, self.dim());
        let q = mat(&self.q, g, g);
        gemm(mat_mut(tmp, g, self.copies * n), Accum::Replace, q.transpose(), mat(x, g, self.copies * n), T::ONE, par);
        for (src, dst) in tmp[..d * n].chunks_exact(d).zip(y[..d * n].chunks_exact_mut(d)) {
            for (r, &p) in self.perm.iter().enumerate() {
                dst[p] = src[r];
            }
        }
    }

    /// Isotypic `y` to group-element basis `x` (both `dim x n`); `tmp` holds `dim x n`.
    pub fn from_iso(&self, y: &[T], x: &mut [T], tmp: &mut [T], n: usize, par: Par) {
        let (g, d) = (self.order, self.dim());
        for (src, dst) in y[..d * n].chunks_exact(d).zip(tmp[..d * n].chunks_exact_mut(d)) {
            for (r, &p) in self.perm.iter().enumerate() {
                dst[r] = src[p];
            }
        }
        let q = mat(&self.q, g, g);
        gemm(mat_mut(x, g, self.copies * n), Accum::Replace, q, mat(tmp, g, self.copies * n), T::ONE, par);
    }
}
