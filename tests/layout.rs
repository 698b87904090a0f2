//! The source tree has no import cycles, checked at two granularities:
//!
//! * **files**: each `.rs` file of a crate is a node, and file A has an edge to file B when code
//!   in A names a path that resolves into B. No cycle may exist between files.
//! * **top-level modules**: each module directly below the crate root is a node (`error`,
//!   `runtime/`, `model/`, `video/`, `pipeline/`, `report/`, `commands/`; a folder and everything
//!   in it is one node), the crate root (`src/lib.rs`) one more, and the file edges are collapsed
//!   onto them. No cycle may exist between them either: this is the layering, every import
//!   points down (docs/architecture.md draws it).
//!
//! The library (`src/lib.rs` and every file reached from it through `mod` declarations) and the
//! binary (`src/main.rs` and its modules) are separate crates, checked separately; the binary can
//! use the library only through its public API, so the two cannot form a cycle together.
//!
//! What counts as an import: a path in code (comments and string literals are skipped) that
//! starts with `crate::`, `super::`, `self::` or the name of a child module the file declares,
//! in a `use` tree (with its `{..}` groups expanded) or anywhere in an expression or a type.
//! Paths resolve to the deepest module file they name: `crate::runtime::session::Backend` is
//! `src/runtime/session.rs`, `crate::runtime::open` is `src/runtime/mod.rs`. A path through a
//! re-export of the crate root (`crate::Error`) lands on `src/lib.rs`, which imports from
//! everywhere, so the library's own code has to name where things are defined. `super::` inside
//! an inline module (`mod tests { .. }`) counts from that module, and an inline module belongs
//! to its file. `mod x;` declares and `pub(in crate::x)` restricts; neither imports.
//!
//! In practice: a folder's `mod.rs` that re-exports its files (`pub use`) imports them, so the
//! files of that folder name each other directly (`crate::pipeline::scorer::Scorer`, not
//! `crate::pipeline::Scorer`); code outside the folder may use the re-exports.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

/// A module path below the crate root (`["runtime", "session"]`); empty for the root.
type ModPath = Vec<String>;

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    PathSep,
    Punct(char),
}

/// Tokens of Rust source with their line numbers: comments, strings, chars, lifetimes and
/// numbers are dropped; only what paths and braces are made of is kept.
fn lex(src: &str) -> Vec<(Tok, usize)> {
    let b = src.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    let mut line = 1;
    let skip_to = |i: &mut usize, line: &mut usize, end: usize| {
        *line += b[*i..end.min(b.len())]
            .iter()
            .filter(|&&c| c == b'\n')
            .count();
        *i = end;
    };
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == b'\n' {
            line += 1;
            i += 1;
        } else if c.is_ascii_whitespace() {
            i += 1;
        } else if c == b'/' && next == Some(b'/') {
            let end = src[i..].find('\n').map_or(b.len(), |n| i + n);
            i = end;
        } else if c == b'/' && next == Some(b'*') {
            let (mut depth, mut j) = (1, i + 2);
            while j < b.len() && depth > 0 {
                if b[j..].starts_with(b"/*") {
                    depth += 1;
                    j += 2;
                } else if b[j..].starts_with(b"*/") {
                    depth -= 1;
                    j += 2;
                } else {
                    j += 1;
                }
            }
            skip_to(&mut i, &mut line, j);
        } else if let Some(end) = raw_string_end(b, i) {
            skip_to(&mut i, &mut line, end);
        } else if c == b'"' || (c == b'b' && next == Some(b'"')) {
            let mut j = if c == b'b' { i + 2 } else { i + 1 };
            while j < b.len() && b[j] != b'"' {
                j += if b[j] == b'\\' { 2 } else { 1 };
            }
            skip_to(&mut i, &mut line, j + 1);
        } else if c == b'\'' {
            // A char literal ('a', '\n', '\u{1F600}') or a lifetime ('a, 'static).
            if next == Some(b'\\') {
                // The escaped character is at i + 2 (itself possibly a quote).
                let end = src[i + 3..].find('\'').map_or(b.len(), |n| i + 3 + n + 1);
                i = end;
            } else {
                let ch_len = src[i + 1..].chars().next().map_or(1, char::len_utf8);
                if b.get(i + 1 + ch_len) == Some(&b'\'') {
                    i += 2 + ch_len;
                } else {
                    i += 1;
                    while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                        i += 1;
                    }
                }
            }
        } else if c.is_ascii_digit() {
            while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_' || b[i] == b'.') {
                if b[i] == b'.' && b.get(i + 1).is_some_and(|d| !d.is_ascii_digit()) {
                    break;
                }
                i += 1;
            }
        } else if c.is_ascii_alphabetic() || c == b'_' {
            let start = i;
            while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                i += 1;
            }
            let word = &src[start..i];
            let word = word.strip_prefix("r#").unwrap_or(word);
            out.push((Tok::Ident(word.to_string()), line));
        } else if c == b':' && next == Some(b':') {
            out.push((Tok::PathSep, line));
            i += 2;
        } else {
            let ch = src[i..].chars().next().unwrap_or(' ');
            out.push((Tok::Punct(ch), line));
            i += ch.len_utf8();
        }
    }
    out
}

