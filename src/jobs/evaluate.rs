//! A batch of arbitrary parameter sets of a planned study, integrated on a
//! backend: the engine as a batch model for an outside caller (the Python
//! package's `Case.evaluate`, a UQ tool's sampler).
//!
//! Each input row names values for some of the case's parameters (any the
//! case sets, uncertain or not); the other parameters keep the case's
//! nominal values and those that follow an expression of the set ones are
//! recomputed, as a sweep's draw is ([`Case::variant`]). A row becomes a
//! variant as a sweep's run does: its values checked against the
//! network's rules, the plan's step checked against the variant's stability
//! bound, the chunk integrated on the backend (retried once, then the
//! fallback, as the driver does), the step re-checked at the visited states
//! where the oil law moves the Jacobian. Its outputs are the output columns
//! of `variants.csv` ([`crate::engine::row::columns`]), unrounded.
//!
//! A row that cannot be run (a value outside its parameter's range, a
//! non-finite value, a step above its stability bound) or that fails on the
//! backend comes back as a row whose `status` says why, never as an error;
//! an error is only bad input for the whole batch (an unknown parameter,
//! columns of unequal length) or a backend that failed on a chunk and its
//! fallback too.
//!
//! [`Case::variant`]: crate::input::case::Case::variant

use crate::engine::driver::{output_failure, run_systems, RunError};
use crate::engine::plan::Plan;
use crate::engine::row::{columns, Field, Row};
use crate::engine::{Backend, Failure, VariantOutput};
use crate::input::InputError;
use crate::jobs::error::Result;
use crate::model::params::{to_celsius, Params};
use crate::model::Affine;
use rayon::prelude::*;

/// The `file` of an error about the inputs of a batch (they come from no file).
pub const INPUTS: &str = "inputs";

/// The outputs of a batch, one entry per input row, column by column.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// The numeric output columns, in the order of `variants.csv`: per node
    /// `peak_<node>_c`, `t_peak_<node>_s`, `final_<node>_c`, then per limit
    /// `t_cross_<node>_s`.
    pub names: Vec<String>,
    /// Per column of `names`, one value per row (C, s), unrounded; NaN
    /// where the file leaves the cell empty (a failed row, a limit never
    /// crossed).
    pub values: Vec<Vec<f64>>,
    /// Per row, the `status` cell of `variants.csv`: `ok` or `failed: why`.
    pub status: Vec<String>,
}

/// The output columns of `variants.csv` for `plan` (numeric ones, then
/// `status`), with their [`Field`].
fn output_columns(plan: &Plan) -> Vec<(String, Field)> {
    columns(plan.model(), &plan.spec)
        .into_iter()
        .filter(|c| matches!(c.field, Field::Peak(_) | Field::TPeak(_) | Field::Final(_) | Field::Cross(_)))
        .map(|c| (c.name, c.field))
        .collect()
}

/// The indices of the named parameters in the case's table, checked: each
/// a parameter the case sets, named once, every column as long as the first.
fn parameter_indices(plan: &Plan, names: &[String], columns: &[&[f64]]) -> Result<Vec<usize>, InputError> {
    let table = &plan.case.params.table;
    if names.len() != columns.len() {
        return Err(InputError::new(
            INPUTS,
            "",
            format!("{} names for {} columns: give one name per column", names.len(), columns.len()),
        ));
    }
    let mut out = Vec::with_capacity(names.len());
    for (j, name) in names.iter().enumerate() {
        let Some(i) = table.index(name) else {
            let hint = crate::input::did_you_mean(name, table.names());
            return Err(InputError::new(
                INPUTS,
                name.clone(),
                format!("not a parameter of the network {:?}{hint}", plan.model().name()),
            ));
        };
        if plan.case.params.values[i].is_nan() {
            return Err(InputError::new(
                INPUTS,
                name.clone(),
                format!(
                    "the case {} does not set it, so no equation of its network reads it (the oil law's parameters act only where the case sets the four viscosity points)",
                    plan.case.file
                ),
            ));
        }
        if names[..j].contains(name) {
            return Err(InputError::new(INPUTS, name.clone(), "named twice: give each parameter one column"));
        }
        if columns[j].len() != columns[0].len() {
            return Err(InputError::new(
                INPUTS,
                name.clone(),
                format!(
                    "{} values, but `{}` has {}: every column needs one value per row",
                    columns[j].len(),
                    names[0],
                    columns[0].len()
                ),
            ));
        }
        out.push(i);
    }
    Ok(out)
}

/// One row made ready for the backend: its parameters, system and initial
/// state, or why it cannot run.
type Prepared = std::result::Result<(Affine, Vec<f64>), Failure>;

