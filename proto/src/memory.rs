//! A training job's peak memory, estimated from its sizes before anything is allocated.
//!
//! The estimate follows the buffers the trainer allocates (`dha-koopman`: the dataset in f64
//! with the orbit copies of its validation and test splits, the f32 series trained and
//! validated on, the parameters with their best copy, the training step's gradient groups,
//! Adam's moments, the batch, one step workspace per thread and the evaluation's), plus the
//! process itself. It is checked against the peak resident memory of `dha train` for jobs from
//! a few MiB to GiB in `tests/memory.rs` (within 25%). The coordinator routes a job only to a
//! worker whose `--max-memory` leaves room for it; a worker checks again with the sizes of the
//! data it read before it trains, so no job makes a worker run out of memory.

use crate::job::{JobSpec, LINEAR_TRAJECTORY_FRAMES, MINI_CHEETAH_STATE_DIM, ModelKind, SystemSpec, cyclic_order};

/// Resident memory of a `dha train` or worker job before its own buffers: the binary, the
/// allocator's arenas, the thread pool (17 MiB fitted, below), and the bf16 packing buffers its
/// threads reserve on a CPU that has bf16 products (4 MiB each, `dha_koopman::bf16`).
pub const PROCESS_BYTES: u64 = (17 + 8) << 20;

/// What is resident of each part at the peak, in thousandths of its allocated size: fitted by
/// least squares to the peak resident memory of 17 `dha train` jobs (C2, C10 and mini-cheetah;
/// DAE, DAE_aug, eDAE; hidden 64 to 2048, batch 16 to 2048, horizon 2 to 30, state 30 to 300;
/// every one then within 7%, release build, on a CPU without bf16; the 8 MiB of bf16 buffers
/// added to [`PROCESS_BYTES`] afterwards keep small jobs within 15% where they are reserved). The work buffers are sized for the widest layer and the longest
/// window and never all filled at once; the dataset's generation holds more than the dataset.
const RESIDENT_MODEL: u64 = 865;
const RESIDENT_DATA: u64 = 1213;
const RESIDENT_WORK: u64 = 472;

// The trainer's own sizes: its chunks of a batch, gradient groups, evaluation tasks and row
// padding are the vocabulary's, which the trainer allocates by.
use dha_vocab::sizes::{EVAL_WINDOWS, chunk_windows, groups};

/// The linear systems' trajectories per split (train, validation, test).
const LINEAR_SPLITS: (u64, u64, u64) = (118, 26, 26);
/// Frames of each mini-cheetah recording, and its split (train, validation, test).
const MINI_CHEETAH_FRAMES: [(&str, u64); 2] = [("flat", 7771), ("uneven_hard_squares", 5924)];
const MINI_CHEETAH_SPLIT: (f64, f64) = (0.70, 0.15);
/// The order of the mini-cheetah's full symmetry group, whose orbit augments its validation
/// and test recordings.
const MINI_CHEETAH_ORBIT: u64 = 8;

/// The sizes of a job's data: known from the spec for the linear systems and the mini-cheetah,
/// read from the files' headers for a dataset a user brings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataShape {
    pub state_dim: usize,
    /// The order of the model's group (1 for none).
    pub group_order: usize,
    /// Copies of each validation and test trajectory (the orbit under the dataset's group).
    pub orbit: u64,
    /// States of the training trajectories used.
    pub train_states: u64,
    /// States of the validation and test originals (before their orbit copies).
    pub val_states: u64,
    pub test_states: u64,
}

/// A job's estimated peak memory and what it is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MemoryEstimate {
    /// Bytes in all: what a worker must have free.
    pub bytes: u64,
    /// Parameters of the model (f32), with their optimiser state and gradients.
    pub model: u64,
    /// The dataset and its series.
    pub data: u64,
    /// The training step's and the evaluation's work buffers.
    pub work: u64,
    /// Whether the data's sizes were known (a `trajectories` job's are not without its files:
    /// `data` is then 0 and the worker checks again once it has read them).
    pub data_known: bool,
}

