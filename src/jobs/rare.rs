//! The rare-event job behind `run` on a sweep file with a `[rare]`
//! section: every estimator of `stats::rare` driven through a backend.
//!
//! A point `u` of the standard normal space becomes a variant as a sweep's
//! draw does (`sampling`): `z = L u` with `L` the Cholesky factor of the
//! copula's normal correlation (none without `[[correlation]]`), then each
//! input `x_j = F_j^-1(Phi(z_j))` (clamped to `[1e-16, 1 - 1e-16]`, as the
//! designs are). Each call of an estimator is one batch of variants,
//! integrated in the backend's chunks; the response is the peak
//! temperature (C) of the limit's node, as the backend computed it (not
//! rounded as `variants.csv` is), and `+inf` for a run that ran away
//! thermally (the oil law's leakage reached the pump flow: the temperatures
//! would climb without bound, an exceedance of every limit).

use crate::engine::plan::Plan;
use crate::engine::Backend;
use crate::input::rare::{RareMethod, RareSpec};
use crate::input::sweep::Limit;
use crate::input::InputError;
use crate::io::folder::OutputDir;
use crate::io::manifest::{Body, FolderCommand, Header, Manifest, RareBody, StepAccuracy, UncertainRecord};
use crate::io::rare as rare_io;
use crate::jobs::error::{JobError, Result};
use crate::model::params::{to_celsius, Params};
use crate::sampling::Copula;
use crate::stats::rare::{self as rare, Estimate, LimitResult, Point, Settings};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Points per call of plain Monte Carlo: bounds its memory.
const MC_BATCH: usize = 1 << 16;

/// What a finished study reports.
pub struct RareReport {
    pub out: PathBuf,
    pub results: Vec<LimitResult>,
    pub runs: u64,
    pub wall_s: f64,
}

/// Standard normal points to variants' parameters and peak temperatures.
pub struct Evaluator<'a> {
    plan: &'a Plan,
    backend: &'a dyn Backend,
    fallback: Option<&'a dyn Backend>,
    copula: Copula,
    /// The node whose peak is the response.
    pub node: usize,
    /// Runs so far.
    pub runs: u64,
    /// Of them, the runs that ran away (response `+inf`).
    pub runaways: u64,
}

impl<'a> Evaluator<'a> {
    pub fn new(plan: &'a Plan, backend: &'a dyn Backend, fallback: Option<&'a dyn Backend>, node: usize) -> Self {
        let copula = Copula::of_ranks(plan.spec.uncertain.len(), plan.spec.rank_corr.as_deref());
        Evaluator { plan, backend, fallback, copula, node, runs: 0, runaways: 0 }
    }

    /// The uncertain inputs' values (file units) at `u`.
    pub fn inputs(&self, u: &[f64]) -> Vec<f64> {
        self.inputs_z(&self.copula.correlate(u))
    }

    /// The uncertain inputs' values (file units) at the copula's normal
    /// point `z` (`z = L u`).
    pub fn inputs_z(&self, z: &[f64]) -> Vec<f64> {
        crate::sampling::values_at(&self.plan.spec.uncertain, &Copula::unit_of_normal(z))
    }

    /// The variant's parameters at the normal point `z`, checked as a
    /// sweep's draws are.
    fn params_z(&self, z: &[f64]) -> Result<Params, InputError> {
        let p = crate::engine::plan::params_at(&self.plan.case, &self.plan.spec, &Copula::unit_of_normal(z));
        self.plan.case.model.validate(&p, &self.plan.case.schedule).map_err(|v| {
            InputError::new(
                &self.plan.case.file,
                format!("uncertain.{}", v.key),
                format!(
                    "in the tail of the inputs the study reached {v}; truncate the distribution (truncnormal, or uniform bounds) so that every value is allowed"
                ),
            )
        })?;
        Ok(p)
    }

    /// The outputs of the variants at the normal points `zs`, one batch
    /// (a failure stays in its output).
    fn run_z(&mut self, zs: &[Point]) -> Result<Vec<crate::engine::VariantOutput>> {
        let plan = self.plan;
        let prepared: Vec<(crate::model::Affine, Vec<f64>)> = zs
            .par_iter()
            .map(|z| -> Result<_> {
                let p = self.params_z(z)?;
                let aff = plan.system(&p);
                if let Err(stable) = crate::integrate::check_step_at(&aff, &plan.case.probes, plan.dt) {
                    return Err(InputError::new(
                        &plan.case.file,
                        "simulation.dt_s",
                        format!(
                            "the step {} s is above the stability bound {stable:.4} s of a variant the study reached; set a smaller simulation.dt_s",
                            plan.dt
                        ),
                    )
                    .into());
                }
                Ok((aff, plan.case.initial_state(&p)))
            })
            .collect::<Result<Vec<_>>>()?;
        let (systems, y0): (Vec<crate::model::Affine>, Vec<Vec<f64>>) = prepared.into_iter().unzip();
        let y0: Vec<f64> = y0.into_iter().flatten().collect();
        let n = plan.model().node_count();
        // The runs are numbered within the study.
        let outputs =
            crate::engine::driver::run_systems(plan, &systems, &y0, self.backend, self.fallback, self.runs as usize)?;
        let mut out = Vec::with_capacity(zs.len());
        for (aff, mut o) in systems.iter().zip(outputs) {
            // The oil law's Jacobian follows the state: the step is
            // re-checked at the states the variant visited, as in a sweep.
            if let Some(f) = crate::engine::driver::visited_unstable(plan, n, aff, &o) {
                o.failure = Some(f);
            }
            out.push(o);
        }
        self.runs += zs.len() as u64;
        Ok(out)
    }

