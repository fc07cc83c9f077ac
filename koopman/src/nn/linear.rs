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
//! so a batch of `N` samples costs `sum_k M_out M_in d_k S_k N` multiply-adds. How the products
//! are issued, per block (all on feature-major batches, so every product is tall in samples):
//! - real type (`Psi = {I}`): `d_k` products `Theta X_{k,i}`, `Theta` read in place;
//! - complex type (`Theta_1 (x) I + Theta_2 (x) J`, and quaternionic type): the real form of the
//!   block, `[[Theta_1, -Theta_2], [Theta_2, Theta_1]]` in component-major order, has no
//!   structural zero, so it is expanded once per parameter update ([`IsoLinear::expand`]) and
//!   the block is ONE `2M_out x 2M_in` product over the contiguous rows `[X_0; X_1]`: the same
//!   multiply-adds as four `M x M` products in one call with a larger inner dimension; its
//!   weight gradient is one product too, folded back into `Theta_1`, `Theta_2`;
//! - other endomorphism patterns: one product per nonzero `Psi_s[i, j]`.
//!
//! A dense layer is the trivial-group case: one block, `Y = Theta X`. The bias lives only on the
//! trivial isotypic subspace (every row for a dense layer).

use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};
use rand::Rng;

use super::Precision;
use super::layout::IsoLayout;
use super::mat::{How, mat, mat_mut, product, product_w, row_of, row_of_mut};
use crate::bf16::PackedLhs;
use crate::real::Real;

/// How the products of one irrep block are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Products {
    /// `Psi = {I}` (real type): `Y_i = Theta X_i` for every component `i`, `Theta` read from the
    /// parameters.
    Diagonal,
    /// `sum_s nnz(Psi_s) = d^2` (complex type `I, J`; quaternionic type): the real form
    /// `W = sum_s Psi_s (x) Theta_s` (component-major rows and columns) has no structural zero,
    /// so the block is one `d M_out x d M_in` product with `W` expanded at offset `at` of the
    /// dense weights.
    Dense { at: usize },
    /// Anything else: one product per nonzero `Psi_s[i, j]`.
    General,
}

/// One irrep block of an equivariant map.
#[derive(Clone, Debug)]
struct LinBlock {
    /// Index of the irrep in the layouts' table.
    irrep: usize,
    d: usize,
    m_out: usize,
    m_in: usize,
    off_out: usize,
    off_in: usize,
    kind: Products,
    /// Parameter offset of `Theta_s` (`m_out x m_in`, column-major), per endomorphism `s`.
    thetas: Vec<usize>,
    /// Per endomorphism `s`: the nonzero entries `(i, j, Psi_s[i, j])`.
    psi: Vec<Vec<(usize, usize, f64)>>,
    /// Per output component `i`: the `(s, j, Psi_s[i, j])` with a nonzero entry.
    by_out: Vec<Vec<(usize, usize, f64)>>,
    /// Per input component `j`: the `(s, i, Psi_s[i, j])` with a nonzero entry.
    by_in: Vec<Vec<(usize, usize, f64)>>,
    /// Which `s` is the identity (for identity initialisation).
    identity: Option<usize>,
    /// Index of its first packed weight (see [`Weights::packed`]): `W_s` at `pack + 2 s`, its
    /// transpose at `pack + 2 s + 1` (`s = 0` for a dense block).
    pack: usize,
    /// Whether its products run in bf16 whenever the map's (or, for a weight gradient, the
    /// caller's) precision is bf16 ([`IsoLinear::with_bf16_everywhere`]), rather than only those
    /// whose sizes make bf16 pay on this CPU ([`crate::bf16::pays`]).
    bf16_everywhere: bool,
}

impl LinBlock {
    fn dense_len(&self) -> usize {
        self.d * self.m_out * self.d * self.m_in
    }

    /// `(rows, columns)` of the weight of one of its products.
    fn weight_dims(&self) -> (usize, usize) {
        match self.kind {
            Products::Dense { .. } => (self.d * self.m_out, self.d * self.m_in),
            Products::Diagonal | Products::General => (self.m_out, self.m_in),
        }
    }

