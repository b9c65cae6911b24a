//! The backends that integrate a chunk of variants. The sweep driver hands a
//! [`ChunkJob`] to a [`Backend`] and does not know which one runs it.

pub mod bands;
pub mod cpu;
pub mod driver;
pub mod gpu;

use crate::integrate::{integrate, TimeGrid};
use crate::model::schedule::Schedule;
use crate::model::{Affine, MAX_NODES};
use rayon::prelude::*;

/// One chunk of variants to integrate, all on one schedule and time grid.
pub struct ChunkJob<'a> {
    /// Each variant's affine system (kelvin).
    pub systems: &'a [Affine],
    /// Each variant's initial temperature (K), the same for every node.
    pub t0: &'a [f64],
    pub schedule: &'a Schedule,
    pub grid: &'a TimeGrid,
    /// Step indices (into the grid's step ends) of the band samples; the
    /// initial state is always sample 0 in addition.
    pub band_steps: &'a [usize],
    /// (node index, limit in K) for first-crossing times.
    pub limits: &'a [(usize, f64)],
}

/// What a backend returns for one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantOutput {
    /// Peak, time of peak and final temperature per node (K, s).
    pub peak: [f64; MAX_NODES],
    pub t_peak: [f64; MAX_NODES],
    pub last: [f64; MAX_NODES],
    /// First time each limit is exceeded (s), per limit of the job.
    pub cross: Vec<Option<f64>>,
    /// Band samples, `(1 + band_steps.len()) x n` values (K), row-major.
    pub bands: Vec<f32>,
    /// Why the variant failed, if it did.
    pub failure: Option<String>,
}

/// Why a chunk could not be computed.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{backend} backend failed on a chunk: {message}")]
pub struct BackendError {
    pub backend: String,
    pub message: String,
}

/// Something that integrates chunks of variants.
pub trait Backend: Send + Sync {
    /// `cpu` or `gpu`.
    fn name(&self) -> &'static str;
    /// The adapter or CPU description.
    fn adapter(&self) -> String;
    /// Integrate every variant of the job, outputs in the job's order.
    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError>;
    /// Variants per chunk the driver should hand over, for `band_total`
    /// band samples per variant.
    fn chunk_size(&self, band_total: usize) -> usize {
        let _ = band_total;
        crate::engine::driver::CHUNK
    }
}

/// The rayon CPU backend: f64 RK4 in blocks of variants with the
/// vectorised affine-step kernel of [`crate::fast`] where the Jacobian is
/// constant.
pub struct CpuBackend;

/// The reference CPU integrator: f64 RK4 one variant at a time through
/// [`crate::integrate::integrate`], the same code `simulate` runs. Kept as
/// the baseline of `bench` and the check of the fast kernel.
pub struct ReferenceBackend;

impl CpuBackend {
    /// Integrate one variant of the job with the reference integrator.
    pub fn run_one(job: &ChunkJob, v: usize) -> VariantOutput {
        let aff = &job.systems[v];
        let n = aff.n;
        let mut y0 = [0.0; MAX_NODES];
        y0[..n].fill(job.t0[v]);
        let mut bands = Vec::with_capacity((1 + job.band_steps.len()) * n);
        bands.extend(y0[..n].iter().map(|&x| x as f32));
        let mut next = 0;
        let mut cross = vec![None; job.limits.len()];
        for (c, &(k, lim)) in cross.iter_mut().zip(job.limits) {
            if y0[k] > lim {
                *c = Some(0.0);
            }
        }
        let res = integrate(aff, job.schedule, job.grid, y0, |i, t, y| {
            for (c, &(k, lim)) in cross.iter_mut().zip(job.limits) {
                if c.is_none() && y[k] > lim {
                    *c = Some(t);
                }
            }
            if next < job.band_steps.len() && job.band_steps[next] == i {
                bands.extend(y[..n].iter().map(|&x| x as f32));
                next += 1;
            }
        });
        match res {
            Ok(e) => VariantOutput { peak: e.peak, t_peak: e.t_peak, last: e.last, cross, bands, failure: None },
            Err(t) => VariantOutput {
                peak: [f64::NAN; MAX_NODES],
                t_peak: [f64::NAN; MAX_NODES],
                last: [f64::NAN; MAX_NODES],
                cross,
                bands: Vec::new(),
                failure: Some(format!("non-finite state at t = {t} s")),
            },
        }
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        format!("rayon, {} threads, {}", rayon::current_num_threads(), crate::engine::cpu::simd_level())
    }

    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError> {
        let idx: Vec<usize> = (0..job.systems.len()).collect();
        let times = job.grid.step_times();
        let blocks: Vec<Vec<VariantOutput>> = idx
            .par_chunks(crate::engine::cpu::LANES)
            .map(|vars| crate::engine::cpu::run_block(job, vars, &times))
            .collect();
        Ok(blocks.into_iter().flatten().collect())
    }
}

impl Backend for ReferenceBackend {
    fn name(&self) -> &'static str {
        "cpu-reference"
    }

    fn adapter(&self) -> String {
        format!("rayon, {} threads, scalar reference RK4", rayon::current_num_threads())
    }

    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError> {
        Ok((0..job.systems.len()).into_par_iter().map(|v| CpuBackend::run_one(job, v)).collect())
    }
}
