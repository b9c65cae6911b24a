//! The exporters on a small hand-made result, against golden files in
//! `tests/golden/`: what the CSV tables, a figure and the report look like
//! byte for byte. A deliberate change of format regenerates them with
//! `UPDATE_GOLDEN=1 cargo test --release exporters`, and the diff is
//! reviewed like code.

use crate::common::root;
use eha_sweep::engine::bands::Bands;
use eha_sweep::engine::row::Row;
use eha_sweep::engine::Failure;
use eha_sweep::io::plot::{render_tornado, Tornado};
use eha_sweep::io::{report, tables};
use eha_sweep::stats::sensitivity::SobolIndices;
use eha_sweep::stats::shapley::ShapleyEffects;
use eha_sweep::stats::sweep::{Exceedance, NodeSummary, Percentile, Stats};
use eha_sweep::stats::PERCENTILES;

fn golden(name: &str, got: &[u8]) {
    let path = root().join("tests/golden").join(name);
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&path, got).unwrap();
        return;
    }
    let want = std::fs::read(&path).unwrap_or_else(|_| panic!("{}: missing; run with UPDATE_GOLDEN=1", path.display()));
    assert!(
        want == got,
        "{name} differs from tests/golden/{name}:\n--- golden\n{}\n--- now\n{}",
        String::from_utf8_lossy(&want),
        String::from_utf8_lossy(got)
    );
}

/// Two nodes, two parameters, one limit: every kind of cell (a missing
/// interval, an empty crossing list, Sobol indices) appears once.
fn stats() -> Stats {
    let node = |node: &'static str, shift: f64, with_ci: bool| NodeSummary {
        node: node.to_string(),
        n: 100,
        mean: 80.0 + shift,
        std: 1.25,
        min: 77.5 + shift,
        max: 84.0 + shift,
        pct: PERCENTILES
            .iter()
            .map(|&(name, q)| Percentile {
                name,
                q,
                value: 78.0 + shift + 5.0 * q,
                ci: if with_ci && q < 0.99 {
                    (Some(77.9 + shift + 5.0 * q), Some(78.1 + shift + 5.0 * q))
                } else {
                    (None, None)
                },
            })
            .collect(),
        mean_ci: (79.75 + shift, 80.25 + shift),
    };
    Stats {
        confidence: 0.95,
        coverage: 0.95,
        parameters: vec!["k_fwp".into(), "eta_hm".into()],
        ok: 100,
        failed: 1,
        nodes: vec![node("inlet", 0.0, true), node("outlet", 4.0, false)],
        exceedance: vec![
            Exceedance {
                index: 1,
                node: "outlet".into(),
                limit_c: 87.5,
                n: 100,
                count: 3,
                probability: 0.03,
                ci: (0.006_229, 0.085_176),
                wilks: Some((2, 87.25)),
                cross_sorted: vec![610.5, 700.0, 1200.25],
            },
            Exceedance {
                index: 0,
                node: "inlet".into(),
                limit_c: 95.0,
                n: 100,
                count: 0,
                probability: 0.0,
                ci: (0.0, 0.036_217),
                wilks: None,
                cross_sorted: vec![],
            },
        ],
        rank: vec![vec![(0.5, 0.61), (0.25, f64::NAN)], vec![(-0.75, -0.8), (0.1, 0.2)]],
        sobol: Some(vec![
            SobolIndices {
                first: vec![0.3, 0.6],
                first_ci: vec![(0.25, 0.35), (0.5, 0.7)],
                total: vec![0.35, 0.66],
                total_ci: vec![(0.3, 0.4), (0.6, 0.72)],
            };
            2
        ]),
        sobol_dropped: 0,
        shapley: None,
    }
}

#[test]
fn tables_match_their_golden_files() {
    let s = stats();
    golden("summary.csv", &tables::summary(&s).to_csv());
    golden("exceedance.csv", &tables::exceedance(&s).to_csv());
    golden("sensitivity.csv", &tables::sensitivity(&s).to_csv());
    let mut b = Bands::new(2, 2);
    for v in [[300.0f32, 310.0, 301.0, 312.0], [302.0, 311.0, 303.5, 313.25]] {
        b.add(&v);
    }
    golden("bands.csv", &tables::bands(&["inlet", "outlet"], &[0.0, 30.0], &b).to_csv());
}

