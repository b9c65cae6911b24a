//! `manifest.json` and the checkpoint of an interrupted run, as typed
//! structs (serde). Fields are declared in alphabetical order, the order
//! the file has always had; the fields a command does not write are
//! `None` and left out.

use crate::input::case::Case;
use crate::input::InputError;
use crate::model::params::Params;
use crate::model::schedule::ScheduleRecord;
use crate::sampling::Dist;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Which runs of the design a folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardRecord {
    pub end_run: usize,
    pub first_run: usize,
    pub k: u64,
    pub n: u64,
}

/// One uncertain parameter and its distribution in the sweep file's syntax.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UncertainRecord {
    pub distribution: Dist,
    pub parameter: String,
}

/// One input file a study was read from: its path as shown (relative to
/// the working directory it ran in), its SHA-256 and its whole text.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputFile {
    pub path: String,
    pub sha256: String,
    pub text: String,
}

impl InputFile {
    pub fn of(path: &str, text: &str) -> InputFile {
        use sha2::Digest;
        let digest = sha2::Sha256::digest(text.as_bytes());
        InputFile {
            path: path.to_string(),
            sha256: digest.iter().map(|b| format!("{b:02x}")).collect(),
            text: text.to_string(),
        }
    }
}

/// A rank correlation of two uncertain parameters (`[[correlation]]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorrelationRecord {
    pub a: String,
    pub b: String,
    pub rank: f64,
}

/// The command that wrote a results folder (`command` in its manifest).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FolderCommand {
    Run,
    Merge,
    Simulate,
    Compare,
}

/// How a study drew its variants (`method` in its manifest): a sampling
/// design (`"lhs"`), or a rare-event study and its methods
/// (`"rare: subset, importance"`).
#[derive(Clone, Debug, PartialEq)]
pub enum StudyMethod {
    Design(crate::sampling::Method),
    Rare(Vec<crate::input::rare::RareMethod>),
}

impl std::fmt::Display for StudyMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StudyMethod::Design(m) => f.write_str(m.name()),
            StudyMethod::Rare(ms) => {
                write!(f, "rare: {}", ms.iter().map(|m| m.name()).collect::<Vec<_>>().join(", "))
            }
        }
    }
}

impl std::str::FromStr for StudyMethod {
    type Err = String;

    fn from_str(s: &str) -> Result<StudyMethod, String> {
        if let Some(list) = s.strip_prefix("rare: ") {
            let methods: Option<Vec<_>> = list.split(", ").map(crate::input::rare::RareMethod::parse).collect();
            return methods.map(StudyMethod::Rare).ok_or_else(|| format!("{s:?}: an unknown rare-event method"));
        }
        crate::sampling::Method::parse(s).map(StudyMethod::Design).ok_or_else(|| format!("{s:?}: an unknown method"))
    }
}

impl Serialize for StudyMethod {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for StudyMethod {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<StudyMethod, D::Error> {
        String::deserialize(d)?.parse().map_err(serde::de::Error::custom)
    }
}

/// `manifest.json` of `run`, `merge` and `simulate`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapter: Option<String>,
    pub backend: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub band_interval_s: Option<f64>,
    pub case: String,
    pub command: FolderCommand,
    /// `compare`: the two results folders, a then b.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compared: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    /// The rank correlations of the uncertain parameters, as the study
    /// resolved them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correlations: Option<Vec<CorrelationRecord>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coverage: Option<f64>,
    pub dt_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failed_variants: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fallback_chunks: Option<Vec<String>>,
    pub files: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fluid: Option<FluidRecord>,
    /// Every file the study was read from: the sweep or case file first,
    /// then the files of its `base` chain and its network file, each with
    /// its text and hash; `rerun`, `merge` and `compare` read the study from
    /// these, not from the disk.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inputs: Option<Vec<InputFile>>,
    pub integrator: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits_c: Option<BTreeMap<String, f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged_from: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<StudyMethod>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub models: Option<Vec<String>>,
    pub parameters: BTreeMap<String, f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partial: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub runs: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<u64>,
    pub schedule: ScheduleRecord,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<NetworkRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stable_step_s: Option<f64>,
    /// How accurate the step is: halving it moves the recorded
    /// temperatures of the check draws by at most this much.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_accuracy: Option<StepAccuracy>,
    pub steps: usize,
    /// The study as resolved (the file with its `base` chain applied and
    /// the command line's overrides set), as one TOML table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study: Option<String>,
    pub sweep_file: String,
    pub sweep_file_text: String,
    pub t_end_s: f64,
    pub tool: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertain: Option<Vec<UncertainRecord>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant_steps_per_s: Option<f64>,
    pub version: String,
    pub wall_time_s: f64,
}

