//! A temperature limit on one node (`[limits]`), shared by the sweep and
//! the rare-event sections (each parses it from its own table).

/// A temperature limit on one node of the model.
#[derive(Clone, Debug, PartialEq)]
pub struct Limit {
    /// The node's index in the model.
    pub index: usize,
    /// The node id.
    pub node: String,
    pub limit_c: f64,
}
