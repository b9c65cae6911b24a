//! One variant's results as `variants.csv` holds them, and the one column
//! table that defines that file: each column's name, its decimals, how it
//! is read from and written to a [`Row`], and whether `verify` checks it.
//! The header, the rounding, the writer, the reader and the backend
//! comparison all go through [`columns`].

use super::{Failure, VariantOutput};
use crate::input::sweep::SweepSpec;
use crate::model::params::to_celsius;
use crate::model::Model;

/// One variant's results, rounded as `variants.csv` writes them.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub index: u64,
    /// The sampled values, in the order of `spec.uncertain`.
    pub sampled: Vec<f64>,
    /// Peak, time of peak and final temperature per node of the model (C,
    /// s); empty for a failed variant.
    pub peak_c: Vec<f64>,
    pub t_peak_s: Vec<f64>,
    pub final_c: Vec<f64>,
    /// First crossing time of each limit (s), `None` if never.
    pub cross_s: Vec<Option<f64>>,
    pub failure: Option<Failure>,
}

/// What one column of `variants.csv` holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Field {
    Index,
    /// The `j`-th uncertain parameter.
    Sampled(usize),
    /// Node `k`'s peak temperature.
    Peak(usize),
    TPeak(usize),
    Final(usize),
    /// The `j`-th limit's first crossing time.
    Cross(usize),
    Status,
}

/// What a column measures, for `verify`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    /// A temperature: the backends must agree within the tolerance.
    Temperature,
    /// A time: reported (a flat peak can move a step between backends).
    Time,
    /// An input or a label: the same by construction.
    Other,
}

impl Field {
    /// Decimals of temperatures (C) in the file.
    pub const TEMPERATURE_DECIMALS: usize = 4;
    /// Decimals of times (s) in the file.
    pub const TIME_DECIMALS: usize = 3;

    /// Fixed decimals the column is written with; `None`: sampled inputs,
    /// written in the shortest form that reads back to the same double.
    pub fn decimals(self) -> Option<usize> {
        match self {
            Field::Peak(_) | Field::Final(_) => Some(Field::TEMPERATURE_DECIMALS),
            Field::TPeak(_) | Field::Cross(_) => Some(Field::TIME_DECIMALS),
            _ => None,
        }
    }

    pub fn quantity(self) -> Quantity {
        match self {
            Field::Peak(_) | Field::Final(_) => Quantity::Temperature,
            Field::TPeak(_) | Field::Cross(_) => Quantity::Time,
            _ => Quantity::Other,
        }
    }

    /// The column's value in `r` (NaN where it is empty).
    pub fn get(self, r: &Row) -> f64 {
        match self {
            Field::Index => r.index as f64,
            Field::Sampled(j) => r.sampled[j],
            Field::Peak(k) => r.peak_c.get(k).copied().unwrap_or(f64::NAN),
            Field::TPeak(k) => r.t_peak_s.get(k).copied().unwrap_or(f64::NAN),
            Field::Final(k) => r.final_c.get(k).copied().unwrap_or(f64::NAN),
            Field::Cross(j) => r.cross_s[j].unwrap_or(f64::NAN),
            Field::Status => f64::NAN,
        }
    }

    /// The cell text of the column for `r`.
    pub fn format(self, r: &Row) -> String {
        let mut s = String::new();
        self.format_into(r, &mut s);
        s
    }

    /// [`Field::format`], appended to `out`.
    pub fn format_into(self, r: &Row, out: &mut String) {
        use std::fmt::Write as _;
        // Writing to a String cannot fail.
        let _ = match self {
            Field::Index => write!(out, "{}", r.index),
            Field::Status => match &r.failure {
                None => write!(out, "ok"),
                Some(f) => write!(out, "failed: {f}"),
            },
            // Shortest representation that reads back to the same f64.
            Field::Sampled(j) => write!(out, "{:?}", r.sampled[j]),
            f => {
                let x = f.get(r);
                if x.is_finite() {
                    push_fixed(out, x, f.decimals().unwrap_or(4));
                }
                Ok(())
            }
        };
    }

