//! Subset simulation (Au and Beck 2001) with conditional-sampling chains, and its repeated form.

use super::*;
use crate::stats::{clopper_pearson, z_two_sided};

/// Correlation of a conditional-sampling step, `rho = 0.8` (Papaioannou et
/// al. 2015 find acceptance rates near their optimum 0.4-0.5 around it).
pub const CS_RHO: f64 = 0.8;

/// Au and Beck (2001), Eq. 29: the correlation factor
/// `gamma = 2 sum_{k>=1} (pairs(k) / N) rho(k)` of the indicators `ind`
/// along the chains (`chains` gives each chain's samples in order), with
/// `rho(k) = R(k) / R(0)`, `R(k) = mean over lag-k pairs of I I' - p^2`.
/// For `Nc` chains of length `Ns` the weight `pairs(k) / N` is their
/// `1 - k Nc / N`. 0 for independent samples (chains of one).
pub fn chain_gamma(ind: &[bool], chains: &[std::ops::Range<usize>]) -> f64 {
    let n = ind.len();
    if n == 0 {
        return 0.0;
    }
    let p = ind.iter().filter(|&&b| b).count() as f64 / n as f64;
    let r0 = p * (1.0 - p);
    if r0 <= 0.0 {
        return 0.0;
    }
    let longest = chains.iter().map(|c| c.len()).max().unwrap_or(0);
    let mut gamma = 0.0;
    for k in 1..longest {
        let (mut sum, mut pairs) = (0.0, 0usize);
        for c in chains {
            for l in c.start..c.end.saturating_sub(k) {
                pairs += 1;
                if ind[l] && ind[l + k] {
                    sum += 1.0;
                }
            }
        }
        if pairs == 0 {
            break;
        }
        let rk = sum / pairs as f64 - p * p;
        gamma += 2.0 * (pairs as f64 / n as f64) * rk / r0;
    }
    gamma.max(0.0)
}

