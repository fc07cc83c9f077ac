//! `dha bench dashboard`: how fast the dashboard answers on a big results database. Builds the
//! database through the coordinator's own migrations, filled with bulk SQL in one transaction
//! (a benchmark fixture, not the way the coordinator writes), then times the API requests the
//! sweeps page and a job page make, over real HTTP on loopback.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use dha_dashboard::{Dashboard, DashboardConfig};
use serde_json::json;
use sqlx::sqlite::{SqliteConnectOptions, SqliteConnection, SqliteJournalMode, SqliteSynchronous};
use sqlx::{ConnectOptions, Connection};

use crate::cli::out::outln;
use crate::cli::runtime::runtime;

#[derive(Debug, Args)]
pub struct DashboardBenchArgs {
    /// Jobs in the database, in 10 sweeps
    #[arg(long, value_name = "N", default_value_t = 100_000)]
    pub jobs: u64,
    /// Metric points in the database (spread over the jobs that have an attempt)
    #[arg(long, value_name = "N", default_value_t = 10_000_000)]
    pub points: u64,
    /// Timed requests per endpoint
    #[arg(long, value_name = "N", default_value_t = 50)]
    pub repeats: usize,
    /// Build (or reuse, when it exists) the database at this path instead of a temporary one
    #[arg(long, value_name = "FILE")]
    pub db: Option<PathBuf>,
    /// Print one JSON object instead of lines
    #[arg(long)]
    pub json: bool,
}

const SWEEPS: u64 = 10;
const NAMES: [&str; 4] = ["train_loss", "train_prediction", "val_loss", "val_prediction"];

pub fn bench_dashboard(a: &DashboardBenchArgs) -> anyhow::Result<()> {
    if a.jobs < SWEEPS || a.repeats == 0 {
        anyhow::bail!("--jobs must be at least {SWEEPS} and --repeats at least 1");
    }
    runtime(4)?.block_on(async {
        let tmp = tempfile::tempdir()?;
        let path = a.db.clone().unwrap_or_else(|| tmp.path().join("bench.db"));
        if !path.exists() {
            let start = Instant::now();
            build(&path, a.jobs, a.points).await?;
            eprintln!("built {} in {:.1} s", path.display(), start.elapsed().as_secs_f64());
        }
        let config = DashboardConfig { db: path.clone(), listen: "127.0.0.1:0".parse()?, token: None };
        let dashboard = Dashboard::bind(&config).await?;
        let addr = dashboard.local_addr();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(dashboard.serve(async move {
            let _ = stopped.await;
        }));
        let (jobs, points) = counts(&path).await?;
        let job = jobs / 2;
        let sweep = SWEEPS;
        let requests = [
            ("sweeps page: /api/sweeps", "/api/sweeps".to_owned()),
            ("job page: /api/jobs/ID", format!("/api/jobs/{job}")),
            ("job page: /api/jobs/ID/metrics", format!("/api/jobs/{job}/metrics")),
            ("sweep page: /api/sweeps/ID", format!("/api/sweeps/{sweep}")),
            ("sweep page: /api/sweeps/ID/jobs", format!("/api/sweeps/{sweep}/jobs?limit=100")),
            ("sweep page, sorted by metric", format!("/api/sweeps/{sweep}/jobs?limit=100&sort=metric&order=desc")),
            ("workers page: /api/workers", "/api/workers".to_owned()),
        ];
        let mut rows = Vec::new();
        for (what, uri) in &requests {
            let mut times = Vec::with_capacity(a.repeats);
            for i in 0..a.repeats + 2 {
                let start = Instant::now();
                let (status, bytes) = get(addr, uri).await?;
                let t = start.elapsed();
                if status != 200 {
                    anyhow::bail!("{uri} answered {status}");
                }
                // The first two warm the page cache and the sweep-file cache.
                if i >= 2 {
                    times.push((t, bytes));
                }
            }
            times.sort();
            let ms = |d: Duration| d.as_secs_f64() * 1000.0;
            let median = super::median(times.iter().map(|&(t, _)| ms(t)).collect());
            let p95 = ms(times[((times.len() as f64 * 0.95).ceil() as usize).clamp(1, times.len()) - 1].0);
            rows.push(json!({ "request": what, "uri": uri, "median_ms": median, "p95_ms": p95, "bytes": times[0].1 }));
        }
        stop.send(()).ok();
        server.await.context("the dashboard task panicked")??;
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
            })
            .unwrap_or_else(|| "unknown".into());
        if a.json {
            outln!(
                "{}",
                json!({ "jobs": jobs, "metric_points": points, "cpu": cpu, "repeats": a.repeats, "requests": rows })
            )?;
        } else {
            outln!("{jobs} jobs, {points} metric points; {cpu}; {} requests each", a.repeats)?;
            for r in &rows {
                outln!(
                    "{:<34} median {:>7.2} ms  p95 {:>7.2} ms  ({} bytes)",
                    r["request"].as_str().unwrap_or(""),
                    r["median_ms"].as_f64().unwrap_or(0.0),
                    r["p95_ms"].as_f64().unwrap_or(0.0),
                    r["bytes"]
                )?;
            }
        }
        Ok(())
    })
}

