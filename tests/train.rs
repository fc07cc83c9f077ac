//! End-to-end tests of `dha train`: real (small) jobs on a synthetic system and on the
//! mini-cheetah recordings, the result JSON, and one-line errors for bad job files.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn dha(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dha"))
        .args(args)
        .current_dir(dir)
        .env_remove("DHA_DATA_DIR")
        .output()
        .expect("the dha binary runs")
}

fn train(job: &str, extra: &[&str]) -> (Value, String) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("job.json"), job).unwrap();
    // No --data-dir and no DHA_DATA_DIR: the repository's data/ directory is the default.
    let mut args = vec!["train", "job.json", "--out", "result.json"];
    args.extend_from_slice(extra);
    let out = dha(dir.path(), &args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "dha train failed: {stderr}");
    let text = std::fs::read_to_string(dir.path().join("result.json")).unwrap();
    (serde_json::from_str(&text).unwrap(), stderr)
}

fn num(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn linear_c5_job() {
    let job = r#"{
        "system": {"kind": "linear", "group": "C5", "state_dim": 10, "train_ratio": 0.1, "data_seed": 2},
        "model": {"kind": "edae", "hidden": 32, "layers": 3},
        "training": {"epochs": 6, "batch_size": 256, "eval_horizon": 10, "test_horizon": 30},
        "seed": 1
    }"#;
    let (r, stderr) = train(job, &["--threads", "1"]);
    // One progress line per validation check (epochs 2, 4, 6), then the summary.
    assert_eq!(stderr.lines().filter(|l| l.contains("val_loss")).count(), 3, "{stderr}");
    // state_pred_loss is the mean over windows and steps t = 0..H of the error norm, so the
    // mean of the per-step means; mse the mean squared error per coordinate, so (Jensen)
    // state_dim * mse >= state_pred_loss^2, equal only if every error had the same norm.
    let per_step: Vec<f64> = r["pred_loss_per_step"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(per_step.len(), 31);
    let (loss, mse) = (num(&r, "state_pred_loss"), num(&r, "mse"));
    let mean = per_step.iter().sum::<f64>() / per_step.len() as f64;
    assert!(
        loss > 0.0 && (loss - mean).abs() <= 1e-12 * loss,
        "state_pred_loss {loss} against the per-step mean {mean}"
    );
    assert!(10.0 * mse > loss * loss, "10 mse = {} <= state_pred_loss^2 = {}", 10.0 * mse, loss * loss);
    // The error grows along the rollout: the last step is worse than the reconstruction.
    assert!(per_step[30] > per_step[0], "{per_step:?}");
    assert_eq!(num(&r, "epochs"), 6.0);
    assert!((1.0..=6.0).contains(&num(&r, "best_epoch")));
    assert!(num(&r, "train_seconds") > 0.0 && num(&r, "params") > 0.0);
    assert_eq!(num(&r, "state_dim"), 10.0);
    assert_eq!(num(&r, "latent_dim"), 30.0);
    let eig = r["eigenvalues"].as_array().unwrap();
    assert_eq!(eig.len(), 30);
    for id in ["C5:0", "C5:1", "C5:2"] {
        assert!(eig.iter().any(|e| e["isotypic"] == id), "no eigenvalue of {id}");
    }
    let energy = &r["energy"];
    let subspaces = energy["subspaces"].as_array().unwrap();
    assert_eq!(subspaces.len(), 3);
    let frames = subspaces[0]["share"].as_array().unwrap().len();
    assert_eq!(frames, 200);
    for t in 0..frames {
        let total: f64 = subspaces.iter().map(|s| s["share"][t].as_f64().unwrap()).sum();
        assert!((total - 1.0).abs() < 1e-9);
    }
    assert!(r["observables"].as_array().unwrap().is_empty());
}

#[test]
fn mini_cheetah_flat_tiny_job() {
    let job = r#"{
        "system": {"kind": "mini_cheetah", "terrain": "flat", "group": "K4xC2", "train_ratio": 0.1},
        "model": {"kind": "dae_aug", "latent_ratio": 1, "hidden": 32, "layers": 3},
        "training": {"epochs": 2, "batch_size": 256, "horizon": 5, "eval_horizon": 5, "test_horizon": 10}
    }"#;
    let (r, _) = train(job, &["--threads", "2"]);
    // The thread count never changes a job's numbers: one thread gives the same bits.
    let (one, _) = train(job, &["--threads", "1"]);
    let timeless = |v: &Value| {
        let mut v = v.clone();
        v.as_object_mut().unwrap().remove("train_seconds");
        v
    };
    assert_eq!(timeless(&r), timeless(&one), "2 threads and 1 thread gave different results");
    assert_eq!(num(&r, "state_dim"), 46.0);
    assert_eq!(num(&r, "latent_dim"), 46.0);
    assert!((num(&r, "dt") - 0.003).abs() < 1e-12);
    let names: Vec<&str> = r["observables"].as_array().unwrap().iter().map(|o| o["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["joint_pos", "joint_vel", "base_z", "base_vel", "base_ori", "base_ang_vel"]);
    // Per observable: mse is the mean squared error per coordinate (joint angles: one per
    // joint, recovered from their cos/sin pair), mean_error the mean error norm over its
    // coordinates, so (Jensen) 0 < mean_error^2 <= coordinates * mse.
    let coordinates = [12.0, 12.0, 1.0, 3.0, 3.0, 3.0];
    for (o, c) in r["observables"].as_array().unwrap().iter().zip(coordinates) {
        let (mse, mean_error) = (num(o, "mse"), num(o, "mean_error"));
        assert!(mse.is_finite() && mean_error > 0.0, "{o}");
        assert!(
            mean_error * mean_error <= c * mse * (1.0 + 1e-12),
            "{}: mean_error^2 {} > {c} mse {}",
            o["name"],
            mean_error * mean_error,
            c * mse
        );
    }
    // Joint angle errors are angles: at most pi per joint.
    let joint = &r["observables"][0];
    assert!(num(joint, "mse") <= std::f64::consts::PI.powi(2));
    let energy = &r["energy"];
    assert!(energy["energy"].as_str().unwrap().contains("kinetic"));
    assert!(r["eigenvalues"].as_array().unwrap().iter().all(|e| e["isotypic"] == "all"));
}

fn bad_job(job: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("job.json"), job).unwrap();
    let out = dha(dir.path(), &["train", "job.json"]);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{job} was accepted");
    assert!(out.stdout.is_empty());
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one-line error expected, got {stderr:?}");
    assert!(lines[0].starts_with("error: job.json: "), "{stderr}");
    lines[0].to_owned()
}

#[test]
fn bad_job_files_name_the_field() {
    let line =
        bad_job(r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10}, "model": {"hidden": "wide"}}"#);
    assert!(line.contains("model.hidden"), "{line}");
    let line = bad_job(r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 12}}"#);
    assert!(line.contains("system.state_dim"), "{line}");
    let line = bad_job(
        r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10}, "training": {"epochs": 3, "lr": -1}}"#,
    );
    assert!(line.contains("training.lr"), "{line}");
    let line = bad_job(r#"{"system": {"kind": "mini_cheetah"}, "model": {"kind": "edae", "dropout": 0.5}}"#);
    assert!(line.contains("model") && line.contains("dropout"), "{line}");
}

