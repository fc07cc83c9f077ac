//! The threads of one job, and how work is spread over them without changing any number.
//!
//! The thread count is worker configuration, not part of a job: a job's results must be the
//! same bit for bit at 1 and at N threads. So parallel work is always split into *tasks fixed by
//! the job's sizes alone* (chunks of a batch, pieces of the parameter vector, windows of a
//! trajectory); every task runs sequentially (`Par::Seq` products) into its own output, and the
//! outputs are combined in task order. Threads only decide who runs which task.
//!
//! A job with `N > 1` threads owns a rayon pool of `N` threads ([`Threads`]); its parallel
//! regions run inside that pool, where rayon's fork-join allocates nothing (jobs live on the
//! stack and in the workers' pre-grown deques), so the training step stays allocation-free
//! with threads too. One thread means no pool at all.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{RecvTimeoutError, sync_channel};
use std::time::Duration;

use faer::Par;
use rayon::prelude::*;

use crate::error::KoopmanError;
use crate::hooks::{EpochReport, Flow, Hooks, Progress};

/// The parallelism of the matrix products on `threads` threads (1: sequential).
pub fn parallelism(threads: usize) -> Par {
    if threads <= 1 { Par::Seq } else { Par::rayon(threads) }
}

/// Threads a running job may use beyond its own, granted and taken back by its caller while it
/// runs: a worker lends a job the idle cores of its machine, so that a sweep's last jobs do not
/// run on one core while the others wait. The training loop reads the grant at every batch
/// boundary and validation check; no number depends on it (see the module documentation).
///
/// Clones share the grant. The default lends nothing.
#[derive(Clone, Debug, Default)]
pub struct ExtraThreads {
    max: usize,
    granted: std::sync::Arc<AtomicUsize>,
}

impl ExtraThreads {
    /// Up to `max` extra threads, none granted yet.
    pub fn new(max: usize) -> ExtraThreads {
        ExtraThreads { max, granted: Default::default() }
    }

    /// The most that can be granted: the job's pool has this many threads beyond its own.
    pub fn max(&self) -> usize {
        self.max
    }

    /// Grants `n` extra threads (at most [`ExtraThreads::max`]) from the next batch on.
    pub fn grant(&self, n: usize) {
        self.granted.store(n.min(self.max), Ordering::Relaxed);
    }

    /// The extra threads granted now.
    pub fn granted(&self) -> usize {
        self.granted.load(Ordering::Relaxed).min(self.max)
    }
}

/// Equal when they may grant as much: the grant is the caller's state, not configuration.
impl PartialEq for ExtraThreads {
    fn eq(&self, other: &ExtraThreads) -> bool {
        self.max == other.max
    }
}

/// The threads a job runs on.
#[derive(Debug)]
pub struct Threads {
    pool: Option<rayon::ThreadPool>,
    count: usize,
}

impl Threads {
    /// `count` threads (1: the calling thread alone; 0 is an error).
    pub fn new(count: usize) -> Result<Threads, KoopmanError> {
        Threads::with_spare(count, 0)
    }

