//! The general vectorised RK4 kernel of the CPU backend: a block of
//! [`LANES`] variants advances together through classic RK4, structure of
//! arrays, on stretches where the Jacobian moves in time (flow and pressure
//! ramps) or with the state (the oil law). The schedule's signals are the
//! same for every variant, so each stage's right-hand side is evaluated
//! for the whole block from per-variant coefficients.
//!
//! The right-hand side is a trait, [`LaneRhs`]: the affine system
//! ([`AffineLanes`]: the structure's slots times the stage signals), the
//! same for up to 8 nodes with dense stage matrices ([`DenseLanes`]), and
//! the oil law's ([`OilLanes`]: each group times its factor).
//! [`AffineLanes`] and [`OilLanes`] do exactly the arithmetic of the
//! reference ([`crate::model::Affine::rhs`] and
//! [`crate::integrate::rk4_step`]: the same products and sums in the same
//! order, no fused operations), so they agree with it to the last bit.
//! [`DenseLanes`] sums the same terms in the same order with each product
//! fused into its sum (a third of the instructions, and the state in
//! registers): within the rounding of those sums of the reference. Every
//! kernel gives the same bits on every instruction set.

use crate::integrate::Segment;
use crate::model::network::Structure;
use crate::model::oil::{power, Viscosity};
use crate::model::schedule::Schedule;
use crate::model::Affine;

/// Variants per block.
pub const LANES: usize = 8;

/// One value per lane.
pub type Lanes = [f64; LANES];

/// One value per lane on a cache line of its own (the elements of the
/// kernel's vectors: a 64-byte load that straddles two lines costs twice).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
pub struct L64(pub Lanes);

/// The schedule's signals at the three stage times of every step of one
/// stretch: the same for every variant, so computed once per job, unless
/// the stretch is so long that the table would not be small
/// ([`StageSignals::MAX_TABLE`] values); then each block computes them as
/// it goes (the same values).
pub struct StageSignals<'a> {
    schedule: &'a Schedule,
    seg: Segment,
    nsig: usize,
    /// `table[(i * 3 + stage) * nsig + s]`.
    table: Option<Vec<f64>>,
    /// Whether each signal takes more than one value on the stretch (all,
    /// where there is no table).
    moving: Vec<bool>,
    /// Per step, whether its signals at `t` are those of the step before
    /// at `t + h`, to the bit (false where there is no table): then so are
    /// its stage values at `t`, which [`DenseLanes`] carries over.
    carried: Vec<bool>,
}

impl<'a> StageSignals<'a> {
    /// Most values of a stretch's table (8 bytes each).
    pub const MAX_TABLE: usize = 1 << 23;

    /// The stage signals of stretch `seg`, at the times the reference step
    /// uses (`t`, `t + h/2`, `t + h` with `t = t0 + i h`).
    pub fn new(schedule: &'a Schedule, seg: &Segment) -> StageSignals<'a> {
        let nsig = schedule.nsig();
        let mut out = StageSignals {
            schedule,
            seg: *seg,
            nsig,
            table: None,
            moving: vec![true; nsig],
            carried: vec![false; seg.steps],
        };
        if seg.steps * 3 * nsig <= Self::MAX_TABLE {
            let mut table = vec![0.0; seg.steps * 3 * nsig];
            for i in 0..seg.steps {
                out.compute(i, &mut table[i * 3 * nsig..(i + 1) * 3 * nsig]);
            }
            out.moving = (0..nsig).map(|k| table.chunks(nsig).any(|s| s[k].to_bits() != table[k].to_bits())).collect();
            let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
            for i in 1..seg.steps {
                let end_before = &table[((i - 1) * 3 + 2) * nsig..(i * 3) * nsig];
                out.carried[i] = same(&table[i * 3 * nsig..(i * 3 + 1) * nsig], end_before);
            }
            out.table = Some(table);
        }
        out
    }

    fn compute(&self, i: usize, out: &mut [f64]) {
        let (seg, t) = (&self.seg, self.seg.t0 + self.seg.h * i as f64);
        for (st, ts) in [t, t + 0.5 * seg.h, t + seg.h].into_iter().enumerate() {
            self.schedule.signals_into(seg.sched_seg, ts, &mut out[st * self.nsig..(st + 1) * self.nsig]);
        }
    }

    /// The stage signals of step `i` (`3 * nsig` values) into `buf`, or a
    /// slice of the table.
    #[inline(always)]
    fn at<'b>(&'b self, i: usize, buf: &'b mut Vec<f64>) -> &'b [f64] {
        match &self.table {
            Some(t) => &t[i * 3 * self.nsig..(i + 1) * 3 * self.nsig],
            None => {
                buf.resize(3 * self.nsig, 0.0);
                self.compute(i, buf);
                buf
            }
        }
    }

    /// The stage signals of step `i` by stage (`t`, `t + h/2`, `t + h`),
    /// computed into `buf` where there is no table.
    #[inline(always)]
    fn stages<'b>(&'b self, i: usize, buf: &'b mut Vec<f64>) -> StageSig<'b> {
        let (s0, rest) = self.at(i, buf).split_at(self.nsig);
        let (s1, s2) = rest.split_at(self.nsig);
        [s0, s1, s2]
    }

    pub fn nsig(&self) -> usize {
        self.nsig
    }
}

/// The stage signals of one step: at `t`, `t + h/2` and `t + h`.
type StageSig<'s> = [&'s [f64]; 3];

/// A group's slots in the structure's order (its entries come sorted by
/// row, then column, then signal): each slot's row, column (`n` for the
/// constant term) and range of entries, one term each.
fn slot_entries(st: &Structure, g: usize) -> Vec<(usize, usize, std::ops::Range<usize>)> {
    let r = st.group_entries(g);
    let mut out = Vec::new();
    let mut i = r.start;
    while i < r.end {
        let (row, col) = (st.entries[i].row as usize, st.entries[i].col as usize);
        let start = i;
        while i < r.end && st.entries[i].row as usize == row && st.entries[i].col as usize == col {
            i += 1;
        }
        out.push((row, col, start..i));
    }
    out
}

