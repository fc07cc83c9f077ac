//! The calibration cache: this machine's measured speed on each kind of job, and the counted
//! work of each job configuration ([`Calibration`]), kept between runs of `dha estimate` in one
//! JSON file
//! (`$DHA_CACHE_DIR/calibration.json`, else `$XDG_CACHE_HOME/dha/`, else `~/.cache/dha/`).
//!
//! The file holds the measurements of one CPU and one dha build (the `dha` binary, or the Python
//! package's extension module): when either changes, it is measured again from nothing. Written
//! whole to a temporary file and renamed, so concurrent writers leave one complete file.

use std::path::{Path, PathBuf};

use crate::cost::Calibration;

/// A cache file that cannot be written.
#[derive(Debug, thiserror::Error)]
#[error("{what} {}: {error}", path.display())]
pub struct CacheError {
    what: &'static str,
    path: PathBuf,
    error: std::io::Error,
}

/// The calibration of this machine and `build` (see [`build_of`]): read from the cache at its
/// default place (an empty one when the file is missing, unreadable or of another machine or
/// build, or when `fresh`).
pub fn load(fresh: bool, build: &str) -> Calibration {
    load_from(default_path().as_deref(), fresh, build)
}

pub fn load_from(path: Option<&Path>, fresh: bool, build: &str) -> Calibration {
    let (machine, build) = (machine(), build.to_owned());
    path.filter(|_| !fresh)
        .and_then(|p| std::fs::read(p).ok())
        .and_then(|bytes| serde_json::from_slice::<Calibration>(&bytes).ok())
        .filter(|c| c.machine == machine && c.build == build)
        .unwrap_or_else(|| Calibration::new(machine, build))
}

/// Writes `calibration` to the cache at its default place if anything was measured; returns
/// the path written.
pub fn save(calibration: &Calibration) -> Result<Option<PathBuf>, CacheError> {
    match default_path() {
        Some(path) if calibration.changed() => save_to(calibration, &path).map(|()| Some(path)),
        _ => Ok(None),
    }
}

pub fn save_to(calibration: &Calibration, path: &Path) -> Result<(), CacheError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let fail = |what: &'static str, path: &Path, error| CacheError { what, path: path.to_owned(), error };
    std::fs::create_dir_all(dir).map_err(|e| fail("cannot create", dir, e))?;
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(|e| fail("cannot write in", dir, e))?;
    serde_json::to_writer_pretty(&mut tmp, calibration).map_err(|e| fail("cannot write", path, e.into()))?;
    tmp.persist(path).map_err(|e| fail("cannot write", path, e.error))?;
    Ok(())
}

/// `$DHA_CACHE_DIR/calibration.json`, else under `$XDG_CACHE_HOME/dha` or `~/.cache/dha`.
pub fn default_path() -> Option<PathBuf> {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    let dir = var("DHA_CACHE_DIR")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("dha")))
        .or_else(|| var("HOME").map(|d| d.join(".cache").join("dha")))?;
    Some(dir.join("calibration.json"))
}

/// The CPU: its model name, family and model, and the instruction sets the kernels choose by
/// (`AMD EPYC (family 25, model 17; avx2 avx512f avx512_bf16)`).
pub fn machine() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_owned())
            .unwrap_or_default()
    };
    let flags = field("flags");
    let wanted = ["avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16"];
    let has: Vec<&str> = wanted.iter().copied().filter(|w| flags.split_whitespace().any(|f| f == *w)).collect();
    let name = field("model name");
    format!(
        "{} (family {}, model {}; {})",
        if name.is_empty() { std::env::consts::ARCH } else { &name },
        field("cpu family"),
        field("model"),
        has.join(" ")
    )
}

/// A dha build: `what` (`dha`, `dha python`), the version, and the size and modification time
/// of the file its code is in (`file`: the executable, or an extension module), so a rebuild
/// is measured again.
pub fn build_of(what: &str, file: Option<&Path>) -> String {
    let exe = file.and_then(|p| std::fs::metadata(p).ok());
    let stamp = exe
        .map(|m| {
            let modified = m
                .modified()
                .ok()
                .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                .map_or(0, |d| d.as_nanos());
            format!("{} bytes, modified {modified}", m.len())
        })
        .unwrap_or_default();
    format!("{what} {} ({stamp})", env!("CARGO_PKG_VERSION"))
}
