//! Properties of whole models and runs: exact equivariance of the eDAE, the structure of its
//! spectrum, learning on a toy problem, bitwise reproducibility.

use dha_harmonics::{Group, Representation, Robot};
use faer::Par;
use rand::Rng;
use rand::seq::SliceRandom;

use crate::Checkpointing;
use crate::config::{ModelConfig, ModelKind, RunConfig, SystemConfig, TrainConfig, TrainingSpec, build_model};
use crate::data::linear::LinearConfig;
use crate::eval::koopman_eigenvalues;
use crate::hooks::{Flow, Hooks};
use crate::model::{InitScheme, Model};
use crate::nn::mat::{feature_major, feature_major_mut};
use crate::nn::{Activation, Weights};
use crate::symmetry::StateSymmetry;
use crate::testutil::rng;
use crate::train::{StepOptions, Stepper, stream};

fn apply(m: &[f64], x: &[f32], d: usize) -> Vec<f32> {
    let n = x.len() / d;
    let mut out = vec![0.0f32; x.len()];
    for c in 0..n {
        for i in 0..d {
            out[c * d + i] = (0..d).map(|j| m[j * d + i] * x[c * d + j] as f64).sum::<f64>() as f32;
        }
    }
    out
}

/// Sample-major (`n` states of dimension `d`, one after the other) to feature-major.
fn transposed_to_feature_major(x: &[f32], d: usize) -> Vec<f32> {
    let n = x.len() / d;
    let mut out = vec![0.0; x.len()];
    for j in 0..n {
        for f in 0..d {
            out[f * n + j] = x[j * d + f];
        }
    }
    out
}

fn transposed_to_sample_major(x: &[f32], d: usize) -> Vec<f32> {
    let n = x.len() / d;
    let mut out = vec![0.0; x.len()];
    for j in 0..n {
        for f in 0..d {
            out[j * d + f] = x[f * n + j];
        }
    }
    out
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn edae_config(latent: usize, hidden: usize) -> ModelConfig {
    ModelConfig {
        kind: ModelKind::Edae,
        latent_dim: latent,
        hidden,
        layers: 4,
        activation: Activation::Elu,
        init: InitScheme::PAPER,
    }
}

/// enc(g x) = g enc(x), dec(g z) = g dec(z), K g = g K and whole rollouts commute with g, in f32
/// (to 1e-5 of the outputs' scale; rollouts 4e-5).
pub(crate) fn check_equivariance(sym: &StateSymmetry, model: &Model<f32>, params: &[f32], what: &str) {
    let errors = equivariance_errors(sym, model, params);
    for (part, e) in errors.parts() {
        let tol = if part == "rollout" { 4e-5 } else { 1e-5 };
        assert!(e <= tol, "{what}: {part}: relative error {e} > {tol}");
    }
}

/// The largest equivariance errors of a model's parts over the group, relative to the scale of
/// their outputs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EquivarianceErrors {
    encoder: f32,
    decoder: f32,
    koopman: f32,
    rollout: f32,
}

impl EquivarianceErrors {
    fn parts(&self) -> [(&'static str, f32); 4] {
        [("encoder", self.encoder), ("decoder", self.decoder), ("K", self.koopman), ("rollout", self.rollout)]
    }
}

pub(crate) fn equivariance_errors(sym: &StateSymmetry, model: &Model<f32>, params: &[f32]) -> EquivarianceErrors {
    let (dx, dz) = (model.state_dim(), model.latent_dim());
    let n = 9;
    let mut r = rng(41);
    let x: Vec<f32> = (0..dx * n).map(|_| r.random_range(-2.0..2.0)).collect();
    let z: Vec<f32> = (0..dz * n).map(|_| r.random_range(-2.0..2.0)).collect();
    let mut ws_e = model.encoder().workspace(n);
    let mut ws_d = model.decoder().workspace(n);
    let mut dense = vec![0.0; model.n_dense()];
    model.expand(params, &mut dense);
    let w = Weights::new(params, &dense);
    // The helpers take and return sample-major states; the model runs feature-major.
    let enc = |x: &[f32], ws: &mut crate::nn::NetWork<f32>| {
        let (xf, mut z) = (transposed_to_feature_major(x, dx), vec![0.0; dz * n]);
        model.encode(w, feature_major(&xf, dx, n), feature_major_mut(&mut z, dz, n), ws, Par::Seq);
        transposed_to_sample_major(&z, dz)
    };
    let dec = |z: &[f32], ws: &mut crate::nn::NetWork<f32>| {
        let (zf, mut x) = (transposed_to_feature_major(z, dz), vec![0.0; dx * n]);
        model.decode(w, feature_major(&zf, dz, n), feature_major_mut(&mut x, dx, n), ws, Par::Seq);
        transposed_to_sample_major(&x, dx)
    };
    let step = |z: &[f32]| {
        let (zf, mut y) = (transposed_to_feature_major(z, dz), vec![0.0; dz * n]);
        model.advance(w, feature_major(&zf, dz, n), feature_major_mut(&mut y, dz, n), Par::Seq);
        transposed_to_sample_major(&y, dz)
    };
    let ez = enc(&x, &mut ws_e);
    let dxz = dec(&z, &mut ws_d);
    let kz = step(&z);
    let scale = ez.iter().chain(&dxz).chain(&kz).fold(1.0f32, |m, v| m.max(v.abs()));
    let mut out = EquivarianceErrors { encoder: 0.0, decoder: 0.0, koopman: 0.0, rollout: 0.0 };
    for g in sym.group().elements() {
        let gx = sym.action_in_layout(model.state_layout(), g);
        let gz = sym.action_in_layout(model.latent_layout(), g);
        let e = max_diff(&enc(&apply(&gx, &x, dx), &mut ws_e), &apply(&gz, &ez, dz));
        out.encoder = out.encoder.max(e / scale);
        let e = max_diff(&dec(&apply(&gz, &z, dz), &mut ws_d), &apply(&gx, &dxz, dx));
        out.decoder = out.decoder.max(e / scale);
        let e = max_diff(&step(&apply(&gz, &z, dz)), &apply(&gz, &kz, dz));
        out.koopman = out.koopman.max(e / scale);
        // A rollout of 5 steps from enc(g x), decoded, is g times the rollout from enc(x).
        let (mut za, mut zb) = (enc(&apply(&gx, &x, dx), &mut ws_e), ez.clone());
        for _ in 0..5 {
            za = step(&za);
            zb = step(&zb);
        }
        let e = max_diff(&dec(&za, &mut ws_d), &apply(&gx, &dec(&zb, &mut ws_d), dx));
        out.rollout = out.rollout.max(e / scale);
    }
    out
}

fn trained_a_little(model: &Model<f32>, params: &mut [f32], steps: usize) {
    let (b, h) = (16, 2);
    let mut stepper = Stepper::new(model, b, h, 1e-2);
    let mut r = rng(42);
    for _ in 0..steps {
        for v in stepper.batch_mut().iter_mut() {
            *v = r.random_range(-1.0..1.0);
        }
        let l = stepper.step(model, params, b, StepOptions::plain(0.1), Par::Seq);
        assert!(l.total.is_finite());
    }
}

#[test]
fn edae_is_exactly_equivariant_at_init_and_after_training() {
    let robot = Robot::builtin("mini_cheetah").unwrap();
    let cases: Vec<(String, Representation, usize, usize)> = vec![
        ("C5".into(), regular_copies("C5", 2), 23, 20),
        ("C10".into(), regular_copies("C10", 1), 30, 30),
        ("K4xC2".into(), robot.representation("K4xC2").unwrap().clone(), 92, 32),
    ];
    for (name, rep, latent, hidden) in cases {
        let sym = StateSymmetry::new(&rep).unwrap();
        let model = build_model::<f32>(&edae_config(latent, hidden), &sym).unwrap();
        assert_eq!(model.latent_dim() % rep.dim(), 0);
        let mut params = model.init(&mut stream(7, 1));
        // Random K too: identity would hide its structure.
        let kr = model.koopman().param_range();
        let mut r = rng(43);
        for p in &mut params[kr] {
            *p = r.random_range(-0.5..0.5);
        }
        check_equivariance(&sym, &model, &params, &format!("{name} at init"));
        trained_a_little(&model, &mut params, 5);
        check_equivariance(&sym, &model, &params, &format!("{name} after 5 Adam steps"));
    }
}

#[test]
fn weights_packed_once_give_the_bits_of_weights_packed_per_product() {
    // The training step packs its bf16 layers' weights once (`Model::pack`); every product must
    // give what packing the weight itself gives: DAE, and eDAEs with real-type (C5, K4xC2 via
    // one-dimensional irreps) and complex-type blocks (C10's rotations, expanded dense blocks).
    if crate::bf16::skip_without_bf16("tests::weights_packed_once_give_the_bits_of_weights_packed_per_product") {
        return;
    }
    let robot = Robot::builtin("mini_cheetah").unwrap();
    let cases: Vec<(ModelKind, Representation, usize, usize)> = vec![
        (ModelKind::Dae, regular_copies("C5", 2), 23, 20),
        (ModelKind::Edae, regular_copies("C5", 2), 20, 20),
        (ModelKind::Edae, regular_copies("C10", 3), 90, 120),
        (ModelKind::Edae, robot.representation("K4xC2").unwrap().clone(), 92, 64),
    ];
    for (kind, rep, latent, hidden) in cases {
        let sym = StateSymmetry::new(&rep).unwrap();
        let cfg = ModelConfig { kind, ..edae_config(latent, hidden) };
        let f32_model = build_model::<f32>(&cfg, &sym).unwrap();
        // Every product in bf16, and the products the rule picks (here mostly f32: nothing or
        // little packed).
        for (everywhere, model) in [
            (true, f32_model.with_bf16_everywhere().unwrap()),
            (false, f32_model.with_precision(crate::Precision::Bf16).unwrap()),
        ] {
            let params = model.init(&mut stream(9, 1));
            let mut dense = vec![0.0; model.n_dense()];
            model.expand(&params, &mut dense);
            let mut packed = vec![crate::bf16::PackedLhs::default(); model.n_packs()];
            model.pack(&params, &dense, &mut packed);
            assert!(!everywhere || packed.iter().any(|p| !p.is_empty()), "{kind:?}: nothing packed");
            let (b, h) = (7, 3);
            let mut r = rng(46);
            let x: Vec<f32> = (0..model.state_dim() * b * (h + 1)).map(|_| r.random_range(-1.0..1.0)).collect();
            let run = |w: Weights<'_, f32>| {
                let mut grads = vec![0.0; model.n_params()];
                let mut work = model.step_work(b, h);
                let batch = crate::model::LossBatch::whole(&x, b, 0.1);
                let sums = model.loss_sums(w, Some(&mut grads), batch, &mut work, Par::Seq);
                let mut bits: Vec<u64> =
                    vec![sums.reconstruction.to_bits(), sums.prediction.to_bits(), sums.latent.to_bits()];
                bits.extend(grads.iter().map(|g| g.to_bits() as u64));
                bits
            };
            let each = run(Weights::new(&params, &dense));
            let once = run(Weights { params: &params, dense: &dense, packed: &packed });
            assert!(
                each == once,
                "{kind:?} {} (bf16 everywhere: {everywhere}): packed weights changed the loss or its gradient",
                rep.dim()
            );
        }
    }
}

