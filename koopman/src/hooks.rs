//! How a caller follows and stops a training run: the per-epoch report and the hooks, shared
//! by the training loop ([`crate::train`]) and the thread pool that runs it ([`crate::par`]).

use crate::model::LossParts;

/// One epoch's summary, passed to the progress hook.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochReport {
    /// 1-based.
    pub epoch: u32,
    /// Mean training loss over the epoch's windows.
    pub train_loss: f64,
    /// Mean of the three loss terms over the epoch.
    pub parts: LossParts,
    /// The validation loss and its terms, on the epochs with a validation check.
    pub val_loss: Option<LossParts>,
    /// Best validation loss so far (infinite before the first check).
    pub best_val_loss: f64,
    /// Seconds since training started.
    pub elapsed: f64,
}

/// What a caller says after an epoch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Train on.
    Continue,
    /// End training now, as early stopping ends it: the best validation check so far is the
    /// run's model (the initial parameters when no check was made yet).
    Stop,
}

/// How a caller follows and stops a run.
pub struct Hooks<'a> {
    /// Called after every epoch, on the calling thread, before the next epoch starts (so a run
    /// that a hook stops stops at the same epoch at any thread count).
    pub on_epoch: &'a mut dyn FnMut(&EpochReport) -> Flow,
    /// Polled between mini-batches; `true` stops the run with [`crate::KoopmanError::Cancelled`].
    pub cancelled: &'a dyn Fn() -> bool,
}

impl std::fmt::Debug for Hooks<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Hooks")
    }
}

/// What the training loop calls: the caller's [`Hooks`] directly, or through the channel of a
/// job's own thread pool.
pub(crate) trait Progress {
    fn epoch(&mut self, report: &EpochReport) -> Flow;
    fn cancelled(&mut self) -> bool;
}
