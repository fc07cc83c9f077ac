//! `dha estimate`: a sweep's cost from its counted work and this machine's measured speed,
//! with the calibration cached between runs and made again from nothing for another build or
//! machine. (How close the estimate comes to measured wall time is a benchmark, `dha bench
//! estimate`, recorded in koopman/BENCHMARKS.md: timings do not belong in tests.)

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// A small synthetic sweep: 2 models x 2 train ratios x 2 seeds = 8 jobs in 4 cases.
const SWEEP: &str = r#"
name = "estimate"
seeds = [0, 1]
[base]
system = { kind = "linear", group = "C5", state_dim = 10 }
model = { latent_ratio = 2, hidden = 32, layers = 3 }
training = { epochs = 20, batch_size = 128 }
[axes]
model = ["dae", "edae"]
train_ratio = [0.25, 1.0]
"#;

fn estimate(cache: &Path, sweep: &Path, extra: &[&str]) -> Output {
    Command::new(DHA)
        .args(["estimate", sweep.to_str().unwrap(), "--calibration-seconds", "0.2"])
        .args(extra)
        .env("DHA_CACHE_DIR", cache)
        .output()
        .unwrap()
}

fn json(cache: &Path, sweep: &Path, extra: &[&str]) -> Value {
    let out = estimate(cache, sweep, &[&["--json"], extra].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn case<'a>(e: &'a Value, model: &str, ratio: f64) -> &'a Value {
    e["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["params"]["model.kind"] == model && c["params"]["system.train_ratio"].as_f64() == Some(ratio))
        .unwrap_or_else(|| panic!("no case {model} {ratio} in {e}"))
}

#[test]
fn a_sweep_is_estimated_per_case_and_in_all_from_a_cached_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let sweep = dir.path().join("estimate.toml");
    std::fs::write(&sweep, SWEEP).unwrap();
    let cache = dir.path().join("cache");

    let first = json(&cache, &sweep, &["--workers", "1", "--slots", "1"]);
    assert_eq!(first["jobs"], 8);
    assert_eq!(first["cases"].as_array().unwrap().len(), 4);
    assert_eq!(first["measured"], 2, "one kind of job per model: {first}");
    assert_eq!(first["cached"], 0);
    assert!(cache.join("calibration.json").exists());
    let cpu_hours = first["cpu_hours"].as_f64().unwrap();
    let wall = first["wall_seconds"].as_f64().unwrap();
    assert!(cpu_hours > 0.0 && wall > 0.0, "{first}");
    // One slot runs the jobs one after the other: the wall time is the CPU time.
    assert!((wall / 3600.0 - cpu_hours).abs() <= 1e-9 * wall, "{wall} s against {cpu_hours} CPU-hours");
    let cases: f64 = first["cases"].as_array().unwrap().iter().map(|c| c["cpu_hours"].as_f64().unwrap()).sum();
    assert!((cases - cpu_hours).abs() <= 1e-9 * cpu_hours, "the cases add up: {cases} against {cpu_hours}");

    // The work is counted: 4x the training trajectories is about 4x the steps of a job.
    let (small, all) = (case(&first, "dae", 0.25), case(&first, "dae", 1.0));
    let ratio = all["parts"]["steps"].as_f64().unwrap() / small["parts"]["steps"].as_f64().unwrap();
    assert!((3.0..5.0).contains(&ratio), "steps at train_ratio 1 against 0.25: {ratio}");
    // Validation and test do not depend on the training subset.
    assert_eq!(all["parts"]["validation"], small["parts"]["validation"]);
    for c in first["cases"].as_array().unwrap() {
        let p = &c["parts"];
        let sum: f64 = ["data", "steps", "validation", "test"].iter().map(|k| p[k].as_f64().unwrap()).sum();
        assert!((sum - c["job_seconds"].as_f64().unwrap()).abs() < 1e-9 * sum, "{c}");
        assert_eq!(c["jobs"], 2, "two seeds per case");
    }

    // The work in GFLOP: the cases add up to the sweep's, and a part's seconds are its GFLOP at
    // the rate measured for its kind of job (the same for both training subsets of the DAE).
    let gflop = first["gflop"].as_f64().unwrap();
    let by_case: f64 = first["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let g = &c["job_gflop"];
            assert_eq!(g["data"], 0.0, "{c}");
            let one: f64 = ["steps", "validation", "test"].iter().map(|k| g[k].as_f64().unwrap()).sum();
            one * c["jobs"].as_f64().unwrap()
        })
        .sum();
    assert!(gflop > 0.0 && (by_case - gflop).abs() <= 1e-9 * gflop, "{by_case} against {gflop}");
    for part in ["steps", "validation", "test"] {
        let rate = |c: &Value| c["parts"][part].as_f64().unwrap() / c["job_gflop"][part].as_f64().unwrap();
        assert!((rate(small) / rate(all) - 1.0).abs() < 1e-9, "{part}: {small} against {all}");
    }

    // The floor: each case's GFLOP at this core's register peaks (f32 jobs: the f32 peak),
    // below the estimate, and adding up to the sweep's.
    let (f32_peak, bf16_peak) = (first["peaks"][0].as_f64().unwrap(), first["peaks"][1].as_f64().unwrap());
    assert!(f32_peak > 1.0 && bf16_peak >= f32_peak * 0.9, "{first}");
    let mut floor_hours = 0.0;
    for c in first["cases"].as_array().unwrap() {
        for part in ["steps", "validation", "test"] {
            let (g, f) = (c["job_gflop"][part].as_f64().unwrap(), c["job_floor"][part].as_f64().unwrap());
            assert!((f - g / f32_peak).abs() <= 1e-9 * f, "{part}: {f} s for {g} GFLOP at {f32_peak}: {c}");
            assert!(f < c["parts"][part].as_f64().unwrap(), "{part}: faster than the floor: {c}");
        }
        let one: f64 = ["steps", "validation", "test"].iter().map(|k| c["job_floor"][k].as_f64().unwrap()).sum();
        floor_hours += one * c["jobs"].as_f64().unwrap() / 3600.0;
    }
    let floor = first["floor_cpu_hours"].as_f64().unwrap();
    assert!((floor - floor_hours).abs() <= 1e-9 * floor && floor < cpu_hours, "{floor} against {floor_hours}");

    // The second estimate measures nothing and gives the same numbers.
    let again = json(&cache, &sweep, &["--workers", "1", "--slots", "1"]);
    assert_eq!(again["measured"], 0);
    assert_eq!(again["cached"], 2);
    assert_eq!(again["cpu_hours"], first["cpu_hours"]);
    assert_eq!(again["wall_seconds"], first["wall_seconds"]);

    // Two slots of two cores share the jobs: the same CPU-hours, less wall time.
    let two = json(&cache, &sweep, &["--workers", "2", "--slots", "1"]);
    assert_eq!(two["cpu_hours"], first["cpu_hours"]);
    assert!(two["wall_seconds"].as_f64().unwrap() < wall, "{two}");

    // --recalibrate measures again.
    let fresh = json(&cache, &sweep, &["--recalibrate", "--workers", "1", "--slots", "1"]);
    assert_eq!(fresh["measured"], 2);
    assert_eq!(fresh["gflop"], first["gflop"], "the work does not depend on the calibration");

    // A cache of another build or machine is not used.
    let path = cache.join("calibration.json");
    let mut stored: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    stored["build"] = Value::from("dha 0.0.0 (another build)");
    std::fs::write(&path, serde_json::to_vec(&stored).unwrap()).unwrap();
    let other = json(&cache, &sweep, &["--workers", "1", "--slots", "1"]);
    assert_eq!(other["measured"], 2, "{other}");

    // The table names the cases and the total.
    let out = estimate(&cache, &sweep, &[]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("model") && text.contains("train_ratio") && text.contains("CPU-hours"), "{text}");
    assert!(text.contains("estimate: 8 jobs"), "{text}");
    assert!(text.contains("floor: ") && text.contains("register-only peak"), "{text}");
}

