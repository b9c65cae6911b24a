//! The RK4 stability of a step: the stability polynomial
//! `R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24`, the largest stable step of an
//! effective matrix from its eigenvalues, the cheap bounds that clear most
//! matrices without them (Gershgorin's discs in a scaled norm, the
//! contraction of the step map), and the bound over a whole schedule.
//!
//! Where the oil is constant the Jacobian at any time is the effective
//! matrix `A(t)`; where it follows a law the Jacobian moves with the state,
//! and a plan takes it at uniform states from the initial temperature up
//! ([`oil_probe_temperatures`]).

use crate::model::schedule::Schedule;
use crate::model::{Affine, Matrix};
use nalgebra::{Complex, DMatrix};
use std::sync::atomic::Ordering::Relaxed;

mod lanes;
pub use lanes::{stable_lanes_at, LANES};

/// `|R(z)|^2` of classic RK4, `R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24`.
pub fn rk4_amplification_sq(z: Complex<f64>) -> f64 {
    let one = Complex::new(1.0, 0.0);
    (one + z * (one + z * (one / 2.0 + z * (one / 6.0 + z / 24.0)))).norm_sqr()
}

/// The largest `h` such that `|R(h*lambda)| <= 1` on all of `(0, h]`.
/// Eigenvalues with a non-negative real part are physical growth (or a
/// neutral mode), not a step limit, and give infinity.
pub fn stable_step_for(lambda: Complex<f64>) -> f64 {
    let mag = lambda.norm();
    if mag == 0.0 || lambda.re >= 0.0 || !mag.is_finite() {
        return if mag.is_finite() { f64::INFINITY } else { 0.0 };
    }
    let unstable = |h: f64| rk4_amplification_sq(lambda * h) > 1.0 + 1e-12;
    // RK4's stability region lies inside |z| < 3: scan the ray coarsely (the
    // region's boundary crosses a ray once for the eigenvalues of these
    // dissipative systems), then bisect.
    let hi_h = 3.0 / mag;
    let scan = 48;
    let mut lo = 0.0;
    let mut hi = hi_h;
    for i in 1..=scan {
        let h = hi_h * i as f64 / scan as f64;
        if unstable(h) {
            hi = h;
            break;
        }
        lo = h;
    }
    for _ in 0..52 {
        let mid = 0.5 * (lo + hi);
        if unstable(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    lo
}

/// Eigenvalues of an effective matrix (its temperature part).
pub fn eigenvalues(a: &Matrix) -> Vec<Complex<f64>> {
    let n = a.n();
    if (0..n).any(|i| (0..n).any(|j| !a[i][j].is_finite())) {
        return vec![Complex::new(f64::NAN, 0.0)];
    }
    // Up to 8 x 8 (most networks' probe matrices): the small solver, 1.6x
    // nalgebra's time, where it converges.
    if let Some(ev) = super::hqr::eigenvalues_small(n, |i, j| a[i][j]) {
        return ev[..n].to_vec();
    }
    // The common sizes on the stack (no allocation in the Schur
    // decomposition); another size through a dynamic matrix.
    macro_rules! fixed {
        ($($k:literal),*) => {
            match n {
                $($k => {
                    let m = nalgebra::SMatrix::<f64, $k, $k>::from_fn(|i, j| a[i][j]);
                    m.complex_eigenvalues().iter().copied().collect()
                })*
                _ => DMatrix::from_fn(n, n, |i, j| a[i][j]).complex_eigenvalues().iter().copied().collect(),
            }
        };
    }
    let ev: Vec<Complex<f64>> = fixed!(1, 2, 3, 4, 5, 6, 7, 8);
    if ev.iter().all(|l| l.re.is_finite() && l.im.is_finite()) {
        return ev;
    }
    schur_eigenvalues(DMatrix::from_fn(n, n, |i, j| a[i][j]))
}

/// The eigenvalues of `m` from its real Schur form: each 1 x 1 block's
/// value, and each 2 x 2 block's pair by `hqr`'s own step for it
/// (`hqr::block_pair`: real where the block's discriminant is not
/// negative). nalgebra's `complex_eigenvalues` takes every 2 x 2
/// block for a complex pair and returns NaN for a real pair that its
/// iteration left in one block (the probing test found a matrix with an
/// all-zero block that does it), so [`eigenvalues`] comes here where its
/// answer is not finite for a finite matrix.
fn schur_eigenvalues(m: DMatrix<f64>) -> Vec<Complex<f64>> {
    let (_, t) = m.schur().unpack();
    let n = t.nrows();
    let mut out = Vec::with_capacity(n);
    let mut k = 0;
    while k < n {
        if k + 1 == n || t[(k + 1, k)] == 0.0 {
            out.push(Complex::new(t[(k, k)], 0.0));
            k += 1;
            continue;
        }
        out.extend(super::hqr::block_pair(t[(k + 1, k + 1)], t[(k, k)], t[(k + 1, k)] * t[(k, k + 1)], 0.0));
        k += 2;
    }
    out
}

/// The largest stable RK4 step of the system at one effective matrix (0
/// where it is not finite).
pub fn stable_step_matrix(a: &Matrix) -> f64 {
    eigenvalues(a)
        .into_iter()
        .map(|l| if l.re.is_nan() { 0.0 } else { stable_step_for(l) })
        .fold(f64::INFINITY, f64::min)
}

/// The effective matrices at every knot and segment midpoint up to
/// `t_end` where a stability bound is evaluated. Only the signals of the
/// temperatures' coefficients enter the matrix (the others shift the
/// constant term), so points that share them give one matrix.
///
/// Where the oil follows a viscosity law the Jacobian depends on the state
/// too: at each such point it is taken at the uniform states of
/// [`oil_probe_temperatures`] (the bound of a plan; a run re-checks the
/// states it visits, [`check_state_step`]).
fn probe_matrices(aff: &Affine, probes: &Probes) -> Vec<Matrix> {
    let n = aff.n;
    let mut out = Vec::new();
    for p in unique_matrix_probes(aff, probes) {
        let s = &probes.signals[p];
        match &aff.oil {
            None => out.push(aff.eval(s)),
            Some(_) => {
                // The groups' matrices depend on the signals only: once
                // per point for its temperatures.
                let groups = aff.group_matrices(s);
                for t in oil_probe_temperatures(aff, s) {
                    out.push(aff.jacobian_with(&groups, &vec![t; n]));
                }
            }
        }
    }
    out
}

/// The signals at every knot and segment midpoint of a schedule up to a
/// horizon, where a stability bound is evaluated (computed once per case).
#[derive(Debug)]
pub struct Probes {
    pub signals: Vec<Vec<f64>>,
    /// What the first constant-oil system checked at these points leaves
    /// for the others of its structure ([`ProbeScales`]).
    scales: std::sync::OnceLock<ProbeScales>,
}

/// A copy has the same points; its scales are made again on first use.
impl Clone for Probes {
    fn clone(&self) -> Probes {
        Probes { signals: self.signals.clone(), scales: std::sync::OnceLock::new() }
    }
}

impl PartialEq for Probes {
    fn eq(&self, other: &Probes) -> bool {
        self.signals == other.signals
    }
}

/// For one network structure (constant oil): the probe points that give
/// distinct matrices, and for each the scaling of Gershgorin's bound of
/// the first system checked (`None` where it had none) and its live
/// nodes. Gershgorin's theorem holds for any positive scaling, so another
/// draw's matrix at the same point is bounded with it by one pass over its
/// rows, without solving for its own scaling ([`scaled_disc_step`]).
#[derive(Debug)]
struct ProbeScales {
    /// The structure these are for (its address: every system of a case
    /// shares one).
    structure: usize,
    unique: Vec<usize>,
    scale: Vec<Option<(Vec<f64>, u64)>>,
    /// Per probe point, the balancing of the first system's matrix there
    /// ([`balancing`]), for the power bound of the others'.
    balance: Vec<Vec<f64>>,
    /// Per probe point and test (0: the matrix's own Gershgorin scaling
    /// where the shared one fell short, 1: the contraction test), how often
    /// it was tried and how often it cleared the matrix: a test that almost
    /// never does there is skipped for the eigenvalues (which decide either
    /// way).
    tally: Vec<[[std::sync::atomic::AtomicU32; 2]; 2]>,
    /// Where the matrix coefficients go in [`stable_lanes_at`]'s lanes
    /// (`None` above its size).
    layout: Option<lanes::Layout>,
}

/// The tests whose record [`ProbeScales`] keeps.
#[derive(Clone, Copy)]
enum Test {
    OwnScaling = 0,
    Contraction = 1,
}

impl ProbeScales {
    /// Tries of a test before its record counts.
    const TRIES: u32 = 64;

    /// Whether test `t` is worth trying at probe `u`: until it has been
    /// tried [`Self::TRIES`] times, and after that where it cleared at least
    /// one matrix in 16.
    fn worth(&self, u: usize, t: Test) -> bool {
        let [tries, wins] = &self.tally[u][t as usize];
        let (n, w) = (tries.load(Relaxed), wins.load(Relaxed));
        n < Self::TRIES || w * 16 >= n
    }

    fn record(&self, u: usize, t: Test, cleared: bool) {
        let [tries, wins] = &self.tally[u][t as usize];
        tries.fetch_add(1, Relaxed);
        if cleared {
            wins.fetch_add(1, Relaxed);
        }
    }

    /// Whether `dt` is a stable RK4 step of `a`, the matrix of a system at
    /// probe `u` that its power bound did not clear: the shared scaling's
    /// discs, `a`'s own and the contraction of the step map where they are
    /// worth trying there, the eigenvalues where all fail.
    fn stable_beyond_power(&self, u: usize, a: &Matrix, dt: f64) -> bool {
        if self.scale[u].as_ref().is_some_and(|(x, live)| refined_disc_step(a, x, *live, dt) >= dt) {
            return true;
        }
        let (own, contraction) = (self.worth(u, Test::OwnScaling), self.worth(u, Test::Contraction));
        if own || contraction {
            let (g, x) = gershgorin(a);
            if own {
                self.record(u, Test::OwnScaling, g >= dt);
            }
            if g >= dt {
                return true;
            }
            if let Some(x) = x.as_deref().filter(|_| contraction) {
                let cleared = step_map_contracts(a, dt, x);
                self.record(u, Test::Contraction, cleared);
                if cleared {
                    return true;
                }
            }
        }
        eigenvalues_stable(a, dt)
    }
}

impl Probes {
    pub fn of(schedule: &Schedule, t_end: f64) -> Probes {
        let mut signals: Vec<Vec<f64>> = Vec::new();
        for s in schedule.probe_points(t_end) {
            if !signals.iter().any(|x| x.iter().zip(&s).all(|(a, b)| a.to_bits() == b.to_bits())) {
                signals.push(s);
            }
        }
        Probes { signals, scales: std::sync::OnceLock::new() }
    }

    /// The scales for `aff`'s structure, made from `aff` on first use;
    /// `None` where the oil follows a law or another structure made them.
    fn scales_for(&self, aff: &Affine) -> Option<&ProbeScales> {
        if aff.oil.is_some() || aff.n > 64 {
            return None;
        }
        let key = std::sync::Arc::as_ptr(&aff.structure) as usize;
        let sc = self.scales.get_or_init(|| {
            let unique = unique_matrix_probes(aff, self);
            let scale = unique
                .iter()
                .map(|&p| {
                    let a = aff.eval(&self.signals[p]);
                    gershgorin(&a).1.map(|x| (x, live_mask(&live_nodes(&a))))
                })
                .collect();
            let balance = unique.iter().map(|&p| balancing(&aff.eval(&self.signals[p]))).collect();
            let tally = unique.iter().map(|_| Default::default()).collect();
            let layout = lanes::Layout::of(aff);
            ProbeScales { structure: key, unique, scale, balance, tally, layout }
        });
        (sc.structure == key).then_some(sc)
    }
}

/// The probe points of `probes` whose matrices differ for `aff`'s
/// structure: only the signals of the temperatures' coefficients enter the
/// matrix, so points that share them give one matrix.
fn unique_matrix_probes(aff: &Affine, probes: &Probes) -> Vec<usize> {
    let n = aff.n;
    let mut in_matrix = vec![false; aff.nsig()];
    for e in &aff.structure.entries {
        if (e.col as usize) < n {
            in_matrix[e.signal as usize] = true;
        }
    }
    let mut seen: Vec<Vec<u64>> = Vec::new();
    let mut out = Vec::new();
    for (p, s) in probes.signals.iter().enumerate() {
        let key: Vec<u64> = s.iter().zip(&in_matrix).filter(|(_, m)| **m).map(|(x, _)| x.to_bits()).collect();
        if !seen.contains(&key) {
            seen.push(key);
            out.push(p);
        }
    }
    out
}

/// Live nodes (up to 64, from [`live_nodes`]) as a bit mask.
fn live_mask(live: &[usize]) -> u64 {
    live.iter().fold(0, |m, &k| m | 1 << k)
}

/// [`scaled_disc_step`] with the scaling `x`, and failing that with `x`
/// moved twice towards `a`'s own scaling (a Jacobi sweep of `M x = 1` for
/// `a`'s comparison matrix `M`, which [`gershgorin`] solves exactly): the
/// largest of the three bounds, each a valid one.
fn refined_disc_step(a: &Matrix, x: &[f64], live: u64, h: f64) -> f64 {
    let mut best = scaled_disc_step(a, x, live);
    let n = a.n();
    // On the stack: this runs for most probe matrices of every draw (the
    // shared scalings are for networks of up to 64 nodes).
    let shared = x;
    let (mut x, mut next) = ([0.0; 64], [0.0; 64]);
    x[..n].copy_from_slice(&shared[..n]);
    for _ in 0..2 {
        if best >= h {
            break;
        }
        for (k, nk) in next[..n].iter_mut().enumerate() {
            *nk = if live & (1 << k) == 0 {
                0.0
            } else {
                let row = &a[k][..n];
                let off: f64 = row.iter().enumerate().filter(|&(j, _)| j != k).map(|(j, v)| v.abs() * x[j]).sum();
                (1.0 + off) / -row[k]
            };
        }
        if next[..n].iter().enumerate().any(|(k, &v)| live & (1 << k) != 0 && !(v > 0.0 && v.is_finite())) {
            break;
        }
        x = next;
        best = best.max(scaled_disc_step(a, &x[..n], live));
    }
    best
}

/// Gershgorin's bound of `a` ([`gershgorin_step`]'s discs in RK4's disk)
/// with a given scaling `x` of the live nodes `live`: 0 where a disc is
/// not inside (a row not dominant in this scaling), or where `a`'s live
/// nodes are not `live`. Never above the exact bound, like any scaling's.
fn scaled_disc_step(a: &Matrix, x: &[f64], live: u64) -> f64 {
    let n = a.n();
    let mut h = f64::INFINITY;
    let mut seen = 0u64;
    for k in 0..n {
        let row = &a[k][..n];
        if row.iter().all(|&v| v == 0.0) {
            continue;
        }
        seen |= 1 << k;
        if live & (1 << k) == 0 {
            return 0.0;
        }
        let d = -row[k];
        // The radius from the scaled row itself over the live columns (not
        // from an identity of the scaling, so that round-off in a solve
        // cannot shrink it).
        let mut radius = 0.0;
        for (j, &v) in row.iter().enumerate() {
            if j != k && live & (1 << j) != 0 {
                radius += v.abs() * x[j];
            }
        }
        let radius = radius / x[k];
        if !(d > 0.0 && d.is_finite() && radius <= d) {
            return 0.0;
        }
        h = h.min(2.0 * RK4_DISK / (d + radius));
    }
    if seen != live {
        return 0.0;
    }
    // A safety factor for the round-off of the bound itself.
    h * (1.0 - 1e-9)
}

/// Span of the uniform probe states above the initial temperature (K).
pub const OIL_PROBE_SPAN_K: f64 = 200.0;

/// The lowest uniform temperature (K) at which a flow of `aff` runs away
/// at signals `s` (found to 1e-9 K), if one does within
/// [`OIL_PROBE_SPAN_K`] of the initial temperature.
pub fn uniform_runaway_k(aff: &Affine, s: &[f64]) -> Option<f64> {
    let oil = aff.oil.as_ref()?;
    let runs = |t: f64| aff.runaway(s, &vec![t; aff.n]).is_some();
    let (mut lo, mut hi) = (oil.t0_k, oil.t0_k + OIL_PROBE_SPAN_K);
    if !runs(hi) {
        return None;
    }
    if runs(lo) {
        return Some(lo);
    }
    while hi - lo > 1e-9 {
        let mid = 0.5 * (lo + hi);
        if runs(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi)
}

/// The uniform temperatures (K) at which a plan bounds the step of a
/// system whose oil follows a law, at signals `s`: from the initial
/// temperature up by 40 K steps to [`OIL_PROBE_SPAN_K`] above it, and no
/// hotter than where a flow runs away (the variant fails there anyway).
pub fn oil_probe_temperatures(aff: &Affine, s: &[f64]) -> Vec<f64> {
    let Some(oil) = &aff.oil else { return Vec::new() };
    let mut top = oil.t0_k + OIL_PROBE_SPAN_K;
    if let Some(r) = uniform_runaway_k(aff, s) {
        top = top.min(r - 1e-3);
    }
    let mut out = vec![oil.t0_k];
    let mut t = oil.t0_k + 40.0;
    while t < top {
        out.push(t);
        t += 40.0;
    }
    if top > oil.t0_k {
        out.push(top);
    }
    out
}

/// For a system whose oil follows a law: whether `h` is a stable RK4 step
/// of its Jacobian at state `y` and signals `s` (Gershgorin's bound, the
/// contraction test and the power bound first, the eigenvalues only where
/// none clears `h`); `Err` is the largest stable step there.
pub fn check_state_step(aff: &Affine, s: &[f64], y: &[f64], h: f64) -> Result<(), f64> {
    let j = aff.jacobian(s, y);
    if matrix_step_stable(&j, h) {
        Ok(())
    } else {
        Err(stable_step_matrix(&j))
    }
}

/// Whether `h` is a stable RK4 step of matrix `a`: the power bound of the
/// spectral radius first ([`spectral_radius_clears`], no solve), then
/// Gershgorin's bound, then the contraction of the step map in its scaled
/// norm, the eigenvalues only where all fail.
fn matrix_step_stable(a: &Matrix, h: f64) -> bool {
    if spectral_radius_clears(a, h, None) {
        return true;
    }
    let (g, x) = gershgorin(a);
    if g >= h || x.is_some_and(|x| step_map_contracts(a, h, &x)) {
        return true;
    }
    eigenvalues_stable(a, h)
}

/// Whether `h` is a stable RK4 step of `a` by its eigenvalues: every one
/// with a negative real part inside the stability region.
fn eigenvalues_stable(a: &Matrix, h: f64) -> bool {
    let ev = eigenvalues(a);
    !ev.iter().any(|&l| l.re.is_nan() || (l.re < 0.0 && rk4_amplification_sq(l * h) > 1.0 + 1e-12))
}

/// The radius of a disk `|z + c| <= c` inside RK4's stability region: the
/// largest such disk has `c = 1.39264...` (it touches the region's real
/// limit, -2.785); this is rounded down. A test checks the disk's boundary.
pub const RK4_DISK: f64 = 1.39;

/// A lower bound of the largest stable RK4 step of an effective matrix,
/// from Gershgorin's discs and no eigenvalue.
///
/// Every eigenvalue of `A` lies in a disc centred on a diagonal entry
/// `a_kk` with radius `r_k = sum_j |a_kj| x_j / x_k`, for any positive
/// scaling `x` (Gershgorin's theorem on `X^-1 A X`); a disc of `h A`
/// inside `|z + c| <= c` is inside RK4's stability region. The scaling is
/// the one that makes every row strictly dominant where that is possible:
/// `x` solves `M x = 1` for the comparison matrix `M` (`|a_kk|` on the
/// diagonal, `-|a_kj|` off it), which gives `r_k = |a_kk| - 1/x_k` and the
/// bound `2 c / (2 |a_kk| - 1/x_k)`. Rows and columns that are all zero are
/// neutral modes and are left out. Where `M x = 1` has no positive
/// solution (the matrix is not an H-matrix) or a diagonal entry is not
/// negative, the bound proves nothing and is 0. Never above
/// [`stable_step_matrix`].
pub fn gershgorin_step(a: &Matrix) -> f64 {
    gershgorin(a).0
}

/// The nodes whose row is not all zero (an all-zero row is a node with no
/// dynamics: eigenvalue 0, and it drops out of the others' spectrum).
fn live_nodes(a: &Matrix) -> Vec<usize> {
    let n = a.n();
    (0..n).filter(|&k| (0..n).any(|j| a[k][j] != 0.0)).collect()
}

/// [`gershgorin_step`] and the scaling it used (`x[k]` for node `k`, 0 for
/// the nodes left out), if there is one.
fn gershgorin(a: &Matrix) -> (f64, Option<Vec<f64>>) {
    match a.n() {
        0..=8 => gershgorin_cap::<8>(a),
        9..=16 => gershgorin_cap::<16>(a),
        17..=32 => gershgorin_cap::<32>(a),
        _ => gershgorin_cap::<64>(a),
    }
}

/// [`gershgorin`] with its working arrays on the stack, for up to `CAP` nodes.
fn gershgorin_cap<const CAP: usize>(a: &Matrix) -> (f64, Option<Vec<f64>>) {
    let n = a.n();
    let live = live_nodes(a);
    let m = live.len();
    if m == 0 {
        return (f64::INFINITY, None);
    }
    // [M | 1] on the live nodes.
    let mut mat = [[0.0; CAP]; CAP];
    let mut rhs = [1.0; CAP];
    for (r, &k) in live.iter().enumerate() {
        let d = -a[k][k];
        if !(d > 0.0 && d.is_finite()) {
            return (0.0, None);
        }
        for (c, &j) in live.iter().enumerate() {
            mat[r][c] = if r == c { d } else { -a[k][j].abs() };
        }
    }
    // Gaussian elimination with partial pivoting.
    for col in 0..m {
        let piv = (col..m).max_by(|&x, &y| mat[x][col].abs().total_cmp(&mat[y][col].abs())).unwrap_or(col);
        mat.swap(col, piv);
        rhs.swap(col, piv);
        let p = mat[col][col];
        if p.abs() < 1e-300 {
            return (0.0, None);
        }
        for r in col + 1..m {
            let f = mat[r][col] / p;
            for c in col..m {
                mat[r][c] -= f * mat[col][c];
            }
            rhs[r] -= f * rhs[col];
        }
    }
    let mut x = [0.0; CAP];
    for r in (0..m).rev() {
        let mut v = rhs[r];
        for c in r + 1..m {
            v -= mat[r][c] * x[c];
        }
        x[r] = v / mat[r][r];
    }
    let mut scale = vec![0.0; n];
    for (r, &k) in live.iter().enumerate() {
        if !(x[r] > 0.0 && x[r].is_finite()) {
            return (0.0, None);
        }
        scale[k] = x[r];
    }
    (scaled_disc_step(a, &scale, live_mask(&live)), Some(scale))
}

/// Whether RK4's step map `R(h A)` is provably a contraction in the norm
/// scaled by `x`: `max_k sum_j |R_kj| x_j / x_k <= 1` bounds its spectral
/// radius by 1, so every eigenvalue of `h A` is inside the stability
/// region, which is what the eigenvalue test checks. Three products of
/// matrices instead of an eigenvalue problem; where it does not prove it,
/// the eigenvalues decide.
fn step_map_contracts(a: &Matrix, h: f64, x: &[f64]) -> bool {
    match a.n() {
        0..=8 => step_map_contracts_cap::<8>(a, h, x),
        9..=16 => step_map_contracts_cap::<16>(a, h, x),
        17..=32 => step_map_contracts_cap::<32>(a, h, x),
        _ => step_map_contracts_cap::<64>(a, h, x),
    }
}

/// [`step_map_contracts`] with its working arrays on the stack.
fn step_map_contracts_cap<const CAP: usize>(a: &Matrix, h: f64, x: &[f64]) -> bool {
    let live = live_nodes(a);
    let m = live.len();
    // Z = h A on the live nodes, R = I + Z (I + Z/2 (I + Z/3 (I + Z/4))).
    let mut z = [[0.0; CAP]; CAP];
    for (r, &k) in live.iter().enumerate() {
        for (c, &j) in live.iter().enumerate() {
            z[r][c] = h * a[k][j];
        }
    }
    let mut p = [[0.0; CAP]; CAP];
    for r in 0..m {
        p[r][r] = 1.0;
    }
    for div in [4.0, 3.0, 2.0, 1.0] {
        // p <- I + (Z / div) p
        let mut q = [[0.0; CAP]; CAP];
        for r in 0..m {
            for c in 0..m {
                let mut acc = 0.0;
                for t in 0..m {
                    acc += z[r][t] * p[t][c];
                }
                q[r][c] = acc / div + if r == c { 1.0 } else { 0.0 };
            }
        }
        p = q;
    }
    live.iter().enumerate().all(|(r, &k)| {
        let row: f64 = live.iter().enumerate().map(|(c, &j)| p[r][c].abs() * x[j]).sum();
        // A margin for the round-off of the products.
        row <= x[k] * (1.0 - 1e-12)
    })
}

/// The radius of the left half-disk `|z| <= r, Re z <= 0` inside RK4's
/// stability region: the region's boundary in the left half-plane comes
/// no nearer the origin than 2.61558... (at 122.7 degrees); this is
/// rounded down. A test checks the half-disk's boundary.
pub const RK4_HALF_DISK: f64 = 2.615;

/// Squarings of the power bound of [`spectral_radius_clears`]: up to
/// `h A` to the 64th.
const POWER_SQUARINGS: usize = 6;

/// What a norm bound of `h rho` must not exceed to clear a step:
/// [`RK4_HALF_DISK`] less a margin far above the round-off of the bound's
/// products (the power bound, its first norm and the per-signal sums).
const HALF_DISK_TARGET: f64 = RK4_HALF_DISK * (1.0 - 1e-6);

/// Whether every eigenvalue of `h a` lies within [`RK4_HALF_DISK`] of the
/// origin, proven by the bound `rho(Z) <= ||Z^k||^(1/k)` for `k = 1, 2, 4,
/// ..., 64` (the smaller of the infinity and the 1 norm). That puts every
/// eigenvalue with a negative real part inside RK4's stability region, and
/// the others are growth, not a step limit: what the eigenvalue test
/// checks. On a thermal network the fastest modes dominate the powers
/// within a few squarings, so this clears matrices whose fast modes are
/// well inside the region, also where a flow loop makes them a complex
/// pair that neither Gershgorin's discs nor the contraction of the step
/// map can clear; `k = 1` alone clears the slow probe points in one pass.
/// The norms are of `D^-1 Z D` for the diagonal similarity `d` where one
/// is given (any positive one gives a valid bound; [`balancing`] one that
/// needs fewer squarings).
pub fn spectral_radius_clears(a: &Matrix, h: f64, d: Option<&[f64]>) -> bool {
    if a.n() <= 8 {
        spectral_radius_clears_8(a, h, d)
    } else {
        spectral_radius_clears_portable(a, h, d)
    }
}

/// A diagonal similarity `d` that balances `a` (Osborne's iteration, as
/// LAPACK's `gebal` does): the off-diagonal row and column sums of
/// `D^-1 a D` made about equal, which shrinks its norms towards its
/// spectral radius, so that [`spectral_radius_clears`] needs fewer
/// squarings. Any positive `d` gives a valid bound.
pub fn balancing(a: &Matrix) -> Vec<f64> {
    let n = a.n();
    let mut d = vec![1.0; n];
    for _ in 0..8 {
        for i in 0..n {
            let (mut r, mut c) = (0.0, 0.0);
            for j in (0..n).filter(|&j| j != i) {
                r += a[i][j].abs() * d[j] / d[i];
                c += a[j][i].abs() * d[i] / d[j];
            }
            if r > 0.0 && c > 0.0 && r.is_finite() && c.is_finite() {
                d[i] *= (r / c).sqrt();
            }
        }
    }
    d
}

/// [`spectral_radius_clears`] by the portable loops on every CPU (what it
/// runs above 8 nodes; the tests compare the AVX-512 form with it).
pub fn spectral_radius_clears_portable(a: &Matrix, h: f64, d: Option<&[f64]>) -> bool {
    match a.n() {
        0..=8 => spectral_radius_clears_cap::<8>(a, h, d),
        9..=16 => spectral_radius_clears_cap::<16>(a, h, d),
        17..=32 => spectral_radius_clears_cap::<32>(a, h, d),
        _ => spectral_radius_clears_cap::<64>(a, h, d),
    }
}

/// [`spectral_radius_clears_cap`] for up to 8 nodes: with AVX-512
/// intrinsics where the CPU has them ([`power_bound_avx512`]), else the
/// portable loops compiled for AVX2 where it has that.
fn spectral_radius_clears_8(a: &Matrix, h: f64, d: Option<&[f64]>) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(a: &Matrix, h: f64, d: Option<&[f64]>) -> bool {
            spectral_radius_clears_cap::<8>(a, h, d)
        }
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked on the line above).
            return unsafe { power_bound_avx512(a, h, d) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            return unsafe { avx2(a, h, d) };
        }
    }
    spectral_radius_clears_cap::<8>(a, h, d)
}