    /// Read the cell text `s` of the column into `r`.
    pub fn parse_into(self, r: &mut Row, s: &str) -> Result<(), CellError> {
        let num = || -> Result<f64, CellError> {
            if s.is_empty() {
                Ok(f64::NAN)
            } else {
                s.parse().map_err(|_| CellError::Number(s.to_string()))
            }
        };
        match self {
            Field::Index => r.index = s.parse().map_err(|_| CellError::Index(s.to_string()))?,
            Field::Sampled(j) => r.sampled[j] = num()?,
            Field::Peak(k) => set(&mut r.peak_c, k, num()?),
            Field::TPeak(k) => set(&mut r.t_peak_s, k, num()?),
            Field::Final(k) => set(&mut r.final_c, k, num()?),
            Field::Cross(j) => r.cross_s[j] = Some(num()?).filter(|t| t.is_finite()),
            Field::Status => {
                r.failure = match s {
                    "ok" => None,
                    other => Some(Failure::Other(other.strip_prefix("failed: ").unwrap_or(other).to_string())),
                }
            }
        }
        Ok(())
    }
}

/// A cell of `variants.csv` that does not read as its column's type.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CellError {
    #[error("bad number {0:?}")]
    Number(String),
    #[error("bad variant index {0:?}")]
    Index(String),
}

/// `v[k] = x`, growing `v` with NaN to reach `k`.
fn set(v: &mut Vec<f64>, k: usize, x: f64) {
    if v.len() <= k {
        v.resize(k + 1, f64::NAN);
    }
    v[k] = x;
}

/// One column of `variants.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    pub name: String,
    pub field: Field,
}

/// The columns of `variants.csv` for a sweep of `model`: `variant`, every
/// sampled parameter, then per node of the model its peak, time of peak and
/// final temperature, the first crossing of each limit, and `status`.
pub fn columns(model: &Model, spec: &SweepSpec) -> Vec<Column> {
    let col = |name: String, field| Column { name, field };
    let mut out = vec![col("variant".into(), Field::Index)];
    for (j, u) in spec.uncertain.iter().enumerate() {
        out.push(col(u.key.clone(), Field::Sampled(j)));
    }
    for (k, node) in model.nodes().iter().enumerate() {
        out.push(col(format!("peak_{node}_c"), Field::Peak(k)));
        out.push(col(format!("t_peak_{node}_s"), Field::TPeak(k)));
        out.push(col(format!("final_{node}_c"), Field::Final(k)));
    }
    for (j, l) in spec.limits.iter().enumerate() {
        out.push(col(format!("t_cross_{}_s", l.node), Field::Cross(j)));
    }
    out.push(col("status".into(), Field::Status));
    out
}

/// Round to `decimals` places so that the value `variants.csv` shows reads
/// back bit-identical to the one the statistics used: `N / 10^d` with `N`
/// an integer is the double nearest that decimal, which prints with `d`
/// decimals as exactly that decimal.
pub fn rounded(x: f64, decimals: usize) -> f64 {
    if !x.is_finite() {
        return f64::NAN;
    }
    let scale = 10f64.powi(decimals as i32);
    let r = (x * scale).round() / scale;
    if r == 0.0 {
        0.0 // no negative zero in the CSV
    } else {
        r
    }
}

/// `x` (finite) with `d` decimals appended to `out`: the text of
/// `format!("{x:.d$}")`, by integer formatting where the scaled value is
/// provably not near a half (the decimal formatting of the standard
/// library took a few per cent of the main job). Elsewhere, and for more
/// than 15 decimals, the standard formatting itself.
pub fn push_fixed(out: &mut String, x: f64, d: usize) {
    use std::fmt::Write as _;
    const POW: [u64; 16] = {
        let mut p = [1u64; 16];
        let mut i = 1;
        while i < 16 {
            p[i] = p[i - 1] * 10;
            i += 1;
        }
        p
    };
    if let Some(&p) = POW.get(d) {
        // 10^d is exact; y is x 10^d within half an ulp of y.
        let y = x.abs() * p as f64;
        if y < (1u64 << 50) as f64 {
            let whole = y.floor();
            // Exact below 2^50; far enough from a half that the rounding of
            // y cannot have moved the exact product across it.
            let frac = y - whole;
            if (frac - 0.5).abs() > 4.0 * f64::EPSILON * y {
                let n = whole as u64 + u64::from(frac > 0.5);
                if x.is_sign_negative() {
                    out.push('-');
                }
                // Writing to a String cannot fail.
                let _ = write!(out, "{}", n / p);
                if d > 0 {
                    let _ = write!(out, ".{:0d$}", n % p);
                }
                return;
            }
        }
    }
    let _ = write!(out, "{x:.d$}");
}

