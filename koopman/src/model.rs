//! The affine Koopman autoencoder: `z = enc(x)`, `z_{t+1} = K z_t + b`, `x_hat = dec(z)`, and
//! its multi-step loss with a fused forward/backward pass over a batch of windows.
//!
//! # Batch layout
//! A batch of `B` windows of `H + 1` states reads its states from one feature-major `|X| x n`
//! matrix ([`LossBatch::x`]); [`States`] says which column holds `x_t` of window `b`. Either
//! every state of every window has its own column, time-major (`n = B(H+1)`, column `t B + b`),
//! or windows that overlap share their states: `x_t` of window `b` is column `first[b] + t`, and
//! each distinct state is encoded and reconstructed once (the training step's windows of one
//! trajectory overlap in all but one state at stride 1, [`crate::train::Stepper`]).
//!
//! The latent matrix holds `z_hat_0` (gathered from the encodings, block 0), the `n` encodings
//! `z = enc(x)`, then the rollout `z_hat_t = K z_hat_{t-1} + b` (`t = 1..=H`); the decoder runs
//! once on the encodings and the rollout (`n + BH` columns). The reconstruction of a state
//! counts once for every window and step it appears in, and `dec(z_hat_0) = dec(z_0)` once more
//! in the prediction term.
//!
//! # Loss (SPEC 2)
//! ```text
//! L = mean_{b,t} ||x_t - dec(z_t)|| + mean_{b,t} ||x_t - dec(z_hat_t)|| + w gamma mean_{b,t} ||z_t - z_hat_t||
//! ```
//! means over the batch and `t = 0..=H`, Euclidean norms (not squared), `gamma = sqrt(|Z| / |X|)`
//! as in the reference implementation (the paper's text writes `sqrt(|X| / |Z|)`). Gradients
//! flow through both sides of every difference, through the rollout into `K`, `b` and the
//! encoder.
//!
//! A training step splits its batch into chunks of windows ([`crate::train::Stepper`]); one
//! chunk is one call of [`Model::loss_sums`], which returns the un-normalised sums and scales
//! its gradient by the whole batch's mean.

use std::sync::Arc;

use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, MatMut, MatRef, Par};
use rand::Rng;

use crate::bf16::PackedLhs;
use crate::error::KoopmanError;
use crate::loss::{counted_grad, counted_norms, norm_sum, norm_sum_grad, norm_sum_grad_both};
use crate::nn::mat::{Buf, feature_major, padded, row_of, row_of_mut, rows, rows_mut, zeros};
use crate::nn::{
    Activation, Backprop, BiasInit, IsoLayout, IsoLinear, LayerInit, Net, NetWork, Offsets, Op, Precision,
    RegularBasis, WeightInit, Weights,
};
use crate::real::Real;

/// The hidden layers of the encoder and decoder.
#[derive(Clone, Debug)]
pub enum Hidden<T> {
    /// Dense hidden layers of this width (DAE).
    Plain(usize),
    /// Copies of the regular representation (eDAE): the isotypic layout of the hidden space and
    /// its change of basis to the group-element basis, where the activation is applied.
    Regular { layout: IsoLayout, basis: Arc<RegularBasis<T>> },
}

impl<T> Hidden<T> {
    pub fn width(&self) -> usize {
        match self {
            Hidden::Plain(w) => *w,
            Hidden::Regular { layout, .. } => layout.dim(),
        }
    }
}

/// Everything that fixes the architecture.
#[derive(Clone, Debug)]
pub struct ModelShape<T> {
    /// The state space, in the coordinates the model reads (isotypic for the eDAE).
    pub state: IsoLayout,
    /// The latent space.
    pub latent: IsoLayout,
    pub hidden: Hidden<T>,
    /// Linear maps per encoder (and per decoder): `layers - 1` hidden layers, then a linear head.
    pub layers: usize,
    pub activation: Activation,
    pub init: InitScheme,
}

/// How the encoder and decoder start (`K` always starts as the identity with zero bias): one
/// choice per part of the paper's reference implementation that sets a scale, so each can be
/// measured on its own (`koopman/FIDELITY.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InitScheme {
    /// The `Theta` coefficients of equivariant (eDAE) layers.
    pub equivariant_weights: EquivariantWeights,
    /// The biases (on the trivial isotypic subspace) of equivariant layers.
    pub equivariant_bias: BiasInit,
    /// Dense (DAE, DAE_aug) layers.
    pub dense: DenseInit,
}

/// See [`InitScheme::equivariant_weights`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EquivariantWeights {
    /// escnn's generalised He initialisation: normal, variance `1 / (S M_in)`.
    GeneralisedHe,
    /// PyTorch's `nn.Linear` default applied per coefficient: uniform in `+-1/sqrt(S M_in)`
    /// (a third of the variance).
    TorchUniform,
}

