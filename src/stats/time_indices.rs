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
//!   the peaks; no intervals.
//! - Spearman and PRCC (any design): ranks need every value at once, so
//!   they are computed from the first [`RANK_ROWS`] pooled runs (all of
//!   them where there are fewer), whose band samples are kept: a fixed
//!   bound on memory, and the first runs of every design are a sample of
//!   it (a Latin hypercube's strata are shuffled, the Sobol points are
//!   balanced at powers of two).

use crate::stats::sensitivity::{pearson, prcc_ranked, ranks};
use rayon::prelude::*;

/// Pooled runs whose band samples are kept for the rank measures.
pub const RANK_ROWS: usize = 4096;

/// The accumulators of one sweep: `times x nodes` band samples, `d` inputs.
#[derive(Clone, Debug)]
pub struct TimeAccumulator {
    times: usize,
    nodes: usize,
    d: usize,
    blocks: usize,
    /// The shift of each (time, node): its value in the first block's A run.
    shift: Vec<f64>,
    sum_f: Vec<f64>,
    sum_ff: Vec<f64>,
    /// Per (time, node, input).
    s_first: Vec<f64>,
    s_diff: Vec<f64>,
    s_total: Vec<f64>,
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
}

impl TimeAccumulator {
    pub fn new(times: usize, nodes: usize, d: usize) -> TimeAccumulator {
        let tk = times * nodes;
        TimeAccumulator {
            times,
            nodes,
            d,
            blocks: 0,
            shift: vec![0.0; tk],
            sum_f: vec![0.0; tk],
            sum_ff: vec![0.0; tk],
            s_first: vec![0.0; tk * d],
            s_diff: vec![0.0; tk * d],
            s_total: vec![0.0; tk * d],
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
        if self.blocks == 0 {
            self.shift = fa.iter().map(|&v| v as f64).collect();
        }
        self.blocks += 1;
        let d = self.d;
        for (i, &c) in self.shift.iter().enumerate() {
            let (a, b) = (fa[i] as f64 - c, fb[i] as f64 - c);
            self.sum_f[i] += a + b;
            self.sum_ff[i] += a * a + b * b;
            for (j, col) in fab.iter().enumerate() {
                let ab = col[i] as f64 - c;
                self.s_first[i * d + j] += b * (ab - a);
                self.s_diff[i * d + j] += ab - a;
                self.s_total[i * d + j] += (a - ab) * (a - ab);
            }
        }
    }

    /// The indices from what was added.
    pub fn finish(&self) -> TimeIndices {
        let (tk, d) = (self.times * self.nodes, self.d);
        let mut first = vec![f64::NAN; tk * d];
        let mut total = vec![f64::NAN; tk * d];
        let n = self.blocks as f64;
        if self.blocks >= 2 {
            for i in 0..tk {
                let m = self.sum_f[i] / (2.0 * n);
                let var = (self.sum_ff[i] - 2.0 * n * m * m) / (2.0 * n - 1.0);
                if var.is_finite() && var > 1e-12 {
                    for j in 0..d {
                        // sum (fb - m)(fab - fa) with the shifted values.
                        let v = self.s_first[i * d + j] - m * self.s_diff[i * d + j];
                        first[i * d + j] = v / n / var;
                        total[i * d + j] = self.s_total[i * d + j] / (2.0 * n) / var;
                    }
                }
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
        let spearman = rank.iter().flat_map(|r| r.iter().map(|p| p.0)).collect();
        let prcc = rank.iter().flat_map(|r| r.iter().map(|p| p.1)).collect();
        TimeIndices {
            times: self.times,
            nodes: self.nodes,
            d,
            first,
            total,
            spearman,
            prcc,
            rank_rows: rows,
            blocks: self.blocks,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{Design, Method};
    use crate::stats::sensitivity::sobol_indices;

    /// `y(t) = cos(w t) x1 + sin(w t) x2` (and `0.5 x1 x3 t/T` growing in),
    /// `x ~ U(-1, 1)^3`: `S_1(t) = cos^2 / (1 + ...)` moves from x1 to x2.
    #[test]
    fn time_varying_linear_model_matches_its_indices_and_the_batch_estimator() {
        let (n, d, times) = (4096, 3, 5);
        let design = Design::new(Method::Saltelli, d, n, 13, None);
        let ts: Vec<f64> = (0..times).map(|s| s as f64 / (times - 1) as f64).collect();
        let w = std::f64::consts::FRAC_PI_2;
        let y = |x: &[f64], t: f64| (w * t).cos() * x[0] + (w * t).sin() * x[1] + 0.5 * x[0] * x[2] * t;
        let band = |i: usize| -> Vec<f32> {
            let x: Vec<f64> = design.point(i).iter().map(|u| 2.0 * u - 1.0).collect();
            ts.iter().map(|&t| y(&x, t) as f32).collect()
        };
        let mut acc = TimeAccumulator::new(times, 1, d);
        for b in 0..n {
            let runs: Vec<Vec<f32>> = (0..d + 2).map(|r| band(b * (d + 2) + r)).collect();
            let fab: Vec<&[f32]> = runs[2..].iter().map(|v| v.as_slice()).collect();
            acc.add_block(&runs[0], &runs[1], &fab);
            for r in &runs[..2] {
                acc.add_pooled(&[0.0; 3], r);
            }
        }
        let ti = acc.finish();
        assert_eq!((ti.blocks, ti.rank_rows), (n, RANK_ROWS));
        for (s, &t) in ts.iter().enumerate() {
            // Var of U(-1,1) is 1/3; of x1 x3 it is 1/9.
            let (a, b, c) = ((w * t).cos().powi(2) / 3.0, (w * t).sin().powi(2) / 3.0, 0.25 * t * t / 9.0);
            let v = a + b + c;
            let (s1, s2, st1, st3) = (a / v, b / v, (a + c) / v, c / v);
            let (f1, t1, _, _) = ti.get(s, 0, 0);
            let (f2, _, _, _) = ti.get(s, 0, 1);
            let (_, t3, _, _) = ti.get(s, 0, 2);
            for (got, want, what) in [(f1, s1, "S1"), (f2, s2, "S2"), (t1, st1, "ST1"), (t3, st3, "ST3")] {
                assert!((got - want).abs() < 0.03, "t {t}: {what} {got} vs {want}");
            }
            // The streaming sums give the batch estimator's numbers.
            let col = |r: usize| (0..n).map(|b| band(b * (d + 2) + r)[s] as f64).collect::<Vec<_>>();
            let fab: Vec<Vec<f64>> = (0..d).map(|j| col(2 + j)).collect();
            let batch = sobol_indices(&col(0), &col(1), &fab, 0, 0.95, 1);
            for j in 0..d {
                let (f, tt, _, _) = ti.get(s, 0, j);
                assert!((f - batch.first[j]).abs() < 1e-6 && (tt - batch.total[j]).abs() < 1e-6, "t {t} j {j}");
            }
        }
        // x1 drives the start, x2 the end.
        assert!(ti.get(0, 0, 0).0 > 0.9 && ti.get(times - 1, 0, 1).0 > 0.7);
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
        let ti = acc.finish();
        assert!(ti.get(0, 0, 0).2 > 0.99 && ti.get(0, 0, 1).2.abs() < 0.1);
        assert!(ti.get(2, 0, 1).2 > 0.99 && ti.get(2, 0, 0).2.abs() < 0.1);
        assert!(ti.get(1, 0, 0).3 > 0.9 && ti.get(1, 0, 1).3 > 0.9);
        assert!(ti.first.iter().all(|v| v.is_nan()), "no Sobol indices without a Saltelli design");
    }
}
