//! The writer task: applies [`Command`]s in batched `BEGIN IMMEDIATE` transactions, one
//! savepoint per command, and answers each command after the commit.

use std::collections::HashMap;

use dha_proto::{
    AttemptRef, BlobRef, CheckpointDiscard, CheckpointSave, Delivery, DeliveryAck, JobResult, JobSpec, Lease,
    Capabilities, FailureKind, MetricBatch, MetricPoint, Outcome, Provenance, ResumeFrom, RungReport, SubmitReply,
    Until, WorkerHello,
};
use dha_proto::search::{Prune, TrialState, Verdict, decide_bracket};
use sqlx::{Connection, Row, SqliteConnection};
use tokio::sync::mpsc;
use tracing::{debug, info, warn};

use super::{Command, PreparedSweep, StoreConfig, StoreError, now_ms};

type Finish = Box<dyn FnOnce(Option<&StoreError>) + Send>;

fn finish<T: Send + 'static>(
    result: Result<T, StoreError>,
    answer: tokio::sync::oneshot::Sender<Result<T, StoreError>>,
) -> (bool, Finish) {
    let ok = result.is_ok();
    let f: Finish = Box::new(move |commit_error| {
        let result = match commit_error {
            Some(e) => Err(e.clone()),
            None => result,
        };
        let _ = answer.send(result);
    });
    (ok, f)
}

fn fail(command: Command, err: &StoreError) {
    match command {
        Command::Hello(_, a) | Command::WorkerAlive(_, _, a) => drop(a.send(Err(err.clone()))),
        Command::Lease { answer, .. } => drop(answer.send(Err(err.clone()))),
        Command::Renew { answer, .. } => drop(answer.send(Err(err.clone()))),
        Command::Expire(_, a) | Command::WorkerGone(_, a) => drop(a.send(Err(err.clone()))),
        Command::Deliver(_, a) => drop(a.send(Err(err.clone()))),
        Command::Metrics(b) => warn!(
            job_id = b.job_id,
            attempt = b.attempt,
            points = b.points.len(),
            error = %err,
            "metric batch not stored"
        ),
        Command::Submit(_, answer) => drop(answer.send(Err(err.clone()))),
        Command::Cancel(_, a) | Command::Recover(a) => drop(a.send(Err(err.clone()))),
        Command::SaveCheckpoint(_, a) => drop(a.send(Err(err.clone()))),
        Command::DiscardCheckpoint(_, a) => drop(a.send(Err(err.clone()))),
        Command::Retry { answer, .. } => drop(answer.send(Err(err.clone()))),
        Command::Crash => {}
    }
}

async fn exec(conn: &mut SqliteConnection, sql: &'static str) -> Result<(), StoreError> {
    sqlx::query(sql).execute(&mut *conn).await?;
    Ok(())
}

pub(crate) struct Writer {
    conn: SqliteConnection,
    lease_ms: i64,
    attached_ms: i64,
    batch: usize,
    sweep_names: HashMap<i64, String>,
    /// Workers' capabilities as told in their hellos (read from the database after a restart).
    capabilities: HashMap<String, Option<Capabilities>>,
    /// When the queued jobs were last checked against every worker's memory (at most once a
    /// second: the check scans an index, leases come by the thousand).
    unfit_scan: Option<std::time::Instant>,
}

/// What an attempt of a job looks like when a delivery arrives.
struct DeliveryState {
    status: String,
    holder: String,
    outcome: Option<String>,
}

impl Writer {
    pub(crate) fn new(conn: SqliteConnection, config: &StoreConfig) -> Writer {
        Writer {
            conn,
            lease_ms: config.lease.as_millis() as i64,
            attached_ms: config.attached.as_millis() as i64,
            batch: config.batch.max(1),
            sweep_names: HashMap::new(),
            capabilities: HashMap::new(),
            unfit_scan: None,
        }
    }

    pub(crate) async fn run(mut self, mut rx: mpsc::Receiver<Command>) {
        let mut commands = Vec::with_capacity(self.batch);
        while let Some(first) = rx.recv().await {
            commands.push(first);
            while commands.len() < self.batch {
                match rx.try_recv() {
                    Ok(c) => commands.push(c),
                    Err(_) => break,
                }
            }
            self.apply_batch(&mut commands).await;
        }
        if let Err(e) = exec(&mut self.conn, "PRAGMA optimize").await {
            debug!(error = %e, "optimize on close failed");
        }
        if let Err(e) = self.conn.close().await {
            warn!(error = %e, "closing the database failed");
        }
        debug!("writer stopped");
    }

    async fn apply_batch(&mut self, commands: &mut Vec<Command>) {
        let n = commands.len();
        if let Err(err) = exec(&mut self.conn, "BEGIN IMMEDIATE").await {
            warn!(error = %err, commands = n, "cannot begin a transaction");
            for c in commands.drain(..) {
                fail(c, &err);
            }
            return;
        }
        let mut finishes: Vec<Finish> = Vec::with_capacity(n);
        let mut broken: Option<StoreError> = None;
        for command in commands.drain(..) {
            if let Some(err) = &broken {
                fail(command, err);
                continue;
            }
            if let Err(err) = exec(&mut self.conn, "SAVEPOINT command").await {
                fail(command, &err);
                broken = Some(err);
                continue;
            }
            let (ok, f) = self.apply(command).await;
            finishes.push(f);
            let end = if ok {
                exec(&mut self.conn, "RELEASE command").await
            } else {
                match exec(&mut self.conn, "ROLLBACK TO command").await {
                    Ok(()) => exec(&mut self.conn, "RELEASE command").await,
                    Err(e) => Err(e),
                }
            };
            if let Err(err) = end {
                broken = Some(err);
            }
        }
        let commit = match broken {
            None => exec(&mut self.conn, "COMMIT").await,
            Some(err) => Err(err),
        };
        match commit {
            Ok(()) => {
                for f in finishes {
                    f(None);
                }
            }
            Err(err) => {
                warn!(error = %err, commands = n, "transaction rolled back");
                let _ = exec(&mut self.conn, "ROLLBACK").await;
                // Cached names may refer to rows that were rolled back.
                self.sweep_names.clear();
                for f in finishes {
                    f(Some(&err));
                }
            }
        }
    }

