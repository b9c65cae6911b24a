//! Thermal networks from files (NETWORKS.md): the built-in EHA written
//! again by someone else (other order, other let names) gives the built-in's
//! temperatures; random valid networks agree with an independent
//! integration of NETWORKS.md (`oracle`) and the GPU with the CPU; every
//! invalid network is refused naming its key, with nothing written.

use crate::common::{bin, root, scratch, shared_gpu, stderr};
use crate::oracle;
use crate::random_network::random_network;
use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::{Backend, ChunkJob};
use eha_sweep::input::case::Case;
use eha_sweep::integrate::{integrate, TimeGrid};
use std::path::Path;

/// A case of the fixture `eha-reordered.toml` with the text of sweep
/// `sweep` (its `base` chain resolved from `sweeps/`).
fn reordered(sweep: &str) -> Case {
    let dir = root().join("tests/fixtures/networks");
    let text = std::fs::read_to_string(root().join("sweeps").join(sweep)).unwrap();
    let text = text.replace("base = \"", "base = \"../../../sweeps/");
    // The conventional-pump comparison is a built-in pairing only.
    let text = text.replace("conventional = true", "conventional = false");
    let text = format!("network = \"eha-reordered.toml\"\n{text}");
    Case::parse(&dir.join("reordered-case.toml").display().to_string(), &text).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_network_written_again_gives_the_built_in_temperatures() {
    // The fixture was written from NETWORKS.md's tables by someone else:
    // the same nodes and terms in another order, other let names.
    for sweep in ["paper-fig6.toml", "mission-profile.toml"] {
        let ours = Case::load(&root().join("sweeps").join(sweep)).unwrap();
        let theirs = reordered(sweep);
        assert_eq!(theirs.model.name(), "eha-reordered");
        assert_ne!(theirs.model.nodes(), ours.model.nodes(), "the fixture orders its nodes differently");
        let t_end = ours.simulation.t_end_s.min(1800.0);
        let grid = TimeGrid::new(&ours.schedule, t_end, 0.2);
        let run = |c: &Case| {
            let mut out = Vec::new();
            let a = c.system(&c.params);
            integrate(&a, &c.schedule, &grid, &c.initial_state(&c.params), |_, _, y| out.push(y.to_vec())).unwrap();
            out
        };
        let (a, b) = (run(&ours), run(&theirs));
        let map: Vec<usize> = ours.model.nodes().iter().map(|id| theirs.model.node_index(id).unwrap()).collect();
        let mut worst: f64 = 0.0;
        for (x, y) in a.iter().zip(&b) {
            for (k, &j) in map.iter().enumerate() {
                worst = worst.max((x[k] - y[j]).abs());
            }
        }
        eprintln!("{sweep}: the fixture against the built-in EHA: {worst:.2e} K at most");
        assert!(worst < 1e-9, "{sweep}: {worst} K");
    }
}

/// A random network's case, its files written into `dir`, without its
/// fixed `dt_s` (the automatic step then has to be accurate).
fn random_case(dir: &Path, seed: u64, n: usize) -> (Case, String, String) {
    let (net, case) = random_network(seed, n);
    let case = case.replace("dt_s = 0.01\n", "");
    std::fs::write(dir.join("network.toml"), &net).unwrap();
    let file = dir.join(format!("case-{seed}.toml"));
    std::fs::write(&file, &case).unwrap();
    let c = Case::load(&file).unwrap_or_else(|e| panic!("seed {seed}, {n} nodes: {e}\n{net}\n{case}"));
    (c, net, case)
}

/// Random valid networks of 3 to 20 nodes (scheduled channels, affine
/// heat terms, the oil law in about half of them, fast oil nodes) run by
/// the project at its automatic step against the independent oracle at a
/// fine step: within 0.05 K at every sample, peak and final.
#[test]
fn random_networks_agree_with_an_independent_integration() {
    let dir = scratch();
    let mut worst_all: f64 = 0.0;
    for (seed, n) in [(1u64, 3usize), (2, 5), (3, 8), (4, 11), (5, 14), (6, 20), (7, 4), (8, 17), (9, 9), (10, 6)] {
        let (case, net, text) = random_case(dir.path(), seed, n);
        let sim = eha_sweep::engine::simulate::simulate(&case).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let interval = case.simulation.output_interval_s;
        let o = oracle::simulate(&net, &text, 2e-3, interval).unwrap_or_else(|e| panic!("seed {seed}: oracle: {e}"));
        let ours = &sim.primary;
        let map: Vec<usize> = ours.nodes.iter().map(|id| o.nodes.iter().position(|x| x == id).unwrap()).collect();
        let mut worst: f64 = 0.0;
        for (i, &t) in ours.time_s.iter().enumerate() {
            let Some(j) = o.times.iter().position(|&u| (u - t).abs() < 1e-6) else { continue };
            for (k, &m) in map.iter().enumerate() {
                worst = worst.max((ours.temps_c[i][k] - o.temps_c[j][m]).abs());
            }
        }
        for (k, &m) in map.iter().enumerate() {
            worst = worst.max((ours.extremes.peak[k] - 273.15 - o.peak_c[m]).abs());
            worst = worst.max((ours.extremes.last[k] - 273.15 - o.final_c[m]).abs());
        }
        eprintln!(
            "random network {seed} ({n} nodes, law {}): dt {} s ({}), worst {worst:.2e} K",
            case.model.law,
            sim.dt_s,
            sim.step_check.describe()
        );
        assert!(worst < 0.05, "seed {seed}, {n} nodes: {worst} K from the oracle");
        worst_all = worst_all.max(worst);
    }
    eprintln!("random networks against the oracle: {worst_all:.2e} K at most");
}

/// The GPU (f32 on the rise) against the CPU on random networks of other
/// sizes than the built-in ones.
#[test]
fn random_networks_on_the_gpu_match_the_cpu() {
    let Some(g) = shared_gpu() else { return };
    let dir = scratch();
    for (seed, n) in [(21u64, 3usize), (22, 13), (23, 20)] {
        let (case, _, _) = random_case(dir.path(), seed, n);
        let dt = case.step(&case.params).unwrap().min(0.05);
        let grid = case.grid_with(dt);
        let bands = grid.sample_steps(case.simulation.output_interval_s);
        let systems = vec![case.system(&case.params); 3];
        let mut y0: Vec<f64> = Vec::new();
        for v in 0..3 {
            y0.extend(case.initial_state(&case.params).iter().map(|t| t + 2.0 * v as f64));
        }
        let job = ChunkJob {
            systems: &systems,
            y0: &y0,
            schedule: &case.schedule,
            grid: &grid,
            band_steps: &bands,
            limits: &[],
        };
        let a = g.run(&job).unwrap();
        let b = CpuBackend::default().run(&job).unwrap();
        let mut worst: f64 = 0.0;
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.failure, y.failure, "seed {seed}");
            if x.failure.is_some() {
                continue;
            }
            for k in 0..n {
                worst = worst.max((x.peak[k] - y.peak[k]).abs()).max((x.last[k] - y.last[k]).abs());
            }
            for (u, v) in x.bands.iter().zip(&y.bands) {
                worst = worst.max((u - v).abs() as f64);
            }
        }
        eprintln!("random network {seed} ({n} nodes, law {}) on the GPU: {worst:.2e} K from the CPU", case.model.law);
        assert!(worst < 0.05, "seed {seed}: GPU and CPU differ by {worst} K");
    }
}