/// The end of a raw string literal (`r"…"`, `r#"…"#`, `br"…"`) starting at `i`, if one does.
fn raw_string_end(b: &[u8], i: usize) -> Option<usize> {
    let mut j = i;
    if b.get(j) == Some(&b'b') {
        j += 1;
    }
    if b.get(j) != Some(&b'r') {
        return None;
    }
    j += 1;
    let hashes = b[j..].iter().take_while(|&&c| c == b'#').count();
    j += hashes;
    if b.get(j) != Some(&b'"') {
        return None;
    }
    if i > 0 && (b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_') {
        return None;
    }
    let close: Vec<u8> = std::iter::once(b'"')
        .chain(std::iter::repeat_n(b'#', hashes))
        .collect();
    let body = j + 1;
    let found = b[body..].windows(close.len()).position(|w| w == close)?;
    Some(body + found + close.len())
}

/// One import: where it is written and what it names.
#[derive(Debug, Clone)]
struct Import {
    line: usize,
    /// The absolute module path named (`crate::` resolved), items included.
    path: ModPath,
    /// As written, for messages.
    text: String,
}

/// The `mod x;` declarations of a file (its child module files), with their `#[cfg]`s ignored.
fn declared_children(toks: &[(Tok, usize)]) -> Vec<String> {
    let mut out = Vec::new();
    for w in toks.windows(3) {
        if let (Tok::Ident(m), Tok::Ident(name), Tok::Punct(';')) = (&w[0].0, &w[1].0, &w[2].0) {
            if m == "mod" {
                out.push(name.clone());
            }
        }
    }
    out
}

/// Every path in the file that names a module of its own crate, made absolute. `module` is the
/// file's own module path.
fn imports(toks: &[(Tok, usize)], module: &ModPath) -> Vec<Import> {
    let children = declared_children(toks);
    let mut out = Vec::new();
    // Inline modules: (path, brace depth just inside them).
    let mut inline: Vec<(ModPath, usize)> = Vec::new();
    let mut depth = 0usize;
    let mut i = 0;
    while i < toks.len() {
        let current = inline.last().map_or(module, |(p, _)| p).clone();
        match &toks[i].0 {
            Tok::Punct('{') => depth += 1,
            Tok::Punct('}') => {
                if inline.last().is_some_and(|(_, d)| *d == depth) {
                    inline.pop();
                }
                depth = depth.saturating_sub(1);
            }
            Tok::Ident(m) if m == "mod" => {
                if let (Some((Tok::Ident(name), _)), Some((Tok::Punct('{'), _))) =
                    (toks.get(i + 1), toks.get(i + 2))
                {
                    let mut p = current.clone();
                    p.push(name.clone());
                    depth += 1;
                    inline.push((p, depth));
                    i += 3;
                    continue;
                }
            }
            Tok::Ident(word) => {
                let starts_path = toks.get(i + 1).is_some_and(|(t, _)| *t == Tok::PathSep)
                    && !matches!(
                        i.checked_sub(1).map(|j| &toks[j].0),
                        Some(Tok::PathSep | Tok::Punct('.') | Tok::Punct('$'))
                    );
                // `pub(in crate::x)` names a module to limit visibility to, it imports nothing.
                let visibility = i >= 2
                    && toks[i - 1].0 == Tok::Ident("in".into())
                    && toks[i - 2].0 == Tok::Punct('(');
                let local_child = inline.is_empty() && children.contains(word);
                if starts_path
                    && !visibility
                    && (matches!(word.as_str(), "crate" | "super" | "self") || local_child)
                {
                    let line = toks[i].1;
                    let mut found = Vec::new();
                    i = use_tree(toks, i, &mut Vec::new(), &mut found);
                    for written in found {
                        if let Some(path) = absolute(&written, &current) {
                            out.push(Import {
                                line,
                                path,
                                text: written.join("::"),
                            });
                        }
                    }
                    continue;
                }
            }
            _ => {}
        }
        i += 1;
    }
    out
}

