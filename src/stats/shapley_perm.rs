//! Shapley effects by random permutations (Song, Nelson and Staum 2016,
//! SIAM/ASA J. Uncertainty Quantification 4, Algorithm 1 with random
//! permutations): an estimator that is unbiased for any number of
//! permutations, at the price of model runs of its own, drawn through the
//! case's Gaussian copula with the conditional distributions it implies.
//!
//! With the cost `c(J) = E[Var(Y | X_{-J})]` (`c({}) = 0`, `c(all) =
//! Var Y`), the Shapley effect of input `i` times `Var Y` is the mean,
//! over uniformly random orders `pi` of the inputs, of `c(P_i + i) -
//! c(P_i)`, `P_i` the inputs before `i` in `pi`. Per permutation and per
//! position `j < d` the estimator takes one outer draw of `X_{-J}` (`J`
//! the first `j` inputs of `pi`) and [`INNER`] inner draws of `X_J` given
//! it, and the sample variance of their outputs is an unbiased estimate
//! of `c(J)` (Song et al.'s `N_O = 1`, `N_I = 3`, which they show
//! spends a budget best). So each permutation costs `(d - 1) INNER`
//! runs and gives each input one increment; the effect is the mean of
//! that input's increments over the permutations, divided by `Var Y`,
//! and its interval the normal one from their spread (the increments of
//! different permutations are independent).
//!
//! Conditional draws: in the copula's normal space `z ~ N(0, R)`, `z_J`
//! given `z_{-J} = a` is `A a + (z'_J - A z'_{-J})` for a fresh `z' ~
//! N(0, R)`, `A = R_{J,-J} R_{-J,-J}^{-1}` (the residual of a regression
//! is independent of its regressors and has the conditional covariance).
//! Every design point is marginally a draw of `X`, so `Var Y` is the
//! sample variance over all of them.

use crate::sampling::{counter_uniform, Copula};
use statrs::distribution::{ContinuousCDF, Normal};

/// Inner draws per outer draw (Song et al.'s `N_I = 3`).
pub const INNER: usize = 3;

/// Counter-based streams of the design (distinct from the sweep's).
const STREAM_PERM: u64 = 0x5348_4150_0000_0000;
const STREAM_OUTER: u64 = STREAM_PERM + 1;
const STREAM_INNER: u64 = STREAM_PERM + 2;

/// The design of the estimator: the permutations and, for each of them,
/// `(d - 1) * INNER` points in the copula's normal space `z`.
#[derive(Clone, Debug)]
pub struct PermutationDesign {
    pub d: usize,
    pub perms: Vec<Vec<usize>>,
    /// Point `(l, j, h)` at `(l * (d - 1) + j) * INNER + h`.
    pub points: Vec<Vec<f64>>,
}

impl PermutationDesign {
    /// Runs per permutation.
    pub fn runs_per_permutation(d: usize) -> usize {
        (d - 1) * INNER
    }
}

fn std_normal() -> Normal {
    Normal::new(0.0, 1.0).expect("a standard normal")
}

/// `z = L g` with `g` standard normal from the counter `(seed, stream, base + k)`.
fn correlated(copula: &Copula, d: usize, seed: u64, stream: u64, base: u64) -> Vec<f64> {
    let n = std_normal();
    let g: Vec<f64> = (0..d).map(|k| n.inverse_cdf(counter_uniform(seed, stream, base + k as u64))).collect();
    copula.correlate(&g)
}

/// `A = R_{J,-J} R_{-J,-J}^{-1}` (rows: `J`, columns: `-J`).
fn regression(r: &[Vec<f64>], j: &[usize], rest: &[usize]) -> Vec<Vec<f64>> {
    let m = rest.len();
    let rr = nalgebra::DMatrix::from_fn(m, m, |a, b| r[rest[a]][rest[b]]);
    let rj = nalgebra::DMatrix::from_fn(m, j.len(), |a, b| r[rest[a]][j[b]]);
    // R_{-J,-J} X = R_{-J,J}, so A = X^T; R is a correlation matrix checked
    // positive definite, and so is every principal block of it.
    let x = rr.cholesky().expect("a principal block of a positive definite matrix").solve(&rj);
    (0..j.len()).map(|a| (0..m).map(|b| x[(b, a)]).collect()).collect()
}

