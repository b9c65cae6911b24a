//! Sensitivity measures: Spearman rank correlation and partial rank
//! correlation (PRCC) from any sample, and Sobol first-order and total
//! indices from a Saltelli design with bootstrap confidence intervals.

use crate::sampling::counter_uniform;

/// Ranks 1..n, ties given their mean rank.
pub fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = mean_rank;
        }
        i = j + 1;
    }
    r
}

/// Pearson correlation.
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        return f64::NAN;
    }
    sxy / (sxx * syy).sqrt()
}

/// Spearman's rank correlation: Pearson's on the ranks.
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    pearson(&ranks(x), &ranks(y))
}

/// Partial rank correlation coefficients of every input with the output:
/// the correlation of rank(x_j) and rank(y) after removing the linear
/// effect of the other inputs' ranks, computed from the inverse `P` of the
/// rank correlation matrix of (x_1..x_d, y): `PRCC_j = -P_jy/sqrt(P_jj P_yy)`
/// (Marino et al. 2008, J. Theor. Biol. 254).
pub fn prcc(inputs: &[Vec<f64>], y: &[f64]) -> Vec<f64> {
    let ranked: Vec<Vec<f64>> = inputs.iter().map(|x| ranks(x)).collect();
    prcc_ranked(&ranked, &ranks(y))
}

/// [`prcc`] of inputs and output given as their ranks.
pub fn prcc_ranked(input_ranks: &[Vec<f64>], y_ranks: &[f64]) -> Vec<f64> {
    let d = input_ranks.len();
    let mut cols: Vec<&[f64]> = input_ranks.iter().map(|x| x.as_slice()).collect();
    cols.push(y_ranks);
    let m = d + 1;
    let mut c = nalgebra::DMatrix::<f64>::identity(m, m);
    for i in 0..m {
        for j in 0..i {
            let r = pearson(cols[i], cols[j]);
            c[(i, j)] = r;
            c[(j, i)] = r;
        }
    }
    if c.iter().any(|v| !v.is_finite()) {
        return vec![f64::NAN; d];
    }
    match c.try_inverse() {
        Some(p) => (0..d).map(|j| -p[(j, d)] / (p[(j, j)] * p[(d, d)]).sqrt()).collect(),
        None => vec![f64::NAN; d],
    }
}

/// First-order and total Sobol indices of each input, with bootstrap
/// confidence intervals.
#[derive(Clone, Debug, PartialEq)]
pub struct SobolIndices {
    pub first: Vec<f64>,
    pub first_ci: Vec<(f64, f64)>,
    pub total: Vec<f64>,
    pub total_ci: Vec<(f64, f64)>,
}

/// Estimates on a set of base indices (with repetition for the bootstrap).
fn sobol_estimates(fa: &[f64], fb: &[f64], fab: &[Vec<f64>], pick: &[usize]) -> (Vec<f64>, Vec<f64>) {
    let n = pick.len() as f64;
    let d = fab.len();
    // Variance of all f(A) and f(B) values.
    let mean = pick.iter().map(|&i| fa[i] + fb[i]).sum::<f64>() / (2.0 * n);
    let var = pick.iter().map(|&i| (fa[i] - mean).powi(2) + (fb[i] - mean).powi(2)).sum::<f64>() / (2.0 * n - 1.0);
    let mut first = vec![0.0; d];
    let mut total = vec![0.0; d];
    for j in 0..d {
        let (mut s1, mut st) = (0.0, 0.0);
        for &i in pick {
            // Saltelli et al. 2010, Comput. Phys. Commun. 181, Table 2 (b):
            // V_j = mean(f(B) (f(AB_j) - f(A))).
            s1 += fb[i] * (fab[j][i] - fa[i]);
            // Jansen 1999, same table (f): VT_j = mean((f(A) - f(AB_j))^2)/2.
            st += (fa[i] - fab[j][i]).powi(2);
        }
        first[j] = s1 / n / var;
        total[j] = st / (2.0 * n) / var;
    }
    (first, total)
}

