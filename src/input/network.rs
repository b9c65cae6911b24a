//! Network files (NETWORKS.md), read and checked: the TOML becomes a
//! [`NetworkDef`] (every key and type checked, unknown keys refused with
//! the closest name), which [`crate::model::network::compile`] turns into
//! a [`Network`]; its errors name the network file and the key
//! (`flow[3].rate`, `node.pump_outlet.volume`, `let.L_m`). The built-in
//! networks (`models/eha.toml`, `models/conventional.toml`) are compiled
//! into the binary, so `model = "eha"` works from any working directory.

use crate::input::{parse_toml, read_input_file, InputError, Section};
use crate::model::network::{
    compile, BoundaryDef, ChannelDef, ConductanceDef, FlowDef, HeatDef, Network, NetworkDef, NodeDef, NodeKindDef,
    NumOrExpr, ParamDef,
};
use crate::model::schedule::ColumnKind;
use std::path::Path;
use std::sync::{Arc, OnceLock};
use toml::Value;

/// The networks that ship with the tool: `model = "<name>"`, and their
/// text. The seed's two models, and the electric EHA of NETWORKS.md's last
/// section (docs/ELECTRIC-EHA.md), an example to copy.
pub const BUILTIN: [(&str, &str); 3] = [
    ("eha", include_str!("../../models/eha.toml")),
    ("conventional", include_str!("../../models/conventional.toml")),
    ("electric-eha", include_str!("../../models/electric-eha.toml")),
];

/// The names of [`BUILTIN`].
pub fn builtin_names() -> Vec<&'static str> {
    BUILTIN.iter().map(|(n, _)| *n).collect()
}

/// A built-in network, compiled once per process (on first use).
pub fn builtin(name: &str) -> Option<Arc<Network>> {
    static CACHE: [OnceLock<Arc<Network>>; 3] = [const { OnceLock::new() }; 3];
    let i = BUILTIN.iter().position(|(n, _)| *n == name)?;
    let (n, text) = BUILTIN[i];
    Some(
        CACHE[i]
            .get_or_init(|| {
                Arc::new(
                    parse(&format!("models/{n}.toml"), text).expect("a built-in network compiles (a test checks it)"),
                )
            })
            .clone(),
    )
}

/// The text of built-in network `name`.
pub fn builtin_text(name: &str) -> Option<&'static str> {
    BUILTIN.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Read and compile the network file at `path`.
pub fn load(path: &Path) -> Result<(Network, String), InputError> {
    let file = path.display().to_string();
    let text = read_input_file(path)?;
    Ok((parse(&file, &text)?, text))
}

const TOP: &[&str] =
    &["name", "description", "doc", "parameters", "channels", "let", "node", "boundary", "flow", "conductance", "heat"];

/// Parse and compile network text; `file` names it in errors.
pub fn parse(file: &str, text: &str) -> Result<Network, InputError> {
    let table = parse_toml(file, text)?;
    let def = read(file, &table)?;
    compile(&def).map_err(|e| InputError::new(file, e.key, e.message))
}

/// An expression field: a string, or a number (its text).
fn expr_opt(sec: &Section, key: &str) -> Result<Option<String>, InputError> {
    match sec.table.get(key) {
        None => Ok(None),
        Some(Value::String(s)) => Ok(Some(s.clone())),
        Some(Value::Integer(i)) => Ok(Some(i.to_string())),
        Some(Value::Float(f)) if f.is_finite() => Ok(Some(format!("{f:?}"))),
        Some(v) => Err(sec
            .err(key, format!("expected an expression (a string) or a number, found {}", crate::input::type_name(v)))),
    }
}

fn expr_req(sec: &Section, key: &str, what: &str) -> Result<String, InputError> {
    expr_opt(sec, key)?.ok_or_else(|| sec.err(key, format!("missing; {what}")))
}

