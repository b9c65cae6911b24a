//! The physics: MODEL.md's node equations, assembled once per variant into an
//! affine system in the node temperatures (kelvin),
//!
//! ```text
//!     dT/dt = sum_s  sig_s(t) * (A_s T + b_s)
//! ```
//!
//! where `sig_s(t)` are the [`NSIG`] schedule signals of
//! [`crate::model::schedule`] (1, w, w*p, T_a offset, phi*w, phi*w*p, dp/dt) and
//! `A_s`, `b_s` hold every parameter of the variant. This module is the only
//! place in the project where the equations are written; the CPU integrators,
//! the steady-state solve and the GPU shader all consume [`Affine`] and know
//! no physics.

pub mod fluids;
pub mod oil;
pub mod params;
pub mod schedule;

use crate::model::oil::{OilGroup, OilTerms, Scale, Viscosity};
use crate::model::params::{to_kelvin, Params};
use crate::model::schedule::{sig, Channels, Signals, NSIG};

/// Node ids of the eight-node EHA model, in MODEL.md order.
pub const EHA_NODES: [&str; 8] = [
    "pump_inlet",
    "pump_outlet",
    "pump_leakage",
    "pump_shell",
    "accumulator",
    "accumulator_shell",
    "cylinder",
    "cylinder_shell",
];

/// Node ids of the four-node conventional pump (seed Eq. 13).
pub const CONVENTIONAL_NODES: [&str; 4] = ["inlet", "outlet", "leakage", "shell"];

/// Largest node count of any model: the size of every per-node array in
/// the project (Rust, the GPU structs and the shader's prelude). It is
/// computed from the node lists, so a model with more nodes raises it.
pub const MAX_NODES: usize = max(EHA_NODES.len(), CONVENTIONAL_NODES.len());
/// Columns of a coefficient row: one per node, then the constant term.
pub const COLS: usize = MAX_NODES + 1;

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

/// Which model a system describes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The eight-node EHA (seed Eqs. 3-10 as corrected in MODEL.md).
    Eha,
    /// The four-node pump with a large tank (seed Eq. 13).
    Conventional,
}

impl ModelKind {
    /// Every model, in the order of [`ModelKind::NAMES`].
    pub const ALL: [ModelKind; 2] = [ModelKind::Eha, ModelKind::Conventional];
    /// The names of `model = "..."` in case and sweep files.
    pub const NAMES: [&'static str; 2] = ["eha", "conventional"];

    /// The model named `s` in a case file.
    pub fn parse(s: &str) -> Option<ModelKind> {
        ModelKind::NAMES.iter().position(|&n| n == s).map(|i| ModelKind::ALL[i])
    }

    /// Its name in case files and manifests.
    pub fn name(self) -> &'static str {
        ModelKind::NAMES[self as usize]
    }

    /// The index of node id `node`.
    pub fn node_index(self, node: &str) -> Option<usize> {
        self.nodes().iter().position(|&n| n == node)
    }

    /// The pump outlet node (the hottest oil of both models).
    pub fn outlet(self) -> usize {
        match self {
            ModelKind::Eha => eha::OUTLET,
            ModelKind::Conventional => conv::OUTLET,
        }
    }

    /// The node ids of the model.
    pub fn nodes(self) -> &'static [&'static str] {
        match self {
            ModelKind::Eha => &EHA_NODES,
            ModelKind::Conventional => &CONVENTIONAL_NODES,
        }
    }

    /// Number of nodes.
    pub fn node_count(self) -> usize {
        self.nodes().len()
    }
}

/// EHA node indices.
pub mod eha {
    pub const INLET: usize = 0;
    pub const OUTLET: usize = 1;
    pub const LEAKAGE: usize = 2;
    pub const PUMP_SHELL: usize = 3;
    pub const ACC: usize = 4;
    pub const ACC_SHELL: usize = 5;
    pub const CYL: usize = 6;
    pub const CYL_SHELL: usize = 7;
}

/// Conventional-pump node indices.
pub mod conv {
    pub const INLET: usize = 0;
    pub const OUTLET: usize = 1;
    pub const LEAKAGE: usize = 2;
    pub const SHELL: usize = 3;
}

