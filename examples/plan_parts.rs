//! Each part of a sweep's plan timed on its own, per draw: the design, the
//! whole `Plan::new` (all threads), then on one thread the draws'
//! parameters, their rule checks (all rules, and the plan's: those a draw
//! can change), their whole systems and the matrix-only systems the plan
//! tests, the stability check at the automatic step's threshold `2 dt` one
//! draw at a time and eight at a time (the plan's), and the check at `dt`
//! (which the driver makes for every draw only where the case fixes
//! `dt_s`).
//!
//! `cargo run --release --example plan_parts -- [DRAWS] [SWEEP]`, from the
//! repository root (defaults: 20000 draws of `certification-hot-day`; a
//! sweep is named by its file in `sweeps/` without `.toml`).

use eha_sweep::engine::plan::{Plan, Shard};
use eha_sweep::integrate::{is_stable_step_at, stable_lanes_at, LANES};
use eha_sweep::jobs::sweep::{load_sweep, Overrides};
use eha_sweep::sampling::Design;
use std::time::Instant;

fn main() {
    let mut args = std::env::args().skip(1);
    let n: u64 = args.next().map_or(20_000, |s| s.parse().expect("DRAWS is a count"));
    let which = args.next().unwrap_or_else(|| "certification-hot-day".into());
    let ov = Overrides { samples: Some(n), ..Default::default() };
    let (case, spec) = load_sweep(std::path::Path::new(&format!("sweeps/{which}.toml")), &ov).expect("the sweep loads");
    let per_draw = |t: Instant| t.elapsed().as_secs_f64() / n as f64 * 1e6;
    let t = Instant::now();
    let d = Design::new(spec.method, spec.uncertain.len(), spec.samples as usize, spec.seed, spec.rank_corr.as_deref());
    println!("{which}: {} draws; the design {:.3} s", d.runs(), t.elapsed().as_secs_f64());
    let t = Instant::now();
    let plan = Plan::new(case, spec, Shard::WHOLE).expect("the plan");
    println!("Plan::new {:.3} s, {:.2} us a draw (all threads)", t.elapsed().as_secs_f64(), per_draw(t));
    let t = Instant::now();
    let ps: Vec<_> = (0..plan.total_runs()).map(|i| plan.params(i)).collect();
    let params = per_draw(t);
    // One checker for every draw, as `Plan::new` makes it.
    let checker = plan.case.model.checker(&plan.case.schedule);
    let t = Instant::now();
    let ok = ps.iter().filter(|p| checker.validate(p).is_ok()).count();
    let checks = per_draw(t);
    let drawn: Vec<usize> = plan.spec.uncertain.iter().map(|u| u.index).collect();
    let for_draws = plan.case.model.checker(&plan.case.schedule).for_draws(&plan.case.params, &drawn);
    let t = Instant::now();
    let ok_draws = ps.iter().filter(|p| for_draws.validate(p).is_ok()).count();
    let draw_checks = per_draw(t);
    let t = Instant::now();
    let systems: Vec<_> = ps.iter().map(|p| plan.case.system(p)).collect();
    let system = per_draw(t);
    let t = Instant::now();
    let matrices: Vec<_> = ps.iter().map(|p| plan.case.model.matrix_system(p)).collect();
    let matrix_system = per_draw(t);
    let stable = |h: f64| {
        let t = Instant::now();
        let k = systems.iter().filter(|s| is_stable_step_at(s, &plan.case.probes, h)).count();
        (per_draw(t), k)
    };
    let (at_2dt, k2) = stable(2.0 * plan.dt);
    let t = Instant::now();
    let kl: u32 =
        matrices.chunks(LANES).map(|c| stable_lanes_at(c, &plan.case.probes, 2.0 * plan.dt).count_ones()).sum();
    let lanes = per_draw(t);
    let (at_dt, k1) = stable(plan.dt);
    println!(
        "one thread, us a draw: parameters {params:.2}, rule checks {checks:.2} ({ok} pass), the plan's {draw_checks:.2} \
         ({ok_draws}), system {system:.2}, matrix system {matrix_system:.2}, stable at 2 dt {at_2dt:.2} ({k2}), \
         eight at a time {lanes:.2} ({kl}), at dt {at_dt:.2} ({k1})"
    );
}
