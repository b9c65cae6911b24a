//! The throughput kernel against the reference RK4: same results, on a
//! constant operating point and on a mission with ramps, any block padding,
//! and the same bits on every instruction set.

use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::plan::{Plan, Shard};
use eha_sweep::engine::reference::ReferenceBackend;
use eha_sweep::engine::{Backend, ChunkJob, VariantOutput};

use crate::common::{outputs, plan};

fn assert_close(a: &[VariantOutput], b: &[VariantOutput], tol: f64) {
    assert_eq!(a.len(), b.len());
    for (v, (x, y)) in a.iter().zip(b).enumerate() {
        for k in 0..x.peak.len() {
            assert!((x.peak[k] - y.peak[k]).abs() < tol, "variant {v} node {k} peak {} vs {}", x.peak[k], y.peak[k]);
            assert!((x.last[k] - y.last[k]).abs() < tol, "variant {v} node {k} final");
        }
        assert_eq!(x.cross, y.cross, "variant {v} crossing times");
        assert_eq!(x.bands.len(), y.bands.len());
        for (p, q) in x.bands.iter().zip(&y.bands) {
            assert!((p - q).abs() < 1e-3, "variant {v} band {p} vs {q}");
        }
    }
}

#[test]
fn constant_operating_point_matches_the_reference() {
    // 13 variants: one full block of 8 and a padded block of 5.
    let p = plan("tests/fixtures/small-sweep.toml", 13);
    let fast = outputs(&p, &CpuBackend::default());
    let reference = outputs(&p, &ReferenceBackend);
    assert_close(&fast, &reference, 1e-9);
}

#[test]
fn mission_with_ramps_matches_the_reference() {
    let p = plan("sweeps/certification-hot-day.toml", 11);
    let fast = outputs(&p, &CpuBackend::default());
    let reference = outputs(&p, &ReferenceBackend);
    assert_close(&fast, &reference, 1e-9);
}

/// The CPU backend on this CPU's instruction set and on the portable path
/// give the same bits for `samples` variants of `file`.
fn same_bits_on_every_instruction_set(file: &str, samples: u64) {
    let p = plan(file, samples);
    let native = outputs(&p, &CpuBackend::default());
    let portable = outputs(&p, &CpuBackend::portable());
    assert_eq!(native, portable, "{file}: simd level {}", eha_sweep::engine::cpu::simd_level());
    // The AVX2 kernels too, where this CPU has AVX-512 (else they are the
    // native or the portable ones again).
    let avx2 = outputs(&p, &CpuBackend::avx2());
    assert_eq!(avx2, portable, "{file}: the AVX2 kernels");
}

#[test]
fn every_instruction_set_gives_the_same_bits() {
    same_bits_on_every_instruction_set("tests/fixtures/small-sweep.toml", 16);
}

#[test]
fn exact_integrator_agrees_with_fine_rk4() {
    // integrator = "exact": the exponential map at the output resolution on
    // constant-Jacobian stretches, RK4 on ramps. Against RK4 at a quarter of
    // the automatic step, on the reference case and on the mission.
    for (file, tol) in [("tests/fixtures/small-sweep.toml", 1e-6), ("sweeps/certification-hot-day.toml", 1e-6)] {
        let mut fine = plan(file, 9);
        let mut case = fine.case.clone();
        case.simulation.dt_s = Some(fine.dt / 4.0);
        fine = Plan::new(case.clone(), fine.spec.clone(), Shard::WHOLE).unwrap();
        case.simulation.integrator = eha_sweep::input::case::Integrator::Exact;
        case.simulation.dt_s = None;
        let exact = Plan::new(case, fine.spec.clone(), Shard::WHOLE).unwrap();
        assert!(exact.steps() * 10 < fine.steps(), "{file}: exact {} steps, rk4 {}", exact.steps(), fine.steps());
        let a = outputs(&exact, &CpuBackend::default());
        let b = outputs(&fine, &ReferenceBackend);
        let c = outputs(&exact, &ReferenceBackend);
        for v in 0..a.len() {
            for k in 0..a[v].last.len() {
                assert!(
                    (a[v].last[k] - b[v].last[k]).abs() < tol,
                    "{file} variant {v} node {k}: {} vs {}",
                    a[v].last[k],
                    b[v].last[k]
                );
                // The reference integrator steps exact stretches the same way.
                assert!((a[v].last[k] - c[v].last[k]).abs() < 1e-9);
            }
        }
    }
}

