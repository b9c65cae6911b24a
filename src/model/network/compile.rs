//! The network compiler: names resolved, every expression expanded into
//! the algebra of [`super::poly`] with the rules of NETWORKS.md
//! ("Expressions"), the node equations of "Terms, and the equation of each
//! node" assembled into a [`Structure`], and the checks that depend on the
//! values (positive capacities, mass balance, non-negative rates) prepared
//! for the nominal parameters and every draw.

use super::expr::{self, Expr, Op};
use super::poly::{Func, Mono, PPoly, Poly, Prims};
use super::*;
use crate::model::params::{law_key_spec, Bound, Default, ParamDecl, ParamTable, OIL_LAW_KEYS};
use crate::model::schedule::{Column, ColumnKind, Signal, SignalBasis};
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// An error found while expanding an expression: at the key being
/// expanded, or inside a let (whose key it then names).
enum ExpErr {
    Here(String),
    InLet(String, String),
}

type Exp<T> = Result<T, ExpErr>;

/// What an expression may use.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Parameters only (a parameter's value or bound, a channel's nominal).
    Params,
    /// Parameters, channels, lets, `T()` and `r()`.
    Full,
}

/// A flow's or conductance's end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum End {
    Node(usize),
    Boundary(usize),
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum LetState {
    Visiting,
    Done,
}

struct Ctx {
    prims: Prims,
    params: HashMap<String, usize>,
    channels: HashMap<String, Poly>,
    lets: HashMap<String, Expr>,
    let_memo: HashMap<String, Poly>,
    let_state: HashMap<String, LetState>,
    let_stack: Vec<String>,
    nodes: HashMap<String, usize>,
    oil: Vec<bool>,
    boundaries: HashMap<String, usize>,
    boundary_temp: Vec<Option<Poly>>,
}

fn is_ident(s: &str) -> bool {
    let mut c = s.chars();
    matches!(c.next(), Some(x) if x.is_ascii_alphabetic() || x == '_')
        && c.all(|x| x.is_ascii_alphanumeric() || x == '_')
}

fn is_id(s: &str) -> bool {
    let mut c = s.chars();
    matches!(c.next(), Some(x) if x.is_ascii_lowercase())
        && c.all(|x| x.is_ascii_lowercase() || x.is_ascii_digit() || x == '_')
}

/// Parse `text` at `key`.
fn parse_at(key: &str, text: &str) -> Result<Expr, NetError> {
    expr::parse(text).map_err(|e| NetError::new(key, format!("{text:?} is not a valid expression: {e}")))
}

impl Ctx {
    fn known_names(&self) -> Vec<&str> {
        self.params.keys().chain(self.channels.keys()).chain(self.lets.keys()).map(|s| s.as_str()).collect()
    }

    fn name(&mut self, n: &str, mode: Mode) -> Exp<Poly> {
        if n == "pi" {
            return Ok(Poly::constant(std::f64::consts::PI));
        }
        if mode == Mode::Full {
            if let Some(p) = self.channels.get(n) {
                return Ok(p.clone());
            }
            if self.lets.contains_key(n) {
                return self.expand_let(n);
            }
        }
        if let Some(&i) = self.params.get(n) {
            return Ok(Poly::coef(PPoly::prim(i as u32)));
        }
        if mode == Mode::Params && (self.channels.contains_key(n) || self.lets.contains_key(n)) {
            let what = if self.channels.contains_key(n) { "a channel" } else { "a let" };
            return Err(ExpErr::Here(format!("`{n}` is {what}: only parameters may appear here")));
        }
        if self.nodes.contains_key(n) || self.boundaries.contains_key(n) {
            return Err(ExpErr::Here(format!("`{n}` is a node id: write T({n}) for its temperature")));
        }
        let names = self.known_names();
        Err(ExpErr::Here(format!("unknown name `{n}`{}", did_you_mean(n, names))))
    }

    fn expand_let(&mut self, n: &str) -> Exp<Poly> {
        if let Some(p) = self.let_memo.get(n) {
            return Ok(p.clone());
        }
        if self.let_state.get(n) == Some(&LetState::Visiting) {
            let start = self.let_stack.iter().position(|x| x == n).unwrap_or(0);
            let mut cycle: Vec<String> = self.let_stack[start..].to_vec();
            cycle.push(n.to_string());
            let first = cycle[0].clone();
            return Err(ExpErr::InLet(first, format!("a cycle in the named expressions: {}", cycle.join(" -> "))));
        }
        self.let_state.insert(n.to_string(), LetState::Visiting);
        self.let_stack.push(n.to_string());
        let e = self.lets[n].clone();
        let out = self.expand(&e, Mode::Full);
        self.let_stack.pop();
        self.let_state.insert(n.to_string(), LetState::Done);
        let p = match out {
            Ok(p) => p,
            Err(ExpErr::Here(m)) => return Err(ExpErr::InLet(n.to_string(), m)),
            Err(e) => return Err(e),
        };
        self.let_memo.insert(n.to_string(), p.clone());
        Ok(p)
    }

    fn endpoint(&self, n: &str) -> Option<End> {
        if let Some(&k) = self.nodes.get(n) {
            return Some(End::Node(k));
        }
        self.boundaries.get(n).map(|&b| End::Boundary(b))
    }

    fn temperature(&self, end: End) -> Poly {
        match end {
            End::Node(k) => Poly::temperature(k as u16),
            End::Boundary(b) => self.boundary_temp[b].clone().unwrap_or_else(Poly::zero),
        }
    }

    fn param_only(&mut self, e: &Expr, what: &str, mode: Mode) -> Exp<PPoly> {
        let p = self.expand(e, mode)?;
        p.as_param_only().ok_or_else(|| {
            let why = if p.t_degree() > 0 {
                "a temperature T()"
            } else if p.has_ratio() {
                "a viscosity ratio r()"
            } else {
                "a channel"
            };
            ExpErr::Here(format!("{what} must be parameter-only; `{}` has {why}", e.text()))
        })
    }

