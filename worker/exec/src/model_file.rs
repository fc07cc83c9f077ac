//! Model files on disk: read and checked (`dha model`, `dha predict`, the Python package), and
//! written so that a reader never sees half a file.

use std::path::{Path, PathBuf};

use dha_koopman::artifact::{self, ModelFile, ModelFileError, SavedModel};

/// The largest model file read (the coordinator's own limit is at most 4 GiB).
pub const READ_LIMIT: u64 = 4 << 30;

/// Why a model file cannot be used. None goes away by reading again: the file is missing,
/// damaged or of another kind.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{}: {len} bytes, larger than any dha model ({READ_LIMIT} bytes at most)", path.display())]
    TooLarge { path: PathBuf, len: u64 },
    /// Refused by the checks of [`artifact::load`] (checksums, declared tensors, the dense form
    /// against the structured one).
    #[error("{}: {error}", path.display())]
    Invalid { path: PathBuf, error: ModelFileError },
    #[error("{}: the stand-in model of a no-op job: it has no dynamics to run or analyse", path.display())]
    Noop { path: PathBuf },
}

/// A file that cannot be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {error}", path.display())]
pub struct WriteError {
    pub path: PathBuf,
    pub error: std::io::Error,
}

/// Reads and checks a model file; also its size in bytes.
pub fn read(path: &Path) -> Result<(ModelFile, u64), ReadError> {
    let io = |error| ReadError::Io { path: path.to_owned(), error };
    let meta = std::fs::metadata(path).map_err(io)?;
    if meta.len() > READ_LIMIT {
        return Err(ReadError::TooLarge { path: path.to_owned(), len: meta.len() });
    }
    let bytes = std::fs::read(path).map_err(io)?;
    let file =
        artifact::load(&bytes, READ_LIMIT).map_err(|error| ReadError::Invalid { path: path.to_owned(), error })?;
    Ok((file, bytes.len() as u64))
}

/// A Koopman model file (not a no-op job's stand-in).
pub fn read_koopman(path: &Path) -> Result<SavedModel, ReadError> {
    match read(path)?.0 {
        ModelFile::Koopman(m) => Ok(*m),
        ModelFile::Noop { .. } => Err(ReadError::Noop { path: path.to_owned() }),
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory, renamed into place.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let Some(name) = path.file_name() else {
        return Err(WriteError {
            path: path.to_owned(),
            error: std::io::Error::new(std::io::ErrorKind::InvalidInput, "the output path names no file"),
        });
    };
    let tmp = dir.join(format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|error| WriteError { path: tmp.clone(), error })?;
    std::fs::rename(&tmp, path).map_err(|error| {
        let _ = std::fs::remove_file(&tmp);
        WriteError { path: path.to_owned(), error }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_is_written_whole_and_bad_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.safetensors");
        write_atomically(&path, b"not a model").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"not a model");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file is left");
        let e = read(&path).unwrap_err();
        assert!(
            matches!(e, ReadError::Invalid { .. }) && e.to_string().starts_with(&path.display().to_string()),
            "{e}"
        );
        let e = read(&dir.path().join("missing")).unwrap_err();
        assert!(matches!(e, ReadError::Io { .. }) && e.to_string().contains("missing"), "{e}");
        assert!(write_atomically(&dir.path().join("no/such/dir/m"), b"x").is_err());
    }
}
