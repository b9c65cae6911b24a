//! The throughput CPU kernel.
//!
//! On a stretch of the grid where the flow and pressure channels are
//! constant, the Jacobian `A` is constant and the constant term `b(t)` is
//! affine in time (ambient and load-share ramps), so one classic RK4 step is
//! exactly an affine map of the state, affine in the step index too:
//!
//! ```text
//!     y_{n+1} = M y_n + c0 + n*c1,   M = R(hA) = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24
//! ```
//!
//! `M`, `c0`, `c1` are found per variant in f64 by applying the reference RK4
//! step to the unit vectors ([`crate::integrate::rk4_step_map`]), so no
//! equation is written here. Variants then advance in blocks of [`LANES`], structure of arrays,
//! with loops the compiler vectorises across variants (AVX-512 or AVX2 where
//! the CPU has them, chosen at run time). Stretches where the flow or
//! pressure ramps go through the vectorised RK4 of [`crate::engine::ramp`].

use super::ramp::{rk4_lanes, AffineLanes, LaneRhs, OilLanes, StageSignals};
use super::{Backend, BackendError, ChunkJob, StepClock, VariantOutput, NEVER};
use crate::integrate::{exact_map, rk4_step_map, StepMap};
use crate::model::Affine;
use crate::model::MAX_NODES;
use rayon::prelude::*;

/// Variants per block.
pub const LANES: usize = 8;

/// One value per lane.
pub type Lanes = [f64; LANES];

/// A block's state and bookkeeping, structure of arrays.
#[derive(Clone)]
struct Block {
    y: [Lanes; MAX_NODES],
    peak: [Lanes; MAX_NODES],
    /// Step index (1-based, 0 = initial state) of the peak.
    peak_step: [Lanes; MAX_NODES],
    /// Each node's limit (+inf where it has none).
    limit: [Lanes; MAX_NODES],
    /// Step index of each node's first crossing ([`NEVER_F`] while none).
    cross: [Lanes; MAX_NODES],
}

/// A block's step maps on one stretch, structure of arrays, each lane
/// array on a cache line of its own.
#[repr(C, align(64))]
struct Maps {
    m: [[Lanes; MAX_NODES]; MAX_NODES],
    c0: [Lanes; MAX_NODES],
    c1: [Lanes; MAX_NODES],
}

/// The steps one kernel call takes: `steps` steps with the global step
/// indices `first + 1 ..= first + steps`, the first of them step
/// `n_local0` of its stretch; peaks and crossings on `limit_nodes`.
struct Span<'a> {
    n_local0: f64,
    first: u64,
    steps: u64,
    limit_nodes: &'a [usize],
}

/// [`NEVER`] in the kernel's f64 lanes (exact: below 2^53).
const NEVER_F: f64 = NEVER as f64;

/// Peaks and first crossings of a block after the step with index `idx`:
/// the one scalar-lane form of the tracking, for the portable kernel and
/// the ramps (the AVX-512 kernel does the same with intrinsics).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn track_lanes(
    y: &[Lanes; MAX_NODES],
    peak: &mut [Lanes; MAX_NODES],
    pstep: &mut [Lanes; MAX_NODES],
    cross: &mut [Lanes; MAX_NODES],
    limit: &[Lanes; MAX_NODES],
    idx: f64,
    any_limit: bool,
) {
    for k in 0..MAX_NODES {
        for l in 0..LANES {
            let up = y[k][l] > peak[k][l];
            peak[k][l] = if up { y[k][l] } else { peak[k][l] };
            pstep[k][l] = if up { idx } else { pstep[k][l] };
        }
    }
    if any_limit {
        for k in 0..MAX_NODES {
            for l in 0..LANES {
                let hit = cross[k][l] == NEVER_F && y[k][l] > limit[k][l];
                cross[k][l] = if hit { idx } else { cross[k][l] };
            }
        }
    }
}

