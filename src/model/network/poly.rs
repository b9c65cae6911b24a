//! The algebra a network file's expressions expand into (NETWORKS.md:
//! "a polynomial in the channels and in `T()` with coefficients that are
//! functions of the parameters and products of powers of `r()`").
//!
//! - [`PPoly`]: a coefficient, a polynomial in the parameter *primitives*
//!   (the parameters themselves, and opaque parameter-only functions such
//!   as `exp(a)`, `1/(a + b)` or `a^b`) with integer powers, negative ones
//!   included, in a canonical sorted form, so that `a*b - b*a` is exactly
//!   zero and two spellings of one coefficient are one.
//! - [`Poly`]: a sum of [`Mono`]s (a product of schedule columns, at most
//!   one column's slope, powers of `r()` at oil nodes with parameter
//!   exponents, and node temperatures `T()`), each times a [`PPoly`].
//!
//! Expansion happens once per network; a variant only evaluates the
//! coefficients ([`Prims::values`], [`PPoly::eval`]).

use std::cmp::Ordering;
use std::collections::{BTreeMap, HashMap};
use std::hash::{Hash, Hasher};

/// Index of a primitive: parameters first (`PrimId` = parameter index),
/// then the opaque functions in the order they were made.
pub type PrimId = u32;

/// A product of primitives with non-zero integer powers, sorted by primitive.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PMono(pub Vec<(PrimId, i32)>);

impl PMono {
    fn mul(&self, o: &PMono) -> PMono {
        let mut out = Vec::with_capacity(self.0.len() + o.0.len());
        let (mut i, mut j) = (0, 0);
        while i < self.0.len() || j < o.0.len() {
            match (self.0.get(i), o.0.get(j)) {
                (Some(&(a, pa)), Some(&(b, pb))) if a == b => {
                    if pa + pb != 0 {
                        out.push((a, pa + pb));
                    }
                    i += 1;
                    j += 1;
                }
                (Some(&(a, pa)), Some(&(b, _))) if a < b => {
                    out.push((a, pa));
                    i += 1;
                }
                (Some(_), Some(&(b, pb))) => {
                    out.push((b, pb));
                    j += 1;
                }
                (Some(&x), None) => {
                    out.push(x);
                    i += 1;
                }
                (None, Some(&x)) => {
                    out.push(x);
                    j += 1;
                }
                (None, None) => unreachable!(),
            }
        }
        PMono(out)
    }

    fn pow(&self, k: i32) -> PMono {
        if k == 0 {
            return PMono::default();
        }
        PMono(self.0.iter().map(|&(p, e)| (p, e * k)).collect())
    }
}

/// A coefficient: `sum c_i * m_i` over sorted distinct monomials, every
/// `c_i` non-zero. Compared and hashed by the bits of its numbers.
#[derive(Clone, Debug, Default)]
pub struct PPoly(pub Vec<(PMono, f64)>);

impl PartialEq for PPoly {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for PPoly {}
impl PartialOrd for PPoly {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for PPoly {
    fn cmp(&self, o: &Self) -> Ordering {
        let a = self.0.iter().map(|(m, c)| (m, c.to_bits()));
        let b = o.0.iter().map(|(m, c)| (m, c.to_bits()));
        a.cmp(b)
    }
}
impl Hash for PPoly {
    fn hash<H: Hasher>(&self, h: &mut H) {
        for (m, c) in &self.0 {
            m.hash(h);
            c.to_bits().hash(h);
        }
    }
}

impl PPoly {
    pub fn zero() -> PPoly {
        PPoly(Vec::new())
    }

    pub fn constant(c: f64) -> PPoly {
        if c == 0.0 {
            PPoly::zero()
        } else {
            PPoly(vec![(PMono::default(), c)])
        }
    }

    pub fn prim(p: PrimId) -> PPoly {
        PPoly(vec![(PMono(vec![(p, 1)]), 1.0)])
    }

    pub fn is_zero(&self) -> bool {
        self.0.is_empty()
    }

    /// Its value if it has no primitive.
    pub fn as_constant(&self) -> Option<f64> {
        match self.0.as_slice() {
            [] => Some(0.0),
            [(m, c)] if m.0.is_empty() => Some(*c),
            _ => None,
        }
    }

