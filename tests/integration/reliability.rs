//! No lost results and no silent bad numbers: interrupt and resume, a
//! failing backend chunk, a fuzzed parser, and a table of bad inputs.

use crate::common::{root, run_in, scratch, stderr};
use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::driver::run_plan_alone;
use eha_sweep::engine::plan::{Plan, Shard};
use eha_sweep::engine::{Backend, BackendError, ChunkJob, VariantOutput};
use eha_sweep::jobs::sweep::{load_sweep, run_sweep, verify, Overrides, RunOptions};
use proptest::prelude::*;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

fn fixture(name: &str) -> String {
    root().join("tests/fixtures").join(name).display().to_string()
}

const DATA: &[&str] = &["variants.csv", "summary.csv", "exceedance.csv", "sensitivity.csv", "bands.csv"];

fn same_files(a: &Path, b: &Path) {
    for f in DATA {
        let x = std::fs::read(a.join(f)).unwrap();
        let y = std::fs::read(b.join(f)).unwrap();
        assert!(x == y, "{f} differs between {} and {}", a.display(), b.display());
    }
}

/// Start `run sweep --out r` in `dir` (chunks of 32, a checkpoint after
/// each) and interrupt it a few chunks after its first checkpoint; returns
/// the checkpoint's path.
fn interrupted_run(dir: &Path, sweep: &str) -> std::path::PathBuf {
    let args = ["run", sweep, "--out", "r", "-q", "--chunk", "32", "--checkpoint-every", "0"];
    let mut child = crate::common::bin().current_dir(dir).args(args).spawn().unwrap();
    let cp = dir.join(".r.incomplete/checkpoint.json");
    let t = std::time::Instant::now();
    while !cp.exists() {
        assert!(t.elapsed().as_secs() < 60, "no checkpoint appeared");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // Let a few more chunks finish, then interrupt. SIGTERM, not SIGINT: a
    // shell starts a background job with SIGINT ignored, and the run
    // inherits that, so from a suite run in the background SIGINT did not
    // stop it (the run handles neither signal: either ends it alike).
    std::thread::sleep(std::time::Duration::from_millis(150));
    let st = std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(st.success());
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run finished before it was interrupted; make the fixture longer");
    // No folder that looks complete; a marked incomplete one with a checkpoint.
    assert!(!dir.join("r").exists());
    assert!(cp.exists());
    cp
}

/// `--resume` the interrupted `run sweep --out r` in `dir`: it finishes,
/// leaves no staging folder, and writes what an uninterrupted run does.
fn resume_matches_a_whole_run(dir: &Path, sweep: &str) {
    let o = run_in(dir, &["run", sweep, "--out", "r", "-q", "--chunk", "32", "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!dir.join(".r.incomplete").exists());
    let o = run_in(dir, &["run", sweep, "--out", "whole", "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    same_files(&dir.join("r"), &dir.join("whole"));
}

#[test]
fn interrupted_run_resumes_to_identical_files() {
    let dir = scratch();
    let sweep = fixture("resume-sweep.toml");
    interrupted_run(dir.path(), &sweep);
    resume_matches_a_whole_run(dir.path(), &sweep);
    // Nothing left to resume now.
    let o = run_in(dir.path(), &["run", &sweep, "--out", "r2", "-q", "--resume"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("nothing to resume"), "{}", stderr(&o));
}

#[test]
fn a_run_stopped_while_writing_its_statistics_resumes_there() {
    let dir = scratch();
    let sweep = fixture("resume-sweep.toml");
    let cp = interrupted_run(dir.path(), &sweep);
    // The report cannot be written (a folder where the file goes): the
    // resumed run integrates every variant, then fails in the tail.
    let blocker = dir.path().join(".r.incomplete/report.html");
    std::fs::create_dir(&blocker).unwrap();
    let o = run_in(dir.path(), &["run", &sweep, "--out", "r", "-q", "--chunk", "32", "--resume"]);
    assert!(!o.status.success(), "the report should not have been written");
    assert!(stderr(&o).contains("report.html"), "{}", stderr(&o));
    assert!(!dir.path().join("r").exists());
    // The checkpoint now holds every run, so the next resume only writes.
    let c: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cp).unwrap()).unwrap();
    assert_eq!(c["rows"], 3000, "{c}");
    std::fs::remove_dir(&blocker).unwrap();
    resume_matches_a_whole_run(dir.path(), &sweep);
}

#[test]
fn a_base_case_edited_before_the_resume_is_refused() {
    let dir = scratch();
    // The resume fixture, on a base case in the scratch folder.
    let hot_day = root().join("sweeps/mission-profile.toml");
    let base = dir.path().join("base.toml");
    let base_text = |t0: f64| format!("base = {:?}\n\n[parameters]\nT_0 = {t0:?}\n", hot_day.display().to_string());
    std::fs::write(&base, base_text(40.0)).unwrap();
    let fixture_text = std::fs::read_to_string(fixture("resume-sweep.toml")).unwrap();
    let sweep_text = fixture_text.replace("base = \"../../sweeps/certification-hot-day.toml\"", "base = \"base.toml\"");
    assert_ne!(sweep_text, fixture_text);
    let sweep = dir.path().join("sweep.toml").display().to_string();
    std::fs::write(&sweep, sweep_text).unwrap();
    interrupted_run(dir.path(), &sweep);
    std::fs::write(&base, base_text(41.0)).unwrap();
    let o = run_in(dir.path(), &["run", &sweep, "--out", "r", "-q", "--chunk", "32", "--resume"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--resume") && stderr(&o).contains("base case"), "{}", stderr(&o));
    // The refusal names the field that changed, with both values.
    assert!(stderr(&o).contains("`parameters.T_0` is 40.0 in the checkpoint and 41.0 now"), "{}", stderr(&o));
    // A comment is not an edit of the case; the original value resumes.
    std::fs::write(&base, format!("# the same case\n{}", base_text(40.0))).unwrap();
    let o = run_in(dir.path(), &["run", &sweep, "--out", "r", "-q", "--chunk", "32", "--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// A backend that fails its first `fail` calls, then computes on the CPU.
struct Flaky {
    fail: usize,
    calls: AtomicUsize,
}

impl Backend for Flaky {
    fn name(&self) -> &'static str {
        "gpu"
    }
    fn adapter(&self) -> String {
        "injected faults".into()
    }
    fn chunk_size(&self, _: usize) -> usize {
        20
    }
    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError> {
        if self.calls.fetch_add(1, Ordering::SeqCst) < self.fail {
            return Err(BackendError { backend: "gpu".into(), message: "device lost (injected)".into() });
        }
        CpuBackend::default().run(job)
    }
}

fn small_plan() -> Plan {
    let (case, spec) = load_sweep(Path::new(&fixture("small-sweep.toml")), &Overrides::default()).unwrap();
    Plan::new(case, spec, Shard::WHOLE).unwrap()
}

#[test]
fn a_failing_chunk_is_retried_then_computed_on_the_cpu() {
    let dir = scratch();
    let plan = small_plan();
    // Two failures: the first chunk fails and fails its retry.
    let flaky = Flaky { fail: 2, calls: AtomicUsize::new(0) };
    let opts = RunOptions { quiet: true, ..Default::default() };
    let rep = run_sweep(&plan, &flaky, Some(&CpuBackend::default()), &dir.path().join("f"), opts).unwrap();
    assert_eq!(rep.fallback_chunks.len(), 1, "{:?}", rep.fallback_chunks);
    assert!(rep.fallback_chunks[0].contains("device lost (injected)"));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("f/manifest.json")).unwrap()).unwrap();
    assert_eq!(m["fallback_chunks"].as_array().unwrap().len(), 1);
    assert!(m["fallback_chunks"][0].as_str().unwrap().contains("computed on the cpu backend"));
    // The results are those of a clean CPU run.
    let clean =
        run_sweep(&plan, &CpuBackend::default(), Some(&CpuBackend::default()), &dir.path().join("c"), opts).unwrap();
    assert!(clean.fallback_chunks.is_empty());
    same_files(&dir.path().join("f"), &dir.path().join("c"));
    // One failure: the retry succeeds, no fallback.
    let once = Flaky { fail: 1, calls: AtomicUsize::new(0) };
    let rep = run_sweep(&plan, &once, Some(&CpuBackend::default()), &dir.path().join("o"), opts).unwrap();
    assert!(rep.fallback_chunks.is_empty());
}

#[test]
fn verify_and_bench_never_measure_the_fallback() {
    // `run` hands a chunk its backend fails twice to the CPU; `verify`
    // and `bench` must not, or they would compare the CPU with itself and
    // print its figure under the backend's name.
    let plan = small_plan();
    let flaky = Flaky { fail: 2, calls: AtomicUsize::new(0) };
    let err = match verify(&plan, &flaky, &CpuBackend::default()) {
        Ok(_) => panic!("verify passed on a backend that failed twice"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("device lost (injected)") && err.contains("no fallback"), "{err}");
    let err = run_plan_alone(&plan, &Flaky { fail: 2, calls: AtomicUsize::new(0) }).err().expect("an error");
    assert!(err.to_string().contains("device lost (injected)"), "{err}");
    // One failure: the retry succeeds, and verify compares.
    let once = Flaky { fail: 1, calls: AtomicUsize::new(0) };
    let v = verify(&plan, &once, &CpuBackend::default()).unwrap();
    assert_eq!(v.mismatched, 0);
    assert!(v.columns.iter().all(|c| c.max_abs == 0.0), "the flaky backend computes on the CPU");
}

#[test]
fn the_first_draw_that_breaks_a_rule_is_named_with_or_without_the_automatic_step() {
    // The plan checks each draw's parameters in the same pass as its
    // stability at the automatic step's threshold: the error must still
    // name the first bad draw by index, as a pass of the checks alone does.
    use eha_sweep::engine::plan::variant_params;
    use eha_sweep::sampling::Design;
    let dir = scratch();
    let base = root().join("sweeps/mission-profile.toml").display().to_string();
    let text = format!(
        "base = {base:?}\n[sweep]\nsamples = 400\n[uncertain]\neta_v = {{ dist = \"normal\", mean = 0.93, std = 0.04 }}\n"
    );
    let file = dir.path().join("bad-draws.toml");
    std::fs::write(&file, text).unwrap();
    for dt in [None, Some(0.2)] {
        let (case, spec) = load_sweep(&file, &Overrides { dt_s: dt, ..Default::default() }).unwrap();
        assert_eq!(case.simulation.dt_s, dt);
        let design =
            Design::new(spec.method, spec.uncertain.len(), spec.samples as usize, spec.seed, spec.rank_corr.as_deref());
        let first = (0..design.runs())
            .find(|&i| case.model.validate(&variant_params(&case, &spec, &design, i), &case.schedule).is_err())
            .expect("some draw has eta_v above 1");
        assert!(first > 0, "the first bad draw is not the first draw, so that the pass runs before it");
        let err = match Plan::new(case, spec, Shard::WHOLE) {
            Ok(_) => panic!("a plan of draws that break a rule"),
            Err(e) => e.to_string(),
        };
        assert!(err.contains(&format!("draw {first} gives")) && err.contains("uncertain.eta_v"), "{dt:?}: {err}");
    }
}

/// The plan's checker for draws skips the rules that none of the drawn
/// parameters (nor one that follows an expression) enters, since those
/// hold for every draw as for the nominal case: on the mission profile's
/// draws of a volume, the efficiencies, the leakage split and the ambient
/// that break a range or take a channel below absolute zero at a knot of
/// the schedule (the ambient's offset there), it gives the full checker's
/// answer; and it does skip: a parameter outside the drawn set is not
/// checked.
#[test]
fn the_draw_checker_gives_the_full_checks_answer_on_draws_that_break_each_rule() {
    let (case, _) = load_sweep(&root().join("sweeps/mission-profile.toml"), &Overrides::default()).unwrap();
    let full = case.model.checker(&case.schedule);
    let names = ["V_p", "eta_v", "eta_hm", "leak_split", "T_a"];
    let drawn: Vec<usize> = names.iter().map(|k| case.model.net.table.index(k).unwrap()).collect();
    let fast = case.model.checker(&case.schedule).for_draws(&case.params, &drawn);
    let values: [&[f64]; 5] =
        [&[6e-5, 0.0, -1e-5, f64::NAN], &[0.92, 1.3, 0.0, -0.2], &[0.9, 1.1], &[0.8, 1.4, -0.1], &[20.0, -250.0, 1e4]];
    let (mut broken, mut channel) = (0, 0);
    for (name, vs) in names.iter().zip(values) {
        for &x in vs {
            let p = crate::common::with(&case, &[(name, x)]);
            let (a, b) = (full.validate(&p), fast.validate(&p));
            // As text: a NaN value is not equal to itself.
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "{name} = {x}");
            if let Err(v) = a {
                broken += 1;
                channel += usize::from(v.at.is_some());
            }
        }
    }
    assert!(broken >= 9 && channel == 1, "{broken} draws broke a rule, {channel} a channel's at a knot");
    // A parameter that is not drawn is not checked.
    let other = crate::common::with(&case, &[("V_acc", -1.0)]);
    assert!(full.validate(&other).is_err());
    assert!(fast.validate(&other).is_ok(), "V_acc is not drawn, so its rules are skipped");
}

fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|x| format!("{x:?}")),
        any::<i64>().prop_map(|x| x.to_string()),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("true".to_string()),
        "[a-z_ ]{0,8}".prop_map(|s| format!("{s:?}")),
        proptest::collection::vec(-10.0f64..1e4, 0..5).prop_map(|v| format!("{v:?}")),
        Just("{ dist = \"uniform\", min = 1, max = 0 }".to_string()),
        Just("{ dist = \"normal\", mean = 0.9, std = 0.5 }".to_string()),
        Just("{ dist = \"relative\", pm = 2 }".to_string()),
    ]
}

fn toml_key() -> impl Strategy<Value = String> {
    let mut keys: Vec<String> = crate::common::paper().model.net.table.names().map(str::to_string).collect();
    keys.extend(
        [
            "t_end_s",
            "dt_s",
            "samples",
            "seed",
            "method",
            "time_s",
            "omega_frac",
            "pump_outlet",
            "dist",
            "name",
            "base",
            "x",
        ]
        .iter()
        .map(|s| s.to_string()),
    );
    proptest::sample::select(keys)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1500, ..ProptestConfig::default() })]
    /// The parsers never panic on arbitrary TOML-ish input built from the
    /// real keys, sections and edge values, or on raw bytes.
    #[test]
    fn sweep_parser_never_panics(
        sections in proptest::collection::vec(
            (proptest::sample::select(vec!["", "[parameters]", "[simulation]", "[schedule]", "[sweep]", "[uncertain]", "[limits]", "[[correlation]]", "[calibration]"]),
             proptest::collection::vec((toml_key(), toml_value()), 0..6)),
            0..6),
        junk in "\\PC{0,40}",
        keep_reference in any::<bool>(),
    ) {
        let mut text = if keep_reference { eha_sweep::input::reference::PAPER_FIG6_TOML.to_string() } else { String::new() };
        for (head, kvs) in &sections {
            text.push('\n');
            text.push_str(head);
            text.push('\n');
            for (k, v) in kvs {
                text.push_str(&format!("{k} = {v}\n"));
            }
        }
        for t in [text.clone(), format!("{text}\n{junk}")] {
            if let Ok(case) = eha_sweep::input::case::Case::parse("fuzz.toml", &t) {
                let _ = eha_sweep::input::sweep::SweepSpec::parse(&case);
            }
        }
    }
}

