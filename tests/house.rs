//! The house rules that can be counted (issue 14 item 2), checked on the parsed source of
//! `src/` so that they stay kept: no function over 120 lines and no file over 700 code lines,
//! tests excluded (`#[cfg(test)]` items, the files of `#[cfg(test)] mod x;` and `tests.rs`).
//!
//! - A function's length is its lines from `fn` to its closing brace, blank and comment lines
//!   inside included (methods, trait defaults and nested functions each count on their own).
//! - A file's code lines are the lines that carry a token: blank lines, comments and doc
//!   comments do not count.
//!
//! The layering of the tree (issue 20) is in [`layers`]: no import runs up a layer, no two
//! modules import each other, only the shared files sit at the root of `src/`.
//!
//! `PENDING` names the pieces a sibling task is splitting now; a piece named there that has
//! come under the limit is reported so that the list shrinks.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use proc_macro2::{TokenStream, TokenTree};
use syn::visit::Visit;

#[path = "house/layers.rs"]
mod layers;

const MAX_FN_LINES: usize = 120;
const MAX_FILE_CODE_LINES: usize = 700;

/// Functions (file relative to `src/`, name) over the limit whose split is under way in a
/// sibling task of issue 14; every other one fails the test.
const PENDING: &[(&str, &str)] = &[];

/// A function or file over its limit.
#[derive(Debug, Clone, PartialEq)]
struct Breach {
    file: String,
    /// the function's name, or empty for the file itself
    name: String,
    line: usize,
    lines: usize,
}

fn is_cfg_test(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| {
        a.path().is_ident("cfg")
            && a.parse_args::<syn::Meta>()
                .is_ok_and(|m| m.path().is_ident("test"))
    })
}

/// Walks one parsed file: functions' lengths, the line ranges of test items, the names of
/// test-only module files.
#[derive(Default)]
struct Walk {
    functions: Vec<(String, usize, usize)>,
    test_ranges: Vec<(usize, usize)>,
    test_mod_files: Vec<String>,
}

impl Walk {
    fn function(&mut self, name: &syn::Ident, fn_token: &syn::token::Fn, block: &syn::Block) {
        let start = fn_token.span.start().line;
        let end = block.brace_token.span.close().end().line;
        self.functions.push((name.to_string(), start, end));
    }

    /// Records a `#[cfg(test)]` item by its first and last line; true when it was one.
    fn test_item(&mut self, attrs: &[syn::Attribute], end: usize) -> bool {
        if !is_cfg_test(attrs) {
            return false;
        }
        let start = attrs
            .iter()
            .map(|a| a.pound_token.span.start().line)
            .min()
            .unwrap_or(end);
        self.test_ranges.push((start, end));
        true
    }
}

impl<'a> Visit<'a> for Walk {
    fn visit_item_mod(&mut self, m: &'a syn::ItemMod) {
        let end = match &m.content {
            Some((brace, _)) => brace.span.close().end().line,
            None => m
                .semi
                .as_ref()
                .map_or(m.mod_token.span.end().line, |s| s.spans[0].end().line),
        };
        if self.test_item(&m.attrs, end) {
            if m.content.is_none() {
                self.test_mod_files.push(m.ident.to_string());
            }
            return;
        }
        syn::visit::visit_item_mod(self, m);
    }

    fn visit_item_fn(&mut self, f: &'a syn::ItemFn) {
        if self.test_item(&f.attrs, f.block.brace_token.span.close().end().line) {
            return;
        }
        self.function(&f.sig.ident, &f.sig.fn_token, &f.block);
        syn::visit::visit_item_fn(self, f);
    }

    fn visit_item_impl(&mut self, i: &'a syn::ItemImpl) {
        if self.test_item(&i.attrs, i.brace_token.span.close().end().line) {
            return;
        }
        syn::visit::visit_item_impl(self, i);
    }

    fn visit_impl_item_fn(&mut self, f: &'a syn::ImplItemFn) {
        if self.test_item(&f.attrs, f.block.brace_token.span.close().end().line) {
            return;
        }
        self.function(&f.sig.ident, &f.sig.fn_token, &f.block);
        syn::visit::visit_impl_item_fn(self, f);
    }

