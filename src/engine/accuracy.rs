//! The accuracy of a step (issue 19): a step that is only stable is not
//! enough where a network has fast oil modes (the conventional pump's
//! outlet, with a time constant of a fifth of a second, peaked 0.21 K low
//! at the stability-chosen 0.2 s). The automatic step is halved until
//! halving it once more moves no recorded temperature (peaks, finals, band
//! samples) of the check draws by more than three quarters of the case's
//! tolerance (`[simulation] tolerance_k`, 0.01 K by default): with RK4's
//! fourth order, and the second order of a peak taken over step ends, the
//! error of the accepted step is then below the tolerance. The check draws
//! are the first run of the design and the stiffest of up to
//! [`CHECK_POOL`] runs spread over it (the largest diagonal rate of their
//! Jacobians at the schedule's probe points: the fastest local modes, the
//! draws nearest the stability bound). A step the user fixed is checked
//! the same way and reported, not changed.

use super::cpu::CpuBackend;
use super::{Backend, ChunkJob, VariantOutput};
use crate::input::case::Case;
use crate::integrate::{step_at_most, Probes, StepError, TimeGrid};
use crate::model::params::Params;
use crate::model::schedule::Schedule;
use crate::model::{Affine, Model};

/// Runs of the design the stiffest check draws are chosen among.
pub const CHECK_POOL: usize = 1024;
/// The stiffest draws checked, beside the first run.
pub const CHECK_DRAWS: usize = 8;
/// The acceptance: halving moves nothing by more than this share of the tolerance.
pub const ACCEPT_SHARE: f64 = 0.75;
/// Most steps a check (or an accurate step) may take; beyond it the case
/// is refused rather than left to spin.
pub const MAX_STEPS: usize = 20_000_000;

/// Most variant-steps the search for an accurate step may integrate in
/// all (each halving integrates its check draws at the step and at half of
/// it), or [`SEARCH_WORK_SHARE`] times its first check where that is more;
/// beyond it the case is refused rather than left to spin.
pub const MAX_SEARCH_WORK: usize = 20_000_000;
/// See [`MAX_SEARCH_WORK`]: about four halvings of a study whose stable
/// step is already fine.
pub const SEARCH_WORK_SHARE: usize = 16;

/// What the check found for a step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepCheck {
    /// The step (s): the accurate one, or the user's.
    pub dt: f64,
    /// The largest change of a recorded temperature (K) when the step is halved.
    pub halving_change_k: f64,
    /// The tolerance it is held to (K).
    pub tolerance_k: f64,
    /// The step the stability bound alone gave (s).
    pub stable_dt: f64,
    /// Whether the step is the user's (`dt_s`), checked but kept.
    pub fixed: bool,
    /// How many check variants were compared (those that succeed at both
    /// steps): none where every check draw fails, and then the step is
    /// not checked.
    pub compared: usize,
}

impl StepCheck {
    /// Whether the step meets the tolerance.
    pub fn meets_tolerance(&self) -> bool {
        self.halving_change_k <= ACCEPT_SHARE * self.tolerance_k
    }

    /// The check in words: `halving it moves a recorded temperature by at
    /// most 0.0004 K (tolerance 0.01 K)`.
    pub fn describe(&self) -> String {
        let who = if self.fixed { "the case's dt_s" } else { "accurate" };
        if self.compared == 0 && self.halving_change_k.is_finite() {
            return format!("{who}: not checked, every check draw fails at it and at half of it");
        }
        if !self.halving_change_k.is_finite() {
            return format!("{who}: a check draw fails at it and not at half of it (tolerance {} K)", self.tolerance_k);
        }
        format!(
            "{who}: halving it moves a recorded temperature by at most {:.2e} K (tolerance {} K)",
            self.halving_change_k, self.tolerance_k
        )
    }

    /// The line the terminal and the report print where a user's step
    /// misses the tolerance.
    pub fn warning(&self) -> Option<String> {
        (self.fixed && !self.meets_tolerance()).then(|| {
            if !self.halving_change_k.is_finite() {
                return format!(
                    "dt_s = {} s: a check draw fails at it and not at half of it, so the step does not resolve the model (leave dt_s out for an accurate automatic step)",
                    self.dt
                );
            }
            format!(
                "dt_s = {} s: halving it moves a recorded temperature by {:.3} K, more than the tolerance {} K allows ({:.3} K); the results carry that error (leave dt_s out for an accurate automatic step)",
                self.dt,
                self.halving_change_k,
                self.tolerance_k,
                ACCEPT_SHARE * self.tolerance_k
            )
        })
    }
}

