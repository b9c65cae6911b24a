//! The sweep jobs behind `run` and `merge`: write a results folder from a
//! plan, a backend and the rows, atomically.

use crate::engine::bands::Bands;
use crate::engine::driver::{read_variants, run_plan, variants_header, variants_rows, Plan, Row, Shard};
use crate::engine::Backend;
use crate::input::case::Case;
use crate::input::sweep::SweepSpec;
use crate::input::InputError;
use crate::io::folder::{self as output, OutputDir};
use crate::io::report::{self, Stats};
use crate::model::EHA_NODES;
use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The files of a complete sweep folder.
pub const SWEEP_FILES: &[&str] = &[
    "variants.csv",
    "summary.csv",
    "exceedance.csv",
    "sensitivity.csv",
    "bands.csv",
    "bands.png",
    "bands.svg",
    "peaks_histogram.png",
    "peaks_histogram.svg",
    "tornado.png",
    "tornado.svg",
    "report.html",
    "manifest.json",
];

/// Overrides of the sweep file from the command line.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub samples: Option<u64>,
    pub seed: Option<u64>,
}

/// Load a sweep file and apply the overrides, all checked.
pub fn load_sweep(path: &Path, ov: &Overrides) -> Result<(Case, SweepSpec), InputError> {
    let case = Case::load(path)?;
    let mut spec = SweepSpec::parse(&case)?;
    if let Some(n) = ov.samples {
        spec.samples = n;
        spec.check_samples("command line", "--samples")?;
    }
    if let Some(s) = ov.seed {
        spec.seed = s;
    }
    Ok((case, spec))
}

/// What a finished run reports.
pub struct RunReport {
    pub out: PathBuf,
    pub stats: Option<Stats>,
    pub failed: usize,
    pub runs: usize,
    pub wall_s: f64,
    pub variant_steps_per_s: f64,
    pub fallback_chunks: Vec<String>,
}

fn manifest(plan: &Plan, backend: &str, adapter: &str, extra: Vec<(&str, Value)>) -> String {
    let mut m = output::manifest_base(&plan.case, "run");
    m.insert("seed".into(), json!(plan.spec.seed));
    m.insert("samples".into(), json!(plan.spec.samples));
    m.insert("runs".into(), json!(plan.total_runs()));
    m.insert("method".into(), json!(plan.spec.method.name()));
    m.insert("confidence".into(), json!(plan.spec.confidence));
    m.insert("coverage".into(), json!(plan.spec.coverage));
    m.insert(
        "uncertain".into(),
        Value::Array(
            plan.spec
                .uncertain
                .iter()
                .map(|u| json!({"parameter": u.key, "distribution": format!("{:?}", u.dist)}))
                .collect(),
        ),
    );
    m.insert(
        "limits_c".into(),
        Value::Object(plan.spec.limits.iter().map(|(_, n, l)| (n.clone(), json!(l))).collect()),
    );
    m.insert("backend".into(), json!(backend));
    m.insert("adapter".into(), json!(adapter));
    m.insert("integrator".into(), json!(plan.case.simulation.integrator.name()));
    m.insert("dt_s".into(), json!(plan.dt));
    m.insert("steps".into(), json!(plan.steps()));
    m.insert("band_interval_s".into(), json!(plan.spec.band_interval_s));
    m.insert(
        "shard".into(),
        json!({"k": plan.shard.k, "n": plan.shard.n, "first_run": plan.range.start, "end_run": plan.range.end}),
    );
    for (k, v) in extra {
        m.insert(k.into(), v);
    }
    serde_json::to_string_pretty(&Value::Object(m)).expect("plain JSON") + "\n"
}

/// Write the statistics, figures and report of a complete sweep.
fn write_complete(
    dir: &OutputDir,
    plan: &Plan,
    rows: &[Row],
    bands: &Bands,
    info: &[(String, String)],
) -> Result<Stats> {
    let stats = report::compute(plan, rows);
    let conf = plan.spec.confidence;
    let files = vec![
        ("summary.csv", report::summary_csv(&stats, conf)),
        ("exceedance.csv", report::exceedance_csv(&stats, conf, plan.spec.coverage)),
        ("sensitivity.csv", report::sensitivity_csv(plan, &stats)),
        ("bands.csv", report::bands_csv(plan, bands)),
    ];
    for (name, text) in &files {
        dir.write(name, text)?;
    }
    report::figures(dir.path(), plan, rows, &stats, bands).map_err(anyhow::Error::msg)?;
    dir.write("report.html", report::report_html(plan, &stats, &files, dir.path(), info))?;
    Ok(stats)
}

