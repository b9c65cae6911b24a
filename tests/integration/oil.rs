//! The temperature-dependent oil law (MODEL.md, "Temperature-dependent
//! oil"): against an independent integration of the law written here from
//! MODEL.md's equations, the energy balance at every step, the runaway,
//! Newton's steady state, the vectorised kernel against the reference to
//! the bit, and bad input.

use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::reference::ReferenceBackend;
use eha_sweep::engine::{Backend, ChunkJob, Failure};
use eha_sweep::input::case::Case;
use eha_sweep::input::reference::PAPER_FIG6_TOML;
use eha_sweep::integrate::{integrate, steady_state_of, TimeGrid};
use eha_sweep::model::params::{to_kelvin, Params};
use eha_sweep::model::schedule::{Channels, Schedule};
use eha_sweep::model::{eha_power_balance, Affine, MAX_NODES};

/// MIL-PRF-5606's two points (docs/FLUIDS.md), efficiencies at 90 C oil.
const LAW: &str = "T_ref = 90.0\nT_nu1 = -40.0\nnu_1 = 495.0\nT_nu2 = 100.0\nnu_2 = 5.1\nf_visc = 0.5\nn_film = 0.4\n";

/// The paper's reference case with `params` added to its parameters.
fn paper_with(params: &str) -> Case {
    let text = PAPER_FIG6_TOML.replacen("[parameters]\n", &format!("[parameters]\n{params}"), 1);
    Case::parse("paper-with-law.toml", &text).unwrap()
}

/// MODEL.md's eight node equations with the oil law, written out directly
/// (not through the project's assembly): `dT/dt` at a constant operating
/// point.
fn independent_rhs(p: &Params, t: &[f64; 8]) -> [f64; 8] {
    let w = |nu: f64| (nu + 0.7).log10().log10();
    let (t1, t2) = (to_kelvin(p.T_nu1), to_kelvin(p.T_nu2));
    let b = (w(p.nu_1) - w(p.nu_2)) / (t2.log10() - t1.log10());
    let a = w(p.nu_1) + b * t1.log10();
    let nu = |tk: f64| 10f64.powf(10f64.powf(a - b * tk.log10())) - 0.7;
    let r = |tk: f64| nu(to_kelvin(p.T_ref)) / nu(tk);
    let [ti, tp, tl, twp, tacc, twa, tc, twc] = *t;
    let q = p.D * p.omega;
    let leak = q * (1.0 - p.eta_v) * r(tp);
    let (q_el, q_il) = (p.leak_split * leak, (1.0 - p.leak_split) * leak);
    let q_d = q - q_el - q_il;
    let dp = p.p_high - p.p_low;
    // H(j -> k) for a volume flow qx (MODEL.md, "Flow term").
    let h = |qx: f64, tj: f64, tk: f64, pj: f64, pk: f64| {
        p.rho * qx * (p.c_p * (tj - tk) + (1.0 - p.alpha_p * (tj + tk) / 2.0) * (pj - pk) / p.rho)
    };
    let l_m = q * dp * (1.0 / p.eta_hm - 1.0) * ((1.0 - p.f_visc) + p.f_visc / r(tl));
    let g_fwp = p.k_fwp * p.A_fwp * r(tl).powf(p.n_film);
    let g_fwa = p.k_fwa * p.A_fwa * r(tacc).powf(p.n_film);
    let g_fwc = p.k_fwc * p.A_fwc * r(tc).powf(p.n_film);
    let ta = to_kelvin(p.T_a);
    let oil = |v: f64| p.rho * v * p.c_p;
    let (ph, pl, pc) = (p.p_high, p.p_low, p.p_case);
    [
        (p.rho * q_d * p.c_p * (tc - ti) + h(q_il, tp, ti, ph, pl) + p.rho * q_el * p.c_p * (tacc - ti)) / oil(p.V_i),
        (h(q, ti, tp, pl, ph) + q * dp + (1.0 - p.f_dry) * l_m) / oil(p.V_p),
        (h(q_el, tp, tl, ph, pc) - g_fwp * (tl - twp)) / oil(p.V_l),
        (g_fwp * (tl - twp) - p.k_wpa * p.A_wpa * (twp - ta) + p.f_dry * l_m) / (p.m_wp * p.c_wp),
        (h(q_el, tl, tacc, pc, pl) - g_fwa * (tacc - twa)) / oil(p.V_acc),
        (g_fwa * (tacc - twa) - p.k_waa * p.A_waa * (twa - ta)) / (p.m_wa * p.c_wa),
        (h(q_d, tp, tc, ph, pl) - p.phi * q_d * dp - g_fwc * (tc - twc)) / oil(p.V_c),
        (g_fwc * (tc - twc) - p.k_wca * p.A_wca * (twc - ta)) / (p.m_wc * p.c_wc),
    ]
}

