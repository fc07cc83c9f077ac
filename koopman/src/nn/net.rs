//! A feed-forward network as a list of operations with hand-written backward passes, run on a
//! whole batch (`n` feature-major columns) at once in caller-owned buffers.

use std::sync::Arc;

use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};

use super::act::{Activation, ActivationFn};
use super::basis::RegularBasis;
use super::linear::{Backprop, IsoLinear, Weights};
use super::mat::{Buf, padded, rows, rows_mut, zeros};
use crate::real::Real;

/// One operation of a [`Net`].
#[derive(Clone, Debug)]
pub enum Op<T> {
    /// An equivariant (or, for the trivial group, dense) linear map with bias.
    Linear(IsoLinear),
    /// A pointwise activation, in place (after a linear map; a bias covering every row is
    /// fused into the same pass, forward and backward).
    Act(Activation),
    /// Copies of the regular representation: to the group-element basis, the activation, back
    /// to the isotypic basis, fused (after a linear map).
    RegularAct(Arc<RegularBasis<T>>, Activation),
}

/// What follows a linear map.
#[derive(Clone, Debug)]
enum After<T> {
    Head,
    Act(Activation),
    Regular(Arc<RegularBasis<T>>, Activation),
}

/// A network: linear maps, each followed by an activation except the last. The input and the
/// output live in caller buffers; every intermediate value lives in a [`NetWork`] buffer and is
/// kept for the backward pass (an activation's derivative is a function of its output).
#[derive(Clone, Debug)]
pub struct Net<T> {
    ops: Vec<Op<T>>,
    stages: Vec<(IsoLinear, After<T>)>,
    input_dim: usize,
    output_dim: usize,
}

/// The buffers of one [`Net`] for batches of at most `cap` samples. Allocated once; a forward
/// or backward pass allocates nothing.
#[derive(Clone, Debug)]
pub struct NetWork<T> {
    /// Per hidden stage: its output (the next stage's input).
    vals: Vec<Buf<T>>,
    /// Per hidden stage with a regular activation: the activation's output in the
    /// group-element basis (empty otherwise).
    grps: Vec<Buf<T>>,
    /// The pre-activation of a regular stage (not kept).
    pre: Buf<T>,
    ga: Buf<T>,
    gb: Buf<T>,
    scratch: Buf<T>,
    cap: usize,
}

impl<T> NetWork<T> {
    pub fn capacity(&self) -> usize {
        self.cap
    }
}

impl<T: Real> Net<T> {
    /// `ops`: linear maps, each but the last followed by one activation, with consistent
    /// dimensions.
    pub fn new(input_dim: usize, ops: Vec<Op<T>>) -> Net<T> {
        let mut stages = Vec::new();
        let mut d = input_dim;
        let mut i = 0;
        while i < ops.len() {
            let Op::Linear(l) = &ops[i] else { panic!("op {i}: an activation must follow a linear map") };
            assert_eq!(l.dim_in(), d, "op {i}: input dimension");
            d = l.dim_out();
            let after = match ops.get(i + 1) {
                None => After::Head,
                Some(Op::Linear(_)) => panic!("op {}: two linear maps in a row", i + 1),
                Some(Op::Act(a)) => After::Act(*a),
                Some(Op::RegularAct(b, a)) => {
                    assert_eq!(b.dim(), d, "op {}: dimension of the regular copies", i + 1);
                    After::Regular(b.clone(), *a)
                }
            };
            i += if matches!(after, After::Head) { 1 } else { 2 };
            let last = i >= ops.len();
            assert_eq!(last, matches!(after, After::Head), "a net ends with a linear map");
            stages.push((l.clone(), after));
        }
        assert!(!stages.is_empty(), "a net needs a linear map");
        Net { ops, stages, input_dim, output_dim: d }
    }

    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    pub fn output_dim(&self) -> usize {
        self.output_dim
    }

    /// This net with the products of every linear map at `precision`.
    pub(crate) fn with_precision(self, precision: super::Precision) -> Net<T> {
        self.map_linears(|l| l.with_precision(precision))
    }

