//! The native half of the Python package `eha_sweep` (`eha_sweep._native`):
//! a thin layer of PyO3 over the eha-sweep library. Every check, every
//! variant and every file comes from the library; this file only converts
//! arguments and results, releases the GIL while the library works, and
//! turns errors (and a panic, which would be a bug) into Python exceptions.
//!
//! - `load(path)`: a case or sweep file read and planned as
//!   `eha-sweep run` plans it ([`load_sweep`], [`Plan::new`]).
//! - `NativeCase.evaluate(names, columns, backend, threads)`: a batch of
//!   parameter sets through [`evaluate::evaluate`].
//! - `run_cli(argv)`: the command line itself ([`cli::run`]), so that
//!   `eha_sweep.run` writes the folder the CLI writes.

use eha_sweep::cli::{self, BackendChoice, Cli};
use eha_sweep::engine::cpu::CpuBackend;
use eha_sweep::engine::plan::{Plan, Shard};
use eha_sweep::engine::row::{columns, Field};
use eha_sweep::engine::Backend;
use eha_sweep::input::InputError;
use eha_sweep::jobs::error::JobError;
use eha_sweep::jobs::evaluate;
use eha_sweep::jobs::sweep::{parse_sweep, Overrides};
use eha_sweep::sampling::Copula;
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use rayon::prelude::*;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// Why a call into the library failed, before it is a Python exception.
enum Failure {
    /// Bad input: `eha_sweep.InputError` (file, key, message).
    Input(InputError),
    /// Anything else: `RuntimeError`.
    Other(String),
}

impl From<InputError> for Failure {
    fn from(e: InputError) -> Failure {
        Failure::Input(e)
    }
}

impl From<JobError> for Failure {
    fn from(e: JobError) -> Failure {
        match e {
            JobError::Input(e) => Failure::Input(e),
            e => Failure::Other(e.to_string()),
        }
    }
}

impl From<anyhow::Error> for Failure {
    /// The command line's error: its input error where the chain has one,
    /// other usage errors (exit status 2: a results folder in the way) as
    /// input errors of the command line, the rest as they print.
    fn from(e: anyhow::Error) -> Failure {
        if let Some(ie) = e.chain().find_map(|c| c.downcast_ref::<InputError>()) {
            return Failure::Input(ie.clone());
        }
        if cli::exit_status(&e) == 2 {
            return Failure::Input(InputError::new("command line", "", format!("{e:#}")));
        }
        Failure::Other(format!("{e:#}"))
    }
}

impl Failure {
    fn into_py(self, py: Python<'_>) -> PyErr {
        match self {
            Failure::Input(e) => {
                let made = py
                    .import("eha_sweep._errors")
                    .and_then(|m| m.getattr("InputError"))
                    .and_then(|cls| cls.call1((e.file, e.key, e.message)));
                match made {
                    Ok(exc) => PyErr::from_value(exc),
                    Err(err) => err,
                }
            }
            Failure::Other(m) => PyRuntimeError::new_err(m),
        }
    }
}

/// Run `f` with the GIL released; a panic (a bug of the library) becomes a
/// `RuntimeError` instead of crossing into Python.
fn detached<T: Send>(py: Python<'_>, f: impl FnOnce() -> Result<T, Failure> + Send) -> PyResult<T> {
    let out = py.detach(|| {
        catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|payload| {
            let what = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "a panic".to_string());
            Err(Failure::Other(format!("internal error of eha-sweep (a bug; please report it): {what}")))
        })
    });
    out.map_err(|f| f.into_py(py))
}

/// The text of the file at `path`, a case or sweep file. A network file
/// (one with `[[node]]` tables, NETWORKS.md) has no schedule and no
/// horizon to run on: it is refused, saying how a case names it.
fn case_text(path: &Path) -> Result<String, InputError> {
    let file = path.display().to_string();
    let text = eha_sweep::input::read_input_file(path)?;
    let table = eha_sweep::input::parse_toml(&file, &text)?;
    if table.contains_key("node") {
        let own = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        return Err(InputError::new(
            &file,
            "node",
            format!(
                "a network file, which has no horizon or schedule to run on: load a case that names it (`network = {own:?}` and a [simulation] table with t_end_s, docs/NETWORKS.md)"
            ),
        ));
    }
    Ok(text)
}

/// A case planned as `eha-sweep run` plans it, and the backends it has
/// started (a GPU's device is made once).
#[pyclass(frozen, module = "eha_sweep._native")]
struct NativeCase {
    plan: Plan,
    backends: Mutex<Vec<(BackendChoice, Arc<dyn Backend>)>>,
}

/// Read, check and plan a case or sweep file.
#[pyfunction]
fn load(py: Python<'_>, path: PathBuf) -> PyResult<NativeCase> {
    let plan = detached(py, move || {
        let file = path.display().to_string();
        let text = case_text(&path)?;
        let (case, spec) = parse_sweep(&file, &text, &Overrides::default())?;
        Ok(Plan::new(case, spec, Shard::WHOLE)?)
    })?;
    Ok(NativeCase { plan, backends: Mutex::new(Vec::new()) })
}

