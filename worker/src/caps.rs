//! What this worker can run: its [`Capabilities`] as told in its hello, and the check of a
//! leased job against them before anything of the job is allocated ([`check`]).

use std::path::Path;

use dha_proto::memory::estimate;
use dha_proto::{Capabilities, JobSpec, Provenance, Requirements, SystemSpec, Unmet};

/// How a worker's capabilities are set.
#[derive(Debug, Clone)]
pub struct CapsConfig {
    pub threads_per_job: usize,
    /// `--max-memory`; `None`: [`dha_exec::machine::default_max_memory`].
    pub max_memory: Option<u64>,
    /// `--no-bf16`: announce and behave as a CPU without bf16 products.
    pub no_bf16: bool,
}

/// The datasets under `data_dir`: `mini_cheetah/<terrain>` for every recording directory (one
/// holding `joint_pos.npy`) and every directory holding a `dataset.json`, up to four levels
/// deep, hidden directories skipped; sorted.
pub fn datasets(data_dir: &Path) -> Vec<String> {
    const DEPTH: usize = 4;
    const MAX: usize = 10_000;
    let mut found = Vec::new();
    let mut stack = vec![(data_dir.to_path_buf(), 0usize)];
    while let Some((dir, depth)) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for e in entries.flatten() {
            let path = e.path();
            let hidden = e.file_name().to_string_lossy().starts_with('.');
            if hidden || !e.file_type().is_ok_and(|t| t.is_dir() || t.is_symlink()) || !path.is_dir() {
                continue;
            }
            let Ok(rel) = path.strip_prefix(data_dir) else { continue };
            let rel = rel.to_string_lossy().replace('\\', "/");
            let recording = rel.starts_with("mini_cheetah/") && path.join("joint_pos.npy").is_file();
            if recording || path.join("dataset.json").is_file() {
                found.push(rel);
            }
            if depth + 1 < DEPTH && found.len() < MAX {
                stack.push((path, depth + 1));
            }
        }
    }
    found.sort();
    found.truncate(MAX);
    found
}

/// This worker's capabilities.
pub fn detect(config: &CapsConfig, data_dir: &Path) -> Capabilities {
    let bf16 = if config.no_bf16 { None } else { dha_koopman::bf16::isa().ok().map(|i| i.name().to_owned()) };
    Capabilities {
        cores: dha_exec::policy::available_cores() as u32,
        threads_per_job: config.threads_per_job as u32,
        f32_isa: dha_koopman::nn::f32_isa().to_owned(),
        bf16,
        max_memory: config.max_memory.unwrap_or_else(dha_exec::machine::default_max_memory),
        datasets: datasets(data_dir),
    }
}

/// Whether this worker can run `spec` now, with `in_use` bytes held by its other running jobs:
/// `Ok` with the job's estimated memory, or `Err(why, busy)` when not (`busy`: it could once
/// they end).
pub fn check(spec: &JobSpec, caps: &Capabilities, data_dir: &Path, in_use: u64) -> Result<u64, (String, bool)> {
    let mut needs = Requirements::of(spec);
    // An absolute dataset path is checked where it is read; a relative one must be here now
    // (the list was made at the hello).
    if let Some(d) = &needs.dataset
        && data_dir.join(d).is_dir()
        && !caps.datasets.contains(d)
    {
        needs.dataset = None;
    }
    // A dataset a user brings: its sizes from its headers, now that it is here.
    if let SystemSpec::Trajectories { path, group, train_ratio, .. } = &spec.system {
        let absolute = Path::new(path).is_absolute();
        if absolute && !Path::new(path).is_dir() {
            return Err((format!("the dataset directory {path} does not exist on this worker"), false));
        }
        let dir = if absolute { Path::new(path).to_owned() } else { data_dir.join(path) };
        if let Ok(summary) = dha_koopman::data::trajectories::summary(&dir) {
            let shape = dha_exec::execute::recorded_shape(&summary, group.as_deref(), *train_ratio);
            needs.memory = estimate(spec, Some(&shape));
        }
    }
    let unmet = needs.unmet(caps, in_use);
    if unmet.is_empty() {
        return Ok(needs.memory.bytes);
    }
    let busy = unmet.iter().all(|u| matches!(u, Unmet::Memory { busy: true, .. }));
    let why: Vec<String> = unmet
        .iter()
        .map(|u| match u {
            Unmet::Bf16 => format!("{u}: this worker runs no bf16 job (started with --no-bf16, or {})", bf16_status()),
            Unmet::Memory { .. } => format!("{u} ({})", needs.memory.parts()),
            Unmet::Dataset(d) => format!("{u} ({} has no `{d}`)", data_dir.display()),
        })
        .collect();
    Err((format!("this worker cannot run the job: {}", why.join("; ")), busy))
}

/// What this CPU offers for bf16.
fn bf16_status() -> String {
    match dha_koopman::bf16::isa() {
        Ok(isa) => format!("its CPU has {isa}"),
        Err(e) => e.0,
    }
}

/// Where and how a job ran.
pub fn provenance(spec: &JobSpec, caps: &Capabilities) -> Provenance {
    let bf16 = Requirements::of(spec).bf16;
    let isa = match (&caps.bf16, bf16) {
        (Some(b), true) => format!("{}+{b}", caps.f32_isa),
        _ => caps.f32_isa.clone(),
    };
    Provenance {
        host: gethostname::gethostname().to_string_lossy().into_owned(),
        release: env!("CARGO_PKG_VERSION").to_owned(),
        isa,
        threads: caps.threads_per_job,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_data_lists_its_recordings() {
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data");
        let found = datasets(&data);
        assert!(found.contains(&"mini_cheetah/flat".to_owned()), "{found:?}");
        assert!(found.contains(&"mini_cheetah/uneven_hard_squares".to_owned()), "{found:?}");
    }

    #[test]
    fn a_job_is_checked_against_the_capabilities() {
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data");
        let caps = |bf16: bool, mem: u64| Capabilities {
            cores: 2,
            threads_per_job: 1,
            f32_isa: "avx2".into(),
            bf16: bf16.then(|| "avx512-bf16".to_owned()),
            max_memory: mem,
            datasets: datasets(&data),
        };
        let bf16 = JobSpec::from_json(
            r#"{"system": {"kind": "mini_cheetah"}, "model": {"kind": "dae"}, "training": {"precision": "bf16"}}"#,
        )
        .unwrap();
        let estimate = check(&bf16, &caps(true, 8 << 30), &data, 0).unwrap();
        assert_eq!(estimate, Requirements::of(&bf16).memory.bytes);
        let (why, busy) = check(&bf16, &caps(false, 8 << 30), &data, 0).unwrap_err();
        assert!(why.contains("needs bf16") && why.contains("--no-bf16") && !busy, "{why}");
        let (why, busy) = check(&bf16, &caps(true, 8 << 30), &data, (8 << 30) - (1 << 20)).unwrap_err();
        assert!(why.contains("memory") && busy, "{why}");
        let (why, busy) = check(&bf16, &caps(true, 1 << 20), &data, 0).unwrap_err();
        assert!(why.contains("--max-memory") && !busy, "{why}");
        let forest = JobSpec::from_json(
            r#"{"system": {"kind": "trajectories", "path": "no/such/set"}, "model": {"kind": "dae"}}"#,
        )
        .unwrap();
        let (why, _) = check(&forest, &caps(true, 8 << 30), &data, 0).unwrap_err();
        assert!(why.contains("no/such/set"), "{why}");
        let p = provenance(&bf16, &caps(true, 8 << 30));
        assert_eq!(p.isa, "avx2+avx512-bf16");
    }
}
