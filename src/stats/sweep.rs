//! The statistics of a finished sweep, computed from its rows into plain
//! structs (the files that carry them are written by [`crate::io`]). Pure
//! functions of the rows, so an unsharded run and a merge of its shards
//! give the same numbers.

use crate::engine::plan::Plan;
use crate::engine::row::Row;
use crate::sampling::Method;
use crate::stats::sensitivity::{pearson, prcc_ranked, ranks, sobol_indices, SobolIndices};
use crate::stats::shapley::{shapley_effects, ShapleyEffects};
use crate::stats::{self, PERCENTILES};
use rayon::prelude::*;

/// Bootstrap resamples for the Sobol intervals.
pub const BOOTSTRAP: usize = 200;

/// Random halvings of the rows for the Shapley effects' intervals.
pub const SHAPLEY_SPLITS: usize = 10;

/// One percentile of a node's peak temperature, with its
/// distribution-free confidence interval (`None` where the sample is too
/// small for a bound).
#[derive(Clone, Debug, PartialEq)]
pub struct Percentile {
    /// Its name in the files (`p50`, `p99_9`).
    pub name: &'static str,
    pub q: f64,
    pub value: f64,
    pub ci: (Option<f64>, Option<f64>),
}

/// Statistics of one node's peak temperature.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeSummary {
    pub node: String,
    pub n: usize,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    /// One per entry of [`PERCENTILES`], in that order.
    pub pct: Vec<Percentile>,
    pub mean_ci: (f64, f64),
}

impl NodeSummary {
    /// The percentile named `name` (`p50`, `p99`, ...).
    pub fn percentile(&self, name: &str) -> Option<&Percentile> {
        self.pct.iter().find(|p| p.name == name)
    }
}

/// Exceedance of one limit.
#[derive(Clone, Debug, PartialEq)]
pub struct Exceedance {
    /// The node's index in the model, and its id.
    pub index: usize,
    pub node: String,
    pub limit_c: f64,
    pub n: usize,
    pub count: usize,
    pub probability: f64,
    pub ci: (f64, f64),
    /// (rank from the top, value) of the Wilks bound.
    pub wilks: Option<(u64, f64)>,
    /// First-crossing times of the variants that crossed (s), sorted.
    pub cross_sorted: Vec<f64>,
}

impl Exceedance {
    /// The limit less the Wilks bound (K): the margin at the sweep's
    /// coverage and confidence; `None` where the sample is too small for a
    /// bound.
    pub fn margin(&self) -> Option<f64> {
        self.wilks.map(|(_, b)| self.limit_c - b)
    }
}

/// Everything the files are made from.
#[derive(Clone, Debug, PartialEq)]
pub struct Stats {
    /// The sweep's confidence (every interval) and Wilks coverage.
    pub confidence: f64,
    pub coverage: f64,
    /// The uncertain parameters, in the order of the rows' inputs.
    pub parameters: Vec<String>,
    pub ok: usize,
    pub failed: usize,
    pub nodes: Vec<NodeSummary>,
    pub exceedance: Vec<Exceedance>,
    /// Per parameter, per node: (spearman, prcc).
    pub rank: Vec<Vec<(f64, f64)>>,
    /// Per node (Saltelli designs only).
    pub sobol: Option<Vec<SobolIndices>>,
    /// Saltelli blocks dropped because one of their runs failed.
    pub sobol_dropped: usize,
    /// Per node, where the sweep asks for them (`shapley = true`; not a
    /// number where the rows are too few).
    pub shapley: Option<Vec<ShapleyEffects>>,
}

/// The node a study's single figures look at: the first limit's, else the
/// hottest by mean peak over the pooled rows (the first of equals).
pub fn focus_node(plan: &Plan, rows: &[Row]) -> usize {
    if let Some(l) = plan.spec.limits.first() {
        return l.index;
    }
    let ok = pooled_rows(plan, rows);
    let mean = |k: usize| ok.iter().map(|r| r.peak_c[k]).sum::<f64>() / ok.len().max(1) as f64;
    let mut best = 0;
    for k in 1..plan.model().node_count() {
        if mean(k) > mean(best) {
            best = k;
        }
    }
    best
}

/// The rows the statistics of the peaks pool: every run that did not
/// fail, except, in a Saltelli design, the `AB_j` runs, which share all
/// but one coordinate with their `A` run and so are not independent
/// draws; there the `A` and `B` runs (2N) are pooled, and the `AB_j` runs
/// enter only the Sobol indices.
pub fn pooled_rows<'a>(plan: &Plan, rows: &'a [Row]) -> Vec<&'a Row> {
    rows.iter().filter(|r| r.failure.is_none() && is_pooled(plan, r.index)).collect()
}

/// Whether run `index` of the design is one the pooled statistics may use
/// (should it succeed): every run, or a Saltelli design's A and B runs.
pub fn is_pooled(plan: &Plan, index: u64) -> bool {
    plan.spec.method != Method::Saltelli
        || crate::sampling::SaltelliBlock { d: plan.spec.uncertain.len() }.is_independent(index as usize)
}

