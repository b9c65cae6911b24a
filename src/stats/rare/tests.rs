//! The estimators against exact answers (linear and quadratic limit states).

use super::form::FORM_LINE_STEPS;
use super::*;
use std::convert::Infallible;

/// `Y = a . u` with `|a| = 1` but for a last input of no influence
/// (coefficient 0): `P(Y > beta) = Phi(-beta)` exactly.
fn linear(dims: usize) -> impl FnMut(&[Point]) -> Result<Vec<f64>, Infallible> {
    let mut a: Vec<f64> = (0..dims).map(|k| if k + 1 == dims { 0.0 } else { 1.0 + k as f64 }).collect();
    let n = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    a.iter_mut().for_each(|x| *x /= n);
    move |pts: &[Point]| Ok(pts.iter().map(|u| u.iter().zip(&a).map(|(x, y)| x * y).sum()).collect())
}

fn settings(beta: f64, seed: u64) -> Settings {
    Settings {
        dims: 4,
        limit: beta,
        confidence: 0.95,
        seed,
        p0: 0.1,
        samples: 2000,
        mc_samples: 200_000,
        budget: 1_000_000,
        max_levels: 20,
        mc_batch: 50_000,
        repeats: 1,
    }
}

fn exact(beta: f64) -> f64 {
    normal().cdf(-beta)
}

/// Each method's interval holds the exact `Phi(-beta)` in (nearly) every
/// one of 20 seeds, at beta 3, 4.75 and 6 (P 1.3e-3, 1.0e-6, 9.9e-10).
#[test]
fn every_method_brackets_the_exact_probability_of_a_linear_limit_state() {
    let seeds = 20;
    for beta in [3.0, 4.75, 6.0] {
        let truth = exact(beta);
        let (mut subset_in, mut is_in) = (0, 0);
        for seed in 0..seeds {
            let s = settings(beta, seed);
            let mut g = linear(4);
            let ss = subset(&s, &mut g).unwrap();
            let e = &ss.estimate;
            assert_eq!(e.status, Status::Ok);
            subset_in += usize::from(e.ci.0 <= truth && truth <= e.ci.1);
            let levels_expected = (truth.ln() / 0.1f64.ln()).ceil() as usize;
            assert!(ss.levels.len().abs_diff(levels_expected) <= 1, "{} levels", ss.levels.len());
            let (f, dp) = form(&s, &mut g).unwrap();
            let dp = dp.expect("a design point");
            assert!((f.beta - beta).abs() < 1e-6, "FORM beta {} at {beta}", f.beta);
            assert!((f.probability / truth - 1.0).abs() < 1e-4);
            assert!(dp.alpha[3].abs() < 1e-9, "the input of no influence has alpha {}", dp.alpha[3]);
            let is = importance(&s, &dp, f.runs, &mut g).unwrap();
            is_in += usize::from(is.ci.0 <= truth && truth <= is.ci.1);
            assert!(is.cov < 0.1, "IS cov {}", is.cov);
        }
        eprintln!("beta {beta}: the interval held P in {subset_in} (subset) and {is_in} (IS) of {seeds} seeds");
        // Subset's coefficient leaves out the correlation between levels
        // (a lower bound): at nine levels its interval holds P in about
        // 80 % of the seeds, not 95 % (see the scatter test).
        assert!(subset_in >= 14, "beta {beta}: subset's interval held P in {subset_in} of {seeds}");
        assert!(is_in >= seeds as usize - 3, "beta {beta}: IS's interval held P in {is_in} of {seeds}");
    }
    // Plain MC only where it can see the event.
    let s = settings(3.0, 7);
    let mc = monte_carlo(&s, &mut linear(4)).unwrap();
    assert!(mc.ci.0 <= exact(3.0) && exact(3.0) <= mc.ci.1, "{mc:?}");
    assert_eq!(mc.runs, 200_000);
}