    /// `count` threads and a pool of `spare` more that [`ExtraThreads`] can lend the job (a pool
    /// of `count + spare`; the calling thread alone for `1 + 0`). The job's own threads are warmed
    /// up now; a spare one allocates its packing buffer in its first product.
    pub fn with_spare(count: usize, spare: usize) -> Result<Threads, KoopmanError> {
        if count == 0 {
            return Err(KoopmanError::config("threads", "must be at least 1"));
        }
        let size = count + spare;
        let pool = if size == 1 {
            None
        } else {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(size)
                    .thread_name(|i| format!("koopman-{i}"))
                    .build()
                    .map_err(|e| KoopmanError::Numerics(format!("cannot start {size} threads: {e}")))?,
            )
        };
        let threads = Threads { pool, count };
        // faer's x86 kernels allocate a thread-local packing buffer (the size of the L3 cache) in
        // a thread's first product. Do that now on every pool thread, or a thread that happened to
        // sit out the warm-up steps would allocate in a later training step. Spare threads are
        // not warmed: most never run (they would hold an L3-sized buffer each for nothing).
        if let Some(pool) = &threads.pool {
            if spare == 0 {
                threads.on_each_thread(crate::nn::mat::warm_up_thread);
            } else {
                let warmed = AtomicUsize::new(0);
                pool.broadcast(|_| {
                    if warmed.fetch_add(1, Ordering::Relaxed) < count {
                        crate::nn::mat::warm_up_thread();
                    }
                });
            }
        }
        Ok(threads)
    }

    pub fn count(&self) -> usize {
        self.count
    }

    /// The parallelism to hand to the crate's routines when running inside [`Threads::install`].
    pub fn par(&self) -> Par {
        parallelism(self.count)
    }

    /// Runs `f` once on every thread of the job: on each of the pool's threads, or on the
    /// calling thread for one thread (per-thread set-up, e.g. thread-local state).
    pub fn on_each_thread(&self, f: impl Fn() + Sync) {
        match &self.pool {
            None => f(),
            Some(pool) => {
                pool.broadcast(|_| f());
            }
        }
    }

    /// Runs `f` on the job's threads: inside the pool, or on the calling thread for one thread.
    pub fn install<R: Send>(&self, f: impl FnOnce(Par) -> R + Send) -> R {
        let par = self.par();
        match &self.pool {
            None => f(par),
            Some(pool) => pool.install(|| f(par)),
        }
    }

    /// Runs `f` inside the pool while the calling thread serves `hooks` (which need not be
    /// `Send`): epoch reports are forwarded as they come, and `cancelled` is polled every 20 ms
    /// and handed to `f` through [`Progress::cancelled`].
    pub(crate) fn run_with_hooks<R: Send>(
        &self,
        hooks: &mut Hooks<'_>,
        f: impl FnOnce(&mut dyn Progress, Par) -> R + Send,
    ) -> R {
        let par = self.par();
        let Some(pool) = &self.pool else {
            return f(&mut Direct(hooks), par);
        };
        let (tx, rx) = sync_channel::<EpochReport>(1);
        let (answer_tx, answer_rx) = sync_channel::<Flow>(1);
        let cancel = AtomicBool::new((hooks.cancelled)());
        let mut out = None;
        pool.in_place_scope(|s| {
            let (cancel, out) = (&cancel, &mut out);
            s.spawn(move |_| {
                let mut proxy = Proxy { tx, answers: answer_rx, cancel };
                *out = Some(f(&mut proxy, par));
            });
            loop {
                match rx.recv_timeout(Duration::from_millis(20)) {
                    // The task waits for the answer: it stops at this epoch or not at all.
                    Ok(report) => {
                        let _ = answer_tx.send((hooks.on_epoch)(&report));
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => break,
                }
                if (hooks.cancelled)() {
                    cancel.store(true, Ordering::Relaxed);
                }
            }
        });
        out.expect("the training task ran")
    }
}

/// What the training loop sees of its caller.
struct Direct<'a, 'b>(&'a mut Hooks<'b>);

impl Progress for Direct<'_, '_> {
    fn epoch(&mut self, report: &EpochReport) -> Flow {
        (self.0.on_epoch)(report)
    }
    fn cancelled(&mut self) -> bool {
        (self.0.cancelled)()
    }
}

struct Proxy<'a> {
    tx: std::sync::mpsc::SyncSender<EpochReport>,
    answers: std::sync::mpsc::Receiver<Flow>,
    cancel: &'a AtomicBool,
}

impl Progress for Proxy<'_> {
    fn epoch(&mut self, report: &EpochReport) -> Flow {
        // The receiver lives until this sender is dropped, and answers every report.
        if self.tx.send(report.clone()).is_err() {
            return Flow::Continue;
        }
        self.answers.recv().unwrap_or(Flow::Continue)
    }
    fn cancelled(&mut self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

/// Runs `task(i, work)` for every `i` in `0..tasks`, at most `par.degree()` at a time on the
/// current rayon pool (in order on the calling thread for `Par::Seq`), each call with one of
/// `works` to itself. Tasks must write only their own outputs for the result to be independent
/// of the thread count.
pub(crate) fn run_tasks<W: Send>(par: Par, works: &mut [W], tasks: usize, task: impl Fn(usize, &mut W) + Sync) {
    let workers = workers(par, tasks).min(works.len()).max(1);
    if workers == 1 {
        for i in 0..tasks {
            task(i, &mut works[0]);
        }
        return;
    }
    let next = AtomicUsize::new(0);
    works[..workers].par_iter_mut().for_each(|w| {
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= tasks {
                break;
            }
            task(i, w);
        }
    });
}

/// How many workspaces [`run_tasks`] uses for `tasks` tasks.
pub(crate) fn workers(par: Par, tasks: usize) -> usize {
    par.degree().min(tasks).max(1)
}

#[cfg(test)]
mod zero_tests {
    #[test]
    fn zero_threads_is_an_error_not_one() {
        let err = super::Threads::new(0).unwrap_err().to_string();
        assert!(err.contains("threads") && err.contains("at least 1"), "{err}");
        assert_eq!(super::Threads::new(1).unwrap().count(), 1);
    }
}