#[test]
fn edae_in_bf16_is_equivariant_to_bf16_rounding() {
    // bf16 rounds each operand on its own, so g x and x round differently: the eDAE stays
    // equivariant to the rounding of its products' operands (2^-9 relative), not to f32's. The
    // measured errors (relative to the outputs' scale, printed) are at most 5.5e-3 here; the
    // bound leaves a factor of 3.6.
    if crate::bf16::skip_without_bf16("tests::edae_in_bf16_is_equivariant_to_bf16_rounding") {
        return;
    }
    let robot = Robot::builtin("mini_cheetah").unwrap();
    let cases: Vec<(String, Representation, usize, usize)> = vec![
        ("C10".into(), regular_copies("C10", 3), 90, 120),
        ("K4xC2".into(), robot.representation("K4xC2").unwrap().clone(), 92, 64),
    ];
    for (name, rep, latent, hidden) in cases {
        let sym = StateSymmetry::new(&rep).unwrap();
        let f32_model = build_model::<f32>(&edae_config(latent, hidden), &sym).unwrap();
        // Every product in bf16: at these sizes the rule keeps most of them in f32.
        let model = f32_model.with_bf16_everywhere().unwrap();
        let mut params = model.init(&mut stream(7, 1));
        let at_init = equivariance_errors(&sym, &model, &params);
        trained_a_little(&model, &mut params, 50);
        let trained = equivariance_errors(&sym, &model, &params);
        // The f32 model with the bf16-trained weights is exactly equivariant again.
        check_equivariance(&sym, &f32_model, &params, &format!("{name}: bf16-trained weights in f32"));
        for (when, errors) in [("at init", at_init), ("after 50 bf16 Adam steps", trained)] {
            eprintln!("{name} bf16 equivariance error {when}: {errors:?}");
            for (part, e) in errors.parts() {
                assert!(e <= 2e-2, "{name} {when}: {part}: relative error {e}");
            }
        }
        // No exactness for K4xC2 either, although its irreps are all one-dimensional (every g
        // flips signs in the isotypic basis, and rounding commutes with sign flips): the f32
        // change of basis between the layers sums a permuted input in another order, so g x and
        // x reach a bf16 product through values one f32 ulp apart, and where such a value sits
        // on a bf16 rounding boundary it rounds to another bf16. Measured (AVX-512 BF16, Zen 5):
        // 0 at init and for 40 Adam steps, then 5.1e-5 (rollout) after 50; the bound above holds.
        if name != "K4xC2" {
            // bf16 is really used: C10's rotations mix coordinates and the errors exceed f32's.
            assert!(at_init.encoder > 1e-4, "{name}: bf16 encoder error {} looks like f32", at_init.encoder);
        }
    }
}

fn regular_copies(group: &str, copies: usize) -> Representation {
    let g = Group::parse(group).unwrap();
    let reg = Representation::regular(&g).unwrap();
    Representation::direct_sum(std::iter::repeat_n(&reg, copies)).unwrap()
}

#[test]
fn koopman_spectrum_has_the_multiplicities_of_the_irreps() {
    // Real-type irreps: every eigenvalue of a block repeats d_k times. Complex type (C5's
    // 2-dim irreps): the block is Theta_1 (x) I + Theta_2 (x) J, whose spectrum is that of the
    // complex matrix Theta_1 + i Theta_2 together with its conjugates.
    let rep = regular_copies("D3", 2);
    let sym = StateSymmetry::new(&rep).unwrap();
    let model = build_model::<f32>(&edae_config(24, 12), &sym).unwrap();
    let mut params = model.init(&mut stream(1, 1));
    let mut r = rng(44);
    for p in &mut params[model.koopman().param_range()] {
        *p = r.random_range(-1.0..1.0);
    }
    let eig = koopman_eigenvalues(&model, &params).unwrap();
    assert_eq!(eig.len(), model.latent_dim());
    // D3's 2-dim irrep is real type: its block's eigenvalues come in equal pairs.
    let e: Vec<(f64, f64)> = eig.iter().filter(|(_, _, id)| id == "D3:E1").map(|&(a, b, _)| (a, b)).collect();
    assert_eq!(e.len(), 16);
    for &(a, b) in &e {
        let same = e.iter().filter(|&&(c, d)| (a - c).abs() + (b - d).abs() < 1e-4).count();
        assert!(same >= 2 && same % 2 == 0, "eigenvalue {a}+{b}i appears {same} times");
    }
    // C5: the complex block's eigenvalues are those of Theta_1 + i Theta_2 and their conjugates.
    let sym = StateSymmetry::new(&regular_copies("C5", 1)).unwrap();
    let model = build_model::<f32>(&edae_config(10, 10), &sym).unwrap();
    let mut params = model.init(&mut stream(2, 1));
    for p in &mut params[model.koopman().param_range()] {
        *p = r.random_range(-1.0..1.0);
    }
    let eig = koopman_eigenvalues(&model, &params).unwrap();
    for id in ["C5:1", "C5:2"] {
        let e: Vec<(f64, f64)> = eig.iter().filter(|(_, _, i)| i == id).map(|&(a, b, _)| (a, b)).collect();
        assert_eq!(e.len(), 4, "{id}");
        for &(a, b) in &e {
            assert!(
                e.iter().any(|&(c, d)| (a - c).abs() < 1e-4 && (b + d).abs() < 1e-4),
                "{id}: no conjugate of {a}+{b}i"
            );
        }
    }
    // A DAE has one block labelled "all".
    let dae = build_model::<f32>(&ModelConfig { kind: ModelKind::Dae, ..edae_config(7, 12) }, &sym).unwrap();
    let p = dae.init(&mut stream(3, 1));
    let eig = koopman_eigenvalues(&dae, &p).unwrap();
    assert!(
        eig.len() == 7 && eig.iter().all(|(re, im, id)| id == "all" && (*re - 1.0).abs() < 1e-6 && im.abs() < 1e-6)
    );
}

