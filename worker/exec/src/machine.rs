//! What this machine offers a job: its memory (and the share jobs may use by default).

/// The memory a worker's jobs may use by default: nine tenths of the machine's memory or of the
/// process's cgroup limit (a Slurm allocation, a container), whichever is smaller; the rest is
/// the system's and the worker's own.
pub fn default_max_memory() -> u64 {
    let total = machine_memory().unwrap_or(4 << 30);
    let limit = cgroup_limit().map_or(total, |c| c.min(total));
    limit / 10 * 9
}

/// `MemTotal` of `/proc/meminfo`.
pub fn machine_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The memory limit of this process's cgroup (v2 `memory.max`, else v1
/// `memory.limit_in_bytes`), when there is one.
pub fn cgroup_limit() -> Option<u64> {
    let own = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    for line in own.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        let file = if controllers.is_empty() {
            format!("/sys/fs/cgroup{path}/memory.max")
        } else if controllers.split(',').any(|c| c == "memory") {
            format!("/sys/fs/cgroup/memory{path}/memory.limit_in_bytes")
        } else {
            continue;
        };
        if let Ok(text) = std::fs::read_to_string(&file)
            && let Ok(v) = text.trim().parse::<u64>()
            && v < (1 << 60)
        {
            return Some(v);
        }
    }
    None
}

/// Why `spec` must not run here: its estimated memory exceeds what this machine lets a job use
/// ([`default_max_memory`]); `None` when it fits. `dha train` and the Python package refuse such
/// a job before anything is allocated (an allocation that fails would end the process).
pub fn too_large_here(spec: &dha_proto::JobSpec, estimate: &dha_proto::memory::MemoryEstimate) -> Option<String> {
    let limit = default_max_memory();
    (estimate.bytes > limit).then(|| {
        format!(
            "the job {}",
            dha_proto::memory::too_large(
                spec,
                &format!(
                    "more than this machine may use ({}, nine tenths of its memory or cgroup limit)",
                    dha_proto::memory::bytes(limit)
                ),
                "run it on a worker of a larger machine",
            )
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_memory_is_below_the_machine() {
        let total = machine_memory().expect("Linux has /proc/meminfo");
        let d = default_max_memory();
        assert!(d > 0 && d < total, "{d} of {total}");
    }
}