#[test]
fn simulate_agrees_with_an_independent_integration_of_the_law() {
    let case = paper_with(LAW);
    let sim = eha_sweep::engine::simulate::simulate(&case).unwrap();
    let dt = sim.dt_s;
    let p = case.params;
    let mut y = [to_kelvin(p.T_0); 8];
    let steps = (case.simulation.t_end_s / dt).round() as usize;
    let every = (case.simulation.output_interval_s / dt).round() as usize;
    let mut worst: f64 = 0.0;
    for i in 1..=steps {
        let k1 = independent_rhs(&p, &y);
        let k2 = independent_rhs(&p, &std::array::from_fn(|k| y[k] + 0.5 * dt * k1[k]));
        let k3 = independent_rhs(&p, &std::array::from_fn(|k| y[k] + 0.5 * dt * k2[k]));
        let k4 = independent_rhs(&p, &std::array::from_fn(|k| y[k] + dt * k3[k]));
        for k in 0..8 {
            y[k] += dt / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
        }
        if i % every == 0 {
            let row = &sim.primary.temps_c[i / every];
            for k in 0..8 {
                worst = worst.max((row[k] - (y[k] - 273.15)).abs());
            }
        }
    }
    eprintln!("simulate vs the independent integration: {worst:.3e} K at most");
    assert!(worst < 0.05, "simulate and the independent integration differ by {worst} K");
    // Both are RK4 on the same equations at the same step: the difference
    // is round-off, far inside the issue's 0.05 K.
    assert!(worst < 1e-6, "{worst} K");
    // And the law moves the result: without it the outlet settles elsewhere.
    let constant = eha_sweep::engine::simulate::simulate(&paper_with("")).unwrap();
    let (a, b) = (sim.primary.extremes.last[1], constant.primary.extremes.last[1]);
    assert!((a - b).abs() > 0.5, "the law changed the outlet by only {} K", a - b);
}

#[test]
fn energy_balance_holds_at_every_step_with_the_law() {
    let case = paper_with(LAW);
    let p = case.params;
    let a = Affine::eha(&p);
    let sched = Schedule::constant();
    let grid = TimeGrid::new(&sched, 3600.0, 0.1);
    let mut worst: f64 = 0.0;
    let mut y0 = [0.0; MAX_NODES];
    y0[..8].fill(to_kelvin(p.T_0));
    integrate(&a, &sched, &grid, y0, |_, _, y| {
        let b = eha_power_balance(&p, &a, &Channels::NOMINAL, y);
        worst = worst.max((b.residual() / b.shaft).abs());
    })
    .unwrap();
    eprintln!("energy balance with the law: worst residual {worst:.3e} of P_shaft");
    assert!(worst < 5e-3, "worst residual {worst} of P_shaft");
}

#[test]
fn newton_steady_state_is_the_long_time_state() {
    let case = paper_with(LAW);
    let a = Affine::eha(&case.params);
    let s = Channels::NOMINAL.signals();
    let ss = steady_state_of(&a, &s).unwrap();
    let d = a.rhs(&s, &ss);
    assert!(d[..8].iter().all(|v| v.abs() < 1e-9), "residual {d:?}");
    let sched = Schedule::constant();
    let grid = TimeGrid::new(&sched, 6.0 * 3600.0, 0.1);
    let mut y0 = [0.0; MAX_NODES];
    y0[..8].fill(to_kelvin(case.params.T_0));
    let e = integrate(&a, &sched, &grid, y0, |_, _, _| {}).unwrap();
    for k in 0..8 {
        assert!((e.last[k] - ss[k]).abs() < 1e-3, "node {k}: {} vs {}", e.last[k], ss[k]);
    }
    // The law's feedback moves the steady state above the constant-property one.
    let plain = paper_with("");
    let ps = steady_state_of(&Affine::eha(&plain.params), &s).unwrap();
    assert!(ss[1] > ps[1] + 0.5, "outlet {} with the law vs {} without", ss[1], ps[1]);
}

