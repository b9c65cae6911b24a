//! Uncertain parameters and the designs that sample them.
//!
//! Variant `i`'s point in the unit hypercube depends only on the seed, the
//! design, the sample count and `i`: plain Monte Carlo hashes (seed, i,
//! dimension) with a counter-based generator; Latin hypercube uses one
//! seeded permutation per dimension; the Sobol designs use Owen-scrambled
//! Sobol points (Burley 2020, `sobol_burley`), indexed by `i`. So any thread
//! count and any shard split give the same variants.
//!
//! Rank correlation is imposed on Latin hypercubes by reordering their
//! strata (Iman and Conover 1982, `iman_conover`), so every marginal keeps
//! one point per stratum; on the other designs with a Gaussian copula:
//! normal scores `z = Phi^-1(u)` are mixed by the Cholesky factor of the
//! normal correlation matrix `R_ij = 2 sin(pi rho_s / 6)` (the Pearson
//! correlation of a bivariate normal whose Spearman correlation is
//! `rho_s`), then mapped back with `Phi` and the marginal inverse CDFs.

use rayon::prelude::*;
use statrs::distribution::{ContinuousCDF, Normal};

/// A marginal distribution of one uncertain parameter (in file units).
/// Serialised as the sweep file writes it: `dist` names the kind, the
/// other keys are its parameters (a `relative` range is stored resolved,
/// as the `uniform` it stands for).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "dist", rename_all = "lowercase", deny_unknown_fields)]
pub enum Dist {
    Uniform {
        min: f64,
        max: f64,
    },
    Normal {
        mean: f64,
        std: f64,
    },
    TruncNormal {
        mean: f64,
        std: f64,
        min: f64,
        max: f64,
    },
    /// `ln X ~ N(ln median, sigma^2)`.
    LogNormal {
        median: f64,
        sigma: f64,
    },
    Triangular {
        min: f64,
        mode: f64,
        max: f64,
    },
}

fn std_normal() -> Normal {
    Normal::new(0.0, 1.0).expect("a standard normal")
}

impl Dist {
    /// The distribution in the short notation of a report:
    /// `U(min, max)`, `N(mean, std)`, `TN(mean, std; min, max)`,
    /// `LN(median, sigma)` (of ln X), `Tri(min, mode, max)`.
    pub fn short(&self) -> String {
        match *self {
            Dist::Uniform { min, max } => format!("U({min}, {max})"),
            Dist::Normal { mean, std } => format!("N({mean}, {std})"),
            Dist::TruncNormal { mean, std, min, max } => format!("TN({mean}, {std}; {min}, {max})"),
            Dist::LogNormal { median, sigma } => format!("LN({median}, {sigma})"),
            Dist::Triangular { min, mode, max } => format!("Tri({min}, {mode}, {max})"),
        }
    }

    /// The inverse CDF at `u` in (0, 1).
    pub fn quantile(&self, u: f64) -> f64 {
        let n = std_normal();
        match *self {
            Dist::Uniform { min, max } => min + (max - min) * u,
            Dist::Normal { mean, std } => mean + std * n.inverse_cdf(u),
            Dist::TruncNormal { mean, std, min, max } => {
                let a = n.cdf((min - mean) / std);
                let b = n.cdf((max - mean) / std);
                let x = mean + std * n.inverse_cdf(a + u * (b - a));
                x.clamp(min, max)
            }
            Dist::LogNormal { median, sigma } => median * (sigma * n.inverse_cdf(u)).exp(),
            Dist::Triangular { min, mode, max } => {
                let fc = (mode - min) / (max - min);
                if u < fc {
                    min + ((max - min) * (mode - min) * u).sqrt()
                } else {
                    max - ((max - min) * (max - mode) * (1.0 - u)).sqrt()
                }
            }
        }
    }

