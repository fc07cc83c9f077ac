//! `dha_experiments::render` against real SQLite databases built with the coordinator's own
//! migrations, holding the real sweep files and plausible results.
//!
//! Set `DHA_FIGURES_KEEP=DIR` to keep the figures of `renders_every_paper_sweep` in DIR and
//! its database in DIR.db.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dha_experiments::paper::published;
use dha_experiments::{FigureOptions, Report, render};
use dha_proto::{
    Eigenvalue, EnergyDecomposition, EnergyShare, JobResult, JobSpec, ModelKind, ObservableError, Sweep, SystemSpec,
};
use sqlx::sqlite::{SqliteConnectOptions, SqliteConnection, SqliteJournalMode};
use sqlx::{Connection, Executor};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn sweep_source(name: &str) -> String {
    let path = repo().join("experiments/sweeps").join(format!("{name}.toml"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A results database with the coordinator's schema, in WAL mode like the coordinator's.
async fn create_db(path: &Path) -> SqliteConnection {
    let options =
        SqliteConnectOptions::new().filename(path).create_if_missing(true).journal_mode(SqliteJournalMode::Wal);
    let mut conn = SqliteConnection::connect_with(&options).await.unwrap();
    dha_db::MIGRATOR.run(&mut conn).await.unwrap();
    conn.execute(
        "INSERT INTO workers (id, host, pid, slots, release, first_seen, last_seen)
         VALUES ('w1', 'test', 1, 2, 'test', 0, 0)",
    )
    .await
    .unwrap();
    conn
}

/// What to store for one job of a sweep.
enum Outcome {
    Done(Box<JobResult>),
    Failed(&'static str),
    Queued,
    Running,
}

async fn insert_sweep(
    conn: &mut SqliteConnection,
    name: &str,
    source: &str,
    jobs: &[JobSpec],
    outcome: impl Fn(usize, &JobSpec) -> Outcome,
) {
    let sweep = Sweep::parse(&format!("{name}.toml"), source).unwrap();
    let mut tx = conn.begin().await.unwrap();
    let sweep_id: i64 = sqlx::query_scalar(
        "INSERT INTO sweeps (name, description, file_name, source, max_attempts, created_at)
         VALUES (?1, ?2, ?3, ?4, 3, 0) RETURNING id",
    )
    .bind(name)
    .bind(&sweep.description)
    .bind(format!("experiments/sweeps/{name}.toml"))
    .bind(source)
    .fetch_one(&mut *tx)
    .await
    .unwrap();
    for (i, job) in jobs.iter().enumerate() {
        let outcome = outcome(i, job);
        let status = match &outcome {
            Outcome::Done(_) => "done",
            Outcome::Failed(_) => "failed",
            Outcome::Queued => "queued",
            Outcome::Running => "running",
        };
        let error = match &outcome {
            Outcome::Failed(e) => Some(*e),
            _ => None,
        };
        let job_id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (sweep_id, config_hash, seed, status, attempts, error, spec,
               created_at, updated_at)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, 0, 0) RETURNING id",
        )
        .bind(sweep_id)
        .bind(job.config_hash())
        .bind(job.seed as i64)
        .bind(status)
        .bind(i64::from(!matches!(outcome, Outcome::Queued)))
        .bind(error)
        .bind(serde_json::to_string(job).unwrap())
        .fetch_one(&mut *tx)
        .await
        .unwrap();
        if matches!(outcome, Outcome::Queued) {
            continue;
        }
        sqlx::query(
            "INSERT INTO attempts (job_id, attempt, worker_id, started_at, deadline, ended_at, outcome)
             VALUES (?1, 1, 'w1', 0, 1, ?2, ?3)",
        )
        .bind(job_id)
        .bind(if matches!(outcome, Outcome::Running) { None } else { Some(1_i64) })
        .bind(match outcome {
            Outcome::Done(_) => Some("done"),
            Outcome::Failed(_) => Some("failed"),
            _ => None,
        })
        .execute(&mut *tx)
        .await
        .unwrap();
        if let Outcome::Done(r) = &outcome {
            sqlx::query(
                "INSERT INTO results (job_id, attempt, worker_id, state_pred_loss, mse, epochs,
                   best_epoch, best_val_loss, train_seconds, params, state_dim, latent_dim, hidden,
                   dt, pred_loss_per_step, eigenvalues, observables, energy, result, completed_at)
                 VALUES (?1, 1, 'w1', ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14,
                   ?15, ?16, ?17, 1)",
            )
            .bind(job_id)
            .bind(r.state_pred_loss)
            .bind(r.mse)
            .bind(r.epochs)
            .bind(r.best_epoch)
            .bind(r.best_val_loss)
            .bind(r.train_seconds)
            .bind(r.params as i64)
            .bind(r.state_dim)
            .bind(r.latent_dim)
            .bind(r.hidden)
            .bind(r.dt)
            .bind(json(&r.pred_loss_per_step))
            .bind(json(&r.eigenvalues))
            .bind(json(&r.observables))
            .bind(r.energy.as_ref().map(json))
            .bind(json(&**r))
            .execute(&mut *tx)
            .await
            .unwrap();
        }
    }
    tx.commit().await.unwrap();
}

fn json<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_string(value).unwrap()
}

