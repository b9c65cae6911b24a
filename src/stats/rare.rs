//! Rare-event exceedance probabilities `P(Y > limit)` of a scalar response
//! `Y(u)` (a node's peak temperature) of independent standard normal
//! inputs `u` (the sweep's inputs mapped there through the Gaussian
//! copula), by four estimators written against a *batch* evaluator
//! `FnMut(&[Vec<f64>]) -> Result<Vec<f64>, E>`: every population (a subset
//! level's chain step, a gradient stencil, an importance sample) is one
//! call, so a backend integrates it as one batch of variants. Nothing here
//! knows the model, the backend or a file.
//!
//! - [`subset`]: subset simulation (Au and Beck 2001, *Probabilistic
//!   Engineering Mechanics* 16(4)), intermediate thresholds at conditional
//!   probability `p0`, chains by conditional sampling (Papaioannou et al.
//!   2015, *Probabilistic Engineering Mechanics* 41), and the coefficient
//!   of variation with Au and Beck's chain-correlation factor `gamma`.
//! - [`form`]: the first-order reliability method, the design point by the
//!   Hasofer-Lind-Rackwitz-Fiessler iteration with central finite
//!   differences (Rackwitz and Fiessler 1978), `P = Phi(-beta)`.
//! - [`importance`]: importance sampling from `N(u*, I)` around the design
//!   point (Melchers, *Structural Reliability Analysis and Prediction*,
//!   2nd ed., 4.4), with the sample variance of the weighted indicators.
//! - [`monte_carlo`]: plain Monte Carlo with the Clopper-Pearson interval.
//!
//! Every random number is a counter-based uniform of (seed, stream,
//! index), so an estimate depends only on the seed and the settings.

use crate::sampling::counter_uniform;
use crate::stats::{clopper_pearson, z_two_sided};
use statrs::distribution::{ContinuousCDF, Normal};

/// A point in the standard normal space of the inputs.
pub type Point = Vec<f64>;

pub use crate::input::rare::RareMethod;

/// What the estimators need besides the evaluator.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Input dimensions.
    pub dims: usize,
    /// The event is `Y > limit`.
    pub limit: f64,
    /// Two-sided confidence of every interval (0.95).
    pub confidence: f64,
    pub seed: u64,
    /// Conditional probability of a subset level, in (0, 0.5].
    pub p0: f64,
    /// Population of a subset level, and the importance sample count.
    pub samples: usize,
    /// Plain Monte Carlo sample count.
    pub mc_samples: u64,
    /// Most model runs one method may spend on one limit.
    pub budget: u64,
    /// Most subset levels (P down to `p0^max_levels`).
    pub max_levels: usize,
    /// Points per call of plain Monte Carlo (bounds its memory).
    pub mc_batch: usize,
    /// Independent subset simulations whose spread gives the estimate's
    /// coefficient of variation (1: Au and Beck's from one run).
    pub repeats: usize,
}

impl Settings {
    /// Seeds (and chains) of a subset level: `round(p0 N)`, at least one.
    pub fn chains(&self) -> usize {
        ((self.p0 * self.samples as f64).round() as usize).max(1)
    }

    /// Runs of one subset level after the first (the seeds are not run again).
    pub fn level_runs(&self) -> u64 {
        (self.samples - self.chains()) as u64
    }
}

/// One limit's results.
#[derive(Clone, Debug)]
pub struct LimitResult {
    pub limit: crate::input::sweep::Limit,
    /// In the order of the spec's methods.
    pub estimates: Vec<Estimate>,
    /// Subset simulation's levels (empty without it).
    pub levels: Vec<Level>,
    /// FORM's design point and the parameter values there (file units).
    pub design: Option<(DesignPoint, Vec<f64>)>,
    /// Per estimate (in `estimates`' order): its runs that ran away
    /// thermally (the oil law's leakage reached the pump flow), counted
    /// above the limit (their response is `+inf`).
    pub runaways: Vec<u64>,
}

impl LimitResult {
    /// Model runs of every method for this limit (FORM's once, though the
    /// importance row counts them too).
    pub fn runs(&self) -> u64 {
        let all: u64 = self.estimates.iter().map(|e| e.runs).sum();
        let has_is = self.estimates.iter().any(|e| e.method == RareMethod::Importance);
        let form = self.estimates.iter().find(|e| e.method == RareMethod::Form).map_or(0, |e| e.runs);
        if has_is {
            all - form
        } else {
            all
        }
    }
}

