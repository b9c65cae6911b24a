//! The reference case of the seed paper's Fig. 6, read from the committed
//! `sweeps/paper-fig6.toml` (the file is the one source of its numbers).

use crate::input::case::Case;
use crate::model::params::Params;

/// The text of `sweeps/paper-fig6.toml`, compiled in.
pub const PAPER_FIG6_TOML: &str = include_str!("../../sweeps/paper-fig6.toml");

/// The reference case.
pub fn paper_fig6_case() -> Case {
    Case::parse("sweeps/paper-fig6.toml", PAPER_FIG6_TOML).expect("the committed reference case parses")
}

/// The reference case's nominal parameters.
pub fn paper_fig6() -> Params {
    paper_fig6_case().params
}
