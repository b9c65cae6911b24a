//! Case files: the nominal parameters, the operating schedule and the
//! simulation settings, parsed and checked before any work starts.
//!
//! ```toml
//! name = "paper-fig6"
//! [parameters]        # every MODEL.md key, SI, temperatures in C
//! [simulation]        # t_end_s, dt_s (optional), output_interval_s, conventional
//! [schedule]          # optional: time_s and channel arrays (see schedule.rs)
//! [calibration]       # optional: steady-state targets and free parameters
//! ```
//! A sweep file is a case file with more sections (see `sweep.rs`); every
//! sweep file is a valid case.

use crate::input::{parse_toml, InputError, Section};
use crate::integrate::{auto_step, is_stable_step, stable_step, stable_step_below, TimeGrid};
use crate::model::fluids::{self, Fluid, PRESETS};
use crate::model::params::{is_optional, ParamViolation, Params, Range, SPECS, VISCOSITY_KEYS};
use crate::model::schedule::{Channels, Schedule, CHANNELS};
use crate::model::{Affine, ModelKind};
use std::path::{Path, PathBuf};
use toml::Table;

/// Top-level keys of a case or sweep file.
pub const TOP_KEYS: &[&str] = &[
    "name",
    "model",
    "description",
    "base",
    "parameters",
    "simulation",
    "schedule",
    "calibration",
    "sweep",
    "uncertain",
    "correlation",
    "limits",
    "fluid",
    "rare",
];

const SIM_KEYS: &[&str] = &["t_end_s", "dt_s", "output_interval_s", "conventional", "integrator"];

/// How the variants are stepped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Integrator {
    /// Classic RK4 at the step `dt` everywhere.
    Rk4,
    /// The exact exponential map at the output resolution where the
    /// Jacobian is constant, RK4 where the flow or pressure ramps.
    Exact,
}

impl Integrator {
    pub fn name(self) -> &'static str {
        match self {
            Integrator::Rk4 => "rk4",
            Integrator::Exact => "exact",
        }
    }
}

/// Simulation settings of a case.
#[derive(Clone, Debug, PartialEq)]
pub struct Simulation {
    /// Horizon (s).
    pub t_end_s: f64,
    /// A user-given RK4 step (s), checked against the stability bound.
    pub dt_s: Option<f64>,
    /// Spacing of the time-series samples (s).
    pub output_interval_s: f64,
    /// Whether `simulate` also runs the conventional pump.
    pub conventional: bool,
    pub integrator: Integrator,
}

/// Steady-state calibration targets.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// (node id, target in C).
    pub targets: Vec<(String, f64)>,
    /// Parameters the fit may move, one per target.
    pub free: Vec<String>,
}

/// A parsed and checked case.
#[derive(Clone, Debug)]
pub struct Case {
    pub name: String,
    /// The model the case runs (`model = "eha"`, the default, or
    /// `"conventional"`); its node ids name every output column.
    pub model: ModelKind,
    pub description: String,
    /// The file it came from, as given.
    pub file: String,
    /// The file's text, kept for the manifest.
    pub text: String,
    pub params: Params,
    pub schedule: Schedule,
    pub simulation: Simulation,
    pub calibration: Option<Calibration>,
    /// The fluid preset the case names (`[fluid] preset = ...`), if any.
    pub fluid: Option<FluidChoice>,
    /// The whole parsed table, for the sweep sections.
    pub table: Table,
}

/// A fluid preset as a case uses it: which of its values the parameters
/// took, and which the case's own `[parameters]` overrode.
#[derive(Clone, Debug)]
pub struct FluidChoice {
    pub preset: &'static Fluid,
    pub from_preset: Vec<&'static str>,
    pub overridden: Vec<&'static str>,
}

impl FluidChoice {
    /// The preset's temperature limit named `which` (`max_continuous`,
    /// `max_short_term`, `max_use`), in C, if it publishes one.
    pub fn limit(&self, which: &str) -> Option<f64> {
        match which {
            "max_continuous" => self.preset.max_continuous_c,
            "max_short_term" => self.preset.max_short_term_c,
            "max_use" => self.preset.max_use_c,
            _ => None,
        }
    }
}