/// `min(||B||_1, ||B||_inf)` of the `m x m` matrix whose entry `(k, j)` is
/// `entry(k, j)` (`m <= CAP`); NaN where an entry is not a number (not
/// `f64::max`, which would drop it).
#[inline(always)]
fn min_norm<const CAP: usize>(m: usize, entry: impl Fn(usize, usize) -> f64) -> f64 {
    let (mut sums, mut cols) = ([0.0f64; CAP], [0.0f64; CAP]);
    for (k, row) in sums[..m].iter_mut().enumerate() {
        let mut sum = 0.0;
        for (j, c) in cols[..m].iter_mut().enumerate() {
            let v = entry(k, j).abs();
            sum += v;
            *c += v;
        }
        *row = sum;
    }
    smaller_norm(&sums[..m], &cols[..m])
}

/// `min(max rows, max cols)` of a matrix's absolute row and column sums:
/// the smaller of its infinity and 1 norms, NaN where a sum is (a NaN entry
/// makes both its row's and its column's sum NaN).
#[inline(always)]
fn smaller_norm(rows: &[f64], cols: &[f64]) -> f64 {
    let (r, c) = (max_of(rows), max_of(cols));
    if r < c {
        r
    } else {
        c
    }
}

/// The larger of `x` and `y`, NaN where either is (not `f64::max`, which
/// would drop it): a norm with a NaN must fail the tests.
#[inline(always)]
fn nan_max(x: f64, y: f64) -> f64 {
    if y > x || y.is_nan() {
        y
    } else {
        x
    }
}