/// How an estimate ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    Ok,
    /// The budget ran out before the limit was reached (`reached`, NaN
    /// where the method has no such value); `need` runs in all would reach
    /// it (subset: extrapolated from the levels done; FORM: its most
    /// iterations; importance sampling: FORM's runs and its samples).
    Budget {
        need: Option<u64>,
        reached: f64,
    },
    /// The response stopped rising below the limit: every input point of
    /// the top share of a level gives the same value (`at`), as where the
    /// inputs' support ends or nothing depends on them.
    Unreached {
        at: f64,
    },
    /// `max_levels` levels without reaching the limit.
    MaxLevels {
        reached: f64,
    },
    /// FORM's search went out to `radius` standard deviations from the
    /// origin and every response on its way stayed below the limit (at
    /// most `reached`): no design point within that radius, so `P` is below
    /// about `Phi(-radius)`, as where the limit is out of the inputs' reach.
    Beyond {
        reached: f64,
        radius: f64,
    },
    /// The gradient is zero: the response does not depend on any input
    /// where FORM stands.
    NoGradient,
    /// FORM did not converge in its iterations.
    NotConverged,
    /// A point of FORM's gradient stencil ran away thermally (response
    /// `+inf`): the limit-state surface there is the runaway's edge, with
    /// no gradient to follow.
    Runaway,
    /// No importance sample exceeded the limit.
    NoHits,
}

impl Status {
    /// The text of `rare_events.csv`'s `status` column.
    pub fn describe(&self, s: &Settings) -> String {
        match self {
            Status::Ok => "ok".to_string(),
            Status::Budget { need, reached } => {
                let got = if reached.is_finite() {
                    format!("{} runs reached {reached:.4} C below the limit", s.budget)
                } else {
                    format!("{} runs are not enough", s.budget)
                };
                match need {
                    Some(n) => format!("budget: {got}; about {n} runs would reach it: raise rare.budget"),
                    None => {
                        format!("budget: {got}; each further level costs {} runs: raise rare.budget", s.level_runs())
                    }
                }
            }
            Status::Unreached { at } => {
                format!("unreached: the peak stops rising at {at:.4} C (the inputs' support ends or nothing depends on them)")
            }
            Status::MaxLevels { reached } if reached.is_infinite() => {
                format!("unreached after {} levels: the top of the last level ran away thermally", s.max_levels)
            }
            Status::MaxLevels { reached } => {
                format!("unreached after {} levels: the peak reached {reached:.4} C", s.max_levels)
            }
            Status::Beyond { reached, radius } => format!(
                "unreached: FORM's search went out to |u| = {radius:.1} (Phi(-|u|) = {:.1e}) and the peak stayed below the limit (at most {reached:.4} C)",
                normal().cdf(-radius)
            ),
            Status::NoGradient => "no gradient: the peak does not depend on the inputs at the FORM point".to_string(),
            Status::NotConverged => "FORM did not converge".to_string(),
            Status::Runaway => "runaway: a point of FORM's gradient stencil ran away thermally (leakage reached the \
                                pump flow), so there is no gradient to follow; use subset simulation or plain MC"
                .to_string(),
            Status::NoHits => "no importance sample exceeded the limit".to_string(),
        }
    }
}

/// One method's estimate for one limit.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    pub method: RareMethod,
    /// NaN where the limit was not reached (`ci` then bounds it).
    pub probability: f64,
    /// Coefficient of variation of the estimator (NaN for FORM).
    pub cov: f64,
    /// Two-sided interval at `Settings::confidence` (NaN for FORM).
    pub ci: (f64, f64),
    /// Model runs spent (for importance sampling: FORM's and its own).
    pub runs: u64,
    /// Reliability index `Phi^-1(1 - P)` (FORM: of the design point).
    pub beta: f64,
    pub status: Status,
}

impl Estimate {
    /// No estimate from `method` after `runs` runs, and why.
    pub fn none(method: RareMethod, runs: u64, status: Status) -> Estimate {
        Estimate {
            method,
            probability: f64::NAN,
            cov: f64::NAN,
            ci: (f64::NAN, f64::NAN),
            runs,
            beta: f64::NAN,
            status,
        }
    }
}

/// One subset level: its threshold (the last level's is the limit), its
/// conditional probability, and the cumulative probability of exceeding
/// the threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct Level {
    pub threshold: f64,
    pub conditional: f64,
    pub probability: f64,
    /// Au and Beck's chain-correlation factor of this level's estimate.
    pub gamma: f64,
    /// This level's coefficient of variation.
    pub cov: f64,
    /// Runs spent up to and including this level.
    pub runs: u64,
}

/// Subset simulation's result: the estimate, its levels, and the last
/// level's points with their responses (for figures).
#[derive(Clone, Debug)]
pub struct SubsetResult {
    pub estimate: Estimate,
    pub levels: Vec<Level>,
    pub points: Vec<Point>,
    pub values: Vec<f64>,
}

/// FORM's design point.
#[derive(Clone, Debug, PartialEq)]
pub struct DesignPoint {
    pub u: Point,
    /// `-grad g / |grad g|` at `u` with `g = limit - Y`: the importance
    /// factors (their squares sum to one; 0 for an input with no influence).
    pub alpha: Vec<f64>,
    /// The response at `u`.
    pub response: f64,
    pub iterations: usize,
}

