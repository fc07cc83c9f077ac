//! Model uploads in progress: the pieces of each attempt's model file, in memory, until the
//! delivery that names the model commits it together with the result.
//!
//! Nothing here is durable on purpose. A coordinator killed mid-upload loses only this staging
//! area: the database never holds a part of a model, and the worker (which keeps its model in
//! its spool until the delivery is acknowledged) is told `NeedModel` by the restarted
//! coordinator and uploads again. The area is bounded: a model above `max_model_bytes` is
//! refused at its first piece, and when the pieces held reach `max_staged_bytes` new uploads are
//! told to retry later; uploads untouched for `idle` are dropped (their worker died).

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use dha_proto::{BlobKind, BlobRef, UploadAck, UploadChunk};

use crate::store::sha256_hex;

/// Why a piece was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UploadError {
    #[error(
        "the model is {size} bytes, above this coordinator's limit of {limit} bytes (start it with a larger `--max-model-mb`)"
    )]
    TooLarge { size: u64, limit: u64 },
    #[error("a piece of {len} bytes is larger than the {limit} bytes allowed")]
    ChunkTooLarge { len: u64, limit: u64 },
    #[error("the pieces ({received} bytes) do not add up to a model of {size} bytes with SHA-256 {sha256}")]
    Corrupt { received: u64, size: u64, sha256: String },
    #[error("{0}")]
    Malformed(String),
    #[error("the coordinator holds {held} bytes of uploads already; retry later")]
    Busy { held: u64 },
}

impl UploadError {
    /// Whether the same piece may be accepted later.
    pub fn retryable(&self) -> bool {
        matches!(self, UploadError::Busy { .. } | UploadError::Corrupt { .. })
    }
}

#[derive(Debug, Clone)]
pub struct UploadLimits {
    pub max_model_bytes: u64,
    pub chunk_bytes: u64,
    pub max_staged_bytes: u64,
    pub idle: Duration,
}

impl Default for UploadLimits {
    fn default() -> Self {
        UploadLimits {
            max_model_bytes: 256 << 20,
            chunk_bytes: 1 << 20,
            max_staged_bytes: 2 << 30,
            idle: Duration::from_secs(600),
        }
    }
}

struct Staged {
    model: BlobRef,
    bytes: Vec<u8>,
    complete: bool,
    touched: Instant,
}

/// An upload: the attempt `(job, attempt)` and what it sends.
pub type Key = (i64, u32, BlobKind);

/// The uploads of attempts in progress, one per attempt and kind.
#[derive(Default)]
pub struct Uploads {
    limits: UploadLimits,
    inner: Mutex<HashMap<Key, Staged>>,
}

impl std::fmt::Debug for Uploads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Uploads").field("limits", &self.limits).finish_non_exhaustive()
    }
}

impl Uploads {
    pub fn new(limits: UploadLimits) -> Uploads {
        Uploads { limits, inner: Mutex::default() }
    }

    pub fn limits(&self) -> &UploadLimits {
        &self.limits
    }

