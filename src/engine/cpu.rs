//! The throughput CPU kernel.
//!
//! On a stretch of the grid where the Jacobian `A` is constant and the
//! constant term `b(t)` is affine in time ([`crate::model::Affine::step_map_on`]),
//! one classic RK4 step is exactly an affine map of the state, affine in
//! the step index too:
//!
//! ```text
//!     y_{n+1} = M y_n + c0 + n*c1,   M = R(hA) = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24
//! ```
//!
//! `M`, `c0`, `c1` are found per variant in f64 by applying the reference RK4
//! step to the unit vectors ([`crate::integrate::rk4_step_map`]), so no
//! equation is written here. Variants then advance in blocks of [`LANES`],
//! structure of arrays, on `N` nodes (the network's node count padded to
//! one of [`KERNEL_SIZES`]), with loops the compiler vectorises across
//! variants (AVX-512 or AVX2 where the CPU has them, chosen at run time).
//! Other stretches (ramps, the oil law) go through the vectorised RK4 of
//! [`crate::engine::ramp`].

#[cfg(target_arch = "x86_64")]
use super::ramp::reread;
use super::ramp::{AffineLanes, DenseLanes, LaneRhs, OilLanes, RunawayLanes, Simd, StageSignals};
pub use super::ramp::{Lanes, LANES};
use super::{Backend, BackendError, ChunkJob, StepClock, VariantOutput, NEVER};
use crate::integrate::{exact_map, rk4_step_map_at, MapSignals, StepMap};
use crate::model::Affine;
use rayon::prelude::*;

/// The node counts the kernels are compiled for; a network's is padded up
/// to the next (the padding nodes stay at zero and change no sum).
pub const KERNEL_SIZES: [usize; 5] = [4, 8, 16, 32, 64];

/// The kernel size of a network of `n` nodes.
pub fn kernel_size(n: usize) -> usize {
    KERNEL_SIZES.iter().copied().find(|&k| k >= n).unwrap_or(*KERNEL_SIZES.last().expect("sizes"))
}

/// A block's state and bookkeeping, structure of arrays, each lane array
/// on a cache line of its own (the kernels load and store whole lines).
#[derive(Clone)]
#[repr(C, align(64))]
struct Block<const N: usize> {
    y: [Lanes; N],
    peak: [Lanes; N],
    /// Step index (1-based, 0 = initial state) of the peak.
    peak_step: [Lanes; N],
    /// Each node's limit (+inf where it has none).
    limit: [Lanes; N],
    /// Step index of each node's first crossing ([`NEVER_F`] while none).
    cross: [Lanes; N],
}

impl<const N: usize> Block<N> {
    /// A block at 0 K with no peaks, no limits and no crossings yet.
    fn fresh() -> Block<N> {
        Block {
            y: [[0.0; LANES]; N],
            peak: [[0.0; LANES]; N],
            peak_step: [[0.0; LANES]; N],
            limit: [[f64::INFINITY; LANES]; N],
            cross: [[NEVER_F; LANES]; N],
        }
    }
}

/// A block's step maps on one stretch, structure of arrays, each lane
/// array on a cache line of its own.
///
/// The entries of `m` are row-major up to 16 nodes, each entry's lanes
/// side by side. From 32 nodes the interleaved lanes of `m` (64 KB at 32
/// nodes, 256 KB at 64) do not fit level 1, one lane's matrix does (8 and
/// 32 KB): there `m` holds each lane's matrix column by column
/// ([`Maps::BY_LANE`], [`Maps::by_lane`]), and the kernel takes one or two
/// variants at a time through a whole span, their rows across the vector
/// registers, from level 1 (the interleaved maps had been read from level
/// 2 every step; the ninth round's halves of four lanes fitted level 1 at
/// 32 nodes only, and kept four lanes to a register).
#[repr(C, align(64))]
struct Maps<const N: usize> {
    m: [[Lanes; N]; N],
    c0: [Lanes; N],
    c1: [Lanes; N],
}

/// The rows the wide AVX-512 kernel accumulates in registers together.
const WIDE_ROWS: usize = 16;

/// Bytes of a block's interleaved step matrix above which each lane's
/// matrix is stored apart ([`Maps::BY_LANE`]): level 1 holds 32 KB or
/// more on the CPUs the wide kernels run on (16 nodes, 16 KB interleaved,
/// ran at 0.7 - 0.9 of the interleaved kernel by lane).
const BY_LANE_ABOVE: usize = 32 << 10;

impl<const N: usize> Maps<N> {
    /// Whether `m` holds each lane's matrix column by column (see
    /// [`Maps`]): where the interleaved maps would not fit level 1 (32 and
    /// 64 nodes).
    const BY_LANE: bool = N * N * std::mem::size_of::<Lanes>() > BY_LANE_ABOVE;

    /// The lanes' matrices of by-lane maps (see [`Maps::BY_LANE`]):
    /// `[l][j][k]`, entry `(k, j)` of lane `l`.
    #[inline(always)]
    fn by_lane(&self) -> &[[[f64; N]; N]; LANES] {
        const { assert!(std::mem::size_of::<[[[f64; N]; N]; LANES]>() == std::mem::size_of::<[[Lanes; N]; N]>()) };
        // SAFETY: both types are arrays of the same number of f64 (checked
        // above), with no padding, and the target's alignment (8) is below
        // the source's; the borrow is of `self.m`.
        unsafe { &*(&self.m as *const [[Lanes; N]; N]).cast::<[[[f64; N]; N]; LANES]>() }
    }

    /// [`Maps::by_lane`], to write.
    #[inline(always)]
    fn by_lane_mut(&mut self) -> &mut [[[f64; N]; N]; LANES] {
        // SAFETY: as in `by_lane`, from a unique borrow of `self.m`.
        unsafe { &mut *(&mut self.m as *mut [[Lanes; N]; N]).cast::<[[[f64; N]; N]; LANES]>() }
    }

    /// Entry `(k, j)` of the step matrix in lane `l`, in any layout.
    #[inline(always)]
    fn lane(&self, k: usize, j: usize, l: usize) -> f64 {
        if Self::BY_LANE {
            self.by_lane()[l][j][k]
        } else {
            self.at(k, j)[l]
        }
    }

    /// [`Maps::lane`], to write.
    #[inline(always)]
    fn lane_mut(&mut self, k: usize, j: usize, l: usize) -> &mut f64 {
        if Self::BY_LANE {
            &mut self.by_lane_mut()[l][j][k]
        } else {
            &mut self.m[k][j][l]
        }
    }

    /// Entry `(k, j)` of the step matrix (interleaved maps only).
    #[inline(always)]
    fn at(&self, k: usize, j: usize) -> &Lanes {
        debug_assert!(!Self::BY_LANE);
        &self.m[k][j]
    }

