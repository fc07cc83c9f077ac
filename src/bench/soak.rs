//! `dha bench soak`: the orchestrator under churn. A `dha coordinator` process and many
//! `dha worker` processes on loopback run a sweep of no-op jobs with metric points while
//! workers are killed (SIGKILL) and restarted at random and the coordinator is killed and
//! restarted once; at the end every job must be done exactly once with every metric point of
//! its result's attempt stored. Then the database is filled with queued jobs up to
//! `--status-jobs` and `dha status` is timed against it. Reports the coordinator's resident
//! memory at the start and the end.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use dha_coordinator::Client;
use dha_coordinator::local::free_port;
use dha_db::{AttemptOutcome, Db, JobFilter, JobStatus};
use dha_proto::Keys;
use dha_proto::net::{Mode, NetSettings};
use tokio::process::{Child, Command};

use crate::cli::out::outln;

#[derive(Debug, Args)]
pub struct SoakArgs {
    /// No-op jobs in the sweep
    #[arg(long, value_name = "N", default_value_t = 5000)]
    pub jobs: u64,
    /// Worker processes
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub workers: usize,
    /// Slots per worker
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub slots: usize,
    /// How long faults are injected, in seconds; the jobs' length is chosen so that the sweep
    /// takes about this long on all slots
    #[arg(long, value_name = "SECS", default_value_t = 300)]
    pub seconds: u64,
    /// Mean time between two worker kills (each kill -9 is followed by a restart), in seconds
    #[arg(long, value_name = "SECS", default_value_t = 3.0)]
    pub fault_every: f64,
    /// Metric points each job streams
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub points: u64,
    /// Jobs checkpoint their progress every this many metric points (their spec's
    /// `training.checkpoint_every`; workers with `--checkpoint-secs 0`), so a killed worker's
    /// jobs resume where they were; 0: no checkpoints, a lost attempt's work is redone
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub checkpoint_every: u32,
    /// After the soak, fill the database with queued jobs up to this many and time `dha status`
    #[arg(long, value_name = "N", default_value_t = 100_000)]
    pub status_jobs: u64,
    /// Print one JSON object instead of lines
    #[arg(long)]
    pub json: bool,
}

/// A child `dha` process with its log file.
struct Proc {
    child: Child,
    id: String,
}

impl Proc {
    fn pid(&self) -> Option<u32> {
        self.child.id()
    }
}

struct Soak<'a> {
    a: &'a SoakArgs,
    exe: PathBuf,
    dir: PathBuf,
    endpoint: String,
    namespace: String,
    next_worker: usize,
}

impl Soak<'_> {
    fn spawn(&self, id: &str, args: &[String]) -> anyhow::Result<Proc> {
        let log = std::fs::OpenOptions::new().create(true).append(true).open(self.dir.join(format!("{id}.log")))?;
        let child = Command::new(&self.exe)
            .args(args)
            .args(["--namespace", &self.namespace])
            .env("RUST_LOG", "warn,zenoh=error")
            .env_remove("DHA_USER")
            .env_remove("DHA_PASSWORD")
            .env_remove("DHA_CONNECT")
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("cannot start {id}"))?;
        Ok(Proc { child, id: id.to_owned() })
    }

    fn coordinator(&self) -> anyhow::Result<Proc> {
        let db = self.dir.join("soak.db").display().to_string();
        let args: Vec<String> =
            ["coordinator", "--db", &db, "--listen", &self.endpoint, "--lease-secs", "10", "--grace-secs", "2"]
                .map(String::from)
                .into();
        self.spawn("coordinator", &args)
    }

    fn worker(&mut self) -> anyhow::Result<Proc> {
        self.next_worker += 1;
        let id = format!("soak-w{}", self.next_worker);
        let spool = self.dir.join("spool").display().to_string();
        let args: Vec<String> = [
            "worker",
            "--connect",
            &self.endpoint,
            "--worker-id",
            &id,
            "--slots",
            &self.a.slots.to_string(),
            "--spool",
            &spool,
            "--metric-flush-ms",
            "100",
            "--checkpoint-secs",
            "0",
        ]
        .map(String::from)
        .into();
        self.spawn(&id, &args)
    }

    async fn client(&self, timeout: Duration) -> anyhow::Result<Client> {
        let mut net = NetSettings::new(Mode::Client);
        net.connect = vec![self.endpoint.clone()];
        net.connect_timeout_ms = Some(timeout.as_millis() as u64);
        let mut client = Client::connect(net, Keys::new(&self.namespace)?, None).await?;
        client.timeout = timeout;
        Ok(client)
    }
}