/// A deterministic number in [-1, 1] from a job's settings and seed.
fn jitter(job: &JobSpec, salt: u64) -> f64 {
    let hash = job.config_hash();
    let mut h: u64 = salt.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ job.seed.wrapping_mul(0xBF58_476D);
    for b in hash.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01B3);
    }
    (h % 10_000) as f64 / 5_000.0 - 1.0
}

const ISOTYPIC_K4XC2: [&str; 8] = ["trivial", "iso1", "iso2", "iso3", "iso4", "iso5", "iso6", "iso7"];
const OBSERVABLES: [(&str, f64); 6] = [
    ("joint_pos", 0.08),
    ("joint_vel", 1.6),
    ("base_z", 0.004),
    ("base_vel", 0.07),
    ("base_ori", 0.02),
    ("base_ang_vel", 0.3),
];

/// Plausible numbers: eDAE beats DAE_aug beats DAE, more data and a bigger latent space help,
/// noise and state dimension hurt; seeds scatter by about 10%.
fn fake_result(job: &JobSpec) -> JobResult {
    let model = match job.model.kind {
        ModelKind::Dae => 1.0,
        ModelKind::DaeAug => 0.75,
        ModelKind::Edae => 0.45,
    };
    let group = match job.group() {
        Some("C10") | Some("K4xC2") => 0.85,
        Some("K4") => 0.92,
        _ => 1.0,
    };
    let latent = (1.0 + 1.0 / job.model.latent_ratio) / 2.0;
    let (state_dim, base, dt, train_ratio) = match &job.system {
        SystemSpec::Linear { state_dim, noise_level, train_ratio, .. } => (
            *state_dim,
            0.08 * (*state_dim as f64 / 30.0).powf(if job.model.kind == ModelKind::Edae { 0.2 } else { 0.7 })
                * (1.0 + 0.25 * *noise_level as f64),
            0.05,
            *train_ratio,
        ),
        SystemSpec::MiniCheetah { train_ratio, .. } => (46, 1.2, 0.003, *train_ratio),
        SystemSpec::Trajectories { train_ratio, .. } => (30, 0.2, 0.055, *train_ratio),
        SystemSpec::Noop { .. } => (1, 1.0, 1.0, 1.0),
    };
    let error = base * model * group * latent * train_ratio.powf(-0.45) * (1.0 + 0.12 * jitter(job, 1));
    let steps = job.training.test_horizon + 1;
    let per_step: Vec<f64> = (0..steps)
        .map(|t| error * (0.35 + 1.3 * t as f64 / steps as f64) * (1.0 + 0.03 * jitter(job, t as u64)))
        .collect();
    let latent_dim = job.latent_dim(state_dim);
    let eigenvalues = (0..latent_dim)
        .map(|i| {
            let r = 0.93 + 0.065 * (0.5 + 0.5 * jitter(job, 100 + i as u64));
            let theta = 0.35 * jitter(job, 1000 + i as u64);
            Eigenvalue {
                re: r * theta.cos(),
                im: r * theta.sin(),
                isotypic: if job.model.kind == ModelKind::Edae {
                    ISOTYPIC_K4XC2[i % 5].to_owned()
                } else {
                    "all".to_owned()
                },
            }
        })
        .collect();
    let mini_cheetah = matches!(job.system, SystemSpec::MiniCheetah { .. });
    let observables = if mini_cheetah {
        OBSERVABLES
            .iter()
            .enumerate()
            .map(|(k, (name, scale))| {
                let e = scale * model * group * (1.0 + 0.1 * jitter(job, 50 + k as u64));
                ObservableError { name: (*name).to_owned(), mse: e * e / 3.0, mean_error: e }
            })
            .collect()
    } else {
        Vec::new()
    };
    let energy = mini_cheetah.then(|| {
        let frames = 600;
        let n = 4;
        let raw: Vec<Vec<f64>> = (0..n)
            .map(|k| {
                (0..frames)
                    .map(|t| {
                        let t = t as f64 * 0.003;
                        let w = [3.0, 1.2, 0.4, 0.15][k];
                        w * (1.0 + 0.6 * (t * (2.0 + k as f64) * 3.1).sin()).max(0.05)
                    })
                    .collect()
            })
            .collect();
        let subspaces = (0..n)
            .map(|k| EnergyShare {
                isotypic: ISOTYPIC_K4XC2[k].to_owned(),
                share: (0..frames).map(|t| raw[k][t] / (0..n).map(|j| raw[j][t]).sum::<f64>()).collect(),
            })
            .collect();
        EnergyDecomposition { energy: "joint kinetic energy".to_owned(), dt: 0.003, subspaces }
    });
    JobResult {
        state_pred_loss: error,
        mse: error * error / state_dim as f64,
        pred_loss_per_step: per_step,
        dt,
        epochs: 40,
        best_epoch: 30,
        best_val_loss: error * 0.9,
        train_seconds: 12.5,
        params: 12345,
        state_dim: state_dim as u32,
        latent_dim: latent_dim as u32,
        hidden: job.effective_hidden(state_dim) as u32,
        eigenvalues,
        observables,
        energy,
        spectral_radius: None,
        resumed_epochs: None,
    }
}

