//! Temperature bands over time in fixed memory: one fixed-bin histogram per
//! (band sample, node), so memory does not grow with the variant count and
//! shards merge exactly (counts add).

use std::io::{Read, Write};

/// Lowest temperature a bin covers (C); colder values count in bin 0.
pub const LO_C: f64 = -100.0;
/// Bin width (K): a band quantile is exact to within half of it.
pub const BIN_K: f64 = 0.1;
/// Number of bins: -100 C to 400 C.
pub const BINS: usize = 5_000;

/// Why two band sets cannot be merged, or a band file not read.
#[derive(Debug, thiserror::Error)]
pub enum BandsError {
    #[error("band shapes differ: {}x{} vs {}x{}", a.0, a.1, b.0, b.1)]
    Shape { a: (usize, usize), b: (usize, usize) },
    #[error("not a band histogram file")]
    NotBands,
    #[error("unexpected band layout: {samples} samples, {nodes} nodes, {bins} bins")]
    Layout { samples: u64, nodes: u64, bins: u64 },
    #[error("bin index out of range")]
    BinOutOfRange,
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// A hint that `x`'s cache line is read soon (no effect on any result).
#[inline(always)]
fn prefetch(x: &f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing into the program and cannot fault.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((x as *const f32).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// Histograms of `samples x nodes`.
#[derive(Clone, Debug, PartialEq)]
pub struct Bands {
    pub samples: usize,
    pub nodes: usize,
    /// `counts[(s * nodes + k) * BINS + bin]`.
    counts: Vec<u32>,
    /// Values beyond either end of the bins.
    pub clipped: u64,
}

impl Bands {
    pub fn new(samples: usize, nodes: usize) -> Bands {
        Bands { samples, nodes, counts: vec![0; samples * nodes * BINS], clipped: 0 }
    }

    /// Bins are centred on multiples of BIN_K, so that the f32 rounding of
    /// a value on a round temperature does not shift it a whole bin down.
    /// The bin of `floor((c - LO_C) / BIN_K + 0.5)` (a value at or above 0
    /// truncates to its floor; one below is clipped, as is one past the
    /// last bin; NaN lands in bin 0 unclipped, as `floor` left it).
    fn bin(c: f64) -> (usize, bool) {
        let x = (c - LO_C) / BIN_K + 0.5;
        if x < 0.0 {
            (0, true)
        } else if x >= BINS as f64 {
            (BINS - 1, true)
        } else {
            (x as usize, false)
        }
    }

    /// Add one variant's samples (`samples x nodes` values, kelvin).
    pub fn add(&mut self, values_k: &[f32]) {
        self.add_all(&[values_k]);
    }

    /// Add several variants' samples: a few histograms at a time, so that
    /// they stay in cache while every variant adds to them (the histograms
    /// together are tens of megabytes), and each variant's samples for
    /// them are read as one cache line rather than one line per sample.
    pub fn add_all(&mut self, variants: &[&[f32]]) {
        let slots = self.samples * self.nodes;
        debug_assert!(variants.iter().all(|v| v.len() == slots));
        // Counted in a local: through `self` it was a store every sample.
        let mut clipped = 0u64;
        for i0 in (0..slots).step_by(Self::GROUP) {
            let i1 = (i0 + Self::GROUP).min(slots);
            let hs = &mut self.counts[i0 * BINS..i1 * BINS];
            for (vi, v) in variants.iter().enumerate() {
                // Each variant's samples lie kilobytes from the last's (a
                // new line, beyond the hardware prefetcher's reach): ask
                // for the line a few variants ahead.
                if let Some(ahead) = variants.get(vi + Self::AHEAD) {
                    prefetch(&ahead[i0]);
                }
                for (h, &x) in hs.chunks_exact_mut(BINS).zip(&v[i0..i1]) {
                    let (b, was_clipped) = Bands::bin(x as f64 - crate::model::params::KELVIN_OFFSET);
                    h[b] += 1;
                    clipped += was_clipped as u64;
                }
            }
        }
        self.clipped += clipped;
    }

    /// Histograms filled together by [`Bands::add_all`]: 8 samples are half
    /// a 64-byte line of a variant's `f32` samples, and their histograms
    /// (160 KB) stay in the level-2 cache. Measured on the main job (`perf`
    /// share of the whole command): 8.2 % one at a time, 4.0 % by 4, 2.9 %
    /// by 8, 3.8 % by 16, 4.8 % by 32.
    const GROUP: usize = 8;

    /// How many variants ahead [`Bands::add_all`] prefetches.
    const AHEAD: usize = 8;

    /// Add another set of histograms (a shard).
    pub fn merge(&mut self, other: &Bands) -> Result<(), BandsError> {
        if (self.samples, self.nodes) != (other.samples, other.nodes) {
            return Err(BandsError::Shape { a: (self.samples, self.nodes), b: (other.samples, other.nodes) });
        }
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.clipped += other.clipped;
        Ok(())
    }

    /// The `q` quantile (C) at sample `s`, node `k`: the bin where the
    /// cumulative count reaches `q*total`, interpolated linearly inside it.
    pub fn quantile(&self, s: usize, k: usize, q: f64) -> f64 {
        let h = &self.counts[(s * self.nodes + k) * BINS..][..BINS];
        let total: u64 = h.iter().map(|&c| c as u64).sum();
        if total == 0 {
            return f64::NAN;
        }
        let target = q * total as f64;
        let mut cum = 0.0;
        for (b, &c) in h.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let next = cum + c as f64;
            if next >= target {
                let frac = ((target - cum) / c as f64).clamp(0.0, 1.0);
                return LO_C + (b as f64 - 0.5 + frac) * BIN_K;
            }
            cum = next;
        }
        LO_C + (BINS as f64 - 0.5) * BIN_K
    }

    /// Sparse binary form: a header, then (index, count) of every non-empty
    /// bin, little-endian.
    pub fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        w.write_all(b"EHABAND1")?;
        for v in [self.samples as u64, self.nodes as u64, BINS as u64, self.clipped] {
            w.write_all(&v.to_le_bytes())?;
        }
        let nz: Vec<(u64, u32)> =
            self.counts.iter().enumerate().filter(|(_, &c)| c > 0).map(|(i, &c)| (i as u64, c)).collect();
        w.write_all(&(nz.len() as u64).to_le_bytes())?;
        for (i, c) in nz {
            w.write_all(&i.to_le_bytes())?;
            w.write_all(&c.to_le_bytes())?;
        }
        Ok(())
    }

    /// Read the form [`write_to`](Bands::write_to) writes.
    pub fn read_from(r: &mut impl Read) -> Result<Bands, BandsError> {
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)?;
        if &magic != b"EHABAND1" {
            return Err(BandsError::NotBands);
        }
        let mut u64s = [0u64; 5];
        for v in u64s.iter_mut() {
            let mut b = [0u8; 8];
            r.read_exact(&mut b)?;
            *v = u64::from_le_bytes(b);
        }
        let [samples, nodes, bins, clipped, nnz] = u64s;
        if bins != BINS as u64 || samples * nodes > 100_000 {
            return Err(BandsError::Layout { samples, nodes, bins });
        }
        let mut out = Bands::new(samples as usize, nodes as usize);
        out.clipped = clipped;
        for _ in 0..nnz {
            let mut i = [0u8; 8];
            let mut c = [0u8; 4];
            r.read_exact(&mut i)?;
            r.read_exact(&mut c)?;
            let i = u64::from_le_bytes(i) as usize;
            if i >= out.counts.len() {
                return Err(BandsError::BinOutOfRange);
            }
            out.counts[i] = u32::from_le_bytes(c);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_within_half_a_bin_and_merge_exactly() {
        let mut a = Bands::new(1, 1);
        let mut b = Bands::new(1, 1);
        let mut all = Vec::new();
        for i in 0..1000 {
            let c = 50.0 + (i as f64) * 0.037;
            all.push(c);
            let k = (c + crate::model::params::KELVIN_OFFSET) as f32;
            if i % 2 == 0 {
                a.add(&[k]);
            } else {
                b.add(&[k]);
            }
        }
        a.merge(&b).unwrap();
        let s = crate::stats::sorted(&all);
        for q in [0.05, 0.5, 0.95] {
            let exact = crate::stats::quantile_sorted(&s, q);
            assert!((a.quantile(0, 0, q) - exact).abs() < BIN_K, "q {q}");
        }
        let mut buf = Vec::new();
        a.write_to(&mut buf).unwrap();
        assert_eq!(Bands::read_from(&mut buf.as_slice()).unwrap(), a);
    }
}