/// Sobol indices from per-base-point outputs `fa[i]`, `fb[i]`,
/// `fab[j][i]`, with `resamples` bootstrap resamples (counter-based, from
/// `seed`) giving percentile intervals at `conf`.
pub fn sobol_indices(fa: &[f64], fb: &[f64], fab: &[Vec<f64>], resamples: usize, conf: f64, seed: u64) -> SobolIndices {
    let n = fa.len();
    let d = fab.len();
    // Centre the outputs first: the estimators are shift-invariant in
    // expectation but not in variance, and a peak temperature of 75 C with
    // a spread of 3 K would otherwise swamp V_j in noise (SALib does the
    // same).
    let c = (fa.iter().sum::<f64>() + fb.iter().sum::<f64>()) / (2 * n) as f64;
    let fa: Vec<f64> = fa.iter().map(|v| v - c).collect();
    let fb: Vec<f64> = fb.iter().map(|v| v - c).collect();
    let fab: Vec<Vec<f64>> = fab.iter().map(|col| col.iter().map(|v| v - c).collect()).collect();
    let (fa, fb, fab) = (&fa[..], &fb[..], &fab[..]);
    let all: Vec<usize> = (0..n).collect();
    let (first, total) = sobol_estimates(fa, fb, fab, &all);
    let mut boot_first = vec![Vec::with_capacity(resamples); d];
    let mut boot_total = vec![Vec::with_capacity(resamples); d];
    let mut pick = vec![0usize; n];
    for r in 0..resamples {
        for (k, p) in pick.iter_mut().enumerate() {
            *p = ((counter_uniform(seed, 50_000 + r as u64, k as u64) * n as f64) as usize).min(n - 1);
        }
        let (f, t) = sobol_estimates(fa, fb, fab, &pick);
        for j in 0..d {
            boot_first[j].push(f[j]);
            boot_total[j].push(t[j]);
        }
    }
    let ci = |v: &mut Vec<f64>| {
        let s = crate::stats::sorted(v);
        let a = (1.0 - conf) / 2.0;
        (crate::stats::quantile_sorted(&s, a), crate::stats::quantile_sorted(&s, 1.0 - a))
    };
    SobolIndices {
        first_ci: boot_first.iter_mut().map(ci).collect(),
        total_ci: boot_total.iter_mut().map(ci).collect(),
        first,
        total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{Design, Method};

    #[test]
    fn ranks_handle_ties() {
        assert_eq!(ranks(&[3.0, 1.0, 2.0, 1.0]), vec![4.0, 1.5, 3.0, 1.5]);
        assert!((spearman(&[1.0, 2.0, 3.0], &[1.0, 4.0, 9.0]) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn prcc_separates_a_masked_effect() {
        // y = x0 + 0.1 x1 with x1 small: Spearman of x1 is small, but its
        // partial rank correlation (x0 removed) is close to 1.
        let d = Design::new(Method::Mc, 2, 4000, 2, None);
        let pts: Vec<Vec<f64>> = (0..4000).map(|i| d.point(i)).collect();
        let x0: Vec<f64> = pts.iter().map(|p| p[0]).collect();
        let x1: Vec<f64> = pts.iter().map(|p| p[1]).collect();
        let y: Vec<f64> = pts.iter().map(|p| p[0] + 0.1 * p[1]).collect();
        let pr = prcc(&[x0.clone(), x1.clone()], &y);
        assert!(spearman(&x1, &y) < 0.2);
        assert!(pr[1] > 0.9, "prcc {pr:?}");
        assert!(pr[0] > 0.99);
    }

    #[test]
    fn sobol_indices_of_the_ishigami_function() {
        use crate::stats::ishigami;
        let (s_exact, st_exact) = ishigami::sobol();

        let n = 8192;
        let design = Design::new(Method::Saltelli, 3, n, 42, None);
        let eval = |i: usize| ishigami::f(&ishigami::point(&design.point(i)));
        let fa: Vec<f64> = (0..n).map(|i| eval(i * 5)).collect();
        let fb: Vec<f64> = (0..n).map(|i| eval(i * 5 + 1)).collect();
        let fab: Vec<Vec<f64>> = (0..3).map(|j| (0..n).map(|i| eval(i * 5 + 2 + j)).collect()).collect();
        let s = sobol_indices(&fa, &fb, &fab, 300, 0.95, 7);
        for j in 0..3 {
            let (lo, hi) = s.first_ci[j];
            // Within the bootstrap interval, widened by a small slack for the
            // interval's own sampling error.
            let slack = 0.01;
            assert!(lo - slack <= s_exact[j] && s_exact[j] <= hi + slack, "S{j} {:?} vs {}", s.first_ci[j], s_exact[j]);
            let (lo, hi) = s.total_ci[j];
            assert!(
                lo - slack <= st_exact[j] && st_exact[j] <= hi + slack,
                "ST{j} {:?} vs {}",
                s.total_ci[j],
                st_exact[j]
            );
            assert!((s.first[j] - s_exact[j]).abs() < 0.05);
            assert!((s.total[j] - st_exact[j]).abs() < 0.05);
        }
    }
}
