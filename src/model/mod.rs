//! The physics: a thermal network (NETWORKS.md) compiled once
//! ([`network`]), and each variant's system of it, affine in the node
//! temperatures (kelvin) where the oil's properties are constant:
//!
//! ```text
//!     dT/dt = sum_g phi_g(T) sum_s sig_s(t) (A_gs T + b_gs)
//! ```
//!
//! with the schedule's signals `sig_s(t)` ([`schedule`]), the oil law's
//! group factors `phi_g` ([`oil`]; only group 0, factor 1, where the law is
//! off) and the coefficients `A_gs`, `b_gs` that hold every parameter of
//! the variant. The network files (the built-in EHA and conventional pump
//! among them, `models/`) are the only place the equations are written; the
//! integrators, the steady-state solve and every backend consume [`Affine`]
//! and know no physics.

pub mod fluids;
pub mod network;
pub mod oil;
pub mod params;
pub mod schedule;

pub use network::{Entry, Network, Structure, MAX_NODES};

use crate::model::network::poly::PPoly;
use crate::model::oil::{OilTerms, Viscosity};
use crate::model::params::{to_kelvin, Bound, Default, ParamViolation, Params, VISCOSITY_KEYS, WALTHER_FLOOR};
use crate::model::schedule::Schedule;
use std::ops::{Index, IndexMut};
use std::sync::Arc;

/// A network as a case runs it: the oil law on (every `r()` follows the
/// Walther law) or off (every `r()` is 1, the affine equations).
#[derive(Clone, Debug)]
pub struct Model {
    pub net: Arc<Network>,
    pub law: bool,
}

impl Model {
    pub fn new(net: Arc<Network>, law: bool) -> Model {
        Model { net, law }
    }

    /// The layout of its equations.
    pub fn structure(&self) -> &Arc<Structure> {
        if self.law {
            &self.net.general
        } else {
            &self.net.affine
        }
    }

    /// The network's name.
    pub fn name(&self) -> &str {
        &self.net.name
    }

    /// The node ids, in file order: they name every output column.
    pub fn nodes(&self) -> Vec<&str> {
        self.net.nodes.iter().map(|n| n.id.as_str()).collect()
    }

    pub fn node_count(&self) -> usize {
        self.net.nodes.len()
    }

    /// The index of node id `id`.
    pub fn node_index(&self, id: &str) -> Option<usize> {
        self.net.node_index(id)
    }

    /// The initial temperature `T_0` of a variant (K).
    pub fn t0_k(&self, p: &Params) -> f64 {
        to_kelvin(p.values[self.net.t0])
    }

    /// Every primitive of the coefficients for parameters `p`.
    fn prim_values(&self, p: &Params) -> Vec<f64> {
        let mut v = p.expression_values();
        self.net.prims.extend_values(&mut v);
        v
    }

    /// The system of a variant with parameters `p` (already checked).
    pub fn system(&self, p: &Params) -> Affine {
        let v = self.prim_values(p);
        let mut aff = self.affine(&v, true);
        let st = self.structure();
        aff.oil = self.law.then(|| {
            let law = Viscosity::of(p).expect("the law's points are checked");
            let exponents = st.groups.iter().map(|g| g.iter().map(|(_, e)| e.eval(&v)).collect()).collect();
            let runaway_coef = st.runaway.iter().map(|f| f.coef.iter().map(|c| c.eval(&v)).collect()).collect();
            Box::new(OilTerms { law, exponents, runaway_coef, t0_k: self.t0_k(p) })
        });
        aff
    }

    /// [`Model::system`] with only what a stability test reads: the
    /// coefficients of the node temperatures, each the same value as in
    /// the whole system; the constant terms are 0. With the oil law, the
    /// whole system (its Jacobian depends on the law's terms).
    pub fn matrix_system(&self, p: &Params) -> Affine {
        if self.law {
            return self.system(p);
        }
        self.affine(&self.prim_values(p), false)
    }