/// One model's check systems: the model's systems, their initial states
/// and their schedule.
pub struct CheckSet<'a> {
    pub systems: Vec<Affine>,
    pub y0: Vec<f64>,
    pub schedule: &'a Schedule,
}

/// The largest difference of the recorded temperatures of `set` between
/// `grid_of(dt)` and `grid_of(dt / 2)` (K), band samples every
/// `band_interval` s, and how many of its variants were compared (those
/// that succeed at both steps).
fn halving_change(
    set: &CheckSet,
    grid_of: &dyn Fn(f64) -> TimeGrid,
    dt: f64,
    band_interval: f64,
) -> Result<(f64, usize), StepError> {
    let run = |g: &TimeGrid| -> Result<(Vec<VariantOutput>, Vec<f64>), StepError> {
        let band_steps = g.sample_steps(band_interval);
        let times = g.step_times();
        let job = ChunkJob {
            systems: &set.systems,
            y0: &set.y0,
            schedule: set.schedule,
            grid: g,
            band_steps: &band_steps,
            limits: &[],
        };
        let out = CpuBackend::default().run(&job).map_err(|e| StepError::Check(e.to_string()))?;
        Ok((out, band_steps.iter().map(|&i| times[i]).collect()))
    };
    let (coarse, fine) = (grid_of(dt), grid_of(0.5 * dt));
    if fine.steps() > MAX_STEPS {
        return Err(StepError::TooManySteps { dt, steps: fine.steps(), max: MAX_STEPS });
    }
    let ((a, ta), (b, tb)) = (run(&coarse)?, run(&fine)?);
    let mut worst: f64 = 0.0;
    let mut compared = 0;
    for (x, y) in a.iter().zip(&b) {
        match (&x.failure, &y.failure) {
            (None, None) => compared += 1,
            // A variant that fails at one step and not the other is not
            // resolved at the coarser one.
            (None, Some(_)) | (Some(_), None) => return Ok((f64::INFINITY, compared)),
            (Some(_), Some(_)) => continue,
        }
        for k in 0..x.peak.len() {
            worst = worst.max((x.peak[k] - y.peak[k]).abs()).max((x.last[k] - y.last[k]).abs());
        }
        // Band samples at the times both grids share (sample 0 is the start).
        let n = x.peak.len();
        for (i, t) in ta.iter().enumerate() {
            if let Some(j) = tb.iter().position(|u| (u - t).abs() <= 1e-9 * t.max(1.0)) {
                for k in 0..n {
                    let (u, v) = (x.bands[(1 + i) * n + k], y.bands[(1 + j) * n + k]);
                    worst = worst.max((u - v).abs() as f64);
                }
            }
        }
    }
    Ok((worst, compared))
}

/// The stiffness of a system: the largest diagonal rate `|A_kk|` (1/s)
/// over the schedule's probe points `probes` (its Jacobian at uniform
/// `T_0` where the oil follows a law).
pub fn stiffness(a: &Affine, probes: &Probes) -> f64 {
    let n = a.n;
    let mut worst: f64 = 0.0;
    if a.is_affine() {
        // The diagonal alone, summed slot by slot as `Affine::eval` sums it.
        let st = &*a.structure;
        let mut diag = vec![0.0; n];
        for s in &probes.signals {
            diag.iter_mut().for_each(|x| *x = 0.0);
            for i in st.group_entries(0) {
                let e = st.entries[i];
                let sv = s[e.signal as usize];
                if e.row == e.col && sv != 0.0 {
                    diag[e.row as usize] += sv * a.coef[i];
                }
            }
            worst = diag.iter().fold(worst, |w, d| w.max(d.abs()));
        }
        return worst;
    }
    let t0 = vec![a.oil.as_ref().map_or(300.0, |o| o.t0_k); n];
    for s in &probes.signals {
        let m = a.jacobian(s, &t0);
        for k in 0..n {
            worst = worst.max(m[k][k].abs());
        }
    }
    worst
}

