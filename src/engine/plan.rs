//! A checked sweep: the case, the sweep sections, the design, the shard,
//! the common step and time grid, the band samples and the limits. Made
//! before any variant is integrated or a GPU is touched.

use super::row::Row;
use crate::input::case::Case;
use crate::input::sweep::SweepSpec;
use crate::input::InputError;
use crate::integrate::{auto_step, TimeGrid, LANES};
use crate::model::params::{to_kelvin, Params};
use crate::model::{Affine, Checker, Model};
use crate::sampling::{Design, Method};
use rayon::prelude::*;
use std::ops::Range;

/// One slice `k` of `n` (1-based) of a sweep's runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub k: u64,
    pub n: u64,
}

impl Shard {
    pub const WHOLE: Shard = Shard { k: 1, n: 1 };

    /// Parse `K/N` with `1 <= K <= N`.
    pub fn parse(s: &str) -> Result<Shard, InputError> {
        let bad = |m: String| InputError::flag("--shard", m);
        let (a, b) = s.split_once('/').ok_or_else(|| bad(format!("{s:?}: expected K/N, e.g. 3/8")))?;
        let k: u64 = a.trim().parse().map_err(|_| bad(format!("{s:?}: K must be a whole number")))?;
        let n: u64 = b.trim().parse().map_err(|_| bad(format!("{s:?}: N must be a whole number")))?;
        if n == 0 || k == 0 || k > n {
            return Err(bad(format!("{s:?}: need 1 <= K <= N")));
        }
        Ok(Shard { k, n })
    }

    /// The runs of this shard out of `total`.
    pub fn range(&self, total: usize) -> Range<usize> {
        let lo = (total as u128 * (self.k - 1) as u128 / self.n as u128) as usize;
        let hi = (total as u128 * self.k as u128 / self.n as u128) as usize;
        lo..hi
    }

    pub fn is_whole(&self) -> bool {
        self.n == 1
    }
}

/// A checked sweep, ready to run.
pub struct Plan {
    pub case: Case,
    pub spec: SweepSpec,
    pub design: Design,
    pub shard: Shard,
    /// Runs of this shard.
    pub range: Range<usize>,
    /// The common RK4 step (s) and grid.
    pub dt: f64,
    pub grid: TimeGrid,
    /// What the accuracy check of the step found ([`super::accuracy`]).
    pub step_check: super::accuracy::StepCheck,
    /// Band sample steps (into the grid's step ends) and their times (s);
    /// time 0 comes first in `band_times`.
    pub band_steps: Vec<usize>,
    pub band_times: Vec<f64>,
    /// (node, limit K) for the first-crossing times.
    pub limits_k: Vec<(usize, f64)>,
}

impl Plan {
    /// Build and check the plan. Every draw of the whole design is checked
    /// against the parameter ranges up front; with an automatic step, the
    /// step is the same for every shard (the bound over all variants).
    pub fn new(case: Case, spec: SweepSpec, shard: Shard) -> Result<Plan, InputError> {
        let total = spec.runs() as usize;
        if shard.n as usize > total {
            return Err(InputError::flag(
                "--shard",
                format!("{}/{}: more shards than the {total} runs", shard.k, shard.n),
            ));
        }
        let range = shard.range(total);
        let file = case.file.clone();
        check_memory(&file, &spec, case.model.node_count(), range.len(), total)?;
        let design =
            Design::new(spec.method, spec.uncertain.len(), spec.samples as usize, spec.seed, spec.rank_corr.as_deref());
        debug_assert_eq!(design.runs(), total);
        // Every draw, in parallel, checked and (for the automatic step)
        // tested at the step's threshold in one pass; the first bad one by index.
        // The rules a draw can change (the others hold as for the nominal
        // parameters, which the case has met).
        let drawn: Vec<usize> = spec.uncertain.iter().map(|u| u.index).collect();
        let checker = case.model.checker(&case.schedule).for_draws(&case.params, &drawn);
        let stable_dt = match case.simulation.dt_s {
            Some(dt) => {
                let bad = (0..total).into_par_iter().find_first(|&i| {
                    let p = variant_params(&case, &spec, &design, i);
                    checker.validate(&p).is_err()
                });
                match bad {
                    Some(i) => return Err(bad_draw(&case, &spec, &design, &checker, i)),
                    None => dt,
                }
            }
            None => auto_step_over(&case, &spec, &design, &checker, total, case.step_cap())?,
        };
        // The step is accurate on the first run and the stiffest draws, not
        // only stable (or the user's step is checked and reported).
        let params = |i: usize| variant_params(&case, &spec, &design, i);
        let runs = super::accuracy::check_runs(&case, total, &params);
        let check_params: Vec<Params> = runs.iter().map(|&i| params(i)).collect();
        let sets = super::accuracy::check_sets(&case, &check_params, None);
        let step_check = super::accuracy::accurate_step(&case, &sets, stable_dt, spec.band_interval_s)
            .map_err(|m| InputError::new(&file, "simulation.dt_s", m.to_string()))?;
        drop(sets);
        let dt = step_check.dt;
        let grid = case.grid_with(dt);
        let band_steps = grid.sample_steps(spec.band_interval_s);
        let times = grid.step_times();
        let mut band_times = vec![0.0];
        band_times.extend(band_steps.iter().map(|&i| times[i]));
        let limits_k = spec.limits.iter().map(|l| (l.index, to_kelvin(l.limit_c))).collect();
        Ok(Plan { case, spec, design, shard, range, dt, grid, step_check, band_steps, band_times, limits_k })
    }

