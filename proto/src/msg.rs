//! Wire messages between workers, clients and the coordinator.
//!
//! Every message travels inside an [`Envelope`] that carries the protocol version; [`decode`]
//! checks it before it looks at the body, so a peer of another version gets
//! [`DecodeError::Version`], never a confusing parse error. Requests are Zenoh queries to the
//! coordinator's queryables (see [`crate::keys`]); metric batches are publications.
//!
//! Unless a type says otherwise it exists since protocol version 1.

use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::job::JobSpec;
use crate::result::{JobResult, MetricPoint};

/// The protocol version this build speaks. Bump it on any incompatible change of a message.
pub const PROTOCOL_VERSION: u32 = 1;

/// What goes on the wire: the version, then the message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Envelope<T> {
    pub v: u32,
    pub body: T,
}

/// Why bytes could not be read as a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error(
        "protocol version mismatch: the peer speaks version {got}, this build speaks {expected}; run the same dha release on the coordinator and every worker"
    )]
    Version { got: u32, expected: u32 },
    #[error("malformed message: {0}")]
    Malformed(String),
}

#[derive(Deserialize)]
struct VersionProbe {
    v: u32,
}

/// Serialises a message with the current protocol version.
pub fn encode<T: Serialize>(body: &T) -> Vec<u8> {
    serde_json::to_vec(&Envelope { v: PROTOCOL_VERSION, body }).expect("protocol messages always serialise")
}

/// Reads a message, checking the protocol version first.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
    let probe: VersionProbe =
        serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(format!("no protocol envelope ({e})")))?;
    if probe.v != PROTOCOL_VERSION {
        return Err(DecodeError::Version { got: probe.v, expected: PROTOCOL_VERSION });
    }
    let envelope: Envelope<T> = serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    Ok(envelope.body)
}

/// A coordinator's refusal of a request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[serde(deny_unknown_fields)]
#[error("{code:?}: {message}")]
pub struct ErrorReply {
    pub code: ErrorCode,
    pub message: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The request's protocol version is not the coordinator's.
    Version,
    /// The request could not be parsed.
    Malformed,
    /// The request was understood but is invalid (a bad sweep file, an unknown sweep).
    Invalid,
    /// The coordinator could not do it now (database error); retrying makes sense.
    Unavailable,
}

impl ErrorCode {
    /// Whether the same request may succeed later.
    pub fn retryable(self) -> bool {
        matches!(self, ErrorCode::Unavailable)
    }
}

/// A reply: the answer or the coordinator's refusal.
pub type Reply<T> = Result<T, ErrorReply>;

/// A worker introduces itself (query on `coord/hello`) before it asks for work.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkerHello {
    pub worker_id: String,
    pub host: String,
    pub pid: u32,
    pub slots: u32,
    /// The dha release, for `dha status`.
    pub release: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HelloAck {
    /// How long a lease lasts without renewal.
    pub lease_ms: u64,
    /// How often the worker should renew its leases.
    pub renew_every_ms: u64,
}

/// A worker with free slots asks for jobs (query on `coord/lease`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaseRequest {
    pub worker_id: String,
    /// At most this many jobs are granted.
    pub max_jobs: u32,
}

/// A job handed to one worker until `deadline_ms` passes without renewal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lease {
    pub job_id: i64,
    /// 1 for the first attempt; a re-queued job gets the next one.
    pub attempt: u32,
    pub sweep: String,
    pub spec: JobSpec,
    /// The lease lasts this long from the reply unless renewed.
    pub lease_ms: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaseGrant {
    /// Possibly empty: nothing is queued.
    pub leases: Vec<Lease>,
    /// When `leases` is empty, ask again after this long.
    pub retry_after_ms: u64,
}

/// A (job, attempt) pair a worker holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttemptRef {
    pub job_id: i64,
    pub attempt: u32,
}

/// A worker extends the leases it holds (query on `coord/renew`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenewRequest {
    pub worker_id: String,
    pub attempts: Vec<AttemptRef>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenewReply {
    /// Attempts the worker should stop: expired and re-queued, cancelled, or already done.
    pub revoked: Vec<AttemptRef>,
}

/// Metric points of one attempt, published on `metrics/<worker>` while the job runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricBatch {
    pub worker_id: String,
    pub job_id: i64,
    pub attempt: u32,
    pub points: Vec<MetricPoint>,
}

/// How an attempt ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case", deny_unknown_fields)]
pub enum Outcome {
    Done {
        result: JobResult,
    },
    /// The job itself failed; retrying the same spec gives the same failure.
    Failed {
        kind: FailureKind,
        error: String,
    },
    /// The worker gives the job back unfinished (it is shutting down).
    Released,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// The loss became NaN or infinite.
    Diverged,
    /// The data or the spec could not be used (missing files, impossible sizes).
    BadInput,
    /// Anything else that went wrong while running the job.
    Internal,
}

