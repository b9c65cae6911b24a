//! Tests that fail if the physics breaks: energy balance, steady state,
//! convergence order, stability bound, limiting cases.

use eha_sweep::input::reference::paper_fig6;
use eha_sweep::integrate::{integrate, stable_step, steady_state, TimeGrid};
use eha_sweep::model::params::{to_kelvin, Params};
use eha_sweep::model::schedule::{Channels, Schedule};
use eha_sweep::model::{eha_power_balance, Affine, ModelKind, MAX_NODES};
use proptest::prelude::*;

fn y0(p: &Params, n: usize) -> [f64; MAX_NODES] {
    let mut y = [0.0; MAX_NODES];
    y[..n].fill(to_kelvin(p.T_0));
    y
}

fn run(p: &Params, sched: &Schedule, t_end: f64, dt: f64) -> [f64; MAX_NODES] {
    let a = Affine::eha(p);
    integrate(&a, sched, &TimeGrid::new(sched, t_end, dt), y0(p, 8), |_, _, _| {}).unwrap().last
}

fn steady(p: &Params) -> [f64; MAX_NODES] {
    let a = Affine::eha(p);
    steady_state(&a.eval(&Channels::NOMINAL.signals()), 8).unwrap()
}

/// The residual bound of MODEL.md: 0.5 % of the shaft power.
const BALANCE_TOL: f64 = 5e-3;

#[test]
fn steady_energy_balance_reference() {
    let p = paper_fig6();
    let ss = steady(&p);
    let b = eha_power_balance(&p, &Affine::eha(&p), &Channels::NOMINAL, &ss);
    assert!(b.stored.abs() < 1e-9 * b.shaft, "steady state stores {} W", b.stored);
    let r = (b.shaft - b.load - b.to_ambient) / b.shaft;
    assert!(r.abs() < BALANCE_TOL, "residual {r}");
    // The residual is second order but not zero: the model evaluates
    // 1 - alpha_p*T at each path's mean temperature. It is of the size
    // alpha_p*dp*Q*DeltaT/2 (MODEL.md); check that it is there and small.
    assert!(r.abs() > 1e-7, "a zero residual means the alpha_p terms are missing");
}

/// A valid parameter set drawn around the reference (every value within a
/// factor of two, efficiencies and shares in their ranges).
fn arb_params() -> impl Strategy<Value = Params> {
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
            let mut p = paper_fig6();
            for (k, s) in keys.iter().zip(scales) {
                *p.get_mut(k).unwrap() *= s;
            }
            p.eta_v = eta_v;
            p.eta_hm = eta_hm;
            p.phi = phi;
            p.f_dry = f_dry;
            p.leak_split = split;
            p.p_high = p_high;
            p.T_a = t_a;
            p.T_0 = t_a;
            p
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn steady_energy_balance_random(p in arb_params()) {
        prop_assume!(p.validate().is_ok());
        let ss = steady(&p);
        let b = eha_power_balance(&p, &Affine::eha(&p), &Channels::NOMINAL, &ss);
        let r = (b.shaft - b.load - b.to_ambient) / b.shaft;
        prop_assert!(r.abs() < BALANCE_TOL, "residual {r} for {p:?}");
    }
}

#[test]
fn transient_energy_balance_every_step() {
    let p = paper_fig6();
    let a = Affine::eha(&p);
    let sched = Schedule::constant();
    let grid = TimeGrid::new(&sched, 3600.0, 0.2);
    let mut worst: f64 = 0.0;
    let mut steps = 0;
    integrate(&a, &sched, &grid, y0(&p, 8), |_, _, y| {
        let b = eha_power_balance(&p, &a, &Channels::NOMINAL, y);
        worst = worst.max((b.residual() / b.shaft).abs());
        steps += 1;
    })
    .unwrap();
    assert_eq!(steps, 18000);
    assert!(worst < BALANCE_TOL, "worst residual {worst}");
}

#[test]
fn long_time_state_equals_steady_solve() {
    let p = paper_fig6();
    let end = run(&p, &Schedule::constant(), 4.0 * 3600.0, 0.2);
    let ss = steady(&p);
    for k in 0..8 {
        assert!((end[k] - ss[k]).abs() < 0.01, "node {k}: {} vs {}", end[k], ss[k]);
    }
}

fn order_ratio(p: &Params, sched: &Schedule, t_end: f64) -> Vec<f64> {
    let reference = run(p, sched, t_end, 0.1 / 32.0);
    let err = |dt: f64| {
        let y = run(p, sched, t_end, dt);
        (0..8).map(|k| (y[k] - reference[k]).abs()).fold(0.0, f64::max)
    };
    let e: Vec<f64> = [0.1, 0.05, 0.025].iter().map(|&h| err(h)).collect();
    vec![e[0] / e[1], e[1] / e[2]]
}

