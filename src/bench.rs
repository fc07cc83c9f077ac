//! `dha bench`: throughput of the orchestrator through real Zenoh on loopback and the real
//! SQLite writer. Benchmarks, not tests: each prints one line (or one JSON object).

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use dha_coordinator::{Coordinator, CoordinatorConfig};
use dha_proto::net::{Mode, NetSettings};
use dha_proto::{HelloAck, Keys, LeaseGrant, LeaseRequest, MetricBatch, MetricPoint, WorkerHello, encode};
use zenoh::qos::CongestionControl;

use crate::orchestrate::{init_tracing, runtime};
use crate::out::outln;
use crate::run_cmd::{Workers, free_port};

/// Measure the orchestrator's throughput on this machine
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// No-op jobs leased, run and delivered per second, with worker processes on loopback
    Dispatch(DispatchArgs),
    /// Metric points ingested per second (published over Zenoh, stored in SQLite), checked by
    /// a count at the end
    Ingest(IngestArgs),
    /// One training step of DAE and eDAE at the paper's sizes, against this machine's f32
    /// matrix-product rate
    Train(crate::bench_train::TrainBenchArgs),
    /// Worker processes killed and restarted at random (and the coordinator once) during a
    /// sweep of no-op jobs with metric points: jobs lost, duplicated, points missing, the
    /// coordinator's memory, and `dha status` latency with many jobs in the database
    Soak(crate::bench_soak::SoakArgs),
    /// The dashboard's answers (sweeps page, job page, sweep page) on a database of 100,000
    /// jobs and 10 million metric points: median and p95 over repeated requests
    Dashboard(crate::bench_dashboard::DashboardBenchArgs),
}

#[derive(Debug, Args)]
pub struct DispatchArgs {
    /// No-op jobs to run
    #[arg(long, value_name = "N", default_value_t = 5000)]
    pub jobs: u64,
    /// Worker processes
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub workers: usize,
    /// Slots per worker (jobs leased at once)
    #[arg(long, value_name = "N", default_value_t = 32)]
    pub slots: usize,
    /// Print one JSON object instead of a line
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct IngestArgs {
    /// Metric points to publish
    #[arg(long, value_name = "N", default_value_t = 1_000_000)]
    pub points: u64,
    /// Points per published batch
    #[arg(long, value_name = "N", default_value_t = 1000)]
    pub batch: usize,
    /// Print one JSON object instead of a line
    #[arg(long)]
    pub json: bool,
}

pub fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    init_tracing("warn");
    match &args.what {
        BenchWhat::Dispatch(a) => runtime(4)?.block_on(dispatch(a)),
        BenchWhat::Ingest(a) => runtime(4)?.block_on(ingest(a)),
        BenchWhat::Train(a) => crate::bench_train::bench_train(a),
        BenchWhat::Soak(a) => runtime(4)?.block_on(crate::bench_soak::soak(a)),
        BenchWhat::Dashboard(a) => crate::bench_dashboard::bench_dashboard(a),
    }
}

async fn start(dir: &std::path::Path, namespace: &str) -> anyhow::Result<(Coordinator, String)> {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let mut net = NetSettings::new(Mode::Router);
    net.listen = vec![endpoint.clone()];
    let coordinator = Coordinator::start(CoordinatorConfig {
        db: dir.join("bench.db"),
        keys: Keys::new(namespace)?,
        net,
        zenoh_config: None,
        lease: Duration::from_secs(60),
        grace: Duration::from_secs(10),
        uploads: Default::default(),
    })
    .await?;
    Ok((coordinator, endpoint))
}

fn noop_sweep(name: &str, seeds: u64, metric_points: u64) -> String {
    let seeds: Vec<String> = (0..seeds).map(|s| s.to_string()).collect();
    format!(
        "name = \"{name}\"\nseeds = [{}]\n[base]\nsystem = {{ kind = \"noop\", sleep_ms = 0, metric_points = {metric_points} }}\n",
        seeds.join(", ")
    )
}