    /// The system's capacities and coefficients at primitive values `v`,
    /// without the oil law's terms: every coefficient, or (`constants`
    /// false) those of the node temperatures only, the others 0.
    fn affine(&self, v: &[f64], constants: bool) -> Affine {
        let st = self.structure();
        let capacity: Vec<f64> = self.net.capacity.iter().map(|c| c.eval(v)).collect();
        let mut coef = vec![0.0; st.entries.len()];
        (if constants { &st.coef_set } else { &st.matrix_set }).eval_into(v, &mut coef);
        for (c, e) in coef.iter_mut().zip(&st.entries) {
            if constants || (e.col as usize) < st.n {
                *c /= capacity[e.row as usize];
            }
        }
        Affine { structure: st.clone(), n: st.n, coef, capacity, oil: None }
    }

    /// Recompute the parameters whose default is an expression of others
    /// and that neither the case nor a draw sets (`fixed[i]`), in order.
    pub fn resolve(&self, p: &mut Params, fixed: &[bool]) {
        for &i in &self.net.followers {
            if fixed[i] {
                continue;
            }
            if let Default::Expr { poly, .. } = &self.net.table.decls[i].default {
                let v = self.prim_values(p);
                p.values[i] = self.net.table.decls[i].from_expression(poly.eval(&v));
            }
        }
    }

    /// Every rule a variant's parameters must meet, the first broken: each
    /// parameter's range, the oil law's, positive volumes and capacities,
    /// non-negative rates at every knot of `schedule`, the mass balance of
    /// every oil node, and temperature channels above absolute zero.
    pub fn validate(&self, p: &Params, schedule: &Schedule) -> Result<(), ParamViolation> {
        self.checker(schedule).validate(p)
    }

    /// The checks of [`Model::validate`] for many parameter sets on one
    /// schedule (its knots' signals computed once).
    pub fn checker<'a>(&'a self, schedule: &'a Schedule) -> Checker<'a> {
        let knots: Vec<Vec<f64>> =
            (0..schedule.time_s.len()).map(|i| schedule.signals_on(i, schedule.time_s[i])).collect();
        let nsig = knots.first().map_or(0, |k| k.len());
        let by_signal = (0..nsig).map(|k| knots.iter().map(|s| s[k]).collect()).collect();
        Checker { model: self, schedule, by_signal, live: None }
    }
}

/// [`Model::validate`] on one schedule, its knots' signals computed once.
pub struct Checker<'a> {
    model: &'a Model,
    schedule: &'a Schedule,
    /// Each signal's value at every knot of the schedule.
    by_signal: Vec<Vec<f64>>,
    /// For a sweep's draws ([`Checker::for_draws`]): the rules that a draw
    /// can change; `None`: every rule.
    live: Option<Live>,
}

/// Per kind of rule of [`Checker::validate`], in its order, whether a
/// draw can change its outcome: whether its values depend on a parameter
/// that a draw sets or that follows an expression (and is recomputed).
struct Live {
    ranges: Vec<bool>,
    positive: Vec<bool>,
    channels: Vec<bool>,
    rates: Vec<bool>,
    balance: Vec<bool>,
}

