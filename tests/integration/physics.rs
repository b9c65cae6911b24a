//! Tests that fail if the physics breaks: the built-in networks against
//! MODEL.md written out by hand (`model_md`), energy balance, steady
//! state, convergence order, stability bound, limiting cases.

use crate::common::{node, paper, schedule, with};
use crate::model_md::{self as md, Knots, Md, Op};
use eha_sweep::input::case::Case;
use eha_sweep::integrate::{integrate, stable_step, steady_state, TimeGrid};
use eha_sweep::model::params::{to_kelvin, Params};
use eha_sweep::model::schedule::Schedule;
use eha_sweep::model::Model;
use proptest::prelude::*;

fn run(case: &Case, p: &Params, sched: &Schedule, t_end: f64, dt: f64) -> Vec<f64> {
    let a = case.system(p);
    integrate(&a, sched, &TimeGrid::new(sched, t_end, dt), &case.initial_state(p), |_, _, _| {}).unwrap().last
}

fn steady(case: &Case, p: &Params) -> Vec<f64> {
    let a = case.system(p);
    let s = Schedule::constant(case.model.net.basis.clone());
    steady_state(&a.eval(&s.signals(0.0))).unwrap()
}

/// The residual bound of MODEL.md: 0.5 % of the shaft power.
const BALANCE_TOL: f64 = 5e-3;

/// The built-in EHA and conventional pump against MODEL.md written out by
/// hand, RK4 at the same step: the network files give MODEL.md's
/// temperatures to round-off (the issue asks for 1e-9 K), on the paper's
/// constant case, on the hot-day mission (ramps, the compression terms,
/// the ambient and load-share columns) and with the oil law.
#[test]
fn the_built_in_networks_are_model_md() {
    let root = crate::common::root();
    let mission = Case::load(&root.join("sweeps/mission-profile.toml")).unwrap();
    let law = "T_ref = 60.0\nT_nu1 = -40.0\nnu_1 = 495.0\nT_nu2 = 100.0\nnu_2 = 5.1\nf_visc = 0.5\nn_film = 0.4\n";
    let text = std::fs::read_to_string(root.join("sweeps/mission-profile.toml")).unwrap();
    let text = text.replacen("[parameters]\n", &format!("[parameters]\n{law}"), 1);
    let mission_law = Case::parse(&root.join("sweeps/mission-law.toml").display().to_string(), &text).unwrap();
    for (case, t_end) in [(paper(), 1200.0), (mission, 3600.0), (mission_law, 3600.0)] {
        let p = &case.params;
        let dt = 0.2;
        let a = case.system(p);
        let grid = TimeGrid::new(&case.schedule, t_end, dt);
        let mut ours = Vec::new();
        integrate(&a, &case.schedule, &grid, &case.initial_state(p), |_, _, y| ours.push(y.to_vec())).unwrap();
        let oracle = Md::of(p);
        let knots = Knots::of(&case.schedule);
        let mut i = 0;
        let mut worst: f64 = 0.0;
        md::integrate(
            &knots,
            t_end,
            dt,
            &case.initial_state(p),
            |op, y| oracle.eha_rhs(op, y),
            |_, y| {
                for k in 0..case.model.node_count() {
                    worst = worst.max((y[k] - ours[i][k]).abs());
                }
                i += 1;
            },
        );
        assert_eq!(i, ours.len());
        eprintln!("{}: the network against MODEL.md by hand: {worst:.2e} K at most over {i} steps", case.name);
        assert!(worst < 1e-9, "{}: {worst} K", case.name);
    }
    // The conventional pump beside the paper's EHA.
    let case = paper();
    let (conv, p, s) = case.conventional().expect("paper-fig6 runs the conventional pump");
    let a = conv.system(&p);
    let grid = TimeGrid::new(&s, 600.0, 0.05);
    let y0 = vec![conv.t0_k(&p); conv.node_count()];
    let mut ours = Vec::new();
    integrate(&a, &s, &grid, &y0, |_, _, y| ours.push(y.to_vec())).unwrap();
    let oracle = Md::of(&p);
    let (mut i, mut worst) = (0, 0.0f64);
    md::integrate(
        &Knots::constant(),
        600.0,
        0.05,
        &y0,
        |op, y| oracle.conventional_rhs(op, y),
        |_, y| {
            for k in 0..y0.len() {
                worst = worst.max((y[k] - ours[i][k]).abs());
            }
            i += 1;
        },
    );
    assert!(worst < 1e-9, "conventional pump: {worst} K");
}

