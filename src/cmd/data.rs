//! `dha data`: check a recorded-trajectory dataset directory, or convert the paper's own
//! exported datasets into one.

use std::path::PathBuf;

use crate::cli::out::{out, outln};
use anyhow::Context;
use clap::{Args, Subcommand};
use dha_koopman::data::trajectories;

/// Check or import datasets of kind `trajectories` (a directory of train/val/test .npy arrays and
/// a dataset.json; see the README's "Bring your own trajectories")
#[derive(Debug, Args)]
pub struct DataArgs {
    #[command(subcommand)]
    pub command: DataCommand,
}

#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Load a dataset directory as a job would and print what it holds: sizes, group,
    /// multiplicities of the state representation, orbit layout. Checks every declared
    /// representation and subgroup, and that the splits are long enough for the horizons (a
    /// job's defaults unless given). Exits non-zero with the file at fault if anything is wrong
    Check {
        /// The dataset directory (with dataset.json)
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// A group the dataset declares (its group or one of its subgroups) for the model
        #[arg(long, value_name = "LABEL")]
        group: Option<String>,
        /// Horizon of the training windows (training.horizon; default: a job's)
        #[arg(long, value_name = "N", value_parser = parse_horizon)]
        horizon: Option<usize>,
        /// Horizon of the validation windows (training.eval_horizon; default: a job's)
        #[arg(long, value_name = "N", value_parser = parse_horizon)]
        eval_horizon: Option<usize>,
        /// Horizon of the test windows (training.test_horizon; default: a job's)
        #[arg(long, value_name = "N", value_parser = parse_horizon)]
        test_horizon: Option<usize>,
    },
    /// Write a synthetic constrained symmetric linear system (the `linear` kind's generator) as a
    /// dataset directory, with its A, constraints and parameters, to inspect it or to compare it
    /// with another generator's (see `dha data stats`)
    ExportLinear {
        /// A cyclic group C<n>
        #[arg(long, default_value = "C10")]
        group: String,
        /// m |G| for m copies of the regular representation
        #[arg(long, default_value_t = 30)]
        state_dim: usize,
        #[arg(long, default_value_t = 2)]
        noise_level: u32,
        #[arg(long, default_value_t = 1)]
        n_constraints: usize,
        #[arg(long, default_value_t = 0)]
        data_seed: u64,
        /// The dataset directory to write (created)
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Statistics of a dataset directory's training trajectories, for comparing generators:
    /// the state's scale, its energy per isotypic subspace, the spectrum of A and how often the
    /// trajectories touch a constraint (when transition_matrix.npy and constraint_*.npy are
    /// there)
    Stats {
        /// The dataset directory (with dataset.json)
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// Print JSON instead of a table
        #[arg(long)]
        json: bool,
    },
    /// Convert a dataset exported from the paper's own code (train/val/test.npy, rep_state.npy,
    /// params.json) into a dataset directory, checking it on the way
    ImportReference {
        /// The exported directory
        #[arg(value_name = "SRC")]
        src: PathBuf,
        /// The dataset directory to write (created)
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Keep validation and test with their stored orbit copies (by default only the originals
        /// are written and the loader regenerates the copies)
        #[arg(long)]
        full_orbit: bool,
    },
}

/// A horizon: a whole number of steps, at least 1.
fn parse_horizon(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(h) if h >= 1 => Ok(h),
        _ => Err(format!("`{s}` is not a horizon: give a whole number of steps, at least 1")),
    }
}

pub fn data(args: &DataArgs) -> anyhow::Result<()> {
    match &args.command {
        DataCommand::Check { dir, group, horizon, eval_horizon, test_horizon } => {
            let recorded = trajectories::read(dir)?;
            let report =
                dha_exec::data_check::check(&recorded, group.as_deref(), [*horizon, *eval_horizon, *test_horizon])?;
            out!("{report}")?;
            Ok(())
        }
        DataCommand::ExportLinear { group, state_dim, noise_level, n_constraints, data_seed, out } => {
            let order = dha_proto::job::cyclic_order(group)
                .ok_or_else(|| anyhow::anyhow!("--group: `{group}` is not a cyclic group C<n> (e.g. C5, C10)"))?;
            let config = dha_koopman::data::linear::LinearConfig {
                order,
                state_dim: *state_dim,
                noise_level: *noise_level,
                n_constraints: *n_constraints,
                train_ratio: 1.0,
                data_seed: *data_seed,
            };
            dha_koopman::data::linear::export(&config, out)?;
            outln!("wrote {}", out.display())?;
            Ok(())
        }
        DataCommand::Stats { dir, json } => {
            let stats = dha_koopman::data::stats::dataset_stats(dir)?;
            if *json {
                outln!("{}", serde_json::to_string_pretty(&stats)?)?;
            } else {
                out!("{stats}")?;
            }
            Ok(())
        }
        DataCommand::ImportReference { src, out, full_orbit } => {
            let imported = dha_koopman::data::reference::import(src, out, *full_orbit)
                .with_context(|| format!("importing {}", src.display()))?;
            outln!(
                "wrote {}: {} (dt {} s, |X| = {}), {} train / {} val / {} test trajectories{}; copied {}",
                imported.dir.display(),
                imported.group,
                imported.dt,
                imported.state_dim,
                imported.train,
                imported.val,
                imported.test,
                if *full_orbit { " with their orbits" } else { " (val/test originals; the loader adds their orbits)" },
                imported.copied.join(", ")
            )?;
            Ok(())
        }
    }
}
