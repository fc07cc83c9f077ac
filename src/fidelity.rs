//! `dha fidelity`: train dha's models on a reference dataset with the configuration the paper's
//! own code used there, and compare the learning curves and test metrics with that code's runs
//! (`<dataset>/curves/*.json`).

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::out::{out, outln};
use anyhow::{Context, bail};
use clap::Args;
use dha_experiments::{Curve, CurvesPlot, draw_curves};
use dha_koopman::data::reference::{ReferenceRun, read_curves, read_train_subset};
use dha_koopman::{BiasInit, DenseInit, EpochReport, EquivariantWeights, Hooks, InitScheme};
use dha_proto::{JobSpec, ModelKind};
use dha_worker::execute::{ExecContext, run_config};
use serde_json::{Value, json};

/// Compare dha's learning curves with the paper's own code on its own dataset
///
/// Trains dha's DAE and eDAE on a reference dataset (default: data/reference/c10_state30, the
/// paper's synthetic C10 system) with the configuration of the reference runs stored beside it
/// (curves/<model>_seed<n>.json: the same training trajectories, sizes, optimiser and
/// schedule), then prints, at epochs 10, 20, 60 and 120, dha's training and validation loss
/// against the reference's seed-to-seed band, and the test state_pred_loss of the
/// best-validation model against the reference's. A curve point passes when it lies within the
/// reference's band or within 15% of its seed-0 curve, whichever is wider; a test metric when
/// dha's mean over seeds is within 10% of the reference's mean over its seeds with the same
/// epoch budget.
#[derive(Debug, Args)]
pub struct FidelityArgs {
    /// The reference dataset (a directory with dataset.json and curves/), relative to the data
    /// directory unless absolute
    #[arg(long, value_name = "DIR", default_value = "reference/c10_state30")]
    pub dataset: String,
    /// Models to train
    #[arg(long, value_delimiter = ',', default_value = "dae,edae")]
    pub models: Vec<String>,
    /// Seeds to train, each with the configuration of the reference run of seed 0
    #[arg(long, value_delimiter = ',', default_value = "0,1")]
    pub seeds: Vec<u64>,
    /// Train this many epochs instead of the reference runs' own (test metrics are then only
    /// compared where the epochs agree)
    #[arg(long, value_name = "N")]
    pub epochs: Option<u32>,
    /// Change one part of the initialisation, to measure what it does: equivariant-weights=
    /// he|torch-uniform, equivariant-bias=zero|uniform, dense=morphosymm|torch-default (repeat
    /// the flag for several; default: the paper's scheme)
    #[arg(long = "init", value_name = "PART=CHOICE")]
    pub init: Vec<String>,
    /// Jobs trained at once, one thread each
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub jobs: usize,
    /// Write fidelity.json (every curve and check) and the curve figures (PNG and SVG) here
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Exit non-zero when a check fails
    #[arg(long)]
    pub check: bool,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
}

/// Epochs at which curves are compared.
const CHECKPOINTS: [u32; 4] = [10, 20, 60, 120];
/// A curve point may differ from the reference's seed-0 curve by this much (or lie in its band).
const CURVE_TOLERANCE: f64 = 0.15;
/// A test metric may differ from the reference seed's by this much.
const TEST_TOLERANCE: f64 = 0.10;

fn parse_init(parts: &[String]) -> anyhow::Result<InitScheme> {
    let mut init = InitScheme::PAPER;
    for p in parts {
        let (key, value) = p.split_once('=').with_context(|| format!("--init {p}: expected PART=CHOICE"))?;
        match (key, value) {
            ("equivariant-weights", "he") => init.equivariant_weights = EquivariantWeights::GeneralisedHe,
            ("equivariant-weights", "torch-uniform") => init.equivariant_weights = EquivariantWeights::TorchUniform,
            ("equivariant-bias", "zero") => init.equivariant_bias = BiasInit::Zero,
            ("equivariant-bias", "uniform") => init.equivariant_bias = BiasInit::Uniform,
            ("dense", "morphosymm") => init.dense = DenseInit::MorphoSymm,
            ("dense", "torch-default") => init.dense = DenseInit::TorchDefault,
            _ => bail!(
                "--init {p}: expected equivariant-weights=he|torch-uniform, equivariant-bias=zero|uniform or dense=morphosymm|torch-default"
            ),
        }
    }
    Ok(init)
}

