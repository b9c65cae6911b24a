//! Pure exporters (results in, bytes out) and the atomic results folder.
//!
//! Numbers are written with fixed decimals so that the same results give the
//! same bytes on every machine and thread count.

use crate::input::case::Case;
use crate::jobs::simulate::{Simulation, Trace};
use crate::model::params::SPECS;
use crate::model::schedule::Schedule;
use serde_json::{json, Map, Value};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `time_s`, then one `<node>_c` column per node.
pub fn timeseries_csv(trace: &Trace) -> String {
    let mut s = String::from("time_s");
    for node in trace.kind.nodes() {
        let _ = write!(s, ",{node}_c");
    }
    s.push('\n');
    for (t, row) in trace.time_s.iter().zip(&trace.temps_c) {
        let _ = write!(s, "{t:.3}");
        for v in row {
            let _ = write!(s, ",{v:.4}");
        }
        s.push('\n');
    }
    s
}

fn opt(v: Option<f64>, decimals: usize) -> String {
    v.map(|x| format!("{x:.decimals$}")).unwrap_or_default()
}

/// Per model and node: steady state, peak, time of peak, final, rise times.
pub fn steady_state_csv(sim: &Simulation) -> String {
    let mut s = String::from("model,node,steady_c,peak_c,t_peak_s,final_c,rise_63_s,rise_90_s\n");
    let traces = std::iter::once(&sim.eha).chain(sim.conventional.as_ref());
    for tr in traces {
        let model = match tr.kind {
            crate::model::ModelKind::Eha => "eha",
            crate::model::ModelKind::Conventional => "conventional",
        };
        for (k, node) in tr.kind.nodes().iter().enumerate() {
            let _ = writeln!(
                s,
                "{model},{node},{},{:.4},{:.3},{:.4},{},{}",
                opt(tr.steady_c.as_ref().map(|v| v[k]), 4),
                crate::model::params::to_celsius(tr.extremes.peak[k]),
                tr.extremes.t_peak[k],
                crate::model::params::to_celsius(tr.extremes.last[k]),
                opt(tr.rise_63_s[k], 3),
                opt(tr.rise_90_s[k], 3),
            );
        }
    }
    s
}

/// Every resolved parameter under its MODEL.md name, in file units.
pub fn parameters_json(p: &crate::model::params::Params) -> Value {
    let mut m = Map::new();
    for s in SPECS {
        m.insert(s.key.to_string(), json!(p.get(s.key).unwrap()));
    }
    Value::Object(m)
}

/// The schedule as JSON.
pub fn schedule_json(s: &Schedule) -> Value {
    json!({
        "time_s": s.time_s,
        "omega_frac": s.omega_frac,
        "p_high_frac": s.p_high_frac,
        "phi_frac": s.phi_frac,
        "T_a_offset": s.t_a_offset,
    })
}

/// The parts of a manifest every job shares.
pub fn manifest_base(case: &Case, command: &str) -> Map<String, Value> {
    let mut m = Map::new();
    m.insert("tool".into(), json!("eha-sweep"));
    m.insert("version".into(), json!(env!("CARGO_PKG_VERSION")));
    m.insert("command".into(), json!(command));
    m.insert("case".into(), json!(case.name));
    m.insert("sweep_file".into(), json!(case.file));
    m.insert("sweep_file_text".into(), json!(case.text));
    m.insert("parameters".into(), parameters_json(&case.params));
    m.insert("schedule".into(), schedule_json(&case.schedule));
    m.insert("t_end_s".into(), json!(case.simulation.t_end_s));
    m
}

/// The manifest of `simulate`.
pub fn simulate_manifest(case: &Case, sim: &Simulation, wall_s: f64) -> String {
    let mut m = manifest_base(case, "simulate");
    m.insert("integrator".into(), json!(case.simulation.integrator.name()));
    m.insert("dt_s".into(), json!(sim.dt_s));
    m.insert("stable_step_s".into(), json!(sim.stable_step_s));
    m.insert("steps".into(), json!(sim.steps));
    m.insert(
        "models".into(),
        json!(if sim.conventional.is_some() { vec!["eha", "conventional"] } else { vec!["eha"] }),
    );
    m.insert("backend".into(), json!("cpu"));
    m.insert("wall_time_s".into(), json!(wall_s));
    let mut files = vec!["timeseries.csv", "steady_state.csv", "temperatures.png", "temperatures.svg", "manifest.json"];
    if sim.conventional.is_some() {
        files.insert(1, "conventional_timeseries.csv");
    }
    m.insert("files".into(), json!(files));
    serde_json::to_string_pretty(&Value::Object(m)).expect("JSON of plain values") + "\n"
}

