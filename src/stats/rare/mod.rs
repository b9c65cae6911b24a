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

mod form;
mod importance;
mod mc;
mod subset;
#[cfg(test)]
mod tests;

pub use form::{form, FD_STEP, FORM_FAR, FORM_ITERATIONS};
pub use importance::importance;
pub use mc::monte_carlo;
pub use subset::{chain_gamma, subset, subset_repeated, CS_RHO};

use crate::sampling::counter_uniform;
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

pub(crate) fn normal() -> Normal {
    Normal::new(0.0, 1.0).expect("a standard normal")
}

/// Streams of the counter-based generator, one per use.
pub(crate) const STREAM_SUBSET: u64 = 0x5b5e_7000;
pub(crate) const STREAM_MC: u64 = 0x3c00_0000;
pub(crate) const STREAM_IS: u64 = 0x1500_0000;

/// A standard normal deviate of (seed, stream, index).
pub(crate) fn gauss(seed: u64, stream: u64, index: u64) -> f64 {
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
pub(crate) fn lognormal_ci(p: f64, cov: f64, q: f64) -> (f64, f64) {
    let s = (1.0 + cov * cov).ln().sqrt();
    (p * (-q * s).exp(), p * (q * s).exp())
}

/// Runs counted against the budget.
pub(crate) struct Counter<'a, F> {
    pub(crate) eval: &'a mut F,
    pub(crate) runs: u64,
}

impl<F, E> Counter<'_, F>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    pub(crate) fn call(&mut self, pts: &[Point]) -> Result<Vec<f64>, E> {
        if pts.is_empty() {
            return Ok(Vec::new());
        }
        self.runs += pts.len() as u64;
        (self.eval)(pts)
    }
}