    fn expand(&mut self, e: &Expr, mode: Mode) -> Exp<Poly> {
        match e {
            Expr::Num { value, .. } => Ok(Poly::constant(*value)),
            Expr::Name(n) => self.name(n, mode),
            Expr::Neg(a) => Ok(self.expand(a, mode)?.neg()),
            Expr::Bin { op, a, b, text } => {
                let x = self.expand(a, mode)?;
                match op {
                    Op::Add => Ok(x.add(&self.expand(b, mode)?)),
                    Op::Sub => Ok(x.sub(&self.expand(b, mode)?)),
                    Op::Mul => {
                        x.mul(&self.expand(b, mode)?).ok_or_else(|| ExpErr::Here(format!("`{text}`: two slopes")))
                    }
                    Op::Div => self.div(x, b, text, mode),
                    Op::Pow => self.pow(x, a, b, text, mode),
                }
            }
            Expr::Call { name, args, text } => self.call(name, args, text, mode),
        }
    }

    fn div(&mut self, num: Poly, b: &Expr, text: &str, mode: Mode) -> Exp<Poly> {
        let den = self.expand(b, mode)?;
        if den.has_channel() {
            return Err(ExpErr::Here(format!(
                "a channel in a denominator (`{text}`): a denominator is a product of parameter-only factors and powers of r()"
            )));
        }
        if den.t_degree() > 0 {
            return Err(ExpErr::Here(format!(
                "a temperature T() in a denominator (`{text}`): a denominator is a product of parameter-only factors and powers of r()"
            )));
        }
        if den.is_zero() {
            return Err(ExpErr::Here(format!("division by zero in `{text}`")));
        }
        if let Some(c) = den.as_param_only() {
            let inv = self.prims.recip(&c).ok_or_else(|| ExpErr::Here(format!("division by zero in `{text}`")))?;
            return Ok(num.scale(&inv));
        }
        let Some((rs, c)) = den.as_ratio_product() else {
            return Err(ExpErr::Here(format!(
                "`{}` in a denominator (`{text}`): a denominator is a product of parameter-only factors and powers of r(), not a sum",
                b.text()
            )));
        };
        let inv = self.prims.recip(&c).ok_or_else(|| ExpErr::Here(format!("division by zero in `{text}`")))?;
        let m = Mono { r: rs.iter().map(|(k, e)| (*k, e.neg())).collect(), ..Mono::default() };
        num.mul(&Poly::term(m, inv)).ok_or_else(|| ExpErr::Here(format!("`{text}`: two slopes")))
    }

    fn pow(&mut self, base: Poly, a: &Expr, b: &Expr, text: &str, mode: Mode) -> Exp<Poly> {
        if let Some(k) = b.integer_literal() {
            return base.pow(k).ok_or_else(|| ExpErr::Here(format!("`{text}`: two slopes")));
        }
        let e = self.expand(b, mode)?;
        let Some(e) = e.as_param_only() else {
            return Err(ExpErr::Here(format!(
                "the exponent of `{text}` must be a number or parameter-only: `{}` is not",
                b.text()
            )));
        };
        if base.has_channel() || base.t_degree() > 0 {
            return Err(ExpErr::Here(format!(
                "`{text}`: `^` takes a non-negative integer literal exponent (2 or 2.0) where its base `{}` has a channel or T()",
                a.text()
            )));
        }
        if let Some(c) = base.as_param_only() {
            let p = self.prims.pow(&c, &e).ok_or_else(|| ExpErr::Here(format!("`{text}`: 0 to a negative power")))?;
            return Ok(Poly::coef(p));
        }
        let Some((rs, c)) = base.as_ratio_product() else {
            return Err(ExpErr::Here(format!(
                "`{text}`: a parameter exponent needs a base that is a product of powers of r() and parameters, and `{}` is a sum",
                a.text()
            )));
        };
        let c = self.prims.pow(&c, &e).ok_or_else(|| ExpErr::Here(format!("`{text}`: 0 to a negative power")))?;
        let m = Mono {
            r: rs.iter().map(|(k, x)| (*k, x.mul(&e))).filter(|(_, x)| !x.is_zero()).collect(),
            ..Mono::default()
        };
        Ok(Poly::term(m, c))
    }

    fn call(&mut self, name: &str, args: &[Expr], text: &str, mode: Mode) -> Exp<Poly> {
        match name {
            "T" | "r" => {
                if mode == Mode::Params {
                    return Err(ExpErr::Here(format!("`{text}`: only parameters may appear here")));
                }
                let [Expr::Name(id)] = args else {
                    return Err(ExpErr::Here(format!("`{text}`: {name}() takes one node id")));
                };
                let Some(end) = self.endpoint(id) else {
                    let ids: Vec<&str> = self.nodes.keys().chain(self.boundaries.keys()).map(|s| s.as_str()).collect();
                    return Err(ExpErr::Here(format!("`{text}`: unknown node `{id}`{}", did_you_mean(id, ids))));
                };
                if name == "T" {
                    return Ok(self.temperature(end));
                }
                match end {
                    End::Node(k) if self.oil[k] => Ok(Poly::ratio(k as u16)),
                    End::Node(_) => Err(ExpErr::Here(format!(
                        "`{text}`: r() is the viscosity ratio of an oil node, and `{id}` is a solid node"
                    ))),
                    End::Boundary(_) => Err(ExpErr::Here(format!(
                        "`{text}`: r() is the viscosity ratio of an oil node, and `{id}` is a boundary"
                    ))),
                }
            }
            _ => {
                let Some(f) = Func::of(name) else {
                    let fs: Vec<&str> = expr::FUNCTIONS.iter().map(|(f, _)| *f).chain(["T", "r"]).collect();
                    return Err(ExpErr::Here(format!("`{text}`: unknown function `{name}`{}", did_you_mean(name, fs))));
                };
                let arity = expr::FUNCTIONS.iter().find(|(n, _)| *n == name).and_then(|(_, a)| *a);
                let ok = match arity {
                    Some(k) => args.len() == k,
                    None => args.len() >= 2,
                };
                if !ok {
                    let want = arity.map_or("two or more".to_string(), |k| k.to_string());
                    return Err(ExpErr::Here(format!("`{text}`: {name} takes {want} arguments")));
                }
                let mut vals = Vec::with_capacity(args.len());
                for a in args {
                    vals.push(self.param_only(a, &format!("the argument of `{name}`"), mode)?);
                }
                Ok(Poly::coef(self.prims.func(f, vals)))
            }
        }
    }

