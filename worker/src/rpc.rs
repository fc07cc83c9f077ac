//! Requests to the coordinator's queryables, and the session configuration.

use std::path::Path;
use std::time::Duration;

use dha_proto::net::NetSettings;
use dha_proto::{DecodeError, ErrorReply, Keys, Reply, decode, encode};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Why a request got no answer.
#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    /// Nobody answered in time (coordinator down, or this user may not send the request).
    #[error("no answer on {0}")]
    NoAnswer(String),
    #[error("the coordinator refused: {0}")]
    Refused(ErrorReply),
    #[error("unreadable answer: {0}")]
    Decode(#[from] DecodeError),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

impl RpcError {
    /// Whether sending the same request again may succeed.
    pub fn retryable(&self) -> bool {
        match self {
            RpcError::NoAnswer(_) | RpcError::Zenoh(_) => true,
            RpcError::Refused(e) => e.code.retryable(),
            RpcError::Decode(_) => false,
        }
    }
}

/// Why a Zenoh configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read the Zenoh config file {path}: {message}")]
    File { path: String, message: String },
    #[error("invalid Zenoh setting `{key}` = {value}: {message}")]
    Setting { key: String, value: String, message: String },
}

/// The configuration of one session: the file (if any), then the settings on top.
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

/// One query, one answer (the first reply); `NoAnswer` when none arrives within `timeout`.
pub async fn request<Req: Serialize, Resp: DeserializeOwned>(
    session: &zenoh::Session,
    key: &str,
    request: &Req,
    timeout: Duration,
) -> Result<Resp, RpcError> {
    let replies =
        session.get(key).payload(encode(request)).timeout(timeout).await.map_err(|e| RpcError::Zenoh(e.to_string()))?;
    let reply = replies.recv_async().await.map_err(|_| RpcError::NoAnswer(key.to_owned()))?;
    match reply.result() {
        Ok(sample) => {
            let reply: Reply<Resp> = decode(&sample.payload().to_bytes())?;
            reply.map_err(RpcError::Refused)
        }
        Err(e) => Err(RpcError::Zenoh(format!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes())))),
    }
}
