//! Requests to the coordinator's queryables (the session configuration is `dha_zenoh`'s).

use std::time::Duration;

use dha_proto::{DecodeError, ErrorReply, Reply, decode, encode};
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