/// Every kernel size (4 and 8 nodes, and the wide kernels of 16 to 64) on
/// every instruction set: random networks of 3 to 40 nodes, nine variants
/// each (a full block and a padded one) from different initial states,
/// with limits that some variants cross, on a constant operating point (the
/// step-map kernels where the oil is constant, the law's otherwise) and on
/// the network's own schedule (the ramp kernels). The native, AVX2 and
/// portable kernels give the same bits, and they agree with the reference
/// backend.
#[test]
fn every_kernel_size_gives_the_same_bits_on_every_instruction_set() {
    use eha_sweep::engine::reference::ReferenceBackend;
    use eha_sweep::model::schedule::Schedule;
    let dir = scratch();
    let mut step_maps = 0;
    for (seed, n) in [(31u64, 3usize), (32, 7), (33, 13), (34, 13), (35, 24), (36, 24), (37, 40), (38, 40)] {
        let (case, _, _) = random_case(dir.path(), seed, n);
        let dt = case.step(&case.params).unwrap().min(0.05);
        let constant = Schedule::constant(case.schedule.basis.clone());
        for sched in [&constant, &case.schedule] {
            let grid = TimeGrid::new(sched, 120.0, dt);
            let bands = grid.sample_steps(10.0);
            let systems = vec![case.system(&case.params); 9];
            let y0: Vec<f64> = (0..9)
                .flat_map(|v| case.initial_state(&case.params).into_iter().map(move |t| t + 3.0 * v as f64 - 12.0))
                .collect();
            let mut job =
                ChunkJob { systems: &systems, y0: &y0, schedule: sched, grid: &grid, band_steps: &bands, limits: &[] };
            // Limits half way from variant 4's start to its peak, on the
            // first and the last node.
            let free = ReferenceBackend.run(&job).unwrap();
            let limits: Vec<(usize, f64)> =
                [0, n - 1].iter().map(|&k| (k, 0.5 * (y0[4 * n + k] + free[4].peak[k]))).collect();
            job.limits = &limits;
            let reference = ReferenceBackend.run(&job).unwrap();
            let portable = CpuBackend::portable().run(&job).unwrap();
            let what = format!("seed {seed}, {n} nodes, law {}, constant {}", case.model.law, sched.is_constant());
            assert_eq!(CpuBackend::default().run(&job).unwrap(), portable, "{what}: native");
            assert_eq!(CpuBackend::avx2().run(&job).unwrap(), portable, "{what}: AVX2");
            for (v, (x, y)) in portable.iter().zip(&reference).enumerate() {
                assert_eq!(x.failure, y.failure, "{what}: variant {v}");
                assert_eq!(x.cross, y.cross, "{what}: variant {v} crossings");
                for k in 0..n {
                    assert!((x.peak[k] - y.peak[k]).abs() < 1e-7, "{what}: variant {v} node {k} peak");
                    assert!((x.last[k] - y.last[k]).abs() < 1e-7, "{what}: variant {v} node {k} final");
                }
            }
            if sched.is_constant() && !case.model.law {
                step_maps += 1;
            }
        }
    }
    // Not a test that cannot fail: the step-map kernels ran on the wide
    // sizes too (the seeds give constant oil at 13, 24 and 40 nodes).
    assert!(step_maps >= 4, "{step_maps} networks on step maps");
}