    /// `k` zeroed maps in one allocation.
    fn zeroed_many(k: usize) -> Box<[Maps<N>]> {
        if k == 0 {
            return Box::new([]);
        }
        let layout = std::alloc::Layout::array::<Maps<N>>(k).expect("a few maps fit the address space");
        // SAFETY: as in `zeroed`: a non-zero-sized layout of `k` maps, all
        // of whose bits may be zero, owned by the box with the same layout.
        unsafe {
            let p = std::alloc::alloc_zeroed(layout) as *mut Maps<N>;
            if p.is_null() {
                std::alloc::handle_alloc_error(layout);
            }
            Box::from_raw(std::ptr::slice_from_raw_parts_mut(p, k))
        }
    }

    /// Whether `c0` alone is every step's constant term: `c1` zero in
    /// every lane (a stretch whose signals hold still) and no `c0` a
    /// negative zero, so that `fma(n, c1, c0)` is `c0` for every step
    /// index `n`.
    fn constant_in_time(&self) -> bool {
        self.c1.iter().flatten().all(|&x| x == 0.0)
            && self.c0.iter().flatten().all(|&x| x.to_bits() != (-0.0f64).to_bits())
    }

    /// Zeroed maps on the heap (64 nodes: 270 KB, too large for a stack).
    fn zeroed() -> Box<Maps<N>> {
        let layout = std::alloc::Layout::new::<Maps<N>>();
        // SAFETY: the layout is non-zero-sized, every field is f64 arrays
        // (all-zero bits are 0.0), and the box takes ownership of the
        // allocation made with the same layout.
        unsafe {
            let p = std::alloc::alloc_zeroed(layout) as *mut Maps<N>;
            if p.is_null() {
                std::alloc::handle_alloc_error(layout);
            }
            Box::from_raw(p)
        }
    }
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
fn track_lanes<const N: usize>(b: &mut Block<N>, idx: f64, any_limit: bool) {
    // Over the flattened rows (unit stride, so the loops vectorise along
    // the lanes; the padding rows too).
    let (y, peak, step) = (b.y.as_flattened(), b.peak.as_flattened_mut(), b.peak_step.as_flattened_mut());
    track_values(y, peak, step, b.limit.as_flattened(), b.cross.as_flattened_mut(), idx, any_limit);
}

/// Peaks, their steps and first crossings of the values `y` after the step
/// with index `idx`, element by element against `peak`, `step`, `limit`
/// and `cross` (the block's lanes flattened, or one variant's rows): `&`
/// rather than `&&`, so that the loops vectorise (a branch per element
/// does not).
#[inline(always)]
fn track_values(
    y: &[f64],
    peak: &mut [f64],
    step: &mut [f64],
    limit: &[f64],
    cross: &mut [f64],
    idx: f64,
    any_limit: bool,
) {
    for ((yi, pi), si) in y.iter().zip(peak.iter_mut()).zip(step.iter_mut()) {
        let up = *yi > *pi;
        *pi = if up { *yi } else { *pi };
        *si = if up { idx } else { *si };
    }
    if any_limit {
        for ((yi, li), ci) in y.iter().zip(limit).zip(cross.iter_mut()) {
            let hit = (*ci == NEVER_F) & (*yi > *li);
            *ci = if hit { idx } else { *ci };
        }
    }
}

/// The portable inner loop (AVX2 and baseline; the AVX-512 kernel below
/// does the same arithmetic with intrinsics): `steps` steps of the block's
/// affine maps, with the step indices `first + 1 ..= first + steps`.
#[inline(always)]
fn affine_steps<const N: usize>(b: &mut Block<N>, maps: &Maps<N>, span: &Span) {
    let any_limit = !span.limit_nodes.is_empty();
    for s in 0..span.steps {
        let nl = span.n_local0 + s as f64;
        let idx = (span.first + s + 1) as f64;
        // Fused multiply-adds: one rounding each, the same bits on every
        // instruction set (f64::mul_add is exact in software too).
        let mut acc = [[0.0; LANES]; N];
        for k in 0..N {
            for l in 0..LANES {
                acc[k][l] = nl.mul_add(maps.c1[k][l], maps.c0[k][l]);
            }
        }
        for j in 0..N {
            for k in 0..N {
                for l in 0..LANES {
                    acc[k][l] = maps.lane(k, j, l).mul_add(b.y[j][l], acc[k][l]);
                }
            }
        }
        b.y = acc;
        track_lanes(b, idx, any_limit);
    }
}

/// The AVX-512 kernel for up to 8 nodes, written with intrinsics so that
/// the state, the peaks and their steps stay in the 32 vector registers:
/// per step `N^2 + N` fused multiply-adds, `N` compares and `2 N` blends
/// for 8 variants, and one masked compare per limit node while some lane
/// has not crossed it (the crossing state is a mask in a general register:
/// it had cost two loads, two compares, a blend and a store per limit node
/// and step). The arithmetic is the portable kernel's (the same fused
/// operations in the same order), so the bits are the same. Without `C1`
/// the maps are [`Maps::constant_in_time`] and the constant term is `c0`,
/// which `fma(n, c1, c0)` gives exactly (8 of the 80 map loads of a step
/// fewer).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn affine_steps_avx512<const N: usize, const C1: bool>(b: &mut Block<N>, maps: &Maps<N>, span: &Span) {
    use std::arch::x86_64::*;
    let mut has_limit = [false; N];
    for &k in span.limit_nodes {
        has_limit[k] = true;
    }
    // SAFETY: every pointer below is to an array of 8 f64 (one register).
    unsafe {
        let ld = |p: &Lanes| _mm512_loadu_pd(p.as_ptr());
        let mut y = [_mm512_setzero_pd(); N];
        let mut peak = [_mm512_setzero_pd(); N];
        let mut pstep = [_mm512_setzero_pd(); N];
        // Per node, the lanes that have a limit there and have not crossed
        // it yet (a mask, none where the node has no limit): only those
        // are compared, and the crossing is stored where one is found, so
        // the step keeps no crossing state in vector registers.
        let mut pending = [0u8; N];
        for k in 0..N {
            y[k] = ld(&b.y[k]);
            peak[k] = ld(&b.peak[k]);
            pstep[k] = ld(&b.peak_step[k]);
            if has_limit[k] {
                pending[k] = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(ld(&b.cross[k]), _mm512_set1_pd(NEVER_F));
            }
        }
        for s in 0..span.steps {
            let maps = reread(maps);
            let nl = _mm512_set1_pd(span.n_local0 + s as f64);
            let idx = _mm512_set1_pd((span.first + s + 1) as f64);
            let mut acc = [_mm512_setzero_pd(); N];
            for k in 0..N {
                acc[k] = if C1 { _mm512_fmadd_pd(nl, ld(&maps.c1[k]), ld(&maps.c0[k])) } else { ld(&maps.c0[k]) };
            }
            for j in 0..N {
                for k in 0..N {
                    acc[k] = _mm512_fmadd_pd(ld(maps.at(k, j)), y[j], acc[k]);
                }
            }
            y = acc;
            for k in 0..N {
                let up = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(y[k], peak[k]);
                peak[k] = _mm512_mask_blend_pd(up, peak[k], y[k]);
                pstep[k] = _mm512_mask_blend_pd(up, pstep[k], idx);
            }
            for k in 0..N {
                // A constant k keeps y[k] in its register.
                if pending[k] != 0 {
                    let hit = _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(pending[k], y[k], ld(&b.limit[k]));
                    if hit != 0 {
                        _mm512_mask_storeu_pd(b.cross[k].as_mut_ptr(), hit, idx);
                        pending[k] &= !hit;
                    }
                }
            }
        }
        for k in 0..N {
            _mm512_storeu_pd(b.y[k].as_mut_ptr(), y[k]);
            _mm512_storeu_pd(b.peak[k].as_mut_ptr(), peak[k]);
            _mm512_storeu_pd(b.peak_step[k].as_mut_ptr(), pstep[k]);
        }
    }
}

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

