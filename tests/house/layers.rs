//! The layering of `src/` (issue 20): the top-level modules in the order of the data's way,
//! written down once in [`LAYERS`]. A module imports only from its own layer or the layers
//! below it, and no modules import each other in a circle (at any folder level: two rooms of
//! one folder, or two folders of one floor).
//!
//! An import is any path in the code that starts with `crate`, `super`, `self` or `warpfit`
//! (the binary reaches the library by its name), in `use` trees and in expressions and types
//! alike; it is resolved to the deepest module it names. Tests (`#[cfg(test)]` items and the
//! files of test modules) are skipped: a test may reach anywhere.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use syn::visit::Visit;

/// The top-level modules from the bottom up. `main` is the binary's root (with `cli`).
pub const LAYERS: &[&str] = &[
    "error", "stats", "progress", "geometry", "io", "model", "scan", "fit", "produce", "plot",
    "serve", "cli", "main",
];

/// The files that may sit at the root of `src/`.
pub const ROOT_FILES: &[&str] = &["lib.rs", "main.rs", "error.rs", "stats.rs", "progress.rs"];

/// A module path, such as `["fit", "fitting", "solve"]`; the crate root is empty.
pub type ModPath = Vec<String>;

/// One source file: its module, and the module paths its code names (unresolved).
pub struct Source {
    pub module: ModPath,
    pub text: String,
}

/// An import of one module by another, by the line where it is written.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Edge {
    pub from: ModPath,
    pub to: ModPath,
    pub line: usize,
}

/// The module a file under `src/` holds: `fit/mod.rs` is `fit`, `plot/fit/draw.rs` is
/// `plot::fit::draw`, `lib.rs` the root and `main.rs` the binary's root `main` (its `cli`
/// is `cli`: the binary's modules sit beside the library's, whose names they do not share).
pub fn module_of(rel: &str) -> ModPath {
    let rel = rel.strip_suffix(".rs").unwrap_or(rel);
    let mut parts: ModPath = rel.split('/').map(str::to_string).collect();
    match parts.last().map(String::as_str) {
        Some("mod") => {
            parts.pop();
        }
        Some("lib") if parts.len() == 1 => parts.clear(),
        _ => {}
    }
    parts
}

#[derive(Default)]
struct Imports {
    /// the inline module the walk is in, relative to the file's module
    inline: Vec<String>,
    /// (absolute path named, line), before resolution to a known module
    named: Vec<(ModPath, usize)>,
    /// inline (non-test) modules seen, relative to the file's module
    inline_mods: Vec<ModPath>,
    /// `#[cfg(test)] mod x;` declarations (x relative to the file's module)
    test_mods: Vec<ModPath>,
}

struct Walker<'a> {
    module: &'a [String],
    in_binary: bool,
    out: Imports,
}

impl Walker<'_> {
    fn here(&self) -> ModPath {
        let mut m = self.module.to_vec();
        m.extend(self.out.inline.iter().cloned());
        m
    }

    /// Absolute segments of a path written here, or `None` when it is not a crate path.
    fn absolute(&self, segs: &[String]) -> Option<ModPath> {
        let first = segs.first()?;
        let mut rest = segs;
        let mut base = match first.as_str() {
            // the binary's root is `main`, its modules (`cli`) sit beside the library's
            "crate" => {
                rest = &segs[1..];
                let to_cli = rest.first().is_some_and(|s| s == "cli");
                if self.in_binary && !to_cli {
                    vec!["main".to_string()]
                } else {
                    Vec::new()
                }
            }
            "warpfit" => {
                let mut lib = segs[1..].to_vec();
                lib.retain(|s| s != "self");
                return Some(lib);
            }
            "self" | "super" => self.here(),
            _ => return None,
        };
        let mut iter = rest.iter().peekable();
        while let Some(s) = iter.peek() {
            match s.as_str() {
                "self" => {}
                "super" => {
                    base.pop();
                }
                _ => break,
            }
            iter.next();
        }
        // `super` from `cli` is the binary's root
        if base.is_empty() && self.in_binary && first == "super" {
            base.push("main".to_string());
        }
        base.extend(iter.cloned());
        Some(base)
    }

    fn record(&mut self, segs: &[String], line: usize) {
        if let Some(abs) = self.absolute(segs) {
            self.out.named.push((abs, line));
        }
    }

    fn use_tree(&mut self, prefix: &mut Vec<String>, tree: &syn::UseTree) {
        match tree {
            syn::UseTree::Path(p) => {
                prefix.push(p.ident.to_string());
                self.use_tree(prefix, &p.tree);
                prefix.pop();
            }
            syn::UseTree::Name(n) => {
                let line = n.ident.span().start().line;
                if n.ident != "self" {
                    prefix.push(n.ident.to_string());
                }
                self.record(&prefix.clone(), line);
                if n.ident != "self" {
                    prefix.pop();
                }
            }
            syn::UseTree::Rename(r) => {
                prefix.push(r.ident.to_string());
                self.record(&prefix.clone(), r.ident.span().start().line);
                prefix.pop();
            }
            syn::UseTree::Glob(g) => {
                let line = g.star_token.spans[0].start().line;
                self.record(&prefix.clone(), line);
            }
            syn::UseTree::Group(g) => {
                for t in &g.items {
                    self.use_tree(prefix, t);
                }
            }
        }
    }
}

