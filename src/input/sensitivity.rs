//! The sensitivity keys of `[sweep]`: `shapley` (Shapley effects, which
//! allow correlated inputs) and `convergence_target` (stop a Saltelli sweep
//! once its total indices are known well enough).

use crate::input::{InputError, Section};
use crate::sampling::Method;

/// Most uncertain parameters a Shapley request may have: the estimator
/// visits all `2^d` subsets of them.
pub const MAX_SHAPLEY_INPUTS: usize = 12;

/// Which Shapley estimator a sweep asks for (`[sweep] shapley`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shapley {
    /// No Shapley effects.
    Off,
    /// `"given-data"` (or `true`): the nearest-neighbour estimator on the
    /// sweep's own rows, no further run; pulled toward the equal share 1/d
    /// (docs in `stats::shapley`).
    GivenData,
    /// `"permutation"`: the random-permutation estimator (Song, Nelson and
    /// Staum 2016) with `permutations` of its own, `(d - 1) 3` runs each,
    /// drawn through the case's copula; unbiased.
    Permutation { permutations: usize },
}

impl Shapley {
    pub fn is_on(self) -> bool {
        self != Shapley::Off
    }
}

/// Default permutations of `shapley = "permutation"`.
pub const DEFAULT_PERMUTATIONS: usize = 4000;
/// Most permutations (each costs `(d - 1) 3` runs).
pub const MAX_PERMUTATIONS: u64 = 1_000_000;

/// `shapley` (true, false, "given-data", "permutation") and
/// `shapley_permutations`, checked.
pub fn parse_shapley(sw: &Section, inputs: usize) -> Result<Shapley, InputError> {
    let shapley = match sw.table.get("shapley") {
        None | Some(toml::Value::Boolean(false)) => Shapley::Off,
        Some(toml::Value::Boolean(true)) => Shapley::GivenData,
        Some(toml::Value::String(s)) if s == "given-data" => Shapley::GivenData,
        Some(toml::Value::String(s)) if s == "permutation" => {
            let permutations = sw.u64_opt("shapley_permutations")?.unwrap_or(DEFAULT_PERMUTATIONS as u64);
            if !(2..=MAX_PERMUTATIONS).contains(&permutations) {
                return Err(sw.err(
                    "shapley_permutations",
                    format!("{permutations}: must be in 2..={MAX_PERMUTATIONS} (each costs (d - 1) x 3 runs)"),
                ));
            }
            Shapley::Permutation { permutations: permutations as usize }
        }
        Some(v) => {
            return Err(sw.err(
                "shapley",
                format!("{v}: one of \"permutation\" (unbiased, runs of its own), \"given-data\" (no further run, leans toward equal shares), true (= \"given-data\") or false"),
            ))
        }
    };
    if sw.table.contains_key("shapley_permutations") && !matches!(shapley, Shapley::Permutation { .. }) {
        return Err(sw.err("shapley_permutations", "only with shapley = \"permutation\""));
    }
    check_shapley(sw, shapley.is_on(), inputs)?;
    Ok(shapley)
}

/// Shapley effects share the variance among the inputs: they need at least
/// two, and at most [`MAX_SHAPLEY_INPUTS`].
pub fn check_shapley(sw: &Section, shapley: bool, inputs: usize) -> Result<(), InputError> {
    if !shapley {
        return Ok(());
    }
    if inputs < 2 {
        return Err(sw.err(
            "shapley",
            format!(
                "Shapley effects share the output's variance among the inputs: they need at least 2 [uncertain] parameters, this sweep has {inputs}"
            ),
        ));
    }
    if inputs > MAX_SHAPLEY_INPUTS {
        return Err(sw.err(
            "shapley",
            format!("{inputs} [uncertain] parameters: Shapley effects are estimated over every subset of them, at most {MAX_SHAPLEY_INPUTS}"),
        ));
    }
    Ok(())
}

/// `convergence_target`: a half-width in (0, 1), for the Saltelli design.
pub fn convergence_target(sw: &Section, method: Method) -> Result<Option<f64>, InputError> {
    let Some(t) = sw.f64_opt("convergence_target")? else { return Ok(None) };
    if !(t > 0.0 && t < 1.0) {
        return Err(sw.err(
            "convergence_target",
            format!("{t}: the target half-width of the total indices' intervals must be in (0, 1), e.g. 0.02"),
        ));
    }
    if method != Method::Saltelli {
        return Err(sw.err(
            "convergence_target",
            format!(
                "stops on the Sobol total indices, which need method = \"saltelli\" (this sweep: {:?})",
                method.name()
            ),
        ));
    }
    Ok(Some(t))
}