/// Where `eha-sweep run` writes a study by default (`results/<name>`).
#[pyfunction]
fn default_out(py: Python<'_>, path: PathBuf) -> PyResult<PathBuf> {
    detached(py, move || {
        let file = path.display().to_string();
        let text = case_text(&path)?;
        Ok(parse_sweep(&file, &text, &Overrides::default())?.0.default_out())
    })
}

/// The command line with arguments `argv` (`argv[0]` the program), as
/// `eha-sweep` runs it.
#[pyfunction]
fn run_cli(py: Python<'_>, argv: Vec<String>) -> PyResult<()> {
    detached(py, move || {
        let parsed = <Cli as clap::Parser>::try_parse_from(&argv)
            .map_err(|e| InputError::new("command line", "", e.to_string().trim_end().to_string()))?;
        Ok(cli::run(parsed)?)
    })
}

/// The backend `name` names: `cpu`, `gpu` or `auto`.
fn backend_choice(name: &str) -> Result<BackendChoice, InputError> {
    match name {
        "cpu" => Ok(BackendChoice::Cpu),
        "gpu" => Ok(BackendChoice::Gpu),
        "auto" => Ok(BackendChoice::Auto),
        other => Err(InputError::new(
            evaluate::INPUTS,
            "backend",
            format!("{other:?}: must be \"cpu\", \"gpu\" or \"auto\""),
        )),
    }
}

impl NativeCase {
    /// The backend of `choice` for this plan, started on first use as the
    /// command line starts it ([`cli::select_backend`]).
    fn backend(&self, choice: BackendChoice) -> Result<Arc<dyn Backend>, Failure> {
        let mut started = self.backends.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, b)) = started.iter().find(|(c, _)| *c == choice) {
            return Ok(b.clone());
        }
        let b: Arc<dyn Backend> = Arc::from(cli::select_backend(choice, &self.plan, false)?);
        started.push((choice, b.clone()));
        Ok(b)
    }

    fn run_batch(
        &self,
        names: &[String],
        cols: &[Vec<f64>],
        backend: BackendChoice,
        threads: Option<usize>,
    ) -> Result<evaluate::Evaluation, Failure> {
        let b = self.backend(backend)?;
        let refs: Vec<&[f64]> = cols.iter().map(Vec::as_slice).collect();
        let fallback = CpuBackend::default();
        let go = || evaluate::evaluate(&self.plan, names, &refs, b.as_ref(), Some(&fallback));
        let ev = match threads {
            None => go()?,
            Some(0) => return Err(InputError::new(evaluate::INPUTS, "threads", "0: need at least one thread").into()),
            Some(n) => rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| Failure::Other(format!("a pool of {n} threads: {e}")))?
                .install(go)?,
        };
        Ok(ev)
    }
}

#[pymethods]
impl NativeCase {
    #[getter]
    fn name(&self) -> String {
        self.plan.case.name.clone()
    }

    #[getter]
    fn file(&self) -> String {
        self.plan.case.file.clone()
    }

    #[getter]
    fn network(&self) -> String {
        self.plan.model().name().to_string()
    }

    #[getter]
    fn nodes(&self) -> Vec<String> {
        self.plan.model().nodes().iter().map(|s| s.to_string()).collect()
    }

    /// Every parameter the case sets, resolved, in file units (table order).
    #[getter]
    fn parameters(&self) -> Vec<(String, f64)> {
        self.plan.case.params.iter().filter(|(_, v)| !v.is_nan()).map(|(k, v)| (k.to_string(), v)).collect()
    }

    /// Each uncertain parameter and its distribution as JSON in the sweep
    /// file's syntax (a `relative` range resolved to its `uniform`).
    #[getter]
    fn uncertain(&self) -> PyResult<Vec<(String, String)>> {
        self.plan
            .spec
            .uncertain
            .iter()
            .map(|u| {
                let json = serde_json::to_string(&u.dist).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
                Ok((u.key.clone(), json))
            })
            .collect()
    }

    /// The Spearman matrix over the uncertain parameters, where any pair is
    /// correlated.
    #[getter]
    fn rank_correlation(&self) -> Option<Vec<Vec<f64>>> {
        self.plan.spec.rank_corr.clone()
    }

    /// The Gaussian copula's normal-score correlation `R` (identity where
    /// the inputs are independent).
    #[getter]
    fn normal_correlation(&self) -> Vec<Vec<f64>> {
        let spec = &self.plan.spec;
        Copula::of_ranks(spec.uncertain.len(), spec.rank_corr.as_deref()).normal_correlation().to_vec()
    }

    /// Each limit: its node and temperature (C).
    #[getter]
    fn limits(&self) -> Vec<(String, f64)> {
        self.plan.spec.limits.iter().map(|l| (l.node.clone(), l.limit_c)).collect()
    }

    #[getter]
    fn dt_s(&self) -> f64 {
        self.plan.dt
    }

    #[getter]
    fn t_end_s(&self) -> f64 {
        self.plan.grid.t_end
    }