/// A right-hand side `dy/dt = f(t, y)` evaluated for a block of lanes on
/// `N` (padded) nodes.
pub trait LaneRhs<const N: usize> {
    /// Prepare step `i` of the stretch.
    fn begin_step(&mut self, i: usize);
    /// `dy` at stage `stage` (0: `t`, 1: `t + h/2`, 2: `t + h`).
    fn eval(&mut self, stage: usize, y: &[Lanes; N], dy: &mut [Lanes; N]);
    /// One RK4 step `i` of every lane by `h` ([`rk4_lanes`], unless the
    /// right-hand side has its own form of the same arithmetic).
    #[inline(always)]
    fn step(&mut self, i: usize, h: f64, y: &mut [Lanes; N])
    where
        Self: Sized,
    {
        rk4_lanes(self, i, h, y)
    }
}

/// One classic RK4 step of every lane (all `N` rows: a padding row has a
/// zero derivative and keeps its value), in the reference's order of
/// operations: `k1 = f(y)`, `k2 = f(y + h/2 k1)`, `k3 = f(y + h/2 k2)`,
/// `k4 = f(y + h k3)`, `y += h/6 (k1 + 2 k2 + 2 k3 + k4)`.
#[inline(always)]
pub fn rk4_lanes<const N: usize>(rhs: &mut impl LaneRhs<N>, i: usize, h: f64, y: &mut [Lanes; N]) {
    rhs.begin_step(i);
    // On cache lines of their own: a 64-byte access that straddles two
    // lines (the stack frame is only 16-byte aligned) costs twice, and a
    // store forwarded to a load across lines stalls.
    let mut s =
        Stages { k1: [[0.0; LANES]; N], k2: [[0.0; LANES]; N], k3: [[0.0; LANES]; N], k4: [[0.0; LANES]; N], tmp: *y };
    let Stages { k1, k2, k3, k4, tmp } = &mut s;
    // The combinations run over the flattened rows (unit stride): written
    // row by row, the compiler vectorised across the rows with gathers.
    rhs.eval(0, y, k1);
    axpy(tmp.as_flattened_mut(), y.as_flattened(), 0.5 * h, k1.as_flattened());
    rhs.eval(1, tmp, k2);
    axpy(tmp.as_flattened_mut(), y.as_flattened(), 0.5 * h, k2.as_flattened());
    rhs.eval(1, tmp, k3);
    axpy(tmp.as_flattened_mut(), y.as_flattened(), h, k3.as_flattened());
    rhs.eval(2, tmp, k4);
    let (k1, k2, k3, k4) = (k1.as_flattened(), k2.as_flattened(), k3.as_flattened(), k4.as_flattened());
    for (i, yi) in y.as_flattened_mut().iter_mut().enumerate() {
        *yi += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

/// The stages of one RK4 step of a block, 64-byte aligned.
#[repr(C, align(64))]
struct Stages<const N: usize> {
    k1: [Lanes; N],
    k2: [Lanes; N],
    k3: [Lanes; N],
    k4: [Lanes; N],
    tmp: [Lanes; N],
}

/// `out = y + a x`, element by element.
#[inline(always)]
fn axpy(out: &mut [f64], y: &[f64], a: f64, x: &[f64]) {
    for ((o, yi), xi) in out.iter_mut().zip(y).zip(x) {
        *o = yi + a * xi;
    }
}

/// One row of a group's slots: its node, the slot of its constant term (if
/// any), and the range of its (column, slot) pairs in [`AffineLanes`]'s
/// `cols`, columns increasing.
#[derive(Clone, Debug)]
struct LaneRow {
    node: usize,
    konst: Option<usize>,
    cols: std::ops::Range<usize>,
}

/// One group's right-hand side for a block: per slot (a matrix entry or a
/// constant term), its terms `(signal, coefficient in every lane)` in
/// signal order; per slot, its values at the three stages of the current
/// step, side by side.
///
/// It is [`Affine::rhs`] to the bit: each slot's value is `0 + sum sig c`
/// in signal order, each row `0 + constant + sum value*T_col`. The slots
/// whose terms are all of signals that do not move on the stretch are
/// evaluated once; the others once per step, the three stages in one pass
/// over their terms (each stage's sum in the same order as alone).
pub struct AffineLanes<'a> {
    signals: &'a StageSignals<'a>,
    /// The moving slots: each slot and the end of its terms in
    /// `msig`/`mcoef` (the start is the previous slot's end).
    mslots: Vec<(usize, usize)>,
    msig: Vec<usize>,
    mcoef: Vec<L64>,
    rows: Vec<LaneRow>,
    /// Every row's (column, slot) pairs, row after row.
    cols: Vec<(usize, usize)>,
    /// Whether some node's row has no slot (its derivative is 0).
    gaps: bool,
    /// Each slot's values at the three stages of the current step.
    stage: Vec<[L64; 3]>,
    buf: Vec<f64>,
}

impl<'a> AffineLanes<'a> {
    /// The right-hand side of group `g` of `systems` (one per lane, one
    /// structure) on a stretch whose stage signals are `signals`.
    pub fn new(systems: &[&Affine; LANES], g: usize, signals: &'a StageSignals<'a>) -> AffineLanes<'a> {
        let st: &Structure = &systems[0].structure;
        let n = st.n;
        // Per slot, its terms, in the structure's order.
        let mut slots: Vec<Vec<(usize, Lanes)>> = Vec::new();
        let mut rows: Vec<LaneRow> = Vec::new();
        let mut cols = Vec::new();
        for (row, col, entries) in slot_entries(st, g) {
            let terms: Vec<(usize, Lanes)> =
                entries.map(|i| (st.entries[i].signal as usize, std::array::from_fn(|l| systems[l].coef[i]))).collect();
            if rows.last().is_none_or(|x| x.node != row) {
                rows.push(LaneRow { node: row, konst: None, cols: cols.len()..cols.len() });
            }
            let last = rows.last_mut().expect("a row");
            if col == n {
                last.konst = Some(slots.len());
            } else {
                cols.push((col, slots.len()));
                last.cols.end = cols.len();
            }
            slots.push(terms);
        }
        let gaps = rows.len() < n;
        let mut stage = vec![[L64([0.0; LANES]); 3]; slots.len()];
        if signals.seg.steps > 0 {
            let mut buf = Vec::new();
            let first = signals.at(0, &mut buf);
            for (e, terms) in slots.iter().enumerate() {
                let v = slot_value(terms.iter().map(|(s, c)| (first[*s], c)));
                stage[e] = [L64(v); 3];
            }
        }
        let (mut mslots, mut msig, mut mcoef) = (Vec::new(), Vec::new(), Vec::new());
        for (e, terms) in slots.iter().enumerate() {
            if terms.iter().any(|(s, _)| signals.moving[*s]) {
                for (s, c) in terms {
                    msig.push(*s);
                    mcoef.push(L64(*c));
                }
                mslots.push((e, msig.len()));
            }
        }
        AffineLanes { signals, mslots, msig, mcoef, rows, cols, gaps, stage, buf: Vec::new() }
    }

    /// `dy += f * (this group's dy)` for the rows the group has: the oil
    /// groups' terms.
    #[inline(always)]
    fn eval_add<const N: usize>(&self, stage: usize, y: &[Lanes; N], f: &Lanes, dy: &mut [Lanes; N]) {
        for row in &self.rows {
            let acc = row_value(&self.stage, stage, row, &self.cols[row.cols.clone()], y);
            for l in 0..LANES {
                dy[row.node][l] += f[l] * acc[l];
            }
        }
    }
}

