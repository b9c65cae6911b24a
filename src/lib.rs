// Matrix code reads best with explicit indices (row k, column j), as in the
// equations it implements.
#![allow(clippy::needless_range_loop)]

//! eha-sweep: thermal certification sweeps of electro-hydrostatic actuators.
//!
//! The modules follow the pipeline, and each depends only on those above
//! it (docs/DESIGN.md has the map; a test checks the order):
//! - [`model`]: parameters, schedules and the node equations, assembled
//!   into an affine system.
//! - [`sampling`]: distributions and the designs that draw variants.
//! - [`integrate`]: RK4, its step maps and stability bound, the steady state.
//! - [`input`]: case and sweep files, parsed and checked.
//! - [`engine`]: the plan of a sweep, the driver, and the backends that
//!   integrate chunks of variants (CPU kernel, reference, GPU).
//! - [`stats`]: statistics of the rows and bands a run produced.
//! - [`io`]: exporters (CSV, figures, report, manifest) and the results folder.
//! - [`jobs`]: what each subcommand does, from a checked input to a folder.
//! - [`cli`]: the command line.

pub mod cli;
pub mod engine;
pub mod input;
pub mod integrate;
pub mod io;
pub mod jobs;
pub mod model;
pub mod sampling;
pub mod stats;
