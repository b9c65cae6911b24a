//! The sweep sections of a case file, parsed and checked:
//!
//! ```toml
//! [sweep]
//! samples = 10000          # N (Saltelli: base N, N(d+2) runs)
//! seed = 1
//! method = "lhs"           # mc | lhs | sobol | saltelli
//! confidence = 0.95        # for every interval
//! coverage = 0.95          # Wilks tolerance coverage
//! band_interval_s = 30     # spacing of the band samples
//! max_failed_fraction = 0.01
//! shapley = "permutation"  # Shapley effects (correlated inputs allowed): "permutation" or "given-data" (= true)
//! shapley_permutations = 4000  # the permutation estimator's permutations, (d - 1) x 3 runs each
//! convergence_target = 0.02 # saltelli: stop once every total index's
//!                          # interval half-width is below it
//! time_resolved = true     # indices at every band time (sensitivity_time.csv)
//! required_probability = 1e-3  # the most P(exceed) each limit may have: the report's pass/fail
//!
//! [uncertain]
//! k_fwp = { dist = "uniform", min = 800, max = 1200 }
//! k_wpa = { dist = "relative", pm = 0.2 }     # uniform +/-20 % of nominal
//! eta_v = { dist = "truncnormal", mean = 0.92, std = 0.01, min = 0.88, max = 0.96 }
//!
//! [[correlation]]
//! a = "k_fwp"
//! b = "k_fwa"
//! rank = 0.5               # Spearman, imposed by a Gaussian copula
//!
//! [limits]                 # C, per node id
//! pump_outlet = 135.0
//! ```

use crate::input::case::{Case, FLUID_LIMITS};
use crate::input::{closest, unknown_key, InputError, Section};
use crate::model::params::{Bound, OIL_LAW_KEYS};
use crate::sampling::{cholesky, normal_correlation, Dist, Method, Uncertain, SOBOL_MAX_DIMS};

const SWEEP_KEYS: &[&str] = &[
    "samples",
    "seed",
    "method",
    "confidence",
    "coverage",
    "band_interval_s",
    "max_failed_fraction",
    "shapley",
    "shapley_permutations",
    "convergence_target",
    "time_resolved",
    "required_probability",
];
const DIST_NAMES: &[&str] = &["uniform", "relative", "normal", "truncnormal", "lognormal", "triangular"];

/// Most node limits one sweep may set (the first-crossing times of each
/// are tracked by every backend; the GPU's state holds this many).
pub const MAX_LIMITS: usize = 8;

/// Most runs a sweep may ask for.
pub const MAX_RUNS: u64 = 100_000_000;

/// The sweep part of a file.
#[derive(Clone, Debug)]
pub struct SweepSpec {
    pub samples: u64,
    pub seed: u64,
    pub method: Method,
    pub confidence: f64,
    pub coverage: f64,
    pub band_interval_s: f64,
    pub max_failed_fraction: f64,
    /// Whether `sensitivity.csv` carries Shapley effects, and by which estimator.
    pub shapley: crate::input::sensitivity::Shapley,
    /// Saltelli only: stop at the first power-of-two base sample count at
    /// which every total index's interval half-width is below this.
    pub convergence_target: Option<f64>,
    /// Whether to write the indices at every band sample time.
    pub time_resolved: bool,
    /// The most probability of exceeding each limit that the study's
    /// requirement allows: the report says pass, fail or undecided against
    /// it (the exit status does not change).
    pub required_probability: Option<f64>,
    /// In MODEL.md order.
    pub uncertain: Vec<Uncertain>,
    /// Full Spearman matrix over `uncertain`, if any pair is correlated.
    pub rank_corr: Option<Vec<Vec<f64>>>,
    pub limits: Vec<Limit>,
    /// The `[rare]` study, if the file asks for one.
    pub rare: Option<crate::input::rare::RareSpec>,
}

pub use crate::input::limit::Limit;