    async fn apply(&mut self, command: Command) -> (bool, Finish) {
        match command {
            Command::Crash => panic!("writer crash injected (Store::crash_writer)"),
            Command::Hello(hello, answer) => finish(self.hello(&hello).await, answer),
            Command::Lease { worker_id, max_jobs, answer } => finish(self.lease(&worker_id, max_jobs).await, answer),
            Command::Renew { worker_id, attempts, answer } => finish(self.renew(&worker_id, &attempts).await, answer),
            Command::Deliver(delivery, answer) => {
                let (delivery, model) = *delivery;
                finish(self.deliver(&delivery, model).await, answer)
            }
            Command::Metrics(batch) => {
                let result = self.metrics(&batch).await;
                let ok = result.is_ok();
                let f: Finish = Box::new(move |commit_error| {
                    let err = commit_error.cloned().or(result.err());
                    if let Some(err) = err {
                        warn!(
                            job_id = batch.job_id,
                            attempt = batch.attempt,
                            worker_id = %batch.worker_id,
                            error = %err,
                            "metric batch not stored"
                        );
                    }
                });
                (ok, f)
            }
            Command::Submit(sweep, answer) => finish(self.submit(&sweep).await, answer),
            Command::SaveCheckpoint(save, answer) => {
                let (save, bytes) = *save;
                finish(self.save_checkpoint(&save, bytes).await, answer)
            }
            Command::DiscardCheckpoint(d, answer) => finish(self.discard_checkpoint(&d).await, answer),
            Command::Cancel(sweep, answer) => finish(self.cancel(&sweep).await, answer),
            Command::Retry { sweep, include_cancelled, answer } => {
                finish(self.retry(&sweep, include_cancelled).await, answer)
            }
            Command::Expire(now, answer) => finish(self.expire(now).await, answer),
            Command::WorkerGone(worker, answer) => finish(self.worker_gone(&worker).await, answer),
            Command::WorkerAlive(worker, alive, answer) => finish(self.worker_alive(&worker, alive).await, answer),
            Command::Recover(answer) => finish(self.recover().await, answer),
        }
    }

    async fn hello(&mut self, h: &WorkerHello) -> Result<(), StoreError> {
        let now = now_ms();
        let before: Option<(String, i64)> = sqlx::query_as("SELECT host, pid FROM workers WHERE id = ?1")
            .bind(&h.worker_id)
            .fetch_optional(&mut self.conn)
            .await?;
        if let Some((host, pid)) = before
            && (host != h.host || pid != i64::from(h.pid))
        {
            // The same id in a new process: the old one's running jobs are gone with it.
            let rows = sqlx::query("SELECT job_id, attempt FROM attempts WHERE worker_id = ?1 AND outcome IS NULL")
                .bind(&h.worker_id)
                .fetch_all(&mut self.conn)
                .await?;
            for row in rows {
                let a = AttemptRef { job_id: row.get(0), attempt: row.get(1) };
                let why = format!(
                    "worker `{}` restarted (pid {pid} on {host}, now pid {} on {}) during attempt {}",
                    h.worker_id, h.pid, h.host, a.attempt
                );
                self.requeue_lost(a, &h.worker_id, "lost", &why).await?;
            }
        }
        let caps = serde_json::to_string(&h.capabilities).expect("plain data serialises");
        sqlx::query(
            "INSERT INTO workers (id, host, pid, slots, release, first_seen, last_seen, alive, capabilities)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?6, 1, ?7)
             ON CONFLICT (id) DO UPDATE SET host = excluded.host, pid = excluded.pid,
               slots = excluded.slots, release = excluded.release,
               last_seen = excluded.last_seen, alive = 1, capabilities = excluded.capabilities",
        )
        .bind(&h.worker_id)
        .bind(&h.host)
        .bind(h.pid)
        .bind(h.slots)
        .bind(&h.release)
        .bind(now)
        .bind(caps)
        .execute(&mut self.conn)
        .await?;
        self.capabilities.insert(h.worker_id.clone(), Some(h.capabilities.clone()));
        Ok(())
    }

    /// A worker's capabilities: from its hello to this coordinator, else from the database.
    async fn capabilities_of(&mut self, worker_id: &str) -> Result<Option<Capabilities>, StoreError> {
        if let Some(c) = self.capabilities.get(worker_id) {
            return Ok(c.clone());
        }
        let text: Option<Option<String>> = sqlx::query_scalar("SELECT capabilities FROM workers WHERE id = ?1")
            .bind(worker_id)
            .fetch_optional(&mut self.conn)
            .await?;
        let caps = text.flatten().and_then(|t| serde_json::from_str::<Capabilities>(&t).ok());
        self.capabilities.insert(worker_id.to_owned(), caps.clone());
        Ok(caps)
    }

    /// Fails the queued jobs whose estimated memory is above the `--max-memory` of every
    /// worker attached (seen within `attached_ms`): no worker will lease them.
    async fn fail_unfittable(&mut self, now: i64) -> Result<(), StoreError> {
        let rows: Vec<(Option<String>,)> = sqlx::query_as("SELECT capabilities FROM workers WHERE alive = 1 OR last_seen >= ?1")
            .bind(now - self.attached_ms)
            .fetch_all(&mut self.conn)
            .await?;
        let largest = rows
            .iter()
            .filter_map(|(t,)| t.as_deref().and_then(|t| serde_json::from_str::<Capabilities>(t).ok()))
            .map(|c| c.max_memory)
            .max();
        let Some(largest) = largest else { return Ok(()) };
        let big = sqlx::query("SELECT id, mem_bytes, spec FROM jobs WHERE status = 'queued' AND mem_bytes > ?1")
            .bind(largest as i64)
            .fetch_all(&mut self.conn)
            .await?;
        for row in big {
            let job_id: i64 = row.get(0);
            let spec_text: String = row.get(2);
            let estimate = serde_json::from_str::<JobSpec>(&spec_text)
                .map(|spec| {
                    dha_proto::memory::too_large(
                        &spec,
                        &format!("more than any attached worker may use (the largest --max-memory is {})", dha_proto::memory::bytes(largest)),
                        "attach a worker with more memory and `dha retry` the sweep",
                    )
                })
                .unwrap_or_else(|_| format!("needs an estimated {} of memory", dha_proto::memory::bytes(row.get::<i64, _>(1) as u64)));
            let message = format!("machine: {estimate}");
            sqlx::query("UPDATE jobs SET status = 'failed', error = ?2, updated_at = ?3 WHERE id = ?1 AND status = 'queued'")
                .bind(job_id)
                .bind(&message)
                .bind(now)
                .execute(&mut self.conn)
                .await?;
            warn!(job_id, error = %message, "job fits no attached worker: failed");
            self.decide_job(job_id).await?;
        }
        Ok(())
    }

    async fn touch_worker(&mut self, worker_id: &str, now: i64) -> Result<bool, StoreError> {
        let r = sqlx::query("UPDATE workers SET last_seen = ?1, alive = 1 WHERE id = ?2")
            .bind(now)
            .bind(worker_id)
            .execute(&mut self.conn)
            .await?;
        Ok(r.rows_affected() > 0)
    }

