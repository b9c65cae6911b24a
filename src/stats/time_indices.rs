//! Sensitivity over time: the indices of every node's temperature at each
//! band sample time, from accumulators fed one variant (or one Saltelli
//! block) at a time, so memory does not grow with the variant count.
//!
//! - Sobol indices (Saltelli designs): the sums the estimators of
//!   [`crate::stats::sensitivity::sobol_indices`] are made of, per (time,
//!   node, input): `sum fb (fab_j - fa)`, `sum (fab_j - fa)`,
//!   `sum (fa - fab_j)^2`, and `sum f`, `sum f^2` over the A and B runs,
//!   each value shifted by the first block's so the sums stay well
//!   conditioned. Centring on the mean `c` afterwards is exact:
//!   `sum (fb - c)(fab - fa) = sum fb (fab - fa) - c sum (fab - fa)`. First
//!   order Saltelli 2010 (Table 2 b), total Jansen 1999 (Table 2 f), as for
//!   the peaks. Their intervals come from the delete-a-group jackknife: the
//!   blocks are dealt in turn to [`GROUPS`] groups with sums of their own,
//!   each group left out once, `se^2 = (G - 1)/G sum (theta_-g - mean)^2`,
//!   and Student's t with `G - 1` degrees of freedom (no resampling, so the
//!   sums still stream). Fewer groups where the sums would pass
//!   [`GROUP_BYTES`]; below 4 groups, no intervals.
//! - Spearman and PRCC (any design): ranks need every value at once, so
//!   they are computed from the first [`RANK_ROWS`] pooled runs (all of
//!   them where there are fewer), whose band samples are kept: a fixed
//!   bound on memory, and the first runs of every design are a sample of
//!   it (a Latin hypercube's strata are shuffled, the Sobol points are
//!   balanced at powers of two). Their intervals are Fisher's z transform:
//!   `atanh(r) +/- z se`, `se^2 = 1.06/(n - 3)` for Spearman (Fieller,
//!   Hartley and Pearson 1957), `1/(n - 3 - (d - 1))` for the partial
//!   correlation given the other `d - 1` inputs.

use crate::stats::sensitivity::{pearson, prcc_ranked, ranks};
use crate::stats::{t_two_sided, z_two_sided};
use rayon::prelude::*;

/// Pooled runs whose band samples are kept for the rank measures.
pub const RANK_ROWS: usize = 4096;

/// Groups of Saltelli blocks for the jackknife intervals.
pub const GROUPS: usize = 10;

/// Most bytes of the groups' sums (fewer groups above it).
pub const GROUP_BYTES: usize = 1 << 30;

/// One group's sums (or the whole sweep's), shifted values.
#[derive(Clone, Debug)]
struct Sums {
    blocks: usize,
    sum_f: Vec<f64>,
    sum_ff: Vec<f64>,
    /// Per (time, node, input).
    s_first: Vec<f64>,
    s_diff: Vec<f64>,
    s_total: Vec<f64>,
}

impl Sums {
    fn new(tk: usize, d: usize) -> Sums {
        Sums {
            blocks: 0,
            sum_f: vec![0.0; tk],
            sum_ff: vec![0.0; tk],
            s_first: vec![0.0; tk * d],
            s_diff: vec![0.0; tk * d],
            s_total: vec![0.0; tk * d],
        }
    }

    /// The first-order and total index of (time-node `i`, input `j`) from
    /// these sums less `minus`'s (None: all of them); NaN without variance.
    fn indices(&self, minus: Option<&Sums>, i: usize, j: usize, d: usize) -> (f64, f64) {
        let sub = |a: f64, f: &dyn Fn(&Sums) -> f64| minus.map_or(a, |m| a - f(m));
        let n = (self.blocks - minus.map_or(0, |m| m.blocks)) as f64;
        if n < 2.0 {
            return (f64::NAN, f64::NAN);
        }
        let sum_f = sub(self.sum_f[i], &|m| m.sum_f[i]);
        let sum_ff = sub(self.sum_ff[i], &|m| m.sum_ff[i]);
        let m = sum_f / (2.0 * n);
        let var = (sum_ff - 2.0 * n * m * m) / (2.0 * n - 1.0);
        if !(var.is_finite() && var > 1e-12) {
            return (f64::NAN, f64::NAN);
        }
        let at = i * d + j;
        // sum (fb - m)(fab - fa) with the shifted values.
        let v = sub(self.s_first[at], &|s| s.s_first[at]) - m * sub(self.s_diff[at], &|s| s.s_diff[at]);
        (v / n / var, sub(self.s_total[at], &|s| s.s_total[at]) / (2.0 * n) / var)
    }
}

