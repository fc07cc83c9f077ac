//! The language the parts of dha speak: job specs, sweep files, wire messages, results and
//! Zenoh key expressions.
//!
//! Pure data: serde types and their validation, no I/O, no async, nothing of ours below it.
//! Every wire message travels in an [`Envelope`] with [`PROTOCOL_VERSION`].

pub mod caps;
pub mod job;
pub mod keys;
pub mod memory;
pub mod msg;
pub mod net;
pub mod params;
pub mod result;
pub mod search;
pub mod sweep;

pub use caps::{Requirements, Unmet};
pub use job::{
    Activation, JobDraft, JobSpec, ModelKind, ModelSpec, NoopFailure, Precision, SpecError, SystemSpec, TrainingSpec,
};
pub use keys::Keys;
pub use msg::*;
pub use result::{Eigenvalue, EnergyDecomposition, EnergyShare, JobResult, MetricPoint, ObservableError};
pub use sweep::{PlotSpec, Sweep, SweepError};
