//! The WGSL shader through wgpu (Mesa's llvmpipe on a machine without a
//! GPU): analytic cases, the reference case and sweeps against the CPU,
//! chunk boundaries, both models. With `CI` set and no adapter, these tests
//! fail; elsewhere they say that they were skipped.

use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::gpu::{GpuBackend, GpuContext};
use eha_sweep::engine::reference::ReferenceBackend;
use eha_sweep::engine::{Backend, ChunkJob, Failure, VariantOutput};
use eha_sweep::input::case::Case;
use eha_sweep::input::reference::paper_fig6;
use eha_sweep::integrate::TimeGrid;
use eha_sweep::model::params::{to_kelvin, Params};
use eha_sweep::model::schedule::Schedule;
use eha_sweep::model::{Affine, ModelKind};

/// The shared GPU backend, or None (skipped) outside CI.
fn gpu() -> Option<&'static GpuBackend> {
    crate::common::shared_gpu()
}

fn job<'a>(
    systems: &'a [Affine],
    t0: &'a [f64],
    sched: &'a Schedule,
    grid: &'a TimeGrid,
    bands: &'a [usize],
    limits: &'a [(usize, f64)],
) -> ChunkJob<'a> {
    ChunkJob { systems, t0, schedule: sched, grid, band_steps: bands, limits }
}