/// The network a study ran: its name, node count and where it came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetworkRecord {
    pub name: String,
    pub nodes: usize,
    /// `built-in "eha"` or the network file's path.
    pub source: String,
    /// The network file's text: what physics ran, whatever the file says
    /// later (or whichever version of the tool's built-in).
    pub text: String,
}

impl NetworkRecord {
    pub fn of(case: &Case) -> NetworkRecord {
        NetworkRecord {
            name: case.model.name().to_string(),
            nodes: case.model.node_count(),
            source: case.source.describe(),
            text: case.source.text().to_string(),
        }
    }
}

/// The `[[correlation]]` entries of `case`'s resolved table, if any.
fn correlations(case: &Case) -> Option<Vec<CorrelationRecord>> {
    let list = case.table.get("correlation")?.as_array()?;
    let get = |t: &toml::Table, k: &str| t.get(k).and_then(|v| v.as_str()).unwrap_or_default().to_string();
    Some(
        list.iter()
            .filter_map(|v| v.as_table())
            .map(|t| CorrelationRecord {
                a: get(t, "a"),
                b: get(t, "b"),
                rank: t.get("rank").and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64))).unwrap_or(f64::NAN),
            })
            .collect(),
    )
}

/// The accuracy check of a study's step (`engine::accuracy`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepAccuracy {
    /// Whether the step is the user's `dt_s` (checked, not changed).
    pub fixed: bool,
    /// The largest change of a recorded temperature (K) when the step is
    /// halved; null where a check draw fails at the step and not at its
    /// half (the step does not resolve it), or where every check draw
    /// fails at both (the step is not checked).
    pub halving_change_k: Option<f64>,
    /// The automatic step of the stability bound alone (s).
    pub stable_step_s: f64,
    pub tolerance_k: f64,
    /// Whether the step was checked and meets the tolerance.
    pub within_tolerance: bool,
}

impl StepAccuracy {
    pub fn of(c: &crate::engine::accuracy::StepCheck) -> StepAccuracy {
        StepAccuracy {
            fixed: c.fixed,
            halving_change_k: (c.halving_change_k.is_finite() && c.compared > 0).then_some(c.halving_change_k),
            stable_step_s: c.stable_dt,
            tolerance_k: c.tolerance_k,
            within_tolerance: c.compared > 0 && c.meets_tolerance(),
        }
    }
}

/// The fluid preset a case names: which of its values the parameters took
/// and which `[parameters]` overrode, and its published limits (C).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FluidRecord {
    pub preset: String,
    pub from_preset: Vec<String>,
    pub overridden: Vec<String>,
    pub max_continuous_c: Option<f64>,
    pub max_short_term_c: Option<f64>,
    pub max_use_c: Option<f64>,
    pub min_operating_c: Option<f64>,
}

impl FluidRecord {
    pub fn of(f: &crate::input::case::FluidChoice) -> FluidRecord {
        FluidRecord {
            preset: f.preset.name.to_string(),
            from_preset: f.from_preset.iter().map(|s| s.to_string()).collect(),
            overridden: f.overridden.iter().map(|s| s.to_string()).collect(),
            max_continuous_c: f.preset.max_continuous_c,
            max_short_term_c: f.preset.max_short_term_c,
            max_use_c: f.preset.max_use_c,
            min_operating_c: f.preset.min_operating_c,
        }
    }
}

/// Every resolved parameter under its MODEL.md name, in file units (the
/// oil law's only where the case has one).
pub fn parameters(p: &Params) -> BTreeMap<String, f64> {
    p.iter().filter(|(_, v)| !v.is_nan()).map(|(k, v)| (k.to_string(), v)).collect()
}