impl Row {
    /// The row of a variant that has no results.
    pub fn failed(index: u64, sampled: Vec<f64>, limits: usize, why: Failure) -> Row {
        Row {
            index,
            sampled,
            peak_c: Vec::new(),
            t_peak_s: Vec::new(),
            final_c: Vec::new(),
            cross_s: vec![None; limits],
            failure: Some(why),
        }
    }

    /// The row of a backend's output for the first `n` nodes, rounded as
    /// the file writes it.
    pub fn from_output(index: u64, sampled: Vec<f64>, n: usize, o: &VariantOutput) -> Row {
        if let Some(f) = &o.failure {
            return Row::failed(index, sampled, o.cross.len(), f.clone());
        }
        let (td, sd) = (Field::TEMPERATURE_DECIMALS, Field::TIME_DECIMALS);
        let row = Row {
            index,
            sampled,
            peak_c: o.peak[..n].iter().map(|&x| rounded(to_celsius(x), td)).collect(),
            t_peak_s: o.t_peak[..n].iter().map(|&x| rounded(x, sd)).collect(),
            final_c: o.last[..n].iter().map(|&x| rounded(to_celsius(x), td)).collect(),
            cross_s: o.cross.iter().map(|t| t.map(|t| rounded(t, sd))).collect(),
            failure: None,
        };
        row
    }

    /// An empty row for a reader to fill.
    pub fn blank(sampled: usize, limits: usize) -> Row {
        Row {
            index: 0,
            sampled: vec![f64::NAN; sampled],
            peak_c: Vec::new(),
            t_peak_s: Vec::new(),
            final_c: Vec::new(),
            cross_s: vec![None; limits],
            failure: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_decimals_are_the_standard_formatting() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let mut out = String::new();
        let mut check = |x: f64, d: usize| {
            out.clear();
            push_fixed(&mut out, x, d);
            assert_eq!(out, format!("{x:.d$}"), "{x:e} with {d} decimals");
        };
        for i in 0..400_000u64 {
            let bits = next();
            let d = (bits % 7) as usize;
            // Temperatures, times and any magnitude, and exact ties (k + 1/2
            // scaled, which the standard rounds half to even).
            let x = match i % 4 {
                0 => -60.0 + (bits >> 11) as f64 / (1u64 << 53) as f64 * 400.0,
                1 => rounded(-60.0 + (bits >> 11) as f64 / (1u64 << 53) as f64 * 400.0, d),
                2 => f64::from_bits(bits) % 1e17,
                _ => ((bits % 2_000_001) as f64 - 1e6 + 0.5) / 10f64.powi(d as i32),
            };
            if x.is_finite() {
                check(x, d);
            }
        }
        for x in [0.0, -0.0, 0.5, 1.5, 2.5, -0.5, 1e-320, -1e-5, 0.125, 0.375, 1e15, 2f64.powi(50), 123.456_75] {
            for d in 0..17 {
                check(x, d);
            }
        }
    }

    #[test]
    fn rounding_reads_back_identically() {
        for i in 0..200_000 {
            let x = -50.0 + i as f64 * 0.001_234_567;
            let r = rounded(x, 4);
            assert_eq!(format!("{r:.4}").parse::<f64>().unwrap(), r, "{x}");
            let t = rounded(x * 10.0, 3);
            assert_eq!(format!("{t:.3}").parse::<f64>().unwrap(), t, "{x}");
        }
    }
}
