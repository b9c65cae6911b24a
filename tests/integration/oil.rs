//! The temperature-dependent oil law (MODEL.md, "Temperature-dependent
//! oil"): against an independent integration of the law written here from
//! MODEL.md's equations, the energy balance at every step, the runaway,
//! Newton's steady state, the vectorised kernel against the reference to
//! the bit, and bad input.

use crate::model_md::{Md, Op};
use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::reference::ReferenceBackend;
use eha_sweep::engine::{Backend, ChunkJob, Failure};
use eha_sweep::input::case::Case;
use eha_sweep::input::reference::PAPER_FIG6_TOML;
use eha_sweep::integrate::{integrate, steady_state_of, TimeGrid};
use eha_sweep::model::params::to_kelvin;
use eha_sweep::model::schedule::Schedule;

/// MIL-PRF-5606's two points (docs/FLUIDS.md), efficiencies at 90 C oil.
const LAW: &str = "T_ref = 90.0\nT_nu1 = -40.0\nnu_1 = 495.0\nT_nu2 = 100.0\nnu_2 = 5.1\nf_visc = 0.5\nn_film = 0.4\n";

/// The paper's reference case with `params` added to its parameters.
fn paper_with(params: &str) -> Case {
    let text = PAPER_FIG6_TOML.replacen("[parameters]\n", &format!("[parameters]\n{params}"), 1);
    Case::parse("paper-with-law.toml", &text).unwrap()
}

/// The constant operating point's signals of `case`.
fn nominal(case: &Case) -> Vec<f64> {
    Schedule::constant(case.model.net.basis.clone()).signals(0.0)
}

#[test]
fn simulate_agrees_with_an_independent_integration_of_the_law() {
    let case = paper_with(LAW);
    let sim = eha_sweep::engine::simulate::simulate(&case).unwrap();
    let dt = sim.dt_s;
    let p = &case.params;
    let oracle = Md::of(p);
    let every = (case.simulation.output_interval_s / dt).round() as usize;
    let mut worst: f64 = 0.0;
    let mut i = 0;
    crate::model_md::integrate(
        &crate::model_md::Knots::constant(),
        case.simulation.t_end_s,
        dt,
        &case.initial_state(p),
        |op, y| oracle.eha_rhs(op, y),
        |_, y| {
            i += 1;
            if i % every == 0 {
                let row = &sim.primary.temps_c[i / every];
                for k in 0..row.len() {
                    worst = worst.max((row[k] - (y[k] - 273.15)).abs());
                }
            }
        },
    );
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
    let p = &case.params;
    let a = case.system(p);
    let sched = Schedule::constant(case.model.net.basis.clone());
    let grid = TimeGrid::new(&sched, 3600.0, 0.1);
    let oracle = Md::of(p);
    let mut worst: f64 = 0.0;
    integrate(&a, &sched, &grid, &case.initial_state(p), |_, _, y| {
        let [shaft, load, to_ambient, stored] = oracle.eha_balance(&Op::NOMINAL, y);
        worst = worst.max(((shaft - load - to_ambient - stored) / shaft).abs());
    })
    .unwrap();
    eprintln!("energy balance with the law: worst residual {worst:.3e} of P_shaft");
    assert!(worst < 5e-3, "worst residual {worst} of P_shaft");
}

#[test]
fn newton_steady_state_is_the_long_time_state() {
    let case = paper_with(LAW);
    let a = case.system(&case.params);
    let s = nominal(&case);
    let ss = steady_state_of(&a, &s).unwrap();
    let d = a.rhs(&s, &ss);
    assert!(d.iter().all(|v| v.abs() < 1e-9), "residual {d:?}");
    let sched = Schedule::constant(case.model.net.basis.clone());
    let grid = TimeGrid::new(&sched, 6.0 * 3600.0, 0.1);
    let e = integrate(&a, &sched, &grid, &case.initial_state(&case.params), |_, _, _| {}).unwrap();
    for k in 0..case.model.node_count() {
        assert!((e.last[k] - ss[k]).abs() < 1e-3, "node {k}: {} vs {}", e.last[k], ss[k]);
    }
    // The law's feedback moves the steady state above the constant-property one.
    let plain = paper_with("");
    let ps = steady_state_of(&plain.system(&plain.params), &s).unwrap();
    assert!(ss[1] > ps[1] + 0.5, "outlet {} with the law vs {} without", ss[1], ps[1]);
}

