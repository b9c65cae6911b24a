//! The exports of `compare`: `compare.csv` (a row per node both studies
//! have) and the `compare` figure (the distribution of the paired
//! differences of each node's peak).

use crate::io::plot::{render, Figure, HLine, Item, Panel, Series};
use crate::io::tables::{num, Table};
use crate::stats::compare::Comparison;

/// `compare.csv`: per node, the pairs, each study's mean, median and 99th
/// percentile of the peak, the paired mean difference `b - a` with its
/// interval and standard deviation, each study's limit, exceedance share
/// and Wilks margin, and the paired difference of the exceedance shares
/// with Newcombe's interval.
pub fn table(c: &Comparison) -> Table {
    let header = [
        "node",
        "pairs",
        "mean_a_c",
        "mean_b_c",
        "mean_diff_k",
        "mean_diff_ci_lo",
        "mean_diff_ci_hi",
        "sd_diff_k",
        "p50_a_c",
        "p50_b_c",
        "p99_a_c",
        "p99_b_c",
        "limit_a_c",
        "limit_b_c",
        "p_exceed_a",
        "p_exceed_b",
        "p_exceed_diff",
        "p_exceed_diff_ci_lo",
        "p_exceed_diff_ci_hi",
        "margin_a_k",
        "margin_b_k",
        "confidence",
    ];
    let mut t = Table { header: header.iter().map(|s| s.to_string()).collect(), rows: Vec::new() };
    let lim = |l: Option<f64>| l.map_or(String::new(), |v| num(v, 4));
    let p = |x: f64| if x.is_finite() { format!("{x:.4e}") } else { String::new() };
    for n in &c.nodes {
        t.rows.push(vec![
            n.node.to_string(),
            n.pairs.to_string(),
            num(n.mean.0, 4),
            num(n.mean.1, 4),
            num(n.diff, 4),
            num(n.diff_ci.0, 4),
            num(n.diff_ci.1, 4),
            num(n.diff_sd, 4),
            num(n.p50.0, 4),
            num(n.p50.1, 4),
            num(n.p99.0, 4),
            num(n.p99.1, 4),
            lim(n.limit.0),
            lim(n.limit.1),
            p(n.p_exceed.0),
            p(n.p_exceed.1),
            p(n.p_diff),
            p(n.p_diff_ci.0),
            p(n.p_diff_ci.1),
            num(n.margin.0, 4),
            num(n.margin.1, 4),
            num(c.confidence, 2),
        ]);
    }
    t
}

/// `compare`: per node, the cumulative share of the variants against the
/// paired difference of its peak (b - a, K), a zero line: a curve left of
/// zero is a node that runs cooler in b, and its spread is how unevenly
/// the change acts across the variants.
pub fn figure(c: &Comparison) -> Result<Figure, String> {
    let panel = Panel {
        title: format!("paired difference of the peak, {} - {}", c.b, c.a),
        x_label: "peak in b - peak in a (K)".into(),
        y_label: "share of the variants".into(),
        series: c
            .nodes
            .iter()
            .map(|n| Series {
                label: n.node.to_string(),
                points: n
                    .diff_quantiles
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite())
                    .map(|(i, &v)| (v, (i as f64 + 0.5) / n.diff_quantiles.len() as f64))
                    .collect(),
            })
            .collect(),
        bands: vec![],
        hlines: vec![HLine { label: "median".into(), y: 0.5 }],
    };
    render("compare", &[Item::Lines(&panel)], 1, 760, 480)
}