impl Checker<'_> {
    /// This checker for draws that set only the parameters `drawn` of
    /// `nominal` (the parameters that follow expressions recomputed, as
    /// [`Model::resolve`] does): where `nominal` meets every rule, a rule
    /// whose values depend on none of those parameters gives every draw
    /// the nominal's values, bit for bit, and so passes, and the checks
    /// skip it. Where `nominal` breaks a rule, every rule is checked.
    pub fn for_draws(mut self, nominal: &Params, drawn: &[usize]) -> Self {
        self.live = None;
        if self.validate(nominal).is_err() {
            return self;
        }
        let net = &self.model.net;
        let mut moves = vec![false; net.table.len()];
        for &i in drawn.iter().chain(&net.followers) {
            moves[i] = true;
        }
        let depends = |c: &PPoly| net.prims.params_of(c).iter().any(|&i| moves[i]);
        let ranges = net
            .table
            .decls
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let bound = |b: &Option<Bound>| matches!(b, Some(Bound::Expr { poly, .. }) if depends(poly));
                moves[i] || bound(&d.min) || bound(&d.max)
            })
            .collect();
        let positive = net.checks.positive.iter().map(|(_, c)| depends(c)).collect();
        let channels = net.channels.iter().map(|ch| depends(&ch.nominal_poly)).collect();
        let rates = net.checks.rates.iter().map(|rc| rc.terms.iter().any(|(_, c)| depends(c))).collect();
        let balance = net
            .checks
            .balance
            .iter()
            .map(|b| b.scale.iter().chain(b.residual.iter().map(|(_, c)| c)).any(depends))
            .collect();
        self.live = Some(Live { ranges, positive, channels, rates, balance });
        self
    }

    /// Whether rule `k` of a kind (`pick` of [`Live`]) is checked.
    fn checks(&self, pick: impl Fn(&Live) -> &[bool], k: usize) -> bool {
        self.live.as_ref().is_none_or(|l| pick(l)[k])
    }

    /// The first rule parameters `p` break, if any ([`Model::validate`]).
    /// Long: every rule a variant must meet, in the order of its message, each check beside its own wording.
    pub fn validate(&self, p: &Params) -> Result<(), ParamViolation> {
        let (m, schedule) = (self.model, self.schedule);
        let v = m.prim_values(p);
        m.validate_ranges(p, &v, |i| self.checks(|l| &l.ranges, i))?;
        m.validate_law(p)?;
        let bad = |key: &str, value: f64, allowed: String| Err(ParamViolation::new(key, value, allowed));
        for (k, (key, c)) in m.net.checks.positive.iter().enumerate() {
            if !self.checks(|l| &l.positive, k) {
                continue;
            }
            let x = c.eval(&v);
            if !(x > 0.0 && x.is_finite()) {
                return bad(key, x, "> 0".into());
            }
        }
        for (k, ch) in m.net.channels.iter().enumerate() {
            if !ch.temperature || !self.checks(|l| &l.channels, k) {
                continue;
            }
            let nom = ch.nominal_poly.eval(&v);
            for (i, &t) in schedule.time_s.iter().enumerate() {
                let x = match ch.column {
                    Some(c) => match schedule.basis.columns[c].kind {
                        schedule::ColumnKind::Frac => nom * schedule.values[c][i],
                        schedule::ColumnKind::Offset => nom + schedule.values[c][i],
                    },
                    None => nom,
                };
                if x.is_nan() || x <= 0.0 {
                    // Named after the parameter that is its nominal, where
                    // it is one (a draw of it breaks the rule), and the
                    // schedule entry.
                    let key = if m.net.table.index(&ch.nominal).is_some() {
                        ch.nominal.clone()
                    } else {
                        format!("channels.{}", ch.id)
                    };
                    let at = ch.column.map(|c| format!("schedule.{}[{i}]", schedule.basis.columns[c].name));
                    let value = p.get(&key).unwrap_or(params::to_celsius(x));
                    return Err(ParamViolation {
                        key,
                        value,
                        allowed: format!(
                            "compatible with the schedule: channel {} is {:.2} C at t = {t} s, below absolute zero",
                            ch.id,
                            params::to_celsius(x)
                        ),
                        at,
                    });
                }
            }
        }
        // Each rate at every knot at once: its terms in order, each added
        // to every knot's sum (the sums of a knot at a time, term by term,
        // as they were; a zero's sign aside, which no check sees).
        let mut rate = vec![0.0; schedule.time_s.len()];
        for (k, rc) in m.net.checks.rates.iter().enumerate() {
            if rate.is_empty() || !self.checks(|l| &l.rates, k) {
                continue;
            }
            rate.fill(0.0);
            for (sig, c) in &rc.terms {
                let c = c.eval(&v);
                for (q, &s) in rate.iter_mut().zip(&self.by_signal[*sig]) {
                    *q += c * s;
                }
            }
            // Every knot at once, with no exit a knot (the loop
            // vectorises); the first bad knot only where there is one.
            if rate.iter().fold(true, |ok, &q| ok & (0.0..f64::INFINITY).contains(&q)) {
                continue;
            }
            for (i, &q) in rate.iter().enumerate() {
                if q < 0.0 || !q.is_finite() {
                    return bad(
                        &rc.key,
                        q,
                        format!(
                            "a rate >= 0 with every r() at 1 (it is {q:.6e} m^3/s at t = {} s)",
                            schedule.time_s[i]
                        ),
                    );
                }
            }
        }
        for (k, b) in m.net.checks.balance.iter().enumerate() {
            if !self.checks(|l| &l.balance, k) {
                continue;
            }
            // The scale only where a residual is not exactly 0 (which no
            // scale, not even a NaN one, makes a breach).
            let mut scale = None;
            for (what, c) in &b.residual {
                let x = c.eval(&v);
                if x == 0.0 {
                    continue;
                }
                let scale = *scale.get_or_insert_with(|| b.scale.iter().map(|c| c.eval(&v).abs()).fold(0.0, f64::max));
                if x.abs() > 1e-12 * scale || !x.is_finite() {
                    return bad(
                        &format!("node.{}", b.node),
                        x,
                        format!(
                            "in mass balance: the rates into it minus the rates out of it leave {x:.6e} m^3/s in {what} (the largest rate there is {scale:.6e})"
                        ),
                    );
                }
            }
        }
        Ok(())
    }
}

