//! `manifest.json` and the checkpoint of an interrupted run, as typed
//! structs (serde). A manifest is a [`Header`] every command writes and a
//! [`Body`] per kind of study (sweep, rare-event study, simulation,
//! comparison); the file is one flat object with its keys sorted, as it
//! has always been.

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

impl UncertainRecord {
    /// The records of a study's uncertain parameters, in its order.
    pub fn all(uncertain: &[crate::sampling::Uncertain]) -> Vec<UncertainRecord> {
        uncertain.iter().map(|u| UncertainRecord { distribution: u.dist.clone(), parameter: u.key.clone() }).collect()
    }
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

/// `manifest.json`: the header every command writes, then the body of the
/// kind of study the folder holds. The file is one flat JSON object with
/// its keys in alphabetical order (PRODUCT.md), header and body mixed.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Manifest {
    #[serde(flatten)]
    pub header: Header,
    #[serde(flatten)]
    pub body: Body,
}

/// What every command's manifest records: the tool, the study's input
/// files and resolved case, the grid, the files written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub backend: String,
    pub case: String,
    pub command: FolderCommand,
    /// The rank correlations of the uncertain parameters, as the study
    /// resolved them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correlations: Option<Vec<CorrelationRecord>>,
    pub dt_s: f64,
    pub files: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fluid: Option<FluidRecord>,
    /// Every file the study was read from: the sweep or case file first,
    /// then the files of its `base` chain and its network file, each with
    /// its text and hash; `rerun`, `merge` and `compare` read the study from
    /// these, not from the disk. Absent in a folder of an older eha-sweep.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inputs: Option<Vec<InputFile>>,
    pub integrator: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub network: Option<NetworkRecord>,
    pub parameters: BTreeMap<String, f64>,
    pub schedule: ScheduleRecord,
    pub steps: usize,
    /// The study as resolved (the file with its `base` chain applied and
    /// the command line's overrides set), as one TOML table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study: Option<String>,
    pub sweep_file: String,
    pub sweep_file_text: String,
    pub t_end_s: f64,
    pub tool: String,
    pub version: String,
    pub wall_time_s: f64,
}

/// The part of a manifest that depends on the kind of study.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Body {
    /// `run` or `merge` of a sweep (a sampling design).
    Sweep(SweepBody),
    /// `run` of a rare-event study.
    Rare(RareBody),
    Simulate(SimulateBody),
    Compare(CompareBody),
}

/// The design, limits and outcome of a sweep (or of one of its shards).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepBody {
    pub adapter: String,
    pub band_interval_s: f64,
    pub confidence: f64,
    pub coverage: f64,
    pub failed_variants: usize,
    pub fallback_chunks: Vec<String>,
    pub limits_c: BTreeMap<String, f64>,
    /// `merge`: the shard folders it joined.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged_from: Option<Vec<String>>,
    #[serde(with = "design_method")]
    pub method: crate::sampling::Method,
    pub model: String,
    /// Whether the folder holds one shard of the design, not all of it.
    pub partial: bool,
    pub runs: usize,
    pub samples: u64,
    pub seed: u64,
    pub shard: ShardRecord,
    pub step_accuracy: StepAccuracy,
    pub uncertain: Vec<UncertainRecord>,
    pub variant_steps_per_s: f64,
}

/// The methods, limits and cost of a rare-event study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RareBody {
    pub adapter: String,
    pub confidence: f64,
    pub limits_c: BTreeMap<String, f64>,
    /// Written `"rare: subset, importance"`.
    #[serde(with = "rare_methods")]
    pub method: Vec<crate::input::rare::RareMethod>,
    pub model: String,
    pub runs: usize,
    pub seed: u64,
    pub step_accuracy: StepAccuracy,
    pub uncertain: Vec<UncertainRecord>,
}

/// The networks a simulation ran and its step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimulateBody {
    pub models: Vec<String>,
    pub stable_step_s: f64,
    pub step_accuracy: StepAccuracy,
}

/// The two folders a comparison paired, and the design of the second.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompareBody {
    pub adapter: String,
    /// The two results folders, a then b.
    pub compared: Vec<String>,
    pub confidence: f64,
    pub coverage: f64,
    pub limits_c: BTreeMap<String, f64>,
    #[serde(with = "design_method")]
    pub method: crate::sampling::Method,
    pub model: String,
    /// The variants paired.
    pub runs: usize,
    pub samples: u64,
    pub seed: u64,
}