fn done(job: &JobSpec) -> Outcome {
    Outcome::Done(Box::new(fake_result(job)))
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}: not a PNG", path.display());
    // Walk the chunks: lengths consistent, IHDR first, IDAT present, IEND last.
    let mut at = 8;
    let mut kinds = Vec::new();
    let mut idat = 0;
    while at + 12 <= bytes.len() {
        let len = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let kind = String::from_utf8_lossy(&bytes[at + 4..at + 8]).into_owned();
        assert!(at + 12 + len <= bytes.len(), "{}: truncated chunk", path.display());
        if kind == "IDAT" {
            idat += len;
        }
        kinds.push(kind);
        at += 12 + len;
    }
    assert_eq!(at, bytes.len(), "{}: trailing bytes", path.display());
    assert_eq!(kinds.first().map(String::as_str), Some("IHDR"));
    assert_eq!(kinds.last().map(String::as_str), Some("IEND"));
    // A white canvas compresses to almost nothing; a chart with text and lines does not.
    assert!(idat > 20_000, "{}: only {idat} bytes of image data", path.display());
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

/// The SVG's text, checked to be one balanced `<svg>` element.
fn svg_text(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut stack: Vec<String> = Vec::new();
    let mut roots = 0;
    let mut rest = text.as_str();
    while let Some(open) = rest.find('<') {
        let close = rest[open..].find('>').expect("unclosed tag") + open;
        let tag = &rest[open + 1..close];
        rest = &rest[close + 1..];
        if tag.starts_with('?') || tag.starts_with('!') {
            continue;
        }
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(stack.pop().as_deref(), Some(name.trim()), "{}", path.display());
        } else if !tag.ends_with('/') {
            let name = tag.split_whitespace().next().unwrap_or("").to_owned();
            if stack.is_empty() {
                roots += 1;
                assert_eq!(name, "svg");
            }
            stack.push(name);
        } else if stack.is_empty() {
            panic!("{}: element outside <svg>", path.display());
        }
    }
    assert!(stack.is_empty(), "{}: unclosed {stack:?}", path.display());
    assert_eq!(roots, 1);
    text
}