/// Which kernels a [`CpuBackend`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Isa {
    /// The best this CPU has (AVX-512, else AVX2, else the baseline).
    #[default]
    Native,
    /// The AVX2 kernels even where the CPU has AVX-512 (tests compare them
    /// bit for bit with the others).
    Avx2,
    /// The portable kernels compiled for the baseline (tests compare them
    /// bit for bit with the native ones).
    Portable,
}

impl Isa {
    #[cfg(target_arch = "x86_64")]
    fn avx512(self) -> bool {
        self == Isa::Native && std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma")
    }

    #[cfg(target_arch = "x86_64")]
    fn avx2(self) -> bool {
        self != Isa::Portable && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    /// The intrinsics of the ramp kernel's stage values.
    fn simd(self) -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx512() {
                return Simd::Avx512;
            }
            if self.avx2() {
                return Simd::Avx2;
            }
        }
        Simd::Portable
    }
}

/// The AVX-512 kernel for 16 to 64 nodes: the state, peaks and steps do
/// not fit in the registers, so they stay in the block; the new state is
/// accumulated sixteen rows at a time in registers (one load of `y_j` per
/// column and row chunk, the map entries as memory operands). The same
/// fused operations in the same order as the portable kernel, over the
/// network's `n` columns (a padding column would add `0 * 0`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn affine_steps_wide512<const N: usize>(b: &mut Block<N>, maps: &Maps<N>, span: &Span, n: usize) {
    use std::arch::x86_64::*;
    const R: usize = WIDE_ROWS;
    debug_assert!(N.is_multiple_of(R) && n <= N && !Maps::<N>::BY_LANE);
    let any_limit = !span.limit_nodes.is_empty();
    let rows = n.div_ceil(R) * R;
    // SAFETY: every pointer below is to an array of 8 f64 (one register).
    unsafe {
        let ld = |p: &Lanes| _mm512_loadu_pd(p.as_ptr());
        let mut next = [[0.0; LANES]; N];
        for s in 0..span.steps {
            let maps = reread(maps);
            let nl = _mm512_set1_pd(span.n_local0 + s as f64);
            let idx = _mm512_set1_pd((span.first + s + 1) as f64);
            for k0 in (0..rows).step_by(R) {
                let mut acc = [_mm512_setzero_pd(); R];
                for r in 0..R {
                    acc[r] = _mm512_fmadd_pd(nl, ld(&maps.c1[k0 + r]), ld(&maps.c0[k0 + r]));
                }
                for j in 0..n {
                    let yj = ld(&b.y[j]);
                    for r in 0..R {
                        acc[r] = _mm512_fmadd_pd(ld(&maps.m[k0 + r][j]), yj, acc[r]);
                    }
                }
                for r in 0..R {
                    _mm512_storeu_pd(next[k0 + r].as_mut_ptr(), acc[r]);
                }
            }
            for k in 0..n {
                let y = ld(&next[k]);
                _mm512_storeu_pd(b.y[k].as_mut_ptr(), y);
                let peak = ld(&b.peak[k]);
                let up = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(y, peak);
                _mm512_storeu_pd(b.peak[k].as_mut_ptr(), _mm512_mask_blend_pd(up, peak, y));
                let ps = ld(&b.peak_step[k]);
                _mm512_storeu_pd(b.peak_step[k].as_mut_ptr(), _mm512_mask_blend_pd(up, ps, idx));
            }
            if any_limit {
                for &k in span.limit_nodes {
                    let y = ld(&b.y[k]);
                    let cv = ld(&b.cross[k]);
                    let hit = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(y, ld(&b.limit[k]))
                        & _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(cv, _mm512_set1_pd(NEVER_F));
                    _mm512_storeu_pd(b.cross[k].as_mut_ptr(), _mm512_mask_blend_pd(hit, cv, idx));
                }
            }
        }
    }
}

/// `v`, through a barrier the compiler cannot see through: a blend of a
/// loaded line stored back to the same line is otherwise turned into a
/// masked store (`vmaskmovpd`), which on AMD's Zen cores costs a dozen
/// cycles or more where a blend and a store cost one or two (the masked
/// stores of the peaks were 40 % of the AVX2 kernel on a Zen 1 core).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
fn opaque(v: std::arch::x86_64::__m256d) -> std::arch::x86_64::__m256d {
    let mut v = v;
    // SAFETY: an empty asm block that passes the register through; it
    // reads and writes no memory.
    unsafe {
        std::arch::asm!("/* {0} */", inout(ymm_reg) v, options(pure, nomem, nostack, preserves_flags));
    }
    v
}

/// Row `k`'s peak and its step index in lanes `h .. h + 4` after a step
/// to `y` with index `at` (AVX2: the blends stored through [`opaque`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
fn peak_half<const N: usize>(
    b: &mut Block<N>,
    k: usize,
    h: usize,
    y: std::arch::x86_64::__m256d,
    at: std::arch::x86_64::__m256d,
) {
    use std::arch::x86_64::*;
    let (peak, step) = (&mut b.peak[k][h..h + 4], &mut b.peak_step[k][h..h + 4]);
    // SAFETY: each pointer is to the 4 f64 of a slice of 4.
    unsafe {
        let p = _mm256_loadu_pd(peak.as_ptr());
        let up = _mm256_cmp_pd::<_CMP_GT_OQ>(y, p);
        // Where no lane rose the blends would store the lines unchanged:
        // skipped, the kernel is bound by its loads and stores.
        if _mm256_movemask_pd(up) != 0 {
            _mm256_storeu_pd(peak.as_mut_ptr(), opaque(_mm256_blendv_pd(p, y, up)));
            let ps = _mm256_loadu_pd(step.as_ptr());
            _mm256_storeu_pd(step.as_mut_ptr(), opaque(_mm256_blendv_pd(ps, at, up)));
        }
    }
}

/// Row `k`'s first crossing in lanes `h .. h + 4` after a step to `y` with
/// index `at`: set where none was and `y` is above the limit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
fn cross_half<const N: usize>(
    b: &mut Block<N>,
    k: usize,
    h: usize,
    y: std::arch::x86_64::__m256d,
    at: std::arch::x86_64::__m256d,
) {
    use std::arch::x86_64::*;
    let (limit, cross) = (&b.limit[k][h..h + 4], &mut b.cross[k][h..h + 4]);
    // SAFETY: each pointer is to the 4 f64 of a slice of 4.
    unsafe {
        let cv = _mm256_loadu_pd(cross.as_ptr());
        let hit = _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_EQ_OQ>(cv, _mm256_set1_pd(NEVER_F)),
            _mm256_cmp_pd::<_CMP_GT_OQ>(y, _mm256_loadu_pd(limit.as_ptr())),
        );
        _mm256_storeu_pd(cross.as_mut_ptr(), opaque(_mm256_blendv_pd(cv, at, hit)));
    }
}

