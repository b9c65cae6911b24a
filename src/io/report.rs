//! The statistics of a finished sweep and the files that carry them:
//! `summary.csv`, `exceedance.csv`, `sensitivity.csv`, `bands.csv`, the
//! figures and `report.html`. Pure functions of the rows and the bands, so
//! an unsharded run and a merge of its shards write the same bytes.

use crate::engine::bands::Bands;
use crate::engine::driver::{Plan, Row};
use crate::io::plot::{self, Band, Bars, HLine, Item, Panel};
use crate::model::EHA_NODES;
use crate::sampling::Method;
use crate::stats::sensitivity::{prcc, sobol_indices, spearman, SobolIndices};
use crate::stats::{self, PERCENTILES};
use std::fmt::Write as _;
use std::path::Path;

/// Bootstrap resamples for the Sobol intervals.
pub const BOOTSTRAP: usize = 200;

/// Statistics of one node's peak temperature.
#[derive(Clone, Debug)]
pub struct NodeSummary {
    pub node: &'static str,
    pub n: usize,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    /// (value, ci low, ci high) per entry of PERCENTILES.
    pub pct: Vec<(f64, Option<f64>, Option<f64>)>,
    pub mean_ci: (f64, f64),
}

/// Exceedance of one limit.
#[derive(Clone, Debug)]
pub struct Exceedance {
    pub node: String,
    pub limit_c: f64,
    pub n: usize,
    pub count: usize,
    pub probability: f64,
    pub ci: (f64, f64),
    /// (rank from the top, value) of the Wilks bound.
    pub wilks: Option<(u64, f64)>,
    /// First-crossing times of the variants that crossed (s), sorted.
    pub cross_sorted: Vec<f64>,
}

/// Everything the files are made from.
pub struct Stats {
    pub ok: usize,
    pub failed: usize,
    pub nodes: Vec<NodeSummary>,
    pub exceedance: Vec<Exceedance>,
    /// Per parameter, per node: (spearman, prcc).
    pub rank: Vec<Vec<(f64, f64)>>,
    /// Per node (Saltelli designs only).
    pub sobol: Option<Vec<SobolIndices>>,
    /// Saltelli blocks dropped because one of their runs failed.
    pub sobol_dropped: usize,
}

/// Compute every statistic from the rows (failed rows excluded).
pub fn compute(plan: &Plan, rows: &[Row]) -> Stats {
    let conf = plan.spec.confidence;
    let ok: Vec<&Row> = rows.iter().filter(|r| r.failure.is_none()).collect();
    let nodes = EHA_NODES
        .iter()
        .enumerate()
        .map(|(k, node)| {
            let x: Vec<f64> = ok.iter().map(|r| r.peak_c[k]).collect();
            let s = stats::sorted(&x);
            let (mean, std) = stats::mean_std(&x);
            let pct = PERCENTILES
                .iter()
                .map(|&(_, q)| {
                    let (lo, hi) = stats::quantile_ci_sorted(&s, q, conf);
                    (stats::quantile_sorted(&s, q), lo, hi)
                })
                .collect();
            NodeSummary {
                node,
                n: s.len(),
                mean,
                std,
                min: s.first().copied().unwrap_or(f64::NAN),
                max: s.last().copied().unwrap_or(f64::NAN),
                pct,
                mean_ci: if s.len() > 1 { stats::mean_ci(&x, conf) } else { (f64::NAN, f64::NAN) },
            }
        })
        .collect();
    let exceedance = plan
        .spec
        .limits
        .iter()
        .enumerate()
        .map(|(j, (k, node, lim))| {
            let x: Vec<f64> = ok.iter().map(|r| r.peak_c[*k]).collect();
            let count = x.iter().filter(|&&v| v > *lim).count();
            let s = stats::sorted(&x);
            let cross: Vec<f64> = ok.iter().map(|r| r.cross_s[j]).filter(|t| t.is_finite()).collect();
            Exceedance {
                node: node.clone(),
                limit_c: *lim,
                n: x.len(),
                count,
                probability: if x.is_empty() { f64::NAN } else { count as f64 / x.len() as f64 },
                ci: stats::clopper_pearson(count as u64, x.len() as u64, conf),
                wilks: stats::wilks_bound(&s, plan.spec.coverage, conf),
                cross_sorted: stats::sorted(&cross),
            }
        })
        .collect();
    let d = plan.spec.uncertain.len();
    let inputs: Vec<Vec<f64>> = (0..d).map(|j| ok.iter().map(|r| r.sampled[j]).collect()).collect();
    let rank = (0..d)
        .map(|j| {
            (0..8)
                .map(|k| {
                    let y: Vec<f64> = ok.iter().map(|r| r.peak_c[k]).collect();
                    if y.len() < d + 3 {
                        return (f64::NAN, f64::NAN);
                    }
                    (spearman(&inputs[j], &y), f64::NAN)
                })
                .collect::<Vec<_>>()
        })
        .collect::<Vec<_>>();
    // PRCC needs all inputs at once: one pass per node.
    let mut rank = rank;
    if ok.len() >= d + 3 && d > 0 {
        for k in 0..8 {
            let y: Vec<f64> = ok.iter().map(|r| r.peak_c[k]).collect();
            for (j, v) in prcc(&inputs, &y).into_iter().enumerate() {
                rank[j][k].1 = v;
            }
        }
    }
    let (sobol, sobol_dropped) = if plan.spec.method == Method::Saltelli { saltelli(plan, rows) } else { (None, 0) };
    Stats { ok: ok.len(), failed: rows.len() - ok.len(), nodes, exceedance, rank, sobol, sobol_dropped }
}