/// A small valid network to break: two oil volumes pumped in a loop, a
/// shell, a boundary.
const SMALL: &str = r#"name = "small"
[parameters]
rho = 850.0
c_p = 1800.0
alpha_p = 7e-4
T_0 = { value = 20.0, unit = "C" }
T_a = { value = 20.0, unit = "C" }
q = { value = 1e-4, unit = "m^3/s", min = 0.0 }
p = { value = 1e7, unit = "Pa" }
V = { value = 5e-5, unit = "m^3", min = 0.0, exclusive = "min" }
G = { value = 5.0, unit = "W/K" }
m = 2.0
[channels]
speed = { nominal = "q", schedule = "frac" }
T_a = { nominal = "T_a", schedule = "offset" }
p_hi = { nominal = "p" }
[let]
Q = "speed"
[[node]]
id = "low"
kind = "oil"
volume = "V"
pressure = "1e5"
[[node]]
id = "high"
kind = "oil"
volume = "V"
pressure = "p_hi"
[[node]]
id = "shell"
kind = "solid"
capacity = "m * 500"
[[boundary]]
id = "air"
temperature = "T_a"
[[flow]]
from = "low"
to = "high"
rate = "Q"
[[flow]]
from = "high"
to = "low"
rate = "Q"
[[conductance]]
a = "high"
b = "shell"
value = "G"
[[conductance]]
a = "shell"
b = "air"
value = "G"
[[heat]]
node = "high"
power = "Q * p_hi * 0.1"
"#;