    /// Expand the expression of key `key`, naming the key or the let at fault.
    fn expand_key(&mut self, key: &str, text: &str, mode: Mode) -> Result<(Expr, Poly), NetError> {
        let e = parse_at(key, text)?;
        match self.expand(&e, mode) {
            Ok(p) => Ok((e, p)),
            Err(ExpErr::Here(m)) => Err(NetError::new(key, m)),
            Err(ExpErr::InLet(l, m)) => Err(NetError::new(format!("let.{l}"), m)),
        }
    }

    /// The first part of `e` whose expansion has `pred` (a call, or the
    /// name of a let or a channel), for the message of a degree rule.
    fn culprit(&mut self, e: &Expr, pred: &dyn Fn(&Poly) -> bool) -> Option<String> {
        match e {
            Expr::Num { .. } => None,
            Expr::Name(n) => {
                let p = self.expand(e, Mode::Full).ok()?;
                if !pred(&p) {
                    return None;
                }
                Some(if self.lets.contains_key(n.as_str()) { format!("let `{n}`") } else { format!("`{n}`") })
            }
            Expr::Neg(a) => self.culprit(a, pred),
            Expr::Bin { a, b, .. } => self.culprit(a, pred).or_else(|| self.culprit(b, pred)),
            Expr::Call { name, args, text } => {
                if name == "T" || name == "r" {
                    let p = self.expand(e, Mode::Full).ok()?;
                    return pred(&p).then(|| format!("`{text}`"));
                }
                args.iter().find_map(|a| self.culprit(a, pred))
            }
        }
    }

    /// Expand a key of the network and hold it to its degree rules:
    /// `no_t` (no `T()`), `no_r` (no `r()`), `no_channel`.
    fn rule_key(&mut self, key: &str, text: &str, what: &str, rules: Rules) -> Result<Poly, NetError> {
        let (e, p) = self.expand_key(key, text, Mode::Full)?;
        let t_bad = if rules.affine_t { p.t_degree() > 1 } else { p.t_degree() > 0 };
        if t_bad {
            let by = self.culprit(&e, &|q: &Poly| q.t_degree() > 0).unwrap_or_else(|| format!("`{text}`"));
            let msg = if rules.affine_t {
                format!("{what} that is not affine in the temperatures: `{text}` has a term of degree {} in T() (through {by})", p.t_degree())
            } else {
                format!("a temperature T() in {what}: {by} (only a heat term's power may depend on T())")
            };
            return Err(NetError::new(key, msg));
        }
        if rules.no_r && p.has_ratio() {
            let by = self.culprit(&e, &|q: &Poly| q.has_ratio()).unwrap_or_else(|| format!("`{text}`"));
            return Err(NetError::new(key, format!("a viscosity ratio r() in {what}: {by}")));
        }
        if rules.no_channel && p.has_channel() {
            let by = self.culprit(&e, &|q: &Poly| q.has_channel()).unwrap_or_else(|| format!("`{text}`"));
            return Err(NetError::new(key, format!("a channel in {what}: {by} (it must be parameter-only)")));
        }
        Ok(p)
    }
}

/// The degree rules of one kind of key.
#[derive(Clone, Copy, Default)]
struct Rules {
    /// Affine in `T()` (a power), else free of it.
    affine_t: bool,
    no_r: bool,
    no_channel: bool,
}

const VALUE_RULES: Rules = Rules { affine_t: false, no_r: false, no_channel: false };
const STATE_RULES: Rules = Rules { affine_t: false, no_r: true, no_channel: false };
const SIZE_RULES: Rules = Rules { affine_t: false, no_r: true, no_channel: true };
const POWER_RULES: Rules = Rules { affine_t: true, no_r: false, no_channel: false };

/// Compile a network file: its parameters, ids, channels and lets, the
/// parameter table, boundary values, storage, the terms of every node's
/// equation, the checks that need values and the two structures, one stage
/// after another (each below).
pub fn compile(def: &NetworkDef) -> Result<Network, NetError> {
    if def.name.is_empty()
        || !def.name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-')
    {
        return Err(NetError::new("name", format!("{:?}: a network's name is [a-z0-9_-]+", def.name)));
    }
    let decl_names = parameter_names(def)?;
    let mut ctx = new_ctx(&decl_names);
    declare_ids(def, &mut ctx)?;
    let (columns, channels) = channels_and_lets(def, &mut ctx)?;
    let (table, followers, t0) = parameter_table(def, &decl_names, &mut ctx)?;
    let boundary_pressure = boundary_values(def, &mut ctx)?;
    let mut checks = Checks::default();
    let storage = storage(def, &mut ctx, &mut checks)?;
    let mut eqs = Equations { eq: vec![Poly::zero(); def.nodes.len()], terms: Vec::new(), rates: Vec::new() };
    flows(def, &mut ctx, &storage, &boundary_pressure, &mut eqs)?;
    conductances(def, &mut ctx, &mut eqs)?;
    heats(def, &mut ctx, &mut eqs)?;
    compression(&ctx, &storage, &mut eqs);
    let Equations { eq, terms, rates } = eqs;
    let basis = signal_basis(columns, &eq, &rates);
    let sig_index: HashMap<Signal, usize> = basis.signals.iter().cloned().enumerate().map(|(i, s)| (s, i)).collect();
    let sig_of = |m: &Mono| sig_index[&Signal { cols: m.cols.clone(), slope: m.slope }];
    value_checks(def, &ctx, &basis, &rates, &sig_of, &mut checks);
    // The two structures: the affine one, and the general one with the
    // flows whose rate carries the oil law (the runaway rule).
    let id_of = |e: End| end_id(def, e);
    let n = def.nodes.len();
    let affine_eq: Vec<Poly> = eq.iter().map(|p| p.without_ratios()).collect();
    let affine = structure(n, &basis, &affine_eq, &[], &sig_of);
    let runaway: Vec<(String, Poly)> = rates
        .iter()
        .filter(|r| r.1.has_ratio())
        .map(|(_, q, from, to)| (format!("{} -> {}", id_of(*from), id_of(*to)), q.clone()))
        .collect();
    let general = structure(n, &basis, &eq, &runaway, &sig_of);

    Ok(Network {
        name: def.name.clone(),
        description: def.description.clone(),
        table,
        prims: ctx.prims,
        basis,
        channels,
        nodes: def
            .nodes
            .iter()
            .map(|nd| NodeInfo {
                id: nd.id.clone(),
                oil: matches!(nd.kind, NodeKindDef::Oil { .. }),
                doc: nd.doc.clone(),
            })
            .collect(),
        boundaries: def.boundaries.iter().map(|b| b.id.clone()).collect(),
        lets: def.lets.clone(),
        terms,
        capacity: storage.capacity,
        t0,
        followers,
        affine: Arc::new(affine),
        general: Arc::new(general),
        checks,
    })
}

