//! The sensitivity exporters of issue 13: `sensitivity_time.csv` and its
//! figure (indices against time, one panel per node, the schedule's speed
//! fraction shaded), and the convergence figure of a Saltelli sweep
//! (indices against the base sample count).

use crate::engine::plan::Plan;
use crate::io::plot::{self, Band, Figure, FigureError, Item, Panel, Series};
use crate::io::tables::{num, Table};
use crate::stats::sensitivity::SobolIndices;
use crate::stats::time_indices::TimeIndices;

/// `sensitivity_time.csv`: per band sample time, node and parameter, the
/// Sobol first-order and total indices (Saltelli designs) and the Spearman
/// and partial rank correlations of the node's temperature at that time,
/// each with its interval at the sweep's confidence.
pub fn sensitivity_time(plan: &Plan, ti: &TimeIndices) -> Table {
    let mut header = vec!["time_s".to_string(), "node".to_string(), "parameter".to_string()];
    for m in ["sobol_first", "sobol_total", "spearman", "prcc"] {
        header.extend([m.to_string(), format!("{m}_ci_lo"), format!("{m}_ci_hi")]);
    }
    let mut t = Table { header, rows: Vec::new() };
    for (s, time) in plan.band_times.iter().enumerate() {
        for (k, node) in plan.model().nodes().iter().enumerate() {
            for (j, u) in plan.spec.uncertain.iter().enumerate() {
                let (f, tot, sp, pr) = ti.get(s, k, j);
                let mut row = vec![format!("{time:.3}"), node.to_string(), u.key.clone()];
                for (v, (lo, hi)) in [f, tot, sp, pr].into_iter().zip(ti.intervals(s, k, j)) {
                    row.extend([num(v, 4), num(lo, 4), num(hi, 4)]);
                }
                t.rows.push(row);
            }
        }
    }
    t
}

/// A series per uncertain input, labelled with its name, of the points
/// `points(j)` gives input `j` (those whose value is not a number left out).
fn per_input(plan: &Plan, points: impl Fn(usize) -> Vec<(f64, f64)>) -> Vec<Series> {
    plan.spec
        .uncertain
        .iter()
        .enumerate()
        .map(|(j, u)| Series {
            label: u.key.clone(),
            points: points(j).into_iter().filter(|p| p.1.is_finite()).collect(),
        })
        .collect()
}

/// `sensitivity_time`: per node, each parameter's total index (Saltelli)
/// or Spearman correlation against time, over the schedule's speed
/// fraction shaded from 0.
pub fn sensitivity_time_figure(plan: &Plan, ti: &TimeIndices) -> Result<Figure, FigureError> {
    let saltelli = ti.blocks >= 2;
    let what = if saltelli { "Sobol total index" } else { "Spearman rank correlation" };
    let minutes: Vec<f64> = plan.band_times.iter().map(|t| t / 60.0).collect();
    // The first fraction column of the schedule (the EHA's speed), shaded.
    let sched = &plan.case.schedule;
    let frac = sched.basis.columns.iter().position(|c| c.kind == crate::model::schedule::ColumnKind::Frac);
    let speed: Vec<f64> = plan
        .band_times
        .iter()
        .map(|&t| {
            let nc = sched.values.len();
            let (mut v, mut dv) = (vec![0.0; nc], vec![0.0; nc]);
            sched.columns_on(sched.segment(t), t, &mut v, &mut dv);
            frac.map_or(0.0, |c| v[c])
        })
        .collect();
    let panels: Vec<Panel> = plan
        .model()
        .nodes()
        .iter()
        .enumerate()
        .map(|(k, node)| Panel {
            title: format!("{node}: {what}"),
            x_label: "time (min)".into(),
            y_label: what.into(),
            series: per_input(plan, |j| {
                (0..minutes.len())
                    .map(|s| {
                        let (_, tot, sp, _) = ti.get(s, k, j);
                        (minutes[s], if saltelli { tot } else { sp })
                    })
                    .collect()
            }),
            bands: vec![Band {
                label: "schedule: speed fraction".into(),
                x: minutes.clone(),
                lo: vec![0.0; minutes.len()],
                mid: speed.clone(),
                hi: speed.clone(),
            }],
            hlines: vec![],
            x_span: None,
        })
        .collect();
    let items: Vec<Item> = panels.iter().map(Item::Lines).collect();
    plot::render("sensitivity_time", &items, 2, 700, 340)
}

/// `convergence`: the first-order and total indices of the peak of `node`
/// (index `k`) against the base sample count, from the stages `stages`
/// (base samples, indices of every node).
pub fn convergence_figure(plan: &Plan, k: usize, stages: &[(usize, Vec<SobolIndices>)]) -> Result<Figure, FigureError> {
    let node = plan.model().nodes()[k];
    let panel = |first: bool| Panel {
        title: format!("{} index of peak {node}", if first { "first-order" } else { "total" }),
        x_label: "log2 of the base samples N".into(),
        y_label: "Sobol index".into(),
        series: per_input(plan, |j| {
            stages
                .iter()
                .map(|(n, s)| ((*n as f64).log2(), if first { s[k].first[j] } else { s[k].total[j] }))
                .collect()
        }),
        bands: vec![],
        hlines: vec![],
        x_span: None,
    };
    let panels = [panel(true), panel(false)];
    let items: Vec<Item> = panels.iter().map(Item::Lines).collect();
    plot::render("convergence", &items, 2, 680, 380)
}
