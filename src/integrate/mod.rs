//! Time integration of an [`Affine`] system: classic RK4 in f64 on a time
//! grid that lands on every schedule knot, the RK4 stability bound of the
//! system's Jacobian, and the direct steady-state solve.
//!
//! The model is affine in the temperatures, so its Jacobian at any time is
//! the effective matrix `A(t)`; the largest stable RK4 step follows from its
//! eigenvalues and the RK4 stability polynomial
//! `R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24`.

use crate::model::schedule::Schedule;
use crate::model::{apply, Affine, Matrix, MAX_NODES};
use nalgebra::{Complex, DMatrix, DVector};

/// One uniform stretch of the time grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// Start time (s).
    pub t0: f64,
    /// Step (s).
    pub h: f64,
    /// Number of steps.
    pub steps: usize,
    /// The schedule segment this stretch lies in.
    pub sched_seg: usize,
    /// Stepped with the exact exponential map instead of RK4 (constant
    /// Jacobian, `integrator = "exact"`).
    pub exact: bool,
}

/// The time grid shared by every variant of a case: uniform steps of at
/// most `dt` between consecutive schedule knots, so that no RK4 step
/// straddles a kink of the schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct TimeGrid {
    pub segments: Vec<Segment>,
    pub t_end: f64,
    /// The largest step of the grid (the requested `dt`).
    pub dt: f64,
}

impl TimeGrid {
    /// A grid over `[0, t_end]` with steps of at most `dt`, landing on every
    /// knot of `schedule`.
    pub fn new(schedule: &Schedule, t_end: f64, dt: f64) -> TimeGrid {
        let mut cuts = vec![0.0];
        cuts.extend(schedule.breakpoints(t_end));
        cuts.push(t_end);
        let mut segments = Vec::new();
        for w in cuts.windows(2) {
            let len = w[1] - w[0];
            // A tolerance keeps 3600/0.25 at 14400 steps, not 14401.
            let steps = ((len / dt) * (1.0 - 1e-12)).ceil().max(1.0) as usize;
            segments.push(Segment {
                t0: w[0],
                h: len / steps as f64,
                steps,
                sched_seg: schedule.segment(w[0]),
                exact: false,
            });
        }
        TimeGrid { segments, t_end, dt }
    }

    /// A grid for `integrator = "exact"`: stretches with a constant Jacobian
    /// are stepped exactly with steps of at most `coarse` (the output
    /// resolution); the others with RK4 steps of at most `dt`.
    pub fn with_exact(schedule: &Schedule, t_end: f64, dt: f64, coarse: f64) -> TimeGrid {
        let mut g = TimeGrid::new(schedule, t_end, dt);
        for s in g.segments.iter_mut() {
            if schedule.jacobian_constant_on(s.sched_seg) {
                let len = s.h * s.steps as f64;
                let steps = ((len / coarse) * (1.0 - 1e-12)).ceil().max(1.0) as usize;
                s.steps = steps;
                s.h = len / steps as f64;
                s.exact = true;
            }
        }
        g
    }

    /// Total number of steps.
    pub fn steps(&self) -> usize {
        self.segments.iter().map(|s| s.steps).sum()
    }

    /// Time at the end of every step, in order (`steps()` values).
    pub fn step_times(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.steps());
        for s in &self.segments {
            for i in 1..=s.steps {
                out.push(s.t0 + s.h * i as f64);
            }
        }
        out
    }

    /// Indices (into `step_times`, plus `None` for t = 0 first) of the
    /// output samples: the first step end at or after each multiple of
    /// `interval`, and the last step.
    pub fn sample_steps(&self, interval: f64) -> Vec<usize> {
        let times = self.step_times();
        let mut out = Vec::new();
        let mut next = interval;
        for (i, &t) in times.iter().enumerate() {
            if t >= next - 1e-9 * self.dt || i + 1 == times.len() {
                out.push(i);
                while next <= t + 1e-9 * self.dt {
                    next += interval;
                }
            }
        }
        out
    }
}

/// What one integration produced: per node the peak, its time and the final
/// value (kelvin), over the step ends and the initial state.
#[derive(Clone, Debug, PartialEq)]
pub struct Extremes {
    pub peak: [f64; MAX_NODES],
    pub t_peak: [f64; MAX_NODES],
    pub last: [f64; MAX_NODES],
}

