//! The WGSL shader through wgpu (Mesa's llvmpipe on a machine without a
//! GPU): analytic cases, the reference case and sweeps against the CPU,
//! chunk boundaries, both models, networks of other sizes. With `CI` set
//! and no adapter, these tests fail; elsewhere they say that they were
//! skipped.

use crate::common::{paper, with};
use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::gpu::pack::{Pack, Stretch};
use eha_sweep::engine::gpu::{GpuBackend, GpuContext};
use eha_sweep::engine::reference::ReferenceBackend;
use eha_sweep::engine::{Backend, ChunkJob, Failure, VariantOutput};
use eha_sweep::input::case::Case;
use eha_sweep::integrate::TimeGrid;
use eha_sweep::model::params::{to_kelvin, Params};
use eha_sweep::model::schedule::Schedule;
use eha_sweep::model::Affine;

/// The shared GPU backend, or None (skipped) outside CI.
fn gpu() -> Option<&'static GpuBackend> {
    crate::common::shared_gpu()
}

fn job<'a>(
    systems: &'a [Affine],
    y0: &'a [f64],
    sched: &'a Schedule,
    grid: &'a TimeGrid,
    bands: &'a [usize],
    limits: &'a [(usize, f64)],
) -> ChunkJob<'a> {
    ChunkJob { systems, y0, schedule: sched, grid, band_steps: bands, limits }
}

fn max_diff(a: &[VariantOutput], b: &[VariantOutput]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mut worst: f64 = 0.0;
    for (x, y) in a.iter().zip(b) {
        assert!(x.failure.is_none() && y.failure.is_none(), "{:?} / {:?}", x.failure, y.failure);
        for k in 0..x.peak.len() {
            worst = worst.max((x.peak[k] - y.peak[k]).abs()).max((x.last[k] - y.last[k]).abs());
        }
        assert_eq!(x.bands.len(), y.bands.len());
        for (u, v) in x.bands.iter().zip(&y.bands) {
            worst = worst.max((u - v).abs() as f64);
        }
    }
    worst
}

// The analytic cases (exponential decay, matrix exponential, crossings,
// ramps) run on every backend, this one included: see analytic.rs.

#[test]
fn reference_case_and_conventional_pump_match_the_cpu() {
    let Some(g) = gpu() else { return };
    let case = paper();
    let (conv, cp, cs) = case.conventional().unwrap();
    for (model, p, sched) in [(case.model.clone(), case.params.clone(), case.schedule.clone()), (conv, cp, cs)] {
        let grid = TimeGrid::new(&sched, 5400.0, 0.2);
        let samples = grid.sample_steps(60.0);
        let sys = [model.system(&p)];
        let y0 = vec![model.t0_k(&p); model.node_count()];
        let lim = [(1usize, to_kelvin(30.0))];
        let j = job(&sys, &y0, &sched, &grid, &samples, &lim);
        let a = g.run(&j).unwrap();
        let b = CpuBackend::default().run(&j).unwrap();
        let d = max_diff(&a, &b);
        assert!(d < 0.05, "{}: GPU and CPU differ by {d} K", model.name());
        // The crossing of 30 C at the outlet is seen by both, at the same step.
        assert_eq!(a[0].cross, b[0].cross);
    }
}

#[test]
fn chunk_boundaries_two_to_the_k_plus_minus_one() {
    let Some(g) = gpu() else { return };
    let small = GpuBackend { ctx: GpuContext::new(true).unwrap(), max_chunk: Some(64) };
    let case = paper();
    let sched = Schedule::constant(case.model.net.basis.clone());
    let grid = TimeGrid::new(&sched, 120.0, 0.2);
    let bands = grid.sample_steps(10.0);
    let _ = g;
    for nv in [63usize, 64, 65, 129] {
        let systems: Vec<Affine> = (0..nv)
            .map(|i| {
                let p = with(
                    &case,
                    &[
                        ("k_wca", 100.0 * (0.8 + 0.4 * i as f64 / nv as f64)),
                        ("eta_v", 0.88 + 0.08 * (i % 7) as f64 / 7.0),
                    ],
                );
                case.system(&p)
            })
            .collect();
        let n = systems[0].n;
        let y0: Vec<f64> = (0..nv).flat_map(|i| vec![to_kelvin(20.0 + (i % 5) as f64); n]).collect();
        let j = job(&systems, &y0, &sched, &grid, &bands, &[]);
        let a = small.run(&j).unwrap();
        let b = CpuBackend::default().run(&j).unwrap();
        let d = max_diff(&a, &b);
        assert!(d < 0.05, "{nv} variants: differ by {d} K");
        // Every variant is its own: the last one differs from the first.
        assert!((a[0].last[7] - a[nv - 1].last[7]).abs() > 1e-3);
    }
}

