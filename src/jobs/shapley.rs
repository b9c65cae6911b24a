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

/// The Shapley effects of every node's peak by `permutations` random
/// permutations, counter-based from the sweep's seed.
pub fn permutation_effects(
    plan: &Plan,
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
    permutations: usize,
) -> Result<Vec<ShapleyEffects>> {
    let start = std::time::Instant::now();
    let d = plan.spec.uncertain.len();
    let r = crate::sampling::Copula::of_ranks(d, plan.spec.rank_corr.as_deref()).normal_correlation().to_vec();
    let copula = crate::sampling::Copula::of_normal(r).expect("checked positive definite by the parser");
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
    eprintln!(
        "shapley: {permutations} permutations, {} runs in {:.1} s",
        design.points.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(y.iter().map(|yk| shapley_perm::effects(&design, yk, plan.spec.confidence)).collect())
}
