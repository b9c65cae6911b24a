//! Shapley effects (Owen 2014) of inputs that may be correlated, from given
//! data: the nearest-neighbour estimator of Broto, Bachoc and Depecker
//! (2020, SIAM/ASA J. Uncertainty Quantification 8), run on the rows a
//! sweep already has, so it costs no model run beyond the sweep's own.
//!
//! The Shapley effect of input `i` shares the variance of the output
//! among the inputs as the Shapley value of the cost `c(u) = Var(E[Y|X_u])`
//! (Song, Nelson and Staum 2016 show that `E[Var(Y|X_{-u})]` gives the
//! same value):
//!
//! `Sh_i Var(Y) = (1/d) sum_{u not containing i} C(d-1, |u|)^-1 (E_u - E_{u+i})`,
//! with `E_u = E[Var(Y | X_u)]`, `E_{} = Var(Y)` and `E_{all} = 0` (the
//! model is deterministic). The effects sum to one and stay defined under
//! any dependence; for independent inputs `S_i <= Sh_i <= ST_i`, an
//! interaction's variance shared equally among its inputs.
//!
//! `E_u` is estimated from the sample itself: for each query point `n`,
//! the [`NEIGHBOURS`] points nearest to `x_u^(n)` in the coordinates `u`
//! (the query itself included) stand for draws of `Y` given `X_u =
//! x_u^(n)`, and the sample variance of their outputs, averaged over the
//! queries, estimates `E_u` (Broto et al. 2020, sec. 4, with their
//! `N_I = 3`). Distances are taken between the normal scores of the inputs'
//! ranks: conditioning on `X_u` is the same as conditioning on any
//! one-to-one transform of each coordinate, and the scores put parameters
//! of every unit and marginal on one scale (for the sweep's Gaussian
//! copula they are its own normal variables). Neighbours are found with a k-d tree per subset (`2^d - 2`
//! subsets), so a sweep of `N` rows costs about `2^d N log N`, and
//! [`MAX_INPUTS`] bounds `d`.
//!
//! Intervals: half-sample replication (see [`shapley_effects`]), the
//! estimator run again on random halves of the rows, counter-based from the
//! sweep's seed. The interval is the estimator's sampling error; it does
//! not contain the nearest-neighbour bias (neighbours are near `x_u`, not
//! at it), which falls as the sample grows.

use crate::sampling::counter_uniform;
use crate::stats::sensitivity::ranks;
use rayon::prelude::*;
use statrs::distribution::ContinuousCDF;

/// Neighbours per query, the query included (Broto et al. 2020: `N_I = 3`).
pub const NEIGHBOURS: usize = 3;

/// Most inputs: the estimator visits every one of the `2^d` subsets.
pub const MAX_INPUTS: usize = crate::input::sensitivity::MAX_SHAPLEY_INPUTS;

/// Fewest rows the estimator is run on.
pub const MIN_ROWS: usize = 4 * NEIGHBOURS;

/// Shapley effects of each input on one output, with intervals.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapleyEffects {
    pub effect: Vec<f64>,
    pub ci: Vec<(f64, f64)>,
}

/// `1 / (d C(d-1, s))`: the weight of a subset of size `s` not holding `i`.
fn weight(d: usize, s: usize) -> f64 {
    let mut c = 1.0;
    for k in 0..s {
        c = c * (d - 1 - k) as f64 / (k + 1) as f64;
    }
    1.0 / (d as f64 * c)
}

/// A k-d tree over the points `idx` in the coordinates `dims` of `pts`
/// (`pts[j][n]`): the index array is reordered in place so that every
/// node's range is split at its middle on the dimension of widest spread.
struct KdTree<'a> {
    pts: &'a [Vec<f64>],
    dims: Vec<usize>,
    idx: Vec<u32>,
    /// Per node in the order of a depth-first build: the split dimension
    /// (position in `dims`; `usize::MAX` for a leaf), the split value and
    /// the entry of the right child (the left child is the next entry).
    split: Vec<(usize, f64, usize)>,
}

const LEAF: usize = 8;

