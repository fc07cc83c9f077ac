//! `dha bench peaks`: this core's register-only peaks (the limit every share of the peak and the
//! paper's floor is measured against), on every f32 instruction set the CPU runs and at every
//! number of independent FMA chains, so that the fitted count can be checked (AVX2 has 16 vector
//! registers, AVX-512 32: a loop of more chains than fit spills and under-reads the peak).
//! `koopman/bench/peak.c` is the independent loop to check them against.

use clap::Args;
use dha_koopman::nn::{F32_PEAK_CHAINS, f32_fitted_chains, f32_isa, f32_register_peak_gflops_on};
use serde::Serialize;

use crate::cli::out::outln;

/// Measure this core's register-only f32 (and bf16) peaks, per instruction set and chain count
#[derive(Debug, Args)]
pub struct PeaksBenchArgs {
    /// Runs of each loop; the best is kept
    #[arg(long, value_name = "N", default_value_t = 7)]
    pub runs: usize,
    /// One JSON object per line
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Row {
    isa: &'static str,
    chains: usize,
    gflops: f64,
    /// Whether this is the count `dha bench train` and `dha estimate` use on this instruction set.
    fitted: bool,
    /// Whether the jobs of this CPU run on this instruction set.
    used: bool,
}

pub fn bench_peaks(args: &PeaksBenchArgs) -> anyhow::Result<()> {
    const ITERS: usize = 1 << 22;
    let runs = args.runs.max(1);
    let mut rows = Vec::new();
    for isa in ["avx512", "avx2", "scalar"] {
        // Scalar FMAs are 16 times fewer flops a round than AVX-512's: fewer rounds, same time.
        let iters = if isa == "scalar" { ITERS / 8 } else { ITERS };
        for chains in F32_PEAK_CHAINS {
            let best = (0..runs).filter_map(|_| f32_register_peak_gflops_on(isa, Some(chains), iters)).reduce(f64::max);
            let Some(gflops) = best else { break };
            rows.push(Row { isa, chains, gflops, fitted: chains == f32_fitted_chains(isa), used: isa == f32_isa() });
        }
    }
    let bf16 = (0..runs).filter_map(|_| dha_koopman::bf16::register_peak_gflops(ITERS)).reduce(f64::max);
    if args.json {
        for row in &rows {
            outln!("{}", serde_json::to_string(row)?)?;
        }
        if let Some(gflops) = bf16 {
            outln!(
                "{}",
                serde_json::json!({ "isa": "avx512-bf16", "chains": 16, "gflops": gflops, "fitted": true, "used": true })
            )?;
        }
        return Ok(());
    }
    let mut table = vec![["instruction set", "chains", "GFLOP/s", ""].map(String::from).to_vec()];
    for r in &rows {
        let mark = match (r.fitted, r.used) {
            (true, true) => "fitted, the peak of this CPU's jobs",
            (true, false) => "fitted",
            _ => "",
        };
        table.push(vec![r.isa.into(), r.chains.to_string(), format!("{:.1}", r.gflops), mark.into()]);
    }
    if let Some(g) = bf16 {
        table.push(vec!["avx512-bf16 (VDPBF16PS)".into(), "16".into(), format!("{g:.1}"), "the bf16 peak".into()]);
    }
    outln!("register-only peaks, one thread, best of {runs} runs:")?;
    outln!("{}", crate::cli::table::render(&table))?;
    outln!("check against an independent loop: koopman/bench/peak.sh")?;
    Ok(())
}