/// The names of a fluid's limits in `[limits]` (`node = "fluid.<name>"`).
pub const FLUID_LIMITS: [&str; 3] = ["max_continuous", "max_short_term", "max_use"];

/// The preset's values under their parameter names.
fn preset_values(f: &Fluid) -> Vec<(&'static str, f64)> {
    let mut out = Vec::new();
    if let Some([(t1, nu1), (t2, nu2)]) = f.viscosity {
        out.extend([("T_nu1", t1), ("nu_1", nu1), ("T_nu2", t2), ("nu_2", nu2)]);
    }
    if let Some(rho) = f.rho {
        out.push(("rho", rho));
    }
    if let Some(c_p) = f.c_p {
        out.push(("c_p", c_p));
    }
    out
}

/// Apply `[fluid]` to the merged parameters: the preset fills each of its
/// values the parameters do not give.
fn apply_fluid(sec: &Section, params: &mut Table) -> Result<FluidChoice, InputError> {
    sec.only(&["preset"])?;
    let names = PRESETS.iter().map(|f| format!("{:?}", f.name)).collect::<Vec<_>>().join(", ");
    let name = sec.str_opt("preset")?.ok_or_else(|| sec.err("preset", format!("missing; one of {names}")))?;
    let preset = fluids::preset(name)
        .ok_or_else(|| sec.err("preset", format!("{name:?}: not a known fluid; one of {names} (docs/FLUIDS.md)")))?;
    let mut choice = FluidChoice { preset, from_preset: Vec::new(), overridden: Vec::new() };
    for (key, v) in preset_values(preset) {
        if params.contains_key(key) {
            choice.overridden.push(key);
        } else {
            params.insert(key.to_string(), toml::Value::Float(v));
            choice.from_preset.push(key);
        }
    }
    if preset.viscosity.is_none() && !VISCOSITY_KEYS.iter().all(|k| params.contains_key(*k)) {
        return Err(sec.err(
            "preset",
            format!(
                "{:?} has no published viscosity points (docs/FLUIDS.md): give {} in [parameters]",
                preset.name,
                VISCOSITY_KEYS.join(", ")
            ),
        ));
    }
    Ok(choice)
}