impl Extremes {
    fn start(y0: &[f64; MAX_NODES]) -> Extremes {
        Extremes { peak: *y0, t_peak: [0.0; MAX_NODES], last: *y0 }
    }

    fn observe(&mut self, n: usize, t: f64, y: &[f64; MAX_NODES]) {
        for k in 0..n {
            if y[k] > self.peak[k] {
                self.peak[k] = y[k];
                self.t_peak[k] = t;
            }
        }
        self.last = *y;
    }
}

/// The effective matrix of `aff` at time `t` on schedule segment `seg`.
fn matrix_at(aff: &Affine, schedule: &Schedule, seg: usize, t: f64) -> Matrix {
    aff.eval(&schedule.channels_on(seg, t).signals())
}

/// One classic RK4 step of `dT/dt = A(t) T + b(t)` from `t` to `t + h`
/// (of `dT/dt = f(t, T)` where the oil follows a viscosity law).
pub fn rk4_step(aff: &Affine, schedule: &Schedule, seg: usize, t: f64, h: f64, y: &mut [f64; MAX_NODES]) {
    let n = aff.n;
    if !aff.is_affine() {
        let [s0, sm, s1] = [t, t + 0.5 * h, t + h].map(|ts| schedule.channels_on(seg, ts).signals());
        return rk4_step_rhs(n, h, y, |st, x| aff.rhs([&s0, &sm, &s1][st], x));
    }
    let a0 = matrix_at(aff, schedule, seg, t);
    let am = matrix_at(aff, schedule, seg, t + 0.5 * h);
    let a1 = matrix_at(aff, schedule, seg, t + h);
    rk4_step_matrices(&a0, &am, &a1, n, h, y);
}

