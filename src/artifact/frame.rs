//! A small column table and its Parquet / CSV files. polars lives here and nowhere else, so
//! only this file recompiles its generics.

use std::fs::File;
use std::path::Path;

use polars::prelude::*;

use crate::error::{Error, InputError, IoContext, Result};

/// One column's values.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    F64(Vec<f64>),
    Str(Vec<String>),
}

impl Values {
    pub fn len(&self) -> usize {
        match self {
            Values::F64(v) => v.len(),
            Values::Str(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Named columns of equal length, in order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Frame {
    pub columns: Vec<(String, Values)>,
}

impl Frame {
    pub fn new() -> Frame {
        Frame::default()
    }

    pub fn push(&mut self, name: &str, values: Values) {
        assert!(
            self.columns.is_empty() || values.len() == self.n_rows(),
            "column `{name}` has {} rows, the frame {}",
            values.len(),
            self.n_rows()
        );
        self.columns.push((name.to_string(), values));
    }

    pub fn push_f64(&mut self, name: &str, values: Vec<f64>) {
        self.push(name, Values::F64(values));
    }

    pub fn n_rows(&self) -> usize {
        self.columns.first().map_or(0, |(_, v)| v.len())
    }

    pub fn names(&self) -> Vec<&str> {
        self.columns.iter().map(|(n, _)| n.as_str()).collect()
    }

    pub fn get(&self, name: &str) -> Option<&Values> {
        self.columns.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }

    pub fn f64(&self, name: &str) -> Option<&[f64]> {
        match self.get(name)? {
            Values::F64(v) => Some(v),
            Values::Str(_) => None,
        }
    }

    /// Rows of `other` appended below (same column names, same kinds).
    pub fn append(&mut self, other: &Frame) {
        if self.columns.is_empty() {
            *self = other.clone();
            return;
        }
        for ((name, mine), (other_name, theirs)) in self.columns.iter_mut().zip(&other.columns) {
            assert_eq!(name, other_name, "appending frames with different columns");
            match (mine, theirs) {
                (Values::F64(a), Values::F64(b)) => a.extend_from_slice(b),
                (Values::Str(a), Values::Str(b)) => a.extend_from_slice(b),
                _ => panic!("column `{name}` changes kind"),
            }
        }
    }

    fn to_polars(&self) -> DataFrame {
        let columns = self
            .columns
            .iter()
            .map(|(name, values)| match values {
                Values::F64(v) => Column::new(name.as_str().into(), v.as_slice()),
                Values::Str(v) => Column::new(name.as_str().into(), v.as_slice()),
            })
            .collect();
        DataFrame::new(self.n_rows(), columns).expect("columns of equal length")
    }

    /// Writes `<stem>.parquet` and `<stem>.csv` into `dir`.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<()> {
        let mut df = self.to_polars();
        let pq = dir.join(format!("{stem}.parquet"));
        let file = File::create(&pq).ctx(|| format!("creating {}", pq.display()))?;
        ParquetWriter::new(file)
            .with_compression(ParquetCompression::Uncompressed)
            .finish(&mut df)
            .map_err(|e| polars_error(&pq, e))?;
        super::fault_point();
        self.write_csv(&dir.join(format!("{stem}.csv")))?;
        super::fault_point();
        Ok(())
    }

    /// Writes only a CSV file (full precision, shortest round-trip representation).
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut df = self.to_polars();
        let file = File::create(path).ctx(|| format!("creating {}", path.display()))?;
        CsvWriter::new(file)
            .n_threads(1)
            .finish(&mut df)
            .map_err(|e| polars_error(path, e))
    }

    /// The column names of a Parquet file, in order, read from its footer only.
    pub fn parquet_columns(path: &Path) -> Result<Vec<String>> {
        let file = File::open(path).ctx(|| format!("opening {}", path.display()))?;
        let schema = ParquetReader::new(file)
            .schema()
            .map_err(|e| InputError::at_path(path, format!("cannot read table: {e}")))?;
        Ok(schema.iter_names().map(|n| n.to_string()).collect())
    }

    /// Reads a Parquet file written by [`Frame::write`]. A file polars cannot read is an input
    /// error (a corrupt artifact).
    pub fn read_parquet(path: &Path) -> Result<Frame> {
        let file = File::open(path).ctx(|| format!("opening {}", path.display()))?;
        let df = ParquetReader::new(file)
            .finish()
            .map_err(|e| InputError::at_path(path, format!("cannot read table: {e}")))?;
        let mut frame = Frame::new();
        for column in df.columns() {
            let name = column.name().to_string();
            let values = match column.dtype() {
                DataType::Float64 => Values::F64(
                    column
                        .f64()
                        .map_err(|e| polars_error(path, e))?
                        .into_no_null_iter()
                        .collect(),
                ),
                DataType::String => Values::Str(
                    column
                        .str()
                        .map_err(|e| polars_error(path, e))?
                        .iter()
                        .map(|s| s.unwrap_or_default().to_string())
                        .collect(),
                ),
                other => {
                    return Err(InputError::at_path(
                        path,
                        format!("column `{name}` has type {other}, expected f64 or string"),
                    )
                    .into())
                }
            };
            frame.columns.push((name, values));
        }
        Ok(frame)
    }

    /// A Markdown table with numbers at 4 significant digits (for reports and snapshots).
    pub fn to_markdown(&self) -> String {
        let mut out = format!("| {} |\n", self.names().join(" | "));
        out.push_str(&format!("|{}\n", "---|".repeat(self.columns.len())));
        for row in 0..self.n_rows() {
            let cells: Vec<String> = self
                .columns
                .iter()
                .map(|(_, v)| match v {
                    // NaN marks "no value" (e.g. a paper row without that metric).
                    Values::F64(v) if v[row].is_nan() => "–".to_string(),
                    Values::F64(v) => sig4(v[row]),
                    Values::Str(v) => v[row].clone(),
                })
                .collect();
            out.push_str(&format!("| {} |\n", cells.join(" | ")));
        }
        out
    }
}

/// A number at 4 significant digits, without exponent for ordinary magnitudes; −0 prints as 0.
pub fn sig4(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".into();
    }
    let magnitude = x.abs().log10().floor() as i32;
    if !(-4..=6).contains(&magnitude) {
        return format!("{x:.3e}");
    }
    let decimals = (3 - magnitude).max(0) as usize;
    let s = format!("{x:.decimals$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

fn polars_error(path: &Path, e: PolarsError) -> Error {
    Error::io(
        format!("table {}", path.display()),
        std::io::Error::other(e.to_string()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_significant_digits() {
        assert_eq!(sig4(0.0), "0");
        assert_eq!(sig4(-0.0), "0");
        assert_eq!(sig4(1.23456), "1.235");
        assert_eq!(sig4(10.681415), "10.68");
        assert_eq!(sig4(-5.3407075), "-5.341");
        assert_eq!(sig4(0.05), "0.05");
        assert_eq!(sig4(1234.6), "1235");
        assert_eq!(sig4(-1e-12), "-1.000e-12");
    }

    #[test]
    fn parquet_round_trip_is_exact() {
        let dir = std::env::temp_dir().join(format!("softq-frame-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut f = Frame::new();
        f.push_f64("x", vec![0.1, -2.5e-300, f64::MAX]);
        f.push("s", Values::Str(vec!["a".into(), "b".into(), "c".into()]));
        f.write(&dir, "t").unwrap();
        let back = Frame::read_parquet(&dir.join("t.parquet")).unwrap();
        assert_eq!(back, f);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