/// The equations as they are assembled: each node's right side (W), the
/// terms as the report lists them, and every flow's rate with its key and
/// ends (for the checks and the runaway rule).
struct Equations {
    eq: Vec<Poly>,
    terms: Vec<TermInfo>,
    rates: Vec<(String, Poly, End, End)>,
}

/// Every node's heat capacity, and an oil node's volume and pressure.
struct Storage {
    capacity: Vec<PPoly>,
    volume: Vec<Option<PPoly>>,
    pressure: Vec<Option<Poly>>,
}

/// The parameters: the file's, then the oil law's it does not declare.
fn parameter_names(def: &NetworkDef) -> Result<Vec<String>, NetError> {
    let mut decl_names: Vec<String> = def.params.iter().map(|p| p.name.clone()).collect();
    for p in &def.params {
        if !is_ident(&p.name) {
            return Err(NetError::new(
                format!("parameters.{}", p.name),
                "a parameter name is a letter or _ followed by letters, digits or _",
            ));
        }
        if expr::is_reserved(&p.name) {
            return Err(NetError::new(
                format!("parameters.{}", p.name),
                format!("`{}` is reserved (pi, T, r and the function names)", p.name),
            ));
        }
    }
    for k in OIL_LAW_KEYS {
        if !decl_names.iter().any(|n| n == k) {
            decl_names.push(k.to_string());
        }
    }
    Ok(decl_names)
}

fn new_ctx(decl_names: &[String]) -> Ctx {
    let params: HashMap<String, usize> = decl_names.iter().enumerate().map(|(i, n)| (n.clone(), i)).collect();
    Ctx {
        prims: Prims::new(decl_names.len()),
        params,
        channels: HashMap::new(),
        lets: HashMap::new(),
        let_memo: HashMap::new(),
        let_state: HashMap::new(),
        let_stack: Vec::new(),
        nodes: HashMap::new(),
        oil: Vec::new(),
        boundaries: HashMap::new(),
        boundary_temp: Vec::new(),
    }
}

/// Nodes and boundaries (their ids are needed by every expression).
fn declare_ids(def: &NetworkDef, ctx: &mut Ctx) -> Result<(), NetError> {
    let count = def.nodes.len();
    if count == 0 || count > MAX_NODES {
        return Err(NetError::new("node", format!("{count} nodes: a network has 1 to {MAX_NODES}")));
    }
    for (i, nd) in def.nodes.iter().enumerate() {
        if !is_id(&nd.id) {
            return Err(NetError::new(
                format!("node[{}].id", i + 1),
                format!("{:?}: a node id is [a-z][a-z0-9_]*", nd.id),
            ));
        }
        if ctx.nodes.contains_key(&nd.id) {
            return Err(NetError::new(format!("node[{}].id", i + 1), format!("`{}`: a duplicate id", nd.id)));
        }
        ctx.nodes.insert(nd.id.clone(), i);
        ctx.oil.push(matches!(nd.kind, NodeKindDef::Oil { .. }));
    }
    for (i, b) in def.boundaries.iter().enumerate() {
        if !is_id(&b.id) {
            return Err(NetError::new(
                format!("boundary[{}].id", i + 1),
                format!("{:?}: a boundary id is [a-z][a-z0-9_]*", b.id),
            ));
        }
        if ctx.nodes.contains_key(&b.id) || ctx.boundaries.contains_key(&b.id) {
            return Err(NetError::new(
                format!("boundary[{}].id", i + 1),
                format!("`{}`: a duplicate id (ids are unique over nodes and boundaries)", b.id),
            ));
        }
        ctx.boundaries.insert(b.id.clone(), i);
    }
    ctx.boundary_temp = vec![None; def.boundaries.len()];
    Ok(())
}