    fn visit_trait_item_fn(&mut self, f: &'a syn::TraitItemFn) {
        if let Some(block) = &f.default {
            self.function(&f.sig.ident, &f.sig.fn_token, block);
        }
        syn::visit::visit_trait_item_fn(self, f);
    }
}

/// The lines that carry a token (doc comments, which the lexer turns into `#[doc]`
/// attributes, left out).
fn token_lines(tokens: TokenStream, lines: &mut BTreeSet<usize>) {
    let mut iter = tokens.into_iter().peekable();
    while let Some(t) = iter.next() {
        match t {
            TokenTree::Punct(p) if p.as_char() == '#' => {
                // `#` [`!`] `[doc = "…"]`: a doc comment
                let mut look = iter.clone();
                if matches!(look.peek(), Some(TokenTree::Punct(q)) if q.as_char() == '!') {
                    look.next();
                }
                if let Some(TokenTree::Group(g)) = look.peek() {
                    let first = g.stream().into_iter().next();
                    if matches!(&first, Some(TokenTree::Ident(i)) if i == "doc") {
                        iter = look;
                        iter.next();
                        continue;
                    }
                }
                lines.insert(p.span().start().line);
            }
            TokenTree::Group(g) => {
                lines.insert(g.span_open().start().line);
                lines.insert(g.span_close().start().line);
                token_lines(g.stream(), lines);
            }
            other => {
                let s = other.span();
                lines.extend(s.start().line..=s.end().line);
            }
        }
    }
}

/// The breaches of one source file, and the test-only module files it declares.
fn check_file(src: &Path, path: &Path) -> (Vec<Breach>, Vec<PathBuf>) {
    let text = std::fs::read_to_string(path).unwrap();
    let rel = path
        .strip_prefix(src)
        .unwrap()
        .to_string_lossy()
        .replace('\\', "/");
    let file = syn::parse_file(&text).unwrap_or_else(|e| panic!("{rel}: {e}"));
    let mut walk = Walk::default();
    walk.visit_file(&file);
    let in_test = |line: usize| {
        walk.test_ranges
            .iter()
            .any(|&(a, b)| a <= line && line <= b)
    };

    let mut breaches = Vec::new();
    for (name, start, end) in &walk.functions {
        let lines = end - start + 1;
        if lines > MAX_FN_LINES && !in_test(*start) {
            breaches.push(Breach {
                file: rel.clone(),
                name: name.clone(),
                line: *start,
                lines,
            });
        }
    }
    let mut lines = BTreeSet::new();
    token_lines(text.parse::<TokenStream>().unwrap(), &mut lines);
    let code = lines.iter().filter(|&&l| !in_test(l)).count();
    if code > MAX_FILE_CODE_LINES {
        breaches.push(Breach {
            file: rel.clone(),
            name: String::new(),
            line: 1,
            lines: code,
        });
    }
    // `mod x;` in `a/b.rs` or `a/b/mod.rs` is `a/b/x.rs` or `a/b/x/mod.rs`
    let stem = path.file_stem().unwrap().to_string_lossy();
    let dir = match stem.as_ref() {
        "mod" | "lib" | "main" => path.parent().unwrap().to_path_buf(),
        _ => path.with_extension(""),
    };
    let test_files = walk
        .test_mod_files
        .iter()
        .flat_map(|m| [dir.join(format!("{m}.rs")), dir.join(m).join("mod.rs")])
        .collect();
    (breaches, test_files)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// All breaches in the tree under `src`, test files skipped.
fn breaches(src: &Path) -> Vec<Breach> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let mut test_files = BTreeSet::new();
    let mut found = Vec::new();
    for path in &files {
        if path.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        let (b, t) = check_file(src, path);
        found.push((path.clone(), b));
        test_files.extend(t);
    }
    found
        .into_iter()
        .filter(|(p, _)| !test_files.contains(p))
        .flat_map(|(_, b)| b)
        .collect()
}

fn describe(b: &Breach) -> String {
    if b.name.is_empty() {
        format!(
            "src/{}: {} code lines (at most {MAX_FILE_CODE_LINES})",
            b.file, b.lines
        )
    } else {
        format!(
            "src/{}:{}: fn {} has {} lines (at most {MAX_FN_LINES})",
            b.file, b.line, b.name, b.lines
        )
    }
}

