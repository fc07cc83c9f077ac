//! Saved models: exact round trips, the dense form against the structured one, equivariance
//! after loading, and refusal of damaged or inconsistent files.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde_json::{Value, json};

use super::container::{self, Tensor, Values};
use super::*;
use crate::config::{ModelKind, RunConfig, SystemConfig};
use crate::data::Dataset;
use crate::data::mini_cheetah::MiniCheetahConfig;
use crate::experiment::{Evaluation, RunReport, evaluate_test, load_dataset, run_on};
use crate::hooks::Hooks;
use crate::tests::{check_equivariance, tiny_run};

const LIMIT: u64 = 1 << 30;

fn trained(config: &RunConfig) -> (Dataset, RunReport) {
    let data = load_dataset(&config.system, config.train.hyper.horizon).unwrap();
    let (mut on_epoch, cancelled) = (|_: &crate::hooks::EpochReport| crate::Flow::Continue, || false);
    let report = run_on(
        &data,
        config,
        &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled },
        crate::Checkpointing::default(),
    )
    .unwrap();
    (data, report)
}

fn record(r: &RunReport, test_horizon: usize) -> Record {
    Record {
        epochs: r.epochs,
        best_epoch: r.best_epoch,
        best_val_loss: finite(r.best_val_loss),
        test_horizon,
        test_windows: r.test_windows,
        state_pred_loss: finite(r.state_pred_loss),
        mse: finite(r.mse),
        spectral_radius: finite(r.spectral_radius),
    }
}

fn saved(config: &RunConfig, r: &RunReport) -> Vec<u8> {
    save(&SaveInput {
        model: &r.model,
        record: record(r, config.train.hyper.test_horizon),
        job: json!({"spec": "a job", "config_hash": "abc"}),
        dha_version: "test",
    })
    .unwrap()
}

fn koopman(bytes: &[u8]) -> SavedModel {
    match load(bytes, LIMIT).unwrap() {
        ModelFile::Koopman(m) => *m,
        ModelFile::Noop { .. } => panic!("a Koopman model"),
    }
}

/// The dense form, run in f64 straight from the file's tensors as any MLP runtime would: the
/// reference the forecasts are checked against.
fn dense_forecast(bytes: &[u8], x0: &[f64], steps: usize) -> Vec<f64> {
    let c = container::read(bytes).unwrap();
    let h: Header = {
        let mut m = c.header.clone();
        m.remove("tensors");
        serde_json::from_value(Value::Object(m)).unwrap()
    };
    let f = |name: &str| match &c.tensors[name].values {
        Values::F32(v) => v.iter().map(|&x| f64::from(x)).collect::<Vec<f64>>(),
        Values::F64(v) => v.clone(),
        Values::U8(_) => panic!("numbers"),
    };
    let layer = |l: &DenseLayer, x: &[f64]| -> Vec<f64> {
        let (w, b) = (f(&l.weight), f(&l.bias));
        let cols = x.len();
        (0..b.len())
            .map(|r| {
                let y = b[r] + (0..cols).map(|k| w[r * cols + k] * x[k]).sum::<f64>();
                match l.activation {
                    None => y,
                    Some(Activation::Relu) => y.max(0.0),
                    Some(Activation::Elu) => {
                        if y > 0.0 {
                            y
                        } else {
                            y.exp_m1()
                        }
                    }
                }
            })
            .collect()
    };
    let d = h.sizes.state;
    let std = h.standardization.as_ref().map(|s| (f(&s.mean), f(&s.std)));
    let mut out = Vec::new();
    for x in x0.chunks_exact(d) {
        out.extend_from_slice(x);
        let mut z: Vec<f64> = match &std {
            Some((m, s)) => x.iter().zip(m).zip(s).map(|((v, m), s)| (v - m) / s).collect(),
            None => x.to_vec(),
        };
        for l in &h.dense.encoder {
            z = layer(l, &z);
        }
        for _ in 0..steps {
            z = layer(&h.dense.koopman, &z);
            let mut y = z.clone();
            for l in &h.dense.decoder {
                y = layer(l, &y);
            }
            if let Some((m, s)) = &std {
                for ((v, m), s) in y.iter_mut().zip(m).zip(s) {
                    *v = *v * s + m;
                }
            }
            out.extend(y);
        }
    }
    out
}

fn relative_difference(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(1e-12f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max) / scale
}

/// Saves, loads and checks one trained model: bits of the parameters, one file per model,
/// the stored test metric reproduced by the evaluation of the loaded model, and forecasts of
/// the structured form against the dense form.
fn round_trip(config: &RunConfig, steps: usize) -> (SavedModel, Vec<u8>) {
    let (data, report) = trained(config);
    let bytes = saved(config, &report);
    assert_eq!(bytes, saved(config, &report), "a model is one file");
    let loaded = koopman(&bytes);
    assert_eq!(
        loaded.params.iter().map(|p| p.to_bits()).collect::<Vec<_>>(),
        report.model.params.iter().map(|p| p.to_bits()).collect::<Vec<_>>()
    );
    assert_eq!(loaded.header.record.state_pred_loss, Some(report.state_pred_loss));
    loaded.check_dataset(&data).unwrap();
    let how = Evaluation { horizon: config.train.hyper.test_horizon, threads: 1 };
    let again = evaluate_test(&loaded.model, &loaded.params, &data, loaded.kind(), how).unwrap();
    assert_eq!(again.metrics.state_pred_loss.to_bits(), report.state_pred_loss.to_bits(), "{:?}", loaded.kind());
    // Forecasts from test states, structured (f32) against dense (f64).
    let d = data.state_dim();
    let x0: Vec<f64> = data.test.iter().take(3).flat_map(|t| t.state(0).to_vec()).collect();
    let ours = loaded.forecast(&x0, steps);
    assert_eq!(ours.len(), 3 * (steps + 1) * d);
    assert_eq!(&ours[..d], &x0[..d], "the initial state first");
    let reference = dense_forecast(&bytes, &x0, steps);
    let diff = relative_difference(&ours, &reference);
    assert!(diff < 1e-5, "{:?}: structured and dense forecasts differ by {diff:e}", loaded.kind());
    (loaded, bytes)
}