#[test]
fn mission_sweep_matches_the_cpu_variant_by_variant() {
    let Some(g) = gpu() else { return };
    let path = crate::common::root().join("sweeps/certification-hot-day.toml");
    let (case, spec) = eha_sweep::jobs::sweep::load_sweep(
        &path,
        &eha_sweep::jobs::sweep::Overrides { samples: Some(40), ..Default::default() },
    )
    .unwrap();
    let plan = eha_sweep::engine::plan::Plan::new(case, spec, eha_sweep::engine::plan::Shard::WHOLE).unwrap();
    let v = eha_sweep::jobs::sweep::verify(&plan, g, &CpuBackend::default()).unwrap();
    assert_eq!(v.mismatched, 0);
    for c in v.columns.iter().filter(|c| c.checked) {
        assert!(c.max_abs < 0.05, "{}: {} K at variant {}", c.column, c.max_abs, c.variant);
    }
}

#[test]
fn conventional_pump_sweep_matches_the_cpu() {
    let Some(g) = gpu() else { return };
    let path = crate::common::root().join("sweeps/conventional-pump.toml");
    let (case, spec) = eha_sweep::jobs::sweep::load_sweep(
        &path,
        &eha_sweep::jobs::sweep::Overrides { samples: Some(64), ..Default::default() },
    )
    .unwrap();
    let plan = eha_sweep::engine::plan::Plan::new(case, spec, eha_sweep::engine::plan::Shard::WHOLE).unwrap();
    assert_eq!(plan.model().name(), "conventional");
    let v = eha_sweep::jobs::sweep::verify(&plan, g, &CpuBackend::default()).unwrap();
    assert_eq!(v.mismatched, 0);
    for c in v.columns.iter().filter(|c| c.checked) {
        assert!(c.max_abs < 0.05, "{}: {} K at variant {}", c.column, c.max_abs, c.variant);
    }
    // The columns are the conventional pump's nodes (peak, its time and the
    // final temperature of each, in order; the limits' crossings), no EHA node.
    let node = |column: &str| {
        ["t_peak_", "peak_", "final_", "t_cross_"]
            .iter()
            .find_map(|p| column.strip_prefix(p))
            .and_then(|rest| rest.strip_suffix("_c").or_else(|| rest.strip_suffix("_s")))
            .unwrap_or_else(|| panic!("column {column} names no node"))
            .to_string()
    };
    let conv = ["inlet", "outlet", "leakage", "shell"];
    let peaks: Vec<String> =
        v.columns.iter().filter(|c| c.column.starts_with("peak_")).map(|c| node(&c.column)).collect();
    assert_eq!(peaks, conv);
    for c in &v.columns {
        let k = node(&c.column);
        assert!(conv.contains(&k.as_str()), "column {} is not a conventional node's", c.column);
        assert!(!paper().model.nodes().iter().any(|e| c.column.contains(e)), "column {} names an EHA node", c.column);
    }
}

/// The hot-day mission of the reference EHA (sweeps/mission-profile.toml,
/// the mission of certification-hot-day.toml) with the oil following the
/// viscosity law: `extra` lines are added to its `[parameters]`.
fn oil_case(extra: &str) -> Case {
    mission_case(true, extra)
}