    fn from_map(m: BTreeMap<PMono, f64>) -> PPoly {
        PPoly(m.into_iter().filter(|(_, c)| *c != 0.0).collect())
    }

    pub fn add(&self, o: &PPoly) -> PPoly {
        let mut m: BTreeMap<PMono, f64> = self.0.iter().cloned().collect();
        for (k, c) in &o.0 {
            *m.entry(k.clone()).or_insert(0.0) += c;
        }
        PPoly::from_map(m)
    }

    pub fn neg(&self) -> PPoly {
        PPoly(self.0.iter().map(|(m, c)| (m.clone(), -c)).collect())
    }

    pub fn sub(&self, o: &PPoly) -> PPoly {
        self.add(&o.neg())
    }

    pub fn mul(&self, o: &PPoly) -> PPoly {
        let mut m: BTreeMap<PMono, f64> = BTreeMap::new();
        for (a, ca) in &self.0 {
            for (b, cb) in &o.0 {
                *m.entry(a.mul(b)).or_insert(0.0) += ca * cb;
            }
        }
        PPoly::from_map(m)
    }

    pub fn scale(&self, k: f64) -> PPoly {
        self.mul(&PPoly::constant(k))
    }

    /// The single term `c * m`, if it is one.
    pub fn single(&self) -> Option<(&PMono, f64)> {
        match self.0.as_slice() {
            [(m, c)] => Some((m, *c)),
            _ => None,
        }
    }

    /// The primitives it uses.
    pub fn prims(&self, out: &mut Vec<PrimId>) {
        for (m, _) in &self.0 {
            out.extend(m.0.iter().map(|&(p, _)| p));
        }
    }

    /// Its value for primitive values `v`: each term `c * prod v_p^e`,
    /// summed in the canonical order.
    pub fn eval(&self, v: &[f64]) -> f64 {
        let mut acc = 0.0;
        for (m, c) in &self.0 {
            let mut t = *c;
            for &(p, e) in &m.0 {
                t *= powi(v[p as usize], e);
            }
            acc += t;
        }
        acc
    }
}

/// A list of coefficients compiled for evaluation: [`PPoly::eval`] of
/// each to the bit, in half the time on the hot day's 53 coefficients
/// (they are about half of a variant's system). Each distinct (primitive, power) pair is
/// raised once; the terms are grouped by their number of factors, so that
/// each group's products run in a loop of known length without a branch
/// on the count, each term's factors multiplied in the same order as
/// [`PPoly::eval`] does; each polynomial then sums its terms in its own
/// order, from 0.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolySet {
    /// The distinct (primitive, power) pairs of the factors.
    pairs: Vec<(PrimId, i32)>,
    groups: Vec<TermGroup>,
    /// Per polynomial, the end of its terms (numbered polynomial by
    /// polynomial, each in its order).
    ends: Vec<u32>,
}

/// The terms of a [`PolySet`] with `k` factors each: their numbers, their
/// constants and their factors (`k` indices into the pairs a term).
#[derive(Clone, Debug, Default, PartialEq)]
struct TermGroup {
    k: usize,
    term: Vec<u32>,
    c: Vec<f64>,
    factors: Vec<u32>,
}

impl PolySet {
    /// Scratch values a [`PolySet::eval_into`] keeps on the stack (more go
    /// to the heap).
    const STACK: usize = 256;

    /// The set of `polys`, where `None` is the zero polynomial (its value
    /// is 0).
    pub fn new<'p>(polys: impl IntoIterator<Item = Option<&'p PPoly>>) -> PolySet {
        let mut set = PolySet::default();
        let mut by_k: BTreeMap<usize, TermGroup> = BTreeMap::new();
        let mut index: HashMap<(PrimId, i32), u32> = HashMap::new();
        let mut nterm = 0u32;
        for p in polys {
            for (m, c) in p.map_or(&[][..], |p| &p.0) {
                let factors = m.0.iter().map(|pe| {
                    *index.entry(*pe).or_insert_with(|| {
                        set.pairs.push(*pe);
                        set.pairs.len() as u32 - 1
                    })
                });
                let g = by_k.entry(m.0.len()).or_insert_with(|| TermGroup { k: m.0.len(), ..TermGroup::default() });
                g.term.push(nterm);
                g.c.push(*c);
                g.factors.extend(factors);
                nterm += 1;
            }
            set.ends.push(nterm);
        }
        set.groups = by_k.into_values().collect();
        set
    }

