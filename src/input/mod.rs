//! Input errors and the small toolkit that reads checked values out of a
//! parsed TOML table: every error names the file, the key (its path in the
//! TOML) and what is allowed, and an unknown key suggests the closest valid
//! one.

pub mod case;
pub mod limit;
pub mod network;
pub mod rare;
pub mod reference;
pub mod sensitivity;
pub mod sweep;

use std::fmt;
use toml::{Table, Value};

/// Bad input: the file (or flag), the key, and what is wrong or allowed.
/// The binary maps it to exit status 2.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct InputError {
    /// File name, or `command line` for flags.
    pub file: String,
    /// Key path in the TOML (`parameters.eta_v`), or the flag (`--samples`).
    pub key: String,
    pub message: String,
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.file, self.message)
        } else {
            write!(f, "{}: `{}`: {}", self.file, self.key, self.message)
        }
    }
}

impl InputError {
    pub fn new(file: &str, key: impl Into<String>, message: impl Into<String>) -> InputError {
        InputError { file: file.to_string(), key: key.into(), message: message.into() }
    }

    /// An error about a command-line flag.
    pub fn flag(flag: &str, message: impl Into<String>) -> InputError {
        InputError::new("command line", flag, message)
    }
}

pub use crate::model::network::{closest, did_you_mean, edit_distance};

/// The largest input file the tool reads (bytes): a case, sweep or network
/// file is a few kilobytes; this refuses a device or a huge file before it
/// is read.
pub const MAX_INPUT_BYTES: u64 = 16 << 20;

thread_local! {
    /// The files read by the parse under way on this thread ([`recording`]).
    static READ: std::cell::RefCell<Option<Vec<(String, String)>>> = const { std::cell::RefCell::new(None) };
    /// The recorded files a parse reads instead of the disk ([`from_recorded`]).
    static RECORDED: std::cell::RefCell<Option<Vec<(String, String)>>> = const { std::cell::RefCell::new(None) };
}

/// Run `parse` and return, beside its result, every input file it read
/// through [`read_input_file`] (path as shown, text), in the order read,
/// each once. Nested calls leave the files to the outermost one.
pub fn recording<T>(parse: impl FnOnce() -> T) -> (T, Vec<(String, String)>) {
    let outer = READ.with(|r| r.borrow().is_some());
    if outer {
        return (parse(), Vec::new());
    }
    READ.with(|r| *r.borrow_mut() = Some(Vec::new()));
    let out = parse();
    let files = READ.with(|r| r.borrow_mut().take()).unwrap_or_default();
    (out, files)
}

/// Run `parse` with [`read_input_file`] answering from `files` (path as
/// shown, text) instead of the disk: a study re-made from its results
/// folder reads nothing else. A path not among them is an error.
pub fn from_recorded<T>(files: Vec<(String, String)>, parse: impl FnOnce() -> T) -> T {
    let before = RECORDED.with(|r| r.borrow_mut().replace(files));
    let out = parse();
    RECORDED.with(|r| *r.borrow_mut() = before);
    out
}

/// Read an input file as text: a regular file of at most
/// [`MAX_INPUT_BYTES`], checked before it is read (or, under
/// [`from_recorded`], its recorded text).
pub fn read_input_file(path: &std::path::Path) -> Result<String, InputError> {
    let file = path.display().to_string();
    let recorded = RECORDED
        .with(|r| r.borrow().as_ref().map(|files| files.iter().find(|(p, _)| *p == file).map(|(_, t)| t.clone())));
    let text = match recorded {
        Some(Some(text)) => text,
        Some(None) => {
            return Err(InputError::new(&file, "", "not among the input files the results folder records"));
        }
        None => read_from_disk(path)?,
    };
    READ.with(|r| {
        if let Some(read) = r.borrow_mut().as_mut() {
            if !read.iter().any(|(p, _)| *p == file) {
                read.push((file.clone(), text.clone()));
            }
        }
    });
    Ok(text)
}