/// Channels and lets, which share the namespace of the parameters: the
/// schedule's columns and each channel's description.
fn channels_and_lets(def: &NetworkDef, ctx: &mut Ctx) -> Result<(Vec<Column>, Vec<ChannelInfo>), NetError> {
    let mut columns = Vec::new();
    let mut channel_specs = Vec::new();
    for ch in &def.channels {
        let key = format!("channels.{}", ch.id);
        if !is_ident(&ch.id) || expr::is_reserved(&ch.id) {
            return Err(NetError::new(
                &key,
                format!("`{}` is not allowed as a channel name (an identifier, not pi, T, r or a function)", ch.id),
            ));
        }
        let (e, p) = ctx.expand_key(&format!("{key}.nominal"), &ch.nominal, Mode::Params)?;
        let nominal = p.as_param_only().expect("parameter-only in Params mode");
        if ctx.params.contains_key(&ch.id) && e != Expr::Name(ch.id.clone()) {
            return Err(NetError::new(
                &key,
                format!(
                    "`{}` is a parameter: a channel may share a name only with the parameter that is its nominal",
                    ch.id
                ),
            ));
        }
        let temperature = matches!(&e, Expr::Name(n) if ctx.params.get(n).is_some_and(|&i| def.params.get(i).is_some_and(|d| d.unit == "C")));
        let column = ch.schedule.map(|kind| {
            let suffix = if kind == ColumnKind::Frac { "frac" } else { "offset" };
            columns.push(Column { name: format!("{}_{suffix}", ch.id), channel: ch.id.clone(), kind, temperature });
            columns.len() - 1
        });
        let poly = match (ch.schedule, column) {
            (Some(ColumnKind::Frac), Some(c)) => Poly::column(c as u16).scale(&nominal),
            (Some(ColumnKind::Offset), Some(c)) => Poly::coef(nominal.clone()).add(&Poly::column(c as u16)),
            _ => Poly::coef(nominal.clone()),
        };
        ctx.channels.insert(ch.id.clone(), poly);
        channel_specs.push(ChannelInfo {
            id: ch.id.clone(),
            nominal: ch.nominal.clone(),
            column,
            temperature,
            nominal_poly: nominal,
        });
    }
    for (name, text) in &def.lets {
        let key = format!("let.{name}");
        if !is_ident(name) || expr::is_reserved(name) {
            return Err(NetError::new(
                &key,
                format!("`{name}` is not allowed as a let name (an identifier, not pi, T, r or a function)"),
            ));
        }
        if ctx.params.contains_key(name) || ctx.channels.contains_key(name) {
            let what = if ctx.channels.contains_key(name) { "a channel" } else { "a parameter" };
            return Err(NetError::new(
                &key,
                format!("`{name}` is {what} too: lets, channels and parameters share one namespace"),
            ));
        }
        ctx.lets.insert(name.clone(), parse_at(&key, text)?);
    }
    Ok((columns, channel_specs))
}

/// Parameter defaults and ranges (parameters only), in dependency order
/// (a cycle is an error): the table, the followers' order and `T_0`'s index.
fn parameter_table(
    def: &NetworkDef,
    decl_names: &[String],
    ctx: &mut Ctx,
) -> Result<(Arc<ParamTable>, Vec<usize>, usize), NetError> {
    let mut decls = Vec::with_capacity(decl_names.len());
    let mut depends: Vec<Vec<usize>> = Vec::new();
    for (i, name) in decl_names.iter().enumerate() {
        let (decl, deps) = match def.params.get(i) {
            Some(p) => declared_param(p, name, decl_names.len(), ctx)?,
            None => (law_param(name), Vec::new()),
        };
        decls.push(decl);
        depends.push(deps);
    }
    // The defaults that are expressions, in dependency order (a cycle is an error).
    let followers = order_followers(&decls, &depends)?;
    let table = Arc::new(ParamTable::new(decls));
    let t0 = table.index("T_0").ok_or_else(|| {
        NetError::new("parameters", "missing `T_0`: every node starts at the parameter T_0 (unit \"C\")")
    })?;
    if table.decls[t0].unit != "C" {
        return Err(NetError::new("parameters.T_0.unit", "T_0 is a temperature: its unit is \"C\""));
    }
    if ctx.oil.iter().any(|&o| o) {
        for k in ["rho", "c_p", "alpha_p"] {
            if !def.params.iter().any(|p| p.name == k) {
                return Err(NetError::new(
                    "parameters",
                    format!("missing `{k}`: a network with an oil node needs rho, c_p and alpha_p"),
                ));
            }
        }
    }
    Ok((table, followers, t0))
}

/// An oil-law parameter the file does not declare.
fn law_param(name: &str) -> ParamDecl {
    let (unit, doc) = law_key_spec(name).expect("an oil-law name");
    ParamDecl {
        name: name.to_string(),
        unit: unit.to_string(),
        doc: doc.to_string(),
        default: Default::Unset,
        min: None,
        max: None,
        min_exclusive: false,
        max_exclusive: false,
        declared: false,
    }
}

/// A declared parameter: its default and bounds (numbers or parameter
/// expressions), and the parameters its default depends on.
fn declared_param(p: &ParamDef, name: &str, params: usize, ctx: &mut Ctx) -> Result<(ParamDecl, Vec<usize>), NetError> {
    let key = format!("parameters.{name}");
    let mut deps = Vec::new();
    let default = match &p.value {
        NumOrExpr::Number(x) => Default::Number(*x),
        NumOrExpr::Expr(t) => {
            let poly = param_expr(ctx, &format!("{key}.value"), t, params, &mut deps)?;
            Default::Expr { text: t.clone(), poly }
        }
    };
    let mut bound_deps = Vec::new();
    let mut bound = |ctx: &mut Ctx, field: &str, v: &Option<NumOrExpr>| -> Result<Option<Bound>, NetError> {
        Ok(match v {
            None => None,
            Some(NumOrExpr::Number(x)) => Some(Bound::Number(*x)),
            Some(NumOrExpr::Expr(t)) => {
                let poly = param_expr(ctx, &format!("{key}.{field}"), t, params, &mut bound_deps)?;
                Some(Bound::Expr { text: t.clone(), poly })
            }
        })
    };
    let min = bound(ctx, "min", &p.min)?;
    let max = bound(ctx, "max", &p.max)?;
    let (min_exclusive, max_exclusive) = match p.exclusive.as_deref() {
        None => (false, false),
        Some("min") => (true, false),
        Some("max") => (false, true),
        Some("both") => (true, true),
        Some(other) => {
            return Err(NetError::new(
                format!("{key}.exclusive"),
                format!("{other:?}: must be \"min\", \"max\" or \"both\""),
            ))
        }
    };
    if (min_exclusive && min.is_none()) || (max_exclusive && max.is_none()) {
        return Err(NetError::new(format!("{key}.exclusive"), "names a bound the parameter does not give"));
    }
    let decl = ParamDecl {
        name: name.to_string(),
        unit: p.unit.clone(),
        doc: p.doc.clone(),
        default,
        min,
        max,
        min_exclusive,
        max_exclusive,
        declared: true,
    };
    Ok((decl, deps))
}