/// Subset simulation (Au and Beck 2001). Level 0 is plain Monte Carlo of
/// `N = samples` points; while fewer than `Nc = round(p0 N)` of a level
/// exceed the limit, the next threshold is the midpoint between its `Nc`-th
/// and `(Nc + 1)`-th largest responses (conditional probability
/// `Nc / N = p0`) and the `Nc` points above it seed `Nc` Markov chains that
/// fill the next level by conditional sampling (Papaioannou et al. 2015):
/// the candidate `v = rho u + sqrt(1 - rho^2) z`, `z ~ N(0, I)`, leaves the
/// standard normal invariant, and it replaces the chain's state only if its
/// response exceeds the threshold (one batch over all chains per step).
/// (Au and Beck's modified Metropolis, coordinate by coordinate, was tried
/// first: on the linear test problem its estimates at `P = 1e-6` had a long
/// upper tail, up to 9x the exact value in 100 seeds, and a scatter twice
/// its reported coefficient of variation; conditional sampling matched.)
/// The last level's share above the limit closes the product
/// `P = p0^m P_m`.
///
/// Coefficient of variation: `delta^2 = sum_j (1 - P_j) / (P_j N) (1 +
/// gamma_j)` (Au and Beck 2001, Eq. 28-30; level 0 has `gamma = 0`), which
/// leaves out the correlation between levels (their estimates are
/// positively correlated, so it is a lower bound; Au and Beck report it
/// close in their examples). The interval is lognormal with that
/// coefficient, and the Clopper-Pearson interval when the limit is reached
/// at level 0 (then the estimate is plain Monte Carlo).
/// Long: the levels of Au and Beck's algorithm share the chain states, the run counter and the estimate; one
/// loop per level reads as the paper does.
pub fn subset<F, E>(s: &Settings, eval: &mut F) -> Result<SubsetResult, E>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    let d = s.dims;
    let n = s.samples;
    let nc = s.chains();
    let mut ev = Counter { eval, runs: 0 };
    let level_stream = |level: usize| STREAM_SUBSET + 16 * level as u64;
    let mut pts: Vec<Point> =
        (0..n).map(|i| (0..d).map(|k| gauss(s.seed, level_stream(0), (i * d + k) as u64)).collect()).collect();
    let mut ys = ev.call(&pts)?;
    let mut chains: Vec<std::ops::Range<usize>> = (0..n).map(|i| i..i + 1).collect();
    let mut levels: Vec<Level> = Vec::new();
    let mut prob = 1.0;
    let mut cov2 = 0.0;
    let done = |ys: &[f64]| ys.iter().filter(|&&y| y > s.limit).count();
    for level in 0.. {
        let nf = done(&ys);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| ys[b].total_cmp(&ys[a]).then(a.cmp(&b)));
        let close =
            |status: Status, levels: Vec<Level>, prob: f64, cov2: f64, runs: u64, pts: Vec<Point>, ys: Vec<f64>| {
                let (p, cov, ci) = match status {
                    Status::Ok => (prob, cov2.sqrt(), {
                        if levels.len() == 1 {
                            clopper_pearson(nf as u64, n as u64, s.confidence)
                        } else {
                            lognormal_ci(prob, cov2.sqrt(), z_two_sided(s.confidence))
                        }
                    }),
                    // Not reached: P(Y > limit) <= P(Y > last threshold).
                    _ => (f64::NAN, f64::NAN, (0.0, levels.last().map_or(1.0, |l| l.probability))),
                };
                SubsetResult {
                    estimate: Estimate {
                        method: RareMethod::Subset,
                        probability: p,
                        cov,
                        ci,
                        runs,
                        beta: beta_of(p),
                        status,
                    },
                    levels,
                    points: pts,
                    values: ys,
                }
            };
        // The level's indicator for the next threshold (or the limit). A
        // chain whose candidates are refused repeats its point, so values
        // tie: the threshold is the midpoint of the nearest two distinct
        // values at or below the `Nc`-th largest (or, failing that, above
        // it), and `pj` the share strictly above it. Only when every value
        // of the level is the same does the response stop rising.
        let cut = (nc..n)
            .find(|&m| ys[order[m - 1]] > ys[order[m]])
            .or_else(|| (1..nc).rev().find(|&m| ys[order[m - 1]] > ys[order[m]]));
        let next = match cut {
            _ if nf >= nc => s.limit,
            Some(m) => (0.5 * (ys[order[m - 1]] + ys[order[m]])).min(s.limit),
            None => {
                let at = ys[order[0]];
                return Ok(close(Status::Unreached { at }, levels, prob, cov2, ev.runs, pts, ys));
            }
        };
        let ind: Vec<bool> = ys.iter().map(|&y| y > next).collect();
        let above = ind.iter().filter(|&&b| b).count();
        let pj = above as f64 / n as f64;
        let gamma = chain_gamma(&ind, &chains);
        let cj2 = if pj > 0.0 { (1.0 - pj) / (pj * n as f64) * (1.0 + gamma) } else { 0.0 };
        if next >= s.limit {
            prob *= pj;
            cov2 += cj2;
            levels.push(Level {
                threshold: s.limit,
                conditional: pj,
                probability: prob,
                gamma,
                cov: cj2.sqrt(),
                runs: ev.runs,
            });
            return Ok(close(Status::Ok, levels, prob, cov2, ev.runs, pts, ys));
        }
        if level >= s.max_levels {
            let reached = ys[order[0]];
            return Ok(close(Status::MaxLevels { reached }, levels, prob, cov2, ev.runs, pts, ys));
        }
        if ev.runs + s.level_runs() > s.budget {
            let reached = ys[order[0]];
            // Extrapolate the reliability index `Phi^-1(1 - P)` linearly in
            // the threshold from the last two thresholds (this level's
            // included) to the limit (exact for a linear response of normal
            // inputs, as FORM assumes).
            let mut known: Vec<(f64, f64)> = levels.iter().map(|l| (l.threshold, beta_of(l.probability))).collect();
            known.push((next, beta_of(prob * pj)));
            let need = match known.as_slice() {
                [.., a, b] if b.0 > a.0 && b.1 > a.1 => {
                    let beta_target = b.1 + (b.1 - a.1) / (b.0 - a.0) * (s.limit - b.0);
                    let ln_target = normal().cdf(-beta_target).ln();
                    let more = ((ln_target - (prob * pj).ln()) / s.p0.ln()).ceil().max(1.0);
                    Some(ev.runs + (more as u64) * s.level_runs())
                }
                _ => None,
            };
            return Ok(close(Status::Budget { need, reached }, levels, prob, cov2, ev.runs, pts, ys));
        }
        prob *= pj;
        cov2 += cj2;
        levels.push(Level {
            threshold: next,
            conditional: pj,
            probability: prob,
            gamma,
            cov: cj2.sqrt(),
            runs: ev.runs,
        });
        // Seeds: the points above the threshold, in order of their response.
        let seeds: Vec<usize> = order[..above].to_vec();
        let nc = above;
        let lens: Vec<usize> = (0..nc).map(|c| n / nc + usize::from(c < n % nc)).collect();
        let mut state: Vec<(Point, f64)> = seeds.iter().map(|&i| (pts[i].clone(), ys[i])).collect();
        let mut chain_pts: Vec<Vec<Point>> = state.iter().map(|(p, _)| vec![p.clone()]).collect();
        let mut chain_ys: Vec<Vec<f64>> = state.iter().map(|(_, y)| vec![*y]).collect();
        let stream = level_stream(level + 1);
        let longest = lens.iter().copied().max().unwrap_or(1);
        for step in 1..longest {
            let mut cand: Vec<(usize, Point)> = Vec::new();
            for (c, (u, _)) in state.iter().enumerate() {
                if step >= lens[c] {
                    continue;
                }
                let base = ((c * longest + step) * d) as u64;
                // v = rho u + sqrt(1 - rho^2) z keeps N(0, I) invariant.
                let spread = (1.0 - CS_RHO * CS_RHO).sqrt();
                let v: Point =
                    (0..d).map(|k| CS_RHO * u[k] + spread * gauss(s.seed, stream, base + k as u64)).collect();
                cand.push((c, v));
            }
            let batch: Vec<Point> = cand.iter().map(|(_, v)| v.clone()).collect();
            let out = ev.call(&batch)?;
            for ((c, v), y) in cand.into_iter().zip(out) {
                if y > next {
                    state[c] = (v, y);
                }
            }
            for (c, (u, y)) in state.iter().enumerate() {
                if step < lens[c] {
                    chain_pts[c].push(u.clone());
                    chain_ys[c].push(*y);
                }
            }
        }
        pts = Vec::with_capacity(n);
        ys = Vec::with_capacity(n);
        chains = Vec::with_capacity(nc);
        for (cp, cy) in chain_pts.into_iter().zip(chain_ys) {
            chains.push(pts.len()..pts.len() + cp.len());
            pts.extend(cp);
            ys.extend(cy);
        }
    }
    unreachable!("the level loop returns")
}