/// Row `r`'s variant: its values set into the case's parameters, checked
/// against the network's rules and the plan's step.
fn prepare(plan: &Plan, indices: &[usize], columns: &[&[f64]], r: usize) -> Prepared {
    let set: Vec<(usize, f64)> = indices.iter().zip(columns).map(|(&i, c)| (i, c[r])).collect();
    if let Some(&(i, v)) = set.iter().find(|(_, v)| !v.is_finite()) {
        let name = &plan.case.params.table.decls[i].name;
        return Err(Failure::Other(format!("invalid input: `{name}` = {v}: must be a finite number")));
    }
    let p: Params = plan.case.variant(&set);
    if let Err(v) = plan.case.model.validate(&p, &plan.case.schedule) {
        return Err(Failure::Other(format!("invalid input: {v}")));
    }
    let aff = plan.system(&p);
    if let Err(stable_s) = crate::integrate::check_step_at(&aff, &plan.case.probes, plan.dt) {
        return Err(Failure::UnstableStep { dt_s: plan.dt, stable_s });
    }
    let y0 = plan.case.initial_state(&p);
    Ok((aff, y0))
}

/// Integrate the rows `columns` (one slice per name of `names`, all of one
/// length) of the plan's case on `backend`, with `fallback` for a chunk
/// it fails twice. Runs on the caller's rayon pool.
pub fn evaluate(
    plan: &Plan,
    names: &[String],
    columns: &[&[f64]],
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
) -> Result<Evaluation> {
    let indices = parameter_indices(plan, names, columns)?;
    backend
        .supports(&plan.grid, plan.limits_k.len())
        .map_err(|why| RunError::Unsupported { backend: backend.name().to_string(), why })?;
    let rows = columns.first().map_or(0, |c| c.len());
    let prepared: Vec<Prepared> = (0..rows).into_par_iter().map(|r| prepare(plan, &indices, columns, r)).collect();
    // The rows that can run, moved out (their failures stay in place).
    let (mut systems, mut y0) = (Vec::new(), Vec::new());
    let failures: Vec<Option<Failure>> = prepared
        .into_iter()
        .map(|p| match p {
            Ok((aff, y)) => {
                systems.push(aff);
                y0.extend(y);
                None
            }
            Err(f) => Some(f),
        })
        .collect();
    let mut outputs = integrate(plan, &systems, &y0, backend, fallback)?.into_iter();
    let limits = plan.limits_k.len();
    let results: Vec<VariantOutput> = failures
        .into_iter()
        .map(|f| match f {
            Some(f) => VariantOutput::failed(limits, f),
            None => outputs.next().unwrap_or_else(|| VariantOutput::failed(limits, Failure::Other("no output".into()))),
        })
        .collect();
    Ok(tabulate(plan, &results))
}

/// The outputs of `systems` (initial states `y0`), in order, integrated in
/// the backend's chunks; a failure stays in its output, the oil law's
/// visited-state check and a non-finite result included (as the driver
/// marks them).
fn integrate(
    plan: &Plan,
    systems: &[Affine],
    y0: &[f64],
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
) -> Result<Vec<VariantOutput>> {
    let n = plan.model().node_count();
    let outputs = run_systems(plan, systems, y0, backend, fallback, 0)?;
    Ok(systems
        .par_iter()
        .zip(outputs)
        .map(|(aff, o)| match output_failure(plan, n, aff, &o) {
            Some(f) => VariantOutput::failed(plan.limits_k.len(), f),
            None => o,
        })
        .collect())
}

/// The outputs as the columns of `variants.csv`, unrounded.
fn tabulate(plan: &Plan, results: &[VariantOutput]) -> Evaluation {
    let cols = output_columns(plan);
    let n = plan.model().node_count();
    let mut values = vec![Vec::with_capacity(results.len()); cols.len()];
    let mut status = Vec::with_capacity(results.len());
    for o in results {
        let row = unrounded_row(n, o);
        for ((_, field), v) in cols.iter().zip(values.iter_mut()) {
            v.push(field.get(&row));
        }
        status.push(Field::Status.format(&row));
    }
    Evaluation { names: cols.into_iter().map(|(name, _)| name).collect(), values, status }
}