    /// Each polynomial's value for primitive values `v` into `out` (one
    /// value a polynomial): [`PPoly::eval`] of each, to the bit.
    pub fn eval_into(&self, v: &[f64], out: &mut [f64]) {
        assert_eq!(out.len(), self.ends.len(), "one value a polynomial");
        let nterm = self.ends.last().map_or(0, |&e| e as usize);
        let (mut pv_stack, mut tv_stack) = ([0.0; Self::STACK], [0.0; Self::STACK]);
        let (mut pv_heap, mut tv_heap) = (Vec::new(), Vec::new());
        let pv = scratch(&mut pv_stack, &mut pv_heap, self.pairs.len());
        let tv = scratch(&mut tv_stack, &mut tv_heap, nterm);
        for (x, &(p, e)) in pv.iter_mut().zip(&self.pairs) {
            *x = powi(v[p as usize], e);
        }
        for g in &self.groups {
            match g.k {
                0 => products::<0>(g, pv, tv),
                1 => products::<1>(g, pv, tv),
                2 => products::<2>(g, pv, tv),
                3 => products::<3>(g, pv, tv),
                4 => products::<4>(g, pv, tv),
                5 => products::<5>(g, pv, tv),
                6 => products::<6>(g, pv, tv),
                7 => products::<7>(g, pv, tv),
                8 => products::<8>(g, pv, tv),
                k => {
                    for ((&t, &c), f) in g.term.iter().zip(&g.c).zip(g.factors.chunks_exact(k)) {
                        tv[t as usize] = f.iter().fold(c, |x, &i| x * pv[i as usize]);
                    }
                }
            }
        }
        let mut start = 0;
        for (o, &end) in out.iter_mut().zip(&self.ends) {
            *o = tv[start..end as usize].iter().fold(0.0, |acc, &x| acc + x);
            start = end as usize;
        }
    }
}

/// The first `n` values of `stack`, or of `heap` (resized) where `n` is
/// more than `stack` holds.
fn scratch<'s>(stack: &'s mut [f64], heap: &'s mut Vec<f64>, n: usize) -> &'s mut [f64] {
    if n <= stack.len() {
        &mut stack[..n]
    } else {
        heap.resize(n, 0.0);
        heap
    }
}

/// The value of each term of `g`, which has `K` factors each, into `tv`:
/// `c`, times each factor's power in order (as [`PPoly::eval`]).
#[inline(always)]
fn products<const K: usize>(g: &TermGroup, pv: &[f64], tv: &mut [f64]) {
    if K == 0 {
        for (&t, &c) in g.term.iter().zip(&g.c) {
            tv[t as usize] = c;
        }
        return;
    }
    for ((&t, &c), f) in g.term.iter().zip(&g.c).zip(g.factors.chunks_exact(K.max(1))) {
        let mut x = c;
        for &i in &f[..K] {
            x *= pv[i as usize];
        }
        tv[t as usize] = x;
    }
}

/// `x^e` for an integer `e`, by repeated multiplication (exact for the
/// small powers of the models; `1/x^|e|` for a negative one).
pub fn powi(x: f64, e: i32) -> f64 {
    match e {
        1 => x,
        2 => x * x,
        -1 => 1.0 / x,
        _ if e > 0 => x.powi(e),
        _ => 1.0 / x.powi(-e),
    }
}

/// The opaque functions of the parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Func {
    Exp,
    Ln,
    Log10,
    Sqrt,
    Abs,
    Min,
    Max,
}

impl Func {
    pub fn of(name: &str) -> Option<Func> {
        Some(match name {
            "exp" => Func::Exp,
            "ln" => Func::Ln,
            "log10" => Func::Log10,
            "sqrt" => Func::Sqrt,
            "abs" => Func::Abs,
            "min" => Func::Min,
            "max" => Func::Max,
            _ => return None,
        })
    }
}

/// A primitive of the coefficients.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum PrimKind {
    /// Parameter `i` of the table (kelvin for a temperature).
    Param(usize),
    /// A function of parameter-only arguments.
    Func(Func, Vec<PPoly>),
    /// `1 / p` of a coefficient that is not a single term.
    Recip(PPoly),
    /// `base ^ exponent`, both parameter-only, not an integer power.
    Pow(PPoly, PPoly),
}