/// f(A), f(B) and f(AB_j) of one node over the base points.
type SaltelliOutputs = (Vec<f64>, Vec<f64>, Vec<Vec<f64>>);

fn saltelli(plan: &Plan, rows: &[Row]) -> (Option<Vec<SobolIndices>>, usize) {
    let d = plan.spec.uncertain.len();
    let block = d + 2;
    let mut dropped = 0;
    let mut per_node: Vec<SaltelliOutputs> = (0..8).map(|_| (vec![], vec![], vec![vec![]; d])).collect();
    for b in rows.chunks(block) {
        if b.len() < block || b.iter().any(|r| r.failure.is_some()) {
            dropped += 1;
            continue;
        }
        for (k, (fa, fb, fab)) in per_node.iter_mut().enumerate() {
            fa.push(b[0].peak_c[k]);
            fb.push(b[1].peak_c[k]);
            for j in 0..d {
                fab[j].push(b[2 + j].peak_c[k]);
            }
        }
    }
    if per_node[0].0.len() < 2 {
        return (None, dropped);
    }
    let conf = plan.spec.confidence;
    let out =
        per_node.iter().map(|(fa, fb, fab)| sobol_indices(fa, fb, fab, BOOTSTRAP, conf, plan.spec.seed)).collect();
    (Some(out), dropped)
}

fn num(x: f64, d: usize) -> String {
    if x.is_finite() {
        format!("{x:.d$}")
    } else {
        String::new()
    }
}

fn onum(x: Option<f64>, d: usize) -> String {
    x.map(|v| num(v, d)).unwrap_or_default()
}

/// `summary.csv`: per node, statistics of the peak temperature (C).
pub fn summary_csv(s: &Stats, conf: f64) -> String {
    let mut h = String::from("node,n,mean,std,min");
    for (name, _) in PERCENTILES {
        let _ = write!(h, ",{name}");
    }
    h.push_str(",max,mean_ci_lo,mean_ci_hi");
    for (name, _) in PERCENTILES {
        let _ = write!(h, ",{name}_ci_lo,{name}_ci_hi");
    }
    let _ = writeln!(h, ",confidence");
    for n in &s.nodes {
        let _ = write!(h, "{},{},{},{},{}", n.node, n.n, num(n.mean, 4), num(n.std, 4), num(n.min, 4));
        for p in &n.pct {
            let _ = write!(h, ",{}", num(p.0, 4));
        }
        let _ = write!(h, ",{},{},{}", num(n.max, 4), num(n.mean_ci.0, 4), num(n.mean_ci.1, 4));
        for p in &n.pct {
            let _ = write!(h, ",{},{}", onum(p.1, 4), onum(p.2, 4));
        }
        let _ = writeln!(h, ",{conf}");
    }
    h
}

/// `exceedance.csv`: per limit, the exceedance count and probability with
/// its Clopper-Pearson interval, the Wilks bound and the margin, and the
/// distribution of first-crossing times.
pub fn exceedance_csv(s: &Stats, conf: f64, coverage: f64) -> String {
    let mut h = String::from(
        "node,limit_c,n,exceed_count,probability,probability_ci_lo,probability_ci_hi,confidence,\
wilks_coverage,wilks_rank,wilks_bound_c,margin_c,crossed,first_cross_min_s,first_cross_p5_s,first_cross_p50_s,first_cross_p95_s,first_cross_max_s\n",
    );
    for e in &s.exceedance {
        let (rank, bound) = match e.wilks {
            Some((r, b)) => (r.to_string(), num(b, 4)),
            None => (String::new(), String::new()),
        };
        let margin = e.wilks.map(|(_, b)| num(e.limit_c - b, 4)).unwrap_or_default();
        let c = &e.cross_sorted;
        let q = |p: f64| if c.is_empty() { String::new() } else { num(stats::quantile_sorted(c, p), 3) };
        let _ = writeln!(
            h,
            "{},{},{},{},{},{},{},{conf},{coverage},{rank},{bound},{margin},{},{},{},{},{},{}",
            e.node,
            e.limit_c,
            e.n,
            e.count,
            num(e.probability, 6),
            num(e.ci.0, 6),
            num(e.ci.1, 6),
            c.len(),
            q(0.0),
            q(0.05),
            q(0.5),
            q(0.95),
            q(1.0),
        );
    }
    h
}

