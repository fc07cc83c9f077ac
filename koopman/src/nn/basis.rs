//! Moving copies of the regular representation between the group-element basis (where the
//! pointwise activations are equivariant) and the isotypic basis (where the linear maps are
//! block-diagonal).
//!
//! For `C` copies of the regular representation of a group of order `G`, coordinate `c G + g`
//! of the group-element basis is element `g` of copy `c`. The isotypic coordinates of one copy
//! are `Q^T x_c`, with `Q` the (copy-major) isotypic basis of the regular representation; the
//! isotypic coordinate `r` of copy `c` lives in row `perm[c G + r]` of the component-major
//! [`IsoLayout`](super::IsoLayout). Cost per sample of one change: `C G^2` multiply-adds,
//! against `(C G)^2` for a dense layer of the same width.
//!
//! In a network the change of basis only ever surrounds an activation, so the hot path is the
//! fused [`RegularBasis::act_forward`] / [`RegularBasis::act_backward`]: per copy and vector of
//! samples, the `G` coordinates are gathered from their rows (the permutation costs nothing: it
//! is the choice of rows to load), changed to the group-element basis, activated, stored for
//! the backward pass, changed back and scattered, all in registers.

use super::act::{Activation, ActivationFn};
use super::simd;
use crate::real::Real;

#[derive(Clone, Debug)]
pub struct RegularBasis<T> {
    order: usize,
    copies: usize,
    /// `Q` (`G x G`, column-major): its columns are the isotypic basis of one regular copy in
    /// copy-major order.
    q: Vec<T>,
    /// `perm[c G + r]`: the row of the component-major layout holding isotypic coordinate `r`
    /// of copy `c`.
    perm: Vec<usize>,
}

impl<T: Real> RegularBasis<T> {
    /// `q`: the `G x G` orthogonal isotypic basis of the regular representation (column-major);
    /// `perm`: see the field documentation (from
    /// [`IsoLayout::permutation_from_copy_major`](super::IsoLayout::permutation_from_copy_major)).
    pub fn new(order: usize, copies: usize, q: &[f64], perm: Vec<usize>) -> RegularBasis<T> {
        assert_eq!(q.len(), order * order);
        assert_eq!(perm.len(), order * copies);
        RegularBasis { order, copies, q: q.iter().map(|&v| T::of(v)).collect(), perm }
    }

    pub fn dim(&self) -> usize {
        self.order * self.copies
    }

    /// Multiply-adds per sample of one change of basis.
    pub fn macs_per_sample(&self) -> usize {
        self.copies * self.order * self.order
    }

    /// `Q[g][r]`.
    #[inline]
    fn qv(&self, g: usize, r: usize) -> T {
        self.q[r * self.order + g]
    }

    /// Group-element basis `x` to isotypic `y`, both feature-major `dim x n`.
    pub fn to_iso(&self, x: &[T], y: &mut [T], n: usize) {
        let g = self.order;
        for (c, p) in self.perm.chunks_exact(g).enumerate() {
            for (r, &row) in p.iter().enumerate() {
                let out = &mut y[row * n..(row + 1) * n];
                out.fill(T::ZERO);
                for e in 0..g {
                    let w = self.qv(e, r);
                    for (o, &v) in out.iter_mut().zip(&x[(c * g + e) * n..(c * g + e + 1) * n]) {
                        *o += w * v;
                    }
                }
            }
        }
    }

    /// Isotypic `y` to group-element basis `x`, both feature-major `dim x n`.
    pub fn from_iso(&self, y: &[T], x: &mut [T], n: usize) {
        let g = self.order;
        for (c, p) in self.perm.chunks_exact(g).enumerate() {
            for e in 0..g {
                let out = &mut x[(c * g + e) * n..(c * g + e + 1) * n];
                out.fill(T::ZERO);
                for (r, &row) in p.iter().enumerate() {
                    let w = self.qv(e, r);
                    for (o, &v) in out.iter_mut().zip(&y[row * n..(row + 1) * n]) {
                        *o += w * v;
                    }
                }
            }
        }
    }

    /// `out = to_iso(act(from_iso(x)))` for `n` samples (feature-major `dim x n`, rows `ld >= n`
    /// values apart), keeping the activation's output `y` (group-element basis) for
    /// [`RegularBasis::act_backward`].
    pub fn act_forward(&self, a: Activation, x: &[T], y: &mut [T], out: &mut [T], (n, ld): (usize, usize)) {
        let d = self.dim() * ld;
        let (x, y, out) = (&x[..d], &mut y[..d], &mut out[..d]);
        if self.order <= simd::MAX_ORDER
            && let (Some(q), Some(x32), Some(y32), Some(o32)) =
                (T::as_f32(&self.q), T::as_f32(x), T::as_f32_mut(y), T::as_f32_mut(out))
        {
            return simd::basis_act_forward(
                simd::BasisRef { order: self.order, q, perm: &self.perm },
                (n, ld),
                a,
                x32,
                y32,
                o32,
            );
        }
        self.scalar(x, out, (n, ld), |i, v| {
            let r = a.apply(v);
            y[i] = r;
            r
        });
    }

    /// The gradient at the input of [`RegularBasis::act_forward`] from the gradient `dout` at
    /// its output and the kept activations `y`.
    pub fn act_backward(&self, a: Activation, y: &[T], dout: &[T], din: &mut [T], (n, ld): (usize, usize)) {
        let d = self.dim() * ld;
        let (y, dout, din) = (&y[..d], &dout[..d], &mut din[..d]);
        if self.order <= simd::MAX_ORDER
            && let (Some(q), Some(y32), Some(g32), Some(d32)) =
                (T::as_f32(&self.q), T::as_f32(y), T::as_f32(dout), T::as_f32_mut(din))
        {
            return simd::basis_act_backward(
                simd::BasisRef { order: self.order, q, perm: &self.perm },
                (n, ld),
                a,
                y32,
                g32,
                d32,
            );
        }
        // The orthogonal changes move gradients back with their inverses: Q then Q^T again.
        self.scalar(dout, din, (n, ld), |i, v| a.grad_at(y[i], v));
    }

    /// The scalar reference of the fused kernels: `a = Q v` per copy and sample, `a = f(i, a)`
    /// with `i` the index of the value in the group-element buffer, `out = Q^T a`. Allocates a
    /// buffer for groups of order above 64 only.
    fn scalar(&self, src: &[T], out: &mut [T], (n, ld): (usize, usize), mut f: impl FnMut(usize, T) -> T) {
        let g = self.order;
        let mut stack = [T::ZERO; 64];
        let mut heap = Vec::new();
        let a: &mut [T] = if g <= 64 {
            &mut stack[..g]
        } else {
            heap.resize(g, T::ZERO);
            &mut heap
        };
        for (c, p) in self.perm.chunks_exact(g).enumerate() {
            for j in 0..n {
                for (e, ae) in a.iter_mut().enumerate() {
                    let v = p.iter().enumerate().map(|(r, &row)| self.qv(e, r) * src[row * ld + j]).sum();
                    *ae = f((c * g + e) * ld + j, v);
                }
                for (r, &row) in p.iter().enumerate() {
                    out[row * ld + j] = a.iter().enumerate().map(|(e, &ae)| self.qv(e, r) * ae).sum();
                }
            }
        }
    }
}
