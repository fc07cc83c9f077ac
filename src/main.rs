//! `dha`: dynamics harmonic analysis of symmetric robots. This binary only parses arguments and
//! dispatches: each subcommand lives in its own module under [`cmd`], the benchmarks under
//! [`bench`], what they share under [`cli`]; the work is the workspace crates'.

mod bench;
mod cli;
mod cmd;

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
    Analyze(cmd::analyze::AnalyzeArgs),
    /// Run a sweep on this machine: a coordinator and N local workers, progress, a summary
    /// table (the embedded default)
    Run(cmd::run::RunArgs),
    Coordinator(cmd::coordinator::CoordinatorArgs),
    Worker(cmd::worker::WorkerArgs),
    Launch(cmd::launch::LaunchArgs),
    Estimate(cmd::estimate::EstimateArgs),
    Status(cmd::status::StatusArgs),
    Cancel(cmd::cancel::CancelArgs),
    Retry(cmd::retry::RetryArgs),
    Results(cmd::results::ResultsArgs),
    Compare(cmd::compare::CompareArgs),
    Replay(cmd::replay::ReplayArgs),
    Figures(cmd::figures::FiguresArgs),
    Dashboard(cmd::dashboard::DashboardArgs),
    Bench(bench::BenchArgs),
    Train(cmd::train::TrainArgs),
    Model(cmd::model::ModelArgs),
    Predict(cmd::predict::PredictArgs),
    Data(cmd::data::DataArgs),
    Fidelity(cmd::fidelity::FidelityArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Analyze(args) => cmd::analyze::run(&args),
        Command::Run(args) => cmd::run::run(&args),
        Command::Coordinator(args) => cmd::coordinator::coordinator(&args),
        Command::Worker(args) => cmd::worker::worker(&args),
        Command::Launch(args) => cmd::launch::launch(&args),
        Command::Estimate(args) => cmd::estimate::estimate_command(&args),
        Command::Status(args) => cmd::status::status(&args),
        Command::Cancel(args) => cmd::cancel::cancel(&args),
        Command::Retry(args) => cmd::retry::retry(&args),
        Command::Results(args) => cmd::results::results(&args),
        Command::Compare(args) => cmd::compare::compare(&args),
        Command::Replay(args) => cmd::replay::replay(&args),
        Command::Figures(args) => cmd::figures::figures(&args),
        Command::Dashboard(args) => cmd::dashboard::dashboard(&args),
        Command::Bench(args) => bench::bench(&args),
        Command::Train(args) => cmd::train::train(&args),
        Command::Model(args) => cmd::model::model(&args),
        Command::Predict(args) => cmd::predict::predict(&args),
        Command::Data(args) => cmd::data::data(&args),
        Command::Fidelity(args) => cmd::fidelity::fidelity(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of our output went away (`dha results | head`): nothing left to say.
        Err(e) if cli::out::is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