    /// The peak temperature (C) of the node at every standard normal point
    /// `u`, one batch; `+inf` for a run that ran away.
    pub fn eval(&mut self, pts: &[Point]) -> Result<Vec<f64>> {
        let zs: Vec<Point> = pts.iter().map(|u| self.copula.correlate(u)).collect();
        let node = self.node;
        let mut out = Vec::with_capacity(pts.len());
        for o in self.run_z(&zs)? {
            if let Some(crate::engine::Failure::Runaway { .. }) = o.failure {
                self.runaways += 1;
                out.push(f64::INFINITY);
                continue;
            }
            if let Some(f) = &o.failure {
                return Err(JobError::failed(format!("a variant of the rare-event study failed: {f}")));
            }
            let peak = o.peak[node];
            if !peak.is_finite() {
                return Err(JobError::failed("a variant of the rare-event study has a non-finite peak"));
            }
            out.push(to_celsius(peak));
        }
        Ok(out)
    }

    /// Every node's peak temperature (C) at the copula's normal points
    /// `zs`, one batch; a variant that fails is an error naming `what`.
    pub fn peaks_z(&mut self, zs: &[Point], what: &str) -> Result<Vec<Vec<f64>>> {
        let first = self.runs;
        self.run_z(zs)?
            .into_iter()
            .enumerate()
            .map(|(i, o)| match &o.failure {
                Some(f) => Err(JobError::failed(format!("run {} of {what} failed: {f}", first + i as u64))),
                None => Ok(o.peak.iter().map(|&k| to_celsius(k)).collect()),
            })
            .collect()
    }
}

/// The estimators' settings for one limit.
pub fn settings(plan: &Plan, r: &RareSpec, limit: &Limit) -> Settings {
    Settings {
        dims: plan.spec.uncertain.len(),
        limit: limit.limit_c,
        confidence: plan.spec.confidence,
        seed: r.seed,
        p0: r.p0,
        samples: r.samples,
        mc_samples: r.mc_samples,
        budget: r.budget,
        max_levels: r.max_levels,
        mc_batch: MC_BATCH,
        repeats: r.repeats,
    }
}

/// Every method of the study for one limit.
pub fn study_limit(
    plan: &Plan,
    r: &RareSpec,
    limit: &Limit,
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
) -> Result<LimitResult> {
    let s = settings(plan, r, limit);
    let mut ev = Evaluator::new(plan, backend, fallback, limit.index);
    let mut estimates = Vec::new();
    let mut runaways = Vec::new();
    let mut levels = Vec::new();
    let mut design = None;
    let (mut form_runs, mut form_runaways) = (0, 0);
    for &m in &r.methods {
        let before = ev.runaways;
        let mut eval = |pts: &[Point]| ev.eval(pts);
        match m {
            RareMethod::Subset => {
                let res = rare::subset_repeated(&s, &mut eval)?;
                levels = res.levels;
                estimates.push(res.estimate);
            }
            RareMethod::Form => {
                let (e, dp) = rare::form(&s, &mut eval)?;
                form_runs = e.runs;
                design = dp;
                estimates.push(e);
            }
            RareMethod::Importance => continue,
            RareMethod::Mc => estimates.push(rare::monte_carlo(&s, &mut eval)?),
        }
        runaways.push(ev.runaways - before);
        if m == RareMethod::Form {
            form_runaways = ev.runaways - before;
        }
    }
    // Importance sampling after FORM (methods are sorted, FORM comes later);
    // its runs, and so its runaways, include FORM's.
    if let Some(pos) = r.methods.iter().position(|&m| m == RareMethod::Importance) {
        let before = ev.runaways;
        let mut eval = |pts: &[Point]| ev.eval(pts);
        let e = match &design {
            Some(dp) => rare::importance(&s, dp, form_runs, &mut eval)?,
            None => Estimate::none(
                RareMethod::Importance,
                form_runs,
                estimates
                    .iter()
                    .find(|e| e.method == RareMethod::Form)
                    .map(|e| e.status.clone())
                    .unwrap_or(rare::Status::NotConverged),
            ),
        };
        estimates.insert(pos, e);
        runaways.insert(pos, form_runaways + ev.runaways - before);
    }
    let design = design.map(|dp| {
        let x = Evaluator::new(plan, backend, fallback, limit.index).inputs(&dp.u);
        (dp, x)
    });
    Ok(LimitResult { limit: limit.clone(), estimates, levels, design, runaways })
}

