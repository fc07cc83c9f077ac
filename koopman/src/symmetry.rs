//! The bridge to `dha_harmonics`: a state representation turned into what the layers need.
//!
//! From a representation `rho_X` of a finite group on the state (in the dataset's coordinates)
//! we build the irrep table, the component-major [`IsoLayout`] of the state, the orthogonal
//! change of coordinates `M = P Q^T` from dataset to model coordinates (`Q` the isotypic basis
//! of `dha_harmonics`, `P` its reordering to component-major), and the changes of basis of
//! copies of the regular representation for the hidden layers. The eDAE reads and predicts
//! states in model coordinates; norms, hence losses and errors, are the same in both.

use std::sync::Arc;

use dha_harmonics::{Group, IsotypicDecomposition, Representation};

use crate::nn::{IrrepInfo, IrrepTable, IsoLayout, RegularBasis};
use crate::real::Real;

/// A group acting on the state, with everything precomputed.
#[derive(Clone, Debug)]
pub struct StateSymmetry {
    group: Group,
    rep: Representation,
    decomposition: IsotypicDecomposition,
    irreps: Arc<IrrepTable>,
    layout: IsoLayout,
    to_model: Vec<f64>,
    regular_q: Vec<f64>,
    regular_mults: Vec<usize>,
}

/// Entries of `m` with magnitude above rounding, as `(row, col, value)`.
fn sparse(m: &nalgebra::DMatrix<f64>) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            let v = m[(i, j)];
            if v.abs() > 1e-12 {
                out.push((i, j, v));
            }
        }
    }
    out
}

impl StateSymmetry {
    /// Decomposes `rep` (the group's action on the state in dataset coordinates).
    pub fn new(rep: &Representation) -> dha_harmonics::Result<StateSymmetry> {
        let group = rep.group().clone();
        let irreps = Arc::new(IrrepTable {
            irreps: group
                .irreps()?
                .iter()
                .map(|ir| IrrepInfo {
                    id: ir.id().to_owned(),
                    dim: ir.dim(),
                    endomorphisms: ir.endomorphism_basis().iter().map(sparse).collect(),
                })
                .collect(),
        });
        let decomposition = IsotypicDecomposition::new(rep)?;
        let mults = decomposition.multiplicities().to_vec();
        let layout = IsoLayout::new(irreps.clone(), &mults);
        let perm = layout.permutation_from_copy_major(&mults, 1);
        let d = rep.dim();
        let q = decomposition.q();
        // M[perm[r], :] = Q[:, r]^T, column-major.
        let mut to_model = vec![0.0; d * d];
        for r in 0..d {
            for c in 0..d {
                to_model[c * d + perm[r]] = q[(c, r)];
            }
        }
        let regular = IsotypicDecomposition::new(&Representation::regular(&group)?)?;
        let regular_q = regular.q().as_slice().to_vec();
        let regular_mults = regular.multiplicities().to_vec();
        Ok(StateSymmetry { group, rep: rep.clone(), decomposition, irreps, layout, to_model, regular_q, regular_mults })
    }

    pub fn group(&self) -> &Group {
        &self.group
    }

    /// `|G|`.
    pub fn order(&self) -> usize {
        self.group.order()
    }

    /// The representation on the state, dataset coordinates.
    pub fn representation(&self) -> &Representation {
        &self.rep
    }

    pub fn decomposition(&self) -> &IsotypicDecomposition {
        &self.decomposition
    }

    pub fn irreps(&self) -> &Arc<IrrepTable> {
        &self.irreps
    }

    /// The state in model coordinates.
    pub fn state_layout(&self) -> &IsoLayout {
        &self.layout
    }

    /// `M` (`|X| x |X|`, column-major, orthogonal): model coordinates = `M` dataset coordinates.
    pub fn to_model(&self) -> &[f64] {
        &self.to_model
    }

    /// The layout of `copies` copies of the regular representation.
    pub fn regular_layout(&self, copies: usize) -> IsoLayout {
        IsoLayout::new(self.irreps.clone(), &self.regular_mults).repeated(copies)
    }

    /// The change of basis for `copies` copies of the regular representation.
    pub fn regular_basis<T: Real>(&self, copies: usize) -> RegularBasis<T> {
        let layout = self.regular_layout(copies);
        let perm = layout.permutation_from_copy_major(&self.regular_mults, copies);
        RegularBasis::new(self.order(), copies, &self.regular_q, perm)
    }

