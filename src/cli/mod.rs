//! The command line: flags are parsed by clap, checked into a plan, then run.
//! `main.rs` only maps the result to an exit status.

use crate::engine::cpu::CpuBackend;
use crate::engine::gpu::{GpuBackend, GpuContext};
use crate::engine::plan::{Plan, Shard};
use crate::engine::reference::ReferenceBackend;
use crate::engine::simulate::Simulation;
use crate::engine::Backend;
use crate::input::case::Case;
use crate::input::InputError;
use crate::io::folder::OutputError;
use crate::jobs::calibrate::calibrate;
use crate::jobs::sweep::{self as jobs, Overrides};
use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};

mod rare;

/// Thermal certification sweeps of electro-hydrostatic actuators.
#[derive(Parser, Debug)]
#[command(name = "eha-sweep", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// One nominal transient of a case (EHA and, where asked, the conventional pump).
    Simulate {
        /// Case or sweep file (TOML).
        case: PathBuf,
        /// Results folder [default: the case's name under results/].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing results folder.
        #[arg(long)]
        force: bool,
    },
    /// A sweep: every variant of the sweep file, statistics, figures and report.
    Run {
        /// Sweep file (TOML).
        sweep: PathBuf,
        /// Results folder [default: the sweep's name under results/].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Which backend integrates the variants.
        #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
        backend: BackendChoice,
        /// Sample count (overrides the sweep file's `sweep.samples`).
        #[arg(long)]
        samples: Option<u64>,
        /// Seed (overrides the sweep file's `sweep.seed`).
        #[arg(long)]
        seed: Option<u64>,
        /// Worker threads for the CPU work [default: all cores].
        #[arg(long)]
        threads: Option<usize>,
        /// Run slice K of N (1-based); join the slices with `merge`.
        #[arg(long)]
        shard: Option<String>,
        /// Replace an existing results folder.
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long, short)]
        quiet: bool,
        /// Continue an interrupted run of the same sweep, seed, samples and shard.
        #[arg(long)]
        resume: bool,
        /// Variants per chunk (the unit of checkpoints) [default: the backend's].
        #[arg(long)]
        chunk: Option<usize>,
        /// Least seconds between checkpoints (0: after every chunk).
        #[arg(long, default_value_t = 10.0)]
        checkpoint_every: f64,
    },
    /// The study of a results folder again, from the input files its
    /// manifest records (no sweep file needed), into a new folder; its data
    /// files are compared byte for byte with the original's (exit 1 if any
    /// differs).
    Rerun {
        /// The results folder (of run, merge or simulate).
        folder: PathBuf,
        /// The new results folder.
        #[arg(long)]
        out: PathBuf,
        /// Which backend integrates the variants [default: the one the study used].
        #[arg(long, value_enum)]
        backend: Option<BackendChoice>,
        /// Replace an existing results folder.
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long, short)]
        quiet: bool,
    },
    /// Join shard folders of one sweep into the files an unsharded run writes.
    Merge {
        /// The shard folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// The merged results folder.
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing results folder.
        #[arg(long)]
        force: bool,
    },
    /// Two complete sweeps on the same draws, variant by variant: the
    /// paired differences (B - A) of every common node's peak and
    /// exceedance.
    Compare {
        /// The baseline study's results folder.
        a: PathBuf,
        /// The changed study's results folder (same design, seed, inputs).
        b: PathBuf,
        /// The comparison's results folder.
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing results folder.
        #[arg(long)]
        force: bool,
    },
    /// The same variants on the GPU and the CPU, compared column by column.
    Verify {
        /// Sweep file (TOML).
        sweep: PathBuf,
        /// Sample count (overrides the sweep file's `sweep.samples`).
        #[arg(long)]
        samples: Option<u64>,
        /// Largest allowed difference of a temperature (K).
        #[arg(long, default_value_t = 0.05)]
        tolerance: f64,
    },
    /// Throughput: run the sweep's variants without writing results.
    Bench {
        /// Sweep file (TOML) [default: sweeps/bench-peers.toml].
        sweep: Option<PathBuf>,
        /// Which backend to measure.
        #[arg(long, value_enum, default_value_t = BackendChoice::Cpu)]
        backend: BackendChoice,
        /// Variant count (overrides the sweep file's `sweep.samples`).
        #[arg(long)]
        variants: Option<u64>,
        /// Fixed RK4 step (s), checked against the stability bound.
        #[arg(long)]
        dt: Option<f64>,
        /// Horizon (s).
        #[arg(long)]
        t_end: Option<f64>,
        /// Worker threads [default: all cores].
        #[arg(long)]
        threads: Option<usize>,
        /// Variants of the reference-integrator baseline measured in the same run (0 = none).
        #[arg(long, default_value_t = 2000)]
        baseline: u64,
        /// Integrator (overrides `simulation.integrator`): rk4 or exact.
        #[arg(long)]
        integrator: Option<String>,
        /// Time what `run` does, not only the integration: the plan and its
        /// checks, the variants and their rows, and the statistics (no files).
        #[arg(long)]
        pipeline: bool,
    },
    /// List the adapters wgpu sees.
    Adapters,
    /// Refit the free parameters of the case's calibration section to its steady-state targets.
    Calibrate {
        /// Case file with a calibration section.
        case: PathBuf,
        /// Tolerance on every target (C).
        #[arg(long, default_value_t = 0.001)]
        tol: f64,
    },
}

