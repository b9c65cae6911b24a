//! `convergence_target`: a Saltelli sweep run in stages of a power of two
//! base samples (where the scrambled Sobol design is balanced), stopping
//! at the first stage where every total index's interval half-width, over
//! every node and input, is below the target.
//!
//! A stage of `N_k` base samples is the sweep with `samples = N_k`: its runs
//! are the first `N_k (d + 2)` runs of the full design (a Saltelli run's
//! point depends only on its index), so the stopped sweep is exactly the
//! sweep with that sample count, and each stage reuses the previous
//! stage's runs where the step is the same. The stages are run in memory;
//! the stopped sweep is then run and written as usual, so a converged
//! sweep of `N` base samples costs at most `2N (d + 2)` runs before its own
//! `N (d + 2)`.

use crate::engine::cpu::CpuBackend;
use crate::engine::driver::{run_plan_from, Resume};
use crate::engine::plan::{Plan, Shard};
use crate::engine::Backend;
use crate::jobs::error::Result;

/// Base samples of the first stage.
pub const FIRST_STAGE: u64 = 32;

/// One stage: its base samples and the largest half-width of a total
/// index's interval.
#[derive(Clone, Debug, PartialEq)]
pub struct Stage {
    pub samples: u64,
    pub max_half_width: f64,
}

/// The plan to run: the first stage whose total indices meet `target`, or
/// the sweep's own sample count where none does before it; and the stages
/// tried.
pub fn stop_early(plan: Plan, backend: &dyn Backend, target: f64) -> Result<(Plan, Vec<Stage>)> {
    let full = plan.spec.samples;
    let mut stages = Vec::new();
    let mut n = FIRST_STAGE.min(full);
    let mut done: Option<(f64, Resume)> = None;
    loop {
        if n >= full {
            return Ok((plan, stages));
        }
        let mut spec = plan.spec.clone();
        spec.samples = n;
        let stage = Plan::new(plan.case.clone(), spec, Shard::WHOLE)?;
        let resume = done.take().and_then(|(dt, r)| (dt == stage.dt).then_some(r));
        let out = run_plan_from(&stage, backend, Some(&CpuBackend::default()), resume, None, |_, _, _| Ok(()), |_| {})?;
        let (sobol, _) = crate::stats::sweep::saltelli(&stage, &out.rows);
        let max_half_width = sobol
            .iter()
            .flatten()
            .flat_map(|s| s.total_ci.iter().map(|(lo, hi)| (hi - lo) / 2.0))
            .fold(f64::NAN, |a: f64, b| if b.is_nan() { f64::INFINITY } else { a.max(b) });
        stages.push(Stage { samples: n, max_half_width });
        if max_half_width < target {
            return Ok((stage, stages));
        }
        done = Some((stage.dt, Resume { rows: out.rows, bands: out.bands }));
        n = (2 * n).min(full);
    }
}
