// Matrix code reads best with explicit indices (row k, column j), as in the
// equations it implements.
#![allow(clippy::needless_range_loop)]

//! eha-sweep: thermal certification sweeps of electro-hydrostatic actuators.
//!
//! The library holds all the work; the `eha-sweep` binary is a thin shell.
//! - [`params`]: the parameter table of MODEL.md.
//! - [`schedule`]: piecewise-linear operating schedules and their signals.
//! - [`model`]: the node equations, assembled into an affine system.
//! - [`integrate`]: RK4, its stability bound, the steady-state solve.
//! - [`case`]: case files, parsed and checked.
//! - [`simulate`], [`calibrate`]: the single-case jobs.
//! - [`output`], [`plot`]: pure exporters.

pub mod backend;
pub mod bands;
pub mod calibrate;
pub mod case;
pub mod cli;
pub mod fast;
pub mod gpu;
pub mod input;
pub mod integrate;
pub mod jobs;
pub mod model;
pub mod output;
pub mod params;
pub mod plot;
pub mod reference;
pub mod report;
pub mod sampling;
pub mod schedule;
pub mod sensitivity;
pub mod simulate;
pub mod stats;
pub mod sweep;
pub mod sweep_spec;
