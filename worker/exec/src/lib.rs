//! A dha job on this machine, without the network: what `dha train`, `dha predict`, `dha
//! estimate`, `dha fidelity`, the Python package and the worker's job slots share.
//!
//! - [`execute`]: one job, synchronous: its [`dha_proto::JobSpec`] onto the trainer
//!   (`dha_koopman`) and back to a [`dha_proto::JobResult`] and a model file, with metric points
//!   as they come, checkpoints and cancellation.
//! - [`cost`]: what a sweep's jobs will cost on this machine (`dha estimate`), from their
//!   counted work and a [`cost::Calibration`] of this machine's speed, cached between runs
//!   ([`calibration`]).
//! - [`fidelity`]: dha's learning curves against the paper's own code's (`dha fidelity`): the
//!   reference runs' jobs trained locally, and checks with their bands and verdicts.
//! - [`data_check`]: what `dha data check` reports of a recorded dataset.
//! - [`model_file`]: model files read and checked, and written whole.
//! - [`policy`]: how many jobs run at once, on how many threads each. [`machine`]: this
//!   machine's memory.
//!
//! Nothing here opens a socket or a database: the worker (`dha-worker`) brings jobs over Zenoh
//! and runs them through [`execute`].

pub mod calibration;
pub mod cost;
pub mod data_check;
pub mod execute;
pub mod fidelity;
pub mod machine;
pub mod model_file;
pub mod policy;