/// Boundaries' temperatures (no T(), no r()) into `ctx`, and their
/// pressures.
fn boundary_values(def: &NetworkDef, ctx: &mut Ctx) -> Result<Vec<Option<Poly>>, NetError> {
    for (i, b) in def.boundaries.iter().enumerate() {
        let p = ctx.rule_key(
            &format!("boundary.{}.temperature", b.id),
            &b.temperature,
            "a boundary temperature",
            STATE_RULES,
        )?;
        ctx.boundary_temp[i] = Some(p);
    }
    def.boundaries
        .iter()
        .map(|b| {
            b.pressure
                .as_ref()
                .map(|t| ctx.rule_key(&format!("boundary.{}.pressure", b.id), t, "a pressure", STATE_RULES))
                .transpose()
        })
        .collect()
}

fn prim(ctx: &Ctx, name: &str) -> PPoly {
    PPoly::prim(ctx.params[name] as u32)
}

/// Nodes: capacities, and an oil node's volume and pressure.
fn storage(def: &NetworkDef, ctx: &mut Ctx, checks: &mut Checks) -> Result<Storage, NetError> {
    let count = def.nodes.len();
    let mut capacity = Vec::with_capacity(count);
    let mut volume = vec![None; count];
    let mut pressure: Vec<Option<Poly>> = vec![None; count];
    for (k, nd) in def.nodes.iter().enumerate() {
        match &nd.kind {
            NodeKindDef::Oil { volume: v, pressure: pr } => {
                let key = format!("node.{}.volume", nd.id);
                let vp = ctx.rule_key(&key, v, "a volume", SIZE_RULES)?.as_param_only().expect("checked");
                let pp = ctx.rule_key(&format!("node.{}.pressure", nd.id), pr, "a pressure", STATE_RULES)?;
                capacity.push(prim(ctx, "rho").mul(&prim(ctx, "c_p")).mul(&vp));
                checks.positive.push((key, vp.clone()));
                volume[k] = Some(vp);
                pressure[k] = Some(pp);
            }
            NodeKindDef::Solid { capacity: c } => {
                let key = format!("node.{}.capacity", nd.id);
                let cp = ctx.rule_key(&key, c, "a capacity", SIZE_RULES)?.as_param_only().expect("checked");
                checks.positive.push((key, cp.clone()));
                capacity.push(cp);
            }
        }
    }
    Ok(Storage { capacity, volume, pressure })
}

/// The node or boundary `id` names, or an error at `key`.
fn end_at(ctx: &Ctx, key: String, id: &str) -> Result<End, NetError> {
    ctx.endpoint(id).ok_or_else(|| {
        let ids: Vec<&str> = ctx.nodes.keys().chain(ctx.boundaries.keys()).map(|s| s.as_str()).collect();
        NetError::new(key, format!("unknown node or boundary `{id}`{}", did_you_mean(id, ids)))
    })
}

/// The id of an end.
fn end_id(def: &NetworkDef, e: End) -> String {
    match e {
        End::Node(k) => def.nodes[k].id.clone(),
        End::Boundary(b) => def.boundaries[b].id.clone(),
    }
}

/// The flows: each moves enthalpy from its source into its target,
/// `rho*Q*[c_p*(T_j - T_k) + (1 - alpha_p*(T_j + T_k)/2)*dp/rho]`.
fn flows(
    def: &NetworkDef,
    ctx: &mut Ctx,
    storage: &Storage,
    boundary_pressure: &[Option<Poly>],
    eqs: &mut Equations,
) -> Result<(), NetError> {
    let pressure = &storage.pressure;
    let id_of = |e: End| end_id(def, e);
    let (rho_cp, half_alpha) = if ctx.oil.iter().any(|&o| o) {
        (prim(ctx, "rho").mul(&prim(ctx, "c_p")), prim(ctx, "alpha_p").scale(0.5))
    } else {
        (PPoly::zero(), PPoly::zero())
    };
    for (i, f) in def.flows.iter().enumerate() {
        let key = format!("flow[{}]", i + 1);
        let from = end_at(ctx, format!("{key}.from"), &f.from)?;
        let to = end_at(ctx, format!("{key}.to"), &f.to)?;
        if from == to {
            return Err(NetError::new(format!("{key}.to"), format!("`{}`: a flow's ends differ", f.to)));
        }
        for (end, field) in [(from, "from"), (to, "to")] {
            if let End::Node(k) = end {
                if !ctx.oil[k] {
                    return Err(NetError::new(
                        format!("{key}.{field}"),
                        format!("`{}` is a solid node: a solid node has no flows", id_of(end)),
                    ));
                }
            }
        }
        let q = ctx.rule_key(&format!("{key}.rate"), &f.rate, "a rate", VALUE_RULES)?;
        let pressure_of = |e: End| match e {
            End::Node(k) => pressure[k].clone(),
            End::Boundary(b) => boundary_pressure[b].clone(),
        };
        eqs.terms.push(TermInfo { kind: "flow", between: format!("{} -> {}", f.from, f.to), expr: f.rate.clone() });
        eqs.rates.push((format!("{key}.rate"), q.clone(), from, to));
        let End::Node(k) = to else { continue };
        let dp = match &f.drop {
            Some(t) => ctx.rule_key(&format!("{key}.drop"), t, "a pressure drop", VALUE_RULES)?,
            None => {
                let pj = pressure_of(from).ok_or_else(|| {
                    NetError::new(
                        format!("{key}.drop"),
                        format!(
                            "boundary `{}` has no pressure: give the flow a drop, or the boundary a pressure",
                            f.from
                        ),
                    )
                })?;
                pj.sub(pressure[k].as_ref().expect("an oil node's pressure"))
            }
        };
        let (tj, tk) = (ctx.temperature(from), Poly::temperature(k as u16));
        // rho*Q*[c_p*(T_j - T_k) + (1 - alpha_p*(T_j + T_k)/2)*dp/rho]
        let heat = q.mul(&tj.sub(&tk)).expect("no slopes").scale(&rho_cp);
        let qdp = q.mul(&dp).expect("no slopes");
        let throttle = qdp.sub(&qdp.mul(&tj.add(&tk)).expect("no slopes").scale(&half_alpha));
        eqs.eq[k] = eqs.eq[k].add(&heat).add(&throttle);
    }
    Ok(())
}

