//! A sweep's variants as plain arrays, for a peer implementation (numba,
//! JAX, C) to integrate the same systems on the same grid: each variant's
//! coefficients of the network's terms, its initial state, the terms'
//! (row, column, signal), and the schedule's signals at the three stage
//! times of every RK4 step (`t`, `t + h/2`, `t + h`, as the kernels use).
//!
//! `cargo run --release --example export_systems -- SWEEP OUT_DIR [DRAWS]`;
//! writes `meta.json` and little-endian f64/u16 arrays beside it.

use eha_sweep::engine::plan::{Plan, Shard};
use eha_sweep::jobs::sweep::{load_sweep, Overrides};
use std::io::Write;

fn write_f64(path: &std::path::Path, v: &[f64]) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    for x in v {
        f.write_all(&x.to_le_bytes())?;
    }
    f.flush()
}

fn main() -> std::process::ExitCode {
    match export() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn export() -> Result<(), String> {
    let usage = "usage: export_systems SWEEP OUT_DIR [DRAWS]";
    let mut args = std::env::args().skip(1);
    let sweep = args.next().ok_or(usage)?;
    let out = std::path::PathBuf::from(args.next().ok_or(usage)?);
    let samples = match args.next() {
        Some(s) => Some(s.parse::<u64>().map_err(|_| format!("DRAWS: {s:?} is not a count"))?),
        None => None,
    };
    let ov = Overrides { samples, ..Default::default() };
    let (case, spec) = load_sweep(std::path::Path::new(&sweep), &ov).map_err(|e| e.to_string())?;
    let plan = Plan::new(case, spec, Shard::WHOLE).map_err(|e| format!("{sweep}: {e}"))?;
    let (mut coef, mut y0) = (Vec::new(), Vec::new());
    let mut st = None;
    for i in 0..plan.total_runs() {
        let p = plan.params(i);
        let s = plan.case.system(&p);
        if !s.is_affine() {
            return Err(format!("{sweep}: the oil follows a viscosity law; the export is for constant oil only"));
        }
        coef.extend_from_slice(&s.coef);
        y0.extend(plan.case.initial_state(&p));
        st.get_or_insert(s.structure.clone());
    }
    let st = st.ok_or(format!("{sweep}: no variants"))?;
    let mut terms = Vec::new();
    for e in &st.entries {
        terms.extend_from_slice(&[e.row, e.col, e.signal]);
    }
    let nsig = plan.case.schedule.nsig();
    let (mut sig, mut h, mut buf) = (Vec::new(), Vec::new(), vec![0.0; nsig]);
    for seg in &plan.grid.segments {
        for i in 0..seg.steps {
            let t = seg.t0 + seg.h * i as f64;
            for ts in [t, t + 0.5 * seg.h, t + seg.h] {
                plan.case.schedule.signals_into(seg.sched_seg, ts, &mut buf);
                sig.extend_from_slice(&buf);
            }
            h.push(seg.h);
        }
    }
    let io = |what: &str, e: std::io::Error| format!("{}: {e}", out.join(what).display());
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    for (name, v) in [("coef.bin", &coef), ("y0.bin", &y0), ("sig.bin", &sig), ("h.bin", &h)] {
        write_f64(&out.join(name), v).map_err(|e| io(name, e))?;
    }
    std::fs::write(out.join("terms.bin"), terms.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
        .map_err(|e| io("terms.bin", e))?;
    let limits: Vec<String> = plan.limits_k.iter().map(|(n, k)| format!("[{n}, {k}]")).collect();
    let meta = format!(
        "{{\"variants\": {}, \"nodes\": {}, \"terms\": {}, \"signals\": {}, \"steps\": {}, \"band_steps\": {:?}, \"limits_k\": [{}]}}\n",
        plan.total_runs(),
        st.n,
        st.entries.len(),
        nsig,
        h.len(),
        plan.band_steps,
        limits.join(", ")
    );
    std::fs::write(out.join("meta.json"), meta).map_err(|e| io("meta.json", e))?;
    println!("{}: {} variants x {} steps written to {}", sweep, plan.total_runs(), h.len(), out.display());
    Ok(())
}
