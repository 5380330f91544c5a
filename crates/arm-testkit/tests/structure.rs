//! The workspace's structure rules, checked on the source itself:
//!
//! - no module cycles: inside every crate, sibling modules do not use each other in a
//!   circle (`a` uses `crate::b::…` while `b`, directly or through others, uses `a`);
//! - no function longer than [`MAX_FN_LINES`] lines outside tests.
//!
//! Written on `syn` rather than taken from a tool: `cargo-modules` answers the first one but is
//! a heavy install for CI and has no rule for the second. The module graph is what the source
//! says: `mod` declarations give the tree, every `crate::`/`super::`/`self::` path (in `use`
//! and in expressions) an edge, and the crate root's and modules' `pub use` re-exports are
//! followed one step so that `crate::Foo` counts as a use of the module `Foo` comes from.
//! Test code (`#[cfg(test)]`, `#[test]`, `tests/`) is left out of both rules.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use syn::spanned::Spanned;
use syn::visit::Visit;

/// The longest function allowed outside tests, in lines from `fn` to its closing brace.
const MAX_FN_LINES: usize = 100;

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .find(|d| fs::read_to_string(d.join("Cargo.toml")).is_ok_and(|s| s.contains("[workspace]")))
        .unwrap()
        .to_path_buf()
}

/// Every package's crate roots (library, binaries, examples, benches), from its manifest and
/// cargo's conventional places.
fn crate_roots(root: &Path) -> Vec<PathBuf> {
    let mut manifests = Vec::new();
    find_manifests(root, &mut manifests);
    let mut roots = BTreeSet::new();
    for manifest in manifests {
        let text = fs::read_to_string(&manifest).unwrap();
        let toml: toml::Table = text.parse().unwrap();
        if !toml.contains_key("package") {
            continue;
        }
        let dir = manifest.parent().unwrap();
        for conventional in ["src/lib.rs", "src/main.rs"] {
            roots.insert(dir.join(conventional));
        }
        for sub in ["src/bin", "examples", "benches"] {
            if let Ok(entries) = fs::read_dir(dir.join(sub)) {
                for e in entries.flatten() {
                    let p = e.path();
                    if p.extension().is_some_and(|x| x == "rs") {
                        roots.insert(p);
                    } else if p.join("main.rs").exists() {
                        roots.insert(p.join("main.rs"));
                    }
                }
            }
        }
        let targets = ["lib", "bin", "example", "bench"];
        for key in targets {
            let entries: Vec<&toml::Value> = match toml.get(key) {
                Some(toml::Value::Array(a)) => a.iter().collect(),
                Some(v) => vec![v],
                None => vec![],
            };
            for t in entries {
                if let Some(p) = t.get("path").and_then(|p| p.as_str()) {
                    roots.insert(dir.join(p));
                }
            }
        }
    }
    roots.into_iter().filter(|p| p.exists()).collect()
}

fn find_manifests(dir: &Path, out: &mut Vec<PathBuf>) {
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if name == "target" || name.starts_with('.') && dir != workspace_root() {
        return;
    }
    if dir.join("Cargo.toml").exists() {
        out.push(dir.join("Cargo.toml"));
    }
    for e in fs::read_dir(dir).unwrap().flatten() {
        if e.file_type().unwrap().is_dir() {
            find_manifests(&e.path(), out);
        }
    }
}

fn is_test_attr(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| {
        let p = a.path();
        if p.is_ident("test") {
            return true;
        }
        if p.is_ident("cfg") {
            let mut test = false;
            let _ = a.parse_nested_meta(|m| {
                if m.path.is_ident("test") {
                    test = true;
                }
                Ok(())
            });
            return test;
        }
        false
    })
}

/// One crate: its modules (paths like `["config"]`, `["harness", "baseline"]`), the
/// re-exports of each, and the raw paths each module's code names.
#[derive(Default)]
struct Crate {
    modules: BTreeSet<Vec<String>>,
    /// module -> (re-exported name -> the path it names, absolute)
    reexports: BTreeMap<Vec<String>, BTreeMap<String, Vec<String>>>,
    /// module -> absolute paths (from the crate root) its code uses
    uses: BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
    /// What the source says, resolved once every module is known: (module, path, the name
    /// a public `use` exports it as).
    raw: Vec<(Vec<String>, Vec<String>, Option<String>)>,
    long_fns: Vec<String>,
}

