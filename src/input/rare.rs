//! The `[rare]` section of a sweep file: a rare-event study of the
//! exceedance probability of some of the sweep's `[limits]`, parsed and
//! checked:
//!
//! ```toml
//! [rare]
//! method = ["subset", "importance"]  # or one name; also "form", "mc"
//! limits = ["pump_outlet"]           # node ids of [limits]; default: all of them
//! p0 = 0.1                           # subset simulation's level probability, in (0, 0.5]
//! samples = 1000                     # a subset level's population; the importance sample count
//! budget = 100000                    # most model runs per method and limit
//! mc_samples = 100000                # plain Monte Carlo's count (default: the budget)
//! max_levels = 20                    # most subset levels
//! repeats = 1                        # independent subset runs; their spread gives the cov (2..=100)
//! seed = 1                           # default: sweep.seed
//! ```
//!
//! With a `[rare]` section `eha-sweep run` runs the study (`jobs::rare`)
//! instead of the sweep's design: the inputs of `[uncertain]`, their
//! `[[correlation]]` (a Gaussian copula) and the integrator stay as they are.

use crate::input::limit::Limit;
use crate::input::{closest, InputError, Section};
use crate::model::Model;

/// Keys of `[rare]`.
const RARE_KEYS: &[&str] =
    &["method", "limits", "p0", "samples", "budget", "mc_samples", "max_levels", "repeats", "seed"];

/// The estimators, as `rare_events.csv` names them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum RareMethod {
    Subset,
    Importance,
    Form,
    Mc,
}

impl RareMethod {
    pub const NAMES: [&'static str; 4] = ["subset", "importance", "form", "mc"];

    pub fn parse(s: &str) -> Option<RareMethod> {
        match s {
            "subset" => Some(RareMethod::Subset),
            "importance" => Some(RareMethod::Importance),
            "form" => Some(RareMethod::Form),
            "mc" => Some(RareMethod::Mc),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        RareMethod::NAMES[self as usize]
    }
}

/// A checked `[rare]` section.
#[derive(Clone, Debug, PartialEq)]
pub struct RareSpec {
    /// In the order subset, importance, form, mc; importance implies FORM
    /// (its design point), which is then reported too.
    pub methods: Vec<RareMethod>,
    pub limits: Vec<Limit>,
    pub p0: f64,
    pub samples: usize,
    pub budget: u64,
    pub mc_samples: u64,
    pub max_levels: usize,
    /// Independent subset simulations (their spread gives the interval).
    pub repeats: usize,
    pub seed: u64,
}

/// Most model runs a rare-event study may ask for per method and limit.
pub const MAX_BUDGET: u64 = 1_000_000_000;

impl RareSpec {
    /// The `[rare]` section of `top` (None without one), against the
    /// sweep's `limits` and `seed`.
    /// Long: the `[rare]` keys in the file's order, each check beside its key and its message.
    pub fn parse(
        top: &Section,
        model: &Model,
        limits: &[Limit],
        sweep_seed: u64,
    ) -> Result<Option<RareSpec>, InputError> {
        let Some(r) = top.table_opt("rare")? else { return Ok(None) };
        r.only(RARE_KEYS)?;
        let names: Vec<String> = match r.table.get("method") {
            None => vec!["subset".to_string()],
            Some(toml::Value::String(s)) => vec![s.clone()],
            Some(_) => r.str_array_opt("method")?.unwrap_or_default(),
        };
        if names.is_empty() {
            return Err(r.err("method", "empty: name at least one of subset, importance, form, mc"));
        }
        let mut methods = Vec::new();
        for m in &names {
            let method = RareMethod::parse(m).ok_or_else(|| {
                let hint = closest(m, RareMethod::NAMES).map(|s| format!("; did you mean {s:?}?")).unwrap_or_default();
                r.err("method", format!("{m:?}: must be one of subset, importance, form, mc{hint}"))
            })?;
            methods.push(method);
            if method == RareMethod::Importance {
                methods.push(RareMethod::Form);
            }
        }
        methods.sort();
        methods.dedup();

        let p0 = r.f64_opt("p0")?.unwrap_or(0.1);
        if !(p0 > 0.0 && p0 <= 0.5) {
            return Err(r.err("p0", format!("{p0}: the conditional probability of a level must be in (0, 0.5]")));
        }
        let samples = r.u64_opt("samples")?.unwrap_or(1000);
        if samples < 10 || (p0 * samples as f64).round() < 1.0 {
            return Err(r.err(
                "samples",
                format!("{samples}: a level needs at least 10 points and p0 x samples >= 1 chain (p0 = {p0})"),
            ));
        }
        let budget = r.u64_opt("budget")?.unwrap_or(100_000);
        if budget < samples {
            return Err(r.err(
                "budget",
                format!(
                    "{budget}: below one level's population (rare.samples = {samples}); a study needs at least {samples} runs per method and limit"
                ),
            ));
        }
        if budget > MAX_BUDGET {
            return Err(r.err("budget", format!("{budget}: at most {MAX_BUDGET}")));
        }
        let mc_samples = r.u64_opt("mc_samples")?.unwrap_or(budget);
        if mc_samples == 0 || mc_samples > budget {
            return Err(r.err("mc_samples", format!("{mc_samples}: must be in 1..=rare.budget ({budget})")));
        }
        let max_levels = r.u64_opt("max_levels")?.unwrap_or(20);
        if !(1..=60).contains(&max_levels) {
            return Err(r.err("max_levels", format!("{max_levels}: must be in 1..=60")));
        }
        let repeats = r.u64_opt("repeats")?.unwrap_or(1);
        if !(1..=100).contains(&repeats) {
            return Err(r.err("repeats", format!("{repeats}: must be in 1..=100")));
        }
        if budget / repeats < samples {
            return Err(r.err(
                "repeats",
                format!(
                    "{repeats}: each repeat gets rare.budget / repeats = {} runs, below one level's population \
                     ({samples}); raise rare.budget or lower repeats",
                    budget / repeats
                ),
            ));
        }
        let seed = r.u64_opt("seed")?.unwrap_or(sweep_seed);

        let chosen = match r.str_array_opt("limits")? {
            None => limits.to_vec(),
            Some(nodes) => {
                let mut out = Vec::new();
                for (i, node) in nodes.iter().enumerate() {
                    let key = format!("limits[{i}]");
                    if !model.nodes().contains(&node.as_str()) {
                        let hint =
                            closest(node, model.nodes()).map(|s| format!("; did you mean {s:?}?")).unwrap_or_default();
                        return Err(r.err(&key, format!("{node:?} is not a node of network {:?}{hint}", model.name())));
                    }
                    let l = limits.iter().find(|l| &l.node == node).ok_or_else(|| {
                        r.err(&key, format!("{node:?} has no limit: set it in [limits] ({node} = ... C)"))
                    })?;
                    if !out.contains(l) {
                        out.push(l.clone());
                    }
                }
                out
            }
        };
        if chosen.is_empty() {
            return Err(r.err("limits", "no limit to study: set at least one node in [limits]"));
        }
        Ok(Some(RareSpec {
            methods,
            limits: chosen,
            p0,
            samples: samples as usize,
            budget,
            mc_samples,
            max_levels: max_levels as usize,
            repeats: repeats as usize,
            seed,
        }))
    }
}
