//! Pointwise activations. In the group-element basis of copies of the regular representation a
//! group element permutes coordinates, so any pointwise function is equivariant there.

use serde::{Deserialize, Serialize};

use crate::real::Real;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `x` for `x > 0`, `exp(x) - 1` otherwise.
    Elu,
    /// `max(x, 0)`.
    Relu,
}

impl Activation {
    /// Applies the activation in place.
    pub fn forward<T: Real>(self, v: &mut [T]) {
        match self {
            Activation::Elu => {
                for x in v {
                    if *x <= T::ZERO {
                        *x = x.expo() - T::ONE;
                    }
                }
            }
            Activation::Relu => {
                for x in v {
                    if *x <= T::ZERO {
                        *x = T::ZERO;
                    }
                }
            }
        }
    }

    /// Multiplies the gradient `g` in place by the derivative, computed from the activation's
    /// output `y` (ELU: `1` where `y > 0`, else `y + 1 = exp(x)`; ReLU: `1` where `y > 0`).
    pub fn backward<T: Real>(self, y: &[T], g: &mut [T]) {
        match self {
            Activation::Elu => {
                for (g, &y) in g.iter_mut().zip(y) {
                    if y <= T::ZERO {
                        *g *= y + T::ONE;
                    }
                }
            }
            Activation::Relu => {
                for (g, &y) in g.iter_mut().zip(y) {
                    if y <= T::ZERO {
                        *g = T::ZERO;
                    }
                }
            }
        }
    }
}