/// Turns `crate::a::b`, `super::x`, `self::y` into a path from the crate root, and a path
/// starting with a child module's name (`config::X` in the parent of `config`) too; `None`
/// for paths into other crates or bare names.
fn absolute(krate: &Crate, module: &[String], segs: &[String]) -> Option<Vec<String>> {
    let first = segs.first()?;
    let mut base: Vec<String>;
    let mut rest = &segs[1..];
    match first.as_str() {
        "crate" => base = Vec::new(),
        "self" => base = module.to_vec(),
        "super" => {
            base = module.to_vec();
            base.pop();
            while rest.first().is_some_and(|s| s == "super") {
                base.pop();
                rest = &rest[1..];
            }
        }
        _ => {
            let mut child = module.to_vec();
            child.push(first.clone());
            if !krate.modules.contains(&child) {
                return None;
            }
            base = module.to_vec();
            rest = segs;
        }
    }
    base.extend(rest.iter().cloned());
    Some(base)
}

/// Flattens a `use` tree into its paths (a glob ends in `*`).
fn use_paths(prefix: &mut Vec<String>, tree: &syn::UseTree, out: &mut Vec<(Vec<String>, String)>) {
    match tree {
        syn::UseTree::Path(p) => {
            prefix.push(p.ident.to_string());
            use_paths(prefix, &p.tree, out);
            prefix.pop();
        }
        syn::UseTree::Name(n) => {
            let mut v = prefix.clone();
            v.push(n.ident.to_string());
            out.push((v, n.ident.to_string()));
        }
        syn::UseTree::Rename(r) => {
            let mut v = prefix.clone();
            v.push(r.ident.to_string());
            out.push((v, r.rename.to_string()));
        }
        syn::UseTree::Glob(_) => {
            let mut v = prefix.clone();
            v.push("*".into());
            out.push((v, "*".into()));
        }
        syn::UseTree::Group(g) => {
            for t in &g.items {
                use_paths(prefix, t, out);
            }
        }
    }
}

struct ModuleVisitor<'a> {
    krate: &'a mut Crate,
    module: Vec<String>,
    file: PathBuf,
    /// The folder where this module's child modules' files are.
    child_dir: PathBuf,
}

impl ModuleVisitor<'_> {
    fn record_path(&mut self, segs: Vec<String>) {
        self.krate.raw.push((self.module.clone(), segs, None));
    }

    fn check_len(&mut self, name: &str, (start, end): (usize, usize)) {
        let lines = end - start + 1;
        if lines > MAX_FN_LINES {
            self.krate.long_fns.push(format!(
                "{}:{} fn {name}: {lines} lines",
                self.file
                    .strip_prefix(workspace_root())
                    .unwrap_or(&self.file)
                    .display(),
                start
            ));
        }
    }
}

impl<'ast> Visit<'ast> for ModuleVisitor<'_> {
    fn visit_item_mod(&mut self, m: &'ast syn::ItemMod) {
        if is_test_attr(&m.attrs) {
            return;
        }
        let mut child = self.module.clone();
        child.push(m.ident.to_string());
        let name = m.ident.to_string();
        let explicit = m.attrs.iter().find_map(|a| {
            if !a.path().is_ident("path") {
                return None;
            }
            match &a.meta {
                syn::Meta::NameValue(nv) => match &nv.value {
                    syn::Expr::Lit(syn::ExprLit {
                        lit: syn::Lit::Str(s),
                        ..
                    }) => Some(s.value()),
                    _ => None,
                },
                _ => None,
            }
        });
        if let Some((_, items)) = &m.content {
            let mut inner = ModuleVisitor {
                krate: self.krate,
                module: child.clone(),
                file: self.file.clone(),
                child_dir: self.child_dir.join(&name),
            };
            inner.krate.modules.insert(child);
            for item in items {
                inner.visit_item(item);
            }
            return;
        }
        let (file, child_dir) = if let Some(p) = explicit {
            let f = self.file.parent().unwrap().join(p);
            let d = f.parent().unwrap().to_path_buf();
            (f, d)
        } else if self.child_dir.join(format!("{name}.rs")).exists() {
            (
                self.child_dir.join(format!("{name}.rs")),
                self.child_dir.join(&name),
            )
        } else {
            (
                self.child_dir.join(&name).join("mod.rs"),
                self.child_dir.join(&name),
            )
        };
        parse_module(self.krate, child, &file, child_dir);
    }

    fn visit_item_use(&mut self, u: &'ast syn::ItemUse) {
        if is_test_attr(&u.attrs) {
            return;
        }
        let mut out = Vec::new();
        use_paths(&mut Vec::new(), &u.tree, &mut out);
        let public = matches!(
            u.vis,
            syn::Visibility::Public(_) | syn::Visibility::Restricted(_)
        );
        for (path, name) in out {
            let export = (public && name != "*").then_some(name);
            self.krate.raw.push((self.module.clone(), path, export));
        }
    }

    fn visit_path(&mut self, p: &'ast syn::Path) {
        let segs: Vec<String> = p.segments.iter().map(|s| s.ident.to_string()).collect();
        self.record_path(segs);
        syn::visit::visit_path(self, p);
    }

    fn visit_item_fn(&mut self, f: &'ast syn::ItemFn) {
        if is_test_attr(&f.attrs) {
            return;
        }
        self.check_len(&f.sig.ident.to_string(), fn_span(&f.sig, &f.block));
        syn::visit::visit_item_fn(self, f);
    }

    fn visit_impl_item_fn(&mut self, f: &'ast syn::ImplItemFn) {
        if is_test_attr(&f.attrs) {
            return;
        }
        self.check_len(&f.sig.ident.to_string(), fn_span(&f.sig, &f.block));
        syn::visit::visit_impl_item_fn(self, f);
    }

    fn visit_trait_item_fn(&mut self, f: &'ast syn::TraitItemFn) {
        if let Some(block) = &f.default {
            self.check_len(&f.sig.ident.to_string(), fn_span(&f.sig, block));
        }
        syn::visit::visit_trait_item_fn(self, f);
    }

    fn visit_item_impl(&mut self, i: &'ast syn::ItemImpl) {
        if is_test_attr(&i.attrs) {
            return;
        }
        syn::visit::visit_item_impl(self, i);
    }
}