impl SweepSpec {
    /// The sweep sections of `case` (defaults where absent: a case file with
    /// no sweep sections is a sweep of identical nominal variants).
    /// Long: the `[sweep]` keys in the file's order, each check beside its key and its message.
    pub fn parse(case: &Case) -> Result<SweepSpec, InputError> {
        let file = case.file.as_str();
        let top = Section::new(file, "", &case.table);
        let empty = toml::Table::new();
        let sw = top.table_opt("sweep")?.unwrap_or(Section::new(file, "sweep", &empty));
        sw.only(SWEEP_KEYS)?;
        let samples = sw.u64_opt("samples")?.unwrap_or(1000);
        let seed = sw.u64_opt("seed")?.unwrap_or(1);
        let method = match sw.str_opt("method")? {
            None => Method::Lhs,
            Some(m) => Method::parse(m).ok_or_else(|| {
                let hint = closest(m, Method::NAMES).map(|s| format!("; did you mean {s:?}?")).unwrap_or_default();
                sw.err("method", format!("{m:?}: must be one of mc, lhs, sobol, saltelli{hint}"))
            })?,
        };
        let unit = |key: &str, default: f64| -> Result<f64, InputError> {
            let v = sw.f64_opt(key)?.unwrap_or(default);
            if !(v > 0.0 && v < 1.0) {
                return Err(sw.err(key, format!("{v}: must be in (0, 1)")));
            }
            Ok(v)
        };
        let confidence = unit("confidence", 0.95)?;
        let coverage = unit("coverage", 0.95)?;
        let max_failed_fraction = sw.f64_opt("max_failed_fraction")?.unwrap_or(0.01);
        if !(0.0..=1.0).contains(&max_failed_fraction) {
            return Err(sw.err("max_failed_fraction", format!("{max_failed_fraction}: must be in [0, 1]")));
        }
        let t_end = case.simulation.t_end_s;
        let band_interval_s =
            sw.f64_opt("band_interval_s")?.unwrap_or((t_end / 200.0).max(case.simulation.output_interval_s));
        if band_interval_s <= 0.0 || t_end / band_interval_s > 400.0 {
            return Err(sw.err(
                "band_interval_s",
                format!("{band_interval_s}: must be > 0 and give at most 400 band samples over t_end_s = {t_end}"),
            ));
        }

        let uncertain = match top.table_opt("uncertain")? {
            Some(u) => parse_uncertain(&u, case)?,
            None => Vec::new(),
        };
        let rank_corr = parse_correlation(&top, &uncertain)?;
        let shapley = crate::input::sensitivity::parse_shapley(&sw, uncertain.len())?;
        let convergence_target = crate::input::sensitivity::convergence_target(&sw, method)?;
        let time_resolved = sw.bool_opt("time_resolved")?.unwrap_or(false);
        let required_probability = sw.f64_opt("required_probability")?;
        if let Some(p) = required_probability {
            if !(p > 0.0 && p < 1.0) {
                return Err(sw.err("required_probability", format!("{p}: must be a probability in (0, 1)")));
            }
        }
        if method == Method::Saltelli {
            if uncertain.is_empty() {
                return Err(sw.err("method", "\"saltelli\" needs at least one [uncertain] parameter"));
            }
            if rank_corr.is_some() {
                return Err(sw.err(
                    "method",
                    "\"saltelli\" Sobol indices assume independent inputs: remove [[correlation]], or use lhs with shapley = true",
                ));
            }
        }
        if matches!(method, Method::Sobol | Method::Saltelli) && 2 * uncertain.len() > SOBOL_MAX_DIMS {
            return Err(sw.err(
                "method",
                format!("the Sobol designs support at most {} uncertain parameters", SOBOL_MAX_DIMS / 2),
            ));
        }
        let limits = match top.table_opt("limits")? {
            Some(l) => parse_limits(&l, case)?,
            None => Vec::new(),
        };
        let rare = crate::input::rare::RareSpec::parse(&top, &case.model, &limits, seed)?;
        let spec = SweepSpec {
            samples,
            seed,
            method,
            confidence,
            coverage,
            band_interval_s,
            max_failed_fraction,
            shapley,
            convergence_target,
            time_resolved,
            required_probability,
            uncertain,
            rank_corr,
            limits,
            rare,
        };
        spec.check_samples(file, "sweep.samples")?;
        Ok(spec)
    }

    /// Total runs of the design.
    pub fn runs(&self) -> u64 {
        match self.method {
            Method::Saltelli => crate::sampling::SaltelliBlock { d: self.uncertain.len() }.runs(self.samples),
            _ => self.samples,
        }
    }

    /// The sample count must be usable; `where_` names the file and `key`
    /// the key or flag that set it.
    pub fn check_samples(&self, where_: &str, key: &str) -> Result<(), InputError> {
        if self.samples == 0 {
            return Err(InputError::new(where_, key, "0: a sweep needs at least one sample"));
        }
        if self.method == Method::Saltelli && self.samples < 2 {
            return Err(InputError::new(where_, key, "the Saltelli design needs at least 2 base samples"));
        }
        if self.runs() > MAX_RUNS {
            let gib = self.runs() as f64 * (self.uncertain.len() as f64 + 32.0) * 8.0 / (1u64 << 30) as f64;
            return Err(InputError::new(
                where_,
                key,
                format!(
                    "{} runs exceed the limit of {MAX_RUNS}: the per-variant results alone would need about {gib:.0} GiB; split the sweep with --shard",
                    self.runs()
                ),
            ));
        }
        if self.samples > u32::MAX as u64 {
            return Err(InputError::new(where_, key, "more than 2^32 samples"));
        }
        Ok(())
    }
}

