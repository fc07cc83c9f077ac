//! Sweeps on a cluster: the coordinator's client side (`dha_coordinator::Client`), with the
//! same protocol, options and credentials as `dha launch`, `dha status`, `dha cancel` and `dha
//! retry`.

use std::path::PathBuf;
use std::time::Duration;

use dha_coordinator::{Client, ClientOptions};
use pyo3::prelude::*;

use crate::errors::Error;

/// How to reach the coordinator: the CLI's network flags.
#[derive(Clone, Debug, FromPyObject)]
pub struct Net {
    connect: Vec<String>,
    namespace: String,
    user: Option<String>,
    password: Option<String>,
    credentials: Option<PathBuf>,
    tls_ca: Option<PathBuf>,
    zenoh_config: Option<PathBuf>,
    timeout: f64,
}

impl Net {
    fn options(&self) -> Result<ClientOptions, Error> {
        if !(self.timeout.is_finite() && self.timeout > 0.0 && self.timeout <= 86_400.0) {
            return Err(Error::arg("timeout", format!("{}: expected seconds in (0, 86400]", self.timeout)));
        }
        let credentials = match (&self.credentials, &self.user, &self.password) {
            (Some(path), None, None) => {
                let text = std::fs::read_to_string(path).map_err(|e| {
                    Error::new(
                        crate::errors::Kind::NotFound,
                        format!("cannot read the credentials file {}: {e}", path.display()),
                    )
                })?;
                Some(dha_proto::net::parse_credentials(&text).ok_or_else(|| {
                    Error::arg("credentials", format!("{}: expected a first line `user:password`", path.display()))
                })?)
            }
            (Some(_), _, _) => {
                return Err(Error::arg("credentials", "give a credentials file or user and password, not both"));
            }
            (None, Some(u), Some(p)) => Some((u.clone(), p.clone())),
            (None, None, None) => None,
            (None, _, _) => return Err(Error::arg("user", "user and password go together")),
        };
        let tls_ca = match &self.tls_ca {
            Some(p) => Some(
                std::path::absolute(p)
                    .ok()
                    .and_then(|a| a.to_str().map(str::to_owned))
                    .ok_or_else(|| Error::arg("tls_ca", format!("{} is not a usable path", p.display())))?,
            ),
            None => None,
        };
        Ok(ClientOptions {
            connect: self.connect.clone(),
            namespace: self.namespace.clone(),
            credentials,
            tls_ca,
            zenoh_config: self.zenoh_config.clone(),
            timeout: Duration::from_secs_f64(self.timeout),
        })
    }
}

/// Runs `f` with a client session, closed afterwards.
fn with_client<T>(py: Python<'_>, net: &Net, f: impl AsyncFnOnce(&Client) -> Result<T, Error> + Send) -> PyResult<T>
where
    T: Send,
{
    let options = net.options()?;
    Ok(py.detach(|| {
        crate::runtime()?.block_on(async {
            let client = Client::open(&options).await?;
            let out = f(&client).await;
            client.close().await;
            out
        })
    })?)
}

/// Submits sweep file text `source` (named `file_name` in errors) with each job's estimated
/// seconds; the reply as JSON text.
#[pyfunction]
pub fn submit(py: Python<'_>, net: Net, file_name: String, source: String, estimates: Vec<f64>) -> PyResult<String> {
    with_client(py, &net, async move |c: &Client| {
        let reply = c.submit_estimated(&file_name, &source, estimates).await?;
        Ok(serde_json::to_string(&reply).unwrap_or_default())
    })
}

/// The coordinator's status (one sweep, or every sweep) as JSON text.
#[pyfunction]
#[pyo3(signature = (net, sweep=None))]
pub fn status(py: Python<'_>, net: Net, sweep: Option<String>) -> PyResult<String> {
    with_client(py, &net, async move |c: &Client| {
        let reply = c.status(sweep.as_deref()).await?;
        Ok(serde_json::to_string(&reply).unwrap_or_default())
    })
}

/// Cancels a sweep's queued and running jobs; the reply as JSON text.
#[pyfunction]
pub fn cancel(py: Python<'_>, net: Net, sweep: String) -> PyResult<String> {
    with_client(py, &net, async move |c: &Client| {
        let reply = c.cancel(&sweep).await?;
        Ok(serde_json::to_string(&reply).unwrap_or_default())
    })
}

/// Queues a sweep's failed jobs (and cancelled ones with `include_cancelled`) again; the reply
/// as JSON text.
#[pyfunction]
pub fn retry(py: Python<'_>, net: Net, sweep: String, include_cancelled: bool) -> PyResult<String> {
    with_client(py, &net, async move |c: &Client| {
        let reply = c.retry(&sweep, include_cancelled).await?;
        Ok(serde_json::to_string(&reply).unwrap_or_default())
    })
}

/// The estimate of each job of sweep file text `source` on this machine (what `dha launch`
/// sends), or none when it cannot be made; and the summary line `dha launch` prints.
#[pyfunction]
#[pyo3(signature = (file_name, source, data_dir=None))]
pub fn estimate(
    py: Python<'_>,
    file_name: String,
    source: String,
    data_dir: Option<PathBuf>,
) -> PyResult<(Vec<f64>, String)> {
    let sweep = dha_proto::Sweep::parse(&file_name, &source).map_err(|e| Error::config(e.to_string()))?;
    let data_dir = crate::data::resolve_data_dir(data_dir);
    let module: Option<PathBuf> =
        py.import("dha._dha").and_then(|m| m.getattr("__file__")).and_then(|f| f.extract()).ok();
    let build = dha_exec::calibration::build_of("dha python", module.as_deref());
    Ok(py.detach(|| {
        let slots = dha_exec::policy::default_slots(dha_exec::policy::available_cores(), 1, 1);
        let opts = dha_exec::cost::Options::this_machine(1, slots, 1, data_dir, 2.0);
        let mut calibration = dha_exec::calibration::load(false, &build);
        let e = dha_exec::cost::estimate(&sweep, &opts, &mut calibration, &mut |_| {});
        // An unwritable cache costs a calibration next time, nothing else.
        let _ = dha_exec::calibration::save(&calibration);
        match e {
            Ok(e) => (e.per_job.clone(), e.summary()),
            Err(e) => (Vec::new(), format!("no estimate of the sweep's cost: {e}")),
        }
    }))
}