#[test]
fn every_kind_round_trips_and_its_dense_form_forecasts_alike() {
    for kind in [ModelKind::Dae, ModelKind::DaeAug, ModelKind::Edae] {
        let (loaded, _) = round_trip(&tiny_run(kind, 3, 4), 20);
        if kind == ModelKind::Edae {
            check_equivariance(&loaded.symmetry, &loaded.model, &loaded.params, "loaded eDAE");
        }
    }
}

#[test]
fn a_standardised_mini_cheetah_edae_round_trips() {
    let mut config = tiny_run(ModelKind::Edae, 1, 1);
    config.system = SystemConfig::MiniCheetah(MiniCheetahConfig {
        data_dir: PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data")),
        terrain: "flat".into(),
        group: "K4xC2".into(),
        train_ratio: 0.05,
    });
    config.model.hidden = 16;
    config.model.latent_dim = 46;
    config.train.hyper.horizon = 5;
    config.train.hyper.test_horizon = 10;
    let (loaded, _) = round_trip(&config, 10);
    assert!(loaded.standardization.is_some());
    assert_eq!(loaded.header.group.name, "K4xC2");
    check_equivariance(&loaded.symmetry, &loaded.model, &loaded.params, "loaded mini-cheetah eDAE");
}

/// Rewrites a valid file with `edit` applied to its header and tensors, checksums recomputed:
/// what a careless (or malicious) tool would produce.
fn rewritten(
    bytes: &[u8],
    edit: impl FnOnce(&mut serde_json::Map<String, Value>, &mut BTreeMap<String, Tensor>),
) -> Vec<u8> {
    let mut c = container::read(bytes).unwrap();
    c.header.remove("tensors");
    edit(&mut c.header, &mut c.tensors);
    container::write(c.header, &c.tensors).unwrap()
}

#[test]
fn damaged_or_inconsistent_files_are_refused_with_their_reason() {
    let config = tiny_run(ModelKind::Edae, 5, 2);
    let (_, report) = trained(&config);
    let bytes = saved(&config, &report);
    let err = |b: &[u8]| load(b, LIMIT).map(|_| ()).unwrap_err();

    assert!(matches!(err(&bytes[..bytes.len() / 2]), ModelFileError::Truncated(_)));
    assert!(matches!(load(&bytes, 100), Err(ModelFileError::TooLarge { .. })));
    // A flipped byte in the tensor data, one in the middle of the file.
    for at in [bytes.len() - 1, bytes.len() / 2, 200] {
        let mut bad = bytes.clone();
        bad[at] ^= 0x10;
        assert!(load(&bad, LIMIT).is_err(), "byte {at} flipped and accepted");
    }
    // Consistent checksums, inconsistent content.
    let theta = rewritten(&bytes, |_, t| {
        let name = t.keys().find(|k| k.starts_with("structured.encoder.0.")).unwrap().clone();
        if let Values::F32(v) = &mut t.get_mut(&name).unwrap().values {
            v[0] += 0.5;
        }
    });
    assert!(err(&theta).to_string().contains("dense form of encoder.0"), "{}", err(&theta));
    let resized = rewritten(&bytes, |_, t| {
        let k = t.get_mut("dense.koopman.bias").unwrap();
        k.shape = vec![k.len() - 1];
        if let Values::F32(v) = &mut k.values {
            v.pop();
        }
    });
    assert!(err(&resized).to_string().contains("dense.koopman.bias"), "{}", err(&resized));
    let sizes = rewritten(&bytes, |h, _| h["sizes"]["latent"] = json!(7));
    assert!(err(&sizes).to_string().contains("sizes"), "{}", err(&sizes));
    let missing = rewritten(&bytes, |_, t| {
        t.remove("group.elements");
    });
    assert!(err(&missing).to_string().contains("group.elements"), "{}", err(&missing));
    let group = rewritten(&bytes, |h, _| h["group"]["name"] = json!("C7"));
    assert!(matches!(err(&group), ModelFileError::Inconsistent(_)));
}

#[test]
fn noop_models_are_files_of_their_own_kind() {
    let a = save_noop(json!({"seed": 3}), "test", 1000, 3).unwrap();
    assert_eq!(a, save_noop(json!({"seed": 3}), "test", 1000, 3).unwrap());
    assert_ne!(a, save_noop(json!({"seed": 4}), "test", 1000, 4).unwrap());
    match load(&a, LIMIT).unwrap() {
        ModelFile::Noop { payload, header, .. } => {
            assert_eq!(payload, 1000);
            assert_eq!(header["job"]["seed"], 3);
        }
        ModelFile::Koopman(_) => panic!("a no-op model"),
    }
}
