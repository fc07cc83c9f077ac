//! Every parser of outside text in `dha-proto` returns a value or an error on any input, never
//! panics: sweep files (`Sweep::parse`, errors located in the file), job files
//! (`JobSpec::from_json`, errors naming the field), every wire message (`decode`), credentials
//! and namespaces. Random inputs, and mutations of valid ones so that parsing gets past the
//! first byte; a few hundred cases each, so the whole file runs in seconds.

use dha_proto::msg::{
    AttemptRef, BlobKind, BlobRef, CancelRequest, ChangedReply, CheckpointAck, CheckpointDiscard, CheckpointFetch,
    CheckpointPiece, CheckpointSave, DecodeError, Delivery, DeliveryAck, ErrorReply, FailureKind, HelloAck, JobCounts,
    Lease, LeaseGrant, LeaseRequest, MetricBatch, ModelStoreStatus, Outcome, PROTOCOL_VERSION, RenewReply,
    RenewRequest, ResumeCounts, ResumeFrom, RetryRequest, StatusReply, StatusRequest, SubmitReply, SubmitSweep,
    SweepStatus, UploadAck, UploadChunk, WorkerHello, WorkerStatus, decode, encode,
};
use dha_proto::{JobDraft, JobResult, JobSpec, MetricPoint, Sweep};
use proptest::prelude::*;
use proptest::test_runner::Config;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// 256 cases a test (seconds in CI); `PROPTEST_CASES=N` runs more for a deeper search.
fn config() -> Config {
    let cases = if std::env::var_os("PROPTEST_CASES").is_some() { Config::default().cases } else { 256 };
    Config { cases, failure_persistence: None, ..Config::default() }
}

/// One change to a text: replace, insert or delete a character, or duplicate a span.
#[derive(Clone, Debug)]
enum Edit {
    Replace(usize, char),
    Insert(usize, char),
    Delete(usize),
    Duplicate(usize, usize),
}

/// Characters that matter to TOML and JSON, and a few that do not.
fn interesting_char() -> impl Strategy<Value = char> {
    prop_oneof![
        prop::sample::select(vec![
            '"', '\'', '[', ']', '{', '}', '=', ',', '.', ':', '\n', ' ', '#', '\\', '-', '+', '0', '9', 'e', 'x', 'n',
            't', 'é', '\u{1F600}', '\0'
        ]),
        any::<char>(),
    ]
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), interesting_char()).prop_map(|(i, c)| Edit::Replace(i, c)),
        (any::<usize>(), interesting_char()).prop_map(|(i, c)| Edit::Insert(i, c)),
        any::<usize>().prop_map(Edit::Delete),
        (any::<usize>(), 1usize..40).prop_map(|(i, n)| Edit::Duplicate(i, n)),
    ];
    prop::collection::vec(edit, 1..6)
}

/// `text` with `edits` applied (positions taken modulo its length, in characters).
fn mutate(text: &str, edits: &[Edit]) -> String {
    let mut c: Vec<char> = text.chars().collect();
    for e in edits {
        let n = c.len().max(1);
        match *e {
            Edit::Replace(i, ch) if !c.is_empty() => c[i % n] = ch,
            Edit::Insert(i, ch) => c.insert(i % (c.len() + 1), ch),
            Edit::Delete(i) if !c.is_empty() => {
                c.remove(i % n);
            }
            Edit::Duplicate(i, len) if !c.is_empty() => {
                let start = i % n;
                let span: Vec<char> = c[start..(start + len).min(c.len())].to_vec();
                c.splice(start..start, span);
            }
            _ => {}
        }
    }
    c.into_iter().collect()
}

/// Byte-level mutations of an encoding.
fn byte_edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    // (position, kind 0..4, byte)
    prop::collection::vec((any::<usize>(), 0u8..4, any::<u8>()), 1..6)
}

fn mutate_bytes(bytes: &[u8], edits: &[(usize, u8, u8)]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for &(i, kind, byte) in edits {
        let n = b.len().max(1);
        match kind {
            0 if !b.is_empty() => b[i % n] = byte,
            1 => b.insert(i % (b.len() + 1), byte),
            2 if !b.is_empty() => {
                b.remove(i % n);
            }
            _ => b.truncate(i % (b.len() + 1)),
        }
    }
    b
}

const SWEEP: &str = r#"
name = "fuzz"
description = "a sweep to mutate"
seeds = [0, 1]
max_attempts = 2

