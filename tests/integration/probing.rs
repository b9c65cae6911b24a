//! The failures that probing with malformed and hostile inputs found
//! (issue 19), each with the answer it gets now: a result, a failed
//! variant with its reason, or exit 2 naming the key, never a panic, a
//! hang or a half-written folder.

use crate::common::{root, run_in, scratch, stderr};
use std::path::Path;

/// `base = <the repository's sweep file>` and `extra`.
fn on(sweep: &str, extra: &str) -> String {
    format!("base = {:?}\n{extra}\n", root().join("sweeps").join(sweep).display().to_string())
}

/// No folder but `keep` in `dir` (no staging folder, no lock left behind).
fn only(dir: &Path, keep: &[&str]) {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.retain(|n| !n.ends_with(".toml"));
    names.sort();
    assert_eq!(names, keep, "in {}", dir.display());
}

/// A study in which every variant runs away (the oil law with its
/// reference at 0 C) writes its whole folder, figures included, that says
/// so, and exits 1; under `max_failed_fraction = 1.0` it exits 0.
#[test]
fn a_study_with_no_successful_variant_writes_its_folder_and_says_so() {
    let dir = scratch();
    for (fraction, code) in [("", 1), ("max_failed_fraction = 1.0", 0)] {
        let text = on(
            "fluid-comparison.toml",
            &format!("name = \"all-fail\"\n[sweep]\nsamples = 5\n{fraction}\n[parameters]\nT_ref = 0.0"),
        );
        std::fs::write(dir.path().join("case.toml"), text).unwrap();
        let _ = std::fs::remove_dir_all(dir.path().join("out"));
        let o = run_in(dir.path(), &["run", "case.toml", "--out", "out", "--backend", "cpu", "-q"]);
        let (out, err) = (String::from_utf8_lossy(&o.stdout), stderr(&o));
        assert_eq!(o.status.code(), Some(code), "{fraction:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(out.contains("no variant succeeded (5 failed)"), "{out}");
        only(dir.path(), &["out"]);
        let folder = dir.path().join("out");
        for f in ["variants.csv", "summary.csv", "bands.png", "bands.svg", "report.html", "manifest.json"] {
            assert!(folder.join(f).is_file(), "{f} missing");
        }
        // The band panels say why they are empty; no histogram or tornado of nothing.
        let svg = std::fs::read_to_string(folder.join("bands.svg")).unwrap();
        assert!(svg.contains("pump_outlet: no successful variant"));
        assert!(!folder.join("peaks_histogram.png").exists() && !folder.join("tornado.png").exists());
        let variants = std::fs::read_to_string(folder.join("variants.csv")).unwrap();
        assert_eq!(variants.lines().skip(1).filter(|l| l.contains("failed: runaway")).count(), 5, "{variants}");
        // The step could not be checked on draws that all fail, and the manifest says so.
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(folder.join("manifest.json")).unwrap()).unwrap();
        assert_eq!(m["step_accuracy"]["within_tolerance"], false);
        assert!(m["step_accuracy"]["halving_change_k"].is_null());
    }
}

/// Two committed results folders copied into `dir` as `a` and `b`.
fn two_studies(dir: &Path) {
    for (from, to) in [("certification-hot-day", "a"), ("fluid-comparison", "b")] {
        let target = dir.join(to);
        std::fs::create_dir(&target).unwrap();
        for e in std::fs::read_dir(root().join("results").join(from)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), target.join(e.file_name())).unwrap();
        }
    }
}

