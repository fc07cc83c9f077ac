//! Zenoh key expressions. Everything of one deployment lives under `dha/<namespace>`, so
//! several deployments (or parallel tests) can share a router network.

/// The key expressions of one namespace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

/// Why a namespace cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid namespace `{0}`: use letters, digits, `-` and `_` only")]
pub struct NamespaceError(pub String);

impl Keys {
    pub const DEFAULT_NAMESPACE: &'static str = "default";

    pub fn new(namespace: &str) -> Result<Keys, NamespaceError> {
        let ok =
            !namespace.is_empty() && namespace.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if !ok {
            return Err(NamespaceError(namespace.to_owned()));
        }
        Ok(Keys { prefix: format!("dha/{namespace}") })
    }

    /// `dha/<ns>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn coord(&self, what: &str) -> String {
        format!("{}/coord/{what}", self.prefix)
    }

    /// Queryable: [`crate::WorkerHello`] -> [`crate::HelloAck`].
    pub fn hello(&self) -> String {
        self.coord("hello")
    }
    /// Queryable: [`crate::LeaseRequest`] -> [`crate::LeaseGrant`].
    pub fn lease(&self) -> String {
        self.coord("lease")
    }
    /// Queryable: [`crate::RenewRequest`] -> [`crate::RenewReply`].
    pub fn renew(&self) -> String {
        self.coord("renew")
    }
    /// Queryable: [`crate::Delivery`] -> [`crate::DeliveryAck`].
    pub fn deliver(&self) -> String {
        self.coord("deliver")
    }
    /// Queryable: [`crate::UploadChunk`] -> [`crate::UploadAck`] (since version 2).
    pub fn upload(&self) -> String {
        self.coord("upload")
    }
    /// Queryable: [`crate::CheckpointSave`] -> [`crate::CheckpointAck`] (since version 2).
    pub fn checkpoint(&self) -> String {
        self.coord("checkpoint")
    }
    /// Queryable: [`crate::CheckpointFetch`] -> [`crate::CheckpointPiece`] (since version 2).
    pub fn fetch(&self) -> String {
        self.coord("fetch")
    }
    /// Queryable: [`crate::CheckpointDiscard`] -> `()` (since version 2).
    pub fn discard(&self) -> String {
        self.coord("discard")
    }
    /// Queryable: [`crate::SubmitSweep`] -> [`crate::SubmitReply`].
    pub fn submit(&self) -> String {
        self.coord("submit")
    }
    /// Queryable: [`crate::StatusRequest`] -> [`crate::StatusReply`].
    pub fn status(&self) -> String {
        self.coord("status")
    }
    /// Queryable: [`crate::CancelRequest`] -> [`crate::ChangedReply`].
    pub fn cancel(&self) -> String {
        self.coord("cancel")
    }
    /// Queryable: [`crate::RetryRequest`] -> [`crate::ChangedReply`].
    pub fn retry(&self) -> String {
        self.coord("retry")
    }
    /// Liveliness token of the coordinator.
    pub fn coordinator_alive(&self) -> String {
        format!("{}/alive/coordinator", self.prefix)
    }
    /// Liveliness token of one worker.
    pub fn worker_alive(&self, worker_id: &str) -> String {
        format!("{}/alive/workers/{worker_id}", self.prefix)
    }
    /// Liveliness subscription of all workers.
    pub fn workers_alive(&self) -> String {
        format!("{}/alive/workers/*", self.prefix)
    }
    /// The worker id of a [`Keys::worker_alive`] key.
    pub fn worker_of_alive_key<'a>(&self, key: &'a str) -> Option<&'a str> {
        key.strip_prefix(&self.prefix)?.strip_prefix("/alive/workers/").filter(|w| !w.is_empty())
    }
    /// Publications of one worker's [`crate::MetricBatch`]es.
    pub fn metrics(&self, worker_id: &str) -> String {
        format!("{}/metrics/{worker_id}", self.prefix)
    }
    /// Subscription to every worker's metrics.
    pub fn all_metrics(&self) -> String {
        format!("{}/metrics/*", self.prefix)
    }
}

/// Whether a string can be one chunk of a key expression (worker ids are).
pub fn is_key_chunk(s: &str) -> bool {
    !s.is_empty() && !s.contains(['/', '*', '$', '?', '#']) && !s.contains(char::is_whitespace)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys() {
        let k = Keys::new("t1").unwrap();
        assert_eq!(k.lease(), "dha/t1/coord/lease");
        assert_eq!(k.worker_of_alive_key(&k.worker_alive("w-3")), Some("w-3"));
        assert_eq!(k.worker_of_alive_key("dha/t2/alive/workers/w"), None);
        assert!(Keys::new("a/b").is_err());
        assert!(Keys::new("").is_err());
        assert!(is_key_chunk("host-12-4821"));
        assert!(!is_key_chunk("a/b"));
    }
}