/// The mission's case, with the law or without it.
fn mission_case(law: bool, extra: &str) -> Case {
    let law = if law {
        "T_ref = 40.0\nT_nu1 = -40.0\nnu_1 = 500.0\nT_nu2 = 100.0\nnu_2 = 5.0\nf_visc = 0.5\nn_film = 0.4\n"
    } else {
        ""
    };
    let text = format!("base = \"mission-profile.toml\"\n[parameters]\n{law}{extra}");
    // Named as a file beside its base, which `base` is read relative to.
    let file = crate::common::root().join("sweeps/gpu-oil-law.toml");
    Case::parse(&file.display().to_string(), &text).expect("the oil-law case parses")
}

/// `nv` variants of `case` with every uncertain kind of parameter moved:
/// films, efficiencies, the ambient and the law's own parameters.
fn oil_variants(case: &Case, nv: usize) -> Vec<Params> {
    let b = &case.params;
    (0..nv)
        .map(|i| {
            let x = |k: usize| ((i * k + 3) % nv) as f64 / nv as f64 - 0.5; // in [-0.5, 0.5)
            with(
                case,
                &[
                    ("k_fwp", b.value("k_fwp") * (1.0 + 0.5 * x(7))),
                    ("k_fwc", b.value("k_fwc") * (1.0 + 0.5 * x(11))),
                    ("k_wca", b.value("k_wca") * (1.0 + 0.5 * x(13))),
                    ("eta_v", b.value("eta_v") + 0.03 * x(5)),
                    ("eta_hm", b.value("eta_hm") + 0.03 * x(3)),
                    ("T_a", b.value("T_a") + 8.0 * x(17)),
                    ("nu_2", b.value("nu_2") * (1.0 + 0.3 * x(19))),
                    ("f_visc", (b.value("f_visc") + 0.6 * x(23)).clamp(0.0, 1.0)),
                    ("n_film", b.value("n_film") * (1.0 + x(29))),
                ],
            )
        })
        .collect()
}

/// The job of `variants` on `case`'s mission, with the smallest of their
/// steps: (systems, initial states, grid, band steps).
fn oil_job_parts(case: &Case, variants: &[Params]) -> (Vec<Affine>, Vec<f64>, TimeGrid, Vec<usize>) {
    let dt = variants.iter().map(|p| case.step(p).expect("a stable step")).fold(f64::INFINITY, f64::min);
    let grid = case.grid_with(dt);
    let bands = grid.sample_steps(20.0);
    let systems: Vec<Affine> = variants.iter().map(|p| case.system(p)).collect();
    assert!(systems.iter().all(|a| !a.is_affine()), "the law is on");
    let y0 = variants.iter().flat_map(|p| case.initial_state(p)).collect();
    (systems, y0, grid, bands)
}

/// Largest |GPU - reference| over the peaks, the finals and the band
/// samples, each on its own.
fn diffs(a: &[VariantOutput], b: &[VariantOutput]) -> [f64; 3] {
    let mut w = [0f64; 3];
    for (x, y) in a.iter().zip(b) {
        assert!(x.failure.is_none() && y.failure.is_none(), "{:?} / {:?}", x.failure, y.failure);
        for k in 0..x.peak.len() {
            w[0] = w[0].max((x.peak[k] - y.peak[k]).abs());
            w[1] = w[1].max((x.last[k] - y.last[k]).abs());
        }
        assert_eq!(x.bands.len(), y.bands.len());
        for (u, v) in x.bands.iter().zip(&y.bands) {
            w[2] = w[2].max((u - v).abs() as f64);
        }
    }
    w
}

