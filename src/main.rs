//! `dha`: dynamics harmonic analysis of symmetric robots. This binary only parses arguments and
//! calls the workspace crates; each subcommand lives in its own module.

mod analyze;
mod bench;
mod bench_dashboard;
mod bench_soak;
mod bench_train;
mod dashboard_cmd;
mod data_cmd;
mod data_dir;
mod fidelity;
mod figures;
mod model_cmd;
mod orchestrate;
mod out;
mod predict;
mod progress;
mod results_cmd;
mod run_cmd;
mod table;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Dynamics harmonic analysis: finite symmetry groups, isotypic decompositions and equivariant
/// Koopman models of symmetric robots.
#[derive(Debug, Parser)]
#[command(name = "dha", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print group and representation facts as JSON: irreps, multiplicities, isotypic
    /// decompositions and their numerical error
    Analyze(analyze::AnalyzeArgs),
    /// Run a sweep on this machine: a coordinator and N local workers, progress, a summary
    /// table (the embedded default)
    Run(run_cmd::RunArgs),
    Coordinator(orchestrate::CoordinatorArgs),
    Worker(orchestrate::WorkerArgs),
    Launch(orchestrate::LaunchArgs),
    Status(orchestrate::StatusArgs),
    Cancel(orchestrate::CancelArgs),
    Retry(orchestrate::RetryArgs),
    Results(results_cmd::ResultsArgs),
    Figures(figures::FiguresArgs),
    Dashboard(dashboard_cmd::DashboardArgs),
    Bench(bench::BenchArgs),
    Train(train::TrainArgs),
    Model(model_cmd::ModelArgs),
    Predict(predict::PredictArgs),
    Data(data_cmd::DataArgs),
    Fidelity(fidelity::FidelityArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Analyze(args) => analyze::run(&args),
        Command::Run(args) => run_cmd::run(&args),
        Command::Coordinator(args) => orchestrate::coordinator(&args),
        Command::Worker(args) => orchestrate::worker(&args),
        Command::Launch(args) => orchestrate::launch(&args),
        Command::Status(args) => orchestrate::status(&args),
        Command::Cancel(args) => orchestrate::cancel(&args),
        Command::Retry(args) => orchestrate::retry(&args),
        Command::Results(args) => results_cmd::results(&args),
        Command::Figures(args) => figures::figures(&args),
        Command::Dashboard(args) => dashboard_cmd::dashboard(&args),
        Command::Bench(args) => bench::bench(&args),
        Command::Train(args) => train::train(&args),
        Command::Model(args) => model_cmd::model(&args),
        Command::Predict(args) => predict::predict(&args),
        Command::Data(args) => data_cmd::data(&args),
        Command::Fidelity(args) => fidelity::fidelity(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of our output went away (`dha results | head`): nothing left to say.
        Err(e) if out::is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