/// The accumulators of one sweep: `times x nodes` band samples, `d` inputs.
#[derive(Clone, Debug)]
pub struct TimeAccumulator {
    times: usize,
    nodes: usize,
    d: usize,
    /// The shift of each (time, node): its value in the first block's A run.
    shift: Vec<f64>,
    /// The sums of every block, and of each jackknife group.
    all: Sums,
    groups: Vec<Sums>,
    /// The kept runs' inputs (`[run][input]`) and band samples (C).
    kept_x: Vec<Vec<f64>>,
    kept_y: Vec<Vec<f32>>,
}

/// The indices of every (time, node, input); NaN where not defined (no
/// variance, no Saltelli design, too few runs).
#[derive(Clone, Debug, PartialEq)]
pub struct TimeIndices {
    pub times: usize,
    pub nodes: usize,
    pub d: usize,
    /// Indexed `(s * nodes + k) * d + j`.
    pub first: Vec<f64>,
    pub total: Vec<f64>,
    pub spearman: Vec<f64>,
    pub prcc: Vec<f64>,
    /// Each measure's interval at the confidence `finish` was given, in
    /// the same order (NaN where not defined).
    pub first_ci: Vec<(f64, f64)>,
    pub total_ci: Vec<(f64, f64)>,
    pub spearman_ci: Vec<(f64, f64)>,
    pub prcc_ci: Vec<(f64, f64)>,
    /// Jackknife groups behind the Sobol intervals (0: none).
    pub groups: usize,
    /// Runs behind the rank measures, and Saltelli blocks behind the Sobol
    /// indices.
    pub rank_rows: usize,
    pub blocks: usize,
}

impl TimeIndices {
    fn at(&self, s: usize, k: usize, j: usize) -> usize {
        (s * self.nodes + k) * self.d + j
    }

    /// (first, total, spearman, prcc) at band sample `s`, node `k`, input `j`.
    pub fn get(&self, s: usize, k: usize, j: usize) -> (f64, f64, f64, f64) {
        let i = self.at(s, k, j);
        (self.first[i], self.total[i], self.spearman[i], self.prcc[i])
    }

    /// Their intervals, in the same order.
    pub fn intervals(&self, s: usize, k: usize, j: usize) -> [(f64, f64); 4] {
        let i = self.at(s, k, j);
        [self.first_ci[i], self.total_ci[i], self.spearman_ci[i], self.prcc_ci[i]]
    }
}

impl TimeAccumulator {
    pub fn new(times: usize, nodes: usize, d: usize) -> TimeAccumulator {
        let tk = times * nodes;
        let bytes = 8 * (2 * tk + 3 * tk * d);
        let g = (GROUP_BYTES / bytes.max(1)).min(GROUPS);
        let groups = if g >= 4 { vec![Sums::new(tk, d); g] } else { Vec::new() };
        TimeAccumulator {
            times,
            nodes,
            d,
            shift: vec![0.0; tk],
            all: Sums::new(tk, d),
            groups,
            kept_x: Vec::new(),
            kept_y: Vec::new(),
        }
    }

    /// One pooled run: its inputs and band samples (`times x nodes`, C),
    /// kept for the rank measures while fewer than [`RANK_ROWS`] are.
    pub fn add_pooled(&mut self, x: &[f64], y: &[f32]) {
        debug_assert_eq!(y.len(), self.times * self.nodes);
        if self.kept_x.len() < RANK_ROWS {
            self.kept_x.push(x.to_vec());
            self.kept_y.push(y.to_vec());
        }
    }

    /// One Saltelli block: the band samples (C) of its A, B and AB_j runs.
    pub fn add_block(&mut self, fa: &[f32], fb: &[f32], fab: &[&[f32]]) {
        debug_assert_eq!(fab.len(), self.d);
        if self.all.blocks == 0 {
            self.shift = fa.iter().map(|&v| v as f64).collect();
        }
        let g = (!self.groups.is_empty()).then(|| self.all.blocks % self.groups.len());
        let d = self.d;
        let targets: Vec<&mut Sums> = match g {
            Some(g) => vec![&mut self.all, &mut self.groups[g]],
            None => vec![&mut self.all],
        };
        for sums in targets {
            sums.blocks += 1;
            for (i, &c) in self.shift.iter().enumerate() {
                let (a, b) = (fa[i] as f64 - c, fb[i] as f64 - c);
                sums.sum_f[i] += a + b;
                sums.sum_ff[i] += a * a + b * b;
                for (j, col) in fab.iter().enumerate() {
                    let ab = col[i] as f64 - c;
                    sums.s_first[i * d + j] += b * (ab - a);
                    sums.s_diff[i * d + j] += ab - a;
                    sums.s_total[i * d + j] += (a - ab) * (a - ab);
                }
            }
        }
    }

