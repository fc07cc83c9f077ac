//! Every parser of outside bytes in `dha-koopman` returns a value or an error naming what is
//! wrong, on any input, never panics and never allocates more than the input justifies: `.npy`
//! arrays (random headers, crafted shapes that overflow or wrap, truncated data, other dtypes),
//! `dataset.json` (text and value mutations of valid ones), model files and checkpoints
//! (arbitrary, mutated, truncated, and re-checksummed files with crafted headers; a crafted
//! checkpoint that loads is resumed from). A few hundred cases each, seconds in all.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Mutex, OnceLock};

use dha_koopman::artifact::{self, ModelFile, Record, SaveInput, Tensor, Values, container};
use dha_koopman::config::{ModelConfig, ModelKind, RunConfig, SystemConfig, TrainConfig, TrainingSpec};
use dha_koopman::data::linear::{self, LinearConfig};
use dha_koopman::data::npy;
use dha_koopman::data::trajectories::{self, TrainSelection, TrajectoriesConfig};
use dha_koopman::nn::Activation;
use dha_koopman::train::{Boundary, CheckpointSink, Checkpointing, TrainState};
use dha_koopman::{Hooks, InitScheme, KoopmanError, Precision};
use proptest::prelude::*;
use proptest::test_runner::Config;
use serde_json::{Value, json};

/// 256 cases a test (seconds in CI); `PROPTEST_CASES=N` runs more for a deeper search.
fn config() -> Config {
    let cases = if std::env::var_os("PROPTEST_CASES").is_some() { Config::default().cases } else { 256 };
    Config { cases, failure_persistence: None, ..Config::default() }
}

/// Byte-level mutations: (position, kind: replace / insert / delete / truncate, byte).
fn byte_edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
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

/// Characters that matter to JSON and Python literals, and a few that do not.
fn interesting_char() -> impl Strategy<Value = char> {
    prop_oneof![
        prop::sample::select(vec![
            '"', '\'', '[', ']', '{', '}', '(', ')', ',', ':', '.', '-', '0', '1', '9', 'e', 'E', ' ', '\n', 't', 'n',
            '\\', 'é', '\0'
        ]),
        any::<char>(),
    ]
}

/// Character-level mutations: (position, kind: replace / insert / delete / duplicate, char, length).
fn text_edits() -> impl Strategy<Value = Vec<(usize, u8, char, usize)>> {
    prop::collection::vec((any::<usize>(), 0u8..4, interesting_char(), 1usize..40), 1..6)
}

fn mutate_text(text: &str, edits: &[(usize, u8, char, usize)]) -> String {
    let mut c: Vec<char> = text.chars().collect();
    for &(i, kind, ch, len) in edits {
        let n = c.len().max(1);
        match kind {
            0 if !c.is_empty() => c[i % n] = ch,
            1 => c.insert(i % (c.len() + 1), ch),
            2 if !c.is_empty() => {
                c.remove(i % n);
            }
            3 if !c.is_empty() => {
                let start = i % n;
                let span: Vec<char> = c[start..(start + len).min(c.len())].to_vec();
                c.splice(start..start, span);
            }
            _ => {}
        }
    }
    c.into_iter().collect()
}

/// Arbitrary JSON values, numbers at the edges of every type among them.
fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        prop::sample::select(vec![
            0i128,
            1,
            2,
            -1,
            5,
            10,
            1 << 31,
            1 << 32,
            1 << 40,
            1 << 62,
            (1 << 62) + 1,
            i64::MAX as i128,
            u64::MAX as i128,
        ])
        .prop_map(|n| if n < 0 { Value::from(n as i64) } else { Value::from(n as u64) }),
        any::<f64>().prop_map(Value::from),
        prop::sample::select(vec![
            "",
            "C5",
            "D5",
            "C1",
            "K4",
            "C1024",
            "rep_state.npy",
            "eye.npy",
            "x",
            "plain",
            "../x.npy"
        ])
        .prop_map(Value::from),
        ".{0,8}".prop_map(Value::from),
    ];
    leaf.prop_recursive(3, 40, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..5).prop_map(Value::Array),
            prop::collection::btree_map(
                prop::sample::select(vec![
                    "elements",
                    "generators",
                    "name",
                    "start",
                    "end",
                    "kind",
                    "group",
                    "dt",
                    "format",
                    "x",
                ])
                .prop_map(str::to_owned),
                inner,
                0..4,
            )
            .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// The JSON pointers of every value inside `doc` (itself included).
