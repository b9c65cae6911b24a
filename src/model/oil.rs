//! Temperature-dependent oil (MODEL.md, "Temperature-dependent oil"): the
//! ASTM D341 (Walther) viscosity law through two points, and the viscosity
//! ratio `r(T) = nu(T_ref)/nu(T)` that scales the pump's leakage, the
//! viscous share of its mechanical loss and the oil-side film coefficients.
//!
//! The model stays a sum of affine systems, each scaled by a factor of one
//! node's temperature:
//!
//! ```text
//!     dT/dt = sum_s sig_s(t) (A_s T + b_s)  +  sum_g phi_g(T_{n_g}) sum_s sig_s(t) (A_gs T + b_gs)
//! ```
//!
//! with `phi_g` one of `r`, `1/r`, `r^n_film` ([`Scale`]). The groups are
//! assembled by the same equations as the constant-property model
//! ([`crate::model`]); this module holds only the law and the factors.

use crate::model::params::{to_kelvin, Params};
use crate::model::schedule::Signals;
use crate::model::{apply, Affine, Matrix, COLS, MAX_NODES};
use std::f64::consts::LN_10;

/// Offset of the Walther law (mm^2/s).
pub const WALTHER_C: f64 = 0.7;

/// `log10(log10(nu + 0.7))`, the Walther transform of a viscosity.
pub fn walther(nu: f64) -> f64 {
    (nu + WALTHER_C).log10().log10()
}

/// The viscosity law of one oil: `log10(log10(nu + 0.7)) = a - b*log10(T)`
/// (nu in mm^2/s, T in kelvin), and the viscosity at `T_ref`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Viscosity {
    pub a: f64,
    pub b: f64,
    /// `nu(T_ref)` (mm^2/s).
    pub nu_ref: f64,
}

impl Viscosity {
    /// The law through `(T_nu1, nu_1)` and `(T_nu2, nu_2)` (C, mm^2/s),
    /// referred to `T_ref`, if the parameters name one.
    pub fn of(p: &Params) -> Option<Viscosity> {
        if !p.has_oil_law() {
            return None;
        }
        Some(Viscosity::through((to_kelvin(p.T_nu1), p.nu_1), (to_kelvin(p.T_nu2), p.nu_2), to_kelvin(p.T_ref)))
    }

    /// The law through two points (K, mm^2/s), with its reference at `t_ref_k`.
    pub fn through(p1: (f64, f64), p2: (f64, f64), t_ref_k: f64) -> Viscosity {
        let (w1, w2) = (walther(p1.1), walther(p2.1));
        let b = (w1 - w2) / (p2.0.log10() - p1.0.log10());
        let a = w1 + b * p1.0.log10();
        let mut v = Viscosity { a, b, nu_ref: 1.0 };
        v.nu_ref = v.nu(t_ref_k);
        v
    }

    /// Kinematic viscosity (mm^2/s) at `t_k` (K).
    #[inline(always)]
    pub fn nu(&self, t_k: f64) -> f64 {
        let w = self.a - self.b * t_k.log10();
        ((w * LN_10).exp() * LN_10).exp() - WALTHER_C
    }

    /// `r(T) = nu(T_ref)/nu(T)`, above 1 where the oil is hotter than `T_ref`.
    #[inline(always)]
    pub fn ratio(&self, t_k: f64) -> f64 {
        self.nu_ref / self.nu(t_k)
    }

    /// `d ln r / dT` at `t_k` (1/K).
    pub fn dln_ratio(&self, t_k: f64) -> f64 {
        let x = (self.a - self.b * t_k.log10()) * LN_10; // ln(10^w)
        let nu = self.nu(t_k);
        (nu + WALTHER_C) / nu * LN_10 * x.exp() * self.b / t_k
    }

    /// The temperature (K) at which the viscosity has fallen to `nu`, or
    /// infinity where the law never reaches it (at or below 0.3 mm^2/s,
    /// the law's floor).
    pub fn temperature_of(&self, nu: f64) -> f64 {
        if nu + WALTHER_C <= 1.0 {
            return f64::INFINITY;
        }
        10f64.powf((self.a - walther(nu)) / self.b)
    }
}

/// What a group's factor is, as a function of the ratio `r` at its node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    /// `r`: laminar leakage.
    Leakage,
    /// `1/r`: the viscous share of the mechanical loss.
    Viscous,
    /// `r^n_film`: an oil-side film coefficient.
    Film,
}

/// One group of terms scaled by a factor of one node's temperature.
#[derive(Clone, Debug, PartialEq)]
pub struct OilGroup {
    /// The node whose temperature sets the factor.
    pub node: usize,
    pub scale: Scale,
    /// The group's terms, at factor 1 (its own `oil` is `None`).
    pub sys: Affine,
}

/// Most groups of any model.
pub const MAX_GROUPS: usize = 5;

