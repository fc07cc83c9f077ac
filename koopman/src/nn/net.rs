//! A feed-forward network as a list of operations with hand-written backward passes, run on a
//! whole batch (`n` columns) at once in caller-owned buffers.

use std::sync::Arc;

use faer::{Accum, Par};

use super::act::Activation;
use super::basis::RegularBasis;
use super::linear::IsoLinear;
use super::mat::pair;
use crate::real::Real;

/// One operation of a [`Net`].
#[derive(Clone, Debug)]
pub enum Op<T> {
    /// An equivariant (or, for the trivial group, dense) linear map with bias.
    Linear(IsoLinear),
    /// A pointwise activation, in place.
    Act(Activation),
    /// Copies of the regular representation: group-element basis to isotypic basis.
    ToIso(Arc<RegularBasis<T>>),
    /// Copies of the regular representation: isotypic basis to group-element basis.
    FromIso(Arc<RegularBasis<T>>),
}

/// A network: operations applied in order. The input and the output live in caller buffers;
/// every intermediate value lives in a [`NetWork`] buffer and is kept for the backward pass
/// (activations overwrite their input: their derivative is a function of their output).
#[derive(Clone, Debug)]
pub struct Net<T> {
    ops: Vec<Op<T>>,
    /// Dimension of value `i` (value 0 = input, value `ops.len()` = output).
    dims: Vec<usize>,
    /// Buffer holding value `i`, `None` for the caller's input and output.
    buf: Vec<Option<usize>>,
    buf_dims: Vec<usize>,
    tmp_dim: usize,
}

/// The buffers of one [`Net`] for batches of at most `cap` samples. Allocated once; a forward
/// or backward pass allocates nothing.
#[derive(Clone, Debug)]
pub struct NetWork<T> {
    bufs: Vec<Vec<T>>,
    ga: Vec<T>,
    gb: Vec<T>,
    tmp: Vec<T>,
    cap: usize,
}