/// See [`InitScheme::dense`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseInit {
    /// As MorphoSymm's `MLP` initialises itself: hidden layers PyTorch's default for ELU
    /// (`+-1/sqrt(fan_in)`; MorphoSymm's Kaiming call has no gain for ELU and keeps it) and
    /// Kaiming-uniform for ReLU (`+-sqrt(6 / fan_in)`), the heads Kaiming-uniform with gain 1
    /// (`+-sqrt(3 / fan_in)`), biases PyTorch's default (`+-1/sqrt(fan_in)`).
    MorphoSymm,
    /// PyTorch's `nn.Linear` default everywhere (`+-1/sqrt(fan_in)`, biases too).
    TorchDefault,
}

impl InitScheme {
    /// The paper's reference implementation: escnn's generalised He initialisation (zero
    /// biases) for equivariant networks, MorphoSymm's for dense ones.
    pub const PAPER: InitScheme = InitScheme {
        equivariant_weights: EquivariantWeights::GeneralisedHe,
        equivariant_bias: BiasInit::Zero,
        dense: DenseInit::MorphoSymm,
    };
    /// PyTorch's `nn.Linear` default for every layer, equivariant or not (this crate's scheme
    /// before it followed the paper's).
    pub const TORCH_DEFAULT: InitScheme = InitScheme {
        equivariant_weights: EquivariantWeights::TorchUniform,
        equivariant_bias: BiasInit::Uniform,
        dense: DenseInit::TorchDefault,
    };
}

impl Default for InitScheme {
    fn default() -> InitScheme {
        InitScheme::PAPER
    }
}

/// An affine Koopman autoencoder. Parameters live in one flat vector (encoder, then `K` and its
/// bias, then decoder), owned by the caller, so the optimiser and checkpoints are plain vectors;
/// the products read them through [`Weights`] together with the dense blocks expanded from them
/// ([`Model::expand`]).
#[derive(Clone, Debug)]
pub struct Model<T> {
    enc: Net<T>,
    k: IsoLinear,
    dec: Net<T>,
    state: IsoLayout,
    latent: IsoLayout,
    hidden: usize,
    equivariant: bool,
    activation: Activation,
    init: InitScheme,
    n_params: usize,
    n_dense: usize,
    n_packs: usize,
}

/// The parts of the loss of one batch (already averaged).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossParts {
    pub total: f64,
    /// `mean ||x_t - dec(z_t)||`.
    pub reconstruction: f64,
    /// `mean ||x_t - dec(z_hat_t)||`.
    pub prediction: f64,
    /// `mean ||z_t - z_hat_t||` (before the weight `w gamma`).
    pub latent: f64,
}

/// What one evaluation of the loss reads: `b` windows of a batch of `total` (whose mean loss
/// the gradient is of), their states in the feature-major `x` as `states` says;
/// `latent_weight` weighs the latent prediction term.
#[derive(Clone, Copy, Debug)]
pub struct LossBatch<'a, T> {
    pub x: &'a [T],
    pub states: States<'a>,
    pub b: usize,
    pub total: usize,
    pub latent_weight: f64,
}

impl<'a, T> LossBatch<'a, T> {
    /// A whole batch: `b` windows in `x`, every state in its own column ([`States::TimeMajor`]).
    pub fn whole(x: &'a [T], b: usize, latent_weight: f64) -> Self {
        LossBatch { x, states: States::TimeMajor, b, total: b, latent_weight }
    }
}

/// Where the states of a batch's windows are in its matrix of states.
#[derive(Clone, Copy, Debug)]
pub enum States<'a> {
    /// Every state of every window in its own column, time-major: `x_t` of window `j` is
    /// column `t b + j` of `b (H + 1)`.
    TimeMajor,
    /// Distinct states, shared by the windows that overlap: `x_t` of window `j` is column
    /// `first[j] + t` of `count`.
    Shared { first: &'a [u32], count: usize },
}

impl States<'_> {
    /// Columns of the matrix of states of `b` windows of horizon `h`.
    pub fn count(&self, b: usize, h: usize) -> usize {
        match *self {
            States::TimeMajor => b * (h + 1),
            States::Shared { count, .. } => count,
        }
    }

    /// The column of `x_t` of window `j` of `b`.
    #[inline]
    pub fn column(&self, t: usize, j: usize, b: usize) -> usize {
        match *self {
            States::TimeMajor => t * b + j,
            States::Shared { first, .. } => first[j] as usize + t,
        }
    }
}

/// The sums behind [`LossParts`] over some windows (over `b` and `t = 0..=H`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossSums {
    pub reconstruction: f64,
    pub prediction: f64,
    pub latent: f64,
}

impl LossSums {
    pub fn add(&mut self, other: &LossSums) {
        self.reconstruction += other.reconstruction;
        self.prediction += other.prediction;
        self.latent += other.latent;
    }

    /// The means over `windows` windows of horizon `h`; `coef` = `w gamma`.
    pub fn parts(&self, windows: usize, h: usize, coef: f64) -> LossParts {
        let inv = 1.0 / (windows * (h + 1)) as f64;
        LossParts {
            total: self.reconstruction * inv + self.prediction * inv + self.latent * coef * inv,
            reconstruction: self.reconstruction * inv,
            prediction: self.prediction * inv,
            latent: self.latent * inv,
        }
    }
}