    async fn sweep_name(&mut self, sweep_id: i64) -> Result<String, StoreError> {
        if let Some(name) = self.sweep_names.get(&sweep_id) {
            return Ok(name.clone());
        }
        let name: String = sqlx::query_scalar("SELECT name FROM sweeps WHERE id = ?1")
            .bind(sweep_id)
            .fetch_one(&mut self.conn)
            .await?;
        self.sweep_names.insert(sweep_id, name.clone());
        Ok(name)
    }

    async fn lease(&mut self, worker_id: &str, max_jobs: u32) -> Result<Vec<Lease>, StoreError> {
        let now = now_ms();
        if !self.touch_worker(worker_id, now).await? {
            return Err(StoreError::UnknownWorker(worker_id.to_owned()));
        }
        let max_jobs = max_jobs.clamp(1, 1024);
        if self.unfit_scan.is_none_or(|t| t.elapsed() >= std::time::Duration::from_secs(1)) {
            self.fail_unfittable(now).await?;
            self.unfit_scan = Some(std::time::Instant::now());
        }
        // A worker row without capabilities (an older release's) runs what needs nothing.
        let caps = self.capabilities_of(worker_id).await?.unwrap_or(Capabilities {
            cores: 1,
            threads_per_job: 1,
            f32_isa: String::new(),
            bf16: None,
            max_memory: u64::MAX >> 1,
            datasets: Vec::new(),
        });
        let in_use: i64 = sqlx::query_scalar(
            "SELECT COALESCE(SUM(j.mem_bytes), 0) FROM attempts a JOIN jobs j ON j.id = a.job_id
             WHERE a.worker_id = ?1 AND a.outcome IS NULL",
        )
        .bind(worker_id)
        .fetch_one(&mut self.conn)
        .await?;
        let max_memory = caps.max_memory.min(i64::MAX as u64) as i64;
        let candidates: Vec<(i64, i64)> = sqlx::query_as(
            "SELECT id, COALESCE(mem_bytes, 0) FROM jobs
             WHERE status = 'queued' AND (needs_bf16 = 0 OR ?1)
               AND COALESCE(mem_bytes, 0) <= ?2 - ?3
               AND (dataset IS NULL OR dataset IN (SELECT value FROM json_each(?4)))
               AND NOT EXISTS (SELECT 1 FROM attempts a
                               WHERE a.job_id = jobs.id AND a.worker_id = ?5 AND a.unfit IS NOT NULL)
             ORDER BY id LIMIT ?6",
        )
        .bind(caps.bf16.is_some())
        .bind(max_memory)
        .bind(in_use)
        .bind(serde_json::to_string(&caps.datasets).expect("plain data serialises"))
        .bind(worker_id)
        .bind(i64::from(max_jobs) * 4 + 16)
        .fetch_all(&mut self.conn)
        .await?;
        // Oldest first, each beside the memory of those before it.
        let mut free = max_memory - in_use;
        let mut chosen = Vec::new();
        for (id, mem) in candidates {
            if chosen.len() as u32 == max_jobs {
                break;
            }
            if mem <= free {
                free -= mem;
                chosen.push(id);
            }
        }
        let mut rows = if chosen.is_empty() {
            Vec::new()
        } else {
            sqlx::query(
                "UPDATE jobs SET status = 'running', attempts = attempts + 1, updated_at = ?1
                 WHERE id IN (SELECT value FROM json_each(?2)) AND status = 'queued'
                 RETURNING id, sweep_id, attempts, spec, bracket, rung, pruned_rung",
            )
            .bind(now)
            .bind(serde_json::to_string(&chosen).expect("plain data serialises"))
            .fetch_all(&mut self.conn)
            .await?
        };
        rows.sort_by_key(|r| r.get::<i64, _>(0));
        let deadline = now + self.lease_ms;
        let mut leases = Vec::with_capacity(rows.len());
        for row in rows {
            let job_id: i64 = row.get(0);
            let sweep_id: i64 = row.get(1);
            let attempt: u32 = row.get(2);
            let spec_text: String = row.get(3);
            let spec: JobSpec = match serde_json::from_str(&spec_text) {
                Ok(spec) => spec,
                Err(e) => {
                    // Only a hand-edited database gets here: fail the job rather than loop.
                    warn!(job_id, error = %e, "stored job spec unreadable; failing the job");
                    sqlx::query(
                        "UPDATE jobs SET status = 'failed', attempts = attempts - 1,
                           error = ?2 WHERE id = ?1",
                    )
                    .bind(job_id)
                    .bind(format!("stored job spec unreadable: {e}"))
                    .execute(&mut self.conn)
                    .await?;
                    continue;
                }
            };
            let (bracket, rung, pruned_rung): (Option<i64>, i64, Option<i64>) = (row.get(4), row.get(5), row.get(6));
            let until = match bracket {
                Some(_) => self.prune_of(sweep_id).await?.and_then(|p| until(&p, &spec, rung, pruned_rung)),
                None => None,
            };
            let checkpoint: Option<(i64, i64, String, i64)> =
                sqlx::query_as("SELECT attempt, epochs_done, sha256, size FROM checkpoints WHERE job_id = ?1")
                    .bind(job_id)
                    .fetch_optional(&mut self.conn)
                    .await?;
            let resume = checkpoint.map(|(from, epochs, sha256, size)| ResumeFrom {
                attempt: from as u32,
                epochs_done: epochs as u32,
                checkpoint: BlobRef { sha256, size: size as u64 },
            });
            sqlx::query(
                "INSERT INTO attempts (job_id, attempt, worker_id, started_at, deadline, resumed_from, resumed_epoch)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            )
            .bind(job_id)
            .bind(attempt)
            .bind(worker_id)
            .bind(now)
            .bind(deadline)
            .bind(resume.as_ref().map(|r| r.attempt))
            .bind(resume.as_ref().map(|r| r.epochs_done))
            .execute(&mut self.conn)
            .await?;
            leases.push(Lease {
                job_id,
                attempt,
                sweep: self.sweep_name(sweep_id).await?,
                spec,
                lease_ms: self.lease_ms as u64,
                resume,
                until,
            });
        }
        if !leases.is_empty() {
            debug!(worker_id, jobs = leases.len(), "leased");
        }
        Ok(leases)
    }

    async fn renew(&mut self, worker_id: &str, attempts: &[AttemptRef]) -> Result<Vec<AttemptRef>, StoreError> {
        let now = now_ms();
        self.touch_worker(worker_id, now).await?;
        let mut revoked = Vec::new();
        for a in attempts {
            let r = sqlx::query(
                "UPDATE attempts SET deadline = ?1
                 WHERE job_id = ?2 AND attempt = ?3 AND worker_id = ?4 AND outcome IS NULL",
            )
            .bind(now + self.lease_ms)
            .bind(a.job_id)
            .bind(a.attempt)
            .bind(worker_id)
            .execute(&mut self.conn)
            .await?;
            if r.rows_affected() == 0 {
                revoked.push(*a);
            }
        }
        Ok(revoked)
    }

    async fn delivery_state(&mut self, job_id: i64, attempt: u32) -> Result<DeliveryState, StoreError> {
        let status: Option<String> = sqlx::query_scalar("SELECT status FROM jobs WHERE id = ?1")
            .bind(job_id)
            .fetch_optional(&mut self.conn)
            .await?;
        let status = status.ok_or(StoreError::UnknownJob(job_id))?;
        let row = sqlx::query("SELECT worker_id, outcome FROM attempts WHERE job_id = ?1 AND attempt = ?2")
            .bind(job_id)
            .bind(attempt)
            .fetch_optional(&mut self.conn)
            .await?
            .ok_or(StoreError::UnknownAttempt { job_id, attempt })?;
        Ok(DeliveryState { status, holder: row.get(0), outcome: row.get(1) })
    }

    async fn stored_points(&mut self, job_id: i64, attempt: u32) -> Result<u64, StoreError> {
        let n: i64 = sqlx::query_scalar("SELECT count(*) FROM metrics WHERE job_id = ?1 AND attempt = ?2")
            .bind(job_id)
            .bind(attempt)
            .fetch_one(&mut self.conn)
            .await?;
        Ok(n as u64)
    }

    async fn insert_points(
        &mut self,
        job_id: i64,
        attempt: u32,
        worker_id: &str,
        points: &[MetricPoint],
    ) -> Result<u64, StoreError> {
        let mut inserted = 0;
        for chunk in points.chunks(4096) {
            let triples: Vec<(u64, &str, f64)> = chunk.iter().map(|p| (p.step, p.name.as_str(), p.value)).collect();
            let json =
                serde_json::to_string(&triples).map_err(|e| StoreError::Invalid(format!("metric points: {e}")))?;
            let r = sqlx::query(
                "INSERT OR IGNORE INTO metrics (job_id, attempt, step, name, value)
                 SELECT ?1, ?2, value ->> 0, value ->> 1, value ->> 2 FROM json_each(?3)
                 WHERE EXISTS (SELECT 1 FROM attempts
                               WHERE job_id = ?1 AND attempt = ?2 AND worker_id = ?4)",
            )
            .bind(job_id)
            .bind(attempt)
            .bind(json)
            .bind(worker_id)
            .execute(&mut self.conn)
            .await?;
            inserted += r.rows_affected();
        }
        Ok(inserted)
    }

    async fn metrics(&mut self, b: &MetricBatch) -> Result<(), StoreError> {
        if b.points.is_empty() {
            return Ok(());
        }
        let inserted = self.insert_points(b.job_id, b.attempt, &b.worker_id, &b.points).await?;
        if inserted == 0 {
            let held: Option<i64> =
                sqlx::query_scalar("SELECT 1 FROM attempts WHERE job_id = ?1 AND attempt = ?2 AND worker_id = ?3")
                    .bind(b.job_id)
                    .bind(b.attempt)
                    .bind(&b.worker_id)
                    .fetch_optional(&mut self.conn)
                    .await?;
            if held.is_none() {
                warn!(
                    job_id = b.job_id,
                    attempt = b.attempt,
                    worker_id = %b.worker_id,
                    "metrics for an attempt this worker does not hold: dropped"
                );
            }
        }
        Ok(())
    }

    async fn deliver(&mut self, d: &Delivery, model: Option<Vec<u8>>) -> Result<DeliveryAck, StoreError> {
        let (job_id, attempt) = (d.job_id, d.attempt);
        let state = self.delivery_state(job_id, attempt).await?;
        if state.holder != d.worker_id {
            return Err(StoreError::NotHolder { job_id, attempt, holder: state.holder, worker: d.worker_id.clone() });
        }
        if state.status == "done" || state.status == "pruned" {
            let done_by: Option<u32> = sqlx::query_scalar("SELECT attempt FROM results WHERE job_id = ?1")
                .bind(job_id)
                .fetch_optional(&mut self.conn)
                .await?;
            return Ok(if done_by == Some(attempt) { DeliveryAck::Duplicate } else { DeliveryAck::Stale });
        }
        let done = matches!(d.outcome, Outcome::Done { .. });
        let late = match state.outcome.as_deref() {
            None => false,
            Some("failed" | "released" | "done") => return Ok(DeliveryAck::Duplicate),
            // A result of a lost attempt is as good as any other run of the same spec: take it
            // while the job is not finished otherwise.
            Some("expired" | "lost") if done && state.status != "cancelled" => true,
            Some(_) => return Ok(DeliveryAck::Stale),
        };
        if matches!(d.outcome, Outcome::Released) {
            sqlx::query(
                "UPDATE attempts SET outcome = 'released', ended_at = ?3
                 WHERE job_id = ?1 AND attempt = ?2",
            )
            .bind(job_id)
            .bind(attempt)
            .bind(now_ms())
            .execute(&mut self.conn)
            .await?;
            sqlx::query(
                "UPDATE jobs SET status = 'queued', updated_at = ?2
                 WHERE id = ?1 AND status = 'running'",
            )
            .bind(job_id)
            .bind(now_ms())
            .execute(&mut self.conn)
            .await?;
            info!(job_id, attempt, worker_id = %d.worker_id, "released; re-queued");
            return Ok(DeliveryAck::Committed);
        }
        if let Some(points) = &d.metrics {
            self.insert_points(job_id, attempt, &d.worker_id, points).await?;
        }
        if d.metric_count > 0 {
            let stored = self.stored_points(job_id, attempt).await?;
            if stored < d.metric_count {
                debug!(job_id, attempt, stored, expected = d.metric_count, "metric gap");
                return Ok(DeliveryAck::NeedMetrics { stored });
            }
        }
        if let Outcome::Done { model: reference, .. } = &d.outcome {
            match reference {
                Some(r) => {
                    if !self.store_model(r, model).await? {
                        debug!(job_id, attempt, sha256 = %r.sha256, "model not here yet");
                        return Ok(DeliveryAck::NeedModel { received: 0 });
                    }
                }
                None => {
                    let system: Option<String> =
                        sqlx::query_scalar("SELECT system FROM jobs WHERE id = ?1").bind(job_id).fetch_one(&mut self.conn).await?;
                    if system.as_deref() != Some("noop") {
                        return Err(StoreError::Invalid(format!(
                            "job {job_id} is a training job: its result must come with its model (a worker of an older release?)"
                        )));
                    }
                }
            }
        }
        let now = now_ms();
        match &d.outcome {
            Outcome::Done { result, model } => {
                self.insert_result(job_id, attempt, &d.worker_id, (result, model.as_ref(), d.provenance.as_ref()), now).await?;
                // A trial pruned at a rung ends as `pruned`, with the result of its best model there.
                sqlx::query(
                    "UPDATE jobs SET status = CASE WHEN pruned_rung IS NULL THEN 'done' ELSE 'pruned' END,
                       error = NULL, updated_at = ?2 WHERE id = ?1",
                )
                .bind(job_id)
                .bind(now)
                .execute(&mut self.conn)
                .await?;
                sqlx::query("DELETE FROM checkpoints WHERE job_id = ?1").bind(job_id).execute(&mut self.conn).await?;
                self.attempt_done(job_id, attempt, now).await?;
                if late {
                    sqlx::query(
                        "UPDATE attempts SET outcome = 'superseded', ended_at = ?2
                         WHERE job_id = ?1 AND outcome IS NULL",
                    )
                    .bind(job_id)
                    .bind(now)
                    .execute(&mut self.conn)
                    .await?;
                    info!(job_id, attempt, worker_id = %d.worker_id, "late result of a lost attempt accepted");
                }
                debug!(job_id, attempt, worker_id = %d.worker_id, "done");
                self.decide_job(job_id).await?;
            }
            Outcome::Paused { rung } => {
                self.paused(job_id, attempt, rung, now).await?;
                info!(job_id, attempt, checks = rung.checks, epoch = rung.epoch, "trial paused at its rung");
                self.decide_job(job_id).await?;
            }
            Outcome::Failed { kind: FailureKind::Machine, error } => {
                // Not the job's fault: another worker may run it; this one will not get it again.
                sqlx::query(
                    "UPDATE attempts SET outcome = 'released', ended_at = ?3, error = ?4, unfit = ?4
                     WHERE job_id = ?1 AND attempt = ?2",
                )
                .bind(job_id)
                .bind(attempt)
                .bind(now)
                .bind(format!("machine: {error}"))
                .execute(&mut self.conn)
                .await?;
                sqlx::query("UPDATE jobs SET status = 'queued', updated_at = ?2 WHERE id = ?1 AND status = 'running'")
                    .bind(job_id)
                    .bind(now)
                    .execute(&mut self.conn)
                    .await?;
                info!(job_id, attempt, worker_id = %d.worker_id, error = %error, "the worker cannot run the job: re-queued for the others");
            }
            Outcome::Failed { kind, error } => {
                let message = format!("{}: {error}", kind.as_str());
                sqlx::query(
                    "UPDATE attempts SET outcome = 'failed', ended_at = ?3, error = ?4
                     WHERE job_id = ?1 AND attempt = ?2",
                )
                .bind(job_id)
                .bind(attempt)
                .bind(now)
                .bind(&message)
                .execute(&mut self.conn)
                .await?;
                sqlx::query("UPDATE jobs SET status = 'failed', error = ?2, updated_at = ?3 WHERE id = ?1")
                    .bind(job_id)
                    .bind(&message)
                    .bind(now)
                    .execute(&mut self.conn)
                    .await?;
                // The job failed by itself: a retry of it starts over.
                sqlx::query("DELETE FROM checkpoints WHERE job_id = ?1").bind(job_id).execute(&mut self.conn).await?;
                info!(job_id, attempt, worker_id = %d.worker_id, error = %message, "job failed");
                self.decide_job(job_id).await?;
            }
            Outcome::Released => unreachable!("handled above"),
        }
        Ok(DeliveryAck::Committed)
    }

    /// The `[prune]` rule of a sweep (none: a grid, or a search run in full).
    async fn prune_of(&mut self, sweep_id: i64) -> Result<Option<Prune>, StoreError> {
        let text: Option<String> = sqlx::query_scalar("SELECT prune FROM sweeps WHERE id = ?1")
            .bind(sweep_id)
            .fetch_optional(&mut self.conn)
            .await?
            .flatten();
        match text {
            None => Ok(None),
            Some(t) => serde_json::from_str(&t)
                .map(Some)
                .map_err(|e| StoreError::Invalid(format!("sweep {sweep_id}: its stored [prune] rule is unreadable: {e}"))),
        }
    }

    /// A trial stopped at its rung: the rung's value is recorded (once: a second report of the
    /// same rung, from a later attempt of the same trial, holds the same numbers) and the job
    /// waits for its decision, its checkpoint kept.
    async fn paused(&mut self, job_id: i64, attempt: u32, r: &RungReport, now: i64) -> Result<(), StoreError> {
        let (sweep_id, rung): (i64, i64) = sqlx::query_as("SELECT sweep_id, rung FROM jobs WHERE id = ?1")
            .bind(job_id)
            .fetch_one(&mut self.conn)
            .await?;
        let prune = self.prune_of(sweep_id).await?.ok_or_else(|| {
            StoreError::Invalid(format!("job {job_id} paused at a rung, but its sweep prunes nothing"))
        })?;
        // NULL for NaN; a report without the metric is refused.
        let value = *r.metrics.get(&prune.metric).ok_or_else(|| {
            StoreError::Invalid(format!("job {job_id} paused without the metric `{}` its sweep prunes on", prune.metric))
        })?;
        let metrics = serde_json::to_string(&r.metrics).expect("plain data serialises");
        sqlx::query(
            "INSERT OR IGNORE INTO rungs (job_id, rung, checks, epoch, attempt, value, metrics, reported_at)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        )
        .bind(job_id)
        .bind(rung)
        .bind(r.checks)
        .bind(r.epoch)
        .bind(attempt)
        .bind(value)
        .bind(metrics)
        .bind(now)
        .execute(&mut self.conn)
        .await?;
        sqlx::query("UPDATE jobs SET status = 'paused', error = NULL, updated_at = ?2 WHERE id = ?1 AND status = 'running'")
            .bind(job_id)
            .bind(now)
            .execute(&mut self.conn)
            .await?;
        // The attempt did what its lease asked: train to the rung.
        self.attempt_done(job_id, attempt, now).await
    }

    /// Ends an attempt as `done`.
    async fn attempt_done(&mut self, job_id: i64, attempt: u32, now: i64) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE attempts SET outcome = 'done', ended_at = ?3, error = NULL
             WHERE job_id = ?1 AND attempt = ?2",
        )
        .bind(job_id)
        .bind(attempt)
        .bind(now)
        .execute(&mut self.conn)
        .await?;
        Ok(())
    }

