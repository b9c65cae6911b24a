//! Operating schedules: how the operating point moves in time.
//!
//! A schedule is a list of knot times with piecewise-linear channels between
//! them. Each channel is relative to a parameter of the case, so that a sweep
//! that samples the parameter moves the whole profile:
//!
//! | channel       | meaning                                   | if absent |
//! |---------------|-------------------------------------------|-----------|
//! | `omega_frac`  | shaft speed as a fraction of `omega`      | 1         |
//! | `p_high_frac` | outlet pressure as a fraction of `p_high` | 1         |
//! | `phi_frac`    | load work share as a fraction of `phi`    | 1         |
//! | `T_a_offset`  | ambient, kelvin added to `T_a`            | 0         |
//!
//! The model sees the schedule only through [`NSIG`] *signals*, the products
//! of channels that its equations contain (see [`Signals`]). Every variant of
//! a sweep shares one schedule, so the signals are common to all variants
//! while the coefficients that multiply them are per variant.

/// Number of schedule signals the affine model is built from.
pub const NSIG: usize = 7;

/// Index of each signal in a signal vector.
pub mod sig {
    /// 1: constant terms (conductances, ambient level).
    pub const ONE: usize = 0;
    /// w(t) = omega_frac: every flow is proportional to it.
    pub const W: usize = 1;
    /// w(t)*p(t): flow times outlet pressure (throttling, shaft work).
    pub const WP: usize = 2;
    /// T_a offset (K).
    pub const TA: usize = 3;
    /// phi_frac*w: load work on the constant part of the pressure drop.
    pub const FW: usize = 4;
    /// phi_frac*w*p: load work on the outlet pressure.
    pub const FWP: usize = 5;
    /// dp/dt of p_high_frac (1/s): compression of the oil volumes.
    pub const DP: usize = 6;
}

/// Names of the signals, for diagnostics.
pub const SIGNAL_NAMES: [&str; NSIG] = ["1", "w", "w*p", "T_a_offset", "phi*w", "phi*w*p", "dp/dt"];

/// The channels a schedule may carry, in file order.
pub const CHANNELS: [&str; 4] = ["omega_frac", "p_high_frac", "phi_frac", "T_a_offset"];

/// A piecewise-linear schedule of the operating point. Serialised (in
/// the manifest) under the sweep file's keys, in alphabetical order.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Schedule {
    #[serde(rename = "T_a_offset")]
    pub t_a_offset: Vec<f64>,
    pub omega_frac: Vec<f64>,
    pub p_high_frac: Vec<f64>,
    pub phi_frac: Vec<f64>,
    /// Knot times (s), strictly increasing, the first at 0.
    pub time_s: Vec<f64>,
}

/// The value of every channel at one time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Channels {
    pub omega_frac: f64,
    pub p_high_frac: f64,
    pub phi_frac: f64,
    pub t_a_offset: f64,
    /// d(p_high_frac)/dt on the current segment (1/s).
    pub dp_frac_dt: f64,
}

impl Channels {
    /// The constant operating point: every fraction 1, no offset, no ramp.
    pub const NOMINAL: Channels =
        Channels { omega_frac: 1.0, p_high_frac: 1.0, phi_frac: 1.0, t_a_offset: 0.0, dp_frac_dt: 0.0 };

    /// The signal vector of the affine model at these channel values.
    pub fn signals(&self) -> Signals {
        let w = self.omega_frac;
        let p = self.p_high_frac;
        let f = self.phi_frac;
        let mut s = [0.0; NSIG];
        s[sig::ONE] = 1.0;
        s[sig::W] = w;
        s[sig::WP] = w * p;
        s[sig::TA] = self.t_a_offset;
        s[sig::FW] = f * w;
        s[sig::FWP] = f * w * p;
        s[sig::DP] = self.dp_frac_dt;
        s
    }
}

/// One value per signal.
pub type Signals = [f64; NSIG];

impl Schedule {
    /// A schedule that holds the nominal operating point for ever.
    pub fn constant() -> Schedule {
        Schedule {
            time_s: vec![0.0],
            omega_frac: vec![1.0],
            p_high_frac: vec![1.0],
            phi_frac: vec![1.0],
            t_a_offset: vec![0.0],
        }
    }

    /// Whether the operating point never changes.
    pub fn is_constant(&self) -> bool {
        fn flat(v: &[f64]) -> bool {
            v.windows(2).all(|w| w[0] == w[1])
        }
        flat(&self.omega_frac) && flat(&self.p_high_frac) && flat(&self.phi_frac) && flat(&self.t_a_offset)
    }

    /// The knot segment that holds `t`: index `k` with `time_s[k] <= t`,
    /// the last knot for times beyond it.
    pub fn segment(&self, t: f64) -> usize {
        match self.time_s.iter().rposition(|&k| k <= t) {
            Some(k) => k.min(self.time_s.len() - 1),
            None => 0,
        }
    }

