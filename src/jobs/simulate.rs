//! The job behind `simulate`: one nominal transient of a case into a
//! results folder (time series, steady states, the figure, the manifest).

use crate::engine::simulate::{simulate_at, step_of, Simulation};
use crate::input::case::Case;
use crate::input::InputError;
use crate::io::figures::simulation_figure;
use crate::io::folder::OutputDir;
use crate::io::manifest::{Body, FolderCommand, Header, Manifest, SimulateBody, StepAccuracy};
use crate::io::timeseries::{steady_state_csv, timeseries_csv};
use crate::jobs::error::{JobError, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Simulate `case` into `target`; the folder and the simulation.
pub fn run_simulate(case: &Case, target: &Path, force: bool) -> Result<(PathBuf, Simulation)> {
    let dir = OutputDir::create(target, force)?;
    let start = Instant::now();
    // No step (unstable dt_s, no accurate step within the caps) is the
    // case's to fix (exit 2); a failure on the way is the simulation's.
    let step = step_of(case).map_err(|m| InputError::new(&case.file, "simulation.dt_s", m.to_string()))?;
    let sim = simulate_at(case, step).map_err(|e| JobError::failed(format!("simulation failed: {e}")))?;
    let wall = start.elapsed().as_secs_f64();
    dir.write("timeseries.csv", timeseries_csv(&sim.primary))?;
    if let Some(c) = &sim.conventional {
        dir.write("conventional_timeseries.csv", timeseries_csv(c))?;
    }
    dir.write("steady_state.csv", steady_state_csv(&sim))?;
    let fig = simulation_figure(case, &sim)?;
    dir.write("temperatures.png", &fig.png)?;
    dir.write("temperatures.svg", &fig.svg)?;
    let mut header = Header::of(case, FolderCommand::Simulate, "cpu", sim.dt_s, sim.steps);
    header.wall_time_s = wall;
    header.files = dir.listing("manifest.json");
    let body = SimulateBody {
        models: std::iter::once(&sim.primary).chain(sim.conventional.as_ref()).map(|t| t.network.clone()).collect(),
        stable_step_s: sim.stable_step_s,
        step_accuracy: StepAccuracy::of(&sim.step_check),
    };
    let m = Manifest { header, body: Body::Simulate(body) };
    dir.write("manifest.json", m.to_json())?;
    Ok((dir.commit()?, sim))
}
