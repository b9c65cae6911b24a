//! Results folders that describe their study (issue 19): the manifest
//! records every input file of the study (the sweep file, its `base` chain,
//! the network file) with its text and hash, and the study as resolved;
//! `rerun`, `merge` and `compare` read the study from there, so a moved
//! folder, or a sweep file changed since, still gives the study that ran.

use crate::common::{root, run_in, scratch, stderr};
use std::path::Path;

/// Copy the folder `from` (flat) to `to`.
fn copy_folder(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

/// The committed folders, copied where there is no sweep file, rerun into
/// new folders with every data file byte-identical (`rerun` compares them
/// itself and exits 1 on a difference).
#[test]
fn committed_folders_rerun_from_the_folder_alone() {
    let dir = scratch();
    for folder in ["paper-fig6", "certification-hot-day", "electric-eha-hot-day", "rare-hot-day"] {
        copy_folder(&root().join("results").join(folder), &dir.path().join("moved").join(folder));
        let m = manifest(&dir.path().join("moved").join(folder));
        let inputs = m["inputs"].as_array().expect("inputs recorded");
        assert_eq!(inputs[0]["path"], m["sweep_file"], "{folder}: the sweep file comes first");
        assert!(inputs.iter().all(|f| f["sha256"].as_str().is_some_and(|h| h.len() == 64)), "{folder}");
        assert!(m["study"].as_str().is_some_and(|s| s.contains("[simulation]")), "{folder}");
        let o = run_in(dir.path(), &["rerun", &format!("moved/{folder}"), "--out", &format!("again/{folder}"), "-q"]);
        let err = stderr(&o);
        assert!(o.status.success(), "{folder}: {err}");
        assert!(err.contains("every data file is byte-identical"), "{folder}: {err}");
    }
    // The base chain of the hot-day study is recorded whole, the correlation with it.
    let m = manifest(&dir.path().join("moved/certification-hot-day"));
    let paths: Vec<&str> = m["inputs"].as_array().unwrap().iter().map(|f| f["path"].as_str().unwrap()).collect();
    assert_eq!(paths, ["sweeps/certification-hot-day.toml", "sweeps/mission-profile.toml", "sweeps/paper-fig6.toml"]);
    assert_eq!(m["correlations"], serde_json::json!([{ "a": "k_fwp", "b": "k_fwc", "rank": 0.5 }]));
}

/// A folder of an older eha-sweep (no recorded inputs) and an edited
/// manifest are refused with a clear message naming the field.
#[test]
fn a_folder_without_its_inputs_is_refused_clearly() {
    let dir = scratch();
    let old = dir.path().join("old");
    copy_folder(&root().join("results/paper-fig6"), &old);
    let mut m = manifest(&old);
    let text = m["inputs"][0]["text"].as_str().unwrap().replace("t_end_s = 5400.0", "t_end_s = 60.0");
    m["inputs"][0]["text"] = serde_json::Value::String(text);
    std::fs::write(old.join("manifest.json"), serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let o = run_in(dir.path(), &["rerun", "old", "--out", "new"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("`inputs`") && stderr(&o).contains("does not match its recorded sha256"),
        "{}",
        stderr(&o)
    );
    m.as_object_mut().unwrap().remove("inputs");
    std::fs::write(old.join("manifest.json"), serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let o = run_in(dir.path(), &["rerun", "old", "--out", "new"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`inputs`: missing") && stderr(&o).contains("older eha-sweep"), "{}", stderr(&o));
    assert!(!dir.path().join("new").exists());
    let o = run_in(dir.path(), &["rerun", "old", "--out", "old/inner"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

/// Shards moved away from their sweep files, whose sweep file then
/// changes, merge into the study that ran: the files of one whole run.
#[test]
fn moved_shards_merge_from_their_own_manifests() {
    let dir = scratch();
    let work = dir.path().join("work");
    std::fs::create_dir(&work).unwrap();
    let sweep = format!(
        "name = \"small\"\nbase = {:?}\n[sweep]\nsamples = 40\n",
        root().join("sweeps/certification-hot-day.toml").display().to_string()
    );
    std::fs::write(work.join("small.toml"), &sweep).unwrap();
    for args in [
        vec!["run", "small.toml", "--out", "whole", "--backend", "cpu", "-q"],
        vec!["run", "small.toml", "--out", "s1", "--shard", "1/2", "--backend", "cpu", "-q"],
        vec!["run", "small.toml", "--out", "s2", "--shard", "2/2", "--backend", "cpu", "-q"],
    ] {
        let o = run_in(&work, &args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    }
    // The sweep file changes after the run; the shards move elsewhere.
    std::fs::write(work.join("small.toml"), sweep.replace("samples = 40", "samples = 80")).unwrap();
    let moved = dir.path().join("elsewhere");
    for s in ["s1", "s2"] {
        copy_folder(&work.join(s), &moved.join(s));
    }
    let o = run_in(&moved, &["merge", "s1", "s2", "--out", "merged"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["variants.csv", "summary.csv", "exceedance.csv", "bands.csv"] {
        assert_eq!(
            std::fs::read(moved.join("merged").join(f)).unwrap(),
            std::fs::read(work.join("whole").join(f)).unwrap(),
            "{f}"
        );
    }
    // A shard is rerun as that shard.
    let o = run_in(&moved, &["rerun", "s2", "--out", "s2-again", "-q"]);
    assert!(o.status.success() && stderr(&o).contains("byte-identical"), "{}", stderr(&o));
}

/// The manifest's `files` are the files the folder holds, no more: a
/// study with nothing uncertain draws no tornado and lists none, a shard
/// lists its rows, bands and manifest.
#[test]
fn the_manifest_lists_exactly_the_files_written() {
    let dir = scratch();
    let listed_and_present = |out: &Path| {
        let m = manifest(out);
        let mut listed: Vec<String> =
            m["files"].as_array().unwrap().iter().map(|f| f.as_str().unwrap().to_string()).collect();
        assert_eq!(listed.last().map(String::as_str), Some("manifest.json"), "the manifest comes last");
        let mut present: Vec<String> =
            std::fs::read_dir(out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        listed.sort();
        present.sort();
        assert_eq!(listed, present, "{}", out.display());
        listed
    };
    let nominal = dir.path().join("nominal");
    let o =
        run_in(&root(), &["run", "sweeps/paper-fig6.toml", "--samples", "3", "--out", nominal.to_str().unwrap(), "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let files = listed_and_present(&nominal);
    assert!(!files.iter().any(|f| f.starts_with("tornado")), "no uncertain input, no tornado: {files:?}");
    let shard = dir.path().join("shard");
    let o = run_in(
        &root(),
        &[
            "run",
            "sweeps/certification-hot-day.toml",
            "--samples",
            "40",
            "--shard",
            "1/2",
            "--out",
            shard.to_str().unwrap(),
            "-q",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(listed_and_present(&shard), ["bands.bin", "manifest.json", "variants.csv"]);
}