/// One variant's affine system.
///
/// `coef[s][k][j]` for `j < n` is the coefficient (1/s) of `T_j` in
/// `dT_k/dt` that multiplies signal `s`; `coef[s][k][MAX_NODES]` is the
/// constant term (K/s). Rows and columns at or beyond `n` are zero.
#[derive(Clone, Debug, PartialEq)]
pub struct Affine {
    pub kind: ModelKind,
    pub n: usize,
    pub coef: [[[f64; COLS]; MAX_NODES]; NSIG],
    /// Heat capacity of each node (J/K).
    pub capacity: [f64; MAX_NODES],
    /// The terms that follow the oil's viscosity, where the case names a
    /// viscosity law ([`crate::model::oil`]); `coef` is then the part at
    /// constant properties.
    pub oil: Option<Box<OilTerms>>,
}

/// An effective system `dT/dt = a[.., ..n] T + a[.., MAX_NODES]` at one time.
pub type Matrix = [[f64; COLS]; MAX_NODES];

/// The flows of MODEL.md at the nominal operating point (m^3/s).
#[derive(Clone, Copy, Debug)]
pub struct Flows {
    /// Geometric flow `Q = D*omega`.
    pub q: f64,
    /// External leakage `Q_el = leak_split*Q*(1 - eta_v)`.
    pub q_el: f64,
    /// Internal leakage `Q_il = (1 - leak_split)*Q*(1 - eta_v)`.
    pub q_il: f64,
    /// Delivered flow `Q_d = eta_v*Q`.
    pub q_d: f64,
}

impl Flows {
    /// Seed Eqs. 11-12, with the split as a parameter.
    pub fn of(p: &Params) -> Flows {
        let q = p.D * p.omega;
        let leak = q * (1.0 - p.eta_v);
        Flows { q, q_el: p.leak_split * leak, q_il: (1.0 - p.leak_split) * leak, q_d: p.eta_v * q }
    }
}

/// A volume flow of the model at the nominal operating point, scaled by
/// `w(t)` in time: from node `from` into node `to` (m^3/s); `None` is the
/// outside (the conventional pump's tank and the circuit beyond it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Flow {
    pub from: Option<usize>,
    pub to: Option<usize>,
    pub q: f64,
    /// The group of terms it belongs to (0: constant; see [`oil`]): the
    /// flows of a group balance on their own, whatever its factor.
    pub group: usize,
}

type Coefs = [[[f64; COLS]; MAX_NODES]; NSIG];

/// Accumulates the node equations in watts, then divides by the capacities;
/// records every flow it is given, so that mass balance can be checked on
/// the very list the equations were built from.
struct Assembler<'a> {
    p: &'a Params,
    n: usize,
    /// Whether the oil follows a viscosity law (else every term is in
    /// group 0, in the order of the constant-property model).
    law: bool,
    /// The terms of each group (0: constant properties), in watts.
    w: Vec<Coefs>,
    /// Each group's node and scale, from group 1.
    groups: Vec<(usize, Scale)>,
    /// The group terms are written to.
    g: usize,
    /// Heat capacity of each node (J/K).
    capacity: [f64; MAX_NODES],
    flows: Vec<Flow>,
}

/// The nodes of a pump, in the model that holds it.
struct PumpNodes {
    inlet: usize,
    outlet: usize,
    leakage: usize,
    shell: usize,
}

