//! Real irreducible representations (irreps) of groups built from cyclic and dihedral factors.
//!
//! # Order and ids
//! [`crate::Group::irreps`] lists every real irrep exactly once (up to equivalence). The trivial
//! irrep is always index `0`. An irrep's id is `"{group}:{label}"`:
//!
//! - `C<n>`: label `k` for `k = 0..=n/2` (ascending), with `psi_k(r^j)` the rotation by
//!   `2 pi k j / n`; `k = 0` and (for even `n`) `k = n/2` are 1-dimensional real type, the others
//!   2-dimensional complex type. Example: `"C5:0"`, `"C5:1"`, `"C5:2"`.
//! - `D<n>`: `A1` (trivial), `A2` (`r -> 1, s -> -1`), for even `n` also `B1` (`r -> -1, s -> 1`)
//!   and `B2` (`r -> -1, s -> -1`), then `E1 .. E_{ceil(n/2)-1}`, 2-dimensional real type with
//!   `r^k s^f -> R(2 pi j k / n) diag(1, -1)^f`. Example: `"D4:E1"`.
//! - products of several factors (including `K4 = C2 x C2`): label `[l1,l2,...]`, one factor
//!   label per atomic factor, in lexicographic order of the factor labels. The irrep is the
//!   Kronecker product of the factors' irreps, except that a complex-type irrep times a
//!   complex-type factor irrep splits into two complex-type irreps of half the dimension: the
//!   factor label `k` marks the piece on which the two complex structures agree (frequencies
//!   add), `-k` the piece on which they are opposite. Example: `"K4xC2:[1,0,1]"` is `-1` on the
//!   first and third generators of `K4xC2` and `+1` on the second; `"C3xC4:[1,-1]"`.
//!
//! # Complex structure
//! Every complex-type irrep of dimension `d` has `J = I_{d/2} (x) [[0, -1], [1, 0]]`: it commutes
//! with every `psi(g)`, `J^2 = -I`, `J^T = -J`, and `{I, J}` spans the irrep's endomorphisms.
//! No quaternionic irreps arise for these groups, but the type exists and the rest of the crate
//! handles it generically through [`Irrep::endomorphism_basis`].

use std::f64::consts::{FRAC_1_SQRT_2, PI};
use std::fmt;

use nalgebra::DMatrix;

use crate::factor::Factor;

/// The type of a real irrep: the dimension of its endomorphism algebra (the matrices commuting
/// with every `psi(g)`), which is `R`, `C` or `H`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum IrrepType {
    /// Endomorphisms are `R I` (dimension 1); the irrep is absolutely irreducible.
    Real,
    /// Endomorphisms are spanned by `I` and a complex structure `J` (dimension 2).
    Complex,
    /// Endomorphisms form the quaternions (dimension 4).
    Quaternionic,
}

impl IrrepType {
    /// `S_k`: the dimension of the endomorphism algebra, 1, 2 or 4.
    pub fn endomorphism_dim(self) -> usize {
        match self {
            IrrepType::Real => 1,
            IrrepType::Complex => 2,
            IrrepType::Quaternionic => 4,
        }
    }

    /// `"real"`, `"complex"` or `"quaternionic"`.
    pub fn as_str(self) -> &'static str {
        match self {
            IrrepType::Real => "real",
            IrrepType::Complex => "complex",
            IrrepType::Quaternionic => "quaternionic",
        }
    }
}

impl fmt::Display for IrrepType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One real irreducible representation `psi: G -> O(d)`, given by its matrix for every element.
#[derive(Clone)]
pub struct Irrep {
    id: String,
    kind: IrrepType,
    matrices: Vec<DMatrix<f64>>,
    characters: Vec<f64>,
    endomorphism_basis: Vec<DMatrix<f64>>,
}

impl Irrep {
    /// The stable id, e.g. `"C5:1"`, `"D4:E1"`, `"K4xC2:[1,0,1]"` (see the module documentation).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Real, complex or quaternionic type.
    pub fn kind(&self) -> IrrepType {
        self.kind
    }

    /// The dimension `d` of the irrep.
    pub fn dim(&self) -> usize {
        self.endomorphism_basis[0].nrows()
    }

    /// `psi(g)`, an orthogonal `d x d` matrix.
    ///
    /// # Panics
    /// If `g` is not an element of the group.
    pub fn matrix(&self, g: usize) -> &DMatrix<f64> {
        &self.matrices[g]
    }

    /// `psi(g)` for every element `g`, indexed by element.
    pub fn matrices(&self) -> &[DMatrix<f64>] {
        &self.matrices
    }

    /// The character `chi(g) = tr psi(g)` for every element, indexed by element.
    pub fn characters(&self) -> &[f64] {
        &self.characters
    }

    /// An orthogonal basis `E_1 = I, E_2, ..` of the endomorphism algebra: `S_k` orthogonal
    /// matrices commuting with every `psi(g)`, mutually orthogonal in the Frobenius inner product
    /// (`<E_s, E_t> = d delta_st`). `[I]` for real type, `[I, J]` for complex type.
    pub fn endomorphism_basis(&self) -> &[DMatrix<f64>] {
        &self.endomorphism_basis
    }