/// A schedule on which every channel moves all the time: every step goes
/// through the vectorised ramp kernel, which sums the reference's terms in
/// the reference's order with each product fused into its sum, so the
/// results agree within the rounding of the stage sums (the peaks and
/// finals within 1e-9 K, the first crossings to the step).
#[test]
fn the_ramp_kernel_is_the_reference_within_rounding() {
    use eha_sweep::integrate::TimeGrid;
    let p = plan("tests/fixtures/small-sweep.toml", 13);
    let sched = crate::common::every_channel_ramps();
    let n = p.total_runs();
    let params: Vec<_> = (0..n).map(|i| p.params(i)).collect();
    let systems: Vec<_> = params.iter().map(|q| p.system(q)).collect();
    assert!((0..3).all(|s| !systems[0].step_map_on(&sched, s)));
    let grid = TimeGrid::new(&sched, 600.0, 0.2);
    let samples = grid.sample_steps(30.0);
    let conv: Vec<_> =
        params.iter().map(|q| p.case.conventional_for(q).unwrap()).map(|(m, q, _)| m.system(&q)).collect();
    let conv_sched = crate::common::columns_for(&p.case.conventional_for(&p.case.params).unwrap().0, &sched);
    for (sys, sched, limits) in
        [(&systems, &sched, vec![(1usize, 330.0), (7, 320.0)]), (&conv, &conv_sched, vec![(3usize, 300.0)])]
    {
        let y0: Vec<f64> = params.iter().flat_map(|q| vec![p.case.model.t0_k(q); sys[0].n]).collect();
        let job =
            ChunkJob { systems: sys, y0: &y0, schedule: sched, grid: &grid, band_steps: &samples, limits: &limits };
        let fast = CpuBackend::default().run(&job).unwrap();
        let reference = ReferenceBackend.run(&job).unwrap();
        assert_close(&fast, &reference, 1e-9);
        // Not a test that cannot fail: the fused sums do round differently.
        assert_ne!(fast, reference, "the ramp kernel no longer fuses its sums: tighten this test");
    }
    // And the hot-day mission (ramps between constant stretches) to 1e-9 K
    // on every instruction set: see the tests above.
}

#[test]
fn every_instruction_set_gives_the_same_bits_on_a_mission() {
    // The constant stretches and the ramps (both kernels).
    same_bits_on_every_instruction_set("sweeps/certification-hot-day.toml", 9);
}

/// First crossings on the mission's constant stretches (the step-map
/// kernel keeps which lanes have yet to cross as a mask) and on its ramps,
/// with limits that every variant crosses at some step and one that they
/// are above from the start: the same step as the reference's, on every
/// instruction set. The mission returns to the same operating point, so
/// its repeated stretches' step maps are reused too.
#[test]
fn first_crossings_are_the_references_on_every_instruction_set() {
    let p = plan("sweeps/certification-hot-day.toml", 11);
    let n = p.total_runs();
    let params: Vec<_> = (0..n).map(|i| p.params(i)).collect();
    let systems: Vec<_> = params.iter().map(|q| p.system(q)).collect();
    let y0: Vec<f64> = params.iter().flat_map(|q| p.case.initial_state(q)).collect();
    // Kelvin: the pump outlet, cylinder and shells cross these at various
    // times; the pump inlet starts above 300 K (T_0 = 40 C).
    let limits = [(0usize, 300.0), (1, 330.0), (3, 322.0), (6, 333.0), (7, 326.0)];
    let mut job = p.job(&systems, &y0);
    job.limits = &limits;
    let reference = ReferenceBackend.run(&job).unwrap();
    for (name, backend) in
        [("native", CpuBackend::default()), ("avx2", CpuBackend::avx2()), ("portable", CpuBackend::portable())]
    {
        let out = backend.run(&job).unwrap();
        for (v, (x, y)) in out.iter().zip(&reference).enumerate() {
            assert_eq!(x.cross, y.cross, "{name}: variant {v}");
        }
    }
    // Not a test that cannot fail: crossings at the start, on constant
    // stretches and never, all occur.
    let cross: Vec<f64> = reference.iter().flat_map(|o| o.cross.iter().flatten().copied()).collect();
    assert!(cross.contains(&0.0), "a limit crossed from the start");
    assert!(cross.iter().filter(|&&t| t > 0.0).count() >= 2 * n, "limits crossed later: {cross:?}");
    let on_step_maps = |t: f64| {
        p.grid.segments.iter().any(|seg| {
            t > seg.t0
                && t <= seg.t0 + seg.h * seg.steps as f64
                && systems[0].step_map_on(&p.case.schedule, seg.sched_seg)
        })
    };
    assert!(cross.iter().filter(|&&t| on_step_maps(t)).count() >= n, "crossings on constant stretches: {cross:?}");
}