#[test]
fn a_runaway_is_a_failure_with_its_time() {
    // Efficiencies measured at 50 C oil: at the paper's 117 C the leakage
    // grows until it reaches the pump flow.
    let case = paper_with(&LAW.replace("T_ref = 90.0", "T_ref = 50.0"));
    let err = eha_sweep::engine::simulate::simulate(&case).unwrap_err();
    assert!(matches!(err, eha_sweep::engine::simulate::SimulateError::Halted(_)), "{err}");
    let err = err.to_string();
    assert!(err.contains("ran away at t = ") && err.contains("pump_outlet -> cylinder"), "{err}");
    assert!(matches!(
        steady_state_of(&case.system(&case.params), &nominal(&case)),
        Err(eha_sweep::integrate::SteadyError::Runaway { .. })
    ));
    // In a sweep, on the fast and the reference backend alike.
    let p = plan("tests/fixtures/oil-runaway-sweep.toml", 16);
    let fast = outputs(&p, &CpuBackend::default());
    let reference = outputs(&p, &ReferenceBackend);
    let runaways: Vec<f64> = fast
        .iter()
        .filter_map(|o| match o.failure {
            Some(Failure::Runaway { at_s, ref flow }) => {
                assert_eq!(flow, "pump_outlet -> cylinder", "the first flow of Q_d in the network file");
                Some(at_s)
            }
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
    let mut p = plan("tests/fixtures/oil-sweep.toml", 11);
    let fast = outputs(&p, &CpuBackend::default());
    assert!(fast.iter().all(|o| o.failure.is_none()));
    assert_eq!(fast, outputs(&p, &ReferenceBackend));
    assert_eq!(fast, outputs(&p, &CpuBackend::portable()));
    *p.case.params.get_mut("n_film").unwrap() = 0.0;
    assert_eq!(outputs(&p, &CpuBackend::default()), outputs(&p, &ReferenceBackend));
}

#[test]
fn a_schedule_that_ramps_every_channel_is_the_reference_to_the_bit() {
    let p = plan("tests/fixtures/oil-sweep.toml", 9);
    let sched = crate::common::every_channel_ramps();
    let grid = TimeGrid::new(&sched, 600.0, 0.1);
    let samples = grid.sample_steps(30.0);
    let n = p.total_runs();
    let params: Vec<_> = (0..n).map(|i| p.params(i)).collect();
    // The EHA, and the conventional pump with the same parameters.
    let eha: Vec<_> = params.iter().map(|q| p.system(q)).collect();
    let conv = p.case.conventional_for(&params[0]).expect("the conventional pump beside the EHA");
    let conv_sched = crate::common::columns_for(&conv.0, &sched);
    let convs: Vec<_> =
        params.iter().map(|q| p.case.conventional_for(q).unwrap()).map(|(m, q, _)| m.system(&q)).collect();
    for (systems, sched) in [(eha, &sched), (convs, &conv_sched)] {
        assert!(!systems[0].is_affine());
        let y0: Vec<f64> = params.iter().flat_map(|q| vec![to_kelvin(q.value("T_0")); systems[0].n]).collect();
        let limits = vec![(1usize, 330.0)];
        let job = ChunkJob {
            systems: &systems,
            y0: &y0,
            schedule: sched,
            grid: &grid,
            band_steps: &samples,
            limits: &limits,
        };
        assert_eq!(
            CpuBackend::default().run(&job).unwrap(),
            ReferenceBackend.run(&job).unwrap(),
            "{} nodes",
            systems[0].n
        );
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
    let ss = steady_state_of(&case.system(&fit.params), &case.final_signals()).unwrap();
    assert!((ss[1] - to_kelvin(117.0)).abs() < 2e-3);
}

/// Mass balance with the law on: the network compiler checks every oil
/// node's balance coefficient by coefficient of the channels and r()
/// (NETWORKS.md); the EHA's leakage terms (r(pump_outlet)) balance on their
/// own, so the model balances at any ratio. A flow moved to the wrong node
/// is refused, naming the node.
#[test]
fn every_group_of_flows_balances_on_its_own() {
    let text = eha_sweep::input::network::builtin_text("eha").unwrap();
    assert!(eha_sweep::input::network::parse("eha.toml", text).is_ok());
    // The accumulator's boost flow taken as the internal leakage's rate.
    let bad = text.replacen(
        "from = \"accumulator\"\nto = \"pump_inlet\"\nrate = \"Q_el\"",
        "from = \"accumulator\"\nto = \"pump_inlet\"\nrate = \"Q_il\"",
        1,
    );
    assert_ne!(bad, text);
    let case = "network = \"bad.toml\"\n[simulation]\nt_end_s = 10.0\n";
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bad.toml"), &bad).unwrap();
    let f = dir.path().join("case.toml");
    std::fs::write(&f, case).unwrap();
    let e = Case::load(&f).unwrap_err();
    assert_eq!(e.key, "node.pump_inlet", "{e}");
    assert!(e.message.contains("mass balance") && e.message.contains("r(pump_outlet)"), "{e}");
}