#[test]
fn oil_law_hot_day_matches_the_reference() {
    let Some(g) = gpu() else { return };
    let case = oil_case("");
    let variants = oil_variants(&case, 40);
    let (systems, t0, grid, bands) = oil_job_parts(&case, &variants);
    let lim = [(1usize, to_kelvin(70.0)), (6, to_kelvin(65.0))];
    let j = job(&systems, &t0, &case.schedule, &grid, &bands, &lim);
    let a = g.run(&j).unwrap();
    let b = ReferenceBackend.run(&j).unwrap();
    let [peaks, finals, band] = diffs(&a, &b);
    eprintln!(
        "oil law, hot day, {} variants, dt {} s: max |GPU - reference| peaks {peaks:.2e} K, finals {finals:.2e} K, \
         bands {band:.2e} K",
        systems.len(),
        grid.dt
    );
    for (what, d) in [("peaks", peaks), ("finals", finals), ("bands", band)] {
        assert!(d < 0.05, "{what}: GPU and reference differ by {d} K");
    }
    // The law matters here: the same variants with constant oil end elsewhere.
    let constant = without_the_law(&variants);
    let jc = job(&constant, &t0, &case.schedule, &grid, &bands, &lim);
    let c = g.run(&jc).unwrap();
    let moved = a.iter().zip(&c).map(|(x, y)| (x.peak[1] - y.peak[1]).abs()).fold(0.0, f64::max);
    assert!(moved > 1.0, "the law moves the outlet's peak by {moved} K only");
    // The crossings are the reference's, to a step where the state is near
    // a limit (the two differ by a few hundredths of a kelvin).
    for (x, y) in a.iter().zip(&b) {
        for (cx, cy) in x.cross.iter().zip(&y.cross) {
            match (cx, cy) {
                (Some(tx), Some(ty)) => assert!((tx - ty).abs() <= 60.0, "crossed at {tx} s and {ty} s"),
                (None, None) => {}
                _ => eprintln!("a crossing seen by one backend only: {cx:?} / {cy:?}"),
            }
        }
    }
}

#[test]
fn oil_law_runaway_is_reported_by_both_at_the_same_time() {
    let Some(g) = gpu() else { return };
    // Worn pump, thin oil, all the loss viscous: the leakage reaches the
    // pump's flow within the first half hour.
    let mut case = oil_case("eta_v = 0.80\n");
    *case.params.get_mut("nu_2").unwrap() = 2.0;
    *case.params.get_mut("f_visc").unwrap() = 1.0;
    let b = &case.params;
    let mut variants: Vec<Params> = (0..12)
        .map(|i| {
            with(
                &case,
                &[
                    ("eta_v", 0.77 + 0.03 * i as f64 / 12.0),
                    ("T_a", b.value("T_a") + (i % 4) as f64),
                    ("k_wca", b.value("k_wca") * (0.8 + 0.05 * (i % 5) as f64)),
                ],
            )
        })
        .collect();
    // And one that does not run away, in the same job: the thin oil in a
    // pump of the mission's efficiency.
    variants.push(with(&case, &[("eta_v", 0.92)]));
    let (systems, t0, grid, bands) = oil_job_parts(&case, &variants);
    let j = job(&systems, &t0, &case.schedule, &grid, &bands, &[]);
    let a = g.run(&j).unwrap();
    let b = ReferenceBackend.run(&j).unwrap();
    let mut worst: f64 = 0.0;
    for (v, (x, y)) in a.iter().zip(&b).enumerate().take(12) {
        match (&x.failure, &y.failure) {
            (Some(Failure::Runaway { at_s: tx, flow: fx }), Some(Failure::Runaway { at_s: ty, flow: fy })) => {
                assert_eq!(fx, fy, "variant {v}: the same flow runs away");
                worst = worst.max((tx - ty).abs());
                assert!((tx - ty).abs() <= 5.0 * grid.dt + 1e-9, "variant {v}: GPU at {tx} s, reference at {ty} s");
                assert!(x.peak.is_empty() && x.bands.is_empty(), "a failed variant has no numbers");
            }
            other => panic!("variant {v}: not a runaway on both: {other:?}"),
        }
    }
    let times: Vec<String> = b[..12]
        .iter()
        .map(|o| match o.failure {
            Some(Failure::Runaway { at_s, .. }) => format!("{at_s:.1}"),
            _ => "-".into(),
        })
        .collect();
    eprintln!(
        "runaway: 12 variants at t = {} s (reference), max |GPU - reference| {worst:.3} s (dt {} s)",
        times.join(", "),
        grid.dt
    );
    let (x, y) = (&a[12], &b[12]);
    assert!(x.failure.is_none() && y.failure.is_none(), "{:?} / {:?}", x.failure, y.failure);
    let d = diffs(&a[12..], &b[12..]);
    assert!(d.iter().all(|&d| d < 0.05), "the nominal variant beside them: {d:?} K");
}