/// The AVX2 kernel for up to 8 nodes, with intrinsics: a block is two
/// halves of four lanes (one 256-bit register), stepped one after the
/// other through the whole span. Sixteen registers do not hold a half's
/// state, new state and peaks, so the state and the peaks live in the
/// block (an aligned line each, loaded and stored once a step) and only
/// the new state is accumulated in registers, the map entries as memory
/// operands. The portable form compiled for AVX2 had kept all 640 map
/// entries of the step loop in a spilled, misaligned stack frame (69 % of
/// the main job on a Zen 1 core). The crossing state is a 4-bit mask per
/// limit node, as in the AVX-512 kernel. The same fused operations in the
/// same order as the portable kernel, so the same bits; without `C1` the
/// maps are [`Maps::constant_in_time`], and their constant term is `c0`,
/// which `fma(n, c1, c0)` gives exactly (8 of the 80 map loads of a
/// half-step fewer).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn affine_steps_avx2<const N: usize, const C1: bool>(b: &mut Block<N>, maps: &Maps<N>, span: &Span) {
    use std::arch::x86_64::*;
    const H: usize = 4;
    let mut has_limit = [false; N];
    for &k in span.limit_nodes {
        has_limit[k] = true;
    }
    for h in (0..LANES).step_by(H) {
        // SAFETY: `h + 4 <= 8`, so every pointer below is to 4 f64 inside
        // an array of 8.
        unsafe {
            let ld = |p: &Lanes| _mm256_loadu_pd(p.as_ptr().add(h));
            let st = |p: &mut Lanes, v: __m256d| _mm256_storeu_pd(p.as_mut_ptr().add(h), v);
            let mut pending = [0i32; N];
            for k in 0..N {
                if has_limit[k] {
                    let never = _mm256_cmp_pd::<_CMP_EQ_OQ>(ld(&b.cross[k]), _mm256_set1_pd(NEVER_F));
                    pending[k] = _mm256_movemask_pd(never);
                }
            }
            for s in 0..span.steps {
                let maps = reread(maps);
                let nl = _mm256_set1_pd(span.n_local0 + s as f64);
                let at = (span.first + s + 1) as f64;
                let idx = _mm256_set1_pd(at);
                let mut acc = [_mm256_setzero_pd(); N];
                for k in 0..N {
                    acc[k] = if C1 { _mm256_fmadd_pd(nl, ld(&maps.c1[k]), ld(&maps.c0[k])) } else { ld(&maps.c0[k]) };
                }
                for j in 0..N {
                    let yj = ld(&b.y[j]);
                    for k in 0..N {
                        acc[k] = _mm256_fmadd_pd(ld(maps.at(k, j)), yj, acc[k]);
                    }
                }
                for k in 0..N {
                    st(&mut b.y[k], acc[k]);
                    peak_half(b, k, h, acc[k], idx);
                }
                for k in 0..N {
                    if pending[k] != 0 {
                        let over = _mm256_cmp_pd::<_CMP_GT_OQ>(acc[k], ld(&b.limit[k]));
                        let hit = _mm256_movemask_pd(over) & pending[k];
                        if hit != 0 {
                            for l in 0..H {
                                if hit >> l & 1 != 0 {
                                    b.cross[k][h + l] = at;
                                }
                            }
                            pending[k] &= !hit;
                        }
                    }
                }
            }
        }
    }
}

/// The AVX2 kernel for 16 nodes (interleaved maps) on each half of the
/// block in turn (four lanes, one 256-bit register), eight rows at a time
/// (sixteen registers): as [`affine_steps_wide512`], each half through
/// the whole span. The same fused operations in the same order as the
/// portable kernel, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn affine_steps_wide_avx2<const N: usize>(b: &mut Block<N>, maps: &Maps<N>, span: &Span, n: usize) {
    use std::arch::x86_64::*;
    const R: usize = 8;
    const H: usize = 4;
    debug_assert!(N.is_multiple_of(R) && n <= N && !Maps::<N>::BY_LANE);
    let rows = n.div_ceil(R) * R;
    for h in (0..LANES).step_by(H) {
        // SAFETY: `h + 4 <= 8`, so every pointer below is to 4 f64 inside
        // an array of 8.
        unsafe {
            let ld = |p: &Lanes| _mm256_loadu_pd(p.as_ptr().add(h));
            let st = |p: &mut Lanes, v: __m256d| _mm256_storeu_pd(p.as_mut_ptr().add(h), v);
            let mut next = [[0.0; LANES]; N];
            for s in 0..span.steps {
                let maps = reread(maps);
                let nl = _mm256_set1_pd(span.n_local0 + s as f64);
                let idx = _mm256_set1_pd((span.first + s + 1) as f64);
                for k0 in (0..rows).step_by(R) {
                    let mut acc = [_mm256_setzero_pd(); R];
                    for r in 0..R {
                        acc[r] = _mm256_fmadd_pd(nl, ld(&maps.c1[k0 + r]), ld(&maps.c0[k0 + r]));
                    }
                    for j in 0..n {
                        let yj = ld(&b.y[j]);
                        for r in 0..R {
                            acc[r] = _mm256_fmadd_pd(ld(maps.at(k0 + r, j)), yj, acc[r]);
                        }
                    }
                    for r in 0..R {
                        st(&mut next[k0 + r], acc[r]);
                    }
                }
                for k in 0..n {
                    let y = ld(&next[k]);
                    st(&mut b.y[k], y);
                    peak_half(b, k, h, y, idx);
                }
                for &k in span.limit_nodes {
                    cross_half(b, k, h, ld(&b.y[k]), idx);
                }
            }
        }
    }
}

/// One value per node, on lines of their own (a lane of a [`Block`]'s
/// arrays, gathered for [`affine_steps_by_lane`]).
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Nodes<const N: usize>([f64; N]);

