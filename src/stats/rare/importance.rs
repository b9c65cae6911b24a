//! Importance sampling around FORM's design point.

use super::*;
use crate::stats::z_two_sided;

/// Importance sampling around the design point: `N = samples` points
/// `u ~ N(u*, I)`, weights `w = phi(u) / phi(u - u*) = exp(|u*|^2 / 2 -
/// u . u*)`, `P = mean(I w)`, its variance `var(I w) / N` (sample variance),
/// and the normal interval `P +/- z sd` (clipped at 0). `runs` includes
/// `form_runs`, FORM's runs that found the point.
pub fn importance<F, E>(s: &Settings, dp: &DesignPoint, form_runs: u64, eval: &mut F) -> Result<Estimate, E>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    let d = s.dims;
    let n = s.samples;
    let mut ev = Counter { eval, runs: 0 };
    if form_runs + n as u64 > s.budget {
        return Ok(Estimate::none(
            RareMethod::Importance,
            form_runs,
            Status::Budget { need: Some(form_runs + n as u64), reached: f64::NAN },
        ));
    }
    let shift2: f64 = dp.u.iter().map(|x| x * x).sum();
    let pts: Vec<Point> =
        (0..n).map(|i| (0..d).map(|k| dp.u[k] + gauss(s.seed, STREAM_IS + k as u64, i as u64)).collect()).collect();
    let ys = ev.call(&pts)?;
    let terms: Vec<f64> = pts
        .iter()
        .zip(&ys)
        .map(|(u, &y)| {
            if y > s.limit {
                let dot: f64 = u.iter().zip(&dp.u).map(|(a, b)| a * b).sum();
                (0.5 * shift2 - dot).exp()
            } else {
                0.0
            }
        })
        .collect();
    let hits = terms.iter().filter(|&&t| t > 0.0).count();
    let p = terms.iter().sum::<f64>() / n as f64;
    let var = terms.iter().map(|t| (t - p) * (t - p)).sum::<f64>() / (n as f64 - 1.0).max(1.0) / n as f64;
    let sd = var.sqrt();
    let z = z_two_sided(s.confidence);
    let runs = form_runs + ev.runs;
    if hits == 0 {
        return Ok(Estimate {
            method: RareMethod::Importance,
            probability: 0.0,
            cov: f64::NAN,
            ci: (0.0, f64::NAN),
            runs,
            beta: f64::INFINITY,
            status: Status::NoHits,
        });
    }
    Ok(Estimate {
        method: RareMethod::Importance,
        probability: p,
        cov: sd / p,
        ci: ((p - z * sd).max(0.0), p + z * sd),
        runs,
        beta: beta_of(p),
        status: Status::Ok,
    })
}