#[test]
fn no_function_over_120_lines_and_no_file_over_700_code_lines_in_src() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let all = breaches(&src);
    let pending = |b: &Breach| PENDING.contains(&(b.file.as_str(), b.name.as_str()));
    let failing: Vec<String> = all.iter().filter(|b| !pending(b)).map(describe).collect();
    for (file, name) in PENDING {
        if !all.iter().any(|b| b.file == *file && b.name == *name) {
            eprintln!("house: src/{file}'s fn {name} is under the limit now: drop it from PENDING");
        }
    }
    assert!(
        failing.is_empty(),
        "the house rules (split by concern):\n{}",
        failing.join("\n")
    );
}

/// The checker itself on a planted tree: a 121-line function fails and a 120-line one passes,
/// a 701-code-line file fails where comments, blank lines and doc comments do not count, and
/// test modules (inline, `#[cfg(test)] mod x;` files, `tests.rs`) are skipped.
#[test]
fn the_checker_finds_what_is_planted_and_skips_tests() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    let body = |n: usize| "    let _x = 1;\n".repeat(n);
    // fn line + body + closing brace
    let long = format!("fn long() {{\n{}}}\n", body(119));
    let fits = format!("/// doc\nfn fits() {{\n{}}}\n", body(118));
    let tested = format!(
        "#[cfg(test)]\nmod tests {{\n    fn huge() {{\n{}    }}\n}}\n",
        body(300)
    );
    let nested = format!(
        "impl S {{\n    fn method(&self) {{\n{}    }}\n}}\nstruct S;\n",
        body(125)
    );
    std::fs::write(
        src.join("lib.rs"),
        format!("#[cfg(test)]\nmod helpers;\nmod big;\n{long}{fits}{tested}{nested}"),
    )
    .unwrap();
    std::fs::write(
        src.join("helpers.rs"),
        format!("fn h() {{\n{}}}\n", body(200)),
    )
    .unwrap();
    std::fs::create_dir(src.join("deep")).unwrap();
    std::fs::write(
        src.join("deep").join("tests.rs"),
        format!("fn t() {{\n{}}}\n", body(200)),
    )
    .unwrap();
    // 700 code lines pass, padded with comments, blank lines and docs
    let padded = |n: usize| {
        (0..n)
            .map(|i| format!("// comment\n\n/// doc\nconst C{i}: u8 = 0;\n"))
            .collect::<String>()
    };
    std::fs::write(src.join("big.rs"), padded(701)).unwrap();
    std::fs::write(src.join("deep").join("ok.rs"), padded(700)).unwrap();

    let mut found: Vec<(String, String, usize)> = breaches(src)
        .into_iter()
        .map(|b| (b.file, b.name, b.lines))
        .collect();
    found.sort();
    assert_eq!(
        found,
        vec![
            ("big.rs".to_string(), String::new(), 701),
            ("lib.rs".to_string(), "long".to_string(), 121),
            ("lib.rs".to_string(), "method".to_string(), 127),
        ]
    );
}

#[test]
fn no_module_imports_a_higher_layer_and_no_two_import_each_other() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let edges = layers::edges(&layers::sources(&src));
    assert!(
        edges.len() > 300,
        "the walk found only {} imports",
        edges.len()
    );
    let mut wrong = layers::upward(&edges);
    wrong.extend(layers::circles(&edges));
    assert!(
        wrong.is_empty(),
        "the layering (tests/house/layers.rs):\n{}",
        wrong.join("\n")
    );
}

#[test]
fn only_lib_main_and_the_shared_files_sit_at_the_root_of_src() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut loose: Vec<String> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .filter(|n| !layers::ROOT_FILES.contains(&n.as_str()))
        .collect();
    loose.sort();
    assert!(
        loose.is_empty(),
        "loose files at the root of src/, move them into a layer: {loose:?}"
    );
    for dir in std::fs::read_dir(&src).unwrap().map(|e| e.unwrap().path()) {
        if dir.is_dir() {
            let name = dir.file_name().unwrap().to_string_lossy().into_owned();
            assert!(
                layers::LAYERS.contains(&name.as_str()),
                "src/{name}/ is not in LAYERS"
            );
        }
    }
}

