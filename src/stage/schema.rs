//! Output tables as types. A table a stage writes with a fixed set of columns is declared once
//! with [`table!`]: a row struct (one `f64` field per column, in order) that the stage's writer
//! fills, that [`super::Stage::tables`] declares (so spec validation and claims check names
//! against it), and that a downstream stage reads through [`super::StageContext::table`] — rows
//! of a type, not a folder and column strings. [`Writes`] ties a table to the kinds that write
//! it, so a stage cannot read a table its input's kind does not write.
//!
//! Tables whose columns depend on the config (a `train` stage's `episodes` with one column per
//! reward term, an `evaluate` trace with one per action) keep their column lists in their
//! module.

use std::path::Path;

use crate::artifact::Frame;
use crate::error::{InputError, Result};

/// One output table: its file stem and columns, and a row as values in column order.
pub trait Table: Sized {
    /// The file stem: `<FILE>.parquet` and `<FILE>.csv` in the stage's folder.
    const FILE: &'static str;
    /// The columns, in order.
    const COLUMNS: &'static [&'static str];

    /// The row's values in the order of [`Table::COLUMNS`].
    fn values(&self) -> Vec<f64>;

    /// The row of `values` (in the order of [`Table::COLUMNS`]).
    fn from_values(values: &[f64]) -> Self;

    /// `(file, columns)` as [`super::Stage::tables`] lists them.
    fn declared() -> (&'static str, Vec<String>) {
        (Self::FILE, super::names(Self::COLUMNS))
    }

    /// The rows as a frame.
    fn frame(rows: &[Self]) -> Frame {
        let values: Vec<Vec<f64>> = rows.iter().map(Self::values).collect();
        let mut frame = Frame::new();
        for (c, name) in Self::COLUMNS.iter().enumerate() {
            frame.push_f64(name, values.iter().map(|v| v[c]).collect());
        }
        frame
    }

    /// Writes the rows into `dir` (Parquet and CSV).
    fn write(rows: &[Self], dir: &Path) -> Result<()> {
        Self::frame(rows).write(dir, Self::FILE)
    }

    /// The rows of the table in `dir`; an error naming the file and the column when a
    /// declared column is missing or not numbers.
    fn read(dir: &Path) -> Result<Vec<Self>> {
        let path = dir.join(format!("{}.parquet", Self::FILE));
        let frame = Frame::read_parquet(&path)?;
        let columns = Self::COLUMNS
            .iter()
            .map(|c| {
                frame.f64(c).ok_or_else(|| {
                    InputError::at_path(&path, format!("expected a numeric column `{c}`"))
                })
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        Ok((0..frame.n_rows())
            .map(|r| Self::from_values(&columns.iter().map(|c| c[r]).collect::<Vec<_>>()))
            .collect())
    }
}

/// Stage kind `Self` writes table `T`: [`super::StageContext::table`] reads `T` only from an
/// input of such a kind.
pub trait Writes<T: Table> {}

/// Declares a table type: `table! { /// doc  pub struct Name in "file" { field, other as
/// "column name", ... } }` — one `f64` field per column, in file order (a field's column is
/// its name unless `as` gives another, e.g. for `return`).
macro_rules! table {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident in $file:literal {
            $( $(#[$fmeta:meta])* $field:ident $(as $column:literal)? ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq)]
        $vis struct $name {
            $( $(#[$fmeta])* pub $field: f64, )+
        }

        impl $crate::stage::schema::Table for $name {
            const FILE: &'static str = $file;
            const COLUMNS: &'static [&'static str] = &[ $( table!(@column $field $($column)?) ),+ ];

            fn values(&self) -> Vec<f64> {
                vec![ $( self.$field ),+ ]
            }

            fn from_values(values: &[f64]) -> Self {
                let mut v = values.iter().copied();
                $name { $( $field: v.next().expect("one value per column"), )+ }
            }
        }
    };
    (@column $field:ident $column:literal) => { $column };
    (@column $field:ident) => { stringify!($field) };
}
pub(crate) use table;

#[cfg(test)]
mod tests {
    use super::*;

    table! {
        /// A test table.
        struct Pair in "pair" {
            a,
            /// Renamed.
            b_value as "b",
        }
    }

    #[test]
    fn a_table_round_trips_through_its_files_and_names_a_missing_column() {
        assert_eq!(Pair::COLUMNS, &["a", "b"]);
        assert_eq!(Pair::declared(), ("pair", vec!["a".into(), "b".into()]));
        let rows = [
            Pair {
                a: 1.0,
                b_value: -2.5,
            },
            Pair {
                a: f64::NAN,
                b_value: 1e-300,
            },
        ];
        let dir = std::env::temp_dir().join(format!("softq-schema-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Pair::write(&rows, &dir).unwrap();
        let back = Pair::read(&dir).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0], rows[0]);
        assert!(back[1].a.is_nan() && back[1].b_value == 1e-300);
        // Another table's file under this name: the missing column is named.
        let mut other = Frame::new();
        other.push_f64("a", vec![1.0]);
        other.write(&dir, "pair").unwrap();
        let err = Pair::read(&dir).unwrap_err().to_string();
        assert!(err.contains("pair.parquet") && err.contains("`b`"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
