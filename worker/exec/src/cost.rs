//! What a sweep will cost before it runs: CPU-hours and wall time on this machine, per case and
//! in all (`dha estimate`, and the line `dha run` and `dha launch` print before starting).
//!
//! Each job's work is counted from its configuration and dataset (`dha_koopman::cost`), and
//! this machine's speed on that work is measured once per kind of job (model, sizes, batch,
//! horizons, precision, threads) in a second or two of real training steps and evaluation
//! passes, and kept in a [`Calibration`] (which `dha` caches on disk until the CPU or the build
//! changes).
//! Wall time schedules the jobs in the coordinator's order (oldest first) on `workers x slots`
//! slots, slowed in proportion when the slots' threads outnumber the cores.

use std::collections::{BTreeMap, BinaryHeap, HashSet};
use std::path::PathBuf;
use std::time::Instant;

use crate::execute::{ExecContext, run_config};
use dha_koopman::KoopmanError;
use dha_koopman::cost::{Cost, Speed, Workload, measure, predict, workload};
use dha_koopman::experiment::load_dataset;
use dha_proto::job::SystemSpec;
use dha_proto::{JobSpec, Sweep};
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// This machine's measured speed on each kind of job and the counted work of each job
/// configuration, for one CPU (`machine`) and one dha build (`build`): measurements of another
/// are not to be used.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Calibration {
    pub machine: String,
    pub build: String,
    speeds: BTreeMap<String, Speed>,
    work: BTreeMap<String, Work>,
    /// This core's register-only f32 and bf16 peaks, GFLOP/s (the f32 peak again where the CPU
    /// has no bf16): the floor of a sweep's work.
    #[serde(default)]
    peaks: Option<(f64, f64)>,
    #[serde(skip)]
    changed: bool,
}

/// A job configuration's counted work and the seconds its dataset took to make.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Work {
    #[serde(flatten)]
    work: Workload,
    data_seconds: f64,
}

impl Calibration {
    /// Nothing measured yet on `machine` with `build`.
    pub fn new(machine: String, build: String) -> Calibration {
        Calibration { machine, build, ..Calibration::default() }
    }

    pub fn speed(&self, key: &str) -> Option<Speed> {
        self.speeds.get(key).copied()
    }

    /// Records a measured speed of kind of job `key`.
    pub fn record_speed(&mut self, key: &str, speed: Speed) {
        self.speeds.insert(key.to_owned(), speed);
        self.changed = true;
    }

    /// The work of configuration `key` and its dataset's seconds.
    pub fn work(&self, key: &str) -> Option<(Workload, f64)> {
        self.work.get(key).map(|w| (w.work.clone(), w.data_seconds))
    }

    /// Records the counted work of configuration `key` and its dataset's seconds.
    pub fn record_work(&mut self, key: &str, work: &Workload, data_seconds: f64) {
        self.work.insert(key.to_owned(), Work { work: work.clone(), data_seconds });
        self.changed = true;
    }

    /// This core's register-only f32 and bf16 peaks (GFLOP/s), measured once.
    pub fn peaks(&mut self) -> (f64, f64) {
        if let Some(p) = self.peaks {
            return p;
        }
        let (f32_peak, bf16_peak) = dha_koopman::perf::register_peaks();
        let p = (f32_peak, bf16_peak.unwrap_or(f32_peak));
        self.peaks = Some(p);
        self.changed = true;
        p
    }

    /// Whether anything was measured since it was made or read.
    pub fn changed(&self) -> bool {
        self.changed
    }
}

/// Where and how the sweep would run.
#[derive(Clone, Debug)]
pub struct Options {
    pub workers: usize,
    /// Job slots per worker.
    pub slots: usize,
    /// Threads each job uses.
    pub threads: usize,
    /// Cores of the machine the slots share (`workers` processes on one machine like this).
    pub cores: usize,
    pub data_dir: PathBuf,
    /// Seconds of measurement per kind of job not yet in the cache.
    pub calibration_seconds: f64,
    /// Bytes a job measured here may hold: a job estimated above them (`dha_proto::memory`) is
    /// an error, not an allocation that ends the process.
    pub max_memory: u64,
}

impl Options {
    /// `workers` processes of `slots` slots with `threads` threads per job on machines like
    /// this one (its cores and memory), datasets under `data_dir`, `calibration_seconds` of
    /// measurement per kind of job.
    pub fn this_machine(
        workers: usize,
        slots: usize,
        threads: usize,
        data_dir: PathBuf,
        calibration_seconds: f64,
    ) -> Options {
        Options {
            workers,
            slots,
            threads,
            cores: crate::policy::available_cores(),
            data_dir,
            calibration_seconds,
            max_memory: crate::machine::default_max_memory(),
        }
    }
}