/// The reported coefficient of variation against the scatter over
/// repeated seeds, and the coverage of the reported intervals.
#[test]
fn reported_cov_matches_the_scatter_over_seeds() {
    let seeds = 100;
    for beta in [3.0, 4.75, 6.0] {
        let truth = exact(beta);
        let mut est = Vec::new();
        let mut covs = Vec::new();
        let mut is_est = Vec::new();
        let mut is_covs = Vec::new();
        let mut covered = 0;
        for seed in 0..seeds {
            let mut s = settings(beta, 100 + seed);
            s.samples = 1000;
            let r = subset(&s, &mut linear(4)).unwrap().estimate;
            covered += usize::from(r.ci.0 <= truth && truth <= r.ci.1);
            est.push(r.probability);
            covs.push(r.cov);
            let (f, dp) = form(&s, &mut linear(4)).unwrap();
            let i = importance(&s, &dp.unwrap(), f.runs, &mut linear(4)).unwrap();
            is_est.push(i.probability);
            is_covs.push(i.cov);
        }
        let (m, sd) = crate::stats::mean_std(&est);
        let scatter = sd / m;
        let reported = covs.iter().sum::<f64>() / covs.len() as f64;
        assert!((m / truth - 1.0).abs() < 4.0 * scatter / (seeds as f64).sqrt() + 0.05, "mean {m:e} vs {truth:e}");
        assert!(
            reported / scatter > 0.6 && reported / scatter < 1.6,
            "subset beta {beta}: reported cov {reported:.3}, scatter {scatter:.3}"
        );
        eprintln!(
            "beta {beta}: subset mean {m:.4e} (exact {truth:.4e}), reported cov {reported:.3}, scatter {scatter:.3}, covered {covered}/{seeds}"
        );
        assert!(covered as f64 >= 0.8 * seeds as f64, "subset interval covered {covered} of {seeds}");
        let (mi, sdi) = crate::stats::mean_std(&is_est);
        let ri = is_covs.iter().sum::<f64>() / is_covs.len() as f64;
        eprintln!("beta {beta}: IS mean {mi:.4e}, reported cov {ri:.4}, scatter {:.4}", sdi / mi);
        assert!(ri / (sdi / mi) > 0.7 && ri / (sdi / mi) < 1.4, "IS: reported {ri:.4}, scatter {:.4}", sdi / mi);
    }
}

/// Repeats: the spread of independent runs covers where Au and Beck's
/// coefficient (83 of 100 at beta 6 above) does not.
#[test]
fn repeated_subset_intervals_cover_at_many_levels() {
    let (beta, seeds) = (6.0, 40u64);
    let truth = exact(beta);
    let mut covered = 0;
    for seed in 0..seeds {
        let mut s = settings(beta, 500 + seed);
        s.samples = 1000;
        s.repeats = 10;
        let r = subset_repeated(&s, &mut linear(4)).unwrap();
        assert_eq!(r.estimate.status, Status::Ok);
        assert!(r.estimate.runs > 10 * 1000 * 8, "{} runs", r.estimate.runs);
        covered += usize::from(r.estimate.ci.0 <= truth && truth <= r.estimate.ci.1);
    }
    eprintln!("beta {beta}: repeated subset covered {covered}/{seeds}");
    assert!(covered * 100 >= 88 * seeds as usize, "covered {covered} of {seeds}");
    // One repeat is plain subset simulation, bit for bit.
    let s = settings(4.0, 3);
    let a = subset(&s, &mut linear(4)).unwrap();
    let b = subset_repeated(&s, &mut linear(4)).unwrap();
    assert_eq!(format!("{:?}", a.estimate), format!("{:?}", b.estimate));
}

#[test]
fn same_seed_same_estimate() {
    let s = settings(4.0, 3);
    let a = subset(&s, &mut linear(4)).unwrap();
    let b = subset(&s, &mut linear(4)).unwrap();
    assert_eq!(format!("{:?}", a.estimate), format!("{:?}", b.estimate));
    assert_eq!(a.levels, b.levels);
    assert_eq!(a.estimate.status, Status::Ok);
}

#[test]
fn a_limit_every_point_exceeds_is_probability_one() {
    let s = settings(-50.0, 1);
    let r = subset(&s, &mut linear(4)).unwrap();
    assert_eq!(r.estimate.probability, 1.0);
    assert_eq!(r.estimate.runs, 2000);
    assert_eq!(r.levels.len(), 1);
    let mc = monte_carlo(&s, &mut linear(4)).unwrap();
    assert_eq!(mc.probability, 1.0);
    let (f, _) = form(&s, &mut linear(4)).unwrap();
    assert!(f.beta < 0.0 && f.probability > 0.999);
}

#[test]
fn an_unreachable_limit_is_answered_with_a_bound() {
    // Y = tanh(u_0) never exceeds 1: the levels stop where it saturates.
    let mut g = |pts: &[Point]| -> Result<Vec<f64>, Infallible> { Ok(pts.iter().map(|u| u[0].tanh()).collect()) };
    let mut s = settings(1.5, 1);
    s.samples = 500;
    let r = subset(&s, &mut g).unwrap();
    assert!(r.estimate.probability.is_nan());
    assert!(matches!(r.estimate.status, Status::Unreached { .. } | Status::MaxLevels { .. }), "{:?}", r.estimate);
    assert!(r.estimate.ci.1 < 1e-6, "upper bound {}", r.estimate.ci.1);
    // A response that depends on nothing: no gradient, and the levels stop at once.
    let mut flat = |pts: &[Point]| -> Result<Vec<f64>, Infallible> { Ok(vec![0.0; pts.len()]) };
    let (f, dp) = form(&s, &mut flat).unwrap();
    assert_eq!(f.status, Status::NoGradient);
    assert!(dp.is_none());
    let r = subset(&s, &mut flat).unwrap();
    assert_eq!(r.estimate.status, Status::Unreached { at: 0.0 });
    // FORM on the saturating response goes out to FORM_FAR without
    // crossing the limit and says so (it used to run on until its
    // gradient underflowed, or its budget ended).
    let (f, dp) = form(&s, &mut g).unwrap();
    let Status::Beyond { reached, radius } = f.status else { panic!("{f:?}") };
    assert!(dp.is_none() && f.probability.is_nan());
    assert!(radius >= FORM_FAR && reached < 1.0 && reached > 0.99, "{reached} at {radius}");
    assert!(f.status.describe(&s).starts_with("unreached"), "{}", f.status.describe(&s));
    assert!(f.runs < (FORM_ITERATIONS * (3 + FORM_LINE_STEPS)) as u64, "{} runs", f.runs);
    assert_eq!(r.estimate.runs, 500);
}