fn figure_names(report: &Report, sweep: &str) -> Vec<String> {
    report
        .sweeps
        .iter()
        .find(|s| s.name == sweep)
        .unwrap_or_else(|| panic!("no {sweep} in the report"))
        .figures
        .iter()
        .map(|f| f.stem.clone())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn renders_every_paper_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let (db, out) = match std::env::var_os("DHA_FIGURES_KEEP") {
        Some(d) => {
            let out = PathBuf::from(d);
            let db = out.with_extension("db");
            for stale in [db.clone(), db.with_extension("db-wal"), db.with_extension("db-shm")] {
                std::fs::remove_file(stale).ok();
            }
            (db, out)
        }
        None => (dir.path().join("results.db"), dir.path().join("figures")),
    };
    // The writer stays open during rendering, as a running coordinator would.
    let mut writer = create_db(&db).await;
    let mut jobs_of = BTreeMap::new();
    for name in [
        "quickstart",
        "fig2a_sample_efficiency",
        "fig2b_state_dimension",
        "fig2c_latent_dimension",
        "fig2d_noise",
        "fig3a_sample_efficiency",
        "fig3b_prediction_horizon",
        "fig3c_latent_dimension",
        "fig3d_observables",
    ] {
        let source = sweep_source(name);
        let sweep = Sweep::parse(name, &source).unwrap();
        jobs_of.insert(name, sweep.jobs.len());
        match name {
            // Nothing done yet.
            "fig2b_state_dimension" => {
                insert_sweep(&mut writer, name, &source, &sweep.jobs, |_, _| Outcome::Queued).await
            }
            // Half the seeds, and the largest latent ratio not started.
            "fig2c_latent_dimension" => {
                insert_sweep(&mut writer, name, &source, &sweep.jobs, |_, j| {
                    if j.model.latent_ratio == 8.0 {
                        Outcome::Queued
                    } else if j.seed < 2 {
                        done(j)
                    } else {
                        Outcome::Running
                    }
                })
                .await
            }
            // Some failures and a few still queued.
            "fig3a_sample_efficiency" => {
                insert_sweep(&mut writer, name, &source, &sweep.jobs, |i, j| match i % 11 {
                    3 => Outcome::Failed("training diverged: loss is NaN at epoch 12"),
                    7 => Outcome::Queued,
                    _ => done(j),
                })
                .await
            }
            // One diverged run: its NaN metric is stored as null and left out of the mean.
            "fig2d_noise" => {
                insert_sweep(&mut writer, name, &source, &sweep.jobs, |i, j| {
                    let mut r = fake_result(j);
                    if i == 5 {
                        r.state_pred_loss = f64::NAN;
                    }
                    Outcome::Done(Box::new(r))
                })
                .await
            }
            _ => insert_sweep(&mut writer, name, &source, &sweep.jobs, |_, j| done(j)).await,
        }
    }

    let report = render(&db, &out, &FigureOptions::default()).await.unwrap();
    let text = report.to_string();
    println!("{text}");
    drop(writer);

    let expect = [
        ("quickstart", vec!["quickstart", "quickstart_eigenvalues"]),
        ("fig2a_sample_efficiency", vec!["fig2a_sample_efficiency", "fig2a_sample_efficiency_eigenvalues"]),
        ("fig2b_state_dimension", vec![]),
        ("fig2c_latent_dimension", vec!["fig2c_latent_dimension", "fig2c_latent_dimension_eigenvalues"]),
        (
            "fig3a_sample_efficiency",
            vec!["fig3a_sample_efficiency", "fig3a_sample_efficiency_energy", "fig3a_sample_efficiency_eigenvalues"],
        ),
        (
            "fig3b_prediction_horizon",
            vec!["fig3b_prediction_horizon", "fig3b_prediction_horizon_energy", "fig3b_prediction_horizon_eigenvalues"],
        ),
        (
            "fig3d_observables",
            vec![
                "fig3d_observables",
                "fig3d_observables_energy_flat",
                "fig3d_observables_energy_uneven_hard_squares",
                "fig3d_observables_eigenvalues",
            ],
        ),
    ];
    for (sweep, stems) in &expect {
        assert_eq!(&figure_names(&report, sweep), stems, "{sweep}");
    }
    assert!(
        text.contains("fig2b_state_dimension: 0 of 80 jobs done (80 pending), skipped: no done results yet"),
        "{text}"
    );

    let index = std::fs::read_to_string(out.join("index.html")).unwrap();
    let mut all = 0;
    for sweep in &report.sweeps {
        assert!(index.contains(&format!("<h2>{}</h2>", sweep.name)), "{}", sweep.name);
        for figure in &sweep.figures {
            all += 1;
            let (w, h) = png_size(&figure.png);
            assert!((900..=4000).contains(&w) && (500..=3000).contains(&h), "{}: {w}x{h}", figure.stem);
            let svg = svg_text(&figure.svg);
            assert!(svg.contains(&format!("width=\"{w}\"")) && svg.contains(&format!("height=\"{h}\"")));
            assert!(index.contains(&format!("src=\"{}.png\"", figure.stem)), "{}", figure.stem);
            assert!(index.contains(&format!("href=\"{}.svg\"", figure.stem)), "{}", figure.stem);
        }
    }
    assert_eq!(all, 21);
    assert!(index.contains("dha figures --db"));
    assert!(index.contains("--sweep fig3a_sample_efficiency"));

    // Axis labels and legend entries are text in the SVGs.
    let fig2a = svg_text(&out.join("fig2a_sample_efficiency.svg"));
    for needle in [
        "fraction of the 118 training trajectories used (train_ratio)",
        "test state prediction error",
        "DAE C5",
        "eDAE C10",
        "band: min to max over seeds",
        "Sample efficiency",
    ] {
        assert!(fig2a.contains(needle), "fig2a lacks {needle:?}");
    }
    let fig3a = svg_text(&out.join("fig3a_sample_efficiency.svg"));
    for needle in [
        "fraction of the training recording used (train_ratio)",
        "DAE K4xC2",
        "DAE_aug K4",
        "eDAE C2",
        "mean +- 1 sample std",
        "partial: ",
    ] {
        assert!(fig3a.contains(needle), "fig3a lacks {needle:?}");
    }
    let fig3b = svg_text(&out.join("fig3b_prediction_horizon.svg"));
    assert!(fig3b.contains("prediction time (s)") && fig3b.contains("eDAE K4xC2"));
    let fig3d = svg_text(&out.join("fig3d_observables.svg"));
    for needle in ["joint_pos [rad]", "terrain = uneven_hard_squares", "base_vel [m/s]", "DAE_aug C2"] {
        assert!(fig3d.contains(needle), "fig3d lacks {needle:?}");
    }
    let energy = svg_text(&out.join("fig3b_prediction_horizon_energy.svg"));
    assert!(energy.contains("joint kinetic energy") && energy.contains("iso3"));
    assert!(energy.contains("eDAE, K4xC2, flat, seed 1"), "names its job");
    let eigen = svg_text(&out.join("fig3d_observables_eigenvalues.svg"));
    assert!(eigen.contains("Re(lambda)") && eigen.contains("trivial ("));

    // Partial sweeps say what is missing.
    let notes = |name: &str| report.sweeps.iter().find(|s| s.name == name).unwrap().notes.join("\n");
    let c = notes("fig2c_latent_dimension");
    assert!(c.contains("4 of 24 points have no done run yet"), "{c}");
    assert!(c.contains("20 points have fewer than 4 seeds done"), "{c}");
    let a = notes("fig3a_sample_efficiency");
    assert!(a.contains("15 failed jobs: \"training diverged: loss is NaN at epoch 12\" (jobs "), "{a}");
    assert!(notes("fig2a_sample_efficiency").is_empty());
    let d = notes("fig2d_noise");
    assert!(d.contains("1 runs with a non-finite state_pred_loss (diverged) are left out"), "{d}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn configurations_a_sweep_does_not_tell_apart_are_never_pooled() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("results.db");
    let mut writer = create_db(&db).await;
    let source = sweep_source("quickstart");
    let sweep = Sweep::parse("quickstart", &source).unwrap();
    // The same grid twice, once with twice the epochs: two configurations per (model,
    // train_ratio).
    let epochs = sweep.jobs[0].training.epochs;
    let mut jobs = sweep.jobs.clone();
    jobs.extend(sweep.jobs.iter().map(|j| {
        let mut j = j.clone();
        j.training.epochs = 2 * epochs;
        j
    }));
    insert_sweep(&mut writer, "quickstart", &source, &jobs, |_, j| done(j)).await;
    writer.close().await.unwrap();

    let out = dir.path().join("figures");
    let report = render(&db, &out, &FigureOptions::default()).await.unwrap();
    let quick = &report.sweeps[0];
    let notes = quick.notes.join("\n");
    assert!(notes.contains("differ in epochs") && notes.contains("never pooled"), "{notes}");
    assert!(notes.contains("12 done jobs are not in the stored sweep file"), "{notes}");
    let svg = svg_text(&out.join("quickstart.svg"));
    for model in ["DAE", "eDAE"] {
        for e in [epochs, 2 * epochs] {
            let label = format!("{model} C5, epochs={e}");
            assert!(svg.contains(&label), "legend lacks {label}");
        }
    }
    assert!(svg.contains("2 seeds per point"), "each point keeps its own two seeds");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn filters_name_existing_sweeps() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("results.db");
    let mut writer = create_db(&db).await;
    for name in ["quickstart", "fig2d_noise"] {
        let source = sweep_source(name);
        let jobs = Sweep::parse(name, &source).unwrap().jobs;
        insert_sweep(&mut writer, name, &source, &jobs, |_, j| done(j)).await;
    }
    writer.close().await.unwrap();
    let out = dir.path().join("figures");

    let err =
        render(&db, &out, &FigureOptions { sweeps: vec!["fig9".into()], paper: false }).await.unwrap_err().to_string();
    assert!(err.contains("no sweep named `fig9`") && err.contains("quickstart, fig2d_noise"), "{err}");

    let report = render(&db, &out, &FigureOptions { sweeps: vec!["quickstart".into()], paper: false }).await.unwrap();
    assert!(out.join("quickstart.png").is_file());
    assert!(!out.join("fig2d_noise.png").exists());
    let index = std::fs::read_to_string(&report.index).unwrap();
    assert!(index.contains("<h2>fig2d_noise</h2>") && index.contains("Not redrawn by this run"));
    assert!(!index.contains("fig2d_noise.png"));

    let missing = render(&dir.path().join("nope.db"), &out, &FigureOptions::default()).await.unwrap_err().to_string();
    assert!(missing.contains("no results database at"), "{missing}");
}

/// The paper's Fig. 2(a) point (mean, min, max) for a job of the fig2a sweep file.
fn fig2a_point(job: &JobSpec) -> (f64, f64, f64) {
    let SystemSpec::Linear { group, train_ratio, .. } = &job.system else { panic!("a linear job") };
    let model = serde_json::to_value(job.model.kind).unwrap();
    let p = published()
        .points
        .iter()
        .find(|p| {
            p.panel == "fig2a"
                && p.matching["system.group"] == group.as_str()
                && p.matching["model.kind"] == model
                && (p.matching["system.train_ratio"].as_f64().unwrap() - train_ratio).abs() < 1e-12
        })
        .expect("every fig2a job has its point");
    (p.mean, p.min, p.max)
}

/// Where each (group, model) of the fig2a sweep puts its error against the paper's point.
fn placed(job: &JobSpec) -> f64 {
    let (mean, _, max) = fig2a_point(job);
    match (job.group(), job.model.kind) {
        (Some("C10"), ModelKind::Dae) => mean,
        (Some("C10"), _) => 2.0 * max,
        (_, ModelKind::Dae) => 0.5 * mean,
        _ => 1.05 * max,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_beside_the_papers_points() {
    use dha_experiments::paper::Verdict;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("results.db");
    let mut writer = create_db(&db).await;
    let source = sweep_source("fig2a_sample_efficiency");
    let jobs = Sweep::parse("fig2a", &source).unwrap().jobs;
    let with_error = |job: &JobSpec| {
        let mut r = fake_result(job);
        r.state_pred_loss = placed(job);
        Outcome::Done(Box::new(r))
    };
    // Stored under another name: points are found by the jobs' settings, not the sweep's name.
    insert_sweep(&mut writer, "my_own_name", &source, &jobs, |_, j| with_error(j)).await;
    // The same grid at a tenth of the budget, another learning rate and one seed.
    let quick = source
        .replace("seeds = [0, 1, 2, 3]", "seeds = [0]")
        .replace("model = { latent_ratio = 3 }", "model = { latent_ratio = 3 }\ntraining = { epochs = 30, lr = 0.01 }");
    let quick_jobs = Sweep::parse("quick", &quick).unwrap().jobs;
    insert_sweep(&mut writer, "quick", &quick, &quick_jobs, |_, j| with_error(j)).await;
    let qs = sweep_source("quickstart");
    insert_sweep(&mut writer, "quickstart", &qs, &Sweep::parse("quickstart", &qs).unwrap().jobs, |_, j| done(j)).await;
    writer.close().await.unwrap();

    let c = dha_experiments::compare_with_paper(&db, "my_own_name").await.unwrap();
    // 28 configurations meet their Fig. 2(a) point; the 4 at all of the data also meet Fig.
    // 2(b)'s point at |X| 50 and Fig. 2(d)'s at noise 2 (the paper's other runs there).
    assert_eq!(c.rows.len(), 28 + 4 + 4);
    assert!(c.unmatched.is_empty() && c.pending_jobs == 0, "{:?}", c.unmatched);
    let fig2a: Vec<_> = c.rows.iter().filter(|r| r.panel == "fig2a").collect();
    assert_eq!(fig2a.len(), 28);
    for r in &fig2a {
        let expected = match (r.point.contains("C10"), r.point.contains("edae")) {
            (true, false) => Verdict::Inside,
            (true, true) => Verdict::Above,
            (false, false) => Verdict::Below,
            (false, true) => Verdict::Within10pct,
        };
        assert_eq!(r.verdict, expected, "{}", r.point);
        assert_eq!(r.ours_seeds, [0, 1, 2, 3]);
        assert!(r.budget.is_empty() && r.settings.is_empty() && r.seeds.is_none() && r.paper_settings, "{r:?}");
        assert!((r.ratio - r.ours_mean / r.paper_mean).abs() < 1e-12);
        if r.point.contains("C10 dae") {
            assert!((r.ratio - 1.0).abs() < 1e-12, "{}: {}", r.point, r.ratio);
        }
    }
    // The paper's Fig. 2(d) at noise 2 is another draw of the system than its Fig. 2(a).
    assert_eq!(c.notes.iter().filter(|n| n.contains("disagree beyond their bands")).count(), 4, "{:?}", c.notes);
    // The claim on each point, eDAE against DAE, ours and the paper's.
    assert_eq!(c.claims.len(), 36 / 2);
    for k in &c.claims {
        assert_eq!(k.model, "edae");
        let row =
            |m: &str| c.rows.iter().find(|r| r.panel == k.panel && r.setting == k.setting && r.model == m).unwrap();
        let (e, d) = (row("edae"), row("dae"));
        assert!(
            (k.ours - e.ours_mean / d.ours_mean).abs() < 1e-12 && (k.paper - e.paper_mean / d.paper_mean).abs() < 1e-12
        );
        if k.panel == "fig2a" && k.setting.contains("C10") {
            // Ours: twice the eDAE's max against the DAE's mean (of Fig. 2(a)'s points).
            assert!((k.ours - 2.0 * e.paper_max / d.paper_mean).abs() < 1e-9, "{k:?}");
        }
    }
    let json = serde_json::to_value(&c).unwrap();
    for key in ["ours_mean", "paper_mean", "ratio", "verdict"] {
        assert!(json["rows"][0].get(key).is_some(), "the JSON row lacks {key}");
    }

    let q = dha_experiments::compare_with_paper(&db, "quick").await.unwrap();
    assert_eq!(q.rows.len(), 36);
    for r in &q.rows {
        assert_eq!(r.budget, ["epochs 30 (paper 300)"], "{}", r.point);
        assert_eq!(r.seeds, Some(format!("1 seed (paper {} runs)", r.paper_runs)), "{}", r.point);
        assert_eq!(r.settings, ["lr 0.01 (paper 0.001)"], "{}", r.point);
        assert!(!r.paper_settings);
    }

    let none = dha_experiments::compare_with_paper(&db, "quickstart").await.unwrap();
    assert!(none.rows.is_empty());
    assert_eq!(none.unmatched.len(), 6, "one line per configuration: {:?}", none.unmatched);
    assert!(none.unmatched.iter().all(|u| u.contains("the nearest, fig2")), "{:?}", none.unmatched);

    let err = dha_experiments::compare_with_paper(&db, "fig9").await.unwrap_err().to_string();
    assert!(err.contains("no sweep named `fig9`") && err.contains("my_own_name, quick, quickstart"), "{err}");

    // `dha figures --paper`: the paper's points beside ours, with its band.
    let out = dir.path().join("figures");
    let options = FigureOptions { sweeps: vec!["my_own_name".into()], paper: true };
    render(&db, &out, &options).await.unwrap();
    let data: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("my_own_name.json")).unwrap()).unwrap();
    let series = data["chart"]["series"].as_array().unwrap();
    let paper: Vec<_> = series.iter().filter(|s| s["label"].as_str().unwrap().starts_with("paper: ")).collect();
    assert_eq!(paper.len(), 4, "one paper series per group and model");
    for s in &paper {
        let label = s["label"].as_str().unwrap();
        let ours = series.iter().find(|o| format!("paper: {}", o["label"].as_str().unwrap()) == label).unwrap();
        assert_eq!(s["points"].as_array().unwrap().len(), 7, "{label}");
        for (p, o) in s["points"].as_array().unwrap().iter().zip(ours["points"].as_array().unwrap()) {
            assert_eq!(p["x"], o["x"]);
            assert!(p["lo"].as_f64().unwrap() <= p["mean"].as_f64().unwrap());
            assert!(p["hi"].as_f64().unwrap() >= p["mean"].as_f64().unwrap());
            if label.contains("DAE C10") && !label.contains("eDAE") {
                // Ours were put at the paper's mean.
                assert!((p["mean"].as_f64().unwrap() - o["mean"].as_f64().unwrap()).abs() < 1e-12, "{label}");
            }
        }
    }
    assert!(svg_text(&out.join("my_own_name.svg")).contains("paper: "));
    // Without --paper, no paper series.
    render(&db, &out, &FigureOptions { sweeps: vec!["my_own_name".into()], paper: false }).await.unwrap();
    let plain = std::fs::read_to_string(out.join("my_own_name.json")).unwrap();
    assert!(!plain.contains("\"paper: "), "{plain}");
}
