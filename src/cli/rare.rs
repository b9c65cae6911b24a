//! `run` on a sweep file with a `[rare]` section: the rare-event study.

use super::{select_backend, study_line, BackendChoice};
use crate::engine::cpu::CpuBackend;
use crate::engine::plan::{Plan, Shard};
use crate::input::case::Case;
use crate::input::sweep::SweepSpec;
use crate::input::InputError;
use crate::jobs::rare::{print_table, run_rare, settings};
use crate::jobs::sweep::RunOptions;
use anyhow::Result;
use std::path::PathBuf;

/// Check the flags that a study does not take, plan it, run it, print it.
pub fn cmd_rare(
    case: Case,
    spec: SweepSpec,
    out: Option<PathBuf>,
    backend: BackendChoice,
    shard: Shard,
    opts: RunOptions,
) -> Result<()> {
    let refuse = |flag: &str| -> anyhow::Error {
        InputError::flag(flag, format!("a [rare] study ({}) runs whole: leave {flag} out", case.file)).into()
    };
    if !shard.is_whole() {
        return Err(refuse("--shard"));
    }
    if opts.resume {
        return Err(refuse("--resume"));
    }
    if opts.chunk.is_some() {
        return Err(refuse("--chunk"));
    }
    let target = out.unwrap_or_else(|| case.default_out());
    super::check_target(&target, opts.force)?;
    let plan = Plan::new(case, spec, Shard::WHOLE)?;
    let backend = select_backend(backend, &plan, opts.quiet)?;
    let r = plan.spec.rare.as_ref().expect("a [rare] section");
    if !opts.quiet {
        eprintln!(
            "{}: rare-event study of {} limit(s) by {} on {}",
            plan.case.name,
            r.limits.len(),
            r.methods.iter().map(|m| m.name()).collect::<Vec<_>>().join(", "),
            study_line(&plan, backend.as_ref())
        );
    }
    if let Some(w) = plan.step_check.warning() {
        eprintln!("warning: {w}");
    }
    let rep = run_rare(&plan, backend.as_ref(), Some(&CpuBackend::default()), &target, opts.force)?;
    print_table(&rep.results, &|l| settings(&plan, r, l));
    eprintln!("{} runs in {:.2} s; wrote {}", rep.runs, rep.wall_s, rep.out.display());
    Ok(())
}