fn max_diff(a: &[VariantOutput], b: &[VariantOutput], n: usize) -> f64 {
    assert_eq!(a.len(), b.len());
    let mut worst: f64 = 0.0;
    for (x, y) in a.iter().zip(b) {
        assert!(x.failure.is_none() && y.failure.is_none());
        for k in 0..n {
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
    let p = paper_fig6();
    let sched = Schedule::constant();
    let grid = TimeGrid::new(&sched, 5400.0, 0.2);
    let samples = grid.sample_steps(60.0);
    for kind in [ModelKind::Eha, ModelKind::Conventional] {
        let sys = [Affine::new(kind, &p)];
        let t0 = [to_kelvin(p.T_0)];
        let lim = [(1usize, to_kelvin(30.0))];
        let j = job(&sys, &t0, &sched, &grid, &samples, &lim);
        let a = g.run(&j).unwrap();
        let b = CpuBackend.run(&j).unwrap();
        let d = max_diff(&a, &b, kind.node_count());
        assert!(d < 0.05, "{kind:?}: GPU and CPU differ by {d} K");
        // The crossing of 30 C at the outlet is seen by both, at the same step.
        assert_eq!(a[0].cross, b[0].cross);
    }
}

#[test]
fn chunk_boundaries_two_to_the_k_plus_minus_one() {
    let Some(g) = gpu() else { return };
    let small = GpuBackend { ctx: GpuContext::new(true).unwrap(), max_chunk: Some(64) };
    let base = paper_fig6();
    let sched = Schedule::constant();
    let grid = TimeGrid::new(&sched, 120.0, 0.2);
    let bands = grid.sample_steps(10.0);
    let _ = g;
    for nv in [63usize, 64, 65, 129] {
        let systems: Vec<Affine> = (0..nv)
            .map(|i| {
                let mut p = base;
                p.k_wca *= 0.8 + 0.4 * i as f64 / nv as f64;
                p.eta_v = 0.88 + 0.08 * (i % 7) as f64 / 7.0;
                Affine::eha(&p)
            })
            .collect();
        let t0: Vec<f64> = (0..nv).map(|i| to_kelvin(20.0 + (i % 5) as f64)).collect();
        let j = job(&systems, &t0, &sched, &grid, &bands, &[]);
        let a = small.run(&j).unwrap();
        let b = CpuBackend.run(&j).unwrap();
        let d = max_diff(&a, &b, 8);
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
    let v = eha_sweep::jobs::sweep::verify(&plan, g, &CpuBackend).unwrap();
    assert_eq!(v.mismatched, 0);
    for c in v.columns.iter().filter(|c| c.checked) {
        assert!(c.max_abs < 0.05, "{}: {} K at variant {}", c.column, c.max_abs, c.variant);
    }
}

#[test]
fn conventional_pump_sweep_matches_the_cpu() {
    let Some(g) = gpu() else { return };
    use eha_sweep::model::{CONVENTIONAL_NODES, EHA_NODES};
    let path = crate::common::root().join("sweeps/conventional-pump.toml");
    let (case, spec) = eha_sweep::jobs::sweep::load_sweep(
        &path,
        &eha_sweep::jobs::sweep::Overrides { samples: Some(64), ..Default::default() },
    )
    .unwrap();
    let plan = eha_sweep::engine::plan::Plan::new(case, spec, eha_sweep::engine::plan::Shard::WHOLE).unwrap();
    assert_eq!(plan.model(), ModelKind::Conventional);
    let v = eha_sweep::jobs::sweep::verify(&plan, g, &CpuBackend).unwrap();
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
    let peaks: Vec<String> =
        v.columns.iter().filter(|c| c.column.starts_with("peak_")).map(|c| node(&c.column)).collect();
    assert_eq!(peaks, CONVENTIONAL_NODES);
    for c in &v.columns {
        let k = node(&c.column);
        assert!(CONVENTIONAL_NODES.contains(&k.as_str()), "column {} is not a conventional node's", c.column);
        assert!(!EHA_NODES.iter().any(|e| c.column.contains(e)), "column {} names an EHA node", c.column);
    }
}

/// The hot-day mission of the reference EHA (sweeps/mission-profile.toml,
/// the mission of certification-hot-day.toml) with the oil following the
/// viscosity law: `extra` lines are added to its `[parameters]`.
fn oil_case(extra: &str) -> Case {
    let law = "T_ref = 40.0\nT_nu1 = -40.0\nnu_1 = 500.0\nT_nu2 = 100.0\nnu_2 = 5.0\nf_visc = 0.5\nn_film = 0.4\n";
    let text = format!("base = \"mission-profile.toml\"\n[parameters]\n{law}{extra}");
    // Named as a file beside its base, which `base` is read relative to.
    let file = crate::common::root().join("sweeps/gpu-oil-law.toml");
    Case::parse(&file.display().to_string(), &text).expect("the oil-law case parses")
}

/// `nv` variants of `base` with every uncertain kind of parameter moved:
/// films, efficiencies, the ambient and the law's own parameters.
fn oil_variants(base: &Params, nv: usize) -> Vec<Params> {
    (0..nv)
        .map(|i| {
            let x = |k: usize| ((i * k + 3) % nv) as f64 / nv as f64 - 0.5; // in [-0.5, 0.5)
            let mut p = *base;
            p.k_fwp *= 1.0 + 0.5 * x(7);
            p.k_fwc *= 1.0 + 0.5 * x(11);
            p.k_wca *= 1.0 + 0.5 * x(13);
            p.eta_v += 0.03 * x(5);
            p.eta_hm += 0.03 * x(3);
            p.T_a += 8.0 * x(17);
            p.nu_2 *= 1.0 + 0.3 * x(19);
            p.f_visc = (p.f_visc + 0.6 * x(23)).clamp(0.0, 1.0);
            p.n_film *= 1.0 + x(29);
            p
        })
        .collect()
}

/// The job of `variants` on `case`'s mission, with the smallest of their
/// steps: (systems, t0, grid, band steps).
fn oil_job_parts(case: &Case, variants: &[Params]) -> (Vec<Affine>, Vec<f64>, TimeGrid, Vec<usize>) {
    let dt = variants.iter().map(|p| case.step(p).expect("a stable step")).fold(f64::INFINITY, f64::min);
    let grid = case.grid_with(dt);
    let bands = grid.sample_steps(20.0);
    let systems: Vec<Affine> = variants.iter().map(|p| Affine::new(ModelKind::Eha, p)).collect();
    assert!(systems.iter().all(|a| !a.is_affine()), "the law is on");
    let t0 = variants.iter().map(|p| to_kelvin(p.T_0)).collect();
    (systems, t0, grid, bands)
}

/// Largest |GPU - reference| over the peaks, the finals and the band
/// samples, each on its own.
fn diffs(a: &[VariantOutput], b: &[VariantOutput], n: usize) -> [f64; 3] {
    let mut w = [0f64; 3];
    for (x, y) in a.iter().zip(b) {
        assert!(x.failure.is_none() && y.failure.is_none(), "{:?} / {:?}", x.failure, y.failure);
        for k in 0..n {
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
    let variants = oil_variants(&case.params, 40);
    let (systems, t0, grid, bands) = oil_job_parts(&case, &variants);
    let lim = [(1usize, to_kelvin(70.0)), (6, to_kelvin(65.0))];
    let j = job(&systems, &t0, &case.schedule, &grid, &bands, &lim);
    let a = g.run(&j).unwrap();
    let b = ReferenceBackend.run(&j).unwrap();
    let [peaks, finals, band] = diffs(&a, &b, 8);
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
    let constant = without_oil_groups(&systems);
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
    let case = oil_case("eta_v = 0.80\n");
    let mut base = case.params;
    base.nu_2 = 2.0;
    base.f_visc = 1.0;
    let mut variants: Vec<Params> = (0..12)
        .map(|i| {
            let mut p = base;
            p.eta_v = 0.77 + 0.03 * i as f64 / 12.0;
            p.T_a += (i % 4) as f64;
            p.k_wca *= 0.8 + 0.05 * (i % 5) as f64;
            p
        })
        .collect();
    // And one that does not run away, in the same job: the thin oil in a
    // pump of the mission's efficiency.
    let mut calm = base;
    calm.eta_v = 0.92;
    variants.push(calm);
    let (systems, t0, grid, bands) = oil_job_parts(&case, &variants);
    let j = job(&systems, &t0, &case.schedule, &grid, &bands, &[]);
    let a = g.run(&j).unwrap();
    let b = ReferenceBackend.run(&j).unwrap();
    let mut worst: f64 = 0.0;
    for (v, (x, y)) in a.iter().zip(&b).enumerate().take(12) {
        match (&x.failure, &y.failure) {
            (Some(Failure::Runaway { at_s: tx }), Some(Failure::Runaway { at_s: ty })) => {
                worst = worst.max((tx - ty).abs());
                assert!((tx - ty).abs() <= 5.0 * grid.dt + 1e-9, "variant {v}: GPU at {tx} s, reference at {ty} s");
                assert!(x.peak[0].is_nan() && x.bands.is_empty(), "a failed variant has no numbers");
            }
            other => panic!("variant {v}: not a runaway on both: {other:?}"),
        }
    }
    let times: Vec<String> = b[..12]
        .iter()
        .map(|o| match o.failure {
            Some(Failure::Runaway { at_s }) => format!("{at_s:.1}"),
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
    let d = diffs(&a[12..], &b[12..], 8);
    assert!(d.iter().all(|&d| d < 0.05), "the nominal variant beside them: {d:?} K");
}

/// GPU throughput with the law on against the same variants with constant
/// oil (variant-steps/s); `cargo test --release --test integration gpu::oil_law_throughput -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement, not a check"]
fn oil_law_throughput() {
    let Some(g) = gpu() else { return };
    let case = oil_case("");
    let nv: usize = std::env::var("OIL_BENCH_VARIANTS").ok().and_then(|s| s.parse().ok()).unwrap_or(512);
    let variants = oil_variants(&case.params, nv);
    let (systems, t0, grid, bands) = oil_job_parts(&case, &variants);
    let constant = without_oil_groups(&systems);
    // The non-zero slots of the first variant's parts (the RK4 kernel's
    // pattern entries).
    let sh = systems[0].shifted(t0[0]);
    let slots = |a: &Affine| a.coef.iter().flatten().flatten().filter(|&&c| c != 0.0).count();
    let oil = sh.oil.as_ref().unwrap();
    eprintln!(
        "pattern entries: {} constant oil, {} + {:?} with the law",
        slots(&sh),
        slots(&sh),
        oil.groups.iter().map(|g| slots(&g.sys)).collect::<Vec<_>>()
    );
    // The mission (mostly affine step maps where the constant-oil job is
    // concerned), then a ten-minute ramp that only the RK4 kernel runs.
    let ramp = Schedule {
        time_s: vec![0.0, 600.0],
        omega_frac: vec![0.3, 1.0],
        p_high_frac: vec![0.3, 1.0],
        phi_frac: vec![1.0, 1.0],
        t_a_offset: vec![0.0, 0.0],
    };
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

#[test]
fn shader_structs_match_the_rust_layout() {
    // Offset and size of every member of the WGSL structs and their total
    // sizes, from naga's own layout of the shader, against the #[repr(C)]
    // Rust structs; and the shader's bindings against the Rust table.
    use eha_sweep::engine::gpu::{Access, BINDINGS};
    let module = naga::front::wgsl::parse_str(&eha_sweep::engine::gpu::shader_source()).expect("the shader parses");
    let find = |name: &str| {
        module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .map(|(_, t)| t.inner.clone())
            .unwrap_or_else(|| panic!("no struct {name}"))
    };
    use std::mem::{offset_of, size_of};
    type V = eha_sweep::engine::gpu::VState;
    type D = eha_sweep::engine::gpu::DispatchUniform;
    type O = eha_sweep::engine::gpu::OilLaw;
    let u32_size = size_of::<u32>();
    // (struct, size, [(member, offset, size)])
    type Layout = (&'static str, usize, Vec<(&'static str, usize, usize)>);
    let cases: Vec<Layout> = vec![
        (
            "VState",
            size_of::<V>(),
            vec![
                ("y", offset_of!(V, y), field_size(|v: &V| &v.y)),
                ("comp", offset_of!(V, comp), field_size(|v: &V| &v.comp)),
                ("peak", offset_of!(V, peak), field_size(|v: &V| &v.peak)),
                ("peak_step", offset_of!(V, peak_step), field_size(|v: &V| &v.peak_step)),
                ("limit", offset_of!(V, limit), field_size(|v: &V| &v.limit)),
                ("cross_step", offset_of!(V, cross_step), field_size(|v: &V| &v.cross_step)),
                ("next_band", offset_of!(V, next_band), field_size(|v: &V| &v.next_band)),
                ("status", offset_of!(V, status), field_size(|v: &V| &v.status)),
                ("fail_step", offset_of!(V, fail_step), field_size(|v: &V| &v.fail_step)),
                ("pad", offset_of!(V, pad), field_size(|v: &V| &v.pad)),
            ],
        ),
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
                // Rust's pad: [u32; 3] is WGSL's pad0, pad1, pad2.
                ("pad0", offset_of!(D, pad), u32_size),
                ("pad1", offset_of!(D, pad) + u32_size, u32_size),
                ("pad2", offset_of!(D, pad) + 2 * u32_size, u32_size),
                ("limit_node", offset_of!(D, limit_node), field_size(|d: &D| &d.limit_node)),
            ],
        ),
        (
            "OilLaw",
            size_of::<O>(),
            vec![
                ("a", offset_of!(O, a), field_size(|o: &O| &o.a)),
                ("b", offset_of!(O, b), field_size(|o: &O| &o.b)),
                ("nu_ref", offset_of!(O, nu_ref), field_size(|o: &O| &o.nu_ref)),
                ("n_film", offset_of!(O, n_film), field_size(|o: &O| &o.n_film)),
                ("t_ref", offset_of!(O, t_ref), field_size(|o: &O| &o.t_ref)),
                ("runaway", offset_of!(O, runaway), field_size(|o: &O| &o.runaway)),
                ("outlet", offset_of!(O, outlet), field_size(|o: &O| &o.outlet)),
                ("n_groups", offset_of!(O, n_groups), field_size(|o: &O| &o.n_groups)),
                ("node", offset_of!(O, node), field_size(|o: &O| &o.node)),
                ("scale", offset_of!(O, scale), field_size(|o: &O| &o.scale)),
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
                assert_eq!(span as usize, *size, "{name} size");
                assert_eq!(members.len(), fields.len(), "{name} member count");
                for (m, &(f, off, sz)) in members.iter().zip(fields) {
                    assert_eq!(m.name.as_deref(), Some(f), "{name} member order");
                    assert_eq!(m.offset as usize, off, "{name}.{f} offset");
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
    // The shader file itself declares no binding: they come from the prelude.
    let file = std::fs::read_to_string(crate::common::root().join("shaders/integrate.wgsl")).unwrap();
    assert!(!file.contains("@binding"), "shaders/integrate.wgsl declares a binding");
}

/// The same systems with their viscosity groups dropped: not the
/// constant-property model (the leakage terms live in a group), but a
/// system the law's factors do not touch, to show the law moves the result.
fn without_oil_groups(systems: &[Affine]) -> Vec<Affine> {
    systems
        .iter()
        .map(|a| {
            let mut c = a.clone();
            c.oil = None;
            c
        })
        .collect()
}
