//! Pointwise activations. In the group-element basis of copies of the regular representation a
//! group element permutes coordinates, so any pointwise function is equivariant there.
//!
//! `f32` runs the SIMD kernels of [`super::simd`] (polynomial `exp`, see there for its
//! accuracy); `f64` (gradient checks) the scalar code below with the standard library's `exp`.

use pulp::Simd;

use super::simd::{self, PointwiseFn};
use crate::real::Real;

pub use dha_vocab::Activation;

/// The math of an [`Activation`]: values and derivatives, scalar and over feature-major rows.
pub trait ActivationFn: Copy {
    /// The activation of one value (scalar reference).
    fn apply<T: Real>(self, x: T) -> T;

    /// `g` times the derivative, from the activation's output `y` (ELU: `1` where `y > 0`, else
    /// `y + 1 = exp(x)`; ReLU: `1` where `y > 0`, else `0`).
    fn grad_at<T: Real>(self, y: T, g: T) -> T;

    /// Applies the activation in place.
    fn forward<T: Real>(self, v: &mut [T]) {
        let n = v.len();
        self.forward_rows(v, n, n, None);
    }

    /// Multiplies the gradient `g` in place by the derivative, computed from the activation's
    /// output `y`.
    fn backward<T: Real>(self, y: &[T], g: &mut [T]) {
        let n = g.len();
        self.backward_rows(y, g, n, n, None);
    }

    /// `v = act(v + bias)` on the first `n` columns of a feature-major `rows x ld` buffer,
    /// `bias` one value per row.
    fn forward_rows<T: Real>(self, v: &mut [T], n: usize, ld: usize, bias: Option<&[T]>);

    /// `g *= act'(y)` on the first `n` columns of `rows x ld` buffers; adds the row sums of
    /// the result to `db` (the bias gradient of the layer before) when given.
    fn backward_rows<T: Real>(self, y: &[T], g: &mut [T], n: usize, ld: usize, db: Option<&mut [T]>);
}

impl ActivationFn for Activation {
    #[inline]
    fn apply<T: Real>(self, x: T) -> T {
        match self {
            Activation::Elu => {
                if x > T::ZERO {
                    x
                } else {
                    x.expo() - T::ONE
                }
            }
            Activation::Relu => {
                if x <= T::ZERO {
                    T::ZERO
                } else {
                    x
                }
            }
        }
    }

    #[inline]
    fn grad_at<T: Real>(self, y: T, g: T) -> T {
        if y > T::ZERO {
            g
        } else {
            match self {
                Activation::Elu => g * (y + T::ONE),
                Activation::Relu => T::ZERO,
            }
        }
    }

    fn forward_rows<T: Real>(self, v: &mut [T], n: usize, ld: usize, bias: Option<&[T]>) {
        if let Some(v32) = T::as_f32_mut(v) {
            return simd::act_rows(self, v32, n, ld, bias.map(|b| T::as_f32(b).expect("same type")));
        }
        for (r, row) in v.chunks_exact_mut(ld.max(1)).enumerate() {
            let row = &mut row[..n];
            let b = bias.map_or(T::ZERO, |b| b[r]);
            for x in row {
                *x = self.apply(*x + b);
            }
        }
    }

    fn backward_rows<T: Real>(self, y: &[T], g: &mut [T], n: usize, ld: usize, db: Option<&mut [T]>) {
        if let (Some(g32), Some(y32)) = (T::as_f32_mut(g), T::as_f32(y)) {
            return simd::act_rows_backward(self, y32, g32, n, ld, db.map(|d| T::as_f32_mut(d).expect("same type")));
        }
        let mut db = db;
        for (r, (gr, yr)) in g.chunks_exact_mut(ld.max(1)).zip(y.chunks_exact(ld.max(1))).enumerate() {
            let (gr, yr) = (&mut gr[..n], &yr[..n]);
            let mut sum = T::ZERO;
            for (g, &y) in gr.iter_mut().zip(yr) {
                *g = self.grad_at(y, *g);
                sum += *g;
            }
            if let Some(db) = db.as_deref_mut() {
                db[r] += sum;
            }
        }
    }
}

/// The SIMD form of each activation, for the kernels of [`super::simd`].
impl PointwiseFn for Activation {
    #[inline(always)]
    fn value<S: Simd>(self, s: S, x: S::f32s) -> S::f32s {
        match self {
            Activation::Elu => simd::elu(s, x),
            Activation::Relu => simd::relu(s, x),
        }
    }

    #[inline(always)]
    fn grad<S: Simd>(self, s: S, y: S::f32s, g: S::f32s) -> S::f32s {
        match self {
            Activation::Elu => simd::elu_grad(s, y, g),
            Activation::Relu => simd::relu_grad(s, y, g),
        }
    }
}
