//! The short version of `dha bench soak` (the full one: coordinator/BENCHMARKS.md). Needs no
//! root, but belongs with the cluster tests for its run time.

use std::process::{Command, Stdio};

use serde_json::Value;

use crate::harness::DHA;

#[test]
fn a_short_soak_loses_and_duplicates_nothing() {
    let out = Command::new(DHA)
        .args(["bench", "soak", "--jobs", "300", "--workers", "4", "--slots", "2", "--seconds", "20"])
        .args(["--fault-every", "2", "--points", "10", "--status-jobs", "10000", "--json"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let f: Value = serde_json::from_str(stdout.trim()).unwrap();
    eprintln!("{f}");
    assert_eq!(
        (f["done"].as_u64(), f["lost"].as_u64(), f["duplicated"].as_u64()),
        (Some(300), Some(0), Some(0)),
        "{f}"
    );
    assert_eq!(f["points_missing"], 0, "{f}");
    assert_eq!(f["coordinator_restarts"], 1, "{f}");
    assert!(f["worker_kills"].as_u64().unwrap() >= 3, "{f}");
    assert!(f["status_jobs"].as_u64().unwrap() >= 10_000, "{f}");
    assert!(f["status_query_ms"].as_f64().unwrap() < 100.0, "{f}");
    assert!(f["rss_start_kib"].as_u64().unwrap() > 0, "{f}");
}