/// One classic RK4 step of a right-hand side given at the stages (0: the
/// start, 1: the middle, 2: the end), in the order of operations of
/// [`rk4_step_matrices`] (and of the CPU kernel's `rk4_lanes`).
pub fn rk4_step_rhs(
    n: usize,
    h: f64,
    y: &mut [f64; MAX_NODES],
    f: impl Fn(usize, &[f64; MAX_NODES]) -> [f64; MAX_NODES],
) {
    let k1 = f(0, y);
    let mut tmp = [0.0; MAX_NODES];
    for k in 0..n {
        tmp[k] = y[k] + 0.5 * h * k1[k];
    }
    let k2 = f(1, &tmp);
    for k in 0..n {
        tmp[k] = y[k] + 0.5 * h * k2[k];
    }
    let k3 = f(1, &tmp);
    for k in 0..n {
        tmp[k] = y[k] + h * k3[k];
    }
    let k4 = f(2, &tmp);
    for k in 0..n {
        y[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
    }
}

/// One RK4 step given the effective matrices at the start, middle and end.
pub fn rk4_step_matrices(a0: &Matrix, am: &Matrix, a1: &Matrix, n: usize, h: f64, y: &mut [f64; MAX_NODES]) {
    let k1 = apply(a0, n, y);
    let mut tmp = [0.0; MAX_NODES];
    for k in 0..n {
        tmp[k] = y[k] + 0.5 * h * k1[k];
    }
    let k2 = apply(am, n, &tmp);
    for k in 0..n {
        tmp[k] = y[k] + 0.5 * h * k2[k];
    }
    let k3 = apply(am, n, &tmp);
    for k in 0..n {
        tmp[k] = y[k] + h * k3[k];
    }
    let k4 = apply(a1, n, &tmp);
    for k in 0..n {
        y[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
    }
}

/// One variant's step on a stretch with a constant Jacobian as an affine
/// map `y <- M y + c0 + n c1` (`n` the step within the stretch), for the
/// CPU kernel and the GPU alike.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepMap {
    pub m: [[f64; MAX_NODES]; MAX_NODES],
    pub c0: [f64; MAX_NODES],
    pub c1: [f64; MAX_NODES],
}

impl StepMap {
    /// `M y + c0 + n c1` for the first `n_nodes` nodes.
    pub fn apply(&self, n_nodes: usize, n: f64, y: &[f64; MAX_NODES]) -> [f64; MAX_NODES] {
        let mut next = [0.0; MAX_NODES];
        for k in 0..n_nodes {
            next[k] = self.c0[k] + n * self.c1[k] + (0..n_nodes).map(|j| self.m[k][j] * y[j]).sum::<f64>();
        }
        next
    }
}

/// The RK4 step of a constant-Jacobian stretch as a [`StepMap`], found by
/// applying the reference RK4 step to zero and to the unit vectors (so it
/// is RK4, not a second copy of it). The steps from `t0` and from `t0 + h`
/// need the effective matrix at five times, evaluated once each here (the
/// same matrices [`rk4_step`] would evaluate, so the same bits). Only for
/// a stretch whose Jacobian is constant (`Schedule::jacobian_constant_on`).
pub fn rk4_step_map(aff: &Affine, schedule: &Schedule, seg: &Segment) -> StepMap {
    let (t0, h) = (seg.t0, seg.h);
    // The Jacobian is the same at every time of the stretch (its signals
    // do not move), so only the constant column is evaluated again: the
    // same sums of the same signals as a full evaluation, to the bit.
    let full = matrix_at(aff, schedule, seg.sched_seg, t0);
    let at = |t: f64| {
        let mut a = full;
        aff.eval_constant_column(&schedule.channels_on(seg.sched_seg, t).signals(), &mut a);
        a
    };
    let (a0, am, a1) = (full, at(t0 + 0.5 * h), at(t0 + h));
    let step = |y: [f64; MAX_NODES], a: (&Matrix, &Matrix, &Matrix)| {
        let mut y = y;
        rk4_step_matrices(a.0, a.1, a.2, aff.n, h, &mut y);
        y
    };
    let zero = [0.0; MAX_NODES];
    let c0 = step(zero, (&a0, &am, &a1));
    // The step from t0 + h: its times are (t0 + h) + h/2 and (t0 + h) + h,
    // computed as rk4_step computes them.
    let t1 = t0 + h;
    let c_next = step(zero, (&a1, &at(t1 + 0.5 * h), &at(t1 + h)));
    let mut c1 = [0.0; MAX_NODES];
    for k in 0..MAX_NODES {
        c1[k] = c_next[k] - c0[k];
    }
    let mut m = [[0.0; MAX_NODES]; MAX_NODES];
    for j in 0..aff.n {
        let mut e = zero;
        e[j] = 1.0;
        let col = step(e, (&a0, &am, &a1));
        for k in 0..MAX_NODES {
            m[k][j] = col[k] - c0[k];
        }
    }
    StepMap { m, c0, c1 }
}

/// The exact one-step map of a stretch with a constant Jacobian:
/// `y_{n+1} = E y_n + c0 + n c1` with `E = exp(A h)`, from the exponential
/// of the augmented system `d/dt [y, 1, tau] = [A y + b0 + b1 tau, 0, 1]`
/// (`b(t)` is affine in time there).
pub fn exact_map(aff: &Affine, schedule: &Schedule, seg: &Segment) -> StepMap {
    let n = aff.n;
    let len = seg.h * seg.steps as f64;
    let a0 = matrix_at(aff, schedule, seg.sched_seg, seg.t0);
    let a1 = matrix_at(aff, schedule, seg.sched_seg, seg.t0 + len);
    let m = n + 2;
    let mut z = DMatrix::<f64>::zeros(m, m);
    for i in 0..n {
        for j in 0..n {
            z[(i, j)] = a0[i][j];
        }
        z[(i, n)] = a0[i][MAX_NODES];
        z[(i, n + 1)] = (a1[i][MAX_NODES] - a0[i][MAX_NODES]) / len;
    }
    z[(n + 1, n)] = 1.0;
    let phi = (z * seg.h).exp();
    let mut out = StepMap { m: [[0.0; MAX_NODES]; MAX_NODES], c0: [0.0; MAX_NODES], c1: [0.0; MAX_NODES] };
    for i in 0..n {
        for j in 0..n {
            out.m[i][j] = phi[(i, j)];
        }
        out.c0[i] = phi[(i, n)];
        out.c1[i] = phi[(i, n + 1)] * seg.h;
    }
    out
}

/// Why an integration stopped before the horizon.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Halt {
    /// The state stopped being finite at the end of the step at this time (s).
    NonFinite(f64),
    /// The leakage reached the pump's geometric flow (`Q_d <= 0`, the oil
    /// law's runaway) at the end of the step at this time (s).
    Runaway(f64),
}