impl<'ast> Visit<'ast> for Walker<'_> {
    fn visit_item_mod(&mut self, m: &'ast syn::ItemMod) {
        let mut rel = self.out.inline.clone();
        rel.push(m.ident.to_string());
        if super::is_cfg_test(&m.attrs) {
            self.out.test_mods.push(rel);
            return;
        }
        if m.content.is_some() {
            self.out.inline_mods.push(rel);
            self.out.inline.push(m.ident.to_string());
            syn::visit::visit_item_mod(self, m);
            self.out.inline.pop();
        }
    }

    fn visit_item_fn(&mut self, f: &'ast syn::ItemFn) {
        if !super::is_cfg_test(&f.attrs) {
            syn::visit::visit_item_fn(self, f);
        }
    }

    fn visit_item_impl(&mut self, i: &'ast syn::ItemImpl) {
        if !super::is_cfg_test(&i.attrs) {
            syn::visit::visit_item_impl(self, i);
        }
    }

    fn visit_item_use(&mut self, u: &'ast syn::ItemUse) {
        if !super::is_cfg_test(&u.attrs) {
            self.use_tree(&mut Vec::new(), &u.tree);
        }
    }

    fn visit_path(&mut self, p: &'ast syn::Path) {
        let segs: Vec<String> = p.segments.iter().map(|s| s.ident.to_string()).collect();
        if let Some(first) = p.segments.first() {
            self.record(&segs, first.ident.span().start().line);
        }
        syn::visit::visit_path(self, p);
    }
}

/// The walk of one file: what it names, its inline modules, its test module declarations.
fn walk(module: &[String], text: &str, origin: &str) -> Imports {
    let file = syn::parse_file(text).unwrap_or_else(|e| panic!("{origin}: {e}"));
    let in_binary = module.first().is_some_and(|m| m == "main" || m == "cli");
    let mut w = Walker {
        module,
        in_binary,
        out: Imports::default(),
    };
    w.visit_file(&file);
    w.out
}

fn is_under(path: &[String], prefix: &[String]) -> bool {
    path.len() >= prefix.len() && path[..prefix.len()] == *prefix
}

/// The import edges of a tree of sources (module path → text), tests skipped.
pub fn edges(sources: &[Source]) -> Vec<Edge> {
    let walks: Vec<Imports> = sources
        .iter()
        .map(|s| walk(&s.module, &s.text, &s.module.join("::")))
        .collect();
    let mut known: BTreeSet<ModPath> = BTreeSet::new();
    let mut tests: Vec<ModPath> = Vec::new();
    for (s, w) in sources.iter().zip(&walks) {
        known.insert(s.module.clone());
        let abs = |rel: &ModPath| {
            let mut m = s.module.clone();
            m.extend(rel.iter().cloned());
            m
        };
        known.extend(w.inline_mods.iter().map(abs));
        tests.extend(w.test_mods.iter().map(abs));
    }
    let mut out = BTreeSet::new();
    for (s, w) in sources.iter().zip(&walks) {
        if tests.iter().any(|t| is_under(&s.module, t)) {
            continue;
        }
        for (named, line) in &w.named {
            let to = (0..=named.len())
                .rev()
                .map(|n| named[..n].to_vec())
                .find(|p| known.contains(p))
                .unwrap_or_default();
            if to != s.module && !to.is_empty() {
                out.insert(Edge {
                    from: s.module.clone(),
                    to,
                    line: *line,
                });
            }
        }
    }
    out.into_iter().collect()
}

