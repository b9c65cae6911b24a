//! The docs stay true: every parameter documented, the README's commands
//! and files exist.

use crate::common::root;
#[test]
fn every_parameter_is_documented() {
    let doc = std::fs::read_to_string(root().join("docs/MODEL.md")).unwrap();
    for name in ["eha", "conventional"] {
        let net = eha_sweep::input::network::builtin(name).unwrap();
        for d in &net.table.decls {
            assert!(doc.contains(&format!("`{}`", d.name)), "docs/MODEL.md does not document `{}`", d.name);
            assert!(!d.declared || !d.doc.is_empty(), "models/{name}.toml: `{}` has no doc", d.name);
        }
    }
}

#[test]
fn readme_documents_every_command_and_every_file() {
    use clap::CommandFactory;
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    // Every subcommand the binary has, as `eha-sweep <name>`.
    for sub in eha_sweep::cli::Cli::command().get_subcommands() {
        let name = sub.get_name();
        assert!(readme.contains(&format!("eha-sweep {name} ")), "README.md does not show `eha-sweep {name}`");
    }
    // Every file a committed study wrote (its manifest lists them), and a
    // shard's, in the tables of what each command writes.
    let mut files: Vec<String> = ["variants.csv", "bands.bin", "manifest.json"].map(String::from).to_vec();
    for entry in std::fs::read_dir(root().join("results")).unwrap() {
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(entry.unwrap().path().join("manifest.json")).unwrap())
                .unwrap();
        files.extend(m["files"].as_array().unwrap().iter().map(|f| f.as_str().unwrap().to_string()));
    }
    for f in &files {
        let stem = f.split('.').next().unwrap();
        let documented = readme
            .lines()
            .any(|l| l.starts_with("| ") && (l.contains(&format!("`{f}`")) || l.contains(&format!("`{stem}.*`"))));
        assert!(documented || readme.contains(&format!("`{f}`")), "README.md does not document {f}");
    }
    for f in ["timeseries.csv", "conventional_timeseries.csv", "steady_state.csv"] {
        assert!(readme.contains(&format!("`{f}`")), "README.md does not document {f}");
    }
    for flag in ["--shard", "--backend gpu", "--resume", "model = \"conventional\""] {
        assert!(readme.contains(flag), "README.md does not mention {flag}");
    }
    // The quick start's test command is what CI runs.
    let quick = readme.split("## Quick start").nth(1).expect("a quick start section");
    let test_cmd = quick.lines().find(|l| l.starts_with("cargo test")).expect("a test command in the quick start");
    let test_cmd = test_cmd.split('#').next().unwrap().trim();
    let ci = std::fs::read_to_string(root().join(".ci/run")).unwrap();
    assert!(ci.lines().any(|l| l.trim().starts_with(test_cmd)), ".ci/run must run the README's `{test_cmd}`");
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

#[test]
fn the_electric_eha_is_sourced() {
    // Every parameter of the shipped example has a doc (its source or the
    // assumption) and docs/ELECTRIC-EHA.md names each of its own.
    let doc = std::fs::read_to_string(root().join("docs/ELECTRIC-EHA.md")).unwrap();
    let eha = eha_sweep::input::network::builtin("eha").unwrap();
    let net = eha_sweep::input::network::builtin("electric-eha").unwrap();
    for d in net.table.decls.iter().filter(|d| d.declared) {
        assert!(!d.doc.is_empty(), "models/electric-eha.toml: `{}` has no doc", d.name);
        if eha.table.index(&d.name).is_none() {
            assert!(doc.contains(&format!("`{}`", d.name)), "docs/ELECTRIC-EHA.md does not document `{}`", d.name);
        }
    }
}
