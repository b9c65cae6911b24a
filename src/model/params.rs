//! The model's parameters: one struct, one table of names, units and
//! physical ranges.
//!
//! Every parameter is stored under its `MODEL.md` name, in SI units except the
//! three temperatures (`T_a`, `T_in`, `T_0`), which are degrees Celsius as in
//! the case files; the model converts them to kelvin where it assembles the
//! equations. The table [`SPECS`] is the single list the case parser, the
//! sweep sampler, the CSV writers and the manifest all read.

use std::fmt;

/// The physical range a parameter must lie in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Range {
    /// Strictly positive and finite.
    Positive,
    /// Zero or positive and finite.
    NonNegative,
    /// In (0, 1]: efficiencies.
    UnitOpenClosed,
    /// In [0, 1]: shares.
    Unit,
    /// A temperature in degrees Celsius, above absolute zero and below 1000 C.
    Celsius,
}

impl Range {
    /// Whether `v` lies in the range.
    pub fn contains(self, v: f64) -> bool {
        if !v.is_finite() {
            return false;
        }
        match self {
            Range::Positive => v > 0.0,
            Range::NonNegative => v >= 0.0,
            Range::UnitOpenClosed => v > 0.0 && v <= 1.0,
            Range::Unit => (0.0..=1.0).contains(&v),
            Range::Celsius => v > -273.15 && v < 1000.0,
        }
    }

    /// What the range allows, for error messages.
    pub fn describe(self) -> &'static str {
        match self {
            Range::Positive => "a finite number > 0",
            Range::NonNegative => "a finite number >= 0",
            Range::UnitOpenClosed => "a number in (0, 1]",
            Range::Unit => "a number in [0, 1]",
            Range::Celsius => "a temperature in C, above -273.15 and below 1000",
        }
    }

    /// Closed bounds of the range, used to check distributions' supports.
    pub fn bounds(self) -> (f64, f64) {
        match self {
            Range::Positive => (0.0, f64::INFINITY),
            Range::NonNegative => (0.0, f64::INFINITY),
            Range::UnitOpenClosed => (0.0, 1.0),
            Range::Unit => (0.0, 1.0),
            Range::Celsius => (-273.15, 1000.0),
        }
    }
}

/// Name, unit, meaning and range of one parameter.
#[derive(Clone, Copy, Debug)]
pub struct ParamSpec {
    pub key: &'static str,
    pub unit: &'static str,
    pub meaning: &'static str,
    pub range: Range,
}

macro_rules! params {
    ($( $field:ident : $unit:literal, $range:ident, $meaning:literal; )*) => {
        /// Every parameter of the EHA and conventional-pump models.
        ///
        /// Field names are the `MODEL.md` keys. SI units, temperatures in C.
        #[allow(non_snake_case)]
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct Params {
            $( pub $field: f64, )*
        }

        /// The parameter table, in the order of `MODEL.md`.
        pub const SPECS: &[ParamSpec] = &[
            $( ParamSpec { key: stringify!($field), unit: $unit, meaning: $meaning, range: Range::$range }, )*
        ];

        impl Params {
            /// The value of the parameter named `key`.
            pub fn get(&self, key: &str) -> Option<f64> {
                match key {
                    $( stringify!($field) => Some(self.$field), )*
                    _ => None,
                }
            }

            /// A mutable reference to the parameter named `key`.
            pub fn get_mut(&mut self, key: &str) -> Option<&mut f64> {
                match key {
                    $( stringify!($field) => Some(&mut self.$field), )*
                    _ => None,
                }
            }

            /// A parameter set with every value NaN, to be filled by a parser.
            pub fn unset() -> Self {
                Params { $( $field: f64::NAN, )* }
            }
        }
    };
}