impl Model {
    /// Each parameter's range (numbers in file units; expressions in the
    /// units of the expressions).
    fn validate_ranges(&self, p: &Params, v: &[f64], checked: impl Fn(usize) -> bool) -> Result<(), ParamViolation> {
        for (i, (d, &x)) in self.net.table.decls.iter().zip(&p.values).enumerate() {
            if !checked(i) {
                continue;
            }
            if x.is_nan() {
                if d.declared {
                    return Err(ParamViolation::new(d.name.clone(), x, "set: it has no value"));
                }
                continue;
            }
            if !x.is_finite() {
                return Err(ParamViolation::new(d.name.clone(), x, "a finite number"));
            }
            let xe = d.to_expression(x);
            let val = |b: &Bound| match b {
                Bound::Number(n) => d.to_expression(*n),
                Bound::Expr { poly, .. } => poly.eval(v),
            };
            let lo_ok = d.min.as_ref().is_none_or(|b| if d.min_exclusive { xe > val(b) } else { xe >= val(b) });
            let hi_ok = d.max.as_ref().is_none_or(|b| if d.max_exclusive { xe < val(b) } else { xe <= val(b) });
            if !(lo_ok && hi_ok) {
                return Err(ParamViolation::new(d.name.clone(), x, range_in_units(d, v)));
            }
        }
        Ok(())
    }

    /// The oil law's rules (MODEL.md, NETWORKS.md "Parameters").
    fn validate_law(&self, p: &Params) -> Result<(), ParamViolation> {
        if !p.has_oil_law() {
            return Ok(());
        }
        let missing = |key: &str, why: &str| ParamViolation::new(key, f64::NAN, format!("missing: {why}"));
        if let Some(k) = VISCOSITY_KEYS.iter().find(|k| !p.is_set(k)) {
            let given: Vec<&str> = VISCOSITY_KEYS.iter().copied().filter(|k| p.is_set(k)).collect();
            return Err(missing(
                k,
                &format!(
                    "the viscosity law needs all four points T_nu1, nu_1, T_nu2, nu_2 ({} given); a fluid preset fills them",
                    given.join(", ")
                ),
            ));
        }
        for k in ["T_ref", "f_visc"] {
            if !p.is_set(k) {
                return Err(missing(k, "the viscosity law needs T_ref and f_visc (the tool has no default for them)"));
            }
        }
        let v = |k: &str| p.value(k);
        for k in ["nu_1", "nu_2"] {
            if v(k).is_nan() || v(k) <= WALTHER_FLOOR {
                return Err(ParamViolation::new(
                    k,
                    v(k),
                    format!("above {WALTHER_FLOOR} mm^2/s (the Walther form needs log10(nu + 0.7) > 0)"),
                ));
            }
        }
        if !(0.0..=1.0).contains(&v("f_visc")) {
            return Err(ParamViolation::new("f_visc", v("f_visc"), "in [0, 1]"));
        }
        if p.is_set("n_film") && v("n_film") < 0.0 {
            return Err(ParamViolation::new("n_film", v("n_film"), ">= 0"));
        }
        for k in ["T_ref", "T_nu1", "T_nu2"] {
            if v(k).is_nan() || v(k) <= -params::KELVIN_OFFSET {
                return Err(ParamViolation::new(k, v(k), "above absolute zero"));
            }
        }
        if v("T_nu2") == v("T_nu1") {
            return Err(ParamViolation::new(
                "T_nu2",
                v("T_nu2"),
                format!("a temperature other than T_nu1 = {} C", v("T_nu1")),
            ));
        }
        let (cold, hot, key) =
            if v("T_nu1") < v("T_nu2") { (v("nu_1"), v("nu_2"), "nu_2") } else { (v("nu_2"), v("nu_1"), "nu_1") };
        if hot >= cold {
            return Err(ParamViolation::new(
                key,
                hot,
                format!("below the viscosity at the colder point ({cold} mm^2/s): oil thins as it heats"),
            ));
        }
        Ok(())
    }
}

