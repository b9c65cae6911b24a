//! Published properties of aviation hydraulic fluids, for `[fluid] preset = "..."`.
//! Every number's source and kind (specification limit or typical value) is in docs/FLUIDS.md.
//!
//! MIL-PRF-5606 and Skydrol LD-4 carry viscosity points. For MIL-PRF-83282 and
//! MIL-PRF-87257 no kinematic viscosity could be found in any source that was
//! read: their presets carry only their published temperature limits, and a
//! case that names one must give the viscosity points itself (`T_nu1`,
//! `nu_1`, `T_nu2`, `nu_2`); they are not filled with unsourced numbers.

/// A kinematic viscosity point: temperature (C) and viscosity (mm^2/s).
pub type ViscosityPoint = (f64, f64);

/// One fluid preset.
#[derive(Clone, Copy, Debug)]
pub struct Fluid {
    /// Name used in sweep and case files, e.g. "MIL-PRF-83282".
    pub name: &'static str,
    /// Other accepted names (trade names, older MIL-H designations), compared case-insensitively.
    pub aliases: &'static [&'static str],
    /// What kind of fluid, one line.
    pub description: &'static str,
    /// The two viscosity points the Walther law is fitted through (lower temperature first).
    pub viscosity: Option<[ViscosityPoint; 2]>,
    /// Density (kg/m^3) at `rho_at_c`, where published.
    pub rho: Option<f64>,
    pub rho_at_c: Option<f64>,
    /// Specific heat (J/(kg K)), where published.
    pub c_p: Option<f64>,
    /// Maximum continuous operating temperature (C), where published.
    pub max_continuous_c: Option<f64>,
    /// Short-term (or absolute) maximum temperature (C), where published.
    pub max_short_term_c: Option<f64>,
    /// Lowest operating temperature (C), where published.
    pub min_operating_c: Option<f64>,
    /// The upper end of a published use range that does not say whether it
    /// is continuous or short-term (C).
    pub max_use_c: Option<f64>,
    /// One-line citation of the sources (the full list is in docs/FLUIDS.md).
    pub source: &'static str,
}

/// MIL-PRF-5606 mineral oil. Viscosity points: typical values of Phillips 66
/// X/C 5606J at -40 C (495 mm^2/s) and 100 C (5.1 mm^2/s). Density: specific
/// gravity 0.871 at 60 F (15.6 C), times water at 60 F (999.0 kg/m^3).
/// Lowest temperature: -65 F (-53.9 C, taken as -54 C), as reported from a US
/// Army cold-weather report (TR-26-5) by a public GitHub file. No specific heat
/// and no upper temperature limit was found in a source for this fluid, so
/// those are `None` (see docs/FLUIDS.md).
const MIL_PRF_5606: Fluid = Fluid {
    name: "MIL-PRF-5606",
    aliases: &["MIL-H-5606", "MIL-PRF-5606H", "H-515", "NATO H-515", "AeroShell Fluid 41"],
    description: "Petroleum (mineral) base aircraft hydraulic fluid, red, NATO H-515",
    viscosity: Some([(-40.0, 495.0), (100.0, 5.1)]),
    rho: Some(870.0),
    rho_at_c: Some(15.6),
    c_p: None,
    max_continuous_c: None,
    max_short_term_c: None,
    min_operating_c: Some(-54.0),
    max_use_c: None,
    source: "Phillips 66 X/C 5606J typical values, as reported by github.com/Tacotakedown/e-jet-systems (src/systems/hydraulic/fluid/readme.md); low limit -65 F as reported from US Army TR-26-5",
};

/// Skydrol LD-4, an SAE AS1241 Type IV phosphate ester. Viscosity points:
/// typical values 11.15 mm^2/s at 38 C (100 F) and 3.83 mm^2/s at 99 C (210 F).
/// Density: relative density 1.004-1.014 at 25 C, midpoint 1.009 taken as
/// 1009 kg/m^3. Maximum continuous operating temperature 107 C (225 F). All as
/// reported (from Eastman Pub. No. 7249153C) by a public GitHub source file; the
/// bulletin itself could not be read here (see docs/FLUIDS.md).
const SKYDROL_LD4: Fluid = Fluid {
    name: "Skydrol LD-4",
    aliases: &["Skydrol LD4", "LD-4"],
    description: "Fire-resistant phosphate ester aircraft hydraulic fluid, SAE AS1241 Type IV, purple",
    viscosity: Some([(38.0, 11.15), (99.0, 3.83)]),
    rho: Some(1009.0),
    rho_at_c: Some(25.0),
    c_p: None,
    max_continuous_c: Some(107.0),
    max_short_term_c: None,
    min_operating_c: None,
    max_use_c: None,
    source: "Eastman/Solutia Skydrol LD-4/500B-4 Technical Bulletin Pub. No. 7249153C typical values, as reported by a public GitHub A380-simulation source file",
};

