//! The source tree shows the pipeline: every top-level module depends only
//! on the modules before it in this order, so there is no import cycle and
//! the order in docs/DESIGN.md and lib.rs is the real one.

use crate::common::root;
use std::collections::BTreeSet;
use std::path::Path;

/// The pipeline, first to last.
const LAYERS: [&str; 9] = ["model", "sampling", "integrate", "input", "engine", "stats", "io", "jobs", "cli"];

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// A source file's code before its `#[cfg(test)]` part (tests may reach
/// anywhere), comment lines left out.
fn code_of(text: &str) -> String {
    text.split("#[cfg(test)]")
        .next()
        .unwrap_or("")
        .lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The top-level modules `text` names as `crate::<module>`, before its
/// `#[cfg(test)]` part.
fn uses(text: &str) -> BTreeSet<String> {
    let code = code_of(text);
    let mut out = BTreeSet::new();
    for (i, _) in code.match_indices("crate::") {
        let rest = &code[i + "crate::".len()..];
        let name: String = rest.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
        if !name.is_empty() {
            out.insert(name);
        }
    }
    out
}

#[test]
fn modules_depend_only_on_earlier_layers() {
    let src = root().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut edges = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_string_lossy().into_owned();
        if rel.components().count() == 1 {
            // lib.rs and main.rs sit above every layer.
            assert!(first == "lib.rs" || first == "main.rs", "{} is outside every module folder", rel.display());
            continue;
        }
        let from = LAYERS.iter().position(|&l| l == first).unwrap_or_else(|| panic!("src/{first} is no layer"));
        let text = std::fs::read_to_string(f).unwrap();
        assert!(
            !text.contains("crate::{"),
            "{}: name each module's path (crate::a::b), not crate::{{..}}",
            rel.display()
        );
        for m in uses(&text) {
            let to = LAYERS.iter().position(|&l| l == m).unwrap_or_else(|| panic!("{}: crate::{m}?", rel.display()));
            assert!(
                to <= from,
                "src/{} ({}) uses crate::{m}, a later layer: the pipeline is {:?}",
                rel.display(),
                LAYERS[from],
                LAYERS
            );
            edges.push((from, to));
        }
    }
    assert!(edges.iter().any(|&(a, b)| a > b), "found no dependencies at all: is the scan broken?");
}

#[test]
fn lib_and_design_name_every_layer_in_order() {
    let lib = std::fs::read_to_string(root().join("src/lib.rs")).unwrap();
    let declared: BTreeSet<&str> =
        lib.lines().filter_map(|l| l.strip_prefix("pub mod ")).map(|l| l.trim_end_matches(';')).collect();
    assert_eq!(declared, LAYERS.into_iter().collect(), "src/lib.rs must declare exactly the layers");
    // Its module list (rustfmt sorts the declarations) is in pipeline order.
    let listed: Vec<&str> =
        lib.lines().filter_map(|l| l.strip_prefix("//! - [`")).map(|l| l.split('`').next().unwrap()).collect();
    assert_eq!(listed, LAYERS, "src/lib.rs must list the layers in pipeline order");
    let design = std::fs::read_to_string(root().join("docs/DESIGN.md")).unwrap();
    let mut last = 0;
    for l in LAYERS {
        let at = design.find(&format!("`src/{l}/`")).unwrap_or_else(|| panic!("docs/DESIGN.md does not map src/{l}/"));
        assert!(at >= last, "docs/DESIGN.md lists src/{l}/ out of pipeline order");
        last = at;
    }
}

/// The module path of a source file: `src/engine/cpu.rs` is
/// `engine::cpu`, `src/engine/gpu/mod.rs` is `engine::gpu`.
fn module_of(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    let last = parts.pop().unwrap();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" {
        parts.push(stem.to_string());
    }
    parts
}