    /// Channel values at time `t` on segment `seg` (the segment decides the
    /// slope of the pressure ramp at a knot). Beyond the last knot the
    /// schedule holds its last values.
    pub fn channels_on(&self, seg: usize, t: f64) -> Channels {
        let n = self.time_s.len();
        if seg + 1 >= n {
            let k = n - 1;
            return Channels {
                omega_frac: self.omega_frac[k],
                p_high_frac: self.p_high_frac[k],
                phi_frac: self.phi_frac[k],
                t_a_offset: self.t_a_offset[k],
                dp_frac_dt: 0.0,
            };
        }
        let (t0, t1) = (self.time_s[seg], self.time_s[seg + 1]);
        let x = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        let lerp = |v: &[f64]| v[seg] + (v[seg + 1] - v[seg]) * x;
        Channels {
            omega_frac: lerp(&self.omega_frac),
            p_high_frac: lerp(&self.p_high_frac),
            phi_frac: lerp(&self.phi_frac),
            t_a_offset: lerp(&self.t_a_offset),
            dp_frac_dt: (self.p_high_frac[seg + 1] - self.p_high_frac[seg]) / (t1 - t0),
        }
    }

    /// Channel values at time `t`.
    pub fn channels(&self, t: f64) -> Channels {
        self.channels_on(self.segment(t), t)
    }

    /// Whether the Jacobian is constant on knot segment `seg`: the flow and
    /// pressure channels do not move there (the ambient and load-share
    /// channels only shift the constant term, linearly in time).
    pub fn jacobian_constant_on(&self, seg: usize) -> bool {
        if seg + 1 >= self.time_s.len() {
            return true;
        }
        self.omega_frac[seg] == self.omega_frac[seg + 1] && self.p_high_frac[seg] == self.p_high_frac[seg + 1]
    }

    /// The knot times inside (0, t_end), where the integrator must land a
    /// step so that RK4 keeps its order across the kinks of the schedule.
    pub fn breakpoints(&self, t_end: f64) -> Vec<f64> {
        self.time_s.iter().copied().filter(|&t| t > 0.0 && t < t_end).collect()
    }

    /// Channel values at every knot and every segment midpoint up to
    /// `t_end`: the points where a stability bound is evaluated.
    pub fn probe_points(&self, t_end: f64) -> Vec<Channels> {
        let mut out = Vec::new();
        for k in 0..self.time_s.len() {
            let t0 = self.time_s[k];
            if t0 > t_end {
                break;
            }
            out.push(self.channels_on(k, t0));
            if k + 1 < self.time_s.len() {
                let t1 = self.time_s[k + 1];
                out.push(self.channels_on(k, 0.5 * (t0 + t1)));
                out.push(self.channels_on(k, t1));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> Schedule {
        Schedule {
            time_s: vec![0.0, 10.0, 20.0],
            omega_frac: vec![0.0, 1.0, 1.0],
            p_high_frac: vec![0.5, 1.0, 0.5],
            phi_frac: vec![1.0, 1.0, 1.0],
            t_a_offset: vec![0.0, -10.0, -10.0],
        }
    }

    #[test]
    fn interpolates_and_holds() {
        let s = ramp();
        let c = s.channels(5.0);
        assert!((c.omega_frac - 0.5).abs() < 1e-12);
        assert!((c.p_high_frac - 0.75).abs() < 1e-12);
        assert!((c.dp_frac_dt - 0.05).abs() < 1e-12);
        assert!((c.t_a_offset + 5.0).abs() < 1e-12);
        let c = s.channels(15.0);
        assert!((c.dp_frac_dt + 0.05).abs() < 1e-12);
        let c = s.channels(100.0);
        assert_eq!(c.dp_frac_dt, 0.0);
        assert_eq!(c.p_high_frac, 0.5);
        // At a knot the segment decides the slope.
        assert!((s.channels_on(0, 10.0).dp_frac_dt - 0.05).abs() < 1e-12);
        assert!((s.channels_on(1, 10.0).dp_frac_dt + 0.05).abs() < 1e-12);
        assert!(!s.is_constant());
        assert!(Schedule::constant().is_constant());
        assert_eq!(s.breakpoints(15.0), vec![10.0]);
    }

    #[test]
    fn signals_are_products_of_channels() {
        let c = Channels { omega_frac: 0.5, p_high_frac: 0.8, phi_frac: 0.9, t_a_offset: 3.0, dp_frac_dt: 0.1 };
        let s = c.signals();
        assert_eq!(s[sig::ONE], 1.0);
        assert!((s[sig::WP] - 0.4).abs() < 1e-15);
        assert!((s[sig::FWP] - 0.36).abs() < 1e-15);
        assert!((s[sig::FW] - 0.45).abs() < 1e-15);
        assert_eq!(s[sig::TA], 3.0);
        assert_eq!(s[sig::DP], 0.1);
    }
}