/// The primitives of one network: its parameters, then every opaque
/// function its expressions made (each after the primitives it uses).
#[derive(Clone, Debug, Default)]
pub struct Prims {
    pub kinds: Vec<PrimKind>,
    index: HashMap<PrimKind, PrimId>,
}

impl Prims {
    /// The primitives of `params` parameters.
    pub fn new(params: usize) -> Prims {
        let mut p = Prims::default();
        for i in 0..params {
            p.intern(PrimKind::Param(i));
        }
        p
    }

    /// The id of a primitive, made if new.
    pub fn intern(&mut self, k: PrimKind) -> PrimId {
        if let Some(&id) = self.index.get(&k) {
            return id;
        }
        let id = self.kinds.len() as PrimId;
        self.kinds.push(k.clone());
        self.index.insert(k, id);
        id
    }

    /// `1 / p`: exact where `p` is one term, else an opaque reciprocal.
    /// None where `p` is zero.
    pub fn recip(&mut self, p: &PPoly) -> Option<PPoly> {
        if p.is_zero() {
            return None;
        }
        if let Some((m, c)) = p.single() {
            return Some(PPoly(vec![(m.pow(-1), 1.0 / c)]));
        }
        Some(PPoly::prim(self.intern(PrimKind::Recip(p.clone()))))
    }

    /// `base ^ exp` for parameter-only `base` and `exp`: an exact integer
    /// power where `exp` is an integer constant, else opaque.
    pub fn pow(&mut self, base: &PPoly, exp: &PPoly) -> Option<PPoly> {
        if let Some(e) = exp.as_constant() {
            if e.fract() == 0.0 && e.abs() <= 64.0 {
                return self.powi(base, e as i32);
            }
        }
        if let Some(b) = base.as_constant() {
            if let Some(e) = exp.as_constant() {
                return Some(PPoly::constant(b.powf(e)));
            }
        }
        Some(PPoly::prim(self.intern(PrimKind::Pow(base.clone(), exp.clone()))))
    }

    /// `base ^ k` for an integer `k` (None: 0 to a negative power).
    pub fn powi(&mut self, base: &PPoly, k: i32) -> Option<PPoly> {
        if k == 0 {
            return Some(PPoly::constant(1.0));
        }
        if let Some((m, c)) = base.single() {
            return Some(PPoly(vec![(m.pow(k), powi(c, k))]));
        }
        let mut out = PPoly::constant(1.0);
        for _ in 0..k.unsigned_abs() {
            out = out.mul(base);
        }
        if k < 0 {
            self.recip(&out)
        } else {
            Some(out)
        }
    }

    /// A function of parameter-only arguments; folded where they are numbers.
    pub fn func(&mut self, f: Func, args: Vec<PPoly>) -> PPoly {
        if let Some(c) = args.iter().map(|a| a.as_constant()).collect::<Option<Vec<f64>>>() {
            return PPoly::constant(apply_func(f, &c));
        }
        PPoly::prim(self.intern(PrimKind::Func(f, args)))
    }

    /// The parameters `p` depends on, through its opaque primitives too.
    pub fn params_of(&self, p: &PPoly) -> std::collections::BTreeSet<usize> {
        let mut out = std::collections::BTreeSet::new();
        let mut todo = Vec::new();
        p.prims(&mut todo);
        while let Some(id) = todo.pop() {
            match &self.kinds[id as usize] {
                PrimKind::Param(i) => {
                    out.insert(*i);
                }
                PrimKind::Func(_, args) => args.iter().for_each(|a| a.prims(&mut todo)),
                PrimKind::Recip(q) => q.prims(&mut todo),
                PrimKind::Pow(b, e) => {
                    b.prims(&mut todo);
                    e.prims(&mut todo);
                }
            }
        }
        out
    }

    /// Every primitive's value, given the parameters' (the opaque ones
    /// computed in order, each from those before it).
    pub fn values(&self, params: &[f64]) -> Vec<f64> {
        let mut v = params.to_vec();
        self.extend_values(&mut v);
        v
    }

