//! `dha model export | info | analyze`: the trained models a results database keeps, as files.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use dha_db::{Db, JobFilter, JobStatus};
use dha_exec::model_file::{self, READ_LIMIT, read_koopman, write_atomically};
use dha_koopman::artifact::{self, ModelFile};
use serde_json::{Value, json};

use crate::cli::out::{out, outln};

/// Work with trained models: export one from a results database, describe a model file, analyse
/// its Koopman spectrum
#[derive(Debug, Args)]
pub struct ModelArgs {
    #[command(subcommand)]
    pub command: ModelCommand,
}

#[derive(Debug, Subcommand)]
pub enum ModelCommand {
    Export(ExportArgs),
    Info(InfoArgs),
    Analyze(AnalyzeArgs),
}

/// Which result metric chooses the best model (lowest wins)
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum By {
    /// The paper's test metric
    StatePredLoss,
    /// The test mean squared error
    Mse,
    /// The best validation loss
    BestValLoss,
}

impl By {
    fn field(self) -> &'static str {
        match self {
            By::StatePredLoss => "state_pred_loss",
            By::Mse => "mse",
            By::BestValLoss => "best_val_loss",
        }
    }
}

/// Write the model a job was tested with (its best-validation parameters) to a safetensors
/// file: one job by id, or the best of a sweep's done jobs
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("which").required(true).args(["job", "best"])))]
pub struct ExportArgs {
    /// The results database
    #[arg(long, value_name = "FILE")]
    pub db: PathBuf,
    /// The job whose model to export (see `dha results`)
    #[arg(long, value_name = "ID")]
    pub job: Option<i64>,
    /// With --best: the sweep to choose from
    #[arg(long, value_name = "NAME", requires = "best")]
    pub sweep: Option<String>,
    /// The done job of --sweep with the lowest --by among those matching every --filter
    #[arg(long, requires = "sweep")]
    pub best: bool,
    /// With --best: only jobs whose parameter equals a value, e.g. --filter model=edae
    #[arg(long, value_name = "KEY=VALUE", requires = "best")]
    pub filter: Vec<String>,
    /// With --best: the metric to minimise
    #[arg(long, value_enum, default_value_t = By::StatePredLoss, requires = "best")]
    pub by: By,
    /// The file to write (a safetensors file; see docs/model-format.md)
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Describe a model file as a table (or JSON): kind, group, sizes, parameters, training and
/// test record, stability, and the job it came from
#[derive(Debug, Args)]
pub struct InfoArgs {
    #[arg(value_name = "MODEL.safetensors")]
    pub model: PathBuf,
    /// The header and the file's facts as JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

/// The Koopman operator's eigenvalues and modes (eigenvectors, in latent coordinates) per
/// isotypic subspace, as JSON, and with --out a figure of the eigenvalues in the complex plane
#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    #[arg(value_name = "MODEL.safetensors")]
    pub model: PathBuf,
    /// Also write spectrum.json and the figure eigenvalues.png / .svg / .json (its plotted
    /// numbers) into this directory
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

pub fn model(args: &ModelArgs) -> anyhow::Result<()> {
    match &args.command {
        ModelCommand::Export(a) => export(a),
        ModelCommand::Info(a) => info(a),
        ModelCommand::Analyze(a) => analyze(a),
    }
}

fn parse_filters(filters: &[String]) -> anyhow::Result<Vec<(String, String)>> {
    filters
        .iter()
        .map(|f| {
            f.split_once('=')
                .map(|(k, v)| (k.trim().to_owned(), v.trim().to_owned()))
                .with_context(|| format!("--filter {f}: expected KEY=VALUE, e.g. --filter model=edae"))
        })
        .collect()
}

fn export(args: &ExportArgs) -> anyhow::Result<()> {
    crate::cli::runtime::init_tracing("warn,zenoh=off");
    let (job, bytes, note) = crate::cli::runtime::runtime(2)?.block_on(async {
        let reader = Db::open(&args.db).await?;
        let chosen = match args.job {
            Some(id) => Ok((id, String::new())),
            None => {
                let sweep = args.sweep.clone().expect("clap requires --sweep with --best");
                let filter = JobFilter {
                    sweep: Some(sweep.clone()),
                    status: Some(JobStatus::Done),
                    equals: parse_filters(&args.filter)?,
                };
                let jobs = reader.jobs(&filter).await.context("query")?;
                let field = args.by.field();
                let best = jobs
                    .iter()
                    .filter(|j| j.model_sha256.is_some())
                    .filter_map(|j| Some((j, j.result.as_ref()?.get(field)?.as_f64()?)))
                    .filter(|(_, v)| v.is_finite())
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.id.cmp(&b.0.id)));
                match best {
                    Some((j, v)) => Ok((j.id, format!(" (the lowest {field} of {} done jobs: {v:.6})", jobs.len()))),
                    None if jobs.is_empty() => Err(anyhow::anyhow!("no done job of sweep `{sweep}` matches")),
                    None => Err(anyhow::anyhow!(
                        "none of the {} matching done jobs of sweep `{sweep}` has a model with a finite {field}",
                        jobs.len()
                    )),
                }
            }
        };
        let (job, note) = match chosen {
            Ok(c) => c,
            Err(e) => {
                reader.close().await;
                return Err(e);
            }
        };
        let model = reader.job_model(job).await;
        reader.close().await;
        match model.context("query")? {
            Ok((_, bytes)) => Ok((job, bytes, note)),
            Err(why) => Err(anyhow::anyhow!("{}: {why}", args.db.display())),
        }
    })?;
    // Checked as any reader would, before it is handed out.
    let file = artifact::load(&bytes, READ_LIMIT)
        .map_err(|e| anyhow::anyhow!("{}: the stored model of job {job} is unusable: {e}", args.db.display()))?;
    write_atomically(&args.out, &bytes)?;
    let what = match &file {
        ModelFile::Koopman(m) => {
            let r = &m.header.record;
            format!(
                "{} on {}, test state_pred_loss {}, spectral radius {}",
                m.kind_name(),
                m.header.group.name,
                r.state_pred_loss.map_or("-".into(), |v| format!("{v:.6}")),
                stability(r.spectral_radius, Some(r.test_horizon))
            )
        }
        ModelFile::Noop { payload, .. } => format!("a no-op job's stand-in model ({payload} payload bytes)"),
    };
    outln!("job {job}{note}: {what}\nwrote {} ({} bytes)", args.out.display(), bytes.len())?;
    Ok(())
}