/// A slot's `0 + sig_1 c_1 + sig_2 c_2 + ...` in signal order.
#[inline(always)]
fn slot_value<'c>(terms: impl Iterator<Item = (f64, &'c Lanes)>) -> Lanes {
    let mut acc = [0.0; LANES];
    for (sv, c) in terms {
        for l in 0..LANES {
            acc[l] += sv * c[l];
        }
    }
    acc
}

/// One row for every lane at stage `st`: the constant term (or `0`), then
/// the columns `cols` in order; `0 + c` is `c`, so this is the reference's
/// `0 + constant + ...` to the bit.
#[inline(always)]
fn row_value<const N: usize>(
    vals: &[[L64; 3]],
    st: usize,
    row: &LaneRow,
    cols: &[(usize, usize)],
    y: &[Lanes; N],
) -> Lanes {
    let mut acc = match row.konst {
        Some(e) => vals[e][st].0,
        None => [0.0; LANES],
    };
    for &(j, e) in cols {
        let (v, yj) = (&vals[e][st].0, &y[j]);
        for l in 0..LANES {
            acc[l] += v[l] * yj[l];
        }
    }
    acc
}

impl<const N: usize> LaneRhs<N> for AffineLanes<'_> {
    #[inline(always)]
    fn begin_step(&mut self, i: usize) {
        if self.mslots.is_empty() {
            return;
        }
        let [s0, s1, s2] = self.signals.stages(i, &mut self.buf);
        let mut start = 0;
        for &(e, end) in &self.mslots {
            let mut acc = [[0.0; LANES]; 3];
            for (&s, L64(c)) in self.msig[start..end].iter().zip(&self.mcoef[start..end]) {
                let (a, b, d) = (s0[s], s1[s], s2[s]);
                for l in 0..LANES {
                    acc[0][l] += a * c[l];
                    acc[1][l] += b * c[l];
                    acc[2][l] += d * c[l];
                }
            }
            self.stage[e] = acc.map(L64);
            start = end;
        }
    }

    #[inline(always)]
    fn eval(&mut self, stage: usize, y: &[Lanes; N], dy: &mut [Lanes; N]) {
        if self.gaps {
            *dy = [[0.0; LANES]; N];
        }
        for row in &self.rows {
            dy[row.node] = row_value(&self.stage, stage, row, &self.cols[row.cols.clone()], y);
        }
    }
}

/// What a group factor's power is in every lane of a block: the same in
/// all lanes (1, -1 or 0: no exponential), or not.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PowerKind {
    One,
    MinusOne,
    Zero,
    General,
}

/// The right-hand side of systems whose oil follows a viscosity law: each
/// group as [`AffineLanes`], times its factor (a product of powers of the
/// ratios at the stage state), added in group order:
/// [`crate::model::Affine::rhs`] to the bit.
pub struct OilLanes<'a> {
    groups: Vec<AffineLanes<'a>>,
    rnodes: Vec<usize>,
    /// Per group (from 1), its factors: (rnode slot, kind, exponent per lane).
    factors: Vec<Vec<(usize, PowerKind, Lanes)>>,
    /// Whether each rnode's ratio is needed (some factor with a power).
    needed: Vec<bool>,
    a: Lanes,
    b: Lanes,
    nu_ref: Lanes,
    /// Scratch: the ratios and the factors at the current stage.
    r: Vec<Lanes>,
    f: Vec<Lanes>,
    /// The state whose factors `f` holds, where [`OilLanes::factors_kept`]
    /// left them for the next step's first stage (at the same state).
    kept: Option<Vec<f64>>,
}

