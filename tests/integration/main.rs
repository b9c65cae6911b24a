//! All integration tests, one binary (as ripgrep and cargo itself do).
#![allow(clippy::needless_range_loop)]

mod analytic;
mod architecture;
mod cli_simulate;
mod committed;
mod common;
mod docs;
mod exporters;
mod fast;
mod folders;
mod gpu;
mod model_md;
mod networks;
mod oil;
mod oracle;
mod paper;
mod physics;
mod probing;
mod random_network;
mod rare;
mod reliability;
mod sweep_cli;
