//! Every committed result is what the code produces now: each sweep under
//! `results/` is run again and compared file by file with what is
//! committed; only what measures the machine (wall time, throughput, the
//! adapter line) may differ.

use crate::common::{root, run_in, scratch, stderr};
use std::path::Path;

/// (sweep file, committed folder) of every committed sweep result.
const SWEEPS: &[(&str, &str)] = &[
    ("sweeps/certification-hot-day.toml", "results/certification-hot-day"),
    ("sweeps/sensitivity.toml", "results/sensitivity"),
    ("sweeps/sensitivity-correlated.toml", "results/sensitivity-correlated"),
    ("sweeps/conventional-pump.toml", "results/conventional-pump"),
    ("sweeps/fluid-comparison.toml", "results/fluid-comparison"),
    ("sweeps/rare-hot-day.toml", "results/rare-hot-day"),
    ("sweeps/electric-eha-hot-day.toml", "results/electric-eha-hot-day"),
];

/// The manifest with its machine-dependent fields removed.
fn manifest_without_timing(dir: &Path) -> serde_json::Value {
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
    let o = m.as_object_mut().unwrap();
    for k in ["wall_time_s", "variant_steps_per_s", "adapter"] {
        o.remove(k);
    }
    m
}

/// report.html with its rows of timing (the sweep's, the Shapley
/// permutations') and adapter masked.
fn report_without_timing(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("report.html"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with("<tr><th>wall time") && !l.starts_with("<tr><th>backend</th>"))
        .collect::<Vec<_>>()
        .join("\n")
}

fn regenerate_hint(sweep: &str, folder: &str) -> String {
    format!("{folder} is stale: rerun `eha-sweep run {sweep} --out {folder} --force --backend cpu` and commit it, saying why the numbers moved")
}

/// The folder `out` just made holds the files of `committed`, each the
/// same but for what measures the machine.
fn same_folder(committed: &Path, out: &Path, hint: &str) {
    let mut names: Vec<String> =
        std::fs::read_dir(committed).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    let mut made: Vec<String> =
        std::fs::read_dir(out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    made.sort();
    assert_eq!(names, made, "{hint}");
    for f in &names {
        match f.as_str() {
            "manifest.json" => {
                assert_eq!(manifest_without_timing(committed), manifest_without_timing(out), "{f}: {hint}")
            }
            "report.html" => {
                assert!(report_without_timing(committed) == report_without_timing(out), "{f}: {hint}")
            }
            _ => {
                assert!(std::fs::read(committed.join(f)).unwrap() == std::fs::read(out.join(f)).unwrap(), "{f}: {hint}")
            }
        }
    }
}

#[test]
fn committed_sweep_results_are_current() {
    let dir = scratch();
    for (sweep, folder) in SWEEPS {
        let out = dir.path().join(folder.replace('/', "_"));
        let o = run_in(&root(), &["run", sweep, "--out", out.to_str().unwrap(), "--backend", "cpu", "-q"]);
        assert!(o.status.success(), "{sweep}: {}", stderr(&o));
        same_folder(&root().join(folder), &out, &regenerate_hint(sweep, folder));
    }
}

/// The committed paired comparison of the oil law against constant oil
/// (the README's table) is what `compare` makes of the committed folders.
#[test]
fn committed_comparison_is_current() {
    let dir = scratch();
    let (a, b, folder) = ("results/certification-hot-day", "results/fluid-comparison", "results/oil-law-vs-constant");
    let out = dir.path().join("cmp");
    let o = run_in(&root(), &["compare", a, b, "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let hint = format!("{folder} is stale: rerun `eha-sweep compare {a} {b} --out {folder} --force` and commit it");
    same_folder(&root().join(folder), &out, &hint);
}

/// Committed variants re-integrated independently (issue 19): the oracle
/// of NETWORKS.md (`oracle.rs`, its own parser and RK4, nothing of the
/// crate) runs each variant of `variants.csv` from the manifest's resolved
/// study with the variant's sampled parameters set, at a step far below
/// the study's, and every node's peak and final temperature agree within
/// 0.05 K. The conventional pump's fast outlet mode is the case the
/// accurate step was made for (its stable step of 0.2 s left peaks up to
/// 0.21 K low).
#[test]
fn committed_variants_agree_with_an_independent_integration() {
    let mut worst_all: f64 = 0.0;
    for (folder, network, variants, dt) in [
        ("results/conventional-pump", "models/conventional.toml", 12, 0.01),
        ("results/certification-hot-day", "models/eha.toml", 3, 0.05),
        ("results/electric-eha-hot-day", "models/electric-eha.toml", 2, 0.05),
    ] {
        let dir = root().join(folder);
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
        let study: toml::Table = m["study"].as_str().unwrap().parse().unwrap();
        let net = std::fs::read_to_string(root().join(network)).unwrap();
        let text = std::fs::read_to_string(dir.join("variants.csv")).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let first_output = header.iter().position(|h| h.starts_with("peak_")).unwrap();
        let mut worst: f64 = 0.0;
        for line in lines.take(variants) {
            let cells: Vec<&str> = line.split(',').collect();
            let mut case = study.clone();
            let params = case.get_mut("parameters").and_then(|p| p.as_table_mut()).unwrap();
            for (name, value) in header[1..first_output].iter().zip(&cells[1..first_output]) {
                params.insert(name.to_string(), toml::Value::Float(value.parse().unwrap()));
            }
            let case_text = toml::to_string(&case).unwrap();
            let o = crate::oracle::simulate(&net, &case_text, dt, 600.0).unwrap_or_else(|e| panic!("{folder}: {e}"));
            for (k, node) in o.nodes.iter().enumerate() {
                let col = |what: &str| header.iter().position(|h| *h == format!("{what}_{node}_c")).unwrap();
                let (peak, last): (f64, f64) =
                    (cells[col("peak")].parse().unwrap(), cells[col("final")].parse().unwrap());
                worst = worst.max((peak - o.peak_c[k]).abs()).max((last - o.final_c[k]).abs());
            }
        }
        eprintln!("{folder}: {variants} variants re-integrated at dt = {dt} s, worst {worst:.2e} K");
        assert!(worst < 0.05, "{folder}: {worst} K");
        worst_all = worst_all.max(worst);
    }
    assert!(worst_all > 0.0, "the comparison compared something");
}
