//! `dha dashboard`: the read-only web dashboard over a results database.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use dha_dashboard::{Dashboard, DashboardConfig};

use crate::cli::runtime::{init_tracing, runtime, shutdown_signal};

/// Serve a live web dashboard of a results database: sweeps and their progress, each sweep's
/// jobs and figure, each job's learning curves, workers, and a JSON API (see the README). The
/// database is opened read-only and may be written by a running coordinator meanwhile
#[derive(Debug, Args)]
pub struct DashboardArgs {
    /// The results database (SQLite), e.g. the one `dha run` or `dha coordinator` writes
    #[arg(long, value_name = "FILE", default_value = "results.db")]
    pub db: PathBuf,
    /// Address to listen on. Anything but a loopback address needs --token or --token-file;
    /// on a cluster, prefer the default and an SSH port forward
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Require this token on every request (the browser's first load: `/?token=T`; scripts:
    /// `Authorization: Bearer T`). Visible to other users in the process list: prefer
    /// --token-file
    #[arg(long, value_name = "T", env = "DHA_DASHBOARD_TOKEN", conflicts_with = "token_file")]
    pub token: Option<String>,
    /// Read the token from this file (its first line)
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
}

impl DashboardArgs {
    fn token(&self) -> anyhow::Result<Option<String>> {
        match &self.token_file {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read the token file {}", path.display()))?;
                let token = text.lines().next().unwrap_or("").trim().to_owned();
                if token.is_empty() {
                    anyhow::bail!("the token file {} is empty", path.display());
                }
                Ok(Some(token))
            }
            None => Ok(self.token.clone()),
        }
    }
}

pub fn dashboard(args: &DashboardArgs) -> anyhow::Result<()> {
    init_tracing("warn");
    let config = DashboardConfig { db: args.db.clone(), listen: args.listen, token: args.token()? };
    runtime(4)?.block_on(async {
        let dashboard = Dashboard::bind(&config).await?;
        eprintln!("dashboard of {} (read-only) at {}", args.db.display(), dashboard.url());
        eprintln!("stop it with Ctrl-C");
        Ok(dashboard.serve(shutdown_signal()).await?)
    })
}