/// Read the path (or `use` tree) starting at token `i` onto `prefix`; every complete path goes
/// into `found`. Returns the index after it.
fn use_tree(
    toks: &[(Tok, usize)],
    mut i: usize,
    prefix: &mut ModPath,
    found: &mut Vec<ModPath>,
) -> usize {
    let base = prefix.len();
    loop {
        match toks.get(i).map(|t| &t.0) {
            Some(Tok::Ident(seg)) => {
                prefix.push(seg.clone());
                i += 1;
            }
            Some(Tok::Punct('{')) => {
                i += 1;
                loop {
                    match toks.get(i).map(|t| &t.0) {
                        Some(Tok::Punct('}')) | None => {
                            i += 1;
                            break;
                        }
                        Some(Tok::Punct(',')) => i += 1,
                        _ => {
                            let before = i;
                            i = use_tree(toks, i, prefix, found);
                            if i == before {
                                i += 1;
                            }
                        }
                    }
                }
                prefix.truncate(base);
                return i;
            }
            Some(Tok::Punct('*')) => {
                i += 1;
                break;
            }
            _ => break,
        }
        if toks.get(i).map(|t| &t.0) == Some(&Tok::PathSep) {
            i += 1;
        } else {
            break;
        }
    }
    // `as name` renames; what it names is already read.
    if toks.get(i).map(|t| &t.0) == Some(&Tok::Ident("as".into())) {
        i += 2;
    }
    if prefix.len() > base {
        found.push(prefix.clone());
    }
    prefix.truncate(base);
    i
}

/// `written` (`super::x::Y`, `crate::a::b`, `child::c`) made absolute from module `current`.
fn absolute(written: &[String], current: &ModPath) -> Option<ModPath> {
    let mut path = current.clone();
    let mut rest = written;
    match rest.first().map(String::as_str) {
        Some("crate") => {
            path.clear();
            rest = &rest[1..];
        }
        Some("self") => rest = &rest[1..],
        _ => {}
    }
    while rest.first().map(String::as_str) == Some("super") {
        path.pop()?;
        rest = &rest[1..];
    }
    path.extend(rest.iter().filter(|s| s.as_str() != "self").cloned());
    Some(path)
}

/// A crate's module files, reached from its root through `mod x;` declarations.
struct Crate {
    /// Module path → file, relative to the crate root's folder (`runtime/session.rs`).
    files: BTreeMap<ModPath, PathBuf>,
    /// Imports of each file, by module path.
    imports: BTreeMap<ModPath, Vec<Import>>,
}

fn load_crate(src: &Path, root_file: &str) -> Crate {
    let mut files = BTreeMap::new();
    let mut imports_by = BTreeMap::new();
    let mut todo = vec![(ModPath::new(), PathBuf::from(root_file))];
    while let Some((module, rel)) = todo.pop() {
        let text = fs::read_to_string(src.join(&rel))
            .unwrap_or_else(|e| panic!("read {}: {e}", src.join(&rel).display()));
        let toks = lex(&text);
        let owns_dir = module.is_empty() || rel.file_name().is_some_and(|n| n == "mod.rs");
        let dir = if owns_dir {
            rel.parent().map(Path::to_path_buf).unwrap_or_default()
        } else {
            rel.with_extension("")
        };
        for child in declared_children(&toks) {
            let flat = dir.join(format!("{child}.rs"));
            let nested = dir.join(&child).join("mod.rs");
            let file = if src.join(&flat).is_file() {
                flat
            } else if src.join(&nested).is_file() {
                nested
            } else {
                panic!("{}: `mod {child};` has no file", rel.display());
            };
            let mut path = module.clone();
            path.push(child);
            todo.push((path, file));
        }
        imports_by.insert(module.clone(), imports(&toks, &module));
        files.insert(module, rel);
    }
    Crate {
        files,
        imports: imports_by,
    }
}

impl Crate {
    /// The file module that `path` lands in: its longest prefix that is a module file.
    fn resolve(&self, path: &ModPath) -> Option<&ModPath> {
        (0..=path.len())
            .rev()
            .find_map(|n| self.files.get_key_value(&path[..n]).map(|(k, _)| k))
    }