/// The largest of `v` and 0 by [`nan_max`] (NaN where any is), in four
/// chains and then a tree: the maximum of a set does not depend on the
/// order, and a NaN anywhere gives NaN, so this is the sequential fold's
/// answer with a quarter of its dependency chain (the fold's chain of
/// compares was an eighth of the plan's time).
#[inline(always)]
fn max_of(v: &[f64]) -> f64 {
    let mut m = [0.0f64; 4];
    for c in v.chunks(4) {
        for (mi, &x) in m.iter_mut().zip(c) {
            *mi = nan_max(*mi, x);
        }
    }
    nan_max(nan_max(m[0], m[1]), nan_max(m[2], m[3]))
}

/// [`spectral_radius_clears_cap`] for up to 8 nodes with the eight rows of
/// `D^-1 Z D` and of its powers in AVX-512 registers: a squaring is 64
/// fused multiply-adds, the norms vector sums (the portable loops spent
/// most of their time moving the rows through memory). The same test,
/// rounded differently; every bound it proves is as valid. The caller
/// checks that the CPU has AVX-512F; `a` has at most 8 nodes and `d`, if
/// given, a value for each.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn power_bound_avx512(a: &Matrix, h: f64, d: Option<&[f64]>) -> bool {
    use std::arch::x86_64::*;
    let n = a.n();
    debug_assert!(n <= 8);
    // k = 1 by scalar loads: `a` has just been written entry by entry, and
    // vector loads of it would stall on those stores; most probe matrices
    // stop here.
    let mut inv = [h; 8];
    if let Some(d) = d {
        for (v, &dk) in inv.iter_mut().zip(&d[..n]) {
            *v = h / dk;
        }
    }
    let first = min_norm::<8>(n, |k, j| inv[k] * a[k][j] * d.map_or(1.0, |d| d[j]));
    if !first.is_finite() {
        return false;
    }
    if first <= HALF_DISK_TARGET {
        return true;
    }
    let mask = ((1u32 << n) - 1) as __mmask8;
    // SAFETY (the masked loads): row k of `a` has n + 1 values, `d` n.
    let dv = match d {
        Some(d) => unsafe { _mm512_maskz_loadu_pd(mask, d.as_ptr()) },
        None => _mm512_set1_pd(1.0),
    };
    let mut r = [_mm512_setzero_pd(); 8];
    for (k, row) in r.iter_mut().enumerate().take(n) {
        let hk = _mm512_set1_pd(inv[k]);
        *row = _mm512_mul_pd(_mm512_mul_pd(hk, unsafe { _mm512_maskz_loadu_pd(mask, a[k].as_ptr()) }), dv);
    }
    let mut test = PowerTest::new();
    let mut nrm = rows_norm_avx512(&r);
    loop {
        if let Some(answer) = test.verdict(nrm) {
            return answer;
        }
        let scale = _mm512_set1_pd(test.rescale(nrm));
        #[repr(C, align(64))]
        struct Rows([[f64; 8]; 8]);
        let mut buf = Rows([[0.0; 8]; 8]);
        for (row, out) in r.iter_mut().zip(buf.0.iter_mut()) {
            *row = _mm512_mul_pd(*row, scale);
            // SAFETY: 8 doubles on a 64-byte line.
            unsafe { _mm512_store_pd(out.as_mut_ptr(), *row) };
        }
        // Read back from memory: the compiler otherwise broadcasts each
        // entry from its register by shuffles, 64 on the port the
        // multiply-adds also need (a quarter of the plan's time); from
        // memory each broadcast is a load.
        let buf = std::hint::black_box(&buf);
        let sq: [__m512d; 8] = std::array::from_fn(|i| {
            let mut acc = _mm512_mul_pd(_mm512_set1_pd(buf.0[i][0]), r[0]);
            for t in 1..8 {
                acc = _mm512_fmadd_pd(_mm512_set1_pd(buf.0[i][t]), r[t], acc);
            }
            acc
        });
        r = sq;
        nrm = rows_norm_avx512(&r);
    }
}

