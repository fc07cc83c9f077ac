//! DAE and eDAE Koopman models trained in Rust.

pub mod data;
pub mod error;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
pub mod real;
pub mod symmetry;

pub use error::KoopmanError;

#[cfg(test)]
mod testutil;