/// The kernel for by-lane maps ([`Maps::BY_LANE`]): `Q` variants of the
/// block at a time through the whole span, so that their matrices (32 KB
/// each at 64 nodes) stay in level 1 from step to step, the rows across
/// the vector registers, `P` of them at a time (each column's `P` entries
/// a few loads, its state value one broadcast; `Q` variants' rows side by
/// side keep as many chains of fused multiply-adds in flight as the
/// registers hold). Per row the same fused operations in the same order
/// as the portable kernel (the constant term, then the network's `n`
/// columns in order; a padding column would add `0 * 0`), so the same
/// bits; the peaks and crossings are the portable kernel's comparisons,
/// over the variant's rows (a node without a limit has an infinite one,
/// which no state crosses).
#[inline(always)]
fn affine_steps_by_lane<const N: usize, const P: usize, const Q: usize>(
    b: &mut Block<N>,
    maps: &Maps<N>,
    span: &Span,
    n: usize,
) {
    debug_assert!(Maps::<N>::BY_LANE && N.is_multiple_of(P) && LANES.is_multiple_of(Q) && n <= N);
    let any_limit = !span.limit_nodes.is_empty();
    for l0 in (0..LANES).step_by(Q) {
        let ml: [&[[f64; N]; N]; Q] = std::array::from_fn(|q| &maps.by_lane()[l0 + q]);
        let gather =
            |x: &[Lanes; N]| -> [Nodes<N>; Q] { std::array::from_fn(|q| Nodes(std::array::from_fn(|k| x[k][l0 + q]))) };
        let (c0, c1, limit) = (gather(&maps.c0), gather(&maps.c1), gather(&b.limit));
        let (mut y, mut peak, mut at, mut cross) =
            (gather(&b.y), gather(&b.peak), gather(&b.peak_step), gather(&b.cross));
        let mut next = [Nodes::<N>([0.0; N]); Q];
        for s in 0..span.steps {
            let nl = span.n_local0 + s as f64;
            let idx = (span.first + s + 1) as f64;
            let ml = reread(&ml);
            for pi in 0..N / P {
                let mut acc: [[f64; P]; Q] = std::array::from_fn(|q| {
                    let (c0, c1) = (&c0[q].0.as_chunks::<P>().0[pi], &c1[q].0.as_chunks::<P>().0[pi]);
                    std::array::from_fn(|r| nl.mul_add(c1[r], c0[r]))
                });
                for j in 0..n {
                    for q in 0..Q {
                        let yj = y[q].0[j];
                        let col = &ml[q][j].as_chunks::<P>().0[pi];
                        for r in 0..P {
                            acc[q][r] = col[r].mul_add(yj, acc[q][r]);
                        }
                    }
                }
                for q in 0..Q {
                    next[q].0.as_chunks_mut::<P>().0[pi] = acc[q];
                }
            }
            y = next;
            for q in 0..Q {
                track_values(&y[q].0, &mut peak[q].0, &mut at[q].0, &limit[q].0, &mut cross[q].0, idx, any_limit);
            }
        }
        for q in 0..Q {
            for k in 0..N {
                let l = l0 + q;
                (b.y[k][l], b.peak[k][l], b.peak_step[k][l], b.cross[k][l]) =
                    (y[q].0[k], peak[q].0[k], at[q].0[k], cross[q].0[k]);
            }
        }
    }
}

/// [`affine_steps_by_lane`] with AVX-512: eight registers of rows (32
/// nodes: two variants at a time, 64: one; sixteen registers, two
/// variants of 64 nodes, spilled and ran at half the rate).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn affine_steps_by_lane512<const N: usize>(b: &mut Block<N>, maps: &Maps<N>, span: &Span, n: usize) {
    match N {
        32 => affine_steps_by_lane::<N, 32, 2>(b, maps, span, n),
        _ => affine_steps_by_lane::<N, 64, 1>(b, maps, span, n),
    }
}

/// [`affine_steps_by_lane`] with AVX2: eight of the sixteen registers of
/// rows, 32 rows a pass, one variant at a time.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn affine_steps_by_lane_avx2<const N: usize>(b: &mut Block<N>, maps: &Maps<N>, span: &Span, n: usize) {
    affine_steps_by_lane::<N, 32, 1>(b, maps, span, n)
}

/// The kernel for `maps` on this CPU over `span`; `still` is
/// [`Maps::constant_in_time`] of `maps` (found once per stretch by the
/// caller, not once per span between band samples).
fn dispatch_affine_steps<const N: usize>(
    isa: Isa,
    b: &mut Block<N>,
    maps: &Maps<N>,
    still: bool,
    span: &Span,
    n: usize,
) {
    debug_assert_eq!(still, maps.constant_in_time());
    #[cfg(target_arch = "x86_64")]
    {
        if isa.avx512() {
            // SAFETY: the CPU supports AVX-512F and FMA (checked by `avx512`).
            unsafe {
                if Maps::<N>::BY_LANE {
                    affine_steps_by_lane512(b, maps, span, n)
                } else if N <= 8 && still {
                    affine_steps_avx512::<N, false>(b, maps, span)
                } else if N <= 8 {
                    affine_steps_avx512::<N, true>(b, maps, span)
                } else {
                    affine_steps_wide512(b, maps, span, n)
                }
            };
            return;
        }
        if isa.avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (checked by `avx2`).
            unsafe {
                if Maps::<N>::BY_LANE {
                    affine_steps_by_lane_avx2(b, maps, span, n)
                } else if N <= 8 && still {
                    affine_steps_avx2::<N, false>(b, maps, span)
                } else if N <= 8 {
                    affine_steps_avx2::<N, true>(b, maps, span)
                } else {
                    affine_steps_wide_avx2(b, maps, span, n)
                }
            };
            return;
        }
    }
    if Maps::<N>::BY_LANE {
        // By lane on every CPU: strided across the lanes' matrices, the
        // portable loop would read a page a lane (a test holds the two to
        // the same bits).
        return affine_steps_by_lane::<N, 32, 1>(b, maps, span, n);
    }
    let _ = (isa, n);
    affine_steps(b, maps, span)
}

/// The rayon CPU backend: blocks of [`LANES`] variants through the
/// vectorised affine-step kernel where the Jacobian is constant, the
/// vectorised RK4 where the schedule ramps or the oil follows a law.
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend {
    pub isa: Isa,
}

impl CpuBackend {
    /// The backend on the portable kernels (same bits, baseline speed).
    pub fn portable() -> CpuBackend {
        CpuBackend { isa: Isa::Portable }
    }

    /// The AVX2 kernels where the CPU has them (else the portable ones).
    pub fn avx2() -> CpuBackend {
        CpuBackend { isa: Isa::Avx2 }
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        let level = match self.isa {
            Isa::Portable => "portable",
            // (Where the CPU has no AVX2, `Isa::Avx2` runs the portable kernels.)
            Isa::Avx2 if simd_level() == "baseline" => "portable",
            Isa::Avx2 => "avx2",
            Isa::Native => simd_level(),
        };
        format!("rayon, {} threads, {level}", rayon::current_num_threads())
    }

    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError> {
        let idx: Vec<usize> = (0..job.systems.len()).collect();
        let clock = StepClock::new(job);
        let ramps = Ramps::new(job);
        let isa = self.isa;
        let blocks: Vec<Vec<VariantOutput>> =
            idx.par_chunks(LANES).map(|vars| run_block_isa(isa, job, vars, &clock, &ramps)).collect();
        Ok(blocks.into_iter().flatten().collect())
    }
}

