//! Classic RK4 in f64, one variant at a time: the reference step (the
//! arithmetic every fast kernel is checked against), the step maps of a
//! stretch with a constant Jacobian for the fast kernels, the exact
//! exponential map, and the integration of a whole grid.

use super::grid::{Segment, TimeGrid};
use crate::model::schedule::Schedule;
use crate::model::{apply_into, Affine, Matrix};
use nalgebra::DMatrix;

/// What one integration produced: per node the peak, its time and the final
/// value (kelvin), over the step ends and the initial state.
#[derive(Clone, Debug, PartialEq)]
pub struct Extremes {
    pub peak: Vec<f64>,
    pub t_peak: Vec<f64>,
    pub last: Vec<f64>,
}

impl Extremes {
    fn start(y0: &[f64]) -> Extremes {
        Extremes { peak: y0.to_vec(), t_peak: vec![0.0; y0.len()], last: y0.to_vec() }
    }

    fn observe(&mut self, t: f64, y: &[f64]) {
        for (k, &v) in y.iter().enumerate() {
            if v > self.peak[k] {
                self.peak[k] = v;
                self.t_peak[k] = t;
            }
        }
        self.last.copy_from_slice(y);
    }
}

/// The scratch vectors of RK4 steps of one system (no allocation per step).
pub struct Rk4Work {
    k: [Vec<f64>; 4],
    tmp: Vec<f64>,
    /// The stage signals: start, middle, end.
    pub sig: [Vec<f64>; 3],
    /// The effective matrices at the stages (affine systems).
    mats: [Matrix; 3],
}

impl Rk4Work {
    pub fn new(n: usize, nsig: usize) -> Rk4Work {
        Rk4Work {
            k: std::array::from_fn(|_| vec![0.0; n]),
            tmp: vec![0.0; n],
            sig: std::array::from_fn(|_| vec![0.0; nsig]),
            mats: std::array::from_fn(|_| Matrix::zeros(n)),
        }
    }
}

