//! Turns [`NetSettings`] (and an optional user config file) into a `zenoh::Config`.

use std::path::Path;

use dha_proto::Keys;
use dha_proto::net::NetSettings;

/// Why a Zenoh configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read the Zenoh config file {path}: {message}")]
    File { path: String, message: String },
    #[error("invalid Zenoh setting `{key}` = {value}: {message}")]
    Setting { key: String, value: String, message: String },
}

/// The configuration of one session: the file (if any), then our settings on top.
pub fn zenoh_config(settings: &NetSettings, keys: &Keys, file: Option<&Path>) -> Result<zenoh::Config, ConfigError> {
    let mut config = match file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| ConfigError::File { path: path.display().to_string(), message: e.to_string() })?,
        None => zenoh::Config::default(),
    };
    for (key, value) in settings.json5_pairs(keys) {
        config.insert_json5(&key, &value).map_err(|e| ConfigError::Setting {
            key: key.clone(),
            value: value.clone(),
            message: e.to_string(),
        })?;
    }
    Ok(config)
}
