//! No source file of the workspace uses a file that uses it back, directly or through others,
//! and the top-level modules of every crate form a DAG: the module graph of each crate, from its
//! parsed code (`dha_test_support::graph`), not from text. On failure the cycle is printed with
//! the uses that make it.

use std::path::Path;

use dha_test_support::graph::{Graph, cycle};

/// The source directory of every crate of the workspace.
const CRATES: [&str; 14] = [
    "src",
    "proto/src",
    "proto/vocab/src",
    "proto/zenoh/src",
    "harmonics/src",
    "koopman/src",
    "worker/src",
    "worker/exec/src",
    "coordinator/src",
    "coordinator/db/src",
    "experiments/src",
    "dashboard/src",
    "python/src",
    "tests/support/src",
];

#[test]
fn no_file_of_any_crate_is_in_an_import_cycle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut found = Vec::new();
    for src in CRATES {
        let graph = Graph::of_crate(&root.join(src));
        assert!(graph.files.len() > 1 || src == "proto/zenoh/src", "{src}: {} files", graph.files.len());
        for c in graph.file_cycles() {
            found.push(format!("{src}:\n    {}", c.join("\n    ")));
        }
        if let Some(c) = cycle(&graph.top_level()) {
            found.push(format!("{src}: top-level modules {}", c.join(" -> ")));
        }
    }
    assert!(found.is_empty(), "import cycles:\n{}", found.join("\n"));
}

#[test]
fn the_graph_sees_the_uses_that_matter() {
    // The graph is not empty by accident: known uses across files are edges.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let koopman = Graph::of_crate(&root.join("koopman/src"));
    assert!(koopman.files.len() >= 30, "{:?}", koopman.files);
    assert!(koopman.uses("nn/act.rs", "nn/simd.rs"));
    assert!(koopman.uses("nn/mat.rs", "bf16.rs"));
    assert!(koopman.uses("train/mod.rs", "par.rs") && koopman.uses("train/step.rs", "par.rs"));
    let top = koopman.top_level();
    assert!(top["nn"].contains("real") && top["nn"].contains("bf16"), "{top:?}");
    let dashboard = Graph::of_crate(&root.join("dashboard/src"));
    assert!(dashboard.uses("api.rs", "assets.rs") && !dashboard.uses("assets.rs", "api.rs"));
    let binary = Graph::of_crate(&root.join("src"));
    assert!(binary.uses("cmd/run.rs", "cli/runtime.rs"));
}
