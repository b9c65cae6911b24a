//! Statistics of a sample: moments, percentiles with distribution-free
//! confidence intervals, exceedance probabilities with Clopper-Pearson
//! intervals, and Wilks tolerance bounds.

pub mod compare;
pub mod rare;
pub mod sensitivity;
pub mod shapley;
pub mod shapley_perm;
pub mod sweep;
pub mod time_indices;
pub mod verdict;

#[cfg(test)]
pub(crate) mod ishigami;

use statrs::distribution::{Beta, Binomial, ContinuousCDF, DiscreteCDF, Normal};

/// The percentiles `summary.csv` reports, with their column names.
pub const PERCENTILES: [(&str, f64); 6] =
    [("p1", 0.01), ("p5", 0.05), ("p50", 0.50), ("p95", 0.95), ("p99", 0.99), ("p99_9", 0.999)];

/// Mean and sample standard deviation (n - 1), by Welford's update.
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    let mut mean = 0.0;
    let mut m2 = 0.0;
    for (i, &v) in x.iter().enumerate() {
        let d = v - mean;
        mean += d / (i + 1) as f64;
        m2 += d * (v - mean);
    }
    let var = if x.len() > 1 { m2 / (x.len() - 1) as f64 } else { f64::NAN };
    (if x.is_empty() { f64::NAN } else { mean }, var.sqrt())
}

/// The `q` quantile of a sorted sample, linear interpolation between order
/// statistics (Hyndman and Fan 1996, definition 7; numpy's default).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Two-sided normal quantile for confidence `conf` (1.96 at 0.95).
pub fn z_two_sided(conf: f64) -> f64 {
    Normal::new(0.0, 1.0).unwrap().inverse_cdf(0.5 + conf / 2.0)
}

/// Two-sided quantile of Student's t with `dof` degrees of freedom for
/// confidence `conf` (3.182 at 0.95 and 3); NaN for no degree of freedom.
pub fn t_two_sided(dof: usize, conf: f64) -> f64 {
    statrs::distribution::StudentsT::new(0.0, 1.0, dof as f64).map_or(f64::NAN, |t| t.inverse_cdf(0.5 + conf / 2.0))
}

/// Confidence interval of the mean, `mean +/- z*s/sqrt(n)` (normal
/// approximation, accurate for the sample sizes of a sweep).
pub fn mean_ci(x: &[f64], conf: f64) -> (f64, f64) {
    let (m, s) = mean_std(x);
    let half = z_two_sided(conf) * s / (x.len() as f64).sqrt();
    (m - half, m + half)
}

/// Distribution-free confidence interval of the `q` quantile from order
/// statistics: `[x_(l), x_(u)]` with `P(X_(l) <= x_q <= X_(u)) >= conf`,
/// from the binomial law of the number of draws below `x_q`
/// (Conover, Practical Nonparametric Statistics, 3rd ed., sec. 3.2).
/// `None` where the sample is too small for the bound.
pub fn quantile_ci_sorted(sorted: &[f64], q: f64, conf: f64) -> (Option<f64>, Option<f64>) {
    let n = sorted.len() as u64;
    if n == 0 || q <= 0.0 || q >= 1.0 {
        return (None, None);
    }
    let b = Binomial::new(q, n).unwrap();
    let alpha = (1.0 - conf) / 2.0;
    // Lower rank l: the largest l with P(B <= l - 1) <= alpha.
    let (mut lo, mut hi) = (0u64, n); // invariant: cdf(lo-1) <= alpha (lo = 0 trivially)
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if b.cdf(mid - 1) <= alpha {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    let l = lo;
    // Upper rank u: the smallest u with P(B <= u - 1) >= 1 - alpha.
    let (mut lo2, mut hi2) = (1u64, n + 1);
    while lo2 < hi2 {
        let mid = (lo2 + hi2) / 2;
        if b.cdf(mid - 1) >= 1.0 - alpha {
            hi2 = mid;
        } else {
            lo2 = mid + 1;
        }
    }
    let u = lo2;
    let low = (l >= 1).then(|| sorted[(l - 1) as usize]);
    let high = (u <= n).then(|| sorted[(u - 1) as usize]);
    (low, high)
}

/// Clopper-Pearson ("exact") interval of a binomial proportion `k / n` at
/// two-sided confidence `conf` (Clopper and Pearson 1934): the beta
/// quantiles `B(alpha/2; k, n-k+1)` and `B(1-alpha/2; k+1, n-k)`, with 0
/// and 1 at the ends.
pub fn clopper_pearson(k: u64, n: u64, conf: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let alpha = 1.0 - conf;
    let lo = if k == 0 { 0.0 } else { Beta::new(k as f64, (n - k + 1) as f64).unwrap().inverse_cdf(alpha / 2.0) };
    let hi =
        if k == n { 1.0 } else { Beta::new((k + 1) as f64, (n - k) as f64).unwrap().inverse_cdf(1.0 - alpha / 2.0) };
    (lo, hi)
}

/// Wilks' one-sided upper tolerance bound (Wilks 1941; as used in nuclear
/// BEPU safety analysis, e.g. GRS/OECD): the rank `r` (1 = the maximum,
/// 2 = the second largest, ...) of the largest order statistic that bounds
/// a share `coverage` of the population with confidence `conf`, i.e. the
/// largest `r` with `P(Bin(n, 1 - coverage) >= r) >= conf`. `None` when
/// even the maximum is not enough (n < 59 at 95/95).
pub fn wilks_rank(n: u64, coverage: f64, conf: f64) -> Option<u64> {
    if n == 0 {
        return None;
    }
    let b = Binomial::new(1.0 - coverage, n).unwrap();
    // P(B >= r) = 1 - cdf(r - 1) falls with r.
    let ok = |r: u64| 1.0 - b.cdf(r - 1) >= conf;
    if !ok(1) {
        return None;
    }
    let (mut lo, mut hi) = (1u64, n);
    while lo < hi {
        let mid = (lo + hi).div_ceil(2);
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid - 1;
        }
    }
    Some(lo)
}