/// `min(||B||_1, ||B||_inf)` of the matrix whose rows are `r`; NaN where
/// an entry is not a number.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn rows_norm_avx512(r: &[std::arch::x86_64::__m512d; 8]) -> f64 {
    use std::arch::x86_64::*;
    let ab: [__m512d; 8] = std::array::from_fn(|i| _mm512_abs_pd(r[i]));
    let cols = _mm512_add_pd(
        _mm512_add_pd(_mm512_add_pd(ab[0], ab[1]), _mm512_add_pd(ab[2], ab[3])),
        _mm512_add_pd(_mm512_add_pd(ab[4], ab[5]), _mm512_add_pd(ab[6], ab[7])),
    );
    // A NaN entry makes its column's sum NaN: caught here, so the rows'
    // maximum below needs no NaN rule (and is a tree, not a chain).
    if _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(cols, cols) != 0 {
        return f64::NAN;
    }
    let sums: [f64; 8] = std::array::from_fn(|i| _mm512_reduce_add_pd(ab[i]));
    let m = |a: usize| sums[a].max(sums[a + 1]);
    let rows = m(0).max(m(2)).max(m(4).max(m(6)));
    rows.min(_mm512_reduce_max_pd(cols))
}

/// [`spectral_radius_clears`] with its working arrays on the stack. Up to
/// 8 nodes the products run over all 8 rows and columns (zero padding adds
/// only zero eigenvalues), so that their loops have a fixed length and each
/// row is one vector. The powers are rescaled by exact powers of two (no
/// overflow, no rounding in the scaling), and the bound carries a margin
/// far above the round-off of the products.
#[inline(always)]
fn spectral_radius_clears_cap<const CAP: usize>(a: &Matrix, h: f64, d: Option<&[f64]>) -> bool {
    let n = a.n();
    let m = if CAP == 8 { 8 } else { n };
    // Z = D^-1 (h A) D.
    let mut b = [[0.0; CAP]; CAP];
    for (k, row) in b.iter_mut().enumerate().take(n) {
        match d {
            Some(d) => {
                let hk = h / d[k];
                for ((v, &x), &dj) in row.iter_mut().zip(&a[k][..n]).zip(&d[..n]) {
                    *v = hk * x * dj;
                }
            }
            None => {
                for (v, &x) in row.iter_mut().zip(&a[k][..n]) {
                    *v = h * x;
                }
            }
        }
    }
    let norm = |b: &[[f64; CAP]; CAP]| min_norm::<CAP>(m, |k, j| b[k][j]);
    let mut test = PowerTest::new();
    let mut nrm = norm(&b);
    loop {
        if let Some(answer) = test.verdict(nrm) {
            return answer;
        }
        let scale = test.rescale(nrm);
        for row in b[..m].iter_mut() {
            for v in row[..m].iter_mut() {
                *v *= scale;
            }
        }
        let mut sq = [[0.0; CAP]; CAP];
        for (out, brow) in sq[..m].iter_mut().zip(&b[..m]) {
            for (&brt, bt) in brow[..m].iter().zip(&b[..m]) {
                for (o, &v) in out[..m].iter_mut().zip(&bt[..m]) {
                    *o += brt * v;
                }
            }
        }
        b = sq;
        nrm = norm(&b);
    }
}