    /// This net with every block of every linear map in bf16 when its precision is bf16,
    /// whether or not it pays ([`IsoLinear::with_bf16_everywhere`]).
    pub(crate) fn with_bf16_everywhere(self) -> Net<T> {
        self.map_linears(IsoLinear::with_bf16_everywhere)
    }

    fn map_linears(self, f: impl Fn(IsoLinear) -> IsoLinear) -> Net<T> {
        let ops = self
            .ops
            .into_iter()
            .map(|op| match op {
                Op::Linear(l) => Op::Linear(f(l)),
                other => other,
            })
            .collect();
        let stages = self.stages.into_iter().map(|(l, after)| (f(l), after)).collect();
        Net { ops, stages, ..self }
    }

    pub fn ops(&self) -> &[Op<T>] {
        &self.ops
    }

    /// The linear maps, in order.
    pub fn linears(&self) -> impl Iterator<Item = &IsoLinear> {
        self.stages.iter().map(|(l, _)| l)
    }

    /// Buffers for batches of up to `cap` samples.
    pub fn workspace(&self, cap: usize) -> NetWork<T> {
        let hidden = &self.stages[..self.stages.len() - 1];
        let ld = padded(cap);
        let gdim = self.stages.iter().map(|(l, _)| l.dim_in().max(l.dim_out())).max().unwrap_or(0);
        let pre =
            hidden.iter().filter(|(_, a)| matches!(a, After::Regular(..))).map(|(l, _)| l.dim_out()).max().unwrap_or(0);
        NetWork {
            vals: hidden.iter().map(|(l, _)| zeros(l.dim_out() * ld)).collect(),
            grps: hidden
                .iter()
                .map(|(l, a)| if matches!(a, After::Regular(..)) { zeros(l.dim_out() * ld) } else { Buf::new(64) })
                .collect(),
            pre: zeros(pre * ld),
            ga: zeros(gdim * ld),
            gb: zeros(gdim * ld),
            scratch: zeros(self.stages.iter().map(|(l, _)| l.scratch_len()).max().unwrap_or(0)),
            cap,
        }
    }

    /// Forward pass of the `n <= cap` samples of the feature-major `x` (`input_dim x n`) into
    /// `y` (`output_dim x n`).
    pub fn forward(&self, w: Weights<'_, T>, x: MatRef<'_, T>, y: MatMut<'_, T>, ws: &mut NetWork<T>, par: Par) {
        let n = x.ncols();
        assert!(n <= ws.cap, "batch of {n} exceeds the workspace capacity {}", ws.cap);
        let ld = padded(n);
        let NetWork { vals, grps, pre, .. } = ws;
        let mut y = Some(y);
        for (l, (lin, after)) in self.stages.iter().enumerate() {
            let dout = lin.dim_out();
            let (prev, rest) = vals.split_at_mut(l);
            let inp = if l == 0 { x } else { rows(&prev[l - 1], lin.dim_in(), n, ld) };
            match after {
                After::Head => lin.forward(w, inp, y.take().expect("one head"), par),
                After::Act(a) => {
                    let out = &mut rest[0][..dout * ld];
                    lin.products(w, inp, rows_mut(out, dout, n, ld), par);
                    match full_bias(lin, w.params) {
                        Some(b) => a.forward_rows(out, n, ld, Some(b)),
                        None => {
                            lin.add_bias(w.params, rows_mut(out, dout, n, ld));
                            a.forward_rows(out, n, ld, None);
                        }
                    }
                }
                After::Regular(basis, a) => {
                    let p = &mut pre[..dout * ld];
                    lin.products(w, inp, rows_mut(p, dout, n, ld), par);
                    lin.add_bias(w.params, rows_mut(p, dout, n, ld));
                    basis.act_forward(*a, p, &mut grps[l], &mut rest[0], (n, ld));
                }
            }
        }
    }

