//! The statistics as tables: `summary.csv`, `exceedance.csv`,
//! `sensitivity.csv` and `bands.csv`. A [`Table`] is text cells; it becomes
//! CSV through the `csv` crate and HTML in the report, so the two can never
//! disagree. Numbers have fixed decimals, so the same results give the same
//! bytes on every machine.

use crate::engine::bands::Bands;
use crate::stats::sweep::Stats;
use crate::stats::{self, PERCENTILES};

/// A table of text cells with a header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    fn new(header: impl IntoIterator<Item = String>) -> Table {
        Table { header: header.into_iter().collect(), rows: Vec::new() }
    }

    /// The table as CSV (`\n` line ends, quotes only where a cell needs
    /// them).
    pub fn to_csv(&self) -> Vec<u8> {
        let mut w = csv::WriterBuilder::new().terminator(csv::Terminator::Any(b'\n')).from_writer(Vec::new());
        for r in std::iter::once(&self.header).chain(&self.rows) {
            w.write_record(r).expect("writing to memory");
        }
        w.into_inner().expect("writing to memory")
    }
}

/// `x` with `d` decimals, empty when not finite.
pub fn num(x: f64, d: usize) -> String {
    let mut s = String::new();
    if x.is_finite() {
        crate::engine::row::push_fixed(&mut s, x, d);
    }
    s
}

fn onum(x: Option<f64>, d: usize) -> String {
    x.map(|v| num(v, d)).unwrap_or_default()
}

fn owned<'a>(v: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    v.into_iter().map(str::to_string).collect()
}

/// `summary.csv`: per node, statistics of the peak temperature (C).
pub fn summary(s: &Stats) -> Table {
    let mut h = owned(["node", "n", "mean", "std", "min"]);
    h.extend(PERCENTILES.iter().map(|(name, _)| name.to_string()));
    h.extend(owned(["max", "mean_ci_lo", "mean_ci_hi"]));
    for (name, _) in PERCENTILES {
        h.push(format!("{name}_ci_lo"));
        h.push(format!("{name}_ci_hi"));
    }
    h.push("confidence".into());
    let mut t = Table::new(h);
    for n in &s.nodes {
        let mut r = vec![n.node.to_string(), n.n.to_string(), num(n.mean, 4), num(n.std, 4), num(n.min, 4)];
        r.extend(n.pct.iter().map(|p| num(p.value, 4)));
        r.extend([num(n.max, 4), num(n.mean_ci.0, 4), num(n.mean_ci.1, 4)]);
        for p in &n.pct {
            r.push(onum(p.ci.0, 4));
            r.push(onum(p.ci.1, 4));
        }
        r.push(s.confidence.to_string());
        t.rows.push(r);
    }
    t
}

/// `exceedance.csv`: per limit, the exceedance count and probability with
/// its Clopper-Pearson interval, the Wilks bound and the margin, and the
/// distribution of first-crossing times.
pub fn exceedance(s: &Stats) -> Table {
    let mut t = Table::new(owned([
        "node",
        "limit_c",
        "n",
        "exceed_count",
        "probability",
        "probability_ci_lo",
        "probability_ci_hi",
        "confidence",
        "wilks_coverage",
        "wilks_rank",
        "wilks_bound_c",
        "margin_c",
        "crossed",
        "first_cross_min_s",
        "first_cross_p5_s",
        "first_cross_p50_s",
        "first_cross_p95_s",
        "first_cross_max_s",
    ]));
    for e in &s.exceedance {
        let (rank, bound) = match e.wilks {
            Some((r, b)) => (r.to_string(), num(b, 4)),
            None => (String::new(), String::new()),
        };
        let margin = e.margin().map(|m| num(m, 4)).unwrap_or_default();
        let c = &e.cross_sorted;
        let q = |p: f64| if c.is_empty() { String::new() } else { num(stats::quantile_sorted(c, p), 3) };
        t.rows.push(vec![
            e.node.clone(),
            e.limit_c.to_string(),
            e.n.to_string(),
            e.count.to_string(),
            num(e.probability, 6),
            num(e.ci.0, 6),
            num(e.ci.1, 6),
            s.confidence.to_string(),
            s.coverage.to_string(),
            rank,
            bound,
            margin,
            c.len().to_string(),
            q(0.0),
            q(0.05),
            q(0.5),
            q(0.95),
            q(1.0),
        ]);
    }
    t
}

/// `sensitivity.csv`: per parameter and node, Spearman and PRCC of the peak
/// temperature, the Sobol indices with bootstrap intervals when the sweep
/// used the Saltelli design, and, where the sweep asks (`shapley = true`),
/// the Shapley effects with their intervals.
pub fn sensitivity(s: &Stats) -> Table {
    let shapley = s.shapley.is_some();
    let mut t = Table::new(owned([
        "parameter",
        "node",
        "spearman",
        "prcc",
        "sobol_first",
        "sobol_first_ci_lo",
        "sobol_first_ci_hi",
        "sobol_total",
        "sobol_total_ci_lo",
        "sobol_total_ci_hi",
    ]));
    if shapley {
        t.header.extend(owned(["shapley", "shapley_ci_lo", "shapley_ci_hi"]));
    }
    for (j, key) in s.parameters.iter().enumerate() {
        for (k, node) in s.nodes.iter().enumerate() {
            let (sp, pr) = s.rank[j][k];
            let mut r = vec![key.clone(), node.node.to_string(), num(sp, 4), num(pr, 4)];
            match &s.sobol {
                Some(so) => {
                    let i = &so[k];
                    r.extend([
                        num(i.first[j], 4),
                        num(i.first_ci[j].0, 4),
                        num(i.first_ci[j].1, 4),
                        num(i.total[j], 4),
                        num(i.total_ci[j].0, 4),
                        num(i.total_ci[j].1, 4),
                    ]);
                }
                None => r.extend(std::iter::repeat_n(String::new(), 6)),
            }
            if let Some(sh) = &s.shapley {
                let e = &sh[k];
                r.extend([num(e.effect[j], 4), num(e.ci[j].0, 4), num(e.ci[j].1, 4)]);
            }
            t.rows.push(r);
        }
    }
    t
}

/// `bands.csv`: p5 / p50 / p95 of each node's temperature over time (C),
/// at the band sample times `times` (s).
pub fn bands(nodes: &[&str], times: &[f64], bands: &Bands) -> Table {
    let mut h = vec!["time_s".to_string()];
    for node in nodes {
        h.extend([format!("{node}_p5_c"), format!("{node}_p50_c"), format!("{node}_p95_c")]);
    }
    let mut t = Table::new(h);
    for (s, time) in times.iter().enumerate() {
        let mut r = vec![format!("{time:.3}")];
        for k in 0..nodes.len() {
            for q in [0.05, 0.5, 0.95] {
                r.push(num(bands.quantile(s, k, q), 2));
            }
        }
        t.rows.push(r);
    }
    t
}