/// A function's first and last line: from its signature (not its doc comment) to its closing
/// brace.
fn fn_span(sig: &syn::Signature, block: &syn::Block) -> (usize, usize) {
    let start = sig.span().start().line;
    (start, block.brace_token.span.close().end().line)
}

fn parse_module(krate: &mut Crate, module: Vec<String>, file: &Path, child_dir: PathBuf) {
    let text = fs::read_to_string(file)
        .unwrap_or_else(|e| panic!("module {module:?}: cannot read {}: {e}", file.display()));
    let ast = syn::parse_file(&text)
        .unwrap_or_else(|e| panic!("{}: does not parse: {e}", file.display()));
    krate.modules.insert(module.clone());
    let mut v = ModuleVisitor {
        krate,
        module,
        file: file.to_path_buf(),
        child_dir,
    };
    v.visit_file(&ast);
}

fn parse_crate(root_file: &Path) -> Crate {
    let mut krate = Crate::default();
    // A crate root's child modules sit next to it (`src/lib.rs` -> `src/x.rs`), except for a
    // non-root file used as a root (`src/bin/foo.rs` -> `src/bin/foo/x.rs`), which is rare
    // enough here to treat as next-to as well.
    let dir = root_file.parent().unwrap().to_path_buf();
    parse_module(&mut krate, Vec::new(), root_file, dir);
    for (module, segs, export) in std::mem::take(&mut krate.raw) {
        let Some(abs) = absolute(&krate, &module, &segs) else {
            continue;
        };
        if let Some(name) = export {
            krate
                .reexports
                .entry(module.clone())
                .or_default()
                .insert(name, abs.clone());
        }
        krate.uses.entry(module).or_default().insert(abs);
    }
    krate
}

/// The module a path from the crate root refers to: its longest prefix that is a module,
/// after following one `pub use` re-export of the item it names.
fn target_module(krate: &Crate, path: &[String]) -> Vec<String> {
    let mut m: Vec<String> = Vec::new();
    for (i, seg) in path.iter().enumerate() {
        let mut next = m.clone();
        next.push(seg.clone());
        if krate.modules.contains(&next) {
            m = next;
            continue;
        }
        // `seg` is an item of `m`: where does `m` re-export it from?
        if let Some(target) = krate.reexports.get(&m).and_then(|r| r.get(seg)) {
            if target.as_slice() != &path[..=i] {
                let mut resolved = target.clone();
                resolved.extend(path[i + 1..].iter().cloned());
                let mut deeper = Vec::new();
                for s in &resolved {
                    let mut n = deeper.clone();
                    n.push(s.clone());
                    if krate.modules.contains(&n) {
                        deeper = n;
                    } else {
                        break;
                    }
                }
                return deeper;
            }
        }
        break;
    }
    m
}

/// Cycles among siblings: for every use from module `a` of module `b` (neither inside the
/// other), an edge between the two children of their common parent that contain them.
fn sibling_cycles(krate: &Crate) -> Vec<Vec<String>> {
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (from, paths) in &krate.uses {
        for p in paths {
            let to = target_module(krate, p);
            let common = from.iter().zip(&to).take_while(|(a, b)| a == b).count();
            if common == from.len() || common == to.len() {
                continue; // ancestor or descendant
            }
            edges
                .entry(from[..=common].to_vec())
                .or_default()
                .insert(to[..=common].to_vec());
        }
    }
    // Tarjan's strongly connected components; any with more than one module is a cycle.
    let nodes: Vec<Vec<String>> = edges
        .iter()
        .flat_map(|(a, bs)| std::iter::once(a.clone()).chain(bs.iter().cloned()))
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let index_of = |n: &Vec<String>| nodes.iter().position(|m| m == n).unwrap();
    let adj: Vec<Vec<usize>> = nodes
        .iter()
        .map(|n| {
            edges
                .get(n)
                .map(|bs| bs.iter().map(index_of).collect())
                .unwrap_or_default()
        })
        .collect();
    let mut sccs = Vec::new();
    let mut state = Tarjan {
        index: vec![None; nodes.len()],
        low: vec![0; nodes.len()],
        on_stack: vec![false; nodes.len()],
        stack: Vec::new(),
        next: 0,
    };
    for v in 0..nodes.len() {
        if state.index[v].is_none() {
            state.strong(v, &adj, &mut sccs);
        }
    }
    sccs.into_iter()
        .filter(|c| c.len() > 1)
        .map(|c| {
            let mut names: Vec<String> = c.into_iter().map(|i| nodes[i].join("::")).collect();
            names.sort();
            names
        })
        .collect()
}

