//! The container of a saved model: a safetensors file whose metadata holds one entry, `dha`, a
//! JSON object that carries the format's name and version, the model's JSON header as a
//! string, and two checksums: the SHA-256 of that header string's bytes and the SHA-256 of the
//! file's whole data section (every tensor's bytes). [`read`] checks both before it hands out
//! anything, and checks that the tensors are exactly the ones the header's `tensors` object
//! declares (name, dtype, shape), so a file with any byte changed is refused.
//!
//! The header is a string inside the metadata (rather than the metadata's own fields) so that
//! its checksum is of exact bytes that any JSON reader gets back unchanged, and because
//! safetensors keeps its metadata in a hash map whose order would make two writes of one model
//! differ: with one entry the file is a pure function of the model.
//!
//! `docs/model-format.md` documents the format for readers in other languages.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};

use safetensors::tensor::{Dtype, SafeTensorError, SafeTensors, View};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};
use sha2::{Digest, Sha256};

/// The `format` of every dha model file.
pub const FORMAT: &str = "dha-model";
/// The version this release writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// The one metadata entry of a dha model file.
pub const METADATA_KEY: &str = "dha";

/// Why bytes are not a dha model this release can use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelFileError {
    #[error("not a safetensors file: {0}")]
    NotSafetensors(String),
    #[error("the file is truncated or has bytes past its end ({0}): copy it again")]
    Truncated(String),
    #[error("not a dha model: {0}")]
    NotDha(String),
    #[error(
        "the file is in dha model format version {found}; this release reads version {FORMAT_VERSION}: use the dha release that wrote it (or a newer one)"
    )]
    UnsupportedVersion { found: u32 },
    #[error(
        "checksum mismatch: the {what} of the file changed after it was written (a damaged copy?): refusing to use it"
    )]
    Checksum { what: &'static str },
    #[error("inconsistent model file: {0}")]
    Inconsistent(String),
    #[error("the model file is {size} bytes, above the limit of {limit} bytes")]
    TooLarge { size: u64, limit: u64 },
}

/// A tensor's values. Stored little-endian, C order (the last index varies fastest).
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    F32(Vec<f32>),
    F64(Vec<f64>),
    U8(Vec<u8>),
}

/// A named array of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub values: Values,
}

impl Tensor {
    pub fn f32(shape: Vec<usize>, values: Vec<f32>) -> Tensor {
        assert_eq!(shape.iter().product::<usize>(), values.len(), "shape and values");
        Tensor { shape, values: Values::F32(values) }
    }

    pub fn f64(shape: Vec<usize>, values: Vec<f64>) -> Tensor {
        assert_eq!(shape.iter().product::<usize>(), values.len(), "shape and values");
        Tensor { shape, values: Values::F64(values) }
    }

    pub fn u8(values: Vec<u8>) -> Tensor {
        Tensor { shape: vec![values.len()], values: Values::U8(values) }
    }