impl MemoryEstimate {
    /// `34.4 GiB (model 32.0 GiB, data 1.2 GiB, work 1.2 GiB)`.
    pub fn describe(&self) -> String {
        format!("{} ({})", bytes(self.bytes), self.parts())
    }

    /// `model 32.0 GiB, data 1.2 GiB, work 1.2 GiB`.
    pub fn parts(&self) -> String {
        let data = if self.data_known { bytes(self.data) } else { "not read yet".to_owned() };
        format!("model {}, data {data}, work {}", bytes(self.model), bytes(self.work))
    }
}

/// Why `spec` cannot run: its estimate with the sizes it comes from, then `beyond` (what it
/// exceeds) and `remedy`.
pub fn too_large(spec: &JobSpec, beyond: &str, remedy: &str) -> String {
    let m = &spec.model;
    let t = &spec.training;
    format!(
        "needs an estimated {} of memory ({}; {} with hidden {}, {} layers, batch {}, horizon {}), {beyond}: make the job smaller, or {remedy}",
        bytes(estimate(spec, None).bytes),
        estimate(spec, None).parts(),
        m.kind.as_str(),
        m.hidden,
        m.layers,
        t.batch_size,
        t.horizon,
    )
}

/// The data sizes of `spec` that the spec alone determines (`None` for a `trajectories` or
/// no-op job).
pub fn known_shape(spec: &JobSpec) -> Option<DataShape> {
    match &spec.system {
        SystemSpec::Linear { group, state_dim, train_ratio, .. } => {
            let order = cyclic_order(group)?;
            let (train, val, test) = LINEAR_SPLITS;
            let kept = ((train as f64 * train_ratio).round() as u64).clamp(1, train);
            let frames = LINEAR_TRAJECTORY_FRAMES as u64;
            Some(DataShape {
                state_dim: *state_dim,
                group_order: order,
                orbit: order as u64,
                train_states: kept * frames,
                val_states: val * frames,
                test_states: test * frames,
            })
        }
        SystemSpec::MiniCheetah { terrain, group, train_ratio } => {
            let frames = MINI_CHEETAH_FRAMES.iter().find(|(t, _)| t == terrain).map_or(7771, |(_, f)| *f);
            let (tr, va) = MINI_CHEETAH_SPLIT;
            let order = match group.as_str() {
                "K4xC2" => 8,
                "K4" => 4,
                _ => 2,
            };
            Some(DataShape {
                state_dim: MINI_CHEETAH_STATE_DIM,
                group_order: order,
                orbit: MINI_CHEETAH_ORBIT,
                train_states: (frames as f64 * tr * train_ratio).ceil() as u64,
                val_states: (frames as f64 * va).ceil() as u64,
                test_states: (frames as f64 * (1.0 - tr - va)).ceil() as u64,
            })
        }
        SystemSpec::Trajectories { .. } | SystemSpec::Noop { .. } => None,
    }
}

/// Rows rounded up to whole 16-sample panels, as the trainer's buffers are.
fn padded(n: u64) -> u64 {
    dha_vocab::sizes::padded(n as usize) as u64
}

