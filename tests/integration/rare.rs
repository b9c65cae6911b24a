//! Issue 12, rare-event exceedance, end to end on the real model: the
//! `[rare]` section's checks (exit 2 naming the key, nothing written), the
//! estimators against brute-force Monte Carlo, determinism across thread
//! counts, and the edge cases (P = 1, an unreachable limit, an input with
//! no influence, a budget too small). The fast path keeps them to seconds:
//! the reference EHA at its constant operating point with the exact
//! integrator (`sweeps/rare-check.toml`'s setting).

use crate::common::{root, run_in, scratch, stderr};
use std::path::Path;

const UNCERTAIN: &str = r#"
[uncertain]
k_fwp = { dist = "relative", pm = 0.2 }
k_wpa = { dist = "relative", pm = 0.2 }
k_fwa = { dist = "relative", pm = 0.2 }
k_waa = { dist = "relative", pm = 0.2 }
k_fwc = { dist = "relative", pm = 0.2 }
k_wca = { dist = "relative", pm = 0.2 }
eta_v = { dist = "uniform", min = 0.88, max = 0.96 }
eta_hm = { dist = "uniform", min = 0.85, max = 0.95 }
"#;

/// A sweep file on the fast path with `limits` and `rare` as its sections.
fn sweep(dir: &Path, name: &str, extra_uncertain: &str, limits: &str, rare: &str) -> String {
    let base = root().join("sweeps/bench-peers.toml");
    let text = format!(
        "name = \"{name}\"\nbase = {base:?}\n\n[simulation]\nintegrator = \"exact\"\nt_end_s = 3600.0\ndt_s = 0.25\n\
output_interval_s = 60.0\nconventional = false\n\n[sweep]\nsamples = 200\nseed = 5\nmethod = \"mc\"\n\
band_interval_s = 60\n{UNCERTAIN}{extra_uncertain}\n[limits]\n{limits}\n\n[rare]\n{rare}\n",
        base = base.display().to_string()
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// `rare_events.csv` as (method, column -> cell) rows.
fn events(dir: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let mut r = csv::Reader::from_path(dir.join("rare_events.csv")).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(str::to_string).collect();
    r.records().map(|rec| header.iter().cloned().zip(rec.unwrap().iter().map(str::to_string)).collect()).collect()
}

fn row<'a>(
    rows: &'a [std::collections::BTreeMap<String, String>],
    method: &str,
) -> &'a std::collections::BTreeMap<String, String> {
    rows.iter().find(|r| r["method"] == method).unwrap_or_else(|| panic!("no {method} row"))
}

fn f(r: &std::collections::BTreeMap<String, String>, col: &str) -> f64 {
    r[col].parse().unwrap_or(f64::NAN)
}

