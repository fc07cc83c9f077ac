//! The dha worker: connects to a coordinator over Zenoh, leases jobs and runs them.

pub mod execute;