/// The peak memory of `spec` on data of `shape` (`None`: [`known_shape`], when there is one).
pub fn estimate(spec: &JobSpec, shape: Option<&DataShape>) -> MemoryEstimate {
    if let SystemSpec::Noop { model_bytes, .. } = &spec.system {
        let model = model_bytes.unwrap_or(0) * 2;
        return MemoryEstimate { bytes: PROCESS_BYTES + model, model, data: 0, work: 0, data_known: true };
    }
    let known = shape.copied().or_else(|| known_shape(spec));
    let data_known = known.is_some();
    // Without the data's sizes: the model's, on the smallest state a dataset may have.
    let d = known.unwrap_or(DataShape {
        state_dim: 1,
        group_order: 1,
        orbit: 1,
        train_states: 0,
        val_states: 0,
        test_states: 0,
    });
    let x = d.state_dim.max(1) as u64;
    let z = spec.latent_dim(d.state_dim.max(1)) as u64;
    let edae = spec.model.kind == ModelKind::Edae;
    let order = d.group_order.max(1) as u64;
    let h = if edae {
        // Copies of the regular representation: floor(hidden / |G|) of them.
        (spec.effective_hidden(d.state_dim.max(1)) as u64 / order).max(1) * order
    } else {
        spec.effective_hidden(d.state_dim.max(1)) as u64
    };
    let layers = spec.model.layers as u64;
    let hidden_layers = layers - 1;
    // Dense-form weights and biases of the encoder (X -> h -> ... -> Z), the decoder (Z -> h ->
    // ... -> X) and K (Z x Z and its bias).
    let net = |from: u64, to: u64| from * h + h + (hidden_layers - 1) * (h * h + h) + h * to + to;
    let dense = net(x, z) + net(z, x) + z * z + z;
    // An equivariant layer between copies of the regular representation has 1/|G| of the free
    // parameters of a dense one.
    let params = if edae { dense.div_ceil(order) } else { dense };

    let t = &spec.training;
    let (b, hz) = (t.batch_size as u64, t.horizon as u64);
    let chunk = chunk_windows(t.batch_size, t.horizon) as u64;
    let chunks = b.div_ceil(chunk);
    let groups = groups(chunks as usize) as u64;
    // Parameters, their best copy, Adam's two moments, one gradient per group, and the dense
    // form of the weights (the step's, each workspace's, the evaluation's).
    let model = 4 * (params * (4 + groups) + dense * if edae { 3 } else { 2 });

    // One step workspace (one thread per job unless told otherwise): per network, its hidden
    // values (and the eDAE's group-basis values), the two gradient buffers of the widest layer,
    // the latent and output buffers of the decoder's columns (the latent ones with the gathered
    // first states), and the rollout's gathered targets.
    let threads = 1u64;
    let ne = padded(chunk * (hz + 1));
    let nd = padded(chunk * (2 * hz + 1));
    let nz = padded(chunk * (2 * hz + 2));
    let ws = |cap: u64, widest: u64| {
        let vals = hidden_layers * h * cap * if edae { 2 } else { 1 };
        let pre = if edae { h * cap } else { 0 };
        vals + pre + 2 * widest.max(h) * cap
    };
    let step = ws(ne, x.max(z)) + ws(nd, x.max(z)) + 2 * z * nz + 2 * x * nd + (x + 2 * z) * chunk * hz;
    let eval_frames = padded(EVAL_WINDOWS as u64 + t.eval_horizon.max(t.test_horizon) as u64);
    let eval = ws(eval_frames, x.max(z)) + 3 * (x + z) * eval_frames;
    let batch = x * chunks * chunk * (hz + 1) * 2;
    let work = 4 * (threads * step + eval + batch);

    // The dataset in f64 (validation and test with their orbit copies), the training and
    // validation series in f32 (the eDAE validates on the originals only), and the test series
    // made for the test.
    let copies = d.orbit.max(1);
    let evaluated = if edae && copies == order { 1 } else { copies };
    let data = 8 * x * (d.train_states + copies * (d.val_states + d.test_states))
        + 4 * x * (d.train_states + evaluated * d.val_states.max(d.test_states));

    let (model, data, work) = (model * RESIDENT_MODEL / 1000, data * RESIDENT_DATA / 1000, work * RESIDENT_WORK / 1000);
    MemoryEstimate { bytes: PROCESS_BYTES + model + data + work, model, data, work, data_known }
}

/// `n` bytes for people: `512 B`, `3.2 MiB`, `32.0 GiB`.
pub fn bytes(n: u64) -> String {
    const UNITS: [&str; 5] = ["KiB", "MiB", "GiB", "TiB", "PiB"];
    if n < 1024 {
        return format!("{n} B");
    }
    let mut v = n as f64 / 1024.0;
    let mut unit = 0;
    while v >= 1024.0 && unit + 1 < UNITS.len() {
        v /= 1024.0;
        unit += 1;
    }
    format!("{v:.1} {}", UNITS[unit])
}