fn parse_uncertain(sec: &Section, case: &Case) -> Result<Vec<Uncertain>, InputError> {
    let table = &case.model.net.table;
    let keys: Vec<&str> = table.names().collect();
    for k in sec.table.keys() {
        if table.index(k).is_none() {
            return Err(unknown_key(sec.file, &sec.path, k, &keys));
        }
    }
    let mut out = Vec::new();
    // The network's parameter order, so that the design's dimensions do
    // not depend on the order keys appear in the file.
    for (index, d) in table.decls.iter().enumerate() {
        let Some(t) = sec.table_opt(&d.name)? else { continue };
        if OIL_LAW_KEYS.contains(&d.name.as_str()) && !case.model.law {
            return Err(sec.err(
                &d.name,
                "the case's oil has constant properties: give the viscosity law in [parameters] \
                 (T_ref, T_nu1, nu_1, T_nu2, nu_2, f_visc) or a [fluid] preset before sweeping it",
            ));
        }
        let nominal = case.params.values[index];
        let dist = parse_dist(&t, nominal)?;
        check_support(&t, d, &dist)?;
        out.push(Uncertain { key: d.name.clone(), index, dist });
    }
    Ok(out)
}

fn parse_dist(t: &Section, nominal: f64) -> Result<Dist, InputError> {
    let name = t.str_opt("dist")?.ok_or_else(|| t.err("dist", format!("missing; one of {}", DIST_NAMES.join(", "))))?;
    let allowed: &[&str] = match name {
        "uniform" => &["dist", "min", "max"],
        "relative" => &["dist", "pm"],
        "normal" => &["dist", "mean", "std"],
        "truncnormal" => &["dist", "mean", "std", "min", "max"],
        "lognormal" => &["dist", "median", "sigma"],
        "triangular" => &["dist", "min", "mode", "max"],
        other => {
            let hint = closest(other, DIST_NAMES.iter().copied())
                .map(|s| format!("; did you mean {s:?}?"))
                .unwrap_or_default();
            return Err(t.err("dist", format!("{other:?}: must be one of {}{hint}", DIST_NAMES.join(", "))));
        }
    };
    t.only(allowed)?;
    let min_max = |t: &Section| -> Result<(f64, f64), InputError> {
        let (a, b) = (t.f64("min")?, t.f64("max")?);
        if a >= b {
            return Err(t.err("min", format!("{a}: must be below max = {b}")));
        }
        Ok((a, b))
    };
    let std = |t: &Section, key: &str| -> Result<f64, InputError> {
        let s = t.f64(key)?;
        if s <= 0.0 {
            return Err(t.err(key, format!("{s}: must be > 0")));
        }
        Ok(s)
    };
    Ok(match name {
        "uniform" => {
            let (min, max) = min_max(t)?;
            Dist::Uniform { min, max }
        }
        "relative" => {
            let pm = t.f64("pm")?;
            if !(pm > 0.0 && pm < 1.0) {
                return Err(
                    t.err("pm", format!("{pm}: the relative half-width must be in (0, 1), e.g. 0.2 for +/-20 %"))
                );
            }
            if nominal == 0.0 {
                return Err(t.err("pm", "the nominal value is 0: a relative range is empty; use uniform"));
            }
            let (a, b) = (nominal * (1.0 - pm), nominal * (1.0 + pm));
            Dist::Uniform { min: a.min(b), max: a.max(b) }
        }
        "normal" => Dist::Normal { mean: t.f64("mean")?, std: std(t, "std")? },
        "truncnormal" => {
            let (min, max) = min_max(t)?;
            Dist::TruncNormal { mean: t.f64("mean")?, std: std(t, "std")?, min, max }
        }
        "lognormal" => {
            let median = t.f64("median")?;
            if median <= 0.0 {
                return Err(t.err("median", format!("{median}: must be > 0")));
            }
            Dist::LogNormal { median, sigma: std(t, "sigma")? }
        }
        "triangular" => {
            let (min, max) = min_max(t)?;
            let mode = t.f64("mode")?;
            if !(min..=max).contains(&mode) {
                return Err(t.err("mode", format!("{mode}: must lie in [min, max] = [{min}, {max}]")));
            }
            Dist::Triangular { min, mode, max }
        }
        _ => unreachable!("checked above"),
    })
}

/// A bounded distribution must lie in the parameter's range where the
/// range's bounds are numbers; an unbounded one, and bounds that are
/// expressions of other parameters, are checked draw by draw when the plan
/// is made.
fn check_support(t: &Section, d: &crate::model::params::ParamDecl, dist: &Dist) -> Result<(), InputError> {
    if !dist.is_bounded() {
        return Ok(());
    }
    let (lo, hi) = dist.support();
    let num = |b: &Option<Bound>| match b {
        Some(Bound::Number(x)) => Some(*x),
        _ => None,
    };
    // An open bound may be the support's end: a draw is never exactly it.
    let below = num(&d.min).is_some_and(|m| lo < m);
    let above = num(&d.max).is_some_and(|m| hi > m);
    if below || above {
        return Err(
            t.err("dist", format!("its support [{lo}, {hi}] leaves the range of {}: {}", d.name, d.describe_range()))
        );
    }
    Ok(())
}

