//! The dha worker: connects to a coordinator over Zenoh, leases jobs and runs them.
//!
//! - [`run`]: the worker's tasks (lease loop, jobs on blocking threads, metric streaming,
//!   lease renewal, delivery until acknowledged, graceful shutdown).
//! - [`rpc`]: one request to a coordinator queryable and its errors.
//! - [`spool`]: outcomes on local disk until the coordinator acknowledges them.
//! - [`caps`]: what this worker can run (told in its hello), and the check of a leased job.
//!
//! A job itself runs through `dha_exec::execute`, as `dha train` runs it: this crate only
//! talks to the coordinator. The worker never touches SQLite; everything it knows about jobs
//! comes in leases.

pub mod caps;
pub mod cores;
pub mod rpc;
pub mod run;
pub mod spool;

pub use run::{WorkerConfig, WorkerError, run};
