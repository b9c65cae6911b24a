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

/// The top-level modules `text` names as `crate::<module>`, before its
/// `#[cfg(test)]` part (tests may reach anywhere).
fn uses(text: &str) -> BTreeSet<String> {
    let code: String = text
        .split("#[cfg(test)]")
        .next()
        .unwrap_or("")
        .lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n");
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
