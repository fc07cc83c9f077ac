//! `dha fidelity`: train dha's models on a reference dataset with the configuration the paper's
//! own code used there, and compare the learning curves and test metrics with that code's runs
//! (`<dataset>/curves/*.json`). The comparison and its checks are `dha_exec::fidelity`'s; this
//! module parses the flags, prints the table and writes the files.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use dha_exec::execute::ExecContext;
use dha_exec::fidelity::{self, CHECKPOINTS, Check, Planned, Run, Subject, band, compare, job_for, reference_for};
use dha_experiments::{Curve, CurvesPlot, draw_curves};
use dha_koopman::data::reference::{ReferenceRun, read_curves, read_train_subset};
use dha_koopman::{BiasInit, DenseInit, EpochReport, EquivariantWeights, InitScheme};
use dha_proto::ModelKind;
use serde_json::json;

use crate::cli::out::{out, outln};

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
    #[arg(long, value_name = "N", value_parser = crate::cli::num::positive_u32)]
    pub epochs: Option<u32>,
    /// Change one part of the initialisation, to measure what it does: equivariant-weights=
    /// he|torch-uniform, equivariant-bias=zero|uniform, dense=morphosymm|torch-default (repeat
    /// the flag for several; default: the paper's scheme)
    #[arg(long = "init", value_name = "PART=CHOICE")]
    pub init: Vec<String>,
    /// Jobs trained at once, one thread each
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = crate::cli::num::positive)]
    pub jobs: usize,
    /// Write fidelity.json (every curve and check) and the curve figures (PNG and SVG) here
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Exit non-zero when a check fails
    #[arg(long)]
    pub check: bool,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
}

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

/// A model of `--models`: one the reference dataset has runs of.
fn model_kind(name: &str) -> anyhow::Result<ModelKind> {
    match name {
        "dae" => Ok(ModelKind::Dae),
        "edae" => Ok(ModelKind::Edae),
        other => bail!("--models: `{other}` has no reference run; expected dae or edae"),
    }
}