/// A table of bad inputs beyond the other suites: each exits with the
/// given status, names the problem, does not panic, and leaves no folder.
#[test]
fn bad_inputs_table() {
    let reference = std::fs::read_to_string(root().join("sweeps/paper-fig6.toml")).unwrap();
    let with_abs_base =
        |extra: &str| format!("base = {:?}\n{extra}\n", root().join("sweeps/paper-fig6.toml").display().to_string());
    let cases: Vec<(&str, String, Vec<&str>, i32, &str)> = vec![
        ("p_case above p_high", reference.replace("p_low = 0.15e6", "p_low = 0.15e6\np_case = 30e6"), vec![], 2, "parameters.p_case"),
        ("alpha_p too large", reference.replace("alpha_p = 6e-4", "alpha_p = 2e-3"), vec![], 2, "parameters.alpha_p"),
        ("zero output interval", reference.replace("output_interval_s = 10.0", "output_interval_s = 0"), vec![], 2, "simulation.output_interval_s"),
        ("negative horizon", reference.replace("t_end_s = 5400.0", "t_end_s = -5"), vec![], 2, "simulation.t_end_s"),
        ("bad name", reference.replace("name = \"paper-fig6\"", "name = \"my case\""), vec![], 2, "`name`"),
        ("missing base", "base = \"nowhere.toml\"\n".to_string(), vec![], 2, "nowhere.toml"),
        ("ambient below absolute zero", with_abs_base("[schedule]\ntime_s = [0, 10]\nT_a_offset = [0, -400]"), vec![], 2, "schedule.T_a_offset"),
        ("a negative pump speed", with_abs_base("[schedule]\ntime_s = [0, 10]\nomega_frac = [1, -0.5]"), vec![], 2, "flow[1].rate"),
        ("unknown distribution", with_abs_base("[uncertain]\neta_v = { dist = \"gauss\", mean = 0.9, std = 0.01 }"), vec!["run"], 2, "uncertain.eta_v.dist"),
        ("relative width too large", with_abs_base("[uncertain]\nk_fwp = { dist = \"relative\", pm = 1.5 }"), vec!["run"], 2, "uncertain.k_fwp.pm"),
        ("triangular mode outside", with_abs_base("[uncertain]\nk_fwp = { dist = \"triangular\", min = 1, mode = 5, max = 2 }"), vec!["run"], 2, "uncertain.k_fwp.mode"),
        ("lognormal median negative", with_abs_base("[uncertain]\nk_fwp = { dist = \"lognormal\", median = -1, sigma = 0.1 }"), vec!["run"], 2, "uncertain.k_fwp.median"),
        ("correlation of one", with_abs_base("[uncertain]\nk_fwp = { dist = \"relative\", pm = 0.1 }\nk_fwc = { dist = \"relative\", pm = 0.1 }\n[[correlation]]\na = \"k_fwp\"\nb = \"k_fwc\"\nrank = 1.0"), vec!["run"], 2, "correlation[0].rank"),
        ("correlated with itself", with_abs_base("[uncertain]\nk_fwp = { dist = \"relative\", pm = 0.1 }\n[[correlation]]\na = \"k_fwp\"\nb = \"k_fwp\"\nrank = 0.5"), vec!["run"], 2, "correlation[0].b"),
        ("saltelli with correlation", with_abs_base("[sweep]\nmethod = \"saltelli\"\n[uncertain]\nk_fwp = { dist = \"relative\", pm = 0.1 }\nk_fwc = { dist = \"relative\", pm = 0.1 }\n[[correlation]]\na = \"k_fwp\"\nb = \"k_fwc\"\nrank = 0.5"), vec!["run"], 2, "sweep.method"),
        ("confidence out of range", with_abs_base("[sweep]\nconfidence = 1.5"), vec!["run"], 2, "sweep.confidence"),
        ("coverage zero", with_abs_base("[sweep]\ncoverage = 0"), vec!["run"], 2, "sweep.coverage"),
        ("failed fraction above one", with_abs_base("[sweep]\nmax_failed_fraction = 2"), vec!["run"], 2, "sweep.max_failed_fraction"),
        ("required probability of one", with_abs_base("[sweep]\nrequired_probability = 1.0"), vec!["run"], 2, "sweep.required_probability"),
        ("too many band samples", with_abs_base("[sweep]\nband_interval_s = 0.5"), vec!["run"], 2, "sweep.band_interval_s"),
        ("sample count beyond memory", with_abs_base("[sweep]\nsamples = 1000000000000"), vec!["run"], 2, "GiB"),
        ("sample count beyond this machine's memory", with_abs_base("[sweep]\nsamples = 90000000"), vec!["run"], 2, "GiB available"),
        ("negative seed", with_abs_base("[sweep]\nseed = -3"), vec!["run"], 2, "sweep.seed"),
        ("unknown integrator", reference.replace("conventional = true", "conventional = true\nintegrator = \"euler\""), vec![], 2, "simulation.integrator"),
        ("exact integrator on the gpu", reference.replace("conventional = true", "conventional = true\nintegrator = \"exact\""), vec!["run", "--backend", "gpu"], 2, "--backend"),
        ("verify tolerance zero", reference.clone(), vec!["verify", "--tolerance", "0"], 2, "--tolerance"),
        ("checkpoint interval negative", reference.clone(), vec!["run", "--checkpoint-every=-1"], 2, "--checkpoint-every"),
        ("chunk zero", reference.clone(), vec!["run", "--chunk", "0"], 2, "--chunk"),
        ("bench step negative", reference.clone(), vec!["bench", "--dt=-0.1"], 2, "--dt"),
        ("bench step unstable", reference.clone(), vec!["bench", "--dt", "5", "--variants", "8"], 2, "largest stable step"),
        ("calibrate without section", reference.replace("[calibration]", "[calibration_unused]").replace("targets = {", "#").replace("free = [", "#"), vec!["calibrate"], 2, "calibration"),
    ];
    for (what, text, cmd, code, needle) in cases {
        let dir = scratch();
        std::fs::write(dir.path().join("case.toml"), &text).unwrap();
        let mut args: Vec<&str> = match cmd.first() {
            None => vec!["simulate", "case.toml", "--out", "out"],
            Some(&"run") => vec!["run", "case.toml", "--out", "out", "-q"],
            Some(&c) => vec![c, "case.toml"],
        };
        args.extend(cmd.iter().skip(1));
        let o = run_in(dir.path(), &args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(code), "{what}: {err}");
        assert!(err.contains(needle), "{what}: expected {needle:?} in: {err}");
        assert!(!err.contains("panicked"), "{what}: {err}");
        assert!(!dir.path().join("out").exists(), "{what}: left a results folder");
    }
}