    /// The closed support of the distribution.
    pub fn support(&self) -> (f64, f64) {
        match *self {
            Dist::Uniform { min, max } | Dist::TruncNormal { min, max, .. } | Dist::Triangular { min, max, .. } => {
                (min, max)
            }
            Dist::Normal { .. } => (f64::NEG_INFINITY, f64::INFINITY),
            Dist::LogNormal { .. } => (0.0, f64::INFINITY),
        }
    }

    /// Whether the distribution is bounded by construction (draws cannot
    /// leave its support whatever the sample count).
    pub fn is_bounded(&self) -> bool {
        let (a, b) = self.support();
        a.is_finite() && b.is_finite()
    }

    /// The mean, for documentation and tests.
    pub fn mean(&self) -> f64 {
        match *self {
            Dist::Uniform { min, max } => 0.5 * (min + max),
            Dist::Normal { mean, .. } => mean,
            Dist::TruncNormal { mean, std, min, max } => {
                let n = std_normal();
                let (a, b) = ((min - mean) / std, (max - mean) / std);
                let z = n.cdf(b) - n.cdf(a);
                let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
                mean + std * (pdf(a) - pdf(b)) / z
            }
            Dist::LogNormal { median, sigma } => median * (0.5 * sigma * sigma).exp(),
            Dist::Triangular { min, mode, max } => (min + mode + max) / 3.0,
        }
    }
}

/// One uncertain parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct Uncertain {
    /// The parameter's name, and its index in the network's table.
    pub key: String,
    pub index: usize,
    pub dist: Dist,
}

/// The sampling method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Plain Monte Carlo with counter-based random numbers.
    Mc,
    /// Latin hypercube: every dimension stratified into N equal bins.
    Lhs,
    /// Owen-scrambled Sobol sequence.
    Sobol,
    /// Saltelli's design for Sobol indices: per base point the matrices A,
    /// B and the d matrices AB_j (A with column j from B), N(d+2) runs.
    Saltelli,
}