impl Case {
    /// Read, parse and check a case file.
    pub fn load(path: &Path) -> Result<Case, InputError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| InputError::new(&file, "", format!("cannot read the file: {e}")))?;
        Case::parse(&file, &text)
    }

    /// Parse and check case text; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<Case, InputError> {
        Case::parse_with(file, text, &[])
    }

    /// Parse case text with values from the command line set into it first
    /// (`--samples` as `sweep.samples`, ...), so that they pass the same
    /// checks as the file's own; an error about one of them names its flag.
    pub fn parse_with(file: &str, text: &str, overrides: &[Override]) -> Result<Case, InputError> {
        let own = parse_toml(file, text)?;
        Section::new(file, "", &own).only(TOP_KEYS)?;
        // `base = "other.toml"`: start from that case (checked as a case of
        // its own first, so its errors name it), then apply this file.
        let mut table = match Section::new(file, "", &own).str_opt("base")? {
            Some(b) => inherit(base_table(file, b, 0)?, &own),
            None => own.clone(),
        };
        for o in overrides {
            let sec = table.entry(o.section).or_insert_with(|| toml::Value::Table(Table::new()));
            match sec {
                toml::Value::Table(t) => {
                    t.insert(o.key.to_string(), o.value.clone());
                }
                _ => return Err(InputError::new(file, o.section, "expected a table")),
            }
        }
        Case::from_table(file, text, &own, table).map_err(|e| relabel(e, file, overrides))
    }

    fn from_table(file: &str, text: &str, own: &Table, table: Table) -> Result<Case, InputError> {
        let top = Section::new(file, "", &table);
        let stem = Path::new(file).file_stem().and_then(|s| s.to_str()).unwrap_or("case").to_string();
        let name = Section::new(file, "", own).str_opt("name")?.map(str::to_string).unwrap_or(stem);
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(top
                .err("name", format!("{name:?}: use letters, digits, '-', '_' or '.' (it names the results folder)")));
        }
        let description = Section::new(file, "", own).str_opt("description")?.unwrap_or("").to_string();
        let model = match top.str_opt("model")? {
            None => ModelKind::Eha,
            Some(m) => ModelKind::parse(m).ok_or_else(|| {
                top.err(
                    "model",
                    format!("{m:?}: must be one of {}", ModelKind::NAMES.map(|n| format!("{n:?}")).join(", ")),
                )
            })?,
        };
        let mut merged = top
            .table_opt("parameters")?
            .ok_or_else(|| {
                InputError::new(file, "parameters", "missing; the case needs a [parameters] table (or a `base` case)")
            })?
            .table
            .clone();
        let fluid = match top.table_opt("fluid")? {
            Some(sec) => Some(apply_fluid(&sec, &mut merged)?),
            None => None,
        };
        let params = parse_params(&Section::new(file, "parameters", &merged))?;

        let sim_sec = top.table_opt("simulation")?.ok_or_else(|| {
            InputError::new(file, "simulation", "missing; the case needs a [simulation] table with t_end_s")
        })?;
        let simulation = parse_simulation(&sim_sec)?;
        if params.has_oil_law() && simulation.integrator == Integrator::Exact {
            return Err(sim_sec.err(
                "integrator",
                "\"exact\": the exponential map needs a constant Jacobian, and with a viscosity law the \
                 Jacobian follows the temperatures; use \"rk4\"",
            ));
        }

        let schedule = match top.table_opt("schedule")? {
            Some(s) => parse_schedule(&s)?,
            None => Schedule::constant(),
        };
        check_against_schedule(&params, &schedule).map_err(|v| InputError::new(file, v.key, v.message))?;

        let calibration = match top.table_opt("calibration")? {
            Some(s) => Some(parse_calibration(&s, model)?),
            None => None,
        };
        let case = Case {
            name,
            model,
            description,
            file: file.to_string(),
            text: text.to_string(),
            params,
            schedule,
            simulation,
            calibration,
            fluid,
            table,
        };
        // The step must be stable for the nominal case.
        case.step(&case.params).map_err(|m| InputError::new(file, "simulation.dt_s", m))?;
        Ok(case)
    }

    /// The integration step for parameters `p` on this case's schedule:
    /// the user's step if it is stable, else the automatic one.
    pub fn step(&self, p: &Params) -> Result<f64, String> {
        let stable = self.stable_step(p);
        match self.simulation.dt_s {
            Some(dt) if dt > stable => {
                Err(format!("{dt} s is not a stable RK4 step for this case: the largest stable step is {stable:.4} s"))
            }
            Some(dt) => Ok(dt),
            None => Ok(auto_step(stable, self.simulation.output_interval_s.min(self.simulation.t_end_s))),
        }
    }

    /// The largest stable RK4 step of the models this case runs for `p`.
    pub fn stable_step(&self, p: &Params) -> f64 {
        let t_end = self.simulation.t_end_s;
        let s = stable_step(&Affine::new(self.model, p), &self.schedule, t_end);
        if !self.also_conventional() {
            return s;
        }
        // The conventional pump's step matters only where it is below the EHA's.
        s.min(stable_step_below(&Affine::new(ModelKind::Conventional, p), &self.schedule, t_end, s))
    }

    /// Whether `h` is a stable RK4 step of the models this case runs for
    /// `p` (the exact criterion, cheaper than the step itself).
    pub fn is_stable(&self, p: &Params, h: f64) -> bool {
        let t_end = self.simulation.t_end_s;
        is_stable_step(&Affine::new(self.model, p), &self.schedule, t_end, h)
            && (!self.also_conventional()
                || is_stable_step(&Affine::new(ModelKind::Conventional, p), &self.schedule, t_end, h))
    }

    /// Whether `simulate` runs the conventional pump beside the EHA
    /// (`conventional = true`; a conventional-pump case runs it anyway).
    pub fn also_conventional(&self) -> bool {
        self.simulation.conventional && self.model == ModelKind::Eha
    }

    /// The time grid of the nominal case.
    pub fn grid(&self) -> TimeGrid {
        self.grid_with(self.step(&self.params).expect("checked at parse time"))
    }

    /// The case's time grid for RK4 step `dt` (and its integrator).
    pub fn grid_with(&self, dt: f64) -> TimeGrid {
        let sim = &self.simulation;
        match sim.integrator {
            Integrator::Rk4 => TimeGrid::new(&self.schedule, sim.t_end_s, dt),
            Integrator::Exact => TimeGrid::with_exact(&self.schedule, sim.t_end_s, dt, sim.output_interval_s.max(dt)),
        }
    }

    /// The operating point at the end of the horizon (for the steady state).
    pub fn final_channels(&self) -> Channels {
        let mut c = self.schedule.channels(self.simulation.t_end_s);
        c.dp_frac_dt = 0.0;
        c
    }

    /// The path of this case's default results folder.
    pub fn default_out(&self) -> PathBuf {
        PathBuf::from("results").join(&self.name)
    }
}

