//! `eha-sweep compare A B --out DIR`: two complete sweeps run on the same
//! draws (the same design, seed and uncertain inputs, so variant `i` has
//! the same inputs in both: common random numbers), compared variant by
//! variant on every node both models have. Study b is read as the change
//! (another fluid, a design change), study a as the baseline; every
//! difference is b - a.

use crate::engine::plan::Plan;
use crate::engine::row::Row;
use crate::input::InputError;
use crate::io::compare as compare_io;
use crate::io::folder::OutputDir;
use crate::io::manifest::{Body, CompareBody, FolderCommand, Header, Manifest, SweepBody};
use crate::io::variants::read_variants;
use crate::jobs::error::{JobError, Result};
use crate::jobs::sweep::{check_resolved, plan_of_manifest};
use crate::stats::compare::{paired_mean, paired_proportion_difference, Comparison, NodeComparison};
use crate::stats::sweep::{is_pooled, pooled_rows};
use std::path::{Path, PathBuf};

/// What a finished comparison wrote.
pub struct CompareReport {
    pub out: PathBuf,
    pub comparison: Comparison,
}

/// A complete sweep's folder: its manifest, plan and rows.
fn read_study(dir: &Path) -> Result<(Header, SweepBody, Plan, Vec<Row>)> {
    let m = Manifest::read(dir)?;
    let shown = dir.join("manifest.json").display().to_string();
    let body = match m.body {
        Body::Sweep(b) => b,
        Body::Rare(_) => {
            return Err(JobError::from(InputError::new(
                &shown,
                "method",
                "a rare-event study has no variants to pair; compare two sweeps",
            )))
        }
        Body::Simulate(_) | Body::Compare(_) => {
            return Err(JobError::from(InputError::new(&shown, "shard", "missing: not a sweep's results folder")))
        }
    };
    if body.partial {
        return Err(JobError::from(InputError::new(
            &shown,
            "partial",
            "a shard's folder: merge the shards first, then compare",
        )));
    }
    let plan = plan_of_manifest(dir, &m.header, &body)?;
    check_resolved(dir, &m.header, &body, &plan)?;
    let path = dir.join("variants.csv");
    let rows = read_variants(&path, plan.model(), &plan.spec)
        .map_err(|e| InputError::new(&path.display().to_string(), "", format!("not this sweep's variants: {e}")))?;
    if rows.len() != plan.total_runs() {
        return Err(JobError::from(InputError::new(
            &path.display().to_string(),
            "",
            format!("{} variants where the sweep has {}: an incomplete folder", rows.len(), plan.total_runs()),
        )));
    }
    Ok((m.header, body, plan, rows))
}

/// The first reason the two studies' variants are not pairs, if any.
fn unpaired(pa: &Plan, ra: &[Row], pb: &Plan, rb: &[Row]) -> Option<String> {
    let keys = |p: &Plan| p.spec.uncertain.iter().map(|u| u.key.clone()).collect::<Vec<_>>();
    if keys(pa) != keys(pb) {
        return Some(format!("the uncertain inputs differ: {:?} against {:?}", keys(pa), keys(pb)));
    }
    if pa.spec.method != pb.spec.method {
        return Some(format!("the designs differ: {} against {}", pa.spec.method.name(), pb.spec.method.name()));
    }
    if ra.len() != rb.len() {
        return Some(format!("{} variants against {}", ra.len(), rb.len()));
    }
    for (x, y) in ra.iter().zip(rb) {
        if let Some(j) = (0..x.sampled.len()).find(|&j| x.sampled[j] != y.sampled[j]) {
            return Some(format!(
                "variant {} has {} = {} in a and {} in b",
                x.index, pa.spec.uncertain[j].key, x.sampled[j], y.sampled[j]
            ));
        }
    }
    None
}