[base]
system = { kind = "linear", state_dim = 20, noise_level = 2 }
model = { latent_ratio = 2 }
training = { epochs = 3, lr = 0.001 }

[axes]
group = ["C5", "C10"]
model = ["dae", "edae"]
train_ratio = [0.5, 1.0]

[[cases]]
noise_level = 1

[[cases]]
noise_level = 3
batch_size = 64

[plot]
x = "train_ratio"
log_y = true
band = "std"
"#;

/// A sweep error points into the file: its name, a line and column that exist, a key.
fn check_sweep_error(source: &str, e: &dha_proto::SweepError) {
    assert_eq!(e.file, "fuzz.toml");
    let lines = source.split('\n').count();
    assert!(e.line >= 1 && e.line <= lines, "line {} of {lines}: {e}", e.line);
    let line = source.split('\n').nth(e.line - 1).unwrap_or("");
    assert!(e.column >= 1 && e.column <= line.chars().count() + 1, "column {} of {line:?}: {e}", e.column);
    assert!(!e.key.is_empty() && !e.message.is_empty(), "{e:?}");
}

#[test]
fn the_sweep_to_mutate_is_valid() {
    let sweep = Sweep::parse("fuzz.toml", SWEEP).unwrap();
    assert_eq!(sweep.jobs.len(), 2 * 8 * 2);
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn sweep_files_never_panic_and_errors_are_located(text in ".{0,300}") {
        if let Err(e) = Sweep::parse("fuzz.toml", &text) {
            check_sweep_error(&text, &e);
        }
    }

    #[test]
    fn mutated_sweep_files_never_panic_and_errors_are_located(edits in edits()) {
        let text = mutate(SWEEP, &edits);
        match Sweep::parse("fuzz.toml", &text) {
            Ok(sweep) => prop_assert!(!sweep.jobs.is_empty() && sweep.jobs.len() <= dha_proto::sweep::MAX_JOBS),
            Err(e) => check_sweep_error(&text, &e),
        }
    }
}

const JOB: &str = r#"{"system": {"kind": "trajectories", "path": "reference/c10_state30", "group": "C5", "train_ratio": 0.5},
 "model": {"kind": "edae", "latent_ratio": 2, "hidden": 64, "layers": 3, "activation": "relu", "latent_weight": 0.1},
 "training": {"epochs": 3, "batch_size": 64, "lr": 0.001, "horizon": 2, "eval_horizon": 20, "test_horizon": 99,
              "patience": 5, "val_every": 1, "precision": "bf16", "checkpoint_every": 2},
 "seed": 7}"#;

/// A job that parses is valid: written out and read back it is the same job.
fn check_job(text: &str) {
    match JobSpec::from_json(text) {
        Ok(spec) => {
            let again = serde_json::to_string(&spec).unwrap();
            let back: JobSpec = serde_json::from_str(&again).expect("a resolved job reads back");
            assert_eq!(back, spec);
            assert_eq!(back.config_hash(), spec.config_hash());
        }
        // Every error names a field (`job` for the document itself).
        Err(e) => assert!(!e.message.is_empty() && !e.field.is_empty(), "{e:?}"),
    }
    // The strict form (as leases and spool files carry it) too.
    let _ = serde_json::from_str::<JobSpec>(text);
    if let Ok(draft) = JobDraft::from_json(text) {
        let _ = draft.resolve();
    }
}

#[test]
fn the_job_to_mutate_is_valid() {
    assert_eq!(JobSpec::from_json(JOB).unwrap().seed, 7);
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn job_files_never_panic(text in ".{0,200}") {
        check_job(&text);
    }

    #[test]
    fn mutated_job_files_never_panic(edits in edits()) {
        check_job(&mutate(JOB, &edits));
    }

    /// Numbers at the edges of every type in every numeric field.
    #[test]
    fn extreme_numbers_in_a_job_never_panic(
        field in prop::sample::select(vec![
            "\"latent_ratio\": 2", "\"hidden\": 64", "\"layers\": 3", "\"latent_weight\": 0.1", "\"epochs\": 3",
            "\"batch_size\": 64", "\"lr\": 0.001", "\"horizon\": 2", "\"eval_horizon\": 20", "\"test_horizon\": 99",
            "\"patience\": 5", "\"val_every\": 1", "\"checkpoint_every\": 2", "\"seed\": 7", "\"train_ratio\": 0.5",
        ]),
        value in prop::sample::select(vec![
            "0", "-1", "1e308", "-1e308", "1e-320", "18446744073709551615", "18446744073709551616", "4294967296",
            "9223372036854775807", "0.0", "NaN", "null", "1.5", "\"7\"", "[]", "{}",
        ]),
    ) {
        let (name, _) = field.split_once(':').unwrap();
        check_job(&JOB.replace(field, &format!("{name}: {value}")));
    }
}