/// `compare A B --out A --force` would replace study A with the
/// comparison; `--out` inside a results folder would be deleted silently
/// by a later `--force` on that study. Both are refused before any work.
#[test]
fn no_command_writes_over_its_inputs_or_inside_a_results_folder() {
    let dir = scratch();
    two_studies(dir.path());
    let manifest_a = std::fs::read(dir.path().join("a/manifest.json")).unwrap();
    for out in ["a", "b", "./a", "b/."] {
        let o = run_in(dir.path(), &["compare", "a", "b", "--out", out, "--force"]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "--out {out}: {err}");
        assert!(err.contains("is one of the folders this command reads"), "--out {out}: {err}");
    }
    assert_eq!(std::fs::read(dir.path().join("a/manifest.json")).unwrap(), manifest_a);
    let o = run_in(dir.path(), &["merge", "a", "--out", "a", "--force"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("is one of the folders this command reads"), "{}", stderr(&o));
    let case = root().join("sweeps/paper-fig6.toml").display().to_string();
    let sweep = root().join("sweeps/certification-hot-day.toml").display().to_string();
    for args in [
        vec!["simulate", case.as_str(), "--out", "a/inner"],
        vec!["run", sweep.as_str(), "--out", "a/deeper/inner", "-q"],
        vec!["compare", "a", "b", "--out", "b/cmp"],
    ] {
        let o = run_in(dir.path(), &args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("is inside the results folder") && err.contains("outside it"), "{args:?}: {err}");
    }
    assert!(!dir.path().join("a/inner").exists() && !dir.path().join("a/deeper").exists());
    // Beside the studies is fine.
    let o = run_in(dir.path(), &["compare", "a", "b", "--out", "cmp"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// A limit no input can reach is called unreached by every method (FORM
/// and importance sampling used to say "raise rare.budget" or "FORM did
/// not converge").
#[test]
fn an_unreachable_limit_is_unreached_for_every_method() {
    let dir = scratch();
    let text = on(
        "certification-hot-day.toml",
        "name = \"unreachable\"\n[limits]\npump_outlet = 400.0\n[rare]\nmethod = [\"subset\", \"importance\", \"form\", \"mc\"]\np0 = 0.1\nsamples = 500\nbudget = 20000\nmc_samples = 1000",
    );
    std::fs::write(dir.path().join("case.toml"), text).unwrap();
    let o = run_in(dir.path(), &["run", "case.toml", "--out", "out", "--backend", "cpu", "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(dir.path().join("out/rare_events.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let (m, st) =
        (header.iter().position(|h| *h == "method").unwrap(), header.iter().position(|h| *h == "status").unwrap());
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 4, "{csv}");
    for r in &rows {
        match r[m] {
            "mc" => assert_eq!(r[st], "ok", "{csv}"),
            _ => assert!(r[st].starts_with("unreached"), "{}: {}", r[m], r[st]),
        }
    }
}

/// Input files are regular files under 16 MiB, checked before they are
/// read: `/dev/zero` as a sweep file or a base used to be read until
/// memory ran out.
#[test]
fn input_files_are_regular_files_of_bounded_size() {
    let dir = scratch();
    for args in [vec!["run", "/dev/zero", "--out", "out"], vec!["simulate", "/dev/zero", "--out", "out"]] {
        let o = run_in(dir.path(), &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("not a regular file"), "{}", stderr(&o));
    }
    std::fs::write(dir.path().join("z.toml"), "base = \"/dev/zero\"\nname = \"z\"\n").unwrap();
    let o = run_in(dir.path(), &["run", "z.toml", "--out", "out"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("`base`") && stderr(&o).contains("not a regular file"), "{}", stderr(&o));
    let big = format!("# {}\n", "x".repeat(17 << 20));
    std::fs::write(dir.path().join("big.toml"), big).unwrap();
    for cmd in ["run", "simulate"] {
        let o = run_in(dir.path(), &[cmd, "big.toml", "--out", "out"]);
        assert_eq!(o.status.code(), Some(2), "{cmd}");
        assert!(stderr(&o).contains("larger than the 16 MiB"), "{cmd}: {}", stderr(&o));
    }
    assert!(!dir.path().join("out").exists());
}

/// A very thin oil (a valid viscosity law whose second point is just above
/// Walther's floor) used to make `simulate` halve its step for minutes:
/// the search for an accurate step is capped and says why it stopped.
#[test]
fn a_thin_oil_gets_an_answer_not_a_spin() {
    let dir = scratch();
    for (nu_2, needle) in [("0.31", "the step"), ("0.35", "no accurate step within")] {
        let text = on(
            "paper-fig6.toml",
            &format!("name = \"thin\"\n[parameters]\nT_nu1 = 40.0\nnu_1 = 14.0\nT_nu2 = 100.0\nnu_2 = {nu_2}\nT_ref = 50.0\nf_visc = 0.5"),
        );
        std::fs::write(dir.path().join("case.toml"), text).unwrap();
        let o = run_in(dir.path(), &["simulate", "case.toml", "--out", "out"]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "nu_2 = {nu_2}: {err}");
        assert!(err.contains("`simulation.dt_s`") && err.contains(needle), "nu_2 = {nu_2}: {err}");
        assert!(!dir.path().join("out").exists());
    }
}