/// The bookkeeping of the power bound: the current power `Z^k = 2^e B`,
/// so that `||Z^k|| <= target^k` is `||B|| <= target^k 2^-e`, with `B`
/// rescaled by an exact power of two before each squaring (no overflow,
/// no rounding in the scaling).
struct PowerTest {
    e: i64,
    /// `RK4_HALF_DISK^k`, less a margin far above the round-off of the
    /// products.
    target: f64,
    squarings: usize,
}

impl PowerTest {
    fn new() -> PowerTest {
        PowerTest { e: 0, target: HALF_DISK_TARGET, squarings: 0 }
    }

    fn pow2(e: i64) -> f64 {
        f64::from_bits(((1023 + e) as u64) << 52)
    }

    /// The answer where `||B|| = nrm` gives one: `false` for a norm that
    /// is not a number, exponents beyond the test's range or the last
    /// power; `true` where `Z^k` has vanished (every eigenvalue 0) or is
    /// within the target; `None` to square on.
    fn verdict(&self, nrm: f64) -> Option<bool> {
        if !nrm.is_finite() || self.e.abs() > 900 {
            return Some(false);
        }
        if nrm < f64::MIN_POSITIVE || nrm <= self.target * Self::pow2(-self.e) {
            return Some(true);
        }
        (self.squarings == POWER_SQUARINGS).then_some(false)
    }

