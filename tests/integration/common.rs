//! Helpers shared by the integration tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The built `eha-sweep` binary.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eha-sweep"))
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Run the binary with `args` in `dir`.
pub fn run_in(dir: &Path, args: &[&str]) -> Output {
    bin().current_dir(dir).args(args).output().expect("the binary runs")
}

/// stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A scratch folder.
pub fn scratch() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temp dir")
}

/// The GPU backend shared by the tests of one process, or None (the tests
/// skip) where wgpu finds no adapter; with `CI` set a missing adapter is a
/// failure, not a skip.
pub fn shared_gpu() -> Option<&'static eha_sweep::engine::gpu::GpuBackend> {
    use eha_sweep::engine::gpu::{GpuBackend, GpuContext};
    static CTX: std::sync::OnceLock<Option<GpuBackend>> = std::sync::OnceLock::new();
    let b = CTX.get_or_init(|| match GpuContext::new(true) {
        Ok(ctx) => Some(GpuBackend::new(ctx)),
        Err(e) => {
            if std::env::var_os("CI").is_some() {
                panic!("CI is set and the GPU tests found no adapter: {e}");
            }
            None
        }
    });
    if b.is_none() {
        eprintln!("SKIPPED on the GPU: no wgpu adapter (install Mesa's llvmpipe, or set CI to make this a failure)");
    }
    b.as_ref()
}

/// The checked plan of sweep `file` (from the repository root) at `samples`.
pub fn plan(file: &str, samples: u64) -> eha_sweep::engine::plan::Plan {
    use eha_sweep::jobs::sweep::{load_sweep, Overrides};
    let path = root().join(file);
    let (case, spec) = load_sweep(&path, &Overrides { samples: Some(samples), ..Overrides::default() }).unwrap();
    eha_sweep::engine::plan::Plan::new(case, spec, eha_sweep::engine::plan::Shard::WHOLE).unwrap()
}

/// Every run of `plan` (EHA systems) through `backend` as one job.
pub fn outputs(
    plan: &eha_sweep::engine::plan::Plan,
    backend: &dyn eha_sweep::engine::Backend,
) -> Vec<eha_sweep::engine::VariantOutput> {
    use eha_sweep::model::Affine;
    let n = plan.total_runs();
    let systems: Vec<Affine> = (0..n).map(|i| Affine::eha(&plan.params(i))).collect();
    let t0: Vec<f64> = (0..n).map(|i| eha_sweep::model::params::to_kelvin(plan.params(i).T_0)).collect();
    backend.run(&plan.job(&systems, &t0)).unwrap()
}

/// A 600 s schedule on which every channel moves all the time: every step
/// goes through the general vectorised kernel.
pub fn every_channel_ramps() -> eha_sweep::model::schedule::Schedule {
    eha_sweep::model::schedule::Schedule {
        time_s: vec![0.0, 200.0, 420.0, 600.0],
        omega_frac: vec![0.2, 1.0, 0.4, 0.9],
        p_high_frac: vec![0.3, 1.0, 0.5, 0.8],
        phi_frac: vec![1.0, 0.9, 1.0, 0.95],
        t_a_offset: vec![0.0, -15.0, 10.0, 5.0],
    }
}
