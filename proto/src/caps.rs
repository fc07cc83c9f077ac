//! What a job needs and what a worker offers: the coordinator leases a job only to a worker
//! that meets every [`Requirements`] of it with its [`Capabilities`], and every result records
//! where it was computed ([`Provenance`]). Since protocol version 3.
//!
//! A requirement is about the machine, never about the job's numbers: the same spec and seed
//! give the same result on every worker that can run it (one machine kind: the f32 kernels of
//! another instruction set may differ in the last bits, which [`Provenance::isa`] records).

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::job::{JobSpec, Precision, SystemSpec};
use crate::memory::{self, MemoryEstimate, bytes};

/// What a worker can do, told in its hello.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capabilities {
    /// Cores available to the worker process (its CPU affinity).
    pub cores: u32,
    /// Threads each of its jobs uses.
    pub threads_per_job: u32,
    /// The instruction set of its f32 kernels: `avx512`, `avx2` or `scalar`.
    pub f32_isa: String,
    /// The instruction set of its bf16 products (`amx-bf16`, `avx512-bf16`); `None`: it runs
    /// no bf16 job (the CPU has neither, or the worker was started with `--no-bf16`).
    pub bf16: Option<String>,
    /// Bytes of memory its running jobs may use together (`--max-memory`).
    pub max_memory: u64,
    /// The datasets it has, as paths under its data directory: `mini_cheetah/<terrain>` for
    /// each mini-cheetah recording, and every directory holding a `dataset.json`.
    pub datasets: Vec<String>,
}

/// Where and how a result was computed, recorded with it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub host: String,
    /// The dha release of the worker.
    pub release: String,
    /// The instruction set the job's products ran on: the f32 kernels' (`avx2`), with the bf16
    /// products' after a `+` for a bf16 job (`avx512+amx-bf16`).
    pub isa: String,
    /// Threads the job used.
    pub threads: u32,
}

/// What a job needs of the worker that runs it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Requirements {
    /// bf16 products (a training job with `precision` or `validation_precision` `"bf16"`).
    pub bf16: bool,
    /// The estimated peak memory of the job.
    pub memory: MemoryEstimate,
    /// The dataset it reads, as a path under a worker's data directory (`None`: generated, or
    /// an absolute path no capability list can promise).
    pub dataset: Option<String>,
}

/// A requirement a worker does not meet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unmet {
    Bf16,
    /// `need` bytes, of which the worker allows only `allowed` (`--max-memory`, less what its
    /// running jobs hold when `busy`).
    Memory { need: u64, allowed: u64, busy: bool },
    Dataset(String),
}

impl fmt::Display for Unmet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Unmet::Bf16 => f.write_str("needs bf16 products (AMX or AVX-512 BF16)"),
            Unmet::Memory { need, allowed, busy: false } => {
                write!(f, "needs an estimated {} of memory, more than its --max-memory of {}", bytes(*need), bytes(*allowed))
            }
            Unmet::Memory { need, allowed, busy: true } => {
                write!(f, "needs an estimated {} of memory; {} is free beside its running jobs", bytes(*need), bytes(*allowed))
            }
            Unmet::Dataset(d) => write!(f, "needs the dataset `{d}` in its data directory"),
        }
    }
}

impl Requirements {
    /// What `spec` needs, with its memory estimated from its sizes and the sizes of its data
    /// where they are known without reading it ([`memory::estimate`]).
    pub fn of(spec: &JobSpec) -> Requirements {
        let training = !matches!(spec.system, SystemSpec::Noop { .. });
        Requirements {
            bf16: training
                && (spec.training.precision == Precision::Bf16 || spec.training.validation_precision == Precision::Bf16),
            memory: memory::estimate(spec, None),
            dataset: dataset_of(spec),
        }
    }

    /// The requirements `caps` does not meet, when the worker's running jobs already hold
    /// `in_use` bytes of its memory (0: whether it could run the job at all).
    pub fn unmet(&self, caps: &Capabilities, in_use: u64) -> Vec<Unmet> {
        let mut out = Vec::new();
        if self.bf16 && caps.bf16.is_none() {
            out.push(Unmet::Bf16);
        }
        let allowed = caps.max_memory.saturating_sub(in_use);
        if self.memory.bytes > allowed {
            out.push(Unmet::Memory { need: self.memory.bytes, allowed, busy: in_use > 0 && self.memory.bytes <= caps.max_memory });
        }
        if let Some(d) = &self.dataset
            && !caps.datasets.iter().any(|have| have == d)
        {
            out.push(Unmet::Dataset(d.clone()));
        }
        out
    }
}

