//! Temperature-dependent oil (MODEL.md, "Temperature-dependent oil"): the
//! ASTM D341 (Walther) viscosity law through two points, and the viscosity
//! ratio `r(T) = nu(T_ref)/nu(T)` that scales the pump's leakage, the
//! viscous share of its mechanical loss and the oil-side film coefficients.
//!
//! The model stays a sum of affine systems, each scaled by a group factor,
//! a product of powers of the ratios at oil nodes (the network compiler's
//! groups, [`crate::model::network::Structure`]):
//!
//! ```text
//!     dT/dt = sum_g phi_g(T) sum_s sig_s(t) (A_gs T + b_gs),   phi_g = prod_i r(T_i)^e_gi
//! ```
//!
//! This module holds only the law, the factors and the runaway rule.

use crate::model::network::Structure;
use crate::model::params::{to_kelvin, Params};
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
        let v = |k: &str| p.value(k);
        Some(Viscosity::through(
            (to_kelvin(v("T_nu1")), v("nu_1")),
            (to_kelvin(v("T_nu2")), v("nu_2")),
            to_kelvin(v("T_ref")),
        ))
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

    /// Kinematic viscosity (mm^2/s) at `t_k` (K):
    /// `10^(10^(a - b log10 T)) - 0.7`, written as
    /// `exp(exp(a ln10 - b ln T) ln10) - 0.7` with the branch-free
    /// [`exp_poly`] and [`ln_poly`], so that a block of lanes computes it
    /// with vector instructions and the same bits as one variant.
    #[inline(always)]
    pub fn nu(&self, t_k: f64) -> f64 {
        exp_poly(exp_poly(self.a * LN_10 - self.b * ln_poly(t_k)) * LN_10) - WALTHER_C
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

/// `f(x)`, or the value kept in `last` where `x` is the same number, to
/// the bit, as the one it was computed for: a pure function's repeated
/// evaluations skipped, with the same result.
#[inline]
pub fn memo(last: &mut Option<(u64, f64)>, x: f64, f: impl FnOnce(f64) -> f64) -> f64 {
    match *last {
        Some((bits, v)) if bits == x.to_bits() => v,
        _ => {
            let v = f(x);
            *last = Some((x.to_bits(), v));
            v
        }
    }
}

/// `sum_k c_k x^k` for 14 coefficients by Estrin's scheme.
#[inline(always)]
fn estrin7(x: f64, c: &[f64; 14]) -> f64 {
    let x2 = x * x;
    let x4 = x2 * x2;
    let x8 = x4 * x4;
    let q: [f64; 7] = std::array::from_fn(|i| c[2 * i] + c[2 * i + 1] * x);
    let s0 = q[0] + q[1] * x2;
    let s1 = q[2] + q[3] * x2;
    let s2 = q[4] + q[5] * x2;
    let t0 = s0 + s1 * x4;
    let t1 = s2 + q[6] * x4;
    t0 + t1 * x8
}

/// `e^x` to about 1 ulp for `|x| < 700` (clamped beyond), without a branch:
/// `x = n ln2 + r` with `|r| <= ln2/2`, the Taylor polynomial of degree 13
/// (remainder below 2e-17), scaled by `2^n` through the exponent bits. Plain multiplies and adds (no fused operations), so every
/// instruction set gives the same bits.
#[inline(always)]
pub fn exp_poly(x: f64) -> f64 {
    // ln 2 split (fdlibm): the high part has 32 zero low bits, so n*LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // 1.5 * 2^52: adding and subtracting it rounds to an integer (to
    // nearest, ties to even), and the sum holds that integer in its low
    // mantissa bits; no float-integer conversion, so the lanes vectorise
    // without AVX-512DQ.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-700.0, 700.0);
    let big = x * std::f64::consts::LOG2_E + SHIFTER;
    let n = big - SHIFTER;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // sum r^k/k!, k <= 13, by Estrin's scheme: pairs, then powers r^2, r^4,
    // r^8 (a dependency chain of 8 operations instead of Horner's 26).
    const C: [f64; 14] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    let p = estrin7(r, &C);
    // 2^n: the low bits of `big + 1023` (n + 1023 in 1..2047) moved into
    // the exponent field.
    p * f64::from_bits((big + 1023.0).to_bits() << 52)
}

/// `ln x` to about 1 ulp for normal positive `x`, without a branch:
/// `x = m 2^e` with `m` in `[sqrt(1/2), sqrt(2))`, `ln m = 2 atanh(s)`,
/// `s = (m - 1)/(m + 1)`, `|s| < 0.172`, by its odd series to `s^27`
/// (remainder below 1e-21). Plain multiplies and adds, as [`exp_poly`].
#[inline(always)]
pub fn ln_poly(x: f64) -> f64 {
    let bits = x.to_bits();
    // Exponent relative to [sqrt(1/2), sqrt(2)): shift the mantissa by
    // the bits of sqrt(1/2) so that m lands in that interval.
    const SQRT_HALF_BITS: u64 = 0x3fe6_a09e_667f_3bcd;
    let e = (bits.wrapping_sub(SQRT_HALF_BITS) as i64) >> 52;
    let m = f64::from_bits(bits.wrapping_sub((e as u64) << 52));
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    // sum s2^j/(2j+1), j <= 13 (Estrin's scheme, as exp_poly).
    const C: [f64; 14] = [
        1.0,
        1.0 / 3.0,
        1.0 / 5.0,
        1.0 / 7.0,
        1.0 / 9.0,
        1.0 / 11.0,
        1.0 / 13.0,
        1.0 / 15.0,
        1.0 / 17.0,
        1.0 / 19.0,
        1.0 / 21.0,
        1.0 / 23.0,
        1.0 / 25.0,
        1.0 / 27.0,
    ];
    let p = estrin7(s2, &C);
    // e as f64 through the same shifter (|e| < 1100).
    let ef = f64::from_bits(0x4338_0000_0000_0000u64.wrapping_add(e as u64)) - 6_755_399_441_055_744.0;
    2.0 * s * p + ef * std::f64::consts::LN_2
}

/// `r^e`: exactly `r` for `e = 1`, `1/r` for `e = -1`, `1` for `e = 0`,
/// else `exp(e ln r)` with the branch-free [`exp_poly`] and [`ln_poly`].
/// The one form of a factor: the CPU kernel does these operations lane by
/// lane, the reference per variant.
#[inline(always)]
pub fn power(r: f64, e: f64) -> f64 {
    if e == 1.0 {
        r
    } else if e == -1.0 {
        1.0 / r
    } else if e == 0.0 {
        1.0
    } else {
        exp_poly(e * ln_poly(r))
    }
}

/// The temperature-dependent terms of one variant: its law, each group's
/// exponents (per factor of [`Structure::groups`]) and the coefficients of
/// the flows that can run away.
#[derive(Clone, Debug, PartialEq)]
pub struct OilTerms {
    pub law: Viscosity,
    /// `exponents[g][i]`: the power of group `g`'s factor `i`.
    pub exponents: Vec<Vec<f64>>,
    /// Per runaway flow of the structure, its terms' coefficients (m^3/s).
    pub runaway_coef: Vec<Vec<f64>>,
    /// The initial temperature of every node (K).
    pub t0_k: f64,
}

impl OilTerms {
    /// The ratio `r` at every node of `st.rnodes`, at state `t` (K): one
    /// evaluation of the law per run of equal temperatures (a probe's
    /// uniform state has one).
    pub fn ratios(&self, st: &Structure, t: &[f64]) -> Vec<f64> {
        let mut last: Option<(u64, f64)> = None;
        st.rnodes.iter().map(|&k| memo(&mut last, t[k], |x| self.law.ratio(x))).collect()
    }

    /// Each group's factor for the ratios `r` (group 0 is 1): the product
    /// of its factors' powers, in factor order.
    pub fn factors_of(&self, st: &Structure, r: &[f64]) -> Vec<f64> {
        st.groups
            .iter()
            .zip(&self.exponents)
            .map(|(g, e)| {
                let mut it = g.iter().zip(e).map(|((slot, _), &x)| power(r[*slot], x));
                match it.next() {
                    None => 1.0,
                    Some(first) => it.fold(first, |acc, f| acc * f),
                }
            })
            .collect()
    }

    /// Each group's factor at state `t`.
    pub fn factors(&self, st: &Structure, t: &[f64]) -> Vec<f64> {
        self.factors_of(st, &self.ratios(st, t))
    }

    /// The first flow that has run away at state `t` and signals `s`: its
    /// rate is `<= 0` while the same rate with every `r()` at 1 is `> 0`
    /// (NETWORKS.md, "While it runs": a stopped pump is not a runaway).
    pub fn runaway(&self, st: &Structure, s: &[f64], t: &[f64]) -> Option<usize> {
        if st.runaway.is_empty() {
            return None;
        }
        let f = self.factors(st, t);
        runaway_of(st, &self.runaway_coef, s, &f)
    }
}

/// [`OilTerms::runaway`] for group factors `f`.
pub fn runaway_of(st: &Structure, coef: &[Vec<f64>], s: &[f64], f: &[f64]) -> Option<usize> {
    st.runaway.iter().zip(coef).position(|(flow, c)| {
        let (mut rate, mut at_one) = (0.0, 0.0);
        for (&(g, sig), &x) in flow.terms.iter().zip(c) {
            let q = x * s[sig as usize];
            at_one += q;
            rate += q * f[g as usize];
        }
        rate <= 0.0 && at_one > 0.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_exp_and_ln_agree_with_the_library() {
        let mut worst: f64 = 0.0;
        for i in 0..20000 {
            let x = -60.0 + 120.0 * i as f64 / 20000.0;
            let rel = (exp_poly(x) - x.exp()).abs() / x.exp();
            worst = worst.max(rel);
        }
        assert!(worst < 1e-15, "exp: {worst:e}");
        let mut worst: f64 = 0.0;
        for i in 1..20000 {
            let x = 1e-3 * (1.0 + i as f64).powf(1.7);
            let err = (ln_poly(x) - x.ln()).abs() / x.ln().abs().max(1.0);
            worst = worst.max(err);
        }
        assert!(worst < 1e-15, "ln: {worst:e}");
        assert_eq!(exp_poly(0.0), 1.0);
        assert_eq!(ln_poly(1.0), 0.0);
    }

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