    /// Takes the decisions a change of this job made possible (in its sweep, if a search).
    async fn decide_job(&mut self, job_id: i64) -> Result<(), StoreError> {
        let row: Option<(i64, Option<i64>)> = sqlx::query_as("SELECT sweep_id, bracket FROM jobs WHERE id = ?1")
            .bind(job_id)
            .fetch_optional(&mut self.conn)
            .await?;
        match row {
            Some((sweep_id, Some(_))) => self.decide(sweep_id).await,
            _ => Ok(()),
        }
    }

    /// Takes every decision a search's brackets can take now (`dha_proto::search::decide_bracket`),
    /// each once: stored with its basis on its rung, and the trial promoted (queued for its next
    /// rung) or pruned (queued to end at this rung and be tested).
    async fn decide(&mut self, sweep_id: i64) -> Result<(), StoreError> {
        let Some(prune) = self.prune_of(sweep_id).await? else { return Ok(()) };
        let jobs: Vec<(i64, i64, i64, String, Option<i64>)> = sqlx::query_as(
            "SELECT id, bracket, trial, status, pruned_rung FROM jobs
             WHERE sweep_id = ?1 AND bracket IS NOT NULL ORDER BY bracket, trial",
        )
        .bind(sweep_id)
        .fetch_all(&mut self.conn)
        .await?;
        let rungs: Vec<(i64, Option<f64>, Option<String>)> = sqlx::query_as(
            "SELECT r.job_id, r.value, r.decision FROM rungs r JOIN jobs j ON j.id = r.job_id
             WHERE j.sweep_id = ?1 ORDER BY r.job_id, r.rung",
        )
        .bind(sweep_id)
        .fetch_all(&mut self.conn)
        .await?;
        let mut reported: HashMap<i64, (Vec<f64>, usize)> = HashMap::new();
        for (job_id, value, decision) in rungs {
            let entry = reported.entry(job_id).or_default();
            entry.0.push(value.unwrap_or(f64::NAN));
            entry.1 += usize::from(decision.is_some());
        }
        let now = now_ms();
        let mut start = 0;
        while start < jobs.len() {
            let bracket = jobs[start].1;
            let end = start + jobs[start..].iter().take_while(|j| j.1 == bracket).count();
            let members = &jobs[start..end];
            let mut states: Vec<TrialState> = members
                .iter()
                .map(|(id, _, trial, status, pruned_rung)| {
                    let (values, decided) = reported.remove(id).unwrap_or_default();
                    TrialState {
                        job_id: *id,
                        trial: *trial as u32,
                        reported: values,
                        decided,
                        ended: pruned_rung.is_some()
                            || matches!(status.as_str(), "done" | "failed" | "cancelled" | "pruned"),
                    }
                })
                .collect();
            for (i, rung, decision) in decide_bracket(&prune, &mut states) {
                let job_id = members[i].0;
                let basis = serde_json::to_string(&decision.basis).expect("plain data serialises");
                let stored = sqlx::query(
                    "UPDATE rungs SET decision = ?3, basis = ?4, decided_at = ?5
                     WHERE job_id = ?1 AND rung = ?2 AND decision IS NULL",
                )
                .bind(job_id)
                .bind(rung as i64)
                .bind(decision.verdict.as_str())
                .bind(basis)
                .bind(now)
                .execute(&mut self.conn)
                .await?;
                if stored.rows_affected() == 0 {
                    continue;
                }
                let sql = match decision.verdict {
                    Verdict::Promote => {
                        "UPDATE jobs SET status = 'queued', rung = ?2 + 1, updated_at = ?3 WHERE id = ?1 AND status = 'paused'"
                    }
                    Verdict::Prune => {
                        "UPDATE jobs SET status = 'queued', pruned_rung = ?2, updated_at = ?3 WHERE id = ?1 AND status = 'paused'"
                    }
                };
                sqlx::query(sql).bind(job_id).bind(rung as i64).bind(now).execute(&mut self.conn).await?;
                info!(
                    job_id,
                    rung,
                    verdict = decision.verdict.as_str(),
                    value = ?decision.basis.value,
                    threshold = ?decision.basis.threshold,
                    "trial decided"
                );
            }
            start = end;
        }
        Ok(())
    }

