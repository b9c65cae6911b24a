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
//! step (`integrate::rk4_step`) to the unit vectors, so no equation is written
//! here. Variants then advance in blocks of [`LANES`], structure of arrays,
//! with loops the compiler vectorises across variants (AVX-512 or AVX2 where
//! the CPU has them, chosen at run time). Stretches where the flow or
//! pressure ramps use the reference RK4 step per variant.

use crate::engine::{ChunkJob, VariantOutput};
use crate::integrate::{rk4_step, Segment};
use crate::model::{Affine, MAX_NODES};

/// Variants per block.
pub const LANES: usize = 8;

type Lanes = [f64; LANES];

/// A block's state and bookkeeping, structure of arrays.
#[derive(Clone)]
struct Block {
    y: [Lanes; MAX_NODES],
    peak: [Lanes; MAX_NODES],
    /// Step index (1-based, 0 = initial state) of the peak.
    peak_step: [Lanes; MAX_NODES],
    /// Each node's limit (+inf where it has none).
    limit: [Lanes; MAX_NODES],
    /// Step index (1-based) of each node's first crossing, 0 = none yet,
    /// -1 = at t = 0.
    cross: [Lanes; MAX_NODES],
}

/// One variant's step on a constant-Jacobian stretch as an affine map
/// `y <- M y + c0 + n c1` (n the step within the stretch).
#[derive(Clone, Copy, Debug)]
pub struct StepMap {
    pub m: [[f64; MAX_NODES]; MAX_NODES],
    pub c0: [f64; MAX_NODES],
    pub c1: [f64; MAX_NODES],
}

/// The exact exponential map of an `exact` stretch (`integrate::exact_map`).
pub fn exact_step_map(aff: &Affine, schedule: &crate::model::schedule::Schedule, seg: &Segment) -> StepMap {
    let (e, c0, c1) = crate::integrate::exact_map(aff, schedule, seg);
    let mut m = [[0.0; MAX_NODES]; MAX_NODES];
    for k in 0..MAX_NODES {
        m[k].copy_from_slice(&e[k][..MAX_NODES]);
    }
    StepMap { m, c0, c1 }
}

/// The RK4 step of a constant-Jacobian stretch as a [`StepMap`], found by
/// applying `integrate::rk4_step` to zero and to the unit vectors (so it is
/// RK4, not a second copy of it).
pub fn rk4_step_map(aff: &Affine, schedule: &crate::model::schedule::Schedule, seg: &Segment) -> StepMap {
    let step = |y: [f64; MAX_NODES], t: f64| {
        let mut y = y;
        rk4_step(aff, schedule, seg.sched_seg, t, seg.h, &mut y);
        y
    };
    let zero = [0.0; MAX_NODES];
    let c0 = step(zero, seg.t0);
    let c_next = step(zero, seg.t0 + seg.h);
    let mut c1 = [0.0; MAX_NODES];
    for k in 0..MAX_NODES {
        c1[k] = c_next[k] - c0[k];
    }
    let mut m = [[0.0; MAX_NODES]; MAX_NODES];
    for j in 0..aff.n {
        let mut e = zero;
        e[j] = 1.0;
        let col = step(e, seg.t0);
        for k in 0..MAX_NODES {
            m[k][j] = col[k] - c0[k];
        }
    }
    StepMap { m, c0, c1 }
}