/// The cost of one case of a sweep: the jobs that differ only in their seed.
#[derive(Clone, Debug, Serialize)]
pub struct CaseEstimate {
    /// The values of the sweep's varied parameters (`system.group`, `model.kind`, ...).
    pub params: BTreeMap<String, Value>,
    pub jobs: usize,
    /// Seconds of one of its jobs on one slot, and their parts.
    pub job_seconds: f64,
    pub parts: Cost,
    /// GFLOP of matrix products of one of its jobs' whole epoch budget, by part (`data` is 0).
    pub job_gflop: Cost,
    /// The least seconds of one of its jobs on one core at its register peaks, by part
    /// ([`Workload::floor`]).
    pub job_floor: Cost,
    pub cpu_hours: f64,
    /// Its jobs alone on the slots.
    pub wall_seconds: f64,
}

/// The cost of a sweep.
#[derive(Clone, Debug, Serialize)]
pub struct SweepEstimate {
    pub sweep: String,
    pub jobs: usize,
    pub cpu_hours: f64,
    pub wall_seconds: f64,
    /// GFLOP of matrix products of all its jobs' whole epoch budgets: at a rate of `r` GFLOP/s
    /// they take at least `gflop / r / 3600` CPU-hours.
    pub gflop: f64,
    /// The least CPU-hours of its work on this core: every product at the register-only peak
    /// of its precision (`peaks`, f32 and bf16 GFLOP/s). `cpu_hours / floor_cpu_hours` is how
    /// far dha is from what no implementation can beat.
    pub floor_cpu_hours: f64,
    pub peaks: (f64, f64),
    pub workers: usize,
    pub slots: usize,
    pub threads: usize,
    pub cores: usize,
    /// The CPU the calibration ran on.
    pub machine: String,
    /// Kinds of job measured by this estimate, and found in the calibration cache.
    pub measured: usize,
    pub cached: usize,
    /// Seconds to make the estimate.
    pub estimate_seconds: f64,
    pub cases: Vec<CaseEstimate>,
    /// Seconds of each job on one slot, in the sweep's job order.
    #[serde(skip)]
    pub per_job: Vec<f64>,
    /// A pruned search's expected cost (`cpu_hours` and `wall_seconds` above are its worst
    /// case: every trial in full).
    pub pruned: Option<PrunedEstimate>,
}

/// What pruning is expected to leave of a search's cost: each trial's training and validation
/// times the share of its checks a simulated bracket of its size runs at its position
/// ([`dha_proto::search::expected_share`]: trial qualities in random order, each keeping its
/// rank at every rung); its data and test costs in full.
#[derive(Clone, Debug, Serialize)]
pub struct PrunedEstimate {
    /// `asha` or `median`.
    pub rule: String,
    pub cpu_hours: f64,
    pub wall_seconds: f64,
    /// Of the worst case's CPU-hours.
    pub share: f64,
}

/// What [`job_costs`] finds of every job of a list, in its order.
#[derive(Clone, Debug, Default)]
pub struct JobCosts {
    /// Seconds on one slot of this machine, by part.
    pub seconds: Vec<Cost>,
    /// GFLOP of matrix products of the whole epoch budget, by part ([`Workload::gflop`]).
    pub gflop: Vec<Cost>,
    /// The least seconds on one core at its register peaks, by part ([`Workload::floor`]).
    pub floor: Vec<Cost>,
    /// Kinds of job measured now, and found in the calibration.
    pub measured: usize,
    pub cached: usize,
}

