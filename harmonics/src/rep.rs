//! Orthogonal representations `rho: G -> O(D)`, given by one matrix per group element, and
//! signed permutations (the form in which robot symmetries are given as data).

use std::collections::VecDeque;
use std::fmt;

use nalgebra::DMatrix;

use crate::error::{HarmonicsError, Result};
use crate::group::Group;
use crate::tol;

/// The largest number of matrix entries (`|G| D^2`) a [`Representation`] stores: 2^24
/// (128 MiB of `f64`), e.g. the regular representation of a group of order 256, or 51 copies
/// of the regular representation of `C10` (`D = 510`).
pub const MAX_ENTRIES: usize = 1 << 24;

/// An orthogonal representation of a group: `rho(g)` is a `D x D` orthogonal matrix for every
/// element `g`, with `rho(g h) = rho(g) rho(h)`.
///
/// Every constructor checks this (to a tolerance of `1e-9 D`), so a `Representation` always is
/// one. Cloning copies the matrices.
#[derive(Clone)]
pub struct Representation {
    group: Group,
    matrices: Vec<DMatrix<f64>>,
}

impl Representation {
    /// The representation with the given matrix for each element (indexed by element).
    ///
    /// Checks that there is one square matrix per element, all of the same size `D >= 1`, each
    /// orthogonal, `rho(e) = I` and `rho(a s) = rho(a) rho(s)` for every element `a` and
    /// generator `s` (which implies the homomorphism property for all pairs).
    pub fn new(group: &Group, matrices: Vec<DMatrix<f64>>) -> Result<Representation> {
        Self::new_within(group, matrices, 0.0)
    }

    /// [`Representation::new`] for matrices that are a representation only to within
    /// `tolerance` (entrywise, for orthogonality and the homomorphism property), such as
    /// measured data stored in `float32`. The tolerance is never below the default `1e-9 D`.
    /// Everything built on the result (decompositions, equivariant maps) is then as exact as
    /// the matrices are.
    pub fn new_within(group: &Group, matrices: Vec<DMatrix<f64>>, tolerance: f64) -> Result<Representation> {
        if matrices.len() != group.order() {
            return Err(HarmonicsError::Shape(format!(
                "{} matrices for group {} of order {}",
                matrices.len(),
                group.name(),
                group.order()
            )));
        }
        let dim = check_square(&matrices)?;
        check_size(group.order(), dim)?;
        let tol = tol::input(dim).max(tolerance);
        for (g, m) in matrices.iter().enumerate() {
            check_orthogonal(m, || format!("rho({g})"), tol)?;
        }
        let not_rep = |reason: String| HarmonicsError::NotARepresentation { group: group.name().to_string(), reason };
        let err = tol::max_abs_diff(&matrices[0], &DMatrix::identity(dim, dim));
        if err > tol {
            return Err(not_rep(format!("rho(identity) differs from I by {err:.3e}")));
        }
        for a in group.elements() {
            for &s in group.generators() {
                let err = tol::max_abs_diff(&(&matrices[a] * &matrices[s]), &matrices[group.compose(a, s)]);
                if err > tol {
                    return Err(not_rep(format!(
                        "rho({a}) rho({s}) differs from rho({}) by {err:.3e}",
                        group.compose(a, s)
                    )));
                }
            }
        }
        Ok(Representation { group: group.clone(), matrices })
    }

    /// The representation with the given images of the group's generators
    /// (`images[i]` is `rho(group.generators()[i])`). The trivial group has no generators: use
    /// [`Representation::trivial`] for it.
    ///
    /// The other matrices are products along a breadth-first search of the Cayley graph; the
    /// result is checked as in [`Representation::new`], so images that violate the group's
    /// relations (e.g. non-commuting images for an abelian group) are an error.
    pub fn from_generators(group: &Group, images: &[DMatrix<f64>]) -> Result<Representation> {
        Self::from_generators_within(group, images, 0.0)
    }

    /// [`Representation::from_generators`], checked as [`Representation::new_within`].
    pub fn from_generators_within(group: &Group, images: &[DMatrix<f64>], tolerance: f64) -> Result<Representation> {
        let generators = group.generators();
        if images.len() != generators.len() {
            return Err(HarmonicsError::Shape(format!(
                "{} generator images for group {} with {} generators",
                images.len(),
                group.name(),
                generators.len()
            )));
        }
        if images.is_empty() {
            return Err(HarmonicsError::Shape(format!(
                "group {} has no generators, so the dimension is unknown: use Representation::trivial",
                group.name()
            )));
        }
        let dim = check_square(images)?;
        check_size(group.order(), dim)?;
        let mut matrices: Vec<Option<DMatrix<f64>>> = vec![None; group.order()];
        matrices[0] = Some(DMatrix::identity(dim, dim));
        let mut queue = VecDeque::from([0]);
        while let Some(a) = queue.pop_front() {
            for (&s, image) in generators.iter().zip(images) {
                let b = group.compose(a, s);
                if matrices[b].is_none() {
                    matrices[b] = matrices[a].as_ref().map(|m| m * image);
                    queue.push_back(b);
                }
            }
        }
        let matrices =
            matrices.into_iter().collect::<Option<Vec<_>>>().ok_or_else(|| HarmonicsError::NotARepresentation {
                group: group.name().to_string(),
                reason: "the group's generators do not reach every element".into(),
            })?;
        Representation::new_within(group, matrices, tolerance)
    }