pub(crate) fn tiny_run(kind: ModelKind, seed: u64, epochs: u32) -> RunConfig {
    RunConfig {
        system: SystemConfig::Linear(LinearConfig {
            order: 5,
            state_dim: 10,
            noise_level: 2,
            n_constraints: 1,
            train_ratio: 0.1,
            data_seed: 1,
        }),
        model: ModelConfig {
            kind,
            latent_dim: 20,
            hidden: 20,
            layers: 3,
            activation: Activation::Elu,
            init: InitScheme::PAPER,
        },
        train: TrainConfig {
            hyper: TrainingSpec {
                epochs,
                batch_size: 256,
                lr: 3e-3,
                horizon: 2,
                eval_horizon: 10,
                test_horizon: 20,
                patience: 50,
                val_every: 2,
                precision: crate::Precision::F32,
                validation_precision: crate::Precision::F32,
                checkpoint_every: None,
            },
            latent_weight: if kind == ModelKind::Edae { 0.1 } else { 1.0 },
            seed,
            threads: 1,
            extra_threads: Default::default(),
            stop: None,
        },
    }
}

fn quiet() -> (impl FnMut(&crate::hooks::EpochReport) -> Flow, impl Fn() -> bool) {
    (|_: &crate::hooks::EpochReport| Flow::Continue, || false)
}

#[test]
fn training_learns_and_repeats_bit_for_bit() {
    let data = crate::experiment::load_dataset(&tiny_run(ModelKind::Dae, 0, 1).system, 2).unwrap();
    for kind in [ModelKind::Dae, ModelKind::DaeAug, ModelKind::Edae] {
        let cfg = tiny_run(kind, 5, 12);
        let (mut on_epoch, cancelled) = quiet();
        let a = crate::run_on(
            &data,
            &cfg,
            &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            Checkpointing::default(),
        )
        .unwrap();
        let first = a.history.first().unwrap().train_loss;
        let last = a.history.last().unwrap().train_loss;
        assert!(last < 0.5 * first, "{kind:?}: training loss {first} -> {last}");
        assert!(a.best_val_loss.is_finite() && a.state_pred_loss.is_finite());
        assert_eq!(a.pred_loss_per_step.len(), 21);
        let b = crate::run_on(
            &data,
            &cfg,
            &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            Checkpointing::default(),
        )
        .unwrap();
        assert_eq!(a.state_pred_loss.to_bits(), b.state_pred_loss.to_bits(), "{kind:?}");
        let losses = |r: &crate::RunReport| {
            r.history
                .iter()
                .map(|h| (h.train_loss.to_bits(), h.val_loss.map(|v| v.total.to_bits())))
                .collect::<Vec<_>>()
        };
        assert_eq!(losses(&a), losses(&b), "{kind:?}");
        let other = crate::run_on(
            &data,
            &tiny_run(kind, 6, 12),
            &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            Checkpointing::default(),
        )
        .unwrap();
        assert_ne!(a.state_pred_loss, other.state_pred_loss);
    }
}

#[test]
fn bf16_validation_trains_the_same_steps_and_stops_on_its_own_losses() {
    let data = crate::experiment::load_dataset(&tiny_run(ModelKind::Edae, 0, 1).system, 2).unwrap();
    // The eDAE's 25 copies of C5's regular representation: hidden blocks the rule runs in bf16.
    let mut f32_val = tiny_run(ModelKind::Edae, 4, 8);
    (f32_val.model.hidden, f32_val.model.latent_dim) = (128, 40);
    f32_val.train.hyper.precision = crate::Precision::Bf16;
    let mut bf16_val = f32_val.clone();
    bf16_val.train.hyper.validation_precision = crate::Precision::Bf16;
    let (mut on_epoch, cancelled) = quiet();
    let mut run = |cfg: &RunConfig| {
        crate::run_on(
            &data,
            cfg,
            &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            Checkpointing::default(),
        )
    };
    if crate::bf16::skip_without_bf16("tests::bf16_validation_trains_the_same_steps_and_stops_on_its_own_losses") {
        // Refused at once, naming the field that asks for bf16.
        f32_val.train.hyper.precision = crate::Precision::F32;
        bf16_val.train.hyper.precision = crate::Precision::F32;
        let e = run(&bf16_val).unwrap_err();
        assert!(matches!(e, crate::KoopmanError::Unsupported { field: "training.validation_precision", .. }), "{e}");
        return;
    }
    let (a, b) = (run(&f32_val).unwrap(), run(&bf16_val).unwrap());
    // Validation never feeds the steps: the training losses agree bit for bit.
    let train = |r: &crate::RunReport| r.history.iter().map(|h| h.train_loss.to_bits()).collect::<Vec<_>>();
    assert_eq!(train(&a), train(&b));
    // Its own losses: close to f32's (bf16 operands, f32 sums), not equal.
    let mut checks = 0;
    for (ha, hb) in a.history.iter().zip(&b.history) {
        if let (Some(x), Some(y)) = (ha.val_loss, hb.val_loss) {
            let e = ha.epoch;
            assert_ne!(x.total.to_bits(), y.total.to_bits(), "epoch {e}: the bf16 validation ran in f32");
            assert!((x.total - y.total).abs() <= 0.02 * x.total, "epoch {e}: {} against {}", y.total, x.total);
            checks += 1;
        }
    }
    assert_eq!(checks, 4);
    // The check it keeps is the best of its own losses, and the run repeats bit for bit.
    let best = b.history.iter().filter_map(|h| h.val_loss.map(|v| v.total)).fold(f64::INFINITY, f64::min);
    assert_eq!(b.best_val_loss.to_bits(), best.to_bits());
    let again = run(&bf16_val).unwrap();
    assert_eq!(again.state_pred_loss.to_bits(), b.state_pred_loss.to_bits());
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // The batch (256 windows, H = 2) splits into two gradient groups, so two threads really run
    // in parallel; the reductions have a fixed order, so every number must agree bit for bit.
    let data = crate::experiment::load_dataset(&tiny_run(ModelKind::Dae, 0, 1).system, 2).unwrap();
    let precisions: &[crate::Precision] =
        if crate::bf16::skip_without_bf16("tests::results_do_not_depend_on_the_thread_count (its bf16 half)") {
            &[crate::Precision::F32]
        } else {
            &[crate::Precision::F32, crate::Precision::Bf16]
        };
    for (&precision, kind) in
        precisions.iter().flat_map(|p| [ModelKind::Dae, ModelKind::DaeAug, ModelKind::Edae].map(|k| (p, k)))
    {
        let (mut on_epoch, cancelled) = quiet();
        let mut one = tiny_run(kind, 3, 6);
        one.train.hyper.precision = precision;
        if precision == crate::Precision::Bf16 {
            // Sizes where the rule runs some products in bf16 (the eDAE's 25 copies of C5's
            // regular representation: blocks of 25 and 50) and keeps others in f32 (the state's
            // 10 dimensions).
            (one.model.hidden, one.model.latent_dim) = (128, 40);
        }
        let mut two = one.clone();
        two.train.threads = 2;
        let a = crate::run_on(
            &data,
            &one,
            &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            Checkpointing::default(),
        )
        .unwrap();
        let b = crate::run_on(
            &data,
            &two,
            &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            Checkpointing::default(),
        )
        .unwrap();
        let bits = |r: &crate::RunReport| {
            let mut v: Vec<u64> = r
                .history
                .iter()
                .flat_map(|h| [h.train_loss.to_bits(), h.val_loss.map_or(-1.0, |v| v.total).to_bits()])
                .collect();
            v.push(r.state_pred_loss.to_bits());
            v.push(r.mse.to_bits());
            v.extend(r.pred_loss_per_step.iter().map(|x| x.to_bits()));
            v
        };
        assert_eq!(bits(&a), bits(&b), "{kind:?} {precision}: 1 and 2 threads differ");
        // Threads lent and taken back while it trains (a worker lending its machine's idle
        // cores): 0, 1 or 2 extra threads, changed at every poll and after every epoch.
        let mut lent = one.clone();
        lent.train.extra_threads = crate::par::ExtraThreads::new(2);
        let extra = lent.train.extra_threads.clone();
        let polls = std::cell::Cell::new(0usize);
        let (mut granted, mut seen) = (Vec::new(), std::collections::BTreeSet::new());
        let toggle = || {
            polls.set(polls.get() + 1);
            extra.grant(polls.get() % 3);
            false
        };
        let mut on_epoch_lent = |r: &crate::EpochReport| {
            extra.grant(r.epoch as usize % 3);
            granted.push(extra.granted());
            Flow::Continue
        };
        let c = crate::run_on(
            &data,
            &lent,
            &mut Hooks { on_epoch: &mut on_epoch_lent, cancelled: &toggle },
            Checkpointing::default(),
        )
        .unwrap();
        seen.extend(granted);
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), [0, 1, 2], "every grant was in force at some epoch");
        assert_eq!(bits(&a), bits(&c), "{kind:?} {precision}: threads lent while training changed a number");
    }
}

