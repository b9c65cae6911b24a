//! The wgpu backend: variants packed into storage buffers and integrated by
//! the WGSL compute shader `shaders/integrate.wgsl`, one variant per
//! invocation, in f32 on the rise above each variant's reference
//! temperature.
//!
//! The shader gets no physics: the per-variant coefficients are the
//! network compiler's ([`crate::model::Affine`], f64, moved to the rise,
//! then cast), the stage signals come from the schedule, and everything it
//! shares with Rust is generated into a prelude for the network's shape
//! ([`abi`]: node and signal counts, layouts, the bindings, and the oil
//! groups' factors and runaway flows written out for its terms).
//! [`GpuContext`] ([`context`]) finds an adapter, builds the pipelines of
//! each shape once and keeps its buffers from one chunk to the next;
//! [`pack`] packs a job and unpacks its results.

pub mod abi;
pub mod context;
pub mod error;
pub mod pack;

pub use abi::{
    prelude, shader_consts, shader_source, Access, Binding, DispatchUniform, Shape, Slot, StateLayout, BINDINGS,
    PATTERN_BITS, STATUS_NON_FINITE, STATUS_RUNAWAY, STATUS_RUNNING, WORKGROUP,
};
pub use context::{is_hardware, list_adapters, workgroup_size, GpuContext, TARGET_SUBMISSION_S};
pub use error::GpuError;

use crate::engine::{Backend, BackendError, ChunkJob, Unsupported, VariantOutput, MAX_LIMITS};

/// The GPU backend: a context and the chunking of jobs to its limits.
pub struct GpuBackend {
    pub ctx: GpuContext,
    /// A smaller chunk than the limits allow (tests of chunk boundaries).
    pub max_chunk: Option<usize>,
}

impl GpuBackend {
    pub fn new(ctx: GpuContext) -> GpuBackend {
        GpuBackend { ctx, max_chunk: None }
    }

    /// Variants per chunk of a job of `shape` with `band_total` band
    /// samples and `slots` coefficient slots per variant.
    fn chunk_limit(&self, band_total: usize, shape: &Shape, slots: usize) -> usize {
        // The coefficients of the RK4 kernel or the step maps, whichever
        // is more per variant, and the oil law's words.
        let entries = shape.map().words.max(slots) + shape.law().words;
        let by_limits = self.ctx.max_chunk(band_total, shape.n, entries, shape.state().size);
        self.max_chunk.map_or(by_limits, |m| m.min(by_limits)).max(1)
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> &'static str {
        "gpu"
    }

    fn adapter(&self) -> String {
        self.ctx.describe()
    }

    fn chunk_size(&self, band_total: usize) -> usize {
        // Large chunks fill a GPU; bounded by the binding limits (the
        // eight-node shape here; `run` chunks a job further by its own).
        let shape = Shape { n: 8, nsig: 8, groups: vec![vec![]], rnodes: vec![], runaway: vec![] };
        self.chunk_limit(band_total, &shape, 200).min(65_536)
    }

    fn supports(&self, grid: &crate::integrate::TimeGrid, limits: usize) -> Result<(), Unsupported> {
        if grid.segments.iter().any(|s| s.exact) {
            return Err(Unsupported::ExactIntegrator);
        }
        if limits > MAX_LIMITS {
            return Err(Unsupported::TooManyLimits { limits, max: MAX_LIMITS });
        }
        Ok(())
    }

    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError> {
        let err = |message: String| BackendError { backend: "gpu".into(), message };
        self.supports(job.grid, job.limits.len()).map_err(|e| err(e.to_string()))?;
        let Some(first) = job.systems.first() else { return Ok(Vec::new()) };
        // At most two slots per entry: its own and its constant's on the rise.
        let max =
            self.chunk_limit(job.band_steps.len(), &Shape::of(&first.structure), 2 * first.structure.entries.len());
        let n = job.nodes();
        let mut out = Vec::with_capacity(job.systems.len());
        let mut lo = 0;
        while lo < job.systems.len() {
            let hi = (lo + max).min(job.systems.len());
            let sub = ChunkJob {
                systems: &job.systems[lo..hi],
                y0: &job.y0[lo * n..hi * n],
                schedule: job.schedule,
                grid: job.grid,
                band_steps: job.band_steps,
                limits: job.limits,
            };
            out.extend(self.ctx.run_job(&sub).map_err(|e| err(e.to_string()))?);
            lo = hi;
        }
        Ok(out)
    }
}