#[test]
fn sensitivity_csv_carries_shapley_columns_only_where_asked() {
    let mut s = stats();
    s.shapley = Some(vec![ShapleyEffects { effect: vec![0.4, 0.6], ci: vec![(0.35, 0.45), (f64::NAN, f64::NAN)] }; 2]);
    let csv = String::from_utf8(tables::sensitivity(&s).to_csv()).unwrap();
    let mut lines = csv.lines();
    assert!(lines.next().unwrap().ends_with(",sobol_total_ci_hi,shapley,shapley_ci_lo,shapley_ci_hi"));
    assert!(lines.next().unwrap().ends_with(",0.4000,0.3500,0.4500"), "{csv}");
    assert!(lines.nth(1).unwrap().ends_with(",0.6000,,"), "{csv}");
    let plain = String::from_utf8(tables::sensitivity(&stats()).to_csv()).unwrap();
    assert!(!plain.contains("shapley"));
}

#[test]
fn variants_csv_quotes_what_needs_it_and_reads_back() {
    let (case, spec) = eha_sweep::jobs::sweep::load_sweep(
        &root().join("sweeps/conventional-pump.toml"),
        &eha_sweep::jobs::sweep::Overrides::default(),
    )
    .unwrap();
    assert_eq!(case.model.name(), "conventional");
    let mut ok = Row::blank(spec.uncertain.len(), spec.limits.len());
    ok.index = 0;
    for (j, v) in ok.sampled.iter_mut().enumerate() {
        *v = 0.1 + j as f64 / 3.0;
    }
    ok.peak_c = (0..4).map(|k| 40.0 + k as f64 + 0.123_4).collect();
    ok.t_peak_s = (0..4).map(|k| 100.0 * k as f64 + 0.2).collect();
    ok.final_c = (0..4).map(|k| 39.0 + k as f64).collect();
    ok.cross_s = vec![Some(1234.5), None];
    let failed = Row::failed(1, ok.sampled.clone(), 2, Failure::Other("odd \"reason\", with a comma".into()));
    let bytes = eha_sweep::io::variants::variants_csv(&case.model, &spec, &[ok.clone(), failed.clone()]);
    golden("variants.csv", &bytes);
    let dir = crate::common::scratch();
    let path = dir.path().join("variants.csv");
    std::fs::write(&path, &bytes).unwrap();
    let back = eha_sweep::io::variants::read_variants(&path, &case.model, &spec).unwrap();
    assert_eq!(back.len(), 2);
    assert_eq!(back[0].peak_c[..4], ok.peak_c[..4]);
    assert_eq!(back[0].cross_s, ok.cross_s);
    assert_eq!(back[0].sampled, ok.sampled);
    assert_eq!(back[1].failure.as_ref().unwrap().to_string(), "odd \"reason\", with a comma");
    // A file of the other model's columns is refused, naming the column.
    let eha = crate::common::paper().model;
    let err = eha_sweep::io::variants::read_variants(&path, &eha, &spec).unwrap_err();
    assert!(
        matches!(&err, eha_sweep::io::variants::ReadVariantsError::Columns { want, .. } if want == "peak_pump_inlet_c"),
        "{err}"
    );
    assert!(err.to_string().contains("peak_pump_inlet_c"), "{err}");
}

