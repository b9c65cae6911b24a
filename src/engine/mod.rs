//! The engine: a checked [`plan::Plan`] of a sweep, the [`driver`] that
//! hands chunks of variants to a [`Backend`], and the backends themselves
//! ([`cpu`], [`reference`](mod@reference), [`gpu`]). The driver does not know which
//! backend runs a chunk; a backend knows no statistics and no files.
//!
//! Conventions every backend shares:
//! - a *step index* counts step ends from 1; 0 is the initial state;
//! - a first crossing is the step index at which a node first exceeds its
//!   limit, [`NEVER`] while it has not (0 when it starts above it);
//! - a variant whose state stops being finite fails with
//!   [`Failure::NonFinite`] at the first band sample at or after the step
//!   where it was detected ([`StepClock::failure_time`]), so the status
//!   text is the same whichever backend ran it.

pub mod accuracy;
pub mod bands;
pub mod cpu;
pub mod driver;
pub mod gpu;
pub mod plan;
pub mod ramp;
pub mod reference;
pub mod row;
pub mod simulate;

use crate::integrate::TimeGrid;
use crate::model::schedule::Schedule;
use crate::model::Affine;
use std::fmt;

pub use crate::input::sweep::MAX_LIMITS;

/// Variants per chunk by default: enough to fill every core, small enough
/// to keep the band samples of a chunk in memory.
pub const CHUNK: usize = 1024;

/// The step index of a crossing that has not happened.
pub const NEVER: u32 = u32::MAX;

/// One chunk of variants to integrate, all on one schedule and time grid.
pub struct ChunkJob<'a> {
    /// Each variant's affine system (kelvin).
    pub systems: &'a [Affine],
    /// Each variant's initial state (K), `n` values per variant.
    pub y0: &'a [f64],
    pub schedule: &'a Schedule,
    pub grid: &'a TimeGrid,
    /// Step indices (0-based, into the grid's step ends) of the band
    /// samples; the initial state is always sample 0 in addition.
    pub band_steps: &'a [usize],
    /// (node index, limit in K) for first-crossing times, at most one per
    /// node (as a sweep's `[limits]` table gives them).
    pub limits: &'a [(usize, f64)],
}

impl ChunkJob<'_> {
    /// Node count of the job's model (every system of a job has the same).
    pub fn nodes(&self) -> usize {
        self.systems.first().map_or(0, |a| a.n)
    }

    /// Variant `v`'s initial state.
    pub fn initial(&self, v: usize) -> &[f64] {
        let n = self.nodes();
        &self.y0[v * n..(v + 1) * n]
    }
}

/// Why a variant has no results.
#[derive(Clone, Debug, PartialEq)]
pub enum Failure {
    /// The state stopped being finite by time `by_s` (a band sample time,
    /// or the horizon).
    NonFinite { by_s: f64 },
    /// The user's step is above this variant's stability bound.
    UnstableStep { dt_s: f64, stable_s: f64 },
    /// A flow whose rate follows the oil's viscosity reached zero (at a
    /// state it visited, at time `at_s`: the EHA's leakage reaching the pump
    /// flow); `flow` is `from -> to`.
    Runaway { at_s: f64, flow: String },
    /// The step is above the stability bound of the Jacobian at the state
    /// the variant reached by time `at_s` (the oil law's Jacobian moves
    /// with the temperatures).
    UnstableState { dt_s: f64, stable_s: f64, at_s: f64 },
    /// Any other reason, as text (a failed row read back from a file).
    Other(String),
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Failure::NonFinite { by_s } => write!(f, "non-finite state by t = {by_s} s"),
            Failure::UnstableStep { dt_s, stable_s } => {
                write!(f, "unstable step: dt {dt_s} s > largest stable step {stable_s:.4} s")
            }
            Failure::Runaway { at_s, flow } => write!(f, "runaway: flow {flow} at t = {at_s} s"),
            Failure::UnstableState { dt_s, stable_s, at_s } => write!(
                f,
                "unstable step at the state of t = {at_s} s: dt {dt_s} s > largest stable step {stable_s:.4} s there"
            ),
            Failure::Other(s) => f.write_str(s),
        }
    }
}

