//! The dha worker: connects to a coordinator over Zenoh, leases jobs and runs them.
//!
//! - [`run`]: the worker's tasks (lease loop, jobs on blocking threads, metric streaming,
//!   lease renewal, delivery until acknowledged, graceful shutdown).
//! - [`spool`]: outcomes on local disk until the coordinator acknowledges them.
//! - [`caps`]: what this worker can run (told in its hello), and the check of a leased job.
//! - [`execute`]: one job, synchronous (the numerics).
//! - [`cost`]: what a sweep's jobs will cost on this machine (`dha estimate`), from their
//!   counted work and a [`cost::Calibration`] of this machine's speed.
//! - [`fidelity`]: dha's learning curves against the paper's own code's (`dha fidelity`): the
//!   reference runs' jobs trained locally, and checks with their bands and verdicts.
//!
//! The worker never touches SQLite; everything it knows about jobs comes in leases.

pub mod caps;
pub mod cost;
pub mod execute;
pub mod fidelity;
pub mod policy;
pub mod rpc;
pub mod run;
pub mod spool;

pub use run::{WorkerConfig, WorkerError, run};
