//! The WGSL shader through wgpu (Mesa's llvmpipe on a machine without a
//! GPU): analytic cases, the reference case and sweeps against the CPU,
//! chunk boundaries, both models. With `CI` set and no adapter, these tests
//! fail; elsewhere they say that they were skipped.

use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::gpu::{GpuBackend, GpuContext};
use eha_sweep::engine::{Backend, ChunkJob, VariantOutput};
use eha_sweep::input::reference::paper_fig6;
use eha_sweep::integrate::TimeGrid;
use eha_sweep::model::params::to_kelvin;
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
