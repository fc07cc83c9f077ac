//! The isotypic decomposition of an orthogonal representation, without eigen-solvers.
//!
//! For `rho: G -> O(D)` we compute an orthogonal `Q` (`D x D`) with
//!
//! ```text
//! Q^T rho(g) Q = (+)_k I_{m_k} (x) psi_k(g)      for every g,
//! ```
//!
//! the direct sum over the irreps `k` with multiplicity `m_k > 0`, in irrep order (the trivial
//! irrep first). Every copy of irrep `k` carries exactly the matrices `psi_k(g)` of
//! [`crate::Irrep::matrix`], so the decomposition is not merely block diagonal. The columns of
//! `Q` for subspace `k` are `[V_1 | .. | V_{m_k}]`, each `V_c` a `D x d_k` isometry with
//! `rho(g) V_c = V_c psi_k(g)`.
//!
//! # Method
//! For irrep `psi` of dimension `d`, the map `R -> X(R) = (1/|G|) sum_g rho(g) R psi(g)^T` is the
//! orthogonal projection of `R^{D x d}` onto the intertwiners `Hom_G(psi, rho)`, a space of
//! dimension `m S` that is a right module over the endomorphisms `E_s` of `psi`. The candidates
//! `X(e_i e_1^T)`, `i = 1..D`, span it (an intertwiner orthogonal to all of them has a zero first
//! column, hence is zero by irreducibility). Pivoted modified Gram-Schmidt in the Frobenius
//! inner product then picks, `m` times, the candidate with the largest residual, removes from
//! it (again) its components along `V_c E_s` for the copies found so far, and rescales it to an
//! isometry: for an intertwiner `X`, `X^T X` is a symmetric endomorphism of `psi`, hence a
//! multiple of `I`. Every other candidate is then orthogonalised against the new `V E_s`.
//! The procedure uses no random numbers and no iterative solver, so it is deterministic.

use std::ops::Range;

use nalgebra::{DMatrix, DMatrixView};

use crate::error::{HarmonicsError, Result};
use crate::irreps::Irrep;
use crate::rep::Representation;
use crate::tol;

/// One isotypic subspace: `multiplicity` copies of irrep `irrep`, occupying the coordinates
/// `offset .. offset + multiplicity * irrep_dim` of the isotypic basis (columns of `Q`), copy
/// `c` at `offset + c * irrep_dim ..`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IsotypicSubspace {
    irrep: usize,
    multiplicity: usize,
    irrep_dim: usize,
    offset: usize,
}

impl IsotypicSubspace {
    /// Index of the irrep in [`crate::Group::irreps`].
    pub fn irrep(&self) -> usize {
        self.irrep
    }

    /// `m_k >= 1`, the number of copies.
    pub fn multiplicity(&self) -> usize {
        self.multiplicity
    }

    /// `d_k`, the dimension of the irrep.
    pub fn irrep_dim(&self) -> usize {
        self.irrep_dim
    }

    /// First coordinate of the subspace in the isotypic basis.
    pub fn offset(&self) -> usize {
        self.offset
    }

    /// `m_k d_k`.
    pub fn dim(&self) -> usize {
        self.multiplicity * self.irrep_dim
    }

    /// `offset .. offset + dim`.
    pub fn range(&self) -> Range<usize> {
        self.offset..self.offset + self.dim()
    }
}

/// The isotypic decomposition of a representation: the orthogonal change of basis `Q` and the
/// layout of the isotypic subspaces (see the module documentation).
#[derive(Clone, Debug)]
pub struct IsotypicDecomposition {
    rep: Representation,
    q: DMatrix<f64>,
    subspaces: Vec<IsotypicSubspace>,
    multiplicities: Vec<usize>,
}

impl IsotypicDecomposition {
    /// Decomposes `rep`. Multiplicities come from characters; fails if the group has no
    /// closed-form irreps, or (for a representation accepted only within tolerance) if the
    /// numerical search does not find the copies the characters predict.
    pub fn new(rep: &Representation) -> Result<IsotypicDecomposition> {
        let irreps = rep.group().irreps()?;
        let multiplicities = rep.multiplicities()?;
        let dim = rep.dim();
        let total: usize = irreps.iter().zip(&multiplicities).map(|(irrep, m)| m * irrep.dim()).sum();
        if total != dim {
            return Err(HarmonicsError::Decomposition(format!(
                "multiplicities account for dimension {total}, the representation has {dim}"
            )));
        }
        let mut q = DMatrix::zeros(dim, dim);
        let mut subspaces = Vec::new();
        let mut offset = 0;
        for (k, (irrep, &m)) in irreps.iter().zip(&multiplicities).enumerate() {
            if m == 0 {
                continue;
            }
            let d = irrep.dim();
            for (c, v) in intertwiners(rep, irrep, m)?.iter().enumerate() {
                q.columns_mut(offset + c * d, d).copy_from(v);
            }
            subspaces.push(IsotypicSubspace { irrep: k, multiplicity: m, irrep_dim: d, offset });
            offset += m * d;
        }
        Ok(IsotypicDecomposition { rep: rep.clone(), q, subspaces, multiplicities })
    }

    /// The decomposed representation.
    pub fn representation(&self) -> &Representation {
        &self.rep
    }

    /// The irreps of the group (indexed as in [`IsotypicSubspace::irrep`]).
    pub fn irreps(&self) -> &[Irrep] {
        // The group's irreps exist: `new` could not have succeeded otherwise.
        self.rep.group().irreps().unwrap_or(&[])
    }