impl<'a> OilLanes<'a> {
    /// The right-hand side of `systems` (one per lane, one structure, each
    /// with the oil law) on a stretch with stage signals `signals`.
    pub fn new(systems: &[&'a Affine; LANES], signals: &'a StageSignals<'a>) -> OilLanes<'a> {
        let st: &Structure = &systems[0].structure;
        let oils: [&crate::model::oil::OilTerms; LANES] =
            std::array::from_fn(|l| systems[l].oil.as_deref().expect("a system with the oil law"));
        let groups = (0..st.groups.len()).map(|g| AffineLanes::new(systems, g, signals)).collect();
        let mut needed = vec![false; st.rnodes.len()];
        let factors = st
            .groups
            .iter()
            .enumerate()
            .map(|(g, fs)| {
                fs.iter()
                    .enumerate()
                    .map(|(i, (slot, _))| {
                        let e: Lanes = std::array::from_fn(|l| oils[l].exponents[g][i]);
                        let kind = if e.iter().all(|&x| x == 1.0) {
                            PowerKind::One
                        } else if e.iter().all(|&x| x == -1.0) {
                            PowerKind::MinusOne
                        } else if e.iter().all(|&x| x == 0.0) {
                            PowerKind::Zero
                        } else {
                            PowerKind::General
                        };
                        if kind != PowerKind::Zero {
                            needed[*slot] = true;
                        }
                        (*slot, kind, e)
                    })
                    .collect()
            })
            .collect();
        OilLanes {
            groups,
            rnodes: st.rnodes.clone(),
            factors,
            needed,
            a: std::array::from_fn(|l| oils[l].law.a),
            b: std::array::from_fn(|l| oils[l].law.b),
            nu_ref: std::array::from_fn(|l| oils[l].law.nu_ref),
            r: vec![[0.0; LANES]; st.rnodes.len()],
            f: vec![[1.0; LANES]; st.groups.len()],
            kept: None,
        }
    }

    /// [`OilLanes::factors`] at the state after a step, kept for the next
    /// step's first stage, which evaluates them at the same state (the
    /// runaway check and the next `k1` share one evaluation of the law).
    #[inline(always)]
    pub fn factors_kept<const N: usize>(&mut self, y: &[Lanes; N]) -> &[Lanes] {
        self.factors(y);
        let mut kept = self.kept.take().unwrap_or_default();
        kept.clear();
        kept.extend_from_slice(y.as_flattened());
        self.kept = Some(kept);
        &self.f
    }

    /// Whether `f` holds the factors at `y` ([`OilLanes::factors_kept`]).
    fn holds<const N: usize>(&self, y: &[Lanes; N]) -> bool {
        let y = y.as_flattened();
        self.kept
            .as_ref()
            .is_some_and(|k| k.len() == y.len() && k.iter().zip(y).all(|(a, b)| a.to_bits() == b.to_bits()))
    }

    /// Every group's factor at state `y`, lane by lane (the loops
    /// vectorise): [`crate::model::oil::OilTerms::factors`] to the bit.
    #[inline(always)]
    pub fn factors<const N: usize>(&mut self, y: &[Lanes; N]) -> &[Lanes] {
        if let Some(k) = &mut self.kept {
            k.clear();
        }
        let r = &mut self.r;
        for (i, &node) in self.rnodes.iter().enumerate() {
            if !self.needed[i] {
                continue;
            }
            for l in 0..LANES {
                let law = Viscosity { a: self.a[l], b: self.b[l], nu_ref: self.nu_ref[l] };
                r[i][l] = law.ratio(y[node][l]);
            }
        }
        for (fs, out) in self.factors.iter().zip(self.f.iter_mut()) {
            *out = {
                let mut out = [1.0; LANES];
                let mut first = true;
                for (slot, kind, e) in fs {
                    let mut f = [1.0; LANES];
                    match kind {
                        PowerKind::One => f = r[*slot],
                        PowerKind::MinusOne => {
                            for l in 0..LANES {
                                f[l] = 1.0 / r[*slot][l];
                            }
                        }
                        PowerKind::Zero => {}
                        PowerKind::General => {
                            for l in 0..LANES {
                                f[l] = power(r[*slot][l], e[l]);
                            }
                        }
                    }
                    if first {
                        out = f;
                        first = false;
                    } else {
                        for l in 0..LANES {
                            out[l] *= f[l];
                        }
                    }
                }
                out
            };
        }
        &self.f
    }
}

impl<const N: usize> LaneRhs<N> for OilLanes<'_> {
    #[inline(always)]
    fn begin_step(&mut self, i: usize) {
        for g in self.groups.iter_mut() {
            LaneRhs::<N>::begin_step(g, i);
        }
    }

    #[inline(always)]
    fn eval(&mut self, stage: usize, y: &[Lanes; N], dy: &mut [Lanes; N]) {
        LaneRhs::<N>::eval(&mut self.groups[0], stage, y, dy);
        if !(stage == 0 && self.holds(y)) {
            self.factors(y);
        }
        for (g, grp) in self.groups.iter().enumerate().skip(1) {
            grp.eval_add(stage, y, &self.f[g], dy);
        }
    }
}

/// The flows of a block that can run away: per flow, its terms `(group,
/// signal)` and their coefficients in every lane.
pub struct RunawayLanes {
    flows: Vec<Vec<(usize, usize, Lanes)>>,
}

impl RunawayLanes {
    pub fn new(systems: &[&Affine; LANES]) -> RunawayLanes {
        let st = &systems[0].structure;
        let flows = st
            .runaway
            .iter()
            .enumerate()
            .map(|(fi, f)| {
                f.terms
                    .iter()
                    .enumerate()
                    .map(|(t, &(g, s))| {
                        let c: Lanes =
                            std::array::from_fn(|l| systems[l].oil.as_ref().map_or(0.0, |o| o.runaway_coef[fi][t]));
                        (g as usize, s as usize, c)
                    })
                    .collect()
            })
            .collect();
        RunawayLanes { flows }
    }

    pub fn is_empty(&self) -> bool {
        self.flows.is_empty()
    }