impl<T> NetWork<T> {
    pub fn capacity(&self) -> usize {
        self.cap
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Grad {
    Caller,
    A,
    B,
}

impl<T: Real> Net<T> {
    /// `ops` must start and end with a linear map and have consistent dimensions.
    pub fn new(input_dim: usize, ops: Vec<Op<T>>) -> Net<T> {
        assert!(matches!(ops.first(), Some(Op::Linear(_))), "a net starts with a linear map");
        assert!(matches!(ops.last(), Some(Op::Linear(_))), "a net ends with a linear map");
        let mut dims = vec![input_dim];
        let mut buf = vec![None];
        let mut buf_dims = Vec::new();
        let mut tmp_dim = 0;
        let last = ops.len();
        for (i, op) in ops.iter().enumerate() {
            let d = *dims.last().unwrap();
            let out = match op {
                Op::Linear(l) => {
                    assert_eq!(l.dim_in(), d, "op {i}: input dimension");
                    l.dim_out()
                }
                Op::Act(_) => d,
                Op::ToIso(b) | Op::FromIso(b) => {
                    assert_eq!(b.dim(), d, "op {i}: input dimension");
                    tmp_dim = tmp_dim.max(d);
                    d
                }
            };
            dims.push(out);
            if i + 1 == last {
                buf.push(None);
            } else if matches!(op, Op::Act(_)) {
                buf.push(buf[i]);
            } else {
                buf.push(Some(buf_dims.len()));
                buf_dims.push(out);
            }
        }
        Net { ops, dims, buf, buf_dims, tmp_dim }
    }

    pub fn input_dim(&self) -> usize {
        self.dims[0]
    }

    pub fn output_dim(&self) -> usize {
        *self.dims.last().unwrap()
    }

    pub fn ops(&self) -> &[Op<T>] {
        &self.ops
    }

    /// The linear maps, in order.
    pub fn linears(&self) -> impl Iterator<Item = &IsoLinear> {
        self.ops.iter().filter_map(|op| match op {
            Op::Linear(l) => Some(l),
            _ => None,
        })
    }

    /// Buffers for batches of up to `cap` samples.
    pub fn workspace(&self, cap: usize) -> NetWork<T> {
        let gdim = self.dims.iter().copied().max().unwrap_or(0);
        NetWork {
            bufs: self.buf_dims.iter().map(|&d| vec![T::ZERO; d * cap]).collect(),
            ga: vec![T::ZERO; gdim * cap],
            gb: vec![T::ZERO; gdim * cap],
            tmp: vec![T::ZERO; self.tmp_dim * cap],
            cap,
        }
    }

    /// Forward pass of `n <= cap` samples: `x` is `input_dim x n`, `y` receives
    /// `output_dim x n`.
    pub fn forward(&self, params: &[T], x: &[T], y: &mut [T], n: usize, ws: &mut NetWork<T>, par: Par) {
        assert!(n <= ws.cap, "batch of {n} exceeds the workspace capacity {}", ws.cap);
        let NetWork { bufs, tmp, .. } = ws;
        for (i, op) in self.ops.iter().enumerate() {
            let dout = self.dims[i + 1];
            if let Op::Act(a) = op {
                let b = self.buf[i + 1].expect("activations act on internal buffers");
                a.forward(&mut bufs[b][..dout * n]);
                continue;
            }
            let (inp, out): (&[T], &mut [T]) = match (self.buf[i], self.buf[i + 1]) {
                (None, None) => (x, &mut *y),
                (None, Some(bo)) => (x, &mut bufs[bo]),
                (Some(bi), None) => (&bufs[bi], &mut *y),
                (Some(bi), Some(bo)) => pair(bufs, bi, bo),
            };
            match op {
                Op::Linear(l) => l.forward(params, inp, out, n, par),
                Op::ToIso(b) => b.to_iso(inp, out, tmp, n, par),
                Op::FromIso(b) => b.from_iso(inp, out, tmp, n, par),
                Op::Act(_) => unreachable!(),
            }
        }
    }

    /// Backward pass after [`Net::forward`] on the same `x` and `ws`: accumulates parameter
    /// gradients into `grads` from `dy = dL/dy` and writes `dL/dx` into `dx` when given.
    pub fn backward(
        &self,
        params: &[T],
        grads: &mut [T],
        x: &[T],
        dy: &[T],
        mut dx: Option<&mut [T]>,
        n: usize,
        ws: &mut NetWork<T>,
        par: Par,
    ) {
        assert!(n <= ws.cap);
        let NetWork { bufs, ga, gb, tmp, .. } = ws;
        let mut cur = Grad::Caller;
        for (i, op) in self.ops.iter().enumerate().rev() {
            let din = self.dims[i];
            if let Op::Act(a) = op {
                let y = &bufs[self.buf[i + 1].unwrap()][..din * n];
                let g = match cur {
                    Grad::A => &mut ga[..din * n],
                    Grad::B => &mut gb[..din * n],
                    Grad::Caller => unreachable!("a net ends with a linear map"),
                };
                a.backward(y, g);
                continue;
            }
            let (gout, gdst): (&[T], Option<&mut [T]>) = {
                let to_caller = i == 0;
                match cur {
                    Grad::Caller => (dy, if to_caller { dx.as_deref_mut() } else { Some(&mut ga[..]) }),
                    Grad::A => (&ga[..], if to_caller { dx.as_deref_mut() } else { Some(&mut gb[..]) }),
                    Grad::B => (&gb[..], if to_caller { dx.as_deref_mut() } else { Some(&mut ga[..]) }),
                }
            };
            let next = match cur {
                Grad::Caller | Grad::B => Grad::A,
                Grad::A => Grad::B,
            };
            match op {
                Op::Linear(l) => {
                    let xin: &[T] = match self.buf[i] {
                        None => x,
                        Some(b) => &bufs[b],
                    };
                    l.backward(params, grads, xin, gout, gdst.map(|d| (d, Accum::Replace)), n, par);
                }
                // The changes of basis are orthogonal: the gradient moves back with the inverse.
                Op::ToIso(b) => {
                    if let Some(d) = gdst {
                        b.from_iso(gout, d, tmp, n, par);
                    }
                }
                Op::FromIso(b) => {
                    if let Some(d) = gdst {
                        b.to_iso(gout, d, tmp, n, par);
                    }
                }
                Op::Act(_) => unreachable!(),
            }
            cur = next;
        }
    }
}