/// Backend choice of `run`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU adapter if there is one, else the CPU.
    Auto,
    /// The rayon CPU backend.
    Cpu,
    /// The wgpu compute backend (a software adapter such as llvmpipe is accepted).
    Gpu,
}

/// How a failure maps to an exit status: 2 for bad input (a file, a flag,
/// a results folder that exists, is busy or is a file), 1 otherwise.
pub fn exit_status(err: &anyhow::Error) -> u8 {
    for cause in err.chain() {
        // A job says its own status; the command line's own checks are
        // input errors and folder errors.
        if let Some(e) = cause.downcast_ref::<crate::jobs::error::JobError>() {
            return e.exit_status();
        }
        if cause.downcast_ref::<InputError>().is_some() {
            return 2;
        }
        if cause.downcast_ref::<OutputError>().is_some_and(OutputError::is_usage) {
            return 2;
        }
    }
    1
}

/// Run a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Simulate { case, out, force } => cmd_simulate(&case, out, force),
        Command::Calibrate { case, tol } => cmd_calibrate(&case, tol),
        Command::Verify { sweep, samples, tolerance } => cmd_verify(&sweep, samples, tolerance),
        Command::Bench { sweep, backend, variants, dt, t_end, threads, baseline, integrator, pipeline } => {
            set_threads(threads)?;
            let path = sweep.unwrap_or_else(|| PathBuf::from("sweeps/bench-peers.toml"));
            let ov = Overrides { samples: variants, seed: None, t_end_s: t_end, dt_s: dt, integrator };
            cmd_bench(&path, backend, &ov, baseline, pipeline)
        }
        Command::Adapters => {
            let list = crate::engine::gpu::list_adapters();
            if list.is_empty() {
                println!("wgpu sees no adapter");
            }
            for a in list {
                println!(
                    "{} | backend {:?} | type {:?} | driver {} {} | {}",
                    a.name,
                    a.backend,
                    a.device_type,
                    a.driver,
                    a.driver_info,
                    if crate::engine::gpu::is_hardware(&a) { "hardware" } else { "software" }
                );
            }
            Ok(())
        }
        Command::Run {
            sweep,
            out,
            backend,
            samples,
            seed,
            threads,
            shard,
            force,
            quiet,
            resume,
            chunk,
            checkpoint_every,
        } => {
            if chunk == Some(0) {
                return Err(InputError::flag("--chunk", "0: a chunk needs at least one variant").into());
            }
            if !(checkpoint_every.is_finite() && checkpoint_every >= 0.0) {
                return Err(InputError::flag(
                    "--checkpoint-every",
                    format!("{checkpoint_every}: must be a number of seconds >= 0"),
                )
                .into());
            }
            let opts = jobs::RunOptions { force, quiet, resume, chunk, checkpoint_every_s: checkpoint_every };
            let ov = Overrides { samples, seed, ..Overrides::default() };
            cmd_run(&sweep, out, backend, &ov, threads, shard.as_deref(), opts)
        }
        Command::Compare { a, b, out, force } => cmd_compare(&a, &b, &out, force),
        Command::Rerun { folder, out, backend, force, quiet } => cmd_rerun(&folder, &out, backend, force, quiet),
        Command::Merge { dirs, out, force } => {
            let (rep, limits) = jobs::merge(&dirs, &out, force)?;
            if let Some(s) = &rep.stats {
                jobs::print_table(&limits, s);
            }
            eprintln!("merged {} runs into {}", rep.runs, rep.out.display());
            Ok(())
        }
    }
}

