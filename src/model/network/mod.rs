//! Thermal networks (NETWORKS.md): a network file as read
//! ([`NetworkDef`]), compiled once ([`compile()`]) into the
//! [`Network`]: its parameters, channels and schedule columns, its nodes,
//! and the equations of its nodes expanded into one layout of affine
//! coefficients ([`Structure`]) that every backend consumes. The
//! compiler is the one place a network's physics becomes numbers; the
//! built-in EHA and conventional pump are network files too
//! (`models/*.toml`).
//!
//! Each node's equation `C_k dT_k/dt = sum of its terms` expands to
//!
//! ```text
//!     dT_k/dt = sum_g phi_g(T) sum_s sig_s(t) (sum_j a_gskj T_j + b_gsk)
//! ```
//!
//! with the schedule's signals `sig_s` (products of its columns, or a
//! column's slope: [`crate::model::schedule::SignalBasis`]), the groups
//! `phi_g = prod_i r(T_i)^e_gi` of the viscosity ratios (group 0 is 1;
//! where the oil law is off every `r()` is 1 and there is only group 0),
//! and coefficients that are parameter-only polynomials, evaluated once
//! per variant.

mod compile;
pub mod expr;
pub mod poly;

pub use compile::compile;

use crate::model::params::ParamTable;
use crate::model::schedule::{ColumnKind, SignalBasis};
use poly::{PPoly, PolySet, Prims};
use std::sync::Arc;

/// Most nodes of a network.
pub const MAX_NODES: usize = 64;

/// An error in a network file: the key (`flow[3].rate`,
/// `node.pump_outlet.volume`, `let.L_m`) and what is wrong.
#[derive(Clone, Debug, PartialEq)]
pub struct NetError {
    pub key: String,
    pub message: String,
}

impl NetError {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> NetError {
        NetError { key: key.into(), message: message.into() }
    }
}

/// A number, or an expression's text.
#[derive(Clone, Debug, PartialEq)]
pub enum NumOrExpr {
    Number(f64),
    Expr(String),
}

/// `[parameters]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamDef {
    pub name: String,
    pub value: NumOrExpr,
    pub unit: String,
    pub min: Option<NumOrExpr>,
    pub max: Option<NumOrExpr>,
    /// `"min"`, `"max"` or `"both"`.
    pub exclusive: Option<String>,
    pub doc: String,
}

/// `[channels]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelDef {
    pub id: String,
    pub nominal: String,
    pub schedule: Option<ColumnKind>,
    pub doc: String,
}

/// What a `[[node]]` holds.
#[derive(Clone, Debug, PartialEq)]
pub enum NodeKindDef {
    Oil { volume: String, pressure: String },
    Solid { capacity: String },
}

/// `[[node]]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeDef {
    pub id: String,
    pub kind: NodeKindDef,
    pub doc: String,
}

/// `[[boundary]]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct BoundaryDef {
    pub id: String,
    pub temperature: String,
    pub pressure: Option<String>,
    pub doc: String,
}

/// `[[flow]]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowDef {
    pub from: String,
    pub to: String,
    pub rate: String,
    pub drop: Option<String>,
    pub doc: String,
}

/// `[[conductance]]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct ConductanceDef {
    pub a: String,
    pub b: String,
    pub value: String,
    pub doc: String,
}

/// `[[heat]]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct HeatDef {
    pub node: String,
    pub power: String,
    pub doc: String,
}

/// A network file as read: every section in file order, expressions as text.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct NetworkDef {
    pub name: String,
    pub description: String,
    pub params: Vec<ParamDef>,
    pub channels: Vec<ChannelDef>,
    /// `[let]`: (name, expression), in file order.
    pub lets: Vec<(String, String)>,
    pub nodes: Vec<NodeDef>,
    pub boundaries: Vec<BoundaryDef>,
    pub flows: Vec<FlowDef>,
    pub conductances: Vec<ConductanceDef>,
    pub heats: Vec<HeatDef>,
}

/// A node of a compiled network.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeInfo {
    pub id: String,
    /// An oil volume (`r()` may be taken there), else a solid part.
    pub oil: bool,
    pub doc: String,
}

/// A channel of a compiled network.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelInfo {
    pub id: String,
    pub nominal: String,
    /// Its schedule column, if it has one.
    pub column: Option<usize>,
    pub temperature: bool,
    /// Its nominal value (the units of the expressions).
    pub nominal_poly: PPoly,
}

/// One term of a network, as the report lists it.
#[derive(Clone, Debug, PartialEq)]
pub struct TermInfo {
    /// `flow`, `conductance` or `heat`.
    pub kind: &'static str,
    /// `pump_inlet -> pump_outlet`, `pump_shell - ambient`, `pump_outlet`.
    pub between: String,
    /// The expression (rate, value or power).
    pub expr: String,
}

/// One coefficient slot of a [`Structure`]: group `group` (0: factor 1),
/// the equation of node `row`, the temperature of node `col` (`col == n`:
/// the constant term), schedule signal `signal`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Entry {
    pub group: u16,
    pub row: u16,
    pub col: u16,
    pub signal: u16,
}