/// What the pooled statistics are computed from, for the files and the
/// report: `None` where every successful run is pooled.
pub fn pooled_note(plan: &Plan) -> Option<String> {
    (plan.spec.method == Method::Saltelli).then(|| {
        format!(
            "Saltelli design: the statistics of the peaks (summary, exceedance, rank correlations, histograms) pool the {} independent runs of the A and B matrices; the {} AB runs, which share all but one coordinate with their A run, enter only the Sobol indices (the bands use every run).",
            2 * plan.spec.samples,
            plan.spec.samples * plan.spec.uncertain.len() as u64
        )
    })
}

/// What the Shapley columns mean, for the report: `None` where the sweep
/// does not ask for them.
pub fn shapley_note(plan: &Plan) -> Option<String> {
    use crate::input::sensitivity::Shapley;
    plan.spec.shapley.is_on().then(|| {
        let corr = if plan.spec.rank_corr.is_some() {
            "This sweep's inputs are correlated ([[correlation]]), as it declares them: an input's effect includes what it explains through the inputs it is correlated with, shared between them, so a correlated pair can rank higher together than either would alone, and Sobol indices (which assume independence) would be undefined."
        } else {
            "The inputs are independent here, so each effect lies between the first-order and the total Sobol index."
        };
        let what = "Shapley effects (Owen 2014): the share of the variance of each peak temperature that each input accounts for, the variance explained by every group of inputs shared fairly among its members (an interaction's share split equally); they sum to one per node, whatever the dependence between the inputs.";
        let how = match plan.spec.shapley {
            Shapley::Permutation { permutations } => format!(
                "Estimated by {permutations} random permutations of the inputs (Song, Nelson and Staum 2016, one outer and {} inner conditional draws per position, {} runs of their own drawn through the sweep's Gaussian copula), unbiased, with {}% normal intervals from the spread of the permutations' increments; a small effect's estimate can be slightly negative.",
                crate::stats::shapley_perm::INNER,
                permutations * crate::stats::shapley_perm::PermutationDesign::runs_per_permutation(plan.spec.uncertain.len()),
                plan.spec.confidence * 100.0
            ),
            _ => format!(
                "Estimated from the {} pooled runs themselves, without further model runs (nearest-neighbour estimator of Broto, Bachoc and Depecker 2020, {} neighbours, distances between normal scores of the ranks), with {}% intervals from {} random halvings of the runs; the intervals do not include the estimator's nearest-neighbour bias, which pulls the effects toward the equal share 1/d (shapley = \"permutation\" has none).",
                if plan.spec.method == Method::Saltelli { 2 * plan.spec.samples } else { plan.spec.samples },
                crate::stats::shapley::NEIGHBOURS,
                plan.spec.confidence * 100.0,
                SHAPLEY_SPLITS
            ),
        };
        format!("{what} {corr} {how}")
    })
}