    /// [`Prims::values`] in place: `v` holds the parameters' values (the
    /// first primitives); the opaque ones are appended.
    pub fn extend_values(&self, v: &mut Vec<f64>) {
        v.reserve(self.kinds.len().saturating_sub(v.len()));
        for k in &self.kinds[v.len()..] {
            let x = match k {
                PrimKind::Param(i) => v[*i],
                PrimKind::Func(f, args) => {
                    let a: Vec<f64> = args.iter().map(|p| p.eval(v)).collect();
                    apply_func(*f, &a)
                }
                PrimKind::Recip(p) => 1.0 / p.eval(v),
                PrimKind::Pow(b, e) => b.eval(v).powf(e.eval(v)),
            };
            v.push(x);
        }
    }
}

fn apply_func(f: Func, a: &[f64]) -> f64 {
    match f {
        Func::Exp => a[0].exp(),
        Func::Ln => a[0].ln(),
        Func::Log10 => a[0].log10(),
        Func::Sqrt => a[0].sqrt(),
        Func::Abs => a[0].abs(),
        Func::Min => a.iter().copied().fold(f64::INFINITY, f64::min),
        Func::Max => a.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    }
}

/// One monomial of a [`Poly`]: schedule columns with their powers, at most
/// one column's slope, powers of `r()` at oil nodes (parameter
/// exponents), and node temperatures (sorted, with repetition).
#[derive(Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Mono {
    pub cols: Vec<(u16, u16)>,
    pub slope: Option<u16>,
    pub r: Vec<(u16, PPoly)>,
    pub t: Vec<u16>,
}

impl Mono {
    /// The product of two monomials; None where it has two slopes (a
    /// product of two pressure derivatives, which no term makes).
    fn mul(&self, o: &Mono) -> Option<Mono> {
        let slope = match (self.slope, o.slope) {
            (Some(_), Some(_)) => return None,
            (a, b) => a.or(b),
        };
        let mut cols: BTreeMap<u16, u16> = self.cols.iter().copied().collect();
        for &(c, p) in &o.cols {
            *cols.entry(c).or_insert(0) += p;
        }
        let mut r: BTreeMap<u16, PPoly> = self.r.iter().cloned().collect();
        for (n, e) in &o.r {
            let sum = r.get(n).map_or_else(|| e.clone(), |x| x.add(e));
            r.insert(*n, sum);
        }
        let mut t = self.t.clone();
        t.extend(&o.t);
        t.sort_unstable();
        Some(Mono {
            cols: cols.into_iter().collect(),
            slope,
            r: r.into_iter().filter(|(_, e)| !e.is_zero()).collect(),
            t,
        })
    }

    /// Whether it has a schedule column or a slope.
    pub fn has_channel(&self) -> bool {
        !self.cols.is_empty() || self.slope.is_some()
    }

    /// The same monomial with every `r()` at 1.
    pub fn without_r(&self) -> Mono {
        Mono { r: Vec::new(), ..self.clone() }
    }
}

/// A polynomial: monomials with non-zero coefficients.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Poly(pub BTreeMap<Mono, PPoly>);

impl Poly {
    pub fn zero() -> Poly {
        Poly(BTreeMap::new())
    }

    /// A parameter-only coefficient.
    pub fn coef(c: PPoly) -> Poly {
        Poly::term(Mono::default(), c)
    }

    pub fn constant(c: f64) -> Poly {
        Poly::coef(PPoly::constant(c))
    }

    pub fn term(m: Mono, c: PPoly) -> Poly {
        let mut p = BTreeMap::new();
        if !c.is_zero() {
            p.insert(m, c);
        }
        Poly(p)
    }

    /// Schedule column `c`.
    pub fn column(c: u16) -> Poly {
        Poly::term(Mono { cols: vec![(c, 1)], ..Mono::default() }, PPoly::constant(1.0))
    }

    /// `T(node)`.
    pub fn temperature(node: u16) -> Poly {
        Poly::term(Mono { t: vec![node], ..Mono::default() }, PPoly::constant(1.0))
    }

    /// `r(node)`.
    pub fn ratio(node: u16) -> Poly {
        Poly::term(Mono { r: vec![(node, PPoly::constant(1.0))], ..Mono::default() }, PPoly::constant(1.0))
    }

    pub fn is_zero(&self) -> bool {
        self.0.is_empty()
    }

    pub fn add(&self, o: &Poly) -> Poly {
        let mut m = self.0.clone();
        for (k, c) in &o.0 {
            let sum = m.get(k).map_or_else(|| c.clone(), |x| x.add(c));
            if sum.is_zero() {
                m.remove(k);
            } else {
                m.insert(k.clone(), sum);
            }
        }
        Poly(m)
    }

