//! One nominal transient of a case: the EHA and, where the case asks, the
//! conventional pump, sampled for output, with the steady states and the
//! rise times that the reproduction of the paper compares.

use crate::input::case::Case;
use crate::integrate::{integrate, steady_state_of, Extremes, Halt, TimeGrid};
use crate::model::params::{to_celsius, to_kelvin};
use crate::model::{Affine, ModelKind, MAX_NODES};

/// Sampled temperatures of one model over time.
#[derive(Clone, Debug)]
pub struct Trace {
    pub kind: ModelKind,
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
    /// The model of the case (`model = ...`).
    pub primary: Trace,
    pub conventional: Option<Trace>,
    /// The RK4 step used (s) and the stability bound (s).
    pub dt_s: f64,
    pub stable_step_s: f64,
    pub steps: usize,
}

/// Run one model of the case on the case's grid.
pub fn run_model(case: &Case, kind: ModelKind, grid: &TimeGrid) -> Result<Trace, String> {
    let p = &case.params;
    let aff = Affine::new(kind, p);
    let n = aff.n;
    let steady = steady_state_of(&aff, &case.final_channels().signals());
    let steady_error = steady.as_ref().err().map(|e| e.to_string());
    let steady_k = steady.ok();
    let t0 = to_kelvin(p.T_0);
    let mut y0 = [0.0; MAX_NODES];
    y0[..n].fill(t0);

    let samples = grid.sample_steps(case.simulation.output_interval_s);
    let mut time_s = vec![0.0];
    let mut temps_c = vec![vec![p.T_0; n]];
    let mut next_sample = 0;
    let mut rise_63 = vec![None; n];
    let mut rise_90 = vec![None; n];
    let result = integrate(&aff, &case.schedule, grid, y0, |i, t, y| {
        if let Some(ss) = &steady_k {
            for k in 0..n {
                let rise = ss[k] - t0;
                if rise.abs() < 1e-6 {
                    continue;
                }
                let frac = (y[k] - t0) / rise;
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
            temps_c.push(y[..n].iter().map(|&v| to_celsius(v)).collect());
            next_sample += 1;
        }
    });
    let extremes = result.map_err(|h| match h {
        Halt::NonFinite(t) => format!("the {kind:?} state became non-finite at t = {t} s"),
        Halt::Runaway(t) => format!(
            "the {kind:?} model ran away at t = {t} s: the leakage reached the pump's geometric flow (Q_d <= 0) \
             as the outlet oil thinned"
        ),
    })?;
    Ok(Trace {
        kind,
        time_s,
        temps_c,
        extremes,
        steady_c: steady_k.map(|s| s[..n].iter().map(|&v| to_celsius(v)).collect()),
        steady_error,
        rise_63_s: rise_63,
        rise_90_s: rise_90,
    })
}

/// Run the case: its model, and the conventional pump beside an EHA where
/// the case asks.
pub fn simulate(case: &Case) -> Result<Simulation, String> {
    let grid = case.grid();
    let primary = run_model(case, case.model, &grid)?;
    let conventional =
        if case.also_conventional() { Some(run_model(case, ModelKind::Conventional, &grid)?) } else { None };
    let stable = case.stable_step(&case.params);
    Ok(Simulation { primary, conventional, dt_s: grid.dt, stable_step_s: stable, steps: grid.steps() })
}
