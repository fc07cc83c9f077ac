//! DAE and eDAE Koopman models of symmetric dynamical systems, trained in Rust on faer with
//! hand-written backward passes (SPEC sections 2, 3 and 7).
//!
//! # Module map
//! - [`nn`]: the layers. [`nn::IsoLinear`] is an equivariant linear map computed block by block in
//!   the isotypic basis (`Theta (x) I`, `Theta_1 (x) I + Theta_2 (x) J`); a dense layer is its
//!   trivial-group case. [`nn::RegularBasis`] moves copies of the regular representation between
//!   the group-element basis (where ELU/ReLU are equivariant) and the isotypic basis.
//!   [`nn::Net`] chains them over a whole batch in caller-owned buffers.
//! - [`model`]: the affine Koopman autoencoder (encoder, `K` with bias, decoder) and its loss with
//!   a fused forward/backward pass over all `H + 1` states of a batch of windows.
//! - [`optim`]: Adam. [`train`]: mini-batches, validation, early stopping, the allocation-free
//!   [`train::Stepper`]. [`eval`]: whole-trajectory evaluation (validation loss, test metrics,
//!   per-observable errors in original units, Koopman eigenvalues per isotypic subspace).
//!   [`energy`]: energy shares per isotypic subspace of a trajectory.
//! - [`data`]: the synthetic symmetric linear systems ([`data::linear`]), the mini-cheetah
//!   recordings ([`data::mini_cheetah`]), recorded trajectories ([`data::trajectories`]), the
//!   paper's reference datasets and curves ([`data::reference`]); the only modules that touch
//!   files.
//! - [`symmetry`]: the bridge to `dha_harmonics` (isotypic model coordinates, regular-basis
//!   changes, group actions in a layout).
//! - [`config`], [`experiment`]: a [`RunConfig`] and [`run`] it end to end into a [`RunReport`].
//!   [`perf`]: FLOP counts and timings for `dha bench train`. [`cost`]: a run's work and this
//!   machine's speed on it, for `dha estimate`.
//!
//! # Invariants
//! - Generic over [`real::Real`]: training runs in `f32`, gradient checks in `f64`.
//! - The training step allocates nothing after warm-up; every matrix product writes into
//!   caller-owned memory with an explicit [`faer::Par`].
//! - A run is a pure function of its [`RunConfig`] on one machine and thread count (seeded ChaCha8
//!   streams, fixed reduction orders).
//! - The eDAE is exactly equivariant by construction (equivariant maps are parameterised, not
//!   projected), and reads states in isotypic model coordinates (an orthogonal change of basis,
//!   so losses and errors are those of the dataset's coordinates).
//! - No async, no I/O outside [`data`], no dependency on the wire types of `dha-proto` (the
//!   worker maps them).
//! - Models start as the paper's code starts them ([`InitScheme::PAPER`]).
//!
//! # Choices where the sources differ
//! - `gamma = sqrt(|Z| / |X|)` as in SPEC (the reference implementation); the paper's text has
//!   `sqrt(|X| / |Z|)`.
//! - Mini-cheetah standardisation uses the stored symmetric `obs_moments` of `metadata.json`, as
//!   the reference did (see [`data::mini_cheetah`]).
//! - Validation and test use every window (stride 1) of every trajectory, as the reference's
//!   context windows; a validation check also runs after the last epoch.

pub mod artifact;
pub mod bf16;
pub mod config;
pub mod cost;
pub mod data;
pub mod energy;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod hooks;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
pub mod par;
pub mod perf;
pub mod real;
pub mod symmetry;
pub mod train;

pub use config::{
    Activation, ModelConfig, ModelKind, ModelSpec, RecordedConfig, RunConfig, StopAt, SystemConfig, TrainConfig, TrainingSpec,
    build_model,
};
pub use error::KoopmanError;
pub use experiment::{
    Evaluation, RunReport, TestEvaluation, Timing, TrainedModel, evaluate_test, run, run_on, spectral_radius,
};
pub use hooks::{EpochReport, Flow, Hooks};
pub use model::{DenseInit, EquivariantWeights, InitScheme};
pub use nn::{BiasInit, Precision};
pub use train::{Boundary, CheckpointSink, Checkpointing, EpochProgress, TrainState};

#[cfg(test)]
mod tests;
#[cfg(test)]
mod testutil;