#[test]
fn a_file_where_the_results_folder_should_be_is_refused() {
    let dir = scratch();
    std::fs::write(dir.path().join("file"), "not a folder").unwrap();
    let sweep = fixture("small-sweep.toml");
    for out in ["file/out", "file"] {
        let o = run_in(dir.path(), &["run", &sweep, "--out", out, "-q"]);
        assert_eq!(o.status.code(), Some(2), "{out}: {}", stderr(&o));
        assert!(stderr(&o).contains("file: is a file, not a folder"), "{out}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"));
    }
    assert_eq!(std::fs::read_to_string(dir.path().join("file")).unwrap(), "not a folder");
}

/// Two jobs aimed at one results folder at once: the folder is one job's,
/// whole, and the other is refused with exit 2 and the folder's name.
#[test]
fn two_runs_at_once_on_one_folder() {
    let dir = scratch();
    let big = crate::common::root().join("sweeps/mission-profile.toml");
    let small = fixture("small-sweep.toml");
    for (first, second) in [(big.to_str().unwrap(), small.as_str()), (small.as_str(), big.to_str().unwrap())] {
        let out = dir.path().join("shared-out");
        let _ = std::fs::remove_dir_all(&out);
        let spawn = |sweep: &str, samples: &str| {
            crate::common::bin()
                .current_dir(dir.path())
                .args(["run", sweep, "--out", "shared-out", "-q", "--backend", "cpu", "--samples", samples])
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        };
        let a = spawn(first, "3000");
        let b = spawn(second, "300");
        let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
        let codes = [a.status.code(), b.status.code()];
        assert!(
            codes.contains(&Some(0)) && codes.contains(&Some(2)),
            "exit codes {codes:?}: {} / {}",
            stderr(&a),
            stderr(&b)
        );
        let loser = if a.status.code() == Some(2) { &a } else { &b };
        assert!(stderr(loser).contains("shared-out"), "{}", stderr(loser));
        // The folder is whole and one run's: its rows, manifest and summary agree.
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
        let rows = std::fs::read_to_string(out.join("variants.csv")).unwrap().lines().count() - 1;
        assert_eq!(m["runs"].as_u64(), Some(rows as u64));
        let summary = std::fs::read_to_string(out.join("summary.csv")).unwrap();
        let n: usize = summary.lines().nth(1).unwrap().split(',').nth(1).unwrap().parse().unwrap();
        assert_eq!(n, rows, "summary.csv counts another run's rows");
        // The manifest lists exactly the folder's files.
        let mut listed: Vec<String> =
            m["files"].as_array().unwrap().iter().map(|f| f.as_str().unwrap().to_string()).collect();
        let mut present: Vec<String> =
            std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        listed.sort();
        present.sort();
        assert_eq!(listed, present);
        // No staging folder is left behind.
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("incomplete"))
            .collect();
        assert!(left.is_empty(), "left {left:?}");
    }
}