impl<'a> KdTree<'a> {
    fn new(pts: &'a [Vec<f64>], dims: Vec<usize>) -> KdTree<'a> {
        let n = pts[0].len();
        let mut t = KdTree { pts, dims, idx: (0..n as u32).collect(), split: Vec::new() };
        t.build(0, n);
        t
    }

    fn build(&mut self, lo: usize, hi: usize) {
        if hi - lo <= LEAF {
            self.split.push((usize::MAX, 0.0, 0));
            return;
        }
        let pts = self.pts;
        let (mut best, mut spread) = (0, -1.0);
        for (p, &j) in self.dims.iter().enumerate() {
            let (a, b) = self.idx[lo..hi].iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &i| {
                (a.min(pts[j][i as usize]), b.max(pts[j][i as usize]))
            });
            if b - a > spread {
                (best, spread) = (p, b - a);
            }
        }
        let j = self.dims[best];
        let mid = (lo + hi) / 2;
        self.idx[lo..hi].select_nth_unstable_by(mid - lo, |&a, &b| {
            pts[j][a as usize].total_cmp(&pts[j][b as usize]).then(a.cmp(&b))
        });
        let me = self.split.len();
        self.split.push((best, pts[j][self.idx[mid] as usize], 0));
        self.build(lo, mid);
        self.split[me].2 = self.split.len();
        self.build(mid, hi);
    }

    /// The `NEIGHBOURS` points nearest to point `q` (itself included),
    /// ties broken by index.
    /// `x` is scratch space of at least the tree's dimension.
    fn nearest(&self, q: usize, x: &mut [f64]) -> [u32; NEIGHBOURS] {
        let x = &mut x[..self.dims.len()];
        for (xj, &j) in x.iter_mut().zip(&self.dims) {
            *xj = self.pts[j][q];
        }
        let mut best = [(f64::INFINITY, u32::MAX); NEIGHBOURS];
        self.search(x, 0, self.idx.len(), 0, &mut best);
        best.map(|(_, i)| i)
    }

    /// Visit the subtree of entry `node`, which covers `lo..hi`.
    fn search(&self, x: &[f64], lo: usize, hi: usize, node: usize, best: &mut [(f64, u32); NEIGHBOURS]) {
        let (p, v, right) = self.split[node];
        if p == usize::MAX {
            for &i in &self.idx[lo..hi] {
                let d2: f64 = self.dims.iter().zip(x).map(|(&j, &xj)| (self.pts[j][i as usize] - xj).powi(2)).sum();
                let closer = |b: &(f64, u32)| d2 < b.0 || (d2 == b.0 && i < b.1);
                if closer(&best[NEIGHBOURS - 1]) {
                    let mut k = NEIGHBOURS - 1;
                    while k > 0 && closer(&best[k - 1]) {
                        best[k] = best[k - 1];
                        k -= 1;
                    }
                    best[k] = (d2, i);
                }
            }
            return;
        }
        let mid = (lo + hi) / 2;
        let (near, far) =
            if x[p] < v { ((node + 1, lo, mid), (right, mid, hi)) } else { ((right, mid, hi), (node + 1, lo, mid)) };
        self.search(x, near.1, near.2, near.0, best);
        if (x[p] - v).powi(2) <= best[NEIGHBOURS - 1].0 {
            self.search(x, far.1, far.2, far.0, best);
        }
    }
}

