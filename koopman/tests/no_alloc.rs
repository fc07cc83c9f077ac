//! The training step allocates nothing after warm-up (issue 6): a counting global allocator
//! around `Stepper::step` for the DAE and the eDAE, with and without augmentation.

// A global allocator is an `unsafe impl`; this test binary is the only place that needs one.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use dha_harmonics::{Group, Representation};
use dha_koopman::nn::Activation;
use dha_koopman::symmetry::StateSymmetry;
use dha_koopman::train::Stepper;
use dha_koopman::{ModelConfig, ModelKind, build_model};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn training_step_allocates_nothing_after_warm_up() {
    let group = Group::parse("C5").unwrap();
    let reg = Representation::regular(&group).unwrap();
    let rep = Representation::direct_sum([&reg, &reg]).unwrap();
    let sym = StateSymmetry::new(&rep).unwrap();
    let g: Vec<f32> = rep.matrix(2).iter().map(|&v| v as f32).collect();
    for kind in [ModelKind::Dae, ModelKind::Edae] {
        let config = ModelConfig { kind, latent_dim: 30, hidden: 40, layers: 4, activation: Activation::Elu, latent_weight: 0.5 };
        let model = build_model::<f32>(&config, &sym).unwrap();
        let (b, h) = (64, 3);
        let mut params = model.init(&mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1));
        let mut stepper = Stepper::new(&model, b, h, 1e-3);
        for (i, v) in stepper.batch_mut().iter_mut().enumerate() {
            *v = ((i * 7919) % 17) as f32 / 17.0 - 0.5;
        }
        for _ in 0..2 {
            stepper.step(&model, &mut params, b, 0.5, Some(&g), faer::Par::Seq);
        }
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for step in 0..5 {
            let aug = (step % 2 == 0).then_some(g.as_slice());
            let l = stepper.step(&model, &mut params, b - step, 0.5, aug, faer::Par::Seq);
            assert!(l.total.is_finite());
        }
        let after = ALLOCATIONS.load(Ordering::Relaxed);
        assert_eq!(after - before, 0, "{kind:?}: {} allocations in 5 training steps", after - before);
    }
}