pub fn fidelity(args: &FidelityArgs) -> anyhow::Result<()> {
    if args.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let init = parse_init(&args.init)?;
    let ctx = ExecContext::new(crate::cli::data_dir::resolve(args.data_dir.as_deref()), 1);
    let dir = ctx.dataset_dir(&args.dataset);
    let reference = read_curves(&dir)?;
    let mut plan = Vec::new();
    for name in &args.models {
        let kind = model_kind(name)?;
        // Every seed trains with the configuration (and the epoch budget) of the reference's
        // seed-0 run, its longest when there are several; the other runs only widen the band.
        let r = reference_for(&reference, kind)
            .with_context(|| format!("{} holds no reference run of {name}", dir.join("curves").display()))?;
        let subset = read_train_subset(&dir, r.config.train_ratio)?;
        let epochs = args.epochs.unwrap_or(r.config.max_epochs);
        for &seed in &args.seeds {
            plan.push(Planned { model: kind, seed, spec: job_for(r, (&args.dataset, &subset), kind, seed, epochs)? });
        }
    }
    eprintln!(
        "training {} jobs on {} ({} at a time), initialisation {init:?}",
        plan.len(),
        dir.display(),
        args.jobs.min(plan.len())
    );
    let progress = |job: &Planned, r: &EpochReport| {
        let epochs = job.spec.training.epochs;
        if r.epoch.is_multiple_of(50) || CHECKPOINTS.contains(&r.epoch) || r.epoch == epochs {
            eprintln!(
                "{} seed {}: epoch {:>4}/{epochs}  train {:.5}{}",
                job.model.as_str(),
                job.seed,
                r.epoch,
                r.train_loss,
                r.val_loss.map_or(String::new(), |v| format!("  val {:.5}", v.total))
            );
        }
    };
    let ours = fidelity::train(&plan, &ctx, init, args.jobs, &progress)?;
    let checks = compare(&reference, &ours);
    out!("{}", crate::cli::table::render(&table(&checks)))?;
    let failed = checks.iter().filter(|c| !c.verdict.ok()).count();
    outln!("{} of {} checks within tolerance", checks.len() - failed, checks.len())?;
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let path = out.join("fidelity.json");
        let doc = json!({
            "dataset": dir, "init": format!("{init:?}"),
            "runs": ours.iter().map(Run::to_json).collect::<Vec<_>>(),
            "checks": checks.iter().map(Check::to_json).collect::<Vec<_>>(),
        });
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

/// `s0 0.1234  s1 0.2345`, with `sep` between seeds.
fn per_seed(values: impl Iterator<Item = (u64, f64)>, sep: &str) -> String {
    values.map(|(s, v)| format!("s{s} {v:.4}")).collect::<Vec<_>>().join(sep)
}

/// The checks as the table `dha fidelity` prints.
fn table(checks: &[Check]) -> Vec<Vec<String>> {
    let mut table = vec![
        ["model", "metric", "epoch", "reference: seed 0 (every run)", "allowed", "dha per seed", "ok"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect::<Vec<_>>(),
    ];
    for c in checks {
        let ok = if c.verdict.ok() { "yes" } else { "NO" }.to_owned();
        let refs = c.reference.iter().map(|r| (r.seed, r.value));
        let dha = c.dha.iter().map(|(v, _)| (v.seed, v.value));
        let row = match c.subject {
            Subject::Curve { curve, epoch, band } => {
                let (ref_lo, ref_hi) = c
                    .reference
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| (lo.min(r.value), hi.max(r.value)));
                let ref_mean = c.reference.iter().map(|r| r.value).sum::<f64>() / c.reference.len() as f64;
                let runs = format!("{} runs {ref_lo:.4} .. {ref_hi:.4}, mean {ref_mean:.4}", c.reference.len());
                vec![
                    c.model.as_str().to_owned(),
                    curve.name().to_owned(),
                    epoch.to_string(),
                    format!("{:.4} ({runs})", band.seed0),
                    format!("{:.4} .. {:.4}", band.lo, band.hi),
                    per_seed(dha, "  "),
                    ok,
                ]
            }
            Subject::Test { epochs, band } => vec![
                c.model.as_str().to_owned(),
                "test state_pred_loss".to_owned(),
                format!("{epochs} epochs"),
                format!("mean {:.4} ({})", band.reference_mean, per_seed(refs, " ")),
                format!("+-{:.0}% of the mean", band.tolerance * 100.0),
                format!("mean {:.4} ({:+.1}%): {}", band.dha_mean, (band.ratio - 1.0) * 100.0, per_seed(dha, " ")),
                ok,
            ],
        };
        table.push(row);
    }
    table
}

/// The seeds of dha's runs, as `0, 1, 2`.
fn seed_list(ours: &[Run]) -> String {
    let mut seeds: Vec<u64> = ours.iter().map(|o| o.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
}

fn plots(reference: &[ReferenceRun], ours: &[Run], dataset: &str) -> Vec<CurvesPlot> {
    let mut models: Vec<ModelKind> = Vec::new();
    for o in ours {
        if !models.contains(&o.model) {
            models.push(o.model);
        }
    }
    let name = |m: ModelKind| if m == ModelKind::Edae { "eDAE" } else { "DAE" };
    let points = |series: &[Vec<(u32, f64)>]| -> Vec<(f64, f64, f64, f64, usize)> {
        band(series).into_iter().map(|p| (p.epoch as f64, p.mean, p.lo, p.hi, p.runs)).collect()
    };
    [
        ("train_loss", "training loss", fidelity::Curve::Train),
        ("val_loss", "validation loss", fidelity::Curve::Validation),
    ]
    .into_iter()
    .map(|(stem, what, curve)| {
        let mut curves = Vec::new();
        for &m in &models {
            let mine: Vec<_> = ours.iter().filter(|o| o.model == m).map(|o| curve.of_run(o)).collect();
            let refs: Vec<_> =
                reference.iter().filter(|r| r.model == m.as_str()).map(|r| curve.of_reference(r)).collect();
            curves.push(Curve {
                label: format!("{} (dha)", name(m)),
                model: m,
                reference: false,
                points: points(&mine),
            });
            curves.push(Curve {
                label: format!("{} (paper's code)", name(m)),
                model: m,
                reference: true,
                points: points(&refs),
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