/// The design of `perms` random permutations of `d` inputs with normal
/// correlation `r` (identity for independent inputs), counter-based from
/// `seed`.
pub fn design(d: usize, perms: usize, copula: &Copula, seed: u64) -> PermutationDesign {
    let r = copula.normal_correlation();
    let per = PermutationDesign::runs_per_permutation(d);
    let mut all_perms = Vec::with_capacity(perms);
    let mut points = Vec::with_capacity(perms * per);
    for p in 0..perms {
        // Fisher-Yates with counter-based draws.
        let mut pi: Vec<usize> = (0..d).collect();
        for k in (1..d).rev() {
            let u = counter_uniform(seed, STREAM_PERM, (p * d + k) as u64);
            pi.swap(k, ((u * (k + 1) as f64) as usize).min(k));
        }
        for j in 1..d {
            let (set, rest) = (&pi[..j], &pi[j..]);
            let a = regression(r, set, rest);
            let outer = correlated(copula, d, seed, STREAM_OUTER, ((p * d + j) * d) as u64);
            for h in 0..INNER {
                let fresh = correlated(copula, d, seed, STREAM_INNER, (((p * d + j) * INNER + h) * d) as u64);
                let mut z = outer.clone();
                for (ai, &i) in set.iter().enumerate() {
                    let mean_outer: f64 = rest.iter().zip(&a[ai]).map(|(&k, c)| c * outer[k]).sum();
                    let mean_fresh: f64 = rest.iter().zip(&a[ai]).map(|(&k, c)| c * fresh[k]).sum();
                    z[i] = mean_outer + fresh[i] - mean_fresh;
                }
                points.push(z);
            }
        }
        all_perms.push(pi);
    }
    PermutationDesign { d, perms: all_perms, points }
}