    /// [`Representation::from_generators`] with signed permutations as generator images.
    pub fn from_signed_permutations(group: &Group, images: &[SignedPermutation]) -> Result<Representation> {
        let matrices: Vec<_> = images.iter().map(SignedPermutation::matrix).collect();
        Self::from_generators(group, &matrices)
    }

    /// The group generated by orthogonal `D x D` matrices, with its defining representation.
    ///
    /// Closure by breadth-first multiplication: starting from `I`, every element found is
    /// multiplied on the right by every generator; two matrices are the same element when they
    /// agree to `1e-9 D` entrywise.
    ///
    /// When the group is isomorphic to a named group (`C<n>`, `D<n>`, `K4` or a product of up
    /// to three of these; searched in a fixed order, so the answer is deterministic), the result
    /// is a representation *of that named group*, with its closed-form irreps: e.g. two commuting
    /// reflections give `C2xC2`, a rotation by `2 pi / n` and a reflection give `D<n>`.
    /// Otherwise (e.g. the rotations of a cube, isomorphic to S4) the group is named
    /// `"generated(order N)"`: element `0` is the identity, its generators are the distinct
    /// non-identity input matrices in input order, and it has a Cayley table but no irreps.
    ///
    /// Errors: no matrices, non-square or unequal sizes, a non-orthogonal matrix, or more than
    /// `max_order` elements ([`HarmonicsError::ClosureTooLarge`]).
    pub fn generated_by(matrices: &[DMatrix<f64>], max_order: usize) -> Result<Representation> {
        Self::generated_by_within(matrices, max_order, 0.0)
    }

    /// [`Representation::generated_by`] for matrices accurate only to `tolerance` (never below
    /// the default `1e-9 D`): orthogonality is checked, and two products name the same element,
    /// to that tolerance.
    pub fn generated_by_within(matrices: &[DMatrix<f64>], max_order: usize, tolerance: f64) -> Result<Representation> {
        if matrices.is_empty() {
            return Err(HarmonicsError::Shape("at least one generator matrix is needed".into()));
        }
        let dim = check_square(matrices)?;
        if max_order == 0 {
            return Err(HarmonicsError::ClosureTooLarge { max_order });
        }
        let tol = tol::input(dim).max(tolerance);
        for (i, m) in matrices.iter().enumerate() {
            check_orthogonal(m, || format!("generator matrix {i}"), tol)?;
        }
        let find =
            |elements: &[DMatrix<f64>], m: &DMatrix<f64>| elements.iter().position(|e| tol::max_abs_diff(e, m) <= tol);
        let mut elements = vec![DMatrix::identity(dim, dim)];
        // right[a][i] = index of elements[a] * matrices[i]; parent[b] = (a, i) with a < b and
        // elements[b] = elements[a] * matrices[i] (the search tree; parent[0] is unused).
        let mut right: Vec<Vec<usize>> = Vec::new();
        let mut parent = vec![(0, 0)];
        while right.len() < elements.len() {
            let a = right.len();
            let mut row = Vec::with_capacity(matrices.len());
            for (i, m) in matrices.iter().enumerate() {
                let product = &elements[a] * m;
                let index = match find(&elements, &product) {
                    Some(index) => index,
                    None => {
                        if elements.len() == max_order {
                            return Err(HarmonicsError::ClosureTooLarge { max_order });
                        }
                        check_size(elements.len() + 1, dim)?;
                        elements.push(product);
                        parent.push((a, i));
                        elements.len() - 1
                    }
                };
                row.push(index);
            }
            right.push(row);
        }
        let order = elements.len();
        // x b = (x a) m_i for parent[b] = (a, i); parents precede their children.
        let mut table = vec![0; order * order];
        for x in 0..order {
            table[x * order] = x;
            for b in 1..order {
                let (a, i) = parent[b];
                table[x * order + b] = right[table[x * order + a]][i];
            }
        }
        let mut generators = Vec::new();
        for m in matrices {
            if let Some(g) = find(&elements, m)
                && g != 0
                && !generators.contains(&g)
            {
                generators.push(g);
            }
        }
        let group = Group::from_table(format!("generated(order {order})"), order, table, generators);
        // Isomorphic to a named group: become a representation of that group, whose irreps are
        // known in closed form (rho(h) = the matrix of the element h maps to).
        if let Some((named, phi)) = crate::identify::named_isomorphic(&group) {
            let matrices = phi.iter().map(|&y| elements[y].clone()).collect();
            return Ok(Representation { group: named, matrices });
        }
        Ok(Representation { group, matrices: elements })
    }

