//! Case files: the network a case runs, its parameters, the operating
//! schedule and the simulation settings, parsed and checked before any
//! work starts.
//!
//! ```toml
//! name = "paper-fig6"
//! model = "eha"       # a built-in network ("eha", "conventional"), or
//! # network = "my-actuator.toml"   # a network file (NETWORKS.md), relative to this file
//! [parameters]        # overrides of the network's parameters, file units (C for temperatures)
//! [simulation]        # t_end_s, dt_s (optional), output_interval_s, conventional, integrator, tolerance_k
//! [schedule]          # optional: time_s and the network's columns (<channel>_frac, <channel>_offset)
//! [initial]           # optional: node = C (default: every node at T_0)
//! [calibration]       # optional: steady-state targets and free parameters
//! ```
//! A sweep file is a case file with more sections (see `sweep.rs`); every
//! sweep file is a valid case.

use crate::input::network;
use crate::input::{parse_toml, read_input_file, unknown_key, InputError, Section};
use crate::integrate::{
    auto_step, is_stable_step, stable_lanes_at, stable_step_below, stable_step_below_at, Probes, TimeGrid, LANES,
};
use crate::model::fluids::{self, Fluid, PRESETS};
use crate::model::network::Network;
use crate::model::params::{to_kelvin, Default, ParamViolation, Params, VISCOSITY_KEYS};
use crate::model::schedule::{ColumnKind, Schedule, Signals};
use crate::model::{Affine, Model};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use toml::Table;

/// Top-level keys of a case or sweep file.
pub const TOP_KEYS: &[&str] = &[
    "name",
    "model",
    "network",
    "description",
    "base",
    "parameters",
    "simulation",
    "schedule",
    "initial",
    "calibration",
    "sweep",
    "uncertain",
    "correlation",
    "limits",
    "fluid",
    "rare",
];

const SIM_KEYS: &[&str] = &["t_end_s", "dt_s", "output_interval_s", "conventional", "integrator", "tolerance_k"];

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

/// The error an automatic step may leave in any recorded temperature (K),
/// where `[simulation] tolerance_k` does not set it.
pub const DEFAULT_TOLERANCE_K: f64 = 0.01;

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
    /// The largest error of a recorded temperature the automatic step
    /// allows (K); a user's step that misses it is reported.
    pub tolerance_k: f64,
}

/// Steady-state calibration targets.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// (node id, target in C).
    pub targets: Vec<(String, f64)>,
    /// Parameters the fit may move, one per target.
    pub free: Vec<String>,
}

/// Where a case's network comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum NetworkSource {
    /// `model = "<name>"`: a network that ships with the tool.
    Builtin(String),
    /// `network = "<path>"`: a network file (the path as resolved from the
    /// working directory, and the file's text).
    File { path: PathBuf, text: String },
}

impl NetworkSource {
    /// The network file's text.
    pub fn text(&self) -> &str {
        match self {
            NetworkSource::Builtin(n) => network::builtin_text(n).unwrap_or(""),
            NetworkSource::File { text, .. } => text,
        }
    }

    /// `eha` (built in) or the file's path.
    pub fn describe(&self) -> String {
        match self {
            NetworkSource::Builtin(n) => format!("built-in {n:?}"),
            NetworkSource::File { path, .. } => path.display().to_string(),
        }
    }
}

