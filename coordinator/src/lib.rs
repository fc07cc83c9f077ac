//! The dha coordinator: the job queue and results in SQLite, served over Zenoh.
//!
//! - [`store`]: the database. One writer task owns every write ([`store::Store`]); reads go
//!   through a read-only pool ([`dha_db::Db`]), the read layer everything else uses too.
//! - [`server`]: the running coordinator: an embedded Zenoh router (or a session on an
//!   existing router network), the queryables workers and clients talk to, the metric
//!   subscriber, worker liveliness and lease deadlines.
//! - [`uploads`]: model uploads in progress, in memory until their delivery commits them.
//! - [`client`]: the client side of submit / status / cancel / retry, for the command line.
//! - [`local`]: a cluster on this machine (`dha run`, the benchmarks): the coordinator in this
//!   process on a free loopback port, and worker processes connected to it.
//!
//! The coordinator never trains and never blocks in a Zenoh callback: callbacks only decode and
//! hand their work to channels.

pub mod client;
pub mod local;
pub mod server;
pub mod store;
pub mod uploads;

pub use client::{Client, ClientError, ClientOptions};
pub use server::{Coordinator, CoordinatorConfig, StartError};