    /// Per lane, the first flow that has run away for group factors `f` at
    /// signals `s`: [`crate::model::oil::runaway_of`] lane by lane.
    #[inline(always)]
    pub fn check(&self, s: &[f64], f: &[Lanes]) -> [Option<usize>; LANES] {
        let mut out = [None; LANES];
        for (fi, terms) in self.flows.iter().enumerate() {
            let (mut rate, mut at_one) = ([0.0; LANES], [0.0; LANES]);
            for (g, sig, c) in terms {
                for l in 0..LANES {
                    let q = c[l] * s[*sig];
                    at_one[l] += q;
                    rate[l] += q * f[*g][l];
                }
            }
            // The comparisons in vector registers; a lane's first flow is
            // looked for only where some lane has run away (rare).
            let hit: [bool; LANES] = std::array::from_fn(|l| rate[l] <= 0.0 && at_one[l] > 0.0);
            if hit.iter().fold(false, |a, &h| a | h) {
                for (o, h) in out.iter_mut().zip(hit) {
                    if o.is_none() && h {
                        *o = Some(fi);
                    }
                }
            }
        }
        out
    }
}

impl StageSignals<'_> {
    /// The signals at the end of step `i` (its stage 2).
    pub fn end_of<'b>(&'b self, i: usize, buf: &'b mut Vec<f64>) -> &'b [f64] {
        self.stages(i, buf)[2]
    }
}

/// `r`, through a barrier the compiler cannot see through, so that a
/// kernel reads `*r` from memory after each call: without it the compiler
/// hoists the loads of a step map out of the step loop (or keeps a stage
/// matrix's entries between two stages) and, short of registers, spills
/// them to a stack frame that is only 16-byte aligned, where most loads
/// straddle two cache lines.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::pointers_in_nomem_asm_block)]
pub(super) fn reread<T>(r: &T) -> &T {
    let mut p = r as *const T;
    // SAFETY: an empty asm block that only passes the pointer through (it
    // reads no memory: `nomem` is true, hence the allow), so `p` is still
    // `r`, valid for the borrow's lifetime.
    unsafe {
        std::arch::asm!("/* {0} */", inout(reg) p, options(nomem, nostack, preserves_flags));
        &*p
    }
}

/// The stage matrices of [`DenseLanes`]: per stage, the `N x N` matrix
/// and the constant column, every entry a lane vector on a line of its
/// own (entries the network does not have stay 0).
#[repr(C, align(64))]
struct DenseStages<const N: usize> {
    m: [[[Lanes; N]; N]; 3],
    c: [[Lanes; N]; 3],
}

impl<const N: usize> DenseStages<N> {
    /// Entries in all, each a [`Lanes`] (`m`, then `c`, with no padding
    /// between: `repr(C)`, and a `Lanes` is 8-byte aligned).
    const ENTRIES: usize = 3 * N * N + 3 * N;

    /// Where slot (`row`, `col`) sits in the entries as one array (`col`
    /// `N` for the constant term): its entry at `t`, and the distance to the
    /// same entry of the next stage.
    const fn place_of(row: usize, col: usize) -> (usize, usize) {
        if col == N {
            (3 * N * N + row, N)
        } else {
            (row * N + col, N * N)
        }
    }

    /// The entries of `place` ([`Self::place_of`]) at the three stages.
    ///
    /// # Safety
    /// `place.0 + 2 * place.1 < ENTRIES` and `place.1 > 0`
    /// ([`DenseLanes::new`] asserts it of every moving slot).
    #[inline(always)]
    unsafe fn places(&mut self, (first, stride): (usize, usize)) -> [*mut f64; 3] {
        let base = (self as *mut Self).cast::<Lanes>();
        // SAFETY: inside the entries (the caller's contract).
        std::array::from_fn(|k| unsafe { base.add(first + k * stride).cast::<f64>() })
    }
}

/// The right-hand side of a block of constant-oil systems on a ramp, for
/// networks of up to 8 nodes: the three stage matrices of a step dense
/// (the zeros are exact no-ops of a fused multiply-add), so that a stage is
/// `N * N` fused multiply-adds in registers with no index arithmetic, and
/// each moving slot's stage values are its terms summed by fused
/// multiply-adds in signal order. The same sums as [`Affine::rhs`] in the
/// same order, each product fused with its sum: within a few ulps of the
/// reference per stage, and the same bits on every instruction set.
pub struct DenseLanes<'a, const N: usize> {
    signals: &'a StageSignals<'a>,
    /// The moving slots: where each sits in the stage matrices
    /// ([`DenseStages::place_of`]: its entry at `t`, the distance between
    /// stages) and the end of its terms in `msig`/`mcoef`.
    mslots: Vec<(usize, usize, usize)>,
    msig: Vec<usize>,
    mcoef: Vec<L64>,
    st: Box<DenseStages<N>>,
    buf: Vec<f64>,
    /// The step whose stage values `st` holds, if any.
    last: Option<usize>,
    /// The intrinsics the stage values take (all give the same bits).
    simd: Simd,
}

/// Which intrinsics a kernel of this module uses where the compiler's own
/// vectorisation falls short (every choice gives the same bits).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    Avx512,
    Avx2,
    Portable,
}

impl<'a, const N: usize> DenseLanes<'a, N> {
    /// Whether a network of `n` nodes takes this kernel.
    pub const fn fits(n: usize) -> bool {
        n <= N && N <= 8
    }

