//! `report.html`: a study's verdict, figures and compact tables on one
//! self-contained page, drawn from [`Stats`] and the [`Figure`]s the other
//! exporters made.

use crate::engine::plan::Plan;
use crate::io::plot::Figure;
use crate::stats::sweep::Stats;
use crate::stats::verdict::Verdict;
use std::fmt::Write as _;

pub(crate) fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The page's one stylesheet: a readable column on screen, and a print
/// layout that fits A4 and Letter (14 mm margins leave about 180 mm, so
/// every table and figure is sized to the column, never wider).
const STYLE: &str =
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.35}\
table{border-collapse:collapse;font-size:12px;margin:.6em 0}\
td,th{border:1px solid #bbb;padding:2px 6px;text-align:right;vertical-align:top}th{background:#eee}\
td.t,th.t{text-align:left}svg{max-width:100%;height:auto}.fig{margin:1em 0}.note{font-size:12px;color:#444}\
.verdict{border:2px solid #888;padding:.4em 1em;margin:1em 0}.verdict p.head{font-size:1.1em;font-weight:bold}\
tr.pass td{background:#e3f4e1}tr.fail td{background:#f9dcdc}tr.undecided td{background:#fbf0d0}\
.heat{display:inline-block;margin:0 1.5em .8em 0;vertical-align:top}.heat td{min-width:3.2em}\
@page{margin:14mm}\
@media print{body{max-width:none;margin:0;padding:0;font-size:10pt}table{font-size:8.5pt}\
h2{break-after:avoid}tr,.fig,.verdict,.heat{break-inside:avoid}a{color:inherit;text-decoration:none}\
.fig svg{max-height:240mm}}";

/// The head of every report page (one style), its `<h1>` and, if given, a
/// paragraph under it.
pub(crate) fn page_start(title: &str, heading: &str, desc: Option<&str>) -> String {
    let mut h = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title>\n<style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
        html_escape(title),
        html_escape(heading)
    );
    if let Some(d) = desc.filter(|d| !d.is_empty()) {
        let _ = writeln!(h, "<p>{}</p>", html_escape(d));
    }
    h
}

/// The rows of a "Run" table: a header cell and a value per entry.
pub(crate) fn run_rows(h: &mut String, run_info: &[(String, String)]) {
    for (k, v) in run_info {
        let _ = writeln!(h, "<tr><th>{}</th><td class=\"t\">{}</td></tr>", html_escape(k), html_escape(v));
    }
}

/// The "Uncertain parameters" section: each input's distribution in the
/// short notation, beside the parameter's unit and meaning.
pub(crate) fn uncertain_section(plan: &Plan) -> String {
    let mut h = String::from(
        "<h2>Uncertain inputs</h2>\n<table><tr><th class=\"t\">parameter</th><th class=\"t\">distribution</th><th>unit</th><th class=\"t\">what</th></tr>\n",
    );
    let decls = &plan.model().net.table.decls;
    for u in &plan.spec.uncertain {
        let d = decls.get(u.index);
        let _ = writeln!(
            h,
            "<tr><td class=\"t\"><code>{}</code></td><td class=\"t\">{}</td><td>{}</td><td class=\"t\">{}</td></tr>",
            html_escape(&u.key),
            html_escape(&u.dist.short()),
            html_escape(d.map_or("", |d| d.unit.as_str())),
            html_escape(d.map_or("", |d| d.doc.as_str()))
        );
    }
    h.push_str(
        "</table>\n<p class=\"note\">U(min, max) uniform; N(mean, std) normal; TN(mean, std; min, max) normal truncated to [min, max]; \
LN(median, sigma) lognormal, ln X normal with that median and standard deviation; Tri(min, mode, max) triangular. In the sweep file's units.</p>\n",
    );
    if let Some(c) = &plan.spec.rank_corr {
        let names: Vec<&str> = plan.spec.uncertain.iter().map(|u| u.key.as_str()).collect();
        let mut pairs = Vec::new();
        for (i, row) in c.iter().enumerate() {
            for (j, &r) in row.iter().enumerate().skip(i + 1) {
                if r != 0.0 {
                    pairs.push(format!("{} and {}: {r}", names[i], names[j]));
                }
            }
        }
        let _ = writeln!(
            h,
            "<p class=\"note\">Rank (Spearman) correlations, imposed by a Gaussian copula: {}.</p>",
            html_escape(&pairs.join("; "))
        );
    }
    h
}

/// A figure's SVG without its XML prologue, to inline in a page.
pub(crate) fn inline_svg(svg: &str) -> &str {
    svg.find("<svg").map_or(svg, |i| &svg[i..])
}

/// A probability with its interval, to two significant digits:
/// `2.1e-3 [1.3e-3, 3.2e-3]`.
pub(crate) fn probability_text(p: f64, ci: (f64, f64)) -> String {
    let g = |x: f64| {
        if !x.is_finite() {
            "-".to_string()
        } else if x == 0.0 {
            "0".to_string()
        } else {
            format!("{x:.1e}")
        }
    };
    if ci.0.is_finite() && ci.1.is_finite() {
        format!("{} [{}, {}]", g(p), g(ci.0), g(ci.1))
    } else {
        g(p)
    }
}

/// Per cent of a fraction, without trailing zeros: `95 %`, `99.9 %`.
pub(crate) fn percent(x: f64) -> String {
    format!("{} %", (x * 1000.0).round() / 10.0)
}

/// The links to a folder's data files, for the foot of a report.
pub(crate) fn files_section(names: &[String]) -> String {
    let links: Vec<String> =
        names.iter().map(|n| format!("<a href=\"{0}\"><code>{0}</code></a>", html_escape(n))).collect();
    format!(
        "<h2>Data files</h2>\n<p>Every figure and table above comes from these files, beside this page, at full precision: {}; \
<code>manifest.json</code> records the inputs and the run.</p>\n",
        links.join(", ")
    )
}

/// The verdict at the head of a sweep's report: its headline, then one
/// line per limit with its tolerance bound, margin, exceedance probability
/// and, where the study states a required probability, pass or fail.
fn verdict_section(plan: &Plan, s: &Stats) -> String {
    let mut h = String::from("<section class=\"verdict\">\n<h2>Verdict</h2>\n");
    let _ = writeln!(h, "<p class=\"head\">{}</p>", html_escape(&verdict_headline(plan, s)));
    if s.failed > 0 {
        let _ = writeln!(
            h,
            "<p>{} of {} variants failed (see <code>variants.csv</code>, column <code>status</code>): the figures here are over the {} that succeeded.</p>",
            s.failed,
            s.ok + s.failed,
            s.ok
        );
    }
    if !s.exceedance.is_empty() && s.ok > 0 {
        h.push_str(&verdict_table(plan, s));
    }
    h.push_str("</section>\n");
    h
}

/// The verdict in a sentence or three: how many limits the tolerance
/// bound clears, which binds first, and the count of pass / fail /
/// undecided against a required probability.
fn verdict_headline(plan: &Plan, s: &Stats) -> String {
    let (cov, conf) = (percent(s.coverage), percent(s.confidence));
    if s.exceedance.is_empty() {
        return "The study sets no limit ([limits]): nothing to certify; the peak temperatures follow.".to_string();
    }
    if s.ok == 0 {
        return format!("No variant succeeded ({} failed): the study shows nothing about its limits.", s.failed);
    }
    let met = s.exceedance.iter().filter(|e| e.margin().is_some_and(|m| m > 0.0)).count();
    let tight = s.exceedance.iter().filter_map(|e| e.margin().map(|m| (e, m))).min_by(|a, b| a.1.total_cmp(&b.1));
    let total = s.exceedance.len();
    let mut head = if met == total {
        format!("Every limit ({total}) is above the peak that {cov} of variants stay under, at {conf} confidence.")
    } else {
        format!("{met} of {total} limits are above the peak that {cov} of variants stay under, at {conf} confidence.")
    };
    if let Some((e, m)) = tight {
        let _ = write!(head, " The {} limit binds first: margin {m:.2} K.", e.node);
    }
    if let Some(req) = plan.spec.required_probability {
        let verdicts: Vec<Verdict> = s.exceedance.iter().map(|e| Verdict::of(e.ci, req)).collect();
        let count = |v: Verdict| verdicts.iter().filter(|&&x| x == v).count();
        let _ = write!(
            head,
            " Against the required P(exceed) below {req:e}: {} pass, {} fail, {} undecided.",
            count(Verdict::Meets),
            count(Verdict::Exceeds),
            count(Verdict::Undecided)
        );
    }
    head
}

/// The verdict's table, a row per limit, and the note on how to read it.
fn verdict_table(plan: &Plan, s: &Stats) -> String {
    let (cov, conf) = (percent(s.coverage), percent(s.confidence));
    let req = plan.spec.required_probability;
    let mut h = format!(
        "<table><tr><th class=\"t\">node</th><th>limit (&deg;C)</th><th>{cov} / {conf} bound (&deg;C)</th><th>margin (K)</th>\
<th>P(exceed) [{conf} interval]</th><th>variants over</th><th>first crossing, median (min)</th>{}</tr>\n",
        if req.is_some() { "<th>verdict</th>" } else { "" }
    );
    for e in &s.exceedance {
        let verdict = req.map(|r| Verdict::of(e.ci, r).word());
        let class = verdict.map_or(String::new(), |w| format!(" class=\"{w}\""));
        let bound = e.wilks.map_or("too few runs".to_string(), |(_, b)| format!("{b:.2}"));
        let margin = e.margin().map_or("-".to_string(), |m| format!("{m:.2}"));
        let crossing = crate::stats::quantile_sorted(&e.cross_sorted, 0.5);
        let crossing = if crossing.is_finite() { format!("{:.1}", crossing / 60.0) } else { "-".to_string() };
        let _ = writeln!(
            h,
            "<tr{class}><td class=\"t\"><code>{}</code></td><td>{}</td><td>{bound}</td><td>{margin}</td><td>{}</td><td>{} of {}</td><td>{crossing}</td>{}</tr>",
            html_escape(&e.node),
            e.limit_c,
            probability_text(e.probability, e.ci),
            e.count,
            e.n,
            verdict.map_or(String::new(), |w| format!("<td>{w}</td>"))
        );
    }
    h.push_str("</table>\n");
    let _ = writeln!(
        h,
        "<p class=\"note\">The bound is Wilks' one-sided tolerance bound: at least {cov} of the population of peaks lies below it, with {conf} confidence; \
the margin is the limit less the bound. P(exceed) has its Clopper-Pearson interval.{}</p>",
        req.map_or(String::new(), |r| format!(
            " A limit passes when the whole interval is below the required {r:e}, fails when the whole interval is above it, \
and is undecided otherwise (more runs, or a rare-event study, would tell)."
        ))
    );
    h
}

/// Peak temperatures per node, rounded to what 10^4 runs can carry.
fn peaks_section(s: &Stats) -> String {
    let mut h = String::from(
        "<h2>Peak temperatures</h2>\n<table><tr><th class=\"t\">node</th><th>mean (&deg;C)</th><th>std (K)</th><th>min</th><th>p5</th><th>p50</th><th>p95</th><th>p99</th><th>max (&deg;C)</th></tr>\n",
    );
    for n in &s.nodes {
        let p = |name: &str| n.percentile(name).map_or("-".to_string(), |p| format!("{:.2}", p.value));
        let _ = writeln!(
            h,
            "<tr><td class=\"t\"><code>{}</code></td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.2}</td></tr>",
            html_escape(&n.node),
            n.mean,
            n.std,
            n.min,
            p("p5"),
            p("p50"),
            p("p95"),
            p("p99"),
            n.max
        );
    }
    h.push_str("</table>\n<p class=\"note\">Percentiles of each node's peak over the mission (&deg;C); their confidence intervals, p1 and p99.9 are in <code>summary.csv</code>.</p>\n");
    h
}

/// A measure's value at (input, node), with its interval where it has one.
type CellOf<'a> = Box<dyn Fn(usize, usize) -> (f64, Option<(f64, f64)>) + 'a>;

/// Most node columns a sensitivity heat map shows.
const HEAT_NODES: usize = 12;

/// The sensitivity measures the study has, each as a heat map: inputs
/// ranked by their largest value over the nodes, one column per node.
fn sensitivity_section(plan: &Plan, s: &Stats) -> String {
    if s.parameters.is_empty() || s.ok == 0 {
        return String::new();
    }
    let d = s.parameters.len();
    // The nodes in the network's order, at most HEAT_NODES: those with limits kept first.
    let mut cols: Vec<usize> = plan.spec.limits.iter().map(|l| l.index).filter(|&k| k < s.nodes.len()).collect();
    let rest: Vec<usize> = (0..s.nodes.len()).filter(|k| !cols.contains(k)).collect();
    cols.extend(rest);
    let hidden = cols.len().saturating_sub(HEAT_NODES);
    cols.truncate(HEAT_NODES);
    cols.sort_unstable();
    let mut measures: Vec<(&str, CellOf)> = Vec::new();
    if let Some(so) = &s.sobol {
        measures.push(("Sobol total index", Box::new(move |j, k| (so[k].total[j], Some(so[k].total_ci[j])))));
        measures.push(("Sobol first-order index", Box::new(move |j, k| (so[k].first[j], Some(so[k].first_ci[j])))));
    }
    if let Some(sh) = &s.shapley {
        measures.push(("Shapley effect", Box::new(move |j, k| (sh[k].effect[j], Some(sh[k].ci[j])))));
    }
    measures.push(("partial rank correlation (PRCC)", Box::new(|j, k| (s.rank[j][k].1, None))));
    let mut h = String::from("<h2>Sensitivity of the peak temperatures</h2>\n");
    for (name, cell) in &measures {
        let mut order: Vec<usize> = (0..d).collect();
        let top = |j: usize| cols.iter().map(|&k| cell(j, k).0.abs()).filter(|v| v.is_finite()).fold(0.0, f64::max);
        order.sort_by(|&a, &b| top(b).total_cmp(&top(a)).then(a.cmp(&b)));
        let _ = write!(h, "<div class=\"heat\"><table><tr><th class=\"t\">{}</th>", html_escape(name));
        for &k in &cols {
            let _ = write!(h, "<th><code>{}</code></th>", html_escape(&s.nodes[k].node));
        }
        h.push_str("</tr>\n");
        for &j in &order {
            let _ = write!(h, "<tr><td class=\"t\"><code>{}</code></td>", html_escape(&s.parameters[j]));
            for &k in &cols {
                let (v, ci) = cell(j, k);
                if !v.is_finite() {
                    h.push_str("<td>-</td>");
                    continue;
                }
                // Blue for a positive value, red for a negative one, as deep as |v|.
                let a = v.abs().min(1.0) * 0.75;
                let rgb = if v >= 0.0 { "31,119,180" } else { "214,39,40" };
                let title = ci.map_or(String::new(), |(lo, hi)| format!(" title=\"interval [{lo:.3}, {hi:.3}]\""));
                let _ = write!(h, "<td style=\"background:rgba({rgb},{a:.2})\"{title}>{v:.2}</td>");
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</table></div>\n");
    }
    let _ = writeln!(
        h,
        "<p class=\"note\">Inputs ranked by their largest value over the nodes shown. Spearman correlations{} are in <code>sensitivity.csv</code>.{}</p>",
        if s.sobol.is_some() || s.shapley.is_some() { " and every interval" } else { "" },
        if hidden > 0 { format!(" So are the other {hidden} nodes.") } else { String::new() }
    );
    h
}

/// `report.html`: the verdict first, then the figures, compact tables and
/// what the study ran, on one self-contained page.
pub fn report_html(
    plan: &Plan,
    s: &Stats,
    data_files: &[String],
    figures: &[Figure],
    run_info: &[(String, String)],
) -> String {
    let name = &plan.case.name;
    let mut h =
        page_start(&format!("eha-sweep: {name}"), &format!("Thermal sweep: {name}"), Some(&plan.case.description));
    h.push_str(&verdict_section(plan, s));
    for (title, stem, note) in [
        (
            "Temperature bands over time",
            "bands",
            "Per node, the 5th to 95th percentile of the temperature at each time, and its median.",
        ),
        ("Peak temperature histograms", "peaks_histogram", "Each node's peak over the mission, with its limit."),
        ("Sensitivity of the focus node (tornado)", "tornado", ""),
        ("Convergence of the Sobol indices with the base sample count", "convergence", ""),
        (
            "Sensitivity over time (sensitivity_time.csv)",
            "sensitivity_time",
            "Each input's index of the temperature at each band time, over the mission's speed schedule.",
        ),
    ] {
        if let Some(fig) = figures.iter().find(|f| f.stem == stem) {
            let _ = writeln!(h, "<h2>{title}</h2>");
            if !note.is_empty() {
                let _ = writeln!(h, "<p class=\"note\">{note}</p>");
            }
            // Inline the SVG (its XML declaration dropped) so the page is one file.
            let _ = writeln!(h, "<div class=\"fig\">{}</div>", inline_svg(&fig.svg));
        }
    }
    h.push_str(&peaks_section(s));
    h.push_str(&sensitivity_section(plan, s));
    for note in [crate::stats::sweep::pooled_note(plan), crate::stats::sweep::shapley_note(plan)].into_iter().flatten()
    {
        let _ = writeln!(h, "<p class=\"note\">{}</p>", html_escape(&note));
    }
    h.push_str(&uncertain_section(plan));
    h.push_str("<h2>Run</h2>\n<table>\n");
    run_rows(&mut h, run_info);
    let _ = writeln!(h, "<tr><th>variants ok / failed</th><td class=\"t\">{} / {}</td></tr>\n</table>", s.ok, s.failed);
    h.push_str(&network_section(plan));
    if let Some(oil) = oil_section(plan) {
        h.push_str(&oil);
    }
    h.push_str(&files_section(data_files));
    h.push_str("</body></html>\n");
    h
}

/// The network the sweep ran: its nodes, boundaries, terms and every
/// parameter it declares with the case's nominal value (file units).
pub(crate) fn network_section(plan: &Plan) -> String {
    let model = plan.model();
    let net = &model.net;
    let mut h = String::new();
    let _ = writeln!(
        h,
        "<h2>Network: {} ({} nodes)</h2>\n<p>{}{}From {}.</p>",
        html_escape(&net.name),
        net.nodes.len(),
        html_escape(&net.description),
        if net.description.is_empty() || net.description.ends_with('.') { " " } else { ". " },
        html_escape(&plan.case.source.describe())
    );
    h.push_str("<table><tr><th class=\"t\">node</th><th class=\"t\">kind</th><th class=\"t\">what</th></tr>\n");
    for n in &net.nodes {
        let kind = if n.oil { "oil" } else { "solid" };
        let _ = writeln!(
            h,
            "<tr><td class=\"t\"><code>{}</code></td><td class=\"t\">{kind}</td><td class=\"t\">{}</td></tr>",
            html_escape(&n.id),
            html_escape(&n.doc)
        );
    }
    for b in &net.boundaries {
        let _ = writeln!(
            h,
            "<tr><td class=\"t\"><code>{}</code></td><td class=\"t\">boundary</td><td></td></tr>",
            html_escape(b)
        );
    }
    if !net.lets.is_empty() {
        h.push_str("</table>\n<table><tr><th class=\"t\">named expression</th><th class=\"t\">=</th></tr>\n");
        for (name, e) in &net.lets {
            let _ = writeln!(
                h,
                "<tr><td class=\"t\"><code>{}</code></td><td class=\"t\"><code>{}</code></td></tr>",
                html_escape(name),
                html_escape(e)
            );
        }
    }
    h.push_str(
        "</table>\n<table><tr><th class=\"t\">term</th><th class=\"t\">between</th><th class=\"t\">rate (m^3/s), value (W/K) or power (W)</th></tr>\n",
    );
    for t in &net.terms {
        let _ = writeln!(
            h,
            "<tr><td class=\"t\">{}</td><td class=\"t\"><code>{}</code></td><td class=\"t\"><code>{}</code></td></tr>",
            t.kind,
            html_escape(&t.between),
            html_escape(&t.expr)
        );
    }
    h.push_str("</table>\n<table><tr><th class=\"t\">parameter</th><th>nominal</th><th>unit</th><th class=\"t\">what</th></tr>\n");
    let p = &plan.case.params;
    for d in net.table.decls.iter().filter(|d| d.declared) {
        let v = p.value(&d.name);
        let _ = writeln!(
            h,
            "<tr><td class=\"t\"><code>{}</code></td><td>{}</td><td>{}</td><td class=\"t\">{}</td></tr>",
            html_escape(&d.name),
            if v.is_finite() { format!("{v}") } else { "unset".to_string() },
            html_escape(&d.unit),
            html_escape(&d.doc)
        );
    }
    h.push_str("</table>\n");
    h
}

/// The oil's viscosity law, its fluid preset and the preset's published
/// limits, where the case has a law.
fn oil_section(plan: &Plan) -> Option<String> {
    let p = &plan.case.params;
    if !plan.model().law {
        return None;
    }
    let mut h = String::from("<h2>Oil</h2>\n<table>\n");
    let mut row = |k: &str, v: String| {
        let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", html_escape(k), html_escape(&v));
    };
    if let Some(f) = &plan.case.fluid {
        row("fluid preset", format!("{} ({})", f.preset.name, f.preset.description));
        let c = |v: Option<f64>| v.map_or("not published".to_string(), |x| format!("{x} C"));
        row("maximum continuous temperature", c(f.preset.max_continuous_c));
        row("maximum short-term temperature", c(f.preset.max_short_term_c));
        row("upper end of the use range", c(f.preset.max_use_c));
        row("lowest operating temperature", c(f.preset.min_operating_c));
        row("values from the preset", f.from_preset.join(", "));
        if !f.overridden.is_empty() {
            row("preset values overridden by [parameters]", f.overridden.join(", "));
        }
        row("source", f.preset.source.to_string());
    }
    row(
        "viscosity law (ASTM D341)",
        format!(
            "{} mm^2/s at {} C, {} mm^2/s at {} C; efficiencies at T_ref = {} C",
            p.value("nu_1"),
            p.value("T_nu1"),
            p.value("nu_2"),
            p.value("T_nu2"),
            p.value("T_ref")
        ),
    );
    row("viscous share of the mechanical loss f_visc", format!("{}", p.value("f_visc")));
    row("film exponent n_film", format!("{}", p.value("n_film")));
    h.push_str("</table>\n<p>Leakage follows r(T_p) = nu(T_ref)/nu(T_p), the viscous loss 1/r(T_l), the oil-side films r^n_film (docs/MODEL.md); a variant whose leakage reaches the pump flow fails as a runaway.</p>\n");
    Some(h)
}