/// Compare the complete sweeps in folders `a` and `b` into `out`.
/// Long: reads and checks both folders, pairs their rows and computes each node's comparison in one pass,
/// each check with its own message.
pub fn compare(a: &Path, b: &Path, out: &Path, force: bool) -> Result<CompareReport> {
    crate::io::folder::check_not_input(out, &[a, b])?;
    let (_, _, pa, ra) = read_study(a)?;
    let (hb, mb, pb, rb) = read_study(b)?;
    if let Some(why) = unpaired(&pa, &ra, &pb, &rb) {
        return Err(JobError::from(InputError::new(
            &b.display().to_string(),
            "",
            format!("not the same draws as {}: {why}; compare needs the same design, seed and inputs", a.display()),
        )));
    }
    let conf = pa.spec.confidence;
    // The pooled runs of a (a Saltelli design's A and B), where b's pair
    // succeeded too.
    let pairs: Vec<(&Row, &Row)> = pooled_rows(&pa, &ra)
        .into_iter()
        .filter_map(|x| rb.get(x.index as usize).filter(|y| y.failure.is_none()).map(|y| (x, y)))
        .collect();
    // Every pooled position, failed or not, less the pairs.
    let excluded = ra.iter().filter(|r| is_pooled(&pa, r.index)).count() - pairs.len();
    let limit_of = |p: &Plan, k: usize| p.spec.limits.iter().find(|l| l.index == k).map(|l| l.limit_c);
    let mut nodes = Vec::new();
    let nodes_b = pb.model().nodes();
    for (ka, node) in pa.model().nodes().into_iter().enumerate() {
        let Some(kb) = nodes_b.iter().position(|&n| n == node) else { continue };
        let xa: Vec<f64> = pairs.iter().map(|(x, _)| x.peak_c[ka]).collect();
        let xb: Vec<f64> = pairs.iter().map(|(_, y)| y.peak_c[kb]).collect();
        let (diff, diff_ci, diff_sd) = paired_mean(&xa, &xb, conf);
        let (sa, sb) = (crate::stats::sorted(&xa), crate::stats::sorted(&xb));
        let q = |s: &[f64], p: f64| crate::stats::quantile_sorted(s, p);
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len().max(1) as f64;
        let limit = (limit_of(&pa, ka), limit_of(&pb, kb));
        let share = |x: &[f64], l: Option<f64>| {
            l.map_or(f64::NAN, |l| x.iter().filter(|&&v| v > l).count() as f64 / x.len().max(1) as f64)
        };
        let (p_diff, p_diff_ci) = match limit {
            (Some(la), Some(lb)) => {
                let ia: Vec<bool> = xa.iter().map(|&v| v > la).collect();
                let ib: Vec<bool> = xb.iter().map(|&v| v > lb).collect();
                paired_proportion_difference(&ia, &ib, conf)
            }
            _ => (f64::NAN, (f64::NAN, f64::NAN)),
        };
        // Each study's margin at its own coverage and confidence.
        let margin = |s: &[f64], l: Option<f64>, p: &Plan| match (
            l,
            crate::stats::wilks_bound(s, p.spec.coverage, p.spec.confidence),
        ) {
            (Some(l), Some((_, bound))) => l - bound,
            _ => f64::NAN,
        };
        let diffs = crate::stats::sorted(&xa.iter().zip(&xb).map(|(x, y)| y - x).collect::<Vec<_>>());
        nodes.push(NodeComparison {
            node: node.to_string(),
            pairs: pairs.len(),
            mean: (mean(&xa), mean(&xb)),
            diff,
            diff_ci,
            diff_sd,
            p50: (q(&sa, 0.5), q(&sb, 0.5)),
            p99: (q(&sa, 0.99), q(&sb, 0.99)),
            limit,
            p_exceed: (share(&xa, limit.0), share(&xb, limit.1)),
            p_diff,
            p_diff_ci,
            margin: (margin(&sa, limit.0, &pa), margin(&sb, limit.1, &pb)),
            diff_quantiles: (0..100).map(|i| q(&diffs, (i as f64 + 0.5) / 100.0)).collect(),
        });
    }
    if nodes.is_empty() {
        return Err(JobError::from(InputError::new("compare", "", "the two models have no node in common")));
    }
    let dir = OutputDir::create(out, force)?;
    let cmp = Comparison { a: a.display().to_string(), b: b.display().to_string(), confidence: conf, excluded, nodes };
    let table = compare_io::table(&cmp);
    dir.write("compare.csv", table.to_csv())?;
    let fig = compare_io::figure(&cmp)?;
    dir.write("compare.png", &fig.png)?;
    dir.write("compare.svg", &fig.svg)?;
    dir.write("report.html", compare_io::report_html(&cmp, &fig, &dir.data_files()))?;
    let mut header = Header::of(&pb.case, FolderCommand::Compare, &hb.backend, pb.dt, pb.steps());
    header.files = dir.listing("manifest.json");
    let body = CompareBody {
        adapter: mb.adapter.clone(),
        compared: vec![a.display().to_string(), b.display().to_string()],
        confidence: conf,
        coverage: pa.spec.coverage,
        limits_c: mb.limits_c.clone(),
        method: mb.method,
        model: mb.model.clone(),
        runs: cmp.nodes[0].pairs,
        samples: mb.samples,
        seed: mb.seed,
    };
    let m = Manifest { header, body: Body::Compare(body) };
    dir.write("manifest.json", m.to_json())?;
    let out = dir.commit()?;
    Ok(CompareReport { out, comparison: cmp })
}