/// A value set from the command line into a case or sweep file's table.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    pub section: &'static str,
    pub key: &'static str,
    pub value: toml::Value,
    /// The flag that set it, named in its errors.
    pub flag: &'static str,
}

/// An error about an overridden key, told as an error about its flag.
pub fn relabel(e: InputError, file: &str, overrides: &[Override]) -> InputError {
    match overrides.iter().find(|o| e.file == file && e.key == format!("{}.{}", o.section, o.key)) {
        Some(o) => InputError::flag(o.flag, format!("{} (as `{}.{}`)", e.message, o.section, o.key)),
        None => e,
    }
}

/// The base case's whole table, its own base applied, resolved relative to
/// `file`'s folder and checked as a case.
fn base_table(file: &str, base: &str, depth: usize) -> Result<Table, InputError> {
    if depth > 4 {
        return Err(InputError::new(file, "base", "more than 4 levels of `base`: is there a cycle?"));
    }
    let dir = Path::new(file).parent().unwrap_or(Path::new(""));
    let path = dir.join(base);
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(&path)
        .map_err(|e| InputError::new(file, "base", format!("{base:?}: cannot read {shown}: {e}")))?;
    let own = parse_toml(&shown, &text)?;
    let table = match Section::new(&shown, "", &own).str_opt("base")? {
        Some(b) => inherit(base_table(&shown, b, depth + 1)?, &own),
        None => own,
    };
    // Check the base as a case of its own, so that its errors name it.
    let mut check = table.clone();
    check.remove("base");
    Case::parse(&shown, &toml::to_string(&check).unwrap_or_default())?;
    Ok(table)
}

