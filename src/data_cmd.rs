//! `dha data`: check a recorded-trajectory dataset directory, or convert the paper's own
//! exported datasets into one.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use dha_koopman::data::trajectories::{self, TrainSelection, TrajectoriesConfig};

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
    /// multiplicities of the state representation, orbit layout. Exits non-zero with the file at
    /// fault if anything is wrong
    Check {
        /// The dataset directory (with dataset.json)
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// A group the dataset declares (its group or one of its subgroups)
        #[arg(long, value_name = "LABEL")]
        group: Option<String>,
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

pub fn data(args: &DataArgs) -> anyhow::Result<()> {
    match &args.command {
        DataCommand::Check { dir, group } => {
            let summary = trajectories::summary(dir)?;
            let config = TrajectoriesConfig {
                dir: dir.clone(),
                group: group.clone(),
                train: TrainSelection::Ratio { ratio: 1.0, seed: 0 },
            };
            let data = trajectories::dataset(&config)?;
            let sym = &data.symmetry;
            let mults: Vec<String> = sym
                .decomposition()
                .subspaces()
                .iter()
                .map(|s| format!("{} x{}", sym.irrep_id(s.irrep()), s.multiplicity()))
                .collect();
            println!("dataset       {}", summary.name);
            println!("directory     {}", dir.display());
            println!("dt            {} s", summary.dt);
            println!("state         {} dims", summary.state_dim);
            println!("train         {} trajectories of {} frames", summary.train.0, summary.train.1);
            println!(
                "val / test    {} / {} trajectories (orbit {} as stored), {} / {} with the orbit",
                summary.val.0,
                summary.test.0,
                summary.orbit,
                data.val.len(),
                data.test.len()
            );
            println!("group         {} (order {})", sym.group().name(), sym.order());
            println!("isotypic      {}", mults.join(", "));
            if !summary.subgroups.is_empty() {
                println!("subgroups     {}", summary.subgroups.join(", "));
            }
            println!("standardised  {}", if data.standardization.is_some() { "yes" } else { "no" });
            for o in &data.observables {
                println!("observable    {} {}..{}", o.name, o.range.start, o.range.end);
            }
            Ok(())
        }
        DataCommand::ImportReference { src, out, full_orbit } => {
            let imported = dha_koopman::data::reference::import(src, out, *full_orbit)
                .with_context(|| format!("importing {}", src.display()))?;
            println!(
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
            );
            Ok(())
        }
    }
}
