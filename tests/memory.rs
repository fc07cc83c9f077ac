//! A job's memory estimate (`dha_proto::memory`) against the peak resident memory `dha train`
//! measures of itself, for jobs of different kinds and sizes: within 25% each. The coordinator
//! routes jobs by this estimate and workers refuse jobs with it, so an estimate far below the
//! truth would let a worker run out of memory, and one far above would leave machines idle.

use std::process::Command;

const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// `memory: peak 98.8 MiB resident, estimated 97.0 MiB (...)` in bytes: (peak, estimate).
fn measured(stderr: &str) -> (f64, f64) {
    let line = stderr.lines().find(|l| l.starts_with("memory: peak ")).unwrap_or_else(|| panic!("no memory line in:\n{stderr}"));
    let size = |text: &str| {
        let mut it = text.split_whitespace();
        let v: f64 = it.next().unwrap().parse().unwrap();
        v * match it.next().unwrap() {
            "B" => 1.0,
            "KiB" => 1024.0,
            "MiB" => 1048576.0,
            "GiB" => 1073741824.0,
            u => panic!("unit {u}"),
        }
    };
    let peak = line.trim_start_matches("memory: peak ");
    let (peak, rest) = peak.split_once(" resident, estimated ").unwrap();
    (size(peak), size(rest.split(" (").next().unwrap()))
}

#[test]
fn the_memory_estimate_is_within_a_quarter_of_the_measured_peak() {
    let dir = tempfile::tempdir().unwrap();
    let linear = |group: &str, kind: &str, hidden: usize, batch: usize, ratio: f64| {
        format!(
            r#"{{"system": {{"kind": "linear", "group": "{group}", "state_dim": 30, "train_ratio": {ratio}}},
               "model": {{"kind": "{kind}", "hidden": {hidden}, "layers": 3}},
               "training": {{"epochs": 1, "batch_size": {batch}, "eval_horizon": 1, "test_horizon": 1}}}}"#
        )
    };
    let cases = [
        ("dae_hidden_1024", linear("C2", "dae", 1024, 256, 0.05)),
        ("dae_batch_2048", linear("C2", "dae", 1024, 2048, 0.2)),
        ("edae_c10", linear("C10", "edae", 1024, 256, 0.05)),
        (
            "mini_cheetah_edae",
            r#"{"system": {"kind": "mini_cheetah"}, "model": {"kind": "edae"}, "training": {"epochs": 1, "eval_horizon": 1, "test_horizon": 1}}"#.to_owned(),
        ),
    ];
    let mut report = Vec::new();
    for (name, job) in &cases {
        let path = dir.path().join(format!("{name}.json"));
        std::fs::write(&path, job).unwrap();
        let out = Command::new(DHA).args(["train", path.to_str().unwrap(), "--out", "/dev/null"]).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{name}: {stderr}");
        let (peak, estimate) = measured(&stderr);
        let ratio = estimate / peak;
        report.push(format!("{name}: peak {:.1} MiB, estimate {:.1} MiB ({:+.0}%)", peak / 1048576.0, estimate / 1048576.0, 100.0 * (ratio - 1.0)));
        assert!((0.75..=1.25).contains(&ratio), "{}", report.join("\n"));
    }
    eprintln!("{}", report.join("\n"));
}

#[test]
fn dha_train_refuses_a_job_larger_than_the_machine_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.json");
    std::fs::write(&path, r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10}, "model": {"kind": "dae", "hidden": 65536}}"#).unwrap();
    let out = Command::new(DHA).args(["train", path.to_str().unwrap()]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "an error exit, not an abort: {stderr}");
    assert!(
        stderr.contains("huge.json: the job needs an estimated 998.1 GiB of memory (model 996.7 GiB")
            && stderr.contains("hidden 65536")
            && stderr.contains("more than this machine may use"),
        "{stderr}"
    );
}