/// A message decoded from bytes, written again, reads back the same.
fn reencodes<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
    if let Ok(v) = decode::<T>(bytes) {
        assert_eq!(decode::<T>(&encode(&v)).expect("an encoding decodes"), v);
    }
}

/// Decodes `bytes` as every message type (and the results of decoding the pieces' base64).
fn decode_as_everything(bytes: &[u8]) {
    // Types whose values compare equal after a round trip (no NaN in them).
    reencodes::<WorkerHello>(bytes);
    reencodes::<HelloAck>(bytes);
    reencodes::<LeaseRequest>(bytes);
    reencodes::<ResumeFrom>(bytes);
    reencodes::<CheckpointSave>(bytes);
    reencodes::<CheckpointAck>(bytes);
    reencodes::<CheckpointFetch>(bytes);
    reencodes::<CheckpointDiscard>(bytes);
    reencodes::<AttemptRef>(bytes);
    reencodes::<RenewRequest>(bytes);
    reencodes::<RenewReply>(bytes);
    reencodes::<BlobRef>(bytes);
    reencodes::<FailureKind>(bytes);
    reencodes::<DeliveryAck>(bytes);
    reencodes::<BlobKind>(bytes);
    reencodes::<UploadAck>(bytes);
    reencodes::<SubmitSweep>(bytes);
    reencodes::<SubmitReply>(bytes);
    reencodes::<StatusRequest>(bytes);
    reencodes::<JobCounts>(bytes);
    reencodes::<SweepStatus>(bytes);
    reencodes::<ResumeCounts>(bytes);
    reencodes::<WorkerStatus>(bytes);
    reencodes::<ModelStoreStatus>(bytes);
    reencodes::<StatusReply>(bytes);
    reencodes::<CancelRequest>(bytes);
    reencodes::<RetryRequest>(bytes);
    reencodes::<ChangedReply>(bytes);
    reencodes::<ErrorReply>(bytes);
    reencodes::<Result<SubmitReply, ErrorReply>>(bytes);
    // Types that may hold NaN (metrics, results, a job spec's floats): decoded only.
    let _ = decode::<MetricPoint>(bytes);
    let _ = decode::<MetricBatch>(bytes);
    let _ = decode::<JobResult>(bytes);
    let _ = decode::<Outcome>(bytes);
    let _ = decode::<Delivery>(bytes);
    let _ = decode::<Lease>(bytes);
    let _ = decode::<LeaseGrant>(bytes);
    let _ = decode::<Result<LeaseGrant, ErrorReply>>(bytes);
    if let Ok(piece) = decode::<CheckpointPiece>(bytes) {
        let _ = piece.bytes();
    }
    if let Ok(chunk) = decode::<UploadChunk>(bytes)
        && let Ok(data) = chunk.bytes()
    {
        assert!(data.len() as u64 <= chunk.decoded_len_bound(), "the bound bounds");
    }
    // A version other than this build's is named as such, for any body.
    if let Ok(serde_json::Value::Object(map)) = serde_json::from_slice::<serde_json::Value>(bytes)
        && let Some(v) = map.get("v").and_then(serde_json::Value::as_u64)
        && v != u64::from(PROTOCOL_VERSION)
        && v <= u64::from(u32::MAX)
    {
        assert!(
            matches!(decode::<StatusRequest>(bytes), Err(DecodeError::Version { got, expected: PROTOCOL_VERSION, .. }) if u64::from(got) == v),
            "{:?}",
            decode::<StatusRequest>(bytes)
        );
    }
}

/// Encodings of valid messages, of the types least likely to change shape.
fn valid_messages() -> Vec<Vec<u8>> {
    let blob = BlobRef { sha256: "ab".repeat(32), size: 10 };
    vec![
        encode(&LeaseRequest { worker_id: "w-1".into(), max_jobs: 4 }),
        encode(&RenewRequest {
            worker_id: "w-1".into(),
            attempts: vec![AttemptRef { job_id: 3, attempt: 1 }, AttemptRef { job_id: -1, attempt: u32::MAX }],
        }),
        encode(&MetricBatch {
            worker_id: "w-2".into(),
            job_id: 9,
            attempt: 2,
            points: vec![
                MetricPoint { step: 1, name: "train_loss".into(), value: 0.25 },
                MetricPoint { step: 2, name: "val_loss".into(), value: f64::NAN },
            ],
        }),
        encode(&SubmitSweep { file_name: "s.toml".into(), source: SWEEP.into(), estimates: Vec::new() }),
        encode(&StatusRequest { sweep: Some("fuzz".into()) }),
        encode(&StatusRequest { sweep: None }),
        encode(&UploadChunk::of(("w-3", 5, 1), (BlobKind::Model, &blob), b"0123456789", 3, 4)),
    ]
}