/// Why a job with these requirements waits while the workers of `attached` are attached (each
/// with the jobs it gave back as unfit excluded by the caller): `None` when one of them can run
/// it (perhaps once its running jobs end).
pub fn waiting_reason(needs: &Requirements, attached: &[&Capabilities]) -> Option<String> {
    if attached.is_empty() {
        return Some("no worker attached".to_owned());
    }
    let unmet: Vec<Vec<Unmet>> = attached.iter().map(|c| needs.unmet(c, 0)).collect();
    if unmet.iter().any(Vec::is_empty) {
        return None;
    }
    let by_all = |f: &dyn Fn(&Unmet) -> bool| unmet.iter().all(|u| u.iter().any(f));
    let mut reasons = Vec::new();
    if by_all(&|u| matches!(u, Unmet::Bf16)) {
        reasons.push("needs bf16; no attached worker has AMX or AVX-512 BF16 (or all run with --no-bf16)".to_owned());
    }
    if by_all(&|u| matches!(u, Unmet::Memory { .. })) {
        let largest = attached.iter().map(|c| c.max_memory).max().unwrap_or(0);
        reasons.push(format!(
            "needs an estimated {} of memory; the largest attached worker may use {} (--max-memory)",
            bytes(needs.memory.bytes),
            bytes(largest)
        ));
    }
    if let Some(d) = &needs.dataset
        && by_all(&|u| matches!(u, Unmet::Dataset(_)))
    {
        reasons.push(format!("needs the dataset `{d}`; no attached worker has it in its data directory"));
    }
    if reasons.is_empty() {
        // Each worker lacks something else.
        let each: Vec<String> = unmet
            .iter()
            .map(|u| u.iter().map(ToString::to_string).collect::<Vec<_>>().join(", "))
            .collect();
        reasons.push(format!("no attached worker meets all its needs: {}", each.join("; ")));
    }
    Some(reasons.join("; "))
}

/// The dataset directory a job reads, relative to a worker's data directory.
pub fn dataset_of(spec: &JobSpec) -> Option<String> {
    match &spec.system {
        SystemSpec::MiniCheetah { terrain, .. } => Some(format!("mini_cheetah/{terrain}")),
        SystemSpec::Trajectories { path, .. } => normalize_dataset_path(path),
        SystemSpec::Linear { .. } | SystemSpec::Noop { .. } => None,
    }
}

/// `path` as a worker lists its datasets: `./a//b/` is `a/b`; `None` for an absolute path.
pub fn normalize_dataset_path(path: &str) -> Option<String> {
    if path.starts_with('/') {
        return None;
    }
    let parts: Vec<&str> = path.split('/').filter(|p| !p.is_empty() && *p != ".").collect();
    Some(parts.join("/"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn caps(bf16: bool, max_memory: u64, datasets: &[&str]) -> Capabilities {
        Capabilities {
            cores: 2,
            threads_per_job: 1,
            f32_isa: "avx2".into(),
            bf16: bf16.then(|| "avx512-bf16".to_owned()),
            max_memory,
            datasets: datasets.iter().map(|s| (*s).to_owned()).collect(),
        }
    }

    #[test]
    fn requirements_follow_the_spec() {
        let bf16 = JobSpec::from_json(r#"{"system": {"kind": "mini_cheetah"}, "model": {"kind": "dae"}, "training": {"precision": "bf16"}}"#).unwrap();
        let r = Requirements::of(&bf16);
        assert!(r.bf16);
        assert_eq!(r.dataset.as_deref(), Some("mini_cheetah/flat"));
        let have = caps(true, 64 << 30, &["mini_cheetah/flat"]);
        assert!(r.unmet(&have, 0).is_empty());
        let unmet = r.unmet(&caps(false, 1 << 20, &[]), 0);
        assert_eq!(unmet.len(), 3, "{unmet:?}");
        assert_eq!(unmet[0], Unmet::Bf16);
        assert!(matches!(unmet[1], Unmet::Memory { allowed: 1048576, busy: false, .. }));
        assert_eq!(unmet[2].to_string(), "needs the dataset `mini_cheetah/flat` in its data directory");
        // Busy: fits the worker, not beside what it runs.
        let busy = r.unmet(&have, (64 << 30) - 1024);
        assert!(matches!(busy[..], [Unmet::Memory { busy: true, .. }]), "{busy:?}");
        // A no-op job needs no bf16 whatever its precision says.
        let noop = JobSpec::from_json(r#"{"system": {"kind": "noop", "sleep_ms": 1}, "training": {"precision": "bf16"}}"#).unwrap();
        assert!(!Requirements::of(&noop).bf16);
        // bf16 validation needs bf16 products too, whatever the step's precision.
        let val = JobSpec::from_json(r#"{"system": {"kind": "mini_cheetah"}, "training": {"validation_precision": "bf16"}}"#).unwrap();
        assert!(Requirements::of(&val).bf16);
    }

    #[test]
    fn waiting_says_what_no_worker_has() {
        let bf16 = JobSpec::from_json(
            r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10}, "model": {"kind": "dae"}, "training": {"precision": "bf16"}}"#,
        )
        .unwrap();
        let needs = Requirements::of(&bf16);
        let (plain, capable) = (caps(false, 8 << 30, &[]), caps(true, 8 << 30, &[]));
        assert_eq!(waiting_reason(&needs, &[]).as_deref(), Some("no worker attached"));
        assert_eq!(waiting_reason(&needs, &[&plain, &capable]), None);
        let why = waiting_reason(&needs, &[&plain]).unwrap();
        assert!(why.starts_with("needs bf16; no attached worker has AMX or AVX-512 BF16"), "{why}");
        let small = caps(true, 1 << 20, &[]);
        let why = waiting_reason(&needs, &[&plain, &small]).unwrap();
        assert!(why.starts_with("no attached worker meets all its needs: needs bf16"), "{why}");
        let why = waiting_reason(&needs, &[&small]).unwrap();
        assert!(why.starts_with("needs an estimated") && why.contains("the largest attached worker may use 1.0 MiB"), "{why}");
    }

    #[test]
    fn dataset_paths_are_normalised() {
        assert_eq!(normalize_dataset_path("./robots//ring/").as_deref(), Some("robots/ring"));
        assert_eq!(normalize_dataset_path("/abs/ring"), None);
    }

}