    /// The left regular representation: `rho(g) e_h = e_{g h}` on `R^{|G|}` (the group-element
    /// basis, in which pointwise nonlinearities are equivariant).
    pub fn regular(group: &Group) -> Result<Representation> {
        let n = group.order();
        check_size(n, n)?;
        let matrices = group
            .elements()
            .map(|g| {
                let mut m = DMatrix::zeros(n, n);
                for h in group.elements() {
                    m[(group.compose(g, h), h)] = 1.0;
                }
                m
            })
            .collect();
        Ok(Representation { group: group.clone(), matrices })
    }

    /// The trivial representation `rho(g) = I` on `R^dim`, `dim >= 1`.
    pub fn trivial(group: &Group, dim: usize) -> Result<Representation> {
        if dim == 0 {
            return Err(HarmonicsError::Shape("representation matrices must be at least 1x1".into()));
        }
        check_size(group.order(), dim)?;
        Ok(Representation { group: group.clone(), matrices: vec![DMatrix::identity(dim, dim); group.order()] })
    }

    /// Irrep `k` of the group (index into [`Group::irreps`]) as a representation.
    pub fn irrep(group: &Group, k: usize) -> Result<Representation> {
        let irreps = group.irreps()?;
        let irrep = irreps.get(k).ok_or_else(|| {
            HarmonicsError::Shape(format!("irrep index {k} out of range (group {} has {})", group.name(), irreps.len()))
        })?;
        Ok(Representation { group: group.clone(), matrices: irrep.matrices().to_vec() })
    }

    /// The direct sum `rho_1 (+) rho_2 (+) ..`: block-diagonal matrices, first part first.
    /// All parts must be representations of the same group; there must be at least one.
    pub fn direct_sum<'a>(parts: impl IntoIterator<Item = &'a Representation>) -> Result<Representation> {
        let parts: Vec<&Representation> = parts.into_iter().collect();
        let first = parts.first().ok_or_else(|| HarmonicsError::Shape("direct sum of no representations".into()))?;
        if let Some(other) = parts.iter().find(|p| p.group != first.group) {
            return Err(HarmonicsError::GroupMismatch(first.group.name().into(), other.group.name().into()));
        }
        let dim: usize = parts.iter().map(|p| p.dim()).sum();
        check_size(first.group.order(), dim)?;
        let matrices = first
            .group
            .elements()
            .map(|g| {
                let mut m = DMatrix::zeros(dim, dim);
                let mut offset = 0;
                for p in &parts {
                    let d = p.dim();
                    m.view_mut((offset, offset), (d, d)).copy_from(&p.matrices[g]);
                    offset += d;
                }
                m
            })
            .collect();
        Ok(Representation { group: first.group.clone(), matrices })
    }

    /// The equivalent representation `Q rho(g) Q^T` for an orthogonal `D x D` matrix `Q`
    /// (a change of basis: if `x` transforms by `rho`, then `Q x` transforms by the result).
    pub fn conjugated(&self, q: &DMatrix<f64>) -> Result<Representation> {
        if q.shape() != (self.dim(), self.dim()) {
            return Err(HarmonicsError::Shape(format!(
                "change of basis is {}x{}, representation has dimension {}",
                q.nrows(),
                q.ncols(),
                self.dim()
            )));
        }
        check_orthogonal(q, || "change of basis".into(), tol::input(self.dim()))?;
        let qt = q.transpose();
        let matrices = self.matrices.iter().map(|m| q * m * &qt).collect();
        Ok(Representation { group: self.group.clone(), matrices })
    }

    /// The group.
    pub fn group(&self) -> &Group {
        &self.group
    }

    /// The dimension `D`.
    pub fn dim(&self) -> usize {
        self.matrices[0].nrows()
    }

    /// `rho(g)`.
    ///
    /// # Panics
    /// If `g` is not an element of the group.
    pub fn matrix(&self, g: usize) -> &DMatrix<f64> {
        &self.matrices[g]
    }

    /// `rho(g)` for every element, indexed by element.
    pub fn matrices(&self) -> &[DMatrix<f64>] {
        &self.matrices
    }

    /// The character `chi(g) = tr rho(g)` for every element.
    pub fn character(&self) -> Vec<f64> {
        self.matrices.iter().map(|m| m.trace()).collect()
    }

    /// The multiplicity of every irrep (in [`Group::irreps`] order) from characters:
    /// `m_k = sum_g chi_rho(g) chi_k(g) / (S_k |G|)`.
    ///
    /// Fails for groups without closed-form irreps.
    pub fn multiplicities(&self) -> Result<Vec<usize>> {
        let chi = self.character();
        let order = self.group.order() as f64;
        self.group
            .irreps()?
            .iter()
            .map(|irrep| {
                let s = irrep.kind().endomorphism_dim() as f64;
                let m = chi.iter().zip(irrep.characters()).map(|(a, b)| a * b).sum::<f64>() / (s * order);
                let rounded = m.round();
                if m.is_nan() || (m - rounded).abs() > 1e-6 || rounded < 0.0 {
                    return Err(HarmonicsError::NotARepresentation {
                        group: self.group.name().to_string(),
                        reason: format!("multiplicity of irrep {} is {m}, not an integer", irrep.id()),
                    });
                }
                Ok(rounded as usize)
            })
            .collect()
    }

    /// Wraps matrices that are a representation by construction.
    pub(crate) fn from_trusted(group: &Group, matrices: Vec<DMatrix<f64>>) -> Representation {
        Representation { group: group.clone(), matrices }
    }
}