/// How `run` treats its results folder.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunOptions {
    pub force: bool,
    pub quiet: bool,
    /// Continue the interrupted run in the staging folder.
    pub resume: bool,
    /// Variants per chunk (None: the backend's choice).
    pub chunk: Option<usize>,
    /// Least time between checkpoints (s); 0 = after every chunk.
    pub checkpoint_every_s: f64,
}

/// FNV-1a, to fingerprint what a checkpoint belongs to.
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// What must not change between an interrupted run and its resumption.
fn fingerprint(plan: &Plan, backend: &dyn Backend) -> String {
    format!(
        "{:016x}",
        fnv1a(&format!(
            "{}|{}|{}|{}|{}|{}/{}|{}|{}",
            plan.case.text,
            plan.spec.seed,
            plan.spec.samples,
            plan.spec.method.name(),
            plan.dt,
            plan.shard.k,
            plan.shard.n,
            backend.name(),
            env!("CARGO_PKG_VERSION")
        ))
    )
}

/// Run a planned sweep (or one shard of it) on `backend` into `out`,
/// checkpointing finished chunks so that an interrupted run can resume.
pub fn run_sweep(plan: &Plan, backend: &dyn Backend, out: &Path, opts: RunOptions) -> Result<RunReport> {
    let dir = OutputDir::resumable(out, opts.force, opts.resume)?;
    let csv_path = dir.path().join("variants.csv");
    let print = fingerprint(plan, backend);
    let mut resumed_rows = 0;
    let mut earlier_fallback: Vec<String> = Vec::new();
    // The band file of the latest checkpoint.
    let mut last_bands: Option<String> = None;
    let resume = if opts.resume {
        let cp_path = dir.path().join("checkpoint.json");
        let cp: Value = serde_json::from_str(&std::fs::read_to_string(&cp_path)?)
            .with_context(|| format!("{}: unreadable checkpoint", cp_path.display()))?;
        if cp["fingerprint"].as_str() != Some(print.as_str()) {
            bail!(InputError::flag(
                "--resume",
                format!(
                    "the checkpoint in {} is of another sweep, seed, sample count, shard or backend",
                    dir.path().display()
                )
            ));
        }
        let bytes = cp["csv_bytes"].as_u64().unwrap_or(0);
        let f = std::fs::OpenOptions::new().write(true).open(&csv_path)?;
        f.set_len(bytes)?;
        drop(f);
        let rows = read_variants(&csv_path, &plan.spec).map_err(anyhow::Error::msg)?;
        if rows.len() as u64 != cp["rows"].as_u64().unwrap_or(u64::MAX) {
            bail!("{}: the checkpoint and variants.csv disagree; run without --resume", dir.path().display());
        }
        let bands_name = cp["bands"].as_str().unwrap_or("bands.bin").to_string();
        let mut bf = std::fs::File::open(dir.path().join(&bands_name))?;
        last_bands = Some(bands_name);
        let bands = Bands::read_from(&mut bf).map_err(anyhow::Error::msg)?;
        earlier_fallback = cp["fallback_chunks"]
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_str().map(str::to_string)).collect())
            .unwrap_or_default();
        resumed_rows = rows.len();
        Some(crate::engine::driver::Resume { rows, bands })
    } else {
        None
    };
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&csv_path)
        .with_context(|| csv_path.display().to_string())?;
    let mut csv = std::io::BufWriter::new(file);
    if resume.is_none() {
        csv.write_all(variants_header(&plan.spec).as_bytes())?;
    }
    let bar = progress_bar(plan.range.len() as u64, opts.quiet);
    let mut rows_done = resumed_rows;
    let mut last_cp = Instant::now();
    let outcome = crate::engine::driver::run_plan_from(
        plan,
        backend,
        resume,
        opts.chunk,
        |rows, bands, fallback| {
            csv.write_all(variants_rows(rows).as_bytes())?;
            rows_done += rows.len();
            if last_cp.elapsed().as_secs_f64() >= opts.checkpoint_every_s && rows_done < plan.range.len() {
                csv.flush()?;
                let bytes = csv.get_ref().metadata()?.len();
                // The bands of this checkpoint go to a file of their own, named
                // in the checkpoint: a kill between the two writes leaves the
                // previous checkpoint and its own bands intact.
                let mut buf = Vec::new();
                bands.write_to(&mut buf)?;
                let bands_name = format!("bands-{rows_done}.bin");
                dir.write_atomic(&bands_name, buf).map_err(std::io::Error::other)?;
                let all_fallback: Vec<&String> = earlier_fallback.iter().chain(fallback).collect();
                let cp = json!({"fingerprint": print, "rows": rows_done, "csv_bytes": bytes, "bands": bands_name, "fallback_chunks": all_fallback});
                dir.write_atomic("checkpoint.json", cp.to_string()).map_err(std::io::Error::other)?;
                if let Some(old) = last_bands.replace(bands_name) {
                    let _ = std::fs::remove_file(dir.path().join(old));
                }
                last_cp = Instant::now();
            }
            Ok(())
        },
        |n| bar.inc(n),
    )?;
    bar.finish_and_clear();
    csv.flush()?;
    drop(csv);
    let mut outcome = outcome;
    earlier_fallback.append(&mut outcome.fallback_chunks);
    outcome.fallback_chunks = earlier_fallback;
    let _ = std::fs::remove_file(dir.path().join("checkpoint.json"));
    if let Some(b) = last_bands {
        let _ = std::fs::remove_file(dir.path().join(b));
    }
    let failed = outcome.rows.iter().filter(|r| r.failure.is_some()).count();
    let steps = plan.steps() as f64 * (outcome.rows.len() - resumed_rows) as f64;
    let vsps = steps / outcome.wall_s.max(1e-9);
    let adapter = backend.adapter();
    let info = run_info(
        plan,
        &format!("{} ({adapter})", backend.name()),
        format!("{:.2} s ({vsps:.3e} variant-steps/s)", outcome.wall_s),
    );
    let extra = vec![
        ("wall_time_s", json!(outcome.wall_s)),
        ("variant_steps_per_s", json!(vsps)),
        ("failed_variants", json!(failed)),
        ("fallback_chunks", json!(outcome.fallback_chunks)),
        ("partial", json!(!plan.shard.is_whole())),
    ];
    let stats = if plan.shard.is_whole() {
        let s = write_complete(&dir, plan, &outcome.rows, &outcome.bands, &info)?;
        dir.write("manifest.json", manifest(plan, backend.name(), &adapter, with_files(extra, SWEEP_FILES)))?;
        Some(s)
    } else {
        let mut buf = Vec::new();
        outcome.bands.write_to(&mut buf)?;
        dir.write("bands.bin", buf)?;
        dir.write(
            "manifest.json",
            manifest(
                plan,
                backend.name(),
                &adapter,
                with_files(extra, &["variants.csv", "bands.bin", "manifest.json"]),
            ),
        )?;
        None
    };
    let out = dir.commit()?;
    Ok(RunReport {
        out,
        stats,
        failed,
        runs: outcome.rows.len(),
        wall_s: outcome.wall_s,
        variant_steps_per_s: vsps,
        fallback_chunks: outcome.fallback_chunks,
    })
}