/// A flow whose rate depends on `r()` (NETWORKS.md, "While it runs"): its
/// rate as terms `(group, signal)` with per-variant coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct RunawayFlow {
    /// `pump_outlet -> cylinder`.
    pub label: String,
    pub terms: Vec<(u16, u16)>,
    pub coef: Vec<PPoly>,
}

/// The layout of a network's equations, shared by every variant of a
/// model: the coefficient slots (sorted by group, row, column with the
/// constant term first, and signal: the order every evaluator sums in),
/// the coefficient of each (a parameter-only polynomial, in watts: a
/// variant divides it by its row's capacity), and the oil law's groups.
#[derive(Clone, Debug, PartialEq)]
pub struct Structure {
    /// Node count.
    pub n: usize,
    pub basis: Arc<SignalBasis>,
    pub entries: Vec<Entry>,
    pub coef: Vec<PPoly>,
    /// `coef` compiled for evaluation, and the same with only the
    /// coefficients of the node temperatures (the constant terms' zero).
    pub coef_set: PolySet,
    pub matrix_set: PolySet,
    /// The oil nodes whose ratio some group uses, increasing.
    pub rnodes: Vec<usize>,
    /// Per group, its factors `(index into rnodes, exponent)`; group 0 is
    /// the empty product (and the only one where the law is off).
    pub groups: Vec<Vec<(usize, PPoly)>>,
    /// The flows that can run away (empty where the law is off).
    pub runaway: Vec<RunawayFlow>,
}

impl Structure {
    /// The range of entries of group `g` (they are contiguous).
    pub fn group_entries(&self, g: usize) -> std::ops::Range<usize> {
        let lo = self.entries.partition_point(|e| (e.group as usize) < g);
        let hi = self.entries.partition_point(|e| (e.group as usize) <= g);
        lo..hi
    }
}

/// A flow's rate with every `r()` at 1, for the checks at the knots:
/// terms `(signal index, coefficient)`.
#[derive(Clone, Debug, PartialEq)]
pub struct RateCheck {
    /// `flow[3].rate`.
    pub key: String,
    pub terms: Vec<(usize, PPoly)>,
}

/// The mass balance of one oil node: the coefficients of `inflow -
/// outflow` (by monomial of the channels and `r()`), which must vanish,
/// and every coefficient of the rates at the node (the scale).
#[derive(Clone, Debug, PartialEq)]
pub struct BalanceCheck {
    pub node: String,
    /// (the monomial in words, its coefficient).
    pub residual: Vec<(String, PPoly)>,
    pub scale: Vec<PPoly>,
}

/// What must hold for the nominal parameters and for every draw.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Checks {
    /// Volumes and capacities: `(key, value)`, > 0.
    pub positive: Vec<(String, PPoly)>,
    pub rates: Vec<RateCheck>,
    pub balance: Vec<BalanceCheck>,
}

/// A compiled network.
#[derive(Clone, Debug)]
pub struct Network {
    pub name: String,
    pub description: String,
    /// Its parameters, then the oil law's names it does not declare.
    pub table: Arc<ParamTable>,
    /// The primitives of its coefficients (parameters first).
    pub prims: Prims,
    pub basis: Arc<SignalBasis>,
    pub channels: Vec<ChannelInfo>,
    pub nodes: Vec<NodeInfo>,
    pub boundaries: Vec<String>,
    /// `[let]`: (name, expression), in file order (as the report lists them).
    pub lets: Vec<(String, String)>,
    pub terms: Vec<TermInfo>,
    /// Heat capacity of each node (J/K).
    pub capacity: Vec<PPoly>,
    /// The parameter `T_0` (the initial temperature, C).
    pub t0: usize,
    /// Parameters whose default is an expression, in an order in which
    /// each follows only those before it.
    pub followers: Vec<usize>,
    /// The equations with every `r()` at 1.
    pub affine: Arc<Structure>,
    /// The equations with the oil law's groups.
    pub general: Arc<Structure>,
    pub checks: Checks,
}

impl Network {
    /// The node ids, in file order.
    pub fn node_ids(&self) -> Vec<String> {
        self.nodes.iter().map(|n| n.id.clone()).collect()
    }

    /// The index of node id `id`.
    pub fn node_index(&self, id: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.id == id)
    }
}

/// Levenshtein distance, for "did you mean" suggestions.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.iter().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(!ca.eq_ignore_ascii_case(cb));
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// The closest of `options` to `word`, if it is close enough to be a typo.
pub fn closest<'a>(word: &str, options: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let best = options.into_iter().map(|o| (edit_distance(word, o), o)).min_by_key(|(d, _)| *d)?;
    let limit = (word.chars().count() / 3).max(2);
    (best.0 <= limit).then_some(best.1)
}

/// `; did you mean `x`?` where one of `options` is close to `word`.
pub fn did_you_mean<'a>(word: &str, options: impl IntoIterator<Item = &'a str>) -> String {
    closest(word, options).map(|s| format!("; did you mean `{s}`?")).unwrap_or_default()
}