#[test]
fn rk4_converges_at_order_four() {
    let p = paper_fig6();
    for r in order_ratio(&p, &Schedule::constant(), 5.0) {
        assert!((12.0..20.0).contains(&r), "halving the step cut the error by {r}, not about 16");
    }
}

#[test]
fn rk4_keeps_order_four_on_a_schedule() {
    // The grid lands on every knot, so the ramps do not cost order.
    let p = paper_fig6();
    let sched = Schedule {
        time_s: vec![0.0, 7.3, 21.1, 40.0],
        omega_frac: vec![0.2, 1.0, 0.6, 0.6],
        p_high_frac: vec![0.3, 1.0, 0.5, 0.8],
        phi_frac: vec![1.0, 1.0, 0.9, 1.0],
        t_a_offset: vec![0.0, -5.0, -20.0, -20.0],
    };
    for r in order_ratio(&p, &sched, 30.0) {
        assert!((12.0..20.0).contains(&r), "halving the step cut the error by {r}, not about 16");
    }
}

#[test]
fn stability_bound_is_sharp() {
    let p = paper_fig6();
    let sched = Schedule::constant();
    let h = stable_step(&Affine::eha(&p), &sched, 100.0);
    assert!(h > 0.3 && h < 1.0, "bound {h}");
    // Just below the bound the integration stays bounded; just above it the
    // fastest mode grows without limit.
    let below = run(&p, &sched, 2000.0, 0.98 * h);
    assert!(below.iter().take(8).all(|v| v.is_finite() && *v < 500.0));
    let a = Affine::eha(&p);
    let above = integrate(&a, &sched, &TimeGrid::new(&sched, 20000.0, 1.05 * h), y0(&p, 8), |_, _, _| {});
    match above {
        Err(_) => {}
        Ok(e) => assert!(e.peak.iter().take(8).any(|v| *v > 1e3), "1.05x the bound did not diverge"),
    }
}

#[test]
fn ideal_machine_keeps_nodes_at_ambient() {
    let mut p = paper_fig6();
    p.eta_v = 1.0;
    p.eta_hm = 1.0;
    p.phi = 1.0;
    p.T_a = 20.0;
    // Without expansion every node sits exactly at ambient.
    let mut q = p;
    q.alpha_p = 0.0;
    let ss = steady(&q);
    for k in 0..8 {
        assert!((ss[k] - to_kelvin(20.0)).abs() < 1e-6, "node {k}: {}", ss[k]);
    }
    // With expansion the outlet carries the compression heating of the
    // liquid, alpha_p*T*dp/(rho*c_p) (about 3.5 K), which the cylinder's
    // throttling against the load takes back: the net heat to ambient is
    // within the residual of zero and no node leaves ambient by more than
    // that compression heating.
    let ss = steady(&p);
    let b = eha_power_balance(&p, &Affine::eha(&p), &Channels::NOMINAL, &ss);
    assert!(b.to_ambient.abs() < BALANCE_TOL * b.shaft, "heat to ambient {} W", b.to_ambient);
    let bound = p.alpha_p * to_kelvin(25.0) * (p.p_high - p.p_low) / (p.rho * p.c_p);
    for k in 0..8 {
        assert!((ss[k] - to_kelvin(20.0)).abs() <= bound, "node {k}: {} K from ambient", ss[k] - to_kelvin(20.0));
    }
}

#[test]
fn no_flow_decays_monotonically_to_ambient() {
    let mut p = paper_fig6();
    p.omega = 0.0;
    p.T_0 = 90.0;
    p.T_a = 20.0;
    let a = Affine::eha(&p);
    let sched = Schedule::constant();
    let ta = to_kelvin(p.T_a);
    let mut prev = y0(&p, 8);
    integrate(&a, &sched, &TimeGrid::new(&sched, 40.0 * 3600.0, 1.0), prev, |_, _, y| {
        for k in 0..8 {
            assert!(y[k] <= prev[k] + 1e-12, "node {k} rose");
            assert!(y[k] >= ta - 1e-9, "node {k} fell below ambient");
        }
        prev = *y;
    })
    .unwrap();
    // Nodes with a path to ambient reach it; the two pump chambers have no
    // wall in MODEL.md, so without flow they keep their heat.
    use eha_sweep::model::eha::*;
    for k in [LEAKAGE, PUMP_SHELL, ACC, ACC_SHELL, CYL, CYL_SHELL] {
        assert!(prev[k] - ta < 0.5, "node {k} still {} K above ambient", prev[k] - ta);
    }
    for k in [INLET, OUTLET] {
        assert!((prev[k] - to_kelvin(90.0)).abs() < 1e-9);
    }
}