#[test]
fn a_hook_that_stops_ends_training_at_that_epoch_at_any_thread_count() {
    let data = crate::experiment::load_dataset(&tiny_run(ModelKind::Edae, 0, 1).system, 2).unwrap();
    let stop_at = 5;
    let run = |threads: usize| {
        let mut cfg = tiny_run(ModelKind::Edae, 2, 40);
        cfg.train.threads = threads;
        let mut seen = Vec::new();
        let mut on_epoch = |r: &crate::EpochReport| {
            seen.push(r.epoch);
            if r.epoch == stop_at { Flow::Stop } else { Flow::Continue }
        };
        let cancelled = || false;
        let hooks = &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled };
        let report = crate::run_on(&data, &cfg, hooks, Checkpointing::default()).unwrap();
        (report, seen)
    };
    let (one, seen) = run(1);
    assert_eq!(seen, (1..=stop_at).collect::<Vec<_>>());
    assert_eq!((one.epochs, one.history.len()), (stop_at, stop_at as usize));
    // The best check of the epochs trained is the tested model: validation every 2 epochs.
    assert_eq!(one.best_epoch % 2, 0);
    assert!(one.best_epoch <= stop_at && one.state_pred_loss.is_finite());
    let (two, seen) = run(2);
    assert_eq!(seen, (1..=stop_at).collect::<Vec<_>>());
    assert_eq!(two.epochs, stop_at);
    assert_eq!(two.state_pred_loss.to_bits(), one.state_pred_loss.to_bits());
    assert_eq!(two.model.params, one.model.params);
}

#[test]
fn cancellation_stops_between_batches() {
    let cfg = tiny_run(ModelKind::Dae, 0, 100);
    let mut epochs = 0;
    let mut on_epoch = |_: &crate::hooks::EpochReport| {
        epochs += 1;
        Flow::Continue
    };
    let count = std::cell::Cell::new(0);
    let cancelled = || {
        count.set(count.get() + 1);
        count.get() > 3
    };
    let err = crate::run(&cfg, &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled }, Checkpointing::default())
        .unwrap_err();
    assert!(matches!(err, crate::KoopmanError::Cancelled), "{err}");
    // It stopped at the first `true` (the fourth check), inside the first epoch: no epoch was
    // reported, and an epoch asks more than four times (once per batch).
    assert_eq!((count.get(), epochs), (4, 0));
    let asked = std::cell::Cell::new(0);
    let never = || {
        asked.set(asked.get() + 1);
        false
    };
    let mut quiet = |_: &crate::hooks::EpochReport| Flow::Continue;
    crate::run(
        &tiny_run(ModelKind::Dae, 0, 1),
        &mut Hooks { on_epoch: &mut quiet, cancelled: &never },
        Checkpointing::default(),
    )
    .unwrap();
    assert!(asked.get() > 4, "one epoch checks {} times", asked.get());
}

#[test]
fn trajectory_evaluation_matches_the_batch_loss() {
    // The validation loss over every window of a trajectory (each state encoded once, windows
    // rolled out together) equals the training loss of the same windows as one batch.
    let sym = StateSymmetry::new(&regular_copies("C5", 2)).unwrap();
    for kind in [ModelKind::Dae, ModelKind::Edae] {
        let model = build_model::<f32>(&ModelConfig { kind, ..edae_config(20, 20) }, &sym).unwrap();
        let mut params = model.init(&mut stream(4, 1));
        let mut r = rng(45);
        for p in &mut params[model.koopman().param_range()] {
            *p += r.random_range(-0.05..0.05);
        }
        let (dx, len, h) = (model.state_dim(), 23, 4);
        let traj =
            crate::eval::Series { len, data: (0..dx * len).map(|_| r.random_range(-1.0..1.0)).collect::<Vec<f32>>() };
        let mut eval = crate::eval::EvalWork::new(&model, h);
        let v = crate::eval::window_loss(&model, &params, std::slice::from_ref(&traj), 0.3, &mut eval, Par::Seq).total;
        let windows = crate::train::windows(std::slice::from_ref(&traj), h);
        let b = windows.len();
        let mut stepper = Stepper::new(&model, b, h, 1e-3);
        crate::train::fill_batch(dx, std::slice::from_ref(&traj), &windows, h, stepper.batch_mut());
        let mut work = model.step_work(b, h);
        let l = model.loss(&params, None, crate::model::LossBatch::whole(stepper.batch_mut(), b, 0.3), &mut work);
        assert!((v - l.total).abs() < 1e-5 * l.total, "{kind:?}: {v} vs {}", l.total);
        // The test metric is the batch's prediction term.
        let units = crate::eval::Units { to_dataset: None, standardization: None, observables: &[] };
        let m = crate::eval::test_metrics(&model, &params, std::slice::from_ref(&traj), &units, &mut eval, Par::Seq);
        assert!((m.state_pred_loss - l.prediction).abs() < 1e-5 * l.prediction, "{kind:?}");
        assert_eq!(m.windows, b);
    }
}

