//! A small column table and its Parquet / CSV files.
//!
//! Parquet through the `parquet` crate (Apache Arrow's Rust implementation) with its own
//! column API — no Arrow arrays are needed for two column types, so none of the `arrow-*`
//! crates is built: `REQUIRED DOUBLE` for numbers, `REQUIRED BYTE_ARRAY (STRING)` for text,
//! uncompressed, the crate's default encodings and statistics, row groups of at most 512 · 512
//! rows. pandas, polars, DuckDB and pyarrow read these files; files written by polars (which
//! softq wrote before, nullable columns with an Arrow schema in the footer) are read too.
//! CSV through the `csv` crate: a header, `,`, `\n`, fields quoted only when they must be,
//! numbers in their shortest round-trip form (`zmij`: `NaN`, `inf`, as polars writes them).
//! Digests name a table's values, not these bytes ([`super::digest`]).

use std::fs::File;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;

use parquet::basic::{LogicalType, Repetition, Type as PhysicalType};
use parquet::column::reader::{get_typed_column_reader, ColumnReader};
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType};
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;

use crate::error::{Error, InputError, IoContext, Result};

/// Rows per Parquet row group at most.
const ROW_GROUP: usize = 512 * 512;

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

    /// Writes `<stem>.parquet` and `<stem>.csv` into `dir`.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<()> {
        self.write_parquet_file(&dir.join(format!("{stem}.parquet")), ROW_GROUP)?;
        super::fault_point();
        self.write_csv(&dir.join(format!("{stem}.csv")))?;
        super::fault_point();
        Ok(())
    }

    /// Writes only a Parquet file, in row groups of at most `row_group` rows (the digest of
    /// a table does not depend on them).
    pub fn write_parquet_file(&self, path: &Path, row_group: usize) -> Result<()> {
        let file = File::create(path).ctx(|| format!("creating {}", path.display()))?;
        self.write_parquet(std::io::BufWriter::new(file), row_group)
            .map_err(|e| format_error(path, e))
    }

    /// Writes the table as Parquet to `out`, in row groups of at most `row_group` rows.
    fn write_parquet<W: std::io::Write + Send>(
        &self,
        out: W,
        row_group: usize,
    ) -> parquet::errors::Result<()> {
        let fields = self
            .columns
            .iter()
            .map(|(name, values)| {
                let ty = match values {
                    Values::F64(_) => Type::primitive_type_builder(name, PhysicalType::DOUBLE),
                    Values::Str(_) => Type::primitive_type_builder(name, PhysicalType::BYTE_ARRAY)
                        .with_logical_type(Some(LogicalType::String)),
                };
                ty.with_repetition(Repetition::REQUIRED)
                    .build()
                    .map(Arc::new)
            })
            .collect::<parquet::errors::Result<Vec<_>>>()?;
        let schema = Type::group_type_builder("schema")
            .with_fields(fields)
            .build()?;
        let props = WriterProperties::builder().build();
        let mut writer = SerializedFileWriter::new(out, Arc::new(schema), Arc::new(props))?;
        let n = self.n_rows();
        for start in (0..n).step_by(row_group.max(1)) {
            let rows = start..n.min(start + row_group.max(1));
            let mut group = writer.next_row_group()?;
            for (_, values) in &self.columns {
                let mut column = group.next_column()?.expect("one writer per column");
                match values {
                    Values::F64(v) => {
                        column
                            .typed::<DoubleType>()
                            .write_batch(&v[rows.clone()], None, None)?;
                    }
                    Values::Str(v) => {
                        let bytes: Vec<ByteArray> =
                            v[rows.clone()].iter().map(|s| s.as_str().into()).collect();
                        column
                            .typed::<ByteArrayType>()
                            .write_batch(&bytes, None, None)?;
                    }
                }
                column.close()?;
            }
            group.close()?;
        }
        // Flushed here, not on drop, so that a full disk is an error.
        writer.into_inner()?.flush()?;
        Ok(())
    }

    /// Writes only a CSV file (full precision, shortest round-trip representation).
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut file = File::create(path).ctx(|| format!("creating {}", path.display()))?;
        file.write_all(&self.csv_bytes())
            .ctx(|| format!("writing {}", path.display()))
    }

    /// The table as CSV text (see the module's description).
    pub fn csv_bytes(&self) -> Vec<u8> {
        let mut w = csv::WriterBuilder::new()
            .terminator(csv::Terminator::Any(b'\n'))
            .from_writer(Vec::new());
        let mut record = csv::ByteRecord::new();
        let mut number = zmij::Buffer::new();
        w.write_record(self.names()).expect("writing to memory");
        for row in 0..self.n_rows() {
            record.clear();
            for (_, values) in &self.columns {
                match values {
                    Values::F64(v) => record.push_field(number.format(v[row]).as_bytes()),
                    Values::Str(v) => record.push_field(v[row].as_bytes()),
                }
            }
            w.write_byte_record(&record).expect("writing to memory");
        }
        w.into_inner().expect("writing to memory")
    }

    /// The column names of a Parquet file, in order, read from its footer only.
    pub fn parquet_columns(path: &Path) -> Result<Vec<String>> {
        let file = File::open(path).ctx(|| format!("opening {}", path.display()))?;
        let reader = SerializedFileReader::new(file)
            .map_err(|e| InputError::at_path(path, format!("cannot read table: {e}")))?;
        let schema = reader.metadata().file_metadata().schema_descr();
        Ok(schema
            .columns()
            .iter()
            .map(|c| c.name().to_string())
            .collect())
    }

    /// Reads a Parquet file written by [`Frame::write`] (or by polars). A file that cannot be
    /// read is an input error (a corrupt artifact).
    pub fn read_parquet(path: &Path) -> Result<Frame> {
        let file = File::open(path).ctx(|| format!("opening {}", path.display()))?;
        Frame::from_parquet(file)
            .map_err(|e| InputError::at_path(path, format!("cannot read table: {e}")).into())
    }

    fn from_parquet(file: File) -> std::result::Result<Frame, String> {
        let reader = SerializedFileReader::new(file).map_err(|e| e.to_string())?;
        let metadata = reader.metadata();
        let schema = metadata.file_metadata().schema_descr();
        let mut frame = Frame::new();
        for (c, column) in schema.columns().iter().enumerate() {
            let name = column.name();
            let text = matches!(column.logical_type_ref(), Some(LogicalType::String))
                || column.converted_type() == parquet::basic::ConvertedType::UTF8;
            let mut values = match column.physical_type() {
                PhysicalType::DOUBLE => Values::F64(Vec::new()),
                PhysicalType::BYTE_ARRAY if text => Values::Str(Vec::new()),
                other => {
                    return Err(format!(
                        "column `{name}` has type {other}, expected DOUBLE or a STRING BYTE_ARRAY"
                    ))
                }
            };
            if column.max_rep_level() > 0 {
                return Err(format!(
                    "column `{name}` is repeated, expected a flat table"
                ));
            }
            let max_def = column.max_def_level();
            for g in 0..reader.num_row_groups() {
                let rows = metadata.row_group(g).num_rows().max(0) as usize;
                let chunk = reader
                    .get_row_group(g)
                    .and_then(|group| group.get_column_reader(c))
                    .map_err(|e| e.to_string())?;
                let mut defs = Vec::new();
                let read = match (&mut values, chunk) {
                    (Values::F64(v), chunk @ ColumnReader::DoubleColumnReader(_)) => {
                        let mut r = get_typed_column_reader::<DoubleType>(chunk);
                        let before = v.len();
                        let (records, _, _) = r
                            .read_records(rows, (max_def > 0).then_some(&mut defs), None, v)
                            .map_err(|e| e.to_string())?;
                        (records, v.len() - before)
                    }
                    (Values::Str(v), chunk @ ColumnReader::ByteArrayColumnReader(_)) => {
                        let mut r = get_typed_column_reader::<ByteArrayType>(chunk);
                        let mut bytes = Vec::new();
                        let (records, _, _) = r
                            .read_records(
                                rows,
                                (max_def > 0).then_some(&mut defs),
                                None,
                                &mut bytes,
                            )
                            .map_err(|e| e.to_string())?;
                        for b in &bytes {
                            let s = std::str::from_utf8(b.data()).map_err(|_| {
                                format!("column `{name}` holds text that is not UTF-8")
                            })?;
                            v.push(s.to_string());
                        }
                        (records, bytes.len())
                    }
                    _ => return Err(format!("column `{name}` changes type between row groups")),
                };
                if read != (rows, rows) {
                    return Err(format!(
                        "column `{name}` has {} of {rows} values in row group {g}, expected every row with a value (no nulls)",
                        read.1
                    ));
                }
            }
            frame.columns.push((name.to_string(), values));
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

fn format_error(path: &Path, e: parquet::errors::ParquetError) -> Error {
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
