//! `dha bench products`: every matrix product of a training step whose precision follows the
//! model's (encoder, decoder, the Koopman operator's weight gradient), timed in f32 and in bf16
//! at its own sizes and layouts: the measurement behind the rule of which blocks run bf16
//! (`dha_koopman::bf16::pays`), and the check that the rule picks the faster one.

use anyhow::Context;
use clap::Args;
use dha_koopman::bf16;
use dha_koopman::perf::{StepProduct, step_products, time_product};
use dha_koopman::symmetry::StateSymmetry;
use dha_koopman::{Precision, build_model};
use serde::Serialize;

use super::train::{BenchCase, BenchModel, cases, model_config};
use crate::cli::out::outln;

/// Time each product of a training step in f32 and bf16 at its sizes, and what bf16 picks
#[derive(Debug, Args)]
pub struct ProductsBenchArgs {
    #[arg(long, value_enum, default_value_t = BenchModel::Both)]
    pub model: BenchModel,
    #[arg(long, value_enum, default_value_t = BenchCase::All)]
    pub case: BenchCase,
    /// Seconds of timing per product and precision
    #[arg(long, value_name = "S", default_value_t = 0.3)]
    pub seconds: f64,
    /// One JSON object per line
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Row<'a> {
    case: &'static str,
    group: &'static str,
    model: &'static str,
    isa: &'static str,
    #[serde(flatten)]
    product: &'a StepProduct,
    /// Median microseconds of one product.
    f32_us: f64,
    bf16_us: f64,
    /// Whether the rule's pick was the faster here (within 3%: the timing's own noise).
    rule_right: bool,
}

pub fn bench_products(args: &ProductsBenchArgs) -> anyhow::Result<()> {
    let isa = bf16::isa().map_err(|e| anyhow::anyhow!("dha bench products compares bf16 with f32: {e}"))?;
    let models = args.model.kinds();
    dha_koopman::par::Threads::new(1)?.install(|_| -> anyhow::Result<()> {
        for case in cases(args.case)? {
            let sym = StateSymmetry::new(&case.rep).context("decomposing the state representation")?;
            for &(kind, name) in models {
                let model = build_model::<f32>(&model_config(&case, kind), &sym)?.with_precision(Precision::Bf16)?;
                let products = step_products(&model, case.batch, case.horizon);
                let mut table = vec![
                    ["layer", "pass", "weight", "n", "per step", "f32 us", "bf16 us", "bf16 speed-up", "rule"]
                        .map(String::from)
                        .to_vec(),
                ];
                let (mut f32_total, mut bf16_total, mut rule_total, mut best_total) = (0.0, 0.0, 0.0, 0.0);
                for p in &products {
                    let f = time_product(p, Precision::F32, args.seconds).seconds * 1e6;
                    let b = time_product(p, Precision::Bf16, args.seconds).seconds * 1e6;
                    let per_step = (p.products * p.chunks) as f64;
                    f32_total += f * per_step;
                    bf16_total += b * per_step;
                    rule_total += if p.bf16 { b } else { f } * per_step;
                    best_total += f.min(b) * per_step;
                    let rule_right = if p.bf16 { b <= 1.03 * f } else { f <= 1.03 * b };
                    let row = Row { case: case.name, group: case.group, model: name, isa: isa.name(), product: p, f32_us: f, bf16_us: b, rule_right };
                    if args.json {
                        outln!("{}", serde_json::to_string(&row)?)?;
                    }
                    table.push(vec![
                        p.layer.clone(),
                        p.pass.name().into(),
                        format!("{} x {}", p.rows, p.cols),
                        p.n.to_string(),
                        format!("{}", p.products * p.chunks),
                        format!("{f:.1}"),
                        format!("{b:.1}"),
                        format!("{:.2}x", f / b),
                        format!("{}{}", if p.bf16 { "bf16" } else { "f32" }, if rule_right { "" } else { " (slower)" }),
                    ]);
                }
                if !args.json {
                    outln!("{} {} {name} ({isa}, one thread, batch {}, horizon {}):", case.name, case.group, case.batch, case.horizon)?;
                    outln!("{}", crate::cli::table::render(&table))?;
                    outln!(
                        "products per step: f32 {:.2} ms, bf16 everywhere {:.2} ms, bf16 where the rule says {:.2} ms, the faster of each {:.2} ms\n",
                        f32_total / 1e3,
                        bf16_total / 1e3,
                        rule_total / 1e3,
                        best_total / 1e3
                    )?;
                }
            }
        }
        Ok(())
    })
}