fn slots(doc: &Value, at: String, out: &mut Vec<String>) {
    match doc {
        Value::Object(m) => {
            for (k, v) in m {
                slots(v, format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")), out);
            }
        }
        Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                slots(v, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
    out.push(at);
}

/// `doc` with the value at one of its pointers (chosen by `at`) replaced by `value`.
fn replace_value(doc: &Value, at: usize, value: Value) -> Value {
    let mut doc = doc.clone();
    let mut all = Vec::new();
    slots(&doc, String::new(), &mut all);
    if let Some(slot) = doc.pointer_mut(&all[at % all.len()]) {
        *slot = value;
    }
    doc
}

// ---- .npy ----

const NPY: &str = "dir/array.npy";

/// A version 1.0 `.npy` file: `header` (the dict text) and `data`.
fn npy_file(header: &str, data: &[u8]) -> Vec<u8> {
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(header.len().min(u16::MAX as usize) as u16).to_le_bytes());
    b.extend_from_slice(header.as_bytes());
    b.extend_from_slice(data);
    b
}

/// Parses `bytes`; an array is exactly what its shape says, an error names the file.
fn check_npy(bytes: &[u8]) -> Option<npy::Array> {
    match npy::parse(Path::new(NPY), bytes) {
        Ok(a) => {
            let values = a.shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
            assert_eq!(values, Some(a.data.len()), "shape {:?}", a.shape);
            assert!(a.data.len() <= npy::MAX_VALUES);
            // The data are the bytes after the header, 4 or 8 a value.
            assert!(a.data.len() * 4 <= bytes.len());
            Some(a)
        }
        Err(KoopmanError::Data { path, message }) => {
            assert_eq!(path, Path::new(NPY));
            assert!(!message.is_empty());
            None
        }
        Err(e) => panic!("not a data error: {e}"),
    }
}

/// An axis length: small, at a bound, or one that overflows or wraps a 64-bit product.
fn axis() -> impl Strategy<Value = u128> {
    prop_oneof![
        4 => 0u128..5,
        1 => prop::sample::select(vec![
            24u128,
            1 << 31,
            (1 << 31) + 1,
            1 << 32,
            1 << 62,
            (1 << 62) + 1,
            1 << 63,
            u64::MAX as u128,
            u64::MAX as u128 + 1,
            u128::MAX,
        ]),
        1 => any::<u64>().prop_map(u128::from),
    ]
}

#[derive(Debug, Clone)]
struct HeaderCase {
    descr: &'static str,
    fortran: &'static str,
    shape: Vec<u128>,
    /// Bytes of data after the header: as declared (`None`) or this many.
    data: Option<usize>,
    quote: char,
    trailing_comma: bool,
}

fn header_case() -> impl Strategy<Value = HeaderCase> {
    (
        prop::sample::select(vec!["<f4", "<f8", ">f4", ">f8", "=f8", "<i4", "|u1", "<f2", "<c8", "f8", "", "<f4x"]),
        prop::sample::select(vec!["False", "True", "0", "None", "'no'"]),
        prop::collection::vec(axis(), 0..5),
        prop_oneof![3 => Just(None), 1 => (0usize..200).prop_map(Some)],
        prop::sample::select(vec!['\'', '"']),
        any::<bool>(),
    )
        .prop_map(|(descr, fortran, shape, data, quote, trailing_comma)| HeaderCase {
            descr,
            fortran,
            shape,
            data,
            quote,
            trailing_comma,
        })
}

fn header_text(h: &HeaderCase) -> String {
    let q = h.quote;
    let dims: Vec<String> = h.shape.iter().map(u128::to_string).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let comma = if h.trailing_comma { ", " } else { "" };
    format!("{{{q}descr{q}: {q}{}{q}, {q}fortran_order{q}: {}, {q}shape{q}: {shape}{comma}}}\n", h.descr, h.fortran)
}

fn declared_values(shape: &[u128]) -> Option<usize> {
    shape.iter().try_fold(1usize, |n, &d| n.checked_mul(usize::try_from(d).ok()?))
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn npy_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..200), magic in any::<bool>()) {
        let bytes = if magic { [b"\x93NUMPY".as_slice(), &bytes].concat() } else { bytes };
        check_npy(&bytes);
    }

    /// Crafted headers: accepted exactly when the dtype is a float, the order a boolean, the
    /// shape's product at most 2^31 and the data exactly the declared bytes.
    #[test]
    fn npy_crafted_headers(h in header_case()) {
        let width = match h.descr {
            "<f4" | ">f4" => Some(4),
            "<f8" | ">f8" | "=f8" => Some(8),
            _ => None,
        };
        let values = declared_values(&h.shape).filter(|&n| n <= npy::MAX_VALUES);
        // Never allocate a crafted size: data only up to a few hundred bytes.
        let declared_bytes = match (values, width) {
            (Some(n), Some(w)) if n * w <= 4096 => Some(n * w),
            _ => None,
        };
        let len = h.data.or(declared_bytes).unwrap_or(64);
        let bytes = npy_file(&header_text(&h), &vec![0x3f; len]);
        let parsed = check_npy(&bytes);
        let acceptable = width.is_some() && ["False", "True"].contains(&h.fortran) && declared_bytes == Some(len);
        prop_assert_eq!(parsed.is_some(), acceptable, "{}", header_text(&h));
        if let Some(a) = parsed {
            prop_assert_eq!(a.shape.iter().map(|&d| d as u128).collect::<Vec<_>>(), h.shape);
        }
    }

    /// A valid array reads back exactly, in either order and width; cut anywhere, or mutated,
    /// it is an error or an array of exactly its shape.
    #[test]
    fn npy_round_trips_and_truncations(
        shape in prop::collection::vec(1usize..5, 0..4),
        fortran in any::<bool>(),
        f32 in any::<bool>(),
        cut in any::<usize>(),
        edits in byte_edits(),
    ) {
        use npyz::WriterBuilder;
        let n: usize = shape.iter().product();
        let c_order: Vec<f64> = (0..n).map(|i| i as f64 * 0.5 - 3.0).collect();
        // The same array in Fortran order: entry (i_0, ..) at sum_k i_k prod_{j<k} shape_j.
        let stored: Vec<f64> = if fortran {
            let mut out = vec![0.0; n];
            for (c, &v) in c_order.iter().enumerate() {
                let (mut rest, mut offset, mut stride) = (c, 0, 1);
                let mut idx = vec![0; shape.len()];
                for k in (0..shape.len()).rev() {
                    idx[k] = rest % shape[k];
                    rest /= shape[k];
                }
                for (k, &i) in idx.iter().enumerate() {
                    offset += i * stride;
                    stride *= shape[k];
                }
                out[offset] = v;
            }
            out
        } else {
            c_order.clone()
        };
        let dims: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
        let order = if fortran { npyz::Order::Fortran } else { npyz::Order::C };
        let mut buf = std::io::Cursor::new(Vec::new());
        if f32 {
            let mut w = npyz::WriteOptions::<f32>::new().default_dtype().order(order).shape(&dims).writer(&mut buf).begin_nd().unwrap();
            w.extend(stored.iter().map(|&v| v as f32)).unwrap();
            w.finish().unwrap();
        } else {
            let mut w = npyz::WriteOptions::<f64>::new().default_dtype().order(order).shape(&dims).writer(&mut buf).begin_nd().unwrap();
            w.extend(stored.iter().copied()).unwrap();
            w.finish().unwrap();
        }
        let bytes = buf.into_inner();
        let a = check_npy(&bytes).expect("a valid array reads");
        prop_assert_eq!(&a.shape, &shape);
        prop_assert_eq!(&a.data, &c_order);
        let cut = cut % bytes.len();
        prop_assert!(check_npy(&bytes[..cut]).is_none(), "cut at {} of {}", cut, bytes.len());
        check_npy(&mutate_bytes(&bytes, &edits));
    }
}