/// The portable inner loop (AVX2 and baseline; the AVX-512 kernel below
/// does the same arithmetic with intrinsics): `steps` steps of the block's
/// affine maps, with the step indices `first + 1 ..= first + steps`.
#[inline(always)]
fn affine_steps(b: &mut Block, maps: &Maps, span: &Span) {
    let mut y = b.y;
    let mut peak = b.peak;
    let mut pstep = b.peak_step;
    let any_limit = !span.limit_nodes.is_empty();
    for s in 0..span.steps {
        let nl = span.n_local0 + s as f64;
        let idx = (span.first + s + 1) as f64;
        // Fused multiply-adds: one rounding each, the same bits on every
        // instruction set (f64::mul_add is exact in software too).
        let mut acc = [[0.0; LANES]; MAX_NODES];
        for k in 0..MAX_NODES {
            for l in 0..LANES {
                acc[k][l] = nl.mul_add(maps.c1[k][l], maps.c0[k][l]);
            }
        }
        for j in 0..MAX_NODES {
            for k in 0..MAX_NODES {
                for l in 0..LANES {
                    acc[k][l] = maps.m[k][j][l].mul_add(y[j][l], acc[k][l]);
                }
            }
        }
        y = acc;
        track_lanes(&y, &mut peak, &mut pstep, &mut b.cross, &b.limit, idx, any_limit);
    }
    b.y = y;
    b.peak = peak;
    b.peak_step = pstep;
}

/// The AVX-512 kernel, written with intrinsics so that the state, the peaks
/// and their steps stay in the 32 vector registers: per step 72 fused
/// multiply-adds, 8 compares and 16 blends for 8 variants. The arithmetic is
/// the portable kernel's (the same fused operations in the same order), so
/// the bits are the same.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn affine_steps_avx512(b: &mut Block, maps: &Maps, span: &Span) {
    use std::arch::x86_64::*;
    let mut has_limit = [false; MAX_NODES];
    for &k in span.limit_nodes {
        has_limit[k] = true;
    }
    let any_limit = !span.limit_nodes.is_empty();
    // SAFETY: every pointer below is to an array of 8 f64 (one register).
    unsafe {
        let ld = |p: &Lanes| _mm512_loadu_pd(p.as_ptr());
        let mut y = [_mm512_setzero_pd(); MAX_NODES];
        let mut peak = [_mm512_setzero_pd(); MAX_NODES];
        let mut pstep = [_mm512_setzero_pd(); MAX_NODES];
        for k in 0..MAX_NODES {
            y[k] = ld(&b.y[k]);
            peak[k] = ld(&b.peak[k]);
            pstep[k] = ld(&b.peak_step[k]);
        }
        for s in 0..span.steps {
            // Read the maps from `maps` itself at every step: without the
            // barrier the compiler hoists the 80 loads out of the loop and,
            // short of registers, spills them to a stack frame that is only
            // 16-byte aligned, where most loads straddle two cache lines.
            // SAFETY: an empty asm block that only passes the pointer through
            // (it reads no memory: `nomem` is true, hence the allow).
            #[allow(clippy::pointers_in_nomem_asm_block)]
            let maps: &Maps = {
                let mut p = maps as *const Maps;
                std::arch::asm!("/* {0} */", inout(reg) p, options(nomem, nostack, preserves_flags));
                &*p
            };
            let nl = _mm512_set1_pd(span.n_local0 + s as f64);
            let idx = _mm512_set1_pd((span.first + s + 1) as f64);
            let mut acc = [_mm512_setzero_pd(); MAX_NODES];
            for k in 0..MAX_NODES {
                acc[k] = _mm512_fmadd_pd(nl, ld(&maps.c1[k]), ld(&maps.c0[k]));
            }
            for j in 0..MAX_NODES {
                for k in 0..MAX_NODES {
                    acc[k] = _mm512_fmadd_pd(ld(&maps.m[k][j]), y[j], acc[k]);
                }
            }
            y = acc;
            for k in 0..MAX_NODES {
                let up = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(y[k], peak[k]);
                peak[k] = _mm512_mask_blend_pd(up, peak[k], y[k]);
                pstep[k] = _mm512_mask_blend_pd(up, pstep[k], idx);
            }
            if any_limit {
                for k in 0..MAX_NODES {
                    if has_limit[k] {
                        // A constant k keeps y[k] in its register.
                        let cv = ld(&b.cross[k]);
                        let hit = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(y[k], ld(&b.limit[k]))
                            & _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(cv, _mm512_set1_pd(NEVER_F));
                        _mm512_storeu_pd(b.cross[k].as_mut_ptr(), _mm512_mask_blend_pd(hit, cv, idx));
                    }
                }
            }
        }
        for k in 0..MAX_NODES {
            _mm512_storeu_pd(b.y[k].as_mut_ptr(), y[k]);
            _mm512_storeu_pd(b.peak[k].as_mut_ptr(), peak[k]);
            _mm512_storeu_pd(b.peak_step[k].as_mut_ptr(), pstep[k]);
        }
    }
}