impl Method {
    pub const NAMES: [&'static str; 4] = ["mc", "lhs", "sobol", "saltelli"];

    pub fn parse(s: &str) -> Option<Method> {
        match s {
            "mc" => Some(Method::Mc),
            "lhs" => Some(Method::Lhs),
            "sobol" => Some(Method::Sobol),
            "saltelli" => Some(Method::Saltelli),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        Method::NAMES[self as usize]
    }
}

/// SplitMix64's finaliser: a bijective 64-bit mixer.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A counter-based uniform in (0, 1) for (seed, stream, index).
pub fn counter_uniform(seed: u64, stream: u64, index: u64) -> f64 {
    let h = mix64(mix64(mix64(seed ^ 0x9e37_79b9_7f4a_7c15).wrapping_add(stream)).wrapping_add(index));
    ((h >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

/// The sample design: method, dimensions, count, seed, and the LHS
/// permutations (the one part that is not a pure function of the index).
#[derive(Clone, Debug)]
pub struct Design {
    pub method: Method,
    /// Number of uncertain parameters.
    pub dims: usize,
    /// Base sample count N (for Saltelli, runs are N(d+2)).
    pub base: usize,
    pub seed: u64,
    lhs_perm: Vec<Vec<u32>>,
    /// The rank correlation where a copula imposes it (independent where
    /// the inputs are, and on a Latin hypercube, which reorders instead).
    copula: Copula,
}

/// Largest Sobol dimension the scrambled sequence provides.
pub const SOBOL_MAX_DIMS: usize = sobol_burley::NUM_DIMENSIONS as usize;

impl Design {
    /// A design; `rank_corr` is a full d x d Spearman matrix or None. The
    /// matrix must be positive definite (checked by the sweep parser).
    pub fn new(method: Method, dims: usize, base: usize, seed: u64, rank_corr: Option<&[Vec<f64>]>) -> Design {
        let shuffle = |stream: u64| {
            // Fisher-Yates with counter-based draws: deterministic in (seed, stream, N).
            let mut p: Vec<u32> = (0..base as u32).collect();
            for i in (1..base).rev() {
                let r = (counter_uniform(seed, stream, i as u64) * (i + 1) as f64) as usize;
                p.swap(i, r.min(i));
            }
            p
        };
        // Each dimension's permutation (and below, each column's order) on
        // its own thread: each comes from its own stream, so the design is
        // the same on any number of threads.
        let mut lhs_perm: Vec<Vec<u32>> = if method == Method::Lhs {
            (0..dims).into_par_iter().map(|j| shuffle(1000 + j as u64)).collect()
        } else {
            Vec::new()
        };
        let mut copula = Copula::of_ranks(dims, rank_corr);
        if method == Method::Lhs {
            if let Some(target) = copula.factor() {
                // A copula would move the points out of their strata: the
                // rank correlation is induced by reordering instead.
                if let Some(p) = iman_conover(base, dims, target, &|j| shuffle(3000 + j as u64)) {
                    lhs_perm = p;
                }
                copula = Copula::of_ranks(dims, None);
            }
        }
        Design { method, dims, base, seed, lhs_perm, copula }
    }

    /// Total number of runs.
    pub fn runs(&self) -> usize {
        match self.method {
            Method::Saltelli => SaltelliBlock { d: self.dims }.runs(self.base as u64) as usize,
            _ => self.base,
        }
    }

    /// The unit-hypercube point of run `i` (before the copula).
    fn unit_point(&self, i: usize) -> Vec<f64> {
        let d = self.dims;
        let seed32 = (mix64(self.seed) & 0xffff_ffff) as u32;
        let sobol = |index: usize, dim: usize| -> f64 {
            let u = sobol_burley::sample(index as u32, dim as u32, seed32) as f64;
            // Centre in the f32 cell: never exactly 0 or 1.
            ((u * 16_777_216.0).floor() + 0.5) / 16_777_216.0
        };
        match self.method {
            Method::Mc => (0..d).map(|j| counter_uniform(self.seed, j as u64, i as u64)).collect(),
            Method::Lhs => (0..d)
                .map(|j| {
                    let jitter = counter_uniform(self.seed, 2000 + j as u64, i as u64);
                    (self.lhs_perm[j][i] as f64 + jitter) / self.base as f64
                })
                .collect(),
            Method::Sobol => (0..d).map(|j| sobol(i, j)).collect(),
            Method::Saltelli => {
                let (b, role) = SaltelliBlock { d }.of(i);
                let a = || (0..d).map(|j| sobol(b, j)).collect::<Vec<f64>>();
                match role {
                    SaltelliRun::A => a(),
                    SaltelliRun::B => (0..d).map(|j| sobol(b, d + j)).collect(),
                    SaltelliRun::Ab(j) => {
                        let mut ab = a();
                        ab[j] = sobol(b, d + j);
                        ab
                    }
                }
            }
        }
    }

    /// The point of run `i` in (0, 1)^d with the rank correlation applied.
    pub fn point(&self, i: usize) -> Vec<f64> {
        self.copula.unit_point(self.unit_point(i))
    }
}

/// The block of a Saltelli design: for each base sample, `d + 2` runs in
/// this order: `A`, `B`, then `AB_j` (A with column j from B) for each of
/// the `d` inputs. The one place that knows the layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SaltelliBlock {
    pub d: usize,
}

/// A run's place in its Saltelli block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SaltelliRun {
    A,
    B,
    /// `AB_j`: A with column `j` from B.
    Ab(usize),
}

impl SaltelliBlock {
    /// Runs per base sample.
    pub fn runs_per_base(self) -> usize {
        self.d + 2
    }

    /// Runs of `base` base samples.
    pub fn runs(self, base: u64) -> u64 {
        base * self.runs_per_base() as u64
    }

    /// Run `i`'s base sample and its place in the block.
    pub fn of(self, i: usize) -> (usize, SaltelliRun) {
        let (b, r) = (i / self.runs_per_base(), i % self.runs_per_base());
        let role = match r {
            0 => SaltelliRun::A,
            1 => SaltelliRun::B,
            k => SaltelliRun::Ab(k - 2),
        };
        (b, role)
    }

    /// Whether run `i` is an independent draw (an `A` or a `B` run).
    pub fn is_independent(self, i: usize) -> bool {
        !matches!(self.of(i).1, SaltelliRun::Ab(_))
    }
}

/// The Gaussian copula of the uncertain inputs: the normal-score
/// correlation `R` and its lower Cholesky factor `L`, so that `z = L g` is
/// normal with correlation `R` for `g` standard normal, and `Phi(z)` the
/// unit point whose quantiles are the inputs. Independent inputs have no
/// factor (`z = g`). The one place the sweep's design, the rare-event
/// methods and the Shapley permutations map a point through the input
/// model.
#[derive(Clone, Debug)]
pub struct Copula {
    r: Vec<Vec<f64>>,
    l: Option<Vec<Vec<f64>>>,
}

impl Copula {
    /// The copula of `dims` inputs with the Spearman matrix `rank_corr`
    /// (independent with none); the matrix was checked positive definite
    /// by the parser.
    pub fn of_ranks(dims: usize, rank_corr: Option<&[Vec<f64>]>) -> Copula {
        match rank_corr {
            None => Copula { r: identity(dims), l: None },
            Some(rank) => {
                let r = normal_correlation(rank);
                let l = cholesky(&r).expect("checked positive definite by the parser");
                Copula { r, l: Some(l) }
            }
        }
    }

    /// The copula of the normal correlation `r` itself, or `None` where `r`
    /// is not positive definite.
    pub fn of_normal(r: Vec<Vec<f64>>) -> Option<Copula> {
        let l = cholesky(&r)?;
        Some(Copula { r, l: Some(l) })
    }

    /// `R`, the normal-score correlation (the identity when independent).
    pub fn normal_correlation(&self) -> &[Vec<f64>] {
        &self.r
    }

    /// `L`, where the inputs are correlated.
    pub fn factor(&self) -> Option<&[Vec<f64>]> {
        self.l.as_deref()
    }

    /// `z = L g`: the correlated normal point of the standard normal `g`.
    pub fn correlate(&self, g: &[f64]) -> Vec<f64> {
        match &self.l {
            None => g.to_vec(),
            Some(l) => (0..g.len()).map(|r| (0..=r).map(|c| l[r][c] * g[c]).sum()).collect(),
        }
    }

    /// `Phi(z)`, kept inside (0, 1) so that every quantile is finite.
    pub fn unit_of_normal(z: &[f64]) -> Vec<f64> {
        let n = std_normal();
        z.iter().map(|&x| n.cdf(x).clamp(1e-16, 1.0 - 1e-16)).collect()
    }

    /// `Phi(L Phi^-1(u))`: the independent unit point `u` given the rank
    /// correlation (unchanged when independent).
    pub fn unit_point(&self, u: Vec<f64>) -> Vec<f64> {
        if self.l.is_none() {
            return u;
        }
        let n = std_normal();
        let g: Vec<f64> = u.iter().map(|&x| n.inverse_cdf(x)).collect();
        Copula::unit_of_normal(&self.correlate(&g))
    }
}

fn identity(d: usize) -> Vec<Vec<f64>> {
    (0..d).map(|i| (0..d).map(|k| if i == k { 1.0 } else { 0.0 }).collect()).collect()
}

/// The uncertain inputs' values (file units) at the unit point `u`, one
/// per input: each distribution's quantile.
pub fn values_at(uncertain: &[Uncertain], u: &[f64]) -> Vec<f64> {
    uncertain.iter().zip(u).map(|(unc, &x)| unc.dist.quantile(x)).collect()
}

/// Iman and Conover (1982): the order of each Latin-hypercube column that
/// gives the columns the rank correlation whose normal-score correlation
/// has the lower Cholesky factor `target`, every column keeping one point
/// per stratum. Van der Waerden scores `Phi^-1(i / (N + 1))` in an
/// independent random order per column (`order(j)`) are mixed to the
/// target correlation (`T = S F^-T P^T`, with `F` the Cholesky factor of
/// their own sample correlation, so it is matched exactly), and each
/// column's strata are assigned in the ranks of its mixed scores. `None`
/// when the scores' sample correlation is singular (fewer runs than
/// inputs), where no reordering can impose a correlation.
fn iman_conover(
    n: usize,
    d: usize,
    target: &[Vec<f64>],
    order: &(dyn Fn(usize) -> Vec<u32> + Sync),
) -> Option<Vec<Vec<u32>>> {
    let norm = std_normal();
    let scores: Vec<f64> = (1..=n).into_par_iter().map(|i| norm.inverse_cdf(i as f64 / (n + 1) as f64)).collect();
    let s: Vec<Vec<f64>> =
        (0..d).into_par_iter().map(|j| order(j).iter().map(|&r| scores[r as usize]).collect()).collect();
    // Their sample correlation (the scores have mean zero and one variance).
    let var: f64 = scores.iter().map(|v| v * v).sum();
    let mut e = vec![vec![0.0; d]; d];
    for a in 0..d {
        for b in 0..=a {
            let c = s[a].iter().zip(&s[b]).map(|(x, y)| x * y).sum::<f64>() / var;
            e[a][b] = c;
            e[b][a] = c;
        }
    }
    let f = cholesky(&e)?;
    // M = P F^-1 (lower triangular), applied to each run's score vector.
    let mut finv = vec![vec![0.0; d]; d];
    for c in 0..d {
        for r in 0..d {
            let mut v = if r == c { 1.0 } else { 0.0 };
            for k in 0..r {
                v -= f[r][k] * finv[k][c];
            }
            finv[r][c] = v / f[r][r];
        }
    }
    let mut m = vec![vec![0.0; d]; d];
    for r in 0..d {
        for c in 0..d {
            m[r][c] = (0..d).map(|k| target[r][k] * finv[k][c]).sum();
        }
    }
    (0..d)
        .into_par_iter()
        .map(|j| {
            // Each run's mixed score as a key in `f64::total_cmp`'s order,
            // beside its index: the pairs are distinct, so an unstable sort
            // of them gives the one order of (score, index) that a stable
            // sort of the indices by score gives, and sorting the pairs in
            // place is cheaper than sorting indices by scores read from
            // elsewhere (that sort was half the design's time at 1e6 runs).
            let mut keyed: Vec<(u64, u32)> = (0..n)
                .map(|i| {
                    let t: f64 = (0..d).map(|c| m[j][c] * s[c][i]).sum();
                    (total_order_key(t), i as u32)
                })
                .collect();
            keyed.sort_unstable();
            let mut stratum = vec![0u32; n];
            for (rank, &(_, i)) in keyed.iter().enumerate() {
                stratum[i as usize] = rank as u32;
            }
            Some(stratum)
        })
        .collect()
}

/// `x` as an unsigned integer whose order is [`f64::total_cmp`]'s: the
/// map of the bits that it makes, with the sign bit flipped so that the
/// order of the signed result is the order of the unsigned one.
fn total_order_key(x: f64) -> u64 {
    let b = x.to_bits() as i64;
    (b ^ (((b >> 63) as u64) >> 1) as i64) as u64 ^ (1 << 63)
}

/// Pearson correlation of normal scores giving Spearman correlation
/// `rho_s`: `2 sin(pi rho_s / 6)` (Pearson 1907; Kruskal 1958).
pub fn normal_correlation(rank: &[Vec<f64>]) -> Vec<Vec<f64>> {
    rank.iter().map(|row| row.iter().map(|&r| 2.0 * (std::f64::consts::PI * r / 6.0).sin()).collect()).collect()
}

/// Lower Cholesky factor, or None if the matrix is not positive definite.
pub fn cholesky(a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                let d = a[i][i] - s;
                if d <= 1e-12 {
                    return None;
                }
                l[i][j] = d.sqrt();
            } else {
                l[i][j] = (a[i][j] - s) / l[j][j];
            }
        }
    }
    Some(l)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn total_order_keys_sort_as_total_cmp_does() {
        // Signed zeros, subnormals, infinities and NaNs of both signs
        // among ordinary values: the keys' order must be total_cmp's
        // exactly, or the Iman-Conover ranks (and every correlated design)
        // would change.
        let mut xs = vec![0.0, -0.0, 1.0, -1.0, 5e-324, -5e-324, f64::MAX, f64::MIN, 1e-300, -1e-300];
        xs.extend([f64::INFINITY, f64::NEG_INFINITY, f64::NAN, -f64::NAN, 0.5, -0.25, 3.0, 2.0, -2.0]);
        for a in &xs {
            for b in &xs {
                assert_eq!(total_order_key(*a).cmp(&total_order_key(*b)), a.total_cmp(b), "{a} against {b}");
            }
        }
    }