#[test]
fn bad_estimates_say_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let missing = estimate(&cache, &dir.path().join("nope.toml"), &[]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("cannot read the sweep file"));

    let sweep = dir.path().join("bad.toml");
    std::fs::write(&sweep, SWEEP.replace("\"dae\", \"edae\"", "\"dae\", \"edea\"")).unwrap();
    let bad = estimate(&cache, &sweep, &[]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("bad.toml") && err.contains("axes.model"), "{err}");

    // A job larger than this machine is an error naming its size, not an allocation that ends
    // the process.
    let huge = dir.path().join("huge.toml");
    std::fs::write(&huge, "name = \"huge\"\nseeds = [0]\n[base]\nsystem = { kind = \"linear\", group = \"C5\", state_dim = 10 }\nmodel = { kind = \"dae\", hidden = 65536 }\n").unwrap();
    let out = estimate(&cache, &huge, &[]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cannot measure dae") && err.contains("needs an estimated") && err.contains("hidden 65536"),
        "{err}"
    );

    let zero = estimate(&cache, &sweep, &["--workers", "0"]);
    assert!(!zero.status.success());
    assert!(String::from_utf8_lossy(&zero.stderr).contains("--workers"));
}

/// A pruned search is estimated twice: in the worst case (every trial in full: the grid's
/// numbers) and as expected, below it; the expected share falls with a harder rule.
#[test]
fn a_pruned_search_has_an_expected_and_a_worst_case_cost() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let search = |reduction: u32| {
        format!(
            "name = \"pick\"\nseeds = [0]\n[base]\nsystem = {{ kind = \"linear\", group = \"C5\", state_dim = 10 }}\n\
             model = {{ kind = \"dae\", latent_ratio = 2, layers = 3 }}\ntraining = {{ epochs = 40, val_every = 1, batch_size = 128 }}\n\
             [search]\ntrials = 12\nhidden = {{ choice = [16, 32] }}\nlr = {{ log_uniform = [1e-4, 1e-2] }}\n\
             [prune]\nkind = \"asha\"\ngrace = 2\nreduction = {reduction}\n"
        )
    };
    let run = |name: &str, text: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        json(&cache, &path, &[])
    };
    let by3 = run("by3.toml", &search(3));
    let by4 = run("by4.toml", &search(4));
    let full = run("full.toml", search(3).split("[prune]").next().unwrap());
    assert!(full["pruned"].is_null(), "{full}");
    assert_eq!(by3["jobs"], 12);
    let worst = by3["cpu_hours"].as_f64().unwrap();
    assert!((worst - full["cpu_hours"].as_f64().unwrap()).abs() <= 0.25 * worst, "{by3} against {full}");
    let (e3, e4) = (by3["pruned"]["cpu_hours"].as_f64().unwrap(), by4["pruned"]["cpu_hours"].as_f64().unwrap());
    assert!(e3 > 0.0 && e3 < worst, "expected {e3}, worst {worst}");
    assert!(e4 < e3, "reduction 4 ({e4}) against 3 ({e3})");
    assert_eq!(by3["pruned"]["rule"], "asha");
    let text = estimate(&cache, &dir.path().join("by3.toml"), &[]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains("pruned search (asha): expected") && text.contains("if no trial is stopped"), "{text}");
}
