//! How many jobs a worker runs at once, and on how many threads each.
//!
//! The machine is kept busy without oversubscription: `slots x threads_per_job` is at most the
//! cores available to the process (its CPU affinity, e.g. a Slurm allocation, as reported by
//! [`std::thread::available_parallelism`]). The default is one single-threaded job per core:
//! independent jobs scale perfectly, while one job on two threads reaches about 1.9x (see
//! `koopman/BENCHMARKS.md`). More threads per job pay off when a sweep has fewer jobs left than
//! cores, or for one long job. Thread counts never change a job's numbers.

/// Cores available to this process.
pub fn available_cores() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
}

/// Default job slots for `workers` worker processes on `cores` cores when each job uses
/// `threads_per_job` threads: the cores divided evenly, at least one.
pub fn default_slots(cores: usize, workers: usize, threads_per_job: usize) -> usize {
    (cores / (workers.max(1) * threads_per_job.max(1))).max(1)
}

/// A warning when `slots x threads_per_job` threads exceed the cores.
pub fn oversubscription(cores: usize, slots: usize, threads_per_job: usize) -> Option<String> {
    let threads = slots * threads_per_job;
    (threads > cores).then(|| {
        format!(
            "{slots} slots x {threads_per_job} threads per job = {threads} threads on {cores} cores: \
             jobs will compete for the cores and run slower; run at most {} jobs at once at \
             {threads_per_job} threads each",
            default_slots(cores, 1, threads_per_job)
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_divide_the_cores_without_oversubscription() {
        for cores in 1..=64 {
            for workers in 1..=4 {
                for threads in 1..=4 {
                    let slots = default_slots(cores, workers, threads);
                    assert!(slots >= 1);
                    if workers * threads <= cores {
                        assert!(workers * slots * threads <= cores, "{cores} {workers} {threads}");
                        assert!(
                            workers * (slots + 1) * threads > cores,
                            "{cores} {workers} {threads}: cores left idle"
                        );
                    }
                }
            }
        }
        assert_eq!(default_slots(2, 1, 1), 2);
        assert_eq!(default_slots(2, 1, 2), 1);
        assert_eq!(default_slots(2, 2, 1), 1);
        assert!(oversubscription(2, 2, 2).is_some());
        assert!(oversubscription(2, 1, 2).is_none());
    }
}