impl fmt::Debug for Representation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Representation").field("group", &self.group.name()).field("dim", &self.dim()).finish()
    }
}

/// The common size of a non-empty list of square matrices.
fn check_square(matrices: &[DMatrix<f64>]) -> Result<usize> {
    let dim = matrices.first().map_or(0, |m| m.nrows());
    if dim == 0 {
        return Err(HarmonicsError::Shape("representation matrices must be at least 1x1".into()));
    }
    if let Some((i, m)) = matrices.iter().enumerate().find(|(_, m)| m.shape() != (dim, dim)) {
        return Err(HarmonicsError::Shape(format!("matrix {i} is {}x{}, expected {dim}x{dim}", m.nrows(), m.ncols())));
    }
    Ok(dim)
}

fn check_orthogonal(m: &DMatrix<f64>, what: impl FnOnce() -> String, tol: f64) -> Result<()> {
    let error = tol::orthogonality_error(m);
    if error > tol {
        return Err(HarmonicsError::NotOrthogonal { what: what(), error });
    }
    Ok(())
}

fn check_size(order: usize, dim: usize) -> Result<()> {
    let size = dim.checked_mul(dim).and_then(|d2| d2.checked_mul(order)).unwrap_or(usize::MAX);
    if size > MAX_ENTRIES {
        return Err(HarmonicsError::TooLarge {
            what: format!("representation of dimension {dim} of a group of order {order}"),
            size,
            limit: MAX_ENTRIES,
        });
    }
    Ok(())
}

/// A signed permutation of `R^n`: `(P x)[i] = sign[i] x[perm[i]]`, i.e. the matrix with
/// `P[i][perm[i]] = sign[i]` and zeros elsewhere.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SignedPermutation {
    perm: Vec<usize>,
    sign: Vec<i8>,
}

impl SignedPermutation {
    /// Checks that `perm` is a permutation of `0..n` and every sign is `1` or `-1`, `n >= 1`.
    pub fn new(perm: Vec<usize>, sign: Vec<i8>) -> Result<SignedPermutation> {
        let n = perm.len();
        let invalid = |reason: String| Err(HarmonicsError::InvalidSignedPermutation(reason));
        if n == 0 {
            return invalid("empty".into());
        }
        if sign.len() != n {
            return invalid(format!("perm has length {n} but sign has length {}", sign.len()));
        }
        let mut seen = vec![false; n];
        for &p in &perm {
            if p >= n {
                return invalid(format!("perm entry {p} out of range 0..{n}"));
            }
            if std::mem::replace(&mut seen[p], true) {
                return invalid(format!("perm entry {p} repeated"));
            }
        }
        // Not `abs()`: -128 has none in i8.
        if let Some(s) = sign.iter().find(|&&s| s != 1 && s != -1) {
            return invalid(format!("sign entry {s} is not 1 or -1"));
        }
        Ok(SignedPermutation { perm, sign })
    }

    /// The dimension `n`.
    pub fn dim(&self) -> usize {
        self.perm.len()
    }

    /// `perm[i]`: the input coordinate that output coordinate `i` reads.
    pub fn perm(&self) -> &[usize] {
        &self.perm
    }

    /// `sign[i]`, each `1` or `-1`.
    pub fn sign(&self) -> &[i8] {
        &self.sign
    }

    /// The `n x n` matrix `P` with `P[i][perm[i]] = sign[i]`.
    pub fn matrix(&self) -> DMatrix<f64> {
        let n = self.dim();
        let mut m = DMatrix::zeros(n, n);
        for (i, (&p, &s)) in self.perm.iter().zip(&self.sign).enumerate() {
            m[(i, p)] = f64::from(s);
        }
        m
    }
}