fn normal() -> Normal {
    Normal::new(0.0, 1.0).expect("a standard normal")
}

/// Correlation of a conditional-sampling step, `rho = 0.8` (Papaioannou et
/// al. 2015 find acceptance rates near their optimum 0.4-0.5 around it).
pub const CS_RHO: f64 = 0.8;

/// Streams of the counter-based generator, one per use.
const STREAM_SUBSET: u64 = 0x5b5e_7000;
const STREAM_MC: u64 = 0x3c00_0000;
const STREAM_IS: u64 = 0x1500_0000;

/// A standard normal deviate of (seed, stream, index).
fn gauss(seed: u64, stream: u64, index: u64) -> f64 {
    normal().inverse_cdf(counter_uniform(seed, stream, index))
}

/// `Phi^-1(1 - p)`, the reliability index of probability `p`.
pub fn beta_of(p: f64) -> f64 {
    if p.is_finite() && p > 0.0 && p < 1.0 {
        -normal().inverse_cdf(p)
    } else if p == 0.0 {
        f64::INFINITY
    } else if p == 1.0 {
        f64::NEG_INFINITY
    } else {
        f64::NAN
    }
}

/// An interval for an estimator with coefficient of variation `cov`,
/// taken as lognormal (it is positive and skewed at small sample counts):
/// `P exp(+/- q sqrt(ln(1 + cov^2)))` for the two-sided quantile `q` (the
/// normal's, or Student's t where the cov is estimated from few runs).
fn lognormal_ci(p: f64, cov: f64, q: f64) -> (f64, f64) {
    let s = (1.0 + cov * cov).ln().sqrt();
    (p * (-q * s).exp(), p * (q * s).exp())
}

/// Au and Beck (2001), Eq. 29: the correlation factor
/// `gamma = 2 sum_{k>=1} (pairs(k) / N) rho(k)` of the indicators `ind`
/// along the chains (`chains` gives each chain's samples in order), with
/// `rho(k) = R(k) / R(0)`, `R(k) = mean over lag-k pairs of I I' - p^2`.
/// For `Nc` chains of length `Ns` the weight `pairs(k) / N` is their
/// `1 - k Nc / N`. 0 for independent samples (chains of one).
pub fn chain_gamma(ind: &[bool], chains: &[std::ops::Range<usize>]) -> f64 {
    let n = ind.len();
    if n == 0 {
        return 0.0;
    }
    let p = ind.iter().filter(|&&b| b).count() as f64 / n as f64;
    let r0 = p * (1.0 - p);
    if r0 <= 0.0 {
        return 0.0;
    }
    let longest = chains.iter().map(|c| c.len()).max().unwrap_or(0);
    let mut gamma = 0.0;
    for k in 1..longest {
        let (mut sum, mut pairs) = (0.0, 0usize);
        for c in chains {
            for l in c.start..c.end.saturating_sub(k) {
                pairs += 1;
                if ind[l] && ind[l + k] {
                    sum += 1.0;
                }
            }
        }
        if pairs == 0 {
            break;
        }
        let rk = sum / pairs as f64 - p * p;
        gamma += 2.0 * (pairs as f64 / n as f64) * rk / r0;
    }
    gamma.max(0.0)
}

/// Runs counted against the budget.
struct Counter<'a, F> {
    eval: &'a mut F,
    runs: u64,
}

impl<F, E> Counter<'_, F>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    fn call(&mut self, pts: &[Point]) -> Result<Vec<f64>, E> {
        if pts.is_empty() {
            return Ok(Vec::new());
        }
        self.runs += pts.len() as u64;
        (self.eval)(pts)
    }
}