/// A range in words with its expression bounds' values.
fn range_in_units(d: &params::ParamDecl, v: &[f64]) -> String {
    let show = |b: &Bound| match b {
        Bound::Number(n) => format!("{n}"),
        Bound::Expr { text, poly } => format!("{text} = {}", d.from_expression(poly.eval(v))),
    };
    let unit = if d.unit == "1" || d.unit.is_empty() { String::new() } else { format!(" {}", d.unit) };
    let s = match (&d.min, &d.max) {
        (Some(lo), Some(hi)) => format!(
            "in {}{}, {}{}",
            if d.min_exclusive { "(" } else { "[" },
            show(lo),
            show(hi),
            if d.max_exclusive { ")" } else { "]" }
        ),
        (Some(lo), None) => format!("{} {}", if d.min_exclusive { ">" } else { ">=" }, show(lo)),
        (None, Some(hi)) => format!("{} {}", if d.max_exclusive { "<" } else { "<=" }, show(hi)),
        (None, None) => "a finite number".to_string(),
    };
    format!("{s}{unit}")
}

/// A dense effective system at one time: row `k` holds the coefficients of
/// `T_0 .. T_{n-1}` in `dT_k/dt` and then the constant term (column `n`).
#[derive(Clone, Debug, PartialEq)]
pub struct Matrix {
    n: usize,
    data: Vec<f64>,
}

impl Matrix {
    pub fn zeros(n: usize) -> Matrix {
        Matrix { n, data: vec![0.0; n * (n + 1)] }
    }

    /// Node count (rows).
    pub fn n(&self) -> usize {
        self.n
    }

    /// The column of the constant term.
    pub fn konst(&self) -> usize {
        self.n
    }
}

impl Index<usize> for Matrix {
    type Output = [f64];
    fn index(&self, k: usize) -> &[f64] {
        &self.data[k * (self.n + 1)..(k + 1) * (self.n + 1)]
    }
}

impl IndexMut<usize> for Matrix {
    fn index_mut(&mut self, k: usize) -> &mut [f64] {
        &mut self.data[k * (self.n + 1)..(k + 1) * (self.n + 1)]
    }
}

/// `a[.., ..n] t + a[.., n]` into `out`.
pub fn apply_into(a: &Matrix, t: &[f64], out: &mut [f64]) {
    let n = a.n;
    for k in 0..n {
        let row = &a[k];
        let mut acc = row[n];
        for j in 0..n {
            acc += row[j] * t[j];
        }
        out[k] = acc;
    }
}

/// `a[.., ..n] t + a[.., n]`.
pub fn apply(a: &Matrix, t: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.n];
    apply_into(a, t, &mut out);
    out
}

/// One variant's system: a value per coefficient slot of its structure
/// (already divided by the row's capacity: 1/s for a temperature's
/// coefficient, K/s for a constant term), the capacities, and the oil
/// law's terms where it is on.
#[derive(Clone, Debug, PartialEq)]
pub struct Affine {
    pub structure: Arc<Structure>,
    /// Node count.
    pub n: usize,
    pub coef: Vec<f64>,
    /// Heat capacity of each node (J/K).
    pub capacity: Vec<f64>,
    pub oil: Option<Box<OilTerms>>,
}

