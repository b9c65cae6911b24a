//! The exports of a rare-event study, results in and bytes out:
//! `rare_events.csv` (a row per limit and method), `rare_levels.csv`
//! (subset simulation's thresholds and conditional probabilities),
//! `rare_design_points.csv` (FORM's design point), the `rare_levels`
//! figure and `report.html`.

use crate::engine::plan::Plan;
use crate::input::sweep::Limit;
use crate::io::plot::{render, Figure, FigureError, HLine, Item, Panel, Series};
use crate::io::report::{html_escape, inline_svg, page_start, run_rows, uncertain_section};
use crate::io::tables::{num, Table};
use crate::sampling::Uncertain;
use crate::stats::rare::{LimitResult, Settings, Status};
use std::fmt::Write as _;

/// A probability in scientific notation, empty when not finite.
fn sci(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.4e}")
    } else {
        String::new()
    }
}

fn owned(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// How estimate `i` of `l` ended, with the count of its runs that ran away
/// where there are any: the `status` column and the terminal table.
pub fn status_text(l: &LimitResult, i: usize, s: &Settings) -> String {
    let e = &l.estimates[i];
    let mut status = e.status.describe(s);
    if e.method == crate::input::rare::RareMethod::Subset && e.status == Status::Ok {
        if s.repeats > 1 {
            let _ = write!(status, "; {} independent runs, the cov from their spread", s.repeats);
        } else {
            // One run's Au-Beck coefficient leaves out the correlation
            // between levels: its interval is too narrow, and says so.
            status.push_str(
                "; one run: its cov (Au-Beck) is a lower bound and its interval too narrow; set rare.repeats for the spread of independent runs",
            );
        }
    }
    if let Some(&k) = l.runaways.get(i).filter(|&&k| k > 0) {
        let _ = write!(
            status,
            "; {k} of the runs ran away thermally (leakage reached the pump flow), counted above the limit"
        );
    }
    status
}

/// `rare_events.csv`: per limit and method the probability, its
/// coefficient of variation and interval, the runs spent, the reliability
/// index and how the estimate ended.
pub fn events_table(results: &[LimitResult], confidence: f64, settings: &dyn Fn(&Limit) -> Settings) -> Table {
    let mut t = Table {
        header: owned(&[
            "node",
            "limit_c",
            "method",
            "probability",
            "cov",
            "ci_lo",
            "ci_hi",
            "confidence",
            "runs",
            "beta",
            "levels",
            "status",
        ]),
        rows: Vec::new(),
    };
    for l in results {
        let s = settings(&l.limit);
        for (i, e) in l.estimates.iter().enumerate() {
            let status = status_text(l, i, &s);
            let levels = if e.method == crate::input::rare::RareMethod::Subset {
                l.levels.len().to_string()
            } else {
                String::new()
            };
            t.rows.push(vec![
                l.limit.node.clone(),
                num(l.limit.limit_c, 4),
                e.method.name().to_string(),
                sci(e.probability),
                num(e.cov, 4),
                sci(e.ci.0),
                sci(e.ci.1),
                num(confidence, 2),
                e.runs.to_string(),
                num(e.beta, 4),
                levels,
                status,
            ]);
        }
    }
    t
}

/// `rare_levels.csv`: subset simulation's levels per limit, the last one
/// at the limit itself.
pub fn levels_table(results: &[LimitResult]) -> Table {
    let mut t = Table {
        header: owned(&[
            "node",
            "limit_c",
            "level",
            "threshold_c",
            "conditional_probability",
            "probability",
            "gamma",
            "cov",
            "runs",
        ]),
        rows: Vec::new(),
    };
    for l in results {
        for (j, v) in l.levels.iter().enumerate() {
            t.rows.push(vec![
                l.limit.node.clone(),
                num(l.limit.limit_c, 4),
                j.to_string(),
                num(v.threshold, 4),
                num(v.conditional, 4),
                sci(v.probability),
                num(v.gamma, 4),
                num(v.cov, 4),
                v.runs.to_string(),
            ]);
        }
    }
    t
}

/// `rare_design_points.csv`: FORM's design point per limit, an input per
/// row: its standard normal coordinate, its value there (file units) and
/// its importance factor `alpha` (the squares sum to one).
pub fn design_table(results: &[LimitResult], uncertain: &[Uncertain]) -> Table {
    let mut t = Table {
        header: owned(&["node", "limit_c", "parameter", "u", "value", "alpha", "beta", "peak_c", "iterations"]),
        rows: Vec::new(),
    };
    for l in results {
        let Some((dp, x)) = &l.design else { continue };
        let beta =
            l.estimates.iter().find(|e| e.method == crate::input::rare::RareMethod::Form).map_or(f64::NAN, |e| e.beta);
        for (j, u) in uncertain.iter().enumerate() {
            t.rows.push(vec![
                l.limit.node.clone(),
                num(l.limit.limit_c, 4),
                u.key.clone(),
                num(dp.u[j], 6),
                format!("{}", x[j]),
                num(dp.alpha[j], 6),
                num(beta, 4),
                num(dp.response, 4),
                dp.iterations.to_string(),
            ]);
        }
    }
    t
}

/// The `rare_levels` figure: per limit, subset simulation's
/// `log10 P(peak > threshold)` over the thresholds, up to the limit, with
/// every method's estimate at the limit as a horizontal line.
pub fn levels_figure(results: &[LimitResult]) -> Result<Figure, FigureError> {
    let panels: Vec<Panel> = results
        .iter()
        .map(|l| {
            let series = if l.levels.is_empty() {
                Vec::new()
            } else {
                vec![Series {
                    label: "subset levels".to_string(),
                    points: l.levels.iter().map(|v| (v.threshold, v.probability.log10())).collect(),
                }]
            };
            let hlines = l
                .estimates
                .iter()
                .filter(|e| e.probability.is_finite() && e.probability > 0.0)
                .map(|e| HLine {
                    y: e.probability.log10(),
                    label: format!("{} {:.2e}", e.method.name(), e.probability),
                })
                .collect();
            Panel {
                title: format!("{} > {} C", l.limit.node, l.limit.limit_c),
                x_label: "threshold (C)".to_string(),
                y_label: "log10 P(peak > threshold)".to_string(),
                series,
                bands: Vec::new(),
                hlines,
                x_span: None,
            }
        })
        .collect();
    let items: Vec<Item> = panels.iter().map(Item::Lines).collect();
    render("rare_levels", &items, items.len().clamp(1, 2), 820, 420)
}

/// The long name of a method, for the report.
fn method_title(m: crate::input::rare::RareMethod) -> &'static str {
    use crate::input::rare::RareMethod;
    match m {
        RareMethod::Subset => "subset simulation",
        RareMethod::Importance => "importance sampling",
        RareMethod::Form => "FORM",
        RareMethod::Mc => "plain Monte Carlo",
    }
}