/// The layer checker on a planted tree: an import up a layer, a circle of three rooms, a
/// mutual import of two folders, and what must not count (a parent's glob, a test module, a
/// test function, the binary's `warpfit::` paths down, a path in an expression).
#[test]
fn the_layer_checker_finds_what_is_planted() {
    let src = |module: &str, text: &str| layers::Source {
        module: module
            .split("::")
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .collect(),
        text: text.to_string(),
    };
    let tree = vec![
        src("", "pub mod geometry; pub mod fit; pub mod produce;"),
        src(
            "geometry",
            "pub mod a; pub fn g() { crate::fit::solve::run(); }",
        ),
        src(
            "geometry::a",
            "use super::*; #[cfg(test)] mod tests { use crate::produce::x; }",
        ),
        src(
            "fit",
            "pub mod solve; pub mod stage; pub mod cells; pub use solve::run;",
        ),
        src("fit::solve", "use super::stage::S; pub fn run() {}"),
        src("fit::stage", "use crate::fit::cells::C; pub struct S;"),
        src(
            "fit::cells",
            "pub struct C; fn f() { let _ = super::solve::run; }",
        ),
        src(
            "produce",
            "pub mod x; pub mod y; use crate::{geometry::a, fit::run};",
        ),
        src(
            "produce::x",
            "use super::y::Y; #[cfg(test)] fn t() { crate::main::go(); }",
        ),
        src(
            "produce::y",
            "pub struct Y; fn f() -> super::x::X { todo!() }",
        ),
        src("main", "mod cli; fn go() { warpfit::produce::x::f(); }"),
        src(
            "cli",
            "use warpfit::{fit::run, geometry::a}; use crate::Cli;",
        ),
    ];
    let edges = layers::edges(&tree);
    assert_eq!(
        layers::upward(&edges),
        vec![
            "cli:1 imports main, a higher layer".to_string(),
            "geometry:1 imports fit::solve, a higher layer".to_string(),
        ]
    );
    assert_eq!(
        layers::circles(&edges),
        vec![
            "in fit: cells, solve, stage import each other".to_string(),
            "in produce: x, y import each other".to_string(),
        ]
    );
    let cli: Vec<_> = edges
        .iter()
        .filter(|e| e.from == ["cli"])
        .map(|e| e.to.join("::"))
        .collect();
    assert_eq!(cli, ["fit", "geometry::a", "main"]);
}

#[test]
fn the_readme_is_for_users_at_most_300_lines() {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(
        lines <= 300,
        "README.md has {lines} lines (at most 300): design notes go to GUIDE.md"
    );
}

/// Every link of the README and the GUIDE to a file points inside the repository, at a file
/// that is there: a clone stands alone.
#[test]
fn the_readme_and_guide_link_only_files_of_the_repository() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut broken = Vec::new();
    for doc in [
        "README.md",
        "GUIDE.md",
        "benches/README.md",
        "scans/README.md",
    ] {
        let text = std::fs::read_to_string(root.join(doc)).unwrap();
        let dir = root.join(doc).parent().unwrap().to_path_buf();
        for target in text.split("](").skip(1).filter_map(|s| s.split(')').next()) {
            let file = target.split('#').next().unwrap();
            if file.is_empty() || file.contains("://") {
                continue;
            }
            if file.contains("shared/") || !dir.join(file).exists() {
                broken.push(format!("{doc}: ({target})"));
            }
        }
    }
    assert!(
        broken.is_empty(),
        "links to files that a clone does not have:\n{}",
        broken.join("\n")
    );
}

/// No file of the repository reads or links the folder beside it that a clone does not have.
#[test]
fn nothing_reads_the_folder_beside_the_repository() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let needle = ["..", "shared"].join("/");
    let mut files = Vec::new();
    for dir in [
        "src",
        "tests",
        "benches",
        "notebooks",
        "fits",
        "scans",
        "docs",
        ".ci",
    ] {
        text_files(&root.join(dir), &mut files);
    }
    let named: Vec<String> = files
        .iter()
        .filter(|p| std::fs::read_to_string(p).is_ok_and(|t| t.contains(&needle)))
        .map(|p| p.strip_prefix(root).unwrap().display().to_string())
        .collect();
    assert!(named.is_empty(), "these files name {needle}: {named:?}");
}

/// The text files under `dir` (sources, scripts, notebooks, docs), data and build outputs
/// skipped.
fn text_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if path.is_dir() {
            if !matches!(name.as_str(), "data" | "node_modules" | ".venv" | "target") {
                text_files(&path, out);
            }
        } else if [".rs", ".sh", ".py", ".md", ".ipynb", ".toml", ".js", ".mjs"]
            .iter()
            .any(|e| name.ends_with(e))
            || !name.contains('.')
        {
            out.push(path);
        }
    }
}