/// The shapes of the report that broke `dha data check` and trained on 72 values.
#[test]
fn npy_overflowing_and_wrapping_shapes_are_errors() {
    let data = vec![0u8; 72 * 4];
    for shape in ["(4611686018427387904, 4611686018427387904, 24)", "(4611686018427387905, 3, 24)"] {
        let header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
        let e = npy::parse(Path::new(NPY), &npy_file(&header, &data)).unwrap_err().to_string();
        assert!(e.contains(NPY) && e.contains("more than 2147483648 (2^31) values"), "{e}");
    }
}

// ---- dataset.json ----

/// A C5 dataset directory (the synthetic generator's), with an identity subgroup generator file.
fn dataset_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let config =
            LinearConfig { order: 5, state_dim: 10, noise_level: 2, n_constraints: 1, train_ratio: 1.0, data_seed: 3 };
        linear::export(&config, dir.path()).unwrap();
        let eye: Vec<f64> = (0..100).map(|k| if k % 11 == 0 { 1.0 } else { 0.0 }).collect();
        npy::write(&dir.path().join("eye.npy"), &[1, 10, 10], &eye, false).unwrap();
        dir
    })
    .path()
}

/// Valid metadata: a named group's elements from a file, a subgroup, observables.
fn metadata() -> Value {
    json!({
        "format": 1,
        "name": "fuzz",
        "dt": 0.005,
        "group": "C5",
        "representation": {"elements": "rep_state.npy"},
        "subgroups": {"C1": {"generators": "eye.npy"}},
        "val_test_orbit": "absent",
        "standardize": true,
        "observables": [{"name": "x", "start": 0, "end": 10, "kind": "plain"}, {"name": "q", "start": 2, "end": 6, "kind": "angle_pairs"}],
    })
}