/// A parsed and checked case.
#[derive(Clone, Debug)]
pub struct Case {
    pub name: String,
    /// The network the case runs (with the oil law on or off); its node
    /// ids name every output column.
    pub model: Model,
    pub source: NetworkSource,
    pub description: String,
    /// The file it came from, as given.
    pub file: String,
    /// The file's text, kept for the manifest.
    pub text: String,
    pub params: Params,
    /// Per parameter: set by the case (or a fluid preset), so that it does
    /// not follow its default's expression when a draw moves another.
    pub fixed: Vec<bool>,
    pub schedule: Schedule,
    /// Per node, an initial temperature the case gives (K); else `T_0`.
    pub initial: Vec<Option<f64>>,
    /// The schedule's probe points up to the horizon (the stability bound's).
    pub probes: Probes,
    pub simulation: Simulation,
    pub calibration: Option<Calibration>,
    /// The fluid preset the case names (`[fluid] preset = ...`), if any.
    pub fluid: Option<FluidChoice>,
    /// The whole parsed table, for the sweep sections.
    pub table: Table,
    /// Every input file the case was read from (path as shown, text): the
    /// file itself first, then its `base` chain and its network file, as
    /// read.
    pub inputs: Vec<(String, String)>,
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
        let text = read_input_file(path)?;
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
        let (case, read) = crate::input::recording(|| Case::parse_inner(file, text, overrides));
        let mut case = case?;
        case.inputs = std::iter::once((file.to_string(), text.to_string()))
            .chain(read.into_iter().filter(|(p, _)| p != file))
            .collect();
        Ok(case)
    }

    fn parse_inner(file: &str, text: &str, overrides: &[Override]) -> Result<Case, InputError> {
        let own = parse_toml(file, text)?;
        Section::new(file, "", &own).only(TOP_KEYS)?;
        // `base = "other.toml"`: start from that case (checked as a case of
        // its own first, so its errors name it), then apply this file.
        let (mut table, choice) = chain(file, &own, 0)?;
        for o in overrides {
            let sec = table.entry(o.section).or_insert_with(|| toml::Value::Table(Table::new()));
            match sec {
                toml::Value::Table(t) => {
                    t.insert(o.key.to_string(), o.value.clone());
                }
                _ => return Err(InputError::new(file, o.section, "expected a table")),
            }
        }
        Case::from_table(file, text, &own, table, choice).map_err(|e| relabel(e, file, overrides))
    }

    /// Long: the case file's sections in order, each check beside its key and its message.
    fn from_table(
        file: &str,
        text: &str,
        own: &Table,
        table: Table,
        choice: Option<Choice>,
    ) -> Result<Case, InputError> {
        let top = Section::new(file, "", &table);
        let stem = Path::new(file).file_stem().and_then(|s| s.to_str()).unwrap_or("case").to_string();
        let name = Section::new(file, "", own).str_opt("name")?.map(str::to_string).unwrap_or(stem);
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return Err(top
                .err("name", format!("{name:?}: use letters, digits, '-', '_' or '.' (it names the results folder)")));
        }
        let description = Section::new(file, "", own).str_opt("description")?.unwrap_or("").to_string();
        let (net, source) =
            load_network(choice.unwrap_or(Choice::Builtin { key: "model".into(), name: "eha".into() }), file)?;

        let empty = Table::new();
        let given = top.table_opt("parameters")?.map_or(&empty, |s| s.table);
        let mut merged = given.clone();
        let fluid = match top.table_opt("fluid")? {
            Some(sec) => Some(apply_fluid(&sec, &mut merged)?),
            None => None,
        };
        let (params, fixed) = parse_params(&Section::new(file, "parameters", &merged), &net)?;
        let model = Model::new(net.clone(), params.has_oil_law());

        let sim_sec = top.table_opt("simulation")?.ok_or_else(|| {
            InputError::new(file, "simulation", "missing; the case needs a [simulation] table with t_end_s")
        })?;
        let simulation = parse_simulation(&sim_sec)?;
        if model.law && simulation.integrator == Integrator::Exact {
            return Err(sim_sec.err(
                "integrator",
                "\"exact\": the exponential map needs a constant Jacobian, and with a viscosity law the \
                 Jacobian follows the temperatures; use \"rk4\"",
            ));
        }
        if simulation.conventional && source != NetworkSource::Builtin("eha".into()) {
            return Err(sim_sec.err(
                "conventional",
                format!(
                    "runs the built-in conventional pump beside the built-in EHA; this case runs {}",
                    source.describe()
                ),
            ));
        }

        let schedule = match top.table_opt("schedule")? {
            Some(s) => parse_schedule(&s, &net)?,
            None => Schedule::constant(net.basis.clone()),
        };
        let initial = match top.table_opt("initial")? {
            Some(s) => parse_initial(&s, &net)?,
            None => vec![None; net.nodes.len()],
        };
        model.validate(&params, &schedule).map_err(|v| violation(file, &net, &v, "parameters"))?;

        let calibration = match top.table_opt("calibration")? {
            Some(s) => Some(parse_calibration(&s, &model)?),
            None => None,
        };
        let probes = Probes::of(&schedule, simulation.t_end_s);
        let case = Case {
            probes,
            name,
            model,
            source,
            description,
            file: file.to_string(),
            text: text.to_string(),
            params,
            fixed,
            schedule,
            initial,
            simulation,
            calibration,
            fluid,
            table,
            inputs: Vec::new(),
        };
        if let Some((conv, p, s)) = case.conventional() {
            conv.validate(&p, &s).map_err(|v| violation(file, &conv.net, &v, "parameters"))?;
        }
        // The step must be stable for the nominal case.
        case.step(&case.params).map_err(|m| InputError::new(file, "simulation.dt_s", m.to_string()))?;
        Ok(case)
    }

    /// The case as resolved (the file with its `base` chain applied and the
    /// command line's values set), as one TOML table: what defines the
    /// study, comments and layout aside.
    pub fn resolved_text(&self) -> String {
        toml::to_string(&self.table).unwrap_or_else(|_| self.text.clone())
    }

    /// The system of parameters `p` (the case's model).
    pub fn system(&self, p: &Params) -> Affine {
        self.model.system(p)
    }

    /// The initial state (K) of a variant with parameters `p`.
    pub fn initial_state(&self, p: &Params) -> Vec<f64> {
        let t0 = self.model.t0_k(p);
        self.initial.iter().map(|x| x.unwrap_or(t0)).collect()
    }

    /// The integration step for parameters `p` on this case's schedule:
    /// the user's step if it is stable, else the automatic one.
    pub fn step(&self, p: &Params) -> Result<f64, crate::integrate::StepError> {
        let stable = self.stable_step(p);
        match self.simulation.dt_s {
            Some(dt) if dt > stable => Err(crate::integrate::StepError::Unstable { dt, stable }),
            Some(dt) => Ok(dt),
            None => Ok(auto_step(stable, self.step_cap())),
        }
    }

    /// The longest automatic step: the output interval (and the horizon).
    pub fn step_cap(&self) -> f64 {
        self.simulation.output_interval_s.min(self.simulation.t_end_s)
    }

    /// The largest stable RK4 step of the models this case runs for `p`.
    pub fn stable_step(&self, p: &Params) -> f64 {
        let t_end = self.simulation.t_end_s;
        let s = stable_step_below_at(&self.system(p), &self.probes, f64::INFINITY);
        let Some((conv, cp, cs)) = self.conventional_for(p).filter(|_| self.also_conventional()) else { return s };
        // The conventional pump's step matters only where it is below the EHA's.
        s.min(stable_step_below(&conv.system(&cp), &cs, t_end, s))
    }

    /// The first of `ps` for which `h` is not a stable RK4 step of the
    /// models this case runs (the exact criterion, cheaper than the step
    /// itself), if any: the case's systems tested [`LANES`] at a time
    /// ([`stable_lanes_at`]), which is what a plan's pass over its draws
    /// costs most, each with only the coefficients the test reads
    /// ([`Model::matrix_system`]); then, where the case runs it, the
    /// conventional pump's.
    pub fn first_unstable(&self, ps: &[Params], h: f64) -> Option<usize> {
        let t_end = self.simulation.t_end_s;
        let conventional_stable = |p: &Params| {
            !self.also_conventional()
                || self
                    .conventional_for(p)
                    .is_none_or(|(conv, cp, cs)| is_stable_step(&conv.system(&cp), &cs, t_end, h))
        };
        for (c, chunk) in ps.chunks(LANES).enumerate() {
            let systems: Vec<Affine> = chunk.iter().map(|p| self.model.matrix_system(p)).collect();
            let stable = stable_lanes_at(&systems, &self.probes, h);
            if let Some(l) = (0..chunk.len()).find(|&l| stable & (1 << l) == 0 || !conventional_stable(&chunk[l])) {
                return Some(c * LANES + l);
            }
        }
        None
    }

    /// Whether `simulate` runs the conventional pump beside the EHA
    /// (`conventional = true`; a conventional-pump case runs it anyway).
    pub fn also_conventional(&self) -> bool {
        self.simulation.conventional
    }

    /// The conventional pump beside the EHA where the case asks for it:
    /// its model, the case's parameters and schedule under its names.
    pub fn conventional(&self) -> Option<(Model, Params, Schedule)> {
        self.conventional_for(&self.params).filter(|_| self.also_conventional())
    }

    /// The built-in conventional pump with a variant's parameters `p`
    /// (under its names) and the case's schedule (its columns): the
    /// model `conventional = true` runs beside an EHA.
    pub fn conventional_for(&self, p: &Params) -> Option<(Model, Params, Schedule)> {
        if self.source != NetworkSource::Builtin("eha".into()) {
            return None;
        }
        let net = network::builtin("conventional").expect("a built-in network");
        let mut cp = Params { table: net.table.clone(), values: vec![f64::NAN; net.table.len()] };
        for (name, v) in p.iter() {
            if let Some(x) = cp.get_mut(name) {
                *x = v;
            }
        }
        let basis = net.basis.clone();
        let values = basis
            .columns
            .iter()
            .map(|c| {
                let i = self.schedule.basis.columns.iter().position(|d| d.name == c.name);
                i.map_or_else(
                    || vec![c.default_value(); self.schedule.time_s.len()],
                    |i| self.schedule.values[i].clone(),
                )
            })
            .collect();
        let s = Schedule { basis, time_s: self.schedule.time_s.clone(), values };
        Some((Model::new(net, self.model.law), cp, s))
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
            Integrator::Exact => {
                let st = self.model.structure().clone();
                TimeGrid::with_exact(&self.schedule, sim.t_end_s, dt, sim.output_interval_s.max(dt), |seg| {
                    crate::model::step_map_on(&st, &self.schedule, seg)
                })
            }
        }
    }

    /// The signals at the end of the horizon (for the steady state).
    pub fn final_signals(&self) -> Signals {
        self.schedule.final_signals(self.simulation.t_end_s)
    }

    /// The path of this case's default results folder.
    pub fn default_out(&self) -> PathBuf {
        PathBuf::from("results").join(&self.name)
    }

    /// A variant's parameters: the nominal ones with `set` (parameter
    /// index, value) applied, and every parameter that follows an
    /// expression of others and is not set recomputed.
    pub fn variant(&self, set: &[(usize, f64)]) -> Params {
        let mut p = self.params.clone();
        if set.is_empty() {
            return p;
        }
        let mut fixed = self.fixed.clone();
        for &(i, v) in set {
            p.values[i] = v;
            fixed[i] = true;
        }
        self.model.resolve(&mut p, &fixed);
        p
    }
}