/// Run `simulate` on network `net` with a case `extra` (after its name
/// and network lines): exit 2, `key` and `what` in the one-line message,
/// no panic, no results folder.
fn refused(net: &str, extra: &str, key: &str, what: &str) {
    let dir = scratch();
    std::fs::write(dir.path().join("net.toml"), net).unwrap();
    // Top-level keys of `extra` (a line before its first table) go first.
    let (top, rest) = match extra.find('[') {
        Some(0) | None if !extra.starts_with("model") => ("", extra),
        _ => (extra, ""),
    };
    std::fs::write(
        dir.path().join("case.toml"),
        format!("name = \"bad\"\nnetwork = \"net.toml\"\n{top}[simulation]\nt_end_s = 60.0\n{rest}"),
    )
    .unwrap();
    let o = bin().current_dir(dir.path()).args(["simulate", "case.toml", "--out", "out"]).output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{key}: {err}");
    assert!(err.contains(&format!("`{key}`")), "expected `{key}` in: {err}");
    assert!(err.contains(what), "expected {what:?} in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(!dir.path().join("out").exists(), "{key}: wrote results");
}

#[test]
fn the_small_network_is_valid() {
    let dir = scratch();
    std::fs::write(dir.path().join("net.toml"), SMALL).unwrap();
    std::fs::write(dir.path().join("case.toml"), "network = \"net.toml\"\n[simulation]\nt_end_s = 60.0\n").unwrap();
    let o = bin().current_dir(dir.path()).args(["simulate", "case.toml", "--out", "out"]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("network small (3 nodes)"), "{out}");
    let ts = std::fs::read_to_string(dir.path().join("out/timeseries.csv")).unwrap();
    assert!(ts.starts_with("time_s,low_c,high_c,shell_c\n"), "{ts}");
}

/// Every check of NETWORKS.md before anything runs: exit 2 naming the key.
#[test]
fn invalid_networks_are_refused_naming_the_key() {
    let r = |a: &str, b: &str| SMALL.replacen(a, b, 1);
    // Names.
    refused(&r("Q = \"speed\"", "Q = \"sped\""), "", "let.Q", "unknown name `sped`; did you mean `speed`?");
    refused(&r("id = \"shell\"", "id = \"high\""), "", "node[3].id", "duplicate id");
    refused(&r("id = \"air\"", "id = \"shell\""), "", "boundary[1].id", "duplicate id");
    refused(
        &r("from = \"low\"\nto = \"high\"", "from = \"lo\"\nto = \"high\""),
        "",
        "flow[1].from",
        "did you mean `low`?",
    );
    refused(&r("from = \"low\"\nto = \"high\"", "from = \"high\"\nto = \"high\""), "", "flow[1].to", "ends differ");
    refused(&r("kind = \"solid\"", "kind = \"metal\""), "", "node.shell.kind", "\"oil\" or \"solid\"");
    refused(
        &r("volume = \"V\"\npressure = \"1e5\"", "volume = \"V\"\npresure = \"1e5\""),
        "",
        "node.low.presure",
        "did you mean `pressure`?",
    );
    refused(&r("m = 2.0", "m = 2.0\npi = 3.0"), "", "parameters.pi", "reserved");
    refused(&r("[let]\nQ = \"speed\"", "[let]\nQ = \"speed\"\nq = \"2\""), "", "let.q", "share one namespace");
    // Mass balance at a named oil node, with the imbalance.
    refused(
        &r("from = \"high\"\nto = \"low\"\nrate = \"Q\"", "from = \"high\"\nto = \"low\"\nrate = \"Q * 0.9\""),
        "",
        "node.low",
        "mass balance",
    );
    // A temperature in a rate, directly and through a let.
    refused(&r("rate = \"Q\"", "rate = \"Q * T(shell) / 300\""), "", "flow[1].rate", "a temperature T() in a rate");
    refused(&r("Q = \"speed\"", "Q = \"speed * T(low) / 300\""), "", "flow[1].rate", "let `Q`");
    // A channel in a denominator (inside a let: the let is named).
    refused(&r("Q = \"speed\"", "Q = \"1e-8 / speed\""), "", "let.Q", "a channel in a denominator");
    refused(&r("Q = \"speed\"", "Q = \"speed / (1 + T(low))\""), "", "let.Q", "a temperature T() in a denominator");
    // A power that is not affine in the temperatures.
    refused(
        &r("power = \"Q * p_hi * 0.1\"", "power = \"T(high) * T(shell) * 1e-3\""),
        "",
        "heat[1].power",
        "not affine in the temperatures",
    );
    // A channel or r() in a volume, a capacity that is not parameter-only.
    refused(
        &r("volume = \"V\"\npressure = \"p_hi\"", "volume = \"V * speed\"\npressure = \"p_hi\""),
        "",
        "node.high.volume",
        "a channel in a volume",
    );
    refused(
        &r("capacity = \"m * 500\"", "capacity = \"m * 500 * r(low)\""),
        "",
        "node.shell.capacity",
        "r() in a capacity",
    );
    // r() of a solid, `^` of a channel to a non-integer power.
    refused(
        &r("value = \"G\"\n[[conductance]]", "value = \"G * r(shell)\"\n[[conductance]]"),
        "",
        "conductance[1].value",
        "a solid node",
    );
    refused(&r("Q = \"speed\"", "Q = \"speed^1.5\""), "", "let.Q", "non-negative integer literal exponent");
    // A solid node with a flow, a heat term into a boundary, a
    // conductance between two boundaries.
    refused(
        &r("from = \"low\"\nto = \"high\"", "from = \"low\"\nto = \"shell\""),
        "",
        "flow[1].to",
        "a solid node has no flows",
    );
    refused(&r("node = \"high\"", "node = \"air\""), "", "heat[1].node", "boundary");
    refused(&r("[[boundary]]\nid = \"air\"\ntemperature = \"T_a\"", "[[boundary]]\nid = \"air\"\ntemperature = \"T_a\"\n[[boundary]]\nid = \"sky\"\ntemperature = \"T_a\"\n[[conductance]]\na = \"sky\"\nb = \"air\"\nvalue = \"G\""), "", "conductance[1].b", "two boundaries");
    // A cycle in the named expressions.
    refused(
        &r("[let]\nQ = \"speed\"", "[let]\nQ = \"speed + A - A\"\nA = \"B\"\nB = \"A\""),
        "",
        "let.A",
        "a cycle in the named expressions: A -> B -> A",
    );
    // A rate that is negative at a knot of the case's schedule.
    refused(SMALL, "[schedule]\ntime_s = [0, 30]\nspeed_frac = [1, -0.5]\n", "flow[1].rate", "a rate >= 0");
    // Schedule columns: undeclared channel, the other kind, no schedule.
    refused(
        SMALL,
        "[schedule]\ntime_s = [0, 30]\nfan_frac = [1, 1]\n",
        "schedule.fan_frac",
        "declares no channel `fan`",
    );
    refused(
        SMALL,
        "[schedule]\ntime_s = [0, 30]\nspeed_offset = [0, 1]\n",
        "schedule.speed_offset",
        "a fraction (`speed_frac`)",
    );
    refused(SMALL, "[schedule]\ntime_s = [0, 30]\np_hi_frac = [1, 1]\n", "schedule.p_hi_frac", "has no schedule");
    // A case's parameters: one the network does not declare, one out of its range.
    refused(SMALL, "[parameters]\nVV = 1e-5\n", "parameters.VV", "did you mean `V`?");
    refused(SMALL, "[parameters]\nV = 0.0\n", "parameters.V", "> 0 m^3");
    // The oil law with one to three of its four points.
    refused(
        SMALL,
        "[parameters]\nT_nu1 = 40.0\nnu_1 = 14.0\nT_ref = 50.0\nf_visc = 0.5\n",
        "parameters.T_nu2",
        "missing",
    );
    refused(
        SMALL,
        "[parameters]\nT_nu1 = 40.0\nnu_1 = 14.0\nT_nu2 = 100.0\nnu_2 = 0.25\nT_ref = 50.0\nf_visc = 0.5\n",
        "parameters.nu_2",
        "above 0.3",
    );
    // network and model together.
    refused(SMALL, "model = \"eha\"\n", "network", "together");
    // More than 64 nodes.
    let mut big = SMALL.to_string();
    for k in 0..62 {
        big.push_str(&format!("[[node]]\nid = \"s{k}\"\nkind = \"solid\"\ncapacity = \"1\"\n"));
    }
    refused(&big, "", "node", "1 to 64");
}

/// The electric EHA is the built-in EHA term for term plus its motor and
/// drive: with the motor flange joint cut (G_sp near 0) and the drive
/// heat left on its own nodes, its eight EHA nodes follow the built-in
/// EHA on the hot-day mission.
#[test]
fn the_electric_eha_contains_the_built_in_eha() {
    let sweep = std::fs::read_to_string(root().join("sweeps/electric-eha-hot-day.toml")).unwrap();
    let cut = sweep.replace("[parameters]\n", "[parameters]\nG_sp = 1e-30\n");
    let dir = root().join("sweeps");
    let electric = Case::parse(&dir.join("x.toml").display().to_string(), &cut).unwrap_or_else(|e| panic!("{e}"));
    let eha_text = cut.replace("model = \"electric-eha\"", "model = \"eha\"");
    // The motor's parameters and limits are not the EHA's.
    let eha_text: String = eha_text
        .lines()
        .filter(|l| !["G_sp", "R_20", "k_t", "G_ws", "winding", "heatsink"].iter().any(|k| l.starts_with(k)))
        .collect::<Vec<_>>()
        .join("\n");
    let eha = Case::parse(&dir.join("y.toml").display().to_string(), &eha_text).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(electric.model.nodes().len(), 11);
    let grid = TimeGrid::new(&eha.schedule, 3600.0, 0.2);
    let run = |c: &Case| {
        let mut out = Vec::new();
        integrate(&c.system(&c.params), &c.schedule, &grid, &c.initial_state(&c.params), |_, _, y| {
            out.push(y.to_vec())
        })
        .unwrap();
        out
    };
    let (a, b) = (run(&eha), run(&electric));
    let mut worst: f64 = 0.0;
    for (x, y) in a.iter().zip(&b) {
        for (k, id) in eha.model.nodes().iter().enumerate() {
            worst = worst.max((x[k] - y[electric.model.node_index(id).unwrap()]).abs());
        }
    }
    eprintln!("electric EHA with the flange cut against the built-in EHA: {worst:.2e} K at most");
    assert!(worst < 1e-9, "{worst} K");
}

/// docs/NETWORKS.md's worked example: its snippets are the example files'
/// text, the example runs and prints what the guide shows, and the heat
/// term the guide offers in place of the conductance is the same physics.
#[test]
fn the_worked_example_of_the_guide_runs() {
    let guide = std::fs::read_to_string(root().join("docs/NETWORKS.md")).unwrap();
    let example = guide.split("## Worked example").nth(1).unwrap().split("\n## ").next().unwrap();
    let net = std::fs::read_to_string(root().join("docs/examples/eha-cooler.toml")).unwrap();
    let case = std::fs::read_to_string(root().join("docs/examples/eha-cooler-case.toml")).unwrap();
    let mut blocks = 0;
    for block in example.split("```toml\n").skip(1) {
        let text: String =
            block.split("```").next().unwrap().lines().map(|l| l.trim_start()).collect::<Vec<_>>().join("\n");
        let text = text.trim_end();
        assert!(
            net.contains(text) || case.contains(text),
            "docs/NETWORKS.md's snippet is not in the example files:\n{text}"
        );
        blocks += 1;
    }
    assert_eq!(blocks, 5);
    let o = bin()
        .current_dir(root())
        .args(["simulate", "docs/examples/eha-cooler-case.toml", "--out"])
        .arg(scratch().path().join("out"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    for line in [
        "network eha-cooler (9 nodes):",
        "  pump_outlet            59.13     59.13     59.13        189",
        "  cooler                 54.59",
    ] {
        assert!(out.contains(line) && example.contains(line), "`{line}` in the output and the guide:\n{out}");
    }
    // The conductance written as a heat term affine in T().
    let dir = scratch();
    let heat = net.replace(
        "[[conductance]]\na = \"cooler\"\nb = \"ambient\"\nvalue = \"UA_oc\"",
        "[[heat]]\nnode = \"cooler\"\npower = \"UA_oc * (T(ambient) - T(cooler))\"",
    );
    assert_ne!(heat, net);
    std::fs::write(dir.path().join("eha-cooler.toml"), heat).unwrap();
    let a = Case::load(&root().join("docs/examples/eha-cooler-case.toml")).unwrap();
    let b = Case::parse(&dir.path().join("case.toml").display().to_string(), &case).unwrap_or_else(|e| panic!("{e}"));
    let steady =
        |c: &Case| eha_sweep::integrate::steady_state_of(&c.system(&c.params), &c.schedule.signals(0.0)).unwrap();
    let (sa, sb) = (steady(&a), steady(&b));
    assert_eq!(sa.len(), 9);
    for (x, y) in sa.iter().zip(&sb) {
        assert!((x - y).abs() < 1e-9, "{x} {y}");
    }
}

/// The report lists the network's nodes, terms and parameters, and the
/// manifest keeps the network's text.
#[test]
fn the_report_and_manifest_describe_the_network() {
    let dir = scratch();
    let out = dir.path().join("e");
    let o = bin()
        .current_dir(root())
        .args(["run", "sweeps/electric-eha-hot-day.toml", "--samples", "40", "--backend", "cpu", "-q", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<h2>Network: electric-eha (11 nodes)</h2>"), "no network section");
    let net = eha_sweep::input::network::builtin("electric-eha").unwrap();
    for n in &net.nodes {
        assert!(
            html.contains(&format!(
                "<td class=\"t\"><code>{}</code></td><td class=\"t\">{}</td>",
                n.id,
                if n.oil { "oil" } else { "solid" }
            )),
            "{}",
            n.id
        );
    }
    assert!(html.contains(
        "<td class=\"t\">heat</td><td class=\"t\"><code>winding</code></td><td class=\"t\"><code>I^2*R_20*(1 + alpha_cu*(T(winding) - T_20))</code></td>"
    ));
    assert!(html.contains(
        "<tr><td class=\"t\"><code>I</code></td><td class=\"t\"><code>D*dp/(2*pi*eta_hm*k_t)</code></td></tr>"
    ));
    assert!(html.contains("<tr><td class=\"t\"><code>R_20</code></td><td>0.31923</td><td>ohm</td>"));
    assert!(html.contains("<tr><th>step accuracy</th><td class=\"t\">accurate: halving it moves"));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["network"]["name"], "electric-eha");
    assert_eq!(m["network"]["nodes"], 11);
    let text = std::fs::read_to_string(root().join("models/electric-eha.toml")).unwrap();
    assert_eq!(m["network"]["text"].as_str().unwrap(), text);
}