    /// The complex structure `J` of a complex-type irrep (`None` otherwise): commutes with every
    /// `psi(g)`, `J^2 = -I`, and equals `I_{d/2} (x) [[0, -1], [1, 0]]`.
    pub fn complex_structure(&self) -> Option<&DMatrix<f64>> {
        match self.kind {
            IrrepType::Complex => self.endomorphism_basis.get(1),
            IrrepType::Real | IrrepType::Quaternionic => None,
        }
    }
}

impl fmt::Debug for Irrep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Irrep").field("id", &self.id).field("kind", &self.kind).field("dim", &self.dim()).finish()
    }
}

/// An irrep under construction: labels of the factors so far, and whether it is complex type
/// (then its complex structure is the canonical `I (x) J0`).
struct Partial {
    labels: Vec<String>,
    complex: bool,
    matrices: Vec<DMatrix<f64>>,
}

impl Partial {
    fn dim(&self) -> usize {
        self.matrices[0].nrows()
    }
}

/// All irreps of the product of `factors` (in order), for the group named `group` whose element
/// indexing is the flattened mixed-radix one documented on [`crate::Group`].
pub(crate) fn of_factors(group: &str, factors: &[Factor]) -> Vec<Irrep> {
    let mut acc = vec![Partial { labels: vec![], complex: false, matrices: vec![DMatrix::identity(1, 1)] }];
    for &factor in factors {
        let factor_irreps = of_factor(factor);
        acc = acc.iter().flat_map(|a| factor_irreps.iter().flat_map(move |b| combine(a, b))).collect();
    }
    acc.into_iter()
        .map(|p| {
            let label = match p.labels.as_slice() {
                [single] => single.clone(),
                labels => format!("[{}]", labels.join(",")),
            };
            finish(format!("{group}:{label}"), p)
        })
        .collect()
}

fn finish(id: String, p: Partial) -> Irrep {
    let d = p.dim();
    let characters = p.matrices.iter().map(|m| m.trace()).collect();
    let (kind, endomorphism_basis) = if p.complex {
        (IrrepType::Complex, vec![DMatrix::identity(d, d), DMatrix::identity(d / 2, d / 2).kronecker(&j0())])
    } else {
        (IrrepType::Real, vec![DMatrix::identity(d, d)])
    };
    Irrep { id, kind, matrices: p.matrices, characters, endomorphism_basis }
}

/// `J0 = [[0, -1], [1, 0]]`, the rotation by a quarter turn.
fn j0() -> DMatrix<f64> {
    DMatrix::from_row_slice(2, 2, &[0.0, -1.0, 1.0, 0.0])
}

/// Rotation by `2 pi num / den`, with `num` reduced modulo `den` so the angle stays small.
fn rotation(num: usize, den: usize) -> DMatrix<f64> {
    let theta = 2.0 * PI * (num % den) as f64 / den as f64;
    let (s, c) = theta.sin_cos();
    DMatrix::from_row_slice(2, 2, &[c, -s, s, c])
}

fn scalar(x: f64) -> DMatrix<f64> {
    DMatrix::from_element(1, 1, x)
}

fn sign(odd: bool) -> f64 {
    if odd { -1.0 } else { 1.0 }
}

fn of_factor(factor: Factor) -> Vec<Partial> {
    let one = |label: String, f: &dyn Fn(usize) -> DMatrix<f64>, complex: bool| Partial {
        labels: vec![label],
        complex,
        matrices: (0..factor.order()).map(f).collect(),
    };
    match factor {
        Factor::Cyclic(n) => (0..=n / 2)
            .map(|k| {
                if k == 0 || 2 * k == n {
                    one(k.to_string(), &|j| scalar(sign(k != 0 && j % 2 == 1)), false)
                } else {
                    one(k.to_string(), &|j| rotation(k * j, n), true)
                }
            })
            .collect(),
        Factor::Dihedral(n) => {
            // element e = k + n f is r^k s^f
            let (rk, sf) = (move |e: usize| e % n, move |e: usize| e / n);
            let mut irreps =
                vec![one("A1".into(), &|_| scalar(1.0), false), one("A2".into(), &|e| scalar(sign(sf(e) == 1)), false)];
            if n % 2 == 0 {
                irreps.push(one("B1".into(), &|e| scalar(sign(rk(e) % 2 == 1)), false));
                irreps.push(one("B2".into(), &|e| scalar(sign((rk(e) + sf(e)) % 2 == 1)), false));
            }
            let reflection = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
            for j in 1..=(n - 1) / 2 {
                irreps.push(one(
                    format!("E{j}"),
                    &|e| {
                        let r = rotation(j * rk(e), n);
                        if sf(e) == 1 { r * &reflection } else { r }
                    },
                    false,
                ));
            }
            irreps
        }
    }
}