#[test]
fn missing_data_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("job.json"), r#"{"system": {"kind": "mini_cheetah"}, "training": {"epochs": 1}}"#)
        .unwrap();
    let out = dha(dir.path(), &["train", "job.json", "--data-dir", "/nonexistent/data"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("bad_input") && stderr.contains("/nonexistent/data/mini_cheetah/flat"), "{stderr}");
}

#[test]
fn a_recorded_trajectories_job_on_the_reference_dataset() {
    // The paper's own C10 dataset, its 12 training trajectories, the paper's sizes: the
    // parameter counts are those of the paper's models on it (126,118 and 11,271).
    for (kind, params) in [("dae", 126_118.0), ("edae", 11_271.0)] {
        let job = format!(
            r#"{{
            "system": {{"kind": "trajectories", "path": "reference/c10_state30",
                        "train_trajectories": [45, 95, 56, 84, 98, 41, 80, 108, 48, 2, 53, 52]}},
            "model": {{"kind": "{kind}", "latent_ratio": 2}},
            "training": {{"epochs": 2, "eval_horizon": 5, "test_horizon": 20}},
            "seed": 3
        }}"#
        );
        let (r, _) = train(&job, &[]);
        assert_eq!(num(&r, "params"), params, "{kind}");
        assert_eq!(
            (num(&r, "state_dim"), num(&r, "latent_dim"), num(&r, "hidden")),
            (30.0, 60.0, if kind == "dae" { 128.0 } else { 120.0 })
        );
        assert!((num(&r, "dt") - 0.055000560147662504).abs() < 1e-15);
        assert_eq!(r["pred_loss_per_step"].as_array().unwrap().len(), 21);
        let isotypic: Vec<&str> =
            r["eigenvalues"].as_array().unwrap().iter().map(|e| e["isotypic"].as_str().unwrap()).collect();
        assert_eq!(isotypic.len(), 60);
        if kind == "edae" {
            assert!(isotypic.iter().all(|i| i.starts_with("C10:")), "{isotypic:?}");
        }
    }
}

#[test]
fn bad_trajectory_datasets_are_one_line_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("mine");
    std::fs::create_dir(&data).unwrap();
    std::fs::write(
        dir.path().join("job.json"),
        format!(r#"{{"system": {{"kind": "trajectories", "path": "{}"}}}}"#, data.display()),
    )
    .unwrap();
    let run = || {
        let out = dha(dir.path(), &["train", "job.json"]);
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let err = run();
    assert!(err.contains("bad_input") && err.contains("mine/dataset.json") && err.contains("cannot read"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    std::fs::write(data.join("dataset.json"), r#"{"format": 1, "dt": 0.1, "group": "C3", "representation": {"generators": "gen.npy"}, "val_test_orbit": "absent"}"#).unwrap();
    let err = run();
    assert!(err.contains("mine/train.npy"), "{err}");
    // dha data check says the same, and a good directory passes it.
    let out = dha(dir.path(), &["data", "check", data.to_str().unwrap()]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("mine/train.npy"));
    let out = dha(dir.path(), &["data", "check", concat!(env!("CARGO_MANIFEST_DIR"), "/data/reference/c10_state30")]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("C10 (order 10)") && stdout.contains("260 / 260 with the orbit"),
        "{stdout}"
    );
}