    /// Backward pass after [`Net::forward`] on the same `x` and `ws`: accumulates parameter
    /// gradients into `grads` from `pass` (the forward input `x` and `dy = dL/dy`) and writes or
    /// adds `dL/dx` into `pass.dx` when given.
    pub fn backward(&self, w: Weights<'_, T>, grads: &mut [T], pass: Backprop<'_, T>, ws: &mut NetWork<T>, par: Par) {
        let Backprop { x, dy, mut dx } = pass;
        let n = x.ncols();
        assert!(n <= ws.cap && dy.ncols() == n);
        let ld = padded(n);
        let NetWork { vals, grps, ga, gb, scratch, .. } = ws;
        // Where the gradient at the output of the stage being processed lives.
        let mut loc = Loc::Caller;
        for (l, (lin, after)) in self.stages.iter().enumerate().rev() {
            let (din, dout) = (lin.dim_in(), lin.dim_out());
            let inp = if l == 0 { x } else { rows(&vals[l - 1], din, n, ld) };
            // 1. The gradient at the linear map's output (`at`), and whether its bias gradient
            // is done.
            let mut fused = false;
            let at = match after {
                After::Head => Loc::Caller,
                After::Act(a) => {
                    let g = &mut loc.get_mut(ga, gb)[..dout * ld];
                    let y = &vals[l][..dout * ld];
                    match lin.bias() {
                        Some((0, len, off)) if len == dout => {
                            a.backward_rows(y, g, n, ld, Some(&mut grads[off..off + len]));
                            fused = true;
                        }
                        _ => a.backward_rows(y, g, n, ld, None),
                    }
                    loc
                }
                After::Regular(basis, a) => {
                    let (src, dst) = if loc == Loc::A { (&*ga, &mut *gb) } else { (&*gb, &mut *ga) };
                    basis.act_backward(*a, &grps[l], &src[..dout * ld], &mut dst[..dout * ld], (n, ld));
                    loc.other()
                }
            };
            // 2. The linear map, its input gradient into the other buffer.
            let next = at.other();
            let (glin, free): (MatRef<'_, T>, &mut Buf<T>) = match at {
                Loc::Caller => (dy, &mut *ga),
                Loc::A => (rows(ga, dout, n, ld), &mut *gb),
                Loc::B => (rows(gb, dout, n, ld), &mut *ga),
            };
            let target = if l == 0 {
                dx.as_mut().map(|(d, mode)| (d.rb_mut(), *mode))
            } else {
                Some((rows_mut(free, din, n, ld), Accum::Replace))
            };
            if !fused {
                lin.bias_backward(grads, glin);
            }
            lin.backward(w, grads, Backprop { x: inp, dy: glin, dx: target }, scratch, par);
            loc = next;
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Loc {
    Caller,
    A,
    B,
}

impl Loc {
    fn other(self) -> Loc {
        if self == Loc::A { Loc::B } else { Loc::A }
    }

    fn get_mut<'a, T>(self, a: &'a mut Buf<T>, b: &'a mut Buf<T>) -> &'a mut Buf<T> {
        match self {
            Loc::A => a,
            Loc::B => b,
            Loc::Caller => unreachable!("an activation's gradient lives in a net buffer"),
        }
    }
}

/// The bias of `lin` when it covers every output row (a dense layer).
fn full_bias<'a, T>(lin: &IsoLinear, params: &'a [T]) -> Option<&'a [T]> {
    match lin.bias() {
        Some((0, len, off)) if len == lin.dim_out() => Some(&params[off..off + len]),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::tests::plain_net;

    /// Every row of every work buffer starts on a cache line, whatever the batch: the bf16 tile
    /// loads and stores of rows that straddle lines run at a third of the speed.
    #[test]
    fn work_buffer_rows_start_on_cache_lines() {
        let (net, _) = plain_net::<f32>(&[46, 256, 256, 230], &[Activation::Relu, Activation::Relu]);
        for cap in [1, 310, 610, 640] {
            let ws = net.workspace(cap);
            let ld = padded(cap);
            assert_eq!(ld % 16, 0);
            for buf in ws.vals.iter().chain([&ws.ga, &ws.gb]) {
                assert!(buf.len() >= 256 * ld, "cap {cap}: rows of {ld}");
                for r in 0..256 {
                    assert_eq!(buf[r * ld..].as_ptr() as usize % 64, 0, "cap {cap}, row {r}");
                }
            }
        }
    }
}