    /// `"F32"`, `"F64"` or `"U8"`, as safetensors names them.
    pub fn dtype_name(&self) -> &'static str {
        match self.values {
            Values::F32(_) => "F32",
            Values::F64(_) => "F64",
            Values::U8(_) => "U8",
        }
    }

    pub fn len(&self) -> usize {
        match &self.values {
            Values::F32(v) => v.len(),
            Values::F64(v) => v.len(),
            Values::U8(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl View for &Tensor {
    fn dtype(&self) -> Dtype {
        match self.values {
            Values::F32(_) => Dtype::F32,
            Values::F64(_) => Dtype::F64,
            Values::U8(_) => Dtype::U8,
        }
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> Cow<'_, [u8]> {
        match &self.values {
            Values::F32(v) => Cow::Owned(v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Values::F64(v) => Cow::Owned(v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Values::U8(v) => Cow::Borrowed(v),
        }
    }

    fn data_len(&self) -> usize {
        match &self.values {
            Values::F32(v) => 4 * v.len(),
            Values::F64(v) => 8 * v.len(),
            Values::U8(v) => v.len(),
        }
    }
}

/// The `dha` metadata entry.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Envelope {
    format: String,
    format_version: u32,
    /// SHA-256 (lowercase hex) of the UTF-8 bytes of `header`.
    header_sha256: String,
    /// SHA-256 (lowercase hex) of the data section: every byte after the safetensors header.
    tensors_sha256: String,
    /// The model's header, a JSON document.
    header: String,
}

/// Read first, so that another version's envelope is named, not misparsed.
#[derive(Deserialize)]
struct Probe {
    format: Option<String>,
    format_version: Option<u32>,
}

/// SHA-256 in lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

fn serialize(tensors: &BTreeMap<String, Tensor>, entry: String) -> Result<Vec<u8>, ModelFileError> {
    let metadata = HashMap::from([(METADATA_KEY.to_owned(), entry)]);
    safetensors::serialize(tensors.iter().map(|(k, v)| (k.as_str(), v)), Some(metadata))
        .map_err(|e| ModelFileError::Inconsistent(format!("cannot serialise the tensors: {e}")))
}

/// The data section of a well-formed safetensors buffer.
fn data_section(bytes: &[u8]) -> &[u8] {
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    &bytes[8 + n..]
}

/// The header's declaration of the tensors: `{name: {"dtype": "F32", "shape": [..]}}`.
fn declaration(tensors: &BTreeMap<String, Tensor>) -> Value {
    Value::Object(
        tensors.iter().map(|(k, t)| (k.clone(), json!({"dtype": t.dtype_name(), "shape": t.shape}))).collect(),
    )
}

/// Writes `header` (a JSON object, to which its `tensors` declaration is added) and `tensors`
/// as one file. The same input gives the same bytes (object keys are written sorted).
pub fn write(mut header: Map<String, Value>, tensors: &BTreeMap<String, Tensor>) -> Result<Vec<u8>, ModelFileError> {
    header.insert("tensors".to_owned(), declaration(tensors));
    let header = serde_json::to_string(&Value::Object(header)).expect("JSON values serialise");
    // The data section does not depend on the metadata: serialise once to hash it, then again
    // with the checksums.
    let draft = serialize(tensors, String::new())?;
    let envelope = Envelope {
        format: FORMAT.to_owned(),
        format_version: FORMAT_VERSION,
        header_sha256: sha256_hex(header.as_bytes()),
        tensors_sha256: sha256_hex(data_section(&draft)),
        header,
    };
    let bytes = serialize(tensors, serde_json::to_string(&envelope).expect("plain data serialises"))?;
    debug_assert_eq!(data_section(&bytes), data_section(&draft));
    Ok(bytes)
}

/// A checked file: its header and tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct Container {
    /// The JSON header (with its `tensors` declaration).
    pub header: Map<String, Value>,
    pub tensors: BTreeMap<String, Tensor>,
    /// SHA-256 of the data section (what the file records).
    pub tensors_sha256: String,
}

fn safetensors_error(e: SafeTensorError, len: usize) -> ModelFileError {
    match e {
        SafeTensorError::HeaderTooSmall
        | SafeTensorError::InvalidHeaderLength
        | SafeTensorError::MetadataIncompleteBuffer => {
            ModelFileError::Truncated(format!("{len} bytes do not match the header's description: {e}"))
        }
        other => ModelFileError::NotSafetensors(other.to_string()),
    }
}

/// Reads and checks a file: safetensors structure, the `dha` entry, its format and version, both
/// checksums. Allocates no more than the file's own size (safetensors bounds the header and
/// checks every tensor's extent against the buffer before this reads it).
pub fn read(bytes: &[u8]) -> Result<Container, ModelFileError> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| safetensors_error(e, bytes.len()))?;
    let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(|e| safetensors_error(e, bytes.len()))?;
    let entry = metadata.metadata().as_ref().and_then(|m| m.get(METADATA_KEY)).ok_or_else(|| {
        ModelFileError::NotDha(format!(
            "its metadata has no `{METADATA_KEY}` entry (a safetensors file of another tool?)"
        ))
    })?;
    let probe: Probe = serde_json::from_str(entry)
        .map_err(|e| ModelFileError::NotDha(format!("its `{METADATA_KEY}` entry is not a JSON object: {e}")))?;
    if probe.format.as_deref() != Some(FORMAT) {
        return Err(ModelFileError::NotDha(format!(
            "its `{METADATA_KEY}` entry says format {:?}, not `{FORMAT}`",
            probe.format
        )));
    }
    match probe.format_version {
        Some(FORMAT_VERSION) => {}
        Some(found) => return Err(ModelFileError::UnsupportedVersion { found }),
        None => return Err(ModelFileError::NotDha("its `dha` entry has no format_version".into())),
    }
    let envelope: Envelope = serde_json::from_str(entry)
        .map_err(|e| ModelFileError::Inconsistent(format!("the `{METADATA_KEY}` entry: {e}")))?;
    if sha256_hex(envelope.header.as_bytes()) != envelope.header_sha256 {
        return Err(ModelFileError::Checksum { what: "header" });
    }
    let data = data_section(bytes);
    let tensors_sha256 = sha256_hex(data);
    if tensors_sha256 != envelope.tensors_sha256 {
        return Err(ModelFileError::Checksum { what: "tensor data" });
    }
    let mut tensors = BTreeMap::new();
    for (name, view) in st.tensors() {
        let raw = view.data();
        let values = match view.dtype() {
            Dtype::F32 => {
                Values::F32(raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4"))).collect())
            }
            Dtype::F64 => {
                Values::F64(raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8"))).collect())
            }
            Dtype::U8 => Values::U8(raw.to_vec()),
            other => {
                return Err(ModelFileError::Inconsistent(format!(
                    "tensor `{name}` is {other:?}; a dha model holds F32, F64 and U8 tensors only"
                )));
            }
        };
        tensors.insert(name, Tensor { shape: view.shape().to_vec(), values });
    }
    let header: Map<String, Value> = serde_json::from_str(&envelope.header)
        .map_err(|e| ModelFileError::Inconsistent(format!("the header is not a JSON object: {e}")))?;
    let declared =
        header.get("tensors").ok_or_else(|| ModelFileError::Inconsistent("the header declares no tensors".into()))?;
    if *declared != declaration(&tensors) {
        let names = |v: &Value| v.as_object().map(|m| m.keys().cloned().collect::<Vec<_>>()).unwrap_or_default();
        return Err(ModelFileError::Inconsistent(format!(
            "the tensors are not the ones the header declares (declared: {}; present: {})",
            names(declared).join(", "),
            tensors.iter().map(|(k, t)| format!("{k} {} {:?}", t.dtype_name(), t.shape)).collect::<Vec<_>>().join(", ")
        )));
    }
    Ok(Container { header, tensors, tensors_sha256 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> (Map<String, Value>, BTreeMap<String, Tensor>) {
        let mut t = BTreeMap::new();
        t.insert("a".to_owned(), Tensor::f32(vec![2, 3], vec![1.0, -2.0, 3.5, 0.0, 1e-30, 7.0]));
        t.insert("b".to_owned(), Tensor::f64(vec![2], vec![std::f64::consts::PI, -1.0]));
        t.insert("c".to_owned(), Tensor::u8(b"xyz".to_vec()));
        let header = json!({"kind": "test", "n": [1, 2, 3]}).as_object().unwrap().clone();
        (header, t)
    }

    #[test]
    fn round_trip_is_exact_and_deterministic() {
        let (h, t) = sample();
        let a = write(h.clone(), &t).unwrap();
        assert_eq!(a, write(h.clone(), &t).unwrap(), "one input, one file");
        let c = read(&a).unwrap();
        assert_eq!(c.header["kind"], "test");
        assert_eq!(c.header["tensors"]["a"], json!({"dtype": "F32", "shape": [2, 3]}));
        assert_eq!(c.tensors, t);
    }

    /// Every single-byte change anywhere in a file (header length, safetensors header, the
    /// `dha` entry, padding, tensor data) is refused.
    #[test]
    fn every_flipped_byte_is_refused() {
        let (h, t) = sample();
        let bytes = write(h.clone(), &t).unwrap();
        for i in 0..bytes.len() {
            for bit in [0x01u8, 0x20, 0x80] {
                let mut bad = bytes.clone();
                bad[i] ^= bit;
                if let Ok(c) = read(&bad) {
                    panic!("byte {i} ^ {bit:#x} accepted: {:?}", c.header);
                }
            }
        }
    }

    #[test]
    fn damaged_and_foreign_files_get_their_reason() {
        let (h, t) = sample();
        let bytes = write(h.clone(), &t).unwrap();
        assert!(matches!(read(&bytes[..bytes.len() - 3]), Err(ModelFileError::Truncated(_))));
        assert!(matches!(read(&bytes[..5]), Err(ModelFileError::Truncated(_))));
        assert!(matches!(
            read(b"PK\x03\x04 a zip file, say"),
            Err(ModelFileError::NotSafetensors(_) | ModelFileError::Truncated(_))
        ));
        let foreign = safetensors::serialize(t.iter().map(|(k, v)| (k.as_str(), v)), None).unwrap();
        assert!(matches!(read(&foreign), Err(ModelFileError::NotDha(_))));
        let newer = serialize(&t, r#"{"format":"dha-model","format_version":7,"what":"ever"}"#.into()).unwrap();
        assert_eq!(read(&newer), Err(ModelFileError::UnsupportedVersion { found: 7 }));
        // A consistent file whose header was edited and re-hashed by hand is still checked
        // against its data: here the data changed without the checksum.
        let mut data_flip = bytes.clone();
        let last = data_flip.len() - 1;
        data_flip[last] ^= 1;
        assert_eq!(read(&data_flip), Err(ModelFileError::Checksum { what: "tensor data" }));
    }
}