fn read_from_disk(path: &std::path::Path) -> Result<String, InputError> {
    let file = path.display().to_string();
    let meta = std::fs::metadata(path).map_err(|e| InputError::new(&file, "", format!("cannot read the file: {e}")))?;
    if !meta.is_file() {
        return Err(InputError::new(&file, "", "not a regular file"));
    }
    if meta.len() > MAX_INPUT_BYTES {
        return Err(InputError::new(
            &file,
            "",
            format!("{} bytes: larger than the {} MiB an input file may have", meta.len(), MAX_INPUT_BYTES >> 20),
        ));
    }
    let mut text = String::new();
    use std::io::Read;
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_INPUT_BYTES + 1).read_to_string(&mut text))
        .map_err(|e| InputError::new(&file, "", format!("cannot read the file: {e}")))?;
    if text.len() as u64 > MAX_INPUT_BYTES {
        return Err(InputError::new(
            &file,
            "",
            format!("larger than the {} MiB an input file may have", MAX_INPUT_BYTES >> 20),
        ));
    }
    Ok(text)
}

/// "unknown key" with a suggestion when one is close.
pub fn unknown_key(file: &str, path: &str, key: &str, allowed: &[&str]) -> InputError {
    let full = join(path, key);
    let hint = match closest(key, allowed.iter().copied()) {
        Some(s) => format!("unknown key; did you mean `{}`?", s),
        None => format!("unknown key; allowed here: {}", allowed.join(", ")),
    };
    InputError::new(file, full, hint)
}

/// `path.key`, or `key` at the top level.
pub fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

/// A view of one TOML table at a key path, for checked reads.
pub struct Section<'a> {
    pub file: &'a str,
    pub path: String,
    pub table: &'a Table,
}

impl<'a> Section<'a> {
    pub fn new(file: &'a str, path: impl Into<String>, table: &'a Table) -> Section<'a> {
        Section { file, path: path.into(), table }
    }

    /// An error at `key` of this section.
    pub fn err(&self, key: &str, message: impl Into<String>) -> InputError {
        InputError::new(self.file, join(&self.path, key), message)
    }

    /// Every key must be one of `allowed`.
    pub fn only(&self, allowed: &[&str]) -> Result<(), InputError> {
        for k in self.table.keys() {
            if !allowed.contains(&k.as_str()) {
                return Err(unknown_key(self.file, &self.path, k, allowed));
            }
        }
        Ok(())
    }

    pub fn has(&self, key: &str) -> bool {
        self.table.contains_key(key)
    }

    /// A number (integer or float), finite.
    pub fn f64_opt(&self, key: &str) -> Result<Option<f64>, InputError> {
        match self.table.get(key) {
            None => Ok(None),
            Some(v) => number(v).map(Some).map_err(|m| self.err(key, m.to_string())),
        }
    }

    pub fn f64(&self, key: &str) -> Result<f64, InputError> {
        self.f64_opt(key)?.ok_or_else(|| self.err(key, "missing; a number is required"))
    }

    pub fn str_opt(&self, key: &str) -> Result<Option<&'a str>, InputError> {
        match self.table.get(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.as_str())),
            Some(v) => Err(self.err(key, format!("expected a string, found {}", type_name(v)))),
        }
    }

    pub fn bool_opt(&self, key: &str) -> Result<Option<bool>, InputError> {
        match self.table.get(key) {
            None => Ok(None),
            Some(Value::Boolean(b)) => Ok(Some(*b)),
            Some(v) => Err(self.err(key, format!("expected true or false, found {}", type_name(v)))),
        }
    }

    /// A non-negative integer.
    pub fn u64_opt(&self, key: &str) -> Result<Option<u64>, InputError> {
        match self.table.get(key) {
            None => Ok(None),
            Some(Value::Integer(i)) if *i >= 0 => Ok(Some(*i as u64)),
            Some(Value::Integer(i)) => Err(self.err(key, format!("{i}: must be a whole number >= 0"))),
            Some(v) => Err(self.err(key, format!("expected a whole number, found {}", type_name(v)))),
        }
    }

    /// An array of finite numbers.
    pub fn f64_array_opt(&self, key: &str) -> Result<Option<Vec<f64>>, InputError> {
        match self.table.get(key) {
            None => Ok(None),
            Some(Value::Array(a)) => a
                .iter()
                .enumerate()
                .map(|(i, v)| number(v).map_err(|m| self.err(&format!("{key}[{i}]"), m.to_string())))
                .collect::<Result<Vec<_>, _>>()
                .map(Some),
            Some(v) => Err(self.err(key, format!("expected an array of numbers, found {}", type_name(v)))),
        }
    }

    /// An array of strings.
    pub fn str_array_opt(&self, key: &str) -> Result<Option<Vec<String>>, InputError> {
        match self.table.get(key) {
            None => Ok(None),
            Some(Value::Array(a)) => a
                .iter()
                .enumerate()
                .map(|(i, v)| match v {
                    Value::String(s) => Ok(s.clone()),
                    v => Err(self.err(&format!("{key}[{i}]"), format!("expected a string, found {}", type_name(v)))),
                })
                .collect::<Result<Vec<_>, _>>()
                .map(Some),
            Some(v) => Err(self.err(key, format!("expected an array of strings, found {}", type_name(v)))),
        }
    }

    /// A sub-table.
    pub fn table_opt(&self, key: &str) -> Result<Option<Section<'a>>, InputError> {
        match self.table.get(key) {
            None => Ok(None),
            Some(Value::Table(t)) => Ok(Some(Section::new(self.file, join(&self.path, key), t))),
            Some(v) => Err(self.err(key, format!("expected a table, found {}", type_name(v)))),
        }
    }
}