params! {
    c_p: "J/(kg K)", Positive, "oil specific heat";
    rho: "kg/m^3", Positive, "oil density";
    alpha_p: "1/K", NonNegative, "oil volumetric expansion coefficient";
    c_wp: "J/(kg K)", Positive, "pump shell specific heat";
    c_wa: "J/(kg K)", Positive, "accumulator shell specific heat";
    c_wc: "J/(kg K)", Positive, "cylinder shell specific heat";
    m_wp: "kg", Positive, "pump shell mass";
    m_wa: "kg", Positive, "accumulator shell mass";
    m_wc: "kg", Positive, "cylinder shell mass";
    V_i: "m^3", Positive, "oil volume, pump suction chamber";
    V_p: "m^3", Positive, "oil volume, pump delivery chamber";
    V_l: "m^3", Positive, "oil volume, case drain (leakage)";
    V_acc: "m^3", Positive, "oil volume, accumulator";
    V_c: "m^3", Positive, "oil volume, both cylinder chambers";
    D: "m^3/rev", Positive, "pump displacement";
    omega: "rev/s", NonNegative, "shaft speed";
    p_high: "Pa", Positive, "outlet (high) pressure";
    p_low: "Pa", NonNegative, "suction (low) pressure, accumulator";
    p_case: "Pa", NonNegative, "case (leakage) pressure; defaults to p_low";
    eta_v: "1", UnitOpenClosed, "volumetric efficiency";
    eta_hm: "1", UnitOpenClosed, "hydro-mechanical efficiency";
    leak_split: "1", Unit, "share of leakage that leaves the pump externally";
    f_dry: "1", Unit, "share of the mechanical loss that heats the pump shell";
    phi: "1", Unit, "share of cylinder hydraulic power taken as work by the load";
    k_fwp: "W/(m^2 K)", Positive, "film coefficient, leakage oil to pump shell";
    k_wpa: "W/(m^2 K)", Positive, "film coefficient, pump shell to air";
    k_fwa: "W/(m^2 K)", Positive, "film coefficient, accumulator oil to shell";
    k_waa: "W/(m^2 K)", Positive, "film coefficient, accumulator shell to air";
    k_fwc: "W/(m^2 K)", Positive, "film coefficient, cylinder oil to shell";
    k_wca: "W/(m^2 K)", Positive, "film coefficient, cylinder shell to air";
    A_fwp: "m^2", Positive, "area, leakage oil to pump shell";
    A_wpa: "m^2", Positive, "area, pump shell to air";
    A_fwa: "m^2", Positive, "area, accumulator oil to shell";
    A_waa: "m^2", Positive, "area, accumulator shell to air";
    A_fwc: "m^2", Positive, "area, cylinder oil to shell";
    A_wca: "m^2", Positive, "area, cylinder shell to air";
    T_a: "C", Celsius, "ambient temperature";
    T_in: "C", Celsius, "tank temperature (conventional pump)";
    T_0: "C", Celsius, "initial temperature of every node";
    T_ref: "C", Celsius, "temperature at which eta_v and eta_hm hold (oil law)";
    T_nu1: "C", Celsius, "temperature of the first viscosity point (oil law)";
    nu_1: "mm^2/s", Positive, "kinematic viscosity at T_nu1 (oil law)";
    T_nu2: "C", Celsius, "temperature of the second viscosity point (oil law)";
    nu_2: "mm^2/s", Positive, "kinematic viscosity at T_nu2 (oil law)";
    f_visc: "1", Unit, "viscous share of the mechanical loss (oil law)";
    n_film: "1", NonNegative, "exponent of the viscosity ratio on oil-side film coefficients (oil law)";
}

/// The parameters of the temperature-dependent oil law (MODEL.md,
/// "Temperature-dependent oil"). They may be left out: without the
/// viscosity points the oil's properties are constant and the model is the
/// paper's, bit for bit. With them, `T_ref` and `f_visc` are required and
/// `n_film` defaults to 0.
pub const OIL_LAW_KEYS: [&str; 7] = ["T_ref", "T_nu1", "nu_1", "T_nu2", "nu_2", "f_visc", "n_film"];

/// The viscosity points, whose presence turns the law on.
pub const VISCOSITY_KEYS: [&str; 4] = ["T_nu1", "nu_1", "T_nu2", "nu_2"];

/// Whether parameter `key` may be absent from a case (`p_case` defaults to
/// `p_low`; the oil law's keys are absent when the oil is constant).
pub fn is_optional(key: &str) -> bool {
    key == "p_case" || OIL_LAW_KEYS.contains(&key)
}

/// Offset between degrees Celsius and kelvin.
pub const KELVIN_OFFSET: f64 = 273.15;

/// Kelvin from degrees Celsius.
pub fn to_kelvin(c: f64) -> f64 {
    c + KELVIN_OFFSET
}

/// Degrees Celsius from kelvin.
pub fn to_celsius(k: f64) -> f64 {
    k - KELVIN_OFFSET
}

/// The spec of the parameter named `key`.
pub fn spec(key: &str) -> Option<&'static ParamSpec> {
    SPECS.iter().find(|s| s.key == key)
}

/// A violated rule of a parameter set: which key, which value, what is allowed.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamViolation {
    pub key: &'static str,
    pub value: f64,
    pub allowed: String,
}

