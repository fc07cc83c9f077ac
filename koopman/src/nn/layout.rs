//! How a feature space is laid out in its isotypic basis.
//!
//! A space that carries a representation of a finite group decomposes into isotypic subspaces:
//! for each irrep `k` present, `M_k` copies of the `d_k`-dimensional irrep. We store the
//! coordinates of subspace `k` *component-major*: coordinate `i` (0..d_k) of copy `a` (0..M_k) is
//! row `offset_k + i M_k + a`. Then "component `i` of every copy" is a contiguous block of `M_k`
//! rows, so an equivariant map `sum_s Theta_s (x) Psi_s` acts on a batch of samples (columns)
//! through a few `M_out x M_in` matrix products per irrep instead of one dense product (see
//! [`super::IsoLinear`]). This differs from the copy-major order of
//! `dha_harmonics::IsotypicDecomposition` (`offset + a d_k + i`); [`IsoLayout::permutation_from_copy_major`]
//! converts.
//!
//! A model without symmetry is the special case of the trivial group: one irrep of dimension 1
//! with `M = dim` copies ([`IsoLayout::plain`]), and its equivariant maps are all dense maps.

use std::sync::Arc;

/// One irrep of the symmetry group, as the layers need it.
#[derive(Clone, Debug, PartialEq)]
pub struct IrrepInfo {
    /// Stable id, e.g. `"C5:1"`; `"all"` for the trivial group of a model without symmetry.
    pub id: String,
    /// `d_k`.
    pub dim: usize,
    /// An orthogonal basis `Psi_s` of the irrep's endomorphisms (`[I]` for real type, `[I, J]`
    /// for complex type), each stored sparsely as `(row, col, value)` entries.
    pub endomorphisms: Vec<Vec<(usize, usize, f64)>>,
}

impl IrrepInfo {
    /// `S_k`, the dimension of the endomorphism algebra.
    pub fn endomorphism_dim(&self) -> usize {
        self.endomorphisms.len()
    }

    /// Index of the endomorphism that is the identity.
    pub fn identity_index(&self) -> Option<usize> {
        self.endomorphisms.iter().position(|e| {
            let mut dense = vec![0.0; self.dim * self.dim];
            for &(i, j, v) in e {
                dense[i * self.dim + j] += v;
            }
            (0..self.dim).all(|i| (0..self.dim).all(|j| dense[i * self.dim + j] == if i == j { 1.0 } else { 0.0 }))
        })
    }
}

/// The irreps of a group, trivial irrep first.
#[derive(Clone, Debug, PartialEq)]
pub struct IrrepTable {
    pub irreps: Vec<IrrepInfo>,
}

impl IrrepTable {
    /// The trivial group: one 1-dimensional irrep labelled `"all"`.
    pub fn trivial() -> Arc<IrrepTable> {
        Arc::new(IrrepTable {
            irreps: vec![IrrepInfo { id: "all".to_owned(), dim: 1, endomorphisms: vec![vec![(0, 0, 1.0)]] }],
        })
    }
}

/// One isotypic subspace in a layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IsoBlock {
    /// Index into the [`IrrepTable`] (0 = trivial).
    pub irrep: usize,
    /// `d_k`.
    pub irrep_dim: usize,
    /// `M_k >= 1`.
    pub mult: usize,
    /// First row of the subspace.
    pub offset: usize,
}

impl IsoBlock {
    pub fn dim(&self) -> usize {
        self.irrep_dim * self.mult
    }

    /// Row of component `i` of copy `a`.
    pub fn row(&self, a: usize, i: usize) -> usize {
        self.offset + i * self.mult + a
    }
}

/// The isotypic layout of a feature space (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct IsoLayout {
    irreps: Arc<IrrepTable>,
    blocks: Vec<IsoBlock>,
    dim: usize,
}

impl IsoLayout {
    /// A layout with `mults[k]` copies of irrep `k` (zero for absent irreps), in irrep order.
    pub fn new(irreps: Arc<IrrepTable>, mults: &[usize]) -> IsoLayout {
        assert_eq!(mults.len(), irreps.irreps.len(), "one multiplicity per irrep");
        let mut blocks = Vec::new();
        let mut offset = 0;
        for (k, &m) in mults.iter().enumerate() {
            if m == 0 {
                continue;
            }
            let d = irreps.irreps[k].dim;
            blocks.push(IsoBlock { irrep: k, irrep_dim: d, mult: m, offset });
            offset += d * m;
        }
        IsoLayout { irreps, blocks, dim: offset }
    }

    /// A space without symmetry: `dim` copies of the trivial irrep of the trivial group.
    pub fn plain(dim: usize) -> IsoLayout {
        IsoLayout::new(IrrepTable::trivial(), &[dim])
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn irreps(&self) -> &Arc<IrrepTable> {
        &self.irreps
    }

    pub fn blocks(&self) -> &[IsoBlock] {
        &self.blocks
    }

    /// The block of irrep `k`, if present.
    pub fn block(&self, irrep: usize) -> Option<&IsoBlock> {
        self.blocks.iter().find(|b| b.irrep == irrep)
    }

    /// `M_k` for every irrep of the table (zero when absent).
    pub fn mults(&self) -> Vec<usize> {
        let mut m = vec![0; self.irreps.irreps.len()];
        for b in &self.blocks {
            m[b.irrep] = b.mult;
        }
        m
    }

    /// `copies` copies of this layout, as one layout (multiplicities scale).
    pub fn repeated(&self, copies: usize) -> IsoLayout {
        let m: Vec<usize> = self.mults().iter().map(|m| m * copies).collect();
        IsoLayout::new(self.irreps.clone(), &m)
    }

    /// Rows of the trivial isotypic subspace (where biases live).
    pub fn trivial_rows(&self) -> std::ops::Range<usize> {
        match self.block(0) {
            Some(b) => b.offset..b.offset + b.dim(),
            None => 0..0,
        }
    }

    /// `perm[r]` = the row of this layout holding coordinate `r` of the copy-major order of
    /// `copies` stacked copies of a space whose copy-major layout has, per irrep block (in
    /// irrep order), `sub_mults[k]` copies: coordinate `r = c D + off_k + a d_k + i` of copy `c`
    /// (D = dimension of one copy) goes to row `offset_k + i M_k + c m_k + a`, `M_k = copies m_k`.
    /// With `copies = 1` this is the reordering from `dha_harmonics` coordinates to ours.
    pub fn permutation_from_copy_major(&self, sub_mults: &[usize], copies: usize) -> Vec<usize> {
        let one: usize = sub_mults.iter().enumerate().map(|(k, m)| m * self.irreps.irreps[k].dim).sum();
        assert_eq!(one * copies, self.dim, "layout does not match the stacked copies");
        let mut perm = vec![0; self.dim];
        for c in 0..copies {
            let mut off = 0;
            for (k, &m) in sub_mults.iter().enumerate() {
                if m == 0 {
                    continue;
                }
                let d = self.irreps.irreps[k].dim;
                let blk = self.block(k).expect("irrep present in the stacked copies");
                assert_eq!(blk.mult, m * copies);
                for a in 0..m {
                    for i in 0..d {
                        perm[c * one + off + a * d + i] = blk.row(c * m + a, i);
                    }
                }
                off += m * d;
            }
        }
        perm
    }
}