async fn dispatch(a: &DispatchArgs) -> anyhow::Result<()> {
    if a.jobs == 0 || a.workers == 0 {
        bail!("--jobs and --workers must be at least 1");
    }
    let dir = tempfile::tempdir()?;
    let namespace = format!("bench-{}", std::process::id());
    let (coordinator, endpoint) = start(dir.path(), &namespace).await?;
    let spool = dir.path().join("spool").display().to_string();
    let extra = vec!["--slots".to_owned(), a.slots.to_string(), "--spool".to_owned(), spool];
    // No-op jobs sleep: many slots per core are the point here, not oversubscription.
    let mut workers = Workers::spawn(a.workers, &endpoint, &namespace, &extra, "error")?;
    // Wait for every worker's hello, so process start-up is not measured.
    let ready = Instant::now();
    loop {
        let s = coordinator.reader().status(None).await?;
        if s.workers.iter().filter(|w| w.alive).count() >= a.workers {
            break;
        }
        if ready.elapsed() > Duration::from_secs(30) || workers.alive() < a.workers {
            bail!("the workers did not come up");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let source = noop_sweep("bench-dispatch", a.jobs, 0);
    let start = Instant::now();
    coordinator.submit("bench-dispatch.toml", &source).await.map_err(|e| anyhow::anyhow!("{}", e.message))?;
    let submitted = start.elapsed();
    loop {
        let s = coordinator.reader().status(Some("bench-dispatch")).await?;
        let c = &s.sweeps[0].counts;
        if c.done == a.jobs {
            break;
        }
        if c.failed > 0 || workers.alive() == 0 {
            bail!("benchmark jobs failed or the workers exited: {c:?}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let elapsed = start.elapsed().as_secs_f64();
    let counts = coordinator.reader().table_counts().await?;
    workers.stop(Duration::from_secs(10)).await;
    coordinator.shutdown().await;
    let rate = a.jobs as f64 / elapsed;
    if a.json {
        outln!(
            "{}",
            serde_json::json!({"bench": "dispatch", "jobs": a.jobs, "workers": a.workers,
                "slots": a.slots, "seconds": elapsed, "jobs_per_second": rate,
                "submit_seconds": submitted.as_secs_f64(), "results": counts.results})
        )?;
    } else {
        outln!(
            "dispatch: {} no-op jobs done in {elapsed:.3} s = {rate:.0} jobs/s ({} workers x {} slots; submit {:.3} s; {} results, {} attempts)",
            a.jobs,
            a.workers,
            a.slots,
            submitted.as_secs_f64(),
            counts.results,
            counts.attempts
        )?;
    }
    Ok(())
}

async fn ingest(a: &IngestArgs) -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let namespace = format!("bench-{}", std::process::id());
    let keys = Keys::new(&namespace)?;
    let (coordinator, endpoint) = start(dir.path(), &namespace).await?;
    coordinator
        .submit("bench-ingest.toml", &noop_sweep("bench-ingest", 1, a.points))
        .await
        .map_err(|e| anyhow::anyhow!("{}", e.message))?;
    // A stand-in worker in this process: hello, lease the job, publish its points.
    let mut settings = NetSettings::new(Mode::Client);
    settings.connect = vec![endpoint];
    let config = dha_zenoh::config(&settings, &keys, None)?;
    let session = zenoh::open(config).await.map_err(anyhow::Error::from_boxed)?;
    let worker_id = "bench-worker".to_owned();
    let hello = WorkerHello {
        worker_id: worker_id.clone(),
        host: "bench".into(),
        pid: std::process::id(),
        slots: 1,
        release: env!("CARGO_PKG_VERSION").into(),
    };
    let _: HelloAck = dha_worker::rpc::request(&session, &keys.hello(), &hello, Duration::from_secs(10)).await?;
    let grant: LeaseGrant = dha_worker::rpc::request(
        &session,
        &keys.lease(),
        &LeaseRequest { worker_id: worker_id.clone(), max_jobs: 1 },
        Duration::from_secs(10),
    )
    .await?;
    let lease = grant.leases.first().context("no job leased")?;
    let publisher = session
        .declare_publisher(keys.metrics(&worker_id))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(anyhow::Error::from_boxed)?;
    let batch = a.batch.max(1) as u64;
    let start = Instant::now();
    let mut step = 0;
    while step < a.points {
        let n = batch.min(a.points - step);
        let points: Vec<MetricPoint> =
            (step..step + n).map(|s| MetricPoint { step: s, name: "bench".into(), value: s as f64 }).collect();
        let msg = MetricBatch { worker_id: worker_id.clone(), job_id: lease.job_id, attempt: lease.attempt, points };
        publisher.put(encode(&msg)).await.map_err(anyhow::Error::from_boxed)?;
        step += n;
    }
    let published = start.elapsed();
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut stored;
    loop {
        stored = coordinator.reader().table_counts().await?.metrics as u64;
        if stored >= a.points || Instant::now() > deadline {
            break;
        }
        // Stop waiting once nothing arrives any more.
        tokio::time::sleep(Duration::from_millis(20)).await;
        let again = coordinator.reader().table_counts().await?.metrics as u64;
        if again == stored && start.elapsed() > published + Duration::from_secs(5) {
            stored = again;
            break;
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    drop(publisher);
    let _ = session.close().await;
    coordinator.shutdown().await;
    let rate = stored as f64 / elapsed;
    let lost = a.points.saturating_sub(stored);
    if a.json {
        outln!(
            "{}",
            serde_json::json!({"bench": "ingest", "points": a.points, "stored": stored,
                "lost": lost, "batch": a.batch, "seconds": elapsed, "points_per_second": rate,
                "publish_seconds": published.as_secs_f64()})
        )?;
    } else {
        outln!(
            "ingest: {stored} of {} metric points stored in {elapsed:.3} s = {rate:.0} points/s ({} lost; batches of {}; published in {:.3} s)",
            a.points,
            lost,
            a.batch,
            published.as_secs_f64()
        )?;
    }
    if lost > 0 {
        bail!("{lost} metric points were lost");
    }
    Ok(())
}
