//! The module graph of a crate: which source file uses which, from the parsed code (`syn`), not
//! from text.
//!
//! The modules are those the crate root declares (`mod x;` and inline `mod x { ... }`, resolved to
//! `x.rs` or `x/mod.rs` the way the compiler does), leaving out `#[cfg(test)]` items. A file uses
//! another when one of its non-`pub` `use` items, or a path in its code (macro arguments
//! included), names an item of the other file: paths starting with `crate`, `super`, `self` or a
//! child module, resolved through the re-exports (`pub use`) of the modules they pass, so
//! `crate::nn::Activation` is a use of the file that defines `Activation`, not of `nn/mod.rs`.
//! Re-exports themselves are not uses (a module's facade is not a dependency of it), the crate root
//! is left out of the graph (it declares every module and holds the crate's shared items), and so
//! is a file's use of an enclosing module (a `mod.rs` holds what its children share, as the root
//! does for the crate).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use syn::visit::Visit;

/// A crate's files (relative to its `src/`) and which files each one uses.
#[derive(Debug, Clone)]
pub struct Graph {
    /// Files, relative to the source directory; index 0 is the crate root.
    pub files: Vec<PathBuf>,
    /// The module each file is (`["nn", "act"]`; the root's is empty).
    pub modules: Vec<Vec<String>>,
    /// `from -> to -> an example path naming an item of `to``, root and self-uses left out.
    pub edges: BTreeMap<usize, BTreeMap<usize, String>>,
}

#[derive(Debug, Default)]
struct Module {
    path: Vec<String>,
    file: usize,
    children: BTreeMap<String, usize>,
    defined: BTreeSet<String>,
    reexports: BTreeMap<String, Vec<String>>,
    glob_reexports: Vec<Vec<String>>,
    /// Absolute paths this module's code names (unresolved).
    uses: Vec<Vec<String>>,
}

struct Builder {
    files: Vec<PathBuf>,
    modules: Vec<Module>,
    src: PathBuf,
}

fn is_cfg_test(attrs: &[syn::Attribute]) -> bool {
    attrs
        .iter()
        .any(|a| a.path().is_ident("cfg") && a.parse_args::<syn::Meta>().is_ok_and(|m| m.path().is_ident("test")))
}

fn is_pub(vis: &syn::Visibility) -> bool {
    !matches!(vis, syn::Visibility::Inherited)
}