fn cmd_compare(a: &Path, b: &Path, out: &Path, force: bool) -> Result<()> {
    crate::io::folder::check_not_input(out, &[a, b])?;
    check_target(out, force)?;
    let rep = crate::jobs::compare::compare(a, b, out, force)?;
    let c = &rep.comparison;
    let ci = |x: (f64, f64), d: usize| format!("[{:.d$}, {:.d$}]", x.0, x.1);
    println!(
        "{:<18} {:>7} {:>9} {:>21} {:>10} {:>10} {:>25} {:>9} {:>9}",
        "node",
        "pairs",
        "mean b-a",
        "interval",
        "P(>lim) a",
        "P(>lim) b",
        "P b - P a [interval]",
        "margin a",
        "margin b"
    );
    for n in &c.nodes {
        let p = |x: f64| if x.is_finite() { format!("{x:.3e}") } else { "-".to_string() };
        let pd = if n.p_diff.is_finite() {
            format!("{:+.2e} [{:+.2e}, {:+.2e}]", n.p_diff, n.p_diff_ci.0, n.p_diff_ci.1)
        } else {
            "-".to_string()
        };
        let m = |x: f64| if x.is_finite() { format!("{x:.2} K") } else { "-".to_string() };
        println!(
            "{:<18} {:>7} {:>7.3} K {:>21} {:>10} {:>10} {:>25} {:>9} {:>9}",
            n.node,
            n.pairs,
            n.diff,
            ci(n.diff_ci, 3),
            p(n.p_exceed.0),
            p(n.p_exceed.1),
            pd,
            m(n.margin.0),
            m(n.margin.1)
        );
    }
    if c.excluded > 0 {
        println!("{} pairs left out: the variant failed in one of the studies", c.excluded);
    }
    eprintln!("compared {} with {}; wrote {}", c.b, c.a, rep.out.display());
    Ok(())
}

/// Set the size of rayon's global pool (once per process).
fn set_threads(threads: Option<usize>) -> Result<()> {
    if let Some(n) = threads {
        if n == 0 {
            return Err(InputError::flag("--threads", "0: need at least one thread").into());
        }
        // A second call in the same process (tests) keeps the first pool.
        let _ = rayon::ThreadPoolBuilder::new().num_threads(n).build_global();
    }
    Ok(())
}

/// The network, step and backend of a planned study, for the line that
/// starts it: `network eha (8 nodes), rk4 dt = 0.2 s x 18000 steps
/// (accurate: ...), backend cpu (...)`.
pub(crate) fn study_line(plan: &Plan, backend: &dyn Backend) -> String {
    format!(
        "network {} ({} nodes), {} dt = {} x {} steps ({}), backend {} ({})",
        plan.model().name(),
        plan.model().node_count(),
        plan.case.simulation.integrator.name(),
        plan.dt_text(),
        plan.steps(),
        plan.step_check.describe(),
        backend.name(),
        backend.adapter()
    )
}

