//! Time integration of an [`crate::model::Affine`] system: the time grid
//! ([`grid`]), classic RK4 in f64 and the step maps of the fast kernels
//! ([`rk4`]), the RK4 stability bound of the system's Jacobian
//! ([`stability`], with the small eigenvalue solver [`hqr`]), and the
//! steady state ([`steady`]).

pub mod grid;
pub mod hqr;
pub mod rk4;
pub mod stability;
pub mod steady;

pub use grid::{Segment, TimeGrid};
pub use rk4::{
    exact_map, integrate, matrix_at, rk4_step, rk4_step_map, rk4_step_map_at, rk4_step_matrices, rk4_step_rhs,
    Extremes, Halt, MapSignals, Rk4Work, StepMap,
};
pub use stability::{
    auto_step, balancing, check_state_step, check_step, check_step_at, eigenvalues, gershgorin_step, is_stable_step,
    is_stable_step_at, oil_probe_temperatures, rk4_amplification_sq, round_step, spectral_radius_clears,
    spectral_radius_clears_portable, stable_lanes_at, stable_step, stable_step_below, stable_step_below_at,
    stable_step_for, stable_step_lower_bound, stable_step_matrix, step_at_most, step_text, uniform_runaway_k, Probes,
    StepError, LANES, OIL_PROBE_SPAN_K, RK4_DISK, RK4_HALF_DISK,
};
pub use steady::{steady_state, steady_state_of, SteadyError, NEWTON_MAX_ITER};