/// One classic RK4 step of a right-hand side given at the stages (0: the
/// start, 1: the middle, 2: the end): `k1 = f(y)`, `k2 = f(y + h/2 k1)`,
/// `k3 = f(y + h/2 k2)`, `k4 = f(y + h k3)`, `y += h/6 (k1 + 2 k2 + 2 k3 +
/// k4)`, in the order of operations of the CPU kernel's `rk4_lanes`.
pub fn rk4_step_rhs(h: f64, y: &mut [f64], w: &mut Rk4Work, f: impl Fn(usize, &[f64], &mut [f64])) {
    let n = y.len();
    let [k1, k2, k3, k4] = &mut w.k;
    let tmp = &mut w.tmp;
    f(0, y, k1);
    for k in 0..n {
        tmp[k] = y[k] + 0.5 * h * k1[k];
    }
    f(1, tmp, k2);
    for k in 0..n {
        tmp[k] = y[k] + 0.5 * h * k2[k];
    }
    f(1, tmp, k3);
    for k in 0..n {
        tmp[k] = y[k] + h * k3[k];
    }
    f(2, tmp, k4);
    for k in 0..n {
        y[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
    }
}

/// One classic RK4 step of `aff` from `t` to `t + h` on schedule segment
/// `seg` (its stage signals are left in `w.sig`).
///
/// An affine system's stage right-hand sides are its effective matrices
/// at the three stage times applied to the stage states (the same sums,
/// slot by slot, as [`Affine::rhs`]: a zero slot adds nothing).
pub fn rk4_step(aff: &Affine, schedule: &Schedule, seg: usize, t: f64, h: f64, y: &mut [f64], w: &mut Rk4Work) {
    let mut sig = std::mem::take(&mut w.sig);
    for (s, ts) in sig.iter_mut().zip([t, t + 0.5 * h, t + h]) {
        schedule.signals_into(seg, ts, s);
    }
    if aff.is_affine() {
        let mut mats = std::mem::replace(&mut w.mats, std::array::from_fn(|_| Matrix::zeros(0)));
        for (m, s) in mats.iter_mut().zip(&sig) {
            aff.eval_group_into(0, s, m);
        }
        rk4_step_rhs(h, y, w, |st, x, out| apply_into(&mats[st], x, out));
        w.mats = mats;
    } else {
        rk4_step_rhs(h, y, w, |st, x, out| aff.rhs_into(&sig[st], x, out));
    }
    w.sig = sig;
}

/// One RK4 step given the effective matrices at the start, middle and end.
pub fn rk4_step_matrices(a0: &Matrix, am: &Matrix, a1: &Matrix, h: f64, y: &mut [f64], w: &mut Rk4Work) {
    let a = [a0, am, a1];
    rk4_step_rhs(h, y, w, |st, x, out| apply_into(a[st], x, out));
}

/// One variant's step on a stretch with a constant Jacobian as an affine
/// map `y <- M y + c0 + n c1` (`n` the step within the stretch), for the
/// CPU kernel and the GPU alike.
#[derive(Clone, Debug, PartialEq)]
pub struct StepMap {
    pub n: usize,
    /// `M`, row-major.
    pub m: Vec<f64>,
    pub c0: Vec<f64>,
    pub c1: Vec<f64>,
}

impl StepMap {
    /// `M[k][j]`.
    pub fn at(&self, k: usize, j: usize) -> f64 {
        self.m[k * self.n + j]
    }

    /// `M y + c0 + i c1`.
    pub fn apply(&self, i: f64, y: &[f64]) -> Vec<f64> {
        (0..self.n)
            .map(|k| self.c0[k] + i * self.c1[k] + (0..self.n).map(|j| self.at(k, j) * y[j]).sum::<f64>())
            .collect()
    }
}

/// The effective matrix of `aff` at time `t` on schedule segment `seg`.
pub fn matrix_at(aff: &Affine, schedule: &Schedule, seg: usize, t: f64) -> Matrix {
    aff.eval(&schedule.signals_on(seg, t))
}

/// The schedule's signals at the five times a stretch's [`StepMap`] needs:
/// the step from `t0` (`t0`, `t0 + h/2`, `t0 + h`) and the step from
/// `t1 = t0 + h` (`t1 + h/2`, `t1 + h`), computed as [`rk4_step`] computes
/// them. The same for every variant of a job, so a block of variants
/// computes them once, and two stretches whose signals are these to the
/// bit (and whose step is the same) have the same maps.
#[derive(Clone, Debug, PartialEq)]
pub struct MapSignals {
    pub h: f64,
    /// `at[i * nsig + s]`: signal `s` at the `i`-th of the five times.
    pub at: Vec<f64>,
}

impl MapSignals {
    pub fn new(schedule: &Schedule, seg: &Segment) -> MapSignals {
        let (t0, h) = (seg.t0, seg.h);
        let nsig = schedule.nsig();
        let t1 = t0 + h;
        let mut at = vec![0.0; 5 * nsig];
        for (i, t) in [t0, t0 + 0.5 * h, t0 + h, t1 + 0.5 * h, t1 + h].into_iter().enumerate() {
            schedule.signals_into(seg.sched_seg, t, &mut at[i * nsig..(i + 1) * nsig]);
        }
        MapSignals { h, at }
    }

    /// Whether `other` gives every system the same map: the same step and
    /// the same signals, to the bit.
    pub fn same_as(&self, other: &MapSignals) -> bool {
        self.h.to_bits() == other.h.to_bits()
            && self.at.len() == other.at.len()
            && self.at.iter().zip(&other.at).all(|(a, b)| a.to_bits() == b.to_bits())
    }

    fn time(&self, i: usize) -> &[f64] {
        let nsig = self.at.len() / 5;
        &self.at[i * nsig..(i + 1) * nsig]
    }
}

/// The RK4 step of a constant-Jacobian stretch as a [`StepMap`], found by
/// applying the RK4 step of the effective matrices to zero and to the
/// unit vectors (so it is RK4, not a second copy of it). The steps from
/// `t0` and from `t0 + h` need the effective matrix at five times; only
/// its constant column moves, so the rest is evaluated once. Only for a
/// stretch with [`Affine::step_map_on`].
pub fn rk4_step_map(aff: &Affine, schedule: &Schedule, seg: &Segment) -> StepMap {
    rk4_step_map_at(aff, &MapSignals::new(schedule, seg))
}

/// [`rk4_step_map`] from the stretch's signals, computed once for many
/// systems.
pub fn rk4_step_map_at(aff: &Affine, sig: &MapSignals) -> StepMap {
    match aff.n {
        0..=4 => step_map_fixed::<4>(aff, sig),
        5..=8 => step_map_fixed::<8>(aff, sig),
        9..=16 => step_map_fixed::<16>(aff, sig),
        17..=32 => step_map_fixed::<32>(aff, sig),
        _ => step_map_fixed::<64>(aff, sig),
    }
}

/// [`rk4_step_map`] on arrays of `N >= n` nodes (padding nodes add
/// `0 * 0`): the temperature part of the effective matrix once, transposed
/// (`at[j][k] = A[k][j]`), and its constant column at the five stage times.
/// Each state's stage is `A x + c` summed as [`apply_into`] sums it (the
/// constant first, then the columns in order), and the stage updates are
/// [`rk4_step_rhs`]'s, so the map is that step's to the bit.
fn step_map_fixed<const N: usize>(aff: &Affine, sig: &MapSignals) -> StepMap {
    let (h, n) = (sig.h, aff.n);
    assert!(n <= N);
    let mut a = aff.eval(sig.time(0));
    let mut at = vec![[0.0; N]; N];
    for k in 0..n {
        let row = &a[k];
        for j in 0..n {
            at[j][k] = row[j];
        }
    }
    let column = |a: &Matrix| -> [f64; N] {
        let mut c = [0.0; N];
        for k in 0..n {
            c[k] = a[k][n];
        }
        c
    };
    let c0 = column(&a);
    let mut at_time = |i: usize| -> [f64; N] {
        aff.eval_constant_column(sig.time(i), &mut a);
        column(&a)
    };
    // The step from t0 (its middle and end), then the step from t0 + h.
    let (cm, c1) = (at_time(1), at_time(2));
    let (dm, d1) = (at_time(3), at_time(4));
    let f = |c: &[f64; N], x: &[f64; N]| -> [f64; N] {
        let mut o = *c;
        for j in 0..N {
            let xv = x[j];
            for k in 0..N {
                o[k] += at[j][k] * xv;
            }
        }
        o
    };
    let step = |cs: [&[f64; N]; 3], y: &mut [f64; N]| {
        let k1 = f(cs[0], y);
        let mut tmp = [0.0; N];
        for k in 0..N {
            tmp[k] = y[k] + 0.5 * h * k1[k];
        }
        let k2 = f(cs[1], &tmp);
        for k in 0..N {
            tmp[k] = y[k] + 0.5 * h * k2[k];
        }
        let k3 = f(cs[1], &tmp);
        for k in 0..N {
            tmp[k] = y[k] + h * k3[k];
        }
        let k4 = f(cs[2], &tmp);
        for k in 0..N {
            y[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
        }
    };
    // Zero, then each unit vector e_j, from t0; zero from t0 + h.
    let mut z = [0.0; N];
    step([&c0, &cm, &c1], &mut z);
    let mut m = vec![0.0; n * n];
    for j in 0..n {
        let mut e = [0.0; N];
        e[j] = 1.0;
        step([&c0, &cm, &c1], &mut e);
        for k in 0..n {
            m[k * n + j] = e[k] - z[k];
        }
    }
    let mut z1 = [0.0; N];
    step([&c1, &dm, &d1], &mut z1);
    StepMap { n, m, c0: z[..n].to_vec(), c1: (0..n).map(|k| z1[k] - z[k]).collect() }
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
        z[(i, n)] = a0[i][n];
        z[(i, n + 1)] = (a1[i][n] - a0[i][n]) / len;
    }
    z[(n + 1, n)] = 1.0;
    let phi = (z * seg.h).exp();
    let mut out = StepMap { n, m: vec![0.0; n * n], c0: vec![0.0; n], c1: vec![0.0; n] };
    for i in 0..n {
        for j in 0..n {
            out.m[i * n + j] = phi[(i, j)];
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
    /// Flow `flow` of the structure ran away (its rate reached zero as the
    /// oil thinned) at the end of the step at time `at_s`.
    Runaway { at_s: f64, flow: usize },
}

/// Integrate from `y0` over the grid, calling `observe(step_index, t, y)`
/// after every step. Returns the extremes, or why and when it stopped.
pub fn integrate<F: FnMut(usize, f64, &[f64])>(
    aff: &Affine,
    schedule: &Schedule,
    grid: &TimeGrid,
    y0: &[f64],
    mut observe: F,
) -> Result<Extremes, Halt> {
    let n = aff.n;
    let mut y = y0[..n].to_vec();
    let mut ext = Extremes::start(&y);
    let mut w = Rk4Work::new(n, aff.nsig());
    // A constant operating point of an affine system: one matrix (the
    // same values a step's stage signals would give).
    let constant = schedule.is_constant() && aff.is_affine();
    let a_const = constant.then(|| aff.eval(&schedule.signals(0.0)));
    let mut index = 0;
    for seg in &grid.segments {
        let exact = seg.exact.then(|| exact_map(aff, schedule, seg));
        for i in 0..seg.steps {
            let t = seg.t0 + seg.h * i as f64;
            match (&exact, &a_const) {
                (Some(map), _) => y = map.apply(i as f64, &y),
                (None, Some(a)) => rk4_step_matrices(a, a, a, seg.h, &mut y, &mut w),
                (None, None) => rk4_step(aff, schedule, seg.sched_seg, t, seg.h, &mut y, &mut w),
            }
            // The same formula as `TimeGrid::step_times` (and the GPU's).
            let t1 = seg.t0 + seg.h * (i + 1) as f64;
            if !y.iter().all(|v| v.is_finite()) {
                return Err(Halt::NonFinite(t1));
            }
            if !aff.is_affine() {
                if let Some(flow) = aff.runaway(&w.sig[2], &y) {
                    return Err(Halt::Runaway { at_s: t1, flow });
                }
            }
            ext.observe(t1, &y);
            observe(index, t1, &y);
            index += 1;
        }
    }
    Ok(ext)
}