/// The backend `choice` names, checked against what `plan` needs. `gpu`
/// takes any adapter (llvmpipe too) and fails without one or when the GPU
/// cannot run the plan; `auto` takes a hardware adapter that can, else the
/// CPU, and says why it did not use a GPU.
pub fn select_backend(choice: BackendChoice, plan: &Plan, quiet: bool) -> Result<Box<dyn Backend>> {
    let (grid, limits) = (&plan.grid, plan.limits_k.len());
    match choice {
        BackendChoice::Cpu => Ok(Box::new(CpuBackend::default())),
        BackendChoice::Gpu => {
            let ctx = GpuContext::new(true)
                .context("--backend gpu: no usable adapter; run `eha-sweep adapters`, or use --backend cpu")?;
            let gpu = GpuBackend::new(ctx);
            gpu.supports(grid, limits).map_err(|why| {
                InputError::flag("--backend", format!("gpu: {why} ({}); use --backend cpu", plan.case.file))
            })?;
            Ok(Box::new(gpu))
        }
        BackendChoice::Auto => {
            let why = match GpuContext::new(false) {
                Ok(ctx) => {
                    let gpu = GpuBackend::new(ctx);
                    match gpu.supports(grid, limits) {
                        Ok(()) => return Ok(Box::new(gpu)),
                        Err(why) => format!("{} cannot run this sweep: {why}", gpu.adapter()),
                    }
                }
                Err(e) => e.to_string(),
            };
            if !quiet {
                eprintln!("note: --backend auto runs on the CPU: {why}");
            }
            Ok(Box::new(CpuBackend::default()))
        }
    }
}

fn cmd_run(
    path: &Path,
    out: Option<PathBuf>,
    backend: BackendChoice,
    ov: &Overrides,
    threads: Option<usize>,
    shard: Option<&str>,
    opts: jobs::RunOptions,
) -> Result<()> {
    // Every flag and the whole file are checked before any work starts.
    let shard = match shard {
        Some(s) => Shard::parse(s)?,
        None => Shard::WHOLE,
    };
    set_threads(threads)?;
    let (case, spec) = jobs::load_sweep(path, ov)?;
    run_study(case, spec, out, backend, shard, opts)
}

/// `run` of a study already read and checked.
fn run_study(
    case: Case,
    spec: crate::input::sweep::SweepSpec,
    out: Option<PathBuf>,
    backend: BackendChoice,
    shard: Shard,
    opts: jobs::RunOptions,
) -> Result<()> {
    let quiet = opts.quiet;
    if spec.rare.is_some() {
        return rare::cmd_rare(case, spec, out, backend, shard, opts);
    }
    let target = out.unwrap_or_else(|| {
        let base = case.default_out();
        if shard.is_whole() {
            base
        } else {
            PathBuf::from(format!("{}.shard-{}-of-{}", base.display(), shard.k, shard.n))
        }
    });
    check_target(&target, opts.force)?;
    let planning = std::time::Instant::now();
    let plan = Plan::new(case, spec, shard)?;
    let plan_s = planning.elapsed().as_secs_f64();
    let backend = select_backend(backend, &plan, quiet)?;
    let plan = match plan.spec.convergence_target {
        Some(target) => converge(plan, backend.as_ref(), target, shard, opts.resume, quiet)?,
        None => plan,
    };
    if !quiet {
        let part = if shard.is_whole() {
            String::new()
        } else {
            format!(" of {} (shard {}/{})", plan.total_runs(), shard.k, shard.n)
        };
        eprintln!(
            "{}: {} runs{part} ({} {}) on {}",
            plan.case.name,
            plan.range.len(),
            plan.spec.method.name(),
            plan.spec.samples,
            study_line(&plan, backend.as_ref())
        );
    }
    if let Some(w) = plan.step_check.warning() {
        eprintln!("warning: {w}");
    }
    let rep = jobs::run_sweep(&plan, backend.as_ref(), Some(&CpuBackend::default()), &target, opts)?;
    if let Some(s) = &rep.stats {
        jobs::print_table(&plan.spec.limits, s);
    }
    for f in &rep.fallback_chunks {
        eprintln!("note: {f}");
    }
    eprintln!(
        "{} runs in {:.2} s ({:.3e} variant-steps/s; plan and checks {plan_s:.2} s, statistics and files {:.2} s); wrote {}",
        rep.runs,
        rep.wall_s,
        rep.variant_steps_per_s,
        rep.tail_s,
        rep.out.display()
    );
    let share = rep.failed as f64 / rep.runs.max(1) as f64;
    if share > plan.spec.max_failed_fraction {
        anyhow::bail!(
            "{} of {} variants failed ({:.2} %), more than max_failed_fraction = {}; the results are written but not trustworthy",
            rep.failed,
            rep.runs,
            100.0 * share,
            plan.spec.max_failed_fraction
        );
    }
    Ok(())
}