    /// The job of integrating `systems` from the initial states `y0` (`n`
    /// per variant) on this plan's schedule, grid, band samples and limits.
    pub fn job<'a>(&'a self, systems: &'a [Affine], y0: &'a [f64]) -> super::ChunkJob<'a> {
        super::ChunkJob {
            systems,
            y0,
            schedule: &self.case.schedule,
            grid: &self.grid,
            band_steps: &self.band_steps,
            limits: &self.limits_k,
        }
    }

    /// Total runs of the design (all shards).
    pub fn total_runs(&self) -> usize {
        self.design.runs()
    }

    /// Parameters of run `i`.
    pub fn params(&self, i: usize) -> Params {
        variant_params(&self.case, &self.spec, &self.design, i)
    }

    /// Steps of the grid.
    pub fn steps(&self) -> usize {
        self.grid.steps()
    }

    /// The integrator, its step and the grid's steps, as the reports' "Run"
    /// tables give them (`rk4, dt = 0.2 s, 18000 steps`).
    pub fn integrator_text(&self) -> String {
        format!("{}, dt = {}, {} steps", self.case.simulation.integrator.name(), self.dt_text(), self.steps())
    }

    /// The step as [`crate::integrate::step_text`] writes it (`0.2 s`,
    /// `10/57 s = 0.17544 s`).
    pub fn dt_text(&self) -> String {
        crate::integrate::step_text(self.dt, self.case.step_cap())
    }

    /// The model every variant runs.
    pub fn model(&self) -> &Model {
        &self.case.model
    }

    /// Run `i`'s system (kelvin).
    pub fn system(&self, p: &Params) -> Affine {
        self.case.system(p)
    }
}

/// The automatic step over every run of the design:
/// `auto_step(min_i s_i, cap)` for the runs' exact stable steps `s_i`,
/// without computing every `s_i`. Start from the first run; its step `d`
/// stands unless some run is unstable at
/// `2 d` (the least stable step that still gives `d`), which is one
/// evaluation of the stability polynomial per eigenvalue (none where
/// Gershgorin's bound clears `2 d`). A run that fails has its own step
/// computed and lowers `d`; the runs already passed stay stable at the
/// smaller step. The result is the same step as from every `s_i`.
///
/// The same pass checks each draw's parameters (`checker`) before its
/// stability, so that a draw's parameters are made once: the first draw
/// that breaks a rule is the error, as from a pass of the checks alone
/// (every draw before it has been checked).
fn auto_step_over(
    case: &Case,
    spec: &SweepSpec,
    design: &Design,
    checker: &Checker,
    total: usize,
    cap: f64,
) -> Result<f64, InputError> {
    let params = |i: usize| variant_params(case, spec, design, i);
    let first = 0;
    let p0 = params(first);
    if checker.validate(&p0).is_err() {
        return Err(bad_draw(case, spec, design, checker, first));
    }
    let mut stable = case.stable_step(&p0);
    let mut dt = auto_step(stable, cap);
    let mut from = 0;
    loop {
        let threshold = 2.0 * dt / (1.0 + 1e-12);
        // The draws in chunks of one per vector lane of the stability test
        // (`Case::first_unstable`): in each, the first that breaks a rule
        // or is unstable, the stability tested on the draws before any that
        // breaks a rule (as one draw at a time would).
        let chunks = (total - from).div_ceil(LANES);
        let hit = (0..chunks).into_par_iter().find_map_first(|c| {
            let lo = from + c * LANES;
            let ps: Vec<Params> = (lo..total.min(lo + LANES)).map(params).collect();
            let bad = ps.iter().position(|p| checker.validate(p).is_err());
            let checked = &ps[..bad.unwrap_or(ps.len())];
            case.first_unstable(checked, threshold).or(bad).map(|k| lo + k)
        });
        match hit {
            None => return Ok(dt),
            Some(i) => {
                let p = params(i);
                if checker.validate(&p).is_err() {
                    return Err(bad_draw(case, spec, design, checker, i));
                }
                stable = stable.min(case.stable_step(&p));
                dt = auto_step(stable, cap);
                from = i;
            }
        }
    }
}

