//! The cluster path, tested for real: hosts as network namespaces joined by a bridge, a real
//! `zenohd` router between them, TLS and credentials across hosts, partitions, a router crash,
//! a user-space fault proxy, Slurm and a soak.
//!
//! Root only (network namespaces, Slurm daemons), so not part of the README's test command:
//!
//! ```sh
//! cargo nextest run --workspace --features dha/cluster-tests --test cluster
//! ```
//!
//! Needs `ip` (iproute2), `zenohd` at the zenoh version of Cargo.lock and, for the Slurm test,
//! Debian's `slurm-wlm` and `munge`; `.ci/run` installs what is missing.

mod harness;
mod netns;
mod proxy;
mod scenarios;
mod setns;
mod slurm;
mod soak;