/// The irreps contained in `a (x) b` (one, or two when both are complex type), with matrices
/// indexed by `x |B| + y` for `x` in `a`'s group and `y` in `b`'s.
fn combine(a: &Partial, b: &Partial) -> Vec<Partial> {
    let labels = |last: String| a.labels.iter().cloned().chain([last]).collect::<Vec<_>>();
    let b_label = &b.labels[0];
    let kron = |u: Option<&DMatrix<f64>>| -> Vec<DMatrix<f64>> {
        let mut out = Vec::with_capacity(a.matrices.len() * b.matrices.len());
        for x in &a.matrices {
            for y in &b.matrices {
                let k = x.kronecker(y);
                out.push(match u {
                    Some(u) => u.transpose() * k * u,
                    None => k,
                });
            }
        }
        out
    };
    match (a.complex, b.complex) {
        // real (x) anything: irreducible, of b's type; J = I (x) J_b is already canonical
        (false, complex) => vec![Partial { labels: labels(b_label.clone()), complex, matrices: kron(None) }],
        (true, false) => {
            let u = complex_real_basis(a.dim() / 2, b.dim());
            vec![Partial { labels: labels(b_label.clone()), complex: true, matrices: kron(Some(&u)) }]
        }
        (true, true) => {
            let (sum, diff) = complex_complex_bases(a.dim() / 2, b.dim() / 2);
            vec![
                Partial { labels: labels(b_label.clone()), complex: true, matrices: kron(Some(&sum)) },
                Partial { labels: labels(format!("-{b_label}")), complex: true, matrices: kron(Some(&diff)) },
            ]
        }
    }
}

/// Permutation `U` from the basis `(i, p, j)` of `R^{2a} (x) R^b` (`p` the complex pair index of
/// `I_a (x) J0`) to `(i, j, p)`, so that `U^T (J_a (x) I_b) U = I_{ab} (x) J0`.
fn complex_real_basis(a: usize, b: usize) -> DMatrix<f64> {
    let n = 2 * a * b;
    let mut u = DMatrix::zeros(n, n);
    for i in 0..a {
        for p in 0..2 {
            for j in 0..b {
                u[((i * 2 + p) * b + j, (i * b + j) * 2 + p)] = 1.0;
            }
        }
    }
    u
}

/// Isometries `U: R^{2ab} -> R^{2a} (x) R^{2b}` onto the two invariant pieces of a product of
/// complex-type irreps with structures `J_a = I_a (x) J0` and `J_b = I_b (x) J0`: the piece where
/// `J_a (x) I = I (x) J_b` (eigenvalue -1 of `J_a (x) J_b`; frequencies add) and the piece where
/// `J_a (x) I = -(I (x) J_b)` (eigenvalue +1). On both, `U^T (J_a (x) I) U = I_{ab} (x) J0`.
fn complex_complex_bases(a: usize, b: usize) -> (DMatrix<f64>, DMatrix<f64>) {
    let h = FRAC_1_SQRT_2;
    // rows: (p, q) as p * 2 + q; columns: the two basis vectors of the piece.
    let sum = [[h, 0.0], [0.0, h], [0.0, h], [-h, 0.0]];
    let diff = [[h, 0.0], [0.0, -h], [0.0, h], [h, 0.0]];
    let build = |piece: &[[f64; 2]; 4]| {
        let mut u = DMatrix::zeros(4 * a * b, 2 * a * b);
        for i in 0..a {
            for p in 0..2 {
                for j in 0..b {
                    for q in 0..2 {
                        for c in 0..2 {
                            u[((i * 2 + p) * 2 * b + j * 2 + q, (i * b + j) * 2 + c)] = piece[p * 2 + q][c];
                        }
                    }
                }
            }
        }
        u
    };
    (build(&sum), build(&diff))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_bases_are_isometries_carrying_the_canonical_structure() {
        let (a, b) = (2, 3);
        let ja = DMatrix::identity(a, a).kronecker(&j0());
        let jb = DMatrix::identity(b, b).kronecker(&j0());
        let j_left = ja.kronecker(&DMatrix::identity(2 * b, 2 * b));
        let j_right = DMatrix::identity(2 * a, 2 * a).kronecker(&jb);
        let canonical = DMatrix::identity(a * b, a * b).kronecker(&j0());
        let (sum, diff) = complex_complex_bases(a, b);
        for (u, s) in [(&sum, 1.0), (&diff, -1.0)] {
            assert!((u.transpose() * u - DMatrix::identity(2 * a * b, 2 * a * b)).amax() < 1e-15);
            assert!((u.transpose() * &j_left * u - &canonical).amax() < 1e-15);
            // J_a (x) I = s (I (x) J_b) on the piece
            assert!((&j_left * u - s * (&j_right * u)).amax() < 1e-15);
        }
        let u = complex_real_basis(a, b);
        let j = ja.kronecker(&DMatrix::<f64>::identity(b, b));
        assert!((u.transpose() * j * &u - DMatrix::identity(a * b, a * b).kronecker(&j0())).amax() < 1e-15);
    }
}
