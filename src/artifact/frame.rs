//! A small column table and its Parquet / CSV files.
//!
//! The files are the ones polars 0.55 wrote for these tables, byte for byte (artifact digests
//! hash them), written here with polars' own Parquet encoder (`polars-parquet`) and the same
//! steps its `ParquetWriter` takes, without the polars data-frame crates, which were most of
//! a clean build. Parquet: the Arrow schema of polars (`Float64`, `Utf8View`, nullable, no
//! metadata), row groups of 512 · 512 rows as polars cuts them, default statistics,
//! uncompressed, format version 1, the Arrow schema in the key-value metadata. CSV: polars'
//! defaults — a header, `,`, `\n`, strings quoted only when they hold a comma, a quote or a
//! line break (quotes doubled; the empty string as `""`), numbers in their shortest
//! round-trip form (`zmij`, as polars: `NaN`, `inf`). `tests/frame_format.rs` checks both
//! against files polars wrote.

use std::fs::File;
use std::io::Write as _;
use std::path::Path;

use polars_arrow::array::{Array, PrimitiveArray, Utf8ViewArray};
use polars_arrow::datatypes::{ArrowDataType, ArrowSchema, Field};
use polars_parquet::write::{
    CompressionOptions, Compressor, DynIter, DynStreamingIterator, FallibleStreamingIterator,
    FileWriter, StatisticsOptions, Version, WriteOptions,
};

use crate::error::{Error, InputError, IoContext, Result};