    pub fn neg(&self) -> Poly {
        Poly(self.0.iter().map(|(k, c)| (k.clone(), c.neg())).collect())
    }

    pub fn sub(&self, o: &Poly) -> Poly {
        self.add(&o.neg())
    }

    /// The product; None where a term would hold two slopes.
    pub fn mul(&self, o: &Poly) -> Option<Poly> {
        let mut out = Poly::zero();
        for (a, ca) in &self.0 {
            for (b, cb) in &o.0 {
                out = out.add(&Poly::term(a.mul(b)?, ca.mul(cb)));
            }
        }
        Some(out)
    }

    /// Every coefficient times `k`.
    pub fn scale(&self, k: &PPoly) -> Poly {
        Poly(self.0.iter().map(|(m, c)| (m.clone(), c.mul(k))).filter(|(_, c)| !c.is_zero()).collect())
    }

    /// `self^k` by repeated multiplication.
    pub fn pow(&self, k: u32) -> Option<Poly> {
        let mut out = Poly::constant(1.0);
        for _ in 0..k {
            out = out.mul(self)?;
        }
        Some(out)
    }

    /// The coefficient, where there is nothing but one.
    pub fn as_param_only(&self) -> Option<PPoly> {
        match self.0.len() {
            0 => Some(PPoly::zero()),
            1 => {
                let (m, c) = self.0.iter().next()?;
                (*m == Mono::default()).then(|| c.clone())
            }
            _ => None,
        }
    }

    /// `c * prod r^e`, where it is one term with no channel and no `T()`.
    pub fn as_ratio_product(&self) -> Option<(Vec<(u16, PPoly)>, PPoly)> {
        match self.0.len() {
            1 => {
                let (m, c) = self.0.iter().next()?;
                (!m.has_channel() && m.t.is_empty()).then(|| (m.r.clone(), c.clone()))
            }
            _ => None,
        }
    }

    /// The largest temperature degree of a term.
    pub fn t_degree(&self) -> usize {
        self.0.keys().map(|m| m.t.len()).max().unwrap_or(0)
    }

    pub fn has_channel(&self) -> bool {
        self.0.keys().any(|m| m.has_channel())
    }

    pub fn has_ratio(&self) -> bool {
        self.0.keys().any(|m| !m.r.is_empty())
    }

    /// The time derivative along the schedule: `d(prod c_i^k_i)/dt =
    /// sum_i k_i c_i^(k_i - 1) slope_i prod_{j != i} c_j^k_j`. None where
    /// a term already holds a slope (no term is differentiated twice).
    pub fn derivative(&self) -> Option<Poly> {
        let mut out = Poly::zero();
        for (m, c) in &self.0 {
            if m.slope.is_some() {
                return None;
            }
            for (i, &(col, k)) in m.cols.iter().enumerate() {
                let mut cols = m.cols.clone();
                if k == 1 {
                    cols.remove(i);
                } else {
                    cols[i].1 = k - 1;
                }
                let d = Mono { cols, slope: Some(col), ..m.clone() };
                out = out.add(&Poly::term(d, c.scale(k as f64)));
            }
        }
        Some(out)
    }

    /// The polynomial with every `r()` at 1 (the oil law off).
    pub fn without_ratios(&self) -> Poly {
        let mut out = Poly::zero();
        for (m, c) in &self.0 {
            out = out.add(&Poly::term(m.without_r(), c.clone()));
        }
        out
    }

    /// The part whose `T()` is exactly `t` (a sorted multiset), `T()` removed.
    pub fn part_with_t(&self, t: &[u16]) -> Poly {
        let mut out = Poly::zero();
        for (m, c) in &self.0 {
            if m.t == t {
                out = out.add(&Poly::term(Mono { t: Vec::new(), ..m.clone() }, c.clone()));
            }
        }
        out
    }

