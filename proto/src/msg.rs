//! Wire messages between workers, clients and the coordinator.
//!
//! Every message travels inside an [`Envelope`] that carries the protocol version; [`decode`]
//! checks it before it looks at the body, so a peer of another version gets
//! [`DecodeError::Version`], never a confusing parse error. Requests are Zenoh queries to the
//! coordinator's queryables (see [`crate::keys`]); metric batches are publications.
//!
//! Unless a type says otherwise it exists since protocol version 1. Version 2 added the trained
//! model to a done outcome ([`Outcome::Done::model`], uploaded in [`UploadChunk`]s,
//! [`DeliveryAck::NeedModel`]), checkpoints ([`CheckpointSave`], [`CheckpointFetch`],
//! [`CheckpointDiscard`], [`Lease::resume`]), the upload limits of [`HelloAck`], the model
//! store in [`StatusReply`] and [`FailureKind::TooLarge`]. Version 3 added the sender's release
//! to the [`Envelope`], the worker's [`Capabilities`] to its [`WorkerHello`] (the coordinator
//! leases a job only to a worker that can run it), the [`Provenance`] of a [`Delivery`],
//! [`FailureKind::Machine`], and what queued jobs wait for ([`SweepStatus::waiting`]) and what
//! each worker offers ([`WorkerStatus::capabilities`]) in [`StatusReply`]. Version 4 added each
//! job's estimated seconds to a submitted sweep ([`SubmitSweep::estimates`], from `dha
//! estimate`, for the dashboard's time left); nothing else changed its form.

use serde::{Deserialize, Serialize, de::DeserializeOwned};

pub use crate::caps::{Capabilities, Provenance};
use crate::job::JobSpec;
use crate::result::{JobResult, MetricPoint};

/// The protocol version this build speaks. Bump it on any change of a message's wire form (the
/// pinned forms of every message in this module's tests fail until it is).
pub const PROTOCOL_VERSION: u32 = 5;

/// The dha release of this build, sent in every envelope.
pub const RELEASE: &str = env!("CARGO_PKG_VERSION");

/// What goes on the wire: the version, the sender's release (since version 3), then the
/// message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Envelope<T> {
    pub v: u32,
    pub release: String,
    pub body: T,
}

/// Why bytes could not be read as a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The peer speaks protocol `got` (release `release` when it says, since version 3).
    #[error("{}", version_mismatch(*got, release.as_deref()))]
    Version { got: u32, expected: u32, release: Option<String> },
    #[error("malformed message: {0}")]
    Malformed(String),
}

/// What a protocol version mismatch says: both versions and releases, and which side to
/// upgrade (the one with the older protocol).
pub fn version_mismatch(peer: u32, peer_release: Option<&str>) -> String {
    let peer_release = peer_release.map_or_else(|| "an older release".to_owned(), |r| format!("dha {r}"));
    let advice = if peer < PROTOCOL_VERSION {
        format!("upgrade the peer to dha {RELEASE}")
    } else {
        format!("upgrade this side to the peer's release ({peer_release})")
    };
    format!(
        "protocol version mismatch: the peer ({peer_release}) speaks protocol {peer}, this build (dha {RELEASE}) speaks protocol {PROTOCOL_VERSION}; {advice}: the coordinator and every worker must run one release"
    )
}

#[derive(Deserialize)]
struct VersionProbe {
    v: u32,
    /// Anything: a peer's release is only read when it is a string.
    #[serde(default)]
    release: Option<serde_json::Value>,
}

#[derive(Serialize)]
struct EnvelopeRef<'a, T> {
    v: u32,
    release: &'a str,
    body: &'a T,
}

/// Serialises a message with the current protocol version.
pub fn encode<T: Serialize>(body: &T) -> Vec<u8> {
    serde_json::to_vec(&EnvelopeRef { v: PROTOCOL_VERSION, release: RELEASE, body }).expect("protocol messages always serialise")
}