/// The temperature-dependent terms of one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct OilTerms {
    pub law: Viscosity,
    pub n_film: f64,
    pub groups: Vec<OilGroup>,
    /// The pump-outlet temperature (K) at which the leakage reaches the
    /// geometric flow (`Q_d <= 0`): `r(T) (1 - eta_v) = 1`.
    pub runaway_k: f64,
    /// The pump-outlet node.
    pub outlet: usize,
    /// The initial temperature of every node (K).
    pub t0_k: f64,
}

impl OilTerms {
    /// Each group's factor at state `t` (K), in group order; the ratio is
    /// computed once per node. The one form of the factors, for the
    /// reference step and the CPU kernel alike.
    #[inline(always)]
    pub fn factors(&self, t: &[f64]) -> [f64; MAX_GROUPS] {
        let mut out = [0.0; MAX_GROUPS];
        let mut r_at = [f64::NAN; MAX_NODES];
        for (g, grp) in self.groups.iter().enumerate() {
            let node = grp.node;
            if r_at[node].is_nan() {
                r_at[node] = self.law.ratio(t[node]);
            }
            out[g] = scale(grp.scale, r_at[node], self.n_film);
        }
        out
    }

    /// Whether state `t` has run away (`Q_d <= 0`).
    pub fn runaway(&self, t: &[f64]) -> bool {
        t[self.outlet] >= self.runaway_k
    }
}

/// A group's factor for ratio `r`.
#[inline(always)]
pub fn scale(s: Scale, r: f64, n_film: f64) -> f64 {
    match s {
        Scale::Leakage => r,
        Scale::Viscous => 1.0 / r,
        Scale::Film => r.powf(n_film),
    }
}

/// `dT/dt` of a system with oil terms at state `t` and signals `s`: the
/// constant-property part, then each group's part times its factor, in
/// group order (the order the CPU kernel adds them in).
pub fn rhs(aff: &Affine, oil: &OilTerms, s: &Signals, t: &[f64]) -> [f64; MAX_NODES] {
    let mut d = apply(&aff.eval(s), aff.n, t);
    let f = oil.factors(t);
    for (g, grp) in oil.groups.iter().enumerate() {
        let dg = apply(&grp.sys.eval(s), aff.n, t);
        for k in 0..aff.n {
            d[k] += f[g] * dg[k];
        }
    }
    d
}

/// The effective matrix at state `t`: every group's matrix times its
/// factor there (the frozen-coefficient system, `rhs = apply(this, t)`).
pub fn effective(aff: &Affine, oil: &OilTerms, s: &Signals, t: &[f64]) -> Matrix {
    let mut m = aff.eval(s);
    let f = oil.factors(t);
    for (g, grp) in oil.groups.iter().enumerate() {
        let mg = grp.sys.eval(s);
        for k in 0..aff.n {
            for j in 0..COLS {
                m[k][j] += f[g] * mg[k][j];
            }
        }
    }
    m
}

/// The Jacobian `d(dT/dt)/dT` at state `t` (its constant column zero): the
/// effective matrix plus, for each group, the derivative of its factor
/// times its part, in its node's column.
pub fn jacobian(aff: &Affine, oil: &OilTerms, s: &Signals, t: &[f64]) -> Matrix {
    let mut m = effective(aff, oil, s, t);
    let f = oil.factors(t);
    for (g, grp) in oil.groups.iter().enumerate() {
        let node = grp.node;
        let dln = oil.law.dln_ratio(t[node]);
        let dfactor = match grp.scale {
            Scale::Leakage => f[g] * dln,
            Scale::Viscous => -f[g] * dln,
            Scale::Film => oil.n_film * f[g] * dln,
        };
        let dg = apply(&grp.sys.eval(s), aff.n, t);
        for k in 0..aff.n {
            m[k][node] += dfactor * dg[k];
        }
    }
    for row in m.iter_mut() {
        row[MAX_NODES] = 0.0;
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn law_passes_through_its_points() {
        let v = Viscosity::through((to_kelvin(40.0), 14.0), (to_kelvin(100.0), 5.0), to_kelvin(40.0));
        assert!((v.nu(to_kelvin(40.0)) - 14.0).abs() < 1e-9);
        assert!((v.nu(to_kelvin(100.0)) - 5.0).abs() < 1e-9);
        assert!((v.ratio(to_kelvin(40.0)) - 1.0).abs() < 1e-12);
        assert!(v.ratio(to_kelvin(80.0)) > 1.0);
        let t = v.temperature_of(8.0);
        assert!((v.nu(t) - 8.0).abs() < 1e-9);
        assert_eq!(v.temperature_of(0.2), f64::INFINITY);
    }

    #[test]
    fn derivative_of_the_log_ratio() {
        let v = Viscosity::through((to_kelvin(-40.0), 500.0), (to_kelvin(100.0), 5.0), to_kelvin(40.0));
        for t in [240.0, 300.0, 350.0, 420.0] {
            let h = 1e-4;
            let fd = (v.ratio(t + h).ln() - v.ratio(t - h).ln()) / (2.0 * h);
            assert!((fd - v.dln_ratio(t)).abs() < 1e-6 * fd.abs(), "{t}: {fd} vs {}", v.dln_ratio(t));
        }
    }
}