#[test]
fn evaluation_tasks_of_many_trajectories_give_the_batch_loss() {
    // Trajectories short enough to share a task and one split into several: the validation loss
    // and the test metric over all of their windows are those of one batch of every window.
    let sym = StateSymmetry::new(&regular_copies("C5", 2)).unwrap();
    let model = build_model::<f64>(&ModelConfig { kind: ModelKind::Dae, ..edae_config(20, 20) }, &sym).unwrap();
    let mut params = model.init(&mut stream(4, 2));
    let mut r = rng(46);
    for p in &mut params[model.koopman().param_range()] {
        *p += r.random_range(-0.05..0.05);
    }
    let (dx, h) = (model.state_dim(), 3);
    let lens = [40, 12, 2 * crate::eval::EVAL_WINDOWS + 7, 9, 100, 4];
    let trajs: Vec<crate::eval::Series<f64>> = lens
        .iter()
        .map(|&len| crate::eval::Series { len, data: (0..dx * len).map(|_| r.random_range(-1.0..1.0)).collect() })
        .collect();
    let mut eval = crate::eval::EvalWork::new(&model, h);
    let v = crate::eval::window_loss(&model, &params, &trajs, 0.3, &mut eval, Par::Seq);
    let units = crate::eval::Units { to_dataset: None, standardization: None, observables: &[] };
    let m = crate::eval::test_metrics(&model, &params, &trajs, &units, &mut eval, Par::Seq);
    let windows = crate::train::windows(&trajs, h);
    let b = windows.len();
    assert_eq!(b, lens.iter().map(|l| l - h).sum::<usize>());
    let mut stepper = Stepper::new(&model, b, h, 1e-3);
    crate::train::fill_batch(dx, &trajs, &windows, h, stepper.batch_mut());
    let mut work = model.step_work(b, h);
    let l = model.loss(&params, None, crate::model::LossBatch::whole(stepper.batch_mut(), b, 0.3), &mut work);
    for (what, got, want) in [
        ("total", v.total, l.total),
        ("reconstruction", v.reconstruction, l.reconstruction),
        ("prediction", v.prediction, l.prediction),
        ("test state_pred_loss", m.state_pred_loss, l.prediction),
    ] {
        assert!((got - want).abs() < 1e-12 * want, "{what}: {got} against {want}");
    }
    assert_eq!(m.windows, b);
    // Two threads: the same bits.
    let two = crate::par::Threads::new(2)
        .unwrap()
        .install(|par| crate::eval::window_loss(&model, &params, &trajs, 0.3, &mut eval, par));
    assert_eq!(two.total.to_bits(), v.total.to_bits());
}

#[test]
fn edae_scores_every_orbit_copy_like_its_original() {
    // What lets `run_on` evaluate the eDAE on the original trajectories only: on the
    // orbit-augmented mini-cheetah validation set (8 copies), every metric, per-observable errors
    // in original units included, equals the metric on the originals up to rounding.
    let config = crate::data::mini_cheetah::MiniCheetahConfig {
        data_dir: std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data")),
        terrain: "flat".into(),
        group: "K4xC2".into(),
        train_ratio: 0.05,
    };
    let data = crate::data::mini_cheetah::dataset(&config, 5).unwrap();
    let sym = &data.symmetry;
    let model = build_model::<f32>(&edae_config(92, 16), sym).unwrap();
    let mut params = model.init(&mut stream(5, 1));
    let mut r = rng(46);
    for p in &mut params[model.koopman().param_range()] {
        *p += r.random_range(-0.02..0.02);
    }
    let dim = data.state_dim();
    let series = |ts: &[crate::data::Trajectory]| -> Vec<crate::eval::Series<f32>> {
        ts.iter()
            .map(|t| crate::eval::Series::from_f64(dim, &t.as_slice()[..300 * dim], Some(sym.to_model())))
            .collect()
    };
    let all = series(&data.val);
    let originals: Vec<_> = all.iter().step_by(data.orbit).cloned().collect();
    assert_eq!(data.orbit, 8);
    let mut to_dataset = vec![0.0; dim * dim];
    for j in 0..dim {
        for i in 0..dim {
            to_dataset[i * dim + j] = sym.to_model()[j * dim + i];
        }
    }
    let units = crate::eval::Units {
        to_dataset: Some(&to_dataset),
        standardization: data.standardization.as_ref(),
        observables: &data.observables,
    };
    let h = 10;
    let mut eval = crate::eval::EvalWork::new(&model, h);
    let full = crate::eval::test_metrics(&model, &params, &all, &units, &mut eval, Par::Seq);
    let reduced = crate::eval::test_metrics(&model, &params, &originals, &units, &mut eval, Par::Seq);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-4 * a.abs().max(1e-9);
    assert!(
        close(full.state_pred_loss, reduced.state_pred_loss),
        "{} vs {}",
        full.state_pred_loss,
        reduced.state_pred_loss
    );
    assert!(close(full.mse, reduced.mse));
    for (a, b) in full.observables.iter().zip(&reduced.observables) {
        assert!(close(a.1, b.1) && close(a.2, b.2), "{}: {a:?} vs {b:?}", a.0);
    }
    let vf = crate::eval::window_loss(&model, &params, &all, 0.1, &mut eval, Par::Seq).total;
    let vr = crate::eval::window_loss(&model, &params, &originals, 0.1, &mut eval, Par::Seq).total;
    assert!(close(vf, vr), "{vf} vs {vr}");
}

#[test]
fn a_step_reports_the_loss_of_its_own_windows() {
    // A batch smaller than the stepper's (the last batch of an epoch) uses fewer gradient groups;
    // the loss it reports is the loss of its windows, not mixed with a previous, larger batch.
    let sym = StateSymmetry::new(&regular_copies("C5", 2)).unwrap();
    for kind in [ModelKind::Dae, ModelKind::Edae] {
        let model = build_model::<f32>(&ModelConfig { kind, ..edae_config(20, 20) }, &sym).unwrap();
        let (dx, h, cap) = (model.state_dim(), 2, 500);
        let mut r = rng(46);
        let traj = crate::eval::Series {
            len: cap + h + 60,
            data: (0..dx * (cap + h + 60)).map(|_| r.random_range(-1.0..1.0)).collect::<Vec<f32>>(),
        };
        let trajs = std::slice::from_ref(&traj);
        let all = crate::train::windows(trajs, h);
        let mut stepper = Stepper::new(&model, cap, h, 1e-3);
        assert!(cap > 2 * stepper.chunk_windows(), "the full batch needs several gradient groups");
        let mut params = model.init(&mut stream(8, 1));
        stepper.step_on(&model, &mut params, (trajs, &all[..cap]), StepOptions::plain(0.5), Par::Seq);
        for small in [stepper.chunk_windows() / 2, stepper.chunk_windows() + 7] {
            let windows = &all[cap - small..cap];
            let mut x = vec![0.0f32; dx * small * (h + 1)];
            crate::train::fill_batch(dx, trajs, windows, h, &mut x);
            let mut work = model.step_work(small, h);
            let expected = model.loss(&params, None, crate::model::LossBatch::whole(&x, small, 0.5), &mut work);
            let reported = stepper.step_on(&model, &mut params, (trajs, windows), StepOptions::plain(0.5), Par::Seq);
            let rel = (reported.total - expected.total).abs() / expected.total;
            assert!(
                rel < 1e-5,
                "{kind:?}, {small} windows: reported {} for a loss of {}",
                reported.total,
                expected.total
            );
        }
    }
}