    /// The power of two to multiply `B` (of norm `nrm`) by before it is
    /// squared, and the bookkeeping of the square.
    fn rescale(&mut self, nrm: f64) -> f64 {
        let shift = ((nrm.to_bits() >> 52) & 0x7ff) as i64 - 1023;
        self.e = 2 * (self.e + shift);
        self.target *= self.target;
        self.squarings += 1;
        Self::pow2(-shift)
    }
}

/// A probe matrix with its Gershgorin bound and the scaling of the bound.
type Probe = (f64, Matrix, Option<Vec<f64>>);

/// The probe matrices with their Gershgorin bounds, smallest bound first.
fn probes_by_bound(aff: &Affine, probes: &Probes) -> Vec<Probe> {
    let mut out: Vec<Probe> = probe_matrices(aff, probes)
        .into_iter()
        .map(|a| {
            let (g, x) = gershgorin(&a);
            (g, a, x)
        })
        .collect();
    out.sort_by(|x, y| x.0.total_cmp(&y.0));
    out
}

/// The largest stable RK4 step over the whole schedule up to `t_end`, if
/// it is below `floor`; otherwise some value at or above `floor`. The
/// eigenvalues of a probe matrix are computed only where its Gershgorin
/// bound does not already clear the smallest step found (or `floor`), so a
/// value below `floor` is exact, not an estimate.
pub fn stable_step_below(aff: &Affine, schedule: &Schedule, t_end: f64, floor: f64) -> f64 {
    stable_step_below_at(aff, &Probes::of(schedule, t_end), floor)
}

/// [`stable_step_below`] at the probe points `probes`.
pub fn stable_step_below_at(aff: &Affine, probes: &Probes, floor: f64) -> f64 {
    let mut best = f64::INFINITY;
    for (g, a, _) in probes_by_bound(aff, probes) {
        if g >= best.min(floor) {
            break;
        }
        best = best.min(stable_step_matrix(&a));
    }
    best
}

/// The cheapest lower bound of [`stable_step`]: the smallest Gershgorin
/// bound over the probe matrices.
pub fn stable_step_lower_bound(aff: &Affine, schedule: &Schedule, t_end: f64) -> f64 {
    probes_by_bound(aff, &Probes::of(schedule, t_end)).first().map_or(f64::INFINITY, |p| p.0)
}

/// The largest stable RK4 step over the whole schedule up to `t_end`
/// (exact: the eigenvalues of every probe matrix whose Gershgorin bound
/// does not clear it).
pub fn stable_step(aff: &Affine, schedule: &Schedule, t_end: f64) -> f64 {
    stable_step_below(aff, schedule, t_end, f64::INFINITY)
}

/// Whether `dt` is a stable RK4 step over the whole schedule: a probe
/// matrix whose Gershgorin bound is at least `dt`, or whose step map is a
/// contraction in the scaled norm, is stable without an eigenvalue; the
/// others get one evaluation of `R` per eigenvalue (the stable steps along
/// each eigenvalue's ray form one interval from 0 for these dissipative
/// systems).
pub fn is_stable_step(aff: &Affine, schedule: &Schedule, t_end: f64, dt: f64) -> bool {
    is_stable_step_at(aff, &Probes::of(schedule, t_end), dt)
}

/// Per signal, the absolute row and column sums of a system's matrix
/// coefficients that carry it: `||A(s)|| <= sum_sig |s_sig| ||C_sig||`
/// for the infinity and the 1 norm (the triangle inequality over the
/// entries), so a probe point's norm is bounded without building its
/// matrix.
struct SignalSums {
    n: usize,
    /// The signals with a matrix coefficient, and per signal its `n` row
    /// sums then its `n` column sums.
    signals: Vec<(usize, Vec<f64>)>,
}

impl SignalSums {
    fn of(aff: &Affine) -> SignalSums {
        let n = aff.n;
        let mut signals: Vec<(usize, Vec<f64>)> = Vec::new();
        let st = &aff.structure;
        for i in st.group_entries(0) {
            let e = st.entries[i];
            let (row, col, sig) = (e.row as usize, e.col as usize, e.signal as usize);
            if col >= n {
                continue;
            }
            let at = match signals.iter().position(|(s, _)| *s == sig) {
                Some(at) => at,
                None => {
                    signals.push((sig, vec![0.0; 2 * n]));
                    signals.len() - 1
                }
            };
            let sums = &mut signals[at].1;
            sums[row] += aff.coef[i].abs();
            sums[n + col] += aff.coef[i].abs();
        }
        SignalSums { n, signals }
    }