/// A parameter's value or bound: a number (file units) or an expression.
fn num_or_expr(sec: &Section, key: &str) -> Result<Option<NumOrExpr>, InputError> {
    match sec.table.get(key) {
        None => Ok(None),
        Some(Value::String(s)) => Ok(Some(NumOrExpr::Expr(s.clone()))),
        Some(_) => Ok(Some(NumOrExpr::Number(sec.f64(key)?))),
    }
}

fn doc(sec: &Section) -> Result<String, InputError> {
    Ok(sec.str_opt("doc")?.unwrap_or("").to_string())
}

/// The entries of an array of tables `[[key]]`, each with its key path:
/// `key.<id>` where it has a string id, else `key[i]` (from 1).
fn entries<'a>(top: &Section<'a>, key: &str) -> Result<Vec<Section<'a>>, InputError> {
    let Some(v) = top.table.get(key) else { return Ok(Vec::new()) };
    let Value::Array(arr) = v else {
        return Err(top.err(key, format!("expected [[{key}]] entries (an array of tables)")));
    };
    let mut ids: Vec<&str> = Vec::new();
    for e in arr {
        if let Value::Table(t) = e {
            if let Some(Value::String(id)) = t.get("id") {
                ids.push(id.as_str());
            }
        }
    }
    let mut out = Vec::with_capacity(arr.len());
    for (i, e) in arr.iter().enumerate() {
        let Value::Table(t) = e else {
            return Err(top.err(&format!("{key}[{}]", i + 1), "expected a table"));
        };
        let path = match t.get("id") {
            Some(Value::String(id)) if ids.iter().filter(|x| **x == id.as_str()).count() == 1 && !id.is_empty() => {
                format!("{key}.{id}")
            }
            _ => format!("{key}[{}]", i + 1),
        };
        out.push(Section::new(top.file, path, t));
    }
    Ok(out)
}