/// Force the portable kernel (tests compare it bit for bit with AVX-512).
pub static FORCE_PORTABLE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// The instruction set the kernel uses on this CPU.
pub fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
            return "avx512";
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return "avx2";
        }
    }
    "baseline"
}

/// The kernel for this CPU: the AVX-512 one, else the portable one compiled
/// for AVX2, else the portable one (all give the same bits).
macro_rules! dispatch {
    ($avx512:expr, $avx2:expr, $portable:expr) => {{
        #[cfg(target_arch = "x86_64")]
        if !FORCE_PORTABLE.load(std::sync::atomic::Ordering::Relaxed) {
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
                return unsafe { $avx512 };
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { $avx2 };
            }
        }
        $portable
    }};
}

/// The portable kernel compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn affine_steps_avx2(b: &mut Block, maps: &Maps, span: &Span) {
    affine_steps(b, maps, span)
}

fn dispatch_affine_steps(b: &mut Block, maps: &Maps, span: &Span) {
    dispatch!(affine_steps_avx512(b, maps, span), affine_steps_avx2(b, maps, span), affine_steps(b, maps, span))
}

/// The rayon CPU backend: blocks of [`LANES`] variants through the
/// vectorised affine-step kernel where the Jacobian is constant, the
/// reference RK4 step per lane where the schedule ramps.
pub struct CpuBackend;

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        format!("rayon, {} threads, {}", rayon::current_num_threads(), simd_level())
    }

    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError> {
        let idx: Vec<usize> = (0..job.systems.len()).collect();
        let clock = StepClock::new(job);
        let ramps = Ramps::new(job);
        let blocks: Vec<Vec<VariantOutput>> =
            idx.par_chunks(LANES).map(|vars| run_block(job, vars, &clock, &ramps)).collect();
        Ok(blocks.into_iter().flatten().collect())
    }
}

/// Step `i` of a ramp stretch, from `t` by `h`, on `n` nodes; `idx` is
/// its global step index.
struct RampStep {
    i: usize,
    t: f64,
    h: f64,
    n: usize,
    idx: f64,
    any_limit: bool,
}