#[test]
fn a_step_on_windows_does_not_depend_on_their_order() {
    // The stepper sorts a batch's windows so that its chunks share states: any order of the
    // same windows gives the same bits, and the shared states give the loss of every window.
    let sym = StateSymmetry::new(&regular_copies("C5", 2)).unwrap();
    for kind in [ModelKind::Dae, ModelKind::Edae] {
        let model = build_model::<f32>(&ModelConfig { kind, ..edae_config(20, 20) }, &sym).unwrap();
        let (dx, h) = (model.state_dim(), 3);
        let mut r = rng(47);
        let trajs: Vec<crate::eval::Series<f32>> = (0..3)
            .map(|_| crate::eval::Series { len: 40, data: (0..dx * 40).map(|_| r.random_range(-1.0..1.0)).collect() })
            .collect();
        let mut all = crate::train::windows(&trajs, h);
        all.shuffle(&mut r);
        let batch = &all[..60];
        let mut sorted = batch.to_vec();
        sorted.sort_unstable();
        let params = model.init(&mut stream(8, 1));
        let step = |windows: &[(u32, u32)]| {
            let mut p = params.clone();
            let mut stepper = Stepper::new(&model, windows.len(), h, 1e-3);
            let l = stepper.step_on(&model, &mut p, (&trajs, windows), StepOptions::plain(0.5), Par::Seq);
            (l, p)
        };
        let (l_shuffled, p_shuffled) = step(batch);
        let (l_sorted, p_sorted) = step(&sorted);
        assert_eq!(l_shuffled, l_sorted, "{kind:?}");
        assert!(
            p_shuffled.iter().zip(&p_sorted).all(|(a, b)| a.to_bits() == b.to_bits()),
            "{kind:?}: parameters differ"
        );
        let mut x = vec![0.0f32; dx * batch.len() * (h + 1)];
        crate::train::fill_batch(dx, &trajs, batch, h, &mut x);
        let expected = model.loss(
            &params,
            None,
            crate::model::LossBatch::whole(&x, batch.len(), 0.5),
            &mut model.step_work(batch.len(), h),
        );
        assert!(
            (l_sorted.total - expected.total).abs() < 1e-5 * expected.total,
            "{kind:?}: {} against {}",
            l_sorted.total,
            expected.total
        );
        // With an augmentation's transform (any matrix): the loss of the transformed windows.
        let g: Vec<f32> = (0..dx * dx).map(|_| r.random_range(-0.5..0.5)).collect();
        let mut stepper = Stepper::new(&model, batch.len(), h, 1e-3);
        let opts = StepOptions { latent_weight: 0.5, transform: Some(&g) };
        let l_g = stepper.step_on(&model, &mut params.clone(), (&trajs, batch), opts, Par::Seq);
        let n = batch.len() * (h + 1);
        let mut gx = vec![0.0f32; x.len()];
        let (gm, xm) = (crate::nn::mat::mat(&g, dx, dx), feature_major(&x, dx, n));
        crate::nn::mat::gemm(feature_major_mut(&mut gx, dx, n), faer::Accum::Replace, gm, xm, 1.0, Par::Seq);
        let whole = crate::model::LossBatch::whole(&gx, batch.len(), 0.5);
        let expected = model.loss(&params, None, whole, &mut model.step_work(batch.len(), h));
        let rel = (l_g.total - expected.total).abs() / expected.total;
        assert!(rel < 1e-5, "{kind:?} transformed: {} against {}", l_g.total, expected.total);
    }
}

#[test]
fn initialisation_follows_the_reference_implementation() {
    // Measured moments of the initial parameters (every draw is independent, so the sample
    // moments over a layer's thousands of entries are within a few percent of the exact ones).
    let stats = |v: &[f64]| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let max = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        (mean, var, max)
    };
    // eDAE: escnn's generalised He initialisation, Theta ~ N(0, 1 / (S M_in)), zero biases.
    let sym = StateSymmetry::new(&regular_copies("C10", 3)).unwrap();
    let cfg = ModelConfig { latent_dim: 60, hidden: 128, layers: 5, ..edae_config(60, 128) };
    let model = build_model::<f64>(&cfg, &sym).unwrap();
    let params = model.init(&mut stream(9, 1));
    let hidden = sym.regular_layout(12);
    let layouts = [(sym.state_layout().clone(), hidden.clone()), (hidden.clone(), hidden)];
    for (i, (l, (input, output))) in model.encoder().linears().zip(&layouts).enumerate() {
        assert!(l.bias_vector(&params).iter().all(|&v| v == 0.0), "encoder layer {i}: bias not zero");
        // Every nonzero entry of W is +-one coefficient of its irrep block k (I, or J for the
        // complex-type irreps), of variance 1 / (S_k M_in): E[w^2 S_k M_in] = 1, E[w] = 0.
        let w = l.dense_matrix(&params);
        let (rows, cols) = (l.dim_out(), l.dim_in());
        let (mut scaled, mut sum, mut n) = (0.0, 0.0, 0usize);
        for blk in output.blocks() {
            let s_k = sym.irreps().irreps[blk.irrep].endomorphisms.len() as f64;
            let m_in = input.block(blk.irrep).unwrap().mult as f64;
            for r in blk.offset..blk.offset + blk.dim() {
                for c in 0..cols {
                    let v = w[c * rows + r];
                    if v != 0.0 {
                        scaled += v * v * s_k * m_in;
                        sum += v;
                        n += 1;
                    }
                }
            }
        }
        let (second, mean) = (scaled / n as f64, sum / n as f64);
        assert!((second - 1.0).abs() < 0.25, "encoder layer {i}: E[w^2 S M_in] = {second}");
        assert!(mean.abs() < 0.05, "encoder layer {i}: mean {mean}");
    }
    // DAE with ELU: hidden layers +-1/sqrt(fan_in), the head +-sqrt(3/fan_in), biases
    // +-1/sqrt(fan_in); with ReLU the hidden layers are +-sqrt(6/fan_in).
    let plain = StateSymmetry::new(&Representation::trivial(&Group::parse("C1").unwrap(), 30).unwrap()).unwrap();
    for (activation, hidden_gain) in [(Activation::Elu, 1.0), (Activation::Relu, 6f64.sqrt())] {
        let cfg = ModelConfig { kind: ModelKind::Dae, activation, ..cfg.clone() };
        let model = build_model::<f64>(&cfg, &plain).unwrap();
        let params = model.init(&mut stream(10, 1));
        for net in [model.encoder(), model.decoder()] {
            let n = net.linears().count();
            for (i, l) in net.linears().enumerate() {
                let fan = l.dim_in() as f64;
                let bound = if i + 1 == n { 3f64.sqrt() } else { hidden_gain } / fan.sqrt();
                let (_, var, max) = stats(&l.dense_matrix(&params));
                assert!(max <= bound && max > 0.95 * bound, "{activation:?} layer {i}: max {max}, bound {bound}");
                assert!((var / (bound * bound / 3.0) - 1.0).abs() < 0.1, "{activation:?} layer {i}: variance {var}");
                let (_, _, bmax) = stats(&l.bias_vector(&params));
                assert!(
                    bmax <= 1.0 / fan.sqrt() && bmax > 0.8 / fan.sqrt(),
                    "{activation:?} layer {i}: bias max {bmax}"
                );
            }
        }
    }
}

/// The paper's reference configuration on the reference dataset (`data/reference/c10_state30`):
/// the 12 training trajectories of `train_subset_0.1.json`, |Z| = 60, 128 hidden units, 5
/// layers, ELU, batch 1024, Adam 1e-3, H = 2, validation H = 20.
pub(crate) fn reference_run(kind: ModelKind, seed: u64, epochs: u32) -> RunConfig {
    use crate::data::trajectories::{TrainSelection, TrajectoriesConfig};
    RunConfig {
        system: SystemConfig::Trajectories(TrajectoriesConfig {
            dir: std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/reference/c10_state30")),
            group: None,
            train: TrainSelection::Indices(vec![45, 95, 56, 84, 98, 41, 80, 108, 48, 2, 53, 52]),
        }),
        model: ModelConfig {
            kind,
            latent_dim: 60,
            hidden: 128,
            layers: 5,
            activation: Activation::Elu,
            init: InitScheme::PAPER,
        },
        train: TrainConfig {
            hyper: TrainingSpec {
                epochs,
                batch_size: 1024,
                lr: 1e-3,
                horizon: 2,
                eval_horizon: 20,
                test_horizon: 99,
                patience: 50,
                val_every: epochs,
                precision: crate::Precision::F32,
                validation_precision: crate::Precision::F32,
                checkpoint_every: None,
            },
            latent_weight: if kind == ModelKind::Edae { 0.1 } else { 1.0 },
            seed,
            threads: 1,
            extra_threads: Default::default(),
            stop: None,
        },
    }
}