impl Manifest {
    /// The fields every command writes, for `case` run by `command`.
    pub fn base(case: &Case, command: FolderCommand, backend: &str, dt_s: f64, steps: usize) -> Manifest {
        Manifest {
            adapter: None,
            backend: backend.to_string(),
            band_interval_s: None,
            case: case.name.clone(),
            command,
            compared: None,
            confidence: None,
            correlations: correlations(case),
            coverage: None,
            dt_s,
            failed_variants: None,
            fallback_chunks: None,
            files: Vec::new(),
            fluid: case.fluid.as_ref().map(FluidRecord::of),
            inputs: Some(case.inputs.iter().map(|(p, t)| InputFile::of(p, t)).collect()),
            integrator: case.simulation.integrator.name().to_string(),
            limits_c: None,
            merged_from: None,
            method: None,
            model: None,
            models: None,
            parameters: parameters(&case.params),
            partial: None,
            runs: None,
            samples: None,
            schedule: case.schedule.record(),
            seed: None,
            shard: None,
            network: Some(NetworkRecord::of(case)),
            stable_step_s: None,
            step_accuracy: None,
            steps,
            study: Some(case.resolved_text()),
            sweep_file: case.file.clone(),
            sweep_file_text: case.text.clone(),
            t_end_s: case.simulation.t_end_s,
            tool: "eha-sweep".to_string(),
            uncertain: None,
            variant_steps_per_s: None,
            version: env!("CARGO_PKG_VERSION").to_string(),
            wall_time_s: 0.0,
        }
    }

    /// The file's text: pretty JSON and a final newline.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("plain values") + "\n"
    }

    /// The input files the study was read from, as (path, text) for
    /// [`crate::input::from_recorded`]; an error for a folder written by an
    /// older eha-sweep, whose manifest does not record them.
    pub fn recorded_inputs(&self, dir: &Path) -> Result<Vec<(String, String)>, InputError> {
        let shown = dir.join("manifest.json").display().to_string();
        let files = self.inputs.as_ref().ok_or_else(|| {
            InputError::new(
                &shown,
                "inputs",
                "missing: the folder was written by an older eha-sweep, whose manifest does not record the study's input files; run its sweep file again",
            )
        })?;
        for f in files {
            if InputFile::of(&f.path, &f.text).sha256 != f.sha256 {
                return Err(InputError::new(
                    &shown,
                    "inputs",
                    format!(
                        "{}: the recorded text does not match its recorded sha256 (the manifest was edited)",
                        f.path
                    ),
                ));
            }
        }
        Ok(files.iter().map(|f| (f.path.clone(), f.text.clone())).collect())
    }

    /// Read the manifest of a results folder.
    pub fn read(dir: &Path) -> Result<Manifest, InputError> {
        let path = dir.join("manifest.json");
        let shown = path.display().to_string();
        let text = crate::input::read_input_file(&path)?;
        serde_json::from_str(&text)
            .map_err(|e| InputError::new(&shown, "", format!("not a manifest of this version of eha-sweep: {e}")))
    }
}

/// The checkpoint of an interrupted run (`checkpoint.json` in the staging
/// folder): what it belongs to, how far it got, where its bands are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The band histograms of the finished chunks (a file of its own per
    /// checkpoint, so a kill between two writes leaves a consistent pair).
    pub bands: String,
    /// Bytes of `variants.csv` that belong to the finished chunks.
    pub csv_bytes: u64,
    pub fallback_chunks: Vec<String>,
    /// What must not change between the run and its resumption.
    pub fingerprint: String,
    pub rows: usize,
    /// The study as resolved (as the manifest's `study`), so that a
    /// refused resume can name the field that changed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study: Option<String>,
}

impl Checkpoint {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("plain values")
    }

    pub fn read(path: &Path) -> Result<Checkpoint, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: unreadable checkpoint: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_and_command_read_back_as_written() {
        for text in ["lhs", "saltelli", "rare: subset, importance, mc", "rare: form"] {
            let m: StudyMethod = text.parse().unwrap();
            assert_eq!(m.to_string(), text);
            let json = serde_json::to_string(&m).unwrap();
            assert_eq!(serde_json::from_str::<StudyMethod>(&json).unwrap(), m);
        }
        assert!(matches!("rare: subset".parse(), Ok(StudyMethod::Rare(_))));
        assert!("rare: sorcery".parse::<StudyMethod>().unwrap_err().contains("rare-event"));
        assert!("latin".parse::<StudyMethod>().is_err());
        assert_eq!(serde_json::to_string(&FolderCommand::Simulate).unwrap(), "\"simulate\"");
        assert!(serde_json::from_str::<FolderCommand>("\"check\"").is_err());
    }
}