    /// Products one pass (forward, input gradient or weight gradient) issues (a block with
    /// input: `m_in > 0`).
    fn products(&self) -> usize {
        match self.kind {
            Products::Diagonal => self.d,
            Products::Dense { .. } => 1,
            Products::General => self.by_out.iter().map(Vec::len).sum(),
        }
    }

    /// How its products run when the layer's run as `how`.
    fn how(&self, how: How) -> How {
        How { bf16_everywhere: self.bf16_everywhere, ..how }
    }

    /// Whether its weights are packed for bf16 products: when some of them may run in bf16.
    fn packs(&self) -> bool {
        let (rows, cols) = self.weight_dims();
        self.m_in > 0 && (self.bf16_everywhere || crate::bf16::pays_for_weight(rows, cols))
    }
}

/// The products of one irrep block of an [`IsoLinear`] ([`IsoLinear::block_shapes`]): each pass
/// over a batch of `n` samples issues `products` products with a `rows x cols` weight (forward:
/// `(rows x cols)(cols x n)`; input gradient: its transpose times `rows x n`; weight gradient:
/// `(rows x n)(n x cols)`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockShape {
    pub rows: usize,
    pub cols: usize,
    pub products: usize,
    /// Whether they run in bf16 whatever their sizes when the layer's precision is bf16
    /// ([`IsoLinear::with_bf16_everywhere`]).
    pub bf16_everywhere: bool,
}

/// How [`IsoLinear::init_random`] draws a layer's parameters. `fan_in = S M_in` is the number
/// of coefficients feeding one output coordinate (`S` endomorphisms per input copy; the input
/// width for a dense layer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayerInit {
    pub weights: WeightInit,
    pub bias: BiasInit,
}

/// The distribution of every `Theta_s` entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WeightInit {
    /// PyTorch's `kaiming_uniform_` with this gain: uniform in `+-gain sqrt(3 / fan_in)`.
    /// `nn.Linear`'s own default is gain `1/sqrt(3)`, i.e. `+-1/sqrt(fan_in)`.
    Uniform { gain: f64 },
    /// escnn's generalised He initialisation of its equivariant `Linear`: normal with variance
    /// `1 / fan_in`.
    Normal,
}

/// The bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BiasInit {
    /// `nn.Linear`'s: uniform in `+-1/sqrt(dim_in)`.
    Uniform,
    /// escnn's `Linear`: zero.
    Zero,
}

impl LayerInit {
    /// `nn.Linear`'s default.
    pub const TORCH_DEFAULT: LayerInit =
        LayerInit { weights: WeightInit::Uniform { gain: 0.577_350_269_189_625_8 }, bias: BiasInit::Uniform };
    /// escnn's equivariant `Linear`.
    pub const GENERALISED_HE: LayerInit = LayerInit { weights: WeightInit::Normal, bias: BiasInit::Zero };
}

/// Where the next layer's parameters and expanded dense blocks start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Offsets {
    /// In the model's parameter vector.
    pub params: usize,
    /// In the model's dense weights (see [`Weights`]).
    pub dense: usize,
    /// In the model's packed weights (see [`Weights::packed`]).
    pub packs: usize,
}

/// A model's parameters as the products read them: the flat parameter vector and the expanded
/// real forms of the blocks computed as one dense product (filled by [`IsoLinear::expand`]
/// after every change of the parameters).
#[derive(Clone, Copy, Debug)]
pub struct Weights<'a, T> {
    pub params: &'a [T],
    pub dense: &'a [T],
    /// The bf16 layers' weights packed for their products, forward and transposed
    /// ([`IsoLinear::pack`], once per parameter update), or empty: each product then packs its
    /// weight itself, with the same result.
    pub packed: &'a [PackedLhs],
}

impl<'a, T> Weights<'a, T> {
    /// Parameters and dense weights, nothing packed.
    pub fn new(params: &'a [T], dense: &'a [T]) -> Self {
        Weights { params, dense, packed: &[] }
    }

    /// The packed weight `i`, if there is one.
    fn packed(&self, i: usize) -> Option<&'a PackedLhs> {
        self.packed.get(i).filter(|p| !p.is_empty())
    }
}

