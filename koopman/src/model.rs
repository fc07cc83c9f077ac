//! The affine Koopman autoencoder: `z = enc(x)`, `z_{t+1} = K z_t + b`, `x_hat = dec(z)`, and
//! its multi-step loss with a fused forward/backward pass over a batch of windows.
//!
//! # Batch layout
//! A batch of `B` windows of `H + 1` states is one `|X| x B(H+1)` buffer, time-major: column
//! `t B + b` is `x_t` of window `b`. The encoder runs once on all `B(H+1)` columns, writing
//! `z_0..z_H` into blocks `0..=H` of the latent buffer; the rollout `z_hat_t = K z_hat_{t-1} + b`
//! (`z_hat_0 = z_0`) writes blocks `H+1..=2H`; the decoder then runs once on all `B(2H+1)`
//! latent columns (`dec(z_hat_0) = dec(z_0)` is computed once and counted in both terms).
//!
//! # Loss (SPEC 2)
//! ```text
//! L = mean_{b,t} ||x_t - dec(z_t)|| + mean_{b,t} ||x_t - dec(z_hat_t)|| + w gamma mean_{b,t} ||z_t - z_hat_t||
//! ```
//! means over the batch and `t = 0..=H`, Euclidean norms (not squared), `gamma = sqrt(|Z| / |X|)`
//! as in the reference implementation (the paper's text writes `sqrt(|X| / |Z|)`). Gradients
//! flow through both sides of every difference, through the rollout into `K`, `b` and the
//! encoder.

use std::sync::Arc;

use faer::{Accum, Par};
use rand::Rng;

use crate::loss::{norm_sum, norm_sum_grad, norm_sum_grad_both};
use crate::nn::{Activation, IsoLayout, IsoLinear, Net, NetWork, Op, RegularBasis};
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
}

/// An affine Koopman autoencoder. Parameters live in one flat vector (encoder, then `K` and its
/// bias, then decoder), owned by the caller, so the optimiser and checkpoints are plain vectors.
#[derive(Clone, Debug)]
pub struct Model<T> {
    enc: Net<T>,
    k: IsoLinear,
    dec: Net<T>,
    state: IsoLayout,
    latent: IsoLayout,
    hidden: usize,
    n_params: usize,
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

/// Buffers for one training step of up to `windows` windows of horizon `horizon`.
#[derive(Clone, Debug)]
pub struct StepWork<T> {
    windows: usize,
    horizon: usize,
    z: Vec<T>,
    dz: Vec<T>,
    xhat: Vec<T>,
    dxhat: Vec<T>,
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
    offset: &mut usize,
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
        let lin = IsoLinear::new(&prev, &out, true, *offset);
        *offset += lin.param_range().len();
        ops.push(Op::Linear(lin));
        if l + 1 < layers {
            match &basis {
                Some(b) => {
                    ops.push(Op::FromIso(b.clone()));
                    ops.push(Op::Act(activation));
                    ops.push(Op::ToIso(b.clone()));
                }
                None => ops.push(Op::Act(activation)),
            }
        }
        prev = out;
    }
    Net::new(input.dim(), ops)
}

