//! Equivariant linear maps `Hom_G(rho_in, rho_out)`: matrices `W` (`D_out x D_in`) with
//! `rho_out(g) W = W rho_in(g)` for every `g`.
//!
//! # Parameterisation
//! With isotypic decompositions `Q_in`, `Q_out` (see [`crate::isotypic`]), Schur's lemma gives
//!
//! ```text
//! W = Q_out B Q_in^T,    B = (+)_k sum_{s=1..S_k} Theta_{k,s} (x) E_{k,s}
//! ```
//!
//! where `k` runs over the irreps present in both representations (the [`HomBlock`]s, in irrep
//! order), `Theta_{k,s}` is `m_out,k x m_in,k`, and `E_{k,s}` is the endomorphism basis of irrep
//! `k` ([`crate::Irrep::endomorphism_basis`]: `I` for real type; `I, J` for complex type; four
//! matrices for quaternionic type). Block `k` of `B` maps the input isotypic coordinates
//! `offset_in .. offset_in + m_in d` to the output coordinates `offset_out .. offset_out + m_out d`;
//! its `(i, j)` sub-block of size `d x d` (output copy `i`, input copy `j`) is
//! `sum_s Theta_{k,s}[i, j] E_{k,s}`. All other entries of `B` are zero.
//!
//! The parameter vector `theta` concatenates, block by block, `Theta_{k,1}, .., Theta_{k,S_k}`,
//! each in row-major order:
//!
//! ```text
//! theta[param_offset_k + s m_out m_in + i m_in + j] = Theta_{k,s}[i, j]    (s counted from 0)
//! ```
//!
//! so the space has dimension `sum_k m_out,k m_in,k S_k`. The basis matrices (one per parameter)
//! are mutually orthogonal in the Frobenius inner product, each with squared norm `d_k`. Hence:
//! - the adjoint of `theta -> W` (the gradient of a loss with respect to `theta`, given its
//!   gradient `G` with respect to `W`) is `theta_p = <G, W_p>` ([`HomSpace::adjoint`]);
//! - the orthogonal projection of any `M` onto the space has coordinates `<M, W_p> / d_k`
//!   ([`HomSpace::coordinates`]) and equals the group average
//!   `(1/|G|) sum_g rho_out(g) M rho_in(g)^T` ([`HomSpace::project`]).
//!
//! Equivariant biases live in the output's invariant subspace,
//! [`crate::IsotypicDecomposition::invariant_basis`].

use nalgebra::DMatrix;

use crate::error::{HarmonicsError, Result};
use crate::group::Group;
use crate::irreps::IrrepType;
use crate::isotypic::IsotypicDecomposition;

/// The layout of one irrep's block of an equivariant map (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HomBlock {
    irrep: usize,
    irrep_dim: usize,
    kind: IrrepType,
    multiplicity_in: usize,
    multiplicity_out: usize,
    offset_in: usize,
    offset_out: usize,
    param_offset: usize,
}

impl HomBlock {
    /// Index of the irrep in [`Group::irreps`].
    pub fn irrep(&self) -> usize {
        self.irrep
    }

    /// `d_k`.
    pub fn irrep_dim(&self) -> usize {
        self.irrep_dim
    }

    /// The irrep's type; `S_k = kind.endomorphism_dim()` matrices `Theta_{k,s}`.
    pub fn kind(&self) -> IrrepType {
        self.kind
    }

    /// `m_in,k`: copies of the irrep in the input.
    pub fn multiplicity_in(&self) -> usize {
        self.multiplicity_in
    }

    /// `m_out,k`: copies of the irrep in the output.
    pub fn multiplicity_out(&self) -> usize {
        self.multiplicity_out
    }

    /// First input isotypic coordinate of the block.
    pub fn offset_in(&self) -> usize {
        self.offset_in
    }

    /// First output isotypic coordinate of the block.
    pub fn offset_out(&self) -> usize {
        self.offset_out
    }

    /// Index of `Theta_{k,1}[0, 0]` in the parameter vector.
    pub fn param_offset(&self) -> usize {
        self.param_offset
    }

    /// `m_out,k m_in,k S_k`.
    pub fn num_params(&self) -> usize {
        self.multiplicity_out * self.multiplicity_in * self.kind.endomorphism_dim()
    }
}