impl Builder {
    /// Parses `file` as module `path`, its child module files looked for in `dir`.
    fn load(&mut self, file: &Path, path: Vec<String>, dir: &Path) -> usize {
        let text = std::fs::read_to_string(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let parsed = syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let rel = file.strip_prefix(&self.src).unwrap_or(file).to_owned();
        self.files.push(rel);
        let file_index = self.files.len() - 1;
        self.module(&parsed.items, path, file_index, dir)
    }

    fn module(&mut self, items: &[syn::Item], path: Vec<String>, file: usize, dir: &Path) -> usize {
        let index = self.modules.len();
        self.modules.push(Module { path: path.clone(), file, ..Module::default() });
        // Child modules first: `use` items may name them before they are declared.
        for item in items {
            let syn::Item::Mod(m) = item else { continue };
            if is_cfg_test(&m.attrs) {
                continue;
            }
            let name = m.ident.to_string();
            let mut child_path = path.clone();
            child_path.push(name.clone());
            let child = match &m.content {
                Some((_, inner)) => self.module(inner, child_path, file, &dir.join(&name)),
                None => {
                    let flat = dir.join(format!("{name}.rs"));
                    if flat.is_file() {
                        self.load(&flat, child_path, &dir.join(&name))
                    } else {
                        let nested = dir.join(&name).join("mod.rs");
                        self.load(&nested, child_path, &dir.join(&name))
                    }
                }
            };
            self.modules[index].children.insert(name, child);
        }
        for item in items {
            self.item(index, item);
        }
        index
    }

    fn item(&mut self, module: usize, item: &syn::Item) {
        let (attrs, name): (&[syn::Attribute], Option<String>) = match item {
            syn::Item::Mod(_) => return,
            syn::Item::Use(u) => {
                if !is_cfg_test(&u.attrs) {
                    let mut leaves = Vec::new();
                    use_leaves(&u.tree, Vec::new(), &mut leaves);
                    for (binding, segments) in leaves {
                        let Some(abs) = self.absolute(module, &segments) else { continue };
                        let m = &mut self.modules[module];
                        match (is_pub(&u.vis), binding) {
                            (true, Some(b)) => {
                                m.reexports.insert(b, abs);
                            }
                            (true, None) => m.glob_reexports.push(abs),
                            (false, _) => m.uses.push(abs),
                        }
                    }
                }
                return;
            }
            syn::Item::Const(i) => (&i.attrs, Some(i.ident.to_string())),
            syn::Item::Enum(i) => (&i.attrs, Some(i.ident.to_string())),
            syn::Item::Fn(i) => (&i.attrs, Some(i.sig.ident.to_string())),
            syn::Item::Static(i) => (&i.attrs, Some(i.ident.to_string())),
            syn::Item::Struct(i) => (&i.attrs, Some(i.ident.to_string())),
            syn::Item::Trait(i) => (&i.attrs, Some(i.ident.to_string())),
            syn::Item::Type(i) => (&i.attrs, Some(i.ident.to_string())),
            syn::Item::Union(i) => (&i.attrs, Some(i.ident.to_string())),
            syn::Item::Macro(i) => (&i.attrs, i.ident.as_ref().map(ToString::to_string)),
            syn::Item::Impl(i) => (&i.attrs, None),
            _ => (&[], None),
        };
        if is_cfg_test(attrs) {
            return;
        }
        if let Some(name) = name {
            self.modules[module].defined.insert(name);
        }
        let mut paths = Paths::default();
        paths.visit_item(item);
        for segments in paths.found {
            if let Some(abs) = self.absolute(module, &segments) {
                self.modules[module].uses.push(abs);
            }
        }
    }

    /// A path as written in `module`, made absolute (from the crate root); `None` for paths of
    /// other crates, locals and the prelude.
    fn absolute(&self, module: usize, segments: &[String]) -> Option<Vec<String>> {
        let here = &self.modules[module].path;
        let first = segments.first()?;
        let (mut base, rest) = match first.as_str() {
            "crate" => (Vec::new(), &segments[1..]),
            "self" => (here.clone(), &segments[1..]),
            "super" => {
                let mut base = here.clone();
                let mut rest = segments;
                while rest.first().is_some_and(|s| s == "super") {
                    base.pop()?;
                    rest = &rest[1..];
                }
                (base, rest)
            }
            name if self.modules[module].children.contains_key(name) => (here.clone(), segments),
            _ => return None,
        };
        base.extend(rest.iter().cloned());
        Some(base)
    }

    /// The module that defines the item `path` names, through re-exports.
    fn resolve(&self, path: &[String], depth: usize) -> usize {
        let mut cur = 0;
        for (i, seg) in path.iter().enumerate() {
            let m = &self.modules[cur];
            if m.defined.contains(seg) {
                return cur;
            }
            if let Some(&child) = m.children.get(seg) {
                cur = child;
                continue;
            }
            if depth < 16 {
                if let Some(target) = m.reexports.get(seg) {
                    let mut next = target.clone();
                    next.extend(path[i + 1..].iter().cloned());
                    return self.resolve(&next, depth + 1);
                }
                for glob in &m.glob_reexports {
                    let mut next = glob.clone();
                    next.extend(path[i..].iter().cloned());
                    let found = self.resolve(&next, depth + 1);
                    if found != self.resolve(glob, depth + 1) || self.modules[found].defined.contains(seg) {
                        return found;
                    }
                }
            }
            return cur;
        }
        cur
    }
}

/// `(binding, path)` of every leaf of a use tree; binding `None` for a glob.
fn use_leaves(tree: &syn::UseTree, prefix: Vec<String>, out: &mut Vec<(Option<String>, Vec<String>)>) {
    match tree {
        syn::UseTree::Path(p) => {
            let mut next = prefix;
            next.push(p.ident.to_string());
            use_leaves(&p.tree, next, out);
        }
        syn::UseTree::Name(n) => {
            let mut path = prefix;
            let name = n.ident.to_string();
            if name != "self" {
                path.push(name.clone());
            }
            let binding = if name == "self" { path.last().cloned() } else { Some(name) };
            out.push((binding, path));
        }
        syn::UseTree::Rename(r) => {
            let mut path = prefix;
            path.push(r.ident.to_string());
            out.push((Some(r.rename.to_string()), path));
        }
        syn::UseTree::Glob(_) => out.push((None, prefix)),
        syn::UseTree::Group(g) => {
            for t in &g.items {
                use_leaves(t, prefix.clone(), out);
            }
        }
    }
}

/// Every path of an item's code (and of format-like macro arguments), `#[cfg(test)]` items
/// and nested modules left out.
#[derive(Default)]
struct Paths {
    found: Vec<Vec<String>>,
}

impl<'ast> Visit<'ast> for Paths {
    fn visit_path(&mut self, p: &'ast syn::Path) {
        self.found.push(p.segments.iter().map(|s| s.ident.to_string()).collect());
        syn::visit::visit_path(self, p);
    }