impl fmt::Display for ParamViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}` = {}: must be {}", self.key, self.value, self.allowed)
    }
}

impl Params {
    /// Check every range and every cross-field rule; the first violation.
    ///
    /// Cross-field rules: `p_high > p_low`, `p_low <= p_case < p_high`, and
    /// `alpha_p * T < 1` at the hottest temperature the model can reach
    /// (checked loosely at 1000 K: the throttling factor must stay positive).
    pub fn validate(&self) -> Result<(), ParamViolation> {
        for s in SPECS {
            let v = self.get(s.key).unwrap_or(f64::NAN);
            if v.is_nan() && OIL_LAW_KEYS.contains(&s.key) && !self.has_oil_law() {
                continue; // constant oil: the law's keys are absent
            }
            if !s.range.contains(v) {
                return Err(ParamViolation { key: s.key, value: v, allowed: s.range.describe().to_string() });
            }
        }
        if self.p_high <= self.p_low {
            return Err(ParamViolation {
                key: "p_high",
                value: self.p_high,
                allowed: format!("greater than p_low = {} Pa", self.p_low),
            });
        }
        if self.p_case < self.p_low || self.p_case >= self.p_high {
            return Err(ParamViolation {
                key: "p_case",
                value: self.p_case,
                allowed: format!("at least p_low = {} Pa and below p_high = {} Pa", self.p_low, self.p_high),
            });
        }
        if self.has_oil_law() {
            self.validate_oil_law()?;
        }
        if self.alpha_p * 1000.0 >= 1.0 {
            return Err(ParamViolation {
                key: "alpha_p",
                value: self.alpha_p,
                allowed: "below 1e-3 1/K (the throttling factor 1 - alpha_p*T must stay positive)".to_string(),
            });
        }
        Ok(())
    }
}

impl Params {
    /// Whether the case names a viscosity law (its viscosity points).
    pub fn has_oil_law(&self) -> bool {
        VISCOSITY_KEYS.iter().any(|k| !self.get(k).unwrap_or(f64::NAN).is_nan())
    }

    /// The oil law's own rules: all four viscosity points, `T_ref` and
    /// `f_visc` given; the points at two temperatures, the oil thinner at
    /// the hotter one.
    fn validate_oil_law(&self) -> Result<(), ParamViolation> {
        for k in VISCOSITY_KEYS.iter().chain(&["T_ref", "f_visc", "n_film"]) {
            let v = self.get(k).unwrap_or(f64::NAN);
            if v.is_nan() {
                return Err(ParamViolation {
                    key: spec(k).expect("an oil-law key").key,
                    value: v,
                    allowed: format!(
                        "given: the viscosity law needs {} (a fluid preset fills the viscosity points)",
                        OIL_LAW_KEYS[..6].join(", ")
                    ),
                });
            }
        }
        if self.T_nu2 == self.T_nu1 {
            return Err(ParamViolation {
                key: "T_nu2",
                value: self.T_nu2,
                allowed: format!("a temperature other than T_nu1 = {} C", self.T_nu1),
            });
        }
        let (cold, hot) = if self.T_nu1 < self.T_nu2 { (self.nu_1, self.nu_2) } else { (self.nu_2, self.nu_1) };
        if hot >= cold {
            let key = if self.T_nu1 < self.T_nu2 { "nu_2" } else { "nu_1" };
            return Err(ParamViolation {
                key,
                value: hot,
                allowed: format!("below the viscosity at the colder point ({cold} mm^2/s): oil thins as it heats"),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_of_a_case_file_reaches_its_own_field() {
        // Each parameter gets a distinct value in the TOML text; the parsed
        // struct must hold each under the key it was written with.
        let mut text = String::from("[simulation]\nt_end_s = 10.0\n[parameters]\n");
        let value = |i: usize, s: &ParamSpec| match s.range {
            Range::UnitOpenClosed | Range::Unit => 0.5 + 0.001 * i as f64,
            Range::Celsius => 20.0 + i as f64,
            _ => 1.0 + i as f64,
        };
        for (i, s) in SPECS.iter().enumerate() {
            let v = match s.key {
                "p_high" => 21e6,
                "p_low" | "p_case" => 1e5,
                "nu_1" => 80.0,
                "nu_2" => 9.0,
                "alpha_p" => 6e-4,
                _ => value(i, s),
            };
            text.push_str(&format!("{} = {v:?}\n", s.key));
        }
        let case = crate::input::case::Case::parse("t.toml", &text).unwrap();
        for (i, s) in SPECS.iter().enumerate() {
            let want: f64 =
                text.lines().find_map(|l| l.strip_prefix(&format!("{} = ", s.key))).unwrap().parse().unwrap();
            assert_eq!(case.params.get(s.key), Some(want), "{} (entry {i})", s.key);
        }
        assert!(case.params.get("nope").is_none());
    }

    #[test]
    fn ranges() {
        assert!(Range::UnitOpenClosed.contains(1.0));
        assert!(!Range::UnitOpenClosed.contains(0.0));
        assert!(Range::Unit.contains(0.0));
        assert!(!Range::Positive.contains(f64::NAN));
        assert!(!Range::Positive.contains(f64::INFINITY));
        assert!(!Range::Celsius.contains(-300.0));
    }
}
