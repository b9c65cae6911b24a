//! The sensitivity keys of `[sweep]`: `shapley` (Shapley effects, which
//! allow correlated inputs) and `convergence_target` (stop a Saltelli sweep
//! once its total indices are known well enough).

use crate::input::{InputError, Section};
use crate::sampling::Method;

/// Most uncertain parameters a Shapley request may have: the estimator
/// visits all `2^d` subsets of them.
pub const MAX_SHAPLEY_INPUTS: usize = 12;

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