impl Affine {
    /// Number of schedule signals.
    pub fn nsig(&self) -> usize {
        self.structure.basis.len()
    }

    /// Group `g`'s effective matrix at signals `s`: each slot's `sum_s
    /// sig_s c_s` in signal order (skipping zero signals).
    pub fn eval_group(&self, g: usize, s: &[f64]) -> Matrix {
        let mut out = Matrix::zeros(self.n);
        self.eval_group_into(g, s, &mut out);
        out
    }

    /// [`Affine::eval_group`] into `out` (of this system's size).
    pub fn eval_group_into(&self, g: usize, s: &[f64], out: &mut Matrix) {
        out.data.fill(0.0);
        let width = out.n + 1;
        let r = self.structure.group_entries(g);
        // Entry by entry into the flat rows (one index computation each:
        // this runs for every probe matrix of every draw in a plan).
        for (e, &c) in self.structure.entries[r.clone()].iter().zip(&self.coef[r]) {
            let sv = s[e.signal as usize];
            if sv != 0.0 {
                out.data[e.row as usize * width + e.col as usize] += sv * c;
            }
        }
    }

    /// The effective matrix at signals `s` (the constant-property part, group 0).
    pub fn eval(&self, s: &[f64]) -> Matrix {
        self.eval_group(0, s)
    }

    /// Overwrite the constant column of `out` with its value at signals
    /// `s`, summed as [`Affine::eval`] sums it (where only the constant
    /// term moves, as on a stretch with a constant Jacobian).
    pub fn eval_constant_column(&self, s: &[f64], out: &mut Matrix) {
        let n = self.n;
        for k in 0..n {
            out[k][n] = 0.0;
        }
        for i in self.structure.group_entries(0) {
            let e = self.structure.entries[i];
            let sv = s[e.signal as usize];
            if e.col as usize == n && sv != 0.0 {
                out[e.row as usize][n] += sv * self.coef[i];
            }
        }
    }

    /// `dy += f * (group g's dy)` at signals `s` and state `t`, slot by
    /// slot in the structure's order: per row, the constant term's value
    /// (`0 + sum sig c` in signal order) plus each column's value times its
    /// temperature (columns increasing). The one order of the affine
    /// right-hand side: the CPU kernel's lanes sum the same way.
    fn add_group(&self, g: usize, f: f64, s: &[f64], t: &[f64], dy: &mut [f64]) {
        let st = &*self.structure;
        let r = st.group_entries(g);
        let mut i = r.start;
        while i < r.end {
            let row = st.entries[i].row;
            let mut acc = 0.0;
            while i < r.end && st.entries[i].row == row {
                let col = st.entries[i].col;
                let mut v = 0.0;
                while i < r.end && st.entries[i].row == row && st.entries[i].col == col {
                    v += s[st.entries[i].signal as usize] * self.coef[i];
                    i += 1;
                }
                acc += if col as usize == self.n { v } else { v * t[col as usize] };
            }
            let k = row as usize;
            if g == 0 {
                dy[k] = acc;
            } else {
                dy[k] += f * acc;
            }
        }
    }

    /// `dT/dt` at state `t` (kelvin) and signals `s`, into `dy`.
    pub fn rhs_into(&self, s: &[f64], t: &[f64], dy: &mut [f64]) {
        dy[..self.n].iter_mut().for_each(|x| *x = 0.0);
        self.add_group(0, 1.0, s, t, dy);
        if let Some(oil) = &self.oil {
            let f = oil.factors(&self.structure, t);
            for (g, &fg) in f.iter().enumerate().skip(1) {
                self.add_group(g, fg, s, t, dy);
            }
        }
    }

    /// `dT/dt` at state `t` (kelvin) and signals `s`.
    pub fn rhs(&self, s: &[f64], t: &[f64]) -> Vec<f64> {
        let mut dy = vec![0.0; self.n];
        self.rhs_into(s, t, &mut dy);
        dy
    }