/// Valid metadata without a group name: the group generated by an inline matrix.
fn generated_metadata() -> Value {
    let rep = npy::read(&dataset_dir().join("rep_state.npy")).unwrap();
    let g: Vec<Vec<f64>> = (0..10).map(|i| rep.data[100 + 10 * i..100 + 10 * (i + 1)].to_vec()).collect();
    json!({"format": 1, "dt": 0.005, "representation": {"generators": [g]}, "val_test_orbit": "absent"})
}

/// Loads a copy of the dataset directory with `text` as its `dataset.json`, as a job and as
/// `dha data check` would; an error names a file of the directory.
fn check_dataset(dir: &Path, text: &str) {
    std::fs::write(dir.join(trajectories::METADATA), text).unwrap();
    let names_a_file = |e: KoopmanError| match e {
        KoopmanError::Data { path, message } => {
            assert!(path.starts_with(dir), "{}: {message}", path.display());
            assert!(!message.is_empty());
        }
        e => panic!("not an error naming a file: {e}"),
    };
    if let Err(e) = trajectories::summary(dir) {
        names_a_file(e);
    }
    let config =
        TrajectoriesConfig { dir: dir.to_owned(), group: None, train: TrainSelection::Ratio { ratio: 1.0, seed: 0 } };
    match trajectories::dataset(&config) {
        Ok(data) => assert!(!data.train.is_empty() && data.val.len() == data.orbit * linear::VAL_TRAJECTORIES),
        Err(e) => names_a_file(e),
    }
}

/// A directory of its own per test (they run in parallel): links to the shared arrays.
fn scratch_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["train.npy", "val.npy", "test.npy", "rep_state.npy", "eye.npy"] {
        std::fs::copy(dataset_dir().join(name), dir.path().join(name)).unwrap();
    }
    dir
}

