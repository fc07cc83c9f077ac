//! `dha results`: jobs and their results from a results database, read-only.

use std::collections::{BTreeSet, HashMap, HashSet};
use std::path::PathBuf;

use crate::cli::out::out;
use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use dha_db::{Db, DbError, FilterError, JobFilter, JobRecord, JobStatus};
use serde_json::{Map, Value, json};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Aligned columns: the parameters that differ between the jobs shown, and the metric
    Table,
    /// Every parameter and the scalar result fields
    Csv,
    /// One array, one object per job: its parameters, status and result (null until done)
    Json,
}

/// List jobs and results from a results database (opened read-only; works while a
/// coordinator runs)
#[derive(Debug, Args)]
pub struct ResultsArgs {
    /// The results database
    #[arg(long, value_name = "FILE")]
    pub db: PathBuf,
    /// Only this sweep
    #[arg(long, value_name = "NAME")]
    pub sweep: Option<String>,
    /// Only jobs whose parameter equals a value, e.g. --filter group=C5 --filter
    /// train_ratio=0.5 (keys: any job parameter such as model, group, state_dim, latent_ratio,
    /// noise_level, train_ratio, seed, or a path like training.lr; and where a result was
    /// computed: host, release, isa (e.g. avx2, avx512+amx-bf16), threads)
    #[arg(long, value_name = "KEY=VALUE")]
    pub filter: Vec<String>,
    /// Only jobs in this state
    #[arg(long, value_name = "STATUS", value_parser = ["queued", "running", "paused", "done", "pruned", "failed", "cancelled"])]
    pub status: Option<String>,
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Only the trial a model search chose in each bracket: the lowest best validation loss
    /// among its trials that ran to their end (a table also says what the sweep's attempts cost
    /// in CPU time)
    #[arg(long)]
    pub chosen: bool,
}

pub fn results(args: &ResultsArgs) -> anyhow::Result<()> {
    crate::cli::runtime::init_tracing("warn,zenoh=off");
    let mut equals = Vec::new();
    for f in &args.filter {
        let Some((k, v)) = f.split_once('=') else {
            bail!("--filter {f}: expected KEY=VALUE, e.g. --filter model=edae");
        };
        equals.push((k.trim().to_owned(), v.trim().to_owned()));
    }
    let status = args.status.as_deref().map(JobStatus::parse);
    let filter = JobFilter { sweep: args.sweep.clone(), status, equals };
    let (jobs, costs) = crate::cli::runtime::runtime(2)?.block_on(async {
        let reader = Db::open(&args.db).await?;
        let jobs = reader.jobs(&filter).await;
        let mut costs = Vec::new();
        if args.chosen
            && let Ok(jobs) = &jobs
        {
            let sweeps: BTreeSet<&str> = jobs.iter().filter(|j| j.trial.is_some()).map(|j| j.sweep.as_str()).collect();
            for s in sweeps {
                costs.push((s.to_owned(), reader.sweep_cpu_seconds(s).await?));
            }
        }
        reader.close().await;
        let jobs = jobs
            .map_err(|e| match e {
                DbError::Filter(FilterError::UnknownKey { key, known }) => {
                    anyhow::anyhow!("unknown filter key `{key}`; use one of {}", known.join(", "))
                }
                other => anyhow::Error::from(other),
            })
            .context("query")?;
        anyhow::Ok((jobs, costs))
    })?;
    let jobs = if args.chosen {
        if !jobs.iter().any(|j| j.trial.is_some()) {
            bail!("--chosen: no job shown is a trial of a model search (a sweep with a [search] section)");
        }
        let chosen = dha_db::table::chosen(&jobs);
        jobs.into_iter().enumerate().filter(|(i, _)| chosen.contains(i)).map(|(_, j)| j).collect()
    } else {
        jobs
    };
    let text = match args.format {
        Format::Json => {
            let all: Vec<Value> = jobs.iter().map(to_json).collect();
            serde_json::to_string_pretty(&all)? + "\n"
        }
        Format::Csv => {
            let (header, rows) = dha_db::table::results_table(&jobs);
            let mut cells = vec![header];
            cells.extend(rows.iter().map(|r| r.iter().map(|v| cell(Some(v))).collect()));
            crate::cli::table::csv(&cells)
        }
        Format::Table => {
            let mut text = if jobs.is_empty() {
                "no jobs match\n".to_owned()
            } else {
                crate::cli::table::render(&narrow_rows(&jobs))
            };
            for (sweep, (seconds, attempts)) in &costs {
                text.push_str(&format!(
                    "{sweep}: {attempts} attempts, {:.0} CPU seconds ({:.3} CPU-hours)\n",
                    seconds,
                    seconds / 3600.0
                ));
            }
            text
        }
    };
    out!("{text}")?;
    Ok(())
}

