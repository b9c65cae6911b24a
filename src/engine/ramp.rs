//! The general vectorised RK4 kernel of the CPU backend: a block of
//! [`LANES`] variants advances together through classic RK4, structure of
//! arrays, on stretches where the Jacobian moves in time (flow and pressure
//! ramps). The schedule's signals are the same for every variant, so each
//! stage's right-hand side is evaluated for the whole block from
//! per-variant coefficients.
//!
//! The right-hand side is a trait, [`LaneRhs`]: today the affine model of
//! [`crate::model`] (its sparse coefficients times the stage signals), and
//! a right-hand side that is not affine (temperature-dependent oil) plugs
//! in the same way. The affine one does exactly the arithmetic of the
//! reference step ([`crate::integrate::rk4_step`]: the same products and
//! sums in the same order, no fused operations), so the two agree to the
//! last bit on every instruction set.

use super::cpu::{Lanes, LANES};
use crate::integrate::Segment;
use crate::model::oil::{scale, OilTerms, Scale, Viscosity, MAX_GROUPS};
use crate::model::schedule::{Schedule, Signals, NSIG};
use crate::model::{Affine, MAX_NODES};

/// The schedule's signals at the three stage times of every step of one
/// stretch: the same for every variant, so computed once per job, unless
/// the stretch is so long that the table would not be small
/// ([`StageSignals::MAX_TABLE`] steps); then each block computes them as it
/// goes (the same values).
pub struct StageSignals<'a> {
    schedule: &'a Schedule,
    seg: Segment,
    table: Option<Vec<[Signals; 3]>>,
    /// Whether each signal takes more than one value on the stretch (all,
    /// where there is no table).
    moving: [bool; NSIG],
}

impl<'a> StageSignals<'a> {
    /// Most steps of a stretch whose stage signals are tabulated (168
    /// bytes a step).
    pub const MAX_TABLE: usize = 1 << 20;