/// The TOML type of a value, for messages.
pub fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a float",
        Value::Boolean(_) => "a boolean",
        Value::Datetime(_) => "a date",
        Value::Array(_) => "an array",
        Value::Table(_) => "a table",
    }
}

/// A TOML value that is not a finite number.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
enum NumberError {
    #[error("expected a number, found {0}")]
    NotANumber(&'static str),
    #[error("{0}: must be a finite number")]
    NotFinite(f64),
}

fn number(v: &Value) -> Result<f64, NumberError> {
    let x = match v {
        Value::Integer(i) => *i as f64,
        Value::Float(f) => *f,
        v => return Err(NumberError::NotANumber(type_name(v))),
    };
    if x.is_finite() {
        Ok(x)
    } else {
        Err(NumberError::NotFinite(x))
    }
}

/// Parse TOML text; a syntax error becomes one line with its position.
pub fn parse_toml(file: &str, text: &str) -> Result<Table, InputError> {
    text.parse::<Table>().map_err(|e| {
        let pos = e
            .span()
            .map(|s| {
                let before = &text[..s.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
                format!("line {line}, column {col}: ")
            })
            .unwrap_or_default();
        let msg = e.message().lines().next().unwrap_or("invalid TOML").trim().to_string();
        InputError::new(file, "", format!("not valid TOML: {pos}{msg}"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions() {
        assert_eq!(edit_distance("k_fwq", "k_fwp"), 1);
        assert_eq!(closest("k_fwq", ["k_fwp", "eta_v"]), Some("k_fwp"));
        assert_eq!(closest("zzzzzzzz", ["k_fwp", "eta_v"]), None);
    }

    #[test]
    fn syntax_errors_are_one_line_with_position() {
        let e = parse_toml("x.toml", "a = 1\nb = = 2\n").unwrap_err();
        let s = e.to_string();
        assert!(s.starts_with("x.toml: not valid TOML: line 2"), "{s}");
        assert!(!s.contains('\n'));
    }
}