#[test]
fn runaways_count_above_the_limit_and_stop_form() {
    // A linear response that runs away (+inf) beyond u0 = 2.5: every
    // estimator counts those points above any limit, and FORM, whose
    // stencil meets them, stops saying why.
    let s = settings(4.0, 2);
    let mut g = |pts: &[Point]| -> Result<Vec<f64>, Infallible> {
        Ok(pts.iter().map(|u| if u[0] > 2.5 { f64::INFINITY } else { u[0] }).collect())
    };
    // P(u0 > 2.5) = Phi(-2.5): the limit at 4 is reached by the runaways only.
    let exact = normal().cdf(-2.5);
    let r = subset(&s, &mut g).unwrap();
    assert_eq!(r.estimate.status, Status::Ok);
    let (lo, hi) = r.estimate.ci;
    assert!(lo < exact && exact < hi, "{:?} against {exact}", r.estimate);
    let mut s_far = s.clone();
    s_far.limit = 2.0;
    let (f, dp) = form(&s_far, &mut g).unwrap();
    assert_eq!(f.status, Status::Ok, "{f:?}");
    let mut at_edge = |pts: &[Point]| -> Result<Vec<f64>, Infallible> {
        Ok(pts.iter().map(|u| if u[0] > 0.0 { f64::INFINITY } else { u[0] }).collect())
    };
    let (f, dp2) = form(&s, &mut at_edge).unwrap();
    assert_eq!(f.status, Status::Runaway);
    assert!(dp2.is_none() && f.status.describe(&s).contains("subset simulation"));
    assert!(dp.is_some());
}

#[test]
fn a_small_budget_says_what_it_would_need() {
    let mut s = settings(6.0, 2);
    s.budget = 5000;
    let r = subset(&s, &mut linear(4)).unwrap();
    let Status::Budget { need: Some(need), .. } = r.estimate.status else { panic!("{:?}", r.estimate) };
    assert!(r.estimate.runs <= 5000);
    // beta 6 is P ~ 1e-9: about nine levels of 1800 runs after the first.
    assert!((12_000..25_000).contains(&need), "need {need}");
    assert!(r.estimate.ci.1 <= 0.1 + 1e-12);
    // FORM and importance sampling stop at the budget too, saying so.
    s.budget = 20;
    let (f, dp) = form(&s, &mut linear(4)).unwrap();
    assert!(matches!(f.status, Status::Budget { need: Some(_), .. }) && dp.is_none(), "{f:?}");
    assert!(f.runs <= 20 && f.status.describe(&s).contains("raise rare.budget"));
    s.budget = 1_000_000;
    let (f, dp) = form(&s, &mut linear(4)).unwrap();
    s.budget = f.runs + 10;
    let i = importance(&s, &dp.unwrap(), f.runs, &mut linear(4)).unwrap();
    assert!(matches!(i.status, Status::Budget { need: Some(n), .. } if n == f.runs + 2000), "{i:?}");
    assert_eq!(i.runs, f.runs);
}

#[test]
fn chain_gamma_is_zero_for_independent_samples_and_grows_with_correlation() {
    let ind: Vec<bool> = (0..100).map(|i| i % 3 == 0).collect();
    let singles: Vec<_> = (0..100).map(|i| i..i + 1).collect();
    assert_eq!(chain_gamma(&ind, &singles), 0.0);
    // Ten chains that each stay in one state: perfectly correlated.
    let stuck: Vec<bool> = (0..100).map(|i| (i / 10) % 2 == 0).collect();
    let chains: Vec<_> = (0..10).map(|c| c * 10..c * 10 + 10).collect();
    let g = chain_gamma(&stuck, &chains);
    // 2 sum_{k=1}^{9} (1 - k/10) = 9.
    assert!((g - 9.0).abs() < 1e-9, "gamma {g}");
}
