//! The crate graph and the cheap facts of ARCHITECTURE.md, checked against the code: every
//! crate depends on exactly the crates of ours the document names (no arrow back up, no new
//! arrow without its line in the document), no library crate depends on `anyhow`, the crates a
//! command runs without the network link none of it, and the tests, files and crates the
//! document names exist.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Every package of the workspace: its name, directory, and its `[dependencies]` (names).
fn packages() -> BTreeMap<String, (PathBuf, BTreeSet<String>)> {
    let workspace: toml::Table = std::fs::read_to_string(root().join("Cargo.toml")).unwrap().parse().unwrap();
    let members = workspace["workspace"]["members"].as_array().unwrap();
    let mut out = BTreeMap::new();
    for dir in members.iter().map(|m| root().join(m.as_str().unwrap())).chain([root().to_owned()]) {
        let manifest: toml::Table = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap().parse().unwrap();
        let name = manifest["package"]["name"].as_str().unwrap().to_owned();
        let deps = manifest
            .get("dependencies")
            .and_then(|d| d.as_table())
            .map(|d| d.keys().cloned().collect())
            .unwrap_or_default();
        out.insert(name, (dir, deps));
    }
    out
}

/// The arrows of ARCHITECTURE.md's "Dependency direction" (`dha-test-support` has its own, as
/// a dev-dependency; `dha` depends on what it needs of all).
const ARROWS: &[(&str, &[&str])] = &[
    ("dha-vocab", &[]),
    ("dha-harmonics", &[]),
    ("dha-proto", &["dha-vocab"]),
    ("dha-zenoh", &["dha-proto"]),
    ("dha-db", &["dha-proto"]),
    ("dha-koopman", &["dha-harmonics", "dha-vocab"]),
    ("dha-exec", &["dha-proto", "dha-koopman"]),
    ("dha-worker", &["dha-proto", "dha-zenoh", "dha-exec", "dha-koopman"]),
    ("dha-coordinator", &["dha-proto", "dha-zenoh", "dha-db"]),
    ("dha-experiments", &["dha-proto", "dha-db"]),
    ("dha-dashboard", &["dha-proto", "dha-db", "dha-experiments"]),
    ("dha-test-support", &["dha-proto", "dha-db"]),
    (
        "dha-python",
        &["dha-proto", "dha-harmonics", "dha-koopman", "dha-exec", "dha-db", "dha-coordinator", "dha-wheel-reuse"],
    ),
    ("dha-wheel-reuse", &[]),
];

fn ours(deps: &BTreeSet<String>) -> BTreeSet<String> {
    deps.iter().filter(|d| d.starts_with("dha-")).cloned().collect()
}

#[test]
fn every_crate_depends_on_what_the_architecture_says() {
    let packages = packages();
    let mut wrong = Vec::new();
    for (name, (_, deps)) in &packages {
        if name == "dha" {
            continue;
        }
        let Some((_, allowed)) = ARROWS.iter().find(|(n, _)| n == name) else {
            wrong.push(format!("{name}: a crate ARCHITECTURE.md (and this test) does not place"));
            continue;
        };
        let allowed: BTreeSet<String> = allowed.iter().map(|s| (*s).to_owned()).collect();
        let have = ours(deps);
        if have != allowed {
            wrong.push(format!("{name} depends on {have:?}, ARCHITECTURE.md says {allowed:?}"));
        }
    }
    for (name, _) in ARROWS {
        if !packages.contains_key(*name) {
            wrong.push(format!("{name}: named here but not a workspace member"));
        }
    }
    assert!(
        wrong.is_empty(),
        "change the code or ARCHITECTURE.md's dependency direction (and ARROWS):\n{}",
        wrong.join("\n")
    );
}

/// The crate without code whose dependencies only set features (python/reuse).
const FEATURES_ONLY: &str = "dha-wheel-reuse";

#[test]
fn anyhow_is_the_binarys_alone() {
    let users: Vec<String> = packages()
        .into_iter()
        .filter(|(name, (_, deps))| name != "dha" && name != FEATURES_ONLY && deps.contains("anyhow"))
        .map(|(name, _)| name)
        .collect();
    assert!(users.is_empty(), "library crates return error types, not anyhow: {users:?}");
}