/// Reads a message, checking the protocol version first.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
    let probe: VersionProbe =
        serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed(format!("no protocol envelope ({e})")))?;
    if probe.v != PROTOCOL_VERSION {
        // A release string is the peer's to choose: keep it short in messages.
        let release = probe.release.as_ref().and_then(serde_json::Value::as_str).map(|r| r.chars().take(40).collect());
        return Err(DecodeError::Version { got: probe.v, expected: PROTOCOL_VERSION, release });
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
    /// What it can run (since version 3).
    pub capabilities: Capabilities,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HelloAck {
    /// How long a lease lasts without renewal.
    pub lease_ms: u64,
    /// How often the worker should renew its leases.
    pub renew_every_ms: u64,
    /// The largest model file the coordinator accepts (since version 2): a worker refuses to
    /// send a larger one.
    pub max_model_bytes: u64,
    /// The largest chunk of a model upload, in bytes before encoding (since version 2).
    pub chunk_bytes: u64,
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
    /// A checkpoint of an earlier attempt to continue from (since version 2): fetch it with
    /// [`CheckpointFetch`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resume: Option<ResumeFrom>,
    /// Where a trial of a pruned search stops (since version 5): absent for every other job,
    /// which runs to its end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub until: Option<Until>,
}

/// Where a trial of a pruned search stops, counted in validation checks. Since version 5.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "then", rename_all = "snake_case", deny_unknown_fields)]
pub enum Until {
    /// At its `checks`-th validation check, save a checkpoint there and stop for a decision:
    /// deliver [`Outcome::Paused`], without testing the model.
    Pause { checks: u32 },
    /// End training at its `checks`-th validation check, as early stopping ends it (a pruned
    /// trial: from the checkpoint of its rung), then test and deliver as any job.
    Stop { checks: u32 },
}

/// A trial stopped at a rung: its validation metrics at that check. Since version 5.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RungReport {
    /// The validation checks made (the rung's).
    pub checks: u32,
    /// The epoch of that check.
    pub epoch: u32,
    /// `val_loss`, `val_reconstruction`, ... at that check; NaN travels as `null`.
    pub metrics: std::collections::BTreeMap<String, Option<f64>>,
}

/// The checkpoint a lease continues from. Since version 2.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResumeFrom {
    /// The attempt that saved it.
    pub attempt: u32,
    /// Epochs it holds (trained, validated and reported); a mid-epoch checkpoint holds part of
    /// the next one too.
    pub epochs_done: u32,
    pub checkpoint: BlobRef,
}

/// A worker commits the checkpoint it uploaded in [`UploadChunk`]s (query on
/// `coord/checkpoint`): the coordinator keeps it as the job's newest, replacing the one before
/// in one transaction. Since version 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointSave {
    pub worker_id: String,
    pub job_id: i64,
    pub attempt: u32,
    pub epochs_done: u32,
    /// Taken between two batches of the next epoch rather than after an epoch.
    pub mid_epoch: bool,
    pub checkpoint: BlobRef,
}

/// Whether a checkpoint was kept: not when the attempt is no longer current (stop sending), or
/// its bytes have not all arrived (`received` of them: upload the rest). Since version 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "saved", rename_all = "snake_case", deny_unknown_fields)]
pub enum CheckpointAck {
    Stored,
    NotCurrent,
    NeedBytes { received: u64 },
}

/// A worker fetches a piece of the checkpoint its lease resumes from (query on
/// `coord/fetch`). Since version 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointFetch {
    pub worker_id: String,
    pub job_id: i64,
    /// The attempt the worker holds (the lease's).
    pub attempt: u32,
    pub offset: u64,
    /// At most this many bytes.
    pub len: u64,
}

/// A piece of a job's checkpoint. Since version 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointPiece {
    /// The checkpoint (which may be newer than the lease's if the job's last attempt saved
    /// another meanwhile: the worker then starts over with this one).
    pub checkpoint: BlobRef,
    pub offset: u64,
    /// base64, as [`UploadChunk::data`].
    pub data: String,
}