    /// `Q`: orthogonal, columns = the isotypic basis. Coordinates transform as `x_iso = Q^T x`.
    pub fn q(&self) -> &DMatrix<f64> {
        &self.q
    }

    /// The isotypic subspaces with `m_k > 0`, trivial irrep first, then in irrep order.
    pub fn subspaces(&self) -> &[IsotypicSubspace] {
        &self.subspaces
    }

    /// `m_k` for every irrep of the group (zeros included), in irrep order.
    pub fn multiplicities(&self) -> &[usize] {
        &self.multiplicities
    }

    /// The columns of `Q` spanning subspace `i` (index into [`Self::subspaces`]).
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn basis(&self, i: usize) -> DMatrixView<'_, f64> {
        let s = &self.subspaces[i];
        self.q.columns(s.offset, s.dim())
    }

    /// The orthogonal projector `Q_i Q_i^T` onto subspace `i`; it equals the character formula
    /// `(d_k / (S_k |G|)) sum_g chi_k(g) rho(g)`.
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn projector(&self, i: usize) -> DMatrix<f64> {
        let b = self.basis(i);
        b * b.transpose()
    }

    /// An orthonormal basis (`D x m_0`) of the invariant subspace `{x : rho(g) x = x for all g}`,
    /// the trivial isotypic component; `D x 0` when there is none. Equivariant biases live here.
    pub fn invariant_basis(&self) -> DMatrix<f64> {
        match self.subspaces.first() {
            Some(s) if s.irrep == 0 => self.basis(0).into_owned(),
            _ => DMatrix::zeros(self.rep.dim(), 0),
        }
    }

    /// The block form `(+)_k I_{m_k} (x) psi_k(g)` that `Q^T rho(g) Q` equals.
    ///
    /// # Panics
    /// If `g` is not an element of the group.
    pub fn block_form(&self, g: usize) -> DMatrix<f64> {
        let irreps = self.irreps();
        let mut m = DMatrix::zeros(self.rep.dim(), self.rep.dim());
        for s in &self.subspaces {
            let psi = irreps[s.irrep].matrix(g);
            for c in 0..s.multiplicity {
                let o = s.offset + c * s.irrep_dim;
                m.view_mut((o, o), (s.irrep_dim, s.irrep_dim)).copy_from(psi);
            }
        }
        m
    }

    /// The largest entry of `|Q^T Q - I|` and of `|Q^T rho(g) Q - block_form(g)|` over all `g`.
    pub fn max_error(&self) -> f64 {
        let qt = self.q.transpose();
        self.rep.group().elements().fold(tol::orthogonality_error(&self.q), |e, g| {
            e.max(tol::max_abs_diff(&(&qt * self.rep.matrix(g) * &self.q), &self.block_form(g)))
        })
    }
}

/// `m` mutually orthogonal isometric intertwiners `V` (`D x d`, `rho(g) V = V psi(g)`).
fn intertwiners(rep: &Representation, irrep: &Irrep, m: usize) -> Result<Vec<DMatrix<f64>>> {
    let (dim, d) = (rep.dim(), irrep.dim());
    let n = rep.group().order() as f64;
    // candidates[i] = (1/|G|) sum_g rho(g) e_i (psi(g) e_1)^T
    let mut candidates = vec![DMatrix::<f64>::zeros(dim, d); dim];
    for g in rep.group().elements() {
        let (r, psi) = (rep.matrix(g), irrep.matrix(g));
        for (i, cand) in candidates.iter_mut().enumerate() {
            for c in 0..d {
                let w = psi[(c, 0)] / n;
                if w != 0.0 {
                    cand.column_mut(c).axpy(w, &r.column(i), 1.0);
                }
            }
        }
    }
    let endo = irrep.endomorphism_basis();
    let s = endo.len() as f64;
    // With copies left to find, the residuals' squared norms sum to at least S/d, so the largest
    // is at least sqrt(S / (d D)); without, they are rounding noise.
    let threshold = 1e-3 * (s / (d * dim) as f64).sqrt();
    // found[c] holds V_c E_s for every s.
    let mut found: Vec<Vec<DMatrix<f64>>> = Vec::with_capacity(m);
    while found.len() < m {
        let (best, norm) = candidates
            .iter()
            .map(|c| c.norm())
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |acc, (i, x)| if x > acc.1 { (i, x) } else { acc });
        if norm.is_nan() || norm < threshold {
            return Err(HarmonicsError::Decomposition(format!(
                "found {} of the {m} copies of irrep {} predicted by the characters",
                found.len(),
                irrep.id()
            )));
        }
        let mut x = candidates[best].clone();
        for multiples in &found {
            remove_components(&mut x, multiples, d);
        }
        let scale = (x.norm_squared() / d as f64).sqrt();
        let v = x / scale;
        let multiples: Vec<DMatrix<f64>> = endo.iter().map(|e| &v * e).collect();
        for cand in &mut candidates {
            remove_components(cand, &multiples, d);
        }
        found.push(multiples);
    }
    Ok(found.into_iter().map(|mut multiples| multiples.swap_remove(0)).collect())
}

/// Removes from `x` its Frobenius components along `V E_s` (each of squared norm `d`).
fn remove_components(x: &mut DMatrix<f64>, multiples: &[DMatrix<f64>], d: usize) {
    for ve in multiples {
        let coefficient = ve.dot(x) / d as f64;
        x.zip_apply(ve, |a, b| *a -= coefficient * b);
    }
}