#[test]
fn valid_messages_round_trip() {
    let blob = BlobRef { sha256: "ab".repeat(32), size: 10 };
    let chunk = UploadChunk::of(("w-3", 5, 1), (BlobKind::Checkpoint, &blob), b"0123456789", 3, 4);
    assert_eq!(decode::<UploadChunk>(&encode(&chunk)).unwrap(), chunk);
    assert_eq!(chunk.bytes().unwrap(), b"3456");
    let lease = LeaseRequest { worker_id: "w".into(), max_jobs: 1 };
    assert_eq!(decode::<LeaseRequest>(&encode(&lease)).unwrap(), lease);
    // Another type's encoding is malformed, not a crash or a wrong value.
    assert!(matches!(decode::<RenewRequest>(&encode(&lease)), Err(DecodeError::Malformed(_))));
    for bytes in valid_messages() {
        decode_as_everything(&bytes);
    }
}

/// The JSON pointers of every value inside `doc` (itself included).
fn collect_slots(doc: &serde_json::Value, at: String, out: &mut Vec<String>) {
    match doc {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                collect_slots(v, format!("{at}/{k}"), out);
            }
        }
        serde_json::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                collect_slots(v, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
    out.push(at);
}

/// Arbitrary JSON values, to put in an envelope as a body.
fn json_value() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::Value;
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        any::<f64>().prop_map(Value::from),
        prop::sample::select(vec![
            "", "w-1", "done", "failed", "released", "stored", "need_bytes", "committed", "need_model", "model",
            "checkpoint", "bad_input", "diverged", "AAAA", "=", "not base64!", "ab",
        ])
        .prop_map(Value::from),
        ".{0,12}".prop_map(Value::from),
    ];
    leaf.prop_recursive(4, 48, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::btree_map(
                prop::sample::select(vec![
                    "worker_id", "job_id", "attempt", "max_jobs", "attempts", "points", "step", "name", "value",
                    "status", "result", "model", "kind", "error", "blob", "sha256", "size", "offset", "data", "sweep",
                    "saved", "received", "ack", "stored", "spec", "lease_ms", "leases", "retry_after_ms", "outcome",
                    "metric_count", "metrics", "code", "message", "Ok", "Err", "checkpoint", "resume", "epochs_done",
                ])
                .prop_map(str::to_owned),
                inner,
                0..6
            )
            .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        decode_as_everything(&bytes);
    }

    #[test]
    fn mutated_messages_never_panic(which in 0usize..7, edits in byte_edits()) {
        let valid = valid_messages();
        decode_as_everything(&mutate_bytes(&valid[which % valid.len()], &edits));
    }

    #[test]
    fn arbitrary_bodies_never_panic(body in json_value(), version in prop_oneof![Just(PROTOCOL_VERSION), any::<u32>()]) {
        let bytes = serde_json::to_vec(&serde_json::json!({"v": version, "body": body})).unwrap();
        decode_as_everything(&bytes);
    }

    /// A valid message with one value somewhere in it replaced by an arbitrary one.
    #[test]
    fn messages_with_a_replaced_value_never_panic(which in 0usize..7, at in any::<usize>(), value in json_value()) {
        let valid = valid_messages();
        let mut doc: serde_json::Value = serde_json::from_slice(&valid[which % valid.len()]).unwrap();
        let mut slots = Vec::new();
        collect_slots(&doc, String::new(), &mut slots);
        if let Some(slot) = doc.pointer_mut(&slots[at % slots.len()]) {
            *slot = value;
        }
        decode_as_everything(&serde_json::to_vec(&doc).unwrap());
    }

    #[test]
    fn credentials_and_namespaces_never_panic(text in ".{0,80}") {
        if let Some((user, password)) = dha_proto::net::parse_credentials(&text) {
            prop_assert!(!user.is_empty() && !password.is_empty() && !user.contains(':'));
        }
        let _ = dha_proto::Keys::new(&text);
    }
}