    #[getter]
    fn samples(&self) -> u64 {
        self.plan.spec.samples
    }

    /// Runs of the study's design (`samples`, or `N (d + 2)` for Saltelli).
    #[getter]
    fn total_runs(&self) -> usize {
        self.plan.total_runs()
    }

    #[getter]
    fn seed(&self) -> u64 {
        self.plan.spec.seed
    }

    #[getter]
    fn method(&self) -> String {
        self.plan.spec.method.name().to_string()
    }

    /// Every column of the case's `variants.csv` and its fixed decimals
    /// (None: written in the shortest form that reads back exactly).
    #[getter]
    fn variants_columns(&self) -> Vec<(String, Option<usize>)> {
        columns(self.plan.model(), &self.plan.spec).into_iter().map(|c| (c.name, c.field.decimals())).collect()
    }

    /// The output columns `evaluate` returns, `status` last.
    #[getter]
    fn output_columns(&self) -> Vec<String> {
        columns(self.plan.model(), &self.plan.spec)
            .into_iter()
            .filter(|c| !matches!(c.field, Field::Index | Field::Sampled(_)))
            .map(|c| c.name)
            .collect()
    }

    /// The study's own draws of runs `lo..hi` (its design through its
    /// copula, as the sweep runs them): one array per uncertain parameter.
    fn design<'py>(&self, py: Python<'py>, lo: usize, hi: usize) -> PyResult<Vec<Bound<'py, PyArray1<f64>>>> {
        let plan = &self.plan;
        let hi = hi.min(plan.total_runs());
        let lo = lo.min(hi);
        let cols: Vec<Vec<f64>> = detached(py, || {
            let params: Vec<_> = (lo..hi).into_par_iter().map(|i| plan.params(i)).collect();
            Ok(plan.spec.uncertain.iter().map(|u| params.iter().map(|p| p.values[u.index]).collect()).collect())
        })?;
        Ok(cols.into_iter().map(|v| PyArray1::from_vec(py, v)).collect())
    }

    /// The uncertain parameters' values at independent unit points (one
    /// array per uncertain parameter, in their order): each its
    /// distribution's quantile, as the designs map a point.
    fn quantiles<'py>(
        &self,
        py: Python<'py>,
        unit: Vec<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Vec<Bound<'py, PyArray1<f64>>>> {
        let unc = &self.plan.spec.uncertain;
        let cols: Vec<Vec<f64>> = unit.iter().map(|a| a.as_array().iter().copied().collect()).collect();
        drop(unit);
        let out = detached(py, || {
            if cols.len() != unc.len() {
                return Err(InputError::new(
                    evaluate::INPUTS,
                    "",
                    format!("{} columns of unit points for {} uncertain parameters", cols.len(), unc.len()),
                )
                .into());
            }
            let rows = cols.first().map_or(0, Vec::len);
            for (u, c) in unc.iter().zip(&cols) {
                if c.len() != rows {
                    return Err(InputError::new(
                        evaluate::INPUTS,
                        u.key.clone(),
                        "every column needs one value per row",
                    )
                    .into());
                }
                if let Some(x) = c.iter().find(|x| !(**x > 0.0 && **x < 1.0)) {
                    return Err(InputError::new(
                        evaluate::INPUTS,
                        u.key.clone(),
                        format!("{x}: a unit point must be in (0, 1)"),
                    )
                    .into());
                }
            }
            let mut out = vec![Vec::with_capacity(rows); unc.len()];
            for r in 0..rows {
                let point: Vec<f64> = cols.iter().map(|c| c[r]).collect();
                for (o, v) in out.iter_mut().zip(eha_sweep::sampling::values_at(unc, &point)) {
                    o.push(v);
                }
            }
            Ok(out)
        })?;
        Ok(out.into_iter().map(|v| PyArray1::from_vec(py, v)).collect())
    }

    /// The rows `columns` (one array per name of `names`) integrated on
    /// `backend` (`cpu`, `gpu`, `auto`) with `threads` workers (None: every
    /// core): the output column names, their values, and the statuses.
    #[pyo3(signature = (names, columns, backend = "cpu", threads = None))]
    #[allow(clippy::type_complexity)]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        names: Vec<String>,
        columns: Vec<PyReadonlyArray1<'py, f64>>,
        backend: &str,
        threads: Option<usize>,
    ) -> PyResult<(Vec<String>, Vec<Bound<'py, PyArray1<f64>>>, Vec<String>)> {
        let choice = backend_choice(backend).map_err(|e| Failure::Input(e).into_py(py))?;
        let cols: Vec<Vec<f64>> = columns.iter().map(|a| a.as_array().iter().copied().collect()).collect();
        drop(columns);
        let ev = detached(py, || self.run_batch(&names, &cols, choice, threads))?;
        let arrays = ev.values.into_iter().map(|v| PyArray1::from_vec(py, v)).collect();
        Ok((ev.names, arrays, ev.status))
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeCase>()?;
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(default_out, m)?)?;
    m.add_function(wrap_pyfunction!(run_cli, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