#[test]
fn learns_as_fast_as_the_reference_implementation_on_its_own_data() {
    // Bounds from the reference's own curves (data/reference/c10_state30/curves, the paper's
    // code on this data, seeds 0 and 1): after 20 epochs its training loss was 0.644 / 0.652
    // (DAE) and 0.235 / 0.224 (eDAE), its validation loss 0.946 / 0.945 (DAE) and 0.265 / 0.253
    // (eDAE). Ours must be within 15% of the worse reference seed, every seed, and the eDAE
    // ahead of the DAE on validation, as in the paper.
    let bounds = [(ModelKind::Dae, 0.6517 * 1.15, 0.9455 * 1.15), (ModelKind::Edae, 0.2354 * 1.15, 0.2650 * 1.15)];
    let data = crate::experiment::load_dataset(&reference_run(ModelKind::Dae, 0, 1).system, 2).unwrap();
    assert_eq!((data.train.len(), data.val.len(), data.state_dim()), (12, 260, 30));
    for seed in [0, 1] {
        let mut val = Vec::new();
        for (kind, train_bound, val_bound) in bounds {
            let cfg = reference_run(kind, seed, 20);
            let sym = &data.symmetry;
            let model = build_model::<f32>(&cfg.model, sym).unwrap();
            let map = (kind == ModelKind::Edae).then(|| sym.to_model());
            let series = |ts: &[crate::data::Trajectory]| -> Vec<crate::eval::Series<f32>> {
                ts.iter().map(|t| crate::eval::Series::from_f64(30, t.as_slice(), map)).collect()
            };
            // The eDAE scores every orbit copy like its original: validate on the originals.
            let originals: Vec<_> =
                if kind == ModelKind::Edae { data.val.iter().step_by(10).cloned().collect() } else { data.val.clone() };
            let (mut on_epoch, cancelled) = quiet();
            let (train_s, val_s) = (series(&data.train), series(&originals));
            let trained = crate::train::train(
                &model,
                crate::train::TrainingData { train: &train_s, val: &val_s, augment: &[] },
                &cfg.train,
                &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            )
            .unwrap();
            let last = trained.history.last().unwrap();
            let v = last.val_loss.unwrap().total;
            assert!(
                last.train_loss < train_bound,
                "{kind:?} seed {seed}: training loss {} after 20 epochs, bound {train_bound}",
                last.train_loss
            );
            assert!(v < val_bound, "{kind:?} seed {seed}: validation loss {v} after 20 epochs, bound {val_bound}");
            val.push(v);
        }
        assert!(val[1] < 0.5 * val[0], "seed {seed}: eDAE validation {} against DAE {}", val[1], val[0]);
    }
}

/// Collects every checkpoint it is offered (one at every batch boundary and after every epoch).
struct Everything(std::sync::Mutex<Vec<crate::TrainState<f32>>>);

impl crate::CheckpointSink for Everything {
    fn due(&self, _: crate::Boundary) -> bool {
        true
    }
    fn save(&self, state: &crate::TrainState<f32>) {
        self.0.lock().unwrap().push(state.clone());
    }
}

/// A run resumed from any of its checkpoints (mid-epoch or at an epoch's end) gives the bits of
/// the uninterrupted run: the result, the best epoch, every epoch's report.
#[test]
fn a_run_resumed_from_any_checkpoint_repeats_the_uninterrupted_run_bit_for_bit() {
    for kind in [ModelKind::DaeAug, ModelKind::Edae] {
        let mut cfg = tiny_run(kind, 9, 7);
        // Several batches an epoch, a validation every other epoch, early stopping possible.
        cfg.train.hyper.batch_size = 64;
        cfg.train.hyper.patience = 2;
        let data = crate::experiment::load_dataset(&cfg.system, cfg.train.hyper.horizon).unwrap();
        let (mut on_epoch, cancelled) = quiet();
        let clean = crate::run_on(
            &data,
            &cfg,
            &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
            Checkpointing::default(),
        )
        .unwrap();
        let sink = Everything(std::sync::Mutex::new(Vec::new()));
        let checkpoints = crate::Checkpointing { sink: Some(&sink), resume: None };
        let watched =
            crate::run_on(&data, &cfg, &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled }, checkpoints)
                .unwrap();
        let states = sink.0.into_inner().unwrap();
        assert!(
            states.len() > 10
                && states.iter().any(|s| s.in_epoch.is_some())
                && states.iter().any(|s| s.in_epoch.is_none())
        );
        let bits = |r: &crate::RunReport| {
            let h: Vec<(u32, u64, Option<u64>)> = r
                .history
                .iter()
                .map(|e| (e.epoch, e.train_loss.to_bits(), e.val_loss.map(|v| v.total.to_bits())))
                .collect();
            (
                r.state_pred_loss.to_bits(),
                r.best_epoch,
                r.epochs,
                r.model.params.iter().map(|p| p.to_bits()).collect::<Vec<_>>(),
                h,
            )
        };
        assert_eq!(bits(&watched), bits(&clean), "{kind:?}: taking checkpoints changes nothing");
        // Six of them, from the first to the last, mid-epoch and epoch ends among them.
        let n = states.len();
        for i in [0, n / 5, 2 * n / 5 + 1, 3 * n / 5, 4 * n / 5 + 1, n - 1] {
            let state = &states[i];
            let mut replayed = Vec::new();
            let mut on = |r: &crate::EpochReport| {
                replayed.push(r.epoch);
                Flow::Continue
            };
            let resume = crate::Checkpointing { sink: None, resume: Some(state) };
            let again =
                crate::run_on(&data, &cfg, &mut Hooks { on_epoch: &mut on, cancelled: &cancelled }, resume).unwrap();
            assert_eq!(
                bits(&again),
                bits(&clean),
                "{kind:?}: resumed from checkpoint {i} (epoch {}, {:?})",
                state.epochs_done,
                state.in_epoch
            );
            assert_eq!(replayed, (1..=clean.epochs).collect::<Vec<_>>(), "every epoch reported once, in order");
        }
    }
}

/// Keeps the last checkpoint it is asked to save (only at a pause: `due` says no elsewhere).
struct AtPause(std::sync::Mutex<Option<crate::TrainState<f32>>>);

impl crate::CheckpointSink for AtPause {
    fn due(&self, _: crate::Boundary) -> bool {
        false
    }
    fn save(&self, state: &crate::TrainState<f32>) {
        *self.0.lock().unwrap() = Some(state.clone());
    }
}

/// A model search's rungs: a run paused at a validation check and resumed from the checkpoint
/// it saved there repeats the uninterrupted run bit for bit, through several pauses; a run
/// stopped at a check (a pruned trial) is the same model whether it trained to the check or
/// resumed from the pause there.
#[test]
fn a_run_paused_at_its_rungs_and_resumed_repeats_the_uninterrupted_run() {
    for kind in [ModelKind::Dae, ModelKind::Edae] {
        let mut cfg = tiny_run(kind, 9, 12);
        cfg.train.hyper.batch_size = 64;
        cfg.train.hyper.val_every = 2;
        cfg.train.hyper.patience = 100;
        let data = crate::experiment::load_dataset(&cfg.system, cfg.train.hyper.horizon).unwrap();
        let (mut on_epoch, cancelled) = quiet();
        let mut hooks = Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled };
        let clean = crate::run_on(&data, &cfg, &mut hooks, Checkpointing::default()).unwrap();
        let bits = |r: &crate::RunReport| {
            (
                r.state_pred_loss.to_bits(),
                r.best_epoch,
                r.epochs,
                r.model.params.iter().map(|p| p.to_bits()).collect::<Vec<_>>(),
                r.history.iter().map(|e| e.train_loss.to_bits()).collect::<Vec<_>>(),
            )
        };
        // Pause at checks 1 and 3 (epochs 2 and 6), then run to the end.
        let mut state: Option<crate::TrainState<f32>> = None;
        for checks in [1u32, 3] {
            let mut paused = cfg.clone();
            paused.train.stop = Some(crate::StopAt { checks, pause: true });
            let sink = AtPause(std::sync::Mutex::new(None));
            let c = crate::Checkpointing { sink: Some(&sink), resume: state.as_ref() };
            match crate::run_on(&data, &paused, &mut hooks, c) {
                Err(crate::KoopmanError::Paused { checks: at, epoch }) => assert_eq!((at, epoch), (checks, 2 * checks)),
                other => panic!("{kind:?}: expected a pause at check {checks}, got {:?}", other.map(|r| r.epochs)),
            }
            let saved = sink.0.into_inner().unwrap().expect("the pause saves a checkpoint");
            assert_eq!((saved.epochs_done, saved.in_epoch.is_none()), (2 * checks, true));
            // Resumed at the pause with the same stop: it pauses again at once.
            let again = crate::Checkpointing { sink: None, resume: Some(&saved) };
            assert!(matches!(
                crate::run_on(&data, &paused, &mut hooks, again),
                Err(crate::KoopmanError::Paused { .. })
            ));
            state = Some(saved);
        }
        let resumed = crate::Checkpointing { sink: None, resume: state.as_ref() };
        let finished = crate::run_on(&data, &cfg, &mut hooks, resumed).unwrap();
        assert_eq!(bits(&finished), bits(&clean), "{kind:?}: paused twice and resumed");
        // Stopped at check 3: from scratch, and from the pause's checkpoint there.
        let mut stopped = cfg.clone();
        stopped.train.stop = Some(crate::StopAt { checks: 3, pause: false });
        let direct = crate::run_on(&data, &stopped, &mut hooks, Checkpointing::default()).unwrap();
        assert_eq!(direct.epochs, 6);
        assert!(direct.best_epoch <= 6);
        let from_pause = crate::Checkpointing { sink: None, resume: state.as_ref() };
        let evaluated = crate::run_on(&data, &stopped, &mut hooks, from_pause).unwrap();
        assert_eq!(bits(&evaluated).0, bits(&direct).0, "{kind:?}: the pruned model's test error");
        assert_eq!(bits(&evaluated).3, bits(&direct).3, "{kind:?}: the pruned model's parameters");
        // The stop changes nothing before it: the first 6 epochs are the uninterrupted run's.
        assert_eq!(bits(&direct).4[..], bits(&clean).4[..6]);
    }
}

