//! [`is_stable_step_at`] for up to eight systems of one network of up to
//! eight nodes at once, one system in each lane of an AVX-512 register:
//! what a plan runs over its draws.
//!
//! A draw's test is, per probe point, the norm bound of the per-signal
//! sums, then its matrix and the power bound of that matrix; the few
//! matrices that both leave open get the rest of the test one by one
//! ([`ProbeScales::stable_beyond_power`]). One system at a time, the power
//! bound's rows sit in registers, each squaring broadcasts its entries and
//! each norm is a sum across a register: half of a plan's time. Here each
//! entry of a matrix is a vector of the eight systems' values, so a
//! squaring is the same fused products with no broadcast, and the norms,
//! the signal sums and the matrices are sums down the lanes.
//!
//! Each test only proves stability and the eigenvalues decide the rest, so
//! the answer is [`is_stable_step_at`]'s for every system, whatever the
//! rounding of the bounds; a test compares the two on draws that pass and
//! draws that fail. Written with intrinsics: the same loops over arrays
//! of lanes were vectorised by the compiler across the entries, with
//! gathers and scatters, and ran no faster than one system at a time.
//! Without AVX-512 the systems are tested one at a time.

use super::{is_stable_step_at, Probes};
use crate::model::Affine;
#[cfg(target_arch = "x86_64")]
use std::sync::Arc;

/// Systems that [`stable_lanes_at`] tests at once: the doubles of an
/// AVX-512 register.
pub const LANES: usize = 8;

/// The most nodes of a network that [`stable_lanes_at`] tests in lanes
/// (the matrices are padded to this size; padding adds zero eigenvalues).
const NODES: usize = 8;

/// A network's matrix coefficients as [`stable_lanes_at`] reads them,
/// made once per network ([`super::ProbeScales`]): the entries of group 0
/// in the nodes' columns, grouped by the matrix entry they add to (so
/// that each is summed in a register and stored once), and the signals
/// that carry them.
#[derive(Debug)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(super) struct Layout {
    /// `(row * NODES + col, range in terms)`, one per matrix entry.
    cells: Vec<(usize, std::ops::Range<usize>)>,
    /// `(coefficient index, signal)`, cell by cell, each cell's in the
    /// order of the coefficients.
    terms: Vec<(usize, usize)>,
    /// The signals with a matrix coefficient, in order of first use; per
    /// term, its signal's place in this list.
    signals: Vec<usize>,
    term_signal: Vec<usize>,
}

impl Layout {
    /// The layout of `aff`'s network, if it has at most [`NODES`] nodes.
    pub(super) fn of(aff: &Affine) -> Option<Layout> {
        let n = aff.n;
        if n > NODES {
            return None;
        }
        let st = &aff.structure;
        let mut by_cell: Vec<Vec<(usize, usize)>> = vec![Vec::new(); NODES * NODES];
        let mut signals: Vec<usize> = Vec::new();
        for i in st.group_entries(0) {
            let e = st.entries[i];
            let (row, col, sig) = (e.row as usize, e.col as usize, e.signal as usize);
            if col < n {
                by_cell[row * NODES + col].push((i, sig));
                if !signals.contains(&sig) {
                    signals.push(sig);
                }
            }
        }
        let (mut cells, mut terms) = (Vec::new(), Vec::new());
        for (cell, t) in by_cell.into_iter().enumerate().filter(|(_, t)| !t.is_empty()) {
            cells.push((cell, terms.len()..terms.len() + t.len()));
            terms.extend(t);
        }
        let term_signal = terms.iter().map(|(_, sig)| signals.iter().position(|s| s == sig).expect("listed")).collect();
        Some(Layout { cells, terms, signals, term_signal })
    }
}

/// Whether `dt` is a stable RK4 step of each of `affs` (at most
/// [`LANES`]) at the probe points `probes`: bit `l` of the result is
/// [`is_stable_step_at`]`(&affs[l], probes, dt)`. In lanes where the CPU
/// has AVX-512 and the systems share one network of up to eight nodes
/// with constant oil (a plan's draws); one at a time otherwise.
pub fn stable_lanes_at(affs: &[Affine], probes: &Probes, dt: f64) -> u8 {
    assert!(affs.len() <= LANES, "{} systems in one call, at most {LANES}", affs.len());
    #[cfg(target_arch = "x86_64")]
    if let Some(first) = affs.first() {
        let shared = affs.iter().all(|a| Arc::ptr_eq(&a.structure, &first.structure) && a.oil.is_none());
        if let Some(sc) = probes.scales_for(first).filter(|sc| shared && sc.layout.is_some()) {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked on the line above).
                return unsafe { avx512::lanes(affs, probes, sc, dt) };
            }
        }
    }
    one_by_one(affs, probes, dt)
}