/// Parses a size as `--max-memory` takes it: bytes, or a number with `K`, `M`, `G`, `T`
/// (powers of 1024, optionally followed by `iB` or `B`), e.g. `8G`, `512MiB`, `1.5T`.
pub fn parse_bytes(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let value: f64 =
        number.parse().map_err(|_| format!("`{text}` is not a size: expected e.g. 8G, 512M or 1073741824"))?;
    let scale: f64 = match unit.trim().to_ascii_uppercase().as_str() {
        "" | "B" => 1.0,
        "K" | "KB" | "KIB" => 1024.0,
        "M" | "MB" | "MIB" => 1024f64.powi(2),
        "G" | "GB" | "GIB" => 1024f64.powi(3),
        "T" | "TB" | "TIB" => 1024f64.powi(4),
        other => return Err(format!("`{text}`: unknown unit `{other}`: use K, M, G or T")),
    };
    let n = value * scale;
    if !(n.is_finite() && n >= 1.0 && n < 2f64.powi(63)) {
        return Err(format!("`{text}` must be a positive size"));
    }
    Ok(n as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_print() {
        assert_eq!(parse_bytes("8G").unwrap(), 8 << 30);
        assert_eq!(parse_bytes("512MiB").unwrap(), 512 << 20);
        assert_eq!(parse_bytes("1.5T").unwrap(), 3 << 39);
        assert_eq!(parse_bytes("4096").unwrap(), 4096);
        for bad in ["", "G", "-1G", "0", "8X", "1e3"] {
            assert!(parse_bytes(bad).is_err(), "{bad}");
        }
        assert_eq!(bytes(512), "512 B");
        assert_eq!(bytes(3 << 20), "3.0 MiB");
        assert_eq!(bytes(34_359_738_368), "32.0 GiB");
    }

    fn spec(json: &str) -> JobSpec {
        JobSpec::from_json(json).unwrap()
    }

    #[test]
    fn the_estimate_grows_with_every_size() {
        let base = estimate(
            &spec(
                r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30}, "model": {"kind": "dae", "hidden": 256}}"#,
            ),
            None,
        );
        assert!(base.data_known && base.bytes > PROCESS_BYTES);
        for bigger in [
            r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30}, "model": {"kind": "dae", "hidden": 1024}}"#,
            r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30}, "model": {"kind": "dae", "hidden": 256, "layers": 8}}"#,
            r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 300}, "model": {"kind": "dae", "hidden": 256}}"#,
            r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30}, "model": {"kind": "dae", "hidden": 256}, "training": {"batch_size": 8192}}"#,
            r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30}, "model": {"kind": "dae", "hidden": 256}, "training": {"horizon": 30}}"#,
        ] {
            assert!(estimate(&spec(bigger), None).bytes > base.bytes, "{bigger}");
        }
    }

    /// The issue's job: hidden 65536 needs tens of GiB (the trainer asked for 32 GiB in one
    /// allocation before it was checked), and the estimate says so.
    #[test]
    fn hidden_65536_is_estimated_beyond_a_workstation() {
        let e = estimate(
            &spec(
                r#"{"system": {"kind": "linear", "group": "C10", "state_dim": 30}, "model": {"kind": "dae", "hidden": 65536}}"#,
            ),
            None,
        );
        assert!(e.bytes > 64 << 30, "{}", e.describe());
        assert!(e.describe().starts_with("998.5 GiB (model"), "{}", e.describe());
    }

    #[test]
    fn a_trajectories_job_is_estimated_without_its_data_until_read() {
        let s = spec(r#"{"system": {"kind": "trajectories", "path": "ring"}, "model": {"kind": "dae"}}"#);
        let unknown = estimate(&s, None);
        assert!(!unknown.data_known && unknown.data == 0);
        let shape = DataShape {
            state_dim: 24,
            group_order: 6,
            orbit: 6,
            train_states: 10_000,
            val_states: 2000,
            test_states: 2000,
        };
        let read = estimate(&s, Some(&shape));
        assert!(read.data_known && read.data > 0 && read.bytes > unknown.bytes);
    }
}