#[test]
fn the_datasets_to_mutate_are_valid() {
    let dir = scratch_dir();
    for meta in [metadata(), generated_metadata()] {
        std::fs::write(dir.path().join(trajectories::METADATA), meta.to_string()).unwrap();
        let config = TrajectoriesConfig {
            dir: dir.path().to_owned(),
            group: None,
            train: TrainSelection::Ratio { ratio: 1.0, seed: 0 },
        };
        let data = trajectories::dataset(&config).unwrap();
        assert_eq!((data.orbit, data.val.len()), (5, 5 * linear::VAL_TRAJECTORIES));
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn dataset_json_text_mutations(generated in any::<bool>(), edits in text_edits()) {
        let dir = scratch_dir();
        let base = if generated { generated_metadata() } else { metadata() };
        check_dataset(dir.path(), &mutate_text(&serde_json::to_string_pretty(&base).unwrap(), &edits));
    }

    #[test]
    fn dataset_json_value_mutations(generated in any::<bool>(), at in any::<usize>(), value in json_value()) {
        let dir = scratch_dir();
        let base = if generated { generated_metadata() } else { metadata() };
        check_dataset(dir.path(), &replace_value(&base, at, value).to_string());
    }
}

// ---- model files and checkpoints ----

fn run_config() -> RunConfig {
    RunConfig {
        system: SystemConfig::Linear(LinearConfig {
            order: 5,
            state_dim: 10,
            noise_level: 2,
            n_constraints: 1,
            train_ratio: 0.1,
            data_seed: 1,
        }),
        model: ModelConfig {
            kind: ModelKind::Edae,
            latent_dim: 20,
            hidden: 20,
            layers: 3,
            activation: Activation::Elu,
            init: InitScheme::PAPER,
        },
        train: TrainConfig {
            hyper: TrainingSpec {
                epochs: 2,
                batch_size: 256,
                lr: 3e-3,
                horizon: 2,
                eval_horizon: 10,
                test_horizon: 20,
                patience: 50,
                val_every: 1,
                precision: Precision::F32,
                validation_precision: Precision::F32,
                checkpoint_every: None,
            },
            latent_weight: 0.1,
            seed: 4,
            threads: 1,
            extra_threads: Default::default(),
            stop: None,
        },
    }
}

/// Keeps every state it is handed.
struct Keep(Mutex<Vec<TrainState<f32>>>);

impl CheckpointSink for Keep {
    fn due(&self, at: Boundary) -> bool {
        at.end_of_epoch
    }

    fn save(&self, state: &TrainState<f32>) {
        self.0.lock().unwrap().push(state.clone());
    }
}

fn quiet<T>(f: impl FnOnce(&mut Hooks<'_>) -> T) -> T {
    let (mut on_epoch, cancelled) = (|_: &dha_koopman::EpochReport| dha_koopman::Flow::Continue, || false);
    f(&mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled })
}

/// A model file and a checkpoint file of one small eDAE run.
fn files() -> &'static (Vec<u8>, Vec<u8>) {
    static FILES: OnceLock<(Vec<u8>, Vec<u8>)> = OnceLock::new();
    FILES.get_or_init(|| {
        let keep = Keep(Mutex::new(Vec::new()));
        let config = run_config();
        let report =
            quiet(|h| dha_koopman::experiment::run(&config, h, Checkpointing { sink: Some(&keep), resume: None }))
                .unwrap();
        let record = Record {
            epochs: report.epochs,
            best_epoch: report.best_epoch,
            best_val_loss: artifact::finite(report.best_val_loss),
            test_horizon: 20,
            test_windows: report.test_windows,
            state_pred_loss: artifact::finite(report.state_pred_loss),
            mse: artifact::finite(report.mse),
            spectral_radius: artifact::finite(report.spectral_radius),
        };
        let model =
            artifact::save(&SaveInput { model: &report.model, record, job: json!({"job": 1}), dha_version: "t" })
                .unwrap();
        let state = keep.0.lock().unwrap().first().cloned().expect("a checkpoint after epoch 1");
        let checkpoint = artifact::save_checkpoint(&state, job(), "t").unwrap();
        (model, checkpoint)
    })
}

fn job() -> Value {
    json!({"config_hash": "fuzz"})
}

const LIMIT: u64 = 1 << 30;

/// Loads a model file; `Ok` only for files whose every check passes.
fn check_model(bytes: &[u8]) -> bool {
    match artifact::load(bytes, LIMIT) {
        Ok(ModelFile::Koopman(m)) => {
            assert_eq!(m.params.len(), m.model.n_params());
            true
        }
        Ok(ModelFile::Noop { .. }) => true,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            false
        }
    }
}

/// Loads a checkpoint; one that loads is resumed from, which either refuses it (another
/// model's or another data's state) or runs to the end.
fn check_checkpoint(bytes: &[u8]) {
    let Ok(state) = artifact::load_checkpoint(bytes, &job()) else { return };
    let config = run_config();
    match quiet(|h| dha_koopman::experiment::run(&config, h, Checkpointing { sink: None, resume: Some(&state) })) {
        Ok(report) => assert!(report.epochs <= config.train.hyper.epochs.max(state.epochs_done)),
        Err(KoopmanError::Checkpoint(_)) => {}
        Err(KoopmanError::Diverged { .. }) => {}
        Err(e) => panic!("resuming from a checkpoint that loads: {e}"),
    }
}

