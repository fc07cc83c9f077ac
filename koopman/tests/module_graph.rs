//! The crate's top-level modules import each other without cycles: every `crate::<module>`
//! reference in the code of `src/<module>.rs` (or `src/<module>/**`) is an edge, and the graph
//! must be a DAG. (Comments, and tests under `src/tests.rs` and `#[cfg(test)]` blocks, are left
//! out: they may name anything.) On failure the cycle is printed.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The source of a module without its `#[cfg(test)] mod ... { ... }` blocks.
fn strip_tests(text: &str) -> String {
    let mut out = String::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        if line.trim() == "#[cfg(test)]" {
            // Skip the item that follows: a `mod x;` line, or a block until its braces close.
            let mut depth = 0i32;
            let mut opened = false;
            for l in lines.by_ref() {
                depth += l.matches('{').count() as i32 - l.matches('}').count() as i32;
                opened |= l.contains('{');
                if (opened && depth <= 0) || (!opened && l.trim_end().ends_with(';')) {
                    break;
                }
            }
            continue;
        }
        // Comments (doc links included) are not imports.
        if !line.trim_start().starts_with("//") {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

fn sources(dir: &Path, out: &mut Vec<String>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(strip_tests(&std::fs::read_to_string(&p).unwrap()));
        }
    }
}

#[test]
fn top_level_modules_have_no_import_cycles() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut modules = BTreeMap::new();
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_stem().unwrap().to_string_lossy().into_owned();
        if ["lib", "tests", "testutil"].contains(&name.as_str()) {
            continue;
        }
        let mut texts = Vec::new();
        if p.is_dir() {
            sources(&p, &mut texts);
        } else {
            texts.push(strip_tests(&std::fs::read_to_string(&p).unwrap()));
        }
        modules.insert(name, texts.join("\n"));
    }
    let names: BTreeSet<String> = modules.keys().cloned().collect();
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, text) in &modules {
        let deps = edges.entry(m.clone()).or_default();
        for (i, _) in text.match_indices("crate::") {
            let rest = &text[i + "crate::".len()..];
            let target: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            if target != *m && names.contains(&target) {
                deps.insert(target);
            }
        }
    }
    assert!(edges.len() >= 15, "expected the crate's modules, found {:?}", edges.keys());
    // Depth-first search for a back edge.
    fn visit(
        m: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        match state.get(m) {
            Some(2) => return None,
            Some(1) => {
                let start = path.iter().position(|p| p == m).unwrap();
                let mut cycle = path[start..].to_vec();
                cycle.push(m.to_owned());
                return Some(cycle);
            }
            _ => {}
        }
        state.insert(m.to_owned(), 1);
        path.push(m.to_owned());
        for d in &edges[m] {
            if let Some(c) = visit(d, edges, state, path) {
                return Some(c);
            }
        }
        path.pop();
        state.insert(m.to_owned(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in edges.keys() {
        if let Some(cycle) = visit(m, &edges, &mut state, &mut Vec::new()) {
            panic!("import cycle: {}\nedges: {edges:#?}", cycle.join(" -> "));
        }
    }
}