    #[test]
    fn a_design_is_the_same_on_one_thread_and_on_many() {
        // The permutations and the Iman-Conover reordering run a dimension
        // per thread; each from its own stream, so the points must not
        // depend on the pool.
        let corr = vec![vec![1.0, 0.5, 0.0], vec![0.5, 1.0, -0.3], vec![0.0, -0.3, 1.0]];
        let make = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let d = Design::new(Method::Lhs, 3, 5000, 7, Some(&corr));
                (0..d.runs()).step_by(7).map(|i| d.point(i)).collect::<Vec<_>>()
            })
        };
        let one = make(1);
        assert_eq!(one, make(4));
        // And the correlation is there: the first two columns' ranks agree more often than not.
        let concordant = one.windows(2).filter(|w| (w[1][0] - w[0][0]) * (w[1][1] - w[0][1]) > 0.0).count();
        assert!(concordant * 2 > one.len(), "{concordant} of {}", one.len());
    }

    #[test]
    fn a_distribution_reads_in_the_report_notation() {
        assert_eq!(Dist::Uniform { min: 700.0, max: 1300.0 }.short(), "U(700, 1300)");
        assert_eq!(
            Dist::TruncNormal { mean: 0.92, std: 0.015, min: 0.86, max: 0.97 }.short(),
            "TN(0.92, 0.015; 0.86, 0.97)"
        );
        assert_eq!(Dist::Normal { mean: 20.0, std: 3.0 }.short(), "N(20, 3)");
        assert_eq!(Dist::LogNormal { median: 0.0006, sigma: 0.1 }.short(), "LN(0.0006, 0.1)");
        assert_eq!(Dist::Triangular { min: 35.0, mode: 40.0, max: 45.0 }.short(), "Tri(35, 40, 45)");
    }

    #[test]
    fn counter_uniforms_are_in_the_open_interval_and_spread() {
        let n = 100_000;
        let mean: f64 = (0..n).map(|i| counter_uniform(7, 0, i)).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.005);
        assert!((0..n).all(|i| {
            let u = counter_uniform(7, 3, i);
            u > 0.0 && u < 1.0
        }));
    }

    #[test]
    fn lhs_puts_one_point_in_every_stratum() {
        let n = 500;
        let d = Design::new(Method::Lhs, 3, n, 11, None);
        for j in 0..3 {
            let mut seen = vec![false; n];
            for i in 0..n {
                let u = d.point(i)[j];
                let s = (u * n as f64) as usize;
                assert!(!seen[s], "stratum {s} of dimension {j} hit twice");
                seen[s] = true;
            }
        }
    }

    #[test]
    fn sobol_points_stratify_dyadic_intervals() {
        // A (0, m, d)-net property: the first 2^m points of a scrambled
        // Sobol sequence put exactly 2^(m-k) points in each interval of
        // length 2^-k of any one dimension.
        let d = Design::new(Method::Sobol, 4, 1024, 5, None);
        let pts: Vec<Vec<f64>> = (0..1024).map(|i| d.point(i)).collect();
        for j in 0..4 {
            for k in [1, 4, 10] {
                let bins = 1usize << k;
                let mut count = vec![0; bins];
                for p in &pts {
                    count[(p[j] * bins as f64) as usize] += 1;
                }
                assert!(count.iter().all(|&c| c == 1024 / bins), "dim {j}, 2^{k} bins: {count:?}");
            }
        }
    }

    #[test]
    fn saltelli_blocks_share_columns() {
        let d = Design::new(Method::Saltelli, 3, 8, 1, None);
        assert_eq!(d.runs(), 40);
        let a = d.point(5 * 5);
        let b = d.point(5 * 5 + 1);
        for j in 0..3 {
            let ab = d.point(5 * 5 + 2 + j);
            for c in 0..3 {
                assert_eq!(ab[c], if c == j { b[c] } else { a[c] });
            }
        }
    }

    #[test]
    fn quantiles_match_known_values() {
        let n = Dist::Normal { mean: 10.0, std: 2.0 };
        assert!((n.quantile(0.975) - (10.0 + 2.0 * 1.959964)).abs() < 1e-5);
        let t = Dist::Triangular { min: 0.0, mode: 1.0, max: 2.0 };
        assert!((t.quantile(0.5) - 1.0).abs() < 1e-12);
        let l = Dist::LogNormal { median: 3.0, sigma: 0.5 };
        assert!((l.quantile(0.5) - 3.0).abs() < 1e-12);
        let tn = Dist::TruncNormal { mean: 0.0, std: 1.0, min: -1.0, max: 1.0 };
        assert!(tn.quantile(1e-9) >= -1.0 && tn.quantile(1.0 - 1e-9) <= 1.0);
        assert!(tn.quantile(0.5).abs() < 1e-9);
    }

    #[test]
    fn correlated_lhs_keeps_every_stratum_and_the_rank_correlation() {
        let n = 10_000;
        let r = vec![vec![1.0, 0.5, -0.3], vec![0.5, 1.0, 0.0], vec![-0.3, 0.0, 1.0]];
        let d = Design::new(Method::Lhs, 3, n, 2026, Some(&r));
        let pts: Vec<Vec<f64>> = (0..n).map(|i| d.point(i)).collect();
        for j in 0..3 {
            let mut seen = vec![false; n];
            for p in &pts {
                let s = (p[j] * n as f64) as usize;
                assert!(!seen[s], "stratum {s} of dimension {j} hit twice");
                seen[s] = true;
            }
        }
        let col = |j: usize| pts.iter().map(|p| p[j]).collect::<Vec<_>>();
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let rho = crate::stats::sensitivity::spearman(&col(a), &col(b));
            assert!((rho - r[a][b]).abs() < 0.02, "({a}, {b}): spearman {rho}, declared {}", r[a][b]);
        }
        // Too few runs to hold a correlation: still a Latin hypercube.
        let small = Design::new(Method::Lhs, 3, 2, 1, Some(&r));
        let mut s0: Vec<usize> = (0..2).map(|i| (small.point(i)[0] * 2.0) as usize).collect();
        s0.sort();
        assert_eq!(s0, [0, 1]);
    }

    #[test]
    fn copula_imposes_the_rank_correlation() {
        let r = vec![vec![1.0, 0.7], vec![0.7, 1.0]];
        let d = Design::new(Method::Mc, 2, 20_000, 3, Some(&r));
        let pts: Vec<Vec<f64>> = (0..20_000).map(|i| d.point(i)).collect();
        let x: Vec<f64> = pts.iter().map(|p| p[0]).collect();
        let y: Vec<f64> = pts.iter().map(|p| p[1]).collect();
        let rho = crate::stats::sensitivity::spearman(&x, &y);
        assert!((rho - 0.7).abs() < 0.02, "spearman {rho}");
    }
}