#[test]
fn conventional_pump_inlet_mixes_tank_and_internal_leakage() {
    // Steady inlet of seed Eq. 13: the tank supply (Q - Q_il at T_in) mixes
    // with the internal leakage from the outlet.
    let p = paper_fig6();
    let a = Affine::new(ModelKind::Conventional, &p);
    let ss = steady_state(&a.eval(&Channels::NOMINAL.signals()), 4).unwrap();
    let d = a.rhs(&Channels::NOMINAL.signals(), &ss);
    assert!(d[..4].iter().all(|v| v.abs() < 1e-9));
    assert!(ss[0] > to_kelvin(p.T_in) && ss[0] < to_kelvin(p.T_in) + 1.0);
    assert!(ss[1] > ss[0]);
}

/// Mass balance per node on the very list of flows the equations were
/// assembled from: what flows into each node flows out of it, and what
/// enters the model from outside leaves it again.
#[test]
fn every_node_passes_on_the_oil_it_receives() {
    let base = paper_fig6();
    // Several operating points: leakage split and efficiency move the flows.
    for (eta_v, split) in [(0.92, 0.8), (0.75, 0.3), (1.0, 0.5), (0.6, 1.0), (0.9, 0.0)] {
        let mut p = base;
        p.eta_v = eta_v;
        p.leak_split = split;
        for kind in ModelKind::ALL {
            let flows = eha_sweep::model::flows(kind, &p);
            let q = p.D * p.omega;
            for k in 0..kind.node_count() {
                let inflow: f64 = flows.iter().filter(|f| f.to == Some(k)).map(|f| f.q).sum();
                let outflow: f64 = flows.iter().filter(|f| f.from == Some(k)).map(|f| f.q).sum();
                assert!(
                    (inflow - outflow).abs() <= 1e-12 * q,
                    "{kind:?} eta_v {eta_v} split {split}: node {} takes in {inflow} m^3/s, passes on {outflow}",
                    kind.nodes()[k]
                );
            }
            let from_outside: f64 = flows.iter().filter(|f| f.from.is_none()).map(|f| f.q).sum();
            let to_outside: f64 = flows.iter().filter(|f| f.to.is_none()).map(|f| f.q).sum();
            assert!((from_outside - to_outside).abs() <= 1e-12 * q, "{kind:?}: {from_outside} in, {to_outside} out");
            assert!(flows.iter().all(|f| f.from != f.to && f.q >= 0.0), "{kind:?}: {flows:?}");
            if kind == ModelKind::Eha {
                assert_eq!(from_outside, 0.0, "the EHA's loop is closed");
            }
        }
    }
}

/// A schedule of 2 to 5 knots over 600 s, every channel moving.
fn arb_schedule() -> impl Strategy<Value = Schedule> {
    (2usize..6).prop_flat_map(|n| {
        (
            proptest::collection::vec(0.0f64..1.2, n),
            proptest::collection::vec(0.2f64..1.2, n),
            proptest::collection::vec(0.5f64..1.0, n),
            proptest::collection::vec(-20.0f64..20.0, n),
        )
            .prop_map(move |(w, p, f, ta)| Schedule {
                time_s: (0..n).map(|i| 600.0 * i as f64 / (n - 1) as f64).collect(),
                omega_frac: w,
                p_high_frac: p,
                phi_frac: f,
                t_a_offset: ta,
            })
    })
}

/// The exact decision: every eigenvalue of every probe matrix inside
/// RK4's stability region at step `h`.
fn exactly_stable(a: &Affine, s: &Schedule, h: f64) -> bool {
    s.probe_points(600.0).iter().all(|ch| {
        let m = a.eval(&ch.signals());
        eha_sweep::integrate::eigenvalues(&m, a.n)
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
        p in arb_params(), s in arb_schedule(), frac in 0.05f64..3.0, conventional in any::<bool>()
    ) {
        prop_assume!(p.validate().is_ok());
        let kind = if conventional { ModelKind::Conventional } else { ModelKind::Eha };
        let a = Affine::new(kind, &p);
        for ch in s.probe_points(600.0) {
            let m = a.eval(&ch.signals());
            let g = eha_sweep::integrate::gershgorin_step(&m, a.n);
            let exact = eha_sweep::integrate::stable_step_matrix(&m, a.n);
            prop_assert!(g <= exact, "Gershgorin {g} above the exact {exact} at {ch:?}");
        }
        let exact = stable_step(&a, &s, 600.0);
        prop_assert!(eha_sweep::integrate::stable_step_lower_bound(&a, &s, 600.0) <= exact);
        // Around the bound, where the decision is close.
        let h = frac * exact.min(10.0);
        prop_assert_eq!(eha_sweep::integrate::is_stable_step(&a, &s, 600.0, h), exactly_stable(&a, &s, h), "h = {}", h);
        prop_assert_eq!(eha_sweep::integrate::check_step(&a, &s, 600.0, h).is_ok(), exactly_stable(&a, &s, h));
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
