//! Equivariant linear maps computed in the isotypic basis, where they are block-diagonal.
//!
//! Between two spaces in [`IsoLayout`]s of the same group, an equivariant map is, per irrep `k`
//! present in both, `W_k = sum_s Theta_{k,s} (x) Psi_{k,s}` with `Theta_{k,s}` of size
//! `M_out x M_in` and `Psi_{k,s}` the irrep's endomorphism basis (Schur's lemma). In the
//! component-major layout this is, for every output component `i`,
//!
//! ```text
//! Y_{k,i} = sum_s sum_j Psi_{k,s}[i, j] Theta_{k,s} X_{k,j}        (X_{k,j}: M_in x N rows)
//! ```
//!
//! so a batch of `N` samples costs `sum_k M_out M_in d_k S_k N` multiply-adds in a few matrix
//! products (`Theta_1 (x) I + Theta_2 (x) J` is a complex product done as four real ones). A
//! dense layer is the trivial-group case: one block, `Y = Theta X`. The bias lives only on the
//! trivial isotypic subspace (every row for a dense layer).

use faer::{Accum, Par};
use rand::Rng;

use super::layout::IsoLayout;
use super::mat::{gemm, mat, mat_mut, rows, rows_mut};
use crate::real::Real;

/// One irrep block of an equivariant map.
#[derive(Clone, Debug)]
struct LinBlock {
    d: usize,
    m_out: usize,
    m_in: usize,
    off_out: usize,
    off_in: usize,
    /// Parameter offset of `Theta_s` (`m_out x m_in`, column-major), per endomorphism `s`.
    thetas: Vec<usize>,
    /// Per output component `i`: the `(s, j, Psi_s[i, j])` with a nonzero entry.
    by_out: Vec<Vec<(usize, usize, f64)>>,
    /// Per input component `j`: the `(s, i, Psi_s[i, j])` with a nonzero entry.
    by_in: Vec<Vec<(usize, usize, f64)>>,
    /// Which `s` is the identity (for identity initialisation).
    identity: Option<usize>,
}

/// An equivariant linear map (with optional bias on the trivial subspace) between two
/// [`IsoLayout`]s, its parameters at `offset .. offset + len` of the model's parameter vector.
#[derive(Clone, Debug)]
pub struct IsoLinear {
    dim_in: usize,
    dim_out: usize,
    blocks: Vec<LinBlock>,
    /// `(first row, rows, parameter offset)` of the bias.
    bias: Option<(usize, usize, usize)>,
    /// Input rows of irreps absent from the output: they get zero gradient.
    dead_in: Vec<(usize, usize)>,
    offset: usize,
    len: usize,
}

impl IsoLinear {
    /// The map from `input` to `output` (layouts of the same group), with parameters starting at
    /// `offset`. `bias` adds a bias on the trivial isotypic subspace of the output.
    pub fn new(input: &IsoLayout, output: &IsoLayout, bias: bool, offset: usize) -> IsoLinear {
        assert!(
            std::sync::Arc::ptr_eq(input.irreps(), output.irreps()) || input.irreps() == output.irreps(),
            "layouts of different groups"
        );
        let table = input.irreps();
        let mut blocks = Vec::new();
        let mut next = offset;
        for ob in output.blocks() {
            let info = &table.irreps[ob.irrep];
            let ib = input.block(ob.irrep);
            let m_in = ib.map_or(0, |b| b.mult);
            let d = ob.irrep_dim;
            let mut thetas = Vec::new();
            let mut by_out = vec![Vec::new(); d];
            let mut by_in = vec![Vec::new(); d];
            if m_in > 0 {
                for (s, e) in info.endomorphisms.iter().enumerate() {
                    thetas.push(next);
                    next += ob.mult * m_in;
                    for &(i, j, v) in e {
                        if v != 0.0 {
                            by_out[i].push((s, j, v));
                            by_in[j].push((s, i, v));
                        }
                    }
                }
            }
            blocks.push(LinBlock {
                d,
                m_out: ob.mult,
                m_in,
                off_out: ob.offset,
                off_in: ib.map_or(0, |b| b.offset),
                thetas,
                by_out,
                by_in,
                identity: info.identity_index(),
            });
        }
        let bias = if bias {
            let r = output.trivial_rows();
            if r.is_empty() {
                None
            } else {
                let b = (r.start, r.len(), next);
                next += r.len();
                Some(b)
            }
        } else {
            None
        };
        let dead_in = input
            .blocks()
            .iter()
            .filter(|ib| output.block(ib.irrep).is_none())
            .map(|ib| (ib.offset, ib.dim()))
            .collect();
        IsoLinear { dim_in: input.dim(), dim_out: output.dim(), blocks, bias, dead_in, offset, len: next - offset }
    }