#[test]
fn the_features_only_crate_has_no_code() {
    let (dir, _) = &packages()[FEATURES_ONLY];
    let lib = std::fs::read_to_string(dir.join("src/lib.rs")).unwrap();
    let code: Vec<&str> = lib.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with("//")).collect();
    assert!(
        code.is_empty(),
        "{FEATURES_ONLY} sets features and holds no code (it is exempt from the anyhow rule): {code:?}"
    );
    let files = walk(dir);
    assert_eq!(files.len(), 1, "{FEATURES_ONLY}: one source file, its empty lib.rs: {files:?}");
}

/// The crates of ours `name` depends on, directly or through others.
fn closure(packages: &BTreeMap<String, (PathBuf, BTreeSet<String>)>, name: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut todo = vec![name.to_owned()];
    while let Some(n) = todo.pop() {
        for d in ours(&packages[&n].1) {
            if seen.insert(d.clone()) {
                todo.push(d);
            }
        }
    }
    seen
}

#[test]
fn local_jobs_link_no_network_and_no_database() {
    let packages = packages();
    let exec = closure(&packages, "dha-exec");
    for (name, (_, deps)) in packages.iter().filter(|(n, _)| *n == "dha-exec" || exec.contains(*n)) {
        for banned in ["dha-zenoh", "dha-worker", "dha-coordinator", "dha-db", "zenoh", "sqlx", "tokio"] {
            assert!(!deps.contains(banned), "{name} (under dha-exec) depends on {banned}");
        }
    }
    // The commands that run a job on this machine use dha-exec, never the network client.
    for cmd in ["train", "predict", "estimate", "fidelity"] {
        let path = root().join(format!("src/cmd/{cmd}.rs"));
        let text = std::fs::read_to_string(&path).unwrap();
        for banned in ["dha_worker", "dha_zenoh", "dha_coordinator", "zenoh::"] {
            assert!(!text.contains(banned), "{} uses {banned}", path.display());
        }
    }
}

/// The backticked names of a Markdown text.
fn code_spans(text: &str) -> Vec<&str> {
    text.split('`').skip(1).step_by(2).collect()
}

#[test]
fn what_the_architecture_names_exists() {
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let packages = packages();
    let sources: Vec<String> = walk(root()).iter().map(|p| std::fs::read_to_string(p).unwrap_or_default()).collect();
    let mut missing = Vec::new();
    for span in code_spans(&text) {
        // A test named by its path (`msg::tests::version_5_wire_forms`).
        if let Some((_, test)) = span.rsplit_once("tests::")
            && test.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !sources.iter().any(|s| s.contains(&format!("fn {test}(")))
        {
            missing.push(format!("the test `{span}`"));
        }
        // A file or directory of the repository (`tests/memory.rs`, `coordinator/db/`).
        let looks_like_path = span.contains('/')
            && !span.contains(' ')
            && !span.starts_with("dha/")
            && !span.contains('<')
            && !span.contains('*')
            && !span.starts_with('/')
            && (span.ends_with(".rs") || span.ends_with(".md") || span.ends_with(".toml") || span.ends_with('/'));
        if looks_like_path && !root().join(span).exists() && !nested(span) {
            missing.push(format!("the path `{span}`"));
        }
        // A crate of ours (`dha-exec`).
        if span.starts_with("dha-")
            && span.chars().all(|c| c.is_ascii_lowercase() || c == '-')
            && !packages.contains_key(span)
        {
            missing.push(format!("the crate `{span}`"));
        }
    }
    assert!(missing.is_empty(), "ARCHITECTURE.md names what does not exist:\n{}", missing.join("\n"));
}

/// A path named relative to a crate's directory (`store/writer.rs` of the coordinator,
/// `train/` of koopman) or to the data directory (`mini_cheetah/`): it exists under one.
fn nested(span: &str) -> bool {
    root().join("data").join(span).exists()
        || packages().values().any(|(dir, _)| dir.join("src").join(span).exists() || dir.join(span).exists())
}

/// Every `.rs` file of the repository outside `target/`.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name == "target" || name.to_string_lossy().starts_with('.') {
            continue;
        }
        if path.is_dir() {
            out.extend(walk(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out
}
