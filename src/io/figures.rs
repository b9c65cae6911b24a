//! The sweep's figures, drawn from the statistics, the rows and the bands
//! into [`Figure`]s (SVG text and PNG bytes); nothing here touches a file.

use crate::engine::bands::Bands;
use crate::engine::plan::Plan;
use crate::engine::row::Row;
use crate::engine::simulate::{Simulation, Trace};
use crate::io::plot::{self, Band, Bars, Figure, FigureError, HLine, Item, Panel, Series};
use crate::stats::sweep::Stats;

fn limit_of(plan: &Plan, k: usize) -> Option<f64> {
    plan.spec.limits.iter().find(|l| l.index == k).map(|l| l.limit_c)
}

/// The sweep's figures: `bands`, `peaks_histogram` (when a variant
/// succeeded) and `tornado` (when a parameter is uncertain and a variant
/// succeeded).
pub fn figures(plan: &Plan, rows: &[Row], s: &Stats, bands: &Bands) -> Result<Vec<Figure>, FigureError> {
    let ok = crate::stats::sweep::pooled_rows(plan, rows);
    let panels = band_panels(plan, bands, ok.is_empty());
    let band_items: Vec<Item> = panels.iter().map(Item::Lines).collect();
    let hists = histograms(plan, &ok);
    let hist_items: Vec<Item> = hists.iter().map(Item::Bars).collect();
    let tornado = (!plan.spec.uncertain.is_empty() && !ok.is_empty()).then(|| tornado(plan, rows, s));
    // The three drawings are independent: render them at once.
    let tornado_h = 90 + 34 * plan.spec.uncertain.len() as u32;
    let (bands_fig, (hist_fig, tornado_fig)) = rayon::join(
        || plot::render("bands", &band_items, 3, 480, 340),
        || {
            rayon::join(
                || (!ok.is_empty()).then(|| plot::render("peaks_histogram", &hist_items, 3, 440, 300)).transpose(),
                || tornado.as_ref().map(|t| plot::render_tornado("tornado", t, 760, tornado_h)).transpose(),
            )
        },
    );
    let mut out = vec![bands_fig?];
    out.extend(hist_fig?);
    out.extend(tornado_fig?);
    Ok(out)
}

/// Per node, the p5-p95 band over time with its median and the node's
/// limit; with no successful variant (`empty`) the panel says so, its axes
/// and the limit kept so that the figure still reads.
fn band_panels(plan: &Plan, bands: &Bands, empty: bool) -> Vec<Panel> {
    let minutes: Vec<f64> = plan.band_times.iter().map(|t| t / 60.0).collect();
    plan.model()
        .nodes()
        .iter()
        .enumerate()
        .map(|(k, node)| {
            let q = |p: f64| (0..plan.band_times.len()).map(|i| bands.quantile(i, k, p)).collect::<Vec<_>>();
            let (title, band) = if empty {
                (format!("{node}: no successful variant"), vec![])
            } else {
                let band =
                    Band { label: "p5 / p50 / p95".into(), x: minutes.clone(), lo: q(0.05), mid: q(0.5), hi: q(0.95) };
                (format!("{node}: p5-p95 band, p50 line"), vec![band])
            };
            Panel {
                title,
                x_label: "time (min)".into(),
                y_label: "temperature (C)".into(),
                series: vec![],
                bands: band,
                hlines: limit_of(plan, k).map(|l| HLine { y: l, label: format!("limit {l} C") }).into_iter().collect(),
                x_span: minutes.first().zip(minutes.last()).map(|(a, b)| (*a, *b)),
            }
        })
        .collect()
}

/// Per node, a 40-bin histogram of the peaks of the rows `ok`, with the
/// node's limit.
fn histograms(plan: &Plan, ok: &[&Row]) -> Vec<Bars> {
    plan.model()
        .nodes()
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
        .collect()
}

/// The tornado of the focus node (the first limit's, or the hottest): the
/// total Sobol index where the design has it, else Spearman's correlation,
/// largest first.
fn tornado(plan: &Plan, rows: &[Row], s: &Stats) -> plot::Tornado {
    let k = crate::stats::sweep::focus_node(plan, rows);
    let (what, values): (&str, Vec<f64>) = match &s.sobol {
        Some(so) => ("Sobol total index", so[k].total.clone()),
        None => ("Spearman rank correlation", s.rank.iter().map(|r| r[k].0).collect()),
    };
    let mut bars: Vec<(String, f64)> =
        plan.spec.uncertain.iter().map(|u| u.key.clone()).zip(values).filter(|(_, v)| v.is_finite()).collect();
    bars.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0)));
    plot::Tornado {
        title: format!("{what} of peak {} temperature", plan.model().nodes()[k]),
        x_label: what.into(),
        bars,
    }
}

/// The figure of a simulation, `temperatures`: the case's model (for the
/// EHA the paper's Fig. 6) and the conventional pump beside it where asked
/// (its Fig. 8), temperature against time in minutes.
pub fn simulation_figure(case: &crate::input::case::Case, sim: &Simulation) -> Result<Figure, FigureError> {
    let panel = |tr: &Trace, title: String| Panel {
        title,
        x_label: "time (min)".into(),
        y_label: "temperature (C)".into(),
        series: tr
            .nodes
            .iter()
            .enumerate()
            .map(|(k, node)| Series {
                label: node.to_string(),
                points: tr.time_s.iter().zip(&tr.temps_c).map(|(t, r)| (t / 60.0, r[k])).collect(),
            })
            .collect(),
        bands: vec![],
        hlines: vec![],
        x_span: None,
    };
    let title = |tr: &Trace| match tr.network.as_str() {
        "eha" => format!("EHA, eight nodes ({})", case.name),
        "conventional" => "Conventional pump with tank, four nodes".to_string(),
        other => format!("{other}, {} nodes ({})", tr.nodes.len(), case.name),
    };
    let mut first = panel(&sim.primary, title(&sim.primary));
    if case.name == "paper-fig6" && case.model.name() == "eha" {
        first.hlines = vec![
            HLine { y: 117.0, label: "paper Fig. 6: pump outlet 117 C".into() },
            HLine { y: 105.0, label: "paper Fig. 6: cylinder shell 105 C".into() },
        ];
    }
    let mut panels = vec![first];
    if let Some(c) = &sim.conventional {
        panels.push(panel(c, title(c)));
    }
    let items: Vec<Item> = panels.iter().map(Item::Lines).collect();
    plot::render("temperatures", &items, items.len(), 960, 520)
}
