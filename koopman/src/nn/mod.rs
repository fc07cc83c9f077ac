//! Layers with hand-written backward passes, generic over `f32` (training) and `f64` (gradient
//! checks).
//!
//! - [`IsoLayout`]: where each isotypic subspace of a feature space lives (component-major).
//! - [`IsoLinear`]: an equivariant linear map computed block by block in the isotypic basis; a
//!   dense layer is the trivial-group case.
//! - [`RegularBasis`]: group-element basis <-> isotypic basis for copies of the regular
//!   representation (hidden layers of the eDAE), fused with the activation.
//! - [`Activation`]: ELU and ReLU.
//! - [`Net`]: a list of these operations with buffers for a whole batch.
//! - `simd`: the `f32` kernels of the activations and the fused changes of basis.
//!
//! Conventions: a batch is a feature-major `dim x n` buffer (row `f` holds feature `f` of the
//! `n` samples, see `mat`); every routine writes into caller-owned memory and takes the
//! parallelism [`faer::Par`] explicitly.

mod act;
mod basis;
mod layout;
mod linear;
pub(crate) mod mat;
mod net;
pub mod precision;
mod simd;

pub use act::{Activation, ActivationFn};
pub use basis::RegularBasis;
pub use layout::{IrrepInfo, IrrepTable, IsoBlock, IsoLayout};
pub use linear::{Backprop, BiasInit, BlockParams, BlockShape, IsoLinear, LayerInit, Offsets, WeightInit, Weights};
pub use net::{Net, NetWork, Op};
pub use precision::Precision;
pub use simd::isa_name as f32_isa;
pub use simd::register_peak_gflops as f32_register_peak_gflops;
pub use simd::{
    PEAK_CHAINS as F32_PEAK_CHAINS, fitted_chains as f32_fitted_chains,
    register_peak_gflops_on as f32_register_peak_gflops_on,
};

#[cfg(test)]
pub(crate) mod tests;
