//! End-to-end tests of `dha analyze`: the JSON contract and the error behaviour.

use std::process::{Command, Output};

use serde_json::Value;

fn dha(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dha")).args(args).output().expect("the dha binary runs")
}

/// Runs a command that must succeed and returns its JSON output.
fn json(args: &[&str]) -> Value {
    let out = dha(args);
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

/// Runs a command that must fail with a one-line error and returns the error line.
fn error(args: &[&str]) -> String {
    let out = dha(args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    assert!(out.stdout.is_empty(), "{args:?} printed to stdout");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: one-line error expected, got {stderr:?}");
    assert!(lines[0].starts_with("error: "), "{stderr}");
    lines[0].to_string()
}

fn irreps(report: &Value) -> Vec<(String, u64, String)> {
    report["irreps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| (k["id"].as_str().unwrap().into(), k["dim"].as_u64().unwrap(), k["type"].as_str().unwrap().into()))
        .collect()
}

fn multiplicities(report: &Value) -> Vec<u64> {
    report["regular"]["multiplicities"].as_array().unwrap().iter().map(|m| m.as_u64().unwrap()).collect()
}

#[test]
fn group_k4xc2() {
    let r = json(&["analyze", "group", "K4xC2"]);
    assert_eq!(r["group"], "K4xC2");
    assert_eq!(r["order"], 8);
    let irreps = irreps(&r);
    assert_eq!(irreps.len(), 8);
    assert_eq!(irreps[0], ("K4xC2:[0,0,0]".into(), 1, "real".into()));
    assert_eq!(irreps[7], ("K4xC2:[1,1,1]".into(), 1, "real".into()));
    assert_eq!(multiplicities(&r), [1; 8]);
    assert!(r["regular"]["max_error"].as_f64().unwrap() < 1e-12);
}

#[test]
fn group_cyclic_and_dihedral() {
    let r = json(&["analyze", "group", "C5"]);
    assert_eq!(r["order"], 5);
    assert_eq!(
        irreps(&r),
        [("C5:0".into(), 1, "real".into()), ("C5:1".into(), 2, "complex".into()), ("C5:2".into(), 2, "complex".into())]
    );
    // the regular representation holds irrep k d_k / S_k times
    assert_eq!(multiplicities(&r), [1, 1, 1]);
    let r = json(&["analyze", "group", "D4"]);
    assert_eq!(r["order"], 8);
    assert_eq!(irreps(&r).last().unwrap(), &("D4:E1".into(), 2, "real".into()));
    assert_eq!(multiplicities(&r), [1, 1, 1, 1, 2]);
    for name in ["C10", "C2xD3", "C3xC4", "C1"] {
        let r = json(&["analyze", "group", name]);
        assert_eq!(r["group"], name);
        assert!(r["regular"]["max_error"].as_f64().unwrap() < 1e-12, "{name}");
        let total: u64 = irreps(&r).iter().zip(multiplicities(&r)).map(|(k, m)| k.1 * m).sum();
        assert_eq!(total, r["order"].as_u64().unwrap(), "{name}");
    }
}

/// The element order a dataset.json's `elements` follow, and the generators its `generators`
/// give the images of.
#[test]
fn group_lists_its_element_order_and_generators() {
    let words = |r: &Value| r["elements"].as_array().unwrap().iter().map(|w| w.as_str().unwrap().to_owned()).collect::<Vec<_>>();
    let generators = |r: &Value| {
        r["generators"]
            .as_array()
            .unwrap()
            .iter()
            .map(|g| (g["name"].as_str().unwrap().to_owned(), g["element"].as_u64().unwrap()))
            .collect::<Vec<_>>()
    };
    let d3 = json(&["analyze", "group", "D3"]);
    assert_eq!(words(&d3), ["e", "r", "r^2", "s", "r s", "r^2 s"]);
    assert_eq!(generators(&d3), [("r".to_owned(), 1), ("s".to_owned(), 3)]);
    let c4 = json(&["analyze", "group", "C4"]);
    assert_eq!(words(&c4), ["e", "r", "r^2", "r^3"]);
    assert_eq!(generators(&c4), [("r".to_owned(), 1)]);
    let k4 = json(&["analyze", "group", "K4"]);
    assert_eq!(words(&k4), ["e", "r2", "r1", "r1 r2"]);
    assert_eq!(generators(&k4), [("r1".to_owned(), 2), ("r2".to_owned(), 1)]);
    let p = json(&["analyze", "group", "C2xD3"]);
    assert_eq!(words(&p).len(), 12);
    assert_eq!(words(&p)[7], "r1 r2");
    assert_eq!(words(&p)[11], "r1 r2^2 s2");
    assert_eq!(generators(&p), [("r1".to_owned(), 6), ("r2".to_owned(), 1), ("s2".to_owned(), 3)]);
    assert_eq!(words(&json(&["analyze", "group", "C1"])), ["e"]);
}

fn isotypic(report: &Value) -> Vec<(String, u64, u64)> {
    report["isotypic"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["irrep"].as_str().unwrap().into(), s["multiplicity"].as_u64().unwrap(), s["dim"].as_u64().unwrap()))
        .collect()
}

#[test]
fn rep_mini_cheetah() {
    for (label, subspaces) in [("K4xC2", 8), ("K4", 4), ("C2", 2)] {
        let r = json(&["analyze", "rep", "--robot", "mini_cheetah", "--group", label]);
        assert_eq!(r["group"], label);
        assert_eq!(r["dim"], 46);
        let iso = isotypic(&r);
        assert_eq!(iso.len(), subspaces, "{label}");
        assert_eq!(iso.iter().map(|s| s.2).sum::<u64>(), 46);
        assert!(iso.iter().all(|s| s.2 == s.1), "one-dimensional irreps only: {iso:?}");
        assert!(r["max_error"].as_f64().unwrap() < 1e-12);
    }
    let r = json(&["analyze", "rep", "--robot", "mini_cheetah", "--group", "K4xC2"]);
    let mut m: Vec<u64> = isotypic(&r).iter().map(|s| s.1).collect();
    m.sort_unstable();
    assert_eq!(m, [4, 4, 5, 5, 6, 7, 7, 8], "the reference implementation's multiplicities");
    assert_eq!(isotypic(&r)[0].0, "K4xC2:[0,0,0]");
}

#[test]
fn rep_from_a_file_matches_the_builtin() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.json");
    std::fs::write(&path, include_str!("../harmonics/robots/mini_cheetah.json")).unwrap();
    let from_file = json(&["analyze", "rep", "--robot-file", path.to_str().unwrap(), "--group", "K4"]);
    let builtin = json(&["analyze", "rep", "--robot", "mini_cheetah", "--group", "K4"]);
    assert_eq!(from_file, builtin);
}

#[test]
fn malformed_and_unknown_group_names() {
    for (name, expected) in [
        ("C0", "at least 1"),
        ("Dx", "expected a number after 'D'"),
        ("K4x", "empty factor"),
        ("Q8", "unknown factor"),
        ("", "empty name"),
        ("C5000", "too large"),
        ("C300", "too large"),
    ] {
        let line = error(&["analyze", "group", name]);
        assert!(line.contains(expected), "{name:?}: {line}");
    }
    let line = error(&["analyze", "rep", "--robot", "mini_cheetah", "--group", "D4"]);
    assert!(line.contains("no subgroup \"D4\"") && line.contains("K4xC2"), "{line}");
    let line = error(&["analyze", "rep", "--robot", "atlas", "--group", "K4"]);
    assert!(line.contains("unknown robot \"atlas\""), "{line}");
}

#[test]
fn unreadable_and_invalid_robot_files() {
    let line = error(&["analyze", "rep", "--robot-file", "/nonexistent/robot.json", "--group", "K4"]);
    assert!(line.contains("cannot read robot description /nonexistent/robot.json"), "{line}");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.json");
    std::fs::write(&path, "{\"generators\": [\"a\"],\n").unwrap();
    let line = error(&["analyze", "rep", "--robot-file", path.to_str().unwrap(), "--group", "C2"]);
    assert!(line.contains("broken.json") && line.contains("line 2"), "{line}");
    // a directory is not readable as a file
    let line = error(&["analyze", "rep", "--robot-file", dir.path().to_str().unwrap(), "--group", "C2"]);
    assert!(line.contains("cannot read robot description"), "{line}");
}

#[test]
fn usage_errors_and_help() {
    let out = dha(&["analyze", "rep", "--group", "K4"]);
    assert!(!out.status.success(), "a robot source is required");
    let out = dha(&["analyze", "rep", "--robot", "mini_cheetah", "--robot-file", "x.json", "--group", "K4"]);
    assert!(!out.status.success(), "--robot and --robot-file conflict");
    for args in
        [&["--help"][..], &["analyze", "--help"], &["analyze", "group", "--help"], &["analyze", "rep", "--help"]]
    {
        let out = dha(args);
        assert!(out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stdout).contains("Usage"), "{args:?}");
    }
    let help = String::from_utf8_lossy(&dha(&["analyze", "rep", "--help"]).stdout).to_string();
    assert!(help.contains("--robot-file <PATH>") && help.contains("mini_cheetah"), "{help}");
}

#[test]
fn a_closed_pipe_ends_the_command_quietly() {
    // `dha analyze ... | head -1`: the reader goes away before the output is written. The
    // command ends with success and says nothing (no panic, no error about the pipe).
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_dha"))
        .args(["analyze", "rep", "--robot", "mini_cheetah", "--group", "K4xC2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the dha binary runs");
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    assert!(stderr.is_empty(), "{stderr}");
}
