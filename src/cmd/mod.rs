//! One module per subcommand: its arguments (clap) and the calls into the workspace's crates
//! that carry it out. Nothing here is logic another program could want; that lives in the crates.

pub mod analyze;
pub mod cancel;
pub mod compare;
pub mod coordinator;
pub mod dashboard;
pub mod data;
pub mod estimate;
pub mod fidelity;
pub mod figures;
pub mod launch;
pub mod model;
pub mod predict;
pub mod replay;
pub mod results;
pub mod retry;
pub mod run;
pub mod status;
pub mod train;
pub mod worker;