/// Buffers for the loss of up to `windows` windows of horizon `horizon`.
#[derive(Clone, Debug)]
pub struct StepWork<T> {
    windows: usize,
    horizon: usize,
    z: Buf<T>,
    dz: Buf<T>,
    xhat: Buf<T>,
    dxhat: Buf<T>,
    /// `x_t` and `z_t` of every window for `t = 1..=H`, gathered (`|X| x BH`, `|Z| x BH`), and
    /// the gradient of the latter.
    targets: Buf<T>,
    zt: Buf<T>,
    dzt: Buf<T>,
    /// For each state column: the window steps it appears in, and the times its
    /// reconstruction counts in the gradient (once more as the prediction at `t = 0`).
    uses: Vec<u32>,
    grad_uses: Vec<u32>,
    norms: Vec<T>,
    scratch: Buf<T>,
    dense: Buf<T>,
    enc: NetWork<T>,
    dec: NetWork<T>,
}

impl<T: Real> StepWork<T> {
    pub fn windows(&self) -> usize {
        self.windows
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }
}

fn mlp<T: Real>(
    input: &IsoLayout,
    output: &IsoLayout,
    hidden: &Hidden<T>,
    layers: usize,
    activation: Activation,
    at: &mut Offsets,
) -> Net<T> {
    assert!(layers >= 1);
    let (hid, basis) = match hidden {
        Hidden::Plain(w) => (IsoLayout::plain(*w), None),
        Hidden::Regular { layout, basis } => (layout.clone(), Some(basis.clone())),
    };
    let mut ops = Vec::new();
    let mut prev = input.clone();
    for l in 0..layers {
        let out = if l + 1 == layers { output.clone() } else { hid.clone() };
        ops.push(Op::Linear(IsoLinear::new(&prev, &out, true, at)));
        if l + 1 < layers {
            ops.push(match &basis {
                Some(b) => Op::RegularAct(b.clone(), activation),
                None => Op::Act(activation),
            });
        }
        prev = out;
    }
    Net::new(input.dim(), ops)
}

impl<T: Real> Model<T> {
    pub fn new(shape: &ModelShape<T>) -> Model<T> {
        let mut at = Offsets::default();
        let enc = mlp(&shape.state, &shape.latent, &shape.hidden, shape.layers, shape.activation, &mut at);
        let k = IsoLinear::new(&shape.latent, &shape.latent, true, &mut at);
        let dec = mlp(&shape.latent, &shape.state, &shape.hidden, shape.layers, shape.activation, &mut at);
        Model {
            enc,
            k,
            dec,
            state: shape.state.clone(),
            latent: shape.latent.clone(),
            hidden: shape.hidden.width(),
            equivariant: matches!(shape.hidden, Hidden::Regular { .. }),
            activation: shape.activation,
            init: shape.init,
            n_params: at.params,
            n_dense: at.dense,
            n_packs: at.packs,
        }
    }

    pub fn state_dim(&self) -> usize {
        self.state.dim()
    }

    pub fn latent_dim(&self) -> usize {
        self.latent.dim()
    }

    pub fn hidden_dim(&self) -> usize {
        self.hidden
    }