/// [`stable_lanes_at`] by [`is_stable_step_at`] on each system.
fn one_by_one(affs: &[Affine], probes: &Probes, dt: f64) -> u8 {
    affs.iter().enumerate().fold(0u8, |m, (l, a)| if is_stable_step_at(a, probes, dt) { m | 1 << l } else { m })
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{LANES, NODES};
    use crate::integrate::stability::{PowerTest, ProbeScales, Probes, HALF_DISK_TARGET};
    use crate::model::{Affine, Matrix};
    use std::arch::x86_64::*;

    /// One matrix per system, entry by entry.
    type Lanes = [[__m512d; NODES]; NODES];

    /// The test of [`super::stable_lanes_at`] in lanes: `affs` share one
    /// network of at most [`NODES`] nodes, with constant oil, whose probe
    /// scalings are `sc`. The caller checks that the CPU has AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub(super) fn lanes(affs: &[Affine], probes: &Probes, sc: &ProbeScales, dt: f64) -> u8 {
        let n = affs[0].n;
        let lay = sc.layout.as_ref().expect("a layout for up to NODES nodes");
        // Each term's coefficient of every system, and per signal the
        // absolute row and column sums of its coefficients (`SignalSums`,
        // in lanes).
        let coef: Vec<__m512d> = lay
            .terms
            .iter()
            .map(|&(i, _)| {
                let c: [f64; LANES] = std::array::from_fn(|l| affs.get(l).map_or(0.0, |a| a.coef[i]));
                // SAFETY: eight doubles.
                unsafe { _mm512_loadu_pd(c.as_ptr()) }
            })
            .collect();
        let mut sums: Vec<(usize, [__m512d; 2 * NODES])> =
            lay.signals.iter().map(|&sig| (sig, [_mm512_setzero_pd(); 2 * NODES])).collect();
        for (cell, range) in &lay.cells {
            let (row, col) = (cell / NODES, cell % NODES);
            for t in range.clone() {
                let (s, c) = (&mut sums[lay.term_signal[t]].1, _mm512_abs_pd(coef[t]));
                s[row] = _mm512_add_pd(s[row], c);
                s[NODES + col] = _mm512_add_pd(s[NODES + col], c);
            }
        }
        let mut alive = ((1u16 << affs.len()) - 1) as u8;
        let mut scalar = Matrix::zeros(n);
        let mut a: Lanes = [[_mm512_setzero_pd(); NODES]; NODES];
        for (u, &p) in sc.unique.iter().enumerate() {
            let s = &probes.signals[p];
            let mut open = alive & !norm_bound_clears(&sums, s, dt);
            if open == 0 {
                continue;
            }
            // Only the layout's cells are ever nonzero.
            for (cell, range) in &lay.cells {
                let mut acc = _mm512_setzero_pd();
                for t in range.clone() {
                    let sv = s[lay.terms[t].1];
                    if sv != 0.0 {
                        acc = _mm512_add_pd(acc, _mm512_mul_pd(_mm512_set1_pd(sv), coef[t]));
                    }
                }
                a[cell / NODES][cell % NODES] = acc;
            }
            open &= !power_bound_clears(&a, n, dt, &sc.balance[u], open);
            for (l, aff) in affs.iter().enumerate().filter(|(l, _)| open & (1 << l) != 0) {
                aff.eval_group_into(0, s, &mut scalar);
                if !sc.stable_beyond_power(u, &scalar, dt) {
                    alive &= !(1 << l);
                }
            }
            if alive == 0 {
                break;
            }
        }
        alive
    }

    /// Per lane, `min(max rows, max cols)` of absolute row and column
    /// sums (`smaller_norm`), and the lanes where a sum is NaN.
    #[target_feature(enable = "avx512f")]
    fn smaller_norms(rows: &[__m512d; NODES], cols: &[__m512d; NODES]) -> (__m512d, __mmask8) {
        let (mut r, mut c) = (rows[0], cols[0]);
        let mut nan = 0;
        for k in 0..NODES {
            r = _mm512_max_pd(r, rows[k]);
            c = _mm512_max_pd(c, cols[k]);
            nan |= _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(rows[k], cols[k]);
        }
        (_mm512_min_pd(r, c), nan)
    }

    /// The lanes where the per-signal norm bound at signals `s` clears
    /// `dt`: `dt min(||A||_1, ||A||_inf) <= HALF_DISK_TARGET`, the norms
    /// bounded by the triangle inequality over the signals' sums. A lane
    /// with a NaN sum is not cleared.
    #[target_feature(enable = "avx512f")]
    fn norm_bound_clears(sums: &[(usize, [__m512d; 2 * NODES])], s: &[f64], dt: f64) -> u8 {
        let mut acc = [_mm512_setzero_pd(); 2 * NODES];
        for (sig, x) in sums {
            let w = _mm512_set1_pd(s[*sig].abs());
            for (a, &x) in acc.iter_mut().zip(x) {
                *a = _mm512_fmadd_pd(w, x, *a);
            }
        }
        let (rows, cols) = acc.split_at(NODES);
        let (nb, nan) = smaller_norms(rows.try_into().expect("NODES rows"), cols.try_into().expect("NODES columns"));
        let bound = _mm512_mul_pd(_mm512_set1_pd(dt), nb);
        _mm512_cmp_pd_mask::<_CMP_LE_OQ>(bound, _mm512_set1_pd(HALF_DISK_TARGET)) & !nan
    }

    /// `min(||B||_1, ||B||_inf)` of each lane's matrix, NaN where an
    /// entry is not a number.
    #[target_feature(enable = "avx512f")]
    fn min_norms(b: &Lanes) -> [f64; LANES] {
        let mut rows = [_mm512_setzero_pd(); NODES];
        let mut cols = [_mm512_setzero_pd(); NODES];
        for k in 0..NODES {
            for j in 0..NODES {
                let v = _mm512_abs_pd(b[k][j]);
                rows[k] = _mm512_add_pd(rows[k], v);
                cols[j] = _mm512_add_pd(cols[j], v);
            }
        }
        let (m, nan) = smaller_norms(&rows, &cols);
        let m = _mm512_mask_mov_pd(m, nan, _mm512_set1_pd(f64::NAN));
        let mut out = [0.0; LANES];
        // SAFETY: eight doubles.
        unsafe { _mm512_storeu_pd(out.as_mut_ptr(), m) };
        out
    }

    /// The lanes of `open` whose matrix `a` (of `n` nodes) the power bound
    /// of [`crate::integrate::spectral_radius_clears`] clears for step `h`
    /// with the diagonal similarity `d`: each lane's own [`PowerTest`],
    /// all squared together until every open lane has its answer (a lane
    /// with one is zeroed, so that its values stay finite).
    #[target_feature(enable = "avx512f")]
    fn power_bound_clears(a: &Lanes, n: usize, h: f64, d: &[f64], open: u8) -> u8 {
        let mut b: Lanes = [[_mm512_setzero_pd(); NODES]; NODES];
        for k in 0..n {
            let hk = _mm512_set1_pd(h / d[k]);
            for j in 0..n {
                b[k][j] = _mm512_mul_pd(_mm512_mul_pd(hk, a[k][j]), _mm512_set1_pd(d[j]));
            }
        }
        let mut tests: [PowerTest; LANES] = std::array::from_fn(|_| PowerTest::new());
        let (mut undecided, mut cleared) = (open, 0u8);
        let mut sq: Lanes = [[_mm512_setzero_pd(); NODES]; NODES];
        loop {
            let nrm = min_norms(&b);
            let mut scale = [0.0; LANES];
            for l in 0..LANES {
                if undecided & (1 << l) == 0 {
                    continue;
                }
                match tests[l].verdict(nrm[l]) {
                    Some(answer) => {
                        undecided &= !(1 << l);
                        if answer {
                            cleared |= 1 << l;
                        }
                    }
                    None => scale[l] = tests[l].rescale(nrm[l]),
                }
            }
            if undecided == 0 {
                return cleared;
            }
            // SAFETY: eight doubles.
            let scale = unsafe { _mm512_loadu_pd(scale.as_ptr()) };
            for row in b.iter_mut() {
                for v in row.iter_mut() {
                    *v = _mm512_mul_pd(*v, scale);
                }
            }
            // Row by row, its entries accumulated in registers.
            for (out, brow) in sq.iter_mut().zip(&b) {
                let mut acc = [_mm512_setzero_pd(); NODES];
                for (&bit, bt) in brow.iter().zip(&b) {
                    for (o, &v) in acc.iter_mut().zip(bt) {
                        *o = _mm512_fmadd_pd(bit, v, *o);
                    }
                }
                *out = acc;
            }
            std::mem::swap(&mut b, &mut sq);
        }
    }
}
