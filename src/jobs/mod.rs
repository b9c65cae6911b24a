//! The jobs behind the subcommands: a sweep (run, merge, verify), one
//! nominal transient, a calibration.

pub mod calibrate;
pub mod compare;
pub mod converge;
pub mod error;
pub mod evaluate;
pub mod identity;
pub mod rare;
pub mod shapley;
pub mod simulate;
pub mod sweep;
pub mod time_sensitivity;