/// One JSON object: the job fields, the parameters flat, and `result` (null until done).
fn to_json(j: &JobRecord) -> Value {
    let mut m = Map::new();
    m.insert("job_id".into(), json!(j.id));
    m.insert("sweep".into(), json!(j.sweep));
    m.insert("status".into(), json!(j.status.as_str()));
    m.insert("seed".into(), json!(j.seed));
    m.insert("config_hash".into(), json!(j.config_hash));
    m.insert("attempts".into(), json!(j.attempts));
    m.insert("error".into(), json!(j.error));
    for (k, v) in &j.params {
        m.insert((*k).into(), v.clone());
    }
    m.insert("worker_id".into(), json!(j.worker_id));
    m.insert("result_attempt".into(), json!(j.result_attempt));
    m.insert("model_sha256".into(), json!(j.model_sha256));
    // The result's attempt continued from a checkpoint of an earlier attempt.
    m.insert("resumed".into(), json!(j.resumed.map(|r| json!({"from_attempt": r.from_attempt, "epoch": r.epoch}))));
    m.insert(
        "provenance".into(),
        json!(
            j.provenance
                .as_ref()
                .map(|p| json!({"host": p.host, "release": p.release, "isa": p.isa, "threads": p.threads}))
        ),
    );
    if let Some(t) = &j.trial {
        // A search's trial: where it competed, the rungs it reached, where and why it was pruned.
        m.insert("bracket".into(), json!(t.bracket));
        m.insert("trial".into(), json!(t.trial));
        m.insert("rungs".into(), json!(t.rungs));
        m.insert("pruned_at_check".into(), json!(t.pruned.as_ref().map(|p| p.checks)));
        m.insert("pruned_at_epoch".into(), json!(t.pruned.as_ref().map(|p| p.epoch)));
        m.insert("pruned_why".into(), json!(t.pruned.as_ref().map(|p| p.why())));
        m.insert("pruned_basis".into(), t.pruned.as_ref().map_or(Value::Null, |p| p.basis.clone()));
    }
    m.insert("result".into(), j.result.clone().unwrap_or(Value::Null));
    Value::Object(m)
}

fn cell(v: Option<&Value>) -> String {
    match v {
        None | Some(Value::Null) => String::new(),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Number(n)) => match n.as_f64() {
            Some(f) if n.is_f64() => format_float(f),
            _ => n.to_string(),
        },
        Some(other) => other.to_string(),
    }
}

fn format_float(f: f64) -> String {
    if f != 0.0 && (f.abs() < 1e-3 || f.abs() >= 1e6) {
        format!("{f:.4e}")
    } else {
        let s = format!("{f:.6}");
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

/// The table of `dha results`: a header and one row per job with the parameters that differ
/// between the jobs shown, the metric, the model and where it ran (the CSV is
/// `dha_db::table::results_table`, every column).
fn narrow_rows(jobs: &[JobRecord]) -> Vec<Vec<String>> {
    // Every parameter some job has, in the order they first appear; each job's cells by name.
    let mut params: Vec<&'static str> = Vec::new();
    let mut seen: HashSet<&'static str> = HashSet::new();
    let cells: Vec<HashMap<&'static str, String>> =
        jobs.iter().map(|j| j.params.iter().map(|(k, v)| (*k, cell(Some(v)))).collect()).collect();
    for j in jobs {
        for (k, _) in &j.params {
            if seen.insert(k) {
                params.push(k);
            }
        }
    }
    let cell_of = |i: usize, p: &str| cells[i].get(p).cloned().unwrap_or_default();
    params.retain(|k| {
        let distinct: BTreeSet<String> = (0..jobs.len()).map(|i| cell_of(i, k)).collect();
        distinct.len() > 1
    });
    let mut header: Vec<String> = ["job_id", "sweep", "status", "seed"].iter().map(|s| (*s).to_owned()).collect();
    // A search's trials: their number, and where and why a pruned one stopped; the validation
    // loss it is chosen by.
    let search = jobs.iter().any(|j| j.trial.is_some());
    let results: &[&str] =
        if search { &["state_pred_loss", "mse", "best_val_loss"] } else { &dha_db::table::RESULT_FIELDS[..2] };
    if search {
        header.extend(["trial".to_owned(), "pruned".to_owned()]);
    }
    header.extend(params.iter().map(|p| (*p).to_owned()));
    header.extend(results.iter().map(|r| (*r).to_owned()));
    header.push("spectral_radius".into());
    header.push("model".into());
    // Shown only when some job's result came from a resumed attempt, or says where it ran.
    let resumed = jobs.iter().any(|j| j.resumed.is_some());
    if resumed {
        header.push("resumed".into());
    }
    let ran_on = jobs.iter().any(|j| j.provenance.is_some());
    if ran_on {
        header.push("ran_on".into());
    }
    header.push("error".into());
    let mut out = vec![header];
    for (i, j) in jobs.iter().enumerate() {
        let mut row = vec![j.id.to_string(), j.sweep.clone(), j.status.to_string(), j.seed.to_string()];
        if search {
            let t = j.trial.as_ref();
            row.push(t.map_or(String::new(), |t| t.trial.to_string()));
            row.push(
                t.and_then(|t| t.pruned.as_ref())
                    .map_or(String::new(), |p| format!("check {} (epoch {}): {}", p.checks, p.epoch, p.why())),
            );
        }
        for p in &params {
            row.push(cell_of(i, p));
        }
        for r in results {
            row.push(cell(j.result.as_ref().and_then(|v| v.get(*r))));
        }
        let radius = j.result.as_ref().and_then(|v| v.get("spectral_radius")).and_then(Value::as_f64);
        row.push(match radius {
            Some(r) if dha_koopman::artifact::is_unstable(r) => format!("{} UNSTABLE", format_float(r)),
            Some(r) => format_float(r),
            None => String::new(),
        });
        row.push(j.model_sha256.as_ref().map_or(String::new(), |sha| format!("{}…", &sha[..sha.len().min(12)])));
        if resumed {
            row.push(
                j.resumed.map(|r| format!("epoch {} from attempt {}", r.epoch, r.from_attempt)).unwrap_or_default(),
            );
        }
        if ran_on {
            row.push(j.provenance.as_ref().map_or(String::new(), |p| format!("{} {} x{}", p.host, p.isa, p.threads)));
        }
        row.push(j.error.clone().unwrap_or_default());
        out.push(row);
    }
    out
}
