//! FORM: the design point by the HL-RF iteration, P = Phi(-beta).

use super::*;

/// Central-difference step of FORM's gradient (standard normal units).
pub const FD_STEP: f64 = 1e-3;
/// Most HL-RF iterations.
pub const FORM_ITERATIONS: usize = 100;
/// FORM's convergence: `|g|` below this share of `|g(0)|` ...
const FORM_G_TOL: f64 = 1e-5;
/// ... and an HL-RF step below this (standard normal units).
const FORM_U_TOL: f64 = 1e-4;
/// Trial step lengths of the line search (1, 1/2, ..., 1/16).
pub(crate) const FORM_LINE_STEPS: usize = 5;
/// Longest HL-RF step (standard normal units), so that a poor linearisation
/// far from the design point cannot throw the iteration out of the region
/// where the inputs still act.
const FORM_MAX_STEP: f64 = 3.0;
/// The radius (standard normal units) beyond which FORM, still below the
/// limit, gives up and calls it unreached: `Phi(-8) = 6e-16`, below any
/// probability a certification study asks for.
pub const FORM_FAR: f64 = 8.0;

/// FORM: the design point `u*`, the point of the limit-state surface
/// `g(u) = limit - Y(u) = 0` nearest the origin, by the HL-RF iteration
/// `u' = ((grad g . u - g) / |grad g|^2) grad g` (Rackwitz and Fiessler
/// 1978), the gradient by central differences (`2 d + 1` runs per
/// iteration, one call), damped by a line search (iHL-RF). Converged when
/// the step is below `1e-4` and `|g|` below `1e-5` of `|g(0)|` (or 1e-9). `beta = +/-|u*|` (negative when the
/// origin already exceeds the limit), `P = Phi(-beta)`; FORM has no
/// sampling error and reports no interval.
/// Long: the HL-RF iteration with its line search and its three ways out (converged, unreached, budget), as
/// one loop whose state they share.
pub fn form<F, E>(s: &Settings, eval: &mut F) -> Result<(Estimate, Option<DesignPoint>), E>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    let d = s.dims;
    let mut ev = Counter { eval, runs: 0 };
    let mut u = vec![0.0; d];
    let mut g0: Option<f64> = None;
    // The highest response met so far (a limit never exceeded on FORM's
    // way out to FORM_FAR is called unreached).
    let mut highest = f64::NEG_INFINITY;
    let est = |status: Status, beta: f64, runs: u64| Estimate {
        method: RareMethod::Form,
        probability: if beta.is_nan() { f64::NAN } else { normal().cdf(-beta) },
        cov: f64::NAN,
        ci: (f64::NAN, f64::NAN),
        runs,
        beta,
        status,
    };
    for it in 0..FORM_ITERATIONS {
        // An iteration is the stencil and the line search.
        if ev.runs + (2 * d + 1 + FORM_LINE_STEPS) as u64 > s.budget {
            let need = Some(ev.runs + (2 * d + 1 + FORM_LINE_STEPS) as u64 * (FORM_ITERATIONS - it) as u64);
            return Ok((est(Status::Budget { need, reached: f64::NAN }, f64::NAN, ev.runs), None));
        }
        let mut stencil = vec![u.clone()];
        for k in 0..d {
            for sign in [1.0, -1.0] {
                let mut v = u.clone();
                v[k] += sign * FD_STEP;
                stencil.push(v);
            }
        }
        let y = ev.call(&stencil)?;
        if y.iter().any(|v| v.is_infinite()) {
            return Ok((est(Status::Runaway, f64::NAN, ev.runs), None));
        }
        highest = y.iter().copied().fold(highest, f64::max);
        let radius = u.iter().map(|x| x * x).sum::<f64>().sqrt();
        if radius >= FORM_FAR && highest <= s.limit {
            return Ok((est(Status::Beyond { reached: highest, radius }, f64::NAN, ev.runs), None));
        }
        let g = s.limit - y[0];
        let g_origin = *g0.get_or_insert(g);
        let grad: Vec<f64> = (0..d).map(|k| -(y[1 + 2 * k] - y[2 + 2 * k]) / (2.0 * FD_STEP)).collect();
        let norm2: f64 = grad.iter().map(|x| x * x).sum();
        if norm2 == 0.0 || !norm2.is_finite() {
            return Ok((est(Status::NoGradient, f64::NAN, ev.runs), None));
        }
        let norm = norm2.sqrt();
        let dot: f64 = grad.iter().zip(&u).map(|(a, b)| a * b).sum();
        let mut target: Vec<f64> = grad.iter().map(|gk| (dot - g) / norm2 * gk).collect();
        let mut step: f64 = target.iter().zip(&u).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        if step > FORM_MAX_STEP {
            for (t, b) in target.iter_mut().zip(&u) {
                *t = b + (*t - b) * FORM_MAX_STEP / step;
            }
            step = FORM_MAX_STEP;
        }
        let g_tol = (FORM_G_TOL * g_origin.abs()).max(1e-9);
        if step < FORM_U_TOL && g.abs() < g_tol {
            let alpha: Vec<f64> = grad.iter().map(|gk| -gk / norm).collect();
            let beta = if g_origin < 0.0 { -radius } else { radius };
            let dp = DesignPoint { u: u.clone(), alpha, response: y[0], iterations: it + 1 };
            return Ok((est(Status::Ok, beta, ev.runs), Some(dp)));
        }
        // iHL-RF (Zhang and Der Kiureghian 1997): along the HL-RF direction,
        // the one of the steps 1, 1/2, ..., 1/16 (one batch) with the lowest
        // merit `|u|^2 / 2 + c |g|`, `c = 2 |u| / |grad g| + 10` (as
        // FERUM); plain HL-RF zigzags on the EHA's curved peak surface.
        let c = 2.0 * radius / norm + 10.0;
        let merit = |v: &[f64], gv: f64| 0.5 * v.iter().map(|x| x * x).sum::<f64>() + c * gv.abs();
        let m0 = merit(&u, g);
        let trials: Vec<Point> = (0..FORM_LINE_STEPS)
            .map(|k| {
                let lam = 0.5f64.powi(k as i32);
                u.iter().zip(&target).map(|(a, t)| a + lam * (t - a)).collect()
            })
            .collect();
        let yt = ev.call(&trials)?;
        highest = yt.iter().copied().fold(highest, f64::max);
        let merits: Vec<f64> = (0..FORM_LINE_STEPS).map(|k| merit(&trials[k], s.limit - yt[k])).collect();
        let best = (0..FORM_LINE_STEPS).min_by(|&a, &b| merits[a].total_cmp(&merits[b])).unwrap_or(0);
        let pick = if merits[best] < m0 { best } else { FORM_LINE_STEPS - 1 };
        u = trials[pick].clone();
    }
    Ok((est(Status::NotConverged, f64::NAN, ev.runs), None))
}