impl<T: Real> Model<T> {
    pub fn new(shape: &ModelShape<T>) -> Model<T> {
        let mut offset = 0;
        let enc = mlp(&shape.state, &shape.latent, &shape.hidden, shape.layers, shape.activation, &mut offset);
        let k = IsoLinear::new(&shape.latent, &shape.latent, true, offset);
        offset += k.param_range().len();
        let dec = mlp(&shape.latent, &shape.state, &shape.hidden, shape.layers, shape.activation, &mut offset);
        Model {
            enc,
            k,
            dec,
            state: shape.state.clone(),
            latent: shape.latent.clone(),
            hidden: shape.hidden.width(),
            n_params: offset,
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

    pub fn state_layout(&self) -> &IsoLayout {
        &self.state
    }

    pub fn latent_layout(&self) -> &IsoLayout {
        &self.latent
    }

    pub fn n_params(&self) -> usize {
        self.n_params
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

    /// `gamma = sqrt(|Z| / |X|)`.
    pub fn gamma(&self) -> f64 {
        (self.latent_dim() as f64 / self.state_dim() as f64).sqrt()
    }

    /// Initial parameters: encoder and decoder layers random (from `rng`), `K` the identity
    /// with zero bias.
    pub fn init(&self, rng: &mut impl Rng) -> Vec<T> {
        let mut params = vec![T::ZERO; self.n_params];
        for l in self.enc.linears() {
            l.init_random(&mut params, rng);
        }
        for l in self.dec.linears() {
            l.init_random(&mut params, rng);
        }
        self.k.init_identity(&mut params);
        params
    }

    /// Multiply-adds per sample of one encoder (or decoder) forward pass, counting the changes of
    /// basis: `(linear maps, changes of basis)`.
    pub fn macs_per_sample(net: &Net<T>) -> (usize, usize) {
        let mut lin = 0;
        let mut basis = 0;
        for op in net.ops() {
            match op {
                Op::Linear(l) => lin += l.macs_per_sample(),
                Op::ToIso(b) | Op::FromIso(b) => basis += b.macs_per_sample(),
                Op::Act(_) => {}
            }
        }
        (lin, basis)
    }

    /// Buffers for steps of up to `windows` windows of horizon `horizon`.
    pub fn step_work(&self, windows: usize, horizon: usize) -> StepWork<T> {
        let ne = windows * (horizon + 1);
        let nd = windows * (2 * horizon + 1);
        StepWork {
            windows,
            horizon,
            z: vec![T::ZERO; self.latent_dim() * nd],
            dz: vec![T::ZERO; self.latent_dim() * nd],
            xhat: vec![T::ZERO; self.state_dim() * nd],
            dxhat: vec![T::ZERO; self.state_dim() * nd],
            enc: self.enc.workspace(ne),
            dec: self.dec.workspace(nd),
        }
    }

    /// Encodes `n` states (`|X| x n`) into `z` (`|Z| x n`).
    pub fn encode(&self, params: &[T], x: &[T], z: &mut [T], n: usize, ws: &mut NetWork<T>, par: Par) {
        self.enc.forward(params, x, z, n, ws, par);
    }

    /// Decodes `n` latent states.
    pub fn decode(&self, params: &[T], z: &[T], x: &mut [T], n: usize, ws: &mut NetWork<T>, par: Par) {
        self.dec.forward(params, z, x, n, ws, par);
    }

    /// One Koopman step `z_next = K z + b` for `n` latent states.
    pub fn advance(&self, params: &[T], z: &[T], z_next: &mut [T], n: usize, par: Par) {
        self.k.forward(params, z, z_next, n, par);
    }

    /// The loss of a batch of `b` windows (`x`: `|X| x b(H+1)`, time-major), and with `grads`
    /// its gradient, which is *added* to `grads` (zero it first for a fresh gradient).
    pub fn loss(
        &self,
        params: &[T],
        grads: Option<&mut [T]>,
        x: &[T],
        b: usize,
        latent_weight: f64,
        work: &mut StepWork<T>,
        par: Par,
    ) -> LossParts {
        let h = work.horizon;
        assert!(b <= work.windows && b >= 1);
        let (dx, dz) = (self.state_dim(), self.latent_dim());
        let ne = b * (h + 1);
        let nd = b * (2 * h + 1);
        // Block `t` of a latent or decoded buffer: columns t b .. (t + 1) b.
        let zb = |t: usize| if t == 0 { 0 } else { h + t };
        let (sx, sz) = (dx * b, dz * b);

        self.enc.forward(params, &x[..dx * ne], &mut work.z[..dz * ne], ne, &mut work.enc, par);
        for t in 1..=h {
            let (src, dst) = (zb(t - 1), zb(t));
            let (lo, hi) = work.z.split_at_mut(dst * sz);
            self.k.forward(params, &lo[src * sz..(src + 1) * sz], &mut hi[..sz], b, par);
        }
        self.dec.forward(params, &work.z[..dz * nd], &mut work.xhat[..dx * nd], nd, &mut work.dec, par);

        let inv = 1.0 / ne as f64;
        let coef = latent_weight * self.gamma() * inv;
        let xt = |t: usize| &x[t * sx..(t + 1) * sx];
        let mut recon = 0.0;
        let mut pred = 0.0;
        let mut lat = 0.0;
        let Some(grads) = grads else {
            for t in 0..=h {
                let r = norm_sum(xt(t), &work.xhat[t * sx..(t + 1) * sx], dx, b);
                recon += r;
                if t == 0 {
                    pred += r;
                } else {
                    pred += norm_sum(xt(t), &work.xhat[(h + t) * sx..(h + t + 1) * sx], dx, b);
                    lat += norm_sum(&work.z[t * sz..(t + 1) * sz], &work.z[(h + t) * sz..(h + t + 1) * sz], dz, b);
                }
            }
            return parts(recon, pred, lat, inv, coef);
        };

        // dL/dx_hat: block 0 serves both the reconstruction and the prediction term.
        for t in 0..=h {
            let scale = if t == 0 { 2.0 * inv } else { inv };
            let r = norm_sum_grad(xt(t), &work.xhat[t * sx..(t + 1) * sx], dx, b, scale, &mut work.dxhat[t * sx..(t + 1) * sx]);
            recon += r;
            if t == 0 {
                pred += r;
            } else {
                let blk = (h + t) * sx..(h + t + 1) * sx;
                pred += norm_sum_grad(xt(t), &work.xhat[blk.clone()], dx, b, inv, &mut work.dxhat[blk]);
            }
        }
        self.dec.backward(
            params,
            grads,
            &work.z[..dz * nd],
            &work.dxhat[..dx * nd],
            Some(&mut work.dz[..dz * nd]),
            nd,
            &mut work.dec,
            par,
        );
        for t in 1..=h {
            let (lo, hi) = work.dz.split_at_mut((h + t) * sz);
            lat += norm_sum_grad_both(
                &work.z[t * sz..(t + 1) * sz],
                &work.z[(h + t) * sz..(h + t + 1) * sz],
                dz,
                b,
                coef,
                &mut lo[t * sz..(t + 1) * sz],
                &mut hi[..sz],
            );
        }
        // Back through the rollout: dz_hat_{t-1} += K^T dz_hat_t, dK += dz_hat_t z_hat_{t-1}^T.
        for t in (1..=h).rev() {
            let (src, dst) = (zb(t - 1), zb(t));
            let (lo, hi) = work.dz.split_at_mut(dst * sz);
            self.k.backward(
                params,
                grads,
                &work.z[src * sz..(src + 1) * sz],
                &hi[..sz],
                Some((&mut lo[src * sz..(src + 1) * sz], Accum::Add)),
                b,
                par,
            );
        }
        self.enc.backward(params, grads, &x[..dx * ne], &work.dz[..dz * ne], None, ne, &mut work.enc, par);
        parts(recon, pred, lat, inv, coef)
    }
}

fn parts(recon: f64, pred: f64, lat: f64, inv: f64, coef: f64) -> LossParts {
    LossParts {
        total: recon * inv + pred * inv + lat * coef,
        reconstruction: recon * inv,
        prediction: pred * inv,
        latent: lat * inv,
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
        let with_grad = model.loss(&params, Some(&mut grads), &x, b, w, &mut work, Par::Seq);
        let without = model.loss(&params, None, &x, b, w, &mut work2, Par::Seq);
        assert_eq!(with_grad, without);
        check_grad("model loss", &params, &grads, |p| model.loss(p, None, &x, b, w, &mut work2, Par::Seq).total, 1e-6);
    }

    #[test]
    fn dae_loss_gradient() {
        let shape = ModelShape {
            state: IsoLayout::plain(5),
            latent: IsoLayout::plain(7),
            hidden: Hidden::Plain(6),
            layers: 3,
            activation: Activation::Elu,
        };
        check_model_gradient(&shape, 3, 4, 0.7, 21);
        check_model_gradient(&shape, 1, 1, 1.0, 22);
    }

    #[test]
    fn equivariant_model_loss_gradient() {
        let t = toy_table();
        let one = [1, 1, 1];
        let hid = IsoLayout::new(t.clone(), &one).repeated(2);
        let perm = hid.permutation_from_copy_major(&one, 2);
        let q = crate::nn::tests::random_orthogonal(4, 23);
        let basis = Arc::new(RegularBasis::new(4, 2, &q, perm));
        let state = IsoLayout::new(t.clone(), &[1, 1, 1]);
        let shape = ModelShape {
            latent: state.repeated(2),
            state,
            hidden: Hidden::Regular { layout: hid, basis },
            layers: 3,
            activation: Activation::Elu,
        };
        check_model_gradient(&shape, 2, 3, 0.1, 24);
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
        };
        let model = Model::<f64>::new(&shape);
        let params = model.init(&mut rng(3));
        let (b, h) = (2, 3);
        let one = randn(&mut rng(25), 3 * b);
        let x: Vec<f64> = (0..=h).flat_map(|_| one.iter().copied()).collect();
        let mut work = model.step_work(b, h);
        let l = model.loss(&params, None, &x, b, 1.0, &mut work, Par::Seq);
        assert!((l.reconstruction - l.prediction).abs() < 1e-12);
        assert!(l.latent.abs() < 1e-12);
        assert!((l.total - 2.0 * l.reconstruction).abs() < 1e-12);
    }
}
