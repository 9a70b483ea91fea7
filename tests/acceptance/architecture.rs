//! The layout holds: in every crate the modules import each other without a cycle, no stage
//! file imports another stage, no source file is longer than 1,000 lines and no function of
//! the libraries longer than 150.
//!
//! Read from the sources themselves: each file's `use` paths and `crate::…`/`super::…` paths
//! in code (comments left out), resolved to the module that defines the item, through the
//! re-exports (`pub use`) a module makes. At every level of the module tree the children of a
//! module, each taken with its own submodules, must import each other without a cycle (a
//! child naming its parent's items is fine: the parent is not among its siblings).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use robocal_acceptance::repo_root;

/// The library crates and where their sources are.
const CRATES: &[&str] = &["core", "stages", "datasets", "pipeline", "drift"];

/// A crate's modules: module path (segments after `crate`) → its file's text without comments.
type Modules = BTreeMap<Vec<String>, String>;

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir)
        .expect("a source directory")
        .flatten()
    {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The text with `//` comments (line and doc) removed, strings kept.
fn code(text: &str) -> String {
    text.lines()
        .map(|l| match l.find("//") {
            // A `//` inside a string literal is rare in this code base; good enough.
            Some(i) if !l[..i].contains('"') => &l[..i],
            _ => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn modules(krate: &str) -> Modules {
    let src = repo_root().join(krate).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files
        .into_iter()
        .filter_map(|f| {
            let rel = f.strip_prefix(&src).ok()?.with_extension("");
            let mut path: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if path
                .last()
                .is_some_and(|l| l == "mod" || l == "lib" || l == "main")
            {
                path.pop();
            }
            if path.first().is_some_and(|p| p == "bin") {
                return None;
            }
            Some((
                path,
                code(&std::fs::read_to_string(&f).expect("a source file")),
            ))
        })
        .collect()
}

/// Every path a file names: `use` trees expanded (`a::{b, c::d}` → `a::b`, `a::c::d`), and
/// `crate::`, `super::`, `$crate::` paths in code.
fn paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("use ") {
        let before = &rest[..i];
        rest = &rest[i + 4..];
        // A `use` at the start of a statement only.
        if !(before.is_empty() || before.ends_with(['\n', ' ', '{', ';'])) {
            continue;
        }
        let Some(end) = rest.find(';') else { break };
        expand("", &rest[..end], &mut out);
        rest = &rest[end..];
    }
    let bytes: Vec<char> = text.chars().collect();
    let s: String = bytes.iter().collect();
    for start in ["crate::", "super::"] {
        let mut from = 0;
        while let Some(i) = s[from..].find(start) {
            let at = from + i;
            let ok_before = at == 0
                || !s[..at]
                    .chars()
                    .last()
                    .is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':');
            let tail: String = s[at..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            if ok_before || s[..at].ends_with('$') {
                out.push(tail.trim_end_matches(':').to_string());
            }
            from = at + start.len();
        }
    }
    out
}

/// Expands a `use` tree into its paths.
fn expand(prefix: &str, tree: &str, out: &mut Vec<String>) {
    let tree = tree.trim();
    if let Some(open) = tree.find('{') {
        let head = tree[..open].trim().trim_end_matches("::");
        let inner = &tree[open + 1..tree.rfind('}').unwrap_or(tree.len())];
        let joined = join(prefix, head);
        let mut depth = 0;
        let mut part = String::new();
        for c in inner.chars() {
            match c {
                '{' => depth += 1,
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    expand(&joined, &part, out);
                    part.clear();
                    continue;
                }
                _ => {}
            }
            part.push(c);
        }
        expand(&joined, &part, out);
    } else if !tree.is_empty() {
        let name = tree.split(" as ").next().unwrap_or(tree).trim();
        out.push(join(prefix, name));
    }
}

fn join(a: &str, b: &str) -> String {
    match (a.is_empty(), b.is_empty()) {
        (true, _) => b.to_string(),
        (_, true) => a.to_string(),
        _ => format!("{a}::{b}"),
    }
}

/// `pub use` re-exports of a module: name → the path it re-exports.
fn reexports(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for stmt in text.split(';') {
        let t = stmt.trim();
        if let Some(tree) = t.strip_prefix("pub use ") {
            let mut ps = Vec::new();
            expand("", tree, &mut ps);
            for p in ps {
                let name = p.rsplit("::").next().unwrap_or(&p).to_string();
                out.push((name, p));
            }
        }
    }
    out
}

/// The module a path names from module `at`, through re-exports; `None` for another crate's.
fn resolve(mods: &Modules, at: &[String], path: &str, depth: usize) -> Option<Vec<String>> {
    let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
    let (mut base, rest): (Vec<String>, &[&str]) = match segs.first().copied()? {
        "crate" | "$crate" => (Vec::new(), &segs[1..]),
        "super" => {
            let mut b = at.to_vec();
            let mut k = 0;
            while segs.get(k) == Some(&"super") {
                b.pop();
                k += 1;
            }
            (b, &segs[k..])
        }
        "self" => (at.to_vec(), &segs[1..]),
        first => {
            // A child module named relatively, in a module's own `use`.
            let mut child = at.to_vec();
            child.push(first.to_string());
            if !mods.contains_key(&child) {
                return None;
            }
            (at.to_vec(), &segs[..])
        }
    };
    let mut k = 0;
    while let Some(s) = rest.get(k) {
        let mut next = base.clone();
        next.push((*s).to_string());
        if mods.contains_key(&next) {
            base = next;
            k += 1;
        } else {
            break;
        }
    }
    // An item of `base`: where it is re-exported from, if it is.
    if let (Some(name), true) = (rest.get(k), depth < 8)
        && let Some((_, from)) = reexports(mods.get(&base)?)
            .into_iter()
            .find(|(n, _)| n == name)
    {
        return resolve(mods, &base, &from, depth + 1).or(Some(base));
    }
    Some(base)
}

fn is_ancestor(a: &[String], b: &[String]) -> bool {
    a.len() <= b.len() && b[..a.len()] == *a
}

/// Every import of a crate: (module, module it names).
fn edges(mods: &Modules) -> Vec<(Vec<String>, Vec<String>)> {
    let mut out = Vec::new();
    for (m, text) in mods {
        for p in paths(text) {
            if let Some(t) = resolve(mods, m, &p, 0)
                && t != *m
            {
                out.push((m.clone(), t));
            }
        }
    }
    out
}

fn name(m: &[String]) -> String {
    if m.is_empty() {
        "crate".into()
    } else {
        m.join("::")
    }
}

/// The graph among the children of `parent`, each with its submodules: child → the children
/// whose items it (or one of its submodules) names.
fn siblings(
    parent: &[String],
    edges: &[(Vec<String>, Vec<String>)],
) -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let child = |m: &[String]| -> Option<Vec<String>> {
        (m.len() > parent.len() && is_ancestor(parent, m)).then(|| m[..=parent.len()].to_vec())
    };
    let mut g: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (a, b) in edges {
        if let (Some(ca), Some(cb)) = (child(a), child(b))
            && ca != cb
        {
            g.entry(ca).or_default().insert(cb);
        }
    }
    g
}

/// A cycle of `g`, as the chain of modules `a -> b -> … -> a`.
fn cycle(g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>) -> Option<Vec<Vec<String>>> {
    fn visit(
        m: &Vec<String>,
        g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        state: &mut BTreeMap<Vec<String>, u8>,
        stack: &mut Vec<Vec<String>>,
    ) -> Option<Vec<Vec<String>>> {
        match state.get(m) {
            Some(2) => return None,
            Some(1) => {
                let from = stack.iter().position(|s| s == m).unwrap_or(0);
                let mut c = stack[from..].to_vec();
                c.push(m.clone());
                return Some(c);
            }
            _ => {}
        }
        state.insert(m.clone(), 1);
        stack.push(m.clone());
        for t in g.get(m).into_iter().flatten() {
            if let Some(c) = visit(t, g, state, stack) {
                return Some(c);
            }
        }
        stack.pop();
        state.insert(m.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in g.keys() {
        if let Some(c) = visit(m, g, &mut state, &mut Vec::new()) {
            return Some(c);
        }
    }
    None
}

#[test]
fn no_crate_has_an_import_cycle() {
    let mut cycles = Vec::new();
    for krate in CRATES {
        let mods = modules(krate);
        let e = edges(&mods);
        // At every level of the module tree, the children of a module (each with its own
        // submodules) import each other without a cycle.
        for parent in mods.keys() {
            if let Some(c) = cycle(&siblings(parent, &e)) {
                cycles.push(format!(
                    "{krate}: {}",
                    c.iter().map(|m| name(m)).collect::<Vec<_>>().join(" -> ")
                ));
            }
        }
    }
    assert!(cycles.is_empty(), "import cycles:\n{}", cycles.join("\n"));
}

#[test]
fn no_stage_imports_another() {
    let mods = modules("stages");
    // The stage modules are those the registry registers.
    let registry = mods
        .get(&vec!["registry".to_string()])
        .expect("stages/src/registry.rs");
    let stages: BTreeSet<String> = registry
        .split("info::<")
        .skip(1)
        .filter_map(|s| s.split("::").next())
        .map(str::to_string)
        .collect();
    assert!(
        stages.len() >= 10,
        "the registry lists the stages: {stages:?}"
    );
    for (m, t) in edges(&mods) {
        let (Some(own), Some(other)) = (m.first(), t.first()) else {
            continue;
        };
        assert!(
            !(stages.contains(own) && stages.contains(other) && own != other),
            "stage module {} imports stage {other} (through {})",
            name(&m),
            name(&t)
        );
    }
}

#[test]
fn no_source_file_is_longer_than_1000_lines_nor_a_library_function_than_150() {
    let mut files = Vec::new();
    for dir in ["core", "stages", "datasets", "pipeline", "drift", "tests"] {
        rust_files(&repo_root().join(dir), &mut files);
    }
    let mut long = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).expect("a source file");
        let lines: Vec<&str> = text.lines().collect();
        if lines.len() > 1000 {
            long.push(format!("{}: {} lines", f.display(), lines.len()));
        }
        let library = f.components().any(|c| c.as_os_str() == "src")
            && !f.ends_with("tests.rs")
            && !f.components().any(|c| c.as_os_str() == "benches");
        if !library {
            continue;
        }
        for (i, l) in lines.iter().enumerate() {
            if l.starts_with("#[cfg(test)]") {
                break;
            }
            let t = l.trim_start();
            let indent = &l[..l.len() - t.len()];
            let is_fn = [
                "fn ",
                "pub fn ",
                "pub(crate) fn ",
                "pub(super) fn ",
                "const fn ",
            ]
            .iter()
            .any(|p| t.starts_with(p));
            if !is_fn {
                continue;
            }
            let end = lines[i + 1..]
                .iter()
                .position(|e| *e == format!("{indent}}}"))
                .map_or(0, |k| k + 1);
            if end + 1 > 150 {
                long.push(format!(
                    "{}:{}: a function of {} lines",
                    f.display(),
                    i + 1,
                    end + 1
                ));
            }
        }
    }
    assert!(long.is_empty(), "{}", long.join("\n"));
}

/// The repository's own text files (sources, docs, configs, CI), without build output.
fn text_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("a directory").flatten() {
        let p = e.path();
        let name = e.file_name();
        if name == "target" || name == ".git" {
            continue;
        }
        if p.is_dir() {
            text_files(&p, out);
        } else if p.extension().is_some_and(|x| {
            ["rs", "md", "toml", "yaml", "yml", "py", "sh", "json"].contains(&&*x.to_string_lossy())
        }) || name == "run"
        {
            out.push(p);
        }
    }
}

/// A clone of the repository alone builds and passes its tests: nothing reads or points to a
/// folder beside it (the project began beside a folder `shared`; its contract is now
/// docs/session-format.md and its real data datasets/real).
#[test]
fn nothing_refers_to_a_folder_beside_the_repository() {
    let root = robocal_acceptance::repo_root();
    let mut files = Vec::new();
    text_files(&root, &mut files);
    assert!(files.len() > 100, "{} files", files.len());
    // Spelled in pieces, so that this file does not name the folder itself.
    let shared = ["..", "shared"].join("/");
    let format = ["SESSION_FORMAT", "md"].join(".");
    let beside = [shared.as_str(), format.as_str()];
    let offending: Vec<String> = files
        .iter()
        .filter_map(|p| {
            let text = std::fs::read_to_string(p).ok()?;
            let hit = beside.iter().find(|b| text.contains(*b))?;
            Some(format!("{}: {hit}", p.display()))
        })
        .collect();
    assert!(offending.is_empty(), "{offending:#?}");
    assert!(root.join("docs/session-format.md").is_file());
}