/// The conductances: `G*(T_b - T_a)` into `a`, the opposite into `b`.
fn conductances(def: &NetworkDef, ctx: &mut Ctx, eqs: &mut Equations) -> Result<(), NetError> {
    for (i, c) in def.conductances.iter().enumerate() {
        let key = format!("conductance[{}]", i + 1);
        let a = end_at(ctx, format!("{key}.a"), &c.a)?;
        let b = end_at(ctx, format!("{key}.b"), &c.b)?;
        if a == b {
            return Err(NetError::new(
                format!("{key}.b"),
                format!("`{}`: a conductance joins two different entries", c.b),
            ));
        }
        if matches!((a, b), (End::Boundary(_), End::Boundary(_))) {
            return Err(NetError::new(
                format!("{key}.b"),
                "a conductance between two boundaries: one end must be a node",
            ));
        }
        let g = ctx.rule_key(&format!("{key}.value"), &c.value, "a conductance value", VALUE_RULES)?;
        let (ta, tb) = (ctx.temperature(a), ctx.temperature(b));
        if let End::Node(k) = a {
            eqs.eq[k] = eqs.eq[k].add(&g.mul(&tb.sub(&ta)).expect("no slopes"));
        }
        if let End::Node(k) = b {
            eqs.eq[k] = eqs.eq[k].add(&g.mul(&ta.sub(&tb)).expect("no slopes"));
        }
        eqs.terms.push(TermInfo { kind: "conductance", between: format!("{} - {}", c.a, c.b), expr: c.value.clone() });
    }
    Ok(())
}

/// The heat sources, each into its node.
fn heats(def: &NetworkDef, ctx: &mut Ctx, eqs: &mut Equations) -> Result<(), NetError> {
    for (i, h) in def.heats.iter().enumerate() {
        let key = format!("heat[{}]", i + 1);
        let k = match end_at(ctx, format!("{key}.node"), &h.node)? {
            End::Node(k) => k,
            End::Boundary(_) => {
                return Err(NetError::new(
                    format!("{key}.node"),
                    format!("`{}` is a boundary: heat goes into a node", h.node),
                ))
            }
        };
        let p = ctx.rule_key(&format!("{key}.power"), &h.power, "a power", POWER_RULES)?;
        eqs.eq[k] = eqs.eq[k].add(&p);
        eqs.terms.push(TermInfo { kind: "heat", between: h.node.clone(), expr: h.power.clone() });
    }
    Ok(())
}

fn compression(ctx: &Ctx, storage: &Storage, eqs: &mut Equations) {
    // Compression: alpha_p*T_k*volume_k*dP_k/dt for every oil node.
    for k in 0..eqs.eq.len() {
        let (Some(v), Some(p)) = (&storage.volume[k], &storage.pressure[k]) else { continue };
        let dp = p.derivative().expect("a pressure has no slope");
        let c = prim(ctx, "alpha_p").mul(v);
        eqs.eq[k] = eqs.eq[k].add(&dp.mul(&Poly::temperature(k as u16)).expect("one slope").scale(&c));
    }
}

/// The signal basis: every monomial of the equations and the rates, the
/// constant first, then by slope, degree and columns.
fn signal_basis(columns: Vec<Column>, eq: &[Poly], rates: &[(String, Poly, End, End)]) -> Arc<SignalBasis> {
    let mut sigset: BTreeSet<Signal> = BTreeSet::new();
    sigset.insert(Signal::one());
    for p in eq.iter().chain(rates.iter().map(|r| &r.1)) {
        for m in p.0.keys() {
            sigset.insert(Signal { cols: m.cols.clone(), slope: m.slope });
        }
    }
    let mut signals: Vec<Signal> = sigset.into_iter().collect();
    signals.sort_by(|a, b| {
        (a.slope.is_some(), a.degree(), &a.cols, a.slope).cmp(&(b.slope.is_some(), b.degree(), &b.cols, b.slope))
    });
    Arc::new(SignalBasis { columns, signals })
}

/// The checks that need the values: every rate non-negative, and each oil
/// node's mass balance.
fn value_checks(
    def: &NetworkDef,
    ctx: &Ctx,
    basis: &SignalBasis,
    rates: &[(String, Poly, End, End)],
    sig_of: &dyn Fn(&Mono) -> usize,
    checks: &mut Checks,
) {
    let count = def.nodes.len();
    let mut balance: Vec<(Poly, Vec<PPoly>)> = vec![(Poly::zero(), Vec::new()); count];
    for (_, q, from, to) in rates {
        for (end, sign) in [(*to, 1.0), (*from, -1.0)] {
            if let End::Node(k) = end {
                balance[k].0 = balance[k].0.add(&q.scale(&PPoly::constant(sign)));
                balance[k].1.extend(q.0.values().cloned());
            }
        }
    }

    checks.rates = rates
        .iter()
        .map(|(key, q, _, _)| RateCheck {
            key: key.clone(),
            terms: q.without_ratios().0.iter().map(|(m, c)| (sig_of(m), c.clone())).collect(),
        })
        .collect();
    for (k, (res, scale)) in balance.into_iter().enumerate() {
        if !ctx.oil[k] || (res.is_zero() && scale.is_empty()) {
            continue;
        }
        let residual = res.0.iter().map(|(m, c)| (mono_words(m, basis, def), c.clone())).collect();
        checks.balance.push(BalanceCheck { node: def.nodes[k].id.clone(), residual, scale });
    }
}