/// One RK4 step of the block on a ramp and its tracking: the portable form,
/// compiled for AVX-512 and AVX2 too by [`dispatch_ramp_step`] (separate
/// multiplies and adds, so every instruction set gives the same bits).
#[inline(always)]
fn ramp_step<const N: usize>(b: &mut Block<N>, rhs: &mut impl LaneRhs<N>, s: &RampStep) {
    rhs.step(s.i, s.h, &mut b.y);
    #[cfg(target_arch = "x86_64")]
    if s.avx2_tracking {
        // SAFETY: set only where the CPU has AVX2 (`general_steps`).
        unsafe { track_avx2(b, s.idx, s.any_limit) };
        return;
    }
    track_lanes(b, s.idx, s.any_limit);
}

/// Step `i` of a stretch, by `h`; `idx` is its global step index.
struct RampStep {
    i: usize,
    h: f64,
    idx: f64,
    any_limit: bool,
    /// Track the peaks with [`track_avx2`] (the AVX2 kernels only).
    avx2_tracking: bool,
}

/// [`track_lanes`] with AVX2 intrinsics, the blends stored through
/// [`opaque`]: compiled for AVX2, the portable form had turned each of
/// them into a masked store, 32 a step on 8 nodes (see [`opaque`]). The
/// same comparisons and selections, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn track_avx2<const N: usize>(b: &mut Block<N>, idx: f64, any_limit: bool) {
    use std::arch::x86_64::*;
    let at = _mm256_set1_pd(idx);
    for k in 0..N {
        for h in (0..LANES).step_by(4) {
            // SAFETY: `h + 4 <= 8`: 4 f64 inside an array of 8.
            let y = unsafe { _mm256_loadu_pd(b.y[k].as_ptr().add(h)) };
            peak_half(b, k, h, y, at);
            if any_limit {
                cross_half(b, k, h, y, at);
            }
        }
    }
}

/// Call the `#[inline(always)]` portable function `$f` with `$args` (of
/// types `$ty`, generics `$g`), compiled for the widest vectors `$isa` has:
/// AVX-512F, AVX2 with FMA, or the x86-64 baseline. Every form does the same
/// operations (separate multiplies and adds where they are written so),
/// so every instruction set gives the same bits. Returns from the caller.
macro_rules! on_widest_isa {
    ($isa:expr, [$($g:tt)*], $f:ident($($a:ident: $ty:ty),*) -> $ret:ty) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f")]
            unsafe fn avx512<$($g)*>($($a: $ty),*) -> $ret {
                $f($($a),*)
            }
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2<$($g)*>($($a: $ty),*) -> $ret {
                $f($($a),*)
            }
            if $isa.avx512() {
                // SAFETY: the CPU supports AVX-512F (checked by `avx512`).
                return unsafe { avx512($($a),*) };
            }
            if $isa.avx2() {
                // SAFETY: the CPU supports AVX2 and FMA (checked by `avx2`).
                return unsafe { avx2($($a),*) };
            }
        }
        let _ = $isa;
        $f($($a),*)
    }};
}

fn dispatch_ramp_step<const N: usize>(isa: Isa, b: &mut Block<N>, rhs: &mut impl LaneRhs<N>, s: &RampStep) {
    on_widest_isa!(isa, [const N: usize], ramp_step(b: &mut Block<N>, rhs: &mut impl LaneRhs<N>, s: &RampStep) -> ())
}

/// The runaway check after a step with the oil law: the group factors at
/// the state `y` (kept for the next step's first stage) and each lane's
/// first flow that has run away at the step's end signals `s`, compiled
/// for the widest vectors the CPU has, like the step itself (the law's
/// evaluation had run on the baseline's two lanes here: 19 % of the fluid
/// study). The same operations on every instruction set, so the same bits.
fn runaway_hits<const N: usize>(
    isa: Isa,
    rhs: &mut OilLanes,
    run: &RunawayLanes,
    y: &[Lanes; N],
    s: &[f64],
) -> [Option<usize>; LANES] {
    #[inline(always)]
    fn hits<const N: usize>(
        rhs: &mut OilLanes,
        run: &RunawayLanes,
        y: &[Lanes; N],
        s: &[f64],
    ) -> [Option<usize>; LANES] {
        let f = rhs.factors_kept(y);
        run.check(s, f)
    }
    on_widest_isa!(
        isa,
        [const N: usize],
        hits(rhs: &mut OilLanes, run: &RunawayLanes, y: &[Lanes; N], s: &[f64]) -> [Option<usize>; LANES]
    )
}

/// What every block of a job shares about its grid's stretches, computed
/// once: the stage signals of each stretch the general kernel steps, and
/// for each stretch with RK4 step maps the signals its maps need
/// ([`MapSignals`]), one entry per distinct set: a stretch whose signals
/// and step are an earlier one's to the bit (the mission back at the same
/// operating point) has the same maps for every variant.
pub struct Ramps<'a> {
    general: Vec<Option<StageSignals<'a>>>,
    /// Per stretch, its entry in `map_signals`: `Some` exactly for the
    /// stretches a block steps by RK4 step maps.
    map_slot: Vec<Option<usize>>,
    map_signals: Vec<MapSignals>,
}

impl<'a> Ramps<'a> {
    pub fn new(job: &ChunkJob<'a>) -> Ramps<'a> {
        let first = job.systems.first();
        let (mut general, mut map_slot, mut map_signals) = (Vec::new(), Vec::new(), Vec::<MapSignals>::new());
        for seg in &job.grid.segments {
            let on = first.is_some_and(|a| a.step_map_on(job.schedule, seg.sched_seg));
            let affine = first.is_some_and(|a| a.is_affine());
            general.push((first.is_some() && !seg.exact && !on).then(|| StageSignals::new(job.schedule, seg)));
            map_slot.push((affine && on && !seg.exact).then(|| {
                let at = MapSignals::new(job.schedule, seg);
                map_signals.iter().position(|b| at.same_as(b)).unwrap_or_else(|| {
                    map_signals.push(at);
                    map_signals.len() - 1
                })
            }));
        }
        Ramps { general, map_slot, map_signals }
    }

    fn of(&self, segment: usize) -> Option<&StageSignals<'a>> {
        self.general.get(segment).and_then(|s| s.as_ref())
    }
}

/// Integrate up to [`LANES`] variants of `job` (indices `vars`) on the
/// native kernels, returning their outputs in order.
pub fn run_block(job: &ChunkJob, vars: &[usize], clock: &StepClock, ramps: &Ramps) -> Vec<VariantOutput> {
    run_block_isa(Isa::Native, job, vars, clock, ramps)
}

fn run_block_isa(isa: Isa, job: &ChunkJob, vars: &[usize], clock: &StepClock, ramps: &Ramps) -> Vec<VariantOutput> {
    match kernel_size(job.nodes()) {
        4 => run_block_n::<4>(isa, job, vars, clock, ramps),
        8 => run_block_n::<8>(isa, job, vars, clock, ramps),
        16 => run_block_n::<16>(isa, job, vars, clock, ramps),
        32 => run_block_n::<32>(isa, job, vars, clock, ramps),
        _ => run_block_n::<64>(isa, job, vars, clock, ramps),
    }
}

