//! DAE and eDAE Koopman models trained in Rust.

pub mod config;
pub mod data;
pub mod dha;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
pub mod perf;
pub mod real;
pub mod symmetry;
pub mod train;

pub use config::{ModelConfig, ModelKind, RunConfig, SystemConfig, TrainConfig, build_model};
pub use error::KoopmanError;
pub use experiment::{RunReport, run, run_on};
pub use train::{EpochReport, Hooks};

#[cfg(test)]
mod testutil;
#[cfg(test)]
mod tests;
