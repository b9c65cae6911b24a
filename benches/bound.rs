//! What the hardware allows the constant-point kernel: the clock, the
//! 512-bit FMA rate from registers and with one L1 load each, and the
//! variant-steps per second they bound (`cargo bench --bench bound`); and
//! the network kernels: the FMA rate with each multiplicand streamed from
//! a buffer the size of an `n`-node block's step maps (level 2 from 32
//! nodes up), which bounds their throughput per node squared.
//!
//! The kernel's step for a block of 8 variants is 72 fused multiply-adds
//! and 80 loads of 64 bytes (the 64 entries of `M`, then `c0` and `c1`;
//! they do not fit in the 32 vector registers beside the state, the peaks
//! and their steps), see `src/engine/cpu.rs`. Each bound below is that
//! count over the measured rate; `eha-sweep bench --threads 1` gives the
//! kernel's own figure on the same core.

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::asm;
    use std::time::Instant;

    /// Cycles per second from a chain of dependent 64-bit multiplies
    /// (3 cycles each on every recent x86 core; an add chain would not
    /// do: some cores fold immediate adds at rename).
    pub fn clock_hz() -> f64 {
        let n = 50_000_000u64;
        let start = Instant::now();
        let mut x: u64 = 3;
        for _ in 0..n {
            // SAFETY: register arithmetic only.
            unsafe {
                asm!("imul {0}, {0}", "imul {0}, {0}", "imul {0}, {0}", "imul {0}, {0}",
                     inout(reg) x, options(nomem, nostack));
            }
        }
        std::hint::black_box(x);
        4.0 * 3.0 * n as f64 / start.elapsed().as_secs_f64()
    }

    /// 512-bit FMAs per second: twelve independent chains in registers
    /// (`loads` false), or each FMA's multiplicand loaded from one of twelve
    /// aligned cache lines in L1 (`loads` true).
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma_rate(loads: bool) -> f64 {
        #[repr(align(64))]
        struct Lines([f64; 96]);
        let lines = Box::new(Lines([0.0; 96]));
        let p = lines.0.as_ptr();
        let n = 50_000_000u64;
        let start = Instant::now();
        // SAFETY: the loads read `lines` (96 f64, in bounds); the rest is
        // register arithmetic on the clobbered registers.
        unsafe {
            if loads {
                asm!(
                    "vxorpd zmm0, zmm0, zmm0", "vxorpd zmm1, zmm1, zmm1", "vxorpd zmm2, zmm2, zmm2",
                    "vxorpd zmm3, zmm3, zmm3", "vxorpd zmm4, zmm4, zmm4", "vxorpd zmm5, zmm5, zmm5",
                    "vxorpd zmm6, zmm6, zmm6", "vxorpd zmm7, zmm7, zmm7", "vxorpd zmm8, zmm8, zmm8",
                    "vxorpd zmm9, zmm9, zmm9", "vxorpd zmm10, zmm10, zmm10", "vxorpd zmm11, zmm11, zmm11",
                    "vxorpd zmm13, zmm13, zmm13",
                    "2:",
                    "vfmadd231pd zmm0, zmm13, [{p}]", "vfmadd231pd zmm1, zmm13, [{p} + 64]",
                    "vfmadd231pd zmm2, zmm13, [{p} + 128]", "vfmadd231pd zmm3, zmm13, [{p} + 192]",
                    "vfmadd231pd zmm4, zmm13, [{p} + 256]", "vfmadd231pd zmm5, zmm13, [{p} + 320]",
                    "vfmadd231pd zmm6, zmm13, [{p} + 384]", "vfmadd231pd zmm7, zmm13, [{p} + 448]",
                    "vfmadd231pd zmm8, zmm13, [{p} + 512]", "vfmadd231pd zmm9, zmm13, [{p} + 576]",
                    "vfmadd231pd zmm10, zmm13, [{p} + 640]", "vfmadd231pd zmm11, zmm13, [{p} + 704]",
                    "dec {n}", "jnz 2b",
                    n = inout(reg) n => _, p = in(reg) p,
                    out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _, out("zmm4") _, out("zmm5") _,
                    out("zmm6") _, out("zmm7") _, out("zmm8") _, out("zmm9") _, out("zmm10") _, out("zmm11") _,
                    out("zmm13") _, options(nostack, readonly),
                );
            } else {
                asm!(
                    "vxorpd zmm0, zmm0, zmm0", "vxorpd zmm1, zmm1, zmm1", "vxorpd zmm2, zmm2, zmm2",
                    "vxorpd zmm3, zmm3, zmm3", "vxorpd zmm4, zmm4, zmm4", "vxorpd zmm5, zmm5, zmm5",
                    "vxorpd zmm6, zmm6, zmm6", "vxorpd zmm7, zmm7, zmm7", "vxorpd zmm8, zmm8, zmm8",
                    "vxorpd zmm9, zmm9, zmm9", "vxorpd zmm10, zmm10, zmm10", "vxorpd zmm11, zmm11, zmm11",
                    "vxorpd zmm12, zmm12, zmm12", "vxorpd zmm13, zmm13, zmm13",
                    "2:",
                    "vfmadd231pd zmm0, zmm12, zmm13", "vfmadd231pd zmm1, zmm12, zmm13",
                    "vfmadd231pd zmm2, zmm12, zmm13", "vfmadd231pd zmm3, zmm12, zmm13",
                    "vfmadd231pd zmm4, zmm12, zmm13", "vfmadd231pd zmm5, zmm12, zmm13",
                    "vfmadd231pd zmm6, zmm12, zmm13", "vfmadd231pd zmm7, zmm12, zmm13",
                    "vfmadd231pd zmm8, zmm12, zmm13", "vfmadd231pd zmm9, zmm12, zmm13",
                    "vfmadd231pd zmm10, zmm12, zmm13", "vfmadd231pd zmm11, zmm12, zmm13",
                    "dec {n}", "jnz 2b",
                    n = inout(reg) n => _,
                    out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _, out("zmm4") _, out("zmm5") _,
                    out("zmm6") _, out("zmm7") _, out("zmm8") _, out("zmm9") _, out("zmm10") _, out("zmm11") _,
                    out("zmm12") _, out("zmm13") _, options(nostack, nomem),
                );
            }
        }
        12.0 * n as f64 / start.elapsed().as_secs_f64()
    }

    /// 512-bit FMAs per second with each multiplicand loaded from a buffer
    /// of `bytes`, read front to back again and again: the access of a
    /// network kernel to its step maps (16 accumulators, one line each).
    /// A buffer beyond the 48 KB level-1 cache streams from level 2.
    ///
    /// # Safety
    /// The CPU must support AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma_stream_rate(bytes: usize) -> f64 {
        use std::arch::x86_64::*;
        #[repr(align(64))]
        #[derive(Clone, Copy)]
        struct Line([f64; 8]);
        let lines = vec![Line([1e-9; 8]); bytes / 64];
        let passes = (4usize << 30) / bytes;
        let m = _mm512_set1_pd(0.5);
        let mut acc = [_mm512_setzero_pd(); 16];
        let start = Instant::now();
        for _ in 0..passes {
            for chunk in lines.as_chunks::<16>().0 {
                for r in 0..16 {
                    // SAFETY: each line is 8 f64 on a 64-byte boundary.
                    acc[r] = _mm512_fmadd_pd(unsafe { _mm512_load_pd(chunk[r].0.as_ptr()) }, m, acc[r]);
                }
            }
        }
        let s = start.elapsed().as_secs_f64();
        std::hint::black_box(acc);
        (passes * (bytes / 64)) as f64 / s
    }
}

