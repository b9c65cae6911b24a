//! The command line: flags are parsed by clap, checked into a plan, then run.
//! `main.rs` only maps the result to an exit status.

use crate::engine::driver::{Plan, Shard};
use crate::engine::gpu::{GpuBackend, GpuContext};
use crate::engine::{Backend, CpuBackend};
use crate::input::case::Case;
use crate::input::InputError;
use crate::io::folder::{self as output, OutputDir, OutputError};
use crate::io::plot::{self, HLine, Item, Panel, Series};
use crate::jobs::calibrate::calibrate;
use crate::jobs::simulate::{simulate, Simulation, Trace};
use crate::jobs::sweep::{self as jobs, Overrides};
use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::time::Instant;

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
        /// Results folder [default: results/<case name>].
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
        /// Results folder [default: results/<sweep name>].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Which backend integrates the variants.
        #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
        backend: BackendChoice,
        /// Sample count (overrides [sweep] samples).
        #[arg(long)]
        samples: Option<u64>,
        /// Seed (overrides [sweep] seed).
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
    /// The same variants on the GPU and the CPU, compared column by column.
    Verify {
        /// Sweep file (TOML).
        sweep: PathBuf,
        /// Sample count (overrides [sweep] samples).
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
        /// Variant count (overrides [sweep] samples).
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
        /// Integrator (overrides [simulation] integrator): rk4 or exact.
        #[arg(long)]
        integrator: Option<String>,
    },
    /// List the adapters wgpu sees.
    Adapters,
    /// Refit the case's [calibration] free parameters to its steady-state targets.
    Calibrate {
        /// Case file with a [calibration] section.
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

/// How a failure maps to an exit status: 2 for bad input, 1 otherwise.
pub fn exit_status(err: &anyhow::Error) -> u8 {
    for cause in err.chain() {
        if cause.downcast_ref::<InputError>().is_some() {
            return 2;
        }
        if let Some(OutputError::Exists(_) | OutputError::NothingToResume(_)) = cause.downcast_ref::<OutputError>() {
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
        Command::Bench { sweep, backend, variants, dt, t_end, threads, baseline, integrator } => {
            set_threads(threads)?;
            let path = sweep.unwrap_or_else(|| PathBuf::from("sweeps/bench-peers.toml"));
            let integrator = match integrator.as_deref() {
                None => None,
                Some("rk4") => Some(crate::input::case::Integrator::Rk4),
                Some("exact") => Some(crate::input::case::Integrator::Exact),
                Some(o) => return Err(InputError::flag("--integrator", format!("{o:?}: must be rk4 or exact")).into()),
            };
            cmd_bench(&path, backend, variants, dt, t_end, baseline, integrator)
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
            cmd_run(&sweep, out, backend, Overrides { samples, seed }, threads, shard.as_deref(), opts)
        }
        Command::Merge { dirs, out, force } => {
            let rep = jobs::merge(&dirs, &out, force)?;
            if let Some(s) = &rep.stats {
                let plan_limits = limits_of_manifest(&rep.out);
                jobs::print_table(&plan_limits, s);
            }
            eprintln!("merged {} runs into {}", rep.runs, rep.out.display());
            Ok(())
        }
    }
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

/// `integrator = "exact"` runs on the CPU: `--backend gpu` is refused,
/// `auto` becomes `cpu`.
fn exact_needs_cpu(case: &Case, choice: BackendChoice) -> Result<BackendChoice> {
    if case.simulation.integrator != crate::input::case::Integrator::Exact {
        return Ok(choice);
    }
    match choice {
        BackendChoice::Gpu => Err(InputError::flag(
            "--backend",
            format!("gpu: {} sets integrator = \"exact\", which runs on the CPU backend; use --backend cpu", case.file),
        )
        .into()),
        _ => Ok(BackendChoice::Cpu),
    }
}

/// Pick the backend for `run`: `gpu` takes any adapter (llvmpipe too) and
/// fails without one; `auto` takes a hardware adapter or the CPU.
pub fn select_backend(choice: BackendChoice) -> Result<Box<dyn Backend>> {
    match choice {
        BackendChoice::Cpu => Ok(Box::new(CpuBackend)),
        BackendChoice::Gpu => {
            let ctx = GpuContext::new(true)
                .context("--backend gpu: no usable adapter; run `eha-sweep adapters`, or use --backend cpu")?;
            Ok(Box::new(GpuBackend::new(ctx)))
        }
        BackendChoice::Auto => match GpuContext::new(false) {
            Ok(ctx) => Ok(Box::new(GpuBackend::new(ctx))),
            Err(_) => Ok(Box::new(CpuBackend)),
        },
    }
}

#[allow(clippy::too_many_arguments)]
fn cmd_run(
    path: &Path,
    out: Option<PathBuf>,
    backend: BackendChoice,
    ov: Overrides,
    threads: Option<usize>,
    shard: Option<&str>,
    opts: jobs::RunOptions,
) -> Result<()> {
    let quiet = opts.quiet;
    // Every flag and the whole file are checked before any work starts.
    let shard = match shard {
        Some(s) => Shard::parse(s)?,
        None => Shard::WHOLE,
    };
    set_threads(threads)?;
    let (case, spec) = jobs::load_sweep(path, &ov)?;
    let target = out.unwrap_or_else(|| {
        let base = case.default_out();
        if shard.is_whole() {
            base
        } else {
            PathBuf::from(format!("{}.shard-{}-of-{}", base.display(), shard.k, shard.n))
        }
    });
    if target.exists() && !opts.force {
        return Err(OutputError::Exists(target).into());
    }
    let backend = exact_needs_cpu(&case, backend)?;
    let plan = Plan::new(case, spec, shard)?;
    let backend = select_backend(backend)?;
    if !quiet {
        eprintln!(
            "{}: {} runs{} ({} {}), RK4 dt = {} s x {} steps, backend {} ({})",
            plan.case.name,
            plan.range.len(),
            if shard.is_whole() {
                String::new()
            } else {
                format!(" of {} (shard {}/{})", plan.total_runs(), shard.k, shard.n)
            },
            plan.spec.method.name(),
            plan.spec.samples,
            plan.dt,
            plan.steps(),
            backend.name(),
            backend.adapter()
        );
    }
    let rep = jobs::run_sweep(&plan, backend.as_ref(), &target, opts)?;
    if let Some(s) = &rep.stats {
        jobs::print_table(&plan.spec.limits, s);
    }
    for f in &rep.fallback_chunks {
        eprintln!("note: {f}");
    }
    eprintln!(
        "{} runs in {:.2} s ({:.3e} variant-steps/s); wrote {}",
        rep.runs,
        rep.wall_s,
        rep.variant_steps_per_s,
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
    let (case, spec) = jobs::load_sweep(path, &Overrides { samples, seed: None })?;
    exact_needs_cpu(&case, BackendChoice::Gpu)?;
    let plan = Plan::new(case, spec, Shard::WHOLE)?;
    let gpu = select_backend(BackendChoice::Gpu)?;
    eprintln!(
        "verify {}: {} runs x {} steps, gpu {} against cpu",
        plan.case.name,
        plan.total_runs(),
        plan.steps(),
        gpu.adapter()
    );
    let (cols, mismatched, tg, tc) = jobs::verify(&plan, gpu.as_ref(), &CpuBackend)?;
    println!("{:<28} {:>12} {:>12} {:>9}", "column", "max |diff|", "max rel", "variant");
    let mut worst: f64 = 0.0;
    for c in &cols {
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
    println!("gpu {tg:.2} s, cpu {tc:.2} s; largest temperature difference {worst:.3e} K (tolerance {tolerance} K)");
    if mismatched > 0 {
        anyhow::bail!("{mismatched} variants failed on one backend and not on the other");
    }
    if worst > tolerance {
        anyhow::bail!("the backends differ by {worst:.4} K, more than the tolerance {tolerance} K");
    }
    Ok(())
}

/// One timed pass of a backend over a plan (no results written).
fn time_backend(plan: &Plan, backend: &dyn Backend) -> Result<(f64, usize)> {
    let out = crate::engine::driver::run_plan(plan, backend, |_| Ok(()), |_| {})?;
    let failed = out.rows.iter().filter(|r| r.failure.is_some()).count();
    Ok((out.wall_s, failed))
}

fn cmd_bench(
    path: &Path,
    choice: BackendChoice,
    variants: Option<u64>,
    dt: Option<f64>,
    t_end: Option<f64>,
    baseline: u64,
    integrator: Option<crate::input::case::Integrator>,
) -> Result<()> {
    let (mut case, spec) = jobs::load_sweep(path, &Overrides { samples: variants, seed: None })?;
    if let Some(i) = integrator {
        case.simulation.integrator = i;
    }
    let choice = exact_needs_cpu(&case, choice)?;
    if let Some(t) = t_end {
        if !(t.is_finite() && t > 0.0) {
            return Err(InputError::flag("--t-end", format!("{t}: must be a number of seconds > 0")).into());
        }
        case.simulation.t_end_s = t;
    }
    if let Some(h) = dt {
        if !(h.is_finite() && h > 0.0 && h <= case.simulation.t_end_s) {
            return Err(InputError::flag("--dt", format!("{h}: must be > 0 and at most the horizon")).into());
        }
        case.simulation.dt_s = Some(h);
    }
    if let Some(h) = case.simulation.dt_s {
        let stable = case.stable_step(&case.params);
        if h > stable {
            return Err(InputError::flag(
                "--dt",
                format!("{h} s is not a stable RK4 step: the largest stable step is {stable:.4} s"),
            )
            .into());
        }
    }
    let backend = select_backend(choice)?;
    let plan = Plan::new(case.clone(), spec.clone(), Shard::WHOLE)?;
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
    let (wall, failed) = time_backend(&plan, backend.as_ref())?;
    let vsps = steps as f64 * plan.total_runs() as f64 / wall;
    if baseline > 0 {
        let mut bspec = spec.clone();
        bspec.samples = baseline.min(spec.samples);
        let bplan = Plan::new(case, bspec, Shard::WHOLE)?;
        let (bw, _) = time_backend(&bplan, &crate::engine::ReferenceBackend)?;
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
    println!("integrator: {}, dt = {} s", plan.case.simulation.integrator.name(), plan.dt);
    println!(
        "variant_steps_per_s={vsps:.4e} backend={} adapter={:?} variants={} steps={steps} wall_s={wall:.3}",
        backend.name(),
        backend.adapter(),
        plan.total_runs(),
    );
    Ok(())
}

fn limits_of_manifest(dir: &Path) -> Vec<(usize, String, f64)> {
    let text = std::fs::read_to_string(dir.join("manifest.json")).unwrap_or_default();
    let m: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let mut out = Vec::new();
    if let Some(obj) = m["limits_c"].as_object() {
        for (k, node) in crate::model::EHA_NODES.iter().enumerate() {
            if let Some(v) = obj.get(*node).and_then(|v| v.as_f64()) {
                out.push((k, node.to_string(), v));
            }
        }
    }
    out
}

fn cmd_simulate(path: &Path, out: Option<PathBuf>, force: bool) -> Result<()> {
    let case = Case::load(path)?;
    let target = out.unwrap_or_else(|| case.default_out());
    let dir = OutputDir::create(&target, force)?;
    let start = Instant::now();
    let sim = simulate(&case).map_err(anyhow::Error::msg).context("simulation failed")?;
    let wall = start.elapsed().as_secs_f64();
    dir.write("timeseries.csv", output::timeseries_csv(&sim.eha))?;
    if let Some(c) = &sim.conventional {
        dir.write("conventional_timeseries.csv", output::timeseries_csv(c))?;
    }
    dir.write("steady_state.csv", output::steady_state_csv(&sim))?;
    let panels = simulation_panels(&case, &sim);
    let items: Vec<Item> = panels.iter().map(Item::Lines).collect();
    plot::render(dir.path(), "temperatures", &items, items.len(), 760, 520).map_err(anyhow::Error::msg)?;
    dir.write("manifest.json", output::simulate_manifest(&case, &sim, wall))?;
    let done = dir.commit()?;
    print_simulation(&case, &sim);
    eprintln!("wrote {}", done.display());
    Ok(())
}

/// The figure panels of a simulation: the EHA (the paper's Fig. 6) and the
/// conventional pump (its Fig. 8), temperature against time in minutes.
pub fn simulation_panels(case: &Case, sim: &Simulation) -> Vec<Panel> {
    let panel = |tr: &Trace, title: &str| Panel {
        title: title.to_string(),
        x_label: "time (min)".into(),
        y_label: "temperature (C)".into(),
        series: tr
            .kind
            .nodes()
            .iter()
            .enumerate()
            .map(|(k, node)| Series {
                label: node.to_string(),
                points: tr.time_s.iter().zip(&tr.temps_c).map(|(t, r)| (t / 60.0, r[k])).collect(),
            })
            .collect(),
        bands: vec![],
        hlines: vec![],
    };
    let mut eha = panel(&sim.eha, &format!("EHA, eight nodes ({})", case.name));
    if case.name == "paper-fig6" {
        eha.hlines = vec![
            HLine { y: 117.0, label: "paper Fig. 6: pump outlet 117 C".into() },
            HLine { y: 105.0, label: "paper Fig. 6: cylinder shell 105 C".into() },
        ];
    }
    let mut out = vec![eha];
    if let Some(c) = &sim.conventional {
        out.push(panel(c, "Conventional pump with tank, four nodes"));
    }
    out
}

fn print_simulation(case: &Case, sim: &Simulation) {
    println!("{}: RK4, dt = {} s ({} steps; stable up to {:.3} s)", case.name, sim.dt_s, sim.steps, sim.stable_step_s);
    for tr in std::iter::once(&sim.eha).chain(sim.conventional.as_ref()) {
        println!("{:?}:", tr.kind);
        println!("  {:<18} {:>9} {:>9} {:>9} {:>10}", "node", "steady C", "peak C", "final C", "t63 (s)");
        for (k, node) in tr.kind.nodes().iter().enumerate() {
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
    let fit = calibrate(&case, tol).map_err(anyhow::Error::msg).context("calibration failed")?;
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
