//! The sweep jobs behind `run`, `merge` and `verify`: from a checked plan
//! and a backend to a results folder, atomically and one job at a time.

use crate::engine::bands::Bands;
use crate::engine::driver::{run_plan_alone, run_plan_from, Resume};
use crate::engine::plan::{Plan, Shard};
use crate::engine::row::{columns, Quantity, Row};
use crate::engine::Backend;
use crate::input::case::{relabel, Case, Override};
use crate::input::sweep::{Limit, SweepSpec};
use crate::input::InputError;
use crate::io::folder::OutputDir;
use crate::io::manifest::{Body, Checkpoint, FolderCommand, Header, Manifest, ShardRecord, SweepBody, UncertainRecord};
use crate::io::variants::{read_variants, variants_csv, VariantsWriter};
use crate::io::{figures, report, tables};
use crate::jobs::error::{JobError, Result};
use crate::jobs::identity::StudyIdentity;
use crate::stats::sweep::{self as sweep_stats, Stats};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Values from the command line that replace the sweep file's, set into
/// the file's table before it is checked (so they pass the same checks).
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    pub samples: Option<u64>,
    pub seed: Option<u64>,
    pub t_end_s: Option<f64>,
    pub dt_s: Option<f64>,
    pub integrator: Option<String>,
}

impl Overrides {
    fn entries(&self) -> Result<Vec<Override>, InputError> {
        let int = |flag: &str, v: u64| {
            i64::try_from(v).map(toml::Value::Integer).map_err(|_| InputError::flag(flag, format!("{v}: too large")))
        };
        let mut out = Vec::new();
        if let Some(n) = self.samples {
            out.push(Override { section: "sweep", key: "samples", value: int("--samples", n)?, flag: "--samples" });
        }
        if let Some(s) = self.seed {
            out.push(Override { section: "sweep", key: "seed", value: int("--seed", s)?, flag: "--seed" });
        }
        if let Some(t) = self.t_end_s {
            out.push(Override { section: "simulation", key: "t_end_s", value: toml::Value::Float(t), flag: "--t-end" });
        }
        if let Some(h) = self.dt_s {
            out.push(Override { section: "simulation", key: "dt_s", value: toml::Value::Float(h), flag: "--dt" });
        }
        if let Some(i) = &self.integrator {
            out.push(Override {
                section: "simulation",
                key: "integrator",
                value: toml::Value::String(i.clone()),
                flag: "--integrator",
            });
        }
        Ok(out)
    }
}

/// Load a sweep file with the overrides set into it, all checked.
pub fn load_sweep(path: &Path, ov: &Overrides) -> Result<(Case, SweepSpec), InputError> {
    let file = path.display().to_string();
    let text = crate::input::read_input_file(path)?;
    parse_sweep(&file, &text, ov)
}

/// [`load_sweep`] on text already read.
pub fn parse_sweep(file: &str, text: &str, ov: &Overrides) -> Result<(Case, SweepSpec), InputError> {
    let entries = ov.entries()?;
    let case = Case::parse_with(file, text, &entries)?;
    let spec = SweepSpec::parse(&case).map_err(|e| relabel(e, file, &entries))?;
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
    /// Seconds spent on the statistics, figures, report and manifest after
    /// the variants were integrated.
    pub tail_s: f64,
}

/// The manifest of a run (or a merge) of `plan`; its outcome (failures,
/// fallbacks, throughput, files, wall time) is set when it is written.
fn manifest(plan: &Plan, command: FolderCommand, backend: &str, adapter: &str) -> (Header, SweepBody) {
    let header = Header::of(&plan.case, command, backend, plan.dt, plan.steps());
    let body = SweepBody {
        adapter: adapter.to_string(),
        band_interval_s: plan.spec.band_interval_s,
        confidence: plan.spec.confidence,
        coverage: plan.spec.coverage,
        failed_variants: 0,
        fallback_chunks: Vec::new(),
        limits_c: plan.spec.limits.iter().map(|l| (l.node.clone(), l.limit_c)).collect(),
        merged_from: None,
        method: plan.spec.method,
        model: plan.model().name().to_string(),
        partial: !plan.shard.is_whole(),
        runs: plan.total_runs(),
        samples: plan.spec.samples,
        seed: plan.spec.seed,
        shard: ShardRecord { end_run: plan.range.end, first_run: plan.range.start, k: plan.shard.k, n: plan.shard.n },
        step_accuracy: crate::io::manifest::StepAccuracy::of(&plan.step_check),
        uncertain: UncertainRecord::all(&plan.spec.uncertain),
        variant_steps_per_s: 0.0,
    };
    (header, body)
}