/// One RK4 step of the block on a ramp and its tracking: the portable form,
/// compiled again below for AVX-512 and AVX2 (separate multiplies and adds,
/// so every instruction set gives the same bits).
#[inline(always)]
fn ramp_step(b: &mut Block, rhs: &mut impl LaneRhs, s: &RampStep) {
    rk4_lanes(rhs, s.i, s.t, s.h, s.n, &mut b.y);
    track_lanes(&b.y, &mut b.peak, &mut b.peak_step, &mut b.cross, &b.limit, s.idx, s.any_limit);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn ramp_step_avx512(b: &mut Block, rhs: &mut impl LaneRhs, s: &RampStep) {
    ramp_step(b, rhs, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn ramp_step_avx2(b: &mut Block, rhs: &mut impl LaneRhs, s: &RampStep) {
    ramp_step(b, rhs, s)
}

fn dispatch_ramp_step(b: &mut Block, rhs: &mut impl LaneRhs, s: &RampStep) {
    dispatch!(ramp_step_avx512(b, rhs, s), ramp_step_avx2(b, rhs, s), ramp_step(b, rhs, s))
}

/// The stage signals of every ramp of a job's grid, computed once for all
/// its blocks.
pub struct Ramps<'a>(Vec<Option<StageSignals<'a>>>);

impl<'a> Ramps<'a> {
    pub fn new(job: &ChunkJob<'a>) -> Ramps<'a> {
        let general = job.systems.first().is_some_and(|a| !a.is_affine());
        Ramps(
            job.grid
                .segments
                .iter()
                .map(|seg| {
                    (general || (!seg.exact && !job.schedule.jacobian_constant_on(seg.sched_seg)))
                        .then(|| StageSignals::new(job.schedule, seg))
                })
                .collect(),
        )
    }

    fn of(&self, segment: usize) -> Option<&StageSignals<'a>> {
        self.0.get(segment).and_then(|s| s.as_ref())
    }
}

/// Integrate up to [`LANES`] variants of `job` (indices `vars`), returning
/// their outputs in order.
pub fn run_block(job: &ChunkJob, vars: &[usize], clock: &StepClock, ramps: &Ramps) -> Vec<VariantOutput> {
    let nv = vars.len();
    debug_assert!((1..=LANES).contains(&nv));
    // Pad the block with its last variant; the padding is discarded.
    let lane_var: Vec<usize> = (0..LANES).map(|l| vars[l.min(nv - 1)]).collect();
    let n = job.nodes();
    let limit_nodes: Vec<usize> = job.limits.iter().map(|l| l.0).collect();
    debug_assert!(limit_nodes.iter().enumerate().all(|(i, k)| !limit_nodes[..i].contains(k)), "one limit per node");
    let any_limit = !limit_nodes.is_empty();
    let mut b = Block {
        y: [[0.0; LANES]; MAX_NODES],
        peak: [[0.0; LANES]; MAX_NODES],
        peak_step: [[0.0; LANES]; MAX_NODES],
        limit: [[f64::INFINITY; LANES]; MAX_NODES],
        cross: [[NEVER_F; LANES]; MAX_NODES],
    };
    for (l, &v) in lane_var.iter().enumerate() {
        for k in 0..MAX_NODES {
            b.y[k][l] = if k < n { job.t0[v] } else { 0.0 };
            b.peak[k][l] = b.y[k][l];
        }
        for &(node, lim) in job.limits {
            b.limit[node][l] = lim;
            if b.y[node][l] > lim {
                b.cross[node][l] = 0.0; // above the limit from the start
            }
        }
    }
    // Step index at which each lane was first seen non-finite (checked at
    // every band sample and at the end), 0 = never.
    let mut bad_at = [0u64; LANES];
    let bt = job.band_steps.len();
    let mut bands = vec![0f32; nv * (1 + bt) * n];
    for (l, band) in bands.chunks_mut((1 + bt) * n).enumerate() {
        for k in 0..n {
            band[k] = b.y[k][l] as f32;
        }
    }
    let mut next_band = 0;
    let mut record = |b: &Block, next_band: &mut usize, bad_at: &mut [u64; LANES], step: u64| {
        for (l, band) in bands.chunks_mut((1 + bt) * n).enumerate() {
            for k in 0..n {
                band[(1 + *next_band) * n + k] = b.y[k][l] as f32;
            }
        }
        check_finite(b, n, step, bad_at);
        *next_band += 1;
    };
    // Where the oil follows a law: every stretch through the general
    // kernel, and the step index at which each lane ran away (0 = never).
    let general = !job.systems[lane_var[0]].is_affine();
    let mut runaway_at = [0u64; LANES];
    let runaway: Lanes = std::array::from_fn(|l| job.systems[lane_var[l]].oil.as_ref().map_or(0.0, |o| o.runaway_k));
    let outlet = job.systems[lane_var[0]].kind.outlet();
    let mut step_index: u64 = 0;
    for (si, seg) in job.grid.segments.iter().enumerate() {
        let seg_first = step_index;
        let seg_end = step_index + seg.steps as u64;
        if general {
            debug_assert!(!seg.exact, "the plan refuses the exact integrator for a state-dependent Jacobian");
            let systems: [&Affine; LANES] = std::array::from_fn(|l| &job.systems[lane_var[l]]);
            let signals = ramps.of(si).expect("stage signals of every stretch");
            let mut rhs = OilLanes::new(&systems, signals);
            general_steps(&mut b, &mut rhs, seg, n, any_limit, &mut step_index, |b, step| {
                for l in 0..LANES {
                    if runaway_at[l] == 0 && b.y[outlet][l] >= runaway[l] {
                        runaway_at[l] = step;
                    }
                }
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step {
                    record(b, &mut next_band, &mut bad_at, step);
                }
            });
        } else if seg.exact || job.schedule.jacobian_constant_on(seg.sched_seg) {
            let maps: Vec<StepMap> = lane_var
                .iter()
                .map(|&v| {
                    if seg.exact {
                        exact_map(&job.systems[v], job.schedule, seg)
                    } else {
                        rk4_step_map(&job.systems[v], job.schedule, seg)
                    }
                })
                .collect();
            let mut sm = Maps {
                m: [[[0.0; LANES]; MAX_NODES]; MAX_NODES],
                c0: [[0.0; LANES]; MAX_NODES],
                c1: [[0.0; LANES]; MAX_NODES],
            };
            for (l, map) in maps.iter().enumerate() {
                for k in 0..MAX_NODES {
                    sm.c0[k][l] = map.c0[k];
                    sm.c1[k][l] = map.c1[k];
                    for j in 0..MAX_NODES {
                        sm.m[k][j][l] = map.m[k][j];
                    }
                }
            }
            // Run to each band sample inside the segment, then record it.
            while step_index < seg_end {
                let stop = match job.band_steps.get(next_band) {
                    Some(&s) if (s as u64) < seg_end => s as u64 + 1,
                    _ => seg_end,
                };
                let span = Span {
                    n_local0: (step_index - seg_first) as f64,
                    first: step_index,
                    steps: stop - step_index,
                    limit_nodes: &limit_nodes,
                };
                dispatch_affine_steps(&mut b, &sm, &span);
                step_index = stop;
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step_index {
                    record(&b, &mut next_band, &mut bad_at, step_index);
                }
            }
        } else {
            // The schedule ramps the flow or the pressure: the general
            // vectorised RK4 kernel, the same arithmetic as the reference.
            let systems: [&Affine; LANES] = std::array::from_fn(|l| &job.systems[lane_var[l]]);
            let signals = ramps.of(si).expect("stage signals of every ramp");
            let mut rhs = AffineLanes::new(&systems, signals);
            general_steps(&mut b, &mut rhs, seg, n, any_limit, &mut step_index, |b, step| {
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step {
                    record(b, &mut next_band, &mut bad_at, step);
                }
            });
        }
    }
    check_finite(&b, n, step_index, &mut bad_at);
    let mut out = Vec::with_capacity(nv);
    for (l, band) in bands.chunks((1 + bt) * n).enumerate().take(nv) {
        // A runaway comes first: the state after it is not the model's.
        if runaway_at[l] != 0 && (bad_at[l] == 0 || runaway_at[l] <= bad_at[l]) {
            out.push(VariantOutput::failed(
                job.limits.len(),
                super::Failure::Runaway { at_s: clock.at(runaway_at[l]) },
            ));
            continue;
        }
        if bad_at[l] != 0 {
            out.push(VariantOutput::failed(job.limits.len(), clock.failure_time(bad_at[l])));
            continue;
        }
        let mut peak = [0.0; MAX_NODES];
        let mut t_peak = [0.0; MAX_NODES];
        let mut last = [0.0; MAX_NODES];
        for k in 0..n {
            peak[k] = b.peak[k][l];
            t_peak[k] = clock.at(b.peak_step[k][l] as u64);
            last[k] = b.y[k][l];
        }
        let cross = job.limits.iter().map(|&(node, _)| clock.crossing(b.cross[node][l] as u32)).collect();
        out.push(VariantOutput { peak, t_peak, last, cross, bands: band.to_vec(), failure: None });
    }
    out
}

/// Step the block over stretch `seg` through the general kernel with
/// right-hand side `rhs`, `step_index` counting the steps; `after(block,
/// step index)` after each.
fn general_steps(
    b: &mut Block,
    rhs: &mut impl LaneRhs,
    seg: &crate::integrate::Segment,
    n: usize,
    any_limit: bool,
    step_index: &mut u64,
    mut after: impl FnMut(&Block, u64),
) {
    for i in 0..seg.steps {
        let t = seg.t0 + seg.h * i as f64;
        *step_index += 1;
        let step = RampStep { i, t, h: seg.h, n, idx: *step_index as f64, any_limit };
        dispatch_ramp_step(b, rhs, &step);
        after(b, *step_index);
    }
}

/// Mark the lanes whose state or peaks are not finite at step index `step`
/// (a NaN never raises a peak, so the state is checked too).
fn check_finite(b: &Block, n: usize, step: u64, bad_at: &mut [u64; LANES]) {
    for (l, bad) in bad_at.iter_mut().enumerate() {
        if *bad == 0 && (0..n).any(|k| !(b.y[k][l].is_finite() && b.peak[k][l].is_finite())) {
            *bad = step.max(1);
        }
    }
}