    /// The right-hand side of `systems` (one per lane, one structure, no
    /// oil law) on a stretch whose stage signals are `signals`.
    /// `simd` is what the CPU has (the caller checked it).
    pub fn new(systems: &[&Affine; LANES], signals: &'a StageSignals<'a>, simd: Simd) -> DenseLanes<'a, N> {
        let st: &Structure = &systems[0].structure;
        debug_assert!(st.groups.len() == 1 && st.n <= N);
        let n = st.n;
        let mut stages = Box::new(DenseStages { m: [[[[0.0; LANES]; N]; N]; 3], c: [[[0.0; LANES]; N]; 3] });
        let (mut mslots, mut msig, mut mcoef) = (Vec::new(), Vec::new(), Vec::new());
        let mut buf = Vec::new();
        let first = if signals.seg.steps > 0 { Some(signals.at(0, &mut buf)) } else { None };
        for (row, col, terms) in slot_entries(st, 0) {
            let col = if col == n { N } else { col };
            if terms.clone().any(|t| signals.moving[st.entries[t].signal as usize]) {
                for t in terms {
                    msig.push(st.entries[t].signal as usize);
                    mcoef.push(L64(std::array::from_fn(|l| systems[l].coef[t])));
                }
                let (first, stride) = DenseStages::<N>::place_of(row, col);
                mslots.push((first, stride, msig.len()));
            } else if let Some(first) = first {
                let mut v = [0.0; LANES];
                for t in terms {
                    let s = first[st.entries[t].signal as usize];
                    for l in 0..LANES {
                        v[l] = s.mul_add(systems[l].coef[t], v[l]);
                    }
                }
                for place in slot_places(&mut stages, row, col) {
                    *place = v;
                }
            }
        }
        // What the stage values' unchecked reads rely on (`Slots`; the
        // terms' count is checked where they are read, `slot_terms`).
        assert!(msig.iter().all(|&s| s < signals.nsig()));
        assert!(mslots.iter().all(|&(first, stride, _)| stride > 0 && first + 2 * stride < DenseStages::<N>::ENTRIES));
        DenseLanes { signals, mslots, msig, mcoef, st: stages, buf: Vec::new(), last: None, simd }
    }
}