    /// The Jacobian `d(dT/dt)/dT` at state `t` and signals `s` (its
    /// constant column zero where the oil follows a law): the effective
    /// matrix itself where the oil is constant; else the frozen-factor
    /// matrix plus, for each group, the derivative of its factor times its
    /// part, in its nodes' columns.
    pub fn jacobian(&self, s: &[f64], t: &[f64]) -> Matrix {
        if self.oil.is_none() {
            return self.eval(s);
        }
        self.jacobian_with(&self.group_matrices(s), t)
    }

    /// Every group's matrix at signals `s` ([`Affine::eval_group`]): the
    /// part of [`Affine::jacobian`] that does not depend on the state, for
    /// the Jacobians at several states at one probe point.
    pub fn group_matrices(&self, s: &[f64]) -> Vec<Matrix> {
        (0..self.structure.groups.len()).map(|g| self.eval_group(g, s)).collect()
    }

    /// [`Affine::jacobian`] at state `t` from the group matrices at its
    /// signals ([`Affine::group_matrices`]), with the same operations in the
    /// same order (so the same bits); the oil must follow a law.
    pub fn jacobian_with(&self, groups: &[Matrix], t: &[f64]) -> Matrix {
        let oil = self.oil.as_ref().expect("a system whose oil follows a law");
        let st = &*self.structure;
        let n = self.n;
        let mut m = groups[0].clone();
        let f = oil.factors(st, t);
        // d ln r / dT at each ratio's node, once for all the groups (and
        // once for nodes at the same temperature).
        let mut last = None;
        let dln: Vec<f64> =
            st.rnodes.iter().map(|&node| oil::memo(&mut last, t[node], |x| oil.law.dln_ratio(x))).collect();
        let mut dg = vec![0.0; n];
        for (g, &fg) in f.iter().enumerate().skip(1) {
            let mg = &groups[g];
            apply_into(mg, t, &mut dg);
            // Entry by entry, rows in order: `m[k][j] += fg mg[k][j]`.
            for (x, &y) in m.data.iter_mut().zip(&mg.data) {
                *x += fg * y;
            }
            for (&(slot, _), &e) in st.groups[g].iter().zip(&oil.exponents[g]) {
                let node = st.rnodes[slot];
                let dfactor = fg * e * dln[slot];
                for k in 0..n {
                    m[k][node] += dfactor * dg[k];
                }
            }
        }
        for k in 0..n {
            m[k][n] = 0.0;
        }
        m
    }

    /// Whether the system is affine in the temperatures (constant oil).
    pub fn is_affine(&self) -> bool {
        self.oil.is_none()
    }

    /// The flow that has run away at state `t` and signals `s`, if any.
    pub fn runaway(&self, s: &[f64], t: &[f64]) -> Option<usize> {
        self.oil.as_ref().and_then(|o| o.runaway(&self.structure, s, t))
    }

    /// The label (`pump_outlet -> cylinder`) of runaway flow `i`.
    pub fn runaway_label(&self, i: usize) -> &str {
        &self.structure.runaway[i].label
    }

    /// Whether stretch `seg` of `schedule` has a constant Jacobian and a
    /// constant term affine in time, so that one RK4 step there is an
    /// affine map of the state (the step maps of the fast kernels): every
    /// signal a temperature's coefficient uses is constant on the segment,
    /// and every signal of a constant term is affine in time.
    pub fn step_map_on(&self, schedule: &Schedule, seg: usize) -> bool {
        step_map_on(&self.structure, schedule, seg)
    }
}

/// [`Affine::step_map_on`] for a structure (false where the oil follows a
/// law: its Jacobian moves with the state).
pub fn step_map_on(st: &Structure, schedule: &Schedule, seg: usize) -> bool {
    if st.groups.len() > 1 {
        return false;
    }
    let constant = schedule.signal_constant_on(seg);
    let affine = schedule.signal_affine_on(seg);
    st.entries
        .iter()
        .all(|e| if e.col as usize == st.n { affine[e.signal as usize] } else { constant[e.signal as usize] })
}
