//! What defines a study, in one place: the case as resolved (every base
//! applied, the flags set), the design (seed, samples, method, runs) and
//! the step. `--resume` fingerprints it (with the shard and the backend),
//! `merge` requires it of every shard, and `merge`, `compare` and `rerun`
//! check that a folder's manifest still plans to the study it records.

use crate::engine::plan::Plan;
use crate::io::manifest::{Header, SweepBody};

/// A study's identity.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyIdentity {
    /// The resolved study as TOML text (a folder written before the
    /// manifest recorded it: its sweep file's text).
    pub study: String,
    pub seed: u64,
    pub samples: u64,
    pub method: crate::sampling::Method,
    pub runs: usize,
    pub dt_s: f64,
}

/// Where two identities differ: the field (a key of the study such as
/// `parameters.T_0`, or `seed`, `samples`, ...) and its two values.
#[derive(Clone, Debug, PartialEq)]
pub struct Difference {
    pub key: String,
    pub was: String,
    pub is: String,
}

impl StudyIdentity {
    /// The identity of a planned study.
    pub fn of_plan(plan: &Plan) -> StudyIdentity {
        StudyIdentity {
            study: plan.case.resolved_text(),
            seed: plan.spec.seed,
            samples: plan.spec.samples,
            method: plan.spec.method,
            runs: plan.total_runs(),
            dt_s: plan.dt,
        }
    }

    /// The identity a sweep's manifest (header and body) records.
    pub fn of_sweep(m: &Header, body: &SweepBody) -> StudyIdentity {
        StudyIdentity {
            study: m.study.clone().unwrap_or_else(|| m.sweep_file_text.clone()),
            seed: body.seed,
            samples: body.samples,
            method: body.method,
            runs: body.runs,
            dt_s: m.dt_s,
        }
    }

    /// The first field where `self` (what was) and `now` differ: a key of
    /// the study where both parse as TOML (`parameters.T_0`), else
    /// `study`, then the design and the step.
    pub fn difference(&self, now: &StudyIdentity) -> Option<Difference> {
        if self.study != now.study {
            let keyed = match (self.study.parse::<toml::Table>(), now.study.parse::<toml::Table>()) {
                (Ok(a), Ok(b)) => table_difference("", &a, &b),
                _ => None,
            };
            return Some(keyed.unwrap_or_else(|| Difference {
                key: "study".to_string(),
                was: "one text".to_string(),
                is: "another".to_string(),
            }));
        }
        let show = |v: &dyn std::fmt::Display| v.to_string();
        let fields: [(&str, String, String); 5] = [
            ("seed", show(&self.seed), show(&now.seed)),
            ("samples", show(&self.samples), show(&now.samples)),
            ("method", show(&self.method.name()), show(&now.method.name())),
            ("runs", show(&self.runs), show(&now.runs)),
            ("dt_s", show(&self.dt_s), show(&now.dt_s)),
        ];
        fields.into_iter().find(|(_, a, b)| a != b).map(|(key, was, is)| Difference { key: key.to_string(), was, is })
    }

    /// The checkpoint fingerprint of this study run as `shard` (k/n) on
    /// `backend`, by this version of eha-sweep.
    pub fn fingerprint(&self, shard: (u64, u64), backend: &str) -> String {
        format!(
            "{:016x}",
            fnv1a(&format!(
                "{}|{}|{}|{}|{}|{}/{}|{}|{}",
                self.study,
                self.seed,
                self.samples,
                self.method.name(),
                self.dt_s,
                shard.0,
                shard.1,
                backend,
                env!("CARGO_PKG_VERSION")
            ))
        )
    }
}

/// FNV-1a, to fingerprint what a checkpoint belongs to.
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The first key where the tables `a` and `b` differ, with both values
/// (`absent` where a table lacks it), keys in order, depth first.
fn table_difference(path: &str, a: &toml::Table, b: &toml::Table) -> Option<Difference> {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for k in keys {
        let key = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
        match (a.get(k), b.get(k)) {
            (Some(x), Some(y)) if x == y => {}
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => return table_difference(&key, x, y),
            (x, y) => {
                let show = |v: Option<&toml::Value>| v.map_or("absent".to_string(), |v| v.to_string());
                return Some(Difference { key, was: show(x), is: show(y) });
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(study: &str) -> StudyIdentity {
        StudyIdentity {
            study: study.to_string(),
            seed: 1,
            samples: 100,
            method: crate::sampling::Method::Lhs,
            runs: 100,
            dt_s: 0.2,
        }
    }

    #[test]
    fn a_difference_names_the_first_field_that_changed() {
        let a = id("[parameters]\nT_0 = 20.0\nk = 1.0\n");
        assert_eq!(a.difference(&a.clone()), None);
        let b = id("[parameters]\nT_0 = 25.0\nk = 1.0\n");
        let d = a.difference(&b).unwrap();
        assert_eq!((d.key.as_str(), d.was.as_str(), d.is.as_str()), ("parameters.T_0", "20.0", "25.0"));
        let c = id("[parameters]\nT_0 = 20.0\n");
        assert_eq!(a.difference(&c).unwrap().key, "parameters.k");
        assert_eq!(a.difference(&c).unwrap().is, "absent");
        let mut s = a.clone();
        s.seed = 2;
        assert_eq!(a.difference(&s).unwrap().key, "seed");
        let mut t = a.clone();
        t.dt_s = 0.1;
        assert_eq!(a.difference(&t).unwrap().key, "dt_s");
        assert_eq!(id("not = [toml").difference(&id("x = 1")).unwrap().key, "study");
    }

    #[test]
    fn the_fingerprint_changes_with_the_study_the_shard_and_the_backend() {
        let a = id("[parameters]\nT_0 = 20.0\n");
        let f = a.fingerprint((1, 1), "cpu");
        assert_eq!(f, a.clone().fingerprint((1, 1), "cpu"));
        assert_ne!(f, a.fingerprint((1, 2), "cpu"));
        assert_ne!(f, a.fingerprint((1, 1), "gpu"));
        assert_ne!(f, id("[parameters]\nT_0 = 21.0\n").fingerprint((1, 1), "cpu"));
        let mut s = a.clone();
        s.samples = 101;
        assert_ne!(f, s.fingerprint((1, 1), "cpu"));
    }
}
