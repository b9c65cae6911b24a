//! `time_resolved = true`: the indices of every node's temperature at each
//! band sample time (`sensitivity_time.csv`). The band samples of a variant
//! are not kept after its chunk (the bands are histograms), so this is a
//! second pass over the sweep's successful runs on the CPU backend, chunk
//! by chunk in index order, feeding [`TimeAccumulator`]: memory is the
//! accumulators' and one chunk's, whatever the variant count. The pass
//! costs about what the CPU integration of the sweep costs; it reads only
//! the plan and which rows failed, so a run, a resumed run and a merge of
//! shards give the same file.

use crate::engine::cpu::CpuBackend;
use crate::engine::plan::Plan;
use crate::engine::row::Row;
use crate::engine::{Backend, CHUNK};
use crate::jobs::error::Result;
use crate::model::params::KELVIN_OFFSET;
use crate::sampling::Method;
use crate::stats::time_indices::{TimeAccumulator, TimeIndices};

/// The time-resolved indices of a complete sweep whose rows are `rows`.
pub fn time_indices(plan: &Plan, rows: &[Row]) -> Result<TimeIndices> {
    let d = plan.spec.uncertain.len();
    let n = plan.model().node_count();
    let times = plan.band_times.len();
    let saltelli = plan.spec.method == Method::Saltelli;
    let block = if saltelli { crate::sampling::SaltelliBlock { d }.runs_per_base() } else { 1 };
    let mut acc = TimeAccumulator::new(times, n, d);
    // Chunks of whole Saltelli blocks, so a block is never split.
    let chunk = (CHUNK / block).max(1) * block;
    let mut lo = 0;
    while lo < rows.len() {
        let hi = (lo + chunk).min(rows.len());
        let ok: Vec<usize> = (lo..hi).filter(|&i| rows[i].failure.is_none()).collect();
        let params: Vec<_> = ok.iter().map(|&i| plan.params(rows[i].index as usize)).collect();
        let systems: Vec<_> = params.iter().map(|p| plan.system(p)).collect();
        let y0: Vec<f64> = params.iter().flat_map(|p| plan.case.initial_state(p)).collect();
        let job = plan.job(&systems, &y0);
        let out = CpuBackend::default().run(&job)?;
        // Band samples in C, by row index; None for a failed run.
        let mut band: Vec<Option<Vec<f32>>> = vec![None; hi - lo];
        for (&i, o) in ok.iter().zip(out) {
            if o.failure.is_none() && o.bands.iter().all(|v| v.is_finite()) {
                band[i - lo] = Some(o.bands.iter().map(|&v| (v as f64 - KELVIN_OFFSET) as f32).collect());
            }
        }
        for (b, runs) in band.chunks(block).enumerate() {
            let first = lo + b * block;
            for (r, v) in runs.iter().enumerate() {
                if let (Some(v), true) = (v, r < 2 || !saltelli) {
                    acc.add_pooled(&rows[first + r].sampled, v);
                }
            }
            if saltelli && runs.len() == block && runs.iter().all(|v| v.is_some()) {
                let v: Vec<&[f32]> = runs.iter().map(|v| v.as_deref().unwrap_or_default()).collect();
                acc.add_block(v[0], v[1], &v[2..]);
            }
        }
        lo = hi;
    }
    Ok(acc.finish(plan.spec.confidence))
}