/// A design's `method` as its name (`"lhs"`).
mod design_method {
    use crate::sampling::Method;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(m: &Method, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(m.name())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Method, D::Error> {
        let s = String::deserialize(d)?;
        Method::parse(&s).ok_or_else(|| serde::de::Error::custom(format!("{s:?}: an unknown method")))
    }
}

/// A rare-event study's `method`: `"rare: "` and its methods' names.
mod rare_methods {
    use crate::input::rare::RareMethod;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(ms: &[RareMethod], s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(&format_args!("rare: {}", ms.iter().map(|m| m.name()).collect::<Vec<_>>().join(", ")))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<RareMethod>, D::Error> {
        let s = String::deserialize(d)?;
        let unknown = || serde::de::Error::custom(format!("{s:?}: an unknown rare-event method"));
        let list = s.strip_prefix("rare: ").ok_or_else(unknown)?;
        list.split(", ").map(RareMethod::parse).collect::<Option<Vec<_>>>().ok_or_else(unknown)
    }
}

impl<'de> Deserialize<'de> for Manifest {
    /// The header, then the body its command (and, for `run`, its method)
    /// names.
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Manifest, D::Error> {
        use serde::de::Error;
        let v = serde_json::Value::deserialize(d)?;
        let header: Header = serde_json::from_value(v.clone()).map_err(D::Error::custom)?;
        let rare = v.get("method").and_then(|m| m.as_str()).is_some_and(|m| m.starts_with("rare"));
        let body = match header.command {
            FolderCommand::Simulate => serde_json::from_value(v).map(Body::Simulate),
            FolderCommand::Compare => serde_json::from_value(v).map(Body::Compare),
            FolderCommand::Run | FolderCommand::Merge if rare => serde_json::from_value(v).map(Body::Rare),
            FolderCommand::Run | FolderCommand::Merge => serde_json::from_value(v).map(Body::Sweep),
        };
        Ok(Manifest { header, body: body.map_err(D::Error::custom)? })
    }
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

impl Header {
    /// The header of `case` run by `command`; its `files` and wall time
    /// are set when the folder is written.
    pub fn of(case: &Case, command: FolderCommand, backend: &str, dt_s: f64, steps: usize) -> Header {
        Header {
            backend: backend.to_string(),
            case: case.name.clone(),
            command,
            correlations: correlations(case),
            dt_s,
            files: Vec::new(),
            fluid: case.fluid.as_ref().map(FluidRecord::of),
            inputs: Some(case.inputs.iter().map(|(p, t)| InputFile::of(p, t)).collect()),
            integrator: case.simulation.integrator.name().to_string(),
            network: Some(NetworkRecord::of(case)),
            parameters: parameters(&case.params),
            schedule: case.schedule.record(),
            steps,
            study: Some(case.resolved_text()),
            sweep_file: case.file.clone(),
            sweep_file_text: case.text.clone(),
            t_end_s: case.simulation.t_end_s,
            tool: "eha-sweep".to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            wall_time_s: 0.0,
        }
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
}

impl Manifest {
    /// The file's text: pretty JSON and a final newline.
    pub fn to_json(&self) -> String {
        // Through a JSON value, whose object keeps its keys sorted: header
        // and body interleave in alphabetical order.
        let v = serde_json::to_value(self).expect("plain values");
        serde_json::to_string_pretty(&v).expect("plain values") + "\n"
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

    pub fn read(path: &Path) -> std::io::Result<Checkpoint> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text).map_err(|e| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: unreadable checkpoint: {e}", path.display()),
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every committed folder's manifest reads into the body of its kind
    /// and writes back to the same JSON object, key for key.
    #[test]
    fn committed_manifests_read_back_as_written() {
        let results = Path::new(env!("CARGO_MANIFEST_DIR")).join("results");
        let mut kinds = std::collections::BTreeSet::new();
        for entry in std::fs::read_dir(&results).unwrap() {
            let dir = entry.unwrap().path();
            let text = match std::fs::read_to_string(dir.join("manifest.json")) {
                Ok(t) => t,
                Err(_) => continue,
            };
            let m = Manifest::read(&dir).unwrap();
            kinds.insert(match &m.body {
                Body::Sweep(_) => "sweep",
                Body::Rare(_) => "rare",
                Body::Simulate(_) => "simulate",
                Body::Compare(_) => "compare",
            });
            let was: serde_json::Value = serde_json::from_str(&text).unwrap();
            let now: serde_json::Value = serde_json::from_str(&m.to_json()).unwrap();
            assert_eq!(was, now, "{}", dir.display());
        }
        assert_eq!(kinds.len(), 4, "{kinds:?}");
    }

    #[test]
    fn keys_are_written_sorted_and_the_body_follows_the_command() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/rare-hot-day");
        let mut m = Manifest::read(&dir).unwrap();
        let text = m.to_json();
        let keys: Vec<&str> =
            text.lines().filter(|l| l.starts_with("  \"")).map(|l| l.trim().split('"').nth(1).unwrap()).collect();
        let mut sorted = keys.clone();
        sorted.sort();
        assert_eq!(keys, sorted);
        assert!(matches!(&m.body, Body::Rare(r) if r.method.len() == 4));
        // A rare study's method names a design: no body reads it.
        m.header.command = FolderCommand::Simulate;
        assert!(serde_json::from_str::<Manifest>(&m.to_json()).is_err());
    }

    #[test]
    fn methods_read_back_as_written() {
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct D(#[serde(with = "design_method")] crate::sampling::Method);
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct R(#[serde(with = "rare_methods")] Vec<crate::input::rare::RareMethod>);
        for text in ["\"lhs\"", "\"saltelli\""] {
            let d: D = serde_json::from_str(text).unwrap();
            assert_eq!(serde_json::to_string(&d).unwrap(), text);
        }
        for text in ["\"rare: subset, importance, mc\"", "\"rare: form\""] {
            let r: R = serde_json::from_str(text).unwrap();
            assert_eq!(serde_json::to_string(&r).unwrap(), text);
        }
        assert!(serde_json::from_str::<R>("\"rare: sorcery\"").unwrap_err().to_string().contains("rare-event"));
        assert!(serde_json::from_str::<D>("\"latin\"").is_err());
        assert_eq!(serde_json::to_string(&FolderCommand::Simulate).unwrap(), "\"simulate\"");
        assert!(serde_json::from_str::<FolderCommand>("\"check\"").is_err());
    }
}