/// `repeats` independent subset simulations (the first with `s.seed`, so
/// one repeat is [`subset`]), each with `budget / repeats` runs: `P` their
/// mean, its coefficient of variation from their spread, `sd / (P
/// sqrt(R))`, and the lognormal interval with Student's t for `R - 1`
/// degrees of freedom. This needs no model of the correlation between the
/// levels, which Au and Beck's coefficient leaves out (it is low at many
/// levels). The levels reported are the first run's; `runs` counts every
/// run's. Where a run ends without an estimate, its result (with every
/// run's count) says why.
pub fn subset_repeated<F, E>(s: &Settings, eval: &mut F) -> Result<SubsetResult, E>
where
    F: FnMut(&[Point]) -> Result<Vec<f64>, E>,
{
    let r = s.repeats.max(1);
    if r == 1 {
        return subset(s, eval);
    }
    let mut each = s.clone();
    each.budget = s.budget / r as u64;
    let mut first: Option<SubsetResult> = None;
    let mut probs = Vec::with_capacity(r);
    let mut runs = 0;
    for k in 0..r {
        each.seed = s.seed.wrapping_add((k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let res = subset(&each, eval)?;
        runs += res.estimate.runs;
        let ok = res.estimate.status == Status::Ok;
        probs.push(res.estimate.probability);
        if first.is_none() {
            first = Some(res.clone());
        }
        if !ok {
            let mut out = res;
            out.estimate.runs = runs;
            return Ok(out);
        }
    }
    let mut out = first.expect("at least two repeats");
    let (p, sd) = crate::stats::mean_std(&probs);
    let cov = if p > 0.0 { sd / p / (r as f64).sqrt() } else { 0.0 };
    out.estimate.probability = p;
    out.estimate.cov = cov;
    out.estimate.ci = lognormal_ci(p, cov, crate::stats::t_two_sided(r - 1, s.confidence));
    out.estimate.beta = beta_of(p);
    out.estimate.runs = runs;
    Ok(out)
}
