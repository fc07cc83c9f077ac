//! DAE and eDAE Koopman models trained in Rust.

pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
pub mod real;

#[cfg(test)]
mod testutil;