fn model_kind(name: &str) -> anyhow::Result<ModelKind> {
    match name {
        "dae" => Ok(ModelKind::Dae),
        "edae" => Ok(ModelKind::Edae),
        other => bail!("--models: `{other}` has no reference run; expected dae or edae"),
    }
}

/// The job the reference run `r` describes, on `dataset`.
fn job_for(
    r: &ReferenceRun,
    dataset: &str,
    subset: &[usize],
    kind: ModelKind,
    seed: u64,
    epochs: u32,
) -> anyhow::Result<JobSpec> {
    let c = &r.config;
    let activation = c.activation.to_ascii_lowercase();
    let job = json!({
        "system": { "kind": "trajectories", "path": dataset, "train_trajectories": subset },
        "model": {
            "kind": kind.as_str(),
            "latent_ratio": c.obs_state_ratio,
            "hidden": c.num_hidden_units,
            "layers": c.num_layers,
            "activation": activation,
            "latent_weight": r.latent_weight,
        },
        "training": {
            "epochs": epochs,
            "batch_size": c.batch_size,
            "lr": c.lr,
            "horizon": c.pred_horizon,
            "eval_horizon": c.eval_pred_horizon,
            "test_horizon": r.test_steps,
            "patience": c.early_stop_epochs,
            "val_every": c.check_val_every_n_epoch,
        },
        "seed": seed,
    });
    JobSpec::from_json(&job.to_string())
        .map_err(|e| anyhow::anyhow!("the reference configuration of {} seed {}: {e}", r.model, r.seed))
}

/// One trained run.
struct Ours {
    model: String,
    seed: u64,
    /// Epochs asked for (the reference run's budget) and epochs run (early stopping).
    epochs_planned: u32,
    epochs: u32,
    history: Vec<EpochReport>,
    test: f64,
    best_epoch: u32,
}