    /// `rho(g)` on a space in `layout` (a layout of this group), as a dense column-major matrix:
    /// on each isotypic block, `I_M (x) psi_k(g)` in component-major order.
    pub fn action_in_layout(&self, layout: &IsoLayout, g: usize) -> Vec<f64> {
        let d = layout.dim();
        let irreps = self.group.irreps().expect("the group has irreps: checked in new");
        let mut m = vec![0.0; d * d];
        for b in layout.blocks() {
            let psi = irreps[b.irrep].matrix(g);
            for a in 0..b.mult {
                for i in 0..b.irrep_dim {
                    for j in 0..b.irrep_dim {
                        m[b.row(a, j) * d + b.row(a, i)] = psi[(i, j)];
                    }
                }
            }
        }
        m
    }

    /// `rho(g)` on `copies` copies of the regular representation in the group-element basis
    /// (a permutation matrix), column-major.
    pub fn regular_action(&self, copies: usize, g: usize) -> Vec<f64> {
        let n = self.order();
        let d = n * copies;
        let mut m = vec![0.0; d * d];
        for c in 0..copies {
            for h in 0..n {
                m[(c * n + h) * d + c * n + self.group.compose(g, h)] = 1.0;
            }
        }
        m
    }

    /// The label of irrep `k`.
    pub fn irrep_id(&self, k: usize) -> &str {
        &self.irreps.irreps[k].id
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dha_harmonics::Robot;

    fn matmul(a: &[f64], b: &[f64], n: usize) -> Vec<f64> {
        let mut c = vec![0.0; n * n];
        for j in 0..n {
            for k in 0..n {
                let bkj = b[j * n + k];
                for i in 0..n {
                    c[j * n + i] += a[k * n + i] * bkj;
                }
            }
        }
        c
    }

    fn transpose(a: &[f64], n: usize) -> Vec<f64> {
        let mut t = vec![0.0; n * n];
        for j in 0..n {
            for i in 0..n {
                t[i * n + j] = a[j * n + i];
            }
        }
        t
    }

    /// `M rho(g) M^T` is the block action in the layout, for every g.
    fn check_state(sym: &StateSymmetry) {
        let d = sym.representation().dim();
        let m = sym.to_model();
        let mt = transpose(m, d);
        for g in sym.group().elements() {
            let rho = sym.representation().matrix(g).as_slice().to_vec();
            let conj = matmul(&matmul(m, &rho, d), &mt, d);
            let block = sym.action_in_layout(sym.state_layout(), g);
            let err = conj.iter().zip(&block).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(err < 1e-10, "{}: element {g}: {err}", sym.group().name());
        }
    }

    #[test]
    fn mini_cheetah_state_in_model_coordinates() {
        let robot = Robot::builtin("mini_cheetah").unwrap();
        for label in ["K4xC2", "K4", "C2"] {
            check_state(&StateSymmetry::new(robot.representation(label).unwrap()).unwrap());
        }
    }

    #[test]
    fn regular_basis_diagonalises_the_regular_action() {
        for name in ["C5", "C10", "K4xC2", "D4"] {
            let group = Group::parse(name).unwrap();
            let sym = StateSymmetry::new(&Representation::regular(&group).unwrap()).unwrap();
            check_state(&sym);
            // to_iso(rho_reg(g) x) = block(g) to_iso(x) for two copies.
            let copies = 2;
            let basis = sym.regular_basis::<f64>(copies);
            let layout = sym.regular_layout(copies);
            let d = layout.dim();
            let x: Vec<f64> = (0..d).map(|i| ((i * 7919) % 13) as f64 - 6.0).collect();
            for g in group.elements() {
                let p = sym.regular_action(copies, g);
                let gx: Vec<f64> = (0..d).map(|i| (0..d).map(|j| p[j * d + i] * x[j]).sum()).collect();
                let mut a = vec![0.0; d];
                basis.to_iso(&gx, &mut a, 1);
                let mut iso = vec![0.0; d];
                basis.to_iso(&x, &mut iso, 1);
                let blk = sym.action_in_layout(&layout, g);
                let b: Vec<f64> = (0..d).map(|i| (0..d).map(|j| blk[j * d + i] * iso[j]).sum()).collect();
                let err = a.iter().zip(&b).map(|(u, v)| (u - v).abs()).fold(0.0, f64::max);
                assert!(err < 1e-10, "{name} g={g}: {err}");
            }
        }
    }
}