    fn visit_macro(&mut self, m: &'ast syn::Macro) {
        self.visit_path(&m.path);
        let parser = syn::punctuated::Punctuated::<syn::Expr, syn::Token![,]>::parse_terminated;
        if let Ok(args) = m.parse_body_with(parser) {
            for e in &args {
                self.visit_expr(e);
            }
        }
    }

    fn visit_item_mod(&mut self, _: &'ast syn::ItemMod) {}

    fn visit_impl_item_fn(&mut self, f: &'ast syn::ImplItemFn) {
        if !is_cfg_test(&f.attrs) {
            syn::visit::visit_impl_item_fn(self, f);
        }
    }

    fn visit_item_fn(&mut self, f: &'ast syn::ItemFn) {
        if !is_cfg_test(&f.attrs) {
            syn::visit::visit_item_fn(self, f);
        }
    }
}

impl Graph {
    /// The graph of the crate whose sources are in `src` (its root `lib.rs`, else `main.rs`).
    pub fn of_crate(src: &Path) -> Graph {
        let root = if src.join("lib.rs").is_file() { src.join("lib.rs") } else { src.join("main.rs") };
        let mut b = Builder { files: Vec::new(), modules: Vec::new(), src: src.to_owned() };
        b.load(&root, Vec::new(), src);
        let mut edges: BTreeMap<usize, BTreeMap<usize, String>> = BTreeMap::new();
        let mut modules = vec![Vec::new(); b.files.len()];
        for m in &b.modules {
            if b.modules.iter().all(|o| o.file != m.file || o.path.len() >= m.path.len()) {
                modules[m.file] = m.path.clone();
            }
            for path in &m.uses {
                let target = &b.modules[b.resolve(path, 0)];
                let enclosing = m.path.starts_with(&target.path);
                let target = target.file;
                if target != m.file && target != 0 && m.file != 0 && !enclosing {
                    edges.entry(m.file).or_default().entry(target).or_insert_with(|| path.join("::"));
                }
            }
        }
        Graph { files: b.files, modules, edges }
    }

    /// Every cycle among the files: the strongly connected components of more than one file,
    /// each as its files and the uses between them.
    pub fn file_cycles(&self) -> Vec<Vec<String>> {
        let n = self.files.len();
        let adjacency: Vec<Vec<usize>> =
            (0..n).map(|i| self.edges.get(&i).map(|e| e.keys().copied().collect()).unwrap_or_default()).collect();
        components(&adjacency)
            .into_iter()
            .filter(|c| c.len() > 1)
            .map(|c| {
                let mut lines = Vec::new();
                for &a in &c {
                    for (&b, example) in self.edges.get(&a).into_iter().flatten() {
                        if c.contains(&b) {
                            lines.push(format!(
                                "{} uses {} ({example})",
                                self.files[a].display(),
                                self.files[b].display()
                            ));
                        }
                    }
                }
                lines
            })
            .collect()
    }

    /// Which top-level modules use which (a file belongs to the first segment of its module).
    pub fn top_level(&self) -> BTreeMap<String, BTreeSet<String>> {
        let top = |i: usize| self.modules[i].first().cloned();
        let mut out: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for name in self.modules.iter().filter_map(|m| m.first()) {
            out.entry(name.clone()).or_default();
        }
        for (&a, targets) in &self.edges {
            for &b in targets.keys() {
                if let (Some(x), Some(y)) = (top(a), top(b))
                    && x != y
                {
                    out.entry(x).or_default().insert(y);
                }
            }
        }
        out
    }