pub fn fidelity(args: &FidelityArgs) -> anyhow::Result<()> {
    if args.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let init = parse_init(&args.init)?;
    let ctx = ExecContext::new(crate::data_dir::resolve(args.data_dir.as_deref()), 1);
    let dir = ctx.dataset_dir(&args.dataset);
    let reference = read_curves(&dir)?;
    let mut jobs = Vec::new();
    for name in &args.models {
        let kind = model_kind(name)?;
        let runs: Vec<&ReferenceRun> = reference.iter().filter(|r| r.model == *name).collect();
        // Every seed trains with the configuration (and the epoch budget) of the reference's
        // seed-0 run, its longest when there are several; the other runs only widen the band.
        let r = runs
            .iter()
            .filter(|r| r.seed == 0)
            .max_by_key(|r| r.config.max_epochs)
            .or(runs.first())
            .with_context(|| format!("{} holds no reference run of {name}", dir.join("curves").display()))?;
        let subset = read_train_subset(&dir, r.config.train_ratio)?;
        let epochs = args.epochs.unwrap_or(r.config.max_epochs);
        for &seed in &args.seeds {
            jobs.push((name.clone(), seed, job_for(r, &args.dataset, &subset, kind, seed, epochs)?));
        }
    }
    eprintln!(
        "training {} jobs on {} ({} at a time), initialisation {init:?}",
        jobs.len(),
        dir.display(),
        args.jobs.min(jobs.len())
    );
    let results: Vec<Mutex<Option<anyhow::Result<Ours>>>> = jobs.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..args.jobs.min(jobs.len()) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some((model, seed, spec)) = jobs.get(i) else { break };
                    let out = train_one(model, *seed, spec, &ctx, init);
                    *results[i].lock().expect("no job panicked") = Some(out);
                }
            });
        }
    });
    let ours: Vec<Ours> = results
        .into_iter()
        .map(|m| m.into_inner().expect("no job panicked").expect("every job ran"))
        .collect::<anyhow::Result<_>>()?;
    let report = compare(&reference, &ours);
    out!("{}", crate::table::render(&report.table))?;
    let failed = report.checks.iter().filter(|c| !c["ok"].as_bool().unwrap_or(false)).count();
    outln!("{} of {} checks within tolerance", report.checks.len() - failed, report.checks.len())?;
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let runs: Vec<Value> = ours
            .iter()
            .map(|o| {
                json!({
                    "model": o.model, "seed": o.seed, "epochs": o.epochs, "best_epoch": o.best_epoch,
                    "test_state_pred_loss": o.test,
                    "history": o.history.iter().map(|h| json!({
                        "epoch": h.epoch, "train_loss": h.train_loss,
                        "val_loss": h.val_loss.map(|v| v.total),
                        "val_prediction": h.val_loss.map(|v| v.prediction),
                        "val_reconstruction": h.val_loss.map(|v| v.reconstruction),
                        "val_latent": h.val_loss.map(|v| v.latent),
                    })).collect::<Vec<_>>(),
                })
            })
            .collect();
        let path = out.join("fidelity.json");
        let doc = json!({ "dataset": dir, "init": format!("{init:?}"), "runs": runs, "checks": report.checks });
        std::fs::write(&path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        for plot in plots(&reference, &ours, &args.dataset) {
            let fig = draw_curves(&plot, out)?;
            outln!("wrote {} and {}", fig.png.display(), fig.svg.display())?;
        }
        outln!("wrote {}", path.display())?;
    }
    if args.check && failed > 0 {
        bail!("{failed} checks outside the tolerance");
    }
    Ok(())
}

fn train_one(model: &str, seed: u64, spec: &JobSpec, ctx: &ExecContext, init: InitScheme) -> anyhow::Result<Ours> {
    let mut config = run_config(spec, ctx).map_err(|f| anyhow::anyhow!("{model} seed {seed}: {}", f.message))?;
    config.model.init = init;
    let epochs = spec.training.epochs;
    let mut history = Vec::new();
    let mut on_epoch = |r: &EpochReport| {
        if r.epoch.is_multiple_of(50) || CHECKPOINTS.contains(&r.epoch) || r.epoch == epochs {
            eprintln!(
                "{model} seed {seed}: epoch {:>4}/{epochs}  train {:.5}{}",
                r.epoch,
                r.train_loss,
                r.val_loss.map_or(String::new(), |v| format!("  val {:.5}", v.total))
            );
        }
        history.push(r.clone());
    };
    let cancelled = || false;
    let report = dha_koopman::run(&config, &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled })
        .map_err(|e| anyhow::anyhow!("{model} seed {seed}: {e}"))?;
    Ok(Ours {
        model: model.to_owned(),
        seed,
        epochs_planned: epochs,
        epochs: report.epochs,
        history,
        test: report.state_pred_loss,
        best_epoch: report.best_epoch,
    })
}

struct Comparison {
    table: Vec<Vec<String>>,
    checks: Vec<Value>,
}

/// `(epoch, loss)` of a reference run: its training loss, or (`val`) its validation loss.
fn reference_curve(r: &ReferenceRun, val: bool) -> Vec<(u32, f64)> {
    r.history.iter().filter_map(|h| Some((h.epoch, if val { h.val?.loss } else { h.train_loss }))).collect()
}

/// `(epoch, loss)` of one of dha's runs, as [`reference_curve`].
fn our_curve(o: &Ours, val: bool) -> Vec<(u32, f64)> {
    o.history.iter().filter_map(|h| Some((h.epoch, if val { h.val_loss?.total } else { h.train_loss }))).collect()
}

fn at(curve: Vec<(u32, f64)>, epoch: u32) -> Option<f64> {
    curve.into_iter().find(|p| p.0 == epoch).map(|p| p.1)
}