/// What a backward pass reads and writes: the input `x` of the forward pass and the gradient
/// `dy = dL/dy` at its output, and where `dL/dx` goes when it is wanted (written with
/// `Accum::Replace`, added with `Accum::Add`); all feature-major, one column per sample.
#[derive(Debug)]
pub struct Backprop<'a, T> {
    pub x: MatRef<'a, T>,
    pub dy: MatRef<'a, T>,
    pub dx: Option<(MatMut<'a, T>, Accum)>,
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
    dense: std::ops::Range<usize>,
    /// Precision of the products (f32 unless [`IsoLinear::with_precision`] says otherwise).
    precision: Precision,
}

/// One irrep block of an [`IsoLinear`] as its parameters describe it ([`IsoLinear::param_blocks`]):
/// for every output component `i` (`0..d`) and copy `a`,
/// `y[rows_out.0 + i m_out + a] = sum_s sum_{(i, j, v) in endomorphisms[s]} v sum_b Theta_s[a, b] x[rows_in.0 + j m_in + b]`.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockParams {
    /// Index of the irrep in the layouts' table.
    pub irrep: usize,
    /// `d`, the irrep's dimension.
    pub dim: usize,
    pub m_out: usize,
    /// Zero when the input holds no copy of the irrep: the block's output is zero.
    pub m_in: usize,
    /// `(first row, rows)` of the block in the output and in the input.
    pub rows_out: (usize, usize),
    pub rows_in: (usize, usize),
    /// Per endomorphism `s`: the nonzero entries `(i, j, Psi_s[i, j])`.
    pub endomorphisms: Vec<Vec<(usize, usize, f64)>>,
    /// Per endomorphism `s`: the offset of `Theta_s` (`m_out x m_in`, column-major) in the
    /// model's parameters.
    pub thetas: Vec<usize>,
}

fn is_identity(e: &[(usize, usize, f64)], d: usize) -> bool {
    e.len() == d && e.iter().all(|&(i, j, v)| i == j && v == 1.0) && (0..d).all(|i| e.iter().any(|&(a, _, _)| a == i))
}

