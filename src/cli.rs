//! The command line: flags are parsed by clap, checked into a plan, then run.
//! `main.rs` only maps the result to an exit status.

use crate::calibrate::calibrate;
use crate::case::Case;
use crate::input::InputError;
use crate::output::{self, OutputDir, OutputError};
use crate::plot::{self, HLine, Item, Panel, Series};
use crate::simulate::{simulate, Simulation, Trace};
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
    /// Refit the case's [calibration] free parameters to its steady-state targets.
    Calibrate {
        /// Case file with a [calibration] section.
        case: PathBuf,
        /// Tolerance on every target (C).
        #[arg(long, default_value_t = 0.001)]
        tol: f64,
    },
}

/// How a failure maps to an exit status: 2 for bad input, 1 otherwise.
pub fn exit_status(err: &anyhow::Error) -> u8 {
    for cause in err.chain() {
        if cause.downcast_ref::<InputError>().is_some() {
            return 2;
        }
        if let Some(OutputError::Exists(_)) = cause.downcast_ref::<OutputError>() {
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
    }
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
                crate::params::to_celsius(tr.extremes.peak[k]),
                crate::params::to_celsius(tr.extremes.last[k]),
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