/// A results folder written atomically: files go into a hidden staging
/// folder beside the target, which is renamed into place by [`commit`]
/// (and removed if the job fails or is dropped uncommitted).
///
/// [`commit`]: OutputDir::commit
pub struct OutputDir {
    target: PathBuf,
    staging: PathBuf,
    force: bool,
    committed: bool,
    /// Keep the staging folder when dropped uncommitted (resumable runs).
    keep: bool,
}

impl OutputDir {
    /// The target's name and parent folder, after the `--force` check.
    fn locate(target: &Path, force: bool) -> Result<(String, PathBuf), OutputError> {
        if target.exists() && !force {
            return Err(OutputError::Exists(target.to_path_buf()));
        }
        let name = target.file_name().and_then(|s| s.to_str()).unwrap_or("results").to_string();
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        Ok((name, parent))
    }

    /// Prepare to write `target`. An existing `target` is an error unless
    /// `force`, in which case it is replaced at commit.
    pub fn create(target: &Path, force: bool) -> Result<OutputDir, OutputError> {
        let (name, parent) = OutputDir::locate(target, force)?;
        std::fs::create_dir_all(&parent).map_err(|e| OutputError::Io(parent.clone(), e))?;
        let staging = parent.join(format!(".{name}.incomplete-{}", std::process::id()));
        if staging.exists() {
            let _ = std::fs::remove_dir_all(&staging);
        }
        std::fs::create_dir(&staging).map_err(|e| OutputError::Io(staging.clone(), e))?;
        Ok(OutputDir { target: target.to_path_buf(), staging, force, committed: false, keep: false })
    }

    /// Like [`create`](OutputDir::create), with a staging folder whose name
    /// does not depend on the process (`.<name>.incomplete`), kept when the
    /// job fails or is interrupted so that `--resume` can continue it. With
    /// `resume` the existing staging folder is reused (an error if there is
    /// none); without it an old one is removed.
    pub fn resumable(target: &Path, force: bool, resume: bool) -> Result<OutputDir, OutputError> {
        let (name, parent) = OutputDir::locate(target, force)?;
        let staging = parent.join(format!(".{name}.incomplete"));
        if resume {
            if !staging.join("checkpoint.json").exists() {
                return Err(OutputError::NothingToResume(staging));
            }
        } else {
            std::fs::create_dir_all(&parent).map_err(|e| OutputError::Io(parent.clone(), e))?;
            if staging.exists() {
                std::fs::remove_dir_all(&staging).map_err(|e| OutputError::Io(staging.clone(), e))?;
            }
            std::fs::create_dir(&staging).map_err(|e| OutputError::Io(staging.clone(), e))?;
        }
        // Kept on failure: `committed` doubles as "do not remove".
        Ok(OutputDir { target: target.to_path_buf(), staging, force, committed: false, keep: true })
    }

    /// Write a file atomically inside the staging folder (temporary name,
    /// then rename), for checkpoints.
    pub fn write_atomic(&self, name: &str, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
        let tmp = self.staging.join(format!("{name}.tmp"));
        std::fs::write(&tmp, bytes).map_err(|e| OutputError::Io(tmp.clone(), e))?;
        let p = self.staging.join(name);
        std::fs::rename(&tmp, &p).map_err(|e| OutputError::Io(p, e))
    }

    /// Where files are being written.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// Write one file into the staging folder.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
        let p = self.staging.join(name);
        std::fs::write(&p, bytes).map_err(|e| OutputError::Io(p, e))
    }

    /// Move the finished folder into place.
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        if self.target.exists() {
            if !self.force {
                return Err(OutputError::Exists(self.target.clone()));
            }
            std::fs::remove_dir_all(&self.target).map_err(|e| OutputError::Io(self.target.clone(), e))?;
        }
        std::fs::rename(&self.staging, &self.target).map_err(|e| OutputError::Io(self.target.clone(), e))?;
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.committed && !self.keep {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

/// Failures of the results folder.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{0}: the results folder exists; pass --force to replace it, or --out to write elsewhere")]
    Exists(PathBuf),
    #[error("{0}: nothing to resume (no checkpoint); run without --resume")]
    NothingToResume(PathBuf),
    #[error("{0}: cannot write: {1}")]
    Io(PathBuf, #[source] std::io::Error),
}