    /// A bound of `min(||A(s)||_1, ||A(s)||_inf)` at signals `s` (NaN where
    /// a coefficient is not a number).
    fn norm_bound(&self, s: &[f64]) -> f64 {
        // Zeroing 128 sums for every probe point cost more than the sums.
        match self.n {
            0..=8 => self.norm_bound_cap::<16>(s),
            9..=64 => self.norm_bound_cap::<128>(s),
            _ => f64::INFINITY,
        }
    }

    /// [`SignalSums::norm_bound`] with `2 n <= CAP` sums on the stack.
    #[inline(always)]
    fn norm_bound_cap<const CAP: usize>(&self, s: &[f64]) -> f64 {
        let mut acc = [0.0f64; CAP];
        let acc = &mut acc[..2 * self.n];
        for (sig, sums) in &self.signals {
            let w = s[*sig].abs();
            for (a, &x) in acc.iter_mut().zip(sums) {
                *a += w * x;
            }
        }
        let (rows, cols) = acc.split_at(self.n);
        smaller_norm(rows, cols)
    }
}

/// [`is_stable_step`] at the probe points `probes`. With constant oil,
/// each probe matrix is first bounded with the scaling that the first
/// system's matrix at the same point gave (`scaled_disc_step`, one pass
/// over its rows, and two Jacobi sweeps towards its own); only where that
/// does not clear `dt` does it get its own scaling, the contraction test
/// and the eigenvalues, each of the first two skipped at a probe point
/// where it has stopped clearing matrices (`ProbeScales::worth`). The
/// answer is the same: each test only proves stability, and the
/// eigenvalues decide the rest.
pub fn is_stable_step_at(aff: &Affine, probes: &Probes, dt: f64) -> bool {
    if let Some(sc) = probes.scales_for(aff) {
        let mut a = Matrix::zeros(aff.n);
        let sums = SignalSums::of(aff);
        for (u, &p) in sc.unique.iter().enumerate() {
            if dt * sums.norm_bound(&probes.signals[p]) <= HALF_DISK_TARGET {
                // The power bound's first norm, by the triangle inequality,
                // without the matrix.
                continue;
            }
            aff.eval_group_into(0, &probes.signals[p], &mut a);
            if spectral_radius_clears(&a, dt, Some(&sc.balance[u])) {
                continue;
            }
            if !sc.stable_beyond_power(u, &a, dt) {
                return false;
            }
        }
        return true;
    }
    // With the oil law: 138 Jacobians a hot-day draw, most cleared by the
    // power bound without a Gershgorin solve.
    probe_matrices(aff, probes).iter().all(|a| matrix_step_stable(a, dt))
}

/// [`is_stable_step`], or the largest stable step where `dt` is not.
pub fn check_step(aff: &Affine, schedule: &Schedule, t_end: f64, dt: f64) -> Result<(), f64> {
    check_step_at(aff, &Probes::of(schedule, t_end), dt)
}

/// [`check_step`] at the probe points `probes`.
pub fn check_step_at(aff: &Affine, probes: &Probes, dt: f64) -> Result<(), f64> {
    if is_stable_step_at(aff, probes, dt) {
        Ok(())
    } else {
        Err(stable_step_below_at(aff, probes, f64::INFINITY))
    }
}

/// Why no step could be found or checked.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StepError {
    /// The case's `dt_s` is longer than the largest stable RK4 step.
    #[error("{dt} s is not a stable RK4 step for this case: the largest stable step is {stable:.4} s")]
    Unstable { dt: f64, stable: f64 },
    /// The accuracy check would need a grid longer than `MAX_STEPS`.
    #[error("the step {dt} s the accuracy check needs halved gives {steps} steps, more than {max}: the network's fastest modes are too fast for its horizon")]
    TooManySteps { dt: f64, steps: usize, max: usize },
    /// The search halved its way past its budget of check runs.
    #[error("no accurate step within {cap} variant-steps of checks: halving {dt} s still moves a recorded temperature by {change:.3} K (tolerance {tolerance} K), so the network's fastest modes are too fast for its horizon, or it heats without bound (check its inputs); a fixed simulation.dt_s is checked once instead")]
    NoAccurateStep { cap: usize, dt: f64, change: f64, tolerance: f64 },
    /// A check run failed (the backend's message).
    #[error("{0}")]
    Check(String),
}

/// The automatic step of the stability bound alone: half the bound,
/// through [`step_at_most`] (a round number, or a step that divides
/// `cap`, the output interval), and no longer than `cap`.
///
/// ```
/// use eha_sweep::integrate::auto_step;
/// assert_eq!(auto_step(0.4645, 10.0), 0.2);
/// assert_eq!(auto_step(2.0, 10.0), 1.0);
/// assert_eq!(auto_step(2.0 * (1.0 - 5e-13), 10.0), 1.0);
/// assert_eq!(auto_step(100.0, 10.0), 10.0);
/// // Just under a round number: 10/53 s, not 0.1 s.
/// assert_eq!(auto_step(0.38, 10.0), 10.0 / 53.0);
/// ```
pub fn auto_step(stable: f64, cap: f64) -> f64 {
    step_at_most(0.5 * stable, cap)
}

/// Least share of `target` that a round step may take before
/// [`step_at_most`] takes a divisor of the output interval instead: a
/// round number costs at most a quarter more steps.
pub const ROUND_STEP_SHARE: f64 = 0.8;

/// The step for a wanted step `target` on a grid whose output interval is
/// `cap`: [`round_step`] where it is at least [`ROUND_STEP_SHARE`] of the
/// target (0.2 s for 0.23 s), else the longest `cap / n` at or below it
/// (10/53 s for 0.19 s, where the round step would be 0.1 s, halving the
/// step for a bound just under a round number). Either divides `cap`
/// where `cap` is a round number, so the grid still lands on every output
/// time. A floor onto a set of steps (monotone, and `f(d) = d` for every
/// step it gives), which the plan's threshold test of `2 d` relies on.
pub fn step_at_most(target: f64, cap: f64) -> f64 {
    let t = target.min(cap);
    let round = round_step(t, cap);
    // Whether the round step is the one for `x`: strictly above the share
    // (with round_step's tolerance), so that a divisor at exactly 1.25 x a
    // round step gives itself.
    let round_for = |x: f64| round_step(x, cap) > ROUND_STEP_SHARE * x * (1.0 + 1e-12);
    if !t.is_finite() || round_for(t) {
        return round;
    }
    // The same relative tolerance as round_step: a target a hair below
    // cap/n gives cap/n.
    let n = (cap / (t * (1.0 + 1e-12))).ceil().max(1.0);
    let d = cap / n;
    // A divisor that the round rule would give a round step for is not
    // one of the steps (else it would not give itself).
    if round_for(d) {
        round
    } else {
        d.max(round)
    }
}