/// Rows per Parquet row group, as polars' `ParquetWriter` (512 · 512).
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

    /// The columns as Arrow arrays with polars' field types.
    fn arrow(&self) -> (ArrowSchema, Vec<Box<dyn Array>>) {
        let mut fields = Vec::new();
        let mut arrays: Vec<Box<dyn Array>> = Vec::new();
        for (name, values) in &self.columns {
            let (dtype, array): (ArrowDataType, Box<dyn Array>) = match values {
                Values::F64(v) => (
                    ArrowDataType::Float64,
                    Box::new(PrimitiveArray::<f64>::from_slice(v)),
                ),
                Values::Str(v) => (
                    ArrowDataType::Utf8View,
                    Box::new(Utf8ViewArray::from_slice_values(v)),
                ),
            };
            fields.push(Field::new(name.as_str().into(), dtype, true));
            arrays.push(array);
        }
        let schema = fields.into_iter().map(|f| (f.name.clone(), f)).collect();
        (schema, arrays)
    }

    /// Row ranges of the Parquet row groups, as polars' `chunk_df_for_writing` cuts one
    /// contiguous table: one group below 512 · 512 rows, else ⌊n / 512²⌋ groups of ⌊n / that⌋
    /// rows, the last taking the remainder; none for an empty table.
    fn row_groups(n: usize) -> Vec<std::ops::Range<usize>> {
        if n == 0 {
            return Vec::new();
        }
        let groups = (n / ROW_GROUP).max(1);
        let size = (n / groups).max(1);
        (0..groups)
            .map(|g| g * size..if g + 1 == groups { n } else { (g + 1) * size })
            .collect()
    }

    /// Writes `<stem>.parquet` and `<stem>.csv` into `dir`.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<()> {
        let pq = dir.join(format!("{stem}.parquet"));
        let file = File::create(&pq).ctx(|| format!("creating {}", pq.display()))?;
        self.write_parquet(std::io::BufWriter::new(file))
            .map_err(|e| format_error(&pq, e))?;
        super::fault_point();
        self.write_csv(&dir.join(format!("{stem}.csv")))?;
        super::fault_point();
        Ok(())
    }

    fn write_parquet<W: std::io::Write>(&self, out: W) -> polars_error::PolarsResult<()> {
        let (schema, arrays) = self.arrow();
        let options = WriteOptions {
            statistics: StatisticsOptions::default(),
            compression: CompressionOptions::Uncompressed,
            version: Version::V1,
            data_page_size: None,
        };
        let parquet_schema = polars_parquet::write::to_parquet_schema(&schema)?;
        let encodings: Vec<_> = schema
            .iter_values()
            .map(|f| polars_parquet::write::get_dtype_encoding(&f.dtype))
            .collect();
        let mut writer = FileWriter::try_new(out, schema, options)?;
        for rows in Frame::row_groups(self.n_rows()) {
            let mut columns = Vec::new();
            for ((array, ty), encoding) in
                arrays.iter().zip(parquet_schema.fields()).zip(&encodings)
            {
                let part = array.sliced(rows.start, rows.len());
                for pages in
                    polars_parquet::write::array_to_columns(part, ty.clone(), options, encoding)?
                {
                    let compressed = Compressor::new_from_vec(
                        pages.map(|page| {
                            page.map_err(|e| {
                                polars_parquet::read::ParquetError::FeatureNotSupported(format!(
                                    "reraised in polars: {e}"
                                ))
                            })
                        }),
                        options.compression,
                        vec![],
                    )
                    .map_err(polars_error::PolarsError::from);
                    columns.push(Ok(DynStreamingIterator::new(compressed)));
                }
            }
            writer.write(rows.len() as u64, DynIter::new(columns.into_iter()))?;
        }
        writer.end(None)?;
        // Flushed here, not on drop, so that a full disk is an error.
        writer.into_inner().flush()?;
        Ok(())
    }

    /// Writes only a CSV file (full precision, shortest round-trip representation).
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut file = File::create(path).ctx(|| format!("creating {}", path.display()))?;
        file.write_all(&self.csv_bytes())
            .ctx(|| format!("writing {}", path.display()))
    }

    /// The CSV text polars writes for this table with its default options.
    pub fn csv_bytes(&self) -> Vec<u8> {
        let mut buf = Vec::new();
        let names: Vec<&str> = self.names();
        for (i, name) in names.iter().enumerate() {
            if i > 0 {
                buf.push(b',');
            }
            csv_string(&mut buf, name);
        }
        buf.push(b'\n');
        let mut number = zmij::Buffer::new();
        for row in 0..self.n_rows() {
            for (i, (_, values)) in self.columns.iter().enumerate() {
                if i > 0 {
                    buf.push(b',');
                }
                match values {
                    Values::F64(v) => buf.extend_from_slice(number.format(v[row]).as_bytes()),
                    Values::Str(v) => csv_string(&mut buf, &v[row]),
                }
            }
            buf.push(b'\n');
        }
        buf
    }

    /// The column names of a Parquet file, in order, read from its footer only.
    pub fn parquet_columns(path: &Path) -> Result<Vec<String>> {
        let mut file = File::open(path).ctx(|| format!("opening {}", path.display()))?;
        let metadata = polars_parquet::read::read_metadata(&mut file)
            .map_err(|e| InputError::at_path(path, format!("cannot read table: {e}")))?;
        let schema = polars_parquet::read::infer_schema(&metadata)
            .map_err(|e| InputError::at_path(path, format!("cannot read table: {e}")))?;
        Ok(schema.iter_names().map(|n| n.to_string()).collect())
    }

    /// Reads a Parquet file written by [`Frame::write`] (or by polars). A file that cannot be
    /// read is an input error (a corrupt artifact).
    pub fn read_parquet(path: &Path) -> Result<Frame> {
        let bytes = std::fs::read(path).ctx(|| format!("reading {}", path.display()))?;
        Frame::from_parquet(bytes)
            .map_err(|e| InputError::at_path(path, format!("cannot read table: {e}")).into())
    }

    fn from_parquet(bytes: Vec<u8>) -> std::result::Result<Frame, String> {
        use polars_parquet::read::{column_iter_to_arrays, BasicDecompressor, PageReader};
        let file = polars_buffer::Buffer::from(bytes);
        let metadata =
            polars_parquet::read::read_metadata(&mut std::io::Cursor::new(file.as_ref()))
                .map_err(|e| e.to_string())?;
        let schema = polars_parquet::read::infer_schema(&metadata).map_err(|e| e.to_string())?;
        let mut frame = Frame::new();
        for field in schema.iter_values() {
            let mut values = match field.dtype {
                ArrowDataType::Float64 => Values::F64(Vec::new()),
                ArrowDataType::Utf8View => Values::Str(Vec::new()),
                ref other => {
                    return Err(format!(
                        "column `{}` has type {other:?}, expected f64 or string",
                        field.name
                    ))
                }
            };
            for group in &metadata.row_groups {
                let chunks: Vec<_> = group
                    .columns_under_root_iter(&field.name)
                    .ok_or_else(|| format!("column `{}` missing from a row group", field.name))?
                    .collect();
                // A damaged footer may point past the end of the file.
                let outside =
                    |r: std::ops::Range<u64>| r.start > r.end || r.end > file.len() as u64;
                if chunks.iter().any(|m| outside(m.byte_range())) {
                    return Err(format!(
                        "column `{}` lies beyond the file's end",
                        field.name
                    ));
                }
                let (decompressors, types): (Vec<_>, Vec<_>) = chunks
                    .into_iter()
                    .map(|meta| {
                        let range = meta.byte_range();
                        let chunk = file
                            .clone()
                            .sliced(range.start as usize..range.end as usize);
                        let pages =
                            PageReader::new(std::io::Cursor::new(chunk), meta, vec![], usize::MAX);
                        (
                            BasicDecompressor::new(pages, vec![]),
                            &meta.descriptor().descriptor.primitive_type,
                        )
                    })
                    .unzip();
                let (arrays, _) = column_iter_to_arrays(decompressors, types, field.clone(), None)
                    .map_err(|e| e.to_string())?;
                for array in arrays {
                    append_array(&mut values, array.as_ref(), &field.name)?;
                }
            }
            frame.columns.push((field.name.to_string(), values));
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

/// Appends the values of one decoded Arrow array (no nulls: these tables have none).
fn append_array(
    values: &mut Values,
    array: &dyn Array,
    name: &str,
) -> std::result::Result<(), String> {
    if array.null_count() > 0 {
        return Err(format!("column `{name}` has nulls, expected none"));
    }
    let any = array.as_any();
    match values {
        Values::F64(v) => {
            let a = any
                .downcast_ref::<PrimitiveArray<f64>>()
                .ok_or_else(|| format!("column `{name}` is not f64"))?;
            v.extend_from_slice(a.values());
        }
        Values::Str(v) => {
            let a = any
                .downcast_ref::<Utf8ViewArray>()
                .ok_or_else(|| format!("column `{name}` is not a string column"))?;
            v.extend(a.values_iter().map(str::to_string));
        }
    }
    Ok(())
}

/// A CSV field as polars quotes it by default: only when it holds the separator, a line break
/// or the quote (doubled inside); the empty string as `""` (empty means null).
fn csv_string(buf: &mut Vec<u8>, s: &str) {
    if s.is_empty() {
        buf.extend_from_slice(b"\"\"");
        return;
    }
    let quote = s.bytes().any(|b| matches!(b, b',' | b'\n' | b'\r' | b'"'));
    if quote {
        buf.push(b'"');
    }
    for b in s.bytes() {
        if b == b'"' {
            buf.push(b'"');
        }
        buf.push(b);
    }
    if quote {
        buf.push(b'"');
    }
}

fn format_error(path: &Path, e: polars_error::PolarsError) -> Error {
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
