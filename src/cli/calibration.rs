//! The calibration cache: this machine's measured speed on each kind of job, and the counted
//! work of each job configuration ([`Calibration`]), kept between runs of `dha estimate` in one
//! JSON file
//! (`$DHA_CACHE_DIR/calibration.json`, else `$XDG_CACHE_HOME/dha/`, else `~/.cache/dha/`).
//!
//! The file holds the measurements of one CPU and one dha build: when either changes, it is
//! measured again from nothing. Written whole to a temporary file and renamed, so concurrent
//! writers leave one complete file.

use std::path::{Path, PathBuf};

use anyhow::Context;
use dha_exec::cost::Calibration;

/// The calibration of this machine and build: read from the cache at its default place (an
/// empty one when the file is missing, unreadable or of another machine or build, or when
/// `fresh`).
pub fn load(fresh: bool) -> Calibration {
    load_from(default_path().as_deref(), fresh)
}

pub fn load_from(path: Option<&Path>, fresh: bool) -> Calibration {
    let (machine, build) = (machine(), build());
    path.filter(|_| !fresh)
        .and_then(|p| std::fs::read(p).ok())
        .and_then(|bytes| serde_json::from_slice::<Calibration>(&bytes).ok())
        .filter(|c| c.machine == machine && c.build == build)
        .unwrap_or_else(|| Calibration::new(machine, build))
}

/// Writes `calibration` to the cache at its default place if anything was measured; returns
/// the path written.
pub fn save(calibration: &Calibration) -> anyhow::Result<Option<PathBuf>> {
    match default_path() {
        Some(path) if calibration.changed() => save_to(calibration, &path).map(|()| Some(path)),
        _ => Ok(None),
    }
}

pub fn save_to(calibration: &Calibration, path: &Path) -> anyhow::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut tmp = tempfile::NamedTempFile::new_in(dir).with_context(|| format!("cannot write in {}", dir.display()))?;
    serde_json::to_writer_pretty(&mut tmp, calibration)?;
    tmp.persist(path).with_context(|| format!("cannot write {}", path.display()))?;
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

/// This dha build: its version and its executable's size and modification time (a rebuild is
/// measured again).
fn build() -> String {
    let exe = std::env::current_exe().ok().and_then(|p| std::fs::metadata(p).ok());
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
    format!("dha {} ({stamp})", env!("CARGO_PKG_VERSION"))
}