/// The runs the accuracy of a step is checked on: run 0 and the
/// [`CHECK_DRAWS`] stiffest of up to [`CHECK_POOL`] runs spread evenly
/// over the `total` runs (`params(i)` is run `i`'s).
pub fn check_runs(case: &Case, total: usize, params: &(dyn Fn(usize) -> Params + Sync)) -> Vec<usize> {
    use rayon::prelude::*;
    let pool: Vec<usize> = if total <= CHECK_POOL {
        (0..total).collect()
    } else {
        (0..CHECK_POOL).map(|j| j * total / CHECK_POOL).collect()
    };
    let mut scored: Vec<(f64, usize)> =
        pool.par_iter().map(|&i| (stiffness(&case.system(&params(i)), &case.probes), i)).collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut out = vec![0];
    out.extend(scored.iter().map(|&(_, i)| i).filter(|&i| i != 0).take(CHECK_DRAWS));
    out
}

/// The check sets of a case for the parameter sets `params`: its model
/// and, where it runs one beside, the conventional pump.
pub fn check_sets<'a>(
    case: &'a Case,
    params: &[Params],
    conventional: Option<&'a (Model, Schedule)>,
) -> Vec<CheckSet<'a>> {
    let mut out = vec![CheckSet {
        systems: params.iter().map(|p| case.system(p)).collect(),
        y0: params.iter().flat_map(|p| case.initial_state(p)).collect(),
        schedule: &case.schedule,
    }];
    if let Some((model, sched)) = conventional {
        let conv: Vec<(Params, f64)> = params
            .iter()
            .filter_map(|p| case.conventional_for(p))
            .map(|(m, q, _)| {
                let t0 = m.t0_k(&q);
                (q, t0)
            })
            .collect();
        out.push(CheckSet {
            systems: conv.iter().map(|(q, _)| model.system(q)).collect(),
            y0: conv.iter().flat_map(|(_, t0)| vec![*t0; model.node_count()]).collect(),
            schedule: sched,
        });
    }
    out
}

/// The step for `sets` on `case`'s grid: `stable_dt` (the stability
/// bound's automatic step) halved until it is accurate, or the user's
/// step checked; `Err` where the check would take more than
/// [`MAX_STEPS`] steps.
pub fn accurate_step(
    case: &Case,
    sets: &[CheckSet],
    stable_dt: f64,
    band_interval: f64,
) -> Result<StepCheck, StepError> {
    let tol = case.simulation.tolerance_k;
    let grid_of = |dt: f64| case.grid_with(dt);
    let change = |dt: f64| -> Result<(f64, usize), StepError> {
        let (mut worst, mut compared): (f64, usize) = (0.0, 0);
        for s in sets {
            let (w, n) = halving_change(s, &grid_of, dt, band_interval)?;
            worst = worst.max(w);
            compared += n;
        }
        Ok((worst, compared))
    };
    if let Some(dt) = case.simulation.dt_s {
        let (c, compared) = change(dt)?;
        return Ok(StepCheck { dt, halving_change_k: c, tolerance_k: tol, stable_dt, fixed: true, compared });
    }
    let systems: usize = sets.iter().map(|s| s.systems.len()).sum();
    let work_of = |dt: f64| systems * (grid_of(dt).steps() + grid_of(0.5 * dt).steps());
    let mut dt = stable_dt;
    let cap = MAX_SEARCH_WORK.max(SEARCH_WORK_SHARE * work_of(dt));
    let (mut work, mut last): (usize, Option<(f64, f64)>) = (0, None);
    loop {
        work += work_of(dt);
        if let Some((prev_dt, prev_c)) = last.filter(|_| work > cap) {
            return Err(StepError::NoAccurateStep { cap, dt: prev_dt, change: prev_c, tolerance: tol });
        }
        let (c, compared) = change(dt)?;
        if c <= ACCEPT_SHARE * tol {
            return Ok(StepCheck { dt, halving_change_k: c, tolerance_k: tol, stable_dt, fixed: false, compared });
        }
        last = Some((dt, c));
        // The next step below half of this one (each halving cuts the RK4
        // error about sixteen times): a round step, or half a divisor of
        // the output interval.
        dt = step_at_most(0.5 * dt, case.step_cap());
    }
}
