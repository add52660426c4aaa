//! The house rules that can be counted (issue 14 item 2), checked on the parsed source of
//! `src/` so that they stay kept: no function over 120 lines and no file over 700 code lines,
//! tests excluded (`#[cfg(test)]` items, the files of `#[cfg(test)] mod x;` and `tests.rs`).
//!
//! - A function's length is its lines from `fn` to its closing brace, blank and comment lines
//!   inside included (methods, trait defaults and nested functions each count on their own).
//! - A file's code lines are the lines that carry a token: blank lines, comments and doc
//!   comments do not count.
//!
//! `PENDING` names the pieces a sibling task is splitting now; a piece named there that has
//! come under the limit is reported so that the list shrinks.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use proc_macro2::{TokenStream, TokenTree};
use syn::visit::Visit;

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
