//! A sweep's tail on one machine, with real `dha coordinator` and `dha worker` processes on
//! loopback and a real SQLite file: the idle worker lends its core to the job still running on
//! the other (the job holds the lock of the idle worker's loan file), takes it back when it gets
//! a job of its own (the loan file is removed), and the lent job's numbers are those of `dha
//! train` on one thread, bit for bit.

use std::fs::File;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use dha_test_support::deployment::noop_sweep;
use dha_test_support::{Deployment, wait_for};
use serde_json::Value;

const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// The loan files in `dir` (`lend-*`), and how many of them a borrower holds locked.
fn loans(dir: &Path) -> (usize, usize) {
    let Ok(entries) = std::fs::read_dir(dir) else { return (0, 0) };
    let (mut files, mut held) = (0, 0);
    for entry in entries.flatten() {
        if !entry.file_name().to_string_lossy().starts_with("lend-") {
            continue;
        }
        files += 1;
        // A held loan's lock is its borrower's: ours fails. (Ours, when it succeeds, is dropped
        // at once; a borrower scanning meanwhile retries 50 ms later.)
        if let Ok(file) = File::options().write(true).open(entry.path())
            && file.try_lock().is_err()
        {
            held += 1;
        }
    }
    (files, held)
}

const SYSTEM: &str = r#"{ kind = "linear", group = "C5", state_dim = 20, noise_level = 2, train_ratio = 1.0 }"#;
const MODEL: &str = r#"{ kind = "dae", latent_ratio = 2, hidden = 64 }"#;
const TRAINING: &str = r#"{ epochs = 60, patience = 60 }"#;

#[test]
fn the_idle_workers_core_goes_to_the_last_job_and_comes_back_and_no_number_changes() {
    let mut c = Deployment::new(DHA, "tail");
    let cores = c.dir.path().join("cores");
    let cores_arg = cores.display().to_string();
    c.start_coordinator(&[]);
    for id in ["a", "b"] {
        let args = ["--slots", "1", "--threads-per-job", "1", "--max-threads-per-job", "2", "--cores-dir", &cores_arg];
        c.start_worker(id, &args);
    }
    wait_for("both workers attached", Duration::from_secs(20), || {
        let out = c.client("status", &["--json"]);
        out.status.success()
            && serde_json::from_slice::<Value>(&out.stdout)
                .is_ok_and(|s| s["workers"].as_array().is_some_and(|w| w.len() == 2))
    });
    // Both idle: each lends its one thread, and nobody borrows.
    wait_for("both idle workers lending", Duration::from_secs(10), || loans(&cores) == (2, 0));

    // One training job of some seconds: the worker that runs it stops lending, and its job
    // borrows the other worker's thread.
    let long =
        format!("name = \"long\"\nseeds = [0]\n[base]\nsystem = {SYSTEM}\nmodel = {MODEL}\ntraining = {TRAINING}\n");
    let out = c.launch(&c.write("long.toml", &long), &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    wait_for("the idle worker's thread lent to the running job", Duration::from_secs(30), || loans(&cores) == (1, 1));

    // The idle worker gets a job of its own: it recalls its loan, and nothing is lent.
    let short = noop_sweep("short", 1, 3000, 2, "");
    let out = c.launch(&c.write("short.toml", &short), &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    wait_for("the loan recalled while both workers are busy", Duration::from_secs(20), || loans(&cores) == (0, 0));

    for sweep in ["long", "short"] {
        let counts = c.wait_finished(sweep, Duration::from_secs(300));
        assert_eq!(counts.done, 1, "{sweep}: {counts:?}");
    }
    wait_for("both idle workers lending again", Duration::from_secs(10), || loans(&cores) == (2, 0));

    // The job's numbers do not depend on the threads it was lent: `dha train`, one thread.
    let results = c.results_json(&["--sweep", "long"]);
    let lent = &results[0]["result"];
    let job = r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 20, "noise_level": 2, "train_ratio": 1.0},
        "model": {"kind": "dae", "latent_ratio": 2, "hidden": 64},
        "training": {"epochs": 60, "patience": 60}, "seed": 0}"#;
    let job_file = c.write("job.json", job);
    let result_file = c.dir.path().join("result.json");
    let out = Command::new(DHA)
        .args(["train", job_file.to_str().unwrap(), "--threads", "1", "--out", result_file.to_str().unwrap()])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let alone: Value = serde_json::from_str(&std::fs::read_to_string(&result_file).unwrap()).unwrap();
    for key in ["state_pred_loss", "mse", "best_val_loss", "best_epoch", "pred_loss_per_step"] {
        assert_eq!(lent[key], alone[key], "{key}: lent threads changed the job's numbers");
    }
}
