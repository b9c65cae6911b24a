//! `shapley = "permutation"`: the random-permutation estimator of
//! `stats::shapley_perm` run on the engine, its conditional draws through
//! the case's Gaussian copula (the sweep's own input model), every node's
//! peak temperature the output.

use crate::engine::plan::Plan;
use crate::engine::Backend;
use crate::jobs::error::Result;
use crate::jobs::rare::Evaluator;
use crate::stats::shapley::ShapleyEffects;
use crate::stats::shapley_perm;

/// Points per batch: bounds the memory of a large design.
const BATCH: usize = 1 << 16;

/// What the permutation design cost: its own runs and their wall time.
#[derive(Clone, Copy, Debug)]
pub struct PermutationCost {
    pub runs: usize,
    pub wall_s: f64,
}

/// The Shapley effects of every node's peak by `permutations` random
/// permutations, counter-based from the sweep's seed, and what they cost.
pub fn permutation_effects(
    plan: &Plan,
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
    permutations: usize,
) -> Result<(Vec<ShapleyEffects>, PermutationCost)> {
    let start = std::time::Instant::now();
    let d = plan.spec.uncertain.len();
    let copula = crate::sampling::Copula::of_ranks(d, plan.spec.rank_corr.as_deref());
    let design = shapley_perm::design(d, permutations, &copula, plan.spec.seed);
    let mut ev = Evaluator::new(plan, backend, fallback, 0);
    let nodes = plan.model().node_count();
    let mut y: Vec<Vec<f64>> = vec![Vec::with_capacity(design.points.len()); nodes];
    for batch in design.points.chunks(BATCH) {
        for peaks in ev.peaks_z(batch, "the Shapley permutation design")? {
            for (k, v) in peaks.into_iter().enumerate() {
                y[k].push(v);
            }
        }
    }
    let cost = PermutationCost { runs: design.points.len(), wall_s: start.elapsed().as_secs_f64() };
    eprintln!("shapley: {permutations} permutations, {} runs in {:.1} s", cost.runs, cost.wall_s);
    let effects = y.iter().map(|yk| shapley_perm::effects(&design, yk, plan.spec.confidence)).collect();
    Ok((effects, cost))
}