#[test]
fn issue_12_bad_rare_input_exits_2_naming_the_key_and_writes_nothing() {
    let dir = scratch();
    let cases = [
        ("p0 = 0.6", "pump_outlet = 160.0", "`rare.p0`", "(0, 0.5]"),
        ("p0 = 0.0", "pump_outlet = 160.0", "`rare.p0`", "(0, 0.5]"),
        ("limits = [\"pump_outet\"]", "pump_outlet = 160.0", "`rare.limits[0]`", "did you mean \"pump_outlet\""),
        ("limits = [\"cylinder\"]", "pump_outlet = 160.0", "`rare.limits[0]`", "has no limit"),
        ("samples = 1000\nbudget = 500", "pump_outlet = 160.0", "`rare.budget`", "one level's population"),
        ("method = \"subsett\"", "pump_outlet = 160.0", "`rare.method`", "did you mean \"subset\""),
        ("mc_samples = 10\nbudget = 5", "pump_outlet = 160.0", "`rare.budget`", "population"),
        ("levels = 3", "pump_outlet = 160.0", "`rare.levels`", "unknown key"),
        ("repeats = 0", "pump_outlet = 160.0", "`rare.repeats`", "1..=100"),
        ("samples = 1000\nbudget = 5000\nrepeats = 10", "pump_outlet = 160.0", "`rare.repeats`", "budget / repeats"),
    ];
    for (i, (rare, limits, key, needle)) in cases.iter().enumerate() {
        let file = sweep(dir.path(), &format!("bad{i}"), "", limits, rare);
        let out = dir.path().join(format!("out{i}"));
        let o = run_in(dir.path(), &["run", &file, "--out", out.to_str().unwrap(), "--backend", "cpu", "-q"]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{rare}: {err}");
        assert!(err.contains(key) && err.contains(needle), "{rare}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists(), "{rare}: a results folder was written");
    }
    // A tail the design's draws did not reach leaves a parameter's range
    // mid-study: exit 2 naming the input, and no results folder.
    let file = sweep(
        dir.path(),
        "tail",
        "A_wpa = { dist = \"normal\", mean = 0.129, std = 0.03 }\n",
        "pump_outlet = 260.0",
        "samples = 200",
    );
    let out = dir.path().join("tail-out");
    let o = run_in(dir.path(), &["run", &file, "--out", out.to_str().unwrap(), "--backend", "cpu", "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("`uncertain.A_wpa`") && stderr(&o).contains("truncate"), "{}", stderr(&o));
    assert!(!out.exists() && !dir.path().join(".tail-out.incomplete").exists());
    // A study runs whole: flags of the sweep's chunked run are refused.
    let file = sweep(dir.path(), "flags", "", "pump_outlet = 160.0", "");
    for args in [["--shard", "1/2"], ["--chunk", "64"]] {
        let o = run_in(dir.path(), &["run", &file, "--backend", "cpu", "-q", args[0], args[1]]);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(args[0]), "{}", stderr(&o));
    }
}

/// Subset simulation and importance sampling (1000-point populations)
/// against 100 000 brute-force runs at P ~ 1e-3: their intervals meet the
/// Clopper-Pearson interval. The 1e-5 case with 1e7 runs is
/// `sweeps/rare-check.toml` (minutes; its results are committed).
#[test]
fn issue_12_estimators_meet_brute_force_monte_carlo_on_the_real_model() {
    let dir = scratch();
    let file = sweep(
        dir.path(),
        "agree",
        "",
        "pump_outlet = 160.0",
        "method = [\"subset\", \"importance\", \"mc\"]\nsamples = 1000\nbudget = 100000\nmc_samples = 100000",
    );
    let out = dir.path().join("out");
    let o = run_in(dir.path(), &["run", &file, "--out", out.to_str().unwrap(), "--backend", "cpu", "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = events(&out);
    let mc = row(&rows, "mc");
    assert_eq!(mc["runs"], "100000");
    let (lo, hi) = (f(mc, "ci_lo"), f(mc, "ci_hi"));
    assert!(f(mc, "probability") > 3e-4, "{mc:?}");
    for m in ["subset", "importance"] {
        let r = row(&rows, m);
        assert!(r["status"].starts_with("ok"), "{m}: {}", r["status"]);
        assert!(f(r, "ci_lo") <= hi && f(r, "ci_hi") >= lo, "{m} {r:?} against mc [{lo:e}, {hi:e}]");
        assert!(f(r, "runs") < 20_000.0, "{m} spent {}", r["runs"]);
    }
    let form = row(&rows, "form");
    assert!(f(form, "beta") > 1.0 && f(form, "beta") < 5.0, "{form:?}");
    for name in ["rare_levels.csv", "rare_design_points.csv", "rare_levels.png", "rare_levels.svg", "report.html"] {
        assert!(out.join(name).is_file(), "{name}");
    }
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("<h2>Verdict</h2>") && report.contains("subset simulation") && report.contains("<svg"));
}

#[test]
fn issue_12_same_seed_same_files_whatever_the_thread_count() {
    let dir = scratch();
    let file = sweep(
        dir.path(),
        "det",
        "",
        "pump_outlet = 165.0",
        "method = [\"subset\", \"importance\", \"mc\"]\nsamples = 300\nbudget = 20000\nmc_samples = 3000",
    );
    let mut outs = Vec::new();
    for threads in ["1", "2"] {
        let out = dir.path().join(format!("t{threads}"));
        let o = run_in(
            dir.path(),
            &["run", &file, "--out", out.to_str().unwrap(), "--backend", "cpu", "-q", "--threads", threads],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        outs.push(out);
    }
    for name in ["rare_events.csv", "rare_levels.csv", "rare_design_points.csv", "rare_levels.png", "rare_levels.svg"] {
        assert!(
            std::fs::read(outs[0].join(name)).unwrap() == std::fs::read(outs[1].join(name)).unwrap(),
            "{name} differs between 1 and 2 threads"
        );
    }
}

#[test]
fn issue_12_edge_cases_are_answered() {
    let dir = scratch();
    let run = |name: &str, extra: &str, limits: &str, rare: &str| {
        let file = sweep(dir.path(), name, extra, limits, rare);
        let out = dir.path().join(name);
        let o = run_in(dir.path(), &["run", &file, "--out", out.to_str().unwrap(), "--backend", "cpu", "-q"]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        (events(&out), out)
    };
    // Every variant exceeds: P = 1 at level 0, by every sampling method.
    let (rows, _) =
        run("all", "", "pump_outlet = 30.0", "method = [\"subset\", \"mc\"]\nsamples = 200\nmc_samples = 500");
    assert_eq!(f(row(&rows, "subset"), "probability"), 1.0);
    assert_eq!(row(&rows, "subset")["runs"], "200");
    assert_eq!(f(row(&rows, "mc"), "probability"), 1.0);
    // Beyond what the inputs' support allows (the peak's supremum is about
    // 179 C): no estimate, a bound, and why.
    let (rows, _) = run("never", "", "pump_outlet = 190.0", "samples = 200\nbudget = 20000");
    let r = row(&rows, "subset");
    assert_eq!(r["probability"], "", "{r:?}");
    assert!(r["status"].starts_with("unreached"), "{r:?}");
    assert!(f(r, "ci_hi") < 1e-15, "{r:?}");
    // A budget too small for the target says what it would need.
    let (rows, _) = run("poor", "", "pump_outlet = 169.0", "samples = 200\nbudget = 600");
    let r = row(&rows, "subset");
    assert!(r["status"].contains("raise rare.budget"), "{r:?}");
    assert!(r["status"].contains("about"), "{r:?}");
    assert!(f(r, "runs") <= 600.0);
    // An input the peak does not depend on (the tank temperature of the
    // conventional pump): its importance factor is zero.
    let (rows, out) = run(
        "idle",
        "T_in = { dist = \"uniform\", min = 10.0, max = 30.0 }\n",
        "pump_outlet = 160.0",
        "method = [\"importance\"]\nsamples = 300",
    );
    assert_eq!(row(&rows, "importance")["status"], "ok");
    let text = std::fs::read_to_string(out.join("rare_design_points.csv")).unwrap();
    let t_in = text.lines().find(|l| l.contains(",T_in,")).expect("a T_in row");
    let alpha: f64 = t_in.split(',').nth(5).unwrap().parse().unwrap();
    assert_eq!(alpha, 0.0, "{t_in}");
}

/// The study on the GPU backend (llvmpipe in CI): the same standard normal
/// points give the CPU's peaks within the `verify` tolerance, and a whole
/// subset study runs there.
#[test]
fn issue_12_rare_study_runs_on_the_gpu() {
    use eha_sweep::engine::cpu::CpuBackend;
    use eha_sweep::engine::plan::{Plan, Shard};
    use eha_sweep::jobs::rare::{study_limit, Evaluator};
    use eha_sweep::jobs::sweep::{load_sweep, Overrides};
    let Some(gpu) = crate::common::shared_gpu() else { return };
    let dir = scratch();
    let file =
        sweep(dir.path(), "gpu", "", "pump_outlet = 110.0", "method = [\"subset\"]\nsamples = 100\nbudget = 2000");
    // RK4 over ten minutes (the GPU has no exact integrator).
    let text = std::fs::read_to_string(&file)
        .unwrap()
        .replace("integrator = \"exact\"", "integrator = \"rk4\"")
        .replace("t_end_s = 3600.0", "t_end_s = 600.0");
    std::fs::write(&file, text).unwrap();
    let (case, spec) = load_sweep(Path::new(&file), &Overrides::default()).unwrap();
    let plan = Plan::new(case, spec, Shard::WHOLE).unwrap();
    let pts: Vec<Vec<f64>> =
        (0..64).map(|i| (0..8).map(|k| ((i * 8 + k) as f64 * 0.37).sin() * 2.5).collect()).collect();
    let a = Evaluator::new(&plan, gpu, None, 0).eval(&pts).unwrap();
    let b = Evaluator::new(&plan, &CpuBackend::default(), None, 0).eval(&pts).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 0.05, "gpu {x} cpu {y}");
    }
    let r = plan.spec.rare.as_ref().unwrap();
    let res = study_limit(&plan, r, &r.limits[0], gpu, None).unwrap();
    assert_eq!(res.estimates[0].status, eha_sweep::stats::rare::Status::Ok, "{:?}", res.estimates[0]);
    assert!(res.estimates[0].probability > 0.0 && res.estimates[0].probability < 0.1);
    assert!(res.levels.len() >= 2, "{:?}", res.levels);
}

#[test]
fn a_thermal_runaway_counts_above_the_limit_instead_of_stopping_the_study() {
    // The oil law with efficiencies held at 10 C oil: about half the
    // variants of the hot-day mission run away. A rare-event study of a
    // limit only the runaways pass used to stop at the first of them.
    let dir = scratch();
    let base = root().join("tests/fixtures/oil-runaway-sweep.toml");
    let text = format!(
        "name = \"rare-runaway\"\nbase = {:?}\n\n[limits]\npump_outlet = 130.0\n\n[rare]\n\
         method = [\"mc\", \"subset\", \"importance\"]\nlimits = [\"pump_outlet\"]\nsamples = 40\n\
         mc_samples = 80\np0 = 0.25\nbudget = 400\nseed = 3\n",
        base.display().to_string()
    );
    let file = dir.path().join("rare-runaway.toml");
    std::fs::write(&file, text).unwrap();
    let out = dir.path().join("r");
    let file = file.display().to_string();
    let o = run_in(dir.path(), &["run", &file, "--out", out.to_str().unwrap(), "--backend", "cpu", "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = events(&out);
    let mc = row(&rows, "mc");
    // Every run that ran away is counted, and only those (or hotter) exceed.
    let k: u64 = mc["status"]
        .split("; ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no runaway count in {:?}", mc["status"]));
    assert!(k > 0 && k < 80, "{k} of 80 ran away");
    assert!(f(mc, "probability") >= k as f64 / 80.0 - 1e-12, "{mc:?}");
    // Subset simulation agrees with plain MC within their intervals.
    let sub = row(&rows, "subset");
    assert!(sub["status"].starts_with("ok") && sub["status"].contains("ran away"), "{sub:?}");
    assert!(f(sub, "ci_lo") < f(mc, "ci_hi") && f(mc, "ci_lo") < f(sub, "ci_hi"), "{sub:?} against {mc:?}");
}