/// The network file's sections, checked key by key.
/// Long: the network file's tables in order, each check beside its key and its message.
pub fn read(file: &str, table: &toml::Table) -> Result<NetworkDef, InputError> {
    let top = Section::new(file, "", table);
    top.only(TOP)?;
    let name = top.str_opt("name")?.ok_or_else(|| top.err("name", "missing; a network needs a name ([a-z0-9_-]+)"))?;
    let mut def = NetworkDef { name: name.to_string(), ..NetworkDef::default() };
    def.description = top.str_opt("description")?.unwrap_or("").to_string();
    if let Some(ps) = top.table_opt("parameters")? {
        for (k, v) in ps.table.iter() {
            let p = match v {
                Value::Table(t) => {
                    let s = Section::new(file, format!("parameters.{k}"), t);
                    s.only(&["value", "unit", "min", "max", "exclusive", "doc"])?;
                    let value = num_or_expr(&s, "value")?
                        .ok_or_else(|| s.err("value", "missing; a number or an expression of other parameters"))?;
                    ParamDef {
                        name: k.clone(),
                        value,
                        unit: s.str_opt("unit")?.unwrap_or("1").to_string(),
                        min: num_or_expr(&s, "min")?,
                        max: num_or_expr(&s, "max")?,
                        exclusive: s.str_opt("exclusive")?.map(str::to_string),
                        doc: doc(&s)?,
                    }
                }
                _ => ParamDef {
                    name: k.clone(),
                    value: NumOrExpr::Number(ps.f64(k)?),
                    unit: "1".into(),
                    min: None,
                    max: None,
                    exclusive: None,
                    doc: String::new(),
                },
            };
            def.params.push(p);
        }
    }
    if let Some(cs) = top.table_opt("channels")? {
        for k in cs.table.keys() {
            let s = cs.table_opt(k)?.expect("a key of the table");
            s.only(&["nominal", "schedule", "doc"])?;
            let schedule = match s.str_opt("schedule")? {
                None => None,
                Some("frac") => Some(ColumnKind::Frac),
                Some("offset") => Some(ColumnKind::Offset),
                Some(o) => return Err(s.err("schedule", format!("{o:?}: must be \"frac\" or \"offset\""))),
            };
            def.channels.push(ChannelDef {
                id: k.clone(),
                nominal: expr_req(&s, "nominal", "the expression of parameters the channel is relative to")?,
                schedule,
                doc: doc(&s)?,
            });
        }
    }
    if let Some(ls) = top.table_opt("let")? {
        for k in ls.table.keys() {
            def.lets.push((k.clone(), expr_req(&ls, k, "an expression")?));
        }
    }
    for s in entries(&top, "node")? {
        let kind = s.str_opt("kind")?.ok_or_else(|| s.err("kind", "missing; \"oil\" or \"solid\""))?;
        let kind = match kind {
            "oil" => {
                s.only(&["id", "kind", "volume", "pressure", "doc"])?;
                NodeKindDef::Oil {
                    volume: expr_req(&s, "volume", "the oil volume (m^3)")?,
                    pressure: expr_req(&s, "pressure", "the oil pressure (Pa)")?,
                }
            }
            "solid" => {
                s.only(&["id", "kind", "capacity", "doc"])?;
                NodeKindDef::Solid { capacity: expr_req(&s, "capacity", "the heat capacity (J/K)")? }
            }
            o => return Err(s.err("kind", format!("{o:?}: must be \"oil\" or \"solid\""))),
        };
        let id = s.str_opt("id")?.ok_or_else(|| s.err("id", "missing; a node id [a-z][a-z0-9_]*"))?;
        def.nodes.push(NodeDef { id: id.to_string(), kind, doc: doc(&s)? });
    }
    for s in entries(&top, "boundary")? {
        s.only(&["id", "temperature", "pressure", "doc"])?;
        let id = s.str_opt("id")?.ok_or_else(|| s.err("id", "missing; a boundary id [a-z][a-z0-9_]*"))?;
        def.boundaries.push(BoundaryDef {
            id: id.to_string(),
            temperature: expr_req(&s, "temperature", "the boundary's temperature (K in expressions)")?,
            pressure: expr_opt(&s, "pressure")?,
            doc: doc(&s)?,
        });
    }
    for s in entries(&top, "flow")? {
        s.only(&["from", "to", "rate", "drop", "doc"])?;
        def.flows.push(FlowDef {
            from: s.str_opt("from")?.ok_or_else(|| s.err("from", "missing; a node or boundary id"))?.to_string(),
            to: s.str_opt("to")?.ok_or_else(|| s.err("to", "missing; a node or boundary id"))?.to_string(),
            rate: expr_req(&s, "rate", "the volume flow (m^3/s)")?,
            drop: expr_opt(&s, "drop")?,
            doc: doc(&s)?,
        });
    }
    for s in entries(&top, "conductance")? {
        s.only(&["a", "b", "value", "doc"])?;
        def.conductances.push(ConductanceDef {
            a: s.str_opt("a")?.ok_or_else(|| s.err("a", "missing; a node or boundary id"))?.to_string(),
            b: s.str_opt("b")?.ok_or_else(|| s.err("b", "missing; a node or boundary id"))?.to_string(),
            value: expr_req(&s, "value", "the conductance (W/K)")?,
            doc: doc(&s)?,
        });
    }
    for s in entries(&top, "heat")? {
        s.only(&["node", "power", "doc"])?;
        def.heats.push(HeatDef {
            node: s.str_opt("node")?.ok_or_else(|| s.err("node", "missing; a node id"))?.to_string(),
            power: expr_req(&s, "power", "the power into the node (W)")?,
            doc: doc(&s)?,
        });
    }
    Ok(def)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_networks_compile() {
        for (name, _) in BUILTIN {
            let net = builtin(name).unwrap();
            assert_eq!(net.name, name);
        }
        assert_eq!(builtin("eha").unwrap().nodes.len(), 8);
        assert_eq!(builtin("conventional").unwrap().nodes.len(), 4);
        assert!(builtin("nope").is_none());
    }
}