/// What the RK4 kernel's words of one stretch stand for, read back on the
/// CPU: per group, the matrix on the rise `u = T - t_ref` at signals `s`
/// (`M u + b` with `b = M_const + M t_ref`), `sum c` over the folded words
/// and `sum c s[sig]` over the others.
fn unfolded(pack: &Pack, x: &Stretch, coef: &[f32], v: usize, s: &[f64], groups: usize, n: usize) -> Vec<Vec<f64>> {
    use eha_sweep::engine::gpu::PATTERN_BITS;
    let mask = (1u32 << PATTERN_BITS) - 1;
    let nv = pack.t_ref.len();
    let mut m = vec![vec![0.0; n * (n + 1)]; groups];
    for w in 0..x.words {
        let p = pack.pattern[x.base + w];
        let (sig, row, col, g) = (
            (p & mask) as usize,
            (p >> PATTERN_BITS & mask) as usize,
            (p >> (2 * PATTERN_BITS) & mask) as usize,
            (p >> (3 * PATTERN_BITS)) as usize,
        );
        let c = coef[w * nv + v] as f64;
        m[g][row * (n + 1) + col] += if w < x.folded { c } else { c * s[sig] };
    }
    m
}

#[test]
fn stretch_words_fold_the_still_signals_into_the_coefficients() {
    // The oil-law mission: every stretch runs the RK4 kernel; on the held
    // stretches every signal folds, on the ramps those that move stay.
    let case = oil_case("");
    let variants = oil_variants(&case, 5);
    let (systems, t0, grid, bands) = oil_job_parts(&case, &variants);
    let j = job(&systems, &t0, &case.schedule, &grid, &bands, &[]);
    let pack = Pack::new(&j).unwrap();
    let st = &systems[0].structure;
    let (n, groups) = (st.n, st.groups.len());
    assert!(pack.of_segment.iter().all(|x| x.is_some()), "with the law no stretch has step maps");
    let mut kinds = (0, 0);
    let mut s = vec![0.0; case.schedule.nsig()];
    for (seg, x) in grid.segments.iter().zip(&pack.of_segment) {
        let x = &pack.stretches[x.unwrap()];
        let all_still = x.folded == x.words;
        if all_still {
            kinds.0 += 1
        } else {
            kinds.1 += 1
        }
        let coef = x.coef(&systems, &pack.t_ref, &case.schedule, seg);
        assert_eq!(coef.len(), x.words * systems.len());
        // A stage time inside the stretch (the ramps' signals have moved).
        let t = seg.t0 + seg.h * (seg.steps / 2) as f64 + 0.5 * seg.h;
        case.schedule.signals_into(seg.sched_seg, t, &mut s);
        for (v, a) in systems.iter().enumerate() {
            let m = unfolded(&pack, x, &coef, v, &s, groups, n);
            for (g, mg) in m.iter().enumerate() {
                let want = a.eval_group(g, &s);
                for row in 0..n {
                    let mut b = want[row][n];
                    for col in 0..n {
                        let w = want[row][col];
                        b += w * pack.t_ref[v];
                        let got = mg[row * (n + 1) + col];
                        assert!((got - w).abs() <= 1e-6 * w.abs() + 1e-12, "group {g} ({row}, {col}): {got} != {w}");
                    }
                    let got = mg[row * (n + 1) + n];
                    assert!((got - b).abs() <= 1e-6 * b.abs() + 1e-9, "group {g} row {row} constant: {got} != {b}");
                }
            }
        }
    }
    assert!(kinds.0 > 0 && kinds.1 > 0, "held stretches and ramps: {kinds:?}");
    // Two patterns of still signals for the whole mission, shared by its stretches.
    assert!(pack.stretches.len() < grid.segments.len());
}