/// The Shapley effects of one output `y` (a value per design point) with
/// normal intervals at `confidence`; NaN where the output does not vary.
pub fn effects(design: &PermutationDesign, y: &[f64], confidence: f64) -> crate::stats::shapley::ShapleyEffects {
    let d = design.d;
    let m = design.perms.len();
    let (_, sd_y) = crate::stats::mean_std(y);
    let var_y = sd_y * sd_y;
    let nan = crate::stats::shapley::ShapleyEffects { effect: vec![f64::NAN; d], ci: vec![(f64::NAN, f64::NAN); d] };
    if var_y.is_nan() || var_y <= 0.0 || m < 2 {
        return nan;
    }
    // Per input, its increment in each permutation.
    let mut inc = vec![vec![0.0; m]; d];
    for (l, pi) in design.perms.iter().enumerate() {
        let mut prev = 0.0;
        for j in 1..=d {
            let c = if j == d {
                var_y
            } else {
                let base = (l * (d - 1) + (j - 1)) * INNER;
                let (_, sd) = crate::stats::mean_std(&y[base..base + INNER]);
                sd * sd
            };
            inc[pi[j - 1]][l] = c - prev;
            prev = c;
        }
    }
    let z = std_normal().inverse_cdf(0.5 + 0.5 * confidence);
    let mut effect = Vec::with_capacity(d);
    let mut ci = Vec::with_capacity(d);
    for x in &inc {
        let (mu, sd) = crate::stats::mean_std(x);
        let half = z * sd / (m as f64).sqrt();
        effect.push(mu / var_y);
        ci.push(((mu - half) / var_y, (mu + half) / var_y));
    }
    crate::stats::shapley::ShapleyEffects { effect, ci }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact Shapley effects of `Y = b . z`, `z ~ N(0, r)`: by every
    /// subset, `c(J) = b_J' (R_JJ - R_{J,-J} R_{-J,-J}^-1 R_{-J,J}) b_J`.
    fn exact_linear(b: &[f64], r: &[Vec<f64>]) -> Vec<f64> {
        let d = b.len();
        let cost = |mask: usize| -> f64 {
            let set: Vec<usize> = (0..d).filter(|i| mask >> i & 1 == 1).collect();
            let rest: Vec<usize> = (0..d).filter(|i| mask >> i & 1 == 0).collect();
            if set.is_empty() {
                return 0.0;
            }
            let mut s: Vec<Vec<f64>> = set.iter().map(|&i| set.iter().map(|&k| r[i][k]).collect()).collect();
            if !rest.is_empty() {
                let a = regression(r, &set, &rest);
                for x in 0..set.len() {
                    for y in 0..set.len() {
                        let cross: f64 = rest.iter().zip(&a[x]).map(|(&k, c)| c * r[k][set[y]]).sum();
                        s[x][y] -= cross;
                    }
                }
            }
            (0..set.len()).map(|x| (0..set.len()).map(|y| b[set[x]] * s[x][y] * b[set[y]]).sum::<f64>()).sum()
        };
        let full = cost((1 << d) - 1);
        let fact = |n: usize| (1..=n).map(|k| k as f64).product::<f64>();
        (0..d)
            .map(|i| {
                let mut sh = 0.0;
                for mask in 0..(1usize << d) {
                    if mask >> i & 1 == 1 {
                        continue;
                    }
                    let s = mask.count_ones() as usize;
                    let w = fact(s) * fact(d - s - 1) / fact(d);
                    sh += w * (cost(mask | 1 << i) - cost(mask));
                }
                sh / full
            })
            .collect()
    }

    /// Nine inputs, one correlated pair (0.6), unequal weights: the
    /// permutation estimator's intervals hold the exact effects in at
    /// least 90 % of seeds at 2 000 permutations, and its bias is within
    /// its sampling error.
    #[test]
    fn permutation_effects_hold_the_exact_linear_gaussian_values() {
        let d = 9;
        let b = [3.0, 2.0, 1.5, 1.0, 0.8, 0.5, 0.4, 0.3, 0.2];
        let mut r = vec![vec![0.0; d]; d];
        for (i, row) in r.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        r[0][2] = 0.6;
        r[2][0] = 0.6;
        let exact = exact_linear(&b, &r);
        let copula = Copula::of_normal(r.clone()).unwrap();
        assert!((exact.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let (seeds, perms) = (40, 2000);
        let (mut held, mut total) = (0, 0);
        let mut bias = vec![0.0; d];
        for seed in 0..seeds {
            let des = design(d, perms, &copula, 1000 + seed);
            let y: Vec<f64> = des.points.iter().map(|z| b.iter().zip(z).map(|(c, x)| c * x).sum()).collect();
            let e = effects(&des, &y, 0.95);
            for i in 0..d {
                total += 1;
                held += usize::from(e.ci[i].0 <= exact[i] && exact[i] <= e.ci[i].1);
                bias[i] += (e.effect[i] - exact[i]) / seeds as f64;
            }
        }
        let share = held as f64 / total as f64;
        eprintln!("permutation: intervals held {held} of {total}; bias {bias:.4?}");
        assert!(share >= 0.90, "intervals held the exact effects {held} of {total} times");
        // The standard error of a 40-seed mean at 2 000 permutations.
        for i in 0..d {
            assert!(bias[i].abs() < 0.01, "input {i}: bias {} (exact {})", bias[i], exact[i]);
        }
    }

    /// Independent inputs and an additive model: the effects are the
    /// variance shares `b_i^2 / sum b^2`; the correlated inputs of a pair
    /// share their common part.
    #[test]
    fn the_exact_reference_is_right() {
        let b = [2.0, 1.0, 1.0];
        let eye = vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0], vec![0.0, 0.0, 1.0]];
        let e = exact_linear(&b, &eye);
        for (x, want) in e.iter().zip([4.0 / 6.0, 1.0 / 6.0, 1.0 / 6.0]) {
            assert!((x - want).abs() < 1e-12, "{e:?}");
        }
        // Two equal weights, fully symmetric correlation: equal shares.
        let r = vec![vec![1.0, 0.5, 0.0], vec![0.5, 1.0, 0.0], vec![0.0, 0.0, 1.0]];
        let e = exact_linear(&[1.0, 1.0, 0.0], &r);
        assert!((e[0] - 0.5).abs() < 1e-12 && (e[1] - 0.5).abs() < 1e-12 && e[2].abs() < 1e-12, "{e:?}");
    }

    /// Conditional draws keep the conditioning coordinates and follow the
    /// copula: the design's points are marginally N(0, R).
    #[test]
    fn design_points_follow_the_copula() {
        let r = vec![vec![1.0, 0.7, 0.0], vec![0.7, 1.0, 0.2], vec![0.0, 0.2, 1.0]];
        let des = design(3, 20_000, &Copula::of_normal(r.clone()).unwrap(), 3);
        let n = des.points.len() as f64;
        for a in 0..3 {
            for c in 0..3 {
                let cov: f64 = des.points.iter().map(|z| z[a] * z[c]).sum::<f64>() / n;
                assert!((cov - r[a][c]).abs() < 0.02, "cov[{a}][{c}] = {cov}, want {}", r[a][c]);
            }
        }
        // Within one outer draw, the inputs after position j are shared.
        let (pi, j) = (&des.perms[0], 1);
        let p = &des.points[(j - 1) * INNER..j * INNER];
        for &k in &pi[j..] {
            assert!(p.iter().all(|z| z[k] == p[0][k]));
        }
        assert!(p[0][pi[0]] != p[1][pi[0]]);
    }
}