fn reference_at(runs: &[&ReferenceRun], epoch: u32, val: bool) -> Vec<(u64, f64)> {
    runs.iter().filter_map(|r| Some((r.seed, at(reference_curve(r, val), epoch)?))).collect()
}

/// The smallest and largest of `values`.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

fn compare(reference: &[ReferenceRun], ours: &[Ours]) -> Comparison {
    let mut table = vec![
        ["model", "metric", "epoch", "reference: seed 0 (every run)", "allowed", "dha per seed", "ok"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect::<Vec<_>>(),
    ];
    let mut checks = Vec::new();
    let mut models: Vec<&str> = ours.iter().map(|o| o.model.as_str()).collect();
    models.dedup();
    for model in models {
        let runs: Vec<&ReferenceRun> = reference.iter().filter(|r| r.model == model).collect();
        let mine: Vec<&Ours> = ours.iter().filter(|o| o.model == model).collect();
        for (metric, val) in [("train_loss", false), ("val_loss", true)] {
            for epoch in CHECKPOINTS {
                let refs = reference_at(&runs, epoch, val);
                let Some(&(_, r0)) = refs.iter().find(|(s, _)| *s == 0).or(refs.first()) else { continue };
                let (ref_lo, ref_hi) = range(refs.iter().map(|r| r.1));
                let (lo, hi) = (ref_lo.min((1.0 - CURVE_TOLERANCE) * r0), ref_hi.max((1.0 + CURVE_TOLERANCE) * r0));
                let values: Vec<(u64, f64)> =
                    mine.iter().filter_map(|o| Some((o.seed, at(our_curve(o, val), epoch)?))).collect();
                if values.is_empty() {
                    continue;
                }
                let ok = values.iter().all(|(_, v)| *v >= lo && *v <= hi);
                let ref_mean = refs.iter().map(|r| r.1).sum::<f64>() / refs.len() as f64;
                let band = format!("{} runs {ref_lo:.4} .. {ref_hi:.4}, mean {ref_mean:.4}", refs.len());
                table.push(vec![
                    model.to_owned(),
                    metric.to_owned(),
                    epoch.to_string(),
                    format!("{r0:.4} ({band})"),
                    format!("{lo:.4} .. {hi:.4}"),
                    values.iter().map(|(s, v)| format!("s{s} {v:.4}")).collect::<Vec<_>>().join("  "),
                    if ok { "yes" } else { "NO" }.to_owned(),
                ]);
                checks.push(json!({
                    "model": model, "metric": metric, "epoch": epoch, "reference_seed0": r0,
                    "reference": refs.iter().map(|(s, v)| json!({"seed": s, "value": v})).collect::<Vec<_>>(),
                    "allowed": [lo, hi],
                    "dha": values.iter().map(|(s, v)| json!({"seed": s, "value": v})).collect::<Vec<_>>(),
                    "ok": ok,
                }));
            }
        }
        // Test metrics: seeds do not correspond between the two implementations (each draws
        // its own initialisation), so the means over seeds with the same epoch budget are
        // compared.
        let mut budgets: Vec<u32> = mine.iter().map(|o| o.epochs_planned).collect();
        budgets.sort_unstable();
        budgets.dedup();
        for budget in budgets {
            let refs: Vec<(u64, f64)> = runs
                .iter()
                .filter(|r| r.config.max_epochs == budget)
                .filter_map(|r| r.test_state_pred_loss.map(|t| (r.seed, t)))
                .collect();
            let ours: Vec<&&Ours> = mine.iter().filter(|o| o.epochs_planned == budget).collect();
            if refs.is_empty() {
                continue;
            }
            let ref_mean = refs.iter().map(|r| r.1).sum::<f64>() / refs.len() as f64;
            let our_mean = ours.iter().map(|o| o.test).sum::<f64>() / ours.len() as f64;
            let ratio = our_mean / ref_mean;
            let ok = (ratio - 1.0).abs() <= TEST_TOLERANCE;
            table.push(vec![
                model.to_owned(),
                "test state_pred_loss".to_owned(),
                format!("{budget} epochs"),
                format!(
                    "mean {ref_mean:.4} ({})",
                    refs.iter().map(|r| format!("s{} {:.4}", r.0, r.1)).collect::<Vec<_>>().join(" ")
                ),
                format!("+-{:.0}% of the mean", TEST_TOLERANCE * 100.0),
                format!(
                    "mean {our_mean:.4} ({:+.1}%): {}",
                    (ratio - 1.0) * 100.0,
                    ours.iter().map(|o| format!("s{} {:.4}", o.seed, o.test)).collect::<Vec<_>>().join(" ")
                ),
                if ok { "yes" } else { "NO" }.to_owned(),
            ]);
            checks.push(json!({
                "model": model, "metric": "test_state_pred_loss", "epochs": budget,
                "reference": refs.iter().map(|r| json!({"seed": r.0, "value": r.1})).collect::<Vec<_>>(),
                "dha": ours.iter().map(|o| json!({"seed": o.seed, "value": o.test, "best_epoch": o.best_epoch})).collect::<Vec<_>>(),
                "reference_mean": ref_mean, "dha_mean": our_mean, "ratio": ratio, "ok": ok,
            }));
        }
    }
    Comparison { table, checks }
}

/// The seeds of dha's runs, as `0, 1, 2`.
fn seed_list(ours: &[Ours]) -> String {
    let mut seeds: Vec<u64> = ours.iter().map(|o| o.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
}

/// Mean and min-max over runs, per epoch where at least one run has a value.
fn band(series: &[Vec<(u32, f64)>]) -> Vec<(f64, f64, f64, f64, usize)> {
    let mut epochs: Vec<u32> = series.iter().flat_map(|s| s.iter().map(|p| p.0)).collect();
    epochs.sort_unstable();
    epochs.dedup();
    epochs
        .into_iter()
        .map(|e| {
            let vs: Vec<f64> = series.iter().filter_map(|s| s.iter().find(|p| p.0 == e).map(|p| p.1)).collect();
            let mean = vs.iter().sum::<f64>() / vs.len() as f64;
            let (lo, hi) = range(vs.iter().copied());
            (e as f64, mean, lo, hi, vs.len())
        })
        .collect()
}

fn plots(reference: &[ReferenceRun], ours: &[Ours], dataset: &str) -> Vec<CurvesPlot> {
    let mut models: Vec<&str> = ours.iter().map(|o| o.model.as_str()).collect();
    models.dedup();
    let name = |m: &str| if m == "edae" { "eDAE" } else { "DAE" };
    let kind = |m: &str| if m == "edae" { ModelKind::Edae } else { ModelKind::Dae };
    [("train_loss", "training loss", false), ("val_loss", "validation loss", true)]
        .into_iter()
        .map(|(stem, what, val)| {
            let mut curves = Vec::new();
            for &m in &models {
                let mine: Vec<_> = ours.iter().filter(|o| o.model == m).map(|o| our_curve(o, val)).collect();
                let refs: Vec<_> = reference.iter().filter(|r| r.model == m).map(|r| reference_curve(r, val)).collect();
                curves.push(Curve {
                    label: format!("{} (dha)", name(m)),
                    model: kind(m),
                    reference: false,
                    points: band(&mine),
                });
                curves.push(Curve {
                    label: format!("{} (paper's code)", name(m)),
                    model: kind(m),
                    reference: true,
                    points: band(&refs),
                });
            }
            CurvesPlot {
                stem: format!("fidelity_{stem}"),
                title: format!("{what} per epoch: dha against the paper's code"),
                subtitle: vec![
                    format!("dataset {dataset}; dha seeds {}", seed_list(ours)),
                    "line: mean over seeds; shade: min to max".to_owned(),
                ],
                y_label: what.to_owned(),
                log_y: true,
                curves,
            }
        })
        .collect()
}