    /// Takes a piece (the caller has checked that the worker holds the attempt). Pieces are
    /// taken in order: one that starts past what is held is not taken (the answer says where to
    /// resume), one already held is acknowledged again.
    pub fn put(&self, chunk: &UploadChunk) -> Result<UploadAck, UploadError> {
        let l = &self.limits;
        if chunk.blob.size > l.max_model_bytes {
            return Err(UploadError::TooLarge { size: chunk.blob.size, limit: l.max_model_bytes });
        }
        if chunk.decoded_len_bound() > l.chunk_bytes + 3 {
            return Err(UploadError::ChunkTooLarge { len: chunk.decoded_len_bound(), limit: l.chunk_bytes });
        }
        if chunk.blob.sha256.len() != 64 || !chunk.blob.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(UploadError::Malformed(format!("`{}` is not a SHA-256 in hex", chunk.blob.sha256)));
        }
        let data = chunk.bytes().map_err(|e| UploadError::Malformed(e.to_string()))?;
        let mut map = self.inner.lock().expect("not poisoned");
        let key = (chunk.job_id, chunk.attempt, chunk.kind);
        // A new model for this attempt (a retry after a corrupt upload, a re-run) starts over.
        if map.get(&key).is_some_and(|s| s.model != chunk.blob) {
            map.remove(&key);
        }
        if !map.contains_key(&key) {
            let held: u64 = map.values().map(|s| s.bytes.capacity() as u64).sum();
            if held + chunk.blob.size > l.max_staged_bytes {
                return Err(UploadError::Busy { held });
            }
            let bytes = Vec::with_capacity(chunk.blob.size as usize);
            map.insert(key, Staged { model: chunk.blob.clone(), bytes, complete: false, touched: Instant::now() });
        }
        let s = map.get_mut(&key).expect("inserted above");
        s.touched = Instant::now();
        let have = s.bytes.len() as u64;
        if chunk.offset == have && !s.complete {
            if have + data.len() as u64 > s.model.size {
                map.remove(&key);
                return Err(UploadError::Corrupt { received: have + data.len() as u64, size: chunk.blob.size, sha256: chunk.blob.sha256.clone() });
            }
            s.bytes.extend_from_slice(&data);
            if s.bytes.len() as u64 == s.model.size {
                if sha256_hex(&s.bytes) != s.model.sha256 {
                    let received = s.bytes.len() as u64;
                    map.remove(&key);
                    return Err(UploadError::Corrupt { received, size: chunk.blob.size, sha256: chunk.blob.sha256.clone() });
                }
                s.complete = true;
            }
        }
        Ok(UploadAck { received: s.bytes.len() as u64, complete: s.complete })
    }

    /// The bytes of a complete upload of `model` for the attempt, if held (they stay held until
    /// [`Uploads::forget`]); otherwise how many bytes of it are held.
    pub fn complete(&self, key: Key, model: &BlobRef) -> Result<Vec<u8>, u64> {
        let map = self.inner.lock().expect("not poisoned");
        match map.get(&key) {
            Some(s) if s.model == *model && s.complete => Ok(s.bytes.clone()),
            Some(s) if s.model == *model => Err(s.bytes.len() as u64),
            _ => Err(0),
        }
    }

    pub fn forget(&self, key: Key) {
        self.inner.lock().expect("not poisoned").remove(&key);
    }

    /// Drops uploads untouched for the idle time; returns how many.
    pub fn sweep_idle(&self) -> usize {
        let idle = self.limits.idle;
        let mut map = self.inner.lock().expect("not poisoned");
        let before = map.len();
        map.retain(|_, s| s.touched.elapsed() < idle);
        before - map.len()
    }

    /// Bytes held.
    pub fn held(&self) -> u64 {
        self.inner.lock().expect("not poisoned").values().map(|s| s.bytes.len() as u64).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(n: usize) -> (Vec<u8>, BlobRef) {
        let bytes: Vec<u8> = (0..n).map(|i| (i * 31 % 251) as u8).collect();
        let r = BlobRef { sha256: sha256_hex(&bytes), size: n as u64 };
        (bytes, r)
    }

    fn piece(r: &BlobRef, bytes: &[u8], offset: u64, chunk: u64) -> UploadChunk {
        UploadChunk::of(("w", 1, 1), (BlobKind::Model, r), bytes, offset, chunk)
    }

    #[test]
    fn pieces_in_order_make_the_model_and_repeats_are_harmless() {
        let u = Uploads::new(UploadLimits { chunk_bytes: 100, ..UploadLimits::default() });
        let (bytes, r) = file(250);
        assert_eq!(u.put(&piece(&r, &bytes, 0, 100)).unwrap(), UploadAck { received: 100, complete: false });
        // A repeat, and one too far ahead: neither changes anything.
        assert_eq!(u.put(&piece(&r, &bytes, 0, 100)).unwrap().received, 100);
        assert_eq!(u.put(&piece(&r, &bytes, 200, 100)).unwrap().received, 100);
        assert_eq!(u.complete((1, 1, BlobKind::Model), &r), Err(100));
        u.put(&piece(&r, &bytes, 100, 100)).unwrap();
        assert_eq!(u.put(&piece(&r, &bytes, 200, 100)).unwrap(), UploadAck { received: 250, complete: true });
        assert_eq!(u.complete((1, 1, BlobKind::Model), &r), Ok(bytes.clone()));
        u.forget((1, 1, BlobKind::Model));
        assert_eq!(u.complete((1, 1, BlobKind::Model), &r), Err(0));
    }

    #[test]
    fn limits_and_corruption_are_refused() {
        let u = Uploads::new(UploadLimits { max_model_bytes: 200, chunk_bytes: 100, ..UploadLimits::default() });
        let (big, rb) = file(300);
        assert!(matches!(u.put(&piece(&rb, &big, 0, 100)), Err(UploadError::TooLarge { size: 300, limit: 200 })));
        let (bytes, r) = file(150);
        assert!(matches!(u.put(&piece(&r, &bytes, 0, 150)), Err(UploadError::ChunkTooLarge { .. })));
        let mut wrong = bytes.clone();
        wrong[149] ^= 1;
        u.put(&piece(&r, &wrong, 0, 100)).unwrap();
        assert!(matches!(u.put(&piece(&r, &wrong, 100, 100)), Err(UploadError::Corrupt { .. })));
        assert_eq!(u.complete((1, 1, BlobKind::Model), &r), Err(0), "a corrupt upload is dropped");
        let full = Uploads::new(UploadLimits { max_staged_bytes: 200, chunk_bytes: 100, ..UploadLimits::default() });
        full.put(&piece(&r, &bytes, 0, 100)).unwrap();
        let other = UploadChunk { job_id: 2, ..piece(&r, &bytes, 0, 100) };
        assert!(matches!(full.put(&other), Err(UploadError::Busy { .. })));
    }
}