/// Compute every statistic from the rows (failed rows excluded).
/// Long: every statistic of the files from the same pooled rows, one after another (summary, exceedance, rank
/// measures, Sobol, Shapley).
pub fn compute(plan: &Plan, rows: &[Row]) -> Stats {
    let conf = plan.spec.confidence;
    let ok = pooled_rows(plan, rows);
    let n_nodes = plan.model().node_count();
    let nodes = plan
        .model()
        .nodes()
        .par_iter()
        .enumerate()
        .map(|(k, node)| {
            let x: Vec<f64> = ok.iter().map(|r| r.peak_c[k]).collect();
            let s = stats::sorted(&x);
            let (mean, std) = stats::mean_std(&x);
            let pct = PERCENTILES
                .iter()
                .map(|&(name, q)| Percentile {
                    name,
                    q,
                    value: stats::quantile_sorted(&s, q),
                    ci: stats::quantile_ci_sorted(&s, q, conf),
                })
                .collect();
            NodeSummary {
                node: node.to_string(),
                n: s.len(),
                mean,
                std,
                min: s.first().copied().unwrap_or(f64::NAN),
                max: s.last().copied().unwrap_or(f64::NAN),
                pct,
                mean_ci: if s.len() > 1 { stats::mean_ci(&x, conf) } else { (f64::NAN, f64::NAN) },
            }
        })
        .collect();
    let exceedance = plan
        .spec
        .limits
        .iter()
        .enumerate()
        .map(|(j, l)| {
            let x: Vec<f64> = ok.iter().map(|r| r.peak_c[l.index]).collect();
            let count = x.iter().filter(|&&v| v > l.limit_c).count();
            let s = stats::sorted(&x);
            let cross: Vec<f64> = ok.iter().filter_map(|r| r.cross_s[j]).collect();
            Exceedance {
                index: l.index,
                node: l.node.clone(),
                limit_c: l.limit_c,
                n: x.len(),
                count,
                probability: if x.is_empty() { f64::NAN } else { count as f64 / x.len() as f64 },
                ci: stats::clopper_pearson(count as u64, x.len() as u64, conf),
                wilks: stats::wilks_bound(&s, plan.spec.coverage, conf),
                cross_sorted: stats::sorted(&cross),
            }
        })
        .collect();
    let d = plan.spec.uncertain.len();
    // Ranks once per input and per node (Spearman and PRCC are correlations
    // of ranks), in parallel; the same numbers as ranking per pair.
    let input_ranks: Vec<Vec<f64>> =
        (0..d).into_par_iter().map(|j| ranks(&ok.iter().map(|r| r.sampled[j]).collect::<Vec<_>>())).collect();
    let enough = ok.len() >= d + 3;
    let per_node: Vec<Vec<(f64, f64)>> = (0..n_nodes)
        .into_par_iter()
        .map(|k| {
            if !enough {
                return vec![(f64::NAN, f64::NAN); d];
            }
            let y = ranks(&ok.iter().map(|r| r.peak_c[k]).collect::<Vec<_>>());
            let partial = if d > 0 { prcc_ranked(&input_ranks, &y) } else { Vec::new() };
            (0..d).map(|j| (pearson(&input_ranks[j], &y), partial[j])).collect()
        })
        .collect();
    // Per parameter, per node.
    let rank: Vec<Vec<(f64, f64)>> = (0..d).map(|j| (0..n_nodes).map(|k| per_node[k][j]).collect()).collect();
    let (sobol, sobol_dropped) = if plan.spec.method == Method::Saltelli { saltelli(plan, rows) } else { (None, 0) };
    // Shapley effects from the pooled rows: every run of an mc, lhs or
    // sobol design (correlated or not), the independent A and B runs of a
    // Saltelli design.
    // The permutation estimator needs runs of its own: the job adds it.
    let shapley = (plan.spec.shapley == crate::input::sensitivity::Shapley::GivenData).then(|| {
        let x: Vec<Vec<f64>> = (0..d).map(|j| ok.iter().map(|r| r.sampled[j]).collect()).collect();
        let y: Vec<Vec<f64>> = (0..n_nodes).map(|k| ok.iter().map(|r| r.peak_c[k]).collect()).collect();
        // Too few rows, or a node that does not vary: empty cells.
        shapley_effects(&x, &y, SHAPLEY_SPLITS, conf, plan.spec.seed).unwrap_or_else(|| {
            vec![ShapleyEffects { effect: vec![f64::NAN; d], ci: vec![(f64::NAN, f64::NAN); d] }; n_nodes]
        })
    });
    Stats {
        confidence: conf,
        coverage: plan.spec.coverage,
        parameters: plan.spec.uncertain.iter().map(|u| u.key.clone()).collect(),
        ok: rows.iter().filter(|r| r.failure.is_none()).count(),
        failed: rows.iter().filter(|r| r.failure.is_some()).count(),
        nodes,
        exceedance,
        rank,
        sobol,
        sobol_dropped,
        shapley,
    }
}

/// f(A), f(B) and f(AB_j) of one node over the base points.
type SaltelliOutputs = (Vec<f64>, Vec<f64>, Vec<Vec<f64>>);

/// The Sobol indices of every node from the rows of a Saltelli sweep, and
/// the blocks dropped because one of their runs failed.
pub fn saltelli(plan: &Plan, rows: &[Row]) -> (Option<Vec<SobolIndices>>, usize) {
    let d = plan.spec.uncertain.len();
    let block = crate::sampling::SaltelliBlock { d }.runs_per_base();
    let mut dropped = 0;
    let mut per_node: Vec<SaltelliOutputs> =
        (0..plan.model().node_count()).map(|_| (vec![], vec![], vec![vec![]; d])).collect();
    for b in rows.chunks(block) {
        if b.len() < block || b.iter().any(|r| r.failure.is_some()) {
            dropped += 1;
            continue;
        }
        for (k, (fa, fb, fab)) in per_node.iter_mut().enumerate() {
            fa.push(b[0].peak_c[k]);
            fb.push(b[1].peak_c[k]);
            for j in 0..d {
                fab[j].push(b[2 + j].peak_c[k]);
            }
        }
    }
    if per_node[0].0.len() < 2 {
        return (None, dropped);
    }
    let conf = plan.spec.confidence;
    let out =
        per_node.iter().map(|(fa, fb, fab)| sobol_indices(fa, fb, fab, BOOTSTRAP, conf, plan.spec.seed)).collect();
    (Some(out), dropped)
}

/// The Sobol indices of a Saltelli sweep from its first `N` base samples,
/// for `N` = 32, 64, ... (powers of two, where the Sobol design is
/// balanced) and the sweep's own count: how the indices converge.
pub fn sobol_convergence(plan: &Plan, rows: &[Row]) -> Vec<(usize, Vec<SobolIndices>)> {
    let block = crate::sampling::SaltelliBlock { d: plan.spec.uncertain.len() }.runs_per_base();
    let full = rows.len() / block;
    let mut sizes: Vec<usize> =
        std::iter::successors(Some(32usize), |n| Some(2 * n)).take_while(|&n| n < full).collect();
    sizes.push(full);
    sizes.into_iter().filter_map(|n| saltelli(plan, &rows[..n * block]).0.map(|s| (n, s))).collect()
}