impl Assembler<'_> {
    fn new(p: &Params, n: usize) -> Assembler<'_> {
        Assembler {
            p,
            n,
            law: p.has_oil_law(),
            w: vec![[[[0.0; COLS]; MAX_NODES]; NSIG]],
            groups: Vec::new(),
            g: 0,
            capacity: [0.0; MAX_NODES],
            flows: Vec::new(),
        }
    }

    /// Write the next terms to the group scaled by `scale` of node
    /// `node`'s ratio (group 0 where the oil is constant). A film group is
    /// kept where `n_film` is 0 (its factor is then 1), so that every
    /// variant of a sweep has the same groups.
    fn scaled(&mut self, node: usize, scale: Scale) {
        if !self.law {
            self.g = 0;
            return;
        }
        self.g = match self.groups.iter().position(|&x| x == (node, scale)) {
            Some(i) => i + 1,
            None => {
                self.groups.push((node, scale));
                self.w.push([[[0.0; COLS]; MAX_NODES]; NSIG]);
                self.groups.len()
            }
        };
    }

    /// Write the next terms to group 0 (constant properties).
    fn constant(&mut self) {
        self.g = 0;
    }

    /// The delivered flow `Q_d = Q - r(T_p) (Q_el + Q_il)` from `j` into
    /// `k`: one flow where the oil is constant, else the geometric flow and
    /// the leakage's share, scaled by the outlet's ratio.
    fn delivered(&mut self, f: &Flows, outlet: usize, j: usize, k: usize, dp_wp: f64, dp_w: f64) {
        if !self.law {
            return self.flow(j, k, f.q_d, dp_wp, dp_w);
        }
        self.flow(j, k, f.q, dp_wp, dp_w);
        self.scaled(outlet, Scale::Leakage);
        self.flow(j, k, -(f.q_el + f.q_il), dp_wp, dp_w);
        self.constant();
    }

    /// The share `1 - f_visc` of a mechanical-loss term in group 0 and the
    /// share `f_visc` scaled by `1/r(T_l)` (one term where the oil is
    /// constant).
    fn loss(&mut self, leakage: usize, k: usize, qx: f64) {
        if !self.law {
            return self.q_dp(k, qx, sig::WP, sig::W);
        }
        let fv = self.p.f_visc;
        self.q_dp(k, qx * (1.0 - fv), sig::WP, sig::W);
        self.scaled(leakage, Scale::Viscous);
        self.q_dp(k, qx * fv, sig::WP, sig::W);
        self.constant();
    }

    /// Conduction through an oil-side film, scaled by `r(T_oil)^n_film`.
    fn film(&mut self, oil: usize, wall: usize, g: f64) {
        self.scaled(oil, Scale::Film);
        self.conduct(oil, wall, g);
        self.constant();
    }

    /// Node `k` is an oil volume `v` (m^3).
    fn oil(&mut self, k: usize, v: f64) {
        self.capacity[k] = self.p.rho * v * self.p.c_p;
    }

    /// Node `k` is a wall of mass `m` (kg) and specific heat `c`.
    fn wall(&mut self, k: usize, m: f64, c: f64) {
        self.capacity[k] = m * c;
    }

    fn a(&mut self, s: usize, row: usize, col: usize, v: f64) {
        self.w[self.g][s][row][col] += v;
    }

    fn b(&mut self, s: usize, row: usize, v: f64) {
        self.w[self.g][s][row][MAX_NODES] += v;
    }

    /// The flow term of seed Eq. 2 for a flow `Q_x = qx*w(t)` from node `j`
    /// into node `k`:
    ///
    /// `H = rho*Q_x*[c_p*(T_j - T_k) + (1 - alpha_p*(T_j + T_k)/2)*v*(p_j - p_k)]`
    ///
    /// with the pressure drop `p_j - p_k = dp_wp*p_high(t) + dp_w` split into
    /// its part proportional to the scheduled outlet pressure
    /// (`p_high(t) = p_high*p_high_frac(t)`, `dp_wp` is -1, 0 or 1) and its
    /// constant part `dp_w` (Pa), so that
    /// `Q_x*(p_j - p_k) = qx*(dp_wp*p_high*[w*p] + dp_w*[w])`.
    /// The same flow leaves `k` at `T_k` (its outflow is implied; where it
    /// goes is recorded by the next node's inflow, or by [`Self::drain`]).
    fn flow(&mut self, j: usize, k: usize, qx: f64, dp_wp: f64, dp_w: f64) {
        self.flows.push(Flow { from: Some(j), to: Some(k), q: qx, group: self.g });
        let p = self.p;
        let g = p.rho * qx * p.c_p; // W/K per unit w
        self.a(sig::W, k, j, g);
        self.a(sig::W, k, k, -g);
        for (s, c) in [(sig::WP, qx * dp_wp * p.p_high), (sig::W, qx * dp_w)] {
            // c*(1 - alpha_p*(T_j + T_k)/2)
            self.b(s, k, c);
            self.a(s, k, j, -0.5 * p.alpha_p * c);
            self.a(s, k, k, -0.5 * p.alpha_p * c);
        }
    }

    /// Supply from a reservoir at a fixed temperature (the conventional
    /// pump's tank): `rho*Q_x*c_p*(T_src - T_k)`, no pressure drop.
    fn supply(&mut self, k: usize, qx: f64, t_src_k: f64) {
        self.flows.push(Flow { from: None, to: Some(k), q: qx, group: self.g });
        let g = self.p.rho * qx * self.p.c_p;
        self.a(sig::W, k, k, -g);
        self.b(sig::W, k, g * t_src_k);
    }

    /// A flow that leaves the model from node `k` (to the circuit beyond
    /// it). Its heat is already in `k`'s inflow terms; it is recorded for
    /// the mass balance only.
    fn drain(&mut self, k: usize, qx: f64) {
        self.flows.push(Flow { from: Some(k), to: None, q: qx, group: self.g });
    }

    /// Conduction `G*(T_b - T_a)` into `a` and its opposite into `b`.
    fn conduct(&mut self, a: usize, b: usize, g: f64) {
        self.a(sig::ONE, a, a, -g);
        self.a(sig::ONE, a, b, g);
        self.a(sig::ONE, b, b, -g);
        self.a(sig::ONE, b, a, g);
    }

    /// Loss to ambient `-G*(T_k - T_a(t))`, `T_a(t) = T_a + offset(t)`.
    fn ambient(&mut self, k: usize, g: f64) {
        self.a(sig::ONE, k, k, -g);
        self.b(sig::ONE, k, g * to_kelvin(self.p.T_a));
        self.b(sig::TA, k, g);
    }

    /// `power*(P*[w*p] - p_low*[w]) ` per unit flow: a heat or work term
    /// proportional to `Q*dp`, with `dp = p_high(t) - p_low`.
    fn q_dp(&mut self, k: usize, qx: f64, s_wp: usize, s_w: usize) {
        let p = self.p;
        self.b(s_wp, k, qx * p.p_high);
        self.b(s_w, k, -qx * p.p_low);
    }

    /// Compression term `alpha_p*T_k*V_k*dp/dt` with `dp/dt` a share
    /// `weight` of the outlet-pressure ramp `p_high*d(p_high_frac)/dt`.
    fn compression(&mut self, k: usize, volume: f64, weight: f64) {
        let p = self.p;
        self.a(sig::DP, k, k, p.alpha_p * volume * p.p_high * weight);
    }

    /// The pump both models share (seed Eqs. 3-6 and 13): its outlet,
    /// leakage and shell nodes. Its inlet is the model's own (the EHA's
    /// closed loop or the conventional pump's tank), written by the model.
    fn pump(&mut self, f: &Flows, at: &PumpNodes) {
        let p = self.p;
        self.oil(at.inlet, p.V_i);
        self.oil(at.outlet, p.V_p);
        self.oil(at.leakage, p.V_l);
        self.wall(at.shell, p.m_wp, p.c_wp);
        let (pl, pc) = (p.p_low, p.p_case);
        let loss = 1.0 / p.eta_hm - 1.0; // L_m = Q*dp*(1/eta_hm - 1)
                                         // Pump outlet: the whole geometric flow from the inlet, lifted from
                                         // p_low to p_high, plus the ideal shaft work Q*dp and the viscous
                                         // share of the mechanical loss.
        self.flow(at.inlet, at.outlet, f.q, -1.0, pl);
        self.q_dp(at.outlet, f.q, sig::WP, sig::W);
        self.loss(at.leakage, at.outlet, f.q * loss * (1.0 - p.f_dry));
        self.compression(at.outlet, p.V_p, 1.0);

        // Leakage (case drain): external leakage throttled p_high -> p_case,
        // cooled by the pump shell.
        self.scaled(at.outlet, Scale::Leakage);
        self.flow(at.outlet, at.leakage, f.q_el, 1.0, -pc);
        self.constant();
        self.film(at.leakage, at.shell, p.k_fwp * p.A_fwp);

        // Pump shell: dry-friction share of the loss, loss to air.
        self.loss(at.leakage, at.shell, f.q * loss * p.f_dry);
        self.ambient(at.shell, p.k_wpa * p.A_wpa);
    }

    fn finish(self, kind: ModelKind) -> (Affine, Vec<Flow>) {
        let capacity = self.capacity;
        let mut parts = self.w;
        for coef in parts.iter_mut() {
            for s in coef.iter_mut() {
                for (k, row) in s.iter_mut().enumerate().take(self.n) {
                    for c in row.iter_mut() {
                        *c /= capacity[k];
                    }
                }
            }
        }
        let system = |coef| Affine { kind, n: self.n, coef, capacity, oil: None };
        let mut parts = parts.into_iter();
        let mut aff = system(parts.next().expect("group 0"));
        if let Some(law) = Viscosity::of(self.p) {
            let groups = self
                .groups
                .iter()
                .zip(parts)
                .map(|(&(node, scale), coef)| OilGroup { node, scale, sys: system(coef) })
                .collect();
            let outlet = kind.outlet();
            // r(T) (1 - eta_v) = 1 where nu(T) = nu_ref (1 - eta_v).
            let runaway_k = law.temperature_of(law.nu_ref * (1.0 - self.p.eta_v));
            let t0_k = to_kelvin(self.p.T_0);
            aff.oil = Some(Box::new(OilTerms { law, n_film: self.p.n_film, groups, runaway_k, outlet, t0_k }));
        }
        (aff, self.flows)
    }
}