    /// The activation of the encoder's and decoder's hidden layers.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    pub fn state_layout(&self) -> &IsoLayout {
        &self.state
    }

    pub fn latent_layout(&self) -> &IsoLayout {
        &self.latent
    }

    pub fn n_params(&self) -> usize {
        self.n_params
    }

    /// Length of the dense weights ([`Model::expand`]).
    pub fn n_dense(&self) -> usize {
        self.n_dense
    }

    /// This model with the encoder's and decoder's products at `precision`, and the Koopman
    /// operator's weight gradient (its rollout stays f32: the rollout compounds rounding over the
    /// horizon); an error naming what the CPU lacks when it cannot run them. In bf16, only the
    /// blocks where bf16 products pay on this CPU for their sizes run them
    /// ([`crate::bf16::pays`]): a model is never slower in bf16 than in f32.
    pub fn with_precision(&self, precision: Precision) -> Result<Model<T>, KoopmanError> {
        // Only f32 runs the machine's bf16 instructions; f64 computes their exact reference.
        if T::as_f32(&[]).is_some() {
            crate::nn::precision::check(precision)?;
        }
        let m = self.clone();
        Ok(Model { enc: m.enc.with_precision(precision), dec: m.dec.with_precision(precision), ..m })
    }

    /// [`Model::with_precision`] bf16 with every block's products in bf16, whether or not they
    /// pay: for tests of the bf16 path at small sizes and for benchmarks of the rule.
    pub fn with_bf16_everywhere(&self) -> Result<Model<T>, KoopmanError> {
        let m = self.with_precision(Precision::Bf16)?;
        Ok(Model {
            enc: m.enc.with_bf16_everywhere(),
            dec: m.dec.with_bf16_everywhere(),
            k: m.k.with_bf16_everywhere(),
            ..m
        })
    }

    /// The precision of the encoder's and decoder's products.
    pub fn precision(&self) -> Precision {
        self.enc
            .ops()
            .iter()
            .find_map(|op| if let Op::Linear(l) = op { Some(l.precision()) } else { None })
            .unwrap_or_default()
    }

    pub fn encoder(&self) -> &Net<T> {
        &self.enc
    }

    pub fn decoder(&self) -> &Net<T> {
        &self.dec
    }

    /// The Koopman operator `K` (with its bias).
    pub fn koopman(&self) -> &IsoLinear {
        &self.k
    }

    fn linears(&self) -> impl Iterator<Item = &IsoLinear> {
        self.enc.linears().chain(std::iter::once(&self.k)).chain(self.dec.linears())
    }

    /// `gamma = sqrt(|Z| / |X|)`.
    pub fn gamma(&self) -> f64 {
        (self.latent_dim() as f64 / self.state_dim() as f64).sqrt()
    }

    /// Initial parameters: encoder and decoder layers random (from `rng`, by the model's
    /// [`InitScheme`]), `K` the identity with zero bias.
    pub fn init(&self, rng: &mut impl Rng) -> Vec<T> {
        let mut params = vec![T::ZERO; self.n_params];
        for net in [&self.enc, &self.dec] {
            let n = net.linears().count();
            for (i, l) in net.linears().enumerate() {
                l.init_random(&mut params, rng, self.layer_init(i + 1 == n));
            }
        }
        self.k.init_identity(&mut params);
        params
    }

    /// How an encoder or decoder layer starts (`head`: the last, linear one).
    pub fn layer_init(&self, head: bool) -> LayerInit {
        if self.equivariant {
            let weights = match self.init.equivariant_weights {
                EquivariantWeights::GeneralisedHe => WeightInit::Normal,
                EquivariantWeights::TorchUniform => LayerInit::TORCH_DEFAULT.weights,
            };
            return LayerInit { weights, bias: self.init.equivariant_bias };
        }
        let gain = match (self.init.dense, head, self.activation) {
            (DenseInit::TorchDefault, _, _) | (DenseInit::MorphoSymm, false, Activation::Elu) => {
                return LayerInit::TORCH_DEFAULT;
            }
            (DenseInit::MorphoSymm, true, _) => 1.0,
            (DenseInit::MorphoSymm, false, Activation::Relu) => std::f64::consts::SQRT_2,
        };
        LayerInit { weights: WeightInit::Uniform { gain }, bias: BiasInit::Uniform }
    }

    /// Slots of the packed weights ([`Model::pack`]).
    pub fn n_packs(&self) -> usize {
        self.n_packs
    }

    /// Packs the weights of the layers whose products run in bf16 into `packed` (`n_packs`
    /// slots), from `params` and the dense weights `dense` expanded from them: once per
    /// parameter update, after [`Model::expand`], for every product of the next step to share
    /// (see [`Weights::packed`]). Nothing for an f32 model, or for `T = f64`.
    pub fn pack(&self, params: &[T], dense: &[T], packed: &mut [PackedLhs]) {
        assert_eq!(packed.len(), self.n_packs, "packed weights");
        if let (Some(p), Some(d)) = (T::as_f32(params), T::as_f32(dense)) {
            for l in self.linears() {
                l.pack(p, d, packed);
            }
        }
    }

    /// Fills the dense weights (`n_dense` values) from `params`.
    pub fn expand(&self, params: &[T], dense: &mut [T]) {
        for l in self.linears() {
            l.expand(params, dense);
        }
    }

    /// Multiply-adds per sample of one encoder (or decoder) forward pass, counting the changes of
    /// basis: `(linear maps, changes of basis)`.
    pub fn macs_per_sample(net: &Net<T>) -> (usize, usize) {
        let mut lin = 0;
        let mut basis = 0;
        for op in net.ops() {
            match op {
                Op::Linear(l) => lin += l.macs_per_sample(),
                Op::RegularAct(b, _) => basis += 2 * b.macs_per_sample(),
                Op::Act(_) => {}
            }
        }
        (lin, basis)
    }

    /// Buffers for losses of up to `windows` windows of horizon `horizon`.
    pub fn step_work(&self, windows: usize, horizon: usize) -> StepWork<T> {
        let (b, h) = (windows, horizon);
        let (ne, nd) = (b * (h + 1), b * (2 * h + 1));
        let ld = padded(b * (2 * h + 2));
        StepWork {
            windows,
            horizon,
            z: zeros(self.latent_dim() * ld),
            dz: zeros(self.latent_dim() * ld),
            xhat: zeros(self.state_dim() * padded(nd)),
            dxhat: zeros(self.state_dim() * padded(nd)),
            targets: zeros(self.state_dim() * b * h),
            zt: zeros(self.latent_dim() * b * h),
            dzt: zeros(self.latent_dim() * b * h),
            uses: vec![0; ne],
            grad_uses: vec![0; ne],
            norms: vec![T::ZERO; ne],
            scratch: zeros(self.k.scratch_len()),
            dense: zeros(self.n_dense),
            enc: self.enc.workspace(ne),
            dec: self.dec.workspace(nd),
        }
    }

    /// Encodes the states of the feature-major `x` (`|X| x n`) into `z` (`|Z| x n`).
    pub fn encode(&self, w: Weights<'_, T>, x: MatRef<'_, T>, z: MatMut<'_, T>, ws: &mut NetWork<T>, par: Par) {
        self.enc.forward(w, x, z, ws, par);
    }

    /// Decodes latent states.
    pub fn decode(&self, w: Weights<'_, T>, z: MatRef<'_, T>, x: MatMut<'_, T>, ws: &mut NetWork<T>, par: Par) {
        self.dec.forward(w, z, x, ws, par);
    }

    /// One Koopman step `z_next = K z + b`.
    pub fn advance(&self, w: Weights<'_, T>, z: MatRef<'_, T>, z_next: MatMut<'_, T>, par: Par) {
        self.k.forward(w, z, z_next, par);
    }

    /// The loss of a whole batch (`batch.total == batch.b`), computed on the calling thread,
    /// and with `grads` its gradient, which is *added* to `grads` (zero it first for a
    /// fresh gradient). Expands the dense weights itself; the training step uses
    /// [`Model::loss_sums`] per chunk instead.
    pub fn loss(
        &self,
        params: &[T],
        grads: Option<&mut [T]>,
        batch: LossBatch<'_, T>,
        work: &mut StepWork<T>,
    ) -> LossParts {
        assert_eq!(batch.b, batch.total, "Model::loss takes a whole batch");
        let mut dense = std::mem::replace(&mut work.dense, Buf::new(64));
        self.expand(params, &mut dense);
        let sums = self.loss_sums(Weights::new(params, &dense), grads, batch, work, Par::Seq);
        work.dense = dense;
        sums.parts(batch.b, work.horizon, batch.latent_weight * self.gamma())
    }

    /// The loss sums of the windows of `batch`: the gradient (added to `grads`) is that of the
    /// mean loss of the whole batch they belong to.
    pub fn loss_sums(
        &self,
        w: Weights<'_, T>,
        grads: Option<&mut [T]>,
        LossBatch { x, states, b, total, latent_weight }: LossBatch<'_, T>,
        work: &mut StepWork<T>,
        par: Par,
    ) -> LossSums {
        let h = work.horizon;
        assert!(b <= work.windows && b >= 1);
        let (dx, dz) = (self.state_dim(), self.latent_dim());
        let n = states.count(b, h);
        assert!(n <= work.windows * (h + 1), "{n} states for {b} windows of horizon {h}");
        let (nz, nd) = (b + n + b * h, n + b * h);
        // The rows of the latent and decoded matrices start on cache lines (see `padded`).
        let (ldz, ldx) = (padded(work.windows * (2 * h + 2)), padded(work.windows * (2 * h + 1)));
        // Column blocks of the latent matrix: z_hat_0 (gathered), the encodings, z_hat_1..=H.
        let zh = |t: usize| if t == 0 { 0 } else { b + n + (t - 1) * b };
        let xm = feature_major(&x[..dx * n], dx, n);
        let col = |t: usize, j: usize| states.column(t, j, b);

        // Every window step's column, and the times each state counts in the loss.
        let (uses, grad_uses) = (&mut work.uses[..n], &mut work.grad_uses[..n]);
        uses.fill(0);
        grad_uses.fill(0);
        for t in 0..=h {
            for j in 0..b {
                let c = col(t, j);
                uses[c] += 1;
                grad_uses[c] += if t == 0 { 2 } else { 1 };
            }
        }

        self.enc.forward(w, xm, rows_mut(&mut work.z, dz, nz, ldz).subcols_mut(b, n), &mut work.enc, par);
        {
            let mut zm = rows_mut(&mut work.z, dz, nz, ldz);
            gather(&mut zm, b, |j| b + col(0, j));
        }
        for t in 1..=h {
            let (lo, hi) = rows_mut(&mut work.z, dz, nz, ldz).split_at_col_mut(zh(t));
            self.k.forward(w, lo.rb().subcols(zh(t - 1), b), hi.subcols_mut(0, b), par);
        }
        let zm = rows(&work.z, dz, nz, ldz);
        self.dec.forward(w, zm.subcols(b, nd), rows_mut(&mut work.xhat, dx, nd, ldx), &mut work.dec, par);
        // The targets of the rollout: x_t and z_t of every window, t = 1..=H, in blocks of b.
        let mut xt = rows_mut(&mut work.targets, dx, b * h, b * h);
        let mut ztm = rows_mut(&mut work.zt, dz, b * h, b * h);
        for t in 1..=h {
            copy_columns(xm, xt.rb_mut().subcols_mut((t - 1) * b, b), |j| col(t, j));
            copy_columns(zm, ztm.rb_mut().subcols_mut((t - 1) * b, b), |j| b + col(t, j));
        }
        let (xt, ztm) = (xt.rb(), ztm.rb());

        let inv = 1.0 / (total * (h + 1)) as f64;
        let coef = latent_weight * self.gamma() * inv;
        let xh = rows(&work.xhat, dx, nd, ldx);
        let norms = &mut work.norms[..];
        let mut sums = LossSums::default();
        // Reconstruction (and the prediction at t = 0): each state once, counted as often as it
        // appears.
        let (recon, first) = counted_norms(xm, xh.subcols(0, n), uses, |j| col(0, j), b, norms);
        sums.reconstruction += recon;
        sums.prediction += first;
        let Some(grads) = grads else {
            if h >= 1 {
                sums.prediction += norm_sum(xt, xh.subcols(n, b * h), norms);
                sums.latent += norm_sum(ztm, zm.subcols(b + n, b * h), norms);
            }
            return sums;
        };

        // dL/dx_hat: the reconstructions (norms still in `norms`), then the predictions.
        let mut dxh = rows_mut(&mut work.dxhat, dx, nd, ldx);
        counted_grad(xm, xh.subcols(0, n), grad_uses, inv, dxh.rb_mut().subcols_mut(0, n), norms);
        if h >= 1 {
            sums.prediction += norm_sum_grad(xt, xh.subcols(n, b * h), inv, dxh.rb_mut().subcols_mut(n, b * h), norms);
        }
        let mut dzm = rows_mut(&mut work.dz, dz, nz, ldz);
        let pass = Backprop {
            x: zm.subcols(b, nd),
            dy: rows(&work.dxhat, dx, nd, ldx),
            dx: Some((dzm.rb_mut().subcols_mut(b, nd), Accum::Replace)),
        };
        self.dec.backward(w, grads, pass, &mut work.dec, par);
        let mut dzt = rows_mut(&mut work.dzt, dz, b * h, b * h);
        if h >= 1 {
            dzt.fill(T::ZERO);
            let dzh = dzm.rb_mut().subcols_mut(b + n, b * h);
            sums.latent += norm_sum_grad_both(ztm, zm.subcols(b + n, b * h), coef, dzt.rb_mut(), dzh, norms);
        }
        // Back through the rollout: dz_hat_{t-1} += K^T dz_hat_t, dK += dz_hat_t z_hat_{t-1}^T.
        // In f32 step by step. With a bf16 encoder and decoder, dK is instead summed after the
        // sweep in two bf16 products over all the steps (operands rounded like every other
        // weight gradient's; the rollout and its input gradients stay f32): the mini-cheetah's
        // 30 products of a chunk's `b` columns each (10 when measured) cost a tenth of its bf16 step.
        dzm.rb_mut().subcols_mut(0, b).fill(T::ZERO);
        let whole_rollout = self.precision() == Precision::Bf16;
        for t in (1..=h).rev() {
            let (src, dst) = (zh(t - 1), zh(t));
            let (lo, hi) = dzm.rb_mut().split_at_col_mut(dst);
            let dprev = lo.subcols_mut(src, b);
            let dz_next = hi.rb().subcols(0, b);
            self.k.bias_backward(grads, dz_next);
            if whole_rollout {
                self.k.input_grad(w, dz_next, dprev, Accum::Add, par);
            } else {
                let pass = Backprop { x: zm.subcols(src, b), dy: dz_next, dx: Some((dprev, Accum::Add)) };
                self.k.backward(w, grads, pass, &mut work.scratch, par);
            }
        }
        if whole_rollout && h >= 1 {
            // dz_hat_t (t = 1..=H) are the last H blocks; their inputs z_hat_{t-1} are block 0
            // (t = 1) and the blocks of z_hat_1 .. z_hat_{H-1}.
            let (dzr, scratch) = (dzm.rb(), &mut work.scratch);
            self.k.weight_grads(grads, (zm.subcols(0, b), dzr.subcols(zh(1), b)), scratch, Precision::Bf16, par);
            let (x, dy) = (zm.subcols(zh(1), (h - 1) * b), dzr.subcols(zh(1) + b, (h - 1) * b));
            self.k.weight_grads(grads, (x, dy), scratch, Precision::Bf16, par);
        }
        // Every gradient that reached a window's z_t goes to the encoding it was gathered from.
        let (dz0, mut dzu) = dzm.rb_mut().split_at_col_mut(b);
        let dzu = dzu.rb_mut().subcols_mut(0, n);
        scatter_add(dz0.rb(), dzu, |j| col(0, j));
        for t in 1..=h {
            let dzu = dzm.rb_mut().subcols_mut(b, n);
            scatter_add(dzt.rb().subcols((t - 1) * b, b), dzu, |j| col(t, j));
        }
        self.enc.backward(w, grads, Backprop { x: xm, dy: dzm.rb().subcols(b, n), dx: None }, &mut work.enc, par);
        sums
    }
}