/// Subset simulation (Au and Beck 2001). Level 0 is plain Monte Carlo of
/// `N = samples` points; while fewer than `Nc = round(p0 N)` of a level
/// exceed the limit, the next threshold is the midpoint between its `Nc`-th
/// and `(Nc + 1)`-th largest responses (conditional probability
/// `Nc / N = p0`) and the `Nc` points above it seed `Nc` Markov chains that
/// fill the next level by conditional sampling (Papaioannou et al. 2015):
/// the candidate `v = rho u + sqrt(1 - rho^2) z`, `z ~ N(0, I)`, leaves the
/// standard normal invariant, and it replaces the chain's state only if its
/// response exceeds the threshold (one batch over all chains per step).
/// (Au and Beck's modified Metropolis, coordinate by coordinate, was tried
/// first: on the linear test problem its estimates at `P = 1e-6` had a long
/// upper tail, up to 9x the exact value in 100 seeds, and a scatter twice
/// its reported coefficient of variation; conditional sampling matched.)
/// The last level's share above the limit closes the product
/// `P = p0^m P_m`.
///
/// Coefficient of variation: `delta^2 = sum_j (1 - P_j) / (P_j N) (1 +
/// gamma_j)` (Au and Beck 2001, Eq. 28-30; level 0 has `gamma = 0`), which
/// leaves out the correlation between levels (their estimates are
/// positively correlated, so it is a lower bound; Au and Beck report it
/// close in their examples). The interval is lognormal with that
/// coefficient, and the Clopper-Pearson interval when the limit is reached
/// at level 0 (then the estimate is plain Monte Carlo).
pub fn subset<F, E>(s: &Settings, eval: &mut F) -> Result<SubsetResult, E>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    let d = s.dims;
    let n = s.samples;
    let nc = s.chains();
    let mut ev = Counter { eval, runs: 0 };
    let level_stream = |level: usize| STREAM_SUBSET + 16 * level as u64;
    let mut pts: Vec<Point> =
        (0..n).map(|i| (0..d).map(|k| gauss(s.seed, level_stream(0), (i * d + k) as u64)).collect()).collect();
    let mut ys = ev.call(&pts)?;
    let mut chains: Vec<std::ops::Range<usize>> = (0..n).map(|i| i..i + 1).collect();
    let mut levels: Vec<Level> = Vec::new();
    let mut prob = 1.0;
    let mut cov2 = 0.0;
    let done = |ys: &[f64]| ys.iter().filter(|&&y| y > s.limit).count();
    for level in 0.. {
        let nf = done(&ys);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| ys[b].total_cmp(&ys[a]).then(a.cmp(&b)));
        let close =
            |status: Status, levels: Vec<Level>, prob: f64, cov2: f64, runs: u64, pts: Vec<Point>, ys: Vec<f64>| {
                let (p, cov, ci) = match status {
                    Status::Ok => (prob, cov2.sqrt(), {
                        if levels.len() == 1 {
                            clopper_pearson(nf as u64, n as u64, s.confidence)
                        } else {
                            lognormal_ci(prob, cov2.sqrt(), z_two_sided(s.confidence))
                        }
                    }),
                    // Not reached: P(Y > limit) <= P(Y > last threshold).
                    _ => (f64::NAN, f64::NAN, (0.0, levels.last().map_or(1.0, |l| l.probability))),
                };
                SubsetResult {
                    estimate: Estimate {
                        method: RareMethod::Subset,
                        probability: p,
                        cov,
                        ci,
                        runs,
                        beta: beta_of(p),
                        status,
                    },
                    levels,
                    points: pts,
                    values: ys,
                }
            };
        // The level's indicator for the next threshold (or the limit). A
        // chain whose candidates are refused repeats its point, so values
        // tie: the threshold is the midpoint of the nearest two distinct
        // values at or below the `Nc`-th largest (or, failing that, above
        // it), and `pj` the share strictly above it. Only when every value
        // of the level is the same does the response stop rising.
        let cut = (nc..n)
            .find(|&m| ys[order[m - 1]] > ys[order[m]])
            .or_else(|| (1..nc).rev().find(|&m| ys[order[m - 1]] > ys[order[m]]));
        let next = match cut {
            _ if nf >= nc => s.limit,
            Some(m) => (0.5 * (ys[order[m - 1]] + ys[order[m]])).min(s.limit),
            None => {
                let at = ys[order[0]];
                return Ok(close(Status::Unreached { at }, levels, prob, cov2, ev.runs, pts, ys));
            }
        };
        let ind: Vec<bool> = ys.iter().map(|&y| y > next).collect();
        let above = ind.iter().filter(|&&b| b).count();
        let pj = above as f64 / n as f64;
        let gamma = chain_gamma(&ind, &chains);
        let cj2 = if pj > 0.0 { (1.0 - pj) / (pj * n as f64) * (1.0 + gamma) } else { 0.0 };
        if next >= s.limit {
            prob *= pj;
            cov2 += cj2;
            levels.push(Level {
                threshold: s.limit,
                conditional: pj,
                probability: prob,
                gamma,
                cov: cj2.sqrt(),
                runs: ev.runs,
            });
            return Ok(close(Status::Ok, levels, prob, cov2, ev.runs, pts, ys));
        }
        if level >= s.max_levels {
            let reached = ys[order[0]];
            return Ok(close(Status::MaxLevels { reached }, levels, prob, cov2, ev.runs, pts, ys));
        }
        if ev.runs + s.level_runs() > s.budget {
            let reached = ys[order[0]];
            // Extrapolate the reliability index `Phi^-1(1 - P)` linearly in
            // the threshold from the last two thresholds (this level's
            // included) to the limit (exact for a linear response of normal
            // inputs, as FORM assumes).
            let mut known: Vec<(f64, f64)> = levels.iter().map(|l| (l.threshold, beta_of(l.probability))).collect();
            known.push((next, beta_of(prob * pj)));
            let need = match known.as_slice() {
                [.., a, b] if b.0 > a.0 && b.1 > a.1 => {
                    let beta_target = b.1 + (b.1 - a.1) / (b.0 - a.0) * (s.limit - b.0);
                    let ln_target = normal().cdf(-beta_target).ln();
                    let more = ((ln_target - (prob * pj).ln()) / s.p0.ln()).ceil().max(1.0);
                    Some(ev.runs + (more as u64) * s.level_runs())
                }
                _ => None,
            };
            return Ok(close(Status::Budget { need, reached }, levels, prob, cov2, ev.runs, pts, ys));
        }
        prob *= pj;
        cov2 += cj2;
        levels.push(Level {
            threshold: next,
            conditional: pj,
            probability: prob,
            gamma,
            cov: cj2.sqrt(),
            runs: ev.runs,
        });
        // Seeds: the points above the threshold, in order of their response.
        let seeds: Vec<usize> = order[..above].to_vec();
        let nc = above;
        let lens: Vec<usize> = (0..nc).map(|c| n / nc + usize::from(c < n % nc)).collect();
        let mut state: Vec<(Point, f64)> = seeds.iter().map(|&i| (pts[i].clone(), ys[i])).collect();
        let mut chain_pts: Vec<Vec<Point>> = state.iter().map(|(p, _)| vec![p.clone()]).collect();
        let mut chain_ys: Vec<Vec<f64>> = state.iter().map(|(_, y)| vec![*y]).collect();
        let stream = level_stream(level + 1);
        let longest = lens.iter().copied().max().unwrap_or(1);
        for step in 1..longest {
            let mut cand: Vec<(usize, Point)> = Vec::new();
            for (c, (u, _)) in state.iter().enumerate() {
                if step >= lens[c] {
                    continue;
                }
                let base = ((c * longest + step) * d) as u64;
                // v = rho u + sqrt(1 - rho^2) z keeps N(0, I) invariant.
                let spread = (1.0 - CS_RHO * CS_RHO).sqrt();
                let v: Point =
                    (0..d).map(|k| CS_RHO * u[k] + spread * gauss(s.seed, stream, base + k as u64)).collect();
                cand.push((c, v));
            }
            let batch: Vec<Point> = cand.iter().map(|(_, v)| v.clone()).collect();
            let out = ev.call(&batch)?;
            for ((c, v), y) in cand.into_iter().zip(out) {
                if y > next {
                    state[c] = (v, y);
                }
            }
            for (c, (u, y)) in state.iter().enumerate() {
                if step < lens[c] {
                    chain_pts[c].push(u.clone());
                    chain_ys[c].push(*y);
                }
            }
        }
        pts = Vec::with_capacity(n);
        ys = Vec::with_capacity(n);
        chains = Vec::with_capacity(nc);
        for (cp, cy) in chain_pts.into_iter().zip(chain_ys) {
            chains.push(pts.len()..pts.len() + cp.len());
            pts.extend(cp);
            ys.extend(cy);
        }
    }
    unreachable!("the level loop returns")
}