impl<const N: usize> LaneRhs<N> for DenseLanes<'_, N> {
    #[inline(always)]
    fn begin_step(&mut self, i: usize) {
        if self.mslots.is_empty() {
            return;
        }
        // The values at `t` are the last step's at `t + h` where the
        // signals are (the same sums of the same numbers).
        let carry = i > 0 && self.last == Some(i - 1) && self.signals.carried[i];
        self.last = Some(i);
        let sig = self.signals.stages(i, &mut self.buf);
        let slots = (&self.mslots[..], &self.msig[..], &self.mcoef[..], self.signals.nsig());
        match (self.simd, carry) {
            // SAFETY: `simd` names only what the CPU has.
            #[cfg(target_arch = "x86_64")]
            (Simd::Avx512, false) => unsafe { stage_values_avx512::<N, false>(slots, sig, &mut self.st) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            (Simd::Avx512, true) => unsafe { stage_values_avx512::<N, true>(slots, sig, &mut self.st) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            (Simd::Avx2, false) => unsafe { stage_values_avx2::<N, false>(slots, sig, &mut self.st) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            (Simd::Avx2, true) => unsafe { stage_values_avx2::<N, true>(slots, sig, &mut self.st) },
            (_, false) => stage_values::<N, false>(slots, sig, &mut self.st),
            (_, true) => stage_values::<N, true>(slots, sig, &mut self.st),
        }
    }

    #[inline(always)]
    fn step(&mut self, i: usize, h: f64, y: &mut [Lanes; N]) {
        #[cfg(target_arch = "x86_64")]
        if self.simd == Simd::Avx512 {
            LaneRhs::<N>::begin_step(self, i);
            // SAFETY: `avx512` is set only where the CPU has AVX-512F.
            unsafe { dense_rk4_avx512(&self.st, h, y) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if self.simd == Simd::Avx2 {
            LaneRhs::<N>::begin_step(self, i);
            // SAFETY: `avx2` is set only where the CPU has AVX2 and FMA.
            unsafe { dense_rk4_avx2(&self.st, h, y) };
            return;
        }
        rk4_lanes(self, i, h, y)
    }

    #[inline(always)]
    fn eval(&mut self, stage: usize, y: &[Lanes; N], dy: &mut [Lanes; N]) {
        let (m, c) = (&self.st.m[stage], &self.st.c[stage]);
        for r in 0..N {
            let mut acc = c[r];
            for j in 0..N {
                for l in 0..LANES {
                    acc[l] = m[r][j][l].mul_add(y[j][l], acc[l]);
                }
            }
            dy[r] = acc;
        }
    }
}

/// [`DenseLanes`]' moving slots: each (its place in the stage matrices,
/// [`DenseStages::place_of`], and the end of its terms), the
/// terms' signals and their coefficients (as many, which [`slot_terms`]
/// checks), and the signal count, which every term's signal is below
/// ([`DenseLanes::new`] asserts it).
type Slots<'s> = (&'s [(usize, usize, usize)], &'s [usize], &'s [L64], usize);

/// The terms `start..end` of [`Slots`] as (signal, coefficients), without
/// bounds checks (the stage values' loads had spent a compare and a branch
/// on each of five indices a term): `end` is checked against the terms
/// here, each signal against the signal count by [`DenseLanes::new`], and
/// the caller reads the stage signals only after checking that each
/// holds that many values.
#[inline(always)]
fn slot_terms<'s>(
    msig: &'s [usize],
    mcoef: &'s [L64],
    start: usize,
    end: usize,
) -> impl Iterator<Item = (usize, &'s L64)> + 's {
    assert!(end <= msig.len() && msig.len() == mcoef.len());
    // SAFETY: `start <= t < end <= len` for both slices (checked above).
    (start..end).map(move |t| unsafe { (*msig.get_unchecked(t), mcoef.get_unchecked(t)) })
}

/// Where a moving slot's three stage values go: row `row`'s column `col`
/// of each stage matrix, or its constant term where `col` is `N`.
#[inline(always)]
fn slot_places<const N: usize>(st: &mut DenseStages<N>, row: usize, col: usize) -> [&mut Lanes; 3] {
    if col == N {
        let [c0, c1, c2] = &mut st.c;
        [&mut c0[row], &mut c1[row], &mut c2[row]]
    } else {
        let [m0, m1, m2] = &mut st.m;
        [&mut m0[row][col], &mut m1[row][col], &mut m2[row][col]]
    }
}

/// The moving slots' values at the three stages of a step (stage signals
/// `sig`) into their places in `st`: each the sum of its
/// terms by fused multiply-adds in signal order, from 0. With `CARRY` the
/// values at `t` are the ones `st` holds at `t + h` (the step before's,
/// where [`StageSignals`] found the signals the same), and only the other
/// two stages are summed.
#[inline(always)]
fn stage_values<const N: usize, const CARRY: bool>(slots: Slots, [s0, s1, s2]: StageSig, st: &mut DenseStages<N>) {
    let (mslots, msig, mcoef, _) = slots;
    let mut start = 0;
    for &(first, stride, end) in mslots {
        let (mut a0, mut a1, mut a2) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
        for (&s, L64(c)) in msig[start..end].iter().zip(&mcoef[start..end]) {
            for l in 0..LANES {
                if !CARRY {
                    a0[l] = s0[s].mul_add(c[l], a0[l]);
                }
                a1[l] = s1[s].mul_add(c[l], a1[l]);
                a2[l] = s2[s].mul_add(c[l], a2[l]);
            }
        }
        // SAFETY: every moving slot's place is inside the entries
        // (`DenseLanes::new`), and its three entries are distinct lines.
        let [d0, d1, d2] = unsafe { st.places((first, stride)).map(|p| &mut *p.cast::<Lanes>()) };
        if CARRY {
            a0 = *d2;
        }
        (*d0, *d1, *d2) = (a0, a1, a2);
        start = end;
    }
}

/// [`stage_values`] with AVX-512 intrinsics (the compiler kept the lanes of
/// the portable loop in scalar registers): the same fused operations in the
/// same order, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn stage_values_avx512<const N: usize, const CARRY: bool>(
    slots: Slots,
    [s0, s1, s2]: StageSig,
    st: &mut DenseStages<N>,
) {
    use std::arch::x86_64::*;
    let (mslots, msig, mcoef, nsig) = slots;
    assert!(s0.len() >= nsig && s1.len() >= nsig && s2.len() >= nsig);
    let mut start = 0;
    for &(first, stride, end) in mslots {
        let (mut a0, mut a1, mut a2) = (_mm512_setzero_pd(), _mm512_setzero_pd(), _mm512_setzero_pd());
        for (s, L64(c)) in slot_terms(msig, mcoef, start, end) {
            // SAFETY: `c` is 8 doubles on a 64-byte line; `s` is below the
            // signal count, which each stage's signals hold (see
            // `slot_terms`, and the assert above).
            unsafe {
                let c = _mm512_load_pd(c.as_ptr());
                if !CARRY {
                    a0 = _mm512_fmadd_pd(_mm512_set1_pd(*s0.get_unchecked(s)), c, a0);
                }
                a1 = _mm512_fmadd_pd(_mm512_set1_pd(*s1.get_unchecked(s)), c, a1);
                a2 = _mm512_fmadd_pd(_mm512_set1_pd(*s2.get_unchecked(s)), c, a2);
            }
        }
        // SAFETY: every moving slot's place is inside the entries
        // (`DenseLanes::new`); each is 8 doubles on a 64-byte line (the
        // stages are 64-byte aligned, each entry 64 bytes).
        unsafe {
            let dst = st.places((first, stride));
            if CARRY {
                a0 = _mm512_load_pd(dst[2]);
            }
            _mm512_store_pd(dst[0], a0);
            _mm512_store_pd(dst[1], a1);
            _mm512_store_pd(dst[2], a2);
        }
        start = end;
    }
}

/// [`rk4_lanes`] on [`DenseLanes`]' stage matrices with AVX-512
/// intrinsics, the state and the stages in registers: the same operations
/// in the same order as the portable form ([`DenseLanes::eval`]'s fused
/// rows, the combinations multiplied and added apart; `k1 + 2 k2 + 2 k3 +
/// k4` summed as it goes, which is the same sum since doubling is exact),
/// so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn dense_rk4_avx512<const N: usize>(st: &DenseStages<N>, h: f64, y: &mut [Lanes; N]) {
    use std::arch::x86_64::*;
    // SAFETY (every load and store): `Lanes` is 8 doubles.
    let ld = |p: &Lanes| unsafe { _mm512_loadu_pd(p.as_ptr()) };
    let eval = |k: usize, x: &[__m512d; N]| -> [__m512d; N] {
        let (m, c) = (&st.m[k], &st.c[k]);
        std::array::from_fn(|r| {
            let mut acc = ld(&c[r]);
            for j in 0..N {
                acc = _mm512_fmadd_pd(ld(&m[r][j]), x[j], acc);
            }
            acc
        })
    };
    let y0: [__m512d; N] = std::array::from_fn(|r| ld(&y[r]));
    let (half, full, sixth, two) =
        (_mm512_set1_pd(0.5 * h), _mm512_set1_pd(h), _mm512_set1_pd(h / 6.0), _mm512_set1_pd(2.0));
    let axpy = |a: __m512d, d: &[__m512d; N]| -> [__m512d; N] {
        std::array::from_fn(|r| _mm512_add_pd(y0[r], _mm512_mul_pd(a, d[r])))
    };
    let k1 = eval(0, &y0);
    let mut sum = k1;
    let k2 = eval(1, &axpy(half, &k1));
    for r in 0..N {
        sum[r] = _mm512_add_pd(sum[r], _mm512_mul_pd(two, k2[r]));
    }
    let k3 = eval(1, &axpy(half, &k2));
    for r in 0..N {
        sum[r] = _mm512_add_pd(sum[r], _mm512_mul_pd(two, k3[r]));
    }
    let k4 = eval(2, &axpy(full, &k3));
    for r in 0..N {
        sum[r] = _mm512_add_pd(sum[r], k4[r]);
        unsafe { _mm512_storeu_pd(y[r].as_mut_ptr(), _mm512_add_pd(y0[r], _mm512_mul_pd(sixth, sum[r]))) };
    }
}

/// [`dense_rk4_avx512`] with AVX2 intrinsics, on each half of the block
/// (four lanes, one register) in turn: sixteen registers hold a stage's
/// rows and little else, so the state, the stage input and the running
/// sum go through the stack where the compiler chooses. The same
/// operations in the same order as the portable form, so the same bits
/// (the portable form compiled for AVX2 had run at 0.55 of this on a
/// Zen 1 core).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dense_rk4_avx2<const N: usize>(st: &DenseStages<N>, h: f64, y: &mut [Lanes; N]) {
    use std::arch::x86_64::*;
    let (half, full, sixth, two) =
        (_mm256_set1_pd(0.5 * h), _mm256_set1_pd(h), _mm256_set1_pd(h / 6.0), _mm256_set1_pd(2.0));
    for o in [0, 4] {
        // SAFETY (every load and store): `o + 4 <= 8` doubles of a `Lanes`.
        let ld = |p: &Lanes| unsafe { _mm256_loadu_pd(p.as_ptr().add(o)) };
        let eval = |k: usize, x: &[__m256d; N]| -> [__m256d; N] {
            // Stage 1's matrix is read again for `k3` (kept from `k2`, its
            // entries had been spilled).
            let st = reread(st);
            let (m, c) = (&st.m[k], &st.c[k]);
            let mut acc: [__m256d; N] = std::array::from_fn(|r| ld(&c[r]));
            for j in 0..N {
                for r in 0..N {
                    acc[r] = _mm256_fmadd_pd(ld(&m[r][j]), x[j], acc[r]);
                }
            }
            acc
        };
        let y0: [__m256d; N] = std::array::from_fn(|r| ld(&y[r]));
        let axpy = |a: __m256d, d: &[__m256d; N]| -> [__m256d; N] {
            std::array::from_fn(|r| _mm256_add_pd(y0[r], _mm256_mul_pd(a, d[r])))
        };
        let k1 = eval(0, &y0);
        let mut sum = k1;
        let k2 = eval(1, &axpy(half, &k1));
        for r in 0..N {
            sum[r] = _mm256_add_pd(sum[r], _mm256_mul_pd(two, k2[r]));
        }
        let k3 = eval(1, &axpy(half, &k2));
        for r in 0..N {
            sum[r] = _mm256_add_pd(sum[r], _mm256_mul_pd(two, k3[r]));
        }
        let k4 = eval(2, &axpy(full, &k3));
        for r in 0..N {
            sum[r] = _mm256_add_pd(sum[r], k4[r]);
            let next = _mm256_add_pd(y0[r], _mm256_mul_pd(sixth, sum[r]));
            // SAFETY: as `ld`.
            unsafe { _mm256_storeu_pd(y[r].as_mut_ptr().add(o), next) };
        }
    }
}