    /// Makes sure the model `r` is stored: already (identical content of another result, or an
    /// earlier delivery), or now from `bytes`, which must be its content. `false` when neither.
    async fn store_model(&mut self, r: &BlobRef, bytes: Option<Vec<u8>>) -> Result<bool, StoreError> {
        let stored: Option<i64> =
            sqlx::query_scalar("SELECT size FROM models WHERE sha256 = ?1").bind(&r.sha256).fetch_optional(&mut self.conn).await?;
        if stored.is_some() {
            return Ok(true);
        }
        let Some(bytes) = bytes else {
            return Ok(false);
        };
        if bytes.len() as u64 != r.size || crate::store::sha256_hex(&bytes) != r.sha256 {
            return Err(StoreError::Invalid(format!(
                "the model bytes ({} bytes) are not the model {} of {} bytes",
                bytes.len(),
                r.sha256,
                r.size
            )));
        }
        sqlx::query("INSERT INTO models (sha256, size, data, created_at) VALUES (?1, ?2, ?3, ?4)")
            .bind(&r.sha256)
            .bind(r.size as i64)
            .bind(bytes)
            .bind(now_ms())
            .execute(&mut self.conn)
            .await?;
        Ok(true)
    }

    async fn insert_result(
        &mut self,
        job_id: i64,
        attempt: u32,
        worker_id: &str,
        (r, model, ran_on): (&JobResult, Option<&BlobRef>, Option<&Provenance>),
        now: i64,
    ) -> Result<(), StoreError> {
        let json = |v: &dyn erased::Json| v.to_json();
        sqlx::query(
            "INSERT INTO results (job_id, attempt, worker_id, state_pred_loss, mse, epochs,
               best_epoch, best_val_loss, train_seconds, params, state_dim, latent_dim, hidden,
               dt, pred_loss_per_step, eigenvalues, observables, energy, result, completed_at,
               model_sha256, spectral_radius, host, release, isa, threads)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17,
               ?18, ?19, ?20, ?21, ?22, ?23, ?24, ?25, ?26)",
        )
        .bind(job_id)
        .bind(attempt)
        .bind(worker_id)
        .bind(finite(r.state_pred_loss))
        .bind(finite(r.mse))
        .bind(r.epochs)
        .bind(r.best_epoch)
        .bind(finite(r.best_val_loss))
        .bind(finite(r.train_seconds))
        .bind(r.params as i64)
        .bind(r.state_dim)
        .bind(r.latent_dim)
        .bind(r.hidden)
        .bind(finite(r.dt))
        .bind(json(&r.pred_loss_per_step))
        .bind(json(&r.eigenvalues))
        .bind(json(&r.observables))
        .bind(r.energy.as_ref().map(|e| json(e)))
        .bind(json(r))
        .bind(now)
        .bind(model.map(|m| m.sha256.as_str()))
        .bind(r.spectral_radius.and_then(finite))
        .bind(ran_on.map(|p| p.host.as_str()))
        .bind(ran_on.map(|p| p.release.as_str()))
        .bind(ran_on.map(|p| p.isa.as_str()))
        .bind(ran_on.map(|p| p.threads))
        .execute(&mut self.conn)
        .await?;
        Ok(())
    }

    async fn submit(&mut self, sweep: &PreparedSweep) -> Result<SubmitReply, StoreError> {
        let now = now_ms();
        let sweep_id: i64 = sqlx::query_scalar(
            "INSERT INTO sweeps (name, description, file_name, source, max_attempts, created_at, prune)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)
             ON CONFLICT (name) DO UPDATE SET description = excluded.description,
               file_name = excluded.file_name, source = excluded.source,
               max_attempts = excluded.max_attempts, prune = excluded.prune
             RETURNING id",
        )
        .bind(&sweep.name)
        .bind(&sweep.description)
        .bind(&sweep.file_name)
        .bind(&sweep.source)
        .bind(sweep.max_attempts)
        .bind(now)
        .bind(&sweep.prune)
        .fetch_one(&mut self.conn)
        .await?;
        let mut added = 0;
        for chunk in &sweep.chunks {
            let r = sqlx::query(
                "INSERT OR IGNORE INTO jobs (sweep_id, config_hash, seed, spec, created_at, updated_at,
                   needs_bf16, mem_bytes, dataset, est_seconds, bracket, trial)
                 SELECT ?1, value ->> 0, value ->> 1, value ->> 2, ?2, ?2, value ->> 3, value ->> 4, value ->> 5,
                   value ->> 6, value ->> 7, value ->> 8
                 FROM json_each(?3)",
            )
            .bind(sweep_id)
            .bind(now)
            .bind(chunk)
            .execute(&mut self.conn)
            .await?;
            added += r.rows_affected();
        }
        let total = sweep.jobs;
        info!(sweep = %sweep.name, added, existing = total - added, "sweep submitted");
        Ok(SubmitReply { sweep: sweep.name.clone(), added, existing: total - added })
    }

    async fn save_checkpoint(&mut self, c: &CheckpointSave, bytes: Vec<u8>) -> Result<bool, StoreError> {
        let current: Option<i64> = sqlx::query_scalar(
            "SELECT 1 FROM attempts a JOIN jobs j ON j.id = a.job_id
             WHERE a.job_id = ?1 AND a.attempt = ?2 AND a.worker_id = ?3 AND a.outcome IS NULL
               AND j.status = 'running' AND j.attempts = a.attempt",
        )
        .bind(c.job_id)
        .bind(c.attempt)
        .bind(&c.worker_id)
        .fetch_optional(&mut self.conn)
        .await?;
        if current.is_none() {
            return Ok(false);
        }
        if bytes.len() as u64 != c.checkpoint.size || crate::store::sha256_hex(&bytes) != c.checkpoint.sha256 {
            return Err(StoreError::Invalid("the checkpoint's bytes are not the checkpoint it names".into()));
        }
        sqlx::query(
            "INSERT INTO checkpoints (job_id, attempt, epochs_done, mid_epoch, sha256, size, data, created_at)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)
             ON CONFLICT (job_id) DO UPDATE SET attempt = excluded.attempt, epochs_done = excluded.epochs_done,
               mid_epoch = excluded.mid_epoch, sha256 = excluded.sha256, size = excluded.size, data = excluded.data,
               created_at = excluded.created_at",
        )
        .bind(c.job_id)
        .bind(c.attempt)
        .bind(c.epochs_done)
        .bind(c.mid_epoch)
        .bind(&c.checkpoint.sha256)
        .bind(c.checkpoint.size as i64)
        .bind(bytes)
        .bind(now_ms())
        .execute(&mut self.conn)
        .await?;
        debug!(job_id = c.job_id, attempt = c.attempt, epochs = c.epochs_done, mid_epoch = c.mid_epoch, "checkpoint stored");
        Ok(true)
    }

    async fn discard_checkpoint(&mut self, d: &CheckpointDiscard) -> Result<(), StoreError> {
        sqlx::query("DELETE FROM checkpoints WHERE job_id = ?1 AND sha256 = ?2")
            .bind(d.job_id)
            .bind(&d.checkpoint.sha256)
            .execute(&mut self.conn)
            .await?;
        sqlx::query(
            "UPDATE attempts SET resumed_from = NULL, resumed_epoch = NULL, resume_note = ?3
             WHERE job_id = ?1 AND attempt = ?2 AND worker_id = ?4",
        )
        .bind(d.job_id)
        .bind(d.attempt)
        .bind(&d.reason)
        .bind(&d.worker_id)
        .execute(&mut self.conn)
        .await?;
        warn!(job_id = d.job_id, attempt = d.attempt, reason = %d.reason, "checkpoint discarded: the job starts over");
        Ok(())
    }

    async fn sweep_id(&mut self, name: &str) -> Result<i64, StoreError> {
        sqlx::query_scalar("SELECT id FROM sweeps WHERE name = ?1")
            .bind(name)
            .fetch_optional(&mut self.conn)
            .await?
            .ok_or_else(|| StoreError::UnknownSweep(name.to_owned()))
    }

    async fn cancel(&mut self, sweep: &str) -> Result<u64, StoreError> {
        let id = self.sweep_id(sweep).await?;
        let now = now_ms();
        sqlx::query(
            "UPDATE attempts SET outcome = 'cancelled', ended_at = ?2
             WHERE outcome IS NULL
               AND job_id IN (SELECT id FROM jobs WHERE sweep_id = ?1 AND status = 'running')",
        )
        .bind(id)
        .bind(now)
        .execute(&mut self.conn)
        .await?;
        let r = sqlx::query(
            "UPDATE jobs SET status = 'cancelled', updated_at = ?2
             WHERE sweep_id = ?1 AND status IN ('queued', 'running', 'paused')",
        )
        .bind(id)
        .bind(now)
        .execute(&mut self.conn)
        .await?;
        info!(sweep, cancelled = r.rows_affected(), "sweep cancelled");
        Ok(r.rows_affected())
    }

    async fn retry(&mut self, sweep: &str, include_cancelled: bool) -> Result<u64, StoreError> {
        let id = self.sweep_id(sweep).await?;
        let r = sqlx::query(
            "UPDATE jobs SET status = 'queued', error = NULL, lost_attempts = 0, updated_at = ?2
             WHERE sweep_id = ?1 AND (status = 'failed' OR (?3 AND status = 'cancelled'))",
        )
        .bind(id)
        .bind(now_ms())
        .bind(include_cancelled)
        .execute(&mut self.conn)
        .await?;
        info!(sweep, requeued = r.rows_affected(), "sweep retried");
        Ok(r.rows_affected())
    }

    /// Ends an open attempt as `expired` or `lost` and re-queues its job, or fails it when
    /// the job has lost `max_attempts` attempts.
    async fn requeue_lost(
        &mut self,
        a: AttemptRef,
        worker_id: &str,
        outcome: &'static str,
        why: &str,
    ) -> Result<(), StoreError> {
        let now = now_ms();
        sqlx::query(
            "UPDATE attempts SET outcome = ?3, ended_at = ?4, error = ?5
             WHERE job_id = ?1 AND attempt = ?2 AND outcome IS NULL",
        )
        .bind(a.job_id)
        .bind(a.attempt)
        .bind(outcome)
        .bind(now)
        .bind(why)
        .execute(&mut self.conn)
        .await?;
        let row = sqlx::query(
            "UPDATE jobs SET lost_attempts = lost_attempts + 1, updated_at = ?2,
               status = CASE WHEN lost_attempts + 1 >= s.max_attempts THEN 'failed' ELSE 'queued' END,
               error = CASE WHEN lost_attempts + 1 >= s.max_attempts
                 THEN ?3 || '; gave up after ' || (lost_attempts + 1) || ' lost attempts (max_attempts = '
                      || s.max_attempts || ')'
                 ELSE error END
             FROM sweeps s
             WHERE jobs.id = ?1 AND jobs.status = 'running' AND s.id = jobs.sweep_id
             RETURNING jobs.status",
        )
        .bind(a.job_id)
        .bind(now)
        .bind(why)
        .fetch_optional(&mut self.conn)
        .await?;
        let status: Option<String> = row.map(|r| r.get(0));
        if status.as_deref() == Some("failed") {
            self.decide_job(a.job_id).await?;
        }
        info!(
            job_id = a.job_id,
            attempt = a.attempt,
            worker_id,
            reason = why,
            status = status.as_deref().unwrap_or("-"),
            "attempt {outcome}"
        );
        Ok(())
    }

    async fn expire(&mut self, now: i64) -> Result<Vec<AttemptRef>, StoreError> {
        let rows = sqlx::query(
            "SELECT job_id, attempt, worker_id FROM attempts
             WHERE outcome IS NULL AND deadline < ?1",
        )
        .bind(now)
        .fetch_all(&mut self.conn)
        .await?;
        let mut out = Vec::with_capacity(rows.len());
        for row in rows {
            let a = AttemptRef { job_id: row.get(0), attempt: row.get(1) };
            let worker: String = row.get(2);
            let why = format!("lease expired on attempt {} (worker `{worker}` stopped renewing it)", a.attempt);
            self.requeue_lost(a, &worker, "expired", &why).await?;
            out.push(a);
        }
        Ok(out)
    }

    async fn worker_gone(&mut self, worker_id: &str) -> Result<Vec<AttemptRef>, StoreError> {
        sqlx::query("UPDATE workers SET alive = 0 WHERE id = ?1").bind(worker_id).execute(&mut self.conn).await?;
        let rows = sqlx::query("SELECT job_id, attempt FROM attempts WHERE worker_id = ?1 AND outcome IS NULL")
            .bind(worker_id)
            .fetch_all(&mut self.conn)
            .await?;
        let mut out = Vec::with_capacity(rows.len());
        for row in rows {
            let a = AttemptRef { job_id: row.get(0), attempt: row.get(1) };
            let why = format!("worker `{worker_id}` disappeared during attempt {}", a.attempt);
            self.requeue_lost(a, worker_id, "lost", &why).await?;
            out.push(a);
        }
        Ok(out)
    }

    async fn worker_alive(&mut self, worker_id: &str, alive: bool) -> Result<(), StoreError> {
        sqlx::query("UPDATE workers SET alive = ?2, last_seen = ?3 WHERE id = ?1")
            .bind(worker_id)
            .bind(alive)
            .bind(now_ms())
            .execute(&mut self.conn)
            .await?;
        Ok(())
    }

    async fn recover(&mut self) -> Result<u64, StoreError> {
        let now = now_ms();
        // Repairs a hand-edited database; a no-op otherwise.
        sqlx::query(
            "UPDATE jobs SET status = 'queued', updated_at = ?1 WHERE status = 'running'
               AND NOT EXISTS (SELECT 1 FROM attempts a WHERE a.job_id = jobs.id AND a.outcome IS NULL)",
        )
        .bind(now)
        .execute(&mut self.conn)
        .await?;
        let r = sqlx::query("UPDATE attempts SET deadline = ?1 WHERE outcome IS NULL")
            .bind(now + self.lease_ms)
            .execute(&mut self.conn)
            .await?;
        sqlx::query("UPDATE workers SET alive = 0").execute(&mut self.conn).await?;
        self.backfill_requirements().await?;
        // Decisions are taken in the transaction that makes them possible; this finds none
        // to take unless the database was changed by hand (a retried or edited job).
        let searches: Vec<i64> = sqlx::query_scalar("SELECT id FROM sweeps WHERE prune IS NOT NULL")
            .fetch_all(&mut self.conn)
            .await?;
        for sweep_id in searches {
            self.decide(sweep_id).await?;
        }
        Ok(r.rows_affected())
    }

    /// Gives the jobs submitted by an older release their requirements.
    async fn backfill_requirements(&mut self) -> Result<(), StoreError> {
        let rows = sqlx::query("SELECT id, spec FROM jobs WHERE mem_bytes IS NULL").fetch_all(&mut self.conn).await?;
        let n = rows.len();
        for row in rows {
            let id: i64 = row.get(0);
            let text: String = row.get(1);
            let Ok(spec) = serde_json::from_str::<JobSpec>(&text) else { continue };
            let needs = dha_proto::Requirements::of(&spec);
            sqlx::query("UPDATE jobs SET needs_bf16 = ?2, mem_bytes = ?3, dataset = ?4 WHERE id = ?1")
                .bind(id)
                .bind(needs.bf16)
                .bind(needs.memory.bytes as i64)
                .bind(needs.dataset)
                .execute(&mut self.conn)
                .await?;
        }
        if n > 0 {
            info!(jobs = n, "requirements of jobs from an older release estimated");
        }
        Ok(())
    }
}

/// SQLite stores NaN as NULL anyway; be explicit about infinities too.
/// Where a trial's lease stops: at its next rung (a pause), at the rung it was pruned at (then
/// tested), or nowhere (past its last rung, it runs to its end).
fn until(prune: &Prune, spec: &JobSpec, rung: i64, pruned_rung: Option<i64>) -> Option<Until> {
    let rungs = prune.rungs(&spec.training);
    match pruned_rung {
        Some(k) => rungs.get(k as usize).map(|&checks| Until::Stop { checks }),
        None => rungs.get(rung as usize).map(|&checks| Until::Pause { checks }),
    }
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

mod erased {
    pub trait Json {
        fn to_json(&self) -> String;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> String {
            serde_json::to_string(self).expect("result data serialises")
        }
    }
}