/// Resident memory of a process in KiB (Linux), from /proc.
fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// xorshift64*: the faults' schedule (its state must not be zero).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn sweep(name: &str, jobs: u64, sleep_ms: u64, points: u64, checkpoint_every: u32) -> String {
    let seeds: Vec<String> = (0..jobs).map(|s| s.to_string()).collect();
    let training = if checkpoint_every > 0 {
        format!("training = {{ checkpoint_every = {checkpoint_every} }}\n")
    } else {
        String::new()
    };
    // A job may be hit by several kills in a row; give it room before it counts as failed.
    format!(
        "name = \"{name}\"\nmax_attempts = 10\nseeds = [{}]\n[base]\nsystem = {{ kind = \"noop\", sleep_ms = {sleep_ms}, metric_points = {points} }}\n{training}",
        seeds.join(", ")
    )
}

/// What the soak ends with.
#[derive(Debug, Default)]
struct Figures {
    done: u64,
    lost: u64,
    duplicated: u64,
    points_missing: u64,
    worker_kills: u64,
    coordinator_restarts: u64,
    attempts: u64,
    /// Attempts that continued from a checkpoint.
    resumed: u64,
    /// Job time spent, in slot-seconds: every point each attempt computed (not the ones it
    /// took from a checkpoint), and what the jobs need without faults.
    work_seconds: f64,
    needed_seconds: f64,
    rss_start_kib: u64,
    rss_end_kib: u64,
    soak_seconds: f64,
    status_jobs: u64,
    status_query_ms: f64,
    status_command_ms: f64,
}

pub async fn soak(a: &SoakArgs) -> anyhow::Result<()> {
    if a.jobs == 0 || a.workers == 0 || a.slots == 0 || a.fault_every <= 0.0 {
        bail!("--jobs, --workers, --slots and --fault-every must be positive");
    }
    let dir = tempfile::tempdir()?;
    let mut s = Soak {
        a,
        exe: std::env::current_exe().context("cannot find the dha executable")?,
        dir: dir.path().to_owned(),
        endpoint: format!("tcp/127.0.0.1:{}", free_port().context("no free loopback port")?),
        namespace: format!("soak-{}", std::process::id()),
        next_worker: 0,
    };
    let result = run(&mut s).await;
    if result.is_err() {
        // Keep the logs of a failed soak.
        let kept = dir.keep();
        eprintln!("the soak's logs and database are kept in {}", kept.display());
    }
    let f = result?;
    report(a, &f)?;
    if f.lost > 0 || f.duplicated > 0 || f.points_missing > 0 {
        bail!("{} jobs lost, {} duplicated, {} metric points missing", f.lost, f.duplicated, f.points_missing);
    }
    Ok(())
}