/// [`run_block`] on the kernels of `N` nodes.
/// Long: the AVX-512 RK4 kernel's hot loop, kept whole so that its loads and the lanes' state are placed by one
/// function's register allocation (docs/PERFORMANCE.md on what a spilled frame cost); a split is to be measured
/// with `bench` first.
fn run_block_n<const N: usize>(
    isa: Isa,
    job: &ChunkJob,
    vars: &[usize],
    clock: &StepClock,
    ramps: &Ramps,
) -> Vec<VariantOutput> {
    let nv = vars.len();
    debug_assert!((1..=LANES).contains(&nv));
    // The block's step maps, one per distinct stretch, in one allocation
    // made first and freed last: the same size every block, so the
    // allocator hands the same memory back (five boxes a block, freed
    // between the outputs' small allocations, had raised the resident
    // memory of 1e6 variants from 0.76 to 1.14 GB).
    let mut maps = Maps::<N>::zeroed_many(ramps.map_signals.len());
    let mut built = vec![false; ramps.map_signals.len()];
    // Pad the block with its last variant; the padding is discarded.
    let lane_var: [usize; LANES] = std::array::from_fn(|l| vars[l.min(nv - 1)]);
    let n = job.nodes();
    debug_assert!(n <= N);
    let limit_nodes: Vec<usize> = job.limits.iter().map(|l| l.0).collect();
    debug_assert!(limit_nodes.iter().enumerate().all(|(i, k)| !limit_nodes[..i].contains(k)), "one limit per node");
    let any_limit = !limit_nodes.is_empty();
    let mut b = Block::<N>::fresh();
    for (l, &v) in lane_var.iter().enumerate() {
        let y0 = job.initial(v);
        for k in 0..n {
            b.y[k][l] = y0[k];
            b.peak[k][l] = y0[k];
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
    let mut record = |b: &Block<N>, next_band: &mut usize, bad_at: &mut [u64; LANES], step: u64| {
        for (l, band) in bands.chunks_mut((1 + bt) * n).enumerate() {
            for k in 0..n {
                band[(1 + *next_band) * n + k] = b.y[k][l] as f32;
            }
        }
        check_finite(b, n, step, bad_at);
        *next_band += 1;
    };
    let systems: [&Affine; LANES] = std::array::from_fn(|l| &job.systems[lane_var[l]]);
    // Where the oil follows a law: every stretch through the general
    // kernel, and the step index and flow at which each lane ran away.
    let oil = !systems[0].is_affine();
    let runaways = oil.then(|| RunawayLanes::new(&systems));
    let mut runaway_at = [(0u64, 0usize); LANES];
    let mut buf = Vec::new();
    let mut step_index: u64 = 0;
    for (si, seg) in job.grid.segments.iter().enumerate() {
        let seg_first = step_index;
        let seg_end = step_index + seg.steps as u64;
        if oil {
            debug_assert!(!seg.exact, "the plan refuses the exact integrator for a state-dependent Jacobian");
            let signals = ramps.of(si).expect("stage signals of every stretch");
            let mut rhs = OilLanes::new(&systems, signals);
            let run = runaways.as_ref().expect("with the oil law");
            general_steps(isa, &mut b, &mut rhs, seg, any_limit, &mut step_index, |b, rhs, i, step| {
                if !run.is_empty() {
                    let hit = runaway_hits(isa, rhs, run, &b.y, signals.end_of(i, &mut buf));
                    for l in 0..LANES {
                        if let (Some(flow), 0) = (hit[l], runaway_at[l].0) {
                            runaway_at[l] = (step, flow);
                        }
                    }
                }
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step {
                    record(b, &mut next_band, &mut bad_at, step);
                }
            });
        } else if seg.exact || ramps.map_slot[si].is_some() {
            // An exact stretch's maps are its own; the RK4 maps are the
            // block's, one per distinct stretch.
            let exact: Box<Maps<N>>;
            let sm: &Maps<N> = match ramps.map_slot[si] {
                Some(slot) => {
                    if !built[slot] {
                        for (l, sys) in systems.iter().enumerate() {
                            put_lane(&mut maps[slot], l, &rk4_step_map_at(sys, &ramps.map_signals[slot]), n);
                        }
                        built[slot] = true;
                    }
                    &maps[slot]
                }
                None => {
                    let mut sm = Maps::<N>::zeroed();
                    for (l, sys) in systems.iter().enumerate() {
                        put_lane(&mut sm, l, &exact_map(sys, job.schedule, seg), n);
                    }
                    exact = sm;
                    &exact
                }
            };
            let still = sm.constant_in_time();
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
                dispatch_affine_steps(isa, &mut b, sm, still, &span, n);
                step_index = stop;
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step_index {
                    record(&b, &mut next_band, &mut bad_at, step_index);
                }
            }
        } else {
            // The schedule ramps a signal of the Jacobian: the general
            // vectorised RK4 kernel (dense and fused up to 8 nodes, the
            // reference's arithmetic above).
            let signals = ramps.of(si).expect("stage signals of every ramp");
            let mut after = |b: &Block<N>, step: u64| {
                if next_band < bt && job.band_steps[next_band] as u64 + 1 == step {
                    record(b, &mut next_band, &mut bad_at, step);
                }
            };
            if DenseLanes::<N>::fits(n) {
                let mut rhs = DenseLanes::<N>::new(&systems, signals, isa.simd());
                general_steps(isa, &mut b, &mut rhs, seg, any_limit, &mut step_index, |b, _, _, step| after(b, step));
            } else {
                let mut rhs = AffineLanes::new(&systems, 0, signals);
                general_steps(isa, &mut b, &mut rhs, seg, any_limit, &mut step_index, |b, _, _, step| after(b, step));
            }
        }
    }
    check_finite(&b, n, step_index, &mut bad_at);
    let mut out = Vec::with_capacity(nv);
    for (l, band) in bands.chunks((1 + bt) * n).enumerate().take(nv) {
        // A runaway comes first: the state after it is not the model's.
        let (ra, flow) = runaway_at[l];
        if ra != 0 && (bad_at[l] == 0 || ra <= bad_at[l]) {
            let flow = systems[l].runaway_label(flow).to_string();
            out.push(VariantOutput::failed(job.limits.len(), super::Failure::Runaway { at_s: clock.at(ra), flow }));
            continue;
        }
        if bad_at[l] != 0 {
            out.push(VariantOutput::failed(job.limits.len(), clock.failure_time(bad_at[l])));
            continue;
        }
        let peak = (0..n).map(|k| b.peak[k][l]).collect();
        let t_peak = (0..n).map(|k| clock.at(b.peak_step[k][l] as u64)).collect();
        let last = (0..n).map(|k| b.y[k][l]).collect();
        let cross = job.limits.iter().map(|&(node, _)| clock.crossing(b.cross[node][l] as u32)).collect();
        out.push(VariantOutput { peak, t_peak, last, cross, bands: band.to_vec(), failure: None });
    }
    out
}

/// Lane `l` of a block's maps from one variant's map.
#[inline(always)]
fn put_lane<const N: usize>(sm: &mut Maps<N>, l: usize, map: &StepMap, n: usize) {
    for k in 0..n {
        sm.c0[k][l] = map.c0[k];
        sm.c1[k][l] = map.c1[k];
        for j in 0..n {
            *sm.lane_mut(k, j, l) = map.at(k, j);
        }
    }
}

/// Step the block over stretch `seg` through the general kernel with
/// right-hand side `rhs`, `step_index` counting the steps; `after(block,
/// rhs, step within the stretch, step index)` after each.
#[allow(clippy::too_many_arguments)]
fn general_steps<const N: usize, R: LaneRhs<N>>(
    isa: Isa,
    b: &mut Block<N>,
    rhs: &mut R,
    seg: &crate::integrate::Segment,
    any_limit: bool,
    step_index: &mut u64,
    mut after: impl FnMut(&Block<N>, &mut R, usize, u64),
) {
    #[cfg(target_arch = "x86_64")]
    let avx2_tracking = !isa.avx512() && isa.avx2();
    #[cfg(not(target_arch = "x86_64"))]
    let avx2_tracking = false;
    for i in 0..seg.steps {
        *step_index += 1;
        let step = RampStep { i, h: seg.h, idx: *step_index as f64, any_limit, avx2_tracking };
        dispatch_ramp_step(isa, b, rhs, &step);
        after(b, rhs, i, *step_index);
    }
}

/// Mark the lanes whose state or peaks are not finite at step index `step`
/// (a NaN never raises a peak, so the state is checked too).
fn check_finite<const N: usize>(b: &Block<N>, n: usize, step: u64, bad_at: &mut [u64; LANES]) {
    for (l, bad) in bad_at.iter_mut().enumerate() {
        if *bad == 0 && (0..n).any(|k| !(b.y[k][l].is_finite() && b.peak[k][l].is_finite())) {
            *bad = step.max(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every entry written lane by lane is read back from the layout the
    /// kernels read: [`Maps::by_lane`] where each lane's matrix is apart
    /// (32 and 64 nodes), the interleaved entries ([`Maps::at`]) elsewhere.
    fn lanes_round_trip<const N: usize>() {
        let mut maps = Maps::<N>::zeroed();
        let value = |k: usize, j: usize, l: usize| (k * N * LANES + j * LANES + l) as f64 + 1.0;
        for k in 0..N {
            for j in 0..N {
                for l in 0..LANES {
                    *maps.lane_mut(k, j, l) = value(k, j, l);
                }
            }
        }
        for k in 0..N {
            for j in 0..N {
                for l in 0..LANES {
                    assert_eq!(maps.lane(k, j, l), value(k, j, l));
                    let read = if Maps::<N>::BY_LANE { maps.by_lane()[l][j][k] } else { maps.at(k, j)[l] };
                    assert_eq!(read, value(k, j, l), "entry ({k}, {j}), lane {l}, {N} nodes");
                }
            }
        }
    }

    /// A block of `N` nodes (`n` of them the network's) on maps of
    /// magnitudes like a thermal network's step map, and limits that some
    /// lanes cross.
    fn random_block<const N: usize>(n: usize, seed: u64) -> (Block<N>, Box<Maps<N>>) {
        let mut x = seed;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut maps = Maps::<N>::zeroed();
        let mut b = Block::<N>::fresh();
        for k in 0..n {
            for l in 0..LANES {
                for j in 0..n {
                    let v = if j == k { 0.9 + 0.09 * next() } else { 0.1 * next() / n as f64 };
                    *maps.lane_mut(k, j, l) = v;
                }
                maps.c0[k][l] = 30.0 * next();
                maps.c1[k][l] = 1e-3 * (next() - 0.5);
                b.y[k][l] = 300.0 + 10.0 * next();
                b.peak[k][l] = b.y[k][l];
                if k % 3 == 0 {
                    b.limit[k][l] = 305.0 + 10.0 * next();
                }
            }
        }
        (b, maps)
    }

    /// The by-lane kernels, portable and compiled for each instruction set
    /// the CPU has, give the bits of the portable interleaved-order kernel
    /// ([`affine_steps`]: per row the constant term, then every column in
    /// order), states, peaks, their steps and the crossings.
    #[test]
    fn by_lane_kernels_give_the_portable_kernels_bits() {
        fn check<const N: usize>(n: usize, seed: u64) {
            let limit_nodes: Vec<usize> = (0..n).step_by(3).collect();
            for c1 in [false, true] {
                let (b0, mut maps) = random_block::<N>(n, seed);
                if !c1 {
                    maps.c1 = [[0.0; LANES]; N];
                }
                let span = Span { n_local0: 7.0, first: 40, steps: 300, limit_nodes: &limit_nodes };
                let mut reference = b0.clone();
                affine_steps(&mut reference, &maps, &span);
                let same = |b: &Block<N>, what: &str| {
                    for (name, x, y) in [
                        ("state", &b.y, &reference.y),
                        ("peak", &b.peak, &reference.peak),
                        ("peak step", &b.peak_step, &reference.peak_step),
                        ("crossing", &b.cross, &reference.cross),
                    ] {
                        let bits = |a: &[Lanes; N]| a.as_flattened().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(x), bits(y), "{what}: {name}, {N} nodes ({n}), c1 {c1}");
                    }
                };
                assert!(reference.cross.iter().flatten().any(|&c| c != NEVER_F), "some lane crosses");
                let mut b = b0.clone();
                affine_steps_by_lane::<N, 32, 1>(&mut b, &maps, &span, n);
                same(&b, "portable by lane");
                let mut b = b0.clone();
                affine_steps_by_lane::<N, 32, 2>(&mut b, &maps, &span, n);
                same(&b, "portable by lane, two lanes at a time");
                for isa in [Isa::Native, Isa::Avx2, Isa::Portable] {
                    let mut b = b0.clone();
                    dispatch_affine_steps(isa, &mut b, &maps, maps.constant_in_time(), &span, n);
                    same(&b, &format!("{isa:?}"));
                }
            }
        }
        check::<32>(32, 1);
        check::<32>(23, 2);
        check::<64>(64, 3);
        check::<64>(41, 4);
    }

    #[test]
    fn maps_hold_each_lane_where_the_kernels_read_it() {
        lanes_round_trip::<8>();
        lanes_round_trip::<16>();
        lanes_round_trip::<32>();
        lanes_round_trip::<64>();
        assert_eq!(
            [Maps::<8>::BY_LANE, Maps::<16>::BY_LANE, Maps::<32>::BY_LANE, Maps::<64>::BY_LANE],
            [false, false, true, true]
        );
        // A by-lane matrix is one contiguous array, column by column.
        let mut maps = Maps::<64>::zeroed();
        *maps.lane_mut(3, 2, 5) = 9.0;
        assert_eq!(maps.m.as_flattened().as_flattened()[5 * 64 * 64 + 2 * 64 + 3], 9.0);
        let mut maps = Maps::<32>::zeroed();
        *maps.lane_mut(0, 1, 5) = 7.0;
        assert_eq!(maps.m.as_flattened().as_flattened()[5 * 32 * 32 + 32], 7.0);
    }
}
