//! Reading a sweep file.

use std::path::Path;

use anyhow::Context;
use dha_proto::Sweep;

/// Reads and checks a sweep file locally; errors name the file, line and key.
pub fn read_sweep(path: &Path) -> anyhow::Result<(String, String, Sweep)> {
    let source =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the sweep file {}", path.display()))?;
    let file_name = path.display().to_string();
    let sweep = Sweep::parse(&file_name, &source).map_err(|e| anyhow::anyhow!("{e}")).context("invalid sweep file")?;
    Ok((file_name, source, sweep))
}