    /// The indices from what was added, with intervals at `confidence`.
    /// Long: the four measures and their intervals at every (time, node, input) from the same accumulated
    /// sums, in one loop over the cells.
    pub fn finish(&self, confidence: f64) -> TimeIndices {
        let (tk, d) = (self.times * self.nodes, self.d);
        let nan2 = (f64::NAN, f64::NAN);
        let mut first = vec![f64::NAN; tk * d];
        let mut total = vec![f64::NAN; tk * d];
        let mut first_ci = vec![nan2; tk * d];
        let mut total_ci = vec![nan2; tk * d];
        // The groups that hold blocks (fewer blocks than groups leave some
        // empty); every leave-one-out estimate needs two blocks.
        let used: Vec<&Sums> = self.groups.iter().filter(|s| s.blocks > 0).collect();
        let g = used.len();
        let jackknife = g >= 4 && used.iter().all(|s| self.all.blocks - s.blocks >= 2);
        let t = if jackknife { t_two_sided(g - 1, confidence) } else { f64::NAN };
        for i in 0..tk {
            for j in 0..d {
                let (f, tot) = self.all.indices(None, i, j, d);
                first[i * d + j] = f;
                total[i * d + j] = tot;
                if !(jackknife && f.is_finite()) {
                    continue;
                }
                let loo: Vec<(f64, f64)> = used.iter().map(|s| self.all.indices(Some(s), i, j, d)).collect();
                let se = |pick: fn(&(f64, f64)) -> f64| {
                    let mean = loo.iter().map(pick).sum::<f64>() / g as f64;
                    ((g - 1) as f64 / g as f64 * loo.iter().map(|v| (pick(v) - mean).powi(2)).sum::<f64>()).sqrt()
                };
                let (sf, st) = (se(|v| v.0), se(|v| v.1));
                first_ci[i * d + j] = (f - t * sf, f + t * sf);
                total_ci[i * d + j] = (tot - t * st, tot + t * st);
            }
        }
        let rows = self.kept_x.len();
        let enough = rows >= d + 3 && d > 0;
        let x_ranks: Vec<Vec<f64>> = if enough {
            (0..d).map(|j| ranks(&self.kept_x.iter().map(|x| x[j]).collect::<Vec<_>>())).collect()
        } else {
            Vec::new()
        };
        let rank: Vec<Vec<(f64, f64)>> = (0..tk)
            .into_par_iter()
            .map(|i| {
                if !enough {
                    return vec![(f64::NAN, f64::NAN); d];
                }
                let y: Vec<f64> = self.kept_y.iter().map(|v| v[i] as f64).collect();
                if y.iter().all(|&v| v == y[0]) {
                    return vec![(f64::NAN, f64::NAN); d];
                }
                let yr = ranks(&y);
                let partial = prcc_ranked(&x_ranks, &yr);
                (0..d).map(|j| (pearson(&x_ranks[j], &yr), partial[j])).collect()
            })
            .collect();
        let spearman: Vec<f64> = rank.iter().flat_map(|r| r.iter().map(|p| p.0)).collect();
        let prcc: Vec<f64> = rank.iter().flat_map(|r| r.iter().map(|p| p.1)).collect();
        // Fisher's z: atanh(r) is about normal with the variance below.
        let z = z_two_sided(confidence);
        let fisher = |r: f64, var: f64| {
            if r.is_finite() && var > 0.0 && var.is_finite() {
                let (c, h) = (r.clamp(-1.0, 1.0).atanh(), z * var.sqrt());
                ((c - h).tanh(), (c + h).tanh())
            } else {
                nan2
            }
        };
        let n = rows as f64;
        let spearman_ci = spearman.iter().map(|&r| fisher(r, 1.06 / (n - 3.0))).collect();
        let prcc_ci = prcc.iter().map(|&r| fisher(r, 1.0 / (n - 3.0 - (d as f64 - 1.0)))).collect();
        TimeIndices {
            times: self.times,
            nodes: self.nodes,
            d,
            first,
            total,
            spearman,
            prcc,
            first_ci,
            total_ci,
            spearman_ci,
            prcc_ci,
            groups: if jackknife { g } else { 0 },
            rank_rows: rows,
            blocks: self.all.blocks,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{Design, Method};
    use crate::stats::sensitivity::sobol_indices;

    /// The analytic case: `y(t) = cos(w t) x1 + sin(w t) x2 + 0.5 x1 x3 t`
    /// with `x ~ U(-1, 1)^3` at five times in [0, 1], `w = pi/2`: the first
    /// input drives the start, the second the end.
    struct Analytic {
        design: Design,
        ts: Vec<f64>,
    }

    const W: f64 = std::f64::consts::FRAC_PI_2;

    impl Analytic {
        fn new(n: usize, seed: u64) -> Analytic {
            Analytic {
                design: Design::new(Method::Saltelli, 3, n, seed, None),
                ts: (0..5).map(|s| s as f64 / 4.0).collect(),
            }
        }

        /// Run `i`'s band samples.
        fn band(&self, i: usize) -> Vec<f32> {
            let x: Vec<f64> = self.design.point(i).iter().map(|u| 2.0 * u - 1.0).collect();
            self.ts
                .iter()
                .map(|&t| ((W * t).cos() * x[0] + (W * t).sin() * x[1] + 0.5 * x[0] * x[2] * t) as f32)
                .collect()
        }

        /// The accumulator fed every block of `n` (A and B pooled).
        fn accumulate(&self, n: usize) -> TimeAccumulator {
            let d = 3;
            let mut acc = TimeAccumulator::new(self.ts.len(), 1, d);
            for b in 0..n {
                let runs: Vec<Vec<f32>> = (0..d + 2).map(|r| self.band(b * (d + 2) + r)).collect();
                let fab: Vec<&[f32]> = runs[2..].iter().map(|v| v.as_slice()).collect();
                acc.add_block(&runs[0], &runs[1], &fab);
                for (r, v) in runs[..2].iter().enumerate() {
                    acc.add_pooled(&self.design.point(b * (d + 2) + r), v);
                }
            }
            acc
        }

        /// The exact `(S1, S2, ST1, ST3)` at time `t` (Var U(-1, 1) = 1/3,
        /// Var x1 x3 = 1/9).
        fn exact(t: f64) -> [f64; 4] {
            let (a, b, c) = ((W * t).cos().powi(2) / 3.0, (W * t).sin().powi(2) / 3.0, 0.25 * t * t / 9.0);
            let v = a + b + c;
            [a / v, b / v, (a + c) / v, c / v]
        }

        /// Column `r` of the blocks (0: A, 1: B, 2 + j: AB_j) at time `s`.
        fn column(&self, n: usize, r: usize, s: usize) -> Vec<f64> {
            (0..n).map(|b| self.band(b * 5 + r)[s] as f64).collect()
        }
    }

    /// (input, 0 first / 1 total) of each exact index of [`Analytic::exact`].
    const EXACT_OF: [(usize, usize); 4] = [(0, 0), (1, 0), (0, 1), (2, 1)];

    #[test]
    fn time_varying_linear_model_matches_its_indices_and_the_batch_estimator() {
        let (n, d) = (4096, 3);
        let case = Analytic::new(n, 13);
        let ti = case.accumulate(n).finish(0.95);
        assert_eq!((ti.blocks, ti.rank_rows), (n, RANK_ROWS));
        for (s, &t) in case.ts.iter().enumerate() {
            for ((j, which), want) in EXACT_OF.into_iter().zip(Analytic::exact(t)) {
                let (f, tt, _, _) = ti.get(s, 0, j);
                let got = if which == 0 { f } else { tt };
                assert!((got - want).abs() < 0.03, "t {t}: input {j} ({which}) {got} vs {want}");
            }
            // The streaming sums give the batch estimator's numbers.
            let fab: Vec<Vec<f64>> = (0..d).map(|j| case.column(n, 2 + j, s)).collect();
            let batch = sobol_indices(&case.column(n, 0, s), &case.column(n, 1, s), &fab, 0, 0.95, 1);
            for j in 0..d {
                let (f, tt, _, _) = ti.get(s, 0, j);
                assert!((f - batch.first[j]).abs() < 1e-6 && (tt - batch.total[j]).abs() < 1e-6, "t {t} j {j}");
            }
        }
        // x1 drives the start, x2 the end.
        assert!(ti.get(0, 0, 0).0 > 0.9 && ti.get(4, 0, 1).0 > 0.7);
    }

    #[test]
    fn the_jackknife_intervals_cover_the_exact_indices_and_match_the_bootstrap() {
        let (n, d) = (512, 3);
        let (mut covered, mut total) = (0, 0);
        for seed in 1..=20 {
            let case = Analytic::new(n, seed);
            let ti = case.accumulate(n).finish(0.95);
            assert_eq!(ti.groups, GROUPS);
            for (s, &t) in case.ts.iter().enumerate() {
                for ((j, which), exact) in EXACT_OF.into_iter().zip(Analytic::exact(t)) {
                    let (lo, hi) = ti.intervals(s, 0, j)[which];
                    total += 1;
                    covered += usize::from(lo <= exact && exact <= hi);
                }
            }
            if seed == 1 {
                // About as wide as the batch estimator's bootstrap.
                let s = 2;
                let fab: Vec<Vec<f64>> = (0..d).map(|j| case.column(n, 2 + j, s)).collect();
                let boot = sobol_indices(&case.column(n, 0, s), &case.column(n, 1, s), &fab, 2000, 0.95, 7);
                for j in 0..d {
                    let [(flo, fhi), (lo, hi), _, _] = ti.intervals(s, 0, j);
                    let ratio = (hi - lo) / (boot.total_ci[j].1 - boot.total_ci[j].0);
                    assert!((0.5..2.0).contains(&ratio), "input {j}: jackknife / bootstrap width {ratio}");
                    let ratio = (fhi - flo) / (boot.first_ci[j].1 - boot.first_ci[j].0);
                    assert!((0.5..2.0).contains(&ratio), "input {j}: first-order width ratio {ratio}");
                }
            }
        }
        // 400 intervals at 95 %: at least 88 % of them hold the exact value.
        assert!(covered * 100 >= 88 * total, "{covered} of {total} covered");
        // Fewer blocks than groups: only the groups that hold blocks count.
        let case = Analytic::new(6, 1);
        let ti = case.accumulate(6).finish(0.95);
        assert_eq!(ti.groups, 6);
        assert!(ti.intervals(4, 0, 0)[0].0.is_finite());
        let ti = case.accumulate(3).finish(0.95);
        assert_eq!(ti.groups, 0, "3 groups are too few");
        assert!(ti.intervals(4, 0, 0)[0].0.is_nan() && ti.get(4, 0, 0).0.is_finite());
    }

    #[test]
    fn rank_measures_follow_the_driver_over_time() {
        let (n, times) = (2000, 3);
        let design = Design::new(Method::Lhs, 2, n, 3, None);
        let mut acc = TimeAccumulator::new(times, 1, 2);
        for i in 0..n {
            let x = design.point(i);
            // t0: x0 only; t1: both; t2: x1 only.
            let y = [x[0] as f32, (x[0] + x[1]) as f32, x[1] as f32];
            acc.add_pooled(&x, &y);
        }
        let ti = acc.finish(0.95);
        assert!(ti.get(0, 0, 0).2 > 0.99 && ti.get(0, 0, 1).2.abs() < 0.1);
        assert!(ti.get(2, 0, 1).2 > 0.99 && ti.get(2, 0, 0).2.abs() < 0.1);
        assert!(ti.get(1, 0, 0).3 > 0.9 && ti.get(1, 0, 1).3 > 0.9);
        // Fisher's z: atanh(r) +/- 1.96 sqrt(1.06/(n - 3)) for Spearman,
        // sqrt(1/(n - 3 - (d - 1))) for the partial correlation.
        let z = 1.959963984540054;
        let (_, _, r, pr) = ti.get(1, 0, 1);
        let [_, _, sp_ci, pr_ci] = ti.intervals(1, 0, 1);
        let fisher = |r: f64, var: f64| ((r.atanh() - z * var.sqrt()).tanh(), (r.atanh() + z * var.sqrt()).tanh());
        let (want_sp, want_pr) = (fisher(r, 1.06 / 1997.0), fisher(pr, 1.0 / 1996.0));
        assert!((sp_ci.0 - want_sp.0).abs() < 1e-12 && (sp_ci.1 - want_sp.1).abs() < 1e-12, "{sp_ci:?}");
        assert!((pr_ci.0 - want_pr.0).abs() < 1e-12 && (pr_ci.1 - want_pr.1).abs() < 1e-12, "{pr_ci:?}");
        assert!(sp_ci.0 < r && r < sp_ci.1);
        assert!(ti.first.iter().all(|v| v.is_nan()), "no Sobol indices without a Saltelli design");
    }
}