fn main() {
    #[cfg(target_arch = "x86_64")]
    {
        if !std::is_x86_feature_detected!("avx512f") {
            println!("bound: this CPU has no AVX-512; the bounds here are for the AVX-512 kernel");
            return;
        }
        let hz = x86::clock_hz();
        // SAFETY: AVX-512F checked above.
        let (regs, loads) = unsafe { (x86::fma_rate(false), x86::fma_rate(true)) };
        const LANES: f64 = 8.0;
        const FMAS: f64 = 72.0;
        const LOADS: f64 = 80.0;
        println!("clock: {:.2} GHz", hz / 1e9);
        println!("512-bit FMA from registers: {regs:.3e}/s ({:.2} a cycle)", regs / hz);
        println!("512-bit FMA with an L1 load: {loads:.3e}/s ({:.2} a cycle)", loads / hz);
        println!(
            "bound of the constant-point kernel, one core: FMA {:.2e}, loads {:.2e} variant-steps/s",
            regs / FMAS * LANES,
            loads / LOADS * LANES
        );
        // A network of n nodes: n^2 map lines a step for 8 variants, 64 n^2
        // bytes of maps a block (networks' kernel, `cargo bench --bench
        // networks`).
        for n in [8usize, 16, 32, 64] {
            let bytes = 64 * n * n;
            // SAFETY: AVX-512F checked above.
            let rate = unsafe { x86::fma_stream_rate(bytes) };
            println!(
                "{n}-node maps ({} KB): FMA streaming its lines {rate:.3e}/s ({:.2} a cycle, {:.0} bytes a cycle); \
                 bound {:.2e} variant-steps/s, {:.2} of the 8-node L1 bound per n^2",
                bytes / 1024,
                rate / hz,
                64.0 * rate / hz,
                rate / (n * n) as f64 * LANES,
                rate / loads
            );
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    println!("bound: measured on x86-64 only");
}
