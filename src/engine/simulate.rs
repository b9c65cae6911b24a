//! One nominal transient of a case: its network and, where the case asks,
//! the conventional pump beside the EHA, sampled for output, with the
//! steady states and the rise times that the reproduction of the paper
//! compares.

use crate::engine::accuracy::StepCheck;
use crate::input::case::Case;
use crate::integrate::{integrate, steady_state_of, Extremes, Halt, StepError, TimeGrid};
use crate::model::params::{to_celsius, Params};
use crate::model::schedule::Schedule;
use crate::model::Model;

/// Sampled temperatures of one model over time.
#[derive(Clone, Debug)]
pub struct Trace {
    /// The network's name and its node ids.
    pub network: String,
    pub nodes: Vec<String>,
    /// Sample times (s), starting at 0.
    pub time_s: Vec<f64>,
    /// One row per sample, one column per node (C).
    pub temps_c: Vec<Vec<f64>>,
    /// Peaks, times of peak and finals (kelvin).
    pub extremes: Extremes,
    /// The steady state at the final operating point (C), if there is one.
    pub steady_c: Option<Vec<f64>>,
    /// Why there is none (the solve's error), where there is none.
    pub steady_error: Option<String>,
    /// Per node: time (s) to reach 63.2 % and 90 % of its steady rise
    /// above the initial temperature (None if not reached or no rise).
    pub rise_63_s: Vec<Option<f64>>,
    pub rise_90_s: Vec<Option<f64>>,
}

/// The case's model, and the conventional pump beside an EHA where asked.
#[derive(Clone, Debug)]
pub struct Simulation {
    /// The model of the case.
    pub primary: Trace,
    pub conventional: Option<Trace>,
    /// The RK4 step used (s) and the stability bound (s).
    pub dt_s: f64,
    pub stable_step_s: f64,
    pub steps: usize,
    /// What the accuracy check of the step found.
    pub step_check: StepCheck,
}

/// Run `model` with parameters `p` on `schedule` and `grid` from the
/// initial state `y0` (K), sampled every `interval` s.
pub fn run_model(
    model: &Model,
    p: &Params,
    schedule: &Schedule,
    grid: &TimeGrid,
    y0: &[f64],
    interval: f64,
) -> Result<Trace, SimulateError> {
    let aff = model.system(p);
    let n = aff.n;
    let steady = steady_state_of(&aff, &schedule.final_signals(grid.t_end));
    let steady_error = steady.as_ref().err().map(|e| e.to_string());
    let steady_k = steady.ok();
    let samples = grid.sample_steps(interval);
    let mut time_s = vec![0.0];
    let mut temps_c = vec![y0.iter().map(|&v| to_celsius(v)).collect()];
    let mut next_sample = 0;
    let mut rise_63 = vec![None; n];
    let mut rise_90 = vec![None; n];
    let result = integrate(&aff, schedule, grid, y0, |i, t, y| {
        if let Some(ss) = &steady_k {
            for k in 0..n {
                let rise = ss[k] - y0[k];
                if rise.abs() < 1e-6 {
                    continue;
                }
                let frac = (y[k] - y0[k]) / rise;
                if rise_63[k].is_none() && frac >= 1.0 - (-1.0f64).exp() {
                    rise_63[k] = Some(t);
                }
                if rise_90[k].is_none() && frac >= 0.9 {
                    rise_90[k] = Some(t);
                }
            }
        }
        if next_sample < samples.len() && samples[next_sample] == i {
            time_s.push(t);
            temps_c.push(y.iter().map(|&v| to_celsius(v)).collect());
            next_sample += 1;
        }
    });
    let name = model.name();
    let extremes = result.map_err(|h| {
        SimulateError::Halted(match h {
            Halt::NonFinite(t) => format!("the state of network {name:?} became non-finite at t = {t} s"),
            Halt::Runaway { at_s, flow } => format!(
                "network {name:?} ran away at t = {at_s} s: the rate of flow {} reached zero as the oil thinned",
                aff.runaway_label(flow)
            ),
        })
    })?;
    Ok(Trace {
        network: name.to_string(),
        nodes: model.nodes().iter().map(|s| s.to_string()).collect(),
        time_s,
        temps_c,
        extremes,
        steady_c: steady_k.map(|s| s.iter().map(|&v| to_celsius(v)).collect()),
        steady_error,
        rise_63_s: rise_63,
        rise_90_s: rise_90,
    })
}

/// Run the case: its model, and the conventional pump beside an EHA where
/// the case asks.
pub fn simulate(case: &Case) -> Result<Simulation, SimulateError> {
    simulate_at(case, step_of(case)?)
}

/// Why a simulation stopped.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimulateError {
    /// No step: the case's `dt_s` is unstable, or no accurate step was
    /// found within the check's caps (the case's to fix).
    #[error(transparent)]
    Step(#[from] StepError),
    /// The integration stopped: a state that is not a number, or a
    /// runaway (the oil law's leakage reached the pump flow).
    #[error("{0}")]
    Halted(String),
}

/// The step `simulate` integrates `case` at: the accurate automatic step,
/// or the case's `dt_s` checked; `Err` where the case has no stable step
/// or no accurate one within the check's caps (the case's to fix).
pub fn step_of(case: &Case) -> Result<StepCheck, StepError> {
    use crate::engine::accuracy::{accurate_step, check_sets};
    let stable_dt = case.step(&case.params)?;
    let conv = case.conventional().map(|(m, _, s)| (m, s));
    let sets = check_sets(case, std::slice::from_ref(&case.params), conv.as_ref());
    accurate_step(case, &sets, stable_dt, case.simulation.output_interval_s)
}

/// [`simulate`] at the step `step_check` found.
pub fn simulate_at(case: &Case, step_check: StepCheck) -> Result<Simulation, SimulateError> {
    let grid = case.grid_with(step_check.dt);
    let interval = case.simulation.output_interval_s;
    let primary =
        run_model(&case.model, &case.params, &case.schedule, &grid, &case.initial_state(&case.params), interval)?;
    let conventional = match case.conventional() {
        Some((model, p, s)) => {
            let y0 = vec![model.t0_k(&p); model.node_count()];
            Some(run_model(&model, &p, &s, &grid, &y0, interval)?)
        }
        None => None,
    };
    let stable = case.stable_step(&case.params);
    Ok(Simulation { primary, conventional, dt_s: grid.dt, stable_step_s: stable, steps: grid.steps(), step_check })
}