/// The estimate of `l` that resolves its probability best: the finished
/// sampling estimate with the narrowest interval (by the ratio of its
/// ends), else FORM's where it finished.
pub fn best_estimate(l: &LimitResult) -> Option<&crate::stats::rare::Estimate> {
    let sampled = l
        .estimates
        .iter()
        .filter(|e| e.status == Status::Ok && e.probability > 0.0 && e.ci.0 > 0.0 && e.ci.1.is_finite())
        .min_by(|a, b| (a.ci.1 / a.ci.0).total_cmp(&(b.ci.1 / b.ci.0)));
    sampled.or_else(|| {
        l.estimates.iter().find(|e| {
            e.method == crate::input::rare::RareMethod::Form && e.status == Status::Ok && e.probability.is_finite()
        })
    })
}

/// The verdict at the head of a rare-event report: per limit, the best
/// resolved estimate in one sentence, then every method's estimate, and
/// pass or fail against the study's required probability where it has one.
fn verdict_section(plan: &Plan, results: &[LimitResult], settings: &dyn Fn(&Limit) -> Settings) -> String {
    use crate::stats::verdict::Verdict;
    let conf = crate::io::report::percent(plan.spec.confidence);
    let req = plan.spec.required_probability;
    let mut h = String::from("<section class=\"verdict\">\n<h2>Verdict</h2>\n");
    for l in results {
        let what = format!("P({} &gt; {} &deg;C)", html_escape(&l.limit.node), l.limit.limit_c);
        let head = match best_estimate(l) {
            None => format!("{what}: no method reached the limit; see the status of each below."),
            Some(e) => {
                let mut t = format!(
                    "{what} = {} by {}",
                    crate::io::report::probability_text(e.probability, e.ci),
                    method_title(e.method)
                );
                if e.ci.0.is_finite() {
                    let _ = write!(t, ", its {conf} interval");
                } else {
                    t.push_str(" (an approximation with no sampling interval)");
                }
                let _ = write!(t, "; reliability index {:.2}.", e.beta);
                if let Some(r) = req {
                    let _ = write!(t, " Against the required {r:e}: {}.", Verdict::of(e.ci, r).word());
                }
                t
            }
        };
        let _ = writeln!(h, "<p class=\"head\">{head}</p>");
        let _ = writeln!(
            h,
            "<table><tr><th class=\"t\">method</th><th>P(exceed) [{conf} interval]</th><th>cov</th><th>beta</th><th>runs</th>{}<th class=\"t\">status</th></tr>",
            if req.is_some() { "<th>verdict</th>" } else { "" }
        );
        let set = settings(&l.limit);
        for (i, e) in l.estimates.iter().enumerate() {
            // FORM's interval is not a number: Verdict::of calls it undecided.
            let verdict = req.map(|r| Verdict::of(e.ci, r));
            let class = verdict.map_or(String::new(), |v| format!(" class=\"{}\"", v.word()));
            let cov = if e.cov.is_finite() { format!("{:.2}", e.cov) } else { "-".to_string() };
            let beta = if e.beta.is_finite() { format!("{:.2}", e.beta) } else { "-".to_string() };
            let _ = writeln!(
                h,
                "<tr{class}><td class=\"t\">{}</td><td>{}</td><td>{cov}</td><td>{beta}</td><td>{}</td>{}<td class=\"t\">{}</td></tr>",
                method_title(e.method),
                crate::io::report::probability_text(e.probability, e.ci),
                e.runs,
                verdict.map_or(String::new(), |v| format!("<td>{}</td>", v.word())),
                html_escape(&status_text(l, i, &set))
            );
        }
        h.push_str("</table>\n");
    }
    let _ = writeln!(
        h,
        "<p class=\"note\">Subset simulation: Au and Beck (2001) with conditional-sampling chains; with rare.repeats above 1 its coefficient of variation is the spread of that many independent runs, \
else Au and Beck's, which leaves out the correlation between levels (a lower bound); its interval is lognormal. Importance sampling is centred on FORM's design point (its runs include FORM's). \
FORM: Phi(-beta), an approximation with no sampling error and no interval. Plain Monte Carlo: Clopper-Pearson.{}</p>",
        req.map_or(String::new(), |r| format!(
            " A method passes when its whole interval is below the required {r:e}, fails when the whole interval is above, and is undecided otherwise (FORM, with no interval, never decides)."
        ))
    );
    h.push_str("</section>\n");
    h
}