impl FailureKind {
    pub fn as_str(self) -> &'static str {
        match self {
            FailureKind::Diverged => "diverged",
            FailureKind::BadInput => "bad_input",
            FailureKind::Internal => "internal",
        }
    }
}

/// A worker delivers an attempt's outcome (query on `coord/deliver`). The coordinator answers
/// only after the outcome is committed; the worker retries until it gets an answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Delivery {
    pub worker_id: String,
    pub job_id: i64,
    pub attempt: u32,
    pub outcome: Outcome,
    /// Metric points the attempt emitted in all, so the coordinator can detect lost batches.
    pub metric_count: u64,
    /// Every metric point of the attempt, sent again after [`DeliveryAck::NeedMetrics`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<Vec<MetricPoint>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "ack", rename_all = "snake_case", deny_unknown_fields)]
pub enum DeliveryAck {
    /// Committed; the worker may forget the outcome.
    Committed,
    /// The job was already finished by an earlier delivery; this one changed nothing.
    Duplicate,
    /// The attempt is no longer current (cancelled, or the job was finished elsewhere); forget it.
    Stale,
    /// Fewer metric points are stored than the delivery counts: send them all again with
    /// `metrics` set. Nothing was committed yet.
    NeedMetrics { stored: u64 },
}

/// A client submits a sweep file (query on `coord/submit`). The coordinator parses it again
/// and adds the jobs it does not already hold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubmitSweep {
    /// The file's name, for error messages.
    pub file_name: String,
    /// The TOML text.
    pub source: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubmitReply {
    pub sweep: String,
    /// Jobs added by this submission.
    pub added: u64,
    /// Jobs of the sweep that were already in the database.
    pub existing: u64,
}

/// Asks for the state of one sweep or of all (query on `coord/status`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusRequest {
    pub sweep: Option<String>,
}

#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobCounts {
    pub queued: u64,
    pub running: u64,
    pub done: u64,
    pub failed: u64,
    pub cancelled: u64,
}

impl JobCounts {
    pub fn total(&self) -> u64 {
        self.queued + self.running + self.done + self.failed + self.cancelled
    }

    /// Nothing left to run.
    pub fn finished(&self) -> bool {
        self.queued == 0 && self.running == 0
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepStatus {
    pub name: String,
    pub counts: JobCounts,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkerStatus {
    pub worker_id: String,
    pub host: String,
    pub slots: u32,
    pub alive: bool,
    pub running: u32,
    pub completed: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusReply {
    pub sweeps: Vec<SweepStatus>,
    pub workers: Vec<WorkerStatus>,
}

/// Cancels the queued and running jobs of a sweep (query on `coord/cancel`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CancelRequest {
    pub sweep: String,
}

/// Re-queues the failed (and cancelled, if asked) jobs of a sweep (query on `coord/retry`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RetryRequest {
    pub sweep: String,
    #[serde(default)]
    pub include_cancelled: bool,
}

/// How many jobs a cancel or retry changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChangedReply {
    pub sweep: String,
    pub changed: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_version_check() {
        let msg = LeaseRequest { worker_id: "w1".into(), max_jobs: 2 };
        let bytes = encode(&msg);
        assert_eq!(decode::<LeaseRequest>(&bytes).unwrap(), msg);
        let other = br#"{"v": 2, "body": {"worker_id": "w1", "max_jobs": 2}}"#;
        assert_eq!(
            decode::<LeaseRequest>(other).unwrap_err(),
            DecodeError::Version { got: 2, expected: PROTOCOL_VERSION }
        );
        assert!(matches!(decode::<LeaseRequest>(b"\x00garbage"), Err(DecodeError::Malformed(_))));
        let wrong_shape = br#"{"v": 1, "body": {"worker": "w1"}}"#;
        assert!(matches!(decode::<LeaseRequest>(wrong_shape), Err(DecodeError::Malformed(_))));
    }

    #[test]
    fn replies_round_trip() {
        let ok: Reply<DeliveryAck> = Ok(DeliveryAck::NeedMetrics { stored: 3 });
        assert_eq!(decode::<Reply<DeliveryAck>>(&encode(&ok)).unwrap(), ok);
        let err: Reply<DeliveryAck> = Err(ErrorReply { code: ErrorCode::Invalid, message: "no".into() });
        assert_eq!(decode::<Reply<DeliveryAck>>(&encode(&err)).unwrap(), err);
    }

    /// The version-1 wire form of a message, pinned: changing it requires a version bump.
    #[test]
    fn version_1_wire_form() {
        let d = Delivery {
            worker_id: "w".into(),
            job_id: 4,
            attempt: 1,
            outcome: Outcome::Failed { kind: FailureKind::Diverged, error: "NaN".into() },
            metric_count: 2,
            metrics: None,
        };
        assert_eq!(
            String::from_utf8(encode(&d)).unwrap(),
            r#"{"v":1,"body":{"worker_id":"w","job_id":4,"attempt":1,"outcome":{"status":"failed","kind":"diverged","error":"NaN"},"metric_count":2}}"#
        );
    }
}