/// `sensitivity.csv`: per parameter and node, Spearman and PRCC of the peak
/// temperature, and the Sobol indices with bootstrap intervals when the
/// sweep used the Saltelli design.
pub fn sensitivity_csv(plan: &Plan, s: &Stats) -> String {
    let mut h = String::from(
        "parameter,node,spearman,prcc,sobol_first,sobol_first_ci_lo,sobol_first_ci_hi,sobol_total,sobol_total_ci_lo,sobol_total_ci_hi\n",
    );
    for (j, u) in plan.spec.uncertain.iter().enumerate() {
        for (k, node) in EHA_NODES.iter().enumerate() {
            let (sp, pr) = s.rank[j][k];
            let _ = write!(h, "{},{node},{},{}", u.key, num(sp, 4), num(pr, 4));
            match &s.sobol {
                Some(so) => {
                    let i = &so[k];
                    let _ = writeln!(
                        h,
                        ",{},{},{},{},{},{}",
                        num(i.first[j], 4),
                        num(i.first_ci[j].0, 4),
                        num(i.first_ci[j].1, 4),
                        num(i.total[j], 4),
                        num(i.total_ci[j].0, 4),
                        num(i.total_ci[j].1, 4)
                    );
                }
                None => h.push_str(",,,,,,\n"),
            }
        }
    }
    h
}

/// `bands.csv`: p5 / p50 / p95 of each node's temperature over time (C).
pub fn bands_csv(plan: &Plan, bands: &Bands) -> String {
    let mut h = String::from("time_s");
    for node in EHA_NODES {
        let _ = write!(h, ",{node}_p5_c,{node}_p50_c,{node}_p95_c");
    }
    h.push('\n');
    for (s, t) in plan.band_times.iter().enumerate() {
        let _ = write!(h, "{t:.3}");
        for k in 0..8 {
            for q in [0.05, 0.5, 0.95] {
                let _ = write!(h, ",{}", num(bands.quantile(s, k, q), 2));
            }
        }
        h.push('\n');
    }
    h
}

fn limit_of(plan: &Plan, k: usize) -> Option<f64> {
    plan.spec.limits.iter().find(|l| l.0 == k).map(|l| l.2)
}

/// Draw the sweep's figures into `dir`: `bands`, `peaks_histogram`,
/// `tornado` (PNG and SVG).
pub fn figures(dir: &Path, plan: &Plan, rows: &[Row], s: &Stats, bands: &Bands) -> Result<(), String> {
    let minutes: Vec<f64> = plan.band_times.iter().map(|t| t / 60.0).collect();
    let panels: Vec<Panel> = EHA_NODES
        .iter()
        .enumerate()
        .map(|(k, node)| {
            let q = |p: f64| (0..plan.band_times.len()).map(|i| bands.quantile(i, k, p)).collect::<Vec<_>>();
            Panel {
                title: format!("{node}: p5-p95 band, p50 line"),
                x_label: "time (min)".into(),
                y_label: "temperature (C)".into(),
                series: vec![],
                bands: vec![Band {
                    label: "p5 / p50 / p95".into(),
                    x: minutes.clone(),
                    lo: q(0.05),
                    mid: q(0.5),
                    hi: q(0.95),
                }],
                hlines: limit_of(plan, k).map(|l| HLine { y: l, label: format!("limit {l} C") }).into_iter().collect(),
            }
        })
        .collect();
    let items: Vec<Item> = panels.iter().map(Item::Lines).collect();
    plot::render(dir, "bands", &items, 4, 480, 340)?;

    let ok: Vec<&Row> = rows.iter().filter(|r| r.failure.is_none()).collect();
    let hists: Vec<Bars> = EHA_NODES
        .iter()
        .enumerate()
        .map(|(k, node)| {
            let x: Vec<f64> = ok.iter().map(|r| r.peak_c[k]).collect();
            let (lo, hi) = x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
            let nb = 40;
            let w = ((hi - lo) / nb as f64).max(1e-6);
            let mut counts = vec![0.0; nb];
            for v in &x {
                counts[(((v - lo) / w) as usize).min(nb - 1)] += 1.0;
            }
            Bars {
                title: format!("peak {node}"),
                x_label: "peak temperature (C)".into(),
                y_label: "variants".into(),
                bins: counts
                    .iter()
                    .enumerate()
                    .map(|(i, &c)| (lo + i as f64 * w, lo + (i + 1) as f64 * w, c))
                    .collect(),
                vline: limit_of(plan, k).map(|l| (l, format!("limit {l} C"))),
            }
        })
        .collect();
    if !ok.is_empty() {
        let items: Vec<Item> = hists.iter().map(Item::Bars).collect();
        plot::render(dir, "peaks_histogram", &items, 4, 420, 300)?;
    }

    // Tornado: the node of the first limit (or the pump outlet).
    let k = plan.spec.limits.first().map(|l| l.0).unwrap_or(crate::model::eha::OUTLET);
    if !plan.spec.uncertain.is_empty() {
        let (what, values): (&str, Vec<f64>) = match &s.sobol {
            Some(so) => ("Sobol total index", so[k].total.clone()),
            None => ("Spearman rank correlation", s.rank.iter().map(|r| r[k].0).collect()),
        };
        let mut bars: Vec<(String, f64)> =
            plan.spec.uncertain.iter().map(|u| u.key.clone()).zip(values).filter(|(_, v)| v.is_finite()).collect();
        bars.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0)));
        let t =
            plot::Tornado { title: format!("{what} of peak {} temperature", EHA_NODES[k]), x_label: what.into(), bars };
        plot::render_tornado(dir, "tornado", &t, 760, 90 + 34 * plan.spec.uncertain.len() as u32)?;
    }
    Ok(())
}