#[test]
fn a_figure_and_the_report_match_their_golden_files() {
    let t = Tornado {
        title: "Sobol total index of peak outlet temperature".into(),
        x_label: "Sobol total index".into(),
        bars: vec![("eta_hm".into(), 0.66), ("k_fwp".into(), -0.35)],
    };
    let fig = render_tornado("tornado", &t, 400, 160).unwrap();
    golden("tornado.svg", fig.svg.as_bytes());
    assert!(fig.png.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
    let plan = small_plan();
    let s = stats();
    let info = vec![("sweep file".to_string(), "small-sweep.toml".to_string())];
    let html =
        report::report_html(&plan, &s, &["summary.csv".to_string(), "exceedance.csv".to_string()], &[fig], &info);
    golden("report.html", html.as_bytes());
}

/// `sensitivity_time.csv` of hand-made indices on a plan of four nodes,
/// two inputs and three band times: every kind of cell (a negative
/// correlation, an index with no interval, a measure not defined).
#[test]
fn sensitivity_time_csv_matches_its_golden_file() {
    use eha_sweep::stats::time_indices::TimeIndices;
    let (case, spec) = eha_sweep::jobs::sweep::load_sweep(
        &root().join("tests/fixtures/time-golden.toml"),
        &eha_sweep::jobs::sweep::Overrides::default(),
    )
    .unwrap();
    let plan = eha_sweep::engine::plan::Plan::new(case, spec, eha_sweep::engine::plan::Shard::WHOLE).unwrap();
    let (times, nodes, d) = (plan.band_times.len(), plan.model().node_count(), plan.spec.uncertain.len());
    assert_eq!((times, nodes, d), (3, 4, 2), "the fixture's shape");
    let cells = times * nodes * d;
    let value = |scale: f64| (0..cells).map(|i| scale * (i as f64 - 7.5) / 16.0).collect::<Vec<f64>>();
    let ci = |v: &[f64]| v.iter().map(|x| (x - 0.0625, x + 0.125)).collect::<Vec<_>>();
    let mut first = value(0.5);
    first[0] = f64::NAN; // not defined at t = 0, where nothing varies yet
    let total = value(1.0);
    let spearman = value(-1.0);
    let prcc = value(0.75);
    let mut total_ci = ci(&total);
    total_ci[5] = (f64::NAN, f64::NAN);
    let ti = TimeIndices {
        times,
        nodes,
        d,
        first_ci: ci(&first),
        total_ci,
        spearman_ci: ci(&spearman),
        prcc_ci: ci(&prcc),
        first,
        total,
        spearman,
        prcc,
        groups: 4,
        rank_rows: 16,
        blocks: 8,
    };
    let csv = eha_sweep::io::sensitivity::sensitivity_time(&plan, &ti).to_csv();
    golden("sensitivity_time.csv", &csv);
}

/// The plan of `tests/fixtures/small-sweep.toml`.
fn small_plan() -> eha_sweep::engine::plan::Plan {
    let (case, spec) = eha_sweep::jobs::sweep::load_sweep(
        &root().join("tests/fixtures/small-sweep.toml"),
        &eha_sweep::jobs::sweep::Overrides::default(),
    )
    .unwrap();
    eha_sweep::engine::plan::Plan::new(case, spec, eha_sweep::engine::plan::Shard::WHOLE).unwrap()
}

/// The report opens with the verdict: each limit's bound and margin, and
/// against a required probability pass, fail or undecided as its interval
/// (0.0062 to 0.085 for the outlet here) lies below, above or around it.
#[test]
fn the_report_opens_with_a_verdict_on_each_limit() {
    let mut plan = small_plan();
    let s = stats();
    let html = |plan: &eha_sweep::engine::plan::Plan| report::report_html(plan, &s, &[], &[], &[]);
    let page = html(&plan);
    let verdict = page.find("<h2>Verdict</h2>").expect("a verdict");
    assert!(verdict < page.find("<h2>").unwrap() + 1, "the verdict is the first section");
    // The outlet's limit 87.5 C against its Wilks bound 87.25 C: margin 0.25 K.
    assert!(page.contains("<td>87.5</td><td>87.25</td><td>0.25</td>"), "{page}");
    assert!(page.contains("3.0e-2 [6.2e-3, 8.5e-2]"), "{page}");
    assert!(!page.contains("<th>verdict</th>"), "no requirement, no verdict column");
    for (required, word) in [(0.1, "pass"), (0.005, "fail"), (0.05, "undecided")] {
        plan.spec.required_probability = Some(required);
        let page = html(&plan);
        assert!(page.contains(&format!("<tr class=\"{word}\">")), "{required}: {word}\n{page}");
        assert!(page.contains(&format!("<td>{word}</td></tr>")), "{required}: {word}");
    }
}

/// `compare.csv` of a hand-made comparison: a node with limits in both
/// studies, one without (empty cells), a NaN margin.
#[test]
fn compare_csv_matches_its_golden_file() {
    use eha_sweep::stats::compare::{Comparison, NodeComparison};
    let node = |name: &str, limit: (Option<f64>, Option<f64>)| NodeComparison {
        node: name.to_string(),
        pairs: 98,
        mean: (80.125, 81.5),
        diff: 1.375,
        diff_ci: (1.25, 1.5),
        diff_sd: 0.625,
        p50: (80.0, 81.25),
        p99: (84.5, 86.0),
        limit,
        p_exceed: if limit.0.is_some() { (0.02, 0.05) } else { (f64::NAN, f64::NAN) },
        p_diff: if limit.0.is_some() { 0.03 } else { f64::NAN },
        p_diff_ci: if limit.0.is_some() { (0.001, 0.0712) } else { (f64::NAN, f64::NAN) },
        margin: if limit.0.is_some() { (2.5, f64::NAN) } else { (f64::NAN, f64::NAN) },
        diff_quantiles: (0..100).map(|i| 1.0 + i as f64 / 100.0).collect(),
    };
    let c = Comparison {
        a: "results/a".into(),
        b: "results/b".into(),
        confidence: 0.95,
        excluded: 2,
        nodes: vec![node("outlet", (Some(87.5), Some(87.5))), node("inlet", (None, None))],
    };
    golden("compare.csv", &eha_sweep::io::compare::table(&c).to_csv());
}

/// `timeseries.csv` and `steady_state.csv` of a hand-made simulation: an
/// EHA-like trace with a steady state and a conventional one without.
#[test]
fn simulation_csvs_match_their_golden_files() {
    use eha_sweep::engine::simulate::{Simulation, Trace};
    let trace = |network: &str, steady: bool| Trace {
        network: network.to_string(),
        nodes: vec!["inlet".into(), "outlet".into()],
        time_s: vec![0.0, 10.0, 20.0],
        temps_c: vec![vec![20.0, 20.0], vec![21.25, 23.5], vec![22.0, 24.125]],
        extremes: eha_sweep::integrate::Extremes {
            peak: vec![295.15, 297.275],
            t_peak: vec![20.0, 20.0],
            last: vec![295.15, 297.275],
        },
        steady_c: steady.then(|| vec![25.0, 27.5]),
        steady_error: (!steady).then(|| "no steady state".to_string()),
        rise_63_s: vec![Some(12.5), None],
        rise_90_s: vec![None, None],
    };
    let sim = Simulation {
        primary: trace("eha", true),
        conventional: Some(trace("conventional", false)),
        dt_s: 0.2,
        stable_step_s: 0.4,
        steps: 100,
        step_check: eha_sweep::engine::accuracy::StepCheck {
            dt: 0.2,
            halving_change_k: 1e-5,
            tolerance_k: 0.01,
            stable_dt: 0.2,
            fixed: false,
            compared: 1,
        },
    };
    golden("timeseries.csv", eha_sweep::io::timeseries::timeseries_csv(&sim.primary).as_bytes());
    golden("steady_state.csv", eha_sweep::io::timeseries::steady_state_csv(&sim).as_bytes());
}

/// The peer export (`io::peers`, read by `benches/peers/numba_mission.py`)
/// holds the systems and the grid the kernels integrate: a plain RK4 on
/// the exported arrays alone, as a peer would write it, gives the
/// reference backend's peaks and finals within rounding.
#[test]
fn the_peer_export_integrates_to_the_reference() {
    use eha_sweep::engine::reference::ReferenceBackend;
    let p = crate::common::plan("sweeps/certification-hot-day.toml", 5);
    let ex = eha_sweep::io::peers::export(&p).unwrap();
    let file = |name: &str| &ex.files.iter().find(|(n, _)| *n == name).unwrap().1;
    let f64s = |name: &str| -> Vec<f64> {
        file(name).chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect()
    };
    let (coef, y0, sig, hs) = (f64s("coef.bin"), f64s("y0.bin"), f64s("sig.bin"), f64s("h.bin"));
    let terms: Vec<usize> =
        file("terms.bin").chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]]) as usize).collect();
    let meta = String::from_utf8(file("meta.json").clone()).unwrap();
    let (n, e) = (p.case.model.node_count(), terms.len() / 3);
    assert!(meta.contains(&format!("\"nodes\": {n}")) && meta.contains(&format!("\"terms\": {e}")), "{meta}");
    let ns = sig.len() / (3 * hs.len());
    let reference = crate::common::outputs(&p, &ReferenceBackend);
    for (v, want) in reference.iter().enumerate() {
        let c = &coef[v * e..(v + 1) * e];
        let rhs = |s: &[f64], x: &[f64]| -> Vec<f64> {
            let mut dy = vec![0.0; n];
            for (t, &cv) in terms.chunks_exact(3).zip(c) {
                let xv = if t[1] == n { 1.0 } else { x[t[1]] };
                dy[t[0]] += cv * s[t[2]] * xv;
            }
            dy
        };
        let mut y = y0[v * n..(v + 1) * n].to_vec();
        let mut peak = y.clone();
        for (i, &h) in hs.iter().enumerate() {
            let st = |k: usize| &sig[(i * 3 + k) * ns..(i * 3 + k + 1) * ns];
            let add = |a: &[f64], b: &[f64], f: f64| -> Vec<f64> { a.iter().zip(b).map(|(p, q)| p + f * q).collect() };
            let k1 = rhs(st(0), &y);
            let k2 = rhs(st(1), &add(&y, &k1, 0.5 * h));
            let k3 = rhs(st(1), &add(&y, &k2, 0.5 * h));
            let k4 = rhs(st(2), &add(&y, &k3, h));
            for k in 0..n {
                y[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
                peak[k] = peak[k].max(y[k]);
            }
        }
        for k in 0..n {
            assert!(
                (peak[k] - want.peak[k]).abs() < 1e-8,
                "variant {v} node {k}: peak {} vs {}",
                peak[k],
                want.peak[k]
            );
            assert!((y[k] - want.last[k]).abs() < 1e-8, "variant {v} node {k}: final {} vs {}", y[k], want.last[k]);
        }
    }
}
