//! Cases with known exact answers, written as small thermal networks and
//! run on every backend: the throughput CPU kernel, the scalar reference
//! and the GPU (llvmpipe in CI). Each backend is held to its own precision
//! (f64 RK4 on the CPU, f32 on the GPU), the same cases for all.

use crate::common::{network_case, paper, shared_gpu};
use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::reference::ReferenceBackend;
use eha_sweep::engine::{Backend, ChunkJob, VariantOutput};
use eha_sweep::input::case::Case;
use eha_sweep::integrate::{steady_state, TimeGrid};
use eha_sweep::model::schedule::Schedule;

/// Every backend with the tolerance (K) it is held to on these cases.
fn backends() -> Vec<(Box<dyn Backend>, f64)> {
    let mut out: Vec<(Box<dyn Backend>, f64)> = vec![
        (Box::new(CpuBackend::default()), 1e-6),
        (Box::new(CpuBackend::portable()), 1e-6),
        (Box::new(ReferenceBackend), 1e-6),
    ];
    if shared_gpu().is_some() {
        out.push((Box::new(GpuRef), 5e-3));
    }
    out
}

/// The shared GPU backend behind a box.
struct GpuRef;

impl Backend for GpuRef {
    fn name(&self) -> &'static str {
        "gpu"
    }
    fn adapter(&self) -> String {
        shared_gpu().unwrap().adapter()
    }
    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, eha_sweep::engine::BackendError> {
        shared_gpu().unwrap().run(job)
    }
}

/// The case's nominal variant from `y0` through `b` on `grid`.
fn run(b: &dyn Backend, case: &Case, y0: &[f64], grid: &TimeGrid, limits: &[(usize, f64)]) -> VariantOutput {
    let sys = [case.system(&case.params)];
    let job = ChunkJob { systems: &sys, y0, schedule: &case.schedule, grid, band_steps: &[], limits };
    let mut out = b.run(&job).unwrap();
    assert_eq!(out.len(), 1);
    let o = out.remove(0);
    assert!(o.failure.is_none(), "{}: {:?}", b.name(), o.failure);
    o
}

/// `n` solid nodes of capacity 1 J/K, each joined to a boundary at `T_a`
/// (a temperature channel with an offset schedule) by conductance `l_k`.
fn decay_network(n: usize, rates: &[f64]) -> String {
    let mut s = String::from(
        "name = \"decay\"\n[parameters]\nT_0 = { value = 20.0, unit = \"C\" }\nT_a = { value = 26.85, unit = \"C\" }\n",
    );
    for (k, r) in rates.iter().enumerate().take(n) {
        s.push_str(&format!("l{k} = {r:?}\n"));
    }
    s.push_str("[channels]\nT_a = { nominal = \"T_a\", schedule = \"offset\" }\n");
    s.push_str("[[boundary]]\nid = \"air\"\ntemperature = \"T_a\"\n");
    for k in 0..n {
        s.push_str(&format!("[[node]]\nid = \"n{k}\"\nkind = \"solid\"\ncapacity = \"1\"\n"));
        s.push_str(&format!("[[conductance]]\na = \"n{k}\"\nb = \"air\"\nvalue = \"l{k}\"\n"));
    }
    s
}

#[test]
fn uncoupled_nodes_decay_exponentially() {
    // dT_k/dt = -l_k (T_k - T_a): T_k(t) = T_a + (T_0 - T_a) exp(-l_k t).
    let rates = [0.5, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005, 0.001];
    let (case, _dir) = network_case(&decay_network(rates.len(), &rates), "[simulation]\nt_end_s = 100.0\n");
    let ta = 300.0;
    let grid = TimeGrid::new(&case.schedule, 100.0, 0.05);
    for (b, tol) in backends() {
        let out = run(b.as_ref(), &case, &vec![380.0; rates.len()], &grid, &[]);
        for k in 0..rates.len() {
            let exact = ta + 80.0 * (-rates[k] * 100.0f64).exp();
            assert!((out.last[k] - exact).abs() < tol, "{} node {k}: {} vs {exact}", b.name(), out.last[k]);
            // The peak of a decay is the start.
            assert_eq!(out.peak[k], 380.0, "{}", b.name());
            assert_eq!(out.t_peak[k], 0.0, "{}", b.name());
        }
    }
}