    /// Whether `from` uses `to` (files relative to `src/`).
    pub fn uses(&self, from: &str, to: &str) -> bool {
        let index = |f: &str| self.files.iter().position(|p| p == Path::new(f));
        match (index(from), index(to)) {
            (Some(a), Some(b)) => self.edges.get(&a).is_some_and(|e| e.contains_key(&b)),
            _ => false,
        }
    }
}

/// A cycle in a graph of names, as the names along it (the first repeated at the end).
pub fn cycle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    let names: Vec<&String> = edges.keys().collect();
    let index = |n: &String| names.iter().position(|m| *m == n);
    let adjacency: Vec<Vec<usize>> = names.iter().map(|n| edges[*n].iter().filter_map(index).collect()).collect();
    let component = components(&adjacency).into_iter().find(|c| c.len() > 1)?;
    // Walk inside the component until a name repeats.
    let mut path = vec![component[0]];
    loop {
        let last = *path.last()?;
        let next = *adjacency[last].iter().find(|t| component.contains(t))?;
        if let Some(at) = path.iter().position(|&p| p == next) {
            let mut cycle: Vec<String> = path[at..].iter().map(|&i| names[i].clone()).collect();
            cycle.push(names[next].clone());
            return Some(cycle);
        }
        path.push(next);
    }
}

/// Tarjan's strongly connected components.
fn components(adjacency: &[Vec<usize>]) -> Vec<Vec<usize>> {
    struct State<'a> {
        adjacency: &'a [Vec<usize>],
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        on_stack: Vec<bool>,
        stack: Vec<usize>,
        next: usize,
        out: Vec<Vec<usize>>,
    }
    fn strong(s: &mut State<'_>, v: usize) {
        s.index[v] = Some(s.next);
        s.low[v] = s.next;
        s.next += 1;
        s.stack.push(v);
        s.on_stack[v] = true;
        for &w in &s.adjacency[v] {
            match s.index[w] {
                None => {
                    strong(s, w);
                    s.low[v] = s.low[v].min(s.low[w]);
                }
                Some(iw) if s.on_stack[w] => s.low[v] = s.low[v].min(iw),
                Some(_) => {}
            }
        }
        if Some(s.low[v]) == s.index[v] {
            let mut c = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on_stack[w] = false;
                c.push(w);
                if w == v {
                    break;
                }
            }
            c.sort_unstable();
            s.out.push(c);
        }
    }
    let n = adjacency.len();
    let mut s = State {
        adjacency,
        index: vec![None; n],
        low: vec![0; n],
        on_stack: vec![false; n],
        stack: Vec::new(),
        next: 0,
        out: Vec::new(),
    };
    for v in 0..n {
        if s.index[v].is_none() {
            strong(&mut s, v);
        }
    }
    s.out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A crate written into a temporary directory: `(path under src, text)`.
    fn crate_of(files: &[(&str, &str)]) -> (tempfile::TempDir, Graph) {
        let dir = tempfile::tempdir().unwrap();
        for (name, text) in files {
            let p = dir.path().join(name);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        }
        let g = Graph::of_crate(dir.path());
        (dir, g)
    }

    #[test]
    fn two_files_that_use_each_other_are_a_cycle_and_a_facade_is_not() {
        let (_d, g) = crate_of(&[
            ("lib.rs", "mod nn;\npub use nn::Act;\n"),
            ("nn/mod.rs", "mod act;\nmod simd;\npub use act::Act;\n"),
            ("nn/act.rs", "use super::simd;\npub enum Act { Elu }\nfn f() { simd::rows(); }\n"),
            ("nn/simd.rs", "pub fn rows() { let _ = crate::nn::Act::Elu; }\n"),
        ]);
        assert!(g.uses("nn/act.rs", "nn/simd.rs"));
        // Through nn's re-export, to the file that defines Act.
        assert!(g.uses("nn/simd.rs", "nn/act.rs"), "{g:#?}");
        assert!(!g.uses("nn/mod.rs", "nn/act.rs"), "a re-export is not a use");
        let cycles = g.file_cycles();
        assert_eq!(cycles.len(), 1, "{cycles:?}");
        assert!(cycles[0].iter().any(|l| l.contains("nn/simd.rs uses nn/act.rs (nn::Act::Elu)")), "{cycles:?}");

        let (_d, g) = crate_of(&[
            ("lib.rs", "mod a;\nmod b;\n"),
            ("a.rs", "pub struct A;\n"),
            ("b.rs", "use crate::a::A;\n#[cfg(test)]\nmod tests { use crate::b; }\nfn f() -> A { A }\n"),
        ]);
        assert!(g.file_cycles().is_empty());
        assert!(g.uses("b.rs", "a.rs") && !g.uses("a.rs", "b.rs"));
    }

    #[test]
    fn paths_in_code_and_macro_arguments_count_and_comments_do_not() {
        let (_d, g) = crate_of(&[
            ("lib.rs", "mod a;\nmod b;\nmod c;\n"),
            ("a.rs", "/// See [`crate::b::B`].\npub fn f() { println!(\"{}\", crate::c::C); }\n"),
            ("b.rs", "pub struct B;\n// crate::a::f\n"),
            ("c.rs", "pub const C: u8 = 1;\n"),
        ]);
        assert!(g.uses("a.rs", "c.rs"));
        assert!(!g.uses("a.rs", "b.rs") && !g.uses("b.rs", "a.rs"));
        let top = g.top_level();
        assert_eq!(top["a"], BTreeSet::from(["c".to_owned()]));
        assert_eq!(cycle(&top), None);
        let mut looped = top.clone();
        looped.get_mut("c").unwrap().insert("a".into());
        assert_eq!(cycle(&looped), Some(vec!["a".into(), "c".into(), "a".into()]));
    }
}