impl Affine {
    /// The model `kind` for the parameters `p`.
    pub fn new(kind: ModelKind, p: &Params) -> Affine {
        build(kind, p).0
    }

    /// The eight-node EHA of MODEL.md.
    pub fn eha(p: &Params) -> Affine {
        Affine::new(ModelKind::Eha, p)
    }

    /// The four-node conventional pump of seed Eq. 13.
    pub fn conventional(p: &Params) -> Affine {
        Affine::new(ModelKind::Conventional, p)
    }

    /// The effective system at signal values `s`.
    pub fn eval(&self, s: &Signals) -> Matrix {
        let mut out = [[0.0; COLS]; MAX_NODES];
        for (si, &sv) in s.iter().enumerate() {
            if sv == 0.0 {
                continue;
            }
            for k in 0..self.n {
                for j in 0..COLS {
                    out[k][j] += sv * self.coef[si][k][j];
                }
            }
        }
        out
    }

    /// Overwrite the constant column of `out` with its value at signals
    /// `s`, summed as [`Affine::eval`] sums it (where only the constant
    /// term moves, as on a stretch with a constant Jacobian).
    pub fn eval_constant_column(&self, s: &Signals, out: &mut Matrix) {
        for k in 0..MAX_NODES {
            out[k][MAX_NODES] = 0.0;
        }
        for (si, &sv) in s.iter().enumerate() {
            if sv == 0.0 {
                continue;
            }
            for k in 0..self.n {
                out[k][MAX_NODES] += sv * self.coef[si][k][MAX_NODES];
            }
        }
    }

