//! The exports of `compare`: `compare.csv` (a row per node both studies
//! have) and the `compare` figure (the distribution of the paired
//! differences of each node's peak).

use crate::io::plot::{render, Figure, HLine, Item, Panel, Series};
use crate::io::report::{html_escape, html_table, inline_svg, page_start, run_rows};
use crate::io::tables::{num, Table};
use crate::stats::compare::Comparison;
use std::fmt::Write as _;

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
        x_span: None,
    };
    render("compare", &[Item::Lines(&panel)], 1, 760, 480)
}

/// `report.html`: the two folders, the table and the figure on one page.
pub fn report_html(c: &Comparison, table: &Table, fig: &Figure) -> String {
    let mut h = page_start("eha-sweep compare", "Paired comparison", None);
    h.push_str("<table>");
    run_rows(
        &mut h,
        &[
            ("a (baseline)".to_string(), c.a.clone()),
            ("b (change)".to_string(), c.b.clone()),
            ("pairs left out (a variant failed in one study)".to_string(), c.excluded.to_string()),
            ("confidence".to_string(), c.confidence.to_string()),
        ],
    );
    h.push_str("</table>\n");
    let _ = writeln!(
        h,
        "<h2>Per node (compare.csv)</h2>\n<p>{}</p>",
        html_escape(
            "Every figure over the pairs: variant i of b has the same inputs as variant i of a. mean_diff_k is the \
mean of the paired differences of the peak (b - a) with Student's t interval; p_exceed_diff is P_b - P_a with Newcombe's \
interval for paired proportions (1998, method 10); the margins are each study's 95/95 (Wilks) margins to its own limit."
        )
    );
    h.push_str(&html_table(table, 40));
    h.push_str("<h2>Paired differences of the peaks</h2>\n");
    h.push_str(inline_svg(&fig.svg));
    h.push_str("\n</body></html>\n");
    h
}