/// The Shapley effects of every output (`[output][input]`) from the rows
/// `rows` alone: their inputs' normal scores `z` (`z[j][row]`) and outputs.
fn estimate(z: &[Vec<f64>], outputs: &[Vec<f64>], rows: &[usize]) -> Vec<Vec<f64>> {
    let d = z.len();
    let n = rows.len();
    let pts: Vec<Vec<f64>> = z.iter().map(|c| rows.iter().map(|&r| c[r]).collect()).collect();
    let ys: Vec<Vec<f64>> = outputs.iter().map(|c| rows.iter().map(|&r| c[r]).collect()).collect();
    let full = (1usize << d) - 1;
    let trees: Vec<(usize, KdTree)> = (1..full)
        .into_par_iter()
        .map(|mask| (mask, KdTree::new(&pts, (0..d).filter(|j| mask >> j & 1 == 1).collect())))
        .collect();
    let m = ys.len();
    // E_v enters Sh_i as +w(|v|) where i is not in v (as the E_u term) and
    // -w(|v|-1) where it is.
    let coef: Vec<Vec<f64>> = trees
        .iter()
        .map(|(mask, _)| {
            let size = mask.count_ones() as usize;
            (0..d).map(|i| if mask >> i & 1 == 1 { -weight(d, size - 1) } else { weight(d, size) }).collect()
        })
        .collect();
    // Sums over the queries of phi[o * d + i], the weighted sum of query
    // n's local variances for output o and input i; in fixed blocks of
    // queries, added in order, so the sums do not depend on the threads.
    let blocks: Vec<Vec<f64>> = (0..n)
        .collect::<Vec<_>>()
        .par_chunks(256)
        .map(|qs| {
            let mut acc = vec![0.0; m * d];
            let mut x = vec![0.0; d];
            for &q in qs {
                for ((_, tree), c) in trees.iter().zip(&coef) {
                    let nb = tree.nearest(q, &mut x);
                    for (o, y) in ys.iter().enumerate() {
                        let v = nb.map(|i| y[i as usize]);
                        let mean = v.iter().sum::<f64>() / NEIGHBOURS as f64;
                        let s2 = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (NEIGHBOURS - 1) as f64;
                        for (a, ci) in acc[o * d..(o + 1) * d].iter_mut().zip(c) {
                            *a += ci * s2;
                        }
                    }
                }
            }
            acc
        })
        .collect();
    (0..m)
        .map(|o| {
            let (_, sd) = crate::stats::mean_std(&ys[o]);
            let var = sd * sd;
            // Sh_i Var = w(0) E_{} + mean(phi_i), with E_{} = Var(Y).
            (0..d)
                .map(|i| {
                    let s: f64 = blocks.iter().map(|b| b[o * d + i]).sum();
                    let sh = (weight(d, 0) * var + s / n as f64) / var;
                    // An output that does not vary has no shares.
                    if var > 0.0 && sh.is_finite() {
                        sh
                    } else {
                        f64::NAN
                    }
                })
                .collect()
        })
        .collect()
}