    fn name(&self, module: &ModPath) -> String {
        self.files[module].display().to_string()
    }

    /// File edges: from → to → the first import that makes the edge.
    fn file_edges(&self) -> Edges {
        let mut edges = Edges::new();
        for (from, imports) in &self.imports {
            let entry = edges.entry(self.name(from)).or_default();
            for import in imports {
                let Some(to) = self.resolve(&import.path) else {
                    continue;
                };
                if to != from {
                    entry.entry(self.name(to)).or_insert_with(|| {
                        format!("{}:{} `{}`", self.name(from), import.line, import.text)
                    });
                }
            }
        }
        edges
    }

    /// The same edges between top-level modules (`runtime` for `runtime/session.rs`, `lib` for
    /// the root).
    fn top_edges(&self) -> Edges {
        let top = |file: &str| -> String {
            let first = file.split('/').next().unwrap_or(file);
            first.strip_suffix(".rs").unwrap_or(first).to_string()
        };
        let mut edges = Edges::new();
        for (from, tos) in self.file_edges() {
            let entry = edges.entry(top(&from)).or_default();
            for (to, why) in tos {
                if top(&to) != top(&from) {
                    entry.entry(top(&to)).or_insert(why);
                }
            }
        }
        edges
    }
}

type Edges = BTreeMap<String, BTreeMap<String, String>>;

/// One cycle per group of mutually reachable nodes, each as `a → b → a` with the import behind
/// each step; empty when the graph has none.
fn find_cycles(edges: &Edges) -> Vec<String> {
    let reach = |from: &str| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut todo = vec![from.to_string()];
        while let Some(n) = todo.pop() {
            for next in edges.get(&n).into_iter().flat_map(|m| m.keys()) {
                if seen.insert(next.clone()) {
                    todo.push(next.clone());
                }
            }
        }
        seen
    };
    let reachable: BTreeMap<&String, BTreeSet<String>> =
        edges.keys().map(|n| (n, reach(n))).collect();
    let mut reported = BTreeSet::new();
    let mut cycles = Vec::new();
    for (node, from_node) in &reachable {
        if !from_node.contains(*node) || reported.contains(*node) {
            continue;
        }
        // The group: the nodes that reach `node` and are reached from it.
        let group: BTreeSet<&String> = from_node
            .iter()
            .filter(|m| reachable.get(m).is_some_and(|r| r.contains(*node)))
            .collect();
        reported.extend(group.iter().map(|m| m.to_string()));
        // A shortest way back to `node`, by breadth-first search inside the group.
        let mut back: BTreeMap<&String, &String> = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([*node]);
        'search: while let Some(n) = queue.pop_front() {
            for next in edges.get(n).into_iter().flat_map(|m| m.keys()) {
                if !group.contains(next) || back.contains_key(next) {
                    continue;
                }
                back.insert(next, n);
                if next == *node {
                    break 'search;
                }
                queue.push_back(next);
            }
        }
        let mut path = vec![*node];
        let mut at = back[*node];
        while at != *node {
            path.push(at);
            at = back[at];
        }
        path.push(*node);
        path.reverse();
        let steps: Vec<String> = path
            .windows(2)
            .map(|w| format!("  {} → {}   ({})", w[0], w[1], edges[w[0]][w[1]]))
            .collect();
        let names: Vec<&str> = path.iter().map(|s| s.as_str()).collect();
        let members: Vec<&str> = group.iter().map(|s| s.as_str()).collect();
        cycles.push(format!(
            "{}\n{}\n  (all of these reach each other: {})",
            names.join(" → "),
            steps.join("\n"),
            members.join(", ")
        ));
    }
    cycles
}

/// The nodes in layers: every edge points from a layer to a later one; the nodes of a layer do
/// not import each other (top layer first).
fn layers(edges: &Edges) -> Vec<Vec<String>> {
    let mut left: BTreeSet<&String> = edges
        .keys()
        .chain(edges.values().flat_map(|m| m.keys()))
        .collect();
    let mut order = Vec::new();
    while !left.is_empty() {
        let ready: Vec<&String> = left
            .iter()
            .copied()
            .filter(|n| {
                !left.iter().any(|m| {
                    m != n
                        && edges
                            .get(*m)
                            .is_some_and(|tos| tos.contains_key(n.as_str()))
                })
            })
            .collect();
        if ready.is_empty() {
            break;
        }
        for n in &ready {
            left.remove(*n);
        }
        order.push(ready.into_iter().cloned().collect());
    }
    order
}