fn rank(top: &str) -> Option<usize> {
    LAYERS.iter().position(|l| *l == top)
}

/// Imports that run up: from a module of one layer to a module of a higher one, or from or to
/// a top-level module that [`LAYERS`] does not name.
pub fn upward(edges: &[Edge]) -> Vec<String> {
    let mut found = Vec::new();
    for e in edges {
        let (Some(from), Some(to)) = (e.from.first(), e.to.first()) else {
            continue;
        };
        match (rank(from), rank(to)) {
            (Some(a), Some(b)) if b <= a => {}
            (Some(_), Some(_)) => found.push(format!(
                "{}:{} imports {}, a higher layer",
                e.from.join("::"),
                e.line,
                e.to.join("::")
            )),
            _ => found.push(format!(
                "{} or {} is not in LAYERS",
                e.from.join("::"),
                e.to.join("::")
            )),
        }
    }
    found
}

/// The edges between rooms of one folder: an import from `a::x::…` to `a::y::…` is an arrow
/// `x → y` in folder `a`; an import of an ancestor or a descendant is no arrow.
fn folder_arrows(edges: &[Edge]) -> BTreeMap<ModPath, BTreeMap<String, BTreeSet<String>>> {
    let mut floors: BTreeMap<ModPath, BTreeMap<String, BTreeSet<String>>> = BTreeMap::new();
    for e in edges {
        let common = e.from.iter().zip(&e.to).take_while(|(a, b)| a == b).count();
        if common == e.from.len() || common == e.to.len() {
            continue;
        }
        floors
            .entry(e.from[..common].to_vec())
            .or_default()
            .entry(e.from[common].clone())
            .or_default()
            .insert(e.to[common].clone());
    }
    floors
}

/// Rooms that import each other, directly or round a circle, in any folder.
pub fn circles(edges: &[Edge]) -> Vec<String> {
    let mut found = Vec::new();
    for (folder, arrows) in folder_arrows(edges) {
        let reach = |start: &String| {
            let mut seen = BTreeSet::new();
            let mut todo = vec![start.clone()];
            while let Some(n) = todo.pop() {
                for m in arrows.get(&n).into_iter().flatten() {
                    if seen.insert(m.clone()) {
                        todo.push(m.clone());
                    }
                }
            }
            seen
        };
        let mut reported = BTreeSet::new();
        for room in arrows.keys() {
            if reported.contains(room) || !reach(room).contains(room) {
                continue;
            }
            let circle: Vec<String> = arrows
                .keys()
                .filter(|o| reach(room).contains(*o) && reach(o).contains(room))
                .cloned()
                .collect();
            reported.extend(circle.iter().cloned());
            let at = if folder.is_empty() {
                "src".to_string()
            } else {
                folder.join("::")
            };
            found.push(format!("in {at}: {} import each other", circle.join(", ")));
        }
    }
    found
}

/// The sources of the tree under `src`.
pub fn sources(src: &Path) -> Vec<Source> {
    let mut files = Vec::new();
    super::rust_files(src, &mut files);
    files.sort();
    files
        .iter()
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name != "tests.rs" && !name.ends_with("_tests.rs")
        })
        .map(|p| {
            let rel = p
                .strip_prefix(src)
                .unwrap()
                .to_string_lossy()
                .replace('\\', "/");
            Source {
                module: module_of(&rel),
                text: std::fs::read_to_string(p).unwrap(),
            }
        })
        .collect()
}