async fn run(s: &mut Soak<'_>) -> anyhow::Result<Figures> {
    let a = s.a;
    let mut f = Figures::default();
    let mut coordinator = s.coordinator()?;
    let client = s.client(Duration::from_secs(120)).await?;
    client.status(None).await.context("the coordinator does not answer")?;
    let mut workers: Vec<Proc> = Vec::new();
    for _ in 0..a.workers {
        workers.push(s.worker()?);
    }
    let slots_total = (a.workers * a.slots) as u64;
    let sleep_ms = (slots_total * a.seconds * 1000 / a.jobs).max(1);
    client
        .submit("soak.toml", &sweep("soak", a.jobs, sleep_ms, a.points, a.checkpoint_every))
        .await
        .context("submit")?;
    let point_seconds = sleep_ms as f64 / 1000.0 / a.points.max(1) as f64;
    let start = Instant::now();
    tokio::time::sleep(Duration::from_secs(2)).await;
    f.rss_start_kib = coordinator.pid().and_then(rss_kib).unwrap_or(0);
    // Seeded from the wall clock, so every soak injects its own schedule of faults.
    let clock = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let mut rng = Rng((clock ^ 0x9e37_79b9_7f4a_7c15) | 1);
    let fault_phase = Duration::from_secs(a.seconds);
    let mut restarted_coordinator = false;
    // Faults on a schedule (not after the previous one's work), so they come every
    // `--fault-every` seconds on average however long a restart takes.
    let mut next_fault = tokio::time::Instant::now();
    while start.elapsed() < fault_phase {
        next_fault += Duration::from_secs_f64(a.fault_every * (0.5 + rng.unit()));
        tokio::time::sleep_until(next_fault).await;
        if !restarted_coordinator && start.elapsed() >= fault_phase / 2 {
            restarted_coordinator = true;
            coordinator.child.start_kill()?;
            let _ = coordinator.child.wait().await;
            tokio::time::sleep(Duration::from_secs(1)).await;
            coordinator = s.coordinator()?;
            f.coordinator_restarts += 1;
            continue;
        }
        let victim = (rng.next() % workers.len() as u64) as usize;
        let mut old = std::mem::replace(&mut workers[victim], s.worker()?);
        old.child.start_kill()?;
        let _ = old.child.wait().await;
        f.worker_kills += 1;
        let counts = client.status(Some("soak")).await;
        if counts.as_ref().is_ok_and(|st| st.sweeps.first().is_some_and(|sw| sw.counts.finished())) {
            break;
        }
    }
    // Let the sweep finish without faults.
    let deadline = Instant::now() + Duration::from_secs(a.seconds.max(60) * 2);
    loop {
        let st = client.status(Some("soak")).await.context("status")?;
        if st.sweeps.first().is_some_and(|sw| sw.counts.finished()) {
            break;
        }
        if Instant::now() > deadline {
            bail!("the soak's sweep did not finish: {:?}", st.sweeps.first().map(|s| &s.counts));
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    f.soak_seconds = start.elapsed().as_secs_f64();
    f.rss_end_kib = coordinator.pid().and_then(rss_kib).unwrap_or(0);
    for w in &mut workers {
        if let Some(pid) = w.pid() {
            let _ = std::process::Command::new("kill").args(["-TERM", &pid.to_string()]).status();
        }
    }
    for w in &mut workers {
        if tokio::time::timeout(Duration::from_secs(15), w.child.wait()).await.is_err() {
            tracing::warn!(worker = %w.id, "did not stop on SIGTERM; killed");
            let _ = w.child.start_kill();
        }
    }
    check(&s.dir.join("soak.db"), a, point_seconds, &mut f).await?;
    status_latency(s, &client, &mut f).await?;
    client.close().await;
    if let Some(pid) = coordinator.pid() {
        let _ = std::process::Command::new("kill").args(["-TERM", &pid.to_string()]).status();
    }
    let _ = tokio::time::timeout(Duration::from_secs(20), coordinator.child.wait()).await;
    Ok(f)
}

/// Counts from the database: jobs done, lost, done more than once, metric points missing.
async fn check(db: &Path, a: &SoakArgs, point_seconds: f64, f: &mut Figures) -> anyhow::Result<()> {
    let r = Db::open(db).await?;
    let jobs = r.jobs(&JobFilter { sweep: Some("soak".into()), ..JobFilter::default() }).await?;
    let attempts = r.attempts().await?;
    let metrics: std::collections::HashMap<(i64, i64), i64> =
        r.metric_counts().await?.into_iter().map(|m| ((m.job_id, m.attempt), m.points)).collect();
    let mut done_attempts: std::collections::HashMap<i64, u64> = std::collections::HashMap::new();
    for at in &attempts {
        if at.outcome == Some(AttemptOutcome::Done) {
            *done_attempts.entry(at.job_id).or_default() += 1;
        }
    }
    f.attempts = attempts.len() as u64;
    // An attempt computed the points it streamed but those it had from a checkpoint (it emits
    // them again at once). Points a killed worker had not flushed yet are not counted.
    let mut computed = 0;
    for at in &attempts {
        let streamed = metrics.get(&(at.job_id, at.attempt)).copied().unwrap_or(0);
        let taken = at.resumed.map_or(0, |r| r.epoch);
        computed += (streamed - taken).max(0) as u64;
        f.resumed += u64::from(at.resumed.is_some());
    }
    f.work_seconds = computed as f64 * point_seconds;
    f.needed_seconds = (a.jobs * a.points) as f64 * point_seconds;
    for j in &jobs {
        match (&j.status, j.result_attempt) {
            (JobStatus::Done, Some(attempt)) => {
                f.done += 1;
                let stored = metrics.get(&(j.id, attempt)).copied().unwrap_or(0) as u64;
                f.points_missing += a.points.saturating_sub(stored);
            }
            _ => f.lost += 1,
        }
        f.duplicated += done_attempts.get(&j.id).copied().unwrap_or(0).saturating_sub(1);
    }
    f.lost += a.jobs.saturating_sub(jobs.len() as u64);
    r.close().await;
    Ok(())
}

/// Fills the database with queued jobs up to `--status-jobs`, then times the status query
/// (in this process) and the `dha status` command (a process, as a user runs it): medians.
async fn status_latency(s: &Soak<'_>, client: &Client, f: &mut Figures) -> anyhow::Result<()> {
    let a = s.a;
    let extra = a.status_jobs.saturating_sub(a.jobs);
    if extra > 0 {
        client.submit("filler.toml", &sweep("filler", extra, 0, 0, 0)).await.context("submit the filler jobs")?;
    }
    let total = client.status(None).await?.sweeps.iter().map(|sw| sw.counts.total()).sum::<u64>();
    f.status_jobs = total;
    let median = super::median;
    let mut query = Vec::new();
    for _ in 0..11 {
        let t = Instant::now();
        client.status(None).await?;
        query.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    f.status_query_ms = median(query);
    let mut command = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let out = Command::new(&s.exe)
            .args(["status", "--connect", &s.endpoint, "--namespace", &s.namespace])
            .env("RUST_LOG", "off")
            .stdin(Stdio::null())
            .output()
            .await?;
        if !out.status.success() {
            bail!("dha status failed: {}", String::from_utf8_lossy(&out.stderr));
        }
        command.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    f.status_command_ms = median(command);
    Ok(())
}

fn report(a: &SoakArgs, f: &Figures) -> anyhow::Result<()> {
    let growth = if f.rss_start_kib > 0 { f.rss_end_kib as f64 / f.rss_start_kib as f64 - 1.0 } else { 0.0 };
    let wasted = (f.work_seconds - f.needed_seconds).max(0.0);
    let per_kill = wasted / f.worker_kills.max(1) as f64;
    if a.json {
        outln!(
            "{}",
            serde_json::json!({"bench": "soak", "jobs": a.jobs, "workers": a.workers, "slots": a.slots,
                "metric_points": a.points, "fault_seconds": a.seconds, "soak_seconds": f.soak_seconds,
                "worker_kills": f.worker_kills, "coordinator_restarts": f.coordinator_restarts,
                "attempts": f.attempts, "done": f.done, "lost": f.lost, "duplicated": f.duplicated,
                "points_missing": f.points_missing, "rss_start_kib": f.rss_start_kib,
                "rss_end_kib": f.rss_end_kib, "rss_growth": growth, "status_jobs": f.status_jobs,
                "status_query_ms": f.status_query_ms, "status_command_ms": f.status_command_ms,
                "checkpoint_every": a.checkpoint_every, "resumed_attempts": f.resumed,
                "work_slot_seconds": f.work_seconds, "needed_slot_seconds": f.needed_seconds,
                "wasted_slot_seconds": wasted, "wasted_per_kill_seconds": per_kill})
        )?;
    } else {
        outln!(
            "soak: {} no-op jobs x {} metric points, {} workers x {} slots, {:.0} s: {} worker kills (kill -9, restarted), {} coordinator restart(s), {} attempts",
            a.jobs,
            a.points,
            a.workers,
            a.slots,
            f.soak_seconds,
            f.worker_kills,
            f.coordinator_restarts,
            f.attempts
        )?;
        outln!(
            "  done {}, lost {}, duplicated {}, metric points missing {}",
            f.done,
            f.lost,
            f.duplicated,
            f.points_missing
        )?;
        outln!(
            "  job time {:.0} slot-s for {:.0} slot-s of jobs: {:.0} slot-s wasted ({:.1}%, {:.2} s per worker kill); {} attempts resumed from a checkpoint ({})",
            f.work_seconds,
            f.needed_seconds,
            wasted,
            100.0 * wasted / f.needed_seconds.max(1e-9),
            per_kill,
            f.resumed,
            if a.checkpoint_every > 0 {
                format!("checkpoints every {} points", a.checkpoint_every)
            } else {
                "no checkpoints".to_owned()
            }
        )?;
        outln!(
            "  coordinator RSS {:.1} MiB at the start, {:.1} MiB at the end ({:+.1}%)",
            f.rss_start_kib as f64 / 1024.0,
            f.rss_end_kib as f64 / 1024.0,
            growth * 100.0
        )?;
        outln!(
            "  status with {} jobs in the database: {:.1} ms per query, {:.1} ms per `dha status` command (medians)",
            f.status_jobs,
            f.status_query_ms,
            f.status_command_ms
        )?;
    }
    Ok(())
}
