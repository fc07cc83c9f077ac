//! No code, by design: this crate's manifest asks for the features that let the Python wheel's
//! build (cargo builds `dha-python` alone) reuse the workspace's test build, as a
//! "workspace-hack" crate does. Its `Cargo.toml` says why and how to check the list.
