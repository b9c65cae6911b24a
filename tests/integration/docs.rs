//! The docs stay true: every parameter documented, the README's commands
//! and files exist.

use crate::common::root;
use eha_sweep::model::params::SPECS;

#[test]
fn every_parameter_is_documented() {
    let doc = std::fs::read_to_string(root().join("docs/MODEL.md")).unwrap();
    for s in SPECS {
        assert!(doc.contains(&format!("`{}`", s.key)), "docs/MODEL.md does not document `{}`", s.key);
    }
}

#[test]
fn readme_names_the_commands_and_files() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    for needle in [
        "cargo test --release",
        "eha-sweep run",
        "merge",
        "--shard",
        "--backend gpu",
        "variants.csv",
        "summary.csv",
        "exceedance.csv",
        "sensitivity.csv",
        "bands.csv",
        "manifest.json",
        "timeseries.csv",
    ] {
        assert!(readme.contains(needle), "README.md does not mention {needle}");
    }
    let ci = std::fs::read_to_string(root().join(".ci/run")).unwrap();
    assert!(ci.contains("cargo test --release"), ".ci/run must run the README's test command");
}

#[test]
fn every_committed_sweep_parses() {
    for e in std::fs::read_dir(root().join("sweeps")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|s| s.to_str()) == Some("toml") {
            let case = eha_sweep::input::case::Case::load(&p).unwrap_or_else(|e| panic!("{e}"));
            eha_sweep::input::sweep::SweepSpec::parse(&case).unwrap_or_else(|e| panic!("{e}"));
        }
    }
}