    /// `dT/dt` at state `t` (kelvin) and signals `s`.
    pub fn rhs(&self, s: &Signals, t: &[f64]) -> [f64; MAX_NODES] {
        match &self.oil {
            None => apply(&self.eval(s), self.n, t),
            Some(oil) => oil::rhs(self, oil, s, t),
        }
    }

    /// The Jacobian `d(dT/dt)/dT` at state `t` and signals `s` (its
    /// constant column zero where the oil follows a law): the effective
    /// matrix itself where the oil is constant.
    pub fn jacobian(&self, s: &Signals, t: &[f64]) -> Matrix {
        match &self.oil {
            None => self.eval(s),
            Some(oil) => oil::jacobian(self, oil, s, t),
        }
    }

    /// Whether the system is affine in the temperatures (constant oil).
    pub fn is_affine(&self) -> bool {
        self.oil.is_none()
    }

    /// The same system for the rise `u = T - t_ref` above a reference
    /// temperature: `du/dt = A u + (b + A*t_ref*1)`. The GPU integrates this
    /// form in f32 so that the state keeps its digits.
    pub fn shifted(&self, t_ref: f64) -> Affine {
        let mut out = self.clone();
        for s in 0..NSIG {
            for k in 0..self.n {
                let row_sum: f64 = self.coef[s][k][..self.n].iter().sum();
                out.coef[s][k][MAX_NODES] += row_sum * t_ref;
            }
        }
        if let Some(oil) = &mut out.oil {
            for g in oil.groups.iter_mut() {
                g.sys = g.sys.shifted(t_ref);
            }
        }
        out
    }
}

/// Every flow of model `kind` for the parameters `p`, as its equations
/// were assembled from them.
pub fn flows(kind: ModelKind, p: &Params) -> Vec<Flow> {
    build(kind, p).1
}

fn build(kind: ModelKind, p: &Params) -> (Affine, Vec<Flow>) {
    match kind {
        ModelKind::Eha => build_eha(p),
        ModelKind::Conventional => build_conventional(p),
    }
}