/// The "Run" table of `report.html`.
fn run_info(plan: &Plan, backend: &str, wall: String) -> Vec<(String, String)> {
    let sp = &plan.spec;
    vec![
        ("sweep file".to_string(), plan.case.file.clone()),
        (
            "method, samples, seed".to_string(),
            format!("{}, {} ({} runs), {}", sp.method.name(), sp.samples, plan.total_runs(), sp.seed),
        ),
        ("backend".to_string(), backend.to_string()),
        (
            "integrator".to_string(),
            format!("{}, dt = {} s, {} steps", plan.case.simulation.integrator.name(), plan.dt, plan.steps()),
        ),
        ("wall time".to_string(), wall),
    ]
}

fn with_files<'a>(mut extra: Vec<(&'a str, Value)>, files: &[&str]) -> Vec<(&'a str, Value)> {
    extra.push(("files", json!(files)));
    extra
}

fn progress_bar(total: u64, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} variants  {per_sec}  eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// Join shard folders into the files an unsharded run writes.
pub fn merge(dirs: &[PathBuf], out: &Path, force: bool) -> Result<RunReport> {
    if dirs.is_empty() {
        bail!(InputError::flag("DIR", "give the shard folders to merge"));
    }
    let mut shards = Vec::new();
    for d in dirs {
        let mpath = d.join("manifest.json");
        let text = std::fs::read_to_string(&mpath)
            .map_err(|e| InputError::new(&mpath.display().to_string(), "", format!("cannot read: {e}")))?;
        let m: Value = serde_json::from_str(&text)
            .map_err(|e| InputError::new(&mpath.display().to_string(), "", format!("not a manifest: {e}")))?;
        shards.push((d.clone(), m));
    }
    shards.sort_by_key(|(_, m)| m["shard"]["k"].as_u64().unwrap_or(0));
    let first = &shards[0].1;
    let same = |key: &str| shards.iter().all(|(_, m)| m[key] == first[key]);
    for key in ["sweep_file_text", "seed", "samples", "method", "dt_s", "runs"] {
        if !same(key) {
            bail!(InputError::new("merge", key, "the shards come from different sweeps (or flags): this key differs"));
        }
    }
    let n = first["shard"]["n"].as_u64().unwrap_or(0);
    let mut ks: Vec<u64> = shards.iter().map(|(_, m)| m["shard"]["k"].as_u64().unwrap_or(0)).collect();
    if shards.iter().any(|(_, m)| m["shard"]["n"].as_u64() != Some(n)) {
        bail!(InputError::new("merge", "shard", "the shards were cut for different N"));
    }
    ks.sort_unstable();
    if ks != (1..=n).collect::<Vec<_>>() {
        bail!(InputError::new("merge", "shard", format!("need each of the shards 1..={n} once, got {ks:?}")));
    }
    // Re-make the plan from the sweep file as it was run.
    let file = first["sweep_file"].as_str().unwrap_or("sweep.toml").to_string();
    let text = first["sweep_file_text"].as_str().unwrap_or_default();
    let case = Case::parse(&file, text)?;
    let mut spec = SweepSpec::parse(&case)?;
    spec.samples = first["samples"].as_u64().unwrap_or(spec.samples);
    spec.seed = first["seed"].as_u64().unwrap_or(spec.seed);
    let mut case = case;
    // The step the shards used (an automatic step is the same for all).
    case.simulation.dt_s = first["dt_s"].as_f64();
    let plan = Plan::new(case, spec, Shard::WHOLE)?;
    let mut rows = Vec::with_capacity(plan.total_runs());
    let mut bands: Option<Bands> = None;
    for (d, _) in &shards {
        let r = read_variants(&d.join("variants.csv"), &plan.spec).map_err(anyhow::Error::msg)?;
        rows.extend(r);
        let mut f = std::fs::File::open(d.join("bands.bin")).with_context(|| format!("{}/bands.bin", d.display()))?;
        let b = Bands::read_from(&mut f).map_err(|e| anyhow::anyhow!("{}/bands.bin: {e}", d.display()))?;
        match &mut bands {
            None => bands = Some(b),
            Some(acc) => acc.merge(&b).map_err(anyhow::Error::msg)?,
        }
    }
    if rows.iter().enumerate().any(|(i, r)| r.index != i as u64) || rows.len() != plan.total_runs() {
        bail!("the shards' variants do not tile 0..{}: a shard folder is incomplete", plan.total_runs());
    }
    let bands = bands.expect("at least one shard");
    let dir = OutputDir::create(out, force)?;
    let mut text = variants_header(&plan.spec);
    text.push_str(&variants_rows(&rows));
    dir.write("variants.csv", text)?;
    let wall: f64 = shards.iter().map(|(_, m)| m["wall_time_s"].as_f64().unwrap_or(0.0)).sum();
    let backend = first["backend"].as_str().unwrap_or("cpu").to_string();
    let adapter = first["adapter"].as_str().unwrap_or("").to_string();
    let failed = rows.iter().filter(|r| r.failure.is_some()).count();
    let vsps = plan.steps() as f64 * rows.len() as f64 / wall.max(1e-9);
    let info = run_info(&plan, &format!("{backend} ({adapter})"), format!("{wall:.2} s summed over {n} shards"));
    let stats = write_complete(&dir, &plan, &rows, &bands, &info)?;
    let fallback: Vec<Value> =
        shards.iter().flat_map(|(_, m)| m["fallback_chunks"].as_array().cloned().unwrap_or_default()).collect();
    let extra = vec![
        ("wall_time_s", json!(wall)),
        ("variant_steps_per_s", json!(vsps)),
        ("failed_variants", json!(failed)),
        ("fallback_chunks", Value::Array(fallback.clone())),
        ("partial", json!(false)),
        ("merged_from", json!(dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>())),
    ];
    let mut manifest_text = manifest(&plan, &backend, &adapter, with_files(extra, SWEEP_FILES));
    manifest_text = manifest_text.replace("\"command\": \"run\"", "\"command\": \"merge\"");
    dir.write("manifest.json", manifest_text)?;
    let out = dir.commit()?;
    Ok(RunReport {
        out,
        stats: Some(stats),
        failed,
        runs: rows.len(),
        wall_s: wall,
        variant_steps_per_s: vsps,
        fallback_chunks: fallback.iter().filter_map(|v| v.as_str().map(str::to_string)).collect(),
    })
}

