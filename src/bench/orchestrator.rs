//! `dha bench dispatch` and `dha bench ingest`: the orchestrator's throughput through real Zenoh
//! on loopback and the real SQLite writer.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use dha_coordinator::local::{LocalCluster, LocalConfig, WorkerCommand};
use dha_proto::net::{Mode, NetSettings};
use dha_proto::{HelloAck, Keys, LeaseGrant, LeaseRequest, MetricBatch, MetricPoint, WorkerHello, encode};
use zenoh::qos::CongestionControl;

use crate::cli::out::outln;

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
    /// Each job delivers a model of this many bytes (uploaded in pieces, stored in SQLite with
    /// its result); the paper's largest models are about 2.5 to 20 MB
    #[arg(long, value_name = "BYTES", default_value_t = 0)]
    pub model_bytes: u64,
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
    /// Meanwhile upload and deliver this many models (of --model-bytes each) from the same
    /// session, to see model traffic and metric ingest share the writer
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub models: u64,
    /// The size of each model of --models
    #[arg(long, value_name = "BYTES", default_value_t = 2_500_000)]
    pub model_bytes: u64,
    /// Print one JSON object instead of a line
    #[arg(long)]
    pub json: bool,
}

/// A coordinator on loopback with its database in `dir`.
async fn start(dir: &std::path::Path, namespace: &str) -> anyhow::Result<LocalCluster> {
    let config = LocalConfig {
        db: dir.join("bench.db"),
        namespace: namespace.to_owned(),
        lease: Duration::from_secs(60),
        grace: Duration::from_secs(10),
        uploads: Default::default(),
    };
    Ok(LocalCluster::start(&config).await?)
}

fn noop_sweep(name: &str, seeds: u64, metric_points: u64, model_bytes: u64) -> String {
    let seeds: Vec<String> = (0..seeds).map(|s| s.to_string()).collect();
    let model = if model_bytes > 0 { format!(", model_bytes = {model_bytes}") } else { String::new() };
    format!(
        "name = \"{name}\"\nseeds = [{}]\n[base]\nsystem = {{ kind = \"noop\", sleep_ms = 0, metric_points = {metric_points}{model} }}\n",
        seeds.join(", ")
    )
}

/// This process's resident memory and its peak, in bytes (Linux; zero elsewhere).
pub fn rss() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<u64>().ok())
            .map_or(0, |kb| kb * 1024)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