/// The paths `code` names from `crate::`, `super::` and `self::` in
/// module `at`, each as a full module path (its leading segments; the
/// longest that is a file's module is taken later). `super::{a, b}` and
/// `self::{..}` name each of their members.
fn named_paths(code: &str, at: &[String]) -> Vec<Vec<String>> {
    let ident = |s: &str| s.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect::<String>();
    let segments = |s: &str| -> Vec<String> {
        let mut out = Vec::new();
        let mut rest = s;
        loop {
            let id = ident(rest);
            if id.is_empty() {
                break;
            }
            rest = &rest[id.len()..];
            out.push(id);
            match rest.strip_prefix("::") {
                Some(r) => rest = r,
                None => break,
            }
        }
        out
    };
    let mut out = Vec::new();
    for (prefix, base) in
        [("crate::", Vec::new()), ("super::", at[..at.len().saturating_sub(1)].to_vec()), ("self::", at.to_vec())]
    {
        for (i, _) in code.match_indices(prefix) {
            // Not the tail of a longer path (`crate::x::super::` is not Rust, but `a_self::` could be).
            if i > 0 && code[..i].chars().last().is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let rest = &code[i + prefix.len()..];
            let mut base = base.clone();
            let mut rest = rest;
            // `super::super::x`
            while let Some(r) = rest.strip_prefix("super::") {
                base.pop();
                rest = r;
            }
            if let Some(group) = rest.strip_prefix('{') {
                let inner = group.split('}').next().unwrap_or("");
                for member in inner.split(',') {
                    let mut p = base.clone();
                    p.extend(segments(member.trim()));
                    out.push(p);
                }
            } else {
                let mut p = base.clone();
                p.extend(segments(rest));
                out.push(p);
            }
        }
    }
    out
}

/// Inside a layer, files depend on each other one way too: no cycle
/// between two source files through `crate::`, `super::` or `self::`
/// paths (a module and the modules inside it excepted: a `mod.rs` declares
/// and re-exports its children).
#[test]
fn source_files_have_no_import_cycle() {
    let src = root().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let modules: Vec<(Vec<String>, String)> = files
        .iter()
        .filter(|f| f.strip_prefix(&src).unwrap().components().count() > 1)
        .map(|f| {
            let rel = f.strip_prefix(&src).unwrap();
            (module_of(rel), code_of(&std::fs::read_to_string(f).unwrap()))
        })
        .collect();
    let index = |path: &[String]| -> Option<usize> {
        (1..=path.len()).rev().find_map(|n| modules.iter().position(|(m, _)| m.as_slice() == &path[..n]))
    };
    let n = modules.len();
    let mut edges = vec![BTreeSet::new(); n];
    for (i, (at, code)) in modules.iter().enumerate() {
        for p in named_paths(code, at) {
            let Some(j) = index(&p) else { continue };
            let (a, b) = (&modules[i].0, &modules[j].0);
            if i == j || a.starts_with(b) || b.starts_with(a) {
                continue;
            }
            edges[i].insert(j);
        }
    }
    assert!(edges.iter().map(BTreeSet::len).sum::<usize>() > 20, "found too few edges: is the scan broken?");
    // A cycle: a path from j back to i for an edge i -> j.
    let reaches = |from: usize, to: usize| -> Option<Vec<usize>> {
        let mut prev = vec![usize::MAX; n];
        let mut stack = vec![from];
        prev[from] = from;
        while let Some(x) = stack.pop() {
            if x == to {
                let mut path = vec![to];
                let mut y = to;
                while y != from {
                    y = prev[y];
                    path.push(y);
                }
                path.reverse();
                return Some(path);
            }
            for &z in &edges[x] {
                if prev[z] == usize::MAX {
                    prev[z] = x;
                    stack.push(z);
                }
            }
        }
        None
    };
    let mut cycles = Vec::new();
    for i in 0..n {
        for &j in &edges[i] {
            if let Some(back) = reaches(j, i) {
                let names: Vec<String> = std::iter::once(i).chain(back).map(|k| modules[k].0.join("::")).collect();
                cycles.push(names.join(" -> "));
            }
        }
    }
    assert!(cycles.is_empty(), "import cycles between source files:\n{}", cycles.join("\n"));
}

/// The longest a function may run (lines from its `fn` to its closing
/// brace) without saying why in its doc comment, on a line starting
/// `/// Long:`.
const LONG_FN_LINES: usize = 80;