/// The short table printed at the end of a run.
pub fn print_table(plan_limits: &[(usize, String, f64)], s: &Stats) {
    println!("{:<18} {:>9} {:>9} {:>9} {:>12} {:>10}", "node", "p50 C", "p99 C", "max C", "P(exceed)", "margin K");
    for (k, n) in s.nodes.iter().enumerate() {
        let p50 = n.pct[2].0;
        let p99 = n.pct[4].0;
        let (pe, margin) = match plan_limits.iter().position(|l| l.0 == k) {
            Some(j) => {
                let e = &s.exceedance[j];
                (
                    format!("{:.2e}", e.probability),
                    e.wilks.map(|(_, b)| format!("{:.2}", e.limit_c - b)).unwrap_or("-".into()),
                )
            }
            None => ("-".into(), "-".into()),
        };
        println!("{:<18} {:>9.2} {:>9.2} {:>9.2} {:>12} {:>10}", EHA_NODES[k], p50, p99, n.max, pe, margin);
    }
    if s.failed > 0 {
        println!("{} variants failed and are left out of the statistics (see status in variants.csv)", s.failed);
    }
}

/// The largest difference between two backends in one output column.
#[derive(Clone, Debug)]
pub struct ColumnDiff {
    pub column: String,
    pub max_abs: f64,
    pub max_rel: f64,
    pub variant: u64,
    /// Whether the tolerance applies (temperatures) or the column is only
    /// reported (times, which can jump a step on a flat peak).
    pub checked: bool,
}

