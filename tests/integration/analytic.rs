//! Cases with known exact answers, run on every backend: the throughput
//! CPU kernel, the scalar reference and the GPU (llvmpipe in CI). Each
//! backend is held to its own precision (f64 RK4 on the CPU, f32 on the
//! GPU), the same cases for all.

use crate::common::shared_gpu;
use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::reference::ReferenceBackend;
use eha_sweep::engine::{Backend, ChunkJob, VariantOutput};
use eha_sweep::input::reference::paper_fig6;
use eha_sweep::integrate::{steady_state, TimeGrid};
use eha_sweep::model::params::to_kelvin;
use eha_sweep::model::schedule::{sig, Channels, Schedule, NSIG};
use eha_sweep::model::{Affine, ModelKind, COLS, MAX_NODES};

/// Every backend with the tolerance (K) it is held to on these cases.
fn backends() -> Vec<(&'static dyn Backend, f64)> {
    let mut out: Vec<(&'static dyn Backend, f64)> = vec![(&CpuBackend, 1e-6), (&ReferenceBackend, 1e-6)];
    if let Some(g) = shared_gpu() {
        out.push((g, 5e-3));
    }
    out
}

fn run(
    b: &dyn Backend,
    sys: &[Affine],
    t0: &[f64],
    sched: &Schedule,
    grid: &TimeGrid,
    limits: &[(usize, f64)],
) -> Vec<VariantOutput> {
    let job = ChunkJob { systems: sys, t0, schedule: sched, grid, band_steps: &[], limits };
    let out = b.run(&job).unwrap();
    assert_eq!(out.len(), sys.len());
    for o in &out {
        assert!(o.failure.is_none(), "{}: {:?}", b.name(), o.failure);
    }
    out
}

/// An affine system whose every term multiplies the constant signal, plus
/// `ta` terms multiplying the ambient-offset signal.
fn custom(n: usize, fill: impl Fn(&mut [[f64; COLS]; MAX_NODES], &mut [[f64; COLS]; MAX_NODES])) -> Affine {
    let mut coef = [[[0.0; COLS]; MAX_NODES]; NSIG];
    let (one, rest) = coef.split_at_mut(sig::ONE + 1);
    fill(&mut one[sig::ONE], &mut rest[sig::TA - sig::ONE - 1]);
    Affine { kind: ModelKind::Eha, n, coef, capacity: [1.0; MAX_NODES], oil: None }
}

#[test]
fn uncoupled_nodes_decay_exponentially() {
    // dT_k/dt = -l_k (T_k - T_a): T_k(t) = T_a + (T_0 - T_a) exp(-l_k t).
    let ta = 300.0;
    let rates = [0.5, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005, 0.001];
    let sys = custom(MAX_NODES, |a, _| {
        for k in 0..MAX_NODES {
            a[k][k] = -rates[k];
            a[k][MAX_NODES] = rates[k] * ta;
        }
    });
    let sched = Schedule::constant();
    let grid = TimeGrid::new(&sched, 100.0, 0.05);
    for (b, tol) in backends() {
        let out = run(b, std::slice::from_ref(&sys), &[380.0], &sched, &grid, &[]);
        for k in 0..MAX_NODES {
            let exact = ta + 80.0 * (-rates[k] * 100.0f64).exp();
            assert!((out[0].last[k] - exact).abs() < tol, "{} node {k}: {} vs {exact}", b.name(), out[0].last[k]);
            // The peak of a decay is the start.
            assert_eq!(out[0].peak[k], 380.0, "{}", b.name());
            assert_eq!(out[0].t_peak[k], 0.0, "{}", b.name());
        }
    }
}

#[test]
fn first_crossing_lands_on_the_step_after_the_exact_time() {
    // Two heating nodes, T_k(t) = 380 - 80 exp(-l_k t) from 300 K: node 0
    // crosses 350 K at t* = ln(80/30)/l_0; node 1 never reaches 390 K.
    let rates = [0.05, 0.2];
    let sys = custom(2, |a, _| {
        for k in 0..2 {
            a[k][k] = -rates[k];
            a[k][MAX_NODES] = rates[k] * 380.0;
        }
    });
    let sched = Schedule::constant();
    let h = 0.05;
    let grid = TimeGrid::new(&sched, 60.0, h);
    let t_star = (80.0f64 / 30.0).ln() / rates[0];
    for (b, _) in backends() {
        let out = run(b, std::slice::from_ref(&sys), &[300.0], &sched, &grid, &[(0, 350.0), (1, 390.0)]);
        let t = out[0].cross[0].unwrap_or_else(|| panic!("{}: never crossed", b.name()));
        assert!(t >= t_star - 1e-6 && t < t_star + h + 1e-6, "{}: crossed at {t}, exact {t_star}", b.name());
        assert_eq!(out[0].cross[1], None, "{}", b.name());
        // A limit below the start is crossed at t = 0.
        let out = run(b, std::slice::from_ref(&sys), &[360.0], &sched, &grid, &[(0, 350.0), (1, 390.0)]);
        assert_eq!(out[0].cross, vec![Some(0.0), None], "{}", b.name());
    }
}

#[test]
fn ambient_ramp_is_followed_exactly() {
    // dT/dt = -l (T - T_a - r t): T(t) = T_a + r t - r/l + (T_0 - T_a + r/l) exp(-l t),
    // through the schedule's T_a_offset channel (a constant Jacobian with a
    // constant term that moves in time: the step maps' c1 term).
    let (l, ta, r) = (0.02, 300.0, 0.05);
    let sys = custom(1, |a, b_ta| {
        a[0][0] = -l;
        a[0][MAX_NODES] = l * ta;
        b_ta[0][MAX_NODES] = l;
    });
    let t_end = 200.0;
    let sched = Schedule {
        time_s: vec![0.0, t_end],
        omega_frac: vec![1.0, 1.0],
        p_high_frac: vec![1.0, 1.0],
        phi_frac: vec![1.0, 1.0],
        t_a_offset: vec![0.0, r * t_end],
    };
    let grid = TimeGrid::new(&sched, t_end, 0.1);
    let t0 = 320.0;
    let exact = ta + r * t_end - r / l + (t0 - ta + r / l) * (-l * t_end).exp();
    for (b, tol) in backends() {
        let out = run(b, std::slice::from_ref(&sys), &[t0], &sched, &grid, &[]);
        assert!((out[0].last[0] - exact).abs() < tol, "{}: {} vs {exact}", b.name(), out[0].last[0]);
    }
}

#[test]
fn both_models_match_their_matrix_exponential() {
    // At a constant operating point T(t) = T_ss + exp(A t) (T_0 - T_ss).
    let p = paper_fig6();
    for kind in ModelKind::ALL {
        let a = Affine::new(kind, &p);
        let n = a.n;
        assert_eq!(n, kind.node_count());
        let m = a.eval(&Channels::NOMINAL.signals());
        let am = nalgebra::DMatrix::from_fn(n, n, |i, j| m[i][j]);
        let ss = steady_state(&m, n).unwrap();
        let t0 = to_kelvin(p.T_0);
        let t = 300.0;
        let exact = (am * t).exp() * nalgebra::DVector::from_fn(n, |i, _| t0 - ss[i]);
        let sched = Schedule::constant();
        let grid = TimeGrid::new(&sched, t, 0.2);
        for (b, tol) in backends() {
            let out = run(b, std::slice::from_ref(&a), &[t0], &sched, &grid, &[]);
            for k in 0..n {
                let want = ss[k] + exact[k];
                // RK4 at 0.2 s against the exponential: a step-size error of
                // about 1e-4 K on the fast oil modes, on every backend.
                assert!(
                    (out[0].last[k] - want).abs() < 2e-3 + tol,
                    "{} {kind:?} node {k}: {} vs {want}",
                    b.name(),
                    out[0].last[k]
                );
            }
        }
    }
}