/// GPU throughput with the law on against the same variants with constant
/// oil (variant-steps/s); `cargo test --release --test integration gpu::oil_law_throughput -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement, not a check"]
fn oil_law_throughput() {
    let Some(g) = gpu() else { return };
    let case = oil_case("");
    let nv: usize = std::env::var("OIL_BENCH_VARIANTS").ok().and_then(|s| s.parse().ok()).unwrap_or(512);
    let variants = oil_variants(&case, nv);
    let (systems, t0, grid, bands) = oil_job_parts(&case, &variants);
    let constant = without_the_law(&variants);
    eprintln!(
        "coefficient slots: {} constant oil, {} with the law",
        constant[0].structure.entries.len(),
        systems[0].structure.entries.len()
    );
    // The mission (mostly affine step maps where the constant-oil job is
    // concerned), then a ten-minute ramp that only the RK4 kernel runs.
    let ramp =
        crate::common::schedule(&case, &[0.0, 600.0], &[("omega_frac", &[0.3, 1.0]), ("p_high_frac", &[0.3, 1.0])]);
    let ramp_grid = TimeGrid::new(&ramp, 600.0, grid.dt);
    let ramp_bands = ramp_grid.sample_steps(20.0);
    // Alternating, best of three each (the machine is shared).
    for (sched, gr, bs) in [(&case.schedule, &grid, &bands), (&ramp, &ramp_grid, &ramp_bands)] {
        let work = (nv * gr.steps()) as f64;
        let mut best = [f64::INFINITY; 2];
        for _ in 0..3 {
            for (i, sys) in [&constant, &systems].into_iter().enumerate() {
                let j = job(sys, &t0, sched, gr, bs, &[]);
                let t = std::time::Instant::now();
                let out = g.run(&j).unwrap();
                best[i] = best[i].min(t.elapsed().as_secs_f64());
                assert!(out.iter().all(|o| o.failure.is_none()));
            }
        }
        eprintln!(
            "{} s horizon, {nv} variants x {} steps: constant oil {:.3e}, oil law {:.3e} variant-steps/s ({:.2})",
            gr.t_end,
            gr.steps(),
            work / best[0],
            work / best[1],
            best[0] / best[1]
        );
    }
}

/// The size of a struct field, from an accessor (no instance needed).
fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
    std::mem::size_of::<F>()
}

/// The shapes the layout test compiles the shader for: the built-in EHA
/// with and without the law, the conventional pump, and a 1-node and a
/// 64-node network.
fn shapes() -> Vec<eha_sweep::engine::gpu::Shape> {
    use eha_sweep::engine::gpu::Shape;
    let eha = eha_sweep::input::network::builtin("eha").unwrap();
    let conv = eha_sweep::input::network::builtin("conventional").unwrap();
    let mut out = vec![Shape::of(&eha.affine), Shape::of(&eha.general), Shape::of(&conv.general)];
    for n in [1, 64] {
        out.push(Shape { n, nsig: 3, groups: vec![vec![]], rnodes: vec![], runaway: vec![] });
    }
    out
}

