//! The `dha` binary on damaged user data: every case is one error line naming the file (and
//! the key or shape at fault), never a panic, and nothing is trained on what is wrong.
//! `dha data check` on crafted `.npy` headers, a `dataset.json` giving both `elements` and
//! `generators`, a non-orthogonal subgroup generator, splits too short for the horizons;
//! `dha train` on a split too short for its job; `dha predict --initial` with a crafted header.

use std::path::Path;
use std::process::{Command, Output};

fn dha(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dha"))
        .args(args)
        .current_dir(dir)
        .env_remove("DHA_DATA_DIR")
        .output()
        .expect("the dha binary runs")
}

/// Runs a command that must fail with a one-line error and returns that line.
fn error(dir: &Path, args: &[&str]) -> String {
    let out = dha(dir, args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} succeeded: {}", String::from_utf8_lossy(&out.stdout));
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(lines.last().is_some_and(|l| l.starts_with("error: ")), "{args:?}: {stderr}");
    lines.last().unwrap().to_string()
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let out = dha(dir, args);
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// A C5 dataset directory (`dha data export-linear`: 200 frames a trajectory) in `dir/data`.
fn dataset(dir: &Path) -> std::path::PathBuf {
    let data = dir.join("data");
    ok(dir, &["data", "export-linear", "--group", "C5", "--state-dim", "10", "--out", data.to_str().unwrap()]);
    data
}

/// A version 1.0 `.npy` file of float32 with `shape` (Python tuple text) and `values` zeros.
fn write_npy(path: &Path, shape: &str, values: usize) {
    let header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}\n");
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(header.len() as u16).to_le_bytes());
    b.extend_from_slice(header.as_bytes());
    b.extend(std::iter::repeat_n(0u8, 4 * values));
    std::fs::write(path, b).unwrap();
}

fn set_meta(data: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = data.join("dataset.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, v.to_string()).unwrap();
}

#[test]
fn data_check_refuses_shapes_that_overflow_or_wrap() {
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let d = data.to_str().unwrap();
    ok(tmp.path(), &["data", "check", d]);
    // 2^62 x 2^62 x 24 overflows; (2^62 + 1) x 3 x 24 wraps to 72 values in 64 bits, which
    // the file holds.
    for shape in ["(4611686018427387904, 4611686018427387904, 24)", "(4611686018427387905, 3, 24)"] {
        write_npy(&data.join("train.npy"), shape, 72);
        for args in [&["data", "check", d][..], &["data", "stats", d]] {
            let line = error(tmp.path(), args);
            assert!(line.contains("train.npy") && line.contains("more than 2147483648 (2^31) values"), "{line}");
        }
    }
    // A shape within the bound that the file does not hold.
    write_npy(&data.join("train.npy"), "(4, 200, 10)", 72);
    let line = error(tmp.path(), &["data", "check", d]);
    assert!(line.contains("train.npy: truncated: shape [4, 200, 10] of float32 needs 32000 bytes"), "{line}");
}

#[test]
fn data_check_names_what_is_wrong_in_dataset_json() {
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let d = data.to_str().unwrap();
    set_meta(&data, |v| v["representation"]["generators"] = "rep_state.npy".into());
    let line = error(tmp.path(), &["data", "check", d]);
    assert!(line.contains("dataset.json: `representation` gives both `elements` and `generators`: give one"), "{line}");
    // A subgroup generator 1% off orthogonal, refused without --group naming it.
    set_meta(&data, |v| {
        v["representation"].as_object_mut().unwrap().remove("generators");
        let mut m: Vec<Vec<f64>> = (0..10).map(|i| (0..10).map(|j| f64::from(u8::from(i == j))).collect()).collect();
        m[0][1] = 0.01;
        v["subgroups"] = serde_json::json!({"C1": {"generators": [m]}});
    });
    let line = error(tmp.path(), &["data", "check", d]);
    assert!(line.contains("subgroups.C1.generators: matrix 0 is not orthogonal: max |M^T M - I| = 1.000e-2"), "{line}");
}

#[test]
fn splits_too_short_for_the_horizons_name_their_file() {
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let d = data.to_str().unwrap();
    // 200 frames: the default test horizon 99 fits, 250 does not.
    let out = ok(tmp.path(), &["data", "check", d]);
    assert!(out.contains("horizons      training 2, validation 20, test 99"), "{out}");
    let line = error(tmp.path(), &["data", "check", d, "--test-horizon", "250"]);
    assert!(
        line.contains("test.npy: test trajectories of 200 frames (the shortest), too short for test windows of 251 states (training.test_horizon = 250)"),
        "{line}"
    );
    // A validation split of 15 frames: too short for the default validation windows of 21.
    let vals = vec![0.5f32; 26 * 15 * 10];
    let mut b = Vec::new();
    let header = "{'descr': '<f4', 'fortran_order': False, 'shape': (26, 15, 10), }\n";
    b.extend_from_slice(b"\x93NUMPY\x01\x00");
    b.extend_from_slice(&(header.len() as u16).to_le_bytes());
    b.extend_from_slice(header.as_bytes());
    b.extend(vals.iter().flat_map(|v| v.to_le_bytes()));
    std::fs::write(data.join("val.npy"), b).unwrap();
    let line = error(tmp.path(), &["data", "check", d]);
    assert!(line.contains("val.npy: validation trajectories of 15 frames") && line.contains("training.eval_horizon = 20"), "{line}");
    ok(tmp.path(), &["data", "check", d, "--eval-horizon", "14"]);
    // Training names the file too, before any epoch.
    let job = format!(
        r#"{{"system": {{"kind": "trajectories", "path": "{d}"}}, "model": {{"kind": "dae", "hidden": 16, "layers": 2}}, "training": {{"epochs": 1}}}}"#
    );
    std::fs::write(tmp.path().join("job.json"), job).unwrap();
    let line = error(tmp.path(), &["train", "job.json", "--out", "result.json", "--threads", "1"]);
    assert!(line.contains("val.npy: validation trajectories of 15 frames") && line.contains("windows of 21 states"), "{line}");
    assert!(!tmp.path().join("result.json").exists());
}

#[test]
fn predict_refuses_a_crafted_initial_state_file() {
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    let d = data.to_str().unwrap();
    let job = format!(
        r#"{{"system": {{"kind": "trajectories", "path": "{d}", "train_ratio": 0.1}}, "model": {{"kind": "dae", "hidden": 16, "layers": 2}}, "training": {{"epochs": 1, "batch_size": 256}}}}"#
    );
    std::fs::write(tmp.path().join("job.json"), job).unwrap();
    ok(tmp.path(), &["train", "job.json", "--out", "result.json", "--save-model", "m.safetensors", "--threads", "1"]);
    for (shape, values, says) in [
        ("(4611686018427387905, 10)", 10, "more than 2147483648 (2^31) values"),
        ("(3, 10)", 10, "truncated: shape [3, 10] of float32 needs 120 bytes"),
    ] {
        write_npy(&tmp.path().join("x0.npy"), shape, values);
        let line =
            error(tmp.path(), &["predict", "--model", "m.safetensors", "--initial", "x0.npy", "--steps", "5", "--out", "t.npy"]);
        assert!(line.contains("x0.npy") && line.contains(says), "{line}");
    }
    write_npy(&tmp.path().join("x0.npy"), "(1, 10)", 10);
    ok(tmp.path(), &["predict", "--model", "m.safetensors", "--initial", "x0.npy", "--steps", "5", "--out", "t.npy"]);
}