fn cmd_verify(path: &Path, samples: Option<u64>, tolerance: f64) -> Result<()> {
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(InputError::flag("--tolerance", format!("{tolerance}: must be a number > 0 (K)")).into());
    }
    let (case, spec) = jobs::load_sweep(path, &Overrides { samples, ..Overrides::default() })?;
    let plan = Plan::new(case, spec, Shard::WHOLE)?;
    let gpu = select_backend(BackendChoice::Gpu, &plan, false)?;
    eprintln!(
        "verify {}: {} runs x {} steps of the {} model, gpu {} against cpu",
        plan.case.name,
        plan.total_runs(),
        plan.steps(),
        plan.model().name(),
        gpu.adapter()
    );
    let v = jobs::verify(&plan, gpu.as_ref(), &CpuBackend::default())?;
    println!("{:<28} {:>12} {:>12} {:>9}", "column", "max |diff|", "max rel", "variant");
    let mut worst: f64 = 0.0;
    for c in &v.columns {
        println!(
            "{:<28} {:>12.3e} {:>12.3e} {:>9}{}",
            c.column,
            c.max_abs,
            c.max_rel,
            c.variant,
            if c.checked { "" } else { "  (time: reported, not checked)" }
        );
        if c.checked {
            worst = worst.max(c.max_abs);
        }
    }
    println!(
        "gpu {:.2} s, cpu {:.2} s; largest temperature difference {worst:.3e} K (tolerance {tolerance} K)",
        v.wall_a_s, v.wall_b_s
    );
    if v.mismatched > 0 {
        anyhow::bail!("{} variants failed on one backend and not on the other", v.mismatched);
    }
    if worst > tolerance {
        anyhow::bail!("the backends differ by {worst:.4} K, more than the tolerance {tolerance} K");
    }
    Ok(())
}

/// One timed pass of a backend over a plan (no results written).
fn time_backend(plan: &Plan, backend: &dyn Backend) -> Result<(f64, usize)> {
    // No fallback: a figure is the backend's own or none.
    let out = crate::engine::driver::run_plan_alone(plan, backend)?;
    let failed = out.rows.iter().filter(|r| r.failure.is_some()).count();
    Ok((out.wall_s, failed))
}