#[test]
fn a_runaway_is_a_failure_with_its_time() {
    // Efficiencies measured at 50 C oil: at the paper's 117 C the leakage
    // grows until it reaches the pump flow.
    let case = paper_with(&LAW.replace("T_ref = 90.0", "T_ref = 50.0"));
    let err = eha_sweep::engine::simulate::simulate(&case).unwrap_err();
    assert!(err.contains("ran away at t = ") && err.contains("Q_d <= 0"), "{err}");
    assert!(matches!(
        steady_state_of(&Affine::eha(&case.params), &Channels::NOMINAL.signals()),
        Err(eha_sweep::integrate::SteadyError::Runaway { .. })
    ));
    // In a sweep, on the fast and the reference backend alike.
    let p = plan("tests/fixtures/oil-runaway-sweep.toml", 16);
    let fast = outputs(&p, &CpuBackend);
    let reference = outputs(&p, &ReferenceBackend);
    let runaways: Vec<f64> = fast
        .iter()
        .filter_map(|o| match o.failure {
            Some(Failure::Runaway { at_s }) => Some(at_s),
            _ => None,
        })
        .collect();
    assert!(!runaways.is_empty() && runaways.len() < 16, "{} of 16 ran away", runaways.len());
    assert!(runaways.iter().all(|&t| t > 0.0 && t < 3600.0));
    for (v, (a, b)) in fast.iter().zip(&reference).enumerate() {
        assert_eq!(a.failure, b.failure, "variant {v}: the kernel and the reference disagree");
        // (A failed variant's numbers are NaN, which equals nothing.)
        assert!(a.failure.is_some() || a == b, "variant {v}: peaks {:?} vs {:?}", a.peak, b.peak);
    }
}

use crate::common::{outputs, plan};

/// The vectorised kernel does the reference's arithmetic with the law on
/// too: the same bits, on the hot-day mission (with the viscosity scatter
/// swept), with and without film exponents, and on every instruction set.
#[test]
fn the_kernel_is_the_reference_to_the_bit_with_the_law() {
    use std::sync::atomic::Ordering;
    let mut p = plan("tests/fixtures/oil-sweep.toml", 11);
    let fast = outputs(&p, &CpuBackend);
    assert!(fast.iter().all(|o| o.failure.is_none()));
    assert_eq!(fast, outputs(&p, &ReferenceBackend));
    eha_sweep::engine::cpu::FORCE_PORTABLE.store(true, Ordering::Relaxed);
    let portable = outputs(&p, &CpuBackend);
    eha_sweep::engine::cpu::FORCE_PORTABLE.store(false, Ordering::Relaxed);
    assert_eq!(fast, portable);
    p.case.params.n_film = 0.0;
    assert_eq!(outputs(&p, &CpuBackend), outputs(&p, &ReferenceBackend));
}

#[test]
fn a_schedule_that_ramps_every_channel_is_the_reference_to_the_bit() {
    let p = plan("tests/fixtures/oil-sweep.toml", 9);
    let sched = crate::common::every_channel_ramps();
    let grid = TimeGrid::new(&sched, 600.0, 0.1);
    let samples = grid.sample_steps(30.0);
    let n = p.total_runs();
    let t0: Vec<f64> = (0..n).map(|i| to_kelvin(p.params(i).T_0)).collect();
    for kind in eha_sweep::model::ModelKind::ALL {
        let systems: Vec<Affine> = (0..n).map(|i| Affine::new(kind, &p.params(i))).collect();
        assert!(!systems[0].is_affine());
        let limits = vec![(1usize, 330.0)];
        let job = ChunkJob {
            systems: &systems,
            t0: &t0,
            schedule: &sched,
            grid: &grid,
            band_steps: &samples,
            limits: &limits,
        };
        assert_eq!(CpuBackend.run(&job).unwrap(), ReferenceBackend.run(&job).unwrap(), "{kind:?}");
    }
}

#[test]
fn a_sweep_with_the_law_runs_and_states_its_fluid() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("r");
    let st = crate::common::bin()
        .args(["run", "tests/fixtures/oil-sweep.toml", "--backend", "cpu", "--out"])
        .arg(&dir)
        .current_dir(crate::common::root())
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["fluid"]["preset"], "MIL-PRF-5606");
    assert_eq!(manifest["parameters"]["nu_1"], 495.0);
    let report = std::fs::read_to_string(dir.join("report.html")).unwrap();
    assert!(report.contains("MIL-PRF-5606"), "the report names the fluid");
}