/// A backend's output for the first `n` nodes as a [`Row`], in C and s,
/// not rounded (the row `variants.csv` writes is [`Row::from_output`]'s,
/// these values rounded to the column's decimals).
fn unrounded_row(n: usize, o: &VariantOutput) -> Row {
    if let Some(f) = &o.failure {
        return Row::failed(0, Vec::new(), o.cross.len(), f.clone());
    }
    Row {
        index: 0,
        sampled: Vec::new(),
        peak_c: o.peak[..n].iter().map(|&x| to_celsius(x)).collect(),
        t_peak_s: o.t_peak[..n].to_vec(),
        final_c: o.last[..n].iter().map(|&x| to_celsius(x)).collect(),
        cross_s: o.cross.clone(),
        failure: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::cpu::CpuBackend;
    use crate::engine::plan::Shard;
    use crate::engine::row::rounded;
    use crate::jobs::error::JobError;
    use crate::jobs::sweep::{load_sweep, Overrides};
    use std::path::Path;

    fn small_plan(samples: u64) -> Plan {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/small-sweep.toml");
        let (case, spec) = load_sweep(&path, &Overrides { samples: Some(samples), ..Overrides::default() }).unwrap();
        Plan::new(case, spec, Shard::WHOLE).unwrap()
    }

    /// The plan's own draws as input columns, by uncertain parameter.
    fn draws(plan: &Plan) -> (Vec<String>, Vec<Vec<f64>>) {
        let names: Vec<String> = plan.spec.uncertain.iter().map(|u| u.key.clone()).collect();
        let cols = plan
            .spec
            .uncertain
            .iter()
            .map(|u| (0..plan.total_runs()).map(|i| plan.params(i).values[u.index]).collect())
            .collect();
        (names, cols)
    }

    fn eval(plan: &Plan, names: &[String], cols: &[Vec<f64>]) -> Result<Evaluation> {
        let refs: Vec<&[f64]> = cols.iter().map(Vec::as_slice).collect();
        evaluate(plan, names, &refs, &CpuBackend::default(), None)
    }

    #[test]
    fn the_plans_draws_give_the_rows_of_a_sweep() {
        let plan = small_plan(40);
        let (names, cols) = draws(&plan);
        let ev = eval(&plan, &names, &cols).unwrap();
        let sweep = crate::engine::driver::run_plan(&plan, &CpuBackend::default(), |_| Ok(()), |_| {}).unwrap();
        let table = columns(plan.model(), &plan.spec);
        assert_eq!(ev.status.len(), 40);
        for (name, v) in ev.names.iter().zip(&ev.values) {
            let col = table.iter().find(|c| &c.name == name).unwrap();
            let d = col.field.decimals().unwrap();
            for (r, row) in sweep.rows.iter().enumerate() {
                let want = col.field.get(row);
                let got = rounded(v[r], d);
                assert!(got == want || (got.is_nan() && want.is_nan()), "{name} row {r}: {got} != {want}");
            }
        }
        assert!(ev.status.iter().all(|s| s == "ok"));
        // Unrounded: the temperatures carry more than the file's decimals.
        assert!(ev.values[0].iter().any(|&x| x != rounded(x, Field::TEMPERATURE_DECIMALS)));
    }

    #[test]
    fn a_row_that_cannot_run_is_a_failed_row_not_an_error() {
        let plan = small_plan(8);
        let names = vec!["eta_v".to_string(), "T_a".to_string()];
        let cols = vec![vec![0.92, 1.7, 0.92, f64::NAN], vec![20.0, 20.0, 25.0, 20.0]];
        let ev = eval(&plan, &names, &cols).unwrap();
        assert_eq!(ev.status[0], "ok");
        assert!(ev.status[1].starts_with("failed: invalid input: `eta_v` = 1.7: must be"), "{}", ev.status[1]);
        assert_eq!(ev.status[2], "ok");
        assert!(ev.status[3].contains("`eta_v` = NaN: must be a finite number"), "{}", ev.status[3]);
        let peak = &ev.values[ev.names.iter().position(|n| n == "peak_pump_outlet_c").unwrap()];
        assert!(peak[1].is_nan() && peak[3].is_nan());
        // A hotter ambient gives a hotter outlet: the values were set.
        assert!(peak[2] > peak[0] + 1.0, "{peak:?}");
    }

    #[test]
    fn any_parameter_the_case_sets_can_be_an_input() {
        let plan = small_plan(8);
        // `T_0` is not uncertain in the sweep; a warmer start gives a
        // warmer outlet within the sweep's ten minutes.
        let ev = eval(&plan, &["T_0".to_string()], &[vec![20.0, 60.0]]).unwrap();
        let fin = &ev.values[ev.names.iter().position(|n| n == "peak_pump_outlet_c").unwrap()];
        assert!(fin[1] > fin[0] + 5.0, "{fin:?}");
    }

    #[test]
    fn bad_columns_are_input_errors_naming_the_key() {
        let plan = small_plan(8);
        let key = |r: Result<Evaluation>| match r {
            Err(JobError::Input(e)) => (e.key, e.message),
            Err(e) => panic!("not an input error: {e}"),
            Ok(_) => panic!("accepted"),
        };
        let (k, m) = key(eval(&plan, &["eta_w".to_string()], &[vec![0.9]]));
        assert_eq!(k, "eta_w");
        assert!(m.contains("did you mean `eta_v`"), "{m}");
        let (k, m) = key(eval(&plan, &["eta_v".to_string(), "T_a".to_string()], &[vec![0.9, 0.91], vec![20.0]]));
        assert_eq!(k, "T_a");
        assert!(m.contains("1 values, but `eta_v` has 2"), "{m}");
        let (k, _) = key(eval(&plan, &["eta_v".to_string(), "eta_v".to_string()], &[vec![0.9], vec![0.9]]));
        assert_eq!(k, "eta_v");
        let (k, _) = key(eval(&plan, &["T_nu1".to_string()], &[vec![40.0]]));
        assert_eq!(k, "T_nu1");
    }

    #[test]
    fn no_rows_is_an_empty_table() {
        let plan = small_plan(8);
        let ev = eval(&plan, &[], &[]).unwrap();
        assert!(ev.status.is_empty());
        assert_eq!(ev.names.len(), ev.values.len());
        assert!(ev.values.iter().all(Vec::is_empty));
    }
}
