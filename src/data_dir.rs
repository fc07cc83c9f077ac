//! Where the recorded datasets live, the same rule for every command that trains.

use std::path::{Path, PathBuf};

/// Help text of every `--data-dir` flag.
pub const HELP: &str = "Directory of the recorded datasets (mini_cheetah/<terrain>/*.npy); default $DHA_DATA_DIR, else ../shared/data when it exists, else ./data";

/// `--data-dir` (or `$DHA_DATA_DIR`, which clap folds into the flag) if given, else
/// `../shared/data` when that directory exists (the layout beside a checkout), else `./data`.
/// Absolute, so it can be handed to worker processes.
pub fn resolve(flag: Option<&Path>) -> PathBuf {
    let dir = match flag {
        Some(dir) => dir.to_owned(),
        None => {
            let shared = Path::new("../shared/data");
            if shared.is_dir() { shared.to_owned() } else { PathBuf::from("data") }
        }
    };
    std::path::absolute(&dir).unwrap_or(dir)
}