struct Tarjan {
    index: Vec<Option<usize>>,
    low: Vec<usize>,
    on_stack: Vec<bool>,
    stack: Vec<usize>,
    next: usize,
}

impl Tarjan {
    fn strong(&mut self, v: usize, adj: &[Vec<usize>], out: &mut Vec<Vec<usize>>) {
        self.index[v] = Some(self.next);
        self.low[v] = self.next;
        self.next += 1;
        self.stack.push(v);
        self.on_stack[v] = true;
        for &w in &adj[v] {
            match self.index[w] {
                None => {
                    self.strong(w, adj, out);
                    self.low[v] = self.low[v].min(self.low[w]);
                }
                Some(iw) if self.on_stack[w] => self.low[v] = self.low[v].min(iw),
                Some(_) => {}
            }
        }
        if Some(self.low[v]) == self.index[v] {
            let mut c = Vec::new();
            loop {
                let w = self.stack.pop().unwrap();
                self.on_stack[w] = false;
                c.push(w);
                if w == v {
                    break;
                }
            }
            out.push(c);
        }
    }
}

fn crates() -> Vec<(PathBuf, Crate)> {
    let root = workspace_root();
    crate_roots(&root)
        .into_iter()
        .map(|r| {
            let k = parse_crate(&r);
            (r.strip_prefix(&root).unwrap().to_path_buf(), k)
        })
        .collect()
}

#[test]
fn no_module_cycles() {
    let mut found = Vec::new();
    let all = crates();
    assert!(all.len() > 10, "found only {} crate roots", all.len());
    for (root, krate) in &all {
        for cycle in sibling_cycles(krate) {
            found.push(format!("{}: {}", root.display(), cycle.join(" <-> ")));
        }
    }
    assert!(found.is_empty(), "module cycles:\n{}", found.join("\n"));
}

#[test]
fn no_function_over_the_limit() {
    let all = crates();
    let long: Vec<&String> = all.iter().flat_map(|(_, k)| &k.long_fns).collect();
    assert!(
        long.is_empty(),
        "functions over {MAX_FN_LINES} lines outside tests:\n{}",
        long.iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>()
            .join("\n")
    );
}

/// The checker itself: a known cycle and a known long function are found in a crate made up
/// here, and parent/child uses are not taken for cycles.
#[test]
fn the_checks_find_what_they_look_for() {
    let dir = std::env::temp_dir().join(format!("arm-structure-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(dir.join("b")).unwrap();
    let long_body = "    let _x = 1;\n".repeat(MAX_FN_LINES);
    fs::write(
        dir.join("lib.rs"),
        "mod a;\nmod b;\nmod c;\npub use a::Thing;\nfn short() { let _ = a::f(); }\n",
    )
    .unwrap();
    fs::write(
        dir.join("a.rs"),
        "use super::Thing as _T;\npub struct Thing;\npub fn f() { crate::b::inner::g(); }\n",
    )
    .unwrap();
    fs::write(dir.join("b.rs"), "pub mod inner;\n").unwrap();
    // b::inner names `crate::Thing`, re-exported from `a`: the cycle a -> b -> a.
    fs::write(
        dir.join("b/inner.rs"),
        format!("pub fn g() {{ let _t = crate::Thing; }}\nfn long() {{\n{long_body}}}\n"),
    )
    .unwrap();
    // c uses a and its own parent only: no cycle.
    fs::write(
        dir.join("c.rs"),
        "use super::a::f;\nfn h() { f(); super::short(); }\n",
    )
    .unwrap();
    let krate = parse_crate(&dir.join("lib.rs"));
    let cycles = sibling_cycles(&krate);
    assert_eq!(
        cycles,
        vec![vec!["a".to_string(), "b".to_string()]],
        "{cycles:?}"
    );
    assert_eq!(krate.long_fns.len(), 1, "{:?}", krate.long_fns);
    assert!(
        krate.long_fns[0].contains("fn long"),
        "{:?}",
        krate.long_fns
    );
    fs::remove_dir_all(&dir).unwrap();
}