/// The whole pipeline of `run` but the files, timed: load and check the
/// sweep, plan it (the automatic step over every draw), integrate, and
/// compute every statistic.
fn time_pipeline(path: &Path, ov: &Overrides, backend: &dyn Backend) -> Result<(f64, usize)> {
    let start = std::time::Instant::now();
    let mut stages: Vec<(&str, f64)> = Vec::new();
    let mut lap = start;
    let mut mark = |name: &'static str| {
        let now = std::time::Instant::now();
        stages.push((name, (now - lap).as_secs_f64()));
        lap = now;
    };
    let (case, spec) = jobs::load_sweep(path, ov)?;
    mark("load and check");
    let plan = Plan::new(case, spec, Shard::WHOLE)?;
    mark("plan (step, stability, accuracy)");
    let out = crate::engine::driver::run_plan_alone(&plan, backend)?;
    mark("integration");
    let stats = crate::stats::sweep::compute(&plan, &out.rows);
    std::hint::black_box(&stats);
    mark("statistics");
    let wall = start.elapsed().as_secs_f64();
    // Each stage's share, so that the next bottleneck shows here.
    for (name, s) in &stages {
        println!("stage {name:<34} {s:>8.3} s  {:>5.1} %", 100.0 * s / wall);
    }
    Ok((wall, stats.failed))
}

/// Refuse, before any work, a results folder that cannot be written
/// ([`crate::io::folder::check_target`]).
fn check_target(target: &Path, force: bool) -> Result<()> {
    Ok(crate::io::folder::check_target(target, force)?)
}

fn cmd_bench(path: &Path, choice: BackendChoice, ov: &Overrides, baseline: u64, pipeline: bool) -> Result<()> {
    // The overrides go into the file before it is checked, so a --dt or
    // --t-end passes the same checks (stability, step and sample caps).
    let (case, spec) = jobs::load_sweep(path, ov)?;
    let plan = Plan::new(case.clone(), spec.clone(), Shard::WHOLE)?;
    let backend = select_backend(choice, &plan, false)?;
    let steps = plan.steps();
    eprintln!(
        "bench {}: {} variants x {} steps on {} ({})",
        plan.case.name,
        plan.total_runs(),
        steps,
        backend.name(),
        backend.adapter()
    );
    // Warm-up (pipeline compile, page faults) on a small plan, not timed.
    let mut warm_spec = spec.clone();
    warm_spec.samples = spec.samples.min(64);
    let warm = Plan::new(case.clone(), warm_spec, Shard::WHOLE)?;
    time_backend(&warm, backend.as_ref())?;
    let (wall, failed) =
        if pipeline { time_pipeline(path, ov, backend.as_ref())? } else { time_backend(&plan, backend.as_ref())? };
    if pipeline {
        println!("pipeline: load, plan and checks, {} variants, rows and statistics (no files)", plan.total_runs());
    }
    let vsps = steps as f64 * plan.total_runs() as f64 / wall;
    if baseline > 0 {
        let mut bspec = spec.clone();
        bspec.samples = baseline.min(spec.samples);
        let bplan = Plan::new(case, bspec, Shard::WHOLE)?;
        let (bw, _) = time_backend(&bplan, &ReferenceBackend)?;
        let bv = steps as f64 * bplan.total_runs() as f64 / bw;
        println!(
            "baseline (reference scalar RK4, {} variants): variant_steps_per_s={bv:.4e}; ratio {:.2}x",
            bplan.total_runs(),
            vsps / bv
        );
    }
    if failed > 0 {
        println!("{failed} variants failed");
    }
    println!("integrator: {}, dt = {}", plan.case.simulation.integrator.name(), plan.dt_text());
    println!(
        "variant_steps_per_s={vsps:.4e} backend={} adapter={:?} variants={} steps={steps} wall_s={wall:.3}",
        backend.name(),
        backend.adapter(),
        plan.total_runs(),
    );
    Ok(())
}

/// The files of a results folder that `rerun` compares: every file it
/// lists but the manifest and the report, which carry the wall time.
fn data_files(m: &crate::io::manifest::Header) -> Vec<String> {
    m.files.iter().filter(|f| *f != "manifest.json" && *f != "report.html").cloned().collect()
}