/// Bad input: exit 2 and the key named.
#[test]
fn bad_oil_input_names_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let base = crate::common::root().join("sweeps/paper-fig6.toml");
    let cases = [
        ("[parameters]\nT_nu1 = -40.0\nnu_1 = 495.0\nT_nu2 = 100.0\nnu_2 = 5.1\nf_visc = 0.5\n", "parameters.T_ref"),
        ("[parameters]\nT_ref = 40.0\nT_nu1 = -40.0\nnu_1 = 5.0\nT_nu2 = 100.0\nnu_2 = 50.0\nf_visc = 0.5\n", "parameters.nu_2"),
        ("[fluid]\npreset = \"Castrol\"\n", "fluid.preset"),
        ("[fluid]\npreset = \"MIL-PRF-83282\"\n[parameters]\nT_ref = 40.0\nf_visc = 0.5\n", "fluid.preset"),
        (
            "[fluid]\npreset = \"MIL-PRF-5606\"\n[parameters]\nT_ref = 40.0\nf_visc = 0.5\n[simulation]\nt_end_s = 600.0\nintegrator = \"exact\"\n",
            "simulation.integrator",
        ),
    ];
    for (i, (extra, key)) in cases.iter().enumerate() {
        let f = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&f, format!("base = {:?}\nname = \"bad\"\n{extra}", base.display().to_string())).unwrap();
        let out =
            crate::common::bin().args(["simulate"]).arg(&f).arg("--out").arg(dir.path().join("o")).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{key}: {err}");
        assert!(err.contains(key), "expected `{key}` in: {err}");
    }
    // A fluid limit without a fluid, and one the preset does not publish.
    let sweep_cases = [
        ("[limits]\npump_outlet = \"fluid.max_continuous\"\n", "limits.pump_outlet"),
        (
            "[fluid]\npreset = \"MIL-PRF-5606\"\n[parameters]\nT_ref = 40.0\nf_visc = 0.5\n[limits]\npump_outlet = \"fluid.max_continuous\"\n",
            "limits.pump_outlet",
        ),
        ("[uncertain]\nnu_1 = { dist = \"relative\", pm = 0.1 }\n", "uncertain.nu_1"),
    ];
    let hot = crate::common::root().join("sweeps/certification-hot-day.toml");
    for (i, (extra, key)) in sweep_cases.iter().enumerate() {
        let f = dir.path().join(format!("sweep{i}.toml"));
        std::fs::write(&f, format!("base = {:?}\nname = \"bad\"\n{extra}", hot.display().to_string())).unwrap();
        let out = crate::common::bin()
            .args(["run", "--samples", "4"])
            .arg(&f)
            .arg("--out")
            .arg(dir.path().join("s"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{key}: {err}");
        assert!(err.contains(key), "expected `{key}` in: {err}");
        assert!(!dir.path().join("s").exists(), "no results for bad input");
    }
}

#[test]
fn calibrate_fits_with_the_law_on() {
    // The reference case's fit (phi, A_wca to 117 C / 105 C) with the law on:
    // the fitted values differ from the constant-property ones, and the
    // Newton steady state with them hits the targets.
    let case = paper_with(LAW);
    let fit = eha_sweep::jobs::calibrate::calibrate(&case, 1e-3).unwrap();
    for (node, target, got) in &fit.achieved {
        assert!((target - got).abs() < 1e-3, "{node}: {got} vs {target}");
    }
    let plain = eha_sweep::jobs::calibrate::calibrate(&paper_with(""), 1e-3).unwrap();
    let a_wca = |f: &eha_sweep::jobs::calibrate::Fit| f.values.iter().find(|v| v.0 == "A_wca").unwrap().1;
    assert!((a_wca(&fit) - a_wca(&plain)).abs() > 1e-3, "the law did not move the fit");
    let ss = steady_state_of(&Affine::eha(&fit.params), &case.final_channels().signals()).unwrap();
    assert!((ss[1] - to_kelvin(117.0)).abs() < 2e-3);
}

/// Mass balance with the law on: the leakage flows and the leakage's share
/// of the delivered flow are one group, scaled by r(T_p); every group's
/// flows balance at every node on their own, so the model balances at any
/// ratio.
#[test]
fn every_group_of_flows_balances_on_its_own() {
    for kind in eha_sweep::model::ModelKind::ALL {
        let p = paper_with(LAW).params;
        let flows = eha_sweep::model::flows(kind, &p);
        let groups: std::collections::BTreeSet<usize> = flows.iter().map(|f| f.group).collect();
        assert!(groups.len() >= 2, "{kind:?}: the leakage is a group of its own");
        let q = p.D * p.omega;
        for g in groups {
            for k in 0..kind.node_count() {
                let inflow: f64 = flows.iter().filter(|f| f.group == g && f.to == Some(k)).map(|f| f.q).sum();
                let outflow: f64 = flows.iter().filter(|f| f.group == g && f.from == Some(k)).map(|f| f.q).sum();
                assert!(
                    (inflow - outflow).abs() <= 1e-12 * q,
                    "{kind:?} group {g} node {k}: {inflow} in, {outflow} out"
                );
            }
            let outside_in: f64 = flows.iter().filter(|f| f.group == g && f.from.is_none()).map(|f| f.q).sum();
            let outside_out: f64 = flows.iter().filter(|f| f.group == g && f.to.is_none()).map(|f| f.q).sum();
            assert!((outside_in - outside_out).abs() <= 1e-12 * q, "{kind:?} group {g}");
        }
    }
}