    /// The stage signals of stretch `seg`, at the times the reference step
    /// uses (`t`, `t + h/2`, `t + h` with `t = t0 + i h`).
    pub fn new(schedule: &'a Schedule, seg: &Segment) -> StageSignals<'a> {
        let mut out = StageSignals { schedule, seg: *seg, table: None, moving: [true; NSIG] };
        if seg.steps <= Self::MAX_TABLE {
            let table: Vec<[Signals; 3]> = (0..seg.steps).map(|i| out.compute(i)).collect();
            let first = table.first().map_or([0.0; NSIG], |s| s[0]);
            out.moving = std::array::from_fn(|k| table.iter().flatten().any(|s| s[k].to_bits() != first[k].to_bits()));
            out.table = Some(table);
        }
        out
    }

    fn compute(&self, i: usize) -> [Signals; 3] {
        let (seg, t) = (&self.seg, self.seg.t0 + self.seg.h * i as f64);
        [t, t + 0.5 * seg.h, t + seg.h].map(|ts| self.schedule.channels_on(seg.sched_seg, ts).signals())
    }

    /// The stage signals of step `i`.
    #[inline(always)]
    fn at(&self, i: usize) -> [Signals; 3] {
        match &self.table {
            Some(t) => t[i],
            None => self.compute(i),
        }
    }
}

/// A right-hand side `dy/dt = f(t, y)` evaluated for a block of lanes.
pub trait LaneRhs {
    /// Prepare step `i` of the stretch (from `t` to `t + h`).
    fn begin_step(&mut self, i: usize, t: f64, h: f64);
    /// `dy` at stage `stage` (0: `t`, 1: `t + h/2`, 2: `t + h`) for the
    /// first `n` nodes of every lane.
    fn eval(&self, stage: usize, n: usize, y: &[Lanes; MAX_NODES], dy: &mut [Lanes; MAX_NODES]);
}

/// One classic RK4 step `i` of every lane, in the reference's order of
/// operations: `k1 = f(y)`, `k2 = f(y + h/2 k1)`, `k3 = f(y + h/2 k2)`,
/// `k4 = f(y + h k3)`, `y += h/6 (k1 + 2 k2 + 2 k3 + k4)`.
#[inline(always)]
pub fn rk4_lanes(rhs: &mut impl LaneRhs, i: usize, t: f64, h: f64, n: usize, y: &mut [Lanes; MAX_NODES]) {
    rhs.begin_step(i, t, h);
    let mut k1 = [[0.0; LANES]; MAX_NODES];
    let mut k2 = k1;
    let mut k3 = k1;
    let mut k4 = k1;
    let mut tmp = *y;
    rhs.eval(0, n, y, &mut k1);
    for k in 0..n {
        for l in 0..LANES {
            tmp[k][l] = y[k][l] + 0.5 * h * k1[k][l];
        }
    }
    rhs.eval(1, n, &tmp, &mut k2);
    for k in 0..n {
        for l in 0..LANES {
            tmp[k][l] = y[k][l] + 0.5 * h * k2[k][l];
        }
    }
    rhs.eval(1, n, &tmp, &mut k3);
    for k in 0..n {
        for l in 0..LANES {
            tmp[k][l] = y[k][l] + h * k3[k][l];
        }
    }
    rhs.eval(2, n, &tmp, &mut k4);
    for k in 0..n {
        for l in 0..LANES {
            y[k][l] += h / 6.0 * (k1[k][l] + 2.0 * k2[k][l] + 2.0 * k3[k][l] + k4[k][l]);
        }
    }
}

/// One row of the pattern: the entry of its constant term, if any, and
/// its (column, entry) pairs, columns increasing.
type LaneRow = (Option<usize>, Vec<(usize, usize)>);

/// The affine model's right-hand side for a block: the matrix entries
/// that are non-zero in some lane (row by row, columns increasing, the
/// constant term first in its row), each with its terms in the
/// reference's signal order, times the stage signals.
///
/// It is `Affine::eval` and `apply` to the bit: a sum that starts at `+0`
/// is not changed by adding a zero (IEEE round to nearest), so the zero
/// entries the reference adds, and the terms of a zero signal it skips,
/// can be left out or kept alike; products of finite coefficients and a
/// zero signal are zeros.
pub struct AffineLanes<'a> {
    signals: &'a StageSignals<'a>,
    /// Each entry's range of terms.
    entries: Vec<std::ops::Range<usize>>,
    /// (signal, its coefficient in every lane), by entry, signals increasing.
    terms: Vec<(usize, Lanes)>,
    /// Per row: the index of its constant term's entry, if any, and its
    /// (column, entry) pairs, columns increasing.
    rows: Vec<LaneRow>,
    /// The entries with a term of a moving signal: the others keep their
    /// value over the whole stretch and are evaluated once.
    moving: Vec<usize>,
    /// The entries' values at the three stages of the current step.
    stage: [Vec<Lanes>; 3],
}

impl<'a> AffineLanes<'a> {
    /// The right-hand side of `systems` (one per lane, one model) on a
    /// stretch whose stage signals are `signals`.
    pub fn new(systems: &[&Affine; LANES], signals: &'a StageSignals<'a>) -> AffineLanes<'a> {
        let n = systems[0].n;
        let mut entries = Vec::new();
        let mut terms = Vec::new();
        let mut rows = Vec::with_capacity(n);
        for k in 0..n {
            let mut constant = None;
            let mut cols = Vec::new();
            for j in std::iter::once(MAX_NODES).chain(0..n) {
                let start = terms.len();
                for s in 0..NSIG {
                    if systems.iter().any(|a| a.coef[s][k][j] != 0.0) {
                        terms.push((s, std::array::from_fn(|l| systems[l].coef[s][k][j])));
                    }
                }
                if terms.len() > start {
                    if j == MAX_NODES {
                        constant = Some(entries.len());
                    } else {
                        cols.push((j, entries.len()));
                    }
                    entries.push(start..terms.len());
                }
            }
            rows.push((constant, cols));
        }
        let moving: Vec<usize> =
            (0..entries.len()).filter(|&e| terms[entries[e].clone()].iter().any(|(s, _)| signals.moving[*s])).collect();
        let mut stage: [Vec<Lanes>; 3] = std::array::from_fn(|_| vec![[0.0; LANES]; entries.len()]);
        if signals.seg.steps > 0 {
            let first = signals.at(0);
            for st in stage.iter_mut() {
                lane_matrix(&entries, &terms, &first[0], st, 0..entries.len());
            }
        }
        AffineLanes { signals, entries, terms, rows, moving, stage }
    }
}