/// Compare the rows of the same variants from two backends.
pub fn compare_rows(a: &[Row], b: &[Row], limits: &[(usize, String, f64)]) -> Vec<ColumnDiff> {
    let mut cols: Vec<ColumnDiff> = Vec::new();
    let mut push = |name: String, checked: bool, get: &dyn Fn(&Row) -> f64| {
        let mut d = ColumnDiff { column: name, max_abs: 0.0, max_rel: 0.0, variant: 0, checked };
        for (x, y) in a.iter().zip(b) {
            if x.failure.is_some() || y.failure.is_some() {
                continue;
            }
            let (u, v) = (get(x), get(y));
            if u.is_nan() && v.is_nan() {
                continue;
            }
            let abs = if u.is_nan() != v.is_nan() { f64::INFINITY } else { (u - v).abs() };
            if abs > d.max_abs {
                d.max_abs = abs;
                d.max_rel = abs / u.abs().max(v.abs()).max(1e-12);
                d.variant = x.index;
            }
        }
        cols.push(d);
    };
    for (k, node) in EHA_NODES.iter().enumerate() {
        push(format!("peak_{node}_c"), true, &|r: &Row| r.peak_c[k]);
        push(format!("final_{node}_c"), true, &|r: &Row| r.final_c[k]);
        push(format!("t_peak_{node}_s"), false, &|r: &Row| r.t_peak_s[k]);
    }
    for (j, (_, node, _)) in limits.iter().enumerate() {
        push(format!("t_cross_{node}_s"), false, &|r: &Row| r.cross_s[j]);
    }
    cols
}

/// Run the plan on two backends and compare; returns the per-column
/// differences, the two status mismatches, and each backend's wall time.
pub fn verify(plan: &Plan, gpu: &dyn Backend, cpu: &dyn Backend) -> Result<(Vec<ColumnDiff>, usize, f64, f64)> {
    let a = run_plan(plan, gpu, |_| Ok(()), |_| {})?;
    let b = run_plan(plan, cpu, |_| Ok(()), |_| {})?;
    let mismatched = a.rows.iter().zip(&b.rows).filter(|(x, y)| x.failure.is_some() != y.failure.is_some()).count();
    Ok((compare_rows(&a.rows, &b.rows, &plan.spec.limits), mismatched, a.wall_s, b.wall_s))
}