/// Subset simulation's levels and FORM's design point, rounded.
fn levels_and_design(results: &[LimitResult], uncertain: &[Uncertain]) -> String {
    let mut h = String::new();
    for l in results.iter().filter(|l| !l.levels.is_empty()) {
        let _ = write!(
            h,
            "<h2>Subset levels: {}</h2>\n<table><tr><th>level</th><th>threshold (&deg;C)</th><th>conditional probability</th><th>P(peak &gt; threshold)</th><th>runs so far</th></tr>\n",
            html_escape(&l.limit.node)
        );
        for (i, v) in l.levels.iter().enumerate() {
            let _ = writeln!(
                h,
                "<tr><td>{i}</td><td>{:.2}</td><td>{:.3}</td><td>{:.2e}</td><td>{}</td></tr>",
                v.threshold, v.conditional, v.probability, v.runs
            );
        }
        h.push_str("</table>\n<p class=\"note\">With rare.repeats above 1 these are the first run's levels, so the last level's probability is that run's estimate, not the mean of the repeats in the verdict.</p>\n");
    }
    for l in results {
        let Some((dp, x)) = &l.design else { continue };
        let _ = write!(
            h,
            "<h2>FORM design point: {}</h2>\n<p class=\"note\">The most probable point of the limit surface (peak {:.2} &deg;C after {} iterations): each input's standard normal coordinate u, its value there and its importance factor alpha (the squares sum to one).</p>\n\
<table><tr><th class=\"t\">parameter</th><th>u</th><th>value</th><th>alpha</th><th>alpha^2</th></tr>\n",
            html_escape(&l.limit.node),
            dp.response,
            dp.iterations
        );
        let mut order: Vec<usize> = (0..uncertain.len().min(dp.u.len())).collect();
        order.sort_by(|&a, &b| dp.alpha[b].abs().total_cmp(&dp.alpha[a].abs()).then(a.cmp(&b)));
        for j in order {
            let _ = writeln!(
                h,
                "<tr><td class=\"t\"><code>{}</code></td><td>{:.3}</td><td>{}</td><td>{:.3}</td><td>{:.3}</td></tr>",
                html_escape(&uncertain[j].key),
                dp.u[j],
                significant(x[j], 5),
                dp.alpha[j],
                dp.alpha[j] * dp.alpha[j]
            );
        }
        h.push_str("</table>\n");
    }
    h
}