/// `rerun FOLDER --out DIR`: the study of a results folder again, read
/// from the input files its manifest records (no sweep file needed), and
/// its data files compared byte for byte with the folder's.
fn cmd_rerun(folder: &Path, out: &Path, backend: Option<BackendChoice>, force: bool, quiet: bool) -> Result<()> {
    use crate::io::manifest::{Body, Manifest};
    let Manifest { header: m, body } = Manifest::read(folder)?;
    let shown = folder.join("manifest.json").display().to_string();
    crate::io::folder::check_not_input(out, &[folder])?;
    check_target(out, force)?;
    let recorded = match m.backend.as_str() {
        "cpu" => BackendChoice::Cpu,
        b if b.starts_with("gpu") => BackendChoice::Gpu,
        _ => BackendChoice::Auto,
    };
    let backend = backend.unwrap_or(recorded);
    let opts = jobs::RunOptions { force, quiet, resume: false, chunk: None, checkpoint_every_s: 10.0 };
    match &body {
        Body::Simulate(_) => {
            let files = m.recorded_inputs(folder)?;
            let case = crate::input::from_recorded(files, || Case::parse(&m.sweep_file, &m.sweep_file_text))?;
            let (done, sim) = crate::jobs::simulate::run_simulate(&case, out, force)?;
            if !quiet {
                print_simulation(&case, &sim);
            }
            eprintln!("wrote {}", done.display());
        }
        // A shard's folder is rerun as that shard; a merged one whole.
        Body::Sweep(b) if b.partial => rerun_design(
            folder,
            &m,
            out,
            backend,
            (Some(b.samples), b.seed),
            Shard { k: b.shard.k, n: b.shard.n },
            opts,
        )?,
        Body::Sweep(b) => rerun_design(folder, &m, out, backend, (Some(b.samples), b.seed), Shard::WHOLE, opts)?,
        Body::Rare(b) => rerun_design(folder, &m, out, backend, (None, b.seed), Shard::WHOLE, opts)?,
        Body::Compare(_) => {
            return Err(InputError::new(
                &shown,
                "command",
                "\"compare\": only the folders of run, merge and simulate can be rerun (a comparison: rerun its two studies and compare them)",
            )
            .into());
        }
    }
    let compared = data_files(&m);
    let mut differ = Vec::new();
    for f in &compared {
        let (a, b) = (std::fs::read(folder.join(f)), std::fs::read(out.join(f)));
        match (a, b) {
            (Ok(a), Ok(b)) if a == b => {}
            _ => differ.push(f.as_str()),
        }
    }
    if differ.is_empty() {
        eprintln!("rerun of {}: every data file is byte-identical ({})", folder.display(), compared.join(", "));
        Ok(())
    } else {
        anyhow::bail!(
            "rerun of {} wrote {}, and these data files differ from the folder's: {} (another eha-sweep version or backend than {} {}?)",
            folder.display(),
            out.display(),
            differ.join(", "),
            m.version,
            m.backend
        )
    }
}

/// Run again the sweep or rare-event study a folder records (manifest
/// header `m`), with its samples and seed, as `shard`, into `out`.
fn rerun_design(
    folder: &Path,
    m: &crate::io::manifest::Header,
    out: &Path,
    backend: BackendChoice,
    (samples, seed): (Option<u64>, u64),
    shard: Shard,
    opts: jobs::RunOptions,
) -> Result<()> {
    let ov = Overrides { samples, seed: Some(seed), ..Overrides::default() };
    let (case, spec) = crate::jobs::sweep::study_of_manifest(folder, m, &ov)?;
    if let Err(e) = run_study(case, spec, Some(out.to_path_buf()), backend, shard, opts) {
        // A study whose failures exceed its max_failed_fraction still
        // wrote its folder: compare it, then report.
        if !out.join("manifest.json").is_file() {
            return Err(e);
        }
        eprintln!("note: {e}");
    }
    Ok(())
}

