//! `run` and `merge` from the command line: determinism across threads and
//! shards, the files and their columns, failed variants, bad input.

use crate::common::{root, run_in, scratch, stderr};
use std::path::Path;

fn fixture(name: &str) -> String {
    root().join("tests/fixtures").join(name).display().to_string()
}

fn run_ok(dir: &Path, args: &[&str]) -> String {
    let o = run_in(dir, args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Files whose bytes must not depend on threads or shards.
const DATA: &[&str] = &[
    "variants.csv",
    "summary.csv",
    "exceedance.csv",
    "sensitivity.csv",
    "bands.csv",
    "bands.svg",
    "peaks_histogram.svg",
    "tornado.svg",
];

fn same_files(a: &Path, b: &Path) {
    for f in DATA {
        let x = std::fs::read(a.join(f)).unwrap_or_else(|_| panic!("{f} missing in {}", a.display()));
        let y = std::fs::read(b.join(f)).unwrap_or_else(|_| panic!("{f} missing in {}", b.display()));
        assert!(x == y, "{f} differs between {} and {}", a.display(), b.display());
    }
}

#[test]
fn one_and_two_threads_give_identical_files() {
    let dir = scratch();
    let sweep = fixture("small-sweep.toml");
    run_ok(dir.path(), &["run", &sweep, "--out", "t1", "--threads", "1", "-q"]);
    run_ok(dir.path(), &["run", &sweep, "--out", "t2", "--threads", "2", "-q"]);
    same_files(&dir.path().join("t1"), &dir.path().join("t2"));
}

#[test]
fn sharded_then_merged_equals_unsharded() {
    let dir = scratch();
    let sweep = fixture("small-sweep.toml");
    run_ok(dir.path(), &["run", &sweep, "--out", "whole", "-q"]);
    for k in 1..=3 {
        let shard = format!("{k}/3");
        let out = format!("s{k}");
        run_ok(dir.path(), &["run", &sweep, "--shard", &shard, "--out", &out, "-q"]);
        assert!(dir.path().join(&out).join("bands.bin").exists());
    }
    // Shards in any order on the command line.
    run_ok(dir.path(), &["merge", "s3", "s1", "s2", "--out", "merged"]);
    same_files(&dir.path().join("whole"), &dir.path().join("merged"));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("merged/manifest.json")).unwrap()).unwrap();
    assert_eq!(m["command"], "merge");
    assert_eq!(m["partial"], false);
}

/// A base case edited after the shards ran does not change what they
/// merge into (merge reads the study from their manifests, issue 19); a
/// shard run after the edit beside one from before is refused, naming the
/// field where the studies differ.
#[test]
fn merge_reads_the_study_from_the_shards_and_refuses_a_mix() {
    let dir = scratch();
    let base = dir.path().join("base.toml");
    let small = root().join("tests/fixtures/small-sweep.toml");
    let base_text = |t0: f64| format!("base = {:?}\n\n[parameters]\nT_0 = {t0:?}\n", small.display().to_string());
    std::fs::write(&base, base_text(20.0)).unwrap();
    std::fs::write(dir.path().join("sweep.toml"), "name = \"edited\"\nbase = \"base.toml\"\n").unwrap();
    run_ok(dir.path(), &["run", "sweep.toml", "--out", "whole", "-q"]);
    run_ok(dir.path(), &["run", "sweep.toml", "--shard", "1/2", "--out", "s1", "-q"]);
    run_ok(dir.path(), &["run", "sweep.toml", "--shard", "2/2", "--out", "s2", "-q"]);
    std::fs::write(&base, base_text(25.0)).unwrap();
    run_ok(dir.path(), &["merge", "s1", "s2", "--out", "m"]);
    same_files(&dir.path().join("whole"), &dir.path().join("m"));
    run_ok(dir.path(), &["run", "sweep.toml", "--shard", "2/2", "--out", "s2-after", "-q"]);
    let o = run_in(dir.path(), &["merge", "s1", "s2-after", "--out", "mixed"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`study`") && stderr(&o).contains("different sweeps"), "{}", stderr(&o));
    assert!(!dir.path().join("mixed").exists());
}

#[test]
fn a_merge_names_every_backend_its_shards_ran_on() {
    let dir = scratch();
    let sweep = fixture("small-sweep.toml");
    for k in 1..=2 {
        run_ok(dir.path(), &["run", &sweep, "--shard", &format!("{k}/2"), "--out", &format!("s{k}"), "-q"]);
    }
    // As if the second shard had run on a GPU.
    let path = dir.path().join("s2/manifest.json");
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["backend"] = "gpu".into();
    m["adapter"] = "a GPU adapter".into();
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    run_ok(dir.path(), &["merge", "s1", "s2", "--out", "m"]);
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("m/manifest.json")).unwrap()).unwrap();
    assert_eq!(m["backend"], "cpu+gpu");
    let adapter = m["adapter"].as_str().unwrap();
    assert!(adapter.contains("rayon") && adapter.contains("a GPU adapter"), "{adapter}");
}