/// The Wilks bound itself: the `r`-th largest value of `sorted`.
pub fn wilks_bound(sorted: &[f64], coverage: f64, conf: f64) -> Option<(u64, f64)> {
    let r = wilks_rank(sorted.len() as u64, coverage, conf)?;
    Some((r, sorted[sorted.len() - r as usize]))
}

/// Sort a copy, NaNs excluded.
pub fn sorted(x: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = x.iter().copied().filter(|v| !v.is_nan()).collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::counter_uniform;

    #[test]
    fn moments_and_percentiles_of_known_distributions() {
        // Uniform(0, 1): mean 1/2, std 1/sqrt(12), p95 = 0.95.
        let n = 200_000;
        let u: Vec<f64> = (0..n).map(|i| counter_uniform(1, 0, i)).collect();
        let (m, s) = mean_std(&u);
        assert!((m - 0.5).abs() < 0.003);
        assert!((s - 1.0 / 12f64.sqrt()).abs() < 0.003);
        let su = sorted(&u);
        assert!((quantile_sorted(&su, 0.95) - 0.95).abs() < 0.003);
        // Standard normal by inverse CDF: p99 = 2.3263, p50 = 0.
        let nd = Normal::new(0.0, 1.0).unwrap();
        let z: Vec<f64> = u.iter().map(|&x| nd.inverse_cdf(x)).collect();
        let sz = sorted(&z);
        assert!((quantile_sorted(&sz, 0.99) - 2.3263).abs() < 0.03);
        assert!(quantile_sorted(&sz, 0.5).abs() < 0.01);
        let (m, s) = mean_std(&z);
        assert!(m.abs() < 0.01 && (s - 1.0).abs() < 0.01);
    }

    #[test]
    fn type7_quantile_interpolates() {
        let x = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_sorted(&x, 0.5), 2.5);
        assert_eq!(quantile_sorted(&x, 1.0), 4.0);
        assert_eq!(quantile_sorted(&x, 0.0), 1.0);
        assert!((quantile_sorted(&x, 0.9) - 3.7).abs() < 1e-12);
    }

    #[test]
    fn quantile_ci_covers_at_the_stated_rate() {
        // 400 repetitions of the median CI from 101 uniform draws: the true
        // median 0.5 must be covered in at least ~95 % of them.
        let mut covered = 0;
        for rep in 0..400u64 {
            let x: Vec<f64> = (0..101).map(|i| counter_uniform(rep, 9, i)).collect();
            let (lo, hi) = quantile_ci_sorted(&sorted(&x), 0.5, 0.95);
            if lo.unwrap() <= 0.5 && hi.unwrap() >= 0.5 {
                covered += 1;
            }
        }
        assert!(covered >= 372, "covered {covered}/400");
        // The p99.9 of 100 draws has no upper bound.
        let x: Vec<f64> = (0..100).map(|i| i as f64).collect();
        assert_eq!(quantile_ci_sorted(&x, 0.999, 0.95).1, None);
    }

    #[test]
    fn clopper_pearson_against_tables() {
        // Values from R's binom.test (exact), 95 %.
        let cases = [
            (0u64, 10u64, 0.0, 0.308_5),
            (10, 10, 0.691_5, 1.0),
            (5, 10, 0.187_1, 0.812_9),
            (10, 100, 0.049_0, 0.176_2),
            (0, 59, 0.0, 0.060_6),
            (1, 1000, 0.000_025_3, 0.005_56),
        ];
        for (k, n, lo, hi) in cases {
            let (a, b) = clopper_pearson(k, n, 0.95);
            assert!((a - lo).abs() < 5e-4 * (1.0 + lo * 10.0), "k={k} n={n}: lo {a} vs {lo}");
            assert!((b - hi).abs() < 5e-4, "k={k} n={n}: hi {b} vs {hi}");
        }
    }

    #[test]
    fn wilks_orders_at_95_95() {
        assert_eq!(wilks_rank(58, 0.95, 0.95), None);
        assert_eq!(wilks_rank(59, 0.95, 0.95), Some(1));
        assert_eq!(wilks_rank(92, 0.95, 0.95), Some(1));
        assert_eq!(wilks_rank(93, 0.95, 0.95), Some(2));
        assert_eq!(wilks_rank(124, 0.95, 0.95), Some(3));
        let x: Vec<f64> = (0..59).map(|i| i as f64).collect();
        assert_eq!(wilks_bound(&x, 0.95, 0.95), Some((1, 58.0)));
    }
}