/// A monomial of the channels and `r()` in words, for the mass-balance message.
fn mono_words(m: &Mono, basis: &SignalBasis, def: &NetworkDef) -> String {
    let mut parts: Vec<String> = m
        .cols
        .iter()
        .map(|&(c, k)| {
            let n = &basis.columns[c as usize].name;
            if k == 1 {
                n.clone()
            } else {
                format!("{n}^{k}")
            }
        })
        .collect();
    for (node, e) in &m.r {
        let id = &def.nodes[*node as usize].id;
        match e.as_constant() {
            Some(1.0) => parts.push(format!("r({id})")),
            Some(x) => parts.push(format!("r({id})^{x}")),
            None => parts.push(format!("r({id})^(...)")),
        }
    }
    if parts.is_empty() {
        "the constant part".into()
    } else {
        parts.join("*")
    }
}

/// A parameter-only expression of a parameter's value or bound, and the
/// parameters it uses (into `deps`).
fn param_expr(ctx: &mut Ctx, key: &str, text: &str, params: usize, deps: &mut Vec<usize>) -> Result<PPoly, NetError> {
    let (_, p) = ctx.expand_key(key, text, Mode::Params)?;
    let c = p.as_param_only().expect("parameter-only in Params mode");
    let used = ctx.prims.params_of(&c);
    deps.extend(used.into_iter().filter(|&u| u < params));
    Ok(c)
}

/// The parameters whose default is an expression, ordered so that each
/// follows only parameters before it; a cycle is an error.
fn order_followers(decls: &[ParamDecl], depends: &[Vec<usize>]) -> Result<Vec<usize>, NetError> {
    let is_follower = |i: usize| matches!(decls[i].default, Default::Expr { .. });
    let mut state = vec![0u8; decls.len()]; // 0 new, 1 visiting, 2 done
    let mut out = Vec::new();
    fn visit(
        i: usize,
        decls: &[ParamDecl],
        depends: &[Vec<usize>],
        state: &mut [u8],
        out: &mut Vec<usize>,
        path: &mut Vec<usize>,
        is_f: &dyn Fn(usize) -> bool,
    ) -> Result<(), NetError> {
        match state[i] {
            2 => return Ok(()),
            1 => {
                let start = path.iter().position(|&x| x == i).unwrap_or(0);
                let names: Vec<&str> =
                    path[start..].iter().chain(std::iter::once(&i)).map(|&x| decls[x].name.as_str()).collect();
                return Err(NetError::new(
                    format!("parameters.{}.value", decls[i].name),
                    format!("a cycle in the parameters' defaults: {}", names.join(" -> ")),
                ));
            }
            _ => {}
        }
        state[i] = 1;
        path.push(i);
        if is_f(i) {
            for &d in &depends[i] {
                visit(d, decls, depends, state, out, path, is_f)?;
            }
        }
        path.pop();
        state[i] = 2;
        if is_f(i) {
            out.push(i);
        }
        Ok(())
    }
    for i in 0..decls.len() {
        visit(i, decls, depends, &mut state, &mut out, &mut Vec::new(), &is_follower)?;
    }
    Ok(out)
}

/// The entries, coefficients and groups of node equations `eq` (watts),
/// with the runaway flows' rates.
fn structure(
    n: usize,
    basis: &Arc<SignalBasis>,
    eq: &[Poly],
    runaway: &[(String, Poly)],
    sig_of: &dyn Fn(&Mono) -> usize,
) -> Structure {
    // Groups: every product of r() powers of the equations and the rates.
    let mut gset: BTreeSet<Vec<(u16, PPoly)>> = BTreeSet::new();
    gset.insert(Vec::new());
    for p in eq.iter().chain(runaway.iter().map(|r| &r.1)) {
        for m in p.0.keys() {
            gset.insert(m.r.clone());
        }
    }
    let groups_r: Vec<Vec<(u16, PPoly)>> = gset.into_iter().collect();
    let gindex: HashMap<Vec<(u16, PPoly)>, usize> = groups_r.iter().cloned().enumerate().map(|(i, g)| (g, i)).collect();
    let rnodes: Vec<usize> =
        groups_r.iter().flatten().map(|(k, _)| *k as usize).collect::<BTreeSet<_>>().into_iter().collect();
    let groups = groups_r
        .iter()
        .map(|g| {
            g.iter()
                .map(|(k, e)| (rnodes.iter().position(|&r| r == *k as usize).expect("an r node"), e.clone()))
                .collect()
        })
        .collect();
    let mut slots: BTreeMap<(u16, u16, u16, u16), PPoly> = BTreeMap::new();
    for (k, p) in eq.iter().enumerate() {
        for (m, c) in &p.0 {
            debug_assert!(m.t.len() <= 1, "checked affine");
            // Column order: the constant term first, then the nodes.
            let col_key = m.t.first().map_or(0, |&j| j + 1);
            let key = (gindex[&m.r] as u16, k as u16, col_key, sig_of(m) as u16);
            let sum = slots.get(&key).map_or_else(|| c.clone(), |x| x.add(c));
            slots.insert(key, sum);
        }
    }
    let mut entries = Vec::with_capacity(slots.len());
    let mut coef = Vec::with_capacity(slots.len());
    for ((group, row, col_key, signal), c) in slots {
        if c.is_zero() {
            continue;
        }
        let col = if col_key == 0 { n as u16 } else { col_key - 1 };
        entries.push(Entry { group, row, col, signal });
        coef.push(c);
    }
    let runaway = runaway
        .iter()
        .map(|(label, q)| {
            let (terms, coef) = q.0.iter().map(|(m, c)| ((gindex[&m.r] as u16, sig_of(m) as u16), c.clone())).unzip();
            RunawayFlow { label: label.clone(), terms, coef }
        })
        .collect();
    let coef_set = PolySet::new(coef.iter().map(Some));
    let matrix_set = PolySet::new(entries.iter().zip(&coef).map(|(e, c)| ((e.col as usize) < n).then_some(c)));
    Structure { n, basis: basis.clone(), entries, coef, coef_set, matrix_set, rnodes, groups, runaway }
}