    pub fn dim_in(&self) -> usize {
        self.dim_in
    }

    pub fn dim_out(&self) -> usize {
        self.dim_out
    }

    /// Parameters of this map: `offset .. offset + len`.
    pub fn param_range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len
    }

    /// Multiply-adds per sample of the forward product (`sum_k M_out M_in d_k S_k`).
    pub fn macs_per_sample(&self) -> usize {
        self.blocks.iter().map(|b| b.m_out * b.m_in * b.by_out.iter().map(Vec::len).sum::<usize>()).sum()
    }

    /// Random initialisation: every `Theta_s` entry uniform in `+-1/sqrt(S M_in)` (the fan-in
    /// of one output coordinate; PyTorch's default for a dense layer), the bias uniform in
    /// `+-1/sqrt(dim_in)`.
    pub fn init_random<T: Real>(&self, params: &mut [T], rng: &mut impl Rng) {
        for b in &self.blocks {
            if b.m_in == 0 {
                continue;
            }
            let bound = 1.0 / ((b.thetas.len() * b.m_in) as f64).sqrt();
            for &off in &b.thetas {
                for p in &mut params[off..off + b.m_out * b.m_in] {
                    *p = T::of(rng.random_range(-bound..bound));
                }
            }
        }
        if let Some((_, len, off)) = self.bias {
            let bound = 1.0 / (self.dim_in.max(1) as f64).sqrt();
            for p in &mut params[off..off + len] {
                *p = T::of(rng.random_range(-bound..bound));
            }
        }
    }

    /// The identity map with zero bias (input and output layouts must be equal).
    pub fn init_identity<T: Real>(&self, params: &mut [T]) {
        assert_eq!(self.dim_in, self.dim_out);
        for p in &mut params[self.param_range()] {
            *p = T::ZERO;
        }
        for b in &self.blocks {
            assert_eq!(b.m_in, b.m_out, "identity needs equal layouts");
            let s = b.identity.expect("an endomorphism basis contains the identity");
            for a in 0..b.m_out {
                params[b.thetas[s] + a * b.m_out + a] = T::ONE;
            }
        }
    }

    /// `y = W x + bias` for `n` samples: `x` is `dim_in x n`, `y` is `dim_out x n` (column-major).
    pub fn forward<T: Real>(&self, params: &[T], x: &[T], y: &mut [T], n: usize, par: Par) {
        let (di, dout) = (self.dim_in, self.dim_out);
        for b in &self.blocks {
            for i in 0..b.d {
                let mut yi = rows_mut(y, dout, b.off_out + i * b.m_out, b.m_out, n);
                let mut accum = Accum::Replace;
                for &(s, j, v) in &b.by_out[i] {
                    let theta = mat(&params[b.thetas[s]..], b.m_out, b.m_in);
                    let xj = rows(x, di, b.off_in + j * b.m_in, b.m_in, n);
                    gemm(yi.as_mut(), accum, theta, xj, T::of(v), par);
                    accum = Accum::Add;
                }
                if accum == Accum::Replace {
                    yi.fill(T::ZERO);
                }
            }
        }
        if let Some((r0, len, off)) = self.bias {
            let bias = &params[off..off + len];
            for col in y[..dout * n].chunks_exact_mut(dout) {
                for (o, &bv) in col[r0..r0 + len].iter_mut().zip(bias) {
                    *o += bv;
                }
            }
        }
    }

    /// Accumulates the parameter gradients of `L` into `grads` given `dy = dL/dy` and the input
    /// `x` of the forward pass, and writes (`Accum::Replace`) or adds (`Accum::Add`) `dL/dx`
    /// into `dx` when asked.
    pub fn backward<T: Real>(
        &self,
        params: &[T],
        grads: &mut [T],
        x: &[T],
        dy: &[T],
        dx: Option<(&mut [T], Accum)>,
        n: usize,
        par: Par,
    ) {
        let (di, dout) = (self.dim_in, self.dim_out);
        for b in &self.blocks {
            if b.m_in == 0 {
                continue;
            }
            for i in 0..b.d {
                let dyi = rows(dy, dout, b.off_out + i * b.m_out, b.m_out, n);
                for &(s, j, v) in &b.by_out[i] {
                    let xj = rows(x, di, b.off_in + j * b.m_in, b.m_in, n);
                    let dtheta = mat_mut(&mut grads[b.thetas[s]..], b.m_out, b.m_in);
                    gemm(dtheta, Accum::Add, dyi, xj.transpose(), T::of(v), par);
                }
            }
        }
        if let Some((r0, len, off)) = self.bias {
            let db = &mut grads[off..off + len];
            for col in dy[..dout * n].chunks_exact(dout) {
                for (g, &v) in db.iter_mut().zip(&col[r0..r0 + len]) {
                    *g += v;
                }
            }
        }
        let Some((dx, mode)) = dx else { return };
        for b in &self.blocks {
            if b.m_in == 0 {
                continue;
            }
            for j in 0..b.d {
                let mut dxj = rows_mut(dx, di, b.off_in + j * b.m_in, b.m_in, n);
                let mut accum = mode;
                for &(s, i, v) in &b.by_in[j] {
                    let theta = mat(&params[b.thetas[s]..], b.m_out, b.m_in);
                    let dyi = rows(dy, dout, b.off_out + i * b.m_out, b.m_out, n);
                    gemm(dxj.as_mut(), accum, theta.transpose(), dyi, T::of(v), par);
                    accum = Accum::Add;
                }
                if accum == Accum::Replace {
                    dxj.fill(T::ZERO);
                }
            }
        }
        if mode == Accum::Replace {
            for &(r0, len) in &self.dead_in {
                rows_mut(dx, di, r0, len, n).fill(T::ZERO);
            }
        }
    }

    /// The map as a dense `dim_out x dim_in` column-major matrix in the layouts' coordinates.
    pub fn dense_matrix<T: Real>(&self, params: &[T]) -> Vec<f64> {
        let (di, dout) = (self.dim_in, self.dim_out);
        let mut w = vec![0.0; dout * di];
        for b in &self.blocks {
            for i in 0..b.d {
                for &(s, j, v) in &b.by_out[i] {
                    let theta = &params[b.thetas[s]..b.thetas[s] + b.m_out * b.m_in];
                    for bb in 0..b.m_in {
                        for a in 0..b.m_out {
                            let r = b.off_out + i * b.m_out + a;
                            let c = b.off_in + j * b.m_in + bb;
                            w[c * dout + r] += v * theta[bb * b.m_out + a].f64();
                        }
                    }
                }
            }
        }
        w
    }

    /// The bias as a `dim_out` vector (zero off the trivial subspace).
    pub fn bias_vector<T: Real>(&self, params: &[T]) -> Vec<f64> {
        let mut out = vec![0.0; self.dim_out];
        if let Some((r0, len, off)) = self.bias {
            for (o, p) in out[r0..r0 + len].iter_mut().zip(&params[off..off + len]) {
                *o = p.f64();
            }
        }
        out
    }
}