/// The eight-node EHA of MODEL.md.
fn build_eha(p: &Params) -> (Affine, Vec<Flow>) {
    use eha::*;
    let f = Flows::of(p);
    let (pl, pc) = (p.p_low, p.p_case);
    let mut m = Assembler::new(p, EHA_NODES.len());
    m.oil(ACC, p.V_acc);
    m.wall(ACC_SHELL, p.m_wa, p.c_wa);
    m.oil(CYL, p.V_c);
    m.wall(CYL_SHELL, p.m_wc, p.c_wc);

    // Pump inlet: return from the cylinder (at p_low, its pressure drop is
    // counted in the cylinder), internal leakage from the outlet, boost
    // flow from the accumulator (both at p_low).
    m.delivered(&f, OUTLET, CYL, INLET, 0.0, 0.0);
    m.scaled(OUTLET, Scale::Leakage);
    m.flow(OUTLET, INLET, f.q_il, 1.0, -pl);
    m.flow(ACC, INLET, f.q_el, 0.0, 0.0);
    m.constant();
    m.compression(INLET, p.V_i, 0.0); // p_low is not scheduled

    m.pump(&f, &PumpNodes { inlet: INLET, outlet: OUTLET, leakage: LEAKAGE, shell: PUMP_SHELL });

    // Accumulator: case drain p_case -> p_low, its shell.
    m.scaled(OUTLET, Scale::Leakage);
    m.flow(LEAKAGE, ACC, f.q_el, 0.0, pc - pl);
    m.constant();
    m.film(ACC, ACC_SHELL, p.k_fwa * p.A_fwa);
    m.ambient(ACC_SHELL, p.k_waa * p.A_waa);

    // Cylinder: delivered flow p_high -> p_low, a share phi of its
    // hydraulic power Q_d*dp leaves as work on the load.
    m.delivered(&f, OUTLET, OUTLET, CYL, 1.0, -pl);
    if m.law {
        m.q_dp(CYL, -p.phi * f.q, sig::FWP, sig::FW);
        m.scaled(OUTLET, Scale::Leakage);
        m.q_dp(CYL, p.phi * (f.q_el + f.q_il), sig::FWP, sig::FW);
        m.constant();
    } else {
        m.q_dp(CYL, -p.phi * f.q_d, sig::FWP, sig::FW);
    }
    m.compression(CYL, p.V_c, 0.5); // (dp_high + dp_low)/(2 dt)
    m.film(CYL, CYL_SHELL, p.k_fwc * p.A_fwc);
    m.ambient(CYL_SHELL, p.k_wca * p.A_wca);
    m.finish(ModelKind::Eha)
}

/// The four-node conventional pump of seed Eq. 13 (MODEL.md's reading):
/// the pump draws `Q - Q_il` from a tank at `T_in`; delivered flow and
/// case drain leave the model.
fn build_conventional(p: &Params) -> (Affine, Vec<Flow>) {
    use conv::*;
    let f = Flows::of(p);
    let mut m = Assembler::new(p, CONVENTIONAL_NODES.len());

    // Pump inlet: internal leakage from the outlet, the rest from the tank.
    m.scaled(OUTLET, Scale::Leakage);
    m.flow(OUTLET, INLET, f.q_il, 1.0, -p.p_low);
    m.constant();
    if m.law {
        m.supply(INLET, f.q, to_kelvin(p.T_in));
        m.scaled(OUTLET, Scale::Leakage);
        m.supply(INLET, -f.q_il, to_kelvin(p.T_in));
        m.constant();
    } else {
        m.supply(INLET, f.q - f.q_il, to_kelvin(p.T_in));
    }

    m.pump(&f, &PumpNodes { inlet: INLET, outlet: OUTLET, leakage: LEAKAGE, shell: SHELL });
    if m.law {
        m.drain(OUTLET, f.q);
        m.scaled(OUTLET, Scale::Leakage);
        m.drain(OUTLET, -(f.q_el + f.q_il));
        m.drain(LEAKAGE, f.q_el); // case drain to the tank
        m.constant();
    } else {
        m.drain(OUTLET, f.q_d); // delivered to the circuit
        m.drain(LEAKAGE, f.q_el); // case drain to the tank
    }
    m.finish(ModelKind::Conventional)
}