/// A broken rule as an input error: a parameter's under `section`
/// (`parameters.eta_v`), a network key (`flow[3].rate`) as it is, with the
/// network named.
pub fn violation(file: &str, net: &Network, v: &ParamViolation, section: &str) -> InputError {
    let msg = if v.value.is_nan() { v.allowed.clone() } else { format!("{}: must be {}", v.value, v.allowed) };
    if let Some(at) = &v.at {
        return InputError::new(file, at.clone(), format!("`{}` = {msg}", v.key));
    }
    if v.is_parameter(&net.table) {
        InputError::new(file, format!("{section}.{}", v.key), msg)
    } else {
        InputError::new(file, v.key.clone(), format!("{msg} (network {:?})", net.name))
    }
}

/// Which network a file of a `base` chain names: `model = ...` or
/// `network = ...` (a path relative to that file), with the key.
#[derive(Clone, Debug)]
enum Choice {
    Builtin { key: String, name: String },
    File { key: String, path: PathBuf, shown: String },
}

/// The network a table names, if any (`model` and `network` together is an error).
fn choice_of(file: &str, t: &Table) -> Result<Option<Choice>, InputError> {
    let s = Section::new(file, "", t);
    match (s.str_opt("model")?, s.str_opt("network")?) {
        (Some(_), Some(_)) => Err(s.err("network", "`network` and `model` together: a case runs one network")),
        (Some(m), None) => Ok(Some(Choice::Builtin { key: format!("{file}: model"), name: m.to_string() })),
        (None, Some(p)) => {
            let dir = Path::new(file).parent().unwrap_or(Path::new(""));
            Ok(Some(Choice::File { key: file.to_string(), path: dir.join(p), shown: p.to_string() }))
        }
        (None, None) => Ok(None),
    }
}

