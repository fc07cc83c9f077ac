//! The one place a `zenoh::Config` is built from [`NetSettings`].
//!
//! `dha-proto` says *what* a session needs (mode, endpoints, scouting, credentials, TLS, access
//! control) as pure data, [`NetSettings::json5_pairs`]; this crate turns that into a Zenoh
//! configuration, on top of an optional user config file. The coordinator, the workers, the
//! command-line clients, the benchmarks and the end-to-end tests all open their sessions through
//! [`config`], so they cannot drift apart.

use std::path::Path;

use dha_proto::Keys;
use dha_proto::net::NetSettings;

pub use dha_proto::net::Mode;

/// Why a Zenoh configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read the Zenoh config file {path}: {message}")]
    File { path: String, message: String },
    #[error("invalid Zenoh setting `{key}` = {value}: {message}")]
    Setting { key: String, value: String, message: String },
}

/// The configuration of one session: the file (if any), then `settings` on top.
pub fn config(settings: &NetSettings, keys: &Keys, file: Option<&Path>) -> Result<zenoh::Config, ConfigError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_become_a_config_and_bad_files_are_named() {
        let keys = Keys::new("t").unwrap();
        let mut s = NetSettings::new(Mode::Client);
        s.connect = vec!["tcp/127.0.0.1:7447".into()];
        let c = config(&s, &keys, None).unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
        assert!(c.get_json("connect/endpoints").unwrap().contains("tcp/127.0.0.1:7447"));
        let err = config(&s, &keys, Some(Path::new("/nonexistent/z.json5"))).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/z.json5"), "{err}");
    }
}