#[test]
fn steady_energy_balance_reference() {
    let case = paper();
    let p = &case.params;
    let ss = steady(&case, p);
    let [shaft, load, to_ambient, stored] = Md::of(p).eha_balance(&Op::NOMINAL, &ss);
    assert!(stored.abs() < 1e-9 * shaft, "steady state stores {stored} W");
    let r = (shaft - load - to_ambient) / shaft;
    assert!(r.abs() < BALANCE_TOL, "residual {r}");
    // The residual is second order but not zero: the model evaluates
    // 1 - alpha_p*T at each path's mean temperature. It is of the size
    // alpha_p*dp*Q*DeltaT/2 (MODEL.md); check that it is there and small.
    assert!(r.abs() > 1e-7, "a zero residual means the alpha_p terms are missing");
}

/// A valid parameter set drawn around the reference (every value within a
/// factor of two, efficiencies and shares in their ranges).
fn arb_params() -> impl Strategy<Value = Vec<(&'static str, f64)>> {
    let keys =
        ["k_fwp", "k_wpa", "k_fwa", "k_waa", "k_fwc", "k_wca", "A_wpa", "A_wca", "V_acc", "V_c", "m_wc", "D", "omega"];
    (
        proptest::collection::vec(0.5f64..2.0, keys.len()),
        0.80f64..1.0,
        0.80f64..1.0,
        0.0f64..1.0,
        0.0f64..1.0,
        0.0f64..1.0,
        5e6f64..30e6,
        -20.0f64..50.0,
    )
        .prop_map(move |(scales, eta_v, eta_hm, phi, f_dry, split, p_high, t_a)| {
            let base = paper();
            let mut out: Vec<(&str, f64)> =
                keys.iter().zip(scales).map(|(k, s)| (*k, base.params.value(k) * s)).collect();
            out.extend([
                ("eta_v", eta_v),
                ("eta_hm", eta_hm),
                ("phi", phi),
                ("f_dry", f_dry),
                ("leak_split", split),
                ("p_high", p_high),
                ("T_a", t_a),
                ("T_0", t_a),
            ]);
            out
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn steady_energy_balance_random(set in arb_params()) {
        let case = paper();
        let p = with(&case, &set);
        prop_assume!(case.model.validate(&p, &case.schedule).is_ok());
        let ss = steady(&case, &p);
        let [shaft, load, to_ambient, _] = Md::of(&p).eha_balance(&Op::NOMINAL, &ss);
        let r = (shaft - load - to_ambient) / shaft;
        prop_assert!(r.abs() < BALANCE_TOL, "residual {r} for {set:?}");
    }
}

#[test]
fn transient_energy_balance_every_step() {
    let case = paper();
    let p = &case.params;
    let a = case.system(p);
    let sched = Schedule::constant(case.model.net.basis.clone());
    let grid = TimeGrid::new(&sched, 3600.0, 0.2);
    let oracle = Md::of(p);
    let mut worst: f64 = 0.0;
    let mut steps = 0;
    integrate(&a, &sched, &grid, &case.initial_state(p), |_, _, y| {
        let [shaft, load, to_ambient, stored] = oracle.eha_balance(&Op::NOMINAL, y);
        worst = worst.max(((shaft - load - to_ambient - stored) / shaft).abs());
        steps += 1;
    })
    .unwrap();
    assert_eq!(steps, 18000);
    assert!(worst < BALANCE_TOL, "worst residual {worst}");
}

#[test]
fn long_time_state_equals_steady_solve() {
    let case = paper();
    let s = Schedule::constant(case.model.net.basis.clone());
    let end = run(&case, &case.params, &s, 4.0 * 3600.0, 0.2);
    let ss = steady(&case, &case.params);
    for k in 0..case.model.node_count() {
        assert!((end[k] - ss[k]).abs() < 0.01, "node {k}: {} vs {}", end[k], ss[k]);
    }
}

fn order_ratio(case: &Case, sched: &Schedule, t_end: f64) -> Vec<f64> {
    let p = &case.params;
    let reference = run(case, p, sched, t_end, 0.1 / 32.0);
    let err = |dt: f64| {
        let y = run(case, p, sched, t_end, dt);
        y.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max)
    };
    let e: Vec<f64> = [0.1, 0.05, 0.025].iter().map(|&h| err(h)).collect();
    vec![e[0] / e[1], e[1] / e[2]]
}

#[test]
fn rk4_converges_at_order_four() {
    let case = paper();
    for r in order_ratio(&case, &Schedule::constant(case.model.net.basis.clone()), 5.0) {
        assert!((12.0..20.0).contains(&r), "halving the step cut the error by {r}, not about 16");
    }
}

#[test]
fn rk4_keeps_order_four_on_a_schedule() {
    // The grid lands on every knot, so the ramps do not cost order.
    let case = paper();
    let sched = schedule(
        &case,
        &[0.0, 7.3, 21.1, 40.0],
        &[
            ("omega_frac", &[0.2, 1.0, 0.6, 0.6]),
            ("p_high_frac", &[0.3, 1.0, 0.5, 0.8]),
            ("phi_frac", &[1.0, 1.0, 0.9, 1.0]),
            ("T_a_offset", &[0.0, -5.0, -20.0, -20.0]),
        ],
    );
    for r in order_ratio(&case, &sched, 30.0) {
        assert!((12.0..20.0).contains(&r), "halving the step cut the error by {r}, not about 16");
    }
}

#[test]
fn stability_bound_is_sharp() {
    let case = paper();
    let p = &case.params;
    let sched = Schedule::constant(case.model.net.basis.clone());
    let h = stable_step(&case.system(p), &sched, 100.0);
    assert!(h > 0.3 && h < 1.0, "bound {h}");
    // Just below the bound the integration stays bounded; just above it the
    // fastest mode grows without limit.
    let below = run(&case, p, &sched, 2000.0, 0.98 * h);
    assert!(below.iter().all(|v| v.is_finite() && *v < 500.0));
    let a = case.system(p);
    let above = integrate(&a, &sched, &TimeGrid::new(&sched, 20000.0, 1.05 * h), &case.initial_state(p), |_, _, _| {});
    match above {
        Err(_) => {}
        Ok(e) => assert!(e.peak.iter().any(|v| *v > 1e3), "1.05x the bound did not diverge"),
    }
}

#[test]
fn ideal_machine_keeps_nodes_at_ambient() {
    let case = paper();
    let ideal = [("eta_v", 1.0), ("eta_hm", 1.0), ("phi", 1.0), ("T_a", 20.0)];
    // Without expansion every node sits exactly at ambient.
    let mut no_expansion = ideal.to_vec();
    no_expansion.push(("alpha_p", 0.0));
    let ss = steady(&case, &with(&case, &no_expansion));
    assert_eq!(ss.len(), case.model.node_count());
    for (k, t) in ss.iter().enumerate() {
        assert!((t - to_kelvin(20.0)).abs() < 1e-6, "node {k}: {t}");
    }
    // With expansion the outlet carries the compression heating of the
    // liquid, alpha_p*T*dp/(rho*c_p) (about 3.5 K), which the cylinder's
    // throttling against the load takes back: the net heat to ambient is
    // within the residual of zero and no node leaves ambient by more than
    // that compression heating.
    let p = with(&case, &ideal);
    let ss = steady(&case, &p);
    let [shaft, _, to_ambient, _] = Md::of(&p).eha_balance(&Op::NOMINAL, &ss);
    assert!(to_ambient.abs() < BALANCE_TOL * shaft, "heat to ambient {to_ambient} W");
    let v = |k: &str| p.value(k);
    let bound = v("alpha_p") * to_kelvin(25.0) * (v("p_high") - v("p_low")) / (v("rho") * v("c_p"));
    for (k, t) in ss.iter().enumerate() {
        assert!((t - to_kelvin(20.0)).abs() <= bound, "node {k}: {} K from ambient", t - to_kelvin(20.0));
    }
}

#[test]
fn no_flow_decays_monotonically_to_ambient() {
    let case = paper();
    let p = with(&case, &[("omega", 0.0), ("T_0", 90.0), ("T_a", 20.0)]);
    let a = case.system(&p);
    let sched = Schedule::constant(case.model.net.basis.clone());
    let ta = to_kelvin(20.0);
    let mut prev = case.initial_state(&p);
    integrate(&a, &sched, &TimeGrid::new(&sched, 40.0 * 3600.0, 1.0), &prev.clone(), |_, _, y| {
        for k in 0..prev.len() {
            assert!(y[k] <= prev[k] + 1e-12, "node {k} rose");
            assert!(y[k] >= ta - 1e-9, "node {k} fell below ambient");
        }
        prev = y.to_vec();
    })
    .unwrap();
    // Nodes with a path to ambient reach it; the two pump chambers have no
    // wall in MODEL.md, so without flow they keep their heat.
    for id in ["pump_leakage", "pump_shell", "accumulator", "accumulator_shell", "cylinder", "cylinder_shell"] {
        let k = node(&case, id);
        assert!(prev[k] - ta < 0.5, "node {id} still {} K above ambient", prev[k] - ta);
    }
    for id in ["pump_inlet", "pump_outlet"] {
        assert!((prev[node(&case, id)] - to_kelvin(90.0)).abs() < 1e-9);
    }
}

#[test]
fn conventional_pump_inlet_mixes_tank_and_internal_leakage() {
    // Steady inlet of seed Eq. 13: the tank supply (Q - Q_il at T_in) mixes
    // with the internal leakage from the outlet.
    let case = paper();
    let (conv, p, s): (Model, Params, Schedule) = case.conventional().unwrap();
    let a = conv.system(&p);
    let sig = s.signals(0.0);
    let ss = steady_state(&a.eval(&sig)).unwrap();
    let d = a.rhs(&sig, &ss);
    assert!(d.iter().all(|v| v.abs() < 1e-9));
    let t_in = to_kelvin(p.value("T_in"));
    assert!(ss[0] > t_in && ss[0] < t_in + 1.0);
    assert!(ss[1] > ss[0]);
}

/// A schedule of 2 to 5 knots over 600 s, every channel moving.
fn arb_schedule() -> impl Strategy<Value = (Vec<f64>, [Vec<f64>; 4])> {
    (2usize..6).prop_flat_map(|n| {
        (
            proptest::collection::vec(0.0f64..1.2, n),
            proptest::collection::vec(0.2f64..1.2, n),
            proptest::collection::vec(0.5f64..1.0, n),
            proptest::collection::vec(-20.0f64..20.0, n),
        )
            .prop_map(move |(w, p, f, ta)| ((0..n).map(|i| 600.0 * i as f64 / (n - 1) as f64).collect(), [w, p, f, ta]))
    })
}

/// The exact decision: every eigenvalue of every probe matrix inside
/// RK4's stability region at step `h`.
fn exactly_stable(a: &eha_sweep::model::Affine, s: &Schedule, h: f64) -> bool {
    s.probe_points(600.0).iter().all(|sig| {
        let m = a.eval(sig);
        eha_sweep::integrate::eigenvalues(&m)
            .iter()
            .all(|&l| l.re >= 0.0 || eha_sweep::integrate::rk4_amplification_sq(l * h) <= 1.0 + 1e-12)
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]
    /// Gershgorin's bound is never looser than the exact one, and the
    /// check that uses it decides exactly as the eigenvalues do.
    #[test]
    fn the_cheap_stability_bound_is_never_looser_than_the_exact_one(
        set in arb_params(), (t, cols) in arb_schedule(), frac in 0.05f64..3.0, conventional in any::<bool>()
    ) {
        let case = paper();
        let p = with(&case, &set);
        prop_assume!(case.model.validate(&p, &case.schedule).is_ok());
        let names = ["omega_frac", "p_high_frac", "phi_frac", "T_a_offset"];
        let s = schedule(&case, &t, &[(names[0], &cols[0]), (names[1], &cols[1]), (names[2], &cols[2]), (names[3], &cols[3])]);
        let (a, s) = if conventional {
            let (m, cp, _) = case.conventional_for(&p).unwrap();
            let values = m.net.basis.columns.iter().map(|c| cols[names.iter().position(|n| *n == c.name).unwrap()].clone()).collect();
            let cs = Schedule { basis: m.net.basis.clone(), time_s: t.clone(), values };
            (m.system(&cp), cs)
        } else {
            (case.system(&p), s)
        };
        for sig in s.probe_points(600.0) {
            let m = a.eval(&sig);
            let g = eha_sweep::integrate::gershgorin_step(&m);
            let exact = eha_sweep::integrate::stable_step_matrix(&m);
            prop_assert!(g <= exact, "Gershgorin {g} above the exact {exact} at {sig:?}");
        }
        let exact = stable_step(&a, &s, 600.0);
        prop_assert!(eha_sweep::integrate::stable_step_lower_bound(&a, &s, 600.0) <= exact);
        // Around the bound, where the decision is close.
        let h = frac * exact.min(10.0);
        prop_assert_eq!(eha_sweep::integrate::is_stable_step(&a, &s, 600.0, h), exactly_stable(&a, &s, h), "h = {}", h);
        prop_assert_eq!(eha_sweep::integrate::check_step(&a, &s, 600.0, h).is_ok(), exactly_stable(&a, &s, h));
    }
}

/// Whether `h` is a stable RK4 step of `a` at every probe point `points`
/// by the eigenvalues alone: every one with a negative real part inside
/// the stability region.
fn stable_by_eigenvalues(points: &[Vec<f64>], a: &eha_sweep::model::Affine, h: f64) -> bool {
    points.iter().all(|sig| {
        eha_sweep::integrate::eigenvalues(&a.eval(sig))
            .iter()
            .all(|&l| l.re >= 0.0 || eha_sweep::integrate::rk4_amplification_sq(l * h) <= 1.0 + 1e-12)
    })
}

/// The plan's check of a step on many draws of one study: the first draw
/// checked leaves its Gershgorin scalings for the others' probe matrices,
/// and the contraction test is skipped where it stops clearing any; the
/// decision is still exactly the eigenvalues' for every draw, at steps from
/// half to one and a half times each draw's exact bound.
#[test]
fn the_step_check_with_shared_scalings_decides_as_the_eigenvalues_do() {
    let p = crate::common::plan("sweeps/certification-hot-day.toml", 400);
    let t_end = p.case.simulation.t_end_s;
    let probes = eha_sweep::integrate::Probes::of(&p.case.schedule, t_end);
    let points = p.case.schedule.probe_points(t_end);
    let exactly = |a: &eha_sweep::model::Affine, h: f64| stable_by_eigenvalues(&points, a, h);
    let (mut stable, mut unstable) = (0, 0);
    for i in 0..p.total_runs() {
        let a = p.system(&p.params(i));
        let exact = eha_sweep::integrate::stable_step_below_at(&a, &probes, f64::INFINITY);
        for frac in [0.5, 0.8, 0.9, 0.97, 0.99, 0.999, 1.001, 1.01, 1.05, 1.5] {
            let h = frac * exact;
            let fast = eha_sweep::integrate::is_stable_step_at(&a, &probes, h);
            assert_eq!(fast, exactly(&a, h), "draw {i}, h = {h} ({frac} x the exact bound {exact})");
            if fast {
                stable += 1;
            } else {
                unstable += 1;
            }
        }
    }
    assert!(stable > 1000 && unstable > 1000, "{stable} stable and {unstable} unstable decisions");
}

/// The plan's check of eight draws at once (`stable_lanes_at`, a draw in
/// each vector lane): each lane's answer is the eigenvalues' and the one
/// at a time check's, at steps around the exact bounds of the draws in the
/// chunk, so that in many chunks some lanes pass and others fail, and
/// with a last chunk of fewer than eight draws; on the hot day's eight
/// nodes and on the conventional pump's four (padded lanes).
#[test]
fn the_step_check_in_lanes_decides_each_draw_as_the_eigenvalues_do() {
    for (sweep, draws) in [("sweeps/certification-hot-day.toml", 203), ("sweeps/conventional-pump.toml", 101)] {
        let p = crate::common::plan(sweep, draws);
        let t_end = p.case.simulation.t_end_s;
        let probes = eha_sweep::integrate::Probes::of(&p.case.schedule, t_end);
        let points = p.case.schedule.probe_points(t_end);
        let exactly = |a: &eha_sweep::model::Affine, h: f64| stable_by_eigenvalues(&points, a, h);
        let systems: Vec<_> = (0..p.total_runs()).map(|i| p.system(&p.params(i))).collect();
        let (mut stable, mut unstable, mut mixed) = (0, 0, 0);
        for (c, chunk) in systems.chunks(eha_sweep::integrate::LANES).enumerate() {
            let mut exact: Vec<f64> =
                chunk.iter().map(|a| eha_sweep::integrate::stable_step_below_at(a, &probes, f64::INFINITY)).collect();
            exact.sort_by(f64::total_cmp);
            let median = exact[exact.len() / 2];
            for frac in [0.5, 0.9, 0.97, 0.99, 0.999, 1.001, 1.01, 1.03, 1.1, 1.5] {
                let h = frac * median;
                let lanes = eha_sweep::integrate::stable_lanes_at(chunk, &probes, h);
                assert_eq!(
                    u16::from(lanes) >> chunk.len(),
                    0,
                    "{sweep}, chunk {c}: a bit beyond its {} draws",
                    chunk.len()
                );
                for (l, a) in chunk.iter().enumerate() {
                    let fast = lanes & (1 << l) != 0;
                    assert_eq!(
                        fast,
                        exactly(a, h),
                        "{sweep}, chunk {c}, lane {l}, h = {h} ({frac} x the median bound)"
                    );
                    assert_eq!(
                        fast,
                        eha_sweep::integrate::is_stable_step_at(a, &probes, h),
                        "{sweep}, chunk {c}, lane {l}"
                    );
                    if fast {
                        stable += 1;
                    } else {
                        unstable += 1;
                    }
                }
                if lanes != 0 && lanes.count_ones() as usize != chunk.len() {
                    mixed += 1;
                }
            }
        }
        let n = 5 * draws / 2;
        assert!(
            stable > n / 2 && unstable > n / 2 && mixed > n / 20,
            "{sweep}: {stable} stable, {unstable} unstable, {mixed} mixed"
        );
    }
}

/// The plan's stability pass reads a draw's matrix coefficients only
/// (`Model::matrix_system`): each bit for bit the whole system's, the
/// constant terms 0; with the oil law, the whole system.
#[test]
fn a_matrix_system_has_the_whole_systems_matrix_coefficients() {
    for sweep in ["sweeps/certification-hot-day.toml", "sweeps/fluid-comparison.toml"] {
        let p = crate::common::plan(sweep, 20);
        let st = p.case.model.structure();
        for i in 0..p.total_runs() {
            let params = p.params(i);
            let (whole, matrix) = (p.case.model.system(&params), p.case.model.matrix_system(&params));
            assert!(std::sync::Arc::ptr_eq(&whole.structure, &matrix.structure));
            for (k, e) in st.entries.iter().enumerate() {
                let expect = if p.case.model.law || (e.col as usize) < st.n { whole.coef[k] } else { 0.0 };
                assert_eq!(matrix.coef[k].to_bits(), expect.to_bits(), "{sweep}, draw {i}, entry {k}");
            }
            assert_eq!(matrix.oil.is_some(), p.case.model.law, "{sweep}");
        }
    }
}

#[test]
fn the_disk_of_the_cheap_bound_lies_in_the_stability_region() {
    // |R| is analytic, so its largest modulus on the disk is on the circle.
    let c = eha_sweep::integrate::RK4_DISK;
    for i in 0..100_000 {
        let th = std::f64::consts::TAU * i as f64 / 100_000.0;
        let z = nalgebra::Complex::new(-c + c * th.cos(), c * th.sin());
        assert!(eha_sweep::integrate::rk4_amplification_sq(z) <= 1.0, "|R|^2 > 1 at {z}");
    }
}

#[test]
fn the_half_disk_of_the_power_bound_lies_in_the_stability_region() {
    // |R| is analytic, so its largest modulus on the half-disk is on its
    // boundary: the arc and the segment of the imaginary axis.
    let r = eha_sweep::integrate::RK4_HALF_DISK;
    for i in 0..=100_000 {
        let th = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / 100_000.0;
        let z = nalgebra::Complex::new(r * th.cos(), r * th.sin());
        assert!(eha_sweep::integrate::rk4_amplification_sq(z) <= 1.0, "|R|^2 > 1 at {z}");
        let y = nalgebra::Complex::new(0.0, r * (2.0 * i as f64 / 100_000.0 - 1.0));
        // On the axis |R|^2 = 1 - y^6/72 + y^8/576 rounds to 1 near 0: the
        // eigenvalue test's tolerance.
        assert!(eha_sweep::integrate::rk4_amplification_sq(y) <= 1.0 + 1e-12, "|R|^2 > 1 at {y}");
    }
    // And it is the largest such radius to three digits: the boundary
    // comes within 0.001 of it.
    let near = (0..=100_000).any(|i| {
        let th = std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / 100_000.0;
        let z = nalgebra::Complex::new((r + 0.001) * th.cos(), (r + 0.001) * th.sin());
        eha_sweep::integrate::rk4_amplification_sq(z) > 1.0
    });
    assert!(near, "the half-disk could be larger than {r}");
}

/// Whether every eigenvalue of `h m` with a negative real part is inside
/// RK4's stability region (what the step check decides).
fn eigen_stable(m: &eha_sweep::model::Matrix, h: f64) -> bool {
    eha_sweep::integrate::eigenvalues(m)
        .iter()
        .all(|&l| l.re >= 0.0 || eha_sweep::integrate::rk4_amplification_sq(l * h) <= 1.0 + 1e-12)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]
    /// The power bound never clears a matrix that has an eigenvalue of
    /// `h A` outside the half-disk, whatever its entries (growth, complex
    /// pairs, far from any thermal network), nor one the eigenvalues find
    /// unstable.
    #[test]
    fn the_power_bound_clears_only_what_the_eigenvalues_clear(
        n in 1usize..12, entries in prop::collection::vec(-3.0f64..3.0, 144), h in 0.01f64..2.0, zeros in 0usize..100,
        scales in prop::collection::vec(-3.0f64..3.0, 12)
    ) {
        let mut m = eha_sweep::model::Matrix::zeros(n);
        for r in 0..n {
            for c in 0..n {
                // Some entries zero, as in a network's sparse matrix.
                m[r][c] = if (r * 12 + c) % 100 < zeros { 0.0 } else { entries[r * 12 + c] };
            }
        }
        // Unscaled, balanced, and with an arbitrary positive similarity.
        let balanced = eha_sweep::integrate::balancing(&m);
        let arbitrary: Vec<f64> = scales[..n].iter().map(|&x| 10f64.powf(x)).collect();
        for d in [None, Some(&balanced[..]), Some(&arbitrary[..])] {
            let fast = eha_sweep::integrate::spectral_radius_clears(&m, h, d);
            prop_assert_eq!(fast, eha_sweep::integrate::spectral_radius_clears_portable(&m, h, d), "this CPU's form and the portable one");
            if fast {
                let rho = eha_sweep::integrate::eigenvalues(&m).iter().map(|l| l.norm()).fold(0.0, f64::max);
                prop_assert!(h * rho <= eha_sweep::integrate::RK4_HALF_DISK, "cleared with h rho = {} ({d:?})", h * rho);
                prop_assert!(eigen_stable(&m, h));
            }
        }
    }
}

/// On the hot day's draws at the plan's test step (`2 dt`) the power
/// bound clears every probe matrix that Gershgorin's discs cannot (the
/// flow loop's fast complex pair), which the eigenvalues had to decide
/// before; and near each draw's exact bound it clears only stable ones.
#[test]
fn the_power_bound_clears_the_hot_days_stiff_probes() {
    let p = crate::common::plan("sweeps/certification-hot-day.toml", 300);
    let points = p.case.schedule.probe_points(p.case.simulation.t_end_s);
    let (mut stiff, mut cleared) = (0, 0);
    for i in 0..p.total_runs() {
        let a = p.system(&p.params(i));
        for sig in &points {
            let m = a.eval(sig);
            let d = eha_sweep::integrate::balancing(&m);
            if eha_sweep::integrate::gershgorin_step(&m) < 0.4 {
                stiff += 1;
                let c = eha_sweep::integrate::spectral_radius_clears(&m, 0.4, Some(&d));
                assert_eq!(c, eha_sweep::integrate::spectral_radius_clears_portable(&m, 0.4, Some(&d)));
                cleared += c as usize;
            }
            let exact = eha_sweep::integrate::stable_step_matrix(&m);
            for frac in [0.9, 0.95, 0.99, 1.001, 1.01, 1.1] {
                let h = frac * exact;
                if eha_sweep::integrate::spectral_radius_clears(&m, h, Some(&d)) {
                    assert!(eigen_stable(&m, h), "draw {i}: cleared at {frac} x the exact bound");
                }
            }
        }
    }
    assert!(stiff > 1000 && cleared == stiff, "{cleared} of {stiff} stiff probe matrices cleared");
}

#[test]
fn the_oil_laws_jacobian_is_the_derivative_of_the_right_hand_side() {
    // Central differences of dT/dt against Affine::jacobian (and its form
    // from group matrices shared over states, which the plan's probes use)
    // at a state where every node has its own temperature, the film
    // factors on (n_film != 0), at every probe point of the mission.
    let path = crate::common::root().join("sweeps/fluid-comparison.toml");
    let (mut case, _) =
        eha_sweep::jobs::sweep::load_sweep(&path, &eha_sweep::jobs::sweep::Overrides::default()).unwrap();
    *case.params.get_mut("n_film").unwrap() = 0.4;
    let aff = case.system(&case.params);
    assert!(!aff.is_affine());
    let n = aff.n;
    let t: Vec<f64> = (0..n).map(|k| to_kelvin(45.0 + 4.0 * k as f64)).collect();
    for s in &case.probes.signals {
        let j = aff.jacobian(s, &t);
        assert_eq!(aff.jacobian_with(&aff.group_matrices(s), &t), j, "the shared group matrices give the same bits");
        for col in 0..n {
            let h = 1e-3;
            let (mut up, mut down) = (t.clone(), t.clone());
            up[col] += h;
            down[col] -= h;
            let (fu, fd) = (aff.rhs(s, &up), aff.rhs(s, &down));
            for k in 0..n {
                let fdiff = (fu[k] - fd[k]) / (2.0 * h);
                let scale = (0..n).map(|c| j[k][c].abs()).fold(1e-12, f64::max);
                assert!(
                    (fdiff - j[k][col]).abs() <= 1e-5 * scale,
                    "d(dT_{k}/dt)/dT_{col}: {} analytic, {fdiff} by differences",
                    j[k][col]
                );
            }
        }
        assert!((0..n).all(|k| j[k][n] == 0.0), "the constant column is zero");
    }
}
