//! Plain Monte Carlo with the Clopper-Pearson interval.

use super::*;
use crate::stats::clopper_pearson;

/// Plain Monte Carlo: `k` of `N` above the limit, `P = k / N`, the
/// Clopper-Pearson interval, `cov = sqrt((1 - P) / (N P))`. Evaluated in
/// calls of `mc_batch` points.
pub fn monte_carlo<F, E>(s: &Settings, eval: &mut F) -> Result<Estimate, E>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    let d = s.dims;
    let n = s.mc_samples;
    let mut ev = Counter { eval, runs: 0 };
    let mut hits = 0u64;
    let mut lo = 0u64;
    while lo < n {
        let hi = (lo + s.mc_batch.max(1) as u64).min(n);
        let pts: Vec<Point> =
            (lo..hi).map(|i| (0..d).map(|k| gauss(s.seed, STREAM_MC + k as u64, i)).collect()).collect();
        hits += ev.call(&pts)?.iter().filter(|&&y| y > s.limit).count() as u64;
        lo = hi;
    }
    let p = hits as f64 / n as f64;
    let cov = if hits > 0 { ((1.0 - p) / (n as f64 * p)).sqrt() } else { f64::NAN };
    Ok(Estimate {
        method: RareMethod::Mc,
        probability: p,
        cov,
        ci: clopper_pearson(hits, n, s.confidence),
        runs: ev.runs,
        beta: beta_of(p),
        status: Status::Ok,
    })
}