/// The error of draw `i`, which breaks a rule of the model.
fn bad_draw(case: &Case, spec: &SweepSpec, design: &Design, checker: &Checker, i: usize) -> InputError {
    let p = variant_params(case, spec, design, i);
    let v = checker.validate(&p).expect_err("the draw breaks a rule");
    let sampled = spec.uncertain.iter().any(|u| u.key == v.key);
    let key = if sampled { format!("uncertain.{}", v.key) } else { "uncertain".to_string() };
    InputError::new(
        &case.file,
        key,
        format!(
            "draw {i} gives {}; truncate the distribution (truncnormal, or uniform bounds) so that every draw is allowed",
            v
        ),
    )
}

/// Bytes one variant's row of a network of `nodes` nodes takes in memory
/// until the statistics are done (its peaks, times and finals are three
/// vectors of the nodes; each allocation costs about 16 bytes more).
pub fn row_bytes(spec: &SweepSpec, nodes: usize) -> usize {
    std::mem::size_of::<Row>() + 3 * (8 * nodes + 16) + 8 * spec.uncertain.len() + 24 * spec.limits.len() + 48
}

/// Memory the machine can give (Linux: MemAvailable), if known.
fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Bytes the design of `total` runs takes while it is built: a Latin
/// hypercube keeps one stratum index per run and input (every shard builds
/// the whole hypercube), and inducing a rank correlation needs scores,
/// their order and the new strata besides.
pub fn design_bytes(spec: &SweepSpec, total: usize) -> u64 {
    let d = spec.uncertain.len() as u64;
    match spec.method {
        Method::Lhs if spec.rank_corr.is_some() => total as u64 * d * 20,
        Method::Lhs => total as u64 * d * 4,
        _ => 0,
    }
}

/// Refuse a shard whose rows (and design) would not fit in memory, saying
/// how much it would need (the rows stay in memory for the statistics).
fn check_memory(file: &str, spec: &SweepSpec, nodes: usize, runs: usize, total: usize) -> Result<(), InputError> {
    let need = runs as u64 * row_bytes(spec, nodes) as u64 + design_bytes(spec, total) + (256 << 20);
    if let Some(avail) = available_memory() {
        if need > avail {
            return Err(InputError::new(
                file,
                "sweep.samples (or --samples)",
                format!(
                    "{runs} runs need about {:.1} GiB for their rows (and the design of all {total} runs), more than the {:.1} GiB available; split the sweep with --shard K/N",
                    need as f64 / (1u64 << 30) as f64,
                    avail as f64 / (1u64 << 30) as f64
                ),
            ));
        }
    }
    Ok(())
}

/// The nominal parameters with run `i`'s draws applied (and the
/// parameters that follow them recomputed).
pub fn variant_params(case: &Case, spec: &SweepSpec, design: &Design, i: usize) -> Params {
    if spec.uncertain.is_empty() {
        return case.params.clone();
    }
    params_at(case, spec, &design.point(i))
}

/// The nominal parameters with the uncertain inputs at the unit point `u`
/// (one coordinate per input, the copula applied): each input its
/// distribution's quantile, the parameters that follow them recomputed.
pub fn params_at(case: &Case, spec: &SweepSpec, u: &[f64]) -> Params {
    let values = crate::sampling::values_at(&spec.uncertain, u);
    let set: Vec<(usize, f64)> = spec.uncertain.iter().map(|unc| unc.index).zip(values).collect();
    case.variant(&set)
}