/// What a backend returns for one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantOutput {
    /// Peak, time of peak and final temperature per node (K, s).
    pub peak: Vec<f64>,
    pub t_peak: Vec<f64>,
    pub last: Vec<f64>,
    /// First time each limit is exceeded (s), per limit of the job.
    pub cross: Vec<Option<f64>>,
    /// Band samples, `(1 + band_steps.len()) x n` values (K), row-major.
    pub bands: Vec<f32>,
    /// Why the variant failed, if it did.
    pub failure: Option<Failure>,
}

impl VariantOutput {
    /// The output of a variant that failed: no numbers, only why.
    pub fn failed(limits: usize, failure: Failure) -> VariantOutput {
        VariantOutput {
            peak: Vec::new(),
            t_peak: Vec::new(),
            last: Vec::new(),
            cross: vec![None; limits],
            bands: Vec::new(),
            failure: Some(failure),
        }
    }
}

/// Step indices to times for one grid, with the conventions above.
pub struct StepClock<'a> {
    times: Vec<f64>,
    band_steps: &'a [usize],
    t_end: f64,
}

impl<'a> StepClock<'a> {
    pub fn new(job: &ChunkJob<'a>) -> StepClock<'a> {
        StepClock { times: job.grid.step_times(), band_steps: job.band_steps, t_end: job.grid.t_end }
    }

    /// The time (s) of step index `step` (0 = the start).
    pub fn at(&self, step: u64) -> f64 {
        if step == 0 {
            0.0
        } else {
            self.times[step as usize - 1]
        }
    }

    /// The step index of the first step that ends at or after time `t`
    /// (the last step if none does).
    pub fn step_at(&self, t: f64) -> u64 {
        self.times.iter().position(|&s| s >= t).map_or(self.times.len(), |i| i + 1) as u64
    }

    /// The time of a first crossing, `None` for [`NEVER`].
    pub fn crossing(&self, step: u32) -> Option<f64> {
        (step != NEVER).then(|| self.at(step as u64))
    }

    /// The [`Failure`] of a state found non-finite at step index `step`:
    /// dated by the first band sample at or after it, or the horizon.
    pub fn failure_time(&self, step: u64) -> Failure {
        let by_s = match self.band_steps.iter().find(|&&b| b as u64 + 1 >= step) {
            Some(&b) => self.times[b],
            None => self.t_end,
        };
        Failure::NonFinite { by_s }
    }
}

/// Why a chunk could not be computed.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{backend} backend failed on a chunk: {message}")]
pub struct BackendError {
    pub backend: String,
    pub message: String,
}

/// Why a backend cannot run a plan.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Unsupported {
    #[error("integrator = \"exact\" runs on the CPU backend only")]
    ExactIntegrator,
    #[error("{limits} limits: the GPU state holds {max}")]
    TooManyLimits { limits: usize, max: usize },
}

/// Something that integrates chunks of variants.
pub trait Backend: Send + Sync {
    /// `cpu`, `cpu-reference` or `gpu`.
    fn name(&self) -> &'static str;
    /// The adapter or CPU description.
    fn adapter(&self) -> String;
    /// Whether this backend can run jobs on `grid` with `limits` limits;
    /// `Err` says why not (the driver refuses, or `auto` picks another).
    fn supports(&self, grid: &TimeGrid, limits: usize) -> Result<(), Unsupported> {
        let _ = (grid, limits);
        Ok(())
    }
    /// Integrate every variant of the job, outputs in the job's order.
    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError>;
    /// Variants per chunk the driver should hand over, for `band_total`
    /// band samples per variant.
    fn chunk_size(&self, band_total: usize) -> usize {
        let _ = band_total;
        CHUNK
    }
}

/// First crossings of a job's limits, for the path that steps one variant
/// at a time (the reference backend; its peaks are the integrator's own
/// `Extremes`).
#[derive(Clone, Debug)]
pub struct Crossings {
    /// Step index of each limit's first crossing, or [`NEVER`].
    pub step: Vec<u32>,
}

impl Crossings {
    /// Start from the initial state.
    pub fn start(y0: &[f64], limits: &[(usize, f64)]) -> Crossings {
        Crossings { step: limits.iter().map(|&(k, lim)| if y0[k] > lim { 0 } else { NEVER }).collect() }
    }

    /// Observe the state at the end of step index `step`.
    pub fn observe(&mut self, step: u64, y: &[f64], limits: &[(usize, f64)]) {
        for (c, &(k, lim)) in self.step.iter_mut().zip(limits) {
            if *c == NEVER && y[k] > lim {
                *c = step as u32;
            }
        }
    }
}