/// Every preset, in the order of docs/FLUIDS.md.
const MIL_PRF_83282: Fluid = Fluid {
    name: "MIL-PRF-83282",
    aliases: &["MIL-H-83282", "H-537", "NATO H-537"],
    description: "Fire-resistant synthetic hydrocarbon (PAO) aircraft hydraulic fluid, NATO H-537",
    viscosity: None,
    rho: None,
    rho_at_c: None,
    c_p: None,
    max_continuous_c: None,
    max_short_term_c: None,
    min_operating_c: Some(-40.0),
    max_use_c: Some(135.0),
    source:
        "operating range -40 F to 275 F as reported by an AMT magazine article (aviationpros.com); no viscosity found",
};

const MIL_PRF_87257: Fluid = Fluid {
    name: "MIL-PRF-87257",
    aliases: &["MIL-H-87257", "H-538", "NATO H-538"],
    description: "Fire-resistant low-temperature synthetic hydrocarbon aircraft hydraulic fluid, NATO H-538",
    viscosity: None,
    rho: None,
    rho_at_c: None,
    c_p: None,
    max_continuous_c: None,
    max_short_term_c: None,
    min_operating_c: Some(-54.0),
    max_use_c: Some(200.0),
    source: "MIL-PRF-87257C (30 June 2017) 1.1 Scope: use in the -54 C to +200 C range; no viscosity found",
};

pub const PRESETS: &[Fluid] = &[MIL_PRF_5606, MIL_PRF_83282, MIL_PRF_87257, SKYDROL_LD4];

/// The preset named `name` (its name or an alias, case-insensitive).
pub fn preset(name: &str) -> Option<&'static Fluid> {
    PRESETS.iter().find(|f| f.name.eq_ignore_ascii_case(name) || f.aliases.iter().any(|a| a.eq_ignore_ascii_case(name)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viscosity_points_rise_in_temperature_and_fall_in_viscosity() {
        for f in PRESETS {
            let Some([(t1, nu1), (t2, nu2)]) = f.viscosity else { continue };
            assert!(t1 < t2, "{}: viscosity points not in increasing temperature", f.name);
            assert!(nu1 > nu2, "{}: viscosity does not fall with temperature", f.name);
            assert!(nu2 > 0.3, "{}: viscosity below the Walther law's range", f.name);
        }
    }

    #[test]
    fn temperature_limits_are_ordered() {
        for f in PRESETS {
            if let (Some(lo), Some(cont)) = (f.min_operating_c, f.max_continuous_c) {
                assert!(lo < cont, "{}: min_operating_c >= max_continuous_c", f.name);
            }
            if let (Some(cont), Some(short)) = (f.max_continuous_c, f.max_short_term_c) {
                assert!(cont <= short, "{}: max_continuous_c > max_short_term_c", f.name);
            }
            if let (Some(lo), Some(top)) = (f.min_operating_c, f.max_use_c) {
                assert!(lo < top, "{}: min_operating_c >= max_use_c", f.name);
            }
            if let (Some(lo), Some(short)) = (f.min_operating_c, f.max_short_term_c) {
                assert!(lo < short, "{}: min_operating_c >= max_short_term_c", f.name);
            }
        }
    }

    #[test]
    fn density_and_its_temperature_come_together() {
        for f in PRESETS {
            assert_eq!(f.rho.is_some(), f.rho_at_c.is_some(), "{}: rho and rho_at_c", f.name);
            if let Some(rho) = f.rho {
                assert!(rho > 500.0 && rho < 2000.0, "{}: implausible density", f.name);
            }
        }
    }

    #[test]
    fn preset_finds_each_by_name_and_alias() {
        for f in PRESETS {
            assert_eq!(preset(f.name).map(|p| p.name), Some(f.name));
            assert_eq!(preset(&f.name.to_ascii_lowercase()).map(|p| p.name), Some(f.name));
            assert_eq!(preset(&f.name.to_ascii_uppercase()).map(|p| p.name), Some(f.name));
            for a in f.aliases {
                assert_eq!(preset(a).map(|p| p.name), Some(f.name), "alias {a}");
                assert_eq!(preset(&a.to_ascii_lowercase()).map(|p| p.name), Some(f.name), "alias {a}");
            }
        }
        assert!(preset("no such fluid").is_none());
    }

    #[test]
    fn names_and_aliases_are_unique() {
        let mut all: Vec<String> = Vec::new();
        for f in PRESETS {
            all.push(f.name.to_ascii_lowercase());
            all.extend(f.aliases.iter().map(|a| a.to_ascii_lowercase()));
        }
        let n = all.len();
        all.sort();
        all.dedup();
        assert_eq!(all.len(), n, "a name or alias is used twice");
    }
}