#[test]
fn first_crossing_lands_on_the_step_after_the_exact_time() {
    // Two heating nodes, T_k(t) = 380 - 80 exp(-l_k t) from 300 K: node 0
    // crosses 350 K at t* = ln(80/30)/l_0; node 1 never reaches 390 K.
    let rates = [0.05, 0.2];
    let net = decay_network(2, &rates).replace("value = 26.85", "value = 106.85");
    let (case, _dir) = network_case(&net, "[simulation]\nt_end_s = 60.0\n");
    let h = 0.05;
    let grid = TimeGrid::new(&case.schedule, 60.0, h);
    let t_star = (80.0f64 / 30.0).ln() / rates[0];
    for (b, _) in backends() {
        let out = run(b.as_ref(), &case, &[300.0; 2], &grid, &[(0, 350.0), (1, 390.0)]);
        let t = out.cross[0].unwrap_or_else(|| panic!("{}: never crossed", b.name()));
        assert!(t >= t_star - 1e-6 && t < t_star + h + 1e-6, "{}: crossed at {t}, exact {t_star}", b.name());
        assert_eq!(out.cross[1], None, "{}", b.name());
        // A limit below the start is crossed at t = 0.
        let out = run(b.as_ref(), &case, &[360.0; 2], &grid, &[(0, 350.0), (1, 390.0)]);
        assert_eq!(out.cross, vec![Some(0.0), None], "{}", b.name());
    }
}

#[test]
fn ambient_ramp_is_followed_exactly() {
    // dT/dt = -l (T - T_a - r t): T(t) = T_a + r t - r/l + (T_0 - T_a + r/l) exp(-l t),
    // through the schedule's T_a_offset column (a constant Jacobian with a
    // constant term that moves in time: the step maps' c1 term).
    let (l, ta, r) = (0.02, 300.0, 0.05);
    let t_end = 200.0;
    let case_text = format!(
        "[simulation]\nt_end_s = {t_end:?}\n[schedule]\ntime_s = [0.0, {t_end:?}]\nT_a_offset = [0.0, {:?}]\n",
        r * t_end
    );
    let (case, _dir) = network_case(&decay_network(1, &[l]), &case_text);
    let grid = TimeGrid::new(&case.schedule, t_end, 0.1);
    let t0 = 320.0;
    let exact = ta + r * t_end - r / l + (t0 - ta + r / l) * (-l * t_end).exp();
    for (b, tol) in backends() {
        let out = run(b.as_ref(), &case, &[t0], &grid, &[]);
        assert!((out.last[0] - exact).abs() < tol, "{}: {} vs {exact}", b.name(), out.last[0]);
    }
}

#[test]
fn both_models_match_their_matrix_exponential() {
    // At a constant operating point T(t) = T_ss + exp(A t) (T_0 - T_ss).
    let eha = paper();
    let conv = {
        let (m, p, s) = eha.conventional().unwrap();
        (m, p, s)
    };
    let cases = [(eha.model.clone(), eha.params.clone()), (conv.0, conv.1)];
    for (model, p) in cases {
        let a = model.system(&p);
        let n = a.n;
        let sched = Schedule::constant(model.net.basis.clone());
        let m = a.eval(&sched.signals(0.0));
        let am = nalgebra::DMatrix::from_fn(n, n, |i, j| m[i][j]);
        let ss = steady_state(&m).unwrap();
        let t0 = model.t0_k(&p);
        let t = 300.0;
        let exact = (am * t).exp() * nalgebra::DVector::from_fn(n, |i, _| t0 - ss[i]);
        let grid = TimeGrid::new(&sched, t, 0.2);
        for (b, tol) in backends() {
            let sys = [a.clone()];
            let y0 = vec![t0; n];
            let job = ChunkJob { systems: &sys, y0: &y0, schedule: &sched, grid: &grid, band_steps: &[], limits: &[] };
            let out = b.run(&job).unwrap().remove(0);
            for k in 0..n {
                let want = ss[k] + exact[k];
                // RK4 at 0.2 s against the exponential: a step-size error of
                // about 1e-4 K on the fast oil modes, on every backend.
                assert!(
                    (out.last[k] - want).abs() < 2e-3 + tol,
                    "{} {} node {k}: {} vs {want}",
                    b.name(),
                    model.name(),
                    out.last[k]
                );
            }
        }
    }
}