const _: () = assert!(NSIG <= 8, "the signals are padded to 8 for an index without a bounds check");

/// Every entry's `0 + sig_s1 c_1 + sig_s2 c_2 + ...` in increasing signal
/// order (a zero signal adds zeros: the same bits as skipping it), for the
/// entries `which`.
#[inline(always)]
fn lane_matrix(
    entries: &[std::ops::Range<usize>],
    terms: &[(usize, Lanes)],
    sig: &Signals,
    out: &mut [Lanes],
    which: impl IntoIterator<Item = usize>,
) {
    let mut padded = [0.0; 8];
    padded[..NSIG].copy_from_slice(sig);
    for e in which {
        let mut acc = [0.0; LANES];
        for (s, c) in &terms[entries[e].clone()] {
            let sv = padded[*s & 7];
            for l in 0..LANES {
                acc[l] += sv * c[l];
            }
        }
        out[e] = acc;
    }
}

impl AffineLanes<'_> {
    /// `dy += f * (this part's dy)` for the rows the part has (a row it
    /// does not have adds `f * 0`, which changes nothing but the sign of a
    /// zero): the oil groups' terms, without a scratch array per group.
    #[inline(always)]
    fn eval_add(&self, stage: usize, n: usize, y: &[Lanes; MAX_NODES], f: &Lanes, dy: &mut [Lanes; MAX_NODES]) {
        let vals = &self.stage[stage];
        for (k, row) in self.rows.iter().enumerate().take(n) {
            if row.0.is_none() && row.1.is_empty() {
                continue;
            }
            let acc = row_value(vals, row, y);
            for l in 0..LANES {
                dy[k][l] += f[l] * acc[l];
            }
        }
    }
}

/// One row of `apply` for every lane: the constant term, then the columns
/// in order (the entries' values at the stage are `vals`).
#[inline(always)]
fn row_value(vals: &[Lanes], (constant, cols): &LaneRow, y: &[Lanes; MAX_NODES]) -> Lanes {
    let mut acc = match constant {
        Some(e) => vals[*e],
        None => [0.0; LANES],
    };
    for &(j, e) in cols {
        let (v, yj) = (&vals[e], &y[j.min(MAX_NODES - 1)]);
        for l in 0..LANES {
            acc[l] += v[l] * yj[l];
        }
    }
    acc
}

impl LaneRhs for AffineLanes<'_> {
    #[inline(always)]
    fn begin_step(&mut self, i: usize, _t: f64, _h: f64) {
        let sig = self.signals.at(i);
        for (st, s) in self.stage.iter_mut().zip(&sig) {
            lane_matrix(&self.entries, &self.terms, s, st, self.moving.iter().copied());
        }
    }

    #[inline(always)]
    fn eval(&self, stage: usize, n: usize, y: &[Lanes; MAX_NODES], dy: &mut [Lanes; MAX_NODES]) {
        let vals = &self.stage[stage];
        for (k, row) in self.rows.iter().enumerate().take(n) {
            dy[k] = row_value(vals, row, y);
        }
    }
}