fn html_table(csv: &str, max_rows: usize) -> String {
    let mut out = String::from("<table>\n");
    for (i, line) in csv.lines().enumerate() {
        if i > max_rows {
            let _ = writeln!(out, "<tr><td colspan=\"99\">... see the CSV for all rows</td></tr>");
            break;
        }
        let tag = if i == 0 { "th" } else { "td" };
        out.push_str("<tr>");
        for cell in line.split(',') {
            let _ = write!(out, "<{tag}>{}</{tag}>", html_escape(cell));
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</table>\n");
    out
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// `report.html`: the tables and figures on one self-contained page.
pub fn report_html(
    plan: &Plan,
    s: &Stats,
    files: &[(&str, String)],
    dir: &Path,
    run_info: &[(String, String)],
) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>eha-sweep: {name}</title>\n<style>\
body{{font-family:sans-serif;max-width:1300px;margin:2em auto;color:#222}}table{{border-collapse:collapse;font-size:12px;margin:1em 0}}\
td,th{{border:1px solid #bbb;padding:2px 6px;text-align:right}}th{{background:#eee}}svg{{max-width:100%;height:auto}}\
.fig{{margin:1em 0}}</style></head><body>\n<h1>Thermal sweep: {name}</h1>\n<p>{desc}</p>\n",
        name = html_escape(&plan.case.name),
        desc = html_escape(&plan.case.description)
    );
    h.push_str("<h2>Run</h2>\n<table>\n");
    for (k, v) in run_info {
        let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", html_escape(k), html_escape(v));
    }
    let _ = writeln!(h, "<tr><th>variants ok / failed</th><td>{} / {}</td></tr>\n</table>", s.ok, s.failed);
    h.push_str("<h2>Uncertain parameters</h2>\n<table><tr><th>parameter</th><th>distribution</th></tr>\n");
    for u in &plan.spec.uncertain {
        let _ = writeln!(h, "<tr><td>{}</td><td>{}</td></tr>", u.key, html_escape(&format!("{:?}", u.dist)));
    }
    h.push_str("</table>\n");
    for (title, name) in [
        ("Exceedance of the certification limits", "exceedance.csv"),
        ("Peak temperatures (C)", "summary.csv"),
        ("Sensitivity", "sensitivity.csv"),
    ] {
        if let Some((_, text)) = files.iter().find(|f| f.0 == name) {
            let _ = writeln!(h, "<h2>{title}</h2>\n<p>From <code>{name}</code>.</p>");
            h.push_str(&html_table(text, 80));
        }
    }
    for (title, stem) in [
        ("Temperature bands over time", "bands"),
        ("Peak temperature histograms", "peaks_histogram"),
        ("Sensitivity (tornado)", "tornado"),
    ] {
        if let Ok(svg) = std::fs::read_to_string(dir.join(format!("{stem}.svg"))) {
            let _ = writeln!(h, "<h2>{title}</h2>\n<div class=\"fig\">");
            // Inline the SVG (its XML declaration dropped) so the page is one file.
            let body = svg.find("<svg").map(|i| &svg[i..]).unwrap_or(&svg);
            h.push_str(body);
            h.push_str("</div>\n");
        }
    }
    h.push_str("</body></html>\n");
    h
}
