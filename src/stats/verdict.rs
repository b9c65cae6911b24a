//! The verdict on one limit, as a certification reviewer reads it: whether
//! the study's tolerance bound lies below the limit, and, where the study
//! states a required probability, whether its interval on the exceedance
//! probability shows that probability met, shows it missed, or cannot
//! tell the two apart with the runs it has.

/// Where a probability's interval lies against a required probability.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The whole interval is below the required probability.
    Meets,
    /// The whole interval is above it.
    Exceeds,
    /// The interval holds it: more runs (or a rare-event method) would tell.
    Undecided,
}

impl Verdict {
    /// The verdict of the interval `(lo, hi)` on an exceedance probability
    /// against `required`: met only when its upper end is below, missed
    /// only when its lower end is above (so a verdict is as sure as the
    /// interval's confidence). An interval that is not a number (FORM has
    /// none) is undecided.
    pub fn of(ci: (f64, f64), required: f64) -> Verdict {
        if ci.1 < required {
            Verdict::Meets
        } else if ci.0 > required {
            Verdict::Exceeds
        } else {
            Verdict::Undecided
        }
    }

    /// The word the report prints.
    pub fn word(self) -> &'static str {
        match self {
            Verdict::Meets => "pass",
            Verdict::Exceeds => "fail",
            Verdict::Undecided => "undecided",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interval_decides_only_when_it_is_clear_of_the_requirement() {
        assert_eq!(Verdict::of((1.3e-3, 3.2e-3), 1e-2), Verdict::Meets);
        assert_eq!(Verdict::of((1.3e-3, 3.2e-3), 1e-3), Verdict::Exceeds);
        assert_eq!(Verdict::of((1.3e-3, 3.2e-3), 2e-3), Verdict::Undecided);
        // The ends themselves are not clear of it.
        assert_eq!(Verdict::of((1.3e-3, 3.2e-3), 3.2e-3), Verdict::Undecided);
        assert_eq!(Verdict::of((1.3e-3, 3.2e-3), 1.3e-3), Verdict::Undecided);
        // No interval (FORM): nothing is shown.
        assert_eq!(Verdict::of((f64::NAN, f64::NAN), 1e-3), Verdict::Undecided);
        // No exceedance in the runs: the upper end decides.
        assert_eq!(Verdict::of((0.0, 3.7e-4), 1e-3), Verdict::Meets);
        assert_eq!(Verdict::of((0.0, 3.7e-4), 1e-4), Verdict::Undecided);
    }
}