/// Write the statistics, figures and report of a complete sweep.
fn write_complete(
    dir: &OutputDir,
    plan: &Plan,
    rows: &[Row],
    bands: &Bands,
    info: &[(String, String)],
    backend: &dyn Backend,
) -> Result<Stats> {
    let mut stats = sweep_stats::compute(plan, rows);
    let mut info = info.to_vec();
    if let crate::input::sensitivity::Shapley::Permutation { permutations } = plan.spec.shapley {
        let cpu = crate::engine::cpu::CpuBackend::default();
        let (effects, cost) = crate::jobs::shapley::permutation_effects(plan, backend, Some(&cpu), permutations)?;
        stats.shapley = Some(effects);
        // The permutation design runs its own variants: the reader sees
        // their time beside the sweep's, not hidden in it.
        info.push((
            "wall time of the Shapley permutations".to_string(),
            format!("{:.2} s for {} runs of their own", cost.wall_s, cost.runs),
        ));
    }
    let summary = tables::summary(&stats);
    let exceedance = tables::exceedance(&stats);
    let sensitivity = tables::sensitivity(&stats);
    let band_table = tables::bands(&plan.model().nodes(), &plan.band_times, bands);
    let named = [
        ("summary.csv", &summary),
        ("exceedance.csv", &exceedance),
        ("sensitivity.csv", &sensitivity),
        ("bands.csv", &band_table),
    ];
    for (name, table) in &named {
        dir.write(name, table.to_csv())?;
    }
    let mut figs = figures::figures(plan, rows, &stats, bands)?;
    let time_table = extra_sensitivity(plan, rows, &mut figs)?;
    if let Some(t) = &time_table {
        dir.write("sensitivity_time.csv", t.to_csv())?;
    }
    for f in &figs {
        dir.write(&format!("{}.png", f.stem), &f.png)?;
        dir.write(&format!("{}.svg", f.stem), &f.svg)?;
    }
    dir.write("report.html", report::report_html(plan, &stats, &dir.data_files(), &figs, &info))?;
    Ok(stats)
}