/// `a[.., ..n] t + a[.., MAX_NODES]`.
pub fn apply(a: &Matrix, n: usize, t: &[f64]) -> [f64; MAX_NODES] {
    let mut d = [0.0; MAX_NODES];
    for k in 0..n {
        let row = &a[k];
        let mut acc = row[MAX_NODES];
        for j in 0..n {
            acc += row[j] * t[j];
        }
        d[k] = acc;
    }
    d
}

/// The energy flows of the EHA at one state: what goes in, what leaves.
#[derive(Clone, Copy, Debug)]
pub struct PowerBalance {
    /// Shaft power `Q*dp/eta_hm` (W), `Q*dp + L_m` with the oil law.
    pub shaft: f64,
    /// Work on the load `phi*Q_d*dp` (W).
    pub load: f64,
    /// Heat through the three shells to ambient (W).
    pub to_ambient: f64,
    /// `sum C_k dT_k/dt` (W).
    pub stored: f64,
}

impl PowerBalance {
    /// `shaft - load - to_ambient - stored`: the model's own residual from
    /// evaluating `1 - alpha_p*T` at each path's mean temperature.
    pub fn residual(&self) -> f64 {
        self.shaft - self.load - self.to_ambient - self.stored
    }
}

/// The EHA's power balance at state `t` (kelvin), computed from the
/// parameters directly (not from the assembled matrices), so that it checks
/// the assembly.
///
/// Where the oil follows a viscosity law, at the current temperatures:
/// `P_shaft = Q*dp + L_m` with `L_m = Q*dp*(1/eta_hm - 1)*((1 - f_visc) +
/// f_visc/r(T_l))`, and `W_load = phi*Q_d*dp` with `Q_d = Q - r(T_p)*(Q_el + Q_il)`.
pub fn eha_power_balance(p: &Params, aff: &Affine, ch: &Channels, t: &[f64]) -> PowerBalance {
    use eha::*;
    let f = Flows::of(p);
    let w = ch.omega_frac;
    let dp = p.p_high * ch.p_high_frac - p.p_low;
    let (shaft, q_d) = match Viscosity::of(p) {
        None => (f.q * w * dp / p.eta_hm, f.q_d),
        Some(law) => {
            let visc = (1.0 - p.f_visc) + p.f_visc / law.ratio(t[LEAKAGE]);
            let l_m = f.q * w * dp * (1.0 / p.eta_hm - 1.0) * visc;
            (f.q * w * dp + l_m, f.q - law.ratio(t[OUTLET]) * (f.q_el + f.q_il))
        }
    };
    let load = p.phi * ch.phi_frac * q_d * w * dp;
    let ta = to_kelvin(p.T_a) + ch.t_a_offset;
    let to_ambient = p.k_wpa * p.A_wpa * (t[PUMP_SHELL] - ta)
        + p.k_waa * p.A_waa * (t[ACC_SHELL] - ta)
        + p.k_wca * p.A_wca * (t[CYL_SHELL] - ta);
    let d = aff.rhs(&ch.signals(), t);
    let stored = (0..aff.n).map(|k| aff.capacity[k] * d[k]).sum();
    PowerBalance { shaft, load, to_ambient, stored }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::input::reference::paper_fig6;

    #[test]
    fn unused_rows_stay_zero() {
        let a = Affine::conventional(&paper_fig6());
        for s in 0..NSIG {
            for k in a.n..MAX_NODES {
                assert!(a.coef[s][k].iter().all(|&c| c == 0.0));
            }
        }
    }

    #[test]
    fn flows_balance() {
        let f = Flows::of(&paper_fig6());
        assert!((f.q - f.q_el - f.q_il - f.q_d).abs() < 1e-18);
    }

    #[test]
    fn shifted_system_has_same_derivative() {
        let p = paper_fig6();
        let a = Affine::eha(&p);
        let t_ref = 300.0;
        let sh = a.shifted(t_ref);
        let s = Channels::NOMINAL.signals();
        let t: Vec<f64> = (0..8).map(|k| 320.0 + 7.0 * k as f64).collect();
        let u: Vec<f64> = t.iter().map(|x| x - t_ref).collect();
        let d1 = a.rhs(&s, &t);
        let d2 = sh.rhs(&s, &u);
        for k in 0..8 {
            assert!((d1[k] - d2[k]).abs() < 1e-9 * (1.0 + d1[k].abs()));
        }
    }
}