/// The folder lock holds within one process too, for every job that
/// writes a folder.
#[test]
fn a_folder_being_written_is_refused_to_a_second_writer() {
    use eha_sweep::io::folder::{OutputDir, OutputError};
    let dir = scratch();
    let target = dir.path().join("r");
    let first = OutputDir::create(&target, false).unwrap();
    assert!(matches!(OutputDir::create(&target, false), Err(OutputError::Busy(_))));
    assert!(matches!(OutputDir::resumable(&target, true, false), Err(OutputError::Busy(_))));
    first.write("a.txt", "x").unwrap();
    first.write("manifest.json", "{}").unwrap();
    first.commit().unwrap();
    // Released at commit: the folder now exists and needs --force.
    assert!(matches!(OutputDir::create(&target, false), Err(OutputError::Exists(_))));
    let again = OutputDir::create(&target, true).unwrap();
    drop(again);
    assert!(target.join("a.txt").exists(), "an uncommitted writer must not touch the folder");
}

/// `--force` replaces a results folder and nothing else: the working
/// directory, or any folder with files but no manifest, is refused and
/// left alone.
#[test]
fn force_never_replaces_a_folder_that_is_not_results() {
    let dir = scratch();
    std::fs::write(dir.path().join("keep.txt"), "mine").unwrap();
    std::fs::create_dir(dir.path().join("notes")).unwrap();
    std::fs::write(dir.path().join("notes/a.txt"), "mine too").unwrap();
    let sweep = fixture("small-sweep.toml");
    for out in [".", "notes"] {
        let o = run_in(dir.path(), &["run", &sweep, "--out", out, "--force", "-q", "--samples", "4"]);
        assert_eq!(o.status.code(), Some(2), "{out}: {}", stderr(&o));
        assert!(stderr(&o).contains("is not an eha-sweep results folder"), "{out}: {}", stderr(&o));
    }
    assert_eq!(std::fs::read_to_string(dir.path().join("keep.txt")).unwrap(), "mine");
    assert_eq!(std::fs::read_to_string(dir.path().join("notes/a.txt")).unwrap(), "mine too");
    // A results folder is replaced, as before.
    let o = run_in(dir.path(), &["run", &sweep, "--out", "r", "-q", "--samples", "4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run_in(dir.path(), &["run", &sweep, "--out", "r", "--force", "-q", "--samples", "5"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Under load (issue 19): eight runs at once on the machine's cores, six
/// into folders of their own, two aimed at the same folder, two of the six
/// killed (SIGKILL) at different times and then resumed (or run again
/// where they died before their first checkpoint). Every folder ends
/// whole and equal to a quiet run's, the second job on the shared folder
/// is refused cleanly (exit 2), and nothing panics or is left behind.
#[test]
fn eight_runs_at_once_end_whole_and_equal_to_a_quiet_run() {
    let dir = scratch();
    let sweep = fixture("resume-sweep.toml");
    let o = run_in(dir.path(), &["run", &sweep, "--out", "quiet", "-q"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let outs = ["a", "b", "c", "d", "e", "f", "shared", "shared"];
    let mut children: Vec<std::process::Child> = outs
        .iter()
        .map(|out| {
            crate::common::bin()
                .current_dir(dir.path())
                .args(["run", &sweep, "--out", out, "-q", "--chunk", "32", "--checkpoint-every", "0"])
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for (k, delay_ms) in [(1, 900), (4, 700)] {
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let _ = children[k].kill();
    }
    let mut shared = Vec::new();
    for (k, child) in children.into_iter().enumerate() {
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!err.contains("panicked"), "{}: {err}", outs[k]);
        if outs[k] == "shared" {
            shared.push((o.status.code(), err));
        } else if k != 1 && k != 4 {
            assert!(o.status.success(), "{}: {err}", outs[k]);
        }
    }
    // One of the two on the shared folder wrote it; the other was refused
    // (busy while the first wrote it, or the folder existed by then).
    shared.sort_by_key(|s| s.0);
    assert_eq!(shared[0].0, Some(0), "{shared:?}");
    assert_eq!(shared[1].0, Some(2), "{shared:?}");
    assert!(
        shared[1].1.contains("another eha-sweep job is writing") || shared[1].1.contains("the results folder exists"),
        "{}",
        shared[1].1
    );
    // The killed runs: resumed from their checkpoint, or run again.
    for out in ["b", "e"] {
        if dir.path().join(out).exists() {
            continue;
        }
        let checkpoint = dir.path().join(format!(".{out}.incomplete/checkpoint.json")).exists();
        let mut args = vec!["run", sweep.as_str(), "--out", out, "-q", "--chunk", "32"];
        if checkpoint {
            args.push("--resume");
        }
        let o = run_in(dir.path(), &args);
        assert!(o.status.success(), "{out} (resume: {checkpoint}): {}", stderr(&o));
    }
    for out in ["a", "b", "c", "d", "e", "f", "shared"] {
        same_files(&dir.path().join(out), &dir.path().join("quiet"));
    }
    let left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".incomplete"))
        .collect();
    assert!(left.is_empty(), "staging folders left: {left:?}");
}
