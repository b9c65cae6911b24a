//! The sweep driver: assemble each chunk of the plan's runs, hand it to a
//! backend (the next chunk is assembled while the backend integrates the
//! current one), retry a failed chunk and then give it to the fallback
//! backend, and turn the outputs into rows and bands in index order.
//!
//! Determinism: variant `i`'s parameters depend only on the design and `i`;
//! chunks are processed in index order and each chunk's outputs are
//! collected in index order, so thread counts and shard splits give the
//! same rows. Every statistic is computed from the rows *as written* to
//! `variants.csv` (values rounded to the CSV's decimals), so a merged run
//! reproduces an unsharded one byte for byte.

use super::bands::Bands;
use super::cpu::CpuBackend;
use super::plan::Plan;
use super::row::Row;
use super::{Backend, ChunkJob, Failure, VariantOutput};
use crate::integrate::check_state_step;
use crate::model::params::Params;
use crate::model::Affine;
use rayon::prelude::*;

/// What a run of a plan produced.
pub struct Outcome {
    pub rows: Vec<Row>,
    pub bands: Bands,
    /// Chunks the primary backend failed and the CPU computed instead.
    pub fallback_chunks: Vec<String>,
    pub wall_s: f64,
}

/// Why a planned run stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The backend cannot run the plan (its grid, its limits).
    #[error("the {backend} backend cannot run this sweep: {why}")]
    Unsupported { backend: String, why: crate::engine::Unsupported },
    /// A chunk failed twice with no backend to fall back to.
    #[error("runs {lo}..{hi}: {why} (twice; no fallback backend)")]
    Failed { lo: usize, hi: usize, why: String },
    /// The fallback backend failed too.
    #[error(transparent)]
    Backend(#[from] super::BackendError),
    /// The sink could not take the rows (a write of variants.csv).
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Run the plan's shard on `backend`, reporting progress through `progress`
/// (variants done), streaming rows to `sink` in index order.
pub fn run_plan(
    plan: &Plan,
    backend: &dyn Backend,
    mut sink: impl FnMut(&[Row]) -> std::io::Result<()> + Send,
    progress: impl Fn(u64) + Sync,
) -> Result<Outcome, RunError> {
    run_plan_from(plan, backend, Some(&CpuBackend::default()), None, None, |rows, _, _| sink(rows), progress)
}

/// [`run_plan`] with no backend to fall back to and no sink: a chunk
/// `backend` fails twice fails the run. For `verify` and `bench`, whose
/// figures must be the backend's own, never the CPU's in its place.
pub fn run_plan_alone(plan: &Plan, backend: &dyn Backend) -> Result<Outcome, RunError> {
    run_plan_from(plan, backend, None, None, None, |_, _, _| Ok(()), |_| {})
}

/// Where a resumed run starts: the rows and bands of the chunks already done.
pub struct Resume {
    pub rows: Vec<Row>,
    pub bands: Bands,
}

/// [`run_plan`] with the backend that takes over a chunk the first one
/// fails twice (None: the run fails), a resume point, a chunk size (None:
/// the backend's), and a sink that also sees the bands and the fallback
/// notes after each chunk (for checkpoints).
///
/// Three things overlap: while the backend integrates chunk `i`, the CPU
/// assembles and checks chunk `i + 1` and turns chunk `i - 1`'s outputs
/// into rows and bands and hands them to the sink (in index order, so the
/// files do not depend on the overlap).
pub fn run_plan_from(
    plan: &Plan,
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
    resume: Option<Resume>,
    chunk: Option<usize>,
    mut sink: impl FnMut(&[Row], &Bands, &[String]) -> std::io::Result<()> + Send,
    progress: impl Fn(u64) + Sync,
) -> Result<Outcome, RunError> {
    let start = std::time::Instant::now();
    backend
        .supports(&plan.grid, plan.limits_k.len())
        .map_err(|why| RunError::Unsupported { backend: backend.name().to_string(), why })?;
    let n = plan.model().node_count();
    let (rows_all, bands) = match resume {
        Some(r) => (r.rows, r.bands),
        None => (Vec::with_capacity(plan.range.len()), Bands::new(plan.band_times.len(), n)),
    };
    let mut done = Done { rows: rows_all, bands, fallback_chunks: Vec::new() };
    let chunk = chunk_size(plan, backend, chunk);
    let mut lo = plan.range.start + done.rows.len();
    progress(done.rows.len() as u64);
    let mut next = (lo < plan.range.end).then(|| prepare(plan, lo, (lo + chunk).min(plan.range.end)));
    // A chunk integrated and not yet turned into rows: (its input, outputs, first run).
    let mut pending: Option<(Prepared, Vec<VariantOutput>, usize)> = None;
    while let Some(prep) = next.take() {
        let hi = (lo + chunk).min(plan.range.end);
        let job = plan.job(&prep.systems, &prep.y0);
        let (result, (following, posted)) = rayon::join(
            || run_with_fallback(backend, fallback, &job, lo, hi),
            || {
                let following = (hi < plan.range.end).then(|| prepare(plan, hi, (hi + chunk).min(plan.range.end)));
                let posted = pending.take().map(|(p, o, at)| done.post(plan, n, p, o, at, &mut sink, &progress));
                (following, posted)
            },
        );
        posted.transpose()?;
        let (outputs, note) = result?;
        done.fallback_chunks.extend(note);
        pending = Some((prep, outputs, lo));
        next = following;
        lo = hi;
    }
    if let Some((p, o, at)) = pending.take() {
        done.post(plan, n, p, o, at, &mut sink, &progress)?;
    }
    let Done { rows, bands, fallback_chunks } = done;
    Ok(Outcome { rows, bands, fallback_chunks, wall_s: start.elapsed().as_secs_f64() })
}

/// Variants per chunk of `plan` on `backend`: `chunk` if given, else the
/// backend's choice, at most [`OIL_CHUNK`] where the oil follows a law.
pub fn chunk_size(plan: &Plan, backend: &dyn Backend, chunk: Option<usize>) -> usize {
    let chunk = chunk.unwrap_or_else(|| backend.chunk_size(plan.band_steps.len())).max(1);
    if plan.model().law {
        // A system with the oil law carries its groups (about 24 KiB): keep
        // a chunk's systems to about 100 MB whatever the backend asks.
        chunk.min(OIL_CHUNK)
    } else {
        chunk
    }
}

/// Most variants per chunk where the oil follows a law.
pub const OIL_CHUNK: usize = 4096;

/// What the finished chunks made: their rows, the bands and the notes of
/// chunks that fell back.
struct Done {
    rows: Vec<Row>,
    bands: Bands,
    fallback_chunks: Vec<String>,
}

impl Done {
    /// Turn one integrated chunk (runs from `lo`) into rows and bands, and
    /// hand its rows to the sink.
    #[allow(clippy::too_many_arguments)]
    fn post(
        &mut self,
        plan: &Plan,
        n: usize,
        prep: Prepared,
        outputs: Vec<VariantOutput>,
        lo: usize,
        sink: &mut impl FnMut(&[Row], &Bands, &[String]) -> std::io::Result<()>,
        progress: &impl Fn(u64),
    ) -> std::io::Result<()> {
        // Where the Jacobian follows the state (the oil law), the step must
        // be stable at the states each variant visited (checked at its band
        // samples), and every result finite.
        let unstable: Vec<Option<Failure>> =
            prep.systems.par_iter().zip(&outputs).map(|(aff, o)| output_failure(plan, n, aff, o)).collect();
        let mut unstable = unstable.into_iter();
        let mut out_iter = outputs.into_iter();
        let mut chunk_rows = Vec::with_capacity(prep.params.len());
        // The band samples of the variants that succeeded, added together.
        let mut ok_bands: Vec<Vec<f32>> = Vec::with_capacity(prep.params.len());
        for (v, (p, failure)) in prep.params.iter().zip(prep.failures).enumerate() {
            let i = (lo + v) as u64;
            let sampled: Vec<f64> = plan.spec.uncertain.iter().map(|u| p.values[u.index]).collect();
            let row = match failure {
                Some(f) => Row::failed(i, sampled, plan.limits_k.len(), f),
                None => {
                    let mut o = out_iter.next().expect("one output per run variant");
                    match unstable.next().flatten() {
                        Some(f) => Row::failed(i, sampled, plan.limits_k.len(), f),
                        None => {
                            let row = Row::from_output(i, sampled, n, &o);
                            if o.failure.is_none() {
                                ok_bands.push(std::mem::take(&mut o.bands));
                            }
                            row
                        }
                    }
                }
            };
            chunk_rows.push(row);
        }
        let refs: Vec<&[f32]> = ok_bands.iter().map(|b| b.as_slice()).collect();
        self.bands.add_all(&refs);
        sink(&chunk_rows, &self.bands, &self.fallback_chunks)?;
        progress(chunk_rows.len() as u64);
        self.rows.append(&mut chunk_rows);
        Ok(())
    }
}

/// The first band sample of `o` at whose state the plan's step is not a
/// stable RK4 step of `aff`'s Jacobian, as a failure; None where the
/// Jacobian is constant (the plan checked the step) or `o` already failed.
pub fn visited_unstable(plan: &Plan, n: usize, aff: &Affine, o: &VariantOutput) -> Option<Failure> {
    if aff.is_affine() || o.failure.is_some() {
        return None;
    }
    for (i, sample) in o.bands.chunks(n).enumerate() {
        let t = plan.band_times[i];
        let y: Vec<f64> = sample.iter().map(|&v| v as f64).collect();
        let s = plan.case.schedule.signals(t);
        if let Err(stable_s) = check_state_step(aff, &s, &y, plan.dt) {
            return Some(Failure::UnstableState { dt_s: plan.dt, stable_s, at_s: t });
        }
    }
    None
}

/// Why the backend's output `o` of system `aff` is not a result although
/// the backend did not fail it: the step unstable at a visited state
/// ([`visited_unstable`]), or a peak or final temperature not finite.
pub fn output_failure(plan: &Plan, n: usize, aff: &Affine, o: &VariantOutput) -> Option<Failure> {
    if o.failure.is_some() {
        return None;
    }
    if let Some(f) = visited_unstable(plan, n, aff, o) {
        return Some(f);
    }
    let finite = o.peak[..n].iter().chain(&o.last[..n]).all(|v| v.is_finite());
    (!finite).then_some(Failure::NonFinite { by_s: plan.grid.t_end })
}

/// The outputs of `systems` from the initial states `y0` (`n` per system)
/// on the plan's grid, in the backend's chunks, each retried once and then
/// run on `fallback` as a sweep's chunks are; in messages the runs are
/// numbered from `first`.
pub fn run_systems(
    plan: &Plan,
    systems: &[Affine],
    y0: &[f64],
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
    first: usize,
) -> Result<Vec<VariantOutput>, RunError> {
    let chunk = chunk_size(plan, backend, None);
    let n = plan.model().node_count();
    let mut out = Vec::with_capacity(systems.len());
    for (i, (s, y)) in systems.chunks(chunk).zip(y0.chunks(chunk * n)).enumerate() {
        let lo = first + i * chunk;
        out.extend(run_with_fallback(backend, fallback, &plan.job(s, y), lo, lo + s.len())?.0);
    }
    Ok(out)
}

/// One chunk assembled for a backend: every variant's parameters and
/// failure (an unstable step), and the systems of those that run.
struct Prepared {
    params: Vec<Params>,
    failures: Vec<Option<Failure>>,
    systems: Vec<Affine>,
    /// The initial states of the systems, `n` per system.
    y0: Vec<f64>,
}

/// Assemble runs `lo..hi` and check each one's stability at the common step.
fn prepare(plan: &Plan, lo: usize, hi: usize) -> Prepared {
    let each: Vec<(Params, Affine, Option<Failure>)> = (lo..hi)
        .into_par_iter()
        .map(|i| {
            let p = plan.params(i);
            let aff = plan.system(&p);
            let failure = if plan.case.simulation.dt_s.is_some() {
                crate::integrate::check_step_at(&aff, &plan.case.probes, plan.dt)
                    .err()
                    .map(|stable_s| Failure::UnstableStep { dt_s: plan.dt, stable_s })
            } else {
                None
            };
            (p, aff, failure)
        })
        .collect();
    let mut out = Prepared { params: Vec::new(), failures: Vec::new(), systems: Vec::new(), y0: Vec::new() };
    for (p, aff, failure) in each {
        if failure.is_none() {
            out.systems.push(aff);
            out.y0.extend(plan.case.initial_state(&p));
        }
        out.params.push(p);
        out.failures.push(failure);
    }
    out
}

/// Run a chunk on `backend`; on failure (an error, or a wrong number of
/// results) retry once, then compute it on `fallback`. Returns the outputs
/// and, for a fallback, the note the manifest records.
pub fn run_with_fallback(
    backend: &dyn Backend,
    fallback: Option<&dyn Backend>,
    job: &ChunkJob,
    lo: usize,
    hi: usize,
) -> Result<(Vec<VariantOutput>, Option<String>), RunError> {
    let n = job.systems.len();
    let why = match backend.run(job) {
        Ok(o) if o.len() == n => return Ok((o, None)),
        Err(e) => e.to_string(),
        Ok(o) => format!("{} returned {} results for {n} variants", backend.name(), o.len()),
    };
    match (backend.run(job), fallback) {
        (Ok(o), _) if o.len() == n => Ok((o, None)),
        (_, Some(fb)) => {
            let note = format!("runs {lo}..{hi}: {why}; computed on the {} backend", fb.name());
            Ok((fb.run(job)?, Some(note)))
        }
        (_, None) => Err(RunError::Failed { lo, hi, why }),
    }
}