pub async fn dispatch(a: &DispatchArgs) -> anyhow::Result<()> {
    if a.jobs == 0 || a.workers == 0 {
        bail!("--jobs and --workers must be at least 1");
    }
    let dir = tempfile::tempdir()?;
    let namespace = format!("bench-{}", std::process::id());
    let cluster = start(dir.path(), &namespace).await?;
    let coordinator = cluster.coordinator();
    let spool = dir.path().join("spool").display().to_string();
    let worker = WorkerCommand {
        program: std::env::current_exe().context("cannot find the dha executable")?,
        args: vec!["worker".to_owned(), "--slots".to_owned(), a.slots.to_string(), "--spool".to_owned(), spool],
        log: "error".to_owned(),
    };
    // No-op jobs sleep: many slots per core are the point here, not oversubscription.
    let mut workers = cluster.spawn_workers(a.workers, &worker)?;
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
    let source = noop_sweep("bench-dispatch", a.jobs, 0, a.model_bytes);
    let rss_before = rss().0;
    let mut rss_max = rss_before;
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
        rss_max = rss_max.max(rss().0);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let elapsed = start.elapsed().as_secs_f64();
    let counts = coordinator.reader().table_counts().await?;
    let store = coordinator.reader().model_store().await?;
    let rss_end = rss().0;
    if a.model_bytes > 0 && store.results_with_model != a.jobs {
        bail!("{} of {} results have their model", store.results_with_model, a.jobs);
    }
    workers.stop(Duration::from_secs(10)).await;
    cluster.shutdown().await;
    let rate = a.jobs as f64 / elapsed;
    let mib = |b: u64| b as f64 / f64::from(1 << 20);
    let model_rate = (store.bytes as f64 / f64::from(1 << 20)) / elapsed;
    if a.json {
        outln!(
            "{}",
            serde_json::json!({"bench": "dispatch", "jobs": a.jobs, "workers": a.workers,
                "slots": a.slots, "seconds": elapsed, "jobs_per_second": rate,
                "submit_seconds": submitted.as_secs_f64(), "results": counts.results,
                "model_bytes": a.model_bytes, "models_stored": store.models, "model_store_bytes": store.bytes,
                "model_mib_per_second": model_rate,
                "coordinator_rss_mib": {"before": mib(rss_before), "max": mib(rss_max), "end": mib(rss_end)}})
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
        if a.model_bytes > 0 {
            outln!(
                "  models: {} of {} bytes stored, {:.1} MiB in all = {model_rate:.1} MiB/s; coordinator RSS {:.1} MiB before, {:.1} MiB at most, {:.1} MiB at the end",
                store.models,
                a.model_bytes,
                mib(store.bytes),
                mib(rss_before),
                mib(rss_max),
                mib(rss_end)
            )?;
        }
    }
    Ok(())
}

/// Uploads and delivers a stand-in model for each lease, as a worker does; returns how many were
/// committed and the seconds it took.
async fn upload_models(
    session: &zenoh::Session,
    keys: &Keys,
    worker_id: &str,
    leases: Vec<dha_proto::Lease>,
    bytes: usize,
    chunk: u64,
) -> anyhow::Result<(u64, f64)> {
    use dha_proto::{BlobRef, Delivery, DeliveryAck, Outcome, UploadAck, UploadChunk};
    let start = Instant::now();
    let mut done = 0;
    for lease in leases {
        let job = dha_exec::execute::provenance(&lease.spec);
        let file = dha_koopman::artifact::save_noop(job, env!("CARGO_PKG_VERSION"), bytes, lease.spec.seed)?;
        let reference = BlobRef { sha256: dha_koopman::artifact::sha256_hex(&file), size: file.len() as u64 };
        let mut from = 0;
        loop {
            let piece = UploadChunk::of(
                (worker_id, lease.job_id, lease.attempt),
                (dha_proto::BlobKind::Model, &reference),
                &file,
                from,
                chunk,
            );
            let ack: UploadAck =
                dha_worker::rpc::request(session, &keys.upload(), &piece, Duration::from_secs(10)).await?;
            if ack.complete {
                break;
            }
            from = ack.received;
        }
        let result =
            dha_exec::execute::execute(&lease.spec, &dha_exec::execute::ExecContext::new(".".into(), 1), &mut |_| {})
                .map_err(|f| anyhow::anyhow!("{}", f.message))?
                .result;
        let delivery = Delivery {
            worker_id: worker_id.to_owned(),
            job_id: lease.job_id,
            attempt: lease.attempt,
            outcome: Outcome::Done { result, model: Some(reference) },
            metric_count: 0,
            metrics: None,
            provenance: None,
        };
        let ack: DeliveryAck =
            dha_worker::rpc::request(session, &keys.deliver(), &delivery, Duration::from_secs(10)).await?;
        if ack != DeliveryAck::Committed {
            bail!("a model delivery was answered {ack:?}");
        }
        done += 1;
    }
    Ok((done, start.elapsed().as_secs_f64()))
}

pub async fn ingest(a: &IngestArgs) -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let namespace = format!("bench-{}", std::process::id());
    let keys = Keys::new(&namespace)?;
    let cluster = start(dir.path(), &namespace).await?;
    let coordinator = cluster.coordinator();
    coordinator
        .submit("bench-ingest.toml", &noop_sweep("bench-ingest", 1, a.points, 0))
        .await
        .map_err(|e| anyhow::anyhow!("{}", e.message))?;
    if a.models > 0 {
        coordinator
            .submit("bench-ingest-models.toml", &noop_sweep("bench-ingest-models", a.models, 0, a.model_bytes))
            .await
            .map_err(|e| anyhow::anyhow!("{}", e.message))?;
    }
    // A stand-in worker in this process: hello, lease the job, publish its points.
    let mut settings = NetSettings::new(Mode::Client);
    settings.connect = vec![cluster.endpoint().to_owned()];
    let config = dha_zenoh::config(&settings, &keys, None)?;
    let session = zenoh::open(config).await.map_err(anyhow::Error::from_boxed)?;
    let worker_id = "bench-worker".to_owned();
    let hello = WorkerHello {
        worker_id: worker_id.clone(),
        host: "bench".into(),
        pid: std::process::id(),
        slots: 1,
        release: env!("CARGO_PKG_VERSION").into(),
        capabilities: dha_proto::Capabilities {
            cores: 1,
            threads_per_job: 1,
            f32_isa: dha_koopman::nn::f32_isa().into(),
            bf16: None,
            max_memory: 1 << 40,
            datasets: Vec::new(),
        },
    };
    let ack: HelloAck = dha_worker::rpc::request(&session, &keys.hello(), &hello, Duration::from_secs(10)).await?;
    let grant: LeaseGrant = dha_worker::rpc::request(
        &session,
        &keys.lease(),
        &LeaseRequest { worker_id: worker_id.clone(), max_jobs: 1 + a.models as u32 },
        Duration::from_secs(10),
    )
    .await?;
    let lease = grant.leases.iter().find(|l| l.sweep == "bench-ingest").context("no job leased")?.clone();
    let model_leases: Vec<dha_proto::Lease> =
        grant.leases.iter().filter(|l| l.sweep != "bench-ingest").cloned().collect();
    // The model traffic, from the same session, while the points are published.
    let uploads = {
        let (session, keys, worker_id) = (session.clone(), keys.clone(), worker_id.clone());
        let bytes = a.model_bytes as usize;
        tokio::spawn(
            async move { upload_models(&session, &keys, &worker_id, model_leases, bytes, ack.chunk_bytes).await },
        )
    };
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
    let (models_done, model_seconds) = uploads.await.context("the upload task")??;
    drop(publisher);
    let _ = session.close().await;
    let store = coordinator.reader().model_store().await?;
    cluster.shutdown().await;
    let rate = stored as f64 / elapsed;
    let lost = a.points.saturating_sub(stored);
    let model_rate = store.bytes as f64 / f64::from(1 << 20) / model_seconds.max(1e-9);
    if a.json {
        outln!(
            "{}",
            serde_json::json!({"bench": "ingest", "points": a.points, "stored": stored,
                "lost": lost, "batch": a.batch, "seconds": elapsed, "points_per_second": rate,
                "publish_seconds": published.as_secs_f64(), "models": models_done, "model_bytes": a.model_bytes,
                "models_stored": store.models, "model_seconds": model_seconds, "model_mib_per_second": model_rate})
        )?;
    } else {
        outln!(
            "ingest: {stored} of {} metric points stored in {elapsed:.3} s = {rate:.0} points/s ({} lost; batches of {}; published in {:.3} s)",
            a.points,
            lost,
            a.batch,
            published.as_secs_f64()
        )?;
        if a.models > 0 {
            outln!(
                "  meanwhile {models_done} models of {} bytes uploaded and committed in {model_seconds:.3} s = {model_rate:.1} MiB/s ({} stored)",
                a.model_bytes,
                store.models
            )?;
        }
    }
    if store.models != a.models {
        bail!("{} of {} models were stored", store.models, a.models);
    }
    if lost > 0 {
        bail!("{lost} metric points were lost");
    }
    Ok(())
}