/// A child case over its base: `[parameters]` merged key by key, every
/// other section replaced whole; the name and description are not
/// inherited, nor, by a child of another `model`, the node-keyed
/// `[calibration]` and `[limits]`.
fn inherit(mut base: Table, child: &Table) -> Table {
    base.remove("name");
    base.remove("description");
    base.remove("base");
    // Calibration targets and limits name nodes of the base's model: a
    // child of another model does not inherit them.
    let model_of = |t: &Table| t.get("model").and_then(|v| v.as_str()).unwrap_or("eha").to_string();
    if child.contains_key("model") && model_of(child) != model_of(&base) {
        base.remove("calibration");
        base.remove("limits");
    }
    for (k, v) in child {
        match (k.as_str(), base.get_mut(k), v) {
            ("parameters", Some(toml::Value::Table(bp)), toml::Value::Table(cp)) => {
                bp.extend(cp.clone());
            }
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
    base
}

fn parse_params(sec: &Section) -> Result<Params, InputError> {
    let keys: Vec<&str> = SPECS.iter().map(|s| s.key).collect();
    sec.only(&keys)?;
    let mut p = Params::unset();
    for s in SPECS {
        let v = match sec.f64_opt(s.key)? {
            Some(v) => v,
            None if is_optional(s.key) => continue,
            None => return Err(sec.err(s.key, format!("missing; {} in {} is required", s.meaning, s.unit))),
        };
        if !s.range.contains(v) {
            return Err(sec.err(s.key, format!("{v}: must be {}", s.range.describe())));
        }
        *p.get_mut(s.key).unwrap() = v;
    }
    if p.p_case.is_nan() {
        p.p_case = p.p_low;
    }
    if p.has_oil_law() && p.n_film.is_nan() {
        p.n_film = 0.0;
    }
    p.validate().map_err(|v| sec.err(v.key, format!("{}: must be {}", v.value, v.allowed)))?;
    Ok(p)
}

fn parse_simulation(sec: &Section) -> Result<Simulation, InputError> {
    sec.only(SIM_KEYS)?;
    let t_end_s = sec.f64("t_end_s")?;
    if t_end_s <= 0.0 {
        return Err(sec.err("t_end_s", format!("{t_end_s}: must be > 0 s")));
    }
    let dt_s = sec.f64_opt("dt_s")?;
    if let Some(dt) = dt_s {
        if dt <= 0.0 || dt > t_end_s {
            return Err(sec.err("dt_s", format!("{dt}: must be > 0 and at most t_end_s = {t_end_s}")));
        }
        if t_end_s / dt > 1e8 {
            return Err(sec.err("dt_s", format!("{dt}: gives more than 1e8 steps over t_end_s = {t_end_s}")));
        }
    }
    let output_interval_s = sec.f64_opt("output_interval_s")?.unwrap_or(10.0);
    if output_interval_s <= 0.0 {
        return Err(sec.err("output_interval_s", format!("{output_interval_s}: must be > 0 s")));
    }
    if t_end_s / output_interval_s > 1e6 {
        return Err(sec.err("output_interval_s", format!("{output_interval_s}: more than 1e6 samples over t_end_s")));
    }
    let conventional = sec.bool_opt("conventional")?.unwrap_or(false);
    let integrator = match sec.str_opt("integrator")? {
        None | Some("rk4") => Integrator::Rk4,
        Some("exact") => Integrator::Exact,
        Some(other) => return Err(sec.err("integrator", format!("{other:?}: must be \"rk4\" or \"exact\""))),
    };
    Ok(Simulation { t_end_s, dt_s, output_interval_s, conventional, integrator })
}

fn parse_schedule(sec: &Section) -> Result<Schedule, InputError> {
    let mut allowed = vec!["time_s"];
    allowed.extend(CHANNELS);
    sec.only(&allowed)?;
    let time_s =
        sec.f64_array_opt("time_s")?.ok_or_else(|| sec.err("time_s", "missing; a schedule needs the knot times"))?;
    if time_s.is_empty() || time_s[0] != 0.0 {
        return Err(sec.err("time_s", "must start at 0"));
    }
    for (i, w) in time_s.windows(2).enumerate() {
        if w[1] <= w[0] {
            return Err(sec.err(
                &format!("time_s[{}]", i + 1),
                format!("{}: times must increase strictly (previous {})", w[1], w[0]),
            ));
        }
    }
    let n = time_s.len();
    let channel = |key: &str, default: f64, range: Range| -> Result<Vec<f64>, InputError> {
        match sec.f64_array_opt(key)? {
            None => Ok(vec![default; n]),
            Some(v) if v.len() != n => Err(sec.err(key, format!("has {} values; time_s has {n}", v.len()))),
            Some(v) => {
                if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !range.contains(**x)) {
                    return Err(sec.err(&format!("{key}[{i}]"), format!("{x}: must be {}", range.describe())));
                }
                Ok(v)
            }
        }
    };
    Ok(Schedule {
        omega_frac: channel("omega_frac", 1.0, Range::NonNegative)?,
        p_high_frac: channel("p_high_frac", 1.0, Range::NonNegative)?,
        phi_frac: channel("phi_frac", 1.0, Range::NonNegative)?,
        t_a_offset: channel("T_a_offset", 0.0, Range::Celsius)?,
        time_s,
    })
}

/// A parameter set that breaks a rule of the schedule at one knot.
#[derive(Clone, Debug, PartialEq)]
pub struct ScheduleViolation {
    /// The schedule entry (`schedule.p_high_frac[2]`).
    pub key: String,
    /// The parameter the rule scales, and its value.
    pub param: &'static str,
    pub value: f64,
    pub message: String,
}

/// Cross-checks of parameters against the schedule at every knot:
/// `p_high*p_high_frac > p_case`, `phi*phi_frac <= 1`, `T_a + offset`
/// above absolute zero. The first violation.
pub fn check_against_schedule(p: &Params, s: &Schedule) -> Result<(), ScheduleViolation> {
    for i in 0..s.time_s.len() {
        let ph = p.p_high * s.p_high_frac[i];
        if ph <= p.p_case {
            return Err(ScheduleViolation {
                key: format!("schedule.p_high_frac[{i}]"),
                param: "p_high",
                value: p.p_high,
                message: format!(
                    "{}: gives p_high = {ph} Pa at t = {} s, not above p_case = {} Pa",
                    s.p_high_frac[i], s.time_s[i], p.p_case
                ),
            });
        }
        let phi = p.phi * s.phi_frac[i];
        if phi > 1.0 {
            return Err(ScheduleViolation {
                key: format!("schedule.phi_frac[{i}]"),
                param: "phi",
                value: p.phi,
                message: format!("{}: gives phi = {phi} > 1", s.phi_frac[i]),
            });
        }
        let ta = p.T_a + s.t_a_offset[i];
        if !Range::Celsius.contains(ta) {
            return Err(ScheduleViolation {
                key: format!("schedule.T_a_offset[{i}]"),
                param: "T_a",
                value: p.T_a,
                message: format!("{}: gives T_a = {ta} C", s.t_a_offset[i]),
            });
        }
    }
    Ok(())
}

/// [`Params::validate`] plus [`check_against_schedule`], as one violation
/// that names the parameter at fault and its value.
pub fn validate_variant(p: &Params, s: &Schedule) -> Result<(), ParamViolation> {
    p.validate()?;
    check_against_schedule(p, s).map_err(|v| ParamViolation {
        key: v.param,
        value: v.value,
        allowed: format!("compatible with the schedule ({}: {})", v.key, v.message),
    })
}

fn parse_calibration(sec: &Section, model: ModelKind) -> Result<Calibration, InputError> {
    sec.only(&["targets", "free"])?;
    let t = sec.table_opt("targets")?.ok_or_else(|| sec.err("targets", "missing; a table of node = target in C"))?;
    t.only(model.nodes())?;
    let mut targets = Vec::new();
    for &node in model.nodes() {
        if let Some(v) = t.f64_opt(node)? {
            if !Range::Celsius.contains(v) {
                return Err(t.err(node, format!("{v}: must be {}", Range::Celsius.describe())));
            }
            targets.push((node.to_string(), v));
        }
    }
    let free = sec.str_array_opt("free")?.ok_or_else(|| sec.err("free", "missing; the parameters the fit may move"))?;
    let keys: Vec<&str> = SPECS.iter().map(|s| s.key).collect();
    for (i, f) in free.iter().enumerate() {
        if !keys.contains(&f.as_str()) {
            return Err(crate::input::unknown_key(sec.file, &format!("{}.free[{i}]", sec.path), f, &keys));
        }
    }
    if free.len() != targets.len() || free.is_empty() {
        return Err(sec.err(
            "free",
            format!("{} free parameters for {} targets: give one per target", free.len(), targets.len()),
        ));
    }
    Ok(Calibration { targets, free })
}