/// Shapley effects of the `inputs` (`inputs[j][n]`, `d >= 2` columns of the
/// same `N` rows) on each output (`outputs[m][n]`), with intervals at
/// `conf` from `splits` random halvings of the rows (counter-based, from
/// `seed`). `None` with fewer than twice [`MIN_ROWS`] rows; not a number
/// for an output of no variance.
///
/// The interval is by half-sample replication (McCarthy 1969; the
/// bootstrap without replacement at half the sample): the estimator is run
/// again on each half of each split, neighbours sought in that half only,
/// and the spread `s` of the half-sample estimates gives `Sh +/- z s`. For
/// a mean, the variance of a random half's mean given the sample is
/// `(1/m - 1/N) sigma^2 = sigma^2 / N` at `m = N/2`, the variance of the
/// full estimate, and a root-N estimator behaves the same to first order.
/// A bootstrap that resamples only the
/// queries would hold the neighbour sets fixed and miss that a point is
/// the neighbour of several queries; the halves re-draw the neighbours, at
/// the cost of `splits` further estimates.
pub fn shapley_effects(
    inputs: &[Vec<f64>],
    outputs: &[Vec<f64>],
    splits: usize,
    conf: f64,
    seed: u64,
) -> Option<Vec<ShapleyEffects>> {
    let d = inputs.len();
    let n = inputs.first().map_or(0, |c| c.len());
    assert!((2..=MAX_INPUTS).contains(&d), "checked by the sweep parser");
    if n < 2 * MIN_ROWS {
        return None;
    }
    let norm = statrs::distribution::Normal::new(0.0, 1.0).expect("a standard normal");
    // Normal scores of the ranks: conditioning on a one-to-one transform of
    // each input is conditioning on the input.
    let z: Vec<Vec<f64>> =
        inputs.iter().map(|c| ranks(c).iter().map(|r| norm.inverse_cdf((r - 0.5) / n as f64)).collect()).collect();
    let all: Vec<usize> = (0..n).collect();
    let effect = estimate(&z, outputs, &all);
    let mut halves: Vec<Vec<Vec<f64>>> = Vec::with_capacity(2 * splits);
    for r in 0..splits {
        let mut order: Vec<(f64, usize)> =
            (0..n).map(|k| (counter_uniform(seed, 60_000 + r as u64, k as u64), k)).collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let (a, b) = order.split_at(n / 2);
        for h in [a, b] {
            let mut rows: Vec<usize> = h.iter().map(|p| p.1).collect();
            rows.sort_unstable();
            halves.push(estimate(&z, outputs, &rows));
        }
    }
    let zq = crate::stats::z_two_sided(conf);
    let out: Vec<ShapleyEffects> = effect
        .into_iter()
        .enumerate()
        .map(|(o, effect)| {
            let ci = (0..d)
                .map(|i| {
                    let h: Vec<f64> = halves.iter().map(|e| e[o][i]).collect();
                    let half = zq * crate::stats::mean_std(&h).1;
                    (effect[i] - half, effect[i] + half)
                })
                .collect();
            ShapleyEffects { effect, ci }
        })
        .collect();
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{Design, Method};
    use std::f64::consts::PI;

    #[test]
    fn weights_sum_to_one_over_the_subsets_without_i() {
        for d in 2..=MAX_INPUTS {
            // sum over s of C(d-1, s) subsets of size s, each of weight w(d, s).
            let mut c = 1.0;
            let mut total = 0.0;
            for s in 0..d {
                total += c * weight(d, s);
                c = c * (d - 1 - s) as f64 / (s + 1) as f64;
            }
            assert!((total - 1.0).abs() < 1e-12, "d {d}: {total}");
        }
    }

    #[test]
    fn the_tree_finds_the_brute_force_neighbours() {
        let d = Design::new(Method::Mc, 3, 500, 9, None);
        let pts: Vec<Vec<f64>> = (0..3).map(|j| (0..500).map(|i| d.point(i)[j]).collect()).collect();
        for dims in [vec![0], vec![1, 2], vec![0, 1, 2]] {
            let t = KdTree::new(&pts, dims.clone());
            for q in [0, 17, 499] {
                let mut all: Vec<(f64, u32)> = (0..500u32)
                    .map(|i| (dims.iter().map(|&j| (pts[j][i as usize] - pts[j][q]).powi(2)).sum(), i))
                    .collect();
                all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let want: Vec<u32> = all[..NEIGHBOURS].iter().map(|p| p.1).collect();
                assert_eq!(t.nearest(q, &mut [0.0; 3]).to_vec(), want, "dims {dims:?} q {q}");
            }
        }
    }

    #[test]
    fn shapley_effects_of_the_ishigami_function_lie_between_first_and_total() {
        // Independent inputs: Sh_i = S_i + half of V_13 for x1 and x3.
        use crate::stats::ishigami;
        let (v1, v2, v13, v) = ishigami::variances();
        let (first, total) = ishigami::sobol();
        let exact = [(v1 + v13 / 2.0) / v, v2 / v, v13 / 2.0 / v];
        let n = 10_000;
        let design = Design::new(Method::Mc, 3, n, 11, None);
        let pts: Vec<Vec<f64>> = (0..n).map(|i| ishigami::point(&design.point(i))).collect();
        let x: Vec<Vec<f64>> = (0..3).map(|j| pts.iter().map(|p| p[j]).collect()).collect();
        let y: Vec<f64> = pts.iter().map(|p| ishigami::f(p)).collect();
        let sh = &shapley_effects(&x, &[y], 10, 0.95, 3).unwrap()[0];
        for i in 0..3 {
            let (lo, hi) = sh.ci[i];
            eprintln!("Sh{i} = {:.4} [{lo:.4}, {hi:.4}], exact {:.4}", sh.effect[i], exact[i]);
            assert!(lo <= exact[i] && exact[i] <= hi, "Sh{i} {} {:?} vs {}", sh.effect[i], sh.ci[i], exact[i]);
            assert!(first[i] - 0.02 <= sh.effect[i] && sh.effect[i] <= total[i] + 0.02, "Sh{i} {}", sh.effect[i]);
        }
        assert!((sh.effect.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    }

    /// `E[Var(Y | X_u)]` of `Y = beta . X`, `X ~ N(0, cov)`: the Schur
    /// complement of the conditioning block.
    fn gaussian_cond_var(beta: &[f64], cov: &nalgebra::DMatrix<f64>, u: &[usize]) -> f64 {
        let d = beta.len();
        let rest: Vec<usize> = (0..d).filter(|j| !u.contains(j)).collect();
        let pick = |a: &[usize], b: &[usize]| nalgebra::DMatrix::from_fn(a.len(), b.len(), |r, c| cov[(a[r], b[c])]);
        let br = nalgebra::DVector::from_iterator(rest.len(), rest.iter().map(|&j| beta[j]));
        let mut s = pick(&rest, &rest);
        if !u.is_empty() {
            s -= pick(&rest, u) * pick(u, u).try_inverse().unwrap() * pick(u, &rest);
        }
        (br.transpose() * s * br)[(0, 0)]
    }

    #[test]
    fn an_output_that_does_not_vary_has_no_effects_and_spoils_no_other() {
        let design = Design::new(Method::Mc, 2, 200, 1, None);
        let x: Vec<Vec<f64>> = (0..2).map(|j| (0..200).map(|i| design.point(i)[j]).collect()).collect();
        let y: Vec<f64> = (0..200).map(|i| x[0][i] + 0.5 * x[1][i]).collect();
        let e = shapley_effects(&x, &[vec![3.0; 200], y], 4, 0.95, 1).unwrap();
        assert!(e[0].effect.iter().all(|v| v.is_nan()));
        assert!(e[1].effect[0] > e[1].effect[1] && (e[1].effect.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(shapley_effects(&x.iter().map(|c| c[..20].to_vec()).collect::<Vec<_>>(), &[vec![0.0; 20]], 4, 0.95, 1)
            .is_none());
    }

    #[test]
    fn shapley_effects_of_a_linear_model_of_correlated_gaussians() {
        // Y = x1 + x2 + x3, sd (1, 2, 1.5), corr(x1, x2) = rho, x3 independent.
        let (beta, sd, rho): ([f64; 3], [f64; 3], f64) = ([1.0, 1.0, 1.0], [1.0, 2.0, 1.5], 0.6);
        let var =
            (0..3).map(|j| (beta[j] * sd[j]).powi(2)).sum::<f64>() + 2.0 * rho * beta[0] * beta[1] * sd[0] * sd[1];
        // Owen and Prieur 2017 (SIAM/ASA JUQ 5), the linear Gaussian case
        // with one correlated pair:
        // Sh_1 V = b1^2 s1^2 (1 - rho^2/2) + rho b1 b2 s1 s2 + b2^2 s2^2 rho^2/2.
        let (a1, a2) = (beta[0] * sd[0], beta[1] * sd[1]);
        let closed = [
            (a1 * a1 * (1.0 - rho * rho / 2.0) + rho * a1 * a2 + a2 * a2 * rho * rho / 2.0) / var,
            (a2 * a2 * (1.0 - rho * rho / 2.0) + rho * a1 * a2 + a1 * a1 * rho * rho / 2.0) / var,
            (beta[2] * sd[2]).powi(2) / var,
        ];
        // The same from the definition, subset by subset.
        let cov = nalgebra::DMatrix::from_fn(3, 3, |r, c| {
            let corr = if r == c {
                1.0
            } else if r + c == 1 {
                rho
            } else {
                0.0
            };
            corr * sd[r] * sd[c]
        });
        for (i, want) in closed.iter().enumerate() {
            let mut sh = 0.0;
            for mask in 0..8usize {
                if mask >> i & 1 == 1 {
                    continue;
                }
                let u: Vec<usize> = (0..3).filter(|j| mask >> j & 1 == 1).collect();
                let mut ui = u.clone();
                ui.push(i);
                sh += weight(3, u.len()) * (gaussian_cond_var(&beta, &cov, &u) - gaussian_cond_var(&beta, &cov, &ui));
            }
            assert!((sh / var - want).abs() < 1e-12, "Sh{i}: {} vs {want}", sh / var);
        }
        // The sweep's copula: the rank correlation whose normal-score
        // correlation is rho.
        let rs = 6.0 / PI * (rho / 2.0).asin();
        let rank = vec![vec![1.0, rs, 0.0], vec![rs, 1.0, 0.0], vec![0.0, 0.0, 1.0]];
        let n = 10_000;
        let design = Design::new(Method::Mc, 3, n, 5, Some(&rank));
        let norm = statrs::distribution::Normal::new(0.0, 1.0).unwrap();
        use statrs::distribution::ContinuousCDF;
        let pts: Vec<Vec<f64>> =
            (0..n).map(|i| design.point(i).iter().zip(sd).map(|(&u, s)| s * norm.inverse_cdf(u)).collect()).collect();
        let x: Vec<Vec<f64>> = (0..3).map(|j| pts.iter().map(|p| p[j]).collect()).collect();
        let y: Vec<f64> = pts.iter().map(|p| p.iter().zip(beta).map(|(a, b)| a * b).sum()).collect();
        let sh = &shapley_effects(&x, &[y], 10, 0.95, 5).unwrap()[0];
        for i in 0..3 {
            let (lo, hi) = sh.ci[i];
            eprintln!("Sh{i} = {:.4} [{lo:.4}, {hi:.4}], closed form {:.4}", sh.effect[i], closed[i]);
            assert!(lo <= closed[i] && closed[i] <= hi, "Sh{i} {} {:?} vs {}", sh.effect[i], sh.ci[i], closed[i]);
        }
    }
}