/// The figures (and `sensitivity_time.csv`'s table) of issue 13: the
/// convergence of a Saltelli sweep's indices, the indices over time where
/// the sweep asks.
fn extra_sensitivity(
    plan: &Plan,
    rows: &[Row],
    figs: &mut Vec<crate::io::plot::Figure>,
) -> Result<Option<tables::Table>> {
    use crate::io::sensitivity as sens;
    if plan.spec.method == crate::sampling::Method::Saltelli {
        let stages = sweep_stats::sobol_convergence(plan, rows);
        let k = sweep_stats::focus_node(plan, rows);
        if !stages.is_empty() {
            figs.push(sens::convergence_figure(plan, k, &stages)?);
        }
    }
    if !plan.spec.time_resolved {
        return Ok(None);
    }
    let ti = crate::jobs::time_sensitivity::time_indices(plan, rows)?;
    figs.push(sens::sensitivity_time_figure(plan, &ti)?);
    Ok(Some(sens::sensitivity_time(plan, &ti)))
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

/// The rows, bands and notes of an interrupted run, from its checkpoint.
fn read_checkpoint(dir: &OutputDir, plan: &Plan, now: &StudyIdentity, print: &str) -> Result<(Checkpoint, Resume)> {
    let cp = Checkpoint::read(&dir.path().join("checkpoint.json")).map_err(|e| JobError::failed(e.to_string()))?;
    if cp.fingerprint != print {
        // Name the field of the study that changed, where the checkpoint
        // records the study; else it is the seed, samples, shard or backend.
        let changed = cp.study.as_ref().and_then(|then| {
            let was = StudyIdentity { study: then.clone(), ..now.clone() };
            was.difference(now).map(|d| (d.key, d.was, d.is))
        });
        let why = match changed {
            Some((key, was, is)) => format!(
                "`{key}` is {was} in the checkpoint and {is} now (the sweep file or a base case it inherits changed)"
            ),
            None => "its seed, sample count, shard, step or backend differ from this run's".to_string(),
        };
        return Err(JobError::from(InputError::flag(
            "--resume",
            format!("the checkpoint in {} is of another study: {why}", dir.path().display()),
        )));
    }
    dir.truncate("variants.csv", cp.csv_bytes)?;
    let rows = read_variants(&dir.path().join("variants.csv"), plan.model(), &plan.spec)
        .map_err(|e| JobError::failed(e.to_string()))?;
    if rows.len() != cp.rows {
        return Err(JobError::failed(format!(
            "{}: the checkpoint and variants.csv disagree; run without --resume",
            dir.path().display()
        )));
    }
    let mut bf = std::fs::File::open(dir.path().join(&cp.bands))?;
    let bands = Bands::read_from(&mut bf).map_err(|e| JobError::failed(format!("{}: {e}", cp.bands)))?;
    Ok((cp, Resume { rows, bands }))
}

/// Run a planned sweep (or one shard of it) on `backend` into `out`,
/// checkpointing finished chunks so that an interrupted run can resume.
/// A chunk the backend fails twice is computed on `fallback`.
/// Long: the run's one sequence under one staging folder (resume, stream the rows, checkpoint, statistics and
/// files, manifest, commit); each step that stands alone is a helper.
pub fn run_sweep(
    plan: &Plan,
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
    out: &Path,
    opts: RunOptions,
) -> Result<RunReport> {
    let dir = OutputDir::resumable(out, opts.force, opts.resume)?;
    // The resolved study, once: the fingerprint and every checkpoint carry it.
    let identity = StudyIdentity::of_plan(plan);
    let study = identity.study.clone();
    let print = identity.fingerprint((plan.shard.k, plan.shard.n), backend.name());
    let (mut earlier_fallback, mut last_bands, resume) = if opts.resume {
        let (cp, r) = read_checkpoint(&dir, plan, &identity, &print)?;
        (cp.fallback_chunks, Some(cp.bands), Some(r))
    } else {
        (Vec::new(), None, None)
    };
    let resumed_rows = resume.as_ref().map_or(0, |r| r.rows.len());
    let file = dir.append("variants.csv")?;
    let mut csv = VariantsWriter::new(std::io::BufWriter::new(file), plan.model(), &plan.spec, resume.is_none())?;
    let bar = progress_bar(plan.range.len() as u64, opts.quiet);
    let mut rows_done = resumed_rows;
    let mut last_cp = Instant::now();
    let outcome = run_plan_from(
        plan,
        backend,
        fallback,
        resume,
        opts.chunk,
        |rows, bands, fallback| {
            csv.write(rows)?;
            rows_done += rows.len();
            // The last chunk always checkpoints: a run stopped while it
            // writes the statistics resumes there, not from the start.
            let last = rows_done == plan.range.len();
            if last || last_cp.elapsed().as_secs_f64() >= opts.checkpoint_every_s {
                csv.flush()?;
                let csv_bytes = dir.size("variants.csv").map_err(std::io::Error::other)?;
                // The bands of this checkpoint go to a file of their own, named
                // in the checkpoint: a kill between the two writes leaves the
                // previous checkpoint and its own bands intact.
                let mut buf = Vec::new();
                bands.write_to(&mut buf)?;
                let bands_name = format!("bands-{rows_done}.bin");
                dir.write_atomic(&bands_name, buf).map_err(std::io::Error::other)?;
                let cp = Checkpoint {
                    bands: bands_name.clone(),
                    csv_bytes,
                    fallback_chunks: earlier_fallback.iter().chain(fallback).cloned().collect(),
                    fingerprint: print.clone(),
                    rows: rows_done,
                    study: Some(study.clone()),
                };
                dir.write_atomic("checkpoint.json", cp.to_json()).map_err(std::io::Error::other)?;
                if let Some(old) = last_bands.replace(bands_name) {
                    dir.remove(&old);
                }
                last_cp = Instant::now();
            }
            Ok(())
        },
        |n| bar.inc(n),
    )?;
    bar.finish_and_clear();
    csv.into_inner()?;
    let mut outcome = outcome;
    earlier_fallback.append(&mut outcome.fallback_chunks);
    outcome.fallback_chunks = earlier_fallback;
    let failed = outcome.rows.iter().filter(|r| r.failure.is_some()).count();
    let steps = plan.steps() as f64 * (outcome.rows.len() - resumed_rows) as f64;
    let vsps = steps / outcome.wall_s.max(1e-9);
    let adapter = backend.adapter();
    let info = run_info(
        plan,
        &format!("{} ({adapter})", backend.name()),
        format!("{:.2} s ({vsps:.3e} variant-steps/s)", outcome.wall_s),
    );
    let whole = plan.shard.is_whole();
    let (mut header, mut body) = manifest(plan, FolderCommand::Run, backend.name(), &adapter);
    header.wall_time_s = outcome.wall_s;
    body.variant_steps_per_s = vsps;
    body.failed_variants = failed;
    body.fallback_chunks = outcome.fallback_chunks.clone();
    let tail = Instant::now();
    let stats = if whole {
        Some(write_complete(&dir, plan, &outcome.rows, &outcome.bands, &info, backend)?)
    } else {
        let mut buf = Vec::new();
        outcome.bands.write_to(&mut buf)?;
        dir.write("bands.bin", buf)?;
        None
    };
    header.files = dir.listing("manifest.json");
    dir.write("manifest.json", Manifest { header, body: Body::Sweep(body) }.to_json())?;
    // Every file is written: the checkpoint and its bands go only now.
    dir.remove("checkpoint.json");
    if let Some(b) = last_bands {
        dir.remove(&b);
    }
    let out = dir.commit()?;
    Ok(RunReport {
        out,
        stats,
        failed,
        runs: outcome.rows.len(),
        wall_s: outcome.wall_s,
        variant_steps_per_s: vsps,
        fallback_chunks: outcome.fallback_chunks,
        tail_s: tail.elapsed().as_secs_f64(),
    })
}

/// The whole sweep a results folder's manifest records, planned again:
/// the sweep file's text from the manifest (its base files read again from
/// disk), its samples and seed, and the step it ran at.
pub fn plan_of_manifest(dir: &Path, m: &Header, body: &SweepBody) -> Result<Plan> {
    let ov =
        Overrides { samples: Some(body.samples), seed: Some(body.seed), dt_s: Some(m.dt_s), ..Overrides::default() };
    let (case, spec) = study_of_manifest(dir, m, &ov)?;
    Ok(Plan::new(case, spec, Shard::WHOLE)?)
}

/// The study of the results folder `dir` (manifest `m`) with `ov` set
/// into it, read from the input files the manifest records and nothing
/// else: a moved folder, or a sweep file changed since, still gives the
/// study that ran. The network must be the one that ran (a built-in
/// network is this binary's).
pub fn study_of_manifest(dir: &Path, m: &Header, ov: &Overrides) -> Result<(Case, SweepSpec), InputError> {
    let files = m.recorded_inputs(dir)?;
    let (case, spec) = crate::input::from_recorded(files, || parse_sweep(&m.sweep_file, &m.sweep_file_text, ov))?;
    if let Some(net) = &m.network {
        if net.text != case.source.text() {
            return Err(InputError::new(
                &dir.join("manifest.json").display().to_string(),
                "network.text",
                format!(
                    "the study ran another version of {} than this eha-sweep has: use the version it names ({})",
                    net.source, m.version
                ),
            ));
        }
    }
    Ok((case, spec))
}

/// Refuse the folder `dir` (manifest `m`) where the case it ran differs
/// from `plan`'s as resolved now (a base file the sweep inherits changed
/// since), naming the first field that differs.
pub fn check_resolved(dir: &Path, m: &Header, body: &SweepBody, plan: &Plan) -> Result<()> {
    let (header, now) = manifest(plan, FolderCommand::Run, "", "");
    if let Some((key, why)) = first_difference(&resolved(m, body), &resolved(&header, &now)) {
        return Err(JobError::from(InputError::new(
            &dir.join("manifest.json").display().to_string(),
            &key,
            format!(
                "{why}: the folder ran another case than {} resolves to now (a base case it inherits changed)",
                m.sweep_file
            ),
        )));
    }
    Ok(())
}

/// What the resolved case (the sweep file with every base it inherits)
/// puts in a manifest, field by field, as JSON values.
fn resolved(m: &Header, body: &SweepBody) -> Vec<(&'static str, serde_json::Value)> {
    use serde_json::to_value;
    let v = |x: Result<serde_json::Value, serde_json::Error>| x.unwrap_or(serde_json::Value::Null);
    vec![
        ("model", v(to_value(&body.model))),
        ("parameters", v(to_value(&m.parameters))),
        ("fluid", v(to_value(&m.fluid))),
        ("schedule", v(to_value(&m.schedule))),
        ("t_end_s", v(to_value(m.t_end_s))),
        ("integrator", v(to_value(&m.integrator))),
        ("steps", v(to_value(m.steps))),
        ("uncertain", v(to_value(&body.uncertain))),
        ("limits_c", v(to_value(&body.limits_c))),
        ("band_interval_s", v(to_value(body.band_interval_s))),
    ]
}

/// The first field where `a` and `b` differ (an object's first differing
/// key, `parameters.k_fwp`), with both values.
fn first_difference(
    a: &[(&'static str, serde_json::Value)],
    b: &[(&'static str, serde_json::Value)],
) -> Option<(String, String)> {
    for ((key, x), (_, y)) in a.iter().zip(b) {
        if x == y {
            continue;
        }
        if let (Some(xo), Some(yo)) = (x.as_object(), y.as_object()) {
            let keys: std::collections::BTreeSet<&String> = xo.keys().chain(yo.keys()).collect();
            for k in keys {
                let (xv, yv) = (xo.get(k), yo.get(k));
                if xv != yv {
                    let show = |v: Option<&serde_json::Value>| v.map_or("absent".to_string(), |v| v.to_string());
                    return Some((format!("{key}.{k}"), format!("{} in the folder, {} now", show(xv), show(yv))));
                }
            }
        }
        return Some((key.to_string(), format!("{x} in the folder, {y} now")));
    }
    None
}

/// The "Run" table of `report.html`.
fn run_info(plan: &Plan, backend: &str, wall: String) -> Vec<(String, String)> {
    let sp = &plan.spec;
    vec![
        ("sweep file".to_string(), plan.case.file.clone()),
        ("network".to_string(), format!("{} ({} nodes)", plan.model().name(), plan.model().node_count())),
        (
            "method, samples, seed".to_string(),
            format!("{}, {} ({} runs), {}", sp.method.name(), sp.samples, plan.total_runs(), sp.seed),
        ),
        ("backend".to_string(), backend.to_string()),
        ("integrator".to_string(), plan.integrator_text()),
        ("step accuracy".to_string(), plan.step_check.describe()),
        ("wall time".to_string(), wall),
    ]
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
/// Long: one check after another on the shard folders (each with its own message), then the same writing as a
/// run.
pub fn merge(dirs: &[PathBuf], out: &Path, force: bool) -> Result<(RunReport, Vec<Limit>)> {
    if dirs.is_empty() {
        return Err(JobError::from(InputError::flag("DIR", "give the shard folders to merge")));
    }
    crate::io::folder::check_not_input(out, &dirs.iter().map(PathBuf::as_path).collect::<Vec<_>>())?;
    let mut shards = Vec::new();
    for d in dirs {
        let m = Manifest::read(d)?;
        let Body::Sweep(body) = m.body else {
            return Err(JobError::from(InputError::new(
                &d.join("manifest.json").display().to_string(),
                "shard",
                "missing: not a sweep's folder",
            )));
        };
        let shard = body.shard;
        shards.push((d.clone(), (m.header, body), shard));
    }
    shards.sort_by_key(|s| s.2.k);
    let first = shards[0].1.clone();
    // Everything that defines the sweep must be the same in every shard.
    let want = StudyIdentity::of_sweep(&first.0, &first.1);
    for (d, (m, body), _) in &shards {
        if let Some(diff) = want.difference(&StudyIdentity::of_sweep(m, body)) {
            let design = ["seed", "samples", "method", "runs", "dt_s"].contains(&diff.key.as_str());
            let (key, detail) = if design {
                (diff.key.clone(), String::new())
            } else {
                ("study".to_string(), format!(" (`{}` is {} there and {} here)", diff.key, diff.was, diff.is))
            };
            return Err(JobError::from(InputError::new(
                &d.join("manifest.json").display().to_string(),
                &key,
                format!(
                    "differs from {}{detail}: the shards come from different sweeps (or flags)",
                    shards[0].0.display()
                ),
            )));
        }
    }
    let n = shards[0].2.n;
    if shards.iter().any(|s| s.2.n != n) {
        return Err(JobError::from(InputError::new("merge", "shard", "the shards were cut for different N")));
    }
    let ks: Vec<u64> = shards.iter().map(|s| s.2.k).collect();
    if ks != (1..=n).collect::<Vec<_>>() {
        return Err(JobError::from(InputError::new(
            "merge",
            "shard",
            format!("need each of the shards 1..={n} once, got {ks:?}"),
        )));
    }
    // Re-make the plan from the sweep file as it was run, with the step
    // the shards used (an automatic step is the same for all).
    let plan = plan_of_manifest(&shards[0].0, &first.0, &first.1)?;
    for (d, (m, body), _) in &shards {
        check_resolved(d, m, body, &plan)?;
    }
    let dir = OutputDir::create(out, force)?;
    let mut rows = Vec::with_capacity(plan.total_runs());
    let mut bands: Option<Bands> = None;
    for (d, _, _) in &shards {
        let path = d.join("variants.csv");
        let r = read_variants(&path, plan.model(), &plan.spec)
            .map_err(|e| InputError::new(&path.display().to_string(), "", format!("not this sweep's shard: {e}")))?;
        rows.extend(r);
        let mut f = std::fs::File::open(d.join("bands.bin"))
            .map_err(|e| JobError::failed(format!("{}/bands.bin: {e}", d.display())))?;
        let b = Bands::read_from(&mut f).map_err(|e| JobError::failed(format!("{}/bands.bin: {e}", d.display())))?;
        match &mut bands {
            None => bands = Some(b),
            Some(acc) => acc.merge(&b).map_err(|e| JobError::failed(format!("{}/bands.bin: {e}", d.display())))?,
        }
    }
    if rows.iter().enumerate().any(|(i, r)| r.index != i as u64) || rows.len() != plan.total_runs() {
        return Err(JobError::from(InputError::new(
            "merge",
            "shard",
            format!("the shards' variants do not tile 0..{}: a shard folder is incomplete", plan.total_runs()),
        )));
    }
    let bands = bands.expect("at least one shard");
    dir.write("variants.csv", variants_csv(plan.model(), &plan.spec, &rows))?;
    let wall: f64 = shards.iter().map(|s| s.1 .0.wall_time_s).sum();
    // Shards may have run on different backends (GPU f32 and CPU f64 agree
    // within `verify`'s tolerance, not to the bit): the manifest names each.
    let distinct = |v: Vec<String>| {
        v.iter().fold(Vec::<String>::new(), |mut acc, x| {
            if !acc.contains(x) {
                acc.push(x.clone());
            }
            acc
        })
    };
    let backend = distinct(shards.iter().map(|s| s.1 .0.backend.clone()).collect()).join("+");
    let adapter = distinct(shards.iter().map(|s| s.1 .1.adapter.clone()).collect()).join("; ");
    let failed = rows.iter().filter(|r| r.failure.is_some()).count();
    let vsps = plan.steps() as f64 * rows.len() as f64 / wall.max(1e-9);
    let info = run_info(&plan, &format!("{backend} ({adapter})"), format!("{wall:.2} s summed over {n} shards"));
    let stats = write_complete(&dir, &plan, &rows, &bands, &info, &crate::engine::cpu::CpuBackend::default())?;
    let fallback: Vec<String> = shards.iter().flat_map(|s| s.1 .1.fallback_chunks.clone()).collect();
    let (mut header, mut body) = manifest(&plan, FolderCommand::Merge, &backend, &adapter);
    header.files = dir.listing("manifest.json");
    header.wall_time_s = wall;
    body.variant_steps_per_s = vsps;
    body.failed_variants = failed;
    body.fallback_chunks = fallback.clone();
    body.merged_from = Some(dirs.iter().map(|d| d.display().to_string()).collect());
    dir.write("manifest.json", Manifest { header, body: Body::Sweep(body) }.to_json())?;
    let out = dir.commit()?;
    let report = RunReport {
        out,
        stats: Some(stats),
        failed,
        runs: rows.len(),
        wall_s: wall,
        variant_steps_per_s: vsps,
        fallback_chunks: fallback,
        tail_s: 0.0,
    };
    Ok((report, plan.spec.limits.clone()))
}

/// The short table printed at the end of a run.
pub fn print_table(limits: &[Limit], s: &Stats) {
    if s.ok == 0 {
        println!(
            "no variant succeeded ({} failed): there is no statistic; the status column of variants.csv says why each failed",
            s.failed
        );
        return;
    }
    println!("{:<18} {:>9} {:>9} {:>9} {:>12} {:>10}", "node", "p50 C", "p99 C", "max C", "P(exceed)", "margin K");
    let pct = |n: &sweep_stats::NodeSummary, name: &str| n.percentile(name).map_or(f64::NAN, |p| p.value);
    for (k, n) in s.nodes.iter().enumerate() {
        let (pe, margin) = match limits.iter().position(|l| l.index == k) {
            Some(j) => {
                let e = &s.exceedance[j];
                (format!("{:.2e}", e.probability), e.margin().map(|m| format!("{m:.2}")).unwrap_or("-".into()))
            }
            None => ("-".into(), "-".into()),
        };
        println!(
            "{:<18} {:>9.2} {:>9.2} {:>9.2} {:>12} {:>10}",
            n.node,
            pct(n, "p50"),
            pct(n, "p99"),
            n.max,
            pe,
            margin
        );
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

/// Compare the rows of the same variants from two backends, over every
/// output column of `variants.csv`.
pub fn compare_rows(plan: &Plan, a: &[Row], b: &[Row]) -> Vec<ColumnDiff> {
    let mut out = Vec::new();
    for c in columns(plan.model(), &plan.spec) {
        let checked = match c.field.quantity() {
            Quantity::Temperature => true,
            Quantity::Time => false,
            Quantity::Other => continue,
        };
        let mut d = ColumnDiff { column: c.name.clone(), max_abs: 0.0, max_rel: 0.0, variant: 0, checked };
        for (x, y) in a.iter().zip(b) {
            if x.failure.is_some() || y.failure.is_some() {
                continue;
            }
            let (u, v) = (c.field.get(x), c.field.get(y));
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
        out.push(d);
    }
    out
}

/// What `verify` found.
pub struct Verification {
    pub columns: Vec<ColumnDiff>,
    /// Variants that failed on one backend and not on the other.
    pub mismatched: usize,
    /// Each backend's wall time (s).
    pub wall_a_s: f64,
    pub wall_b_s: f64,
}

/// Run the plan on two backends and compare. Neither falls back to the
/// CPU: a chunk that fails twice on either is an error, not a comparison
/// of the CPU with itself.
pub fn verify(plan: &Plan, a: &dyn Backend, b: &dyn Backend) -> Result<Verification> {
    let ra = run_plan_alone(plan, a)?;
    let rb = run_plan_alone(plan, b)?;
    let mismatched = ra.rows.iter().zip(&rb.rows).filter(|(x, y)| x.failure.is_some() != y.failure.is_some()).count();
    Ok(Verification {
        columns: compare_rows(plan, &ra.rows, &rb.rows),
        mismatched,
        wall_a_s: ra.wall_s,
        wall_b_s: rb.wall_s,
    })
}