impl CheckpointPiece {
    pub fn bytes(&self) -> Result<Vec<u8>, DecodeError> {
        use base64::Engine;
        base64::engine::general_purpose::STANDARD
            .decode(&self.data)
            .map_err(|e| DecodeError::Malformed(format!("checkpoint piece data is not base64: {e}")))
    }
}

/// A worker reports that the checkpoint its lease named could not be used (checksum, another
/// job's, unreadable): the coordinator deletes it and records why on the attempt, which starts
/// from epoch 0 (query on `coord/discard`). Since version 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointDiscard {
    pub worker_id: String,
    pub job_id: i64,
    pub attempt: u32,
    pub checkpoint: BlobRef,
    pub reason: String,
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

/// A file by its content (a model, a checkpoint): the SHA-256 (lowercase hex) and size of its
/// bytes. Since version 2.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlobRef {
    pub sha256: String,
    pub size: u64,
}

/// How an attempt ended.
// One per job, made once and serialised: the size of `Done` costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case", deny_unknown_fields)]
pub enum Outcome {
    Done {
        result: JobResult,
        /// The model the result was computed with (since version 2; every training job has
        /// one, a no-op job when asked). Its bytes are uploaded in [`UploadChunk`]s before the
        /// delivery; the coordinator commits the result and the model together or neither.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        model: Option<BlobRef>,
    },
    /// The job itself failed; retrying the same spec gives the same failure.
    Failed {
        kind: FailureKind,
        error: String,
    },
    /// The worker gives the job back unfinished (it is shutting down).
    Released,
    /// A trial of a pruned search reached the rung its lease named ([`Until::Pause`]); its
    /// checkpoint there was saved first. Since version 5.
    Paused { rung: RungReport },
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
    /// The trained model is larger than the coordinator accepts (since version 2).
    TooLarge,
    /// This worker cannot run the job (its instruction set, memory or datasets), another may:
    /// the coordinator re-queues the job for the other workers without counting the attempt
    /// (since version 3).
    Machine,
}

impl FailureKind {
    pub fn as_str(self) -> &'static str {
        match self {
            FailureKind::Diverged => "diverged",
            FailureKind::BadInput => "bad_input",
            FailureKind::Internal => "internal",
            FailureKind::TooLarge => "too_large",
            FailureKind::Machine => "machine",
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
    /// Where the attempt ran (since version 3; absent in an outcome spooled by an older
    /// release).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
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
    /// The coordinator holds only the first `received` bytes of the delivery's model (none
    /// after a restart): upload the rest from there, then deliver again. Nothing was committed
    /// yet. Since version 2.
    NeedModel { received: u64 },
}

/// What an upload carries. Since version 2.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlobKind {
    /// The model of a done outcome, committed by its [`Delivery`].
    #[default]
    Model,
    /// A training checkpoint, committed by a [`CheckpointSave`].
    Checkpoint,
}

/// A piece of one of an attempt's files (its model, or a checkpoint), uploaded before the
/// message that commits it (query on `coord/upload`). Pieces go in order; a piece the
/// coordinator has already is acknowledged again. Since version 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UploadChunk {
    pub worker_id: String,
    pub job_id: i64,
    pub attempt: u32,
    pub kind: BlobKind,
    /// The whole file's content reference (the same in every piece).
    pub blob: BlobRef,
    /// Where in the file this piece starts.
    pub offset: u64,
    /// The piece's bytes, base64 (standard alphabet, padded); at most
    /// [`HelloAck::chunk_bytes`] before encoding.
    pub data: String,
}

impl UploadChunk {
    /// The piece of `file` (of `kind`) at `offset`, at most `chunk` bytes.
    pub fn of(ids: (&str, i64, u32), (kind, blob): (BlobKind, &BlobRef), file: &[u8], offset: u64, chunk: u64) -> UploadChunk {
        use base64::Engine;
        let start = (offset as usize).min(file.len());
        let end = start.saturating_add(chunk.max(1) as usize).min(file.len());
        UploadChunk {
            worker_id: ids.0.to_owned(),
            job_id: ids.1,
            attempt: ids.2,
            kind,
            blob: blob.clone(),
            offset,
            data: base64::engine::general_purpose::STANDARD.encode(&file[start..end]),
        }
    }