/// `bytes` (a model or checkpoint file) with its container's header, tensors or both changed
/// and the checksums made right again: a file that passes the container's checks but says
/// something else.
fn recontained(bytes: &[u8], edit: Option<(usize, Value)>, tensor_edit: Option<(usize, usize, f64)>) -> Vec<u8> {
    let c = container::read(bytes).unwrap();
    let mut header = Value::Object(c.header);
    if let Value::Object(m) = &mut header {
        m.remove("tensors");
    }
    let header = match edit {
        Some((at, value)) => replace_value(&header, at, value),
        None => header,
    };
    let Value::Object(header) = header else { return bytes.to_vec() };
    let mut tensors: BTreeMap<String, Tensor> = c.tensors;
    if let Some((which, index, v)) = tensor_edit {
        let name = tensors.keys().nth(which % tensors.len()).unwrap().clone();
        let t = tensors.get_mut(&name).unwrap();
        match &mut t.values {
            Values::F32(x) if !x.is_empty() => {
                let n = x.len();
                x[index % n] = v as f32;
            }
            Values::F64(x) if !x.is_empty() => {
                let n = x.len();
                x[index % n] = v;
            }
            Values::U8(x) if !x.is_empty() => {
                let n = x.len();
                x[index % n] = v as u8;
            }
            _ => {}
        }
    }
    container::write(header, &tensors).unwrap()
}

#[test]
fn the_files_to_mutate_are_valid() {
    let (model, checkpoint) = files();
    assert!(check_model(model));
    let state = artifact::load_checkpoint(checkpoint, &job()).unwrap();
    assert_eq!(state.epochs_done, 1);
    check_checkpoint(checkpoint);
    // Written again unchanged, both are the same files.
    assert_eq!(&recontained(model, None, None), model);
    assert_eq!(&recontained(checkpoint, None, None), checkpoint);
}

/// A checkpoint whose window order names windows the data do not have is refused, not run.
#[test]
fn a_checkpoint_naming_windows_that_do_not_exist_is_refused() {
    let (_, checkpoint) = files();
    let mut state = artifact::load_checkpoint(checkpoint, &job()).unwrap();
    for bad in [(u32::MAX, 0), (0, u32::MAX)] {
        state.order[0] = bad;
        let bytes = artifact::save_checkpoint(&state, job(), "t").unwrap();
        let back = artifact::load_checkpoint(&bytes, &job()).unwrap();
        let config = run_config();
        let e = quiet(|h| dha_koopman::experiment::run(&config, h, Checkpointing { sink: None, resume: Some(&back) }))
            .unwrap_err();
        assert!(matches!(&e, KoopmanError::Checkpoint(_)), "{e}");
        assert!(e.to_string().starts_with("checkpoint: "), "{e}");
        assert!(e.to_string().contains("window"), "{e}");
    }
}

/// The model file's header and tensors (without the tensors' declaration).
fn parts(bytes: &[u8]) -> (Value, BTreeMap<String, Tensor>) {
    let c = container::read(bytes).unwrap();
    let mut header = Value::Object(c.header);
    header.as_object_mut().unwrap().remove("tensors");
    (header, c.tensors)
}

fn written(header: &Value, tensors: &BTreeMap<String, Tensor>) -> Vec<u8> {
    container::write(header.as_object().unwrap().clone(), tensors).unwrap()
}

/// Sizes a file cannot hold are refused before a model of those sizes is built (a hidden
/// width of 2^40 once asked for 8 TiB), and an empty state before it is divided by.
#[test]
fn model_files_claiming_sizes_beyond_their_values_are_refused() {
    let (model, _) = files();
    let (header, tensors) = parts(model);
    for (pointer, value) in [
        ("/config/hidden", 1u64 << 40),
        ("/config/latent_dim", 1 << 40),
        ("/config/layers", 1 << 33),
        ("/sizes/params", 1 << 40),
    ] {
        let mut h = header.clone();
        *h.pointer_mut(pointer).unwrap() = json!(value);
        let e = artifact::load(&written(&h, &tensors), LIMIT).unwrap_err().to_string();
        assert!(e.contains(&format!("is {value}, more than the")) && e.contains("values the file holds"), "{e}");
    }
    let mut h = header.clone();
    *h.pointer_mut("/sizes/state").unwrap() = json!(0);
    let mut t = tensors.clone();
    let name = h["group"]["elements"].as_str().unwrap().to_owned();
    t.insert(name, Tensor::f64(vec![5, 0, 0], Vec::new()));
    let e = artifact::load(&written(&h, &t), LIMIT).unwrap_err().to_string();
    assert!(e.contains("sizes.state is 0"), "{e}");
}