impl IsoLinear {
    /// The map from `input` to `output` (layouts of the same group), its parameters and dense
    /// blocks placed at `at` (advanced past them). `bias` adds a bias on the trivial isotypic
    /// subspace of the output.
    pub fn new(input: &IsoLayout, output: &IsoLayout, bias: bool, at: &mut Offsets) -> IsoLinear {
        assert!(
            std::sync::Arc::ptr_eq(input.irreps(), output.irreps()) || input.irreps() == output.irreps(),
            "layouts of different groups"
        );
        let table = input.irreps();
        let offset = at.params;
        let dense_start = at.dense;
        let mut blocks = Vec::new();
        for ob in output.blocks() {
            let info = &table.irreps[ob.irrep];
            let ib = input.block(ob.irrep);
            let m_in = ib.map_or(0, |b| b.mult);
            let d = ob.irrep_dim;
            let mut thetas = Vec::new();
            let mut psi = Vec::new();
            let mut by_out = vec![Vec::new(); d];
            let mut by_in = vec![Vec::new(); d];
            let mut kind = Products::Diagonal;
            if m_in > 0 {
                for (s, e) in info.endomorphisms.iter().enumerate() {
                    thetas.push(at.params);
                    at.params += ob.mult * m_in;
                    let nz: Vec<_> = e.iter().copied().filter(|&(_, _, v)| v != 0.0).collect();
                    for &(i, j, v) in &nz {
                        by_out[i].push((s, j, v));
                        by_in[j].push((s, i, v));
                    }
                    psi.push(nz);
                }
                let nnz: usize = psi.iter().map(Vec::len).sum();
                kind = if psi.len() == 1 && is_identity(&psi[0], d) {
                    Products::Diagonal
                } else if nnz == d * d {
                    let k = Products::Dense { at: at.dense };
                    at.dense += d * ob.mult * d * m_in;
                    k
                } else {
                    Products::General
                };
            }
            let pack = at.packs;
            at.packs += match kind {
                Products::Dense { .. } => 2,
                _ => 2 * thetas.len(),
            };
            blocks.push(LinBlock {
                bf16_everywhere: false,
                irrep: ob.irrep,
                pack,
                d,
                m_out: ob.mult,
                m_in,
                off_out: ob.offset,
                off_in: ib.map_or(0, |b| b.offset),
                kind,
                thetas,
                psi,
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
                let b = (r.start, r.len(), at.params);
                at.params += r.len();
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
        IsoLinear {
            dim_in: input.dim(),
            dim_out: output.dim(),
            blocks,
            bias,
            dead_in,
            offset,
            len: at.params - offset,
            dense: dense_start..at.dense,
            precision: Precision::F32,
        }
    }

    /// Runs this map's products (forward and backward) at `precision`: for bf16, the products
    /// whose sizes make bf16 pay on this CPU ([`crate::bf16::pays`]); the others stay f32.
    pub(crate) fn with_precision(self, precision: Precision) -> IsoLinear {
        IsoLinear { precision, ..self }
    }

    /// Runs every block's products in bf16 when the precision is bf16, whether or not it pays
    /// (for tests and benchmarks of the bf16 path at any size).
    pub(crate) fn with_bf16_everywhere(mut self) -> IsoLinear {
        for b in &mut self.blocks {
            b.bf16_everywhere = true;
        }
        self
    }

    /// The products of each block, in output order (blocks without input are left out).
    pub fn block_shapes(&self) -> Vec<BlockShape> {
        self.blocks
            .iter()
            .filter(|b| b.m_in > 0)
            .map(|b| {
                let (rows, cols) = b.weight_dims();
                BlockShape { rows, cols, products: b.products(), bf16_everywhere: b.bf16_everywhere }
            })
            .collect()
    }

    pub fn precision(&self) -> Precision {
        self.precision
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

    /// Its expanded dense blocks in the dense weights.
    pub fn dense_range(&self) -> std::ops::Range<usize> {
        self.dense.clone()
    }

    /// `(first row, rows, parameter offset)` of the bias on the output.
    pub fn bias(&self) -> Option<(usize, usize, usize)> {
        self.bias
    }

    /// The irrep blocks and where their parameters are, in output order.
    pub fn param_blocks(&self) -> Vec<BlockParams> {
        self.blocks
            .iter()
            .map(|b| BlockParams {
                irrep: b.irrep,
                dim: b.d,
                m_out: b.m_out,
                m_in: b.m_in,
                rows_out: (b.off_out, b.d * b.m_out),
                rows_in: (b.off_in, b.d * b.m_in),
                endomorphisms: b.psi.clone(),
                thetas: b.thetas.clone(),
            })
            .collect()
    }

    /// Scratch that [`IsoLinear::backward`] needs (the gradient of the largest dense block).
    pub fn scratch_len(&self) -> usize {
        self.blocks
            .iter()
            .filter(|b| matches!(b.kind, Products::Dense { .. }))
            .map(LinBlock::dense_len)
            .max()
            .unwrap_or(0)
    }

    /// Multiply-adds per sample of the forward product (`sum_k M_out M_in d_k S_k` for
    /// endomorphism bases with `d_k` nonzeros each, as the products compute it).
    pub fn macs_per_sample(&self) -> usize {
        self.blocks.iter().map(|b| b.m_out * b.m_in * b.by_out.iter().map(Vec::len).sum::<usize>()).sum()
    }

    /// Random initialisation (see [`LayerInit`]); draws every `Theta_s` block by block, then
    /// the bias.
    pub fn init_random<T: Real>(&self, params: &mut [T], rng: &mut impl Rng, init: LayerInit) {
        for b in &self.blocks {
            if b.m_in == 0 {
                continue;
            }
            // The fan-in of one output coordinate: S basis elements per input copy.
            let fan_in = (b.thetas.len() * b.m_in) as f64;
            for &off in &b.thetas {
                for p in &mut params[off..off + b.m_out * b.m_in] {
                    *p = T::of(match init.weights {
                        WeightInit::Uniform { gain } => {
                            let bound = gain * (3.0 / fan_in).sqrt();
                            rng.random_range(-bound..bound)
                        }
                        WeightInit::Normal => {
                            let z: f64 = rng.sample(rand_distr::StandardNormal);
                            z / fan_in.sqrt()
                        }
                    });
                }
            }
        }
        if let Some((_, len, off)) = self.bias {
            for p in &mut params[off..off + len] {
                *p = match init.bias {
                    BiasInit::Uniform => {
                        let bound = 1.0 / (self.dim_in.max(1) as f64).sqrt();
                        T::of(rng.random_range(-bound..bound))
                    }
                    BiasInit::Zero => T::ZERO,
                };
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

    /// Writes the dense real forms `W = sum_s Psi_s (x) Theta_s` of this map's dense blocks
    /// into `dense` (the model's dense weights), from `params`.
    pub fn expand<T: Real>(&self, params: &[T], dense: &mut [T]) {
        for b in &self.blocks {
            let Products::Dense { at } = b.kind else { continue };
            let (ro, ri) = (b.d * b.m_out, b.d * b.m_in);
            let w = &mut dense[at..at + ro * ri];
            w.fill(T::ZERO);
            for (s, e) in b.psi.iter().enumerate() {
                let theta = &params[b.thetas[s]..b.thetas[s] + b.m_out * b.m_in];
                for &(i, j, v) in e {
                    let v = T::of(v);
                    for bb in 0..b.m_in {
                        let col = &mut w[(j * b.m_in + bb) * ro + i * b.m_out..][..b.m_out];
                        for (o, &t) in col.iter_mut().zip(&theta[bb * b.m_out..(bb + 1) * b.m_out]) {
                            *o += v * t;
                        }
                    }
                }
            }
        }
    }

    /// Packs this map's weights for its bf16 products into `out` (the model's packed weights),
    /// forward and transposed, from `params` and the expanded `dense`; nothing for a map whose
    /// products run in f32.
    pub fn pack(&self, params: &[f32], dense: &[f32], out: &mut [PackedLhs]) {
        if self.precision != Precision::Bf16 {
            return;
        }
        for b in &self.blocks {
            if !b.packs() {
                continue;
            }
            let mut pack = |i: usize, w: MatRef<'_, f32>| {
                out[b.pack + 2 * i].pack(w);
                out[b.pack + 2 * i + 1].pack(w.transpose());
            };
            match b.kind {
                Products::Dense { at } => pack(0, mat(&dense[at..], b.d * b.m_out, b.d * b.m_in)),
                Products::Diagonal | Products::General => {
                    for (s, &off) in b.thetas.iter().enumerate() {
                        pack(s, mat(&params[off..], b.m_out, b.m_in));
                    }
                }
            }
        }
    }

    /// `y = W x + bias` for the samples (columns) of the feature-major `x` (`dim_in x n`) into
    /// `y` (`dim_out x n`).
    pub fn forward<T: Real>(&self, w: Weights<'_, T>, x: MatRef<'_, T>, mut y: MatMut<'_, T>, par: Par) {
        self.products(w, x, y.rb_mut(), par);
        self.add_bias(w.params, y);
    }

    /// `y = W x` (no bias).
    pub fn products<T: Real>(&self, w: Weights<'_, T>, x: MatRef<'_, T>, mut y: MatMut<'_, T>, par: Par) {
        assert_eq!((x.nrows(), y.nrows(), x.ncols()), (self.dim_in, self.dim_out, y.ncols()), "dimensions");
        let params = w.params;
        let how = How::new(par, self.precision);
        for b in &self.blocks {
            let how = b.how(how);
            if b.m_in == 0 {
                y.rb_mut().subrows_mut(b.off_out, b.d * b.m_out).fill(T::ZERO);
                continue;
            }
            match b.kind {
                Products::Diagonal => {
                    let theta = mat(&params[b.thetas[0]..], b.m_out, b.m_in);
                    let packed = w.packed(b.pack);
                    for i in 0..b.d {
                        let yi = y.rb_mut().subrows_mut(b.off_out + i * b.m_out, b.m_out);
                        let xi = x.subrows(b.off_in + i * b.m_in, b.m_in);
                        product_w(how, yi, Accum::Replace, (theta, packed), xi, T::ONE);
                    }
                }
                Products::Dense { at } => {
                    let (ro, ri) = (b.d * b.m_out, b.d * b.m_in);
                    let yk = y.rb_mut().subrows_mut(b.off_out, ro);
                    let wk = (mat(&w.dense[at..], ro, ri), w.packed(b.pack));
                    product_w(how, yk, Accum::Replace, wk, x.subrows(b.off_in, ri), T::ONE);
                }
                Products::General => {
                    for i in 0..b.d {
                        let mut yi = y.rb_mut().subrows_mut(b.off_out + i * b.m_out, b.m_out);
                        let mut accum = Accum::Replace;
                        for &(s, j, v) in &b.by_out[i] {
                            let theta = (mat(&params[b.thetas[s]..], b.m_out, b.m_in), w.packed(b.pack + 2 * s));
                            let xj = x.subrows(b.off_in + j * b.m_in, b.m_in);
                            product_w(how, yi.rb_mut(), accum, theta, xj, T::of(v));
                            accum = Accum::Add;
                        }
                        if accum == Accum::Replace {
                            yi.fill(T::ZERO);
                        }
                    }
                }
            }
        }
    }

    /// Adds the bias to the rows of the trivial subspace of `y` (feature-major).
    pub fn add_bias<T: Real>(&self, params: &[T], mut y: MatMut<'_, T>) {
        if let Some((r0, len, off)) = self.bias {
            for (r, &bv) in params[off..off + len].iter().enumerate() {
                for o in row_of_mut(y.rb_mut(), r0 + r) {
                    *o += bv;
                }
            }
        }
    }

    /// Accumulates the gradient of `L` with respect to the bias into `grads` given
    /// `dy = dL/dy` (feature-major); nothing without a bias. (Callers that fuse the bias into
    /// the activation's backward pass skip this.)
    pub fn bias_backward<T: Real>(&self, grads: &mut [T], dy: MatRef<'_, T>) {
        if let Some((r0, len, off)) = self.bias {
            for (r, g) in grads[off..off + len].iter_mut().enumerate() {
                let row = row_of(dy, r0 + r);
                *g += match T::as_f32(row) {
                    // f32: in vectors (a sum of scalars waits on each addition's latency).
                    Some(row) => T::of(f64::from(super::simd::row_sum(row))),
                    None => {
                        let mut sum = T::ZERO;
                        for &v in row {
                            sum += v;
                        }
                        sum
                    }
                };
            }
        }
    }

    /// Accumulates the gradients of `L` with respect to the map's weights (not its bias: see
    /// [`IsoLinear::bias_backward`]) into `grads` given `pass` (`dy = dL/dy` and the forward
    /// pass's input `x`), and writes or adds `dL/dx` into `pass.dx` when asked. `scratch` holds
    /// [`IsoLinear::scratch_len`] values.
    pub fn backward<T: Real>(
        &self,
        w: Weights<'_, T>,
        grads: &mut [T],
        pass: Backprop<'_, T>,
        scratch: &mut [T],
        par: Par,
    ) {
        let Backprop { x, dy, dx } = pass;
        self.weight_grads(grads, (x, dy), scratch, self.precision, par);
        if let Some((dx, mode)) = dx {
            self.input_grad(w, dy, dx, mode, par);
        }
    }

    /// Accumulates the gradients of `L` with respect to the map's weights (not its bias) into
    /// `grads` given the forward pass's input `x` and `dy = dL/dy`, with the products at
    /// `precision` (the map's own, or another: a rollout's weight gradient can run in bf16 while
    /// its forward pass stays f32). `scratch` holds [`IsoLinear::scratch_len`] values.
    pub fn weight_grads<T: Real>(
        &self,
        grads: &mut [T],
        (x, dy): (MatRef<'_, T>, MatRef<'_, T>),
        scratch: &mut [T],
        precision: Precision,
        par: Par,
    ) {
        assert_eq!((x.nrows(), dy.nrows(), x.ncols()), (self.dim_in, self.dim_out, dy.ncols()), "dimensions");
        let how = How::new(par, precision);
        for b in &self.blocks {
            let how = b.how(how);
            if b.m_in == 0 {
                continue;
            }
            match b.kind {
                Products::Diagonal => {
                    for i in 0..b.d {
                        let dtheta = mat_mut(&mut grads[b.thetas[0]..], b.m_out, b.m_in);
                        let dyi = dy.subrows(b.off_out + i * b.m_out, b.m_out);
                        let xi = x.subrows(b.off_in + i * b.m_in, b.m_in);
                        product(how, dtheta, Accum::Add, dyi, xi.transpose(), T::ONE);
                    }
                }
                Products::Dense { .. } => {
                    let (ro, ri) = (b.d * b.m_out, b.d * b.m_in);
                    let dw = &mut scratch[..ro * ri];
                    let (dyk, xk) = (dy.subrows(b.off_out, ro), x.subrows(b.off_in, ri));
                    product(how, mat_mut(dw, ro, ri), Accum::Replace, dyk, xk.transpose(), T::ONE);
                    // dTheta_s[a, b] = sum_{i, j} Psi_s[i, j] dW[(i, a), (j, b)].
                    for (s, e) in b.psi.iter().enumerate() {
                        let dtheta = &mut grads[b.thetas[s]..b.thetas[s] + b.m_out * b.m_in];
                        for &(i, j, v) in e {
                            let v = T::of(v);
                            for bb in 0..b.m_in {
                                let col = &dw[(j * b.m_in + bb) * ro + i * b.m_out..][..b.m_out];
                                for (g, &d) in dtheta[bb * b.m_out..(bb + 1) * b.m_out].iter_mut().zip(col) {
                                    *g += v * d;
                                }
                            }
                        }
                    }
                }
                Products::General => {
                    for i in 0..b.d {
                        let dyi = dy.subrows(b.off_out + i * b.m_out, b.m_out);
                        for &(s, j, v) in &b.by_out[i] {
                            let xj = x.subrows(b.off_in + j * b.m_in, b.m_in);
                            let dtheta = mat_mut(&mut grads[b.thetas[s]..], b.m_out, b.m_in);
                            product(how, dtheta, Accum::Add, dyi, xj.transpose(), T::of(v));
                        }
                    }
                }
            }
        }
    }

    /// Writes (`Accum::Replace`) or adds (`Accum::Add`) `dL/dx = W^T dy` into `dx`.
    pub fn input_grad<T: Real>(
        &self,
        w: Weights<'_, T>,
        dy: MatRef<'_, T>,
        mut dx: MatMut<'_, T>,
        mode: Accum,
        par: Par,
    ) {
        assert_eq!((dx.nrows(), dy.nrows(), dx.ncols()), (self.dim_in, self.dim_out, dy.ncols()), "dimensions");
        let params = w.params;
        let how = How::new(par, self.precision);
        for b in &self.blocks {
            let how = b.how(how);
            if b.m_in == 0 {
                continue;
            }
            match b.kind {
                Products::Diagonal => {
                    let theta_t = (mat(&params[b.thetas[0]..], b.m_out, b.m_in).transpose(), w.packed(b.pack + 1));
                    for j in 0..b.d {
                        let dxj = dx.rb_mut().subrows_mut(b.off_in + j * b.m_in, b.m_in);
                        product_w(how, dxj, mode, theta_t, dy.subrows(b.off_out + j * b.m_out, b.m_out), T::ONE);
                    }
                }
                Products::Dense { at } => {
                    let (ro, ri) = (b.d * b.m_out, b.d * b.m_in);
                    let dxk = dx.rb_mut().subrows_mut(b.off_in, ri);
                    let wt = (mat(&w.dense[at..], ro, ri).transpose(), w.packed(b.pack + 1));
                    product_w(how, dxk, mode, wt, dy.subrows(b.off_out, ro), T::ONE);
                }
                Products::General => {
                    for j in 0..b.d {
                        let mut dxj = dx.rb_mut().subrows_mut(b.off_in + j * b.m_in, b.m_in);
                        let mut accum = mode;
                        for &(s, i, v) in &b.by_in[j] {
                            let theta = mat(&params[b.thetas[s]..], b.m_out, b.m_in);
                            let theta_t = (theta.transpose(), w.packed(b.pack + 2 * s + 1));
                            let dyi = dy.subrows(b.off_out + i * b.m_out, b.m_out);
                            product_w(how, dxj.rb_mut(), accum, theta_t, dyi, T::of(v));
                            accum = Accum::Add;
                        }
                        if accum == Accum::Replace {
                            dxj.fill(T::ZERO);
                        }
                    }
                }
            }
        }
        if mode == Accum::Replace {
            for &(r0, len) in &self.dead_in {
                dx.rb_mut().subrows_mut(r0, len).fill(T::ZERO);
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