/// The print macros a library must not call: its diagnostics are `tracing` events, shown by
/// the binary's subscriber (`src/cli/log.rs`).
const PRINTS: &[&str] = &["println", "eprintln", "print", "eprint", "dbg"];

/// The print macro calls outside tests, with their lines.
#[derive(Default)]
struct Prints {
    found: Vec<(usize, String)>,
}

impl<'a> Visit<'a> for Prints {
    fn visit_item_mod(&mut self, m: &'a syn::ItemMod) {
        if !is_cfg_test(&m.attrs) {
            syn::visit::visit_item_mod(self, m);
        }
    }

    fn visit_item_fn(&mut self, f: &'a syn::ItemFn) {
        if !is_cfg_test(&f.attrs) {
            syn::visit::visit_item_fn(self, f);
        }
    }

    fn visit_macro(&mut self, m: &'a syn::Macro) {
        let name = m.path.segments.last().map(|s| s.ident.to_string());
        // the service's address on standard output is its interface to scripts and tests
        let address = m.tokens.to_string().starts_with("\"listening on http://");
        if let Some(name) = name.filter(|n| PRINTS.contains(&n.as_str()) && !address) {
            self.found
                .push((m.path.segments[0].ident.span().start().line, name));
        }
        syn::visit::visit_macro(self, m);
    }
}

/// The print macros of the library's files under `src` (the binary's `main.rs` and `cli/`
/// print; tests may).
fn library_prints(src: &Path) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    // the files of `#[cfg(test)] mod x;` declarations are tests too
    let test_files: BTreeSet<PathBuf> = files.iter().flat_map(|p| check_file(src, p).1).collect();
    let mut found = Vec::new();
    for path in files {
        let rel = path
            .strip_prefix(src)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let binary = rel == "main.rs" || rel.starts_with("cli/");
        if binary || rel.ends_with("tests.rs") || test_files.contains(&path) {
            continue;
        }
        let file = syn::parse_file(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let mut prints = Prints::default();
        prints.visit_file(&file);
        found.extend(
            prints
                .found
                .into_iter()
                .map(|(l, n)| format!("src/{rel}:{l}: {n}!")),
        );
    }
    found
}

#[test]
fn the_library_never_prints_and_one_way_to_trace() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let prints = library_prints(&root.join("src"));
    assert!(
        prints.is_empty(),
        "the library prints (use tracing):\n{}",
        prints.join("\n")
    );
    let needle = ["WARPFIT", "DEBUG"].join("_");
    let mut files = Vec::new();
    for dir in ["src", "tests", "benches", "notebooks", "docs"] {
        text_files(&root.join(dir), &mut files);
    }
    files.extend(["README.md", "GUIDE.md"].map(|f| root.join(f)));
    let named: Vec<String> = files
        .iter()
        .filter(|p| std::fs::read_to_string(p).is_ok_and(|t| t.contains(&needle)))
        .map(|p| p.strip_prefix(root).unwrap().display().to_string())
        .collect();
    assert!(
        named.is_empty(),
        "{needle} is gone (RUST_LOG and -v trace now): {named:?}"
    );
}

/// The print check on planted code: a library print is found; the binary's, a test's (inline
/// or a test module's file) and the service's address line are not.
#[test]
fn the_print_check_finds_what_is_planted() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    std::fs::create_dir(src.join("cli")).unwrap();
    std::fs::write(src.join("cli/x.rs"), "fn f() { println!(\"ok\"); }").unwrap();
    std::fs::write(
        src.join("lib.rs"),
        "fn f() {\n    eprintln!(\"x\");\n    println!(\"listening on http://{a}\");\n}\n\
         #[cfg(test)]\nmod tests { fn t() { println!(\"t\"); } }\nfn g() { std::dbg!(1); }\n\
         #[cfg(test)]\nmod compare;\n",
    )
    .unwrap();
    std::fs::write(src.join("compare.rs"), "fn c() { eprintln!(\"table\"); }").unwrap();
    assert_eq!(
        library_prints(src),
        ["src/lib.rs:2: eprintln!", "src/lib.rs:7: dbg!"]
    );
}