#[test]
fn merge_refuses_an_incomplete_set() {
    let dir = scratch();
    let sweep = fixture("small-sweep.toml");
    run_ok(dir.path(), &["run", &sweep, "--shard", "1/2", "--out", "a", "-q"]);
    let o = run_in(dir.path(), &["merge", "a", "--out", "m"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("1..=2"), "{}", stderr(&o));
    assert!(!dir.path().join("m").exists());
}

#[test]
fn files_columns_and_statistics_agree() {
    let dir = scratch();
    let sweep = fixture("small-sweep.toml");
    let stdout = run_ok(dir.path(), &["run", &sweep, "--out", "r", "-q"]);
    assert!(stdout.contains("P(exceed)"), "no summary table: {stdout}");
    let r = dir.path().join("r");
    let variants = std::fs::read_to_string(r.join("variants.csv")).unwrap();
    let header = variants.lines().next().unwrap();
    // MODEL.md order of the sampled parameters, then per node peak, time, final.
    assert!(
        header.starts_with(
            "variant,V_acc,eta_v,eta_hm,k_wca,T_a,peak_pump_inlet_c,t_peak_pump_inlet_s,final_pump_inlet_c,"
        ),
        "{header}"
    );
    assert!(header.ends_with("t_cross_pump_outlet_s,t_cross_cylinder_shell_s,status"));
    assert_eq!(variants.lines().count(), 68);
    // Exceedance counts equal the rows above the limit.
    let cols: Vec<&str> = header.split(',').collect();
    let col = cols.iter().position(|c| *c == "peak_pump_outlet_c").unwrap();
    let above =
        variants.lines().skip(1).filter(|l| l.split(',').nth(col).unwrap().parse::<f64>().unwrap() > 95.0).count();
    let ex = std::fs::read_to_string(r.join("exceedance.csv")).unwrap();
    let row = ex.lines().find(|l| l.starts_with("pump_outlet,")).unwrap();
    assert_eq!(row.split(',').nth(3).unwrap(), above.to_string(), "{ex}");
    // Summary has the named columns.
    let summary = std::fs::read_to_string(r.join("summary.csv")).unwrap();
    assert!(summary.starts_with("node,n,mean,std,min,p1,p5,p50,p95,p99,p99_9,max,"));
    for f in ["report.html", "bands.png", "peaks_histogram.png", "tornado.png", "manifest.json"] {
        assert!(r.join(f).metadata().unwrap().len() > 1000, "{f}");
    }
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["backend"], "cpu");
    assert_eq!(m["samples"], 67);
    assert_eq!(m["method"], "lhs");
    assert!(m["variant_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(m["parameters"]["c_p"], 1674.8);
    let html = std::fs::read_to_string(r.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("<h2>Verdict</h2>") && html.contains("P(exceed)"));
}

#[test]
fn saltelli_design_writes_sobol_indices() {
    let dir = scratch();
    run_ok(dir.path(), &["run", &fixture("saltelli-sweep.toml"), "--out", "s", "-q"]);
    let v = std::fs::read_to_string(dir.path().join("s/variants.csv")).unwrap();
    assert_eq!(v.lines().count(), 1 + 32 * (5 + 2));
    let sens = std::fs::read_to_string(dir.path().join("s/sensitivity.csv")).unwrap();
    let row = sens.lines().find(|l| l.starts_with("eta_hm,pump_outlet,")).unwrap();
    let total: f64 = row.split(',').nth(7).unwrap().parse().unwrap();
    assert!(total > 0.0 && total < 1.5, "{row}");
}

/// Shapley effects honour `[[correlation]]` (issue 13; the sums-to-one
/// and inside-its-interval checks this test had are identities of the
/// estimators, issue 20): correlating `eta_v` with the dominant `eta_hm`
/// (rank 0.4) moves variance share from `eta_hm` to `eta_v`, by either
/// estimator, beyond both intervals (on the small sweep, 400 runs: `eta_v`
/// about 0.30 correlated against 0.17 to 0.20 independent).
#[test]
fn shapley_effects_honour_the_correlation_issue_13() {
    let dir = scratch();
    let base = std::fs::read_to_string(fixture("small-sweep.toml")).unwrap().replace(
        "base = \"../../sweeps/paper-fig6.toml\"",
        &format!("base = {:?}", root().join("sweeps/paper-fig6.toml").display().to_string()),
    );
    let (a, b) = (base.find("[[correlation]]").unwrap(), base.find("[limits]").unwrap());
    let independent = format!("{}{}", &base[..a], &base[b..]);
    // (effect, ci_lo, ci_hi) of `input` at the pump outlet.
    let effect = |folder: &str, input: &str| -> (f64, f64, f64) {
        let sens = std::fs::read_to_string(dir.path().join(folder).join("sensitivity.csv")).unwrap();
        let l = sens.lines().find(|l| l.starts_with(&format!("{input},pump_outlet,"))).unwrap();
        let c: Vec<f64> = l.split(',').skip(10).map(|v| v.parse().unwrap()).collect();
        (c[0], c[1], c[2])
    };
    for key in ["shapley = true", "shapley = \"permutation\"\nshapley_permutations = 1500"] {
        for (name, text) in [("corr", &base), ("indep", &independent)] {
            let text = text
                .replace("samples = 67", "samples = 400")
                .replace("band_interval_s = 10", &format!("band_interval_s = 10\n{key}"));
            std::fs::write(dir.path().join(format!("{name}.toml")), text).unwrap();
            let _ = std::fs::remove_dir_all(dir.path().join(name));
            run_ok(dir.path(), &["run", &format!("{name}.toml"), "--out", name, "-q", "--backend", "cpu"]);
        }
        let (vc, vi) = (effect("corr", "eta_v"), effect("indep", "eta_v"));
        let (hc, hi) = (effect("corr", "eta_hm"), effect("indep", "eta_hm"));
        assert!(vc.1 > vi.2, "{key}: eta_v correlated {vc:?} should lie above independent {vi:?}");
        assert!(hc.0 < hi.0, "{key}: eta_hm correlated {hc:?} should fall below independent {hi:?}");
        let html = std::fs::read_to_string(dir.path().join("corr/report.html")).unwrap();
        assert!(html.contains("Shapley effects (Owen 2014)") && html.contains("correlated"));
    }
}

/// `shapley = "permutation"` runs its own design through the engine: the
/// columns are filled, each effect inside its interval, the report says
/// which estimator, and the largest input is the given-data estimator's
/// too. (The estimator's accuracy is tested against exact values in
/// `stats::shapley_perm`.)
#[test]
fn permutation_shapley_effects_run_through_the_engine_issue_19() {
    let dir = scratch();
    let base = std::fs::read_to_string(fixture("small-sweep.toml")).unwrap().replace(
        "base = \"../../sweeps/paper-fig6.toml\"",
        &format!("base = {:?}", root().join("sweeps/paper-fig6.toml").display().to_string()),
    );
    let mut top = Vec::new();
    for (name, key) in
        [("perm", "shapley = \"permutation\"\nshapley_permutations = 1500"), ("given", "shapley = \"given-data\"")]
    {
        let text = base
            .replace("samples = 67", "samples = 400")
            .replace("band_interval_s = 10", &format!("band_interval_s = 10\n{key}"));
        std::fs::write(dir.path().join(format!("{name}.toml")), text).unwrap();
        let o = run_in(dir.path(), &["run", &format!("{name}.toml"), "--out", name, "--backend", "cpu", "-q"]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let sens = std::fs::read_to_string(dir.path().join(name).join("sensitivity.csv")).unwrap();
        let mut best = (String::new(), f64::NEG_INFINITY);
        for l in sens.lines().skip(1).filter(|l| l.split(',').nth(1) == Some("pump_outlet")) {
            let c: Vec<f64> = l.split(',').skip(10).map(|v| v.parse().unwrap()).collect();
            assert!(c[1] <= c[0] && c[0] <= c[2] && c[2] - c[1] < 0.2, "{name}: {l}");
            if c[0] > best.1 {
                best = (l.split(',').next().unwrap().to_string(), c[0]);
            }
        }
        top.push(best.0);
        if name == "perm" {
            assert!(stderr(&o).contains("shapley: 1500 permutations, 18000 runs"), "{}", stderr(&o));
            let html = std::fs::read_to_string(dir.path().join("perm/report.html")).unwrap();
            assert!(html.contains("random permutations"), "the report names the estimator");
        }
    }
    assert_eq!(top[0], top[1], "the largest effect at the pump outlet");
}

/// The Saltelli fixture with 256 base samples and a convergence target.
fn converging(dir: &std::path::Path, target: &str) -> std::process::Output {
    let text = std::fs::read_to_string(fixture("saltelli-sweep.toml"))
        .unwrap()
        .replace("base = \"small-sweep.toml\"", &format!("base = {:?}", fixture("small-sweep.toml")))
        .replace("samples = 32", &format!("samples = 256\nconvergence_target = {target}"));
    std::fs::write(dir.join("c.toml"), text).unwrap();
    run_in(dir, &["run", "c.toml", "--out", "c", "--force"])
}

#[test]
fn a_convergence_target_stops_the_saltelli_sweep_at_a_power_of_two_issue_13() {
    let dir = scratch();
    // A loose target: met at the first stage, 32 base samples.
    let o = converging(dir.path(), "0.9");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("below 0.9 at 32 of 256 base samples"), "{}", stderr(&o));
    let v = std::fs::read_to_string(dir.path().join("c/variants.csv")).unwrap();
    assert_eq!(v.lines().count(), 1 + 32 * (5 + 2));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("c/manifest.json")).unwrap()).unwrap();
    assert_eq!(m["samples"], 32);
    // The stopped sweep is the sweep of that sample count.
    run_ok(dir.path(), &["run", &fixture("saltelli-sweep.toml"), "--out", "s", "-q"]);
    let plain = std::fs::read_to_string(dir.path().join("s/sensitivity.csv")).unwrap();
    assert_eq!(std::fs::read_to_string(dir.path().join("c/sensitivity.csv")).unwrap(), plain);
    // A target out of reach: every stage tried, all 256 run.
    let o = converging(dir.path(), "0.000001");
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    for n in [32, 64, 128] {
        assert!(err.contains(&format!("convergence: {n} base samples")), "{err}");
    }
    assert!(err.contains("not below 0.000001 before 256"), "{err}");
    let v = std::fs::read_to_string(dir.path().join("c/variants.csv")).unwrap();
    assert_eq!(v.lines().count(), 1 + 256 * (5 + 2));
    // Stages need the whole sweep.
    let o = run_in(dir.path(), &["run", "c.toml", "--out", "d", "--shard", "1/2", "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--shard") && stderr(&o).contains("convergence_target"), "{}", stderr(&o));
}