fn cmd_simulate(path: &Path, out: Option<PathBuf>, force: bool) -> Result<()> {
    let case = Case::load(path)?;
    let target = out.unwrap_or_else(|| case.default_out());
    let (done, sim) = crate::jobs::simulate::run_simulate(&case, &target, force)?;
    print_simulation(&case, &sim);
    eprintln!("wrote {}", done.display());
    Ok(())
}

fn print_simulation(case: &Case, sim: &Simulation) {
    println!(
        "{}: RK4, dt = {} ({} steps; stable up to {:.3} s; {})",
        case.name,
        crate::integrate::step_text(sim.dt_s, case.step_cap()),
        sim.steps,
        sim.stable_step_s,
        sim.step_check.describe()
    );
    if let Some(w) = sim.step_check.warning() {
        eprintln!("warning: {w}");
    }
    for tr in std::iter::once(&sim.primary).chain(sim.conventional.as_ref()) {
        println!("network {} ({} nodes):", tr.network, tr.nodes.len());
        println!("  {:<18} {:>9} {:>9} {:>9} {:>10}", "node", "steady C", "peak C", "final C", "t63 (s)");
        for (k, node) in tr.nodes.iter().enumerate() {
            let steady = tr.steady_c.as_ref().map(|v| format!("{:.2}", v[k])).unwrap_or("-".into());
            let t63 = tr.rise_63_s[k].map(|t| format!("{t:.0}")).unwrap_or("-".into());
            println!(
                "  {:<18} {:>9} {:>9.2} {:>9.2} {:>10}",
                node,
                steady,
                crate::model::params::to_celsius(tr.extremes.peak[k]),
                crate::model::params::to_celsius(tr.extremes.last[k]),
                t63
            );
        }
        if let Some(why) = &tr.steady_error {
            println!("  no steady state: {why}");
        }
    }
}

fn cmd_calibrate(path: &Path, tol: f64) -> Result<()> {
    if !(tol.is_finite() && tol > 0.0) {
        return Err(InputError::flag("--tol", format!("{tol}: must be a number > 0 (C)")).into());
    }
    let case = Case::load(path)?;
    if case.calibration.is_none() {
        return Err(
            InputError::new(&case.file, "calibration", "missing; calibrate needs a [calibration] section").into()
        );
    }
    let fit = calibrate(&case, tol).context("calibration failed")?;
    println!("converged in {} Newton iterations", fit.iterations);
    for (node, target, got) in &fit.achieved {
        println!("  {node}: target {target} C, steady {got:.4} C");
    }
    println!("fitted values (paste into [parameters]):");
    for (k, v) in &fit.values {
        println!("{k} = {v:.6}");
    }
    Ok(())
}

/// Stop a Saltelli sweep at the first power of two base samples whose total
/// indices meet `convergence_target` ([`crate::jobs::converge`]); a shard or a
/// resumed run cannot, as the stages need the whole sweep.
fn converge(plan: Plan, backend: &dyn Backend, target: f64, shard: Shard, resume: bool, quiet: bool) -> Result<Plan> {
    if !shard.is_whole() || resume {
        let flag = if resume { "--resume" } else { "--shard" };
        return Err(InputError::flag(
            flag,
            "sweep.convergence_target runs the sweep in stages and cannot be split or resumed; remove the key or the flag",
        )
        .into());
    }
    let full = plan.spec.samples;
    let (plan, stages) = crate::jobs::converge::stop_early(plan, backend, target)?;
    if !quiet {
        for s in &stages {
            eprintln!(
                "convergence: {} base samples, largest total-index half-width {:.4}",
                s.samples, s.max_half_width
            );
        }
        if plan.spec.samples < full {
            eprintln!(
                "convergence: below {target} at {} of {full} base samples; running that sweep",
                plan.spec.samples
            );
        } else {
            eprintln!("convergence: not below {target} before {full} base samples; running them all");
        }
    }
    Ok(plan)
}