/// `x` to `digits` significant digits, without a trailing exponent for
/// ordinary magnitudes: `0.89072`, `1000.0`, `41.337`.
fn significant(x: f64, digits: usize) -> String {
    if !x.is_finite() || x == 0.0 {
        return format!("{x}");
    }
    let mag = x.abs().log10().floor() as i32;
    if !(-4..=6).contains(&mag) {
        return format!("{:.*e}", digits.saturating_sub(1), x);
    }
    let decimals = (digits as i32 - 1 - mag).max(0) as usize;
    format!("{x:.decimals$}")
}

/// `report.html` of a rare-event study: the verdict, the figure, the
/// levels and design point, then the inputs and the run, on one page.
pub fn report_html(
    plan: &Plan,
    results: &[LimitResult],
    settings: &dyn Fn(&Limit) -> Settings,
    fig: &Figure,
    run_info: &[(String, String)],
    data_files: &[String],
) -> String {
    let name = &plan.case.name;
    let mut h = page_start(
        &format!("eha-sweep: {name}"),
        &format!("Rare-event exceedance: {name}"),
        Some(&plan.case.description),
    );
    h.push_str(&verdict_section(plan, results, settings));
    let _ = writeln!(
        h,
        "<h2>Subset levels and estimates</h2>\n<p class=\"note\">log10 of P(peak &gt; threshold) at subset simulation's levels, with each method's estimate at the limit as a dashed line.</p>\n<div class=\"fig\">{}</div>",
        inline_svg(&fig.svg)
    );
    h.push_str(&levels_and_design(results, &plan.spec.uncertain));
    h.push_str(&uncertain_section(plan));
    h.push_str("<h2>Run</h2>\n<table>\n");
    run_rows(&mut h, run_info);
    h.push_str("</table>\n");
    h.push_str(&crate::io::report::files_section(data_files));
    h.push_str("</body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::rare::{DesignPoint, Estimate, Level, RareMethod, Status};

    fn fixture() -> Vec<LimitResult> {
        let limit = Limit { index: 1, node: "pump_outlet".to_string(), limit_c: 92.0 };
        let est = |method, probability, cov, ci, runs, beta, status| Estimate {
            method,
            probability,
            cov,
            ci,
            runs,
            beta,
            status,
        };
        vec![LimitResult {
            limit,
            estimates: vec![
                est(RareMethod::Subset, 2.2107e-7, 0.3071, (1.2e-7, 4.0e-7), 12789, 5.05, Status::Ok),
                est(RareMethod::Form, 4.4e-7, f64::NAN, (f64::NAN, f64::NAN), 475, 4.9166, Status::Ok),
                est(RareMethod::Mc, 0.0, f64::NAN, (0.0, 3.688e-4), 10000, f64::INFINITY, Status::Ok),
            ],
            levels: vec![
                Level { threshold: 79.085, conditional: 0.1, probability: 0.1, gamma: 0.0, cov: 0.0671, runs: 2000 },
                Level { threshold: 92.0, conditional: 0.2095, probability: 0.02095, gamma: 1.5, cov: 0.1, runs: 3800 },
            ],
            design: Some((
                DesignPoint { u: vec![-1.5, 0.0], alpha: vec![-1.0, 0.0], response: 92.0, iterations: 7 },
                vec![0.8907, 40.0],
            )),
            runaways: vec![0, 0, 0],
        }]
    }

    fn settings(_: &Limit) -> Settings {
        Settings {
            dims: 2,
            limit: 92.0,
            confidence: 0.95,
            seed: 1,
            p0: 0.1,
            samples: 2000,
            mc_samples: 10000,
            budget: 100000,
            max_levels: 20,
            mc_batch: 1,
            repeats: 1,
        }
    }

    #[test]
    fn rare_tables_snapshot() {
        let r = fixture();
        let events = String::from_utf8(events_table(&r, 0.95, &settings).to_csv()).unwrap();
        assert_eq!(
            events,
            "node,limit_c,method,probability,cov,ci_lo,ci_hi,confidence,runs,beta,levels,status\n\
pump_outlet,92.0000,subset,2.2107e-7,0.3071,1.2000e-7,4.0000e-7,0.95,12789,5.0500,2,ok; one run: its cov (Au-Beck) is a lower bound and its interval too narrow; set rare.repeats for the spread of independent runs\n\
pump_outlet,92.0000,form,4.4000e-7,,,,0.95,475,4.9166,,ok\n\
pump_outlet,92.0000,mc,0.0000e0,,0.0000e0,3.6880e-4,0.95,10000,,,ok\n"
        );
        let levels = String::from_utf8(levels_table(&r).to_csv()).unwrap();
        assert_eq!(
            levels,
            "node,limit_c,level,threshold_c,conditional_probability,probability,gamma,cov,runs\n\
pump_outlet,92.0000,0,79.0850,0.1000,1.0000e-1,0.0000,0.0671,2000\n\
pump_outlet,92.0000,1,92.0000,0.2095,2.0950e-2,1.5000,0.1000,3800\n"
        );
        let unc = vec![
            Uncertain {
                key: "eta_v".to_string(),
                index: 19,
                dist: crate::sampling::Dist::Uniform { min: 0.88, max: 0.96 },
            },
            Uncertain {
                key: "T_a".to_string(),
                index: 36,
                dist: crate::sampling::Dist::Uniform { min: 35.0, max: 45.0 },
            },
        ];
        let design = String::from_utf8(design_table(&r, &unc).to_csv()).unwrap();
        assert_eq!(
            design,
            "node,limit_c,parameter,u,value,alpha,beta,peak_c,iterations\n\
pump_outlet,92.0000,eta_v,-1.500000,0.8907,-1.000000,4.9166,92.0000,7\n\
pump_outlet,92.0000,T_a,0.000000,40,0.000000,4.9166,92.0000,7\n"
        );
        // The verdict quotes the narrowest interval: subset's, not plain
        // Monte Carlo's (no exceedance, an interval from zero) nor FORM's (none).
        assert_eq!(best_estimate(&r[0]).map(|e| e.method), Some(RareMethod::Subset));
        let mut form_only = r[0].clone();
        form_only.estimates.retain(|e| e.method != RareMethod::Subset);
        assert_eq!(best_estimate(&form_only).map(|e| e.method), Some(RareMethod::Form));
        assert_eq!(significant(0.890717723338683, 5), "0.89072");
        assert_eq!(significant(43.49512, 5), "43.495");
        assert_eq!(significant(1000.0, 5), "1000.0");
        let fig = levels_figure(&r).unwrap();
        assert!(fig.svg.contains("pump_outlet") && fig.png.starts_with(b"\x89PNG"));
    }
}