async fn counts(path: &Path) -> anyhow::Result<(i64, i64)> {
    let db = dha_db::Db::open(path).await?;
    let counts = db.table_counts().await;
    db.close().await;
    let counts = counts?;
    Ok((counts.jobs, counts.metrics))
}

/// One GET over a fresh connection, as a browser's first request would make it.
async fn get(addr: std::net::SocketAddr, uri: &str) -> anyhow::Result<(u16, usize)> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut stream = tokio::net::TcpStream::connect(addr).await?;
    stream.write_all(format!("GET {uri} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes()).await?;
    let mut bytes = Vec::new();
    stream.read_to_end(&mut bytes).await?;
    let text = String::from_utf8_lossy(&bytes);
    let status = text.split(' ').nth(1).and_then(|s| s.parse().ok()).context("no HTTP status line")?;
    Ok((status, bytes.len()))
}

/// The benchmark database: 10 sweeps, `jobs` jobs (85% done, 3% failed, 2% running, the rest
/// queued), one attempt per started job, 8 workers, a result per done job and `points` metric
/// points over the started jobs (4 names per step).
async fn build(path: &Path, jobs: u64, points: u64) -> anyhow::Result<()> {
    let options = SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Off)
        .foreign_keys(false)
        .disable_statement_logging();
    let mut conn = SqliteConnection::connect_with(&options).await?;
    dha_db::MIGRATOR.run(&mut conn).await.context("migrating the benchmark database")?;
    let now = dha_dashboard::db::now_ms();
    let per_sweep = jobs / SWEEPS;
    let seeds = 10u64.min(per_sweep);
    let hidden = per_sweep.div_ceil(seeds);
    let started = jobs * 90 / 100;
    let steps = points.div_ceil(started.max(1) * NAMES.len() as u64).max(1);
    let mut tx = conn.begin().await?;
    for s in 1..=SWEEPS {
        let hs: Vec<String> = (1..=hidden).map(|h| h.to_string()).collect();
        let ss: Vec<String> = (0..seeds).map(|h| h.to_string()).collect();
        let source = format!(
            "name = \"bench-{s}\"\nseeds = [{}]\n[base]\nsystem = {{ kind = \"noop\" }}\n[axes]\nhidden = [{}]\n[plot]\nx = \"hidden\"\n",
            ss.join(", "),
            hs.join(", ")
        );
        sqlx::query(
            "INSERT INTO sweeps (id, name, file_name, source, max_attempts, created_at) VALUES (?1, ?2, ?3, ?4, 3, ?5)",
        )
        .bind(s as i64)
        .bind(format!("bench-{s}"))
        .bind(format!("bench-{s}.toml"))
        .bind(source)
        .bind(now - 3_600_000)
        .execute(&mut *tx)
        .await?;
    }
    for w in 0..8 {
        sqlx::query(
            "INSERT INTO workers (id, host, pid, slots, release, first_seen, last_seen, alive) VALUES (?1, ?2, ?3, 8, 'bench', ?4, ?4, 1)",
        )
        .bind(format!("w{w}"))
        .bind(format!("node-{w}"))
        .bind(1000 + w)
        .bind(now)
        .execute(&mut *tx)
        .await?;
    }
    // Job i (1-based) of sweep 1 + (i-1) / per_sweep; status by i mod 100.
    sqlx::query(
        "WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n WHERE i < ?1)
         INSERT INTO jobs (id, sweep_id, config_hash, seed, status, attempts, spec, created_at, updated_at)
         SELECT i, min(10, 1 + (i - 1) / ?2), printf('%016x', (i - 1) / ?3), (i - 1) % ?3,
           CASE WHEN i % 100 < 85 THEN 'done' WHEN i % 100 < 88 THEN 'failed'
                WHEN i % 100 < 90 THEN 'running' ELSE 'queued' END,
           CASE WHEN i % 100 < 90 THEN 1 ELSE 0 END,
           json_object('system', json_object('kind', 'noop', 'sleep_ms', 0, 'metric_points', 0),
             'model', json_object('kind', 'dae', 'latent_ratio', 3.0, 'hidden', 1 + ((i - 1) / ?3) % ?4, 'layers', 5,
               'activation', 'elu', 'latent_weight', 1.0),
             'training', json_object('epochs', 300, 'batch_size', 1024, 'lr', 0.001, 'horizon', 2, 'eval_horizon', 20,
               'test_horizon', 99, 'patience', 50, 'val_every', 2),
             'seed', (i - 1) % ?3),
           ?5 - 3600000, ?5 - (?1 - i) * 30
         FROM n",
    )
    .bind(jobs as i64)
    .bind(per_sweep as i64)
    .bind(seeds as i64)
    .bind(hidden as i64)
    .bind(now)
    .execute(&mut *tx)
    .await?;
    sqlx::query(
        "INSERT INTO attempts (job_id, attempt, worker_id, started_at, deadline, ended_at, outcome, error)
         SELECT id, 1, 'w' || (id % 8), updated_at - 60000, updated_at + 30000,
           CASE status WHEN 'running' THEN NULL ELSE updated_at END,
           CASE status WHEN 'running' THEN NULL ELSE status END,
           CASE status WHEN 'failed' THEN 'training loss is NaN at epoch 1' END
         FROM jobs WHERE attempts = 1 ORDER BY id",
    )
    .execute(&mut *tx)
    .await?;
    sqlx::query("UPDATE jobs SET error = 'training loss is NaN at epoch 1' WHERE status = 'failed'")
        .execute(&mut *tx)
        .await?;
    let per_step: Vec<String> = (0..100).map(|t| format!("{:.4}", 0.01 * (1.0 + t as f64 / 10.0))).collect();
    let per_step = format!("[{}]", per_step.join(","));
    sqlx::query(
        "INSERT INTO results (job_id, attempt, worker_id, state_pred_loss, mse, epochs, best_epoch, best_val_loss,
           train_seconds, params, state_dim, latent_dim, hidden, dt, pred_loss_per_step, eigenvalues, observables,
           energy, result, completed_at)
         SELECT id, 1, 'w' || (id % 8), 0.01 + (id % 97) / 1000.0, 0.001, 300, 280, 0.02, 60.0, 12345, 10, 30, hidden,
           0.003, ?1, '[]', '[]', NULL,
           json_object('state_pred_loss', 0.01 + (id % 97) / 1000.0, 'mse', 0.001, 'pred_loss_per_step', json(?1),
             'dt', 0.003, 'epochs', 300, 'best_epoch', 280, 'best_val_loss', 0.02, 'train_seconds', 60.0,
             'params', 12345, 'state_dim', 10, 'latent_dim', 30, 'hidden', hidden, 'eigenvalues', json('[]'),
             'observables', json('[]'), 'energy', NULL),
           updated_at
         FROM jobs WHERE status = 'done' ORDER BY id",
    )
    .bind(per_step)
    .execute(&mut *tx)
    .await?;
    // Points in key order (job, attempt, step, name): appends to the table's b-tree.
    sqlx::query(
        "WITH RECURSIVE s(step) AS (SELECT 0 UNION ALL SELECT step + 1 FROM s WHERE step + 1 < ?1),
           m(name) AS (VALUES ('train_loss'), ('train_prediction'), ('val_loss'), ('val_prediction'))
         INSERT INTO metrics (job_id, attempt, step, name, value)
         SELECT a.job_id, 1, s.step, m.name, 1.0 / (s.step + 1)
         FROM attempts a CROSS JOIN s CROSS JOIN m",
    )
    .bind(steps as i64)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)").execute(&mut conn).await?;
    conn.close().await?;
    Ok(())
}