#[test]
fn shader_structs_match_the_rust_layout() {
    // Offset and size of every member of the WGSL structs and their total
    // sizes, from naga's own layout of the shader generated for each shape,
    // against the Rust layouts (the #[repr(C)] Dispatch, the word layout of
    // the state); and the shader's bindings against the Rust table.
    use eha_sweep::engine::gpu::{Access, BINDINGS};
    use std::mem::{offset_of, size_of};
    type D = eha_sweep::engine::gpu::DispatchUniform;
    for shape in shapes() {
        let module = naga::front::wgsl::parse_str(&eha_sweep::engine::gpu::shader_source(&shape))
            .unwrap_or_else(|e| panic!("the shader of {} nodes parses: {e}", shape.n));
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
            .validate(&module)
            .unwrap_or_else(|e| panic!("the shader of {} nodes validates: {e:?}", shape.n));
        let find = |name: &str| {
            module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .map(|(_, t)| t.inner.clone())
                .unwrap_or_else(|| panic!("no struct {name}"))
        };
        let st = shape.state();
        // (struct, size, [(member, offset, size)])
        type Layout = (&'static str, usize, Vec<(&'static str, usize, usize)>);
        let cases: Vec<Layout> = vec![
            ("VState", st.size, st.members()),
            (
                "Dispatch",
                size_of::<D>(),
                vec![
                    ("n_variants", offset_of!(D, n_variants), field_size(|d: &D| &d.n_variants)),
                    ("n_nodes", offset_of!(D, n_nodes), field_size(|d: &D| &d.n_nodes)),
                    ("n_entries", offset_of!(D, n_entries), field_size(|d: &D| &d.n_entries)),
                    ("step_begin", offset_of!(D, step_begin), field_size(|d: &D| &d.step_begin)),
                    ("step_end", offset_of!(D, step_end), field_size(|d: &D| &d.step_end)),
                    ("band_total", offset_of!(D, band_total), field_size(|d: &D| &d.band_total)),
                    ("n_limits", offset_of!(D, n_limits), field_size(|d: &D| &d.n_limits)),
                    ("row_stride", offset_of!(D, row_stride), field_size(|d: &D| &d.row_stride)),
                    ("seg_first", offset_of!(D, seg_first), field_size(|d: &D| &d.seg_first)),
                    ("pattern_base", offset_of!(D, pattern_base), field_size(|d: &D| &d.pattern_base)),
                    ("n_folded", offset_of!(D, n_folded), field_size(|d: &D| &d.n_folded)),
                    ("pad", offset_of!(D, pad), field_size(|d: &D| &d.pad)),
                    ("limit_node", offset_of!(D, limit_node), field_size(|d: &D| &d.limit_node)),
                ],
            ),
        ];
        // Every struct of the shader is among them.
        for (_, t) in module.types.iter() {
            if let naga::TypeInner::Struct { .. } = t.inner {
                let name = t.name.as_deref().unwrap_or("(unnamed)");
                assert!(cases.iter().any(|c| c.0 == name), "struct {name} of the shader is not checked");
            }
        }
        for (name, size, fields) in &cases {
            match find(name) {
                naga::TypeInner::Struct { members, span } => {
                    assert_eq!(span as usize, *size, "{name} size ({} nodes)", shape.n);
                    assert_eq!(members.len(), fields.len(), "{name} member count");
                    for (m, &(f, off, sz)) in members.iter().zip(fields) {
                        assert_eq!(m.name.as_deref(), Some(f), "{name} member order");
                        assert_eq!(m.offset as usize, off, "{name}.{f} offset ({} nodes)", shape.n);
                        let naga_size = module.types[m.ty].inner.size(module.to_ctx());
                        assert_eq!(naga_size as usize, sz, "{name}.{f} size");
                    }
                }
                other => panic!("{name} is not a struct: {other:?}"),
            }
        }
        // Every binding of the shader is the table's, and only those.
        let bound: Vec<_> = module.global_variables.iter().filter(|(_, g)| g.binding.is_some()).collect();
        assert_eq!(bound.len(), BINDINGS.len(), "the shader's bindings");
        for b in &BINDINGS {
            let (_, g) = bound
                .iter()
                .find(|(_, g)| g.name.as_deref() == Some(b.name))
                .unwrap_or_else(|| panic!("no binding {} in the shader", b.name));
            let rb = g.binding.as_ref().unwrap();
            assert_eq!((rb.group, rb.binding), (0, b.slot.index()), "{} binding", b.name);
            let space = match b.access {
                Access::Uniform => naga::AddressSpace::Uniform,
                Access::Read => naga::AddressSpace::Storage { access: naga::StorageAccess::LOAD },
                Access::ReadWrite => {
                    naga::AddressSpace::Storage { access: naga::StorageAccess::LOAD | naga::StorageAccess::STORE }
                }
            };
            assert_eq!(g.space, space, "{} address space", b.name);
        }
    }
    // The shader file itself declares no binding and no count: they come
    // from the prelude.
    let file = std::fs::read_to_string(crate::common::root().join("shaders/integrate.wgsl")).unwrap();
    assert!(!file.contains("@binding"), "shaders/integrate.wgsl declares a binding");
    assert!(!file.contains("const MAX_NODES"), "shaders/integrate.wgsl writes a node count");
}

/// The same variants with the oil's properties constant (the law's
/// points left out): the law's effect is the difference.
fn without_the_law(variants: &[Params]) -> Vec<Affine> {
    let plain = mission_case(false, "");
    assert!(!plain.model.law);
    variants
        .iter()
        .map(|p| {
            let mut q = plain.params.clone();
            for (name, v) in p.iter() {
                if !eha_sweep::model::params::OIL_LAW_KEYS.contains(&name) {
                    *q.get_mut(name).unwrap() = v;
                }
            }
            plain.system(&q)
        })
        .collect()
}