fn check(src: &Path, root_file: &str) -> Result<(), String> {
    let krate = load_crate(src, root_file);
    let mut problems = Vec::new();
    for cycle in find_cycles(&krate.file_edges()) {
        problems.push(format!(
            "import cycle between files of {root_file}'s crate:\n{cycle}"
        ));
    }
    for cycle in find_cycles(&krate.top_edges()) {
        problems.push(format!(
            "import cycle between top-level modules of {root_file}'s crate:\n{cycle}"
        ));
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(problems.join("\n\n"))
    }
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

#[test]
fn the_library_has_no_import_cycle() {
    if let Err(problem) = check(&src(), "lib.rs") {
        panic!("{problem}\n\n(break it by moving the shared item into the lower module)");
    }
    let krate = load_crate(&src(), "lib.rs");
    let layers: Vec<String> = layers(&krate.top_edges())
        .into_iter()
        .map(|layer| layer.join(", "))
        .collect();
    println!("layers, top first: {}", layers.join(" → "));
}

#[test]
fn the_binary_has_no_import_cycle() {
    check(&src(), "main.rs").unwrap_or_else(|problem| panic!("{problem}"));
}

/// docs/architecture.md has a line for every file of `src/` (its "Every module" tables), and
/// names no file that is gone.
#[test]
fn every_source_file_has_its_line_in_the_architecture_page() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let page = fs::read_to_string(root.join("docs/architecture.md")).unwrap();
    let listed: BTreeSet<&str> = page
        .lines()
        .filter_map(|l| l.strip_prefix("| `src/"))
        .filter_map(|l| l.split('`').next())
        .collect();
    let mut files = BTreeSet::new();
    let mut todo = vec![src()];
    while let Some(dir) = todo.pop() {
        for entry in fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                todo.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let rel = path
                    .strip_prefix(src())
                    .unwrap()
                    .to_string_lossy()
                    .into_owned();
                files.insert(rel);
            }
        }
    }
    let missing: Vec<&String> = files
        .iter()
        .filter(|f| !listed.contains(f.as_str()))
        .collect();
    let gone: Vec<&&str> = listed.iter().filter(|l| !files.contains(**l)).collect();
    assert!(
        missing.is_empty() && gone.is_empty(),
        "docs/architecture.md, \"Every module\": add a line for {missing:?}; remove {gone:?}"
    );
}

/// The checker itself: a planted cycle in a small crate is found at both granularities, and
/// the same crate without it passes.
#[test]
fn a_planted_cycle_is_found() {
    let dir = tempfile::tempdir().unwrap();
    let write = |rel: &str, text: &str| {
        let path = dir.path().join(rel);
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(path, text).unwrap();
    };
    write(
        "lib.rs",
        "pub mod low;\npub mod high;\npub use high::Top;\n",
    );
    write("low/mod.rs", "mod a;\nmod b;\npub use a::A;\n");
    write(
        "low/a.rs",
        "// crate::high::Top in a comment is no import\nconst S: &str = \"crate::high\";\n\
         pub struct A(pub super::b::B);\n",
    );
    write(
        "low/b.rs",
        "pub struct B;\npub(in crate::low) fn g() {}\n#[cfg(test)]\nmod tests { use super::*; }\n",
    );
    write(
        "high/mod.rs",
        "use crate::{low::{self, A}};\npub struct Top(pub A);\n",
    );
    assert_eq!(check(dir.path(), "lib.rs"), Ok(()));

    // A file cycle inside one folder: b → a → b.
    write(
        "low/b.rs",
        "pub struct B;\nfn f(_: Option<&crate::low::a::A>) {}\n",
    );
    let err = check(dir.path(), "lib.rs").unwrap_err();
    assert!(err.contains("between files"), "{err}");
    assert!(err.contains("low/b.rs:2 `crate::low::a::A`"), "{err}");
    assert!(!err.contains("top-level"), "{err}");

    // A layer cycle: low → high → low, through the root's re-export too.
    write("low/b.rs", "pub struct B;\nfn f(_: crate::Top) {}\n");
    let err = check(dir.path(), "lib.rs").unwrap_err();
    assert!(err.contains("top-level modules"), "{err}");
    assert!(
        err.contains("lib → high → low → lib")
            || err.contains("high → low → lib → high")
            || err.contains("low → lib → high → low"),
        "{err}"
    );
}