/// Copies columns `cols(j)` of `src` into column `j` of `dst`.
fn copy_columns<T: Real>(src: MatRef<'_, T>, mut dst: MatMut<'_, T>, cols: impl Fn(usize) -> usize) {
    for r in 0..src.nrows() {
        let (s, d) = (row_of(src, r), row_of_mut(dst.rb_mut(), r));
        for (j, v) in d.iter_mut().enumerate() {
            *v = s[cols(j)];
        }
    }
}

/// Copies columns `cols(j) >= b` of `m` into its columns `j < b`.
fn gather<T: Real>(m: &mut MatMut<'_, T>, b: usize, cols: impl Fn(usize) -> usize) {
    for r in 0..m.nrows() {
        let row = row_of_mut(m.rb_mut(), r);
        for j in 0..b {
            row[j] = row[cols(j)];
        }
    }
}

/// Adds column `j` of `src` into column `cols(j)` of `dst`, in the order of `j`.
fn scatter_add<T: Real>(src: MatRef<'_, T>, mut dst: MatMut<'_, T>, cols: impl Fn(usize) -> usize) {
    for r in 0..src.nrows() {
        let (s, d) = (row_of(src, r), row_of_mut(dst.rb_mut(), r));
        for (j, &v) in s.iter().enumerate() {
            d[cols(j)] += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::tests::toy_table;
    use crate::testutil::{check_grad, randn, rng};

    fn check_model_gradient(shape: &ModelShape<f64>, h: usize, b: usize, w: f64, seed: u64) {
        let model = Model::new(shape);
        let mut r = rng(seed);
        // Random parameters everywhere, K included (identity init would hide K's gradient paths).
        let params = randn(&mut r, model.n_params());
        let x = randn(&mut r, model.state_dim() * b * (h + 1));
        let mut work = model.step_work(b, h);
        let mut work2 = model.step_work(b, h);
        let mut grads = vec![0.0; model.n_params()];
        let with_grad = model.loss(&params, Some(&mut grads), LossBatch::whole(&x, b, w), &mut work);
        let without = model.loss(&params, None, LossBatch::whole(&x, b, w), &mut work2);
        assert_eq!(with_grad, without);
        check_grad(
            "model loss",
            &params,
            &grads,
            |p| model.loss(p, None, LossBatch::whole(&x, b, w), &mut work2).total,
            1e-6,
        );
    }

    /// Windows that overlap (and some that do not), their states shared: the loss and gradient
    /// are those of every window with its own states, and the gradient that of the loss.
    fn check_shared_states(shape: &ModelShape<f64>, h: usize, seed: u64) {
        let model = Model::new(shape);
        let dx = model.state_dim();
        let mut r = rng(seed);
        let params = randn(&mut r, model.n_params());
        let trajs: Vec<crate::eval::Series<f64>> =
            [12, 9].iter().map(|&len| crate::eval::Series { len, data: randn(&mut r, dx * len) }).collect();
        // Sorted: a run of neighbours, a gap, a window inside the run's span, another trajectory.
        let windows = [(0u32, 0u32), (0, 1), (0, 2), (0, 7), (0, 8), (1, 0), (1, 4)];
        let b = windows.len();
        let mut full = vec![0.0; dx * b * (h + 1)];
        crate::train::fill_batch(dx, &trajs, &windows, h, &mut full);
        let mut shared = vec![0.0; dx * b * (h + 1)];
        let mut first = vec![0u32; b];
        let count = crate::train::fill_states(dx, &trajs, &windows, h, &mut shared, &mut first);
        assert!(count < b * (h + 1), "the windows share states");
        let batch =
            LossBatch { x: &shared, states: States::Shared { first: &first, count }, b, total: b, latent_weight: 0.7 };
        let (mut work, mut work2) = (model.step_work(b, h), model.step_work(b, h));
        let (mut g_full, mut g_shared) = (vec![0.0; model.n_params()], vec![0.0; model.n_params()]);
        let l_full = model.loss(&params, Some(&mut g_full), LossBatch::whole(&full, b, 0.7), &mut work);
        let l_shared = model.loss(&params, Some(&mut g_shared), batch, &mut work2);
        assert_eq!(l_shared, model.loss(&params, None, batch, &mut work2));
        for (a, e) in
            [(l_shared.total, l_full.total), (l_shared.latent, l_full.latent), (l_shared.prediction, l_full.prediction)]
        {
            assert!((a - e).abs() <= 1e-13 * e.abs(), "shared states: loss {a} against {e}");
        }
        let scale = g_full.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        for (i, (a, e)) in g_shared.iter().zip(&g_full).enumerate() {
            assert!((a - e).abs() <= 1e-12 * scale, "shared states: gradient {i} is {a}, every state's own {e}");
        }
        check_grad(
            "model loss, shared states",
            &params,
            &g_shared,
            |p| model.loss(p, None, batch, &mut work2).total,
            1e-6,
        );
    }

    #[test]
    fn shared_states_give_the_loss_and_gradient_of_every_window() {
        for h in [1, 3] {
            check_shared_states(&small_dae(), h, 31 + h as u64);
            check_shared_states(&small_edae(), h, 41 + h as u64);
        }
    }

    /// A small DAE: state 5, latent 7, hidden 6, 3 layers.
    fn small_dae() -> ModelShape<f64> {
        ModelShape {
            state: IsoLayout::plain(5),
            latent: IsoLayout::plain(7),
            hidden: Hidden::Plain(6),
            layers: 3,
            activation: Activation::Elu,
            init: InitScheme::PAPER,
        }
    }

    /// A small eDAE of the toy group: state one copy of each irrep, latent two, hidden two
    /// regular copies, 3 layers.
    fn small_edae() -> ModelShape<f64> {
        let t = toy_table();
        let one = [1, 1, 1];
        let hid = IsoLayout::new(t.clone(), &one).repeated(2);
        let perm = hid.permutation_from_copy_major(&one, 2);
        let q = crate::nn::tests::random_orthogonal(4, 23);
        let basis = Arc::new(RegularBasis::new(4, 2, &q, perm));
        let state = IsoLayout::new(t.clone(), &[1, 1, 1]);
        ModelShape {
            latent: state.repeated(2),
            state,
            hidden: Hidden::Regular { layout: hid, basis },
            layers: 3,
            activation: Activation::Elu,
            init: InitScheme::PAPER,
        }
    }

    #[test]
    fn dae_loss_gradient() {
        let shape = small_dae();
        check_model_gradient(&shape, 3, 4, 0.7, 21);
        check_model_gradient(&shape, 1, 1, 1.0, 22);
    }

    #[test]
    fn equivariant_model_loss_gradient() {
        check_model_gradient(&small_edae(), 2, 3, 0.1, 24);
    }

    /// The gradient of the bf16 model (T = f64: exact sums of bf16-rounded operands) against
    /// the f64 one, per part: within operand rounding, and not equal (bf16 really used).
    fn check_bf16_gradient(shape: &ModelShape<f64>, h: usize, b: usize, seed: u64) {
        let model = Model::new(shape);
        // Everywhere: at these sizes the rule would keep every product in f32.
        let bf16 = model.with_bf16_everywhere().expect("bf16 available");
        let mut r = rng(seed);
        let params = randn(&mut r, model.n_params());
        let x = randn(&mut r, model.state_dim() * b * (h + 1));
        let grad = |m: &Model<f64>| {
            let mut g = vec![0.0; m.n_params()];
            m.loss(&params, Some(&mut g), LossBatch::whole(&x, b, 0.7), &mut m.step_work(b, h));
            g
        };
        let (exact, rounded) = (grad(&model), grad(&bf16));
        let parts = [
            ("koopman", model.koopman().param_range()),
            ("encoder", 0..model.koopman().param_range().start),
            ("decoder", model.koopman().param_range().end..model.n_params()),
        ];
        for (part, range) in parts {
            let (e, g) = (&exact[range.clone()], &rounded[range]);
            let diff = e.iter().zip(g).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
            let norm = e.iter().map(|a| a * a).sum::<f64>().sqrt();
            eprintln!("{part}: relative gradient error in bf16 {:.2e}", diff / norm);
            assert!(diff <= 2e-2 * norm, "{part}: {diff} against {norm}");
            assert!(diff > 0.0, "{part}: bf16 gave the f64 gradient exactly");
        }
    }

    #[test]
    fn bf16_gradients_follow_the_exact_ones() {
        // Covers K's gradient summed over the whole rollout in two products (H = 4: both the
        // first step's block and the contiguous rest; H = 1: the rest is empty). In f64 the
        // bf16 products are the exact reference, which needs no special instructions: this
        // runs on every CPU.
        check_bf16_gradient(&small_dae(), 4, 5, 31);
        check_bf16_gradient(&small_dae(), 1, 3, 32);
        check_bf16_gradient(&small_edae(), 3, 4, 33);
    }

    #[test]
    fn loss_at_identity_koopman_and_perfect_autoencoder_is_zero_for_constant_windows() {
        // Sanity of the bookkeeping: with x_t constant in t and K = I, b = 0, the prediction and
        // latent terms equal the reconstruction term and zero.
        let shape = ModelShape {
            state: IsoLayout::plain(3),
            latent: IsoLayout::plain(4),
            hidden: Hidden::Plain(5),
            layers: 2,
            activation: Activation::Relu,
            init: InitScheme::PAPER,
        };
        let model = Model::<f64>::new(&shape);
        let params = model.init(&mut rng(3));
        let (b, h) = (2, 3);
        // Feature-major, time-major columns: row f is [x_f of every window] repeated H + 1 times.
        let one = randn(&mut rng(25), 3 * b);
        let x: Vec<f64> = one.chunks_exact(b).flat_map(|row| (0..=h).flat_map(move |_| row.iter().copied())).collect();
        let mut work = model.step_work(b, h);
        let l = model.loss(&params, None, LossBatch::whole(&x, b, 1.0), &mut work);
        assert!((l.reconstruction - l.prediction).abs() < 1e-12);
        assert!(l.latent.abs() < 1e-12);
        assert!((l.total - 2.0 * l.reconstruction).abs() < 1e-12);
    }
}
