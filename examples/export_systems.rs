//! A sweep's variants as plain arrays ([`eha_sweep::io::peers`]), for a
//! peer implementation (numba, JAX, C) to integrate the same systems on
//! the same grid: `benches/peers/numba_mission.py` reads them.
//!
//! `cargo run --release --example export_systems -- SWEEP OUT_DIR [DRAWS]`.

use eha_sweep::engine::plan::{Plan, Shard};
use eha_sweep::jobs::sweep::{load_sweep, Overrides};

fn main() -> std::process::ExitCode {
    match export() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn export() -> Result<(), Box<dyn std::error::Error>> {
    let usage = "usage: export_systems SWEEP OUT_DIR [DRAWS]";
    let mut args = std::env::args().skip(1);
    let sweep = args.next().ok_or(usage)?;
    let out = std::path::PathBuf::from(args.next().ok_or(usage)?);
    let samples = match args.next() {
        Some(s) => Some(s.parse::<u64>().map_err(|_| format!("DRAWS: {s:?} is not a count"))?),
        None => None,
    };
    let (case, spec) = load_sweep(std::path::Path::new(&sweep), &Overrides { samples, ..Default::default() })?;
    let plan = Plan::new(case, spec, Shard::WHOLE).map_err(|e| format!("{sweep}: {e}"))?;
    let files = eha_sweep::io::peers::export(&plan).map_err(|e| format!("{sweep}: {e}"))?;
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    for (name, bytes) in &files.files {
        let path = out.join(name);
        std::fs::write(&path, bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    println!("{sweep}: {} variants x {} steps written to {}", files.variants, files.steps, out.display());
    Ok(())
}