/// The right-hand side of systems whose oil follows a viscosity law
/// ([`crate::model::oil`]): the constant-property part and each group's
/// part as [`AffineLanes`], each group times its factor at the stage
/// state, per lane, added in group order: [`crate::model::oil::rhs`] to
/// the bit.
pub struct OilLanes<'a> {
    base: AffineLanes<'a>,
    groups: Vec<AffineLanes<'a>>,
    /// The nodes whose ratio the groups use, and each group's index into them.
    nodes: Vec<usize>,
    slot: Vec<usize>,
    scales: Vec<Scale>,
    /// Each lane's law: `a`, `b`, `nu_ref`, `n_film`.
    a: Lanes,
    b: Lanes,
    nu_ref: Lanes,
    n_film: Lanes,
    /// Whether every lane's `n_film` is 0, and which ratios are then needed.
    no_film: bool,
    needed: Vec<bool>,
}

impl<'a> OilLanes<'a> {
    /// The right-hand side of `systems` (one per lane, one model, each with
    /// oil terms of the same groups) on a stretch with stage signals `signals`.
    pub fn new(systems: &[&'a Affine; LANES], signals: &'a StageSignals<'a>) -> OilLanes<'a> {
        let oils: [&OilTerms; LANES] =
            std::array::from_fn(|l| systems[l].oil.as_deref().expect("a system with oil terms"));
        let count = oils[0].groups.len();
        debug_assert!(
            oils.iter().all(|o| o
                .groups
                .iter()
                .zip(&oils[0].groups)
                .all(|(x, y)| (x.node, x.scale) == (y.node, y.scale))),
            "every lane has the same groups"
        );
        let groups = (0..count)
            .map(|g| {
                let sys: [&Affine; LANES] = std::array::from_fn(|l| &oils[l].groups[g].sys);
                AffineLanes::new(&sys, signals)
            })
            .collect();
        let slots = oils[0].slots();
        let (nodes, slot) = (slots.nodes().to_vec(), slots.slot[..count].to_vec());
        let no_film = oils.iter().all(|o| o.n_film == 0.0);
        let needed = (0..nodes.len())
            .map(|i| oils[0].groups.iter().zip(&slot).any(|(g, &s)| s == i && !(no_film && g.scale == Scale::Film)))
            .collect();
        OilLanes {
            no_film,
            needed,
            base: AffineLanes::new(systems, signals),
            groups,
            nodes,
            slot,
            scales: oils[0].groups.iter().map(|g| g.scale).collect(),
            a: std::array::from_fn(|l| oils[l].law.a),
            b: std::array::from_fn(|l| oils[l].law.b),
            nu_ref: std::array::from_fn(|l| oils[l].law.nu_ref),
            n_film: std::array::from_fn(|l| oils[l].n_film),
        }
    }
}

impl LaneRhs for OilLanes<'_> {
    #[inline(always)]
    fn begin_step(&mut self, i: usize, t: f64, h: f64) {
        self.base.begin_step(i, t, h);
        for g in self.groups.iter_mut() {
            g.begin_step(i, t, h);
        }
    }

    #[inline(always)]
    fn eval(&self, stage: usize, n: usize, y: &[Lanes; MAX_NODES], dy: &mut [Lanes; MAX_NODES]) {
        self.base.eval(stage, n, y, dy);
        // `OilTerms::factors`, lane by lane (the loops vectorise). Where no
        // lane has a film exponent the film factors are 1 exactly, as
        // `scale` gives them, and the ratios only they use are not needed.
        let mut r = [[0.0; LANES]; MAX_GROUPS];
        for (i, &node) in self.nodes.iter().enumerate() {
            if !self.needed[i] {
                continue;
            }
            for l in 0..LANES {
                let law = Viscosity { a: self.a[l], b: self.b[l], nu_ref: self.nu_ref[l] };
                r[i][l] = law.ratio(y[node][l]);
            }
        }
        for (g, grp) in self.groups.iter().enumerate() {
            let mut f = [1.0; LANES];
            if !(self.scales[g] == Scale::Film && self.no_film) {
                for l in 0..LANES {
                    f[l] = scale(self.scales[g], r[self.slot[g]][l], self.n_film[l]);
                }
            }
            grp.eval_add(stage, n, y, &f, dy);
        }
    }
}
