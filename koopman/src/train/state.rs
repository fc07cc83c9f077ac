//! A run's state at a batch boundary, for checkpoints: what it holds, where it goes (a
//! [`CheckpointSink`]) and the check that it fits the run that resumes from it.

use crate::error::KoopmanError;
use crate::hooks::EpochReport;
use crate::model::LossParts;
use crate::optim::AdamState;
use crate::real::Real;

/// Everything the rest of a run depends on, taken at a batch boundary: resuming from it gives
/// the bits of the uninterrupted run (parameters, Adam's moments and step count, the window
/// order, the two random streams' positions, the best parameters and the early-stopping state,
/// every epoch's report so far).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainState<T> {
    /// Epochs finished (their validation included).
    pub epochs_done: u32,
    /// The next epoch's progress when it is under way: batches done, the sums of their losses
    /// (weighted by their windows) and the windows seen.
    pub in_epoch: Option<EpochProgress>,
    pub params: Vec<T>,
    pub adam: AdamState<T>,
    /// The windows in the order of the epoch under way (or of the last one).
    pub order: Vec<(u32, u32)>,
    /// Positions (32-bit words consumed) of the batch-order and augmentation streams.
    pub order_rng: u128,
    pub aug_rng: u128,
    pub best: Vec<T>,
    pub best_val: f64,
    pub best_epoch: u32,
    pub bad_checks: u32,
    pub history: Vec<EpochReport>,
}

/// Part of an epoch done.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpochProgress {
    pub batches: usize,
    pub sum: LossParts,
    pub seen: usize,
}

/// Where a run is, for a checkpoint policy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Boundary {
    /// Epochs finished.
    pub epochs_done: u32,
    /// Right after an epoch (and its validation), rather than between two batches.
    pub end_of_epoch: bool,
}

/// Where a run's checkpoints go: asked at every batch boundary whether one is due, handed the
/// state when it is. Called on the training thread (inside the job's pool), so it must be `Sync`.
pub trait CheckpointSink: Sync {
    fn due(&self, at: Boundary) -> bool;
    fn save(&self, state: &TrainState<f32>);
}

/// Checkpoints of a run: where they go, and the one to resume from.
#[derive(Clone, Copy, Default)]
pub struct Checkpointing<'a> {
    pub sink: Option<&'a dyn CheckpointSink>,
    pub resume: Option<&'a TrainState<f32>>,
}

impl std::fmt::Debug for Checkpointing<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Checkpointing")
            .field("sink", &self.sink.is_some())
            .field("resume", &self.resume.map(|r| r.epochs_done))
            .finish()
    }
}

/// A state a run can resume from: the sizes of this model and data, and an order of exactly
/// these `windows`.
pub(crate) fn check_state<T>(
    state: &TrainState<T>,
    n_params: usize,
    windows: &[(u32, u32)],
) -> Result<(), KoopmanError> {
    let bad = |what: String| Err(KoopmanError::Checkpoint(what));
    if state.params.len() != n_params
        || state.best.len() != n_params
        || state.adam.m.len() != n_params
        || state.adam.v.len() != n_params
    {
        return bad(format!("a model of {} parameters, not {n_params}", state.params.len()));
    }
    if state.order.len() != windows.len() {
        return bad(format!("{} training windows, not {}", state.order.len(), windows.len()));
    }
    let (mut given, mut expected) = (state.order.clone(), windows.to_vec());
    given.sort_unstable();
    expected.sort_unstable();
    if given != expected {
        return bad(format!("its window order is not an order of this data's {} training windows", windows.len()));
    }
    if state.history.len() != state.epochs_done as usize {
        return bad(format!("{} epoch reports for {} epochs", state.history.len(), state.epochs_done));
    }
    Ok(())
}

pub(crate) fn state_to_f32<T: Real>(s: TrainState<T>) -> Option<TrainState<f32>> {
    T::as_f32(&s.params)?;
    let v = |x: &[T]| x.iter().map(|v| v.f64() as f32).collect::<Vec<f32>>();
    Some(TrainState {
        epochs_done: s.epochs_done,
        in_epoch: s.in_epoch,
        params: v(&s.params),
        adam: AdamState { step: s.adam.step, m: v(&s.adam.m), v: v(&s.adam.v) },
        order: s.order,
        order_rng: s.order_rng,
        aug_rng: s.aug_rng,
        best: v(&s.best),
        best_val: s.best_val,
        best_epoch: s.best_epoch,
        bad_checks: s.bad_checks,
        history: s.history,
    })
}

pub(crate) fn state_from_f32<T: Real>(s: &TrainState<f32>) -> TrainState<T> {
    let v = |x: &[f32]| x.iter().map(|&v| T::of(f64::from(v))).collect::<Vec<T>>();
    TrainState {
        epochs_done: s.epochs_done,
        in_epoch: s.in_epoch,
        params: v(&s.params),
        adam: AdamState { step: s.adam.step, m: v(&s.adam.m), v: v(&s.adam.v) },
        order: s.order.clone(),
        order_rng: s.order_rng,
        aug_rng: s.aug_rng,
        best: v(&s.best),
        best_val: s.best_val,
        best_epoch: s.best_epoch,
        bad_checks: s.bad_checks,
        history: s.history.clone(),
    }
}

/// Borrowed parts of a [`TrainState`].
pub(crate) struct Snapshot<'a, T> {
    pub(crate) params: &'a [T],
    pub(crate) adam: &'a AdamState<T>,
    pub(crate) order: &'a [(u32, u32)],
    pub(crate) order_rng: u128,
    pub(crate) aug_rng: u128,
    pub(crate) best: &'a [T],
    pub(crate) best_val: f64,
    pub(crate) best_epoch: u32,
    pub(crate) bad_checks: u32,
    pub(crate) history: &'a [EpochReport],
}