/// A step (s) as a person reads it, unit included: as written where it is
/// a short decimal (`0.2 s`, or a user's own `0.0125 s`), else as the
/// fraction of the output interval `cap` that [`step_at_most`] made it, with
/// its value to five significant digits (`10/57 s = 0.17544 s`), else with
/// every digit.
///
/// ```
/// use eha_sweep::integrate::step_text;
/// assert_eq!(step_text(0.2, 10.0), "0.2 s");
/// assert_eq!(step_text(10.0 / 57.0, 10.0), "10/57 s = 0.17544 s");
/// assert_eq!(step_text(0.1 + 0.2, 10.0), "0.30000000000000004 s");
/// ```
pub fn step_text(dt: f64, cap: f64) -> String {
    let plain = format!("{dt}");
    if plain.trim_start_matches("0.").len() <= 8 {
        return format!("{plain} s");
    }
    let n = (cap / dt).round();
    if (2.0..1e9).contains(&n) && cap / n == dt {
        return format!("{cap}/{n} s = {} s", significant(dt, 5));
    }
    format!("{plain} s")
}

/// `x` to `digits` significant digits, without trailing zeros.
fn significant(x: f64, digits: i32) -> String {
    let decimals = (digits - 1 - x.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// `target` rounded down to 1, 2, 2.5 or 5 times a power of ten, and no
/// longer than `cap`.
pub fn round_step(target: f64, cap: f64) -> f64 {
    let target = target.min(cap);
    if !target.is_finite() {
        return cap;
    }
    // The same relative tolerance for the decade as for its multiples, so
    // that a target a hair below a power of ten gives that power (and the
    // threshold test of `engine::plan::auto_step_over` agrees with this).
    let tolerant = target * (1.0 + 1e-12);
    let decade = 10f64.powf(tolerant.log10().floor());
    let mut best = decade;
    for m in [1.0, 2.0, 2.5, 5.0] {
        if m * decade <= tolerant {
            best = m * decade;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The matrix (from the power bound's property test) whose
    /// eigenvalues nalgebra returns with two NaN imaginary parts: every
    /// eigenvalue now finite, summing to the trace, its three nonzero
    /// ones those of its lower-right block.
    #[test]
    fn the_eigenvalues_of_a_matrix_nalgebra_answers_with_nan_are_finite() {
        let rows: [[f64; 10]; 10] = [
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [
                0.0,
                0.0,
                0.0,
                0.0,
                -0.1872093162258135,
                -2.2891011601734563,
                -1.7160300391611554,
                -2.070079594644326,
                1.1536245246522274,
                0.0,
            ],
            [
                -0.20043748283525425,
                1.170255337316107,
                2.8733496434205326,
                -1.5510746241499695,
                -1.8644053745346538,
                2.0347210306130408,
                2.0145850386705195,
                1.2086802165183623,
                -1.6383567392540366,
                0.0,
            ],
            [
                2.916222737824939,
                -0.2897638156167004,
                -0.599821758202063,
                2.6854551095345647,
                1.6891120197419722,
                -2.7038261609896144,
                -0.89944652486829,
                1.0362805109532638,
                2.985972227652388,
                0.0,
            ],
            [
                1.999667287926298,
                -0.33372906313219286,
                -2.0615565928410517,
                1.1431115449287794,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ];
        let mut m = Matrix::zeros(10);
        for (r, row) in rows.iter().enumerate() {
            m[r][..10].copy_from_slice(row);
        }
        let theirs = DMatrix::from_fn(10, 10, |i, j| rows[i][j]).complex_eigenvalues();
        assert!(theirs.iter().any(|l| !l.im.is_finite()), "nalgebra's answer is finite now: {theirs:?}");
        let ev = eigenvalues(&m);
        assert_eq!(ev.len(), 10);
        assert!(ev.iter().all(|l| l.re.is_finite() && l.im.is_finite()), "{ev:?}");
        let trace: f64 = (0..10).map(|k| rows[k][k]).sum();
        let sum: Complex<f64> = ev.iter().sum();
        assert!((sum.re - trace).abs() < 1e-12 && sum.im.abs() < 1e-12, "{sum} against the trace {trace}");
        let mut big: Vec<f64> = ev.iter().filter(|l| l.norm() > 1e-6).map(|l| l.re).collect();
        big.sort_by(f64::total_cmp);
        let want = [-2.4956940023919385, 0.9672506920456779, 2.290207699796591];
        assert!(big.len() == 3 && big.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-9), "{big:?}");
    }

    /// The eigenvalues from the Schur form are the small solver's, on
    /// random matrices of 2 to 8 nodes, some with all-zero rows.
    #[test]
    fn the_schur_forms_eigenvalues_are_the_small_solvers() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for trial in 0..2_000 {
            let n = 2 + trial % 7;
            let mut m = Matrix::zeros(n);
            for r in 0..n {
                for c in 0..n {
                    m[r][c] = if trial % 3 == 0 && r < n / 2 { 0.0 } else { 3.0 * rnd() };
                }
            }
            let mine = schur_eigenvalues(DMatrix::from_fn(n, n, |i, j| m[i][j]));
            let small = super::super::hqr::eigenvalues_small(n, |i, j| m[i][j]).expect("converges");
            for (xs, ys) in [(&mine[..], &small[..n]), (&small[..n], &mine[..])] {
                for x in xs {
                    let d = ys.iter().map(|y| (y - x).norm()).fold(f64::INFINITY, f64::min);
                    assert!(d < 1e-6, "trial {trial}: {x} is {d} from the nearest of {ys:?}");
                }
            }
        }
    }

    /// The automatic step is a floor onto a set of steps that divide the
    /// output interval: never above the target, monotone, each step it
    /// gives gives itself (the plan's threshold test of `2 d` needs these),
    /// and, a quarter of the output interval and below, never far below
    /// the target.
    #[test]
    fn step_at_most_is_a_floor_onto_divisors_of_the_output_interval() {
        for cap in [10.0, 60.0, 1.0, 20.0] {
            let mut last = 0.0;
            for i in 1..20_000 {
                let t = cap * 1e-4 * 1.0005f64.powi(i);
                let d = step_at_most(t, cap);
                assert!(d <= t.min(cap) * (1.0 + 1e-12), "{d} above {t} (cap {cap})");
                assert!(d >= last, "not monotone at {t}: {d} after {last}");
                assert_eq!(step_at_most(d, cap), d, "{d} (from {t}) is not a fixed point");
                // (A round step divides a round output interval.)
                let n = cap / d;
                assert!(cap == 60.0 || (n - n.round()).abs() < 1e-9 * n, "{d} does not divide {cap}");
                // Far below the cap (cap / n, n >= 4, is at least 0.8 of
                // anything up to cap / (n - 1)), never much below the target:
                // the round step above 0.8 of it, or a divisor, or (where the
                // divisor is one the round rule keeps off) the round step
                // above 0.8 x 0.8 of it.
                if cap / t >= 4.0 {
                    let share = ROUND_STEP_SHARE * ROUND_STEP_SHARE;
                    assert!(d >= share * t * (1.0 - 1e-9), "{d} for {t}: far below the target");
                }
                last = d;
            }
        }
        // The cases the rule is for, and those it keeps.
        assert_eq!(step_at_most(0.19, 10.0), 10.0 / 53.0);
        assert_eq!(step_at_most(0.23, 10.0), 0.2);
        assert_eq!(step_at_most(0.2, 10.0), 0.2);
        assert_eq!(step_at_most(0.05, 10.0), 0.05);
    }
}
