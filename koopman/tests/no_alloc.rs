//! The training step allocates nothing after warm-up (issue 6): a counting global allocator
//! around `Stepper::step` for the DAE and the eDAE, with and without augmentation, on one
//! thread and inside a two-thread pool.
//!
//! Only the threads that run the step count (the test's own thread and the job's pool
//! threads, marked through a thread-local flag): the test harness's main thread does its own
//! bookkeeping meanwhile, and its allocations are not the step's. The counter is global, so the
//! measurements take a lock: `cargo test` runs the tests of this binary concurrently, and one
//! test's set-up must not land in another's count.

// A global allocator is an `unsafe impl`; this test binary is the only place that needs one.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use dha_harmonics::{Group, Representation};
use dha_koopman::nn::Activation;
use dha_koopman::par::Threads;
use dha_koopman::symmetry::StateSymmetry;
use dha_koopman::train::{StepOptions, Stepper};
use dha_koopman::{InitScheme, ModelConfig, ModelKind, Precision, build_model};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
/// Held for a whole measurement, counted threads' set-up and tear-down included.
static MEASURING: std::sync::Mutex<()> = std::sync::Mutex::new(());

thread_local! {
    /// Whether this thread's allocations count (a const-initialised `Cell` allocates nothing).
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTED.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations in 5 training steps after 2 warm-up steps, on `threads` threads with a batch of
/// `b` windows of horizon 3.
fn allocations_per_five_steps(kind: ModelKind, precision: Precision, threads: usize, b: usize) -> usize {
    let _serial = MEASURING.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let group = Group::parse("C5").unwrap();
    let reg = Representation::regular(&group).unwrap();
    let rep = Representation::direct_sum([&reg, &reg]).unwrap();
    let sym = StateSymmetry::new(&rep).unwrap();
    let g: Vec<f32> = rep.matrix(2).iter().map(|&v| v as f32).collect();
    let config = ModelConfig {
        kind,
        latent_dim: 30,
        hidden: 40,
        layers: 4,
        activation: Activation::Elu,
        init: InitScheme::PAPER,
    };
    let model = build_model::<f32>(&config, &sym).unwrap().with_precision(precision).unwrap();
    let h = 3;
    let mut params = model.init(&mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1));
    let mut stepper = Stepper::new(&model, b, h, 1e-3);
    for (i, v) in stepper.batch_mut().iter_mut().enumerate() {
        *v = ((i * 7919) % 17) as f32 / 17.0 - 0.5;
    }
    let pool = Threads::new(threads).unwrap();
    COUNTED.with(|c| c.set(true));
    pool.on_each_thread(|| COUNTED.with(|c| c.set(true)));
    let n = pool.install(|par| {
        for _ in 0..2 {
            stepper.step(&model, &mut params, b, StepOptions { latent_weight: 0.5, transform: Some(&g) }, par);
        }
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for step in 0..5 {
            let aug = (step % 2 == 0).then_some(g.as_slice());
            let l =
                stepper.step(&model, &mut params, b - step, StepOptions { latent_weight: 0.5, transform: aug }, par);
            assert!(l.total.is_finite());
        }
        ALLOCATIONS.load(Ordering::Relaxed) - before
    });
    pool.on_each_thread(|| COUNTED.with(|c| c.set(false)));
    COUNTED.with(|c| c.set(false));
    n
}

/// f32, and bf16 where this CPU has it.
fn precisions() -> Vec<Precision> {
    Precision::ALL.into_iter().filter(|p| dha_koopman::nn::precision::check(*p).is_ok()).collect()
}

#[test]
fn training_step_allocates_nothing_after_warm_up() {
    for precision in precisions() {
        for kind in [ModelKind::Dae, ModelKind::Edae] {
            let n = allocations_per_five_steps(kind, precision, 1, 64);
            assert_eq!(n, 0, "{kind:?} {precision}: {n} allocations in 5 training steps");
        }
    }
}

#[test]
fn training_step_allocates_nothing_on_two_threads() {
    // 400 windows of horizon 3 make 5 chunks in 5 gradient groups, so both threads take tasks.
    for precision in precisions() {
        for kind in [ModelKind::Dae, ModelKind::Edae] {
            let n = allocations_per_five_steps(kind, precision, 2, 400);
            assert_eq!(n, 0, "{kind:?} {precision}: {n} allocations in 5 training steps on 2 threads");
        }
    }
}