/// The network of a choice, compiled, and where it came from.
fn load_network(c: Choice, file: &str) -> Result<(Arc<Network>, NetworkSource), InputError> {
    match c {
        Choice::Builtin { name, key } => {
            let net = network::builtin(&name).ok_or_else(|| {
                let names: Vec<String> = network::builtin_names().iter().map(|n| format!("{n:?}")).collect();
                let at = key.split(": ").next().unwrap_or(file).to_string();
                InputError::new(
                    &at,
                    "model",
                    format!(
                        "{name:?}: must be one of {} (the networks that ship with the tool), or name a network file with `network = \"path.toml\"`",
                        names.join(", ")
                    ),
                )
            })?;
            Ok((net, NetworkSource::Builtin(name)))
        }
        Choice::File { key, path, shown } => {
            if !path.exists() {
                return Err(InputError::new(
                    &key,
                    "network",
                    format!("{shown:?}: cannot read {}: no such file", path.display()),
                ));
            }
            let (net, text) = network::load(&path)?;
            Ok((Arc::new(net), NetworkSource::File { path, text }))
        }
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

/// The whole table of `file` (its text parsed as `own`) with its `base`
/// chain applied, each base resolved relative to the file that names it and
/// checked as a case of its own; and the network the chain names (the
/// nearest file's `model` or `network`).
fn chain(file: &str, own: &Table, depth: usize) -> Result<(Table, Option<Choice>), InputError> {
    let mine = choice_of(file, own)?;
    let Some(b) = Section::new(file, "", own).str_opt("base")? else {
        return Ok((own.clone(), mine));
    };
    if depth > 4 {
        return Err(InputError::new(file, "base", "more than 4 levels of `base`: is there a cycle?"));
    }
    let dir = Path::new(file).parent().unwrap_or(Path::new(""));
    let path = dir.join(b);
    let shown = path.display().to_string();
    let text = read_input_file(&path).map_err(|e| InputError::new(file, "base", format!("{b:?}: {}", e.message)))?;
    let base_own = parse_toml(&shown, &text)?;
    Section::new(&shown, "", &base_own).only(TOP_KEYS)?;
    let (base, theirs) = chain(&shown, &base_own, depth + 1)?;
    // Check the base as a case of its own, so that its errors name it.
    let mut check = base.clone();
    check.remove("base");
    Case::from_table(&shown, &text, &base_own, check, theirs.clone())?;
    Ok((inherit(base, own), mine.or(theirs)))
}

/// A child case over its base: `[parameters]` merged key by key, every
/// other section replaced whole; the name and description are not
/// inherited, nor, by a child of another network, the node-keyed
/// `[calibration]`, `[limits]` and `[initial]`.
fn inherit(mut base: Table, child: &Table) -> Table {
    base.remove("name");
    base.remove("description");
    base.remove("base");
    let net_of = |t: &Table| {
        (
            t.get("model").and_then(|v| v.as_str()).map(str::to_string),
            t.get("network").and_then(|v| v.as_str()).map(str::to_string),
        )
    };
    let (cm, cn) = net_of(child);
    if cm.is_some() || cn.is_some() {
        let (bm, bn) = net_of(&base);
        let base_is = if bn.is_some() { (None, bn) } else { (Some(bm.unwrap_or_else(|| "eha".into())), None) };
        if base_is != (cm, cn) {
            // Node-keyed sections name the base's nodes.
            base.remove("calibration");
            base.remove("limits");
            base.remove("initial");
        }
        base.remove("model");
        base.remove("network");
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

/// The case's parameters over the network's defaults, and which the case
/// set: every key must be a parameter of the network (or of the oil law).
fn parse_params(sec: &Section, net: &Network) -> Result<(Params, Vec<bool>), InputError> {
    let names: Vec<&str> = net.table.names().collect();
    for k in sec.table.keys() {
        if net.table.index(k).is_none() {
            let hint = match crate::input::closest(k, names.iter().copied()) {
                Some(s) => format!("did you mean `{s}`?"),
                None => "see the network's [parameters]".to_string(),
            };
            return Err(sec.err(k, format!("not a parameter of network {:?}; {hint}", net.name)));
        }
    }
    let mut p = Params { table: net.table.clone(), values: vec![f64::NAN; net.table.len()] };
    let mut fixed = vec![false; net.table.len()];
    for (i, d) in net.table.decls.iter().enumerate() {
        match sec.f64_opt(&d.name)? {
            Some(v) => {
                p.values[i] = v;
                fixed[i] = true;
            }
            None => {
                if let Default::Number(v) = d.default {
                    p.values[i] = v;
                }
            }
        }
    }
    // The oil law's f_visc and n_film read as 0 where the law is off, and
    // n_film defaults to 0 where it is on (MODEL.md).
    if p.has_oil_law() && !p.is_set("n_film") {
        *p.get_mut("n_film").expect("an oil-law name") = 0.0;
    }
    let model = Model::new(Arc::new(net.clone()), false);
    model.resolve(&mut p, &fixed);
    Ok((p, fixed))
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
    let tolerance_k = sec.f64_opt("tolerance_k")?.unwrap_or(DEFAULT_TOLERANCE_K);
    if tolerance_k.is_nan() || tolerance_k <= 0.0 {
        return Err(sec.err("tolerance_k", format!("{tolerance_k}: must be > 0 K")));
    }
    let integrator = match sec.str_opt("integrator")? {
        None | Some("rk4") => Integrator::Rk4,
        Some("exact") => Integrator::Exact,
        Some(other) => return Err(sec.err("integrator", format!("{other:?}: must be \"rk4\" or \"exact\""))),
    };
    Ok(Simulation { t_end_s, dt_s, output_interval_s, conventional, integrator, tolerance_k })
}

fn parse_schedule(sec: &Section, net: &Network) -> Result<Schedule, InputError> {
    let cols = &net.basis.columns;
    for k in sec.table.keys() {
        if k == "time_s" || cols.iter().any(|c| &c.name == k) {
            continue;
        }
        // Name what is wrong: an undeclared channel, a channel of the
        // other kind, or one with no schedule.
        let why = match k.rsplit_once('_') {
            Some((ch, kind @ ("frac" | "offset"))) => match net.channels.iter().find(|c| c.id == ch) {
                None => format!("network {:?} declares no channel `{ch}`", net.name),
                Some(c) => match c.column {
                    None => format!("channel `{ch}` has no schedule in network {:?}", net.name),
                    Some(i) => format!(
                        "channel `{ch}` is scheduled as {} (`{}`), not {kind}",
                        if cols[i].kind == ColumnKind::Frac { "a fraction" } else { "an offset" },
                        cols[i].name
                    ),
                },
            },
            _ => "not a schedule column (<channel>_frac or <channel>_offset)".to_string(),
        };
        let names: Vec<&str> = cols.iter().map(|c| c.name.as_str()).chain(["time_s"]).collect();
        return Err(sec.err(k, format!("{why}{}", crate::input::did_you_mean(k, names))));
    }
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
    let mut values = Vec::with_capacity(cols.len());
    for c in cols {
        values.push(match sec.f64_array_opt(&c.name)? {
            None => vec![c.default_value(); n],
            Some(v) if v.len() != n => return Err(sec.err(&c.name, format!("has {} values; time_s has {n}", v.len()))),
            Some(v) => v,
        });
    }
    Ok(Schedule { basis: net.basis.clone(), time_s, values })
}

/// `[initial] node = C`: a node's initial temperature (K), else `T_0`.
fn parse_initial(sec: &Section, net: &Network) -> Result<Vec<Option<f64>>, InputError> {
    let ids = net.node_ids();
    let names: Vec<&str> = ids.iter().map(|s| s.as_str()).collect();
    sec.only(&names)?;
    let mut out = vec![None; ids.len()];
    for (k, id) in ids.iter().enumerate() {
        if let Some(v) = sec.f64_opt(id)? {
            if v.is_nan() || v <= -crate::model::params::KELVIN_OFFSET {
                return Err(sec.err(id, format!("{v}: a temperature in C above absolute zero")));
            }
            out[k] = Some(to_kelvin(v));
        }
    }
    Ok(out)
}

fn parse_calibration(sec: &Section, model: &Model) -> Result<Calibration, InputError> {
    sec.only(&["targets", "free"])?;
    let t = sec.table_opt("targets")?.ok_or_else(|| sec.err("targets", "missing; a table of node = target in C"))?;
    let nodes = model.nodes();
    t.only(&nodes)?;
    let mut targets = Vec::new();
    for &node in &nodes {
        if let Some(v) = t.f64_opt(node)? {
            if !(v > -crate::model::params::KELVIN_OFFSET && v < 1000.0) {
                return Err(t.err(node, format!("{v}: must be a temperature in C, above -273.15 and below 1000")));
            }
            targets.push((node.to_string(), v));
        }
    }
    let free = sec.str_array_opt("free")?.ok_or_else(|| sec.err("free", "missing; the parameters the fit may move"))?;
    let keys: Vec<&str> = model.net.table.names().collect();
    for (i, f) in free.iter().enumerate() {
        if !keys.contains(&f.as_str()) {
            return Err(unknown_key(sec.file, &format!("{}.free[{i}]", sec.path), f, &keys));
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