/// `0.981 (stable)` or `1.034 (UNSTABLE: ...)`, with the growth over `horizon` steps when given.
pub fn stability(radius: Option<f64>, horizon: Option<usize>) -> String {
    match radius {
        None => "-".into(),
        Some(r) if artifact::is_unstable(r) => {
            let growth =
                horizon.map_or(String::new(), |h| format!("; x{:.3} over the {h}-step test horizon", r.powi(h as i32)));
            format!(
                "{r:.4} (UNSTABLE: an eigenvalue of K outside the unit circle, forecasts grow without bound{growth})"
            )
        }
        Some(r) => format!("{r:.4} (stable)"),
    }
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("-".to_owned(), |v| format!("{v:.6}"))
}

fn info(args: &InfoArgs) -> anyhow::Result<()> {
    let (file, size) = model_file::read(&args.model)?;
    let m = match file {
        ModelFile::Noop { header, payload, tensors_sha256 } => {
            if args.json {
                let v = json!({"kind": "noop", "file_bytes": size, "payload_bytes": payload, "tensors_sha256": tensors_sha256, "header": header});
                outln!("{}", serde_json::to_string_pretty(&v)?)?;
            } else {
                let rows = vec![
                    vec!["field".to_owned(), "value".to_owned()],
                    vec!["kind".into(), "noop (a no-op job's stand-in model)".into()],
                    vec!["payload".into(), format!("{payload} bytes")],
                    vec!["file".into(), format!("{} ({size} bytes)", args.model.display())],
                    vec!["job".into(), header.get("job").map(Value::to_string).unwrap_or_default()],
                ];
                out!("{}", crate::cli::table::render(&rows))?;
            }
            return Ok(());
        }
        ModelFile::Koopman(m) => *m,
    };
    let h = &m.header;
    if args.json {
        let v = json!({
            "file_bytes": size,
            "tensors_sha256": m.tensors_sha256,
            "unstable": h.record.unstable(),
            "header": h,
        });
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
        return Ok(());
    }
    let job = &h.job;
    let spec = job.get("spec");
    let subspaces = |s: &[artifact::SubspaceDesc]| {
        s.iter().map(|b| format!("{}x{}", b.irrep, b.multiplicity)).collect::<Vec<_>>().join(" ")
    };
    let r = &h.record;
    let mut rows = vec![vec!["field".to_owned(), "value".to_owned()]];
    let mut row = |k: &str, v: String| rows.push(vec![k.to_owned(), v]);
    row("kind", m.kind_name().to_owned());
    row("group", format!("{} (order {})", h.group.name, h.group.order));
    row("state", format!("{} dims: {}", h.sizes.state, subspaces(&h.isotypic.state)));
    row("latent", format!("{} dims: {}", h.sizes.latent, subspaces(&h.isotypic.latent)));
    row(
        "hidden",
        format!(
            "{} wide, {} layers per encoder and decoder, {:?}",
            h.sizes.hidden, h.config.layers, h.config.activation
        )
        .to_lowercase(),
    );
    row("parameters", h.sizes.params.to_string());
    row("precision", format!("{:?} training step", h.precision).to_lowercase());
    row(
        "standardised",
        if m.standardization.is_some() { "yes (mean and std in the file)".into() } else { "no".into() },
    );
    row("epochs", format!("{} (best validation at epoch {}, loss {})", r.epochs, r.best_epoch, fmt(r.best_val_loss)));
    row(
        "test state_pred_loss",
        format!("{} over {} windows of {} states", fmt(r.state_pred_loss), r.test_windows, r.test_horizon + 1),
    );
    row("test mse", fmt(r.mse));
    row("spectral radius", stability(r.spectral_radius, Some(r.test_horizon)));
    row("dt", format!("{} s", h.dt));
    row(
        "job",
        match (spec, job.get("config_hash").and_then(Value::as_str)) {
            (Some(s), Some(hash)) => format!(
                "{} seed {}, config_hash {}",
                s.get("system").and_then(|x| x.get("kind")).and_then(Value::as_str).unwrap_or("?"),
                s.get("seed").map(Value::to_string).unwrap_or_default(),
                &hash[..hash.len().min(16)]
            ),
            _ => job.to_string(),
        },
    );
    row("written by", format!("dha {}", h.dha_version));
    row("file", format!("{} ({size} bytes, tensors sha256 {}…)", args.model.display(), &m.tensors_sha256[..16]));
    out!("{}", crate::cli::table::render(&rows))?;
    Ok(())
}

fn analyze(args: &AnalyzeArgs) -> anyhow::Result<()> {
    let m = read_koopman(&args.model)?;
    let (dt, spectrum) = (m.header.dt, m.spectrum()?);
    let mut doc = m.spectrum_report()?;
    doc["model"] = json!(args.model.display().to_string());
    let text = serde_json::to_string_pretty(&doc)? + "\n";
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let json_path = dir.join("spectrum.json");
        std::fs::write(&json_path, &text).with_context(|| format!("cannot write {}", json_path.display()))?;
        let values: Vec<(f64, f64, String)> =
            spectrum.iter().flat_map(|s| s.eigenvalues.iter().map(|&(re, im)| (re, im, s.isotypic.clone()))).collect();
        let what = format!("{} on {}, {}", m.kind_name(), m.header.group.name, args.model.display());
        let figure = dha_experiments::spectrum::eigenvalue_figure(dir, "eigenvalues", &what, dt, &values)?;
        eprintln!("wrote {}, {} and {}", json_path.display(), figure.png.display(), figure.svg.display());
    }
    out!("{text}")?;
    Ok(())
}