    /// The piece's bytes.
    pub fn bytes(&self) -> Result<Vec<u8>, DecodeError> {
        use base64::Engine;
        base64::engine::general_purpose::STANDARD
            .decode(&self.data)
            .map_err(|e| DecodeError::Malformed(format!("model chunk data is not base64: {e}")))
    }

    /// An upper bound of [`UploadChunk::bytes`]'s length, without decoding.
    pub fn decoded_len_bound(&self) -> u64 {
        (self.data.len() as u64).div_ceil(4) * 3
    }
}

/// The coordinator holds the first `received` bytes of the model; `complete` once they are all
/// there and match its SHA-256. Since version 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UploadAck {
    pub received: u64,
    pub complete: bool,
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
    /// Each job's estimated seconds on one slot, in the sweep's job order (`dha estimate`);
    /// empty when the client made none. Since version 4.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub estimates: Vec<f64>,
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
    /// Trials of a pruned search stopped at a rung, waiting for their decision (since version 5).
    #[serde(default)]
    pub paused: u64,
    /// Trials a search stopped early (since version 5).
    #[serde(default)]
    pub pruned: u64,
}

impl JobCounts {
    pub fn total(&self) -> u64 {
        self.queued + self.running + self.done + self.failed + self.cancelled + self.paused + self.pruned
    }

    /// Nothing left to run.
    pub fn finished(&self) -> bool {
        self.queued == 0 && self.running == 0 && self.paused == 0
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepStatus {
    pub name: String,
    pub counts: JobCounts,
    /// Attempts that continued from a checkpoint (since version 2).
    pub resumed: ResumeCounts,
    /// Queued jobs no attached worker can run, by reason (since version 3).
    pub waiting: Vec<Waiting>,
}

/// Queued jobs of a sweep that no attached worker can run now, and why (since version 3).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waiting {
    pub jobs: u64,
    /// The lowest id among them.
    pub first_job: i64,
    /// `needs bf16; no attached worker has AMX or AVX-512 BF16`.
    pub reason: String,
}

/// A sweep's attempts that continued from a checkpoint of an earlier attempt, and the epochs
/// they did not train again.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResumeCounts {
    pub attempts: u64,
    pub epochs_saved: u64,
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
    /// What it told in its hello (since version 3; `None` for a worker row of an older
    /// release).
    pub capabilities: Option<Capabilities>,
}