/// Run the study of `plan.spec.rare` into `out`.
pub fn run_rare(
    plan: &Plan,
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
    out: &Path,
    force: bool,
) -> Result<RareReport> {
    let r = plan.spec.rare.as_ref().ok_or_else(|| JobError::failed("the sweep has no [rare] section"))?;
    backend
        .supports(&plan.grid, plan.limits_k.len())
        .map_err(|why| crate::engine::driver::RunError::Unsupported { backend: backend.name().to_string(), why })?;
    let dir = OutputDir::create(out, force)?;
    let start = Instant::now();
    let mut results = Vec::new();
    for limit in &r.limits {
        results.push(study_limit(plan, r, limit, backend, fallback)?);
    }
    let wall_s = start.elapsed().as_secs_f64();
    let runs: u64 = results.iter().map(LimitResult::runs).sum();
    let settings_of = |l: &Limit| settings(plan, r, l);
    let events = rare_io::events_table(&results, plan.spec.confidence, &settings_of);
    let levels = rare_io::levels_table(&results);
    let design = rare_io::design_table(&results, &plan.spec.uncertain);
    dir.write("rare_events.csv", events.to_csv())?;
    dir.write("rare_levels.csv", levels.to_csv())?;
    dir.write("rare_design_points.csv", design.to_csv())?;
    let fig = rare_io::levels_figure(&results)?;
    dir.write("rare_levels.png", &fig.png)?;
    dir.write("rare_levels.svg", &fig.svg)?;
    let adapter = backend.adapter();
    let info = vec![
        ("sweep file".to_string(), plan.case.file.clone()),
        ("network".to_string(), format!("{} ({} nodes)", plan.model().name(), plan.model().node_count())),
        (
            "methods, seed".to_string(),
            format!("{}, {}", r.methods.iter().map(|m| m.name()).collect::<Vec<_>>().join(", "), r.seed),
        ),
        (
            "p0, level population, budget".to_string(),
            format!("{}, {}, {} runs per method and limit", r.p0, r.samples, r.budget),
        ),
        ("backend".to_string(), format!("{} ({adapter})", backend.name())),
        ("integrator".to_string(), plan.integrator_text()),
        ("step accuracy".to_string(), plan.step_check.describe()),
        ("wall time".to_string(), format!("{wall_s:.2} s for {runs} runs")),
    ];
    dir.write("report.html", rare_io::report_html(plan, &results, &settings_of, &fig, &info, &dir.data_files()))?;
    let mut header = Header::of(&plan.case, FolderCommand::Run, backend.name(), plan.dt, plan.steps());
    header.files = dir.listing("manifest.json");
    header.wall_time_s = wall_s;
    let body = RareBody {
        adapter,
        confidence: plan.spec.confidence,
        limits_c: r.limits.iter().map(|l| (l.node.clone(), l.limit_c)).collect(),
        method: r.methods.clone(),
        model: plan.model().name().to_string(),
        runs: runs as usize,
        seed: r.seed,
        step_accuracy: StepAccuracy::of(&plan.step_check),
        uncertain: UncertainRecord::all(&plan.spec.uncertain),
    };
    let m = Manifest { header, body: Body::Rare(body) };
    dir.write("manifest.json", m.to_json())?;
    let out = dir.commit()?;
    Ok(RareReport { out, results, runs, wall_s })
}

/// The table printed at the end of a study.
pub fn print_table(results: &[LimitResult], s_of: &dyn Fn(&Limit) -> Settings) {
    println!(
        "{:<16} {:>8} {:<11} {:>11} {:>7} {:>23} {:>9}  status",
        "node", "limit C", "method", "P(exceed)", "cov", "95 % interval", "runs"
    );
    for l in results {
        let s = s_of(&l.limit);
        for (i, e) in l.estimates.iter().enumerate() {
            let f = |x: f64| if x.is_finite() { format!("{x:.3e}") } else { "-".to_string() };
            let cov = if e.cov.is_finite() { format!("{:.3}", e.cov) } else { "-".to_string() };
            println!(
                "{:<16} {:>8.2} {:<11} {:>11} {:>7} {:>23} {:>9}  {}",
                l.limit.node,
                l.limit.limit_c,
                e.method.name(),
                f(e.probability),
                cov,
                format!("[{}, {}]", f(e.ci.0), f(e.ci.1)),
                e.runs,
                rare_io::status_text(l, i, &s)
            );
        }
    }
}