/// `repeats` independent subset simulations (the first with `s.seed`, so
/// one repeat is [`subset`]), each with `budget / repeats` runs: `P` their
/// mean, its coefficient of variation from their spread, `sd / (P
/// sqrt(R))`, and the lognormal interval with Student's t for `R - 1`
/// degrees of freedom. This needs no model of the correlation between the
/// levels, which Au and Beck's coefficient leaves out (it is low at many
/// levels). The levels reported are the first run's; `runs` counts every
/// run's. Where a run ends without an estimate, its result (with every
/// run's count) says why.
pub fn subset_repeated<F, E>(s: &Settings, eval: &mut F) -> Result<SubsetResult, E>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    let r = s.repeats.max(1);
    if r == 1 {
        return subset(s, eval);
    }
    let mut each = s.clone();
    each.budget = s.budget / r as u64;
    let mut first: Option<SubsetResult> = None;
    let mut probs = Vec::with_capacity(r);
    let mut runs = 0;
    for k in 0..r {
        each.seed = s.seed.wrapping_add((k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let res = subset(&each, eval)?;
        runs += res.estimate.runs;
        let ok = res.estimate.status == Status::Ok;
        probs.push(res.estimate.probability);
        if first.is_none() {
            first = Some(res.clone());
        }
        if !ok {
            let mut out = res;
            out.estimate.runs = runs;
            return Ok(out);
        }
    }
    let mut out = first.expect("at least two repeats");
    let (p, sd) = crate::stats::mean_std(&probs);
    let cov = if p > 0.0 { sd / p / (r as f64).sqrt() } else { 0.0 };
    out.estimate.probability = p;
    out.estimate.cov = cov;
    out.estimate.ci = lognormal_ci(p, cov, crate::stats::t_two_sided(r - 1, s.confidence));
    out.estimate.beta = beta_of(p);
    out.estimate.runs = runs;
    Ok(out)
}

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

/// Central-difference step of FORM's gradient (standard normal units).
pub const FD_STEP: f64 = 1e-3;
/// Most HL-RF iterations.
pub const FORM_ITERATIONS: usize = 100;
/// FORM's convergence: `|g|` below this share of `|g(0)|` ...
const FORM_G_TOL: f64 = 1e-5;
/// ... and an HL-RF step below this (standard normal units).
const FORM_U_TOL: f64 = 1e-4;
/// Trial step lengths of the line search (1, 1/2, ..., 1/16).
const FORM_LINE_STEPS: usize = 5;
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::convert::Infallible;

    /// `Y = a . u` with `|a| = 1` but for a last input of no influence
    /// (coefficient 0): `P(Y > beta) = Phi(-beta)` exactly.
    fn linear(dims: usize) -> impl FnMut(&[Point]) -> Result<Vec<f64>, Infallible> {
        let mut a: Vec<f64> = (0..dims).map(|k| if k + 1 == dims { 0.0 } else { 1.0 + k as f64 }).collect();
        let n = a.iter().map(|x| x * x).sum::<f64>().sqrt();
        a.iter_mut().for_each(|x| *x /= n);
        move |pts: &[Point]| Ok(pts.iter().map(|u| u.iter().zip(&a).map(|(x, y)| x * y).sum()).collect())
    }

    fn settings(beta: f64, seed: u64) -> Settings {
        Settings {
            dims: 4,
            limit: beta,
            confidence: 0.95,
            seed,
            p0: 0.1,
            samples: 2000,
            mc_samples: 200_000,
            budget: 1_000_000,
            max_levels: 20,
            mc_batch: 50_000,
            repeats: 1,
        }
    }

    fn exact(beta: f64) -> f64 {
        normal().cdf(-beta)
    }

    /// Each method's interval holds the exact `Phi(-beta)` in (nearly) every
    /// one of 20 seeds, at beta 3, 4.75 and 6 (P 1.3e-3, 1.0e-6, 9.9e-10).
    #[test]
    fn every_method_brackets_the_exact_probability_of_a_linear_limit_state() {
        let seeds = 20;
        for beta in [3.0, 4.75, 6.0] {
            let truth = exact(beta);
            let (mut subset_in, mut is_in) = (0, 0);
            for seed in 0..seeds {
                let s = settings(beta, seed);
                let mut g = linear(4);
                let ss = subset(&s, &mut g).unwrap();
                let e = &ss.estimate;
                assert_eq!(e.status, Status::Ok);
                subset_in += usize::from(e.ci.0 <= truth && truth <= e.ci.1);
                let levels_expected = (truth.ln() / 0.1f64.ln()).ceil() as usize;
                assert!(ss.levels.len().abs_diff(levels_expected) <= 1, "{} levels", ss.levels.len());
                let (f, dp) = form(&s, &mut g).unwrap();
                let dp = dp.expect("a design point");
                assert!((f.beta - beta).abs() < 1e-6, "FORM beta {} at {beta}", f.beta);
                assert!((f.probability / truth - 1.0).abs() < 1e-4);
                assert!(dp.alpha[3].abs() < 1e-9, "the input of no influence has alpha {}", dp.alpha[3]);
                let is = importance(&s, &dp, f.runs, &mut g).unwrap();
                is_in += usize::from(is.ci.0 <= truth && truth <= is.ci.1);
                assert!(is.cov < 0.1, "IS cov {}", is.cov);
            }
            eprintln!("beta {beta}: the interval held P in {subset_in} (subset) and {is_in} (IS) of {seeds} seeds");
            // Subset's coefficient leaves out the correlation between levels
            // (a lower bound): at nine levels its interval holds P in about
            // 80 % of the seeds, not 95 % (see the scatter test).
            assert!(subset_in >= 14, "beta {beta}: subset's interval held P in {subset_in} of {seeds}");
            assert!(is_in >= seeds as usize - 3, "beta {beta}: IS's interval held P in {is_in} of {seeds}");
        }
        // Plain MC only where it can see the event.
        let s = settings(3.0, 7);
        let mc = monte_carlo(&s, &mut linear(4)).unwrap();
        assert!(mc.ci.0 <= exact(3.0) && exact(3.0) <= mc.ci.1, "{mc:?}");
        assert_eq!(mc.runs, 200_000);
    }

    /// The reported coefficient of variation against the scatter over
    /// repeated seeds, and the coverage of the reported intervals.
    #[test]
    fn reported_cov_matches_the_scatter_over_seeds() {
        let seeds = 100;
        for beta in [3.0, 4.75, 6.0] {
            let truth = exact(beta);
            let mut est = Vec::new();
            let mut covs = Vec::new();
            let mut is_est = Vec::new();
            let mut is_covs = Vec::new();
            let mut covered = 0;
            for seed in 0..seeds {
                let mut s = settings(beta, 100 + seed);
                s.samples = 1000;
                let r = subset(&s, &mut linear(4)).unwrap().estimate;
                covered += usize::from(r.ci.0 <= truth && truth <= r.ci.1);
                est.push(r.probability);
                covs.push(r.cov);
                let (f, dp) = form(&s, &mut linear(4)).unwrap();
                let i = importance(&s, &dp.unwrap(), f.runs, &mut linear(4)).unwrap();
                is_est.push(i.probability);
                is_covs.push(i.cov);
            }
            let (m, sd) = crate::stats::mean_std(&est);
            let scatter = sd / m;
            let reported = covs.iter().sum::<f64>() / covs.len() as f64;
            assert!((m / truth - 1.0).abs() < 4.0 * scatter / (seeds as f64).sqrt() + 0.05, "mean {m:e} vs {truth:e}");
            assert!(
                reported / scatter > 0.6 && reported / scatter < 1.6,
                "subset beta {beta}: reported cov {reported:.3}, scatter {scatter:.3}"
            );
            eprintln!(
                "beta {beta}: subset mean {m:.4e} (exact {truth:.4e}), reported cov {reported:.3}, scatter {scatter:.3}, covered {covered}/{seeds}"
            );
            assert!(covered as f64 >= 0.8 * seeds as f64, "subset interval covered {covered} of {seeds}");
            let (mi, sdi) = crate::stats::mean_std(&is_est);
            let ri = is_covs.iter().sum::<f64>() / is_covs.len() as f64;
            eprintln!("beta {beta}: IS mean {mi:.4e}, reported cov {ri:.4}, scatter {:.4}", sdi / mi);
            assert!(ri / (sdi / mi) > 0.7 && ri / (sdi / mi) < 1.4, "IS: reported {ri:.4}, scatter {:.4}", sdi / mi);
        }
    }

    /// Repeats: the spread of independent runs covers where Au and Beck's
    /// coefficient (83 of 100 at beta 6 above) does not.
    #[test]
    fn repeated_subset_intervals_cover_at_many_levels() {
        let (beta, seeds) = (6.0, 40u64);
        let truth = exact(beta);
        let mut covered = 0;
        for seed in 0..seeds {
            let mut s = settings(beta, 500 + seed);
            s.samples = 1000;
            s.repeats = 10;
            let r = subset_repeated(&s, &mut linear(4)).unwrap();
            assert_eq!(r.estimate.status, Status::Ok);
            assert!(r.estimate.runs > 10 * 1000 * 8, "{} runs", r.estimate.runs);
            covered += usize::from(r.estimate.ci.0 <= truth && truth <= r.estimate.ci.1);
        }
        eprintln!("beta {beta}: repeated subset covered {covered}/{seeds}");
        assert!(covered * 100 >= 88 * seeds as usize, "covered {covered} of {seeds}");
        // One repeat is plain subset simulation, bit for bit.
        let s = settings(4.0, 3);
        let a = subset(&s, &mut linear(4)).unwrap();
        let b = subset_repeated(&s, &mut linear(4)).unwrap();
        assert_eq!(format!("{:?}", a.estimate), format!("{:?}", b.estimate));
    }

    #[test]
    fn same_seed_same_estimate() {
        let s = settings(4.0, 3);
        let a = subset(&s, &mut linear(4)).unwrap();
        let b = subset(&s, &mut linear(4)).unwrap();
        assert_eq!(format!("{:?}", a.estimate), format!("{:?}", b.estimate));
        assert_eq!(a.levels, b.levels);
        assert_eq!(a.estimate.status, Status::Ok);
    }

    #[test]
    fn a_limit_every_point_exceeds_is_probability_one() {
        let s = settings(-50.0, 1);
        let r = subset(&s, &mut linear(4)).unwrap();
        assert_eq!(r.estimate.probability, 1.0);
        assert_eq!(r.estimate.runs, 2000);
        assert_eq!(r.levels.len(), 1);
        let mc = monte_carlo(&s, &mut linear(4)).unwrap();
        assert_eq!(mc.probability, 1.0);
        let (f, _) = form(&s, &mut linear(4)).unwrap();
        assert!(f.beta < 0.0 && f.probability > 0.999);
    }

    #[test]
    fn an_unreachable_limit_is_answered_with_a_bound() {
        // Y = tanh(u_0) never exceeds 1: the levels stop where it saturates.
        let mut g = |pts: &[Point]| -> Result<Vec<f64>, Infallible> { Ok(pts.iter().map(|u| u[0].tanh()).collect()) };
        let mut s = settings(1.5, 1);
        s.samples = 500;
        let r = subset(&s, &mut g).unwrap();
        assert!(r.estimate.probability.is_nan());
        assert!(matches!(r.estimate.status, Status::Unreached { .. } | Status::MaxLevels { .. }), "{:?}", r.estimate);
        assert!(r.estimate.ci.1 < 1e-6, "upper bound {}", r.estimate.ci.1);
        // A response that depends on nothing: no gradient, and the levels stop at once.
        let mut flat = |pts: &[Point]| -> Result<Vec<f64>, Infallible> { Ok(vec![0.0; pts.len()]) };
        let (f, dp) = form(&s, &mut flat).unwrap();
        assert_eq!(f.status, Status::NoGradient);
        assert!(dp.is_none());
        let r = subset(&s, &mut flat).unwrap();
        assert_eq!(r.estimate.status, Status::Unreached { at: 0.0 });
        // FORM on the saturating response goes out to FORM_FAR without
        // crossing the limit and says so (it used to run on until its
        // gradient underflowed, or its budget ended).
        let (f, dp) = form(&s, &mut g).unwrap();
        let Status::Beyond { reached, radius } = f.status else { panic!("{f:?}") };
        assert!(dp.is_none() && f.probability.is_nan());
        assert!(radius >= FORM_FAR && reached < 1.0 && reached > 0.99, "{reached} at {radius}");
        assert!(f.status.describe(&s).starts_with("unreached"), "{}", f.status.describe(&s));
        assert!(f.runs < (FORM_ITERATIONS * (3 + FORM_LINE_STEPS)) as u64, "{} runs", f.runs);
        assert_eq!(r.estimate.runs, 500);
    }

    #[test]
    fn runaways_count_above_the_limit_and_stop_form() {
        // A linear response that runs away (+inf) beyond u0 = 2.5: every
        // estimator counts those points above any limit, and FORM, whose
        // stencil meets them, stops saying why.
        let s = settings(4.0, 2);
        let mut g = |pts: &[Point]| -> Result<Vec<f64>, Infallible> {
            Ok(pts.iter().map(|u| if u[0] > 2.5 { f64::INFINITY } else { u[0] }).collect())
        };
        // P(u0 > 2.5) = Phi(-2.5): the limit at 4 is reached by the runaways only.
        let exact = normal().cdf(-2.5);
        let r = subset(&s, &mut g).unwrap();
        assert_eq!(r.estimate.status, Status::Ok);
        let (lo, hi) = r.estimate.ci;
        assert!(lo < exact && exact < hi, "{:?} against {exact}", r.estimate);
        let mut s_far = s.clone();
        s_far.limit = 2.0;
        let (f, dp) = form(&s_far, &mut g).unwrap();
        assert_eq!(f.status, Status::Ok, "{f:?}");
        let mut at_edge = |pts: &[Point]| -> Result<Vec<f64>, Infallible> {
            Ok(pts.iter().map(|u| if u[0] > 0.0 { f64::INFINITY } else { u[0] }).collect())
        };
        let (f, dp2) = form(&s, &mut at_edge).unwrap();
        assert_eq!(f.status, Status::Runaway);
        assert!(dp2.is_none() && f.status.describe(&s).contains("subset simulation"));
        assert!(dp.is_some());
    }

    #[test]
    fn a_small_budget_says_what_it_would_need() {
        let mut s = settings(6.0, 2);
        s.budget = 5000;
        let r = subset(&s, &mut linear(4)).unwrap();
        let Status::Budget { need: Some(need), .. } = r.estimate.status else { panic!("{:?}", r.estimate) };
        assert!(r.estimate.runs <= 5000);
        // beta 6 is P ~ 1e-9: about nine levels of 1800 runs after the first.
        assert!((12_000..25_000).contains(&need), "need {need}");
        assert!(r.estimate.ci.1 <= 0.1 + 1e-12);
        // FORM and importance sampling stop at the budget too, saying so.
        s.budget = 20;
        let (f, dp) = form(&s, &mut linear(4)).unwrap();
        assert!(matches!(f.status, Status::Budget { need: Some(_), .. }) && dp.is_none(), "{f:?}");
        assert!(f.runs <= 20 && f.status.describe(&s).contains("raise rare.budget"));
        s.budget = 1_000_000;
        let (f, dp) = form(&s, &mut linear(4)).unwrap();
        s.budget = f.runs + 10;
        let i = importance(&s, &dp.unwrap(), f.runs, &mut linear(4)).unwrap();
        assert!(matches!(i.status, Status::Budget { need: Some(n), .. } if n == f.runs + 2000), "{i:?}");
        assert_eq!(i.runs, f.runs);
    }

    #[test]
    fn chain_gamma_is_zero_for_independent_samples_and_grows_with_correlation() {
        let ind: Vec<bool> = (0..100).map(|i| i % 3 == 0).collect();
        let singles: Vec<_> = (0..100).map(|i| i..i + 1).collect();
        assert_eq!(chain_gamma(&ind, &singles), 0.0);
        // Ten chains that each stay in one state: perfectly correlated.
        let stuck: Vec<bool> = (0..100).map(|i| (i / 10) % 2 == 0).collect();
        let chains: Vec<_> = (0..10).map(|c| c * 10..c * 10 + 10).collect();
        let g = chain_gamma(&stuck, &chains);
        // 2 sum_{k=1}^{9} (1 - k/10) = 9.
        assert!((g - 9.0).abs() < 1e-9, "gamma {g}");
    }
}
