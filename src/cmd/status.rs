//! `dha status`: the sweeps and workers of a running coordinator.

use anyhow::Context;
use clap::Args;
use dha_proto::StatusReply;

use crate::cli::net::{NetArgs, client};
use crate::cli::out::{out, outln};
use crate::cli::runtime::{init_tracing, runtime};

/// Show the sweeps and workers of a running coordinator
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// Only this sweep
    #[arg(long, value_name = "NAME")]
    pub sweep: Option<String>,
    /// Print the status as JSON
    #[arg(long)]
    pub json: bool,
    /// Router endpoint of the coordinator
    #[arg(long, value_name = "ENDPOINT", env = "DHA_CONNECT")]
    pub connect: Vec<String>,
    #[command(flatten)]
    pub net: NetArgs,
}

pub fn status(args: &StatusArgs) -> anyhow::Result<()> {
    init_tracing("warn,zenoh=off");
    runtime(2)?.block_on(async {
        let client = client(&args.net, &args.connect).await?;
        let status = client.status(args.sweep.as_deref()).await;
        client.close().await;
        let status = status.context("status")?;
        if args.json {
            outln!("{}", status_json(&status))?;
        } else {
            out!("{}", status_table(&status))?;
        }
        Ok(())
    })
}

fn status_json(s: &StatusReply) -> serde_json::Value {
    serde_json::json!({
        "sweeps": s.sweeps.iter().map(|s| serde_json::json!({
            "name": s.name, "queued": s.counts.queued, "running": s.counts.running,
            "done": s.counts.done, "failed": s.counts.failed, "cancelled": s.counts.cancelled,
            "paused": s.counts.paused, "pruned": s.counts.pruned,
            "resumed": {"attempts": s.resumed.attempts, "epochs_saved": s.resumed.epochs_saved},
            "waiting": s.waiting.iter().map(|w| serde_json::json!({
                "jobs": w.jobs, "first_job": w.first_job, "reason": w.reason,
            })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
        "workers": s.workers.iter().map(|w| serde_json::json!({
            "worker_id": w.worker_id, "host": w.host, "slots": w.slots, "alive": w.alive,
            "running": w.running, "completed": w.completed, "capabilities": w.capabilities,
        })).collect::<Vec<_>>(),
        "models": {"stored": s.models.models, "bytes": s.models.bytes, "results_with_model": s.models.results_with_model},
    })
}

/// `1234567 bytes, 1.2 MiB`.
fn bytes(n: u64) -> String {
    let mib = n as f64 / f64::from(1 << 20);
    if mib >= 0.1 { format!("{n} bytes, {mib:.1} MiB") } else { format!("{n} bytes") }
}

fn status_table(s: &StatusReply) -> String {
    // A search's columns only when one is in the table: grids' tables stay as they were.
    let search = s.sweeps.iter().any(|sw| sw.counts.paused + sw.counts.pruned > 0);
    let mut header = vec!["sweep".to_owned(), "queued".into(), "running".into()];
    if search {
        header.push("paused".into());
    }
    header.extend(["done".to_owned(), "failed".into(), "cancelled".into()]);
    if search {
        header.push("pruned".into());
    }
    header.push("resumed".into());
    let mut rows = vec![header];
    for sw in &s.sweeps {
        let c = &sw.counts;
        let mut row = vec![sw.name.clone(), c.queued.to_string(), c.running.to_string()];
        if search {
            row.push(c.paused.to_string());
        }
        row.extend([c.done.to_string(), c.failed.to_string(), c.cancelled.to_string()]);
        if search {
            row.push(c.pruned.to_string());
        }
        row.push(match sw.resumed {
            r if r.attempts == 0 => "0".to_owned(),
            r => format!("{} ({} epochs saved)", r.attempts, r.epochs_saved),
        });
        rows.push(row);
    }
    let mut out = crate::cli::table::render(&rows);
    for sw in &s.sweeps {
        for w in &sw.waiting {
            let jobs = if w.jobs == 1 { format!("job {}", w.first_job) } else { format!("{} jobs (from job {})", w.jobs, w.first_job) };
            out.push_str(&format!("{}: {jobs} waiting: {}\n", sw.name, w.reason));
        }
    }
    let mut workers = vec![vec![
        "worker".to_owned(),
        "host".into(),
        "slots".into(),
        "alive".into(),
        "running".into(),
        "completed".into(),
        "cpu".into(),
        "memory".into(),
        "datasets".into(),
    ]];
    for w in &s.workers {
        let (cpu, memory, datasets) = match &w.capabilities {
            Some(c) => (
                format!("{}{}, {} cores", c.f32_isa, c.bf16.as_ref().map(|b| format!(" + {b}")).unwrap_or_default(), c.cores),
                dha_proto::memory::bytes(c.max_memory),
                c.datasets.len().to_string(),
            ),
            None => ("-".to_owned(), "-".to_owned(), "-".to_owned()),
        };
        workers.push(vec![
            w.worker_id.clone(),
            w.host.clone(),
            w.slots.to_string(),
            if w.alive { "yes" } else { "no" }.into(),
            w.running.to_string(),
            w.completed.to_string(),
            cpu,
            memory,
            datasets,
        ]);
    }
    out.push('\n');
    out.push_str(&crate::cli::table::render(&workers));
    let m = &s.models;
    out.push_str(&format!(
        "\nmodels: {} stored ({}) for {} results (identical models are stored once)\n",
        m.models,
        bytes(m.bytes),
        m.results_with_model
    ));
    out
}