#[test]
fn time_resolved_indices_are_the_same_from_shards_and_show_the_convergence_issue_13() {
    let dir = scratch();
    let text = std::fs::read_to_string(fixture("saltelli-sweep.toml"))
        .unwrap()
        .replace("base = \"small-sweep.toml\"", &format!("base = {:?}", fixture("small-sweep.toml")))
        .replace("samples = 32", "samples = 64\ntime_resolved = true");
    std::fs::write(dir.path().join("t.toml"), text).unwrap();
    run_ok(dir.path(), &["run", "t.toml", "--out", "w", "-q"]);
    let whole = std::fs::read_to_string(dir.path().join("w/sensitivity_time.csv")).unwrap();
    let mut lines = whole.lines();
    assert_eq!(
        lines.next().unwrap(),
        "time_s,node,parameter,sobol_first,sobol_first_ci_lo,sobol_first_ci_hi,sobol_total,sobol_total_ci_lo,\
         sobol_total_ci_hi,spearman,spearman_ci_lo,spearman_ci_hi,prcc,prcc_ci_lo,prcc_ci_hi"
    );
    // 61 band times (10 min every 10 s) x the model's nodes x 5 parameters.
    let nodes = eha_sweep::input::network::builtin("eha").unwrap().nodes.len();
    assert_eq!(lines.clone().count(), 61 * nodes * 5);
    let late: Vec<Vec<f64>> = lines
        .filter(|l| l.starts_with("600.000,pump_outlet,"))
        .map(|l| l.split(',').skip(3).map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(late.len(), 5);
    let totals: Vec<f64> = late.iter().map(|r| r[3]).collect();
    assert!(totals.iter().all(|v| v.is_finite()) && totals.iter().sum::<f64>() > 0.5, "{totals:?}");
    // On this 10-minute heating every variant's pump-outlet peak is its
    // temperature at 600 s, so the streaming indices at the last band time
    // must agree with the peak's in sensitivity.csv, estimated from the
    // whole sample (issue 20: this replaces an "inside its interval" check,
    // an identity of symmetric intervals).
    let variants = csv_rows(&dir.path().join("w/variants.csv"));
    assert!(variants.iter().all(|r| r["t_peak_pump_outlet_s"] == "600.000"), "the peak is not at the end");
    let peak = csv_rows(&dir.path().join("w/sensitivity.csv"));
    let params: Vec<String> = whole
        .lines()
        .filter(|l| l.starts_with("600.000,pump_outlet,"))
        .map(|l| l.split(',').nth(2).unwrap().to_string())
        .collect();
    for (r, p) in late.iter().zip(&params) {
        let row = peak.iter().find(|x| x["parameter"] == *p && x["node"] == "pump_outlet").unwrap();
        for (m, col) in [(0, "sobol_first"), (1, "sobol_total"), (2, "spearman")] {
            let want: f64 = row[col].parse().unwrap();
            assert!((r[3 * m] - want).abs() < 2e-3, "{p} {col}: {} over time, {want} of the peak", r[3 * m]);
        }
    }
    for f in ["sensitivity_time.png", "sensitivity_time.svg", "convergence.png", "convergence.svg"] {
        assert!(dir.path().join("w").join(f).exists(), "{f}");
    }
    let html = std::fs::read_to_string(dir.path().join("w/report.html")).unwrap();
    assert!(html.contains("Sensitivity over time") && html.contains("Convergence of the Sobol indices"));
    for k in ["1/2", "2/2"] {
        run_ok(dir.path(), &["run", "t.toml", "--out", &format!("s{}", &k[..1]), "--shard", k, "-q"]);
    }
    run_ok(dir.path(), &["merge", "s1", "s2", "--out", "m"]);
    assert_eq!(std::fs::read_to_string(dir.path().join("m/sensitivity_time.csv")).unwrap(), whole);
    // A Saltelli design's comparison pairs its A and B runs only.
    run_ok(dir.path(), &["compare", "w", "m", "--out", "c"]);
    let c = std::fs::read_to_string(dir.path().join("c/compare.csv")).unwrap();
    let pairs: usize = c.lines().nth(1).unwrap().split(',').nth(1).unwrap().parse().unwrap();
    assert_eq!(pairs, 2 * 64);
}

#[test]
fn unstable_variants_are_marked_and_excluded() {
    let dir = scratch();
    // A user step just under the nominal bound; a wider speed range makes
    // some variants unstable at it.
    let text = std::fs::read_to_string(fixture("small-sweep.toml"))
        .unwrap()
        .replace("output_interval_s = 10.0", "output_interval_s = 10.0\ndt_s = 0.45")
        + "\n";
    let text = text.replace("[uncertain]\n", "[uncertain]\nomega = { dist = \"uniform\", min = 12.0, max = 20.0 }\n");
    let text = text.replace(
        "base = \"../../sweeps/paper-fig6.toml\"",
        &format!("base = {:?}", root().join("sweeps/paper-fig6.toml").display().to_string()),
    );
    std::fs::write(dir.path().join("u.toml"), text).unwrap();
    let o = run_in(dir.path(), &["run", "u.toml", "--out", "u", "-q"]);
    // More than max_failed_fraction (1 %) failed: exit 1, results written.
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("max_failed_fraction"), "{}", stderr(&o));
    let v = std::fs::read_to_string(dir.path().join("u/variants.csv")).unwrap();
    let failed = v.lines().filter(|l| l.contains("failed: unstable step")).count();
    assert!(failed > 0 && failed < 67, "{failed}");
    let summary = std::fs::read_to_string(dir.path().join("u/summary.csv")).unwrap();
    let n: usize = summary.lines().nth(1).unwrap().split(',').nth(1).unwrap().parse().unwrap();
    assert_eq!(n, 67 - failed);
    // compare pairs only the variants that succeeded in both, and says how
    // many it left out.
    let out = run_ok(dir.path(), &["compare", "u", "u", "--out", "c"]);
    assert!(out.contains(&format!("{failed} pairs left out")), "{out}");
    let c = std::fs::read_to_string(dir.path().join("c/compare.csv")).unwrap();
    let pairs: usize = c.lines().nth(1).unwrap().split(',').nth(1).unwrap().parse().unwrap();
    assert_eq!(pairs, 67 - failed);
}