/// [`stage_values`] with AVX2 intrinsics, each lane vector as two halves:
/// the same fused operations in the same order, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn stage_values_avx2<const N: usize, const CARRY: bool>(
    slots: Slots,
    [s0, s1, s2]: StageSig,
    st: &mut DenseStages<N>,
) {
    use std::arch::x86_64::*;
    let (mslots, msig, mcoef, nsig) = slots;
    assert!(s0.len() >= nsig && s1.len() >= nsig && s2.len() >= nsig);
    let mut start = 0;
    for &(first, stride, end) in mslots {
        let z = _mm256_setzero_pd();
        let mut a = [[z; 2]; 3];
        for (s, L64(c)) in slot_terms(msig, mcoef, start, end) {
            // SAFETY: `c` is 8 doubles on a 64-byte line; `s` is below the
            // signal count, which each stage's signals hold (see
            // `slot_terms`, and the assert above).
            let (c, sv) = unsafe {
                (
                    [_mm256_load_pd(c.as_ptr()), _mm256_load_pd(c.as_ptr().add(4))],
                    [*s0.get_unchecked(s), *s1.get_unchecked(s), *s2.get_unchecked(s)],
                )
            };
            for (k, (acc, sv)) in a.iter_mut().zip(sv).enumerate() {
                if CARRY && k == 0 {
                    continue;
                }
                let b = _mm256_set1_pd(sv);
                acc[0] = _mm256_fmadd_pd(b, c[0], acc[0]);
                acc[1] = _mm256_fmadd_pd(b, c[1], acc[1]);
            }
        }
        // SAFETY: every moving slot's place is inside the entries
        // (`DenseLanes::new`).
        let dst = unsafe { st.places((first, stride)) };
        if CARRY {
            // SAFETY: 8 doubles on a 64-byte line.
            a[0] = unsafe { [_mm256_load_pd(dst[2]), _mm256_load_pd(dst[2].add(4))] };
        }
        for (d, acc) in dst.into_iter().zip(a) {
            // SAFETY: each destination is 8 doubles on a 64-byte line.
            unsafe {
                _mm256_store_pd(d, acc[0]);
                _mm256_store_pd(d.add(4), acc[1]);
            }
        }
        start = end;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every slot's place, read through [`DenseStages::places`], is the
    /// entry [`slot_places`] names: the moving slots' stage values land
    /// where the step reads the matrices.
    fn places_match<const N: usize>() {
        let mut st = Box::new(DenseStages::<N> { m: [[[[0.0; LANES]; N]; N]; 3], c: [[[0.0; LANES]; N]; 3] });
        assert_eq!(std::mem::size_of::<DenseStages<N>>(), DenseStages::<N>::ENTRIES * std::mem::size_of::<Lanes>());
        for row in 0..N {
            for col in 0..=N {
                let place = DenseStages::<N>::place_of(row, col);
                assert!(place.1 > 0 && place.0 + 2 * place.1 < DenseStages::<N>::ENTRIES);
                // SAFETY: inside the entries (asserted above).
                let ptrs = unsafe { st.places(place) };
                for (k, (p, e)) in ptrs.into_iter().zip(slot_places(&mut st, row, col)).enumerate() {
                    assert_eq!(p, e.as_mut_ptr(), "N {N}, row {row}, column {col}, stage {k}");
                }
            }
        }
    }

    #[test]
    fn moving_slots_places_are_their_stage_entries() {
        places_match::<1>();
        places_match::<4>();
        places_match::<8>();
    }
}