/// Why a sweep's cost cannot be told on this machine.
#[derive(Debug, thiserror::Error)]
pub enum CostError {
    /// A job needs more memory than this machine may use: it cannot be measured here.
    #[error("cannot measure {job} on this machine: the job {why}")]
    TooLarge { job: String, why: String },
    /// A job that cannot be run (its message names the field).
    #[error("{0}")]
    Job(String),
    /// Making a job's dataset or measuring it failed.
    #[error("{what}: {error}")]
    Context { what: String, error: KoopmanError },
    #[error(transparent)]
    Koopman(#[from] KoopmanError),
}

/// The cost of every job of `jobs` on one slot of this machine (`calibration` holds the
/// measurements and gains the new ones; `progress` hears of each kind of job measured).
pub fn job_costs(
    jobs: &[JobSpec],
    opts: &Options,
    calibration: &mut Calibration,
    progress: &mut dyn FnMut(&str),
) -> Result<JobCosts, CostError> {
    let ctx = ExecContext::new(opts.data_dir.clone(), opts.threads);
    let mut measured = 0;
    let mut used = HashSet::new();
    let mut out = JobCosts {
        seconds: Vec::with_capacity(jobs.len()),
        gflop: Vec::with_capacity(jobs.len()),
        floor: Vec::with_capacity(jobs.len()),
        ..JobCosts::default()
    };
    let peaks = calibration.peaks();
    for spec in jobs {
        if let SystemSpec::Noop { sleep_ms, .. } = &spec.system {
            out.seconds.push(Cost { steps: *sleep_ms as f64 / 1000.0, ..Cost::default() });
            out.gflop.push(Cost::default());
            out.floor.push(Cost::default());
            continue;
        }
        if dha_proto::memory::estimate(spec, None).bytes > opts.max_memory {
            return Err(CostError::TooLarge {
                job: describe(spec),
                why: dha_proto::memory::too_large(
                    spec,
                    &format!("more than this machine may use ({})", dha_proto::memory::bytes(opts.max_memory)),
                    "estimate it on a larger machine",
                ),
            });
        }
        let config = run_config(spec, &ctx).map_err(|e| CostError::Job(e.message))?;
        let work_key = spec.config_hash();
        let speed_key = speed_key(spec, &config);
        used.insert(speed_key.clone());
        let (work, data_seconds) = match calibration.work(&work_key) {
            Some(known) if calibration.speed(&speed_key).is_some() => known,
            _ => {
                let loading = Instant::now();
                let data = load_dataset(&config.system, config.train.hyper.horizon).map_err(|error| {
                    CostError::Context { what: format!("the dataset of {}", describe(spec)), error }
                })?;
                let data_seconds = loading.elapsed().as_secs_f64();
                let work = workload(&config, &data)?;
                calibration.record_work(&work_key, &work, data_seconds);
                if calibration.speed(&speed_key).is_none() {
                    progress(&describe(spec));
                    let s = measure(&config, &data, opts.calibration_seconds)
                        .map_err(|error| CostError::Context { what: format!("measuring {}", describe(spec)), error })?;
                    calibration.record_speed(&speed_key, s);
                    measured += 1;
                }
                (work, data_seconds)
            }
        };
        let speed = calibration.speed(&speed_key).expect("measured above when missing");
        out.seconds.push(predict(&work, &speed, data_seconds));
        out.gflop.push(work.gflop());
        out.floor.push(work.floor(peaks));
    }
    out.measured = measured;
    out.cached = used.len() - measured;
    Ok(out)
}

/// The cost of `sweep` under `opts`.
pub fn estimate(
    sweep: &Sweep,
    opts: &Options,
    calibration: &mut Calibration,
    progress: &mut dyn FnMut(&str),
) -> Result<SweepEstimate, CostError> {
    let start = Instant::now();
    let JobCosts { seconds: costs, gflop, floor, measured, cached } =
        job_costs(&sweep.jobs, opts, calibration, progress)?;
    let per_job: Vec<f64> = costs.iter().map(Cost::total).collect();
    let slow = slowdown(opts);
    let total_slots = opts.workers * opts.slots;
    let mut cases: Vec<(BTreeMap<String, Value>, Vec<usize>)> = Vec::new();
    for (i, spec) in sweep.jobs.iter().enumerate() {
        let params = varied_values(spec, &sweep.varied);
        match cases.iter_mut().find(|(p, _)| *p == params) {
            Some((_, members)) => members.push(i),
            None => cases.push((params, vec![i])),
        }
    }
    let cases = cases
        .into_iter()
        .map(|(params, members)| {
            let n = members.len();
            let mean = |of: &[Cost]| {
                let mut m = Cost::default();
                for &i in &members {
                    m.data += of[i].data / n as f64;
                    m.steps += of[i].steps / n as f64;
                    m.validation += of[i].validation / n as f64;
                    m.test += of[i].test / n as f64;
                }
                m
            };
            let (parts, job_gflop, job_floor) = (mean(&costs), mean(&gflop), mean(&floor));
            let seconds: Vec<f64> = members.iter().map(|&i| per_job[i]).collect();
            CaseEstimate {
                params,
                jobs: n,
                job_seconds: parts.total(),
                parts,
                job_gflop,
                job_floor,
                cpu_hours: cpu_hours(&seconds, opts.threads),
                wall_seconds: schedule(&seconds, total_slots) * slow,
            }
        })
        .collect();
    let pruned = sweep.search.as_ref().and_then(|plan| {
        let prune = plan.prune.as_ref()?;
        let mut size: BTreeMap<u32, usize> = BTreeMap::new();
        for t in &plan.of_job {
            *size.entry(t.bracket).or_default() += 1;
        }
        let mut position: BTreeMap<u32, usize> = BTreeMap::new();
        // One simulation per bracket size and budget, however many jobs share them.
        let mut shares: BTreeMap<(usize, Vec<u32>, u32), Vec<f64>> = BTreeMap::new();
        let expected: Vec<f64> = sweep
            .jobs
            .iter()
            .zip(&plan.of_job)
            .zip(&costs)
            .map(|((spec, t), cost)| {
                let p = position.entry(t.bracket).or_default();
                let rungs = prune.rungs(&spec.training);
                let total = dha_proto::search::total_checks(&spec.training);
                let n = size[&t.bracket];
                let share = shares
                    .entry((n, rungs.clone(), total))
                    .or_insert_with(|| dha_proto::search::expected_share(prune, n, &rungs, total, 200))[*p];
                *p += 1;
                cost.data + cost.test + (cost.steps + cost.validation) * share
            })
            .collect();
        let hours = cpu_hours(&expected, opts.threads);
        let full = cpu_hours(&per_job, opts.threads);
        Some(PrunedEstimate {
            rule: prune.kind.as_str().to_owned(),
            cpu_hours: hours,
            wall_seconds: schedule(&expected, total_slots) * slow,
            share: if full > 0.0 { hours / full } else { 1.0 },
        })
    });
    Ok(SweepEstimate {
        pruned,
        sweep: sweep.name.clone(),
        jobs: sweep.jobs.len(),
        cpu_hours: cpu_hours(&per_job, opts.threads),
        wall_seconds: schedule(&per_job, total_slots) * slow,
        gflop: gflop.iter().map(Cost::total).sum(),
        floor_cpu_hours: floor.iter().map(Cost::total).sum::<f64>() / 3600.0,
        peaks: calibration.peaks(),
        workers: opts.workers,
        slots: opts.slots,
        threads: opts.threads,
        cores: opts.cores,
        machine: calibration.machine.clone(),
        measured,
        cached,
        estimate_seconds: start.elapsed().as_secs_f64(),
        cases,
        per_job,
    })
}

/// CPU-hours of jobs of these seconds on `threads` threads each.
fn cpu_hours(seconds: &[f64], threads: usize) -> f64 {
    seconds.iter().sum::<f64>() * threads as f64 / 3600.0
}

/// How much slower each job runs when the slots' threads outnumber the cores.
fn slowdown(opts: &Options) -> f64 {
    let threads = (opts.workers * opts.slots * opts.threads) as f64;
    (threads / opts.cores.max(1) as f64).max(1.0)
}

/// The finishing time of jobs of these durations taken in order by the first free of `slots`
/// slots (the coordinator leases the oldest queued job to whichever worker asks first).
pub fn schedule(seconds: &[f64], slots: usize) -> f64 {
    // Min-heap of the slots' free times, in integer microseconds for a total order.
    let mut free: BinaryHeap<std::cmp::Reverse<u64>> = (0..slots.max(1)).map(|_| std::cmp::Reverse(0)).collect();
    let mut end = 0;
    for &s in seconds {
        let std::cmp::Reverse(at) = free.pop().expect("at least one slot");
        let done = at + (s * 1e6).round() as u64;
        end = end.max(done);
        free.push(std::cmp::Reverse(done));
    }
    end as f64 / 1e6
}

/// What determines a job's speed (not its data or budget): model, sizes, batch, horizons,
/// precision, threads.
fn speed_key(spec: &JobSpec, config: &dha_koopman::RunConfig) -> String {
    let t = &config.train.hyper;
    format!(
        "{}|{}|{:?}|{:?}|batch {}|h {} {} {}|{:?}{}|threads {}",
        spec.system_kind(),
        spec.group().unwrap_or("-"),
        config.model,
        spec.model.activation,
        t.batch_size,
        t.horizon,
        t.eval_horizon,
        t.test_horizon,
        t.precision,
        // A key of old caches stays valid: f32 validation adds nothing to it.
        if t.validation_precision == dha_koopman::Precision::Bf16 { "|validation bf16" } else { "" },
        config.train.threads
    )
}

/// `dae on C10, state 50, latent 150, bf16`.
fn describe(spec: &JobSpec) -> String {
    let kind =
        serde_json::to_value(spec.model.kind).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default();
    let precision = serde_json::to_value(spec.training.precision)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default();
    let validation =
        if spec.training.validation_precision == dha_koopman::Precision::Bf16 { ", bf16 validation" } else { "" };
    format!("{kind} on {} {} ({precision}{validation})", spec.system_kind(), spec.group().unwrap_or(""))
}

/// The values of `paths` (`system.group`, ...) in `spec`'s JSON form; a field the spec leaves
/// out reads as what it means (`training.precision`: `f32`), as the database's columns do.
fn varied_values(spec: &JobSpec, paths: &[String]) -> BTreeMap<String, Value> {
    let json = serde_json::to_value(spec).unwrap_or(Value::Null);
    paths
        .iter()
        .map(|p| {
            let pointer = format!("/{}", p.replace('.', "/"));
            let default =
                || dha_proto::params::lookup(p).and_then(|param| param.default).map_or(Value::Null, Value::from);
            (p.clone(), json.pointer(&pointer).cloned().unwrap_or_else(default))
        })
        .collect()
}

/// `1.2 s`, `14 min`, `3.4 h`.
pub fn duration(seconds: f64) -> String {
    if seconds < 90.0 {
        format!("{seconds:.0} s")
    } else if seconds < 90.0 * 60.0 {
        format!("{:.0} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

impl SweepEstimate {
    /// `floor: 32.9 CPU-hours with every product at this core's register-only peak (f32 289,
    /// bf16 578 GFLOP/s); the estimate is 1.61x it`.
    pub fn floor_line(&self) -> String {
        let (f32_peak, bf16_peak) = self.peaks;
        format!(
            "floor: {:.2} CPU-hours with every product at this core's register-only peak (f32 {f32_peak:.0}, bf16 {bf16_peak:.0} GFLOP/s); the estimate is {:.2}x it",
            self.floor_cpu_hours,
            if self.floor_cpu_hours > 0.0 { self.cpu_hours / self.floor_cpu_hours } else { f64::NAN }
        )
    }

    /// `estimate: 12 jobs, 0.07 CPU-hours, about 3 min on 2 workers x 1 slot (the full epoch
    /// budgets; early stopping ends some jobs sooner)`.
    pub fn summary(&self) -> String {
        let mut line = format!(
            "estimate: {} jobs, {:.2} CPU-hours, about {} on {} worker{} x {} slot{} of this machine ({}; the full epoch budgets, early stopping ends some jobs sooner)",
            self.jobs,
            self.cpu_hours,
            duration(self.wall_seconds),
            self.workers,
            if self.workers == 1 { "" } else { "s" },
            self.slots,
            if self.slots == 1 { "" } else { "s" },
            self.machine,
        );
        if let Some(p) = &self.pruned {
            line.push_str(&format!(
                "\npruned search ({}): expected {:.2} CPU-hours ({:.0}% of the full budgets), about {}; at most the {:.2} above, if no trial is stopped",
                p.rule,
                p.cpu_hours,
                100.0 * p.share,
                duration(p.wall_seconds),
                self.cpu_hours
            ));
        }
        line
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_are_taken_in_order_by_the_first_free_slot() {
        assert_eq!(schedule(&[], 2), 0.0);
        assert_eq!(schedule(&[3.0, 1.0, 1.0, 1.0], 2), 3.0);
        assert_eq!(schedule(&[1.0, 1.0, 1.0], 1), 3.0);
        assert_eq!(schedule(&[1.0, 3.0, 2.0], 2), 3.0);
        assert_eq!(schedule(&[2.0, 2.0, 2.0], 2), 4.0);
    }

    #[test]
    fn oversubscribed_slots_run_slower() {
        let opts = |workers, slots, threads| Options {
            workers,
            slots,
            threads,
            cores: 2,
            data_dir: PathBuf::new(),
            calibration_seconds: 1.0,
            max_memory: 1 << 30,
        };
        assert_eq!(slowdown(&opts(2, 1, 1)), 1.0);
        assert_eq!(slowdown(&opts(1, 1, 1)), 1.0);
        assert_eq!(slowdown(&opts(2, 2, 1)), 2.0);
        assert_eq!(slowdown(&opts(1, 2, 2)), 2.0);
    }
}