#[test]
fn bf16_runs_only_where_the_padded_work_is_mostly_useful() {
    use crate::bf16::pays;
    // The rule is a function of the sizes, symmetric in the result's two sides (a column-major
    // result is computed transposed).
    for (m, k, n) in [(32, 32, 310), (4, 32, 310), (230, 10, 230), (51, 51, 640), (35, 32, 310), (20, 102, 640)] {
        assert_eq!(pays(m, k, n), pays(n, k, m), "{m} x {n} over {k}");
    }
    assert!(!pays(0, 32, 32) && !pays(32, 0, 32) && !pays(32, 32, 0));
    // Whole blocks of 32 pay; a side of 4 (a quarter of the padded block of 32 is real) or an
    // inner size of 10 (the first rollout step's Koopman gradient) does not.
    assert!(pays(32, 32, 320) && pays(256, 256, 310) && pays(256, 46, 310));
    assert!(!pays(4, 32, 310) && !pays(230, 10, 230));

    // At the paper's mini-cheetah eDAE sizes a bf16 model runs its hidden layers' 32 x 32
    // blocks in bf16 and keeps the products with 4 to 8 rows per irrep (the state's side) in
    // f32; f32 models run nothing in bf16.
    let rep = Robot::builtin("mini_cheetah").unwrap().representation("K4xC2").unwrap().clone();
    let sym = StateSymmetry::new(&rep).unwrap();
    let cfg = ModelConfig { activation: Activation::Relu, ..edae_config(230, 256) };
    let model = build_model::<f32>(&cfg, &sym).unwrap();
    assert!(crate::perf::step_products(&model, 512, 30).iter().all(|p| !p.bf16));
    let Ok(bf16) = model.with_precision(crate::Precision::Bf16) else {
        assert!(crate::bf16::skip_without_bf16("tests::bf16_runs_only_where_the_padded_work_is_mostly_useful"));
        return;
    };
    let products = crate::perf::step_products(&bf16, 512, 30);
    let hidden = products.iter().filter(|p| (p.rows, p.cols) == (32, 32) && p.layer != "koopman");
    assert!(hidden.clone().count() > 0 && hidden.clone().all(|p| p.bf16));
    let thin: Vec<_> = products.iter().filter(|p| p.rows.min(p.cols) <= 8).collect();
    assert!(!thin.is_empty() && thin.iter().all(|p| !p.bf16), "{thin:#?}");
    let everywhere = crate::perf::step_products(&model.with_bf16_everywhere().unwrap(), 512, 30);
    assert!(everywhere.iter().all(|p| p.bf16));

    // The floor's split: the FLOPs of the products in bf16, a share strictly between nothing
    // and everything (the changes of basis, the rollout and the thin products stay f32); all
    // of them with bf16 everywhere but the f32 changes of basis and rollout.
    use crate::perf::{eval_bf16_share, floor_seconds, step_bf16_share};
    let (f32_share, share) = (step_bf16_share(&model, 512, 30), step_bf16_share(&bf16, 512, 30));
    assert_eq!(f32_share, 0.0);
    assert!(share > 0.3 && share < 0.9, "{share}");
    // The products count each window once, also where the chunk size does not divide the
    // batch (the synthetic 1,024 windows of horizon 2 are 5 chunks of 192 and one of 64): their
    // FLOPs are proportional to the windows, and with bf16 everywhere the share is at most 1.
    let counted = |m: &Model<f32>, b: usize, h: usize| -> f64 {
        crate::perf::step_products(m, b, h).iter().map(|p| (p.rows * p.cols * p.n * p.products * p.chunks) as f64).sum()
    };
    for (b, h) in [(512, 30), (1024, 2), (100, 2), (7, 30)] {
        let c = crate::train::chunk_windows(b, h);
        let (per_window, per_chunk_window) = (counted(&bf16, b, h) / b as f64, counted(&bf16, c, h) / c as f64);
        assert!((per_window - per_chunk_window).abs() < 1e-12 * per_window, "{b} windows of horizon {h}");
        let everywhere = step_bf16_share(&model.with_bf16_everywhere().unwrap(), b, h);
        assert!(everywhere <= 1.0 && step_bf16_share(&bf16, b, h) <= everywhere, "{everywhere}");
    }
    let lens = [1000; 4];
    assert_eq!(eval_bf16_share(&model, &lens, 30), 0.0);
    let eval_share = eval_bf16_share(&bf16, &lens, 30);
    assert!(eval_share > 0.3 && eval_share < 0.9, "{eval_share}");
    // At peaks of 100 and 200 GFLOP/s, 1 GFLOP takes 10 ms in f32, 5 ms in bf16.
    assert!((floor_seconds(1e9, 0.0, (100.0, 200.0)) - 0.01).abs() < 1e-15);
    assert!((floor_seconds(1e9, share, (100.0, 200.0)) - 0.01 * (1.0 - share / 2.0)).abs() < 1e-15);
}

#[test]
fn a_bf16_model_whose_products_all_stay_f32_computes_the_f32_bits() {
    // State 10, hidden 20, latent 20: no product's padded work is 60% useful, so the bf16 model
    // runs every product in f32 and must agree with the f32 model bit for bit; the same model
    // with every product in bf16 does not.
    let cfg = tiny_run(ModelKind::Dae, 0, 1);
    let data = crate::experiment::load_dataset(&cfg.system, 2).unwrap();
    let model = build_model::<f32>(&cfg.model, &data.symmetry).unwrap();
    let Ok(bf16) = model.with_precision(crate::Precision::Bf16) else {
        assert!(crate::bf16::skip_without_bf16(
            "tests::a_bf16_model_whose_products_all_stay_f32_computes_the_f32_bits"
        ));
        return;
    };
    assert!(crate::perf::step_products(&bf16, 256, 2).iter().all(|p| !p.bf16));
    let params = model.init(&mut stream(5, 1));
    let (b, h) = (16, 2);
    let mut r = rng(47);
    let x: Vec<f32> = (0..model.state_dim() * b * (h + 1)).map(|_| r.random_range(-1.0..1.0)).collect();
    let bits = |m: &Model<f32>| {
        let mut grads = vec![0.0f32; m.n_params()];
        let loss =
            m.loss(&params, Some(&mut grads), crate::model::LossBatch::whole(&x, b, 1.0), &mut m.step_work(b, h));
        let mut v = vec![loss.total.to_bits()];
        v.extend(grads.iter().map(|g| g.to_bits() as u64));
        v
    };
    assert_eq!(bits(&model), bits(&bf16), "the rule kept everything in f32, yet the bits differ");
    assert_ne!(bits(&model), bits(&model.with_bf16_everywhere().unwrap()), "bf16 everywhere gave the f32 bits");
}
