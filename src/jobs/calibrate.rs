//! The reproducible fit of the reference case: Newton's method on the
//! steady-state solve, moving the case's `[calibration] free` parameters
//! until the steady temperatures of the target nodes equal the targets.

use crate::input::case::{Calibration, Case};
use crate::integrate::steady_state_of;
use crate::model::params::{to_celsius, Params};

/// The outcome of a fit.
#[derive(Clone, Debug)]
pub struct Fit {
    /// (parameter, fitted value).
    pub values: Vec<(String, f64)>,
    /// (node, target C, fitted steady C).
    pub achieved: Vec<(String, f64, f64)>,
    pub iterations: usize,
    /// The parameters with the fitted values set.
    pub params: Params,
}

/// Why a fit failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibrateError {
    #[error("the case has no [calibration] section")]
    NoCalibration,
    #[error("the fit left the valid range: {0}")]
    LeftValidRange(String),
    #[error("the steady state of a trial point: {0}")]
    Steady(String),
    #[error("the targets do not depend on the free parameters (singular Jacobian)")]
    Singular,
    #[error("the fit did not converge in 50 Newton iterations")]
    NoConvergence,
}

/// Steady temperatures (C) of the target nodes of the case's model.
fn targets_of(case: &Case, cal: &Calibration, p: &Params) -> Result<Vec<f64>, CalibrateError> {
    case.model.validate(p, &case.schedule).map_err(|v| CalibrateError::LeftValidRange(v.to_string()))?;
    let a = case.system(p);
    let ss = steady_state_of(&a, &case.final_signals()).map_err(|e| CalibrateError::Steady(e.to_string()))?;
    Ok(cal
        .targets
        .iter()
        .map(|(node, _)| {
            let k = case.model.node_index(node).expect("checked at parse time");
            to_celsius(ss[k])
        })
        .collect())
}

/// Fit the free parameters of `case.calibration`, starting from the case's
/// own values, to within `tol_c` on every target.
pub fn calibrate(case: &Case, tol_c: f64) -> Result<Fit, CalibrateError> {
    let cal = case.calibration.as_ref().ok_or(CalibrateError::NoCalibration)?;
    let m = cal.free.len();
    let mut p = case.params.clone();
    let goal: Vec<f64> = cal.targets.iter().map(|t| t.1).collect();
    for it in 0..50 {
        let f = targets_of(case, cal, &p)?;
        let r: Vec<f64> = f.iter().zip(&goal).map(|(a, b)| a - b).collect();
        if r.iter().all(|x| x.abs() < tol_c) {
            let values = cal.free.iter().map(|k| (k.clone(), p.get(k).unwrap())).collect();
            let achieved = cal.targets.iter().zip(&f).map(|((n, t), v)| (n.clone(), *t, *v)).collect();
            return Ok(Fit { values, achieved, iterations: it, params: p });
        }
        // Jacobian by central differences, relative step 1e-6.
        let mut jac = nalgebra::DMatrix::zeros(m, m);
        for (j, key) in cal.free.iter().enumerate() {
            let x = p.get(key).unwrap();
            let h = 1e-6 * x.abs().max(1e-12);
            let mut pp = p.clone();
            *pp.get_mut(key).unwrap() = x + h;
            let fp = targets_of(case, cal, &pp)?;
            *pp.get_mut(key).unwrap() = x - h;
            let fm = targets_of(case, cal, &pp)?;
            for i in 0..m {
                jac[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let rv = nalgebra::DVector::from_vec(r);
        let dx = jac.lu().solve(&rv).ok_or(CalibrateError::Singular)?;
        // Damped update: never move a parameter by more than half its value.
        for (j, key) in cal.free.iter().enumerate() {
            let x = p.get(key).unwrap();
            let step = dx[j].clamp(-0.5 * x.abs(), 0.5 * x.abs());
            *p.get_mut(key).unwrap() = x - step;
        }
    }
    Err(CalibrateError::NoConvergence)
}