/// The functions of `code` longer than [`LONG_FN_LINES`] with no `Long:`
/// line in their doc comment, as `name (lines)`. rustfmt puts a body's
/// closing brace alone at the indentation of its `fn`, which finds its end.
fn unexplained_long_functions(code: &str) -> Vec<String> {
    let lines: Vec<&str> = code.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let body = line.trim_start();
        let indent = line.len() - body.len();
        let rest = ["pub(crate) ", "pub(super) ", "pub "].iter().find_map(|p| body.strip_prefix(p)).unwrap_or(body);
        let rest = rest.strip_prefix("const ").unwrap_or(rest);
        let rest = rest.strip_prefix("unsafe ").unwrap_or(rest);
        let Some(sig) = rest.strip_prefix("fn ") else { continue };
        if line.trim_end().ends_with(';') {
            continue;
        }
        let close = format!("{}}}", " ".repeat(indent));
        let Some(end) = lines[i + 1..].iter().position(|l| *l == close) else { continue };
        let len = end + 2;
        if len <= LONG_FN_LINES {
            continue;
        }
        let doc = lines[..i].iter().rev().take_while(|l| {
            let t = l.trim_start();
            t.starts_with("///") || t.starts_with("#[")
        });
        if !doc.into_iter().any(|l| l.trim_start().starts_with("/// Long:")) {
            let name: String = sig.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
            out.push(format!("{name} ({len} lines)"));
        }
    }
    out
}

/// No function over about 80 lines without a reason in its comment (issue
/// 20): every long function of `src/` says why it is one piece.
#[test]
fn long_functions_say_why() {
    let mut found = Vec::new();
    let mut files = Vec::new();
    rust_files(&root().join("src"), &mut files);
    for file in files {
        let code = std::fs::read_to_string(&file).unwrap();
        for f in unexplained_long_functions(&code) {
            found.push(format!("{}: {f}", file.strip_prefix(root()).unwrap().display()));
        }
    }
    assert!(
        found.is_empty(),
        "split these, or give each a `/// Long:` line saying why it is one piece:\n{}",
        found.join("\n")
    );
    // The check itself finds a long function and honours the reason.
    let long = format!("/// Doc.\nfn f() {{\n{}}}\n", "    x();\n".repeat(LONG_FN_LINES));
    assert_eq!(unexplained_long_functions(&long), ["f (82 lines)"]);
    let explained = long.replace("/// Doc.", "/// Doc.\n/// Long: one pass.");
    assert!(unexplained_long_functions(&explained).is_empty());
}

/// The lines of `code` whose signature returns `Result<_, String>`.
/// (A line with `Result<` whose last type argument, at depth one, is
/// `String`.)
fn string_errors(code: &str) -> Vec<String> {
    code.lines()
        .filter(|l| {
            let Some(at) = l.find("Result<") else { return false };
            let args = &l[at + "Result<".len()..];
            let (mut depth, mut last_comma, mut end) = (1i32, None, None);
            for (i, c) in args.char_indices() {
                match c {
                    '<' | '(' => depth += 1,
                    '>' | ')' => {
                        depth -= 1;
                        if depth == 0 {
                            end = Some(i);
                            break;
                        }
                    }
                    ',' if depth == 1 => last_comma = Some(i),
                    _ => {}
                }
            }
            match (last_comma, end) {
                (Some(c), Some(e)) => args[c + 1..e].trim() == "String",
                _ => false,
            }
        })
        .map(|l| l.trim().to_string())
        .collect()
}

#[test]
fn library_errors_are_typed_not_strings() {
    let mut found = Vec::new();
    let mut files = Vec::new();
    rust_files(&root().join("src"), &mut files);
    for file in files {
        let code = std::fs::read_to_string(&file).unwrap();
        for l in string_errors(&code) {
            found.push(format!("{}: {l}", file.strip_prefix(root()).unwrap().display()));
        }
    }
    assert!(found.is_empty(), "give these an error type (thiserror) of their own:\n{}", found.join("\n"));
    // The check itself finds one and lets the others be.
    assert_eq!(string_errors("fn f() -> Result<Vec<u8>, String> {").len(), 1);
    assert!(string_errors("fn f() -> Result<BTreeMap<String, f64>, E> {").is_empty());
    assert!(string_errors("fn f() -> Result<(Vec<u8>, Option<String>), E> {").is_empty());
}