/// Integrate from `y0` over the grid, calling `observe(step_index, t, y)`
/// after every step. Returns the extremes, or why and when it stopped.
pub fn integrate<F: FnMut(usize, f64, &[f64; MAX_NODES])>(
    aff: &Affine,
    schedule: &Schedule,
    grid: &TimeGrid,
    y0: [f64; MAX_NODES],
    mut observe: F,
) -> Result<Extremes, Halt> {
    let n = aff.n;
    let mut y = y0;
    let mut ext = Extremes::start(&y0);
    let constant = schedule.is_constant() && aff.is_affine();
    let a_const = if constant { Some(aff.eval(&schedule.channels(0.0).signals())) } else { None };
    let mut index = 0;
    for seg in &grid.segments {
        let exact = seg.exact.then(|| exact_map(aff, schedule, seg));
        for i in 0..seg.steps {
            let t = seg.t0 + seg.h * i as f64;
            match (&exact, &a_const) {
                (Some(map), _) => y = map.apply(n, i as f64, &y),
                (None, Some(a)) => rk4_step_matrices(a, a, a, n, seg.h, &mut y),
                (None, None) => rk4_step(aff, schedule, seg.sched_seg, t, seg.h, &mut y),
            }
            // The same formula as `TimeGrid::step_times` (and the GPU's).
            let t1 = seg.t0 + seg.h * (i + 1) as f64;
            if !y[..n].iter().all(|v| v.is_finite()) {
                return Err(Halt::NonFinite(t1));
            }
            if aff.oil.as_ref().is_some_and(|o| o.runaway(&y)) {
                return Err(Halt::Runaway(t1));
            }
            ext.observe(n, t1, &y);
            observe(index, t1, &y);
            index += 1;
        }
    }
    Ok(ext)
}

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
    if mag == 0.0 || lambda.re >= 0.0 {
        return f64::INFINITY;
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

/// Eigenvalues of the `n x n` part of an effective matrix.
pub fn eigenvalues(a: &Matrix, n: usize) -> Vec<Complex<f64>> {
    // The full size on the stack (no allocation in the Schur
    // decomposition); another size through a dynamic matrix.
    if n == MAX_NODES {
        let m = nalgebra::SMatrix::<f64, MAX_NODES, MAX_NODES>::from_fn(|i, j| a[i][j]);
        return m.complex_eigenvalues().iter().copied().collect();
    }
    let m = DMatrix::from_fn(n, n, |i, j| a[i][j]);
    m.complex_eigenvalues().iter().copied().collect()
}

/// The largest stable RK4 step of the system at one effective matrix.
pub fn stable_step_matrix(a: &Matrix, n: usize) -> f64 {
    eigenvalues(a, n).into_iter().map(stable_step_for).fold(f64::INFINITY, f64::min)
}

/// The effective matrices at every knot and segment midpoint up to
/// `t_end` where a stability bound is evaluated. Only the flow, pressure
/// and ramp channels enter the matrix (the others shift the constant term),
/// so points that share them give one matrix.
///
/// Where the oil follows a viscosity law the Jacobian depends on the state
/// too: at each such point it is taken at the uniform states of
/// [`oil_probe_temperatures`] (the bound of a plan; a run re-checks the
/// states it visits, [`check_state_step`]).
fn probe_matrices(aff: &Affine, schedule: &Schedule, t_end: f64) -> Vec<Matrix> {
    let mut seen: Vec<[u64; 3]> = Vec::new();
    let mut out = Vec::new();
    for ch in schedule.probe_points(t_end) {
        let key = [ch.omega_frac.to_bits(), ch.p_high_frac.to_bits(), ch.dp_frac_dt.to_bits()];
        if !seen.contains(&key) {
            seen.push(key);
            match &aff.oil {
                None => out.push(aff.eval(&ch.signals())),
                Some(oil) => {
                    let s = ch.signals();
                    for t in oil_probe_temperatures(oil) {
                        out.push(aff.jacobian(&s, &[t; MAX_NODES]));
                    }
                }
            }
        }
    }
    out
}

/// Span of the uniform probe states above the initial temperature (K).
pub const OIL_PROBE_SPAN_K: f64 = 200.0;

/// The uniform temperatures (K) at which a plan bounds the step of a
/// system whose oil follows a law: from the initial temperature up by
/// 40 K steps to [`OIL_PROBE_SPAN_K`] above it, and no hotter than the
/// runaway temperature (where the variant fails anyway).
pub fn oil_probe_temperatures(oil: &crate::model::oil::OilTerms) -> Vec<f64> {
    let top = (oil.t0_k + OIL_PROBE_SPAN_K).min(oil.runaway_k - 1e-3);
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
/// of its Jacobian at state `y` and signals `s` (Gershgorin's bound first,
/// the eigenvalues only where it does not clear `h`); `Err` is the largest
/// stable step there.
pub fn check_state_step(aff: &Affine, s: &crate::model::schedule::Signals, y: &[f64], h: f64) -> Result<(), f64> {
    let j = aff.jacobian(s, y);
    let (g, x) = gershgorin(&j, aff.n);
    if matrix_step_stable(&j, aff.n, h, g, x) {
        Ok(())
    } else {
        Err(stable_step_matrix(&j, aff.n))
    }
}

/// Whether `h` is a stable RK4 step of matrix `a`, given its Gershgorin
/// bound `g` and scaling `x`: the bound first, then the contraction of the
/// step map in the scaled norm, the eigenvalues only where both fail.
fn matrix_step_stable(a: &Matrix, n: usize, h: f64, g: f64, x: Option<[f64; MAX_NODES]>) -> bool {
    if g >= h || x.is_some_and(|x| step_map_contracts(a, n, h, &x)) {
        return true;
    }
    let ev = eigenvalues(a, n);
    !ev.iter().any(|&l| l.re < 0.0 && rk4_amplification_sq(l * h) > 1.0 + 1e-12)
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
pub fn gershgorin_step(a: &Matrix, n: usize) -> f64 {
    gershgorin(a, n).0
}

/// The nodes whose row is not all zero (an all-zero row is a node with no
/// dynamics: eigenvalue 0, and it drops out of the others' spectrum).
fn live_nodes(a: &Matrix, n: usize) -> Vec<usize> {
    (0..n).filter(|&k| (0..n).any(|j| a[k][j] != 0.0)).collect()
}

/// [`gershgorin_step`] and the scaling it used (`x[k]` for node `k`, 0 for
/// the nodes left out), if there is one.
fn gershgorin(a: &Matrix, n: usize) -> (f64, Option<[f64; MAX_NODES]>) {
    let live = live_nodes(a, n);
    let m = live.len();
    if m == 0 {
        return (f64::INFINITY, None);
    }
    let mut mat = [[0.0; MAX_NODES + 1]; MAX_NODES];
    for (r, &k) in live.iter().enumerate() {
        let d = -a[k][k];
        if !(d > 0.0 && d.is_finite()) {
            return (0.0, None);
        }
        for (c, &j) in live.iter().enumerate() {
            mat[r][c] = if r == c { d } else { -a[k][j].abs() };
        }
        mat[r][m] = 1.0;
    }
    // Gaussian elimination with partial pivoting on [M | 1].
    for col in 0..m {
        let piv = (col..m).max_by(|&x, &y| mat[x][col].abs().total_cmp(&mat[y][col].abs())).unwrap_or(col);
        mat.swap(col, piv);
        let p = mat[col][col];
        if p.abs() < 1e-300 {
            return (0.0, None);
        }
        for r in col + 1..m {
            let f = mat[r][col] / p;
            for c in col..=m {
                mat[r][c] -= f * mat[col][c];
            }
        }
    }
    let mut x = [0.0; MAX_NODES];
    for r in (0..m).rev() {
        let mut v = mat[r][m];
        for c in r + 1..m {
            v -= mat[r][c] * x[c];
        }
        x[r] = v / mat[r][r];
    }
    let mut scale = [0.0; MAX_NODES];
    for (r, &k) in live.iter().enumerate() {
        if !(x[r] > 0.0 && x[r].is_finite()) {
            return (0.0, None);
        }
        scale[k] = x[r];
    }
    let mut h = f64::INFINITY;
    for &k in &live {
        let d = -a[k][k];
        // The radius from the scaled row itself (not from the identity
        // r = d - 1/x, so that round-off in the solve cannot shrink it).
        let radius: f64 = live.iter().filter(|&&j| j != k).map(|&j| a[k][j].abs() * scale[j]).sum::<f64>() / scale[k];
        if radius > d {
            return (0.0, Some(scale));
        }
        h = h.min(2.0 * RK4_DISK / (d + radius));
    }
    // A safety factor for the round-off of the bound itself.
    (h * (1.0 - 1e-9), Some(scale))
}

/// Whether RK4's step map `R(h A)` is provably a contraction in the norm
/// scaled by `x`: `max_k sum_j |R_kj| x_j / x_k <= 1` bounds its spectral
/// radius by 1, so every eigenvalue of `h A` is inside the stability
/// region, which is what the eigenvalue test checks. Three products of
/// 8 x 8 matrices instead of an eigenvalue problem; where it does not
/// prove it, the eigenvalues decide.
fn step_map_contracts(a: &Matrix, n: usize, h: f64, x: &[f64; MAX_NODES]) -> bool {
    let live = live_nodes(a, n);
    let m = live.len();
    // Z = h A on the live nodes, R = I + Z (I + Z/2 (I + Z/3 (I + Z/4))).
    let mut z = [[0.0; MAX_NODES]; MAX_NODES];
    for (r, &k) in live.iter().enumerate() {
        for (c, &j) in live.iter().enumerate() {
            z[r][c] = h * a[k][j];
        }
    }
    let mut p = [[0.0; MAX_NODES]; MAX_NODES];
    for r in 0..m {
        p[r][r] = 1.0;
    }
    for div in [4.0, 3.0, 2.0, 1.0] {
        // p <- I + (Z / div) p
        let mut q = [[0.0; MAX_NODES]; MAX_NODES];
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

/// A probe matrix with its Gershgorin bound and the scaling of the bound.
type Probe = (f64, Matrix, Option<[f64; MAX_NODES]>);

/// The probe matrices with their Gershgorin bounds, smallest bound first.
fn probes_by_bound(aff: &Affine, schedule: &Schedule, t_end: f64) -> Vec<Probe> {
    let mut out: Vec<Probe> = probe_matrices(aff, schedule, t_end)
        .into_iter()
        .map(|a| {
            let (g, x) = gershgorin(&a, aff.n);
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
    let mut best = f64::INFINITY;
    for (g, a, _) in probes_by_bound(aff, schedule, t_end) {
        if g >= best.min(floor) {
            break;
        }
        best = best.min(stable_step_matrix(&a, aff.n));
    }
    best
}

/// The cheapest lower bound of [`stable_step`]: the smallest Gershgorin
/// bound over the probe matrices.
pub fn stable_step_lower_bound(aff: &Affine, schedule: &Schedule, t_end: f64) -> f64 {
    probes_by_bound(aff, schedule, t_end).first().map_or(f64::INFINITY, |p| p.0)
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
/// others get one evaluation of `R` per eigenvalue (the
/// stable steps along each eigenvalue's ray form one interval from 0 for
/// these dissipative systems).
pub fn is_stable_step(aff: &Affine, schedule: &Schedule, t_end: f64, dt: f64) -> bool {
    for (g, a, x) in probes_by_bound(aff, schedule, t_end) {
        if g >= dt {
            return true; // and so are the rest, whose bounds are larger
        }
        if !matrix_step_stable(&a, aff.n, dt, g, x) {
            return false;
        }
    }
    true
}

/// [`is_stable_step`], or the largest stable step where `dt` is not.
pub fn check_step(aff: &Affine, schedule: &Schedule, t_end: f64, dt: f64) -> Result<(), f64> {
    if is_stable_step(aff, schedule, t_end, dt) {
        Ok(())
    } else {
        Err(stable_step(aff, schedule, t_end))
    }
}

/// The automatic step: half the stability bound (so the fast oil modes are
/// also resolved, not only kept bounded), rounded down to 1, 2 or 5 times a
/// power of ten, and no longer than `cap`.
///
/// ```
/// use eha_sweep::integrate::auto_step;
/// assert_eq!(auto_step(0.4645, 10.0), 0.2);
/// assert_eq!(auto_step(2.0, 10.0), 1.0);
/// assert_eq!(auto_step(2.0 * (1.0 - 5e-13), 10.0), 1.0);
/// assert_eq!(auto_step(100.0, 10.0), 10.0);
/// ```
pub fn auto_step(stable: f64, cap: f64) -> f64 {
    let target = (0.5 * stable).min(cap);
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

/// Why there is no steady state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SteadyError {
    #[error("the system has no unique steady state (its matrix is singular, e.g. no flow and isolated oil nodes)")]
    Singular,
    #[error(
        "Newton's method on the steady equations did not converge in {iterations} iterations \
         (last correction {correction_k:.3e} K); the oil law may have no steady state here"
    )]
    NoConvergence { iterations: usize, correction_k: f64 },
    #[error(
        "no steady state below the runaway: the leakage reaches the pump flow (Q_d <= 0) before the \
         pump outlet settles (at {runaway_c:.1} C)"
    )]
    Runaway { runaway_c: f64 },
}

/// Most Newton iterations of [`steady_state_of`].
pub const NEWTON_MAX_ITER: usize = 60;

/// The steady state of `aff` at signals `s` (kelvin): the direct solve
/// where the system is affine; where the oil follows a law, Newton's
/// method on `f(T) = 0` with the analytic Jacobian, started from the
/// steady state at constant properties (every factor 1, the oil at
/// `T_ref` everywhere), each correction halved until it keeps the pump
/// outlet below the runaway temperature.
pub fn steady_state_of(aff: &Affine, s: &crate::model::schedule::Signals) -> Result<[f64; MAX_NODES], SteadyError> {
    let Some(oil) = &aff.oil else {
        return steady_state(&aff.eval(s), aff.n);
    };
    let n = aff.n;
    let mut constant = aff.eval(s);
    for g in &oil.groups {
        let m = g.sys.eval(s);
        for k in 0..n {
            for j in 0..crate::model::COLS {
                constant[k][j] += m[k][j];
            }
        }
    }
    let mut x = steady_state(&constant, n)?;
    let runaway = |x: &[f64; MAX_NODES]| oil.runaway(x) || !x[..n].iter().all(|v| v.is_finite());
    if runaway(&x) {
        // Start below the runaway: the outlet just under it, the rest as found.
        x[oil.outlet] = x[oil.outlet].min(oil.runaway_k - 1.0);
    }
    let mut last = f64::INFINITY;
    for _ in 0..NEWTON_MAX_ITER {
        let f = aff.rhs(s, &x);
        let j = aff.jacobian(s, &x);
        let m = DMatrix::from_fn(n, n, |i, c| j[i][c]);
        let rhs = DVector::from_fn(n, |i, _| -f[i]);
        let dx = m.lu().solve(&rhs).ok_or(SteadyError::Singular)?;
        let mut step = 1.0;
        let mut next = x;
        loop {
            for k in 0..n {
                next[k] = x[k] + step * dx[k];
            }
            if !runaway(&next) {
                break;
            }
            step *= 0.5;
            if step < 1e-6 {
                return Err(SteadyError::Runaway { runaway_c: crate::model::params::to_celsius(oil.runaway_k) });
            }
        }
        last = (0..n).map(|k| (next[k] - x[k]).abs()).fold(0.0, f64::max);
        x = next;
        if last < 1e-9 {
            return Ok(x);
        }
    }
    Err(SteadyError::NoConvergence { iterations: NEWTON_MAX_ITER, correction_k: last })
}

/// The steady state `A T + b = 0` of the effective matrix (kelvin).
pub fn steady_state(a: &Matrix, n: usize) -> Result<[f64; MAX_NODES], SteadyError> {
    let m = DMatrix::from_fn(n, n, |i, j| a[i][j]);
    let rhs = DVector::from_fn(n, |i, _| -a[i][MAX_NODES]);
    let lu = m.lu();
    let x = lu.solve(&rhs).ok_or(SteadyError::Singular)?;
    if !x.iter().all(|v| v.is_finite()) {
        return Err(SteadyError::Singular);
    }
    // Reject a numerically singular solve: the residual must be small.
    let mut out = [0.0; MAX_NODES];
    for k in 0..n {
        out[k] = x[k];
    }
    let r = apply(a, n, &out);
    let scale: f64 = (0..n).map(|k| a[k][MAX_NODES].abs()).fold(1e-300, f64::max);
    if r[..n].iter().any(|v| v.abs() > 1e-6 * scale.max(1e-9)) {
        return Err(SteadyError::Singular);
    }
    Ok(out)
}