/// `run` with a sweep file edited by `f`: exit 2, a line naming `needle`,
/// no panic, no results folder.
fn assert_bad_sweep(edit: impl Fn(String) -> String, needle: &str) {
    let dir = scratch();
    let text = std::fs::read_to_string(fixture("small-sweep.toml")).unwrap();
    let text = text.replace(
        "base = \"../../sweeps/paper-fig6.toml\"",
        &format!("base = {:?}", root().join("sweeps/paper-fig6.toml").display().to_string()),
    );
    std::fs::write(dir.path().join("bad.toml"), edit(text)).unwrap();
    let o = run_in(dir.path(), &["run", "bad.toml", "--out", "out", "-q"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{needle}: {err}");
    assert!(err.contains(needle), "{needle}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(!dir.path().join("out").exists());
    let left = std::fs::read_dir(dir.path()).unwrap().count();
    assert_eq!(left, 1, "a staging folder was left behind");
}

#[test]
fn bad_sweep_unknown_parameter_suggests() {
    assert_bad_sweep(|t| t.replace("k_wca = {", "k_wcb = {"), "did you mean `k_wca`");
}

#[test]
fn bad_sweep_min_not_below_max() {
    assert_bad_sweep(|t| t.replace("min = 0.88, max = 0.96", "min = 0.96, max = 0.88"), "uncertain.eta_v.min");
}

#[test]
fn bad_sweep_negative_std() {
    assert_bad_sweep(|t| t.replace("std = 3.0", "std = -3.0"), "uncertain.T_a.std");
}

#[test]
fn bad_sweep_zero_samples() {
    assert_bad_sweep(|t| t.replace("samples = 67", "samples = 0"), "sweep.samples");
}

#[test]
fn bad_sweep_limit_for_unknown_node() {
    assert_bad_sweep(|t| t.replace("cylinder_shell = 80.0", "cylinder_shel = 80.0"), "did you mean `cylinder_shell`");
}

#[test]
fn bad_sweep_draw_outside_the_physical_range() {
    assert_bad_sweep(
        |t| {
            t.replace(
                "eta_hm = { dist = \"truncnormal\", mean = 0.9, std = 0.02, min = 0.85, max = 0.95 }",
                "eta_hm = { dist = \"normal\", mean = 0.97, std = 0.02 }",
            )
        },
        "uncertain.eta_hm",
    );
}

#[test]
fn bad_sweep_truncation_outside_the_range() {
    assert_bad_sweep(|t| t.replace("min = 0.85, max = 0.95", "min = 0.85, max = 1.05"), "leaves the range of eta_hm");
}

#[test]
fn bad_sweep_unknown_method() {
    assert_bad_sweep(|t| t.replace("method = \"lhs\"", "method = \"lhc\""), "did you mean \"lhs\"");
}

#[test]
fn bad_sweep_inconsistent_correlation() {
    assert_bad_sweep(|t| t.replace("a = \"eta_v\"", "a = \"eta_w\""), "did you mean `eta_v`");
}

/// The small sweep with only `k_wca` uncertain.
fn one_input(t: String) -> String {
    let a = t.find("eta_v = {").unwrap();
    let b = t.find("[limits]").unwrap();
    format!("{}{}", &t[..a], &t[b..])
}

#[test]
fn bad_sweep_shapley_with_one_input_issue_13() {
    assert_bad_sweep(
        |t| one_input(t).replace("band_interval_s = 10", "band_interval_s = 10\nshapley = true"),
        "sweep.shapley",
    );
    assert_bad_sweep(|t| t.replace("band_interval_s = 10", "band_interval_s = 10\nshapley = 1"), "sweep.shapley");
    assert_bad_sweep(
        |t| t.replace("band_interval_s = 10", "band_interval_s = 10\nshapley = \"exact\""),
        "sweep.shapley",
    );
    assert_bad_sweep(
        |t| t.replace("band_interval_s = 10", "band_interval_s = 10\nshapley = true\nshapley_permutations = 100"),
        "sweep.shapley_permutations",
    );
    assert_bad_sweep(
        |t| {
            t.replace(
                "band_interval_s = 10",
                "band_interval_s = 10\nshapley = \"permutation\"\nshapley_permutations = 1",
            )
        },
        "sweep.shapley_permutations",
    );
}

#[test]
fn bad_sweep_convergence_target_outside_the_unit_interval_issue_13() {
    let saltelli = |t: String, target: &str| {
        t.replace("method = \"lhs\"", &format!("method = \"saltelli\"\nconvergence_target = {target}"))
            .replace("[[correlation]]\na = \"eta_v\"\nb = \"eta_hm\"\nrank = 0.4\n", "")
    };
    for target in ["0.0", "1.0", "-0.1", "1.5", "\"small\""] {
        assert_bad_sweep(|t| saltelli(t, target), "sweep.convergence_target");
    }
    // A target needs the total indices of the Saltelli design.
    assert_bad_sweep(
        |t| t.replace("band_interval_s = 10", "band_interval_s = 10\nconvergence_target = 0.05"),
        "sweep.convergence_target",
    );
}

#[test]
fn bad_flags() {
    let dir = scratch();
    let sweep = fixture("small-sweep.toml");
    for (args, needle) in [
        (vec!["--shard", "3/2"], "--shard"),
        (vec!["--shard", "1/0"], "--shard"),
        (vec!["--samples", "0"], "--samples"),
        (vec!["--threads", "0"], "--threads"),
        (vec!["--samples=-5"], "--samples"),
        (vec!["--backend", "tpu"], "--backend"),
    ] {
        let mut a = vec!["run", sweep.as_str(), "--out", "out", "-q"];
        a.extend(args.iter().copied());
        let o = run_in(dir.path(), &a);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"));
        assert!(!dir.path().join("out").exists());
    }
}

#[test]
fn a_case_without_sweep_sections_is_a_sweep_of_nominal_variants() {
    let dir = scratch();
    let case = root().join("sweeps/paper-fig6.toml");
    run_ok(dir.path(), &["run", case.to_str().unwrap(), "--samples", "3", "--out", "n", "-q"]);
    let v = std::fs::read_to_string(dir.path().join("n/variants.csv")).unwrap();
    let rows: Vec<&str> = v.lines().skip(1).collect();
    assert_eq!(rows.len(), 3);
    // Identical variants apart from the index.
    let strip = |r: &str| r.split_once(',').unwrap().1.to_string();
    assert_eq!(strip(rows[0]), strip(rows[2]));
}

#[test]
fn slurm_and_kubernetes_scripts_run_shards_that_merge() {
    let dir = scratch();
    let sweep = fixture("small-sweep.toml");
    run_ok(dir.path(), &["run", &sweep, "--out", "whole", "-q"]);
    let bin = env!("CARGO_BIN_EXE_eha-sweep");
    for k in 1..=2 {
        let o = std::process::Command::new("bash")
            .arg(root().join("scripts/slurm-array.sh"))
            .args([&sweep, "slurm"])
            .current_dir(dir.path())
            .env("SLURM_ARRAY_TASK_ID", k.to_string())
            .env("SLURM_SUBMIT_DIR", dir.path())
            .env("SLURM_ARRAY_TASK_COUNT", "2")
            .env("EHA_SWEEP", bin)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let o = std::process::Command::new("sh")
            .arg(root().join("scripts/k8s-shard.sh"))
            .args([&sweep, "k8s"])
            .current_dir(dir.path())
            .env("JOB_COMPLETION_INDEX", (k - 1).to_string())
            .env("SHARDS", "2")
            .env("EHA_SWEEP", bin)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
    run_ok(dir.path(), &["merge", "slurm.shard-1-of-2", "slurm.shard-2-of-2", "--out", "m1"]);
    run_ok(dir.path(), &["merge", "k8s.shard-1-of-2", "k8s.shard-2-of-2", "--out", "m2"]);
    same_files(&dir.path().join("whole"), &dir.path().join("m1"));
    same_files(&dir.path().join("whole"), &dir.path().join("m2"));
}

/// `model = "conventional"`: the four-node pump through the same sampling,
/// backends, statistics, bands and report, with its own node ids only.
#[test]
fn a_conventional_pump_sweep_has_its_own_nodes_only() {
    let dir = scratch();
    let sweep = root().join("sweeps/conventional-pump.toml");
    let s = sweep.to_str().unwrap();
    run_ok(dir.path(), &["run", s, "--out", "conv", "--samples", "60", "-q", "--backend", "cpu"]);
    let out = dir.path().join("conv");
    let header = std::fs::read_to_string(out.join("variants.csv")).unwrap().lines().next().unwrap().to_string();
    let node_cols: Vec<&str> = header.split(',').filter(|c| c.starts_with("peak_")).collect();
    assert_eq!(node_cols, ["peak_inlet_c", "peak_outlet_c", "peak_leakage_c", "peak_shell_c"]);
    for eha in crate::common::paper().model.nodes() {
        assert!(!header.contains(eha), "an EHA node in {header}");
    }
    assert!(header.ends_with("t_cross_leakage_s,t_cross_shell_s,status"), "{header}");
    let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let nodes: Vec<&str> = summary.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(nodes, ["inlet", "outlet", "leakage", "shell"]);
    let bands = std::fs::read_to_string(out.join("bands.csv")).unwrap();
    assert_eq!(bands.lines().next().unwrap().split(',').count(), 1 + 3 * 4);
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["model"], "conventional");
    assert!(std::fs::read_to_string(out.join("report.html")).unwrap().contains("conventional (4 nodes)"));
    // The reference backend agrees with the throughput kernel (no GPU needed).
    let v = {
        let (case, spec) = eha_sweep::jobs::sweep::load_sweep(
            &sweep,
            &eha_sweep::jobs::sweep::Overrides { samples: Some(16), ..Default::default() },
        )
        .unwrap();
        let plan = eha_sweep::engine::plan::Plan::new(case, spec, eha_sweep::engine::plan::Shard::WHOLE).unwrap();
        eha_sweep::jobs::sweep::verify(
            &plan,
            &eha_sweep::engine::reference::ReferenceBackend,
            &eha_sweep::engine::cpu::CpuBackend::default(),
        )
        .unwrap()
    };
    assert_eq!(v.mismatched, 0);
    assert_eq!(v.columns.iter().filter(|c| c.checked).count(), 2 * 4);
    for c in v.columns.iter().filter(|c| c.checked) {
        assert!(c.max_abs < 1e-3, "{}: {}", c.column, c.max_abs);
    }
    // `simulate` of the same file writes the conventional node columns.
    run_ok(dir.path(), &["simulate", s, "--out", "sim"]);
    let ts = std::fs::read_to_string(dir.path().join("sim/timeseries.csv")).unwrap();
    assert_eq!(ts.lines().next().unwrap(), "time_s,inlet_c,outlet_c,leakage_c,shell_c");
    assert!(!dir.path().join("sim/conventional_timeseries.csv").exists());
}

#[test]
fn a_limit_on_a_node_of_the_other_model_is_refused() {
    let dir = scratch();
    let text = std::fs::read_to_string(root().join("sweeps/conventional-pump.toml")).unwrap();
    let bad = text.replace("leakage = 52.0", "pump_outlet = 52.0");
    let path = dir.path().join("conventional-pump.toml");
    std::fs::write(&path, bad).unwrap();
    std::fs::copy(root().join("sweeps/paper-fig6.toml"), dir.path().join("paper-fig6.toml")).unwrap();
    let o = run_in(dir.path(), &["run", path.to_str().unwrap(), "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("limits.pump_outlet"), "{}", stderr(&o));
    let bad_model = text.replace("model = \"conventional\"", "model = \"conventinal\"");
    std::fs::write(&path, bad_model).unwrap();
    let o = run_in(dir.path(), &["run", path.to_str().unwrap(), "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`model`") && stderr(&o).contains("\"conventional\""), "{}", stderr(&o));
}

#[test]
fn bad_sweep_draw_that_breaks_the_schedule_names_the_parameter() {
    // A cold ambient that the schedule takes 40 K lower: the draw, not the
    // file, takes the ambient channel below absolute zero, and the error
    // says which parameter and which schedule entry.
    let edit = |t: String| {
        t.replace("[uncertain]", "[schedule]\ntime_s = [0, 600]\nT_a_offset = [-40, -40]\n\n[uncertain]").replace(
            "T_a = { dist = \"normal\", mean = 20.0, std = 3.0 }",
            "T_a = { dist = \"uniform\", min = -250.0, max = -200.0 }",
        )
    };
    assert_bad_sweep(edit, "`uncertain.T_a`: draw");
    assert_bad_sweep(edit, "schedule.T_a_offset[0]");
}

#[test]
fn auto_backend_says_why_it_runs_on_the_cpu() {
    let dir = scratch();
    let o =
        run_in(dir.path(), &["run", &fixture("small-sweep.toml"), "--out", "o", "--backend", "auto", "--samples", "8"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    // On a machine with a hardware GPU the sweep runs there and says so.
    assert!(err.contains("note: --backend auto runs on the CPU: ") || err.contains("backend gpu"), "{err}");
}

#[test]
fn bench_flags_pass_the_checks_of_the_file() {
    let dir = scratch();
    let sweep = root().join("sweeps/bench-peers.toml");
    let s = sweep.to_str().unwrap();
    // A step above the stability bound, named as the flag.
    let o = run_in(dir.path(), &["bench", s, "--dt", "5", "--variants", "8", "--baseline", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`--dt`") && stderr(&o).contains("largest stable step"), "{}", stderr(&o));
    // A horizon that would give too many steps for the file's step.
    let o = run_in(dir.path(), &["bench", s, "--t-end", "1e12", "--variants", "8", "--baseline", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`--t-end`") || stderr(&o).contains("simulation.dt_s"), "{}", stderr(&o));
    let o = run_in(dir.path(), &["bench", s, "--integrator", "euler", "--variants", "8", "--baseline", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`--integrator`"), "{}", stderr(&o));
}

/// `bench --pipeline` reports each stage's time and share (issue 21), so
/// that the next bottleneck shows from the command line.
#[test]
fn bench_pipeline_reports_each_stage_share() {
    let dir = scratch();
    let sweep = root().join("tests/fixtures/small-sweep.toml");
    let o =
        run_in(dir.path(), &["bench", sweep.to_str().unwrap(), "--pipeline", "--baseline", "0", "--backend", "cpu"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let shares: Vec<(String, f64)> = out
        .lines()
        .filter_map(|l| l.strip_prefix("stage "))
        .map(|l| {
            let name = l.split("  ").next().unwrap().trim().to_string();
            let pct: f64 = l.trim_end().trim_end_matches('%').split_whitespace().last().unwrap().parse().unwrap();
            (name, pct)
        })
        .collect();
    let names: Vec<&str> = shares.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["load and check", "plan (step, stability, accuracy)", "integration", "statistics"], "{out}");
    let total: f64 = shares.iter().map(|(_, p)| p).sum();
    assert!((total - 100.0).abs() < 0.5, "the shares sum to {total}: {out}");
}

/// A CSV file as rows of column -> cell.
fn csv_rows(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(str::to_string).collect();
    r.records().map(|rec| header.iter().cloned().zip(rec.unwrap().iter().map(str::to_string)).collect()).collect()
}

#[test]
fn compare_pairs_the_variants_and_agrees_with_each_folder() {
    let dir = scratch();
    let small = fixture("small-sweep.toml");
    // The same draws from a start 4 K warmer: b runs hotter, variant by
    // variant.
    let hotter = format!(
        "name = \"hotter\"\nbase = {small:?}\n\n[parameters]\nT_0 = 24.0\n\n[limits]\npump_outlet = 95.0\ncylinder_shell = 80.0\n"
    );
    std::fs::write(dir.path().join("hotter.toml"), hotter).unwrap();
    run_ok(dir.path(), &["run", &small, "--out", "a", "-q"]);
    run_ok(dir.path(), &["run", "hotter.toml", "--out", "b", "-q"]);
    let out = run_ok(dir.path(), &["compare", "a", "b", "--out", "c"]);
    assert!(out.contains("pump_outlet") && out.contains("mean b-a"), "{out}");
    let rows = csv_rows(&dir.path().join("c/compare.csv"));
    assert_eq!(rows.len(), eha_sweep::input::network::builtin("eha").unwrap().nodes.len(), "a row per node");
    let va = csv_rows(&dir.path().join("a/variants.csv"));
    let vb = csv_rows(&dir.path().join("b/variants.csv"));
    let num = |r: &std::collections::BTreeMap<String, String>, c: &str| r[c].parse::<f64>().unwrap();
    for r in &rows {
        let col = format!("peak_{}_c", r["node"]);
        let d: f64 = va.iter().zip(&vb).map(|(x, y)| num(y, &col) - num(x, &col)).sum::<f64>() / va.len() as f64;
        assert!((num(r, "mean_diff_k") - d).abs() < 1e-3, "{r:?}: mean difference {d}");
        assert!(num(r, "mean_diff_k") > 0.0, "a warmer start gives warmer peaks: {r:?}");
        assert!(
            num(r, "mean_diff_ci_lo") <= num(r, "mean_diff_k") && num(r, "mean_diff_k") <= num(r, "mean_diff_ci_hi")
        );
    }
    // Each side's exceedance and margin are its own folder's.
    for (side, folder) in [("a", "a"), ("b", "b")] {
        for e in csv_rows(&dir.path().join(folder).join("exceedance.csv")) {
            let r = rows.iter().find(|r| r["node"] == e["node"]).unwrap();
            let (p, want) = (num(r, &format!("p_exceed_{side}")), num(&e, "probability"));
            assert!((p - want).abs() <= 1e-4 * want, "{r:?} {e:?}");
            assert!((num(r, &format!("margin_{side}_k")) - num(&e, "margin_c")).abs() < 1e-3, "{r:?} {e:?}");
        }
    }
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("c/manifest.json")).unwrap()).unwrap();
    assert_eq!(m["command"], "compare");
    assert_eq!(m["compared"], serde_json::json!(["a", "b"]));
    for f in ["compare.png", "compare.svg", "report.html"] {
        assert!(dir.path().join("c").join(f).exists(), "{f}");
    }
    let html = std::fs::read_to_string(dir.path().join("c/report.html")).unwrap();
    assert!(html.contains("Paired comparison") && html.contains("pump_outlet") && html.contains("<svg"));
    // A study against itself: no difference, a zero-width interval.
    run_ok(dir.path(), &["compare", "a", "a", "--out", "same"]);
    for r in csv_rows(&dir.path().join("same/compare.csv")) {
        assert_eq!((num(&r, "mean_diff_k"), num(&r, "mean_diff_ci_lo")), (0.0, 0.0), "{r:?}");
    }
}

#[test]
fn compare_refuses_studies_on_other_draws_and_shards() {
    let dir = scratch();
    let small = fixture("small-sweep.toml");
    run_ok(dir.path(), &["run", &small, "--out", "a", "-q"]);
    run_ok(dir.path(), &["run", &small, "--out", "other", "--seed", "4", "-q"]);
    run_ok(dir.path(), &["run", &small, "--out", "s1", "--shard", "1/2", "-q"]);
    let o = run_in(dir.path(), &["compare", "a", "other", "--out", "c"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("not the same draws") && stderr(&o).contains("variant 0"), "{}", stderr(&o));
    let o = run_in(dir.path(), &["compare", "a", "s1", "--out", "c"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("merge the shards first"), "{}", stderr(&o));
    assert!(!dir.path().join("c").exists());
}

#[test]
fn merge_and_compare_read_back_an_odd_nominal_exactly() {
    // A relative input on a nominal whose bounds have 17 significant
    // digits: the manifests must read them back to the bit, or merge and
    // compare would see a changed case where there is none.
    let dir = scratch();
    let small = fixture("small-sweep.toml");
    let odd = format!(
        "name = \"odd\"\nbase = {small:?}\ncorrelation = []\n\n[parameters]\nk_fwp = 1234.567\nk_fwc = 987.6543\n\n[uncertain]\n\
         k_fwp = {{ dist = \"relative\", pm = 0.2 }}\nk_fwc = {{ dist = \"relative\", pm = 0.13 }}\n"
    );
    std::fs::write(dir.path().join("odd.toml"), odd).unwrap();
    for k in ["1/2", "2/2"] {
        run_ok(dir.path(), &["run", "odd.toml", "--shard", k, "--out", &format!("s{}", &k[..1]), "-q"]);
    }
    run_ok(dir.path(), &["merge", "s1", "s2", "--out", "m"]);
    run_ok(dir.path(), &["compare", "m", "m", "--out", "c"]);
}