/// The portable inner loop (AVX2 and baseline; the AVX-512 kernel below
/// does the same arithmetic with intrinsics): `steps` steps of the block's
/// affine maps, with the step indices `first + 1 ..= first + steps`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn affine_steps(
    b: &mut Block,
    m: &[[Lanes; MAX_NODES]; MAX_NODES],
    c0: &[Lanes; MAX_NODES],
    c1: &[Lanes; MAX_NODES],
    n_local0: f64,
    first: u64,
    steps: u64,
    limit_nodes: &[usize],
) {
    let mut y = b.y;
    let mut peak = b.peak;
    let mut pstep = b.peak_step;
    let any_limit = !limit_nodes.is_empty();
    for s in 0..steps {
        let nl = n_local0 + s as f64;
        let idx = (first + s + 1) as f64;
        // Fused multiply-adds: one rounding each, the same bits on every
        // instruction set (f64::mul_add is exact in software too).
        let mut acc = [[0.0; LANES]; MAX_NODES];
        for k in 0..MAX_NODES {
            for l in 0..LANES {
                acc[k][l] = nl.mul_add(c1[k][l], c0[k][l]);
            }
        }
        for j in 0..MAX_NODES {
            for k in 0..MAX_NODES {
                for l in 0..LANES {
                    acc[k][l] = m[k][j][l].mul_add(y[j][l], acc[k][l]);
                }
            }
        }
        y = acc;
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
                    let hit = b.cross[k][l] == 0.0 && y[k][l] > b.limit[k][l];
                    b.cross[k][l] = if hit { idx } else { b.cross[k][l] };
                }
            }
        }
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
#[allow(clippy::too_many_arguments)]
unsafe fn affine_steps_avx512(
    b: &mut Block,
    m: &[[Lanes; MAX_NODES]; MAX_NODES],
    c0: &[Lanes; MAX_NODES],
    c1: &[Lanes; MAX_NODES],
    n_local0: f64,
    first: u64,
    steps: u64,
    limit_nodes: &[usize],
) {
    use std::arch::x86_64::*;
    let mut has_limit = [false; MAX_NODES];
    for &k in limit_nodes {
        has_limit[k] = true;
    }
    let any_limit = !limit_nodes.is_empty();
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
        for s in 0..steps {
            let nl = _mm512_set1_pd(n_local0 + s as f64);
            let idx = _mm512_set1_pd((first + s + 1) as f64);
            let mut acc = [_mm512_setzero_pd(); MAX_NODES];
            for k in 0..MAX_NODES {
                acc[k] = _mm512_fmadd_pd(nl, ld(&c1[k]), ld(&c0[k]));
            }
            for j in 0..MAX_NODES {
                for k in 0..MAX_NODES {
                    acc[k] = _mm512_fmadd_pd(ld(&m[k][j]), y[j], acc[k]);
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
                            & _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(cv, _mm512_setzero_pd());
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

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn affine_steps_avx2(
    b: &mut Block,
    m: &[[Lanes; MAX_NODES]; MAX_NODES],
    c0: &[Lanes; MAX_NODES],
    c1: &[Lanes; MAX_NODES],
    n_local0: f64,
    first: u64,
    steps: u64,
    limit_nodes: &[usize],
) {
    affine_steps(b, m, c0, c1, n_local0, first, steps, limit_nodes)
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

#[allow(clippy::too_many_arguments)]
fn dispatch_affine_steps(
    b: &mut Block,
    m: &[[Lanes; MAX_NODES]; MAX_NODES],
    c0: &[Lanes; MAX_NODES],
    c1: &[Lanes; MAX_NODES],
    n_local0: f64,
    first: u64,
    steps: u64,
    limit_nodes: &[usize],
) {
    #[cfg(target_arch = "x86_64")]
    if !FORCE_PORTABLE.load(std::sync::atomic::Ordering::Relaxed) {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
            return unsafe { affine_steps_avx512(b, m, c0, c1, n_local0, first, steps, limit_nodes) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { affine_steps_avx2(b, m, c0, c1, n_local0, first, steps, limit_nodes) };
        }
    }
    affine_steps(b, m, c0, c1, n_local0, first, steps, limit_nodes)
}

/// Integrate up to [`LANES`] variants of `job` (indices `vars`), returning
/// their outputs in order.
pub fn run_block(job: &ChunkJob, vars: &[usize], times: &[f64]) -> Vec<VariantOutput> {
    let nv = vars.len();
    debug_assert!((1..=LANES).contains(&nv));
    // Pad the block with its last variant; the padding is discarded.
    let lane_var: Vec<usize> = (0..LANES).map(|l| vars[l.min(nv - 1)]).collect();
    let n = job.systems[lane_var[0]].n;
    let limit_nodes: Vec<usize> = job.limits.iter().map(|l| l.0).collect();
    let mut b = Block {
        y: [[0.0; LANES]; MAX_NODES],
        peak: [[0.0; LANES]; MAX_NODES],
        peak_step: [[0.0; LANES]; MAX_NODES],
        limit: [[f64::INFINITY; LANES]; MAX_NODES],
        cross: [[0.0; LANES]; MAX_NODES],
    };
    for (l, &v) in lane_var.iter().enumerate() {
        for k in 0..MAX_NODES {
            b.y[k][l] = if k < n { job.t0[v] } else { 0.0 };
            b.peak[k][l] = b.y[k][l];
        }
        for &(node, lim) in job.limits {
            b.limit[node][l] = lim;
            if b.y[node][l] > lim {
                b.cross[node][l] = -1.0; // crossed at t = 0
            }
        }
    }
    let bt = job.band_steps.len();
    let mut bands = vec![0f32; nv * (1 + bt) * n];
    for (l, band) in bands.chunks_mut((1 + bt) * n).enumerate() {
        for k in 0..n {
            band[k] = b.y[k][l] as f32;
        }
    }
    let mut next_band = 0;
    let mut record = |b: &Block, next_band: &mut usize| {
        for (l, band) in bands.chunks_mut((1 + bt) * n).enumerate() {
            for k in 0..n {
                band[(1 + *next_band) * n + k] = b.y[k][l] as f32;
            }
        }
        *next_band += 1;
    };
    let mut step_index: u64 = 0;
    for seg in &job.grid.segments {
        let seg_first = step_index;
        let seg_end = step_index + seg.steps as u64;
        if seg.exact || job.schedule.jacobian_constant_on(seg.sched_seg) {
            let maps: Vec<StepMap> = lane_var
                .iter()
                .map(|&v| {
                    if seg.exact {
                        exact_step_map(&job.systems[v], job.schedule, seg)
                    } else {
                        rk4_step_map(&job.systems[v], job.schedule, seg)
                    }
                })
                .collect();
            let mut m = [[[0.0; LANES]; MAX_NODES]; MAX_NODES];
            let mut c0 = [[0.0; LANES]; MAX_NODES];
            let mut c1 = [[0.0; LANES]; MAX_NODES];
            for (l, map) in maps.iter().enumerate() {
                for k in 0..MAX_NODES {
                    c0[k][l] = map.c0[k];
                    c1[k][l] = map.c1[k];
                    for j in 0..MAX_NODES {
                        m[k][j][l] = map.m[k][j];
                    }
                }
            }
            // Run to each band sample inside the segment, then record it.
            while step_index < seg_end {
                let stop = match job.band_steps.get(next_band) {
                    Some(&s) if (s as u64) < seg_end => s as u64 + 1,
                    _ => seg_end,
                };
                let steps = stop - step_index;
                dispatch_affine_steps(
                    &mut b,
                    &m,
                    &c0,
                    &c1,
                    (step_index - seg_first) as f64,
                    step_index,
                    steps,
                    &limit_nodes,
                );
                step_index = stop;
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step_index {
                    record(&b, &mut next_band);
                }
            }
        } else {
            for i in 0..seg.steps {
                let t = seg.t0 + seg.h * i as f64;
                let idx = (step_index + 1) as f64;
                for (l, &v) in lane_var.iter().enumerate() {
                    let mut y = [0.0; MAX_NODES];
                    for k in 0..MAX_NODES {
                        y[k] = b.y[k][l];
                    }
                    rk4_step(&job.systems[v], job.schedule, seg.sched_seg, t, seg.h, &mut y);
                    for k in 0..MAX_NODES {
                        b.y[k][l] = y[k];
                        if y[k] > b.peak[k][l] {
                            b.peak[k][l] = y[k];
                            b.peak_step[k][l] = idx;
                        }
                    }
                    for &node in &limit_nodes {
                        if b.cross[node][l] == 0.0 && y[node] > b.limit[node][l] {
                            b.cross[node][l] = idx;
                        }
                    }
                }
                step_index += 1;
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step_index {
                    record(&b, &mut next_band);
                }
            }
        }
    }
    let time_of = |s: f64| if s <= 0.0 { 0.0 } else { times[s as usize - 1] };
    let mut out = Vec::with_capacity(nv);
    for (l, band) in bands.chunks((1 + bt) * n).enumerate().take(nv) {
        let mut peak = [0.0; MAX_NODES];
        let mut t_peak = [0.0; MAX_NODES];
        let mut last = [0.0; MAX_NODES];
        for k in 0..n {
            peak[k] = b.peak[k][l];
            t_peak[k] = time_of(b.peak_step[k][l]);
            last[k] = b.y[k][l];
        }
        let finite = last[..n].iter().chain(&peak[..n]).all(|v| v.is_finite());
        let cross = job
            .limits
            .iter()
            .map(|&(node, _)| match b.cross[node][l] {
                c if c < 0.0 => Some(0.0),
                0.0 => None,
                c => Some(time_of(c)),
            })
            .collect();
        out.push(if finite {
            VariantOutput { peak, t_peak, last, cross, bands: band.to_vec(), failure: None }
        } else {
            VariantOutput {
                peak: [f64::NAN; MAX_NODES],
                t_peak: [f64::NAN; MAX_NODES],
                last: [f64::NAN; MAX_NODES],
                cross: vec![None; job.limits.len()],
                bands: Vec::new(),
                failure: Some(format!("non-finite state by t = {} s", job.grid.t_end)),
            }
        });
    }
    out
}