    /// Substitute, for each `T(node)` with `Some(p)` in `sub`, the
    /// polynomial `p` (a boundary's temperature).
    pub fn substitute_t(&self, sub: &[Option<Poly>]) -> Option<Poly> {
        let mut out = Poly::zero();
        for (m, c) in &self.0 {
            let mut term = Poly::term(Mono { t: Vec::new(), ..m.clone() }, c.clone());
            for &k in &m.t {
                let f = match &sub[k as usize] {
                    Some(p) => p.clone(),
                    None => Poly::temperature(k),
                };
                term = term.mul(&f)?;
            }
            out = out.add(&term);
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_forms_cancel() {
        let (a, b) = (PPoly::prim(0), PPoly::prim(1));
        assert!(a.mul(&b).sub(&b.mul(&a)).is_zero());
        let one_minus = PPoly::constant(1.0).sub(&a);
        assert_eq!(one_minus.add(&a), PPoly::constant(1.0));
        let mut pr = Prims::new(2);
        let inv = pr.recip(&a.mul(&b)).unwrap();
        assert_eq!(inv.mul(&a).mul(&b), PPoly::constant(1.0));
        // 1/(a + b) is opaque, and the same primitive twice.
        let s = a.add(&b);
        assert_eq!(pr.recip(&s), pr.recip(&s));
        assert_eq!(pr.kinds.len(), 3);
        let v = pr.values(&[2.0, 3.0]);
        assert_eq!(v[2], 0.2);
    }

    /// Polynomials of every factor count from 0 to 11 (past the set's
    /// unrolled counts), negative and repeated powers, values of wide
    /// magnitude (so that another order of the products or the sums
    /// would change bits), zero polynomials, and sets past the stack's
    /// scratch: the set gives each polynomial's own value to the bit.
    #[test]
    fn a_poly_set_evaluates_each_polynomial_to_the_bit() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move |m: u64| {
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            (seed >> 33) % m
        };
        let v: Vec<f64> = (0..16)
            .map(|i| (1.0 + i as f64 * 0.37) * if i % 3 == 0 { -1e-3 } else { 7.3 } * 10f64.powi(i % 5))
            .collect();
        for (count, max_terms) in [(40, 12), (120, 9)] {
            let polys: Vec<Option<PPoly>> = (0..count)
                .map(|_| {
                    (next(7) != 0).then(|| {
                        let terms = (0..next(max_terms))
                            .map(|_| {
                                let mut prims: Vec<u32> = (0..16).collect();
                                let k = next(12) as usize;
                                let mut factors: Vec<(PrimId, i32)> = (0..k)
                                    .map(|_| {
                                        let p = prims.remove(next(prims.len() as u64) as usize);
                                        (p, [-2, -1, 1, 1, 1, 2, 3][next(7) as usize])
                                    })
                                    .collect();
                                factors.sort();
                                (PMono(factors), (next(2000) as f64 - 1000.0) / 7.0)
                            })
                            .collect();
                        PPoly(terms)
                    })
                })
                .collect();
            let set = PolySet::new(polys.iter().map(Option::as_ref));
            let mut got = vec![0.0; count];
            set.eval_into(&v, &mut got);
            for (p, g) in polys.iter().zip(&got) {
                let want = p.as_ref().map_or(0.0, |p| p.eval(&v));
                assert_eq!(g.to_bits(), want.to_bits(), "{p:?}");
            }
            let nterm: usize = polys.iter().flatten().map(|p| p.0.len()).sum();
            assert_eq!(nterm > PolySet::STACK, count == 120, "the heap's scratch is exercised: {nterm} terms");
        }
    }

    #[test]
    fn polynomials_multiply_and_differentiate() {
        // (c0 * T(1) + 2) * c0  ->  c0^2 T(1) + 2 c0;  d/dt -> 2 c0 s0 T(1) + 2 s0
        let p = Poly::column(0).mul(&Poly::temperature(1)).unwrap().add(&Poly::constant(2.0));
        let q = p.mul(&Poly::column(0)).unwrap();
        assert_eq!(q.0.len(), 2);
        assert_eq!(q.t_degree(), 1);
        let d = q.derivative().unwrap();
        assert_eq!(d.0.len(), 2);
        for (m, c) in &d.0 {
            assert_eq!(m.slope, Some(0));
            assert_eq!(c.as_constant(), Some(2.0));
        }
        let r = Poly::ratio(3).mul(&Poly::ratio(3)).unwrap();
        let (rs, _) = r.as_ratio_product().unwrap();
        assert_eq!(rs[0].1.as_constant(), Some(2.0));
        assert_eq!(r.without_ratios(), Poly::constant(1.0));
    }
}
