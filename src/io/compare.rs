//! The exports of `compare`: `compare.csv` (a row per node both studies
//! have) and the `compare` figure (the distribution of the paired
//! differences of each node's peak).

use crate::io::plot::{render, Figure, FigureError, HLine, Item, Panel, Series};
use crate::io::report::{html_escape, inline_svg, page_start, run_rows};
use crate::io::tables::{num, Table};
use crate::stats::compare::{Comparison, NodeComparison};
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
pub fn figure(c: &Comparison) -> Result<Figure, FigureError> {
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
    render("compare", &[Item::Lines(&panel)], 1, 920, 480)
}

/// `report.html`: the two folders, the table and the figure on one page.
pub fn report_html(c: &Comparison, fig: &Figure, data_files: &[String]) -> String {
    use crate::io::report::{percent, probability_text};
    let conf = percent(c.confidence);
    let mut h = page_start("eha-sweep compare", "Paired comparison", None);
    h.push_str("<section class=\"verdict\">\n<h2>Verdict</h2>\n");
    let limited: Vec<&NodeComparison> = c.nodes.iter().filter(|n| n.limit.0.is_some() && n.limit.1.is_some()).collect();
    let rising = c.nodes.iter().filter(|n| n.diff_ci.0 > 0.0).count();
    let falling = c.nodes.iter().filter(|n| n.diff_ci.1 < 0.0).count();
    let widest = c.nodes.iter().max_by(|a, b| a.diff.abs().total_cmp(&b.diff.abs()));
    let mut head = format!(
        "Against a, b's mean peak is higher at {rising} of {} nodes and lower at {falling} (each by its {conf} interval clear of zero).",
        c.nodes.len()
    );
    if let Some(w) = widest {
        let _ = write!(head, " The largest change is at {}: {:+.2} K.", w.node, w.diff);
    }
    let _ = writeln!(h, "<p class=\"head\">{}</p>", html_escape(&head));
    if !limited.is_empty() {
        h.push_str(
            "<table><tr><th class=\"t\">node</th><th>limit a / b (&deg;C)</th><th>margin a (K)</th><th>margin b (K)</th>\
<th>P(exceed) a</th><th>P(exceed) b</th>",
        );
        let _ = writeln!(h, "<th>P<sub>b</sub> - P<sub>a</sub> [{conf} interval]</th></tr>");
        for n in &limited {
            let _ = writeln!(
                h,
                "<tr><td class=\"t\"><code>{}</code></td><td>{} / {}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                html_escape(&n.node),
                n.limit.0.unwrap_or(f64::NAN),
                n.limit.1.unwrap_or(f64::NAN),
                n.margin.0,
                n.margin.1,
                probability_text(n.p_exceed.0, (f64::NAN, f64::NAN)),
                probability_text(n.p_exceed.1, (f64::NAN, f64::NAN)),
                signed_interval(n.p_diff, n.p_diff_ci)
            );
        }
        h.push_str("</table>\n");
    }
    h.push_str("<p class=\"note\">Every figure is over the pairs: variant i of b has the same inputs as variant i of a. \
The margins are each study's 95/95 (Wilks) margin to its own limit; P<sub>b</sub> - P<sub>a</sub> has Newcombe's interval for paired proportions (1998, method 10).</p>\n</section>\n");
    h.push_str("<h2>Paired differences of the peaks</h2>\n<div class=\"fig\">");
    h.push_str(inline_svg(&fig.svg));
    h.push_str("</div>\n<h2>Per node</h2>\n<table><tr><th class=\"t\">node</th><th>pairs</th><th>mean a (&deg;C)</th><th>mean b (&deg;C)</th>");
    let _ = writeln!(h, "<th>b - a (K) [{conf} interval]</th><th>sd of b - a (K)</th><th>p50 a / b (&deg;C)</th><th>p99 a / b (&deg;C)</th></tr>");
    for n in &c.nodes {
        let _ = writeln!(
            h,
            "<tr><td class=\"t\"><code>{}</code></td><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{:+.3} [{:+.3}, {:+.3}]</td><td>{:.3}</td><td>{:.2} / {:.2}</td><td>{:.2} / {:.2}</td></tr>",
            html_escape(&n.node),
            n.pairs,
            n.mean.0,
            n.mean.1,
            n.diff,
            n.diff_ci.0,
            n.diff_ci.1,
            n.diff_sd,
            n.p50.0,
            n.p50.1,
            n.p99.0,
            n.p99.1
        );
    }
    h.push_str("</table>\n<p class=\"note\">b - a is the mean of the paired differences of the peak, with Student's t interval.</p>\n<h2>Run</h2>\n<table>");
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
    h.push_str(&crate::io::report::files_section(data_files));
    h.push_str("</body></html>\n");
    h
}

/// A signed probability difference with its interval, two significant digits.
fn signed_interval(d: f64, ci: (f64, f64)) -> String {
    let g = |x: f64| if x == 0.0 { "0".to_string() } else { format!("{x:+.1e}") };
    if d.is_finite() {
        format!("{} [{}, {}]", g(d), g(ci.0), g(ci.1))
    } else {
        "-".to_string()
    }
}