/// A tensor replaced by one of another shape: empty, with a zero axis, or its axes reversed.
fn reshaped(t: &Tensor, how: u8) -> Tensor {
    let mut shape = t.shape.clone();
    match how % 3 {
        0 => return Tensor::f32(vec![0], Vec::new()),
        1 => {
            if let Some(d) = shape.first_mut() {
                *d = 0;
            }
        }
        _ => shape.reverse(),
    }
    let n = shape.iter().product();
    match &t.values {
        Values::F32(v) => Tensor::f32(shape, v.iter().copied().cycle().take(n).collect()),
        Values::F64(v) => Tensor::f64(shape, v.iter().copied().cycle().take(n).collect()),
        Values::U8(v) => Tensor { shape, values: Values::U8(v.iter().copied().cycle().take(n).collect()) },
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn model_files_with_reshaped_tensors(which in any::<usize>(), how in any::<u8>(), also_header in prop::option::of((any::<usize>(), json_value()))) {
        let (model, checkpoint) = files();
        for file in [model, checkpoint] {
            let (mut header, mut tensors) = parts(file);
            let name = tensors.keys().nth(which % tensors.len()).unwrap().clone();
            let t = reshaped(&tensors[&name], how);
            tensors.insert(name, t);
            if let Some((at, value)) = also_header.clone() {
                header = replace_value(&header, at, value);
            }
            if header.is_object() {
                let bytes = written(&header, &tensors);
                check_model(&bytes);
                check_checkpoint(&bytes);
            }
        }
    }

    #[test]
    fn model_files_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400), header_len in any::<u64>()) {
        prop_assert!(!check_model(&bytes));
        // A plausible safetensors length prefix in front.
        let framed = [header_len.to_le_bytes().as_slice(), &bytes].concat();
        prop_assert!(!check_model(&framed));
        let _ = artifact::load_checkpoint(&framed, &job());
        let _ = artifact::load_progress(&framed, &job());
    }

    /// Any change to a file's bytes is refused (the checksums), any cut too.
    #[test]
    fn model_files_mutated_or_cut(edits in byte_edits(), cut in any::<usize>()) {
        let (model, checkpoint) = files();
        for file in [model, checkpoint] {
            let bad = mutate_bytes(file, &edits);
            if bad != *file {
                prop_assert!(!check_model(&bad));
                prop_assert!(artifact::load_checkpoint(&bad, &job()).is_err());
            }
            let cut = cut % file.len();
            prop_assert!(!check_model(&file[..cut]));
            prop_assert!(artifact::load_checkpoint(&file[..cut], &job()).is_err());
            // A changed byte of the tensor data is a checksum error, named as one.
            let start = 8 + u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
            let mut flipped = file.clone();
            let at = start + edits[0].0 % (file.len() - start);
            flipped[at] ^= 1 << (edits[0].2 % 8);
            let checksum = Err(artifact::ModelFileError::Checksum { what: "tensor data" });
            prop_assert_eq!(artifact::load(&flipped, LIMIT).map(|_| ()), checksum.clone());
            prop_assert_eq!(artifact::load_checkpoint(&flipped, &job()).map(|_| ()), checksum);
        }
    }

    /// Files with crafted headers and tensors but correct checksums load or are refused.
    #[test]
    fn model_files_with_crafted_headers(
        at in any::<usize>(),
        value in json_value(),
        tensor_edit in prop::option::of((any::<usize>(), any::<usize>(), any::<f64>())),
    ) {
        let (model, _) = files();
        check_model(&recontained(model, Some((at, value)), tensor_edit));
    }

    #[test]
    fn checkpoints_with_crafted_headers(
        at in any::<usize>(),
        value in json_value(),
        tensor_edit in prop::option::of((any::<usize>(), any::<usize>(), any::<f64>())),
    ) {
        let (_, checkpoint) = files();
        check_checkpoint(&recontained(checkpoint, Some((at, value)), tensor_edit));
    }
}