/// A basis of `Hom_G(rho_in, rho_out)` with the maps between parameters and matrices.
#[derive(Clone, Debug)]
pub struct HomSpace {
    group: Group,
    q_in: DMatrix<f64>,
    q_out: DMatrix<f64>,
    blocks: Vec<HomBlock>,
    /// `endomorphisms[b]` = the endomorphism basis of block `b`'s irrep.
    endomorphisms: Vec<Vec<DMatrix<f64>>>,
    num_params: usize,
}

impl HomSpace {
    /// The equivariant maps from `input`'s representation to `output`'s (both of the same group).
    pub fn new(input: &IsotypicDecomposition, output: &IsotypicDecomposition) -> Result<HomSpace> {
        let group = input.representation().group();
        let other = output.representation().group();
        if group != other {
            return Err(HarmonicsError::GroupMismatch(group.name().into(), other.name().into()));
        }
        let irreps = input.irreps();
        let mut blocks = Vec::new();
        let mut endomorphisms = Vec::new();
        let mut param_offset = 0;
        for si in input.subspaces() {
            let Some(so) = output.subspaces().iter().find(|so| so.irrep() == si.irrep()) else {
                continue;
            };
            let irrep = &irreps[si.irrep()];
            let block = HomBlock {
                irrep: si.irrep(),
                irrep_dim: si.irrep_dim(),
                kind: irrep.kind(),
                multiplicity_in: si.multiplicity(),
                multiplicity_out: so.multiplicity(),
                offset_in: si.offset(),
                offset_out: so.offset(),
                param_offset,
            };
            param_offset += block.num_params();
            blocks.push(block);
            endomorphisms.push(irrep.endomorphism_basis().to_vec());
        }
        Ok(HomSpace {
            group: group.clone(),
            q_in: input.q().clone(),
            q_out: output.q().clone(),
            blocks,
            endomorphisms,
            num_params: param_offset,
        })
    }

    /// The group.
    pub fn group(&self) -> &Group {
        &self.group
    }

    /// `D_in`.
    pub fn dim_in(&self) -> usize {
        self.q_in.nrows()
    }

    /// `D_out`.
    pub fn dim_out(&self) -> usize {
        self.q_out.nrows()
    }

    /// The dimension of the space, `sum_k m_out,k m_in,k S_k`: the length of parameter vectors.
    pub fn num_params(&self) -> usize {
        self.num_params
    }

    /// The blocks, in irrep order.
    pub fn blocks(&self) -> &[HomBlock] {
        &self.blocks
    }

    /// `Q_in`, the input's isotypic basis.
    pub fn q_in(&self) -> &DMatrix<f64> {
        &self.q_in
    }

    /// `Q_out`, the output's isotypic basis.
    pub fn q_out(&self) -> &DMatrix<f64> {
        &self.q_out
    }

    /// `B = Q_out^T W Q_in` for parameters `theta`: the map in isotypic coordinates.
    pub fn isotypic_matrix(&self, theta: &[f64]) -> Result<DMatrix<f64>> {
        self.check_params(theta)?;
        Ok(self.block_matrix(theta))
    }

    /// `B` for a parameter vector of the right length.
    fn block_matrix(&self, theta: &[f64]) -> DMatrix<f64> {
        let mut b = DMatrix::zeros(self.dim_out(), self.dim_in());
        for (block, endo) in self.blocks.iter().zip(&self.endomorphisms) {
            let (d, mi, mo) = (block.irrep_dim, block.multiplicity_in, block.multiplicity_out);
            for (s, e) in endo.iter().enumerate() {
                let theta_s = &theta[block.param_offset + s * mo * mi..][..mo * mi];
                for i in 0..mo {
                    for j in 0..mi {
                        let t = theta_s[i * mi + j];
                        if t != 0.0 {
                            let mut sub = b.view_mut((block.offset_out + i * d, block.offset_in + j * d), (d, d));
                            sub.zip_apply(e, |x, y| *x += t * y);
                        }
                    }
                }
            }
        }
        b
    }

    /// `W = Q_out B Q_in^T` for parameters `theta`.
    pub fn matrix(&self, theta: &[f64]) -> Result<DMatrix<f64>> {
        Ok(&self.q_out * self.isotypic_matrix(theta)? * self.q_in.transpose())
    }