fn parse_correlation(top: &Section, uncertain: &[Uncertain]) -> Result<Option<Vec<Vec<f64>>>, InputError> {
    let Some(v) = top.table.get("correlation") else { return Ok(None) };
    let arr = match v {
        toml::Value::Array(a) => a,
        _ => return Err(top.err("correlation", "expected [[correlation]] entries with a, b and rank")),
    };
    if arr.is_empty() {
        // `correlation = []` clears correlations inherited from a base.
        return Ok(None);
    }
    let d = uncertain.len();
    let mut m = vec![vec![0.0; d]; d];
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let names: Vec<&str> = uncertain.iter().map(|u| u.key.as_str()).collect();
    for (i, e) in arr.iter().enumerate() {
        let path = format!("correlation[{i}]");
        let t = match e {
            toml::Value::Table(t) => Section::new(top.file, path, t),
            _ => return Err(top.err(&path, "expected a table with a, b and rank")),
        };
        t.only(&["a", "b", "rank"])?;
        let idx = |key: &str| -> Result<usize, InputError> {
            let name = t.str_opt(key)?.ok_or_else(|| t.err(key, "missing; an uncertain parameter name"))?;
            names.iter().position(|n| *n == name).ok_or_else(|| {
                let hint =
                    closest(name, names.iter().copied()).map(|s| format!("; did you mean `{s}`?")).unwrap_or_default();
                t.err(key, format!("{name:?} is not an [uncertain] parameter{hint}"))
            })
        };
        let (a, b) = (idx("a")?, idx("b")?);
        if a == b {
            return Err(t.err("b", "a parameter cannot be correlated with itself"));
        }
        let r = t.f64("rank")?;
        if !(r > -1.0 && r < 1.0) {
            return Err(t.err("rank", format!("{r}: a rank correlation must be in (-1, 1)")));
        }
        m[a][b] = r;
        m[b][a] = r;
    }
    if cholesky(&normal_correlation(&m)).is_none() {
        return Err(
            top.err("correlation", "the rank correlations are not consistent (the matrix is not positive definite)")
        );
    }
    Ok(Some(m))
}

fn parse_limits(sec: &Section, case: &Case) -> Result<Vec<Limit>, InputError> {
    let nodes = case.model.nodes();
    sec.only(&nodes)?;
    let mut out = Vec::new();
    for (index, node) in nodes.iter().enumerate() {
        // A number in C, or `"fluid.<limit>"`: the fluid preset's.
        let v = match sec.table.get(*node) {
            Some(toml::Value::String(s)) => fluid_limit(sec, node, s, case)?,
            _ => match sec.f64_opt(node)? {
                Some(v) => v,
                None => continue,
            },
        };
        if !(v > -273.15 && v < 1000.0) {
            return Err(sec.err(node, format!("{v}: must be a temperature in C, above -273.15 and below 1000")));
        }
        out.push(Limit { index, node: node.to_string(), limit_c: v });
    }
    if out.len() > MAX_LIMITS {
        return Err(InputError::new(
            sec.file,
            sec.path.clone(),
            format!("{} limits: a sweep tracks at most {MAX_LIMITS}", out.len()),
        ));
    }
    Ok(out)
}

/// The limit `"fluid.<name>"` of the case's fluid preset (C).
fn fluid_limit(sec: &Section, node: &str, text: &str, case: &Case) -> Result<f64, InputError> {
    let names = FLUID_LIMITS.map(|n| format!("\"fluid.{n}\"")).join(", ");
    let Some(which) = text.strip_prefix("fluid.").filter(|w| FLUID_LIMITS.contains(w)) else {
        return Err(sec.err(node, format!("{text:?}: a limit is a temperature in C or one of {names}")));
    };
    let fluid = case.fluid.as_ref().ok_or_else(|| {
        sec.err(node, format!("{text:?}: the case names no fluid; add [fluid] preset = \"...\" or give a number in C"))
    })?;
    fluid.limit(which).ok_or_else(|| {
        let has: Vec<String> =
            FLUID_LIMITS.iter().filter(|n| fluid.limit(n).is_some()).map(|n| format!("\"fluid.{n}\"")).collect();
        let has = if has.is_empty() { "none".to_string() } else { has.join(", ") };
        sec.err(node, format!("{text:?}: {} publishes no such limit (docs/FLUIDS.md); it has {has}", fluid.preset.name))
    })
}