/// The coordinator's store of models (since version 2).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelStoreStatus {
    /// Distinct model files stored (identical files are stored once).
    pub models: u64,
    /// Their bytes in all.
    pub bytes: u64,
    /// Results that have a model.
    pub results_with_model: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusReply {
    pub sweeps: Vec<SweepStatus>,
    pub workers: Vec<WorkerStatus>,
    /// Since version 2.
    pub models: ModelStoreStatus,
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
        let other = br#"{"v": 9, "body": {"worker_id": "w1", "max_jobs": 2}}"#;
        assert_eq!(
            decode::<LeaseRequest>(other).unwrap_err(),
            DecodeError::Version { got: 9, expected: PROTOCOL_VERSION, release: None }
        );
        assert!(matches!(decode::<LeaseRequest>(b"\x00garbage"), Err(DecodeError::Malformed(_))));
        let wrong_shape = br#"{"v": 5, "release": "0.1.0", "body": {"worker": "w1"}}"#;
        assert!(matches!(decode::<LeaseRequest>(wrong_shape), Err(DecodeError::Malformed(_))));
    }

    #[test]
    fn replies_round_trip() {
        let ok: Reply<DeliveryAck> = Ok(DeliveryAck::NeedMetrics { stored: 3 });
        assert_eq!(decode::<Reply<DeliveryAck>>(&encode(&ok)).unwrap(), ok);
        let err: Reply<DeliveryAck> = Err(ErrorReply { code: ErrorCode::Invalid, message: "no".into() });
        assert_eq!(decode::<Reply<DeliveryAck>>(&encode(&err)).unwrap(), err);
    }

    fn caps() -> Capabilities {
        Capabilities {
            cores: 2,
            threads_per_job: 1,
            f32_isa: "avx2".into(),
            bf16: None,
            max_memory: 8 << 30,
            datasets: vec!["mini_cheetah/flat".into()],
        }
    }

    /// The version-3 wire form of every message, pinned: changing any of them requires a
    /// version bump (and a new pin). Written as `{"v":5,"body":..}`; the envelope also carries
    /// this build's release after the version.
    #[test]
    fn version_5_wire_forms() {
        use crate::job::JobSpec;
        let with_release = |text: &str| text.replacen(r#"{"v":5,"body""#, &format!(r#"{{"v":5,"release":"{RELEASE}","body""#), 1);
        let pin = |text: &str, bytes: Vec<u8>| assert_eq!(String::from_utf8(bytes).unwrap(), with_release(text));
        let model = BlobRef { sha256: "ab".repeat(32), size: 1234 };
        let result = crate::JobResult {
            state_pred_loss: 0.5,
            mse: f64::NAN,
            pred_loss_per_step: vec![0.25],
            dt: 0.1,
            epochs: 3,
            best_epoch: 2,
            best_val_loss: 0.75,
            train_seconds: 1.5,
            params: 10,
            state_dim: 2,
            latent_dim: 4,
            hidden: 8,
            eigenvalues: vec![crate::Eigenvalue { re: 1.0, im: 0.0, isotypic: "all".into() }],
            spectral_radius: Some(1.0),
            resumed_epochs: None,
            observables: Vec::new(),
            energy: None,
        };
        pin(
            r#"{"v":5,"body":{"worker_id":"w","host":"h","pid":7,"slots":2,"release":"0.1.0","capabilities":{"cores":2,"threads_per_job":1,"f32_isa":"avx2","bf16":null,"max_memory":8589934592,"datasets":["mini_cheetah/flat"]}}}"#,
            encode(&WorkerHello { worker_id: "w".into(), host: "h".into(), pid: 7, slots: 2, release: "0.1.0".into(), capabilities: caps() }),
        );
        pin(
            r#"{"v":5,"body":{"lease_ms":30000,"renew_every_ms":10000,"max_model_bytes":268435456,"chunk_bytes":1048576}}"#,
            encode(&HelloAck { lease_ms: 30000, renew_every_ms: 10000, max_model_bytes: 256 << 20, chunk_bytes: 1 << 20 }),
        );
        pin(r#"{"v":5,"body":{"worker_id":"w","max_jobs":2}}"#, encode(&LeaseRequest { worker_id: "w".into(), max_jobs: 2 }));
        let spec = JobSpec::from_json(r#"{"system": {"kind": "noop", "sleep_ms": 5}}"#).unwrap();
        let resume = ResumeFrom { attempt: 1, epochs_done: 8, checkpoint: BlobRef { sha256: "cd".repeat(32), size: 99 } };
        let lease = Lease { job_id: 3, attempt: 2, sweep: "s".into(), spec, lease_ms: 30000, resume: Some(resume), until: Some(Until::Pause { checks: 5 }) };
        let text = String::from_utf8(encode(&LeaseGrant { leases: vec![lease], retry_after_ms: 0 })).unwrap();
        assert!(text.starts_with(&with_release(r#"{"v":5,"body":{"leases""#)), "{text}");
        assert!(text.contains(r#"{"leases":[{"job_id":3,"attempt":2,"sweep":"s","spec":{"system":{"kind":"noop","sleep_ms":5,"metric_points":0},"#), "{text}");
        assert!(
            text.ends_with(&format!(r#""lease_ms":30000,"resume":{{"attempt":1,"epochs_done":8,"checkpoint":{{"sha256":"{}","size":99}}}},"until":{{"then":"pause","checks":5}}}}],"retry_after_ms":0}}}}"#, "cd".repeat(32))),
            "{text}"
        );
        pin(
            r#"{"v":5,"body":{"worker_id":"w","attempts":[{"job_id":3,"attempt":1}]}}"#,
            encode(&RenewRequest { worker_id: "w".into(), attempts: vec![AttemptRef { job_id: 3, attempt: 1 }] }),
        );
        pin(r#"{"v":5,"body":{"revoked":[]}}"#, encode(&RenewReply { revoked: vec![] }));
        pin(
            r#"{"v":5,"body":{"worker_id":"w","job_id":3,"attempt":1,"points":[{"step":0,"name":"train_loss","value":null}]}}"#,
            encode(&MetricBatch {
                worker_id: "w".into(),
                job_id: 3,
                attempt: 1,
                points: vec![crate::MetricPoint { step: 0, name: "train_loss".into(), value: f64::NAN }],
            }),
        );
        let done = Delivery {
            worker_id: "w".into(),
            job_id: 4,
            attempt: 1,
            outcome: Outcome::Done { result, model: Some(model.clone()) },
            metric_count: 2,
            metrics: None,
            provenance: Some(Provenance { host: "h".into(), release: "0.1.0".into(), isa: "avx512+amx-bf16".into(), threads: 2 }),
        };
        pin(
            &format!(
                r#"{{"v":5,"body":{{"worker_id":"w","job_id":4,"attempt":1,"outcome":{{"status":"done","result":{{"state_pred_loss":0.5,"mse":null,"pred_loss_per_step":[0.25],"dt":0.1,"epochs":3,"best_epoch":2,"best_val_loss":0.75,"train_seconds":1.5,"params":10,"state_dim":2,"latent_dim":4,"hidden":8,"eigenvalues":[{{"re":1.0,"im":0.0,"isotypic":"all"}}],"spectral_radius":1.0,"observables":[],"energy":null}},"model":{{"sha256":"{}","size":1234}}}},"metric_count":2,"provenance":{{"host":"h","release":"0.1.0","isa":"avx512+amx-bf16","threads":2}}}}}}"#,
                "ab".repeat(32)
            ),
            encode(&done),
        );
        let failed = Delivery {
            outcome: Outcome::Failed { kind: FailureKind::TooLarge, error: "big".into() },
            metric_count: 0,
            provenance: None,
            ..done.clone()
        };
        pin(
            r#"{"v":5,"body":{"worker_id":"w","job_id":4,"attempt":1,"outcome":{"status":"failed","kind":"too_large","error":"big"},"metric_count":0}}"#,
            encode(&failed),
        );
        let machine = Delivery {
            outcome: Outcome::Failed { kind: FailureKind::Machine, error: "no bf16".into() },
            metric_count: 0,
            provenance: None,
            ..done.clone()
        };
        pin(
            r#"{"v":5,"body":{"worker_id":"w","job_id":4,"attempt":1,"outcome":{"status":"failed","kind":"machine","error":"no bf16"},"metric_count":0}}"#,
            encode(&machine),
        );
        let released = Delivery { outcome: Outcome::Released, metric_count: 0, provenance: None, ..done.clone() };
        pin(
            r#"{"v":5,"body":{"worker_id":"w","job_id":4,"attempt":1,"outcome":{"status":"released"},"metric_count":0}}"#,
            encode(&released),
        );
        let mut metrics = std::collections::BTreeMap::new();
        metrics.insert("val_loss".to_owned(), Some(0.25));
        metrics.insert("val_latent".to_owned(), None);
        let paused = Delivery {
            outcome: Outcome::Paused { rung: RungReport { checks: 5, epoch: 10, metrics } },
            metric_count: 40,
            provenance: None,
            ..done.clone()
        };
        pin(
            r#"{"v":5,"body":{"worker_id":"w","job_id":4,"attempt":1,"outcome":{"status":"paused","rung":{"checks":5,"epoch":10,"metrics":{"val_latent":null,"val_loss":0.25}}},"metric_count":40}}"#,
            encode(&paused),
        );
        assert_eq!(serde_json::to_string(&Until::Pause { checks: 5 }).unwrap(), r#"{"then":"pause","checks":5}"#);
        assert_eq!(serde_json::to_string(&Until::Stop { checks: 15 }).unwrap(), r#"{"then":"stop","checks":15}"#);
        pin(r#"{"v":5,"body":{"Ok":{"ack":"need_model","received":10}}}"#, encode(&Ok::<_, ErrorReply>(DeliveryAck::NeedModel { received: 10 })));
        pin(r#"{"v":5,"body":{"Ok":{"ack":"need_metrics","stored":3}}}"#, encode(&Ok::<_, ErrorReply>(DeliveryAck::NeedMetrics { stored: 3 })));
        pin(
            r#"{"v":5,"body":{"Err":{"code":"unavailable","message":"busy"}}}"#,
            encode(&Err::<DeliveryAck, _>(ErrorReply { code: ErrorCode::Unavailable, message: "busy".into() })),
        );
        let chunk = UploadChunk::of(("w", 4, 1), (BlobKind::Model, &model), b"hello model", 6, 100);
        assert_eq!(chunk.bytes().unwrap(), b"model");
        pin(
            &format!(r#"{{"v":5,"body":{{"worker_id":"w","job_id":4,"attempt":1,"kind":"model","blob":{{"sha256":"{}","size":1234}},"offset":6,"data":"bW9kZWw="}}}}"#, "ab".repeat(32)),
            encode(&chunk),
        );
        let ck = BlobRef { sha256: "ef".repeat(32), size: 7 };
        let piece = UploadChunk::of(("w", 4, 1), (BlobKind::Checkpoint, &ck), b"ckpt", 0, 100);
        assert!(String::from_utf8(encode(&piece)).unwrap().contains(r#""kind":"checkpoint""#));
        pin(
            &format!(r#"{{"v":5,"body":{{"worker_id":"w","job_id":4,"attempt":1,"epochs_done":6,"mid_epoch":true,"checkpoint":{{"sha256":"{}","size":7}}}}}}"#, "ef".repeat(32)),
            encode(&CheckpointSave { worker_id: "w".into(), job_id: 4, attempt: 1, epochs_done: 6, mid_epoch: true, checkpoint: ck.clone() }),
        );
        pin(r#"{"v":5,"body":{"Ok":{"saved":"stored"}}}"#, encode(&Ok::<_, ErrorReply>(CheckpointAck::Stored)));
        pin(r#"{"v":5,"body":{"Ok":{"saved":"not_current"}}}"#, encode(&Ok::<_, ErrorReply>(CheckpointAck::NotCurrent)));
        pin(r#"{"v":5,"body":{"Ok":{"saved":"need_bytes","received":3}}}"#, encode(&Ok::<_, ErrorReply>(CheckpointAck::NeedBytes { received: 3 })));
        pin(
            r#"{"v":5,"body":{"worker_id":"w","job_id":4,"attempt":2,"offset":0,"len":1048576}}"#,
            encode(&CheckpointFetch { worker_id: "w".into(), job_id: 4, attempt: 2, offset: 0, len: 1 << 20 }),
        );
        pin(
            &format!(r#"{{"v":5,"body":{{"checkpoint":{{"sha256":"{}","size":7}},"offset":0,"data":"Y2twdA=="}}}}"#, "ef".repeat(32)),
            encode(&CheckpointPiece { checkpoint: ck.clone(), offset: 0, data: "Y2twdA==".into() }),
        );
        pin(
            &format!(r#"{{"v":5,"body":{{"worker_id":"w","job_id":4,"attempt":2,"checkpoint":{{"sha256":"{}","size":7}},"reason":"bad"}}}}"#, "ef".repeat(32)),
            encode(&CheckpointDiscard { worker_id: "w".into(), job_id: 4, attempt: 2, checkpoint: ck, reason: "bad".into() }),
        );
        pin(r#"{"v":5,"body":{"received":11,"complete":true}}"#, encode(&UploadAck { received: 11, complete: true }));
        pin(r#"{"v":5,"body":{"file_name":"s.toml","source":"x"}}"#, encode(&SubmitSweep { file_name: "s.toml".into(), source: "x".into(), estimates: Vec::new() }));
        pin(r#"{"v":5,"body":{"file_name":"s.toml","source":"x","estimates":[1.5,20.0]}}"#, encode(&SubmitSweep { file_name: "s.toml".into(), source: "x".into(), estimates: vec![1.5, 20.0] }));
        pin(r#"{"v":5,"body":{"sweep":"s","added":1,"existing":0}}"#, encode(&SubmitReply { sweep: "s".into(), added: 1, existing: 0 }));
        pin(r#"{"v":5,"body":{"sweep":null}}"#, encode(&StatusRequest { sweep: None }));
        pin(
            r#"{"v":5,"body":{"sweeps":[{"name":"s","counts":{"queued":1,"running":0,"done":2,"failed":0,"cancelled":0,"paused":0,"pruned":0},"resumed":{"attempts":1,"epochs_saved":30},"waiting":[{"jobs":4,"first_job":7,"reason":"needs bf16"}]}],"workers":[{"worker_id":"w","host":"h","slots":2,"alive":true,"running":1,"completed":5,"capabilities":{"cores":2,"threads_per_job":1,"f32_isa":"avx2","bf16":null,"max_memory":8589934592,"datasets":["mini_cheetah/flat"]}}],"models":{"models":2,"bytes":300,"results_with_model":2}}}"#,
            encode(&StatusReply {
                sweeps: vec![SweepStatus {
                    name: "s".into(),
                    counts: JobCounts { queued: 1, done: 2, ..JobCounts::default() },
                    resumed: ResumeCounts { attempts: 1, epochs_saved: 30 },
                    waiting: vec![Waiting { jobs: 4, first_job: 7, reason: "needs bf16".into() }],
                }],
                workers: vec![WorkerStatus {
                    worker_id: "w".into(),
                    host: "h".into(),
                    slots: 2,
                    alive: true,
                    running: 1,
                    completed: 5,
                    capabilities: Some(caps()),
                }],
                models: ModelStoreStatus { models: 2, bytes: 300, results_with_model: 2 },
            }),
        );
        pin(r#"{"v":5,"body":{"sweep":"s"}}"#, encode(&CancelRequest { sweep: "s".into() }));
        pin(r#"{"v":5,"body":{"sweep":"s","include_cancelled":true}}"#, encode(&RetryRequest { sweep: "s".into(), include_cancelled: true }));
        pin(r#"{"v":5,"body":{"sweep":"s","changed":3}}"#, encode(&ChangedReply { sweep: "s".into(), changed: 3 }));
    }

    /// A peer of an older protocol (version 2 had no release in its envelope) is told what it
    /// is and what to upgrade, not misread; so is a newer one, with its release.
    #[test]
    fn other_versions_are_refused_naming_both() {
        let v2 = br#"{"v":2,"body":{"worker_id":"w","job_id":4,"attempt":1,"outcome":{"status":"failed","kind":"diverged","error":"NaN"},"metric_count":2}}"#;
        let e = decode::<Delivery>(v2).unwrap_err();
        assert_eq!(e, DecodeError::Version { got: 2, expected: 5, release: None });
        let text = e.to_string();
        assert!(text.contains("speaks protocol 2") && text.contains("speaks protocol 5"), "{text}");
        assert!(text.contains(&format!("upgrade the peer to dha {RELEASE}")), "{text}");
        let v6 = br#"{"v":6,"release":"0.3.0","body":{}}"#;
        let text = decode::<Delivery>(v6).unwrap_err().to_string();
        assert!(text.contains("(dha 0.3.0) speaks protocol 6") && text.contains("upgrade this side to the peer's release (dha 0.3.0)"), "{text}");
    }
}
