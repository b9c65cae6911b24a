//! All integration tests, one binary (as ripgrep and cargo itself do).

mod cli_simulate;
mod common;
mod paper;
mod physics;