    /// The adjoint of [`Self::isotypic_matrix`]: `theta_p = <G, B_p>` for a `D_out x D_in`
    /// matrix `G` in isotypic coordinates (the gradient with respect to `theta` of a loss whose
    /// gradient with respect to `B` is `G`).
    pub fn isotypic_adjoint(&self, g: &DMatrix<f64>) -> Result<Vec<f64>> {
        self.check_matrix(g)?;
        let mut theta = vec![0.0; self.num_params];
        for (block, endo) in self.blocks.iter().zip(&self.endomorphisms) {
            let (d, mi, mo) = (block.irrep_dim, block.multiplicity_in, block.multiplicity_out);
            for (s, e) in endo.iter().enumerate() {
                for i in 0..mo {
                    for j in 0..mi {
                        let sub = g.view((block.offset_out + i * d, block.offset_in + j * d), (d, d));
                        theta[block.param_offset + s * mo * mi + i * mi + j] = sub.dot(e);
                    }
                }
            }
        }
        Ok(theta)
    }

    /// The adjoint of [`Self::matrix`]: `theta_p = <G, W_p>`, the gradient with respect to
    /// `theta` of a loss whose gradient with respect to `W` is `G` (`D_out x D_in`).
    pub fn adjoint(&self, g: &DMatrix<f64>) -> Result<Vec<f64>> {
        self.check_matrix(g)?;
        self.isotypic_adjoint(&(self.q_out.transpose() * g * &self.q_in))
    }

    /// The parameters of the orthogonal projection of `m` (`D_out x D_in`) onto the space.
    pub fn coordinates(&self, m: &DMatrix<f64>) -> Result<Vec<f64>> {
        let mut theta = self.adjoint(m)?;
        for block in &self.blocks {
            let d = block.irrep_dim as f64;
            for t in &mut theta[block.param_offset..][..block.num_params()] {
                *t /= d;
            }
        }
        Ok(theta)
    }

    /// The orthogonal projection of `m` onto the space; equal to the group average
    /// `(1/|G|) sum_g rho_out(g) m rho_in(g)^T`.
    pub fn project(&self, m: &DMatrix<f64>) -> Result<DMatrix<f64>> {
        self.matrix(&self.coordinates(m)?)
    }

    /// The basis `W_p` (one matrix per parameter, in parameter order).
    pub fn basis(&self) -> Vec<DMatrix<f64>> {
        (0..self.num_params)
            .map(|p| {
                let mut theta = vec![0.0; self.num_params];
                theta[p] = 1.0;
                &self.q_out * self.block_matrix(&theta) * self.q_in.transpose()
            })
            .collect()
    }

    /// The parameters with `Theta_{k,1} = I` and all other `Theta_{k,s} = 0`, for which
    /// `W = Q_out Q_in^T` (the identity when input and output are the same decomposition).
    /// Fails unless every irrep occurs equally often in the input and the output.
    pub fn identity_params(&self) -> Result<Vec<f64>> {
        let covered: usize = self.blocks.iter().map(|b| b.multiplicity_in * b.irrep_dim).sum();
        let square = self.blocks.iter().all(|b| b.multiplicity_in == b.multiplicity_out);
        if !square || covered != self.dim_in() || self.dim_in() != self.dim_out() {
            return Err(HarmonicsError::Shape(
                "identity parameters need the same multiplicity of every irrep in input and output".into(),
            ));
        }
        let mut theta = vec![0.0; self.num_params];
        for b in &self.blocks {
            for i in 0..b.multiplicity_in {
                theta[b.param_offset + i * b.multiplicity_in + i] = 1.0;
            }
        }
        Ok(theta)
    }

    fn check_params(&self, theta: &[f64]) -> Result<()> {
        if theta.len() != self.num_params {
            return Err(HarmonicsError::ParameterLength { got: theta.len(), expected: self.num_params });
        }
        Ok(())
    }

    fn check_matrix(&self, m: &DMatrix<f64>) -> Result<()> {
        if m.shape() != (self.dim_out(), self.dim_in()) {
            return Err(HarmonicsError::Shape(format!(
                "matrix is {}x{}, maps of this space are {}x{}",
                m.nrows(),
                m.ncols(),
                self.dim_out(),
                self.dim_in()
            )));
        }
        Ok(())
    }
}
