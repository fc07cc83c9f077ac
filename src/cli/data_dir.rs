//! Where the datasets live, the same rule for every command that trains.

use std::path::{Path, PathBuf};

/// Help text of every `--data-dir` flag.
pub const HELP: &str = "Directory of the datasets (mini_cheetah/<terrain>/*.npy, and the base of relative `trajectories` paths); default $DHA_DATA_DIR, else the repository's data/ directory";

/// The repository's `data/` directory, where a checkout keeps the shipped datasets.
pub fn repository_data() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/data"))
}

/// `--data-dir` (or `$DHA_DATA_DIR`, which clap folds into the flag) if given, else the
/// repository's `data/`. Absolute, so it can be handed to worker processes.
pub fn resolve(flag: Option<&Path>) -> PathBuf {
    let dir = flag.map_or_else(repository_data, Path::to_owned);
    std::path::absolute(&dir).unwrap_or(dir)
}
