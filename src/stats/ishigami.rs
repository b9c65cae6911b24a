//! The Ishigami function (Ishigami and Homma 1990), `a = 7`, `b = 0.1`,
//! `x_i ~ U(-pi, pi)`, and its exact variance decomposition: the test
//! case of the Sobol and Shapley estimators.

use std::f64::consts::PI;

const A: f64 = 7.0;
const B: f64 = 0.1;

/// `sin x1 + a sin^2 x2 + b x3^4 sin x1`.
pub fn f(x: &[f64]) -> f64 {
    x[0].sin() + A * x[1].sin().powi(2) + B * x[2].powi(4) * x[0].sin()
}

/// The point of `(-pi, pi)^3` at the unit point `u`.
pub fn point(u: &[f64]) -> Vec<f64> {
    u.iter().map(|u| -PI + 2.0 * PI * u).collect()
}

/// The exact partial variances: `(V1, V2, V13, V)` (every other term is 0).
pub fn variances() -> (f64, f64, f64, f64) {
    let v1 = 0.5 * (1.0 + B * PI.powi(4) / 5.0).powi(2);
    let v2 = A * A / 8.0;
    let v13 = B * B * PI.powi(8) * (1.0 / 18.0 - 1.0 / 50.0);
    (v1, v2, v13, v1 + v2 + v13)
}

/// The exact first-order and total Sobol indices of the three inputs.
pub fn sobol() -> ([f64; 3], [f64; 3]) {
    let (v1, v2, v13, v) = variances();
    ([v1 / v, v2 / v, 0.0], [(v1 + v13) / v, v2 / v, v13 / v])
}
