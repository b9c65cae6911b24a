//! `variants.csv`, written and read through the one column table of
//! [`crate::engine::row::columns`] and the `csv` crate.

use crate::engine::row::{columns, Column, Row};
use crate::input::sweep::SweepSpec;
use crate::model::Model;
use std::io::Write;
use std::path::Path;

/// A `variants.csv` writer: the header, then rows as they come.
pub struct VariantsWriter<W: Write> {
    cols: Vec<Column>,
    out: csv::Writer<W>,
    /// One cell's text (reused: no allocation per cell).
    cell: String,
}

impl<W: Write> VariantsWriter<W> {
    /// A writer for a sweep of `model`; with `header` false the file is
    /// being continued (a resumed run).
    pub fn new(out: W, model: &Model, spec: &SweepSpec, header: bool) -> std::io::Result<Self> {
        let cols = columns(model, spec);
        let mut out = csv::WriterBuilder::new().terminator(csv::Terminator::Any(b'\n')).from_writer(out);
        if header {
            out.write_record(cols.iter().map(|c| c.name.as_str())).map_err(std::io::Error::other)?;
        }
        Ok(VariantsWriter { cols, out, cell: String::new() })
    }

    pub fn write(&mut self, rows: &[Row]) -> std::io::Result<()> {
        for r in rows {
            for c in &self.cols {
                self.cell.clear();
                c.field.format_into(r, &mut self.cell);
                self.out.write_field(&self.cell).map_err(std::io::Error::other)?;
            }
            self.out.write_record(None::<&[u8]>).map_err(std::io::Error::other)?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// The underlying writer (flushed).
    pub fn into_inner(self) -> std::io::Result<W> {
        self.out.into_inner().map_err(|e| std::io::Error::other(e.to_string()))
    }
}

/// The whole file for `rows`, as bytes.
pub fn variants_csv(model: &Model, spec: &SweepSpec, rows: &[Row]) -> Vec<u8> {
    let mut w = VariantsWriter::new(Vec::new(), model, spec, true).expect("writing to memory");
    w.write(rows).expect("writing to memory");
    w.into_inner().expect("writing to memory")
}

/// Why `variants.csv` does not read back as the sweep's.
#[derive(Debug, thiserror::Error)]
pub enum ReadVariantsError {
    #[error("{file}: {source}")]
    Csv { file: String, source: csv::Error },
    #[error("{file}: the columns do not match the sweep file (column {column}: found {found:?}, the sweep defines {want:?})")]
    Columns { file: String, column: usize, found: String, want: String },
    #[error("{file}: row {row}, `{column}`: {problem}")]
    Cell { file: String, row: usize, column: String, problem: crate::engine::row::CellError },
}

/// Read `variants.csv` back into rows (for `merge` and `--resume`); the
/// columns must be those the sweep defines.
pub fn read_variants(path: &Path, model: &Model, spec: &SweepSpec) -> Result<Vec<Row>, ReadVariantsError> {
    let file = path.display().to_string();
    let csv_error = |source| ReadVariantsError::Csv { file: file.clone(), source };
    let mut rdr = csv::Reader::from_path(path).map_err(csv_error)?;
    let cols = columns(model, spec);
    let header = rdr.headers().map_err(csv_error)?.clone();
    if header.len() != cols.len() || header.iter().zip(&cols).any(|(h, c)| h != c.name) {
        let want: Vec<&str> = cols.iter().map(|c| c.name.as_str()).collect();
        let first_bad = header.iter().zip(&want).position(|(h, w)| h != *w).unwrap_or(header.len().min(want.len()));
        return Err(ReadVariantsError::Columns {
            file,
            column: first_bad + 1,
            found: header.get(first_bad).unwrap_or("").to_string(),
            want: want.get(first_bad).copied().unwrap_or("").to_string(),
        });
    }
    let mut rows = Vec::new();
    for (line, rec) in rdr.records().enumerate() {
        let rec = rec.map_err(csv_error)?;
        let mut row = Row::blank(spec.uncertain.len(), spec.limits.len());
        for (c, cell) in cols.iter().zip(rec.iter()) {
            c.field.parse_into(&mut row, cell).map_err(|problem| ReadVariantsError::Cell {
                file: file.clone(),
                row: line + 1,
                column: c.name.clone(),
                problem,
            })?;
        }
        rows.push(row);
    }
    Ok(rows)
}
